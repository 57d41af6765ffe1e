//! Every flexlink process uses the user's private iceoryx2 domain by
//! default (issue 12.5), and loads its config explicitly, so that no CLI
//! call prints iceoryx2's "No config file was loaded" warning (12.8).

mod common;

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use iceoryx2::prelude::*;

#[test]
fn cli_calls_print_no_iceoryx2_warning() {
    for args in [
        &["status", "--timeout-ms", "200"][..],
        &["get", "--timeout-ms", "200"][..],
        &["ipc-config"][..],
    ] {
        let p = prefix("quiet");
        let o = Command::new(cli())
            .args(args)
            .args(if args[0] == "ipc-config" {
                vec![]
            } else {
                vec!["--prefix", &p]
            })
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !err.contains("No config file was loaded") && !err.contains("WARN"),
            "flexlink {args:?} printed: {err}"
        );
    }
}

/// `[global]` of a config file, as (root-path, prefix).
fn domain_of(file: &std::path::Path) -> (String, String) {
    let t: toml::Table = std::fs::read_to_string(file).unwrap().parse().unwrap();
    let g = t["global"].as_table().unwrap();
    (
        g["root-path"].as_str().unwrap().to_string(),
        g["prefix"].as_str().unwrap().to_string(),
    )
}

#[test]
fn the_default_domain_is_private_to_the_user() {
    let o = Command::new(cli()).arg("ipc-config").output().unwrap();
    assert!(o.status.success());
    let file = std::path::PathBuf::from(String::from_utf8_lossy(&o.stdout).trim());
    // SAFETY: geteuid(2) has no preconditions.
    let uid = unsafe { libc::geteuid() };
    let dir = file.parent().unwrap();
    for (path, mode_mask) in [(&file, 0o077), (&dir.to_path_buf(), 0o022)] {
        let m = std::fs::symlink_metadata(path).unwrap();
        assert_eq!(m.uid(), uid, "{} belongs to another user", path.display());
        assert_eq!(
            m.permissions().mode() & mode_mask,
            0,
            "{} is open to others",
            path.display()
        );
    }
    let (root, iox_prefix) = domain_of(&file);
    assert!(root.starts_with(&format!("{}/", dir.display())), "{root}");
    assert!(
        iox_prefix.starts_with("flexlink_")
            && iox_prefix.len() == "flexlink_".len() + 17
            && iox_prefix.ends_with('_'),
        "{iox_prefix}: expected flexlink_<16 random hex digits>_"
    );
    assert_ne!(iox_prefix, "iox2_");

    // A plant started with no --iceoryx-config serves in that domain, and
    // not in iceoryx2's shared built-in one.
    let p = prefix("private");
    let _plant = Kid::spawn(
        Command::new(plant())
            .args(["--prefix", &p, "--lockstep"])
            .stderr(Stdio::null()),
    );
    wait_for_driver(&p, Duration::from_secs(60));
    let has = |config: &iceoryx2::config::Config| {
        let mut found = false;
        let _ = ipc::Service::list(config, |d| {
            found |= d.static_details.name().to_string() == format!("{p}/measurement");
            CallbackProgression::Continue
        });
        found
    };
    let private = flexlink::io::ipc::IpcOptions::new(&p)
        .load_config()
        .unwrap();
    assert!(has(&private), "not in the private domain");
    assert!(
        !has(&iceoryx2::config::Config::default()),
        "the plant created its services in iceoryx2's shared default domain"
    );
    // The domain's global management segment (iceoryx2 makes it
    // world-writable) is owner-only.
    let segments: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.starts_with(&iox_prefix) && n.ends_with("global_mgmt")
        })
        .collect();
    assert!(!segments.is_empty(), "no global management segment");
    for s in segments {
        let mode = s.metadata().unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{:?} is mode {mode:o}", s.path());
    }
}

/// Writes `<dir>/<name>.toml`, an iceoryx2 config of a domain of its own:
/// root `<dir>/iox/`, a prefix unique to this test process.
fn explicit_domain(dir: &std::path::Path, name: &str) -> std::path::PathBuf {
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(
        &file,
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"flexlink_{name}_{}_\"\n",
            dir.join("iox").display(),
            std::process::id()
        ),
    )
    .unwrap();
    file
}

#[test]
fn an_explicit_config_or_the_environment_names_another_domain() {
    let dir = tempfile::tempdir().unwrap();
    let shared = explicit_domain(dir.path(), "shared");
    // The environment variable points every process at the file (the way
    // to share a domain on purpose); the CLI says which file it uses.
    let o = Command::new(cli())
        .arg("ipc-config")
        .env("FLEXLINK_ICEORYX_CONFIG", &shared)
        .output()
        .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        shared.to_str().unwrap()
    );
    let p = prefix("shared");
    let _plant = Kid::spawn(
        Command::new(plant())
            .args(["--prefix", &p, "--lockstep"])
            .env("FLEXLINK_ICEORYX_CONFIG", &shared)
            .stderr(Stdio::null()),
    );
    // A controller in the shared domain finds it and runs its 50 ms.
    let o = Kid::spawn(
        Command::new(daemon())
            .args(["--prefix", &p, "--lockstep", "--duration", "0.05"])
            .env("FLEXLINK_ICEORYX_CONFIG", &shared)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(120));
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("lockstep timeouts 0"), "{log}");
    // It is not in the private domain.
    let private = flexlink::io::ipc::IpcOptions::new(&p)
        .load_config()
        .unwrap();
    let mut found = false;
    let _ = ipc::Service::list(&private, |d| {
        found |= d.static_details.name().to_string() == format!("{p}/measurement");
        CallbackProgression::Continue
    });
    assert!(
        !found,
        "the shared-domain plant shows in the private domain"
    );
}

