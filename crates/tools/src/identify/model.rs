//! The grey-box model the fit updates: the configured link with some of
//! its physical parameters scaled, sampled exactly as the synthesis and
//! the start-up check sample it.
//!
//! A candidate is the config `C` with each fitted parameter multiplied by
//! s = e^x (x is what the optimiser moves, so a positive quantity stays
//! positive and a factor of 2 up or down is the same step). From it the
//! plant is built by the same code every analysis uses:
//! [`flexlink_model::stability::robust::configured_plant`] (the FE model of the
//! stepped beam in `plant.modes` modes, the sensor of `plant.exact_sensor`,
//! `plant.amplifier_bandwidth_hz`, `plant.output_delay`), sampled by
//! [`flexlink_model::stability::closed_loop::PlantCase::sample`] in free motion
//! (zero-order hold, the amplifier lag, the delay split of the period).
//! Its transfer from the commanded u = [τ, v_pa] of cycle n to the
//! measured y = [θ, v_ps] of the same cycle's record is
//! G(z) = C_y·(zI − A)⁻¹·(B₀ + B₁·z⁻¹): the measurement a cycle uses was
//! taken before its command, so G has the one-period delay of the loop.
//!
//! The sensor constant α is fitted through `piezo.material.eps33_rel`: α is
//! inversely proportional to the sensor plates' capacitance, which ε33
//! sets and which nothing else in the model uses, so moving ε33 moves α
//! alone (the fit reports α's own ratio, fitted over configured).

use nalgebra::DMatrix;

use super::frf::C64;
use flexlink_model::config::Config;
use flexlink_model::model::StructuralModel;
use flexlink_model::stability::closed_loop::{PlantCase, Regime};
use flexlink_model::stability::robust::configured_plant;

/// A physical parameter the fit may move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    /// `beam.flexural_rigidity`, E_b·I_b [N·m²].
    FlexuralRigidity,
    /// `beam.mass_per_length`, m_b [kg/m].
    MassPerLength,
    /// The structural damping ratio ζ of flexible mode i (0-based) [-].
    ModalDamping(usize),
    /// `piezo.material.d31` [m/V] (its magnitude scales).
    D31,
    /// The sensor constant α of Eq. 7, through `piezo.material.eps33_rel`.
    SensorConstant,
    /// `tip.mass`, M_t [kg].
    TipMass,
    /// `hub.inertia`, J_h [kg·m²].
    HubInertia,
    /// `hub.damping`, B_h [N·m·s/rad].
    HubDamping,
}

impl Param {
    /// The config key the fitted value goes to.
    pub fn key(self) -> String {
        match self {
            Self::FlexuralRigidity => "beam.flexural_rigidity".into(),
            Self::MassPerLength => "beam.mass_per_length".into(),
            Self::ModalDamping(i) => format!("model.modal_damping[{i}]"),
            Self::D31 => "piezo.material.d31".into(),
            Self::SensorConstant => "piezo.material.eps33_rel".into(),
            Self::TipMass => "tip.mass".into(),
            Self::HubInertia => "hub.inertia".into(),
            Self::HubDamping => "hub.damping".into(),
        }
    }

    /// A short name with its unit, for tables.
    pub fn label(self) -> String {
        match self {
            Self::FlexuralRigidity => "E_b·I_b [N·m²]".into(),
            Self::MassPerLength => "m_b [kg/m]".into(),
            Self::ModalDamping(i) => format!("ζ_{} [-]", i + 1),
            Self::D31 => "d31 [m/V]".into(),
            Self::SensorConstant => "ε33/ε0 (α ∝ 1/ε33) [-]".into(),
            Self::TipMass => "M_t [kg]".into(),
            Self::HubInertia => "J_h [kg·m²]".into(),
            Self::HubDamping => "B_h [N·m·s/rad]".into(),
        }
    }

    /// How far from the start the fit may take the scale, as ln(s) bounds.
    pub fn log_bounds(self) -> (f64, f64) {
        match self {
            // Structural damping is the least known: 0.05 % … 20 % from 1 %.
            Self::ModalDamping(_) => (-(30f64.ln()), 30f64.ln()),
            Self::HubDamping => (-(100f64.ln()), 100f64.ln()),
            _ => (-(4f64.ln()), 4f64.ln()),
        }
    }
}

/// Why a candidate could not be evaluated.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFailure(pub String);

impl std::fmt::Display for ModelFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ModelFailure {}

