//! Physics of the simulated link: energy conservation, the first flexible
//! frequency, located contact onsets, and the piezo energy balance.

mod common;

use common::*;
use flexlink_model::model::modal;
use nalgebra::DVector;
use plant_sim::dynamics::{self, Drive, Link};
use plant_sim::{Plant, PlantOptions, Watch};

/// A deflected start: the static shape under a tip load that bends the tip
/// by `tip` m (q_b = K_b⁻¹ψ(L)F), the joint at θ0 turning at θ̇0.
fn deflected(
    model: &flexlink_model::model::StructuralModel,
    tip: f64,
    theta0: f64,
    rate0: f64,
) -> (Vec<f64>, Vec<f64>) {
    let n = model.modes();
    let shape = DVector::from_fn(n, |i, _| model.psi_tip[i] / model.omega[i].powi(2));
    let scale = tip / model.psi_tip.dot(&shape);
    let mut q = vec![theta0];
    q.extend(shape.iter().map(|s| s * scale));
    let mut qd = vec![0.0; n + 1];
    qd[0] = rate0;
    (q, qd)
}

#[test]
fn undamped_unforced_link_conserves_energy() {
    // 8 modes, the default 10 sub-steps (h = 10 µs), over 1 s: the 8th
    // mode has ω·h ≈ 0.12 and RK4 loses (ωh)⁶/72 of a mode's energy per
    // step; with a deflected start the high modes hold little of it.
    let c = cfg();
    let (model, mut p) = undamped(&c, 8, c.plant.substeps);
    p.surface_y = 10.0; // never touched
    let mut link = dynamics::build(&p).unwrap();
    let (q, qd) = deflected(&model, 0.01, 0.05, 0.3);
    link.set_state(&q, &qd).unwrap();
    let e0 = link.output().energy;
    assert!(e0 > 0.0);
    let mut worst = 0.0_f64;
    for _ in 0..10_000 {
        link.advance(&Drive::default());
        worst = worst.max((link.output().energy - e0).abs() / e0);
    }
    assert!((link.time() - 1.0).abs() < 1e-12);
    println!(
        "energy drift over 1 s with {} sub-steps: {worst:.3e}",
        c.plant.substeps
    );
    assert!(worst < 1e-6, "relative energy drift {worst:.3e}");
}

#[test]
fn rk4_energy_error_shrinks_like_h_to_the_sixth() {
    // The drift is RK4's, not a modelling leak: an undamped mode's energy
    // decays like (ωh)⁶ per step, so halving h cuts the drift over a fixed
    // time by 2⁵ = 32. Checked with a hard start (every mode excited equally
    // in velocity), where the drift is large enough to measure.
    let c = cfg();
    let drift = |substeps: u32| {
        let (_, mut p) = undamped(&c, 8, substeps);
        p.surface_y = 10.0;
        let mut link = dynamics::build(&p).unwrap();
        let mut q = vec![0.0; 9];
        let mut qd = vec![0.0; 9];
        q[1] = 1e-3;
        qd.iter_mut().skip(1).for_each(|v| *v = 0.05);
        link.set_state(&q, &qd).unwrap();
        let e0 = link.output().energy;
        for _ in 0..2_000 {
            link.advance(&Drive::default());
        }
        (e0 - link.output().energy) / e0
    };
    let (d1, d2) = (drift(2), drift(4));
    println!("hard-start drift: 2 sub-steps {d1:.3e}, 4 sub-steps {d2:.3e}");
    assert!(d1 > 0.0 && d2 > 0.0, "RK4 dissipates: {d1} {d2}");
    let ratio = d1 / d2;
    assert!((20.0..45.0).contains(&ratio), "ratio {ratio}");
}

