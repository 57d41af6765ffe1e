//! `flexlink demo`: the paper's impact scenario (Figs. 9 and 10), run by
//! two real processes over iceoryx2 for three controllers — no structural
//! control, the paper's laws as published, and the flexlink profile — then
//! compared side by side and written up as a report. With `--ensemble N`
//! every case runs N times with the surface spread over ±0.4 mm, and the
//! mean and the worst of each metric are reported: a single run's impact
//! count is chaotic in the scenario's details.
//!
//! **Every case that can run, runs.** `flexlinkd` checks its controller
//! against the configured plant at start-up and refuses gains that are
//! unstable on it (exit code 2): on `plant.modes = 12`, for one, the
//! `paper` gains. Such a case is *refused*: the table shows "refused" in
//! its column and the reason under it, `--json` gives `{"refused": "…"}`
//! for it, the other cases run as usual, and the demo exits with
//! [`EXIT_REFUSED`] so that a script sees that not every case ran. The
//! start-up check does not depend on the surface position, so an ensemble
//! case is refused as a whole (at its first member).
//!
//! **A plant that differs from the model.** `--plant-config FILE` runs the
//! simulator on another configuration than the controller's: a lab's link
//! is never exactly the model its gains were designed on (damping, EI, tip
//! mass, contact stiffness, sensors). It applies to every case and every
//! ensemble member (the surface offsets move the plant's surface); the
//! plant and the controller must agree on the control rate and the piezo
//! channel count, which are wiring, not physics.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use flexlink_model::config::{Config, Loaded, Profile};
use flexlink_tools::analysis;
use flexlink_tools::metrics::{EnsembleMetrics, ImpactMetrics, MetricParams};
use flexlink_tools::report::{self, Column, ReportRun};
use flexlink_tools::telemetry::{Recording, read_recording};

use crate::procs::{Guarded, ensure_siblings, interrupt_flag};
use crate::{Failure, load_config};

/// The demo's exit code when at least one case was refused at start-up
/// (the others ran, and the table or JSON on stdout shows every case).
pub const EXIT_REFUSED: u8 = 4;

