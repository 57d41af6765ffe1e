//! The supervisor: the controller's modes, its interlocks, and the operator
//! requests that move it between them.
//!
//! ```text
//!            start / autostart        force > contact_threshold     |f − f_d| ≤ band·f_d for 50 ms
//!   Idle ───────────────────► Approach ─────────────────────► Contact ─────────────────────► Regulate
//!    ▲                          │            any interlock (in any active mode)                 │
//!    │ reset                    └──────────────────────────► Fault ◄────────────────────────────┘
//!    ├──────────────────────────────────────────────────────── │            (latched)
//!    │ reset                     stop (from Idle or any active mode), plant FINISHED
//!    └──────────────── Stopped ◄────────────────────────────────
//! ```
//!
//! It is a pure state machine fed once per control cycle, in two phases:
//! [`Supervisor::observe`] screens this cycle's measurement (if any) and
//! makes the measurement-driven transitions, then the controller runs the
//! law for the resulting mode and hands its request to
//! [`Supervisor::check_request`], which may still fault. It never reads a
//! clock (time is passed in), never allocates and never formats: what
//! happened is reported as small `Copy` [`Event`]s in a fixed [`Events`]
//! buffer that the loop forwards to a logger thread.
//!
//! # Active and passive modes
//! Approach, Contact and Regulate are *active*: the controller commands
//! motion (`enable = 1`), and every interlock below is armed. Idle, Fault
//! and Stopped are *passive*: outputs are safe (`enable = 0`, zero torque,
//! zero voltages), measurements are still screened and rejections counted,
//! but nothing latches — there is nothing to protect, and a plant that is
//! not running yet must not fault an idle controller.
//!
//! # Counted rejections (not faults by themselves)
//! A measurement is *rejected* — counted, reported as
//! [`Event::Rejected`], and treated exactly as if nothing had arrived this
//! cycle (the laws run on the last accepted sample, held) — when:
//! - a field is NaN or ±∞, or out of range: |θ| > `supervisor.theta_range`,
//!   |θ̇| > `theta_dot_range`, |v_ps,i| > `vps_range` (valid channels only),
//!   force below −`control.force.contact_threshold` (a reading that
//!   negative is beyond sensor noise; slightly negative readings out of
//!   contact are accepted as they come), or `channels` > 8;
//! - its sequence number is 0, repeats the last one, runs backwards, or
//!   jumps over `supervisor.stale_cycles` or more samples; such a jump
//!   re-anchors the expected sequence at the new value; running backwards
//!   re-anchors only in a passive mode (a restarted plant). A smaller jump
//!   (fewer samples lost than `stale_cycles`) is what newest-wins delivery
//!   between two free-running clocks does now and then: the newer sample is
//!   valid, so it is accepted and the lost samples are counted
//!   ([`Supervisor::skipped`]);
//! - its time stamp does not increase;
//! - its channel count differs from the configured one in Stopped (in Idle
//!   and the active modes that is a fault, see below).
//!
//! `supervisor.max_consecutive_rejects` rejections in a row, in an active
//! mode, latch [`fault::INVALID_MEASUREMENT`] or [`fault::SEQUENCE`]
//! (after the kind of the last one). A rejected cycle also counts towards
//! the stale interlock.
//!
//! # Faults (latched at once, in an active mode)
//! - [`fault::STALE_MEASUREMENT`]: `supervisor.stale_cycles` cycles in a row
//!   without an accepted measurement;
//! - [`fault::INVALID_MEASUREMENT`], [`fault::SEQUENCE`]: as above;
//! - [`fault::FORCE_LIMIT`]: an accepted force above `supervisor.force_limit`;
//! - [`fault::TORQUE_LIMIT`], [`fault::VOLTAGE_LIMIT`]: a law's request,
//!   before saturation, above `supervisor.torque_fault` or `voltage_fault`;
//! - [`fault::NON_FINITE_OUTPUT`]: a law produced NaN or ±∞ (a bug guard);
//! - [`fault::CHANNEL_MISMATCH`]: a measurement with a channel count other
//!   than the configured one, also in Idle (the two sides disagree about the
//!   hardware, so nothing may start);
//! - [`fault::PLANT_WATCHDOG`]: the plant's cumulative trip count
//!   ([`Measurement::watchdog_trips`], protocol v2) rose, on any
//!   measurement that acknowledges a command sent in this activation —
//!   whatever sequence gap comes with it, and even if the sample is
//!   rejected for that gap (a controller frozen for longer than the
//!   watchdog timeout sees exactly that: a jump, and the trip already
//!   cleared by its next command); or an accepted measurement of this
//!   activation carries `WATCHDOG_TRIPPED`. A trip left over from before
//!   `start` does not count.
//!
//! A fault moves to Fault and stays there; only `reset` leaves it.
//! Several bits may latch in one cycle; the first is kept apart.
//!
//! # Operator requests
//! - `start`: Idle or Stopped → Approach; refused unless the last accepted
//!   measurement is fresh (fewer than `stale_cycles` cycles old).
//! - `stop`: Idle or any active mode → Stopped (Stopped: accepted, no
//!   change). Refused in Fault: a latched fault is left only by `reset`,
//!   so that `stop` followed by `start` cannot bypass it.
//! - `reset`: Fault or Stopped → Idle; clears the faults and re-anchors the
//!   measurement sequence.
//!
//! `supervisor.autostart` starts the approach on the first accepted
//! measurement after construction, once; after a `reset` the operator
//! starts again explicitly.
//!
//! The plant's FINISHED flag in an active mode moves to Stopped (the end of
//! the run).
//!
//! # Identify (the identification experiment, issue 16)
//! ```text
//!   Idle / Stopped ──identify──► Identify ──plan done──► Stopped
//!                                   │ ├── |tared force| > identify.force_guard ──► Fault (IDENTIFY_GUARD)
//!                                   │ └── any interlock above ──► Fault
//!                                   └── stop / plant FINISHED ──► Stopped
//! ```
//! Identify is an *active* mode: every interlock above stays armed. The
//! hub is held by the joint PD at the angle it had on entry and the plan's
//! excitation ([`flexlink_model::identify`]) is added; structural control is off.
//! `identify` is refused like `start` (wrong mode, a latched fault, no
//! fresh measurement), without a plan, and while the tip touches: a last
//! tared force above `identify.force_guard`. On entry the force sensor is
//! tared again (during the plan's hold); while the tare runs, a raw force
//! beyond `max_tare_offset + force_guard`, or a tare that ends at a rise,
//! trips the guard; after it, a tared force of magnitude above the guard
//! does. The supervisor counts the experiment's cycles
//! ([`Supervisor::identify_cycle`], 0 on the first Identify cycle) and
//! moves to Stopped when the plan's `total_cycles` have run, so a
//! recording holds exactly that many commands with mode IDENTIFY.
//! `SupervisorParams::autostart_identify` makes the autostart enter
//! Identify instead of Approach (`flexlinkd --identify`); refused there
//! because the tip touches, it latches the guard.

pub mod contact;
pub mod health;
mod params;
pub mod readback;
pub mod tare;

use core::fmt;

pub use contact::{ContactDetector, DetectorParams};
pub use health::{Alarm, HealthMonitor, HealthParams, Symptom};
pub use readback::{Disagreement, ReadbackMonitor, ReadbackParams};
pub use tare::{ForceTare, Tare, TareParams, TareRefusal, TareStep};

use crate::law::{ChannelVector, MAX_CHANNELS, mask};
use crate::protocol::{Command, Measurement, fault, mode, plant_status};
use flexlink_model::format::Compact;

/// How long |f − f_d| ≤ band·f_d must hold before Contact → Regulate [s].
/// 50 ms is several periods of the first contact mode (≈ 30 Hz) and far
/// beyond the impact transients of the higher ones.
pub const SETTLE_DWELL_S: f64 = 0.05;

/// The capacity of an [`Events`] buffer; enough for the worst cycle (a
/// rejection, every fault bit and two mode changes).
pub const EVENT_CAPACITY: usize = 16;

/// The controller's modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Outputs safe, waiting for `start`.
    Idle,
    /// Free motion: the joint PD tracks the tip-speed ramp.
    Approach,
    /// Contact seen: the force law runs, the force has not settled.
    Contact,
    /// The force has settled inside the band.
    Regulate,
    /// A fault latched; outputs safe until `reset`.
    Fault,
    /// Stopped by the operator or at the end of the run; outputs safe.
    Stopped,
    /// The identification experiment: the hub held, the plan's excitation
    /// added, structural control off.
    Identify,
}

