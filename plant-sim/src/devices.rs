//! The devices between the wire and the link: piezo amplifiers, the motor
//! drive, and the sensors (force cell, joint encoder, piezo sensor plates).
//!
//! These are what a real rig puts between `flexlinkd` and the beam, and what
//! makes a simulated plant honest: a controller that works only with ideal,
//! instantaneous, unlimited actuators and perfect sensors would fail on the
//! bench. Each device is a small struct with a per-period method that does
//! no allocation.
//!
//! Defaults (all from `[plant]` in the config):
//! - amplifiers: first-order lag at `amplifier_bandwidth_hz`, output clamped
//!   to ±`amplifier_limit` (the clamp acts on the target; a first-order lag
//!   never overshoots it, so the output stays inside too);
//! - motor drive: torque clamped to ±`torque_limit`, applied at once, or
//!   through a first-order current loop at `torque_bandwidth_hz`;
//! - sensors: ideal unless `[plant.sensors]` enables noise, bias, drift,
//!   the force cell's bandwidth, ADC steps or encoder quantisation; noise
//!   is seeded (`plant.sensors.seed`), so runs repeat.
//!
//! A non-finite request (NaN, ±∞) for torque or a voltage is applied as 0:
//! a digital drive refuses a value it cannot represent, and 0 is the safe
//! one.

use flexlink_model::model::StructuralModel;
use flexlink_protocol::MAX_CHANNELS;
use nalgebra::DMatrix;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::dynamics::{Drive, LinkOutput};

/// Which model turns the strain under a sensor plate into its voltage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensorModel {
    /// Eq. 7: v_ps = α·B̄pᵀ·q_b (the paper's collocated approximation).
    Eq7,
    /// The exact sensor matrix: v_ps = S·q_b, from each sensor plate's own
    /// span (`plant.exact_sensor`, `--exact-sensor`).
    Exact,
}

/// The m × N matrix that maps q_b to v_ps [V] for `which`.
pub fn sensor_matrix(model: &StructuralModel, which: SensorModel) -> DMatrix<f64> {
    match which {
        SensorModel::Eq7 => model.bp.transpose() * model.alpha,
        SensorModel::Exact => model.sensor_exact.clone(),
    }
}

/// Replaces a non-finite value by 0.
#[inline]
fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

/// The piezo amplifiers: per channel a first-order lag with a clamped
/// target.
///
/// Over one period with target u the output follows
/// v(t) = u + (v(0) − u)·e^(−t/T), T = 1/(2π·f_bw), and the link integrates
/// exactly that curve ([`Drive`]); no sub-period hold error.
#[derive(Debug, Clone, PartialEq)]
pub struct Amplifiers {
    channels: usize,
    limit: f64,
    rate: f64,
    target: [f64; MAX_CHANNELS],
    out: [f64; MAX_CHANNELS],
    /// (dt, e^(−rate·dt)) of the last advance, cached.
    decay: (f64, f64),
}

impl Amplifiers {
    /// `channels` amplifiers with output limit ±`limit` [V] and bandwidth
    /// `bandwidth_hz` [Hz]; all outputs start at 0 V.
    pub fn new(channels: usize, limit: f64, bandwidth_hz: f64) -> Self {
        Self {
            channels: channels.min(MAX_CHANNELS),
            limit,
            rate: 2.0 * core::f64::consts::PI * bandwidth_hz,
            target: [0.0; MAX_CHANNELS],
            out: [0.0; MAX_CHANNELS],
            decay: (0.0, 1.0),
        }
    }

    /// Sets the targets from a request: the first `valid` channels (capped
    /// at the amplifiers present) are clamped to ±limit, non-finite ones and
    /// all others are 0 V.
    pub fn command(&mut self, request: &[f64; MAX_CHANNELS], valid: usize) {
        let n = valid.min(self.channels);
        for (i, t) in self.target.iter_mut().enumerate() {
            *t = if i < n {
                finite_or_zero(request[i]).clamp(-self.limit, self.limit)
            } else {
                0.0
            };
        }
    }

    /// Sets every target to 0 V (disable, watchdog, shutdown). The outputs
    /// decay with the amplifier's own time constant.
    pub fn off(&mut self) {
        self.target = [0.0; MAX_CHANNELS];
    }

