//! Operator commands over iceoryx2: `status`, `start`, `stop`, `reset`,
//! `set`, `get`; and offline ones: `export`, `report`.

use std::path::PathBuf;
use std::time::Duration;

use flexlink::io::IoError;
use flexlink::io::ipc::{ANSWER_GRACE, ControlClient, IpcOptions, StatusSubscriber};
use flexlink::protocol::fault::name as fault_name;
use flexlink::protocol::mode::name as mode_name;
use flexlink::protocol::{
    ControlRequest, ControlResponse, ControllerStatus, outcome, param, preflight, request_kind,
};
use flexlink_tools::analysis;
use flexlink_tools::metrics::MetricParams;
use flexlink_tools::telemetry::{Recording, export_csv, read_recording};

use crate::{Failure, load_config};

/// Where the controller is.
#[derive(clap::Args, Clone)]
pub struct Target {
    /// Configuration file (for `ipc.prefix`; default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Service-name prefix (overrides the config's `ipc.prefix`).
    #[arg(long)]
    prefix: Option<String>,
    /// An explicit iceoryx2 config file (as the daemon uses).
    #[arg(long)]
    iceoryx_config: Option<PathBuf>,
    /// The request's deadline [ms]: the controller applies it within this
    /// time or never (the CLI waits up to 1 s longer for the answer).
    #[arg(long, default_value_t = 1000)]
    timeout_ms: u64,
}

impl Target {
    fn options(&self) -> Result<IpcOptions, Failure> {
        let loaded = load_config(self.config.as_ref())?;
        let mut o = IpcOptions::from(&loaded.config.ipc);
        if let Some(p) = &self.prefix {
            o.prefix = p.clone();
        }
        o.iceoryx_config = self.iceoryx_config.clone();
        Ok(o)
    }
}

/// `flexlink status`.
#[derive(clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    target: Target,
    /// Refresh every second until Ctrl-C.
    #[arg(long)]
    watch: bool,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn faults_text(bits: u32) -> String {
    if bits == 0 {
        return "none".into();
    }
    (0..32)
        .filter(|b| bits & (1 << b) != 0)
        .map(|b| fault_name(1 << b))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The recorder's write error in words (`None` while healthy).
fn recorder_error(errno: i32) -> Option<String> {
    match errno {
        0 => None,
        -1 => Some("write error".into()),
        e => Some(format!(
            "stopped by a write error: {}",
            std::io::Error::from_raw_os_error(e)
        )),
    }
}

fn preflight_text(p: u32) -> &'static str {
    match p {
        preflight::PASSED => "passed",
        preflight::EXCEEDED => "exceeded the stale window (started with rt.preflight = \"warn\")",
        _ => "skipped",
    }
}

