//! Helpers shared by the plant-sim integration tests.
#![allow(dead_code)]

use flexlink_model::config::Config;
use flexlink_model::model::StructuralModel;
use flexlink_protocol::{Command, MAX_CHANNELS, Measurement};
use nalgebra::DMatrix;
use plant_sim::LinkParams;
use plant_sim::devices::{SensorModel, sensor_matrix};

/// The embedded default config.
pub fn cfg() -> Config {
    Config::embedded_default().unwrap()
}

/// Link parameters of `cfg` with `modes` modes and the given sub-steps.
pub fn params(cfg: &Config, modes: usize, substeps: u32) -> (StructuralModel, LinkParams) {
    let mut c = cfg.clone();
    c.plant.modes = modes;
    let model = StructuralModel::plant(&c).unwrap();
    let p = LinkParams {
        model: model.rotating(),
        sensor: sensor_matrix(&model, SensorModel::Eq7),
        contact_stiffness: c.contact.stiffness,
        restitution: c.contact.restitution,
        surface_y: c.scenario.surface_y,
        period: 1.0 / c.control.rate_hz,
        substeps,
        coulomb_friction: c.hub.coulomb_friction,
    };
    (model, p)
}

/// The same with B = 0 (B_h = 0, ζ = 0).
pub fn undamped(cfg: &Config, modes: usize, substeps: u32) -> (StructuralModel, LinkParams) {
    let (m, mut p) = params(cfg, modes, substeps);
    let d = p.model.damping.nrows();
    p.model.damping = DMatrix::zeros(d, d);
    (m, p)
}

/// A command with torque `tau` and voltages `v` on all channels given.
pub fn command(seq: u64, tau: f64, v: &[f64]) -> Command {
    let mut v_pa = [0.0; MAX_CHANNELS];
    v_pa[..v.len()].copy_from_slice(v);
    Command {
        seq,
        stamp_ns: 0,
        measurement_seq: seq,
        torque: tau,
        v_pa,
        channels: v.len() as u32,
        enable: 1,
        mode: 1,
        faults: 0,
    }
}

/// A small deterministic controller for scenario runs: a joint PD towards
/// a set point beyond the surface and a velocity-like piezo feedback from
/// the change of v_ps. Not the flexlink laws; just a realistic load.
pub struct TestController {
    seq: u64,
    prev_vps: [f64; MAX_CHANNELS],
    pub theta_ref: f64,
}

impl TestController {
    pub fn new(theta_ref: f64) -> Self {
        Self {
            seq: 0,
            prev_vps: [0.0; MAX_CHANNELS],
            theta_ref,
        }
    }

    pub fn answer(&mut self, m: &Measurement) -> Command {
        self.seq += 1;
        let tau = 20.0 * (self.theta_ref - m.theta) - 2.8 * m.theta_dot;
        let n = m.channels as usize;
        let mut v = [0.0; MAX_CHANNELS];
        for (i, vi) in v.iter_mut().enumerate().take(n.min(MAX_CHANNELS)) {
            // −G2·dv_ps/dt with G2 = 1e-3 s, backward difference at 10 kHz.
            *vi = -1e-3 * (m.v_ps[i] - self.prev_vps[i]) * 1e4;
            self.prev_vps[i] = m.v_ps[i];
        }
        let mut c = command(self.seq, tau, &v[..n.min(MAX_CHANNELS)]);
        c.measurement_seq = m.seq;
        c
    }
}

/// The bytes of a measurement (repr(C), no padding holes that matter:
/// every field is 8- or 4-byte and the struct is 8-aligned with even u32s).
pub fn bytes(m: &Measurement) -> Vec<u8> {
    let p = m as *const Measurement as *const u8;
    // SAFETY: Measurement is repr(C) plain old data; reading its bytes is fine.
    unsafe { std::slice::from_raw_parts(p, core::mem::size_of::<Measurement>()) }.to_vec()
}
