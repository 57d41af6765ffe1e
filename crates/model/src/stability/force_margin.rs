//! The stability margin of the force loop in contact: how large K_pf may be
//! before Eq. 9, closed through a flexible link, goes unstable.
//!
//! The joint torque and the tip force are not collocated: between them sits
//! the link's flexibility, and the surface is much stiffer than the link.
//! A proportional force gain therefore moves a pole pair of the coupled
//! link–surface system across the imaginary axis at some finite K_pf (about
//! 0.35–0.4 on the reference link, DESIGN.md §3). This module finds that
//! limit on the linearised contact model, so the controller can refuse an
//! unstable gain with a message, before the plant finds out the hard way.
//! It runs once, off the real-time path, on dynamically sized matrices, so
//! it holds for any number of modes N and may allocate.
//!
//! # The linear closed loop
//! Start from Eqs. 4–6 in q = [θ; q_b] (n = N + 1):
//!
//! M q̈ + B q̇ + K q + J_eᵀ f_e = B_τ τ + B_p v_pa, y = J_e q.
//!
//! In contact the Hertz law f_e = K_e δ^{3/2}, δ = y − y₀, is linearised at
//! the desired force f_d, i.e. at δ_d = (f_d/K_e)^{2/3}:
//!
//! f_e ≈ f_d + k_c (J_e Δq), k_c = df/dδ = (3/2) K_e δ_d^{1/2}
//!                                   = 1.5 · K_e^{2/3} · f_d^{1/3}.
//!
//! Eq. 9 with J_eᵀ → the lever ℓ = r_h + L (a joint torque) gives
//!
//! τ = ℓ [(1 + K_pf) f_d − K_pf f_e] = ℓ f_d − K_pf k_c ℓ J_e Δq.
//!
//! The constant parts balance at the equilibrium (the θ row: ℓ f_d = ℓ f_d;
//! the q_b rows: K_b q_b* = −ψ(L) f_d), and what is left is
//!
//! M Δq̈ + B Δq̇ + (K + k_c J_eᵀ J_e + K_pf k_c ℓ B_τ J_e) Δq = B_p v_pa.
//!
//! The last term is not symmetric (force sensed at the tip, torque applied
//! at the joint), which is what lets K_pf destabilise the loop. With the
//! piezo loop closed (Eq. 10) and collocated sensing v_ps = α B̄pᵀ q_b =
//! α B_pᵀ q (Eq. 7), an ideal derivative adds the symmetric terms of
//! Eq. 12: α B_p G1 B_pᵀ to the stiffness and α B_p G2 B_pᵀ to the damping.
//! Optionally ([`PiezoLoop::derivative_cutoff`]) the derivative is the
//! filtered one of [`crate::discrete::differentiator`], H(s) = s ω_c/(s + ω_c),
//! realised with one state z per channel: v̇̂ = ω_c (v_ps − z), ż = v̇̂.
//!
//! The state matrix of x = [Δq; Δq̇] (and z) is
//!
//! A = [[0, I, 0], [−M⁻¹K', −M⁻¹B', ω_c M⁻¹B_p G2], [ω_c α B_pᵀ, 0, −ω_c I]]
//!
//! (K' and B' include the piezo terms; without the filter the z block is
//! absent and K' += α B_p G1 B_pᵀ, B' += α B_p G2 B_pᵀ). Its eigenvalues come
//! from faer's non-symmetric eigenvalue routine.
//!
//! # What is not modelled
//! The sampling (10 kHz, a fraction of a degree of phase at the modes that
//! matter), sensor and amplifier dynamics, and contact loss: this is the
//! small-signal stability of sustained contact, a necessary condition.

use core::fmt;

use faer::Mat;
use nalgebra::{DMatrix, DVector};

use crate::config::{Compact, Compact4, Config, Gains};
use crate::model::RotatingModel;

/// A pole counts as stable only if its damping ratio ζ = −Re λ/|λ| exceeds
/// this [-]. The state matrix is balanced (see [`state_matrix`]) so that
/// the eigen-solver's relative error is near machine precision, far below
/// this; a pole that sits on the axis is called unstable (the safe side).
pub const STABILITY_TOL: f64 = 1e-10;

/// The first K_pf tried when scanning for the limit [-].
pub const KPF_SCAN_START: f64 = 1e-3;

/// Beyond this K_pf [-] the loop is called stable for every gain.
pub const KPF_SCAN_MAX: f64 = 1e4;

/// Relative width of the final bisection bracket of [`max_stable_kpf`] [-].
pub const KPF_TOLERANCE: f64 = 1e-6;

/// The linearised Hertz stiffness k_c = 1.5·K_e^{2/3}·f_d^{1/3} [N/m] of
/// f = K_e·δ^{3/2} (`k_e` [N/m^1.5]) at the force `f_d` [N].
pub fn linearised_contact_stiffness(k_e: f64, f_d: f64) -> f64 {
    1.5 * k_e.powf(2.0 / 3.0) * f_d.cbrt()
}

/// The piezo loop of Eq. 10 closed around the contact model.
#[derive(Debug, Clone, PartialEq)]
pub struct PiezoLoop {
    /// G1 (m×m) [V/V].
    pub g1: DMatrix<f64>,
    /// G2 (m×m) [V·s/V].
    pub g2: DMatrix<f64>,
    /// α of Eq. 7 (v_ps = α·B̄pᵀ·q_b) [V²/(N·m)].
    pub alpha: f64,
    /// ω_c of the differentiator [rad/s]; `None` for an ideal derivative
    /// (exactly Eq. 12).
    pub derivative_cutoff: Option<f64>,
}