fn print_status(s: &ControllerStatus, json: bool) {
    if json {
        println!(
            "{}",
            serde_json::json!({
                "mode": mode_name(s.mode), "rate_hz": s.rate_hz, "cycles": s.cycles, "overruns": s.overruns,
                "latency_ns": {"p50": s.latency_ns[0], "p99": s.latency_ns[1], "p999": s.latency_ns[2], "max": s.latency_ns[3]},
                "worst_latency_ns": s.worst_latency_ns, "worst_cycle": s.worst_cycle,
                "faults": faults_text(s.faults), "first_fault": faults_text(s.first_fault),
                "rejected_measurements": s.rejected_measurements, "f_d": s.f_d, "kpf": s.kpf,
                "link": {"seq_gaps": s.link_seq_gaps, "repeated_stamps": s.link_repeated_stamps,
                         "double_answers": s.link_double_answers},
                "readback": {"samples": s.readback_samples, "reported": s.readback_samples > 0},
                "structural": s.structural_enabled == 1,
                "tare": {"state": tare_text(s.tare_state), "offset_n": s.tare_offset, "sigma_n": s.tare_sigma,
                         "contact_threshold_n": s.contact_threshold},
                "health": {"last_window": health_text(s.health), "alarms": s.health_alarms,
                           "structural_off_by_monitor": s.degraded == 1},
                "identify": {"cycle": s.identify_cycle, "total": s.identify_total},
                "recording": {"cycles": s.recorded_cycles, "lost_cycles": s.recorder_lost_cycles,
                              "error": recorder_error(s.recorder_errno)},
                "preflight": {"result": preflight_text(s.preflight),
                              "latency_ns": {"p50": s.preflight_latency_ns[0], "p99": s.preflight_latency_ns[1],
                                             "p999": s.preflight_latency_ns[2], "max": s.preflight_latency_ns[3]},
                              "limit_ns": s.preflight_limit_ns},
            })
        );
        return;
    }
    println!("mode         {}", mode_name(s.mode));
    println!(
        "rate         {} Hz, {} cycles, {} overruns",
        s.rate_hz, s.cycles, s.overruns
    );
    println!(
        "latency      p50 {:.1} µs  p99 {:.1} µs  p99.9 {:.1} µs  max {:.1} µs (worst at cycle {})",
        s.latency_ns[0] as f64 / 1e3,
        s.latency_ns[1] as f64 / 1e3,
        s.latency_ns[2] as f64 / 1e3,
        s.latency_ns[3] as f64 / 1e3,
        s.worst_cycle
    );
    println!("faults       {}", faults_text(s.faults));
    println!("first fault  {}", faults_text(s.first_fault));
    println!("rejected     {} measurements", s.rejected_measurements);
    println!(
        "link         {} samples lost in seq gaps, {} repeated stamps, {} double answers (lockstep)",
        s.link_seq_gaps, s.link_repeated_stamps, s.link_double_answers
    );
    if s.readback_samples > 0 {
        println!(
            "readback     {} samples with the driver's output readback (judged: supervisor.readback)",
            s.readback_samples
        );
    } else {
        println!(
            "readback     none: the driver reports no output readback, its outputs are not checked"
        );
    }
    println!(
        "recording    {} cycles written, {} lost{}",
        s.recorded_cycles,
        s.recorder_lost_cycles,
        recorder_error(s.recorder_errno).map_or(String::new(), |e| format!(" ({e})"))
    );
    if s.preflight == preflight::SKIPPED {
        println!("pre-flight   skipped (lockstep, or rt.preflight = \"off\")");
    } else {
        let us = |ns: u64| ns as f64 / 1e3;
        println!(
            "pre-flight   {}: p50 {:.1} µs  p99 {:.1} µs  p99.9 {:.1} µs  max {:.1} µs (stale window {:.1} µs)",
            preflight_text(s.preflight),
            us(s.preflight_latency_ns[0]),
            us(s.preflight_latency_ns[1]),
            us(s.preflight_latency_ns[2]),
            us(s.preflight_latency_ns[3]),
            us(s.preflight_limit_ns)
        );
    }
    println!(
        "force tare   {}: offset {:.4} N, noise sigma {:.4} N, contact threshold {:.4} N",
        tare_text(s.tare_state),
        s.tare_offset,
        s.tare_sigma,
        s.contact_threshold
    );
    println!(
        "health       last window {}, {} alarms{}",
        health_text(s.health),
        s.health_alarms,
        if s.degraded == 1 {
            "; structural control switched off by the monitor"
        } else {
            ""
        }
    );
    println!(
        "identify     cycle {} of {}{}",
        s.identify_cycle,
        s.identify_total,
        if s.mode == flexlink::protocol::mode::IDENTIFY {
            " (running)"
        } else {
            ""
        }
    );
    println!(
        "parameters   f_d = {} N, K_pf = {}, structural {}",
        s.f_d,
        s.kpf,
        if s.structural_enabled == 1 {
            "on"
        } else {
            "off"
        }
    );
}

fn tare_text(state: u32) -> &'static str {
    match state {
        1 => "running",
        2 => "final",
        _ => "none yet",
    }
}

fn health_text(code: u32) -> &'static str {
    match code {
        0 => "healthy",
        1 => "saturation",
        2 => "force outside the settle band",
        3 => "piezo voltage RMS",
        _ => "unknown",
    }
}

pub fn status(a: &StatusArgs) -> Result<(), Failure> {
    let opts = a.target.options()?;
    let mut sub = StatusSubscriber::open(&opts).map_err(Failure::runtime)?;
    let timeout = Duration::from_millis(a.target.timeout_ms);
    loop {
        let s = sub.wait(timeout).map_err(Failure::runtime)?;
        if a.watch && !a.json {
            print!("\x1b[2J\x1b[H");
        }
        print_status(&s, a.json);
        if !a.watch {
            return Ok(());
        }
        std::thread::sleep(Duration::from_secs(1));
    }
}

