//! The flexlink profile's damping law: multivariable rate feedback from
//! every sensor to every actuator, with roll-off, synthesised on the exact
//! sampled loop (see `flexlink design` and [`crate::stability::closed_loop`]).
//!
//! # Why not Eq. 10 alone
//! Eq. 10 feeds the piezo sensor voltages back to the piezo actuators only.
//! It is collocated, so in continuous time it cannot destabilise a mode, but
//! it is also blind to what matters in contact: the tip bouncing on the
//! surface (a mode near 180 rad/s in which the tip mass rides on the Hertz
//! stiffness and the hub moves against it), which the piezo sensors near the
//! clamp barely see and the free-mode design never targets. The force sensor
//! sees that mode directly (ḟ is the tip's velocity into the surface times
//! the contact stiffness), and the joint motor has about as much authority
//! on it as all four piezo channels at full voltage. This law therefore uses
//! all of them: u = −K·r, where the rates r come from the joint rate, the
//! force and the sensor voltages, and u holds the joint torque correction
//! and the piezo voltages.
//!
//! # The law (continuous form; it runs as its exact Tustin discretisation)
//! With m piezo channels, s the Laplace variable:
//!
//! ```text
//! L(s) = ω_r² / (s² + 2ζ_r ω_r s + ω_r²)            sensor roll-off
//! W(s) = s / (s + ω_w)                                 washout of θ̇ for the piezos
//! T(s) = ω_t² / (s² + 2ζ_t ω_t s + ω_t²)             torque roll-off
//!
//! r_τ = [θ̇,   s·L·f, s·L·v_ps,1 … s·L·v_ps,m]       (2 + m rates)
//! r_v = [W·θ̇, s·L·f, s·L·v_ps,1 … s·L·v_ps,m]
//! τ_fb = −T(s)·(K_0 · r_τ)                          [N·m], added to Eq. 9 in contact
//! v_pa = −K_{1..m} · r_v                             [V]
//! ```
//!
//! K is (1 + m) × (2 + m): row 0 in N·m per rate, rows 1…m in V per rate;
//! column 0 per rad/s of θ̇, column 1 per N/s of ḟ, columns 2… per V/s of
//! v̇_ps. The roll-off L keeps the loop gain on the high modes (whose piezo
//! coupling grows with curvature) from turning sampling lag into negative
//! damping; the washout keeps the slow hub motion of the approach
//! (θ̇ ≈ 0.2 rad/s for a long time) from parking the amplifiers at a
//! constant voltage; the torque roll-off keeps the motor from chattering at
//! the beam's third mode.
//!
//! # Signs and frames
//! θ̇ [rad/s], f [N] (+ in compression) and v_ps [V] as in
//! [`flexlink_protocol`]; τ_fb [N·m] + towards the surface; v_pa [V] with the
//! protocol's bimorph sign. A negative K_0,1 (as synthesised) pushes the
//! joint forward while the force rises: in the bouncing mode the hub moves
//! against the tip, so that torque opposes the hub's motion and damps it.
//!
//! # Real time
//! the loop's `RateFeedback::step` (in the controller library) is one fixed-size state-space update,
//! x⁺ = A·x + B·y, u = C·x + D·y, on nalgebra static matrices padded to
//! [`MAX_STATES`] × [`MAX_INPUTS`] (padding is exactly zero, so it changes
//! nothing); no branch depends on m, nothing allocates. The discretisation
//! and the steady-state priming matrix are computed once at start-up by
//! [`RateFeedbackDesign::discretise`], and the same [`DiscreteSs`] is what
//! the stability analysis closes around the plant — the law that is checked
//! is the law that runs.

use core::fmt;

use nalgebra::{DMatrix, SMatrix, SVector};

use flexlink_protocol::MAX_CHANNELS;

use crate::config::FlexlinkGains;

/// States of the largest law: 2 per filtered signal (f and m sensor
/// voltages), 1 washout, 2 torque roll-off.
pub const MAX_STATES: usize = 2 * (1 + MAX_CHANNELS) + 3;
/// Inputs y = [θ, θ̇, f, v_ps,1 … v_ps,m].
pub const MAX_INPUTS: usize = 3 + MAX_CHANNELS;
/// Outputs u = [τ_fb, v_pa,1 … v_pa,m].
pub const MAX_OUTPUTS: usize = 1 + MAX_CHANNELS;

