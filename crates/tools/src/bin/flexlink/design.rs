//! `flexlink design`: the gain synthesis of the paper's §3.2.

use std::path::PathBuf;

use crate::Failure;

/// Options of the synthesis.
#[derive(clap::Args)]
pub struct DesignArgs {
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write G1 and G2 to this gains TOML (only if the design is feasible).
    #[arg(long)]
    out: Option<PathBuf>,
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
        None => flexlink::config::Config::embedded_default()
            .map_err(|e| Failure::input(format!("invalid embedded configuration:\n{e}")))?,
        // Read at most 1 MiB (an endless file is refused, not read).
        Some(p) => flexlink::config::Config::from_file(p).map_err(|e| {
            Failure::input(format!("invalid configuration ({}):\n{e}", p.display()))
        })?,
    };
    let mut config = config;
    config.design.energy_scaled |= a.energy_scaled;
    config.design.amplifier_constraint |= a.amplifier_constraint;
    let label = a
        .config
        .as_ref()
        .map_or("embedded default config".to_string(), |p| {
            p.display().to_string()
        });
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
