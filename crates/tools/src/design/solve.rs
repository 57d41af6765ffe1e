//! The optimisation of §3.2: minimise κ(p) subject to the per-mode damping
//! and frequency constraints, with SLSQP (the `slsqp` crate, a pure-Rust
//! port of NLopt's SLSQP), finite-difference gradients and seeded
//! multi-start, followed by a documented tie-break.
//!
//! **Sign convention.** `slsqp::minimize` treats every constraint function
//! as c(p) ≤ 0 (NLopt's convention; the port negates them internally for
//! Kraft's g ≥ 0 core), so each constraint below is written as
//! "violation ≥ 0 is infeasible". The solver's own feasibility flag is not
//! trusted: every end point is re-evaluated here against the exact
//! (margin-free) constraints.
//!
//! **Scaling.** p is the paper's Eq. 15 vector in SI gain units (G1 in V/V,
//! G2 in V·s/V), which for this link are of order one, so no rescaling is
//! applied. The objective is ln κ (scale-free), and each constraint is
//! divided by the open-loop ω_d of its mode (so it reads like a damping
//! ratio) or by a squared frequency band.
//!
//! **Gradients.** Central differences, step h_j = 6e-6·(1 + |p_j|)
//! (≈ ε^(1/3), the optimum for central differences of a function accurate
//! to ε ≈ 1e-16 relative). The objective and all constraints come from one
//! eigen-decomposition, so one finite-difference sweep (2·dim p evaluations)
//! serves them all and is cached for the constraint callbacks at the same p.
//!
//! **The admissible set P.** The paper leaves P open. Here every entry of p
//! is bounded by |p_k| ≤ [`P_MAX`] and every diagonal entry is at least
//! [`P_MIN`] > 0. The upper bound keeps the gains of order 10² V/V or
//! below (a loop that turns 2 V of sensor signal into the full ±200 V of
//! the amplifiers would only live in saturation); the lower bound keeps
//! R and Q non-singular, so G1 and G2 are positive *definite* (Eq. 12
//! needs that for guaranteed stability), and picks the positive branch of
//! the squared diagonal (p_jj and −p_jj give the same gains). With m = N
//! and B̄p invertible any decoupled closed loop is reachable by unbounded
//! gains, so P is what makes extreme requests infeasible.
//!
//! **Degeneracy and the tie-break.** κ is bounded below by the highest
//! mode's own pair (see [`super::objective`]), so many gain sets tie at the
//! optimum: whatever keeps mode N at its damping bound and the modes
//! decoupled gives the same κ to 10⁻⁵, and the gains for modes 1…N−1 are
//! then nearly free. Phase 1 solves the paper's problem as stated (min ln κ)
//! from every start and gives κ*, the best feasible κ; every
//! κ ≤ κ*·(1 + [`KAPPA_TIE`]) counts as a tie. Phase 2 breaks the tie by
//! the secondary criterion
//!
//! J = ‖D‖²_F + ‖S‖²_F + [`TIKHONOV`]·(‖G1‖²_F + ‖G2‖²_F),
//!
//! the *least structural modification*: D = ½·W·ΔC·W and S = V·ΔK·V with
//! ΔC = α·B̄p·G2·B̄pᵀ, ΔK = α·B̄p·G1·B̄pᵀ (Eq. 17), W = diag(1/√(m_i ω_i)),
//! V = diag(1/√k_i), so D_ii is the damping ratio the gains add to mode i,
//! S_ii its relative stiffening, and the off-diagonal entries the modal
//! coupling they create. J is a positive definite quadratic in (G1, G2)
//! (for B̄p of full column rank), it favours exactly the decoupled,
//! just-sufficient designs that also minimise κ, and the small Tikhonov
//! term pins the few gain directions that barely touch the structure. It
//! runs as min ln κ + w·ln J ([`TIE_WEIGHT`]) under the same constraints
//! from the [`TIE_STARTS`] tied starts of least κ; a run counts if it is
//! feasible, within the κ tie and lowers J, and the one of least J wins.
//! (κ ≤ κ*·(1 + KAPPA_TIE) as an explicit constraint does not work: at the
//! optimum ∇κ ≈ 0, so its linearisation is useless and SLSQP stalls.) If
//! no run counts, w is divided by ten, up to [`TIE_ATTEMPTS`] times.
//! Other candidates were tried and dropped: ‖G1‖²_F + ω_1²‖G2‖²_F and the
//! log of each mode's predicted |v_pa| hardly depend on G1 (λ·G2 dominates
//! v_pa = −(G1 + λG2)·v_ps), so SLSQP wandered along that flat direction
//! and ended somewhere else from each start.
//!
//! **Determinism.** The starts come from a `SmallRng` seeded with
//! `design.seed`; each SLSQP run is single-threaded and independent of the
//! others, runs are spread over threads by index and gathered by index, and
//! every choice breaks ties by index. The same config therefore gives
//! bit-identical gains, whatever the number of threads.

