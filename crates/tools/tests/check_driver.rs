//! `flexlink check-driver` against real drivers: it passes against
//! flexlink-plant (lockstep and real time), the kit's fake-hardware example
//! and the Python example driver (twice in a row against the same driver,
//! and with the SIGTERM trial), and it fails on the right clauses against
//! deliberately broken drivers (the kit's `faulty_driver` fixture: one
//! clause broken each, the output readback's included, and flexlink-plant
//! with the wrong options); a correct driver without a readback is NOT
//! VERIFIED (exit 3), never a pass.
//!
//! The logic is judged in lockstep, where nothing depends on the machine.
//! Real-time runs are at 1 kHz with a 9 ms watchdog, and a shared 2-core
//! CI machine stalls processes for milliseconds: a loaded machine makes
//! flexlink-plant catch up late periods (its stamps show them), which the
//! checker rightly fails as `period.mean` for a user. So a real-time run
//! must pass every clause that is not about timing, and a failed timing
//! clause is accepted only when the stalls the run measured explain it
//! ([`judge_realtime`]: the driver's own stamps, the checker's own
//! polls); an unexplained one is repeated, as tests/e2e_realtime.rs does,
//! and three in a row fail. The checker's rules stay as users get them.
//! The timeouts below are watchdogs against hangs.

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

/// The readback levels every check sends (N·m, V): non-zero, so that the
/// readback clauses can tell a safe output from an applied one.
const LEVELS: [&str; 4] = ["--torque", "0.1", "--voltage", "1"];

struct Verdicts {
    code: i32,
    failed: BTreeSet<String>,
    passed: BTreeSet<String>,
    not_verified: BTreeSet<String>,
    json: serde_json::Value,
}

impl Verdicts {
    /// The `measured` text of clause `id`.
    fn measured(&self, id: &str) -> String {
        self.json["clauses"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["id"] == id)
            .and_then(|c| c["measured"].as_str())
            .unwrap_or_else(|| panic!("no clause {id}: {:#}", self.json))
            .to_string()
    }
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
        not_verified: ids("NOT VERIFIED"),
        json,
    }
}

/// How a real-time run's timing failures stand (module docs).
enum Judged {
    /// Every timing clause that failed is explained by a measured stall;
    /// the failed ids, and why.
    Explained(Vec<(String, String)>),
    /// A timing clause failed with no measured stall to explain it.
    Unexplained(String),
}

/// Judges a real-time run: every clause but the timing ones must pass
/// (panics otherwise), and each failed timing clause must be explained by
/// the stalls the run measured (`timing` in the JSON):
/// - `period.mean`: the driver's stamps show late periods, and its median
///   period (where the machine did not stall it) is within the rule's 2 %;
/// - `period.jitter`: the driver's stamps show it was late in at least 1 %
///   of its periods (the median deviation of the arrivals cannot exceed
///   half a period otherwise);
/// - `watchdog.trip`: the longest trip's lateness beyond the bound is no
///   longer than the longest stall measured (a stamp step of the driver,
///   or a gap between the checker's own polls). The checker allows each
///   trial the stalls it measured in it; this is the same allowance over
///   the whole run.
fn judge_realtime(v: &Verdicts, what: &str) -> Judged {
    let logic: Vec<&String> = v
        .failed
        .iter()
        .filter(|id| !TIMING.contains(&id.as_str()))
        .collect();
    assert!(logic.is_empty(), "{what}: failed {logic:?}: {:#}", v.json);
    let t = &v.json["timing"];
    let num = |k: &str| {
        t[k].as_u64()
            .unwrap_or_else(|| panic!("{what}: timing.{k} missing: {:#}", v.json))
    };
    let mut explained = Vec::new();
    for id in &v.failed {
        let period = num("period_ns") as f64;
        let why = match id.as_str() {
            "period.mean" => {
                let (late, median) = (num("late_periods"), num("median_step_ns") as f64);
                (late > 0 && (median - period).abs() <= 0.02 * period).then(|| {
                    format!(
                        "{late} late periods in the driver's stamps; median period {:.3} ms",
                        median * 1e-6
                    )
                })
            }
            "period.jitter" => {
                let (late, steps) = (num("late_periods"), num("steps"));
                (late * 100 >= steps).then(|| format!("late in {late} of {steps} periods"))
            }
            "watchdog.trip" => {
                let excess = num("trip_max_ns").saturating_sub(num("trip_limit_ns"));
                let stall = num("longest_gap_ns").max(num("checker_longest_stall_ns"));
                (excess <= stall).then(|| {
                    format!(
                        "{:.2} ms late, stalls up to {:.2} ms",
                        excess as f64 * 1e-6,
                        stall as f64 * 1e-6
                    )
                })
            }
            other => unreachable!("{other} is not a timing clause"),
        };
        match why {
            Some(w) => explained.push((id.clone(), w)),
            None => {
                return Judged::Unexplained(format!(
                    "{what}: {id} failed and no measured stall explains it: {:#}",
                    v.json
                ));
            }
        }
    }
    Judged::Explained(explained)
}

