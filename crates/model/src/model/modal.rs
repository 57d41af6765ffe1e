//! Modal analysis of any second-order system M q̈ + C q̇ + K q = 0, and of
//! the closed loop of Eq. 12.
//!
//! The state matrix A = [[0, I], [−M⁻¹K, −M⁻¹C]] is not symmetric once C
//! is not proportional, so its eigenvectors come from faer's general
//! eigen-solver (nalgebra has none for non-symmetric matrices). Each
//! under-damped mode is a conjugate pair λ = −ζ·ω_n ± i·ω_d; real
//! eigenvalues (rigid-body or over-damped motion) are reported separately.
//!
//! Units: eigenvalues in rad/s, ω_n and ω_d in rad/s, ζ dimensionless.

use nalgebra::{Complex, DMatrix, DVector};

/// One eigenvalue of the state matrix with its eigenvector.
#[derive(Debug, Clone, PartialEq)]
pub struct Pole {
    /// λ [rad/s].
    pub lambda: Complex<f64>,
    /// The state eigenvector [q; q̇] (2n), unit 2-norm.
    pub vector: DVector<Complex<f64>>,
}

/// An under-damped mode: a conjugate pole pair, represented by the member
/// with positive imaginary part.
#[derive(Debug, Clone, PartialEq)]
pub struct Mode {
    /// Natural frequency ω_n = |λ| [rad/s].
    pub omega_n: f64,
    /// Damped frequency ω_d = Im λ [rad/s].
    pub omega_d: f64,
    /// Damping ratio ζ = −Re λ / |λ| [-].
    pub zeta: f64,
    /// The pole with Im λ > 0.
    pub pole: Pole,
}

/// The whole spectrum, split into modes and real poles.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    /// Under-damped modes, lowest ω_n first.
    pub modes: Vec<Mode>,
    /// Real eigenvalues (rigid-body, over-damped), ascending by |λ|.
    pub real: Vec<Pole>,
}

/// Why a modal analysis failed.
#[derive(Debug, Clone, PartialEq)]
pub enum ModalError {
    /// The matrices do not have matching square shapes.
    Shape {
        /// What was expected.
        expected: String,
        /// What came.
        got: String,
    },
    /// M is singular.
    SingularMass,
    /// The eigen-solver did not converge (or the input was not finite).
    EigenSolver,
}

impl std::fmt::Display for ModalError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Shape { expected, got } => {
                write!(f, "matrix shape: expected {expected}, got {got}")
            }
            Self::SingularMass => {
                write!(f, "mass matrix is singular: expected M positive definite")
            }
            Self::EigenSolver => write!(f, "eigen-solver failed: expected a finite state matrix"),
        }
    }
}

impl std::error::Error for ModalError {}

/// Poles whose |Im λ| is below this fraction of |λ| count as real.
const REAL_TOL: f64 = 1e-9;