use std::cell::RefCell;

use nalgebra::{DMatrix, DVector};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use super::DesignError;
use super::objective::{Evaluation, KappaVariant, Problem, Workspace};
use super::param;

/// Upper bound of |p_k| (the box P of the paper's "p ∈ P").
pub const P_MAX: f64 = 3.0;
/// Lower bound of the diagonal parameters p_jj (keeps G1, G2 definite).
pub const P_MIN: f64 = 1e-2;
/// Relative κ tolerance within which gain sets count as tied.
pub const KAPPA_TIE: f64 = 1e-3;
/// Weight w of the tie-break objective ln κ + w·ln J (first attempt).
pub const TIE_WEIGHT: f64 = 1e-2;
/// The tie-break runs from this many tied starts (least κ first).
pub const TIE_STARTS: usize = 2;
/// Weight of ‖G1‖²_F + ‖G2‖²_F (SI) in J: pins the gain directions that
/// barely modify the structure (G1 along mode 1's coupling vector moves
/// mode 1's stiffness by α‖b̄_1‖² ≈ 15 (rad/s)² per V/V against k_1 ≈ 514).
pub const TIKHONOV: f64 = 1e-3;
/// Tie-break attempts, each with w ten times smaller.
pub const TIE_ATTEMPTS: usize = 3;
/// Margin by which the solver over-satisfies each constraint (in the
/// constraint's normalised units), so that the end point meets the exact
/// constraints despite the solver's tolerance.
pub const MARGIN: f64 = 1e-6;
/// Central-difference step factor: h_j = FD_STEP·(1 + |p_j|).
pub const FD_STEP: f64 = 6e-6;
/// SLSQP budget of a phase-1 run (function evaluations requested by SLSQP;
/// the finite-difference sweeps come on top).
pub const MAX_EVAL_KAPPA: usize = 200;
/// SLSQP budget of a tie-break run.
pub const MAX_EVAL_TIE: usize = 400;
/// Phase-1 stop: relative change of ln κ per iteration (the tie-break
/// refines the point, so phase 1 only has to find the tied set).
pub const FTOL_KAPPA: f64 = 1e-5;
/// Tie-break stop: relative change of ln κ + w·ln J per iteration.
pub const FTOL_TIE: f64 = 1e-8;
/// Relative step tolerance of both phases.
pub const XTOL: f64 = 1e-9;
/// Safety margin on ζ_des for the modal-decoupled start.
const START_MARGIN: f64 = 0.02;
/// Spread of the random starts: p ← p0·exp(S·u) + S·rms(p0)·u′, u, u′ ~ U(−1, 1).
const START_SPREAD: f64 = 0.2;
/// Returned for every function value when the closed loop cannot be
/// evaluated (non-finite Â), so the line search backs off.
const PENALTY: f64 = 1e3;

/// What the constraints require.
#[derive(Debug, Clone)]
pub(crate) struct Targets {
    /// μ_i = ζ_des,i·ω_d,open,i [rad/s].
    pub mu: Vec<f64>,
    /// ω_d,open,i [rad/s].
    pub omega_ref: Vec<f64>,
    /// Relative frequency band [-].
    pub band: f64,
    /// Configured vibration amplitude over 1 mm [-].
    pub amplitude_mm: f64,
    /// Amplifier range [V].
    pub v_limit: f64,
    /// Whether the amplifier constraint is on.
    pub amplifier: bool,
}

impl Targets {
    /// Number of constraints.
    pub fn count(&self, m: usize) -> usize {
        let n = self.mu.len();
        3 * n + if self.amplifier { n * m } else { 0 }
    }

