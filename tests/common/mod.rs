//! Helpers shared by the end-to-end tests: the real binaries, unique
//! service prefixes, and child processes that never outlive a test.
//!
//! The root package's tests and flexlink-tools' tests both include this
//! file (the latter with `#[path]`), so each binary is found the same way
//! from either.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Output};
use std::sync::Once;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// `flexlinkd` (package `flexlink`).
pub fn daemon() -> PathBuf {
    binary("flexlinkd", option_env!("CARGO_BIN_EXE_flexlinkd"))
}

/// The `flexlink` CLI (package `flexlink-tools`).
pub fn cli() -> PathBuf {
    binary("flexlink", option_env!("CARGO_BIN_EXE_flexlink"))
}

/// `flexlink-plant` (package `plant-sim`).
pub fn plant() -> PathBuf {
    binary(
        "flexlink-plant",
        option_env!("CARGO_BIN_EXE_flexlink-plant"),
    )
}

/// `<target>/<profile>`, where cargo puts the binaries of this test's
/// profile (this test runs as `<target>/<profile>/deps/<test>`).
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    exe.parent()
        .and_then(|deps| deps.parent())
        .expect("bin dir")
        .to_path_buf()
}

/// One of the workspace's binaries, as cargo built it for this test run;
/// no test builds anything (a build inside `cargo test` compiles with other
/// features and rebuilds half the workspace, twice per CI run).
///
/// Cargo passes the binaries of the package under test (`from_cargo`,
/// `CARGO_BIN_EXE_*`). One of another package of the workspace (this file
/// serves the root's tests and flexlink-tools' tests alike, and neither
/// package may depend on the other's binaries) is the one in this test's
/// target directory and profile: `cargo test --workspace` builds every
/// package's binaries before it runs any test. When only one package is
/// tested, the other package's binary must have been built already, and no
/// older than its sources ([`prebuilt`]); the panic says how to build it.
fn binary(bin: &str, from_cargo: Option<&str>) -> PathBuf {
    if let Some(p) = from_cargo {
        return PathBuf::from(p);
    }
    let p = bin_dir().join(bin);
    if let Err(why) = prebuilt(&p, "bin", bin) {
        panic!("{why}");
    }
    p
}

/// The workspace's packages as `cargo metadata --no-deps` gives them (no
/// build, no network), once per test binary; `None` if cargo cannot say.
fn metadata() -> Option<&'static serde_json::Value> {
    static META: std::sync::OnceLock<Option<serde_json::Value>> = std::sync::OnceLock::new();
    META.get_or_init(|| {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let out = Command::new(cargo)
            .args([
                "metadata",
                "--offline",
                "--no-deps",
                "--format-version",
                "1",
            ])
            .arg("--manifest-path")
            .arg(workspace_manifest())
            .output()
            .ok()?;
        if !out.status.success() {
            return None;
        }
        serde_json::from_slice(&out.stdout).ok()
    })
    .as_ref()
}

/// The workspace's Cargo.toml (this file is included from the root's and
/// from flexlink-tools' tests).
fn workspace_manifest() -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let root = here.join("../../Cargo.toml");
    if here.join("tests/common/mod.rs").exists() || !root.exists() {
        here.join("Cargo.toml")
    } else {
        root
    }
}

