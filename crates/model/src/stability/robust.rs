//! The robustness set: every plant the gains must keep stable, and the
//! report of how they fare on each, free and in contact.
//!
//! A real link has every mode, its sensors are not exactly Eq. 7, its
//! contact and tip are known to ±20 % at best, and every converter and
//! amplifier adds delay. A gain set that is stable on the one nominal model
//! may not be on the arm. So the gains are judged on a set of plants, the
//! full product of the `[robustness]` axes of the config (by default
//! 3 mode counts × 2 sensors × 3 tip masses × 3 delays = 54 plants, each
//! in contact at 3 contact stiffnesses, in free approach and in flight:
//! 270 closed loops), each analysed exactly by
//! [`super::closed_loop`].
//!
//! Building the set costs one finite-element solve per tip mass (the
//! assumed modes of the largest mode count are computed once and
//! truncated, which is exact: the N-mode model is the first N FE modes).

use core::fmt;

use serde::Serialize;

use super::closed_loop::{
    ControllerMatrices, LoopError, LoopPoles, PlantCase, Regime, SampledPlant,
    linearised_contact_stiffness, poles,
};
use crate::config::Config;
use crate::model::{ModelError, ModelOptions, StructuralModel};

/// One plant of the set, described by its deviations from the config.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlantVariant {
    /// Plant modes N.
    pub modes: usize,
    /// The exact sensor matrix instead of Eq. 7.
    pub exact_sensor: bool,
    /// K_e relative to `contact.stiffness` [-].
    pub contact_stiffness_scale: f64,
    /// Tip mass relative to `tip.mass` [-].
    pub tip_mass_scale: f64,
    /// Extra output delay in control periods [-].
    pub output_delay_periods: f64,
    /// Open-loop modal damping relative to `model.modal_damping` [-].
    pub modal_damping_scale: f64,
    /// E_b·I_b relative to `beam.flexural_rigidity` [-].
    pub flexural_rigidity_scale: f64,
}

impl fmt::Display for PlantVariant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} modes, {} sensor, K_e x{}, tip x{}, delay {} T",
            self.modes,
            if self.exact_sensor { "exact" } else { "Eq. 7" },
            self.contact_stiffness_scale,
            self.tip_mass_scale,
            self.output_delay_periods
        )?;
        if self.modal_damping_scale != 1.0 {
            write!(f, ", damping x{}", self.modal_damping_scale)?;
        }
        if self.flexural_rigidity_scale != 1.0 {
            write!(f, ", EI x{}", self.flexural_rigidity_scale)?;
        }
        Ok(())
    }
}

/// Why the set could not be built or analysed.
#[derive(Debug, Clone, PartialEq)]
pub enum RobustError {
    /// A structural model failed.
    Model(ModelError),
    /// A loop could not be analysed.
    Loop {
        /// Which plant, regime and operating point, with the config keys
        /// that set it (e.g. `control.force.desired = 1e100 N`).
        at: String,
        /// What went wrong.
        error: LoopError,
    },
    /// The K_pf table could not be built.
    Margin(super::force_margin::MarginError),
}

impl fmt::Display for RobustError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Model(e) => write!(
                f,
                "robustness set model (the link of beam.*, hub.*, tip.*, piezo.*, plant.modes, \
                 robustness.modes, robustness.tip_mass_scale): {e}"
            ),
            Self::Loop { at, error } => write!(f, "robustness set loop: {at}: {error}"),
            Self::Margin(e) => write!(f, "K_pf limit table: {e}"),
        }
    }
}

impl std::error::Error for RobustError {}

/// Where a loop was analysed, with the config keys that set its operating
/// point, for [`RobustError::Loop`].
fn loop_at(variant: &PlantVariant, regime: Regime, cfg: &Config, force: (&str, f64)) -> String {
    use crate::config::Compact4;
    match regime {
        Regime::Contact { stiffness, .. } => format!(
            "{variant}, contact loop at {} = {} N on contact.stiffness = {} N/m^1.5 x{} \
             (k_c = {} N/m)",
            force.0,
            Compact4(force.1),
            Compact4(cfg.contact.stiffness),
            variant.contact_stiffness_scale,
            Compact4(stiffness)
        ),
        Regime::Approach { kp, kd } => format!(
            "{variant}, approach loop (control.approach.kp = {}, control.approach.kd = {})",
            Compact4(kp),
            Compact4(kd)
        ),
        Regime::Flight => format!("{variant}, flight loop"),
    }
}

/// [`regime_poles`] of `p` sampled for `regime`, an error saying where.
fn analyse(
    p: &RobustPlant,
    regime: Regime,
    ctl: &ControllerMatrices,
    cfg: &Config,
    force: (&str, f64),
) -> Result<LoopPoles, RobustError> {
    p.case
        .sample(regime, cfg.period())
        .and_then(|s| regime_poles(&s, ctl))
        .map_err(|error| RobustError::Loop {
            at: loop_at(&p.variant, regime, cfg, force),
            error,
        })
}

