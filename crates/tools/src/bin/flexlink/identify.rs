//! `flexlink identify FILE.mcap --config C --out ID.toml`: the fitted
//! model of an identification recording (`flexlink_tools::identify`).
//!
//! Prints the fit (each parameter with its standard error, each channel's
//! quality, the wall time) as a table or, with `--json`, one object. A
//! fit that fails the quality gate exits 5 and writes nothing, unless
//! `--accept-poor`, which writes ID.toml with `verdict = "poor"` and says
//! so on stderr.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use flexlink_tools::identify::fit::{FitOptions, Gate, fit};
use flexlink_tools::identify::frf::estimate;
use flexlink_tools::identify::model::{GreyBox, Param};
use flexlink_tools::identify::output::{Provenance, id_toml};
use flexlink_tools::identify::recording::experiment;
use flexlink_tools::telemetry::read_recording;

use crate::{Failure, load_config};

/// Exit code of a fit the quality gate refused (or too few periods).
pub const POOR_FIT: u8 = 5;

/// The fit's inputs and options.
#[derive(clap::Args)]
pub struct IdentifyArgs {
    /// The identification recording (`flexlinkd --identify`).
    file: PathBuf,
    /// The config the experiment ran with, the fit's starting point.
    #[arg(long)]
    config: PathBuf,
    /// Where to write the identified config (its gains files go beside it).
    #[arg(long)]
    out: PathBuf,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    json: bool,
    /// The least coherent share of each channel's power [0, 1].
    #[arg(long, default_value_t = Gate::default().min_coherence)]
    min_coherence: f64,
    /// The largest normalised residual ‖Ȳ − Ŷ‖/‖Ȳ‖ of any channel.
    #[arg(long, default_value_t = Gate::default().max_residual)]
    max_residual: f64,
    /// Fewest measured periods accepted.
    #[arg(long, default_value_t = 4)]
    min_periods: usize,
    /// Write ID.toml even if the fit fails the gate (marked "poor").
    #[arg(long)]
    accept_poor: bool,
    /// Levenberg–Marquardt iterations at most.
    #[arg(long, default_value_t = FitOptions::default().max_iterations)]
    max_iterations: usize,
}

#[derive(Serialize)]
struct ParamJson {
    key: String,
    initial: f64,
    value: f64,
    std_error: f64,
    ratio: f64,
    at_bound: bool,
}

#[derive(Serialize)]
struct ChannelJson {
    name: String,
    residual: f64,
    vaf: f64,
    coherence: f64,
    coherent_power: f64,
}

#[derive(Serialize)]
struct Report {
    recording: String,
    periods: usize,
    lines: usize,
    complete: bool,
    parameters: Vec<ParamJson>,
    alpha_ratio: f64,
    channels: Vec<ChannelJson>,
    chi2_reduced: f64,
    iterations: usize,
    evaluations: usize,
    convergence: String,
    verdict: &'static str,
    problems: Vec<String>,
    robustness: Vec<String>,
    written: Option<String>,
    fit_seconds: f64,
    wall_seconds: f64,
}

fn gate_failure(message: String) -> Failure {
    Failure {
        code: POOR_FIT,
        message,
    }
}

fn check_unit(name: &str, x: f64, lo: f64, hi: f64) -> Result<(), Failure> {
    if x.is_finite() && x >= lo && x <= hi {
        Ok(())
    } else {
        Err(Failure::input(format!(
            "--{name} = {x}: expected a number in [{lo}, {hi}]"
        )))
    }
}

