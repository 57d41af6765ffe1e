//! flexlink-protocol: the wire contract between `flexlinkd` and whatever
//! drives the hardware.
//!
//! This crate is what a driver author links, and all that a driver needs:
//! the payload types of every service (this file), the service names
//! ([`ServiceNames`]) and their quality of service ([`service`]), the one
//! table of mode and fault names ([`mode::NAMES`], [`fault::NAMES`]), and
//! the helpers that open the services the way `docs/protocol.md` says
//! ([`service`]: node creation, `open_or_create` with the contract's QoS,
//! the clean-up of dead nodes, the single-instance check, and the
//! allocation-free [`rt_service`]), the two ends of the per-cycle link as
//! traits ([`PlantIo`], [`Endpoint`]), the pacing ([`pacing`]) and the
//! clock ([`clock`]), and the real-time set-up of a thread
//! that the controller and every driver share ([`rt`]). Its only heavy dependency is iceoryx2:
//! no linear algebra, no plotting, no optimisation, no recording. The
//! controller (`flexlink`, which re-exports this crate as
//! `flexlink::protocol`), the plant simulator (`plant-sim`) and the CLI
//! (`flexlink-tools`) all use it; the arrows point only towards it.
//!
//! Every type here crosses a process boundary through iceoryx2 shared memory,
//! so each one is `#[repr(C)]`, self-contained (no pointers, no heap), made
//! only of fixed-size fields, and carries an explicit versioned type name.
//! A driver written in C, C++ or Python can mirror these structs field by
//! field; `docs/protocol.md` is the prose form of this file and the two must
//! agree.
//!
//! # Frames and signs (SI units throughout)
//! - `theta` is the joint angle in rad, measured from the start pose; a
//!   positive angle moves the tip towards the surface.
//! - The tip displacement `y` (m) is the small-motion arc displacement of the
//!   tip along the same direction: `y = (r_h + L)·θ + ψ(L)ᵀ·q_b`.
//! - The contact force (N) is the force the tip exerts on the surface; it is
//!   positive in compression and zero out of contact.
//! - A positive joint torque (N·m) drives the tip towards the surface.
//! - A positive piezo channel voltage (V) drives the top plate of a bimorph
//!   pair along its poling and the bottom plate against it (anti-phase), which
//!   bends the link so that its curvature grows in the +y direction.
//!
//! # Services
//! All service names sit under a prefix (default `flexlink`, see
//! [`ServiceNames`]), so that parallel test runs never share a service.
//!
//! | service            | pattern           | payload                 | direction            |
//! |--------------------|-------------------|-------------------------|----------------------|
//! | `<p>/measurement`  | publish-subscribe | [`Measurement`]         | plant → controller   |
//! | `<p>/command`      | publish-subscribe | [`Command`]             | controller → plant   |
//! | `<p>/status`       | publish-subscribe | [`ControllerStatus`]    | controller → anyone  |
//! | `<p>/control`      | request-response  | [`ControlRequest`] → [`ControlResponse`] | operator → controller |

#![deny(missing_docs)]

pub mod clock;
pub mod domain;
pub mod endpoint;
pub mod pacing;
pub mod ports;
pub mod rt;
pub mod rt_service;
pub mod service;

pub use endpoint::{Endpoint, PlantIo};
pub use pacing::Pacing;

use iceoryx2::prelude::*;

/// The number of piezo channels the wire format can carry.
pub const MAX_CHANNELS: usize = 8;

/// The wire protocol version; it is also the `/vN` suffix of every type
/// name, so that a peer of another version is refused by iceoryx2 (type
/// name) instead of being misread.
///
/// - v1: the first contract.
/// - v2: the control request and response (several parameters per `SET`,
///   a deadline, an outcome), and [`Measurement::watchdog_trips`], a
///   cumulative watchdog trip count that a controller cannot miss (a trip
///   flag on one sample can be lost in a sequence gap).
/// - v3: [`ControllerStatus`] carries the force tare (offset, σ̂, contact
///   threshold, state) and the health monitor (last window, alarms,
///   degraded), and two fault bits ([`fault::FORCE_SENSOR`],
///   [`fault::LIMIT_CYCLE`]); the measurement and the command keep their
///   v2 layout, but every name moves with the version.
/// - v4: the output readback in the [`Measurement`]
///   ([`Measurement::readback_torque`], [`Measurement::readback_v_pa`],
///   [`plant_status::READBACK_VALID`]), the link counters and readback
///   count of [`ControllerStatus`], and [`fault::READBACK`].
pub const PROTOCOL_VERSION: u32 = 4;

