//! Configuration: one TOML file describes the link, the plates, the plant,
//! the laws and the scenario.
//!
//! The file is parsed with serde (unknown keys are rejected) and then
//! validated as a whole. Every error names the key path, the value and the
//! rule that it broke, e.g. `beam.length = -0.5: must be > 0`, so that an
//! operator can fix a config without reading code. Nothing here panics on
//! input.
//!
//! The embedded default is `config/default.toml`; its gains come from
//! `config/gains.toml` (written by `flexlink design`).
//!
//! # Bounds that protect the processes
//! Beyond the physical rules (lengths > 0, ζ in [0, 1], …) a few bounds keep
//! a clumsy or hostile config from taking a binary down before it can say
//! why; each is a named constant below and is stated in
//! `config/default.toml`:
//! - a config or gains file is read only up to [`MAX_CONFIG_BYTES`] (1 MiB):
//!   `--config /dev/zero` is refused instead of read until memory runs out;
//! - the finite-element model has at most [`MAX_FE_ELEMENTS`] (500)
//!   elements, `beam.length / model.element_length <= 500`, and the beam is
//!   at most [`MAX_BEAM_LENGTH`] (10 m): the dense FE eigenproblem grows
//!   with the cube of the element count (measured on a 2-core VM: 1.4 s of
//!   `flexlinkd` start-up for 500 elements, 9 s for 1000, over 90 s for
//!   2500, memory exhausted for 10⁶), and start-up must stay well inside
//!   the unit's 30 s start timeout while the plant starts beside it; 500
//!   elements are 1 mm on the default 0.5 m link, five times finer than
//!   the 5 mm that converge to 0.1 % (DESIGN.md §2);
//! - `plant.watchdog_timeout` is > 0 and < [`MAX_WATCHDOG_TIMEOUT`]
//!   (10 ms), the protocol's promise (docs/protocol.md §6);
//! - `supervisor.stale_cycles` spans at most [`MAX_STALE_WINDOW`] (100 ms)
//!   at `control.rate_hz`, so the stale interlock cannot be switched off by
//!   a huge count;
//! - `contact.stiffness` is at most [`MAX_CONTACT_STIFFNESS`]
//!   (10¹² N/m^1.5, stiffer than diamond on diamond at a 1 m radius);
//! - `rt.cpu` is below [`MAX_CPUS`] (the size of a `cpu_set_t`);
//! - every force, torque and voltage key has a physical range
//!   ([`MIN_FORCE`]…[`MAX_FORCE`], the force sensor's range of 10 kN, which
//!   holds `supervisor.force_limit` and with it `control.force.desired`;
//!   [`MAX_TORQUE`], [`MAX_VOLTAGE`]), and so has every key that reaches a
//!   matrix function at start-up: the link, hub, tip, plates and material,
//!   the contact stiffness (≥ [`MIN_CONTACT_STIFFNESS`]), the amplifier
//!   bandwidth, the joint gains, K_pf (≤ [`MAX_KPF`]), the robustness
//!   factors and every gain entry ([`MAX_GAIN_ENTRY`]). `control.force.desired
//!   = 1e100` (with `supervisor.force_limit = 1e301`) made a linearised
//!   contact of 10³⁷ N/m whose matrix exponential panicked inside nalgebra;
//!   the ranges are wide (a 1 cm to 10 m link, a µN to 10 kN force) but
//!   finite, and `stability::closed_loop::expm` refuses, with an error, what
//!   slips through a combination of them (`tests/config_fuzz.rs` sweeps
//!   every numeric key at 0, −0, 10⁻³⁰⁰, 10³⁰⁰ and "NaN").
//!
//! Values in messages are printed compactly ([`Compact`]: `1e308`, not 309
//! digits), so that a reason still fits the 160-byte operator reply.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

use flexlink_protocol::rt::affinity::MAX_CPUS;
use flexlink_protocol::{MAX_CHANNELS, MAX_RATE_HZ, MIN_RATE_HZ, ServiceNames};

/// The embedded default configuration (`config/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../../../../config/default.toml");
/// The embedded default gains of the paper profile (`config/gains.toml`).
pub const DEFAULT_GAINS_TOML: &str = include_str!("../../../../config/gains.toml");
/// The embedded default gains of the flexlink profile
/// (`config/gains-flexlink.toml`).
pub const DEFAULT_FLEXLINK_GAINS_TOML: &str =
    include_str!("../../../../config/gains-flexlink.toml");

/// The whole configuration. Field docs give units; see `config/default.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The flexible link (aluminium beam), Table 1.
    pub beam: BeamConfig,
    /// The joint (hub).
    pub hub: HubConfig,
    /// The tip mass.
    pub tip: TipConfig,
    /// The surface and its Hertz contact.
    pub contact: ContactConfig,
    /// The piezoceramic plates, Table 2 and DESIGN.md §2.
    pub piezo: PiezoConfig,
    /// Structural-model discretisation.
    pub model: ModelConfig,
    /// The reference scenario, DESIGN.md §3.
    pub scenario: ScenarioConfig,
    /// The control laws.
    pub control: ControlConfig,
    /// The supervisor's interlocks.
    pub supervisor: SupervisorConfig,
    /// The gain synthesis (paper §3.2).
    pub design: DesignConfig,
    /// The plant simulator and its devices.
    pub plant: PlantConfig,
    /// Real-time set-up of the controller thread.
    pub rt: RtConfig,
    /// Inter-process communication.
    pub ipc: IpcConfig,
    /// The plants every gain set must keep stable (the robustness set).
    #[serde(default)]
    pub robustness: RobustnessConfig,
    /// The identification experiment (`flexlinkd --identify`,
    /// `flexlink_model::identify`).
    #[serde(default)]
    pub identify: IdentifyConfig,
    /// What `flexlink identify` fitted, in the config it wrote (ID.toml).
    /// A record for the reader and the report; the controller does not use
    /// it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub identified: Option<IdentifiedConfig>,
}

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

/// The bare aluminium beam.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamConfig {
    /// L_b [m], at most [`MAX_BEAM_LENGTH`] (10 m).
    pub length: f64,
    /// t_b [m], along the bending direction.
    pub thickness: f64,
    /// b_b [m].
    pub width: f64,
    /// E_b·I_b [N·m²].
    pub flexural_rigidity: f64,
    /// m_b [kg/m].
    pub mass_per_length: f64,
}

/// The joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HubConfig {
    /// J_h [kg·m²].
    pub inertia: f64,
    /// B_h [N·m·s/rad].
    pub damping: f64,
    /// r_h [m], from the joint axis to the clamp.
    pub radius: f64,
    /// Coulomb (dry) friction of the joint [N·m]: a torque of this size
    /// against the joint rate (plant simulator only; the controller's model
    /// has viscous damping alone). 0: none.
    #[serde(default)]
    pub coulomb_friction: f64,
}

/// The tip body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TipConfig {
    /// M_t [kg].
    pub mass: f64,
    /// J_t,G about its own centre of mass [kg·m²].
    pub inertia: f64,
}

/// The surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactConfig {
    /// K_e of the Hertz law f = K_e·δ^1.5 [N/m^1.5], at most
    /// [`MAX_CONTACT_STIFFNESS`] (10¹²).
    pub stiffness: f64,
    /// Coefficient of restitution e of the Hunt–Crossley contact damping
    /// [-], in (0, 1]; 1 is the paper's purely elastic Hertz contact (the
    /// worst case). Used by the plant simulator only.
    #[serde(default = "one")]
    pub restitution: f64,
}

fn one() -> f64 {
    1.0
}

/// A piezoceramic material (datasheet constants).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiezoMaterial {
    /// Compliance s11^E [m²/N]; E_p = 1/s11^E.
    pub s11_e: f64,
    /// Density ρ_p [kg/m³].
    pub density: f64,
    /// d31 [m/V] (negative for PZT).
    pub d31: f64,
    /// ε33^T/ε0 [-].
    pub eps33_rel: f64,
}

