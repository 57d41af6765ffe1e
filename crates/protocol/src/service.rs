//! Opening the flexlink services over iceoryx2 the way `docs/protocol.md`
//! says: node creation, `open_or_create` with the contract's quality of
//! service, the clean-up of dead nodes, and the single-instance check.
//!
//! This is how `flexlinkd` and a plant process (`flexlink-plant` or a real
//! driver) find each other. Zero-copy shared memory is the only transport
//! that keeps a 10 kHz round trip within a few µs on a PC; iceoryx2 also
//! gives us crash-safe resource clean-up and per-user permissions. The wire
//! types are [`crate`]'s, the service names come from
//! [`crate::ServiceNames`], and `docs/protocol.md` spells out the contract
//! for foreign drivers. The controller's ports built on these helpers
//! (`flexlink::io::ipc`) live in the `flexlink` crate; a Rust driver can use
//! the same helpers without linking the controller.
//!
//! # Ports and quality of service
//!
//! The controller and the plant use `open_or_create` with the values below
//! ([`open_pubsub`]; a foreign driver must use the same); the CLI side only opens. The hot paths never block: the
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
//! The per-cycle services run on [`crate::rt_service::RtService`], which is
//! `ipc::Service` with allocation-free sample loans (iceoryx2 0.10
//! allocates on every `loan_uninit` otherwise; see that module); every
//! helper here is generic over the service type.
//!
//! # Single instance and crashed peers
//!
//! Before opening, every constructor removes the stale resources of dead
//! nodes ([`cleanup_dead_nodes`], called by [`Setup::new`]), so that a
//! controller restarted after a `kill -9` starts normally. Each single-port
//! role is then checked twice ([`single_publisher`]): the service allows
//! only one such port, and the count is checked before and after our port
//! is created. A second live controller on the same prefix gets
//! [`IoError::AlreadyRunning`].

use core::fmt::Debug;
use std::path::PathBuf;

use iceoryx2::config::Config;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::ServiceNames;
use crate::domain::{self, Source};

mod error;
pub use error::{IoError, PortKind, ServiceKind};

/// Subscriber buffer of every publish-subscribe service, in samples. It is
/// also iceoryx2's default, so a driver that keeps the default opens
/// compatibly.
pub const SAMPLE_BUFFER: usize = 2;
/// History of the status service, in samples: a late subscriber gets the
/// newest status.
pub const STATUS_HISTORY: usize = 1;
/// Most subscribers per per-cycle service, `measurement` and `command`
/// (the peer plus monitors and recorders). It is also iceoryx2's default,
/// so a driver that keeps the default opens compatibly.
pub const MAX_SUBSCRIBERS: usize = 8;
/// Most subscribers of `<p>/status`: every `flexlink status` (one-shot or
/// `--watch`) holds one while it runs, so the status service allows many
/// more than iceoryx2's default of 8.
pub const STATUS_MAX_SUBSCRIBERS: usize = 64;
/// Most nodes attached to `<p>/status`: each subscriber comes from its own
/// process (node), plus the controller's publisher node and some slack for
/// dead nodes not yet cleaned up.
pub const STATUS_MAX_NODES: usize = STATUS_MAX_SUBSCRIBERS + 8;
/// Most control clients (CLI invocations) at the same time.
pub const MAX_CONTROL_CLIENTS: usize = 8;

/// Where and how to reach the flexlink services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcOptions {
    /// Service-name prefix (`ipc.prefix`, default `flexlink`).
    pub prefix: String,
    /// An iceoryx2 TOML config file (`--iceoryx-config`); `None` uses the
    /// file named by `$FLEXLINK_ICEORYX_CONFIG`, else this user's private
    /// domain ([`crate::domain`]). iceoryx2's own built-in domain, shared
    /// by every user of the machine, is never used implicitly.
    pub iceoryx_config: Option<PathBuf>,
}

impl IpcOptions {
    /// Options for `prefix` in the default domain ([`crate::domain`]).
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

    /// The iceoryx2 config these options name, and where it came from
    /// ([`crate::domain::load`]; the private domain is set up on first use).
    pub fn load(&self) -> Result<(Config, Source), IoError> {
        domain::load(self.iceoryx_config.as_deref()).map_err(IoError::from)
    }

