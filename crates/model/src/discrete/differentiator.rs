//! The filtered differentiator that estimates v̇_ps for the piezo damping
//! law (Eq. 10 as corrected in DESIGN.md §1).
//!
//! The controller only measures v_ps, so it must differentiate it, and a
//! raw difference would amplify sensor noise up to the Nyquist rate. The
//! continuous filter is a differentiator with a first-order roll-off:
//!
//! H(s) = s·ω_c / (s + ω_c), ω_c = 2π·`control.piezo.derivative_cutoff_hz`,
//!
//! i.e. H ≈ s well below ω_c and |H(jω_c)| = ω_c/√2 with phase +45°.
//!
//! # Discretisation
//! Both supported maps give the same first-order recursion with its zero at
//! z = 1 (exact rejection of a constant offset):
//!
//! y[n] = b₀·(x[n] − x[n−1]) + p·y[n−1]
//!
//! - [`Discretisation::MatchedGain`] (the default): the pole p and gain b₀
//!   are chosen so that the discrete filter has **exactly** the continuous
//!   low-frequency slope (H ≈ jω as ω → 0, i.e. b₀·T/(1 − p) = 1) and
//!   **exactly** the configured cut-off (|H(e^{jω_cT})| = ω_c/√2). The
//!   magnitude condition is a quadratic in p, solved in closed form in
//!   [`Coefficients::design`]. The pole lands within about 1.5 % of the
//!   matched pole e^{−ω_cT} (0.2808 against 0.2846 at the defaults). Its phase at ω_c lags the
//!   continuous +45° by the inherent sampling delay (37.7° at the default
//!   2 kHz cut-off and 10 kHz rate).
//! - [`Discretisation::TustinPrewarped`]: the bilinear map
//!   s = K·(z − 1)/(z + 1) with K = ω_c/tan(ω_cT/2), which matches the
//!   continuous response (magnitude *and* phase) exactly at ω_c but scales
//!   the low-frequency slope by K·T/2 = (ω_cT/2)/tan(ω_cT/2), i.e. 0.865 at
//!   the defaults.
//!
//! The default is MatchedGain because the piezo gains G2 are designed on
//! Eq. 12, which assumes an exact derivative at the modal frequencies
//! (22–2030 rad/s, far below ω_c ≈ 12 566 rad/s): a derivative that reads
//! 13.5 % low there removes 13.5 % of the designed damping.
//!
//! The filter assumes a fixed sample period T (the loop period); when a
//! cycle has no fresh measurement the controller feeds it the held sample,
//! which keeps its time base exact.

use core::f64::consts::PI;
use core::fmt;

/// How H(s) is mapped to discrete time (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Discretisation {
    /// Exact low-frequency slope and exact −3 dB point at ω_c.
    #[default]
    MatchedGain,
    /// Bilinear (Tustin) with pre-warping at ω_c: exact H(jω_c).
    TustinPrewarped,
}

/// Why a differentiator could not be designed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DifferentiatorError {
    /// The cut-off was not finite and positive.
    Cutoff {
        /// The value given [Hz].
        hz: f64,
    },
    /// The cut-off was not below the Nyquist rate 1/(2T).
    AboveNyquist {
        /// The value given [Hz].
        hz: f64,
        /// The Nyquist rate [Hz].
        nyquist_hz: f64,
    },
    /// The sample period was not finite and positive.
    Period {
        /// The value given [s].
        seconds: f64,
    },
}

impl fmt::Display for DifferentiatorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cutoff { hz } => write!(
                f,
                "control.piezo.derivative_cutoff_hz = {hz}: must be finite and > 0"
            ),
            Self::AboveNyquist { hz, nyquist_hz } => write!(
                f,
                "control.piezo.derivative_cutoff_hz = {hz}: must be below the Nyquist rate {nyquist_hz} Hz"
            ),
            Self::Period { seconds } => write!(
                f,
                "loop period = {seconds} s (1/control.rate_hz): must be finite and > 0"
            ),
        }
    }
}

impl std::error::Error for DifferentiatorError {}

/// The coefficients of y[n] = b₀·(x[n] − x[n−1]) + p·y[n−1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coefficients {
    /// Gain b₀ [1/s].
    pub b0: f64,
    /// Pole p [-], |p| < 1.
    pub pole: f64,
    /// Sample period T [s].
    pub period: f64,
    /// Cut-off ω_c [rad/s].
    pub omega_c: f64,
}

impl Coefficients {
    /// Designs the filter for a cut-off `cutoff_hz` [Hz] at sample period
    /// `period` [s] with the chosen discretisation.
    pub fn design(
        cutoff_hz: f64,
        period: f64,
        method: Discretisation,
    ) -> Result<Self, DifferentiatorError> {
        if !(period.is_finite() && period > 0.0) {
            return Err(DifferentiatorError::Period { seconds: period });
        }
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0) {
            return Err(DifferentiatorError::Cutoff { hz: cutoff_hz });
        }
        let nyquist_hz = 0.5 / period;
        if cutoff_hz >= nyquist_hz {
            return Err(DifferentiatorError::AboveNyquist {
                hz: cutoff_hz,
                nyquist_hz,
            });
        }
        let omega_c = 2.0 * PI * cutoff_hz;
        let theta = omega_c * period; // ω_c·T in (0, π)
        let phi = 0.5 * theta;
        let (b0, pole) = match method {
            Discretisation::MatchedGain => {
                // b₀ = (1 − p)/T gives the exact slope H ≈ jω at low ω.
                // |H(e^{jθ})|² = b₀²·2(1 − cos θ)/(1 − 2p cos θ + p²) = ω_c²/2
                // ⇔ (1 − r)p² − 2(1 − r c)p + (1 − r) = 0,
                //   r = φ²/(2 sin²φ), c = cos θ, φ = θ/2.
                // The roots multiply to 1; the one inside the unit circle is
                // p = (1 − r)/[(1 − r c) + √D], D = (1 − r c)² − (1 − r)²,
                // with D ≥ 0 and 1 − r c > 0 for every θ in (0, π).
                let r = phi * phi / (2.0 * phi.sin().powi(2));
                let c = theta.cos();
                let a = 1.0 - r * c;
                let d = (a * a - (1.0 - r) * (1.0 - r)).max(0.0);
                let p = (1.0 - r) / (a + d.sqrt());
                ((1.0 - p) / period, p)
            }
            Discretisation::TustinPrewarped => {
                // s = K(z − 1)/(z + 1), K = ω_c / tan(ω_c T/2):
                // H(z) = ω_c K (1 − z⁻¹) / [(K + ω_c) − (K − ω_c) z⁻¹].
                let k = omega_c / phi.tan();
                (omega_c * k / (k + omega_c), (k - omega_c) / (k + omega_c))
            }
        };
        Ok(Self {
            b0,
            pole,
            period,
            omega_c,
        })
    }

    /// The discrete frequency response H(e^{jωT}) at `omega` [rad/s] as
    /// (magnitude [1/s], phase [rad]).
    pub fn response(&self, omega: f64) -> (f64, f64) {
        let w = omega * self.period;
        // numerator b₀(1 − e^{−jw}), denominator 1 − p e^{−jw}
        let (nr, ni) = (self.b0 * (1.0 - w.cos()), self.b0 * w.sin());
        let (dr, di) = (1.0 - self.pole * w.cos(), self.pole * w.sin());
        let mag = (nr * nr + ni * ni).sqrt() / (dr * dr + di * di).sqrt();
        (mag, ni.atan2(nr) - di.atan2(dr))
    }
}
