//! The flexlink profile's synthesis: the rate-feedback law
//! ([`flexlink_model::discrete::rate_feedback`]) whose exact sampled loop keeps the
//! largest worst-case damping over a set of plants, free, in flight and in
//! contact.
//!
//! # The problem
//! With x = [K (scaled), ln ω_r, ζ_r, ln ω_t, ζ_t] and a slack t:
//!
//! ```text
//! maximise t ≤ t*            (t* = design.robust.target_damping)
//! subject to, for every design case c (plant, regime, gain scale):
//!   ζ_min,band(c; x) ≥ w_c·t         the least damped pole in the band
//!   ζ_min,all(c; x)  ≥ ζ_margin      every oscillatory pole (robustness.min_damping)
//!   ρ(c; x)          < 1             spectral radius
//! ```
//!
//! Every quantity is a pole of the exact discrete closed loop of
//! [`flexlink_model::stability::closed_loop`] — sampling, hold, the output delay,
//! the amplifier lag, every filter of the law — so the sampled-data
//! behaviour is a constraint of the optimisation, not a check after it.
//! The band ([`RobustSpec::band`], by default 5–600 rad/s) holds the
//! modes that matter for the contact transition: the first two free
//! modes of the link and, in contact, the hub rocking on the beam, the tip
//! bouncing on the surface and the second beam mode. Everything above is
//! only asked to stay damped by the margin. The objective covers the
//! in-contact modes as much as the free ones: each case's band poles enter
//! the same max-min.
//!
//! Why max-min damping and not the paper's κ: κ measures robustness to
//! parameter perturbations indirectly (Junkins); here the perturbations
//! are explicit (the robustness set), so the robustness is imposed
//! directly, and the objective is the performance that matters on the
//! surface — how fast the worst mode of the worst plant dies out.
//!
//! # Saturation
//! The ±200 V amplifiers and the 5 N·m drive saturate at every impact. A
//! saturated actuator is, to the loop, a gain below 1. Designs that are
//! only conditionally stable (stable at full gain, unstable at reduced
//! gain) then fall into a saturated limit cycle. So some cases repeat a
//! plant with the torque row, the piezo rows or both scaled by
//! `design.robust.gain_reduction` (0.3), and must keep w_c·t damping there
//! (w_c = 0.3). The controller scales its piezo vector as a whole when it
//! saturates ([`flexlink::law::saturation`]), so a saturated loop is
//! exactly such a uniformly scaled one.
//!
//! # Active set
//! SLSQP sees a design set of 15 cases (the nominal plant, the hardest
//! corner, the contact-stiffness and tip-mass corners, the reduced-gain
//! cases). The result is then analysed on the whole robustness set; any
//! plant that misses the margin is added to the design set and SLSQP
//! continues from where it stopped, up to [`MAX_ROUNDS`] rounds.
//!
//! # Gradients
//! Analytic eigenvalue sensitivities: for a simple pole z of the balanced
//! transition matrix F with right and left eigenvectors v, wᴴ (W = V⁻¹),
//! dz/dx_j = wᴴ (∂F/∂x_j) v. F is affine in the controller matrices, so
//! ∂F/∂x_j is [`transition_matrix`] of ∂(A_k, B_k, C_k, D_k)/∂x_j (central
//! differences of the cheap Tustin map, not of the eigen-solve). One
//! eigen-decomposition per case per evaluation then gives every constraint
//! and its gradient; the cases run on `threads` threads.

use std::cell::RefCell;

use faer::Mat;
use faer::linalg::solvers::DenseSolveCore;
use nalgebra::{Complex, DMatrix};

use flexlink_model::config::Config;
use flexlink_model::discrete::rate_feedback::{RateFeedbackDesign, RateFeedbackError, RollOff};
use flexlink_model::stability::closed_loop::{
    ControllerMatrices, Regime, SampledPlant, balance, transition_matrix,
};
use flexlink_model::stability::robust::{
    JointParams, PlantVariant, RobustPlant, RobustnessReport, robustness_report, robustness_set,
};

use super::{DesignError, SampledCause};

/// Rounds of the active-set loop (SLSQP, full check, add violators).
pub const MAX_ROUNDS: usize = 4;
/// Violating plants added to the design set per round, at most.
pub const MAX_ADDED: usize = 6;

/// What the synthesis asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustSpec {
    /// t*, the worst-case band damping to aim for [-].
    pub target: f64,
    /// The band of targeted poles [rad/s].
    pub band: (f64, f64),
    /// ζ every oscillatory pole must keep [-].
    pub min_damping: f64,
    /// The factor of the reduced-gain cases [-].
    pub gain_reduction: f64,
    /// ω_w of the law's washout [rad/s].
    pub washout: f64,
    /// SLSQP evaluations per round.
    pub max_evaluations: usize,
    /// Worker threads for the cases (≥ 1).
    pub threads: usize,
}

impl RobustSpec {
    /// From `design.robust` and `robustness.min_damping`.
    pub fn from_config(cfg: &Config, threads: usize) -> Self {
        let r = &cfg.design.robust;
        Self {
            target: r.target_damping,
            band: (r.band[0], r.band[1]),
            min_damping: cfg.robustness.min_damping,
            gain_reduction: r.gain_reduction,
            washout: r.washout_rad_s,
            max_evaluations: r.max_evaluations,
            threads: threads.max(1),
        }
    }
}

