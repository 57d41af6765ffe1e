//! The RMS torque and plate voltage that sensor noise makes through the
//! closed loop, from the exact discrete loop of [`super::closed_loop`]: a
//! discrete Lyapunov equation, not a simulation.
//!
//! A rate-feedback law differentiates its inputs, so a load cell's noise
//! σ_f becomes ḟ noise of order σ_f/T before the roll-off, and through the
//! torque row a torque the drive really makes. Whether a gain set is usable
//! on a real sensor is therefore a property of the loop, and it has a
//! closed form: with white sensor noise n_k (covariance Σ, independent per
//! channel and sample) added to y, the loop's state s = [plant;
//! controller; previous command] obeys s⁺ = F·s + H·n and the command
//! u = U·s + K_y·n, so its stationary covariance is
//!
//! ```text
//! P = F·P·Fᵀ + H·Σ·Hᵀ,        cov(u) = U·P·Uᵀ + K_y·Σ·K_yᵀ
//! ```
//!
//! (P exists when every pole of F is inside the unit circle). P is found
//! by the doubling iteration P ← P + A·P·Aᵀ, A ← A², which sums the series
//! Σ_k F^k·HΣHᵀ·(F^k)ᵀ in log₂ steps, on the balanced F (the same diagonal
//! similarity as the pole analysis, which leaves the sum unchanged once
//! mapped back). Written by hand: the sizes are small (≈ 60 states), and no
//! crate on this nalgebra solves discrete Lyapunov equations.
//!
//! The noise of each sensor, from `[plant.sensors]` (or a lab's
//! identified values): σ_f² = force_noise² + r_f²/12 and σ_v² =
//! vps_noise² + r_v²/12 (white noise plus an ADC of step r, whose error is
//! uniform and white once the noise spans a few counts). The encoder's
//! quantisation is left out ([`SensorNoise::theta`] = 0): on an arm that
//! moves slowly its error is a deterministic staircase, not white noise,
//! and its backward difference taken as white (2σ²/T² at 10 kHz) would
//! charge the approach PD with 0.5 N·m RMS of a 17-bit encoder that it does
//! not see. Units: N·m and V RMS.

use core::fmt;

use nalgebra::DMatrix;

use super::closed_loop::{
    ControllerMatrices, LoopError, Regime, SampledPlant, balance, joint_feedback, transition_matrix,
};
use crate::config::Config;

/// The white-noise standard deviation of each sensor channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// θ [rad].
    pub theta: f64,
    /// θ̇ [rad/s].
    pub theta_dot: f64,
    /// f [N].
    pub force: f64,
    /// Each v_ps [V].
    pub vps: f64,
}

impl SensorNoise {
    /// From `[plant.sensors]` at the loop period of `cfg` (module docs).
    pub fn from_config(cfg: &Config) -> Self {
        let s = &cfg.plant.sensors;
        let q = |r: f64| r * r / 12.0;
        Self {
            theta: 0.0,
            theta_dot: 0.0,
            force: (s.force_noise * s.force_noise + q(s.force_resolution)).sqrt(),
            vps: (s.vps_noise * s.vps_noise + q(s.vps_resolution)).sqrt(),
        }
    }

    /// True if every σ is 0 (an ideal sensor set).
    pub fn is_zero(&self) -> bool {
        self.theta == 0.0 && self.theta_dot == 0.0 && self.force == 0.0 && self.vps == 0.0
    }
}

/// The RMS commands that sensor noise makes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct NoiseRms {
    /// Joint torque [N·m RMS].
    pub torque_nm: f64,
    /// The largest plate voltage over the channels [V RMS].
    pub voltage_v: f64,
}

impl fmt::Display for NoiseRms {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:.4} N·m RMS torque, {:.3} V RMS on the worst plate",
            self.torque_nm, self.voltage_v
        )
    }
}