/// Runs `check` (a real-time check) until it passes or its timing failures
/// are explained by measured stalls, at most three times; returns the
/// verdicts and the clauses whose failure was explained.
fn realtime_passes(what: &str, check: impl Fn() -> Verdicts) -> (Verdicts, BTreeSet<String>) {
    let mut unexplained = Vec::new();
    for attempt in 0..3 {
        let v = check();
        match judge_realtime(&v, what) {
            Judged::Explained(e) => {
                for (id, why) in &e {
                    eprintln!("{what}, attempt {attempt}: {id} failed on a machine stall: {why}");
                }
                assert_eq!(v.code, if e.is_empty() { 0 } else { 1 }, "{:#}", v.json);
                return (v, e.into_iter().map(|(id, _)| id).collect());
            }
            Judged::Unexplained(why) => {
                eprintln!("attempt {attempt}: {why}");
                unexplained.push(why);
            }
        }
    }
    panic!("three real-time runs in a row failed on timing: {unexplained:#?}");
}

fn assert_passes(v: &Verdicts, what: &str) {
    assert_eq!(
        (v.code, &v.failed, &v.not_verified),
        (0, &BTreeSet::new(), &BTreeSet::new()),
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

/// A real-time check at 1 kHz with the CI watchdog; the trial count
/// follows.
const RT: [&str; 10] = [
    "--realtime",
    "--rate",
    "1000",
    "--watchdog-timeout",
    "0.009",
    "--torque",
    "0.1",
    "--voltage",
    "1",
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
            "0.1",
            "--voltage",
            "1",
            "--second-instance",
            &second,
        ],
    );
    assert_passes(&v, "flexlink-plant, lockstep");
    assert!(v.json["timing"].is_null(), "timing figures in lockstep");
    for id in [
        "type.measurement",
        "qos.measurement",
        "lockstep.answer",
        "lockstep.unasked",
        "enable.zero_is_safe",
        "single_instance.second",
        "readback.present",
        "readback.follows",
        "readback.enable_zero.torque",
        "readback.enable_zero.voltage",
        "lockstep.double_answer",
    ] {
        assert!(v.passed.contains(id), "{id} not checked: {:#}", v.json);
    }
    // The simulator has ground truth: it is named.
    assert!(
        v.measured("enable.zero_is_safe").contains("(ground truth)"),
        "{:#}",
        v.json
    );
    // Real time.
    let p = prefix("chk-plant-rt");
    let _plant = realtime_plant(&cfg, &p);
    wait_for_driver(&p, Duration::from_secs(60));
    let (v, explained) = realtime_passes("flexlink-plant, real time", || {
        check(&p, &[&RT[..], &["3"]].concat())
    });
    let t = &v.json["timing"];
    assert_eq!(t["period_ns"], 1_000_000, "{t}");
    assert!(t["steps"].as_u64().unwrap() > 100, "{t}");
    for id in [
        "watchdog.trip",
        "watchdog.count",
        "watchdog.recovery",
        "period.mean",
        "seq.gaps",
        "readback.watchdog.torque",
        "readback.watchdog.voltage",
    ] {
        assert!(
            v.passed.contains(id) || explained.contains(id),
            "{id} not checked: {:#}",
            v.json
        );
    }
}

/// Verdicts as the checker's JSON gives them, with `failed` failing and
/// these timing figures.
fn verdicts(failed: &[&str], timing: serde_json::Value) -> Verdicts {
    Verdicts {
        code: i32::from(!failed.is_empty()),
        failed: failed.iter().map(|s| s.to_string()).collect(),
        passed: BTreeSet::new(),
        not_verified: BTreeSet::new(),
        json: serde_json::json!({ "timing": timing }),
    }
}

