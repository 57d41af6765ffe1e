//! The iceoryx2 shared-memory backend (inter-process `ipc` services) of
//! the flexlink protocol.
//!
//! This is how `flexlinkd` and a plant process (`flexlink-plant` or a real
//! driver) talk. Zero-copy shared memory is the only transport that keeps a
//! 10 kHz round trip within a few µs on a PC; iceoryx2 also gives us
//! crash-safe resource clean-up and per-user permissions. The wire types are
//! [`crate::protocol`]'s, the service names come from
//! [`crate::protocol::ServiceNames`], and `docs/protocol.md` spells out the
//! contract for foreign drivers.
//!
//! # Ports and quality of service
//!
//! The controller and the plant use `open_or_create` with the values below
//! (a foreign driver must use the same); the CLI side only opens. The hot paths never block: the
//! buffers overflow safely (the oldest sample is dropped), and publishers
//! discard rather than wait if a foreign peer created a service without
//! safe overflow.
//!
//! | service       | single port        | subscriber buffer | history | why |
//! |---------------|--------------------|-------------------|---------|-----|
//! | `measurement` | 1 publisher (plant) | [`SAMPLE_BUFFER`] | 0 | the controller wants the newest sample only; a new controller must not act on an old one |
//! | `command`     | 1 publisher (controller) | [`SAMPLE_BUFFER`] | 0 | the plant applies the newest; a restarted plant must not replay an old command |
//! | `status`      | 1 publisher | [`SAMPLE_BUFFER`] | [`STATUS_HISTORY`] | a CLI that joins gets the newest status at the next publish |
//! | `control`     | 1 server | — | — | one controller answers operator requests |
//!
//! In lockstep exactly one sample is outstanding per cycle, so a buffer of
//! [`SAMPLE_BUFFER`] = 2 leaves room for one late cycle in real time; the
//! readers drain and keep the newest anyway, so a larger buffer would only
//! cost more `receive` calls after an overrun.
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
//!
//! # Single instance and crashed peers
//!
//! Before opening, every constructor removes the stale resources of dead
//! nodes ([`cleanup_dead_nodes`]), so that a controller restarted after a
//! `kill -9` starts normally. Each single-port role is then checked twice:
//! the service allows only one such port, and the count is checked before
//! and after our port is created. A second live controller on the same
//! prefix gets [`IoError::AlreadyRunning`].

mod operator;
mod plant;
pub mod rt_service;

pub use operator::{ControlClient, ControlServer, StatusPublisher, StatusSubscriber};
pub use plant::{IpcPlantEndpoint, IpcPlantIo};

use std::path::PathBuf;

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use super::{IoError, PortKind, ServiceKind};
use crate::protocol::ServiceNames;

/// Subscriber buffer of every publish-subscribe service, in samples. It is
/// also iceoryx2's default, so a driver that keeps the default opens
/// compatibly.
pub const SAMPLE_BUFFER: usize = 2;
/// History of the status service, in samples: a late subscriber gets the
/// newest status.
pub const STATUS_HISTORY: usize = 1;
/// Most subscribers per publish-subscribe service (the peer plus
/// monitors and recorders).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Most control clients (CLI invocations) at the same time.
pub const MAX_CONTROL_CLIENTS: usize = 8;

/// Where and how to reach the flexlink services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcOptions {
    /// Service-name prefix (`ipc.prefix`, default `flexlink`).
    pub prefix: String,
    /// An iceoryx2 TOML config file; `None` uses iceoryx2's global config
    /// (its usual search path, else built-in defaults).
    pub iceoryx_config: Option<PathBuf>,
}

impl IpcOptions {
    /// Options for `prefix` with iceoryx2's global config.
    pub fn new(prefix: impl Into<String>) -> Self {
        Self {
            prefix: prefix.into(),
            iceoryx_config: None,
        }
    }

    /// The checked service names under [`Self::prefix`].
    pub fn service_names(&self) -> Result<ServiceNames, IoError> {
        ServiceNames::new(&self.prefix).map_err(|reason| IoError::InvalidPrefix {
            prefix: self.prefix.clone(),
            reason,
        })
    }

