//! The free-motion approach of DESIGN.md §3: a joint PD that tracks a
//! smooth tip-speed ramp towards the surface (mode Approach).
//!
//! The tip speed rises as a first-order step, so the joint starts without a
//! torque jump and reaches a constant impact speed well before the surface:
//!
//! - v(t) = v_max·(1 − e^{−t/T}) [m/s]
//! - s(t) = ∫₀ᵗ v = v_max·(t − T·(1 − e^{−t/T})) [m]
//! - θ_ref = θ₀ + s/(r_h + L), θ̇_ref = v/(r_h + L) (rigid-link kinematics)
//! - τ = K_p·(θ_ref − θ) + K_d·(θ̇_ref − θ̇)
//!
//! t is the time since the approach began and θ₀ the joint angle measured
//! then, so a restart from any pose continues smoothly instead of jumping
//! back to the start pose. The reference converts the *tip* ramp to a
//! joint reference through the rigid-link lever; the link's deflection is
//! left to the PD and the piezo loop. Signs: θ, v and τ are + towards the
//! surface.

/// The tip-speed ramp v(t) = v_max·(1 − e^{−t/T}).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipSpeedRamp {
    /// Final tip speed v_max [m/s] (default 0.1).
    pub speed: f64,
    /// Time constant T [s] (default 0.1).
    pub time_constant: f64,
}

impl TipSpeedRamp {
    /// Tip speed v(t) [m/s] at `t` [s] since the approach began; 0 for t ≤ 0.
    #[inline]
    pub fn speed(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        // 1 − e^{−t/T}, written with expm1 to stay exact for small t.
        self.speed * -(-t / self.time_constant).exp_m1()
    }

    /// Tip travel s(t) = v_max·(t − T·(1 − e^{−t/T})) [m]; 0 for t ≤ 0.
    #[inline]
    pub fn distance(&self, t: f64) -> f64 {
        self.distance_from(t, 0.0)
    }

    /// Tip speed [m/s] of the ramp that starts at speed `v0` instead of
    /// rest: v(t) = v_max + (v0 − v_max)·e^{−t/T}; `v0` for t ≤ 0. (An
    /// approach resumed after a lost contact continues from the hub's
    /// speed, capped to [0, v_max] by the caller.)
    #[inline]
    pub fn speed_from(&self, t: f64, v0: f64) -> f64 {
        if t <= 0.0 {
            return v0;
        }
        // v_max + (v0 − v_max)·e^{−t/T} = v0 + (v_max − v0)·(1 − e^{−t/T}).
        v0 + (self.speed - v0) * -(-t / self.time_constant).exp_m1()
    }

    /// Tip travel [m] of the ramp from `v0`:
    /// s(t) = v_max·t − (v_max − v0)·T·(1 − e^{−t/T}); 0 for t ≤ 0.
    #[inline]
    pub fn distance_from(&self, t: f64, v0: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let rise = -(-t / self.time_constant).exp_m1();
        self.speed * t - (self.speed - v0) * self.time_constant * rise
    }
}

/// A joint-space reference: angle [rad] relative to θ₀ and rate [rad/s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointReference {
    /// θ_ref − θ₀ [rad], + towards the surface.
    pub theta: f64,
    /// θ̇_ref [rad/s].
    pub theta_dot: f64,
}

/// The approach law: ramp, lever and PD gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachLaw {
    /// The tip-speed ramp.
    pub ramp: TipSpeedRamp,
    /// r_h + L_b, joint axis to tip [m].
    pub lever: f64,
    /// K_p [N·m/rad] (default 20).
    pub kp: f64,
    /// K_d [N·m·s/rad] (default 2.8).
    pub kd: f64,
}

impl ApproachLaw {
    /// The joint reference at `t` [s] since the approach began.
    #[inline]
    pub fn reference(&self, t: f64) -> JointReference {
        self.reference_from(t, 0.0)
    }

    /// The joint reference at `t` [s] since an approach began at tip speed
    /// `v0` [m/s].
    #[inline]
    pub fn reference_from(&self, t: f64, v0: f64) -> JointReference {
        JointReference {
            theta: self.ramp.distance_from(t, v0) / self.lever,
            theta_dot: self.ramp.speed_from(t, v0) / self.lever,
        }
    }

    /// The PD torque τ [N·m] at `t` [s] since the approach began, for the
    /// angle `theta0` [rad] measured then and the measured `theta` [rad]
    /// and `theta_dot` [rad/s].
    #[inline]
    pub fn torque(&self, t: f64, theta0: f64, theta: f64, theta_dot: f64) -> f64 {
        self.torque_from(t, theta0, 0.0, theta, theta_dot)
    }

