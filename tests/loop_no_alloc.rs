//! The whole control loop, [`flexlink::runtime::run`], allocates nothing
//! once it has entered its RT section: ≥ 100 000 lockstep cycles of read →
//! laws → write → stats → events → status, with the controller built from
//! the default config and gains, through the in-process backend and through
//! the real iceoryx2 services, with a synthetic plant thread answering each
//! command and an operator thread sending requests through the daemon's
//! [`OperatorBridge`] (applied, refused and expired ones, all decided
//! inside the RT section). The count comes from [`CountingAlloc`] (this
//! binary's global allocator) through `LoopReport::rt_allocations`.
//!
//! Two guards keep the test honest: the allocator sees an allocation made
//! inside an RT section, and a backend that allocates in `read` once in a
//! while makes the same loop report a non-zero count.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use flexlink::bridge::OperatorBridge;
use flexlink::controller::{Controller, ControllerParams};
use flexlink::io::ipc::{IpcOptions, IpcPlantEndpoint, IpcPlantIo};
use flexlink::io::{Endpoint, PlantIo, inprocess};
use flexlink::protocol::Pacing;
use flexlink::protocol::clock::now_ns;
use flexlink::protocol::{
    Command, ControlRequest, ControllerStatus, MAX_CHANNELS, Measurement, mode, outcome, param,
    request_kind,
};
use flexlink::rt::RtStats;
use flexlink::rt::alloc::{self, CountingAlloc};
use flexlink::rt::events::event_queue;
use flexlink::runtime::{
    self, LoopOptions, LoopPorts, LoopReport, LoopShared, OperatorReply, OperatorRequest,
};
use flexlink_model::config::Config;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new();

const WARMUP: u64 = 1_000;
const CYCLES: u64 = 100_000;
const PERIOD_NS: u64 = 100_000;

/// The synthetic plant's measurement for its `seq`-th sample: no contact
/// for the first 2 000 samples (Approach), then a force oscillating
/// ±0.05 N around the 2 N set point (Contact, then Regulate once it has
/// stayed in the settle band), small piezo voltages and a slowly moving
/// angle, so every law of the active mode runs with non-trivial input.
fn synthetic(seq: u64, command_seq: u64, channels: u32) -> Measurement {
    let t = seq as f64 * PERIOD_NS as f64 * 1e-9;
    let mut m = Measurement {
        seq,
        stamp_ns: seq * PERIOD_NS,
        command_seq,
        theta: 0.1 * (1.0 - (-t).exp()),
        theta_dot: 0.1 * (-t).exp(),
        force: if seq < 2_000 {
            0.0
        } else {
            2.0 + 0.05 * (t * 30.0).sin()
        },
        channels,
        ..Default::default()
    };
    for (i, v) in m.v_ps.iter_mut().enumerate().take(channels as usize) {
        *v = 0.01 * (t * (40.0 + 10.0 * i as f64)).sin();
    }
    m
}

