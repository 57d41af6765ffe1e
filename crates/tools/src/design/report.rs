//! The outcome of a gain synthesis and its three renderings: a Table-3-like
//! text table for people, JSON for scripts, and a `config::Gains` TOML file
//! for the controller.
//!
//! Everything here except `seconds` is a deterministic function of the
//! configuration, so the gains file (which omits the run time) is
//! reproducible byte for byte.

use std::fmt::{self, Write as _};

use nalgebra::DMatrix;

use super::objective::KappaVariant;
use super::solve::StartKind;

/// Which constraint a violation is of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ViolationKind {
    /// ζ_i·ω_d,i ≥ μ_i = ζ_des,i·ω_d,open,i.
    Damping,
    /// ω_d,i ≥ (1 − band)·ω_d,open,i.
    FrequencyLow,
    /// ω_d,i ≤ (1 + band)·ω_d,open,i.
    FrequencyHigh,
    /// Predicted |v_pa| at the configured vibration amplitude ≤ the
    /// amplifier range, on this channel (0-based).
    Amplifier {
        /// The channel (0-based).
        channel: usize,
    },
    /// A plant-model mode of the Eq. 12 closed loop has Re λ ≥ 0.
    PlantUnstable,
    /// The sampled loop (ZOH, differentiator, amplifier) on the plant model
    /// has a pole on or outside the unit circle.
    SampledUnstable {
        /// The frequency of that pole [rad/s].
        omega: f64,
    },
}

/// One violated constraint, with the amount.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    /// The mode (1-based; a plant mode for [`ViolationKind::PlantUnstable`]).
    pub mode: usize,
    /// Which constraint.
    pub kind: ViolationKind,
    /// The achieved value (rad/s, V, or 1/s for Re λ).
    pub value: f64,
    /// The bound it had to meet (same unit).
    pub bound: f64,
    /// How far it is on the wrong side, ≥ 0 (same unit).
    pub amount: f64,
    /// The mode is over-damped (two real eigenvalues), so ω_d is the
    /// negative extension −|λ1 − λ2|/2.
    pub overdamped: bool,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let od = if self.overdamped {
            " (over-damped: ω_d is the extension −|λ1−λ2|/2)"
        } else {
            ""
        };
        let pct = if self.bound != 0.0 {
            format!(", {:.2} %", 100.0 * self.amount / self.bound.abs())
        } else {
            String::new()
        };
        match self.kind {
            ViolationKind::Damping => write!(
                f,
                "mode {}: ζ·ω_d = {:.4} rad/s, required >= μ = {:.4} rad/s (short by {:.4} rad/s{pct}){od}",
                self.mode, self.value, self.bound, self.amount
            ),
            ViolationKind::FrequencyLow => write!(
                f,
                "mode {}: ω_d = {:.4} rad/s, required >= lower band edge {:.4} rad/s (short by {:.4} rad/s{pct}){od}",
                self.mode, self.value, self.bound, self.amount
            ),
            ViolationKind::FrequencyHigh => write!(
                f,
                "mode {}: ω_d = {:.4} rad/s, required <= upper band edge {:.4} rad/s (over by {:.4} rad/s{pct})",
                self.mode, self.value, self.bound, self.amount
            ),
            ViolationKind::Amplifier { channel } => write!(
                f,
                "mode {} channel {}: predicted |v_pa| = {:.1} V at the design vibration amplitude, \
                 required <= amplifier range {:.1} V (over by {:.1} V{pct})",
                self.mode,
                channel + 1,
                self.value,
                self.bound,
                self.amount
            ),
            ViolationKind::PlantUnstable => write!(
                f,
                "plant mode {}: unstable on the plant model, max Re λ = {:.4e} 1/s, required < 0",
                self.mode, self.value
            ),
            ViolationKind::SampledUnstable { omega } => write!(
                f,
                "sampled loop on the plant model (control.rate_hz, derivative cut-off, amplifier bandwidth): \
                 spectral radius {:.6} at {omega:.0} rad/s, required < 1 (lower design.zeta_desired or the gains)",
                self.value
            ),
        }
    }
}

