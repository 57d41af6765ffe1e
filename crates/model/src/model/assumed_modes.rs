//! The assumed-modes model: the first N eigenfunctions of the FE model of the
//! stepped beam serve as the comparison functions ψ of Eq. 1, and the
//! matrices of Eqs. 2–7 follow in those coordinates.
//!
//! Because ψ are eigenfunctions of the clamped link with all its mass and
//! stiffness, M_b = I and K_b = diag(ω²) exactly, and N modes already give the
//! first N frequencies to FE accuracy (uniform-beam functions would need many
//! more). The piezo coupling of a plate on [x1, x2] at lever arm z_p is
//! −e31·w_p·z_p·(ψ′(x2) − ψ′(x1)) per volt along its poling (DESIGN.md §2);
//! a bimorph pair drives its bottom plate in anti-phase, so both halves add.

use nalgebra::{DMatrix, DVector};

use super::RotatingModel;
use super::fe::{FeBeam, hermite};
use super::section::{self, LinkLayout, PlateRole};
use crate::config::Config;

/// The clamped-link model in N assumed modes with m piezo channels.
#[derive(Debug, Clone, PartialEq)]
pub struct StructuralModel {
    /// Clamped natural frequencies ω_i [rad/s], ascending.
    pub omega: DVector<f64>,
    /// Open-loop modal damping ratios ζ_i [-].
    pub zeta: DVector<f64>,
    /// M_b (N×N), identity for mass-normalised modes.
    pub m_b: DMatrix<f64>,
    /// K_b = diag(ω²) (N×N) [1/s² in mass-normalised coordinates].
    pub k_b: DMatrix<f64>,
    /// C_b = diag(2ζω) (N×N) [1/s].
    pub c_b: DMatrix<f64>,
    /// Ψ̃: θ–q_b inertial coupling (N) [√kg·m].
    pub psi_tilde: DVector<f64>,
    /// J_tot = J_h + ∫ρA(r_h+x)² dx + M_t(r_h+L)² + J_tG [kg·m²].
    pub j_tot: f64,
    /// ψ(L): tip deflection per unit modal coordinate (N) [1/√kg].
    pub psi_tip: DVector<f64>,
    /// ψ′(L): tip slope per unit modal coordinate (N) [1/(√kg·m)].
    pub dpsi_tip: DVector<f64>,
    /// B̄p (N×m): modal force per channel volt [N·m/V per (√kg·m)].
    pub bp: DMatrix<f64>,
    /// α of Eq. 7, v_ps = α·B̄pᵀ·q_b [V/(N·m) per V].
    pub alpha: f64,
    /// The exact sensor matrix S (m×N): v_ps = S·q_b, from each sensor
    /// plate's own span; v_ps > 0 when the link curves towards +y under it.
    pub sensor_exact: DMatrix<f64>,
    /// r_h + L: lever arm from the joint axis to the tip [m].
    pub lever: f64,
    /// J_h [kg·m²].
    pub hub_inertia: f64,
    /// B_h [N·m·s/rad].
    pub hub_damping: f64,
    /// FE node positions x [m] (for evaluating ψ anywhere).
    pub nodes: Vec<f64>,
    /// Mode shapes over all FE DOFs [w, w′ per node] (2·nodes × N).
    pub shapes: DMatrix<f64>,
}

/// How to build a [`StructuralModel`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelOptions {
    /// The number of assumed modes N.
    pub modes: usize,
    /// Include the piezo plates (false: the bare beam).
    pub with_plates: bool,
    /// Override `model.element_length` [m].
    pub element_length: Option<f64>,
}

/// Why a model could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelError {
    /// More modes were asked for than the FE model resolves.
    TooManyModes {
        /// Modes requested.
        requested: usize,
        /// Free DOFs available.
        available: usize,
    },
    /// The FE mesh would have more elements than the model allows
    /// ([`crate::config::MAX_FE_ELEMENTS`], plus one per segment).
    TooManyElements {
        /// Elements the mesh would have (f64: it may not fit a usize).
        elements: f64,
        /// The most allowed for this layout.
        limit: usize,
    },
    /// The element length is not a positive finite number.
    ElementLength {
        /// The element length asked for [m].
        value: f64,
    },
    /// The clamped FE stiffness matrix was not positive definite.
    StiffnessNotPositiveDefinite,
    /// The symmetric eigen-solver did not converge.
    EigenSolverFailed,
    /// A mode had a non-positive or non-finite eigenvalue.
    BadEigenvalue {
        /// Mode index (0-based).
        mode: usize,
        /// The eigenvalue ω².
        value: f64,
    },
}

