//! The command watchdog (`docs/protocol.md` §6).
//!
//! A real piezo amplifier or motor drive with a digital command input drops
//! to zero output when its commands stop: a crashed or stalled controller
//! must not leave 200 V on the plates or torque on the joint. Rules (time
//! is `CLOCK_MONOTONIC` ns, injected by the caller, so the rules are tested
//! without sleeping):
//! - it is armed by the first command; before that the outputs are safe
//!   anyway and it never trips;
//! - it trips when no new command arrived for its timeout, which is always
//!   below [`MAX_WATCHDOG_TIMEOUT_NS`] (10 ms): the driver then zeroes the
//!   outputs and flags `WATCHDOG_TRIPPED`; every trip is counted
//!   ([`Watchdog::trips`], published as `Measurement::watchdog_trips`);
//! - it clears on the next new command, which is applied at once.
//!
//! In lockstep the plant advances only per command, so it never runs
//! without one; the kit does not arm the watchdog there.

use flexlink_protocol::MAX_WATCHDOG_TIMEOUT_NS;

/// The command watchdog.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: u64,
    last_command_ns: Option<u64>,
    tripped: bool,
    trips: u64,
}

impl Watchdog {
    /// A watchdog with `timeout_ns`, or `None` unless 0 < timeout <
    /// [`MAX_WATCHDOG_TIMEOUT_NS`] (the protocol's bound).
    pub fn new(timeout_ns: u64) -> Option<Self> {
        (timeout_ns > 0 && timeout_ns < MAX_WATCHDOG_TIMEOUT_NS).then_some(Self {
            timeout_ns,
            last_command_ns: None,
            tripped: false,
            trips: 0,
        })
    }

    /// The timeout [ns].
    pub fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    /// A new command arrived at `now_ns`: re-arm and clear any trip.
    pub fn feed(&mut self, now_ns: u64) {
        self.last_command_ns = Some(now_ns);
        self.tripped = false;
    }

    /// Whether the watchdog is tripped at `now_ns`: it trips once the
    /// timeout has elapsed since the last command, and stays tripped until
    /// [`Self::feed`]. Returns `true` on the call that trips it as well.
    pub fn check(&mut self, now_ns: u64) -> bool {
        if let Some(last) = self.last_command_ns
            && !self.tripped
            && now_ns.saturating_sub(last) >= self.timeout_ns
        {
            self.tripped = true;
            self.trips += 1;
        }
        self.tripped
    }

    /// When it will trip if no command comes [ns], or `None` if it is not
    /// armed or already tripped.
    pub fn expiry_ns(&self) -> Option<u64> {
        match self.last_command_ns {
            Some(last) if !self.tripped => Some(last.saturating_add(self.timeout_ns)),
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

    #[test]
    fn trips_after_timeout_and_clears_on_command() {
        let mut w = Watchdog::new(5_000_000).unwrap();
        // Unarmed: never trips before the first command.
        assert!(!w.check(1_000_000_000));
        assert_eq!(w.expiry_ns(), None);
        w.feed(1_000_000_000);
        assert_eq!(w.expiry_ns(), Some(1_005_000_000));
        assert!(!w.check(1_004_999_999));
        assert!(w.check(1_005_000_000));
        assert!(w.check(1_100_000_000));
        assert_eq!(w.expiry_ns(), None);
        assert_eq!(w.trips(), 1);
        w.feed(1_100_000_000);
        assert!(!w.tripped());
        assert!(!w.check(1_101_000_000));
        assert!(w.check(1_200_000_000));
        assert_eq!(w.trips(), 2);
    }

    #[test]
    fn the_timeout_is_bounded_below_10_ms() {
        assert!(Watchdog::new(0).is_none());
        assert!(Watchdog::new(MAX_WATCHDOG_TIMEOUT_NS).is_none());
        assert!(Watchdog::new(50_000_000).is_none());
        assert_eq!(
            Watchdog::new(MAX_WATCHDOG_TIMEOUT_NS - 1)
                .unwrap()
                .timeout_ns(),
            9_999_999
        );
    }
}