/// The base config and the parameters moved, with their starting values.
#[derive(Debug, Clone)]
pub struct GreyBox {
    /// The config the fit starts from.
    pub base: Config,
    /// The fitted parameters, in the order of the parameter vector.
    pub params: Vec<Param>,
    /// The base model's modal damping ratios, one per plant mode.
    pub zeta0: Vec<f64>,
    /// The base model's clamped frequencies [rad/s].
    pub omega0: Vec<f64>,
}

impl GreyBox {
    /// The parameters of `base` the fit moves, for an experiment whose
    /// highest line is `omega_max` [rad/s]: the structural damping of each
    /// mode whose clamped frequency lies within 1.2·omega_max (the others
    /// barely show), and every other parameter whose starting value is not
    /// 0 (a log scale cannot leave 0).
    pub fn new(base: &Config, omega_max: f64) -> Result<Self, ModelFailure> {
        let model = StructuralModel::plant(base)
            .map_err(|e| ModelFailure(format!("plant model of the config: {e}")))?;
        let zeta0: Vec<f64> = model.zeta.iter().copied().collect();
        let omega0: Vec<f64> = model.omega.iter().copied().collect();
        let mut params = vec![Param::FlexuralRigidity, Param::MassPerLength];
        for (i, (&w, &z)) in omega0.iter().zip(&zeta0).enumerate() {
            if w <= 1.2 * omega_max && z > 0.0 {
                params.push(Param::ModalDamping(i));
            }
        }
        params.push(Param::D31);
        params.push(Param::SensorConstant);
        if base.tip.mass > 0.0 {
            params.push(Param::TipMass);
        }
        params.push(Param::HubInertia);
        if base.hub.damping > 0.0 {
            params.push(Param::HubDamping);
        }
        Ok(Self {
            base: base.clone(),
            params,
            zeta0,
            omega0,
        })
    }

    /// The starting value of a parameter (physical units).
    pub fn initial(&self, p: Param) -> f64 {
        let c = &self.base;
        match p {
            Param::FlexuralRigidity => c.beam.flexural_rigidity,
            Param::MassPerLength => c.beam.mass_per_length,
            Param::ModalDamping(i) => self.zeta0[i],
            Param::D31 => c.piezo.material.d31,
            Param::SensorConstant => c.piezo.material.eps33_rel,
            Param::TipMass => c.tip.mass,
            Param::HubInertia => c.hub.inertia,
            Param::HubDamping => c.hub.damping,
        }
    }

    /// The physical value of parameter `k` at log-scale `x`.
    pub fn value(&self, k: usize, x: f64) -> f64 {
        let p = self.params[k];
        match p {
            // α rises as ε33 falls.
            Param::SensorConstant => self.initial(p) / x.exp(),
            _ => self.initial(p) * x.exp(),
        }
    }

    /// The config of the candidate `x` (the modal damping per mode is in
    /// [`GreyBox::zeta`], since the config's own form of it may be one
    /// value for all modes).
    pub fn config(&self, x: &[f64]) -> Config {
        let mut c = self.base.clone();
        for (k, &p) in self.params.iter().enumerate() {
            let v = self.value(k, x[k]);
            match p {
                Param::FlexuralRigidity => c.beam.flexural_rigidity = v,
                Param::MassPerLength => c.beam.mass_per_length = v,
                Param::ModalDamping(_) => {}
                Param::D31 => c.piezo.material.d31 = v,
                Param::SensorConstant => c.piezo.material.eps33_rel = v,
                Param::TipMass => c.tip.mass = v,
                Param::HubInertia => c.hub.inertia = v,
                Param::HubDamping => c.hub.damping = v,
            }
        }
        c
    }

    /// The modal damping ratio of every plant mode at `x`.
    pub fn zeta(&self, x: &[f64]) -> Vec<f64> {
        let mut z = self.zeta0.clone();
        for (k, &p) in self.params.iter().enumerate() {
            if let Param::ModalDamping(i) = p {
                z[i] = self.value(k, x[k]);
            }
        }
        z
    }

    /// The plant of the candidate `x`.
    pub fn plant(&self, x: &[f64]) -> Result<PlantCase, ModelFailure> {
        let cfg = self.config(x);
        let mut case = configured_plant(&cfg)
            .map_err(|e| ModelFailure(format!("candidate plant: {e}")))?
            .case;
        with_damping(&mut case.model, &self.zeta(x));
        Ok(case)
    }