/// The slowest control rate the protocol allows [Hz]: `control.rate_hz`
/// of the controller and the rate a driver paces at are both checked
/// against it.
pub const MIN_RATE_HZ: f64 = 100.0;
/// The fastest control rate the protocol allows [Hz]: beyond it a PC
/// cannot keep the deadline (wake-up latency alone is tens of µs on a
/// stock kernel).
pub const MAX_RATE_HZ: f64 = 20_000.0;

/// The longest plant watchdog timeout the protocol allows [ns], exclusive:
/// a driver zeroes its outputs *before* 10 ms without a new command.
pub const MAX_WATCHDOG_TIMEOUT_NS: u64 = 10_000_000;

/// The default plant watchdog timeout [ns] (`plant.watchdog_timeout`, 5 ms).
pub const DEFAULT_WATCHDOG_TIMEOUT_NS: u64 = 5_000_000;

/// How long the controller waits for a lockstep plant's answer before it
/// runs a cycle without a fresh measurement [ns, wall clock]: 2 s. A
/// lockstep plant sets the pace; only one silent for seconds is stale.
pub const LOCKSTEP_TIMEOUT_NS: u64 = 2_000_000_000;

/// Bit flags in [`Measurement::status`], set by the plant or driver.
pub mod plant_status {
    /// The actuators are energised and follow the last command.
    pub const ACTUATORS_ENABLED: u32 = 1 << 0;
    /// The plant-side watchdog has tripped: no command arrived within the
    /// watchdog timeout, so torque and voltages are held at zero.
    pub const WATCHDOG_TRIPPED: u32 = 1 << 1;
    /// This measurement comes from a simulator, not from hardware.
    pub const SIMULATED: u32 = 1 << 2;
    /// [`super::Measurement::truth`] holds valid ground truth.
    pub const TRUTH_VALID: u32 = 1 << 3;
    /// The plant runs in lockstep: it advances exactly one control period per
    /// command it receives.
    pub const LOCKSTEP: u32 = 1 << 4;
    /// The plant has reached the end of its configured run and holds still.
    pub const FINISHED: u32 = 1 << 5;
    /// [`super::Measurement::readback_torque`] and
    /// [`super::Measurement::readback_v_pa`] hold what the drive and the
    /// amplifiers report applying (protocol v4): "this driver reports what
    /// it applies", read back from the drive's current and the amplifiers'
    /// monitor outputs. It is the driver's report, not ground truth.
    pub const READBACK_VALID: u32 = 1 << 6;

    /// Every bit defined above; the others are 0.
    pub const DEFINED: u32 = ACTUATORS_ENABLED
        | WATCHDOG_TRIPPED
        | SIMULATED
        | TRUTH_VALID
        | LOCKSTEP
        | FINISHED
        | READBACK_VALID;

    /// The one table of status flag names, `(bit, name)`.
    pub const NAMES: [(u32, &str); 7] = [
        (ACTUATORS_ENABLED, "ACTUATORS_ENABLED"),
        (WATCHDOG_TRIPPED, "WATCHDOG_TRIPPED"),
        (SIMULATED, "SIMULATED"),
        (TRUTH_VALID, "TRUTH_VALID"),
        (LOCKSTEP, "LOCKSTEP"),
        (FINISHED, "FINISHED"),
        (READBACK_VALID, "READBACK_VALID"),
    ];
}

/// Bit flags in [`ControllerStatus::faults`] and [`Command::faults`]: the
/// reasons the controller is in, or has been in, the Fault mode.
pub mod fault {
    /// No fresh measurement arrived within the configured stale timeout.
    pub const STALE_MEASUREMENT: u32 = 1 << 0;
    /// A measurement field was NaN, infinite or out of its physical range.
    pub const INVALID_MEASUREMENT: u32 = 1 << 1;
    /// A measurement sequence number jumped, repeated or ran backwards more
    /// often than the configured tolerance.
    pub const SEQUENCE: u32 = 1 << 2;
    /// The measured contact force exceeded its limit.
    pub const FORCE_LIMIT: u32 = 1 << 3;
    /// A law requested a torque beyond the configured fault limit.
    pub const TORQUE_LIMIT: u32 = 1 << 4;
    /// A law requested a voltage beyond the configured fault limit.
    pub const VOLTAGE_LIMIT: u32 = 1 << 5;
    /// The plant reports a different number of piezo channels than the
    /// controller was configured for.
    pub const CHANNEL_MISMATCH: u32 = 1 << 6;
    /// The plant's watchdog reports that it tripped while the controller was
    /// commanding motion.
    pub const PLANT_WATCHDOG: u32 = 1 << 7;
    /// A law produced a non-finite output (a bug guard; never expected).
    pub const NON_FINITE_OUTPUT: u32 = 1 << 8;
    /// The force sensor's tare at the start of the approach was refused:
    /// its offset or its noise is too large for contact detection.
    pub const FORCE_SENSOR: u32 = 1 << 9;
    /// The health monitor saw a sustained oscillation (limit cycle) that
    /// switching the structural loop off did not end: a safe stop.
    pub const LIMIT_CYCLE: u32 = 1 << 10;
    /// The identification experiment's force guard: a tared contact force
    /// above `identify.force_guard` (the tip touched something) aborted
    /// the experiment into a safe stop.
    pub const IDENTIFY_GUARD: u32 = 1 << 11;
    /// The driver's output readback ([`super::Measurement::readback_torque`],
    /// [`super::Measurement::readback_v_pa`]) disagreed with the commands in
    /// effect over `supervisor.readback.window` by more than its
    /// tolerances, for `supervisor.readback.cycles` samples in a row
    /// (protocol v4): the hardware does not do what it is told.
    pub const READBACK: u32 = 1 << 12;