/// Everything besides the model and K_pf that the force loop depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceLoopParams {
    /// K_e of the Hertz law [N/m^1.5].
    pub contact_stiffness: f64,
    /// The desired force f_d at which the contact is linearised [N].
    pub desired_force: f64,
    /// The lever ℓ = r_h + L that Eq. 9 multiplies by [m] (the controller's
    /// value; the model's J_e carries the plant's).
    pub lever: f64,
    /// The piezo loop, if structural control is on.
    pub piezo: Option<PiezoLoop>,
}

impl ForceLoopParams {
    /// The parameters the controller would run with: K_e, f_d and the lever
    /// from `config`; with `structural`, the piezo loop with `gains`, the
    /// model's `alpha` and the configured derivative cut-off.
    pub fn from_config(config: &Config, gains: &Gains, alpha: f64, structural: bool) -> Self {
        Self {
            contact_stiffness: config.contact.stiffness,
            desired_force: config.control.force.desired,
            lever: config.hub.radius + config.beam.length,
            piezo: structural.then(|| PiezoLoop {
                g1: gains.g1.matrix().clone(),
                g2: gains.g2.matrix().clone(),
                alpha,
                derivative_cutoff: Some(
                    2.0 * core::f64::consts::PI * config.control.piezo.derivative_cutoff_hz,
                ),
            }),
        }
    }

    /// The same parameters at another desired force `f_d` [N].
    pub fn at_force(&self, f_d: f64) -> Self {
        Self {
            desired_force: f_d,
            ..self.clone()
        }
    }
}

/// A closed-loop pole λ = re + j·im [1/s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pole {
    /// Re λ [1/s]; < 0 is decaying.
    pub re: f64,
    /// Im λ [rad/s], ≥ 0 (the conjugate is implied).
    pub im: f64,
}

impl Pole {
    /// |λ| [rad/s].
    pub fn magnitude(&self) -> f64 {
        self.re.hypot(self.im)
    }

    /// Damping ratio ζ = −Re λ/|λ| [-] (1 for λ = 0 by convention).
    pub fn damping_ratio(&self) -> f64 {
        let m = self.magnitude();
        if m > 0.0 { -self.re / m } else { 1.0 }
    }
}

impl fmt::Display for Pole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.im == 0.0 {
            write!(f, "{} 1/s", Compact4(self.re))
        } else {
            write!(f, "{} ± {}j 1/s", Compact4(self.re), Compact4(self.im))
        }
    }
}

/// The result of one stability evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margin {
    /// The K_pf evaluated [-].
    pub kpf: f64,
    /// The linearised contact stiffness k_c used [N/m].
    pub contact_stiffness: f64,
    /// The pole with the largest real part: it decides stability.
    pub rightmost: Pole,
    /// The pole with the smallest damping ratio ζ.
    pub least_damped: Pole,
    /// Every pole has ζ > [`STABILITY_TOL`] (so Re λ < 0).
    pub stable: bool,
    /// The size of the state matrix: 2(N + 1), plus m with a filtered
    /// derivative.
    pub states: usize,
}

/// Why a margin could not be computed.
#[derive(Debug, Clone, PartialEq)]
pub enum MarginError {
    /// A model or gain matrix had the wrong shape.
    Dimension {
        /// Which matrix.
        what: &'static str,
        /// Expected (rows, columns).
        expected: (usize, usize),
        /// Found (rows, columns).
        got: (usize, usize),
    },
    /// A model or gain matrix held NaN or ±∞.
    NonFinite {
        /// Which matrix.
        what: &'static str,
    },
    /// A scalar parameter broke its rule.
    Parameter {
        /// The parameter (config key where there is one).
        name: &'static str,
        /// Its value.
        value: f64,
        /// The rule.
        rule: &'static str,
    },
    /// The mass matrix is not symmetric positive definite.
    MassNotPositiveDefinite,
    /// The eigenvalue iteration did not converge.
    NoConvergence,
    /// Even K_pf = 0 (feed-forward only) is unstable: no gain is safe.
    UnstableAtZero {
        /// The rightmost pole at K_pf = 0.
        rightmost: Pole,
    },
}

impl fmt::Display for MarginError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Dimension {
                what,
                expected,
                got,
            } => write!(
                f,
                "{what} is {}x{}: expected {}x{}",
                got.0, got.1, expected.0, expected.1
            ),
            Self::NonFinite { what } => write!(f, "{what} holds NaN or infinity: expected finite"),
            Self::Parameter { name, value, rule } => {
                write!(f, "{name} = {}: {rule}", Compact(*value))
            }
            Self::MassNotPositiveDefinite => {
                write!(f, "mass matrix M: expected symmetric positive definite")
            }
            Self::NoConvergence => write!(f, "closed-loop eigenvalues did not converge"),
            Self::UnstableAtZero { rightmost } => write!(
                f,
                "the contact loop is unstable even at control.force.kpf = 0 (rightmost pole {rightmost})"
            ),
        }
    }
}

impl std::error::Error for MarginError {}

/// Why a K_pf was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum KpfError {
    /// K_pf was negative or not finite.
    Invalid {
        /// The value [-].
        value: f64,
    },
    /// The force loop would be unstable.
    Unstable {
        /// The refused K_pf [-].
        value: f64,
        /// The largest stable K_pf found [-].
        limit: f64,
        /// The desired force of the check [N].
        desired_force: f64,
        /// The Hertz stiffness K_e of the check [N/m^1.5]: the limit falls
        /// as K_e grows, so a refusal names it too.
        contact_stiffness: f64,
        /// The rightmost pole at `value`.
        rightmost: Pole,
    },
    /// The margin could not be computed.
    Margin(MarginError),
}

