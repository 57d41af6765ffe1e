//! The time-history figures: tip displacement (paper Fig. 9), contact force
//! (Fig. 10a) and the piezo voltages.
//!
//! An impact lasts milliseconds and moves the tip by a fraction of a
//! millimetre, while the approach spans 0.6 s and 50 mm; one plot cannot
//! show both. So the displacement and force figures have two panels: the
//! whole run (the paper's view), and a zoom on the contact phase where the
//! bounces, the surface and the settle band are visible.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::legend::{self, Item, Swatch};
use super::plot::{
    self, Axis, BAND_COLOR, Marker, REF_COLOR, TITLE_PX, hband, hline, line, markers, run_color,
    text, vline,
};
use super::scale::{envelope, min_max, padded};
use super::{DrawError, FIGURE_SIZE, Figure, ReportRun};
use crate::metrics::MetricParams;

/// Width kept left of every panel for y tick labels and description [px].
const Y_LABEL_PX: u32 = 84;
/// Min/max buckets across a panel (about 1.4 per pixel column).
const BUCKETS: usize = 1600;
/// The zoom panels start this long before the first contact [s].
const ZOOM_LEAD_S: f64 = 0.02;

/// Fills the background, draws the title and the legend strip, and returns
/// the area left for the panels.
pub(crate) fn frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    items: &[Item],
) -> Result<DrawingArea<DB, Shift>, DrawError> {
    root.fill(&WHITE)?;
    let body = root.titled(title, text(TITLE_PX))?;
    let (w, _) = body.dim_in_pixel();
    let (strip, rest) = body.split_vertically(legend::height(items, w));
    legend::draw(&strip, items)?;
    Ok(rest)
}

/// Earliest first sample and latest last sample over the runs [s].
fn time_span(runs: &[ReportRun]) -> (f64, f64) {
    let t0 = runs.iter().map(|r| r.t[0]).fold(f64::INFINITY, f64::min);
    let t1 = runs
        .iter()
        .map(|r| r.t[r.t.len() - 1])
        .fold(f64::NEG_INFINITY, f64::max);
    if t1 > t0 { (t0, t1) } else { (t0, t0 + 1.0) }
}

/// The earliest first contact over the runs [s].
fn first_contact(runs: &[ReportRun]) -> Option<f64> {
    runs.iter()
        .filter_map(|r| r.metrics.first_contact_s)
        .reduce(f64::min)
}

/// The time window of the zoom panels: from just before the first contact
/// to 30 % past the latest settle time (the run's end if a run never
/// settles).
fn zoom_window(runs: &[ReportRun], tc: f64, span: (f64, f64)) -> (f64, f64) {
    let z0 = (tc - ZOOM_LEAD_S).max(span.0);
    let settled = runs
        .iter()
        .map(|r| r.metrics.settle_s.unwrap_or(span.1))
        .fold(tc, f64::max);
    let z1 = (tc + 1.3 * (settled - tc)).min(span.1);
    if z1 > z0 + 1e-6 {
        (z0, z1)
    } else {
        (z0, span.1.max(z0 + 1e-3))
    }
}

/// y at time `at`, linearly interpolated (clamped at the ends).
fn interp(t: &[f64], y: &[f64], at: f64) -> f64 {
    let i = t.partition_point(|&x| x < at);
    if i == 0 {
        return y[0];
    }
    if i >= t.len() {
        return y[t.len() - 1];
    }
    let s = (at - t[i - 1]) / (t[i] - t[i - 1]);
    y[i - 1] + s * (y[i] - y[i - 1])
}

fn scaled(pts: Vec<(f64, f64)>, k: f64) -> Vec<(f64, f64)> {
    pts.into_iter().map(|(t, y)| (t, k * y)).collect()
}

/// Min and max of `y` over samples with t in [t0, t1].
fn window_range(t: &[f64], y: &[f64], t0: f64, t1: f64) -> Option<(f64, f64)> {
    min_max(
        t.iter()
            .zip(y)
            .filter(|(t, _)| **t >= t0 && **t <= t1)
            .map(|(_, y)| *y),
    )
}