/// One design case.
#[derive(Debug, Clone)]
pub struct DesignCase {
    /// Plant and regime, for reports.
    pub label: String,
    /// The sampled plant.
    pub plant: SampledPlant,
    /// Factor on the law's torque row.
    pub torque_scale: f64,
    /// Factor on the law's piezo rows.
    pub piezo_scale: f64,
    /// w_c: the share of t this case must reach in the band.
    pub weight: f64,
    /// The damping margin of this plant ([`required_damping`]) [-].
    pub min_damping: f64,
}

/// The result of a synthesis.
#[derive(Debug, Clone)]
pub struct RobustDesign {
    /// The law.
    pub design: RateFeedbackDesign,
    /// The worst-case band damping reached (t) [-].
    pub reached: f64,
    /// Whether every case met its constraints at the end.
    pub feasible: bool,
    /// Per active-set round: SLSQP's status, its evaluations, the cases it
    /// saw, its time and the full check's time [s].
    pub rounds: Vec<RoundSummary>,
    /// Objective evaluations in all.
    pub evaluations: usize,
    /// The design cases, as used in the last round.
    pub cases: Vec<String>,
    /// The full robustness report of the result.
    pub report: RobustnessReport,
    /// The absolute plant ranges of that set, recorded in the gains file.
    pub verified: flexlink_model::config::VerifiedRanges,
    /// The RMS commands the configured sensor noise makes on the configured
    /// plant, per regime (approach, contact).
    pub noise: NoiseReport,
}

/// The noise analysis of a design (`flexlink_model::stability::noise`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct NoiseReport {
    /// σ per sensor channel: θ [rad], θ̇ [rad/s], f [N], v_ps [V].
    pub sensor_sigma: [f64; 4],
    /// Approach and contact.
    pub regimes: Vec<(String, flexlink_model::stability::noise::NoiseRms)>,
    /// `design.robust.max_noise_torque_rms` [N·m].
    pub max_torque_rms: f64,
    /// `design.robust.max_noise_voltage_rms` [V].
    pub max_voltage_rms: f64,
}

impl NoiseReport {
    /// True if every regime is within both bounds.
    pub fn within_bounds(&self) -> bool {
        self.regimes
            .iter()
            .all(|(_, r)| r.torque_nm <= self.max_torque_rms && r.voltage_v <= self.max_voltage_rms)
    }
}

/// The noise analysis of `ctl` on the configured plant of `cfg`.
pub fn noise_report(cfg: &Config, ctl: &ControllerMatrices) -> Result<NoiseReport, DesignError> {
    use flexlink_model::stability::noise::{SensorNoise, output_rms};
    let noise = SensorNoise::from_config(cfg);
    let plant =
        flexlink_model::stability::robust::configured_plant(cfg).map_err(DesignError::from)?;
    let joint = JointParams::from_config(cfg);
    let [approach, contact, _] = joint.regimes(plant.contact_stiffness);
    let mut regimes = Vec::new();
    for reg in [approach, contact] {
        let sampled = plant
            .case
            .sample(reg, cfg.period())
            .map_err(DesignError::from)?;
        let r = output_rms(&sampled, ctl, &noise).map_err(DesignError::from)?;
        regimes.push((reg.name().to_string(), r));
    }
    Ok(NoiseReport {
        sensor_sigma: [noise.theta, noise.theta_dot, noise.force, noise.vps],
        regimes,
        max_torque_rms: cfg.design.robust.max_noise_torque_rms,
        max_voltage_rms: cfg.design.robust.max_noise_voltage_rms,
    })
}

/// One active-set round.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RoundSummary {
    /// SLSQP's stop status.
    pub status: String,
    /// Objective evaluations (each one eigen-decomposition per case).
    pub evaluations: usize,
    /// Design cases in this round.
    pub cases: usize,
    /// t reached [-].
    pub reached: f64,
    /// SLSQP time [s].
    pub solve_s: f64,
    /// Time of the check on the whole robustness set [s].
    pub check_s: f64,
    /// Plant loops of the whole set that missed the margin.
    pub violations: usize,
}

/// The scaled parametrisation: K_ij = x_ij·U_i/R_j.
struct Layout {
    m: usize,
    k_len: usize,
    u_scale: Vec<f64>,
    r_scale: Vec<f64>,
    washout: f64,
}

impl Layout {
    fn new(m: usize, washout: f64) -> Self {
        // Typical magnitudes: 1 N·m and 100 V; 1 rad/s, 1000 N/s, 10⁴ V/s.
        let mut u_scale = vec![1.0];
        u_scale.extend(std::iter::repeat_n(100.0, m));
        let mut r_scale = vec![1.0, 1000.0];
        r_scale.extend(std::iter::repeat_n(1e4, m));
        Self {
            m,
            k_len: (1 + m) * (2 + m),
            u_scale,
            r_scale,
            washout,
        }
    }

    /// x has k_len + 4 design entries, then t.
    fn dim(&self) -> usize {
        self.k_len + 5
    }

    fn t_index(&self) -> usize {
        self.k_len + 4
    }

    fn design(&self, x: &[f64]) -> RateFeedbackDesign {
        let (rows, cols) = (1 + self.m, 2 + self.m);
        RateFeedbackDesign {
            k: DMatrix::from_fn(rows, cols, |i, j| {
                x[i * cols + j] * self.u_scale[i] / self.r_scale[j]
            }),
            sensor_rolloff: RollOff {
                omega: x[self.k_len].exp(),
                zeta: x[self.k_len + 1],
            },
            torque_rolloff: RollOff {
                omega: x[self.k_len + 2].exp(),
                zeta: x[self.k_len + 3],
            },
            washout: self.washout,
        }
    }

