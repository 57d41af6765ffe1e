//! The gain parameter vector p of the paper's Eqs. 13–15 and its maps to the
//! Cholesky-like factors R, Q and the gains G1, G2.
//!
//! The paper parametrises the whole family of symmetric positive
//! (semi-)definite gains by two lower-triangular factors whose diagonals are
//! *squares* of parameters (Eq. 14), so that any real p gives admissible
//! gains and the optimiser needs no semi-definiteness constraint. This
//! module implements exactly that layout; it is the single place that knows
//! the order of p.
//!
//! Order of p (Eq. 15): the lower triangle of R column by column
//! (r11, r21, …, rm1, r22, …, rm2, …, rmm), then that of Q in the same order.
//! Both halves have m(m+1)/2 entries, so p has m(m+1).
//!
//! Units: G1 = R·Rᵀ in V/V, G2 = Q·Qᵀ in V·s/V (Eq. 10 acts on v_ps and
//! v̇_ps). A diagonal parameter is the square root of a factor entry, so its
//! unit is the square root of the factor's.

use nalgebra::DMatrix;

use super::DesignError;

/// The number of entries in one lower triangle, m(m+1)/2.
pub fn triangle_len(m: usize) -> usize {
    m * (m + 1) / 2
}

/// The length of p for m channels, m(m+1) (Eq. 15).
pub fn param_count(m: usize) -> usize {
    2 * triangle_len(m)
}

/// Whether entry k of one half of p (column-wise lower triangle) is a
/// diagonal entry, for m channels.
pub fn is_diagonal(m: usize, k: usize) -> bool {
    let mut idx = 0;
    for j in 0..m {
        if k == idx {
            return true;
        }
        idx += m - j;
        if k < idx {
            return false;
        }
    }
    false
}

/// Writes the lower-triangular factor of Eq. 14 from one half of p
/// (`half.len() == m(m+1)/2`) into `out` (m×m): diagonal entries are the
/// squares of their parameters, the others the parameters themselves.
/// Does not allocate; `out` must be m×m.
pub(crate) fn fill_factor(half: &[f64], out: &mut DMatrix<f64>) {
    let m = out.nrows();
    out.fill(0.0);
    let mut k = 0;
    for j in 0..m {
        for i in j..m {
            let p = half[k];
            out[(i, j)] = if i == j { p * p } else { p };
            k += 1;
        }
    }
}

fn check_len(m: usize, p: &[f64]) -> Result<(), DesignError> {
    if p.len() != param_count(m) {
        return Err(DesignError::Shape {
            what: "p".into(),
            expected: format!("{} entries (m(m+1) with m = {m})", param_count(m)),
            got: format!("{} entries", p.len()),
        });
    }
    Ok(())
}

/// R and Q of Eq. 14 from p (Eq. 15), for m channels.
pub fn factors(m: usize, p: &[f64]) -> Result<(DMatrix<f64>, DMatrix<f64>), DesignError> {
    check_len(m, p)?;
    let t = triangle_len(m);
    let mut r = DMatrix::zeros(m, m);
    let mut q = DMatrix::zeros(m, m);
    fill_factor(&p[..t], &mut r);
    fill_factor(&p[t..], &mut q);
    Ok((r, q))
}

/// G1 = R·Rᵀ [V/V] and G2 = Q·Qᵀ [V·s/V] from p (Eqs. 13–16).
pub fn gains(m: usize, p: &[f64]) -> Result<(DMatrix<f64>, DMatrix<f64>), DesignError> {
    let (r, q) = factors(m, p)?;
    Ok((&r * r.transpose(), &q * q.transpose()))
}

