//! The command watchdog (`docs/protocol.md` §6).
//!
//! A real piezo amplifier or motor drive with a digital command input drops
//! to zero output when its commands stop: a crashed or stalled controller
//! must not leave 200 V on the plates or torque on the joint. Rules (time
//! in ns on the driver's period schedule — `CLOCK_MONOTONIC` in real time —
//! injected by the caller, so the rules are tested without sleeping):
//! - it is armed by the first command; before that the outputs are safe
//!   anyway and it never trips;
//! - the controller counts as alive up to the start of the last period for
//!   which a new command was heard ([`Watchdog::feed`]);
//! - a period is driven only if it *ends* no later than the timeout after
//!   that instant; otherwise the watchdog trips for it ([`Watchdog::check`]),
//!   and the driver zeroes the outputs and flags `WATCHDOG_TRIPPED`. So the
//!   outputs follow a dead controller's last command for at most the
//!   timeout, which is always below [`MAX_WATCHDOG_TIMEOUT_NS`] (10 ms),
//!   whatever the rate and however late a driver wakes up: a late wake-up
//!   checks every period it catches up on. This needs a timeout of at
//!   least one period ([`crate::Timing`] checks it);
//! - every trip is counted ([`Watchdog::trips`], published as
//!   `Measurement::watchdog_trips`);
//! - it clears on the next new command, which is applied at once.
//!
//! In lockstep the plant advances only per command, so it never runs
//! without one; the kit does not arm the watchdog there.

use flexlink_protocol::MAX_WATCHDOG_TIMEOUT_NS;

/// The command watchdog.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: u64,
    last_heard_ns: Option<u64>,
    tripped: bool,
    trips: u64,
}

impl Watchdog {
    /// A watchdog with `timeout_ns`, or `None` unless 0 < timeout <
    /// [`MAX_WATCHDOG_TIMEOUT_NS`] (the protocol's bound).
    pub fn new(timeout_ns: u64) -> Option<Self> {
        (timeout_ns > 0 && timeout_ns < MAX_WATCHDOG_TIMEOUT_NS).then_some(Self {
            timeout_ns,
            last_heard_ns: None,
            tripped: false,
            trips: 0,
        })
    }

    /// The timeout [ns].
    pub fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    /// The controller was heard for the period starting at
    /// `period_start_ns`: re-arm and clear any trip.
    pub fn feed(&mut self, period_start_ns: u64) {
        self.last_heard_ns = Some(period_start_ns);
        self.tripped = false;
    }

    /// Whether the outputs must be safe at `at_ns`: it trips once `at_ns`
    /// is more than the timeout after the controller was last heard, and
    /// stays tripped until [`Self::feed`]. Returns `true` on the call that
    /// trips it as well.
    pub fn check_at(&mut self, at_ns: u64) -> bool {
        if let Some(last) = self.last_heard_ns
            && !self.tripped
            && at_ns.saturating_sub(last) > self.timeout_ns
        {
            self.tripped = true;
            self.trips += 1;
        }
        self.tripped
    }

    /// Whether the period [`period_start_ns`, `period_start_ns + period_ns`]
    /// runs with the outputs safe: it does once it would end more than the
    /// timeout after the controller was last heard.
    pub fn check(&mut self, period_start_ns: u64, period_ns: u64) -> bool {
        self.check_at(period_start_ns.saturating_add(period_ns))
    }

    /// The first instant at which it trips if no command comes [ns], or
    /// `None` if it is not armed or already tripped.
    pub fn expiry_ns(&self) -> Option<u64> {
        match self.last_heard_ns {
            Some(last) if !self.tripped => Some(last.saturating_add(self.timeout_ns + 1)),
            _ => None,
        }
    }

    /// Whether it is tripped (as of the last check).
    pub fn tripped(&self) -> bool {
        self.tripped
    }

    /// How many times it has tripped.
    pub fn trips(&self) -> u64 {
        self.trips
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const T: u64 = 100_000; // 10 kHz

    #[test]
    fn trips_when_a_period_would_end_past_the_timeout_and_clears_on_command() {
        let mut w = Watchdog::new(5 * MS).unwrap();
        // Unarmed: never trips before the first command.
        assert!(!w.check(1_000 * MS, T));
        assert_eq!(w.expiry_ns(), None);
        w.feed(1_000 * MS);
        assert_eq!(w.expiry_ns(), Some(1_005 * MS + 1));
        // The periods ending at most 5 ms after the last command run...
        let mut start = 1_000 * MS;
        while start + T <= 1_005 * MS {
            assert!(!w.check(start, T), "tripped at {start}");
            start += T;
        }
        // ...the next one would end 5.1 ms after it: zeroed.
        assert!(w.check(start, T));
        assert!(w.check(1_100 * MS, T));
        assert_eq!(w.expiry_ns(), None);
        assert_eq!(w.trips(), 1);
        w.feed(1_100 * MS);
        assert!(!w.tripped());
        assert!(!w.check(1_101 * MS, T));
        assert!(w.check_at(1_200 * MS));
        assert_eq!(w.trips(), 2);
    }

    #[test]
    fn outputs_never_follow_a_dead_controller_for_longer_than_the_timeout() {
        // Any rate, the largest timeout accepted: the last driven period
        // ends within the timeout of the last command.
        for period in [50_000, 100_000, 2_000_000, 3_000_000, 7_000_000] {
            let mut w = Watchdog::new(9_990_000).unwrap();
            w.feed(0);
            let mut start = 0;
            while !w.check(start, period) {
                start += period;
            }
            assert!(
                start <= w.timeout_ns(),
                "period {period}: driven until {start}"
            );
            assert!(
                start + period > w.timeout_ns(),
                "period {period}: tripped early"
            );
        }
    }

    #[test]
    fn the_timeout_is_bounded_below_10_ms() {
        assert!(Watchdog::new(0).is_none());
        assert!(Watchdog::new(MAX_WATCHDOG_TIMEOUT_NS).is_none());
        assert!(Watchdog::new(50 * MS).is_none());
        assert_eq!(
            Watchdog::new(MAX_WATCHDOG_TIMEOUT_NS - 1)
                .unwrap()
                .timeout_ns(),
            9_999_999
        );
    }
}