    /// Constraint values c ≤ 0 (normalised), with `margin` added to each.
    pub fn values(&self, ev: &Evaluation, m: usize, margin: f64, out: &mut [f64]) {
        let n = self.mu.len();
        let (lo, hi) = ((1.0 - self.band).powi(2), (1.0 + self.band).powi(2));
        for i in 0..n {
            let mp = &ev.modes[i];
            let w = self.omega_ref[i];
            out[3 * i] = (self.mu[i] - mp.zeta_omega_d()) / w + margin;
            let wd2 = mp.omega_d * mp.omega_d.abs() / (w * w);
            out[3 * i + 1] = lo - wd2 + margin;
            out[3 * i + 2] = wd2 - hi + margin;
        }
        if self.amplifier {
            for i in 0..n {
                for ch in 0..m {
                    let v = ev.modes[i].v_pa[ch] * self.amplitude_mm / self.v_limit;
                    out[3 * n + i * m + ch] =
                        if v.is_finite() { v - 1.0 } else { PENALTY } + margin;
                }
            }
        }
    }
}

/// The tie-break criterion J = ‖D‖²_F + ‖S‖²_F + [`TIKHONOV`]·(‖G1‖²_F +
/// ‖G2‖²_F): the gains' relative structural modification (see
/// `Evaluation::modification`) plus a small Tikhonov term [-].
pub(crate) fn secondary(ev: &Evaluation) -> f64 {
    let j = ev.modification + TIKHONOV * ev.gain_norm2;
    if j.is_finite() { j } else { PENALTY }
}

#[derive(Debug, Clone, Copy)]
enum Phase {
    Kappa,
    TieBreak { weight: f64 },
}

struct State {
    ws: Workspace,
    x: Vec<f64>,
    f: Vec<f64>,
    have_f: bool,
    jac: Vec<f64>,
    have_jac: bool,
    probe: Vec<f64>,
    fp: Vec<f64>,
    fm: Vec<f64>,
    evaluations: usize,
    best: Option<Best>,
}

/// The best point SLSQP visited: feasible by the margin-free constraints
/// first, then least objective; or, while none is feasible, least violation.
struct Best {
    x: Vec<f64>,
    f: f64,
    violation: f64,
}

impl Best {
    fn better(&self, f: f64, violation: f64) -> bool {
        match (violation <= 0.0, self.violation <= 0.0) {
            (true, true) => f < self.f,
            (true, false) => true,
            (false, true) => false,
            (false, false) => violation < self.violation,
        }
    }
}

/// The objective and constraints as seen by SLSQP, with a one-point cache.
struct Oracle<'a> {
    pr: &'a Problem,
    tg: &'a Targets,
    variant: KappaVariant,
    phase: Phase,
    rows: usize,
    st: RefCell<State>,
}

impl<'a> Oracle<'a> {
    fn new(pr: &'a Problem, tg: &'a Targets, variant: KappaVariant, phase: Phase) -> Self {
        let dim = param::param_count(pr.m);
        let rows = 1 + tg.count(pr.m);
        Self {
            pr,
            tg,
            variant,
            phase,
            rows,
            st: RefCell::new(State {
                ws: Workspace::new(pr),
                x: vec![f64::NAN; dim],
                f: vec![0.0; rows],
                have_f: false,
                jac: vec![0.0; rows * dim],
                have_jac: false,
                probe: vec![0.0; dim],
                fp: vec![0.0; rows],
                fm: vec![0.0; rows],
                evaluations: 0,
                best: None,
            }),
        }
    }

    /// All function values (objective first) at x.
    fn values(&self, ws: &mut Workspace, x: &[f64], out: &mut [f64], evals: &mut usize) {
        *evals += 1;
        if ws.evaluate_params(self.pr, x, self.variant).is_err() {
            out.fill(PENALTY);
            return;
        }
        let ev = &ws.eval;
        let nc = self.tg.count(self.pr.m);
        self.tg.values(ev, self.pr.m, MARGIN, &mut out[1..1 + nc]);
        match self.phase {
            Phase::Kappa => out[0] = ev.kappa.min(1e300).ln(),
            Phase::TieBreak { weight } => {
                // ln J: O(1) gradients, like ln κ (SLSQP's first step is a
                // unit-Hessian step, so the objective's scale matters).
                out[0] = ev.kappa.min(1e300).ln() + weight * (secondary(ev) + 1e-300).ln();
            }
        }
        for v in out.iter_mut() {
            if !v.is_finite() {
                *v = PENALTY;
            }
        }
    }

