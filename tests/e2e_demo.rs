//! The demo end to end: two real processes over iceoryx2, lockstep, the
//! paper's scenario without and with structural control.

mod common;

use common::*;

fn get(v: &serde_json::Value, run: &str, key: &str) -> f64 {
    v[run][key]
        .as_f64()
        .unwrap_or_else(|| panic!("{run}.{key} missing in {v}"))
}

#[test]
fn default_demo_shows_the_structural_improvement_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let (a, _) = demo_json(&dir.path().join("a"), None, &["--no-report"]);
    for run in ["without", "with"] {
        for key in [
            "impacts",
            "contact_losses",
            "peak_force_n",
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
        let first = get(&a, run, "first_contact_s");
        assert!(
            (0.5..0.7).contains(&first),
            "{run}: first contact at {first} s, expected about 0.6 s"
        );
    }
    // The paper's claim on the default 8-mode plant: fewer impacts and a
    // lower peak force with the piezo loop.
    assert!(
        get(&a, "with", "impacts") < get(&a, "without", "impacts"),
        "{a}"
    );
    assert!(
        get(&a, "with", "peak_force_n") < get(&a, "without", "peak_force_n"),
        "{a}"
    );
    assert_eq!(
        get(&a, "without", "peak_voltage_v"),
        0.0,
        "no piezo voltage without structural control"
    );
    // Lockstep is deterministic: a second run gives bit-identical metrics.
    let (b, _) = demo_json(&dir.path().join("b"), None, &["--no-report"]);
    assert_eq!(a.to_string(), b.to_string());

    // The paper's own assumption: a 4-mode plant, and gains designed for it
    // with the paper's Table 3 targets (feasible there, see config docs).
    // One test, so that the demos never compete for the two cores.
    let cfg = config_with(
        dir.path(),
        &[
            ("plant.modes", "4"),
            ("design.zeta_desired", "[0.30, 0.10, 0.10, 0.10]"),
        ],
    );
    let design = std::process::Command::new(cli())
        .args(["design", "--config"])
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
    let (v, _) = demo_json(&dir.path().join("out"), Some(&cfg), &["--no-report"]);
    let (with, without) = (get(&v, "with", "impacts"), get(&v, "without", "impacts"));
    assert!(
        with >= 1.0 && 3.0 * with <= without,
        "impacts without {without}, with {with}: {v}"
    );
}
