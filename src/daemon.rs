//! The daemon's start-up wiring: everything `flexlinkd` does between
//! parsing its arguments and exiting, as a library function that a test can
//! drive without spawning a process.
//!
//! [`load_config`] loads and validates the configuration (with the
//! command-line overrides); [`run`] then builds the design model, refuses
//! an unstable K_pf, builds the controller, sizes the rings to the non-RT
//! threads, opens the recorder and the event logger, and starts the RT
//! thread. The RT thread locks memory, takes SCHED_FIFO and its CPU, opens
//! the plant I/O (iceoryx2 ports are bound to the thread that made them)
//! and runs [`crate::runtime::run`] until [`LoopShared::stop`], the
//! configured duration or an operator stop. The calling thread meanwhile
//! serves the operator: control requests (the operator bridge to the RT
//! thread), status at 10 Hz and on every mode change, and systemd's
//! READY=1 and WATCHDOG=1 (the latter only while the RT loop makes
//! progress). At the end it finishes the recording, logs the exit summary
//! and returns the loop's report and timing statistics.
//!
//! Every failure is a [`DaemonError`] that carries the exit code
//! `flexlinkd` uses: 2 for bad input (arguments, config, unstable gains),
//! 1 for a runtime failure (e.g. another controller on the same prefix).
//! The binary itself only parses arguments, installs the signal handler
//! and the counting allocator, and prints the result.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crate::bridge::OperatorBridge;
use crate::controller::{Controller, ControllerParams};
use crate::io::ipc::{ControlCall, ControlServer, IpcOptions, IpcPlantIo, StatusPublisher};
use crate::protocol::{ControllerStatus, preflight};
use crate::rt::alloc;
use crate::rt::clock::now_ns;
use crate::rt::events::{EventLogger, event_queue};
use crate::rt::pm_qos::CpuDmaLatency;
use crate::rt::preflight::PreflightFigures;
use crate::rt::{RtSetupError, RtStats};
use crate::runtime::{
    self, LoopOptions, LoopPorts, LoopReport, LoopShared, OperatorReply, OperatorRequest, Pacing,
};
use crate::telemetry::{Recorder, RecordingInfo};
use flexlink_model::config::Compact4;
use flexlink_model::config::PreflightMode;
use flexlink_model::config::{Config, Loaded, Profile, VerifiedRanges};
use flexlink_model::discrete::differentiator::Coefficients;
use flexlink_model::model::StructuralModel;
use flexlink_model::stability::closed_loop::{ControllerMatrices, paper_controller};
use flexlink_model::stability::force_margin::{ForceLoopParams, KpfError, check_kpf, kpf_limits};
use flexlink_model::stability::robust::{configured_report, robustness_report, sampled_kpf_limits};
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

/// Why the daemon stopped with an error, with the exit code it means.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DaemonError {
    /// Bad input: arguments, configuration, gains, an unstable K_pf. Exit
    /// code 2 (under systemd: do not restart, fix the input).
    Input(String),
    /// A runtime failure, e.g. another controller on the same prefix, or a
    /// refused RT set-up with `--require-rt`. Exit code 1.
    Runtime(String),
    /// The machine cannot hold the configured deadline: the pre-flight
    /// wake-up latency exceeded the stale window with
    /// `rt.preflight = "refuse"`. Exit code 2, like bad input: under
    /// systemd (`RestartPreventExitStatus=2`) it is not restarted, since a
    /// restart would measure the same machine; tune it or change the
    /// config.
    Environment(String),
}

impl DaemonError {
    /// The process exit code: 2 for [`Self::Input`] and
    /// [`Self::Environment`], 1 for [`Self::Runtime`].
    pub const fn exit_code(&self) -> u8 {
        match self {
            Self::Input(_) | Self::Environment(_) => 2,
            Self::Runtime(_) => 1,
        }
    }

    /// What went wrong (names the key, the value and the rule where it can).
    pub fn message(&self) -> &str {
        match self {
            Self::Input(m) | Self::Runtime(m) | Self::Environment(m) => m,
        }
    }
}

impl core::fmt::Display for DaemonError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.message())
    }
}

