//! The paper's Figs. 2 and 3: why joint damping cannot do the job alone on
//! a very flexible link (`flexlink analyze joint-damping`).
//!
//! The simplified model of Fig. 2 is two masses: m₁, the arm on the joint
//! side, with the joint damping B₁ to ground; m₂, the tip, tied to m₁ by
//! the manipulator stiffness K_m and to the surface by the contact
//! stiffness K_e:
//!
//! ```text
//! m₁ ẍ₁ + B₁ ẋ₁ + K_m (x₁ − x₂)        = 0
//! m₂ ẍ₂ + K_m (x₂ − x₁) + K_e x₂        = 0
//! ```
//!
//! As B₁ grows from 0 to ∞ the four poles trace the root locus of Fig. 3.
//! For a stiff arm (K_m/K_e = 1) the high mode moves both masses and B₁
//! reaches it; for a very flexible one (K_m/K_e = 0.01) the high mode is
//! the tip bouncing on the surface while m₁ barely moves, and no B₁ damps
//! it — which is the paper's case for structural control. The locus is
//! computed exactly (eigenvalues of the 4×4 state matrix) on a log grid of
//! B₁, and the high branch is followed by continuity from its open-loop
//! pole (nearest pole at the next B₁).
//!
//! [`link_equivalent`] places the configured link on the same picture: K_m
//! is the static tip stiffness of the clamped link (1/Σψᵢ(L)²/ωᵢ² over its
//! mass-normalised modes), K_e the Hertz slope at f_d, m₂ the first mode's
//! effective tip mass 1/ψ₁(L)², m₁ the joint inertia seen at the tip,
//! J_h/(r_h + L)². All in SI units; the figure normalises by
//! ω_e = √(K_e/m₂).

use nalgebra::{Complex, Matrix4};
use serde::Serialize;

use flexlink_model::config::Config;
use flexlink_model::model::{ModelError, StructuralModel};
use flexlink_model::stability::closed_loop::linearised_contact_stiffness;

/// The two-mass model of Fig. 2 (SI: kg, N/m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TwoMass {
    /// m₁, joint side [kg].
    pub m1: f64,
    /// m₂, tip [kg].
    pub m2: f64,
    /// K_m, manipulator stiffness [N/m].
    pub km: f64,
    /// K_e, contact stiffness [N/m].
    pub ke: f64,
}

impl TwoMass {
    /// The paper's dimensionless case: m₁ = m₂ = 1, K_e = 1, K_m = `ratio`.
    pub fn paper(ratio: f64) -> Self {
        Self {
            m1: 1.0,
            m2: 1.0,
            km: ratio,
            ke: 1.0,
        }
    }

    /// K_m / K_e.
    pub fn stiffness_ratio(&self) -> f64 {
        self.km / self.ke
    }

    /// ω_e = √(K_e/m₂), the tip-on-surface frequency [rad/s].
    pub fn omega_e(&self) -> f64 {
        (self.ke / self.m2).sqrt()
    }

    /// The four poles for joint damping `b1` [N·s/m].
    pub fn poles(&self, b1: f64) -> [Complex<f64>; 4] {
        let (m1, m2, km, ke) = (self.m1, self.m2, self.km, self.ke);
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            -km / m1, km / m1, -b1 / m1, 0.0,
            km / m2, -(km + ke) / m2, 0.0, 0.0,
        );
        let e = a.complex_eigenvalues();
        [e[0], e[1], e[2], e[3]]
    }
}

/// One point of the locus.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LocusPoint {
    /// B₁ [N·s/m].
    pub b1: f64,
    /// The four poles as [Re, Im] [rad/s].
    pub poles: Vec<[f64; 2]>,
    /// The high branch's pole [Re, Im] [rad/s].
    pub high: [f64; 2],
    /// Its damping ratio [-] (1 once it is real).
    pub high_damping: f64,
}

/// The root locus of one two-mass system.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Locus {
    /// What it shows.
    pub label: String,
    /// The system.
    pub system: TwoMass,
    /// K_m/K_e [-].
    pub stiffness_ratio: f64,
    /// m₁/m₂ [-].
    pub mass_ratio: f64,
    /// Open-loop natural frequencies [rad/s], ascending.
    pub open_loop_rad_s: [f64; 2],
    /// The largest damping ratio any B₁ gives the high mode [-].
    pub max_high_damping: f64,
    /// The B₁ where it is reached [N·s/m].
    pub b1_at_max: f64,
    /// The locus, B₁ ascending.
    pub points: Vec<LocusPoint>,
}

/// B₁ grid points per locus.
pub const LOCUS_POINTS: usize = 600;

