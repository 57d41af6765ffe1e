//! The closed loop as a function of the gains: Eqs. 17–19, the condition
//! number κ of the modal matrix, the per-mode damped frequency and damping
//! ratio, and the predicted actuator voltages.
//!
//! This is the optimiser's inner loop (one call per function value, 2·dim(p)
//! per finite-difference gradient), so it reuses its buffers and uses the
//! fastest kernels measured at this size (2N = 8; the figures of one
//! machine are in README.md, *Performance*): nalgebra's real Schur form for
//! the eigenvalues of Â (about a quarter of the time of faer's full
//! eigen-decomposition with vectors), each eigenvector as the null vector
//! of the N×N quadratic pencil λ²·I + λ·M⁻¹B̂ + M⁻¹K̂ (Gaussian elimination
//! with complete pivoting; exact for the state matrix of Eq. 19, whose
//! eigenvectors are [x; λx]), and nalgebra's SVD.
//!
//! **κ.** Φ holds the eigenvectors of Â (Eq. 19), each scaled to unit
//! 2-norm; κ = σ_max(Φ)/σ_min(Φ). A conjugate pair of columns [v, v̄] is
//! replaced by √2·[Re v, Im v]: that is [v, v̄]·U with the unitary
//! U = [[1, −i], [1, i]]/√2, so the singular values are unchanged and the
//! SVD runs on a real matrix.
//!
//! **The κ bound.** For a decoupled mode with eigenvalues λ1, λ2 (λ, λ̄ or
//! two reals) and state scaling s (s = 1 for the paper's κ, s = ω_open for
//! the energy-scaled one) the columns are [s; λ_k]/‖·‖ in the mode's own
//! two coordinates, their Gram matrix is [[1, c̄], [c, 1]] with
//! 1 − |c|² = s²|λ1 − λ2|²/((s² + |λ1|²)(s² + |λ2|²)), and the pair's
//! condition number is κ_i = √((1 + |c|)/(1 − |c|)) = (1 + |c|)/√(1 − |c|²).
//! For the paper's κ and an under-damped mode, 1 − |c|² = 4ω_d²/(1 + ω_n²)²
//! and κ_i = (1 + |c|)(1 + ω_n²)/(2ω_d) ≈ ω_n²/ω_d = ω_n/√(1 − ζ²) for
//! ω_n ≫ 1 rad/s. With decoupled modes Φ is block-diagonal and κ is the
//! largest κ_i, which the highest mode sets: κ ≳ ω_n,N/√(1 − ζ_N²) whatever
//! the gains do to the other modes, so the objective is degenerate. This
//! "modal bound" (max_i κ_i from the closed-loop eigenvalues) is what the
//! report calls the κ bound. `Workspace::rigorous_bound` gives a bound
//! that holds for coupled modes too (see there).
//!
//! **Over-damped modes.** A mode matched to two real eigenvalues λ1, λ2 gets
//! σ = −(λ1 + λ2)/2, ω_n = √(λ1·λ2) and the signed extension
//! ω_d = −|λ1 − λ2|/2 (so ω_d·|ω_d| = ω_n² − σ² holds on both sides), with
//! ζ = σ/ω_n and ζ·ω_d = σ·ω_d/ω_n. At critical damping λ1 = λ2 = −σ,
//! where the under-damped ω_d → 0⁺ and the extension → 0⁻, so ω_d, ζ·ω_d
//! and ω_d·|ω_d| are continuous, and both become more negative the more
//! over-damped the mode is: an over-damped mode violates its damping and
//! frequency constraints by an amount the solver can reduce.

use nalgebra::{Complex, DMatrix};

use super::DesignError;
use super::matching::{self, Assigned};
use super::param;
use flexlink_model::model::StructuralModel;

type C64 = Complex<f64>;

/// Which modal matrix κ is taken of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KappaVariant {
    /// The paper's: eigenvectors of Â(p) in q_b = [m·√kg], q̇_b coordinates.
    Paper,
    /// Energy-scaled: eigenvectors of T·Â·T⁻¹, T = blockdiag(L_Kᵀ, L_Mᵀ)
    /// with K_b = L_K·L_Kᵀ and M_b = L_M·L_Mᵀ, so that ‖T·x‖² is twice the
    /// open-loop strain plus kinetic energy of the state x.
    EnergyScaled,
}

impl KappaVariant {
    /// A short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::EnergyScaled => "energy_scaled",
        }
    }
}

/// The structural model in the form the evaluator needs.
#[derive(Debug, Clone)]
pub(crate) struct Problem {
    /// Modes N.
    pub n: usize,
    /// Channels m.
    pub m: usize,
    minv_k: DMatrix<f64>,
    minv_c: DMatrix<f64>,
    minv_bp: DMatrix<f64>,
    bp: DMatrix<f64>,
    alpha: f64,
    lk_t: DMatrix<f64>,
    lm_t: DMatrix<f64>,
    /// The velocity scaling of the balanced state matrix [rad/s].
    balance: f64,
    /// diag(M_b).
    m_diag: Vec<f64>,
    /// diag(K_b).
    k_diag: Vec<f64>,
    /// Open-loop natural frequencies [rad/s].
    pub omega_n_open: Vec<f64>,
    /// Open-loop damped frequencies [rad/s].
    pub omega_d_open: Vec<f64>,
    /// Open-loop damping ratios [-].
    pub zeta_open: Vec<f64>,
    /// ψ_i(L) [1/√kg].
    pub psi_tip: Vec<f64>,
}

