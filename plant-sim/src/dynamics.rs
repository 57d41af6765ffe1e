//! The nonlinear rigid–flexible link with Hertz contact (paper Eqs. 2–6 and
//! the Hertz law, DESIGN.md §1), integrated with fixed RK4 sub-steps and
//! located contact onsets.
//!
//! # The equations
//! In q = [θ; q_b] (dimension D = 1 + N):
//!
//! ```text
//! M q̈ + B q̇ + K q + J_eᵀ f_e = B_τ τ + B_p v_pa(t)          (Eq. 4, with Eq. 6)
//! f_e = K_e·δ^1.5·max(0, 1 + λ·δ̇) for δ = y − y_s > 0, else 0 (Hertz, "Eq. 8", with Hunt–Crossley damping)
//! y = J_e·q                                                  (tip displacement)
//! ```
//!
//! M, B, K, J_e, B_τ and B_p are the constant small-motion matrices of
//! [`flexlink_model::model::RotatingModel`]. **No term is added** to the paper's
//! model: no centrifugal stiffening, no Coriolis coupling, no gravity (the
//! arm moves in a horizontal plane), no foreshortening of the tip. The only
//! nonlinearity is the contact law.
//!
//! # Contact damping (Hunt–Crossley)
//! The paper's contact is purely elastic Hertz (`contact.restitution = 1`,
//! the default and the worst case: every joule the tip brings in comes
//! back out). Real surfaces dissipate. With a coefficient of restitution
//! e < 1 the force gets the Hunt–Crossley factor (Hunt & Crossley 1975):
//!
//! ```text
//! f_e = K_e·δ^1.5·(1 + λ·δ̇),   λ = 3(1 − e) / (2·v_i),   clamped at f_e ≥ 0
//! ```
//!
//! where v_i is the tip's speed into the surface at the located onset of
//! the current contact; to first order in (1 − e) an impact of a mass on
//! this spring then rebounds with v_out = e·v_i, whatever v_i is, which is
//! what a coefficient of restitution means. The clamp keeps the surface
//! from pulling the tip (no stickiness) while it separates. Until a first
//! onset is located (a run that starts in contact) λ = 0. With e = 1, λ is
//! exactly 0 and the arithmetic is that of the pure Hertz law.
//!
//! # M⁻¹ in O(D): the arrowhead mass matrix
//! M is constant, so M⁻¹ is applied without ever factorising in the loop.
//! The assumed-modes model has mass-normalised clamped modes, so
//! M = [[J_tot, Ψ̃ᵀ], [Ψ̃, M_b]] with M_b = I, and B = diag(B_h, 2ζω),
//! K = diag(0, ω²) are diagonal: an *arrowhead* M with diagonal B and K.
//! Then the generalised force y = B_τ τ + B_p v_pa − B q̇ − K q − J_eᵀ f_e is
//! O(D) to form, and M⁻¹y is O(D) by the Schur complement
//! σ = J_tot − Ψ̃ᵀM_b⁻¹Ψ̃ (precomputed):
//!
//! ```text
//! θ̈ = (y_θ − Ψ̃ᵀM_b⁻¹y_b)/σ,    q̈_b = M_b⁻¹(y_b − Ψ̃ θ̈)
//! ```
//!
//! so a stage costs ~20·D flops instead of ~2·D² + 10·D with dense M⁻¹B,
//! M⁻¹K products (measured: 1.4× faster at 8 modes, more at 16; the RK4
//! vector updates are the rest of the cost). Any model without that
//! structure (a non-diagonal M_b, B or K) takes the general path with
//! precomputed dense M⁻¹, M⁻¹B and M⁻¹K; a test checks that both agree.
//! The state is the physical q, q̇ throughout.
//!
//! # Integration
//! Hand-written classical RK4 (four stages, a dozen lines in `Link::rk4`),
//! `plant.substeps` fixed sub-steps per control period. The amplifier
//! output is not held constant within a period: it relaxes exponentially
//! towards its target ([`Drive`]), and RK4 evaluates it exactly at each
//! stage time. Every size is static (const generic D, dispatched once by
//! [`build`] for D ∈ 2..=17), so a period allocates nothing.
//!
//! The cumulative piezo energy removed, W = −∫ v_paᵀ B̄pᵀ q̇_b dt, is an
//! extra quadrature state integrated with the same RK4 stages (the held
//! part of the voltage contributes p_holdᵀΔq, with Δq RK4's own update), so
//! it is exactly as accurate as the motion: the energy balance
//! E(0) − E(T) = W closes to 1e-11 of E(0) in the tests.
//!
//! # Contact events
//! The Hertz law is C¹ but not C² at δ = 0 (f″ ∝ δ^−½), which costs RK4 its
//! order in the step that crosses the surface and would smear the onset
//! time over a whole sub-step. So after each sub-step the contact state is
//! compared with the one before; on a change the crossing is located: a
//! cubic Hermite interpolant of δ from δ and δ̇ at both ends is bisected,
//! then a few Newton steps on δ(RK4(x₀, τ)) = 0 refine τ on the integrator
//! itself. The sub-step is then split at τ, the event counted and time
//! stamped, and the remainder integrated. Onset times come out to ~1e-12 s
//! (far below a 10 µs sub-step). A touch-and-release shorter than one
//! sub-step (both ends out of contact) is not seen — at 10 µs sub-steps
//! and contact periods of milliseconds, it cannot happen physically here.