    /// The one table of fault names, `(bit, name)` for every bit above:
    /// the daemon's log (`fault: <name>`), `flexlink status` and every other
    /// place that names a fault read it through [`name`].
    pub const NAMES: [(u32, &str); 13] = [
        (STALE_MEASUREMENT, "stale measurement"),
        (INVALID_MEASUREMENT, "invalid measurement"),
        (SEQUENCE, "sequence error"),
        (FORCE_LIMIT, "contact force over its limit"),
        (TORQUE_LIMIT, "torque request over its limit"),
        (VOLTAGE_LIMIT, "voltage request over its limit"),
        (CHANNEL_MISMATCH, "piezo channel count differs from config"),
        (PLANT_WATCHDOG, "plant watchdog tripped"),
        (NON_FINITE_OUTPUT, "non-finite law output"),
        (FORCE_SENSOR, "force sensor tare refused"),
        (LIMIT_CYCLE, "limit cycle"),
        (IDENTIFY_GUARD, "identification force guard"),
        (READBACK, "output readback disagrees with the command"),
    ];

    /// The name of one fault bit (`"unknown fault"` for anything else,
    /// several bits included).
    pub const fn name(bit: u32) -> &'static str {
        let mut i = 0;
        while i < NAMES.len() {
            if NAMES[i].0 == bit {
                return NAMES[i].1;
            }
            i += 1;
        }
        "unknown fault"
    }
}

/// Controller modes as they appear on the wire ([`Command::mode`],
/// [`ControllerStatus::mode`]).
pub mod mode {
    /// Powered, outputs safe, waiting for `start`.
    pub const IDLE: u32 = 0;
    /// Free motion: the joint PD tracks the tip-speed ramp.
    pub const APPROACH: u32 = 1;
    /// First contact seen: the force law (Eq. 9) runs, the force has not
    /// settled yet.
    pub const CONTACT: u32 = 2;
    /// The force has stayed inside the settle band: regulation.
    pub const REGULATE: u32 = 3;
    /// A fault latched; outputs safe until an operator `reset`.
    pub const FAULT: u32 = 4;
    /// Stopped by an operator or at the end of the run; outputs safe.
    pub const STOPPED: u32 = 5;
    /// The identification experiment: the hub held by the joint PD, the
    /// plan's excitation added, structural control off.
    pub const IDENTIFY: u32 = 6;

    /// The names of one mode, one row of [`NAMES`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Names {
        /// The wire value.
        pub value: u32,
        /// For logs and the CLI: `"Idle"`, `"Regulate"`…
        pub name: &'static str,
        /// Inside sentences (the supervisor's refusals): `"idle"`…
        pub lower: &'static str,
        /// In recordings (the MCAP `/mode` channel, the CSV `mode_name`
        /// column): `"IDLE"`…
        pub tag: &'static str,
    }

    /// The one table of mode names, indexed by wire value. The spellings
    /// differ by use (and are kept as they have always been printed), but
    /// they live here only.
    pub const NAMES: [Names; 7] = [
        Names {
            value: IDLE,
            name: "Idle",
            lower: "idle",
            tag: "IDLE",
        },
        Names {
            value: APPROACH,
            name: "Approach",
            lower: "approach",
            tag: "APPROACH",
        },
        Names {
            value: CONTACT,
            name: "Contact",
            lower: "contact",
            tag: "CONTACT",
        },
        Names {
            value: REGULATE,
            name: "Regulate",
            lower: "regulate",
            tag: "REGULATE",
        },
        Names {
            value: FAULT,
            name: "Fault",
            lower: "fault",
            tag: "FAULT",
        },
        Names {
            value: STOPPED,
            name: "Stopped",
            lower: "stopped",
            tag: "STOPPED",
        },
        Names {
            value: IDENTIFY,
            name: "Identify",
            lower: "identify",
            tag: "IDENTIFY",
        },
    ];

    /// The row of [`NAMES`] for a wire value, if it is a mode.
    pub const fn names(m: u32) -> Option<&'static Names> {
        if (m as usize) < NAMES.len() {
            Some(&NAMES[m as usize])
        } else {
            None
        }
    }

    /// A mode's name for logs and the CLI (`"unknown"` for other values).
    pub const fn name(m: u32) -> &'static str {
        match names(m) {
            Some(n) => n.name,
            None => "unknown",
        }
    }

    /// A mode's name in recordings (`"UNKNOWN"` for other values).
    pub const fn tag(m: u32) -> &'static str {
        match names(m) {
            Some(n) => n.tag,
            None => "UNKNOWN",
        }
    }
}