impl Problem {
    /// Checks that the model is in modal coordinates (the matching relies
    /// on it) and precomputes M_b⁻¹·K_b, M_b⁻¹·C_b, M_b⁻¹·B̄p and T.
    pub fn new(model: &StructuralModel) -> Result<Self, DesignError> {
        let n = model.modes();
        let m = model.channels();
        for (name, a) in [
            ("M_b", &model.m_b),
            ("K_b", &model.k_b),
            ("C_b", &model.c_b),
        ] {
            if a.nrows() != n || a.ncols() != n {
                return Err(DesignError::Shape {
                    what: name.into(),
                    expected: format!("{n}x{n}"),
                    got: format!("{}x{}", a.nrows(), a.ncols()),
                });
            }
            let scale = a.amax().max(f64::MIN_POSITIVE);
            for i in 0..n {
                for j in 0..n {
                    if i != j && a[(i, j)].abs() > 1e-12 * scale {
                        return Err(DesignError::NotModal {
                            matrix: name.into(),
                            row: i,
                            col: j,
                            value: a[(i, j)],
                        });
                    }
                }
            }
        }
        if n == 0 || n > flexlink_model::config::MAX_MODES || m > crate::protocol::MAX_CHANNELS {
            return Err(DesignError::Shape {
                what: "model".into(),
                expected: format!(
                    "1..={} modes and at most {} channels",
                    flexlink_model::config::MAX_MODES,
                    crate::protocol::MAX_CHANNELS
                ),
                got: format!("{n} modes, {m} channels"),
            });
        }
        if model.bp.nrows() != n || model.psi_tip.len() != n || m == 0 {
            return Err(DesignError::Shape {
                what: "B̄p".into(),
                expected: format!("{n}xm with m >= 1"),
                got: format!("{}x{}", model.bp.nrows(), model.bp.ncols()),
            });
        }
        if !(model.alpha.is_finite() && model.alpha > 0.0) {
            return Err(DesignError::NotAdmissible {
                what: "alpha".into(),
                reason: format!(
                    "expected α > 0 (Eq. 7), so that G > 0 adds damping; got {}",
                    model.alpha
                ),
            });
        }
        let minv = model
            .m_b
            .clone()
            .try_inverse()
            .ok_or_else(|| DesignError::NotAdmissible {
                what: "M_b".into(),
                reason: "expected a non-singular mass matrix".into(),
            })?;
        let chol = |a: &DMatrix<f64>, name: &str| {
            nalgebra::Cholesky::new(a.clone())
                .map(|c| c.l().transpose())
                .ok_or_else(|| DesignError::NotAdmissible {
                    what: name.into(),
                    reason: "expected a positive definite matrix".into(),
                })
        };
        let mut omega_n_open = Vec::with_capacity(n);
        let mut omega_d_open = Vec::with_capacity(n);
        let mut zeta_open = Vec::with_capacity(n);
        for i in 0..n {
            let (mi, ki, ci) = (model.m_b[(i, i)], model.k_b[(i, i)], model.c_b[(i, i)]);
            let wn = (ki / mi).sqrt();
            let z = ci / (2.0 * (ki * mi).sqrt());
            if !(wn.is_finite() && wn > 0.0 && (0.0..1.0).contains(&z)) {
                return Err(DesignError::NotAdmissible {
                    what: format!("open-loop mode {}", i + 1),
                    reason: format!(
                        "expected an under-damped flexible mode (ω_n > 0, 0 <= ζ < 1), got ω_n = {wn}, ζ = {z}"
                    ),
                });
            }
            omega_n_open.push(wn);
            zeta_open.push(z);
            omega_d_open.push(wn * (1.0 - z * z).sqrt());
        }
        // Geometric mean of the open-loop frequencies: scaling q̇ by it
        // balances Â for the Schur iteration (eigenvalues are unchanged).
        let balance = (omega_n_open.iter().map(|w| w.ln()).sum::<f64>() / n as f64).exp();
        Ok(Self {
            n,
            m,
            minv_k: &minv * &model.k_b,
            minv_c: &minv * &model.c_b,
            minv_bp: &minv * &model.bp,
            bp: model.bp.clone(),
            alpha: model.alpha,
            lk_t: chol(&model.k_b, "K_b")?,
            lm_t: chol(&model.m_b, "M_b")?,
            balance,
            m_diag: (0..n).map(|i| model.m_b[(i, i)]).collect(),
            k_diag: (0..n).map(|i| model.k_b[(i, i)]).collect(),
            omega_n_open,
            omega_d_open,
            zeta_open,
            psi_tip: model.psi_tip.iter().copied().collect(),
        })
    }

    /// α [V per (N·m/V)·(m·√kg)], Eq. 7.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// B̄p (N×m).
    pub fn bp(&self) -> &DMatrix<f64> {
        &self.bp
    }

    /// The modal mass M_b[i, i] (1 for mass-normalised modes).
    pub fn modal_mass(&self, i: usize) -> f64 {
        self.m_diag[i]
    }
}

/// One design mode of the closed loop, matched by shape.
#[derive(Debug, Clone, Default)]
pub(crate) struct ModalPoint {
    /// The representative eigenvalue: the Im > 0 member of the pair, or the
    /// dominant real eigenvalue of an over-damped mode [rad/s].
    pub lambda: C64,
    /// σ = −mean Re λ of the two eigenvalues [rad/s].
    pub sigma: f64,
    /// Damped frequency (negative extension when over-damped) [rad/s].
    pub omega_d: f64,
    /// Natural frequency [rad/s].
    pub omega_n: f64,
    /// Damping ratio [-].
    pub zeta: f64,
    /// Two real eigenvalues were matched to this mode.
    pub overdamped: bool,
    /// Shape overlap with the open-loop mode, in [0, 1].
    pub overlap: f64,
    /// The larger real part of the two eigenvalues [rad/s].
    pub max_re: f64,
    /// The decoupled-pair condition number κ_i of this mode.
    pub kappa_pair: f64,
    /// Actuator voltage amplitude per channel for 1 mm modal tip amplitude [V/mm].
    pub v_pa: Vec<f64>,
    /// max over channels of `v_pa` [V/mm].
    pub volts_per_mm: f64,
    /// ‖G1 + λ·G2‖_F·‖v_ps‖ ≥ ‖v_pa‖ for 1 mm modal tip amplitude [V/mm].
    pub voltage_bound: f64,
}

