//! The flexlink profile's damping law at run time: the state of the
//! discrete rate-feedback system that `flexlink_model::discrete::rate_feedback`
//! designs and discretises (the module docs there give the law, its signs
//! and its frames). Splitting the two lets the stability analyses of the
//! model crate close the very [`DiscreteSs`] that runs here, without the
//! analyses linking the loop.
//!
//! # Real time
//! [`RateFeedback::step`] is one fixed-size state-space update,
//! x⁺ = A·x + B·y, u = C·x + D·y, on nalgebra static matrices padded to
//! [`MAX_STATES`] × [`MAX_INPUTS`] (padding is exactly zero, so it changes
//! nothing); no branch depends on m, nothing allocates.

use nalgebra::SVector;

#[cfg(doc)]
use flexlink_model::discrete::rate_feedback::MAX_INPUTS;
use flexlink_model::discrete::rate_feedback::{DiscreteSs, LawInput, LawOutput, MAX_STATES};

/// The law at run time: a [`DiscreteSs`] and its state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateFeedback {
    ss: DiscreteSs,
    x: SVector<f64, MAX_STATES>,
}

impl RateFeedback {
    /// The law at rest (zero state).
    pub fn new(ss: DiscreteSs) -> Self {
        Self {
            ss,
            x: SVector::zeros(),
        }
    }

    /// Its discrete system.
    pub fn system(&self) -> &DiscreteSs {
        &self.ss
    }

    /// One control cycle: u = C·x + D·y, then x ← A·x + B·y. `y` must be
    /// zero beyond 3 + m. Returns [τ_fb [N·m], v_pa [V]] before saturation.
    #[inline]
    pub fn step(&mut self, y: &LawInput) -> LawOutput {
        self.ss.step(&mut self.x, y)
    }

    /// Sets the state to the steady state of a constant input `y`, so that
    /// switching the law on mid-run gives no transient: every rate reads 0
    /// and the washout has settled on the present θ̇.
    pub fn prime(&mut self, y: &LawInput) {
        self.x = self.ss.steady_state(y);
    }

    /// Clears the state.
    pub fn reset(&mut self) {
        self.x = SVector::zeros();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexlink_model::discrete::rate_feedback::{RateFeedbackDesign, RollOff};
    use nalgebra::DMatrix;

    const T: f64 = 1e-4;

    fn design(m: usize, k: impl Fn(usize, usize) -> f64) -> RateFeedbackDesign {
        RateFeedbackDesign {
            k: DMatrix::from_fn(1 + m, 2 + m, k),
            sensor_rolloff: RollOff {
                omega: 1000.0,
                zeta: 0.7,
            },
            torque_rolloff: RollOff {
                omega: 4000.0,
                zeta: 0.5,
            },
            washout: 2.0,
        }
    }

    fn input(y: &[f64]) -> LawInput {
        LawInput::from_fn(|i, _| y.get(i).copied().unwrap_or(0.0))
    }

    #[test]
    fn constant_inputs_give_no_output_after_priming() {
        // Rates of constants are zero, and the washout removes a constant
        // θ̇ from the piezo rows; only the torque row keeps K_00·θ̇.
        let d = design(2, |i, j| 1.0 + (i * 4 + j) as f64);
        let mut law = RateFeedback::new(d.discretise(T).unwrap());
        let y = input(&[0.3, 0.2, 2.0, 5.0, -3.0]);
        law.prime(&y);
        for _ in 0..3 {
            let u = law.step(&y);
            // τ_fb = −T(0)·K_00·θ̇ = −1·0.2
            assert!((u[0] + 0.2).abs() < 1e-9, "{u}");
            assert!(u[1].abs() < 1e-9 && u[2].abs() < 1e-9, "{u}");
            assert!(u.iter().skip(3).all(|&x| x == 0.0));
        }
    }

    #[test]
    fn force_ramp_gives_the_rolled_off_rate() {
        // f = 1000·t N (ḟ = 1000 N/s): after the roll-off settles,
        // v_1 = −K_11·ḟ exactly (s·L(s) → s at low frequency; Tustin keeps
        // a ramp's slope exact at steady state).
        let d = design(1, |i, j| if (i, j) == (1, 1) { 2e-3 } else { 0.0 });
        let mut law = RateFeedback::new(d.discretise(T).unwrap());
        let mut u = LawOutput::zeros();
        for k in 0..2000 {
            u = law.step(&input(&[0.0, 0.0, 1000.0 * k as f64 * T, 0.0]));
        }
        assert!((u[1] + 2.0).abs() < 1e-6, "{u}");
        assert!(u[0].abs() < 1e-12);
    }

    #[test]
    fn torque_row_follows_minus_k_times_rate_through_its_rolloff() {
        // θ̇ step of 1 rad/s with K_00 = 3: τ_fb → −3 N·m at steady state.
        let d = design(1, |i, j| if (i, j) == (0, 0) { 3.0 } else { 0.0 });
        let mut law = RateFeedback::new(d.discretise(T).unwrap());
        let mut u = LawOutput::zeros();
        for _ in 0..500 {
            u = law.step(&input(&[0.0, 1.0]));
        }
        assert!((u[0] + 3.0).abs() < 1e-9, "{u}");
    }
}