impl fmt::Display for KpfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Invalid { value } => {
                write!(
                    f,
                    "control.force.kpf = {}: must be finite and >= 0",
                    Compact(*value)
                )
            }
            Self::Unstable {
                value,
                limit,
                desired_force,
                contact_stiffness,
                rightmost,
            } if *limit > 0.0 => write!(
                f,
                "control.force.kpf = {}: the force loop in contact is unstable \
                 (rightmost pole {rightmost}); must be < {}, the largest stable \
                 K_pf at control.force.desired = {} N and contact.stiffness = {} N/m^1.5",
                Compact(*value),
                Compact4(*limit),
                Compact(*desired_force),
                Compact(*contact_stiffness)
            ),
            Self::Unstable {
                value,
                desired_force,
                contact_stiffness,
                rightmost,
                ..
            } => write!(
                f,
                "control.force.kpf = {}: the force loop in contact is unstable \
                 (rightmost pole {rightmost}) and no K_pf > 0 is stable at \
                 control.force.desired = {} N and contact.stiffness = {} N/m^1.5: \
                 check contact.stiffness and the model",
                Compact(*value),
                Compact(*desired_force),
                Compact(*contact_stiffness)
            ),
            Self::Margin(e) => write!(f, "control.force.kpf: cannot check stability: {e}"),
        }
    }
}

impl std::error::Error for KpfError {}

impl From<MarginError> for KpfError {
    fn from(e: MarginError) -> Self {
        Self::Margin(e)
    }
}

fn shape(
    what: &'static str,
    got: (usize, usize),
    expected: (usize, usize),
) -> Result<(), MarginError> {
    if got == expected {
        Ok(())
    } else {
        Err(MarginError::Dimension {
            what,
            expected,
            got,
        })
    }
}

fn finite<'a>(
    what: &'static str,
    mut xs: impl Iterator<Item = &'a f64>,
) -> Result<(), MarginError> {
    if xs.all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(MarginError::NonFinite { what })
    }
}

fn positive(name: &'static str, value: f64) -> Result<(), MarginError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(MarginError::Parameter {
            name,
            value,
            rule: "must be finite and > 0",
        })
    }
}

fn check_model(model: &RotatingModel) -> Result<usize, MarginError> {
    let n = model.mass.nrows();
    if n == 0 {
        return Err(MarginError::Dimension {
            what: "mass matrix M",
            expected: (1, 1),
            got: (0, 0),
        });
    }
    shape("mass matrix M", model.mass.shape(), (n, n))?;
    shape("damping matrix B", model.damping.shape(), (n, n))?;
    shape("stiffness matrix K", model.stiffness.shape(), (n, n))?;
    shape("contact Jacobian J_e", model.j_e.shape(), (n, 1))?;
    shape("torque input B_tau", model.b_tau.shape(), (n, 1))?;
    if model.b_p.nrows() != n {
        return Err(MarginError::Dimension {
            what: "piezo input B_p",
            expected: (n, model.b_p.ncols()),
            got: model.b_p.shape(),
        });
    }
    finite("mass matrix M", model.mass.iter())?;
    finite("damping matrix B", model.damping.iter())?;
    finite("stiffness matrix K", model.stiffness.iter())?;
    finite("contact Jacobian J_e", model.j_e.iter())?;
    finite("torque input B_tau", model.b_tau.iter())?;
    finite("piezo input B_p", model.b_p.iter())?;
    Ok(n)
}

/// The linear closed-loop state matrix of the module docs for `kpf`, in
/// balanced coordinates x = [Δq; Δq̇/ω_s; z], ω_s = √‖M⁻¹K'‖_max: the
/// blocks −M⁻¹K' (∝ ω²) and I (∝ 1) of the plain form differ by ω², which
/// costs the eigen-solver digits; the similarity scaling makes both ∝ ω
/// and leaves the eigenvalues unchanged. Its size is 2(N + 1), plus m with
/// a filtered derivative.
pub fn state_matrix(
    model: &RotatingModel,
    params: &ForceLoopParams,
    kpf: f64,
) -> Result<DMatrix<f64>, MarginError> {
    let n = check_model(model)?;
    positive("contact.stiffness", params.contact_stiffness)?;
    positive("control.force.desired", params.desired_force)?;
    positive("lever r_h + L", params.lever)?;
    if !kpf.is_finite() {
        return Err(MarginError::Parameter {
            name: "control.force.kpf",
            value: kpf,
            rule: "must be finite",
        });
    }
    let kc = linearised_contact_stiffness(params.contact_stiffness, params.desired_force);
    let je: &DVector<f64> = &model.j_e;
    // K + k_c J_eᵀJ_e + K_pf k_c ℓ B_τ J_e (J_e is stored as a column).
    let mut k = &model.stiffness + je * je.transpose() * kc;
    k += &model.b_tau * je.transpose() * (kpf * kc * params.lever);
    let mut b = model.damping.clone();
    let m = model.b_p.ncols();
    let mut filter: Option<(f64, DMatrix<f64>)> = None;
    if let Some(p) = &params.piezo {
        shape("gains.g1", p.g1.shape(), (m, m))?;
        shape("gains.g2", p.g2.shape(), (m, m))?;
        finite("gains.g1", p.g1.iter())?;
        finite("gains.g2", p.g2.iter())?;
        positive("alpha (Eq. 7)", p.alpha)?;
        let bp = &model.b_p;
        match p.derivative_cutoff {
            None => {
                // Eq. 12: α B_p G1 B_pᵀ stiffness, α B_p G2 B_pᵀ damping.
                k += bp * &p.g1 * bp.transpose() * p.alpha;
                b += bp * &p.g2 * bp.transpose() * p.alpha;
            }
            Some(wc) => {
                positive("control.piezo.derivative_cutoff_hz (as rad/s)", wc)?;
                // v_pa = −(G1 + ω_c G2) α B_pᵀ q + ω_c G2 z.
                k += bp * (&p.g1 + &p.g2 * wc) * bp.transpose() * p.alpha;
                filter = Some((wc, bp * &p.g2 * wc));
            }
        }
    }
    let chol = model
        .mass
        .clone()
        .cholesky()
        .ok_or(MarginError::MassNotPositiveDefinite)?;
    if (&model.mass - model.mass.transpose()).amax() > 1e-12 * model.mass.amax() {
        return Err(MarginError::MassNotPositiveDefinite);
    }
    let mk = chol.solve(&k);
    let mb = chol.solve(&b);
    // Velocity scale ω_s; x = [q; q̇/ω_s; z] gives q̇-rows divided and
    // q̇-columns multiplied by ω_s.
    let ws = mk.amax().sqrt().max(1.0);
    let extra = if filter.is_some() { m } else { 0 };
    let s = 2 * n + extra;
    let mut a = DMatrix::zeros(s, s);
    for i in 0..n {
        a[(i, n + i)] = ws;
    }
    a.view_mut((n, 0), (n, n)).copy_from(&(-mk / ws));
    a.view_mut((n, n), (n, n)).copy_from(&(-mb));
    if let (Some((wc, bp_g2)), Some(p)) = (filter, &params.piezo) {
        a.view_mut((n, 2 * n), (n, m))
            .copy_from(&(chol.solve(&bp_g2) / ws));
        a.view_mut((2 * n, 0), (m, n))
            .copy_from(&(model.b_p.transpose() * (wc * p.alpha)));
        for i in 0..m {
            a[(2 * n + i, 2 * n + i)] = -wc;
        }
    }
    Ok(a)
}

