//! The daemon's start-up wiring: everything `flexlinkd` does between
//! parsing its arguments and exiting, as a library function that a test can
//! drive without spawning a process.
//!
//! [`load_config`] loads and validates the configuration (with the
//! command-line overrides); [`run`] then goes through named steps, so that
//! each can be read, and the first tested, on its own:
//!
//! 1. [`prepare`]: a pure function from the options and the configuration
//!    to a [`Plan`]. It builds the design model once (the paper profile's
//!    K_pf margin and the recording's metadata share it), refuses unstable
//!    gains or K_pf ([`startup_analysis`]), and sizes the rings and the
//!    recording. It opens no service, starts no thread, touches no file.
//! 2. Hold the machine's settings for the run (`/dev/cpu_dma_latency`,
//!    `rt.housekeeping_cpus`), start the event logger and the recorder.
//! 3. Spawn the RT thread and wait for its start-up: it locks memory,
//!    takes SCHED_FIFO and its CPU, opens the plant I/O (iceoryx2 ports are
//!    bound to the thread that made them), runs the pre-flight check, and
//!    then [`crate::runtime::run`] until [`LoopShared::stop`], the
//!    configured duration or an operator stop.
//! 4. Operate: the calling thread serves control requests (the operator
//!    bridge to the RT thread), status at 10 Hz and on every mode change,
//!    and systemd's READY=1 and WATCHDOG=1 (the latter only while the RT
//!    loop makes progress).
//! 5. Finish: the recording, the last status, the exit summary, and the
//!    loop's report and timing statistics.
//!
//! Every failure is a [`DaemonError`]: one variant per way start-up or the
//! run can fail, keeping its cause ([`std::error::Error::source`]), with
//! the exit code `flexlinkd` uses ([`DaemonError::class`]): 2 for bad input
//! (arguments, config, unstable gains) and a refused pre-flight check, 1
//! for a runtime failure (e.g. another controller on the same prefix). The
//! binary itself only parses arguments, installs the signal handler and the
//! counting allocator, and prints the result.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crate::bridge::OperatorBridge;
use crate::controller::{Controller, ControllerParams, ParamsError};
use crate::io::IoError;
use crate::io::ipc::{ControlCall, ControlServer, IpcOptions, IpcPlantIo, StatusPublisher};
use crate::protocol::clock::{ClockError, now_ns};
use crate::protocol::domain::DomainError;
use crate::protocol::rt::affinity::AffinityError;
use crate::protocol::{ControllerStatus, Pacing, preflight};
use crate::rt::alloc;
use crate::rt::events::{EventLogger, event_queue};
use crate::rt::pm_qos::CpuDmaLatency;
use crate::rt::preflight::PreflightFigures;
use crate::rt::{RtSetup, RtSetupError, RtStats};
use crate::runtime::{
    self, LoopOptions, LoopPorts, LoopReport, LoopShared, OperatorReply, OperatorRequest,
};
use crate::telemetry::{Recorder, RecordingInfo, TelemetryError};
use flexlink_model::config::Compact4;
use flexlink_model::config::PreflightMode;
use flexlink_model::config::{Config, ConfigErrors, Loaded, Profile, VerifiedRanges};
use flexlink_model::discrete::differentiator::Coefficients;
use flexlink_model::model::{ModelError, StructuralModel};
use flexlink_model::stability::closed_loop::{ControllerMatrices, paper_controller};
use flexlink_model::stability::force_margin::{
    ForceLoopParams, KpfError, KpfLimits, MarginError, check_kpf, kpf_limits,
};
use flexlink_model::stability::robust::{
    PlantVariant, RegimeVerdict, RobustError, configured_report, robustness_report,
    sampled_kpf_limits,
};
use flexlink_model::stability::verified::outside;

/// What `flexlinkd` was asked to do (its command line).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DaemonOptions {
    /// Configuration file (`None`: the embedded default config).
    pub config: Option<PathBuf>,
    /// Service-name prefix (overrides `ipc.prefix`).
    pub prefix: Option<String>,
    /// The iceoryx2 config file of the domain to serve in (default: the file
    /// named by $FLEXLINK_ICEORYX_CONFIG if set, else this user's private
    /// domain, generated on first use; `flexlink ipc-config` prints its path).
    pub iceoryx_config: Option<PathBuf>,
    /// Disable the piezo damping loop (Eq. 10), for the comparison.
    pub no_structural: bool,
    /// Follow a lockstep plant: one cycle per measurement, deterministic.
    pub lockstep: bool,
    /// Stop after this much controller time [s] (`None`: run until stopped).
    pub duration: Option<f64>,
    /// Record every cycle to this MCAP file.
    pub record: Option<PathBuf>,
    /// Fail instead of warning when mlockall, SCHED_FIFO or affinity are
    /// refused.
    pub require_rt: bool,
    /// Abort with a message on any allocation inside the RT loop (needs the
    /// counting allocator installed as the global allocator).
    pub strict_rt: bool,
    /// Override `control.rate_hz` [Hz].
    pub rate: Option<f64>,
    /// Run the identification experiment (`[identify]`) from the first
    /// fresh measurement, record it to `record`, then stop
    /// ([`DaemonReport::identify`] says how it ended).
    pub identify: bool,
}

/// Why the daemon stopped with an error. Each variant keeps its cause
/// ([`std::error::Error::source`] gives it where there is one); the
/// [`Display`](core::fmt::Display) text is what `flexlinkd` prints after
/// `flexlinkd: error: `, and [`DaemonError::exit_code`] the code it exits
/// with.
#[derive(Debug)]
pub enum DaemonError {
    /// The configuration or a gains file it names was refused (while it
    /// was read, or by its validation). Exit code 2.
    Config(ConfigErrors),
    /// The iceoryx2 config was refused (exit code 2, it names the file), or
    /// this user's private domain could not be set up (exit code 1).
    Domain(DomainError),
    /// `--duration` is not a positive number of seconds. Exit code 2.
    Duration(f64),
    /// `--identify` without `--record`. Exit code 2.
    IdentifyWithoutRecord,
    /// The controller's parameters could not be built from the config and
    /// its gains. Exit code 2.
    Params(ParamsError),
    /// The stability analysis of the sampled loop could not run. Exit
    /// code 2.
    Robustness(RobustError),
    /// The gains are unstable on the configured plant or on the
    /// robustness set. Exit code 2.
    Unstable(Box<Instability>),
    /// The structural model of the link could not be built. Exit code 2.
    Model(ModelError),
    /// The paper profile's force loop refuses `control.force.kpf`. Exit
    /// code 2.
    ForceLoop(Box<ForceLoopRefusal>),
    /// The paper profile's K_pf limit table could not be computed. Exit
    /// code 2.
    KpfTable {
        /// `control.force.contact_threshold` [N], the table's lowest force.
        contact_threshold: f64,
        /// `supervisor.force_limit` [N], the table's highest force.
        force_limit: f64,
        /// The cause.
        error: MarginError,
    },
    /// The RT set-up failed: a step refused with `--require-rt` (exit
    /// code 1) or a priority or CPU the machine does not have (the
    /// config's fault, exit code 2).
    RtSetup(RtSetupError),
    /// The pre-flight check could not run its clock. Exit code 2.
    Preflight(ClockError),
    /// The machine cannot hold the configured deadline: the pre-flight
    /// wake-up latency exceeded the stale window with
    /// `rt.preflight = "refuse"`. Exit code 2, like bad input: under
    /// systemd (`RestartPreventExitStatus=2`) it is not restarted, since a
    /// restart would measure the same machine; tune it or change the
    /// config.
    PreflightRefused(Box<PreflightRefusal>),
    /// `rt.housekeeping_cpus` refused with `--require-rt`. Exit code 1.
    Housekeeping(AffinityError),
    /// The event logger thread could not start. Exit code 1.
    EventLogger(std::io::Error),
    /// The recording could not be created. Exit code 1.
    Record {
        /// The file asked for.
        path: PathBuf,
        /// The cause.
        error: TelemetryError,
    },
    /// An iceoryx2 service could not be opened, e.g. another controller
    /// on the same prefix. Exit code 1.
    Ipc(IoError),
    /// The RT thread could not be spawned. Exit code 1.
    RtThreadSpawn(std::io::Error),
    /// The RT thread ended before it reported its start-up. Exit code 1.
    RtThreadDied,
    /// The RT thread panicked. Exit code 1.
    RtThreadPanicked,
    /// The RT loop refused its period (zero). Exit code 1.
    ZeroPeriod,
}

