//! Design time of both syntheses on the default config: the flexlink
//! profile's robust rate feedback (the exact sampled loop on the whole
//! robustness set, `flexlink design`) and the paper's §3.2 (N = m = 4, 15
//! seeded starts, `flexlink design --profile paper`), each with the real
//! SLSQP solver. Prints figures; it asserts nothing about time (machines
//! are noisy), only that repeated runs give the same gains.
//!
//! Run with `cargo bench --bench design`.

use std::time::Instant;

use flexlink_model::config::Config;
use flexlink_tools::design;

const REPETITIONS: usize = 7;

fn summary(label: &str, mut t: Vec<f64>, evaluations: usize) {
    t.sort_by(f64::total_cmp);
    let median = t[t.len() / 2];
    println!(
        "{label}: min {:.3} s, median {:.3} s, max {:.3} s over {} runs; {evaluations} evaluations, {:.2} µs each (median, per thread)",
        t[0],
        median,
        t[t.len() - 1],
        t.len(),
        median * 1e6 / evaluations as f64,
    );
}

/// Repetitions of the (slower) robust synthesis.
const ROBUST_REPETITIONS: usize = 3;

fn robust(cfg: &Config, cores: usize) {
    use design::robust::{RobustSpec, synthesise};
    println!(
        "flexlink profile synthesis: {} plants in the robustness set, target ζ {}",
        1 + cfg.robustness.modes.len()
            * cfg.robustness.exact_sensor.len()
            * cfg.robustness.contact_stiffness_scale.len()
            * cfg.robustness.tip_mass_scale.len()
            * cfg.robustness.output_delay_periods.len(),
        cfg.design.robust.target_damping
    );
    for threads in [cores, 1] {
        let mut times = Vec::with_capacity(ROBUST_REPETITIONS);
        let mut evaluations = 0;
        let mut first = None;
        for _ in 0..ROBUST_REPETITIONS {
            let t0 = Instant::now();
            let r = match synthesise(cfg, &RobustSpec::from_config(cfg, threads)) {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("robust design failed: {e}");
                    std::process::exit(1);
                }
            };
            times.push(t0.elapsed().as_secs_f64());
            evaluations = r.evaluations;
            if !r.feasible {
                eprintln!("robust design infeasible");
                std::process::exit(1);
            }
            match &first {
                None => first = Some(r.design.clone()),
                Some(d) if *d != r.design => {
                    eprintln!("non-deterministic robust design");
                    std::process::exit(1);
                }
                Some(_) => {}
            }
        }
        summary(
            &format!("  flexlink, {threads} thread(s)"),
            times,
            evaluations,
        );
    }
}

fn main() {
    let cfg = match Config::embedded_default() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("default config: {e}");
            std::process::exit(1);
        }
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    robust(&cfg, cores);
    println!(
        "paper synthesis: N = {}, m = {}, {} starts, seed {}",
        cfg.design.modes,
        cfg.channels(),
        cfg.design.starts,
        cfg.design.seed
    );
    for threads in [cores, 1] {
        let mut times = Vec::with_capacity(REPETITIONS);
        let mut evaluations = 0;
        let mut first: Option<Vec<f64>> = None;
        for _ in 0..REPETITIONS {
            let t0 = Instant::now();
            let r = match design::synthesize_with_threads(&cfg, threads) {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("design failed: {e}");
                    std::process::exit(1);
                }
            };
            times.push(t0.elapsed().as_secs_f64());
            evaluations = r.evaluations;
            // Every repetition must give the same gains.
            match &first {
                None => first = Some(r.p.clone()),
                Some(p) if *p != r.p => {
                    eprintln!("non-deterministic design");
                    std::process::exit(1);
                }
                Some(_) => {}
            }
        }
        let evals_per_thread = evaluations / threads.max(1);
        summary(
            &format!("  paper, {threads} thread(s)"),
            times,
            evals_per_thread,
        );
    }
}