    fn call(&self, row: usize, x: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let mut guard = self.st.borrow_mut();
        let State {
            ws,
            x: cx,
            f,
            have_f,
            jac,
            have_jac,
            probe,
            fp,
            fm,
            evaluations,
            best,
        } = &mut *guard;
        if !*have_f || cx.as_slice() != x {
            cx.copy_from_slice(x);
            self.values(ws, x, f, evaluations);
            *have_f = true;
            *have_jac = false;
            // The constraints carry MARGIN, so f[r] <= MARGIN is the exact one.
            let violation = f[1..]
                .iter()
                .fold(f64::NEG_INFINITY, |a, &v| a.max(v - MARGIN));
            if best.as_ref().is_none_or(|b| b.better(f[0], violation)) {
                *best = Some(Best {
                    x: x.to_vec(),
                    f: f[0],
                    violation,
                });
            }
        }
        let dim = x.len();
        if let Some(g) = grad {
            if !*have_jac {
                probe.copy_from_slice(x);
                for j in 0..dim {
                    let h = FD_STEP * (1.0 + x[j].abs());
                    let (xp, xm) = (x[j] + h, x[j] - h);
                    probe[j] = xp;
                    self.values(ws, probe, fp, evaluations);
                    probe[j] = xm;
                    self.values(ws, probe, fm, evaluations);
                    probe[j] = x[j];
                    let step = xp - xm;
                    for r in 0..self.rows {
                        jac[r * dim + j] = (fp[r] - fm[r]) / step;
                    }
                }
                *have_jac = true;
            }
            g.copy_from_slice(&jac[row * dim..(row + 1) * dim]);
        }
        f[row]
    }
}

/// The box P.
pub(crate) fn bounds(m: usize) -> Vec<(f64, f64)> {
    let t = param::triangle_len(m);
    (0..2 * t)
        .map(|k| {
            if param::is_diagonal(m, k % t) {
                (P_MIN, P_MAX)
            } else {
                (-P_MAX, P_MAX)
            }
        })
        .collect()
}

fn clamp_to(p: &mut [f64], b: &[(f64, f64)]) {
    for (x, &(lo, hi)) in p.iter_mut().zip(b) {
        *x = x.clamp(lo, hi);
    }
}

/// The result of one SLSQP run.
#[derive(Debug, Clone)]
pub(crate) struct Run {
    pub p: Vec<f64>,
    pub status: String,
    pub evaluations: usize,
}

fn run_slsqp(pr: &Problem, tg: &Targets, variant: KappaVariant, phase: Phase, x0: &[f64]) -> Run {
    let oracle = Oracle::new(pr, tg, variant, phase);
    let nc = oracle.rows - 1;
    let b = bounds(pr.m);
    let obj = |x: &[f64], g: Option<&mut [f64]>, _: &mut ()| oracle.call(0, x, g);
    let cons: Vec<_> = (0..nc)
        .map(|i| {
            let o = &oracle;
            move |x: &[f64], g: Option<&mut [f64]>, _: &mut ()| o.call(1 + i, x, g)
        })
        .collect();
    let (ftol, maxe) = match phase {
        Phase::Kappa => (FTOL_KAPPA, MAX_EVAL_KAPPA),
        Phase::TieBreak { .. } => (FTOL_TIE, MAX_EVAL_TIE),
    };
    let tols = slsqp::StopTols {
        ftol_rel: ftol,
        xtol_rel: XTOL,
        ..slsqp::StopTols::default()
    };
    let (status, x) = match slsqp::minimize(obj, x0, &b, &cons, (), maxe, Some(tols)) {
        Ok((s, x, _)) => (format!("{s:?}"), x),
        Err((s, x, _)) => (format!("{s:?}"), x),
    };
    // NLopt's own "best" needs every constraint <= 0 exactly, which the
    // iterates on an active constraint miss by round-off; use ours.
    let st = oracle.st.borrow();
    let evaluations = st.evaluations;
    let p = st.best.as_ref().map_or(x, |b| b.x.clone());
    Run {
        p,
        status,
        evaluations,
    }
}

