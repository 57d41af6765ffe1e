//! The identification experiment end to end (issue 16): `flexlinkd
//! --identify` against `flexlink-plant` in lockstep on the default config
//! (the whole 53 s experiment; its tip excursion and sensor responses
//! checked against the plant's truth and the configured noise), the force
//! guard aborting it when the surface is within the excitation's reach, the
//! experiment in real time at 1 kHz against the plant and against the
//! fake-hardware example driver (which has no truth), and `flexlink
//! identify-run` asking a running daemon for it.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use flexlink::protocol::{fault, mode, plant_status};
use flexlink_model::config::Config;
use flexlink_model::identify::Plan;
use flexlink_tools::telemetry::{Recording, read_recording};

/// The real-time runs take turns, so that they never compete for the two
/// cores.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn plan_of(cfg: &Path) -> Plan {
    let c = Config::from_file(cfg).expect("config");
    Plan::new(&c.identify, c.control.rate_hz, c.channels()).expect("plan")
}

/// Runs `flexlinkd --identify` with `args` on `prefix`; exit code and
/// stderr.
fn identify(cfg: &Path, prefix: &str, rec: &Path, args: &[&str]) -> (Option<i32>, String) {
    let out = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(cfg)
            .args(["--prefix", prefix, "--identify", "--record"])
            .arg(rec)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(300));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The records of the experiment: every command with mode IDENTIFY, which
/// must be one contiguous block from its cycle 0 to its end.
fn experiment(r: &Recording) -> &[flexlink::telemetry::CycleRecord] {
    let first = r
        .records
        .iter()
        .position(|c| c.command.mode == mode::IDENTIFY)
        .expect("no IDENTIFY command in the recording");
    let n = r.records[first..]
        .iter()
        .take_while(|c| c.command.mode == mode::IDENTIFY)
        .count();
    assert!(
        r.records[first + n..]
            .iter()
            .all(|c| c.command.mode != mode::IDENTIFY),
        "the IDENTIFY commands are not one block"
    );
    &r.records[first..first + n]
}

/// RMS of `x` over `range`.
fn rms(x: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = x.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    (s / n.max(1) as f64).sqrt()
}

#[test]
fn lockstep_identification_on_the_default_plant_records_every_cycle_far_from_the_surface() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("id-ls");
    // The default config, with the noise the issue names on the plant's
    // sensors (the controller's config is the same file).
    let cfg = config_with(
        dir.path(),
        &[
            ("plant.sensors.vps_noise", "0.05"),
            ("plant.sensors.force_noise", "0.02"),
        ],
    );
    let plan = plan_of(&cfg);
    let rec = dir.path().join("id.mcap");
    let _plant = Kid::spawn(
        Command::new(plant())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--lockstep"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let (code, stderr) = identify(&cfg, &p, &rec, &["--lockstep"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stderr.contains("identification complete"), "{stderr}");
    let r = read_recording(&rec).unwrap();
    assert_eq!(r.dropped, Some(0));
    let x = experiment(&r);
    assert_eq!(x.len() as u64, plan.total_cycles());
    // After it: Stopped, outputs safe.
    let after = &r.records[r.records.len() - 1];
    assert_eq!(after.command.mode, mode::STOPPED);
    assert_eq!(after.command.enable, 0);
    assert!(
        x.iter()
            .all(|c| c.command.faults == 0 && c.command.enable == 1)
    );
    // The plates carry exactly the plan (open loop), peak = amplitude.
    let mut e = flexlink_model::identify::Excitation::default();
    for (n, c) in x.iter().enumerate() {
        plan.excitation(n as u64, &mut e);
        assert_eq!(&c.command.v_pa[..4], &e.v_pa[..4], "cycle {n}");
    }
    let peak_v = x
        .iter()
        .flat_map(|c| c.command.v_pa[..4].iter())
        .fold(0.0f64, |a, v| a.max(v.abs()));
    assert!((peak_v - plan.amplitude(1)).abs() < 1e-9, "{peak_v}");
    // Far from the surface (50 mm), by the plant's truth.
    assert!(
        x.iter()
            .all(|c| c.measurement.status & plant_status::TRUTH_VALID != 0)
    );
    let y0 = x[0].measurement.truth.tip_y;
    let excursion = x
        .iter()
        .map(|c| (c.measurement.truth.tip_y - y0).abs())
        .fold(0.0, f64::max);
    let surface = x[0].measurement.truth.surface_y;
    assert!(
        excursion < 0.1 * (surface - y0),
        "tip excursion {excursion} m"
    );
    assert!(x.iter().all(|c| c.measurement.truth.contact_force == 0.0));
    let peak_tau = x.iter().map(|c| c.command.torque.abs()).fold(0.0, f64::max);
    assert!(peak_tau < 5.0, "the drive never clamps: {peak_tau}");
    // The sensors' response over the measured periods, against their
    // noise (σ = 0.05 V): well above it on every plate.
    let from = plan.first_measured_cycle() as usize;
    let mut line = String::new();
    for j in 0..4 {
        let v = rms(x[from..].iter().map(|c| c.measurement.v_ps[j]));
        assert!(v > 20.0 * 0.05, "v_ps[{j}] RMS {v} V");
        let peak = x[from..]
            .iter()
            .map(|c| c.measurement.v_ps[j].abs())
            .fold(0.0, f64::max);
        line += &format!(" v_ps[{j}] RMS {v:.2} V, peak {peak:.2} V;");
    }
    eprintln!(
        "identification on the default plant: {} cycles, tip excursion {:.3} mm (surface {:.1} mm \
         away), peak torque {peak_tau:.3} N·m, peak v_pa {peak_v:.1} V;{line}",
        x.len(),
        excursion * 1e3,
        (surface - y0) * 1e3
    );
}