/// A plant of the set, ready to be sampled.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustPlant {
    /// What it is.
    pub variant: PlantVariant,
    /// The plant.
    pub case: PlantCase,
    /// k_c at the configured f_d for this variant's K_e [N/m].
    pub contact_stiffness: f64,
    /// The damping margin its poles must keep ([`required_damping`]) [-].
    pub min_damping: f64,
}

/// The joint-side parameters every regime needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointParams {
    /// Approach PD K_p [N·m/rad].
    pub kp: f64,
    /// Approach PD K_d [N·m·s/rad].
    pub kd: f64,
    /// ℓ = r_h + L [m].
    pub lever: f64,
    /// K_pf [-].
    pub kpf: f64,
}

impl JointParams {
    /// From `control.approach`, the lever and `control.force.kpf`.
    pub fn from_config(cfg: &Config) -> Self {
        Self {
            kp: cfg.control.approach.kp,
            kd: cfg.control.approach.kd,
            lever: cfg.hub.radius + cfg.beam.length,
            kpf: cfg.control.force.kpf,
        }
    }

    /// The three regimes for a plant with contact stiffness `k_c`.
    pub fn regimes(&self, k_c: f64) -> [Regime; 3] {
        [
            Regime::Approach {
                kp: self.kp,
                kd: self.kd,
            },
            Regime::Contact {
                stiffness: k_c,
                lever: self.lever,
                kpf: self.kpf,
            },
            Regime::Flight,
        ]
    }
}

fn sensor_of(model: &StructuralModel, exact: bool) -> nalgebra::DMatrix<f64> {
    if exact {
        model.sensor_exact.clone()
    } else {
        model.bp.transpose() * model.alpha
    }
}

/// The plant the config itself describes (`plant.modes`,
/// `plant.exact_sensor`, `plant.output_delay`, `contact.stiffness`,
/// `tip.mass`).
pub fn configured_plant(cfg: &Config) -> Result<RobustPlant, RobustError> {
    let model = StructuralModel::plant(cfg).map_err(RobustError::Model)?;
    let period = cfg.period();
    let variant = PlantVariant {
        modes: cfg.plant.modes,
        exact_sensor: cfg.plant.exact_sensor,
        contact_stiffness_scale: 1.0,
        tip_mass_scale: 1.0,
        output_delay_periods: cfg.plant.output_delay / period,
        modal_damping_scale: 1.0,
        flexural_rigidity_scale: 1.0,
    };
    Ok(RobustPlant {
        variant,
        min_damping: required_damping(cfg, &variant),
        contact_stiffness: linearised_contact_stiffness(
            cfg.contact.stiffness,
            cfg.control.force.desired,
        ),
        case: PlantCase {
            sensor: sensor_of(&model, cfg.plant.exact_sensor),
            model,
            amplifier_bandwidth_hz: cfg.plant.amplifier_bandwidth_hz,
            output_delay: cfg.plant.output_delay,
        },
    })
}

/// Every plant of the `[robustness]` product.
pub fn robustness_set(cfg: &Config) -> Result<Vec<RobustPlant>, RobustError> {
    let r = &cfg.robustness;
    let period = cfg.period();
    let max_modes = r.modes.iter().copied().max().unwrap_or(cfg.plant.modes);
    let mut out = Vec::new();
    let structure = r.tip_mass_scale.iter().flat_map(|&tip| {
        r.modal_damping_scale.iter().flat_map(move |&zs| {
            r.flexural_rigidity_scale
                .iter()
                .map(move |&ei| (tip, zs, ei))
        })
    });
    for (tip, zs, ei) in structure {
        let mut c = cfg.clone();
        c.tip.mass *= tip;
        c.model.modal_damping = c.model.modal_damping.scaled(zs);
        c.beam.flexural_rigidity *= ei;
        let full = StructuralModel::build(
            &c,
            &ModelOptions {
                modes: max_modes,
                with_plates: true,
                element_length: None,
            },
        )
        .map_err(RobustError::Model)?;
        for &modes in &r.modes {
            let model = full.truncated(modes);
            for &exact in &r.exact_sensor {
                for &delay in &r.output_delay_periods {
                    for &ke in &r.contact_stiffness_scale {
                        let variant = PlantVariant {
                            modes,
                            exact_sensor: exact,
                            contact_stiffness_scale: ke,
                            tip_mass_scale: tip,
                            output_delay_periods: delay,
                            modal_damping_scale: zs,
                            flexural_rigidity_scale: ei,
                        };
                        out.push(RobustPlant {
                            variant,
                            min_damping: required_damping(cfg, &variant),
                            contact_stiffness: linearised_contact_stiffness(
                                cfg.contact.stiffness * ke,
                                cfg.control.force.desired,
                            ),
                            case: PlantCase {
                                sensor: sensor_of(&model, exact),
                                model: model.clone(),
                                amplifier_bandwidth_hz: cfg.plant.amplifier_bandwidth_hz,
                                output_delay: delay * period,
                            },
                        });
                    }
                }
            }
        }
    }
    Ok(out)
}