    /// G(e^{jωT}) of the candidate `x` at each of `omegas` [rad/s]:
    /// (1 + m) outputs [θ, v_ps] × (1 + m) inputs [τ, v_pa].
    pub fn response(&self, x: &[f64], omegas: &[f64]) -> Result<Vec<DMatrix<C64>>, ModelFailure> {
        let case = self.plant(x)?;
        response(&case, self.base.period(), omegas)
    }
}

/// Sets the structural model's modal damping ratios (and C_b with them).
pub fn with_damping(model: &mut StructuralModel, zeta: &[f64]) {
    for (i, &z) in zeta.iter().enumerate().take(model.modes()) {
        model.zeta[i] = z;
        model.c_b[(i, i)] = 2.0 * z * model.omega[i];
    }
}

/// The discrete transfer G(e^{jωT}) of `case` sampled at `period` [s] in
/// free motion, from u = [τ, v_pa] of a cycle to y = [θ, v_ps] measured
/// at the start of that cycle, at each of `omegas` [rad/s].
pub fn response(
    case: &PlantCase,
    period: f64,
    omegas: &[f64],
) -> Result<Vec<DMatrix<C64>>, ModelFailure> {
    let s = case
        .sample(Regime::Flight, period)
        .map_err(|e| ModelFailure(format!("sampled plant: {e}")))?;
    let n = s.a.nrows();
    let nu = s.b_new.ncols();
    let m = nu - 1;
    // Rows θ and v_ps of y = [θ, θ̇, f, v_ps].
    let rows: Vec<usize> = std::iter::once(0).chain(3..3 + m).collect();
    let c = DMatrix::from_fn(rows.len(), n, |i, j| C64::new(s.c[(rows[i], j)], 0.0));
    let a = s.a.map(|v| C64::new(v, 0.0));
    let b0 = s.b_new.map(|v| C64::new(v, 0.0));
    let b1 = s.b_prev.map(|v| C64::new(v, 0.0));
    let mut out = Vec::with_capacity(omegas.len());
    for &w in omegas {
        let z = C64::from_polar(1.0, w * period);
        let mut mz = -&a;
        for i in 0..n {
            mz[(i, i)] += z;
        }
        let rhs = &b0 + &b1 / z;
        let x = mz.lu().solve(&rhs).ok_or_else(|| {
            ModelFailure(format!(
                "the sampled plant has a pole on the unit circle at {w:.3} rad/s"
            ))
        })?;
        out.push(&c * x);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_response_is_the_sampled_plant_run_in_time() {
        // Drive the sampled plant with a cosine on plate 2 (input 2) and
        // read θ and v_ps of the same cycle, before its command acts:
        // after the transients their fundamental over whole periods is G's
        // column 2 times the input's.
        let cfg = Config::embedded_default().unwrap();
        let case = configured_plant(&cfg).unwrap().case;
        let t = cfg.period();
        let s = case.sample(Regime::Flight, t).unwrap();
        let per = 270; // samples per period: 37.04 Hz at 10 kHz
        let w = std::f64::consts::TAU / (per as f64 * t);
        let g = response(&case, t, &[w]).unwrap().remove(0);
        let (n, nu, m) = (s.a.nrows(), s.b_new.ncols(), case.model.channels());
        let mut x = nalgebra::DVector::zeros(n);
        let mut u_prev = nalgebra::DVector::zeros(nu);
        // 60 s: the rigid mode (B_h/J ≈ 0.5 1/s) and mode 1 (ζω ≈ 0.23
        // 1/s) have decayed to well below 1e-4 of the response.
        let total = per * 2200;
        let meas = total - per * 20;
        let mut acc = vec![C64::new(0.0, 0.0); 1 + m];
        let mut acc_u = C64::new(0.0, 0.0);
        for k in 0..total {
            let ph = w * k as f64 * t;
            let mut u = nalgebra::DVector::zeros(nu);
            u[2] = 10.0 * ph.cos();
            let y = &s.c * &x;
            if k >= meas {
                let e = C64::from_polar(1.0, -ph);
                acc[0] += e * y[0];
                for j in 0..m {
                    acc[1 + j] += e * y[3 + j];
                }
                acc_u += e * u[2];
            }
            x = &s.a * &x + &s.b_new * &u + &s.b_prev * &u_prev;
            u_prev = u;
        }
        for (i, a) in acc.iter().enumerate() {
            let h = a / acc_u;
            let gi = g[(i, 2)];
            assert!(
                (h - gi).norm() < 1e-3 * gi.norm(),
                "output {i}: simulated {h} vs G {gi}"
            );
        }
    }
}