/// The closed-loop poles at `kpf` and whether all of them decay.
pub fn force_loop_stable(
    model: &RotatingModel,
    params: &ForceLoopParams,
    kpf: f64,
) -> Result<Margin, MarginError> {
    let a = state_matrix(model, params, kpf)?;
    let s = a.nrows();
    let fa = Mat::<f64>::from_fn(s, s, |i, j| a[(i, j)]);
    let eig = fa.eigenvalues().map_err(|_| MarginError::NoConvergence)?;
    let mut rightmost = Pole {
        re: f64::NEG_INFINITY,
        im: 0.0,
    };
    let mut least_damped = Pole { re: 0.0, im: 0.0 };
    let mut zeta_min = f64::INFINITY;
    for l in &eig {
        if !(l.re.is_finite() && l.im.is_finite()) {
            return Err(MarginError::NoConvergence);
        }
        let p = Pole {
            re: l.re,
            im: l.im.abs(),
        };
        if p.re > rightmost.re {
            rightmost = p;
        }
        let z = p.damping_ratio();
        if z < zeta_min {
            zeta_min = z;
            least_damped = p;
        }
    }
    Ok(Margin {
        kpf,
        contact_stiffness: linearised_contact_stiffness(
            params.contact_stiffness,
            params.desired_force,
        ),
        rightmost,
        least_damped,
        stable: zeta_min > STABILITY_TOL && rightmost.re < 0.0,
        states: s,
    })
}