impl std::fmt::Display for ModelError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::TooManyModes {
                requested,
                available,
            } => write!(
                f,
                "{requested} modes requested, but the FE model has only {available} degrees of freedom; \
                 expected modes <= {available} (refine model.element_length)"
            ),
            Self::TooManyElements { elements, limit } => write!(
                f,
                "the FE mesh would have {} elements: expected at most {limit} \
                 (raise model.element_length or shorten beam.length)",
                crate::config::Compact(*elements)
            ),
            Self::ElementLength { value } => write!(
                f,
                "element length {}: expected a finite length > 0 m",
                crate::config::Compact(*value)
            ),
            Self::EigenSolverFailed => write!(
                f,
                "the FE eigen-solver did not converge: expected a well-posed beam"
            ),
            Self::StiffnessNotPositiveDefinite => {
                write!(
                    f,
                    "clamped FE stiffness matrix is not positive definite: expected EI > 0 everywhere"
                )
            }
            Self::BadEigenvalue { mode, value } => {
                write!(
                    f,
                    "mode {} has eigenvalue omega^2 = {value}: expected a finite positive value",
                    mode + 1
                )
            }
        }
    }
}

impl std::error::Error for ModelError {}

impl StructuralModel {
    /// The design model: `design.modes` modes, with plates.
    pub fn design(cfg: &Config) -> Result<Self, ModelError> {
        Self::build(
            cfg,
            &ModelOptions {
                modes: cfg.design.modes,
                with_plates: true,
                element_length: None,
            },
        )
    }

    /// The plant model: `plant.modes` modes, with plates.
    pub fn plant(cfg: &Config) -> Result<Self, ModelError> {
        Self::build(
            cfg,
            &ModelOptions {
                modes: cfg.plant.modes,
                with_plates: true,
                element_length: None,
            },
        )
    }

