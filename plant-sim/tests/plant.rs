//! The assembled plant: devices as seen on the wire, the watchdog, flags,
//! fault injection, and the lockstep loop's determinism.

mod common;

use std::collections::VecDeque;

use common::*;
use flexlink_protocol::{Command, MAX_CHANNELS, Measurement, plant_status};
use plant_sim::inject::Injection;
use plant_sim::pacing::{self, Endpoint, Pacing, RunEnd, RunSignals};
use plant_sim::{Plant, PlantOptions, Watch};

fn plant(opts: &PlantOptions) -> Plant {
    Plant::new(&cfg(), opts).unwrap()
}

#[test]
fn amplifier_bandwidth_and_limit_seen_in_truth() {
    let mut p = plant(&PlantOptions::default());
    let m0 = p.initial_measurement();
    assert_eq!(m0.seq, 1);
    assert_eq!(m0.stamp_ns, 0);
    assert_eq!(m0.truth.applied_v_pa, [0.0; MAX_CHANNELS]);
    // 100 V on channel 0, 500 V (beyond ±200 V) on channel 1.
    let c = command(1, 0.0, &[100.0, 500.0, -100.0, 0.0]);
    let tau_amp = 1.0 / (2.0 * std::f64::consts::PI * cfg().plant.amplifier_bandwidth_hz);
    for k in 1..=4u64 {
        let m = p.step(Some(&c), Watch::Off);
        let t = k as f64 * 1e-4;
        let rise = 1.0 - (-t / tau_amp).exp();
        let v = m.truth.applied_v_pa;
        assert!(
            (v[0] - 100.0 * rise).abs() < 1e-9,
            "{} vs {}",
            v[0],
            100.0 * rise
        );
        assert!((v[1] - 200.0 * rise).abs() < 1e-9);
        assert!((v[2] + 100.0 * rise).abs() < 1e-9);
        assert_eq!(v[4..], [0.0; 4]);
        assert_eq!(m.stamp_ns, k * 100_000);
        assert_eq!(m.seq, k + 1);
        assert_eq!(m.command_seq, 1);
    }
    // After many periods the lag has settled on the clamped ±200 V.
    for _ in 0..20 {
        p.step(Some(&c), Watch::Off);
    }
    let m = p.step(Some(&c), Watch::Off);
    assert!((m.truth.applied_v_pa[1] - 200.0).abs() < 1e-9);
}

#[test]
fn torque_is_clamped_and_enable_zero_means_safe() {
    let mut p = plant(&PlantOptions::default());
    p.initial_measurement();
    let m = p.step(Some(&command(1, 12.0, &[50.0; 4])), Watch::Off);
    assert_eq!(m.truth.applied_torque, 5.0);
    assert!(m.status & plant_status::ACTUATORS_ENABLED != 0);
    let m = p.step(Some(&command(2, -12.0, &[50.0; 4])), Watch::Off);
    assert_eq!(m.truth.applied_torque, -5.0);
    let mut off = command(3, 3.0, &[150.0; 4]);
    off.enable = 0;
    let before = m.truth.applied_v_pa[0];
    let m = p.step(Some(&off), Watch::Off);
    assert_eq!(m.truth.applied_torque, 0.0);
    assert!(m.status & plant_status::ACTUATORS_ENABLED == 0);
    // The amplifiers are commanded to 0 V and decay towards it.
    assert!(m.truth.applied_v_pa[0].abs() < 0.05 * before);
    for _ in 0..10 {
        p.step(None, Watch::Off);
    }
    let m = p.step(None, Watch::Off);
    assert!(m.truth.applied_v_pa.iter().all(|v| v.abs() < 1e-9));
    assert_eq!(m.command_seq, 3);
}

