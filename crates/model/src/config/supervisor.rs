//! `[supervisor]`: the interlocks' limits, the health monitor and the output
//! readback.

use serde::{Deserialize, Serialize};

use super::validator::{N, NM, V};
use super::*;

/// Supervisor interlocks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Cycles without a fresh measurement before Fault [-], ≥ 1 and at
    /// most [`MAX_STALE_WINDOW`] (0.1 s) of cycles at `control.rate_hz`
    /// (1000 at 10 kHz).
    pub stale_cycles: u32,
    /// Measured force beyond which the controller faults [N].
    pub force_limit: f64,
    /// A torque request beyond this (before saturation) faults [N·m].
    pub torque_fault: f64,
    /// A voltage request beyond this (before saturation) faults [V].
    pub voltage_fault: f64,
    /// |θ| beyond this is an out-of-range measurement [rad].
    pub theta_range: f64,
    /// |θ̇| beyond this is an out-of-range measurement [rad/s].
    pub theta_dot_range: f64,
    /// |v_ps| beyond this is an out-of-range measurement [V].
    pub vps_range: f64,
    /// Rejected measurements in a row that turn into a Fault [-].
    pub max_consecutive_rejects: u32,
    /// Start the approach without an operator `start`.
    pub autostart: bool,
    /// The health monitor (limit cycles and sustained oscillation).
    #[serde(default)]
    pub health: HealthConfig,
    /// The output readback interlock (protocol v4).
    #[serde(default)]
    pub readback: ReadbackConfig,
}

/// The output readback interlock (`fault::READBACK`, protocol v4): a
/// driver that reports what its drive and amplifiers apply
/// (`READBACK_VALID`) must stay within the commands in effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReadbackConfig {
    /// How far the torque read back may lie outside the commands of the
    /// window [N·m].
    pub torque_tolerance: f64,
    /// How far a plate voltage read back may lie outside them [V].
    pub voltage_tolerance: f64,
    /// The window of commands the readback may lag through [s]: an
    /// amplifier's or a current loop's lag and an output delay keep the
    /// readback between the smallest and the largest command of the
    /// recent past. At least one control period, at most
    /// [`MAX_READBACK_WINDOW`] periods.
    pub window: f64,
    /// Samples in a row outside before the fault latches [-], 1..=1000.
    pub cycles: u32,
}

impl Default for ReadbackConfig {
    fn default() -> Self {
        Self {
            torque_tolerance: 0.5,
            voltage_tolerance: 10.0,
            window: 0.002,
            cycles: 5,
        }
    }
}

/// The supervisor's health monitor (`src/supervisor/health.rs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HealthConfig {
    /// The judging window [s].
    pub window: f64,
    /// Unhealthy windows in a row that raise an alarm [-].
    pub windows: u32,
    /// Saturated windows in a row that raise an alarm [-].
    #[serde(default = "default_saturation_windows")]
    pub saturation_windows: u32,
    /// Largest healthy share of cycles with a clamped output [-].
    pub saturation_share: f64,
    /// Largest healthy share of Regulate samples outside the settle band [-].
    pub band_share: f64,
    /// Largest healthy RMS of the commanded plate voltages in Regulate [V].
    pub voltage_rms: f64,
}

fn default_saturation_windows() -> u32 {
    5
}

impl Default for HealthConfig {
    fn default() -> Self {
        Self {
            window: 0.1,
            windows: 2,
            saturation_windows: default_saturation_windows(),
            saturation_share: 0.5,
            band_share: 0.5,
            voltage_rms: 50.0,
        }
    }
}

