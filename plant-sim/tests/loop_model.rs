//! The discrete-loop model of `flexlink_model::stability::closed_loop` against
//! the plant simulator: the decay rate of a lightly damped closed-loop mode
//! predicted by the model's pole matches the decay measured in a
//! time-domain run of the nonlinear simulator with the real controller in
//! the loop, to 5 %.
//!
//! The run is in free motion (the surface far away), where the simulator's
//! only nonlinearity is absent, so the two must agree up to the fit.

use flexlink::controller::{Controller, ControllerParams};
use flexlink::daemon::loop_controller;
use flexlink_model::config::{Config, Profile};
use flexlink_model::stability::closed_loop::Regime;
use flexlink_model::stability::robust::{JointParams, configured_plant, regime_poles};
use plant_sim::{Plant, PlantOptions, Watch};

/// Runs `profile` with an initial deflection of modal coordinate `mode`
/// (0-based) and returns (model decay rate, measured decay rate, model ω).
fn decay(profile: Profile, mode: usize, omega_hint: f64) -> (f64, f64, f64) {
    let loaded = Config::load(None).unwrap();
    let mut cfg = loaded.config.clone();
    cfg.control.profile = profile;
    cfg.scenario.surface_y = 1.0; // never reached
    cfg.scenario.tip_speed = 1e-9; // the approach reference barely moves
    let params =
        ControllerParams::from_config(&cfg, &loaded.gains, loaded.flexlink.as_ref(), true).unwrap();
    let ctl_model = loop_controller(&params, true);
    let mut ctl = Controller::new(params);
    // The model's pole nearest the mode, in the approach regime.
    let joint = JointParams::from_config(&cfg);
    let plant_case = configured_plant(&cfg).unwrap();
    let sampled = plant_case
        .case
        .sample(
            Regime::Approach {
                kp: joint.kp,
                kd: joint.kd,
            },
            cfg.period(),
        )
        .unwrap();
    let poles = regime_poles(&sampled, &ctl_model).unwrap();
    let pole = poles
        .poles
        .iter()
        .filter(|p| p.s.im > 0.0)
        .min_by(|a, b| {
            (a.s.im - omega_hint)
                .abs()
                .total_cmp(&(b.s.im - omega_hint).abs())
        })
        .copied()
        .unwrap();
    // The simulator, deflected in one mode, the controller in the loop.
    let mut plant = Plant::new(
        &cfg,
        &PlantOptions {
            lockstep: true,
            ..Default::default()
        },
    )
    .unwrap();
    let d = plant.link().dof();
    let mut q = vec![0.0; d];
    q[1 + mode] = 1e-4;
    plant.link_mut().set_state(&q, &vec![0.0; d]).unwrap();
    let mut m = plant.initial_measurement();
    let dt = plant.period();
    let (mut t, mut x) = (Vec::new(), Vec::new());
    let (mut qs, mut vs) = (vec![0.0; d], vec![0.0; d]);
    // Three of the mode's time constants: long enough for a clean slope,
    // short enough that the mode still dominates its own coordinate. Over six
    // (as before α used the strain-constrained permittivity), the slower
    // closed-loop poles the loop couples into q_4 take over the tail
    // (a 1e-6 start: they dominate at once) and the fit reads their decay.
    let periods = (3.0 / (-pole.s.re) / dt).min(2e5) as usize;
    for k in 0..periods {
        let c = ctl.step(Some(&m), k as f64 * dt);
        m = plant.step(Some(&c), Watch::Off);
        plant.link().state(&mut qs, &mut vs).unwrap();
        t.push((k + 1) as f64 * dt);
        // The mode's amplitude from its coordinate and rate, which is
        // smooth (peaks of a 2000 rad/s wave sampled at 10 kHz are not).
        let (qi, vi) = (qs[1 + mode], vs[1 + mode]);
        x.push((qi * qi + (vi / pole.omega).powi(2)).sqrt());
    }
    // A least-squares line through ln(amplitude) after a settling time:
    // slope = −σ.
    let skip = t.len() / 6;
    let pts: Vec<(f64, f64)> = t
        .iter()
        .zip(&x)
        .skip(skip)
        .filter(|(_, a)| **a > 0.0)
        .map(|(&ti, &a)| (ti, a.ln()))
        .collect();
    assert!(pts.len() > 100, "too few samples: {}", pts.len());
    let n = pts.len() as f64;
    let (st, sy) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
    let (mt, my) = (st / n, sy / n);
    let (sxy, sxx) = pts.iter().fold((0.0, 0.0), |a, p| {
        (a.0 + (p.0 - mt) * (p.1 - my), a.1 + (p.0 - mt).powi(2))
    });
    (-pole.s.re, -sxy / sxx, pole.s.im)
}

#[test]
fn decay_rate_of_the_paper_loop_matches_the_simulator() {
    // Mode 2 (≈ 331 rad/s) under Eq. 10 with the shipped gains: ζ ≈ 0.02.
    let (model, sim, w) = decay(Profile::Paper, 1, 331.0);
    println!("paper, mode 2 at {w:.1} rad/s: decay model {model:.4} 1/s, simulator {sim:.4} 1/s");
    assert!((sim - model).abs() < 0.05 * model, "{sim} vs {model}");
}

#[test]
fn decay_rate_of_the_flexlink_loop_matches_the_simulator() {
    // Mode 4 (≈ 2043 rad/s), above the synthesis band: lightly damped.
    let (model, sim, w) = decay(Profile::Flexlink, 3, 2043.0);
    println!(
        "flexlink, mode 4 at {w:.1} rad/s: decay model {model:.4} 1/s, simulator {sim:.4} 1/s"
    );
    assert!((sim - model).abs() < 0.05 * model, "{sim} vs {model}");
}
