//! Data reduction and axis arithmetic for the figures: min/max decimation,
//! clipping of polylines to a window, "nice" ranges and a symmetric-log
//! axis.
//!
//! A 3 s run at 10 kHz has 30 000 samples per column; drawn raw, one figure
//! with a few of them is a multi-megabyte SVG that hides nothing a
//! 1200-pixel-wide image can show. Min/max decimation keeps every peak (an
//! impact lasts a few samples), and clipping keeps zoomed panels from
//! drawing over their axes (plotters does not clip series to the plot area).

/// Keeps, for each of `buckets` equal time slices of [t0, t1], the samples
/// with the smallest and the largest y, in time order, plus the last sample
/// before and the first after the window, so a line reaches the edges.
/// Returns the raw samples when there are no more than 2·`buckets`.
pub(crate) fn envelope(t: &[f64], y: &[f64], t0: f64, t1: f64, buckets: usize) -> Vec<(f64, f64)> {
    let n = t.len().min(y.len());
    let start = t[..n].partition_point(|&x| x < t0).saturating_sub(1);
    let end = (t[..n].partition_point(|&x| x <= t1) + 1).min(n);
    if start >= end {
        return Vec::new();
    }
    if end - start <= 2 * buckets.max(1) || t1 <= t0 {
        return (start..end).map(|i| (t[i], y[i])).collect();
    }
    let width = (t1 - t0) / buckets as f64;
    let mut out = Vec::with_capacity(2 * buckets + 2);
    let mut i = start;
    while i < end {
        let b = (((t[i] - t0) / width).floor().max(-1.0) as i64).min(buckets as i64);
        let mut lo = i;
        let mut hi = i;
        let mut j = i + 1;
        while j < end && (((t[j] - t0) / width).floor().max(-1.0) as i64).min(buckets as i64) == b {
            if y[j] < y[lo] {
                lo = j;
            }
            if y[j] > y[hi] {
                hi = j;
            }
            j += 1;
        }
        let (a, c) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push((t[a], y[a]));
        if c != a {
            out.push((t[c], y[c]));
        }
        i = j;
    }
    out
}

/// Splits a polyline into the pieces that lie inside the window
/// [x0, x1] × [y0, y1], cutting each segment at the window's edges
/// (Liang–Barsky).
pub(crate) fn clip_polyline(
    points: &[(f64, f64)],
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Vec<Vec<(f64, f64)>> {
    let inside = |p: (f64, f64)| p.0 >= x0 && p.0 <= x1 && p.1 >= y0 && p.1 <= y1;
    let mut pieces: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    if points.len() == 1 && inside(points[0]) {
        return vec![vec![points[0]]];
    }
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let mut u0 = 0.0_f64;
        let mut u1 = 1.0_f64;
        let mut visible = true;
        for (p, q) in [
            (-dx, a.0 - x0),
            (dx, x1 - a.0),
            (-dy, a.1 - y0),
            (dy, y1 - a.1),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    visible = false;
                    break;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    u0 = u0.max(r);
                } else {
                    u1 = u1.min(r);
                }
                if u0 > u1 {
                    visible = false;
                    break;
                }
            }
        }
        if !visible {
            if !current.is_empty() {
                pieces.push(std::mem::take(&mut current));
            }
            continue;
        }
        let pa = (a.0 + u0 * dx, a.1 + u0 * dy);
        let pb = (a.0 + u1 * dx, a.1 + u1 * dy);
        if current.last() != Some(&pa) {
            if !current.is_empty() {
                pieces.push(std::mem::take(&mut current));
            }
            current.push(pa);
        }
        current.push(pb);
        if u1 < 1.0 {
            pieces.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        pieces.push(current);
    }
    pieces
}

/// The smallest "nice" step (1, 2 or 5 × 10^k) that is ≥ `raw`.
pub(crate) fn nice_step(raw: f64) -> f64 {
    if raw.is_nan() || raw <= 0.0 || raw.is_infinite() {
        return 1.0;
    }
    let p = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * p >= raw * (1.0 - 1e-12) {
            return m * p;
        }
    }
    10.0 * p
}

/// [lo, hi] widened by `frac` of its span on both sides; a degenerate
/// range becomes ±(|v|·0.1 or 1) around its value.
pub(crate) fn padded(lo: f64, hi: f64, frac: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    if span <= f64::EPSILON * lo.abs().max(hi.abs()).max(1e-300) {
        let h = if lo.abs() > 0.0 { 0.1 * lo.abs() } else { 1.0 };
        return (lo - h, hi + h);
    }
    (lo - frac * span, hi + frac * span)
}