/// Ground truth that a simulator can publish beside its measurements, so
/// that recordings and metrics see what no sensor sees. A hardware driver
/// leaves it zeroed and clears [`plant_status::TRUTH_VALID`].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexlink/plant-truth/v4")]
#[repr(C)]
pub struct PlantTruth {
    /// Tip displacement y = (r_h+L)·θ + ψ(L)ᵀ·q_b [m], + towards the surface.
    pub tip_y: f64,
    /// Tip velocity ẏ [m/s].
    pub tip_y_dot: f64,
    /// Surface position in the same coordinate [m]; contact when y > surface.
    pub surface_y: f64,
    /// The exact Hertz contact force [N], before sensor effects.
    pub contact_force: f64,
    /// Mechanical energy: kinetic + elastic + contact potential [J].
    pub energy: f64,
    /// Cumulative energy the piezo actuators removed from the structure,
    /// −∫ v_paᵀ·B̄pᵀ·q̇_b dt [J] (positive when the piezo loop damps).
    pub piezo_energy_removed: f64,
    /// Joint torque the motor drive actually applied [N·m].
    pub applied_torque: f64,
    /// Voltages the amplifiers actually applied [V].
    pub applied_v_pa: [f64; MAX_CHANNELS],
    /// Number of located contact onsets since the run began.
    pub contact_onsets: u32,
    /// Padding, always zero.
    pub reserved: u32,
    /// Time of the last located contact onset [ns of plant time], 0 if none.
    pub last_onset_ns: u64,
}

/// One sample of the plant, published once per control period.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexlink/measurement/v4")]
#[repr(C)]
pub struct Measurement {
    /// Starts at 1 and increments by exactly 1 per published sample.
    pub seq: u64,
    /// Plant time of the sample [ns], `CLOCK_MONOTONIC` for hardware and
    /// simulated time in lockstep; strictly increasing.
    pub stamp_ns: u64,
    /// `seq` of the last command the plant applied, 0 if none yet.
    pub command_seq: u64,
    /// Encoder joint angle θ [rad], + towards the surface.
    pub theta: f64,
    /// Joint rate θ̇ [rad/s].
    pub theta_dot: f64,
    /// Measured contact force [N], + in compression.
    pub force: f64,
    /// Piezo sensor voltages v_ps [V]; only the first `channels` are valid.
    pub v_ps: [f64; MAX_CHANNELS],
    /// Number of valid piezo channels, 0..=[`MAX_CHANNELS`].
    pub channels: u32,
    /// [`plant_status`] flags.
    pub status: u32,
    /// How often the plant's watchdog has tripped since the plant process
    /// started (protocol v2). It only ever grows (a restarted plant starts
    /// again at 0, with `seq` 1), so a controller that sees it rise knows
    /// that a trip happened even if every sample that carried
    /// [`plant_status::WATCHDOG_TRIPPED`] was lost in a sequence gap.
    pub watchdog_trips: u64,
    /// Simulator ground truth, valid only with [`plant_status::TRUTH_VALID`].
    pub truth: PlantTruth,
    /// The joint torque the motor drive reports applying [N·m], + towards
    /// the surface (protocol v4); valid only with
    /// [`plant_status::READBACK_VALID`], 0 otherwise. Zero in the safe
    /// state and while the watchdog is tripped.
    pub readback_torque: f64,
    /// The voltages the piezo amplifiers report applying [V] (protocol v4);
    /// the first `channels` valid with [`plant_status::READBACK_VALID`],
    /// every entry 0 otherwise.
    pub readback_v_pa: [f64; MAX_CHANNELS],
}