impl std::error::Error for DaemonError {}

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
    .map_err(|e| DaemonError::Input(e.to_string()))?;
    let configured = &report.plants[0];
    if let Some(r) = configured.regimes.iter().find(|r| r.radius >= 1.0) {
        // In contact the loop closes Eq. 9 too: name its gain, the one
        // key an operator is likely to have changed.
        let hint = if r.regime == "contact" {
            format!(
                "; the contact loop closes the force law at control.force.kpf = {} (K_pf): \
                 lower K_pf, or ",
                cfg.control.force.kpf
            )
        } else {
            "; ".to_string()
        };
        return Err(DaemonError::Input(format!(
            "control.profile = {:?}: the gains are unstable on the configured plant ({}), \
             {} loop: spectral radius {:.6} >= 1 (least damped pole ζ = {:.4} at {:.0} rad/s)\
             {hint}refused (run `flexlink design`)",
            cfg.control.profile.name(),
            configured.plant,
            r.regime,
            r.radius,
            r.min_damping,
            r.min_damping_omega
        )));
    }
    let unstable: Vec<String> = report
        .unstable()
        .map(|(p, r)| format!("{p} ({}, radius {:.6})", r.regime, r.radius))
        .collect();
    let (worst_r, worst_z) = report.worst();
    if fast {
        let (r, z) = report.worst();
        tracing::info!(
            "gains stable on the configured plant (radius {r:.6}, least ζ = {z:.4}), which lies \
             inside the ranges they were verified on"
        );
        return Ok(());
    }
    if !unstable.is_empty() {
        let msg = format!(
            "control.profile = {:?}: the gains are unstable on {} of the {} plant loops of the \
             robustness set, e.g. {}",
            cfg.control.profile.name(),
            unstable.len(),
            3 * (report.plants.len() - 1),
            unstable[0]
        );
        if cfg.robustness.enforce {
            return Err(DaemonError::Input(format!(
                "{msg}; refused (run `flexlink design`, or robustness.enforce = false to run \
                 a known-fragile baseline in simulation)"
            )));
        }
        tracing::warn!("{msg}; running anyway because robustness.enforce = false");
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
    use crate::protocol::domain::{self, DomainError};
    match domain::load(opts.iceoryx_config.as_deref()) {
        Ok(_) => Ok(()),
        Err(e @ DomainError::Config { .. }) => Err(DaemonError::Input(e.to_string())),
        Err(e) => Err(DaemonError::Runtime(e.to_string())),
    }
}

/// Loads the configuration named in `opts` (or the embedded default),
/// applies the `--prefix` and `--rate` overrides and validates the result,
/// and checks the iceoryx2 config ([`check_iceoryx_config`]): every input
/// file is read and checked here, before [`run`] starts any thread.
pub fn load_config(opts: &DaemonOptions) -> Result<Loaded, DaemonError> {
    let mut loaded = Config::load(opts.config.as_deref())
        .map_err(|e| DaemonError::Input(format!("invalid configuration:\n{e}")))?;
    if let Some(p) = &opts.prefix {
        loaded.config.ipc.prefix = p.clone();
    }
    if let Some(r) = opts.rate {
        loaded.config.control.rate_hz = r;
    }
    loaded
        .config
        .validate()
        .map_err(|e| DaemonError::Input(format!("invalid configuration:\n{e}")))?;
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
/// input of any kind is a [`DaemonError::Input`] (exit code 2) that names
/// the key; nothing here panics on a validated config, however extreme its
/// values (`tests/config_fuzz.rs` sweeps them).
pub fn startup_analysis(
    opts: &DaemonOptions,
    loaded: &Loaded,
) -> Result<ControllerParams, DaemonError> {
    if let Some(d) = opts.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(DaemonError::Input(format!("--duration = {d}: must be > 0")));
    }
    let cfg = &loaded.config;
    let structural = structural(opts, cfg);
    let params =
        ControllerParams::from_config(cfg, &loaded.gains, loaded.flexlink.as_ref(), structural)
            .map_err(|e| DaemonError::Input(e.to_string()))?;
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
    let limits = match cfg.control.profile {
        Profile::Paper => {
            // The force-loop margin on the linearised contact model (Eq. 12
            // closed around Eq. 9): refuse an unstable K_pf.
            let model = StructuralModel::design(cfg).map_err(|e| {
                DaemonError::Input(format!(
                    "structural model of the link (beam.*, hub.*, tip.*, piezo.*, \
                     model.element_length, design.modes): {e}"
                ))
            })?;
            let rotating = model.rotating();
            let margin = ForceLoopParams::from_config(cfg, &loaded.gains, model.alpha, structural);
            let m = check_kpf(&rotating, &margin, cfg.control.force.kpf).map_err(|e| match e {
                KpfError::Margin(m) => DaemonError::Input(format!(
                    "the force-loop margin at control.force.desired = {} N on contact.stiffness = \
                     {} N/m^1.5, control.force.kpf = {}: {m}",
                    Compact4(cfg.control.force.desired),
                    Compact4(cfg.contact.stiffness),
                    cfg.control.force.kpf
                )),
                other => DaemonError::Input(other.to_string()),
            })?;
            let ld = m.least_damped;
            tracing::info!(
                "force loop stable at K_pf = {} (least damped pole {:.2} ± {:.2}i rad/s)",
                cfg.control.force.kpf,
                ld.re,
                ld.im
            );
            kpf_limits(
                &rotating,
                &margin,
                cfg.control.force.contact_threshold,
                cfg.supervisor.force_limit,
                16,
            )
            .map_err(|e| {
                DaemonError::Input(format!(
                    "K_pf limit table (control.force.contact_threshold = {} N to \
                     supervisor.force_limit = {} N): {e}",
                    Compact4(cfg.control.force.contact_threshold),
                    Compact4(cfg.supervisor.force_limit)
                ))
            })?
        }
        // The same table from the exact sampled loop with the law in it.
        Profile::Flexlink => sampled_kpf_limits(
            cfg,
            &ctl,
            cfg.control.force.contact_threshold,
            cfg.supervisor.force_limit,
            16,
        )
        .map_err(|e| DaemonError::Input(e.to_string()))?,
    };
    params
        .with_kpf_limits(limits)
        .map_err(|e| DaemonError::Input(e.to_string()))
}