/// One design mode (a row of the paper's Table 3, plus the amplifier check).
#[derive(Debug, Clone, PartialEq)]
pub struct ModeRow {
    /// Mode number (1-based).
    pub mode: usize,
    /// Open-loop damped frequency [rad/s].
    pub omega_d_open: f64,
    /// Open-loop damping ratio [-].
    pub zeta_open: f64,
    /// Requested ζ_des [-].
    pub zeta_desired: f64,
    /// μ = ζ_des·ω_d,open [rad/s].
    pub mu: f64,
    /// Closed-loop damped frequency [rad/s] (negative extension if over-damped).
    pub omega_d: f64,
    /// Closed-loop damping ratio [-].
    pub zeta: f64,
    /// Closed-loop natural frequency [rad/s].
    pub omega_n: f64,
    /// Two real eigenvalues were matched to this mode.
    pub overdamped: bool,
    /// Shape overlap with the open-loop mode, in [0, 1].
    pub overlap: f64,
    /// max over channels of |v_pa| for 1 mm modal tip amplitude [V/mm].
    pub volts_per_mm: f64,
    /// |v_pa| per channel for 1 mm modal tip amplitude [V/mm].
    pub volts_per_mm_channels: Vec<f64>,
    /// `volts_per_mm` scaled to `design.vibration_amplitude`, in V.
    pub predicted_peak_voltage: f64,
}

/// One plant-model mode under the designed gains (spillover check).
#[derive(Debug, Clone, PartialEq)]
pub struct SpilloverRow {
    /// Plant mode number (1-based).
    pub mode: usize,
    /// ζ_des if this is also a design mode.
    pub zeta_desired: Option<f64>,
    /// Open-loop damped frequency [rad/s].
    pub omega_d_open: f64,
    /// Open-loop damping ratio [-].
    pub zeta_open: f64,
    /// Closed-loop damped frequency on the plant model [rad/s].
    pub omega_d: f64,
    /// Closed-loop damping ratio on the plant model [-].
    pub zeta: f64,
    /// Over-damped on the plant model.
    pub overdamped: bool,
    /// The larger Re λ of the mode's eigenvalues [1/s].
    pub max_re: f64,
    /// max Re λ < 0.
    pub stable: bool,
}

/// One start of the multi-start search.
#[derive(Debug, Clone, PartialEq)]
pub struct StartSummary {
    /// Start index (0 is the modal-decoupled start).
    pub index: usize,
    /// How it was made.
    pub kind: StartKind,
    /// κ at its end point.
    pub kappa: f64,
    /// Feasible by our own check.
    pub feasible: bool,
    /// Largest normalised constraint violation (0 if feasible).
    pub max_violation: f64,
    /// The tie-break criterion J at its end point.
    pub secondary: f64,
    /// Function evaluations, finite differences included.
    pub evaluations: usize,
    /// SLSQP's status.
    pub status: String,
}

/// One tie-break run (phase 2).
#[derive(Debug, Clone, PartialEq)]
pub struct TieBreakSummary {
    /// The phase-1 start it began from.
    pub start: usize,
    /// The weight w of ln κ + w·ln J.
    pub weight: f64,
    /// κ at its end point.
    pub kappa: f64,
    /// J at its end point [-].
    pub secondary: f64,
    /// Feasible by our own check.
    pub feasible: bool,
    /// Feasible, κ within the tie and J lowered.
    pub accepted: bool,
    /// Function evaluations, finite differences included.
    pub evaluations: usize,
    /// SLSQP's status.
    pub status: String,
}

