//! The filtered differentiator that estimates v̇_ps for the piezo damping
//! law, at run time: a bank of the first-order recursions whose
//! [`Coefficients`] `flexlink_model::discrete::differentiator` designs
//! (its module docs give the filter, both discretisations and why the
//! default is the matched-gain one). The stability analyses use the same
//! coefficients, so the filter that is checked is the filter that runs.

use super::ChannelVector;
use flexlink_model::discrete::differentiator::Coefficients;

/// A bank of identical differentiators, one per piezo channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Differentiator {
    coefficients: Coefficients,
    x_prev: ChannelVector,
    y: ChannelVector,
}

impl Differentiator {
    /// A differentiator at rest (zero state).
    pub fn new(coefficients: Coefficients) -> Self {
        Self {
            coefficients,
            x_prev: ChannelVector::zeros(),
            y: ChannelVector::zeros(),
        }
    }

    /// Its coefficients.
    pub fn coefficients(&self) -> &Coefficients {
        &self.coefficients
    }

    /// Feeds one sample `x` [V] per channel and returns the derivative
    /// estimate [V/s] per channel.
    #[inline]
    pub fn step(&mut self, x: &ChannelVector) -> ChannelVector {
        let c = &self.coefficients;
        self.y = (x - self.x_prev) * c.b0 + self.y * c.pole;
        self.x_prev = *x;
        self.y
    }

    /// Clears the state: as if the input had been zero for ever.
    pub fn reset(&mut self) {
        self.x_prev = ChannelVector::zeros();
        self.y = ChannelVector::zeros();
    }

