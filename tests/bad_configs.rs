//! Malformed configurations: `flexlinkd --config FILE` exits with code 2
//! and a message naming the offending key; `Config::from_toml` never panics
//! on random input.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use proptest::prelude::*;

/// One edit of the default config table.
enum Edit {
    /// Replace (or add) `path` with the TOML value text.
    Set(&'static str, &'static str),
    /// Remove `path`.
    Remove(&'static str),
}

fn table_at<'a>(t: &'a mut toml::Table, parts: &[&str]) -> &'a mut toml::Table {
    let mut cur = t;
    for p in parts {
        cur = cur
            .get_mut(*p)
            .and_then(|v| v.as_table_mut())
            .expect("table");
    }
    cur
}

/// Writes the default config with `edits` applied (and the default gains,
/// or `gains` if given) into `dir`.
fn write_config(dir: &Path, edits: &[Edit], gains: Option<&str>) -> PathBuf {
    let mut t: toml::Table = flexlink_model::config::DEFAULT_TOML.parse().unwrap();
    for e in edits {
        let (path, value) = match e {
            Edit::Set(p, v) => (*p, Some(*v)),
            Edit::Remove(p) => (*p, None),
        };
        let parts: Vec<&str> = path.split('.').collect();
        let (last, parents) = parts.split_last().unwrap();
        let tab = table_at(&mut t, parents);
        match value {
            Some(v) => {
                let v = format!("x = {v}").parse::<toml::Table>().unwrap()["x"].clone();
                tab.insert((*last).into(), v);
            }
            None => {
                assert!(tab.remove(*last).is_some(), "{path} not in the default");
            }
        }
    }
    let p = dir.join("config.toml");
    std::fs::write(&p, toml::to_string(&t).unwrap()).unwrap();
    std::fs::write(
        dir.join("gains.toml"),
        gains.unwrap_or(flexlink_model::config::DEFAULT_GAINS_TOML),
    )
    .unwrap();
    std::fs::write(
        dir.join("gains-flexlink.toml"),
        flexlink_model::config::DEFAULT_FLEXLINK_GAINS_TOML,
    )
    .unwrap();
    p
}

