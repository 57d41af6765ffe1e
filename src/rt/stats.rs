//! Timing statistics of the control loop, kept without allocation.
//!
//! Choice: [`hdrhistogram`] with fixed bounds 1 ns … 1 s and 3 significant
//! figures, auto-resize off. It gives every percentile to within 0.1 % of
//! the value over nine decades, which a hand-rolled log-linear bucket table
//! would only match by re-implementing it; its counts array (≈ 160 KiB per
//! histogram) is allocated once in [`RtStats::new`], and with auto-resize
//! off `saturating_record` only increments a counter (values above 1 s are
//! clamped to 1 s, which still counts as a miss). The test binary
//! `tests/counting_alloc.rs` checks that recording never allocates.
//!
//! Recording is cheap (an index computation and an add), but an
//! hdrhistogram percentile query scans the whole counts array, which on a
//! 10 kHz cycle's budget is more than its slack (the figures of one machine
//! are in README.md, *Performance*). So the status percentiles come from a
//! [`QuantileTracker`] instead: a fixed log-linear histogram (64 buckets per
//! octave, ≤ 1.6 % bucket width) with one cursor per tracked quantile that
//! moves with the distribution, so [`RtStats::fill_status`] costs a few
//! cursor steps and may run on the RT thread at the status rate.
//! [`RtStats::summary`] uses the 3-figure hdrhistograms; it returns plain
//! numbers, and formatting them ([`StatsSummary`]'s `Display`) happens off
//! the RT thread.

use hdrhistogram::Histogram;

use crate::protocol::{ControllerStatus, STATUS_PERCENTILES};

use crate::protocol::clock::Wake;

/// Highest value the histograms resolve [ns]; larger values are clamped.
pub const HISTOGRAM_MAX_NS: u64 = 1_000_000_000;
/// Significant decimal figures of the histograms.
pub const HISTOGRAM_SIGFIG: u8 = 3;

/// The measured durations of the three phases of one cycle [ns].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PhaseTimes {
    /// Reading the measurement (IO receive) [ns].
    pub read_ns: u64,
    /// Supervisor and control laws [ns].
    pub compute_ns: u64,
    /// Writing the command (IO send) [ns].
    pub write_ns: u64,
}

impl PhaseTimes {
    /// read + compute + write [ns].
    pub fn busy_ns(&self) -> u64 {
        self.read_ns
            .saturating_add(self.compute_ns)
            .saturating_add(self.write_ns)
    }
}

/// Percentiles of one histogram [ns].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample [ns] (to histogram resolution).
    pub min: u64,
    /// Mean [ns].
    pub mean: f64,
    /// Median [ns].
    pub p50: u64,
    /// 99th percentile [ns].
    pub p99: u64,
    /// 99.9th percentile [ns].
    pub p999: u64,
    /// Largest sample [ns] (to histogram resolution).
    pub max: u64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let mut q = h.value_at_quantiles([0.5, 0.99, 0.999]);
        let p50 = q.next().unwrap_or(0);
        let p99 = q.next().unwrap_or(0);
        let p999 = q.next().unwrap_or(0);
        Self {
            count: h.len(),
            min: h.min(),
            mean: h.mean(),
            p50,
            p99,
            p999,
            max: h.max(),
        }
    }
}

/// All timing statistics of a run, as plain numbers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StatsSummary {
    /// Nominal period [ns].
    pub period_ns: u64,
    /// Ticks recorded.
    pub ticks: u64,
    /// Ticks that followed an overrun.
    pub overruns: u64,
    /// Periods skipped in total.
    pub missed_periods: u64,
    /// Exact worst wake-up latency [ns].
    pub worst_latency_ns: u64,
    /// Tick number ([`Wake::cycle`]) of the worst wake-up latency.
    pub worst_cycle: u64,
    /// Wake-up latency, woke − planned [ns].
    pub latency: Percentiles,
    /// Wake-to-wake interval [ns].
    pub period: Percentiles,
    /// Read phase [ns].
    pub read: Percentiles,
    /// Compute phase [ns].
    pub compute: Percentiles,
    /// Write phase [ns].
    pub write: Percentiles,
    /// read + compute + write [ns].
    pub busy: Percentiles,
}

