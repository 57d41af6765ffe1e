//! flexlink-conformance: the conformance suite every pair of plant-link
//! backends (a [`PlantIo`] for the controller, an [`Endpoint`] for the
//! plant or driver, the protocol crate's two traits) must pass.
//!
//! Test support, and only that: the crates that test a backend take it as
//! a dev-dependency, so none of its `expect`s is compiled into the daemon,
//! the simulator or a driver. It depends on the protocol crate alone, like
//! a driver, so a driver crate can run it against its own endpoint.
//!
//! iceoryx2 runs one generic suite over every implementation of a concept;
//! this is the same idea for the plant link. A backend's test hands
//! [`run_all`] a factory for freshly connected (controller side, plant
//! side) pairs, and every check below runs on its own pair. A real driver
//! backend linked into the daemon should pass it too.
//!
//! The checks panic with a message naming the check, the field and both
//! values, which is what a test wants.

use flexlink_protocol::{
    Command, Endpoint, MAX_CHANNELS, Measurement, PlantIo, PlantTruth, fault, mode, plant_status,
};

/// Cycles run by [`lockstep_cycles`] from [`run_all`].
pub const LOCKSTEP_CYCLES: u64 = 2_000;

/// Runs every check, each on a fresh pair from `make`.
pub fn run_all<C, P, F>(mut make: F)
where
    C: PlantIo,
    P: Endpoint,
    F: FnMut() -> (C, P),
{
    let checks: [fn(&mut C, &mut P); 7] = [
        nothing_to_read_at_first,
        measurement_read_once,
        command_read_once,
        newest_wins,
        command_arrives_intact,
        measurement_arrives_intact,
        sequence_numbers_preserved,
    ];
    for check in checks {
        let (mut c, mut p) = make();
        check(&mut c, &mut p);
    }
    let (mut c, mut p) = make();
    lockstep_cycles(&mut c, &mut p, LOCKSTEP_CYCLES);
}

/// A fresh pair has nothing to read on either side.
pub fn nothing_to_read_at_first<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P) {
    assert_eq!(
        c.read().expect("read"),
        None,
        "controller read on a fresh pair"
    );
    assert_eq!(
        p.read_command().expect("read_command"),
        None,
        "plant read_command on a fresh pair"
    );
}

/// One published measurement is read exactly once.
pub fn measurement_read_once<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P) {
    let m = sample_measurement(1);
    p.publish(&m).expect("publish");
    let got = c.read().expect("read").expect("the published measurement");
    assert_measurement_bits_eq(&m, &got, "measurement_read_once");
    assert_eq!(
        c.read().expect("read"),
        None,
        "second read of one measurement"
    );
    assert_eq!(
        c.read().expect("read"),
        None,
        "third read of one measurement"
    );
}

/// One written command is read exactly once.
pub fn command_read_once<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P) {
    let cmd = sample_command(1);
    c.write(&cmd).expect("write");
    let got = p
        .read_command()
        .expect("read_command")
        .expect("the command");
    assert_command_bits_eq(&cmd, &got, "command_read_once");
    assert_eq!(
        p.read_command().expect("read_command"),
        None,
        "second read of one command"
    );
}

/// When several samples arrive between two reads, the newest is returned
/// and the rest are gone; in both directions, and again after a read.
pub fn newest_wins<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P) {
    for burst in [2u64, 3, 5, 17] {
        let base = burst * 100;
        for k in 0..burst {
            p.publish(&sample_measurement(base + k)).expect("publish");
            c.write(&sample_command(base + k)).expect("write");
        }
        let m = c
            .read()
            .expect("read")
            .expect("a measurement after a burst");
        assert_eq!(
            m.seq,
            base + burst - 1,
            "newest_wins: measurement seq after a burst of {burst}"
        );
        assert_measurement_bits_eq(&sample_measurement(base + burst - 1), &m, "newest_wins");
        assert_eq!(c.read().expect("read"), None, "read after draining a burst");
        let cmd = p.read_command().expect("read_command").expect("a command");
        assert_eq!(
            cmd.seq,
            base + burst - 1,
            "newest_wins: command seq after a burst of {burst}"
        );
        assert_command_bits_eq(&sample_command(base + burst - 1), &cmd, "newest_wins");
        assert_eq!(
            p.read_command().expect("read_command"),
            None,
            "read_command after draining a burst"
        );
    }
}