/// The actuator command, published once per control period.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexlink/command/v4")]
#[repr(C)]
pub struct Command {
    /// Starts at 1 and increments by exactly 1 per published command.
    pub seq: u64,
    /// Controller `CLOCK_MONOTONIC` time of publication [ns] (in lockstep,
    /// the plant time of the measurement it answers).
    pub stamp_ns: u64,
    /// `seq` of the measurement this command was computed from.
    pub measurement_seq: u64,
    /// Joint torque request τ [N·m], + towards the surface.
    pub torque: f64,
    /// Piezo actuator voltage requests v_pa [V]; first `channels` valid.
    pub v_pa: [f64; MAX_CHANNELS],
    /// Number of valid piezo channels.
    pub channels: u32,
    /// 1: apply the command. 0: safe state, apply zero torque and zero
    /// voltage whatever the other fields say.
    pub enable: u32,
    /// The controller's [`mode`].
    pub mode: u32,
    /// The controller's latched [`fault`] flags (0 when healthy).
    pub faults: u32,
}

/// The number of latency percentiles carried in [`ControllerStatus`].
pub const STATUS_PERCENTILES: usize = 4;

/// The controller's health and timing, published at a low rate (about 10 Hz
/// in real time, and on every mode change).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexlink/status/v4")]
#[repr(C)]
pub struct ControllerStatus {
    /// Increments by 1 per status sample.
    pub seq: u64,
    /// Controller monotonic time [ns].
    pub stamp_ns: u64,
    /// Control cycles run so far.
    pub cycles: u64,
    /// Periods skipped because a cycle overran its deadline.
    pub overruns: u64,
    /// Measurements rejected (invalid or out of sequence) without a fault.
    pub rejected_measurements: u64,
    /// Configured loop rate [Hz].
    pub rate_hz: f64,
    /// Wake-up latency percentiles p50, p99, p99.9 and max [ns].
    pub latency_ns: [u64; STATUS_PERCENTILES],
    /// The worst wake-up latency [ns] and the cycle it happened in.
    pub worst_latency_ns: u64,
    /// Cycle number of the worst wake-up latency.
    pub worst_cycle: u64,
    /// Desired contact force f_d in use [N].
    pub f_d: f64,
    /// Force gain K_pf in use [-].
    pub kpf: f64,
    /// The controller's [`mode`].
    pub mode: u32,
    /// Latched [`fault`] flags.
    pub faults: u32,
    /// The single [`fault`] bit that latched first, 0 if none.
    pub first_fault: u32,
    /// 1 while the piezo damping loop (Eq. 10) is enabled.
    pub structural_enabled: u32,
    /// Cycles in the recording file so far (complete chunks; 0 when not
    /// recording).
    pub recorded_cycles: u64,
    /// Cycles that will not be in the recording: dropped by a full ring or
    /// lost to a write error (e.g. a full disk).
    pub recorder_lost_cycles: u64,
    /// Pre-flight wake-up latency p50, p99, p99.9 and max [ns], measured
    /// before any output was enabled (all 0 when skipped).
    pub preflight_latency_ns: [u64; STATUS_PERCENTILES],
    /// The pre-flight limit, the stale window `stale_cycles` × period [ns].
    pub preflight_limit_ns: u64,
    /// The OS error number of the write error that stopped the recording
    /// (e.g. 28, `ENOSPC`); 0 while healthy, -1 for a failure without one.
    pub recorder_errno: i32,
    /// The pre-flight outcome, a [`preflight`] value.
    pub preflight: u32,
    /// The force tare's offset, subtracted from every force reading [N]:
    /// the running mean while the tare runs, 0 before the first approach.
    pub tare_offset: f64,
    /// The force noise σ̂ the tare measured [N].
    pub tare_sigma: f64,
    /// The contact threshold armed [N] (`max(contact_threshold,
    /// contact_sigmas·σ̂)` after a tare, the floor before).
    pub contact_threshold: f64,
    /// Health alarms (sustained oscillation) raised since start-up.
    pub health_alarms: u64,
    /// The tare: 0 none yet, 1 running, 2 final.
    pub tare_state: u32,
    /// The health monitor's last window: 0 healthy, else the symptom
    /// (1 saturation, 2 force outside the settle band, 3 piezo voltage RMS).
    pub health: u32,
    /// 1 once the health monitor switched structural control off in this
    /// activation (a `start` after a stop or reset clears it).
    pub degraded: u32,
    /// Always 0 (alignment).
    pub reserved: u32,
    /// The identification experiment's cycle, counted from its first
    /// IDENTIFY cycle (the plan's `n`); 0 before any experiment, kept
    /// after one ends.
    pub identify_cycle: u64,
    /// The cycles of the experiment running or last run
    /// (`Plan::total_cycles`); 0 before any experiment.
    pub identify_total: u64,
    /// The link to the plant (protocol v4): samples lost in sequence gaps
    /// since start-up (a gap of more than `supervisor.stale_cycles`
    /// included).
    pub link_seq_gaps: u64,
    /// Measurements whose `stamp_ns` did not increase (rejected).
    pub link_repeated_stamps: u64,
    /// Lockstep measurements that answered a command already answered
    /// (the same `command_seq` as the one before): a driver that answers
    /// twice.
    pub link_double_answers: u64,
    /// Measurements that carried an output readback
    /// ([`plant_status::READBACK_VALID`]); 0: the driver reports none, and
    /// the readback interlock cannot act.
    pub readback_samples: u64,
}

