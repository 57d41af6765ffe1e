//! The whole control loop as it really runs, as one discrete-time linear
//! system: the link (joint, every plant mode, the tip mass), the Hertz
//! contact linearised at f_d, the amplifiers' first-order lag, the
//! zero-order hold, an output delay of up to one period, and the
//! controller's own discrete filters — whatever the profile.
//!
//! This is the model behind three guarantees:
//! - `flexlink design` (the flexlink profile) keeps every pole of this
//!   system inside the unit circle with a damping margin, on every plant
//!   of the robustness set, as a *constraint* of its optimisation;
//! - `flexlinkd` refuses, at start-up, gains whose loop is unstable on the
//!   configured plant or on any plant of the set ([`robustness_report`]);
//! - `flexlink design --json` reports its spectral radius and smallest
//!   damping ratio for every plant of the set, free and in contact.
//!
//! # The loop
//! Plant, in continuous time, with q = [θ; q_b] (dimension D = 1 + N) and
//! the amplifier outputs v (m):
//!
//! ```text
//! M q̈ + B q̇ + (K + k_c·J_eᵀJ_e) q = B_τ τ + B_p v            (Eq. 4, contact linearised)
//! v̇ = ω_a (v_cmd − v)                                          (amplifier lag)
//! y = [θ, θ̇, f = k_c·J_e q, v_ps = S q_b]                      (sensors; f = 0 in free motion)
//! ```
//!
//! k_c = 1.5·K_e·δ₀^½ with K_e·δ₀^1.5 = f_d is the slope of the Hertz law
//! at the operating point (Eq. 8 linearised); f and y are deviations from
//! it. Sampling at T with a zero-order hold, the command computed from
//! y_k reaches the plant after the output delay d ∈ [0, T]: over
//! [t_k, t_k + d] the previous command still acts, over [t_k + d, t_{k+1}]
//! the new one (both ZOH pieces are exact matrix exponentials). With
//! d = 0 this is the lockstep loop exactly; a real-time loop whose plant
//! applies the command at its next period boundary has d = T.
//!
//! The controller is any discrete state-space system
//! x_k⁺ = A_k x_k + B_k y, u = C_k x_k + D_k y with u = [τ_fb, v_pa]
//! ([`crate::discrete::rate_feedback::DiscreteSs`]); the paper's Eq. 10 with its
//! differentiator is one ([`paper_controller`]), the flexlink profile's
//! rate feedback another. The joint loop around it depends on the regime:
//!
//! | [`Regime`] | plant | joint torque |
//! |---|---|---|
//! | `Approach` | free | τ = −K_p θ − K_d θ̇ (the approach PD about its reference) |
//! | `Contact`  | contact, k_c | τ = −ℓ·K_pf·f + τ_fb (Eq. 9 about f_d, plus the law's correction) |
//! | `Flight`   | free | τ = τ_fb (Eq. 9 with f = 0: between bounces, in contact mode) |
//!
//! The closed loop's state is [plant; controller; previous command] and its
//! one-period transition matrix F gives the poles z; each is reported as
//! the continuous equivalent s = ln(z)/T with ω = |s| and ζ = −Re s/|s|.
//! Before the eigen-solve F is balanced (a diagonal similarity, so the
//! poles are unchanged): q in m·√kg, q̇ and volts differ by ten orders of
//! magnitude otherwise.
//!
//! # When the matrix functions refuse
//! The ZOH is nalgebra's matrix exponential, which unwraps an internal LU
//! solve and panics (or, through a saturating cast, squares for ever) once
//! the powers of its argument overflow: a contact stiffness of 10⁴⁰ N/m
//! did that at start-up. So every exponential goes through [`expm`], which
//! refuses a non-finite argument or one with ‖M‖₁ > [`MAX_EXPM_NORM`]
//! (where nalgebra's algorithm is proven to stay finite), and a result that
//! overflowed. [`PlantCase::sample`] turns a refusal into
//! [`LoopError::Exponential`], which says which term of the plant made the
//! argument that large ([`PlantTerm`], with the config keys behind it). The
//! config's bounds (`crates/model/src/config/`) keep every physical plant well inside
//! the limit; this is the net under them.