/// The rules of the health monitor and the readback (windows of at least
/// one period, the readback window within [`MAX_READBACK_WINDOW`]).
fn validate_windows(cfg: &Config, v: &mut Validator) {
    let c = &cfg.control;
    let hc = &cfg.supervisor.health;
    v.range("supervisor.health.window", hc.window, 0.0, 60.0);
    if hc.window * c.rate_hz < 1.0 {
        v.fail(
            "supervisor.health.window",
            hc.window,
            "must cover at least one control period",
        );
    }
    if !(1..=1000).contains(&hc.windows) {
        v.fail(
            "supervisor.health.windows",
            hc.windows,
            "must be in 1..=1000",
        );
    }
    if !(1..=1000).contains(&hc.saturation_windows) {
        v.fail(
            "supervisor.health.saturation_windows",
            hc.saturation_windows,
            "must be in 1..=1000",
        );
    }
    v.range(
        "supervisor.health.saturation_share",
        hc.saturation_share,
        0.0,
        1.0,
    );
    v.range("supervisor.health.band_share", hc.band_share, 0.0, 1.0);
    v.range("supervisor.health.voltage_rms", hc.voltage_rms, 1e-9, 1e6);
    let rb = &cfg.supervisor.readback;
    v.range(
        "supervisor.readback.torque_tolerance",
        rb.torque_tolerance,
        1e-9,
        1e4,
    );
    v.range(
        "supervisor.readback.voltage_tolerance",
        rb.voltage_tolerance,
        1e-9,
        1e6,
    );
    v.range("supervisor.readback.window", rb.window, 0.0, 10.0);
    let periods = rb.window * c.rate_hz;
    if rb.window.is_finite() && c.rate_hz.is_finite() && c.rate_hz > 0.0 {
        if periods < 1.0 - 1e-9 {
            v.fail(
                "supervisor.readback.window",
                rb.window,
                "must cover at least one control period",
            );
        } else if periods > MAX_READBACK_WINDOW as f64 + 1e-9 {
            v.fail(
                "supervisor.readback.window",
                rb.window,
                format!(
                    "must be <= {MAX_READBACK_WINDOW} control periods ({} s at control.rate_hz = {} Hz)",
                    Compact(MAX_READBACK_WINDOW as f64 / c.rate_hz),
                    Compact(c.rate_hz)
                ),
            );
        }
    }
    if !(1..=1000).contains(&rb.cycles) {
        v.fail(
            "supervisor.readback.cycles",
            rb.cycles,
            "must be in 1..=1000",
        );
    }
}

/// The rules of `[supervisor]`, then its physical ranges.
pub(super) fn validate_supervisor(cfg: &Config, v: &mut Validator) {
    validate_windows(cfg, v);
    let c = &cfg.control;
    let su = &cfg.supervisor;
    if su.stale_cycles == 0 {
        v.fail("supervisor.stale_cycles", su.stale_cycles, "must be >= 1");
    } else if c.rate_hz.is_finite()
        && c.rate_hz > 0.0
        && f64::from(su.stale_cycles) > MAX_STALE_WINDOW * c.rate_hz
    {
        v.fail(
            "supervisor.stale_cycles",
            su.stale_cycles,
            format!(
                "must be <= {} (a stale window of at most {} s at control.rate_hz = {} Hz)",
                (MAX_STALE_WINDOW * c.rate_hz).floor(),
                MAX_STALE_WINDOW,
                Compact(c.rate_hz)
            ),
        );
    }
    v.positive("supervisor.force_limit", su.force_limit);
    if su.force_limit <= c.force.desired {
        v.fail(
            "supervisor.force_limit",
            su.force_limit,
            "must be > control.force.desired",
        );
    }
    v.positive("supervisor.torque_fault", su.torque_fault);
    v.positive("supervisor.voltage_fault", su.voltage_fault);
    v.positive("supervisor.theta_range", su.theta_range);
    v.positive("supervisor.theta_dot_range", su.theta_dot_range);
    v.positive("supervisor.vps_range", su.vps_range);
    if su.max_consecutive_rejects == 0 {
        v.fail(
            "supervisor.max_consecutive_rejects",
            su.max_consecutive_rejects,
            "must be >= 1",
        );
    }
    let su = &cfg.supervisor;
    v.bounded(
        "supervisor.force_limit",
        su.force_limit,
        MIN_FORCE,
        MAX_FORCE,
        N,
        "the force sensor's range",
    );
    v.bounded(
        "supervisor.torque_fault",
        su.torque_fault,
        MIN_TORQUE,
        MAX_TORQUE,
        NM,
        "a torque request no lab joint motor exceeds",
    );
    v.bounded(
        "supervisor.voltage_fault",
        su.voltage_fault,
        MIN_VOLTAGE,
        MAX_VOLTAGE_REQUEST,
        V,
        "a request threshold before saturation, not a voltage any amplifier makes",
    );
    v.bounded(
        "supervisor.vps_range",
        su.vps_range,
        MIN_VOLTAGE,
        MAX_VOLTAGE,
        V,
        "a piezo voltage",
    );
    v.bounded(
        "supervisor.theta_range",
        su.theta_range,
        0.0,
        MAX_ANGLE,
        "rad",
        "a joint angle",
    );
    v.bounded(
        "supervisor.theta_dot_range",
        su.theta_dot_range,
        0.0,
        MAX_ANGULAR_RATE,
        "rad/s",
        "a joint rate",
    );
}
