//! The identification figures: for each input, the measured response of
//! every output (H1, dots), the model's (a line) and the coherence, on a
//! logarithmic frequency axis.
//!
//! One figure per input (`frf_torque`, `frf_v_pa0`, …), one row per output:
//! magnitude [dB of the output's unit per input unit], phase [deg] and
//! coherence γ² [0, 1]. The model's curve is what the estimator would have
//! measured on the model, Ŷ_i/Ū_j at the input's lines (the hold law's
//! feedback torque is part of the inputs at every line, see
//! `identify::frf`), so measured and model compare like for like.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::font::FAMILY;
use super::plot::{GRID_COLOR, REF_COLOR, RUN_COLORS};
use super::{DrawError, FigureFiles, ReportError, raster};
use crate::identify::frf::{C64, Frf};

/// The model curve of an identification figure.
#[derive(Debug, Clone, PartialEq)]
pub struct FrfModel<'a> {
    /// Legend label, e.g. "fitted model (ID.toml)".
    pub label: &'a str,
    /// Ŷ(k) per line and output (the order of `Frf::lines`).
    pub predicted: &'a [Vec<C64>],
}

struct InputFigure<'a> {
    frf: &'a Frf,
    input: usize,
    input_name: &'a str,
    output_names: &'a [String],
    model: Option<&'a FrfModel<'a>>,
}

const ROW_PX: u32 = 230;

impl InputFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1500, 90 + ROW_PX * self.output_names.len() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError> {
        root.fill(&WHITE)?;
        let lines: Vec<_> = self
            .frf
            .lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.input == self.input)
            .collect();
        let title = format!(
            "Measured (H1, {} periods) and {} responses to {} — {} lines",
            self.frf.periods,
            self.model.map_or("no model", |m| m.label),
            self.input_name,
            lines.len()
        );
        let (top, body) = root.split_vertically(60);
        top.draw(&Text::new(
            title,
            (20, 18),
            (FAMILY, 26.0).into_font().color(&REF_COLOR),
        ))?;
        if lines.is_empty() {
            return Ok(());
        }
        let hz = |w: f64| w / std::f64::consts::TAU;
        let f_lo = hz(lines[0].1.omega) * 0.9;
        let f_hi = hz(lines[lines.len() - 1].1.omega) * 1.1;
        let rows = body.split_evenly((self.output_names.len(), 3));
        let measured = RUN_COLORS[0];
        let model_color = RUN_COLORS[1];
        for (i, name) in self.output_names.iter().enumerate() {
            let h: Vec<(f64, C64)> = lines.iter().map(|(_, l)| (hz(l.omega), l.h1[i])).collect();
            let m: Vec<(f64, C64)> = match self.model {
                Some(md) => lines
                    .iter()
                    .map(|(k, l)| (hz(l.omega), md.predicted[*k][i] / l.u[self.input]))
                    .collect(),
                None => Vec::new(),
            };
            let db = |z: &C64| 20.0 * z.norm().max(1e-300).log10();
            let deg = |z: &C64| z.arg().to_degrees();
            let vals: Vec<f64> = h
                .iter()
                .chain(&m)
                .map(|(_, z)| db(z))
                .filter(|v| v.is_finite())
                .collect();
            let (lo, hi) = vals
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |a, &v| {
                    (a.0.min(v), a.1.max(v))
                });
            let (lo, hi) = if lo.is_finite() && hi > lo {
                (lo - 3.0, hi + 3.0)
            } else {
                (-100.0, 0.0)
            };
            let units = if i == 0 { "rad" } else { "V" };
            let in_unit = if self.input == 0 { "N·m" } else { "V" };
            // Magnitude.
            let mut c = ChartBuilder::on(&rows[3 * i])
                .margin(8)
                .caption(
                    format!("{name}: |H| [dB {units}/{in_unit}]"),
                    (FAMILY, 17.0),
                )
                .x_label_area_size(28)
                .y_label_area_size(52)
                .build_cartesian_2d((f_lo..f_hi).log_scale(), lo..hi)?;
            c.configure_mesh()
                .light_line_style(GRID_COLOR)
                .label_style((FAMILY, 13.0))
                .x_desc("f [Hz]")
                .draw()?;
            c.draw_series(
                h.iter()
                    .map(|(f, z)| Circle::new((*f, db(z)), 2, measured.filled())),
            )?
            .label("measured (H1)")
            .legend(move |(x, y)| Circle::new((x, y), 3, measured.filled()));
            if !m.is_empty() {
                c.draw_series(LineSeries::new(
                    m.iter().map(|(f, z)| (*f, db(z))),
                    model_color.stroke_width(2),
                ))?
                .label(self.model.map_or("", |md| md.label))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x - 8, y), (x + 8, y)], model_color.stroke_width(2))
                });
            }
            if i == 0 {
                c.configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(GRID_COLOR)
                    .label_font((FAMILY, 13.0))
                    .position(SeriesLabelPosition::LowerLeft)
                    .draw()?;
            }
            // Phase.
            let mut c = ChartBuilder::on(&rows[3 * i + 1])
                .margin(8)
                .caption(format!("{name}: phase [deg]"), (FAMILY, 17.0))
                .x_label_area_size(28)
                .y_label_area_size(52)
                .build_cartesian_2d((f_lo..f_hi).log_scale(), -180.0..180.0)?;
            c.configure_mesh()
                .light_line_style(GRID_COLOR)
                .label_style((FAMILY, 13.0))
                .x_desc("f [Hz]")
                .draw()?;
            c.draw_series(
                h.iter()
                    .map(|(f, z)| Circle::new((*f, deg(z)), 2, measured.filled())),
            )?;
            // The model's phase as a line broken where it wraps.
            let mut seg: Vec<(f64, f64)> = Vec::new();
            for (f, z) in &m {
                let p = deg(z);
                if let Some(&(_, last)) = seg.last()
                    && (p - last).abs() > 180.0
                {
                    c.draw_series(LineSeries::new(
                        std::mem::take(&mut seg),
                        model_color.stroke_width(2),
                    ))?;
                }
                seg.push((*f, p));
            }
            if seg.len() > 1 {
                c.draw_series(LineSeries::new(seg, model_color.stroke_width(2)))?;
            }
            // Coherence.
            let mut c = ChartBuilder::on(&rows[3 * i + 2])
                .margin(8)
                .caption(format!("{name}: coherence γ² [-]"), (FAMILY, 17.0))
                .x_label_area_size(28)
                .y_label_area_size(52)
                .build_cartesian_2d((f_lo..f_hi).log_scale(), 0.0..1.05)?;
            c.configure_mesh()
                .light_line_style(GRID_COLOR)
                .label_style((FAMILY, 13.0))
                .x_desc("f [Hz]")
                .draw()?;
            c.draw_series(
                lines
                    .iter()
                    .map(|(_, l)| Circle::new((hz(l.omega), l.coherence[i]), 2, measured.filled())),
            )?;
        }
        Ok(())
    }
}