impl core::fmt::Display for StatsSummary {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let us = |ns: u64| ns as f64 * 1e-3;
        writeln!(
            f,
            "RT timing: {} ticks at period {:.1} µs, {} overruns, {} periods missed, \
             worst latency {:.1} µs at cycle {}",
            self.ticks,
            us(self.period_ns),
            self.overruns,
            self.missed_periods,
            us(self.worst_latency_ns),
            self.worst_cycle
        )?;
        writeln!(
            f,
            "  {:<9} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}  [µs]",
            "", "min", "mean", "p50", "p99", "p99.9", "max"
        )?;
        for (name, p) in [
            ("latency", &self.latency),
            ("period", &self.period),
            ("read", &self.read),
            ("compute", &self.compute),
            ("write", &self.write),
            ("busy", &self.busy),
        ] {
            writeln!(
                f,
                "  {:<9} {:>10.2} {:>10.2} {:>10.2} {:>10.2} {:>10.2} {:>10.2}",
                name,
                us(p.min),
                p.mean * 1e-3,
                us(p.p50),
                us(p.p99),
                us(p.p999),
                us(p.max)
            )?;
        }
        Ok(())
    }
}

/// Sub-buckets per octave of a [`QuantileTracker`] (bucket width ≤ 1/64).
const SUB: u64 = 64;
const SUB_BITS: u32 = 6;
/// Highest octave: values ≥ 2³¹ ns (≈ 2.1 s) share the last bucket.
const TOP_OCTAVE: u32 = 30;
/// Number of buckets of a [`QuantileTracker`], the overflow bucket
/// (values ≥ 2³¹ ns) last.
pub const TRACKER_BUCKETS: usize = (SUB + (TOP_OCTAVE - SUB_BITS + 1) as u64 * SUB) as usize + 1;

/// The quantiles a [`QuantileTracker`] follows: p50, p99, p99.9.
pub const TRACKED_QUANTILES: [f64; 3] = [0.5, 0.99, 0.999];

/// Percentiles at O(1) amortised cost per query, for the RT thread.
///
/// A fixed log-linear histogram: values below 64 ns have 1 ns buckets,
/// above that each octave has 64 buckets, so a bucket is at most 1/64
/// (1.6 %) of its value wide; values ≥ 2³¹ ns go to the last bucket. For
/// each of [`TRACKED_QUANTILES`] it keeps a cursor — a bucket index and the
/// count of samples at or below it — which `record` keeps exact and
/// `quantiles` moves to the target rank. Between two queries the cursors
/// move only as far as the distribution shifted, typically zero or one
/// bucket. A query returns each bucket's upper edge, like hdrhistogram's
/// `highest_equivalent`. Storage is an inline array (13 KiB); nothing
/// allocates.
#[derive(Debug, Clone)]
pub struct QuantileTracker {
    counts: [u64; TRACKER_BUCKETS],
    total: u64,
    /// Per tracked quantile: (bucket index, samples in buckets 0..=index).
    cursors: [(usize, u64); 3],
}

impl Default for QuantileTracker {
    fn default() -> Self {
        Self::new()
    }
}

impl QuantileTracker {
    /// An empty tracker.
    pub const fn new() -> Self {
        Self {
            counts: [0; TRACKER_BUCKETS],
            total: 0,
            cursors: [(0, 0); 3],
        }
    }

    /// The bucket of a value [ns].
    pub const fn bucket(value: u64) -> usize {
        if value < SUB {
            return value as usize;
        }
        let octave = 63 - value.leading_zeros();
        if octave > TOP_OCTAVE {
            return TRACKER_BUCKETS - 1;
        }
        let shift = octave - SUB_BITS;
        let sub = (value >> shift) & (SUB - 1);
        (SUB + (shift as u64) * SUB + sub) as usize
    }

    /// The largest value [ns] that falls in `bucket` (`u64::MAX` for the
    /// last).
    pub const fn upper_edge(bucket: usize) -> u64 {
        if bucket < SUB as usize {
            return bucket as u64;
        }
        if bucket >= TRACKER_BUCKETS - 1 {
            return u64::MAX;
        }
        let b = bucket as u64 - SUB;
        let shift = b / SUB;
        let sub = b % SUB;
        ((SUB + sub) << shift) + (1 << shift) - 1
    }

    /// Records one value [ns]. A few compares; RT-safe.
    #[inline]
    pub fn record(&mut self, value: u64) {
        let j = Self::bucket(value);
        self.counts[j] += 1;
        self.total += 1;
        for c in &mut self.cursors {
            if j <= c.0 {
                c.1 += 1;
            }
        }
    }