/// Every command field arrives bit for bit, over all [`MAX_CHANNELS`]
/// channels, including negative zero, subnormals, infinities and a NaN
/// with a payload.
pub fn command_arrives_intact<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P) {
    let cmd = Command {
        seq: u64::MAX - 1,
        stamp_ns: 0x0123_4567_89AB_CDEF,
        measurement_seq: u64::MAX,
        torque: -0.0,
        v_pa: special_floats(),
        channels: MAX_CHANNELS as u32,
        enable: 1,
        mode: mode::REGULATE,
        faults: fault::STALE_MEASUREMENT | fault::NON_FINITE_OUTPUT,
    };
    c.write(&cmd).expect("write");
    let got = p
        .read_command()
        .expect("read_command")
        .expect("the command");
    assert_command_bits_eq(&cmd, &got, "command_arrives_intact");

    // And every channel on its own, so a channel swap cannot hide.
    for ch in 0..MAX_CHANNELS {
        let mut one = sample_command(10 + ch as u64);
        one.v_pa = [0.0; MAX_CHANNELS];
        one.v_pa[ch] = -(ch as f64 + 1.0) * 25.0;
        c.write(&one).expect("write");
        let got = p
            .read_command()
            .expect("read_command")
            .expect("the command");
        assert_command_bits_eq(&one, &got, "command_arrives_intact, one channel");
    }
}

/// Every measurement field, including the ground truth, arrives bit for
/// bit.
pub fn measurement_arrives_intact<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P) {
    let floats = special_floats();
    let m = Measurement {
        seq: 7,
        stamp_ns: u64::MAX,
        command_seq: 6,
        theta: -0.0,
        theta_dot: f64::MIN_POSITIVE / 4.0,
        force: f64::NEG_INFINITY,
        v_ps: floats,
        channels: MAX_CHANNELS as u32,
        status: u32::MAX,
        watchdog_trips: u64::MAX - 1,
        truth: PlantTruth {
            tip_y: -0.0,
            tip_y_dot: 1e-300,
            surface_y: 0.05,
            contact_force: f64::MAX,
            energy: f64::from_bits(0x7FF8_0000_0BAD_F00D),
            piezo_energy_removed: -1.5,
            applied_torque: -5.0,
            applied_v_pa: {
                let mut v = floats;
                v.reverse();
                v
            },
            contact_onsets: u32::MAX,
            reserved: 0xA5A5_5A5A,
            last_onset_ns: 1,
        },
        readback_torque: f64::from_bits(0x7FF8_0000_0000_BEEF),
        readback_v_pa: {
            let mut v = floats;
            v.rotate_left(3);
            v
        },
    };
    p.publish(&m).expect("publish");
    let got = c.read().expect("read").expect("the measurement");
    assert_measurement_bits_eq(&m, &got, "measurement_arrives_intact");
}

/// Sequence numbers (including the cross-references `command_seq` and
/// `measurement_seq`) pass unchanged, whatever their values.
pub fn sequence_numbers_preserved<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P) {
    for seq in [1u64, 2, 3, 1 << 32, (1 << 53) + 1, u64::MAX - 1, u64::MAX] {
        let mut m = sample_measurement(seq);
        m.command_seq = seq ^ 0xFFFF;
        p.publish(&m).expect("publish");
        let got = c.read().expect("read").expect("measurement");
        assert_eq!(
            (got.seq, got.command_seq),
            (m.seq, m.command_seq),
            "measurement seq"
        );
        let mut cmd = sample_command(seq);
        cmd.measurement_seq = seq.wrapping_sub(1);
        c.write(&cmd).expect("write");
        let got = p.read_command().expect("read_command").expect("command");
        assert_eq!(
            (got.seq, got.measurement_seq),
            (cmd.seq, cmd.measurement_seq),
            "command seq"
        );
    }
}

