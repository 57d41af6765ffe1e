//! Histogram of the control loop's wake-up latency, cyclictest style:
//! linear latency bins, logarithmic counts, so the rare long wake-ups that
//! matter for a hard-real-time loop stay visible beside the bulk.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::legend::{Item, Swatch};
use super::plot::{self, Axis, run_color, vline};
use super::scale::{nice_step, percentile, pow10_label};
use super::time_plots::frame;
use super::{DrawError, Figure, ReportRun};

/// Bins across the latency range (before rounding the width up to a nice
/// step).
const TARGET_BINS: f64 = 150.0;

/// The latency histogram figure.
pub(crate) struct Timing<'a> {
    pub runs: &'a [ReportRun],
}

/// Latencies of a run in µs, sorted.
pub(crate) fn sorted_us(r: &ReportRun) -> Vec<f64> {
    let mut v: Vec<f64> = r.latency_ns.iter().map(|&ns| ns as f64 * 1e-3).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// Counts per bin of `width` from 0.
fn histogram(sorted: &[f64], width: f64, bins: usize) -> Vec<u64> {
    let mut h = vec![0u64; bins];
    for &v in sorted {
        let b = ((v / width).floor() as usize).min(bins - 1);
        h[b] += 1;
    }
    h
}

impl Figure for Timing<'_> {
    const NAME: &'static str = "timing";

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError> {
        let data: Vec<Vec<f64>> = self.runs.iter().map(sorted_us).collect();
        let mut items = Vec::new();
        for (i, (r, d)) in self.runs.iter().zip(&data).enumerate() {
            let head = if d.is_empty() {
                Item::new(
                    format!("{}: no latency samples", r.label),
                    Swatch::Patch(run_color(i).mix(0.35)),
                )
            } else {
                Item::new(
                    format!(
                        "{}: n = {}, median {:.1} µs",
                        r.label,
                        d.len(),
                        percentile(d, 0.5)
                    ),
                    Swatch::Patch(run_color(i).mix(0.35)),
                )
            };
            items.push(if i > 0 { head.on_new_row() } else { head });
            if d.is_empty() {
                continue;
            }
            items.push(Item::new(
                format!("p99 = {:.1} µs", percentile(d, 0.99)),
                Swatch::Line {
                    color: run_color(i),
                    width: 2,
                    dashed: true,
                },
            ));
            items.push(Item::new(
                format!("max = {:.1} µs", d[d.len() - 1]),
                Swatch::Line {
                    color: run_color(i),
                    width: 2,
                    dashed: false,
                },
            ));
        }
        let body = frame(root, "Control loop wake-up latency", &items)?;
        let max = data
            .iter()
            .filter_map(|d| d.last().copied())
            .fold(0.0_f64, f64::max);
        if data.iter().all(Vec::is_empty) {
            return plot::centered_note(&body, "no latency samples were recorded");
        }
        let width = nice_step(max.max(1.0) / TARGET_BINS);
        let bins = ((max / width).floor() as usize + 1).max(1);
        let hists: Vec<Vec<u64>> = data.iter().map(|d| histogram(d, width, bins)).collect();
        let top = hists.iter().flatten().copied().max().unwrap_or(1).max(1) as f64;

        let x_hi = bins as f64 * width * 1.03;
        let x = Axis::linear(0.0, x_hi, 12, "wake-up latency [µs] (past the deadline)");
        // Counts on log10: bars from 10^-0.3 so that a count of 1 shows.
        let base = -0.3;
        let y_hi = top.log10() + 0.35;
        let decades = (0..=(y_hi.floor() as i32)).map(f64::from).collect();
        let y = Axis {
            lo: base,
            hi: y_hi,
            ticks: decades,
            label: Box::new(|u| pow10_label(10f64.powf(u).round())),
            desc: format!("cycles per {width} µs bin (log scale)"),
        };
        let mut ch = plot::chart(&body, None, &x, &y, 84)?;
        for (i, h) in hists.iter().enumerate() {
            let c = run_color(i);
            ch.draw_series(
                h.iter()
                    .enumerate()
                    .filter(|(_, n)| **n > 0)
                    .map(|(b, &n)| {
                        Rectangle::new(
                            [
                                (b as f64 * width, base),
                                ((b + 1) as f64 * width, (n as f64).log10()),
                            ],
                            c.mix(0.35).filled(),
                        )
                    }),
            )?;
            ch.draw_series(
                h.iter()
                    .enumerate()
                    .filter(|(_, n)| **n > 0)
                    .map(|(b, &n)| {
                        Rectangle::new(
                            [
                                (b as f64 * width, base),
                                ((b + 1) as f64 * width, (n as f64).log10()),
                            ],
                            c.stroke_width(1),
                        )
                    }),
            )?;
        }
        for (i, d) in data.iter().enumerate() {
            if d.is_empty() {
                continue;
            }
            vline(
                &mut ch,
                percentile(d, 0.99),
                run_color(i).stroke_width(2),
                true,
            )?;
            vline(&mut ch, d[d.len() - 1], run_color(i).stroke_width(2), false)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_counts_every_sample() {
        let v = [0.0, 0.5, 1.0, 1.9, 2.0, 9.99];
        let h = histogram(&v, 1.0, 10);
        assert_eq!(h.iter().sum::<u64>(), 6);
        assert_eq!(&h[..3], &[2, 2, 1]);
        assert_eq!(h[9], 1);
    }
}