impl ModalPoint {
    /// ζ·ω_d with the over-damped extension [rad/s].
    pub fn zeta_omega_d(&self) -> f64 {
        self.sigma * self.omega_d / self.omega_n.max(f64::MIN_POSITIVE)
    }
}

/// Everything the optimiser needs about one gain set.
#[derive(Debug, Clone, Default)]
pub(crate) struct Evaluation {
    /// κ of the selected variant (∞ if Φ is singular).
    pub kappa: f64,
    /// The modal bound max_i κ_i.
    pub bound: f64,
    /// The design mode (0-based) that sets `bound`.
    pub bound_mode: usize,
    /// The structural modification ‖D‖²_F + ‖S‖²_F made by the gains, with
    /// D_ij = ΔC_ij/(2√(m_i ω_i m_j ω_j)) (D_ii is the added damping ratio
    /// of mode i) and S_ij = ΔK_ij/√(k_i k_j) (S_ii the relative stiffening),
    /// ΔC = α·B̄p·G2·B̄pᵀ, ΔK = α·B̄p·G1·B̄pᵀ (Eq. 17) [-].
    pub modification: f64,
    /// ‖G1‖²_F + ‖G2‖²_F in SI units [(V/V)², (V·s/V)²].
    pub gain_norm2: f64,
    /// Per design mode.
    pub modes: Vec<ModalPoint>,
}

/// Preallocated buffers for evaluating one gain set; one per thread.
pub(crate) struct Workspace {
    r: DMatrix<f64>,
    q: DMatrix<f64>,
    g1: DMatrix<f64>,
    g2: DMatrix<f64>,
    tmp_nm: DMatrix<f64>,
    h1: DMatrix<f64>,
    h2: DMatrix<f64>,
    /// M⁻¹K̂ and M⁻¹B̂ (N×N).
    kk: DMatrix<f64>,
    cc: DMatrix<f64>,
    a: DMatrix<f64>,
    phi: DMatrix<f64>,
    pencil: Vec<C64>,
    perm: Vec<usize>,
    /// Eigenvalues kept: one per conjugate pair (Im > 0) and every real one.
    lam: Vec<C64>,
    /// Their displacement eigenvectors x (N each, unit norm).
    xs: Vec<C64>,
    pairs: Vec<usize>,
    reals: Vec<usize>,
    pair_overlap: Vec<f64>,
    real_overlap: Vec<f64>,
    col: Vec<C64>,
    /// Column of Φ (state space) that each kept eigenvalue starts at.
    phi_col: Vec<usize>,
    variant: KappaVariant,
    /// The last evaluation.
    pub eval: Evaluation,
}

impl Workspace {
    /// Buffers for `problem`.
    pub fn new(problem: &Problem) -> Self {
        let (n, m) = (problem.n, problem.m);
        let d = 2 * n;
        Self {
            r: DMatrix::zeros(m, m),
            q: DMatrix::zeros(m, m),
            g1: DMatrix::zeros(m, m),
            g2: DMatrix::zeros(m, m),
            tmp_nm: DMatrix::zeros(n, m),
            h1: DMatrix::zeros(n, n),
            h2: DMatrix::zeros(n, n),
            kk: DMatrix::zeros(n, n),
            cc: DMatrix::zeros(n, n),
            a: DMatrix::zeros(d, d),
            phi: DMatrix::zeros(d, d),
            pencil: vec![C64::new(0.0, 0.0); n * n],
            perm: vec![0; n],
            lam: Vec::with_capacity(d),
            xs: Vec::with_capacity(d * n),
            pairs: Vec::with_capacity(n),
            reals: Vec::with_capacity(d),
            pair_overlap: Vec::with_capacity(n * n),
            real_overlap: Vec::with_capacity(d * n),
            col: vec![C64::new(0.0, 0.0); d],
            phi_col: Vec::with_capacity(d),
            variant: KappaVariant::Paper,
            eval: Evaluation {
                kappa: 0.0,
                bound: 0.0,
                bound_mode: 0,
                modification: 0.0,
                gain_norm2: 0.0,
                modes: (0..n)
                    .map(|_| ModalPoint {
                        v_pa: vec![0.0; m],
                        ..ModalPoint::default()
                    })
                    .collect(),
            },
        }
    }

    /// Evaluates the gains of parameter vector p (Eq. 15).
    pub fn evaluate_params(
        &mut self,
        problem: &Problem,
        p: &[f64],
        variant: KappaVariant,
    ) -> Result<(), DesignError> {
        let t = param::triangle_len(problem.m);
        param::fill_factor(&p[..t], &mut self.r);
        param::fill_factor(&p[t..], &mut self.q);
        self.r.mul_to(&self.r.transpose(), &mut self.g1);
        self.q.mul_to(&self.q.transpose(), &mut self.g2);
        self.analyse(problem, variant)
    }

    /// Evaluates given gains G1 [V/V] and G2 [V·s/V] (m×m).
    pub fn evaluate_gains(
        &mut self,
        problem: &Problem,
        g1: &DMatrix<f64>,
        g2: &DMatrix<f64>,
        variant: KappaVariant,
    ) -> Result<(), DesignError> {
        for (name, g) in [("G1", g1), ("G2", g2)] {
            if g.nrows() != problem.m || g.ncols() != problem.m {
                return Err(DesignError::Shape {
                    what: name.into(),
                    expected: format!("{0}x{0}", problem.m),
                    got: format!("{}x{}", g.nrows(), g.ncols()),
                });
            }
        }
        self.g1.copy_from(g1);
        self.g2.copy_from(g2);
        self.analyse(problem, variant)
    }

