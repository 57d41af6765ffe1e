//! `[plant]`: the simulator, its devices and its sensors' imperfections.

use serde::{Deserialize, Serialize};

use super::validator::{N, NM, SENSOR, V};
use super::*;

/// The plant simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// Number of plant modes (more than the design's) [-].
    pub modes: usize,
    /// RK4 sub-steps per control period [-].
    pub substeps: u32,
    /// Amplifier output limit ±[V].
    pub amplifier_limit: f64,
    /// Amplifier first-order bandwidth [Hz].
    pub amplifier_bandwidth_hz: f64,
    /// Motor-drive torque limit ±[N·m].
    pub torque_limit: f64,
    /// Zero the actuators when no command came for this long [s]: > 0 and
    /// < [`MAX_WATCHDOG_TIMEOUT`] (10 ms, the protocol's bound); a real-time
    /// plant also needs at least one control period.
    pub watchdog_timeout: f64,
    /// Use the exact sensor matrix instead of Eq. 7.
    pub exact_sensor: bool,
    /// Extra delay before a command reaches the actuators [s], in
    /// [0, 1/control.rate_hz]: converter and amplifier latency. The command
    /// published for a period acts only after this long; before, the
    /// previous one still acts.
    #[serde(default)]
    pub output_delay: f64,
    /// Bandwidth of the motor drive's current loop [Hz]: the applied
    /// torque follows the (clamped) request as a first-order lag; 0 applies
    /// it at once (an ideal drive).
    #[serde(default)]
    pub torque_bandwidth_hz: f64,
    /// Sensor imperfections (off by default).
    pub sensors: SensorNoiseConfig,
}

/// Sensor noise, bias and quantisation; all zero is ideal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorNoiseConfig {
    /// Seed of the noise generator [-].
    pub seed: u64,
    /// Force noise standard deviation [N].
    pub force_noise: f64,
    /// Force bias [N].
    pub force_bias: f64,
    /// Sensor-voltage noise standard deviation [V].
    pub vps_noise: f64,
    /// Encoder resolution [rad/count]; 0 is exact.
    pub encoder_resolution: f64,
    /// Bandwidth of the force cell (first-order low-pass on the true
    /// force, ahead of bias, drift, noise and ADC) [Hz]; 0 is ideal
    /// (unlimited).
    #[serde(default)]
    pub force_bandwidth_hz: f64,
    /// ADC step of the force reading [N/count]; 0 is exact.
    #[serde(default)]
    pub force_resolution: f64,
    /// ADC step of each sensor-voltage reading [V/count]; 0 is exact.
    #[serde(default)]
    pub vps_resolution: f64,
    /// Slow drift of the force reading's offset [N/s], + in compression:
    /// the bias at plant time t is `force_bias + force_drift·t`.
    #[serde(default)]
    pub force_drift: f64,
}

/// The rules of the plant and its sensors.
fn validate_plant_rules(cfg: &Config, v: &mut Validator) {
    let c = &cfg.control;
    let pl = &cfg.plant;
    if pl.modes == 0 || pl.modes > MAX_MODES {
        v.fail(
            "plant.modes",
            pl.modes,
            format!("must be in 1..={MAX_MODES}"),
        );
    }
    if pl.substeps == 0 || pl.substeps > 1000 {
        v.fail("plant.substeps", pl.substeps, "must be in 1..=1000");
    }
    v.positive("plant.amplifier_limit", pl.amplifier_limit);
    v.positive("plant.amplifier_bandwidth_hz", pl.amplifier_bandwidth_hz);
    v.positive("plant.torque_limit", pl.torque_limit);
    if !(pl.watchdog_timeout > 0.0 && pl.watchdog_timeout < MAX_WATCHDOG_TIMEOUT) {
        v.fail(
            "plant.watchdog_timeout",
            pl.watchdog_timeout,
            format!(
                "must be > 0 and < {MAX_WATCHDOG_TIMEOUT} s (the protocol promises the plant \
                 zeroes its outputs within 10 ms of the last command)"
            ),
        );
    }
    let t = 1.0 / c.rate_hz;
    if !(pl.output_delay.is_finite()
        && pl.output_delay >= 0.0
        && pl.output_delay <= t * (1.0 + 1e-9))
    {
        v.fail(
            "plant.output_delay",
            pl.output_delay,
            format!("must be in [0, one control period = {t:e} s]"),
        );
    }
    let n = &pl.sensors;
    v.non_negative("plant.sensors.force_noise", n.force_noise);
    v.finite("plant.sensors.force_bias", n.force_bias);
    v.non_negative("plant.sensors.vps_noise", n.vps_noise);
    v.non_negative("plant.sensors.encoder_resolution", n.encoder_resolution);
    v.range(
        "plant.sensors.force_bandwidth_hz",
        n.force_bandwidth_hz,
        0.0,
        1e7,
    );
    v.range(
        "plant.sensors.force_resolution",
        n.force_resolution,
        0.0,
        1e4,
    );
    v.range("plant.sensors.vps_resolution", n.vps_resolution, 0.0, 1e4);
    v.range("plant.sensors.force_drift", n.force_drift, -1e4, 1e4);
    v.range(
        "plant.torque_bandwidth_hz",
        pl.torque_bandwidth_hz,
        0.0,
        1e7,
    );
}

/// The rules of `[plant]`, then its physical ranges.
pub(super) fn validate_plant(cfg: &Config, v: &mut Validator) {
    validate_plant_rules(cfg, v);
    let pl = &cfg.plant;
    v.bounded(
        "plant.torque_limit",
        pl.torque_limit,
        MIN_TORQUE,
        MAX_TORQUE,
        NM,
        "a lab joint motor",
    );
    v.bounded(
        "plant.amplifier_limit",
        pl.amplifier_limit,
        MIN_VOLTAGE,
        MAX_VOLTAGE,
        V,
        "a piezo amplifier's range",
    );
    v.bounded(
        "plant.amplifier_bandwidth_hz",
        pl.amplifier_bandwidth_hz,
        1.0,
        MAX_AMPLIFIER_BANDWIDTH_HZ,
        "Hz",
        "a piezo amplifier",
    );
    let n = &pl.sensors;
    v.bounded(
        "plant.sensors.force_noise",
        n.force_noise,
        0.0,
        MAX_FORCE,
        N,
        SENSOR,
    );
    v.bounded(
        "plant.sensors.force_bias",
        n.force_bias,
        -MAX_FORCE,
        MAX_FORCE,
        N,
        SENSOR,
    );
    v.bounded(
        "plant.sensors.vps_noise",
        n.vps_noise,
        0.0,
        MAX_VOLTAGE,
        V,
        "a piezo voltage",
    );
    // 0 is an exact encoder; a resolution below 10⁻¹² rad/count (far finer
    // than any encoder) overflows θ/resolution to infinity in the plant.
    if n.encoder_resolution != 0.0 {
        v.bounded(
            "plant.sensors.encoder_resolution",
            n.encoder_resolution,
            MIN_ENCODER_RESOLUTION,
            1.0,
            "rad/count",
            "0, or an encoder's resolution",
        );
    }
}