/// [`ControllerStatus::preflight`] values: how the pre-flight latency check
/// before the first output went.
pub mod preflight {
    /// Not run: lockstep pacing, or `rt.preflight = "off"`.
    pub const SKIPPED: u32 = 0;
    /// The worst wake-up latency stayed within the stale window.
    pub const PASSED: u32 = 1;
    /// The worst wake-up latency exceeded the stale window, and
    /// `rt.preflight = "warn"` let the controller start anyway.
    pub const EXCEEDED: u32 = 2;
}

/// What an operator asks of the controller ([`ControlRequest::kind`]).
pub mod request_kind {
    /// Idle or Stopped → Approach.
    pub const START: u32 = 1;
    /// Any mode → Stopped, outputs safe.
    pub const STOP: u32 = 2;
    /// Fault or Stopped → Idle, clears latched faults.
    pub const RESET: u32 = 3;
    /// Set up to [`super::MAX_SET_PARAMS`] live parameters
    /// ([`super::param`]) at one cycle boundary, all or none.
    pub const SET: u32 = 4;
    /// Read the live parameters; changes nothing.
    pub const GET: u32 = 5;
    /// Idle or Stopped → Identify: run the identification experiment
    /// (refused while the tip touches the surface).
    pub const IDENTIFY: u32 = 6;
}

/// Live parameters that `SET` may change ([`ParamValue::param`]).
pub mod param {
    /// Desired contact force f_d [N].
    pub const FORCE_DESIRED: u32 = 1;
    /// Force gain K_pf [-]; refused if the force loop would be unstable.
    pub const KPF: u32 = 2;
    /// Structural (piezo) control: 0 off, 1 on.
    pub const STRUCTURAL: u32 = 3;
}

/// The most parameters one `SET` carries (every [`param`] once).
pub const MAX_SET_PARAMS: usize = 3;

/// One parameter of a `SET`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexlink/param-value/v4")]
#[repr(C)]
pub struct ParamValue {
    /// A [`param`] value.
    pub param: u32,
    /// Padding, always zero.
    pub reserved: u32,
    /// The new value (SI units of the parameter).
    pub value: f64,
}

/// The longest a request may wait for the control loop [ns]: a later
/// [`ControlRequest::deadline_ns`] is cut to this much after receipt, and
/// 0 (no deadline) means [`DEFAULT_REQUEST_WINDOW_NS`].
pub const MAX_REQUEST_WINDOW_NS: u64 = 5_000_000_000;
/// The window of a request without a deadline [ns] (500 ms).
pub const DEFAULT_REQUEST_WINDOW_NS: u64 = 500_000_000;

/// An operator request on the `<p>/control` request-response service.
///
/// The controller decides on a request at a cycle boundary of its control
/// loop, before `deadline_ns`, or not at all: a request the loop did not
/// reach in time is never applied later, and the answer says so
/// ([`outcome::EXPIRED`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexlink/control-request/v4")]
#[repr(C)]
pub struct ControlRequest {
    /// A [`request_kind`] value.
    pub kind: u32,
    /// The number of valid entries in `params` for `SET` (1..=3, each
    /// parameter at most once); 0 otherwise.
    pub count: u32,
    /// `CLOCK_MONOTONIC` of the host [ns] by which the request must be
    /// decided; never applied at or after it. 0: the controller's default,
    /// [`DEFAULT_REQUEST_WINDOW_NS`] after it received the request. Cut to
    /// [`MAX_REQUEST_WINDOW_NS`] after receipt.
    pub deadline_ns: u64,
    /// The parameters of a `SET`, applied together or not at all.
    pub params: [ParamValue; MAX_SET_PARAMS],
}

impl ControlRequest {
    /// A request of `kind` without parameters (START, STOP, RESET, GET).
    pub fn new(kind: u32, deadline_ns: u64) -> Self {
        Self {
            kind,
            deadline_ns,
            ..Self::default()
        }
    }

    /// A `SET` of the (param, value) pairs; `None` if there are none or
    /// more than [`MAX_SET_PARAMS`].
    pub fn set(pairs: &[(u32, f64)], deadline_ns: u64) -> Option<Self> {
        if pairs.is_empty() || pairs.len() > MAX_SET_PARAMS {
            return None;
        }
        let mut r = Self::new(request_kind::SET, deadline_ns);
        r.count = pairs.len() as u32;
        for (slot, &(param, value)) in r.params.iter_mut().zip(pairs) {
            *slot = ParamValue {
                param,
                reserved: 0,
                value,
            };
        }
        Some(r)
    }
}