/// min and max of the finite values in `it`, `None` if there are none.
pub(crate) fn min_max(it: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    it.into_iter()
        .filter(|x| x.is_finite())
        .fold(None, |acc, x| match acc {
            None => Some((x, x)),
            Some((a, b)) => Some((a.min(x), b.max(x))),
        })
}

/// A symmetric-log axis: u = sign(x)·log10(1 + |x|/c), linear within ±c
/// and logarithmic beyond, so that values from c to 10⁴·c *and* zero or
/// positive values share one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SymLog {
    /// The linear threshold c (> 0), a power of ten.
    pub c: f64,
}

impl SymLog {
    /// Threshold one decade below the smallest non-zero |value|, rounded
    /// down to a power of ten (1 if there is none).
    pub fn for_values(values: impl IntoIterator<Item = f64>) -> Self {
        let smallest = values
            .into_iter()
            .map(f64::abs)
            .filter(|v| *v > 0.0 && v.is_finite())
            .fold(f64::INFINITY, f64::min);
        let c = if smallest.is_finite() {
            10f64.powf(smallest.log10().floor() - 1.0)
        } else {
            1.0
        };
        Self { c }
    }

    /// Axis coordinate of a value.
    pub fn fwd(&self, x: f64) -> f64 {
        x.signum() * (1.0 + x.abs() / self.c).log10()
    }

    /// Value of an axis coordinate.
    pub fn inv(&self, u: f64) -> f64 {
        u.signum() * self.c * (10f64.powf(u.abs()) - 1.0)
    }

    /// Tick values 0 and ±c·10^k that lie within [lo, hi] (values).
    pub fn ticks(&self, lo: f64, hi: f64) -> Vec<f64> {
        let mut out = Vec::new();
        let kmax = (lo.abs().max(hi.abs()) / self.c).log10().ceil().max(0.0) as i32 + 1;
        for k in (0..=kmax).rev() {
            let v = -self.c * 10f64.powi(k);
            if v >= lo {
                out.push(v);
            }
        }
        if lo <= 0.0 && hi >= 0.0 {
            out.push(0.0);
        }
        for k in 0..=kmax {
            let v = self.c * 10f64.powi(k);
            if v <= hi {
                out.push(v);
            }
        }
        out
    }

    /// The axis range [u0, u1] that covers `values` with a margin of a
    /// quarter decade, and always includes 0 (the imaginary axis for poles).
    pub fn range_with_zero(&self, values: impl IntoIterator<Item = f64>) -> (f64, f64) {
        let (lo, hi) = min_max(values.into_iter().map(|v| self.fwd(v))).unwrap_or((0.0, 0.0));
        let (lo, hi) = (lo.min(0.0), hi.max(0.0));
        let (lo, hi) = (lo - 0.25, hi + 0.25);
        (lo, hi)
    }
}

/// A power-of-ten-aware label: 0, ±1, ±10, ±10², … (Unicode superscripts
/// and a true minus sign); other values with three significant digits.
pub(crate) fn pow10_label(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let sign = if v < 0.0 { "\u{2212}" } else { "" };
    let k = v.abs().log10();
    let kr = k.round();
    if (k - kr).abs() < 1e-9 {
        let k = kr as i32;
        let body = match k {
            0 => "1".to_string(),
            1 => "10".to_string(),
            _ => format!("10{}", superscript(k)),
        };
        return format!("{sign}{body}");
    }
    format!("{sign}{}", sig3(v.abs()))
}

fn superscript(k: i32) -> String {
    const DIGITS: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::new();
    if k < 0 {
        s.push('⁻');
    }
    for c in k.unsigned_abs().to_string().chars() {
        let d = c.to_digit(10).unwrap_or(0) as usize;
        s.push(DIGITS[d]);
    }
    s
}

