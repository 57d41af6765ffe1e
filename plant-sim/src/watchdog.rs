//! The plant-side command watchdog.
//!
//! A real piezo amplifier or motor drive with a digital command input drops
//! to zero output when its commands stop: a crashed or stalled controller
//! must not leave 200 V on the plates or torque on the joint. This watchdog
//! does the same for the simulator.
//!
//! Rules (wall clock, `CLOCK_MONOTONIC` ns, injected by the caller so tests
//! need no sleeping):
//! - it is armed by the first command; before that the actuators are off
//!   anyway and it never trips;
//! - it trips when no new command arrived for `plant.watchdog_timeout`
//!   (default 5 ms): the plant then zeroes the amplifier targets and the
//!   torque and sets [`flexlink_protocol::plant_status::WATCHDOG_TRIPPED`];
//! - it clears on the next fresh command, which is applied at once (a
//!   drive re-enables when valid commands resume).
//!
//! In lockstep the plant advances one period per command, so every period
//! has a fresh command by construction and plant time stands still while
//! the controller is silent; the watchdog is therefore inert there (a wall
//! clock acting on a lockstep run would also break its bit-identical
//! repeatability).

/// The command watchdog.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: u64,
    last_command_ns: Option<u64>,
    tripped: bool,
    trips: u64,
}

impl Watchdog {
    /// A watchdog with `timeout` [s] (rounded to whole ns).
    pub fn new(timeout: f64) -> Self {
        Self {
            timeout_ns: (timeout * 1e9).round().max(0.0) as u64,
            last_command_ns: None,
            tripped: false,
            trips: 0,
        }
    }

    /// A fresh command arrived at `now_ns`: re-arm and clear any trip.
    pub fn feed(&mut self, now_ns: u64) {
        self.last_command_ns = Some(now_ns);
        self.tripped = false;
    }

    /// Whether the watchdog is tripped at `now_ns` (trips once the timeout
    /// has elapsed since the last command; stays tripped until [`Self::feed`]).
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

    /// Whether it is tripped now (as of the last check).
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
}