fn send(target: &Target, req: ControlRequest) -> Result<ControlResponse, Failure> {
    let opts = target.options()?;
    let mut client = ControlClient::open(&opts).map_err(Failure::runtime)?;
    client
        .request(&req, Duration::from_millis(target.timeout_ms))
        .map_err(|e| match e {
            // The controller answers every request by its deadline: no
            // answer means it (or the machine) is stuck, and it may have
            // applied the request before the deadline.
            IoError::Timeout { .. } => Failure::unknown(format!(
                "outcome unknown: no answer from the controller within {} ms of the request's \
                 {} ms deadline; it was applied before the deadline or never: check with \
                 `flexlink get`",
                ANSWER_GRACE.as_millis(),
                target.timeout_ms
            )),
            e => Failure::runtime(e),
        })
}

/// The failure for a response that is not [`outcome::APPLIED`], if any.
fn not_applied(r: &ControlResponse) -> Option<Failure> {
    match r.outcome {
        outcome::APPLIED => None,
        outcome::REFUSED => Some(Failure::input(r.message())),
        outcome::UNKNOWN => Some(Failure::unknown(r.message())),
        // EXPIRED, and any value a newer controller might send.
        _ => Some(Failure::runtime(r.message())),
    }
}

fn report_response(r: &ControlResponse) -> Result<(), Failure> {
    match not_applied(r) {
        None => {
            println!("{} (mode {})", r.message(), mode_name(r.mode));
            Ok(())
        }
        Some(f) => Err(f),
    }
}

/// `flexlink start|stop|reset`.
pub fn operator(target: &Target, kind: u32) -> Result<(), Failure> {
    report_response(&send(target, ControlRequest::new(kind, 0))?)
}

/// `flexlink set`.
#[derive(clap::Args)]
pub struct SetArgs {
    #[command(flatten)]
    target: Target,
    /// KEY=VALUE pairs: f_d=<N>, kpf=<->, structural=on|off.
    #[arg(required = true)]
    pairs: Vec<String>,
}

fn parse_pair(p: &str) -> Result<(u32, f64), Failure> {
    let (k, v) = p
        .split_once('=')
        .ok_or_else(|| Failure::input(format!("{p:?}: expected KEY=VALUE")))?;
    let id = match k.trim() {
        "f_d" | "fd" | "force" => param::FORCE_DESIRED,
        "kpf" | "K_pf" => param::KPF,
        "structural" => param::STRUCTURAL,
        other => {
            return Err(Failure::input(format!(
                "{other:?}: unknown key, expected f_d, kpf or structural"
            )));
        }
    };
    let value = match (id, v.trim()) {
        (param::STRUCTURAL, "on" | "true" | "1") => 1.0,
        (param::STRUCTURAL, "off" | "false" | "0") => 0.0,
        (param::STRUCTURAL, other) => {
            return Err(Failure::input(format!(
                "structural = {other:?}: expected on or off"
            )));
        }
        (_, s) => s
            .parse::<f64>()
            .map_err(|_| Failure::input(format!("{k} = {s:?}: expected a number")))?,
    };
    Ok((id, value))
}

/// `flexlink set`: every pair in one request, which the controller
/// validates as a whole and applies at one cycle boundary, or refuses
/// whole.
pub fn set(a: &SetArgs) -> Result<(), Failure> {
    // Parse everything first, so that a typo changes nothing.
    let pairs = a
        .pairs
        .iter()
        .map(|p| parse_pair(p))
        .collect::<Result<Vec<_>, _>>()?;
    for (i, (id, _)) in pairs.iter().enumerate() {
        if pairs[..i].iter().any(|(other, _)| other == id) {
            return Err(Failure::input(format!(
                "{:?}: a key given twice; expected each of f_d, kpf, structural at most once",
                a.pairs[i]
            )));
        }
    }
    // Three distinct keys at most, so this always fits.
    let req = ControlRequest::set(&pairs, 0)
        .ok_or_else(|| Failure::input("expected 1 to 3 KEY=VALUE pairs"))?;
    report_response(&send(&a.target, req)?)
}

pub fn get(target: &Target) -> Result<(), Failure> {
    let r = send(target, ControlRequest::new(request_kind::GET, 0))?;
    if let Some(f) = not_applied(&r) {
        return Err(f);
    }
    if r.message() != "ok" {
        // Answered from the status: the loop did not reach a cycle boundary.
        eprintln!("note: {}", r.message());
    }
    println!("mode        {}", mode_name(r.mode));
    println!("f_d         {} N", r.f_d);
    println!("kpf         {}", r.kpf);
    println!(
        "structural  {}",
        if r.structural_enabled == 1 {
            "on"
        } else {
            "off"
        }
    );
    Ok(())
}