impl Mode {
    /// The wire value ([`crate::protocol::mode`]).
    pub const fn wire(self) -> u32 {
        match self {
            Self::Idle => mode::IDLE,
            Self::Approach => mode::APPROACH,
            Self::Contact => mode::CONTACT,
            Self::Regulate => mode::REGULATE,
            Self::Fault => mode::FAULT,
            Self::Stopped => mode::STOPPED,
            Self::Identify => mode::IDENTIFY,
        }
    }

    /// The mode for a wire value, if it is one.
    pub const fn from_wire(value: u32) -> Option<Self> {
        match value {
            mode::IDLE => Some(Self::Idle),
            mode::APPROACH => Some(Self::Approach),
            mode::CONTACT => Some(Self::Contact),
            mode::REGULATE => Some(Self::Regulate),
            mode::FAULT => Some(Self::Fault),
            mode::STOPPED => Some(Self::Stopped),
            mode::IDENTIFY => Some(Self::Identify),
            _ => None,
        }
    }

    /// True in Approach, Contact, Regulate and Identify: the controller
    /// commands motion and the interlocks are armed.
    pub const fn is_active(self) -> bool {
        matches!(
            self,
            Self::Approach | Self::Contact | Self::Regulate | Self::Identify
        )
    }

    /// The mode's name in lower case, from the protocol's one table of
    /// mode names ([`crate::protocol::mode::NAMES`]).
    pub const fn name(self) -> &'static str {
        let names = &mode::NAMES[self.wire() as usize];
        names.lower
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An operator request that changes the mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// Idle or Stopped → Approach.
    Start,
    /// → Stopped.
    Stop,
    /// Fault or Stopped → Idle, clearing faults.
    Reset,
    /// Idle or Stopped → Identify: the identification experiment.
    Identify,
}

impl Operator {
    /// The request for a [`crate::protocol::request_kind`] value (only
    /// START, STOP and RESET are operator requests).
    pub const fn from_wire(kind: u32) -> Option<Self> {
        use crate::protocol::request_kind;
        match kind {
            request_kind::START => Some(Self::Start),
            request_kind::STOP => Some(Self::Stop),
            request_kind::RESET => Some(Self::Reset),
            request_kind::IDENTIFY => Some(Self::Identify),
            _ => None,
        }
    }

    /// The request's name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Start => "start",
            Self::Stop => "stop",
            Self::Reset => "reset",
            Self::Identify => "identify",
        }
    }
}

/// Why the mode changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cause {
    /// An operator request.
    Operator(Operator),
    /// `supervisor.autostart` on the first accepted measurement.
    Autostart,
    /// The tared force stayed above the contact threshold for
    /// `control.force.contact_debounce` samples ([`contact`]).
    ContactDetected,
    /// In contact, the tared force stayed below half the threshold for
    /// `control.force.contact_loss_seconds`: back to the approach law.
    ContactLost,
    /// The force stayed in the settle band for [`SETTLE_DWELL_S`].
    Settled,
    /// A fault latched.
    Fault,
    /// The plant reported the end of its run.
    RunFinished,
    /// The identification experiment ran all its cycles.
    IdentifyFinished,
}

/// A measurement field, for rejection reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// θ.
    Theta,
    /// θ̇.
    ThetaDot,
    /// The contact force.
    Force,
    /// v_ps of a channel.
    VPs(u8),
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Theta => f.write_str("theta"),
            Self::ThetaDot => f.write_str("theta_dot"),
            Self::Force => f.write_str("force"),
            Self::VPs(i) => write!(f, "v_ps[{i}]"),
        }
    }
}

/// Why a measurement was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rejection {
    /// A field was NaN or ±∞.
    NonFinite(Field),
    /// A field was beyond its configured range.
    OutOfRange(Field),
    /// The tared force was below −max(`control.force.contact_threshold`,
    /// 8σ̂) (before a tare: below −(`max_tare_offset` +
    /// `contact_threshold`), beyond any offset a tare accepts).
    NegativeForce,
    /// `channels` exceeded [`MAX_CHANNELS`].
    ChannelCount {
        /// The value received.
        got: u32,
    },
    /// `channels` differed from the configured count.
    ChannelMismatch {
        /// The configured count.
        expected: u32,
        /// The value received.
        got: u32,
    },
    /// `seq` was 0 (sequences start at 1).
    ZeroSequence,
    /// `seq` repeated the last one.
    Repeated {
        /// The repeated value.
        seq: u64,
    },
    /// `seq` ran backwards.
    Backwards {
        /// The last accepted sequence.
        last: u64,
        /// The value received.
        got: u64,
    },
    /// `seq` skipped ahead.
    Jumped {
        /// The value expected.
        expected: u64,
        /// The value received.
        got: u64,
    },
    /// `stamp_ns` did not increase.
    StampNotIncreasing {
        /// The last stamp [ns].
        last_ns: u64,
        /// The stamp received [ns].
        got_ns: u64,
    },
}

impl Rejection {
    /// The [`fault`] bit that repeated rejections of this kind latch.
    pub const fn fault_bit(&self) -> u32 {
        match self {
            Self::ZeroSequence
            | Self::Repeated { .. }
            | Self::Backwards { .. }
            | Self::Jumped { .. }
            | Self::StampNotIncreasing { .. } => fault::SEQUENCE,
            Self::ChannelMismatch { .. } => fault::CHANNEL_MISMATCH,
            Self::NonFinite(_)
            | Self::OutOfRange(_)
            | Self::NegativeForce
            | Self::ChannelCount { .. } => fault::INVALID_MEASUREMENT,
        }
    }
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFinite(field) => write!(f, "{field} is not finite"),
            Self::OutOfRange(field) => write!(f, "{field} is out of its supervisor range"),
            Self::NegativeForce => write!(
                f,
                "tared force is below -max(control.force.contact_threshold, 8 x sigma): \
                 expected >= 0 within the tared noise"
            ),
            Self::ChannelCount { got } => {
                write!(f, "channels = {got}: expected at most {MAX_CHANNELS}")
            }
            Self::ChannelMismatch { expected, got } => {
                write!(f, "channels = {got}: expected {expected} (piezo.stations)")
            }
            Self::ZeroSequence => write!(f, "seq = 0: sequences start at 1"),
            Self::Repeated { seq } => write!(f, "seq = {seq} repeated"),
            Self::Backwards { last, got } => {
                write!(f, "seq = {got} ran backwards: expected {}", last + 1)
            }
            Self::Jumped { expected, got } => write!(f, "seq = {got} jumped: expected {expected}"),
            Self::StampNotIncreasing { last_ns, got_ns } => write!(
                f,
                "stamp_ns = {got_ns} did not increase: expected > {last_ns}"
            ),
        }
    }
}

/// Something the loop should log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The mode changed.
    ModeChanged {
        /// The old mode.
        from: Mode,
        /// The new mode.
        to: Mode,
        /// Why.
        cause: Cause,
    },
    /// A fault bit latched (reported once per bit).
    FaultLatched {
        /// The [`fault`] bit.
        bit: u32,
    },
    /// A measurement was rejected.
    Rejected {
        /// Its sequence number.
        seq: u64,
        /// Why.
        reason: Rejection,
    },
    /// The force sensor's tare finished; contact detection is armed.
    TareFinished {
        /// The tare.
        tare: Tare,
        /// The contact threshold it gives [N].
        threshold: f64,
    },
    /// The tare was refused ([`fault::FORCE_SENSOR`] latches).
    TareRefused(TareRefusal),
    /// The health monitor raised an alarm and the supervisor degraded.
    Health {
        /// What it saw.
        symptom: Symptom,
        /// What the supervisor did.
        action: HealthAction,
    },
    /// The driver's output readback disagreed with the commands in effect
    /// ([`fault::READBACK`] latches).
    Readback(Disagreement),
}

/// The degrade step taken on a health alarm, in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HealthAction {
    /// Structural control off: Eq. 9 (and the approach law) alone.
    StructuralOff,
    /// A safe stop: [`fault::LIMIT_CYCLE`] latches, outputs safe.
    SafeStop,
}

/// What the controller must change after [`Supervisor::outputs`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Degrade {
    /// Switch structural control off.
    StructuralOff,
}

/// A fixed-capacity event buffer; overflow is counted, never allocated.
#[derive(Debug, Clone, Default)]
pub struct Events {
    buf: heapless::Vec<Event, EVENT_CAPACITY>,
    dropped: u64,
}

impl Events {
    /// An empty buffer.
    pub const fn new() -> Self {
        Self {
            buf: heapless::Vec::new(),
            dropped: 0,
        }
    }

    /// Appends `event`, or counts it as dropped if the buffer is full.
    #[inline]
    pub fn push(&mut self, event: Event) {
        if self.buf.push(event).is_err() {
            self.dropped += 1;
        }
    }

    /// The events held.
    pub fn as_slice(&self) -> &[Event] {
        &self.buf
    }

    /// Forgets the events held (the drop count stays).
    pub fn clear(&mut self) {
        self.buf.clear();
    }