/// `cycles` lockstep cycles in a row: the plant publishes measurement k,
/// the controller reads exactly it, answers command k, and the plant reads
/// exactly that; nothing is left over at any point.
pub fn lockstep_cycles<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P, cycles: u64) {
    let mut last_command_seq = 0;
    for k in 1..=cycles {
        let mut m = sample_measurement(k);
        m.command_seq = last_command_seq;
        m.stamp_ns = k * 100_000; // 10 kHz plant time
        p.publish(&m).expect("publish");
        let got = c.read().expect("read");
        let got = got.unwrap_or_else(|| panic!("lockstep cycle {k}: no measurement"));
        assert_measurement_bits_eq(&m, &got, "lockstep measurement");
        assert_eq!(
            c.read().expect("read"),
            None,
            "lockstep cycle {k}: extra measurement"
        );

        let mut cmd = sample_command(k);
        cmd.measurement_seq = got.seq;
        cmd.stamp_ns = got.stamp_ns;
        cmd.torque = (k as f64) * 1e-3 - 1.0;
        c.write(&cmd).expect("write");
        let got = p.read_command().expect("read_command");
        let got = got.unwrap_or_else(|| panic!("lockstep cycle {k}: no command"));
        assert_command_bits_eq(&cmd, &got, "lockstep command");
        assert_eq!(
            p.read_command().expect("read_command"),
            None,
            "lockstep cycle {k}: extra command"
        );
        last_command_seq = got.seq;
    }
}

/// Eight floats that a careless transport would mangle.
pub fn special_floats() -> [f64; MAX_CHANNELS] {
    [
        -0.0,
        f64::MIN_POSITIVE / 2.0, // subnormal
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::from_bits(0x7FF8_DEAD_BEEF_0001), // quiet NaN with a payload
        -200.0,
        1e-300,
        f64::MAX,
    ]
}

/// A measurement whose every field is a distinct function of `seq`.
pub fn sample_measurement(seq: u64) -> Measurement {
    let x = seq as f64;
    let mut v_ps = [0.0; MAX_CHANNELS];
    let mut applied = [0.0; MAX_CHANNELS];
    for (i, (v, a)) in v_ps.iter_mut().zip(applied.iter_mut()).enumerate() {
        *v = x * 0.5 + i as f64 * 0.125 - 3.0;
        *a = -x * 0.25 - i as f64;
    }
    Measurement {
        seq,
        stamp_ns: seq.wrapping_mul(100_000),
        command_seq: seq.wrapping_sub(1),
        theta: x * 1e-4,
        theta_dot: -x * 1e-3,
        force: x * 0.01,
        v_ps,
        channels: 4,
        status: plant_status::ACTUATORS_ENABLED | plant_status::SIMULATED,
        watchdog_trips: seq / 3,
        truth: PlantTruth {
            tip_y: x * 2e-5,
            tip_y_dot: x * 3e-5,
            surface_y: 0.05,
            contact_force: x * 0.011,
            energy: x * 7.0,
            piezo_energy_removed: x * 0.3,
            applied_torque: -x * 0.02,
            applied_v_pa: applied,
            contact_onsets: (seq % 7) as u32,
            reserved: 0,
            last_onset_ns: seq.wrapping_mul(3),
        },
        readback_torque: -x * 0.021,
        readback_v_pa: applied.map(|a| a * 0.99),
    }
}

