//! flexlink: hard-real-time impact control of a flexible-link manipulator.
//!
//! This is the controller library, the root of the workspace's one-way
//! arrows: it depends on the wire contract (`flexlink-protocol`,
//! re-exported as [`protocol`]) and nothing else of the workspace, and
//! holds everything `flexlinkd` links: the configuration, the structural
//! model, the per-cycle laws, the stability checks that refuse unstable
//! gains, the supervisor and the controller, the plant I/O backends, the RT
//! building blocks, the loop, the recorder (the writing side of telemetry)
//! and the daemon's start-up wiring ([`daemon`]). The offline tools — gain
//! synthesis, reports and plots, metrics, reading recordings, the
//! `flexlink` CLI — live in `flexlink-tools`, which depends on this crate;
//! the plant's dynamics live in `plant-sim`, which links only [`protocol`],
//! [`config`] and [`model`] (and the I/O and RT helpers) from here. So the
//! RT daemon never links plotting or optimisation.
#![deny(missing_docs)]

pub mod bridge;
pub mod controller;
pub mod daemon;
pub mod io;
pub mod law;
pub mod logging;
pub mod rt;
pub mod runtime;
pub mod supervisor;
pub mod telemetry;

/// The wire contract: the `flexlink-protocol` crate, re-exported so that
/// `flexlink::protocol::…` paths keep working.
pub use flexlink_protocol as protocol;