use core::fmt;

use flexlink_model::model::RotatingModel;
use flexlink_protocol::MAX_CHANNELS;
use nalgebra::{DMatrix, DVector, SMatrix, SVector};

/// The smallest link dimension D = 1 + N (one flexible mode).
pub const MIN_DOF: usize = 2;
/// The largest link dimension D = 1 + N (16 flexible modes).
pub const MAX_DOF: usize = 17;

/// Everything needed to build a [`Link`]: the rotating model, the sensor
/// matrix, the surface and the time grid.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkParams {
    /// The small-motion matrices of Eqs. 4–6 in q = [θ; q_b].
    pub model: RotatingModel,
    /// Sensor matrix (m × N) mapping q_b to the sensor voltages v_ps [V]:
    /// α·B̄pᵀ (Eq. 7) or the exact sensor matrix S, see
    /// [`crate::devices::sensor_matrix`].
    pub sensor: DMatrix<f64>,
    /// K_e of the Hertz law [N/m^1.5].
    pub contact_stiffness: f64,
    /// Coefficient of restitution e of the Hunt–Crossley damping, (0, 1];
    /// 1 is pure Hertz.
    pub restitution: f64,
    /// The surface y_s [m] (same coordinate as y; contact when y > y_s).
    pub surface_y: f64,
    /// The control period [s].
    pub period: f64,
    /// RK4 sub-steps per control period.
    pub substeps: u32,
    /// Coulomb friction of the joint, F_c [N·m] (`hub.coulomb_friction`),
    /// ≥ 0: a torque −F_c·tanh(θ̇/ω_s) on the joint, ω_s =
    /// [`COULOMB_REGULARISATION`]. 0: viscous damping only.
    pub coulomb_friction: f64,
}

/// The joint rate ω_s [rad/s] over which the Coulomb friction torque
/// −F_c·tanh(θ̇/ω_s) changes sign.
///
/// A discontinuous sign(θ̇) would make RK4 chatter at rest; tanh makes it
/// smooth. 1e-3 rad/s is 0.5 mm/s at the tip of the 0.5 m link, far below
/// any approach speed, so that above a few ω_s the torque is F_c, and a
/// joint held by a net torque |τ| < F_c creeps at ω_s·atanh(|τ|/F_c): a
/// stiction band, in effect. Its stiffness F_c/ω_s (50 N·m·s/rad at F_c =
/// 0.05) stays well inside RK4's stability region at 10 µs sub-steps.
/// Written by hand: no crate models joint friction for this integrator.
pub const COULOMB_REGULARISATION: f64 = 1e-3;

impl LinkParams {
    /// The link dimension D = 1 + N.
    pub fn dof(&self) -> usize {
        self.model.mass.nrows()
    }
}

/// What the actuators do over one control period.
///
/// Each piezo voltage follows the amplifier's first-order response from the
/// period start: v_i(t) = `v_hold[i]` + `v_transient[i]`·e^(−`rate`·t),
/// t ∈ [0, period]; the joint torque likewise follows the drive's current
/// loop: τ(t) = `torque` + `torque_transient`·e^(−`torque_rate`·t) (an
/// ideal drive has `torque_transient` = 0, a held torque).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Drive {
    /// The joint torque the drive relaxes to [N·m] (its clamped target), +
    /// towards the surface.
    pub torque: f64,
    /// Applied torque minus target at the start of the period [N·m].
    pub torque_transient: f64,
    /// The current-loop pole 2π·f_bw [1/s]; 0 holds `torque +
    /// torque_transient`.
    pub torque_rate: f64,
    /// The voltage each amplifier relaxes to [V] (its clamped target).
    pub v_hold: [f64; MAX_CHANNELS],
    /// Output minus target at the start of the period [V].
    pub v_transient: [f64; MAX_CHANNELS],
    /// The amplifier pole 2π·f_bw [1/s]; 0 holds `v_hold + v_transient`.
    pub rate: f64,
}

/// The link's state and ground truth at the end of a period.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkOutput {
    /// Plant time [s] since the start of the run.
    pub time: f64,
    /// Joint angle θ [rad], + towards the surface.
    pub theta: f64,
    /// Joint rate θ̇ [rad/s].
    pub theta_dot: f64,
    /// Tip displacement y = J_e·q [m], + towards the surface.
    pub tip_y: f64,
    /// Tip velocity ẏ = J_e·q̇ [m/s].
    pub tip_y_dot: f64,
    /// Penetration δ = y − y_s [m]; in contact when > 0.
    pub delta: f64,
    /// Hertz contact force K_e·δ^1.5 [N], ≥ 0, + in compression.
    pub contact_force: f64,
    /// Mechanical energy ½q̇ᵀMq̇ + ½qᵀKq + (2/5)K_e·δ^2.5 [J].
    pub energy: f64,
    /// −∫ v_paᵀ·B̄pᵀ·q̇_b dt since the start [J]; > 0 when the piezos damp.
    pub piezo_energy_removed: f64,
    /// Sensor voltages v_ps [V] (first m valid, the rest 0).
    pub v_ps: [f64; MAX_CHANNELS],
    /// Contact onsets located so far.
    pub onsets: u32,
    /// Contact losses located so far.
    pub losses: u32,
    /// Time of the last contact onset [s], if any.
    pub last_onset_time: Option<f64>,
    /// Tip speed ẏ at the last contact onset [m/s] (0 if none).
    pub last_onset_speed: f64,
    /// Time of the last contact loss [s], if any.
    pub last_loss_time: Option<f64>,
}