/// A command whose every field is a distinct function of `seq`.
pub fn sample_command(seq: u64) -> Command {
    let x = seq as f64;
    let mut v_pa = [0.0; MAX_CHANNELS];
    for (i, v) in v_pa.iter_mut().enumerate() {
        *v = x * 0.75 - i as f64 * 12.5;
    }
    Command {
        seq,
        stamp_ns: seq.wrapping_mul(100_000).wrapping_add(17),
        measurement_seq: seq,
        torque: -x * 0.001,
        v_pa,
        channels: 4,
        enable: (seq % 2) as u32,
        mode: mode::CONTACT,
        faults: 0,
    }
}

fn bits(a: &[f64]) -> Vec<u64> {
    a.iter().map(|x| x.to_bits()).collect()
}

/// Asserts two commands are equal bit for bit, naming the first field that
/// differs.
pub fn assert_command_bits_eq(expected: &Command, got: &Command, context: &str) {
    let e = expected;
    let g = got;
    assert_eq!(e.seq, g.seq, "{context}: Command.seq");
    assert_eq!(e.stamp_ns, g.stamp_ns, "{context}: Command.stamp_ns");
    assert_eq!(
        e.measurement_seq, g.measurement_seq,
        "{context}: Command.measurement_seq"
    );
    assert_eq!(
        e.torque.to_bits(),
        g.torque.to_bits(),
        "{context}: Command.torque bits"
    );
    assert_eq!(bits(&e.v_pa), bits(&g.v_pa), "{context}: Command.v_pa bits");
    assert_eq!(e.channels, g.channels, "{context}: Command.channels");
    assert_eq!(e.enable, g.enable, "{context}: Command.enable");
    assert_eq!(e.mode, g.mode, "{context}: Command.mode");
    assert_eq!(e.faults, g.faults, "{context}: Command.faults");
}

/// Asserts two measurements are equal bit for bit, naming the first field
/// that differs.
pub fn assert_measurement_bits_eq(expected: &Measurement, got: &Measurement, context: &str) {
    let e = expected;
    let g = got;
    assert_eq!(e.seq, g.seq, "{context}: Measurement.seq");
    assert_eq!(e.stamp_ns, g.stamp_ns, "{context}: Measurement.stamp_ns");
    assert_eq!(
        e.command_seq, g.command_seq,
        "{context}: Measurement.command_seq"
    );
    let scalars = |m: &Measurement| [m.theta.to_bits(), m.theta_dot.to_bits(), m.force.to_bits()];
    assert_eq!(
        scalars(e),
        scalars(g),
        "{context}: Measurement theta, theta_dot, force bits"
    );
    assert_eq!(
        bits(&e.v_ps),
        bits(&g.v_ps),
        "{context}: Measurement.v_ps bits"
    );
    assert_eq!(e.channels, g.channels, "{context}: Measurement.channels");
    assert_eq!(e.status, g.status, "{context}: Measurement.status");
    assert_eq!(
        e.watchdog_trips, g.watchdog_trips,
        "{context}: Measurement.watchdog_trips"
    );
    assert_eq!(
        e.readback_torque.to_bits(),
        g.readback_torque.to_bits(),
        "{context}: Measurement.readback_torque bits"
    );
    assert_eq!(
        bits(&e.readback_v_pa),
        bits(&g.readback_v_pa),
        "{context}: Measurement.readback_v_pa bits"
    );
    let (et, gt) = (&e.truth, &g.truth);
    let truth_scalars = |t: &PlantTruth| {
        bits(&[
            t.tip_y,
            t.tip_y_dot,
            t.surface_y,
            t.contact_force,
            t.energy,
            t.piezo_energy_removed,
            t.applied_torque,
        ])
    };
    assert_eq!(
        truth_scalars(et),
        truth_scalars(gt),
        "{context}: Measurement.truth scalar bits"
    );
    assert_eq!(
        bits(&et.applied_v_pa),
        bits(&gt.applied_v_pa),
        "{context}: Measurement.truth.applied_v_pa bits"
    );
    assert_eq!(
        (et.contact_onsets, et.reserved, et.last_onset_ns),
        (gt.contact_onsets, gt.reserved, gt.last_onset_ns),
        "{context}: Measurement.truth counters"
    );
}
