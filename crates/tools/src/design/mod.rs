//! The gain synthesis of the paper's §3.2 (Eqs. 13–19): choose the
//! symmetric positive definite gains G1, G2 of the collocated piezo law
//! (Eq. 10) that minimise the condition number κ of the closed-loop modal
//! matrix, subject to a minimum ζ·ω_d and a ±band on ω_d for every design
//! mode.
//!
//! Why it is built this way:
//! - [`param`] is the paper's parametrisation (Eq. 14's squared diagonals)
//!   so every p gives admissible gains and the solver needs no definiteness
//!   constraint;
//! - [`objective`] evaluates Eqs. 17–19 in preallocated buffers (it runs
//!   thousands of times per design), matches closed-loop eigenvalues to
//!   open-loop modes by *shape* ([`matching`]), extends ω_d continuously
//!   through critical damping, and gives κ's lower bound;
//! - [`solve`] runs SLSQP (the maintained `slsqp` crate) from seeded
//!   modal-decoupled and random starts, checks feasibility itself, and
//!   breaks the ties of the degenerate objective by a secondary criterion
//!   (least structural modification), so that one config gives one answer;
//! - [`report`] renders the result as the paper's Table 3, JSON and a gains
//!   file; the spillover check evaluates the same gains on the larger plant
//!   model and refuses any design that leaves a plant mode unstable.
//!
//! Nothing here runs on the real-time thread; allocation is fine outside
//! the evaluator's inner loop.

pub mod matching;
pub mod objective;
pub mod param;
pub mod report;
pub mod robust;
pub mod solve;
#[cfg(test)]
mod tests;

use std::time::Instant;

use nalgebra::DMatrix;

pub use objective::KappaVariant;
pub use report::{
    DesignResult, ModeRow, SpilloverRow, StartSummary, TieBreakSummary, Violation, ViolationKind,
};
pub use solve::StartKind;

use flexlink_model::config::Config;
use flexlink_model::discrete::rate_feedback::RateFeedbackError;
use flexlink_model::model::{ModelError, StructuralModel};
use flexlink_model::stability::closed_loop::LoopError;
use flexlink_model::stability::robust::RobustError;
use flexlink_model::stability::sampled::SampledError;
use objective::{Problem, Workspace};
use solve::Targets;

/// Why a synthesis could not run (an infeasible *request* is not an error:
/// it comes back as a [`DesignResult`] with `feasible == false`; see
/// [`DesignResult::ensure_feasible`]).
#[derive(Debug, Clone, PartialEq)]
pub enum DesignError {
    /// The structural model could not be built.
    Model(ModelError),
    /// The sampled-loop analysis failed.
    Sampled(SampledCause),
    /// A configuration value does not fit the design.
    Config {
        /// Key path.
        key: String,
        /// What was expected and what came.
        reason: String,
    },
    /// A matrix or vector had the wrong shape.
    Shape {
        /// Which one.
        what: String,
        /// Expected shape.
        expected: String,
        /// Actual shape.
        got: String,
    },
    /// The model is not in modal coordinates (shape matching needs them).
    NotModal {
        /// Which matrix.
        matrix: String,
        /// Row (0-based).
        row: usize,
        /// Column (0-based).
        col: usize,
        /// The off-diagonal value.
        value: f64,
    },
    /// A quantity is outside what the design admits.
    NotAdmissible {
        /// Which quantity.
        what: String,
        /// What was expected and what came.
        reason: String,
    },
    /// A numerical kernel failed.
    Numerical {
        /// What failed.
        what: String,
    },
    /// The design is infeasible; each violated constraint is named.
    Infeasible {
        /// The violations.
        violations: Vec<Violation>,
    },
}

impl std::fmt::Display for DesignError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Model(e) => write!(f, "structural model: {e}"),
            Self::Sampled(e) => write!(f, "sampled-loop analysis: {e}"),
            Self::Config { key, reason } => write!(f, "{key}: {reason}"),
            Self::Shape {
                what,
                expected,
                got,
            } => write!(f, "{what}: expected {expected}, got {got}"),
            Self::NotModal {
                matrix,
                row,
                col,
                value,
            } => write!(
                f,
                "{matrix}[{},{}] = {value}: expected a diagonal matrix (modal coordinates)",
                row + 1,
                col + 1
            ),
            Self::NotAdmissible { what, reason } => write!(f, "{what}: {reason}"),
            Self::Numerical { what } => write!(f, "numerical failure: {what}"),
            Self::Infeasible { violations } => {
                write!(f, "the design is infeasible:")?;
                for v in violations {
                    write!(f, "\n  {v}")?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for DesignError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Model(e) => Some(e),
            Self::Sampled(c) => c.cause(),
            Self::Config { .. }
            | Self::Shape { .. }
            | Self::NotModal { .. }
            | Self::NotAdmissible { .. }
            | Self::Numerical { .. }
            | Self::Infeasible { .. } => None,
        }
    }
}