    /// Events dropped for lack of room since construction.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The supervisor's limits and thresholds, from `[supervisor]` and
/// `[control.force]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorParams {
    /// The configured piezo channel count m.
    pub channels: u32,
    /// `supervisor.stale_cycles` [-], ≥ 1.
    pub stale_cycles: u32,
    /// `supervisor.max_consecutive_rejects` [-], ≥ 1.
    pub max_consecutive_rejects: u32,
    /// `supervisor.force_limit` [N].
    pub force_limit: f64,
    /// `supervisor.torque_fault` [N·m].
    pub torque_fault: f64,
    /// `supervisor.voltage_fault` [V].
    pub voltage_fault: f64,
    /// `supervisor.theta_range` [rad].
    pub theta_range: f64,
    /// `supervisor.theta_dot_range` [rad/s].
    pub theta_dot_range: f64,
    /// `supervisor.vps_range` [V].
    pub vps_range: f64,
    /// The force sensor's tare; its `floor` (`control.force.contact_threshold`)
    /// is also the floor of the contact detector's levels and of the
    /// negative-force tolerance.
    pub tare: TareParams,
    /// Contact detection.
    pub detector: DetectorParams,
    /// The health monitor.
    pub health: HealthParams,
    /// The output readback interlock.
    pub readback: ReadbackParams,

    /// `control.force.settle_band` [-].
    pub settle_band: f64,
    /// The desired force f_d at start-up [N] (`control.force.desired`).
    /// The supervisor holds the f_d in effect ([`Supervisor::desired_force`]):
    /// the settle band, the tare's largest threshold (f_d/2) and the force
    /// law read it there.
    pub desired_force: f64,
    /// The settle dwell [s] ([`SETTLE_DWELL_S`]).
    pub settle_dwell: f64,
    /// `supervisor.autostart`.
    pub autostart: bool,
    /// The autostart enters Identify instead of Approach
    /// (`flexlinkd --identify`).
    pub autostart_identify: bool,
    /// The cycles of the identification experiment
    /// (`identify::Plan::total_cycles`); 0: no experiment, `identify` is
    /// refused.
    pub identify_total: u64,
    /// `identify.force_guard` [N].
    pub identify_guard: f64,
}

/// An accepted measurement, reduced to what the laws use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Its sequence number.
    pub seq: u64,
    /// Its plant time stamp [ns].
    pub stamp_ns: u64,
    /// θ [rad], + towards the surface.
    pub theta: f64,
    /// θ̇ [rad/s].
    pub theta_dot: f64,
    /// Contact force [N], + in compression.
    pub force: f64,
    /// v_ps [V], zero beyond the channel count.
    pub v_ps: ChannelVector,
    /// [`plant_status`] flags.
    pub status: u32,
}

/// What [`Supervisor::observe`] decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The mode for this cycle's law.
    pub mode: Mode,
    /// True if this cycle's measurement was accepted.
    pub fresh: bool,
    /// The last accepted sample (this cycle's if `fresh`), held.
    pub sample: Option<Sample>,
}

/// Why an operator request was refused; nothing changed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OperatorRefusal {
    /// The request does not apply in this mode.
    WrongMode {
        /// The request.
        request: Operator,
        /// The current mode.
        mode: Mode,
    },
    /// A fault is latched: only `reset` clears it.
    FaultLatched {
        /// The latched [`fault`] bits.
        faults: u32,
    },
    /// `start` needs an accepted measurement fewer than
    /// `supervisor.stale_cycles` cycles old.
    NoFreshMeasurement,
    /// `identify` without an identification plan.
    NoExperiment,
    /// `identify` while the tip touches: the last tared force exceeds
    /// `identify.force_guard`.
    TipInContact {
        /// The last tared force [N].
        force: f64,
        /// `identify.force_guard` [N].
        guard: f64,
    },
}

impl fmt::Display for OperatorRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::WrongMode { request, mode } => {
                let allowed = match request {
                    Operator::Start | Operator::Identify => "idle or stopped",
                    Operator::Stop => "idle, approach, contact, regulate, identify or stopped",
                    Operator::Reset => "fault or stopped",
                };
                write!(
                    f,
                    "{} refused in mode {mode}: expected {allowed}",
                    request.name()
                )
            }
            Self::FaultLatched { faults } => write!(
                f,
                "refused: faults 0x{faults:x} are latched; reset clears them"
            ),
            Self::NoFreshMeasurement => write!(
                f,
                "refused: no fresh valid measurement (the plant is not publishing, or its samples are rejected)"
            ),
            Self::NoExperiment => write!(f, "identify refused: no identification plan configured"),
            Self::TipInContact { force, guard } => write!(
                f,
                "identify refused: the tip touches (tared force {:.3} N, identify.force_guard {} N); \
                 move it free of the surface",
                force,
                Compact(*guard)
            ),
        }
    }
}

impl std::error::Error for OperatorRefusal {}

/// The supervisor state machine.
#[derive(Debug, Clone)]
pub struct Supervisor {
    params: SupervisorParams,
    mode: Mode,
    faults: u32,
    first_fault: u32,
    autostart_pending: bool,
    last_seq: Option<u64>,
    skipped: u64,
    last_stamp: Option<u64>,
    last_good: Option<Sample>,
    cycles_since_accept: u32,
    consecutive_rejects: u32,
    rejections: u64,
    settle_since: Option<f64>,
    /// Seq of the first command sent in this activation, 0 if none yet.
    armed_seq: u64,
    tare: ForceTare,
    detector: ContactDetector,
    health: HealthMonitor,
    /// The monitor switched structural control off in this activation.
    degraded: bool,
    /// Health alarms since construction.
    alarms: u64,
    /// The plant's watchdog trip count as last seen, and the `seq` of the
    /// sample that carried it (protocol v2).
    trips_seen: Option<(u64, u64)>,
    desired_force: f64,
    /// The identification experiment's cycle (see the module docs).
    identify_cycle: u64,
    readback: ReadbackMonitor,
    link: LinkCounters,
    /// `command_seq` of the last lockstep measurement received.
    last_command_seq: Option<u64>,
}

/// What the supervisor counted of the link to the plant (protocol v4,
/// `ControllerStatus::link_*`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Samples lost in forward `seq` jumps, small (accepted) or not.
    pub seq_gaps: u64,
    /// Measurements whose stamp did not increase.
    pub repeated_stamps: u64,
    /// Lockstep samples beyond one per command: a `command_seq` answered
    /// before, or a `seq` jump (a lockstep reader is never late, so the
    /// samples it did not see were extra answers).
    pub double_answers: u64,
    /// Measurements with an output readback.
    pub readback_samples: u64,
}

impl Supervisor {
    /// A supervisor in Idle with no measurement yet.
    pub fn new(params: SupervisorParams) -> Self {
        Self {
            params,
            mode: Mode::Idle,
            faults: 0,
            first_fault: 0,
            autostart_pending: params.autostart,
            last_seq: None,
            skipped: 0,
            last_stamp: None,
            last_good: None,
            cycles_since_accept: u32::MAX,
            consecutive_rejects: 0,
            rejections: 0,
            settle_since: None,
            armed_seq: 0,
            trips_seen: None,
            desired_force: params.desired_force,
            tare: ForceTare::new(params.tare),
            detector: ContactDetector::new(params.detector, params.tare.floor),
            health: HealthMonitor::new(params.health),
            degraded: false,
            alarms: 0,
            identify_cycle: 0,
            readback: ReadbackMonitor::new(params.readback, params.channels as usize),
            link: LinkCounters::default(),
            last_command_seq: None,
        }
    }

    /// The identification experiment's cycle: in Identify, this cycle's
    /// index from the first Identify cycle (the plan's `n`); after it, the
    /// cycles it ran (`identify_total` if it completed).
    pub fn identify_cycle(&self) -> u64 {
        self.identify_cycle
    }

    /// What the supervisor counted of the link to the plant.
    pub fn link(&self) -> LinkCounters {
        LinkCounters {
            readback_samples: self.readback.samples(),
            ..self.link
        }
    }

    /// Records the command sent this cycle, for the readback interlock.
    pub fn sent(&mut self, cmd: &Command) {
        self.readback.sent(cmd);
    }

    /// The force tare in use: `(offset, σ̂)` [N] and its state: 0 no
    /// sample yet, 1 running (the offset is the running mean), 2 final
    /// (`ControllerStatus::tare_state`).
    pub fn tare(&self) -> (f64, f64, u32) {
        let state = if self.tare.result().is_some() {
            2
        } else if self.tare.samples() > 0 {
            1
        } else {
            0
        };
        (self.tare.offset(), self.tare.sigma(), state)
    }

