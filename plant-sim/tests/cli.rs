//! The `flexlink-plant` binary end to end: exit codes and messages for bad
//! input, a lockstep run over iceoryx2 against a controller port opened
//! here, fault injection on the wire, and SIGTERM handling.
//!
//! Each test uses its own service prefix (pid + counter), so they run in
//! parallel without sharing a service. Children are killed if a test fails.

use std::process::{Child, Command as Process, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use flexlink::io::PlantIo;
use flexlink::io::ipc::{IpcOptions, IpcPlantIo};
use flexlink_protocol::{Command, MAX_CHANNELS, Measurement, plant_status};

const BIN: &str = env!("CARGO_BIN_EXE_flexlink-plant");
/// Generous: a debug build on a loaded 2-core machine starts slowly.
const PATIENCE: Duration = Duration::from_secs(60);

static COUNTER: AtomicU32 = AtomicU32::new(0);

fn prefix(tag: &str) -> String {
    format!(
        "fltest-plant/{}/{tag}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// A child that is killed when dropped.
struct Guard(Option<Child>);

impl Guard {
    fn spawn(args: &[&str]) -> Self {
        let child = Process::new(BIN)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn flexlink-plant");
        Self(Some(child))
    }

    fn pid(&self) -> i32 {
        self.0.as_ref().unwrap().id() as i32
    }

    /// Waits for the exit code and stderr.
    fn finish(mut self) -> (i32, String) {
        let child = self.0.take().unwrap();
        let start = Instant::now();
        let mut child = child;
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                let mut err = String::new();
                use std::io::Read;
                child
                    .stderr
                    .take()
                    .unwrap()
                    .read_to_string(&mut err)
                    .unwrap();
                return (status.code().unwrap_or(-1), err);
            }
            assert!(start.elapsed() < PATIENCE, "flexlink-plant did not exit");
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn run_to_exit(args: &[&str]) -> (i32, String) {
    Guard::spawn(args).finish()
}

fn command(seq: u64, m: &Measurement, torque: f64) -> Command {
    Command {
        seq,
        stamp_ns: m.stamp_ns,
        measurement_seq: m.seq,
        torque,
        v_pa: [0.0; MAX_CHANNELS],
        channels: 4,
        enable: 1,
        mode: 1,
        faults: 0,
    }
}

fn next_measurement(io: &mut IpcPlantIo) -> Measurement {
    let start = Instant::now();
    loop {
        if let Some(m) = io.read().unwrap() {
            return m;
        }
        assert!(
            start.elapsed() < PATIENCE,
            "no measurement from flexlink-plant"
        );
        std::thread::sleep(Duration::from_micros(100));
    }
}

#[test]
fn bad_input_exits_2_naming_the_problem() {
    let dir = std::env::temp_dir();
    let path = dir.join(format!("flexlink-plant-bad-{}.toml", std::process::id()));
    let text = flexlink_model::config::DEFAULT_TOML.replace("substeps = 10", "substeps = 0");
    std::fs::write(&path, text).unwrap();
    let (code, err) = run_to_exit(&["--config", path.to_str().unwrap()]);
    let _ = std::fs::remove_file(&path);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("plant.substeps"), "{err}");

    let (code, err) = run_to_exit(&["--modes", "99"]);
    assert_eq!(code, 2);
    assert!(err.contains("plant.modes"), "{err}");

    let (code, err) = run_to_exit(&["--inject", "theta:bogus@1"]);
    assert_eq!(code, 2);
    assert!(err.contains("expected nan, inf, -inf or value=X"), "{err}");

    let (code, err) = run_to_exit(&["--duration=-1"]);
    assert_eq!(code, 2);
    assert!(err.contains("--duration"), "{err}");

    let (code, _) = run_to_exit(&["--lockstep", "--realtime"]);
    assert_eq!(code, 2);
}

#[test]
fn lockstep_run_over_iceoryx2_with_injected_faults() {
    let p = prefix("lockstep");
    let plant = Guard::spawn(&[
        "--prefix",
        &p,
        "--duration",
        "0.01",
        "--channels",
        "3",
        "--inject",
        "force:nan@0.0005",
        "--inject",
        "seq:jump@0.0008",
    ]);
    let mut io = IpcPlantIo::open(&IpcOptions::new(p.clone())).unwrap();
    let mut log = Vec::new();
    let mut k = 0;
    loop {
        let m = next_measurement(&mut io);
        log.push(m);
        if m.status & plant_status::FINISHED != 0 {
            break;
        }
        k += 1;
        io.write(&command(k, &m, 1.0)).unwrap();
    }
    let (code, err) = plant.finish();
    assert_eq!(code, 0, "{err}");
    assert_eq!(log.len(), 101);
    let seqs: Vec<u64> = log.iter().map(|m| m.seq).collect();
    let mut expect: Vec<u64> = (1..=8).collect();
    expect.extend(10..=102);
    assert_eq!(seqs, expect);
    for (k, m) in log.iter().enumerate() {
        assert_eq!(m.stamp_ns, k as u64 * 100_000);
        assert_eq!(m.channels, 3);
        assert_eq!(m.force.is_nan(), k == 5, "sample {k}");
        let want = plant_status::SIMULATED | plant_status::TRUTH_VALID | plant_status::LOCKSTEP;
        assert_eq!(m.status & want, want);
        if k > 0 {
            assert_eq!(m.command_seq, k as u64);
            assert_eq!(m.truth.applied_torque, 1.0);
        }
    }
    assert!(err.contains("finished: 0.0100 s of plant time"), "{err}");
}

#[test]
fn sigterm_zeroes_the_actuators_publishes_and_exits_0() {
    let p = prefix("sigterm");
    let plant = Guard::spawn(&["--prefix", &p]);
    let mut io = IpcPlantIo::open(&IpcOptions::new(p.clone())).unwrap();
    let mut m = next_measurement(&mut io);
    for k in 1..=20 {
        io.write(&command(k, &m, 2.0)).unwrap();
        m = next_measurement(&mut io);
        assert_eq!(m.truth.applied_torque, 2.0);
        assert!(m.status & plant_status::ACTUATORS_ENABLED != 0);
    }
    assert_eq!(m.seq, 21);
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(plant.pid(), libc::SIGTERM);
    }
    let last = next_measurement(&mut io);
    assert_eq!(last.seq, 22);
    assert_eq!(last.truth.applied_torque, 0.0);
    assert!(last.status & plant_status::ACTUATORS_ENABLED == 0);
    let (code, err) = plant.finish();
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("stopped (actuators zeroed)"), "{err}");
}
