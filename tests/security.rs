//! The iceoryx2 services are private to the user that created them: as
//! root, a controller's status/control services open for root and not for
//! another (system) user. Skipped with a note when not run as root.

mod common;

use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

const OTHER: &str = "flexlink-test-other";

#[test]
fn another_user_cannot_open_the_controller_services() {
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("security test skipped: needs root (to create and switch to a second user)");
        return;
    }
    let have = Command::new("id")
        .arg(OTHER)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        let s = Command::new("useradd")
            .args(["--system", "--no-create-home", OTHER])
            .status()
            .expect("useradd");
        assert!(s.success(), "useradd {OTHER} failed");
    }
    // A copy of the CLI the other user can execute (the target dir may not
    // be reachable for it).
    let bin_dir = std::env::temp_dir().join(format!("flexlink-sec-{}", std::process::id()));
    std::fs::create_dir_all(&bin_dir).unwrap();
    std::fs::set_permissions(&bin_dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let cli_copy = bin_dir.join("flexlink");
    std::fs::copy(cli(), &cli_copy).unwrap();
    std::fs::set_permissions(&cli_copy, std::fs::Permissions::from_mode(0o755)).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(
        dir.path(),
        &[
            ("control.rate_hz", "500.0"),
            ("control.piezo.derivative_cutoff_hz", "200.0"),
            ("rt.preflight", "\"warn\""),
        ],
    );
    let p = prefix("sec");
    let _d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            // The structural gains are synthesised for 10 kHz (refused at
            // 500 Hz); this test is about who may talk to the services.
            .args(["--prefix", &p, "--no-structural"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let status = |as_other: bool| {
        let mut c = if as_other {
            let mut c = Command::new("runuser");
            c.args(["-u", OTHER, "--"]).arg(&cli_copy);
            c
        } else {
            Command::new(&cli_copy)
        };
        c.args(["status", "--json", "--prefix", &p, "--timeout-ms", "2000"])
            .current_dir("/")
            .stdin(Stdio::null())
            .output()
            .unwrap()
    };
    // The owner can read the status once the controller runs.
    let start = Instant::now();
    loop {
        let o = status(false);
        if o.status.success() {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            assert!(v["mode"].is_string(), "{v}");
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "the owner cannot read the status: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // The other user cannot, and is told so.
    let o = status(true);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success(),
        "{OTHER} read the status: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(
        !err.contains("failed to execute"),
        "runuser could not run the CLI: {err}"
    );
    assert!(err.contains("error"), "no error message: {err}");
    // Nor the control service.
    let o = {
        let mut c = Command::new("runuser");
        c.args(["-u", OTHER, "--"])
            .arg(&cli_copy)
            .args(["stop", "--prefix", &p, "--timeout-ms", "2000"])
            .current_dir("/")
            .stdin(Stdio::null())
            .output()
            .unwrap()
    };
    assert!(!o.status.success(), "{OTHER} stopped the controller");
    assert!(status(false).status.success(), "the owner lost the status");
    let _ = std::fs::remove_dir_all(&bin_dir);
}
