//! The control loop: one thread, one fixed-rate cycle, read → laws → write.
//!
//! [`run`] is the RT thread's whole life after start-up. It is generic over
//! [`PlantIo`], so the same loop drives the iceoryx2 backend in `flexlinkd`
//! and the in-process backend in tests and benchmarks. Everything it touches
//! was sized before it starts: the controller's static matrices, the
//! pre-allocated histograms, and lock-free SPSC rings ([`rtrb`]) to the
//! non-RT threads (events → logger, cycle records → recorder, status
//! snapshots → status publisher, operator requests in and replies out).
//! It never allocates, locks, formats or touches the disk; a test over
//! 100 000 cycles with a counting allocator holds it to that, and
//! `flexlinkd --strict-rt` aborts on any allocation inside it.
//!
//! Pacing:
//! - [`Pacing::Periodic`] sleeps to absolute deadlines (`clock_nanosleep`,
//!   `TIMER_ABSTIME`) and reads the newest measurement; an overrun skips
//!   whole periods and keeps the phase. Controller time is the deadline.
//! - [`Pacing::Lockstep`] follows a lockstep plant: each cycle waits for the
//!   measurement that answers the previous command, so a run is exactly
//!   reproducible. Controller time is the plant's time stamp. A plant that
//!   stays silent for `timeout_ns` counts as a stale cycle.
//!
//! Operator requests are applied at the cycle boundary, before the laws run,
//! so a change never takes effect mid-cycle (ros2_control's rule).
//!
//! # Operator requests have deadlines
//! Each [`OperatorRequest`] carries a deadline on the loop's own clock
//! (`CLOCK_MONOTONIC`, [`now_ns`]), and a [`RequestGate`] in
//! [`LoopShared`] decides who owns it: the loop *takes* it at a cycle
//! boundary, or the operator thread *cancels* it once the deadline has
//! passed, never both (one compare-and-swap each). The loop applies a
//! request only if it took it and the deadline has not passed; otherwise
//! it answers [`Decision::Cancelled`] or [`Decision::Expired`] and changes
//! nothing. So a request whose answer timed out is never applied later,
//! e.g. when a silent lockstep plant comes back, and the operator thread
//! always knows whether the loop has the request. No allocation, lock or
//! formatting: two atomics and one clock read per request.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crate::controller::{Controller, LiveParams, ParamUpdate, Refusal};
use crate::io::PlantIo;
use crate::protocol::{
    Command, ControlRequest, ControllerStatus, MAX_SET_PARAMS, Measurement, request_kind,
};
use crate::rt::alloc;
use crate::rt::clock::{ClockError, PeriodicClock, Tick, now_ns};
use crate::rt::events::{EventLevel, EventQueue, Loggable};
use crate::rt::stats::{PhaseTimes, RtStats};
use crate::supervisor::Event;
use crate::telemetry::{CycleRecord, CycleTiming, RecordSink};

/// How the loop is paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Absolute deadlines every `period_ns`.
    Periodic {
        /// The control period [ns].
        period_ns: u64,
    },
    /// One cycle per plant measurement (a lockstep plant).
    Lockstep {
        /// The control period the plant advances per command [ns].
        period_ns: u64,
        /// How long to wait for the plant's answer before the cycle runs
        /// without a fresh measurement [ns, wall clock].
        timeout_ns: u64,
    },
}

/// What the loop is asked to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopOptions {
    /// The pacing.
    pub pacing: Pacing,
    /// Stop once controller time reaches this [s] (None: run until stopped).
    pub duration_s: Option<f64>,
    /// Publish a status snapshot every this many cycles (and on every mode
    /// change).
    pub status_every: u64,
    /// Cycles after the first fresh measurement before the RT section is
    /// entered: iceoryx2 allocates while it connects to a new peer, and the
    /// caches warm up on the first calls.
    pub warmup_cycles: u64,
    /// Stop after this many cycles (None: no limit); for tests and benches.
    pub max_cycles: Option<u64>,
    /// The identification run (`flexlinkd --identify`): stop once the
    /// controller has left Identify (the experiment ended or was cut
    /// short) or latched a fault.
    pub identify: bool,
}

