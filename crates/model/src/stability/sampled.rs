//! The piezo loop as it really runs: sampled, held, differentiated and
//! amplified — the check that Eq. 12 cannot make.
//!
//! Eq. 12 closes the collocated loop in continuous time, where any positive
//! definite G1, G2 is stable for any number of modes (the paper's spillover
//! argument). The real loop is not continuous: the controller samples v_ps
//! every period T, differentiates with a first-order filter, holds its
//! command for a period (ZOH), and the amplifier lags behind it. Together
//! these add about ω·T + ω/ω_amp of phase lag at mode frequency ω. Because
//! the piezo coupling B̄p grows with curvature, the loop gain on a high mode
//! is thousands of times that on mode 1, and the lag turns that gain into
//! negative damping: a design that is perfectly stable by Eq. 12 can make
//! mode 7 or 8 of the plant unstable at 10 kHz.
//!
//! [`sampled_loop`] builds the exact discrete-time closed loop of the clamped
//! link (N modes, exact ZOH discretisation), the controller's differentiator
//! (the same [`crate::discrete::differentiator`] coefficients the daemon uses) and
//! a first-order amplifier, and returns its spectral radius: < 1 is stable.

use nalgebra::DMatrix;

use core::fmt;

use super::closed_loop::{ExpmError, PlantTerm, expm};
use crate::discrete::differentiator::{Coefficients, DifferentiatorError, Discretisation};
use crate::model::{StructuralModel, modal};

/// Why the sampled loop could not be analysed.
#[derive(Debug, Clone, PartialEq)]
pub enum SampledError {
    /// The differentiator could not be designed (its cut-off or the
    /// period is out of range; the message names the key).
    Differentiator(DifferentiatorError),
    /// The matrix exponential of the clamped link over one period was
    /// refused ([`expm`]).
    Exponential(ExpmError),
    /// The eigen-solver failed.
    Modal(modal::ModalError),
}

impl fmt::Display for SampledError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Differentiator(e) => write!(f, "sampled piezo loop: {e}"),
            Self::Exponential(e) => write!(
                f,
                "sampled piezo loop: matrix exponential of the clamped link over one period \
                 (control.rate_hz): {e}; the link's fastest mode (from {}) or {} is far too \
                 fast for the loop period",
                PlantTerm::Structure.keys(),
                PlantTerm::Amplifier.keys()
            ),
            Self::Modal(e) => write!(f, "sampled piezo loop: {e}"),
        }
    }
}

impl std::error::Error for SampledError {}

impl From<modal::ModalError> for SampledError {
    fn from(e: modal::ModalError) -> Self {
        Self::Modal(e)
    }
}

/// The sampled-data loop's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampledLoop {
    /// Loop rate [Hz].
    pub rate_hz: f64,
    /// Differentiator cut-off [Hz].
    pub derivative_cutoff_hz: f64,
    /// Amplifier first-order bandwidth [Hz]; infinite for an ideal one.
    pub amplifier_bandwidth_hz: f64,
}

impl SampledLoop {
    /// The loop as configured (`control.rate_hz`, the differentiator
    /// cut-off and `plant.amplifier_bandwidth_hz`).
    pub fn from_config(cfg: &crate::config::Config) -> Self {
        Self {
            rate_hz: cfg.control.rate_hz,
            derivative_cutoff_hz: cfg.control.piezo.derivative_cutoff_hz,
            amplifier_bandwidth_hz: cfg.plant.amplifier_bandwidth_hz,
        }
    }
}

/// The least stable pole of the sampled loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampledMargin {
    /// Spectral radius of the one-period transition matrix (< 1: stable).
    pub radius: f64,
    /// The frequency of that pole, |arg λ|/T [rad/s].
    pub omega: f64,
}

impl SampledMargin {
    /// Whether the loop is asymptotically stable.
    pub fn stable(&self) -> bool {
        self.radius < 1.0
    }
}