/// The share of a plant's own structural damping that its closed-loop
/// poles must keep at least, where that is less than
/// `robustness.min_damping`.
pub const STRUCTURAL_SHARE: f64 = 0.5;

/// The damping margin every pole of `variant` must keep:
/// min(`robustness.min_damping`, [`STRUCTURAL_SHARE`]·ζ_s), ζ_s its
/// open-loop modal damping (`model.modal_damping` × its scale, the least
/// of the plant's modes when it is given per mode).
///
/// A mode the loop can barely reach (a high mode, far from the plates'
/// authority) keeps about its open-loop ζ_s whatever the gains; a margin
/// above that is infeasible, not conservative (a plant at ζ_s = 0.2 % can
/// never give ζ ≥ 0.5 %). So the margin is capped at half the structure's
/// own: the loop may take at most half of a mode's damping away, and never
/// make it unstable. On the default set (ζ_s = 1 %) this is the configured
/// 0.5 % unchanged.
pub fn required_damping(cfg: &Config, variant: &PlantVariant) -> f64 {
    let zs = cfg.model.modal_damping.min_of_first(variant.modes) * variant.modal_damping_scale;
    cfg.robustness.min_damping.min(STRUCTURAL_SHARE * zs)
}

/// The verdict on one plant in one regime.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegimeVerdict {
    /// "approach", "contact" or "flight".
    pub regime: &'static str,
    /// Spectral radius of the closed loop [-] (< 1: stable). In flight the
    /// joint angle is a pure integrator (nothing feeds it back), a pole at
    /// exactly z = 1 that is left out.
    pub radius: f64,
    /// Smallest damping ratio of any oscillatory closed-loop pole [-].
    pub min_damping: f64,
    /// Its frequency [rad/s].
    pub min_damping_omega: f64,
}

/// The verdict on one plant of the set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantVerdict {
    /// The plant.
    pub plant: PlantVariant,
    /// The damping margin this plant's poles must keep
    /// ([`required_damping`]) [-].
    pub min_damping_required: f64,
    /// Approach, contact, flight.
    pub regimes: Vec<RegimeVerdict>,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobustnessReport {
    /// `robustness.min_damping`: the margin every pole must keep [-].
    pub min_damping_required: f64,
    /// The configured plant first, then the set.
    pub plants: Vec<PlantVerdict>,
}

impl RobustnessReport {
    /// Plants (with regime) whose loop is unstable.
    pub fn unstable(&self) -> impl Iterator<Item = (&PlantVariant, &RegimeVerdict)> {
        self.plants
            .iter()
            .flat_map(|p| p.regimes.iter().map(move |r| (&p.plant, r)))
            .filter(|(_, r)| r.radius >= 1.0)
    }

    /// Plants (with regime) below the damping margin.
    pub fn below_margin(&self) -> impl Iterator<Item = (&PlantVariant, &RegimeVerdict)> {
        self.plants
            .iter()
            .flat_map(|p| {
                p.regimes
                    .iter()
                    .map(move |r| (&p.plant, r, p.min_damping_required))
            })
            .filter(|(_, r, z)| r.radius >= 1.0 || r.min_damping < *z)
            .map(|(p, r, _)| (p, r))
    }

    /// The worst (largest) radius and the worst (smallest) damping.
    pub fn worst(&self) -> (f64, f64) {
        self.plants
            .iter()
            .flat_map(|p| p.regimes.iter())
            .fold((0.0, f64::INFINITY), |(r, z), v| {
                (r.max(v.radius), z.min(v.min_damping))
            })
    }
}

/// The poles of `plant` under `ctl` in `regime`, with the flight
/// integrator removed (see [`RegimeVerdict::radius`]).
pub fn regime_poles(
    sampled: &SampledPlant,
    ctl: &ControllerMatrices,
) -> Result<LoopPoles, LoopError> {
    let mut p = poles(sampled, ctl)?;
    if sampled.regime == Regime::Flight
        && let Some(i) = p
            .poles
            .iter()
            .position(|q| (q.z - nalgebra::Complex::new(1.0, 0.0)).norm() < 1e-7)
    {
        p.poles.swap_remove(i);
    }
    Ok(p)
}

