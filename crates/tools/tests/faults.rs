//! End-to-end fault tests with the real binaries: bad measurements and
//! limits (lockstep, deterministic), a second controller on one prefix,
//! and crashed peers in real time (kill -9 of the plant, of the controller).

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::fs::File;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use flexlink::protocol::{Measurement, mode, plant_status};
use flexlink_tools::telemetry::{Recording, read_recording};

/// The outcome of one lockstep run.
struct Run {
    rec: Recording,
    stderr: String,
}

/// Runs plant and controller in lockstep for `duration` s of plant time.
fn lockstep(dir: &Path, cfg: &Path, plant_args: &[&str], duration: &str) -> Run {
    let p = prefix("ls");
    let rec = dir.join("run.mcap");
    let _plant = Kid::spawn(
        Command::new(plant())
            .arg("--config")
            .arg(cfg)
            .args(["--prefix", &p, "--lockstep", "--duration", duration])
            .args(plant_args)
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let out = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(cfg)
            .args(["--prefix", &p, "--lockstep", "--duration", duration])
            .arg("--record")
            .arg(&rec)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(300));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "controller failed: {stderr}");
    Run {
        rec: read_recording(&rec).unwrap(),
        stderr,
    }
}

/// Every recorded command is finite and inside the saturation limits, and
/// every passive-mode command is safe.
fn assert_commands_sane(r: &Recording, torque_limit: f64, voltage_limit: f64) {
    for c in &r.records {
        let cmd = &c.command;
        let n = cmd.channels as usize;
        assert!(
            cmd.torque.is_finite() && cmd.torque.abs() <= torque_limit,
            "cycle {}: torque {}",
            c.cycle,
            cmd.torque
        );
        for v in &cmd.v_pa[..n] {
            assert!(
                v.is_finite() && v.abs() <= voltage_limit,
                "cycle {}: voltage {v}",
                c.cycle
            );
        }
        if cmd.mode == mode::FAULT {
            assert_eq!(cmd.enable, 0, "cycle {}: enabled in Fault", c.cycle);
            assert_eq!(cmd.torque, 0.0, "cycle {}: torque in Fault", c.cycle);
            assert!(cmd.v_pa.iter().all(|v| *v == 0.0), "voltage in Fault");
        }
    }
}

