//! A deliberately broken driver, for the tests of `flexlink check-driver`:
//! fake hardware with no dynamics, and one duty of docs/protocol.md broken
//! per `--fault`. **Not an example to copy** — `fake_hardware.rs` is.
//!
//! It runs its own small loop (on the kit's clock, watchdog and ports) so
//! that it can break what the kit would never let a driver break:
//!
//! | `--fault`      | what it does wrong |
//! |----------------|--------------------|
//! | `none`         | nothing (the fixture's baseline, with an output readback) |
//! | `no-readback`  | nothing either, but it reports no output readback (`READBACK_VALID` clear) |
//! | `keep-outputs` | after a watchdog trip its flags say safe, but its outputs (read back) stay on |
//! | `torque-only`  | its safe state zeroes the torque and leaves the plate voltages on |
//! | `watchdog-12ms`| trips after 12 ms without a command (the bound is < 10 ms) |
//! | `seq-gaps`     | in real time, skips a `seq` number once every 100 samples (1 %) |
//! | `double-answer`| in lockstep, answers every command twice (a second sample one period later) |
//! | `watchdog-50ms`| trips only after 50 ms without a command (the bound is < 10 ms) |
//! | `repeat-seq`   | every 50th sample repeats the previous `seq` |
//! | `ignore-enable`| applies the torque of an `enable = 0` command |
//! | `no-trip-count`| never counts watchdog trips (`watchdog_trips` stays 0, as in v1) |
//! | `extra-bit`    | sets an undefined status bit (bit 9) |
//! | `free-run`     | in lockstep, publishes every millisecond without waiting for commands |
//! | `wrong-type`   | creates `<p>/measurement` with the v1 type name and layout |
//!
//! Usage: `faulty_driver --prefix P --fault F [--lockstep] [--rate HZ]
//! [--channels N] [--iceoryx-config FILE]`.

use std::sync::atomic::Ordering;

use flexlink_driver::{RunSignals, now_ns, sleep_until};
use flexlink_protocol::ports::DriverPorts;
use flexlink_protocol::service::{IpcOptions, ServiceKind, Setup};
use flexlink_protocol::{Command, MAX_CHANNELS, Measurement, plant_status};
use iceoryx2::prelude::*;

/// The v1 measurement: 8 bytes shorter, another type name.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("flexlink/measurement/v1")]
#[repr(C)]
struct MeasurementV1 {
    words: [u64; 32],
}

