//! Checks of the lab deployment in `deploy/`: the installer, the systemd units
//! and the shipped iceoryx2 configuration.
//!
//! The deployment is files, not code, and each of them can break without a
//! word. An installer that is not idempotent overwrites a tuned lab config. A
//! unit with a misspelt key is loaded with that line silently ignored. An
//! iceoryx2 key that iceoryx2 does not know is dropped without a warning, and
//! the controller and plant then end up in different iceoryx2 "worlds".
//! These tests catch those failures without root and without the real daemons.
//! `install.sh` runs against dummy executables in a temporary install root
//! (`--no-user`). `systemd-analyze verify` checks the units. The iceoryx2
//! config is parsed by iceoryx2 itself, and the permissions of the segments
//! it creates are checked.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use iceoryx2::prelude::{FileName, FilePath, NodeBuilder, Path as IoxPath, SemanticString, ipc};

/// The binaries `install.sh` installs.
const BINARIES: [&str; 3] = ["flexlinkd", "flexlink-plant", "flexlink"];

/// The two unit files in `deploy/`.
const UNITS: [&str; 2] = ["flexlinkd.service", "flexlink-plant.service"];

/// (file in the repository, path below the install root, mode) of every file
/// that `install.sh` installs, apart from the binaries.
const INSTALLED_FILES: [(&str, &str, u32); 8] = [
    ("config/default.toml", "etc/flexlink/default.toml", 0o644),
    ("config/gains.toml", "etc/flexlink/gains.toml", 0o644),
    (
        "config/gains-flexlink.toml",
        "etc/flexlink/gains-flexlink.toml",
        0o644,
    ),
    ("deploy/iceoryx2.toml", "etc/flexlink/iceoryx2.toml", 0o644),
    (
        "deploy/flexlinkd.service",
        "etc/systemd/system/flexlinkd.service",
        0o644,
    ),
    (
        "deploy/flexlink-plant.service",
        "etc/systemd/system/flexlink-plant.service",
        0o644,
    ),
    (
        "deploy/60-flexlink-cpu-dma-latency.rules",
        "etc/udev/rules.d/60-flexlink-cpu-dma-latency.rules",
        0o644,
    ),
    (
        "deploy/README.md",
        "usr/local/share/doc/flexlink/README.md",
        0o644,
    ),
];

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &Path) -> Vec<u8> {
    fs::read(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

fn read_text(path: &Path) -> String {
    String::from_utf8(read(path)).unwrap_or_else(|e| panic!("{} is not UTF-8: {e}", path.display()))
}

fn mode(path: &Path) -> u32 {
    fs::symlink_metadata(path)
        .unwrap_or_else(|e| panic!("cannot stat {}: {e}", path.display()))
        .permissions()
        .mode()
        & 0o7777
}

/// A directory below the system temp dir, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let path = std::env::temp_dir().join(format!(
            "flexlink-deploy-{tag}-{}-{nanos}",
            std::process::id()
        ));
        let _ = fs::remove_dir_all(&path);
        fs::create_dir_all(&path).unwrap();
        Self(path)
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// Writes executable stand-ins for the three binaries into `dir`; each prints
/// its name, so that the installed copies can be told apart.
fn dummy_binaries(dir: &Path) {
    fs::create_dir_all(dir).unwrap();
    for bin in BINARIES {
        let path = dir.join(bin);
        fs::write(&path, format!("#!/bin/sh\necho 'dummy {bin}'\n")).unwrap();
        fs::set_permissions(&path, fs::Permissions::from_mode(0o755)).unwrap();
    }
}

/// Runs `deploy/install.sh` (through its shebang, so its executable bit is
/// tested too) with `args`.
fn install(args: &[&str]) -> Output {
    Command::new(repo().join("deploy/install.sh"))
        .args(args)
        .output()
        .expect("deploy/install.sh must be executable")
}