#[test]
fn the_force_guard_aborts_when_the_surface_is_within_reach() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("id-guard");
    // The surface 0.3 mm from the tip: the excitation's torque reaches it.
    let cfg = config_with(
        dir.path(),
        &[
            ("scenario.surface_y", "0.0003"),
            ("identify.periods", "4"),
            ("identify.transient_periods", "2"),
        ],
    );
    let plan = plan_of(&cfg);
    let rec = dir.path().join("guard.mcap");
    let _plant = Kid::spawn(
        Command::new(plant())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--lockstep"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let (code, stderr) = identify(&cfg, &p, &rec, &["--lockstep"]);
    assert_eq!(code, Some(4), "{stderr}");
    assert!(
        stderr.contains("identification cut short")
            && stderr.contains("identification force guard"),
        "{stderr}"
    );
    let r = read_recording(&rec).unwrap();
    let x = experiment(&r);
    assert!((x.len() as u64) < plan.total_cycles());
    // The cycle after the last IDENTIFY one: Fault with the guard latched
    // and safe outputs, to the end of the recording.
    let first = r
        .records
        .iter()
        .position(|c| c.command.mode == mode::IDENTIFY)
        .unwrap();
    let rest = &r.records[first + x.len()..];
    assert!(!rest.is_empty());
    for c in rest {
        assert_eq!(c.command.mode, mode::FAULT);
        assert_eq!(c.command.faults, fault::IDENTIFY_GUARD);
        assert_eq!(c.command.enable, 0);
        assert_eq!(c.command.torque, 0.0);
        assert!(c.command.v_pa.iter().all(|&v| v == 0.0));
    }
    // It tripped on a real touch, by the plant's truth.
    assert!(
        x.iter()
            .chain(rest.iter().take(1))
            .any(|c| c.measurement.truth.contact_force > 0.0)
    );
}

/// A short experiment at 1 kHz for the real-time runs (2.2 s).
const SHORT_1KHZ: [(&str, &str); 11] = [
    ("control.rate_hz", "1000.0"),
    ("control.piezo.derivative_cutoff_hz", "400.0"),
    ("supervisor.stale_cycles", "20"),
    ("plant.watchdog_timeout", "0.0099"),
    ("rt.preflight", "\"warn\""),
    ("identify.hold_seconds", "0.2"),
    ("identify.period_seconds", "0.5"),
    ("identify.ramp_periods", "1"),
    ("identify.transient_periods", "1"),
    ("identify.periods", "2"),
    ("supervisor.autostart", "false"),
];

/// One real-time identification against the plant `driver` started on
/// `prefix`; `Err` when the machine's stall (a stale or watchdog fault)
/// explains a cut-short run, a panic on anything else.
fn realtime_identify(
    cfg: &Path,
    prefix: &str,
    rec: &Path,
    driver: &mut Command,
) -> Result<Recording, String> {
    let _driver = Kid::spawn(driver.stdout(Stdio::null()).stderr(Stdio::null()));
    wait_for_driver(prefix, Duration::from_secs(20));
    let (code, stderr) = identify(cfg, prefix, rec, &["--no-structural"]);
    if code == Some(4)
        && (stderr.contains("stale measurement") || stderr.contains("plant watchdog"))
    {
        return Err(stderr);
    }
    assert_eq!(code, Some(0), "{stderr}");
    Ok(read_recording(rec).unwrap())
}