/// The closed sampled loop v_pa = −G1·v_ps − G2·D(v_ps) on the clamped
/// `model` (use the plant model: all its modes count).
pub fn sampled_loop(
    model: &StructuralModel,
    g1: &DMatrix<f64>,
    g2: &DMatrix<f64>,
    lp: &SampledLoop,
) -> Result<SampledMargin, SampledError> {
    let n = model.modes();
    let m = model.channels();
    let t = 1.0 / lp.rate_hz;
    let coeffs = Coefficients::design(lp.derivative_cutoff_hz, t, Discretisation::default())
        .map_err(SampledError::Differentiator)?;
    let amp = lp.amplifier_bandwidth_hz.is_finite();
    let w_amp = std::f64::consts::TAU * lp.amplifier_bandwidth_hz;
    // Continuous plant with the amplifier output u as input:
    // [q; q̇; u]' = [[0, I, 0], [−K, −C, B̄p], [0, 0, −w_a I]] [q; q̇; u] + [0; 0; w_a I] v
    let na = if amp { m } else { 0 };
    let nc = 2 * n + na;
    let mut a = DMatrix::zeros(nc, nc);
    let mut b = DMatrix::zeros(nc, m);
    for i in 0..n {
        a[(i, n + i)] = 1.0;
        for j in 0..n {
            a[(n + i, j)] = -model.k_b[(i, j)];
            a[(n + i, n + j)] = -model.c_b[(i, j)];
        }
        for j in 0..m {
            if amp {
                a[(n + i, 2 * n + j)] = model.bp[(i, j)];
            } else {
                b[(n + i, j)] = model.bp[(i, j)];
            }
        }
    }
    for j in 0..na {
        a[(2 * n + j, 2 * n + j)] = -w_amp;
        b[(2 * n + j, j)] = w_amp;
    }
    // Exact ZOH: exp([[A, B], [0, 0]]·T).
    let mut big = DMatrix::zeros(nc + m, nc + m);
    big.view_mut((0, 0), (nc, nc)).copy_from(&(&a * t));
    big.view_mut((0, nc), (nc, m)).copy_from(&(&b * t));
    let e = expm(&big).map_err(SampledError::Exponential)?;
    let ad = e.view((0, 0), (nc, nc)).into_owned();
    let bd = e.view((0, nc), (nc, m)).into_owned();
    // Sensor, Eq. 7: y = α·B̄pᵀ·q.
    let mut c = DMatrix::zeros(m, nc);
    for j in 0..m {
        for i in 0..n {
            c[(j, i)] = model.alpha * model.bp[(i, j)];
        }
    }
    // Closed loop in z = [x; y_prev; d_prev]:
    // d = b0·(C x − y_prev) + p·d_prev, v = −G1·C x − G2·d.
    let s = nc + 2 * m;
    let mut d_row = DMatrix::zeros(m, s);
    d_row.view_mut((0, 0), (m, nc)).copy_from(&(&c * coeffs.b0));
    for j in 0..m {
        d_row[(j, nc + j)] = -coeffs.b0;
        d_row[(j, nc + m + j)] = coeffs.pole;
    }
    let mut c_row = DMatrix::zeros(m, s);
    c_row.view_mut((0, 0), (m, nc)).copy_from(&c);
    let v_row = -(g1 * &c_row) - g2 * &d_row;
    let mut f = DMatrix::zeros(s, s);
    f.view_mut((0, 0), (nc, nc)).copy_from(&ad);
    let fx = f.view((0, 0), (nc, s)).into_owned() + &bd * &v_row;
    f.view_mut((0, 0), (nc, s)).copy_from(&fx);
    f.view_mut((nc, 0), (m, s)).copy_from(&c_row);
    f.view_mut((nc + m, 0), (m, s)).copy_from(&d_row);
    // Balance the units (q, q̇ = ω q, volts) before the eigen-solve.
    let mut scale = vec![1.0; s];
    for i in 0..n {
        scale[n + i] = model.omega[i];
    }
    let v_scale = model.alpha * model.bp.amax().max(f64::MIN_POSITIVE);
    for item in scale.iter_mut().skip(2 * n) {
        *item = v_scale;
    }
    for k in 0..m {
        scale[nc + m + k] = v_scale * coeffs.omega_c;
    }
    let f = DMatrix::from_fn(s, s, |i, j| f[(i, j)] * scale[j] / scale[i]);
    let poles = modal::eigen(&f)?;
    let worst = poles
        .iter()
        .max_by(|x, y| x.lambda.norm().total_cmp(&y.lambda.norm()))
        .ok_or(modal::ModalError::EigenSolver)?;
    Ok(SampledMargin {
        radius: worst.lambda.norm(),
        omega: worst.lambda.arg().abs() / t,
    })
}

