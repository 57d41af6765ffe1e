//! The clock of the contract, and the periodic clock of a real-time loop.
//!
//! Every `stamp_ns` and `deadline_ns` on the wire is `CLOCK_MONOTONIC` of
//! the host in nanoseconds, so the controller, the plant simulator and any
//! Rust driver read and sleep on this one clock ([`now_ns`],
//! [`sleep_until`]). Neither function allocates, locks or logs (both run in
//! the loops).
//!
//! [`PeriodicClock`] sleeps with `clock_nanosleep(CLOCK_MONOTONIC,
//! TIMER_ABSTIME)` to absolute deadlines `epoch + k·period`. Absolute
//! deadlines do not accumulate the error of relative sleeps, so the loop
//! never drifts from the epoch. When a cycle overruns (its work ends after
//! the next deadline has already passed), the clock does not try to catch
//! up with a burst of late cycles and it does not silently re-anchor: it
//! skips to the first deadline that still lies in the future, on the
//! original grid, and reports how many periods it skipped in
//! [`Wake::missed`]. (The driver kit catches up instead: a driver owes the
//! plant every period; the controller owes it only the newest command.)
//!
//! The arithmetic lives in the pure [`Schedule`] so that tests inject times
//! instead of asserting on the wall clock.

/// `CLOCK_MONOTONIC` now [ns] (since an arbitrary fixed point, typically
/// boot).
///
/// Costs one vDSO call; no allocation, no lock. Returns 0 only if the clock
/// is unavailable, which Linux never reports for `CLOCK_MONOTONIC`.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Sleeps until `deadline_ns` on `CLOCK_MONOTONIC` (absolute,
/// `clock_nanosleep(TIMER_ABSTIME)`), restarting on `EINTR`; returns at
/// once if the deadline has passed. A loop that computes each deadline
/// from its first one (never from the wake-up) does not drift.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be
        // null for TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number instead of setting errno.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// What one call of [`PeriodicClock::wait_next`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wake {
    /// The wake number: 0 for the first wake, +1 per wake (skipped periods
    /// do not count as wakes).
    pub cycle: u64,
    /// The deadline the clock slept to [ns, `CLOCK_MONOTONIC`]; always
    /// `epoch + k·period` for an integer k.
    pub planned_ns: u64,
    /// When the thread actually woke [ns, `CLOCK_MONOTONIC`].
    pub woke_ns: u64,
    /// Wake-up latency `woke_ns − planned_ns` [ns], saturating at 0.
    pub latency_ns: u64,
    /// Whole periods skipped just before this wake because the previous
    /// cycle overran; 0 on time.
    pub missed: u64,
}

/// The deadline grid of a periodic loop: deadline k is `epoch + k·period`.
///
/// Pure arithmetic, no clock: the caller passes the current time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    epoch_ns: u64,
    period_ns: u64,
    /// Index of the next deadline to sleep to.
    next_index: u64,
}

/// The next deadline chosen by [`Schedule::advance`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Planned {
    /// The deadline index k.
    pub index: u64,
    /// The deadline `epoch + k·period` [ns].
    pub deadline_ns: u64,
    /// Deadlines skipped because they had already passed at `now`.
    pub missed: u64,
}

impl Schedule {
    /// A grid whose first deadline (index 0) is `epoch_ns`.
    ///
    /// `period_ns` must be > 0; [`PeriodicClock::new`] checks it.
    pub const fn new(epoch_ns: u64, period_ns: u64) -> Self {
        Self {
            epoch_ns,
            period_ns,
            next_index: 0,
        }
    }

    /// The epoch (deadline 0) [ns].
    pub const fn epoch_ns(&self) -> u64 {
        self.epoch_ns
    }

    /// The period [ns].
    pub const fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Deadline k [ns], saturating at `u64::MAX`.
    pub const fn deadline(&self, index: u64) -> u64 {
        self.epoch_ns
            .saturating_add(index.saturating_mul(self.period_ns))
    }