/// Three significant digits without trailing zeros.
fn sig3(v: f64) -> String {
    let digits = (2 - v.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// A tick label for a linear axis with tick spacing `step`: just enough
/// decimals to tell neighbouring ticks apart, and a true minus sign.
pub(crate) fn linear_label(v: f64, step: f64) -> String {
    let decimals = if step > 0.0 && step.is_finite() {
        (-(step.log10().floor()) as i32).max(0) as usize
    } else {
        2
    };
    let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
    let s = format!("{v:.decimals$}");
    s.replacen('-', "\u{2212}", 1)
}

/// Tick step for a linear axis over [lo, hi] with about `target` ticks.
pub(crate) fn tick_step(lo: f64, hi: f64, target: usize) -> f64 {
    nice_step((hi - lo).abs() / target.max(1) as f64)
}

/// Ticks at multiples of a nice step within [lo, hi], about `target` of
/// them, and that step.
pub(crate) fn linear_ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
    let step = tick_step(lo, hi, target);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    let ticks = (first..=last).map(|k| k as f64 * step).collect();
    (ticks, step)
}

/// Nearest-rank percentile `q` in [0, 1] of sorted values.
pub(crate) fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_keeps_peaks_and_bounds_the_size() {
        let n = 30_001;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-4).collect();
        let mut y: Vec<f64> = t.iter().map(|t| (40.0 * t).sin()).collect();
        y[12_345] = 30.0; // a one-sample impact
        y[20_000] = -7.0;
        let e = envelope(&t, &y, 0.0, 3.0, 500);
        assert!(e.len() <= 2 * 502, "{}", e.len());
        assert!(e.contains(&(t[12_345], 30.0)));
        assert!(e.contains(&(t[20_000], -7.0)));
        assert!(e.windows(2).all(|w| w[0].0 < w[1].0), "time order kept");
        assert_eq!(e[0], (0.0, y[0]));
        assert_eq!(*e.last().unwrap(), (t[n - 1], y[n - 1]));
        // A window reaches one sample beyond each edge.
        let w = envelope(&t, &y, 1.0, 1.001, 500);
        assert_eq!(
            w.iter().filter(|p| p.0 < 1.0).count(),
            1,
            "one sample before"
        );
        assert_eq!(
            w.iter().filter(|p| p.0 > 1.001).count(),
            1,
            "one sample after"
        );
        let inside = t.iter().filter(|&&x| (1.0..=1.001).contains(&x)).count();
        assert_eq!(w.len(), inside + 2, "raw samples when few");
    }

    #[test]
    fn clipping_cuts_at_the_window_edges() {
        let pts = [(0.0, 0.0), (1.0, 2.0), (2.0, 0.0), (3.0, 0.5)];
        let pieces = clip_polyline(&pts, (0.0, 3.0), (0.0, 1.0));
        assert_eq!(pieces.len(), 2);
        assert_eq!(pieces[0], vec![(0.0, 0.0), (0.5, 1.0)]);
        assert_eq!(pieces[1], vec![(1.5, 1.0), (2.0, 0.0), (3.0, 0.5)]);
        // Entirely outside: nothing.
        assert!(clip_polyline(&[(0.0, 5.0), (1.0, 6.0)], (0.0, 1.0), (0.0, 1.0)).is_empty());
        // A segment crossing the whole window.
        let p = clip_polyline(&[(-1.0, 0.5), (2.0, 0.5)], (0.0, 1.0), (0.0, 1.0));
        assert_eq!(p, vec![vec![(0.0, 0.5), (1.0, 0.5)]]);
    }

    #[test]
    fn symlog_round_trips_and_ticks_at_decades() {
        let s = SymLog::for_values([-0.226, -33.0, 22.6, 2030.0]);
        assert_eq!(s.c, 0.01);
        for x in [-1e4, -0.3, 0.0, 0.02, 5.0, 1e5] {
            assert!((s.inv(s.fwd(x)) - x).abs() <= 1e-9 * x.abs().max(1.0));
        }
        assert!(s.fwd(-1e3) < s.fwd(-1e2) && s.fwd(1e2) < s.fwd(1e3));
        let ticks = s.ticks(-150.0, 0.5);
        assert_eq!(
            ticks,
            vec![-100.0, -10.0, -1.0, -0.1, -0.01, 0.0, 0.01, 0.1]
        );
        let (u0, u1) = s.range_with_zero([-2030.0 * 0.11]);
        assert!(u0 < s.fwd(-223.3) && u1 > 0.0);
    }

    #[test]
    fn labels() {
        assert_eq!(pow10_label(-1000.0), "\u{2212}10³");
        assert_eq!(pow10_label(10.0), "10");
        assert_eq!(pow10_label(1.0), "1");
        assert_eq!(pow10_label(0.01), "10⁻²");
        assert_eq!(pow10_label(0.0), "0");
        assert_eq!(pow10_label(250.0), "250");
        assert_eq!(linear_label(-0.5, 0.5), "\u{2212}0.5");
        assert_eq!(linear_label(1.0, 0.05), "1.00");
        assert_eq!(linear_label(20.0, 10.0), "20");
        assert_eq!(nice_step(0.23), 0.5);
        assert_eq!(nice_step(7.0), 10.0);
        assert_eq!(nice_step(2.0), 2.0);
    }

    #[test]
    fn linear_ticks_are_round_and_inside() {
        let (t, step) = linear_ticks(-0.13, 3.07, 8);
        assert_eq!(step, 0.5);
        assert_eq!(t.first().copied(), Some(0.0));
        assert_eq!(t.last().copied(), Some(3.0));
        assert_eq!(t.len(), 7);
    }

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert_eq!(percentile(&v, 1.0), 100.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert!(percentile(&[], 0.5).is_nan());
    }
}
