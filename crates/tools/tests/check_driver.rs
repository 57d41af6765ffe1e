//! `flexlink check-driver` against real drivers: it passes against
//! flexlink-plant (lockstep and real time), the kit's fake-hardware example
//! and the Python example driver, and it fails on the right clauses
//! against deliberately broken drivers (the kit's `faulty_driver` fixture,
//! and flexlink-plant with the wrong options).
//!
//! Real-time runs are at 1 kHz with a 9 ms watchdog: a shared 2-core CI
//! machine stalls processes for milliseconds. The assertions are about
//! verdicts; the timeouts below are watchdogs against hangs.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

/// The checker's real-time runs and the drivers take turns for the cores.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The clauses that depend on the machine's timing in real time; a broken
/// fixture may fail them besides its own clause on a loaded machine.
const TIMING: [&str; 3] = ["period.mean", "period.jitter", "watchdog.trip"];

struct Verdicts {
    code: i32,
    failed: BTreeSet<String>,
    passed: BTreeSet<String>,
    json: serde_json::Value,
}

fn check(prefix: &str, extra: &[&str]) -> Verdicts {
    let out = Kid::spawn(
        Command::new(cli())
            .args(["check-driver", "--json", "--prefix", prefix])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(180));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "check-driver JSON: {e}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    let ids = |v: &str| {
        json["clauses"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["verdict"] == v)
            .map(|c| c["id"].as_str().unwrap().to_string())
            .collect::<BTreeSet<_>>()
    };
    Verdicts {
        code: out.status.code().unwrap_or(-1),
        failed: ids("FAIL"),
        passed: ids("PASS"),
        json,
    }
}

fn assert_passes(v: &Verdicts, what: &str) {
    assert_eq!(
        (v.code, &v.failed),
        (0, &BTreeSet::new()),
        "{what}: {:#}",
        v.json
    );
    assert_eq!(v.json["passed"], true);
}

/// A 1 kHz config for flexlink-plant, with the CI watchdog of 9 ms.
fn plant_config(dir: &Path) -> std::path::PathBuf {
    config_with(
        dir,
        &[
            ("control.rate_hz", "1000.0"),
            ("control.piezo.derivative_cutoff_hz", "200.0"),
            ("plant.watchdog_timeout", "0.009"),
        ],
    )
}

/// A lockstep flexlink-plant on `p` with `cfg` and `extra` arguments,
/// once it publishes.
fn lockstep_plant(cfg: &Path, p: &str, extra: &[&str]) -> Kid {
    let plant = Kid::spawn(
        Command::new(plant())
            .arg("--config")
            .arg(cfg)
            .args(["--prefix", p, "--lockstep"])
            .args(extra)
            .stderr(Stdio::null()),
    );
    wait_for_driver(p, Duration::from_secs(60));
    plant
}

const RT: [&str; 8] = [
    "--realtime",
    "--rate",
    "1000",
    "--watchdog-timeout",
    "0.009",
    "--torque",
    "0.01",
    "--trials",
];

#[test]
fn passes_against_flexlink_plant_in_lockstep_and_real_time() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = plant_config(dir.path());
    // Lockstep, with a second plant on the prefix that must refuse.
    let p = prefix("chk-plant-ls");
    let _plant = lockstep_plant(&cfg, &p, &[]);
    let second = format!(
        "{} --config {} --prefix {p} --lockstep",
        plant().display(),
        cfg.display()
    );
    let v = check(
        &p,
        &[
            "--lockstep",
            "--rate",
            "1000",
            "--torque",
            "0.01",
            "--voltage",
            "1",
            "--second-instance",
            &second,
        ],
    );
    assert_passes(&v, "flexlink-plant, lockstep");
    for id in [
        "type.measurement",
        "qos.measurement",
        "lockstep.answer",
        "lockstep.unasked",
        "enable.zero_is_safe",
        "single_instance.second",
    ] {
        assert!(v.passed.contains(id), "{id} not checked: {:#}", v.json);
    }
    // Real time.
    let p = prefix("chk-plant-rt");
    let _plant = realtime_plant(&cfg, &p);
    wait_for_driver(&p, Duration::from_secs(60));
    let v = check(&p, &[&RT[..], &["3", "--voltage", "1"]].concat());
    assert_passes(&v, "flexlink-plant, real time");
    for id in [
        "watchdog.trip",
        "watchdog.count",
        "watchdog.recovery",
        "period.mean",
    ] {
        assert!(v.passed.contains(id), "{id} not checked: {:#}", v.json);
    }
}