#[test]
fn a_timing_failure_counts_as_the_machine_s_only_when_a_measured_stall_explains_it() {
    let timing = |late: u64, median: u64, trip: u64, stall: u64| {
        serde_json::json!({
            "period_ns": 1_000_000u64, "steps": 2_479u64, "late_periods": late,
            "longest_gap_ns": stall, "median_step_ns": median,
            "checker_longest_stall_ns": 0u64, "trip_median_ns": trip,
            "trip_max_ns": trip, "trip_limit_ns": 12_000_000u64,
        })
    };
    let explained =
        |v: &Verdicts| matches!(judge_realtime(v, "t"), Judged::Explained(e) if !e.is_empty());
    // The failure: 1.05 ms per sample by the stamps, because the
    // plant caught up 124 late periods; on time, its period is 1 ms.
    let stalled = verdicts(&["period.mean"], timing(124, 1_000_000, 0, 30_000_000));
    assert!(explained(&stalled));
    // A driver that keeps 1.05 ms every period is not the machine's fault.
    let slow = verdicts(&["period.mean"], timing(0, 1_050_000, 0, 1_050_000));
    assert!(matches!(judge_realtime(&slow, "t"), Judged::Unexplained(_)));
    let slow_and_stalled = verdicts(&["period.mean"], timing(124, 1_050_000, 0, 30_000_000));
    assert!(matches!(
        judge_realtime(&slow_and_stalled, "t"),
        Judged::Unexplained(_)
    ));
    // A late trip: explained by a stall at least as long as the lateness.
    let late_trip = verdicts(
        &["watchdog.trip"],
        timing(3, 1_000_000, 20_000_000, 9_000_000),
    );
    assert!(explained(&late_trip));
    let late_trip = verdicts(
        &["watchdog.trip"],
        timing(3, 1_000_000, 20_000_000, 2_000_000),
    );
    assert!(matches!(
        judge_realtime(&late_trip, "t"),
        Judged::Unexplained(_)
    ));
    // Jitter: only a driver stalled in at least 1 % of its periods.
    let jitter = verdicts(&["period.jitter"], timing(30, 1_000_000, 0, 5_000_000));
    assert!(explained(&jitter));
    let jitter = verdicts(&["period.jitter"], timing(2, 1_000_000, 0, 5_000_000));
    assert!(matches!(
        judge_realtime(&jitter, "t"),
        Judged::Unexplained(_)
    ));
}

#[test]
#[should_panic(expected = "failed [\"seq.increment\"]")]
fn a_logic_failure_in_real_time_is_never_the_machine_s() {
    let v = verdicts(
        &["seq.increment", "period.mean"],
        serde_json::json!({ "late_periods": 100u64 }),
    );
    let _ = judge_realtime(&v, "t");
}

