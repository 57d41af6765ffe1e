//! The iceoryx2 shared-memory backend (inter-process `ipc` services) of
//! the flexlink protocol: the controller's and the plant's per-cycle ports,
//! and the operator services.
//!
//! The services are opened by the protocol crate's helpers
//! ([`crate::protocol::service`]: node, `open_or_create` with the
//! contract's QoS, dead-node clean-up, single-instance check), which a Rust
//! driver can use without this crate; they are re-exported here, so
//! `flexlink::io::ipc::{IpcOptions, cleanup_dead_nodes, …}` keep working.
//! This module names the ports that implement [`super::PlantIo`] and
//! [`super::Endpoint`] for the controller and the plant, and adds the
//! daemon's and the CLI's operator services.
//!
//! # Threads and allocation
//!
//! The per-cycle types ([`IpcPlantIo`], [`IpcPlantEndpoint`]) and the
//! [`StatusPublisher`] run on [`rt_service::RtService`], which is
//! `ipc::Service` with allocation-free sample loans (iceoryx2 0.10 allocates
//! on every `loan_uninit` otherwise; see that module). Their `read`/`write`
//! and `publish` do not allocate once connected. One exception remains
//! inside iceoryx2: the first cycle after a peer (re)connects maps the new
//! peer's segment and allocates while doing so (about 50 small allocations,
//! once). The operator services run on plain `ipc::Service`.
//!
//! iceoryx2 ports are single-threaded (`!Send`): construct each type on the
//! thread that uses it — [`IpcPlantIo`] on the RT thread before the loop
//! starts, [`StatusPublisher`] and [`ControlServer`] on the non-RT thread.
//! Each type owns its own node, so they are independent.

mod operator;
mod plant;

pub use operator::{
    ANSWER_GRACE, ControlCall, ControlClient, ControlServer, StatusPublisher, StatusSubscriber,
};
pub use plant::{IpcPlantEndpoint, IpcPlantIo};

pub use crate::protocol::ports;
pub use crate::protocol::rt_service;
pub use crate::protocol::service::{
    IpcOptions, MAX_CONTROL_CLIENTS, MAX_SUBSCRIBERS, SAMPLE_BUFFER, STATUS_HISTORY,
    STATUS_MAX_SUBSCRIBERS, cleanup_dead_nodes,
};