    fn analyse(&mut self, pr: &Problem, variant: KappaVariant) -> Result<(), DesignError> {
        let n = pr.n;
        let d = 2 * n;
        self.variant = variant;
        // Eq. 17 (with C_b): M⁻¹K̂ = M⁻¹K_b + α·M⁻¹B̄p·G1·B̄pᵀ, likewise M⁻¹B̂.
        pr.minv_bp.mul_to(&self.g1, &mut self.tmp_nm);
        self.tmp_nm.mul_to(&pr.bp.transpose(), &mut self.h1);
        pr.minv_bp.mul_to(&self.g2, &mut self.tmp_nm);
        self.tmp_nm.mul_to(&pr.bp.transpose(), &mut self.h2);
        let w = pr.balance;
        for i in 0..n {
            for j in 0..n {
                let k = pr.minv_k[(i, j)] + pr.alpha * self.h1[(i, j)];
                let c = pr.minv_c[(i, j)] + pr.alpha * self.h2[(i, j)];
                if !(k.is_finite() && c.is_finite()) {
                    return Err(DesignError::Numerical {
                        what: "closed-loop stiffness or damping (Eq. 17) is not finite".into(),
                    });
                }
                self.kk[(i, j)] = k;
                self.cc[(i, j)] = c;
                // Eq. 19 in the balanced state [q; q̇/w]:
                // [[0, w·I], [−M⁻¹K̂/w, −M⁻¹B̂]] (same eigenvalues).
                self.a[(i, j)] = 0.0;
                self.a[(i, n + j)] = if i == j { w } else { 0.0 };
                self.a[(n + i, j)] = -k / w;
                self.a[(n + i, n + j)] = -c;
            }
        }
        let schur =
            nalgebra::Schur::try_new(self.a.clone(), f64::EPSILON, 100 * d).ok_or_else(|| {
                DesignError::Numerical {
                    what: "the Schur iteration did not converge on Â (Eq. 19)".into(),
                }
            })?;
        let eig = schur.complex_eigenvalues();

        // Keep one member (Im > 0) of each conjugate pair and every real one.
        self.lam.clear();
        self.xs.clear();
        self.pairs.clear();
        self.reals.clear();
        for l in eig.iter() {
            if !(l.re.is_finite() && l.im.is_finite()) {
                return Err(DesignError::Numerical {
                    what: "non-finite eigenvalue of Â (Eq. 19)".into(),
                });
            }
            if l.im > 0.0 {
                self.pairs.push(self.lam.len());
                self.lam.push(*l);
            } else if l.im == 0.0 {
                self.reals.push(self.lam.len());
                self.lam.push(*l);
            }
        }
        if 2 * self.pairs.len() + self.reals.len() != d {
            return Err(DesignError::Numerical {
                what: "eigenvalues of Â (Eq. 19) do not come in conjugate pairs".into(),
            });
        }
        for k in 0..self.lam.len() {
            let l = self.lam[k];
            null_vector(
                &self.kk,
                &self.cc,
                l,
                &mut self.pencil,
                &mut self.perm,
                &mut self.col[..n],
            );
            self.xs.extend_from_slice(&self.col[..n]);
        }

        // Φ (real form), scaled by T for the energy variant, unit columns.
        let energy = variant == KappaVariant::EnergyScaled;
        self.phi_col.clear();
        let mut c = 0;
        for k in 0..self.lam.len() {
            self.phi_col.push(c);
            let l = self.lam[k];
            state_vector(pr, &self.xs[k * n..(k + 1) * n], l, energy, &mut self.col);
            let nn: f64 = self.col.iter().map(|z| z.norm_sqr()).sum();
            if l.im > 0.0 {
                let s = (2.0 / nn).sqrt();
                for i in 0..d {
                    self.phi[(i, c)] = self.col[i].re * s;
                    self.phi[(i, c + 1)] = self.col[i].im * s;
                }
                c += 2;
            } else {
                let s = 1.0 / nn.sqrt();
                for i in 0..d {
                    self.phi[(i, c)] = self.col[i].re * s;
                }
                c += 1;
            }
        }
        let sv = self.phi.clone().svd_unordered(false, false).singular_values;
        let (smax, smin) = (sv.max(), sv.min());
        let kappa = if smin > 0.0 {
            smax / smin
        } else {
            f64::INFINITY
        };

        // Shape overlaps with the open-loop modes e_i (x has unit norm).
        self.pair_overlap.clear();
        for &k in &self.pairs {
            for i in 0..n {
                self.pair_overlap.push(self.xs[k * n + i].norm_sqr());
            }
        }
        self.real_overlap.clear();
        for &k in &self.reals {
            for i in 0..n {
                self.real_overlap.push(self.xs[k * n + i].norm_sqr());
            }
        }
        let assigned = matching::assign(
            &self.pair_overlap,
            self.pairs.len(),
            &self.real_overlap,
            self.reals.len(),
            n,
        );

        let ev = &mut self.eval;
        let mut modification = 0.0;
        for i in 0..n {
            for j in 0..n {
                let mi = pr.m_diag[i];
                let s = pr.alpha * mi * self.h1[(i, j)] / (pr.k_diag[i] * pr.k_diag[j]).sqrt();
                let dmp = pr.alpha * mi * self.h2[(i, j)]
                    / (2.0 * (mi * pr.omega_n_open[i] * pr.m_diag[j] * pr.omega_n_open[j]).sqrt());
                modification += s * s + dmp * dmp;
            }
        }
        ev.modification = modification;
        ev.gain_norm2 = self.g1.norm_squared() + self.g2.norm_squared();
        ev.kappa = kappa;
        ev.bound = 1.0;
        ev.bound_mode = 0;
        for (i, a) in assigned.iter().enumerate() {
            let mp = &mut ev.modes[i];
            let s = if energy { pr.omega_n_open[i] } else { 1.0 };
            let (k, l1, l2) = match *a {
                Assigned::Pair(p) => {
                    let k = self.pairs[p];
                    let l = self.lam[k];
                    mp.sigma = -l.re;
                    mp.omega_d = l.im;
                    mp.omega_n = l.norm();
                    mp.overdamped = false;
                    mp.overlap = self.pair_overlap[p * n + i];
                    mp.max_re = l.re;
                    (k, l, l.conj())
                }
                Assigned::Reals(r1, r2) => {
                    let (k1, k2) = (self.reals[r1], self.reals[r2]);
                    let (l1, l2) = (self.lam[k1].re, self.lam[k2].re);
                    mp.sigma = -0.5 * (l1 + l2);
                    mp.omega_d = -0.5 * (l1 - l2).abs();
                    mp.omega_n = (l1 * l2).max(0.0).sqrt();
                    mp.overdamped = true;
                    let (w1, w2) = (self.real_overlap[r1 * n + i], self.real_overlap[r2 * n + i]);
                    mp.overlap = 0.5 * (w1 + w2);
                    mp.max_re = l1.max(l2);
                    let k = if w1 >= w2 { k1 } else { k2 };
                    (k, self.lam[k1], self.lam[k2])
                }
            };
            mp.zeta = mp.sigma / mp.omega_n.max(f64::MIN_POSITIVE);
            mp.lambda = self.lam[k];
            mp.kappa_pair = decoupled_pair_kappa(l1, l2, s);
            if mp.kappa_pair > ev.bound {
                ev.bound = mp.kappa_pair;
                ev.bound_mode = i;
            }
            volts(
                pr,
                &self.xs[k * n..(k + 1) * n],
                i,
                self.lam[k],
                &self.g1,
                &self.g2,
                mp,
            );
        }
        Ok(())
    }

