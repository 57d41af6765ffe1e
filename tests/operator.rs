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

/// Why an attempt of the real-time scenario stopped short.
#[derive(Debug)]
enum Short {
    /// The controller latched a fault that a machine stall causes (a stale
    /// measurement or the plant's watchdog: the loop or the plant did not
    /// run for milliseconds). The status names it; the scenario is about
    /// the operator CLI, not about the machine, so it is run again.
    Stalled(serde_json::Value),
}

/// Polls the status until `f` holds (a hang guard, not a timing check).
/// A latched fault ends the wait: `Err` when a machine stall explains it
/// (only [`STALL_FAULTS`]), a panic otherwise.
fn wait_status(
    prefix: &str,
    what: &str,
    f: impl Fn(&serde_json::Value) -> bool,
) -> Result<(), Short> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120) {
        if let Some(s) = status(prefix) {
            if f(&s) {
                return Ok(());
            }
            if s["mode"] == "Fault" {
                assert!(stall_explains(&s), "a fault while waiting for {what}: {s}");
                return Err(Short::Stalled(s));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("timed out waiting for {what}: {:?}", status(prefix));
}

fn mode_is(m: &'static str) -> impl Fn(&serde_json::Value) -> bool {
    move |s| s["mode"] == m
}

/// Runs the real-time scenario up to three times: an attempt cut short by
/// a fault that a machine stall latches ([`Short::Stalled`]) is repeated
/// on fresh processes; any other fault, a wrong reply or a fourth stall
/// fails the test.
#[test]
fn operator_cli_against_a_realtime_controller() {
    for attempt in 0..3 {
        match operator_scenario(attempt) {
            Ok(()) => return,
            Err(Short::Stalled(s)) => {
                eprintln!("attempt {attempt}: cut short by a machine stall: {s}")
            }
        }
    }
    panic!("three attempts in a row were cut short by machine stalls");
}

fn operator_scenario(attempt: u32) -> Result<(), Short> {
    let dir = tempfile::tempdir().unwrap();
    let mut edits = REALTIME.to_vec();
    edits.push(("supervisor.autostart", "false"));
    let cfg = config_with(dir.path(), &edits);
    let p = prefix(&format!("op{attempt}"));
    let _plant = realtime_plant(&cfg, &p);
    let _d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    wait_status(&p, "Idle", mode_is("Idle"))?;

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
    })?;
    ok(&p, &["stop"]);
    wait_status(&p, "Stopped", mode_is("Stopped"))?;
    ok(&p, &["reset"]);
    wait_status(&p, "Idle after reset", mode_is("Idle"))?;

    // set several parameters at once; get shows them.
    ok(&p, &["set", "f_d=3", "kpf=0.25", "structural=off"]);
    let got = ok(&p, &["get"]);
    assert!(got.contains("f_d         3 N"), "{got}");
    assert!(got.contains("kpf         0.25"), "{got}");
    assert!(got.contains("structural  off"), "{got}");
    wait_status(&p, "the new parameters in the status", |s| {
        s["f_d"] == 3.0 && s["kpf"] == 0.25 && s["structural"] == false
    })?;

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
    Ok(())
}

/// `flexlink ARGS --prefix P --timeout-ms T`.
fn run_t(prefix: &str, args: &[&str], timeout_ms: u32) -> Output {
    Command::new(cli())
        .args(args)
        .args(["--prefix", prefix, "--timeout-ms", &timeout_ms.to_string()])
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// What the CLI said became of a request.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Said {
    Applied,
    NothingChanged,
    Unknown,
}

fn said(what: &str, o: &Output) -> Said {
    let err = String::from_utf8_lossy(&o.stderr);
    match o.status.code() {
        Some(0) => Said::Applied,
        Some(1) if err.contains("not applied") && err.contains("nothing changed") => {
            Said::NothingChanged
        }
        Some(3) if err.contains("outcome unknown") => Said::Unknown,
        code => panic!("{what}: exit {code:?}: {err}"),
    }
}

/// `get` as (mode, f_d, kpf).
fn get(prefix: &str) -> (String, f64, f64) {
    let text = ok(prefix, &["get"]);
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .map(|v| v.trim().trim_end_matches(" N").to_string())
            .unwrap_or_else(|| panic!("no {name} in {text}"))
    };
    (
        field("mode"),
        field("f_d").parse().unwrap(),
        field("kpf").parse().unwrap(),
    )
}

fn cycles(prefix: &str) -> u64 {
    status(prefix)
        .and_then(|s| s["cycles"].as_u64())
        .unwrap_or(0)
}

