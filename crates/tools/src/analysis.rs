//! From a recording to metrics and report inputs.
//!
//! The demo, `flexlink report` and the tests all turn a cycle recording into
//! the same [`ReportRun`] through [`run_from_recording`], and its metrics come
//! from the one [`impact_metrics`] function, so the numbers the demo prints
//! are the numbers the report shows.

use crate::metrics::{ImpactMetrics, MetricParams, MetricsError, RunTrace, impact_metrics};
use crate::protocol::{MAX_CHANNELS, plant_status};
use crate::report::{DesignRow, DesignSummary, ReportModes, ReportRun};
use crate::telemetry::Recording;
use flexlink_model::config::{Config, Gains};
use flexlink_model::model::{ModelError, StructuralModel, modal};

/// The label of a run in tables and figures, from its controller profile
/// ("paper" or "flexlink") and whether its structural laws ran: the demo's
/// three cases and `flexlink report` use the same words.
pub fn run_label(profile: &str, structural: bool) -> &'static str {
    match (profile, structural) {
        (_, false) => "without structural control",
        ("flexlink", true) => "flexlink",
        _ => "paper (Eq. 9 + Eq. 10)",
    }
}

/// Why a recording could not be analysed.
#[derive(Debug, Clone, PartialEq)]
pub enum AnalysisError {
    /// The recording holds no cycle with a measurement.
    NoMeasurements,
    /// The recorded configuration did not parse.
    Config(String),
    /// The metrics refused the trace.
    Metrics(MetricsError),
    /// The model could not be built.
    Model(ModelError),
    /// The modal analysis failed.
    Modal(modal::ModalError),
    /// The design evaluation failed.
    Design(String),
}

impl std::fmt::Display for AnalysisError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NoMeasurements => write!(
                f,
                "recording holds no cycle with a measurement: expected a run that saw the plant"
            ),
            Self::Config(e) => write!(f, "recorded configuration: {e}"),
            Self::Metrics(e) => write!(f, "metrics: {e}"),
            Self::Model(e) => write!(f, "model: {e}"),
            Self::Modal(e) => write!(f, "modal analysis: {e}"),
            Self::Design(e) => write!(f, "design evaluation: {e}"),
        }
    }
}

impl std::error::Error for AnalysisError {}

/// The configuration and gains a recording was made with.
pub fn recorded_config(rec: &Recording) -> Result<(Config, Gains), AnalysisError> {
    let cfg: Config = flexlink_model::config::parse_toml(&rec.config_toml)
        .map_err(|e| AnalysisError::Config(e.to_string()))?;
    let gains: Gains = flexlink_model::config::parse_toml(&rec.gains_toml)
        .map_err(|e| AnalysisError::Config(e.to_string()))?;
    Ok((cfg, gains))
}

/// The columns of a run: every cycle that used a new measurement, in time
/// order. Time is the plant's time stamp in lockstep and the controller's
/// deadline in real time, from 0 at the first measurement [s].
pub fn run_from_recording(
    rec: &Recording,
    label: &str,
    cfg: &Config,
) -> Result<ReportRun, AnalysisError> {
    let lockstep = rec.metadata.get("pacing").is_some_and(|p| p == "lockstep");
    let m = cfg.channels().min(MAX_CHANNELS);
    let mut t = Vec::with_capacity(rec.records.len());
    let mut tip_y = Vec::with_capacity(rec.records.len());
    let mut force = Vec::with_capacity(rec.records.len());
    let mut v_pa: Vec<Vec<f64>> = vec![Vec::with_capacity(rec.records.len()); m];
    let mut energy = Vec::with_capacity(rec.records.len());
    let mut contact_force = Vec::with_capacity(rec.records.len());
    let mut latency_ns = Vec::with_capacity(rec.records.len());
    let mut truth = true;
    // The plant's onset count at the first and the last sample used.
    let mut onsets: Option<(u32, u32)> = None;
    let mut t0: Option<u64> = None;
    let mut last_seq = 0;
    for r in &rec.records {
        let meas = &r.measurement;
        if meas.seq == 0 || (lockstep && meas.seq == last_seq) {
            continue;
        }
        let stamp = if lockstep { meas.stamp_ns } else { r.time_ns };
        let origin = *t0.get_or_insert(stamp);
        let time = stamp.saturating_sub(origin) as f64 * 1e-9;
        if t.last().is_some_and(|&p| time <= p) {
            continue;
        }
        last_seq = meas.seq;
        t.push(time);
        force.push(meas.force);
        truth &= meas.status & plant_status::TRUTH_VALID != 0;
        tip_y.push(meas.truth.tip_y);
        energy.push(meas.truth.piezo_energy_removed);
        contact_force.push(meas.truth.contact_force);
        let now = meas.truth.contact_onsets;
        onsets = Some(onsets.map_or((now, now), |(first, _)| (first, now)));
        for (ch, col) in v_pa.iter_mut().enumerate() {
            col.push(r.command.v_pa[ch]);
        }
        if !lockstep {
            latency_ns.push(r.timing.wake_latency_ns);
        }
    }
    if t.is_empty() {
        return Err(AnalysisError::NoMeasurements);
    }
    let params = MetricParams::from_config(cfg).map_err(AnalysisError::Metrics)?;
    let metrics = {
        let mut trace = RunTrace::new(&t, &force, &v_pa).map_err(AnalysisError::Metrics)?;
        if truth {
            let (first, last) = onsets.unwrap_or_default();
            trace = trace
                .with_piezo_energy(&energy)
                .map_err(AnalysisError::Metrics)?
                .with_truth_onsets(last.saturating_sub(first), &contact_force)
                .map_err(AnalysisError::Metrics)?;
        }
        impact_metrics(&trace, &params)
    };
    Ok(ReportRun {
        label: label.to_string(),
        t,
        tip_y,
        surface_y: cfg.scenario.surface_y,
        force,
        v_pa,
        latency_ns,
        metrics,
    })
}