/// The modal-decoupled start: G2 (and, where the frequency band needs it,
/// G1) chosen so that each mode alone reaches ζ_des·(1 + 2 %) if the loop
/// were modally decoupled, i.e. α·B̄p·G·B̄pᵀ = diag(Δ) solved in the least-
/// squares sense, G = B̄p⁺·diag(Δ)·B̄p⁺ᵀ/α (exact for m = N, B̄p invertible);
/// then a small ridge (1e-3 of the mean diagonal) and the Cholesky factors.
pub(crate) fn decoupled_start(pr: &Problem, tg: &Targets) -> Result<Vec<f64>, DesignError> {
    let n = pr.n;
    let mut dc = DVector::zeros(n);
    let mut dk = DVector::zeros(n);
    for i in 0..n {
        let (wn0, z0, wo) = (pr.omega_n_open[i], pr.zeta_open[i], pr.omega_d_open[i]);
        let target = tg.mu[i] * (1.0 + START_MARGIN);
        // First try the open-loop stiffness: ζ·√(1−ζ²)·ω_n = target.
        let r = target / wn0;
        let mut plan = None;
        if r < 0.5 {
            let z = ((1.0 - (1.0 - 4.0 * r * r).sqrt()) / 2.0).sqrt();
            let wd = wn0 * (1.0 - z * z).sqrt();
            if wd >= (1.0 - 0.5 * tg.band) * wo {
                plan = Some((wn0, z));
            }
        }
        // Otherwise stiffen so that ω_d sits at the band centre.
        let (wn, z) = plan.unwrap_or_else(|| {
            let z = (target / wo).min(0.999);
            (wo / (1.0 - z * z).sqrt(), z)
        });
        let mi = pr.modal_mass(i);
        dc[i] = mi * (2.0 * z * wn - 2.0 * z0 * wn0).max(0.0);
        dk[i] = mi * (wn * wn - wn0 * wn0).max(0.0);
    }
    let pinv = pr
        .bp()
        .clone()
        .pseudo_inverse(1e-12 * pr.bp().amax())
        .map_err(|e| DesignError::Numerical {
            what: format!("pseudo-inverse of B̄p failed: {e}"),
        })?;
    let mk = |d: &DVector<f64>| -> DMatrix<f64> {
        let g = &pinv * DMatrix::from_diagonal(d) * pinv.transpose() / pr.alpha();
        (&g + g.transpose()) * 0.5
    };
    let (mut g1, mut g2) = (mk(&dk), mk(&dc));
    let m = pr.m;
    let mean_diag = |g: &DMatrix<f64>| g.trace() / m as f64;
    let ref_diag = mean_diag(&g2).max(mean_diag(&g1)).max(1e-6);
    for g in [&mut g1, &mut g2] {
        let ridge = 1e-3 * mean_diag(g).max(ref_diag * 1e-2);
        for j in 0..m {
            g[(j, j)] += ridge;
        }
    }
    let mut p = param::params_from_gains(&g1, &g2)?;
    clamp_to(&mut p, &bounds(m));
    Ok(p)
}

/// How a start was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartKind {
    /// The modal-decoupled start.
    Decoupled,
    /// A seeded random perturbation of it.
    Random,
}

/// The seeded starts: the decoupled one, then `count − 1` perturbations.
pub(crate) fn starts(p0: &[f64], m: usize, count: usize, seed: u64) -> Vec<(StartKind, Vec<f64>)> {
    let b = bounds(m);
    let t = param::triangle_len(m);
    let rms = |s: &[f64]| (s.iter().map(|x| x * x).sum::<f64>() / s.len() as f64).sqrt();
    let (rms_r, rms_q) = (rms(&p0[..t]), rms(&p0[t..]));
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut out = vec![(StartKind::Decoupled, p0.to_vec())];
    for _ in 1..count {
        let mut p = p0.to_vec();
        for (k, x) in p.iter_mut().enumerate() {
            let u: f64 = rng.random_range(-1.0..1.0);
            let v: f64 = rng.random_range(-1.0..1.0);
            let s = if k < t { rms_r } else { rms_q };
            *x = *x * (START_SPREAD * u).exp() + START_SPREAD * s * v;
        }
        clamp_to(&mut p, &b);
        out.push((StartKind::Random, p));
    }
    out
}

/// One start's outcome, checked with our own (margin-free) evaluation.
#[derive(Debug, Clone)]
pub(crate) struct Outcome {
    pub kind: StartKind,
    pub run: Run,
    pub kappa: f64,
    pub feasible: bool,
    pub max_violation: f64,
    pub secondary: f64,
}