    /// The iceoryx2 config these options name.
    pub fn load_config(&self) -> Result<Config, IoError> {
        self.load().map(|(config, _)| config)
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
pub struct Setup<S: iceoryx2::service::Service = ipc::Service> {
    /// The checked service names under the prefix.
    pub names: ServiceNames,
    /// The node every service and port of this role hangs off.
    pub node: Node<S>,
    /// The iceoryx2 config the node was created with.
    pub config: Config,
    /// Where that config came from.
    pub source: Source,
}

impl<S: iceoryx2::service::Service> Setup<S> {
    /// Checks the names, loads the iceoryx2 config, cleans up dead nodes
    /// and creates a node called `node_name`.
    pub fn new(opts: &IpcOptions, node_name: &str) -> Result<Self, IoError> {
        let names = opts.service_names()?;
        let (config, source) = opts.load()?;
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
        domain::harden(&config, &source);
        Ok(Self {
            names,
            node,
            config,
            source,
        })
    }

    /// The full name of one service, `<prefix>/<service>`.
    pub fn name(&self, kind: ServiceKind) -> &str {
        match kind {
            ServiceKind::Measurement => &self.names.measurement,
            ServiceKind::Command => &self.names.command,
            ServiceKind::Status => &self.names.status,
            ServiceKind::Control => &self.names.control,
        }
    }

    /// The iceoryx2 service name of one service.
    pub fn service_name(&self, kind: ServiceKind) -> Result<ServiceName, IoError> {
        let name = self.name(kind);
        ServiceName::new(name).map_err(|e| IoError::OpenService {
            service: kind,
            name: name.to_owned(),
            reason: format!("not a valid iceoryx2 service name ({e:?})"),
        })
    }

    /// An [`IoError::OpenService`] for one service.
    pub fn open_error(&self, kind: ServiceKind, reason: impl ToString) -> IoError {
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
pub fn ensure_single(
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

/// An [`IoError::CreatePort`] for one port.
pub fn port_error(service: ServiceKind, port: PortKind, reason: impl ToString) -> IoError {
    IoError::CreatePort {
        service,
        port,
        reason: reason.to_string(),
    }
}

/// The port factory of one publish-subscribe service (no user header).
pub type Factory<S, T> = PubSubFactory<S, T, ()>;

/// Opens (or creates) one of the per-cycle publish-subscribe services with
/// the QoS of the module table.
pub fn open_pubsub<S: Service, T: Debug + ZeroCopySend + 'static>(
    setup: &Setup<S>,
    kind: ServiceKind,
    history: usize,
) -> Result<Factory<S, T>, IoError> {
    let name = setup.service_name(kind)?;
    let builder = setup
        .node
        .service_builder(&name)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .subscriber_max_buffer_size(SAMPLE_BUFFER)
        .history_size(history)
        .enable_safe_overflow(true);
    let builder = match kind {
        ServiceKind::Status => builder
            .max_subscribers(STATUS_MAX_SUBSCRIBERS)
            .max_nodes(STATUS_MAX_NODES),
        _ => builder.max_subscribers(MAX_SUBSCRIBERS),
    };
    builder
        .open_or_create()
        .map_err(|e| setup.open_error(kind, e))
}

/// Creates the one publisher of `factory`, refusing if another live one
/// holds the role.
pub fn single_publisher<S: Service, T: Debug + ZeroCopySend + 'static>(
    prefix: &str,
    factory: &Factory<S, T>,
    kind: ServiceKind,
) -> Result<Publisher<S, T, ()>, IoError> {
    let count = || factory.dynamic_config().number_of_publishers();
    ensure_single(prefix, kind, PortKind::Publisher, count(), 0)?;
    let publisher = factory
        .publisher_builder()
        .max_loaned_samples(1)
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => IoError::AlreadyRunning {
                prefix: prefix.to_owned(),
                service: kind,
                port: PortKind::Publisher,
            },
            e => port_error(kind, PortKind::Publisher, e),
        })?;
    // A foreign opener may have created the service allowing more than one
    // publisher; two racing starters then both see the other and both stop,
    // which is safe (never two controllers).
    ensure_single(prefix, kind, PortKind::Publisher, count(), 1)?;
    Ok(publisher)
}

/// Creates a subscriber of `factory` with the contract's buffer size.
pub fn subscriber<S: Service, T: Debug + ZeroCopySend + 'static>(
    factory: &Factory<S, T>,
    kind: ServiceKind,
) -> Result<Subscriber<S, T, ()>, IoError> {
    factory
        .subscriber_builder()
        .buffer_size(SAMPLE_BUFFER)
        .create()
        .map_err(|e| port_error(kind, PortKind::Subscriber, e))
}
