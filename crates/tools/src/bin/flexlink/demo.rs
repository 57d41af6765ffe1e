//! `flexlink demo`: the paper's impact scenario (Figs. 9 and 10), run by
//! two real processes over iceoryx2 for three controllers — no structural
//! control, the paper's laws as published, and the flexlink profile — then
//! compared side by side and written up as a report. With `--ensemble N`
//! every case runs N times with the surface spread over ±0.4 mm, and the
//! mean and the worst of each metric are reported: a single run's impact
//! count is chaotic in the scenario's details.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use flexlink::config::{Config, Loaded, Profile};
use flexlink_tools::analysis;
use flexlink_tools::metrics::{EnsembleMetrics, ImpactMetrics, MetricParams};
use flexlink_tools::report::{self, ReportRun};
use flexlink_tools::telemetry::{Recording, read_recording};

use crate::procs::{Guarded, ensure_siblings, interrupt_flag};
use crate::{Failure, load_config};

/// Options of the demo.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print one JSON object {"without": …, "paper": …, "flexlink": …}
    /// instead of the table (with --ensemble each holds mean, worst and
    /// every member).
    #[arg(long)]
    json: bool,
    /// Run each case N times with the surface at N positions spread evenly
    /// over ±0.4 mm around `scenario.surface_y`, and report mean and worst.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=101))]
    ensemble: Option<u32>,
    /// Run only these cases (repeatable): without, paper, flexlink.
    #[arg(long = "case", value_name = "CASE", value_parser = ["without", "paper", "flexlink"])]
    cases: Vec<String>,
    /// Pace both processes by the wall clock instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Where the recordings, logs and the report go.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Do not build the spawned binaries; use the ones next to this one.
    #[arg(long)]
    no_build: bool,
    /// Skip the report (figures); only run and print the metrics.
    #[arg(long)]
    no_report: bool,
    /// An explicit iceoryx2 config file, passed to both children.
    #[arg(long)]
    iceoryx_config: Option<PathBuf>,
}

/// One case of the comparison.
struct Case {
    /// Its label in tables and figures.
    label: &'static str,
    /// Its JSON key and file stem.
    stem: &'static str,
    /// The controller profile.
    profile: Profile,
    /// Whether the structural (damping) laws run.
    structural: bool,
}

/// The three cases: the paper's baseline with and without its piezo loop,
/// and the flexlink profile.
const CASES: [Case; 3] = [
    Case {
        label: "without structural control",
        stem: "without",
        profile: Profile::Paper,
        structural: false,
    },
    Case {
        label: "paper (Eq. 9 + Eq. 10)",
        stem: "paper",
        profile: Profile::Paper,
        structural: true,
    },
    Case {
        label: "flexlink",
        stem: "flexlink",
        profile: Profile::Flexlink,
        structural: true,
    },
];

/// Half the width of the ensemble's surface spread [m].
pub const ENSEMBLE_HALF_WIDTH_M: f64 = 0.4e-3;

/// The surface offsets of an N-member ensemble [m]: evenly over
/// ±[`ENSEMBLE_HALF_WIDTH_M`], or 0 for one member.
pub fn ensemble_offsets(n: u32) -> Vec<f64> {
    if n <= 1 {
        return vec![0.0];
    }
    (0..n)
        .map(|i| {
            -ENSEMBLE_HALF_WIDTH_M + 2.0 * ENSEMBLE_HALF_WIDTH_M * f64::from(i) / f64::from(n - 1)
        })
        .collect()
}

/// Writes the config of `case` with the surface moved by `offset` [m], and
/// its two gains files, into `dir`; returns the config's path.
fn write_case_config(
    dir: &Path,
    loaded: &Loaded,
    case: &Case,
    offset: f64,
) -> Result<PathBuf, Failure> {
    std::fs::create_dir_all(dir)
        .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", dir.display())))?;
    let mut cfg: Config = loaded.config.clone();
    cfg.control.profile = case.profile;
    cfg.scenario.surface_y += offset;
    cfg.control.piezo.gains = "gains.toml".into();
    cfg.control.flexlink.gains = "gains-flexlink.toml".into();
    // The paper's gains are stable on the nominal plant but not on the
    // robustness set (that is the finding): run them as the published
    // baseline, which flexlinkd logs as such.
    if case.profile == Profile::Paper {
        cfg.robustness.enforce = false;
    }
    let write = |name: &str, text: String| -> Result<(), Failure> {
        let p = dir.join(name);
        std::fs::write(&p, text)
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", p.display())))
    };
    write("config.toml", to_toml(&cfg)?)?;
    write("gains.toml", to_toml(&loaded.gains)?)?;
    if let Some(f) = &loaded.flexlink {
        write("gains-flexlink.toml", to_toml(f)?)?;
    } else if case.profile == Profile::Flexlink {
        return Err(Failure::input(
            "the flexlink case needs control.flexlink.gains (write it with `flexlink design`)",
        ));
    }
    Ok(dir.join("config.toml"))
}

