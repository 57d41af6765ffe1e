//! `[identify]` and `[identified]`: the identification experiment and what
//! a fit wrote back into the config.

use serde::{Deserialize, Serialize};

use super::*;

/// The `[identified]` section `flexlink identify` writes: where the fitted
/// values came from and how good the fit was. Every number is bounded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifiedConfig {
    /// The recording the fit read [path].
    pub recording: String,
    /// The config the fit started from [path].
    pub config: String,
    /// "good" (passed the quality gate) or "poor" (written on request).
    pub verdict: String,
    /// Measured periods averaged [-], in [1, 1e6].
    pub periods: u64,
    /// Excited lines fitted [-], in [1, 1e7].
    pub lines: u64,
    /// χ²/dof of the weighted residuals [-], in [0, 1e12].
    pub chi2_reduced: f64,
    /// Wall time of the fit [s], in [0, 1e6].
    pub fit_seconds: f64,
    /// Fit quality per output channel.
    pub channel: Vec<IdentifiedChannel>,
    /// Each fitted parameter.
    pub parameter: Vec<IdentifiedParameter>,
}

/// One output channel of `[identified]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifiedChannel {
    /// "theta", "v_ps[0]", …
    pub name: String,
    /// ‖Ȳ − Ŷ‖/‖Ȳ‖ over the lines [-], in [0, 1e6].
    pub residual: f64,
    /// Variance accounted for, 1 − residual² [-], in [-1e12, 1].
    pub vaf: f64,
    /// Mean coherence over the lines [-], in [0, 1].
    pub coherence: f64,
    /// Coherence weighted by the output's power [-], in [0, 1].
    pub coherent_power: f64,
}

/// One fitted parameter of `[identified]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifiedParameter {
    /// The config key it was written to, e.g. `beam.flexural_rigidity`.
    pub key: String,
    /// The starting value (the original config's), |x| <= 1e12.
    pub initial: f64,
    /// The fitted value, |x| <= 1e12.
    pub value: f64,
    /// Its standard error (same unit), in [0, 1e12].
    pub std_error: f64,
}

/// The largest magnitude of a number in `[identified]`.
pub const MAX_IDENTIFIED_VALUE: f64 = 1e12;

fn validate_identified(v: &mut Validator, id: &IdentifiedConfig) {
    let big = MAX_IDENTIFIED_VALUE;
    if !matches!(id.verdict.as_str(), "good" | "poor") {
        v.fail(
            "identified.verdict",
            &id.verdict,
            "must be \"good\" or \"poor\"",
        );
    }
    if !(1..=1_000_000).contains(&id.periods) {
        v.fail("identified.periods", id.periods, "must be in [1, 1e6]");
    }
    if !(1..=10_000_000).contains(&id.lines) {
        v.fail("identified.lines", id.lines, "must be in [1, 1e7]");
    }
    v.range("identified.chi2_reduced", id.chi2_reduced, 0.0, big);
    v.range("identified.fit_seconds", id.fit_seconds, 0.0, 1e6);
    for (i, c) in id.channel.iter().enumerate() {
        let k = |f: &str| format!("identified.channel[{i}].{f}");
        v.range(&k("residual"), c.residual, 0.0, 1e6);
        v.range(&k("vaf"), c.vaf, -big, 1.0);
        v.range(&k("coherence"), c.coherence, 0.0, 1.0);
        v.range(&k("coherent_power"), c.coherent_power, 0.0, 1.0);
    }
    for (i, p) in id.parameter.iter().enumerate() {
        let k = |f: &str| format!("identified.parameter[{i}].{f}");
        v.range(&k("initial"), p.initial, -big, big);
        v.range(&k("value"), p.value, -big, big);
        v.range(&k("std_error"), p.std_error, 0.0, big);
    }
}