#[test]
fn free_vibration_matches_the_first_flexible_mode() {
    // Release the link (ζ = 1 % in every mode) from a deflected shape and
    // count zero crossings of the root sensor voltage from 2 s on, when the
    // higher modes have died out (mode 2 decays 7.5× faster than mode 1).
    // Compare with ω_d of the first flexible mode of the rotating model from
    // modal::second_order on the same M, B, K. The hub is undamped here
    // (B_h = 0): with the default B_h = 0.1 the joint adds a slow real pole
    // (−0.5 /s) whose tail in v_ps outlives mode 1 (ζ = 3.6 % there) and
    // biases late zero crossings; the frequency itself is not in question.
    let mut c = cfg();
    c.hub.damping = 0.0;
    let (model, mut p) = params(&c, 8, c.plant.substeps);
    p.surface_y = 10.0;
    let rm = p.model.clone();
    let spectrum = modal::second_order(&rm.mass, &rm.damping, &rm.stiffness).unwrap();
    let first = &spectrum.modes[0];
    assert!(
        first.omega_n > model.omega[0],
        "the joint's freedom raises mode 1"
    );
    let mut link = dynamics::build(&p).unwrap();
    let (q, qd) = deflected(&model, 0.01, 0.0, 0.0);
    link.set_state(&q, &qd).unwrap();
    let dt = link_period(&p);
    let mut prev = link.output().v_ps[0];
    let mut crossings = Vec::new();
    for _ in 0..120_000 {
        link.advance(&Drive::default());
        let v = link.output().v_ps[0];
        let t = link.time();
        if t > 2.0 && prev.signum() != v.signum() && prev != 0.0 {
            // Linear interpolation between samples.
            crossings.push(t - dt + dt * prev / (prev - v));
        }
        prev = v;
    }
    let k = crossings.len() - 1;
    assert!(k > 40, "{k} half periods");
    let omega = std::f64::consts::PI * k as f64 / (crossings[k] - crossings[0]);
    let err = (omega - first.omega_d).abs() / first.omega_d;
    println!(
        "measured ω = {omega:.5} rad/s, model ω_d = {:.5} rad/s ({:.2e}), clamped ω1 = {:.3}",
        first.omega_d, err, model.omega[0]
    );
    assert!(err < 5e-3, "relative error {err:.3e}");
}

fn link_period(p: &plant_sim::LinkParams) -> f64 {
    p.period
}

#[test]
fn onset_of_free_rigid_motion_is_located_to_round_off() {
    // B = 0, q_b = 0, θ̇ = const: M q̈ = 0, so y(t) = y0 + ẏ·t exactly and
    // the onset is at t* = (y_s − y0)/ẏ, between sub-steps.
    let c = cfg();
    let (_, mut p) = undamped(&c, 8, c.plant.substeps);
    let lever = p.model.j_e[0];
    let rate = 0.2; // rad/s
    let y0 = 0.0;
    p.surface_y = 0.012_345_678_9;
    let t_star = (p.surface_y - y0) / (lever * rate);
    let h = p.period / f64::from(p.substeps);
    let mut link = dynamics::build(&p).unwrap();
    let mut qd = vec![0.0; 9];
    qd[0] = rate;
    link.set_state(&[0.0; 9], &qd).unwrap();
    while link.time() < t_star + 0.01 {
        link.advance(&Drive::default());
    }
    let out = link.output();
    assert_eq!(out.onsets, 1);
    let t = out.last_onset_time.unwrap();
    println!(
        "onset {t:.15} s, analytic {t_star:.15} s, error {:.2e} s",
        t - t_star
    );
    assert!((t - t_star).abs() < 1e-6 * h, "error {:.3e} s", t - t_star);
    assert!((out.last_onset_speed - lever * rate).abs() < 1e-12);
    assert!(out.contact_force > 0.0);
}

#[test]
fn onset_of_a_vibrating_link_is_located_far_inside_a_substep() {
    // A flexible approach under constant torque with the default damping:
    // no closed form, so compare with the same run at 40× finer sub-steps.
    // The located onset and loss times agree to far below one sub-step
    // (10 µs); without location they would be quantised to it.
    let c = cfg();
    let run = |substeps: u32| {
        let (_, mut p) = params(&c, 8, substeps);
        p.surface_y = 0.01;
        let mut link = dynamics::build(&p).unwrap();
        let drive = Drive {
            torque: 0.3,
            ..Drive::default()
        };
        let mut firsts = (None, None);
        while link.time() < 0.6 {
            link.advance(&drive);
            let o = link.output();
            if firsts.0.is_none() {
                firsts.0 = o.last_onset_time;
            }
            if firsts.1.is_none() {
                firsts.1 = o.last_loss_time;
            }
        }
        (firsts.0.unwrap(), firsts.1.unwrap(), link.output().onsets)
    };
    let (onset, loss, n) = run(10);
    let (onset_ref, loss_ref, n_ref) = run(400);
    let h = 1e-5;
    println!(
        "onset {onset:.12} vs {onset_ref:.12} ({:.2e} s); loss {loss:.12} vs {loss_ref:.12} ({:.2e} s); onsets {n}/{n_ref}",
        onset - onset_ref,
        loss - loss_ref
    );
    assert!(n >= 2, "the tip should bounce: {n} onsets");
    assert!((onset - onset_ref).abs() < 1e-3 * h);
    assert!((loss - loss_ref).abs() < 1e-3 * h);
}