    /// The voltage curve of the coming period, for the link.
    pub fn drive_into(&self, d: &mut Drive) {
        d.rate = self.rate;
        for i in 0..MAX_CHANNELS {
            d.v_hold[i] = self.target[i];
            d.v_transient[i] = self.out[i] - self.target[i];
        }
    }

    /// Moves the outputs along their curves by `dt` [s].
    pub fn advance(&mut self, dt: f64) {
        if dt.to_bits() != self.decay.0.to_bits() {
            self.decay = (dt, (-self.rate * dt).exp());
        }
        let decay = self.decay.1;
        for (o, t) in self.out.iter_mut().zip(&self.target) {
            *o = t + (*o - t) * decay;
        }
    }

    /// The outputs now [V].
    pub fn output(&self) -> &[f64; MAX_CHANNELS] {
        &self.out
    }

    /// The clamped targets [V].
    pub fn target(&self) -> &[f64; MAX_CHANNELS] {
        &self.target
    }

    /// The number of amplifiers.
    pub fn channels(&self) -> usize {
        self.channels
    }
}

/// The motor drive: torque clamped to ±limit, then a first-order lag for
/// the current loop.
///
/// With `bandwidth_hz` = 0 the clamped request is applied at once (an
/// ideal current loop). With a bandwidth f_bw > 0 the applied torque over a
/// period with target u follows τ(t) = u + (τ(0) − u)·e^(−t/T),
/// T = 1/(2π·f_bw), the response of a current loop closed to that
/// bandwidth (torque ∝ current), and the link integrates exactly that curve
/// ([`Drive::torque_transient`]), as it does the amplifiers'.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorDrive {
    limit: f64,
    /// 2π·f_bw [1/s]; 0: ideal.
    rate: f64,
    target: f64,
    out: f64,
}

impl MotorDrive {
    /// A drive with limit ±`limit` [N·m] and current-loop bandwidth
    /// `bandwidth_hz` [Hz] (0: ideal), starting at 0.
    pub fn new(limit: f64, bandwidth_hz: f64) -> Self {
        Self {
            limit,
            rate: 2.0 * core::f64::consts::PI * bandwidth_hz.max(0.0),
            target: 0.0,
            out: 0.0,
        }
    }

    /// Requests `torque` [N·m]: clamped, non-finite → 0. An ideal drive
    /// applies it at once.
    pub fn command(&mut self, torque: f64) {
        self.target = finite_or_zero(torque).clamp(-self.limit, self.limit);
        if self.rate == 0.0 {
            self.out = self.target;
        }
    }

    /// Zero torque requested (disable, watchdog, shutdown); a lagging drive
    /// decays to it with its own time constant.
    pub fn off(&mut self) {
        self.command(0.0);
    }

    /// The torque applied now [N·m], + towards the surface.
    pub fn applied(&self) -> f64 {
        self.out
    }

    /// The clamped request [N·m].
    pub fn target(&self) -> f64 {
        self.target
    }

    /// The torque curve of the coming period, for the link.
    pub fn drive_into(&self, d: &mut Drive) {
        d.torque = self.target;
        d.torque_transient = self.out - self.target;
        d.torque_rate = self.rate;
    }

    /// Moves the applied torque along its curve by `dt` [s].
    pub fn advance(&mut self, dt: f64) {
        if self.rate > 0.0 {
            self.out = self.target + (self.out - self.target) * (-self.rate * dt).exp();
        }
    }
}

/// A seeded standard-normal generator (SmallRng + Box–Muller).
#[derive(Debug, Clone)]
pub struct Gaussian {
    rng: SmallRng,
    spare: Option<f64>,
}

impl Gaussian {
    /// A generator seeded with `seed` (the same seed gives the same stream).
    pub fn new(seed: u64) -> Self {
        Self {
            rng: SmallRng::seed_from_u64(seed),
            spare: None,
        }
    }