    fn bounds(&self, target: f64) -> Vec<(f64, f64)> {
        let mut b = vec![(-50.0, 50.0); self.k_len];
        b.push((100f64.ln(), 20_000f64.ln()));
        b.push((0.05, 2.0));
        b.push((100f64.ln(), 20_000f64.ln()));
        b.push((0.05, 2.0));
        b.push((-1.0, target));
        b
    }

    /// The collocated start: joint damping 0.5 N·m·s/rad, piezo rate
    /// feedback 10⁻³ V·s/V per channel (stable by passivity), roll-offs at
    /// 3000 rad/s, t = −0.5.
    fn start(&self) -> Vec<f64> {
        let cols = 2 + self.m;
        let mut x = vec![0.0; self.dim()];
        x[0] = 0.5;
        for i in 0..self.m {
            x[(1 + i) * cols + 2 + i] = 1e-3 * self.r_scale[2 + i] / self.u_scale[1 + i];
        }
        x[self.k_len] = 3000f64.ln();
        x[self.k_len + 1] = 0.7;
        x[self.k_len + 2] = 3000f64.ln();
        x[self.k_len + 3] = 0.7;
        x[self.t_index()] = -0.5;
        x
    }
}

fn scaled(c: &ControllerMatrices, ts: f64, ps: f64) -> ControllerMatrices {
    let mut out = c.clone();
    for i in 0..out.c.nrows() {
        let s = if i == 0 { ts } else { ps };
        out.c.row_mut(i).scale_mut(s);
        out.d.row_mut(i).scale_mut(s);
    }
    out
}

fn matrices(
    layout: &Layout,
    x: &[f64],
    period: f64,
) -> Result<ControllerMatrices, RateFeedbackError> {
    let d = layout.design(x);
    let ss = d.discretise(period)?;
    Ok(ControllerMatrices::of(&ss))
}

fn diff(a: &ControllerMatrices, b: &ControllerMatrices, h: f64) -> ControllerMatrices {
    let k = 0.5 / h;
    ControllerMatrices {
        a: (&a.a - &b.a) * k,
        b: (&a.b - &b.b) * k,
        c: (&a.c - &b.c) * k,
        d: (&a.d - &b.d) * k,
    }
}

/// A constraint value and its gradient over the design entries of x.
#[derive(Debug, Clone)]
struct Sens {
    value: f64,
    grad: Vec<f64>,
}

/// ζ_band, ζ_all and ρ of one case, with gradients.
#[derive(Debug, Clone)]
struct CaseEval {
    band: Sens,
    all: Sens,
    radius: Sens,
}

fn zeta_of(z: Complex<f64>, t: f64) -> (Complex<f64>, f64) {
    let s = z.ln() / t;
    let w = s.norm();
    (s, if w > 0.0 { -s.re / w } else { 0.0 })
}