    /// Builds the model of the configured link.
    pub fn build(cfg: &Config, opts: &ModelOptions) -> Result<Self, ModelError> {
        let layout = section::stations(cfg, opts.with_plates);
        let h = opts.element_length.unwrap_or(cfg.model.element_length);
        let fe = FeBeam::assemble(&layout, h, cfg.tip.mass, cfg.tip.inertia)?;
        let n = opts.modes;
        let free = fe.dof() - 2;
        if n > free {
            return Err(ModelError::TooManyModes {
                requested: n,
                available: free,
            });
        }
        // Generalised symmetric-definite problem K φ = ω² M φ on the free
        // DOFs. Short elements make both matrices badly conditioned
        // (cond(M) ~ 1e14 with 0.1 mm elements), and reducing with M's
        // Cholesky factor would bury the low modes in round-off of the
        // high ones. So the pencil is inverted: with D = diag(K)^(-1/2) and
        // D·K·D = L·Lᵀ, the standard symmetric problem
        // (L⁻¹·D·M·D·L⁻ᵀ) y = (1/ω²) y has the *low* modes as its largest
        // eigenvalues, which come out to relative precision. φ = D·L⁻ᵀ·y,
        // then mass-normalised.
        let d = DVector::from_fn(free, |i, _| 1.0 / fe.stiffness[(i + 2, i + 2)].sqrt());
        let scale =
            |a: &DMatrix<f64>| DMatrix::from_fn(free, free, |i, j| d[i] * a[(i + 2, j + 2)] * d[j]);
        let chol = nalgebra::Cholesky::new(scale(&fe.stiffness))
            .ok_or(ModelError::StiffnessNotPositiveDefinite)?;
        let linv = chol
            .l()
            .solve_lower_triangular(&DMatrix::identity(free, free))
            .ok_or(ModelError::StiffnessNotPositiveDefinite)?;
        let b = &linv * scale(&fe.mass) * linv.transpose();
        // faer's self-adjoint solver (LAPACK-grade); nalgebra has one too,
        // but faer is already our non-symmetric solver.
        let fb = faer::Mat::<f64>::from_fn(free, free, |i, j| 0.5 * (b[(i, j)] + b[(j, i)]));
        let eig = fb
            .self_adjoint_eigen(faer::Side::Lower)
            .map_err(|_| ModelError::EigenSolverFailed)?;
        let (vals, vecs) = (eig.S(), eig.U());
        let mut order: Vec<usize> = (0..free).collect();
        order.sort_by(|&i, &j| vals[j].total_cmp(&vals[i]));

        let dof = fe.dof();
        let mut shapes = DMatrix::zeros(dof, n);
        let mut omega = DVector::zeros(n);
        for (col, &k) in order.iter().take(n).enumerate() {
            let mu = vals[k];
            if !(mu.is_finite() && mu > 0.0) {
                return Err(ModelError::BadEigenvalue {
                    mode: col,
                    value: 1.0 / mu,
                });
            }
            omega[col] = (1.0 / mu).sqrt();
            let y = DVector::from_fn(free, |i, _| vecs[(i, k)]);
            // yᵀy = 1 gives φᵀMφ = μ: divide by √μ to mass-normalise.
            let phi = (linv.transpose() * y).component_mul(&d) / mu.sqrt();
            // Sign convention: ψ_i(L) > 0 (or ψ′_i(L) > 0 if the tip is a node).
            let tip = phi[free - 2];
            let sign = if tip.abs() > 1e-12 * phi.amax() {
                tip.signum()
            } else {
                phi[free - 1].signum()
            };
            shapes
                .view_mut((2, col), (free, 1))
                .copy_from(&(phi * sign));
        }

        let r_h = cfg.hub.radius;
        let rigid = DVector::from_fn(dof, |i, _| {
            if i % 2 == 0 {
                r_h + fe.nodes[i / 2]
            } else {
                1.0
            }
        });
        let m_rigid = &fe.mass * &rigid;
        let psi_tilde = shapes.transpose() * &m_rigid;
        let j_tot = cfg.hub.inertia + rigid.dot(&m_rigid);

        let zeta = DVector::from_fn(n, |i, _| cfg.model.modal_damping.of(i));
        let (bp, sensor_exact) = coupling(&layout, &fe.nodes, &shapes);
        Ok(Self {
            m_b: DMatrix::identity(n, n),
            k_b: DMatrix::from_diagonal(&omega.map(|w| w * w)),
            c_b: DMatrix::from_diagonal(&omega.zip_map(&zeta, |w, z| 2.0 * z * w)),
            omega,
            zeta,
            psi_tilde,
            j_tot,
            psi_tip: shapes.row(dof - 2).transpose(),
            dpsi_tip: shapes.row(dof - 1).transpose(),
            bp,
            alpha: layout.alpha,
            sensor_exact,
            lever: r_h + cfg.beam.length,
            hub_inertia: cfg.hub.inertia,
            hub_damping: cfg.hub.damping,
            nodes: fe.nodes,
            shapes,
        })
    }

    /// The same link in its first `n` modes (n ≤ N). Exact: the modes are
    /// the FE eigenvectors, so the n-mode model is the first n of them.
    pub fn truncated(&self, n: usize) -> Self {
        let n = n.min(self.modes());
        let m = self.channels();
        Self {
            omega: self.omega.rows(0, n).into_owned(),
            zeta: self.zeta.rows(0, n).into_owned(),
            m_b: self.m_b.view((0, 0), (n, n)).into_owned(),
            k_b: self.k_b.view((0, 0), (n, n)).into_owned(),
            c_b: self.c_b.view((0, 0), (n, n)).into_owned(),
            psi_tilde: self.psi_tilde.rows(0, n).into_owned(),
            j_tot: self.j_tot,
            psi_tip: self.psi_tip.rows(0, n).into_owned(),
            dpsi_tip: self.dpsi_tip.rows(0, n).into_owned(),
            bp: self.bp.view((0, 0), (n, m)).into_owned(),
            alpha: self.alpha,
            sensor_exact: self.sensor_exact.view((0, 0), (m, n)).into_owned(),
            lever: self.lever,
            hub_inertia: self.hub_inertia,
            hub_damping: self.hub_damping,
            nodes: self.nodes.clone(),
            shapes: self.shapes.columns(0, n).into_owned(),
        }
    }

    /// The number of modes N.
    pub fn modes(&self) -> usize {
        self.omega.len()
    }

    /// The number of piezo channels m.
    pub fn channels(&self) -> usize {
        self.bp.ncols()
    }

