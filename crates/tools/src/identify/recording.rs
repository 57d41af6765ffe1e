//! From an identification recording to the estimator's series.
//!
//! The experiment is the run of consecutive cycles whose command carries
//! `mode::IDENTIFY`; its first is the plan's cycle 0. The plan is rebuilt
//! from the recording's own config (its metadata carries the text), and
//! checked against the config the fit is given: the two must agree on
//! `[identify]`, the loop rate and the channel count, or the lines would be
//! read at the wrong bins. The inputs are the commanded torque and plate
//! voltages (exact: what the loop sent, hold feedback included), the
//! outputs the measured θ and v_ps; never the simulator's truth.

use core::fmt;

use super::frf::Layout;
use crate::protocol::mode;
use crate::telemetry::Recording;
use flexlink_model::config::Config;
use flexlink_model::identify::Plan;

use crate::protocol::mode::IDENTIFY;

/// The experiment's series and how it ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    /// Where the measured periods lie and which bins each input excites.
    pub layout: Layout,
    /// τ [N·m], then each v_pa [V], from the plan's cycle 0.
    pub inputs: Vec<Vec<f64>>,
    /// θ [rad], then each v_ps [V].
    pub outputs: Vec<Vec<f64>>,
    /// Input names ("torque", "v_pa[0]", …).
    pub input_names: Vec<String>,
    /// Output names ("theta", "v_ps[0]", …).
    pub output_names: Vec<String>,
    /// Cycles of the plan, and cycles recorded in IDENTIFY.
    pub planned_cycles: u64,
    /// Cycles recorded in IDENTIFY.
    pub recorded_cycles: u64,
    /// The mode after the experiment (e.g. "stopped", "fault"), if any.
    pub next_mode: Option<String>,
}

impl Experiment {
    /// Whether the experiment ran to the end of its plan.
    pub fn complete(&self) -> bool {
        self.recorded_cycles >= self.planned_cycles
    }
}

/// Why a recording gives no experiment.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordingError {
    /// No command with mode IDENTIFY.
    NoExperiment,
    /// The recording's config does not parse.
    RecordedConfig(String),
    /// The recording's config and the given one differ where the plan
    /// depends on them.
    Mismatch(Vec<String>),
    /// The plan could not be rebuilt.
    Plan(String),
    /// A cycle is missing inside the experiment (the recorder dropped it).
    Gap {
        /// The last cycle before the gap.
        after: u64,
        /// The next cycle recorded.
        next: u64,
    },
}

impl fmt::Display for RecordingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoExperiment => write!(
                f,
                "no identification experiment in the recording: expected commands with mode \
                 IDENTIFY (record one with `flexlinkd --identify`)"
            ),
            Self::RecordedConfig(e) => write!(f, "the recording's config: {e}"),
            Self::Mismatch(keys) => write!(
                f,
                "the recording's config and --config differ where the plan depends on them: {}; \
                 expected the config the experiment ran with",
                keys.join(", ")
            ),
            Self::Plan(e) => write!(f, "the identification plan: {e}"),
            Self::Gap { after, next } => write!(
                f,
                "cycles {}..{} are missing inside the experiment (the recorder dropped them): \
                 expected every cycle, the periods are averaged sample by sample",
                after + 1,
                next
            ),
        }
    }
}

impl std::error::Error for RecordingError {}

/// Whether `rec` holds an identification experiment.
pub fn is_identification(rec: &Recording) -> bool {
    rec.records.iter().any(|r| r.command.mode == IDENTIFY)
}

/// The keys where `a` and `b` differ that the plan or its reading depend on.
fn plan_differences(a: &Config, b: &Config) -> Vec<String> {
    let mut out = Vec::new();
    if a.identify != b.identify {
        out.push("[identify]".to_string());
    }
    if a.control.rate_hz != b.control.rate_hz {
        out.push("control.rate_hz".to_string());
    }
    if a.channels() != b.channels() {
        out.push("piezo.stations (the channel count)".to_string());
    }
    out
}

/// The experiment in `rec`, read with the plan of `cfg`.
pub fn experiment(rec: &Recording, cfg: &Config) -> Result<Experiment, RecordingError> {
    if !rec.config_toml.trim().is_empty() {
        let recorded = Config::from_toml(&rec.config_toml)
            .map_err(|e| RecordingError::RecordedConfig(e.to_string()))?;
        let diff = plan_differences(&recorded, cfg);
        if !diff.is_empty() {
            return Err(RecordingError::Mismatch(diff));
        }
    }
    let m = cfg.channels();
    let plan = Plan::new(&cfg.identify, cfg.control.rate_hz, m)
        .map_err(|e| RecordingError::Plan(e.to_string()))?;
    let first = rec
        .records
        .iter()
        .position(|r| r.command.mode == IDENTIFY)
        .ok_or(RecordingError::NoExperiment)?;
    let run: Vec<_> = rec.records[first..]
        .iter()
        .take_while(|r| r.command.mode == IDENTIFY)
        .take(plan.total_cycles() as usize)
        .collect();
    for w in run.windows(2) {
        if w[1].cycle != w[0].cycle + 1 {
            return Err(RecordingError::Gap {
                after: w[0].cycle,
                next: w[1].cycle,
            });
        }
    }
    let next_mode = rec.records.get(first + run.len()).map(|r| {
        mode::names(r.command.mode)
            .map_or("unknown", |n| n.lower)
            .to_string()
    });
    let mut inputs = vec![Vec::with_capacity(run.len()); 1 + m];
    let mut outputs = vec![Vec::with_capacity(run.len()); 1 + m];
    for r in &run {
        inputs[0].push(r.command.torque);
        outputs[0].push(r.measurement.theta);
        for j in 0..m {
            inputs[1 + j].push(r.command.v_pa[j]);
            outputs[1 + j].push(r.measurement.v_ps[j]);
        }
    }
    let layout = Layout {
        period_cycles: plan.period_cycles() as usize,
        first_measured: plan.first_measured_cycle() as usize,
        periods: plan.measured_periods() as usize,
        bins: (0..plan.inputs()).map(|j| plan.bins(j).to_vec()).collect(),
        sample_period: 1.0 / cfg.control.rate_hz,
    };
    Ok(Experiment {
        layout,
        inputs,
        outputs,
        input_names: (0..plan.inputs())
            .map(|j| plan.input_name(j).to_string())
            .collect(),
        output_names: std::iter::once("theta".to_string())
            .chain((0..m).map(|j| format!("v_ps[{j}]")))
            .collect(),
        planned_cycles: plan.total_cycles(),
        recorded_cycles: run.len() as u64,
        next_mode,
    })
}