#[test]
fn watchdog_zeroes_actuators_after_timeout_and_clears_on_commands() {
    let mut p = plant(&PlantOptions::default());
    p.initial_measurement();
    let ms = 1_000_000_u64;
    let cmd = command(1, 2.0, &[100.0; 4]);
    // Commands every period (0.1 ms) for 1 ms of plant time; the last one
    // drives the period starting at 0.9 ms.
    for k in 0..10 {
        let m = p.step(Some(&command(k + 1, 2.0, &[100.0; 4])), Watch::Heard);
        assert!(m.status & plant_status::WATCHDOG_TRIPPED == 0);
    }
    let last_command = 9 * ms / 10;
    // The controller goes silent: the command is held while the periods end
    // at most 5 ms (the timeout) after the last command...
    loop {
        let m = p.step(None, Watch::Silent);
        if m.stamp_ns > last_command + 5 * ms {
            // ...and the first period that would end later is zeroed.
            assert!(m.status & plant_status::WATCHDOG_TRIPPED != 0);
            assert!(m.status & plant_status::ACTUATORS_ENABLED == 0);
            assert_eq!(m.truth.applied_torque, 0.0);
            break;
        }
        assert!(
            m.status & plant_status::WATCHDOG_TRIPPED == 0,
            "{}",
            m.stamp_ns
        );
        assert_eq!(m.truth.applied_torque, 2.0);
    }
    assert_eq!(p.watchdog_trips(), 1);
    for _ in 0..20 {
        let m = p.step(None, Watch::Silent);
        assert!(m.status & plant_status::WATCHDOG_TRIPPED != 0);
    }
    let m = p.step(None, Watch::Silent);
    assert!(m.truth.applied_v_pa.iter().all(|v| v.abs() < 1e-6));
    // A fresh command clears it and is applied at once.
    let m = p.step(Some(&cmd), Watch::Heard);
    assert!(m.status & plant_status::WATCHDOG_TRIPPED == 0);
    assert!(m.status & plant_status::ACTUATORS_ENABLED != 0);
    assert_eq!(m.truth.applied_torque, 2.0);
    assert_eq!(p.watchdog_trips(), 1);
}

#[test]
fn a_late_wake_up_with_a_command_never_trips_the_watchdog() {
    // The simulator stalls for 30 ms (six timeouts) while the controller
    // keeps sending: the wake-up integrates the missed periods with the
    // newest command and tells the watchdog the controller was alive.
    let mut p = plant(&PlantOptions::default());
    p.initial_measurement();
    p.step(Some(&command(1, 2.0, &[])), Watch::Heard);
    p.advance(Some(&command(2, 2.0, &[])), Watch::Heard);
    for _ in 1..300 {
        p.advance(None, Watch::Heard);
    }
    let m = p.measure();
    assert_eq!(p.watchdog_trips(), 0);
    assert!(m.status & plant_status::WATCHDOG_TRIPPED == 0);
    assert_eq!(m.truth.applied_torque, 2.0);
    // The same stall with nothing heard zeroes the outputs within the
    // timeout of plant time.
    for _ in 0..300 {
        p.advance(None, Watch::Silent);
    }
    assert_eq!(p.watchdog_trips(), 1);
    assert_eq!(p.measure().truth.applied_torque, 0.0);
}

#[test]
fn a_realtime_plant_refuses_a_watchdog_shorter_than_a_period() {
    let mut c = cfg();
    c.plant.watchdog_timeout = 5e-5; // half a 10 kHz period
    let e = Plant::new(&c, &PlantOptions::default()).unwrap_err();
    assert!(e.to_string().contains("plant.watchdog_timeout"), "{e}");
    // Lockstep has no watchdog to speak of.
    let lockstep = PlantOptions {
        lockstep: true,
        ..PlantOptions::default()
    };
    assert!(Plant::new(&c, &lockstep).is_ok());
}

#[test]
fn watchdog_is_inert_in_lockstep() {
    let mut p = plant(&PlantOptions {
        lockstep: true,
        ..PlantOptions::default()
    });
    let m = p.initial_measurement();
    assert!(m.status & plant_status::LOCKSTEP != 0);
    p.step(Some(&command(1, 1.0, &[])), Watch::Heard);
    for _ in 0..1000 {
        p.step(None, Watch::Silent);
    }
    let m = p.step(None, Watch::Silent);
    assert!(m.status & plant_status::WATCHDOG_TRIPPED == 0);
    assert_eq!(m.truth.applied_torque, 1.0);
}

#[test]
fn flags_truth_and_finish() {
    let mut p = plant(&PlantOptions {
        finish_after: Some(0.001),
        ..PlantOptions::default()
    });
    let m = p.initial_measurement();
    // The simulator reports what its drive and amplifiers apply (v4).
    let base = plant_status::SIMULATED | plant_status::TRUTH_VALID | plant_status::READBACK_VALID;
    assert_eq!(m.status, base);
    assert_eq!(m.channels, 4);
    assert_eq!(m.truth.surface_y, 0.05);
    let mut last = m;
    for k in 0..10 {
        last = p.step(Some(&command(k + 1, 0.5, &[])), Watch::Off);
        assert_eq!(last.status & plant_status::FINISHED != 0, k == 9, "{k}");
    }
    assert!((p.time() - 0.001).abs() < 1e-15);
    assert_eq!(last.stamp_ns, 1_000_000);
    assert!(last.truth.tip_y > 0.0 && last.truth.tip_y_dot > 0.0);
    assert_eq!(last.truth.contact_onsets, 0);
}

