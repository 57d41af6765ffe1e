//! The C example driver (`examples/c-driver/`), built with its Makefile
//! against the static library cargo built for this test run, passes
//! `flexlink check-driver` and is regulated by `flexlinkd --lockstep`, as
//! the Rust and Python example drivers are (tests/drivers.rs). The binaries
//! are the ones `cargo test --workspace` built; the only thing built here
//! is the outside C program (with `make` and `cc`).

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

/// `<target>/<profile>/deps`, where cargo put this package's libraries,
/// static and shared, for this test run (`cargo build` would copy them up
/// to `<target>/<profile>`; a test build leaves them here). This test
/// depends on the library, so they are fresh.
fn lib_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().to_path_buf()
}

/// Builds `examples/c-driver/fake_arm` with `make` into the target
/// directory, once per test binary.
fn c_driver() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let libs = lib_dir();
            let lib = libs.join("libflexlink_driver_c.a");
            assert!(
                lib.exists(),
                "{} missing: cargo builds it for this test",
                lib.display()
            );
            let out = libs.parent().unwrap().join("c-driver");
            std::fs::create_dir_all(&out).unwrap();
            let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/c-driver");
            let make = Command::new("make")
                .arg("-C")
                .arg(&example)
                .arg(format!("LIBDIR={}", libs.display()))
                .arg(format!("OUT={}", out.display()))
                .output()
                .unwrap_or_else(|e| panic!("cannot run make (.ci/run installs it): {e}"));
            assert!(
                make.status.success(),
                "make -C examples/c-driver failed:\n{}{}",
                String::from_utf8_lossy(&make.stdout),
                String::from_utf8_lossy(&make.stderr)
            );
            out.join("fake_arm")
        })
        .clone()
}

/// Starts the C driver on `p` with `args`, its log in a file, and waits
/// until it publishes.
fn start(p: &str, args: &[&str]) -> (Kid, PathBuf) {
    let log = std::env::temp_dir().join(format!("{p}.c-driver.log"));
    let kid = Kid::spawn(
        Command::new(c_driver())
            .args(["--prefix", p])
            .args(args)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    if !try_wait_for_driver(p, Duration::from_secs(60)) {
        panic!(
            "the C driver never published {p}/measurement; its log:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
    }
    (kid, log)
}

/// SIGTERM: the driver makes its outputs safe, publishes a last sample and
/// `flexlink_driver_run` returns FLEXLINK_OK, which `main` returns.
fn stop(mut kid: Kid, log: &Path) {
    kid.signal(libc::SIGTERM);
    let status = kid.wait(Duration::from_secs(30));
    let text = std::fs::read_to_string(log).unwrap_or_default();
    assert!(
        status.is_some_and(|s| s.success()),
        "the C driver did not exit 0 after SIGTERM ({status:?}); its log:\n{text}"
    );
    assert!(text.contains("stopped, outputs safe"), "{text}");
    let _ = std::fs::remove_file(log);
}

#[test]
fn check_driver_passes_the_c_example() {
    let p = prefix("c-chk");
    let (driver, log) = start(&p, &["--lockstep", "--rate", "1000"]);
    let out = Kid::spawn(
        Command::new(cli())
            .args(["check-driver", "--json", "--prefix", &p])
            .args([
                "--lockstep",
                "--rate",
                "1000",
                "--torque",
                "0.1",
                "--voltage",
                "1",
            ])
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
    // As for the Rust and Python examples (crates/tools/tests/check_driver.rs):
    // exit 0, no clause failed, passed overall (lockstep skips the
    // real-time clauses).
    let clauses = json["clauses"].as_array().expect("clauses");
    let failed: Vec<_> = clauses
        .iter()
        .filter(|c| c["verdict"] == "FAIL")
        .map(|c| c.to_string())
        .collect();
    let passed = clauses.iter().filter(|c| c["verdict"] == "PASS").count();
    assert!(
        out.status.success() && failed.is_empty() && json["passed"] == true && passed > 10,
        "check-driver against the C driver: exit {:?}, {passed} passed, failed: {failed:#?}\n{json:#}",
        out.status.code()
    );
    stop(driver, &log);
}

#[test]
fn flexlinkd_regulates_against_the_c_example() {
    let p = prefix("c-reg");
    // The default rate, 10 kHz, is the controller's control.rate_hz.
    let (driver, log) = start(&p, &["--lockstep"]);
    let out = Kid::spawn(
        Command::new(daemon())
            // The C example is the fake_hardware bench (a rigid arm on a
            // soft spring), not the flexible link: the structural law,
            // synthesised for the link's contact, drives that arm into a
            // torque limit cycle (README, Results), so Eq. 9 runs alone, as
            // in tests/drivers.rs. What this test checks is the driver.
            .args(["--prefix", &p, "--lockstep", "--duration", "1.5"])
            .arg("--no-structural")
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(300));
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "flexlinkd failed: {text}");
    for step in [
        "Idle -> Approach",
        "Approach -> Contact",
        "Contact -> Regulate",
    ] {
        assert!(
            text.contains(step),
            "C driver: no {step:?} in the log:\n{text}"
        );
    }
    assert!(
        !text.contains("fault:"),
        "C driver: a fault latched:\n{text}"
    );
    stop(driver, &log);
}

#[test]
fn the_c_example_is_under_60_lines() {
    let src = include_str!("../../../examples/c-driver/fake_arm.c");
    let n = src.lines().count();
    assert!(
        n < 60,
        "examples/c-driver/fake_arm.c has {n} lines; the issue asks for < 60"
    );
}
