//! The plant's command watchdog: the driver kit's
//! ([`flexlink_driver::Watchdog`]), with the interface [`crate::plant::Plant`]
//! uses when it is driven directly with a wall clock (benchmarks, tests).
//!
//! `flexlink-plant` itself runs the kit's loop, whose own watchdog governs
//! the outputs ([`crate::hardware`]); the plant is then stepped without a
//! wall clock and this one stays inert. The rules are the kit's: armed by
//! the first command, tripped after the timeout without a new one (always
//! below 10 ms), cleared by the next command, every trip counted.

use flexlink_protocol::MAX_WATCHDOG_TIMEOUT_NS;

/// The command watchdog.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watchdog(flexlink_driver::Watchdog);

impl Watchdog {
    /// A watchdog with `timeout` [s] (`plant.watchdog_timeout`), rounded to
    /// whole ns. The configuration refuses timeouts of 10 ms or more, and
    /// so does `flexlink-plant`; a plant built around such a value anyway
    /// gets the longest timeout the protocol allows.
    pub fn new(timeout: f64) -> Self {
        let ns = (timeout * 1e9).round();
        let ns = if ns.is_finite() && ns >= 1.0 {
            (ns as u64).min(MAX_WATCHDOG_TIMEOUT_NS - 1)
        } else {
            1
        };
        Self(flexlink_driver::Watchdog::new(ns).expect("a timeout within the protocol's bound"))
    }

    /// The timeout [ns].
    pub fn timeout_ns(&self) -> u64 {
        self.0.timeout_ns()
    }

    /// A fresh command arrived at `now_ns`: re-arm and clear any trip.
    pub fn feed(&mut self, now_ns: u64) {
        self.0.feed(now_ns);
    }

    /// Whether the watchdog is tripped at `now_ns` (trips once the timeout
    /// has elapsed since the last command; stays tripped until [`Self::feed`]).
    pub fn check(&mut self, now_ns: u64) -> bool {
        self.0.check(now_ns)
    }

    /// Whether it is tripped now (as of the last check).
    pub fn tripped(&self) -> bool {
        self.0.tripped()
    }

    /// How many times it has tripped.
    pub fn trips(&self) -> u64 {
        self.0.trips()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_after_timeout_and_clears_on_command() {
        let mut w = Watchdog::new(0.005);
        // Unarmed: never trips before the first command.
        assert!(!w.check(1_000_000_000));
        w.feed(1_000_000_000);
        assert!(!w.check(1_004_999_999));
        assert!(w.check(1_005_000_000));
        assert!(w.check(1_100_000_000));
        assert_eq!(w.trips(), 1);
        w.feed(1_100_000_000);
        assert!(!w.tripped());
        assert!(!w.check(1_101_000_000));
        assert!(w.check(1_200_000_000));
        assert_eq!(w.trips(), 2);
    }

    #[test]
    fn an_out_of_bound_timeout_gets_the_largest_allowed() {
        assert_eq!(
            Watchdog::new(10.0).timeout_ns(),
            MAX_WATCHDOG_TIMEOUT_NS - 1
        );
        assert_eq!(Watchdog::new(f64::NAN).timeout_ns(), 1);
    }
}