#[test]
fn passes_against_the_fake_hardware_example() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let p = prefix("chk-fake");
    let _driver = Kid::spawn(
        Command::new(driver_example("fake_hardware"))
            .args(["--prefix", &p, "--lockstep", "--rate", "1000"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    let v = check(&p, &["--lockstep", "--rate", "1000", "--torque", "0.01"]);
    assert_passes(&v, "fake_hardware example");
}

#[test]
fn passes_against_the_python_driver() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let Some(script) = python_driver() else {
        return;
    };
    let python = |p: &str, pacing: &str| {
        Kid::spawn(
            Command::new("python3")
                .arg(&script)
                .args(["--prefix", p, pacing, "--rate", "1000"])
                .args(["--watchdog-timeout", "0.009"])
                .stderr(Stdio::null()),
        )
    };
    let p = prefix("chk-py-ls");
    let _driver = python(&p, "--lockstep");
    wait_for_driver(&p, Duration::from_secs(60));
    let second = format!(
        "python3 {} --prefix {p} --lockstep --rate 1000",
        script.display()
    );
    let v = check(
        &p,
        &[
            "--lockstep",
            "--rate",
            "1000",
            "--torque",
            "0.01",
            "--second-instance",
            &second,
        ],
    );
    assert_passes(&v, "Python driver, lockstep");
    assert!(v.passed.contains("single_instance.second"), "{:#}", v.json);
    let p = prefix("chk-py-rt");
    let _driver = python(&p, "--realtime");
    wait_for_driver(&p, Duration::from_secs(60));
    let v = check(&p, &[&RT[..], &["3"]].concat());
    assert_passes(&v, "Python driver, real time");
}

/// Runs `faulty_driver --fault <fault>` and the checker; the clauses in
/// `expected` must fail, and nothing else but timing clauses may.
fn broken(fault: &str, lockstep: bool, expected: &[&str]) {
    let p = prefix(&format!("chk-{fault}"));
    let pacing = if lockstep { "--lockstep" } else { "--realtime" };
    let _driver = Kid::spawn(
        Command::new(driver_example("faulty_driver"))
            .args(["--prefix", &p, "--fault", fault, pacing, "--rate", "1000"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    let v = if lockstep {
        check(&p, &["--lockstep", "--rate", "1000", "--torque", "0.01"])
    } else {
        check(&p, &[&RT[..], &["3"]].concat())
    };
    assert_eq!(v.code, 1, "{fault}: exit code: {:#}", v.json);
    assert_failures(fault, &v, expected);
}

fn assert_failures(what: &str, v: &Verdicts, expected: &[&str]) {
    for id in expected {
        assert!(
            v.failed.contains(*id),
            "{what}: {id} should fail: {:#}",
            v.json
        );
    }
    let stray: Vec<_> = v
        .failed
        .iter()
        .filter(|id| !expected.contains(&id.as_str()) && !TIMING.contains(&id.as_str()))
        .collect();
    assert!(
        stray.is_empty(),
        "{what}: also failed {stray:?}: {:#}",
        v.json
    );
}

#[test]
fn fails_on_the_right_clauses_against_broken_drivers() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    broken("watchdog-50ms", false, &["watchdog.trip"]);
    broken("repeat-seq", false, &["seq.increment"]);
    broken("no-trip-count", false, &["watchdog.count"]);
    broken("ignore-enable", true, &["enable.zero_is_safe"]);
    broken("extra-bit", true, &["status.defined"]);
    broken(
        "free-run",
        true,
        &[
            "lockstep.unasked",
            "lockstep.answer",
            "lockstep.stamp",
            "seq.increment",
        ],
    );
    broken("wrong-type", true, &["type.measurement", "service.command"]);
}

#[test]
fn fails_on_channels_pacing_and_domain_mismatches() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = plant_config(dir.path());
    // Three published channels against a controller of four.
    let p = prefix("chk-channels");
    let _plant = lockstep_plant(&cfg, &p, &["--channels", "3"]);
    let v = check(&p, &["--lockstep", "--rate", "1000", "--channels", "4"]);
    assert_failures("--channels 3", &v, &["channels"]);
    drop(_plant);
    // A lockstep plant, checked as a real-time one: the pacing flags differ
    // (and a lockstep plant never trips its watchdog).
    let p = prefix("chk-pacing");
    let _plant = lockstep_plant(&cfg, &p, &[]);
    let v = check(&p, &[&RT[..], &["1"]].concat());
    assert!(v.failed.contains("pacing.flag"), "{:#}", v.json);
    drop(_plant);
    // A driver in another iceoryx2 domain (its own config file) is not
    // found, and the checker says where it looked.
    let other = dir.path().join("other.toml");
    std::fs::write(
        &other,
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"flexlink_other_{}_\"\n",
            dir.path().join("iox").display(),
            std::process::id()
        ),
    )
    .unwrap();
    let p = prefix("chk-domain");
    let _plant = Kid::spawn(
        Command::new(plant())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--lockstep", "--iceoryx-config"])
            .arg(&other)
            .stderr(Stdio::null()),
    );
    std::thread::sleep(Duration::from_secs(2));
    let v = check(&p, &["--lockstep", "--rate", "1000"]);
    assert_failures("another domain", &v, &["service.measurement"]);
    let measured = v.json["clauses"][0]["measured"].as_str().unwrap();
    assert!(measured.contains("same iceoryx2 config"), "{measured}");
    // With the same config, it is found.
    let v = check(
        &p,
        &[
            "--lockstep",
            "--rate",
            "1000",
            "--iceoryx-config",
            other.to_str().unwrap(),
        ],
    );
    assert_passes(&v, "the driver's own domain");
}
