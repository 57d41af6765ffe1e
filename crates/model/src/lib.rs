//! # flexlink-model
//!
//! What the controller, the plant simulator and the off-line tools must
//! agree on, and nothing that runs in the loop:
//! - [`config`]: the TOML schema of `flexlinkd.toml` and of the gains
//!   files, every validation rule written once, and the conversion of each
//!   section into the parameters its users need;
//! - [`model`]: the structural model of the flexible link (assumed modes,
//!   joint, tip mass, piezo plates, Hertz contact), in SI units;
//! - [`discrete`]: the discrete realisations of the linear laws, shared by
//!   the loop and its analyses;
//! - [`stability`]: the off-line stability analyses (sampled loop,
//!   force-loop margin, robustness set, recorded ranges);
//! - [`identify`]: the identification experiment's plan, which the daemon
//!   plays and the fit rebuilds.
//!
//! # Why a crate of its own
//! The plant simulator needs the model and the config but must not link the
//! controller (a simulator that shares the controller's code could hide the
//! controller's bugs), and the controller must not link the plant's
//! dynamics. Both depend on this crate instead; it depends on nothing of
//! theirs (only the wire contract, `flexlink-protocol`, for the channel
//! bound and the service names).

#![deny(missing_docs)]

pub mod config;
/// Numbers in messages ([`format::Compact`], [`format::Compact4`]): the
/// config's own formatting, which the supervisor's and the controller's
/// messages share, so that one value reads the same everywhere.
pub use config::format;
pub mod discrete;
pub mod identify;
pub mod model;
pub mod stability;