/// What kind of failure a [`DaemonError`] is, which decides the exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorClass {
    /// Bad input: arguments, configuration, gains, an unstable K_pf. Exit
    /// code 2 (under systemd: do not restart, fix the input).
    Input,
    /// A runtime failure, e.g. another controller on the same prefix, or a
    /// refused RT set-up with `--require-rt`. Exit code 1.
    Runtime,
    /// The machine cannot hold the configured deadline (a refused
    /// pre-flight check). Exit code 2: a restart would measure the same
    /// machine.
    Environment,
}

impl DaemonError {
    /// Which kind of failure this is.
    pub fn class(&self) -> ErrorClass {
        match self {
            Self::Domain(DomainError::Config { .. }) => ErrorClass::Input,
            Self::RtSetup(RtSetupError::Refused { .. }) => ErrorClass::Runtime,
            Self::Config(_)
            | Self::Duration(_)
            | Self::IdentifyWithoutRecord
            | Self::Params(_)
            | Self::Robustness(_)
            | Self::Unstable(_)
            | Self::Model(_)
            | Self::ForceLoop(_)
            | Self::KpfTable { .. }
            | Self::RtSetup(_)
            | Self::Preflight(_) => ErrorClass::Input,
            Self::PreflightRefused(_) => ErrorClass::Environment,
            Self::Domain(_)
            | Self::Housekeeping(_)
            | Self::EventLogger(_)
            | Self::Record { .. }
            | Self::Ipc(_)
            | Self::RtThreadSpawn(_)
            | Self::RtThreadDied
            | Self::RtThreadPanicked
            | Self::ZeroPeriod => ErrorClass::Runtime,
        }
    }

    /// The process exit code: 2 for [`ErrorClass::Input`] and
    /// [`ErrorClass::Environment`], 1 for [`ErrorClass::Runtime`].
    pub fn exit_code(&self) -> u8 {
        match self.class() {
            ErrorClass::Input | ErrorClass::Environment => 2,
            ErrorClass::Runtime => 1,
        }
    }

    /// What went wrong (names the key, the value and the rule where it
    /// can): the [`Display`](core::fmt::Display) text.
    pub fn message(&self) -> String {
        self.to_string()
    }
}

impl core::fmt::Display for DaemonError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Config(e) => write!(f, "invalid configuration:\n{e}"),
            Self::Domain(e) => write!(f, "{e}"),
            Self::Duration(d) => write!(f, "--duration = {d}: must be > 0"),
            Self::IdentifyWithoutRecord => {
                f.write_str("--identify records the experiment: expected --record FILE.mcap")
            }
            Self::Params(e) => write!(f, "{e}"),
            Self::Robustness(e) => write!(f, "{e}"),
            Self::Unstable(i) => write!(f, "{i}"),
            Self::Model(e) => write!(
                f,
                "structural model of the link (beam.*, hub.*, tip.*, piezo.*, \
                 model.element_length, design.modes): {e}"
            ),
            Self::ForceLoop(r) => write!(f, "{r}"),
            Self::KpfTable {
                contact_threshold,
                force_limit,
                error,
            } => write!(
                f,
                "K_pf limit table (control.force.contact_threshold = {} N to \
                 supervisor.force_limit = {} N): {error}",
                Compact4(*contact_threshold),
                Compact4(*force_limit)
            ),
            Self::RtSetup(e @ RtSetupError::Refused { .. }) => write!(f, "--require-rt: {e}"),
            Self::RtSetup(e) => write!(f, "invalid configuration: {e}"),
            Self::Preflight(e) => write!(f, "pre-flight: {e}"),
            Self::PreflightRefused(r) => write!(f, "{}", r.plan.refusal(&r.figures)),
            Self::Housekeeping(e) => write!(f, "--require-rt: rt.housekeeping_cpus: {e}"),
            Self::EventLogger(e) => write!(f, "cannot start the event logger: {e}"),
            Self::Record { path, error } => {
                write!(f, "cannot record to {}: {error}", path.display())
            }
            Self::Ipc(e) => write!(f, "{e}"),
            Self::RtThreadSpawn(e) => write!(f, "cannot start the RT thread: {e}"),
            Self::RtThreadDied => f.write_str("the RT thread died during start-up"),
            Self::RtThreadPanicked => f.write_str("the RT thread panicked"),
            Self::ZeroPeriod => f.write_str("the RT loop could not start (zero period)"),
        }
    }
}

impl std::error::Error for DaemonError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Config(e) => Some(e),
            Self::Domain(e) => Some(e),
            Self::Params(e) => Some(e),
            Self::Robustness(e) => Some(e),
            Self::Model(e) => Some(e),
            Self::ForceLoop(r) => Some(&r.error),
            Self::KpfTable { error, .. } => Some(error),
            Self::RtSetup(e) => Some(e),
            Self::Preflight(e) => Some(e),
            Self::Housekeeping(e) => Some(e),
            Self::EventLogger(e) | Self::RtThreadSpawn(e) => Some(e),
            Self::Record { error, .. } => Some(error),
            Self::Ipc(e) => Some(e),
            Self::Duration(_)
            | Self::IdentifyWithoutRecord
            | Self::Unstable(_)
            | Self::PreflightRefused(_)
            | Self::RtThreadDied
            | Self::RtThreadPanicked
            | Self::ZeroPeriod => None,
        }
    }
}

/// Gains the start-up stability gate refuses.
#[derive(Debug, Clone, PartialEq)]
pub enum Instability {
    /// Unstable on the configured plant (always refused).
    ConfiguredPlant {
        /// `control.profile`.
        profile: &'static str,
        /// The configured plant.
        plant: PlantVariant,
        /// The first unstable regime's verdict.
        verdict: RegimeVerdict,
        /// `control.force.kpf` [-], named when the contact loop is the
        /// unstable one (it closes the force law).
        kpf: f64,
    },
    /// Unstable on plants of the robustness set, with
    /// `robustness.enforce = true`.
    RobustnessSet(SetInstability),
}

/// The plants of the robustness set on which the gains are unstable.
#[derive(Debug, Clone, PartialEq)]
pub struct SetInstability {
    /// `control.profile`.
    pub profile: &'static str,
    /// How many plant loops are unstable.
    pub unstable: usize,
    /// How many plant loops the set has (three regimes per plant).
    pub loops: usize,
    /// The first unstable one.
    pub example: (PlantVariant, RegimeVerdict),
}

impl core::fmt::Display for SetInstability {
    /// The finding alone (the warning with `robustness.enforce = false`).
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let (p, r) = &self.example;
        write!(
            f,
            "control.profile = {:?}: the gains are unstable on {} of the {} plant loops of the \
             robustness set, e.g. {p} ({}, radius {:.6})",
            self.profile, self.unstable, self.loops, r.regime, r.radius
        )
    }
}

impl core::fmt::Display for Instability {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::ConfiguredPlant {
                profile,
                plant,
                verdict: r,
                kpf,
            } => {
                write!(
                    f,
                    "control.profile = {profile:?}: the gains are unstable on the configured \
                     plant ({plant}), {} loop: spectral radius {:.6} >= 1 (least damped pole \
                     ζ = {:.4} at {:.0} rad/s)",
                    r.regime, r.radius, r.min_damping, r.min_damping_omega
                )?;
                // In contact the loop closes Eq. 9 too: name its gain, the
                // one key an operator is likely to have changed.
                if r.regime == "contact" {
                    write!(
                        f,
                        "; the contact loop closes the force law at control.force.kpf = {kpf} \
                         (K_pf): lower K_pf, or "
                    )?;
                } else {
                    f.write_str("; ")?;
                }
                f.write_str("refused (run `flexlink design`)")
            }
            Self::RobustnessSet(s) => write!(
                f,
                "{s}; refused (run `flexlink design`, or robustness.enforce = false to run a \
                 known-fragile baseline in simulation)"
            ),
        }
    }
}

/// The paper profile's force loop refuses `control.force.kpf`.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceLoopRefusal {
    /// `control.force.desired` [N].
    pub desired: f64,
    /// `contact.stiffness` [N/m^1.5].
    pub contact_stiffness: f64,
    /// `control.force.kpf` [-].
    pub kpf: f64,
    /// The cause.
    pub error: KpfError,
}

impl core::fmt::Display for ForceLoopRefusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match &self.error {
            KpfError::Margin(m) => write!(
                f,
                "the force-loop margin at control.force.desired = {} N on contact.stiffness = \
                 {} N/m^1.5, control.force.kpf = {}: {m}",
                Compact4(self.desired),
                Compact4(self.contact_stiffness),
                self.kpf
            ),
            other => write!(f, "{other}"),
        }
    }
}

/// A refused pre-flight check: the plan it ran and what it measured.
#[derive(Debug, Clone)]
pub struct PreflightRefusal {
    /// The check as configured.
    pub plan: PreflightPlan,
    /// What it measured.
    pub figures: PreflightFigures,
}

