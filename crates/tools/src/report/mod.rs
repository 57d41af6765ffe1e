//! The run report: the paper's figures (Figs. 3, 9, 10) redrawn from a run,
//! a latency histogram, and `report.md` with the metrics and design tables.
//!
//! The report is what a reviewer reads instead of the recording, so it is
//! built from plain structs ([`ReportRun`], [`ReportModes`],
//! [`DesignSummary`]) that any source can fill: the recorder's MCAP reader,
//! an in-process test run, or a replay. Every figure is written twice, as
//! SVG (for documents) and PNG (for a quick look, or where SVG is not
//! shown), with the text font embedded (see [`font`]) so PNGs render on a
//! machine without system fonts. The numbers in `report.md` come from
//! [`format_metrics_table`], the same function the demo prints with, and the
//! metrics themselves from [`crate::metrics::impact_metrics`].
//!
//! Figures (file stems, each `.svg` and `.png`):
//! * `tip_displacement` — tip displacement y [mm] against time, the
//!   surface dashed, first contact marked (paper Fig. 9);
//! * `contact_force` — measured contact force [N], with f_d and the settle
//!   band (Fig. 10a);
//! * `piezo_voltage` — commanded v_pa of every channel, with the amplifier
//!   limits;
//! * `modes` — open- and closed-loop poles of the design and plant models
//!   on symmetric-log axes (the root-locus view of Fig. 3); only when
//!   [`ReportModes`] are given;
//! * `timing` — histogram of the loop's wake-up latency [µs], log counts.
//!
//! On an identification recording ([`write_frf_figures`]): `frf_<input>`
//! per input, the measured (H1) and the model's response of every output,
//! magnitude and phase, with the coherence.

pub mod font;
mod frf_plot;
mod joint_damping_plot;
mod legend;
mod markdown;
mod modes_plot;
mod plot;
mod raster;
mod scale;
mod time_plots;
mod timing_plot;

use std::fmt;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;

use crate::metrics::{ImpactMetrics, MetricParams, MetricsError, RunTrace};

pub use frf_plot::{FrfModel, write_frf_figures};
pub use joint_damping_plot::write_joint_damping;
pub use markdown::{
    Column, format_case_table, format_design_table, format_ensemble_case_table,
    format_ensemble_table, format_latency_table, format_metrics_table,
};

/// Pixel size of every figure except `piezo_voltage` with more than four
/// channels, which grows in height.
pub const FIGURE_SIZE: (u32, u32) = (1200, 700);

/// One run's recorded columns and its metrics, as the report draws them.
/// All columns have one entry per control sample.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportRun {
    /// Legend label, e.g. "with structural control".
    pub label: String,
    /// Time [s], strictly increasing.
    pub t: Vec<f64>,
    /// Tip displacement y [m], + towards the surface (PlantTruth::tip_y).
    pub tip_y: Vec<f64>,
    /// Surface position in the same coordinate [m]; contact when y > it.
    pub surface_y: f64,
    /// Measured contact force [N], + in compression.
    pub force: Vec<f64>,
    /// Commanded piezo voltages, one column per channel [V]; all zeros (or
    /// no channels) for a run without structural control.
    pub v_pa: Vec<Vec<f64>>,
    /// Loop wake-up latency, one per cycle (or any subset) [ns].
    pub latency_ns: Vec<u64>,
    /// The run's metrics, from [`crate::metrics::impact_metrics`].
    pub metrics: ImpactMetrics,
}

impl ReportRun {
    /// The metrics view of this run's columns (checked like any trace).
    pub fn trace(&self) -> Result<RunTrace<'_>, MetricsError> {
        RunTrace::new(&self.t, &self.force, &self.v_pa)
    }
}

/// Poles of the structural models, each (Re, Im) [rad/s]. Either half of a
/// conjugate pair may be given; the figure shows the upper half-plane.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReportModes {
    /// The design model (N modes), without piezo feedback.
    pub design_open: Vec<(f64, f64)>,
    /// The design model with the synthesised gains (Eq. 19).
    pub design_closed: Vec<(f64, f64)>,
    /// The plant model (more modes), without piezo feedback.
    pub plant_open: Vec<(f64, f64)>,
    /// The plant model with the same gains (spillover check).
    pub plant_closed: Vec<(f64, f64)>,
}

/// One row of the paper's Table 3.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DesignRow {
    /// Open-loop damped frequency ω_d [rad/s].
    pub omega_d_open: f64,
    /// Open-loop damping ratio ζ [-].
    pub zeta_open: f64,
    /// Target damping ratio ζ_des [-].
    pub zeta_desired: f64,
    /// Closed-loop damped frequency ω_d [rad/s].
    pub omega_d: f64,
    /// Closed-loop damping ratio ζ [-].
    pub zeta: f64,
}

/// The gain design in the paper's Table 3 form, with the condition number.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DesignSummary {
    /// One row per design mode, lowest first.
    pub rows: Vec<DesignRow>,
    /// κ = σ_max(Φ̂)/σ_min(Φ̂) of the closed-loop modal matrix [-].
    pub kappa: f64,
    /// The bound κ was checked against, if any [-].
    pub kappa_bound: Option<f64>,
}

