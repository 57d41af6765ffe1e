//! `flexlink modes`: the open-loop modes of the configured link.

use std::path::PathBuf;

use flexlink_model::model::{ModelOptions, StructuralModel, modal};

use crate::Failure;

/// Which model to analyse.
#[derive(clap::Args)]
pub struct ModesArgs {
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// The design model: `design.modes` clamped modes with plates (default).
    #[arg(long, group = "which")]
    design: bool,
    /// The plant model: `plant.modes` clamped modes with plates.
    #[arg(long, group = "which")]
    plant: bool,
    /// The bare beam: the design model without the piezo plates.
    #[arg(long, group = "which")]
    bare: bool,
    /// The rotating link of Eqs. 4–6 with the joint free (plant modes).
    #[arg(long, group = "which")]
    rotating: bool,
}

/// One row of the table: (ω_n, ω_d, ζ) in rad/s.
struct Row {
    omega_n: f64,
    omega_d: f64,
    zeta: f64,
}

pub fn run(a: &ModesArgs) -> Result<(), Failure> {
    // The modes need no gains file: read the config alone (an identified
    // config has no gains until `flexlink design` wrote them).
    let config = match &a.config {
        None => flexlink_model::config::Config::embedded_default()
            .map_err(|e| Failure::input(format!("invalid embedded configuration:\n{e}")))?,
        Some(p) => flexlink_model::config::Config::from_file(p).map_err(|e| {
            Failure::input(format!("invalid configuration ({}):\n{e}", p.display()))
        })?,
    };
    let cfg = &config;
    let (label, modes, with_plates) = if a.plant || a.rotating {
        ("plant model", cfg.plant.modes, true)
    } else if a.bare {
        ("bare beam", cfg.design.modes, false)
    } else {
        ("design model", cfg.design.modes, true)
    };
    let model = StructuralModel::build(
        cfg,
        &ModelOptions {
            modes,
            with_plates,
            element_length: None,
        },
    )
    .map_err(Failure::input)?;
    let (label, spectrum) = if a.rotating {
        let r = model.rotating();
        (
            "rotating link, joint free",
            modal::second_order(&r.mass, &r.damping, &r.stiffness),
        )
    } else {
        (label, modal::open_loop(&model))
    };
    let spectrum = spectrum.map_err(Failure::runtime)?;
    let rows: Vec<Row> = spectrum
        .modes
        .iter()
        .map(|m| Row {
            omega_n: m.omega_n,
            omega_d: m.omega_d,
            zeta: m.zeta,
        })
        .collect();
    if a.json {
        let modes: Vec<_> = rows
            .iter()
            .map(
                |r| serde_json::json!({"omega_n": r.omega_n, "omega_d": r.omega_d, "zeta": r.zeta}),
            )
            .collect();
        let real: Vec<f64> = spectrum.real.iter().map(|p| p.lambda.re).collect();
        println!(
            "{}",
            serde_json::json!({"model": label, "modes": modes, "real_poles": real})
        );
        return Ok(());
    }
    println!(
        "Open-loop modes of the {label} ({} plate channels)",
        if with_plates { model.channels() } else { 0 }
    );
    println!(
        "{:>3} {:>12} {:>10} {:>12} {:>10} {:>8}",
        "n", "ω_n [rad/s]", "ω_n [Hz]", "ω_d [rad/s]", "ω_d [Hz]", "ζ [-]"
    );
    let tau = std::f64::consts::TAU;
    for (i, r) in rows.iter().enumerate() {
        println!(
            "{:>3} {:>12.2} {:>10.2} {:>12.2} {:>10.2} {:>8.4}",
            i + 1,
            r.omega_n,
            r.omega_n / tau,
            r.omega_d,
            r.omega_d / tau,
            r.zeta
        );
    }
    for p in &spectrum.real {
        println!(
            "    real pole λ = {:.4} rad/s (rigid-body or over-damped motion)",
            p.lambda.re
        );
    }
    Ok(())
}