fn time_axis(t0: f64, t1: f64) -> Axis {
    Axis::linear(t0, t1, 12, "time t [s]")
}

fn same_surface(runs: &[ReportRun]) -> bool {
    runs.windows(2)
        .all(|w| (w[0].surface_y - w[1].surface_y).abs() <= 1e-12)
}

/// Tip displacement against time, paper Fig. 9.
pub(crate) struct TipDisplacement<'a> {
    pub runs: &'a [ReportRun],
}

impl TipDisplacement<'_> {
    fn panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        caption: &str,
        (t0, t1): (f64, f64),
        (y0, y1): (f64, f64),
    ) -> Result<(), DrawError> {
        let x = time_axis(t0, t1);
        let y = Axis::linear(y0, y1, 7, "tip displacement y [mm]");
        let mut ch = plot::chart(area, Some(caption), &x, &y, Y_LABEL_PX)?;
        let one = same_surface(self.runs);
        for (i, r) in self.runs.iter().enumerate() {
            if i == 0 || !one {
                let c = if one { REF_COLOR } else { run_color(i) };
                hline(&mut ch, 1e3 * r.surface_y, c.stroke_width(2), true)?;
            }
        }
        // Reverse order: the first run (listed first) ends up on top.
        for (i, r) in self.runs.iter().enumerate().rev() {
            let pts = scaled(envelope(&r.t, &r.tip_y, t0, t1, BUCKETS), 1e3);
            line(&mut ch, &pts, run_color(i).stroke_width(2), false)?;
        }
        for (i, r) in self.runs.iter().enumerate() {
            if let Some(tc) = r.metrics.first_contact_s {
                vline(&mut ch, tc, run_color(i).mix(0.8).stroke_width(1), true)?;
                let yc = 1e3 * interp(&r.t, &r.tip_y, tc);
                markers(&ch, &[(tc, yc)], Marker::FilledCircle, run_color(i))?;
            }
        }
        Ok(())
    }
}

impl Figure for TipDisplacement<'_> {
    const NAME: &'static str = "tip_displacement";

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError> {
        let runs = self.runs;
        let mut items: Vec<Item> = runs
            .iter()
            .enumerate()
            .map(|(i, r)| Item::new(r.label.clone(), line_swatch(i)))
            .collect();
        if same_surface(runs) {
            items.push(Item::new(
                format!("surface (y = {:.2} mm)", 1e3 * runs[0].surface_y),
                dashed_swatch(REF_COLOR, 2),
            ));
        } else {
            for (i, r) in runs.iter().enumerate() {
                items.push(Item::new(
                    format!("surface, {}", r.label),
                    dashed_swatch(run_color(i), 2),
                ));
            }
        }
        for (i, r) in runs.iter().enumerate() {
            if let Some(tc) = r.metrics.first_contact_s {
                items.push(Item::new(
                    format!("first contact t = {tc:.4} s"),
                    Swatch::Marker(Marker::FilledCircle, run_color(i)),
                ));
            }
        }
        if first_contact(runs).is_none() {
            items.push(Item::new(
                "no contact in any run",
                Swatch::Patch(RGBAColor(0, 0, 0, 0.0)),
            ));
        }
        let body = frame(root, "Tip displacement (cf. paper Fig. 9)", &items)?;

        let span = time_span(runs);
        let all_y = |t0: f64, t1: f64| {
            let mut r = runs
                .iter()
                .filter_map(|r| window_range(&r.t, &r.tip_y, t0, t1))
                .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)));
            for run in runs {
                r = r.map(|(a, b)| (a.min(run.surface_y), b.max(run.surface_y)));
            }
            r.unwrap_or((runs[0].surface_y, runs[0].surface_y))
        };
        let (lo, hi) = all_y(span.0, span.1);
        let full_y = padded(1e3 * lo, 1e3 * hi, 0.06);
        match first_contact(runs) {
            None => self.panel(&body, "whole run", span, full_y),
            Some(tc) => {
                let (h, _) = (body.dim_in_pixel().1, ());
                let (top, bottom) = body.split_vertically(h * 52 / 100);
                self.panel(&top, "whole run", span, full_y)?;
                let (z0, z1) = zoom_window(runs, tc, span);
                let (lo, hi) = all_y(tc, z1);
                let zoom_y = padded(1e3 * lo, 1e3 * hi, 0.12);
                self.panel(
                    &bottom,
                    "contact phase (zoom on the surface)",
                    (z0, z1),
                    zoom_y,
                )
            }
        }
    }
}