    /// The contact threshold armed now [N] (the floor before a tare).
    pub fn contact_threshold(&self) -> f64 {
        self.detector.on()
    }

    /// The health monitor's last unhealthy symptom, if the last window was,
    /// and the alarms raised since construction.
    pub fn health(&self) -> (Option<Symptom>, u64) {
        (self.health.symptom(), self.alarms)
    }

    /// True once the health monitor switched structural control off in
    /// this activation.
    pub fn degraded(&self) -> bool {
        self.degraded
    }

    /// The tolerance below zero of a tared force [N]: the single-sample
    /// contact level mirrored, max(floor, 8σ̂), which Gaussian noise never
    /// reaches; before a tare, any offset the tare would accept.
    fn negative_tolerance(&self) -> f64 {
        let p = &self.params;
        match self.tare.result() {
            Some(t) => p.tare.floor.max(contact::FAST_SIGMAS * t.sigma),
            None => p.tare.max_offset + p.tare.floor,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The latched [`fault`] bits.
    pub fn faults(&self) -> u32 {
        self.faults
    }

    /// The fault bit that latched first, 0 if none.
    pub fn first_fault(&self) -> u32 {
        self.first_fault
    }

    /// Samples lost in small forward jumps (accepted, see the module docs).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Measurements rejected since construction.
    pub fn rejections(&self) -> u64 {
        self.rejections
    }

    /// The last accepted sample.
    pub fn last_sample(&self) -> Option<&Sample> {
        self.last_good.as_ref()
    }

    /// Its parameters.
    pub fn params(&self) -> &SupervisorParams {
        &self.params
    }

    /// The desired force [N] used for the settle band.
    pub fn desired_force(&self) -> f64 {
        self.desired_force
    }

    /// Sets the desired force [N] used for the settle band and the tare's
    /// largest usable threshold (a live f_d change, applied by the
    /// controller at a cycle boundary).
    pub fn set_desired_force(&mut self, f_d: f64) {
        self.desired_force = f_d;
        self.settle_since = None;
    }

    /// Phase 3 of an active cycle: tells the health monitor whether an
    /// output was clamped (`saturated`) and Σ v_pa,i² of the commanded
    /// plate voltages (`v_sq` [V²]), with `structural` control on or not.
    /// On an alarm it degrades one step: returns
    /// [`Degrade::StructuralOff`] for the controller to apply, or, if
    /// structural control is already off, latches
    /// [`fault::LIMIT_CYCLE`]. Returns the mode the command must carry.
    pub fn outputs(
        &mut self,
        saturated: bool,
        v_sq: f64,
        structural: bool,
        events: &mut Events,
    ) -> (Mode, Option<Degrade>) {
        if !self.mode.is_active() {
            return (self.mode, None);
        }
        if self.mode == Mode::Identify {
            self.identify_cycle += 1;
        }
        let Some(alarm) = self
            .health
            .cycle(saturated, self.mode == Mode::Regulate, v_sq)
        else {
            return (self.mode, None);
        };
        self.alarms += 1;
        if structural && !self.degraded {
            self.degraded = true;
            events.push(Event::Health {
                symptom: alarm.symptom,
                action: HealthAction::StructuralOff,
            });
            return (self.mode, Some(Degrade::StructuralOff));
        }
        events.push(Event::Health {
            symptom: alarm.symptom,
            action: HealthAction::SafeStop,
        });
        self.latch(fault::LIMIT_CYCLE, events);
        (self.mode, None)
    }

    fn transition(&mut self, to: Mode, cause: Cause, events: &mut Events) {
        if to == self.mode {
            return;
        }
        events.push(Event::ModeChanged {
            from: self.mode,
            to,
            cause,
        });
        if !to.is_active() {
            self.armed_seq = 0;
        }
        if self.mode == Mode::Idle {
            self.autostart_pending = false;
        }
        // A new approach (from a passive mode) tares again and starts with
        // structural control as configured; a lost contact keeps the tare.
        if to == Mode::Approach && !self.mode.is_active() {
            self.tare.reset();
            let floor = self.params.tare.floor;
            self.detector.arm(floor, floor);
            self.degraded = false;
        }
        if to == Mode::Approach {
            self.detector.clear();
        }
        if to == Mode::Identify {
            // The experiment tares the sensor again in its hold.
            self.tare.reset();
            let floor = self.params.tare.floor;
            self.detector.arm(floor, floor);
            self.detector.clear();
            self.degraded = false;
            self.identify_cycle = 0;
        }
        self.health.reset();
        self.settle_since = None;
        self.mode = to;
    }

    fn latch(&mut self, bit: u32, events: &mut Events) {
        if self.faults & bit == 0 {
            self.faults |= bit;
            if self.first_fault == 0 {
                self.first_fault = bit;
            }
            events.push(Event::FaultLatched { bit });
        }
        self.transition(Mode::Fault, Cause::Fault, events);
    }

    /// Notes the plant's cumulative watchdog trip count of `m` (any
    /// measurement received, accepted or not) and says whether it rose. A
    /// lower count comes from a restarted plant only if `seq` ran back too;
    /// otherwise (a repeated or corrupted sample) it is ignored, so that it
    /// cannot fake a rise on the next sample.
    fn trips_rose(&mut self, m: &Measurement) -> bool {
        match self.trips_seen {
            Some((count, _)) if m.watchdog_trips > count => {
                self.trips_seen = Some((m.watchdog_trips, m.seq));
                true
            }
            Some((count, seq)) if m.watchdog_trips < count && m.seq >= seq => false,
            _ => {
                self.trips_seen = Some((m.watchdog_trips, m.seq));
                false
            }
        }
    }

    /// Checks sequence, stamp and fields; updates the sequence anchor.
    fn screen(&mut self, m: &Measurement) -> Result<Sample, Rejection> {
        if m.seq == 0 {
            return Err(Rejection::ZeroSequence);
        }
        if let Some(last) = self.last_seq {
            if m.seq == last {
                return Err(Rejection::Repeated { seq: m.seq });
            }
            if m.seq < last {
                if !self.mode.is_active() {
                    self.last_seq = Some(m.seq);
                    self.last_stamp = Some(m.stamp_ns);
                }
                return Err(Rejection::Backwards { last, got: m.seq });
            }
            if last.checked_add(1) != Some(m.seq) {
                let lost = m.seq - last - 1;
                self.link.seq_gaps = self.link.seq_gaps.saturating_add(lost);
                if m.status & plant_status::LOCKSTEP != 0 {
                    self.link.double_answers = self.link.double_answers.saturating_add(lost);
                }
                if lost < u64::from(self.params.stale_cycles) {
                    // Newest-wins delivery between two free-running clocks
                    // loses a sample now and then; the newer one is valid.
                    self.skipped = self.skipped.saturating_add(lost);
                } else {
                    self.last_seq = Some(m.seq);
                    self.last_stamp = Some(m.stamp_ns);
                    return Err(Rejection::Jumped {
                        expected: last + 1,
                        got: m.seq,
                    });
                }
            }
        }
        self.last_seq = Some(m.seq);
        if let Some(last_ns) = self.last_stamp
            && m.stamp_ns <= last_ns
        {
            self.link.repeated_stamps += 1;
            return Err(Rejection::StampNotIncreasing {
                last_ns,
                got_ns: m.stamp_ns,
            });
        }
        self.last_stamp = Some(m.stamp_ns);
        let p = &self.params;
        if m.channels as usize > MAX_CHANNELS {
            return Err(Rejection::ChannelCount { got: m.channels });
        }
        if m.channels != p.channels {
            return Err(Rejection::ChannelMismatch {
                expected: p.channels,
                got: m.channels,
            });
        }
        let check = |x: f64, range: f64, field: Field| {
            if !x.is_finite() {
                Err(Rejection::NonFinite(field))
            } else if x.abs() > range {
                Err(Rejection::OutOfRange(field))
            } else {
                Ok(())
            }
        };
        check(m.theta, p.theta_range, Field::Theta)?;
        check(m.theta_dot, p.theta_dot_range, Field::ThetaDot)?;
        if !m.force.is_finite() {
            return Err(Rejection::NonFinite(Field::Force));
        }
        if m.force - self.tare.offset() < -self.negative_tolerance() {
            return Err(Rejection::NegativeForce);
        }
        for i in 0..m.channels as usize {
            check(m.v_ps[i], p.vps_range, Field::VPs(i as u8))?;
        }
        Ok(Sample {
            seq: m.seq,
            stamp_ns: m.stamp_ns,
            theta: m.theta,
            theta_dot: m.theta_dot,
            force: m.force,
            v_ps: mask(&m.v_ps, m.channels as usize),
            status: m.status,
        })
    }

    /// Phase 1 of a cycle: screens `fresh` (the measurement that arrived
    /// this cycle, if any) at controller time `now_s` [s], runs the
    /// measurement interlocks and transitions, and reports what happened
    /// into `events`.
    pub fn observe(
        &mut self,
        fresh: Option<&Measurement>,
        now_s: f64,
        events: &mut Events,
    ) -> Observation {
        let mut accepted = None;
        let mut rejection = None;
        let mut raw_force = 0.0;
        // Protocol v2: a rise of the trip count counts whatever the sample's
        // fate below (a frozen controller's first sample after the thaw
        // jumps by more than stale_cycles and is rejected).
        let mut tripped_since = false;
        let mut disagreement = None;
        if let Some(m) = fresh {
            tripped_since =
                self.trips_rose(m) && self.armed_seq != 0 && m.command_seq >= self.armed_seq;
            if m.status & plant_status::LOCKSTEP != 0 {
                if m.command_seq != 0 && self.last_command_seq == Some(m.command_seq) {
                    self.link.double_answers += 1;
                }
                self.last_command_seq = Some(m.command_seq);
            }
            match self.screen(m) {
                Ok(mut s) => {
                    // The laws, the interlocks and the detector see the
                    // tared force; the raw one goes to the tare.
                    raw_force = s.force;
                    s.force -= self.tare.offset();
                    self.last_good = Some(s);
                    self.cycles_since_accept = 0;
                    self.consecutive_rejects = 0;
                    accepted = Some((s, m.command_seq));
                    disagreement = self.readback.check(m);
                }
                Err(r) => {
                    self.rejections += 1;
                    self.consecutive_rejects = self.consecutive_rejects.saturating_add(1);
                    events.push(Event::Rejected {
                        seq: m.seq,
                        reason: r,
                    });
                    rejection = Some(r);
                }
            }
        }
        if accepted.is_none() {
            self.cycles_since_accept = self.cycles_since_accept.saturating_add(1);
        }
        // The two sides disagree about the hardware: nothing may start, so
        // a channel mismatch latches in Idle as well as in an active mode.
        if self.mode == Mode::Idle && matches!(rejection, Some(Rejection::ChannelMismatch { .. })) {
            self.latch(fault::CHANNEL_MISMATCH, events);
        }
        // Outputs that do not follow the commands are a hazard in any mode
        // (a driver that ignores enable = 0 in Idle most of all).
        if let Some(d) = disagreement
            && self.faults & fault::READBACK == 0
        {
            events.push(Event::Readback(d));
            self.latch(fault::READBACK, events);
        }
        if self.mode.is_active() {
            let p = self.params;
            if tripped_since {
                self.latch(fault::PLANT_WATCHDOG, events);
            }
            if let Some(r) = rejection {
                if matches!(r, Rejection::ChannelMismatch { .. }) {
                    self.latch(fault::CHANNEL_MISMATCH, events);
                } else if self.consecutive_rejects >= p.max_consecutive_rejects {
                    self.latch(r.fault_bit(), events);
                }
            }
            if self.cycles_since_accept >= p.stale_cycles {
                self.latch(fault::STALE_MEASUREMENT, events);
            }
            if let Some((s, command_seq)) = accepted {
                if s.force > p.force_limit {
                    self.latch(fault::FORCE_LIMIT, events);
                }
                if s.status & plant_status::WATCHDOG_TRIPPED != 0
                    && self.armed_seq != 0
                    && command_seq >= self.armed_seq
                {
                    self.latch(fault::PLANT_WATCHDOG, events);
                }
                if self.mode.is_active() && s.status & plant_status::FINISHED != 0 {
                    self.transition(Mode::Stopped, Cause::RunFinished, events);
                }
            }
        }
        if self.mode == Mode::Identify && self.identify_cycle >= self.params.identify_total {
            self.transition(Mode::Stopped, Cause::IdentifyFinished, events);
        }
        if let Some((s, _)) = accepted {
            if self.mode == Mode::Idle && self.autostart_pending {
                if self.params.autostart_identify {
                    match self.identify_refusal() {
                        None => self.transition(Mode::Identify, Cause::Autostart, events),
                        Some(_) => {
                            self.autostart_pending = false;
                            self.latch(fault::IDENTIFY_GUARD, events);
                        }
                    }
                } else {
                    self.transition(Mode::Approach, Cause::Autostart, events);
                }
            }
            self.detect_contact(&s, raw_force, events);
            if self.mode == Mode::Regulate {
                let band = self.params.settle_band * self.desired_force;
                self.health
                    .sample_in_regulate((s.force - self.desired_force).abs() > band);
            }
            if self.mode == Mode::Contact {
                let band = self.params.settle_band * self.desired_force;
                if (s.force - self.desired_force).abs() <= band {
                    let since = *self.settle_since.get_or_insert(now_s);
                    if now_s - since >= self.params.settle_dwell {
                        self.transition(Mode::Regulate, Cause::Settled, events);
                    }
                } else {
                    self.settle_since = None;
                }
            }
        }
        Observation {
            mode: self.mode,
            fresh: accepted.is_some(),
            sample: self.last_good,
        }
    }

    /// The approach's tare and contact detection, and the loss of a
    /// contact, on an accepted sample `s` (tared force) whose raw force
    /// was `raw` [N].
    fn detect_contact(&mut self, s: &Sample, raw: f64, events: &mut Events) {
        match self.mode {
            Mode::Approach if self.tare.result().is_none() => {
                match self.tare.push(raw, 0.5 * self.desired_force) {
                    TareStep::Collecting => {}
                    TareStep::Finished(Ok(t)) => {
                        let threshold = t.threshold(&self.params.tare);
                        let fast = self.params.tare.floor.max(contact::FAST_SIGMAS * t.sigma);
                        self.detector.arm(threshold, fast);
                        events.push(Event::TareFinished { tare: t, threshold });
                        if t.cut_by_contact {
                            self.transition(Mode::Contact, Cause::ContactDetected, events);
                        }
                    }
                    TareStep::Finished(Err(r)) => {
                        events.push(Event::TareRefused(r));
                        self.latch(fault::FORCE_SENSOR, events);
                    }
                }
            }
            Mode::Approach if self.detector.onset(s.force) => {
                self.transition(Mode::Contact, Cause::ContactDetected, events);
            }
            Mode::Contact | Mode::Regulate if self.detector.lost(s.force) => {
                self.transition(Mode::Approach, Cause::ContactLost, events);
            }
            Mode::Identify => self.identify_guard(s, raw, events),
            _ => {}
        }
    }

    /// The identification's tare and force guard on an accepted sample
    /// `s` (tared force) whose raw force was `raw` [N] (module docs).
    fn identify_guard(&mut self, s: &Sample, raw: f64, events: &mut Events) {
        let guard = self.params.identify_guard;
        if self.tare.result().is_none() {
            match self.tare.push(raw, 0.5 * self.desired_force) {
                TareStep::Collecting => {
                    if raw.abs() > self.params.tare.max_offset + guard {
                        self.latch(fault::IDENTIFY_GUARD, events);
                    }
                }
                TareStep::Finished(Ok(t)) => {
                    let threshold = t.threshold(&self.params.tare);
                    events.push(Event::TareFinished { tare: t, threshold });
                    if t.cut_by_contact || (raw - t.offset).abs() > guard {
                        self.latch(fault::IDENTIFY_GUARD, events);
                    }
                }
                TareStep::Finished(Err(r)) => {
                    events.push(Event::TareRefused(r));
                    self.latch(fault::FORCE_SENSOR, events);
                }
            }
        } else if s.force.abs() > guard {
            self.latch(fault::IDENTIFY_GUARD, events);
        }
    }

    /// Why `identify` may not start now, if it may not: no plan, or the
    /// tip touches (the last tared force beyond the guard).
    fn identify_refusal(&self) -> Option<OperatorRefusal> {
        if self.params.identify_total == 0 {
            return Some(OperatorRefusal::NoExperiment);
        }
        let force = self.last_good.map_or(0.0, |s| s.force);
        let guard = self.params.identify_guard;
        (force.abs() > guard).then_some(OperatorRefusal::TipInContact { force, guard })
    }

    /// Phase 2 of a cycle: checks the law's request — torque `torque`
    /// [N·m] and voltages `v_pa` [V], before saturation — against the fault
    /// limits, and notes `command_seq`, the seq of the command about to be
    /// sent. Returns the mode the command must carry (Fault if this request
    /// latched one; outputs are then safe).
    pub fn check_request(
        &mut self,
        torque: f64,
        v_pa: &ChannelVector,
        command_seq: u64,
        events: &mut Events,
    ) -> Mode {
        if !self.mode.is_active() {
            return self.mode;
        }
        let p = self.params;
        if !torque.is_finite() || v_pa.iter().any(|v| !v.is_finite()) {
            self.latch(fault::NON_FINITE_OUTPUT, events);
        } else {
            if torque.abs() > p.torque_fault {
                self.latch(fault::TORQUE_LIMIT, events);
            }
            if v_pa.iter().any(|v| v.abs() > p.voltage_fault) {
                self.latch(fault::VOLTAGE_LIMIT, events);
            }
        }
        if self.mode.is_active() && self.armed_seq == 0 {
            self.armed_seq = command_seq;
        }
        self.mode
    }

    /// Applies an operator request, reporting the mode change into
    /// `events`; refused requests change nothing.
    pub fn operator(
        &mut self,
        request: Operator,
        events: &mut Events,
    ) -> Result<(), OperatorRefusal> {
        match request {
            Operator::Start | Operator::Identify => {
                if !matches!(self.mode, Mode::Idle | Mode::Stopped) {
                    return Err(OperatorRefusal::WrongMode {
                        request,
                        mode: self.mode,
                    });
                }
                if self.faults != 0 {
                    return Err(OperatorRefusal::FaultLatched {
                        faults: self.faults,
                    });
                }
                if self.last_good.is_none() || self.cycles_since_accept >= self.params.stale_cycles
                {
                    return Err(OperatorRefusal::NoFreshMeasurement);
                }
                if request == Operator::Identify {
                    if let Some(r) = self.identify_refusal() {
                        return Err(r);
                    }
                    self.transition(Mode::Identify, Cause::Operator(request), events);
                } else {
                    self.transition(Mode::Approach, Cause::Operator(request), events);
                }
            }
            Operator::Stop => {
                if self.mode == Mode::Fault {
                    return Err(OperatorRefusal::FaultLatched {
                        faults: self.faults,
                    });
                }
                self.transition(Mode::Stopped, Cause::Operator(request), events);
            }
            Operator::Reset => {
                if !matches!(self.mode, Mode::Fault | Mode::Stopped) {
                    return Err(OperatorRefusal::WrongMode {
                        request,
                        mode: self.mode,
                    });
                }
                self.faults = 0;
                self.first_fault = 0;
                self.consecutive_rejects = 0;
                self.last_seq = None;
                self.last_stamp = None;
                // Autostart is for the first start after construction only.
                self.autostart_pending = false;
                self.transition(Mode::Idle, Cause::Operator(request), events);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default parameters with a one-sample tare (these cases are
    /// about the mode logic; the tare's own cases use [`tare_params`]).
    fn params() -> SupervisorParams {
        let mut p = params::embedded_default();
        p.tare.samples = 1;
        p
    }

    /// A valid measurement: seq k, stamp k·100 µs, 4 channels.
    fn meas(k: u64, force: f64) -> Measurement {
        Measurement {
            seq: k,
            stamp_ns: k * 100_000,
            command_seq: k.saturating_sub(1),
            theta: 0.01,
            theta_dot: 0.1,
            force,
            v_ps: [0.5, -0.5, 0.25, 0.0, 9e9, 9e9, 9e9, 9e9],
            channels: 4,
            status: 0,
            ..Default::default()
        }
    }

    /// Feeds one cycle and returns its observation and events.
    fn cycle(s: &mut Supervisor, m: Option<&Measurement>, t: f64) -> (Observation, Vec<Event>) {
        let mut ev = Events::new();
        let o = s.observe(m, t, &mut ev);
        if o.mode.is_active() {
            s.check_request(0.0, &ChannelVector::zeros(), 1, &mut ev);
        }
        (
            Observation {
                mode: s.mode(),
                ..o
            },
            ev.as_slice().to_vec(),
        )
    }

    /// A supervisor already in Approach after measurement 1.
    fn approaching() -> Supervisor {
        let mut s = Supervisor::new(params());
        let (o, ev) = cycle(&mut s, Some(&meas(1, 0.0)), 0.0);
        assert_eq!(o.mode, Mode::Approach);
        assert!(matches!(ev[1], Event::TareFinished { .. }), "{ev:?}");
        assert_eq!(
            ev[..1],
            [Event::ModeChanged {
                from: Mode::Idle,
                to: Mode::Approach,
                cause: Cause::Autostart
            }]
        );
        s
    }

    #[test]
    fn wire_values_round_trip() {
        for m in [
            Mode::Idle,
            Mode::Approach,
            Mode::Contact,
            Mode::Regulate,
            Mode::Fault,
            Mode::Stopped,
        ] {
            assert_eq!(Mode::from_wire(m.wire()), Some(m));
        }
        assert_eq!(Mode::from_wire(99), None);
        assert_eq!(Mode::Contact.wire(), mode::CONTACT);
        assert_eq!(
            Operator::from_wire(crate::protocol::request_kind::SET),
            None
        );
    }

    #[test]
    fn sample_is_masked_and_held() {
        let mut s = approaching();
        let o = cycle(&mut s, Some(&meas(2, 0.0)), 1e-4).0;
        let sample = o.sample.unwrap();
        assert!(o.fresh);
        assert_eq!(sample.seq, 2);
        assert_eq!(sample.v_ps[0], 0.5);
        assert!(sample.v_ps.iter().skip(4).all(|&v| v == 0.0));
        // Nothing new: the same sample is held, not fresh.
        let o = cycle(&mut s, None, 2e-4).0;
        assert!(!o.fresh);
        assert_eq!(o.sample.unwrap().seq, 2);
        assert_eq!(o.mode, Mode::Approach);
    }

    #[test]
    fn contact_then_regulate_after_dwell() {
        let mut s = approaching();
        // 0.05 N is not above the threshold: still Approach.
        assert_eq!(
            cycle(&mut s, Some(&meas(2, 0.05)), 0.1).0.mode,
            Mode::Approach
        );
        let (o, ev) = cycle(&mut s, Some(&meas(3, 0.06)), 0.1001);
        assert_eq!(o.mode, Mode::Contact);
        assert!(ev.contains(&Event::ModeChanged {
            from: Mode::Approach,
            to: Mode::Contact,
            cause: Cause::ContactDetected
        }));
        // In band (|2.09 − 2| ≤ 0.1) from t = 0.2; out of band at 0.22 resets.
        assert_eq!(
            cycle(&mut s, Some(&meas(4, 2.09)), 0.2).0.mode,
            Mode::Contact
        );
        assert_eq!(
            cycle(&mut s, Some(&meas(5, 2.2)), 0.22).0.mode,
            Mode::Contact
        );
        assert_eq!(
            cycle(&mut s, Some(&meas(6, 1.95)), 0.23).0.mode,
            Mode::Contact
        );
        assert_eq!(
            cycle(&mut s, Some(&meas(7, 1.95)), 0.2799).0.mode,
            Mode::Contact
        );
        // 0.28 − 0.23 = 0.05 s = dwell: Regulate.
        let (o, ev) = cycle(&mut s, Some(&meas(8, 2.0)), 0.28);
        assert_eq!(o.mode, Mode::Regulate);
        assert_eq!(
            ev,
            vec![Event::ModeChanged {
                from: Mode::Contact,
                to: Mode::Regulate,
                cause: Cause::Settled
            }]
        );
        // Regulate holds through a contact loss (the force law handles it).
        assert_eq!(
            cycle(&mut s, Some(&meas(9, 0.0)), 0.3).0.mode,
            Mode::Regulate
        );
    }

    #[test]
    fn invalid_fields_are_rejected_then_fault() {
        let mut s = approaching();
        let mut m = meas(2, 0.0);
        m.theta = f64::NAN;
        let (o, ev) = cycle(&mut s, Some(&m), 1e-4);
        assert_eq!(o.mode, Mode::Approach);
        assert!(!o.fresh);
        assert_eq!(o.sample.unwrap().seq, 1, "the last good sample is held");
        assert_eq!(
            ev,
            vec![Event::Rejected {
                seq: 2,
                reason: Rejection::NonFinite(Field::Theta)
            }]
        );
        // Another good one resets the run of rejections.
        assert!(cycle(&mut s, Some(&meas(3, 0.0)), 2e-4).0.fresh);
        type Edit = fn(&mut Measurement);
        let cases: [(Edit, Rejection); 3] = [
            (|m| m.v_ps[2] = 1e4, Rejection::OutOfRange(Field::VPs(2))),
            (|m| m.force = -1.0, Rejection::NegativeForce),
            (
                |m| m.theta_dot = f64::INFINITY,
                Rejection::NonFinite(Field::ThetaDot),
            ),
        ];
        for (k, (edit, why)) in cases.iter().enumerate() {
            let mut m = meas(4 + k as u64, 0.0);
            edit(&mut m);
            let (o, ev) = cycle(&mut s, Some(&m), 3e-4 + k as f64 * 1e-4);
            assert!(ev.contains(&Event::Rejected {
                seq: m.seq,
                reason: *why
            }));
            assert_eq!(o.mode == Mode::Fault, k == 2, "{k}");
        }
        // Three in a row: INVALID_MEASUREMENT first, and the same three
        // cycles had no accepted sample, so STALE too.
        assert_eq!(s.first_fault(), fault::INVALID_MEASUREMENT);
        assert_eq!(
            s.faults(),
            fault::INVALID_MEASUREMENT | fault::STALE_MEASUREMENT
        );
        assert_eq!(s.rejections(), 4);
    }

    #[test]
    fn small_negative_force_and_unused_channels_are_accepted() {
        let mut s = approaching();
        let mut m = meas(2, -0.04); // within the 0.05 N tolerance
        m.v_ps[6] = f64::NAN; // channel 6 is unused (m = 4)
        assert!(cycle(&mut s, Some(&m), 1e-4).0.fresh);
    }

    #[test]
    fn sequence_rules() {
        let mut s = approaching();
        // Repeat of 1.
        let (o, ev) = cycle(&mut s, Some(&meas(1, 0.0)), 1e-4);
        assert!(!o.fresh);
        assert_eq!(
            ev[0],
            Event::Rejected {
                seq: 1,
                reason: Rejection::Repeated { seq: 1 }
            }
        );
        // 2 is accepted; 4 skips one sample (fewer than stale_cycles = 3):
        // newest-wins loses samples now and then, so it is accepted and
        // counted. 10 skips five: rejected and re-anchored; 11 is fine.
        assert!(cycle(&mut s, Some(&meas(2, 0.0)), 2e-4).0.fresh);
        assert!(cycle(&mut s, Some(&meas(4, 0.0)), 3e-4).0.fresh);
        assert_eq!(s.skipped(), 1);
        let (o, ev) = cycle(&mut s, Some(&meas(10, 0.0)), 4e-4);
        assert!(!o.fresh);
        assert_eq!(
            ev[0],
            Event::Rejected {
                seq: 10,
                reason: Rejection::Jumped {
                    expected: 5,
                    got: 10
                }
            }
        );
        assert!(cycle(&mut s, Some(&meas(11, 0.0)), 5e-4).0.fresh);
        // Backwards in an active mode never re-anchors: three in a row fault.
        for k in 0..3 {
            let (o, _) = cycle(&mut s, Some(&meas(3, 0.0)), 6e-4 + k as f64 * 1e-4);
            assert_eq!(o.mode == Mode::Fault, k == 2);
        }
        assert_eq!(s.first_fault(), fault::SEQUENCE);
        // Stamps must increase.
        let mut s = approaching();
        let mut m = meas(2, 0.0);
        m.stamp_ns = 100_000;
        let (_, ev) = cycle(&mut s, Some(&m), 1e-4);
        assert_eq!(
            ev[0],
            Event::Rejected {
                seq: 2,
                reason: Rejection::StampNotIncreasing {
                    last_ns: 100_000,
                    got_ns: 100_000
                }
            }
        );
        assert!(cycle(&mut s, Some(&meas(3, 0.0)), 2e-4).0.fresh);
        let (_, ev) = cycle(&mut s, Some(&meas(0, 0.0)), 3e-4);
        assert_eq!(
            ev[0],
            Event::Rejected {
                seq: 0,
                reason: Rejection::ZeroSequence
            }
        );
    }

    #[test]
    fn stale_latches_after_configured_cycles() {
        let mut s = approaching();
        assert_eq!(cycle(&mut s, None, 1e-4).0.mode, Mode::Approach);
        assert_eq!(cycle(&mut s, None, 2e-4).0.mode, Mode::Approach);
        let (o, ev) = cycle(&mut s, None, 3e-4);
        assert_eq!(o.mode, Mode::Fault);
        assert_eq!(
            ev,
            vec![
                Event::FaultLatched {
                    bit: fault::STALE_MEASUREMENT
                },
                Event::ModeChanged {
                    from: Mode::Approach,
                    to: Mode::Fault,
                    cause: Cause::Fault
                }
            ]
        );
        // A fault latches: good measurements do not leave it.
        assert_eq!(cycle(&mut s, Some(&meas(2, 0.0)), 4e-4).0.mode, Mode::Fault);
    }

    #[test]
    fn idle_never_faults_on_missing_measurements() {
        let mut p = params();
        p.autostart = false;
        let mut s = Supervisor::new(p);
        for k in 0..100 {
            assert_eq!(cycle(&mut s, None, k as f64 * 1e-4).0.mode, Mode::Idle);
        }
        let mut m = meas(1, 100.0); // over the force limit, but passive
        m.theta = f64::NAN;
        assert_eq!(cycle(&mut s, Some(&m), 0.1).0.mode, Mode::Idle);
        assert_eq!(cycle(&mut s, Some(&meas(2, 100.0)), 0.1).0.mode, Mode::Idle);
        assert_eq!(s.faults(), 0);
    }

    #[test]
    fn force_limit_and_channel_mismatch_fault() {
        let mut s = approaching();
        let (o, _) = cycle(&mut s, Some(&meas(2, 60.5)), 1e-4);
        assert_eq!(o.mode, Mode::Fault);
        assert_eq!(s.faults(), fault::FORCE_LIMIT);
        let mut s = approaching();
        let mut m = meas(2, 0.0);
        m.channels = 3;
        let (o, ev) = cycle(&mut s, Some(&m), 1e-4);
        assert_eq!(o.mode, Mode::Fault);
        assert_eq!(s.faults(), fault::CHANNEL_MISMATCH);
        assert_eq!(
            ev[0],
            Event::Rejected {
                seq: 2,
                reason: Rejection::ChannelMismatch {
                    expected: 4,
                    got: 3
                }
            }
        );
    }

    #[test]
    fn request_limits_fault_before_saturation() {
        let mut ev = Events::new();
        let mut s = approaching();
        s.observe(Some(&meas(2, 0.0)), 1e-4, &mut ev);
        assert_eq!(
            s.check_request(49.9, &ChannelVector::zeros(), 2, &mut ev),
            Mode::Approach
        );
        assert_eq!(
            s.check_request(-50.1, &ChannelVector::zeros(), 3, &mut ev),
            Mode::Fault
        );
        assert_eq!(s.faults(), fault::TORQUE_LIMIT);
        let mut s = approaching();
        let mut v = ChannelVector::zeros();
        v[3] = -1.0e5 - 1.0;
        assert_eq!(s.check_request(0.0, &v, 2, &mut ev), Mode::Fault);
        assert_eq!(s.faults(), fault::VOLTAGE_LIMIT);
        let mut s = approaching();
        v[3] = f64::NAN;
        assert_eq!(s.check_request(0.0, &v, 2, &mut ev), Mode::Fault);
        assert_eq!(s.faults(), fault::NON_FINITE_OUTPUT);
    }

    #[test]
    fn plant_watchdog_counts_only_after_arming() {
        let mut ev = Events::new();
        let mut s = Supervisor::new(params());
        // Measurement 1 carries a stale trip from before the start; it
        // starts the approach (autostart), then command 1 arms.
        let mut m = meas(1, 0.0);
        m.status = plant_status::WATCHDOG_TRIPPED;
        m.command_seq = 0;
        assert_eq!(s.observe(Some(&m), 0.0, &mut ev).mode, Mode::Approach);
        s.check_request(0.0, &ChannelVector::zeros(), 1, &mut ev);
        // Measurement 2 still acknowledges command 0: ignored.
        let mut m = meas(2, 0.0);
        m.status = plant_status::WATCHDOG_TRIPPED;
        m.command_seq = 0;
        assert_eq!(s.observe(Some(&m), 1e-4, &mut ev).mode, Mode::Approach);
        s.check_request(0.0, &ChannelVector::zeros(), 2, &mut ev);
        // Measurement 3 acknowledges command 1 and is still tripped: fault.
        let mut m = meas(3, 0.0);
        m.status = plant_status::WATCHDOG_TRIPPED;
        m.command_seq = 1;
        assert_eq!(s.observe(Some(&m), 2e-4, &mut ev).mode, Mode::Fault);
        assert_eq!(s.faults(), fault::PLANT_WATCHDOG);
    }

    #[test]
    fn a_trip_count_rise_latches_even_behind_a_sequence_jump() {
        // Approach after measurement 1, command 1 armed; measurements 2..4
        // acknowledge commands of this activation.
        let mut s = approaching();
        for k in 2..5 {
            assert_eq!(
                cycle(&mut s, Some(&meas(k, 0.0)), k as f64 * 1e-4).0.mode,
                Mode::Approach
            );
        }
        // The controller was frozen for 50 periods: the next sample jumps
        // by more than stale_cycles (rejected), its WATCHDOG_TRIPPED flag
        // is already clear, but the count rose from 0 to 1.
        let mut m = meas(55, 0.0);
        m.command_seq = 3;
        m.watchdog_trips = 1;
        let (o, ev) = cycle(&mut s, Some(&m), 5e-4);
        assert!(!o.fresh, "the jumped sample is rejected");
        assert_eq!(o.mode, Mode::Fault);
        assert_eq!(s.first_fault(), fault::PLANT_WATCHDOG);
        assert!(ev.contains(&Event::FaultLatched {
            bit: fault::PLANT_WATCHDOG
        }));
    }

    #[test]
    fn a_trip_count_from_before_the_activation_does_not_latch() {
        let mut p = params();
        p.autostart = false;
        let mut s = Supervisor::new(p);
        // Idle: the count rises (the plant tripped before anyone started).
        let mut m = meas(1, 0.0);
        m.watchdog_trips = 3;
        cycle(&mut s, Some(&m), 0.0);
        let mut m = meas(2, 0.0);
        m.watchdog_trips = 4;
        cycle(&mut s, Some(&m), 1e-4);
        assert_eq!(s.mode(), Mode::Idle);
        let mut ev = Events::new();
        s.operator(Operator::Start, &mut ev).unwrap();
        s.check_request(0.0, &ChannelVector::zeros(), 10, &mut ev);
        // Still 4, and a sample that acknowledges only a pre-start command
        // with a rise: neither latches.
        let mut m = meas(3, 0.0);
        m.watchdog_trips = 4;
        m.command_seq = 9;
        assert_eq!(s.observe(Some(&m), 2e-4, &mut ev).mode, Mode::Approach);
        let mut m = meas(4, 0.0);
        m.watchdog_trips = 5;
        m.command_seq = 9;
        assert_eq!(s.observe(Some(&m), 3e-4, &mut ev).mode, Mode::Approach);
        // A repeated, stale sample with a lower count cannot fake a rise.
        let mut m = meas(5, 0.0);
        m.watchdog_trips = 2;
        m.command_seq = 10;
        assert_eq!(s.observe(Some(&m), 4e-4, &mut ev).mode, Mode::Approach);
        let mut m = meas(6, 0.0);
        m.watchdog_trips = 5;
        m.command_seq = 10;
        assert_eq!(s.observe(Some(&m), 5e-4, &mut ev).mode, Mode::Approach);
        // A real rise on a sample of this activation latches.
        let mut m = meas(7, 0.0);
        m.watchdog_trips = 6;
        m.command_seq = 11;
        assert_eq!(s.observe(Some(&m), 6e-4, &mut ev).mode, Mode::Fault);
        assert_eq!(s.faults(), fault::PLANT_WATCHDOG);
    }

    #[test]
    fn a_restarted_plant_re_baselines_the_trip_count() {
        // The first count seen is a baseline, not a rise.
        let mut s = Supervisor::new(params());
        let mut m = meas(1, 0.0);
        m.watchdog_trips = 7;
        cycle(&mut s, Some(&m), 0.0);
        let mut m = meas(2, 0.0);
        m.watchdog_trips = 7;
        cycle(&mut s, Some(&m), 1e-4);
        assert_eq!(s.mode(), Mode::Approach);
        let mut ev = Events::new();
        s.operator(Operator::Stop, &mut ev).unwrap();
        // The plant restarts: seq 1, count 0; then it counts from there.
        let mut m = meas(1, 0.0);
        m.watchdog_trips = 0;
        cycle(&mut s, Some(&m), 2e-4);
        s.operator(Operator::Reset, &mut ev).unwrap();
        let mut m = meas(2, 0.0);
        m.watchdog_trips = 0;
        cycle(&mut s, Some(&m), 3e-4);
        s.operator(Operator::Start, &mut ev).unwrap();
        s.check_request(0.0, &ChannelVector::zeros(), 20, &mut ev);
        let mut m = meas(3, 0.0);
        m.watchdog_trips = 1;
        m.command_seq = 20;
        assert_eq!(s.observe(Some(&m), 4e-4, &mut ev).mode, Mode::Fault);
    }

    #[test]
    fn plant_finished_stops() {
        let mut s = approaching();
        let mut m = meas(2, 0.0);
        m.status = plant_status::FINISHED;
        let (o, ev) = cycle(&mut s, Some(&m), 1e-4);
        assert_eq!(o.mode, Mode::Stopped);
        assert_eq!(
            ev,
            vec![Event::ModeChanged {
                from: Mode::Approach,
                to: Mode::Stopped,
                cause: Cause::RunFinished
            }]
        );
    }

    #[test]
    fn operator_requests_and_refusals() {
        let mut p = params();
        p.autostart = false;
        let mut s = Supervisor::new(p);
        let mut ev = Events::new();
        // No measurement yet: start refused.
        assert_eq!(
            s.operator(Operator::Start, &mut ev),
            Err(OperatorRefusal::NoFreshMeasurement)
        );
        assert_eq!(
            s.operator(Operator::Reset, &mut ev),
            Err(OperatorRefusal::WrongMode {
                request: Operator::Reset,
                mode: Mode::Idle
            })
        );
        cycle(&mut s, Some(&meas(1, 0.0)), 0.0);
        assert_eq!(s.mode(), Mode::Idle, "no autostart");
        s.operator(Operator::Start, &mut ev).unwrap();
        assert_eq!(s.mode(), Mode::Approach);
        let e = s.operator(Operator::Start, &mut ev).unwrap_err();
        assert_eq!(
            e.to_string(),
            "start refused in mode approach: expected idle or stopped"
        );
        s.operator(Operator::Stop, &mut ev).unwrap();
        assert_eq!(s.mode(), Mode::Stopped);
        s.operator(Operator::Stop, &mut ev).unwrap();
        assert_eq!(
            ev.as_slice(),
            &[
                Event::ModeChanged {
                    from: Mode::Idle,
                    to: Mode::Approach,
                    cause: Cause::Operator(Operator::Start)
                },
                Event::ModeChanged {
                    from: Mode::Approach,
                    to: Mode::Stopped,
                    cause: Cause::Operator(Operator::Stop)
                }
            ]
        );
        // Stopped → Approach again while the sample is fresh.
        s.operator(Operator::Start, &mut ev).unwrap();
        // Fault: stop refused, start refused, reset clears.
        cycle(&mut s, None, 1e-4);
        cycle(&mut s, None, 2e-4);
        cycle(&mut s, None, 3e-4);
        assert_eq!(s.mode(), Mode::Fault);
        assert_eq!(
            s.operator(Operator::Stop, &mut ev),
            Err(OperatorRefusal::FaultLatched {
                faults: fault::STALE_MEASUREMENT
            })
        );
        assert!(s.operator(Operator::Start, &mut ev).is_err());
        s.operator(Operator::Reset, &mut ev).unwrap();
        assert_eq!((s.mode(), s.faults(), s.first_fault()), (Mode::Idle, 0, 0));
        // The sequence re-anchors: a restarted plant at seq 1 is accepted.
        assert!(cycle(&mut s, Some(&meas(1, 0.0)), 4e-4).0.fresh);
        assert_eq!(s.mode(), Mode::Idle);
    }

    #[test]
    fn autostart_does_not_re_arm_after_reset() {
        let mut s = approaching();
        let mut ev = Events::new();
        s.operator(Operator::Stop, &mut ev).unwrap();
        s.operator(Operator::Reset, &mut ev).unwrap();
        assert_eq!(cycle(&mut s, Some(&meas(2, 0.0)), 1e-4).0.mode, Mode::Idle);
    }

    #[test]
    fn passive_backwards_sequence_re_anchors() {
        let mut p = params();
        p.autostart = false;
        let mut s = Supervisor::new(p);
        cycle(&mut s, Some(&meas(10, 0.0)), 0.0);
        // The plant restarted at 1: one rejection, then 2 is accepted.
        assert!(!cycle(&mut s, Some(&meas(1, 0.0)), 1e-4).0.fresh);
        assert!(cycle(&mut s, Some(&meas(2, 0.0)), 2e-4).0.fresh);
    }

    #[test]
    fn events_overflow_is_counted() {
        let mut ev = Events::new();
        for _ in 0..EVENT_CAPACITY + 3 {
            ev.push(Event::FaultLatched { bit: 1 });
        }
        assert_eq!(ev.as_slice().len(), EVENT_CAPACITY);
        assert_eq!(ev.dropped(), 3);
        ev.clear();
        assert!(ev.as_slice().is_empty());
    }

    #[test]
    fn rejection_text_names_the_field() {
        assert_eq!(
            Rejection::OutOfRange(Field::VPs(3)).to_string(),
            "v_ps[3] is out of its supervisor range"
        );
        assert_eq!(
            Rejection::Jumped {
                expected: 3,
                got: 5
            }
            .to_string(),
            "seq = 5 jumped: expected 3"
        );
    }
}
