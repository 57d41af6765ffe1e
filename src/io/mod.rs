//! The controller's view of the plant, and the plant's view of the controller.
//!
//! One control cycle is *read → laws → write*, as in ros2_control's hardware
//! interface: [`PlantIo::read`] hands the RT loop the newest [`Measurement`]
//! that arrived since the previous cycle, the laws compute, and
//! [`PlantIo::write`] hands the [`Command`] back. The mirror trait
//! [`Endpoint`] is what a plant, a simulator or a hardware driver sees.
//! Both traits are the protocol crate's ([`crate::protocol::endpoint`]):
//! the driver kit's loop runs over the same [`Endpoint`], so there is one
//! driver-side trait for every backend and every driver.
//!
//! Why two small traits and several backends: the RT loop must not care
//! whether the plant is a simulator in another process ([`ipc`], iceoryx2
//! shared memory), a simulator on another thread of the same test
//! ([`inprocess`]), or a future amplifier driver linked into the daemon. All
//! backends pass one conformance suite (the `flexlink-conformance` crate,
//! `crates/conformance`, a dev-dependency: it is not compiled into the
//! daemon), so the loop's tests on one backend hold for the others.
//!
//! Both hot paths (`read`/`write`, `read_command`/`publish`) are
//! allocation-free, lock-free and never block after construction; the
//! `io_no_alloc` test binary checks this with a counting allocator. Each
//! backend names its own error type (an associated type): iceoryx2's
//! [`IoError`] for [`ipc`], which carries only `Copy` data on the hot paths
//! so that even a failing cycle does not allocate, and `Infallible` for
//! [`inprocess`]. The loop never looks inside an error; it counts it.
//!
//! [`IoError`], [`ServiceKind`] and [`PortKind`] belong to the protocol
//! crate's service helpers (`flexlink_protocol::service`), which open the
//! iceoryx2 services for every backend and every driver; they are
//! re-exported here with the two traits.

pub mod inprocess;
pub mod ipc;

pub use crate::protocol::endpoint::{Endpoint, PlantIo};
pub use crate::protocol::service::{IoError, PortKind, ServiceKind};
#[cfg(doc)]
use crate::protocol::{Command, Measurement};