pub fn run(a: &IdentifyArgs) -> Result<(), Failure> {
    let t0 = Instant::now();
    check_unit("min-coherence", a.min_coherence, 0.0, 1.0)?;
    check_unit("max-residual", a.max_residual, 0.0, 1e6)?;
    let same = |p: &Path, q: &Path| match (p.canonicalize(), q.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    };
    if same(&a.out, &a.config) {
        return Err(Failure::input(format!(
            "--out {} is the config itself: expected a new file",
            a.out.display()
        )));
    }
    let loaded = load_config(Some(&a.config))?;
    let cfg = &loaded.config;
    let base_text = std::fs::read_to_string(&a.config)
        .map_err(|e| Failure::input(format!("cannot read {}: {e}", a.config.display())))?;
    let rec = read_recording(&a.file)
        .map_err(|e| Failure::input(format!("{}: {e}", a.file.display())))?;
    let exp =
        experiment(&rec, cfg).map_err(|e| Failure::input(format!("{}: {e}", a.file.display())))?;
    let got = exp.layout.periods_in(exp.inputs[0].len());
    if !exp.complete() {
        eprintln!(
            "the experiment was cut short (then {}): {} of {} cycles, {got} of {} measured periods",
            exp.next_mode.as_deref().unwrap_or("end of recording"),
            exp.recorded_cycles,
            exp.planned_cycles,
            exp.layout.periods
        );
    }
    if got < a.min_periods.max(2) {
        return Err(gate_failure(format!(
            "{}: {got} whole measured periods, at least {} needed (--min-periods); nothing written",
            a.file.display(),
            a.min_periods.max(2)
        )));
    }
    let ins: Vec<&[f64]> = exp.inputs.iter().map(Vec::as_slice).collect();
    let outs: Vec<&[f64]> = exp.outputs.iter().map(Vec::as_slice).collect();
    let frf = estimate(&exp.layout, &ins, &outs).map_err(|e| gate_failure(e.to_string()))?;
    let omega_max = frf.lines.last().map_or(0.0, |l| l.omega);
    let grey = GreyBox::new(cfg, omega_max).map_err(Failure::input)?;
    let f = fit(
        &grey,
        &frf,
        &exp.output_names,
        &FitOptions {
            max_iterations: a.max_iterations,
        },
    )
    .map_err(Failure::runtime)?;
    let gate = Gate {
        min_coherence: a.min_coherence,
        max_residual: a.max_residual,
    };
    let problems = gate.judge(&f);
    let good = problems.is_empty();
    let alpha_ratio = {
        let m0 = flexlink_model::model::StructuralModel::plant(cfg).map_err(Failure::input)?;
        let m1 = flexlink_model::model::StructuralModel::plant(&grey.config(&f.x))
            .map_err(Failure::runtime)?;
        m1.alpha / m0.alpha
    };

    let mut written = None;
    let mut robustness = Vec::new();
    if good || a.accept_poor {
        let stem = a
            .out
            .file_stem()
            .map_or("identified".into(), |s| s.to_string_lossy().into_owned());
        let prov = Provenance {
            recording: a.file.display().to_string(),
            config: a.config.display().to_string(),
            stem,
            good,
        };
        let id =
            id_toml(&base_text, &grey, &frf, &f, &prov).map_err(|e| gate_failure(e.to_string()))?;
        robustness = id.notes.clone();
        let dir = a.out.parent().unwrap_or(Path::new("."));
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        let cfg_dir = a.config.parent().unwrap_or(Path::new("."));
        let paper_src = cfg_dir.join(&cfg.control.piezo.gains);
        let paper_dst = dir.join(prov.paper_gains());
        if !same(&paper_src, &paper_dst) {
            std::fs::copy(&paper_src, &paper_dst).map_err(|e| {
                Failure::runtime(format!(
                    "cannot copy {} to {}: {e}",
                    paper_src.display(),
                    paper_dst.display()
                ))
            })?;
        }
        std::fs::write(&a.out, &id.text)
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", a.out.display())))?;
        written = Some(a.out.display().to_string());
    }

    let report = Report {
        recording: a.file.display().to_string(),
        periods: frf.periods,
        lines: frf.lines.len(),
        complete: exp.complete(),
        parameters: f
            .estimates
            .iter()
            .map(|e| ParamJson {
                key: e.param.key(),
                initial: e.initial,
                value: e.value,
                std_error: e.std_error,
                ratio: e.value / e.initial,
                at_bound: e.at_bound,
            })
            .collect(),
        alpha_ratio,
        channels: f
            .channels
            .iter()
            .map(|c| ChannelJson {
                name: c.name.clone(),
                residual: c.residual,
                vaf: c.vaf,
                coherence: c.coherence,
                coherent_power: c.coherent_power,
            })
            .collect(),
        chi2_reduced: f.chi2_reduced(),
        iterations: f.iterations,
        evaluations: f.evaluations,
        convergence: f.convergence.clone(),
        verdict: if good { "good" } else { "poor" },
        problems: problems.clone(),
        robustness,
        written: written.clone(),
        fit_seconds: f.seconds,
        wall_seconds: t0.elapsed().as_secs_f64(),
    };
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(Failure::runtime)?
        );
    } else {
        print_tables(&report, &f.estimates);
    }
    if !good {
        for p in &problems {
            eprintln!("poor fit: {p}");
        }
        if written.is_some() {
            eprintln!(
                "ID.toml written anyway (--accept-poor), marked verdict = \"poor\": {}",
                a.out.display()
            );
            return Ok(());
        }
        return Err(gate_failure(format!(
            "the fit failed the quality gate ({} problems above); nothing written. Check the \
             excitation amplitudes against the sensor noise, the contact (the tip must stay \
             free) and the periods; or write it anyway with --accept-poor",
            problems.len()
        )));
    }
    if let Some(w) = &written {
        eprintln!(
            "identified config written to {w}; next: flexlink design --config {w} --out {}",
            a.out
                .with_file_name(format!(
                    "{}-gains-flexlink.toml",
                    a.out
                        .file_stem()
                        .map_or("identified".into(), |s| s.to_string_lossy())
                ))
                .display()
        );
    }
    Ok(())
}

fn print_tables(r: &Report, est: &[flexlink_tools::identify::fit::Estimate]) {
    println!(
        "identification of {}: {} periods, {} lines{}",
        r.recording,
        r.periods,
        r.lines,
        if r.complete { "" } else { " (cut short)" }
    );
    println!();
    println!("| parameter | key | initial | fitted | std. error | fitted/initial |");
    println!("|---|---|---:|---:|---:|---:|");
    for (p, e) in r.parameters.iter().zip(est) {
        println!(
            "| {} | {} | {:.5e} | {:.5e} | {:.2e} | {:.4}{} |",
            e.param.label(),
            p.key,
            p.initial,
            p.value,
            p.std_error,
            p.ratio,
            if p.at_bound { " (at bound)" } else { "" }
        );
        if e.param == Param::SensorConstant {
            println!("| α (sensor constant) | | | | | {:.4} |", r.alpha_ratio);
        }
    }
    println!();
    println!("| channel | residual ‖Ȳ−Ŷ‖/‖Ȳ‖ | VAF [%] | mean coherence | coherent power |");
    println!("|---|---:|---:|---:|---:|");
    for c in &r.channels {
        println!(
            "| {} | {:.4} | {:.2} | {:.3} | {:.3} |",
            c.name,
            c.residual,
            100.0 * c.vaf,
            c.coherence,
            c.coherent_power
        );
    }
    println!();
    for n in &r.robustness {
        println!("{n}");
    }
    println!(
        "χ²/dof {:.3}, {} iterations, {} model evaluations ({}); verdict: {}",
        r.chi2_reduced, r.iterations, r.evaluations, r.convergence, r.verdict
    );
    println!(
        "fit {:.1} s, total {:.1} s wall time",
        r.fit_seconds, r.wall_seconds
    );
}