#[test]
fn contact_potential_keeps_energy_through_an_impact() {
    // Undamped, unforced impact: the Hertz law is conservative, so the
    // energy (kinetic + elastic + (2/5)K_e δ^2.5) survives the impact and
    // the rebound, which is what the event location buys.
    let c = cfg();
    let (_, mut p) = undamped(&c, 8, c.plant.substeps);
    p.surface_y = 0.002;
    let mut link = dynamics::build(&p).unwrap();
    let mut qd = vec![0.0; 9];
    qd[0] = 0.2;
    link.set_state(&[0.0; 9], &qd).unwrap();
    let e0 = link.output().energy;
    let mut worst = 0.0_f64;
    let mut peak = 0.0_f64;
    for _ in 0..5_000 {
        link.advance(&Drive::default());
        let o = link.output();
        peak = peak.max(o.contact_force);
        worst = worst.max((o.energy - e0).abs() / e0);
    }
    let o = link.output();
    println!(
        "impacts {} losses {} peak {peak:.2} N, energy drift {worst:.2e}",
        o.onsets, o.losses
    );
    assert!(o.onsets >= 1 && o.losses >= 1 && peak > 1.0);
    assert!(worst < 1e-6, "energy drift {worst:.3e}");
}

#[test]
fn piezo_energy_removed_closes_the_energy_balance() {
    // B = 0, τ = 0: the only work on the link is the piezos'. So
    // E(0) − E(T) must equal −∫ v_paᵀB̄pᵀq̇_b dt, with the voltages the
    // amplifiers really produce (lagged, clamped) under a damping feedback.
    let c = cfg();
    let (model, mut p) = undamped(&c, 8, c.plant.substeps);
    p.surface_y = 10.0;
    let mut plant = Plant::from_params(&p, &c, &PlantOptions::default()).unwrap();
    let (q, qd) = deflected(&model, 0.01, 0.0, 0.0);
    plant.link_mut().set_state(&q, &qd).unwrap();
    let mut m = plant.initial_measurement();
    let e0 = m.truth.energy;
    let mut peak_v = 0.0_f64;
    for k in 0..5_000u64 {
        // A stand-in mode-1 damper: every channel pushes against the tip
        // velocity (mode 1 has B̄p > 0 on every channel); peaks near 70 V.
        let v = [-600.0 * m.truth.tip_y_dot; 4];
        m = plant.step(Some(&command(k + 1, 0.0, &v)), Watch::Off);
        peak_v = peak_v.max(m.truth.applied_v_pa[0].abs());
    }
    let removed = m.truth.piezo_energy_removed;
    let lost = e0 - m.truth.energy;
    println!(
        "E0 {e0:.6e} J, lost {lost:.9e} J, piezo removed {removed:.9e} J ({:.1e} of E0), peak |v| {peak_v:.1} V",
        (lost - removed) / e0
    );
    assert!(removed > 0.1 * e0, "the feedback damps: {removed} of {e0}");
    assert!(
        (lost - removed).abs() < 1e-8 * e0,
        "balance off by {:.3e}",
        lost - removed
    );
}

