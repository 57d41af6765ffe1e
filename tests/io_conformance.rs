//! The plant-link conformance suite run against both backends, plus the
//! iceoryx2-specific behaviour: single instance, restart after `kill -9`,
//! peer detection, the operator services and a cross-process lockstep.
//!
//! Every iceoryx2 test uses its own service prefix (pid + counter), so the
//! tests run in parallel and never share a service. The kill tests also use
//! their own iceoryx2 file prefix with automatic dead-node clean-up turned
//! off, so that only flexlink's own clean-up can remove the killed node.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use flexlink::io::ipc::{
    ControlClient, ControlServer, IpcOptions, IpcPlantEndpoint, IpcPlantIo, StatusPublisher,
    StatusSubscriber, cleanup_dead_nodes,
};
use flexlink::io::{Endpoint, IoError, PlantIo, PortKind, ServiceKind, inprocess};
use flexlink::protocol::{
    Command, ControlRequest, ControlResponse, ControllerStatus, Measurement, mode, outcome,
    request_kind,
};
use flexlink_conformance as conformance;
use flexlink_conformance::{sample_command, sample_measurement};
use iceoryx2::prelude::*;

static COUNTER: AtomicU32 = AtomicU32::new(0);

fn unique_prefix(tag: &str) -> String {
    format!(
        "fltest/{}/{tag}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

fn opts(tag: &str) -> IpcOptions {
    IpcOptions::new(unique_prefix(tag))
}

// ---------------------------------------------------------------- suites

#[test]
fn inprocess_passes_the_conformance_suite() {
    conformance::run_all(inprocess::pair);
}

#[test]
fn ipc_passes_the_conformance_suite() {
    conformance::run_all(|| {
        let o = opts("conf");
        let c = IpcPlantIo::open(&o).unwrap();
        let p = IpcPlantEndpoint::open(&o).unwrap();
        (c, p)
    });
}

#[test]
fn ipc_plant_first_then_controller_also_conforms() {
    // The plant may create the services before the controller exists.
    conformance::run_all(|| {
        let o = opts("conf-plant-first");
        let p = IpcPlantEndpoint::open(&o).unwrap();
        let c = IpcPlantIo::open(&o).unwrap();
        (c, p)
    });
}

#[test]
fn inprocess_lockstep_across_two_threads() {
    const CYCLES: u64 = 20_000;
    let (mut io, mut ep) = inprocess::pair();
    let plant = std::thread::spawn(move || {
        // An echo plant: measurement k+1 answers command k.
        ep.publish(&sample_measurement(1)).unwrap();
        let mut seq = 1;
        while seq <= CYCLES {
            match ep.read_command().unwrap() {
                Some(cmd) => {
                    assert_eq!(cmd.measurement_seq, seq, "command answers the measurement");
                    seq += 1;
                    let mut m = sample_measurement(seq);
                    m.command_seq = cmd.seq;
                    ep.publish(&m).unwrap();
                }
                None => std::hint::spin_loop(),
            }
        }
    });
    let mut k = 0;
    while k < CYCLES {
        if let Some(m) = io.read().unwrap() {
            assert_eq!(m.seq, k + 1, "lockstep: no measurement skipped or repeated");
            assert_eq!(m.command_seq, k, "measurement answers the previous command");
            k += 1;
            let mut cmd = sample_command(k);
            cmd.measurement_seq = m.seq;
            io.write(&cmd).unwrap();
        } else {
            std::hint::spin_loop();
        }
    }
    plant.join().unwrap();
}

/// A plant driver written against plain iceoryx2 `ipc::Service` and the
/// wire types only, as a foreign driver would be (docs/protocol.md): it
/// opens both services with the documented QoS and nothing from
/// `flexlink::io::ipc`.
struct PlainDriver {
    commands: iceoryx2::port::subscriber::Subscriber<ipc::Service, Command, ()>,
    measurements: iceoryx2::port::publisher::Publisher<ipc::Service, Measurement, ()>,
    _services: (
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Command, ()>,
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            ipc::Service,
            Measurement,
            (),
        >,
    ),
    _node: Node<ipc::Service>,
}

impl PlainDriver {
    /// Opens on `o.prefix` in the iceoryx2 domain of `o` (a driver must
    /// load the same config as the controller, docs/protocol.md §1).
    fn open(o: &IpcOptions) -> Self {
        let prefix = &o.prefix;
        let node = NodeBuilder::new()
            .config(&o.load_config().unwrap())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap();
        let open = |suffix: &str| ServiceName::new(&format!("{prefix}/{suffix}")).unwrap();
        let cmd_service = node
            .service_builder(&open("command"))
            .publish_subscribe::<Command>()
            .max_publishers(1)
            .max_subscribers(8)
            .subscriber_max_buffer_size(2)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .unwrap();
        let meas_service = node
            .service_builder(&open("measurement"))
            .publish_subscribe::<Measurement>()
            .max_publishers(1)
            .max_subscribers(8)
            .subscriber_max_buffer_size(2)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .unwrap();
        let commands = cmd_service.subscriber_builder().create().unwrap();
        let measurements = meas_service.publisher_builder().create().unwrap();
        Self {
            commands,
            measurements,
            _services: (cmd_service, meas_service),
            _node: node,
        }
    }
}

impl Endpoint for PlainDriver {
    type Error = IoError;

    fn read_command(&mut self) -> Result<Option<Command>, IoError> {
        let mut newest = None;
        while let Some(sample) = self.commands.receive().unwrap() {
            newest = Some(*sample.payload());
        }
        Ok(newest)
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), IoError> {
        self.measurements.send_copy(*m).unwrap();
        Ok(())
    }
}

#[test]
fn ipc_controller_conforms_against_a_plain_iceoryx2_driver() {
    conformance::run_all(|| {
        let o = opts("plain-driver");
        let c = IpcPlantIo::open(&o).unwrap();
        let p = PlainDriver::open(&o);
        (c, p)
    });
    // And with the driver creating the services first.
    conformance::run_all(|| {
        let o = opts("plain-driver-first");
        let p = PlainDriver::open(&o);
        let c = IpcPlantIo::open(&o).unwrap();
        (c, p)
    });
}

// ------------------------------------------------------- single instance

#[test]
fn second_controller_on_a_prefix_is_refused() {
    let o = opts("single");
    let first = IpcPlantIo::open(&o).unwrap();
    let err = IpcPlantIo::open(&o)
        .err()
        .expect("a second controller must be refused");
    assert_eq!(
        err,
        IoError::AlreadyRunning {
            prefix: o.prefix.clone(),
            service: ServiceKind::Command,
            port: PortKind::Publisher,
        }
    );
    let text = err.to_string();
    assert!(
        text.contains(&o.prefix) && text.contains("command"),
        "{text}"
    );

    // Another prefix is independent.
    let other = IpcPlantIo::open(&opts("single-other"));
    assert!(other.is_ok(), "{:?}", other.err());

    // After a clean exit the role is free again.
    drop(first);
    IpcPlantIo::open(&o).expect("controller after the first one exited");
}

#[test]
fn second_plant_status_publisher_and_control_server_are_refused() {
    let o = opts("single-roles");
    let _plant = IpcPlantEndpoint::open(&o).unwrap();
    assert!(matches!(
        IpcPlantEndpoint::open(&o),
        Err(IoError::AlreadyRunning {
            service: ServiceKind::Measurement,
            port: PortKind::Publisher,
            ..
        })
    ));
    let _status = StatusPublisher::open(&o).unwrap();
    assert!(matches!(
        StatusPublisher::open(&o),
        Err(IoError::AlreadyRunning {
            service: ServiceKind::Status,
            ..
        })
    ));
    let _server = ControlServer::open(&o).unwrap();
    assert!(matches!(
        ControlServer::open(&o),
        Err(IoError::AlreadyRunning {
            service: ServiceKind::Control,
            port: PortKind::Server,
            ..
        })
    ));
}

#[test]
fn single_controller_holds_even_if_a_driver_created_a_laxer_service() {
    // A foreign driver created `command` allowing two publishers: the
    // explicit count still refuses a second controller.
    let o = opts("lax");
    let node = NodeBuilder::new()
        .config(&o.load_config().unwrap())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let _lax = node
        .service_builder(&ServiceName::new(&format!("{}/command", o.prefix)).unwrap())
        .publish_subscribe::<Command>()
        .max_publishers(2)
        .create()
        .unwrap();
    let _first = IpcPlantIo::open(&o).unwrap();
    assert!(matches!(
        IpcPlantIo::open(&o),
        Err(IoError::AlreadyRunning {
            service: ServiceKind::Command,
            ..
        })
    ));
}

#[test]
fn bad_prefix_is_refused_with_its_reason() {
    let err = IpcPlantIo::open(&IpcOptions::new("has space"))
        .err()
        .expect("bad prefix");
    assert!(matches!(err, IoError::InvalidPrefix { .. }), "{err:?}");
    assert!(err.to_string().contains("has space"), "{err}");
}

#[test]
fn missing_iceoryx_config_file_is_reported() {
    let mut o = opts("cfg");
    o.iceoryx_config = Some(PathBuf::from("/nonexistent/flexlink/iceoryx2.toml"));
    let err = IpcPlantIo::open(&o).err().expect("missing config");
    assert!(matches!(err, IoError::IceoryxConfig { .. }), "{err:?}");
    assert!(err.to_string().contains("/nonexistent/flexlink"), "{err}");
}

// ------------------------------------------------------- peer detection

#[test]
fn peers_see_each_other_come_and_go() {
    let o = opts("peers");
    let io = IpcPlantIo::open(&o).unwrap();
    assert!(!io.plant_connected());
    let ep = IpcPlantEndpoint::open(&o).unwrap();
    assert!(io.plant_connected());
    assert!(ep.controller_connected());
    drop(io);
    assert!(!ep.controller_connected());
    drop(ep);
}

// ---------------------------------------------------- operator services

#[test]
fn status_reaches_a_subscriber() {
    let o = opts("status");
    assert!(matches!(
        StatusSubscriber::open(&o),
        Err(IoError::NotRunning {
            service: ServiceKind::Status,
            ..
        })
    ));
    let mut publisher = StatusPublisher::open(&o).unwrap();
    let mut first = ControllerStatus {
        seq: 1,
        mode: mode::APPROACH,
        ..ControllerStatus::default()
    };
    publisher.publish(&first).unwrap();
    let mut sub = StatusSubscriber::open(&o).unwrap();
    first.seq = 2;
    first.cycles = 12_345;
    first.latency_ns = [1, 2, 3, 4];
    publisher.publish(&first).unwrap();
    let got = sub.wait(Duration::from_secs(5)).unwrap();
    assert_eq!(got, first, "the newest status");
    assert_eq!(sub.latest().unwrap(), None, "nothing newer");
    assert!(matches!(
        sub.wait(Duration::from_millis(20)),
        Err(IoError::Timeout {
            service: ServiceKind::Status,
            ..
        })
    ));
}

/// Runs a control server on its own thread (ipc ports are `!Send`, so it is
/// built there) that answers until `stop` is sent; `ready` fires once it is
/// open.
fn spawn_server(o: IpcOptions) -> (mpsc::Sender<()>, std::thread::JoinHandle<usize>) {
    let (stop_tx, stop_rx) = mpsc::channel();
    let (ready_tx, ready_rx) = mpsc::channel();
    let handle = std::thread::spawn(move || {
        let mut server = ControlServer::open(&o).unwrap();
        ready_tx.send(()).unwrap();
        let mut answered = 0;
        while stop_rx.try_recv().is_err() {
            answered += server
                .poll(|req| {
                    let mut r = ControlResponse {
                        outcome: u32::from(req.kind == request_kind::START),
                        mode: if req.kind == request_kind::START {
                            mode::APPROACH
                        } else {
                            mode::IDLE
                        },
                        f_d: req.params[0].value,
                        kpf: 0.2,
                        structural_enabled: 1,
                        ..ControlResponse::default()
                    };
                    // The client sets the deadline; echo whether it did.
                    r.set_message(&format!(
                        "kind {} param {} deadline {}",
                        req.kind,
                        req.params[0].param,
                        req.deadline_ns > 0
                    ));
                    r
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        answered
    });
    ready_rx.recv_timeout(Duration::from_secs(30)).unwrap();
    (stop_tx, handle)
}

#[test]
fn control_request_gets_its_answer() {
    let o = opts("control");
    assert!(matches!(
        ControlClient::open(&o),
        Err(IoError::NotRunning {
            service: ServiceKind::Control,
            ..
        })
    ));
    let (stop, server) = spawn_server(o.clone());
    let mut client = ControlClient::open(&o).unwrap();
    let timeout = Duration::from_secs(10);

    let mut start = ControlRequest::new(request_kind::START, 0);
    start.params[0].value = 2.5;
    let r = client.request(&start, timeout).unwrap();
    assert_eq!(
        (r.outcome, r.mode, r.f_d),
        (outcome::APPLIED, mode::APPROACH, 2.5)
    );
    assert_eq!(r.message(), "kind 1 param 0 deadline true");

    let set = ControlRequest::set(&[(2, -0.0)], 0).unwrap();
    let r = client.request(&set, timeout).unwrap();
    assert_eq!(r.outcome, outcome::REFUSED);
    assert_eq!(r.f_d.to_bits(), (-0.0f64).to_bits());
    assert_eq!(r.message(), "kind 4 param 2 deadline true");

    stop.send(()).unwrap();
    assert_eq!(
        server.join().unwrap(),
        2,
        "the server answered both requests"
    );
    // The server is gone: the request reaches nobody.
    assert!(matches!(
        client.request(&start, timeout),
        Err(IoError::NotRunning {
            service: ServiceKind::Control,
            ..
        })
    ));
}

#[test]
fn control_request_times_out_when_nobody_polls() {
    let o = opts("control-timeout");
    let _server = ControlServer::open(&o).unwrap(); // open but never polled
    let mut client = ControlClient::open(&o).unwrap();
    let req = ControlRequest {
        kind: request_kind::GET,
        ..ControlRequest::default()
    };
    let err = client
        .request(&req, Duration::from_millis(30))
        .expect_err("no answer");
    assert!(
        matches!(
            err,
            IoError::Timeout {
                service: ServiceKind::Control,
                ..
            }
        ),
        "{err:?}"
    );
}

// ------------------------------------------- other processes, kill -9

const CHILD_ENV: &str = "FLEXLINK_IO_TEST_CHILD";
/// A child never outlives this, even if the parent forgets it.
const CHILD_LIFETIME: Duration = Duration::from_secs(60);

/// Not a test: the body of the child processes that the tests below spawn
/// and kill. It does nothing unless started by them.
#[test]
#[ignore = "helper process for the multi-process tests; they start it"]
fn child_process() {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return;
    };
    let mut parts = spec.splitn(3, '|');
    let (role, prefix, config) = (
        parts.next().unwrap(),
        parts.next().unwrap(),
        parts.next().unwrap(),
    );
    let o = IpcOptions {
        prefix: prefix.to_owned(),
        iceoryx_config: Some(PathBuf::from(config)),
    };
    let start = Instant::now();
    match role {
        "controller" => {
            let _io = IpcPlantIo::open(&o).unwrap();
            println!("READY");
            while start.elapsed() < CHILD_LIFETIME {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        "plant" => {
            // An echo plant: measurement k+1 answers command k.
            let mut ep = IpcPlantEndpoint::open(&o).unwrap();
            while !ep.controller_connected() && start.elapsed() < CHILD_LIFETIME {
                std::thread::sleep(Duration::from_millis(1));
            }
            let mut seq = 1;
            ep.publish(&sample_measurement(seq)).unwrap();
            println!("READY");
            while start.elapsed() < CHILD_LIFETIME {
                match ep.read_command().unwrap() {
                    Some(cmd) => {
                        seq += 1;
                        let mut m = sample_measurement(seq);
                        m.command_seq = cmd.seq;
                        ep.publish(&m).unwrap();
                    }
                    None => std::thread::yield_now(),
                }
            }
        }
        other => panic!("unknown child role {other}"),
    }
}

/// An iceoryx2 config of our own (see [`isolated_config`]); on drop it
/// removes the config file and every iceoryx2 file of its private file
/// prefix, so repeated runs leave nothing behind. Declare it before the
/// ports of a test, so that it drops after them.
struct IsolatedConfig {
    path: PathBuf,
    file_prefix: String,
}

impl Drop for IsolatedConfig {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
        let root = PathBuf::from("/tmp/iceoryx2");
        for dir in [
            PathBuf::from("/dev/shm"),
            root.join("services"),
            root.join("nodes"),
        ] {
            let Ok(entries) = std::fs::read_dir(&dir) else {
                continue;
            };
            for entry in entries.flatten() {
                let path = entry.path();
                let ours = |p: &std::path::Path| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with(&self.file_prefix))
                };
                if path.is_dir() {
                    // A node's directory: remove it if it holds only our files.
                    let only_ours = std::fs::read_dir(&path)
                        .map(|d| d.flatten().all(|e| ours(&e.path())))
                        .unwrap_or(false);
                    if only_ours {
                        let _ = std::fs::remove_dir_all(&path);
                    }
                } else if ours(&path) {
                    let _ = std::fs::remove_file(&path);
                }
            }
        }
    }
}

/// An iceoryx2 config of our own: a private file prefix, so no other test
/// or helper on the machine sees our nodes, and no automatic dead-node
/// clean-up, so only flexlink's [`cleanup_dead_nodes`] removes them.
fn isolated_config(tag: &str) -> IsolatedConfig {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let id = format!("fl{}x{n}{tag}_", std::process::id());
    let path = std::env::temp_dir().join(format!("flexlink-io-test-{id}.toml"));
    let text = format!(
        "[global]\nprefix = \"{id}\"\n\n[global.node]\ncleanup-dead-nodes-on-creation = false\n\
         cleanup-dead-nodes-on-destruction = false\n\n[global.service]\ncleanup-dead-nodes-on-open = false\n"
    );
    std::fs::write(&path, text).unwrap();
    IsolatedConfig {
        path,
        file_prefix: id,
    }
}

struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_child(role: &str, o: &IpcOptions) -> ChildGuard {
    let config = o.iceoryx_config.as_ref().unwrap().to_str().unwrap();
    let mut child = Process::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_process", "--ignored", "--nocapture"])
        .args(["--test-threads", "1"])
        .env(CHILD_ENV, format!("{role}|{}|{config}", o.prefix))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if line.trim_end().ends_with("READY") {
                let _ = tx.send(());
            }
        }
    });
    let guard = ChildGuard(child);
    rx.recv_timeout(Duration::from_secs(60))
        .unwrap_or_else(|_| panic!("child {role} did not become ready"));
    guard
}