fn verdict(poles: &LoopPoles, regime: Regime) -> RegimeVerdict {
    let least = poles.least_damped((0.0, f64::INFINITY));
    RegimeVerdict {
        regime: regime.name(),
        radius: poles.radius(),
        min_damping: least.map_or(1.0, |p| p.zeta),
        min_damping_omega: least.map_or(0.0, |p| p.omega),
    }
}

/// Analyses `ctl` on the configured plant and every plant of the set.
///
/// Contact variants that differ only in K_e share their free-motion
/// verdicts; each is still listed with all three regimes.
pub fn robustness_report(
    cfg: &Config,
    ctl: &ControllerMatrices,
) -> Result<RobustnessReport, RobustError> {
    let mut plants = vec![configured_plant(cfg)?];
    plants.extend(robustness_set(cfg)?);
    report_on(cfg, ctl, &plants)
}

/// Analyses `ctl` on the configured plant alone (a report whose only plant
/// is `plants[0]` of [`robustness_report`]): the start-up check of gains
/// whose verified ranges hold the configured plant
/// ([`super::verified`]).
pub fn configured_report(
    cfg: &Config,
    ctl: &ControllerMatrices,
) -> Result<RobustnessReport, RobustError> {
    report_on(cfg, ctl, &[configured_plant(cfg)?])
}

fn report_on(
    cfg: &Config,
    ctl: &ControllerMatrices,
    plants: &[RobustPlant],
) -> Result<RobustnessReport, RobustError> {
    let joint = JointParams::from_config(cfg);
    let f_d = ("control.force.desired", cfg.control.force.desired);
    let mut out = Vec::with_capacity(plants.len());
    let mut free_cache: Option<(PlantVariant, [RegimeVerdict; 2])> = None;
    for p in plants {
        let [approach, contact, flight] = joint.regimes(p.contact_stiffness);
        let key = PlantVariant {
            contact_stiffness_scale: 1.0,
            ..p.variant
        };
        let free = match &free_cache {
            Some((k, v)) if *k == key => v.clone(),
            _ => {
                let a = analyse(p, approach, ctl, cfg, f_d)?;
                let f = analyse(p, flight, ctl, cfg, f_d)?;
                let v = [verdict(&a, approach), verdict(&f, flight)];
                free_cache = Some((key, v.clone()));
                v
            }
        };
        let c = analyse(p, contact, ctl, cfg, f_d)?;
        let [a, f] = free;
        out.push(PlantVerdict {
            plant: p.variant,
            min_damping_required: required_damping(cfg, &p.variant),
            regimes: vec![a, verdict(&c, contact), f],
        });
    }
    Ok(RobustnessReport {
        min_damping_required: cfg.robustness.min_damping,
        plants: out,
    })
}

/// The largest K_pf for which the contact loop of the configured plant,
/// with `ctl` in it, stays stable, at `points` forces f_d spread
/// geometrically over [`lo`, `hi`] N (bisection on the spectral radius,
/// K_pf ∈ [0, 10]). The flexlink profile's counterpart of
/// [`super::force_margin::kpf_limits`]: it is what the live `set kpf` and
/// `set f_d` are checked against.
pub fn sampled_kpf_limits(
    cfg: &Config,
    ctl: &ControllerMatrices,
    lo: f64,
    hi: f64,
    points: usize,
) -> Result<super::force_margin::KpfLimits, RobustError> {
    let plant = configured_plant(cfg)?;
    let joint = JointParams::from_config(cfg);
    let n = points.max(2);
    let mut table = Vec::with_capacity(n);
    for i in 0..n {
        let f_d = lo * (hi / lo).powf(i as f64 / (n - 1) as f64);
        let k_c = linearised_contact_stiffness(cfg.contact.stiffness, f_d);
        let stable = |kpf: f64| -> Result<bool, RobustError> {
            let reg = Regime::Contact {
                stiffness: k_c,
                lever: joint.lever,
                kpf,
            };
            // The table spans control.force.contact_threshold to
            // supervisor.force_limit.
            let at = "the K_pf table's force (control.force.contact_threshold to supervisor.force_limit)";
            let poles = analyse(&plant, reg, ctl, cfg, (at, f_d))?;
            Ok(poles.radius() < 1.0)
        };
        let limit = if !stable(0.0)? {
            0.0
        } else if stable(KPF_SEARCH_MAX)? {
            KPF_SEARCH_MAX
        } else {
            let (mut a, mut b) = (0.0, KPF_SEARCH_MAX);
            for _ in 0..30 {
                let mid = 0.5 * (a + b);
                if stable(mid)? { a = mid } else { b = mid }
            }
            a
        };
        table.push((f_d, limit));
    }
    super::force_margin::KpfLimits::from_points(&table).map_err(RobustError::Margin)
}

/// The largest K_pf [`sampled_kpf_limits`] searches [-].
pub const KPF_SEARCH_MAX: f64 = 10.0;
