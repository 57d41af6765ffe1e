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
//! Pacing (the protocol's [`Pacing`], the same enum the driver kit and the
//! simulator use), one private enum whose `next()` gives the wake-up, and
//! the cycle after it a function of its own, so each is tested alone:
//! - [`Pacing::Realtime`] sleeps to absolute deadlines (`clock_nanosleep`,
//!   `TIMER_ABSTIME`) and reads the newest measurement; an overrun skips
//!   whole periods and keeps the phase. Controller time is the deadline.
//! - [`Pacing::Lockstep`] follows a lockstep plant: each cycle waits for the
//!   measurement that answers the previous command, so a run is exactly
//!   reproducible. Controller time is the plant's time stamp. A plant that
//!   stays silent for `lockstep_timeout_ns` counts as a stale cycle. The
//!   wait is the protocol's [`Backoff`] (spin, yield, nap), the driver
//!   kit's too.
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
use crate::protocol::Pacing;
use crate::protocol::clock::{ClockError, PeriodicClock, Wake, now_ns};
use crate::protocol::pacing::{Backoff, BackoffPolicy};
use crate::protocol::{
    Command, ControlRequest, ControllerStatus, MAX_SET_PARAMS, Measurement, request_kind,
};
use crate::rt::alloc;
use crate::rt::events::{EventLevel, EventQueue, Loggable};
use crate::rt::stats::{PhaseTimes, RtStats};
use crate::supervisor::Event;
use crate::telemetry::{CycleRecord, CycleTiming, RecordSink};

/// What the loop is asked to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopOptions {
    /// The pacing: real time (absolute deadlines) or lockstep (one cycle
    /// per plant measurement).
    pub pacing: Pacing,
    /// The control period [ns]: the deadline spacing in real time, the
    /// plant time per command in lockstep.
    pub period_ns: u64,
    /// Lockstep: how long to wait for the plant's answer before the cycle
    /// runs without a fresh measurement [ns, wall clock]; unused in real
    /// time.
    pub lockstep_timeout_ns: u64,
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
                    crate::protocol::mode::name(from.wire()),
                    crate::protocol::mode::name(to.wire()),
                    cause_text(cause)
                ),
                Event::FaultLatched { bit } => write!(
                    f,
                    "fault: {} (t = {time_s:.4} s); outputs safe until reset",
                    crate::protocol::fault::name(bit)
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

/// The loop's pacing, built once from [`LoopOptions`]: what
/// [`next`](Self::next) waits on before each cycle. One enum, so a
/// periodic loop cannot lack its clock.
#[derive(Debug)]
enum Pacer {
    /// Absolute deadlines on the loop's own clock; controller time is the
    /// deadline.
    Realtime(PeriodicClock),
    /// The plant's answer to the previous command; controller time is its
    /// stamp.
    Lockstep {
        /// How long to wait before the cycle runs without a fresh
        /// measurement [ns, wall clock].
        timeout_ns: u64,
        /// How to wait: spin, yield, nap ([`BackoffPolicy::CONTROLLER`]).
        backoff: Backoff,
    },
}

/// One wake-up of the loop: when it woke and what it read.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Woken {
    /// The clock's wake-up (real time only).
    wake: Option<Wake>,
    /// When the read began [ns, `CLOCK_MONOTONIC`].
    read_ns: u64,
    /// The newest measurement, if one came.
    fresh: Option<Measurement>,
}

/// What happened while the loop waited, for its report and the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WaitEvent {
    /// The clock skipped `missed` periods before its wake-up `cycle`.
    Overrun { cycle: u64, missed: u64 },
    /// A read of the plant link failed.
    ReadError,
    /// Lockstep: no answer within the timeout (or the loop was stopped
    /// while it waited).
    Timeout { waited_ns: u64 },
}

