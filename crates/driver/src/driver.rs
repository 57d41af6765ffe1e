//! [`Driver`]: the kit's loop over iceoryx2, opened the way
//! `docs/protocol.md` §10 says, with SIGINT/SIGTERM handled.

use core::fmt;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlink_protocol::ports::DriverPorts;
use flexlink_protocol::rt::setup::{RtReport, RtSetup, RtSetupError};
use flexlink_protocol::service::{IoError, IpcOptions};

use crate::hardware::Hardware;
use flexlink_protocol::Pacing;

use crate::run::{RunError, RunSignals, RunSummary, Timing, TimingError, run};

/// Where the driver serves and how it is paced.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// The service prefix (the controller's `ipc.prefix`) and the iceoryx2
    /// domain (`--iceoryx-config`; by default the user's private one, the
    /// same that `flexlinkd` uses by default).
    pub ipc: IpcOptions,
    /// Pacing, period and watchdog timeout.
    pub timing: Timing,
    /// The real-time set-up of the loop thread ([`RtSetup`]: `SCHED_FIFO`
    /// priority, CPU, `mlockall`, whether a refusal is an error), applied
    /// by [`Driver::run`] on the thread that calls it, just before the
    /// loop. The same code as `flexlinkd`'s `[rt]` set-up. Default: none
    /// (a normal thread), see [`DriverConfig::with_rt`].
    pub rt: RtSetup,
}

impl DriverConfig {
    /// A driver on `prefix`, paced by `pacing` at `rate_hz` (the
    /// controller's `control.rate_hz`) with a watchdog of
    /// `watchdog_timeout_s` [s] (< 10 ms).
    pub fn new(
        prefix: &str,
        pacing: Pacing,
        rate_hz: f64,
        watchdog_timeout_s: f64,
    ) -> Result<Self, DriverError> {
        Ok(Self {
            ipc: IpcOptions::new(prefix),
            timing: Timing::new(pacing, rate_hz, watchdog_timeout_s)?,
            rt: RtSetup::default(),
        })
    }

    /// The same with a real-time set-up for the loop thread: `SCHED_FIFO`
    /// at `rt.priority` (1..=99; 0 leaves the scheduler alone), pinned to
    /// `rt.cpu`, memory locked and prefaulted with `rt.lock_memory`. In real
    /// time at 1 kHz and above a driver on a normal thread misses periods
    /// on a loaded machine, so a lab driver wants e.g. priority 79 (one
    /// below `flexlinkd`'s default 80) and `lock_memory`. Without the
    /// privileges (`CAP_SYS_NICE`, `RLIMIT_MEMLOCK`) each refused step is
    /// one warning and the driver runs without it, unless `rt.require`.
    pub fn with_rt(mut self, rt: RtSetup) -> Self {
        self.rt = rt;
        self
    }

    /// The same with an explicit iceoryx2 config file (as the deployed
    /// units use); `None` keeps the default domain.
    pub fn with_iceoryx_config(mut self, path: Option<PathBuf>) -> Self {
        self.ipc.iceoryx_config = path;
        self
    }
}

/// Why a driver could not start.
#[derive(Debug)]
pub enum DriverError {
    /// The rate or the watchdog timeout is outside the protocol's bounds.
    Timing(TimingError),
    /// The services could not be opened, or another driver already runs on
    /// the prefix ([`IoError::AlreadyRunning`]).
    Io(IoError),
    /// The SIGINT/SIGTERM handler could not be installed.
    Signals(ctrlc::Error),
    /// The real-time set-up asked for is invalid (a priority outside
    /// `SCHED_FIFO`'s range, a CPU beyond `cpu_set_t`), or a step was
    /// refused and [`RtSetup::require`] is set.
    RealTime(RtSetupError),
}

impl fmt::Display for DriverError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Timing(e) => write!(f, "{e}"),
            Self::Io(e) => write!(f, "{e}"),
            Self::Signals(e) => write!(f, "cannot install the SIGINT/SIGTERM handler: {e}"),
            Self::RealTime(e) => write!(f, "real-time set-up: {e}"),
        }
    }
}