use core::fmt;

use nalgebra::{Complex, DMatrix};

use crate::discrete::rate_feedback::DiscreteSs;
use crate::model::{StructuralModel, modal};

/// The joint loop and contact state of one analysis (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Regime {
    /// Free motion under the approach PD.
    Approach {
        /// K_p [N·m/rad].
        kp: f64,
        /// K_d [N·m·s/rad].
        kd: f64,
    },
    /// In contact, Hertz linearised, Eq. 9 plus the law's torque.
    Contact {
        /// k_c, the linearised contact stiffness [N/m].
        stiffness: f64,
        /// ℓ = r_h + L [m].
        lever: f64,
        /// K_pf [-].
        kpf: f64,
    },
    /// Free motion in contact mode (between bounces): τ = τ_fb.
    Flight,
}

impl Regime {
    /// "approach", "contact" or "flight".
    pub fn name(&self) -> &'static str {
        match self {
            Self::Approach { .. } => "approach",
            Self::Contact { .. } => "contact",
            Self::Flight => "flight",
        }
    }
}

/// The slope of the Hertz law K_e·δ^1.5 at the force f_d [N/m]:
/// k_c = 1.5·K_e^(2/3)·f_d^(1/3).
pub fn linearised_contact_stiffness(k_e: f64, f_d: f64) -> f64 {
    1.5 * k_e.powf(2.0 / 3.0) * f_d.powf(1.0 / 3.0)
}

/// Why a loop could not be analysed.
#[derive(Debug, Clone, PartialEq)]
pub enum LoopError {
    /// A parameter is non-finite or out of range.
    Parameter {
        /// Its name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The rule.
        rule: &'static str,
    },
    /// The controller's inputs/outputs do not match the plant's m.
    Channels {
        /// (inputs, outputs) expected: (3 + m, 1 + m).
        expected: (usize, usize),
        /// (inputs, outputs) of the controller.
        got: (usize, usize),
    },
    /// The eigen-solver failed.
    Modal(modal::ModalError),
    /// The matrix exponential of the sampled plant was refused or failed
    /// ([`expm`]).
    Exponential {
        /// The largest term of the plant's state matrix, the likely cause.
        term: PlantTerm,
        /// The sub-interval of the ZOH [s].
        interval: f64,
        /// What [`expm`] reported.
        error: ExpmError,
    },
}

/// A term of the sampled plant's state matrix, named by the config keys it
/// comes from (for [`LoopError::Exponential`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantTerm {
    /// k_c·J_eᵀJ_e, the linearised contact.
    Contact,
    /// The link's own stiffness (its fastest mode).
    Structure,
    /// Joint and modal damping.
    Damping,
    /// The amplifier lag ω_a.
    Amplifier,
    /// The inputs: torque over inertia, piezo coupling over mass.
    Inputs,
}

impl PlantTerm {
    /// The config keys behind the term.
    pub fn keys(self) -> &'static str {
        match self {
            Self::Contact => {
                "control.force.desired (or the K_pf table's forces up to supervisor.force_limit) \
                 and contact.stiffness"
            }
            Self::Structure => {
                "plant.modes and the link: beam.flexural_rigidity, beam.mass_per_length, \
                 beam.length, tip.mass, hub.inertia, piezo.*"
            }
            Self::Damping => "hub.damping and model.modal_damping",
            Self::Amplifier => "plant.amplifier_bandwidth_hz",
            Self::Inputs => "hub.inertia, tip.mass, tip.inertia and piezo.material.d31",
        }
    }
}

impl fmt::Display for PlantTerm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Contact => "the contact stiffness",
            Self::Structure => "the link's fastest mode",
            Self::Damping => "the damping",
            Self::Amplifier => "the amplifier bandwidth",
            Self::Inputs => "the input gains",
        })
    }
}