/// Why a link could not be built or set.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkError {
    /// The model dimension is outside what the static dispatch covers.
    Dimension {
        /// D = 1 + N as given.
        got: usize,
    },
    /// A matrix has the wrong shape.
    Shape {
        /// Which matrix.
        matrix: &'static str,
        /// (rows, columns) expected.
        expected: (usize, usize),
        /// (rows, columns) given.
        got: (usize, usize),
    },
    /// More piezo channels than the wire format carries.
    TooManyChannels {
        /// The channel count given.
        got: usize,
    },
    /// A matrix held NaN or ±∞.
    NonFinite {
        /// Which matrix.
        matrix: &'static str,
    },
    /// M is not symmetric positive definite.
    MassNotPositiveDefinite,
    /// K has a clearly negative eigenvalue relative to M (unstable link).
    NegativeStiffness {
        /// The eigenvalue λ = ω² [1/s²].
        eigenvalue: f64,
    },
    /// A scalar parameter broke its rule.
    Parameter {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The rule.
        rule: &'static str,
    },
    /// A state vector has the wrong length.
    StateLength {
        /// D expected.
        expected: usize,
        /// Length given.
        got: usize,
    },
}

impl fmt::Display for LinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Dimension { got } => write!(
                f,
                "link dimension D = 1 + modes = {got}: expected {MIN_DOF}..={MAX_DOF} (1..=16 modes)"
            ),
            Self::Shape {
                matrix,
                expected,
                got,
            } => write!(
                f,
                "{matrix} is {}x{}: expected {}x{}",
                got.0, got.1, expected.0, expected.1
            ),
            Self::TooManyChannels { got } => {
                write!(f, "{got} piezo channels: expected at most {MAX_CHANNELS}")
            }
            Self::NonFinite { matrix } => write!(f, "{matrix} holds NaN or inf: expected finite"),
            Self::MassNotPositiveDefinite => {
                write!(f, "mass matrix M: expected symmetric positive definite")
            }
            Self::NegativeStiffness { eigenvalue } => write!(
                f,
                "K has eigenvalue {eigenvalue:.3e} relative to M: expected >= 0"
            ),
            Self::Parameter { name, value, rule } => write!(f, "{name} = {value}: {rule}"),
            Self::StateLength { expected, got } => {
                write!(f, "state vector of length {got}: expected {expected}")
            }
        }
    }
}

impl std::error::Error for LinkError {}

/// A link of any size behind one interface (the period-level API). The
/// virtual call costs once per period; everything inside is static.
pub trait Dynamics: Send {
    /// The dimension D = 1 + N.
    fn dof(&self) -> usize;
    /// Advances exactly one control period under `drive`.
    fn advance(&mut self, drive: &Drive) {
        self.advance_split(drive, 0, drive);
    }
    /// Advances one control period with the actuators switching mid-period
    /// (an output delay): the first `split` RK4 sub-steps under `first`,
    /// the rest under `second`, each drive's amplifier transient measured
    /// from the start of its piece.
    fn advance_split(&mut self, first: &Drive, split: u32, second: &Drive);
    /// The state and ground truth at the current time.
    fn output(&self) -> LinkOutput;
    /// Plant time [s] since the start (periods × period).
    fn time(&self) -> f64;
    /// Sets the physical state q = [θ; q_b], q̇ (each of length D); the
    /// contact flag follows δ, without counting an onset, and the piezo
    /// energy counter is kept.
    fn set_state(&mut self, q: &[f64], q_dot: &[f64]) -> Result<(), LinkError>;
    /// Writes the physical state q, q̇ into slices of length D.
    fn state(&self, q: &mut [f64], q_dot: &mut [f64]) -> Result<(), LinkError>;
}

/// Builds the statically sized link for `p.dof()` (2..=17).
pub fn build(p: &LinkParams) -> Result<Box<dyn Dynamics>, LinkError> {
    build_with(p, false)
}

/// As [`build`]; `dense` forces the general dense M⁻¹ path (see
/// [`Link::with_solver`]).
pub fn build_with(p: &LinkParams, dense: bool) -> Result<Box<dyn Dynamics>, LinkError> {
    macro_rules! pick {
        ($($d:literal)*) => {
            match p.dof() {
                $($d => Ok(Box::new(Link::<$d>::with_solver(p, dense)?)),)*
                got => Err(LinkError::Dimension { got }),
            }
        };
    }
    pick!(2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17)
}

/// Hertz contact force K_e·δ^1.5 for δ > 0, else 0 [N].
#[inline(always)]
pub fn hertz_force(ke: f64, delta: f64) -> f64 {
    if delta > 0.0 {
        ke * delta * delta.sqrt()
    } else {
        0.0
    }
}

/// Hunt–Crossley contact force K_e·δ^1.5·max(0, 1 + λ·δ̇) for δ > 0, else
/// 0 [N]; λ = 0 is [`hertz_force`].
#[inline(always)]
pub fn hunt_crossley_force(ke: f64, lambda: f64, delta: f64, delta_dot: f64) -> f64 {
    if lambda == 0.0 {
        return hertz_force(ke, delta);
    }
    hertz_force(ke, delta) * (1.0 + lambda * delta_dot).max(0.0)
}