/// State shared with the non-RT threads (atomics only).
#[derive(Debug, Default)]
pub struct LoopShared {
    /// Set by a signal handler or the operator thread: leave the loop.
    pub stop: AtomicBool,
    /// Cycles completed; the systemd watchdog thread pets only while this
    /// advances.
    pub progress: AtomicU64,
    /// The current mode ([`crate::protocol::mode`] wire value).
    pub mode: AtomicU64,
    /// Who owns the operator request in flight (see the module docs).
    pub requests: RequestGate,
}

/// The hand-over of one operator request between the operator thread and
/// the loop: the operator thread [`arm`](Self::arm)s it before queueing
/// it; then either the loop [`take`](Self::take)s it or the operator
/// thread [`cancel`](Self::cancel)s it, whichever comes first, and the
/// other learns that it lost. One request is in flight at a time; an older
/// one still queued (cancelled) can no longer be taken.
#[derive(Debug, Default)]
pub struct RequestGate(AtomicU64);

const GATE_PENDING: u64 = 1;
const GATE_TAKEN: u64 = 2;
const GATE_CANCELLED: u64 = 3;

impl RequestGate {
    /// Marks request `id` (< 2⁶²) pending, before it is queued.
    pub fn arm(&self, id: u64) {
        self.0.store(id << 2 | GATE_PENDING, Ordering::SeqCst);
    }

    /// The loop takes request `id`; false if it was cancelled (or is not
    /// the one armed).
    pub fn take(&self, id: u64) -> bool {
        self.swap(id, GATE_TAKEN)
    }

    /// The operator thread cancels request `id`; false if the loop has
    /// taken it already (then its reply is on the way).
    pub fn cancel(&self, id: u64) -> bool {
        self.swap(id, GATE_CANCELLED)
    }

    fn swap(&self, id: u64, to: u64) -> bool {
        self.0
            .compare_exchange(
                id << 2 | GATE_PENDING,
                id << 2 | to,
                Ordering::SeqCst,
                Ordering::SeqCst,
            )
            .is_ok()
    }
}

/// An operator request handed to the RT thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorRequest {
    /// Matches the reply to the request (and the [`RequestGate`]).
    pub id: u64,
    /// Applied only before this [`now_ns`] (`CLOCK_MONOTONIC`) [ns].
    pub deadline_ns: u64,
    /// The request as received.
    pub request: ControlRequest,
}

/// What the loop made of a request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// Applied at this cycle boundary (a `SET` is in effect from this
    /// cycle's laws on; a `GET` was answered).
    Applied,
    /// Refused by a rule; nothing changed.
    Refused(Refusal),
    /// Taken at or after its deadline; nothing changed.
    Expired,
    /// Cancelled by the operator thread before the loop reached it;
    /// nothing changed.
    Cancelled,
}

/// The RT thread's answer; the non-RT thread formats it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorReply {
    /// The request's id.
    pub id: u64,
    /// What the loop made of it.
    pub decision: Decision,
    /// The mode after the request.
    pub mode: u32,
    /// The live parameters after the request (staged ones show from the
    /// next cycle; `live` reports what will be in effect).
    pub live: LiveParams,
}

/// The loop's ports to the non-RT threads.
pub struct LoopPorts {
    /// Cycle records for the recorder (optional).
    pub record: Option<RecordSink>,
    /// Events for the logger thread.
    pub events: EventQueue<LoopEvent>,
    /// Status snapshots for the status publisher.
    pub status: rtrb::Producer<ControllerStatus>,
    /// Operator requests from the control server.
    pub requests: rtrb::Consumer<OperatorRequest>,
    /// Replies to the control server.
    pub replies: rtrb::Producer<OperatorReply>,
}

/// What the loop did, for the exit summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReport {
    /// Cycles run.
    pub cycles: u64,
    /// Read or write errors from the I/O backend.
    pub io_errors: u64,
    /// Cycles in lockstep whose measurement did not arrive in time.
    pub lockstep_timeouts: u64,
    /// Allocations and frees counted inside the RT section (0 unless the
    /// counting allocator is installed and something allocated).
    pub rt_allocations: (u64, u64),
    /// The final mode.
    pub mode: u32,
    /// Latched fault bits at exit.
    pub faults: u32,
    /// Controller time at exit [s].
    pub time_s: f64,
    /// The identification experiment's cycles run (the supervisor's
    /// `identify_cycle` at exit).
    pub identify_cycles: u64,
}