    /// A lower bound of the last evaluation's κ that holds for coupled
    /// modes too: κ ≥ √(σ²_max,lo / σ²_min,hi) with
    /// - σ²_max ≥ 1 + max_k |c_k| (any conjugate pair of unit columns; c_k =
    ///   v_kᵀv_k, from the actual vectors), and
    /// - for the paper's κ, σ²_min ≤ λ_min(S(γ)) for every real γ, where
    ///   S(γ) = Σ_k |1 + γλ_k|²/((1 + |λ_k|²)(1 + γ²))·x̂_k x̂_kᴴ over all
    ///   2N eigenvectors v_k = [x_k; λ_k x_k] (x̂ = x/‖x‖): the Rayleigh
    ///   quotient of ΦΦᴴ at w = [u; γu]/√(1 + γ²). The minimum over γ is
    ///   found on a logarithmic grid. For a decoupled system it reproduces
    ///   ω_n,N/√(1 − ζ_N²) to first order;
    /// - also κ ≥ κ([v_k, v̄_k]) for every pair (column-subset interlacing).
    pub fn rigorous_bound(&self, pr: &Problem) -> f64 {
        let n = pr.n;
        let d = 2 * n;
        let energy = self.variant == KappaVariant::EnergyScaled;
        let mut col = vec![C64::new(0.0, 0.0); d];
        let mut smax2: f64 = 1.0;
        let mut pair_bound: f64 = 1.0;
        for &k in &self.pairs {
            state_vector(
                pr,
                &self.xs[k * n..(k + 1) * n],
                self.lam[k],
                energy,
                &mut col,
            );
            let nn: f64 = col.iter().map(|z| z.norm_sqr()).sum();
            let vtv: C64 = col.iter().map(|z| z * z).sum();
            let c = vtv.norm() / nn;
            smax2 = smax2.max(1.0 + c);
            // 1 − |c|² = 4·(‖a‖²‖b‖² − (a·b)²)/nn² (Lagrange's identity).
            let mut det = 0.0;
            for i in 0..d {
                for j in (i + 1)..d {
                    let x = col[i].re * col[j].im - col[j].re * col[i].im;
                    det += x * x;
                }
            }
            let one_minus = 4.0 * det / (nn * nn);
            if one_minus > 0.0 {
                pair_bound = pair_bound.max((1.0 + c) / one_minus.sqrt());
            }
        }
        if energy {
            return pair_bound;
        }
        let s_min = |gamma: f64| -> f64 {
            let mut s = DMatrix::<f64>::zeros(n, n);
            for (k, l) in self.lam.iter().enumerate() {
                let x = &self.xs[k * n..(k + 1) * n];
                let wgt = ((C64::new(1.0, 0.0) + l * gamma).norm_sqr())
                    / ((1.0 + l.norm_sqr()) * (1.0 + gamma * gamma));
                // A pair contributes x x̂ᴴ + its conjugate = 2·Re(x xᴴ).
                let f = if l.im > 0.0 { 2.0 } else { 1.0 };
                for i in 0..n {
                    for j in 0..n {
                        s[(i, j)] += f * wgt * (x[i] * x[j].conj()).re;
                    }
                }
            }
            nalgebra::SymmetricEigen::new(s).eigenvalues.min()
        };
        let mut best = s_min(0.0);
        for e in 0..=200 {
            let g = 10f64.powf(-10.0 + 10.0 * e as f64 / 200.0);
            best = best.min(s_min(g)).min(s_min(-g));
        }
        let spectral = if best > 0.0 {
            (smax2 / best).sqrt()
        } else {
            f64::INFINITY
        };
        pair_bound.max(spectral)
    }
}