/// Why [`expm`] refused its argument or its result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ExpmError {
    /// An entry of the argument is NaN or infinite.
    NotFinite,
    /// ‖M‖₁ is above [`MAX_EXPM_NORM`].
    TooLarge {
        /// ‖M‖₁.
        norm: f64,
    },
    /// The result is not finite (e^M overflowed).
    Overflow {
        /// ‖M‖₁.
        norm: f64,
    },
}

impl fmt::Display for ExpmError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use crate::config::Compact4;
        match self {
            Self::NotFinite => write!(f, "expected a finite argument, got NaN or infinity"),
            Self::TooLarge { norm } => write!(
                f,
                "expected a 1-norm of at most {}, got {}",
                Compact4(MAX_EXPM_NORM),
                Compact4(*norm)
            ),
            Self::Overflow { norm } => write!(
                f,
                "the result overflowed (argument 1-norm {})",
                Compact4(*norm)
            ),
        }
    }
}

impl std::error::Error for ExpmError {}

/// The largest 1-norm [`expm`] accepts. nalgebra's scaling-and-squaring
/// Padé algorithm forms powers of its argument up to the 27th of |M|
/// before it scales; below 10¹⁰ they stay finite (10²⁷⁰), so its internal
/// LU solve cannot meet a NaN and its squaring count stays small. A
/// physical plant sampled at the loop rate is far below it (the default
/// 16-mode plant at 10 kHz: about 10⁷).
pub const MAX_EXPM_NORM: f64 = 1e10;

/// e^M, or why not: refuses a non-finite `m` or one with ‖M‖₁ above
/// [`MAX_EXPM_NORM`], and a result that is not finite. Never panics.
pub fn expm(m: &DMatrix<f64>) -> Result<DMatrix<f64>, ExpmError> {
    if m.iter().any(|x| !x.is_finite()) {
        return Err(ExpmError::NotFinite);
    }
    let norm = m.column_iter().map(|c| c.lp_norm(1)).fold(0.0, f64::max);
    // The entries are finite, so the norm is a number (or +inf).
    if norm > MAX_EXPM_NORM {
        return Err(ExpmError::TooLarge { norm });
    }
    if m.is_empty() {
        return Ok(m.clone());
    }
    let e = m.exp();
    if e.iter().all(|x| x.is_finite()) {
        Ok(e)
    } else {
        Err(ExpmError::Overflow { norm })
    }
}

impl fmt::Display for LoopError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Parameter { name, value, rule } => write!(f, "{name} = {value:e}: {rule}"),
            Self::Channels { expected, got } => write!(
                f,
                "controller has {} inputs and {} outputs: expected {} and {} for this plant",
                got.0, got.1, expected.0, expected.1
            ),
            Self::Modal(e) => write!(f, "closed-loop eigenvalues: {e}"),
            Self::Exponential {
                term,
                interval,
                error,
            } => write!(
                f,
                "matrix exponential of the plant over {} s: {error}; the largest term is {term} \
                 (from {}), far too fast for the loop period",
                crate::config::Compact4(*interval),
                term.keys()
            ),
        }
    }
}

impl std::error::Error for LoopError {}

/// One plant of an analysis: the link with its sensors and devices.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantCase {
    /// The structural model (its N modes are the plant's).
    pub model: StructuralModel,
    /// The sensor matrix, m × N (Eq. 7's α·B̄pᵀ, or the exact one).
    pub sensor: DMatrix<f64>,
    /// Amplifier first-order bandwidth [Hz]; infinite: ideal amplifier.
    pub amplifier_bandwidth_hz: f64,
    /// Extra delay of the command [s], in [0, T].
    pub output_delay: f64,
}

/// A plant sampled at T for one regime: x⁺ = A x + B₁ u_prev + B₀ u,
/// y = C x, with u = [τ, v_cmd].
#[derive(Debug, Clone, PartialEq)]
pub struct SampledPlant {
    /// A (n × n).
    pub a: DMatrix<f64>,
    /// B₁: the previous command over [0, d] (n × (1 + m)); zero if d = 0.
    pub b_prev: DMatrix<f64>,
    /// B₀: the new command over [d, T] (n × (1 + m)).
    pub b_new: DMatrix<f64>,
    /// C ((3 + m) × n): y = [θ, θ̇, f, v_ps].
    pub c: DMatrix<f64>,
    /// The regime it was built for.
    pub regime: Regime,
    /// T [s].
    pub period: f64,
    /// Whether the delay states are needed (d > 0).
    pub delayed: bool,
}

