//! A Hermite finite-element model of the stepped, clamped-free beam with
//! its tip mass.
//!
//! Each element is an Euler–Bernoulli beam with cubic Hermite shape
//! functions, uniform over its length; nodes sit at every plate end and
//! elements are no longer than the configured size. The tip mass M_t and
//! its rotational inertia J_t,G are lumped on the last node's displacement
//! and slope. The clamp removes the first node's two degrees of freedom.
//! Consistent element matrices make the model converge to the continuum
//! frequencies from above as the elements shrink.
//!
//! Nodal degrees of freedom per node: w (m, +y) and w′ (rad).

use nalgebra::{DMatrix, DVector};

use super::ModelError;
use super::section::LinkLayout;
use crate::config::MAX_FE_ELEMENTS;

/// The assembled model (all nodes, including the clamped one).
#[derive(Debug, Clone, PartialEq)]
pub struct FeBeam {
    /// Node positions x [m], from 0 to L.
    pub nodes: Vec<f64>,
    /// Mass matrix over all 2·nodes DOFs, tip mass included.
    pub mass: DMatrix<f64>,
    /// Stiffness matrix over all 2·nodes DOFs.
    pub stiffness: DMatrix<f64>,
}

/// The consistent mass matrix of a uniform element of length l and mass
/// per length m (DOFs w1, w1′, w2, w2′).
pub fn element_mass(m: f64, l: f64) -> [[f64; 4]; 4] {
    let c = m * l / 420.0;
    [
        [156.0 * c, 22.0 * l * c, 54.0 * c, -13.0 * l * c],
        [
            22.0 * l * c,
            4.0 * l * l * c,
            13.0 * l * c,
            -3.0 * l * l * c,
        ],
        [54.0 * c, 13.0 * l * c, 156.0 * c, -22.0 * l * c],
        [
            -13.0 * l * c,
            -3.0 * l * l * c,
            -22.0 * l * c,
            4.0 * l * l * c,
        ],
    ]
}

/// The stiffness matrix of a uniform element of length l and stiffness EI.
pub fn element_stiffness(ei: f64, l: f64) -> [[f64; 4]; 4] {
    let c = ei / l.powi(3);
    [
        [12.0 * c, 6.0 * l * c, -12.0 * c, 6.0 * l * c],
        [6.0 * l * c, 4.0 * l * l * c, -6.0 * l * c, 2.0 * l * l * c],
        [-12.0 * c, -6.0 * l * c, 12.0 * c, -6.0 * l * c],
        [6.0 * l * c, 2.0 * l * l * c, -6.0 * l * c, 4.0 * l * l * c],
    ]
}

/// Hermite shape functions and their x-derivatives at ξ = (x − x1)/l ∈ [0, 1]:
/// w(x) = Σ N_k·d_k with d = [w1, w1′, w2, w2′].
pub fn hermite(xi: f64, l: f64) -> ([f64; 4], [f64; 4]) {
    let (x2, x3) = (xi * xi, xi * xi * xi);
    let n = [
        1.0 - 3.0 * x2 + 2.0 * x3,
        l * (xi - 2.0 * x2 + x3),
        3.0 * x2 - 2.0 * x3,
        l * (x3 - x2),
    ];
    let dn = [
        (-6.0 * xi + 6.0 * x2) / l,
        1.0 - 4.0 * xi + 3.0 * x2,
        (6.0 * xi - 6.0 * x2) / l,
        3.0 * x2 - 2.0 * xi,
    ];
    (n, dn)
}

/// The element count of each segment of `layout` with elements no longer
/// than `max_element` [m], or why the mesh is refused: more than
/// [`MAX_FE_ELEMENTS`] elements (plus one per segment for the rounding up
/// at plate ends), which `Config::validate` already rules out for
/// `model.element_length`, or an element length that is not > 0.
pub fn element_counts(layout: &LinkLayout, max_element: f64) -> Result<Vec<usize>, ModelError> {
    if !(max_element.is_finite() && max_element > 0.0) {
        return Err(ModelError::ElementLength { value: max_element });
    }
    let counts: Vec<f64> = layout
        .segments
        .iter()
        .map(|seg| ((seg.x1 - seg.x0) / max_element - 1e-9).ceil().max(1.0))
        .collect();
    let total: f64 = counts.iter().sum();
    let limit = MAX_FE_ELEMENTS + layout.segments.len();
    // Checked in f64 before any allocation: 1e308 / 0.005 is no usize.
    if total > limit as f64 {
        return Err(ModelError::TooManyElements {
            elements: total,
            limit,
        });
    }
    Ok(counts.into_iter().map(|c| c as usize).collect())
}