    /// Picks the deadline to sleep to, given the time `now_ns`, and moves
    /// past it.
    ///
    /// If the pending deadline is still in the future (or exactly now), it
    /// is taken and nothing is missed. Otherwise the first deadline strictly
    /// after `now_ns` on the same grid is taken, and every deadline between
    /// them counts as missed. The phase relative to the epoch is therefore
    /// kept whatever happens.
    pub fn advance(&mut self, now_ns: u64) -> Planned {
        let pending = self.next_index;
        let index = if self.deadline(pending) >= now_ns {
            pending
        } else {
            // First k with epoch + k·period > now: floor((now − epoch)/period) + 1.
            let since = now_ns - self.epoch_ns;
            (since / self.period_ns + 1).max(pending)
        };
        self.next_index = index.saturating_add(1);
        Planned {
            index,
            deadline_ns: self.deadline(index),
            missed: index - pending,
        }
    }
}

/// Why a [`PeriodicClock`] could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockError {
    /// The period was 0 ns.
    ZeroPeriod,
}

impl core::fmt::Display for ClockError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::ZeroPeriod => write!(f, "clock period is 0 ns: expected > 0"),
        }
    }
}

impl std::error::Error for ClockError {}

/// A periodic clock that sleeps to absolute `CLOCK_MONOTONIC` deadlines.
#[derive(Debug, Clone)]
pub struct PeriodicClock {
    schedule: Schedule,
    cycle: u64,
    overruns: u64,
    missed_total: u64,
}

impl PeriodicClock {
    /// A clock with period `period_ns` whose first deadline is one period
    /// from now.
    pub fn new(period_ns: u64) -> Result<Self, ClockError> {
        Self::starting_at(now_ns().saturating_add(period_ns), period_ns)
    }

    /// A clock with period `period_ns` whose first deadline is `epoch_ns`
    /// [ns, `CLOCK_MONOTONIC`].
    pub fn starting_at(epoch_ns: u64, period_ns: u64) -> Result<Self, ClockError> {
        if period_ns == 0 {
            return Err(ClockError::ZeroPeriod);
        }
        Ok(Self {
            schedule: Schedule::new(epoch_ns, period_ns),
            cycle: 0,
            overruns: 0,
            missed_total: 0,
        })
    }