fn param(name: &'static str, value: f64, ok: bool, rule: &'static str) -> Result<(), LoopError> {
    if ok && !value.is_nan() {
        Ok(())
    } else {
        Err(LoopError::Parameter { name, value, rule })
    }
}

/// Exact ZOH over `h`: (e^{A h}, ∫₀ʰ e^{A s} ds·B); `terms` says which
/// plant term made a refused argument that large.
fn zoh(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    h: f64,
    terms: &[(PlantTerm, f64)],
) -> Result<(DMatrix<f64>, DMatrix<f64>), LoopError> {
    let (n, m) = (a.nrows(), b.ncols());
    let mut big = DMatrix::zeros(n + m, n + m);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * h));
    big.view_mut((0, n), (n, m)).copy_from(&(b * h));
    let e = expm(&big).map_err(|error| LoopError::Exponential {
        term: largest_term(terms),
        interval: h,
        error,
    })?;
    Ok((
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    ))
}

/// The term with the largest size (a NaN size counts as the largest).
fn largest_term(terms: &[(PlantTerm, f64)]) -> PlantTerm {
    terms
        .iter()
        .copied()
        .max_by(|x, y| {
            let key = |v: f64| if v.is_nan() { f64::INFINITY } else { v };
            key(x.1).total_cmp(&key(y.1))
        })
        .map_or(PlantTerm::Structure, |(t, _)| t)
}

/// The 1-norm (largest absolute column sum) of `m`, NaN if any entry is.
fn one_norm(m: &DMatrix<f64>) -> f64 {
    if m.iter().any(|x| x.is_nan()) {
        return f64::NAN;
    }
    m.column_iter().map(|c| c.lp_norm(1)).fold(0.0, f64::max)
}

