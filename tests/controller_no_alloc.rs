//! `Controller::step` (and the calls the RT loop makes around it: `stage`,
//! `operator`, `events`, `counters`) must never allocate. A counting global
//! allocator records every allocation made on this thread while armed, and
//! the test drives ≥ 100 000 cycles through every mode, with dropped,
//! invalid and out-of-sequence measurements, live parameter changes,
//! operator requests, refusals and a fault, against a small rigid-link
//! plant with Hertz contact. Zero allocations are allowed.

use flexlink::controller::{Controller, ControllerParams, ParamUpdate};
use flexlink::protocol::{MAX_CHANNELS, Measurement, request_kind};
use flexlink::rt::alloc::{enter_rt_section, leave_rt_section, thread_rt_counts};
use flexlink::supervisor::{Event, Mode};
use flexlink_model::config::{Config, Gains, Profile, SquareGain};
use flexlink_model::stability::force_margin::KpfLimits;

// The project's counting allocator (`rt::alloc`), as flexlinkd installs
// it: this thread's calls inside its RT section are counted.
#[global_allocator]
static GLOBAL: flexlink::rt::alloc::CountingAlloc = flexlink::rt::alloc::CountingAlloc::new();

/// A rigid link against a Hertz surface: J θ̈ = τ − b θ̇ − ℓ f,
/// f = K_e·max(ℓθ − y_s, 0)^1.5, ten semi-implicit Euler sub-steps per
/// period. Extra joint damping lets the force settle within the run.
struct Plant {
    /// Hertz stiffness at the lever [N/m^1.5].
    ke: f64,
    theta: f64,
    theta_dot: f64,
    t: f64,
}

impl Plant {
    const J: f64 = 0.175;
    const B: f64 = 5.0;
    const LEVER: f64 = 0.5;
    const SURFACE: f64 = 0.05;

    fn force(&self) -> f64 {
        let d = Self::LEVER * self.theta - Self::SURFACE;
        if d > 0.0 { self.ke * d * d.sqrt() } else { 0.0 }
    }

    fn advance(&mut self, torque: f64, period: f64) {
        let h = period / 10.0;
        for _ in 0..10 {
            let acc = (torque - Self::B * self.theta_dot - Self::LEVER * self.force()) / Self::J;
            self.theta_dot += h * acc;
            self.theta += h * self.theta_dot;
        }
        self.t += period;
    }
}

#[test]
fn step_never_allocates_paper_profile() {
    drive(Profile::Paper);
}

#[test]
fn step_never_allocates_flexlink_profile() {
    drive(Profile::Flexlink);
}