impl std::error::Error for DriverError {}

impl From<TimingError> for DriverError {
    fn from(e: TimingError) -> Self {
        Self::Timing(e)
    }
}

impl From<RtSetupError> for DriverError {
    fn from(e: RtSetupError) -> Self {
        Self::RealTime(e)
    }
}

impl From<IoError> for DriverError {
    fn from(e: IoError) -> Self {
        Self::Io(e)
    }
}

/// A driver ready to run: its ports are open, it is the one measurement
/// publisher on its prefix, and SIGINT/SIGTERM stop it cleanly.
pub struct Driver {
    ports: DriverPorts,
    timing: Timing,
    rt: RtSetup,
    signals: Arc<RunSignals>,
}

impl Driver {
    /// Cleans up dead iceoryx2 nodes, opens `<p>/command` and
    /// `<p>/measurement` with the contract's QoS as node `node_name`,
    /// becomes the one measurement publisher (refusing with
    /// [`IoError::AlreadyRunning`] if another live driver holds it) and
    /// installs the process's SIGINT/SIGTERM handler.
    pub fn open(config: DriverConfig, node_name: &str) -> Result<Self, DriverError> {
        let signals = RunSignals::install().map_err(DriverError::Signals)?;
        Self::open_with_signals(config, node_name, signals)
    }

    /// The same with signals the caller manages (its own handler, or a
    /// test that raises `stop` itself).
    pub fn open_with_signals(
        config: DriverConfig,
        node_name: &str,
        signals: Arc<RunSignals>,
    ) -> Result<Self, DriverError> {
        // A set-up that can never apply is refused before any service opens.
        config.rt.validate()?;
        let ports = DriverPorts::open_named(&config.ipc, node_name)?;
        Ok(Self {
            ports,
            timing: config.timing,
            rt: config.rt,
            signals,
        })
    }

    /// The signals the loop watches (`stop`, and `alive` for a supervisor).
    pub fn signals(&self) -> &Arc<RunSignals> {
        &self.signals
    }

    /// The pacing.
    pub fn pacing(&self) -> Pacing {
        self.timing.pacing()
    }

    /// The real-time set-up ([`DriverConfig::rt`]) on the calling thread:
    /// each refused step is logged as one warning (`tracing::warn!`, saying
    /// what is missing) and the driver goes on without it, unless
    /// [`RtSetup::require`], which makes the refusal an error. [`Self::run`]
    /// calls it; calling it before `run` as well (to see the report) applies
    /// the same steps twice, which changes nothing but the log.
    pub fn apply_rt(&self) -> Result<RtReport, RtSetupError> {
        let report = self.rt.apply()?;
        for failure in report.failures() {
            tracing::warn!(
                "real-time set-up: {failure}; the driver may miss periods on a loaded machine \
                 (grant CAP_SYS_NICE and a large enough RLIMIT_MEMLOCK, see deploy/README.md)"
            );
        }
        Ok(report)
    }

    /// Applies the real-time set-up on the calling thread ([`Self::apply_rt`];
    /// threads spawned from it afterwards inherit its scheduling, so spawn
    /// helpers first), then runs `hw` until it flags `FINISHED` or a signal
    /// stops it (outputs safe, one last sample published), then gives the
    /// controller up to 200 ms to take that sample before the ports close.
    pub fn run<H: Hardware>(
        &mut self,
        hw: &mut H,
    ) -> Result<RunSummary, RunError<H::Error, IoError>> {
        self.apply_rt().map_err(RunError::RealTime)?;
        let summary = run(hw, &mut self.ports, &self.timing, &self.signals)?;
        self.linger(Duration::from_millis(200));
        Ok(summary)
    }

    /// Waits up to `wait` for the controller to answer the last sample (its
    /// command proves it took it), so that the sample is not lost when the
    /// publisher goes away.
    fn linger(&mut self, wait: Duration) {
        let start = Instant::now();
        while start.elapsed() < wait && self.ports.controller_connected() {
            if let Ok(Some(_)) = self.ports.read_command() {
                return;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}
