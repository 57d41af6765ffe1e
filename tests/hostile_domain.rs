//! Issue 12.5: another local user who plants a truncated, world-writable
//! global management segment under iceoryx2's shared default domain (the
//! old default of every flexlink binary) no longer hangs or breaks them:
//! they use the user's private domain by default.
//!
//! The hostile segment must not touch anyone else's runs on this machine,
//! so the test runs in a mount namespace of its own, with private tmpfs on
//! /dev/shm and /tmp (it is alone in this test binary for that reason).
//! That needs root; elsewhere the test says so and skips. It first shows
//! that the planted segment does break a process that still uses the
//! shared default (an explicit config with iceoryx2's default values),
//! then runs flexlinkd, flexlink-plant and the CLI with no iceoryx2 option.

mod common;

use std::ffi::CString;
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use iceoryx2::prelude::*;

fn mount_tmpfs(target: &str) {
    let (src, fs, dst) = (
        CString::new("tmpfs").unwrap(),
        CString::new("tmpfs").unwrap(),
        CString::new(target).unwrap(),
    );
    // SAFETY: mount(2) with valid C strings; only this process's (new)
    // mount namespace is changed.
    let rc = unsafe {
        libc::mount(
            src.as_ptr(),
            dst.as_ptr(),
            fs.as_ptr(),
            0,
            core::ptr::null(),
        )
    };
    assert_eq!(
        rc,
        0,
        "mount tmpfs on {target}: {}",
        std::io::Error::last_os_error()
    );
}

/// A private mount namespace with empty /dev/shm and /tmp, or `false` if
/// this process may not create one.
fn private_namespace() -> bool {
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return false;
    }
    // SAFETY: unshare(2) and mount(2) change only this process's view of
    // the mounts; "/" is made private first so nothing propagates back.
    unsafe {
        if libc::unshare(libc::CLONE_NEWNS) != 0 {
            return false;
        }
        let root = CString::new("/").unwrap();
        if libc::mount(
            core::ptr::null(),
            root.as_ptr(),
            core::ptr::null(),
            libc::MS_REC | libc::MS_PRIVATE,
            core::ptr::null(),
        ) != 0
        {
            return false;
        }
    }
    mount_tmpfs("/dev/shm");
    mount_tmpfs("/tmp");
    true
}

#[test]
fn a_hostile_global_mgmt_segment_in_the_shared_domain_breaks_nothing() {
    // Build (or find) the binaries, and open them, before the mounts
    // change: a checkout under /tmp (CI's clone may be one) is hidden by
    // the private /tmp, so they are copied into it from the open files.
    let open = |p: std::path::PathBuf| {
        let name = p.file_name().expect("binary name").to_owned();
        (name, std::fs::File::open(&p).expect("open a binary"))
    };
    let bins = [open(cli()), open(daemon()), open(plant())];
    if !private_namespace() {
        eprintln!(
            "SKIPPED: needs root to run in a private mount namespace (a hostile segment in the \
             machine's real /dev/shm would break other users' runs)"
        );
        return;
    }
    let bin_dir = std::path::Path::new("/tmp/flexlink-hostile-bin");
    std::fs::create_dir(bin_dir).unwrap();
    let [cli, daemon, plant] = bins.map(|(name, mut from)| {
        let to = bin_dir.join(name);
        let mut f = std::fs::File::create(&to).unwrap();
        std::io::copy(&mut from, &mut f).unwrap();
        f.set_permissions(std::fs::Permissions::from_mode(0o755))
            .unwrap();
        to
    });
    // The shared default domain's segment, as another user would plant it:
    // find its name by creating it once, then replace it by an empty,
    // world-writable file that belongs to "nobody".
    {
        let _node = NodeBuilder::new()
            .config(&iceoryx2::config::Config::default())
            .create::<ipc::Service>()
            .expect("a node in the (still clean) default domain");
    }
    let segment = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            let n = p.file_name().unwrap().to_string_lossy().into_owned();
            n.starts_with("iox2_") && n.ends_with("global_mgmt")
        })
        .expect("the default domain's global management segment");
    std::fs::remove_file(&segment).unwrap();
    std::fs::write(&segment, b"").unwrap();
    std::fs::set_permissions(&segment, std::fs::Permissions::from_mode(0o666)).unwrap();
    let path = CString::new(segment.to_str().unwrap()).unwrap();
    // SAFETY: chown(2) on a file we just created.
    assert_eq!(unsafe { libc::chown(path.as_ptr(), 65534, 65534) }, 0);

    // The attack works on a process that still uses the shared default.
    let dir = tempfile::tempdir().unwrap();
    let defaults = dir.path().join("iceoryx2-defaults.toml");
    std::fs::write(&defaults, "# iceoryx2's built-in domain\n[global]\n").unwrap();
    let p = prefix("hostile");
    let old = Kid::spawn(
        Command::new(&cli)
            .args([
                "status",
                "--prefix",
                &p,
                "--timeout-ms",
                "200",
                "--iceoryx-config",
            ])
            .arg(&defaults)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(20));
    let old_err = String::from_utf8_lossy(&old.stderr);
    assert!(
        old.status.code() != Some(1) || !old_err.contains("no flexlink controller answers"),
        "the planted segment did not disturb the shared domain: {old_err}"
    );

    // flexlinkd, flexlink-plant and the CLI with no iceoryx2 option.
    let _plant = Kid::spawn(
        Command::new(&plant)
            .args(["--prefix", &p, "--lockstep"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let status = Kid::spawn(
        Command::new(&cli)
            .args(["status", "--prefix", &p, "--timeout-ms", "200"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(60));
    let err = String::from_utf8_lossy(&status.stderr);
    assert_eq!(status.status.code(), Some(1), "{err}");
    assert!(err.contains("no flexlink controller answers"), "{err}");
    let run = Kid::spawn(
        Command::new(&daemon)
            .args(["--prefix", &p, "--lockstep", "--duration", "0.2"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(120));
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{log}");
    assert!(log.contains("lockstep timeouts 0"), "{log}");
}