/// [`ControlResponse::outcome`]: what became of a request.
pub mod outcome {
    /// Refused (a rule, the mode, an unstable gain): nothing changed, and
    /// `message` says why.
    pub const REFUSED: u32 = 0;
    /// Applied at a cycle boundary (a `SET` takes effect from that cycle;
    /// a `GET` was answered).
    pub const APPLIED: u32 = 1;
    /// The control loop did not reach a cycle boundary before the deadline
    /// (e.g. a lockstep plant that went silent); the request was cancelled
    /// and will never be applied. Nothing changed.
    pub const EXPIRED: u32 = 2;
    /// The controller cannot tell (its loop took the request but did not
    /// answer before the deadline and a grace period). Read the truth with
    /// a `GET` or the status.
    pub const UNKNOWN: u32 = 3;
}

/// The length of the fixed message buffer in [`ControlResponse`].
pub const MESSAGE_LEN: usize = 160;

/// The controller's answer to a [`ControlRequest`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("flexlink/control-response/v4")]
#[repr(C)]
pub struct ControlResponse {
    /// An [`outcome`] value: refused, applied, expired or unknown.
    pub outcome: u32,
    /// The controller [`mode`] after the request.
    pub mode: u32,
    /// Desired force f_d in effect [N].
    pub f_d: f64,
    /// K_pf in effect [-].
    pub kpf: f64,
    /// 1 if structural control is enabled.
    pub structural_enabled: u32,
    /// Number of valid bytes in `message`.
    pub message_len: u32,
    /// UTF-8 reason or confirmation, not NUL-terminated.
    pub message: [u8; MESSAGE_LEN],
}

impl Default for ControlResponse {
    fn default() -> Self {
        Self {
            outcome: outcome::REFUSED,
            mode: mode::IDLE,
            f_d: 0.0,
            kpf: 0.0,
            structural_enabled: 0,
            message_len: 0,
            message: [0; MESSAGE_LEN],
        }
    }
}

impl ControlResponse {
    /// Copies `text` into the fixed message buffer, cut at a character
    /// boundary if it is longer than [`MESSAGE_LEN`].
    pub fn set_message(&mut self, text: &str) {
        let mut end = text.len().min(MESSAGE_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.message = [0; MESSAGE_LEN];
        self.message[..end].copy_from_slice(&text.as_bytes()[..end]);
        self.message_len = end as u32;
    }

    /// The message as text; invalid UTF-8 from a foreign peer yields `"?"`.
    pub fn message(&self) -> &str {
        let len = (self.message_len as usize).min(MESSAGE_LEN);
        core::str::from_utf8(&self.message[..len]).unwrap_or("?")
    }
}

/// The longest service-name prefix accepted (iceoryx2 limits whole names).
pub const MAX_PREFIX_LEN: usize = 64;

/// The four service names under one prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// `<prefix>/measurement`
    pub measurement: String,
    /// `<prefix>/command`
    pub command: String,
    /// `<prefix>/status`
    pub status: String,
    /// `<prefix>/control`
    pub control: String,
}

/// Why a service prefix was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PrefixError {
    /// The prefix was empty.
    Empty,
    /// The prefix was longer than [`MAX_PREFIX_LEN`] bytes.
    TooLong {
        /// Its length in bytes.
        len: usize,
    },
    /// The prefix held a character other than `[A-Za-z0-9_-/.]`.
    BadChar {
        /// The offending character.
        ch: char,
    },
}

impl core::fmt::Display for PrefixError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Empty => write!(
                f,
                "service prefix is empty: expected 1..={MAX_PREFIX_LEN} characters"
            ),
            Self::TooLong { len } => {
                write!(
                    f,
                    "service prefix is {len} bytes long: expected at most {MAX_PREFIX_LEN}"
                )
            }
            Self::BadChar { ch } => write!(
                f,
                "service prefix contains {ch:?}: expected only letters, digits, '_', '-', '.', '/'"
            ),
        }
    }
}

impl std::error::Error for PrefixError {}