/// A lockstep plant and controller on a fresh prefix, with
/// `supervisor.autostart = false` (the controller waits in Idle), once
/// the loop runs.
fn lockstep_pair(dir: &std::path::Path, tag: &str) -> (String, Kid, Kid) {
    let cfg = config_with(dir, &[("supervisor.autostart", "false")]);
    let p = prefix(tag);
    let plant = Kid::spawn(
        Command::new(plant())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--lockstep"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let d = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--lockstep"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    wait_status(&p, "the lockstep loop running", |s| {
        s["cycles"].as_u64().unwrap_or(0) > 2_000
    })
    .expect("a lockstep loop waits for its plant: no stall latches a fault");
    (p, plant, d)
}

/// A multi-key `set` with one bad key changes nothing, and a refusal of
/// 1e308 keeps its reason in the 160-byte reply.
#[test]
fn a_multi_key_set_is_all_or_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (p, _plant, mut d) = lockstep_pair(dir.path(), "atomic");
    assert_eq!(get(&p), ("Idle".to_string(), 2.0, 0.2));
    // f_d = 3 is fine, K_pf = 5 fails the force-loop margin (the flexlink
    // law's sampled contact loop is stable up to between 2 and 4): neither
    // changes.
    let o = run(&p, &["set", "f_d=3", "kpf=5"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("refused") && err.contains("control.force.kpf = 5"),
        "{err}"
    );
    assert_eq!(
        get(&p),
        ("Idle".to_string(), 2.0, 0.2),
        "half a set applied"
    );
    // Both good: both change, at one cycle boundary.
    ok(&p, &["set", "f_d=3", "kpf=0.1"]);
    assert_eq!(get(&p), ("Idle".to_string(), 3.0, 0.1));
    let o = run(&p, &["set", "f_d=1e308"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("control.force.desired = 1e308: must be > 0.05 and < 60"),
        "{err}"
    );
    d.signal(libc::SIGTERM);
    assert!(d.wait(Duration::from_secs(60)).is_some(), "daemon stops");
}

/// The operator contract against a lockstep controller whose plant goes
/// silent (SIGSTOP): the loop reaches a cycle boundary only every 2 s
/// (its lockstep timeout), so requests with a 100 ms deadline expire.
/// Whatever the CLI said must be the truth once the plant is back: a
/// request it reported as "not applied, nothing changed" is never applied
/// later, in particular a timed-out `start` never begins motion.
#[test]
fn requests_that_timed_out_are_never_applied_later() {
    let dir = tempfile::tempdir().unwrap();
    let (p, plant, mut d) = lockstep_pair(dir.path(), "silent");
    assert_eq!(get(&p), ("Idle".to_string(), 2.0, 0.2));

    // The plant goes silent; the loop waits for its answer.
    plant.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(50));
    let start = said("start", &run_t(&p, &["start"], 100));
    let set = said("set f_d=7", &run_t(&p, &["set", "f_d=7"], 100));
    let stop = said("stop", &run_t(&p, &["stop"], 100));
    plant.signal(libc::SIGCONT);
    let outcomes = [start, set, stop];
    eprintln!("outcomes {outcomes:?}");
    assert!(
        outcomes.contains(&Said::NothingChanged),
        "no request expired while the plant was silent: {outcomes:?}"
    );
    // The plant is back and the loop runs on: anything still queued has
    // been decided by now.
    let resumed = cycles(&p);
    wait_status(&p, "the loop running again", |s| {
        s["cycles"].as_u64().unwrap_or(0) > resumed + 5_000
    })
    .expect("a lockstep loop waits for its plant: no stall latches a fault");
    let (mode, f_d, _) = get(&p);
    if set != Said::Unknown {
        assert_eq!(
            f_d == 7.0,
            set == Said::Applied,
            "set f_d=7 was reported {set:?}, yet f_d = {f_d}"
        );
    }
    if !outcomes.contains(&Said::Unknown) {
        let expected: &[&str] = match (start, stop) {
            (Said::NothingChanged, Said::NothingChanged) => &["Idle"],
            (Said::Applied, Said::NothingChanged) => &["Approach", "Contact", "Regulate"],
            _ => &["Stopped"],
        };
        assert!(
            expected.contains(&mode.as_str()),
            "start {start:?}, stop {stop:?}, yet mode {mode}"
        );
    }
    d.signal(libc::SIGTERM);
    assert!(d.wait(Duration::from_secs(60)).is_some(), "daemon stops");
}