/// Doublings before the series is declared divergent (2⁶⁰ periods).
const MAX_DOUBLINGS: usize = 60;

/// The stationary RMS of the command u = [τ, v_pa] under `noise`, for
/// `plant` (one regime) closed by `ctl`. An unstable loop (or one too
/// close to the unit circle to converge in 2⁶⁰ periods) is an error.
/// Flight has a free joint, whose angle random-walks: its RMS is not
/// stationary, and it is refused as [`LoopError::Parameter`].
pub fn output_rms(
    plant: &SampledPlant,
    ctl: &ControllerMatrices,
    noise: &SensorNoise,
) -> Result<NoiseRms, LoopError> {
    if plant.regime == Regime::Flight {
        return Err(LoopError::Parameter {
            name: "regime",
            value: f64::NAN,
            rule: "flight has no stationary noise response (a free joint)",
        });
    }
    let n = plant.a.nrows();
    let ny = plant.c.nrows();
    let nu = plant.b_new.ncols();
    let nk = ctl.a.nrows();
    let nd = if plant.delayed { nu } else { 0 };
    let s = n + nk + nd;
    let f = transition_matrix(plant, ctl, true)?;
    // u = E·(C_k x_k + D_k·y) + G·y with y = C x + noise: K_y = E·D_k + G.
    let (e_ck, k_y) = joint_feedback(plant.regime, ctl);
    let mut h = DMatrix::zeros(s, ny);
    h.view_mut((0, 0), (n, ny))
        .copy_from(&(&plant.b_new * &k_y));
    h.view_mut((n, 0), (nk, ny)).copy_from(&ctl.b);
    if nd > 0 {
        h.view_mut((n + nk, 0), (nd, ny)).copy_from(&k_y);
    }
    let mut u = DMatrix::zeros(nu, s);
    u.view_mut((0, 0), (nu, n)).copy_from(&(&k_y * &plant.c));
    u.view_mut((0, n), (nu, nk)).copy_from(&e_ck);
    let mut sigma = DMatrix::zeros(ny, ny);
    sigma[(0, 0)] = noise.theta * noise.theta;
    sigma[(1, 1)] = noise.theta_dot * noise.theta_dot;
    sigma[(2, 2)] = noise.force * noise.force;
    for j in 3..ny {
        sigma[(j, j)] = noise.vps * noise.vps;
    }
    // Balance: F_b = D⁻¹FD, H_b = D⁻¹H, U_b = UD; then cov(u) = U_b P_b U_bᵀ.
    let d = balance(&f);
    let mut a = f.clone();
    for i in 0..s {
        for j in 0..s {
            a[(i, j)] *= d[j] / d[i];
        }
    }
    for i in 0..s {
        for j in 0..ny {
            h[(i, j)] /= d[i];
        }
        for r in 0..nu {
            u[(r, i)] *= d[i];
        }
    }
    let mut p = &h * &sigma * h.transpose();
    let mut converged = false;
    for _ in 0..MAX_DOUBLINGS {
        let next = &p + &a * &p * a.transpose();
        let change = (&next - &p).norm();
        p = next;
        a = &a * &a;
        if !p.iter().all(|x| x.is_finite()) {
            break;
        }
        if change <= 1e-13 * p.norm() && a.norm() < 1e-6 {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(LoopError::Parameter {
            name: "spectral radius",
            value: f64::NAN,
            rule: "the loop must be stable (|z| < 1) for a stationary noise response",
        });
    }
    let cov = &u * &p * u.transpose() + &k_y * &sigma * k_y.transpose();
    let voltage = (1..nu)
        .map(|i| cov[(i, i)].max(0.0).sqrt())
        .fold(0.0, f64::max);
    Ok(NoiseRms {
        torque_nm: cov[(0, 0)].max(0.0).sqrt(),
        voltage_v: voltage,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stability::closed_loop::PlantCase;

    #[test]
    fn scalar_lyapunov_by_hand() {
        // The doubling sum of a scalar loop: x⁺ = a x + h n has
        // P = h²σ²/(1 − a²). Checked through the same iteration on a 1×1.
        let (a, h, sig) = (0.9_f64, 2.0_f64, 0.5_f64);
        let mut p = h * h * sig * sig;
        let mut ak = a;
        for _ in 0..MAX_DOUBLINGS {
            p += ak * p * ak;
            ak *= ak;
        }
        let exact = h * h * sig * sig / (1.0 - a * a);
        assert!((p - exact).abs() < 1e-12 * exact, "{p} vs {exact}");
    }

    fn approach_plant() -> (SampledPlant, Config) {
        let cfg = Config::embedded_default().unwrap();
        let model = crate::model::StructuralModel::plant(&cfg).unwrap();
        let case = PlantCase {
            sensor: model.bp.transpose() * model.alpha,
            model,
            amplifier_bandwidth_hz: cfg.plant.amplifier_bandwidth_hz,
            output_delay: 0.0,
        };
        let plant = case
            .sample(
                Regime::Approach {
                    kp: cfg.control.approach.kp,
                    kd: cfg.control.approach.kd,
                },
                cfg.period(),
            )
            .unwrap();
        (plant, cfg)
    }

    #[test]
    fn encoder_noise_through_the_approach_pd_alone() {
        // No structural law (a zero controller): the torque is the PD's,
        // τ = −K_p·(θ + n_θ) − K_d·(θ̇ + n_θ̇); its RMS is at least the direct
        // part √(K_p²σ_θ² + K_d²σ_θ̇²) and close to it (the arm is far too
        // slow to follow white noise at 10 kHz).
        let (plant, cfg) = approach_plant();
        let m = cfg.channels();
        let ctl = ControllerMatrices {
            a: DMatrix::zeros(0, 0),
            b: DMatrix::zeros(0, 3 + m),
            c: DMatrix::zeros(1 + m, 0),
            d: DMatrix::zeros(1 + m, 3 + m),
        };
        let noise = SensorNoise {
            theta: 1e-5,
            theta_dot: 0.2,
            force: 0.0,
            vps: 0.0,
        };
        let r = output_rms(&plant, &ctl, &noise).unwrap();
        let direct = ((20.0f64 * 1e-5).powi(2) + (2.8f64 * 0.2).powi(2)).sqrt();
        assert!(r.torque_nm >= direct * (1.0 - 1e-9), "{r:?} vs {direct}");
        assert!(r.torque_nm < direct * 1.05, "{r:?} vs {direct}");
        assert_eq!(r.voltage_v, 0.0);
        // Linear in σ: twice the noise, twice the RMS.
        let twice = SensorNoise {
            theta: 2e-5,
            theta_dot: 0.4,
            ..noise
        };
        let r2 = output_rms(&plant, &ctl, &twice).unwrap();
        assert!((r2.torque_nm - 2.0 * r.torque_nm).abs() < 1e-9 * r.torque_nm);
    }

    #[test]
    fn noise_model_from_the_config() {
        let mut cfg = Config::embedded_default().unwrap();
        assert!(SensorNoise::from_config(&cfg).is_zero());
        cfg.plant.sensors.force_noise = 0.02;
        cfg.plant.sensors.force_resolution = 0.0015;
        cfg.plant.sensors.encoder_resolution = 1e-4;
        cfg.plant.sensors.vps_resolution = 0.003;
        let n = SensorNoise::from_config(&cfg);
        assert!((n.force - (0.02f64.powi(2) + 0.0015f64.powi(2) / 12.0).sqrt()).abs() < 1e-15);
        assert!((n.vps - 0.003 / 12f64.sqrt()).abs() < 1e-15);
        assert_eq!(
            (n.theta, n.theta_dot),
            (0.0, 0.0),
            "the encoder is left out"
        );
    }
}
