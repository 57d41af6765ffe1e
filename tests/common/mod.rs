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
    static BUILD: Once = Once::new();
    binary("flexlinkd", option_env!("CARGO_BIN_EXE_flexlinkd"), &BUILD)
}

/// The `flexlink` CLI (package `flexlink-tools`).
pub fn cli() -> PathBuf {
    static BUILD: Once = Once::new();
    binary("flexlink", option_env!("CARGO_BIN_EXE_flexlink"), &BUILD)
}

/// `flexlink-plant` (package `plant-sim`).
pub fn plant() -> PathBuf {
    static BUILD: Once = Once::new();
    binary(
        "flexlink-plant",
        option_env!("CARGO_BIN_EXE_flexlink-plant"),
        &BUILD,
    )
}

/// One of the workspace's binaries. Cargo builds the binaries of the
/// package under test for it (`from_cargo`); one of another package of the
/// workspace is built on demand, once per test binary, into the same target
/// directory and profile (this file serves the root's tests and
/// flexlink-tools' tests alike, and neither package may depend on the
/// other's binaries).
///
/// The build selects all three binary packages, as the demo's own build of
/// its siblings does: cargo unifies dependency features over the selected
/// packages, so the same selection reuses the same compiled dependencies
/// instead of rebuilding them for each package's feature set.
fn binary(bin: &str, from_cargo: Option<&str>, once: &Once) -> PathBuf {
    if let Some(p) = from_cargo {
        return PathBuf::from(p);
    }
    // This test runs as <target>/<profile>/deps/<test>.
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("bin dir")
        .to_path_buf();
    let p = dir.join(bin);
    once.call_once(|| {
        let release = dir.ends_with("release");
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let mut c = Command::new(cargo);
        c.args(["build", "--quiet", "--bin", bin]);
        c.args(["-p", "flexlink", "-p", "flexlink-tools", "-p", "plant-sim"]);
        c.arg("--manifest-path")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"));
        if release {
            c.arg("--release");
        }
        if let Some(target) = dir.parent() {
            c.arg("--target-dir").arg(target);
        }
        let ok = c.status().map(|s| s.success()).unwrap_or(false);
        assert!(ok, "building {bin} failed");
    });
    assert!(p.exists(), "{} missing", p.display());
    p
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
    let mut t: toml::Table = flexlink::config::DEFAULT_TOML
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
    std::fs::write(dir.join("gains.toml"), flexlink::config::DEFAULT_GAINS_TOML)
        .expect("write gains");
    std::fs::write(
        dir.join("gains-flexlink.toml"),
        flexlink::config::DEFAULT_FLEXLINK_GAINS_TOML,
    )
    .expect("write flexlink gains");
    p
}

/// Runs `flexlink demo --json` and returns the parsed JSON and stderr.
pub fn demo_json(
    out: &std::path::Path,
    config: Option<&std::path::Path>,
    extra: &[&str],
) -> (serde_json::Value, String) {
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
    plant();
    let o = Kid::spawn(
        cmd.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    )
    .wait_output(Duration::from_secs(900));
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "demo failed: {stderr}");
    let v: serde_json::Value =
        serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("demo JSON: {e}: {stderr}"));
    (v, stderr)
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

/// An example of the driver kit (package `flexlink-driver`), built on
/// demand into the same target directory and profile as this test.
pub fn driver_example(name: &str) -> PathBuf {
    static BUILD: Once = Once::new();
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("bin dir")
        .to_path_buf();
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
    let p = dir.join("examples").join(name);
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