/// The first-order state matrix of M q̈ + C q̇ + K q = 0.
pub fn state_matrix(
    m: &DMatrix<f64>,
    c: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> Result<DMatrix<f64>, ModalError> {
    let n = m.nrows();
    for (name, a) in [("M", m), ("C", c), ("K", k)] {
        if a.nrows() != n || a.ncols() != n {
            return Err(ModalError::Shape {
                expected: format!("{name} {n}x{n}"),
                got: format!("{}x{}", a.nrows(), a.ncols()),
            });
        }
    }
    let lu = m.clone().lu();
    let mk = lu.solve(k).ok_or(ModalError::SingularMass)?;
    let mc = lu.solve(c).ok_or(ModalError::SingularMass)?;
    let mut a = DMatrix::zeros(2 * n, 2 * n);
    a.view_mut((0, n), (n, n)).fill_with_identity();
    a.view_mut((n, 0), (n, n)).copy_from(&(-mk));
    a.view_mut((n, n), (n, n)).copy_from(&(-mc));
    Ok(a)
}

/// Eigenvalues and unit-norm eigenvectors of a general real matrix (faer).
pub fn eigen(a: &DMatrix<f64>) -> Result<Vec<Pole>, ModalError> {
    if a.iter().any(|x| !x.is_finite()) {
        return Err(ModalError::EigenSolver);
    }
    let n = a.nrows();
    let fa = faer::Mat::<f64>::from_fn(n, n, |i, j| a[(i, j)]);
    let evd = fa.eigen().map_err(|_| ModalError::EigenSolver)?;
    let (s, u) = (evd.S(), evd.U());
    Ok((0..n)
        .map(|j| {
            let mut v = DVector::from_fn(n, |i, _| {
                let z = u[(i, j)];
                Complex::new(z.re, z.im)
            });
            let norm = v.norm();
            if norm > 0.0 {
                v /= Complex::new(norm, 0.0);
            }
            let l = s[j];
            Pole {
                lambda: Complex::new(l.re, l.im),
                vector: v,
            }
        })
        .collect())
}

/// Splits poles into under-damped modes (Im λ > 0 members) and real poles.
pub fn spectrum(poles: Vec<Pole>) -> Spectrum {
    let mut modes = Vec::new();
    let mut real = Vec::new();
    for p in poles {
        let mag = p.lambda.norm();
        if p.lambda.im.abs() <= REAL_TOL * mag.max(1e-300) {
            real.push(p);
        } else if p.lambda.im > 0.0 {
            modes.push(Mode {
                omega_n: mag,
                omega_d: p.lambda.im,
                zeta: -p.lambda.re / mag,
                pole: p,
            });
        }
    }
    modes.sort_by(|a, b| a.omega_n.total_cmp(&b.omega_n));
    real.sort_by(|a, b| a.lambda.norm().total_cmp(&b.lambda.norm()));
    Spectrum { modes, real }
}

/// Modal analysis of M q̈ + C q̇ + K q = 0.
pub fn second_order(
    m: &DMatrix<f64>,
    c: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> Result<Spectrum, ModalError> {
    Ok(spectrum(eigen(&state_matrix(m, c, k)?)?))
}

/// The closed-loop matrices of Eq. 12 with the open-loop damping kept:
/// (C_b + α·B̄p·G2·B̄pᵀ, K_b + α·B̄p·G1·B̄pᵀ).
pub fn eq12_matrices(
    model: &super::StructuralModel,
    g1: &DMatrix<f64>,
    g2: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), ModalError> {
    let m = model.channels();
    for (name, g) in [("G1", g1), ("G2", g2)] {
        if g.nrows() != m || g.ncols() != m {
            return Err(ModalError::Shape {
                expected: format!("{name} {m}x{m}"),
                got: format!("{}x{}", g.nrows(), g.ncols()),
            });
        }
    }
    let bp = &model.bp;
    let c = &model.c_b + bp * g2 * bp.transpose() * model.alpha;
    let k = &model.k_b + bp * g1 * bp.transpose() * model.alpha;
    Ok((c, k))
}

/// The closed loop of Eq. 12 for gains G1 and G2 (m×m).
pub fn closed_loop(
    model: &super::StructuralModel,
    g1: &DMatrix<f64>,
    g2: &DMatrix<f64>,
) -> Result<Spectrum, ModalError> {
    let (c, k) = eq12_matrices(model, g1, g2)?;
    second_order(&model.m_b, &c, &k)
}

/// The open loop of the clamped link (Eq. 11 with C_b).
pub fn open_loop(model: &super::StructuralModel) -> Result<Spectrum, ModalError> {
    second_order(&model.m_b, &model.c_b, &model.k_b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::model::StructuralModel;

    #[test]
    fn single_oscillator_hand_case() {
        // m = 2, c = 0.8, k = 50: ω_n = 5, ζ = c/(2√(km)) = 0.04.
        let s = second_order(
            &DMatrix::from_element(1, 1, 2.0),
            &DMatrix::from_element(1, 1, 0.8),
            &DMatrix::from_element(1, 1, 50.0),
        )
        .unwrap();
        assert_eq!(s.modes.len(), 1);
        let m = &s.modes[0];
        assert!((m.omega_n - 5.0).abs() < 1e-12);
        assert!((m.zeta - 0.04).abs() < 1e-12);
        assert!((m.omega_d - 5.0 * (1.0f64 - 0.04 * 0.04).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn over_damped_and_rigid_poles_are_real() {
        // m = 1, c = 10, k = 1: ζ = 5, two real poles; and a free mass: λ = 0, 0.
        let s = second_order(
            &DMatrix::identity(2, 2),
            &DMatrix::from_diagonal(&DVector::from_vec(vec![10.0, 0.0])),
            &DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 0.0])),
        )
        .unwrap();
        assert!(s.modes.is_empty());
        assert_eq!(s.real.len(), 4);
    }

    #[test]
    fn zero_gains_leave_modes_unchanged() {
        let model = StructuralModel::design(&Config::embedded_default().unwrap()).unwrap();
        let z = DMatrix::zeros(4, 4);
        let open = open_loop(&model).unwrap();
        let closed = closed_loop(&model, &z, &z).unwrap();
        for (o, c) in open.modes.iter().zip(&closed.modes) {
            assert_eq!(o.omega_n, c.omega_n);
            assert_eq!(o.zeta, c.zeta);
        }
        for (i, o) in open.modes.iter().enumerate() {
            assert!((o.omega_n - model.omega[i]).abs() < 1e-9 * model.omega[i]);
            assert!((o.zeta - 0.01).abs() < 1e-9);
        }
    }

    #[test]
    fn positive_definite_g2_raises_every_damping_ratio() {
        let model = StructuralModel::design(&Config::embedded_default().unwrap()).unwrap();
        let open = open_loop(&model).unwrap();
        // A full (non-diagonal) SPD G2 = Q·Qᵀ with Q lower-triangular.
        let q = DMatrix::from_row_slice(
            4,
            4,
            &[
                0.3, 0.0, 0.0, 0.0, //
                0.1, 0.2, 0.0, 0.0, //
                -0.05, 0.1, 0.25, 0.0, //
                0.02, -0.1, 0.05, 0.15,
            ],
        );
        // Scaled so that no mode is pushed past critical damping.
        let g2 = &q * q.transpose() * 0.01;
        let closed = closed_loop(&model, &DMatrix::zeros(4, 4), &g2).unwrap();
        assert_eq!(closed.modes.len(), 4);
        for (o, c) in open.modes.iter().zip(&closed.modes) {
            assert!(c.zeta > o.zeta, "ζ {} -> {}", o.zeta, c.zeta);
        }
    }
}
