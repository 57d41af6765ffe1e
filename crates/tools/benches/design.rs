//! Design time of the gain synthesis (paper §3.2) on the default config:
//! N = m = 4, 15 seeded starts, the real SLSQP solver. Prints figures; it
//! asserts nothing about time (machines are noisy).
//!
//! Run with `cargo bench --bench design`.

use std::time::Instant;

use flexlink::config::Config;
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

fn main() {
    let cfg = match Config::embedded_default() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("default config: {e}");
            std::process::exit(1);
        }
    };
    println!(
        "gain synthesis: N = {}, m = {}, {} starts, seed {}",
        cfg.design.modes,
        cfg.channels(),
        cfg.design.starts,
        cfg.design.seed
    );
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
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
        summary(&format!("{threads} thread(s)"), times, evals_per_thread);
    }
}