/// Checks that `path`, the `kind` ("bin" or "example") target `name` of a
/// workspace package, exists and is no older than any source it is built
/// from: the source directories of its package's library and of every
/// workspace package it depends on (other binaries' files left out), its
/// own file(s), the files they `include_str!`, the manifests and
/// Cargo.lock. Err says what is missing or newer, and how to build it.
fn prebuilt(path: &std::path::Path, kind: &str, name: &str) -> Result<(), String> {
    let profile = bin_dir();
    let release = profile.ends_with("release");
    let build = |pkg: &str| {
        format!(
            "build it first: `cargo build{} -p {pkg} --{kind} {name}` (`cargo test --workspace{}` \
             builds every binary before it runs a test; no test builds one)",
            if release { " --release" } else { "" },
            if release { " --release" } else { "" }
        )
    };
    let Some(meta) = metadata() else {
        eprintln!("warning: `cargo metadata` failed; not checking that {name} is up to date");
        return if path.exists() {
            Ok(())
        } else {
            Err(format!("{} missing", path.display()))
        };
    };
    let packages = meta["packages"].as_array().cloned().unwrap_or_default();
    let has_target = |p: &serde_json::Value| {
        p["targets"].as_array().is_some_and(|ts| {
            ts.iter().any(|t| {
                t["name"] == name
                    && t["kind"]
                        .as_array()
                        .is_some_and(|k| k.iter().any(|k| k == kind))
            })
        })
    };
    let Some(own) = packages.iter().find(|p| has_target(p)) else {
        return Err(format!("no workspace package has the {kind} target {name}"));
    };
    let pkg = own["name"].as_str().unwrap_or("?").to_string();
    let built = match std::fs::metadata(path).and_then(|m| m.modified()) {
        Ok(t) => t,
        Err(_) => return Err(format!("{} missing: {}", path.display(), build(&pkg))),
    };
    // The package and its workspace dependencies (normal and build).
    let manifest_dir = |p: &serde_json::Value| {
        PathBuf::from(p["manifest_path"].as_str().unwrap_or_default())
            .parent()
            .map(std::path::Path::to_path_buf)
            .unwrap_or_default()
    };
    let mut closure = vec![own];
    let mut i = 0;
    while i < closure.len() {
        let deps = closure[i]["dependencies"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        for d in deps {
            if d["kind"] == "dev" {
                continue;
            }
            let Some(dir) = d["path"].as_str() else {
                continue;
            };
            if let Some(p) = packages
                .iter()
                .find(|p| manifest_dir(p) == std::path::Path::new(dir))
                && !closure.iter().any(|c| c["id"] == p["id"])
            {
                closure.push(p);
            }
        }
        i += 1;
    }
    let mut files: Vec<PathBuf> = vec![workspace_manifest().with_file_name("Cargo.lock")];
    for p in &closure {
        files.push(PathBuf::from(
            p["manifest_path"].as_str().unwrap_or_default(),
        ));
        let targets = p["targets"].as_array().cloned().unwrap_or_default();
        let src = |t: &serde_json::Value| PathBuf::from(t["src_path"].as_str().unwrap_or_default());
        let is = |t: &serde_json::Value, k: &str| {
            t["kind"].as_array().is_some_and(|ks| {
                ks.iter().any(|x| {
                    x == k || (k == "lib" && x.as_str().is_some_and(|x| x.ends_with("lib")))
                })
            })
        };
        let lib_dir = targets
            .iter()
            .find(|t| is(t, "lib"))
            .and_then(|t| src(t).parent().map(std::path::Path::to_path_buf));
        // A target's own files: its directory if it is a `main.rs` of its
        // own (src/bin/flexlink/main.rs), else its one file.
        let own_files = |t: &serde_json::Value| {
            let f = src(t);
            match f.parent() {
                Some(d) if f.ends_with("main.rs") && Some(d) != lib_dir.as_deref() => {
                    d.to_path_buf()
                }
                _ => f,
            }
        };
        let others: Vec<PathBuf> = targets
            .iter()
            .filter(|t| !is(t, "lib"))
            .map(own_files)
            .collect();
        if let Some(dir) = &lib_dir {
            walk(dir, &others, &mut files);
        }
        if std::ptr::eq(*p, own) {
            let me = targets.iter().find(|t| t["name"] == name && is(t, kind));
            if let Some(t) = me {
                walk(&own_files(t), &[], &mut files);
            }
        }
    }
    // Files the sources embed.
    let mut embedded = Vec::new();
    for f in files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "rs"))
    {
        let text = std::fs::read_to_string(f).unwrap_or_default();
        for mark in ["include_str!(\"", "include_bytes!(\""] {
            for part in text.split(mark).skip(1) {
                if let (Some(rel), Some(dir)) = (part.split('"').next(), f.parent()) {
                    embedded.push(dir.join(rel));
                }
            }
        }
    }
    files.extend(embedded);
    let newer = files.iter().find(|f| {
        std::fs::metadata(f)
            .and_then(|m| m.modified())
            .is_ok_and(|t| t > built)
    });
    match newer {
        Some(f) => Err(format!(
            "{} is older than {}: the test would run a stale binary; {}",
            path.display(),
            f.display(),
            build(&pkg)
        )),
        None => Ok(()),
    }
}

/// Every file under `path` (or `path` itself), except under `skip`.
fn walk(path: &std::path::Path, skip: &[PathBuf], out: &mut Vec<PathBuf>) {
    if skip.iter().any(|s| path.starts_with(s)) {
        return;
    }
    match std::fs::read_dir(path) {
        Ok(entries) => {
            for e in entries.flatten() {
                walk(&e.path(), skip, out);
            }
        }
        Err(_) => out.push(path.to_path_buf()),
    }
}