#[test]
fn passes_against_the_fake_hardware_example_twice_and_on_sigterm() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let p = prefix("chk-fake");
    let mut driver = Kid::spawn(
        Command::new(driver_example("fake_hardware"))
            .args(["--prefix", &p, "--lockstep", "--rate", "1000"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    let ls = [&["--lockstep", "--rate", "1000"][..], &LEVELS].concat();
    let v = check(&p, &ls);
    assert_passes(&v, "fake_hardware example");
    assert!(v.passed.contains("lockstep.first"), "{:#}", v.json);
    // Without ground truth, none is named.
    assert!(
        !v.json.to_string().contains("ground truth)"),
        "{:#}",
        v.json
    );
    // The same driver again: it passes, and says why the first-sample
    // rule is not checked.
    let v = check(&p, &ls);
    assert_passes(&v, "fake_hardware example, second run");
    assert!(
        v.measured("lockstep.first").contains("already published"),
        "{:#}",
        v.json
    );
    // A third, ending with SIGTERM: a last, safe sample, and the driver
    // exits.
    let v = check(&p, &[&ls[..], &["--sigterm"]].concat());
    assert_passes(&v, "fake_hardware example, SIGTERM");
    assert!(v.passed.contains("readback.sigterm"), "{:#}", v.json);
    let status = driver.wait(Duration::from_secs(10));
    assert!(
        status.is_some_and(|s| s.success()),
        "the driver did not stop on SIGTERM: {status:?}"
    );
    // Real time, twice against the same driver (the second numbers its
    // commands on from the driver's last one).
    let p = prefix("chk-fake-rt");
    let _driver = Kid::spawn(
        Command::new(driver_example("fake_hardware"))
            .args(["--prefix", &p, "--realtime", "--rate", "1000"])
            .args(["--watchdog-timeout", "0.009"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    for run in ["first", "second"] {
        let (v, _) = realtime_passes(&format!("fake_hardware, real time, {run} run"), || {
            check(&p, &[&RT[..], &["2"]].concat())
        });
        for id in ["readback.watchdog.torque", "readback.watchdog.voltage"] {
            assert!(v.passed.contains(id), "{id}: {:#}", v.json);
        }
    }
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
            "0.1",
            "--voltage",
            "1",
            "--second-instance",
            &second,
        ],
    );
    assert_passes(&v, "Python driver, lockstep");
    assert!(v.passed.contains("single_instance.second"), "{:#}", v.json);
    let p = prefix("chk-py-rt");
    let _driver = python(&p, "--realtime");
    wait_for_driver(&p, Duration::from_secs(60));
    let (v, explained) = realtime_passes("Python driver, real time", || {
        check(&p, &[&RT[..], &["3"]].concat())
    });
    for id in ["watchdog.trip", "watchdog.count", "period.mean"] {
        assert!(
            v.passed.contains(id) || explained.contains(id),
            "{id} not checked: {:#}",
            v.json
        );
    }
}

/// Runs `faulty_driver --fault <fault>` and the checker; the clauses in
/// `expected` must fail, and nothing else but timing clauses and those in
/// `may` (a consequence of the fault that depends on a race) may.
fn broken(fault: &str, lockstep: bool, expected: &[&str], may: &[&str]) {
    let p = prefix(&format!("chk-{fault}"));
    let pacing = if lockstep { "--lockstep" } else { "--realtime" };
    let _driver = Kid::spawn(
        Command::new(driver_example("faulty_driver"))
            .args(["--prefix", &p, "--fault", fault, pacing, "--rate", "1000"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    let v = if lockstep {
        check(
            &p,
            &[&["--lockstep", "--rate", "1000"][..], &LEVELS].concat(),
        )
    } else {
        check(&p, &[&RT[..], &["3"]].concat())
    };
    assert_eq!(v.code, 1, "{fault}: exit code: {:#}", v.json);
    assert_failures(fault, &v, expected, may);
}

/// Starts `faulty_driver --fault <fault>` on a fresh prefix.
fn faulty(fault: &str, pacing: &str) -> (Kid, String) {
    let p = prefix(&format!("chk-{fault}"));
    let kid = Kid::spawn(
        Command::new(driver_example("faulty_driver"))
            .args(["--prefix", &p, "--fault", fault, pacing, "--rate", "1000"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    (kid, p)
}

fn assert_failures(what: &str, v: &Verdicts, expected: &[&str], may: &[&str]) {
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
        .filter(|id| {
            let id = id.as_str();
            !expected.contains(&id) && !TIMING.contains(&id) && !may.contains(&id)
        })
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
    broken("watchdog-50ms", false, &["watchdog.trip"], &[]);
    broken("repeat-seq", false, &["seq.increment"], &[]);
    broken("no-trip-count", false, &["watchdog.count"], &[]);
    // Its flags and its readback both show the outputs on.
    broken(
        "ignore-enable",
        true,
        &[
            "enable.zero_is_safe",
            "readback.enable_zero.torque",
            "readback.enable_zero.voltage",
        ],
        &[],
    );
    broken("extra-bit", true, &["status.defined"], &[]);
    // A free-running driver publishes while the checker is silent: that is
    // the clause it breaks whatever the timing. How its other samples read
    // depends on when they fall between the checker's commands: as answers
    // with wrong seq or stamps, or (each naming the last command) as double
    // answers; and it may or may not have published before the checker
    // attached (lockstep.first). Seen both ways on a loaded machine.
    broken(
        "free-run",
        true,
        &["lockstep.unasked"],
        &[
            "lockstep.first",
            "lockstep.double_answer",
            "lockstep.answer",
            "lockstep.stamp",
            "seq.increment",
        ],
    );
    broken(
        "wrong-type",
        true,
        &["type.measurement", "service.command"],
        &[],
    );
}

/// The acceptance table of issue 19: one clause broken each, judged from
/// what a driver can show on hardware (its readback, its numbering, its
/// answers), never from ground truth.
#[test]
fn fails_on_the_readback_and_link_clauses_against_broken_drivers() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Keeps its outputs on after the watchdog: its flags say safe, its
    // readback does not.
    broken(
        "keep-outputs",
        false,
        &["readback.watchdog.torque", "readback.watchdog.voltage"],
        &[],
    );
    // Zeroes the torque only: the voltage clauses fail, the torque's pass.
    let (d, p) = faulty("torque-only", "--realtime");
    let v = check(&p, &[&RT[..], &["3"]].concat());
    assert_eq!(v.code, 1, "{:#}", v.json);
    assert_failures(
        "torque-only",
        &v,
        &["readback.watchdog.voltage", "readback.enable_zero.voltage"],
        &[],
    );
    for id in ["readback.watchdog.torque", "readback.enable_zero.torque"] {
        assert!(v.passed.contains(id), "{id}: {:#}", v.json);
    }
    drop(d);
    // Skips a seq number in 1 % of its samples.
    broken("seq-gaps", false, &["seq.gaps"], &[]);
    // Answers every lockstep command twice: its own clause.
    broken("double-answer", true, &["lockstep.double_answer"], &[]);
    // A correct driver without a readback: NOT VERIFIED, exit 3, never a
    // pass, in the exact words.
    let (d, p) = faulty("no-readback", "--lockstep");
    let v = check(
        &p,
        &[&["--lockstep", "--rate", "1000"][..], &LEVELS].concat(),
    );
    assert_eq!(
        (v.code, &v.failed),
        (3, &BTreeSet::new()),
        "no readback: {:#}",
        v.json
    );
    assert_eq!(v.json["passed"], false);
    assert!(v.not_verified.contains("readback.present"), "{:#}", v.json);
    assert_eq!(
        v.measured("readback.present"),
        "outputs NOT verified: the driver reports no readback"
    );
    drop(d);
    // Zero commanded outputs (check-driver's defaults): the readback
    // clauses cannot tell safe from applied, NOT VERIFIED too.
    let (_d, p) = faulty("none", "--lockstep");
    let v = check(&p, &["--lockstep", "--rate", "1000"]);
    assert_eq!(v.code, 3, "{:#}", v.json);
    for id in [
        "readback.enable_zero.torque",
        "readback.enable_zero.voltage",
    ] {
        assert!(v.not_verified.contains(id), "{id}: {:#}", v.json);
    }
}

/// A 12 ms watchdog fails with check-driver's defaults (the bound is
/// < 10 ms and the maximum over the trials is judged). The checker allows
/// each trial the stalls it measured; a run whose every late trip a stall
/// excused is repeated, at most three times.
#[test]
fn a_12_ms_watchdog_fails_with_the_defaults() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (_d, p) = faulty("watchdog-12ms", "--realtime");
    let mut runs = Vec::new();
    for _ in 0..3 {
        let v = check(&p, &["--realtime", "--rate", "1000"]);
        if v.failed.contains("watchdog.trip") {
            assert_eq!(v.code, 1, "{:#}", v.json);
            assert!(
                v.measured("watchdog.trip")
                    .contains("late beyond the measured stalls"),
                "{:#}",
                v.json
            );
            return;
        }
        runs.push(v.json);
    }
    panic!("a 12 ms watchdog passed three times: {runs:#?}");
}

/// The second-instance trial ends the process group it started: a command
/// that leaves a process in the background leaves nothing running.
#[test]
fn the_second_instance_trial_leaves_nothing_running() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let p = prefix("chk-second");
    let _driver = Kid::spawn(
        Command::new(driver_example("fake_hardware"))
            .args(["--prefix", &p, "--lockstep", "--rate", "1000"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    // A "second copy" that refuses but leaves a child behind.
    let marker = format!("{}.137", 300 + std::process::id() % 600);
    let second = format!("sleep {marker} & echo refused >&2; exit 1");
    let v = check(
        &p,
        &[
            &["--lockstep", "--rate", "1000", "--second-instance", &second][..],
            &LEVELS,
        ]
        .concat(),
    );
    assert!(v.passed.contains("single_instance.second"), "{:#}", v.json);
    let cmdline = format!("sleep\0{marker}\0");
    let left: Vec<i32> = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| c == cmdline.as_bytes())
        })
        .collect();
    for &pid in &left {
        // SAFETY: kill(2) on the leftover this test itself started.
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
    assert!(left.is_empty(), "left running: {left:?}");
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
    assert_failures("--channels 3", &v, &["channels"], &[]);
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
    assert_failures("another domain", &v, &["service.measurement"], &[]);
    let measured = v.json["clauses"][0]["measured"].as_str().unwrap();
    assert!(measured.contains("same iceoryx2 config"), "{measured}");
    // With the same config, it is found.
    let v = check(
        &p,
        &[
            &[
                "--lockstep",
                "--rate",
                "1000",
                "--iceoryx-config",
                other.to_str().unwrap(),
            ][..],
            &LEVELS,
        ]
        .concat(),
    );
    assert_passes(&v, "the driver's own domain");
}
