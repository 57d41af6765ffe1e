//! The one conversion from the configuration into the supervisor's
//! parameters.
//!
//! The supervisor and its monitors ([`super::tare`], [`super::contact`],
//! [`super::health`], [`super::readback`]) define the parameters they use,
//! in the units they use them (durations as whole control periods); this
//! module is the only place in the supervisor that reads the
//! configuration, and it reads each key once: `control.force.contact_threshold`
//! is the tare's `floor`, which the detector and the negative-force rule
//! read from there, and `control.force.desired` is the start-up f_d, which
//! the supervisor then holds for the settle band, the tare's largest
//! threshold and the force law. The capacity of the readback ring is the
//! config's bound on the window ([`MAX_READBACK_WINDOW`]), so the rule and
//! the ring cannot drift apart.

use flexlink_model::config::Config;
pub use flexlink_model::config::MAX_READBACK_WINDOW;

use super::{
    DetectorParams, HealthParams, ReadbackParams, SETTLE_DWELL_S, SupervisorParams, TareParams,
};

impl SupervisorParams {
    /// The parameters of a (validated) configuration.
    pub fn from_config(config: &Config) -> Self {
        let s = &config.supervisor;
        let f = &config.control.force;
        let rate = config.control.rate_hz;
        // A duration as whole control periods, at least one.
        let cycles = |t: f64| ((t * rate).round().clamp(1.0, f64::from(u32::MAX))) as u32;
        Self {
            channels: config.channels() as u32,
            stale_cycles: s.stale_cycles,
            max_consecutive_rejects: s.max_consecutive_rejects,
            force_limit: s.force_limit,
            torque_fault: s.torque_fault,
            voltage_fault: s.voltage_fault,
            theta_range: s.theta_range,
            theta_dot_range: s.theta_dot_range,
            vps_range: s.vps_range,
            tare: TareParams {
                samples: cycles(f.tare_seconds),
                max_offset: f.max_tare_offset,
                floor: f.contact_threshold,
                sigmas: f.contact_sigmas,
                debounce: f.contact_debounce,
            },
            detector: DetectorParams {
                debounce: f.contact_debounce,
                loss_samples: cycles(f.contact_loss_seconds),
            },
            health: HealthParams {
                window_cycles: cycles(s.health.window),
                windows: s.health.windows,
                saturation_windows: s.health.saturation_windows,
                saturation_share: s.health.saturation_share,
                band_share: s.health.band_share,
                voltage_rms: s.health.voltage_rms,
            },
            readback: ReadbackParams {
                torque_tolerance: s.readback.torque_tolerance,
                voltage_tolerance: s.readback.voltage_tolerance,
                window: ((s.readback.window * rate).round() as u32)
                    .clamp(1, MAX_READBACK_WINDOW as u32),
                cycles: s.readback.cycles,
            },

            settle_band: f.settle_band,
            desired_force: f.desired,
            settle_dwell: SETTLE_DWELL_S,
            autostart: s.autostart,
            autostart_identify: false,
            identify_total: flexlink_model::identify::total_cycles(
                &config.identify,
                rate,
                config.channels(),
            )
            .unwrap_or(0),
            identify_guard: config.identify.force_guard,
        }
    }
}

/// The parameters of the embedded default configuration, for the
/// supervisor's own tests.
#[cfg(test)]
pub(super) fn embedded_default() -> SupervisorParams {
    SupervisorParams::from_config(&Config::embedded_default().expect("the default is valid"))
}
