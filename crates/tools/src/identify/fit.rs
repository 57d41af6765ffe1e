//! The output-error fit in the frequency domain.
//!
//! At every excited line k the model predicts the averaged outputs from
//! the averaged, exactly known inputs: Ŷ(k) = G(e^{jω_k T}; x)·Ū(k) over
//! all inputs (the hold law's torque is not zero at a plate's line, and
//! this is where it counts). The residual of output i is
//! w_i(k)·(Ȳ_i(k) − Ŷ_i(k)), real and imaginary parts, with
//! w_i(k) = 1/σ_i(k) from the period-to-period noise of Ȳ_i(k) (a line the
//! noise or a leftover transient spoils counts for less). σ_i(k)² is kept
//! above (10⁻³·RMS of Ȳ_i)², so that a noise-free simulation weighs each
//! channel by its own size instead of by round-off.
//!
//! The minimiser is MINPACK's Levenberg–Marquardt (`rmpfit`, the CMPFIT
//! port) on the log-scales of [`super::model::GreyBox`], with bounds. The
//! standard error of each log-scale is √((JᵀWJ)⁻¹_ii·σ̂²) with
//! σ̂² = χ²/(residuals − parameters) (the covariance at the optimum,
//! scaled by the residual's own level); the value's standard error follows
//! by the delta method, |value|·σ_x.

use core::fmt;
use std::time::Instant;

use nalgebra::DMatrix;
use rmpfit::{MPConfig, MPFitter, MPPar, MPResult};

use super::frf::{C64, Frf};
use super::model::{GreyBox, ModelFailure, Param};

/// Relative noise floor of the weights (see the module docs).
pub const WEIGHT_FLOOR: f64 = 1e-3;

/// Options of the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Levenberg–Marquardt iterations at most.
    pub max_iterations: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self { max_iterations: 60 }
    }
}

/// One fitted parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Which.
    pub param: Param,
    /// Its starting value (the config's).
    pub initial: f64,
    /// The fitted value.
    pub value: f64,
    /// Its standard error (same unit).
    pub std_error: f64,
    /// Whether the fit ended on one of its bounds (a factor 4, or 30 for
    /// damping, from the start): the value is then a limit, not an
    /// estimate.
    pub at_bound: bool,
}

/// How well one output channel is explained.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelFit {
    /// "theta", "v_ps[0]", …
    pub name: String,
    /// ‖Ȳ − Ŷ‖ / ‖Ȳ‖ over the lines [-].
    pub residual: f64,
    /// Variance accounted for, 1 − residual² [-].
    pub vaf: f64,
    /// Mean coherence over the lines [0, 1].
    pub coherence: f64,
    /// Coherence weighted by the output's power at each line [0, 1].
    pub coherent_power: f64,
}

/// The result of a fit.
#[derive(Debug, Clone)]
pub struct Fit {
    /// The fitted log-scales.
    pub x: Vec<f64>,
    /// One per parameter of the grey box.
    pub estimates: Vec<Estimate>,
    /// One per output.
    pub channels: Vec<ChannelFit>,
    /// χ² of the weighted residuals at the optimum, and at the start.
    pub chi2: f64,
    /// χ² at the start.
    pub chi2_initial: f64,
    /// Residuals minus free parameters.
    pub dof: usize,
    /// Levenberg–Marquardt iterations and model evaluations.
    pub iterations: usize,
    /// Model evaluations.
    pub evaluations: usize,
    /// What MINPACK said about convergence.
    pub convergence: String,
    /// The model's outputs Ŷ(k) at each line, and G at each line.
    pub predicted: Vec<Vec<C64>>,
    /// G(e^{jωT}) at each line (outputs × inputs).
    pub g: Vec<DMatrix<C64>>,
    /// Wall time of the fit [s].
    pub seconds: f64,
}

impl Fit {
    /// χ²/dof.
    pub fn chi2_reduced(&self) -> f64 {
        self.chi2 / self.dof.max(1) as f64
    }
}

