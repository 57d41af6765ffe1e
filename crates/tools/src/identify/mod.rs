//! `flexlink identify`: the off-line half of the identification (issue 16).
//!
//! `flexlinkd --identify` runs a periodic multisine through the joint
//! torque and the piezo plates and records it; this module turns the
//! recording into a model the synthesis understands:
//!
//! 1. [`frf`]: per-period DFTs of the commanded inputs and the measured
//!    outputs over the measured periods, averaged; H1 with its coherence
//!    and the noise of the averages.
//! 2. [`model`]: the grey box, the configured link with E_b·I_b, m_b, the
//!    structural damping of each mode in the band, d31, the sensor
//!    constant α, the tip mass and the hub's inertia and damping scaled,
//!    sampled exactly as the synthesis samples it.
//! 3. [`fit`]: the output-error fit of the grey box to the averaged spectra
//!    (Levenberg–Marquardt), the standard errors, the fit quality per
//!    channel and the quality gate.
//! 4. [`output`]: ID.toml, the config with the fitted values, its
//!    `[identified]` section and the robustness set widened to the fit's
//!    uncertainty.
//! 5. [`recording`]: from a recording to the series and the plan's layout.
//!
//! Why a grey box and not a black-box fit: the result must be a config
//! the synthesis, the start-up check and the simulator already take, and
//! physical parameters carry to what the experiment did not excite (the
//! contact, modes above the band).

pub mod fit;
pub mod frf;
pub mod model;
pub mod output;
pub mod recording;

#[cfg(test)]
mod tests;