/// Hertz contact potential (2/5)·K_e·δ^2.5 for δ > 0, else 0 [J].
#[inline(always)]
pub fn hertz_potential(ke: f64, delta: f64) -> f64 {
    if delta > 0.0 {
        0.4 * ke * delta * delta * delta.sqrt()
    } else {
        0.0
    }
}

/// The integrated state: q, q̇ and the piezo work.
#[derive(Debug, Clone, Copy)]
struct State<const D: usize> {
    x: SVector<f64, D>,
    v: SVector<f64, D>,
    /// −∫ v_paᵀB̄pᵀq̇_b dt [J].
    w: f64,
}

/// The generalised forces of one period: at stage time t the input is
/// `base + p_trans·e(t) + t_trans·e_τ(t)` (torque and piezo), of which the
/// piezo part is `p_hold + p_trans·e(t)`, with e(t) = e^(−rate·t) and
/// e_τ(t) = e^(−torque_rate·t). In the dense path `base_a`, `p_trans_a`,
/// `t_trans_a` are the same premultiplied by M⁻¹.
struct Forcing<const D: usize> {
    base: SVector<f64, D>,
    p_hold: SVector<f64, D>,
    p_trans: SVector<f64, D>,
    base_a: SVector<f64, D>,
    p_trans_a: SVector<f64, D>,
    rate: f64,
    /// B_τ·(τ(0) − τ_target): the drive's transient, times e^(−torque_rate·t).
    t_trans: SVector<f64, D>,
    t_trans_a: SVector<f64, D>,
    torque_rate: f64,
}

/// The transient factors at one stage: e^(−rate·t) of the amplifiers and
/// e^(−torque_rate·t) of the drive.
#[derive(Debug, Clone, Copy)]
struct Stage {
    amp: f64,
    torque: f64,
}

/// How q̈ is computed from the generalised force.
#[derive(Debug, Clone)]
enum Solver<const D: usize> {
    /// Arrowhead M = [[J, sᵀ], [s, diag(m)]], diagonal B and K: O(D).
    Arrowhead {
        /// diag(B) [N·m·s/rad; 1/s].
        b: SVector<f64, D>,
        /// diag(K) [N·m/rad; 1/s²].
        k: SVector<f64, D>,
        /// s_i/m_i for i ≥ 1, 0 at i = 0.
        s_over_m: SVector<f64, D>,
        /// 1/m_i for i ≥ 1, 0 at i = 0.
        inv_m: SVector<f64, D>,
        /// J_e,i/m_i for i ≥ 1, 0 at i = 0.
        inv_m_je: SVector<f64, D>,
        /// Σ s_i·J_e,i/m_i.
        s_je: f64,
        /// 1/σ, σ = J − Σ s_i²/m_i [1/(kg·m²)].
        inv_sigma: f64,
    },
    /// Anything else: dense M⁻¹, M⁻¹B, M⁻¹K and M⁻¹J_eᵀ.
    Dense {
        minv: SMatrix<f64, D, D>,
        minv_b: SMatrix<f64, D, D>,
        minv_k: SMatrix<f64, D, D>,
        minv_je: SVector<f64, D>,
    },
}

/// Most events located within one sub-step before the rest is accepted.
const MAX_EVENTS_PER_SUBSTEP: usize = 4;

/// The rigid–flexible link in q = [θ; q_b], statically sized (D = 1 + N).
#[derive(Debug, Clone)]
pub struct Link<const D: usize> {
    solver: Solver<D>,
    /// M, for the kinetic energy.
    mass: SMatrix<f64, D, D>,
    /// K, for the elastic energy.
    stiffness: SMatrix<f64, D, D>,
    /// J_e: y = J_e·q.
    je: SVector<f64, D>,
    /// B_τ.
    btau: SVector<f64, D>,
    /// B_p (D × 8, columns beyond m zero).
    bp: SMatrix<f64, D, MAX_CHANNELS>,
    /// Sensor matrix on q (8 × D: column 0 and rows beyond m zero).
    sens: SMatrix<f64, MAX_CHANNELS, D>,
    ke: f64,
    /// 3(1 − e)/2 of the Hunt–Crossley law (0 for pure Hertz).
    hc: f64,
    /// λ = hc / v_i of the current contact [s/m].
    lambda: f64,
    ys: f64,
    /// F_c of the joint's Coulomb friction [N·m].
    coulomb: f64,
    /// M⁻¹·e₀ (the dense path's response to a unit joint torque).
    minv_e0: SVector<f64, D>,
    period: f64,
    substeps: u32,
    h: f64,
    /// (rate, e^(−rate·h/2), e^(−rate·h)) of the last drive, cached.
    decay: (f64, f64, f64),
    /// The same for the drive's torque_rate.
    torque_decay: (f64, f64, f64),
    // Mutable state.
    state: State<D>,
    periods: u64,
    in_contact: bool,
    onsets: u32,
    losses: u32,
    last_onset_time: Option<f64>,
    last_onset_speed: f64,
    last_loss_time: Option<f64>,
}

fn check_shape(
    matrix: &'static str,
    a: &DMatrix<f64>,
    expected: (usize, usize),
) -> Result<(), LinkError> {
    if a.shape() != expected {
        return Err(LinkError::Shape {
            matrix,
            expected,
            got: a.shape(),
        });
    }
    if a.iter().any(|x| !x.is_finite()) {
        return Err(LinkError::NonFinite { matrix });
    }
    Ok(())
}