fn eval_case(
    case: &DesignCase,
    ctl: &ControllerMatrices,
    dctl: &[ControllerMatrices],
    band: (f64, f64),
) -> Result<CaseEval, String> {
    let t = case.plant.period;
    let c = scaled(ctl, case.torque_scale, case.piezo_scale);
    let f = transition_matrix(&case.plant, &c, true).map_err(|e| e.to_string())?;
    let n = f.nrows();
    let dg = balance(&f);
    let fb = Mat::<f64>::from_fn(n, n, |i, j| f[(i, j)] * dg[j] / dg[i]);
    let evd = fb.eigen().map_err(|e| format!("eigen-solver: {e:?}"))?;
    let (s, u) = (evd.S(), evd.U());
    let zs: Vec<Complex<f64>> = (0..n).map(|i| Complex::new(s[i].re, s[i].im)).collect();
    // The flight integrator (z = 1 exactly) is structural: skip it.
    let skip = if case.plant.regime == Regime::Flight {
        zs.iter()
            .position(|z| (z - Complex::new(1.0, 0.0)).norm() < 1e-7)
    } else {
        None
    };
    let mut band_i = None;
    let mut all_i = None;
    let mut rad_i = None;
    for (i, &z) in zs.iter().enumerate() {
        if Some(i) == skip || z.norm() < 1e-300 {
            continue;
        }
        let (sv, zeta) = zeta_of(z, t);
        let w = sv.norm();
        let osc = sv.im.abs() > 1e-6 * w;
        if osc {
            if all_i.is_none_or(|(_, zm)| zeta < zm) {
                all_i = Some((i, zeta));
            }
            if w >= band.0 && w <= band.1 && band_i.is_none_or(|(_, zm)| zeta < zm) {
                band_i = Some((i, zeta));
            }
        }
        if rad_i.is_none_or(|(_, r)| z.norm() > r) {
            rad_i = Some((i, z.norm()));
        }
    }
    // Left eigenvectors: rows of V⁻¹.
    let winv = u.partial_piv_lu().inverse();
    let np = dctl.len();
    // Sensitivities by blocks. F's controller-dependent part is, with
    // P = E·S (the torque row's switch and the case's gain scales),
    //   plant rows:   B₀ P (dD·C x_p + dC·x_k)
    //   law rows:     dB·C x_p + dA·x_k
    //   delay rows:   P (dD·C x_p + dC·x_k),
    // so wᴴ dF v = β·(dD a + dC v_k) + w_kᴴ(dB a + dA v_k) with a = C v_p
    // and β = (w_pᴴ B₀ + w_dᴴ) P: a few hundred flops per parameter
    // instead of forming dF. v and w are taken back from the balanced
    // coordinates (v = D v_b, wᴴ = w_bᴴ D⁻¹).
    let plant = &case.plant;
    let np_states = plant.a.nrows();
    let nk = ctl.a.nrows();
    let (ny, nu) = (plant.c.nrows(), plant.b_new.ncols());
    let torque_on = !matches!(plant.regime, Regime::Approach { .. });
    let p_diag: Vec<f64> = (0..nu)
        .map(|i| {
            if i == 0 {
                if torque_on { case.torque_scale } else { 0.0 }
            } else {
                case.piezo_scale
            }
        })
        .collect();
    let idx: [Option<usize>; 3] = [band_i.map(|p| p.0), all_i.map(|p| p.0), rad_i.map(|p| p.0)];
    let zero = Complex::new(0.0, 0.0);
    let mut dz = vec![vec![zero; np]; 3];
    for (k, ix) in idx.iter().enumerate() {
        let Some(i) = *ix else { continue };
        let v: Vec<Complex<f64>> = (0..n)
            .map(|r| Complex::new(u[(r, i)].re, u[(r, i)].im) * dg[r])
            .collect();
        let w: Vec<Complex<f64>> = (0..n)
            .map(|r| Complex::new(winv[(i, r)].re, winv[(i, r)].im) / dg[r])
            .collect();
        let a: Vec<Complex<f64>> = (0..ny)
            .map(|r| (0..np_states).fold(zero, |acc, c| acc + v[c] * plant.c[(r, c)]))
            .collect();
        let vk = &v[np_states..np_states + nk];
        let wk = &w[np_states..np_states + nk];
        let beta: Vec<Complex<f64>> = (0..nu)
            .map(|col| {
                let mut b = (0..np_states).fold(zero, |acc, r| acc + w[r] * plant.b_new[(r, col)]);
                if plant.delayed {
                    b += w[np_states + nk + col];
                }
                b * p_diag[col]
            })
            .collect();
        for (j, dm) in dctl.iter().enumerate() {
            let mut acc = zero;
            for (r, &br) in beta.iter().enumerate() {
                if br == zero {
                    continue;
                }
                let mut t = zero;
                for (c, &ac) in a.iter().enumerate() {
                    t += ac * dm.d[(r, c)];
                }
                for (c, &vc) in vk.iter().enumerate() {
                    t += vc * dm.c[(r, c)];
                }
                acc += br * t;
            }
            for (r, &wr) in wk.iter().enumerate() {
                let mut t = zero;
                for (c, &ac) in a.iter().enumerate() {
                    t += ac * dm.b[(r, c)];
                }
                for (c, &vc) in vk.iter().enumerate() {
                    t += vc * dm.a[(r, c)];
                }
                acc += wr * t;
            }
            dz[k][j] = acc;
        }
    }
    let zeta_sens = |k: usize, ix: Option<(usize, f64)>| -> Sens {
        match ix {
            None => Sens {
                value: 1.0,
                grad: vec![0.0; np],
            },
            Some((i, zeta)) => {
                let z = zs[i];
                let (s, _) = zeta_of(z, t);
                let w = s.norm();
                let grad = dz[k]
                    .iter()
                    .map(|&d| {
                        let ds = d / (z * t);
                        -ds.re / w + s.re * (s.conj() * ds).re / (w * w * w)
                    })
                    .collect();
                Sens { value: zeta, grad }
            }
        }
    };
    let band_s = zeta_sens(0, band_i);
    let all_s = zeta_sens(1, all_i);
    let radius = match rad_i {
        None => Sens {
            value: 0.0,
            grad: vec![0.0; np],
        },
        Some((i, r)) => {
            let z = zs[i];
            Sens {
                value: r,
                grad: dz[2].iter().map(|&d| (z.conj() * d).re / r).collect(),
            }
        }
    };
    Ok(CaseEval {
        band: band_s,
        all: all_s,
        radius,
    })
}

/// Everything one evaluation at x gives.
#[derive(Debug, Clone)]
struct Eval {
    x: Vec<f64>,
    cases: Vec<CaseEval>,
}

struct Oracle<'a> {
    layout: &'a Layout,
    spec: &'a RobustSpec,
    cases: &'a [DesignCase],
    period: f64,
    cache: RefCell<Option<Eval>>,
    evaluations: RefCell<usize>,
    best: RefCell<Option<(f64, Vec<f64>)>>,
    error: RefCell<Option<String>>,
}