fn install_into(root: &Path, bin_dir: &Path) -> Output {
    install(&[
        "--prefix",
        root.to_str().unwrap(),
        "--no-user",
        "--bin-dir",
        bin_dir.to_str().unwrap(),
    ])
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn assert_success(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: install.sh failed with {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        stdout(out),
        stderr(out)
    );
}

/// Every file and directory below `root`: its mode and, for files, content.
fn snapshot(root: &Path) -> BTreeMap<PathBuf, (u32, Option<Vec<u8>>)> {
    fn walk(root: &Path, dir: &Path, into: &mut BTreeMap<PathBuf, (u32, Option<Vec<u8>>)>) {
        let mut entries: Vec<_> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for path in entries {
            let rel = path.strip_prefix(root).unwrap().to_path_buf();
            if path.is_dir() {
                into.insert(rel, (mode(&path), None));
                walk(root, &path, into);
            } else {
                into.insert(rel, (mode(&path), Some(read(&path))));
            }
        }
    }
    let mut map = BTreeMap::new();
    walk(root, root, &mut map);
    map
}

/// Checks that `root` holds a complete, unedited installation.
fn assert_complete_install(root: &Path) {
    for bin in BINARIES {
        let path = root.join("usr/local/bin").join(bin);
        assert!(path.is_file(), "{} was not installed", path.display());
        assert_eq!(mode(&path), 0o755, "{} must be 0755", path.display());
        let text = read_text(&path);
        assert!(
            text.contains(&format!("dummy {bin}")),
            "{} is not the binary from --bin-dir: {text:?}",
            path.display()
        );
    }
    for (src, dest, want_mode) in INSTALLED_FILES {
        let path = root.join(dest);
        assert!(path.is_file(), "{dest} was not installed");
        assert_eq!(
            read(&path),
            read(&repo().join(src)),
            "{dest} differs from {src}"
        );
        assert_eq!(mode(&path), want_mode, "{dest} has mode {:o}", mode(&path));
    }
}

#[test]
fn install_twice_gives_the_full_tree_and_changes_nothing_the_second_time() {
    let tmp = TempDir::new("twice");
    let bins = tmp.path().join("bin");
    let root = tmp.path().join("root");
    dummy_binaries(&bins);

    let first = install_into(&root, &bins);
    assert_success(&first, "first run");
    assert_complete_install(&root);
    let text = stdout(&first);
    for hint in [
        "systemctl daemon-reload",
        "systemctl enable --now flexlinkd.service",
        "journalctl -u flexlinkd.service",
    ] {
        assert!(
            text.contains(hint),
            "the output must tell `{hint}`:\n{text}"
        );
    }
    let after_first = snapshot(&root);

    let second = install_into(&root, &bins);
    assert_success(&second, "second run");
    assert!(
        stdout(&second).contains("Nothing to change"),
        "the second run must report that nothing changed:\n{}",
        stdout(&second)
    );
    assert_eq!(
        snapshot(&root),
        after_first,
        "the second run changed the installed tree"
    );
}

#[test]
fn a_locally_edited_config_is_kept_and_the_shipped_one_goes_to_dist() {
    let tmp = TempDir::new("edited");
    let bins = tmp.path().join("bin");
    let root = tmp.path().join("root");
    dummy_binaries(&bins);
    assert_success(&install_into(&root, &bins), "first run");

    let config = root.join("etc/flexlink/default.toml");
    let dist = root.join("etc/flexlink/default.toml.dist");
    let mut edited = read(&config);
    edited.extend_from_slice(b"# tuned on the lab PC: rt.cpu = 3\n");
    fs::write(&config, &edited).unwrap();

    let out = install_into(&root, &bins);
    assert_success(&out, "run over an edited config");
    assert_eq!(read(&config), edited, "the local edit was overwritten");
    assert_eq!(
        read(&dist),
        read(&repo().join("config/default.toml")),
        "default.toml.dist must hold the shipped config"
    );
    assert!(
        stdout(&out).contains("default.toml.dist"),
        "the output must say where the shipped config went:\n{}",
        stdout(&out)
    );

    // Still idempotent with the edit in place.
    let before = snapshot(&root);
    assert_success(&install_into(&root, &bins), "second run over the edit");
    assert_eq!(snapshot(&root), before, "a further run changed the tree");

    // Once the local file matches the shipped one again, the .dist is stale.
    fs::write(&config, read(&repo().join("config/default.toml"))).unwrap();
    assert_success(&install_into(&root, &bins), "run after merging");
    assert!(!dist.exists(), "a stale default.toml.dist was left behind");
    assert_complete_install(&root);
}

#[test]
fn an_unedited_config_from_an_earlier_release_is_updated() {
    let tmp = TempDir::new("upgrade");
    let bins = tmp.path().join("bin");
    let root = tmp.path().join("root");
    dummy_binaries(&bins);
    assert_success(&install_into(&root, &bins), "first run");

    // Pretend an earlier release shipped other gains: the installed file and
    // the installer's reference copy of what it shipped both hold them.
    let old = b"# gains of an earlier release\n";
    let gains = root.join("etc/flexlink/gains.toml");
    fs::write(&gains, old).unwrap();
    fs::write(
        root.join("usr/local/share/flexlink/dist/etc/flexlink/gains.toml"),
        old,
    )
    .unwrap();

    let out = install_into(&root, &bins);
    assert_success(&out, "upgrade run");
    assert_eq!(
        read(&gains),
        read(&repo().join("config/gains.toml")),
        "an unedited old config must be updated"
    );
    assert!(
        !root.join("etc/flexlink/gains.toml.dist").exists(),
        "an update needs no .dist"
    );
    assert!(stdout(&out).contains("updated"), "{}", stdout(&out));
}

#[test]
fn missing_binaries_fail_with_the_build_command() {
    let tmp = TempDir::new("missing");
    let bins = tmp.path().join("bin");
    let root = tmp.path().join("root");
    dummy_binaries(&bins);
    fs::remove_file(bins.join("flexlink-plant")).unwrap();

    let out = install_into(&root, &bins);
    assert!(
        !out.status.success(),
        "install.sh must fail without binaries"
    );
    let err = stderr(&out);
    assert!(
        err.contains("cargo build --release --workspace"),
        "the error must say how to build: {err}"
    );
    assert!(
        err.contains("flexlink-plant"),
        "the error must name the missing binary: {err}"
    );
    assert!(!root.exists(), "a failed run must not start installing");
}

#[test]
fn help_and_bad_arguments() {
    let help = install(&["--help"]);
    assert_success(&help, "--help");
    for option in ["--prefix", "--bin-dir", "--no-user", "--help"] {
        assert!(
            stdout(&help).contains(option),
            "--help must document {option}"
        );
    }
    let bad = install(&["--no-such-option"]);
    assert_eq!(
        bad.status.code(),
        Some(2),
        "an unknown option is a usage error"
    );
    assert!(stderr(&bad).contains("--no-such-option"));
}

/// The `key=value` settings of a unit file (all sections), in file order.
fn unit_settings(unit: &str) -> Vec<(String, String)> {
    read_text(&repo().join("deploy").join(unit))
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#') && !l.starts_with(';'))
        .filter(|l| !l.starts_with('['))
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
        .collect()
}

fn setting(settings: &[(String, String)], key: &str) -> Option<String> {
    settings
        .iter()
        .rev()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.clone())
}