fn check_vector(matrix: &'static str, a: &DVector<f64>, len: usize) -> Result<(), LinkError> {
    if a.len() != len {
        return Err(LinkError::Shape {
            matrix,
            expected: (len, 1),
            got: (a.len(), 1),
        });
    }
    if a.iter().any(|x| !x.is_finite()) {
        return Err(LinkError::NonFinite { matrix });
    }
    Ok(())
}

/// Whether `a` is zero off its diagonal (from row/column `from` on).
fn diagonal_from(a: &DMatrix<f64>, from: usize) -> bool {
    let n = a.nrows();
    (from..n).all(|i| (from..n).all(|j| i == j || a[(i, j)] == 0.0))
}

impl<const D: usize> Link<D> {
    /// Builds the link from its parameters: checks shapes, checks M, and
    /// precomputes every M⁻¹ product (O(D) arrowhead form when the model
    /// has it, dense otherwise or when `dense` is set).
    pub fn new(p: &LinkParams) -> Result<Self, LinkError> {
        Self::with_solver(p, false)
    }

    /// As [`Link::new`], forcing the general dense path when `dense` is
    /// true (for cross-checking the fast path).
    pub fn with_solver(p: &LinkParams, dense: bool) -> Result<Self, LinkError> {
        let rm = &p.model;
        let d = D;
        if !(MIN_DOF..=MAX_DOF).contains(&d) {
            return Err(LinkError::Dimension { got: d });
        }
        let n = d - 1;
        let m = rm.b_p.ncols();
        if m > MAX_CHANNELS {
            return Err(LinkError::TooManyChannels { got: m });
        }
        check_shape("M", &rm.mass, (d, d))?;
        check_shape("B", &rm.damping, (d, d))?;
        check_shape("K", &rm.stiffness, (d, d))?;
        check_vector("J_e", &rm.j_e, d)?;
        check_vector("B_tau", &rm.b_tau, d)?;
        check_shape("B_p", &rm.b_p, (d, m))?;
        check_shape("sensor matrix", &p.sensor, (m, n))?;
        let param = |name, value: f64, ok: bool, rule| {
            if ok {
                Ok(())
            } else {
                Err(LinkError::Parameter { name, value, rule })
            }
        };
        param(
            "contact.stiffness",
            p.contact_stiffness,
            p.contact_stiffness.is_finite() && p.contact_stiffness >= 0.0,
            "must be finite and >= 0",
        )?;
        param(
            "contact.restitution",
            p.restitution,
            p.restitution > 0.0 && p.restitution <= 1.0,
            "must be in (0, 1]",
        )?;
        param(
            "scenario.surface_y",
            p.surface_y,
            p.surface_y.is_finite(),
            "must be finite",
        )?;
        param(
            "period",
            p.period,
            p.period.is_finite() && p.period > 0.0,
            "must be > 0",
        )?;
        param(
            "plant.substeps",
            f64::from(p.substeps),
            p.substeps > 0,
            "must be >= 1",
        )?;
        param(
            "hub.coulomb_friction",
            p.coulomb_friction,
            p.coulomb_friction.is_finite() && p.coulomb_friction >= 0.0,
            "must be finite and >= 0",
        )?;

        let sym = |a: &DMatrix<f64>| (a + a.transpose()) * 0.5;
        let mass = sym(&rm.mass);
        let chol =
            nalgebra::Cholesky::new(mass.clone()).ok_or(LinkError::MassNotPositiveDefinite)?;
        // K must be positive semi-definite relative to M (an unsprung joint
        // gives one zero eigenvalue; anything clearly negative is unstable).
        let linv = chol
            .l()
            .solve_lower_triangular(&DMatrix::identity(d, d))
            .ok_or(LinkError::MassNotPositiveDefinite)?;
        let a = sym(&(&linv * sym(&rm.stiffness) * linv.transpose()));
        let eig = a.symmetric_eigenvalues();
        let lmax = eig.amax().max(f64::MIN_POSITIVE);
        if let Some(&l) = eig.iter().find(|&&l| l < -1e-12 * lmax) {
            return Err(LinkError::NegativeStiffness { eigenvalue: l });
        }

        let minv_full = chol.inverse();
        let minv_e0 = SVector::<f64, D>::from_fn(|i, _| minv_full[(i, 0)]);
        let arrowhead = !dense
            && diagonal_from(&mass, 1)
            && diagonal_from(&rm.damping, 0)
            && diagonal_from(&rm.stiffness, 0);
        let solver = if arrowhead {
            let mut s_over_m = SVector::<f64, D>::zeros();
            let mut inv_m = SVector::<f64, D>::zeros();
            let mut sigma = mass[(0, 0)];
            for i in 1..d {
                let (s, mi) = (mass[(i, 0)], mass[(i, i)]);
                s_over_m[i] = s / mi;
                inv_m[i] = 1.0 / mi;
                sigma -= s * s / mi;
            }
            // M is positive definite (Cholesky above), so σ > 0; guard the
            // round-off case of a hub with almost no inertia of its own.
            if sigma.is_nan() || sigma <= 1e-12 * mass[(0, 0)] {
                return Err(LinkError::MassNotPositiveDefinite);
            }
            let je = SVector::<f64, D>::from_fn(|i, _| rm.j_e[i]);
            Solver::Arrowhead {
                b: SVector::from_fn(|i, _| rm.damping[(i, i)]),
                k: SVector::from_fn(|i, _| rm.stiffness[(i, i)]),
                s_over_m,
                inv_m,
                inv_m_je: inv_m.component_mul(&je),
                s_je: s_over_m.dot(&je),
                inv_sigma: 1.0 / sigma,
            }
        } else {
            let minv = minv_full;
            let stat = |a: &DMatrix<f64>| SMatrix::<f64, D, D>::from_fn(|i, j| a[(i, j)]);
            let minv_je = &minv * &rm.j_e;
            Solver::Dense {
                minv: stat(&minv),
                minv_b: stat(&(&minv * &rm.damping)),
                minv_k: stat(&(&minv * &rm.stiffness)),
                minv_je: SVector::from_fn(|i, _| minv_je[i]),
            }
        };

        let bp = SMatrix::<f64, D, MAX_CHANNELS>::from_fn(
            |i, j| if j < m { rm.b_p[(i, j)] } else { 0.0 },
        );
        let sens = SMatrix::<f64, MAX_CHANNELS, D>::from_fn(|i, j| {
            if i < m && j > 0 {
                p.sensor[(i, j - 1)]
            } else {
                0.0
            }
        });
        let mut link = Self {
            solver,
            mass: SMatrix::from_fn(|i, j| mass[(i, j)]),
            stiffness: SMatrix::from_fn(|i, j| rm.stiffness[(i, j)]),
            je: SVector::from_fn(|i, _| rm.j_e[i]),
            btau: SVector::from_fn(|i, _| rm.b_tau[i]),
            bp,
            sens,
            ke: p.contact_stiffness,
            hc: 1.5 * (1.0 - p.restitution),
            lambda: 0.0,
            ys: p.surface_y,
            coulomb: p.coulomb_friction,
            minv_e0,
            period: p.period,
            substeps: p.substeps,
            h: p.period / f64::from(p.substeps),
            decay: (0.0, 1.0, 1.0),
            torque_decay: (0.0, 1.0, 1.0),
            state: State {
                x: SVector::zeros(),
                v: SVector::zeros(),
                w: 0.0,
            },
            periods: 0,
            in_contact: false,
            onsets: 0,
            losses: 0,
            last_onset_time: None,
            last_onset_speed: 0.0,
            last_loss_time: None,
        };
        link.in_contact = link.delta(&link.state.x) > 0.0;
        Ok(link)
    }