impl Oracle<'_> {
    fn eval(&self, x: &[f64]) -> Option<Eval> {
        if let Some(e) = self.cache.borrow().as_ref()
            && e.x == x
        {
            return Some(e.clone());
        }
        *self.evaluations.borrow_mut() += 1;
        let nd = self.layout.dim() - 1;
        let ctl = match matrices(self.layout, x, self.period) {
            Ok(c) => c,
            Err(e) => {
                *self.error.borrow_mut() = Some(e.to_string());
                return None;
            }
        };
        // ∂(A_k…D_k)/∂x_j by central differences of the Tustin map (K
        // enters linearly, so those are exact).
        let mut dctl = Vec::with_capacity(nd);
        for j in 0..nd {
            let h = 1e-6 * (1.0 + x[j].abs());
            let mut xp = x.to_vec();
            let mut xm = x.to_vec();
            xp[j] += h;
            xm[j] -= h;
            match (
                matrices(self.layout, &xp, self.period),
                matrices(self.layout, &xm, self.period),
            ) {
                (Ok(p), Ok(m)) => dctl.push(diff(&p, &m, h)),
                (Err(e), _) | (_, Err(e)) => {
                    *self.error.borrow_mut() = Some(e.to_string());
                    return None;
                }
            }
        }
        let threads = self.spec.threads.min(self.cases.len()).max(1);
        let chunk = self.cases.len().div_ceil(threads);
        let results: Vec<Result<CaseEval, String>> = std::thread::scope(|sc| {
            let handles: Vec<_> = self
                .cases
                .chunks(chunk)
                .map(|cs| {
                    let (ctl, dctl) = (&ctl, &dctl);
                    let band = self.spec.band;
                    sc.spawn(move || {
                        cs.iter()
                            .map(|c| eval_case(c, ctl, dctl, band))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| {
                    h.join()
                        .unwrap_or_else(|_| vec![Err("worker panicked".into())])
                })
                .collect()
        });
        let mut cases = Vec::with_capacity(results.len());
        for r in results {
            match r {
                Ok(c) => cases.push(c),
                Err(e) => {
                    *self.error.borrow_mut() = Some(e);
                    return None;
                }
            }
        }
        let e = Eval {
            x: x.to_vec(),
            cases,
        };
        // Track the best feasible point ourselves (SLSQP's last iterate may
        // sit a hair outside an active constraint).
        let t = x[self.layout.t_index()];
        if self.violation(&e) <= 1e-6 {
            let mut best = self.best.borrow_mut();
            if best.as_ref().is_none_or(|(bt, _)| t > *bt) {
                *best = Some((t, x.to_vec()));
            }
        }
        *self.cache.borrow_mut() = Some(e.clone());
        Some(e)
    }

    /// The largest constraint violation at an evaluated point.
    fn violation(&self, e: &Eval) -> f64 {
        let t = e.x[self.layout.t_index()];
        e.cases
            .iter()
            .zip(self.cases)
            .map(|(c, dc)| {
                (dc.weight * t - c.band.value)
                    .max(DAMPING_MARGIN * dc.min_damping - c.all.value)
                    .max(c.radius.value - RADIUS_MAX)
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Constraint `k` (3 per case: band, all, radius) as c(x) ≤ 0.
    fn constraint(&self, k: usize, x: &[f64], g: Option<&mut [f64]>) -> f64 {
        let Some(e) = self.eval(x) else {
            if let Some(g) = g {
                g.fill(0.0);
            }
            return 1e3;
        };
        let (ci, kind) = (k / 3, k % 3);
        let c = &e.cases[ci];
        let w = self.cases[ci].weight;
        let ti = self.layout.t_index();
        let (value, sens, sign, t_coef) = match kind {
            0 => (w * x[ti] - c.band.value, &c.band, -1.0, w),
            1 => (
                DAMPING_MARGIN * self.cases[ci].min_damping - c.all.value,
                &c.all,
                -1.0,
                0.0,
            ),
            _ => (
                RADIUS_SCALE * (c.radius.value - RADIUS_MAX),
                &c.radius,
                RADIUS_SCALE,
                0.0,
            ),
        };
        if let Some(g) = g {
            for (gj, sj) in g.iter_mut().zip(&sens.grad) {
                *gj = sign * sj;
            }
            g[ti] = t_coef;
        }
        value
    }
}

/// The optimisation keeps every pole this factor above the required
/// damping, so that the check on the whole set passes with room.
const DAMPING_MARGIN: f64 = 1.01;
/// ρ must stay below this (1 − 10⁻⁹: strictly inside the unit circle).
const RADIUS_MAX: f64 = 1.0 - 1e-9;
/// ρ's constraint is scaled so that 10⁻³ of radius weighs like 1 of ζ.
const RADIUS_SCALE: f64 = 1e3;

/// The design cases of the first round, from the robustness axes.
pub fn design_cases(
    cfg: &Config,
    spec: &RobustSpec,
    set: &[RobustPlant],
) -> Result<Vec<DesignCase>, DesignError> {
    let r = &cfg.robustness;
    let joint = JointParams::from_config(cfg);
    let period = cfg.period();
    let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let max_modes = r.modes.iter().copied().max().unwrap_or(cfg.plant.modes);
    let nominal_modes = if r.modes.contains(&cfg.plant.modes) {
        cfg.plant.modes
    } else {
        r.modes.iter().copied().min().unwrap_or(cfg.plant.modes)
    };
    let has_exact = r.exact_sensor.contains(&true);
    // The first round's cases take the least structural damping of the
    // set (spillover is worst there) and the E_b·I_b nearest nominal; the
    // other values join as violators of the full check.
    let nearest1 = |v: &[f64]| {
        v.iter()
            .copied()
            .min_by(|a, b| (a - 1.0).abs().total_cmp(&(b - 1.0).abs()))
            .unwrap_or(1.0)
    };
    let zs = min(&r.modal_damping_scale);
    let ei = nearest1(&r.flexural_rigidity_scale);
    let find = |modes: usize, exact: bool, ke: f64, tip: f64, delay: f64| {
        set.iter().find(|p| {
            p.variant
                == PlantVariant {
                    modes,
                    exact_sensor: exact,
                    contact_stiffness_scale: ke,
                    tip_mass_scale: tip,
                    output_delay_periods: delay,
                    modal_damping_scale: zs,
                    flexural_rigidity_scale: ei,
                }
        })
    };
    let (ke1, tip1) = (
        nearest1(&r.contact_stiffness_scale),
        nearest1(&r.tip_mass_scale),
    );
    let d0 = min(&r.output_delay_periods);
    let dmax = max(&r.output_delay_periods);
    let (kemin, kemax) = (
        min(&r.contact_stiffness_scale),
        max(&r.contact_stiffness_scale),
    );
    let (tipmin, tipmax) = (min(&r.tip_mass_scale), max(&r.tip_mass_scale));
    let g = spec.gain_reduction;
    // (plant, regime index 0 approach / 1 contact / 2 flight, torque
    // scale, piezo scale, weight)
    let mid_modes = r
        .modes
        .iter()
        .copied()
        .filter(|&n| n != nominal_modes && n != max_modes)
        .max()
        .unwrap_or(max_modes);
    let nominal = find(nominal_modes, false, ke1, tip1, d0);
    let hard = find(max_modes, has_exact, ke1, tip1, dmax);
    let mut plan: Vec<(Option<&RobustPlant>, usize, f64, f64, f64)> = vec![
        (nominal, 0, 1.0, 1.0, 1.0),
        (nominal, 1, 1.0, 1.0, 1.0),
        (nominal, 2, 1.0, 1.0, 0.5),
        (hard, 0, 1.0, 1.0, 1.0),
        (hard, 1, 1.0, 1.0, 1.0),
        (hard, 2, 1.0, 1.0, 0.5),
        (
            find(nominal_modes, has_exact, kemin, tip1, d0),
            1,
            1.0,
            1.0,
            1.0,
        ),
        (
            find(nominal_modes, false, kemax, tipmax, dmax),
            1,
            1.0,
            1.0,
            1.0,
        ),
        (find(max_modes, false, kemin, tipmin, d0), 1, 1.0, 1.0, 1.0),
        (nominal, 1, g, g, g),
        (hard, 1, g, 1.0, g),
        (hard, 1, 1.0, g, g),
        (hard, 0, 1.0, g, g),
        (hard, 2, g, g, g),
        (find(max_modes, false, ke1, tip1, d0), 2, 1.0, 1.0, 0.5),
    ];
    // Every larger mode count with the exact sensor and no delay: the
    // truncation and the sensor error act most where the lag is least.
    for modes in [mid_modes, max_modes] {
        if modes != nominal_modes && has_exact {
            plan.push((find(modes, true, kemax, tipmax, d0), 0, 1.0, 1.0, 1.0));
            plan.push((find(modes, true, kemax, tipmax, d0), 1, 1.0, 1.0, 1.0));
        }
    }
    let mut out = Vec::new();
    for (p, reg, ts, ps, w) in plan {
        let Some(p) = p else { continue };
        out.push(case_of(p, reg, ts, ps, w, &joint, period)?);
    }
    if out.is_empty() {
        return Err(DesignError::Config {
            key: "robustness".into(),
            reason: "the robustness set is empty: expected at least one value on every axis".into(),
        });
    }
    Ok(out)
}

fn case_of(
    p: &RobustPlant,
    regime: usize,
    ts: f64,
    ps: f64,
    weight: f64,
    joint: &JointParams,
    period: f64,
) -> Result<DesignCase, DesignError> {
    let reg = joint.regimes(p.contact_stiffness)[regime];
    let plant = p.case.sample(reg, period).map_err(DesignError::from)?;
    let gains = if ts == 1.0 && ps == 1.0 {
        String::new()
    } else {
        format!(", gains x({ts}, {ps})")
    };
    Ok(DesignCase {
        label: format!("{} ({}){gains}", p.variant, reg.name()),
        plant,
        torque_scale: ts,
        piezo_scale: ps,
        weight,
        min_damping: p.min_damping,
    })
}

fn run_round(
    layout: &Layout,
    spec: &RobustSpec,
    cases: &[DesignCase],
    period: f64,
    x0: &[f64],
) -> Result<(Vec<f64>, String, usize, bool), DesignError> {
    let oracle = Oracle {
        layout,
        spec,
        cases,
        period,
        cache: RefCell::new(None),
        evaluations: RefCell::new(0),
        best: RefCell::new(None),
        error: RefCell::new(None),
    };
    let ti = layout.t_index();
    let obj = |x: &[f64], g: Option<&mut [f64]>, _: &mut ()| {
        if let Some(g) = g {
            g.fill(0.0);
            g[ti] = -1.0;
        }
        -x[ti]
    };
    let nc = 3 * cases.len();
    let cons: Vec<_> = (0..nc)
        .map(|k| {
            let o = &oracle;
            move |x: &[f64], g: Option<&mut [f64]>, _: &mut ()| o.constraint(k, x, g)
        })
        .collect();
    let tols = slsqp::StopTols {
        ftol_rel: 1e-6,
        xtol_rel: 1e-7,
        ..slsqp::StopTols::default()
    };
    let bounds = layout.bounds(spec.target);
    let mut x = x0.to_vec();
    for (xi, &(lo, hi)) in x.iter_mut().zip(&bounds) {
        *xi = xi.clamp(lo, hi);
    }
    let (status, xend) = match slsqp::minimize(
        obj,
        &x,
        &bounds,
        &cons,
        (),
        spec.max_evaluations,
        Some(tols),
    ) {
        Ok((s, x, _)) => (format!("{s:?}"), x),
        Err((s, x, _)) => (format!("{s:?}"), x),
    };
    if let Some(e) = oracle.error.borrow().as_ref() {
        return Err(DesignError::Sampled(SampledCause::Search(e.clone())));
    }
    let evaluations = *oracle.evaluations.borrow();
    let best = oracle.best.borrow().clone();
    Ok(match best {
        Some((_, xb)) => (xb, status, evaluations, true),
        None => (xend, status, evaluations, false),
    })
}

/// Runs the synthesis on `cfg` (see the module docs).
pub fn synthesise(cfg: &Config, spec: &RobustSpec) -> Result<RobustDesign, DesignError> {
    let m = cfg.channels();
    let period = cfg.period();
    let set = robustness_set(cfg).map_err(DesignError::from)?;
    let layout = Layout::new(m, spec.washout);
    let joint = JointParams::from_config(cfg);
    let mut cases = design_cases(cfg, spec, &set)?;
    let mut x = layout.start();
    let mut rounds = Vec::new();
    let mut evaluations = 0;
    let mut feasible = false;
    let mut report = None;
    for _ in 0..MAX_ROUNDS {
        let t0 = std::time::Instant::now();
        let (xr, status, ev, ok) = run_round(&layout, spec, &cases, period, &x)?;
        let solve_s = t0.elapsed().as_secs_f64();
        x = xr;
        evaluations += ev;
        let t1 = std::time::Instant::now();
        let ctl = matrices(&layout, &x, period).map_err(DesignError::from)?;
        let rep = robustness_report(cfg, &ctl).map_err(DesignError::from)?;
        let check_s = t1.elapsed().as_secs_f64();
        // The worst violators of the full set join the design set, one per
        // (modes, sensor, delay, regime): the K_e and tip-mass neighbours of
        // a violator fail for the same reason.
        let mut violators: Vec<(f64, &PlantVariant, usize)> = Vec::new();
        for pv in &rep.plants {
            for (ri, r) in pv.regimes.iter().enumerate() {
                let v =
                    (pv.min_damping_required - r.min_damping).max(RADIUS_SCALE * (r.radius - 1.0));
                // The optimisation aims 1 % above the margin; round-off at
                // an active constraint is not a violation.
                let v = v - 1e-9;
                if v > 0.0 {
                    violators.push((v, &pv.plant, ri));
                }
            }
        }
        violators.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut added = 0;
        let mut seen: Vec<(usize, bool, u64, u64, u64, usize)> = Vec::new();
        for (_, pv, ri) in violators {
            let key = (
                pv.modes,
                pv.exact_sensor,
                pv.output_delay_periods.to_bits(),
                pv.modal_damping_scale.to_bits(),
                pv.flexural_rigidity_scale.to_bits(),
                ri,
            );
            if seen.contains(&key) || added >= MAX_ADDED {
                continue;
            }
            seen.push(key);
            if let Some(p) = set.iter().find(|p| p.variant == *pv) {
                cases.push(case_of(p, ri, 1.0, 1.0, 1.0, &joint, period)?);
                added += 1;
            }
        }
        rounds.push(RoundSummary {
            status,
            evaluations: ev,
            cases: cases.len() - added,
            reached: x[layout.t_index()],
            solve_s,
            check_s,
            violations: seen.len(),
        });
        feasible = ok && added == 0;
        report = Some(rep);
        if added == 0 {
            break;
        }
    }
    let report =
        report.ok_or_else(|| DesignError::Sampled(SampledCause::Search("no round ran".into())))?;
    let ctl = matrices(&layout, &x, period).map_err(DesignError::from)?;
    let noise = noise_report(cfg, &ctl)?;
    // Gains whose noise response exceeds the bounds are not usable on the
    // configured sensors, however well damped.
    let feasible = feasible && noise.within_bounds();
    Ok(RobustDesign {
        design: layout.design(&x),
        reached: x[layout.t_index()],
        feasible,
        rounds,
        evaluations,
        cases: cases.iter().map(|c| c.label.clone()).collect(),
        report,
        verified: flexlink_model::stability::verified::verified_ranges(cfg),
        noise,
    })
}

impl RobustDesign {
    /// The gains file (`control.flexlink.gains`), with a header that says
    /// how it was made and what it reached.
    pub fn gains_toml(&self, label: &str) -> Result<String, DesignError> {
        let (wr, wz) = self.report.worst();
        let source = format!(
            "flexlink design (robust rate feedback): {label}; worst-case band damping {:.4}, \
             {} plants x 3 regimes checked, worst radius {wr:.6}, worst damping {wz:.4}, {}",
            self.reached,
            self.report.plants.len(),
            if self.feasible {
                "feasible"
            } else {
                "INFEASIBLE"
            }
        );
        let mut gains = self.design.to_gains(source);
        gains.verified = Some(self.verified.clone());
        let body = toml::to_string(&gains).map_err(|e| DesignError::Numerical {
            what: format!("gains TOML: {e}"),
        })?;
        Ok(format!(
            "# The flexlink profile's rate-feedback law (src/law/rate_feedback.rs):\n\
             # u = -K r; rows [tau_fb N*m; v_pa,1..m V], columns [thetadot rad/s; fdot N/s; \
             vdot_ps,1..m V/s];\n\
             # roll-offs in rad/s. Written by `flexlink design`; regenerate rather than edit.\n{body}"
        ))
    }

    /// One JSON object: the gains, what was reached, the rounds and, for
    /// every plant of the set (the configured one first), the spectral
    /// radius and smallest damping ratio of each regime.
    pub fn to_json(&self, elapsed_s: f64) -> serde_json::Value {
        let (wr, wz) = self.report.worst();
        serde_json::json!({
            "profile": "flexlink",
            "feasible": self.feasible,
            "reached_damping": self.reached,
            "evaluations": self.evaluations,
            "elapsed_s": elapsed_s,
            "rounds": self.rounds,
            "design_cases": self.cases,
            "gains": self.design.to_gains(String::new()),
            "noise_rms": {
                "sensor_sigma": {"theta_rad": self.noise.sensor_sigma[0], "theta_dot_rad_s": self.noise.sensor_sigma[1],
                                 "force_n": self.noise.sensor_sigma[2], "v_ps_v": self.noise.sensor_sigma[3]},
                "regimes": self.noise.regimes.iter().map(|(k, r)| serde_json::json!({"regime": k, "torque_nm": r.torque_nm, "voltage_v": r.voltage_v})).collect::<Vec<_>>(),
                "max_torque_nm": self.noise.max_torque_rms,
                "max_voltage_v": self.noise.max_voltage_rms,
                "within_bounds": self.noise.within_bounds(),
            },
            "robustness": {
                "min_damping_required": self.report.min_damping_required,
                "worst_radius": wr,
                "worst_min_damping": wz,
                "all_stable": self.report.unstable().next().is_none(),
                "margin_met": self.report.below_margin().next().is_none(),
                "plants": self.report.plants,
            },
        })
    }

    /// A human-readable summary and the per-plant table.
    pub fn table(&self) -> String {
        use std::fmt::Write as _;
        let mut out = String::new();
        let (wr, wz) = self.report.worst();
        let _ = writeln!(
            out,
            "flexlink profile: robust rate feedback, worst-case band damping {:.4} ({}), {} evaluations in {} rounds",
            self.reached,
            if self.feasible {
                "feasible"
            } else {
                "INFEASIBLE"
            },
            self.evaluations,
            self.rounds.len()
        );
        let _ = writeln!(
            out,
            "robustness set: {} plants (configured first), worst spectral radius {wr:.6}, worst damping {wz:.4} (required {})\n",
            self.report.plants.len(),
            self.report.min_damping_required
        );
        for (k, r) in &self.noise.regimes {
            let _ = writeln!(
                out,
                "sensor noise (σ_f {:.4} N, σ_v {:.4} V, σ_θ {:.2e} rad) in {k}: {r} (bounds {} N·m, {} V)",
                self.noise.sensor_sigma[2],
                self.noise.sensor_sigma[3],
                self.noise.sensor_sigma[0],
                self.noise.max_torque_rms,
                self.noise.max_voltage_rms
            );
        }
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "| plant | approach ρ | ζ_min | contact ρ | ζ_min | flight ρ | ζ_min |"
        );
        let _ = writeln!(out, "| :-- | --: | --: | --: | --: | --: | --: |");
        for p in &self.report.plants {
            let _ = write!(out, "| {} |", p.plant);
            for r in &p.regimes {
                let _ = write!(out, " {:.6} | {:.4} |", r.radius, r.min_damping);
            }
            out.push('\n');
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default synthesis is feasible, stable on every plant of the set
    /// with the margin, and the same on 1 and 2 threads (bit for bit).
    #[test]
    fn default_synthesis_is_feasible_robust_and_deterministic() {
        let cfg = Config::embedded_default().unwrap();
        let a = synthesise(&cfg, &RobustSpec::from_config(&cfg, 2)).unwrap();
        assert!(a.feasible, "{:?}", a.rounds);
        assert!((a.reached - cfg.design.robust.target_damping).abs() < 1e-9);
        assert!(a.report.unstable().next().is_none());
        assert!(a.report.below_margin().next().is_none());
        // 163 = the configured plant + 3 modes x 2 sensors x 3 K_e x 3 tips
        // x 3 delays.
        assert_eq!(a.report.plants.len(), 163);
        let b = synthesise(&cfg, &RobustSpec::from_config(&cfg, 1)).unwrap();
        assert_eq!(a.design, b.design);
        // The JSON names every plant with both free and contact verdicts.
        let j = a.to_json(0.0);
        let plants = j["robustness"]["plants"].as_array().unwrap();
        assert_eq!(plants.len(), 163);
        for p in plants {
            let regimes: Vec<&str> = p["regimes"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r["regime"].as_str().unwrap())
                .collect();
            assert_eq!(regimes, ["approach", "contact", "flight"]);
        }
    }

    #[test]
    fn an_empty_axis_is_refused() {
        let mut cfg = Config::embedded_default().unwrap();
        cfg.robustness.modes.clear();
        let spec = RobustSpec::from_config(&cfg, 1);
        let set = robustness_set(&cfg).unwrap();
        assert!(set.is_empty());
        assert!(matches!(
            design_cases(&cfg, &spec, &set),
            Err(DesignError::Config { .. })
        ));
    }
}