#[test]
fn bad_measurements_are_rejected_or_fault_and_never_reach_the_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(
        dir.path(),
        // The default 10 kHz: the structural gains are synthesised for it
        // (at 2 kHz flexlinkd refuses both profiles' gains as unstable).
        &[],
    );
    let mut specs: Vec<String> = Vec::new();
    for field in ["theta", "theta_dot", "force", "vps", "vps.1"] {
        let out_of_range = match field {
            "theta" => "value=10",
            "theta_dot" => "value=1000",
            "force" => "value=-10",
            _ => "value=5000",
        };
        for kind in ["nan", "inf", "-inf", out_of_range] {
            // Once (a counted rejection) and five times (a latched fault).
            specs.push(format!("{field}:{kind}@0.2"));
            specs.push(format!("{field}:{kind}@0.2x5"));
        }
    }
    for kind in ["jump", "repeat", "back"] {
        specs.push(format!("seq:{kind}@0.2"));
        specs.push(format!("seq:{kind}@0.2x5"));
    }
    let mut failures = Vec::new();
    for spec in &specs {
        let run = lockstep(dir.path(), &cfg, &["--inject", spec], "0.3");
        assert_commands_sane(&run.rec, 5.0, 200.0);
        let faulted = run
            .rec
            .records
            .iter()
            .any(|c| c.command.mode == mode::FAULT);
        let rejected = run.stderr.contains("measurement rejected");
        let fault_logged = run.stderr.contains("fault: ");
        if spec.starts_with("seq:jump") {
            // The plant's jump skips one number: fewer samples lost than
            // supervisor.stale_cycles is what newest-wins delivery does,
            // so the newer sample is accepted and counted, never a fault
            // (supervisor docs; a large jump is rejected, see its unit test).
            if faulted || rejected {
                failures.push(format!("{spec}: a one-sample skip must be accepted"));
            }
            continue;
        }
        if !(rejected || faulted) {
            failures.push(format!("{spec}: neither rejected nor faulted"));
        }
        if faulted != fault_logged {
            failures.push(format!(
                "{spec}: Fault {faulted} but fault logged {fault_logged}"
            ));
        }
        if spec.ends_with("x5") && !faulted {
            failures.push(format!("{spec}: five bad samples in a row did not fault"));
        }
        if spec.contains("seq:") && spec.ends_with("x5") && !run.stderr.contains("sequence error") {
            failures.push(format!("{spec}: no sequence fault: {}", run.stderr));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn limits_each_give_a_named_fault() {
    #[allow(clippy::type_complexity)] // (name, edits, plant args, fault, log text)
    let cases: [(&str, Vec<(&str, &str)>, Vec<&str>, &str, &str); 4] = [
        (
            "force limit",
            vec![("supervisor.force_limit", "5.0")],
            vec![],
            "1.5",
            "fault: contact force over its limit",
        ),
        (
            "torque request",
            vec![("supervisor.torque_fault", "0.05")],
            vec![],
            "0.3",
            "fault: torque request over its limit",
        ),
        (
            "voltage request",
            vec![("supervisor.voltage_fault", "1.0e-3")],
            vec![],
            "1.0",
            "fault: voltage request over its limit",
        ),
        (
            "plate channel count",
            vec![],
            vec!["--channels", "3"],
            "0.3",
            // From the first sample: the two sides disagree about the
            // hardware, so it faults in Idle and never commands motion.
            "fault: piezo channel count differs from config",
        ),
    ];
    for (what, edits, plant_args, duration, message) in cases {
        let dir = tempfile::tempdir().unwrap();
        // At the default 10 kHz, which the structural gains are
        // synthesised for.
        let cfg = config_with(dir.path(), &edits);
        let run = lockstep(dir.path(), &cfg, &plant_args, duration);
        assert!(
            run.stderr.contains(message),
            "{what}: no {message:?} in: {}",
            run.stderr
        );
        if what == "plate channel count" {
            assert!(
                run.rec.records.iter().all(|c| c.command.enable == 0
                    && !matches!(
                        c.command.mode,
                        mode::APPROACH | mode::CONTACT | mode::REGULATE
                    )),
                "{what}: the controller moved on a mismatched plant"
            );
        }
        {
            assert!(
                run.rec
                    .records
                    .iter()
                    .any(|c| c.command.mode == mode::FAULT),
                "{what}: no Fault in the recording"
            );
            assert_eq!(
                run.rec.records.last().unwrap().command.mode,
                mode::FAULT,
                "{what}: the fault must stay latched"
            );
        }
        assert_commands_sane(&run.rec, 5.0, 200.0);
    }
}

#[test]
fn a_second_controller_on_the_same_prefix_refuses_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(
        dir.path(),
        &[
            ("control.rate_hz", "2000.0"),
            ("control.piezo.derivative_cutoff_hz", "500.0"),
            // No structural loop: its gains are synthesised for 10 kHz,
            // and this test is about the single-instance rule.
            ("control.piezo.enabled", "false"),
            ("rt.preflight", "\"warn\""),
        ],
    );
    let p = prefix("single");
    let log = dir.path().join("first.log");
    let _first = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p])
            .stdout(Stdio::null())
            .stderr(File::create(&log).unwrap()),
    );
    wait_for(Duration::from_secs(120), "the first controller", || {
        std::fs::read_to_string(&log).is_ok_and(|s| s.contains("flexlinkd running"))
    });
    let out = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "second controller ran: {stderr}");
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&p),
        "message does not name the prefix: {stderr}"
    );
    assert!(
        stderr.contains("already") || stderr.contains("another live process"),
        "{stderr}"
    );
}

/// Polls `f` every 20 ms until it holds; panics after `timeout` (a guard
/// against hangs, not a timing assertion).
fn wait_for(timeout: Duration, what: &str, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if f() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("timed out waiting for {what}");
}