    /// Whether the O(D) arrowhead path is in use (else the dense one).
    pub fn is_arrowhead(&self) -> bool {
        matches!(self.solver, Solver::Arrowhead { .. })
    }

    #[inline(always)]
    fn delta(&self, x: &SVector<f64, D>) -> f64 {
        self.je.dot(x) - self.ys
    }

    /// q̈ (Eq. 4 solved for it) and the piezo-work rate at one stage.
    #[inline(always)]
    fn deriv(
        &self,
        x: &SVector<f64, D>,
        v: &SVector<f64, D>,
        f: &Forcing<D>,
        st: Stage,
    ) -> (SVector<f64, D>, f64) {
        let e = st.amp;
        let fc = hunt_crossley_force(self.ke, self.lambda, self.delta(x), self.je.dot(v));
        // Joint Coulomb friction, −F_c·tanh(θ̇/ω_s), on the θ row only.
        let friction = if self.coulomb > 0.0 {
            -self.coulomb * (v[0] / COULOMB_REGULARISATION).tanh()
        } else {
            0.0
        };
        // The transient part of the piezo power into the structure,
        // e·p_transᵀq̇; the held part p_holdᵀq̇ integrates exactly to
        // p_holdᵀΔq, which RK4's own q update supplies (`rk4`).
        let wdot = -e * f.p_trans.dot(v);
        let acc = match &self.solver {
            Solver::Arrowhead {
                b,
                k,
                s_over_m,
                inv_m,
                inv_m_je,
                s_je,
                inv_sigma,
            } => {
                // y = B_τ τ + B_p v_pa − B q̇ − K q − J_eᵀ f_e   (Eq. 4),
                // kept as y_free − J_eᵀ f_e so that the Schur-complement dot
                // product runs in parallel with the contact force (the
                // stage is latency-bound, not flop-bound).
                let mut y = f.base + f.p_trans * e + f.t_trans * st.torque
                    - b.component_mul(v)
                    - k.component_mul(x);
                y[0] += friction;
                let sy = s_over_m.dot(&y) - s_je * fc;
                // M q̈ = y by the Schur complement of the arrowhead M.
                let a0 = inv_sigma * (y[0] - self.je[0] * fc - sy);
                let mut a = inv_m.component_mul(&y) - inv_m_je * fc - s_over_m * a0;
                a[0] = a0;
                a
            }
            Solver::Dense {
                minv_b,
                minv_k,
                minv_je,
                ..
            } => {
                let mut a = f.base_a + f.p_trans_a * e + f.t_trans_a * st.torque - minv_je * fc
                    + self.minv_e0 * friction;
                a.gemv(-1.0, minv_b, v, 1.0);
                a.gemv(-1.0, minv_k, x, 1.0);
                a
            }
        };
        (acc, wdot)
    }