/// Answers each command with the next measurement until `stop`. Publishes
/// the first sample once `ready()` says the controller can receive it.
/// Returns the number of commands answered, which it also keeps in
/// `answered_so_far`.
fn respond<P: Endpoint>(
    p: &mut P,
    stop: &AtomicBool,
    ready: impl Fn(&P) -> bool,
    channels: u32,
    answered_so_far: &AtomicU64,
) -> u64 {
    while !ready(p) {
        if stop.load(Ordering::Relaxed) {
            return 0;
        }
        std::thread::yield_now();
    }
    let mut seq = 1;
    p.publish(&synthetic(seq, 0, channels)).unwrap();
    let mut answered = 0;
    let mut idle: u32 = 0;
    while !stop.load(Ordering::Relaxed) {
        match p.read_command().unwrap() {
            Some(cmd) => {
                seq += 1;
                answered += 1;
                answered_so_far.store(answered, Ordering::Relaxed);
                p.publish(&synthetic(seq, cmd.seq, channels)).unwrap();
                idle = 0;
            }
            None => {
                idle = idle.saturating_add(1);
                if idle < 2_000 {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
    }
    answered
}

/// The operator: once the loop is `after` cycles in, sends a `GET`, a `SET`
/// the loop applies, one it refuses (no K_pf limit table: any K_pf > 0 is
/// refused) and one whose deadline passes as the loop takes it; returns
/// the outcomes in that order.
fn operator(mut bridge: OperatorBridge, shared: Arc<LoopShared>, after: u64) -> Vec<u32> {
    // Sleeps, not spins: the loop and the plant want both cores.
    while shared.progress.load(Ordering::Relaxed) < after {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let requests = [
        (ControlRequest::new(request_kind::GET, 0), 0),
        (
            ControlRequest::set(&[(param::STRUCTURAL, 1.0)], 0).unwrap(),
            0,
        ),
        (ControlRequest::set(&[(param::KPF, 0.3)], 0).unwrap(), 0),
        // Due one nanosecond after receipt: the loop takes it too late.
        (ControlRequest::new(request_kind::GET, 0), 1),
    ];
    let mut outcomes = Vec::new();
    for (mut req, window) in requests {
        let now = now_ns();
        if window > 0 {
            req.deadline_ns = now + window;
        }
        let mut answer = bridge.submit(&req, now, None);
        while answer.is_none() {
            std::thread::sleep(std::time::Duration::from_micros(200));
            answer = bridge.poll(now_ns(), None);
        }
        outcomes.push(answer.map_or(u32::MAX, |a| a.outcome));
    }
    outcomes
}

/// Runs the full loop over `io` for `max_cycles` lockstep cycles with the
/// default controller and the operator thread; returns the report and the
/// modes seen.
fn run_loop<P: PlantIo>(io: &mut P, max_cycles: u64, warmup: u64) -> (LoopReport, [bool; 6]) {
    let loaded = Config::load(None).unwrap();
    let cfg = &loaded.config;
    let params = ControllerParams::from_config(
        cfg,
        &loaded.gains,
        loaded.flexlink.as_ref(),
        cfg.control.piezo.enabled,
    )
    .expect("default params");
    let mut ctrl = Controller::new(params);
    let mut stats = RtStats::new(PERIOD_NS);
    let (events, mut event_rx) = event_queue(4096);
    let (status_tx, mut status_rx) = rtrb::RingBuffer::<ControllerStatus>::new(1 << 16);
    let (req_tx, req_rx) = rtrb::RingBuffer::<OperatorRequest>::new(16);
    let (reply_tx, reply_rx) = rtrb::RingBuffer::<OperatorReply>::new(16);
    let mut ports = LoopPorts {
        record: None,
        events,
        status: status_tx,
        requests: req_rx,
        replies: reply_tx,
    };
    let opts = LoopOptions {
        pacing: Pacing::Lockstep,
        period_ns: PERIOD_NS,
        lockstep_timeout_ns: 2_000_000_000,
        duration_s: None,
        status_every: 1_000,
        warmup_cycles: warmup,
        max_cycles: Some(max_cycles),
        identify: false,
    };
    let shared = Arc::new(LoopShared::default());
    let bridge = OperatorBridge::new(req_tx, reply_rx, shared.clone());
    let op = {
        let shared = shared.clone();
        std::thread::spawn(move || operator(bridge, shared, warmup + 1_000))
    };
    let report = runtime::run(io, &mut ctrl, &mut stats, &opts, &mut ports, &shared).unwrap();
    let outcomes = op.join().unwrap();
    assert_eq!(
        outcomes,
        [
            outcome::APPLIED,
            outcome::APPLIED,
            outcome::REFUSED,
            outcome::EXPIRED
        ],
        "operator requests inside the RT section"
    );
    let mut seen = [false; 6];
    while let Ok(s) = status_rx.pop() {
        seen[s.mode as usize % 6] = true;
    }
    while event_rx.pop().is_some() {}
    (report, seen)
}

fn check(backend: &str, report: &LoopReport, seen: &[bool; 6]) {
    assert_eq!(report.cycles, WARMUP + CYCLES, "{backend}: {report:?}");
    assert_eq!(report.io_errors, 0, "{backend}: {report:?}");
    assert_eq!(report.lockstep_timeouts, 0, "{backend}: {report:?}");
    assert_eq!(report.faults, 0, "{backend}: {report:?}");
    for m in [mode::APPROACH, mode::CONTACT, mode::REGULATE] {
        assert!(
            seen[m as usize],
            "{backend}: mode {} never reached",
            flexlink::protocol::mode::name(m)
        );
    }
    assert_eq!(
        report.rt_allocations,
        (0, 0),
        "{backend}: (allocations, frees) inside the RT section over {CYCLES} cycles"
    );
}

#[test]
fn counter_sees_an_allocation_in_an_rt_section() {
    let (a0, f0) = alloc::thread_rt_counts();
    alloc::enter_rt_section();
    let v = std::hint::black_box(vec![1u8; 32]);
    drop(std::hint::black_box(v));
    alloc::leave_rt_section();
    let (a1, f1) = alloc::thread_rt_counts();
    assert_eq!((a1 - a0, f1 - f0), (1, 1));
    // Outside the section nothing is counted.
    std::hint::black_box(vec![1u8; 32]);
    assert_eq!(alloc::thread_rt_counts(), (a1, f1));
    assert!(alloc::installed());
}

/// A backend that allocates (and frees) a box on every 1000th read: the
/// loop must report it, so the zero in the real tests is a measurement.
struct Leaky<P> {
    inner: P,
    reads: u64,
}

impl<P: PlantIo> PlantIo for Leaky<P> {
    type Error = P::Error;

    fn read(&mut self) -> Result<Option<Measurement>, P::Error> {
        self.reads += 1;
        if self.reads.is_multiple_of(1000) {
            std::hint::black_box(Box::new([0u8; 64]));
        }
        self.inner.read()
    }
    fn write(&mut self, cmd: &Command) -> Result<(), P::Error> {
        self.inner.write(cmd)
    }
}

#[test]
fn loop_reports_allocations_of_a_leaky_backend() {
    let (io, mut plant) = inprocess::pair();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let channels = MAX_CHANNELS.min(4) as u32;
    let t =
        std::thread::spawn(move || respond(&mut plant, &s, |_| true, channels, &AtomicU64::new(0)));
    let mut leaky = Leaky {
        inner: io,
        reads: 0,
    };
    let (report, _) = run_loop(&mut leaky, 20_000, 100);
    stop.store(true, Ordering::Relaxed);
    t.join().unwrap();
    assert!(
        report.rt_allocations.0 >= 10 && report.rt_allocations.1 >= 10,
        "{report:?}"
    );
}

/// The loop is done once it has sent its last command; the plant thread
/// may not have read it yet on a loaded machine. Give it up to 10 s (a
/// hang guard, not a timing check) before stopping it.
fn let_the_plant_answer_the_last_command(answered: &AtomicU64) {
    let start = std::time::Instant::now();
    while answered.load(Ordering::Relaxed) < WARMUP + CYCLES
        && start.elapsed() < std::time::Duration::from_secs(10)
    {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

fn channels() -> u32 {
    Config::load(None).unwrap().config.channels() as u32
}

#[test]
fn full_loop_inprocess_does_not_allocate() {
    let (mut io, mut plant) = inprocess::pair();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let m = channels();
    let answered = Arc::new(AtomicU64::new(0));
    let a = answered.clone();
    let t = std::thread::spawn(move || respond(&mut plant, &s, |_| true, m, &a));
    let (report, seen) = run_loop(&mut io, WARMUP + CYCLES, WARMUP);
    let_the_plant_answer_the_last_command(&answered);
    stop.store(true, Ordering::Relaxed);
    let answered = t.join().unwrap();
    assert!(answered >= WARMUP + CYCLES, "plant answered {answered}");
    check("inprocess", &report, &seen);
}

#[test]
fn full_loop_ipc_does_not_allocate() {
    let opts = IpcOptions::new(format!("fltest/{}/loop-noalloc", std::process::id()));
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let o = opts.clone();
    let m = channels();
    let answered = Arc::new(AtomicU64::new(0));
    let a = answered.clone();
    // Each iceoryx2 port lives on the thread that made it.
    let t = std::thread::spawn(move || {
        let mut plant = IpcPlantEndpoint::open(&o).unwrap();
        respond(
            &mut plant,
            &s,
            IpcPlantEndpoint::controller_connected,
            m,
            &a,
        )
    });
    let mut io = IpcPlantIo::open(&opts).unwrap();
    let (report, seen) = run_loop(&mut io, WARMUP + CYCLES, WARMUP);
    let_the_plant_answer_the_last_command(&answered);
    stop.store(true, Ordering::Relaxed);
    let answered = t.join().unwrap();
    assert!(answered >= WARMUP + CYCLES, "plant answered {answered}");
    check("ipc", &report, &seen);
}