fn to_toml<T: serde::Serialize>(v: &T) -> Result<String, Failure> {
    toml::to_string(v).map_err(|e| Failure::runtime(format!("cannot serialise the config: {e}")))
}

pub fn run(a: &DemoArgs) -> Result<(), Failure> {
    let loaded = load_config(a.config.as_ref())?;
    let cfg = &loaded.config;
    let (daemon, plant) = ensure_siblings(!a.no_build)?;
    let stop = interrupt_flag()?;
    let logs = a.out.join("logs");
    std::fs::create_dir_all(&logs)
        .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", logs.display())))?;
    let offsets = ensemble_offsets(a.ensemble.unwrap_or(1));
    // The member shown in the figures: the surface closest to nominal.
    let shown = offsets
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
        .map_or(0, |(i, _)| i);
    let cases: Vec<&Case> = CASES
        .iter()
        .filter(|c| a.cases.is_empty() || a.cases.iter().any(|n| n == c.stem))
        .collect();
    let mut shown_runs: Vec<(String, Recording, ReportRun)> = Vec::new();
    let mut members: Vec<Vec<ImpactMetrics>> = Vec::new();
    for case in &cases {
        let mut ms = Vec::new();
        for (i, &off) in offsets.iter().enumerate() {
            let tag = if offsets.len() > 1 {
                format!("{}-{i}", case.stem)
            } else {
                case.stem.to_string()
            };
            let dir = a.out.join("cases").join(&tag);
            let config_path = write_case_config(&dir, &loaded, case, off)?;
            let rec_path = if i == shown {
                a.out.join(format!("{}.mcap", case.stem))
            } else {
                dir.join("run.mcap")
            };
            let _ = std::fs::remove_file(&rec_path);
            tracing::info!("run {tag}: {} (surface {:+.3} mm)", case.label, off * 1e3);
            run_once(
                a,
                &daemon,
                &plant,
                &config_path,
                &tag,
                case.structural,
                &rec_path,
                &logs,
                cfg.scenario.duration,
                &stop,
            )?;
            let rec = read_recording(&rec_path).map_err(|e| {
                Failure::runtime(format!(
                    "cannot read the recording {}: {e}",
                    rec_path.display()
                ))
            })?;
            let run =
                analysis::run_from_recording(&rec, case.label, cfg).map_err(Failure::runtime)?;
            ms.push(run.metrics.clone());
            if i == shown {
                shown_runs.push((case.label.to_string(), rec, run));
            } else {
                // Only the shown member's recording is kept.
                let _ = std::fs::remove_file(&rec_path);
            }
        }
        members.push(ms);
    }
    let ensembles: Vec<EnsembleMetrics> = members
        .iter()
        .map(|ms| {
            EnsembleMetrics::of(ms, cfg.scenario.duration)
                .ok_or_else(|| Failure::runtime("an ensemble without members"))
        })
        .collect::<Result<_, _>>()?;
    let single: Vec<(&str, &ImpactMetrics)> = shown_runs
        .iter()
        .map(|(l, _, r)| (l.as_str(), &r.metrics))
        .collect();
    let ensemble_table = (offsets.len() > 1).then(|| {
        let pairs: Vec<(&str, &EnsembleMetrics)> = cases
            .iter()
            .zip(&ensembles)
            .map(|(c, e)| (c.label, e))
            .collect();
        report::format_ensemble_table(&pairs)
    });
    if a.json {
        let mut obj = serde_json::Map::new();
        for ((case, e), (_, _, run)) in cases.iter().zip(&ensembles).zip(&shown_runs) {
            let v = if offsets.len() > 1 {
                serde_json::to_value(e)
            } else {
                serde_json::to_value(&run.metrics)
            }
            .map_err(|e| Failure::runtime(e.to_string()))?;
            obj.insert(case.stem.to_string(), v);
        }
        if offsets.len() > 1 {
            obj.insert(
                "ensemble".into(),
                serde_json::json!({
                    "members": offsets.len(),
                    "surface_offsets_m": offsets,
                    "surface_y_m": cfg.scenario.surface_y,
                }),
            );
        }
        println!("{}", serde_json::Value::Object(obj));
    } else if let Some(t) = &ensemble_table {
        println!("{t}");
    } else {
        println!("{}", report::format_metrics_table(&single));
    }
    if !a.no_report {
        let (modes, design) =
            analysis::model_report(cfg, &loaded.gains).map_err(Failure::runtime)?;
        let recs: Vec<(&str, &Recording)> =
            shown_runs.iter().map(|(l, r, _)| (l.as_str(), r)).collect();
        let timing = analysis::timing_summary(&recs);
        let config_text = toml::to_string(cfg).unwrap_or_default();
        let params = MetricParams::from_config(cfg).map_err(Failure::runtime)?;
        let runs: Vec<ReportRun> = shown_runs.into_iter().map(|(_, _, r)| r).collect();
        let files = report::write_report_with(
            &a.out,
            &runs,
            Some(&modes),
            Some(&design),
            &config_text,
            &timing,
            &params,
            ensemble_table.as_deref(),
        )
        .map_err(Failure::runtime)?;
        eprintln!("report written to {}", files.report_md.display());
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn run_once(
    a: &DemoArgs,
    daemon: &Path,
    plant: &Path,
    config: &Path,
    stem: &str,
    structural: bool,
    record: &Path,
    logs: &Path,
    duration: f64,
    stop: &AtomicBool,
) -> Result<(), Failure> {
    let prefix = format!("flexlink-demo-{}-{stem}", std::process::id());
    let pacing = if a.realtime {
        "--realtime"
    } else {
        "--lockstep"
    };
    let mut p = Command::new(plant);
    p.arg("--config")
        .arg(config)
        .arg("--prefix")
        .arg(&prefix)
        .arg(pacing);
    let mut d = Command::new(daemon);
    d.arg("--config")
        .arg(config)
        .arg("--prefix")
        .arg(&prefix)
        .arg("--duration")
        .arg(format!("{duration}"));
    d.arg("--record").arg(record);
    if !a.realtime {
        d.arg("--lockstep");
    }
    if !structural {
        d.arg("--no-structural");
    }
    if let Some(ic) = &a.iceoryx_config {
        p.arg("--iceoryx-config").arg(ic);
        d.arg("--iceoryx-config").arg(ic);
    }
    let mut plant_child = Guarded::spawn(
        "flexlink-plant",
        p,
        Some(&logs.join(format!("{stem}-plant.log"))),
    )?;
    let mut daemon_child = Guarded::spawn(
        "flexlinkd",
        d,
        Some(&logs.join(format!("{stem}-flexlinkd.log"))),
    )?;
    // Generous: a lockstep run takes seconds; the bound only catches a hang.
    let status = daemon_child.wait(stop, Duration::from_secs(600 + 10 * duration as u64))?;
    plant_child.terminate(Duration::from_secs(5));
    if !status.success() {
        let log = logs.join(format!("{stem}-flexlinkd.log"));
        let tail = std::fs::read_to_string(&log).unwrap_or_default();
        let tail: Vec<&str> = tail.lines().rev().take(12).collect();
        return Err(Failure::runtime(format!(
            "flexlinkd ({stem}) failed with {status}; last lines of {}:\n{}",
            log.display(),
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_labels_are_the_report_s() {
        for c in &CASES {
            assert_eq!(
                c.label,
                analysis::run_label(c.profile.name(), c.structural),
                "{}",
                c.stem
            );
        }
    }

    #[test]
    fn ensemble_offsets_span_the_band_evenly() {
        assert_eq!(ensemble_offsets(1), vec![0.0]);
        let o = ensemble_offsets(5);
        assert_eq!(o.len(), 5);
        assert!((o[0] + 0.4e-3).abs() < 1e-15 && (o[4] - 0.4e-3).abs() < 1e-15);
        assert!(o[2].abs() < 1e-15);
    }
}
