//! How a loop on either side of the link is paced, and how it waits.
//!
//! - [`Pacing`]: the two modes of the contract (`docs/protocol.md`):
//!   **lockstep**, one control period per command, deterministic (the
//!   simulator and the tests), and **real time**, absolute
//!   `CLOCK_MONOTONIC` deadlines at the control rate (hardware). The
//!   controller (`flexlinkd --lockstep`), the driver kit and the simulator
//!   all name the mode with this one enum.
//! - [`Backoff`]: how a lockstep loop waits for its peer. The peer usually
//!   answers within microseconds, so the wait spins first; on a loaded
//!   2-core machine the peer may need this very core, so it then yields,
//!   and a peer that stays silent (stopped, or not started) is waited for
//!   in short naps so that an idle loop does not burn a core. The two
//!   sides wait differently ([`BackoffPolicy::CONTROLLER`],
//!   [`BackoffPolicy::DRIVER`]): the controller answers every sample at
//!   once and naps briefly, a driver waits for a controller that may be
//!   slow to start.
//!
//! Neither allocates, locks or logs: both run inside the RT loops.

/// The two pacing modes of the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// One period per command (driver) or per measurement (controller);
    /// deterministic.
    Lockstep,
    /// Wall-clock paced at the control rate, against absolute deadlines.
    Realtime,
}

/// The three phases of a [`Backoff`]: how long each lasts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BackoffPolicy {
    /// Busy spins (`spin_loop`) before the first yield.
    pub spins: u32,
    /// At most this many yields (`sched_yield`) before the naps…
    pub yields: u32,
    /// …and at most this long a time of yielding [ns, `CLOCK_MONOTONIC`];
    /// `u64::MAX`: no time bound (then no clock is read).
    pub yield_for_ns: u64,
    /// One nap once both are spent [ns].
    pub nap_ns: u64,
}

impl BackoffPolicy {
    /// The controller waiting for a lockstep plant's answer: 2000 spins,
    /// 2000 yields, then 50 µs naps.
    pub const CONTROLLER: Self = Self {
        spins: 1_999,
        yields: 2_000,
        yield_for_ns: u64::MAX,
        nap_ns: 50_000,
    };

    /// A lockstep driver waiting for the next command: 200 spins, 2 ms of
    /// yields, then 200 µs naps.
    pub const DRIVER: Self = Self {
        spins: 200,
        yields: u32::MAX,
        yield_for_ns: 2_000_000,
        nap_ns: 200_000,
    };
}

/// A wait in three phases (spin, yield, nap), restarted by
/// [`Backoff::reset`] once the peer has answered.
#[derive(Debug, Clone)]
pub struct Backoff {
    policy: BackoffPolicy,
    spins: u32,
    yields: u32,
    /// When the first yield came [ns], if the policy bounds it in time.
    since_ns: Option<u64>,
}

/// Which phase one [`Backoff::wait`] was in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Waited {
    /// A busy spin.
    Spin,
    /// A yield of the CPU.
    Yield,
    /// A nap of [`BackoffPolicy::nap_ns`].
    Nap,
}

impl Backoff {
    /// A fresh wait under `policy`.
    pub const fn new(policy: BackoffPolicy) -> Self {
        Self {
            policy,
            spins: 0,
            yields: 0,
            since_ns: None,
        }
    }

    /// Starts over (the peer answered).
    pub fn reset(&mut self) {
        self.spins = 0;
        self.yields = 0;
        self.since_ns = None;
    }

    /// Waits once, in the phase the wait has reached, and says which.
    pub fn wait(&mut self) -> Waited {
        let phase = self.phase(crate::clock::now_ns);
        match phase {
            Waited::Spin => core::hint::spin_loop(),
            Waited::Yield => std::thread::yield_now(),
            Waited::Nap => std::thread::sleep(std::time::Duration::from_nanos(self.policy.nap_ns)),
        }
        phase
    }

    /// The phase of the next wait, counting it; `now` reads the clock
    /// (only while yielding under a time bound). Pure, for the tests.
    fn phase(&mut self, now: impl Fn() -> u64) -> Waited {
        if self.spins < self.policy.spins {
            self.spins += 1;
            return Waited::Spin;
        }
        if self.yields < self.policy.yields {
            let in_time = self.policy.yield_for_ns == u64::MAX || {
                let t = now();
                let since = *self.since_ns.get_or_insert(t);
                t.saturating_sub(since) < self.policy.yield_for_ns
            };
            if in_time {
                self.yields += 1;
                return Waited::Yield;
            }
        }
        Waited::Nap
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::cell::Cell;

    fn phases(b: &mut Backoff, n: usize, now: &Cell<u64>, step_ns: u64) -> Vec<Waited> {
        (0..n)
            .map(|_| {
                let p = b.phase(|| now.get());
                now.set(now.get() + step_ns);
                p
            })
            .collect()
    }

    #[test]
    fn the_controller_spins_then_yields_a_counted_number_of_times_then_naps() {
        let mut b = Backoff::new(BackoffPolicy::CONTROLLER);
        let now = Cell::new(0);
        let p = phases(&mut b, 4_100, &now, 1_000_000);
        assert!(p[..1_999].iter().all(|&w| w == Waited::Spin));
        assert!(p[1_999..3_999].iter().all(|&w| w == Waited::Yield));
        assert!(p[3_999..].iter().all(|&w| w == Waited::Nap));
    }

    #[test]
    fn the_driver_yields_for_two_milliseconds_then_naps_and_reset_starts_over() {
        let mut b = Backoff::new(BackoffPolicy::DRIVER);
        let now = Cell::new(5_000);
        // 1 µs per yield: 2000 yields fit in the 2 ms, the 2001st does not.
        let p = phases(&mut b, 200 + 2_001 + 3, &now, 1_000);
        assert!(p[..200].iter().all(|&w| w == Waited::Spin));
        assert!(p[200..2_200].iter().all(|&w| w == Waited::Yield));
        assert!(p[2_200..].iter().all(|&w| w == Waited::Nap));
        b.reset();
        assert_eq!(b.phase(|| now.get()), Waited::Spin);
    }

    #[test]
    fn a_wait_returns_its_phase() {
        let mut b = Backoff::new(BackoffPolicy {
            spins: 1,
            yields: 1,
            yield_for_ns: u64::MAX,
            nap_ns: 1,
        });
        assert_eq!(
            [b.wait(), b.wait(), b.wait()],
            [Waited::Spin, Waited::Yield, Waited::Nap]
        );
    }
}