/// The two files of one figure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FigureFiles {
    /// File stem, e.g. `contact_force`.
    pub name: &'static str,
    /// The SVG file.
    pub svg: PathBuf,
    /// The PNG file.
    pub png: PathBuf,
    /// PNG size [px] (width, height); the SVG has the same.
    pub size: (u32, u32),
}

/// Everything [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportFiles {
    /// `report.md`.
    pub report_md: PathBuf,
    /// `metrics.json`: `{ "<label>": ImpactMetrics, … }` in run order.
    pub metrics_json: PathBuf,
    /// The figures, in the order of the module docs.
    pub figures: Vec<FigureFiles>,
}

impl ReportFiles {
    /// Every file written.
    pub fn all_paths(&self) -> Vec<&Path> {
        let mut v = vec![self.report_md.as_path(), self.metrics_json.as_path()];
        for f in &self.figures {
            v.push(&f.svg);
            v.push(&f.png);
        }
        v
    }
}

/// Why a report could not be written.
#[derive(Debug)]
pub enum ReportError {
    /// A file or directory could not be written.
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// plotters failed to draw or encode a figure.
    Draw {
        /// The figure's file.
        path: PathBuf,
        /// plotters' message.
        reason: String,
    },
    /// plotters rejected the embedded font.
    Font,
    /// Not 1 or 2 runs.
    RunCount {
        /// Runs given.
        found: usize,
    },
    /// Run labels must differ (they key `metrics.json` and the legends).
    DuplicateLabel {
        /// The repeated label.
        label: String,
    },
    /// A run's columns are inconsistent.
    Run {
        /// The run's label.
        label: String,
        /// What is wrong.
        source: MetricsError,
    },
    /// A pole is not finite.
    Pole {
        /// e.g. `plant_closed[3]`.
        field: String,
        /// The pole (Re, Im) [rad/s].
        found: (f64, f64),
    },
    /// A design-table entry is not finite.
    Design {
        /// e.g. `rows[1].zeta`.
        field: String,
        /// The value given.
        found: f64,
    },
}

impl fmt::Display for ReportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "writing {}: {source}", path.display()),
            Self::Draw { path, reason } => write!(f, "drawing {}: {reason}", path.display()),
            Self::Font => write!(
                f,
                "the embedded font assets/DejaVuSans.ttf was rejected by plotters"
            ),
            Self::RunCount { found } => {
                write!(
                    f,
                    "report runs: expected 1 to {MAX_RUNS} runs, found {found}"
                )
            }
            Self::DuplicateLabel { label } => {
                write!(
                    f,
                    "report runs: expected distinct labels, found \"{label}\" twice"
                )
            }
            Self::Run { label, source } => write!(f, "report run \"{label}\": {source}"),
            Self::Pole { field, found } => write!(
                f,
                "report modes {field}: expected a finite pole, found ({}, {})",
                found.0, found.1
            ),
            Self::Design { field, found } => {
                write!(
                    f,
                    "design table {field}: expected a finite number, found {found}"
                )
            }
        }
    }
}

impl std::error::Error for ReportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            Self::Run { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// A plotters failure inside a figure, before the path is known.
#[derive(Debug)]
pub(crate) struct DrawError(pub String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        Self(e.to_string())
    }
}

/// A figure that can draw itself on any plotters backend.
pub(crate) trait Figure {
    /// File stem.
    const NAME: &'static str;
    /// Pixel size.
    fn size(&self) -> (u32, u32) {
        FIGURE_SIZE
    }
    /// Draws the whole figure on `root`.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError>;
}

fn render<F: Figure>(dir: &Path, fig: &F) -> Result<FigureFiles, ReportError> {
    let size = fig.size();
    let svg = dir.join(format!("{}.svg", F::NAME));
    let png = dir.join(format!("{}.png", F::NAME));
    let fail = |path: &Path, e: DrawError| ReportError::Draw {
        path: path.to_path_buf(),
        reason: e.0,
    };
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        fig.draw(&root).map_err(|e| fail(&svg, e))?;
        root.present().map_err(|e| fail(&svg, e.into()))?;
    }
    {
        let root = raster::PngBackend::new(&png, size).into_drawing_area();
        fig.draw(&root).map_err(|e| fail(&png, e))?;
        root.present().map_err(|e| fail(&png, e.into()))?;
    }
    Ok(FigureFiles {
        name: F::NAME,
        svg,
        png,
        size,
    })
}