/// The exit code of a run that finished but whose recording lost cycles
/// (a write error such as a full disk, or a writer that fell behind): the
/// file is not the whole run. Under systemd it is a failure, not restarted
/// (`RestartPreventExitStatus=2 3`): a restart would not free the disk.
pub const EXIT_RECORDING_INCOMPLETE: u8 = 3;

/// What a run did, for the exit summary.
#[derive(Debug, Clone)]
pub struct DaemonReport {
    /// The loop's report (cycles, final mode and faults, I/O errors…).
    pub report: LoopReport,
    /// The RT thread's timing statistics ([`RtStats::summary`] is what
    /// `flexlinkd` prints at exit).
    pub stats: RtStats,
    /// The recording, if one was made.
    pub recording: Option<RecordingOutcome>,
    /// The pre-flight figures, if the check ran.
    pub preflight: Option<PreflightFigures>,
    /// How the identification experiment went (`--identify` only).
    pub identify: Option<IdentifyOutcome>,
    /// The last status the daemon published (after the loop's safe stop,
    /// with the recording's final counts), if the loop published one: what
    /// `flexlink status` would have shown last.
    pub status: Option<ControllerStatus>,
}

/// How a `--identify` run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdentifyOutcome {
    /// Cycles of the experiment that ran.
    pub cycles: u64,
    /// Cycles of the plan.
    pub total: u64,
    /// Fault bits latched at the end (e.g. the force guard).
    pub faults: u32,
}

impl IdentifyOutcome {
    /// True if every cycle of the plan ran and no fault latched.
    pub fn completed(&self) -> bool {
        self.cycles == self.total && self.total > 0 && self.faults == 0
    }

    /// Why it was cut short, for the exit message; `None` if it completed.
    pub fn reason(&self) -> Option<String> {
        if self.completed() {
            return None;
        }
        let faults: Vec<&str> = crate::protocol::fault::NAMES
            .iter()
            .filter(|(bit, _)| self.faults & bit != 0)
            .map(|(_, name)| *name)
            .collect();
        let why = if faults.is_empty() {
            "stopped before the end (operator stop, signal or the plant's end of run)".to_string()
        } else {
            format!("fault: {}", faults.join(", "))
        };
        Some(format!(
            "identification cut short after {} of {} cycles: {why}",
            self.cycles, self.total
        ))
    }
}

/// `flexlinkd`'s exit code for a `--identify` run cut short (the force
/// guard, a fault, a stop).
pub const EXIT_IDENTIFY_ABORTED: u8 = 4;

/// How a recording ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingOutcome {
    /// Cycles in the file (complete chunks).
    pub written: u64,
    /// Cycles the RT sink dropped because the ring was full.
    pub dropped: u64,
    /// Cycles a write error kept from the file.
    pub lost: u64,
    /// The error that ended the recording, if any (names the OS error).
    pub error: Option<String>,
}

impl RecordingOutcome {
    /// Whether the file lacks cycles the loop ran.
    pub fn lost_data(&self) -> bool {
        self.dropped + self.lost > 0 || self.error.is_some()
    }
}

impl DaemonReport {
    /// `flexlinkd`'s exit code for this run: 0, or
    /// [`EXIT_RECORDING_INCOMPLETE`] when the recording lost data.
    pub fn exit_code(&self) -> u8 {
        if self.identify.is_some_and(|i| !i.completed()) {
            return EXIT_IDENTIFY_ABORTED;
        }
        match &self.recording {
            Some(r) if r.lost_data() => EXIT_RECORDING_INCOMPLETE,
            _ => 0,
        }
    }
}

/// The controller of `params` as the discrete system the stability
/// analysis closes around the plant: the flexlink law's own matrices, or
/// Eq. 10 with its differentiator (zero gains with structural control off).
pub fn loop_controller(params: &ControllerParams, structural: bool) -> ControllerMatrices {
    let m = params.channels;
    match (&params.rate_feedback, structural) {
        (Some(ss), true) => ControllerMatrices::of(ss),
        _ => {
            let g = |g: &crate::law::GainMatrix| {
                nalgebra::DMatrix::from_fn(m, m, |i, j| if structural { g[(i, j)] } else { 0.0 })
            };
            let d: &Coefficients = &params.differentiator;
            paper_controller(&g(&params.g1), &g(&params.g2), d.b0, d.pole)
        }
    }
}

/// Refuses `ctl` if its loop is unstable on the configured plant (always)
/// or on any plant of the robustness set (unless `robustness.enforce =
/// false`); warns about plants below `robustness.min_damping`.
pub fn check_robustness(
    cfg: &Config,
    ctl: &ControllerMatrices,
    verified: Option<&VerifiedRanges>,
) -> Result<(), DaemonError> {
    // Gains whose recorded ranges hold the configured plant were verified
    // on its neighbourhood when they were made: check the configured plant
    // alone. Otherwise re-centre the set on the configured plant, and say why.
    let fast = match verified {
        Some(r) => {
            let out = outside(r, cfg);
            if out.is_empty() {
                true
            } else {
                let list: Vec<String> = out.iter().map(ToString::to_string).collect();
                tracing::warn!(
                    "the configured plant lies outside the ranges the gains were verified on: {}; \
                     checking the robustness set around the configured plant instead (run \
                     `flexlink design` for gains made for this plant)",
                    list.join(", ")
                );
                false
            }
        }
        None => false,
    };
    let report = if fast {
        configured_report(cfg, ctl)
    } else {
        robustness_report(cfg, ctl)
    }
    .map_err(DaemonError::Robustness)?;
    let profile = cfg.control.profile.name();
    let configured = &report.plants[0];
    if let Some(r) = configured.regimes.iter().find(|r| r.radius >= 1.0) {
        return Err(DaemonError::Unstable(Box::new(
            Instability::ConfiguredPlant {
                profile,
                plant: configured.plant,
                verdict: r.clone(),
                kpf: cfg.control.force.kpf,
            },
        )));
    }
    let (worst_r, worst_z) = report.worst();
    if fast {
        tracing::info!(
            "gains stable on the configured plant (radius {worst_r:.6}, least ζ = {worst_z:.4}), \
             which lies inside the ranges they were verified on"
        );
        return Ok(());
    }
    let mut unstable = report.unstable();
    if let Some((p, r)) = unstable.next() {
        let set = SetInstability {
            profile,
            unstable: 1 + unstable.count(),
            loops: 3 * (report.plants.len() - 1),
            example: (*p, r.clone()),
        };
        if cfg.robustness.enforce {
            return Err(DaemonError::Unstable(Box::new(Instability::RobustnessSet(
                set,
            ))));
        }
        tracing::warn!("{set}; running anyway because robustness.enforce = false");
    } else {
        let below = report.below_margin().count();
        if below > 0 {
            tracing::warn!(
                "gains stable on every plant of the robustness set, but {below} loops are below \
                 robustness.min_damping = {} (worst ζ = {worst_z:.4})",
                cfg.robustness.min_damping
            );
        } else {
            tracing::info!(
                "gains stable on the configured plant and all {} plants of the robustness set \
                 (worst radius {worst_r:.6}, worst ζ = {worst_z:.4} >= {})",
                report.plants.len() - 1,
                cfg.robustness.min_damping
            );
        }
    }
    Ok(())
}

/// Reads and checks the iceoryx2 config `opts` names (`--iceoryx-config`,
/// else `$FLEXLINK_ICEORYX_CONFIG`, else this user's private domain, set
/// up on first use): text, TOML, iceoryx2's keys
/// ([`crate::protocol::domain::load_file`]). A refused file is bad input
/// (exit code 2) that names the file; a private domain that cannot be set
/// up is a runtime failure (exit code 1), as when the services open.
pub fn check_iceoryx_config(opts: &DaemonOptions) -> Result<(), DaemonError> {
    crate::protocol::domain::load(opts.iceoryx_config.as_deref())
        .map(|_| ())
        .map_err(DaemonError::Domain)
}

/// Loads the configuration named in `opts` (or the embedded default),
/// applies the `--prefix` and `--rate` overrides and validates the result,
/// and checks the iceoryx2 config ([`check_iceoryx_config`]): every input
/// file is read and checked here, before [`run`] starts any thread.
pub fn load_config(opts: &DaemonOptions) -> Result<Loaded, DaemonError> {
    let mut loaded = Config::load(opts.config.as_deref()).map_err(DaemonError::Config)?;
    if let Some(p) = &opts.prefix {
        loaded.config.ipc.prefix = p.clone();
    }
    if let Some(r) = opts.rate {
        loaded.config.control.rate_hz = r;
    }
    loaded.config.validate().map_err(DaemonError::Config)?;
    check_iceoryx_config(opts)?;
    Ok(loaded)
}