/// Input index of θ [rad].
pub const Y_THETA: usize = 0;
/// Input index of θ̇ [rad/s].
pub const Y_THETA_DOT: usize = 1;
/// Input index of the contact force f [N].
pub const Y_FORCE: usize = 2;
/// Input index of the first sensor voltage v_ps,1 [V].
pub const Y_VPS: usize = 3;

/// The law's input vector, zero beyond 3 + m.
pub type LawInput = SVector<f64, MAX_INPUTS>;
/// The law's output vector [τ_fb, v_pa], zero beyond 1 + m.
pub type LawOutput = SVector<f64, MAX_OUTPUTS>;

/// A second-order low-pass ω²/(s² + 2ζωs + ω²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollOff {
    /// Corner frequency ω [rad/s], > 0.
    pub omega: f64,
    /// Damping ratio ζ [-], > 0.
    pub zeta: f64,
}

/// Why a [`RateFeedbackDesign`] cannot be built or discretised.
#[derive(Debug, Clone, PartialEq)]
pub enum RateFeedbackError {
    /// The channel count is outside 1..=[`MAX_CHANNELS`].
    Channels {
        /// The count given.
        got: usize,
    },
    /// K does not have the shape (1 + m) × (2 + m).
    Shape {
        /// (rows, columns) expected.
        expected: (usize, usize),
        /// (rows, columns) given.
        got: (usize, usize),
    },
    /// A parameter is non-finite or outside its range.
    Parameter {
        /// The parameter's name (as in the gains file).
        name: &'static str,
        /// Its value.
        value: f64,
        /// The rule it broke.
        rule: &'static str,
    },
    /// I − (T/2)·A is singular (a filter pole at s = 2/T): no Tustin map.
    Singular,
}

impl fmt::Display for RateFeedbackError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Channels { got } => write!(
                f,
                "{got} piezo channels: expected 1..={MAX_CHANNELS} for the rate-feedback law"
            ),
            Self::Shape { expected, got } => write!(
                f,
                "rate_gain is {}x{}: expected {}x{} (1 + channels rows, 2 + channels columns)",
                got.0, got.1, expected.0, expected.1
            ),
            Self::Parameter { name, value, rule } => write!(f, "{name} = {value:e}: {rule}"),
            Self::Singular => write!(
                f,
                "the rate-feedback filters have a pole at s = 2/T: no Tustin discretisation"
            ),
        }
    }
}

impl std::error::Error for RateFeedbackError {}

/// The continuous-time parameters of the law (what the gains file holds).
#[derive(Debug, Clone, PartialEq)]
pub struct RateFeedbackDesign {
    /// K, (1 + m) × (2 + m), see the module docs for units.
    pub k: DMatrix<f64>,
    /// L(s), the roll-off of f and v_ps before differentiation.
    pub sensor_rolloff: RollOff,
    /// T(s), the roll-off of the torque correction.
    pub torque_rolloff: RollOff,
    /// ω_w of the θ̇ washout for the piezo rows [rad/s], > 0.
    pub washout: f64,
}

/// A continuous state-space system (ẋ = A x + B y, u = C x + D y).
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousSs {
    /// A.
    pub a: DMatrix<f64>,
    /// B.
    pub b: DMatrix<f64>,
    /// C.
    pub c: DMatrix<f64>,
    /// D.
    pub d: DMatrix<f64>,
}

fn positive(name: &'static str, value: f64) -> Result<(), RateFeedbackError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(RateFeedbackError::Parameter {
            name,
            value,
            rule: "must be finite and > 0",
        })
    }
}

impl RateFeedbackDesign {
    /// The law of a gains file (checked by [`Self::validate`]).
    pub fn from_gains(g: &FlexlinkGains) -> Result<Self, RateFeedbackError> {
        let rows = g.rate_gain.len();
        let cols = g.rate_gain.first().map_or(0, Vec::len);
        if g.rate_gain.iter().any(|r| r.len() != cols) {
            return Err(RateFeedbackError::Shape {
                expected: (rows, rows + 1),
                got: (rows, cols),
            });
        }
        let d = Self {
            k: DMatrix::from_fn(rows, cols, |i, j| g.rate_gain[i][j]),
            sensor_rolloff: RollOff {
                omega: g.sensor_rolloff_rad_s,
                zeta: g.sensor_rolloff_damping,
            },
            torque_rolloff: RollOff {
                omega: g.torque_rolloff_rad_s,
                zeta: g.torque_rolloff_damping,
            },
            washout: g.washout_rad_s,
        };
        d.validate()?;
        Ok(d)
    }

