//! The supervisor's tare and contact detection fed by the simulator's own
//! force-cell model (`devices::ForceSensor`): the statistics a lab's load
//! cell would give it, not a hand-made sequence.
//!
//! - no false contact in 10 s of σ = 0.02 N noise, with and without a
//!   ±0.1 N offset and a thermal drift of 1 mN/s, at the default threshold
//!   (a drift d reaches the threshold `on` after on/d seconds of approach:
//!   the tare is taken again at every approach, not during one);
//! - the detection delay of a real Hertz impact stays within the stated
//!   bound (`debounce` − 1 periods after the first sample above `on`);
//! - a contact that is gone for `contact_loss_seconds` hands back to the
//!   approach law;
//! - a cell too noisy for a usable threshold is refused by name.

use flexlink::protocol::{Measurement, fault};
use flexlink::supervisor::{
    Cause, ContactDetector, Event, Events, Mode, Supervisor, SupervisorParams,
};
use flexlink_model::config::Config;
use plant_sim::devices::{ForceSensor, Gaussian};

const T: f64 = 1e-4;

fn supervisor() -> (Supervisor, SupervisorParams) {
    let cfg = Config::embedded_default().unwrap();
    let p = SupervisorParams::from_config(&cfg);
    (Supervisor::new(p), p)
}

fn meas(k: u64, force: f64) -> Measurement {
    Measurement {
        seq: k,
        stamp_ns: k * 100_000,
        command_seq: k.saturating_sub(1),
        force,
        channels: 4,
        ..Default::default()
    }
}

/// One cycle: observe, then a zero request (so that the supervisor's
/// phase 2 and 3 run as in the controller). Returns the mode and events.
fn cycle(s: &mut Supervisor, k: u64, force: f64) -> (Mode, Vec<Event>) {
    let mut ev = Events::new();
    let o = s.observe(Some(&meas(k, force)), k as f64 * T, &mut ev);
    if o.mode.is_active() {
        s.check_request(0.0, &Default::default(), k, &mut ev);
        s.outputs(false, 0.0, true, &mut ev);
    }
    (s.mode(), ev.as_slice().to_vec())
}

#[test]
fn no_false_contact_in_ten_seconds_of_noise_offset_or_drift() {
    for (bias, drift, seed) in [
        (0.0, 0.0, 1),
        (0.1, 0.0, 2),
        (-0.1, 0.0, 3),
        // A load cell's thermal drift: 1 mN/s (0.01 N over the 10 s).
        (0.1, 0.001, 4),
        (-0.1, -0.001, 5),
    ] {
        let (mut s, _) = supervisor();
        let mut cell = ForceSensor::new(0.02, bias, drift, 0.0, 0.0);
        let mut g = Gaussian::new(seed);
        let mut tare = None;
        for k in 1..=100_000u64 {
            let f = cell.measure(0.0, k as f64 * T, T, &mut g);
            let (mode, ev) = cycle(&mut s, k, f);
            for e in &ev {
                if let Event::TareFinished { tare: t, threshold } = e {
                    tare = Some((t.offset, t.sigma, *threshold));
                }
            }
            assert_eq!(
                mode,
                Mode::Approach,
                "bias {bias}, drift {drift}: left the approach at k = {k}: {ev:?}"
            );
        }
        let (offset, sigma, threshold) = tare.expect("the tare finished");
        assert!((offset - bias).abs() < 0.005, "offset {offset} vs {bias}");
        assert!((sigma - 0.02).abs() < 0.002, "sigma {sigma}");
        assert!((threshold - 5.0 * sigma).abs() < 1e-12, "{threshold}");
        assert_eq!(s.rejections(), 0, "a tared negative reading is accepted");
    }
}