    /// ψ(x) and ψ′(x) of every mode at x ∈ [0, L].
    pub fn psi_at(&self, x: f64) -> (DVector<f64>, DVector<f64>) {
        let last = self.nodes.len() - 2;
        let e = self
            .nodes
            .partition_point(|&n| n <= x)
            .saturating_sub(1)
            .min(last);
        let l = self.nodes[e + 1] - self.nodes[e];
        let (sh, dsh) = hermite(((x - self.nodes[e]) / l).clamp(0.0, 1.0), l);
        let n = self.modes();
        let mut w = DVector::zeros(n);
        let mut s = DVector::zeros(n);
        for k in 0..4 {
            let row = self.shapes.row(2 * e + k);
            for i in 0..n {
                w[i] += sh[k] * row[i];
                s[i] += dsh[k] * row[i];
            }
        }
        (w, s)
    }

    /// The rotating model of Eqs. 4–6 in q = [θ; q_b].
    pub fn rotating(&self) -> RotatingModel {
        let n = self.modes();
        let mut mass = DMatrix::zeros(n + 1, n + 1);
        mass[(0, 0)] = self.j_tot;
        mass.view_mut((0, 1), (1, n))
            .copy_from(&self.psi_tilde.transpose());
        mass.view_mut((1, 0), (n, 1)).copy_from(&self.psi_tilde);
        mass.view_mut((1, 1), (n, n)).copy_from(&self.m_b);
        let mut damping = DMatrix::zeros(n + 1, n + 1);
        damping[(0, 0)] = self.hub_damping;
        damping.view_mut((1, 1), (n, n)).copy_from(&self.c_b);
        let mut stiffness = DMatrix::zeros(n + 1, n + 1);
        stiffness.view_mut((1, 1), (n, n)).copy_from(&self.k_b);
        let mut j_e = DVector::zeros(n + 1);
        j_e[0] = self.lever;
        j_e.rows_mut(1, n).copy_from(&self.psi_tip);
        let mut b_tau = DVector::zeros(n + 1);
        b_tau[0] = 1.0;
        let mut b_p = DMatrix::zeros(n + 1, self.channels());
        b_p.view_mut((1, 0), (n, self.channels()))
            .copy_from(&self.bp);
        RotatingModel {
            mass,
            damping,
            stiffness,
            j_e,
            b_tau,
            b_p,
        }
    }
}