impl Pacer {
    /// The pacer for `opts`; the only error is a zero real-time period.
    fn new(opts: &LoopOptions) -> Result<Self, ClockError> {
        Ok(match opts.pacing {
            Pacing::Realtime => Self::Realtime(PeriodicClock::new(opts.period_ns)?),
            Pacing::Lockstep => Self::Lockstep {
                timeout_ns: opts.lockstep_timeout_ns,
                backoff: Backoff::new(BackoffPolicy::CONTROLLER),
            },
        })
    }

    /// Waits for the next cycle — the deadline (real time) or the plant's
    /// answer (lockstep) — and reads the newest measurement; `note` hears
    /// what went wrong on the way. Allocation-free.
    fn next<P: PlantIo>(
        &mut self,
        io: &mut P,
        stop: &AtomicBool,
        mut note: impl FnMut(WaitEvent),
    ) -> Woken {
        match self {
            Self::Realtime(clock) => {
                let wake = clock.wait_next();
                if wake.missed > 0 {
                    note(WaitEvent::Overrun {
                        cycle: wake.cycle,
                        missed: wake.missed,
                    });
                }
                let read_ns = now_ns();
                let fresh = io.read().unwrap_or_else(|_| {
                    note(WaitEvent::ReadError);
                    None
                });
                Woken {
                    wake: Some(wake),
                    read_ns,
                    fresh,
                }
            }
            Self::Lockstep {
                timeout_ns,
                backoff,
            } => {
                let read_ns = now_ns();
                backoff.reset();
                let fresh = loop {
                    match io.read() {
                        Ok(Some(m)) => break Some(m),
                        Ok(None) => {}
                        Err(_) => note(WaitEvent::ReadError),
                    }
                    if stop.load(Ordering::Relaxed)
                        || now_ns().saturating_sub(read_ns) > *timeout_ns
                    {
                        note(WaitEvent::Timeout {
                            waited_ns: *timeout_ns,
                        });
                        break None;
                    }
                    // The plant usually answers within microseconds; on a
                    // loaded 2-core machine it may need this very core.
                    backoff.wait();
                };
                Woken {
                    wake: None,
                    read_ns,
                    fresh,
                }
            }
        }
    }
}

/// Whether the loop goes on after a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flow {
    Continue,
    Stop,
}

/// Everything the loop carries from one cycle to the next.
struct LoopState {
    /// `CLOCK_MONOTONIC` at start-up [ns]: real-time controller time is
    /// measured from it.
    epoch_ns: u64,
    /// The newest measurement so far (held when none came).
    last: Measurement,
    report: LoopReport,
    /// Whether the controller has been in Identify.
    identified: bool,
    status: ControllerStatus,
    /// The mode of the last status published (`u32::MAX`: none yet).
    last_mode: u32,
    /// Whether the RT section (no allocation) has been entered.
    in_rt: bool,
    /// The thread's allocation counts before the loop.
    alloc0: (u64, u64),
    /// Cycles completed.
    cycle: u64,
    /// Controller time of the current cycle [s].
    now_s: f64,
    /// Cycles since the first fresh measurement (None: none yet).
    since_first_fresh: Option<u64>,
}

impl LoopState {
    fn new(ctrl: &Controller) -> Self {
        Self {
            epoch_ns: now_ns(),
            last: Measurement::default(),
            report: LoopReport {
                cycles: 0,
                io_errors: 0,
                lockstep_timeouts: 0,
                rt_allocations: (0, 0),
                mode: ctrl.mode().wire(),
                faults: 0,
                time_s: 0.0,
                identify_cycles: 0,
            },
            identified: false,
            status: ControllerStatus::default(),
            last_mode: u32::MAX,
            in_rt: false,
            alloc0: alloc::thread_rt_counts(),
            cycle: 0,
            now_s: 0.0,
            since_first_fresh: None,
        }
    }