#[test]
fn arrowhead_and_dense_paths_agree() {
    // The O(D) Schur-complement solve and the dense M⁻¹ products are two
    // independent implementations of Eq. 4; through an approach, impacts,
    // damping and piezo drive they agree to round-off.
    let c = cfg();
    let (_, p) = params(&c, 8, c.plant.substeps);
    assert!(Link::<9>::new(&p).unwrap().is_arrowhead());
    assert!(!Link::<9>::with_solver(&p, true).unwrap().is_arrowhead());
    let mut fast = dynamics::build_with(&p, false).unwrap();
    let mut dense = dynamics::build_with(&p, true).unwrap();
    let mut drive = Drive {
        torque: 0.4,
        rate: 2.0 * std::f64::consts::PI * 5000.0,
        ..Drive::default()
    };
    for k in 0..6_000 {
        // A voltage that switches every 5 ms, with the amplifier transient.
        let target = if (k / 50) % 2 == 0 { 80.0 } else { -80.0 };
        drive.v_hold = [target, -target, target, 0.0, 0.0, 0.0, 0.0, 0.0];
        drive.v_transient = [0.0; 8];
        fast.advance(&drive);
        dense.advance(&drive);
    }
    let (a, b) = (fast.output(), dense.output());
    println!("fast {a:?}\ndense {b:?}");
    assert!(a.onsets >= 1 && a.onsets == b.onsets);
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-12);
    assert!(rel(a.tip_y, b.tip_y) < 1e-9);
    assert!(rel(a.energy, b.energy) < 1e-9);
    assert!(rel(a.piezo_energy_removed, b.piezo_energy_removed) < 1e-9);
    assert!((a.last_onset_time.unwrap() - b.last_onset_time.unwrap()).abs() < 1e-12);
    for i in 0..4 {
        assert!((a.v_ps[i] - b.v_ps[i]).abs() < 1e-9 * a.v_ps[i].abs().max(1.0));
    }
}

#[test]
fn every_size_builds_and_rejects_the_rest() {
    let c = cfg();
    for modes in [1, 4, 16] {
        let (_, p) = params(&c, modes, 2);
        let mut l = dynamics::build(&p).unwrap();
        assert_eq!(l.dof(), modes + 1);
        l.advance(&Drive::default());
    }
    let (_, p) = params(&c, 4, 2);
    let e = Link::<9>::new(&p).unwrap_err();
    assert!(e.to_string().contains("expected 9x9"), "{e}");
}

/// The mechanical energy of an undamped, unforced link after its first
/// contact, relative to before, with restitution `e`.
fn energy_ratio_after_first_impact(e: f64) -> (f64, f64) {
    let c = cfg();
    let (_, mut p) = undamped(&c, 8, c.plant.substeps);
    p.surface_y = 0.002;
    p.restitution = e;
    let mut link = dynamics::build(&p).unwrap();
    let mut qd = vec![0.0; 9];
    qd[0] = 0.2;
    link.set_state(&[0.0; 9], &qd).unwrap();
    let e0 = link.output().energy;
    let mut speed_in = 0.0;
    loop {
        link.advance(&Drive::default());
        let o = link.output();
        if o.onsets == 1 {
            speed_in = o.last_onset_speed;
        }
        if o.losses >= 1 {
            // The tip's own rebound speed right after separation.
            return (o.energy / e0, -o.tip_y_dot / speed_in);
        }
        assert!(link.time() < 1.0, "no rebound");
    }
}

#[test]
fn hunt_crossley_restitution_dissipates_as_configured() {
    // e = 1 is the pure Hertz law: nothing is lost in the contact. With
    // e < 1 the Hunt–Crossley damping takes a share of the energy that
    // grows as e falls; for a lumped mass it would be 1 − e². Here part of
    // the energy sits in the beam, which the contact does not touch, so
    // the loss is smaller than that, but of the same order and monotone.
    let (r1, v1) = energy_ratio_after_first_impact(1.0);
    let (r8, v8) = energy_ratio_after_first_impact(0.8);
    let (r5, v5) = energy_ratio_after_first_impact(0.5);
    println!(
        "energy kept: e=1 {r1:.4}, e=0.8 {r8:.4}, e=0.5 {r5:.4}; tip rebound/onset speed {v1:.3} {v8:.3} {v5:.3}"
    );
    assert!((r1 - 1.0).abs() < 1e-6, "{r1}");
    assert!(r8 < 0.99 && r8 > 1.0 - (1.0 - 0.64) * 1.2, "{r8}");
    assert!(r5 < r8 && r5 > 1.0 - (1.0 - 0.25) * 1.2, "{r5}");
    assert!(v5 < v8 && v8 < v1, "{v1} {v8} {v5}");
}

