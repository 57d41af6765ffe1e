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
//! Values in messages are printed compactly ([`Compact`], in [`format`]:
//! `1e308`, not 309 digits), so that a reason still fits the 160-byte
//! operator reply.
//!
//! # Layout
//! One module per section of the file, each with its schema and its rules
//! (`validate_*`: the rules first, then the physical ranges, so that a key
//! an earlier rule refused is not reported twice): [`link`] (`[beam]`,
//! `[hub]`, `[tip]`, `[contact]`), [`piezo`], [`model`], [`scenario`],
//! [`control`], [`supervisor`], [`design`] (and `[robustness]`), [`plant`],
//! [`rt`] (and `[ipc]`), [`identify`] (and `[identified]`); the gains files in
//! [`gains`]; the bounds in [`bounds`], the errors in [`error`], the number
//! formatting of every message in [`format`].

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use flexlink_protocol::rt::affinity::MAX_CPUS;
use flexlink_protocol::{MAX_CHANNELS, MAX_RATE_HZ, MIN_RATE_HZ, ServiceNames};

pub mod bounds;
pub mod control;
pub mod design;
pub mod error;
pub mod format;
pub mod gains;
pub mod identify;
pub mod link;
pub mod model;
pub mod piezo;
pub mod plant;
pub mod rt;
pub mod scenario;
pub mod supervisor;
mod validator;

pub use bounds::{
    MAX_AMPLIFIER_BANDWIDTH_HZ, MAX_ANGLE, MAX_ANGULAR_RATE, MAX_BAND_RAD_S, MAX_BEAM_LENGTH,
    MAX_CONFIG_BYTES, MAX_CONTACT_STIFFNESS, MAX_DESIGN_STARTS, MAX_DURATION, MAX_FE_ELEMENTS,
    MAX_FORCE, MAX_GAIN_ENTRY, MAX_INERTIA, MAX_JOINT_GAIN, MAX_KPF, MAX_MODES,
    MAX_READBACK_WINDOW, MAX_ROBUST_PLANTS, MAX_STALE_WINDOW, MAX_TIP_MASS, MAX_TIP_SPEED,
    MAX_TORQUE, MAX_VOLTAGE, MAX_VOLTAGE_REQUEST, MAX_WATCHDOG_TIMEOUT, MIN_BEAM_LENGTH,
    MIN_CONTACT_STIFFNESS, MIN_DIMENSION, MIN_ENCODER_RESOLUTION, MIN_FORCE, MIN_ROBUST_SCALE,
    MIN_TORQUE, MIN_VOLTAGE,
};
pub use control::{
    ApproachConfig, ControlConfig, FlexlinkLawConfig, ForceConfig, LimitsConfig, PiezoLawConfig,
    Profile,
};
pub use design::{DesignConfig, RobustDesignConfig, RobustnessConfig};
pub use error::{ConfigError, ConfigErrors, parse_toml, read_bounded};
pub use format::{Compact, Compact4};
pub use gains::{
    FlexlinkGains, Gains, MAX_VERIFIED_VALUE, SquareGain, VerifiedRanges, validate_flexlink_gains,
    validate_gains,
};
pub use identify::{
    IdentifiedChannel, IdentifiedConfig, IdentifiedParameter, IdentifyConfig, MAX_IDENTIFIED_VALUE,
};
pub use link::{BeamConfig, ContactConfig, HubConfig, TipConfig};
pub use model::{MAX_DAMPING_ENTRIES, ModalDamping, ModelConfig};
pub use piezo::{PiezoConfig, PiezoMaterial, PlateGeometry};
pub use plant::{PlantConfig, SensorNoiseConfig};
pub use rt::{
    DEFAULT_PREFLIGHT_SECONDS, IpcConfig, MAX_PREFLIGHT_SECONDS, PreflightMode, RtConfig,
};
pub use scenario::ScenarioConfig;
pub use supervisor::{HealthConfig, ReadbackConfig, SupervisorConfig};

use error::prefix_with;
use gains::prefix_gains;
use validator::Validator;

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

    /// Checks every rule and returns all violations at once, section by
    /// section in the order of the file (each section's rules, then its
    /// physical ranges; the rules that join sections sit with the key they
    /// name).
    pub fn validate(&self) -> Result<(), ConfigErrors> {
        let mut v = Validator::default();
        link::validate_link(self, &mut v);
        piezo::validate_piezo(self, &mut v);
        model::validate_model(self, &mut v);
        scenario::validate_scenario(self, &mut v);
        control::validate_control(self, &mut v);
        supervisor::validate_supervisor(self, &mut v);
        design::validate_design(self, &mut v);
        design::validate_robustness(self, &mut v);
        plant::validate_plant(self, &mut v);
        identify::validate_identified_section(self, &mut v);
        rt::validate_rt(self, &mut v);
        identify::validate_identify(self, &mut v);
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

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn with(edit: impl Fn(&mut toml::Table)) -> Result<Config, ConfigErrors> {
        let mut t: toml::Table = DEFAULT_TOML.parse().unwrap();
        edit(&mut t);
        Config::from_toml(&toml::to_string(&t).unwrap())
    }

    pub(crate) fn set(t: &mut toml::Table, path: &str, v: toml::Value) {
        let mut parts: Vec<&str> = path.split('.').collect();
        let last = parts.pop().unwrap();
        let mut cur = t;
        for p in parts {
            cur = cur.get_mut(p).unwrap().as_table_mut().unwrap();
        }
        cur.insert(last.into(), v);
    }

    pub(crate) fn first_key(r: Result<Config, ConfigErrors>) -> (String, String) {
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
}