/// The result of [`super::synthesize`].
#[derive(Debug, Clone, PartialEq)]
pub struct DesignResult {
    /// G1 [V/V] (m×m, symmetric positive definite).
    pub g1: DMatrix<f64>,
    /// G2 [V·s/V] (m×m, symmetric positive definite).
    pub g2: DMatrix<f64>,
    /// Smallest eigenvalue of G1 [V/V] (> 0: positive definite).
    pub g1_min_eigenvalue: f64,
    /// Smallest eigenvalue of G2 [V·s/V] (> 0: positive definite).
    pub g2_min_eigenvalue: f64,
    /// The final parameter vector p (Eq. 15).
    pub p: Vec<f64>,
    /// Which κ was minimised.
    pub kappa_variant: KappaVariant,
    /// κ of that variant.
    pub kappa: f64,
    /// The modal κ bound: max over design modes of the decoupled-pair
    /// condition number from the closed-loop eigenvalues (≈ ω_n,N/√(1 − ζ_N²)
    /// for the paper's κ); exact for decoupled modes.
    pub kappa_bound: f64,
    /// The design mode (1-based) that sets `kappa_bound`.
    pub kappa_bound_mode: usize,
    /// A lower bound that κ cannot undercut even with coupled modes
    /// (see `objective::Workspace::rigorous_bound`).
    pub kappa_bound_rigorous: f64,
    /// ω_n,N/√(1 − ζ_N²) of the highest closed-loop design mode: the
    /// bound's closed-form approximation for the paper's κ.
    pub kappa_bound_approx: f64,
    /// κ ≤ 1.01·kappa_bound.
    pub at_bound: bool,
    /// The paper's κ at the result.
    pub kappa_paper: f64,
    /// The energy-scaled κ at the result.
    pub kappa_energy: f64,
    /// Every constraint (design modes, amplifier if on, plant stability) holds.
    pub feasible: bool,
    /// What is violated, named (empty when feasible).
    pub violations: Vec<Violation>,
    /// The design modes.
    pub modes: Vec<ModeRow>,
    /// Every plant-model mode.
    pub spillover: Vec<SpilloverRow>,
    /// Every start.
    pub starts: Vec<StartSummary>,
    /// The start the design descends from.
    pub selected_start: usize,
    /// κ* of phase 1 (best feasible over the starts).
    pub kappa_star: f64,
    /// Whether the phase-2 tie-break improved on the phase-1 point.
    pub tie_break_used: bool,
    /// The tie-break runs.
    pub tie_breaks: Vec<TieBreakSummary>,
    /// The tie-break criterion J (least structural modification, see
    /// `solve`) at the result [-].
    pub secondary: f64,
    /// Entries of p on the boundary of P.
    pub params_at_bound: usize,
    /// Function evaluations in total.
    pub evaluations: usize,
    /// Seed of the random starts.
    pub seed: u64,
    /// Relative frequency band.
    pub frequency_band: f64,
    /// Vibration amplitude of the amplifier check, in m.
    pub vibration_amplitude: f64,
    /// Whether the amplifier constraint was on.
    pub amplifier_constraint: bool,
    /// Amplifier range, in V.
    pub voltage_limit: f64,
    /// Names the configuration in the gains file's `source` line; the CLI
    /// may replace it (e.g. with the config path).
    pub config_label: String,
    /// Wall-clock run time in s (the only non-deterministic field).
    pub seconds: f64,
}

fn fnum(x: f64, prec: usize) -> String {
    if x.is_finite() {
        format!("{x:.prec$}")
    } else {
        "n/a".into()
    }
}

fn sci(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.3e}")
    } else {
        "n/a".into()
    }
}

impl DesignResult {
    /// Replaces the configuration label of the `source` line.
    pub fn with_config_label(mut self, label: impl Into<String>) -> Self {
        self.config_label = label.into();
        self
    }