/// The exact constraint check: (feasible, max violation ≥ 0).
pub(crate) fn check(ev: &Evaluation, tg: &Targets, m: usize, buf: &mut Vec<f64>) -> (bool, f64) {
    buf.resize(tg.count(m), 0.0);
    tg.values(ev, m, 0.0, buf);
    let worst = buf.iter().copied().fold(0.0f64, f64::max);
    let ok = buf.iter().all(|&v| v <= 0.0) && ev.modes.iter().all(|mp| !mp.overdamped);
    (ok, worst)
}

fn outcome(
    pr: &Problem,
    tg: &Targets,
    variant: KappaVariant,
    kind: StartKind,
    run: Run,
    ws: &mut Workspace,
) -> Outcome {
    let mut buf = Vec::new();
    match ws.evaluate_params(pr, &run.p, variant) {
        Ok(()) => {
            let (feasible, max_violation) = check(&ws.eval, tg, pr.m, &mut buf);
            Outcome {
                kind,
                kappa: ws.eval.kappa,
                feasible,
                max_violation,
                secondary: secondary(&ws.eval),
                run,
            }
        }
        Err(_) => Outcome {
            kind,
            kappa: f64::INFINITY,
            feasible: false,
            max_violation: f64::INFINITY,
            secondary: f64::INFINITY,
            run,
        },
    }
}

/// One tie-break run.
#[derive(Debug, Clone)]
pub(crate) struct TieRun {
    /// The phase-1 start it began from.
    pub start: usize,
    /// The weight w of ln κ + w·ln J.
    pub weight: f64,
    /// Its checked end point.
    pub outcome: Outcome,
    /// Feasible, κ within the tie and J lowered.
    pub accepted: bool,
}

/// The multi-start result.
#[derive(Debug, Clone)]
pub(crate) struct Solution {
    /// Phase 1, one per start.
    pub outcomes: Vec<Outcome>,
    /// Phase 2 runs.
    pub tie_runs: Vec<TieRun>,
    /// Index of the start the final design descends from.
    pub selected: usize,
    /// The final parameter vector.
    pub p: Vec<f64>,
    /// κ* of phase 1 (best feasible, or of the selected start).
    pub kappa_star: f64,
    /// Whether a phase-2 tie-break produced the final p.
    pub tie_break_used: bool,
    /// Function evaluations (including finite differences) in total.
    pub evaluations: usize,
}

/// Runs `jobs` (phase, start point) on up to `threads` threads, job k on
/// thread k mod threads; the results do not depend on the thread count.
fn run_parallel(
    pr: &Problem,
    tg: &Targets,
    variant: KappaVariant,
    jobs: &[(StartKind, Phase, Vec<f64>)],
    threads: usize,
) -> Vec<Outcome> {
    let count = jobs.len();
    let threads = threads.clamp(1, count.max(1));
    let mut slots: Vec<Option<Outcome>> = vec![None; count];
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let mut ws = Workspace::new(pr);
                    let mut done = Vec::new();
                    for (k, (kind, phase, x0)) in jobs.iter().enumerate().skip(t).step_by(threads) {
                        let run = run_slsqp(pr, tg, variant, *phase, x0);
                        let o = outcome(pr, tg, variant, *kind, run, &mut ws);
                        if matches!(phase, Phase::Kappa) {
                            tracing::info!(
                                start = k,
                                kind = ?o.kind,
                                kappa = o.kappa,
                                feasible = o.feasible,
                                max_violation = o.max_violation,
                                evaluations = o.run.evaluations,
                                status = %o.run.status,
                                "design start"
                            );
                        }
                        done.push((k, o));
                    }
                    done
                })
            })
            .collect();
        for h in handles {
            // A panicking worker is a bug; its jobs stay empty and are
            // reported as failed below.
            if let Ok(done) = h.join() {
                for (k, o) in done {
                    slots[k] = Some(o);
                }
            }
        }
    });
    slots
        .into_iter()
        .zip(jobs)
        .map(|(o, (kind, _, x0))| {
            o.unwrap_or_else(|| Outcome {
                kind: *kind,
                run: Run {
                    p: x0.clone(),
                    status: "worker failed".into(),
                    evaluations: 0,
                },
                kappa: f64::INFINITY,
                feasible: false,
                max_violation: f64::INFINITY,
                secondary: f64::INFINITY,
            })
        })
        .collect()
}