#[test]
fn injected_faults_and_channel_override_reach_the_wire() {
    let inj: Vec<Injection> = [
        "theta:nan@0.0002",
        "vps.2:value=5000@0.0003x2",
        "seq:jump@0.0005",
    ]
    .iter()
    .map(|s| s.parse().unwrap())
    .collect();
    let mut p = plant(&PlantOptions {
        injections: inj,
        channels_out: Some(6),
        ..PlantOptions::default()
    });
    let mut ms = vec![p.initial_measurement()];
    for k in 0..7 {
        ms.push(p.step(Some(&command(k + 1, 1.0, &[10.0; 4])), Watch::Off));
    }
    let seqs: Vec<u64> = ms.iter().map(|m| m.seq).collect();
    assert_eq!(seqs, [1, 2, 3, 4, 5, 7, 8, 9]);
    assert!(ms.iter().all(|m| m.channels == 6));
    assert!(ms.iter().all(|m| m.v_ps[4] == 0.0 && m.v_ps[5] == 0.0));
    let nan: Vec<bool> = ms.iter().map(|m| m.theta.is_nan()).collect();
    assert_eq!(nan, [false, false, true, false, false, false, false, false]);
    let hit: Vec<bool> = ms.iter().map(|m| m.v_ps[2] == 5000.0).collect();
    assert_eq!(hit, [false, false, false, true, true, false, false, false]);
    // The truth is never corrupted.
    assert!(ms.iter().all(|m| m.truth.tip_y.is_finite()));
}

#[test]
fn exact_sensor_option_changes_vps_only() {
    let run = |exact| {
        let mut p = plant(&PlantOptions {
            exact_sensor: exact,
            ..PlantOptions::default()
        });
        p.initial_measurement();
        let mut m = Measurement::default();
        for k in 0..50 {
            m = p.step(Some(&command(k + 1, 1.0, &[])), Watch::Off);
        }
        m
    };
    let (a, b) = (run(false), run(true));
    assert_eq!(a.truth, b.truth);
    assert_eq!(a.theta, b.theta);
    assert!(a.v_ps[0] != b.v_ps[0] && a.v_ps[0].signum() == b.v_ps[0].signum());
}

/// An in-memory endpoint with a controller inside: every published sample
/// is answered with one command, as flexlinkd does in lockstep.
struct Loopback {
    controller: TestController,
    inbox: VecDeque<Command>,
    log: Vec<Measurement>,
}

impl Endpoint for Loopback {
    type Error = std::convert::Infallible;