    /// One classical RK4 step of length h; `e0, em, e1` are the transient
    /// factors ([`Stage`]) at the start, middle and end.
    #[inline(always)]
    fn rk4(
        &self,
        s: &State<D>,
        h: f64,
        f: &Forcing<D>,
        e0: Stage,
        em: Stage,
        e1: Stage,
    ) -> State<D> {
        let hh = 0.5 * h;
        let (a1, w1) = self.deriv(&s.x, &s.v, f, e0);
        let (x2, v2) = (s.x + s.v * hh, s.v + a1 * hh);
        let (a2, w2) = self.deriv(&x2, &v2, f, em);
        let (x3, v3) = (s.x + v2 * hh, s.v + a2 * hh);
        let (a3, w3) = self.deriv(&x3, &v3, f, em);
        let (x4, v4) = (s.x + v3 * h, s.v + a3 * h);
        let (a4, w4) = self.deriv(&x4, &v4, f, e1);
        let k = h / 6.0;
        // Δq is RK4's quadrature of ∫q̇ dt, so p_holdᵀΔq is the same
        // quadrature of the held piezo power: W = −∫(B_p v_pa)ᵀq̇ dt.
        let dx = (s.v + (v2 + v3) * 2.0 + v4) * k;
        State {
            x: s.x + dx,
            v: s.v + (a1 + (a2 + a3) * 2.0 + a4) * k,
            w: s.w + (w1 + 2.0 * (w2 + w3) + w4) * k - f.p_hold.dot(&dx),
        }
    }

    /// RK4 over [s0, s0 + h] of the period, transient factors computed
    /// directly (used for event-split steps only).
    fn rk4_at(&self, s: &State<D>, s0: f64, h: f64, f: &Forcing<D>) -> State<D> {
        let e = |t: f64| Stage {
            amp: (-f.rate * t).exp(),
            torque: (-f.torque_rate * t).exp(),
        };
        self.rk4(s, h, f, e(s0), e(s0 + 0.5 * h), e(s0 + h))
    }

    /// The time τ ∈ (0, h] within a step from `a` to `b` at which δ crosses
    /// zero (their contact states differ).
    fn locate(&self, a: &State<D>, b: &State<D>, s0: f64, h: f64, f: &Forcing<D>) -> f64 {
        let (g0, g1) = (self.delta(&a.x), self.delta(&b.x));
        let (d0, d1) = (self.je.dot(&a.v) * h, self.je.dot(&b.v) * h);
        // Cubic Hermite δ(u), u ∈ [0, 1].
        let herm = |u: f64| {
            let (u2, u3) = (u * u, u * u * u);
            (2.0 * u3 - 3.0 * u2 + 1.0) * g0
                + (u3 - 2.0 * u2 + u) * d0
                + (-2.0 * u3 + 3.0 * u2) * g1
                + (u3 - u2) * d1
        };
        let side0 = g0 > 0.0;
        let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if (herm(mid) > 0.0) == side0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let mut tau = 0.5 * (lo + hi) * h;
        // Newton on the integrator itself: δ(RK4(a, τ)) = 0.
        for _ in 0..4 {
            let s = self.rk4_at(a, s0, tau, f);
            let (g, gd) = (self.delta(&s.x), self.je.dot(&s.v));
            if g == 0.0 || gd == 0.0 || !gd.is_finite() {
                break;
            }
            let next = tau - g / gd;
            if !(next > 0.0 && next <= h) {
                break;
            }
            let step = (next - tau).abs();
            tau = next;
            if step <= 1e-10 * h {
                break;
            }
        }
        tau
    }

    /// One sub-step [s0, s0 + h] of the period, splitting it at any
    /// located contact event.
    fn substep(&mut self, f: &Forcing<D>, s0: f64, h: f64, e: (Stage, Stage, Stage)) {
        let t_period = self.periods as f64 * self.period;
        let mut cur = self.state;
        let mut next = self.rk4(&cur, h, f, e.0, e.1, e.2);
        let (mut s, mut left) = (s0, h);
        for _ in 0..MAX_EVENTS_PER_SUBSTEP {
            let contact = self.delta(&next.x) > 0.0;
            if contact == self.in_contact {
                break;
            }
            let tau = self.locate(&cur, &next, s, left, f);
            cur = self.rk4_at(&cur, s, tau, f);
            let t_event = t_period + s + tau;
            if contact {
                self.onsets = self.onsets.saturating_add(1);
                self.last_onset_time = Some(t_event);
                self.last_onset_speed = self.je.dot(&cur.v);
                // Hunt–Crossley: λ from this contact's impact speed (a
                // graze below 1 µm/s gets that floor, not a pole).
                self.lambda = if self.hc == 0.0 {
                    0.0
                } else {
                    self.hc / self.last_onset_speed.max(1e-6)
                };
            } else {
                self.losses = self.losses.saturating_add(1);
                self.last_loss_time = Some(t_event);
            }
            self.in_contact = contact;
            s += tau;
            left -= tau;
            if left <= 0.0 {
                next = cur;
                break;
            }
            next = self.rk4_at(&cur, s, left, f);
        }
        self.state = next;
    }

