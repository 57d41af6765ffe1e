//! The collocated piezo damping law, Eq. 10 as corrected in DESIGN.md §1:
//!
//! v_pa = −G1·v_ps − G2·v̇_ps
//!
//! v_ps are the sensor-plate voltages [V], v̇_ps their time derivative
//! estimated per channel by the filtered [`Differentiator`], and G1 [V/V],
//! G2 [V·s/V] the symmetric positive semi-definite gains of `gains.toml`.
//! With collocated sensing (v_ps = α·B̄pᵀ·q_b, Eq. 7) the law adds the
//! symmetric stiffness α·B̄p·G1·B̄pᵀ and damping α·B̄p·G2·B̄pᵀ of Eq. 12, which
//! is why it cannot destabilise any mode, modelled or not. It runs in every
//! active mode whenever structural control is enabled.
//!
//! Sign: a positive v_pa bends the link so that its curvature grows in +y
//! (see [`crate::protocol`]); the minus signs make the voltage oppose the
//! measured strain and its rate.

use super::differentiator::Differentiator;
use super::{ChannelVector, GainMatrix};
use flexlink_model::discrete::differentiator::Coefficients;

/// Eq. 10 with its per-channel differentiator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PiezoDamping {
    g1: GainMatrix,
    g2: GainMatrix,
    differentiator: Differentiator,
}

impl PiezoDamping {
    /// The law with zero-padded gains `g1` [V/V] and `g2` [V·s/V] and a
    /// differentiator at rest.
    pub fn new(g1: GainMatrix, g2: GainMatrix, coefficients: Coefficients) -> Self {
        Self {
            g1,
            g2,
            differentiator: Differentiator::new(coefficients),
        }
    }

    /// G1 [V/V].
    pub fn g1(&self) -> &GainMatrix {
        &self.g1
    }

    /// G2 [V·s/V].
    pub fn g2(&self) -> &GainMatrix {
        &self.g2
    }

    /// The pure law: v_pa = −G1·v_ps − G2·v̇_ps [V] for given sensor
    /// voltages `v_ps` [V] and their rates `v_ps_dot` [V/s] (Eq. 10).
    #[inline]
    pub fn law(&self, v_ps: &ChannelVector, v_ps_dot: &ChannelVector) -> ChannelVector {
        -(self.g1 * v_ps) - self.g2 * v_ps_dot
    }

    /// One control cycle: differentiates `v_ps` [V] and applies Eq. 10.
    /// `v_ps` must be masked (zero beyond the channel count, see
    /// [`super::mask`]). Returns v_pa [V] before saturation.
    #[inline]
    pub fn step(&mut self, v_ps: &ChannelVector) -> ChannelVector {
        let rate = self.differentiator.step(v_ps);
        self.law(v_ps, &rate)
    }

    /// Clears the differentiator state (as if v_ps had always been zero).
    pub fn reset(&mut self) {
        self.differentiator.reset();
    }

    /// Sets the differentiator state as if v_ps had been held at `v_ps`, so
    /// that switching the law on mid-run gives no derivative spike.
    pub fn prime(&mut self, v_ps: &ChannelVector) {
        self.differentiator.prime(v_ps);
    }
}

#[cfg(test)]
mod tests {
    use super::super::gain_matrix;
    use super::*;
    use flexlink_model::discrete::differentiator::Discretisation;

    fn law() -> PiezoDamping {
        let g1 = gain_matrix(&[vec![2.0, 0.5], vec![0.5, 1.0]]).unwrap();
        let g2 = gain_matrix(&[vec![0.01, 0.0], vec![0.0, 0.02]]).unwrap();
        let c = Coefficients::design(2000.0, 1e-4, Discretisation::MatchedGain).unwrap();
        PiezoDamping::new(g1, g2, c)
    }

    fn cv(v: &[f64]) -> ChannelVector {
        ChannelVector::from_fn(|i, _| v.get(i).copied().unwrap_or(0.0))
    }

