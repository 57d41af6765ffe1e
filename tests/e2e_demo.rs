//! The demo end to end: two real processes over iceoryx2, lockstep, the
//! paper's scenario for the three cases (no structural control, the
//! paper's laws, the flexlink profile), and the acceptance of the contact
//! transition on the worst member of a surface ensemble and on the plants
//! the gains were not tuned on.

mod common;

use common::*;

fn get(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{} missing or null in {v}", path.join(".")))
}

/// The contact-transition bounds of the flexlink profile on one run (or a
/// worst-of-ensemble summary): impacts, settle time, no bounce harder than
/// the arrival.
fn assert_transition(m: &serde_json::Value, max_impacts: f64, settle_by: f64, what: &str) {
    let impacts = get(m, &["impacts"]);
    assert!(impacts <= max_impacts, "{what}: {impacts} impacts: {m}");
    let settle = m["settle_s"]
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: never settles: {m}"));
    assert!(settle <= settle_by, "{what}: settles at {settle} s: {m}");
    if let (Some(first), Some(later)) = (
        m["first_impact_peak_n"].as_f64(),
        m["later_impact_peak_n"].as_f64(),
    ) {
        assert!(
            later <= first,
            "{what}: a bounce of {later} N after {first} N: {m}"
        );
    }
}

#[test]
fn default_demo_compares_three_cases_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let (a, _) = demo_json(&dir.path().join("a"), None, &["--no-report"]);
    for run in ["without", "paper", "flexlink"] {
        for key in [
            "impacts",
            "contact_losses",
            "peak_force_n",
            "first_impact_peak_n",
            "later_impact_peak_n",
            "first_contact_s",
            "peak_voltage_v",
            "saturated_s",
        ] {
            assert!(a[run].get(key).is_some(), "{run}.{key} missing: {a}");
        }
        assert!(
            a[run].get("settle_s").is_some(),
            "settle_s must be present (null if never)"
        );
        // An ideal sensor: the plant's count is shown, and the measured
        // force counts the same.
        assert_eq!(a[run]["impacts_counted_by"], "plant", "{run}: {a}");
        assert_eq!(a[run]["impacts"], a[run]["measured_impacts"], "{run}: {a}");
        let first = get(&a, &[run, "first_contact_s"]);
        assert!(
            (0.5..0.7).contains(&first),
            "{run}: first contact at {first} s, expected about 0.6 s"
        );
    }
    // The paper's baseline as published: today's numbers (33 impacts,
    // 24.867 N since α uses the strain-constrained permittivity; 32 and
    // 24.891 N before; within 1 impact and 1 %).
    let (impacts, peak) = (
        get(&a, &["paper", "impacts"]),
        get(&a, &["paper", "peak_force_n"]),
    );
    assert!((impacts - 33.0).abs() <= 1.0, "paper: {impacts} impacts");
    assert!(
        (peak - 24.867).abs() <= 0.01 * 24.867,
        "paper: peak {peak} N"
    );
    // The paper's claim on the default 8-mode plant: fewer impacts with its
    // piezo loop than without.
    assert!(impacts < get(&a, &["without", "impacts"]), "{a}");
    assert_eq!(
        get(&a, &["without", "peak_voltage_v"]),
        0.0,
        "no piezo voltage without structural control"
    );
    // The flexlink profile does the job.
    assert_transition(&a["flexlink"], 8.0, 1.5, "flexlink");
    // Lockstep is deterministic: a second run gives bit-identical metrics.
    let (b, _) = demo_json(&dir.path().join("b"), None, &["--no-report"]);
    assert_eq!(a.to_string(), b.to_string());
}

#[test]
fn flexlink_meets_the_acceptance_on_the_worst_ensemble_member() {
    let dir = tempfile::tempdir().unwrap();
    let (v, _) = demo_json(
        dir.path(),
        None,
        &["--no-report", "--ensemble", "5", "--case", "flexlink"],
    );
    assert_eq!(get(&v, &["ensemble", "members"]), 5.0);
    let offsets = v["ensemble"]["surface_offsets_m"].as_array().unwrap();
    assert_eq!(offsets.len(), 5);
    assert!((offsets[0].as_f64().unwrap() + 0.4e-3).abs() < 1e-12);
    let e = &v["flexlink"];
    assert_eq!(e["runs"].as_array().unwrap().len(), 5);
    assert_transition(&e["worst"], 8.0, 1.5, "worst member");
    for (i, m) in e["runs"].as_array().unwrap().iter().enumerate() {
        assert_transition(m, 8.0, 1.5, &format!("member {i}"));
    }
    if let Some(r) = e["worst_later_over_first"].as_f64() {
        assert!(r <= 1.0, "a bounce harder than the arrival: {r}");
    }
    let sat = get(e, &["worst_saturated_fraction"]);
    assert!(
        sat <= 0.10,
        "amplifiers saturated {:.1} % of the run",
        100.0 * sat
    );
}

