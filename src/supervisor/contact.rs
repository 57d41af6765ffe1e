//! Contact detection on the tared force: a threshold tied to the measured
//! noise, a debounce, and hysteresis with a loss timer.
//!
//! ```text
//!            f > on for `debounce` samples in a row, or f > fast once
//!    free ──────────────────────────────────────────────► in contact
//!     ▲                                                      │
//!     └──────────────────────────────────────────────────────┘
//!        f < off = on/2 for `loss_samples` samples in a row (contact lost)
//! ```
//!
//! Two levels, both tied to the tared noise σ̂ ([`super::tare`]):
//! - **on** = max(`control.force.contact_threshold`, `contact_sigmas`·σ̂),
//!   held for `debounce` samples in a row. For Gaussian noise a sample
//!   exceeds 5σ with probability 2.9·10⁻⁷, and 3 samples in a row
//!   (independent noise) with 2.3·10⁻²⁰;
//! - **fast** = max(`control.force.contact_threshold`,
//!   [`FAST_SIGMAS`]·σ̂), on a single sample: 8σ has probability 6·10⁻¹⁶.
//!   A hard impact crosses it within a sample or two, so the force law
//!   does not wait for the debounce while the force climbs at tens of N
//!   per millisecond.
//!
//! No false contact in any run, then, and an offset is removed by the
//! tare, so it cannot fool either level. A perfectly quiet sensor (σ̂ = 0:
//! the simulator's ideal cell) has nothing to debounce, and both levels are
//! the floor: the first sample above it is the contact, as without a tare.
//!
//! - **Detection delay**: a force that rises monotonically through `on`
//!   is detected at most `debounce` − 1 control periods after its first
//!   sample above `on` (0.2 ms at 10 kHz with the default 3), or earlier
//!   when it passes `fast` first: [`ContactDetector::delay_periods`].
//! - **Hysteresis**: in contact, only a force below off = on/2 counts as
//!   flight, so noise around `on` does not toggle the state.
//! - **Loss**: flight for `loss_samples` samples in a row
//!   (`control.force.contact_loss_seconds`) is a lost contact; the supervisor
//!   then goes back to the approach law, at most at the approach speed, so
//!   that a false or lost contact can never drive the arm into the surface
//!   with Eq. 9's feed-forward. A bounce shorter than that stays in contact
//!   (Eq. 9 is designed to run through bounces).
//!
//! Forces in N, + in compression, tared.

/// The single-sample level in σ̂ ([`ContactDetector`]'s `fast`).
pub const FAST_SIGMAS: f64 = 8.0;

/// The detector's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorParams {
    /// Samples in a row above `on` that make a contact, ≥ 1.
    pub debounce: u32,
    /// Samples in a row below `off` that make a loss, ≥ 1.
    pub loss_samples: u32,
}

/// The detector: thresholds (set from the tare) and run counters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactDetector {
    params: DetectorParams,
    on: f64,
    fast: f64,
    above: u32,
    below: u32,
}

impl ContactDetector {
    /// The largest detection delay, in control periods, of a monotonically
    /// rising force after its first sample above the threshold:
    /// `debounce` − 1.
    pub const fn delay_periods(params: &DetectorParams) -> u32 {
        params.debounce.saturating_sub(1)
    }

    /// A detector with both levels at `on` [N] (before a tare).
    pub const fn new(params: DetectorParams, on: f64) -> Self {
        Self {
            params,
            on,
            fast: on,
            above: 0,
            below: 0,
        }
    }

    /// Sets the levels (`on` debounced, `fast` single-sample, [N]) and
    /// clears the counters.
    pub fn arm(&mut self, on: f64, fast: f64) {
        self.on = on;
        self.fast = fast.max(on);
        self.above = 0;
        self.below = 0;
    }

    /// Clears the run counters, keeping the levels (a new approach phase).
    pub fn clear(&mut self) {
        self.above = 0;
        self.below = 0;
    }

    /// The single-sample level `fast` [N].
    pub fn fast(&self) -> f64 {
        self.fast
    }

    /// The contact threshold `on` [N].
    pub fn on(&self) -> f64 {
        self.on
    }

    /// The release level `off` = on/2 [N].
    pub fn off(&self) -> f64 {
        0.5 * self.on
    }

    /// Out of contact: true once the tared force `f` [N] has been above
    /// `on` for `debounce` samples in a row, or above `fast` once.
    pub fn onset(&mut self, f: f64) -> bool {
        if f > self.on {
            self.above = self.above.saturating_add(1);
        } else {
            self.above = 0;
        }
        self.below = 0;
        f > self.fast || self.above >= self.params.debounce.max(1)
    }

    /// In contact: true once the tared force `f` [N] has been below `off`
    /// for `loss_samples` samples in a row.
    pub fn lost(&mut self, f: f64) -> bool {
        if f < self.off() {
            self.below = self.below.saturating_add(1);
        } else {
            self.below = 0;
        }
        self.above = 0;
        self.below >= self.params.loss_samples.max(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: DetectorParams = DetectorParams {
        debounce: 3,
        loss_samples: 4,
    };

    #[test]
    fn debounce_and_delay_by_hand() {
        let mut d = ContactDetector::new(P, 0.1);
        d.arm(0.1, 0.3);
        // Below, above, below: the run restarts.
        assert!(!d.onset(0.05));
        assert!(!d.onset(0.2));
        assert!(!d.onset(0.09));
        // A ramp through 0.1: first sample above at k = 0, detected at
        // k = debounce − 1 = 2.
        let ramp = [0.11, 0.15, 0.2, 0.25];
        let k = ramp.iter().position(|&f| d.onset(f)).unwrap();
        assert_eq!(k as u32, ContactDetector::delay_periods(&P));
        assert_eq!(k, 2);
        // A steep one passes `fast` on its second sample: detected there.
        d.arm(0.1, 0.3);
        let steep = [0.2, 0.5, 1.0];
        assert_eq!(steep.iter().position(|&f| d.onset(f)), Some(1));
        // Both levels equal (a quiet sensor): the first sample above.
        d.arm(0.05, 0.05);
        assert!(!d.onset(0.05), "strictly above");
        assert!(d.onset(0.0501));
    }

    #[test]
    fn hysteresis_and_loss() {
        let mut d = ContactDetector::new(P, 0.1);
        assert_eq!(d.off(), 0.05);
        // Between off and on: still in contact, never a loss.
        for _ in 0..100 {
            assert!(!d.lost(0.07));
        }
        // Three below, one back above off, then four below: lost on the 4th.
        for _ in 0..3 {
            assert!(!d.lost(0.0));
        }
        assert!(!d.lost(0.06));
        for i in 0..4 {
            assert_eq!(d.lost(0.01), i == 3);
        }
    }

    #[test]
    fn noise_around_the_threshold_needs_a_full_run() {
        // Every other sample above: never three in a row.
        let mut d = ContactDetector::new(P, 0.1);
        d.arm(0.1, 0.5);
        for k in 0..1000 {
            assert!(!d.onset(if k % 2 == 0 { 0.2 } else { 0.0 }));
        }
        d.arm(0.3, 0.1);
        assert_eq!((d.on(), d.fast()), (0.3, 0.3), "fast is never below on");
        assert!(!d.onset(0.2));
    }
}
