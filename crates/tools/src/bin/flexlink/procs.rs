//! Child processes of the CLI: finding (and, from a source tree, building)
//! the sibling binaries, and killing children on every exit path.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::Failure;

/// The directory of the running executable (where cargo puts the siblings).
pub fn bin_dir() -> Result<PathBuf, Failure> {
    let exe = std::env::current_exe()
        .map_err(|e| Failure::runtime(format!("cannot locate own executable: {e}")))?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| Failure::runtime("own executable has no parent directory"))
}

/// Builds `flexlinkd` and `flexlink-plant` next to this executable when it
/// runs from the source tree it was built in, so that
/// `cargo run --bin flexlink -- demo` on a fresh clone builds everything the
/// demo spawns. Outside a source tree (an installed binary) it only checks
/// that the siblings exist.
pub fn ensure_siblings(build: bool) -> Result<(PathBuf, PathBuf), Failure> {
    let dir = bin_dir()?;
    let daemon = dir.join("flexlinkd");
    let plant = dir.join("flexlink-plant");
    // The workspace's manifest: this crate sits at crates/tools, and the
    // two binaries belong to the packages `flexlink` and `plant-sim`.
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../Cargo.toml");
    if build && manifest.exists() {
        let profile = dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("release")
            .to_string();
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.arg("build")
            .arg("--quiet")
            .arg("--manifest-path")
            .arg(&manifest);
        // flexlink-tools is selected too (no binary of it is built): cargo
        // unifies dependency features over the selected packages, so this
        // build then reuses the dependencies compiled for this CLI instead
        // of compiling them again with plant-sim's and flexlink's features.
        cmd.args(["--bin", "flexlinkd", "--bin", "flexlink-plant"])
            .args(["-p", "flexlink", "-p", "plant-sim", "-p", "flexlink-tools"]);
        match profile.as_str() {
            "debug" => {}
            "release" => {
                cmd.arg("--release");
            }
            other => {
                cmd.args(["--profile", other]);
            }
        }
        // The target dir is the parent of the profile dir.
        if let Some(target) = dir.parent() {
            cmd.arg("--target-dir").arg(target);
        }
        tracing::info!("building flexlinkd and flexlink-plant ({profile})");
        let status = cmd.status().map_err(|e| {
            Failure::runtime(format!(
                "cannot run cargo to build the demo's binaries: {e}"
            ))
        })?;
        if !status.success() {
            return Err(Failure::runtime(format!(
                "building flexlinkd and flexlink-plant failed ({status})"
            )));
        }
    }
    for p in [&daemon, &plant] {
        if !p.exists() {
            return Err(Failure::runtime(format!(
                "{} not found: expected it next to this executable (run `cargo build --release --workspace`)",
                p.display()
            )));
        }
    }
    Ok((daemon, plant))
}

/// A child that is terminated (SIGTERM, then SIGKILL) when dropped.
pub struct Guarded {
    name: String,
    child: Option<Child>,
}

impl Guarded {
    /// Spawns `cmd` with stdout/stderr sent to `log` (or inherited).
    pub fn spawn(name: &str, mut cmd: Command, log: Option<&Path>) -> Result<Self, Failure> {
        cmd.stdin(Stdio::null());
        if let Some(path) = log {
            let f = std::fs::File::create(path)
                .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", path.display())))?;
            let g = f
                .try_clone()
                .map_err(|e| Failure::runtime(format!("cannot duplicate log handle: {e}")))?;
            cmd.stdout(Stdio::from(f)).stderr(Stdio::from(g));
        }
        let child = cmd
            .spawn()
            .map_err(|e| Failure::runtime(format!("cannot start {name}: {e}")))?;
        Ok(Self {
            name: name.into(),
            child: Some(child),
        })
    }

    /// The child's pid, while it is not reaped.
    pub fn id(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Whether the child has exited (it is reaped then).
    pub fn exited(&mut self) -> bool {
        match self.child.as_mut().map(Child::try_wait) {
            Some(Ok(Some(_))) | None => true,
            Some(_) => false,
        }
    }

    /// The child's exit status if it has exited (it is reaped then, and
    /// later calls return an error), `None` while it runs.
    pub fn poll(&mut self) -> Result<Option<ExitStatus>, Failure> {
        let Some(child) = self.child.as_mut() else {
            return Err(Failure::runtime(format!("{} already reaped", self.name)));
        };
        let status = child
            .try_wait()
            .map_err(|e| Failure::runtime(format!("{}: {e}", self.name)))?;
        if status.is_some() {
            self.child = None;
        }
        Ok(status)
    }

    /// SIGTERM, a grace period, then SIGKILL; reaps the child.
    pub fn terminate(&mut self, grace: Duration) -> Option<ExitStatus> {
        let mut child = self.child.take()?;
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        // SAFETY: kill(2) on our own child's pid has no memory effects.
        unsafe {
            libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
        }
        let start = Instant::now();
        while start.elapsed() < grace {
            if let Ok(Some(s)) = child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        tracing::warn!("{} ignored SIGTERM for {grace:?}; killing it", self.name);
        let _ = child.kill();
        child.wait().ok()
    }
}

impl Drop for Guarded {
    fn drop(&mut self) {
        self.terminate(Duration::from_secs(2));
    }
}

/// A flag set by Ctrl-C or SIGTERM (installed once per process).
pub fn interrupt_flag() -> Result<Arc<AtomicBool>, Failure> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    ctrlc::set_handler(move || f.store(true, Ordering::SeqCst))
        .map_err(|e| Failure::runtime(format!("cannot install the signal handler: {e}")))?;
    Ok(flag)
}
