//! The explicit force law with feed-forward of the paper's Eq. 9, which runs
//! from the first contact on (modes Contact and Regulate).
//!
//! τ = J_eᵀ·[K_pf·(f_d − f_e) + f_d]
//!
//! For one link J_eᵀ (the joint-angle row of the contact Jacobian) is the
//! lever arm from the joint axis to the contact point, r_h + L_b (DESIGN.md
//! §1): a force f at the tip needs a joint torque (r_h + L_b)·f. The
//! feed-forward term alone would hold f_d against a rigid link at rest; the
//! proportional term corrects the error. It is *why* the law is kept so
//! simple that K_pf must stay small through a flexible link: see
//! [`flexlink_model::stability::force_margin`].
//!
//! Signs: f_e is the measured contact force, + in compression; τ is + towards
//! the surface. With the tip out of contact (f_e = 0, a contact loss) the law
//! pushes with (1 + K_pf)·f_d·(r_h + L_b), which drives the tip back onto the
//! surface.

/// The parameters of Eq. 9. The desired force is not one of them: it is
/// the supervisor's (its settle band and the tare's largest threshold
/// follow it), and the controller hands it to [`ForceLaw::torque`] each
/// cycle, so that a live f_d change has one home.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceLaw {
    /// J_eᵀ for one link: r_h + L_b, joint axis to contact point [m].
    pub lever: f64,
    /// Proportional force gain K_pf [-].
    pub kpf: f64,
}

impl ForceLaw {
    /// The joint torque τ [N·m] (+ towards the surface) for the measured
    /// contact force `force` f_e [N] and the desired force `desired` f_e^d
    /// [N] (both + in compression), Eq. 9.
    #[inline]
    pub fn torque(&self, force: f64, desired: f64) -> f64 {
        // Eq. 9: τ = J_eᵀ [K_pf (f_d − f_e) + f_d], J_eᵀ = r_h + L_b.
        self.lever * (self.kpf * (desired - force) + desired)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAW: ForceLaw = ForceLaw {
        lever: 0.5,
        kpf: 0.2,
    };
    /// f_d of these cases [N].
    const F_D: f64 = 2.0;

    #[test]
    fn below_desired_force() {
        // f_e = 1.5 N: τ = 0.5·[0.2·(2 − 1.5) + 2] = 0.5·2.1 = 1.05 N·m.
        assert!((LAW.torque(1.5, F_D) - 1.05).abs() < 1e-15);
    }

    #[test]
    fn at_desired_force_only_feed_forward() {
        // f_e = f_d: τ = 0.5·[0 + 2] = 1.0 N·m, the static balance r·f_d.
        assert!((LAW.torque(2.0, F_D) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn contact_lost_pushes_back() {
        // f_e = 0: τ = 0.5·[0.2·2 + 2] = 1.2 N·m, towards the surface.
        assert!((LAW.torque(0.0, F_D) - 1.2).abs() < 1e-15);
    }

    #[test]
    fn over_force_backs_off() {
        // f_e = 14 N: τ = 0.5·[0.2·(−12) + 2] = 0.5·(−0.4) = −0.2 N·m.
        assert!((LAW.torque(14.0, F_D) + 0.2).abs() < 1e-15);
    }

    #[test]
    fn lever_includes_hub_radius() {
        // r_h = 0.1, L = 0.5: lever 0.6; f_e = 1: τ = 0.6·[0.2·1 + 2] = 1.32.
        let law = ForceLaw { lever: 0.6, ..LAW };
        assert!((law.torque(1.0, F_D) - 1.32).abs() < 1e-15);
    }
}