#[test]
fn hunt_crossley_force_of_a_lumped_mass_rebounds_at_e_times_v() {
    // One mass on the contact alone, integrated finely: the definition of
    // the coefficient of restitution, v_out = e·v_in, to first order in
    // (1 − e) (Hunt & Crossley's λ = 3(1 − e)/(2 v_in)).
    let (m, ke, v_in) = (0.5, 1e6, 0.1);
    for e in [0.95, 0.9, 0.8] {
        let lambda = 1.5 * (1.0 - e) / v_in;
        let (mut x, mut v) = (0.0f64, v_in);
        let h = 1e-7;
        let acc = |x: f64, v: f64| -dynamics::hunt_crossley_force(ke, lambda, x, v) / m;
        loop {
            let (k1x, k1v) = (v, acc(x, v));
            let (k2x, k2v) = (v + 0.5 * h * k1v, acc(x + 0.5 * h * k1x, v + 0.5 * h * k1v));
            let (k3x, k3v) = (v + 0.5 * h * k2v, acc(x + 0.5 * h * k2x, v + 0.5 * h * k2v));
            let (k4x, k4v) = (v + h * k3v, acc(x + h * k3x, v + h * k3v));
            x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
            if x <= 0.0 {
                break;
            }
        }
        let ratio = -v / v_in;
        println!("e = {e}: v_out/v_in = {ratio:.4}");
        // First order in (1 − e): the error is O((1 − e)²).
        assert!(
            (ratio - e).abs() < 1.5 * (1.0 - e).powi(2),
            "{ratio} vs {e}"
        );
    }
}

#[test]
fn output_delay_of_one_period_shifts_the_response_by_one_period() {
    // From rest, a delay of exactly T is a one-period shift: the delayed
    // plant after n + 1 periods is where the undelayed one was after n.
    let mut c = cfg();
    c.scenario.surface_y = 0.002;
    let opts = PlantOptions {
        lockstep: true,
        ..Default::default()
    };
    let mut a = Plant::new(&c, &opts).unwrap();
    let mut d = c.clone();
    d.plant.output_delay = 1.0 / c.control.rate_hz;
    let mut b = Plant::new(&d, &opts).unwrap();
    let cmd = |k: u64| {
        command(
            k,
            0.5 * ((k as f64) * 0.01).sin() + 0.3,
            &[50.0, -20.0, 0.0, 10.0],
        )
    };
    let mut ya = Vec::new();
    for k in 1..=3000u64 {
        ya.push(a.step(Some(&cmd(k)), Watch::Off).truth);
    }
    let _ = b.step(Some(&cmd(1)), Watch::Off);
    for k in 2..=3001u64 {
        let tb = b.step(Some(&cmd(k)), Watch::Off).truth;
        let ta = ya[(k - 2) as usize];
        let scale = ta.tip_y.abs().max(1e-6);
        assert!(
            (tb.tip_y - ta.tip_y).abs() < 1e-9 * scale + 1e-15,
            "period {k}: {} vs {}",
            tb.tip_y,
            ta.tip_y
        );
        assert!((tb.contact_force - ta.contact_force).abs() < 1e-6 * ta.contact_force.max(1.0));
    }
    assert!(
        ya.last().unwrap().contact_onsets >= 1,
        "the run should reach the surface"
    );
}

#[test]
fn half_period_output_delay_lies_between_none_and_one_period() {
    // The tip's position after a torque step, delayed by 0, T/2 and T: the
    // half-period response sits between the other two at every period
    // (whichever way the tip moves; it first swings back: the flexible
    // link is non-minimum phase from the joint to the tip).
    let c = cfg();
    let opts = PlantOptions {
        lockstep: true,
        ..Default::default()
    };
    let tip = |delay: f64| {
        let mut d = c.clone();
        d.plant.output_delay = delay;
        let mut p = Plant::new(&d, &opts).unwrap();
        (1..=200u64)
            .map(|k| p.step(Some(&command(k, 1.0, &[])), Watch::Off).truth.tip_y)
            .collect::<Vec<_>>()
    };
    let t = 1.0 / c.control.rate_hz;
    let (y0, yh, y1) = (tip(0.0), tip(0.5 * t), tip(t));
    for k in 1..200 {
        let (lo, hi) = (y0[k].min(y1[k]), y0[k].max(y1[k]));
        assert!(
            lo < yh[k] && yh[k] < hi,
            "period {k}: {} {} {}",
            y0[k],
            yh[k],
            y1[k]
        );
    }
}

