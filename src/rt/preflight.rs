//! The pre-flight check: before `flexlinkd` enables any output in real
//! time, its RT thread (already on SCHED_FIFO, its CPU and locked memory)
//! runs the periodic clock for a short while and measures its own wake-up
//! latency.
//!
//! The figure that decides is the **worst** wake-up latency (the max),
//! compared with the stale window, `supervisor.stale_cycles` control
//! periods: a single stall longer than that window is what latches the
//! STALE fault in a real run (the plant, stalled with the controller, sends
//! nothing for that long), so a machine that shows one such stall in the
//! first second will show more in an hour. p50, p99 and p99.9 are reported
//! beside it. On a shared VM without an RT kernel the max exceeds the
//! 10 kHz stale window (README.md, *Performance*, has one machine's
//! figures): `rt.preflight = "refuse"` then stops the daemon with exit
//! code 2 (a configuration or environment refusal, which the unit's
//! `RestartPreventExitStatus=2` does not restart), `"warn"` logs the
//! figures and starts anyway, `"off"` skips the check. Lockstep runs skip
//! it: the plant sets their pace.

use std::sync::atomic::{AtomicBool, Ordering};

use hdrhistogram::Histogram;

use crate::protocol::clock::{ClockError, PeriodicClock};

/// What the pre-flight check measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PreflightFigures {
    /// Wake-ups measured.
    pub samples: u64,
    /// Periods skipped after overruns.
    pub missed_periods: u64,
    /// Median wake-up latency [ns].
    pub p50_ns: u64,
    /// 99th percentile [ns].
    pub p99_ns: u64,
    /// 99.9th percentile [ns].
    pub p999_ns: u64,
    /// Worst wake-up latency [ns]: the figure compared with the limit.
    pub max_ns: u64,
    /// The stale window, `stale_cycles` × period [ns].
    pub limit_ns: u64,
}

impl PreflightFigures {
    /// Whether the worst wake-up latency exceeded the stale window.
    pub fn exceeded(&self) -> bool {
        self.max_ns > self.limit_ns
    }

    /// p50, p99, p99.9, max [ns], the order of the status fields.
    pub fn percentiles(&self) -> [u64; 4] {
        [self.p50_ns, self.p99_ns, self.p999_ns, self.max_ns]
    }
}

impl core::fmt::Display for PreflightFigures {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let us = |ns: u64| ns as f64 * 1e-3;
        write!(
            f,
            "{} wake-ups: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs \
             ({} periods missed); stale window {:.1} µs",
            self.samples,
            us(self.p50_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.max_ns),
            self.missed_periods,
            us(self.limit_ns)
        )
    }
}

/// Runs a periodic clock of `period_ns` on the calling thread for
/// `seconds` (stopping early when `stop` is set) and returns the wake-up
/// latency figures against `limit_ns`. Call it on the RT thread after its
/// set-up, before the loop: it allocates its histogram first.
pub fn measure(
    period_ns: u64,
    seconds: f64,
    limit_ns: u64,
    stop: &AtomicBool,
) -> Result<PreflightFigures, ClockError> {
    let Ok(mut hist) = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3) else {
        unreachable_hist()
    };
    let mut clock = PeriodicClock::new(period_ns)?;
    let n = ((seconds * 1e9) / period_ns as f64).ceil().max(1.0) as u64;
    let mut missed = 0u64;
    for _ in 0..n {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let tick = clock.wait_next();
        missed += tick.missed;
        hist.saturating_record(tick.latency_ns.max(1));
    }
    if hist.is_empty() {
        return Ok(PreflightFigures {
            limit_ns,
            ..PreflightFigures::default()
        });
    }
    Ok(PreflightFigures {
        samples: hist.len(),
        missed_periods: missed,
        p50_ns: hist.value_at_quantile(0.5),
        p99_ns: hist.value_at_quantile(0.99),
        p999_ns: hist.value_at_quantile(0.999),
        max_ns: hist.max(),
        limit_ns,
    })
}

/// hdrhistogram's constructors fail only for invalid bounds, which the
/// constants above are not.
#[cold]
fn unreachable_hist() -> ! {
    panic!("hdrhistogram rejected constant bounds")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measures_the_configured_number_of_wake_ups() {
        let stop = AtomicBool::new(false);
        let f = measure(1_000_000, 0.02, 5_000_000, &stop).unwrap();
        assert_eq!(f.samples, 20);
        assert!(f.p50_ns <= f.p99_ns && f.p99_ns <= f.p999_ns && f.p999_ns <= f.max_ns);
        assert_eq!(f.limit_ns, 5_000_000);
        assert_eq!(f.exceeded(), f.max_ns > 5_000_000);
        let text = f.to_string();
        assert!(text.starts_with("20 wake-ups: p50 "), "{text}");
    }

    #[test]
    fn a_stop_request_ends_it_early_and_zero_period_is_an_error() {
        let stop = AtomicBool::new(true);
        let f = measure(1_000_000, 5.0, 1, &stop).unwrap();
        assert_eq!(f.samples, 0);
        assert!(!f.exceeded());
        assert!(measure(0, 1.0, 1, &stop).is_err());
    }
}