/// The largest K_pf ≥ 0 for which the force loop is stable [-], or
/// `f64::INFINITY` if it is stable up to [`KPF_SCAN_MAX`].
///
/// K_pf is scanned upwards from [`KPF_SCAN_START`] by doubling until the
/// first unstable gain, then the bracket is bisected to a relative width of
/// [`KPF_TOLERANCE`]; the value returned is the stable end of the bracket.
/// This assumes that the stable gains form an interval starting at 0, as
/// they do for a force loop through a flexible link (a narrower stable
/// window above an unstable one is not looked for).
pub fn max_stable_kpf(model: &RotatingModel, params: &ForceLoopParams) -> Result<f64, MarginError> {
    let zero = force_loop_stable(model, params, 0.0)?;
    if !zero.stable {
        return Err(MarginError::UnstableAtZero {
            rightmost: zero.rightmost,
        });
    }
    let mut lo = 0.0;
    let mut hi = KPF_SCAN_START;
    loop {
        if hi > KPF_SCAN_MAX {
            return Ok(f64::INFINITY);
        }
        if force_loop_stable(model, params, hi)?.stable {
            lo = hi;
            hi *= 2.0;
        } else {
            break;
        }
    }
    while hi - lo > KPF_TOLERANCE * hi {
        let mid = 0.5 * (lo + hi);
        if force_loop_stable(model, params, mid)?.stable {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(lo)
}

/// Accepts `kpf` if the force loop is stable with it, and returns its
/// margin; otherwise an error whose Display names `control.force.kpf`, the
/// value and the largest stable K_pf.
pub fn check_kpf(
    model: &RotatingModel,
    params: &ForceLoopParams,
    kpf: f64,
) -> Result<Margin, KpfError> {
    if !(kpf.is_finite() && kpf >= 0.0) {
        return Err(KpfError::Invalid { value: kpf });
    }
    let margin = force_loop_stable(model, params, kpf)?;
    if margin.stable {
        return Ok(margin);
    }
    let limit = match max_stable_kpf(model, params) {
        Ok(l) => l,
        Err(MarginError::UnstableAtZero { .. }) => 0.0,
        Err(e) => return Err(e.into()),
    };
    Err(KpfError::Unstable {
        value: kpf,
        limit,
        desired_force: params.desired_force,
        contact_stiffness: params.contact_stiffness,
        rightmost: margin.rightmost,
    })
}

/// The number of points a [`KpfLimits`] table holds at most.
pub const KPF_TABLE_LEN: usize = 16;

/// The largest stable K_pf as a function of the desired force, tabulated
/// off-line so that a live change of f_d or K_pf can be checked on the
/// real-time thread without allocating.
///
/// k_c grows as f_d^{1/3}, so a larger f_d stiffens the contact and lowers
/// the limit; a K_pf that is safe at one f_d may not be at a higher one.
/// Between two table points, [`KpfLimits::at`] returns the smaller limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KpfLimits {
    force: [f64; KPF_TABLE_LEN],
    kpf: [f64; KPF_TABLE_LEN],
    len: usize,
}

impl KpfLimits {
    /// An empty table: no limit is known, so [`at`](Self::at) is `None`
    /// everywhere and live K_pf or f_d changes are refused.
    pub const fn none() -> Self {
        Self {
            force: [0.0; KPF_TABLE_LEN],
            kpf: [0.0; KPF_TABLE_LEN],
            len: 0,
        }
    }

    /// A table from (f_d [N], largest stable K_pf [-]) points in strictly
    /// increasing f_d; K_pf may be `f64::INFINITY`.
    pub fn from_points(points: &[(f64, f64)]) -> Result<Self, MarginError> {
        if points.len() > KPF_TABLE_LEN {
            return Err(MarginError::Dimension {
                what: "K_pf limit table",
                expected: (KPF_TABLE_LEN, 2),
                got: (points.len(), 2),
            });
        }
        let mut t = Self::none();
        for (i, &(f, k)) in points.iter().enumerate() {
            positive("K_pf table force", f)?;
            if k.is_nan() || k < 0.0 {
                return Err(MarginError::Parameter {
                    name: "K_pf table limit",
                    value: k,
                    rule: "must be >= 0",
                });
            }
            if i > 0 && f <= t.force[i - 1] {
                return Err(MarginError::Parameter {
                    name: "K_pf table force",
                    value: f,
                    rule: "must increase strictly",
                });
            }
            t.force[i] = f;
            t.kpf[i] = k;
            t.len = i + 1;
        }
        Ok(t)
    }

    /// The points (f_d [N], largest stable K_pf [-]).
    pub fn points(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        (0..self.len).map(|i| (self.force[i], self.kpf[i]))
    }

    /// The largest stable K_pf [-] at the desired force `f_d` [N]: the
    /// smaller of the two bracketing points, or `None` outside the table.
    pub fn at(&self, f_d: f64) -> Option<f64> {
        for i in 0..self.len {
            if f_d == self.force[i] {
                return Some(self.kpf[i]);
            }
            if i + 1 < self.len && f_d > self.force[i] && f_d < self.force[i + 1] {
                return Some(self.kpf[i].min(self.kpf[i + 1]));
            }
        }
        None
    }
}

/// Tabulates [`max_stable_kpf`] at `points` (2..=[`KPF_TABLE_LEN`])
/// geometrically spaced desired forces from `f_lo` to `f_hi` [N].
pub fn kpf_limits(
    model: &RotatingModel,
    params: &ForceLoopParams,
    f_lo: f64,
    f_hi: f64,
    points: usize,
) -> Result<KpfLimits, MarginError> {
    positive("K_pf table lowest force", f_lo)?;
    positive("K_pf table highest force", f_hi)?;
    if f_hi <= f_lo {
        return Err(MarginError::Parameter {
            name: "K_pf table highest force",
            value: f_hi,
            rule: "must be above the lowest force",
        });
    }
    if !(2..=KPF_TABLE_LEN).contains(&points) {
        return Err(MarginError::Dimension {
            what: "K_pf limit table",
            expected: (KPF_TABLE_LEN, 2),
            got: (points, 2),
        });
    }
    let mut t = KpfLimits::none();
    let ratio = (f_hi / f_lo).powf(1.0 / (points - 1) as f64);
    for i in 0..points {
        let f = if i + 1 == points {
            f_hi
        } else {
            f_lo * ratio.powi(i as i32)
        };
        t.force[i] = f;
        t.kpf[i] = max_stable_kpf(model, &params.at_force(f))?;
        t.len = i + 1;
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rigid link: q = [θ], M = J, B = B_h, K = 0, J_e = [ℓ].
    fn rigid(j: f64, bh: f64, lever: f64) -> RotatingModel {
        RotatingModel {
            mass: DMatrix::from_element(1, 1, j),
            damping: DMatrix::from_element(1, 1, bh),
            stiffness: DMatrix::zeros(1, 1),
            j_e: DVector::from_element(1, lever),
            b_tau: DVector::from_element(1, 1.0),
            b_p: DMatrix::zeros(1, 0),
        }
    }

    /// Two masses: the hub point x1 = ℓθ (mass m1 = J_h/ℓ²) and the tip
    /// x2 = ℓθ + q_b (mass m2), a spring k and damper c between them,
    /// hub damping b1 on x1, the contact on x2, and one piezo channel
    /// acting on q_b with coefficient `bp`. With q = [θ; q_b] (ψ = 1):
    /// T = ½m1(ℓθ̇)² + ½m2(ℓθ̇ + q̇_b)² → M = [[(m1+m2)ℓ², m2ℓ], [m2ℓ, m2]],
    /// K = diag(0, k), B = diag(b1ℓ², c), J_e = [ℓ, 1], B_p = [0; bp].
    #[allow(clippy::too_many_arguments)]
    fn two_mass(m1: f64, m2: f64, k: f64, b1: f64, c: f64, lever: f64, bp: f64) -> RotatingModel {
        let l = lever;
        RotatingModel {
            mass: DMatrix::from_row_slice(2, 2, &[(m1 + m2) * l * l, m2 * l, m2 * l, m2]),
            damping: DMatrix::from_row_slice(2, 2, &[b1 * l * l, 0.0, 0.0, c]),
            stiffness: DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, k]),
            j_e: DVector::from_row_slice(&[l, 1.0]),
            b_tau: DVector::from_row_slice(&[1.0, 0.0]),
            b_p: DMatrix::from_row_slice(2, 1, &[0.0, bp]),
        }
    }

    /// K_e = 1e6 N/m^1.5 and f_d = 8 N: k_c = 1.5·(1e6)^{2/3}·8^{1/3}
    /// = 1.5·1e4·2 = 3e4 N/m.
    fn params(lever: f64) -> ForceLoopParams {
        ForceLoopParams {
            contact_stiffness: 1e6,
            desired_force: 8.0,
            lever,
            piezo: None,
        }
    }

    /// Stability of a s⁴ + b s³ + c s² + d s + e by Routh–Hurwitz, an
    /// independent check of the eigenvalue path.
    fn hurwitz_quartic(a: f64, b: f64, c: f64, d: f64, e: f64) -> bool {
        a > 0.0 && b > 0.0 && c > 0.0 && d > 0.0 && e > 0.0 && b * c - a * d > 0.0 && {
            d * (b * c - a * d) - b * b * e > 0.0
        }
    }

    /// The two-mass characteristic polynomial in physical coordinates:
    /// det[[m1s² + (b1+c)s + k, −(cs + k) + K k_c], [−(cs + k), m2s² + cs + k + k_c]]
    /// = m1m2 s⁴ + [m1c + (b1+c)m2] s³ + [m1(k+k_c) + b1c + km2] s²
    ///   + [b1(k+k_c) + c k_c(1+K)] s + k k_c(1+K).
    fn two_mass_stable(m1: f64, m2: f64, k: f64, b1: f64, c: f64, kc: f64, kpf: f64) -> bool {
        hurwitz_quartic(
            m1 * m2,
            m1 * c + (b1 + c) * m2,
            m1 * (k + kc) + b1 * c + k * m2,
            b1 * (k + kc) + c * kc * (1.0 + kpf),
            k * kc * (1.0 + kpf),
        )
    }

    #[test]
    fn hertz_linearisation_by_hand() {
        // 1.5·(1e6)^{2/3}·8^{1/3} = 1.5·1e4·2 = 3e4.
        assert!((linearised_contact_stiffness(1e6, 8.0) - 3e4).abs() < 1e-8);
        // Defaults: f_d = 2 N → 1.5e4·2^{1/3} = 1.5e4·1.25992105 = 18898.82 N/m.
        assert!((linearised_contact_stiffness(1e6, 2.0) - 18_898.815_748).abs() < 1e-5);
        // It is df/dδ of K_e δ^1.5 at δ = (f/K_e)^{2/3}: check by a difference.
        let d0 = (2.0f64 / 1e6).powf(2.0 / 3.0);
        let h = 1e-9;
        let num = 1e6 * ((d0 + h).powf(1.5) - (d0 - h).powf(1.5)) / (2.0 * h);
        assert!((num / linearised_contact_stiffness(1e6, 2.0) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn rigid_link_poles_by_hand() {
        // J = 0.175, B_h = 0.1, ℓ = 0.5, k_c = 3e4, K_pf = 0.2:
        // J s² + B_h s + k_c ℓ² (1 + K_pf) = 0, k_c ℓ²(1.2) = 9000;
        // Re = −B_h/(2J) = −0.2857143, Im = √(9000/0.175 − 0.2857143²)
        //    = √(51428.571 − 0.0816) = 226.7783.
        let m = force_loop_stable(&rigid(0.175, 0.1, 0.5), &params(0.5), 0.2).unwrap();
        assert!(m.stable);
        assert_eq!(m.states, 2);
        assert!(
            (m.rightmost.re + 0.285_714_3).abs() < 1e-6,
            "{:?}",
            m.rightmost
        );
        assert!(
            (m.rightmost.im - 226.778_3).abs() < 1e-3,
            "{:?}",
            m.rightmost
        );
        assert_eq!(m.least_damped, m.rightmost);
    }

    #[test]
    fn rigid_link_is_stable_for_every_gain() {
        // The stiffness k_c ℓ²(1 + K_pf) stays positive for all K_pf ≥ 0.
        let model = rigid(0.175, 0.1, 0.5);
        for kpf in [0.0, 0.2, 1.0, 10.0, 1000.0] {
            assert!(
                force_loop_stable(&model, &params(0.5), kpf).unwrap().stable,
                "{kpf}"
            );
        }
        assert_eq!(max_stable_kpf(&model, &params(0.5)).unwrap(), f64::INFINITY);
        assert!(check_kpf(&model, &params(0.5), 50.0).is_ok());
    }

    #[test]
    fn flexible_link_limit_is_link_over_contact_stiffness() {
        // Undamped spring (c = 0), hub damping b1 > 0. Routh–Hurwitz on the
        // quartic above: a3a2 − a4a1 = b1 m2² k > 0 always, and the last
        // condition a1(a3a2 − a4a1) > a3² a0 reads
        // b1(k + k_c)·b1m2²k > b1²m2²·k k_c(1 + K)  ⇔  K < k/k_c,
        // whatever the masses and b1. k = 1.2e4, k_c = 3e4 → K_max = 0.4.
        // The last case's crossing mode (the tip against a heavy hub) has
        // ζ ≈ 1e-7 even at K = 0, so the ζ > STABILITY_TOL rule lands a
        // little (conservatively) below the exact limit.
        for (m1, m2, b1, tol) in [
            (0.2, 0.5, 0.4, 1e-5),
            (0.5, 0.5, 3.0, 1e-5),
            (2.0, 0.1, 0.05, 2e-3),
        ] {
            let model = two_mass(m1, m2, 1.2e4, b1, 0.0, 0.5, 0.0);
            let kmax = max_stable_kpf(&model, &params(0.5)).unwrap();
            assert!(
                (kmax - 0.4).abs() < tol * 0.4,
                "m1={m1} m2={m2} b1={b1}: {kmax}"
            );
            assert!(kmax <= 0.4 + 1e-9);
            // Just above the limit the crossing pair sits at ω² = a1/a3 =
            // (k + k_c)/m2.
            let m = force_loop_stable(&model, &params(0.5), 0.4 * (1.0 + 1e-4)).unwrap();
            assert!(!m.stable);
            let w = ((1.2e4 + 3e4) / m2).sqrt();
            assert!(
                (m.rightmost.im / w - 1.0).abs() < 1e-3,
                "{:?} vs {w}",
                m.rightmost
            );
        }
    }

    #[test]
    fn agrees_with_routh_hurwitz_on_a_damped_link() {
        // With a damper c between the masses there is no short formula; the
        // eigenvalue decision must agree with Routh–Hurwitz on a K grid.
        let (m1, m2, k, b1, c) = (0.3, 0.5, 1.2e4, 0.4, 0.8);
        let model = two_mass(m1, m2, k, b1, c, 0.5, 0.0);
        let mut disagree = 0;
        for i in 0..200 {
            let kpf = i as f64 * 0.01;
            let eig = force_loop_stable(&model, &params(0.5), kpf).unwrap().stable;
            if eig != two_mass_stable(m1, m2, k, b1, c, 3e4, kpf) {
                disagree += 1;
            }
        }
        assert_eq!(disagree, 0);
        // And the bisected limit matches Hurwitz bisection.
        let (mut lo, mut hi) = (0.0, 10.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if two_mass_stable(m1, m2, k, b1, c, 3e4, mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let kmax = max_stable_kpf(&model, &params(0.5)).unwrap();
        assert!((kmax / lo - 1.0).abs() < 1e-5, "{kmax} vs {lo}");
        assert!(kmax > 0.4, "structural damping raises the limit: {kmax}");
    }

    #[test]
    fn stability_is_monotone_in_kpf_and_force() {
        let model = two_mass(0.2, 0.5, 1.2e4, 0.4, 0.0, 0.5, 0.0);
        let kmax = max_stable_kpf(&model, &params(0.5)).unwrap();
        // The rightmost real part grows with K_pf through the crossing.
        let mut last = f64::NEG_INFINITY;
        for i in 0..=40 {
            let kpf = 0.2 + 0.01 * i as f64;
            let m = force_loop_stable(&model, &params(0.5), kpf).unwrap();
            assert!(m.rightmost.re >= last - 1e-9, "{kpf}");
            assert_eq!(m.stable, kpf < kmax, "{kpf}");
            last = m.rightmost.re;
        }
        // k_c ∝ f_d^{1/3}, so K_max = k/k_c falls as f_d^{−1/3}:
        // f_d = 1 N → k_c = 1.5e4, K_max = 0.8; f_d = 64 N → 6e4, 0.2.
        let k1 = max_stable_kpf(&model, &params(0.5).at_force(1.0)).unwrap();
        let k64 = max_stable_kpf(&model, &params(0.5).at_force(64.0)).unwrap();
        assert!(
            (k1 - 0.8).abs() < 1e-5 && (k64 - 0.2).abs() < 1e-5,
            "{k1} {k64}"
        );
    }

    #[test]
    fn ideal_piezo_loop_is_eq_12() {
        // A collocated channel on q_b with coefficient b_p = 0.5, α = 2,
        // G1 = 100, G2 = 0.4: Eq. 12 adds α b_p² G1 = 50 N/m to k and
        // α b_p² G2 = 0.2 N·s/m of damping c between the masses.
        let (m1, m2, k, b1) = (0.3, 0.5, 1.2e4, 0.4);
        let model = two_mass(m1, m2, k, b1, 0.0, 0.5, 0.5);
        let mut p = params(0.5);
        p.piezo = Some(PiezoLoop {
            g1: DMatrix::from_element(1, 1, 100.0),
            g2: DMatrix::from_element(1, 1, 0.4),
            alpha: 2.0,
            derivative_cutoff: None,
        });
        for i in 0..100 {
            let kpf = i as f64 * 0.01;
            let eig = force_loop_stable(&model, &p, kpf).unwrap().stable;
            assert_eq!(
                eig,
                two_mass_stable(m1, m2, k + 50.0, b1, 0.2, 3e4, kpf),
                "{kpf}"
            );
        }
        // The filtered derivative converges to the ideal one as ω_c → ∞.
        let ideal = max_stable_kpf(&model, &p).unwrap();
        let mut pf = p.clone();
        pf.piezo.as_mut().unwrap().derivative_cutoff = Some(1e7);
        let m = force_loop_stable(&model, &pf, 0.1).unwrap();
        assert_eq!(m.states, 5);
        let filtered = max_stable_kpf(&model, &pf).unwrap();
        assert!(
            (filtered / ideal - 1.0).abs() < 1e-3,
            "{filtered} vs {ideal}"
        );
    }

    #[test]
    fn more_modes_are_handled() {
        // N = 3: a stack of masses, nothing assumes N = 1. Three flexible
        // coordinates, all modes lightly damped: the limit is finite and a
        // stable K_pf passes, an unstable one is refused by name.
        let n = 4;
        let mut mass = DMatrix::<f64>::identity(n, n) * 0.2;
        mass[(0, 0)] = 0.5;
        for i in 1..n {
            mass[(0, i)] = 0.02;
            mass[(i, 0)] = 0.02;
        }
        let stiffness = DMatrix::from_diagonal(&DVector::from_row_slice(&[0.0, 2e4, 2e5, 8e5]));
        let mut damping = DMatrix::from_diagonal(&DVector::from_row_slice(&[0.1, 1.0, 3.0, 6.0]));
        damping[(0, 0)] = 0.1;
        let model = RotatingModel {
            mass,
            damping,
            stiffness,
            j_e: DVector::from_row_slice(&[0.5, 0.8, -0.6, 0.4]),
            b_tau: DVector::from_row_slice(&[1.0, 0.0, 0.0, 0.0]),
            b_p: DMatrix::zeros(n, 0),
        };
        let kmax = max_stable_kpf(&model, &params(0.5)).unwrap();
        assert!(kmax.is_finite() && kmax > 0.0, "{kmax}");
        assert_eq!(
            force_loop_stable(&model, &params(0.5), 0.0).unwrap().states,
            8
        );
        assert!(check_kpf(&model, &params(0.5), 0.9 * kmax).is_ok());
        let e = check_kpf(&model, &params(0.5), 1.5 * kmax).unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("control.force.kpf = "), "{msg}");
        assert!(msg.contains(&Compact4(kmax).to_string()), "{msg}");
        assert!(msg.contains("contact.stiffness"), "{msg}");
        match e {
            KpfError::Unstable { value, limit, .. } => {
                assert_eq!(value, 1.5 * kmax);
                assert_eq!(limit, kmax);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn check_kpf_names_key_value_and_limit() {
        let model = two_mass(0.2, 0.5, 1.2e4, 0.4, 0.0, 0.5, 0.0);
        let e = check_kpf(&model, &params(0.5), 0.5).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("control.force.kpf = 0.5"), "{msg}");
        assert!(msg.contains("must be < 0.4,"), "{msg}");
        assert!(check_kpf(&model, &params(0.5), 0.39).is_ok());
        assert_eq!(
            check_kpf(&model, &params(0.5), -0.1).unwrap_err(),
            KpfError::Invalid { value: -0.1 }
        );
        assert!(check_kpf(&model, &params(0.5), f64::NAN).is_err());
    }

    #[test]
    fn bad_models_are_refused() {
        let mut model = two_mass(0.2, 0.5, 1.2e4, 0.4, 0.0, 0.5, 0.0);
        model.j_e = DVector::from_row_slice(&[0.5]);
        let e = force_loop_stable(&model, &params(0.5), 0.1).unwrap_err();
        assert!(
            matches!(
                e,
                MarginError::Dimension {
                    what: "contact Jacobian J_e",
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(e.to_string(), "contact Jacobian J_e is 1x1: expected 2x1");
        let mut model = two_mass(0.2, 0.5, 1.2e4, 0.4, 0.0, 0.5, 0.0);
        model.mass[(1, 1)] = -1.0;
        assert_eq!(
            force_loop_stable(&model, &params(0.5), 0.1).unwrap_err(),
            MarginError::MassNotPositiveDefinite
        );
        let mut model = two_mass(0.2, 0.5, 1.2e4, 0.4, 0.0, 0.5, 0.0);
        model.stiffness[(1, 1)] = f64::NAN;
        assert!(matches!(
            force_loop_stable(&model, &params(0.5), 0.1),
            Err(MarginError::NonFinite { .. })
        ));
        let model = two_mass(0.2, 0.5, 1.2e4, 0.4, 0.0, 0.5, 0.0);
        let mut p = params(0.5);
        p.desired_force = 0.0;
        let e = force_loop_stable(&model, &p, 0.1).unwrap_err();
        assert_eq!(
            e.to_string(),
            "control.force.desired = 0: must be finite and > 0"
        );
        p = params(0.5);
        p.piezo = Some(PiezoLoop {
            g1: DMatrix::zeros(2, 2),
            g2: DMatrix::zeros(1, 1),
            alpha: 1.0,
            derivative_cutoff: None,
        });
        assert!(matches!(
            force_loop_stable(&model, &p, 0.1),
            Err(MarginError::Dimension {
                what: "gains.g1",
                ..
            })
        ));
    }

    #[test]
    fn unstable_without_force_gain_is_reported() {
        // Negative hub damping: even K_pf = 0 is unstable.
        let model = rigid(0.175, -0.1, 0.5);
        assert!(matches!(
            max_stable_kpf(&model, &params(0.5)),
            Err(MarginError::UnstableAtZero { .. })
        ));
        match check_kpf(&model, &params(0.5), 0.1).unwrap_err() {
            KpfError::Unstable { limit, .. } => assert_eq!(limit, 0.0),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn limit_table_is_conservative() {
        let model = two_mass(0.2, 0.5, 1.2e4, 0.4, 0.0, 0.5, 0.0);
        // From 1 N to 64 N: K_max = 0.4·(8/f)^{1/3}, 0.8 at 1 N, 0.2 at 64 N.
        let t = kpf_limits(&model, &params(0.5), 1.0, 64.0, 7).unwrap();
        let pts: Vec<_> = t.points().collect();
        assert_eq!(pts.len(), 7);
        // Points 1, 2, 4, 8, 16, 32, 64 N; K_max(8 N) = 0.4.
        assert!((pts[3].0 - 8.0).abs() < 1e-12 && (pts[3].1 - 0.4).abs() < 1e-5);
        assert!((t.at(1.0).unwrap() - 0.8).abs() < 1e-5);
        // Between 8 and 16 N the smaller limit (at 16 N, 0.4/2^{1/3} = 0.31748).
        assert!((t.at(10.0).unwrap() - 0.317_48).abs() < 1e-4);
        assert!(t.at(0.5).is_none() && t.at(65.0).is_none());
        assert!(KpfLimits::none().at(2.0).is_none());
        let t = KpfLimits::from_points(&[(1.0, 0.5), (2.0, f64::INFINITY)]).unwrap();
        assert_eq!(t.at(1.5), Some(0.5));
        assert_eq!(t.at(2.0), Some(f64::INFINITY));
        assert!(KpfLimits::from_points(&[(2.0, 0.5), (1.0, 0.5)]).is_err());
        assert!(KpfLimits::from_points(&[(1.0, f64::NAN)]).is_err());
    }

    #[test]
    fn params_from_config() {
        let cfg = Config::embedded_default().unwrap();
        let gains: Gains = crate::config::parse_toml(crate::config::DEFAULT_GAINS_TOML).unwrap();
        let p = ForceLoopParams::from_config(&cfg, &gains, 3.0, true);
        assert_eq!(p.lever, 0.5);
        assert_eq!(p.desired_force, 2.0);
        assert_eq!(p.contact_stiffness, 1e6);
        let pl = p.piezo.unwrap();
        assert_eq!(pl.g1.shape(), (4, 4));
        assert!(
            (pl.derivative_cutoff.unwrap() - 2.0 * core::f64::consts::PI * 2000.0).abs() < 1e-9
        );
        assert!(
            ForceLoopParams::from_config(&cfg, &gains, 3.0, false)
                .piezo
                .is_none()
        );
    }
}
