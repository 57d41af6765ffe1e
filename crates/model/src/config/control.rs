//! `[control]`: the profile, the rate, the approach, force and structural
//! laws and the output limits.

use serde::{Deserialize, Serialize};

use super::validator::{N, NM, SENSOR, V};
use super::*;

/// The control laws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// Loop rate [Hz].
    pub rate_hz: f64,
    /// Which controller runs: the paper's laws as published, or flexlink's
    /// robust contact-transition controller (the default).
    #[serde(default)]
    pub profile: Profile,
    /// Approach law (joint PD).
    pub approach: ApproachConfig,
    /// Force law (Eq. 9).
    pub force: ForceConfig,
    /// Piezo damping law (Eq. 10).
    pub piezo: PiezoLawConfig,
    /// The flexlink profile's rate-feedback law.
    #[serde(default)]
    pub flexlink: FlexlinkLawConfig,
    /// Output saturation.
    pub limits: LimitsConfig,
}

/// The controller profile (`control.profile`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// Eq. 9 and Eq. 10 exactly as published, with the gains of
    /// `control.piezo.gains` (the paper's synthesis, Eqs. 13–19): the
    /// baseline.
    Paper,
    /// Eq. 9 plus the robust multivariable rate feedback of
    /// [`crate::discrete::rate_feedback`] from θ̇, f and v_ps to the joint and the
    /// piezos, synthesised on the exact sampled loop over the robustness
    /// set, with direction-preserving piezo saturation.
    #[default]
    Flexlink,
}

impl Profile {
    /// "paper" or "flexlink".
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Flexlink => "flexlink",
        }
    }
}

/// The flexlink profile's law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlexlinkLawConfig {
    /// Its gains file (written by `flexlink design`), relative to this
    /// config file.
    pub gains: String,
}

impl Default for FlexlinkLawConfig {
    fn default() -> Self {
        Self {
            gains: "gains-flexlink.toml".into(),
        }
    }
}
/// Approach law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApproachConfig {
    /// K_p [N·m/rad].
    pub kp: f64,
    /// K_d [N·m·s/rad].
    pub kd: f64,
}

/// Force law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceConfig {
    /// f_e^d [N].
    pub desired: f64,
    /// K_pf [-].
    pub kpf: f64,
    /// The floor of the contact threshold [N]: contact needs a tared force
    /// of at least max(this, `contact_sigmas`·σ̂).
    pub contact_threshold: f64,
    /// Relative band around f_d for "settled" [-].
    pub settle_band: f64,
    /// The tare at the start of every approach [s]: the force offset and
    /// noise σ̂ are measured over this much free motion, and contact
    /// detection is armed after it.
    #[serde(default = "default_tare_seconds")]
    pub tare_seconds: f64,
    /// Largest |offset| the tare accepts [N]; more faults `force sensor`.
    #[serde(default = "default_max_tare_offset")]
    pub max_tare_offset: f64,
    /// The contact threshold in units of the tared noise σ̂ [-].
    #[serde(default = "default_contact_sigmas")]
    pub contact_sigmas: f64,
    /// Samples in a row above the threshold that make a contact [-].
    #[serde(default = "default_contact_debounce")]
    pub contact_debounce: u32,
    /// Flight (tared force below half the threshold) for this long is a lost
    /// contact: back to the approach law [s].
    #[serde(default = "default_contact_loss_seconds")]
    pub contact_loss_seconds: f64,
}

fn default_tare_seconds() -> f64 {
    0.1
}
fn default_max_tare_offset() -> f64 {
    5.0
}
fn default_contact_sigmas() -> f64 {
    5.0
}
fn default_contact_debounce() -> u32 {
    3
}
fn default_contact_loss_seconds() -> f64 {
    0.15
}

/// Piezo damping law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiezoLawConfig {
    /// Whether the structural loop runs.
    pub enabled: bool,
    /// Cut-off of the filtered differentiator for v̇_ps [Hz].
    pub derivative_cutoff_hz: f64,
    /// The gains file, relative to this config file.
    pub gains: String,
}

/// Saturation limits applied to every command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// |τ| ≤ this [N·m].
    pub torque: f64,
    /// |v_pa,i| ≤ this [V].
    pub voltage: f64,
}