/// Phase 1 on every start, then the tie-break (see the module docs).
pub(crate) fn solve(
    pr: &Problem,
    tg: &Targets,
    variant: KappaVariant,
    starts: Vec<(StartKind, Vec<f64>)>,
    threads: usize,
) -> Solution {
    let jobs: Vec<_> = starts
        .into_iter()
        .map(|(kind, x0)| (kind, Phase::Kappa, x0))
        .collect();
    let outcomes = run_parallel(pr, tg, variant, &jobs, threads);
    let mut evaluations: usize = outcomes.iter().map(|o| o.run.evaluations).sum();
    let count = outcomes.len();
    let best_feasible = outcomes
        .iter()
        .filter(|o| o.feasible)
        .map(|o| o.kappa)
        .fold(f64::INFINITY, f64::min);
    if !best_feasible.is_finite() {
        // Nothing feasible: report the least-violating start (then least κ).
        let selected = (0..count)
            .min_by(|&a, &b| {
                let (oa, ob) = (&outcomes[a], &outcomes[b]);
                oa.max_violation
                    .total_cmp(&ob.max_violation)
                    .then(oa.kappa.total_cmp(&ob.kappa))
            })
            .unwrap_or(0);
        return Solution {
            p: outcomes[selected].run.p.clone(),
            kappa_star: outcomes[selected].kappa,
            selected,
            outcomes,
            tie_runs: Vec::new(),
            tie_break_used: false,
            evaluations,
        };
    }
    let cap = best_feasible * (1.0 + KAPPA_TIE);
    // The tied starts, least κ first (then lowest index).
    let mut tied: Vec<usize> = (0..count)
        .filter(|&k| outcomes[k].feasible && outcomes[k].kappa <= cap)
        .collect();
    tied.sort_by(|&a, &b| {
        outcomes[a]
            .kappa
            .total_cmp(&outcomes[b].kappa)
            .then(a.cmp(&b))
    });
    tied.truncate(TIE_STARTS);
    // Without an accepted tie-break: the tied start of least J.
    let mut selected = tied
        .iter()
        .copied()
        .min_by(|&a, &b| {
            outcomes[a]
                .secondary
                .total_cmp(&outcomes[b].secondary)
                .then(a.cmp(&b))
        })
        .unwrap_or(0);
    let mut p = outcomes[selected].run.p.clone();
    let mut tie_runs = Vec::new();
    let mut tie_break_used = false;
    for attempt in 0..TIE_ATTEMPTS {
        let weight = TIE_WEIGHT * 0.1f64.powi(attempt as i32);
        let jobs: Vec<_> = tied
            .iter()
            .map(|&k| {
                (
                    outcomes[k].kind,
                    Phase::TieBreak { weight },
                    outcomes[k].run.p.clone(),
                )
            })
            .collect();
        let res = run_parallel(pr, tg, variant, &jobs, threads);
        let first = tie_runs.len();
        for (j, o) in res.into_iter().enumerate() {
            let k = tied[j];
            evaluations += o.run.evaluations;
            let accepted = o.feasible && o.kappa <= cap && o.secondary < outcomes[k].secondary;
            tracing::info!(
                start = k,
                weight,
                kappa = o.kappa,
                secondary = o.secondary,
                feasible = o.feasible,
                accepted,
                status = %o.run.status,
                "design tie-break"
            );
            tie_runs.push(TieRun {
                start: k,
                weight,
                outcome: o,
                accepted,
            });
        }
        // The accepted run of least J (then the earliest).
        let best = (first..tie_runs.len())
            .filter(|&i| tie_runs[i].accepted)
            .min_by(|&a, &b| {
                tie_runs[a]
                    .outcome
                    .secondary
                    .total_cmp(&tie_runs[b].outcome.secondary)
                    .then(a.cmp(&b))
            });
        if let Some(i) = best {
            selected = tie_runs[i].start;
            p = tie_runs[i].outcome.run.p.clone();
            tie_break_used = true;
            break;
        }
    }
    Solution {
        p,
        kappa_star: best_feasible,
        selected,
        outcomes,
        tie_runs,
        tie_break_used,
        evaluations,
    }
}
