//! Matching closed-loop eigenvalues to open-loop modes by mode shape.
//!
//! The constraints of §3.2 are per mode ("ω_d,i and ζ_i of mode i"), so each
//! closed-loop eigenvalue pair must be attributed to an open-loop mode.
//! Sorting by frequency is wrong as soon as feedback moves a mode past
//! another or over-damps it (two real eigenvalues appear, and the sorted
//! list shifts by one); the attribution must follow the mode *shape*. In
//! modal coordinates (M_b, K_b, C_b diagonal) the open-loop mode i is the
//! unit vector e_i, so the overlap of a closed-loop eigenvector with mode i
//! is |x_i|²/‖x‖² of its displacement part x.
//!
//! The assignment: conjugate pairs first, one mode each, by a Hungarian
//! (optimal, deterministic) assignment maximising total overlap; then the
//! real eigenvalues, two per remaining mode, by a second Hungarian
//! assignment onto two slots per mode. Since 2·pairs + reals = 2N this
//! always gives each mode exactly one pair or two real eigenvalues.

/// Solves the rectangular assignment problem min Σ cost[i][col(i)] for
/// `rows` ≤ `cols` (cost row-major, `rows × cols`), returning each row's
/// column. O(rows²·cols); ties break towards lower indices, so the result
/// is deterministic.
pub(crate) fn hungarian(cost: &[f64], rows: usize, cols: usize) -> Vec<usize> {
    debug_assert!(rows <= cols && cost.len() == rows * cols);
    if rows == 0 {
        return Vec::new();
    }
    // Potentials method (Kuhn–Munkres with Dijkstra-like updates), 1-based.
    let inf = f64::INFINITY;
    let mut u = vec![0.0; rows + 1];
    let mut v = vec![0.0; cols + 1];
    let mut owner = vec![0usize; cols + 1];
    let mut way = vec![0usize; cols + 1];
    let mut minv = vec![inf; cols + 1];
    let mut used = vec![false; cols + 1];
    for i in 1..=rows {
        owner[0] = i;
        let mut j0 = 0;
        minv.fill(inf);
        used.fill(false);
        loop {
            used[j0] = true;
            let i0 = owner[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=cols {
                if !used[j] {
                    let cur = cost[(i0 - 1) * cols + (j - 1)] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            if j1 == 0 {
                // Only possible with non-finite costs; keep what we have.
                break;
            }
            for j in 0..=cols {
                if used[j] {
                    u[owner[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if owner[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            owner[j0] = owner[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![usize::MAX; rows];
    for j in 1..=cols {
        if owner[j] != 0 {
            out[owner[j] - 1] = j - 1;
        }
    }
    // Any row left unassigned (non-finite costs) takes the first free column.
    for i in 0..rows {
        if out[i] == usize::MAX {
            let free = (0..cols).find(|c| !out.contains(c)).unwrap_or(0);
            out[i] = free;
        }
    }
    out
}

/// Which eigenvalue group(s) each mode received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Assigned {
    /// The index of a conjugate pair.
    Pair(usize),
    /// The indices of two real eigenvalues (over-damped mode).
    Reals(usize, usize),
}

/// Assigns `pairs` (overlap row-major, pairs × modes) and `reals`
/// (reals × modes) to `modes` modes. Requires 2·pairs + reals = 2·modes.
pub(crate) fn assign(
    pair_overlap: &[f64],
    n_pairs: usize,
    real_overlap: &[f64],
    n_reals: usize,
    modes: usize,
) -> Vec<Assigned> {
    debug_assert_eq!(2 * n_pairs + n_reals, 2 * modes);
    let mut out: Vec<Option<Assigned>> = vec![None; modes];
    let cost: Vec<f64> = pair_overlap.iter().map(|w| 1.0 - w).collect();
    let cols = hungarian(&cost, n_pairs, modes);
    for (k, &c) in cols.iter().enumerate() {
        out[c] = Some(Assigned::Pair(k));
    }
    let free: Vec<usize> = (0..modes).filter(|&i| out[i].is_none()).collect();
    if n_reals > 0 {
        // Two slots per free mode: slot s belongs to mode free[s / 2].
        let slots = 2 * free.len();
        let mut cost = vec![0.0; n_reals * slots];
        for r in 0..n_reals {
            for s in 0..slots {
                cost[r * slots + s] = 1.0 - real_overlap[r * modes + free[s / 2]];
            }
        }
        let slot_of = hungarian(&cost, n_reals, slots);
        let mut first: Vec<Option<usize>> = vec![None; free.len()];
        for (r, &s) in slot_of.iter().enumerate() {
            let f = s / 2;
            match first[f] {
                None => first[f] = Some(r),
                Some(r0) => out[free[f]] = Some(Assigned::Reals(r0, r)),
            }
        }
    }
    out.into_iter()
        .map(|a| a.unwrap_or(Assigned::Reals(0, 0)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hungarian_finds_the_optimum_not_the_greedy_choice() {
        // Greedy would take (0,0) = 0.1 and then pay 10 for (1,1).
        let cost = [0.1, 0.2, 0.3, 10.0];
        assert_eq!(hungarian(&cost, 2, 2), vec![1, 0]);
        // Rectangular.
        let cost = [5.0, 1.0, 9.0, 1.0, 8.0, 9.0];
        assert_eq!(hungarian(&cost, 2, 3), vec![1, 0]);
    }

    #[test]
    fn over_damped_mode_takes_two_reals() {
        // 3 modes: pairs for modes 0 and 2, two reals for mode 1.
        let pairs = [0.9, 0.05, 0.05, 0.02, 0.08, 0.9];
        let reals = [0.1, 0.8, 0.1, 0.05, 0.9, 0.05];
        let a = assign(&pairs, 2, &reals, 2, 3);
        assert_eq!(
            a,
            vec![Assigned::Pair(0), Assigned::Reals(0, 1), Assigned::Pair(1)]
        );
    }
}