/// The rules of the control laws (each duration at least one period at
/// `control.rate_hz`, the contact threshold below f_d, the derivative
/// below Nyquist).
fn validate_control_rules(cfg: &Config, v: &mut Validator) {
    let c = &cfg.control;
    v.range("control.rate_hz", c.rate_hz, MIN_RATE_HZ, MAX_RATE_HZ);
    v.non_negative("control.approach.kp", c.approach.kp);
    v.non_negative("control.approach.kd", c.approach.kd);
    v.non_negative("control.force.desired", c.force.desired);
    v.non_negative("control.force.kpf", c.force.kpf);
    v.positive("control.force.contact_threshold", c.force.contact_threshold);
    v.range("control.force.settle_band", c.force.settle_band, 1e-6, 1.0);
    let fc = &c.force;
    v.range("control.force.tare_seconds", fc.tare_seconds, 0.0, 10.0);
    if fc.tare_seconds * c.rate_hz < 1.0 {
        v.fail(
            "control.force.tare_seconds",
            fc.tare_seconds,
            "must cover at least one control period",
        );
    }
    v.range(
        "control.force.max_tare_offset",
        fc.max_tare_offset,
        1e-9,
        1e4,
    );
    v.range(
        "control.force.contact_sigmas",
        fc.contact_sigmas,
        0.0,
        100.0,
    );
    if !(1..=1000).contains(&fc.contact_debounce) {
        v.fail(
            "control.force.contact_debounce",
            fc.contact_debounce,
            "must be in 1..=1000 samples",
        );
    }
    v.range(
        "control.force.contact_loss_seconds",
        fc.contact_loss_seconds,
        0.0,
        10.0,
    );
    if fc.contact_loss_seconds * c.rate_hz < 1.0 {
        v.fail(
            "control.force.contact_loss_seconds",
            fc.contact_loss_seconds,
            "must cover at least one control period",
        );
    }
    if c.force.contact_threshold >= c.force.desired {
        v.fail(
            "control.force.contact_threshold",
            c.force.contact_threshold,
            "must be < control.force.desired",
        );
    }
    v.positive(
        "control.piezo.derivative_cutoff_hz",
        c.piezo.derivative_cutoff_hz,
    );
    if c.piezo.derivative_cutoff_hz >= c.rate_hz / 2.0 {
        v.fail(
            "control.piezo.derivative_cutoff_hz",
            c.piezo.derivative_cutoff_hz,
            format!(
                "must be below the Nyquist rate control.rate_hz / 2 = {}",
                c.rate_hz / 2.0
            ),
        );
    }
    if c.piezo.gains.trim().is_empty() {
        v.fail(
            "control.piezo.gains",
            &c.piezo.gains,
            "must name a gains file",
        );
    }
    v.positive("control.limits.torque", c.limits.torque);
    v.positive("control.limits.voltage", c.limits.voltage);
    if c.flexlink.gains.trim().is_empty() {
        v.fail(
            "control.flexlink.gains",
            &c.flexlink.gains,
            "must name a gains file",
        );
    }
}

/// The rules of `[control]`, then its physical ranges.
pub(super) fn validate_control(cfg: &Config, v: &mut Validator) {
    validate_control_rules(cfg, v);
    let f = &cfg.control.force;
    v.bounded(
        "control.force.desired",
        f.desired,
        MIN_FORCE,
        MAX_FORCE,
        N,
        "at most supervisor.force_limit, within the force sensor's range",
    );
    v.bounded(
        "control.force.contact_threshold",
        f.contact_threshold,
        MIN_FORCE,
        MAX_FORCE,
        N,
        SENSOR,
    );
    v.bounded(
        "control.force.kpf",
        f.kpf,
        0.0,
        MAX_KPF,
        "",
        "the largest K_pf the start-up margin search tries",
    );
    let l = &cfg.control.limits;
    v.bounded(
        "control.limits.torque",
        l.torque,
        MIN_TORQUE,
        MAX_TORQUE,
        NM,
        "a lab joint motor",
    );
    v.bounded(
        "control.limits.voltage",
        l.voltage,
        MIN_VOLTAGE,
        MAX_VOLTAGE,
        V,
        "a piezo amplifier's range",
    );
    let a = &cfg.control.approach;
    v.bounded(
        "control.approach.kp",
        a.kp,
        0.0,
        MAX_JOINT_GAIN,
        "N·m/rad",
        "a joint PD gain",
    );
    v.bounded(
        "control.approach.kd",
        a.kd,
        0.0,
        MAX_JOINT_GAIN,
        "N·m·s/rad",
        "a joint PD gain",
    );
}