    fn forcing(&self, d: &Drive) -> Forcing<D> {
        let p_hold = self.bp * SVector::<f64, MAX_CHANNELS>::from(d.v_hold);
        let p_trans = self.bp * SVector::<f64, MAX_CHANNELS>::from(d.v_transient);
        let base = self.btau * d.torque + p_hold;
        let t_trans = self.btau * d.torque_transient;
        let (base_a, p_trans_a, t_trans_a) = match &self.solver {
            Solver::Dense { minv, .. } => (minv * base, minv * p_trans, minv * t_trans),
            Solver::Arrowhead { .. } => (SVector::zeros(), SVector::zeros(), SVector::zeros()),
        };
        Forcing {
            base,
            p_hold,
            p_trans,
            base_a,
            p_trans_a,
            rate: d.rate,
            t_trans,
            t_trans_a,
            torque_rate: d.torque_rate,
        }
    }

    /// One period: sub-steps [0, split) under `first`, the rest under
    /// `second`; each drive's amplifier transient is measured from the
    /// start of its own piece.
    fn advance_period(&mut self, first: &Drive, split: u32, second: &Drive) {
        let split = split.min(self.substeps);
        let h = self.h;
        for (drive, from, to) in [(first, 0, split), (second, split, self.substeps)] {
            if from == to {
                continue;
            }
            let f = self.forcing(drive);
            if drive.rate.to_bits() != self.decay.0.to_bits() {
                self.decay = (
                    drive.rate,
                    (-drive.rate * 0.5 * h).exp(),
                    (-drive.rate * h).exp(),
                );
            }
            if drive.torque_rate.to_bits() != self.torque_decay.0.to_bits() {
                self.torque_decay = (
                    drive.torque_rate,
                    (-drive.torque_rate * 0.5 * h).exp(),
                    (-drive.torque_rate * h).exp(),
                );
            }
            let (_, q_half, q_full) = self.decay;
            let (_, t_half, t_full) = self.torque_decay;
            let mut e0 = Stage {
                amp: 1.0,
                torque: 1.0,
            };
            for k in from..to {
                let em = Stage {
                    amp: e0.amp * q_half,
                    torque: e0.torque * t_half,
                };
                let e1 = Stage {
                    amp: e0.amp * q_full,
                    torque: e0.torque * t_full,
                };
                self.substep(&f, f64::from(k) * h, h, (e0, em, e1));
                e0 = e1;
            }
        }
        self.periods += 1;
    }

    /// ½q̇ᵀMq̇ + ½qᵀKq [J].
    fn kinetic_and_elastic(&self) -> f64 {
        let (x, v) = (&self.state.x, &self.state.v);
        match &self.solver {
            Solver::Arrowhead { k, .. } => {
                // M = [[J, sᵀ], [s, diag(m)]]: ½(J θ̇² + 2θ̇ sᵀq̇_b + Σ m_i q̇_i²).
                let mut t = self.mass[(0, 0)] * v[0] * v[0];
                for i in 1..D {
                    t += v[i] * (2.0 * self.mass[(i, 0)] * v[0] + self.mass[(i, i)] * v[i]);
                }
                0.5 * (t + k.dot(&x.component_mul(x)))
            }
            Solver::Dense { .. } => 0.5 * (v.dot(&(self.mass * v)) + x.dot(&(self.stiffness * x))),
        }
    }

    fn make_output(&self) -> LinkOutput {
        let (x, v) = (&self.state.x, &self.state.v);
        let delta = self.delta(x);
        let vps = self.sens * x;
        LinkOutput {
            time: self.periods as f64 * self.period,
            theta: x[0],
            theta_dot: v[0],
            tip_y: delta + self.ys,
            tip_y_dot: self.je.dot(v),
            delta,
            contact_force: hunt_crossley_force(self.ke, self.lambda, delta, self.je.dot(v)),
            energy: self.kinetic_and_elastic() + hertz_potential(self.ke, delta),
            piezo_energy_removed: self.state.w,
            v_ps: vps.into(),
            onsets: self.onsets,
            losses: self.losses,
            last_onset_time: self.last_onset_time,
            last_onset_speed: self.last_onset_speed,
            last_loss_time: self.last_loss_time,
        }
    }
}

impl<const D: usize> Dynamics for Link<D> {
    fn dof(&self) -> usize {
        D
    }

    fn advance_split(&mut self, first: &Drive, split: u32, second: &Drive) {
        self.advance_period(first, split, second);
    }

    fn output(&self) -> LinkOutput {
        self.make_output()
    }

    fn time(&self) -> f64 {
        self.periods as f64 * self.period
    }

    fn set_state(&mut self, q: &[f64], q_dot: &[f64]) -> Result<(), LinkError> {
        for s in [q, q_dot] {
            if s.len() != D {
                return Err(LinkError::StateLength {
                    expected: D,
                    got: s.len(),
                });
            }
        }
        self.state.x = SVector::from_column_slice(q);
        self.state.v = SVector::from_column_slice(q_dot);
        self.in_contact = self.delta(&self.state.x) > 0.0;
        Ok(())
    }

    fn state(&self, q: &mut [f64], q_dot: &mut [f64]) -> Result<(), LinkError> {
        for s in [&*q, &*q_dot] {
            if s.len() != D {
                return Err(LinkError::StateLength {
                    expected: D,
                    got: s.len(),
                });
            }
        }
        q.copy_from_slice(self.state.x.as_slice());
        q_dot.copy_from_slice(self.state.v.as_slice());
        Ok(())
    }
}