/// Whether the structural (piezo) loop runs: `control.piezo.enabled` and
/// no `--no-structural`.
pub fn structural(opts: &DaemonOptions, cfg: &Config) -> bool {
    cfg.control.piezo.enabled && !opts.no_structural
}

/// Everything `flexlinkd` checks and computes from its inputs before it
/// starts any thread or touches the RT set-up: the `--duration`, the
/// controller's parameters, the exact sampled loop on the configured plant
/// and on the robustness set, the K_pf margin and its limit table. A bad
/// input of any kind is a [`DaemonError`] of exit code 2 that names the
/// key; nothing here panics on a validated config, however extreme its
/// values (`tests/config_fuzz.rs` sweeps them).
pub fn startup_analysis(
    opts: &DaemonOptions,
    loaded: &Loaded,
) -> Result<ControllerParams, DaemonError> {
    analyse(opts, loaded, false).map(|(params, _)| params)
}

/// [`startup_analysis`], which also returns the structural model if it
/// built one: the paper profile's force-loop margin needs it, and with
/// `want_model` it is built for the caller in any case (the recording's
/// metadata names its α), so that it is built once.
fn analyse(
    opts: &DaemonOptions,
    loaded: &Loaded,
    want_model: bool,
) -> Result<(ControllerParams, Option<StructuralModel>), DaemonError> {
    if let Some(d) = opts.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(DaemonError::Duration(d));
    }
    let cfg = &loaded.config;
    let structural = structural(opts, cfg);
    let params =
        ControllerParams::from_config(cfg, &loaded.gains, loaded.flexlink.as_ref(), structural)
            .map_err(DaemonError::Params)?;
    // The whole loop, exactly as it will run, on the configured plant and
    // on every plant of the robustness set: refuse gains it shows unstable
    // before anything moves.
    let ctl = loop_controller(&params, structural);
    // The recorded ranges belong to the flexlink gains; the paper's
    // have none.
    let verified = match cfg.control.profile {
        Profile::Flexlink => loaded.flexlink.as_ref().and_then(|g| g.verified.as_ref()),
        Profile::Paper => None,
    };
    check_robustness(cfg, &ctl, verified)?;
    let model = if want_model || cfg.control.profile == Profile::Paper {
        Some(StructuralModel::design(cfg).map_err(DaemonError::Model)?)
    } else {
        None
    };
    let limits = match (cfg.control.profile, &model) {
        (Profile::Paper, Some(model)) => paper_kpf_limits(cfg, loaded, model, structural)?,
        // The same table from the exact sampled loop with the law in it.
        _ => sampled_kpf_limits(
            cfg,
            &ctl,
            cfg.control.force.contact_threshold,
            cfg.supervisor.force_limit,
            16,
        )
        .map_err(DaemonError::Robustness)?,
    };
    let params = params
        .with_kpf_limits(limits)
        .map_err(DaemonError::Params)?;
    Ok((params, model))
}

/// The paper profile's force-loop margin on the linearised contact model
/// (Eq. 12 closed around Eq. 9): refuses an unstable K_pf, and tabulates
/// the limit over the contact forces.
fn paper_kpf_limits(
    cfg: &Config,
    loaded: &Loaded,
    model: &StructuralModel,
    structural: bool,
) -> Result<KpfLimits, DaemonError> {
    let rotating = model.rotating();
    let margin = ForceLoopParams::from_config(cfg, &loaded.gains, model.alpha, structural);
    let force = &cfg.control.force;
    let m = check_kpf(&rotating, &margin, force.kpf).map_err(|error| {
        DaemonError::ForceLoop(Box::new(ForceLoopRefusal {
            desired: force.desired,
            contact_stiffness: cfg.contact.stiffness,
            kpf: force.kpf,
            error,
        }))
    })?;
    let ld = m.least_damped;
    tracing::info!(
        "force loop stable at K_pf = {} (least damped pole {:.2} ± {:.2}i rad/s)",
        force.kpf,
        ld.re,
        ld.im
    );
    kpf_limits(
        &rotating,
        &margin,
        force.contact_threshold,
        cfg.supervisor.force_limit,
        16,
    )
    .map_err(|error| DaemonError::KpfTable {
        contact_threshold: force.contact_threshold,
        force_limit: cfg.supervisor.force_limit,
        error,
    })
}

/// The sizes of the rings between the RT thread and the non-RT threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rings {
    /// Loop events for the logger thread.
    pub events: usize,
    /// Status snapshots for the operator thread.
    pub status: usize,
    /// Operator requests to the loop.
    pub requests: usize,
    /// The loop's replies to them.
    pub replies: usize,
}

/// The recording a run will make.
#[derive(Debug, Clone)]
pub struct RecordingPlan {
    /// The MCAP file.
    pub path: PathBuf,
    /// Cycle records the ring between the RT sink and the writer holds.
    pub capacity: usize,
    /// What the file says about itself (config, gains, pacing, α…).
    pub info: RecordingInfo,
}

/// Everything a run needs, computed from the options and the loaded
/// configuration by [`prepare`] before anything is set up: no thread, no
/// IPC, no RT set-up, no file.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The controller's parameters, checked by the start-up analysis
    /// (with the identification's autostart under `--identify`).
    pub params: ControllerParams,
    /// Whether the structural (piezo) loop runs.
    pub structural: bool,
    /// `--lockstep`: the plant sets the pace.
    pub lockstep: bool,
    /// `--identify`: run the identification experiment.
    pub identify: bool,
    /// Cycles of the identification plan (0 without one).
    pub identify_total: u64,
    /// `ipc.prefix` (with `--prefix`).
    pub prefix: String,
    /// `control.rate_hz` (with `--rate`) [Hz].
    pub rate_hz: f64,
    /// The control period [ns].
    pub period_ns: u64,
    /// What the RT loop is asked to do.
    pub loop_opts: LoopOptions,
    /// The ring sizes.
    pub rings: Rings,
    /// The recording (`--record`).
    pub recording: Option<RecordingPlan>,
    /// The iceoryx2 services to open.
    pub ipc: IpcOptions,
    /// What the RT thread sets up (memory lock, SCHED_FIFO, its CPU).
    pub rt_setup: RtSetup,
    /// The pre-flight check, if it runs (never in lockstep).
    pub preflight: Option<PreflightPlan>,
    /// `rt.housekeeping_cpus`: where the non-RT threads run.
    pub housekeeping_cpus: Vec<usize>,
    /// `rt.cpu_dma_latency_us` (negative: no hold).
    pub cpu_dma_latency_us: i32,
    /// `--require-rt`.
    pub require_rt: bool,
    /// `--strict-rt`.
    pub strict_rt: bool,
}

/// Start-up step 1: checks the options and the loaded configuration and
/// computes the run's plan — the start-up analysis ([`startup_analysis`]),
/// the pacing, the ring sizes, the recording's metadata (with the α of the
/// structural model the analysis built) and the RT and pre-flight set-up.
/// Pure apart from its log lines: it opens no service, starts no thread
/// and touches neither the machine's RT settings nor a file.
pub fn prepare(opts: &DaemonOptions, loaded: &Loaded) -> Result<Plan, DaemonError> {
    if opts.identify && opts.record.is_none() {
        return Err(DaemonError::IdentifyWithoutRecord);
    }
    let (mut params, model) = analyse(opts, loaded, opts.record.is_some())?;
    let cfg = &loaded.config;
    if opts.identify {
        // Into Identify on the first fresh measurement, never the approach.
        params.supervisor.autostart = true;
        params.supervisor.autostart_identify = true;
        if let Some(plan) = &params.identify {
            log_identify_plan(plan, cfg);
        }
    }
    let identify_total = params.identify.as_ref().map_or(0, |p| p.total_cycles());
    let period_ns = (1e9 / cfg.control.rate_hz).round() as u64;
    let loop_opts = LoopOptions {
        pacing: if opts.lockstep {
            Pacing::Lockstep
        } else {
            Pacing::Realtime
        },
        period_ns,
        // A lockstep plant sets the pace; only a plant silent for seconds
        // (dead, or starved on a loaded machine) is stale.
        lockstep_timeout_ns: crate::protocol::LOCKSTEP_TIMEOUT_NS,
        duration_s: opts.duration,
        status_every: (cfg.control.rate_hz / 10.0).max(1.0) as u64,
        warmup_cycles: 100,
        max_cycles: None,
        identify: opts.identify,
    };
    let recording = match (&opts.record, &model) {
        (Some(path), Some(model)) => Some(RecordingPlan {
            path: path.clone(),
            capacity: record_capacity(opts, cfg.control.rate_hz, identify_total),
            info: recording_info(opts, loaded, model, structural(opts, cfg)),
        }),
        _ => None,
    };
    let mut ipc = IpcOptions::from(&cfg.ipc);
    ipc.iceoryx_config = opts.iceoryx_config.clone();
    let preflight =
        (!opts.lockstep && cfg.rt.preflight != PreflightMode::Off).then(|| PreflightPlan {
            mode: cfg.rt.preflight,
            seconds: cfg.rt.preflight_seconds,
            limit_ns: period_ns.saturating_mul(cfg.supervisor.stale_cycles as u64),
            stale_cycles: cfg.supervisor.stale_cycles,
            period_ns,
            context: preflight_context(cfg),
        });
    Ok(Plan {
        params,
        structural: structural(opts, cfg),
        lockstep: opts.lockstep,
        identify: opts.identify,
        identify_total,
        prefix: cfg.ipc.prefix.clone(),
        rate_hz: cfg.control.rate_hz,
        period_ns,
        loop_opts,
        rings: Rings {
            events: 4096,
            status: 64,
            requests: 16,
            replies: 16,
        },
        recording,
        ipc,
        rt_setup: cfg.rt.setup(opts.require_rt),
        preflight,
        housekeeping_cpus: cfg.rt.housekeeping_cpus.clone(),
        cpu_dma_latency_us: cfg.rt.cpu_dma_latency_us,
        require_rt: opts.require_rt,
        strict_rt: opts.strict_rt,
    })
}

