//! `examples/driver-template/` builds outside the workspace, as it is, with
//! the kit as its only dependency; and `examples/fake_hardware.rs`, copied
//! into such a crate, builds too (the first doc defect: copied out,
//! it failed on `flexlink_protocol`, `tracing` and `tracing_subscriber`).
//!
//! Both are outside crates (their own `[workspace]`), built with `cargo
//! build --offline --locked` into `<target>/driver-template`, which later
//! runs reuse; every dependency is one the workspace's lock already has, so
//! a fresh clone builds them from the registry cache that building the
//! workspace filled.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `<target>` and whether this is a release run.
fn target() -> (PathBuf, bool) {
    let exe = std::env::current_exe().unwrap();
    let profile = exe.parent().and_then(Path::parent).unwrap();
    (
        profile.parent().unwrap().to_path_buf(),
        profile.ends_with("release"),
    )
}

/// `cargo build --offline --locked` of the outside crate at `manifest`;
/// returns its binary `bin`.
fn build_outside(manifest: &Path, bin: &str) -> PathBuf {
    let (target, release) = target();
    let dir = target.join("driver-template");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut c = Command::new(cargo);
    c.args(["build", "--offline", "--locked", "--quiet"])
        .arg("--manifest-path")
        .arg(manifest)
        .env("CARGO_TARGET_DIR", &dir);
    if release {
        c.arg("--release");
    }
    let out = c.output().expect("cargo");
    assert!(
        out.status.success(),
        "building {} outside the workspace failed (if the kit's dependencies changed, refresh its \
         lock: cp Cargo.lock examples/driver-template/ && cargo update --offline --workspace \
         --manifest-path examples/driver-template/Cargo.toml):\n{}",
        manifest.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    dir.join(if release { "release" } else { "debug" })
        .join(bin)
}

/// Runs `bin` with `args`; its exit code and stderr.
fn run(bin: &Path, args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(bin).args(args).output().expect("run");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_driver_template_builds_outside_the_workspace_and_runs() {
    let manifest = repo().join("examples/driver-template/Cargo.toml");
    let text = std::fs::read_to_string(&manifest).unwrap();
    assert!(
        text.contains("\n[workspace]\n"),
        "the template must be its own workspace"
    );
    let bin = build_outside(&manifest, "my-flexlink-driver");
    // It is the kit's program: bad input is refused by name, exit 2.
    let (code, err) = run(&bin, &["--rate", "5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("control rate 5 Hz: expected 100 to 20000 Hz"),
        "{err}"
    );
    let (code, err) = run(&bin, &["--bogus"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("unknown argument \"--bogus\""), "{err}");
}

#[test]
fn the_fake_hardware_example_builds_in_an_outside_crate() {
    // The template's manifest and lock, with fake_hardware.rs as main.rs,
    // in a crate under the target directory.
    let (target, _) = target();
    let dir = target.join("driver-template").join("fake-hardware-outside");
    std::fs::create_dir_all(dir.join("src")).unwrap();
    let template = repo().join("examples/driver-template");
    let kit = Path::new(env!("CARGO_MANIFEST_DIR"))
        .canonicalize()
        .unwrap();
    let manifest = std::fs::read_to_string(template.join("Cargo.toml"))
        .unwrap()
        .replace(
            "path = \"../../crates/driver\"",
            &format!("path = {:?}", kit.display().to_string()),
        );
    assert!(manifest.contains(&kit.display().to_string()), "{manifest}");
    std::fs::write(dir.join("Cargo.toml"), manifest).unwrap();
    std::fs::copy(template.join("Cargo.lock"), dir.join("Cargo.lock")).unwrap();
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/fake_hardware.rs"),
        dir.join("src/main.rs"),
    )
    .unwrap();
    let bin = build_outside(&dir.join("Cargo.toml"), "my-flexlink-driver");
    let (code, err) = run(&bin, &["--channels", "9"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--channels: expected 0..=8"), "{err}");
}
