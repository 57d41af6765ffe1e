//! flexlink-tools: everything offline, and the `flexlink` CLI.
//!
//! The controller library (`flexlink`) holds what the real-time daemon
//! links; this crate holds what it must not: the gain synthesis of the
//! paper's §3.2 ([`design`], on SLSQP), the report and its figures
//! ([`report`], on plotters), the impact metrics ([`metrics`]), the path
//! from a recording to metrics and report inputs ([`analysis`]), and the
//! reading side of recordings ([`telemetry`]: MCAP reading and CSV export).
//! The `flexlink` binary (demo, modes, design, report, export, bench and
//! the operator commands) is built on top of them.
//!
//! The arrows point one way: this crate depends on `flexlink` (and through
//! it on `flexlink-protocol`), never the reverse, so `flexlinkd` and
//! `flexlink-plant` link no plotting, no optimisation and no MCAP reading.
#![deny(missing_docs)]

pub mod analysis;
pub mod design;
pub mod identify;
pub mod joint_damping;
pub mod metrics;
pub mod report;
pub mod telemetry;

// The wire contract under the path the tools' modules use
// (`crate::protocol::…`).
use flexlink::protocol;
