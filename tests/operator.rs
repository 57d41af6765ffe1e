//! The operator CLI end to end against a running real-time controller:
//! `status` (text and `--json`), `start`, `stop`, `reset`, `set`, `get`,
//! and a refused request that changes nothing.

mod common;

use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::*;

fn run(prefix: &str, args: &[&str]) -> Output {
    Command::new(cli())
        .args(args)
        .args(["--prefix", prefix, "--timeout-ms", "3000"])
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn ok(prefix: &str, args: &[&str]) -> String {
    let o = run(prefix, args);
    assert!(
        o.status.success(),
        "flexlink {args:?}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn status(prefix: &str) -> Option<serde_json::Value> {
    let o = run(prefix, &["status", "--json"]);
    o.status
        .success()
        .then(|| serde_json::from_slice(&o.stdout).ok())
        .flatten()
}

/// Polls the status until `f` holds (a hang guard, not a timing check).
fn wait_status(prefix: &str, what: &str, f: impl Fn(&serde_json::Value) -> bool) {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120) {
        if let Some(s) = status(prefix)
            && f(&s)
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("timed out waiting for {what}: {:?}", status(prefix));
}

fn mode_is(m: &'static str) -> impl Fn(&serde_json::Value) -> bool {
    move |s| s["mode"] == m
}

#[test]
fn operator_cli_against_a_realtime_controller() {
    let dir = tempfile::tempdir().unwrap();
    let mut edits = REALTIME.to_vec();
    edits.push(("supervisor.autostart", "false"));
    let cfg = config_with(dir.path(), &edits);
    let p = prefix("op");
    let _plant = realtime_plant(&cfg, &p);
    let _d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    wait_status(&p, "Idle", mode_is("Idle"));

    // Text status names the mode and the parameters.
    let text = ok(&p, &["status"]);
    assert!(text.contains("mode         Idle"), "{text}");
    assert!(text.contains("K_pf = 0.2"), "{text}");

    ok(&p, &["start"]);
    wait_status(&p, "Approach", |s| {
        matches!(
            s["mode"].as_str(),
            Some("Approach" | "Contact" | "Regulate")
        )
    });
    ok(&p, &["stop"]);
    wait_status(&p, "Stopped", mode_is("Stopped"));
    ok(&p, &["reset"]);
    wait_status(&p, "Idle after reset", mode_is("Idle"));

    // set several parameters at once; get shows them.
    ok(&p, &["set", "f_d=3", "kpf=0.25", "structural=off"]);
    let got = ok(&p, &["get"]);
    assert!(got.contains("f_d         3 N"), "{got}");
    assert!(got.contains("kpf         0.25"), "{got}");
    assert!(got.contains("structural  off"), "{got}");
    wait_status(&p, "the new parameters in the status", |s| {
        s["f_d"] == 3.0 && s["kpf"] == 0.25 && s["structural"] == false
    });

    // An unstable K_pf is refused with a reason and changes nothing.
    let o = run(&p, &["set", "kpf=0.9"]);
    assert!(!o.status.success(), "kpf=0.9 accepted");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("refused"), "no reason: {err}");
    assert!(
        err.to_lowercase().contains("k_pf") || err.contains("kpf"),
        "{err}"
    );
    let got = ok(&p, &["get"]);
    assert!(
        got.contains("kpf         0.25"),
        "the refused set changed K_pf: {got}"
    );

    // reset from Idle is refused (nothing to reset) and says so.
    let o = run(&p, &["reset"]);
    assert!(!o.status.success(), "reset in Idle accepted");
    assert!(!o.stderr.is_empty(), "refusal without a message");
    assert_eq!(status(&p).unwrap()["mode"], "Idle");
}
