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
use crate::config::{Config, Loaded};
use crate::controller::{Controller, ControllerParams};
use crate::io::ipc::{ControlCall, ControlServer, IpcOptions, IpcPlantIo, StatusPublisher};
use crate::model::StructuralModel;
use crate::protocol::ControllerStatus;
use crate::rt::alloc;
use crate::rt::clock::now_ns;
use crate::rt::events::{EventLogger, event_queue};
use crate::rt::{RtSetup, RtSetupError, RtStats};
use crate::runtime::{
    self, LoopOptions, LoopPorts, LoopReport, LoopShared, OperatorReply, OperatorRequest, Pacing,
};
use crate::stability::force_margin::{ForceLoopParams, check_kpf, kpf_limits};
use crate::telemetry::{Recorder, RecordingInfo};

/// What `flexlinkd` was asked to do (its command line).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DaemonOptions {
    /// Configuration file (`None`: the embedded default config).
    pub config: Option<PathBuf>,
    /// Service-name prefix (overrides `ipc.prefix`).
    pub prefix: Option<String>,
    /// An explicit iceoryx2 config file (iceoryx2 reads no env variable).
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
}

impl DaemonError {
    /// The process exit code: 2 for [`Self::Input`], 1 for
    /// [`Self::Runtime`].
    pub const fn exit_code(&self) -> u8 {
        match self {
            Self::Input(_) => 2,
            Self::Runtime(_) => 1,
        }
    }

    /// What went wrong (names the key, the value and the rule where it can).
    pub fn message(&self) -> &str {
        match self {
            Self::Input(m) | Self::Runtime(m) => m,
        }
    }
}

impl core::fmt::Display for DaemonError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.message())
    }
}

impl std::error::Error for DaemonError {}

/// What a run did, for the exit summary.
#[derive(Debug, Clone)]
pub struct DaemonReport {
    /// The loop's report (cycles, final mode and faults, I/O errors…).
    pub report: LoopReport,
    /// The RT thread's timing statistics ([`RtStats::summary`] is what
    /// `flexlinkd` prints at exit).
    pub stats: RtStats,
}

/// Loads the configuration named in `opts` (or the embedded default),
/// applies the `--prefix` and `--rate` overrides and validates the result.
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
    Ok(loaded)
}

/// Runs the daemon on `loaded` (see the module docs) until `shared.stop`,
/// the configured duration or an operator stop, and returns what the loop
/// did. Logs as it goes (start-up, mode changes, faults, the exit summary).
pub fn run(
    opts: &DaemonOptions,
    loaded: Loaded,
    shared: Arc<LoopShared>,
) -> Result<DaemonReport, DaemonError> {
    if let Some(d) = opts.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(DaemonError::Input(format!("--duration = {d}: must be > 0")));
    }
    let cfg = &loaded.config;
    let structural = cfg.control.piezo.enabled && !opts.no_structural;
    // The force-loop margin on the linearised contact model: refuse an
    // unstable K_pf before anything moves.
    let model = StructuralModel::design(cfg)
        .map_err(|e| DaemonError::Input(format!("structural model: {e}")))?;
    let rotating = model.rotating();
    let margin = ForceLoopParams::from_config(cfg, &loaded.gains, model.alpha, structural);
    let m = check_kpf(&rotating, &margin, cfg.control.force.kpf)
        .map_err(|e| DaemonError::Input(e.to_string()))?;
    let ld = m.least_damped;
    tracing::info!(
        "force loop stable at K_pf = {} (least damped pole {:.2} ± {:.2}i rad/s)",
        cfg.control.force.kpf,
        ld.re,
        ld.im
    );
    let limits = kpf_limits(
        &rotating,
        &margin,
        cfg.control.force.contact_threshold,
        cfg.supervisor.force_limit,
        16,
    )
    .map_err(|e| DaemonError::Input(format!("K_pf limit table: {e}")))?;
    let params = ControllerParams::from_config(cfg, &loaded.gains, structural)
        .and_then(|p| p.with_kpf_limits(limits))
        .map_err(|e| DaemonError::Input(e.to_string()))?;
    let mut controller = Controller::new(params);

    let period_ns = (1e9 / cfg.control.rate_hz).round() as u64;
    let loop_opts = LoopOptions {
        pacing: if opts.lockstep {
            // A lockstep plant sets the pace; only a plant silent for
            // seconds (dead, or starved on a loaded machine) is stale.
            Pacing::Lockstep {
                period_ns,
                timeout_ns: crate::protocol::LOCKSTEP_TIMEOUT_NS,
            }
        } else {
            Pacing::Periodic { period_ns }
        },
        duration_s: opts.duration,
        status_every: (cfg.control.rate_hz / 10.0).max(1.0) as u64,
        warmup_cycles: 100,
        max_cycles: None,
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
            let capacity = if opts.lockstep {
                cycles.min(1 << 20)
            } else {
                1 << 16
            };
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
                    ("alpha".to_string(), format!("{:e}", model.alpha)),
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
    let setup = RtSetup::from_config(&cfg.rt, opts.require_rt);
    if opts.strict_rt {
        alloc::set_strict(true);
    }

    // The RT thread. It reports start-up (I/O open, RT set-up) over a
    // channel, then runs the loop.
    let (start_tx, start_rx) = std::sync::mpsc::channel::<Result<Vec<String>, DaemonError>>();
    let rt_shared = shared.clone();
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
            let warnings = match setup.apply() {
                Ok(report) => report.failures().map(|f| f.to_string()).collect(),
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
            let _ = start_tx.send(Ok(warnings));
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

    match start_rx.recv() {
        Ok(Ok(warnings)) => {
            for w in warnings {
                tracing::warn!("RT set-up: {w}");
            }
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
    }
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
        while let Ok(s) = status_rx.pop() {
            let mode_changed = newest.is_none_or(|n| n.mode != s.mode || n.faults != s.faults);
            newest = Some(s);
            if mode_changed {
                let _ = status_pub.publish(&s);
                last_status_pub = Instant::now();
            }
        }
        if let Some(s) = newest
            && last_status_pub.elapsed() >= Duration::from_millis(100)
        {
            let _ = status_pub.publish(&s);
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
    while let Ok(s) = status_rx.pop() {
        newest = Some(s);
    }
    if let Some(s) = newest {
        let _ = status_pub.publish(&s);
    }
    logger.stop();
    if let Some(r) = recorder.as_mut() {
        match r.finish() {
            Ok(sum) => tracing::info!(
                "recording complete: {} ({} cycles, {} dropped)",
                sum.path.display(),
                sum.cycles_written,
                sum.dropped
            ),
            Err(e) => tracing::error!("recording incomplete: {e}"),
        }
    }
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
    Ok(DaemonReport { report, stats })
}