impl PlantCase {
    /// Samples the plant at `period` [s] for `regime`.
    pub fn sample(&self, regime: Regime, period: f64) -> Result<SampledPlant, LoopError> {
        param(
            "period",
            period,
            period.is_finite() && period > 0.0,
            "must be > 0",
        )?;
        param(
            "plant.output_delay",
            self.output_delay,
            self.output_delay >= 0.0 && self.output_delay <= period * (1.0 + 1e-9),
            "must be in [0, one control period]",
        )?;
        param(
            "plant.amplifier_bandwidth_hz",
            self.amplifier_bandwidth_hz,
            self.amplifier_bandwidth_hz > 0.0,
            "must be > 0",
        )?;
        let rm = self.model.rotating();
        let d = rm.mass.nrows();
        let n_modes = d - 1;
        let m = rm.b_p.ncols();
        if self.sensor.shape() != (m, n_modes) {
            return Err(LoopError::Channels {
                expected: (m, n_modes),
                got: self.sensor.shape(),
            });
        }
        let kc = match regime {
            Regime::Contact { stiffness, .. } => {
                param(
                    "contact stiffness k_c",
                    stiffness,
                    stiffness > 0.0,
                    "must be > 0",
                )?;
                stiffness
            }
            _ => 0.0,
        };
        let contact = &rm.j_e * rm.j_e.transpose() * kc;
        let k = &rm.stiffness + &contact;
        let minv = rm
            .mass
            .clone()
            .cholesky()
            .ok_or(LoopError::Modal(modal::ModalError::SingularMass))?
            .inverse();
        let amp = self.amplifier_bandwidth_hz.is_finite();
        let wa = core::f64::consts::TAU * self.amplifier_bandwidth_hz;
        let na = if amp { m } else { 0 };
        let n = 2 * d + na;
        let nu = 1 + m;
        let mut a = DMatrix::zeros(n, n);
        let mut b = DMatrix::zeros(n, nu);
        a.view_mut((0, d), (d, d)).fill_with_identity();
        a.view_mut((d, 0), (d, d)).copy_from(&(-&minv * &k));
        a.view_mut((d, d), (d, d))
            .copy_from(&(-&minv * &rm.damping));
        let mbt = &minv * &rm.b_tau;
        let mbp = &minv * &rm.b_p;
        for i in 0..d {
            b[(d + i, 0)] = mbt[i];
        }
        if amp {
            a.view_mut((d, 2 * d), (d, m)).copy_from(&mbp);
            for j in 0..m {
                a[(2 * d + j, 2 * d + j)] = -wa;
                b[(2 * d + j, 1 + j)] = wa;
            }
        } else {
            b.view_mut((d, 1), (d, m)).copy_from(&mbp);
        }
        let mut c = DMatrix::zeros(3 + m, n);
        c[(0, 0)] = 1.0;
        c[(1, d)] = 1.0;
        for i in 0..d {
            c[(2, i)] = kc * rm.j_e[i];
        }
        for j in 0..m {
            for i in 0..n_modes {
                c[(3 + j, 1 + i)] = self.sensor[(j, i)];
            }
        }
        // The size of each term of A (and B) per second, for an error.
        let terms = [
            (PlantTerm::Contact, one_norm(&(&minv * &contact))),
            (PlantTerm::Structure, one_norm(&(&minv * &rm.stiffness))),
            (PlantTerm::Damping, one_norm(&(&minv * &rm.damping))),
            (PlantTerm::Amplifier, if amp { wa } else { 0.0 }),
            (PlantTerm::Inputs, one_norm(&b).max(one_norm(&mbp))),
        ];
        let delay = self.output_delay.min(period);
        let (ad, b_prev, b_new) = if delay > 0.0 {
            let (a1, b1) = zoh(&a, &b, delay, &terms)?;
            let (a2, b2) = if period - delay > 0.0 {
                zoh(&a, &b, period - delay, &terms)?
            } else {
                (DMatrix::identity(n, n), DMatrix::zeros(n, nu))
            };
            (&a2 * a1, &a2 * b1, b2)
        } else {
            let (ad, bd) = zoh(&a, &b, period, &terms)?;
            (ad, DMatrix::zeros(n, nu), bd)
        };
        Ok(SampledPlant {
            a: ad,
            b_prev,
            b_new,
            c,
            regime,
            period,
            delayed: delay > 0.0,
        })
    }
}

/// The controller matrices (A_k, B_k, C_k, D_k) as dynamically sized
/// matrices, from y (3 + m) to u = [τ_fb, v_pa] (1 + m).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerMatrices {
    /// A_k.
    pub a: DMatrix<f64>,
    /// B_k.
    pub b: DMatrix<f64>,
    /// C_k.
    pub c: DMatrix<f64>,
    /// D_k.
    pub d: DMatrix<f64>,
}

impl ControllerMatrices {
    /// The matrices of a law's discrete system.
    pub fn of(ss: &DiscreteSs) -> Self {
        let (a, b, c, d) = ss.matrices();
        Self { a, b, c, d }
    }
}

/// The paper's Eq. 10 with its matched differentiator
/// ([`crate::discrete::differentiator`]) as a discrete system from y to u:
/// states [v_ps,prev; v̇_ps,prev] (2m), τ_fb = 0,
/// v_pa = −G1·v_ps − G2·(b₀(v_ps − v_ps,prev) + p·v̇_ps,prev).
pub fn paper_controller(
    g1: &DMatrix<f64>,
    g2: &DMatrix<f64>,
    b0: f64,
    pole: f64,
) -> ControllerMatrices {
    let m = g1.nrows();
    let (ny, nu, n) = (3 + m, 1 + m, 2 * m);
    let mut a = DMatrix::zeros(n, n);
    let mut b = DMatrix::zeros(n, ny);
    let mut c = DMatrix::zeros(nu, n);
    let mut d = DMatrix::zeros(nu, ny);
    for i in 0..m {
        b[(i, 3 + i)] = 1.0;
        a[(m + i, i)] = -b0;
        a[(m + i, m + i)] = pole;
        b[(m + i, 3 + i)] = b0;
    }
    for i in 0..m {
        for j in 0..m {
            d[(1 + i, 3 + j)] = -g1[(i, j)] - g2[(i, j)] * b0;
            c[(1 + i, j)] = g2[(i, j)] * b0;
            c[(1 + i, m + j)] = -g2[(i, j)] * pole;
        }
    }
    ControllerMatrices { a, b, c, d }
}