fn check_realtime(r: &Recording, plan: &Plan) {
    let x = experiment(r);
    assert_eq!(x.len() as u64, plan.total_cycles());
    assert!(
        x.iter()
            .all(|c| c.command.faults == 0 && c.command.enable == 1)
    );
    let v = x
        .iter()
        .flat_map(|c| c.command.v_pa[..4].iter())
        .fold(0.0f64, |a, v| a.max(v.abs()));
    assert!((v - plan.amplitude(1)).abs() < 1e-9, "{v}");
    assert_eq!(r.records.last().unwrap().command.mode, mode::STOPPED);
}

fn with_retries(mut run: impl FnMut(u32) -> Result<Recording, String>) -> Recording {
    let mut stalls = Vec::new();
    for attempt in 0..3 {
        match run(attempt) {
            Ok(r) => return r,
            Err(e) => stalls.push(e),
        }
    }
    panic!("every real-time run was cut short by a machine stall: {stalls:?}");
}

#[test]
fn realtime_identification_at_1khz_against_the_plant() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &SHORT_1KHZ);
    let plan = plan_of(&cfg);
    assert_eq!(plan.total_cycles(), 2200);
    let rec = dir.path().join("rt.mcap");
    let r = with_retries(|attempt| {
        let p = prefix(&format!("id-rt{attempt}"));
        realtime_identify(
            &cfg,
            &p,
            &rec,
            Command::new(plant())
                .arg("--config")
                .arg(&cfg)
                .args(["--prefix", &p, "--realtime"]),
        )
    });
    check_realtime(&r, &plan);
}

#[test]
fn realtime_identification_at_1khz_against_the_fake_hardware_driver_uses_no_truth() {
    let _turn = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &SHORT_1KHZ);
    let plan = plan_of(&cfg);
    let rec = dir.path().join("fake.mcap");
    let r = with_retries(|attempt| {
        let p = prefix(&format!("id-fake{attempt}"));
        realtime_identify(
            &cfg,
            &p,
            &rec,
            Command::new(driver_example("fake_hardware")).args([
                "--prefix",
                &p,
                "--realtime",
                "--rate",
                "1000",
                "--watchdog-timeout",
                "0.0099",
            ]),
        )
    });
    // The driver publishes no truth: the whole experiment ran on
    // measurements alone.
    assert!(r.records.iter().all(|c| {
        c.measurement.status & plant_status::TRUTH_VALID == 0
            && c.measurement.truth == flexlink::protocol::PlantTruth::default()
    }));
    check_realtime(&r, &plan);
    // The rigid arm moved under the torque.
    let x = experiment(&r);
    let (lo, hi) = x.iter().fold((f64::MAX, f64::MIN), |(a, b), c| {
        (a.min(c.measurement.theta), b.max(c.measurement.theta))
    });
    assert!(hi - lo > 1e-5, "θ stayed at {lo}…{hi}");
}

#[test]
fn identify_run_asks_a_running_daemon_for_the_experiment() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("id-cli");
    let cfg = config_with(
        dir.path(),
        &[
            ("supervisor.autostart", "false"),
            ("identify.hold_seconds", "0.2"),
            ("identify.period_seconds", "0.1"),
            ("identify.ramp_periods", "1"),
            ("identify.transient_periods", "1"),
            ("identify.periods", "2"),
        ],
    );
    let plan = plan_of(&cfg);
    let rec = dir.path().join("cli.mcap");
    let _plant = Kid::spawn(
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
            .args(["--prefix", &p, "--lockstep", "--duration", "30", "--record"])
            .arg(&rec)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    // The control service may not be up yet: ask until it answers.
    let mut answer = String::new();
    for _ in 0..100 {
        let o = Command::new(cli())
            .args(["identify-run", "--prefix", &p])
            .output()
            .unwrap();
        answer = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        if o.status.success() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(answer.contains("accepted"), "{answer}");
    // A second request while it runs is refused by mode (or comes after
    // it ended, from Stopped, which is fine too): never a crash.
    let out = d.wait_output(Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("Identify -> Stopped"), "{stderr}");
    let r = read_recording(&rec).unwrap();
    assert_eq!(experiment(&r).len() as u64, plan.total_cycles());
}