/// Why the fit failed.
#[derive(Debug, Clone, PartialEq)]
pub enum FitError {
    /// The model could not be built or sampled at some candidate.
    Model(ModelFailure),
    /// The minimiser refused or failed.
    Minimiser(String),
    /// The responses do not match the model's inputs and outputs.
    Shape(String),
}

impl fmt::Display for FitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Model(e) => write!(f, "fit: {e}"),
            Self::Minimiser(e) => write!(f, "fit: Levenberg–Marquardt: {e}"),
            Self::Shape(e) => write!(f, "fit: {e}"),
        }
    }
}

impl std::error::Error for FitError {}

struct Problem<'a> {
    grey: &'a GreyBox,
    frf: &'a Frf,
    omegas: Vec<f64>,
    /// w_i(k), line-major.
    weights: Vec<f64>,
    pars: Vec<MPPar>,
    cfg: MPConfig,
    evaluations: usize,
    failure: Option<ModelFailure>,
}

impl Problem<'_> {
    fn residuals(&self, g: &[DMatrix<C64>], out: &mut [f64]) {
        let no = self.frf.outputs;
        for (l, (line, gl)) in self.frf.lines.iter().zip(g).enumerate() {
            for i in 0..no {
                let pred: C64 = (0..self.frf.inputs).map(|j| gl[(i, j)] * line.u[j]).sum();
                let e = (line.y[i] - pred) * self.weights[l * no + i];
                out[2 * (l * no + i)] = e.re;
                out[2 * (l * no + i) + 1] = e.im;
            }
        }
    }
}

impl MPFitter for Problem<'_> {
    fn eval(&mut self, params: &[f64], deviates: &mut [f64]) -> MPResult<()> {
        self.evaluations += 1;
        match self.grey.response(params, &self.omegas) {
            Ok(g) => {
                self.residuals(&g, deviates);
                Ok(())
            }
            Err(e) => {
                self.failure = Some(e);
                Err(rmpfit::MPError::Eval)
            }
        }
    }

    fn number_of_points(&self) -> usize {
        2 * self.frf.lines.len() * self.frf.outputs
    }

    fn config(&self) -> &MPConfig {
        &self.cfg
    }

    fn parameters(&self) -> &[MPPar] {
        &self.pars
    }
}

/// The weights w_i(k) of the residuals, line-major.
pub fn weights(frf: &Frf) -> Vec<f64> {
    let no = frf.outputs;
    let nl = frf.lines.len().max(1) as f64;
    let floor: Vec<f64> = (0..no)
        .map(|i| {
            let ms = frf.lines.iter().map(|l| l.y[i].norm_sqr()).sum::<f64>() / nl;
            (WEIGHT_FLOOR * WEIGHT_FLOOR * ms).max(f64::MIN_POSITIVE)
        })
        .collect();
    frf.lines
        .iter()
        .flat_map(|l| (0..no).map(move |i| (i, l)))
        .map(|(i, l)| 1.0 / l.y_var[i].max(floor[i]).sqrt())
        .collect()
}