/// The joint law's direct feedback G (u_plant = E·u_k + G·y) and whether
/// the law's torque row reaches the plant (E).
fn joint(regime: Regime, ny: usize) -> (DMatrix<f64>, bool) {
    let mut g = DMatrix::zeros(ny - 2, ny);
    match regime {
        Regime::Approach { kp, kd } => {
            g[(0, 0)] = -kp;
            g[(0, 1)] = -kd;
            (g, false)
        }
        Regime::Contact { lever, kpf, .. } => {
            g[(0, 2)] = -lever * kpf;
            (g, true)
        }
        Regime::Flight => (g, true),
    }
}

/// The command's dependence on the controller state and on the measured
/// outputs in `regime`: u = E·C_k·x_k + K_y·y with K_y = E·D_k + G (E
/// drops the law's torque row in the approach, G is the joint law),
/// returned as (E·C_k, K_y).
pub fn joint_feedback(regime: Regime, ctl: &ControllerMatrices) -> (DMatrix<f64>, DMatrix<f64>) {
    let (e_ck, e_dk, g) = command_terms(regime, ctl);
    (e_ck, e_dk + g)
}

/// The terms of u = E·C_k·x_k + E·D_k·y + G·y: (E·C_k, E·D_k, G).
fn command_terms(
    regime: Regime,
    ctl: &ControllerMatrices,
) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let (g, torque_from_law) = joint(regime, ctl.d.ncols());
    let mut e_dk = ctl.d.clone();
    let mut e_ck = ctl.c.clone();
    if !torque_from_law {
        e_dk.row_mut(0).fill(0.0);
        e_ck.row_mut(0).fill(0.0);
    }
    (e_ck, e_dk, g)
}

/// The one-period transition matrix of the closed loop, state
/// [plant; controller; previous command (if delayed)].
///
/// With `plant_part = false` the plant's own blocks (A, B₁, the joint
/// law) are left out: F is affine in the controller matrices, and this
/// gives the part linear in them, which is what a sensitivity
/// dF/dp = F(∂K/∂p) with `plant_part = false` needs.
pub fn transition_matrix(
    plant: &SampledPlant,
    ctl: &ControllerMatrices,
    plant_part: bool,
) -> Result<DMatrix<f64>, LoopError> {
    let n = plant.a.nrows();
    let ny = plant.c.nrows();
    let nu = plant.b_new.ncols();
    if ctl.b.ncols() != ny || ctl.d.ncols() != ny || ctl.c.nrows() != nu || ctl.d.nrows() != nu {
        return Err(LoopError::Channels {
            expected: (ny, nu),
            got: (ctl.d.ncols(), ctl.d.nrows()),
        });
    }
    let nk = ctl.a.nrows();
    let nd = if plant.delayed { nu } else { 0 };
    // u = E·(C_k x_k + D_k y) + G·y, y = C x.
    let (e_ck, e_dk, g) = command_terms(plant.regime, ctl);
    let mut u_x = &e_dk * &plant.c;
    if plant_part {
        u_x += &g * &plant.c;
    }
    let s = n + nk + nd;
    let mut f = DMatrix::zeros(s, s);
    let mut top = &plant.b_new * &u_x;
    if plant_part {
        top += &plant.a;
    }
    f.view_mut((0, 0), (n, n)).copy_from(&top);
    f.view_mut((0, n), (n, nk))
        .copy_from(&(&plant.b_new * &e_ck));
    if nd > 0 && plant_part {
        f.view_mut((0, n + nk), (n, nd)).copy_from(&plant.b_prev);
    }
    f.view_mut((n, 0), (nk, n)).copy_from(&(&ctl.b * &plant.c));
    f.view_mut((n, n), (nk, nk)).copy_from(&ctl.a);
    if nd > 0 {
        f.view_mut((n + nk, 0), (nd, n)).copy_from(&u_x);
        f.view_mut((n + nk, n), (nd, nk)).copy_from(&e_ck);
    }
    Ok(f)
}