/// `flexlink export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// The MCAP recording.
    file: PathBuf,
    /// Write CSV: the default and, so far, the only format (the flag is
    /// accepted for scripts that pass it).
    #[arg(long)]
    csv: bool,
    /// Output file (default: stdout).
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Export the whole run of a segmented recording: FILE (its first
    /// segment) and every segment after it, as one CSV.
    #[arg(long)]
    all_segments: bool,
}

/// Reads a recording; a cut or unfinished one is read up to its last
/// complete chunk, with a warning that says how much is lost.
fn read(path: &PathBuf) -> Result<Recording, Failure> {
    let rec =
        read_recording(path).map_err(|e| Failure::input(format!("{}: {e}", path.display())))?;
    if let Some(note) = rec.loss_note() {
        eprintln!("warning: {}: {note}", path.display());
    }
    if let Some(note) = rec.segment_note() {
        eprintln!(
            "note: {}: {note}; `flexlink export --all-segments` writes the whole run",
            path.display()
        );
    }
    Ok(rec)
}

/// `flexlink export --all-segments`: one segment in memory at a time, each
/// one's loss note printed as it is read.
fn export_run(a: &ExportArgs, out: impl std::io::Write) -> Result<(), Failure> {
    let n = flexlink_tools::telemetry::export_csv_run(&a.file, out, |path, rec| {
        if let Some(note) = rec.loss_note() {
            eprintln!("warning: {}: {note}", path.display());
        }
    })
    .map_err(|e| match e {
        flexlink_tools::telemetry::RunExportError::Write(_) => Failure::runtime(e.to_string()),
        _ => Failure::input(e.to_string()),
    })?;
    eprintln!("{}: {n} segment(s) exported", a.file.display());
    Ok(())
}

pub fn export(a: &ExportArgs) -> Result<(), Failure> {
    // CSV is the only format: `--csv` changes nothing.
    let _ = a.csv;
    if a.all_segments {
        return match &a.out {
            Some(p) => {
                let f = std::fs::File::create(p)
                    .map_err(|e| Failure::runtime(format!("{}: {e}", p.display())))?;
                export_run(a, std::io::BufWriter::new(f))
            }
            None => export_run(a, std::io::BufWriter::new(std::io::stdout().lock())),
        };
    }
    let rec = read(&a.file)?;
    let result = match &a.out {
        Some(p) => {
            let f = std::fs::File::create(p)
                .map_err(|e| Failure::runtime(format!("{}: {e}", p.display())))?;
            export_csv(&rec, std::io::BufWriter::new(f))
        }
        None => export_csv(&rec, std::io::BufWriter::new(std::io::stdout().lock())),
    };
    result.map_err(Failure::runtime)
}

/// `flexlink report`.
#[derive(clap::Args)]
pub struct ReportArgs {
    /// One to three MCAP recordings (e.g. the demo's without.mcap,
    /// paper.mcap and flexlink.mcap).
    #[arg(required = true, num_args = 1..=3)]
    files: Vec<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// On an identification recording: the identified config whose
    /// response is drawn beside the measured one (default: the
    /// recording's own config, the model before the fit).
    #[arg(long)]
    identified: Option<PathBuf>,
}