/// Fits `grey`'s parameters to the averaged spectra of `frf`. `names`
/// names the outputs (θ, then each v_ps).
pub fn fit(
    grey: &GreyBox,
    frf: &Frf,
    names: &[String],
    opts: &FitOptions,
) -> Result<Fit, FitError> {
    let start = Instant::now();
    let m = grey.base.channels();
    if frf.inputs != 1 + m || frf.outputs != 1 + m || names.len() != frf.outputs {
        return Err(FitError::Shape(format!(
            "expected {} inputs and outputs (τ and {m} plates; θ and {m} sensors) with names, \
             got {} inputs, {} outputs, {} names",
            1 + m,
            frf.inputs,
            frf.outputs,
            names.len()
        )));
    }
    let np = grey.params.len();
    let pars: Vec<MPPar> = grey
        .params
        .iter()
        .map(|p| {
            let (lo, hi) = p.log_bounds();
            MPPar {
                limited_low: true,
                limited_up: true,
                limit_low: lo,
                limit_up: hi,
                step: 1e-6,
                ..MPPar::new()
            }
        })
        .collect();
    let mut cfg = MPConfig::new();
    cfg.max_iter = opts.max_iterations;
    cfg.ftol = 1e-8;
    cfg.xtol = 1e-8;
    let mut problem = Problem {
        grey,
        frf,
        omegas: frf.lines.iter().map(|l| l.omega).collect(),
        weights: weights(frf),
        pars,
        cfg,
        evaluations: 0,
        failure: None,
    };
    let mut x = vec![0.0; np];
    let status = problem
        .mpfit(&mut x)
        .map_err(|e| match problem.failure.take() {
            Some(f) => FitError::Model(f),
            None => FitError::Minimiser(e.to_string()),
        })?;
    let evaluations = problem.evaluations;
    let g = grey
        .response(&x, &problem.omegas)
        .map_err(FitError::Model)?;
    let n_res = problem.number_of_points();
    let dof = n_res.saturating_sub(status.n_free).max(1);
    let sigma2 = status.best_norm / dof as f64;
    let estimates = grey
        .params
        .iter()
        .enumerate()
        .map(|(k, &p)| {
            let var = status.covar[k * np + k].max(0.0) * sigma2;
            let value = grey.value(k, x[k]);
            let (lo, hi) = p.log_bounds();
            Estimate {
                param: p,
                initial: grey.initial(p),
                value,
                std_error: value.abs() * var.sqrt(),
                at_bound: x[k] <= lo + 1e-9 || x[k] >= hi - 1e-9,
            }
        })
        .collect();
    let no = frf.outputs;
    let predicted: Vec<Vec<C64>> = frf
        .lines
        .iter()
        .zip(&g)
        .map(|(line, gl)| {
            (0..no)
                .map(|i| (0..frf.inputs).map(|j| gl[(i, j)] * line.u[j]).sum())
                .collect()
        })
        .collect();
    let channels = (0..no)
        .map(|i| {
            let (num, den) = frf
                .lines
                .iter()
                .zip(&predicted)
                .fold((0.0, 0.0), |(a, b), (l, p)| {
                    (a + (l.y[i] - p[i]).norm_sqr(), b + l.y[i].norm_sqr())
                });
            let residual = if den > 0.0 {
                (num / den).sqrt()
            } else {
                f64::INFINITY
            };
            ChannelFit {
                name: names[i].clone(),
                residual,
                vaf: 1.0 - residual * residual,
                coherence: frf.mean_coherence(i),
                coherent_power: frf.coherent_power(i),
            }
        })
        .collect();
    Ok(Fit {
        x,
        estimates,
        channels,
        chi2: status.best_norm,
        chi2_initial: status.orig_norm,
        dof,
        iterations: status.n_iter,
        evaluations,
        convergence: status.success.to_string(),
        predicted,
        g,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The quality gate's thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Every channel's coherent power share must reach this [0, 1].
    pub min_coherence: f64,
    /// Every channel's normalised residual must stay below this [-].
    pub max_residual: f64,
}

impl Default for Gate {
    fn default() -> Self {
        Self {
            min_coherence: 0.5,
            max_residual: 0.3,
        }
    }
}

impl Gate {
    /// What is wrong with the fit, one sentence per failing channel;
    /// empty if it passes.
    pub fn judge(&self, fit: &Fit) -> Vec<String> {
        let mut out = Vec::new();
        for c in &fit.channels {
            if c.coherent_power.is_nan() || c.coherent_power < self.min_coherence {
                out.push(format!(
                    "{}: coherence too low ({:.3} of the output's power is coherent with the \
                     excitation, at least {:.3} needed; mean coherence {:.3}): the sensor noise \
                     or a disturbance dominates the response",
                    c.name, c.coherent_power, self.min_coherence, c.coherence
                ));
            }
            if c.residual.is_nan() || c.residual > self.max_residual {
                out.push(format!(
                    "{}: residual too large (‖Ȳ − Ŷ‖/‖Ȳ‖ = {:.3}, at most {:.3} accepted; VAF \
                     {:.1} %): the model does not explain the measured response",
                    c.name,
                    c.residual,
                    self.max_residual,
                    100.0 * c.vaf
                ));
            }
        }
        out
    }
}