    /// One N(0, 1) sample.
    pub fn sample(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        // u1 ∈ (0, 1] keeps ln finite.
        let u1 = 1.0 - self.rng.random::<f64>();
        let u2 = self.rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * core::f64::consts::PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// Rounds `x` to the nearest multiple of `step` (an ADC of that
/// resolution); `step` = 0 is exact.
#[inline]
pub fn quantise(x: f64, step: f64) -> f64 {
    if step > 0.0 {
        (x / step).round() * step
    } else {
        x
    }
}

/// The force cell at the tip and its readout.
///
/// The reading at plant time t of the true Hertz force f(t) is, in order
/// along the signal path:
/// 1. the cell's own dynamics, a first-order low-pass at `bandwidth_hz`
///    (0: none), y_k = a·y_{k−1} + (1 − a)·f_k with a = e^(−2π·f_c·Δt): the
///    matched-pole form, whose step response equals the continuous one,
///    1 − e^(−2π·f_c·t), at every sample; it starts settled on the first
///    force it sees;
/// 2. the offset `bias + drift·t` [N] (tare error and thermal drift);
/// 3. white noise of standard deviation `noise` [N];
/// 4. the ADC, rounding to `resolution` [N/count] (0: exact).
///
/// Sign: + in compression, as the wire's `force`.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceSensor {
    /// Noise standard deviation [N].
    pub noise: f64,
    /// Bias at t = 0 [N].
    pub bias: f64,
    /// Drift of the bias [N/s].
    pub drift: f64,
    /// Bandwidth of the cell's first-order low-pass [Hz]; 0: unlimited.
    pub bandwidth_hz: f64,
    /// ADC step [N/count]; 0: exact.
    pub resolution: f64,
    /// The low-pass state [N], `None` before the first reading.
    filtered: Option<f64>,
}

impl ForceSensor {
    /// A force cell with the given imperfections (see the type's docs).
    pub fn new(noise: f64, bias: f64, drift: f64, bandwidth_hz: f64, resolution: f64) -> Self {
        Self {
            noise,
            bias,
            drift,
            bandwidth_hz,
            resolution,
            filtered: None,
        }
    }

    /// An ideal cell: the true force, exactly.
    pub fn ideal() -> Self {
        Self::new(0.0, 0.0, 0.0, 0.0, 0.0)
    }

    /// The reading for the exact force `f` [N] at plant time `t` [s], `dt`
    /// [s] after the previous reading.
    pub fn measure(&mut self, f: f64, t: f64, dt: f64, g: &mut Gaussian) -> f64 {
        let y = match self.filtered {
            Some(prev) if self.bandwidth_hz > 0.0 => {
                let a = (-2.0 * core::f64::consts::PI * self.bandwidth_hz * dt.max(0.0)).exp();
                a * prev + (1.0 - a) * f
            }
            _ => f,
        };
        self.filtered = Some(y);
        let n = if self.noise > 0.0 {
            self.noise * g.sample()
        } else {
            0.0
        };
        quantise(y + self.bias + self.drift * t + n, self.resolution)
    }
}

/// The joint encoder.
///
/// With `resolution` = 0 it is exact: θ and the true rate θ̇. With a
/// resolution > 0 it counts: θ is rounded to the nearest count, and θ̇ is
/// the backward difference of the counted angle since the previous sample,
/// as a drive without a tachometer derives it (the first sample reports
/// 0 rad/s).
#[derive(Debug, Clone, PartialEq)]
pub struct Encoder {
    resolution: f64,
    previous: Option<f64>,
}

impl Encoder {
    /// An encoder of `resolution` [rad/count] (0: exact).
    pub fn new(resolution: f64) -> Self {
        Self {
            resolution,
            previous: None,
        }
    }