    /// The gains file of this law.
    pub fn to_gains(&self, source: impl Into<String>) -> FlexlinkGains {
        FlexlinkGains {
            source: source.into(),
            rate_gain: (0..self.k.nrows())
                .map(|i| (0..self.k.ncols()).map(|j| self.k[(i, j)]).collect())
                .collect(),
            sensor_rolloff_rad_s: self.sensor_rolloff.omega,
            sensor_rolloff_damping: self.sensor_rolloff.zeta,
            torque_rolloff_rad_s: self.torque_rolloff.omega,
            torque_rolloff_damping: self.torque_rolloff.zeta,
            washout_rad_s: self.washout,
            verified: None,
        }
    }

    /// The channel count m (K has 1 + m rows).
    pub fn channels(&self) -> usize {
        self.k.nrows().saturating_sub(1)
    }

    /// Checks shapes and ranges.
    pub fn validate(&self) -> Result<(), RateFeedbackError> {
        let m = self.channels();
        if !(1..=MAX_CHANNELS).contains(&m) {
            return Err(RateFeedbackError::Channels { got: m });
        }
        if self.k.shape() != (1 + m, 2 + m) {
            return Err(RateFeedbackError::Shape {
                expected: (1 + m, 2 + m),
                got: self.k.shape(),
            });
        }
        if let Some(&x) = self.k.iter().find(|x| !x.is_finite()) {
            return Err(RateFeedbackError::Parameter {
                name: "rate_gain",
                value: x,
                rule: "every entry must be finite",
            });
        }
        positive("sensor_rolloff_rad_s", self.sensor_rolloff.omega)?;
        positive("sensor_rolloff_damping", self.sensor_rolloff.zeta)?;
        positive("torque_rolloff_rad_s", self.torque_rolloff.omega)?;
        positive("torque_rolloff_damping", self.torque_rolloff.zeta)?;
        positive("washout_rad_s", self.washout)?;
        Ok(())
    }

    /// The law as a continuous state-space system from y = [θ, θ̇, f,
    /// v_ps] (3 + m) to u = [τ_fb, v_pa] (1 + m), with 2(1 + m) + 3 states
    /// ordered [L-filter pairs of f, v_ps,1…m; washout; torque roll-off].
    pub fn continuous(&self) -> Result<ContinuousSs, RateFeedbackError> {
        self.validate()?;
        let m = self.channels();
        let nsig = 1 + m;
        let iw = 2 * nsig;
        let it = iw + 1;
        let n = it + 2;
        let (ny, nu) = (3 + m, 1 + m);
        let (wr, zr) = (self.sensor_rolloff.omega, self.sensor_rolloff.zeta);
        let (wt, zt) = (self.torque_rolloff.omega, self.torque_rolloff.zeta);
        let ww = self.washout;
        let k = &self.k;
        let mut a = DMatrix::zeros(n, n);
        let mut b = DMatrix::zeros(n, ny);
        let mut c = DMatrix::zeros(nu, n);
        let mut d = DMatrix::zeros(nu, ny);
        // L(s) on each signal: z1' = z2, z2' = −ω²z1 − 2ζωz2 + ω²·s_i, so
        // z2 = s·L(s)·s_i, the rolled-off rate.
        for i in 0..nsig {
            let z = 2 * i;
            a[(z, z + 1)] = 1.0;
            a[(z + 1, z)] = -wr * wr;
            a[(z + 1, z + 1)] = -2.0 * zr * wr;
            b[(z + 1, Y_FORCE + i)] = wr * wr;
        }
        // Washout: w' = −ω_w·w + ω_w·θ̇, W·θ̇ = θ̇ − w.
        a[(iw, iw)] = -ww;
        b[(iw, Y_THETA_DOT)] = ww;
        // Torque roll-off: p1' = p2, p2' = −ω²p1 − 2ζωp2 + ω²·τ_raw,
        // τ_raw = −K_0·r_τ, τ_fb = p1.
        a[(it, it + 1)] = 1.0;
        a[(it + 1, it)] = -wt * wt;
        a[(it + 1, it + 1)] = -2.0 * zt * wt;
        b[(it + 1, Y_THETA_DOT)] = -wt * wt * k[(0, 0)];
        for i in 0..nsig {
            a[(it + 1, 2 * i + 1)] = -wt * wt * k[(0, 1 + i)];
        }
        c[(0, it)] = 1.0;
        // Piezo rows: v_j = −K_j,0·(θ̇ − w) − Σ_i K_j,1+i·z2_i.
        for j in 1..nu {
            d[(j, Y_THETA_DOT)] = -k[(j, 0)];
            c[(j, iw)] = k[(j, 0)];
            for i in 0..nsig {
                c[(j, 2 * i + 1)] = -k[(j, 1 + i)];
            }
        }
        Ok(ContinuousSs { a, b, c, d })
    }

