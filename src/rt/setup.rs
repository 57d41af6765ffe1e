//! Real-time set-up of the calling thread (`mlockall`, prefaulting,
//! `SCHED_FIFO`, CPU affinity): the protocol crate's
//! [`flexlink_protocol::rt::setup`], which the driver kit uses too, so the
//! controller and every driver run one implementation. This module adds
//! only the mapping from the controller's `[rt]` config.

pub use flexlink_protocol::rt::setup::*;

use crate::config::RtConfig;

/// The set-up `[rt]` asks for (`cpu < 0` means no pinning); with `require`
/// a refused step is an error instead of a warning.
pub fn from_config(rt: &RtConfig, require: bool) -> RtSetup {
    RtSetup {
        lock_memory: rt.lock_memory,
        priority: rt.priority,
        cpu: usize::try_from(rt.cpu).ok(),
        require,
        ..RtSetup::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_config_maps_negative_cpu_to_none() {
        let rt = RtConfig {
            priority: 80,
            cpu: -1,
            lock_memory: true,
            cpu_dma_latency_us: 0,
            housekeeping_cpus: Vec::new(),
            preflight: crate::config::PreflightMode::Refuse,
            preflight_seconds: 1.0,
        };
        let s = from_config(&rt, false);
        assert_eq!((s.priority, s.cpu, s.lock_memory), (80, None, true));
        let rt = RtConfig {
            cpu: 1,
            ..rt.clone()
        };
        assert_eq!(from_config(&rt, true).cpu, Some(1));
    }
}
