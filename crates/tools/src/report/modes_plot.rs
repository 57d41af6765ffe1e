//! The pole map: open- and closed-loop poles of the design and plant
//! models in the complex plane, the root-locus view of the paper's Fig. 3.
//!
//! The poles span 0.2 to 300 rad/s in real part and 20 to 10⁴ rad/s in
//! imaginary part, so both axes are symmetric-logarithmic
//! (u = sign·log10(1 + |x|/c), see `scale::SymLog`): decades far from zero,
//! linear near it, and zero itself (the stability boundary Re s = 0, and
//! real poles at Im s = 0) still on the axis. Lines of constant damping
//! ratio ζ are drawn as guides; on these axes they are curves that become
//! parallel diagonals at large |s|.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::legend::{Item, Swatch};
use super::plot::{self, Axis, GUIDE_COLOR, Marker, NOTE_PX, REF_COLOR, line, markers, text};
use super::scale::{SymLog, pow10_label};
use super::time_plots::frame;
use super::{DrawError, Figure, ReportModes};

/// Constant-ζ guide lines.
const ZETA_GUIDES: [f64; 4] = [0.01, 0.03, 0.1, 0.3];

const DESIGN_COLOR: RGBColor = RGBColor(31, 119, 180);
const PLANT_COLOR: RGBColor = RGBColor(214, 39, 40);

/// The pole-map figure.
pub(crate) struct Modes<'a> {
    pub modes: &'a ReportModes,
}

/// The upper-half-plane representatives (Im ≥ 0) of a pole set.
fn upper(p: &[(f64, f64)]) -> Vec<(f64, f64)> {
    p.iter().copied().filter(|p| p.1 >= 0.0).collect()
}

fn symlog_axis(s: SymLog, (lo, hi): (f64, f64), desc: &str) -> Axis {
    let ticks = s
        .ticks(s.inv(lo), s.inv(hi))
        .into_iter()
        .map(|v| s.fwd(v))
        .collect();
    Axis {
        lo,
        hi,
        ticks,
        label: Box::new(move |u| pow10_label(round_pow10(s.inv(u)))),
        desc: desc.into(),
    }
}

/// Snaps a value within 1e-9 (relative) of a power of ten onto it.
fn round_pow10(v: f64) -> f64 {
    if v == 0.0 {
        return 0.0;
    }
    let k = v.abs().log10().round();
    let p = 10f64.powf(k);
    if (v.abs() - p).abs() <= 1e-9 * p {
        v.signum() * p
    } else {
        v
    }
}

