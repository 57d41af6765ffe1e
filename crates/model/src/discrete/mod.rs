//! The discrete realisations of the controller's linear laws: the
//! coefficients and state-space matrices that the loop runs
//! (`flexlink::law`) and that the stability analyses close around the plant
//! ([`crate::stability`]). They live here, with the analyses, so that the
//! system that is checked off line is bit for bit the system that runs,
//! while the analyses link none of the loop.

pub mod differentiator;
pub mod rate_feedback;
