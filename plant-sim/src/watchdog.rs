//! The plant's command watchdog: the driver kit's
//! ([`flexlink_driver::Watchdog`]), built from `plant.watchdog_timeout` in
//! seconds, for when [`crate::plant::Plant`] is stepped directly with
//! [`crate::plant::Watch`] (benchmarks, tests).
//!
//! `flexlink-plant` itself runs the kit's loop, whose own watchdog governs
//! the outputs ([`crate::hardware`]); the plant is then stepped with
//! `Watch::Off` and this one stays inert. The rules are the kit's, on plant
//! time:
//! - it is armed by the first command; before that the actuators are off
//!   anyway and it never trips;
//! - the controller counts as alive up to the start of the last period for
//!   which a fresh command was heard ([`Watchdog::feed`]);
//! - a period is driven only if it *ends* no later than
//!   `plant.watchdog_timeout` after that instant; otherwise the watchdog
//!   trips for it ([`Watchdog::check`]): the plant zeroes the amplifier
//!   targets and the torque and sets
//!   [`flexlink_protocol::plant_status::WATCHDOG_TRIPPED`]. So the outputs
//!   follow a dead controller's last command for at most the timeout of
//!   plant time (default 5 ms, always < 10 ms: the protocol's promise),
//!   whatever the rate and however late the simulator wakes up. This needs
//!   a timeout of at least one control period, which the real-time plant
//!   checks at start-up;
//! - it clears on the next fresh command, which is applied at once.
//!
//! Plant time, not the wall clock at the wake-up, is the time base: a
//! simulator that wakes up late integrates the missed periods in one go,
//! and a wall-clock watchdog would then count from the late wake-up instead
//! of from the period the command drives, which let a dead controller's
//! last command act for the timeout *plus* the lateness. In lockstep the
//! plant advances one period per command, so the watchdog is inert there.

pub use flexlink_driver::Watchdog;
use flexlink_protocol::MAX_WATCHDOG_TIMEOUT_NS;

/// The kit's watchdog with `timeout` [s] (`plant.watchdog_timeout`),
/// rounded to whole ns. The configuration refuses timeouts of 10 ms or
/// more, and so does `flexlink-plant`; a plant built around such a value
/// anyway gets the longest timeout the protocol allows (and a timeout
/// below 1 ns gets 1 ns).
pub fn from_seconds(timeout: f64) -> Watchdog {
    let ns = (timeout * 1e9).round();
    let ns = if ns.is_finite() && ns >= 1.0 {
        (ns as u64).min(MAX_WATCHDOG_TIMEOUT_NS - 1)
    } else {
        1
    };
    Watchdog::new(ns).expect("a timeout within the protocol's bound")
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const T: u64 = 100_000; // 10 kHz

    #[test]
    fn trips_when_a_period_would_end_past_the_timeout_and_clears_on_command() {
        let mut w = from_seconds(0.005);
        // Unarmed: never trips before the first command.
        assert!(!w.check(1_000 * MS, T));
        w.feed(1_000 * MS);
        // The periods ending at most 5 ms after the last command run...
        let mut start = 1_000 * MS;
        while start + T <= 1_005 * MS {
            assert!(!w.check(start, T), "tripped at {start}");
            start += T;
        }
        // ...the next one would end 5.1 ms after it: zeroed.
        assert!(w.check(start, T));
        assert!(w.check(1_100 * MS, T));
        assert_eq!(w.trips(), 1);
        w.feed(1_100 * MS);
        assert!(!w.tripped());
        assert!(!w.check(1_101 * MS, T));
        assert!(w.check(1_200 * MS, T));
        assert_eq!(w.trips(), 2);
    }

    #[test]
    fn outputs_never_follow_a_dead_controller_for_longer_than_the_timeout() {
        // Any rate, the largest timeout the config accepts: the last driven
        // period ends within the timeout of the last command.
        for period in [50_000, 100_000, 2_000_000, 3_000_000, 7_000_000] {
            let mut w = from_seconds(0.00999);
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
}
