//! A recording survives the way a daemon is normally stopped: `flexlinkd`
//! running open-ended (no `--duration`) gets SIGTERM, and the MCAP file it
//! leaves is complete (summary written, nothing dropped), readable by
//! flexlink's reader, exportable as CSV, and — in the Python `mcap`
//! reference reader — holds one `/command` message per cycle run.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

#[test]
fn sigterm_leaves_a_complete_recording() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = prefix("sigterm");
    let rec = dir.path().join("run.mcap");
    let _plant = Kid::spawn(Command::new(plant()).args(["--prefix", &prefix, "--lockstep"]));
    let mut d = Kid::spawn(
        Command::new(daemon())
            .args(["--prefix", &prefix, "--lockstep", "--record"])
            .arg(&rec)
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    // The recorder opens the file after the signal handler is installed:
    // from then on SIGTERM means "stop cleanly". (A watchdog, not a timing
    // check.)
    let t = std::time::Instant::now();
    while !rec.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "no recording started"
        );
        assert!(
            d.0.as_mut().unwrap().try_wait().unwrap().is_none(),
            "flexlinkd exited"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_secs(1));
    d.signal(libc::SIGTERM);
    let status = d
        .wait(Duration::from_secs(60))
        .expect("flexlinkd did not stop within 60 s of SIGTERM");
    assert!(status.success(), "flexlinkd exit: {status}");

    let r = flexlink_tools::telemetry::read_recording(&rec).unwrap();
    assert!(!r.records.is_empty(), "no records");
    assert_eq!(r.dropped, Some(0), "summary: dropped {:?}", r.dropped);
    assert!(r.complete());
    assert_eq!(r.cycles_written, Some(r.records.len() as u64));
    let cycles: Vec<u64> = r.records.iter().map(|c| c.cycle).collect();
    assert!(
        cycles.windows(2).all(|w| w[1] == w[0] + 1),
        "cycles not consecutive"
    );

    let out = Kid::spawn(
        Command::new(cli())
            .arg("export")
            .arg(&rec)
            .arg("--csv")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(120));
    assert!(
        out.status.success(),
        "export: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = String::from_utf8(out.stdout).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().expect("CSV header");
    assert!(header.contains("cycle"), "header: {header}");
    let columns = header.split(',').count();
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), r.records.len(), "one CSV row per record");
    assert!(rows.iter().all(|l| l.split(',').count() == columns));
}

const COUNT_COMMANDS: &str = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
n = 0
seqs = []
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, body in reader.iter_decoded_messages():
        if channel.topic == "/command":
            n += 1
            seqs.append(body.cycle)
print(json.dumps({"commands": n, "first": seqs[:1], "last": seqs[-1:]}))
"#;

/// The cycle count from the daemon's exit line "stopped after N cycles".
fn cycles_from_log(stderr: &str) -> u64 {
    let at = stderr
        .find("stopped after ")
        .unwrap_or_else(|| panic!("no exit summary in: {stderr}"));
    stderr[at + "stopped after ".len()..]
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no cycle count in: {stderr}"))
}

#[test]
fn python_mcap_counts_one_command_per_cycle() {
    let python_ok = Command::new("python3")
        .args(["-c", "import mcap, mcap_ros2"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !python_ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but python3 cannot import mcap and mcap_ros2 (.ci/run installs them)"
        );
        println!(
            "SKIPPED: python3 cannot import mcap and mcap_ros2 \
             (pip install mcap mcap-ros2-support to run this test)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let prefix = prefix("pymcap");
    let rec = dir.path().join("demo.mcap");
    let _plant = Kid::spawn(Command::new(plant()).args(["--prefix", &prefix, "--lockstep"]));
    let out = Kid::spawn(
        Command::new(daemon())
            .args(["--prefix", &prefix, "--lockstep", "--duration", "0.3"])
            .arg("--record")
            .arg(&rec)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(300));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "flexlinkd: {stderr}");
    let cycles = cycles_from_log(&stderr);
    assert!(cycles > 0);

    let py = Command::new("python3")
        .arg("-c")
        .arg(COUNT_COMMANDS)
        .arg(&rec)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "python: {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    assert_eq!(
        v["commands"].as_u64(),
        Some(cycles),
        "/command messages vs cycles run: {v}"
    );
    assert_eq!(v["first"][0].as_u64(), Some(0), "{v}");
    assert_eq!(v["last"][0].as_u64(), Some(cycles - 1), "{v}");
}