    /// The period for a loop rate [Hz], rounded to the nearest ns.
    ///
    /// Returns `None` unless `rate_hz` is finite and in (0, 1e9].
    pub fn period_for_rate(rate_hz: f64) -> Option<u64> {
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1e9) {
            return None;
        }
        Some((1e9 / rate_hz).round() as u64)
    }

    /// The period [ns].
    pub fn period_ns(&self) -> u64 {
        self.schedule.period_ns()
    }

    /// The epoch (deadline 0) [ns, `CLOCK_MONOTONIC`].
    pub fn epoch_ns(&self) -> u64 {
        self.schedule.epoch_ns()
    }

    /// Wakes that followed an overrun (each skipped at least one period).
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Periods skipped in total.
    pub fn missed_periods(&self) -> u64 {
        self.missed_total
    }

    /// Sleeps until the next deadline and returns what happened.
    ///
    /// No allocation, no formatting; one `clock_gettime` before and after
    /// the sleep. The sleep is restarted to the same absolute deadline if a
    /// signal interrupts it.
    pub fn wait_next(&mut self) -> Wake {
        let planned = self.schedule.advance(now_ns());
        sleep_until(planned.deadline_ns);
        let woke_ns = now_ns();
        let wake = Wake {
            cycle: self.cycle,
            planned_ns: planned.deadline_ns,
            woke_ns,
            latency_ns: woke_ns.saturating_sub(planned.deadline_ns),
            missed: planned.missed,
        };
        self.cycle += 1;
        if planned.missed > 0 {
            self.overruns += 1;
            self.missed_total += planned.missed;
        }
        wake
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_moves_forward_and_a_past_deadline_returns_at_once() {
        let a = now_ns();
        sleep_until(a.saturating_sub(1_000_000));
        sleep_until(a + 1_000_000);
        let b = now_ns();
        assert!(
            b >= a + 1_000_000,
            "slept until {b}, deadline {}",
            a + 1_000_000
        );
    }

    const P: u64 = 100_000; // 10 kHz

    #[test]
    fn on_time_takes_consecutive_deadlines() {
        let mut s = Schedule::new(1_000_000, P);
        for k in 0..5 {
            // Work ends well before the next deadline.
            let now = 1_000_000 + k * P - 40_000;
            let p = s.advance(now);
            assert_eq!(p.index, k);
            assert_eq!(p.deadline_ns, 1_000_000 + k * P);
            assert_eq!(p.missed, 0);
        }
    }

    #[test]
    fn exactly_at_deadline_is_not_missed() {
        let mut s = Schedule::new(0, P);
        assert_eq!(s.advance(0).missed, 0);
        let p = s.advance(P);
        assert_eq!((p.index, p.missed), (1, 0));
    }

    #[test]
    fn overrun_skips_to_first_future_deadline_on_the_grid() {
        let epoch = 5_000_000;
        let mut s = Schedule::new(epoch, P);
        assert_eq!(s.advance(epoch - 10).index, 0);
        // Cycle 0 overran: its work ended 2.5 periods after deadline 0, so
        // deadlines 1 and 2 have passed; deadline 3 is the first in the future.
        let p = s.advance(epoch + 2 * P + P / 2);
        assert_eq!(p.index, 3);
        assert_eq!(p.missed, 2);
        assert_eq!(p.deadline_ns, epoch + 3 * P);
        // Phase kept: the next one is the very next grid point.
        let p = s.advance(epoch + 3 * P + 10);
        assert_eq!((p.index, p.missed, p.deadline_ns), (4, 0, epoch + 4 * P));
    }

    #[test]
    fn now_just_past_a_deadline_skips_that_one() {
        let mut s = Schedule::new(0, P);
        s.advance(0);
        // One ns late for deadline 1: it is gone, take deadline 2.
        let p = s.advance(P + 1);
        assert_eq!((p.index, p.missed), (2, 1));
    }

    #[test]
    fn long_stall_counts_every_skipped_period_and_never_drifts() {
        let mut s = Schedule::new(0, P);
        s.advance(0);
        let p = s.advance(1_000 * P + 7);
        assert_eq!(p.index, 1_001);
        assert_eq!(p.missed, 1_000);
        assert_eq!(p.deadline_ns % P, 0);
    }

    #[test]
    fn deadlines_in_the_far_future_wait() {
        // Before the epoch: the first deadline is the epoch itself.
        let mut s = Schedule::new(10 * P, P);
        let p = s.advance(0);
        assert_eq!((p.index, p.deadline_ns, p.missed), (0, 10 * P, 0));
    }

    #[test]
    fn period_for_rate() {
        assert_eq!(PeriodicClock::period_for_rate(10_000.0), Some(100_000));
        assert_eq!(PeriodicClock::period_for_rate(3.0), Some(333_333_333));
        assert_eq!(PeriodicClock::period_for_rate(0.0), None);
        assert_eq!(PeriodicClock::period_for_rate(f64::NAN), None);
        assert_eq!(
            PeriodicClock::starting_at(0, 0).err(),
            Some(ClockError::ZeroPeriod)
        );
    }

    #[test]
    fn clock_wakes_are_on_the_grid() {
        // Behavioural, not a timing bound: whatever the machine does, every
        // wake lies on the grid, never before its deadline, and skipped
        // periods add up.
        let period = 200_000;
        let mut c = PeriodicClock::new(period).unwrap();
        let epoch = c.epoch_ns();
        let mut skipped = 0;
        for i in 0..20 {
            let t = c.wait_next();
            assert_eq!(t.cycle, i);
            assert_eq!((t.planned_ns - epoch) % period, 0);
            assert!(t.woke_ns >= t.planned_ns);
            assert_eq!(t.latency_ns, t.woke_ns - t.planned_ns);
            skipped += t.missed;
            assert_eq!((t.planned_ns - epoch) / period, i + skipped);
        }
        assert_eq!(c.missed_periods(), skipped);
        assert!(now_ns() > epoch);
    }
}