fn kill(mut child: ChildGuard) {
    child.0.kill().unwrap(); // SIGKILL: no destructor, no clean-up
    child.0.wait().unwrap();
}

fn dead_nodes(o: &IpcOptions) -> usize {
    let config = o.load_config().unwrap();
    let mut dead = 0;
    Node::<ipc::Service>::list(&config, |state| {
        if matches!(state, NodeState::Dead(_)) {
            dead += 1;
        }
        CallbackProgression::Continue
    })
    .unwrap();
    dead
}

#[test]
fn controller_restarts_after_the_old_one_was_killed() {
    let mut o = opts("restart");
    let config_file = isolated_config("r");
    o.iceoryx_config = Some(config_file.path.clone());
    let child = spawn_child("controller", &o);

    // Alive in another process: refused.
    assert!(matches!(
        IpcPlantIo::open(&o),
        Err(IoError::AlreadyRunning {
            service: ServiceKind::Command,
            ..
        })
    ));

    kill(child);
    assert!(
        dead_nodes(&o) >= 1,
        "the killed controller left a dead node"
    );

    // The restarted controller cleans the dead node up and starts normally.
    let mut io = IpcPlantIo::open(&o).expect("restart after kill -9");
    assert_eq!(dead_nodes(&o), 0, "open removed the dead node");

    // And it works.
    let mut ep = IpcPlantEndpoint::open(&o).unwrap();
    conformance::lockstep_cycles(&mut io, &mut ep, 100);
}

