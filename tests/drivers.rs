//! flexlinkd against drivers that are not the simulator: the driver kit's
//! fake-hardware example (Rust) and the Python example driver, both in
//! lockstep, through the whole approach to Regulate. The controller is the
//! unchanged daemon; only the process behind the protocol differs.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

/// Runs flexlinkd in lockstep against the driver started by `driver` and
/// returns its log.
fn run_against(p: &str, driver: &mut Command) -> String {
    // The driver's log goes to a file, shown if the driver never appears
    // (a driver that dies at start-up would otherwise fail the test with
    // no reason).
    let log_path = std::env::temp_dir().join(format!("{p}.driver.log"));
    let log_file = std::fs::File::create(&log_path).expect("driver log file");
    let mut driver = Kid::spawn(driver.stdout(Stdio::null()).stderr(log_file));
    if !try_wait_for_driver(p, Duration::from_secs(60)) {
        let status = driver.wait(Duration::from_millis(100));
        let log = std::fs::read_to_string(&log_path).unwrap_or_default();
        panic!(
            "no driver published {p}/measurement within 60 s (driver exit: {status:?}); its log:\n{log}"
        );
    }
    let out = Kid::spawn(
        Command::new(daemon())
            // The example drivers model a rigid arm on a soft, damped
            // spring (2 kN/m), not the flexible link: the structural law is
            // synthesised for the link's contact (K_e ± 20 %), and its
            // force-rate feedback, which damps the link's contact mode,
            // pumps a rigid arm on a surface ten times softer than the
            // link's contact linearised at f_d (19 kN/m): a torque limit
            // cycle (see the README's results). What this test
            // checks is the driver contract, so Eq. 9 runs alone.
            .args([
                "--prefix",
                p,
                "--lockstep",
                "--duration",
                "1.5",
                "--no-structural",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(300));
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "flexlinkd failed: {log}");
    drop(driver);
    let _ = std::fs::remove_file(&log_path);
    log
}

fn assert_regulates(log: &str, who: &str) {
    for step in [
        "Idle -> Approach",
        "Approach -> Contact",
        "Contact -> Regulate",
    ] {
        assert!(log.contains(step), "{who}: no {step:?} in the log:\n{log}");
    }
    assert!(!log.contains("fault:"), "{who}: a fault latched:\n{log}");
}

#[test]
fn flexlinkd_regulates_against_the_fake_hardware_example() {
    let p = prefix("drv-fake");
    let log = run_against(
        &p,
        Command::new(driver_example("fake_hardware")).args(["--prefix", &p, "--lockstep"]),
    );
    assert_regulates(&log, "fake_hardware");
}

#[test]
fn flexlinkd_regulates_against_the_python_driver() {
    let Some(script) = python_driver() else {
        return;
    };
    let p = prefix("drv-py");
    let log = run_against(
        &p,
        Command::new("python3")
            .arg(&script)
            .args(["--prefix", &p, "--lockstep"]),
    );
    assert_regulates(&log, "Python driver");
}