/// Drives every mode of a controller of `profile` (see the module docs).
fn drive(profile: Profile) {
    let loaded = Config::load(None).unwrap();
    let mut cfg = loaded.config.clone();
    cfg.control.profile = profile;
    let m = cfg.channels();
    let gains = Gains {
        source: "test".into(),
        g1: SquareGain::diagonal(m, 2.0),
        g2: SquareGain::diagonal(m, 1e-3),
    };
    let params = ControllerParams::from_config(&cfg, &gains, loaded.flexlink.as_ref(), true)
        .unwrap()
        .with_kpf_limits(KpfLimits::from_points(&[(0.1, 0.38), (10.0, 0.3), (59.0, 0.2)]).unwrap())
        .unwrap();
    let period = params.period;
    let mut c = Controller::new(params);
    let mut plant = Plant {
        // This rigid stand-in (no link, no tip mass) is not the plant the
        // flexlink law was synthesised on: its torque row (joint and force
        // rate) drives the stiffer contact unstable and the torque
        // interlock latches. A softer contact keeps every mode reachable
        // (with the gains re-synthesised for the corrected α, 3e4 no longer
        // reaches Regulate; 5e3…2e4 all do);
        // this test is about allocations, the loop on the real model is
        // checked in tests/e2e_demo.rs.
        ke: match profile {
            Profile::Paper => 1.0e6,
            Profile::Flexlink => 1.0e4,
        },
        theta: 0.0,
        theta_dot: 0.0,
        t: 0.0,
    };
    let mut seen = [false; 6];
    let mut events = [None::<Event>; 64];
    let mut n_events = 0usize;
    let mut refusals = 0u32;
    let mut seq = 0u64;
    let mut checksum = 0.0f64;
    const STEPS: u64 = 120_000;

    let (allocations_before, _) = thread_rt_counts();
    enter_rt_section();
    for k in 0..STEPS {
        seq += 1;
        let mut meas = Measurement {
            seq,
            stamp_ns: seq * 100_000,
            command_seq: seq - 1,
            theta: plant.theta,
            theta_dot: plant.theta_dot,
            force: plant.force(),
            v_ps: [0.0; MAX_CHANNELS],
            channels: m as u32,
            ..Default::default()
        };
        for i in 0..m {
            meas.v_ps[i] = 0.01 * (plant.t * (40.0 + 10.0 * i as f64)).sin();
        }
        if k == 60_000 {
            meas.force = 100.0; // over supervisor.force_limit: Fault
        }
        if k % 1999 == 7 {
            meas.theta = f64::NAN; // one rejection, no fault
        }
        if k % 4001 == 11 {
            seq += 1; // a jump: one rejection, re-anchored
        }
        let fresh = if k % 997 == 3 { None } else { Some(&meas) };
        match k {
            30_000 => {
                c.stage(ParamUpdate::DesiredForce(2.5)).unwrap();
                c.stage(ParamUpdate::Kpf(0.25)).unwrap();
            }
            35_000 => c.stage(ParamUpdate::Structural(false)).unwrap(),
            36_000 => c.stage(ParamUpdate::Structural(true)).unwrap(),
            40_000 => c.operator(request_kind::STOP).unwrap(),
            40_100 | 60_100 => c.operator(request_kind::RESET).unwrap(),
            40_200 | 60_200 => c.operator(request_kind::START).unwrap(),
            80_000 => {
                refusals += c.operator(request_kind::START).is_err() as u32;
                refusals += c.operator(99).is_err() as u32;
                refusals += c.stage(ParamUpdate::Kpf(5.0)).is_err() as u32;
                refusals += c.stage(ParamUpdate::DesiredForce(f64::NAN)).is_err() as u32;
                refusals += ParamUpdate::from_wire(77, 0.0).is_err() as u32;
            }
            _ => {}
        }
        let cmd = c.step(fresh, k as f64 * period);
        for e in c.events() {
            events[n_events % events.len()] = Some(*e);
            n_events += 1;
        }
        seen[Mode::from_wire(cmd.mode).unwrap().wire() as usize] = true;
        checksum += cmd.torque + cmd.v_pa[0];
        let applied = if cmd.enable == 1 { cmd.torque } else { 0.0 };
        plant.advance(applied, period);
    }
    let counters = c.counters();
    leave_rt_section();

    assert_eq!(
        thread_rt_counts().0 - allocations_before,
        0,
        "allocations in the RT path"
    );
    assert!(checksum.is_finite());
    assert_eq!(counters.cycles, STEPS);
    assert!(counters.rejections >= 60, "{counters:?}");
    assert_eq!(refusals, 5);
    assert!(n_events > 10, "{n_events}");
    let names = [
        "idle", "approach", "contact", "regulate", "fault", "stopped",
    ];
    for (i, s) in seen.iter().enumerate() {
        assert!(s, "mode {} never reached", names[i]);
    }
}

/// The identification plan's per-cycle call, over a whole default
/// experiment (hold, ramp, transient, measured periods and past the end),
/// allocates nothing.
#[test]
fn identify_excitation_never_allocates() {
    let cfg = Config::load(None).unwrap().config;
    let plan =
        flexlink_model::identify::Plan::new(&cfg.identify, cfg.control.rate_hz, cfg.channels())
            .unwrap();
    let mut out = flexlink_model::identify::Excitation::default();
    let mut sum = 0.0;
    let (allocations_before, _) = thread_rt_counts();
    enter_rt_section();
    for n in 0..plan.total_cycles() + 1000 {
        plan.excitation(n, &mut out);
        sum += out.torque.abs() + out.v_pa[0].abs();
    }
    leave_rt_section();
    assert_eq!(
        thread_rt_counts().0 - allocations_before,
        0,
        "allocations in the plan's excitation"
    );
    assert!(sum > 0.0 && sum.is_finite());
}

