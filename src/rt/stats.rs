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
//! Recording is cheap (an index computation and an add); percentile queries
//! scan the counts array, a few µs, so [`RtStats::fill_status`] belongs at
//! the status rate (≈ 10 Hz), not in every cycle. [`RtStats::summary`]
//! returns plain numbers; formatting them ([`StatsSummary`]'s `Display`)
//! happens off the RT thread.

use hdrhistogram::Histogram;

use crate::protocol::{ControllerStatus, STATUS_PERCENTILES};

use super::clock::Tick;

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
    /// Tick number ([`Tick::cycle`]) of the worst wake-up latency.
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

/// Timing statistics of the RT loop; all storage is allocated in
/// [`RtStats::new`] and recording never allocates.
#[derive(Debug, Clone)]
pub struct RtStats {
    period_ns: u64,
    latency: Histogram<u64>,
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
    pub fn record_tick(&mut self, tick: &Tick) {
        self.ticks += 1;
        self.latency.saturating_record(tick.latency_ns);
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
    /// (max is the exact worst), `worst_latency_ns` and `worst_cycle`.
    /// Other fields are left alone. No allocation, but it scans the latency
    /// histogram (a few µs): call it at the status rate.
    pub fn fill_status(&self, status: &mut ControllerStatus) {
        status.cycles = self.ticks;
        status.overruns = self.missed_periods;
        let mut out = [0u64; STATUS_PERCENTILES];
        if !self.latency.is_empty() {
            let mut q = self.latency.value_at_quantiles([0.5, 0.99, 0.999]);
            out[0] = q.next().unwrap_or(0);
            out[1] = q.next().unwrap_or(0);
            out[2] = q.next().unwrap_or(0);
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

    fn tick(cycle: u64, woke: u64, latency: u64, missed: u64) -> Tick {
        Tick {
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
        assert!(close(st.latency_ns[0], 10_000));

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
        let s = RtStats::new(1000);
        let mut st = ControllerStatus {
            latency_ns: [9; STATUS_PERCENTILES],
            ..Default::default()
        };
        s.fill_status(&mut st);
        assert_eq!(st.latency_ns, [0; STATUS_PERCENTILES]);
        assert_eq!(s.summary().latency, Percentiles::default());
    }
}
