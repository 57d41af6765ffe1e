//! [`flexlink::daemon`] in process: the daemon's whole start-up wiring —
//! config → controller, the rings, the recorder, the event logger, the
//! operator bridge, the status publisher and the RT thread — driven
//! without spawning `flexlinkd`, against a synthetic lockstep plant over
//! the real iceoryx2 services; and its refusals of bad input, with the exit
//! codes `flexlinkd` uses.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::{config_with, prefix};
use flexlink::daemon::{self, DaemonOptions};
use flexlink::io::IoError;
use flexlink::io::ipc::{ControlClient, IpcOptions, IpcPlantEndpoint, StatusSubscriber};
use flexlink::protocol::{
    ControlRequest, Measurement, mode, outcome, param, plant_status, request_kind,
};
use flexlink::runtime::LoopShared;

const PERIOD_NS: u64 = 100_000;

/// A plant at rest, out of contact: what a lockstep plant publishes before
/// the tip moves.
fn at_rest(seq: u64, command_seq: u64) -> Measurement {
    Measurement {
        seq,
        stamp_ns: seq * PERIOD_NS,
        command_seq,
        channels: 4,
        status: plant_status::ACTUATORS_ENABLED | plant_status::SIMULATED | plant_status::LOCKSTEP,
        ..Default::default()
    }
}

/// A lockstep plant on its own thread: the first sample once the
/// controller is there, then one sample per command, until `stop`.
/// Returns the number of commands answered.
fn lockstep_plant(prefix: String, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut ep = IpcPlantEndpoint::open(&IpcOptions::new(prefix)).expect("plant endpoint");
        while !ep.controller_connected() {
            if stop.load(Ordering::Relaxed) {
                return 0;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let mut seq = 1;
        ep.publish(&at_rest(seq, 0)).unwrap();
        let mut answered = 0;
        while !stop.load(Ordering::Relaxed) {
            match ep.read_command().unwrap() {
                Some(cmd) => {
                    seq += 1;
                    answered += 1;
                    ep.publish(&at_rest(seq, cmd.seq)).unwrap();
                }
                None => std::thread::yield_now(),
            }
        }
        answered
    })
}

/// Stops the daemon when dropped.
struct StopOnDrop(Arc<LoopShared>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.stop.store(true, Ordering::SeqCst);
    }
}

fn request(client: &mut ControlClient, req: ControlRequest) -> (bool, String, f64) {
    // iceoryx2 connects a new client to the server when the server next
    // looks at its ports: on a loaded machine the first request can find
    // no connection yet (`NotRunning`, nothing was sent to anyone). Such a
    // request is not applied, so it is safe to send again.
    let start = Instant::now();
    let r = loop {
        match client.request(&req, Duration::from_secs(10)) {
            Err(IoError::NotRunning { .. }) if start.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(10));
            }
            other => break other.expect("control reply"),
        }
    };
    (
        r.outcome == outcome::APPLIED,
        r.message().to_string(),
        r.f_d,
    )
}

#[test]
fn daemon_runs_in_process_against_a_lockstep_plant_and_serves_the_operator() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let p = prefix("daemon");
    let opts = DaemonOptions {
        prefix: Some(p.clone()),
        lockstep: true,
        record: Some(rec.clone()),
        ..Default::default()
    };
    let mut loaded = daemon::load_config(&opts).expect("default config");
    assert_eq!(loaded.config.ipc.prefix, p, "--prefix applied");
    // The stand-in plant never moves: a jammed joint, against which the
    // approach PD saturates the drive for good, and the health monitor
    // rightly stops the run (sustained saturation). This test is about the
    // operator's path, so that judgement is off here.
    loaded.config.supervisor.health.saturation_share = 1.0;

    let shared = Arc::new(LoopShared::default());
    let plant_stop = Arc::new(AtomicBool::new(false));
    let plant = lockstep_plant(p.clone(), plant_stop.clone());
    // The operator: what `flexlink set/get/status` do, then a stop as from
    // SIGTERM once it has seen the answers.
    let operator = {
        let shared = shared.clone();
        let p = p.clone();
        std::thread::spawn(move || {
            // Whatever happens here, the daemon stops (a panic included).
            let _stop = StopOnDrop(shared.clone());
            let ipc = IpcOptions::new(p);
            let start = Instant::now();
            let mut client = loop {
                match ControlClient::open(&ipc) {
                    Ok(c) => break c,
                    Err(e) => {
                        if start.elapsed() > Duration::from_secs(60) {
                            panic!("the daemon's control service never appeared: {e}");
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                }
            };
            while shared.progress.load(Ordering::Relaxed) < 1_000 {
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "the loop never ran"
                );
                std::thread::sleep(Duration::from_millis(1));
            }
            let set = request(
                &mut client,
                ControlRequest::set(&[(param::FORCE_DESIRED, 3.0)], 0).unwrap(),
            );
            let get = request(&mut client, ControlRequest::new(request_kind::GET, 0));
            let status = StatusSubscriber::open(&ipc)
                .expect("status service")
                .wait(Duration::from_secs(10))
                .expect("a status sample");
            (set, get, status)
        })
    };

    let done = daemon::run(&opts, loaded, shared.clone());
    shared.stop.store(true, Ordering::SeqCst);
    plant_stop.store(true, Ordering::SeqCst);
    let answered = plant.join().unwrap();
    let (set, get, status) = operator.join().unwrap();
    let done = done.expect("daemon::run");

    assert!(set.0, "set f_d=3 refused: {}", set.1);
    assert!(get.0 && get.2 == 3.0, "get after set: {get:?}");
    assert!(status.cycles > 0, "{status:?}");
    assert_eq!(status.faults, 0, "{status:?}");
    let r = done.report;
    assert!(r.cycles >= 1_000, "{r:?}");
    assert!(answered >= 1_000, "the plant answered {answered} commands");
    assert_eq!(r.faults, 0, "{r:?}");
    assert_eq!(r.mode, mode::STOPPED, "safe outputs on the way out: {r:?}");
    assert_eq!(
        done.stats.summary().period_ns,
        PERIOD_NS,
        "stats of the run"
    );
    let size = std::fs::metadata(&rec).map(|m| m.len()).unwrap_or(0);
    assert!(size > 0, "the recorder wrote {}", rec.display());
}