/// The identification experiment: a zippered random-phase multisine on the
/// joint torque and every plate voltage, with the hub held by the joint PD
/// (`flexlink_model::identify`). Missing keys take the defaults of
/// `config/default.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentifyConfig {
    /// The hub is held, without excitation, this long before the signal
    /// starts [s], in [0, 600].
    pub hold_seconds: f64,
    /// The multisine's period P [s], a whole number of control periods, in
    /// [0.01, 100]; its lines are at k/P.
    pub period_seconds: f64,
    /// Periods over which the amplitude ramps in (raised cosine) [-], at
    /// most 100.
    pub ramp_periods: u32,
    /// Periods after the ramp that the fit discards (the transient) [-], at
    /// most 10 000.
    pub transient_periods: u32,
    /// Periods that the fit averages [-], in 1..=10 000.
    pub periods: u32,
    /// Lowest excited frequency [Hz], in [1e-3, 1e5].
    pub f_min_hz: f64,
    /// Highest excited frequency [Hz], above `f_min_hz`, at most 1e5; the
    /// plan cuts it to 0.4·`control.rate_hz`.
    pub f_max_hz: f64,
    /// Peak of the torque excitation, added to the hold law's torque
    /// [N·m], in [0, `control.limits.torque`].
    pub torque_amplitude: f64,
    /// Peak of each plate's voltage excitation [V], in [0,
    /// `control.limits.voltage`].
    pub voltage_amplitude: f64,
    /// A tared contact force of magnitude above this aborts the experiment
    /// into a latched fault [N], in [1e-6, `supervisor.force_limit`].
    pub force_guard: f64,
    /// Seed of the lines' random phases [-].
    pub seed: u64,
}

impl Default for IdentifyConfig {
    fn default() -> Self {
        Self {
            hold_seconds: 1.0,
            period_seconds: 1.0,
            ramp_periods: 2,
            transient_periods: 10,
            periods: 40,
            f_min_hz: 1.0,
            f_max_hz: 500.0,
            torque_amplitude: 2.0,
            voltage_amplitude: 100.0,
            force_guard: 1.0,
            seed: 1,
        }
    }
}

/// The rules of `[identified]`, if present.
pub(super) fn validate_identified_section(cfg: &Config, v: &mut Validator) {
    if let Some(id) = &cfg.identified {
        validate_identified(v, id);
    }
}

/// The rules of `[identify]`: the plan's own (`identify::check`, which
/// needs the rate and the channels) and the bounds set by other sections
/// (the output limits and the force limit).
pub(super) fn validate_identify(cfg: &Config, v: &mut Validator) {
    let id = &cfg.identify;
    // The plan's rules need a valid rate; a bad rate is reported already.
    if cfg.control.rate_hz.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&cfg.control.rate_hz)
    {
        for e in crate::identify::check(id, cfg.control.rate_hz, cfg.channels()) {
            v.0.push(e.into());
        }
    }
    let l = &cfg.control.limits;
    if id.torque_amplitude.is_finite() && l.torque.is_finite() && id.torque_amplitude > l.torque {
        v.fail(
            "identify.torque_amplitude",
            id.torque_amplitude,
            format!("must be <= control.limits.torque ({})", Compact(l.torque)),
        );
    }
    if id.voltage_amplitude.is_finite() && l.voltage.is_finite() && id.voltage_amplitude > l.voltage
    {
        v.fail(
            "identify.voltage_amplitude",
            id.voltage_amplitude,
            format!("must be <= control.limits.voltage ({})", Compact(l.voltage)),
        );
    }
    let tare = cfg.control.force.tare_seconds;
    if id.hold_seconds.is_finite() && tare.is_finite() && id.hold_seconds < tare {
        v.fail(
            "identify.hold_seconds",
            id.hold_seconds,
            format!(
                "must be >= control.force.tare_seconds ({}): the force guard's tare runs in the hold, \
                 before the excitation moves the tip",
                Compact(tare)
            ),
        );
    }
    let fl = cfg.supervisor.force_limit;
    if id.force_guard.is_finite() && fl.is_finite() && id.force_guard > fl {
        v.fail(
            "identify.force_guard",
            id.force_guard,
            format!("must be <= supervisor.force_limit ({})", Compact(fl)),
        );
    }
}