#[test]
fn flexlink_holds_on_plants_it_was_not_run_on() {
    // The same shipped gains on more modes, the exact sensor and a full
    // period of output delay: at most 10 impacts, settled by 2 s.
    let dir = tempfile::tempdir().unwrap();
    for (i, edit) in [
        ("plant.modes", "12"),
        ("plant.modes", "16"),
        ("plant.exact_sensor", "true"),
        ("plant.output_delay", "1.0e-4"),
    ]
    .iter()
    .enumerate()
    {
        let d = dir.path().join(format!("c{i}"));
        std::fs::create_dir_all(&d).unwrap();
        let cfg = config_with(&d, &[*edit]);
        let (v, _) = demo_json(
            &d.join("out"),
            Some(&cfg),
            &["--no-report", "--case", "flexlink"],
        );
        assert_transition(
            &v["flexlink"],
            10.0,
            2.0,
            &format!("{} = {}", edit.0, edit.1),
        );
    }
}

#[test]
fn paper_design_on_its_own_four_mode_assumption_helps() {
    // The paper's own assumption: a 4-mode plant, and gains designed for it
    // with the paper's Table 3 targets (feasible there, see config docs).
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(
        dir.path(),
        &[
            ("plant.modes", "4"),
            ("design.zeta_desired", "[0.30, 0.10, 0.10, 0.10]"),
        ],
    );
    let design = std::process::Command::new(cli())
        .args(["design", "--profile", "paper", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.path().join("gains.toml"))
        .output()
        .unwrap();
    assert!(
        design.status.success(),
        "{}",
        String::from_utf8_lossy(&design.stdout)
    );
    let (v, _) = demo_json(
        &dir.path().join("out"),
        Some(&cfg),
        &["--no-report", "--case", "without", "--case", "paper"],
    );
    let (with, without) = (
        get(&v, &["paper", "impacts"]),
        get(&v, &["without", "impacts"]),
    );
    assert!(
        with >= 1.0 && 3.0 * with <= without,
        "impacts without {without}, paper {with}: {v}"
    );
}

/// `flexlink demo`'s exit code when a case was refused (the others ran).
const EXIT_REFUSED: i32 = 4;

#[test]
fn a_refused_case_is_shown_with_its_reason_and_the_others_run() {
    // On 12 plant modes flexlinkd refuses the paper's gains at start-up
    // (unstable on the configured plant); the demo runs the other cases.
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &[("plant.modes", "12")]);
    let (v, stderr, code) = demo_json_exit(&dir.path().join("a"), Some(&cfg), &["--no-report"]);
    assert_eq!(code, Some(EXIT_REFUSED), "{stderr}");
    let why = v["paper"]["refused"]
        .as_str()
        .unwrap_or_else(|| panic!("paper not refused: {v}"));
    assert!(
        why.contains("unstable on the configured plant") && why.contains("12 modes"),
        "{why}"
    );
    assert_eq!(v["paper"].as_object().unwrap().len(), 1, "{v}");
    for case in ["without", "flexlink"] {
        assert!(v[case].get("refused").is_none(), "{case}: {v}");
        assert!(get(&v, &[case, "impacts"]) >= 1.0, "{case}: {v}");
    }
    assert_transition(&v["flexlink"], 10.0, 2.0, "flexlink on 12 modes");
    assert!(stderr.contains("1 of 3 cases refused"), "{stderr}");
    // The ensemble summary and the table do the same.
    let out = std::process::Command::new(cli())
        .args(["demo", "--no-build", "--ensemble", "2", "--config"])
        .arg(&cfg)
        .args(["--case", "paper", "--case", "flexlink", "--out"])
        .arg(dir.path().join("b"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(EXIT_REFUSED),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let members = stdout
        .lines()
        .find(|l| l.starts_with("| members"))
        .unwrap_or_else(|| panic!("no ensemble table: {stdout}"));
    assert!(
        members.contains("refused") && members.contains(" 2 |"),
        "{members}"
    );
    assert!(
        stdout.contains("refused: paper (Eq. 9 + Eq. 10): control.profile = \"paper\""),
        "{stdout}"
    );
    // The report of the cases that ran says which were refused.
    let report = std::fs::read_to_string(dir.path().join("b/report.md")).unwrap();
    assert!(report.contains("## Refused cases"), "{report}");
}

#[test]
fn the_plant_config_runs_the_simulator_on_another_plant() {
    // The controller on the default config; the plant's surface 2 mm
    // further away (the controller does not know the surface): every
    // member of every case touches later, and nothing else is told.
    let dir = tempfile::tempdir().unwrap();
    let c = dir.path().join("c");
    let p = dir.path().join("p");
    std::fs::create_dir_all(&c).unwrap();
    std::fs::create_dir_all(&p).unwrap();
    let cfg = config_with(&c, &[]);
    let plant = config_with(&p, &[("scenario.surface_y", "0.052")]);
    let args = [
        "--no-report",
        "--ensemble",
        "3",
        "--case",
        "without",
        "--case",
        "flexlink",
    ];
    let (nominal, _) = demo_json(&dir.path().join("n"), Some(&cfg), &args);
    let plant_arg = plant.to_str().unwrap();
    let (moved, _) = demo_json(
        &dir.path().join("m"),
        Some(&cfg),
        &[&args[..], &["--plant-config", plant_arg]].concat(),
    );
    assert_eq!(moved["plant_config"], plant_arg);
    assert!((get(&moved, &["ensemble", "surface_y_m"]) - 0.052).abs() < 1e-12);
    for case in ["without", "flexlink"] {
        let (n, m) = (&nominal[case]["runs"], &moved[case]["runs"]);
        for i in 0..3 {
            let (tn, tm) = (
                get(&n[i], &["first_contact_s"]),
                get(&m[i], &["first_contact_s"]),
            );
            // 2 mm at the approach's 0.1 m/s is 20 ms.
            assert!(
                tm - tn > 0.01,
                "{case} member {i}: first contact {tm} s on the moved plant, {tn} s nominal"
            );
        }
    }
    assert_transition(
        &moved["flexlink"]["worst"],
        10.0,
        2.0,
        "flexlink, moved surface",
    );
    // A plant wired differently is refused up front, naming the key.
    let bad = config_with(&p, &[("control.rate_hz", "5000.0")]);
    let out = std::process::Command::new(cli())
        .args(["demo", "--no-build", "--no-report", "--plant-config"])
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("control.rate_hz = 5000"), "{stderr}");
}

#[test]
fn impacts_are_the_plant_s_count_and_the_measured_count_is_beside_it() {
    // With the force sensor's noise (σ = 0.02 N, a load cell's), the
    // measured force crosses the 0.05 N threshold hundreds of times; the
    // demo shows the plant's own count and says so, and its count of the
    // measured force uses a threshold tied to the noise it measured.
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &[("plant.sensors.force_noise", "0.02")]);
    let (v, _) = demo_json(
        &dir.path().join("out"),
        Some(&cfg),
        &["--no-report", "--case", "flexlink"],
    );
    let m = &v["flexlink"];
    assert_eq!(m["impacts_counted_by"], "plant", "{m}");
    assert_eq!(m["impacts"], m["truth_impacts"], "{m}");
    let sigma = get(m, &["force_noise_n"]);
    assert!((sigma - 0.02).abs() < 0.002, "σ̂ {sigma}: {m}");
    let measured = get(m, &["measured_impacts"]);
    assert!(
        measured <= get(m, &["impacts"]) + 2.0,
        "the measured force's count is not fooled by the noise: {m}"
    );
    // The recording exports as CSV without naming the format.
    let csv = dir.path().join("out.csv");
    let out = std::process::Command::new(cli())
        .arg("export")
        .arg(dir.path().join("out/flexlink.mcap"))
        .arg("-o")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.contains("contact_onsets"), "{header}");
    assert!(lines.count() > 1000, "the rows of a 3 s run");
}