#[test]
fn daemon_refuses_bad_input_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    // A value out of range: refused while loading, naming the key.
    let cfg = config_with(dir.path(), &[("control.rate_hz", "1e6")]);
    let e = daemon::load_config(&DaemonOptions {
        config: Some(cfg),
        ..Default::default()
    })
    .unwrap_err();
    assert_eq!(e.exit_code(), 2, "{e}");
    assert!(e.message().contains("control.rate_hz"), "{e}");

    // A --rate override is validated like the file.
    let e = daemon::load_config(&DaemonOptions {
        rate: Some(-1.0),
        ..Default::default()
    })
    .unwrap_err();
    assert_eq!(e.exit_code(), 2, "{e}");
    assert!(e.message().contains("control.rate_hz"), "{e}");

    // An unstable force gain: refused before anything opens or moves, for
    // the paper's Eq. 9 (stable below K_pf ≈ 0.39) and for the flexlink law
    // (whose joint rate feedback raises the limit to between 2 and 4).
    let paper = [
        ("control.profile", "\"paper\""),
        ("robustness.enforce", "false"),
        ("control.force.kpf", "0.6"),
    ];
    let flexlink = [("control.force.kpf", "4.0")];
    for (i, edits) in [&paper[..], &flexlink[..]].into_iter().enumerate() {
        let cfg = config_with(dir.path(), edits);
        let opts = DaemonOptions {
            config: Some(cfg),
            prefix: Some(prefix(&format!("daemon-kpf{i}"))),
            lockstep: true,
            // Never waits for a plant, even if the check let it through.
            duration: Some(0.001),
            ..Default::default()
        };
        let loaded = daemon::load_config(&opts).expect("a valid file");
        let e = daemon::run(&opts, loaded, Arc::default()).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{e}");
        assert!(e.message().contains("K_pf"), "{e}");
    }

    // --duration must be positive.
    let opts = DaemonOptions {
        duration: Some(0.0),
        ..Default::default()
    };
    let loaded = daemon::load_config(&opts).unwrap();
    let e = daemon::run(&opts, loaded, Arc::default()).unwrap_err();
    assert_eq!(e.exit_code(), 2, "{e}");
    assert!(e.message().contains("--duration"), "{e}");
}

/// The CPUs a thread of `pid` may run on, by thread name.
fn thread_cpus(pid: u32) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        let status = std::fs::read_to_string(task.path().join("status")).unwrap_or_default();
        let cpus = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap_or("")
            .trim()
            .to_string();
        out.push((comm.trim().to_string(), cpus));
    }
    out
}