fn validate(
    runs: &[ReportRun],
    modes: Option<&ReportModes>,
    design: Option<&DesignSummary>,
) -> Result<(), ReportError> {
    if runs.is_empty() || runs.len() > MAX_RUNS {
        return Err(ReportError::RunCount { found: runs.len() });
    }
    for (i, a) in runs.iter().enumerate() {
        if runs[..i].iter().any(|b| b.label == a.label) {
            return Err(ReportError::DuplicateLabel {
                label: a.label.clone(),
            });
        }
    }
    for r in runs {
        let err = |source| ReportError::Run {
            label: r.label.clone(),
            source,
        };
        r.trace().map_err(err)?;
        crate::metrics::check_column(|| "tip_y".into(), &r.tip_y, r.t.len()).map_err(err)?;
        if !r.surface_y.is_finite() {
            return Err(err(MetricsError::NonFinite {
                column: "surface_y".into(),
                index: 0,
                value: r.surface_y,
            }));
        }
    }
    if let Some(m) = modes {
        for (name, set) in [
            ("design_open", &m.design_open),
            ("design_closed", &m.design_closed),
            ("plant_open", &m.plant_open),
            ("plant_closed", &m.plant_closed),
        ] {
            if let Some(i) = set
                .iter()
                .position(|p| !(p.0.is_finite() && p.1.is_finite()))
            {
                return Err(ReportError::Pole {
                    field: format!("{name}[{i}]"),
                    found: set[i],
                });
            }
        }
    }
    if let Some(d) = design {
        let bad = |field: String, found: f64| ReportError::Design { field, found };
        if !d.kappa.is_finite() {
            return Err(bad("kappa".into(), d.kappa));
        }
        if let Some(b) = d.kappa_bound.filter(|b| !b.is_finite()) {
            return Err(bad("kappa_bound".into(), b));
        }
        for (i, r) in d.rows.iter().enumerate() {
            for (name, v) in [
                ("omega_d_open", r.omega_d_open),
                ("zeta_open", r.zeta_open),
                ("zeta_desired", r.zeta_desired),
                ("omega_d", r.omega_d),
                ("zeta", r.zeta),
            ] {
                if !v.is_finite() {
                    return Err(bad(format!("rows[{i}].{name}"), v));
                }
            }
        }
    }
    Ok(())
}

fn write_file(path: PathBuf, text: &str) -> Result<PathBuf, ReportError> {
    std::fs::write(&path, text).map_err(|source| ReportError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// Writes the report into `out_dir` (created if missing): the figures of
/// the module docs (`modes` only with `modes`), `metrics.json` and
/// `report.md`.
///
/// * `runs`: one to [`MAX_RUNS`] runs, overlaid with a legend (e.g. the
///   demo's without / paper / flexlink); their labels must differ.
/// * `modes`, `design`: the pole sets and the Table 3 summary, if a design
///   was made.
/// * `config_text`: the run's configuration (TOML), quoted verbatim.
/// * `timing_summary`: the loop's timing statistics as text (e.g. the
///   recorder's phase histograms), quoted verbatim.
/// * `params`: f_d, the settle band, the contact thresholds and the voltage
///   limit the metrics were computed with; the figures draw the same.
pub fn write_report(
    out_dir: &Path,
    runs: &[ReportRun],
    modes: Option<&ReportModes>,
    design: Option<&DesignSummary>,
    config_text: &str,
    timing_summary: &str,
    params: &MetricParams,
) -> Result<ReportFiles, ReportError> {
    write_report_with(
        out_dir,
        runs,
        modes,
        design,
        config_text,
        timing_summary,
        params,
        None,
    )
}

/// The most runs one report overlays.
pub const MAX_RUNS: usize = 3;

/// [`write_report`] with an ensemble table ([`format_ensemble_table`])
/// placed in `report.md` before the single-run metrics (the figures then
/// show one member per case).
#[allow(clippy::too_many_arguments)]
pub fn write_report_with(
    out_dir: &Path,
    runs: &[ReportRun],
    modes: Option<&ReportModes>,
    design: Option<&DesignSummary>,
    config_text: &str,
    timing_summary: &str,
    params: &MetricParams,
    ensemble_table: Option<&str>,
) -> Result<ReportFiles, ReportError> {
    validate(runs, modes, design)?;
    if !font::ensure_registered() {
        return Err(ReportError::Font);
    }
    std::fs::create_dir_all(out_dir).map_err(|source| ReportError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;

    let mut figures = vec![
        render(out_dir, &time_plots::TipDisplacement { runs })?,
        render(out_dir, &time_plots::ContactForce { runs, params })?,
        render(out_dir, &time_plots::PiezoVoltage { runs, params })?,
    ];
    if let Some(m) = modes {
        figures.push(render(out_dir, &modes_plot::Modes { modes: m })?);
    }
    figures.push(render(out_dir, &timing_plot::Timing { runs })?);

    let mut json = serde_json::Map::new();
    for r in runs {
        let v = serde_json::to_value(&r.metrics).unwrap_or(serde_json::Value::Null);
        json.insert(r.label.clone(), v);
    }
    let json_text = serde_json::to_string_pretty(&serde_json::Value::Object(json))
        .unwrap_or_else(|_| "{}".into());
    let metrics_json = write_file(out_dir.join("metrics.json"), &(json_text + "\n"))?;

    let md = markdown::report_markdown(&markdown::Inputs {
        runs,
        design,
        config_text,
        timing_summary,
        params,
        figures: &figures,
        ensemble_table,
    });
    let report_md = write_file(out_dir.join("report.md"), &md)?;
    Ok(ReportFiles {
        report_md,
        metrics_json,
        figures,
    })
}

#[cfg(test)]
mod tests;