/// Says what the identification experiment will do.
fn log_identify_plan(plan: &flexlink_model::identify::Plan, cfg: &Config) {
    tracing::info!(
        "identification: {} cycles ({:.1} s): hold {} cycles, then {} + {} + {} periods of {} cycles; torque ±{} N·m and plates ±{} V on {} lines from {} Hz",
        plan.total_cycles(),
        plan.total_cycles() as f64 / cfg.control.rate_hz,
        plan.hold_cycles(),
        plan.ramp_periods(),
        plan.transient_periods(),
        plan.measured_periods(),
        plan.period_cycles(),
        plan.amplitude(0),
        plan.amplitude(1),
        (0..plan.inputs())
            .map(|i| plan.bins(i).len())
            .sum::<usize>(),
        plan.bins(0)
            .first()
            .map_or(0.0, |&k| k as f64 / cfg.identify.period_seconds),
    );
}

/// The recorder's ring [cycle records]. Lockstep runs are fast and short:
/// hold the whole run so no record is dropped; real time keeps a few
/// seconds.
fn record_capacity(opts: &DaemonOptions, rate_hz: f64, identify_total: u64) -> usize {
    let cycles = opts
        .duration
        .map_or(1 << 16, |d| (d * rate_hz) as usize + 1024);
    if opts.lockstep && opts.identify {
        // The writer keeps pace with a lockstep loop; a quarter of a
        // million cycles (≈ 150 MB) absorbs its stalls.
        (identify_total as usize + 1024).min(1 << 18)
    } else if opts.lockstep {
        cycles.min(1 << 20)
    } else {
        1 << 16
    }
}

/// What a recording says about itself: the config and gains as run, the
/// pacing, the structural model's α and the profile.
fn recording_info(
    opts: &DaemonOptions,
    loaded: &Loaded,
    model: &StructuralModel,
    structural: bool,
) -> RecordingInfo {
    let cfg = &loaded.config;
    let pacing = if opts.lockstep {
        "lockstep"
    } else {
        "realtime"
    };
    RecordingInfo {
        config_toml: toml::to_string(cfg).unwrap_or_default(),
        gains_toml: toml::to_string(&loaded.gains).unwrap_or_default(),
        extra: [
            ("structural".to_string(), structural.to_string()),
            ("pacing".to_string(), pacing.to_string()),
            ("alpha".to_string(), format!("{:e}", model.alpha)),
            (
                "profile".to_string(),
                cfg.control.profile.name().to_string(),
            ),
            (
                "flexlink_gains_toml".to_string(),
                loaded
                    .flexlink
                    .as_ref()
                    .and_then(|g| toml::to_string(g).ok())
                    .unwrap_or_default(),
            ),
        ]
        .into(),
    }
}

/// Runs the daemon on `loaded` (see the module docs) until `shared.stop`,
/// the configured duration or an operator stop, and returns what the loop
/// did. Logs as it goes (start-up, mode changes, faults, the exit summary).
///
/// The steps: [`prepare`] the plan; hold the machine's settings for the
/// run and start the non-RT companions; spawn the RT thread and wait for
/// its start-up; operate until the loop ends; finish (recording, summary).
pub fn run(
    opts: &DaemonOptions,
    loaded: Loaded,
    shared: Arc<LoopShared>,
) -> Result<DaemonReport, DaemonError> {
    let plan = prepare(opts, &loaded)?;
    drop(loaded);
    // No deep C-states for as long as the daemon runs (the hold ends when
    // `_latency_hold` is dropped, at the end of this function).
    let _latency_hold = hold_cpu_dma_latency(plan.cpu_dma_latency_us);
    // The non-RT threads spawned from here on inherit this thread's CPUs.
    let process_cpus = crate::rt::affinity::current();
    let _housekeeping =
        Housekeeping::apply(&plan.housekeeping_cpus, &process_cpus, plan.require_rt)?;

    // Non-RT companions and the rings, all sized by the plan.
    let (events, event_rx) = event_queue::<runtime::LoopEvent>(plan.rings.events);
    let mut logger = EventLogger::spawn(event_rx).map_err(DaemonError::EventLogger)?;
    let (mut recorder, sink) = match &plan.recording {
        Some(r) => {
            let (rec, sink) = Recorder::start(&r.path, &r.info, r.capacity).map_err(|error| {
                DaemonError::Record {
                    path: r.path.clone(),
                    error,
                }
            })?;
            (Some(rec), Some(sink))
        }
        None => (None, None),
    };
    let (status_tx, status_rx) = rtrb::RingBuffer::<ControllerStatus>::new(plan.rings.status);
    let (req_tx, req_rx) = rtrb::RingBuffer::<OperatorRequest>::new(plan.rings.requests);
    let (reply_tx, reply_rx) = rtrb::RingBuffer::<OperatorReply>::new(plan.rings.replies);
    if plan.strict_rt {
        alloc::set_strict(true);
    }

    let unpin = (plan.rt_setup.cpu.is_none() && !plan.housekeeping_cpus.is_empty())
        .then(|| process_cpus.clone());
    let rt = spawn_rt(RtThreadInputs {
        controller: Controller::new(plan.params),
        ipc: plan.ipc.clone(),
        setup: plan.rt_setup,
        unpin,
        preflight: plan.preflight,
        loop_opts: plan.loop_opts,
        stats: RtStats::new(plan.period_ns),
        ports: LoopPorts {
            record: sink,
            events,
            status: status_tx,
            requests: req_rx,
            replies: reply_tx,
        },
        shared: shared.clone(),
    })?;
    tracing::info!(
        "flexlinkd running: prefix {:?}, {} Hz, {}, structural control {}",
        plan.prefix,
        plan.rate_hz,
        if plan.lockstep {
            "lockstep"
        } else {
            "real time"
        },
        if plan.structural { "on" } else { "off" }
    );

    let ends = OperatorEnds {
        status: status_rx,
        requests: req_tx,
        replies: reply_rx,
    };
    let mut operated = operate(&plan.ipc, ends, &shared, &rt, recorder.as_ref())?;
    let outcome = rt
        .handle
        .join()
        .map_err(|_| DaemonError::RtThreadPanicked)?;
    let recording = recorder.as_mut().map(finish_recording);
    // The last status, with the recording's final counts.
    while let Ok(s) = operated.status.pop() {
        operated.newest = Some(s);
    }
    let status = operated.newest.map(|mut s| {
        annotate(&mut s, recorder.as_ref(), rt.preflight.as_ref());
        let _ = operated.publisher.publish(&s);
        s
    });
    logger.stop();
    let (report, stats) = outcome.ok_or(DaemonError::ZeroPeriod)?;
    Ok(DaemonReport {
        status,
        ..finish(
            plan.identify,
            plan.identify_total,
            report,
            stats,
            recording,
            rt.preflight,
        )
    })
}

/// The RT thread's inputs, moved into it.
struct RtThreadInputs {
    controller: Controller,
    ipc: IpcOptions,
    setup: RtSetup,
    /// The process's CPUs, to leave the housekeeping set for (an unpinned
    /// RT thread with `rt.housekeeping_cpus`).
    unpin: Option<Vec<usize>>,
    preflight: Option<PreflightPlan>,
    loop_opts: LoopOptions,
    stats: RtStats,
    ports: LoopPorts,
    shared: Arc<LoopShared>,
}