    /// The iceoryx2 config these options name.
    pub fn load_config(&self) -> Result<Config, IoError> {
        match &self.iceoryx_config {
            None => Ok(Config::global_config().clone()),
            Some(path) => {
                let text = path.to_string_lossy();
                let file = FilePath::new(text.as_bytes()).map_err(|e| IoError::IceoryxConfig {
                    path: path.clone(),
                    reason: format!("not a valid file path ({e:?})"),
                })?;
                Config::from_file(&file).map_err(|e| IoError::IceoryxConfig {
                    path: path.clone(),
                    reason: format!("{e:?}"),
                })
            }
        }
    }
}

impl From<&crate::config::IpcConfig> for IpcOptions {
    fn from(c: &crate::config::IpcConfig) -> Self {
        Self::new(c.prefix.clone())
    }
}

/// Removes the stale resources of every dead iceoryx2 node under `config`
/// (processes that died without cleaning up, e.g. after `kill -9`) and
/// returns how many nodes were cleaned. Nodes that another process is
/// cleaning, or that this user may not touch, are skipped. Not for the RT
/// thread: it lists and removes files.
pub fn cleanup_dead_nodes(config: &Config) -> usize {
    let mut cleaned = 0;
    let listed = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                Err(e) => tracing::debug!("dead iceoryx2 node not cleaned: {e}"),
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("cannot list iceoryx2 nodes to clean dead ones: {e}");
    }
    if cleaned > 0 {
        tracing::info!("removed the stale resources of {cleaned} dead iceoryx2 node(s)");
    }
    cleaned
}

/// The parts every constructor needs: checked names, the config (after
/// the dead-node clean-up) and a node with signal handling disabled (the
/// binaries handle signals with `ctrlc`).
struct Setup<S: iceoryx2::service::Service = ipc::Service> {
    names: ServiceNames,
    node: Node<S>,
}

impl<S: iceoryx2::service::Service> Setup<S> {
    fn new(opts: &IpcOptions, node_name: &str) -> Result<Self, IoError> {
        let names = opts.service_names()?;
        let config = opts.load_config()?;
        cleanup_dead_nodes(&config);
        let name = NodeName::new(node_name).map_err(|e| IoError::Node {
            reason: format!("node name {node_name:?} refused ({e:?})"),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(|e| IoError::Node {
                reason: e.to_string(),
            })?;
        Ok(Self { names, node })
    }

    fn name(&self, kind: ServiceKind) -> &str {
        match kind {
            ServiceKind::Measurement => &self.names.measurement,
            ServiceKind::Command => &self.names.command,
            ServiceKind::Status => &self.names.status,
            ServiceKind::Control => &self.names.control,
        }
    }

    fn service_name(&self, kind: ServiceKind) -> Result<ServiceName, IoError> {
        let name = self.name(kind);
        ServiceName::new(name).map_err(|e| IoError::OpenService {
            service: kind,
            name: name.to_owned(),
            reason: format!("not a valid iceoryx2 service name ({e:?})"),
        })
    }

    fn open_error(&self, kind: ServiceKind, reason: impl ToString) -> IoError {
        IoError::OpenService {
            service: kind,
            name: self.name(kind).to_owned(),
            reason: reason.to_string(),
        }
    }
}

/// Refuses a second holder of a single-port role: `count` is the number of
/// such ports already registered (ours excluded before creation, included
/// after).
fn ensure_single(
    prefix: &str,
    service: ServiceKind,
    port: PortKind,
    count: usize,
    allowed: usize,
) -> Result<(), IoError> {
    if count > allowed {
        return Err(IoError::AlreadyRunning {
            prefix: prefix.to_owned(),
            service,
            port,
        });
    }
    Ok(())
}

fn port_error(service: ServiceKind, port: PortKind, reason: impl ToString) -> IoError {
    IoError::CreatePort {
        service,
        port,
        reason: reason.to_string(),
    }
}