/// Options of the demo.
#[derive(clap::Args)]
#[command(
    after_help = "Exit codes: 0 every case ran; 4 at least one case was refused at \
start-up (flexlinkd refused its controller on this plant; the table or JSON shows it as refused, \
with the reason, and every other case ran); 2 bad input (a config, an argument); 1 a run failed; \
130 interrupted."
)]
pub struct DemoArgs {
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run the plant simulator on this configuration instead of the
    /// controller's (--config): a plant that differs from the model. Its
    /// control.rate_hz and piezo channels must match the controller's.
    #[arg(long, value_name = "FILE")]
    plant_config: Option<PathBuf>,
    /// Print one JSON object {"without": …, "paper": …, "flexlink": …}
    /// instead of the table (with --ensemble each holds mean, worst and
    /// every member; a refused case is {"refused": "<reason>"}).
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

/// Why `case` cannot start with `loaded`, before anything is spawned.
fn refusal_before_start(loaded: &Loaded, case: &Case) -> Option<String> {
    (case.profile == Profile::Flexlink && loaded.flexlink.is_none()).then(|| {
        "the flexlink case needs control.flexlink.gains (write it with `flexlink design`)"
            .to_string()
    })
}

/// The config files of one run.
struct CaseFiles {
    /// The controller's.
    controller: PathBuf,
    /// The plant's: the controller's, or the `--plant-config` one.
    plant: PathBuf,
}

/// Writes the config of `case` with the surface moved by `offset` [m], and
/// its two gains files, into `dir`; with a plant config, also that one
/// with its own surface moved by `offset`.
fn write_case_config(
    dir: &Path,
    loaded: &Loaded,
    plant: Option<&Config>,
    case: &Case,
    offset: f64,
) -> Result<CaseFiles, Failure> {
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
    let write = |name: &str, text: String| -> Result<PathBuf, Failure> {
        let p = dir.join(name);
        std::fs::write(&p, text)
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", p.display())))?;
        Ok(p)
    };
    let controller = write("config.toml", to_toml(&cfg)?)?;
    write("gains.toml", to_toml(&loaded.gains)?)?;
    if let Some(f) = &loaded.flexlink {
        write("gains-flexlink.toml", to_toml(f)?)?;
    }
    let plant = match plant {
        None => controller.clone(),
        Some(p) => {
            let mut p = p.clone();
            p.scenario.surface_y += offset;
            write("plant.toml", to_toml(&p)?)?
        }
    };
    Ok(CaseFiles { controller, plant })
}

fn to_toml<T: serde::Serialize>(v: &T) -> Result<String, Failure> {
    toml::to_string(v).map_err(|e| Failure::runtime(format!("cannot serialise the config: {e}")))
}

/// Loads `--plant-config` and checks that the plant can be wired to the
/// controller: the same control rate and piezo channel count.
fn load_plant_config(path: &Path, controller: &Config) -> Result<Config, Failure> {
    let p = Config::from_file(path).map_err(|e| {
        Failure::input(format!(
            "invalid plant configuration (--plant-config {}):\n{e}",
            path.display()
        ))
    })?;
    if p.control.rate_hz != controller.control.rate_hz {
        return Err(Failure::input(format!(
            "--plant-config {}: control.rate_hz = {} Hz, the controller's is {} Hz: expected the \
             same rate (the plant is sampled at the controller's period)",
            path.display(),
            p.control.rate_hz,
            controller.control.rate_hz
        )));
    }
    if p.channels() != controller.channels() {
        return Err(Failure::input(format!(
            "--plant-config {}: piezo.stations gives {} piezo channels, the controller's config {}: \
             expected the same count (the amplifiers and sensors the controller is wired to)",
            path.display(),
            p.channels(),
            controller.channels()
        )));
    }
    Ok(p)
}

/// What became of one case.
enum CaseResult {
    /// It ran: the summary of its members, and the shown member's
    /// recording and report run.
    Ran {
        ensemble: Box<EnsembleMetrics>,
        shown: Box<(Recording, ReportRun)>,
    },
    /// Its controller was refused at start-up; why.
    Refused(String),
}

pub fn run(a: &DemoArgs) -> Result<(), Failure> {
    let loaded = load_config(a.config.as_ref())?;
    let cfg = &loaded.config;
    let plant_cfg = a
        .plant_config
        .as_deref()
        .map(|p| load_plant_config(p, cfg))
        .transpose()?;
    // The plant's nominal surface (the controller does not use it).
    let surface_y = plant_cfg.as_ref().unwrap_or(cfg).scenario.surface_y;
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
    let bins = Binaries {
        daemon: &daemon,
        plant: &plant,
    };
    let mut results: Vec<CaseResult> = Vec::new();
    for case in &cases {
        if let Some(why) = refusal_before_start(&loaded, case) {
            tracing::warn!("{}: refused: {why}", case.label);
            results.push(CaseResult::Refused(why));
            continue;
        }
        let mut ms = Vec::new();
        let mut shown_run = None;
        let mut refused = None;
        for (i, &off) in offsets.iter().enumerate() {
            let tag = if offsets.len() > 1 {
                format!("{}-{i}", case.stem)
            } else {
                case.stem.to_string()
            };
            let dir = a.out.join("cases").join(&tag);
            let files = write_case_config(&dir, &loaded, plant_cfg.as_ref(), case, off)?;
            let rec_path = if i == shown {
                a.out.join(format!("{}.mcap", case.stem))
            } else {
                dir.join("run.mcap")
            };
            let _ = std::fs::remove_file(&rec_path);
            tracing::info!("run {tag}: {} (surface {:+.3} mm)", case.label, off * 1e3);
            let run = Run {
                files: &files,
                tag: &tag,
                structural: case.structural,
                record: &rec_path,
                duration: cfg.scenario.duration,
            };
            if let Outcome::Refused(why) = run_once(a, &bins, &run, &logs, &stop)? {
                tracing::warn!("{}: refused at start-up: {why}", case.label);
                refused = Some(why);
                break;
            }
            let rec = read_recording(&rec_path).map_err(|e| {
                Failure::runtime(format!(
                    "cannot read the recording {}: {e}",
                    rec_path.display()
                ))
            })?;
            let mut run =
                analysis::run_from_recording(&rec, case.label, cfg).map_err(Failure::runtime)?;
            run.surface_y = surface_y + off;
            ms.push(run.metrics.clone());
            if i == shown {
                shown_run = Some(Box::new((rec, run)));
            } else {
                // Only the shown member's recording is kept.
                let _ = std::fs::remove_file(&rec_path);
            }
        }
        results.push(match (refused, shown_run) {
            (Some(why), _) => CaseResult::Refused(why),
            (None, Some(shown)) => CaseResult::Ran {
                ensemble: Box::new(
                    EnsembleMetrics::of(&ms, cfg.scenario.duration)
                        .ok_or_else(|| Failure::runtime("an ensemble without members"))?,
                ),
                shown,
            },
            (None, None) => return Err(Failure::runtime("an ensemble without its shown member")),
        });
    }
    let single: Vec<(&str, Column<'_, ImpactMetrics>)> = cases
        .iter()
        .zip(&results)
        .map(|(c, r)| (c.label, column(r)))
        .collect();
    let ensemble_table = (offsets.len() > 1).then(|| {
        let cols: Vec<(&str, Column<'_, EnsembleMetrics>)> = cases
            .iter()
            .zip(&results)
            .map(|(c, r)| match r {
                CaseResult::Ran { ensemble, .. } => (c.label, Column::Ran(&**ensemble)),
                CaseResult::Refused(why) => (c.label, Column::Refused(why.as_str())),
            })
            .collect();
        report::format_ensemble_case_table(&cols)
    });
    if a.json {
        let mut obj = serde_json::Map::new();
        for (case, r) in cases.iter().zip(&results) {
            let v = match r {
                CaseResult::Refused(why) => serde_json::json!({ "refused": why }),
                CaseResult::Ran { ensemble, .. } if offsets.len() > 1 => {
                    serde_json::to_value(ensemble).map_err(|e| Failure::runtime(e.to_string()))?
                }
                CaseResult::Ran { shown, .. } => serde_json::to_value(&shown.1.metrics)
                    .map_err(|e| Failure::runtime(e.to_string()))?,
            };
            obj.insert(case.stem.to_string(), v);
        }
        if offsets.len() > 1 {
            obj.insert(
                "ensemble".into(),
                serde_json::json!({
                    "members": offsets.len(),
                    "surface_offsets_m": offsets,
                    "surface_y_m": surface_y,
                }),
            );
        }
        if let Some(p) = &a.plant_config {
            obj.insert(
                "plant_config".into(),
                serde_json::Value::String(p.display().to_string()),
            );
        }
        println!("{}", serde_json::Value::Object(obj));
    } else if let Some(t) = &ensemble_table {
        println!("{t}");
    } else {
        println!("{}", report::format_case_table(&single));
    }
    let refused: Vec<(&str, &str)> = cases
        .iter()
        .zip(&results)
        .filter_map(|(c, r)| match r {
            CaseResult::Refused(why) => Some((c.label, why.as_str())),
            CaseResult::Ran { .. } => None,
        })
        .collect();
    let shown_runs: Vec<(&str, &Recording, &ReportRun)> = cases
        .iter()
        .zip(&results)
        .filter_map(|(c, r)| match r {
            CaseResult::Ran { shown, .. } => Some((c.label, &shown.0, &shown.1)),
            CaseResult::Refused(_) => None,
        })
        .collect();
    if !a.no_report && shown_runs.is_empty() {
        eprintln!("no case ran: no report written");
    } else if !a.no_report {
        let (modes, design) =
            analysis::model_report(cfg, &loaded.gains).map_err(Failure::runtime)?;
        let recs: Vec<(&str, &Recording)> = shown_runs.iter().map(|(l, r, _)| (*l, *r)).collect();
        let timing = analysis::timing_summary(&recs);
        let mut config_text = toml::to_string(cfg).unwrap_or_default();
        if let Some(p) = &plant_cfg {
            config_text += "\n# The plant's configuration (--plant-config):\n";
            config_text += &toml::to_string(p).unwrap_or_default();
        }
        let params = MetricParams::from_config(cfg).map_err(Failure::runtime)?;
        let runs: Vec<ReportRun> = shown_runs.iter().map(|(_, _, r)| (*r).clone()).collect();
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
        if !refused.is_empty() {
            append_refusals(&files.report_md, &refused)?;
        }
        eprintln!("report written to {}", files.report_md.display());
    }
    if refused.is_empty() {
        return Ok(());
    }
    Err(Failure {
        code: EXIT_REFUSED,
        message: format!(
            "{} of {} cases refused at start-up ({}); the others ran",
            refused.len(),
            cases.len(),
            refused
                .iter()
                .map(|(l, _)| *l)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    })
}

/// A case's column in the single-run table.
fn column(r: &CaseResult) -> Column<'_, ImpactMetrics> {
    match r {
        CaseResult::Ran { shown, .. } => Column::Ran(&shown.1.metrics),
        CaseResult::Refused(why) => Column::Refused(why.as_str()),
    }
}

/// Appends the refused cases and their reasons to `report.md`.
fn append_refusals(report_md: &Path, refused: &[(&str, &str)]) -> Result<(), Failure> {
    use std::io::Write as _;
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(report_md)
        .map_err(|e| Failure::runtime(format!("cannot open {}: {e}", report_md.display())))?;
    let mut text = String::from(
        "\n## Refused cases\n\nflexlinkd refused these controllers at start-up on this plant; \
         they are not in the tables and figures above.\n\n",
    );
    for (label, why) in refused {
        text += &format!("- {label}: {why}\n");
    }
    f.write_all(text.as_bytes())
        .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", report_md.display())))
}

/// The two binaries a run spawns.
struct Binaries<'a> {
    daemon: &'a Path,
    plant: &'a Path,
}

/// One run of one case member.
struct Run<'a> {
    files: &'a CaseFiles,
    tag: &'a str,
    structural: bool,
    record: &'a Path,
    duration: f64,
}

/// How a run ended (a failure of the run itself is an `Err`).
enum Outcome {
    /// flexlinkd ran the scenario and exited 0.
    Ran,
    /// flexlinkd refused to start (exit code 2), with its message.
    Refused(String),
}

/// flexlinkd's exit code for a refusal at start-up (a bad config, or gains
/// that are unstable on the configured plant).
const DAEMON_REFUSED: i32 = 2;

/// The reason flexlinkd gave in its log: its "flexlinkd: error: " line and
/// any lines after it, on one line; else the last line of the log.
fn refusal_reason(log: &str) -> String {
    const MARK: &str = "flexlinkd: error: ";
    match log.find(MARK) {
        Some(i) => log[i + MARK.len()..]
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(" "),
        None => log
            .lines()
            .rev()
            .map(str::trim)
            .find(|l| !l.is_empty())
            .unwrap_or("flexlinkd exited with code 2 and logged nothing")
            .to_string(),
    }
}

/// The last `n` lines of a log file, for an error message.
fn log_tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let tail: Vec<&str> = text.lines().rev().take(n).collect();
    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
}