    /// Samples recorded.
    pub fn len(&self) -> u64 {
        self.total
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// p50, p99, p99.9 [ns] as bucket upper edges; zeros when empty.
    /// Moves the cursors (hence `&mut`); no allocation.
    pub fn quantiles(&mut self) -> [u64; 3] {
        let mut out = [0; 3];
        if self.total == 0 {
            return out;
        }
        for (k, q) in TRACKED_QUANTILES.iter().enumerate() {
            // The rank hdrhistogram uses: ceil(q·n), at least 1.
            let target = ((q * self.total as f64).ceil() as u64).clamp(1, self.total);
            let (mut i, mut cum) = self.cursors[k];
            while cum < target {
                i += 1;
                cum += self.counts[i];
            }
            while i > 0 && cum - self.counts[i] >= target {
                cum -= self.counts[i];
                i -= 1;
            }
            self.cursors[k] = (i, cum);
            out[k] = Self::upper_edge(i);
        }
        out
    }

    /// Forgets everything; no allocation.
    pub fn reset(&mut self) {
        *self = Self::new();
    }
}

/// Timing statistics of the RT loop; all storage is allocated in
/// [`RtStats::new`] and recording never allocates.
#[derive(Debug, Clone)]
pub struct RtStats {
    period_ns: u64,
    latency: Histogram<u64>,
    status_latency: QuantileTracker,
    period: Histogram<u64>,
    read: Histogram<u64>,
    compute: Histogram<u64>,
    write: Histogram<u64>,
    busy: Histogram<u64>,
    ticks: u64,
    overruns: u64,
    missed_periods: u64,
    worst_latency_ns: u64,
    worst_cycle: u64,
    last_woke_ns: Option<u64>,
}

fn histogram() -> Histogram<u64> {
    // The bounds are constants that satisfy the crate's rules
    // (1 ≤ low, high ≥ 2·low, sigfig ≤ 5), so creation cannot fail.
    Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, HISTOGRAM_SIGFIG)
        .expect("constant histogram bounds are valid")
}