/// A diagonal similarity D that balances `f` (the Parlett–Reinsch
/// iteration with powers of 2, as LAPACK's `gebal` without permutation):
/// D⁻¹·F·D has rows and columns of comparable norm and the same
/// eigenvalues. Returns diag(D).
pub fn balance(f: &DMatrix<f64>) -> Vec<f64> {
    const RADIX: f64 = 2.0;
    let n = f.nrows();
    let mut d = vec![1.0f64; n];
    for _ in 0..100 {
        let mut converged = true;
        for i in 0..n {
            // Column and row norms of D⁻¹FD, off the diagonal.
            let (mut c, mut r) = (0.0, 0.0);
            for j in 0..n {
                if j != i {
                    c += (f[(j, i)] * d[i] / d[j]).abs();
                    r += (f[(i, j)] * d[j] / d[i]).abs();
                }
            }
            if c == 0.0 || r == 0.0 || !(c.is_finite() && r.is_finite()) {
                continue;
            }
            let s = c + r;
            let mut g = 1.0;
            let mut cc = c;
            while cc < r / RADIX {
                g *= RADIX;
                cc *= RADIX * RADIX;
            }
            while cc > r * RADIX {
                g /= RADIX;
                cc /= RADIX * RADIX;
            }
            // Column i scales by g, row i by 1/g.
            if (c * g + r / g) < 0.95 * s {
                d[i] *= g;
                converged = false;
            }
        }
        if converged {
            break;
        }
    }
    d
}

/// One closed-loop pole.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopPole {
    /// The discrete eigenvalue z.
    pub z: Complex<f64>,
    /// Its continuous equivalent s = ln(z)/T [rad/s].
    pub s: Complex<f64>,
    /// ω = |s| [rad/s].
    pub omega: f64,
    /// ζ = −Re s/|s| [-] (1 for a pole at z = 0).
    pub zeta: f64,
}

impl LoopPole {
    fn new(z: Complex<f64>, period: f64) -> Self {
        if z.norm() < 1e-300 {
            return Self {
                z,
                s: Complex::new(f64::NEG_INFINITY, 0.0),
                omega: f64::INFINITY,
                zeta: 1.0,
            };
        }
        let s = z.ln() / period;
        let omega = s.norm();
        Self {
            z,
            s,
            omega,
            zeta: if omega > 0.0 { -s.re / omega } else { 0.0 },
        }
    }

    /// Whether it is oscillatory (a member of a conjugate pair).
    pub fn oscillatory(&self) -> bool {
        self.s.im.abs() > 1e-6 * self.omega.max(1e-300)
    }
}

/// The poles of a closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopPoles {
    /// Every pole (conjugates included).
    pub poles: Vec<LoopPole>,
}

impl LoopPoles {
    /// The spectral radius max |z| (< 1: asymptotically stable).
    pub fn radius(&self) -> f64 {
        self.poles.iter().map(|p| p.z.norm()).fold(0.0, f64::max)
    }

    /// The least damped oscillatory pole with ω in `band` [rad/s], if any.
    pub fn least_damped(&self, band: (f64, f64)) -> Option<LoopPole> {
        self.poles
            .iter()
            .filter(|p| p.oscillatory() && p.omega >= band.0 && p.omega <= band.1)
            .copied()
            .min_by(|a, b| a.zeta.total_cmp(&b.zeta))
    }

    /// The smallest damping ratio of any oscillatory pole (1 if none).
    pub fn min_damping(&self) -> f64 {
        self.least_damped((0.0, f64::INFINITY))
            .map_or(1.0, |p| p.zeta)
    }
}

/// The poles of the closed loop of `plant` and `ctl`.
pub fn poles(plant: &SampledPlant, ctl: &ControllerMatrices) -> Result<LoopPoles, LoopError> {
    let f = transition_matrix(plant, ctl, true)?;
    poles_of(&f, plant.period)
}