    /// Enters the RT section once the warm-up after the first fresh
    /// measurement has run.
    fn enter_rt_after(&mut self, warmup_cycles: u64) {
        if !self.in_rt && self.since_first_fresh.is_some_and(|n| n >= warmup_cycles) {
            alloc::enter_rt_section();
            self.in_rt = true;
        }
    }

    /// Counts what happened while waiting and tells the logger.
    fn note(&mut self, events: &mut EventQueue<LoopEvent>, e: WaitEvent) {
        match e {
            WaitEvent::Overrun { cycle, missed } => {
                events.overrun(cycle, missed);
            }
            WaitEvent::ReadError => {
                self.report.io_errors += 1;
                events.event(self.cycle, io_event(IoPhase::Read, self.now_s));
            }
            WaitEvent::Timeout { waited_ns } => {
                self.report.lockstep_timeouts += 1;
                events.event(
                    self.cycle,
                    LoopEvent::LockstepTimeout {
                        time_s: self.now_s,
                        waited_ns,
                    },
                );
            }
        }
    }

    /// One cycle after its wake-up: operator requests at the boundary, the
    /// laws, the write, then the statistics, events, record and status,
    /// and whether to stop. Allocation-free.
    #[allow(clippy::too_many_arguments)]
    fn cycle<P: PlantIo>(
        &mut self,
        woken: Woken,
        io: &mut P,
        ctrl: &mut Controller,
        stats: &mut RtStats,
        opts: &LoopOptions,
        ports: &mut LoopPorts,
        shared: &LoopShared,
    ) -> Flow {
        let t_compute = now_ns();
        let cycle = self.cycle;
        if let Some(m) = &woken.fresh {
            self.last = *m;
        }
        if let Some(n) = self.since_first_fresh.as_mut() {
            *n += 1;
        } else if woken.fresh.is_some() {
            self.since_first_fresh = Some(0);
        }
        let time_ns = match &woken.wake {
            Some(w) => w.planned_ns,
            None => self.last.stamp_ns,
        };
        self.now_s = match &woken.wake {
            Some(w) => w.planned_ns.saturating_sub(self.epoch_ns) as f64 * 1e-9,
            None => self.last.stamp_ns as f64 * 1e-9,
        };
        let now_s = self.now_s;
        let applied = answer_requests(ctrl, ports, shared);
        let cmd: Command = ctrl.step(woken.fresh.as_ref(), now_s);
        let t_write = now_ns();
        if io.write(&cmd).is_err() {
            self.report.io_errors += 1;
            ports.events.event(cycle, io_event(IoPhase::Write, now_s));
        }
        let t_end = now_ns();

        let phases = PhaseTimes {
            read_ns: t_compute - woken.read_ns,
            compute_ns: t_write - t_compute,
            write_ns: t_end - t_write,
        };
        if let Some(w) = &woken.wake {
            stats.record_tick(w);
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
            let sup = ctrl.supervisor();
            let (tare_offset_n, tare_sigma_n, tare_state) = sup.tare();
            sink.push(&CycleRecord {
                cycle,
                time_ns,
                measurement: self.last,
                command: cmd,
                mode: cmd.mode,
                timing: CycleTiming {
                    wake_latency_ns: woken.wake.as_ref().map_or(0, |w| w.latency_ns),
                    read_ns: phases.read_ns,
                    compute_ns: phases.compute_ns,
                    write_ns: phases.write_ns,
                    tare_offset_n,
                    tare_sigma_n,
                    tare_state,
                    health: sup.health().0.map_or(0, |s| s.code()),
                },
            });
        }
        // A status after every applied request: the status (and a `get`
        // answered from it) never lags a change the operator was told of.
        if cmd.mode != self.last_mode || applied || cycle.is_multiple_of(opts.status_every.max(1)) {
            fill_status(&mut self.status, ctrl, stats, cycle, t_end);
            let _ = ports.status.push(self.status);
            self.last_mode = cmd.mode;
            shared.mode.store(cmd.mode as u64, Ordering::Relaxed);
        }
        self.cycle += 1;
        shared.progress.store(self.cycle, Ordering::Relaxed);
        self.identified |= cmd.mode == crate::protocol::mode::IDENTIFY;
        let identify_over = opts.identify
            && ((self.identified && cmd.mode != crate::protocol::mode::IDENTIFY)
                || cmd.faults != 0);
        if identify_over
            || opts.duration_s.is_some_and(|d| now_s >= d)
            || opts.max_cycles.is_some_and(|n| self.cycle >= n)
        {
            Flow::Stop
        } else {
            Flow::Continue
        }
    }

