//! The control laws: pure, allocation-free functions of one control cycle.
//!
//! Every law here is a plain struct with a method that maps this cycle's
//! inputs (and, for the filters, their own small state) to an output. None
//! of them knows about time sources, I/O, modes or logging: the
//! [`crate::controller`] decides which law runs in which mode, and the
//! [`crate::supervisor`] decides whether the result may reach the plant.
//! That split is what lets every law be unit-tested against a hand
//! computation, and lets the per-cycle path be proved allocation-free.
//!
//! | module | law | paper |
//! |---|---|---|
//! | [`approach`] | joint PD tracking a tip-speed ramp (free motion) | DESIGN.md §3 |
//! | [`force_law`] | explicit force control with feed-forward | Eq. 9 |
//! | [`differentiator`] | filtered derivative of the sensor voltages | Eq. 10 (erratum) |
//! | [`piezo_damping`] | collocated piezo damping | Eq. 10 (erratum) |
//! | [`rate_feedback`] | multivariable rate feedback θ̇, ḟ, v̇_ps → τ, v_pa with roll-off (the flexlink profile) | Eq. 9 + extension of Eq. 10 |
//! | [`saturation`] | symmetric clamp of every output, NaN → 0; direction-preserving piezo clamp (flexlink profile) | — |
//!
//! # Channel vectors and gain matrices
//! Piezo quantities are carried in fixed-size nalgebra types sized for the
//! wire format, [`MAX_CHANNELS`] = 8: a [`ChannelVector`] holds one value
//! per channel with only the first m (the configured channel count) valid
//! and the rest kept at exactly zero, and a [`GainMatrix`] is an 8×8 matrix
//! whose m×m top-left block holds G1 or G2 and whose padding is zero. With
//! zero padding `G·v` never mixes an unused channel into a used one, so the
//! laws need no branches on m; [`mask`] restores the padding wherever data
//! enters from outside. Const generics were the alternative, but m comes
//! from the config at run time and the wire arrays are fixed at 8 anyway.
//!
//! Only per-cycle laws live here, and nothing here knows the structural
//! model: the off-line stability analyses that close these laws around the
//! model (the K_pf margin, the sampled piezo loop) are in
//! [`flexlink_model::stability`].

pub mod approach;
pub mod differentiator;
pub mod force_law;
pub mod piezo_damping;
pub mod rate_feedback;
pub mod saturation;

use nalgebra::{SMatrix, SVector};

pub use crate::protocol::MAX_CHANNELS;

/// One value per piezo channel [V or V/s]; entries at index ≥ m are zero.
pub type ChannelVector = SVector<f64, MAX_CHANNELS>;

/// An m×m piezo gain (G1 [V/V] or G2 [V·s/V]) zero-padded to 8×8.
pub type GainMatrix = SMatrix<f64, MAX_CHANNELS, MAX_CHANNELS>;

/// Copies the first `channels` entries of `values` into a [`ChannelVector`]
/// and zeroes the rest, so that garbage in unused wire slots never reaches
/// a law. `channels` above [`MAX_CHANNELS`] is treated as [`MAX_CHANNELS`].
#[inline]
pub fn mask(values: &[f64; MAX_CHANNELS], channels: usize) -> ChannelVector {
    ChannelVector::from_fn(|i, _| if i < channels { values[i] } else { 0.0 })
}

/// Builds a zero-padded [`GainMatrix`] from a row-major m×m matrix.
///
/// Returns `None` if the matrix is not square, is larger than
/// [`MAX_CHANNELS`], or holds a non-finite entry. This runs at start-up,
/// not per cycle.
pub fn gain_matrix(rows: &[Vec<f64>]) -> Option<GainMatrix> {
    let m = rows.len();
    if rows.iter().any(|r| r.len() != m) {
        return None;
    }
    padded_gain(&nalgebra::DMatrix::from_fn(m, m, |i, j| rows[i][j]))
}

/// Builds a zero-padded [`GainMatrix`] from an m×m matrix (as a parsed
/// gains file holds it); `None` under the same rules as [`gain_matrix`].
/// Start-up only.
pub fn padded_gain(g: &nalgebra::DMatrix<f64>) -> Option<GainMatrix> {
    let m = g.nrows();
    if m > MAX_CHANNELS || !g.is_square() || g.iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(GainMatrix::from_fn(|i, j| {
        if i < m && j < m { g[(i, j)] } else { 0.0 }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_zeroes_unused_slots() {
        let raw = [1.0, 2.0, f64::NAN, 4.0, 5.0, 6.0, 7.0, 8.0];
        let v = mask(&raw, 2);
        assert_eq!(v[0], 1.0);
        assert_eq!(v[1], 2.0);
        assert!(v.iter().skip(2).all(|&x| x == 0.0));
        let all = mask(&raw, 99);
        assert_eq!(all[7], 8.0);
    }

    #[test]
    fn gain_matrix_pads_and_refuses_bad_shapes() {
        let g = gain_matrix(&[vec![1.0, 2.0], vec![3.0, 4.0]]).unwrap();
        assert_eq!(g[(0, 1)], 2.0);
        assert_eq!(g[(1, 0)], 3.0);
        assert_eq!(g[(2, 2)], 0.0);
        assert_eq!(g[(0, 7)], 0.0);
        assert!(gain_matrix(&[vec![1.0, 2.0]]).is_none());
        assert!(gain_matrix(&[vec![f64::INFINITY]]).is_none());
        assert!(gain_matrix(&vec![vec![0.0; 9]; 9]).is_none());
        assert_eq!(gain_matrix(&[]).unwrap(), GainMatrix::zeros());
    }
}
