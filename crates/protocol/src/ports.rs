//! The two ends of the per-cycle link over iceoryx2, ready to use:
//! [`ControllerPorts`] (what `flexlinkd` opens) and [`DriverPorts`] (what a
//! plant simulator or a hardware driver opens).
//!
//! Each `open` does what `docs/protocol.md` §1 and §10 ask: clean up dead
//! nodes, open or create both services with the contract's QoS
//! ([`crate::service::open_pubsub`]), create the subscriber first and then
//! become the one publisher of its direction, refusing if another live one
//! holds it ([`crate::service::single_publisher`]).
//!
//! Both hot paths are one `loan_uninit → write_payload → send` and a short
//! `receive` drain: no allocation, no lock, no syscall once the ports are
//! connected (they run on [`RtService`]). Construct each type on the
//! thread that uses it: iceoryx2 ports are `!Send`.

use core::fmt::Debug;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::rt_service::RtService;
use crate::service::{
    Factory, IoError, IpcOptions, ServiceKind, Setup, open_pubsub, single_publisher, subscriber,
};
use crate::{Command, Measurement};

/// Upper bound on `receive` calls in one drain, so that a peer publishing
/// faster than we read cannot keep a cycle busy. It is well above
/// [`crate::service::SAMPLE_BUFFER`]: in any normal run the drain ends on
/// an empty buffer.
pub const MAX_DRAIN: usize = 16;

/// Receives everything queued (at most [`MAX_DRAIN`]) and keeps the newest
/// payload. Allocation-free.
pub fn drain<T: Debug + ZeroCopySend + Copy + 'static>(
    sub: &Subscriber<RtService, T, ()>,
    kind: ServiceKind,
) -> Result<Option<T>, IoError> {
    let mut newest = None;
    for _ in 0..MAX_DRAIN {
        match sub.receive() {
            Ok(Some(sample)) => newest = Some(*sample.payload()),
            Ok(None) => break,
            Err(source) => {
                return Err(IoError::Receive {
                    service: kind,
                    source,
                });
            }
        }
    }
    Ok(newest)
}

/// Loans, fills and sends one sample. Allocation-free.
pub fn send<T: Debug + ZeroCopySend + Copy + 'static>(
    publisher: &Publisher<RtService, T, ()>,
    kind: ServiceKind,
    value: &T,
) -> Result<(), IoError> {
    let sample = publisher.loan_uninit().map_err(|source| IoError::Loan {
        service: kind,
        source,
    })?;
    sample
        .write_payload(*value)
        .send()
        .map(|_| ())
        .map_err(|source| IoError::Send {
            service: kind,
            source,
        })
}

/// The controller side: subscribes to `<p>/measurement`, publishes
/// `<p>/command` as its single publisher.
pub struct ControllerPorts {
    // Ports first: fields drop in order, and ports must go before the
    // services and the node that own their resources.
    measurements: Subscriber<RtService, Measurement, ()>,
    commands: Publisher<RtService, Command, ()>,
    measurement_service: Factory<RtService, Measurement>,
    _command_service: Factory<RtService, Command>,
    _node: Node<RtService>,
}

impl ControllerPorts {
    /// Opens the controller side under the node name `flexlinkd`. A second
    /// live controller on the same prefix gets [`IoError::AlreadyRunning`].
    pub fn open(opts: &IpcOptions) -> Result<Self, IoError> {
        Self::open_named(opts, "flexlinkd")
    }

    /// Opens the controller side under the node name `node` (a stand-in
    /// controller such as `flexlink check-driver` names itself).
    pub fn open_named(opts: &IpcOptions, node: &str) -> Result<Self, IoError> {
        let setup = Setup::<RtService>::new(opts, node)?;
        let measurement_service =
            open_pubsub::<_, Measurement>(&setup, ServiceKind::Measurement, 0)?;
        let command_service = open_pubsub::<_, Command>(&setup, ServiceKind::Command, 0)?;
        // The subscriber exists before the publisher, so a plant that sees
        // our command publisher knows its measurements will reach us.
        let measurements = subscriber(&measurement_service, ServiceKind::Measurement)?;
        let commands = single_publisher(&opts.prefix, &command_service, ServiceKind::Command)?;
        Ok(Self {
            measurements,
            commands,
            measurement_service,
            _command_service: command_service,
            _node: setup.node,
        })
    }

