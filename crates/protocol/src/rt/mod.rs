//! The operating-system side of a real-time thread, shared by every
//! process of the system: `flexlinkd`'s control thread, the simulator and
//! any driver on the kit.
//!
//! - [`setup`]: `mlockall`, heap and stack prefaulting, `SCHED_FIFO` at a
//!   priority and CPU affinity for the calling thread, with a per-step
//!   report, so that a machine without the privileges degrades with one
//!   warning per refused step instead of failing;
//! - [`affinity`]: moving whole groups of threads between CPUs (the
//!   daemon's housekeeping threads off the RT core).
//!
//! Both are thin, tested wrappers of `libc` calls; they live here, not in
//! the controller, so that a driver (which links only this crate and the
//! kit) runs the same code as `flexlinkd`, not a copy of it.

pub mod affinity;
pub mod setup;

pub use setup::{RtReport, RtSetup, RtSetupError, RtStep, StepFailure, StepOutcome};