/// One plate's geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlateGeometry {
    /// a_p, across the beam [m].
    pub width: f64,
    /// b_p, along the beam [m].
    pub length: f64,
    /// s_p [m].
    pub thickness: f64,
}

/// The plates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiezoConfig {
    /// PZT-5A constants.
    pub material: PiezoMaterial,
    /// Each actuator plate (two per channel: top and bottom).
    pub actuator: PlateGeometry,
    /// Each sensor plate (one per channel, outside the bottom plate).
    pub sensor: PlateGeometry,
    /// Start x of each bimorph pair from the clamp [m]; one per channel.
    pub stations: Vec<f64>,
}

/// Discretisation of the structural model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Largest finite-element length [m]; `beam.length / element_length`
    /// may not exceed [`MAX_FE_ELEMENTS`] (500).
    pub element_length: f64,
    /// Open-loop structural damping ratio ζ of the flexible modes [-]:
    /// one number for every mode, or a list, one per mode from the first
    /// (an identified rig's, `flexlink identify`), whose last entry holds
    /// for every mode beyond it.
    pub modal_damping: ModalDamping,
}

/// The most entries a per-mode `model.modal_damping` list may have.
pub const MAX_DAMPING_ENTRIES: usize = 64;

/// Structural damping ratios ζ_i of the flexible modes [-] (`model.modal_damping`).
///
/// A link's structural damping is one number in a datasheet model and one
/// per mode once it has been measured (glue, clamp and plates damp each mode
/// differently), so the key takes either. Every user asks [`Self::of`] for a
/// mode's ratio; the list's last entry holds for the modes beyond it, so a
/// list fitted on the first four modes still gives a 16-mode plant a value.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ModalDamping {
    /// The same ζ for every mode.
    Uniform(f64),
    /// ζ of mode 1, 2, …; the last entry repeats for higher modes.
    PerMode(Vec<f64>),
}

impl ModalDamping {
    /// ζ of flexible mode `mode` (0-based).
    pub fn of(&self, mode: usize) -> f64 {
        match self {
            Self::Uniform(z) => *z,
            Self::PerMode(list) => match list.get(mode).or(list.last()) {
                Some(z) => *z,
                None => f64::NAN,
            },
        }
    }

    /// The entries as given (one for [`Self::Uniform`]).
    pub fn values(&self) -> &[f64] {
        match self {
            Self::Uniform(z) => core::slice::from_ref(z),
            Self::PerMode(list) => list,
        }
    }

    /// Every ratio multiplied by `s` (a robustness scale).
    pub fn scaled(&self, s: f64) -> Self {
        match self {
            Self::Uniform(z) => Self::Uniform(z * s),
            Self::PerMode(list) => Self::PerMode(list.iter().map(|z| z * s).collect()),
        }
    }

    /// The smallest ratio among the first `modes` modes.
    pub fn min_of_first(&self, modes: usize) -> f64 {
        (0..modes.max(1))
            .map(|i| self.of(i))
            .fold(f64::INFINITY, f64::min)
    }
}

impl From<f64> for ModalDamping {
    fn from(z: f64) -> Self {
        Self::Uniform(z)
    }
}

impl<'de> Deserialize<'de> for ModalDamping {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = ModalDamping;
            fn expecting(&self, f: &mut core::fmt::Formatter) -> core::fmt::Result {
                f.write_str("a damping ratio or a list of them, one per mode")
            }
            fn visit_f64<E>(self, z: f64) -> Result<ModalDamping, E> {
                Ok(ModalDamping::Uniform(z))
            }
            fn visit_i64<E>(self, z: i64) -> Result<ModalDamping, E> {
                Ok(ModalDamping::Uniform(z as f64))
            }
            fn visit_u64<E>(self, z: u64) -> Result<ModalDamping, E> {
                Ok(ModalDamping::Uniform(z as f64))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<ModalDamping, A::Error> {
                let mut list = Vec::new();
                while let Some(z) = seq.next_element::<f64>()? {
                    if list.len() == MAX_DAMPING_ENTRIES {
                        return Err(serde::de::Error::invalid_length(
                            MAX_DAMPING_ENTRIES + 1,
                            &"at most 64 damping ratios",
                        ));
                    }
                    list.push(z);
                }
                Ok(ModalDamping::PerMode(list))
            }
        }
        d.deserialize_any(Visit)
    }
}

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

/// The most control periods `supervisor.readback.window` may span (the
/// loop keeps that many commands, without allocating).
pub const MAX_READBACK_WINDOW: usize = 64;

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

/// The piezo gain matrices G1 and G2 (Eq. 10), m×m, as stored in a gains
/// file and parsed once: each is a [`SquareGain`], so no consumer reads rows
/// again. Whether m matches the configured channels, and symmetry and
/// semi-definiteness, are checked by [`validate_gains`], which needs the
/// config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Where the gains came from (free text).
    pub source: String,
    /// G1 [V/V]: row i is piezo actuator i's voltage per volt of sensor j.
    pub g1: SquareGain,
    /// G2 [V·s/V]: as G1, per volt per second of sensor j.
    pub g2: SquareGain,
}

/// A square, finite gain matrix: in a file, one TOML array per row
/// (row-major); in memory, a `DMatrix`. Both rules are checked when the file
/// is parsed, so an error names the key (`gains.g1`) and the row.
#[derive(Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<Vec<f64>>", into = "Vec<Vec<f64>>")]
pub struct SquareGain(nalgebra::DMatrix<f64>);

impl SquareGain {
    /// Checks that `m` is square and finite.
    pub fn new(m: nalgebra::DMatrix<f64>) -> Result<Self, String> {
        if !m.is_square() {
            return Err(format!(
                "expected a square matrix, got {}x{}",
                m.nrows(),
                m.ncols()
            ));
        }
        if let Some(k) = m.iter().position(|x| !x.is_finite()) {
            let (j, i) = (k / m.nrows(), k % m.nrows());
            return Err(format!(
                "expected finite entries, got {} in row {} column {}",
                m[(i, j)],
                i + 1,
                j + 1
            ));
        }
        Ok(Self(m))
    }

    /// `x` times the n×n identity.
    pub fn diagonal(n: usize, x: f64) -> Self {
        Self(nalgebra::DMatrix::from_diagonal_element(n, n, x))
    }

    /// The matrix.
    pub fn matrix(&self) -> &nalgebra::DMatrix<f64> {
        &self.0
    }

    /// Its size, m (rows = columns).
    pub fn channels(&self) -> usize {
        self.0.nrows()
    }
}

impl TryFrom<Vec<Vec<f64>>> for SquareGain {
    type Error = String;
    fn try_from(rows: Vec<Vec<f64>>) -> Result<Self, String> {
        let m = rows.len();
        if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != m) {
            return Err(format!(
                "expected a square matrix of {m} rows of {m} entries, got row {} with {} entries",
                i + 1,
                r.len()
            ));
        }
        Self::new(nalgebra::DMatrix::from_fn(m, m, |i, j| rows[i][j]))
    }
}

impl From<SquareGain> for Vec<Vec<f64>> {
    fn from(g: SquareGain) -> Self {
        g.0.row_iter()
            .map(|r| r.iter().copied().collect())
            .collect()
    }
}

/// Rows, as the file writes them (a `DMatrix`'s own `Debug` shows its
/// storage, which an error message should not).
impl fmt::Debug for SquareGain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list()
            .entries(
                self.0
                    .row_iter()
                    .map(|r| r.iter().copied().collect::<Vec<f64>>()),
            )
            .finish()
    }
}

