//! The bounds that protect the processes and the physical range of every
//! key that reaches a matrix function (see "Bounds that protect the
//! processes" in the module docs of [`crate::config`]). Each is written
//! once here; the rules of the sections and their users read them.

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

/// The most control periods `supervisor.readback.window` may span (the
/// loop keeps that many commands, without allocating).
pub const MAX_READBACK_WINDOW: usize = 64;
