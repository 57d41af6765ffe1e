//! The dependencies point one way (README, Layout): a driver links the wire
//! contract (and the kit) without linear algebra, plotting, optimisation or
//! recording, and the RT daemon and the simulator link no offline tools.
//! Read from `cargo tree` over the lock file (no network).

use std::process::Command;

/// The crates in the normal dependency tree of `package`.
fn tree(package: &str) -> Vec<String> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "tree",
            "--offline",
            "-e",
            "normal",
            "--prefix",
            "none",
            "-p",
            package,
        ])
        .arg("--manifest-path")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"))
        .output()
        .expect("cargo tree");
    assert!(
        out.status.success(),
        "cargo tree -p {package}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

fn assert_none(package: &str, forbidden: &[&str]) {
    let crates = tree(package);
    let found: Vec<_> = forbidden
        .iter()
        .filter(|f| crates.iter().any(|c| c == *f))
        .collect();
    assert!(found.is_empty(), "{package} links {found:?}");
}

const HEAVY: [&str; 5] = ["plotters", "slsqp", "faer", "mcap", "nalgebra"];

#[test]
fn the_protocol_and_the_kit_link_nothing_heavy() {
    assert_none("flexlink-protocol", &HEAVY);
    assert_none("flexlink-driver", &HEAVY);
    assert_none("flexlink-driver-c", &HEAVY);
    // The kit adds only these to the protocol crate.
    let protocol = tree("flexlink-protocol");
    let extra: Vec<_> = tree("flexlink-driver")
        .into_iter()
        .filter(|c| !protocol.contains(c))
        .collect();
    for c in &extra {
        assert!(
            [
                "flexlink-driver",
                "ctrlc",
                "nix",
                "cfg-if",
                "cfg_aliases",
                "bitflags",
                "libc",
                "tracing",
                // The kit's logging set-up (fmt and the Targets filter,
                // without the regex-based env-filter).
                "tracing-subscriber",
                "sharded-slab",
                "lazy_static",
                "thread_local",
                "nu-ansi-term",
                "dispatch",
                "dispatch2",
                "objc2",
                "windows-sys"
            ]
            .contains(&c.as_str()),
            "flexlink-driver pulls in {c} ({extra:?})"
        );
    }
}

#[test]
fn the_daemon_and_the_simulator_link_no_offline_tools() {
    // The identification fit's FFT and least squares stay off-line too.
    let offline = ["plotters", "slsqp", "rmpfit", "rustfft"];
    assert_none("flexlink", &offline);
    assert_none("plant-sim", &offline);
    assert_none("flexlink-model", &offline);
    // The conformance suite is test support: no production crate links it.
    for p in ["flexlink", "plant-sim", "flexlink-driver", "flexlink-tools"] {
        assert_none(p, &["flexlink-conformance"]);
    }
}

/// The model crate sits under both processes and links neither, and the
/// simulator shares the model and the config with the controller, never
/// the controller's code.
#[test]
fn the_model_crate_is_below_the_controller_and_the_simulator() {
    assert_none(
        "flexlink-model",
        &["flexlink", "plant-sim", "flexlink-tools", "flexlink-driver"],
    );
    assert!(tree("flexlink").iter().any(|c| c == "flexlink-model"));
    let sim = tree("plant-sim");
    assert!(sim.iter().any(|c| c == "flexlink-model"), "{sim:?}");
    assert_none("plant-sim", &["flexlink", "flexlink-tools"]);
}

/// A C driver links the C library, which is the kit behind a C ABI and adds
/// nothing to it: no controller, no simulator, no offline tools.
#[test]
fn the_c_driver_library_is_the_kit_and_nothing_more() {
    let kit = tree("flexlink-driver");
    let extra: Vec<_> = tree("flexlink-driver-c")
        .into_iter()
        .filter(|c| !kit.contains(c))
        .collect();
    assert_eq!(
        extra,
        ["flexlink-driver-c"],
        "flexlink-driver-c pulls in {extra:?}"
    );
    assert_none(
        "flexlink-driver-c",
        &["flexlink", "plant-sim", "flexlink-tools"],
    );
}