    /// Leaves the RT section, publishes safe outputs (zero torque, zero
    /// voltage, enable = 0) and a last status, and makes the report.
    fn finish<P: PlantIo>(
        mut self,
        io: &mut P,
        ctrl: &mut Controller,
        stats: &mut RtStats,
        ports: &mut LoopPorts,
    ) -> LoopReport {
        if self.in_rt {
            alloc::leave_rt_section();
        }
        let (a, f) = alloc::thread_rt_counts();
        self.report.rt_allocations = (a - self.alloc0.0, f - self.alloc0.1);
        let _ = ctrl.operator(request_kind::STOP);
        let mut safe = ctrl.step(None, self.now_s);
        safe.enable = 0;
        safe.torque = 0.0;
        safe.v_pa = [0.0; crate::protocol::MAX_CHANNELS];
        for _ in 0..3 {
            let _ = io.write(&safe);
        }
        forward_events(ctrl.events(), &mut ports.events, self.cycle, self.now_s);
        fill_status(&mut self.status, ctrl, stats, self.cycle, now_ns());
        let _ = ports.status.push(self.status);
        LoopReport {
            cycles: self.cycle,
            mode: ctrl.mode().wire(),
            faults: ctrl.faults(),
            time_s: self.now_s,
            identify_cycles: ctrl.supervisor().identify_cycle(),
            ..self.report
        }
    }
}