    /// The newest measurement since the previous call (older ones are
    /// drained: newest wins).
    pub fn read_measurement(&mut self) -> Result<Option<Measurement>, IoError> {
        drain(&self.measurements, ServiceKind::Measurement)
    }

    /// The oldest measurement not yet read (no draining): a reader that
    /// must see every sample (`flexlink check-driver`) loses one only when
    /// more arrive between two calls than the subscriber buffer holds.
    pub fn read_next_measurement(&mut self) -> Result<Option<Measurement>, IoError> {
        match self.measurements.receive() {
            Ok(sample) => Ok(sample.map(|s| *s.payload())),
            Err(source) => Err(IoError::Receive {
                service: ServiceKind::Measurement,
                source,
            }),
        }
    }

    /// Publishes one command.
    pub fn send_command(&mut self, cmd: &Command) -> Result<(), IoError> {
        send(&self.commands, ServiceKind::Command, cmd)
    }

    /// How many measurement publishers (plants) are registered. One atomic
    /// load, no allocation. A plant that exits normally deregisters at
    /// once; one that was killed is counted until
    /// [`crate::service::cleanup_dead_nodes`] runs (from any process).
    pub fn plants(&self) -> usize {
        self.measurement_service
            .dynamic_config()
            .number_of_publishers()
    }

    /// Whether a plant publisher is registered on `<p>/measurement`.
    pub fn plant_connected(&self) -> bool {
        self.plants() > 0
    }
}

/// The plant or driver side: subscribes to `<p>/command`, publishes
/// `<p>/measurement` as its single publisher.
pub struct DriverPorts {
    commands: Subscriber<RtService, Command, ()>,
    measurements: Publisher<RtService, Measurement, ()>,
    command_service: Factory<RtService, Command>,
    _measurement_service: Factory<RtService, Measurement>,
    _node: Node<RtService>,
}

impl DriverPorts {
    /// Opens the driver side under the node name `flexlink-plant`. A second
    /// live plant or driver on the same prefix gets
    /// [`IoError::AlreadyRunning`].
    pub fn open(opts: &IpcOptions) -> Result<Self, IoError> {
        Self::open_named(opts, "flexlink-plant")
    }

    /// Opens the driver side under the node name `node`.
    pub fn open_named(opts: &IpcOptions, node: &str) -> Result<Self, IoError> {
        let setup = Setup::<RtService>::new(opts, node)?;
        let measurement_service =
            open_pubsub::<_, Measurement>(&setup, ServiceKind::Measurement, 0)?;
        let command_service = open_pubsub::<_, Command>(&setup, ServiceKind::Command, 0)?;
        let commands = subscriber(&command_service, ServiceKind::Command)?;
        let measurements =
            single_publisher(&opts.prefix, &measurement_service, ServiceKind::Measurement)?;
        Ok(Self {
            commands,
            measurements,
            command_service,
            _measurement_service: measurement_service,
            _node: setup.node,
        })
    }

    /// The newest command since the previous call (older ones are drained:
    /// newest wins).
    pub fn read_command(&mut self) -> Result<Option<Command>, IoError> {
        drain(&self.commands, ServiceKind::Command)
    }

    /// Publishes one measurement.
    pub fn publish(&mut self, m: &Measurement) -> Result<(), IoError> {
        send(&self.measurements, ServiceKind::Measurement, m)
    }

    /// Whether a controller publisher is registered on `<p>/command`; when
    /// it is, the controller's measurement subscriber exists too, so a
    /// lockstep plant can publish its first sample without losing it. One
    /// atomic load, no allocation; a killed controller is counted until
    /// [`crate::service::cleanup_dead_nodes`] runs.
    pub fn controller_connected(&self) -> bool {
        self.command_service.dynamic_config().number_of_publishers() > 0
    }
}