/// The `--help` of both binaries says what the test above shows: without
/// `--iceoryx-config`, `$FLEXLINK_ICEORYX_CONFIG` names the domain, else the
/// user's private one (it once said "iceoryx2 reads no env variable").
#[test]
fn the_help_says_where_the_domain_comes_from() {
    for bin in [daemon(), plant()] {
        let o = Command::new(&bin).arg("--help").output().unwrap();
        assert!(o.status.success(), "{} --help", bin.display());
        let help = String::from_utf8_lossy(&o.stdout);
        let option = help
            .split("--iceoryx-config")
            .nth(1)
            .and_then(|rest| rest.split("\n  -").next())
            .unwrap_or_else(|| panic!("{}: no --iceoryx-config in\n{help}", bin.display()));
        let option = option.split_whitespace().collect::<Vec<_>>().join(" ");
        for needed in [
            "$FLEXLINK_ICEORYX_CONFIG",
            "private domain",
            "flexlink ipc-config",
        ] {
            assert!(
                option.contains(needed),
                "{} --help, --iceoryx-config: no {needed:?} in {option:?}",
                bin.display()
            );
        }
        assert!(!help.contains("no env variable"), "{help}");
    }
}

/// The `*.node_monitor` files under a domain's `nodes/` directory: one per
/// node that iceoryx2 still knows, alive or dead.
fn node_monitors(nodes: &std::path::Path) -> Vec<String> {
    std::fs::read_dir(nodes)
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".node_monitor"))
                .collect()
        })
        .unwrap_or_default()
}

/// Kills a fake-hardware driver with SIGKILL in the domain of `config`
/// and deletes its node's details file, the state a process leaves when it
/// is killed while its node is being created or cleaned up. iceoryx2 0.10
/// cleans such a node with its *global* config, not with the one it was
/// listed under.
fn leave_a_dead_node_without_details(config: &std::path::Path, nodes: &std::path::Path) {
    let p = prefix("dead");
    // Killed only once it is fully up (it logs its start line after its
    // node and services exist), so that exactly one dead node is left.
    let log_path = config.with_file_name(format!("{p}.log"));
    let mut kid = Kid::spawn(
        Command::new(driver_example("fake_hardware"))
            .args(["--prefix", &p, "--lockstep"])
            .env("FLEXLINK_ICEORYX_CONFIG", config)
            .stderr(std::fs::File::create(&log_path).unwrap()),
    );
    let details = || -> Vec<std::path::PathBuf> {
        std::fs::read_dir(nodes)
            .map(|d| {
                d.flatten()
                    .filter(|e| e.path().is_dir())
                    .flat_map(|e| std::fs::read_dir(e.path()).into_iter().flatten().flatten())
                    .map(|e| e.path())
                    .filter(|p| p.to_string_lossy().ends_with("node.details"))
                    .collect()
            })
            .unwrap_or_default()
    };
    let up = || std::fs::read_to_string(&log_path).is_ok_and(|l| l.contains("fake hardware on"));
    let start = std::time::Instant::now();
    while !up() && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        up(),
        "fake_hardware did not start: {}",
        std::fs::read_to_string(&log_path).unwrap_or_default()
    );
    kid.signal(libc::SIGKILL);
    kid.wait(Duration::from_secs(10)).expect("the driver died");
    let files = details();
    assert!(!files.is_empty(), "the driver's node never appeared");
    for f in files {
        std::fs::remove_file(f).unwrap();
    }
    assert_eq!(node_monitors(nodes).len(), 1, "one dead node is left");
}

#[test]
fn a_dead_node_without_details_is_cleaned_quietly_by_rust_and_python() {
    let dir = tempfile::tempdir().unwrap();
    let config = explicit_domain(dir.path(), "dead");
    let nodes = dir.path().join("iox").join("nodes");

    // The CLI cleans it, in the right domain, without iceoryx2's warning.
    leave_a_dead_node_without_details(&config, &nodes);
    let o = Command::new(cli())
        .args([
            "status",
            "--timeout-ms",
            "200",
            "--prefix",
            &prefix("dead-cli"),
        ])
        .env("FLEXLINK_ICEORYX_CONFIG", &config)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !err.contains("No config file was loaded") && !err.contains("WARN"),
        "flexlink status printed: {err}"
    );
    assert!(
        node_monitors(&nodes).is_empty(),
        "the dead node is still there after flexlink status: {:?}",
        node_monitors(&nodes)
    );

    // So does the Python example driver, which must come up regardless.
    let Some(script) = python_driver() else {
        return;
    };
    leave_a_dead_node_without_details(&config, &nodes);
    let log_path = dir.path().join("python.log");
    let p = prefix("dead-py");
    let mut py = Kid::spawn(
        Command::new("python3")
            .arg(&script)
            .args(["--prefix", &p, "--lockstep"])
            .env("FLEXLINK_ICEORYX_CONFIG", &config)
            .stderr(std::fs::File::create(&log_path).unwrap()),
    );
    let start = std::time::Instant::now();
    let mut log = String::new();
    while start.elapsed() < Duration::from_secs(60) {
        log = std::fs::read_to_string(&log_path).unwrap_or_default();
        let exited =
            py.0.as_mut()
                .is_some_and(|c| matches!(c.try_wait(), Ok(Some(_))));
        if log.contains("lockstep at") || exited {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        log.contains("lockstep at") && !log.contains("Traceback"),
        "the Python driver did not come up: {log}"
    );
    // Its own node is the only one left.
    assert_eq!(node_monitors(&nodes).len(), 1, "{log}");
    py.signal(libc::SIGTERM);
    py.wait(Duration::from_secs(10));
}