    /// The Tustin (bilinear) discretisation at `period` [s], with the
    /// steady-state priming matrix, ready for the RT loop.
    pub fn discretise(&self, period: f64) -> Result<DiscreteSs, RateFeedbackError> {
        positive("period", period)?;
        let cs = self.continuous()?;
        DiscreteSs::tustin(&cs, period)
    }
}

/// A discrete state-space system x⁺ = A x + B y, u = C x + D y, padded to
/// the law's fixed maximum sizes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscreteSs {
    a: SMatrix<f64, MAX_STATES, MAX_STATES>,
    b: SMatrix<f64, MAX_STATES, MAX_INPUTS>,
    c: SMatrix<f64, MAX_OUTPUTS, MAX_STATES>,
    d: SMatrix<f64, MAX_OUTPUTS, MAX_INPUTS>,
    /// x* = P·y, the steady state for a constant input (I − A)⁻¹·B.
    prime: SMatrix<f64, MAX_STATES, MAX_INPUTS>,
    states: usize,
    inputs: usize,
    outputs: usize,
}

impl DiscreteSs {
    /// One update of the state `x`: returns u = C·x + D·y, then sets
    /// x ← A·x + B·y. `y` must be zero beyond 3 + m. No allocation; this is
    /// what the loop's `RateFeedback::step` runs every cycle.
    // Never inlined: the four fixed-size products are compiled once, here,
    // as one vectorised unit, whatever the caller's size; inlined into
    // `Controller::step` their speed followed unrelated edits of the caller
    // (`bench laws` moved by 20 %).
    #[inline(never)]
    pub fn step(&self, x: &mut SVector<f64, MAX_STATES>, y: &LawInput) -> LawOutput {
        let u = self.c * *x + self.d * y;
        *x = self.a * *x + self.b * y;
        u
    }

    /// The steady state x* = (I − A)⁻¹·B·y of a constant input `y`.
    #[inline]
    pub fn steady_state(&self, y: &LawInput) -> SVector<f64, MAX_STATES> {
        self.prime * y
    }

    /// The Tustin map of `cs` at `period` [s]: with a = T/2 and
    /// N = (I − aA)⁻¹, A_d = N(I + aA), B_d = T·N·B, C_d = C·N,
    /// D_d = D + a·C·N·B.
    pub fn tustin(cs: &ContinuousSs, period: f64) -> Result<Self, RateFeedbackError> {
        let n = cs.a.nrows();
        let h = 0.5 * period;
        let eye = DMatrix::<f64>::identity(n, n);
        let inv = (&eye - &cs.a * h)
            .try_inverse()
            .ok_or(RateFeedbackError::Singular)?;
        let ad = &inv * (&eye + &cs.a * h);
        let bd = &inv * &cs.b * period;
        let cd = &cs.c * &inv;
        let dd = &cs.d + &cs.c * &inv * &cs.b * h;
        Self::from_matrices(&ad, &bd, &cd, &dd)
    }