#[test]
fn cross_process_lockstep_and_plant_restart_after_kill() {
    let mut o = opts("xproc");
    let config_file = isolated_config("x");
    o.iceoryx_config = Some(config_file.path.clone());
    let config = o.load_config().unwrap();
    let mut io = IpcPlantIo::open(&o).unwrap();
    let plant = spawn_child("plant", &o);
    assert!(io.plant_connected());

    // Lockstep against the echo plant in the other process.
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut expect = 1u64;
    let mut last_cmd = 0u64;
    while expect <= 2_000 {
        assert!(Instant::now() < deadline, "echo plant stopped answering");
        if let Some(m) = io.read().unwrap() {
            assert_eq!(m.seq, expect, "measurement seq");
            assert_eq!(
                m.command_seq, last_cmd,
                "measurement answers the last command"
            );
            last_cmd = expect;
            let mut cmd = sample_command(last_cmd);
            cmd.measurement_seq = m.seq;
            io.write(&cmd).unwrap();
            expect += 1;
        } else {
            std::thread::yield_now();
        }
    }

    // Kill the plant: its publisher stays registered until the clean-up.
    kill(plant);
    assert!(
        io.plant_connected(),
        "a killed peer is counted until clean-up"
    );
    assert!(
        cleanup_dead_nodes(&config) >= 1,
        "the plant's node was dead"
    );
    assert!(!io.plant_connected(), "clean-up removed the dead plant");
    assert_eq!(cleanup_dead_nodes(&config), 0, "nothing left to clean");

    // A new plant takes over; the running controller keeps working.
    let mut ep = IpcPlantEndpoint::open(&o).expect("plant restart after kill -9");
    assert!(io.plant_connected());
    while io.read().unwrap().is_some() {}
    conformance::lockstep_cycles(&mut io, &mut ep, 100);
}