/// A whole identification run through `Controller::step` (request, hold,
/// tare, excitation, the end into Stopped), then a second one that the
/// force guard aborts on a rigid surface the excitation reaches, a reset
/// and a refused request: no allocation anywhere.
#[test]
fn identify_run_never_allocates() {
    let loaded = Config::load(None).unwrap();
    let mut cfg = loaded.config.clone();
    cfg.control.profile = Profile::Paper;
    // 0.3 s: hold 0.1 s (the tare's), then 1 + 1 + 2 periods of 50 ms.
    cfg.identify.hold_seconds = 0.1;
    cfg.identify.period_seconds = 0.05;
    cfg.identify.ramp_periods = 1;
    cfg.identify.transient_periods = 1;
    cfg.identify.periods = 2;
    cfg.supervisor.autostart = false;
    // This rigid stand-in moves the tip by ±50 µm; a guard of 50 mN trips
    // at 1.4 µm into its surface.
    cfg.identify.force_guard = 0.05;
    let m = cfg.channels();
    let gains = Gains {
        source: "test".into(),
        g1: SquareGain::diagonal(m, 2.0),
        g2: SquareGain::diagonal(m, 1e-3),
    };
    let params = ControllerParams::from_config(&cfg, &gains, None, true)
        .unwrap()
        .with_kpf_limits(KpfLimits::from_points(&[(0.1, 0.38), (59.0, 0.3)]).unwrap())
        .unwrap();
    let total = params.identify.as_ref().unwrap().total_cycles();
    let period = params.period;
    let mut c = Controller::new(params);
    let mut plant = Plant {
        ke: 1.0e6,
        theta: 0.0,
        theta_dot: 0.0,
        t: 0.0,
    };
    let mut seq = 0u64;
    let mut identify_cycles = 0u64;
    let mut modes = [0u64; 7];
    let mut surface: Option<f64> = None;
    let mut faults = 0u32;
    let (allocations_before, _) = thread_rt_counts();
    enter_rt_section();
    for k in 0..3 * total + 1500 {
        seq += 1;
        let mut meas = Measurement {
            seq,
            stamp_ns: (plant.t * 1e9) as u64 + 1,
            command_seq: seq - 1,
            theta: plant.theta,
            theta_dot: plant.theta_dot,
            // The second run's surface sits 10 µm from where the tip is
            // held: the excitation reaches it.
            force: surface.map_or(0.0, |y| {
                let d = Plant::LEVER * plant.theta - y;
                if d > 0.0 {
                    plant.ke * d * d.sqrt()
                } else {
                    0.0
                }
            }),
            channels: m as u32,
            ..Default::default()
        };
        meas.v_ps[0] = 0.01 * plant.theta_dot;
        if k == 5 {
            c.operator(request_kind::IDENTIFY).unwrap();
        }
        // The second run once the arm has come to rest after the first.
        if k == total + 1500 {
            surface = Some(Plant::LEVER * plant.theta + 1e-5);
            c.operator(request_kind::IDENTIFY).unwrap();
        }
        if k == 2 * total + 1500 {
            assert!(c.operator(request_kind::IDENTIFY).is_err());
            c.operator(request_kind::RESET).unwrap();
        }
        let cmd = c.step(Some(&meas), k as f64 * period);
        modes[cmd.mode as usize] += 1;
        faults |= cmd.faults;
        if cmd.mode == flexlink::protocol::mode::IDENTIFY && k < total + 1500 {
            identify_cycles += 1;
        }
        let applied = if cmd.enable == 1 { cmd.torque } else { 0.0 };
        plant.advance(applied, period);
    }
    leave_rt_section();
    assert_eq!(
        thread_rt_counts().0 - allocations_before,
        0,
        "allocations in an identification run"
    );
    assert_eq!(identify_cycles, total);
    assert_eq!(faults, flexlink::protocol::fault::IDENTIFY_GUARD);
    assert_eq!(c.mode(), Mode::Idle);
    assert!(
        modes[flexlink::protocol::mode::FAULT as usize] > 0,
        "{modes:?}"
    );
    assert!(
        modes[flexlink::protocol::mode::STOPPED as usize] > 0,
        "{modes:?}"
    );
    let _ = MAX_CHANNELS;
}