/// What the RT thread reports once it is set up.
struct RtStart {
    /// Refused RT set-up steps, one warning each.
    warnings: Vec<String>,
    /// The pre-flight figures, if the check ran (and did not refuse).
    preflight: Option<PreflightFigures>,
}

/// The running RT thread.
struct RtThread {
    handle: std::thread::JoinHandle<Option<(LoopReport, RtStats)>>,
    /// The pre-flight figures, if the check ran.
    preflight: Option<PreflightFigures>,
}

/// Start-up step 2: spawns the RT thread and waits until it has opened the
/// plant I/O, applied the RT set-up and run the pre-flight check; logs its
/// warnings and the check's verdict.
fn spawn_rt(inputs: RtThreadInputs) -> Result<RtThread, DaemonError> {
    let plan = inputs.preflight.clone();
    let (start_tx, start_rx) = std::sync::mpsc::channel::<Result<RtStart, DaemonError>>();
    let handle = std::thread::Builder::new()
        .name("flexlink-rt".into())
        .stack_size(4 << 20)
        .spawn(move || rt_thread(inputs, &start_tx))
        .map_err(DaemonError::RtThreadSpawn)?;
    match start_rx.recv() {
        Ok(Ok(start)) => {
            for w in start.warnings {
                tracing::warn!("RT set-up: {w}");
            }
            if let (Some(f), Some(p)) = (&start.preflight, &plan) {
                if f.exceeded() {
                    tracing::warn!("{}", p.warning(f));
                } else {
                    tracing::info!("pre-flight passed: {f} ({})", p.context);
                }
            }
            Ok(RtThread {
                handle,
                preflight: start.preflight,
            })
        }
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(e)
        }
        Err(_) => Err(DaemonError::RtThreadDied),
    }
}

/// The RT thread: sets itself up ([`rt_start`]), reports that over
/// `start`, then runs the loop. `None` if the set-up failed or the loop
/// refused its period.
fn rt_thread(
    mut t: RtThreadInputs,
    start: &std::sync::mpsc::Sender<Result<RtStart, DaemonError>>,
) -> Option<(LoopReport, RtStats)> {
    let mut io = match rt_start(&t) {
        Ok((io, started)) => {
            let _ = start.send(Ok(started));
            io
        }
        Err(e) => {
            let _ = start.send(Err(e));
            return None;
        }
    };
    let report = runtime::run(
        &mut io,
        &mut t.controller,
        &mut t.stats,
        &t.loop_opts,
        &mut t.ports,
        &t.shared,
    )
    .ok()?;
    Some((report, t.stats))
}

/// The RT thread's set-up, on the RT thread (iceoryx2 ports are bound to
/// the thread that made them; the pre-flight check measures the thread
/// that will run the loop): opens the plant I/O, leaves the housekeeping
/// CPUs if unpinned, applies the RT set-up, and runs the pre-flight check
/// before any command leaves it.
fn rt_start(t: &RtThreadInputs) -> Result<(IpcPlantIo, RtStart), DaemonError> {
    let io = IpcPlantIo::open(&t.ipc).map_err(DaemonError::Ipc)?;
    let mut warnings: Vec<String> = Vec::new();
    if let Some(cpus) = &t.unpin
        && let Err(e) = crate::rt::affinity::set_current(cpus)
    {
        // Not pinned: back to the process's CPUs, off the housekeeping
        // set it inherited.
        warnings.push(format!("RT thread on the process's CPUs: {e}"));
    }
    // Only a refused step is about --require-rt; a bad priority or CPU is
    // the config's fault (exit 2): [`DaemonError::class`] tells them apart.
    let report = t.setup.apply().map_err(DaemonError::RtSetup)?;
    warnings.extend(report.failures().map(|f| f.to_string()));
    let preflight = match &t.preflight {
        Some(p) => {
            let f =
                crate::rt::preflight::measure(p.period_ns, p.seconds, p.limit_ns, &t.shared.stop)
                    .map_err(DaemonError::Preflight)?;
            if f.exceeded() && p.mode == PreflightMode::Refuse {
                return Err(DaemonError::PreflightRefused(Box::new(PreflightRefusal {
                    plan: p.clone(),
                    figures: f,
                })));
            }
            Some(f)
        }
        None => None,
    };
    Ok((
        io,
        RtStart {
            warnings,
            preflight,
        },
    ))
}

/// The operator thread's ends of the rings.
struct OperatorEnds {
    status: rtrb::Consumer<ControllerStatus>,
    requests: rtrb::Producer<OperatorRequest>,
    replies: rtrb::Consumer<OperatorReply>,
}

/// What [`operate`] leaves for the end of the run.
struct Operated {
    /// The status publisher, for the last status.
    publisher: StatusPublisher,
    /// The status ring, drained at the end.
    status: rtrb::Consumer<ControllerStatus>,
    /// The newest status seen.
    newest: Option<ControllerStatus>,
}