impl From<ModelError> for DesignError {
    fn from(e: ModelError) -> Self {
        Self::Model(e)
    }
}

/// Why the sampled-loop analysis of a design failed: the error of the
/// analysis step that failed, kept as it came. Its text is the step's own
/// (after `sampled-loop analysis: ` in [`DesignError`]'s).
#[derive(Debug, Clone, PartialEq)]
pub enum SampledCause {
    /// The gains' sampled loop on the plant model (Eq. 12 as the daemon
    /// runs it, [`flexlink_model::stability::sampled`]).
    Loop(SampledError),
    /// A plant of the robustness set could not be built or analysed.
    Robust(RobustError),
    /// A plant could not be sampled, or its noise response computed.
    Plant(LoopError),
    /// The flexlink law of a candidate could not be discretised.
    Law(RateFeedbackError),
    /// The robust search itself: an evaluation inside the optimiser failed
    /// (its text), or no round ran.
    Search(String),
}

impl SampledCause {
    /// The underlying error, if it is one ([`Self::Search`] is text).
    fn cause(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Loop(e) => Some(e),
            Self::Robust(e) => Some(e),
            Self::Plant(e) => Some(e),
            Self::Law(e) => Some(e),
            Self::Search(_) => None,
        }
    }
}

impl std::fmt::Display for SampledCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Loop(e) => write!(f, "{e}"),
            Self::Robust(e) => write!(f, "{e}"),
            Self::Plant(e) => write!(f, "{e}"),
            Self::Law(e) => write!(f, "{e}"),
            Self::Search(e) => f.write_str(e),
        }
    }
}

impl From<SampledError> for DesignError {
    fn from(e: SampledError) -> Self {
        Self::Sampled(SampledCause::Loop(e))
    }
}

impl From<RobustError> for DesignError {
    fn from(e: RobustError) -> Self {
        Self::Sampled(SampledCause::Robust(e))
    }
}

impl From<LoopError> for DesignError {
    fn from(e: LoopError) -> Self {
        Self::Sampled(SampledCause::Plant(e))
    }
}

impl From<RateFeedbackError> for DesignError {
    fn from(e: RateFeedbackError) -> Self {
        Self::Sampled(SampledCause::Law(e))
    }
}

impl DesignResult {
    /// `Ok(())` if feasible, else [`DesignError::Infeasible`] naming every
    /// violated constraint (for a CLI that must refuse to write gains).
    pub fn ensure_feasible(&self) -> Result<(), DesignError> {
        if self.feasible {
            Ok(())
        } else {
            Err(DesignError::Infeasible {
                violations: self.violations.clone(),
            })
        }
    }
}

/// Runs the synthesis on `cfg` with every available core (the result does
/// not depend on the number of threads).
pub fn synthesize(cfg: &Config) -> Result<DesignResult, DesignError> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    synthesize_with_threads(cfg, threads)
}