    /// Wraps explicit discrete matrices (A n×n, B n×ny, C nu×n, D nu×ny).
    pub fn from_matrices(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        c: &DMatrix<f64>,
        d: &DMatrix<f64>,
    ) -> Result<Self, RateFeedbackError> {
        let (n, ny, nu) = (a.nrows(), b.ncols(), c.nrows());
        let shape_ok = a.ncols() == n
            && b.nrows() == n
            && c.ncols() == n
            && d.shape() == (nu, ny)
            && n <= MAX_STATES
            && ny <= MAX_INPUTS
            && nu <= MAX_OUTPUTS;
        if !shape_ok {
            return Err(RateFeedbackError::Shape {
                expected: (MAX_OUTPUTS, MAX_INPUTS),
                got: (nu, ny),
            });
        }
        if [a, b, c, d]
            .iter()
            .any(|m| m.iter().any(|x| !x.is_finite()))
        {
            return Err(RateFeedbackError::Parameter {
                name: "discrete matrices",
                value: f64::NAN,
                rule: "every entry must be finite",
            });
        }
        let eye = DMatrix::<f64>::identity(n, n);
        let prime = (&eye - a)
            .try_inverse()
            .ok_or(RateFeedbackError::Singular)?
            * b;
        Ok(Self {
            a: SMatrix::from_fn(|i, j| if i < n && j < n { a[(i, j)] } else { 0.0 }),
            b: SMatrix::from_fn(|i, j| if i < n && j < ny { b[(i, j)] } else { 0.0 }),
            c: SMatrix::from_fn(|i, j| if i < nu && j < n { c[(i, j)] } else { 0.0 }),
            d: SMatrix::from_fn(|i, j| if i < nu && j < ny { d[(i, j)] } else { 0.0 }),
            prime: SMatrix::from_fn(|i, j| if i < n && j < ny { prime[(i, j)] } else { 0.0 }),
            states: n,
            inputs: ny,
            outputs: nu,
        })
    }

    /// (states, inputs, outputs) actually used.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.states, self.inputs, self.outputs)
    }

    /// The unpadded matrices (A, B, C, D), for the stability analysis.
    pub fn matrices(&self) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let (n, ny, nu) = (self.states, self.inputs, self.outputs);
        (
            DMatrix::from_fn(n, n, |i, j| self.a[(i, j)]),
            DMatrix::from_fn(n, ny, |i, j| self.b[(i, j)]),
            DMatrix::from_fn(nu, n, |i, j| self.c[(i, j)]),
            DMatrix::from_fn(nu, ny, |i, j| self.d[(i, j)]),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 1e-4;

    fn design(m: usize, k: impl Fn(usize, usize) -> f64) -> RateFeedbackDesign {
        RateFeedbackDesign {
            k: DMatrix::from_fn(1 + m, 2 + m, k),
            sensor_rolloff: RollOff {
                omega: 1000.0,
                zeta: 0.7,
            },
            torque_rolloff: RollOff {
                omega: 4000.0,
                zeta: 0.5,
            },
            washout: 2.0,
        }
    }

    #[test]
    fn shapes_and_parameters_are_checked() {
        let mut d = design(4, |_, _| 0.0);
        assert_eq!(d.continuous().unwrap().a.nrows(), 2 * 5 + 3);
        d.k = DMatrix::zeros(5, 5);
        assert!(matches!(
            d.validate(),
            Err(RateFeedbackError::Shape {
                expected: (5, 6),
                ..
            })
        ));
        let mut d = design(2, |_, _| 0.0);
        d.washout = 0.0;
        assert!(matches!(
            d.validate(),
            Err(RateFeedbackError::Parameter {
                name: "washout_rad_s",
                ..
            })
        ));
        let d = design(9, |_, _| 0.0);
        assert_eq!(d.validate(), Err(RateFeedbackError::Channels { got: 9 }));
    }

    #[test]
    fn tustin_matches_the_continuous_response_at_low_frequency() {
        // Eigenvalues of A_d are e^{λT} to O((λT)³) for the slow poles.
        let d = design(1, |_, _| 0.0);
        let cs = d.continuous().unwrap();
        let ss = d.discretise(T).unwrap();
        let (ad, ..) = ss.matrices();
        // The washout pole −2 rad/s maps to (1 − T)/(1 + T).
        let iw = 4;
        let expect = (1.0 - T) / (1.0 + T);
        assert!((ad[(iw, iw)] - expect).abs() < 1e-15);
        assert_eq!(cs.a[(iw, iw)], -2.0);
    }
}