impl FeBeam {
    /// Assembles the stepped beam of `layout` with elements no longer than
    /// `max_element` and the tip body (mass [kg], inertia [kg·m²]). Refuses
    /// a mesh [`element_counts`] refuses, before allocating anything.
    pub fn assemble(
        layout: &LinkLayout,
        max_element: f64,
        tip_mass: f64,
        tip_inertia: f64,
    ) -> Result<Self, ModelError> {
        let counts = element_counts(layout, max_element)?;
        let total: usize = counts.iter().sum();
        let mut nodes = Vec::with_capacity(total + 1);
        nodes.push(0.0);
        let mut elems: Vec<(f64, f64)> = Vec::with_capacity(total); // (EI, m) per element
        for (seg, &count) in layout.segments.iter().zip(&counts) {
            let len = seg.x1 - seg.x0;
            for k in 1..=count {
                nodes.push(seg.x0 + len * k as f64 / count as f64);
                elems.push((seg.section.ei, seg.section.mass_per_length));
            }
        }
        let dof = 2 * nodes.len();
        let mut mass = DMatrix::zeros(dof, dof);
        let mut stiffness = DMatrix::zeros(dof, dof);
        for (e, &(ei, m)) in elems.iter().enumerate() {
            let l = nodes[e + 1] - nodes[e];
            let (me, ke) = (element_mass(m, l), element_stiffness(ei, l));
            for a in 0..4 {
                for b in 0..4 {
                    mass[(2 * e + a, 2 * e + b)] += me[a][b];
                    stiffness[(2 * e + a, 2 * e + b)] += ke[a][b];
                }
            }
        }
        mass[(dof - 2, dof - 2)] += tip_mass;
        mass[(dof - 1, dof - 1)] += tip_inertia;
        Ok(Self {
            nodes,
            mass,
            stiffness,
        })
    }

    /// Total DOFs including the clamped node.
    pub fn dof(&self) -> usize {
        self.mass.nrows()
    }

    /// The element containing x and the local coordinate ξ.
    pub fn locate(&self, x: f64) -> (usize, f64, f64) {
        let last = self.nodes.len() - 2;
        let e = match self.nodes.binary_search_by(|n| n.total_cmp(&x)) {
            Ok(i) => i.min(last),
            Err(i) => i.saturating_sub(1).min(last),
        };
        let l = self.nodes[e + 1] - self.nodes[e];
        (e, ((x - self.nodes[e]) / l).clamp(0.0, 1.0), l)
    }

    /// w(x) and w′(x) of a full nodal vector `d` (2·nodes entries).
    pub fn interpolate(&self, d: &DVector<f64>, x: f64) -> (f64, f64) {
        let (e, xi, l) = self.locate(x);
        let (n, dn) = hermite(xi, l);
        (0..4).fold((0.0, 0.0), |(w, s), k| {
            (w + n[k] * d[2 * e + k], s + dn[k] * d[2 * e + k])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hermite_interpolates_nodal_values() {
        let l = 0.3;
        let (n0, dn0) = hermite(0.0, l);
        let (n1, dn1) = hermite(1.0, l);
        assert_eq!(n0, [1.0, 0.0, 0.0, 0.0]);
        assert!(
            (dn0[1] - 1.0).abs() < 1e-15
                && (n1[2] - 1.0).abs() < 1e-15
                && (dn1[3] - 1.0).abs() < 1e-15
        );
    }

    #[test]
    fn element_mass_integrates_rigid_motion() {
        // A unit translation has kinetic mass m·l: sum of the w-w block.
        let me = element_mass(2.0, 0.5);
        let total = me[0][0] + me[0][2] + me[2][0] + me[2][2];
        assert!((total - 1.0).abs() < 1e-14);
    }

    #[test]
    fn oversized_meshes_are_refused_before_allocating() {
        let c = crate::config::Config::embedded_default().unwrap();
        let layout = crate::model::section::stations(&c, true);
        for h in [1e-7, 2e-4, 0.0, -1.0, f64::NAN] {
            assert!(
                FeBeam::assemble(&layout, h, 0.5, 0.0).is_err(),
                "element length {h} accepted"
            );
        }
        // The bound itself: 0.5 m / 500 elements still builds.
        assert!(FeBeam::assemble(&layout, 1e-3, 0.5, 0.0).is_ok());
        assert!(FeBeam::assemble(&layout, 4e-4, 0.5, 0.0).is_err());
        let mut huge = layout.clone();
        huge.segments.last_mut().unwrap().x1 = 1e308;
        assert!(matches!(
            FeBeam::assemble(&huge, 0.005, 0.5, 0.0),
            Err(ModelError::TooManyElements { .. })
        ));
    }

    #[test]
    fn element_stiffness_has_rigid_null_space() {
        let ke = element_stiffness(3.0, 0.2);
        // Translation [1,0,1,0] and rotation [0,1,0.2,1] cost no strain energy.
        for v in [[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.2, 1.0]] {
            for row in ke {
                let f: f64 = row.iter().zip(v).map(|(a, b)| a * b).sum();
                assert!(f.abs() < 1e-9);
            }
        }
    }
}
