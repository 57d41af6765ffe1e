//! `[design]` and `[robustness]`: the gain synthesis and the plants every
//! gain set must keep stable.

use serde::{Deserialize, Serialize};

use super::*;

/// Gain synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesignConfig {
    /// Number of design modes N [-].
    pub modes: usize,
    /// ζ_des per design mode [-].
    pub zeta_desired: Vec<f64>,
    /// Allowed relative shift of ω_d (the ±5 % of Table 3) [-].
    pub frequency_band: f64,
    /// Multi-start count [-].
    pub starts: usize,
    /// Seed of the random starts [-].
    pub seed: u64,
    /// Modal tip amplitude for the amplifier check [m].
    pub vibration_amplitude: f64,
    /// Keep the predicted voltage within the amplifier range.
    pub amplifier_constraint: bool,
    /// Use the energy-scaled condition number.
    pub energy_scaled: bool,
    /// The flexlink profile's robust synthesis.
    #[serde(default)]
    pub robust: RobustDesignConfig,
}

/// The flexlink profile's synthesis (`flexlink design`, see
/// `flexlink_tools::design::robust`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustDesignConfig {
    /// The worst-case damping ratio to reach for every closed-loop pole in
    /// `band`, on every design plant, free and in contact [-].
    pub target_damping: f64,
    /// The band of targeted poles [rad/s]: the modes that shape the contact
    /// transition. Poles above it need only `robustness.min_damping`.
    pub band: [f64; 2],
    /// The loop must keep a share of its damping with the torque, the piezo
    /// or both gains cut to this factor: saturation is a gain below 1 [-].
    pub gain_reduction: f64,
    /// ω_w of the θ̇ washout on the piezo rows [rad/s].
    pub washout_rad_s: f64,
    /// SLSQP objective evaluations per active-set round [-].
    pub max_evaluations: usize,
    /// The largest RMS joint torque the configured sensor noise may make
    /// through the loop (`stability::noise`), approach and contact [N·m].
    #[serde(default = "default_noise_torque")]
    pub max_noise_torque_rms: f64,
    /// The largest RMS plate voltage it may make, worst plate [V].
    #[serde(default = "default_noise_voltage")]
    pub max_noise_voltage_rms: f64,
}

fn default_noise_torque() -> f64 {
    1.0
}
fn default_noise_voltage() -> f64 {
    25.0
}

impl Default for RobustDesignConfig {
    fn default() -> Self {
        Self {
            target_damping: 0.3,
            band: [5.0, 600.0],
            gain_reduction: 0.3,
            washout_rad_s: 2.0,
            max_evaluations: 400,
            max_noise_torque_rms: default_noise_torque(),
            max_noise_voltage_rms: default_noise_voltage(),
        }
    }
}

/// The robustness set (`[robustness]`): the full product of these axes is
/// the set of plants that `flexlinkd` and `flexlink design` check every
/// gain set on, free, in flight and in contact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustnessConfig {
    /// Plant mode counts [-].
    pub modes: Vec<usize>,
    /// Sensor models: false = Eq. 7, true = the exact sensor matrix.
    pub exact_sensor: Vec<bool>,
    /// K_e relative to `contact.stiffness` [-].
    pub contact_stiffness_scale: Vec<f64>,
    /// Tip mass relative to `tip.mass` [-].
    pub tip_mass_scale: Vec<f64>,
    /// Extra output delay in control periods, each in [0, 1] [-].
    pub output_delay_periods: Vec<f64>,
    /// Open-loop modal damping relative to `model.modal_damping` [-]: a
    /// real link's structural damping is known only once measured.
    #[serde(default = "unit_scale")]
    pub modal_damping_scale: Vec<f64>,
    /// E_b·I_b relative to `beam.flexural_rigidity` [-].
    #[serde(default = "unit_scale")]
    pub flexural_rigidity_scale: Vec<f64>,
    /// Every oscillatory closed-loop pole must keep at least this damping
    /// ratio, free and in contact [-].
    pub min_damping: f64,
    /// Refuse to start with gains whose loop is unstable on any plant of
    /// the set. `false` only to reproduce the paper's baseline in
    /// simulation: the paper's gains are not robust (the demo's `paper`
    /// case runs with it off, and says so).
    pub enforce: bool,
}

fn unit_scale() -> Vec<f64> {
    vec![1.0]
}

impl Default for RobustnessConfig {
    fn default() -> Self {
        Self {
            modes: vec![8, 12, 16],
            exact_sensor: vec![false, true],
            contact_stiffness_scale: vec![0.8, 1.0, 1.2],
            tip_mass_scale: vec![0.8, 1.0, 1.2],
            output_delay_periods: vec![0.0, 0.5, 1.0],
            modal_damping_scale: unit_scale(),
            flexural_rigidity_scale: unit_scale(),
            min_damping: 0.005,
            enforce: true,
        }
    }
}

