//! `[scenario]`: the reference run (DESIGN.md §3).

use serde::{Deserialize, Serialize};

use super::*;

/// The reference scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Run length [s].
    pub duration: f64,
    /// Surface position as a tip displacement y [m]; contact once y exceeds it.
    pub surface_y: f64,
    /// Final tip speed of the approach ramp [m/s].
    pub tip_speed: f64,
    /// Time constant of the tip-speed ramp [s].
    pub ramp_time_constant: f64,
}

/// The rules of the scenario, then its physical ranges.
pub(super) fn validate_scenario(cfg: &Config, v: &mut Validator) {
    let s = &cfg.scenario;
    v.positive("scenario.duration", s.duration);
    v.positive("scenario.surface_y", s.surface_y);
    v.positive("scenario.tip_speed", s.tip_speed);
    v.positive("scenario.ramp_time_constant", s.ramp_time_constant);
    let sc = &cfg.scenario;
    v.bounded(
        "scenario.duration",
        sc.duration,
        0.0,
        MAX_DURATION,
        "s",
        "a run",
    );
    v.bounded(
        "scenario.surface_y",
        sc.surface_y,
        0.0,
        MAX_BEAM_LENGTH,
        "m",
        "a tip displacement",
    );
    v.bounded(
        "scenario.tip_speed",
        sc.tip_speed,
        0.0,
        MAX_TIP_SPEED,
        "m/s",
        "a lab arm's tip",
    );
    v.bounded(
        "scenario.ramp_time_constant",
        sc.ramp_time_constant,
        0.0,
        MAX_DURATION,
        "s",
        "a run",
    );
}