impl Figure for Modes<'_> {
    const NAME: &'static str = "modes";

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError> {
        let m = self.modes;
        let sets = [
            (
                upper(&m.design_open),
                Marker::HollowCircle,
                DESIGN_COLOR,
                "design model, open loop",
            ),
            (
                upper(&m.plant_open),
                Marker::Cross,
                PLANT_COLOR,
                "plant model, open loop",
            ),
            (
                upper(&m.design_closed),
                Marker::FilledSquare,
                DESIGN_COLOR,
                "design model, closed loop",
            ),
            (
                upper(&m.plant_closed),
                Marker::HollowTriangle,
                PLANT_COLOR,
                "plant model, closed loop",
            ),
        ];
        let unstable: usize = sets
            .iter()
            .map(|s| s.0.iter().filter(|p| p.0 >= 0.0).count())
            .sum();
        let mut items: Vec<Item> = sets
            .iter()
            .map(|(pts, kind, color, name)| {
                Item::new(
                    format!("{name} ({} poles)", pts.len()),
                    Swatch::Marker(*kind, *color),
                )
            })
            .collect();
        items.push(Item::new(
            "constant damping ratio ζ",
            Swatch::Line {
                color: GUIDE_COLOR,
                width: 1,
                dashed: false,
            },
        ));
        let title = if unstable > 0 {
            format!("Poles of the structural models — {unstable} with Re s ≥ 0 (unstable)")
        } else {
            "Poles of the structural models (cf. paper Fig. 3)".to_string()
        };
        let body = frame(root, &title, &items)?;

        let all: Vec<(f64, f64)> = sets.iter().flat_map(|s| s.0.iter().copied()).collect();
        if all.is_empty() {
            return plot::centered_note(&body, "no poles were given");
        }
        let sx = SymLog::for_values(all.iter().map(|p| p.0));
        let sy = SymLog::for_values(all.iter().map(|p| p.1));
        let (x0, x1) = sx.range_with_zero(all.iter().map(|p| p.0));
        let (_, y1) = sy.range_with_zero(all.iter().map(|p| p.1));
        let x = symlog_axis(sx, (x0, x1), "real part Re s [rad/s] (symmetric log scale)");
        let y = symlog_axis(
            sy,
            (0.0, y1),
            "imaginary part Im s [rad/s] (symmetric log scale)",
        );
        let caption = "upper half-plane; conjugate poles omitted";
        let mut ch = plot::chart(&body, Some(caption), &x, &y, 96)?;

        // Stability boundary Re s = 0.
        line(
            &mut ch,
            &[(0.0, 0.0), (0.0, y1)],
            REF_COLOR.stroke_width(1),
            false,
        )?;

        // Constant-ζ guides s = ω(−ζ + j√(1−ζ²)). Their labels sit left of
        // each line at an Im below the slowest pole, where no pole is.
        let w_lo = sx.c.min(sy.c) * 0.1;
        let w_hi = sy.inv(y1) * 2.0;
        let steps = 300;
        let slowest = all
            .iter()
            .map(|p| p.1)
            .filter(|im| *im > 0.0)
            .fold(f64::INFINITY, f64::min);
        let im_label = if slowest.is_finite() {
            0.35 * slowest
        } else {
            1.0
        };
        let label_style = text(NOTE_PX)
            .color(&RGBColor(100, 100, 100))
            .pos(Pos::new(HPos::Right, VPos::Center));
        let area = ch.plotting_area().strip_coord_spec();
        let (ox, oy) = ch.plotting_area().get_base_pixel();
        let x_left_px = ch.backend_coord(&(x0, 0.0)).0;
        for &z in &ZETA_GUIDES {
            let wd = (1.0 - z * z).sqrt();
            let pts: Vec<(f64, f64)> = (0..=steps)
                .map(|k| w_lo * (w_hi / w_lo).powf(k as f64 / steps as f64))
                .map(|w| (sx.fwd(-z * w), sy.fwd(w * wd)))
                .collect();
            line(&mut ch, &pts, GUIDE_COLOR.stroke_width(1), false)?;
            let label = format!("ζ = {z}");
            let (uy, ux) = (sy.fwd(im_label), sx.fwd(-z * im_label / wd));
            let (px, py) = ch.backend_coord(&(ux, uy));
            let (tw, _) = label_style.font.box_size(&label).unwrap_or((60, 15));
            if ux < x1 && px - 6 - tw as i32 > x_left_px {
                area.draw_text(&label, &label_style, (px - ox - 6, py - oy))?;
            }
        }

        for (pts, kind, color, _) in &sets {
            let mapped: Vec<(f64, f64)> = pts.iter().map(|p| (sx.fwd(p.0), sy.fwd(p.1))).collect();
            markers(&ch, &mapped, *kind, *color)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upper_half_and_power_rounding() {
        let p = [(-1.0, 2.0), (-1.0, -2.0), (-3.0, 0.0)];
        assert_eq!(upper(&p), vec![(-1.0, 2.0), (-3.0, 0.0)]);
        assert_eq!(round_pow10(999.999_999_999_9), 1000.0);
        assert_eq!(round_pow10(-0.1 + 1e-13), -0.1);
        assert_eq!(round_pow10(250.0), 250.0);
    }
}