/// κ of a decoupled mode's two columns [s; λ1], [s; λ2] (normalised):
/// (1 + |c|)/√(1 − |c|²), 1 − |c|² = s²|λ1 − λ2|²/((s² + |λ1|²)(s² + |λ2|²)).
pub(crate) fn decoupled_pair_kappa(l1: C64, l2: C64, s: f64) -> f64 {
    let s2 = s * s;
    let one_minus = s2 * (l1 - l2).norm_sqr() / ((s2 + l1.norm_sqr()) * (s2 + l2.norm_sqr()));
    if one_minus > 0.0 {
        let c = (1.0 - one_minus).max(0.0).sqrt();
        (1.0 + c) / one_minus.sqrt()
    } else {
        f64::INFINITY
    }
}

/// The unit null vector x of λ²·I + λ·C + K (N×N, C = M⁻¹B̂, K = M⁻¹K̂),
/// by Gaussian elimination with complete pivoting: the last pivot is the
/// (near-)zero one, x_last = 1, back-substitution for the rest.
fn null_vector(
    k: &DMatrix<f64>,
    c: &DMatrix<f64>,
    l: C64,
    a: &mut [C64],
    perm: &mut [usize],
    out: &mut [C64],
) {
    let n = k.nrows();
    let l2 = l * l;
    for i in 0..n {
        for j in 0..n {
            let mut v = l * c[(i, j)] + k[(i, j)];
            if i == j {
                v += l2;
            }
            a[i * n + j] = v;
        }
    }
    for (j, p) in perm.iter_mut().enumerate() {
        *p = j;
    }
    for s in 0..n.saturating_sub(1) {
        // Complete pivoting on the trailing block.
        let (mut bi, mut bj, mut bv) = (s, s, -1.0);
        for i in s..n {
            for j in s..n {
                let v = a[i * n + j].norm_sqr();
                if v > bv {
                    (bi, bj, bv) = (i, j, v);
                }
            }
        }
        if bi != s {
            for j in 0..n {
                a.swap(s * n + j, bi * n + j);
            }
        }
        if bj != s {
            for i in 0..n {
                a.swap(i * n + s, i * n + bj);
            }
            perm.swap(s, bj);
        }
        let piv = a[s * n + s];
        if piv.norm_sqr() == 0.0 {
            continue;
        }
        for i in (s + 1)..n {
            let f = a[i * n + s] / piv;
            if f.norm_sqr() == 0.0 {
                continue;
            }
            for j in s..n {
                let t = a[s * n + j];
                a[i * n + j] -= f * t;
            }
        }
    }
    // Upper-triangular U with U[n−1][n−1] ≈ 0: y_{n−1} = 1, back-substitute.
    let mut y = [C64::new(0.0, 0.0); flexlink_model::config::MAX_MODES];
    y[n - 1] = C64::new(1.0, 0.0);
    for i in (0..n - 1).rev() {
        let mut acc = C64::new(0.0, 0.0);
        for j in (i + 1)..n {
            acc += a[i * n + j] * y[j];
        }
        let piv = a[i * n + i];
        y[i] = if piv.norm_sqr() > 0.0 {
            -acc / piv
        } else {
            C64::new(0.0, 0.0)
        };
    }
    let mut norm = 0.0;
    for j in 0..n {
        out[perm[j]] = y[j];
        norm += y[j].norm_sqr();
    }
    let inv = 1.0 / norm.sqrt();
    for v in out.iter_mut() {
        *v *= inv;
    }
}

/// The state eigenvector [x; λx] (paper) or T·[x; λx] (energy-scaled).
fn state_vector(pr: &Problem, x: &[C64], l: C64, energy: bool, out: &mut [C64]) {
    let n = pr.n;
    if !energy {
        for i in 0..n {
            out[i] = x[i];
            out[n + i] = l * x[i];
        }
        return;
    }
    for i in 0..n {
        let (mut a, mut b) = (C64::new(0.0, 0.0), C64::new(0.0, 0.0));
        for (k, &xk) in x.iter().enumerate().take(n).skip(i) {
            a += xk * pr.lk_t[(i, k)];
            b += xk * pr.lm_t[(i, k)];
        }
        out[i] = a;
        out[n + i] = l * b;
    }
}