/// `rt.housekeeping_cpus` keeps the non-RT threads (logger, recorder, the
/// operator/status thread) off the RT CPU, while the RT thread runs on
/// `rt.cpu`.
#[test]
fn housekeeping_cpus_keep_the_non_rt_threads_off_the_rt_cpu() {
    use std::process::{Command, Stdio};
    let cpus = flexlink::rt::affinity::current();
    if cpus.len() < 2 {
        println!("SKIPPED: needs two CPUs, this process may use {cpus:?}");
        return;
    }
    let (hk, rt) = (cpus[0], cpus[1]);
    let dir = tempfile::tempdir().unwrap();
    let hk_list = format!("[{hk}]");
    let rt_cpu = rt.to_string();
    let cfg = config_with(
        dir.path(),
        &[("rt.housekeeping_cpus", &hk_list), ("rt.cpu", &rt_cpu)],
    );
    let p = prefix("hk");
    let _plant = common::Kid::spawn(
        Command::new(common::plant())
            .args(["--prefix", &p, "--lockstep"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let log = dir.path().join("d.log");
    let d = common::Kid::spawn(
        Command::new(common::daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--lockstep", "--record"])
            .arg(dir.path().join("r.mcap"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    let t = Instant::now();
    while !std::fs::read_to_string(&log).is_ok_and(|s| s.contains("flexlinkd running")) {
        assert!(t.elapsed() < Duration::from_secs(120), "no start-up");
        std::thread::sleep(Duration::from_millis(20));
    }
    let threads = thread_cpus(d.pid() as u32);
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains(&format!("on CPUs [{hk}] (rt.housekeeping_cpus)")),
        "{text}"
    );
    let on = |name: &str| {
        threads
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, c)| c.clone())
            .unwrap_or_else(|| panic!("no thread {name}: {threads:?}"))
    };
    assert_eq!(on("flexlink-rt"), rt.to_string(), "{threads:?}");
    // Thread names as /proc shows them (15 characters).
    for name in ["flexlinkd", "flexlink-events", "flexlink-record", "ctrl-c"] {
        assert_eq!(on(name), hk.to_string(), "{name}: {threads:?}");
    }
}

/// A lockstep plant on its own thread whose output readback (protocol v4)
/// is `readback(command)`, answering every command `answers` times (a
/// second answer one period later, naming the same command).
fn readback_plant(
    prefix: String,
    stop: Arc<AtomicBool>,
    readback: fn(&flexlink::protocol::Command) -> (f64, f64),
    answers: u64,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut ep = IpcPlantEndpoint::open(&IpcOptions::new(prefix)).expect("plant endpoint");
        while !ep.controller_connected() {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let sample = |seq: u64, cmd: Option<&flexlink::protocol::Command>| {
            let mut m = at_rest(seq, cmd.map_or(0, |c| c.seq));
            m.status |= plant_status::READBACK_VALID;
            if let Some(c) = cmd {
                let (t, v) = readback(c);
                m.readback_torque = t;
                m.readback_v_pa[..4].fill(v);
            }
            m
        };
        let mut seq = 1;
        ep.publish(&sample(seq, None)).unwrap();
        while !stop.load(Ordering::Relaxed) {
            match ep.read_command().unwrap() {
                Some(cmd) => {
                    for _ in 0..answers {
                        seq += 1;
                        ep.publish(&sample(seq, Some(&cmd))).unwrap();
                    }
                }
                None => std::thread::yield_now(),
            }
        }
    })
}

/// Runs the daemon in lockstep against `readback_plant` for `cycles`
/// cycles of controller time (lockstep: the same cycles on any machine),
/// and returns its last status and the run's report.
fn run_against(
    tag: &str,
    readback: fn(&flexlink::protocol::Command) -> (f64, f64),
    answers: u64,
    autostart: bool,
    cycles: u64,
) -> (
    flexlink::protocol::ControllerStatus,
    flexlink::runtime::LoopReport,
) {
    let p = prefix(tag);
    let mut opts = DaemonOptions {
        prefix: Some(p.clone()),
        lockstep: true,
        ..Default::default()
    };
    let mut loaded = daemon::load_config(&opts).expect("default config");
    loaded.config.supervisor.autostart = autostart;
    // The stand-in plant never moves (see above).
    loaded.config.supervisor.health.saturation_share = 1.0;
    opts.duration = Some(cycles as f64 / loaded.config.control.rate_hz);
    let shared = Arc::new(LoopShared::default());
    let plant_stop = Arc::new(AtomicBool::new(false));
    let plant = readback_plant(p.clone(), plant_stop.clone(), readback, answers);
    let done = daemon::run(&opts, loaded, shared.clone());
    plant_stop.store(true, Ordering::SeqCst);
    plant.join().unwrap();
    let done = done.expect("daemon::run");
    (done.status.expect("a last status"), done.report)
}

#[test]
fn daemon_latches_a_readback_that_disagrees_and_counts_double_answers() {
    use flexlink::protocol::fault;
    // A driver that keeps 1 N·m on while the controller, idle, commands
    // the safe state: the named fault latches, in Idle too.
    let (status, report) = run_against("daemon-rb-keep", |_| (1.0, 0.0), 1, false, 2_000);
    assert_eq!(report.faults, fault::READBACK, "{report:?}");
    assert_eq!(status.first_fault, fault::READBACK, "{status:?}");
    assert_eq!(
        fault::name(fault::READBACK),
        "output readback disagrees with the command"
    );
    assert!(status.readback_samples > 0, "{status:?}");
    // One that reads back exactly what it is told (enabled: the command;
    // otherwise 0), through an approach: no fault, every sample counted.
    let faithful = |c: &flexlink::protocol::Command| {
        if c.enable == 1 {
            (c.torque, c.v_pa[0])
        } else {
            (0.0, 0.0)
        }
    };
    let (status, report) = run_against("daemon-rb-ok", faithful, 1, true, 2_000);
    assert_eq!(report.faults, 0, "{report:?}");
    assert!(status.readback_samples >= 1_000, "{status:?}");
    assert_eq!(
        (status.link_double_answers, status.link_repeated_stamps),
        (0, 0),
        "{status:?}"
    );
    // Two answers to every command: counted (and reported in the status).
    let (status, _) = run_against("daemon-rb-twice", faithful, 2, false, 1_000);
    assert!(status.link_double_answers >= 500, "{status:?}");
}