/// The metrics of a recording (what the demo prints).
pub fn metrics_of(rec: &Recording, cfg: &Config) -> Result<ImpactMetrics, AnalysisError> {
    Ok(run_from_recording(rec, "run", cfg)?.metrics)
}

fn poles(s: &modal::Spectrum) -> Vec<(f64, f64)> {
    s.modes
        .iter()
        .map(|m| (m.pole.lambda.re, m.pole.lambda.im))
        .chain(s.real.iter().map(|p| (p.lambda.re, 0.0)))
        .collect()
}

/// Open- and closed-loop poles of the design and plant models (Eq. 12 with
/// the gains), and the design table, for the report.
pub fn model_report(
    cfg: &Config,
    gains: &Gains,
) -> Result<(ReportModes, DesignSummary), AnalysisError> {
    let design = StructuralModel::design(cfg).map_err(AnalysisError::Model)?;
    let plant = StructuralModel::plant(cfg).map_err(AnalysisError::Model)?;
    let (g1, g2) = (gains.g1.matrix(), gains.g2.matrix());
    let d_open = modal::open_loop(&design).map_err(AnalysisError::Modal)?;
    let d_closed = modal::closed_loop(&design, g1, g2).map_err(AnalysisError::Modal)?;
    let p_open = modal::open_loop(&plant).map_err(AnalysisError::Modal)?;
    let p_closed = modal::closed_loop(&plant, g1, g2).map_err(AnalysisError::Modal)?;
    let modes = ReportModes {
        design_open: poles(&d_open),
        design_closed: poles(&d_closed),
        plant_open: poles(&p_open),
        plant_closed: poles(&p_closed),
    };
    // The design table as `flexlink design` computes it: closed-loop
    // modes matched to open-loop ones by shape, κ of Eq. 19 and its bound.
    let problem = crate::design::objective::Problem::new(&design)
        .map_err(|e| AnalysisError::Design(e.to_string()))?;
    let mut ws = crate::design::objective::Workspace::new(&problem);
    ws.evaluate_gains(&problem, g1, g2, crate::design::KappaVariant::Paper)
        .map_err(|e| AnalysisError::Design(e.to_string()))?;
    let rows = d_open
        .modes
        .iter()
        .zip(&ws.eval.modes)
        .enumerate()
        .map(|(i, (o, c))| DesignRow {
            omega_d_open: o.omega_d,
            zeta_open: o.zeta,
            zeta_desired: cfg.design.zeta_desired.get(i).copied().unwrap_or(0.0),
            omega_d: c.omega_d,
            zeta: c.zeta,
        })
        .collect();
    let summary = (ws.eval.kappa, ws.eval.bound);
    Ok((
        modes,
        DesignSummary {
            rows,
            kappa: summary.0,
            kappa_bound: Some(summary.1),
        },
    ))
}

/// A plain-text timing summary of runs (phase times from the records).
pub fn timing_summary(recs: &[(&str, &Recording)]) -> String {
    let mut out = String::new();
    for (label, rec) in recs {
        let lockstep = rec.metadata.get("pacing").is_some_and(|p| p == "lockstep");
        let pick = |f: &dyn Fn(&crate::telemetry::CycleRecord) -> u64| {
            let mut v: Vec<u64> = rec.records.iter().map(f).collect();
            v.sort_unstable();
            let q = |p: f64| {
                v.get(((v.len().max(1) - 1) as f64 * p).round() as usize)
                    .copied()
                    .unwrap_or(0)
            };
            format!(
                "p50 {:>7.2} µs  p99 {:>7.2} µs  max {:>8.2} µs",
                q(0.5) as f64 / 1e3,
                q(0.99) as f64 / 1e3,
                q(1.0) as f64 / 1e3
            )
        };
        out.push_str(&format!(
            "{label} ({} cycles, {}):\n",
            rec.records.len(),
            if lockstep { "lockstep" } else { "real time" }
        ));
        if !lockstep {
            out.push_str(&format!(
                "  wake-up latency  {}\n",
                pick(&|r| r.timing.wake_latency_ns)
            ));
        }
        out.push_str(&format!(
            "  read             {}\n",
            pick(&|r| r.timing.read_ns)
        ));
        out.push_str(&format!(
            "  compute          {}\n",
            pick(&|r| r.timing.compute_ns)
        ));
        out.push_str(&format!(
            "  write            {}\n",
            pick(&|r| r.timing.write_ns)
        ));
        if let Some(d) = rec.dropped {
            out.push_str(&format!("  records dropped  {d}\n"));
        }
    }
    out
}
