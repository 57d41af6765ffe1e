//! Recordings on disk: their size on the default run, and what a full disk
//! does to them.
//!
//! - The default 3 s scenario (10 kHz, lockstep) records at most 200 bytes
//!   per cycle, with and without structural control (a size, not a time).
//! - A recording onto a full 1 MiB tmpfs: the write error is logged when it
//!   happens, naming ENOSPC, while the loop keeps running; `flexlink
//!   status` counts the lost cycles; the exit summary counts them and the
//!   daemon exits 3; `flexlink export` and `flexlink report` read the file
//!   up to its last complete chunk and say how much is lost. Mounting the
//!   tmpfs needs root (CI runs as root); where mount is not permitted the
//!   test says so and passes.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;

/// The bytes per cycle of a lockstep run of `seconds` on the default config.
fn bytes_per_cycle(dir: &std::path::Path, structural: bool) -> (f64, u64, usize) {
    let p = prefix("size");
    let rec = dir.join(format!("run-{structural}.mcap"));
    let _plant = Kid::spawn(Command::new(plant()).args(["--prefix", &p, "--lockstep"]));
    let mut d = Command::new(daemon());
    d.args(["--prefix", &p, "--lockstep", "--duration", "3", "--record"])
        .arg(&rec)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if !structural {
        d.arg("--no-structural");
    }
    let out = Kid::spawn(&mut d).wait_output(Duration::from_secs(600));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::metadata(&rec).unwrap().len();
    let r = flexlink_tools::telemetry::read_recording(&rec).unwrap();
    assert!(r.complete());
    assert_eq!(r.dropped, Some(0));
    (
        bytes as f64 / r.records.len() as f64,
        bytes,
        r.records.len(),
    )
}

#[test]
fn the_default_run_records_at_most_200_bytes_per_cycle() {
    let dir = tempfile::tempdir().unwrap();
    for structural in [false, true] {
        let (per_cycle, bytes, cycles) = bytes_per_cycle(dir.path(), structural);
        println!(
            "structural control {structural}: {bytes} bytes for {cycles} cycles = {per_cycle:.1} B/cycle"
        );
        assert!(cycles >= 30_000, "{cycles} cycles for 3 s at 10 kHz");
        assert!(
            per_cycle <= 200.0,
            "structural {structural}: {per_cycle:.1} bytes per cycle, expected ≤ 200"
        );
    }
}

/// A 1 MiB tmpfs, unmounted on drop.
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    fn mount(at: &std::path::Path) -> Result<Self, String> {
        std::fs::create_dir_all(at).map_err(|e| e.to_string())?;
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=1M", "tmpfs"])
            .arg(at)
            .output()
            .map_err(|e| format!("cannot run mount: {e}"))?;
        if o.status.success() {
            Ok(Self(at.to_path_buf()))
        } else {
            Err(String::from_utf8_lossy(&o.stderr).trim().to_string())
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// The number after `before` in `text`.
fn number_after(text: &str, before: &str) -> Option<u64> {
    let at = text.find(before)? + before.len();
    text[at..]
        .split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

#[test]
fn a_full_disk_is_reported_counted_and_the_file_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("full");
    let _tmpfs = match Tmpfs::mount(&mnt) {
        Ok(t) => t,
        Err(e) => {
            println!("SKIPPED: cannot mount a 1 MiB tmpfs (needs root or CAP_SYS_ADMIN): {e}");
            return;
        }
    };
    let rec = mnt.join("run.mcap");
    let p = prefix("full");
    let _plant = Kid::spawn(
        Command::new(plant())
            .args(["--prefix", &p, "--lockstep"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let mut d = Kid::spawn(
        Command::new(daemon())
            .args(["--prefix", &p, "--lockstep", "--record"])
            .arg(&rec)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let lines = Arc::new(Mutex::new(Vec::<String>::new()));
    let stderr = d.0.as_mut().unwrap().stderr.take().unwrap();
    let sink = lines.clone();
    let reader = std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            sink.lock().unwrap().push(l);
        }
    });
    let log = || lines.lock().unwrap().join("\n");
    // The error is logged while the daemon runs (a watchdog, not a timing
    // check).
    let t = Instant::now();
    while !log().contains("No space left on device") {
        assert!(
            d.0.as_mut().unwrap().try_wait().unwrap().is_none(),
            "flexlinkd exited before reporting the full disk:\n{}",
            log()
        );
        assert!(
            t.elapsed() < Duration::from_secs(300),
            "no error:\n{}",
            log()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let first_error = log();
    assert!(first_error.contains("os error 28"), "{first_error}");
    assert!(
        first_error.contains("the control loop keeps running"),
        "{first_error}"
    );
    assert!(!first_error.contains("stopped after"), "{first_error}");

    // The loop keeps running, and the status counts the lost cycles.
    let mut seen = serde_json::Value::Null;
    let t = Instant::now();
    loop {
        let o = Command::new(cli())
            .args(["status", "--json", "--prefix", &p, "--timeout-ms", "2000"])
            .output()
            .unwrap();
        if o.status.success() {
            seen = serde_json::from_slice(&o.stdout).unwrap();
            if seen["recording"]["lost_cycles"].as_u64().unwrap_or(0) > 0 {
                break;
            }
        }
        assert!(t.elapsed() < Duration::from_secs(120), "status: {seen}");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        seen["recording"]["error"]
            .as_str()
            .is_some_and(|e| e.contains("No space left on device")),
        "{seen}"
    );
    let cycles_then = seen["cycles"].as_u64().unwrap();
    assert!(
        cycles_then > seen["recording"]["cycles"].as_u64().unwrap(),
        "{seen}"
    );
    assert!(
        d.0.as_mut().unwrap().try_wait().unwrap().is_none(),
        "flexlinkd stopped after the write error"
    );

    d.signal(libc::SIGTERM);
    let status = d
        .wait(Duration::from_secs(60))
        .expect("flexlinkd did not stop");
    reader.join().unwrap();
    let all = log();
    assert_eq!(status.code(), Some(3), "exit status {status}:\n{all}");
    assert!(all.contains("recording incomplete"), "{all}");
    let stopped = all.find("stopped after").expect("exit summary");
    assert!(
        all.find("No space left on device").unwrap() < stopped,
        "the error was logged only at shutdown:\n{all}"
    );
    let written = number_after(&all, "the file holds ").expect("cycles in the file");
    // "recording incomplete: <path>: <n> cycles lost (...)".
    let lost = all
        .split("recording incomplete: ")
        .nth(1)
        .and_then(|s| number_after(s, ": "))
        .expect("lost cycles");
    assert!(written > 0 && lost > 0, "{all}");

    // `flexlink export` reads the complete chunks and says what is lost.
    let csv = dir.path().join("run.csv");
    let o = Command::new(cli())
        .arg("export")
        .arg(&rec)
        .arg("--csv")
        .arg("-o")
        .arg(&csv)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "export: {err}");
    assert!(err.contains("the recording is cut"), "{err}");
    assert!(err.contains(&format!("{written} cycles read")), "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).collect();
    assert_eq!(rows.len() as u64, written, "one row per cycle in the file");
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.split(',').next(), Some(i.to_string().as_str()));
    }

    // So does `flexlink report`.
    let o = Command::new(cli())
        .arg("report")
        .arg(&rec)
        .arg("--out")
        .arg(dir.path().join("report"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "report: {err}");
    assert!(err.contains("the recording is cut"), "{err}");
}
