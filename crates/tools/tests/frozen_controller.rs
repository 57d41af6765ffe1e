//! The watchdog hole of protocol v1, closed by v2's trip count: a
//! controller frozen (SIGSTOP) for 50 ms at 1 kHz, then thawed (SIGCONT),
//! finds the plant tripped — its first sample after the thaw jumps by ~50
//! periods, more than `stale_cycles`, and is rejected, and its next command
//! clears the trip flag — yet PLANT_WATCHDOG latches, every time, against
//! flexlink-plant and against the Python driver.
//!
//! No wall-clock assertion: the only timing is the protocol's (a watchdog
//! of 9 ms < the 50 ms freeze); the timeouts below are watchdogs against
//! hangs on a loaded machine.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Rounds of freeze and thaw per driver.
const ROUNDS: u32 = 3;

fn config(dir: &Path) -> std::path::PathBuf {
    config_with(
        dir,
        &[
            ("control.rate_hz", "1000.0"),
            ("control.piezo.derivative_cutoff_hz", "200.0"),
            ("scenario.duration", "600.0"),
            ("supervisor.stale_cycles", "5"),
            ("supervisor.max_consecutive_rejects", "20"),
            ("plant.watchdog_timeout", "0.009"),
            // A shared VM's stalls fail the pre-flight check at times; the
            // freeze here is the test's own (SIGSTOP), not the machine's.
            ("rt.preflight", "\"warn\""),
        ],
    )
}

/// `flexlink status --json` on `p`, if the controller answers.
fn status(p: &str) -> Option<serde_json::Value> {
    let o = Command::new(cli())
        .args(["status", "--json", "--prefix", p, "--timeout-ms", "2000"])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()?;
    if !o.status.success() {
        return None;
    }
    serde_json::from_slice(&o.stdout).ok()
}

fn operator(p: &str, what: &str) -> bool {
    Command::new(cli())
        .args([what, "--prefix", p, "--timeout-ms", "2000"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Waits (watchdog `limit`) until `want` holds for the status; returns it.
fn wait_status(
    p: &str,
    limit: Duration,
    what: &str,
    log: &Path,
    want: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let start = Instant::now();
    let mut last = None;
    while start.elapsed() < limit {
        if let Some(s) = status(p) {
            if want(&s) {
                return s;
            }
            last = Some(s);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!(
        "{what}: not seen within {limit:?}; last status {last:?}; daemon log:\n{}",
        std::fs::read_to_string(log).unwrap_or_default()
    );
}

fn active(s: &serde_json::Value) -> bool {
    matches!(
        s["mode"].as_str(),
        Some("Approach" | "Contact" | "Regulate")
    )
}

fn freeze_and_thaw(driver: Kid, p: &str, cfg: &Path, dir: &Path) {
    let _driver = driver;
    wait_for_driver(p, Duration::from_secs(60));
    let log = dir.join(format!("{p}.log"));
    let daemon = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(cfg)
            .args(["--prefix", p, "--no-structural"])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    for round in 0..ROUNDS {
        // A shared VM can stall the pair for longer than the stale window
        // before the freeze (a STALE or watchdog fault that is the
        // machine's, not this test's): reset and start again, at most 10
        // times, until the loop runs fault-free.
        for retry in 0.. {
            let s = wait_status(p, Duration::from_secs(120), "an active mode", &log, |s| {
                (active(s) && s["faults"] == "none") || s["mode"] == "Fault"
            });
            if s["mode"] != "Fault" {
                break;
            }
            assert!(
                retry < 10,
                "round {round}: the loop faulted before every freeze: {s}; log:\n{}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
            eprintln!(
                "round {round}: a fault before the freeze ({}); reset",
                s["faults"]
            );
            let start = Instant::now();
            while !(operator(p, "reset") || status(p).is_some_and(|s| s["mode"] == "Idle")) {
                assert!(start.elapsed() < Duration::from_secs(60), "reset refused");
                std::thread::sleep(Duration::from_millis(100));
            }
            while !operator(p, "start") {
                assert!(start.elapsed() < Duration::from_secs(60), "start refused");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        daemon.signal(libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(50));
        daemon.signal(libc::SIGCONT);
        let s = wait_status(
            p,
            Duration::from_secs(60),
            &format!("round {round}: PLANT_WATCHDOG after the thaw"),
            &log,
            |s| s["mode"] == "Fault",
        );
        let faults = s["faults"].as_str().unwrap_or_default();
        assert!(
            faults.contains("plant watchdog tripped"),
            "round {round}: the freeze latched {faults:?}, not the plant watchdog; log:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        // Reset and start again for the next round.
        let start = Instant::now();
        while !(operator(p, "reset") || status(p).is_some_and(|s| s["mode"] == "Idle")) {
            assert!(start.elapsed() < Duration::from_secs(60), "reset refused");
            std::thread::sleep(Duration::from_millis(100));
        }
        while !operator(p, "start") {
            assert!(start.elapsed() < Duration::from_secs(60), "start refused");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

#[test]
fn a_frozen_controller_latches_plant_watchdog_against_flexlink_plant() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let p = prefix("frozen-plant");
    let plant = realtime_plant(&cfg, &p);
    freeze_and_thaw(plant, &p, &cfg, dir.path());
}

#[test]
fn a_frozen_controller_latches_plant_watchdog_against_the_python_driver() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some(script) = python_driver() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let p = prefix("frozen-py");
    let driver = Kid::spawn(
        Command::new("python3")
            .arg(&script)
            .args(["--prefix", &p, "--realtime", "--rate", "1000"])
            .args(["--watchdog-timeout", "0.009"])
            .stderr(Stdio::null()),
    );
    freeze_and_thaw(driver, &p, &cfg, dir.path());
}
