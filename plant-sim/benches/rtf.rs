//! Real-time factor of the plant in lockstep-style stepping, no IPC: how
//! many seconds of plant time one wall-clock second simulates, for 4 and 8
//! modes at the configured rate and sub-steps (default 10 kHz, 10). The
//! load is a joint PD approach into the surface with a piezo rate feedback,
//! so contact events and the amplifier curves are in the figure.
//!
//! `cargo bench -p plant-sim --bench rtf` prints the figures; it asserts
//! nothing (machines are noisy). `RTF_SUBSTEPS=2,5,10` compares sub-step
//! counts instead of the configured one.

use std::hint::black_box;
use std::time::Instant;

use flexlink_model::config::Config;
use flexlink_protocol::{Command, MAX_CHANNELS, Measurement};
use plant_sim::{Plant, PlantOptions, Watch};

fn answer(m: &Measurement, prev: &mut [f64; MAX_CHANNELS], seq: u64) -> Command {
    let mut v_pa = [0.0; MAX_CHANNELS];
    for i in 0..m.channels as usize {
        v_pa[i] = -10.0 * (m.v_ps[i] - prev[i]);
        prev[i] = m.v_ps[i];
    }
    Command {
        seq,
        measurement_seq: m.seq,
        torque: 20.0 * (0.11 - m.theta) - 2.8 * m.theta_dot,
        v_pa,
        channels: m.channels,
        enable: 1,
        ..Command::default()
    }
}

fn rtf(cfg: &Config, seconds: f64) -> (f64, f64, u32) {
    let mut plant = Plant::new(
        cfg,
        &PlantOptions {
            lockstep: true,
            ..PlantOptions::default()
        },
    )
    .expect("plant");
    let periods = (seconds * cfg.control.rate_hz).round() as u64;
    let mut prev = [0.0; MAX_CHANNELS];
    let mut m = plant.initial_measurement();
    let start = Instant::now();
    for k in 0..periods {
        let c = answer(&m, &mut prev, k + 1);
        m = black_box(plant.step(Some(&c), Watch::Off));
    }
    let wall = start.elapsed().as_secs_f64();
    (
        plant.time() / wall,
        wall / periods as f64 * 1e9,
        m.truth.contact_onsets,
    )
}

/// Runs of 1 s of plant time per configuration.
const RUNS: usize = 11;

fn main() {
    let base = Config::embedded_default().expect("embedded config");
    println!(
        "plant real-time factor, lockstep stepping without IPC ({} Hz, {} RK4 sub-steps)",
        base.control.rate_hz, base.plant.substeps
    );
    let substeps: Vec<u32> = std::env::var("RTF_SUBSTEPS")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_else(|| vec![base.plant.substeps]);
    for (modes, sub) in [4, 8]
        .into_iter()
        .flat_map(|m| substeps.iter().map(move |&s| (m, s)))
    {
        let mut cfg = base.clone();
        cfg.plant.modes = modes;
        cfg.plant.substeps = sub;
        rtf(&cfg, 0.2); // warm-up
        // The machine is shared: the best of many short runs is the
        // plant's own speed, the median what a busy machine gives.
        let mut runs: Vec<(f64, f64, u32)> = (0..RUNS).map(|_| rtf(&cfg, 1.0)).collect();
        runs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (best, median) = (runs[0], runs[RUNS / 2]);
        println!(
            "  {modes} modes, {sub:2} sub-steps: RTF best {:6.1}x ({:5.0} ns/period), median {:6.1}x ({:5.0} ns/period); {} onsets in 1 s",
            best.0, best.1, median.0, median.1, best.2
        );
    }
}
