//! The root loci of the paper's Fig. 3 (`flexlink analyze joint-damping`):
//! the two-mass model of Fig. 2 as the joint damping B₁ grows, for
//! K_m/K_e = 1, K_m/K_e = 0.01 and the configured link, side by side.
//!
//! Poles are drawn in units of ω_e = √(K_e/m₂) (so the three panels share
//! a scale), the upper half plane only (the locus is symmetric), the high
//! branch — the one that starts at the higher open-loop mode — in the run
//! colour and the rest in grey; × marks B₁ = 0 and ○ the largest B₁.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::legend::{Item, Swatch};
use super::plot::{self, Axis, GUIDE_COLOR, Marker, line, markers};
use super::time_plots::frame;
use super::{DrawError, Figure, FigureFiles, ReportError, render};
use crate::joint_damping::{JointDampingStudy, Locus};

const HIGH_COLOR: RGBColor = RGBColor(214, 39, 40);

/// The figure.
pub(crate) struct JointDamping<'a> {
    pub study: &'a JointDampingStudy,
}

fn panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, l: &Locus) -> Result<(), DrawError> {
    let we = l.system.omega_e();
    let scaled = |p: [f64; 2]| (p[0] / we, p[1] / we);
    // Upper half plane, from the most negative real part to a little right
    // of the imaginary axis.
    let mut re_min: f64 = -0.05;
    let mut im_max: f64 = 0.1;
    for pt in &l.points {
        for &p in &pt.poles {
            let (x, y) = scaled(p);
            if x.is_finite() && y.is_finite() && y >= 0.0 {
                re_min = re_min.min(x);
                im_max = im_max.max(y);
            }
        }
    }
    // Very negative real poles (a huge B₁ pins m₁) would squeeze the
    // interesting part: clip at −1.2 ω_e.
    let re_min = re_min.max(-1.2);
    let x = Axis::linear(re_min * 1.05, 0.1, 5, "Re s / ω_e");
    let y = Axis::linear(0.0, im_max * 1.1, 6, "Im s / ω_e");
    let caption = format!("{}: ζ_high ≤ {:.1e}", l.label, l.max_high_damping);
    let mut ch = plot::chart(area, Some(&caption), &x, &y, 64)?;
    line(
        &mut ch,
        &[(0.0, 0.0), (0.0, im_max * 1.1)],
        GUIDE_COLOR.stroke_width(1),
        true,
    )?;
    let others: Vec<(f64, f64)> = l
        .points
        .iter()
        .flat_map(|pt| {
            pt.poles
                .iter()
                .filter(|p| {
                    p[1] >= 0.0 && (p[0] - pt.high[0]).abs() + (p[1] - pt.high[1]).abs() > 1e-12
                })
                .map(|&p| scaled(p))
                .collect::<Vec<_>>()
        })
        .filter(|p| p.0 >= re_min)
        .collect();
    ch.draw_series(
        others
            .iter()
            .map(|&p| Circle::new(p, 1, GUIDE_COLOR.filled())),
    )?;
    let high: Vec<(f64, f64)> = l
        .points
        .iter()
        .map(|pt| scaled([pt.high[0], pt.high[1].abs()]))
        .filter(|p| p.0 >= re_min)
        .collect();
    line(&mut ch, &high, HIGH_COLOR.stroke_width(2), false)?;
    if let (Some(first), Some(last)) = (l.points.first(), l.points.last()) {
        let open: Vec<(f64, f64)> = first
            .poles
            .iter()
            .filter(|p| p[1] >= 0.0)
            .map(|&p| scaled(p))
            .collect();
        markers(&ch, &open, Marker::Cross, plot::REF_COLOR)?;
        let end: Vec<(f64, f64)> = last
            .poles
            .iter()
            .filter(|p| p[1] >= 0.0)
            .map(|&p| scaled(p))
            .filter(|p| p.0 >= re_min)
            .collect();
        markers(&ch, &end, Marker::HollowCircle, plot::REF_COLOR)?;
    }
    Ok(())
}

impl Figure for JointDamping<'_> {
    const NAME: &'static str = "joint_damping";

    fn size(&self) -> (u32, u32) {
        (1500, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError> {
        let items = [
            Item::new(
                "high mode (tip on the surface) as B₁ grows",
                Swatch::Line {
                    color: HIGH_COLOR,
                    width: 2,
                    dashed: false,
                },
            ),
            Item::new(
                "other poles",
                Swatch::Marker(Marker::FilledCircle, GUIDE_COLOR),
            ),
            Item::new("B₁ = 0", Swatch::Marker(Marker::Cross, plot::REF_COLOR)),
            Item::new(
                "largest B₁",
                Swatch::Marker(Marker::HollowCircle, plot::REF_COLOR),
            ),
        ];
        let body = frame(
            root,
            "Joint damping B₁ on the two-mass model (paper Figs. 2, 3)",
            &items,
        )?;
        let loci: Vec<&Locus> = self
            .study
            .paper
            .iter()
            .chain(std::iter::once(&self.study.link))
            .collect();
        let panels = body.split_evenly((1, loci.len()));
        for (area, l) in panels.iter().zip(loci) {
            panel(area, l)?;
        }
        Ok(())
    }
}

/// Writes `joint_damping.svg` and `.png` into `dir` (created if missing).
pub fn write_joint_damping(
    dir: &std::path::Path,
    study: &JointDampingStudy,
) -> Result<FigureFiles, ReportError> {
    if !super::font::ensure_registered() {
        return Err(ReportError::Font);
    }
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    render(dir, &JointDamping { study })
}