    /// Sets the state as if the input had been held at `x` for ever, so the
    /// next [`step`](Self::step) with the same `x` returns zero instead of
    /// a spike of b₀·x.
    pub fn prime(&mut self, x: &ChannelVector) {
        self.x_prev = *x;
        self.y = ChannelVector::zeros();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;
    use flexlink_model::discrete::differentiator::{DifferentiatorError, Discretisation};

    const T: f64 = 1e-4; // 10 kHz
    const FC: f64 = 2000.0; // Hz

    /// Drives channel 0 with sin(ωnT) and channel 1 with cos(ωnT), lets
    /// the transient die, and fits y = A sin + B cos by least squares over
    /// the rest. Returns the measured (gain, phase [rad]) of channel 0 and
    /// checks channel 1 against it (same filter, phase-shifted input).
    fn measure(c: Coefficients, omega: f64) -> (f64, f64) {
        let mut d = Differentiator::new(c);
        let n_skip = 2_000;
        let n = n_skip + 20_000;
        let (mut ss, mut sc, mut cc, mut ys, mut yc) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let (mut ys1, mut yc1) = (0.0, 0.0);
        for k in 0..n {
            let ph = omega * T * k as f64;
            let mut x = ChannelVector::zeros();
            x[0] = ph.sin();
            x[1] = ph.cos();
            let y = d.step(&x);
            if k >= n_skip {
                let (s, co) = (ph.sin(), ph.cos());
                ss += s * s;
                sc += s * co;
                cc += co * co;
                ys += y[0] * s;
                yc += y[0] * co;
                ys1 += y[1] * s;
                yc1 += y[1] * co;
            }
        }
        let det = ss * cc - sc * sc;
        let a = (ys * cc - yc * sc) / det;
        let b = (yc * ss - ys * sc) / det;
        // y = A sin + B cos = G sin(ωt + φ) with G = √(A²+B²), φ = atan2(B, A).
        let a1 = (ys1 * cc - yc1 * sc) / det;
        let b1 = (yc1 * ss - ys1 * sc) / det;
        // cos input: y = G cos(ωt + φ) = −G sin φ sin + G cos φ cos.
        let g = a.hypot(b);
        let phi = b.atan2(a);
        assert!((a1 + g * phi.sin()).abs() < 1e-9 * g);
        assert!((b1 - g * phi.cos()).abs() < 1e-9 * g);
        (g, phi)
    }

    #[test]
    fn matched_gain_has_the_configured_cutoff() {
        let c = Coefficients::design(FC, T, Discretisation::MatchedGain).unwrap();
        let wc = 2.0 * PI * FC; // 12 566.37 rad/s
        let (g, phi) = measure(c, wc);
        // |H(ω_c)| = ω_c/√2 = 8885.77 s⁻¹, to 1e-9 relative.
        assert!((g / (wc / 2f64.sqrt()) - 1.0).abs() < 1e-9, "gain {g}");
        // Hand: ω_cT = 1.256637, φ = 0.628319, sin φ = 0.587785,
        // r = φ²/(2 sin²φ) = 0.394784/0.690983 = 0.571337, c = cos(1.256637)
        // = 0.309017, 1 − rc = 0.823447,
        // p = (1 − r)/[(1 − rc) + √((1 − rc)² − (1 − r)²)]
        //   = 0.428663/[0.823447 + √(0.678065 − 0.183752)]
        //   = 0.428663/1.526521 = 0.280810 (the matched pole e^{−ω_cT} = 0.284610).
        assert!((c.pole - 0.280_810).abs() < 2e-6, "pole {}", c.pole);
        // Phase: arg(1 − e^{−jθ}) − arg(1 − p e^{−jθ})
        //      = (90° − 36°) − atan2(0.280810·0.951057, 1 − 0.280810·0.309017)
        //      = 54° − 16.30° = 37.70° (the continuous filter has 45°).
        let deg = phi.to_degrees();
        assert!((deg - 37.70).abs() < 0.02, "phase {deg}°");
        let (_, phase_analytic) = c.response(wc);
        assert!((phi - phase_analytic).abs() < 1e-9);
    }

    #[test]
    fn matched_gain_is_a_derivative_at_low_frequency() {
        let c = Coefficients::design(FC, T, Discretisation::MatchedGain).unwrap();
        // Continuous: |H(jω)| = ω/√(1 + (ω/ω_c)²). At ω = 22.6 rad/s (mode 1)
        // that is ω·(1 − 1.6e-6); the discrete gain matches to O((ωT)²).
        for omega in [22.6, 100.0, 332.0] {
            let (g, phi) = measure(c, omega);
            assert!(
                (g / omega - 1.0).abs() < 2e-3,
                "ω={omega}: gain/ω = {}",
                g / omega
            );
            // Phase → +90° minus a lag ≈ ωT·(1/2 + p/(1 − p)) = 0.8905·ωT.
            let lag = PI / 2.0 - phi;
            assert!((lag / (0.8905 * omega * T) - 1.0).abs() < 1e-2, "lag {lag}");
        }
    }

    #[test]
    fn matched_gain_follows_a_ramp_exactly() {
        // x = 3t V: after the transient the estimate is 3 V/s because
        // b₀T/(1 − p) = 1 exactly (steady state of a step of b₀·3T).
        let c = Coefficients::design(FC, T, Discretisation::MatchedGain).unwrap();
        let mut d = Differentiator::new(c);
        let mut y = ChannelVector::zeros();
        for k in 0..200 {
            let mut x = ChannelVector::zeros();
            x[2] = 3.0 * T * k as f64;
            y = d.step(&x);
        }
        assert!((y[2] - 3.0).abs() < 1e-9, "{}", y[2]);
        assert_eq!(y[0], 0.0);
    }

    #[test]
    fn tustin_prewarped_is_exact_at_cutoff() {
        let c = Coefficients::design(FC, T, Discretisation::TustinPrewarped).unwrap();
        let wc = 2.0 * PI * FC;
        let (g, phi) = measure(c, wc);
        // H(jω_c) = ω_c·j/(1 + j): |H| = ω_c/√2, phase 45°, both exact.
        assert!((g / (wc / 2f64.sqrt()) - 1.0).abs() < 1e-9, "gain {g}");
        assert!((phi - PI / 4.0).abs() < 1e-9, "phase {phi}");
        // Low frequency slope: K T/2 = φ/tan φ = 0.628319/0.726543 = 0.864806.
        let (g, _) = measure(c, 10.0);
        assert!((g / 10.0 - 0.864_806).abs() < 1e-5, "{}", g / 10.0);
    }

    #[test]
    fn rejects_a_constant_offset() {
        let c = Coefficients::design(FC, T, Discretisation::MatchedGain).unwrap();
        let mut d = Differentiator::new(c);
        let mut x = ChannelVector::zeros();
        x[0] = 5.0;
        // First sample after reset: a step of 5 V gives b₀·5 (a spike).
        let first = d.step(&x)[0];
        assert!((first - 5.0 * c.b0).abs() < 1e-9);
        for _ in 0..500 {
            d.step(&x);
        }
        assert!(d.step(&x)[0].abs() < 1e-9);
        // Priming at the held value suppresses the spike.
        d.reset();
        d.prime(&x);
        assert_eq!(d.step(&x)[0], 0.0);
    }

    #[test]
    fn cutoff_holds_over_the_valid_range() {
        // |H(ω_c)| = ω_c/√2 and b₀T/(1−p) = 1 for cut-offs up to 0.95·Nyquist.
        for frac in [0.001, 0.05, 0.2, 0.5, 0.8, 0.95] {
            let fc = frac * 0.5 / T;
            let c = Coefficients::design(fc, T, Discretisation::MatchedGain).unwrap();
            let (mag, _) = c.response(c.omega_c);
            assert!(
                (mag / (c.omega_c / 2f64.sqrt()) - 1.0).abs() < 1e-9,
                "{frac}"
            );
            assert!((c.b0 * T / (1.0 - c.pole) - 1.0).abs() < 1e-12);
            assert!(c.pole.abs() < 1.0);
        }
    }

    #[test]
    fn bad_designs_name_the_key() {
        let e = Coefficients::design(6000.0, T, Discretisation::MatchedGain).unwrap_err();
        assert!(matches!(e, DifferentiatorError::AboveNyquist { .. }));
        assert!(
            e.to_string()
                .contains("control.piezo.derivative_cutoff_hz = 6000")
        );
        assert!(Coefficients::design(f64::NAN, T, Discretisation::MatchedGain).is_err());
        assert!(Coefficients::design(-1.0, T, Discretisation::MatchedGain).is_err());
        assert!(Coefficients::design(100.0, 0.0, Discretisation::MatchedGain).is_err());
    }
}