/// Writes one figure per input (`frf_<input>.svg` and `.png`) into `dir`.
pub fn write_frf_figures(
    dir: &std::path::Path,
    frf: &Frf,
    input_names: &[String],
    output_names: &[String],
    model: Option<&FrfModel<'_>>,
) -> Result<Vec<FigureFiles>, ReportError> {
    if !super::font::ensure_registered() {
        return Err(ReportError::Font);
    }
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out = Vec::new();
    for (j, name) in input_names.iter().enumerate() {
        let fig = InputFigure {
            frf,
            input: j,
            input_name: name,
            output_names,
            model,
        };
        let stem: String = format!("frf_{name}")
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        let size = fig.size();
        let svg = dir.join(format!("{stem}.svg"));
        let png = dir.join(format!("{stem}.png"));
        let fail = |path: &std::path::Path, e: DrawError| ReportError::Draw {
            path: path.to_path_buf(),
            reason: e.0,
        };
        {
            let root = SVGBackend::new(&svg, size).into_drawing_area();
            fig.draw(&root).map_err(|e| fail(&svg, e))?;
            root.present().map_err(|e| fail(&svg, e.into()))?;
        }
        {
            let root = raster::PngBackend::new(&png, size).into_drawing_area();
            fig.draw(&root).map_err(|e| fail(&png, e))?;
            root.present().map_err(|e| fail(&png, e.into()))?;
        }
        out.push(FigureFiles {
            name: "frf",
            svg,
            png,
            size,
        });
    }
    Ok(out)
}
