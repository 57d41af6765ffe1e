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

#[test]
fn realtime_run_completes_without_fault_and_reports_timing() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let prefix = prefix("rt");
    let rec = dir.path().join("rt.mcap");
    // 1 kHz, and a stale interlock of 20 periods, keep a shared 2-core CI
    // VM without an RT kernel (which can stall a process for milliseconds)
    // on time; the interlock itself, at its default of 3 cycles, is tested
    // in tests/faults.rs. The assertions are about behaviour, never about
    // latency figures. The gains were designed for 10 kHz, so this pacing
    // test runs without the piezo loop.
    let cfg = config_with(
        dir.path(),
        &[
            ("control.rate_hz", "1000.0"),
            ("control.piezo.derivative_cutoff_hz", "400.0"),
            ("supervisor.stale_cycles", "20"),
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
    assert!(!stderr.contains("fault:"), "a fault was logged: {stderr}");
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