/// Answers every operator request queued, at the cycle boundary; true if
/// one was applied.
fn answer_requests(ctrl: &mut Controller, ports: &mut LoopPorts, shared: &LoopShared) -> bool {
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
    applied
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
    let mut pacer = Pacer::new(opts)?;
    let mut st = LoopState::new(ctrl);
    while !shared.stop.load(Ordering::Relaxed) {
        st.enter_rt_after(opts.warmup_cycles);
        let woken = pacer.next(io, &shared.stop, |e| st.note(&mut ports.events, e));
        if st.cycle(woken, io, ctrl, stats, opts, ports, shared) == Flow::Stop {
            break;
        }
    }
    Ok(st.finish(io, ctrl, stats, ports))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ControllerParams;
    use crate::io::{Endpoint, inprocess};
    use crate::protocol::clock::sleep_until;
    use crate::rt::events::{EventReceiver, event_queue};
    use flexlink_model::config::Config;

    const PERIOD_NS: u64 = 100_000;

    fn controller() -> Controller {
        let loaded = Config::load(None).expect("the default config");
        let cfg = &loaded.config;
        let params = ControllerParams::from_config(
            cfg,
            &loaded.gains,
            loaded.flexlink.as_ref(),
            cfg.control.piezo.enabled,
        )
        .expect("default params");
        Controller::new(params)
    }

    fn options(pacing: Pacing, period_ns: u64) -> LoopOptions {
        LoopOptions {
            pacing,
            period_ns,
            lockstep_timeout_ns: 1_000_000,
            duration_s: None,
            status_every: 1_000,
            warmup_cycles: 0,
            max_cycles: None,
            identify: false,
        }
    }

    /// The loop's ports and the far ends of its rings.
    struct Rig {
        ports: LoopPorts,
        events: EventReceiver<LoopEvent>,
        status: rtrb::Consumer<ControllerStatus>,
        _requests: rtrb::Producer<OperatorRequest>,
        _replies: rtrb::Consumer<OperatorReply>,
    }

    fn rig() -> Rig {
        let (events, events_rx) = event_queue(64);
        let (status, status_rx) = rtrb::RingBuffer::new(64);
        let (req_tx, requests) = rtrb::RingBuffer::new(4);
        let (replies, reply_rx) = rtrb::RingBuffer::new(4);
        Rig {
            ports: LoopPorts {
                record: None,
                events,
                status,
                requests,
                replies,
            },
            events: events_rx,
            status: status_rx,
            _requests: req_tx,
            _replies: reply_rx,
        }
    }

    fn sample(seq: u64, stamp_ns: u64) -> Measurement {
        Measurement {
            seq,
            stamp_ns,
            command_seq: seq.saturating_sub(1),
            ..Measurement::default()
        }
    }

    fn fresh(m: Measurement) -> Woken {
        Woken {
            wake: None,
            read_ns: now_ns(),
            fresh: Some(m),
        }
    }

    #[test]
    fn a_zero_realtime_period_is_refused_and_lockstep_needs_no_clock() {
        assert_eq!(
            Pacer::new(&options(Pacing::Realtime, 0)).err(),
            Some(ClockError::ZeroPeriod)
        );
        assert!(matches!(
            Pacer::new(&options(Pacing::Lockstep, 0)),
            Ok(Pacer::Lockstep {
                timeout_ns: 1_000_000,
                ..
            })
        ));
    }

    #[test]
    fn lockstep_next_gives_the_plants_answer() {
        let (mut io, mut ep) = inprocess::pair();
        let mut pacer = Pacer::new(&options(Pacing::Lockstep, PERIOD_NS)).unwrap();
        let m = sample(1, 0);
        ep.publish(&m).unwrap();
        let mut heard = Vec::new();
        let w = pacer.next(&mut io, &AtomicBool::new(false), |e| heard.push(e));
        assert_eq!(w.fresh, Some(m));
        assert_eq!(w.wake, None);
        assert!(heard.is_empty(), "{heard:?}");
    }

    #[test]
    fn lockstep_next_gives_up_on_a_silent_plant_and_on_stop() {
        let (mut io, _ep) = inprocess::pair();
        let mut pacer = Pacer::new(&options(Pacing::Lockstep, PERIOD_NS)).unwrap();
        let mut heard = Vec::new();
        let w = pacer.next(&mut io, &AtomicBool::new(false), |e| heard.push(e));
        assert_eq!(w.fresh, None);
        assert_eq!(
            heard,
            [WaitEvent::Timeout {
                waited_ns: 1_000_000
            }]
        );
        // A stop ends the wait at once, whatever the timeout (10 s here).
        let mut o = options(Pacing::Lockstep, PERIOD_NS);
        o.lockstep_timeout_ns = 10_000_000_000;
        let mut pacer = Pacer::new(&o).unwrap();
        heard.clear();
        let w = pacer.next(&mut io, &AtomicBool::new(true), |e| heard.push(e));
        assert_eq!(w.fresh, None);
        assert_eq!(
            heard,
            [WaitEvent::Timeout {
                waited_ns: 10_000_000_000
            }]
        );
    }

    /// A link that fails its first `failures` reads, then answers `m`.
    struct Flaky {
        failures: u32,
        m: Measurement,
    }

    impl PlantIo for Flaky {
        type Error = ();

        fn read(&mut self) -> Result<Option<Measurement>, ()> {
            if self.failures > 0 {
                self.failures -= 1;
                return Err(());
            }
            Ok(Some(self.m))
        }

        fn write(&mut self, _: &Command) -> Result<(), ()> {
            Ok(())
        }
    }

    #[test]
    fn every_failed_read_is_heard_and_both_pacings_go_on() {
        let m = sample(3, 200_000);
        let mut io = Flaky { failures: 2, m };
        let mut pacer = Pacer::new(&options(Pacing::Lockstep, PERIOD_NS)).unwrap();
        let mut heard = Vec::new();
        let w = pacer.next(&mut io, &AtomicBool::new(false), |e| heard.push(e));
        assert_eq!(w.fresh, Some(m));
        assert_eq!(heard, [WaitEvent::ReadError, WaitEvent::ReadError]);
        // Real time reads once per wake-up: a failed read is a cycle
        // without a measurement.
        let mut io = Flaky { failures: 1, m };
        let mut pacer = Pacer::new(&options(Pacing::Realtime, 1_000_000)).unwrap();
        heard.clear();
        let w = pacer.next(&mut io, &AtomicBool::new(false), |e| heard.push(e));
        assert_eq!(w.fresh, None);
        assert!(w.wake.is_some());
        assert!(heard.contains(&WaitEvent::ReadError), "{heard:?}");
    }

    #[test]
    fn realtime_next_wakes_on_the_grid_and_reports_an_overrun() {
        let period = 1_000_000;
        let (mut io, _ep) = inprocess::pair();
        let mut pacer = Pacer::new(&options(Pacing::Realtime, period)).unwrap();
        let stop = AtomicBool::new(false);
        let mut heard = Vec::new();
        let first = pacer.next(&mut io, &stop, |e| heard.push(e)).wake.unwrap();
        assert!(first.woke_ns >= first.planned_ns);
        // Overrun: the "cycle" ends 3.5 periods after its deadline.
        sleep_until(first.planned_ns + 3 * period + period / 2);
        heard.clear();
        let w = pacer.next(&mut io, &stop, |e| heard.push(e));
        let second = w.wake.unwrap();
        assert_eq!(w.fresh, None);
        assert_eq!((second.planned_ns - first.planned_ns) % period, 0);
        assert!(second.missed >= 3, "{second:?}");
        assert_eq!(
            heard,
            [WaitEvent::Overrun {
                cycle: 1,
                missed: second.missed
            }]
        );
    }

    #[test]
    fn a_lockstep_cycle_runs_on_the_plants_time_and_writes_its_command() {
        let (mut io, mut ep) = inprocess::pair();
        let mut ctrl = controller();
        let mut stats = RtStats::new(PERIOD_NS);
        let mut r = rig();
        let shared = LoopShared::default();
        let opts = options(Pacing::Lockstep, PERIOD_NS);
        let mut st = LoopState::new(&ctrl);
        let flow = st.cycle(
            fresh(sample(1, 250_000)),
            &mut io,
            &mut ctrl,
            &mut stats,
            &opts,
            &mut r.ports,
            &shared,
        );
        assert_eq!(flow, Flow::Continue);
        assert_eq!(st.now_s, 250_000.0 * 1e-9);
        assert_eq!(st.cycle, 1);
        assert_eq!(st.since_first_fresh, Some(0));
        assert_eq!(shared.progress.load(Ordering::Relaxed), 1);
        let cmd = ep.read_command().unwrap().expect("the cycle's command");
        assert_eq!(cmd.mode, ctrl.mode().wire());
        // The first cycle always publishes a status; lockstep records no
        // wake-up.
        let status = r.status.pop().expect("a status");
        assert_eq!(status.mode, cmd.mode);
        assert_eq!(shared.mode.load(Ordering::Relaxed), cmd.mode as u64);
        assert_eq!(stats.ticks(), 0);

        // No answer next time: the last measurement (and its time) holds.
        let flow = st.cycle(
            Woken {
                wake: None,
                read_ns: now_ns(),
                fresh: None,
            },
            &mut io,
            &mut ctrl,
            &mut stats,
            &opts,
            &mut r.ports,
            &shared,
        );
        assert_eq!(flow, Flow::Continue);
        assert_eq!(st.now_s, 250_000.0 * 1e-9);
        assert_eq!(st.last.seq, 1);
        assert_eq!(st.since_first_fresh, Some(1));
        while r.events.pop().is_some() {}
    }

    #[test]
    fn a_realtime_cycle_takes_its_deadline_as_its_time() {
        let (mut io, _ep) = inprocess::pair();
        let mut ctrl = controller();
        let mut stats = RtStats::new(PERIOD_NS);
        let mut r = rig();
        let shared = LoopShared::default();
        let opts = options(Pacing::Realtime, PERIOD_NS);
        let mut st = LoopState::new(&ctrl);
        st.epoch_ns = 1_000_000;
        let wake = Wake {
            cycle: 0,
            planned_ns: 1_000_000 + 5 * PERIOD_NS,
            woke_ns: 1_000_000 + 5 * PERIOD_NS + 7,
            latency_ns: 7,
            missed: 0,
        };
        let woken = Woken {
            wake: Some(wake),
            read_ns: now_ns(),
            fresh: Some(sample(1, 42)),
        };
        st.cycle(
            woken,
            &mut io,
            &mut ctrl,
            &mut stats,
            &opts,
            &mut r.ports,
            &shared,
        );
        assert!((st.now_s - 5.0 * PERIOD_NS as f64 * 1e-9).abs() < 1e-15);
        assert_eq!(stats.ticks(), 1);
        assert_eq!(stats.worst_latency(), (7, 0));
    }

    #[test]
    fn a_cycle_says_stop_at_the_duration_and_at_max_cycles() {
        let (mut io, _ep) = inprocess::pair();
        let mut ctrl = controller();
        let mut stats = RtStats::new(PERIOD_NS);
        let mut r = rig();
        let shared = LoopShared::default();
        let mut opts = options(Pacing::Lockstep, PERIOD_NS);
        opts.duration_s = Some(1e-3);
        let mut st = LoopState::new(&ctrl);
        let mut step = |st: &mut LoopState, m, opts: &LoopOptions| {
            st.cycle(
                fresh(m),
                &mut io,
                &mut ctrl,
                &mut stats,
                opts,
                &mut r.ports,
                &shared,
            )
        };
        assert_eq!(step(&mut st, sample(1, 900_000), &opts), Flow::Continue);
        assert_eq!(step(&mut st, sample(2, 1_000_000), &opts), Flow::Stop);
        opts.duration_s = None;
        opts.max_cycles = Some(3);
        assert_eq!(step(&mut st, sample(3, 1_100_000), &opts), Flow::Stop);
    }

    #[test]
    fn finish_leaves_the_outputs_safe_and_reports_the_cycles() {
        let (mut io, mut ep) = inprocess::pair();
        let mut ctrl = controller();
        let mut stats = RtStats::new(PERIOD_NS);
        let mut r = rig();
        let shared = LoopShared::default();
        let opts = options(Pacing::Lockstep, PERIOD_NS);
        let mut st = LoopState::new(&ctrl);
        st.cycle(
            fresh(sample(1, 300_000)),
            &mut io,
            &mut ctrl,
            &mut stats,
            &opts,
            &mut r.ports,
            &shared,
        );
        st.note(&mut r.ports.events, WaitEvent::ReadError);
        st.note(&mut r.ports.events, WaitEvent::Timeout { waited_ns: 5 });
        let report = st.finish(&mut io, &mut ctrl, &mut stats, &mut r.ports);
        assert_eq!(report.cycles, 1);
        assert_eq!(report.io_errors, 1);
        assert_eq!(report.lockstep_timeouts, 1);
        assert_eq!(report.time_s, 300_000.0 * 1e-9);
        let safe = ep.read_command().unwrap().expect("the safe command");
        assert_eq!((safe.enable, safe.torque), (0, 0.0));
        assert!(safe.v_pa.iter().all(|&v| v == 0.0));
    }
}