    /// The PD torque τ [N·m] of an approach that began at `theta0` [rad]
    /// with tip speed `v0` [m/s] ([`TipSpeedRamp::speed_from`]).
    #[inline]
    pub fn torque_from(&self, t: f64, theta0: f64, v0: f64, theta: f64, theta_dot: f64) -> f64 {
        let r = self.reference_from(t, v0);
        self.kp * (theta0 + r.theta - theta) + self.kd * (r.theta_dot - theta_dot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAW: ApproachLaw = ApproachLaw {
        ramp: TipSpeedRamp {
            speed: 0.1,
            time_constant: 0.1,
        },
        lever: 0.5,
        kp: 20.0,
        kd: 2.8,
    };

    #[test]
    fn resumes_from_a_speed() {
        // v0 = 0.05, v_max = 0.1, T = 0.1, t = T: e^{−1} = 0.36787944117144233;
        // v = 0.1 − 0.05·e^{−1} = 0.08160602794142788;
        // s = 0.1·0.1 − 0.05·0.1·(1 − e^{−1}) = 0.01 − 0.005·0.6321205588285577
        //   = 0.006839397205857212.
        let r = LAW.ramp;
        assert_eq!(r.speed_from(0.0, 0.05), 0.05);
        assert!((r.speed_from(0.1, 0.05) - 0.081_606_027_941_427_88).abs() < 1e-15);
        assert!((r.distance_from(0.1, 0.05) - 0.006_839_397_205_857_212).abs() < 1e-15);
        // From v_max it stays there; from 0 it is the ramp.
        assert!((r.speed_from(0.37, 0.1) - 0.1).abs() < 1e-15);
        assert!((r.distance_from(0.37, 0.1) - 0.037).abs() < 1e-15);
        assert_eq!(r.speed_from(0.2, 0.0), r.speed(0.2));
        // The PD at t = 0 holds the hub at v0/lever: no torque step.
        assert!(LAW.torque_from(0.0, 0.0, 0.05, 0.0, 0.1).abs() < 1e-15);
    }

    #[test]
    fn starts_at_rest() {
        // t = 0: v = 0, s = 0, so τ = −K_d·θ̇ and no step in torque.
        assert_eq!(LAW.ramp.speed(0.0), 0.0);
        assert_eq!(LAW.ramp.distance(0.0), 0.0);
        assert_eq!(LAW.ramp.speed(-1.0), 0.0);
        assert_eq!(LAW.torque(0.0, 0.0, 0.0, 0.0), 0.0);
        assert!((LAW.torque(0.0, 0.0, 0.0, 0.1) + 0.28).abs() < 1e-15);
    }

    #[test]
    fn one_time_constant() {
        // t = T = 0.1 s: e^{−1} = 0.367879441171442;
        // v = 0.1·(1 − e^{−1}) = 0.0632120558828558 m/s;
        // s = 0.1·(0.1 − 0.1·0.632120558828558) = 0.1·0.1·e^{−1}
        //   = 0.00367879441171442 m;
        // θ_ref = s/0.5 = 0.00735758882342885 rad,
        // θ̇_ref = v/0.5 = 0.126424111765712 rad/s.
        let r = LAW.reference(0.1);
        assert!((LAW.ramp.speed(0.1) - 0.063_212_055_882_855_8).abs() < 1e-15);
        assert!((LAW.ramp.distance(0.1) - 0.003_678_794_411_714_42).abs() < 1e-15);
        assert!((r.theta - 0.007_357_588_823_428_85).abs() < 1e-15);
        assert!((r.theta_dot - 0.126_424_111_765_712).abs() < 1e-14);
        // θ = 0.005, θ̇ = 0.1: τ = 20·0.00235758882342885 + 2.8·0.0264241117657115
        //                      = 0.047151776468577 + 0.0739875129439922
        //                      = 0.121139289412569 N·m.
        let tau = LAW.torque(0.1, 0.0, 0.005, 0.1);
        assert!((tau - 0.121_139_289_412_569).abs() < 1e-14, "{tau}");
    }

    #[test]
    fn origin_shifts_reference() {
        // θ₀ = 0.2 rad, t = 0.3 s: e^{−3} = 0.0497870683678639;
        // s = 0.1·(0.3 − 0.1·0.950212931632136) = 0.0204978706836786 m;
        // θ_ref − θ₀ = 0.0409957413673573; v = 0.0950212931632136 m/s,
        // θ̇_ref = 0.190042586326427. At θ = 0.2409957413673573 (on the
        // reference) and θ̇ = 0.19 the torque is only 2.8·4.2586326427e-5
        // = 1.19241713996e-4 N·m.
        let tau = LAW.torque(0.3, 0.2, 0.240_995_741_367_357_3, 0.19);
        assert!((tau - 1.192_417_139_96e-4).abs() < 1e-12, "{tau}");
    }

    #[test]
    fn long_after_ramp_is_constant_speed() {
        // t ≫ T: v → v_max, s → v_max·(t − T) = 0.1·(2.9) = 0.29 m at t = 3.
        assert!((LAW.ramp.speed(3.0) - 0.1).abs() < 1e-13);
        assert!((LAW.ramp.distance(3.0) - 0.29).abs() < 1e-13);
    }

    #[test]
    fn distance_is_integral_of_speed() {
        // Trapezoidal ∫₀^0.25 v dt with 25 000 steps against s(0.25).
        let n = 25_000;
        let h = 0.25 / n as f64;
        let mut acc = 0.0;
        for i in 0..n {
            let t = i as f64 * h;
            acc += 0.5 * h * (LAW.ramp.speed(t) + LAW.ramp.speed(t + h));
        }
        assert!((acc - LAW.ramp.distance(0.25)).abs() < 1e-10);
    }

    #[test]
    fn small_time_has_no_cancellation() {
        // s ≈ v_max·t²/(2T) for t ≪ T: t = 1e-6 → 0.1·1e-12/0.2 = 5e-13 m.
        let s = LAW.ramp.distance(1e-6);
        assert!((s / 5e-13 - 1.0).abs() < 1e-5, "{s}");
    }
}