fn main() {
    let (mut prefix, mut fault, mut lockstep, mut rate, mut channels, mut iox) = (
        String::from("flexlink"),
        String::from("none"),
        false,
        1000.0,
        4u32,
        None,
    );
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut v = || args.next().unwrap_or_default();
        match a.as_str() {
            "--prefix" => prefix = v(),
            "--fault" => fault = v(),
            "--lockstep" => lockstep = true,
            "--realtime" => lockstep = false,
            "--rate" => rate = v().parse().unwrap_or(1000.0),
            "--channels" => channels = v().parse().unwrap_or(4),
            "--iceoryx-config" => iox = Some(v().into()),
            other => panic!("faulty_driver: unknown argument {other:?}"),
        }
    }
    let signals = RunSignals::install().expect("signal handler");
    let opts = IpcOptions {
        prefix,
        iceoryx_config: iox,
    };
    if fault == "wrong-type" {
        let setup = Setup::<ipc::Service>::new(&opts, "faulty-driver").expect("node");
        let name = setup.service_name(ServiceKind::Measurement).expect("name");
        let service = setup
            .node
            .service_builder(&name)
            .publish_subscribe::<MeasurementV1>()
            .open_or_create()
            .expect("service");
        let publisher = service.publisher_builder().create().expect("publisher");
        while !signals.stop.load(Ordering::Relaxed) {
            let _ = publisher.send_copy(MeasurementV1::default());
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        return;
    }
    let mut ports = DriverPorts::open_named(&opts, "faulty-driver").expect("ports");
    let period = (1e9 / rate) as u64;
    let timeout = match fault.as_str() {
        "watchdog-50ms" => 50_000_000,
        "watchdog-12ms" => 12_000_000,
        _ => 5_000_000,
    };
    // The kit's Watchdog refuses 50 ms (it keeps the bound); this fixture
    // breaks it on purpose with its own arithmetic.
    let (mut seq, mut sent, mut last_seq_out, mut trips) = (0u64, 0u64, 0u64, 0u64);
    // What the fake drive and amplifiers apply, as they would read it back.
    let (mut out_torque, mut out_v) = (0.0f64, [0.0f64; MAX_CHANNELS]);
    let n = (channels as usize).min(MAX_CHANNELS);
    let (mut last_cmd, mut fed_at, mut tripped): (Option<Command>, u64, bool) = (None, 0, false);
    let origin = now_ns();
    let mut k = 0u64;
    while lockstep && !ports.controller_connected() && !signals.stop.load(Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let mut publish =
        |ports: &mut DriverPorts, k: u64, cmd: Option<&Command>, tripped: bool, trips: u64| {
            sent += 1;
            let out = if fault == "repeat-seq" && sent % 50 == 0 {
                last_seq_out
            } else if fault == "seq-gaps" && sent % 100 == 0 {
                seq += 2;
                seq
            } else {
                seq += 1;
                seq
            };
            last_seq_out = out;
            let enabled = match cmd {
                Some(c) => (c.enable == 1 || fault == "ignore-enable") && !tripped,
                None => false,
            };
            // The outputs: the command while enabled; the safe state
            // otherwise, as broken as the fault says.
            match cmd {
                Some(c) if enabled => {
                    out_torque = c.torque;
                    out_v = [0.0; MAX_CHANNELS];
                    out_v[..n].copy_from_slice(&c.v_pa[..n]);
                }
                _ if fault == "keep-outputs" && tripped => {}
                _ if fault == "torque-only" => out_torque = 0.0,
                _ => {
                    out_torque = 0.0;
                    out_v = [0.0; MAX_CHANNELS];
                }
            }
            let mut m = Measurement {
                seq: out,
                stamp_ns: if lockstep {
                    k * period
                } else {
                    origin + k * period
                },
                command_seq: cmd.map_or(0, |c| c.seq),
                channels,
                // Fake hardware, and like hardware no ground truth: the
                // outputs show only in the readback.
                status: plant_status::SIMULATED,
                watchdog_trips: if fault == "no-trip-count" { 0 } else { trips },
                ..Measurement::default()
            };
            if fault != "no-readback" {
                m.status |= plant_status::READBACK_VALID;
                m.readback_torque = out_torque;
                m.readback_v_pa = out_v;
            }
            if enabled {
                m.status |= plant_status::ACTUATORS_ENABLED;
            }
            if tripped {
                m.status |= plant_status::WATCHDOG_TRIPPED;
            }
            if lockstep {
                m.status |= plant_status::LOCKSTEP;
            }
            if fault == "extra-bit" {
                m.status |= 1 << 9;
            }
            let _ = ports.publish(&m);
        };
    publish(&mut ports, 0, None, false, 0);
    while !signals.stop.load(Ordering::Relaxed) {
        if lockstep {
            let cmd = ports.read_command().ok().flatten();
            match cmd {
                Some(c) if last_cmd.is_none_or(|l| l.seq != c.seq) => last_cmd = Some(c),
                _ if fault == "free-run" => std::thread::sleep(std::time::Duration::from_millis(1)),
                _ => {
                    std::thread::sleep(std::time::Duration::from_micros(50));
                    continue;
                }
            }
            k += 1;
            publish(&mut ports, k, last_cmd.as_ref(), false, 0);
            if fault == "double-answer" {
                k += 1;
                publish(&mut ports, k, last_cmd.as_ref(), false, 0);
            }
            continue;
        }
        k += 1;
        sleep_until(origin + k * period);
        let now = now_ns();
        // Late: one sample for every period that has passed, as the kit
        // does (its stamp shows the gap), not a burst of them.
        k = k.max((now - origin) / period);
        if let Some(c) = ports.read_command().ok().flatten()
            && last_cmd.is_none_or(|l| l.seq != c.seq)
        {
            last_cmd = Some(c);
            fed_at = now;
            tripped = false;
        }
        if last_cmd.is_some() && !tripped && now.saturating_sub(fed_at) >= timeout {
            tripped = true;
            trips += 1;
        }
        publish(&mut ports, k, last_cmd.as_ref(), tripped, trips);
    }
    // Stopped: a last, safe sample.
    publish(&mut ports, k + 1, None, tripped, trips);
}
