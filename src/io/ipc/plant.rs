//! The per-cycle link over iceoryx2: [`IpcPlantIo`] in the controller,
//! [`IpcPlantEndpoint`] in the plant or driver process.
//!
//! Both hot paths are one `loan_uninit → write_payload → send` and a short
//! `receive` drain: no allocation, no lock, no syscall once the ports are
//! connected.

use core::fmt::Debug;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::rt_service::RtService;
use crate::io::{IoError, PlantEndpoint, PlantIo, ServiceKind};
use crate::protocol::service::{Factory, Setup, open_pubsub, single_publisher, subscriber};
use crate::protocol::{Command, Measurement};

/// Upper bound on `receive` calls in one drain, so that a peer publishing
/// faster than we read cannot keep a cycle busy. It is well above
/// [`crate::protocol::service::SAMPLE_BUFFER`]: in any normal run the drain ends on an empty buffer.
const MAX_DRAIN: usize = 16;

/// Receives everything queued and keeps the newest payload.
fn drain<T: Debug + ZeroCopySend + Copy + 'static>(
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

/// Loans, fills and sends one sample.
fn send<T: Debug + ZeroCopySend + Copy + 'static>(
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

/// The controller side over iceoryx2: subscribes to `<p>/measurement`,
/// publishes `<p>/command` as its single publisher.
///
/// `!Send`: construct it on the RT thread, before the loop.
pub struct IpcPlantIo {
    // Ports first: fields drop in order, and ports must go before the
    // services and the node that own their resources.
    measurements: Subscriber<RtService, Measurement, ()>,
    commands: Publisher<RtService, Command, ()>,
    measurement_service: Factory<RtService, Measurement>,
    _command_service: Factory<RtService, Command>,
    _node: Node<RtService>,
}

impl IpcPlantIo {
    /// Opens the controller side: cleans up dead nodes, opens or creates
    /// both services, subscribes to measurements and becomes the one
    /// command publisher. A second live controller on the same prefix gets
    /// [`IoError::AlreadyRunning`].
    pub fn open(opts: &super::IpcOptions) -> Result<Self, IoError> {
        let setup = Setup::<RtService>::new(opts, "flexlinkd")?;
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

    /// Whether a plant publisher is registered on `<p>/measurement`. One
    /// atomic load, no allocation. A plant that exits normally deregisters at
    /// once; one that was killed is counted until [`crate::protocol::service::cleanup_dead_nodes`]
    /// runs (from any process or thread). The in-band check is the
    /// supervisor's stale-measurement fault; this is for diagnostics.
    pub fn plant_connected(&self) -> bool {
        self.measurement_service
            .dynamic_config()
            .number_of_publishers()
            > 0
    }
}

impl PlantIo for IpcPlantIo {
    fn read(&mut self) -> Result<Option<Measurement>, IoError> {
        drain(&self.measurements, ServiceKind::Measurement)
    }

    fn write(&mut self, cmd: &Command) -> Result<(), IoError> {
        send(&self.commands, ServiceKind::Command, cmd)
    }
}

/// The plant side over iceoryx2: subscribes to `<p>/command`, publishes
/// `<p>/measurement` as its single publisher.
///
/// `!Send`: construct it on the thread that runs the plant loop.
pub struct IpcPlantEndpoint {
    commands: Subscriber<RtService, Command, ()>,
    measurements: Publisher<RtService, Measurement, ()>,
    command_service: Factory<RtService, Command>,
    _measurement_service: Factory<RtService, Measurement>,
    _node: Node<RtService>,
}

impl IpcPlantEndpoint {
    /// Opens the plant side: cleans up dead nodes, opens or creates both
    /// services, subscribes to commands and becomes the one measurement
    /// publisher. A second live plant on the same prefix gets
    /// [`IoError::AlreadyRunning`].
    pub fn open(opts: &super::IpcOptions) -> Result<Self, IoError> {
        let setup = Setup::<RtService>::new(opts, "flexlink-plant")?;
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

    /// Whether a controller publisher is registered on `<p>/command`; when
    /// it is, the controller's measurement subscriber exists too, so a
    /// lockstep plant can publish its first sample without losing it. One
    /// atomic load, no allocation; a killed controller is counted until
    /// [`crate::protocol::service::cleanup_dead_nodes`] runs.
    pub fn controller_connected(&self) -> bool {
        self.command_service.dynamic_config().number_of_publishers() > 0
    }
}

impl PlantEndpoint for IpcPlantEndpoint {
    fn read_command(&mut self) -> Result<Option<Command>, IoError> {
        drain(&self.commands, ServiceKind::Command)
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), IoError> {
        send(&self.measurements, ServiceKind::Measurement, m)
    }
}