/// p from factors R and Q: both must be m×m lower-triangular with a
/// non-negative diagonal (the square root is taken on the positive branch).
pub fn params_from_factors(r: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<Vec<f64>, DesignError> {
    let m = r.nrows();
    let mut p = Vec::with_capacity(param_count(m));
    for (name, f) in [("R", r), ("Q", q)] {
        if f.nrows() != m || f.ncols() != m {
            return Err(DesignError::Shape {
                what: name.into(),
                expected: format!("{m}x{m}"),
                got: format!("{}x{}", f.nrows(), f.ncols()),
            });
        }
        for j in 0..m {
            for i in 0..j {
                if f[(i, j)] != 0.0 {
                    return Err(DesignError::NotAdmissible {
                        what: format!("{name}[{},{}]", i + 1, j + 1),
                        reason: format!(
                            "expected 0 above the diagonal (Eq. 14), got {}",
                            f[(i, j)]
                        ),
                    });
                }
            }
            for i in j..m {
                let x = f[(i, j)];
                if !x.is_finite() {
                    return Err(DesignError::NotAdmissible {
                        what: format!("{name}[{},{}]", i + 1, j + 1),
                        reason: format!("expected a finite value, got {x}"),
                    });
                }
                if i == j {
                    if x < 0.0 {
                        return Err(DesignError::NotAdmissible {
                            what: format!("{name}[{},{}]", i + 1, j + 1),
                            reason: format!(
                                "expected a diagonal >= 0 (it is a square, Eq. 14), got {x}"
                            ),
                        });
                    }
                    p.push(x.sqrt());
                } else {
                    p.push(x);
                }
            }
        }
    }
    Ok(p)
}

/// p from symmetric positive definite gains, through their Cholesky factors
/// (the unique lower-triangular factor with a positive diagonal).
pub fn params_from_gains(g1: &DMatrix<f64>, g2: &DMatrix<f64>) -> Result<Vec<f64>, DesignError> {
    let m = g1.nrows();
    let mut lf = Vec::with_capacity(2);
    for (name, g) in [("G1", g1), ("G2", g2)] {
        if g.nrows() != m || g.ncols() != m {
            return Err(DesignError::Shape {
                what: name.into(),
                expected: format!("{m}x{m}"),
                got: format!("{}x{}", g.nrows(), g.ncols()),
            });
        }
        let sym = (g + g.transpose()) * 0.5;
        let chol = nalgebra::Cholesky::new(sym).ok_or_else(|| DesignError::NotAdmissible {
            what: name.into(),
            reason: "expected a symmetric positive definite matrix (Cholesky failed)".into(),
        })?;
        lf.push(chol.l());
    }
    params_from_factors(&lf[0], &lf[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_column_wise_lower_triangle() {
        // m = 3: p = [r11 r21 r31 r22 r32 r33 | q11 q21 q31 q22 q32 q33].
        let p: Vec<f64> = (1..=12).map(f64::from).collect();
        let (r, q) = factors(3, &p).unwrap();
        let er = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 2.0, 16.0, 0.0, 3.0, 5.0, 36.0]);
        let eq =
            DMatrix::from_row_slice(3, 3, &[49.0, 0.0, 0.0, 8.0, 100.0, 0.0, 9.0, 11.0, 144.0]);
        assert_eq!(r, er);
        assert_eq!(q, eq);
        assert!(is_diagonal(3, 0) && is_diagonal(3, 3) && is_diagonal(3, 5));
        assert!(!is_diagonal(3, 1) && !is_diagonal(3, 2) && !is_diagonal(3, 4));
        assert_eq!(param_count(4), 20);
    }

    #[test]
    fn round_trip_p_factors_gains() {
        let m = 4;
        let p: Vec<f64> = (0..param_count(m))
            .map(|k| {
                let x = 0.3 + 0.1 * k as f64 - 0.05 * (k * k % 7) as f64;
                // Diagonal parameters on the positive branch, off-diagonal of either sign.
                if is_diagonal(m, k % triangle_len(m)) {
                    x.abs() + 0.1
                } else {
                    x
                }
            })
            .collect();
        let (r, q) = factors(m, &p).unwrap();
        let back = params_from_factors(&r, &q).unwrap();
        for (a, b) in p.iter().zip(&back) {
            assert!((a - b).abs() <= 1e-15 * a.abs().max(1.0), "{a} vs {b}");
        }
        let (g1, g2) = gains(m, &p).unwrap();
        assert_eq!(g1, g1.transpose());
        assert_eq!(g2, g2.transpose());
        assert_eq!(g1, &r * r.transpose());
        let from_g = params_from_gains(&g1, &g2).unwrap();
        for (a, b) in p.iter().zip(&from_g) {
            assert!((a - b).abs() <= 1e-10 * a.abs().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn inadmissible_inputs_are_named() {
        assert!(matches!(
            factors(2, &[1.0; 5]),
            Err(DesignError::Shape { .. })
        ));
        let r = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]);
        let e = params_from_factors(&r, &DMatrix::identity(2, 2)).unwrap_err();
        assert!(e.to_string().contains("R[1,2]"), "{e}");
        let r = DMatrix::from_row_slice(2, 2, &[-1.0, 0.0, 0.0, 1.0]);
        let e = params_from_factors(&r, &DMatrix::identity(2, 2)).unwrap_err();
        assert!(e.to_string().contains("R[1,1]"), "{e}");
        let g = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let e = params_from_gains(&DMatrix::identity(2, 2), &g).unwrap_err();
        assert!(e.to_string().contains("G2"), "{e}");
    }
}