    /// (θ, θ̇) as read [rad, rad/s] for the true `theta`, `theta_dot`,
    /// `dt` [s] after the previous reading.
    pub fn measure(&mut self, theta: f64, theta_dot: f64, dt: f64) -> (f64, f64) {
        if self.resolution <= 0.0 {
            return (theta, theta_dot);
        }
        let q = (theta / self.resolution).round() * self.resolution;
        let rate = match self.previous {
            Some(p) if dt > 0.0 => (q - p) / dt,
            _ => 0.0,
        };
        self.previous = Some(q);
        (q, rate)
    }
}

/// The piezo sensor plates' voltage readout: exact + white noise, then the
/// ADC (rounding to `resolution` [V/count]; 0: exact).
#[derive(Debug, Clone, PartialEq)]
pub struct PiezoSensors {
    /// Noise standard deviation per channel [V].
    pub noise: f64,
    /// ADC step [V/count]; 0: exact.
    pub resolution: f64,
    /// The number of channels present.
    pub channels: usize,
}

impl PiezoSensors {
    /// The readings for the exact voltages `v` [V]; channels beyond
    /// `channels` read 0.
    pub fn measure(&self, v: &[f64; MAX_CHANNELS], g: &mut Gaussian) -> [f64; MAX_CHANNELS] {
        let mut out = [0.0; MAX_CHANNELS];
        for (i, o) in out.iter_mut().enumerate().take(self.channels) {
            let n = if self.noise > 0.0 {
                self.noise * g.sample()
            } else {
                0.0
            };
            *o = quantise(v[i] + n, self.resolution);
        }
        out
    }
}

/// One period's sensor readings.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Readings {
    /// Encoder θ [rad].
    pub theta: f64,
    /// θ̇ [rad/s].
    pub theta_dot: f64,
    /// Force cell [N].
    pub force: f64,
    /// Piezo sensors [V].
    pub v_ps: [f64; MAX_CHANNELS],
}

/// All sensors with their shared noise source. Noise is drawn in a fixed
/// order (force, then v_ps channel by channel), so a seed fixes the run.
#[derive(Debug, Clone)]
pub struct Sensors {
    /// The force cell.
    pub force: ForceSensor,
    /// The joint encoder.
    pub encoder: Encoder,
    /// The piezo sensor readout.
    pub piezo: PiezoSensors,
    noise: Gaussian,
}

impl Sensors {
    /// Sensors from `[plant.sensors]` for `channels` piezo channels.
    pub fn new(cfg: &flexlink_model::config::SensorNoiseConfig, channels: usize) -> Self {
        Self {
            force: ForceSensor::new(
                cfg.force_noise,
                cfg.force_bias,
                cfg.force_drift,
                cfg.force_bandwidth_hz,
                cfg.force_resolution,
            ),
            encoder: Encoder::new(cfg.encoder_resolution),
            piezo: PiezoSensors {
                noise: cfg.vps_noise,
                resolution: cfg.vps_resolution,
                channels,
            },
            noise: Gaussian::new(cfg.seed),
        }
    }