    fn read_command(&mut self) -> Result<Option<Command>, Self::Error> {
        Ok(self.inbox.pop_front())
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error> {
        self.log.push(*m);
        self.inbox.push_back(self.controller.answer(m));
        Ok(())
    }
}

fn lockstep_run() -> Vec<Measurement> {
    let mut c = cfg();
    c.plant.sensors.force_noise = 0.05;
    c.plant.sensors.vps_noise = 0.01;
    c.plant.sensors.encoder_resolution = 1e-5;
    let mut p = Plant::new(
        &c,
        &PlantOptions {
            lockstep: true,
            finish_after: Some(0.8),
            ..PlantOptions::default()
        },
    )
    .unwrap();
    let mut ep = Loopback {
        controller: TestController::new(0.11),
        inbox: VecDeque::new(),
        log: Vec::new(),
    };
    let s = pacing::run(&mut p, &mut ep, Pacing::Lockstep, &RunSignals::default()).unwrap();
    assert_eq!(s.end, RunEnd::Finished);
    assert_eq!(s.periods, 8000);
    assert_eq!(s.commands, 8000);
    ep.log
}

#[test]
fn lockstep_runs_are_bit_identical() {
    let (a, b) = (lockstep_run(), lockstep_run());
    assert_eq!(a.len(), 8001);
    assert_eq!(a[0].seq, 1);
    assert_eq!(a[0].stamp_ns, 0);
    for (k, m) in a.iter().enumerate() {
        assert_eq!(m.seq, k as u64 + 1);
        assert_eq!(m.stamp_ns, k as u64 * 100_000);
        assert!(m.status & plant_status::LOCKSTEP != 0);
    }
    // The run hits the surface (so events and noise are in the comparison).
    let last = a.last().unwrap();
    assert!(last.truth.contact_onsets >= 1, "no impact");
    assert!(last.status & plant_status::FINISHED != 0);
    assert!(a.iter().zip(&b).all(|(x, y)| bytes(x) == bytes(y)));
}

#[test]
fn stop_flag_zeroes_actuators_and_publishes_a_last_sample() {
    struct Stopper {
        inner: Loopback,
        signals: std::sync::Arc<RunSignals>,
    }
    impl Endpoint for Stopper {
        type Error = std::convert::Infallible;
        fn read_command(&mut self) -> Result<Option<Command>, Self::Error> {
            self.inner.read_command()
        }
        fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error> {
            if m.seq == 100 {
                self.signals
                    .stop
                    .store(true, std::sync::atomic::Ordering::Relaxed);
            }
            self.inner.publish(m)
        }
    }
    let signals = std::sync::Arc::new(RunSignals::default());
    let mut ep = Stopper {
        inner: Loopback {
            controller: TestController::new(0.11),
            inbox: VecDeque::new(),
            log: Vec::new(),
        },
        signals: signals.clone(),
    };
    let mut p = plant(&PlantOptions {
        lockstep: true,
        ..PlantOptions::default()
    });
    let s = pacing::run(&mut p, &mut ep, Pacing::Lockstep, &signals).unwrap();
    assert!(signals.alive.load(std::sync::atomic::Ordering::Relaxed) >= 100);
    assert_eq!(s.end, RunEnd::Stopped);
    let last = ep.inner.log.last().unwrap();
    assert_eq!(last.seq, 101);
    assert_eq!(last.truth.applied_torque, 0.0);
    assert!(last.status & plant_status::ACTUATORS_ENABLED == 0);
}

#[test]
fn realtime_pacing_keeps_seq_and_clock_and_trips_the_watchdog() {
    // A controller that answers the samples of the first 10 ms of plant
    // time, then goes silent. (Plant time, not a sample count: a slow debug
    // build catches up several periods per wake-up.)
    struct Quits(Loopback);
    impl Endpoint for Quits {
        type Error = std::convert::Infallible;
        fn read_command(&mut self) -> Result<Option<Command>, Self::Error> {
            self.0.read_command()
        }
        fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error> {
            self.0.log.push(*m);
            if m.stamp_ns - self.0.log[0].stamp_ns < 10_000_000 {
                self.0.inbox.push_back(self.0.controller.answer(m));
            }
            Ok(())
        }
    }
    let mut p = plant(&PlantOptions {
        finish_after: Some(0.05),
        ..PlantOptions::default()
    });
    let mut ep = Quits(Loopback {
        controller: TestController::new(0.11),
        inbox: VecDeque::new(),
        log: Vec::new(),
    });
    let s = pacing::run(&mut p, &mut ep, Pacing::Realtime, &RunSignals::default()).unwrap();
    let log = &ep.0.log;
    assert_eq!(s.end, RunEnd::Finished);
    assert_eq!(s.periods, 500);
    // One sample per wake-up: seq counts samples; late wake-ups integrate
    // the missed periods, which shows in the stamps only.
    assert_eq!(log.len() as u64, 501 - s.late_periods);
    let origin = log[0].stamp_ns;
    for (k, m) in log.iter().enumerate() {
        assert_eq!(m.seq, k as u64 + 1);
        assert_eq!((m.stamp_ns - origin) % 100_000, 0);
        assert!(m.status & plant_status::LOCKSTEP == 0);
    }
    assert!(log.windows(2).all(|w| w[1].stamp_ns > w[0].stamp_ns));
    assert_eq!(log.last().unwrap().stamp_ns - origin, 50_000_000);
    // The silence after 10 ms trips the watchdog: zero torque.
    assert_eq!(s.watchdog_trips, 1);
    let last = log.last().unwrap();
    assert!(last.status & plant_status::WATCHDOG_TRIPPED != 0);
    assert_eq!(last.truth.applied_torque, 0.0);
    // While the controller answered, it never tripped.
    assert!(
        log.iter()
            .take_while(|m| m.stamp_ns - origin <= 10_000_000)
            .all(|m| m.status & plant_status::WATCHDOG_TRIPPED == 0)
    );
}