#[test]
fn units_match_the_installed_tree_and_the_configs() {
    let tmp = TempDir::new("units");
    let bins = tmp.path().join("bin");
    let root = tmp.path().join("root");
    dummy_binaries(&bins);
    assert_success(&install_into(&root, &bins), "install");

    let iceoryx: toml::Table = read_text(&repo().join("deploy/iceoryx2.toml"))
        .parse()
        .unwrap();
    let root_path = iceoryx["global"]["root-path"].as_str().unwrap().to_owned();
    let flexlink: toml::Table = read_text(&repo().join("config/default.toml"))
        .parse()
        .unwrap();
    let rt_priority = flexlink["rt"]["priority"].as_integer().unwrap();

    for unit in UNITS {
        let s = unit_settings(unit);
        let get = |key: &str| setting(&s, key).unwrap_or_else(|| panic!("{unit}: no {key}="));

        // Every absolute path on the command line is something install.sh
        // put in place.
        let exec = get("ExecStart");
        let paths: Vec<&str> = exec
            .split_whitespace()
            .filter(|w| w.starts_with('/'))
            .collect();
        assert!(
            paths.len() >= 3,
            "{unit}: ExecStart names a binary and two configs: {exec}"
        );
        for p in &paths {
            assert!(
                root.join(p.trim_start_matches('/')).is_file(),
                "{unit}: ExecStart names {p}, which install.sh does not install"
            );
        }
        assert!(
            exec.contains("--iceoryx-config /etc/flexlink/iceoryx2.toml"),
            "{unit}: the daemon must be pointed at the shipped iceoryx2 config"
        );

        // iceoryx2's root path lives in the directory that systemd creates
        // for, and shares between, both units.
        let runtime_dir = get("RuntimeDirectory");
        assert!(
            root_path.starts_with(&format!("/run/{runtime_dir}/")),
            "{unit}: iceoryx2 root-path {root_path} is not below RuntimeDirectory=/run/{runtime_dir}"
        );
        assert_eq!(
            get("RuntimeDirectoryPreserve"),
            "yes",
            "{unit}: the peer still needs /run/{runtime_dir}"
        );

        // The RT limits let the configured SCHED_FIFO priority and mlockall through.
        let rtprio: i64 = get("LimitRTPRIO").parse().unwrap();
        assert!(
            rtprio >= rt_priority,
            "{unit}: LimitRTPRIO={rtprio} is below rt.priority = {rt_priority}"
        );
        assert_eq!(get("LimitMEMLOCK"), "infinity", "{unit}");
        assert!(!get("CPUAffinity").is_empty(), "{unit}");

        // What the daemons and iceoryx2 rely on.
        for (key, want) in [
            ("Type", "notify"),
            ("NotifyAccess", "main"),
            ("Restart", "on-failure"),
            ("User", "flexlink"),
            ("Group", "flexlink"),
            ("RemoveIPC", "no"),
            ("PrivateTmp", "no"),
            ("ProtectSystem", "strict"),
            ("NoNewPrivileges", "yes"),
            ("RestrictRealtime", "no"),
        ] {
            assert_eq!(get(key), want, "{unit}: {key}=");
        }
        assert!(
            get("WatchdogSec").ends_with('s'),
            "{unit}: WatchdogSec= needs a unit"
        );
        assert!(
            get("ReadWritePaths")
                .split_whitespace()
                .any(|p| p == "/dev/shm"),
            "{unit}: /dev/shm must stay writable for iceoryx2"
        );
        assert!(
            setting(&s, "DynamicUser").is_none(),
            "{unit}: DynamicUser= implies RemoveIPC=yes"
        );
        assert!(
            setting(&s, "CPUSchedulingPolicy").is_none(),
            "{unit}: CPUSchedulingPolicy= would make every thread FIFO"
        );
    }

    let daemon = unit_settings("flexlinkd.service");
    assert_eq!(
        setting(&daemon, "After").as_deref(),
        Some("flexlink-plant.service")
    );
    assert_eq!(
        setting(&daemon, "Wants").as_deref(),
        Some("flexlink-plant.service")
    );
    assert_eq!(
        setting(&daemon, "StateDirectory").as_deref(),
        Some("flexlink")
    );
}

