//! `flexlink analyze`: off-line analyses of the configured link.
//!
//! `analyze joint-damping` draws the paper's Fig. 3 — the root loci of the
//! two-mass model of Fig. 2 as the joint damping grows, for K_m/K_e = 1
//! and 0.01 — and places the configured link on it
//! ([`flexlink_tools::joint_damping`]).

use std::path::PathBuf;

use clap::{Args, Subcommand};

use crate::{Failure, load_config};

/// `flexlink analyze`.
#[derive(Args)]
pub struct AnalyzeArgs {
    #[command(subcommand)]
    what: What,
}

#[derive(Subcommand)]
enum What {
    /// The paper's Fig. 3: joint damping on the two-mass model, and this link.
    JointDamping(JointDampingArgs),
}

/// `flexlink analyze joint-damping`.
#[derive(Args)]
struct JointDampingArgs {
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where joint_damping.png and .svg go.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Print one JSON object (every locus point) instead of the summary.
    #[arg(long)]
    json: bool,
}

pub fn run(a: &AnalyzeArgs) -> Result<(), Failure> {
    match &a.what {
        What::JointDamping(j) => joint_damping(j),
    }
}

fn joint_damping(a: &JointDampingArgs) -> Result<(), Failure> {
    let loaded = load_config(a.config.as_ref())?;
    let study = flexlink_tools::joint_damping::study(&loaded.config)
        .map_err(|e| Failure::input(format!("structural model: {e}")))?;
    let files =
        flexlink_tools::report::write_joint_damping(&a.out, &study).map_err(Failure::runtime)?;
    if a.json {
        let v = serde_json::json!({
            "loci": study.paper.iter().chain(std::iter::once(&study.link)).collect::<Vec<_>>(),
            "link": study.link.system,
            "figure": { "png": files.png, "svg": files.svg },
        });
        println!("{v}");
    } else {
        println!(
            "| case | K_m/K_e | m1/m2 | open-loop ω [rad/s] | max ζ of the high mode | at B1 [N·s/m] |"
        );
        println!("| :-- | --: | --: | --: | --: | --: |");
        for l in study.paper.iter().chain(std::iter::once(&study.link)) {
            println!(
                "| {} | {:.4} | {:.3} | {:.3}, {:.3} | {:.3e} | {:.3e} |",
                l.label,
                l.stiffness_ratio,
                l.mass_ratio,
                l.open_loop_rad_s[0],
                l.open_loop_rad_s[1],
                l.max_high_damping,
                l.b1_at_max
            );
        }
        let s = &study.link.system;
        println!(
            "\nthis link: K_m = {:.1} N/m (static tip stiffness, hub clamped), K_e = {:.1} N/m \
             (Hertz slope at f_d), m1 = {:.4} kg (J_h at the tip), m2 = {:.4} kg (mode 1's tip mass)",
            s.km, s.ke, s.m1, s.m2
        );
        eprintln!("figure written to {}", files.png.display());
    }
    Ok(())
}