/// Runs the daemon on `loaded` (see the module docs) until `shared.stop`,
/// the configured duration or an operator stop, and returns what the loop
/// did. Logs as it goes (start-up, mode changes, faults, the exit summary).
pub fn run(
    opts: &DaemonOptions,
    loaded: Loaded,
    shared: Arc<LoopShared>,
) -> Result<DaemonReport, DaemonError> {
    if opts.identify && opts.record.is_none() {
        return Err(DaemonError::Input(
            "--identify records the experiment: expected --record FILE.mcap".into(),
        ));
    }
    let mut params = startup_analysis(opts, &loaded)?;
    let cfg = &loaded.config;
    let structural = structural(opts, cfg);
    if opts.identify {
        // Into Identify on the first fresh measurement, never the approach.
        params.supervisor.autostart = true;
        params.supervisor.autostart_identify = true;
        if let Some(plan) = &params.identify {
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
    }
    let identify_total = params.identify.as_ref().map_or(0, |p| p.total_cycles());
    let mut controller = Controller::new(params);

    // No deep C-states for as long as the daemon runs (the hold ends when
    // `_latency_hold` is dropped, at the end of this function).
    let _latency_hold = hold_cpu_dma_latency(cfg.rt.cpu_dma_latency_us);
    // The non-RT threads spawned from here on inherit this thread's CPUs.
    let process_cpus = crate::rt::affinity::current();
    let _housekeeping = Housekeeping::apply(&cfg.rt.housekeeping_cpus, &process_cpus, opts)?;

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

    // Non-RT companions, all sized here.
    let (events, event_rx) = event_queue::<runtime::LoopEvent>(4096);
    let mut logger = EventLogger::spawn(event_rx)
        .map_err(|e| DaemonError::Runtime(format!("cannot start the event logger: {e}")))?;
    let (mut recorder, sink) = match &opts.record {
        Some(path) => {
            // Lockstep runs are fast and short: hold the whole run so no
            // record is dropped; real time keeps a few seconds.
            let cycles = opts
                .duration
                .map_or(1 << 16, |d| (d * cfg.control.rate_hz) as usize + 1024);
            let capacity = if opts.lockstep && opts.identify {
                // The writer keeps pace with a lockstep loop; a quarter of
                // a million cycles (≈ 150 MB) absorbs its stalls.
                (identify_total as usize + 1024).min(1 << 18)
            } else if opts.lockstep {
                cycles.min(1 << 20)
            } else {
                1 << 16
            };
            let alpha = StructuralModel::design(cfg)
                .map_err(|e| DaemonError::Input(format!("structural model: {e}")))?
                .alpha;
            let info = RecordingInfo {
                config_toml: toml::to_string(cfg).unwrap_or_default(),
                gains_toml: toml::to_string(&loaded.gains).unwrap_or_default(),
                extra: [
                    ("structural".to_string(), structural.to_string()),
                    (
                        "pacing".to_string(),
                        if opts.lockstep {
                            "lockstep"
                        } else {
                            "realtime"
                        }
                        .to_string(),
                    ),
                    ("alpha".to_string(), format!("{:e}", alpha)),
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
            };
            let (r, s) = Recorder::start(path, &info, capacity).map_err(|e| {
                DaemonError::Runtime(format!("cannot record to {}: {e}", path.display()))
            })?;
            (Some(r), Some(s))
        }
        None => (None, None),
    };
    let (status_tx, mut status_rx) = rtrb::RingBuffer::<ControllerStatus>::new(64);
    let (req_tx, req_rx) = rtrb::RingBuffer::<OperatorRequest>::new(16);
    let (reply_tx, reply_rx) = rtrb::RingBuffer::<OperatorReply>::new(16);

    let mut ipc = IpcOptions::from(&cfg.ipc);
    ipc.iceoryx_config = opts.iceoryx_config.clone();
    let setup = cfg.rt.setup(opts.require_rt);
    if opts.strict_rt {
        alloc::set_strict(true);
    }

    // The RT thread. It reports start-up (I/O open, RT set-up) over a
    // channel, then runs the loop.
    let (start_tx, start_rx) = std::sync::mpsc::channel::<Result<RtStart, DaemonError>>();
    let rt_shared = shared.clone();
    let preflight_plan =
        (!opts.lockstep && cfg.rt.preflight != PreflightMode::Off).then(|| Preflight {
            mode: cfg.rt.preflight,
            seconds: cfg.rt.preflight_seconds,
            limit_ns: period_ns.saturating_mul(cfg.supervisor.stale_cycles as u64),
            stale_cycles: cfg.supervisor.stale_cycles,
            period_ns,
            context: preflight_context(cfg),
        });
    let rt_preflight = preflight_plan.clone();
    let rt_unpin =
        (setup.cpu.is_none() && !cfg.rt.housekeeping_cpus.is_empty()).then(|| process_cpus.clone());
    let rt_ipc = ipc.clone();
    let mut stats = RtStats::new(period_ns);
    let rt_thread = std::thread::Builder::new()
        .name("flexlink-rt".into())
        .stack_size(4 << 20)
        .spawn(move || -> Option<(LoopReport, RtStats)> {
            let mut io = match IpcPlantIo::open(&rt_ipc) {
                Ok(io) => io,
                Err(e) => {
                    let _ = start_tx.send(Err(DaemonError::Runtime(e.to_string())));
                    return None;
                }
            };
            let mut warnings: Vec<String> = Vec::new();
            if let Some(cpus) = &rt_unpin
                && let Err(e) = crate::rt::affinity::set_current(cpus)
            {
                // Not pinned: back to the process's CPUs, off the
                // housekeeping set it inherited.
                warnings.push(format!("RT thread on the process's CPUs: {e}"));
            }
            match setup.apply() {
                Ok(report) => warnings.extend(report.failures().map(|f| f.to_string())),
                Err(e) => {
                    // Only a refused step is about --require-rt; a bad
                    // priority or CPU is the config's fault (exit 2).
                    let err = match e {
                        RtSetupError::Refused { .. } => {
                            DaemonError::Runtime(format!("--require-rt: {e}"))
                        }
                        RtSetupError::InvalidPriority { .. } | RtSetupError::InvalidCpu { .. } => {
                            DaemonError::Input(format!("invalid configuration: {e}"))
                        }
                    };
                    let _ = start_tx.send(Err(err));
                    return None;
                }
            };
            // The pre-flight check, on this thread as it will run the loop,
            // before any command leaves it.
            let figures = match &rt_preflight {
                Some(p) => {
                    match crate::rt::preflight::measure(
                        period_ns,
                        p.seconds,
                        p.limit_ns,
                        &rt_shared.stop,
                    ) {
                        Ok(f) => {
                            if f.exceeded() && p.mode == PreflightMode::Refuse {
                                let _ = start_tx.send(Err(DaemonError::Environment(p.refusal(&f))));
                                return None;
                            }
                            Some(f)
                        }
                        Err(e) => {
                            let _ =
                                start_tx.send(Err(DaemonError::Input(format!("pre-flight: {e}"))));
                            return None;
                        }
                    }
                }
                None => None,
            };
            let _ = start_tx.send(Ok(RtStart {
                warnings,
                preflight: figures,
            }));
            let mut ports = LoopPorts {
                record: sink,
                events,
                status: status_tx,
                requests: req_rx,
                replies: reply_tx,
            };
            let report = runtime::run(
                &mut io,
                &mut controller,
                &mut stats,
                &loop_opts,
                &mut ports,
                &rt_shared,
            )
            .ok()?;
            Some((report, stats))
        })
        .map_err(|e| DaemonError::Runtime(format!("cannot start the RT thread: {e}")))?;

    let preflight_figures = match start_rx.recv() {
        Ok(Ok(start)) => {
            for w in start.warnings {
                tracing::warn!("RT set-up: {w}");
            }
            if let (Some(f), Some(p)) = (&start.preflight, &preflight_plan) {
                if f.exceeded() {
                    tracing::warn!("{}", p.warning(f));
                } else {
                    tracing::info!("pre-flight passed: {f} ({})", p.context);
                }
            }
            start.preflight
        }
        Ok(Err(e)) => {
            let _ = rt_thread.join();
            return Err(e);
        }
        Err(_) => {
            return Err(DaemonError::Runtime(
                "the RT thread died during start-up".into(),
            ));
        }
    };
    tracing::info!(
        "flexlinkd running: prefix {:?}, {} Hz, {}, structural control {}",
        cfg.ipc.prefix,
        cfg.control.rate_hz,
        if opts.lockstep {
            "lockstep"
        } else {
            "real time"
        },
        if structural { "on" } else { "off" }
    );

    // The operator thread (this one): control requests, status, systemd.
    let mut status_pub =
        StatusPublisher::open(&ipc).map_err(|e| DaemonError::Runtime(e.to_string()))?;
    let mut server = ControlServer::open(&ipc).map_err(|e| DaemonError::Runtime(e.to_string()))?;
    let mut bridge = OperatorBridge::new(req_tx, reply_rx, shared.clone());
    let mut call: Option<ControlCall> = None;
    let mut ready = false;
    let mut last_pet = (Instant::now(), 0u64);
    let mut last_status_pub = Instant::now();
    let mut newest: Option<ControllerStatus> = None;
    while !rt_thread.is_finished() {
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
        while let Ok(mut s) = status_rx.pop() {
            let mode_changed = newest.is_none_or(|n| n.mode != s.mode || n.faults != s.faults);
            annotate(&mut s, recorder.as_ref(), preflight_figures.as_ref());
            newest = Some(s);
            if mode_changed {
                let _ = status_pub.publish(&s);
                last_status_pub = Instant::now();
            }
        }
        if let Some(s) = newest.as_mut()
            && last_status_pub.elapsed() >= Duration::from_millis(100)
        {
            annotate(s, recorder.as_ref(), preflight_figures.as_ref());
            let _ = status_pub.publish(s);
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
    let outcome = rt_thread
        .join()
        .map_err(|_| DaemonError::Runtime("the RT thread panicked".to_string()))?;
    let recording = recorder.as_mut().map(|r| {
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
    });
    while let Ok(s) = status_rx.pop() {
        newest = Some(s);
    }
    if let Some(mut s) = newest {
        annotate(&mut s, recorder.as_ref(), preflight_figures.as_ref());
        let _ = status_pub.publish(&s);
    }
    logger.stop();
    let Some((report, stats)) = outcome else {
        return Err(DaemonError::Runtime(
            "the RT loop could not start (zero period)".into(),
        ));
    };
    tracing::info!(
        "stopped after {} cycles ({:.3} s), mode {}, faults {:#x}, I/O errors {}, lockstep timeouts {}, RT allocations {}/{}",
        report.cycles,
        report.time_s,
        runtime::mode_name(report.mode),
        report.faults,
        report.io_errors,
        report.lockstep_timeouts,
        report.rt_allocations.0,
        report.rt_allocations.1
    );
    let identify = opts.identify.then_some(IdentifyOutcome {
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
    Ok(DaemonReport {
        report,
        stats,
        recording,
        preflight: preflight_figures,
        identify,
    })
}

/// What the RT thread reports once it is set up.
struct RtStart {
    /// Refused RT set-up steps, one warning each.
    warnings: Vec<String>,
    /// The pre-flight figures, if the check ran (and did not refuse).
    preflight: Option<PreflightFigures>,
}

/// The pre-flight check as configured.
#[derive(Debug, Clone)]
struct Preflight {
    mode: PreflightMode,
    seconds: f64,
    limit_ns: u64,
    stale_cycles: u32,
    period_ns: u64,
    /// The conditions, for the messages.
    context: String,
}

impl Preflight {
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
    fn apply(cpus: &[usize], process: &[usize], opts: &DaemonOptions) -> Result<Self, DaemonError> {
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
            Err(e) if opts.require_rt => Err(DaemonError::Runtime(format!(
                "--require-rt: rt.housekeeping_cpus: {e}"
            ))),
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