fn line_swatch(i: usize) -> Swatch {
    Swatch::Line {
        color: run_color(i),
        width: 3,
        dashed: false,
    }
}

fn dashed_swatch(color: RGBColor, width: u32) -> Swatch {
    Swatch::Line {
        color,
        width,
        dashed: true,
    }
}

/// Measured contact force against time, paper Fig. 10a.
pub(crate) struct ContactForce<'a> {
    pub runs: &'a [ReportRun],
    pub params: &'a MetricParams,
}

impl Figure for ContactForce<'_> {
    const NAME: &'static str = "contact_force";

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError> {
        let runs = self.runs;
        let fd = self.params.f_desired();
        let band = self.params.settle_band();
        let pct = format_percent(band);
        let mut items: Vec<Item> = runs
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let label = match r.metrics.settle_s {
                    Some(ts) => format!("{}: settled from t = {ts:.3} s", r.label),
                    None => format!("{}: not settled by the end", r.label),
                };
                Item::new(label, line_swatch(i))
            })
            .collect();
        items.push(Item::new(
            format!("f_d = {fd} N"),
            dashed_swatch(REF_COLOR, 2),
        ));
        items.push(Item::new(
            format!("settle band f_d ± {pct}"),
            Swatch::Patch(BAND_COLOR.mix(0.25)),
        ));
        if runs.iter().any(|r| r.metrics.settle_s.is_some()) {
            items.push(Item::new(
                "settle time (run colour)",
                dashed_swatch(RGBColor(90, 90, 90), 1),
            ));
        }
        let body = frame(root, "Contact force (cf. paper Fig. 10a)", &items)?;

        let span = time_span(runs);
        let (flo, fhi) = runs
            .iter()
            .filter_map(|r| min_max(r.force.iter().copied()))
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
            .unwrap_or((0.0, fd));
        let full_y = (
            flo.min(0.0) - 0.03 * (fhi.max(fd) - flo.min(0.0)),
            1.08 * fhi.max(fd * 1.2),
        );
        let draw_panel = |area: &DrawingArea<DB, Shift>,
                          caption: &str,
                          (t0, t1): (f64, f64),
                          (y0, y1): (f64, f64),
                          settle_marks: bool|
         -> Result<(), DrawError> {
            let x = time_axis(t0, t1);
            let y = Axis::linear(y0, y1, 7, "contact force f [N]");
            let mut ch = plot::chart(area, Some(caption), &x, &y, Y_LABEL_PX)?;
            hband(
                &mut ch,
                fd * (1.0 - band),
                fd * (1.0 + band),
                BAND_COLOR.mix(0.25),
            )?;
            hline(&mut ch, fd, REF_COLOR.stroke_width(2), true)?;
            for (i, r) in runs.iter().enumerate().rev() {
                let pts = envelope(&r.t, &r.force, t0, t1, BUCKETS);
                line(&mut ch, &pts, run_color(i).stroke_width(2), false)?;
            }
            if settle_marks {
                for (i, r) in runs.iter().enumerate() {
                    if let Some(ts) = r.metrics.settle_s {
                        vline(&mut ch, ts, run_color(i).stroke_width(2), true)?;
                    }
                }
            }
            Ok(())
        };
        match first_contact(runs) {
            None => draw_panel(&body, "whole run", span, full_y, true),
            Some(tc) => {
                let h = body.dim_in_pixel().1;
                let (top, bottom) = body.split_vertically(h * 52 / 100);
                draw_panel(&top, "whole run", span, full_y, false)?;
                draw_panel(
                    &bottom,
                    &format!("contact phase, zoom on f_d ± {pct}"),
                    zoom_window(runs, tc, span),
                    (0.0, 1.5 * fd),
                    true,
                )
            }
        }
    }
}