    /// Reads every sensor for the link's true state, `dt` [s] after the
    /// previous reading.
    pub fn read(&mut self, truth: &LinkOutput, dt: f64) -> Readings {
        let (theta, theta_dot) = self.encoder.measure(truth.theta, truth.theta_dot, dt);
        let force = self
            .force
            .measure(truth.contact_force, truth.time, dt, &mut self.noise);
        let v_ps = self.piezo.measure(&truth.v_ps, &mut self.noise);
        Readings {
            theta,
            theta_dot,
            force,
            v_ps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn amplifier_step_follows_first_order_lag() {
        let mut a = Amplifiers::new(4, 200.0, 5000.0);
        let mut req = [0.0; MAX_CHANNELS];
        req[0] = 100.0;
        req[1] = -150.0;
        a.command(&req, 4);
        let dt = 1e-4;
        for k in 1..=5 {
            a.advance(dt);
            let expect = 1.0 - (-2.0 * core::f64::consts::PI * 5000.0 * dt * k as f64).exp();
            assert!((a.output()[0] - 100.0 * expect).abs() < 1e-9);
            assert!((a.output()[1] + 150.0 * expect).abs() < 1e-9);
            assert_eq!(a.output()[2], 0.0);
        }
    }

    #[test]
    fn amplifier_clamps_and_ignores_extra_and_non_finite_channels() {
        let mut a = Amplifiers::new(2, 200.0, 5000.0);
        let req = [500.0, -1e9, 50.0, 50.0, 0.0, 0.0, 0.0, 0.0];
        a.command(&req, 8);
        assert_eq!(a.target()[..3], [200.0, -200.0, 0.0]);
        a.command(&[f64::NAN, f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 2);
        assert_eq!(a.target()[..2], [0.0, 0.0]);
        a.command(&[10.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1);
        assert_eq!(a.target()[..2], [10.0, 0.0]);
        // Output never leaves the limits, however long it runs.
        a.command(&req, 2);
        for _ in 0..100 {
            a.advance(1e-4);
            assert!(a.output().iter().all(|v| v.abs() <= 200.0));
        }
        assert!((a.output()[0] - 200.0).abs() < 1e-9);
    }

    #[test]
    fn motor_drive_clamps() {
        let mut m = MotorDrive::new(5.0, 0.0);
        m.command(10.0);
        assert_eq!(m.applied(), 5.0);
        m.command(-7.0);
        assert_eq!(m.applied(), -5.0);
        m.command(f64::NAN);
        assert_eq!(m.applied(), 0.0);
        m.command(1.5);
        assert_eq!(m.applied(), 1.5);
        m.off();
        assert_eq!(m.applied(), 0.0);
    }

    #[test]
    fn motor_drive_current_loop_is_a_first_order_lag() {
        // f_bw = 1 kHz: after t the torque is u·(1 − e^(−2π·1000·t)); at
        // t = 1/(2π·1000) s (one time constant) that is u·(1 − e^−1).
        let mut m = MotorDrive::new(5.0, 1000.0);
        m.command(2.0);
        assert_eq!(m.applied(), 0.0, "a lagging drive does not jump");
        let tc = 1.0 / (2.0 * core::f64::consts::PI * 1000.0);
        m.advance(tc);
        assert!((m.applied() - 2.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        for _ in 0..100 {
            m.advance(1e-4);
        }
        assert!((m.applied() - 2.0).abs() < 1e-9);
        // The clamp acts on the target, so the lag never overshoots it.
        m.command(9.0);
        let mut d = Drive::default();
        m.drive_into(&mut d);
        assert_eq!(
            (d.torque, d.torque_rate),
            (5.0, 2.0 * core::f64::consts::PI * 1000.0)
        );
        assert!((d.torque_transient - (m.applied() - 5.0)).abs() < 1e-15);
        for _ in 0..100 {
            m.advance(1e-4);
        }
        assert!((m.applied() - 5.0).abs() < 1e-9);
        m.off();
        m.advance(tc);
        assert!((m.applied() - 5.0 * (-1.0f64).exp()).abs() < 1e-6);
    }

    #[test]
    fn gaussian_is_seeded_and_standard() {
        let mut a = Gaussian::new(7);
        let mut b = Gaussian::new(7);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = a.sample();
            assert_eq!(x.to_bits(), b.sample().to_bits());
            s += x;
            s2 += x * x;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        assert_ne!(Gaussian::new(8).sample(), Gaussian::new(7).sample());
    }

    #[test]
    fn encoder_quantises_and_differentiates() {
        let mut e = Encoder::new(0.01);
        assert_eq!(e.measure(0.123, 5.0, 0.1), (0.12, 0.0));
        let (q, r) = e.measure(0.158, 5.0, 0.1);
        assert!(
            (q - 0.16).abs() < 1e-12 && (r - 0.4).abs() < 1e-9,
            "{q} {r}"
        );
        // Two periods since the last reading (a realtime catch-up).
        let (_, r) = e.measure(0.181, 5.0, 0.2);
        assert!((r - 0.1).abs() < 1e-9, "{r}");
        let mut exact = Encoder::new(0.0);
        assert_eq!(exact.measure(0.123, 5.0, 0.1), (0.123, 5.0));
    }

    #[test]
    fn force_sensor_adds_bias_and_noise() {
        let mut g = Gaussian::new(1);
        let mut ideal = ForceSensor::ideal();
        assert_eq!(ideal.measure(2.5, 0.3, 1e-4, &mut g), 2.5);
        let mut biased = ForceSensor::new(0.1, 0.3, 0.0, 0.0, 0.0);
        let n = 50_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| biased.measure(2.0, 0.0, 1e-4, &mut g))
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!((mean - 2.3).abs() < 0.005, "{mean}");
        assert!((var.sqrt() - 0.1).abs() < 0.002, "{}", var.sqrt());
    }

    #[test]
    fn force_sensor_drifts_linearly() {
        // bias(t) = 0.1 + 0.02·t: at t = 2.5 s the offset is 0.15 N.
        let mut g = Gaussian::new(1);
        let mut s = ForceSensor::new(0.0, 0.1, 0.02, 0.0, 0.0);
        assert!((s.measure(1.0, 0.0, 1e-4, &mut g) - 1.1).abs() < 1e-15);
        assert!((s.measure(1.0, 2.5, 1e-4, &mut g) - 1.15).abs() < 1e-15);
    }

    #[test]
    fn force_sensor_bandwidth_is_a_first_order_low_pass() {
        // A step of 1 N after a settled 0 N: the reading k samples on is
        // 1 − e^(−2π·f_c·k·Δt), the continuous step response, exactly.
        let mut g = Gaussian::new(1);
        let (fc, dt) = (1000.0, 1e-4);
        let mut s = ForceSensor::new(0.0, 0.0, 0.0, fc, 0.0);
        assert_eq!(s.measure(0.0, 0.0, dt, &mut g), 0.0);
        for k in 1..=20 {
            let y = s.measure(1.0, k as f64 * dt, dt, &mut g);
            let expect = 1.0 - (-2.0 * core::f64::consts::PI * fc * dt * k as f64).exp();
            assert!((y - expect).abs() < 1e-12, "k {k}: {y} vs {expect}");
        }
        // A catch-up over two periods advances the filter by 2Δt.
        let mut a = ForceSensor::new(0.0, 0.0, 0.0, fc, 0.0);
        let mut b = a.clone();
        a.measure(0.0, 0.0, dt, &mut g);
        b.measure(0.0, 0.0, dt, &mut g);
        a.measure(1.0, dt, dt, &mut g);
        let ya = a.measure(1.0, 2.0 * dt, dt, &mut g);
        let yb = b.measure(1.0, 2.0 * dt, 2.0 * dt, &mut g);
        assert!((ya - yb).abs() < 1e-12);
        // At the corner frequency the gain is 1/√2 (−3 dB): the RMS of a
        // sine there, filtered, over many periods.
        let mut c = ForceSensor::new(0.0, 0.0, 0.0, 100.0, 0.0);
        let dt = 1e-5;
        let (mut sum_in, mut sum_out) = (0.0, 0.0);
        for k in 0..200_000 {
            let t = k as f64 * dt;
            let x = (2.0 * core::f64::consts::PI * 100.0 * t).sin();
            let y = c.measure(x, t, dt, &mut g);
            if k >= 100_000 {
                sum_in += x * x;
                sum_out += y * y;
            }
        }
        let gain = (sum_out / sum_in).sqrt();
        assert!(
            (gain - core::f64::consts::FRAC_1_SQRT_2).abs() < 2e-3,
            "{gain}"
        );
    }

    #[test]
    fn adc_rounds_to_the_nearest_count() {
        assert_eq!(quantise(0.0031, 0.0015), 0.003);
        assert_eq!(quantise(-0.0008, 0.0015), -0.0015);
        assert_eq!(quantise(1.234, 0.0), 1.234);
        let mut g = Gaussian::new(1);
        let mut s = ForceSensor::new(0.0, 0.0, 0.0, 0.0, 0.0015);
        // 2.0004 / 0.0015 = 1333.6 counts: 1334, i.e. 2.001 N.
        let y = s.measure(2.0004, 0.0, 1e-4, &mut g);
        assert!((y - 2.001).abs() < 1e-12, "{y}");
        let p = PiezoSensors {
            noise: 0.0,
            resolution: 0.003,
            channels: 2,
        };
        let mut v = [0.0; MAX_CHANNELS];
        v[0] = 1.0;
        v[1] = -0.0049;
        v[2] = 7.0;
        let out = p.measure(&v, &mut g);
        assert!((out[0] - 333.0 * 0.003).abs() < 1e-12);
        assert!((out[1] + 0.006).abs() < 1e-12);
        assert_eq!(out[2], 0.0, "channels beyond the count read 0");
        // The quantisation error is within half a count, whatever the value.
        for k in 0..1000 {
            let x = -5.0 + 0.01237 * k as f64;
            assert!((quantise(x, 0.003) - x).abs() <= 0.0015 + 1e-12);
        }
    }
}