/// Lines of `systemd-analyze verify` output that concern our units.
fn verify_complaints(output: &str, markers: &[&str]) -> Vec<String> {
    output
        .lines()
        .filter(|l| markers.iter().any(|m| l.contains(m)))
        .map(str::to_owned)
        .collect()
}

fn systemd_analyze_verify(units: &[PathBuf]) -> (bool, String) {
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg("--man=no")
        .args(units)
        .output()
        .expect("systemd-analyze was found but could not be run");
    let mut text = stdout(&out);
    text.push_str(&stderr(&out));
    (out.status.success(), text)
}

#[test]
fn systemd_analyze_verify_accepts_both_units() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        let msg = "systemd-analyze not found: the unit files were NOT verified. \
                   Install it with `apt-get install -y systemd`.";
        // Straight to the stderr handle: the test harness captures eprintln!
        // of a passing test, and this note must be seen.
        let _ = writeln!(std::io::stderr(), "\n*** NOTE: {msg} ***\n");
        assert!(
            std::env::var_os("CI").is_none(),
            "{msg} CI must verify the units."
        );
        return;
    }

    let tmp = TempDir::new("verify");
    let bins = tmp.path().join("bin");
    let root = tmp.path().join("root");
    dummy_binaries(&bins);
    assert_success(&install_into(&root, &bins), "install");

    // `verify` rejects a unit whose ExecStart= binary does not exist, and
    // /usr/local/bin/flexlinkd does not exist on a build machine. `verify
    // --root=` is no way out: it also wants the whole systemd unit tree
    // (sysinit.target, ...) inside the root. So verify copies of the
    // installed units in which /usr/local/bin/ points at the installed
    // dummies. Nothing else changes, and the config paths after the binary
    // are arguments, which verify does not check.
    let verify_dir = tmp.path().join("verify");
    fs::create_dir_all(&verify_dir).unwrap();
    let bin_prefix = format!("ExecStart={}/usr/local/bin/", root.display());
    let mut copies = Vec::new();
    for unit in UNITS {
        let installed = read_text(&root.join("etc/systemd/system").join(unit));
        let rewritten = installed.replace("ExecStart=/usr/local/bin/", &bin_prefix);
        assert_eq!(
            rewritten.matches(&bin_prefix).count(),
            1,
            "{unit}: expected exactly one ExecStart=/usr/local/bin/… line"
        );
        let copy = verify_dir.join(unit);
        fs::write(&copy, rewritten).unwrap();
        copies.push(copy);
    }

    let markers = [UNITS[0], UNITS[1], verify_dir.to_str().unwrap()];
    let (ok, text) = systemd_analyze_verify(&copies);
    let complaints = verify_complaints(&text, &markers);
    assert!(
        ok && complaints.is_empty(),
        "systemd-analyze verify rejected the units:\n{text}"
    );
    let other: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    if !other.is_empty() {
        eprintln!(
            "systemd-analyze verify, about units other than ours:\n{}",
            other.join("\n")
        );
    }

    // The check must be able to fail: verify keeps exit status 0 for an
    // unknown key, so only its output shows the mistake. A copy with one
    // misspelt key must be caught by the same filter.
    let broken = verify_dir.join("flexlinkd.service");
    let text_ok = read_text(&broken);
    fs::write(
        &broken,
        text_ok.replacen("[Service]\n", "[Service]\nWatchdogSecs=2s\n", 1),
    )
    .unwrap();
    let (_, text) = systemd_analyze_verify(&copies);
    assert!(
        !verify_complaints(&text, &markers).is_empty(),
        "a misspelt key went unnoticed; systemd-analyze said:\n{text}"
    );
}