impl SampledMargin {
    /// The slowest decay rate, −ln(radius)·rate [1/s] (> 0: stable).
    pub fn decay_rate(&self, rate_hz: f64) -> f64 {
        -self.radius.ln() * rate_hz
    }
}

/// The largest factor s ∈ [0, 1] such that s·G1, s·G2 keep every pole of
/// the sampled loop decaying at least at `min_decay` [1/s] (bisection; 1 if
/// the gains already do).
pub fn stable_gain_scale(
    model: &StructuralModel,
    g1: &DMatrix<f64>,
    g2: &DMatrix<f64>,
    lp: &SampledLoop,
    min_decay: f64,
) -> Result<f64, SampledError> {
    let ok = |s: f64| -> Result<bool, SampledError> {
        Ok(sampled_loop(model, &(g1 * s), &(g2 * s), lp)?.decay_rate(lp.rate_hz) >= min_decay)
    };
    if ok(1.0)? {
        return Ok(1.0);
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if ok(mid)? { lo = mid } else { hi = mid }
    }
    Ok(lo)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn plant(modes: usize) -> StructuralModel {
        let mut c = Config::embedded_default().unwrap();
        c.plant.modes = modes;
        StructuralModel::plant(&c).unwrap()
    }

    const LOOP: SampledLoop = SampledLoop {
        rate_hz: 10_000.0,
        derivative_cutoff_hz: 2000.0,
        amplifier_bandwidth_hz: 20_000.0,
    };

    #[test]
    fn open_loop_radius_is_the_lightest_damped_mode() {
        let m = plant(4);
        let z = DMatrix::zeros(4, 4);
        let r = sampled_loop(&m, &z, &z, &LOOP).unwrap();
        // |e^{λT}| = e^{−ζωT} for the mode with the smallest ζω (mode 1).
        let expect = (-0.01 * m.omega[0] / LOOP.rate_hz).exp();
        assert!((r.radius - expect).abs() < 1e-9, "{} vs {expect}", r.radius);
    }

    #[test]
    fn small_gain_damps_but_large_gain_destabilises_high_modes() {
        let m = plant(8);
        let z = DMatrix::zeros(4, 4);
        let open = sampled_loop(&m, &z, &z, &LOOP).unwrap();
        let small = sampled_loop(&m, &z, &(DMatrix::identity(4, 4) * 1e-3), &LOOP).unwrap();
        assert!(
            small.stable() && small.radius < open.radius,
            "{small:?} vs {open:?}"
        );
        // Eq. 12 is stable for any positive definite G2, but sampling, the
        // differentiator and the amplifier make a large one unstable.
        let big = DMatrix::identity(4, 4) * 0.5;
        let eq12 = modal::closed_loop(&m, &z, &big).unwrap();
        assert!(
            eq12.modes.iter().all(|md| md.zeta > 0.0)
                && eq12.real.iter().all(|p| p.lambda.re < 0.0)
        );
        let sampled = sampled_loop(&m, &z, &big, &LOOP).unwrap();
        assert!(!sampled.stable(), "{sampled:?}");
        assert!(
            sampled.omega > m.omega[3],
            "the unstable pole lies beyond the design band: {sampled:?}"
        );
        let s = stable_gain_scale(&m, &z, &big, &LOOP, 0.1).unwrap();
        assert!(s > 0.0 && s < 1.0);
        assert!(sampled_loop(&m, &z, &(&big * s), &LOOP).unwrap().stable());
    }
}
