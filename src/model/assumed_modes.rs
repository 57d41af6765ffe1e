//! The assumed-modes model: the first N eigenfunctions of the FE model of the
//! stepped beam, and the matrices of Eqs. 2–7 in those coordinates.

use nalgebra::{DMatrix, DVector};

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
    /// C_b = diag(2ζω) (N×N).
    pub c_b: DMatrix<f64>,
    /// Ψ̃: θ–q_b inertial coupling (N).
    pub psi_tilde: DVector<f64>,
    /// J_tot = J_h + ∫ρA(r_h+x)² dx + M_t(r_h+L)² + J_tG [kg·m²].
    pub j_tot: f64,
    /// ψ(L): tip deflection per unit modal coordinate (N).
    pub psi_tip: DVector<f64>,
    /// ψ′(L): tip slope per unit modal coordinate (N).
    pub dpsi_tip: DVector<f64>,
    /// B̄p (N×m): generalised modal force per channel volt [N·m/V per √kg·m].
    pub bp: DMatrix<f64>,
    /// α of Eq. 7 (v_ps = α·B̄pᵀ·q_b) [V²/(N·m)].
    pub alpha: f64,
    /// The exact sensor matrix S (m×N): v_ps = S·q_b from each sensor
    /// plate's own span.
    pub sensor_exact: DMatrix<f64>,
    /// r_h + L: the lever arm from joint axis to tip [m].
    pub lever: f64,
    /// J_h [kg·m²].
    pub hub_inertia: f64,
    /// B_h [N·m·s/rad].
    pub hub_damping: f64,
}