/// Every key path (`a.b.c`) of a TOML table that is absent from `known`.
fn unknown_keys(ours: &toml::Table, known: &toml::Table, at: &str) -> Vec<String> {
    let mut unknown = Vec::new();
    for (key, value) in ours {
        let path = if at.is_empty() {
            key.clone()
        } else {
            format!("{at}.{key}")
        };
        match (value, known.get(key)) {
            (_, None) => unknown.push(path),
            (toml::Value::Table(ours), Some(toml::Value::Table(known))) => {
                unknown.extend(unknown_keys(ours, known, &path))
            }
            (toml::Value::Table(_), Some(_)) => unknown.push(path),
            _ => {}
        }
    }
    unknown
}

fn shipped_iceoryx_config() -> iceoryx2::config::Config {
    let path = repo().join("deploy/iceoryx2.toml");
    let file = FilePath::new(path.to_str().unwrap().as_bytes()).unwrap();
    iceoryx2::config::Config::from_file(&file).expect("iceoryx2 must load deploy/iceoryx2.toml")
}

#[test]
fn the_iceoryx2_config_uses_only_known_keys_and_parses_as_meant() {
    // iceoryx2 ignores unknown keys. Compare ours with every key that its
    // Config has (serialised from the defaults).
    let ours: toml::Table = read_text(&repo().join("deploy/iceoryx2.toml"))
        .parse()
        .unwrap();
    let known = match toml::Value::try_from(iceoryx2::config::Config::default()).unwrap() {
        toml::Value::Table(t) => t,
        other => panic!("iceoryx2's Config serialised to {other:?}"),
    };
    let unknown = unknown_keys(&ours, &known, "");
    assert!(
        unknown.is_empty(),
        "keys in deploy/iceoryx2.toml that iceoryx2 0.10 does not know (it ignores them): {unknown:?}"
    );

    let cfg = shipped_iceoryx_config();
    assert_eq!(
        *cfg.global.root_path(),
        IoxPath::new(b"/run/flexlink/iceoryx2/").unwrap()
    );
    assert_eq!(cfg.global.prefix, FileName::new(b"flexlink_").unwrap());
    assert!(cfg.global.node.cleanup_dead_nodes_on_creation);
    assert!(cfg.global.node.cleanup_dead_nodes_on_destruction);
    assert!(cfg.global.service.cleanup_dead_nodes_on_open);
    // The moved world really differs from iceoryx2's default one.
    let default = iceoryx2::config::Config::default();
    assert_ne!(cfg.global.root_path(), default.global.root_path());
    assert_ne!(cfg.global.prefix, default.global.prefix);
}