impl RtStats {
    /// Empty statistics for a loop with nominal period `period_ns`.
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            latency: histogram(),
            status_latency: QuantileTracker::new(),
            period: histogram(),
            read: histogram(),
            compute: histogram(),
            write: histogram(),
            busy: histogram(),
            ticks: 0,
            overruns: 0,
            missed_periods: 0,
            worst_latency_ns: 0,
            worst_cycle: 0,
            last_woke_ns: None,
        }
    }

    /// Records one clock tick: its wake-up latency, the interval since the
    /// previous tick's wake-up, and any skipped periods. RT-safe.
    #[inline]
    pub fn record_tick(&mut self, tick: &Wake) {
        self.ticks += 1;
        self.latency.saturating_record(tick.latency_ns);
        self.status_latency.record(tick.latency_ns);
        if self.ticks == 1 || tick.latency_ns > self.worst_latency_ns {
            self.worst_latency_ns = tick.latency_ns;
            self.worst_cycle = tick.cycle;
        }
        if let Some(last) = self.last_woke_ns {
            self.period
                .saturating_record(tick.woke_ns.saturating_sub(last));
        }
        self.last_woke_ns = Some(tick.woke_ns);
        if tick.missed > 0 {
            self.overruns += 1;
            self.missed_periods += tick.missed;
        }
    }

    /// Records the phase durations of one cycle. RT-safe.
    #[inline]
    pub fn record_phases(&mut self, phases: &PhaseTimes) {
        self.read.saturating_record(phases.read_ns);
        self.compute.saturating_record(phases.compute_ns);
        self.write.saturating_record(phases.write_ns);
        self.busy.saturating_record(phases.busy_ns());
    }

    /// Ticks recorded so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Ticks that followed an overrun.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Periods skipped in total.
    pub fn missed_periods(&self) -> u64 {
        self.missed_periods
    }

    /// The exact worst wake-up latency [ns] and its tick number.
    pub fn worst_latency(&self) -> (u64, u64) {
        (self.worst_latency_ns, self.worst_cycle)
    }

    /// Fills the timing fields of a status sample: `cycles` (ticks),
    /// `overruns` (periods skipped), `latency_ns` = [p50, p99, p99.9, max]
    /// (percentiles from the [`QuantileTracker`], ≤ 1.6 % bucket width; max
    /// is the exact worst), `worst_latency_ns` and `worst_cycle`. Other
    /// fields are left alone. RT-safe: no allocation, a few cursor steps.
    pub fn fill_status(&mut self, status: &mut ControllerStatus) {
        status.cycles = self.ticks;
        status.overruns = self.missed_periods;
        let mut out = [0u64; STATUS_PERCENTILES];
        if !self.status_latency.is_empty() {
            let q = self.status_latency.quantiles();
            out[..3].copy_from_slice(&q);
            out[3] = self.worst_latency_ns;
        }
        status.latency_ns = out;
        status.worst_latency_ns = self.worst_latency_ns;
        status.worst_cycle = self.worst_cycle;
    }

    /// All statistics as plain numbers (no allocation; format them off the
    /// RT thread).
    pub fn summary(&self) -> StatsSummary {
        StatsSummary {
            period_ns: self.period_ns,
            ticks: self.ticks,
            overruns: self.overruns,
            missed_periods: self.missed_periods,
            worst_latency_ns: self.worst_latency_ns,
            worst_cycle: self.worst_cycle,
            latency: Percentiles::of(&self.latency),
            period: Percentiles::of(&self.period),
            read: Percentiles::of(&self.read),
            compute: Percentiles::of(&self.compute),
            write: Percentiles::of(&self.write),
            busy: Percentiles::of(&self.busy),
        }
    }

    /// Forgets everything recorded (e.g. after a warm-up), keeping the
    /// storage. No allocation.
    pub fn reset(&mut self) {
        for h in [
            &mut self.latency,
            &mut self.period,
            &mut self.read,
            &mut self.compute,
            &mut self.write,
            &mut self.busy,
        ] {
            h.reset();
        }
        self.status_latency.reset();
        self.ticks = 0;
        self.overruns = 0;
        self.missed_periods = 0;
        self.worst_latency_ns = 0;
        self.worst_cycle = 0;
        self.last_woke_ns = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(cycle: u64, woke: u64, latency: u64, missed: u64) -> Wake {
        Wake {
            cycle,
            planned_ns: woke - latency,
            woke_ns: woke,
            latency_ns: latency,
            missed,
        }
    }

    #[test]
    fn percentiles_worst_and_overruns() {
        let p = 100_000;
        let mut s = RtStats::new(p);
        // 1000 ticks: latency 10 µs except one 500 µs spike at cycle 700,
        // which came after a 2-period skip.
        let mut woke = 1_000_000;
        for c in 0..1000u64 {
            let (lat, missed) = if c == 700 { (500_000, 2) } else { (10_000, 0) };
            woke += p * (1 + missed);
            s.record_tick(&tick(c, woke, lat, missed));
            s.record_phases(&PhaseTimes {
                read_ns: 2_000,
                compute_ns: 20_000,
                write_ns: 3_000,
            });
        }
        let sum = s.summary();
        assert_eq!(sum.ticks, 1000);
        assert_eq!(sum.overruns, 1);
        assert_eq!(sum.missed_periods, 2);
        assert_eq!((sum.worst_latency_ns, sum.worst_cycle), (500_000, 700));
        // 3 significant figures: within 0.1 %.
        let close = |a: u64, b: u64| (a as f64 - b as f64).abs() <= b as f64 * 1e-3;
        assert!(close(sum.latency.p50, 10_000));
        assert!(close(sum.latency.p99, 10_000));
        assert!(close(sum.latency.p999, 10_000));
        assert!(close(sum.latency.max, 500_000));
        assert_eq!(sum.period.count, 999);
        assert!(close(sum.period.p50, p));
        assert!(close(sum.period.max, 3 * p));
        assert!(close(sum.busy.p50, 25_000));
        assert!(close(sum.compute.max, 20_000));

        let mut st = ControllerStatus::default();
        s.fill_status(&mut st);
        assert_eq!(st.cycles, 1000);
        assert_eq!(st.overruns, 2);
        assert_eq!(st.worst_latency_ns, 500_000);
        assert_eq!(st.worst_cycle, 700);
        assert_eq!(st.latency_ns[3], 500_000);
        // Tracker buckets are ≤ 1/64 wide.
        assert!(st.latency_ns[0] >= 10_000 && st.latency_ns[0] < 10_000 + 10_000 / 64 + 1);

        let text = sum.to_string();
        assert!(text.contains("1000 ticks"), "{text}");
        assert!(
            text.contains("worst latency 500.0 µs at cycle 700"),
            "{text}"
        );

        s.reset();
        assert_eq!(s.summary().latency.count, 0);
        assert_eq!(s.ticks(), 0);
    }

    #[test]
    fn p999_sees_the_tail() {
        let mut s = RtStats::new(1000);
        for c in 0..10_000u64 {
            // 0.5 % of ticks are slow: p99 is fast, p99.9 is slow.
            let lat = if c % 200 == 0 { 80_000 } else { 5_000 };
            s.record_tick(&tick(c, 1_000_000 + c * 1000, lat, 0));
        }
        let l = s.summary().latency;
        assert!(l.p99 < 6_000, "{l:?}");
        assert!(l.p999 > 79_000, "{l:?}");
    }

    #[test]
    fn out_of_range_values_clamp() {
        let mut s = RtStats::new(1000);
        s.record_tick(&tick(0, 10_000_000_000, 5_000_000_000, 0));
        s.record_tick(&tick(1, 10_000_001_000, 0, 0));
        let l = s.summary().latency;
        assert_eq!(l.count, 2);
        assert!(l.max >= HISTOGRAM_MAX_NS);
        // The exact worst is kept outside the histogram.
        assert_eq!(s.worst_latency(), (5_000_000_000, 0));
    }

    #[test]
    fn empty_status_is_zero() {
        let mut s = RtStats::new(1000);
        let mut st = ControllerStatus {
            latency_ns: [9; STATUS_PERCENTILES],
            ..Default::default()
        };
        s.fill_status(&mut st);
        assert_eq!(st.latency_ns, [0; STATUS_PERCENTILES]);
        assert_eq!(s.summary().latency, Percentiles::default());
    }

    #[test]
    fn tracker_buckets_tile_the_line() {
        // Every value lies in its bucket, buckets are contiguous and at most
        // 1/64 of their value wide.
        let mut prev_edge = None;
        for b in 0..TRACKER_BUCKETS - 1 {
            let hi = QuantileTracker::upper_edge(b);
            let lo = prev_edge.map_or(0, |e: u64| e + 1);
            assert_eq!(QuantileTracker::bucket(lo), b);
            assert_eq!(QuantileTracker::bucket(hi), b);
            assert!(
                (hi - lo) as f64 <= (lo.max(1)) as f64 / 64.0 + 1e-9 || hi == lo,
                "{b}"
            );
            prev_edge = Some(hi);
        }
        assert_eq!(QuantileTracker::bucket(u64::MAX), TRACKER_BUCKETS - 1);
        assert_eq!(QuantileTracker::bucket(1 << 31), TRACKER_BUCKETS - 1);
        assert_eq!(QuantileTracker::bucket((1 << 31) - 1), TRACKER_BUCKETS - 2);
    }

    /// Reference: the rank-ceil(q·n) order statistic of the samples.
    fn exact(sorted: &[u64], q: f64) -> u64 {
        let n = sorted.len() as u64;
        let rank = ((q * n as f64).ceil() as u64).clamp(1, n);
        sorted[(rank - 1) as usize]
    }

    #[test]
    fn tracker_matches_exact_quantiles_while_the_distribution_moves() {
        let mut t = QuantileTracker::new();
        let mut all = Vec::new();
        let mut x: u64 = 12345;
        for phase in 0..4u64 {
            for i in 0..5_000u64 {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                // Shifting distributions: small, then large, then mixed tails.
                let v = match phase {
                    0 => 2_000 + (x >> 33) % 3_000,
                    1 => 200_000 + (x >> 33) % 100_000,
                    2 => {
                        if i % 100 == 0 {
                            5_000_000
                        } else {
                            10 + (x >> 40) % 50
                        }
                    }
                    _ => (x >> 20) % 3_000_000_000,
                };
                t.record(v);
                all.push(v);
                if i % 997 == 0 {
                    let mut sorted = all.clone();
                    sorted.sort_unstable();
                    let got = t.quantiles();
                    for (k, q) in TRACKED_QUANTILES.iter().enumerate() {
                        let e = exact(&sorted, *q);
                        let b = QuantileTracker::bucket(e);
                        // Exactly the bucket of the true order statistic.
                        assert_eq!(
                            got[k],
                            QuantileTracker::upper_edge(b),
                            "phase {phase} q {q}"
                        );
                    }
                }
            }
        }
        assert_eq!(t.len(), 20_000);
        t.reset();
        assert_eq!(t.quantiles(), [0; 3]);
    }
}