/// [`synthesize`] on at most `threads` worker threads.
pub fn synthesize_with_threads(cfg: &Config, threads: usize) -> Result<DesignResult, DesignError> {
    let t0 = Instant::now();
    let d = &cfg.design;
    // The design's inputs are a config's, and their rules live in the
    // config's validator, once (the frequency band used to be [0, 1) here
    // and [0, 0.5] there): a config built in code is held to them too.
    if let Err(errors) = cfg.validate() {
        let first = errors.0.first();
        return Err(DesignError::Config {
            key: first.map_or("config", |e| e.key()).into(),
            reason: errors.to_string(),
        });
    }
    let model = StructuralModel::design(cfg)?;
    let pr = Problem::new(&model)?;
    let m = pr.m;
    let tg = Targets {
        mu: d
            .zeta_desired
            .iter()
            .zip(&pr.omega_d_open)
            .map(|(z, w)| z * w)
            .collect(),
        omega_ref: pr.omega_d_open.clone(),
        band: d.frequency_band,
        amplitude_mm: d.vibration_amplitude / 1e-3,
        v_limit: cfg.control.limits.voltage,
        amplifier: d.amplifier_constraint,
    };
    let variant = if d.energy_scaled {
        KappaVariant::EnergyScaled
    } else {
        KappaVariant::Paper
    };
    let p0 = solve::decoupled_start(&pr, &tg)?;
    let starts = solve::starts(&p0, m, d.starts, d.seed);
    let sol = solve::solve(&pr, &tg, variant, starts, threads);

    // Final evaluation, with our own checks.
    let (g1, g2) = param::gains(m, &sol.p)?;
    let mut ws = Workspace::new(&pr);
    let other = match variant {
        KappaVariant::Paper => KappaVariant::EnergyScaled,
        KappaVariant::EnergyScaled => KappaVariant::Paper,
    };
    ws.evaluate_params(&pr, &sol.p, other)?;
    let kappa_other = ws.eval.kappa;
    ws.evaluate_params(&pr, &sol.p, variant)?;
    let ev = ws.eval.clone();
    let kappa_bound_rigorous = ws.rigorous_bound(&pr);
    let (kappa_paper, kappa_energy) = match variant {
        KappaVariant::Paper => (ev.kappa, kappa_other),
        KappaVariant::EnergyScaled => (kappa_other, ev.kappa),
    };

    let mut violations = Vec::new();
    let (lo, hi) = (1.0 - d.frequency_band, 1.0 + d.frequency_band);
    let mut modes = Vec::with_capacity(pr.n);
    for (i, mp) in ev.modes.iter().enumerate() {
        let wo = pr.omega_d_open[i];
        let mu = tg.mu[i];
        let zw = mp.zeta_omega_d();
        let mut push = |kind, value: f64, bound: f64| {
            violations.push(Violation {
                mode: i + 1,
                kind,
                value,
                bound,
                amount: (value - bound).abs(),
                overdamped: mp.overdamped,
            });
        };
        if zw.is_nan() || zw < mu {
            push(ViolationKind::Damping, zw, mu);
        }
        if mp.omega_d.is_nan() || mp.omega_d < lo * wo {
            push(ViolationKind::FrequencyLow, mp.omega_d, lo * wo);
        }
        if mp.omega_d.is_nan() || mp.omega_d > hi * wo {
            push(ViolationKind::FrequencyHigh, mp.omega_d, hi * wo);
        }
        if d.amplifier_constraint {
            for (ch, v) in mp.v_pa.iter().enumerate() {
                let pred = v * tg.amplitude_mm;
                if pred.is_nan() || pred > tg.v_limit {
                    push(ViolationKind::Amplifier { channel: ch }, pred, tg.v_limit);
                }
            }
        }
        modes.push(ModeRow {
            mode: i + 1,
            omega_d_open: wo,
            zeta_open: pr.zeta_open[i],
            zeta_desired: d.zeta_desired[i],
            mu,
            omega_d: mp.omega_d,
            zeta: mp.zeta,
            omega_n: mp.omega_n,
            overdamped: mp.overdamped,
            overlap: mp.overlap,
            volts_per_mm: mp.volts_per_mm,
            volts_per_mm_channels: mp.v_pa.clone(),
            predicted_peak_voltage: mp.volts_per_mm * tg.amplitude_mm,
        });
    }

    let spillover = spillover(cfg, &g1, &g2, &d.zeta_desired)?;
    for r in &spillover {
        if !r.stable {
            violations.push(Violation {
                mode: r.mode,
                kind: ViolationKind::PlantUnstable,
                value: r.max_re,
                bound: 0.0,
                amount: r.max_re.max(0.0),
                overdamped: r.overdamped,
            });
        }
    }

    // Eq. 12 is continuous; the real loop is sampled, held, filtered and
    // amplified. Check the same gains on the plant model as the daemon and
    // the amplifiers actually run them (see `flexlink_model::stability::sampled`).
    let sampled_loop = flexlink_model::stability::sampled::SampledLoop::from_config(cfg);
    let plant_model = StructuralModel::plant(cfg)?;
    let sampled =
        flexlink_model::stability::sampled::sampled_loop(&plant_model, &g1, &g2, &sampled_loop)?;
    let sampled_decay = sampled.decay_rate(sampled_loop.rate_hz);
    if sampled_decay.is_nan() || sampled_decay <= 0.0 {
        violations.push(Violation {
            mode: 0,
            kind: ViolationKind::SampledUnstable {
                omega: sampled.omega,
            },
            value: sampled.radius,
            bound: 1.0,
            amount: (sampled.radius - 1.0).max(0.0),
            overdamped: false,
        });
    }

    // ω_n,N/√(1 − ζ_N²) of the highest design mode (undefined if over-damped).
    let kappa_bound_approx = ev
        .modes
        .last()
        .filter(|mp| !mp.overdamped && mp.zeta < 1.0)
        .map_or(f64::NAN, |mp| mp.omega_n / (1.0 - mp.zeta * mp.zeta).sqrt());
    let b = solve::bounds(m);
    let params_at_bound = sol
        .p
        .iter()
        .zip(&b)
        .filter(|&(&x, &(l, h))| x <= l || x >= h)
        .count();
    let starts = sol
        .outcomes
        .iter()
        .enumerate()
        .map(|(k, o)| StartSummary {
            index: k,
            kind: o.kind,
            kappa: o.kappa,
            feasible: o.feasible,
            max_violation: o.max_violation,
            secondary: o.secondary,
            evaluations: o.run.evaluations,
            status: o.run.status.clone(),
        })
        .collect();
    let config_label = match Config::embedded_default() {
        Ok(def) if &def == cfg => "embedded default config".to_string(),
        _ => format!("config fnv1a64:{:016x}", fingerprint(cfg)),
    };
    let min_eig = |g: &DMatrix<f64>| nalgebra::SymmetricEigen::new(g.clone()).eigenvalues.min();
    let result = DesignResult {
        g1_min_eigenvalue: min_eig(&g1),
        g2_min_eigenvalue: min_eig(&g2),
        feasible: violations.is_empty(),
        violations,
        p: sol.p.clone(),
        kappa_variant: variant,
        kappa: ev.kappa,
        kappa_bound: ev.bound,
        kappa_bound_mode: ev.bound_mode + 1,
        kappa_bound_rigorous,
        kappa_bound_approx,
        at_bound: ev.kappa <= 1.01 * ev.bound,
        kappa_paper,
        kappa_energy,
        modes,
        spillover,
        starts,
        selected_start: sol.selected,
        kappa_star: sol.kappa_star,
        tie_break_used: sol.tie_break_used,
        tie_breaks: sol
            .tie_runs
            .iter()
            .map(|t| TieBreakSummary {
                start: t.start,
                weight: t.weight,
                kappa: t.outcome.kappa,
                secondary: t.outcome.secondary,
                feasible: t.outcome.feasible,
                accepted: t.accepted,
                evaluations: t.outcome.run.evaluations,
                status: t.outcome.run.status.clone(),
            })
            .collect(),
        secondary: solve::secondary(&ev),
        params_at_bound,
        evaluations: sol.evaluations,
        seed: d.seed,
        frequency_band: d.frequency_band,
        vibration_amplitude: d.vibration_amplitude,
        amplifier_constraint: d.amplifier_constraint,
        voltage_limit: cfg.control.limits.voltage,
        config_label,
        g1,
        g2,
        seconds: t0.elapsed().as_secs_f64(),
    };
    tracing::info!(
        kappa = result.kappa,
        kappa_bound = result.kappa_bound,
        feasible = result.feasible,
        seconds = result.seconds,
        "design done"
    );
    Ok(result)
}

