//! Stability checks: the control laws closed around the structural model,
//! off the real-time path.
//!
//! `flexlink::law` holds the per-cycle laws and [`crate::model`] the
//! link's matrices, and neither imports the other; this module is where
//! they meet. Both analyses run once (at start-up, in `flexlink design`,
//! in the tools' reports), on dynamically sized matrices for any number of
//! modes N, and may allocate.
//!
//! | module | question | paper |
//! |---|---|---|
//! | [`force_margin`] | how large may K_pf be before the force loop in contact goes unstable? `flexlinkd` refuses larger gains | Eqs. 4–9, 12 |
//! | [`sampled`] | is the piezo loop stable as it really runs: sampled, held, differentiated, amplified? `flexlink design` refuses gains that are not | Eqs. 10, 12 |
//! | [`closed_loop`] | the whole loop (joint, every plant mode, contact, amplifiers, delay, any controller) as one discrete system: its poles | Eqs. 4–10 |
//! | [`robust`] | the same loop on every plant of the robustness set, free, in flight and in contact; `flexlinkd` refuses gains that fail it | — |

pub mod closed_loop;
pub mod force_margin;
pub mod noise;
pub mod robust;
pub mod sampled;
pub mod verified;