/// A service prefix no other test (or test run) uses.
pub fn prefix(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "flexlink-test-{}-{tag}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A child killed (SIGKILL) when dropped, so a failing test leaves nothing.
pub struct Kid(pub Option<Child>);

impl Kid {
    pub fn spawn(cmd: &mut Command) -> Self {
        cmd.stdin(std::process::Stdio::null());
        Self(Some(cmd.spawn().expect("spawn")))
    }
    pub fn pid(&self) -> i32 {
        self.0.as_ref().map_or(0, |c| c.id() as i32)
    }
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe {
            libc::kill(self.pid(), sig);
        }
    }
    /// Waits up to `timeout` (a watchdog against hangs, not a timing check).
    pub fn wait(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        let child = self.0.as_mut()?;
        while start.elapsed() < timeout {
            if let Ok(Some(s)) = child.try_wait() {
                self.0 = None;
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }
    pub fn wait_output(mut self, timeout: Duration) -> Output {
        let child = self.0.take().expect("child");
        let pid = child.id() as i32;
        let guard = std::thread::spawn(move || {
            std::thread::sleep(timeout);
            // SAFETY: kill(2); the pid may be gone, which is harmless.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
            }
        });
        let out = child.wait_with_output().expect("wait");
        drop(guard);
        out
    }
}

impl Drop for Kid {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Writes the default config with TOML edits applied (`key.path = value`
/// lines replace the default's) into `dir`, with the default gains beside it.
pub fn config_with(dir: &std::path::Path, edits: &[(&str, &str)]) -> PathBuf {
    let mut t: toml::Table = flexlink_model::config::DEFAULT_TOML
        .parse()
        .expect("default toml");
    for (path, value) in edits {
        let v: toml::Value = format!("x = {value}")
            .parse::<toml::Table>()
            .expect("value")["x"]
            .clone();
        let mut parts: Vec<&str> = path.split('.').collect();
        let last = parts.pop().expect("key");
        let mut cur = &mut t;
        for p in parts {
            cur = cur
                .get_mut(p)
                .and_then(|v| v.as_table_mut())
                .expect("table");
        }
        cur.insert(last.into(), v);
    }
    let p = dir.join("config.toml");
    std::fs::write(&p, toml::to_string(&t).expect("toml")).expect("write config");
    std::fs::write(
        dir.join("gains.toml"),
        flexlink_model::config::DEFAULT_GAINS_TOML,
    )
    .expect("write gains");
    std::fs::write(
        dir.join("gains-flexlink.toml"),
        flexlink_model::config::DEFAULT_FLEXLINK_GAINS_TOML,
    )
    .expect("write flexlink gains");
    p
}

/// Runs `flexlink demo --json` and returns the parsed JSON and stderr; the
/// demo must exit 0 (every case ran).
pub fn demo_json(
    out: &std::path::Path,
    config: Option<&std::path::Path>,
    extra: &[&str],
) -> (serde_json::Value, String) {
    let (v, stderr, code) = demo_json_exit(out, config, extra);
    assert_eq!(code, Some(0), "demo failed: {stderr}");
    (v, stderr)
}

/// [`demo_json`] with the demo's exit code instead of asserting it.
pub fn demo_json_exit(
    out: &std::path::Path,
    config: Option<&std::path::Path>,
    extra: &[&str],
) -> (serde_json::Value, String, Option<i32>) {
    let mut cmd = Command::new(cli());
    cmd.arg("demo")
        .arg("--json")
        .arg("--no-build")
        .arg("--out")
        .arg(out);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    cmd.args(extra);
    // The demo spawns the binaries next to the CLI (`--no-build`): the
    // same ones these check.
    plant();
    daemon();
    let o = Kid::spawn(
        cmd.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    )
    .wait_output(Duration::from_secs(900));
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let v: serde_json::Value =
        serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("demo JSON: {e}: {stderr}"));
    (v, stderr, o.status.code())
}

/// Real-time runs on a loaded 2-core CI machine (debug builds): a slow
/// rate, and stale/watchdog limits that jitter alone does not reach. The
/// plant watchdog stays below the protocol's 10 ms. The pre-flight check
/// only warns: a shared VM stalls for milliseconds now and then, and these
/// tests are about behaviour, not about the machine.
pub const REALTIME: [(&str, &str); 9] = [
    // The flexlink profile's gains are synthesised for 10 kHz and refused
    // at 500 Hz; the paper's Eq. 10 is stable on the configured plant at
    // 500 Hz (not on the whole robustness set, hence enforce = false), so
    // the piezo path stays live in these tests.
    ("control.profile", "\"paper\""),
    ("robustness.enforce", "false"),
    ("rt.preflight", "\"warn\""),
    ("control.rate_hz", "500.0"),
    ("control.piezo.derivative_cutoff_hz", "200.0"),
    ("scenario.duration", "600.0"),
    ("supervisor.stale_cycles", "5"),
    ("supervisor.max_consecutive_rejects", "20"),
    ("plant.watchdog_timeout", "0.009"),
];

/// The faults that a stall of the shared machine (not the code under
/// test) latches in a real-time run: the plant went silent for longer than
/// the stale window, or the controller did for longer than the plant's
/// watchdog. A real-time test may run again when its controller latched
/// only these ([`stall_explains`]).
pub const STALL_FAULTS: [&str; 2] = ["stale measurement", "plant watchdog tripped"];

/// Whether a `flexlink status --json` object names a first fault that a
/// machine stall explains: one or more faults, every one of
/// [`STALL_FAULTS`].
pub fn stall_explains(status: &serde_json::Value) -> bool {
    let first = status["first_fault"].as_str().unwrap_or_default();
    !first.is_empty() && first.split(", ").all(|f| STALL_FAULTS.contains(&f))
}

/// A `flexlink-plant --realtime` on `p` with `cfg`, output discarded.
pub fn realtime_plant(cfg: &std::path::Path, p: &str) -> Kid {
    Kid::spawn(
        std::process::Command::new(plant())
            .arg("--config")
            .arg(cfg)
            .args(["--prefix", p, "--realtime"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    )
}

/// An example of the driver kit (package `flexlink-driver`): the one
/// `cargo test --workspace` built (it builds every package's examples), if
/// it is no older than its sources; else built here, once per test binary,
/// into the same target directory and profile. An example is the one thing
/// a test builds: it is outside the packages under test.
pub fn driver_example(name: &str) -> PathBuf {
    static BUILD: Once = Once::new();
    let dir = bin_dir();
    let p = dir.join("examples").join(name);
    if prebuilt(&p, "example", name).is_ok() {
        return p;
    }
    BUILD.call_once(|| {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let mut c = Command::new(cargo);
        c.args(["build", "--quiet", "--examples", "-p", "flexlink-driver"]);
        c.arg("--manifest-path")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"));
        if dir.ends_with("release") {
            c.arg("--release");
        }
        if let Some(target) = dir.parent() {
            c.arg("--target-dir").arg(target);
        }
        let ok = c.status().map(|s| s.success()).unwrap_or(false);
        assert!(ok, "building the flexlink-driver examples failed");
    });
    assert!(p.exists(), "{} missing", p.display());
    p
}

/// The Python example driver, if `python3` can import `iceoryx2` here
/// (`.ci/run` installs it; elsewhere a test that needs it says why it
/// skips).
pub fn python_driver() -> Option<PathBuf> {
    let script = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/python-driver/fake_driver.py"
    ));
    let script = if script.exists() {
        script
    } else {
        // flexlink-tools' tests: the workspace root is two levels up.
        PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../examples/python-driver/fake_driver.py"
        ))
    };
    let ok = Command::new("python3")
        .args(["-c", "import iceoryx2"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        eprintln!(
            "SKIPPED: python3 cannot import iceoryx2 (pip install -r examples/python-driver/requirements.txt); \
             the Python driver is not tested here"
        );
        return None;
    }
    Some(script)
}

/// Waits until a driver publishes `<prefix>/measurement` in this user's
/// default iceoryx2 domain: its measurement publisher exists (or, for a
/// service of another payload type, the service does). A watchdog against
/// hangs, not a timing check.
pub fn wait_for_driver(prefix: &str, timeout: Duration) {
    assert!(
        try_wait_for_driver(prefix, timeout),
        "no driver published {prefix}/measurement within {timeout:?}"
    );
}

/// As [`wait_for_driver`], but says whether a driver appeared instead of
/// panicking, so that the caller can show the driver's own log.
pub fn try_wait_for_driver(prefix: &str, timeout: Duration) -> bool {
    use iceoryx2::prelude::*;
    let config = flexlink::io::ipc::IpcOptions::new(prefix)
        .load_config()
        .expect("iceoryx2 config");
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("node");
    let name = ServiceName::new(&format!("{prefix}/measurement")).expect("service name");
    let start = Instant::now();
    while start.elapsed() < timeout {
        let exists = <ipc::Service as iceoryx2::service::Service>::details(
            &name,
            &config,
            MessagingPattern::PublishSubscribe,
        )
        .is_ok_and(|d| d.is_some());
        if exists {
            match node
                .service_builder(&name)
                .publish_subscribe::<flexlink::protocol::Measurement>()
                .open()
            {
                Ok(s) if s.dynamic_config().number_of_publishers() > 0 => return true,
                Ok(_) => {}
                Err(_) => return true,
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}