/// The root locus of `sys` for B₁ from 10⁻⁴ to 10³ × √(K_e·m₂),
/// log-spaced.
pub fn locus(label: impl Into<String>, sys: TwoMass) -> Locus {
    let scale = (sys.ke * sys.m2).sqrt();
    let open = sys.poles(0.0);
    let mut w: Vec<f64> = open.iter().map(|p| p.norm()).collect();
    w.sort_by(f64::total_cmp);
    let mut prev = Complex::new(0.0, w[3]);
    let mut points = Vec::with_capacity(LOCUS_POINTS);
    let (mut best, mut best_b) = (0.0, 0.0);
    for i in 0..LOCUS_POINTS {
        let b1 = scale * 10f64.powf(-4.0 + 7.0 * i as f64 / (LOCUS_POINTS - 1) as f64);
        let poles = sys.poles(b1);
        let high = poles
            .iter()
            .copied()
            .min_by(|a, b| (a - prev).norm().total_cmp(&(b - prev).norm()))
            .unwrap_or(prev);
        prev = high;
        let zeta = if high.norm() > 0.0 {
            -high.re / high.norm()
        } else {
            1.0
        };
        if zeta > best {
            best = zeta;
            best_b = b1;
        }
        points.push(LocusPoint {
            b1,
            poles: poles.iter().map(|p| [p.re, p.im]).collect(),
            high: [high.re, high.im],
            high_damping: zeta,
        });
    }
    Locus {
        label: label.into(),
        system: sys,
        stiffness_ratio: sys.stiffness_ratio(),
        mass_ratio: sys.m1 / sys.m2,
        open_loop_rad_s: [w[0], w[3]],
        max_high_damping: best,
        b1_at_max: best_b,
        points,
    }
}

/// The configured link as a two-mass system (see the module docs).
pub fn link_equivalent(cfg: &Config) -> Result<TwoMass, ModelError> {
    let model = StructuralModel::design(cfg)?;
    let flex: f64 = (0..model.modes())
        .map(|i| model.psi_tip[i].powi(2) / model.omega[i].powi(2))
        .sum();
    let lever = cfg.hub.radius + cfg.beam.length;
    Ok(TwoMass {
        m1: cfg.hub.inertia / (lever * lever),
        m2: 1.0 / model.psi_tip[0].powi(2),
        km: 1.0 / flex,
        ke: linearised_contact_stiffness(cfg.contact.stiffness, cfg.control.force.desired),
    })
}

/// The whole study: the paper's two cases and the configured link.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointDampingStudy {
    /// K_m/K_e = 1 and 0.01 with equal masses (the paper's Fig. 3a, b).
    pub paper: Vec<Locus>,
    /// The configured link.
    pub link: Locus,
}

/// Runs the study on `cfg`.
pub fn study(cfg: &Config) -> Result<JointDampingStudy, ModelError> {
    let link = link_equivalent(cfg)?;
    Ok(JointDampingStudy {
        paper: vec![
            locus("K_m/K_e = 1 (Fig. 3a)", TwoMass::paper(1.0)),
            locus("K_m/K_e = 0.01 (Fig. 3b)", TwoMass::paper(0.01)),
        ],
        link: locus(
            format!("this link, K_m/K_e = {:.3}", link.stiffness_ratio()),
            link,
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_s_claim_holds() {
        // Fig. 3: joint damping reaches the high mode of a stiff arm, not
        // that of a very flexible one.
        let stiff = locus("a", TwoMass::paper(1.0));
        let flexible = locus("b", TwoMass::paper(0.01));
        println!(
            "max high-mode damping: K_m/K_e = 1: {:.4} at B1 = {:.3}; 0.01: {:.2e}",
            stiff.max_high_damping, stiff.b1_at_max, flexible.max_high_damping
        );
        assert!(stiff.max_high_damping > 0.05, "{}", stiff.max_high_damping);
        assert!(
            flexible.max_high_damping < 1e-3,
            "{}",
            flexible.max_high_damping
        );
        // The open-loop frequencies of the dimensionless model, by hand:
        // ω² = (3 ∓ √5)/2 for K_m = K_e = m = 1.
        let w = stiff.open_loop_rad_s;
        assert!((w[0] - ((3.0 - 5f64.sqrt()) / 2.0).sqrt()).abs() < 1e-9);
        assert!((w[1] - ((3.0 + 5f64.sqrt()) / 2.0).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn the_configured_link_is_very_flexible() {
        let cfg = Config::embedded_default().unwrap();
        let l = link_equivalent(&cfg).unwrap();
        // K_e ≈ 1.9e4 N/m at 2 N; K_m of order 10² N/m (3EI/L³ = 113 for
        // the bare beam, stiffer with the plates).
        assert!((l.ke - 18_898.8).abs() < 1.0, "{l:?}");
        assert!(l.km > 113.0 && l.km < 1000.0, "{l:?}");
        assert!(l.stiffness_ratio() < 0.05);
        let s = study(&cfg).unwrap();
        assert!(
            s.link.max_high_damping < 1e-2,
            "{}",
            s.link.max_high_damping
        );
        assert_eq!(s.link.points.len(), LOCUS_POINTS);
    }
}