#[test]
fn iceoryx2_segments_and_files_are_private_to_the_user() {
    // The shipped config, with the root path moved into a temp dir and a
    // prefix of its own, so that this test cannot meet a running deployment.
    let tmp = TempDir::new("iox");
    let prefix = format!("flxdeploytest{}_", std::process::id());
    let _cleanup = ShmCleanup(prefix.clone());
    let mut cfg = shipped_iceoryx_config();
    let root = tmp.path().join("iceoryx2/");
    cfg.global
        .set_root_path(&IoxPath::new(format!("{}/", root.display()).as_bytes()).unwrap());
    cfg.global.prefix = FileName::new(prefix.as_bytes()).unwrap();

    let node = NodeBuilder::new()
        .config(&cfg)
        .create::<ipc::Service>()
        .unwrap();
    let name = format!("flexlink-deploy-test/{}", std::process::id());
    let service = node
        .service_builder(&name.as_str().try_into().unwrap())
        .publish_subscribe::<u64>()
        .open_or_create()
        .unwrap();
    let publisher = service.publisher_builder().create().unwrap();
    let subscriber = service.subscriber_builder().create().unwrap();
    publisher
        .loan_uninit()
        .unwrap()
        .write_payload(42)
        .send()
        .unwrap();
    let sample = subscriber
        .receive()
        .unwrap()
        .expect("the sample must arrive");
    assert_eq!(*sample, 42);
    drop(sample);

    // Shared memory: shm_open segments carry the configured prefix and are
    // owner-only. The dev_permissions feature would make them 0666. The one
    // exception is by iceoryx2 0.10's design: the domain's global management
    // segment (only a node counter, see deploy/README.md) is created 0666 so
    // that every user's nodes can count in it.
    let global_mgmt_suffix = cfg.global.node.global_mgmt_suffix.to_string();
    let segments: Vec<PathBuf> = fs::read_dir("/dev/shm")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(&prefix))
        })
        .collect();
    let (global_mgmt, private): (Vec<&PathBuf>, Vec<&PathBuf>) = segments
        .iter()
        .partition(|p| p.to_string_lossy().ends_with(&global_mgmt_suffix));
    assert!(
        private.len() >= 2,
        "expected the service's segments in /dev/shm with prefix {prefix}, found {segments:?}"
    );
    for seg in &private {
        assert_eq!(
            mode(seg) & 0o077,
            0,
            "{} is accessible to group or others (mode {:o})",
            seg.display(),
            mode(seg)
        );
    }
    assert!(
        global_mgmt.len() <= 1,
        "more than one global management segment: {global_mgmt:?}"
    );

    // Files below the root path: owner-only files and sockets; no directory
    // writable by group or others.
    let mut stack = vec![root.clone()];
    let mut files = 0;
    while let Some(dir) = stack.pop() {
        assert_eq!(
            mode(&dir) & 0o022,
            0,
            "{} is writable by group or others (mode {:o})",
            dir.display(),
            mode(&dir)
        );
        for entry in fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let kind = fs::symlink_metadata(&path).unwrap().file_type();
            if kind.is_dir() {
                stack.push(path);
            } else if kind.is_file() || kind.is_socket() {
                files += 1;
                assert_eq!(
                    mode(&path) & 0o077,
                    0,
                    "{} is accessible to group or others (mode {:o})",
                    path.display(),
                    mode(&path)
                );
            }
        }
    }
    assert!(
        files > 0,
        "iceoryx2 created no files below {}",
        root.display()
    );
}

/// Removes this test's `/dev/shm` entries when dropped, also after a failed
/// assertion. The global management segment is never removed by iceoryx2
/// (it outlives every node by design).
struct ShmCleanup(String);

impl Drop for ShmCleanup {
    fn drop(&mut self) {
        let Ok(entries) = fs::read_dir("/dev/shm") else {
            return;
        };
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&self.0) {
                let _ = fs::remove_file(entry.path());
            }
        }
    }
}