    #[test]
    fn pure_law_by_hand() {
        // v_ps = [1, −2], v̇_ps = [100, 50]:
        // G1·v_ps = [2·1 + 0.5·(−2), 0.5·1 + 1·(−2)] = [1, −1.5];
        // G2·v̇_ps = [0.01·100, 0.02·50] = [1, 1];
        // v_pa = −[1, −1.5] − [1, 1] = [−2, 0.5].
        let v = law().law(&cv(&[1.0, -2.0]), &cv(&[100.0, 50.0]));
        assert!((v[0] + 2.0).abs() < 1e-15);
        assert!((v[1] - 0.5).abs() < 1e-15);
        assert!(v.iter().skip(2).all(|&x| x == 0.0));
    }

    #[test]
    fn step_uses_the_differentiator() {
        // Primed at v_ps = [1, −2], the first step with the same input has
        // v̇ = 0, so v_pa = −G1·v_ps = [−1, 1.5].
        let mut l = law();
        let v0 = cv(&[1.0, -2.0]);
        l.prime(&v0);
        let v = l.step(&v0);
        assert!((v[0] + 1.0).abs() < 1e-15 && (v[1] - 1.5).abs() < 1e-15);
        // Then v_ps = [1.001, −2]: v̇ = b₀·[0.001, 0] (b₀ = (1 − p)/T = 7191.90),
        // v_pa = −G1·[1.001, −2] − G2·v̇
        //      = [−(1.002 − 1) − 0.01·b₀·0.001, −(0.5005 − 2) − 0]
        //      = [−1.002 − 1e-5·b₀, 1.4995].
        let b0 = l.differentiator.coefficients().b0;
        let v = l.step(&cv(&[1.001, -2.0]));
        assert!((v[0] - (-1.002 - 1e-5 * b0)).abs() < 1e-12, "{}", v[0]);
        assert!((v[1] - 1.4995).abs() < 1e-12);
    }

    #[test]
    fn reset_clears_the_filter() {
        // After reset, a held input of [1, −2] is a step from zero: the first
        // derivative is b₀·[1, −2], so channel 0 gets −1 − 0.01·b₀.
        let mut l = law();
        l.step(&cv(&[3.0, 3.0]));
        l.reset();
        let b0 = l.differentiator.coefficients().b0;
        let v = l.step(&cv(&[1.0, -2.0]));
        assert!((v[0] - (-1.0 - 0.01 * b0)).abs() < 1e-9);
    }

    #[test]
    fn damping_removes_energy_from_a_collocated_mode() {
        // One mode q̈ + 2ζω q̇ + ω² q = b·v_pa, v_ps = α b q, G2 = g: the
        // law adds damping α b² g, so the free decay from q = 1 is faster
        // than open loop. ω = 332, ζ = 0.01, α b² g chosen to add ζ = 0.1.
        let omega = 332.0f64;
        let b = 1.0;
        let alpha = 1.0;
        let g = 2.0 * 0.1 * omega / (alpha * b * b);
        let c = Coefficients::design(2000.0, 1e-4, Discretisation::MatchedGain).unwrap();
        let mut gm = GainMatrix::zeros();
        gm[(0, 0)] = g;
        let mut l = PiezoDamping::new(GainMatrix::zeros(), gm, c);
        let run = |l: &mut PiezoDamping, closed: bool| {
            let (mut q, mut qd) = (1.0f64, 0.0f64);
            let h = 1e-5; // 10 sub-steps per control period
            l.prime(&cv(&[alpha * b * q]));
            let mut v = 0.0;
            for k in 0..5_000 * 10 {
                if k % 10 == 0 && closed {
                    v = l.step(&cv(&[alpha * b * q]))[0];
                }
                let qdd = -2.0 * 0.01 * omega * qd - omega * omega * q + b * v;
                qd += h * qdd;
                q += h * qd;
            }
            0.5 * qd * qd + 0.5 * omega * omega * q * q
        };
        let open = run(&mut l, false);
        let closed = run(&mut l, true);
        // 0.5 s: open loop keeps e^{−2·0.01·332·0.5} ≈ 3.6e-2 of its energy,
        // closed loop (ζ ≈ 0.11) about e^{−2·0.11·332·0.5} ≈ 1.5e-16.
        assert!(open > 1e-2, "{open}");
        assert!(closed < 1e-10 * open, "{closed} vs {open}");
    }
}
