//! Real-time pacing end to end, and clean shutdown of the demo on Ctrl-C.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

/// The two tests here run real-time processes; they take turns so that
/// they never compete for the two cores.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The plant watchdog in this test: the largest timeout the protocol
/// accepts (it must be below 10 ms), so that only a stall of the
/// controller longer than this trips it.
const WATCHDOG_S: f64 = 0.0099;

/// The worst wake-up latency `flexlinkd` printed in its timing summary
/// ("worst latency 5464.4 µs at cycle 662"), in seconds.
fn worst_latency_s(stderr: &str) -> Option<f64> {
    let rest = &stderr[stderr.find("worst latency ")? + "worst latency ".len()..];
    let number: String = rest
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.')
        .collect();
    Some(number.parse::<f64>().ok()? * 1e-6)
}

#[test]
fn realtime_run_completes_without_fault_and_reports_timing() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // A shared 2-core CI VM without an RT kernel can stall a process for
    // longer than any watchdog the protocol allows (< 10 ms). A fault is
    // forgiven, and the run repeated, only when the controller's own
    // timing summary shows a stall within two periods of the watchdog
    // timeout (the plant counts its own periods, and the command in flight
    // adds one), i.e. when the machine, not the software, explains it; any
    // other fault fails at once. Three disturbed runs in a row fail too.
    let mut disturbed = Vec::new();
    for attempt in 0..3 {
        match realtime_run(attempt) {
            Ok(()) => return,
            Err(stall) => disturbed.push(stall),
        }
    }
    panic!("every run was disturbed by a machine stall: {disturbed:?}");
}

/// One real-time run; `Err(worst latency)` when a fault was logged and the
/// measured stall explains it, a panic on anything else.
fn realtime_run(attempt: u32) -> Result<(), f64> {
    let dir = tempfile::tempdir().unwrap();
    let prefix = prefix(&format!("rt{attempt}"));
    let rec = dir.path().join("rt.mcap");
    // 1 kHz, and a stale interlock of 20 periods, keep a shared 2-core CI
    // VM without an RT kernel on time; the interlock itself, at its
    // default of 3 cycles, is tested in tests/faults.rs. The assertions
    // are about behaviour, never about latency figures. The gains were
    // designed for 10 kHz, so this pacing test runs without the piezo
    // loop.
    let watchdog = WATCHDOG_S.to_string();
    let cfg = config_with(
        dir.path(),
        &[
            ("control.rate_hz", "1000.0"),
            ("control.piezo.derivative_cutoff_hz", "400.0"),
            ("supervisor.stale_cycles", "20"),
            ("plant.watchdog_timeout", watchdog.as_str()),
            // The machine's stalls are not what this test is about.
            ("rt.preflight", "\"warn\""),
        ],
    );
    let _plant = Kid::spawn(Command::new(plant()).arg("--config").arg(&cfg).args([
        "--prefix",
        &prefix,
        "--realtime",
    ]));
    let d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args([
                "--prefix",
                &prefix,
                "--duration",
                "1",
                "--no-structural",
                "--record",
            ])
            .arg(&rec)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let out = d.wait_output(Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("wake-up latency") || stderr.contains("latency"),
        "no timing statistics: {stderr}"
    );
    if stderr.contains("fault:") {
        let worst = worst_latency_s(&stderr)
            .unwrap_or_else(|| panic!("a fault, and no timing summary: {stderr}"));
        assert!(
            stderr.contains("plant watchdog") && worst >= WATCHDOG_S - 2e-3,
            "a fault that no machine stall explains (worst latency {worst} s < {WATCHDOG_S} s − 2 ms, or \
             not the plant watchdog): {stderr}"
        );
        eprintln!(
            "attempt {attempt}: the machine stalled {worst} s; the plant watchdog rightly tripped"
        );
        return Err(worst);
    }
    let r = flexlink_tools::telemetry::read_recording(&rec).unwrap();
    assert!(
        r.records.len() >= 900,
        "{} records for 1 s at 1 kHz",
        r.records.len()
    );
    assert!(
        r.records.iter().all(|c| c.command.faults == 0),
        "faults in the recording"
    );
    assert!(
        r.records
            .iter()
            .any(|c| c.command.mode == flexlink::protocol::mode::APPROACH)
    );
    assert!(
        r.records
            .iter()
            .all(|c| c.command.torque.is_finite() && c.command.v_pa.iter().all(|v| v.is_finite()))
    );
    Ok(())
}

#[test]
fn the_worst_latency_is_read_from_the_summary() {
    let s = "RT timing: 996 ticks at period 1000.0 µs, 1 overruns, 5 periods missed, worst latency 5464.4 µs at cycle 662";
    let w = worst_latency_s(s).unwrap();
    assert!((w - 5464.4e-6).abs() < 1e-12, "{w}");
    assert_eq!(worst_latency_s("nothing"), None);
}

fn children_of(pid: i32) -> Vec<i32> {
    let mut kids = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
        .flatten()
    {
        if let Ok(s) = std::fs::read_to_string(task.path().join("children")) {
            kids.extend(s.split_whitespace().filter_map(|p| p.parse::<i32>().ok()));
        }
    }
    kids
}