/// The generalised momentum of the joint, (M·q̇)₀ [N·m·s], of a link.
fn joint_momentum(link: &dyn plant_sim::Dynamics, mass: &nalgebra::DMatrix<f64>) -> f64 {
    let d = link.dof();
    let (mut q, mut v) = (vec![0.0; d], vec![0.0; d]);
    link.state(&mut q, &mut v).unwrap();
    (0..d).map(|j| mass[(0, j)] * v[j]).sum()
}

#[test]
fn drive_transient_is_integrated_exactly() {
    // B = 0 and K₀ = 0 (the joint is unsprung): row 0 of Eq. 4 is
    // d/dt (M·q̇)₀ = τ(t). With the drive's current loop τ(t) = 1 − e^(−r·t),
    // (M·q̇)₀(T) = T − (1 − e^(−r·T))/r exactly.
    let c = cfg();
    let (_, p) = undamped(&c, 8, c.plant.substeps);
    let mut link = dynamics::build(&p).unwrap();
    let r = 2.0 * std::f64::consts::PI * 1000.0;
    let drive = Drive {
        torque: 1.0,
        torque_transient: -1.0,
        torque_rate: r,
        ..Drive::default()
    };
    // One period with the transient. The curve is evaluated exactly at
    // each RK4 stage; what remains is RK4's quadrature error of e^(−r·t),
    // O((r·h)⁴) relative per sub-step: 1.6e-8 here, where a torque held at
    // its start value (0) would be 100 % off and one held at its target
    // 41 % off (r·T = 0.63).
    link.advance(&drive);
    let t = p.period;
    let expect = t - (1.0 - (-r * t).exp()) / r;
    let got = joint_momentum(link.as_ref(), &p.model.mass);
    assert!((got - expect).abs() < 1e-6 * expect, "{got} vs {expect}");
}

#[test]
fn coulomb_friction_holds_below_and_subtracts_above_its_level() {
    // F_c = 0.05 N·m on the undamped link, from rest.
    let c = cfg();
    let (_, mut p) = undamped(&c, 8, c.plant.substeps);
    p.coulomb_friction = 0.05;
    let omega_s = plant_sim::dynamics::COULOMB_REGULARISATION;
    // Below: τ = 0.025 N·m = F_c/2. The joint creeps at most at
    // ω_s·atanh(1/2) (the flexible modes ring around it, bounded).
    let mut link = dynamics::build(&p).unwrap();
    let drive = Drive {
        torque: 0.025,
        ..Drive::default()
    };
    let mut max_rate: f64 = 0.0;
    for _ in 0..5_000 {
        link.advance(&drive);
        max_rate = max_rate.max(link.output().theta_dot.abs());
    }
    assert!(
        max_rate < 2.0 * omega_s * 0.5f64.atanh(),
        "creep {max_rate} rad/s"
    );
    // Above: τ = 0.2 N·m. Once moving, d/dt (M·q̇)₀ = τ − F_c, so over
    // 0.5 s the momentum grows by (0.2 − 0.05)·0.5 = 0.075 N·m·s (less
    // the few ms it takes to leave the stiction band).
    let mut link = dynamics::build(&p).unwrap();
    let drive = Drive {
        torque: 0.2,
        ..Drive::default()
    };
    for _ in 0..5_000 {
        link.advance(&drive);
        assert!(link.output().theta_dot > -1e-3, "never slides backwards");
    }
    let got = joint_momentum(link.as_ref(), &p.model.mass);
    assert!(
        (got - 0.075).abs() < 0.01 * 0.075,
        "momentum {got} vs 0.075 N·m·s"
    );
}
