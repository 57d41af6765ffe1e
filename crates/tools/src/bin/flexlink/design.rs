//! `flexlink design`: the gain synthesis of a controller profile — the
//! flexlink profile's robust rate feedback (the default) or the paper's
//! §3.2 (`--profile paper`).

use std::path::PathBuf;

use crate::Failure;

/// Options of the synthesis.
#[derive(clap::Args)]
pub struct DesignArgs {
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Which profile's gains to synthesise (default: `control.profile`).
    #[arg(long, value_parser = ["paper", "flexlink"])]
    profile: Option<String>,
    /// Write the gains TOML (only if the design is feasible): G1 and G2 for
    /// the paper profile, the rate-feedback law for the flexlink profile.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker threads (default: every core). The result does not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Minimise the energy-scaled κ (eigenvectors of T·Â·T⁻¹) instead of the
    /// paper's (sets `design.energy_scaled`).
    #[arg(long)]
    energy_scaled: bool,
    /// Keep the predicted |v_pa| for `design.vibration_amplitude` within the
    /// amplifier range (sets `design.amplifier_constraint`).
    #[arg(long)]
    amplifier_constraint: bool,
}

pub fn run(a: &DesignArgs) -> Result<(), Failure> {
    // The design needs no gains file (it writes one): read the config alone.
    let config = match &a.config {
        None => flexlink_model::config::Config::embedded_default()
            .map_err(|e| Failure::input(format!("invalid embedded configuration:\n{e}")))?,
        // Read at most 1 MiB (an endless file is refused, not read).
        Some(p) => flexlink_model::config::Config::from_file(p).map_err(|e| {
            Failure::input(format!("invalid configuration ({}):\n{e}", p.display()))
        })?,
    };
    let mut config = config;
    let profile = match a.profile.as_deref() {
        Some("paper") => flexlink_model::config::Profile::Paper,
        Some(_) => flexlink_model::config::Profile::Flexlink,
        None => config.control.profile,
    };
    let label = a
        .config
        .as_ref()
        .map_or("embedded default config".to_string(), |p| {
            p.display().to_string()
        });
    if profile == flexlink_model::config::Profile::Flexlink {
        return robust(a, &config, &label);
    }
    config.design.energy_scaled |= a.energy_scaled;
    config.design.amplifier_constraint |= a.amplifier_constraint;
    let result = flexlink_tools::design::synthesize(&config)
        .map_err(Failure::input)?
        .with_config_label(label);
    if a.json {
        println!("{}", result.to_json());
    } else {
        println!("{}", result.table());
    }
    if let Err(e) = result.ensure_feasible() {
        return Err(Failure {
            code: 1,
            message: format!("design infeasible, no gains written:\n{e}"),
        });
    }
    if let Some(out) = &a.out {
        std::fs::write(out, result.gains_toml())
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", out.display())))?;
        eprintln!("gains written to {}", out.display());
    }
    Ok(())
}

/// The flexlink profile's synthesis.
fn robust(
    a: &DesignArgs,
    config: &flexlink_model::config::Config,
    label: &str,
) -> Result<(), Failure> {
    use flexlink_tools::design::robust;
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let spec = robust::RobustSpec::from_config(config, threads);
    let t0 = std::time::Instant::now();
    let result = robust::synthesise(config, &spec).map_err(Failure::input)?;
    let elapsed = t0.elapsed().as_secs_f64();
    if a.json {
        println!("{}", result.to_json(elapsed));
    } else {
        println!("{}", result.table());
        eprintln!("synthesis took {elapsed:.2} s on {threads} threads");
    }
    if !result.feasible {
        return Err(Failure {
            code: 1,
            message: format!(
                "design infeasible (worst-case band damping {:.4}, {} loops below the margin), no gains written",
                result.reached,
                result.report.below_margin().count()
            ),
        });
    }
    if let Some(out) = &a.out {
        let text = result.gains_toml(label).map_err(Failure::runtime)?;
        std::fs::write(out, text)
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", out.display())))?;
        eprintln!("gains written to {}", out.display());
    }
    Ok(())
}