    /// A Table-3-like report: open loop, desired and closed loop per mode,
    /// κ with its bound, the amplifier check, the spillover table, the
    /// starts and the run time.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let n = self.modes.len();
        let m = self.g1.nrows();
        let _ = writeln!(
            s,
            "Gain synthesis (paper §3.2): N = {n} design modes, m = {m} channels, band ±{:.1} %, κ variant: {}",
            100.0 * self.frequency_band,
            self.kappa_variant.name()
        );
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "        |     open loop      | desired |       closed loop        | amplifier"
        );
        let _ = writeln!(
            s,
            "  mode  |  ω_d [rad/s]   ζ   |    ζ    |  ω_d [rad/s]    ζ    Δω_d | V/mm    V @ {:.2} mm",
            1e3 * self.vibration_amplitude
        );
        for r in &self.modes {
            let shift = 100.0 * (r.omega_d / r.omega_d_open - 1.0);
            let _ = writeln!(
                s,
                "  {:>4}  | {:>11} {:>6} | {:>7} | {:>11} {:>6} {:>+6.1}%{} | {:>9} {:>9}",
                r.mode,
                fnum(r.omega_d_open, 1),
                fnum(r.zeta_open, 3),
                fnum(r.zeta_desired, 3),
                fnum(r.omega_d, 1),
                fnum(r.zeta, 3),
                shift,
                if r.overdamped { "*" } else { " " },
                sci(r.volts_per_mm),
                sci(r.predicted_peak_voltage),
            );
        }
        if self.modes.iter().any(|r| r.overdamped) {
            let _ = writeln!(s, "  * over-damped: ω_d is the extension −|λ1 − λ2|/2");
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "κ = {:.4} ({}), bound {:.4} (set by mode {}; ω_n,N/√(1−ζ_N²) = {:.4}; rigorous >= {:.4}): {}",
            self.kappa,
            self.kappa_variant.name(),
            self.kappa_bound,
            self.kappa_bound_mode,
            self.kappa_bound_approx,
            self.kappa_bound_rigorous,
            if self.at_bound {
                "at the bound (within 1 %)"
            } else {
                "above the bound by more than 1 %"
            }
        );
        let _ = writeln!(
            s,
            "κ (paper) = {:.4}, κ (energy-scaled) = {:.4}",
            self.kappa_paper, self.kappa_energy
        );
        let _ = writeln!(
            s,
            "G1, G2 symmetric; smallest eigenvalues {:.3e} V/V and {:.3e} V·s/V",
            self.g1_min_eigenvalue, self.g2_min_eigenvalue
        );
        let _ = writeln!(s, "feasible: {}", if self.feasible { "yes" } else { "NO" });
        for v in &self.violations {
            let _ = writeln!(s, "  violated: {v}");
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "Spillover: the same gains on the {}-mode plant model (Eq. 12)",
            self.spillover.len()
        );
        let _ = writeln!(
            s,
            "  mode  | ω_d open    ζ open | ω_d closed   ζ closed  | max Re λ [1/s]  stable"
        );
        for r in &self.spillover {
            let _ = writeln!(
                s,
                "  {:>4}{} | {:>9} {:>9} | {:>10}{} {:>9} | {:>14} {}",
                r.mode,
                if r.zeta_desired.is_some() { "d" } else { " " },
                fnum(r.omega_d_open, 1),
                fnum(r.zeta_open, 4),
                fnum(r.omega_d, 1),
                if r.overdamped { "*" } else { " " },
                fnum(r.zeta, 4),
                sci(r.max_re),
                if r.stable { "yes" } else { "NO" }
            );
        }
        let _ = writeln!(s, "  (d: design mode)");
        let _ = writeln!(s);
        let feasible = self.starts.iter().filter(|s| s.feasible).count();
        let _ = writeln!(
            s,
            "Starts: {} (seed {}), {feasible} feasible; selected start {} (κ* = {:.4}); \
             tie-break {} (J = ‖D‖² + ‖S‖² + 1e-3·‖G‖² = {:.4}); {} of {} parameters on the boundary of P",
            self.starts.len(),
            self.seed,
            self.selected_start,
            self.kappa_star,
            if self.tie_break_used {
                "applied"
            } else {
                "not applied"
            },
            self.secondary,
            self.params_at_bound,
            self.p.len()
        );
        for st in &self.starts {
            let _ = writeln!(
                s,
                "  start {:>2} {:<9} κ = {:>12}  feasible {:<3}  max violation {:>9}  J = {:>9}  evals {:>6}  {}",
                st.index,
                match st.kind {
                    StartKind::Decoupled => "decoupled",
                    StartKind::Random => "random",
                },
                fnum(st.kappa, 4),
                if st.feasible { "yes" } else { "no" },
                sci(st.max_violation),
                fnum(st.secondary, 4),
                st.evaluations,
                st.status
            );
        }
        for t in &self.tie_breaks {
            let _ = writeln!(
                s,
                "  tie-break from start {:>2} (w = {:.0e}): κ = {:>12}  J = {:>9}  feasible {:<3}  accepted {:<3}  evals {:>6}  {}",
                t.start,
                t.weight,
                fnum(t.kappa, 4),
                fnum(t.secondary, 4),
                if t.feasible { "yes" } else { "no" },
                if t.accepted { "yes" } else { "no" },
                t.evaluations,
                t.status
            );
        }
        let _ = writeln!(
            s,
            "Run time: {:.3} s ({} evaluations)",
            self.seconds, self.evaluations
        );
        s
    }

    /// `{"kappa", "kappa_bound", "feasible", "modes": [{"omega_d_open",
    /// "zeta_open", "zeta_desired", "omega_d", "zeta", ..}], "seconds", ..}`.
    pub fn to_json(&self) -> serde_json::Value {
        let num = |x: f64| {
            serde_json::Number::from_f64(x)
                .map(serde_json::Value::Number)
                .unwrap_or(serde_json::Value::Null)
        };
        let mat = |g: &DMatrix<f64>| {
            serde_json::Value::Array(
                (0..g.nrows())
                    .map(|i| {
                        serde_json::Value::Array((0..g.ncols()).map(|j| num(g[(i, j)])).collect())
                    })
                    .collect(),
            )
        };
        let modes: Vec<serde_json::Value> = self
            .modes
            .iter()
            .map(|r| {
                serde_json::json!({
                    "mode": r.mode,
                    "omega_d_open": num(r.omega_d_open),
                    "zeta_open": num(r.zeta_open),
                    "zeta_desired": num(r.zeta_desired),
                    "omega_d": num(r.omega_d),
                    "zeta": num(r.zeta),
                    "omega_n": num(r.omega_n),
                    "mu": num(r.mu),
                    "overdamped": r.overdamped,
                    "volts_per_mm": num(r.volts_per_mm),
                    "predicted_peak_voltage": num(r.predicted_peak_voltage),
                })
            })
            .collect();
        let spill: Vec<serde_json::Value> = self
            .spillover
            .iter()
            .map(|r| {
                serde_json::json!({
                    "mode": r.mode,
                    "design_mode": r.zeta_desired.is_some(),
                    "omega_d_open": num(r.omega_d_open),
                    "zeta_open": num(r.zeta_open),
                    "omega_d": num(r.omega_d),
                    "zeta": num(r.zeta),
                    "max_re": num(r.max_re),
                    "stable": r.stable,
                })
            })
            .collect();
        let starts: Vec<serde_json::Value> = self
            .starts
            .iter()
            .map(|st| {
                serde_json::json!({
                    "index": st.index,
                    "kind": match st.kind { StartKind::Decoupled => "decoupled", StartKind::Random => "random" },
                    "kappa": num(st.kappa),
                    "feasible": st.feasible,
                    "max_violation": num(st.max_violation),
                    "evaluations": st.evaluations,
                    "status": st.status,
                })
            })
            .collect();
        serde_json::json!({
            "kappa": num(self.kappa),
            "kappa_bound": num(self.kappa_bound),
            "feasible": self.feasible,
            "modes": modes,
            "seconds": num(self.seconds),
            "kappa_variant": self.kappa_variant.name(),
            "kappa_bound_mode": self.kappa_bound_mode,
            "kappa_bound_approx": num(self.kappa_bound_approx),
            "kappa_bound_rigorous": num(self.kappa_bound_rigorous),
            "at_bound": self.at_bound,
            "kappa_paper": num(self.kappa_paper),
            "kappa_energy": num(self.kappa_energy),
            "violations": self.violations.iter().map(|v| v.to_string()).collect::<Vec<_>>(),
            "spillover": spill,
            "starts": starts,
            "selected_start": self.selected_start,
            "tie_break_used": self.tie_break_used,
            "secondary": num(self.secondary),
            "seed": self.seed,
            "g1": mat(&self.g1),
            "g2": mat(&self.g2),
        })
    }

    /// The `source` line of the gains file: names the config, seed, starts,
    /// κ and feasibility (deterministic: no run time).
    pub fn source_line(&self) -> String {
        format!(
            "flexlink design: {}, seed {}, {} starts, kappa ({}) = {:.4}, bound {:.4}, {}",
            self.config_label,
            self.seed,
            self.starts.len(),
            self.kappa_variant.name(),
            self.kappa,
            self.kappa_bound,
            if self.feasible {
                "feasible"
            } else {
                "INFEASIBLE"
            }
        )
    }

    /// A gains file (`config::Gains`, readable by `config::parse_toml`).
    pub fn gains_toml(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# Piezo gains of Eq. 10, v_pa = -G1 v_ps - G2 dv_ps/dt: G1 [V/V], G2 [V*s/V]."
        );
        let _ = writeln!(
            s,
            "# Written by `flexlink design` (paper Sec. 3.2); regenerate rather than edit."
        );
        let _ = writeln!(
            s,
            "# mode  omega_d_open  zeta_open  zeta_desired  omega_d  zeta"
        );
        for r in &self.modes {
            let _ = writeln!(
                s,
                "# {:>4}  {:>12.2}  {:>9.3}  {:>12.3}  {:>7.2}  {:.4}",
                r.mode, r.omega_d_open, r.zeta_open, r.zeta_desired, r.omega_d, r.zeta
            );
        }
        let esc = self
            .source_line()
            .replace('\\', "\\\\")
            .replace('"', "\\\"");
        let _ = writeln!(s, "source = \"{esc}\"");
        for (name, g) in [("g1", &self.g1), ("g2", &self.g2)] {
            let _ = writeln!(s, "{name} = [");
            for i in 0..g.nrows() {
                let row: Vec<String> = (0..g.ncols()).map(|j| format!("{:?}", g[(i, j)])).collect();
                let _ = writeln!(s, "  [{}],", row.join(", "));
            }
            let _ = writeln!(s, "]");
        }
        s
    }
}