/// The spillover check: the Eq. 12 closed loop of `g1`, `g2` on the plant
/// model (`plant.modes` modes), every mode matched by shape to its
/// open-loop mode. `zeta_desired` marks the design modes.
pub fn spillover(
    cfg: &Config,
    g1: &DMatrix<f64>,
    g2: &DMatrix<f64>,
    zeta_desired: &[f64],
) -> Result<Vec<SpilloverRow>, DesignError> {
    let plant = StructuralModel::plant(cfg)?;
    let pr = Problem::new(&plant)?;
    let mut ws = Workspace::new(&pr);
    ws.evaluate_gains(&pr, g1, g2, KappaVariant::Paper)?;
    Ok(ws
        .eval
        .modes
        .iter()
        .enumerate()
        .map(|(i, mp)| SpilloverRow {
            mode: i + 1,
            zeta_desired: zeta_desired.get(i).copied(),
            omega_d_open: pr.omega_d_open[i],
            zeta_open: pr.zeta_open[i],
            omega_d: mp.omega_d,
            zeta: mp.zeta,
            overdamped: mp.overdamped,
            max_re: mp.max_re,
            stable: mp.max_re < 0.0,
        })
        .collect())
}

/// FNV-1a (64-bit) of the config's TOML text: a stable name for a config.
fn fingerprint(cfg: &Config) -> u64 {
    let text = toml::to_string(cfg).unwrap_or_default();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}