impl ServiceNames {
    /// Builds the service names under `prefix`, after checking it.
    pub fn new(prefix: &str) -> Result<Self, PrefixError> {
        if prefix.is_empty() {
            return Err(PrefixError::Empty);
        }
        if prefix.len() > MAX_PREFIX_LEN {
            return Err(PrefixError::TooLong { len: prefix.len() });
        }
        if let Some(ch) = prefix
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/')))
        {
            return Err(PrefixError::BadChar { ch });
        }
        Ok(Self {
            measurement: format!("{prefix}/measurement"),
            command: format!("{prefix}/command"),
            status: format!("{prefix}/status"),
            control: format!("{prefix}/control"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_stable() {
        // A foreign driver mirrors these sizes; a change here is a protocol break.
        assert_eq!(
            core::mem::size_of::<PlantTruth>(),
            8 * 7 + 8 * MAX_CHANNELS + 8 + 8
        );
        assert_eq!(
            core::mem::size_of::<Measurement>(),
            8 * 6
                + 8 * MAX_CHANNELS
                + 8
                + 8
                + core::mem::size_of::<PlantTruth>()
                + 8 * (1 + MAX_CHANNELS)
        );
        assert_eq!(core::mem::size_of::<Measurement>(), 336);
        assert_eq!(
            core::mem::size_of::<Command>(),
            8 * 4 + 8 * MAX_CHANNELS + 16
        );
        assert_eq!(core::mem::align_of::<Measurement>(), 8);
        assert_eq!(
            core::mem::size_of::<ControlRequest>(),
            16 + 16 * MAX_SET_PARAMS
        );
        assert_eq!(core::mem::size_of::<ControlResponse>(), 32 + MESSAGE_LEN);
    }

    #[test]
    fn set_requests_carry_one_to_three_parameters() {
        assert!(ControlRequest::set(&[], 0).is_none());
        assert!(ControlRequest::set(&[(1, 1.0); 4], 0).is_none());
        let r = ControlRequest::set(&[(param::FORCE_DESIRED, 3.0), (param::KPF, 0.1)], 7).unwrap();
        assert_eq!((r.kind, r.count, r.deadline_ns), (request_kind::SET, 2, 7));
        assert_eq!(r.params[1].param, param::KPF);
        assert_eq!(r.params[2], ParamValue::default());
    }

    #[test]
    fn name_tables_cover_every_wire_value() {
        for (i, n) in mode::NAMES.iter().enumerate() {
            assert_eq!(n.value as usize, i, "mode::NAMES is indexed by wire value");
            assert_eq!(mode::name(n.value), n.name);
            assert_eq!(n.lower, n.name.to_lowercase());
            assert_eq!(n.tag, n.name.to_uppercase());
        }
        assert_eq!(mode::name(mode::REGULATE), "Regulate");
        assert_eq!(mode::tag(mode::IDLE), "IDLE");
        assert_eq!(mode::name(99), "unknown");
        assert_eq!(mode::tag(99), "UNKNOWN");
        let mut bits = 0;
        for (bit, name) in fault::NAMES {
            assert_eq!(bit.count_ones(), 1, "{name}");
            assert_eq!(fault::name(bit), name);
            bits |= bit;
        }
        assert_eq!(
            bits,
            (1 << fault::NAMES.len()) - 1,
            "every fault bit is named"
        );
        assert_eq!(fault::name(0), "unknown fault");
        assert_eq!(
            fault::name(fault::SEQUENCE | fault::FORCE_LIMIT),
            "unknown fault"
        );
    }

    #[test]
    fn every_type_name_carries_the_version() {
        let suffix = format!("/v{PROTOCOL_VERSION}");
        // SAFETY: `type_name` only returns the static name set by the derive.
        let names = unsafe {
            [
                <PlantTruth as ZeroCopySend>::type_name(),
                <Measurement as ZeroCopySend>::type_name(),
                <Command as ZeroCopySend>::type_name(),
                <ControllerStatus as ZeroCopySend>::type_name(),
                <ControlRequest as ZeroCopySend>::type_name(),
                <ControlResponse as ZeroCopySend>::type_name(),
            ]
        };
        for name in names {
            assert!(
                name.starts_with("flexlink/") && name.ends_with(&suffix),
                "{name}"
            );
        }
        let mut bits = 0;
        for (bit, _) in plant_status::NAMES {
            bits |= bit;
        }
        assert_eq!(bits, plant_status::DEFINED);
    }

    #[test]
    fn prefix_rules() {
        assert!(ServiceNames::new("flexlink").is_ok());
        assert_eq!(ServiceNames::new(""), Err(PrefixError::Empty));
        assert_eq!(
            ServiceNames::new("a b"),
            Err(PrefixError::BadChar { ch: ' ' })
        );
        let long = "x".repeat(MAX_PREFIX_LEN + 1);
        assert_eq!(
            ServiceNames::new(&long),
            Err(PrefixError::TooLong {
                len: MAX_PREFIX_LEN + 1
            })
        );
        let n = ServiceNames::new("t/1").unwrap();
        assert_eq!(n.command, "t/1/command");
    }

    #[test]
    fn response_message_cuts_at_char_boundary() {
        let mut r = ControlResponse::default();
        let text = "é".repeat(MESSAGE_LEN);
        r.set_message(&text);
        assert!(r.message().chars().all(|c| c == 'é'));
        assert!(r.message_len as usize <= MESSAGE_LEN);
    }
}