/// The flexlink profile's gains (`control.flexlink.gains`), as written by
/// `flexlink design`: the rate-feedback law of
/// [`crate::discrete::rate_feedback`] in continuous form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlexlinkGains {
    /// Where the gains came from (free text).
    pub source: String,
    /// K, (1 + m) rows [τ_fb in N·m; v_pa,1…m in V] × (2 + m) columns
    /// [per rad/s of θ̇; per N/s of ḟ; per V/s of v̇_ps,1…m].
    pub rate_gain: Vec<Vec<f64>>,
    /// ω_r of the sensor roll-off L(s) [rad/s].
    pub sensor_rolloff_rad_s: f64,
    /// ζ_r of the sensor roll-off [-].
    pub sensor_rolloff_damping: f64,
    /// ω_t of the torque roll-off T(s) [rad/s].
    pub torque_rolloff_rad_s: f64,
    /// ζ_t of the torque roll-off [-].
    pub torque_rolloff_damping: f64,
    /// ω_w of the θ̇ washout on the piezo rows [rad/s].
    pub washout_rad_s: f64,
    /// The plants the gains were synthesised and verified on, in absolute
    /// values (written by `flexlink design`; absent in older files). A
    /// configured plant inside these ranges starts after a check of the
    /// configured plant alone (`crate::stability::verified`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verified: Option<VerifiedRanges>,
}

/// The largest magnitude of any value of a `[verified]` section: every
/// physical quantity there is far below it, and a value beyond it can only
/// be a corrupted or hand-edited file.
pub const MAX_VERIFIED_VALUE: f64 = 1e12;

/// Checks a `[verified]` section: every value finite and at most
/// [`MAX_VERIFIED_VALUE`] in magnitude, every range with min ≤ max.
fn validate_verified(v: &mut Validator, r: &VerifiedRanges) {
    let key = |k: &str| format!("flexlink_gains.verified.{k}");
    let value = |v: &mut Validator, k: String, x: f64| {
        if !(x.is_finite() && x.abs() <= MAX_VERIFIED_VALUE) {
            v.fail(
                &k,
                x,
                format!("must be finite and at most {MAX_VERIFIED_VALUE:e} in magnitude"),
            );
        }
    };
    for (k, range) in [
        ("contact_stiffness", r.contact_stiffness),
        ("tip_mass", r.tip_mass),
        ("output_delay", r.output_delay),
        ("modal_damping", r.modal_damping),
        ("flexural_rigidity", r.flexural_rigidity),
    ] {
        value(v, key(&format!("{k}[0]")), range[0]);
        value(v, key(&format!("{k}[1]")), range[1]);
        if range[0] > range[1] {
            v.fail(&key(k), range, "must be [min, max] with min <= max");
        }
    }
    for (i, range) in r.modal_damping_per_mode.iter().flatten().enumerate() {
        value(v, key(&format!("modal_damping_per_mode[{i}][0]")), range[0]);
        value(v, key(&format!("modal_damping_per_mode[{i}][1]")), range[1]);
        if range[0] > range[1] {
            v.fail(
                &key(&format!("modal_damping_per_mode[{i}]")),
                range,
                "must be [min, max] with min <= max",
            );
        }
    }
    if r.modes[0] > r.modes[1] || r.modes[1] > MAX_MODES {
        v.fail(
            &key("modes"),
            r.modes,
            format!("must be [min, max] with min <= max <= {MAX_MODES}"),
        );
    }
    for (k, x) in &r.fixed {
        value(v, key(&format!("fixed.{k}")), *x);
    }
}

/// The absolute plant ranges a gain set was verified on
/// (`[verified]` of a flexlink gains file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifiedRanges {
    /// Plant mode counts [min, max] [-].
    pub modes: [usize; 2],
    /// Sensor models verified: false = Eq. 7, true = exact.
    pub exact_sensor: Vec<bool>,
    /// K_e [min, max] [N/m^1.5].
    pub contact_stiffness: [f64; 2],
    /// Tip mass [min, max] [kg].
    pub tip_mass: [f64; 2],
    /// Output delay [min, max] [s].
    pub output_delay: [f64; 2],
    /// Open-loop modal damping ratio [min, max] [-], over every mode.
    pub modal_damping: [f64; 2],
    /// With a per-mode `model.modal_damping`: [min, max] of each mode's
    /// ratio, the last entry for every mode beyond the list [-].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modal_damping_per_mode: Option<Vec<[f64; 2]>>,
    /// E_b·I_b [min, max] [N·m²].
    pub flexural_rigidity: [f64; 2],
    /// Everything else the loop depends on, held at one value in the
    /// synthesis: key → value (SI units of that key).
    pub fixed: std::collections::BTreeMap<String, f64>,
}

/// A configuration error: where, what value, which rule.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error text.
        reason: String,
    },
    /// The file is larger than [`MAX_CONFIG_BYTES`] (or endless, like
    /// `/dev/zero`); it was not read further.
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The most bytes a config or gains file may have.
        limit: u64,
    },
    /// The text is not TOML. The message gives the place and the reason
    /// but never the offending line: a mistyped path could point at any
    /// file, and its content must not end up in a log.
    Syntax {
        /// The file, `None` for text given directly (the embedded default).
        path: Option<PathBuf>,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column (in characters) of the error.
        column: usize,
        /// What the TOML parser expected.
        reason: String,
    },
    /// The TOML did not fit the schema.
    Parse {
        /// Key path where it failed ("." for the root).
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// A value broke a rule.
    Invalid {
        /// Key path, e.g. `beam.length`.
        key: String,
        /// The value as written.
        value: String,
        /// The rule, e.g. `must be > 0`.
        rule: String,
    },
}

impl ConfigError {
    /// The key path the error is about.
    pub fn key(&self) -> &str {
        match self {
            Self::Io { .. } | Self::TooLarge { .. } | Self::Syntax { .. } => "",
            Self::Parse { key, .. } | Self::Invalid { key, .. } => key,
        }
    }

    fn invalid(key: impl Into<String>, value: impl fmt::Debug, rule: impl Into<String>) -> Self {
        // `{:?}` of an f64 is its shortest round-trip form with an exponent
        // for large and small values (1e308, 1e-7), never 309 digits.
        Self::Invalid {
            key: key.into(),
            value: format!("{value:?}"),
            rule: rule.into(),
        }
    }

    /// The same error, said of the file at `path` (syntax errors only: the
    /// others name their key or file already).
    fn in_file(self, file: &Path) -> Self {
        match self {
            Self::Syntax {
                path: None,
                line,
                column,
                reason,
            } => Self::Syntax {
                path: Some(file.to_path_buf()),
                line,
                column,
                reason,
            },
            other => other,
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, reason } => write!(f, "cannot read {}: {reason}", path.display()),
            Self::TooLarge { path, limit } => write!(
                f,
                "{}: larger than {limit} bytes, the most a config or gains file may have; not read",
                path.display()
            ),
            Self::Syntax {
                path,
                line,
                column,
                reason,
            } => {
                let file = path
                    .as_ref()
                    .map_or_else(|| "config text".to_string(), |p| p.display().to_string());
                write!(
                    f,
                    "{file}: line {line}, column {column}: not valid TOML: {reason}"
                )
            }
            Self::Parse { key, reason } => write!(f, "{key}: {reason}"),
            Self::Invalid { key, value, rule } => write!(f, "{key} = {value}: {rule}"),
        }
    }
}

impl std::error::Error for ConfigError {}

/// Several errors found in one pass.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigErrors(pub Vec<ConfigError>);

impl fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigErrors {}

impl From<ConfigError> for ConfigErrors {
    fn from(e: ConfigError) -> Self {
        Self(vec![e])
    }
}

/// Parses any serde type from TOML text, naming the key path on failure.
/// A syntax error gives its line and column and the parser's reason, never
/// the text itself ([`ConfigError::Syntax`]).
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| {
        let (line, column) = e
            .span()
            .map_or((1, 1), |span| line_column(text, span.start));
        ConfigError::Syntax {
            path: None,
            line,
            column,
            reason: one_line(e.message()),
        }
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let reason = one_line(inner.message());
        // A missing field is reported at its parent; name the field itself.
        let key = match reason
            .strip_prefix("missing field `")
            .and_then(|r| r.split('`').next())
        {
            Some(field) if path == "." => field.to_string(),
            Some(field) => format!("{path}.{field}"),
            None => path,
        };
        ConfigError::Parse { key, reason }
    })
}

/// The 1-based line and column (in characters) of byte offset `at`.
fn line_column(text: &str, at: usize) -> (usize, usize) {
    let mut at = at.min(text.len());
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before, |i| &before[i + 1..])
        .chars()
        .count()
        + 1;
    (line, column)
}

fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// A loaded, validated configuration with its gains.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    /// The configuration.
    pub config: Config,
    /// The piezo gains it points to.
    pub gains: Gains,
    /// The flexlink profile's gains (`control.flexlink.gains`): always
    /// loaded for `control.profile = "flexlink"`, otherwise if the file
    /// exists.
    pub flexlink: Option<FlexlinkGains>,
    /// Where the configuration came from (`None`: embedded default).
    pub source: Option<PathBuf>,
}

impl Config {
    /// The embedded default, parsed and validated.
    pub fn embedded_default() -> Result<Self, ConfigErrors> {
        Self::from_toml(DEFAULT_TOML)
    }

    /// Parses and validates TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ConfigErrors> {
        let cfg: Config = parse_toml(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads (at most [`MAX_CONFIG_BYTES`]), parses and validates a config
    /// file; the gains it names are not read.
    pub fn from_file(path: &Path) -> Result<Self, ConfigErrors> {
        let text = read_bounded(path)?;
        let cfg: Config = parse_toml(&text).map_err(|e| e.in_file(path))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Loads a config file (or the embedded default with `None`) and the
    /// gains it names, and validates both together.
    pub fn load(path: Option<&Path>) -> Result<Loaded, ConfigErrors> {
        let (config, gains, flexlink) = match path {
            None => {
                let c = Self::from_toml(DEFAULT_TOML)?;
                let f = parse_toml::<FlexlinkGains>(DEFAULT_FLEXLINK_GAINS_TOML)
                    .map_err(|e| prefix_with(e, "flexlink_gains"))?;
                (
                    c,
                    parse_toml::<Gains>(DEFAULT_GAINS_TOML).map_err(prefix_gains)?,
                    Some(f),
                )
            }
            Some(p) => {
                let c = Self::from_file(p)?;
                let dir = p.parent().unwrap_or(Path::new("."));
                let gp = dir.join(&c.control.piezo.gains);
                let g = parse_toml::<Gains>(&read_bounded(&gp)?)
                    .map_err(|e| prefix_gains(e).in_file(&gp))?;
                let fp = dir.join(&c.control.flexlink.gains);
                let f = if c.control.profile == Profile::Flexlink || fp.exists() {
                    Some(
                        parse_toml::<FlexlinkGains>(&read_bounded(&fp)?)
                            .map_err(|e| prefix_with(e, "flexlink_gains").in_file(&fp))?,
                    )
                } else {
                    None
                };
                (c, g, f)
            }
        };
        validate_gains(&gains, config.piezo.stations.len())?;
        if let Some(f) = &flexlink {
            validate_flexlink_gains(f, config.piezo.stations.len())?;
        }
        Ok(Loaded {
            config,
            gains,
            flexlink,
            source: path.map(Path::to_path_buf),
        })
    }

    /// Checks every rule and returns all violations at once.
    pub fn validate(&self) -> Result<(), ConfigErrors> {
        let mut v = Validator::default();
        let b = &self.beam;
        v.positive("beam.length", b.length);
        if b.length > MAX_BEAM_LENGTH {
            v.fail(
                "beam.length",
                b.length,
                format!(
                    "must be <= {MAX_BEAM_LENGTH} m (a lab link; the FE model is sized for it)"
                ),
            );
        }
        v.positive("beam.thickness", b.thickness);
        v.positive("beam.width", b.width);
        v.positive("beam.flexural_rigidity", b.flexural_rigidity);
        v.positive("beam.mass_per_length", b.mass_per_length);
        v.positive("hub.inertia", self.hub.inertia);
        v.non_negative("hub.damping", self.hub.damping);
        v.non_negative("hub.radius", self.hub.radius);
        v.non_negative("tip.mass", self.tip.mass);
        v.non_negative("tip.inertia", self.tip.inertia);
        v.positive("contact.stiffness", self.contact.stiffness);
        let e = self.contact.restitution;
        if !(e.is_finite() && e > 0.0 && e <= 1.0) {
            v.fail("contact.restitution", e, "must be in (0, 1]");
        }
        if self.contact.stiffness > MAX_CONTACT_STIFFNESS {
            v.fail(
                "contact.stiffness",
                self.contact.stiffness,
                format!(
                    "must be <= {} N/m^1.5 (stiffer than any real contact)",
                    Compact(MAX_CONTACT_STIFFNESS)
                ),
            );
        }
        let p = &self.piezo;
        v.positive("piezo.material.s11_e", p.material.s11_e);
        v.positive("piezo.material.density", p.material.density);
        v.finite_nonzero("piezo.material.d31", p.material.d31);
        v.positive("piezo.material.eps33_rel", p.material.eps33_rel);
        for (name, g) in [("actuator", &p.actuator), ("sensor", &p.sensor)] {
            v.positive(&format!("piezo.{name}.width"), g.width);
            v.positive(&format!("piezo.{name}.length"), g.length);
            v.positive(&format!("piezo.{name}.thickness"), g.thickness);
            if g.width > b.width * (1.0 + 1e-9) {
                v.fail(
                    &format!("piezo.{name}.width"),
                    g.width,
                    format!("must be <= beam.width ({})", b.width),
                );
            }
        }
        if p.sensor.length > p.actuator.length {
            v.fail(
                "piezo.sensor.length",
                p.sensor.length,
                "must be <= piezo.actuator.length",
            );
        }
        if p.stations.len() > MAX_CHANNELS {
            v.fail(
                "piezo.stations",
                &p.stations,
                format!("at most {MAX_CHANNELS} channels"),
            );
        }
        let mut sorted = p.stations.clone();
        for (i, &x) in p.stations.iter().enumerate() {
            let key = format!("piezo.stations[{i}]");
            if !x.is_finite() || x < 0.0 {
                v.fail(&key, x, "must be >= 0");
            } else if x + p.actuator.length > b.length + 1e-12 {
                v.fail(
                    &key,
                    x,
                    format!(
                        "plate must end on the beam: x + {} <= {}",
                        p.actuator.length, b.length
                    ),
                );
            }
        }
        sorted.sort_by(f64::total_cmp);
        if sorted != p.stations {
            v.fail("piezo.stations", &p.stations, "must be in increasing order");
        } else if p
            .stations
            .windows(2)
            .any(|w| w[1] < w[0] + p.actuator.length - 1e-12)
        {
            v.fail("piezo.stations", &p.stations, "plates must not overlap");
        }
        let h = self.model.element_length;
        v.positive("model.element_length", h);
        if h > b.length / 8.0 {
            v.fail("model.element_length", h, "must be <= beam.length / 8");
        }
        // Only meaningful once both lengths passed their own rules.
        let elements = b.length / h;
        if h.is_finite()
            && h > 0.0
            && b.length > 0.0
            && b.length <= MAX_BEAM_LENGTH
            && elements > MAX_FE_ELEMENTS as f64
        {
            v.fail(
                "model.element_length",
                h,
                format!(
                    "gives {} elements over beam.length = {} m; must be >= beam.length / {MAX_FE_ELEMENTS} = {} m \
                     (at most {MAX_FE_ELEMENTS} finite elements)",
                    Compact(elements.ceil()),
                    Compact(b.length),
                    Compact(b.length / MAX_FE_ELEMENTS as f64)
                ),
            );
        }
        match &self.model.modal_damping {
            ModalDamping::Uniform(z) => v.range("model.modal_damping", *z, 0.0, 1.0),
            ModalDamping::PerMode(list) if list.is_empty() => v.fail(
                "model.modal_damping",
                "[]",
                "must be a number or a non-empty list, one per mode",
            ),
            ModalDamping::PerMode(list) => {
                for (i, z) in list.iter().enumerate() {
                    v.range(&format!("model.modal_damping[{i}]"), *z, 0.0, 1.0);
                }
            }
        }
        let s = &self.scenario;
        v.positive("scenario.duration", s.duration);
        v.positive("scenario.surface_y", s.surface_y);
        v.positive("scenario.tip_speed", s.tip_speed);
        v.positive("scenario.ramp_time_constant", s.ramp_time_constant);
        let c = &self.control;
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
        let hc = &self.supervisor.health;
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
        let rb = &self.supervisor.readback;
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
        let su = &self.supervisor;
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
        let d = &self.design;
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
        let pl = &self.plant;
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
        if c.flexlink.gains.trim().is_empty() {
            v.fail(
                "control.flexlink.gains",
                &c.flexlink.gains,
                "must name a gains file",
            );
        }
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
        let r = &self.robustness;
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
        if let Some(id) = &self.identified {
            validate_identified(&mut v, id);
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
        v.range("hub.coulomb_friction", self.hub.coulomb_friction, 0.0, 1e4);
        if !(1..=99).contains(&self.rt.priority) {
            v.fail("rt.priority", self.rt.priority, "must be in 1..=99");
        }
        if self.rt.cpu >= MAX_CPUS as i32 {
            v.fail(
                "rt.cpu",
                self.rt.cpu,
                format!("must be < {MAX_CPUS} (a CPU index), or negative for no pinning"),
            );
        }
        if let Err(e) = ServiceNames::new(&self.ipc.prefix) {
            v.fail("ipc.prefix", &self.ipc.prefix, e.to_string());
        }
        validate_rt_threads(&self.rt, &mut v);
        validate_physical_ranges(self, &mut v);
        validate_identify(self, &mut v);
        v.finish()
    }

    /// The control period [s].
    pub fn period(&self) -> f64 {
        1.0 / self.control.rate_hz
    }

    /// The number of piezo channels m.
    pub fn channels(&self) -> usize {
        self.piezo.stations.len()
    }
}

impl From<crate::identify::PlanError> for ConfigError {
    fn from(e: crate::identify::PlanError) -> Self {
        match e {
            crate::identify::PlanError::Invalid { key, value, rule } => Self::Invalid {
                key: key.to_string(),
                value,
                rule,
            },
        }
    }
}

/// The rules of `[identify]`: the plan's own (`identify::check`, which
/// needs the rate and the channels) and the bounds set by other sections
/// (the output limits and the force limit).
fn validate_identify(cfg: &Config, v: &mut Validator) {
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

/// The physical range of every force, torque and voltage key, and of every
/// key that reaches a matrix function (the FE eigen-solve, the matrix
/// exponential of the sampled loop, the closed-loop eigenvalues) — see
/// "Bounds that protect the processes" in the module docs. A key that an
/// earlier rule already refused is not reported twice.
fn validate_physical_ranges(cfg: &Config, v: &mut Validator) {
    const N: &str = "N";
    const NM: &str = "N·m";
    const V: &str = "V";
    let sensor = "within the force sensor's range";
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
        sensor,
    );
    v.bounded(
        "control.force.kpf",
        f.kpf,
        0.0,
        MAX_KPF,
        "",
        "the largest K_pf the start-up margin search tries",
    );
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
        sensor,
    );
    v.bounded(
        "plant.sensors.force_bias",
        n.force_bias,
        -MAX_FORCE,
        MAX_FORCE,
        N,
        sensor,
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
    let b = &cfg.beam;
    v.bounded(
        "beam.length",
        b.length,
        MIN_BEAM_LENGTH,
        MAX_BEAM_LENGTH,
        "m",
        "a lab link",
    );
    v.bounded(
        "beam.thickness",
        b.thickness,
        MIN_DIMENSION,
        1.0,
        "m",
        "a lab link",
    );
    v.bounded("beam.width", b.width, MIN_DIMENSION, 1.0, "m", "a lab link");
    v.bounded(
        "beam.flexural_rigidity",
        b.flexural_rigidity,
        1e-6,
        1e9,
        "N·m²",
        "from a 10 µm polymer strip to a 30 cm steel box section",
    );
    v.bounded(
        "beam.mass_per_length",
        b.mass_per_length,
        1e-4,
        1e4,
        "kg/m",
        "a lab link",
    );
    let h = &cfg.hub;
    v.bounded(
        "hub.inertia",
        h.inertia,
        1e-6,
        MAX_INERTIA,
        "kg·m²",
        "a lab joint",
    );
    v.bounded(
        "hub.damping",
        h.damping,
        0.0,
        1e4,
        "N·m·s/rad",
        "a lab joint",
    );
    v.bounded(
        "hub.radius",
        h.radius,
        0.0,
        MAX_BEAM_LENGTH,
        "m",
        "a lab joint",
    );
    v.bounded(
        "tip.mass",
        cfg.tip.mass,
        0.0,
        MAX_TIP_MASS,
        "kg",
        "a lab payload",
    );
    v.bounded(
        "tip.inertia",
        cfg.tip.inertia,
        0.0,
        MAX_INERTIA,
        "kg·m²",
        "a lab payload",
    );
    v.bounded(
        "contact.stiffness",
        cfg.contact.stiffness,
        MIN_CONTACT_STIFFNESS,
        MAX_CONTACT_STIFFNESS,
        "N/m^1.5",
        "softer than foam to stiffer than diamond",
    );
    let pm = &cfg.piezo.material;
    v.bounded(
        "piezo.material.s11_e",
        pm.s11_e,
        1e-13,
        1e-8,
        "m²/N",
        "a Young's modulus from 100 MPa to 10 TPa",
    );
    v.bounded(
        "piezo.material.density",
        pm.density,
        10.0,
        1e5,
        "kg/m³",
        "a solid",
    );
    let d31_ok = (1e-15..=1e-8).contains(&pm.d31.abs());
    if !d31_ok && !v.0.iter().any(|e| e.key() == "piezo.material.d31") {
        v.fail(
            "piezo.material.d31",
            pm.d31,
            "|d31| must be in [1e-15, 1e-8] m/V (any piezo material, PVDF to PMN-PT)",
        );
    }
    v.bounded(
        "piezo.material.eps33_rel",
        pm.eps33_rel,
        1.0,
        1e5,
        "",
        "a relative permittivity",
    );
    let k31_sq = pm.d31 * pm.d31 / (pm.s11_e * pm.eps33_rel * crate::model::section::EPSILON_0);
    if d31_ok && k31_sq.is_finite() && k31_sq >= 0.95 {
        v.fail(
            "piezo.material.d31",
            pm.d31,
            format!(
                "gives a coupling factor k31² = d31²/(s11_e·ε33^T) = {}, which must be below 0.95 \
                 (no material converts all its stored energy; PZT-5A has 0.12)",
                Compact(k31_sq)
            ),
        );
    }
    for (name, g) in [
        ("actuator", &cfg.piezo.actuator),
        ("sensor", &cfg.piezo.sensor),
    ] {
        for (what, x) in [
            ("width", g.width),
            ("length", g.length),
            ("thickness", g.thickness),
        ] {
            v.bounded(
                &format!("piezo.{name}.{what}"),
                x,
                MIN_DIMENSION,
                1.0,
                "m",
                "a plate",
            );
        }
    }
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

/// The smallest force accepted for a force key [N] (1 µN, below any force
/// sensor's resolution for a lab arm).
pub const MIN_FORCE: f64 = 1e-6;
/// The force sensor's range [N]: `supervisor.force_limit`, and with it
/// `control.force.desired`, `control.force.contact_threshold` and the
/// sensor's noise and bias, are at most 10 kN (a tonne on the tip, the top
/// of the load cells and F/T sensors a lab arm carries). The K_pf limit
/// table is computed up to `supervisor.force_limit`, so this also bounds
/// the stiffest linearised contact the matrix exponential sees.
pub const MAX_FORCE: f64 = 1e4;
/// The smallest torque accepted for a torque key [N·m].
pub const MIN_TORQUE: f64 = 1e-6;
/// The largest torque accepted for a torque key [N·m]: 10 kN·m, above any
/// lab joint motor (direct drives reach a few kN·m).
pub const MAX_TORQUE: f64 = 1e4;
/// The smallest voltage accepted for a voltage key [V].
pub const MIN_VOLTAGE: f64 = 1e-6;
/// The largest piezo voltage accepted [V]: 10 kV, above any piezo amplifier
/// (PZT depolarises at 1 to 2 kV per mm of plate).
pub const MAX_VOLTAGE: f64 = 1e4;
/// The largest `supervisor.voltage_fault` [V]: a request threshold before
/// saturation, not a voltage that exists (the default 10⁵ V only catches a
/// diverging law).
pub const MAX_VOLTAGE_REQUEST: f64 = 1e6;
/// The largest `control.force.kpf` [-]: the start-up margin search looks
/// for the K_pf limit up to this (`stability::robust::KPF_SEARCH_MAX`), so
/// a larger K_pf can never pass it.
pub const MAX_KPF: f64 = crate::stability::robust::KPF_SEARCH_MAX;
/// The largest joint PD gain, `control.approach.kp` [N·m/rad] and `kd`
/// [N·m·s/rad].
pub const MAX_JOINT_GAIN: f64 = 1e6;
/// The widest amplifier bandwidth accepted [Hz] (10 MHz).
pub const MAX_AMPLIFIER_BANDWIDTH_HZ: f64 = 1e7;
/// The shortest link accepted [m].
pub const MIN_BEAM_LENGTH: f64 = 0.01;
/// The thinnest beam or plate dimension accepted [m] (10 µm).
pub const MIN_DIMENSION: f64 = 1e-5;
/// The largest hub or tip inertia accepted [kg·m²].
pub const MAX_INERTIA: f64 = 1e4;
/// The heaviest tip mass accepted [kg].
pub const MAX_TIP_MASS: f64 = 1e3;
/// The softest contact accepted [N/m^1.5]: 2 N then need 1.6 m of
/// indentation.
pub const MIN_CONTACT_STIFFNESS: f64 = 1.0;
/// The largest supervisor angle range [rad] and rate range [rad/s].
pub const MAX_ANGLE: f64 = 1e4;
/// See [`MAX_ANGLE`].
pub const MAX_ANGULAR_RATE: f64 = 1e5;
/// The longest scenario duration and ramp time constant [s] (a day).
pub const MAX_DURATION: f64 = 86_400.0;
/// The fastest scenario tip speed [m/s].
pub const MAX_TIP_SPEED: f64 = 100.0;
/// The finest encoder resolution accepted [rad/count] (0 is exact).
pub const MIN_ENCODER_RESOLUTION: f64 = 1e-12;
/// The smallest factor of `robustness.contact_stiffness_scale` and
/// `robustness.tip_mass_scale` [-].
pub const MIN_ROBUST_SCALE: f64 = 0.01;
/// The most multi-starts of the paper's synthesis.
pub const MAX_DESIGN_STARTS: usize = 1000;
/// The highest `design.robust.band` edge [rad/s].
pub const MAX_BAND_RAD_S: f64 = 1e6;
/// The largest magnitude of a gain entry (G1, G2, the flexlink K) [SI].
pub const MAX_GAIN_ENTRY: f64 = 1e6;

/// The most modes a model may carry.
pub const MAX_MODES: usize = 16;
/// The most plants the robustness set may hold (each costs three
/// eigen-solves at start-up).
pub const MAX_ROBUST_PLANTS: usize = 1000;
/// The largest config or gains file read [bytes] (1 MiB; the default
/// config is 6 kB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// The most finite elements of the structural model: `beam.length /
/// model.element_length` may not exceed it. The dense FE eigenproblem costs
/// O(n³): 500 elements take about 1.4 s of `flexlinkd` start-up on a
/// 2-core VM, 1000 about 9 s.
pub const MAX_FE_ELEMENTS: usize = 500;
/// The longest beam accepted [m].
pub const MAX_BEAM_LENGTH: f64 = 10.0;
/// `plant.watchdog_timeout` must be below this [s]: the protocol's bound
/// ([`flexlink_protocol::MAX_WATCHDOG_TIMEOUT_NS`]) in seconds.
pub const MAX_WATCHDOG_TIMEOUT: f64 = flexlink_protocol::MAX_WATCHDOG_TIMEOUT_NS as f64 * 1e-9;
/// The longest stale window `supervisor.stale_cycles / control.rate_hz`
/// accepted [s]: beyond it the laws would run on a held measurement for a
/// good part of the first mode's period (0.28 s).
pub const MAX_STALE_WINDOW: f64 = 0.1;
/// The stiffest contact accepted [N/m^1.5]. Hertz: K_e = 4/3·E*·√R, and
/// diamond on diamond at R = 1 m gives about 8·10¹¹.
pub const MAX_CONTACT_STIFFNESS: f64 = 1e12;

/// A number printed compactly for a message: plain for moderate values
/// (`0.2`, `2`, `150`), with an exponent otherwise (`1e308`, `2.5e-7`), in
/// the shortest form that reads back to the same value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compact(pub f64);

impl fmt::Display for Compact {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        let a = x.abs();
        if x == 0.0 || !x.is_finite() || (1e-4..1e6).contains(&a) {
            write!(f, "{x}")
        } else {
            write!(f, "{x:e}")
        }
    }
}

/// A limit printed to four significant digits, compactly (`0.3927`,
/// `3.2e-6`): a stability limit is a computed figure, not a typed one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compact4(pub f64);

impl fmt::Display for Compact4 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.0.abs();
        if self.0 == 0.0 || !self.0.is_finite() || (1e-3..1e6).contains(&a) {
            write!(f, "{}", Compact(sig4(self.0)))
        } else {
            write!(f, "{:.3e}", self.0)
        }
    }
}

/// `x` rounded to four significant digits.
fn sig4(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(3 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

/// Reads a text file of at most [`MAX_CONFIG_BYTES`]. Reading stops one byte
/// past the limit, so an endless file (`/dev/zero`) costs 1 MiB, not all
/// memory.
pub fn read_bounded(p: &Path) -> Result<String, ConfigError> {
    use std::io::Read;
    let io = |e: std::io::Error| ConfigError::Io {
        path: p.to_path_buf(),
        reason: e.to_string(),
    };
    let file = std::fs::File::open(p).map_err(io)?;
    let mut bytes = Vec::new();
    file.take(MAX_CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(ConfigError::TooLarge {
            path: p.to_path_buf(),
            limit: MAX_CONFIG_BYTES,
        });
    }
    String::from_utf8(bytes).map_err(|e| ConfigError::Io {
        path: p.to_path_buf(),
        reason: format!(
            "not UTF-8 text (invalid byte at offset {})",
            e.utf8_error().valid_up_to()
        ),
    })
}

fn prefix_with(e: ConfigError, prefix: &str) -> ConfigError {
    match e {
        ConfigError::Parse { key, reason } => ConfigError::Parse {
            key: format!("{prefix}.{key}"),
            reason,
        },
        other => other,
    }
}

/// Checks the shape and ranges of the flexlink profile's gains for m
/// channels: K is (1 + m) × (2 + m) and finite, every roll-off and the
/// washout positive and finite.
pub fn validate_flexlink_gains(g: &FlexlinkGains, m: usize) -> Result<(), ConfigErrors> {
    let mut v = Validator::default();
    if let Some(r) = &g.verified {
        validate_verified(&mut v, r);
    }
    if g.rate_gain.len() != 1 + m || g.rate_gain.iter().any(|r| r.len() != 2 + m) {
        v.fail(
            "flexlink_gains.rate_gain",
            &g.rate_gain,
            format!(
                "must be {}x{} (1 + channels rows: torque, each channel; 2 + channels columns: θ̇, ḟ, each v̇_ps)",
                1 + m,
                2 + m
            ),
        );
    } else if g.rate_gain.iter().flatten().any(|x| !x.is_finite()) {
        v.fail("flexlink_gains.rate_gain", &g.rate_gain, "must be finite");
    } else if let Some(x) = g
        .rate_gain
        .iter()
        .flatten()
        .find(|x| x.abs() > MAX_GAIN_ENTRY)
    {
        v.fail(
            "flexlink_gains.rate_gain",
            x,
            format!(
                "every entry must be within ±{} (SI units)",
                Compact(MAX_GAIN_ENTRY)
            ),
        );
    }
    v.positive(
        "flexlink_gains.sensor_rolloff_rad_s",
        g.sensor_rolloff_rad_s,
    );
    v.positive(
        "flexlink_gains.sensor_rolloff_damping",
        g.sensor_rolloff_damping,
    );
    v.positive(
        "flexlink_gains.torque_rolloff_rad_s",
        g.torque_rolloff_rad_s,
    );
    v.positive(
        "flexlink_gains.torque_rolloff_damping",
        g.torque_rolloff_damping,
    );
    v.positive("flexlink_gains.washout_rad_s", g.washout_rad_s);
    // The law's filters go through a matrix inverse (Tustin) and the
    // sampled loop's exponential: keep them physical.
    for (key, x) in [
        (
            "flexlink_gains.sensor_rolloff_rad_s",
            g.sensor_rolloff_rad_s,
        ),
        (
            "flexlink_gains.torque_rolloff_rad_s",
            g.torque_rolloff_rad_s,
        ),
    ] {
        v.bounded(key, x, 1.0, 1e6, "rad/s", "a roll-off corner");
    }
    for (key, x) in [
        (
            "flexlink_gains.sensor_rolloff_damping",
            g.sensor_rolloff_damping,
        ),
        (
            "flexlink_gains.torque_rolloff_damping",
            g.torque_rolloff_damping,
        ),
    ] {
        v.bounded(key, x, 1e-3, 10.0, "", "a roll-off damping ratio");
    }
    v.bounded(
        "flexlink_gains.washout_rad_s",
        g.washout_rad_s,
        1e-3,
        1e4,
        "rad/s",
        "a washout corner",
    );
    v.finish()
}

fn prefix_gains(e: ConfigError) -> ConfigError {
    match e {
        ConfigError::Parse { key, reason } => ConfigError::Parse {
            key: format!("gains.{key}"),
            reason,
        },
        other => other,
    }
}

/// Checks that G1 and G2 (square and finite since parsing) are m×m,
/// symmetric and positive semi-definite (G = 0 is allowed: it switches the
/// term off).
pub fn validate_gains(g: &Gains, m: usize) -> Result<(), ConfigErrors> {
    let mut v = Validator::default();
    for (name, mat) in [("gains.g1", &g.g1), ("gains.g2", &g.g2)] {
        if mat.channels() != m {
            v.fail(
                name,
                mat,
                format!("must be {m}x{m} (one row and column per piezo channel)"),
            );
            continue;
        }
        // Square and finite already (SquareGain).
        let dm = mat.matrix().clone();
        if dm.amax() > MAX_GAIN_ENTRY {
            v.fail(
                name,
                mat,
                format!(
                    "every entry must be within ±{} (V/V, V·s/V)",
                    Compact(MAX_GAIN_ENTRY)
                ),
            );
            continue;
        }
        let scale = dm.amax().max(f64::MIN_POSITIVE);
        if (&dm - dm.transpose()).amax() > 1e-9 * scale {
            v.fail(name, mat, "must be symmetric");
            continue;
        }
        let eig = nalgebra::SymmetricEigen::new(dm);
        let min = eig.eigenvalues.min();
        if min < -1e-9 * scale {
            v.fail(
                name,
                mat,
                format!("must be positive semi-definite (smallest eigenvalue {min:.3e})"),
            );
        }
    }
    v.finish()
}

/// Collects rule violations.
#[derive(Default)]
struct Validator(Vec<ConfigError>);

impl Validator {
    fn fail(&mut self, key: &str, value: impl fmt::Debug, rule: impl Into<String>) {
        self.0.push(ConfigError::invalid(key, value, rule));
    }
    fn finite(&mut self, key: &str, x: f64) {
        if !x.is_finite() {
            self.fail(key, x, "must be finite");
        }
    }
    fn positive(&mut self, key: &str, x: f64) {
        if !(x.is_finite() && x > 0.0) {
            self.fail(key, x, "must be > 0");
        }
    }
    fn non_negative(&mut self, key: &str, x: f64) {
        if !(x.is_finite() && x >= 0.0) {
            self.fail(key, x, "must be >= 0");
        }
    }
    fn finite_nonzero(&mut self, key: &str, x: f64) {
        if !(x.is_finite() && x != 0.0) {
            self.fail(key, x, "must be finite and non-zero");
        }
    }
    /// `x` in [lo, hi] (`unit`, `what` for the message), unless an earlier
    /// rule already refused `key`.
    fn bounded(&mut self, key: &str, x: f64, lo: f64, hi: f64, unit: &str, what: &str) {
        if self.0.iter().any(|e| e.key() == key) || (x.is_finite() && x >= lo && x <= hi) {
            return;
        }
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        self.fail(
            key,
            x,
            format!(
                "must be in [{}, {}]{unit} ({what})",
                Compact(lo),
                Compact(hi)
            ),
        );
    }
    fn range(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.fail(key, x, format!("must be in [{lo}, {hi}]"));
        }
    }
    fn finish(self) -> Result<(), ConfigErrors> {
        if self.0.is_empty() {
            Ok(())
        } else {
            Err(ConfigErrors(self.0))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(edit: impl Fn(&mut toml::Table)) -> Result<Config, ConfigErrors> {
        let mut t: toml::Table = DEFAULT_TOML.parse().unwrap();
        edit(&mut t);
        Config::from_toml(&toml::to_string(&t).unwrap())
    }

    fn set(t: &mut toml::Table, path: &str, v: toml::Value) {
        let mut parts: Vec<&str> = path.split('.').collect();
        let last = parts.pop().unwrap();
        let mut cur = t;
        for p in parts {
            cur = cur.get_mut(p).unwrap().as_table_mut().unwrap();
        }
        cur.insert(last.into(), v);
    }

    fn first_key(r: Result<Config, ConfigErrors>) -> (String, String) {
        let e = r.expect_err("config should be rejected");
        (e.0[0].key().to_string(), e.0[0].to_string())
    }

    #[test]
    fn default_is_valid() {
        let loaded = Config::load(None).unwrap();
        assert_eq!(loaded.config.channels(), 4);
        assert_eq!(loaded.config.design.modes, 4);
        assert_eq!(loaded.config.plant.modes, 8);
    }

    #[test]
    fn modal_damping_is_one_ratio_or_one_per_mode() {
        let per_mode = with(|t| {
            set(
                t,
                "model.modal_damping",
                toml::Value::Array(vec![toml::Value::Float(0.004), toml::Value::Float(0.002)]),
            )
        })
        .unwrap();
        let z = &per_mode.model.modal_damping;
        assert_eq!([z.of(0), z.of(1), z.of(7)], [0.004, 0.002, 0.002]);
        assert_eq!(z.min_of_first(8), 0.002);
        assert_eq!(z.scaled(2.0).of(0), 0.008);
        let model = crate::model::StructuralModel::build(
            &per_mode,
            &crate::model::ModelOptions {
                modes: 3,
                with_plates: true,
                element_length: None,
            },
        )
        .unwrap();
        assert_eq!(model.zeta.as_slice(), [0.004, 0.002, 0.002]);
        // It reads back as written.
        let text = toml::to_string(&per_mode).unwrap();
        assert_eq!(Config::from_toml(&text).unwrap().model.modal_damping, *z);
        let one = Config::embedded_default().unwrap();
        assert_eq!(one.model.modal_damping, ModalDamping::Uniform(0.01));
    }

    #[test]
    fn message_names_key_value_and_rule() {
        let (key, msg) = first_key(with(|t| set(t, "beam.length", toml::Value::Float(-0.5))));
        assert_eq!(key, "beam.length");
        assert_eq!(msg, "beam.length = -0.5: must be > 0");
    }

    #[test]
    fn invalid_configs_name_their_key() {
        use toml::Value::*;
        let cases: Vec<(&str, toml::Value, &str)> = vec![
            ("beam.thickness", Float(0.0), "beam.thickness"),
            ("beam.length", String("long".into()), "beam.length"),
            ("hub.inertia", Float(f64::NAN), "hub.inertia"),
            ("contact.stiffness", Integer(-1), "contact.stiffness"),
            ("model.modal_damping", Float(1.5), "model.modal_damping"),
            (
                "model.modal_damping",
                Array(vec![Float(0.004), Float(-0.1)]),
                "model.modal_damping[1]",
            ),
            ("model.modal_damping", Array(vec![]), "model.modal_damping"),
            ("piezo.material.d31", Float(-1e-9), "piezo.material.d31"),
            ("control.rate_hz", Float(1e6), "control.rate_hz"),
            (
                "control.piezo.derivative_cutoff_hz",
                Float(6000.0),
                "control.piezo.derivative_cutoff_hz",
            ),
            ("design.modes", Integer(5), "design.zeta_desired"),
            ("plant.modes", Integer(0), "plant.modes"),
            ("rt.priority", Integer(120), "rt.priority"),
            ("rt.preflight", String("maybe".into()), "rt.preflight"),
            ("rt.preflight_seconds", Float(0.0), "rt.preflight_seconds"),
            (
                "rt.housekeeping_cpus",
                Array(vec![Integer(5000)]),
                "rt.housekeeping_cpus",
            ),
            ("ipc.prefix", String("bad prefix".into()), "ipc.prefix"),
            (
                "supervisor.force_limit",
                Float(1.0),
                "supervisor.force_limit",
            ),
            ("beam.colour", String("red".into()), "beam.colour"),
        ];
        for (path, value, expect) in cases {
            let (key, msg) = first_key(with(|t| set(t, path, value.clone())));
            assert_eq!(key, expect, "{path}: {msg}");
            assert!(msg.contains(expect), "{msg}");
        }
    }

    #[test]
    fn stations_rules() {
        use toml::Value::*;
        let arr = |v: &[f64]| Array(v.iter().map(|&x| Float(x)).collect());
        let (key, _) = first_key(with(|t| set(t, "piezo.stations", arr(&[0.0, 0.05]))));
        assert_eq!(key, "piezo.stations");
        let (key, _) = first_key(with(|t| set(t, "piezo.stations", arr(&[0.0, 0.45]))));
        assert_eq!(key, "piezo.stations[1]");
    }

    #[test]
    fn missing_key_is_named() {
        let text = DEFAULT_TOML.replace("flexural_rigidity", "#flexural_rigidity");
        let e = Config::from_toml(&text).unwrap_err();
        assert_eq!(e.0[0].key(), "beam.flexural_rigidity", "{e}");
    }

    #[test]
    fn gains_must_be_spd() {
        let g = Gains {
            source: "t".into(),
            g1: vec![vec![1.0, 2.0], vec![2.0, 1.0]].try_into().unwrap(),
            g2: SquareGain::diagonal(2, 0.0),
        };
        let e = validate_gains(&g, 2).unwrap_err();
        assert_eq!(e.0[0].key(), "gains.g1");
        assert!(e.to_string().contains("positive semi-definite"), "{e}");
        let g = Gains {
            source: "t".into(),
            g1: SquareGain::diagonal(1, 1.0),
            g2: SquareGain::diagonal(1, 1.0),
        };
        let e = validate_gains(&g, 2).unwrap_err();
        assert!(e.to_string().contains("must be 2x2"), "{e}");
        // An error shows the rows, not the DMatrix's storage.
        assert!(e.to_string().contains("[[1.0]]"), "{e}");
    }

    #[test]
    fn gain_matrices_are_checked_square_and_finite_when_parsed() {
        let ragged = "source = \"t\"\ng1 = [[1.0, 0.0], [0.0]]\ng2 = [[0.0, 0.0], [0.0, 0.0]]\n";
        let e = parse_toml::<Gains>(ragged).unwrap_err();
        assert_eq!(e.key(), "g1", "{e}");
        assert!(e.to_string().contains("row 2 with 1 entries"), "{e}");
        let e = SquareGain::new(nalgebra::DMatrix::from_row_slice(
            2,
            2,
            &[1.0, 0.0, f64::NAN, 1.0],
        ))
        .unwrap_err();
        assert!(e.contains("row 2 column 1"), "{e}");
        assert!(SquareGain::new(nalgebra::DMatrix::zeros(2, 3)).is_err());
        // Written back as rows, and read again to the same matrices.
        let g = parse_toml::<Gains>(DEFAULT_GAINS_TOML).unwrap();
        let again = parse_toml::<Gains>(&toml::to_string(&g).unwrap()).unwrap();
        assert_eq!(g, again);
        assert_eq!(g.g1.channels(), 4);
    }

    #[test]
    fn process_protecting_bounds_name_their_key() {
        use toml::Value::*;
        let cases: Vec<(&str, toml::Value, &str, &str)> = vec![
            (
                "plant.watchdog_timeout",
                Float(0.01),
                "plant.watchdog_timeout",
                "< 0.01 s",
            ),
            (
                "plant.watchdog_timeout",
                Float(1e300),
                "plant.watchdog_timeout",
                "1e300",
            ),
            (
                "plant.watchdog_timeout",
                Float(0.0),
                "plant.watchdog_timeout",
                "> 0",
            ),
            ("beam.length", Float(1e308), "beam.length", "1e308"),
            (
                "model.element_length",
                Float(1e-7),
                "model.element_length",
                "500 finite elements",
            ),
            (
                "model.element_length",
                Float(2e-4),
                "model.element_length",
                "2500 elements",
            ),
            (
                "contact.stiffness",
                Float(1e308),
                "contact.stiffness",
                "1e308",
            ),
            (
                "supervisor.stale_cycles",
                Integer(4_294_967_295),
                "supervisor.stale_cycles",
                "<= 1000",
            ),
            ("rt.cpu", Integer(5000), "rt.cpu", "< 1024"),
        ];
        for (path, value, key, text) in cases {
            let e = with(|t| set(t, path, value.clone())).expect_err(path);
            assert_eq!(e.0[0].key(), key, "{path}: {e}");
            assert!(e.to_string().contains(text), "{path}: {e}");
            // A value never takes more room than its shortest form.
            assert!(e.to_string().len() < 200, "{path}: {e}");
        }
        // The largest accepted values pass.
        assert!(with(|t| set(t, "plant.watchdog_timeout", Float(0.00999))).is_ok());
        assert!(with(|t| set(t, "supervisor.stale_cycles", Integer(1000))).is_ok());
        assert!(with(|t| set(t, "model.element_length", Float(1e-3))).is_ok());
        assert!(with(|t| set(t, "model.element_length", Float(9.9e-4))).is_err());
        assert!(with(|t| set(t, "rt.cpu", Integer(1023))).is_ok());
    }

    #[test]
    fn syntax_errors_give_the_place_but_never_the_text() {
        let secret = "x = [\nroot:x:0:0:secret\n";
        let e = parse_toml::<Gains>(secret).unwrap_err();
        let msg = e.to_string();
        assert!(!msg.contains("root") && !msg.contains("secret"), "{msg}");
        assert!(msg.contains("line 2"), "{msg}");
        match e {
            ConfigError::Syntax { line, column, .. } => assert!(line == 2 && column >= 1),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn files_are_read_only_up_to_the_limit() {
        let e = Config::from_file(Path::new("/dev/zero")).unwrap_err();
        assert!(
            matches!(&e.0[0], ConfigError::TooLarge { limit, .. } if *limit == MAX_CONFIG_BYTES),
            "{e}"
        );
        assert!(e.to_string().contains("/dev/zero"), "{e}");
    }

    #[test]
    fn compact_numbers() {
        for (x, s) in [
            (1e308, "1e308"),
            (0.2, "0.2"),
            (2.0, "2"),
            (-150.5, "-150.5"),
            (2.5e-7, "2.5e-7"),
            (0.0, "0"),
            (f64::NAN, "NaN"),
        ] {
            assert_eq!(Compact(x).to_string(), s);
        }
    }

    #[test]
    fn garbage_never_panics() {
        for text in [
            "",
            "[[[",
            "beam = 3",
            "beam.length = 'x'",
            "\u{0}",
            "[beam]\nlength = inf",
        ] {
            assert!(Config::from_toml(text).is_err());
        }
    }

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