/// A mode's name for logs ("Idle", "Regulate"…; "unknown" for other
/// values), from the protocol's one table ([`crate::protocol::mode::NAMES`]).
pub use crate::protocol::mode::name as mode_name;

/// A fault bit's name for logs ("unknown fault" for other values), from the
/// protocol's one table ([`crate::protocol::fault::NAMES`]).
pub use crate::protocol::fault::name as fault_name;

/// Which half of the cycle's I/O failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoPhase {
    /// [`PlantIo::read`].
    Read,
    /// [`PlantIo::write`].
    Write,
}

/// What the loop tells the logger thread, through the [`EventQueue`]. The
/// supervisor's events travel whole (the mode change with its cause, the
/// fault bit, the rejected sample's `seq` and the typed reason), so the log
/// says exactly what happened; the text is made on the logger thread
/// ([`fmt::Display`](core::fmt::Display)), never on the RT thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopEvent {
    /// A supervisor event at controller time `time_s` [s].
    Supervisor {
        /// The event as the supervisor reported it.
        event: Event,
        /// Controller time [s].
        time_s: f64,
    },
    /// A read or write of the plant link failed at `time_s` [s].
    Io {
        /// Which one.
        phase: IoPhase,
        /// Controller time [s].
        time_s: f64,
    },
    /// Lockstep: the plant did not answer within the timeout.
    LockstepTimeout {
        /// Controller time [s].
        time_s: f64,
        /// The timeout waited [ns, wall clock].
        waited_ns: u64,
    },
    /// The supervisor's per-cycle event buffer overflowed.
    EventsLost {
        /// Events lost since start-up.
        count: u64,
    },
}

impl core::fmt::Display for LoopEvent {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::Supervisor { event, time_s } => match event {
                Event::ModeChanged { from, to, cause } => write!(
                    f,
                    "mode {} -> {} ({}, t = {time_s:.4} s)",
                    mode_name(from.wire()),
                    mode_name(to.wire()),
                    cause_text(cause)
                ),
                Event::FaultLatched { bit } => write!(
                    f,
                    "fault: {} (t = {time_s:.4} s); outputs safe until reset",
                    fault_name(bit)
                ),
                Event::Rejected { seq, reason } => write!(
                    f,
                    "measurement rejected: seq {seq}: {reason} (t = {time_s:.4} s)"
                ),
                Event::TareFinished { tare, threshold } => write!(
                    f,
                    "force tare: offset {:.4} N, noise sigma {:.4} N over {} samples{}; \
                     contact threshold {threshold:.4} N (t = {time_s:.4} s)",
                    tare.offset,
                    tare.sigma,
                    tare.samples,
                    if tare.cut_by_contact {
                        ", cut short by a contact"
                    } else {
                        ""
                    }
                ),
                Event::TareRefused(r) => write!(f, "{r} (t = {time_s:.4} s)"),
                Event::Readback(d) => write!(
                    f,
                    "{d} for supervisor.readback.cycles samples in a row (t = {time_s:.4} s)"
                ),
                Event::Health { symptom, action } => {
                    write!(f, "health alarm: sustained {} (", symptom.name())?;
                    match symptom {
                        crate::supervisor::Symptom::PiezoRms(v) => write!(f, "{v:.1} V")?,
                        s => write!(f, "{:.0} % of the window", 100.0 * s.value())?,
                    }
                    let what = match action {
                        crate::supervisor::HealthAction::StructuralOff => {
                            "structural control off, Eq. 9 alone"
                        }
                        crate::supervisor::HealthAction::SafeStop => "safe stop, outputs zero",
                    };
                    write!(
                        f,
                        ") for supervisor.health.windows (saturation: saturation_windows) windows in a row: {what} (t = {time_s:.4} s)"
                    )
                }
            },
            Self::Io { phase, time_s } => write!(
                f,
                "I/O {} error (t = {time_s:.4} s)",
                match phase {
                    IoPhase::Read => "read",
                    IoPhase::Write => "write",
                }
            ),
            Self::LockstepTimeout { time_s, waited_ns } => write!(
                f,
                "lockstep plant did not answer within {} ms (t = {time_s:.4} s)",
                waited_ns / 1_000_000
            ),
            Self::EventsLost { count } => write!(f, "{count} supervisor events lost"),
        }
    }
}

