//! `[rt]` and `[ipc]`: the real-time set-up of the controller thread and
//! the shared-memory services; each converts itself into what the RT layer
//! and the protocol take ([`RtConfig::setup`], `From<&IpcConfig>`).

use serde::{Deserialize, Serialize};

use super::*;

/// Real-time set-up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtConfig {
    /// SCHED_FIFO priority, 1..=99 [-].
    pub priority: i32,
    /// CPU to pin the RT thread to, below [`MAX_CPUS`] (1024); negative
    /// means no pinning [-].
    pub cpu: i32,
    /// Lock all memory (mlockall).
    pub lock_memory: bool,
    /// Hold `/dev/cpu_dma_latency` at this value while the daemon runs
    /// [µs]; 0 keeps every CPU out of deep C-states; negative: no hold.
    #[serde(default)]
    pub cpu_dma_latency_us: i32,
    /// CPUs for the daemon's non-RT threads (logger, recorder, status and
    /// operator); empty: wherever the process started [-].
    #[serde(default)]
    pub housekeeping_cpus: Vec<usize>,
    /// What a pre-flight wake-up latency over the stale window does.
    #[serde(default)]
    pub preflight: PreflightMode,
    /// How long the pre-flight check measures [s].
    #[serde(default = "default_preflight_seconds")]
    pub preflight_seconds: f64,
}

impl From<&IpcConfig> for flexlink_protocol::service::IpcOptions {
    /// The iceoryx2 options of `[ipc]` (its service-name prefix).
    fn from(c: &IpcConfig) -> Self {
        Self::new(c.prefix.clone())
    }
}

impl RtConfig {
    /// The RT set-up of the calling thread that `[rt]` asks for (`cpu < 0`
    /// means no pinning); with `require` a refused step is an error
    /// instead of a warning.
    pub fn setup(&self, require: bool) -> flexlink_protocol::rt::setup::RtSetup {
        flexlink_protocol::rt::setup::RtSetup {
            lock_memory: self.lock_memory,
            priority: self.priority,
            cpu: usize::try_from(self.cpu).ok(),
            require,
            ..Default::default()
        }
    }
}

/// `rt.preflight`: what flexlinkd does when its pre-flight wake-up latency
/// exceeds the stale window (`supervisor.stale_cycles` periods).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PreflightMode {
    /// Refuse to start (exit code 2).
    #[default]
    Refuse,
    /// Log a warning and start anyway.
    Warn,
    /// Do not measure.
    Off,
}

/// The default `rt.preflight_seconds` [s].
pub const DEFAULT_PREFLIGHT_SECONDS: f64 = 1.0;
/// The longest `rt.preflight_seconds` accepted [s] (the unit's start-up
/// timeout is 30 s).
pub const MAX_PREFLIGHT_SECONDS: f64 = 10.0;

fn default_preflight_seconds() -> f64 {
    DEFAULT_PREFLIGHT_SECONDS
}

/// IPC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// Service-name prefix.
    pub prefix: String,
}

/// The rules of `[rt]` and `[ipc]`.
pub(super) fn validate_rt(cfg: &Config, v: &mut Validator) {
    if !(1..=99).contains(&cfg.rt.priority) {
        v.fail("rt.priority", cfg.rt.priority, "must be in 1..=99");
    }
    if cfg.rt.cpu >= MAX_CPUS as i32 {
        v.fail(
            "rt.cpu",
            cfg.rt.cpu,
            format!("must be < {MAX_CPUS} (a CPU index), or negative for no pinning"),
        );
    }
    if let Err(e) = ServiceNames::new(&cfg.ipc.prefix) {
        v.fail("ipc.prefix", &cfg.ipc.prefix, e.to_string());
    }
    validate_rt_threads(&cfg.rt, v);
}

/// The rules of the RT keys that place threads and measure latency.
fn validate_rt_threads(rt: &RtConfig, v: &mut Validator) {
    let limit = MAX_CPUS;
    if let Some(&c) = rt.housekeeping_cpus.iter().find(|&&c| c >= limit) {
        v.fail(
            "rt.housekeeping_cpus",
            &rt.housekeeping_cpus,
            format!("CPU {c}: every CPU must be < {limit}"),
        );
    } else if rt.cpu >= 0 && rt.housekeeping_cpus.contains(&(rt.cpu as usize)) {
        v.fail(
            "rt.housekeeping_cpus",
            &rt.housekeeping_cpus,
            format!(
                "must not contain rt.cpu = {}: the non-RT threads would share the RT core",
                rt.cpu
            ),
        );
    }
    if !(rt.preflight_seconds.is_finite()
        && (0.01..=MAX_PREFLIGHT_SECONDS).contains(&rt.preflight_seconds))
    {
        v.fail(
            "rt.preflight_seconds",
            rt.preflight_seconds,
            format!("must be in 0.01..={MAX_PREFLIGHT_SECONDS} s"),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rt_setup_maps_negative_cpu_to_none() {
        let rt = RtConfig {
            priority: 80,
            cpu: -1,
            lock_memory: true,
            cpu_dma_latency_us: 0,
            housekeeping_cpus: Vec::new(),
            preflight: PreflightMode::Refuse,
            preflight_seconds: 1.0,
        };
        let s = rt.setup(false);
        assert_eq!((s.priority, s.cpu, s.lock_memory), (80, None, true));
        let rt = RtConfig {
            cpu: 1,
            ..rt.clone()
        };
        assert_eq!(rt.setup(true).cpu, Some(1));
    }
}