#[test]
fn a_hertz_impact_is_detected_within_the_stated_delay() {
    // After the tare (σ = 0.02 N, offset 0.1 N), the tip meets the surface
    // at 0.1 m/s: f = K_e·(v·t)^1.5 with K_e = 1e6, read through the cell.
    let (_, p) = supervisor();
    let bound = ContactDetector::delay_periods(&p.detector);
    assert_eq!(bound, 2, "default debounce 3");
    for seed in 1..=20u64 {
        let (mut s2, _) = supervisor();
        let mut cell = ForceSensor::new(0.02, 0.1, 0.0, 0.0, 0.0);
        let mut g = Gaussian::new(seed);
        let mut k = 1u64;
        while k <= 2_000 {
            let f = cell.measure(0.0, k as f64 * T, T, &mut g);
            cycle(&mut s2, k, f);
            k += 1;
        }
        let on = s2.contact_threshold();
        let mut first_above = None;
        let mut detected = None;
        for j in 0..100u64 {
            let t = j as f64 * T;
            let truth = 1e6 * (0.1 * t).powf(1.5);
            let f = cell.measure(truth, (k + j) as f64 * T, T, &mut g);
            if first_above.is_none() && truth > on {
                first_above = Some(j);
            }
            let (mode, _) = cycle(&mut s2, k + j, f);
            if mode == Mode::Contact {
                detected = Some(j);
                break;
            }
        }
        let (a, d) = (first_above.unwrap(), detected.expect("detected"));
        // Noise may make it one sample early or late against the true
        // force's crossing; never more than the bound after it.
        assert!(
            d <= a + u64::from(bound) + 1,
            "seed {seed}: above at {a}, detected at {d}"
        );
    }
}

#[test]
fn a_contact_gone_for_the_loss_time_hands_back_to_the_approach() {
    let (mut s, p) = supervisor();
    let mut k = 1;
    while s.tare().2 != 2 {
        cycle(&mut s, k, 0.0);
        k += 1;
    }
    for _ in 0..3 {
        cycle(&mut s, k, 1.0);
        k += 1;
    }
    assert_eq!(s.mode(), Mode::Contact);
    // A bounce shorter than the loss time stays in contact.
    for _ in 0..(p.detector.loss_samples - 1) {
        assert_eq!(cycle(&mut s, k, 0.0).0, Mode::Contact);
        k += 1;
    }
    cycle(&mut s, k, 1.0);
    k += 1;
    // Gone for the whole loss time: Approach, with the cause named.
    let mut lost = None;
    for j in 0..p.detector.loss_samples {
        let (mode, ev) = cycle(&mut s, k, 0.0);
        k += 1;
        if mode == Mode::Approach {
            assert!(ev.iter().any(|e| matches!(
                e,
                Event::ModeChanged {
                    cause: Cause::ContactLost,
                    ..
                }
            )));
            lost = Some(j);
            break;
        }
    }
    assert_eq!(lost, Some(p.detector.loss_samples - 1));
    // The tare is kept: a new contact is detected on the same threshold.
    assert_eq!(s.tare().2, 2);
    for _ in 0..3 {
        cycle(&mut s, k, 1.0);
        k += 1;
    }
    assert_eq!(s.mode(), Mode::Contact);
}

#[test]
fn a_cell_too_noisy_for_a_usable_threshold_is_refused_by_name() {
    // 5σ > f_d/2 = 1 N needs σ > 0.2 N.
    let (mut s, _) = supervisor();
    let mut cell = ForceSensor::new(0.3, 0.0, 0.0, 0.0, 0.0);
    let mut g = Gaussian::new(9);
    let mut refused = None;
    for k in 1..=2_000u64 {
        let f = cell.measure(0.0, k as f64 * T, T, &mut g);
        let (mode, ev) = cycle(&mut s, k, f);
        if let Some(Event::TareRefused(r)) = ev.iter().find(|e| matches!(e, Event::TareRefused(_)))
        {
            refused = Some(r.to_string());
            assert_eq!(mode, Mode::Fault);
            break;
        }
    }
    let msg = refused.expect("the tare was refused");
    assert!(msg.starts_with("force sensor:"), "{msg}");
    assert_eq!(s.faults(), fault::FORCE_SENSOR);
}