/// The poles of a transition matrix `f` at `period` [s] (balanced first).
pub fn poles_of(f: &DMatrix<f64>, period: f64) -> Result<LoopPoles, LoopError> {
    let d = balance(f);
    let n = f.nrows();
    let fb = DMatrix::from_fn(n, n, |i, j| f[(i, j)] * d[j] / d[i]);
    let eig = modal::eigen(&fb).map_err(LoopError::Modal)?;
    Ok(LoopPoles {
        poles: eig
            .iter()
            .map(|p| LoopPole::new(p.lambda, period))
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn expm_refuses_what_nalgebra_would_panic_on() {
        // e^0 = I, and a 1x1 exponential is exact.
        let z = DMatrix::<f64>::zeros(3, 3);
        assert_eq!(expm(&z).unwrap(), DMatrix::identity(3, 3));
        let one = DMatrix::from_element(1, 1, 2.0);
        assert!((expm(&one).unwrap()[(0, 0)] - 2f64.exp()).abs() < 1e-12);
        // A rotation: e^{[[0, w], [-w, 0]]} = [[cos, sin], [-sin, cos]].
        let w = 0.3;
        let r = expm(&DMatrix::from_row_slice(2, 2, &[0.0, w, -w, 0.0])).unwrap();
        assert!((r[(0, 0)] - w.cos()).abs() < 1e-14 && (r[(0, 1)] - w.sin()).abs() < 1e-14);
        // nalgebra's exp panicked on these (its LU solve met NaN).
        let huge = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1e40, -1e3]);
        assert_eq!(expm(&huge).unwrap_err(), ExpmError::TooLarge { norm: 1e40 });
        let nan = DMatrix::from_row_slice(2, 2, &[0.0, f64::NAN, 0.0, 0.0]);
        assert_eq!(expm(&nan).unwrap_err(), ExpmError::NotFinite);
        // Just below the limit, an unstable system overflows: an error, not inf.
        let fast = DMatrix::from_row_slice(2, 2, &[1e9, 0.0, 0.0, 1.0]);
        assert!(matches!(
            expm(&fast).unwrap_err(),
            ExpmError::Overflow { .. }
        ));
        // A stable one that fast decays to zero, finite (the slow entry
        // to 1e-8: scaling by 2^-28 and squaring back costs digits).
        let stiff = DMatrix::from_row_slice(2, 2, &[-1e9, 0.0, 0.0, -1.0]);
        let e = expm(&stiff).unwrap();
        assert!(
            e[(0, 0)].abs() < 1e-300 && (e[(1, 1)] - (-1f64).exp()).abs() < 1e-8,
            "{e}"
        );
    }

    #[test]
    fn an_absurd_contact_stiffness_is_an_error_naming_the_force() {
        // k_c of f_d = 1e100 N on the default surface: the start-up panic
        // of issue 18, now an error that says where it came from.
        let cfg = Config::embedded_default().unwrap();
        let plant = crate::stability::robust::configured_plant(&cfg).unwrap();
        let k_c = linearised_contact_stiffness(cfg.contact.stiffness, 1e100);
        let regime = Regime::Contact {
            stiffness: k_c,
            lever: cfg.hub.radius + cfg.beam.length,
            kpf: cfg.control.force.kpf,
        };
        let e = plant.case.sample(regime, cfg.period()).unwrap_err();
        match &e {
            LoopError::Exponential { term, error, .. } => {
                assert_eq!(*term, PlantTerm::Contact);
                assert!(matches!(error, ExpmError::TooLarge { .. }), "{e}");
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert!(msg.contains("control.force.desired"), "{msg}");
        assert!(msg.contains("contact.stiffness"), "{msg}");
        // The configured stiffness at the configured force samples fine.
        let ok = linearised_contact_stiffness(cfg.contact.stiffness, cfg.control.force.desired);
        let regime = Regime::Contact {
            stiffness: ok,
            lever: cfg.hub.radius + cfg.beam.length,
            kpf: cfg.control.force.kpf,
        };
        assert!(plant.case.sample(regime, cfg.period()).is_ok());
    }
}