/// Start-up step 3: serves the operator on the calling thread until the RT
/// thread ends: control requests (one in flight at a time, through the
/// [`OperatorBridge`]), status at 10 Hz and on every mode change, and
/// systemd's READY=1 and WATCHDOG=1 (the latter only while the RT loop
/// makes progress). Says STOPPING=1 at the end.
fn operate(
    ipc: &IpcOptions,
    mut ends: OperatorEnds,
    shared: &Arc<LoopShared>,
    rt: &RtThread,
    recorder: Option<&Recorder>,
) -> Result<Operated, DaemonError> {
    let mut publisher = StatusPublisher::open(ipc).map_err(DaemonError::Ipc)?;
    let mut server = ControlServer::open(ipc).map_err(DaemonError::Ipc)?;
    let mut bridge = OperatorBridge::new(ends.requests, ends.replies, shared.clone());
    let pre = rt.preflight.as_ref();
    let mut call: Option<ControlCall> = None;
    let mut ready = false;
    let mut last_pet = (Instant::now(), 0u64);
    let mut last_status_pub = Instant::now();
    let mut newest: Option<ControllerStatus> = None;
    while !rt.handle.is_finished() {
        // Control requests, one in flight at a time, never blocking this
        // loop (status and systemd go on while the RT loop decides).
        if call.is_none()
            && let Ok(Some(c)) = server.receive()
        {
            match bridge.submit(c.request(), now_ns(), newest.as_ref()) {
                Some(resp) => {
                    let _ = c.answer(resp);
                }
                None => call = Some(c),
            }
        }
        if let Some(c) = call.take() {
            match bridge.poll(now_ns(), newest.as_ref()) {
                Some(resp) => {
                    let _ = c.answer(resp);
                }
                None => call = Some(c),
            }
        }
        while let Ok(mut s) = ends.status.pop() {
            let mode_changed = newest.is_none_or(|n| n.mode != s.mode || n.faults != s.faults);
            annotate(&mut s, recorder, pre);
            newest = Some(s);
            if mode_changed {
                let _ = publisher.publish(&s);
                last_status_pub = Instant::now();
            }
        }
        if let Some(s) = newest.as_mut()
            && last_status_pub.elapsed() >= Duration::from_millis(100)
        {
            annotate(s, recorder, pre);
            let _ = publisher.publish(s);
            last_status_pub = Instant::now();
        }
        let progress = shared.progress.load(Ordering::Relaxed);
        if !ready && progress > 0 {
            ready = true;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        }
        if last_pet.0.elapsed() >= Duration::from_millis(250) {
            // Pet the systemd watchdog only while the RT loop advances: a
            // stuck loop stops the petting and systemd restarts the unit.
            if progress > last_pet.1 {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
            last_pet = (Instant::now(), progress);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    // A request in flight when the loop ended: its reply, if the loop
    // decided, or a cancel (the loop will never take it now).
    if let Some(c) = call.take() {
        let resp = bridge
            .poll(u64::MAX, newest.as_ref())
            .or_else(|| bridge.poll(u64::MAX, newest.as_ref()));
        if let Some(resp) = resp {
            let _ = c.answer(resp);
        }
    }
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    Ok(Operated {
        publisher,
        status: ends.status,
        newest,
    })
}

/// Finishes the recording and says how it ended.
fn finish_recording(r: &mut Recorder) -> RecordingOutcome {
    let result = r.finish();
    let outcome = RecordingOutcome {
        written: r.written(),
        dropped: r.dropped(),
        lost: r.lost(),
        error: result.as_ref().err().map(ToString::to_string),
    };
    if outcome.lost_data() {
        tracing::error!(
            "recording incomplete: {}: {} cycles lost ({} dropped by a full ring, {} to a write \
             error); the file holds {} cycles in complete chunks{}",
            r.path().display(),
            outcome.dropped + outcome.lost,
            outcome.dropped,
            outcome.lost,
            outcome.written,
            outcome
                .error
                .as_ref()
                .map_or(String::new(), |e| format!("; cause: {e}"))
        );
    } else {
        let segments = result.as_ref().map_or(1, |s| s.segments);
        let files = if segments > 1 {
            format!(
                " and {} more segment files beside it (up to {})",
                segments - 1,
                crate::telemetry::segment_path(r.path(), segments - 1).display()
            )
        } else {
            String::new()
        };
        tracing::info!(
            "recording complete: {}{files} ({} cycles, 0 lost)",
            r.path().display(),
            outcome.written
        );
    }
    outcome
}

/// Start-up step 4 (the end of the run): logs the exit summary and how the
/// identification went, and builds the report.
fn finish(
    identify: bool,
    identify_total: u64,
    report: LoopReport,
    stats: RtStats,
    recording: Option<RecordingOutcome>,
    preflight: Option<PreflightFigures>,
) -> DaemonReport {
    tracing::info!(
        "stopped after {} cycles ({:.3} s), mode {}, faults {:#x}, I/O errors {}, lockstep timeouts {}, RT allocations {}/{}",
        report.cycles,
        report.time_s,
        crate::protocol::mode::name(report.mode),
        report.faults,
        report.io_errors,
        report.lockstep_timeouts,
        report.rt_allocations.0,
        report.rt_allocations.1
    );
    let identify = identify.then_some(IdentifyOutcome {
        cycles: report.identify_cycles,
        total: identify_total,
        faults: report.faults,
    });
    match identify.as_ref().map(IdentifyOutcome::reason) {
        Some(None) => tracing::info!(
            "identification complete: {} cycles recorded with mode IDENTIFY",
            identify_total
        ),
        Some(Some(why)) => tracing::error!("{why}"),
        None => {}
    }
    DaemonReport {
        report,
        stats,
        recording,
        preflight,
        identify,
        status: None,
    }
}

/// The pre-flight check as configured: the RT thread measures its wake-up
/// latency for `seconds` before the loop starts.
#[derive(Debug, Clone, PartialEq)]
pub struct PreflightPlan {
    /// `rt.preflight`: refuse or warn when the latency exceeds the limit.
    pub mode: PreflightMode,
    /// `rt.preflight_seconds` [s].
    pub seconds: f64,
    /// The stale window: `supervisor.stale_cycles` periods [ns].
    pub limit_ns: u64,
    /// `supervisor.stale_cycles`.
    pub stale_cycles: u32,
    /// The control period [ns].
    pub period_ns: u64,
    /// The conditions, for the messages.
    pub context: String,
}

impl PreflightPlan {
    fn excess(&self, f: &PreflightFigures) -> String {
        format!(
            "pre-flight: the worst wake-up latency, {:.1} µs, exceeds the stale window of {:.1} µs \
             (supervisor.stale_cycles = {} periods of {:.1} µs): a stall that long latches the \
             STALE fault. Measured {:.1} s, {}: {f}",
            f.max_ns as f64 * 1e-3,
            f.limit_ns as f64 * 1e-3,
            self.stale_cycles,
            self.period_ns as f64 * 1e-3,
            self.seconds,
            self.context
        )
    }

    fn refusal(&self, f: &PreflightFigures) -> String {
        format!(
            "{}. Refusing to start (rt.preflight = \"refuse\"): tune the machine \
             (deploy/README.md, \"Tuning a lab PC for the 10 kHz loop\"), or lower \
             control.rate_hz, or raise supervisor.stale_cycles, or set rt.preflight = \"warn\"",
            self.excess(f)
        )
    }

    fn warning(&self, f: &PreflightFigures) -> String {
        format!(
            "{}. Starting anyway (rt.preflight = \"warn\"); expect STALE faults; tuning: \
             deploy/README.md, \"Tuning a lab PC for the 10 kHz loop\"",
            self.excess(f)
        )
    }
}

/// The conditions the pre-flight check ran under, for its messages.
fn preflight_context(cfg: &Config) -> String {
    format!(
        "{} Hz, SCHED_FIFO {}, CPU {}, /dev/cpu_dma_latency {}",
        cfg.control.rate_hz,
        cfg.rt.priority,
        if cfg.rt.cpu < 0 {
            "unpinned".to_string()
        } else {
            cfg.rt.cpu.to_string()
        },
        if cfg.rt.cpu_dma_latency_us < 0 {
            "not held".to_string()
        } else {
            format!("held at {} µs", cfg.rt.cpu_dma_latency_us)
        }
    )
}

/// Fills the status fields that the operator thread knows: the recorder's
/// counts and the pre-flight figures.
fn annotate(s: &mut ControllerStatus, rec: Option<&Recorder>, pre: Option<&PreflightFigures>) {
    if let Some(r) = rec {
        s.recorded_cycles = r.written();
        s.recorder_lost_cycles = r.missing();
        s.recorder_errno = r.error_errno().unwrap_or(0);
    }
    match pre {
        Some(f) => {
            s.preflight_latency_ns = f.percentiles();
            s.preflight_limit_ns = f.limit_ns;
            s.preflight = if f.exceeded() {
                preflight::EXCEEDED
            } else {
                preflight::PASSED
            };
        }
        None => s.preflight = preflight::SKIPPED,
    }
}

/// Takes the `/dev/cpu_dma_latency` hold for `value_us` (negative: none)
/// and says so; a refused hold is a warning, not a failure.
fn hold_cpu_dma_latency(value_us: i32) -> Option<CpuDmaLatency> {
    if value_us < 0 {
        tracing::info!("rt.cpu_dma_latency_us = {value_us}: no /dev/cpu_dma_latency hold");
        return None;
    }
    match CpuDmaLatency::hold(value_us) {
        Ok(h) => {
            tracing::info!(
                "holding /dev/cpu_dma_latency at {value_us} µs while flexlinkd runs (no CPU idle \
                 state with a longer exit latency)"
            );
            Some(h)
        }
        Err(e) => {
            tracing::warn!("{e}; running without it");
            None
        }
    }
}

/// The calling thread moved to `rt.housekeeping_cpus` for the daemon's
/// run (the non-RT threads inherit it), and back to the process's CPUs
/// when dropped.
struct Housekeeping {
    restore: Option<Vec<usize>>,
}

impl Housekeeping {
    fn apply(cpus: &[usize], process: &[usize], require_rt: bool) -> Result<Self, DaemonError> {
        if cpus.is_empty() {
            return Ok(Self { restore: None });
        }
        // Every thread that exists now (this one, the signal handler's) is
        // non-RT; the ones spawned later inherit the set.
        match crate::rt::affinity::set_all_threads(cpus)
            .and_then(|_| crate::rt::affinity::set_current(cpus))
        {
            Ok(()) => {
                tracing::info!(
                    "non-RT threads (logger, recorder, status, operator) on CPUs {cpus:?} \
                     (rt.housekeeping_cpus)"
                );
                Ok(Self {
                    restore: Some(process.to_vec()),
                })
            }
            Err(e) if require_rt => Err(DaemonError::Housekeeping(e)),
            Err(e) => {
                tracing::warn!("rt.housekeeping_cpus: {e}; the non-RT threads stay where they are");
                Ok(Self { restore: None })
            }
        }
    }
}

impl Drop for Housekeeping {
    fn drop(&mut self) {
        if let Some(cpus) = &self.restore {
            let _ = crate::rt::affinity::set_all_threads(cpus);
        }
    }
}

#[cfg(test)]
mod tests {
    //! [`prepare`] is pure: these tests build plans from in-memory configs,
    //! with no IPC, no thread and no file (the recording's path is only
    //! named).

    use super::*;
    use std::error::Error as _;

    fn default_loaded() -> Loaded {
        Config::load(None).expect("the embedded default config")
    }

    #[test]
    fn the_default_config_gives_a_real_time_plan_with_the_default_rings() {
        let loaded = default_loaded();
        let opts = DaemonOptions {
            record: Some(PathBuf::from("/nonexistent/run.mcap")),
            ..Default::default()
        };
        let plan = prepare(&opts, &loaded).expect("the default config is accepted");
        assert_eq!(plan.params.profile(), Profile::Flexlink);
        assert!(plan.structural);
        assert!(!plan.lockstep && !plan.identify);
        // The plan of `[identify]` is built either way (it only runs with
        // --identify).
        assert_eq!(
            plan.identify_total,
            plan.params
                .identify
                .as_ref()
                .map_or(0, |p| p.total_cycles())
        );
        assert_eq!(plan.rate_hz, 10_000.0);
        assert_eq!(plan.period_ns, 100_000);
        assert_eq!(plan.loop_opts.pacing, Pacing::Realtime);
        assert_eq!(plan.loop_opts.period_ns, 100_000);
        assert_eq!(plan.loop_opts.status_every, 1000);
        assert_eq!(plan.loop_opts.duration_s, None);
        assert_eq!(
            plan.rings,
            Rings {
                events: 4096,
                status: 64,
                requests: 16,
                replies: 16
            }
        );
        // Real time keeps a few seconds of records, whatever the duration.
        let rec = plan.recording.as_ref().expect("--record plans a recording");
        assert_eq!(rec.path, PathBuf::from("/nonexistent/run.mcap"));
        assert_eq!(rec.capacity, 1 << 16);
        // The recording names the α of the structural model of this config.
        let alpha = StructuralModel::design(&loaded.config).unwrap().alpha;
        assert_eq!(rec.info.extra["alpha"], format!("{alpha:e}"));
        assert_eq!(rec.info.extra["profile"], "flexlink");
        assert_eq!(rec.info.extra["pacing"], "realtime");
        assert_eq!(rec.info.extra["structural"], "true");
        assert!(!rec.info.extra["flexlink_gains_toml"].is_empty());
        // The pre-flight check runs in real time, against the stale window.
        let pre = plan.preflight.as_ref().expect("rt.preflight = \"refuse\"");
        assert_eq!(pre.mode, PreflightMode::Refuse);
        assert_eq!(pre.limit_ns, 3 * 100_000);
        assert_eq!(plan.ipc, {
            let mut ipc = IpcOptions::from(&loaded.config.ipc);
            ipc.iceoryx_config = None;
            ipc
        });
        assert_eq!(plan.rt_setup, loaded.config.rt.setup(false));
    }

    #[test]
    fn a_lockstep_run_holds_its_whole_recording_and_skips_the_preflight() {
        let loaded = default_loaded();
        let opts = DaemonOptions {
            lockstep: true,
            no_structural: true,
            duration: Some(2.0),
            record: Some(PathBuf::from("run.mcap")),
            ..Default::default()
        };
        let plan = prepare(&opts, &loaded).expect("accepted");
        assert!(!plan.structural);
        assert_eq!(plan.loop_opts.pacing, Pacing::Lockstep);
        assert_eq!(plan.loop_opts.period_ns, 100_000);
        assert_eq!(
            plan.loop_opts.lockstep_timeout_ns,
            crate::protocol::LOCKSTEP_TIMEOUT_NS
        );
        assert_eq!(plan.loop_opts.duration_s, Some(2.0));
        assert!(plan.preflight.is_none());
        let rec = plan.recording.as_ref().unwrap();
        assert_eq!(rec.capacity, 20_000 + 1024);
        assert_eq!(rec.info.extra["pacing"], "lockstep");
        assert_eq!(rec.info.extra["structural"], "false");
        // Without --record there is no recording (and no model is needed).
        let plan = prepare(
            &DaemonOptions {
                record: None,
                ..opts
            },
            &loaded,
        )
        .unwrap();
        assert!(plan.recording.is_none());
    }

    #[test]
    fn an_identification_run_autostarts_and_sizes_its_ring_to_the_plan() {
        let loaded = default_loaded();
        let opts = DaemonOptions {
            lockstep: true,
            identify: true,
            record: Some(PathBuf::from("id.mcap")),
            ..Default::default()
        };
        let plan = prepare(&opts, &loaded).expect("accepted");
        assert!(plan.identify && plan.loop_opts.identify);
        assert!(plan.params.supervisor.autostart);
        assert!(plan.params.supervisor.autostart_identify);
        let total = plan.params.identify.as_ref().unwrap().total_cycles();
        assert!(total > 0);
        assert_eq!(plan.identify_total, total);
        assert_eq!(
            plan.recording.unwrap().capacity,
            (total as usize + 1024).min(1 << 18)
        );
    }

    #[test]
    fn refused_inputs_give_their_variant_with_its_cause() {
        let loaded = default_loaded();
        // Option errors: no cause beyond themselves.
        let e = prepare(
            &DaemonOptions {
                identify: true,
                ..Default::default()
            },
            &loaded,
        )
        .unwrap_err();
        assert!(matches!(e, DaemonError::IdentifyWithoutRecord), "{e:?}");
        assert_eq!(e.exit_code(), 2);
        assert!(e.source().is_none());
        assert_eq!(
            e.to_string(),
            "--identify records the experiment: expected --record FILE.mcap"
        );
        let e = prepare(
            &DaemonOptions {
                duration: Some(-1.0),
                ..Default::default()
            },
            &loaded,
        )
        .unwrap_err();
        assert!(matches!(e, DaemonError::Duration(d) if d == -1.0), "{e:?}");
        assert_eq!(e.to_string(), "--duration = -1: must be > 0");

        // The flexlink profile without its gains: the parameters' error is
        // the cause, and the message is its text.
        let mut no_gains = default_loaded();
        no_gains.flexlink = None;
        let e = prepare(&DaemonOptions::default(), &no_gains).unwrap_err();
        assert!(
            matches!(e, DaemonError::Params(ParamsError::MissingFlexlinkGains)),
            "{e:?}"
        );
        assert_eq!(e.class(), ErrorClass::Input);
        let cause = e.source().expect("a cause");
        assert_eq!(
            cause.downcast_ref::<ParamsError>(),
            Some(&ParamsError::MissingFlexlinkGains)
        );
        assert_eq!(e.to_string(), cause.to_string());

        // A K_pf beyond the flexlink law's limit: the gate refuses the
        // contact loop on the configured plant and names K_pf.
        let mut kpf = default_loaded();
        kpf.config.control.force.kpf = 4.0;
        let e = prepare(&DaemonOptions::default(), &kpf).unwrap_err();
        match &e {
            DaemonError::Unstable(i) => match i.as_ref() {
                Instability::ConfiguredPlant { verdict, kpf, .. } => {
                    assert_eq!(verdict.regime, "contact");
                    assert!(verdict.radius >= 1.0);
                    assert_eq!(*kpf, 4.0);
                }
                other => panic!("expected the configured plant, got {other:?}"),
            },
            other => panic!("expected Unstable, got {other:?}"),
        }
        assert_eq!(e.exit_code(), 2);
        let m = e.to_string();
        assert!(m.contains("control.force.kpf = 4 (K_pf)"), "{m}");
        assert!(m.ends_with("refused (run `flexlink design`)"), "{m}");
    }

    #[test]
    fn the_paper_profiles_force_loop_refusal_keeps_the_kpf_error() {
        // The paper's Eq. 9 is stable below K_pf ≈ 0.39; with the
        // robustness gate off the force-loop margin is what refuses 0.6
        // (or the configured plant's contact loop, which closes the same
        // law): either way the message names K_pf.
        let mut loaded = default_loaded();
        loaded.config.control.profile = Profile::Paper;
        loaded.config.robustness.enforce = false;
        loaded.config.control.force.kpf = 0.6;
        let e = prepare(&DaemonOptions::default(), &loaded).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{e}");
        assert!(e.to_string().contains("K_pf"), "{e}");
        match &e {
            DaemonError::ForceLoop(r) => {
                assert_eq!(r.kpf, 0.6);
                let cause = e.source().expect("the K_pf error");
                assert!(cause.downcast_ref::<KpfError>().is_some(), "{cause:?}");
            }
            DaemonError::Unstable(i) => {
                assert!(
                    matches!(i.as_ref(), Instability::ConfiguredPlant { verdict, .. } if verdict.regime == "contact"),
                    "{i:?}"
                );
            }
            other => panic!("expected a K_pf refusal, got {other:?}"),
        }
    }

    #[test]
    fn exit_codes_follow_the_class_of_the_cause() {
        use crate::rt::RtStep;
        let refused = DaemonError::RtSetup(RtSetupError::Refused {
            step: RtStep::Scheduler,
            errno: libc::EPERM,
        });
        assert_eq!(refused.class(), ErrorClass::Runtime);
        assert_eq!(refused.exit_code(), 1);
        assert!(refused.to_string().starts_with("--require-rt: "));
        assert!(refused.source().is_some());
        let bad_cpu = DaemonError::RtSetup(RtSetupError::InvalidCpu {
            cpu: 9999,
            limit: 1024,
        });
        assert_eq!(bad_cpu.exit_code(), 2);
        assert!(bad_cpu.to_string().starts_with("invalid configuration: "));
        assert_eq!(DaemonError::RtThreadPanicked.exit_code(), 1);
        assert_eq!(DaemonError::ZeroPeriod.exit_code(), 1);
    }
}