/// Gains whose G2 has a negative eigenvalue (not positive semi-definite).
const NOT_PSD_GAINS: &str = r#"
source = "hand-written, not positive semi-definite"
g1 = [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
g2 = [[-1.0e-3, 0.0, 0.0, 0.0], [0.0, 1.0e-3, 0.0, 0.0], [0.0, 0.0, 1.0e-3, 0.0], [0.0, 0.0, 0.0, 1.0e-3]]
"#;

#[test]
fn each_malformed_config_exits_2_naming_the_key() {
    use Edit::*;
    let cases: Vec<(&str, Vec<Edit>, Option<&str>, &str)> = vec![
        (
            "wrong type (string for a float)",
            vec![Set("beam.length", "\"half a metre\"")],
            None,
            "length",
        ),
        (
            "wrong type (float for a bool)",
            vec![Set("control.piezo.enabled", "1.0")],
            None,
            "enabled",
        ),
        (
            "wrong type (table for a float)",
            vec![Set("hub.inertia", "{ a = 1 }")],
            None,
            "inertia",
        ),
        (
            "missing key",
            vec![Remove("beam.flexural_rigidity")],
            None,
            "flexural_rigidity",
        ),
        (
            "missing key (supervisor)",
            vec![Remove("supervisor.stale_cycles")],
            None,
            "stale_cycles",
        ),
        (
            "unknown key",
            vec![Set("beam.colour", "\"red\"")],
            None,
            "colour",
        ),
        (
            "unknown table",
            vec![Set("gearbox", "{ ratio = 3.0 }")],
            None,
            "gearbox",
        ),
        (
            "negative length",
            vec![Set("beam.length", "-0.5")],
            None,
            "beam.length",
        ),
        (
            "negative plate thickness",
            vec![Set("piezo.actuator.thickness", "-0.001")],
            None,
            "piezo.actuator.thickness",
        ),
        (
            "negative tip mass",
            vec![Set("tip.mass", "-0.5")],
            None,
            "tip.mass",
        ),
        (
            "non-positive-definite gains file",
            vec![],
            Some(NOT_PSD_GAINS),
            "g2",
        ),
        (
            "rate the hardware cannot do",
            vec![Set("control.rate_hz", "1e6")],
            None,
            "control.rate_hz",
        ),
        (
            // The paper profile: Eq. 9 alone is unstable above K_pf ≈ 0.39.
            "unstable force gain (paper)",
            vec![
                Set("control.profile", "\"paper\""),
                Set("robustness.enforce", "false"),
                Set("control.force.kpf", "0.6"),
            ],
            None,
            "K_pf",
        ),
        (
            // The flexlink law's joint rate feedback raises the limit
            // (K_pf = 0.6 and 2 are stable with it), not without bound.
            "unstable force gain (flexlink)",
            vec![Set("control.force.kpf", "4.0")],
            None,
            "control.force.kpf = 4",
        ),
    ];
    let mut failures = Vec::new();
    for (what, edits, gains, key) in &cases {
        let dir = tempfile::tempdir().unwrap();
        let cfg = write_config(dir.path(), edits, *gains);
        let out = Kid::spawn(
            Command::new(daemon())
                .arg("--config")
                .arg(&cfg)
                .args(["--prefix", &prefix("badcfg"), "--duration", "0.01"])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped()),
        )
        .wait_output(Duration::from_secs(120));
        let stderr = String::from_utf8_lossy(&out.stderr);
        if out.status.code() != Some(2) {
            failures.push(format!(
                "{what}: exit {:?}, expected 2: {stderr}",
                out.status.code()
            ));
        } else if !stderr.to_lowercase().contains(&key.to_lowercase()) {
            failures.push(format!("{what}: message does not name {key:?}: {stderr}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn a_missing_config_file_exits_2_naming_it() {
    let out = Kid::spawn(
        Command::new(daemon())
            .args(["--config", "/nonexistent/flexlink.toml"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("/nonexistent/flexlink.toml"), "{stderr}");
}

/// A random TOML value, nested up to a small depth.
fn value() -> impl Strategy<Value = toml::Value> {
    let leaf = prop_oneof![
        any::<i64>().prop_map(toml::Value::Integer),
        any::<f64>().prop_map(toml::Value::Float),
        any::<bool>().prop_map(toml::Value::Boolean),
        "[a-z_ .0-9]{0,12}".prop_map(toml::Value::String),
    ];
    leaf.prop_recursive(3, 24, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(toml::Value::Array),
            prop::collection::btree_map("[a-z_]{1,10}", inner, 0..6)
                .prop_map(|m| toml::Value::Table(m.into_iter().collect())),
        ]
    })
}

/// Every (table path, key) of the default config.
fn default_keys() -> Vec<(Vec<String>, String)> {
    fn walk(t: &toml::Table, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, String)>) {
        for (k, v) in t {
            out.push((path.clone(), k.clone()));
            if let Some(sub) = v.as_table() {
                path.push(k.clone());
                walk(sub, path, out);
                path.pop();
            }
        }
    }
    let t: toml::Table = flexlink_model::config::DEFAULT_TOML.parse().unwrap();
    let mut out = Vec::new();
    walk(&t, &mut Vec::new(), &mut out);
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_tables_never_panic(t in prop::collection::btree_map("[a-z_.]{1,12}", value(), 0..8)) {
        let table: toml::Table = t.into_iter().collect();
        if let Ok(text) = toml::to_string(&table) {
            let _ = flexlink_model::config::Config::from_toml(&text);
        }
    }

    #[test]
    fn random_text_never_panics(text in "\\PC{0,200}") {
        let _ = flexlink_model::config::Config::from_toml(&text);
    }

    #[test]
    fn mutated_default_never_panics(
        picks in prop::collection::vec((any::<prop::sample::Index>(), prop::option::of(value())), 1..5)
    ) {
        let keys = default_keys();
        let mut t: toml::Table = flexlink_model::config::DEFAULT_TOML.parse().unwrap();
        for (idx, new) in picks {
            let (path, key) = idx.get(&keys);
            // An earlier pick may have replaced a parent table: skip then.
            let mut probe = &t;
            let mut ok = true;
            for p in path {
                match probe.get(p).and_then(|v| v.as_table()) {
                    Some(next) => probe = next,
                    None => { ok = false; break; }
                }
            }
            if !ok { continue; }
            let parts: Vec<&str> = path.iter().map(String::as_str).collect();
            let cur = table_at(&mut t, &parts);
            match new {
                Some(v) => { cur.insert(key.clone(), v); }
                None => { cur.remove(key); }
            }
        }
        if let Ok(text) = toml::to_string(&t) {
            let _ = flexlink_model::config::Config::from_toml(&text);
        }
    }

    #[test]
    fn mutated_default_text_never_panics(cut in 0usize..4000, insert in "\\PC{0,8}") {
        let d = flexlink_model::config::DEFAULT_TOML;
        let mut at = cut.min(d.len());
        while !d.is_char_boundary(at) { at -= 1; }
        let text = format!("{}{}{}", &d[..at], insert, &d[at..]);
        let _ = flexlink_model::config::Config::from_toml(&text);
    }
}

/// Runs `bin --config cfg` (the daemon for 0.01 s, the plant in lockstep,
/// which would wait for a controller) and returns its exit code and
/// stderr. The 120 s is a hang guard, not a timing check.
fn run_binary(bin: &Path, cfg: &Path) -> (Option<i32>, String) {
    let mut cmd = Command::new(bin);
    cmd.arg("--config")
        .arg(cfg)
        .args(["--prefix", &prefix("bound"), "--duration", "0.01"]);
    if bin == plant().as_path() {
        cmd.arg("--lockstep");
    }
    let out = Kid::spawn(cmd.stdout(Stdio::null()).stderr(Stdio::piped()))
        .wait_output(Duration::from_secs(120));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Both binaries refuse `edits` with exit 2 and a message holding every
/// text in `expect` and none in `never`.
fn both_refuse(edits: Vec<Edit>, expect: &[&str], never: &[&str]) -> Vec<String> {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), &edits, None);
    let mut failures = Vec::new();
    for bin in [daemon(), plant()] {
        let name = bin.file_name().unwrap().to_string_lossy().into_owned();
        let (code, stderr) = run_binary(&bin, &cfg);
        if code != Some(2) {
            failures.push(format!("{name}: exit {code:?}, expected 2: {stderr}"));
            continue;
        }
        for e in expect {
            if !stderr.contains(e) {
                failures.push(format!("{name}: message lacks {e:?}: {stderr}"));
            }
        }
        for n in never {
            if stderr.contains(n) {
                failures.push(format!("{name}: message names {n:?}: {stderr}"));
            }
        }
        // Values print compactly: no 309-digit 1e308.
        let longest_number = stderr
            .split(|c: char| !c.is_ascii_digit())
            .map(str::len)
            .max()
            .unwrap_or(0);
        if longest_number > 24 {
            failures.push(format!("{name}: a {longest_number}-digit number: {stderr}"));
        }
    }
    failures
}

#[test]
fn a_watchdog_timeout_outside_0_to_10_ms_is_refused_by_both_binaries() {
    use Edit::*;
    let mut failures = Vec::new();
    for value in ["0.01", "10.0", "1e300", "0.0", "-0.001"] {
        failures.extend(both_refuse(
            vec![Set("plant.watchdog_timeout", value)],
            &["plant.watchdog_timeout", "must be > 0 and < 0.01 s"],
            &[],
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn an_oversized_model_is_refused_by_both_binaries_naming_the_key() {
    use Edit::*;
    let mut failures = Vec::new();
    // 1e308 m and 1e-7 m elements aborted both binaries in the FE
    // assembly (memory allocation failed); 0.2 mm elements (2500) took
    // longer than the unit's 30 s start timeout.
    failures.extend(both_refuse(
        vec![Set("beam.length", "1e308")],
        &["beam.length = 1e308", "must be <= 10 m"],
        &[],
    ));
    for h in ["1e-7", "2e-4"] {
        failures.extend(both_refuse(
            vec![Set("model.element_length", h)],
            &["model.element_length", "at most 500 finite elements"],
            &[],
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn an_endless_config_file_is_refused_by_both_binaries() {
    let mut failures = Vec::new();
    for bin in [daemon(), plant()] {
        let (code, stderr) = run_binary(&bin, Path::new("/dev/zero"));
        if code != Some(2) || !stderr.contains("/dev/zero") || !stderr.contains("1048576 bytes") {
            failures.push(format!("{}: exit {code:?}: {stderr}", bin.display()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn rt_cpu_beyond_the_cpu_set_is_a_config_error_not_a_require_rt_failure() {
    use Edit::*;
    let failures = both_refuse(
        vec![Set("rt.cpu", "5000")],
        &["rt.cpu = 5000", "< 1024"],
        &["--require-rt"],
    );
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn a_huge_contact_stiffness_is_blamed_on_contact_stiffness_compactly() {
    use Edit::*;
    let failures = both_refuse(
        vec![Set("contact.stiffness", "1e308")],
        &["contact.stiffness = 1e308", "must be <= 1e12"],
        &["control.force.kpf"],
    );
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn a_stale_window_beyond_100_ms_is_refused() {
    use Edit::*;
    // 4294967295 cycles would switch the stale interlock off.
    let failures = both_refuse(
        vec![Set("supervisor.stale_cycles", "4294967295")],
        &["supervisor.stale_cycles = 4294967295", "must be <= 1000"],
        &[],
    );
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

#[test]
fn a_gains_file_that_does_not_parse_is_named_but_never_echoed() {
    let dir = tempfile::tempdir().unwrap();
    // Whatever file `control.piezo.gains` points at, its text must not end
    // up on stderr (or in a journal).
    let secret = "root:x:0:0:do-not-print-me:/root:/bin/bash\nsecond line\n";
    let cfg = write_config(dir.path(), &[], Some(secret));
    let (code, stderr) = run_binary(&daemon(), &cfg);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(!stderr.contains("do-not-print-me"), "{stderr}");
    assert!(!stderr.contains("root:x"), "{stderr}");
    assert!(!stderr.contains("second line"), "{stderr}");
    assert!(stderr.contains("gains.toml"), "the file is named: {stderr}");
    assert!(
        stderr.contains("line 1, column"),
        "the place is named: {stderr}"
    );
}
