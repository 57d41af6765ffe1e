//! The structural model of the link: from geometry to the matrices of the
//! paper's Eqs. 2–7 and 11–12.
//!
//! The link is a stepped Euler–Bernoulli beam: where piezo plates are bonded
//! the section is a composite whose stiffness is about four times the bare
//! beam's ([`section`]). Uniform-beam eigenfunctions converge far too slowly
//! on such a beam, so a fine Hermite finite-element model ([`fe`]) of the
//! stepped beam with its tip mass is solved first and its first N
//! eigenfunctions become the assumed modes ψ ([`assumed_modes`]). In those
//! coordinates M_b and K_b are diagonal and B̄p, Ψ̃, ψ(L) and ψ′(L) follow.
//!
//! Coordinates and signs (used by every module):
//! - x runs along the undeformed link from the clamp (x = 0) to the tip
//!   (x = L), in m;
//! - the deflection w(x) and the tip displacement y are positive towards the
//!   surface, in m; θ is positive in the same sense, in rad;
//! - the assumed modes are mass-normalised (ψᵀ·M·ψ = I) and signed so that
//!   ψ_i(L) > 0, so q_b is in m·√kg.
//!
//! [`modal`] analyses any second-order system, including the closed loop of
//! Eq. 12.
//!
//! The model knows nothing of the control laws: the analyses that close a
//! loop through them (the force-loop margin, the sampled piezo loop) live
//! in [`crate::stability`].

pub mod assumed_modes;
pub mod fe;
pub mod modal;
pub mod section;

pub use assumed_modes::{ModelError, ModelOptions, StructuralModel};

use nalgebra::{DMatrix, DVector};

/// The rigid–flexible link of Eqs. 4–6 in q = [θ; q_b] (dimension 1 + N).
///
/// `M q̈ + B q̇ + K q + J_eᵀ f_e = B_τ τ + B_p v_pa`, with the contact force
/// f_e ≥ 0 pushing the tip back (towards −y).
#[derive(Debug, Clone, PartialEq)]
pub struct RotatingModel {
    /// M = [[J_tot, Ψ̃ᵀ], [Ψ̃, M_b]] [kg·m², kg·m·√kg, kg].
    pub mass: DMatrix<f64>,
    /// B = diag(B_h, C_b).
    pub damping: DMatrix<f64>,
    /// K = diag(0, K_b).
    pub stiffness: DMatrix<f64>,
    /// J_e = [r_h + L, ψ(L)ᵀ]: y = J_e·q [m].
    pub j_e: DVector<f64>,
    /// B_τ = [1; 0].
    pub b_tau: DVector<f64>,
    /// B_p = [0; B̄p], (1 + N) × m [N·m/V].
    pub b_p: DMatrix<f64>,
}