fn cause_text(c: crate::supervisor::Cause) -> &'static str {
    use crate::supervisor::{Cause::*, Operator};
    match c {
        Operator(Operator::Start) => "operator start",
        Operator(Operator::Stop) => "operator stop",
        Operator(Operator::Reset) => "operator reset",
        Operator(Operator::Identify) => "operator identify",
        Autostart => "autostart",
        ContactDetected => "contact detected",
        ContactLost => "contact lost: back to the approach law",
        Settled => "force settled",
        Fault => "a fault latched",
        RunFinished => "the plant finished its run",
        IdentifyFinished => "the identification experiment ran all its cycles",
    }
}

impl Loggable for LoopEvent {
    /// Rejections, I/O errors, lockstep timeouts and lost events are
    /// throttled, one class each; mode changes and faults always log.
    const CLASSES: usize = 4;

    fn level(&self) -> EventLevel {
        match self {
            Self::Supervisor {
                event: Event::ModeChanged { .. },
                ..
            } => EventLevel::Info,
            Self::Supervisor {
                event: Event::FaultLatched { .. } | Event::TareRefused(_) | Event::Readback(_),
                ..
            } => EventLevel::Error,
            Self::Supervisor {
                event: Event::TareFinished { .. },
                ..
            } => EventLevel::Info,
            _ => EventLevel::Warn,
        }
    }

    fn class(&self) -> Option<usize> {
        match self {
            Self::Supervisor {
                event: Event::Rejected { .. },
                ..
            } => Some(0),
            Self::Supervisor { .. } => None,
            Self::Io { .. } => Some(1),
            Self::LockstepTimeout { .. } => Some(2),
            Self::EventsLost { .. } => Some(3),
        }
    }
}

fn forward_events(events: &[Event], q: &mut EventQueue<LoopEvent>, cycle: u64, t: f64) {
    for &event in events {
        q.event(cycle, LoopEvent::Supervisor { event, time_s: t });
    }
}

fn io_event(phase: IoPhase, time_s: f64) -> LoopEvent {
    LoopEvent::Io { phase, time_s }
}

fn apply_request(ctrl: &mut Controller, r: &ControlRequest) -> Result<(), Refusal> {
    match r.kind {
        request_kind::SET => {
            let n = r.count as usize;
            if n == 0 || n > MAX_SET_PARAMS {
                return Err(Refusal::ParamCount { count: r.count });
            }
            let mut updates = [ParamUpdate::Structural(false); MAX_SET_PARAMS];
            for (u, p) in updates.iter_mut().zip(&r.params[..n]) {
                *u = ParamUpdate::from_wire(p.param, p.value)?;
            }
            ctrl.stage_all(&updates[..n])
        }
        request_kind::GET => Ok(()),
        kind => ctrl.operator(kind),
    }
}

/// Decides on one request at a cycle boundary at `now_ns`: take it from
/// the gate, check its deadline, apply it. Allocation-free.
pub fn decide(
    ctrl: &mut Controller,
    gate: &RequestGate,
    req: &OperatorRequest,
    now_ns: u64,
) -> Decision {
    if !gate.take(req.id) {
        return Decision::Cancelled;
    }
    if now_ns >= req.deadline_ns {
        return Decision::Expired;
    }
    match apply_request(ctrl, &req.request) {
        Ok(()) => Decision::Applied,
        Err(r) => Decision::Refused(r),
    }
}