fn run_once(
    a: &DemoArgs,
    bins: &Binaries<'_>,
    run: &Run<'_>,
    logs: &Path,
    stop: &AtomicBool,
) -> Result<Outcome, Failure> {
    let stem = run.tag;
    let prefix = format!("flexlink-demo-{}-{stem}", std::process::id());
    let pacing = if a.realtime {
        "--realtime"
    } else {
        "--lockstep"
    };
    let mut p = Command::new(bins.plant);
    p.arg("--config")
        .arg(&run.files.plant)
        .arg("--prefix")
        .arg(&prefix)
        .arg(pacing);
    let mut d = Command::new(bins.daemon);
    d.arg("--config")
        .arg(&run.files.controller)
        .arg("--prefix")
        .arg(&prefix)
        .arg("--duration")
        .arg(format!("{}", run.duration));
    d.arg("--record").arg(run.record);
    if !a.realtime {
        d.arg("--lockstep");
    }
    if !run.structural {
        d.arg("--no-structural");
    }
    if let Some(ic) = &a.iceoryx_config {
        p.arg("--iceoryx-config").arg(ic);
        d.arg("--iceoryx-config").arg(ic);
    }
    let plant_log = logs.join(format!("{stem}-plant.log"));
    let daemon_log = logs.join(format!("{stem}-flexlinkd.log"));
    let mut plant_child = Guarded::spawn("flexlink-plant", p, Some(&plant_log))?;
    let mut daemon_child = Guarded::spawn("flexlinkd", d, Some(&daemon_log))?;
    // Generous: a lockstep run takes seconds; the bound only catches a hang.
    let timeout = Duration::from_secs(600 + 10 * run.duration as u64);
    let status = wait_for_daemon(&mut daemon_child, &mut plant_child, stop, timeout).map_err(
        |e| match e {
            Waited::Failed(f) => f,
            Waited::PlantExited(s) => Failure::runtime(format!(
                "flexlink-plant ({stem}) exited with {s} before flexlinkd finished; last lines of {}:\n{}",
                plant_log.display(),
                log_tail(&plant_log, 12)
            )),
        },
    )?;
    plant_child.terminate(Duration::from_secs(5));
    if status.code() == Some(DAEMON_REFUSED) {
        let log = std::fs::read_to_string(&daemon_log).unwrap_or_default();
        return Ok(Outcome::Refused(refusal_reason(&log)));
    }
    if !status.success() {
        return Err(Failure::runtime(format!(
            "flexlinkd ({stem}) failed with {status}; last lines of {}:\n{}",
            daemon_log.display(),
            log_tail(&daemon_log, 12)
        )));
    }
    Ok(Outcome::Ran)
}