/// The rules of the synthesis, then its physical ranges.
pub(super) fn validate_design(cfg: &Config, v: &mut Validator) {
    let d = &cfg.design;
    if d.modes == 0 || d.modes > MAX_MODES {
        v.fail(
            "design.modes",
            d.modes,
            format!("must be in 1..={MAX_MODES}"),
        );
    }
    if d.zeta_desired.len() != d.modes {
        v.fail(
            "design.zeta_desired",
            &d.zeta_desired,
            format!("must have design.modes = {} entries", d.modes),
        );
    }
    for (i, &z) in d.zeta_desired.iter().enumerate() {
        v.range(&format!("design.zeta_desired[{i}]"), z, 0.0, 1.0);
    }
    v.range("design.frequency_band", d.frequency_band, 0.0, 0.5);
    if d.starts == 0 {
        v.fail("design.starts", d.starts, "must be >= 1");
    }
    v.positive("design.vibration_amplitude", d.vibration_amplitude);
    let rd = &d.robust;
    v.range("design.robust.target_damping", rd.target_damping, 1e-3, 1.0);
    if !(rd.band[0].is_finite()
        && rd.band[0] >= 0.0
        && rd.band[1] > rd.band[0]
        && rd.band[1].is_finite())
    {
        v.fail(
            "design.robust.band",
            rd.band,
            "must be [low, high] with 0 <= low < high, rad/s",
        );
    }
    v.range("design.robust.gain_reduction", rd.gain_reduction, 0.01, 1.0);
    v.positive("design.robust.washout_rad_s", rd.washout_rad_s);
    v.range(
        "design.robust.max_noise_torque_rms",
        rd.max_noise_torque_rms,
        1e-9,
        1e4,
    );
    v.range(
        "design.robust.max_noise_voltage_rms",
        rd.max_noise_voltage_rms,
        1e-9,
        1e6,
    );
    if rd.max_evaluations == 0 || rd.max_evaluations > 100_000 {
        v.fail(
            "design.robust.max_evaluations",
            rd.max_evaluations,
            "must be in 1..=100000",
        );
    }
    let d = &cfg.design;
    if d.starts > MAX_DESIGN_STARTS {
        v.fail(
            "design.starts",
            d.starts,
            format!("must be in 1..={MAX_DESIGN_STARTS} (each start is a full SQP run)"),
        );
    }
    v.bounded(
        "design.vibration_amplitude",
        d.vibration_amplitude,
        0.0,
        MAX_BEAM_LENGTH,
        "m",
        "a tip amplitude",
    );
    let rd = &d.robust;
    v.bounded(
        "design.robust.washout_rad_s",
        rd.washout_rad_s,
        1e-3,
        1e4,
        "rad/s",
        "a washout below the band",
    );
    if rd.band[1] > MAX_BAND_RAD_S {
        v.fail(
            "design.robust.band",
            rd.band,
            format!("high must be <= {} rad/s", Compact(MAX_BAND_RAD_S)),
        );
    }
}

/// The rules of the robustness set (its size within
/// [`MAX_ROBUST_PLANTS`]), then its factors' physical ranges.
pub(super) fn validate_robustness(cfg: &Config, v: &mut Validator) {
    let r = &cfg.robustness;
    if r.modes.is_empty() || r.modes.iter().any(|&n| n == 0 || n > MAX_MODES) {
        v.fail(
            "robustness.modes",
            &r.modes,
            format!("must be a non-empty list of mode counts in 1..={MAX_MODES}"),
        );
    }
    if r.exact_sensor.is_empty() {
        v.fail(
            "robustness.exact_sensor",
            &r.exact_sensor,
            "must not be empty",
        );
    }
    for (key, list) in [
        (
            "robustness.contact_stiffness_scale",
            &r.contact_stiffness_scale,
        ),
        ("robustness.tip_mass_scale", &r.tip_mass_scale),
        ("robustness.modal_damping_scale", &r.modal_damping_scale),
        (
            "robustness.flexural_rigidity_scale",
            &r.flexural_rigidity_scale,
        ),
    ] {
        if list.is_empty()
            || list
                .iter()
                .any(|x| !(x.is_finite() && *x > 0.0 && *x <= 10.0))
        {
            v.fail(key, list, "must be a non-empty list of factors in (0, 10]");
        }
    }
    if r.output_delay_periods.is_empty()
        || r.output_delay_periods
            .iter()
            .any(|x| !(x.is_finite() && *x >= 0.0 && *x <= 1.0))
    {
        v.fail(
            "robustness.output_delay_periods",
            &r.output_delay_periods,
            "must be a non-empty list of delays in [0, 1] control periods",
        );
    }
    let plants = r.modes.len()
        * r.exact_sensor.len()
        * r.contact_stiffness_scale.len()
        * r.tip_mass_scale.len()
        * r.output_delay_periods.len()
        * r.modal_damping_scale.len()
        * r.flexural_rigidity_scale.len();
    if plants > MAX_ROBUST_PLANTS {
        v.fail("robustness", plants, format!("the set has {plants} plants: at most {MAX_ROBUST_PLANTS} (each is analysed at start-up)"));
    }
    v.range("robustness.min_damping", r.min_damping, 0.0, 0.5);
    let r = &cfg.robustness;
    for (key, list) in [
        (
            "robustness.contact_stiffness_scale",
            &r.contact_stiffness_scale,
        ),
        ("robustness.tip_mass_scale", &r.tip_mass_scale),
    ] {
        // NaN is refused by the rule above already.
        if let Some(&x) = list.iter().find(|x| **x < MIN_ROBUST_SCALE) {
            v.bounded(key, x, MIN_ROBUST_SCALE, 10.0, "", "each factor of the set");
        }
    }
}