/// The actuator voltages of mode `mode` vibrating with 1 mm tip amplitude at
/// its eigenvalue: φ = x normalised to φ_i = 1, q = 1e-3/ψ_i(L)·φ,
/// v_ps = α·B̄pᵀ·q (Eq. 7), v̇_ps = λ·v_ps, v_pa = −G1·v_ps − G2·v̇_ps
/// (Eq. 10); amplitudes |v_pa| per channel [V/mm].
fn volts(
    pr: &Problem,
    x: &[C64],
    mode: usize,
    lam: C64,
    g1: &DMatrix<f64>,
    g2: &DMatrix<f64>,
    mp: &mut ModalPoint,
) {
    let (n, m) = (pr.n, pr.m);
    let xi = x[mode];
    let psi = pr.psi_tip[mode];
    if xi.norm() == 0.0 || psi == 0.0 {
        mp.v_pa.iter_mut().for_each(|v| *v = f64::NAN);
        mp.volts_per_mm = f64::NAN;
        mp.voltage_bound = f64::NAN;
        return;
    }
    let scale = C64::new(1e-3 * pr.alpha / psi, 0.0) / xi;
    let mut vps = [C64::new(0.0, 0.0); crate::protocol::MAX_CHANNELS];
    for (l, v) in vps.iter_mut().enumerate().take(m) {
        let mut acc = C64::new(0.0, 0.0);
        for (k, &xk) in x.iter().enumerate().take(n) {
            acc += xk * pr.bp[(k, l)];
        }
        *v = acc * scale;
    }
    let mut peak: f64 = 0.0;
    let mut fro2 = 0.0;
    for ch in 0..m {
        let mut acc = C64::new(0.0, 0.0);
        for l in 0..m {
            let g = lam * g2[(ch, l)] + g1[(ch, l)];
            fro2 += g.norm_sqr();
            acc -= vps[l] * g;
        }
        let a = acc.norm();
        mp.v_pa[ch] = a;
        peak = peak.max(a);
    }
    mp.volts_per_mm = peak;
    let vps2: f64 = vps[..m].iter().map(|v| v.norm_sqr()).sum();
    mp.voltage_bound = (fro2 * vps2).sqrt();
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexlink_model::config::Config;
    use flexlink_model::model::modal;
    use nalgebra::DVector;

    fn one_mode(omega: f64, zeta: f64, b: f64, alpha: f64) -> StructuralModel {
        let mut m = StructuralModel::design(&Config::embedded_default().unwrap()).unwrap();
        m.omega = DVector::from_element(1, omega);
        m.zeta = DVector::from_element(1, zeta);
        m.m_b = DMatrix::identity(1, 1);
        m.k_b = DMatrix::from_element(1, 1, omega * omega);
        m.c_b = DMatrix::from_element(1, 1, 2.0 * zeta * omega);
        m.bp = DMatrix::from_element(1, 1, b);
        m.alpha = alpha;
        m.psi_tip = DVector::from_element(1, 1.5);
        m
    }

    /// A deterministic, fully populated SPD matrix.
    fn spd(m: usize, scale: f64, seed: usize) -> DMatrix<f64> {
        let l = DMatrix::from_fn(m, m, |i, j| {
            if j > i {
                0.0
            } else if i == j {
                1.0 + 0.1 * ((seed + i) % 3) as f64
            } else {
                0.3 * (((seed * 7 + i * 5 + j * 3) % 11) as f64 / 5.0 - 1.0)
            }
        });
        &l * l.transpose() * scale
    }

    #[test]
    fn one_mode_one_actuator_closed_form() {
        // Mass-normalised: q̈ + (c + α b² G2) q̇ + (k + α b² G1) q = 0, so
        // 2 ζ ω_n = c + α b² G2 and ω_n² = k + α b² G1.
        let (w, z0, b, alpha) = (300.0, 0.01, 0.02, 5.0e6);
        let pr = Problem::new(&one_mode(w, z0, b, alpha)).unwrap();
        let mut ws = Workspace::new(&pr);
        for (g1, g2) in [(0.0, 0.0), (0.0, 1e-3), (0.5, 2e-3), (2.0, 0.01)] {
            ws.evaluate_gains(
                &pr,
                &DMatrix::from_element(1, 1, g1),
                &DMatrix::from_element(1, 1, g2),
                KappaVariant::Paper,
            )
            .unwrap();
            let wn = (w * w + alpha * b * b * g1).sqrt();
            let zeta = (2.0 * z0 * w + alpha * b * b * g2) / (2.0 * wn);
            let mp = &ws.eval.modes[0];
            assert!(!mp.overdamped);
            assert!(
                (mp.omega_n - wn).abs() < 1e-9 * wn,
                "{} vs {wn}",
                mp.omega_n
            );
            assert!((mp.zeta - zeta).abs() < 1e-9, "{} vs {zeta}", mp.zeta);
            assert!((mp.omega_d - wn * (1.0 - zeta * zeta).sqrt()).abs() < 1e-8 * wn);
            // One mode: Φ is its own pair, κ equals the closed form
            // (1 + |c|)(1 + ω_n²)/(2ω_d), and so do both bounds.
            let lam2 = mp.omega_n * mp.omega_n;
            let c = (1.0 - 4.0 * mp.omega_d.powi(2) / (1.0 + lam2).powi(2)).sqrt();
            let closed = (1.0 + c) * (1.0 + lam2) / (2.0 * mp.omega_d);
            assert!((ws.eval.kappa - closed).abs() < 1e-8 * closed);
            assert!((ws.eval.bound - closed).abs() < 1e-9 * closed);
            let rig = ws.rigorous_bound(&pr);
            assert!(rig <= ws.eval.kappa * (1.0 + 1e-9), "{rig} > κ");
            assert!(rig >= 0.99 * closed, "{rig} vs {closed}");
            // ≈ ω_n/√(1 − ζ²) for ω_n ≫ 1.
            let approx = mp.omega_n / (1.0 - mp.zeta * mp.zeta).sqrt();
            assert!((closed / approx - 1.0).abs() < 1e-4, "{closed} vs {approx}");
            // v_pa for 1 mm tip amplitude: q = 1e-3/ψ(L), v_ps = α b q,
            // |v_pa| = |G1 + λ G2|·|v_ps|.
            let vps = alpha * b * 1e-3 / 1.5;
            let v = (C64::new(g1, 0.0) + mp.lambda * g2).norm() * vps;
            assert!((mp.volts_per_mm - v).abs() <= 1e-9 * v.max(1e-30));
            // One channel: the Frobenius bound is the voltage itself.
            assert!((mp.voltage_bound - v).abs() <= 1e-9 * v.max(1e-30));
        }
    }

    #[test]
    fn over_damped_extension_is_continuous_at_critical_damping() {
        let (w, b, alpha) = (100.0, 0.02, 5.0e6);
        let pr = Problem::new(&one_mode(w, 0.0, b, alpha)).unwrap();
        let mut ws = Workspace::new(&pr);
        // 2ζω = α b² G2: ζ = 1 at G2* = 2ω/(α b²).
        let g_crit = 2.0 * w / (alpha * b * b);
        let mut prev: Option<(f64, f64)> = None;
        for k in -4..=4 {
            let g2 = g_crit * (1.0 + 1e-3 * k as f64);
            ws.evaluate_gains(
                &pr,
                &DMatrix::zeros(1, 1),
                &DMatrix::from_element(1, 1, g2),
                KappaVariant::Paper,
            )
            .unwrap();
            let mp = &ws.eval.modes[0];
            if k != 0 {
                assert_eq!(mp.overdamped, k > 0, "k = {k}");
            }
            // ω_d·|ω_d| = ω_n² − σ² on both sides.
            let lhs = mp.omega_d * mp.omega_d.abs();
            assert!((lhs - (w * w - mp.sigma * mp.sigma)).abs() < 1e-6 * w * w);
            if let Some((wd, zw)) = prev {
                // Monotone decreasing through critical, in small steps.
                assert!(mp.omega_d < wd + 1e-9, "ω_d {wd} -> {}", mp.omega_d);
                assert!(mp.zeta_omega_d() < zw + 1e-9);
                assert!((mp.omega_d - wd).abs() < 0.1 * w);
            }
            prev = Some((mp.omega_d, mp.zeta_omega_d()));
        }
    }

    #[test]
    fn energy_scaled_decoupled_mode_is_well_conditioned() {
        let pr = Problem::new(&one_mode(2000.0, 0.01, 0.02, 5e6)).unwrap();
        let mut ws = Workspace::new(&pr);
        let z = DMatrix::zeros(1, 1);
        ws.evaluate_gains(&pr, &z, &z, KappaVariant::Paper).unwrap();
        let paper = ws.eval.kappa;
        ws.evaluate_gains(&pr, &z, &z, KappaVariant::EnergyScaled)
            .unwrap();
        let energy = ws.eval.kappa;
        // T v = [ω; λ]·e/‖·‖: |c| = |ω² + λ²|/(2ω²) = ζ, κ = √((1+ζ)/(1−ζ)).
        let expect = ((1.0 + 0.01) / (1.0 - 0.01f64)).sqrt();
        assert!((energy - expect).abs() < 1e-9, "{energy}");
        assert!((ws.eval.bound - expect).abs() < 1e-9);
        assert!(paper > 1900.0, "{paper}");
    }

    #[test]
    fn agrees_with_an_independent_eigen_decomposition() {
        // faer's full eigen-decomposition (model::modal) and a complex SVD
        // of the unit-column eigenvector matrix, against our evaluator.
        let cfg = Config::embedded_default().unwrap();
        let model = StructuralModel::design(&cfg).unwrap();
        let pr = Problem::new(&model).unwrap();
        let mut ws = Workspace::new(&pr);
        for seed in 0..4 {
            let g1 = spd(4, 0.5 * seed as f64, seed);
            let g2 = spd(4, 0.02 + 0.1 * seed as f64, seed + 1);
            ws.evaluate_gains(&pr, &g1, &g2, KappaVariant::Paper)
                .unwrap();
            let (c, k) = modal::eq12_matrices(&model, &g1, &g2).unwrap();
            let a = modal::state_matrix(&model.m_b, &c, &k).unwrap();
            let poles = modal::eigen(&a).unwrap();
            let phi = DMatrix::from_fn(8, 8, |i, j| poles[j].vector[i]);
            let sv = phi.svd(false, false).singular_values;
            let kref = sv.max() / sv.min();
            let kappa = ws.eval.kappa;
            assert!(
                (kappa / kref - 1.0).abs() < 1e-6,
                "seed {seed}: {kappa} vs {kref}"
            );
            assert!(ws.rigorous_bound(&pr) <= kappa * (1.0 + 1e-9));
            let spec = modal::spectrum(poles);
            for mp in &ws.eval.modes {
                if mp.overdamped {
                    continue;
                }
                let near = spec
                    .modes
                    .iter()
                    .map(|m| (m.pole.lambda - mp.lambda).norm() / mp.lambda.norm())
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    near < 1e-9,
                    "seed {seed}: λ {} not found ({near})",
                    mp.lambda
                );
            }
        }
    }

    #[test]
    fn rigorous_bound_holds_and_tracks_the_modal_bound() {
        let cfg = Config::embedded_default().unwrap();
        let model = StructuralModel::design(&cfg).unwrap();
        let pr = Problem::new(&model).unwrap();
        let mut ws = Workspace::new(&pr);
        let z = DMatrix::zeros(4, 4);
        ws.evaluate_gains(&pr, &z, &z, KappaVariant::Paper).unwrap();
        // Open loop: decoupled, so κ equals the highest mode's pair.
        let ev = &ws.eval;
        assert_eq!(ev.bound_mode, 3);
        assert!(
            (ev.kappa / ev.bound - 1.0).abs() < 1e-9,
            "{} vs {}",
            ev.kappa,
            ev.bound
        );
        let rig = ws.rigorous_bound(&pr);
        assert!(
            rig <= ev.kappa * (1.0 + 1e-9) && rig > 0.999 * ev.kappa,
            "{rig}"
        );
        for seed in 0..6 {
            let g1 = spd(4, 0.3 * seed as f64, seed);
            let g2 = spd(4, 0.01 + 0.05 * seed as f64, seed + 2);
            ws.evaluate_gains(&pr, &g1, &g2, KappaVariant::Paper)
                .unwrap();
            let rig = ws.rigorous_bound(&pr);
            assert!(
                rig <= ws.eval.kappa * (1.0 + 1e-9),
                "seed {seed}: {rig} > {}",
                ws.eval.kappa
            );
            ws.evaluate_gains(&pr, &g1, &g2, KappaVariant::EnergyScaled)
                .unwrap();
            let rig = ws.rigorous_bound(&pr);
            assert!(rig <= ws.eval.kappa * (1.0 + 1e-9), "energy seed {seed}");
        }
    }
}