pub fn report(a: &ReportArgs) -> Result<(), Failure> {
    let recs = a.files.iter().map(read).collect::<Result<Vec<_>, _>>()?;
    if recs.len() == 1 && flexlink_tools::identify::recording::is_identification(&recs[0]) {
        return identification_report(a, &recs[0]);
    }
    let (cfg, gains) = analysis::recorded_config(&recs[0]).map_err(Failure::input)?;
    let mut runs = Vec::new();
    for (path, rec) in a.files.iter().zip(&recs) {
        // Recordings from before the profiles existed have no "profile":
        // they ran the paper's laws.
        let profile = rec.metadata.get("profile").map_or("paper", String::as_str);
        let label = match rec.metadata.get("structural").map(String::as_str) {
            Some("true") => analysis::run_label(profile, true).to_string(),
            Some("false") => analysis::run_label(profile, false).to_string(),
            _ => path
                .file_stem()
                .map_or("run".into(), |s| s.to_string_lossy().into_owned()),
        };
        let label = if runs
            .iter()
            .any(|r: &flexlink_tools::report::ReportRun| r.label == label)
        {
            path.display().to_string()
        } else {
            label
        };
        runs.push(analysis::run_from_recording(rec, &label, &cfg).map_err(Failure::input)?);
    }
    let (modes, design) = analysis::model_report(&cfg, &gains).map_err(Failure::runtime)?;
    let labelled: Vec<(&str, &Recording)> = runs
        .iter()
        .map(|r| r.label.as_str())
        .zip(recs.iter())
        .collect();
    let timing = analysis::timing_summary(&labelled);
    let params = MetricParams::from_config(&cfg).map_err(Failure::input)?;
    let files = flexlink_tools::report::write_report(
        &a.out,
        &runs,
        Some(&modes),
        Some(&design),
        &recs[0].config_toml,
        &timing,
        &params,
    )
    .map_err(Failure::runtime)?;
    let metrics: Vec<_> = runs
        .iter()
        .map(|r| (r.label.as_str(), &r.metrics))
        .collect();
    println!("{}", flexlink_tools::report::format_metrics_table(&metrics));
    eprintln!("report written to {}", files.report_md.display());
    Ok(())
}

/// `flexlink report` on an identification recording: the measured and the
/// model's frequency responses with the coherence, one figure per input.
fn identification_report(a: &ReportArgs, rec: &Recording) -> Result<(), Failure> {
    use flexlink_tools::identify::{frf, model::GreyBox, recording};
    let (cfg, _) = analysis::recorded_config(rec).map_err(Failure::input)?;
    let exp = recording::experiment(rec, &cfg).map_err(Failure::input)?;
    let ins: Vec<&[f64]> = exp.inputs.iter().map(Vec::as_slice).collect();
    let outs: Vec<&[f64]> = exp.outputs.iter().map(Vec::as_slice).collect();
    let est = frf::estimate(&exp.layout, &ins, &outs).map_err(Failure::input)?;
    let (model_cfg, label) = match &a.identified {
        Some(p) => (
            flexlink_model::config::Config::from_file(p).map_err(|e| {
                Failure::input(format!("invalid configuration ({}):\n{e}", p.display()))
            })?,
            format!("fitted model ({})", p.display()),
        ),
        None => (cfg.clone(), "configured model (before the fit)".to_string()),
    };
    let omega_max = est.lines.last().map_or(0.0, |l| l.omega);
    let grey = GreyBox::new(&model_cfg, omega_max).map_err(Failure::input)?;
    let omegas: Vec<f64> = est.lines.iter().map(|l| l.omega).collect();
    let g = grey
        .response(&vec![0.0; grey.params.len()], &omegas)
        .map_err(Failure::runtime)?;
    let predicted: Vec<Vec<frf::C64>> = est
        .lines
        .iter()
        .zip(&g)
        .map(|(l, gl)| {
            (0..est.outputs)
                .map(|i| (0..est.inputs).map(|j| gl[(i, j)] * l.u[j]).sum())
                .collect()
        })
        .collect();
    let model = flexlink_tools::report::FrfModel {
        label: &label,
        predicted: &predicted,
    };
    let files = flexlink_tools::report::write_frf_figures(
        &a.out,
        &est,
        &exp.input_names,
        &exp.output_names,
        Some(&model),
    )
    .map_err(Failure::runtime)?;
    println!(
        "identification recording: {} periods, {} lines; {label}",
        est.periods,
        est.lines.len()
    );
    println!("| channel | residual ‖Ȳ−Ŷ‖/‖Ȳ‖ | mean coherence | coherent power |");
    println!("|---|---:|---:|---:|");
    for (i, name) in exp.output_names.iter().enumerate() {
        let (num, den) = est
            .lines
            .iter()
            .zip(&predicted)
            .fold((0.0, 0.0), |(n, d), (l, p)| {
                (n + (l.y[i] - p[i]).norm_sqr(), d + l.y[i].norm_sqr())
            });
        println!(
            "| {name} | {:.4} | {:.3} | {:.3} |",
            (num / den.max(f64::MIN_POSITIVE)).sqrt(),
            est.mean_coherence(i),
            est.coherent_power(i)
        );
    }
    for f in &files {
        eprintln!("figure written to {}", f.png.display());
    }
    Ok(())
}