/// `flexlink status --json` for `prefix`, if a controller answers.
fn status(prefix: &str) -> Option<serde_json::Value> {
    let out = Command::new(cli())
        .args([
            "status",
            "--json",
            "--prefix",
            prefix,
            "--timeout-ms",
            "2000",
        ])
        .stdin(Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

fn mode_of(prefix: &str) -> Option<String> {
    status(prefix).and_then(|s| s["mode"].as_str().map(str::to_owned))
}

fn op(prefix: &str, args: &[&str]) -> std::process::Output {
    Command::new(cli())
        .args(args)
        .args(["--prefix", prefix, "--timeout-ms", "3000"])
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// Waits until the controller is in an active mode. `Err` (with its
/// status) when it latched a fault that a machine stall explains (only
/// [`STALL_FAULTS`]) before the test caused one; a panic for any other
/// fault or a timeout.
fn wait_active(p: &str, what: &str) -> Result<(), serde_json::Value> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120) {
        if let Some(s) = status(p) {
            match s["mode"].as_str() {
                Some("Approach" | "Contact" | "Regulate") => return Ok(()),
                Some("Fault") => {
                    assert!(stall_explains(&s), "a fault while waiting for {what}: {s}");
                    return Err(s);
                }
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("timed out waiting for {what}: {:?}", status(p));
}

/// Kills the plant under a running real-time controller: the stale fault
/// latches, survives a new plant, and clears only on reset. An attempt in
/// which a machine stall latched a fault where the test caused none is
/// run again on fresh processes, at most three times.
#[test]
fn killed_plant_latches_a_stale_fault_until_reset() {
    for attempt in 0..3 {
        match killed_plant_attempt(attempt) {
            Ok(()) => return,
            Err(s) => eprintln!("attempt {attempt}: cut short by a machine stall: {s}"),
        }
    }
    panic!("three attempts in a row were cut short by machine stalls");
}

fn killed_plant_attempt(attempt: u32) -> Result<(), serde_json::Value> {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &REALTIME);
    let p = prefix(&format!("stale{attempt}"));
    let rec = dir.path().join("stale.mcap");
    let log = dir.path().join("daemon.log");
    let plant1 = realtime_plant(&cfg, &p);
    let mut d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--record"])
            .arg(&rec)
            .stdout(Stdio::null())
            .stderr(File::create(&log).unwrap()),
    );
    wait_active(&p, "an active mode")?;
    drop(plant1); // SIGKILL
    wait_for(Duration::from_secs(60), "Fault", || {
        mode_of(&p).as_deref() == Some("Fault")
    });
    let s = status(&p).unwrap();
    // A stall just before the kill can trip the plant's watchdog first (it
    // latches, and the stale fault then has nothing to add): that attempt
    // says nothing about the stale fault, so it is run again.
    if !s["faults"].as_str().unwrap().contains("stale") && stall_explains(&s) {
        return Err(s);
    }
    assert!(
        s["faults"].as_str().unwrap().contains("stale"),
        "faults: {s}"
    );
    // A new plant: the controller stays in Fault, outputs safe.
    let _plant2 = realtime_plant(&cfg, &p);
    for _ in 0..10 {
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(
            mode_of(&p).as_deref(),
            Some("Fault"),
            "left Fault without reset"
        );
    }
    let r = op(&p, &["reset"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    wait_for(Duration::from_secs(30), "Idle", || {
        mode_of(&p).as_deref() == Some("Idle")
    });
    let r = op(&p, &["start"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    wait_active(&p, "Approach again")?;
    // A stall after the restart latches a second fault: the log and the
    // recording would then show two.
    let before_stop = status(&p).unwrap_or_default();
    if before_stop["mode"] == "Fault" {
        wait_active(&p, "the run after the restart")?;
    }
    d.signal(libc::SIGINT);
    assert!(
        d.wait(Duration::from_secs(60)).is_some_and(|s| s.success()),
        "controller did not stop cleanly"
    );
    let stderr = std::fs::read_to_string(&log).unwrap();
    assert_eq!(
        stderr.matches("fault: stale").count(),
        1,
        "the stale fault must be logged once: {stderr}"
    );
    let rec = read_recording(&rec).unwrap();
    let recs = &rec.records;
    let first_fault = recs
        .iter()
        .position(|c| c.command.mode == mode::FAULT)
        .expect("Fault in the recording");
    // The stale fault latched within stale_cycles of the last new sample.
    let last_seq = recs[first_fault].measurement.seq;
    let last_new = recs[..first_fault]
        .iter()
        .rposition(|c| c.measurement.seq != last_seq)
        .map_or(0, |i| i + 1);
    let cycles = recs[first_fault].cycle - recs[last_new].cycle;
    assert!(
        cycles <= 5,
        "stale fault {cycles} cycles after the last sample (stale_cycles = 5)"
    );
    // Safe outputs from the fault until the reset, then motion again.
    let reset = recs[first_fault..]
        .iter()
        .position(|c| c.command.mode != mode::FAULT)
        .map(|i| i + first_fault)
        .expect("reset in the recording");
    for c in &recs[first_fault..reset] {
        assert_eq!(c.command.enable, 0, "cycle {}: enabled in Fault", c.cycle);
        assert_eq!(c.command.torque, 0.0);
        assert!(c.command.v_pa.iter().all(|v| *v == 0.0));
        assert_ne!(
            c.command.faults & flexlink::protocol::fault::STALE_MEASUREMENT,
            0
        );
    }
    assert!(
        recs[reset..]
            .iter()
            .any(|c| c.command.mode == mode::APPROACH && c.command.enable == 1),
        "no motion after reset + start"
    );
    assert_commands_sane(&rec, 5.0, 200.0);
    Ok(())
}

/// Subscribes to `<prefix>/measurement` as a plain iceoryx2 reader (the
/// documented QoS) and collects every sample on a thread.
struct Tap {
    samples: std::sync::Arc<std::sync::Mutex<Vec<Measurement>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Tap {
    fn open(prefix: &str) -> Self {
        use iceoryx2::prelude::*;
        let samples = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (s, st) = (samples.clone(), stop.clone());
        let name = format!("{prefix}/measurement");
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            // The default flexlink domain, as every binary uses it.
            let config = flexlink::io::ipc::IpcOptions::new("tap")
                .load_config()
                .unwrap();
            let node = NodeBuilder::new()
                .config(&config)
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<ipc::Service>()
                .unwrap();
            let service = node
                .service_builder(&ServiceName::new(&name).unwrap())
                .publish_subscribe::<Measurement>()
                .max_publishers(1)
                .max_subscribers(8)
                .subscriber_max_buffer_size(2)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
                .unwrap();
            let sub = service.subscriber_builder().create().unwrap();
            ready_tx.send(()).unwrap();
            while !st.load(std::sync::atomic::Ordering::Relaxed) {
                while let Some(m) = sub.receive().unwrap() {
                    s.lock().unwrap().push(*m.payload());
                }
                std::thread::sleep(Duration::from_micros(100));
            }
        });
        ready_rx.recv().unwrap();
        Self {
            samples,
            stop,
            thread: Some(thread),
        }
    }
    fn snapshot(&self) -> Vec<Measurement> {
        self.samples.lock().unwrap().clone()
    }
}

impl Drop for Tap {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn killed_controller_trips_the_plant_watchdog_and_a_restart_runs_20_times() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &REALTIME);
    let p = prefix("wdog");
    let _plant = realtime_plant(&cfg, &p);
    let tap = Tap::open(&p);
    let enabled = |m: &Measurement| m.status & plant_status::ACTUATORS_ENABLED != 0;
    let tripped = |m: &Measurement| m.status & plant_status::WATCHDOG_TRIPPED != 0;
    let mut previous_pid = None;
    let mut recoveries = 0;
    for round in 0..20 {
        eprintln!("round {round}");
        let log = dir.path().join(format!("daemon-{round}.log"));
        let d = Kid::spawn(
            Command::new(daemon())
                .arg("--config")
                .arg(&cfg)
                .args(["--prefix", &p])
                .stdout(Stdio::null())
                .stderr(File::create(&log).unwrap()),
        );
        let from = tap.snapshot().len();
        // Runs normally: the plant applies its commands, watchdog clear. A
        // start-up stall of a loaded machine may latch a stale or plant
        // watchdog fault first; the operator's reset + start recovers it
        // (counted and printed), which is normal operation too.
        let start = Instant::now();
        let mut recovered = false;
        loop {
            let s = tap.snapshot();
            if s.len() > from + 50 && s[s.len() - 50..].iter().all(|m| enabled(m) && !tripped(m)) {
                break;
            }
            let log_text = std::fs::read_to_string(&log).unwrap();
            if log_text.contains("mode Approach -> Fault") && op(&p, &["reset"]).status.success() {
                let _ = op(&p, &["start"]);
                if !recovered {
                    recoveries += 1;
                    recovered = true;
                }
            }
            if start.elapsed() > Duration::from_secs(120) {
                panic!(
                    "round {round}: the plant does not follow commands ({} samples, last status {:#x}): {log_text}",
                    s.len() - from,
                    s.last().map_or(0, |m| m.status),
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        // The dead node of the previous controller is gone.
        if let Some(pid) = previous_pid {
            use iceoryx2::node::NodeView;
            use iceoryx2::prelude::*;
            let mut stale = false;
            let config = flexlink::io::ipc::IpcOptions::new("list")
                .load_config()
                .unwrap();
            Node::<ipc::Service>::list(&config, |state| {
                if let NodeState::Dead(view) = &state
                    && view
                        .id()
                        .pid::<ipc::Service>()
                        .is_ok_and(|p| p.value() == pid)
                {
                    stale = true;
                }
                CallbackProgression::Continue
            })
            .unwrap();
            assert!(!stale, "round {round}: dead node of {pid} left behind");
        }
        previous_pid = Some(d.pid());
        let kill_at = tap.snapshot().len();
        drop(d); // SIGKILL
        wait_for(Duration::from_secs(60), "the watchdog to trip", || {
            tap.snapshot()[kill_at..].iter().any(tripped)
        });
        let s = tap.snapshot();
        // The last command this controller sent is the last change of
        // `command_seq` before the trip (each controller counts from 1).
        let trip_at = kill_at + s[kill_at..].iter().position(tripped).unwrap();
        let changed = (1..=trip_at)
            .rev()
            .find(|&i| s[i].command_seq != s[i - 1].command_seq)
            .expect("a command before the trip");
        let applied = &s[changed];
        let trip = s[kill_at..].iter().find(|m| tripped(m)).unwrap();
        assert_eq!(trip.truth.applied_torque, 0.0, "round {round}");
        // The amplifiers' targets go to zero at the trip; their outputs
        // follow with the amplifier's first-order lag (τ = 8 µs at 20 kHz),
        // so they are zero to within a microvolt a period later.
        assert!(
            trip.truth.applied_v_pa.iter().all(|v| v.abs() < 200.0),
            "round {round}"
        );
        let settled = s
            .iter()
            .find(|m| m.stamp_ns > trip.stamp_ns)
            .is_none_or(|m| m.truth.applied_v_pa.iter().all(|v| v.abs() < 1e-6));
        assert!(
            settled,
            "round {round}: voltages not zeroed a period after the trip"
        );
        assert_eq!(trip.status & plant_status::ACTUATORS_ENABLED, 0);
        let dt_ns = trip.stamp_ns.saturating_sub(applied.stamp_ns);
        assert!(
            dt_ns <= 10_000_000,
            "round {round}: watchdog tripped {} ms of plant time after the last command",
            dt_ns as f64 * 1e-6
        );
        // Tripped it stays zeroed.
        let after: Vec<_> = s.iter().filter(|m| m.stamp_ns >= trip.stamp_ns).collect();
        assert!(
            after
                .iter()
                .all(|m| tripped(m) && m.truth.applied_torque == 0.0)
        );
    }
    eprintln!("{recoveries} of 20 restarts needed a reset after a start-up stall");
}

/// The protocol's promise with the largest `plant.watchdog_timeout` the
/// config accepts (just below 10 ms): a controller killed mid-contact
/// leaves the link driven for less than 10 ms of plant time. Observed on
/// the plant's published ground truth (`applied_torque`, `applied_v_pa`):
/// every sample stamped 10 ms or more after the one that applied the last
/// command shows zero outputs, the trip flag set and the actuators off.
/// (A sample covers the period that ends at its stamp; a late wake-up of
/// the simulator integrates several periods and publishes once, which
/// only makes a sample cover more of them, so the check holds whatever
/// the machine's jitter. No wall-clock bound is asserted.)
#[test]
fn a_controller_killed_mid_contact_leaves_the_link_driven_for_under_10_ms() {
    let dir = tempfile::tempdir().unwrap();
    let mut edits = REALTIME.to_vec();
    edits.retain(|(k, _)| *k != "plant.watchdog_timeout");
    // 10 ms itself is not accepted: the largest accepted timeout is below.
    let mut too_long = edits.clone();
    too_long.push(("plant.watchdog_timeout", "0.01"));
    let refused = Kid::spawn(
        Command::new(plant())
            .arg("--config")
            .arg(config_with(dir.path(), &too_long))
            .args(["--prefix", &prefix("wdog-10ms"), "--realtime"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(120));
    assert_eq!(
        refused.status.code(),
        Some(2),
        "a 10 ms watchdog accepted: {}",
        String::from_utf8_lossy(&refused.stderr)
    );
    edits.push(("plant.watchdog_timeout", "0.00999"));
    let cfg = config_with(dir.path(), &edits);
    let p = prefix("wdog-contact");
    let _plant = realtime_plant(&cfg, &p);
    let tap = Tap::open(&p);
    let log = dir.path().join("daemon.log");
    let d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p])
            .stdout(Stdio::null())
            .stderr(File::create(&log).unwrap()),
    );
    let enabled = |m: &Measurement| m.status & plant_status::ACTUATORS_ENABLED != 0;
    let tripped = |m: &Measurement| m.status & plant_status::WATCHDOG_TRIPPED != 0;
    // Into contact (first contact about 0.6 s in), and 50 ms of plant time
    // on, driven. A start-up stall of a loaded machine may latch a fault
    // first; reset + start recovers, as an operator would.
    let start = Instant::now();
    let mut onset_ns = None;
    loop {
        let s = tap.snapshot();
        if let Some(last) = s.last() {
            if onset_ns.is_none() && last.truth.contact_onsets > 0 && enabled(last) {
                onset_ns = Some(last.stamp_ns);
            }
            if let Some(t0) = onset_ns
                && last.stamp_ns > t0 + 50_000_000
                && enabled(last)
                && last.truth.applied_torque != 0.0
            {
                break;
            }
        }
        let log_text = std::fs::read_to_string(&log).unwrap();
        if log_text.matches("-> Fault").count() > usize::from(onset_ns.is_some())
            && op(&p, &["reset"]).status.success()
        {
            onset_ns = None;
            let _ = op(&p, &["start"]);
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "never in contact and driven: {log_text}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let kill_at = tap.snapshot().len();
    drop(d); // SIGKILL, mid-contact
    wait_for(Duration::from_secs(60), "the watchdog to trip", || {
        tap.snapshot()[kill_at..].iter().any(tripped)
    });
    // A little more, so samples well past the trip are in.
    let trip_seen = tap.snapshot().len();
    wait_for(Duration::from_secs(60), "samples after the trip", || {
        tap.snapshot().len() > trip_seen + 20
    });
    let s = tap.snapshot();
    let trip_at = kill_at + s[kill_at..].iter().position(tripped).unwrap();
    let changed = (1..=trip_at)
        .rev()
        .find(|&i| s[i].command_seq != s[i - 1].command_seq)
        .expect("a command before the trip");
    let applied = s[changed];
    assert!(
        applied.truth.applied_torque != 0.0 && applied.truth.contact_onsets > 0,
        "killed while driving the contact: {applied:?}"
    );
    let bound = applied.stamp_ns + 10_000_000;
    let late: Vec<_> = s[changed..]
        .iter()
        .filter(|m| m.stamp_ns >= bound)
        .collect();
    assert!(late.len() > 10, "samples 10 ms after the last command");
    for m in late {
        let dt_ms = (m.stamp_ns - applied.stamp_ns) as f64 * 1e-6;
        assert!(
            tripped(m) && !enabled(m),
            "{dt_ms} ms of plant time after the last command: status {:#x}",
            m.status
        );
        assert_eq!(
            m.truth.applied_torque, 0.0,
            "{dt_ms} ms of plant time after the last command"
        );
        assert!(
            m.truth.applied_v_pa.iter().all(|v| v.abs() < 1e-6),
            "{dt_ms} ms of plant time after the last command: {:?}",
            m.truth.applied_v_pa
        );
    }
}
