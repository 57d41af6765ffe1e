//! `[beam]`, `[hub]`, `[tip]` and `[contact]`: the flexible link, its joint,
//! the tip mass and the surface, and their rules.

use serde::{Deserialize, Serialize};

use super::*;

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

/// The rules of the link, the joint, the tip and the contact, then their
/// physical ranges.
pub(super) fn validate_link(cfg: &Config, v: &mut Validator) {
    let b = &cfg.beam;
    v.positive("beam.length", b.length);
    if b.length > MAX_BEAM_LENGTH {
        v.fail(
            "beam.length",
            b.length,
            format!("must be <= {MAX_BEAM_LENGTH} m (a lab link; the FE model is sized for it)"),
        );
    }
    v.positive("beam.thickness", b.thickness);
    v.positive("beam.width", b.width);
    v.positive("beam.flexural_rigidity", b.flexural_rigidity);
    v.positive("beam.mass_per_length", b.mass_per_length);
    v.positive("hub.inertia", cfg.hub.inertia);
    v.non_negative("hub.damping", cfg.hub.damping);
    v.non_negative("hub.radius", cfg.hub.radius);
    v.non_negative("tip.mass", cfg.tip.mass);
    v.non_negative("tip.inertia", cfg.tip.inertia);
    v.positive("contact.stiffness", cfg.contact.stiffness);
    let e = cfg.contact.restitution;
    if !(e.is_finite() && e > 0.0 && e <= 1.0) {
        v.fail("contact.restitution", e, "must be in (0, 1]");
    }
    if cfg.contact.stiffness > MAX_CONTACT_STIFFNESS {
        v.fail(
            "contact.stiffness",
            cfg.contact.stiffness,
            format!(
                "must be <= {} N/m^1.5 (stiffer than any real contact)",
                Compact(MAX_CONTACT_STIFFNESS)
            ),
        );
    }
    v.range("hub.coulomb_friction", cfg.hub.coulomb_friction, 0.0, 1e4);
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
}
