//! `flexlink demo`: the paper's impact scenario (Figs. 9 and 10), run twice
//! by two real processes over iceoryx2 — without and with structural
//! control — then compared side by side and written up as a report.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use flexlink_tools::analysis;
use flexlink_tools::metrics::{ImpactMetrics, MetricParams};
use flexlink_tools::report;
use flexlink_tools::telemetry::{Recording, read_recording};

use crate::procs::{Guarded, ensure_siblings, interrupt_flag};
use crate::{Failure, load_config};

/// Options of the demo.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print one JSON object {"without": {...}, "with": {...}} instead of the table.
    #[arg(long)]
    json: bool,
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

/// One run: its label, whether the piezo loop is on, and the file stem.
const RUNS: [(&str, bool, &str); 2] = [
    ("without structural control", false, "without"),
    ("with structural control", true, "with"),
];

pub fn run(a: &DemoArgs) -> Result<(), Failure> {
    let loaded = load_config(a.config.as_ref())?;
    let cfg = &loaded.config;
    let (daemon, plant) = ensure_siblings(!a.no_build)?;
    let stop = interrupt_flag()?;
    let logs = a.out.join("logs");
    std::fs::create_dir_all(&logs)
        .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", logs.display())))?;
    // A plain config file for the children: the one given, or the default
    // written out next to the recordings.
    let config_path = match &a.config {
        Some(p) => p.clone(),
        None => {
            let p = a.out.join("config.toml");
            std::fs::write(&p, flexlink::config::DEFAULT_TOML)
                .and_then(|_| {
                    std::fs::write(
                        a.out.join("gains.toml"),
                        flexlink::config::DEFAULT_GAINS_TOML,
                    )
                })
                .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", p.display())))?;
            p
        }
    };
    let mut recordings: Vec<(String, Recording)> = Vec::new();
    for (label, structural, stem) in RUNS {
        let rec_path = a.out.join(format!("{stem}.mcap"));
        let _ = std::fs::remove_file(&rec_path);
        tracing::info!("run {stem}: {label}");
        run_once(
            a,
            &daemon,
            &plant,
            &config_path,
            stem,
            structural,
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
        recordings.push((label.to_string(), rec));
    }
    let mut runs = Vec::new();
    for (label, rec) in &recordings {
        runs.push(analysis::run_from_recording(rec, label, cfg).map_err(Failure::runtime)?);
    }
    let metrics: Vec<(&str, &ImpactMetrics)> = runs
        .iter()
        .map(|r| (r.label.as_str(), &r.metrics))
        .collect();
    if a.json {
        println!(
            "{}",
            serde_json::json!({"without": runs[0].metrics, "with": runs[1].metrics})
        );
    } else {
        println!("{}", report::format_metrics_table(&metrics));
    }
    if !a.no_report {
        let (modes, design) =
            analysis::model_report(cfg, &loaded.gains).map_err(Failure::runtime)?;
        let recs: Vec<(&str, &Recording)> =
            recordings.iter().map(|(l, r)| (l.as_str(), r)).collect();
        let timing = analysis::timing_summary(&recs);
        let config_text = flexlink::config::read_bounded(&config_path).unwrap_or_default();
        let params = MetricParams::from_config(cfg).map_err(Failure::runtime)?;
        let files = report::write_report(
            &a.out,
            &runs,
            Some(&modes),
            Some(&design),
            &config_text,
            &timing,
            &params,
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