/// B̄p (N×m) and the exact sensor matrix S (m×N) from the slopes of ψ at
/// the segment ends.
fn coupling(
    layout: &LinkLayout,
    nodes: &[f64],
    shapes: &DMatrix<f64>,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = shapes.ncols();
    let m = layout.channels;
    let slope = |x: f64| -> DVector<f64> {
        // Every segment end is an FE node, so the slope is a nodal DOF.
        let k = nodes.partition_point(|&v| v < x - 1e-12);
        shapes.row(2 * k + 1).transpose()
    };
    let mut bp = DMatrix::zeros(n, m);
    let mut s = DMatrix::zeros(m, n);
    for seg in &layout.segments {
        let d = slope(seg.x1) - slope(seg.x0);
        for p in &seg.plates {
            match p.role {
                PlateRole::ActuatorTop | PlateRole::ActuatorBottom => {
                    let polarity = if p.role == PlateRole::ActuatorTop {
                        1.0
                    } else {
                        -1.0
                    };
                    let c = -layout.e31 * p.width * p.z_p * polarity;
                    let mut col = bp.column_mut(p.channel);
                    col += &d * c;
                }
                PlateRole::Sensor => {
                    let c = layout.e31 * p.width * p.z_p / layout.sensor_capacitance;
                    let mut row = s.row_mut(p.channel);
                    row += d.transpose() * c;
                }
            }
        }
    }
    (bp, s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        Config::embedded_default().unwrap()
    }

    fn bare_uniform(tip_mass: f64) -> Config {
        let mut c = cfg();
        c.piezo.stations.clear();
        c.tip.mass = tip_mass;
        c.tip.inertia = 0.0;
        c
    }

    fn opts(modes: usize, h: f64) -> ModelOptions {
        ModelOptions {
            modes,
            with_plates: true,
            element_length: Some(h),
        }
    }

    /// Root of f in [a, b] by bisection (f(a), f(b) of opposite sign).
    fn bisect(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
        let fa = f(a);
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if (f(m) > 0.0) == (fa > 0.0) {
                a = m
            } else {
                b = m
            }
        }
        0.5 * (a + b)
    }

    /// The first roots βL of the clamped-free beam with a tip mass ratio μ:
    /// 1 + cos βL·cosh βL + μ·βL·(cos βL·sinh βL − sin βL·cosh βL) = 0.
    fn characteristic_roots(mu: f64, count: usize) -> Vec<f64> {
        let f =
            |b: f64| 1.0 + b.cos() * b.cosh() + mu * b * (b.cos() * b.sinh() - b.sin() * b.cosh());
        // Scale out cosh to keep the sign test well conditioned.
        let g = |b: f64| f(b) / b.cosh();
        let mut roots = Vec::new();
        let mut x = 0.05;
        while roots.len() < count {
            let y = x + 0.01;
            if g(x).signum() != g(y).signum() {
                roots.push(bisect(g, x, y));
            }
            x = y;
        }
        roots
    }

    fn omega_from_beta(c: &Config, beta_l: f64) -> f64 {
        let l = c.beam.length;
        beta_l.powi(2) / l.powi(2) * (c.beam.flexural_rigidity / c.beam.mass_per_length).sqrt()
    }

    #[test]
    fn bare_clamped_free_beam_matches_textbook_beta_l() {
        let c = bare_uniform(0.0);
        let m = StructuralModel::build(&c, &opts(4, 0.005)).unwrap();
        for (i, bl) in [1.8751, 4.6941, 7.8548, 10.9955].iter().enumerate() {
            let expect = omega_from_beta(&c, *bl);
            let err = (m.omega[i] - expect).abs() / expect;
            assert!(
                err < 1e-3,
                "mode {}: {} vs {expect} ({err:.2e})",
                i + 1,
                m.omega[i]
            );
        }
    }

    #[test]
    fn bare_beam_with_tip_mass_matches_characteristic_equation() {
        let c = bare_uniform(0.5);
        let mu = c.tip.mass / (c.beam.mass_per_length * c.beam.length);
        let roots = characteristic_roots(mu, 4);
        // Sanity of the root finder itself: μ = 0 gives the textbook values.
        assert!((characteristic_roots(0.0, 1)[0] - 1.8751).abs() < 1e-4);
        let m = StructuralModel::build(&c, &opts(4, 0.005)).unwrap();
        for (i, bl) in roots.iter().enumerate() {
            let expect = omega_from_beta(&c, *bl);
            let err = (m.omega[i] - expect).abs() / expect;
            assert!(
                err < 1e-3,
                "mode {}: {} vs {expect} ({err:.2e})",
                i + 1,
                m.omega[i]
            );
        }
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // i indexes modes across four meshes
    fn frequencies_converge_as_elements_halve() {
        let c = cfg();
        let w: Vec<DVector<f64>> = [0.04, 0.02, 0.01, 0.005]
            .iter()
            .map(|&h| StructuralModel::build(&c, &opts(4, h)).unwrap().omega)
            .collect();
        for i in 0..4 {
            let d: Vec<f64> = (0..3)
                .map(|k| (w[k][i] - w[k + 1][i]).abs() / w[3][i])
                .collect();
            // Cubic Hermite elements converge like h⁴ in frequency: each
            // halving shrinks the change by well over 4×, until it reaches
            // round-off (1e-7 relative; mode 1 starts there).
            let floor = 1e-7;
            assert!(
                d[1] < (d[0] / 4.0).max(floor) && d[2] < (d[1] / 4.0).max(floor),
                "mode {}: {d:?}",
                i + 1
            );
            assert!(d[2] < 1e-5, "mode {} not converged: {d:?}", i + 1);
        }
    }

    #[test]
    fn default_layout_reproduces_table_3() {
        let m = StructuralModel::design(&cfg()).unwrap();
        for (i, w) in [22.6, 332.0, 1021.0, 2030.0].iter().enumerate() {
            let err = (m.omega[i] - w).abs() / w;
            assert!(
                err < 0.01,
                "mode {}: {} vs {w} ({:.2} %)",
                i + 1,
                m.omega[i],
                100.0 * err
            );
        }
    }

    #[test]
    fn modes_are_mass_normalised_and_signed() {
        let c = cfg();
        let layout = section::stations(&c, true);
        let fe =
            FeBeam::assemble(&layout, c.model.element_length, c.tip.mass, c.tip.inertia).unwrap();
        let m = StructuralModel::plant(&c).unwrap();
        let mb = m.shapes.transpose() * &fe.mass * &m.shapes;
        let kb = m.shapes.transpose() * &fe.stiffness * &m.shapes;
        assert!((mb - DMatrix::identity(8, 8)).amax() < 1e-9);
        assert!((kb - &m.k_b).amax() < 1e-6 * m.k_b.amax());
        assert!(m.psi_tip.iter().all(|&v| v > 0.0));
        let (w, s) = m.psi_at(c.beam.length);
        assert!((w - &m.psi_tip).amax() < 1e-12 && (s - &m.dpsi_tip).amax() < 1e-12);
    }

    #[test]
    fn bimorph_coupling_has_the_right_signs_and_symmetry() {
        let c = cfg();
        let m = StructuralModel::design(&c).unwrap();
        // Mode 1 curves the whole link towards +y (ψ1″ > 0), so every pair
        // driven with +V pushes mode 1 the same way: all positive.
        assert!(m.bp.row(0).iter().all(|&b| b > 0.0), "{}", m.bp);
        // The pair's column equals −e31·w·(z_top − z_bot)·Δψ′ over its span
        // when the sensor is left off (symmetric section).
        let mut nos = c.clone();
        nos.piezo.sensor.thickness = 1e-12;
        let m2 = StructuralModel::design(&nos).unwrap();
        let e31 = c.piezo.material.d31 / c.piezo.material.s11_e;
        let lever = c.beam.thickness + c.piezo.actuator.thickness; // z_top − z_bot
        for (j, &x) in c.piezo.stations.iter().enumerate() {
            let (_, s0) = m2.psi_at(x);
            let (_, s1) = m2.psi_at(x + c.piezo.actuator.length);
            let expect = (s1 - s0) * (-e31 * c.piezo.actuator.width * lever);
            assert!(
                (m2.bp.column(j) - &expect).amax() < 1e-6 * expect.amax(),
                "channel {j}"
            );
        }
        // Driving both plates in phase instead cancels on a symmetric
        // section: top and bottom contributions are equal and opposite.
        let layout = section::stations(&nos, true);
        for seg in &layout.segments {
            let zs: Vec<f64> = seg
                .plates
                .iter()
                .filter(|p| p.role != PlateRole::Sensor)
                .map(|p| p.z_p)
                .collect();
            if zs.len() == 2 {
                assert!((zs[0] + zs[1]).abs() < 1e-9, "{zs:?}");
            }
        }
    }

    #[test]
    fn eq7_sensor_approximates_exact_sensor_for_mode_one() {
        let m = StructuralModel::design(&cfg()).unwrap();
        assert!(m.alpha > 0.0);
        let eq7 = m.bp.transpose() * m.alpha;
        // For the first mode the curvature is nearly uniform over a plate,
        // so Eq. 7 and the exact sensor agree to within tens of percent.
        for j in 0..m.channels() {
            let (a, b) = (eq7[(j, 0)], m.sensor_exact[(j, 0)]);
            assert!(
                b > 0.0 && (a / b - 1.0).abs() < 0.5,
                "channel {j}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn rigid_body_quantities_match_hand_integrals() {
        // Bare uniform beam, tip mass, r_h = 0: J_tot = J_h + mL³/3 + M_t L².
        let c = bare_uniform(0.5);
        let m = StructuralModel::build(&c, &opts(3, 0.005)).unwrap();
        let l = c.beam.length;
        let expect = c.hub.inertia + c.beam.mass_per_length * l.powi(3) / 3.0 + 0.5 * l * l;
        assert!((m.j_tot - expect).abs() < 1e-12 * expect);
        let r = m.rotating();
        assert_eq!(r.mass.nrows(), 4);
        assert!((r.mass.clone() - r.mass.transpose()).amax() < 1e-15);
        assert!(
            nalgebra::Cholesky::new(r.mass).is_some(),
            "M must be positive definite"
        );
    }

    #[test]
    fn too_many_modes_is_an_error() {
        let e = StructuralModel::build(&cfg(), &opts(10_000, 0.05)).unwrap_err();
        assert!(matches!(e, ModelError::TooManyModes { .. }), "{e}");
    }
}