/// A relative band as a percentage, e.g. 0.05 → "5 %".
pub(crate) fn format_percent(band: f64) -> String {
    let p = 100.0 * band;
    if (p - p.round()).abs() < 1e-9 {
        format!("{} %", p.round())
    } else {
        format!("{p:.1} %")
    }
}

/// The commanded piezo voltages, one panel per channel.
pub(crate) struct PiezoVoltage<'a> {
    pub runs: &'a [ReportRun],
    pub params: &'a MetricParams,
}

impl PiezoVoltage<'_> {
    fn channels(&self) -> usize {
        self.runs.iter().map(|r| r.v_pa.len()).max().unwrap_or(0)
    }

    fn grid(&self) -> (usize, usize) {
        let m = self.channels().max(1);
        let cols = if m <= 2 { 1 } else { 2 };
        (m.div_ceil(cols), cols)
    }
}

impl Figure for PiezoVoltage<'_> {
    const NAME: &'static str = "piezo_voltage";

    fn size(&self) -> (u32, u32) {
        let (rows, _) = self.grid();
        (FIGURE_SIZE.0, FIGURE_SIZE.1.max(130 + 200 * rows as u32))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError> {
        let runs = self.runs;
        let limit = self.params.voltage_limit();
        let m = self.channels();
        let mut items: Vec<Item> = runs
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let label = if r.v_pa.is_empty() {
                    format!("{} (no piezo channels)", r.label)
                } else if r.metrics.peak_voltage_v == 0.0 {
                    format!("{} (all zero)", r.label)
                } else {
                    format!(
                        "{} (peak |v| = {:.1} V, {:.3} s at the limit)",
                        r.label, r.metrics.peak_voltage_v, r.metrics.saturated_s
                    )
                };
                Item::new(label, line_swatch(i))
            })
            .collect();
        items.push(Item::new(
            format!("amplifier limit ±{limit} V"),
            dashed_swatch(REF_COLOR, 2),
        ));
        let title = format!("Commanded piezo actuator voltages v_pa ({m} channels)");
        let body = frame(root, &title, &items)?;
        if m == 0 {
            return plot::centered_note(&body, "no piezo channels were recorded");
        }
        let (rows, cols) = self.grid();
        let span = time_span(runs);
        let peak = runs
            .iter()
            .flat_map(|r| r.v_pa.iter().flat_map(|c| c.iter()))
            .fold(0.0_f64, |a, v| a.max(v.abs()));
        let ylim = 1.12 * limit.max(peak);
        let panels = body.split_evenly((rows, cols));
        for (ch_idx, area) in panels.iter().enumerate().take(m) {
            let mut x = time_axis(span.0, span.1);
            if ch_idx + cols < m {
                x.desc.clear(); // only the lowest panel of a column names the axis
            }
            let y = Axis::linear(-ylim, ylim, 5, "v_pa [V]");
            let caption = format!("channel {}", ch_idx + 1);
            let mut ch = plot::chart(area, Some(&caption), &x, &y, Y_LABEL_PX)?;
            hline(&mut ch, limit, REF_COLOR.stroke_width(2), true)?;
            hline(&mut ch, -limit, REF_COLOR.stroke_width(2), true)?;
            for (i, r) in runs.iter().enumerate().rev() {
                if let Some(v) = r.v_pa.get(ch_idx) {
                    let pts = envelope(&r.t, v, span.0, span.1, BUCKETS / cols);
                    line(&mut ch, &pts, run_color(i).stroke_width(2), false)?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_and_percent() {
        let t = [0.0, 1.0, 2.0];
        let y = [0.0, 10.0, 30.0];
        assert_eq!(interp(&t, &y, 1.5), 20.0);
        assert_eq!(interp(&t, &y, -1.0), 0.0);
        assert_eq!(interp(&t, &y, 5.0), 30.0);
        assert_eq!(format_percent(0.05), "5 %");
        assert_eq!(format_percent(0.025), "2.5 %");
    }
}