/// Runs the loop until stopped, the duration is reached or `max_cycles`
/// ran, then publishes safe outputs (enable = 0) and returns. The only error
/// is a zero period.
pub fn run<P: PlantIo>(
    io: &mut P,
    ctrl: &mut Controller,
    stats: &mut RtStats,
    opts: &LoopOptions,
    ports: &mut LoopPorts,
    shared: &LoopShared,
) -> Result<LoopReport, ClockError> {
    let mut clock = match opts.pacing {
        Pacing::Periodic { period_ns } => Some(PeriodicClock::new(period_ns)?),
        Pacing::Lockstep { .. } => None,
    };
    let epoch = now_ns();
    let mut last = Measurement::default();
    let mut report = LoopReport {
        cycles: 0,
        io_errors: 0,
        lockstep_timeouts: 0,
        rt_allocations: (0, 0),
        mode: ctrl.mode().wire(),
        faults: 0,
        time_s: 0.0,
        identify_cycles: 0,
    };
    let mut identified = false;
    let mut status = ControllerStatus::default();
    let mut last_mode = u32::MAX;
    let mut in_rt = false;
    let (alloc0, free0) = alloc::thread_rt_counts();
    let mut cycle: u64 = 0;
    let mut now_s = 0.0;
    let mut since_first_fresh: Option<u64> = None;
    while !shared.stop.load(Ordering::Relaxed) {
        if !in_rt && since_first_fresh.is_some_and(|n| n >= opts.warmup_cycles) {
            alloc::enter_rt_section();
            in_rt = true;
        }
        // Read: wait for the deadline (periodic) or the plant's answer
        // (lockstep), then take the newest measurement.
        let (tick, t_read, fresh) = match (&mut clock, opts.pacing) {
            (Some(c), _) => {
                let tick = c.wait_next();
                if tick.missed > 0 {
                    ports.events.overrun(tick.cycle, tick.missed);
                }
                let t0 = now_ns();
                let fresh = match io.read() {
                    Ok(m) => m,
                    Err(_) => {
                        report.io_errors += 1;
                        ports.events.event(cycle, io_event(IoPhase::Read, now_s));
                        None
                    }
                };
                (Some(tick), t0, fresh)
            }
            (None, Pacing::Lockstep { timeout_ns, .. }) => {
                let t0 = now_ns();
                let mut spins: u32 = 0;
                let fresh = loop {
                    match io.read() {
                        Ok(Some(m)) => break Some(m),
                        Ok(None) => {}
                        Err(_) => {
                            report.io_errors += 1;
                            ports.events.event(cycle, io_event(IoPhase::Read, now_s));
                        }
                    }
                    if shared.stop.load(Ordering::Relaxed)
                        || now_ns().saturating_sub(t0) > timeout_ns
                    {
                        report.lockstep_timeouts += 1;
                        ports.events.event(
                            cycle,
                            LoopEvent::LockstepTimeout {
                                time_s: now_s,
                                waited_ns: timeout_ns,
                            },
                        );
                        break None;
                    }
                    // Spin briefly (the plant usually answers within
                    // microseconds), then yield, then nap: on a loaded
                    // 2-core machine the plant may need this very core.
                    spins = spins.saturating_add(1);
                    if spins < 2000 {
                        core::hint::spin_loop();
                    } else if spins < 4000 {
                        std::thread::yield_now();
                    } else {
                        std::thread::sleep(std::time::Duration::from_micros(50));
                    }
                };
                (None, t0, fresh)
            }
            (None, Pacing::Periodic { .. }) => unreachable!("a periodic loop always has a clock"),
        };
        let t_compute = now_ns();
        if let Some(m) = &fresh {
            last = *m;
        }
        if let Some(n) = since_first_fresh.as_mut() {
            *n += 1;
        } else if fresh.is_some() {
            since_first_fresh = Some(0);
        }
        now_s = match (&tick, opts.pacing) {
            (Some(t), _) => t.planned_ns.saturating_sub(epoch) as f64 * 1e-9,
            (None, _) => last.stamp_ns as f64 * 1e-9,
        };
        // Operator requests, at the cycle boundary.
        let mut applied = false;
        while let Ok(req) = ports.requests.pop() {
            let decision = decide(ctrl, &shared.requests, &req, now_ns());
            applied |= decision == Decision::Applied;
            let reply = OperatorReply {
                id: req.id,
                decision,
                mode: ctrl.mode().wire(),
                live: ctrl.live(),
            };
            let _ = ports.replies.push(reply);
        }
        let cmd: Command = ctrl.step(fresh.as_ref(), now_s);
        let t_write = now_ns();
        if io.write(&cmd).is_err() {
            report.io_errors += 1;
            ports.events.event(cycle, io_event(IoPhase::Write, now_s));
        }
        let t_end = now_ns();

        let phases = PhaseTimes {
            read_ns: t_compute - t_read,
            compute_ns: t_write - t_compute,
            write_ns: t_end - t_write,
        };
        if let Some(t) = &tick {
            stats.record_tick(t);
        }
        stats.record_phases(&phases);
        forward_events(ctrl.events(), &mut ports.events, cycle, now_s);
        let dropped = ctrl.counters().dropped_events;
        if dropped > 0 && cycle.is_multiple_of(10_000) {
            ports
                .events
                .event(cycle, LoopEvent::EventsLost { count: dropped });
        }
        if let Some(sink) = ports.record.as_mut() {
            let time_ns = match &tick {
                Some(t) => t.planned_ns,
                None => last.stamp_ns,
            };
            sink.push(&CycleRecord {
                cycle,
                time_ns,
                measurement: last,
                command: cmd,
                mode: cmd.mode,
                timing: {
                    let sup = ctrl.supervisor();
                    let (tare_offset_n, tare_sigma_n, tare_state) = sup.tare();
                    CycleTiming {
                        wake_latency_ns: tick.as_ref().map_or(0, |t: &Tick| t.latency_ns),
                        read_ns: phases.read_ns,
                        compute_ns: phases.compute_ns,
                        write_ns: phases.write_ns,
                        tare_offset_n,
                        tare_sigma_n,
                        tare_state,
                        health: sup.health().0.map_or(0, |s| s.code()),
                    }
                },
            });
        }
        // A status after every applied request: the status (and a `get`
        // answered from it) never lags a change the operator was told of.
        if cmd.mode != last_mode || applied || cycle.is_multiple_of(opts.status_every.max(1)) {
            fill_status(&mut status, ctrl, stats, cycle, t_end);
            let _ = ports.status.push(status);
            last_mode = cmd.mode;
            shared.mode.store(cmd.mode as u64, Ordering::Relaxed);
        }
        cycle += 1;
        shared.progress.store(cycle, Ordering::Relaxed);
        identified |= cmd.mode == crate::protocol::mode::IDENTIFY;
        let identify_over = opts.identify
            && ((identified && cmd.mode != crate::protocol::mode::IDENTIFY) || cmd.faults != 0);
        if identify_over
            || opts.duration_s.is_some_and(|d| now_s >= d)
            || opts.max_cycles.is_some_and(|n| cycle >= n)
        {
            break;
        }
    }
    if in_rt {
        alloc::leave_rt_section();
    }
    let (a, f) = alloc::thread_rt_counts();
    report.rt_allocations = (a - alloc0, f - free0);
    // Safe outputs on the way out: zero torque, zero voltage, enable = 0.
    let _ = ctrl.operator(request_kind::STOP);
    let mut safe = ctrl.step(None, now_s);
    safe.enable = 0;
    safe.torque = 0.0;
    safe.v_pa = [0.0; crate::protocol::MAX_CHANNELS];
    for _ in 0..3 {
        let _ = io.write(&safe);
    }
    forward_events(ctrl.events(), &mut ports.events, cycle, now_s);
    fill_status(&mut status, ctrl, stats, cycle, now_ns());
    let _ = ports.status.push(status);
    report.cycles = cycle;
    report.mode = ctrl.mode().wire();
    report.faults = ctrl.faults();
    report.time_s = now_s;
    report.identify_cycles = ctrl.supervisor().identify_cycle();
    Ok(report)
}

