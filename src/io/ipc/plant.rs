//! The per-cycle link over iceoryx2: [`IpcPlantIo`] in the controller,
//! [`IpcPlantEndpoint`] in the plant or driver process.
//!
//! Both are the protocol crate's ready-made ports
//! ([`crate::protocol::ports`], which a Rust driver uses without this
//! crate), seen through this crate's traits: every hot path is one
//! `loan_uninit → write_payload → send` and a short `receive` drain, with no
//! allocation, no lock and no syscall once the ports are connected.

use crate::io::{IoError, PlantEndpoint, PlantIo};
use crate::protocol::ports::{ControllerPorts, DriverPorts};
use crate::protocol::{Command, Measurement};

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

impl PlantIo for ControllerPorts {
    type Error = IoError;

    fn read(&mut self) -> Result<Option<Measurement>, IoError> {
        self.read_measurement()
    }

    fn write(&mut self, cmd: &Command) -> Result<(), IoError> {
        self.send_command(cmd)
    }
}

impl PlantEndpoint for DriverPorts {
    type Error = IoError;

    fn read_command(&mut self) -> Result<Option<Command>, IoError> {
        DriverPorts::read_command(self)
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), IoError> {
        DriverPorts::publish(self, m)
    }
}
