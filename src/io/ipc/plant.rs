//! The per-cycle link over iceoryx2: [`IpcPlantIo`] in the controller,
//! [`IpcPlantEndpoint`] in the plant or driver process.
//!
//! Both are the protocol crate's ready-made ports
//! ([`crate::protocol::ports`], which a Rust driver uses without this
//! crate), which implement the protocol's [`PlantIo`](crate::io::PlantIo)
//! and [`Endpoint`](crate::io::Endpoint) there: every hot path is one
//! `loan_uninit → write_payload → send` and a short `receive` drain, with no
//! allocation, no lock and no syscall once the ports are connected.

#[cfg(doc)]
use crate::io::IoError;
use crate::protocol::ports::{ControllerPorts, DriverPorts};

/// The controller side over iceoryx2: subscribes to `<p>/measurement`,
/// publishes `<p>/command` as its single publisher
/// ([`ControllerPorts::open`]; a second live controller on the same prefix
/// gets [`IoError::AlreadyRunning`]).
///
/// `!Send`: construct it on the RT thread, before the loop.
pub type IpcPlantIo = ControllerPorts;

/// The plant side over iceoryx2: subscribes to `<p>/command`, publishes
/// `<p>/measurement` as its single publisher ([`DriverPorts::open`]).
///
/// `!Send`: construct it on the thread that runs the plant loop.
pub type IpcPlantEndpoint = DriverPorts;