fn fill_status(
    s: &mut ControllerStatus,
    ctrl: &Controller,
    stats: &mut RtStats,
    cycle: u64,
    now: u64,
) {
    s.seq += 1;
    s.rate_hz = 1.0 / ctrl.params().period;
    s.stamp_ns = now;
    stats.fill_status(s);
    s.cycles = cycle;
    let live = ctrl.live();
    s.f_d = live.desired_force;
    s.kpf = live.kpf;
    s.structural_enabled = live.structural as u32;
    s.mode = ctrl.mode().wire();
    s.faults = ctrl.faults();
    s.first_fault = ctrl.first_fault();
    s.rejected_measurements = ctrl.counters().rejections;
    let sup = ctrl.supervisor();
    let (offset, sigma, state) = sup.tare();
    s.tare_offset = offset;
    s.tare_sigma = sigma;
    s.tare_state = state;
    s.contact_threshold = sup.contact_threshold();
    let (symptom, alarms) = sup.health();
    s.health = symptom.map_or(0, |x| x.code());
    s.health_alarms = alarms;
    s.degraded = u32::from(sup.degraded());
    s.identify_cycle = sup.identify_cycle();
    s.identify_total = sup.params().identify_total;
    let link = sup.link();
    s.link_seq_gaps = link.seq_gaps;
    s.link_repeated_stamps = link.repeated_stamps;
    s.link_double_answers = link.double_answers;
    s.readback_samples = link.readback_samples;
}