/// Why [`wait_for_daemon`] returned without flexlinkd's status.
enum Waited {
    /// Interrupted, timed out, or the child could not be polled.
    Failed(Failure),
    /// The plant exited first, with this status.
    PlantExited(ExitStatus),
}

/// Waits for flexlinkd to exit, polling `stop` and the plant: a plant that
/// exits first (a refused plant config, a crash) ends the wait at once
/// instead of leaving flexlinkd waiting for its measurements.
fn wait_for_daemon(
    daemon: &mut Guarded,
    plant: &mut Guarded,
    stop: &AtomicBool,
    timeout: Duration,
) -> Result<ExitStatus, Waited> {
    let start = Instant::now();
    loop {
        if let Some(s) = daemon.poll().map_err(Waited::Failed)? {
            return Ok(s);
        }
        if let Some(s) = plant.poll().map_err(Waited::Failed)? {
            // flexlinkd may have finished in the same instant.
            std::thread::sleep(Duration::from_millis(50));
            if let Some(d) = daemon.poll().map_err(Waited::Failed)? {
                return Ok(d);
            }
            return Err(Waited::PlantExited(s));
        }
        if stop.load(Ordering::Relaxed) {
            return Err(Waited::Failed(Failure {
                code: 130,
                message: "interrupted".into(),
            }));
        }
        if start.elapsed() > timeout {
            return Err(Waited::Failed(Failure::runtime(format!(
                "flexlinkd did not finish within {timeout:?}"
            ))));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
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
    fn the_refusal_reason_is_flexlinkd_s_error_message() {
        let log = "\u{1b}[2m2026\u{1b}[0m INFO starting\n\
                   flexlinkd: error: control.profile = \"paper\": the gains are unstable on the \
                   configured plant (12 modes); refused\n  (run `flexlink design`)\n";
        assert_eq!(
            refusal_reason(log),
            "control.profile = \"paper\": the gains are unstable on the configured plant \
             (12 modes); refused (run `flexlink design`)"
        );
        assert_eq!(refusal_reason("a\nlast words\n\n"), "last words");
        assert!(refusal_reason("").contains("logged nothing"));
    }

    #[test]
    fn a_plant_config_must_match_the_controller_s_rate_and_channels() {
        let dir = tempfile::tempdir().unwrap();
        let controller = Config::embedded_default().unwrap();
        let write = |name: &str, edit: &dyn Fn(&mut Config)| {
            let mut c = controller.clone();
            edit(&mut c);
            let p = dir.path().join(name);
            std::fs::write(&p, toml::to_string(&c).unwrap()).unwrap();
            p
        };
        let ok = write("ok.toml", &|c| {
            c.model.modal_damping = c.model.modal_damping.scaled(0.5)
        });
        let p = load_plant_config(&ok, &controller).ok().unwrap();
        assert_eq!(
            p.model.modal_damping,
            controller.model.modal_damping.scaled(0.5)
        );
        let rate = write("rate.toml", &|c| c.control.rate_hz = 5000.0);
        let e = load_plant_config(&rate, &controller).err().unwrap();
        assert_eq!(e.code, 2);
        assert!(
            e.message.contains("control.rate_hz = 5000"),
            "{}",
            e.message
        );
        let missing = load_plant_config(&dir.path().join("none.toml"), &controller)
            .err()
            .unwrap();
        assert_eq!(missing.code, 2);
        assert!(
            missing.message.contains("--plant-config"),
            "{}",
            missing.message
        );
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