fn alive(pid: i32) -> bool {
    // A zombie is not alive: read the state letter.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            s.rsplit(')')
                .next()
                .is_some_and(|rest| !rest.trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

#[test]
fn ctrl_c_on_the_demo_leaves_no_child_and_no_stale_node() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    plant();
    let mut demo = Kid::spawn(
        Command::new(cli())
            .args(["demo", "--no-build", "--no-report", "--realtime", "--out"])
            .arg(dir.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    // Wait until both children run.
    let mut kids = Vec::new();
    for _ in 0..2000 {
        kids = children_of(demo.pid());
        if kids.len() >= 2 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(kids.len() >= 2, "demo did not start its children");
    std::thread::sleep(Duration::from_millis(500));
    demo.signal(libc::SIGINT);
    let status = demo
        .wait(Duration::from_secs(60))
        .expect("demo did not exit after Ctrl-C");
    assert!(
        !status.success(),
        "an interrupted demo must not report success"
    );
    for k in &kids {
        assert!(!alive(*k), "child {k} survived the demo");
    }
    let mut stale = Vec::new();
    let config = flexlink::io::ipc::IpcOptions::new("list")
        .load_config()
        .unwrap();
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(view) = &state
            && let Ok(pid) = view.id().pid::<ipc::Service>()
            && kids.contains(&pid.value())
        {
            stale.push(pid.value());
        }
        CallbackProgression::Continue
    })
    .unwrap();
    assert!(stale.is_empty(), "stale iceoryx2 nodes of {stale:?}");
}

/// At the default 10 kHz, the pre-flight check either passes (a machine
/// that holds the stale window) or refuses with exit code 2 and its
/// figures, before any output (on this shared VM it refuses).
/// With `rt.preflight = "warn"` the daemon starts either way and the status
/// shows the figures.
#[test]
fn the_preflight_check_refuses_or_passes_and_the_status_shows_it() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &[("rt.preflight_seconds", "0.5")]);
    let p = prefix("preflight");
    let _plant = realtime_plant(&cfg, &p);
    let out = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--duration", "0.2", "--no-structural"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    match out.status.code() {
        Some(2) => {
            for needle in [
                "pre-flight: the worst wake-up latency",
                "exceeds the stale window of 300.0 µs",
                "supervisor.stale_cycles = 3 periods of 100.0 µs",
                "p99.9",
                "deploy/README.md",
                "Refusing to start",
            ] {
                assert!(stderr.contains(needle), "{needle:?} missing: {stderr}");
            }
            // Refused before the loop ran: no output, so no fault.
            assert!(!stderr.contains("flexlinkd running"), "{stderr}");
            assert!(!stderr.contains("fault:"), "{stderr}");
        }
        Some(0) => assert!(stderr.contains("pre-flight passed"), "{stderr}"),
        other => panic!("exit {other:?}: {stderr}"),
    }

    // "warn": it starts, and the status carries the figures.
    let mut edits = REALTIME.to_vec();
    edits.push(("rt.preflight_seconds", "0.3"));
    let cfg = config_with(dir.path(), &edits);
    let p = prefix("preflight-warn");
    let _plant = realtime_plant(&cfg, &p);
    let _d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let t = std::time::Instant::now();
    let v = loop {
        let o = Command::new(cli())
            .args(["status", "--json", "--prefix", &p, "--timeout-ms", "2000"])
            .output()
            .unwrap();
        if o.status.success() {
            break serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap();
        }
        assert!(t.elapsed() < Duration::from_secs(120), "no status");
        std::thread::sleep(Duration::from_millis(100));
    };
    let pre = &v["preflight"];
    assert_ne!(pre["result"], "skipped", "{v}");
    assert!(pre["latency_ns"]["max"].as_u64().unwrap() > 0, "{v}");
    assert!(
        pre["latency_ns"]["max"].as_u64() >= pre["latency_ns"]["p50"].as_u64(),
        "{v}"
    );
    // 500 Hz, stale_cycles = 5: a 10 ms window.
    assert_eq!(pre["limit_ns"], 10_000_000, "{v}");
}

/// `flexlink bench soak` runs both processes, samples them and writes JSON
/// with the promised keys (a smoke test of a fraction of a minute; the
/// figures are not checked).
#[test]
fn bench_soak_runs_and_writes_its_json() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &REALTIME);
    plant();
    daemon();
    let out_dir = dir.path().join("soak");
    let out = Kid::spawn(
        Command::new(cli())
            .args(["bench", "soak", "--seconds", "3", "--interval", "1"])
            .args(["--no-build", "--json", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out_dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(300));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("soak.json")).unwrap()).unwrap();
    assert_eq!(v, file);
    for key in [
        "windows",
        "rss_slope_kb_per_min",
        "worst_window",
        "totals",
        "preflight",
        "cpu_percent_mean",
    ] {
        assert!(!v[key].is_null(), "{key} missing: {v}");
    }
    let w = &v["windows"][0];
    for key in [
        "daemon",
        "plant",
        "overruns",
        "rejected_measurements",
        "recorder_lost_cycles",
        "latency_us_since_start",
    ] {
        assert!(!w[key].is_null(), "window {key} missing: {v}");
    }
    assert!(w["daemon"]["rss_kb"].as_u64().unwrap() > 0, "{v}");
    assert!(w["plant"]["rss_kb"].as_u64().unwrap() > 0, "{v}");
    assert!(v["totals"]["cycles"].as_u64().unwrap() > 0, "{v}");
    assert!(out_dir.join("soak.svg").exists());
    assert!(
        !out_dir.join("soak.mcap").exists(),
        "the recording is removed"
    );
}
