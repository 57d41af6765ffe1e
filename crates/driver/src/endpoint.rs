//! The driver's side of the wire, as the kit's loop sees it.

use core::fmt;

use flexlink_protocol::ports::DriverPorts;
use flexlink_protocol::service::IoError;
use flexlink_protocol::{Command, Measurement};

/// Receive the newest command, publish one measurement. The iceoryx2
/// implementation is [`DriverPorts`]; tests use an in-memory one.
/// Implementations must not allocate or block in either call.
pub trait Endpoint {
    /// The transport's error.
    type Error: fmt::Display;
    /// The newest command since the last call, if any.
    fn read_command(&mut self) -> Result<Option<Command>, Self::Error>;
    /// Publishes one measurement.
    fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error>;
    /// Whether a controller is attached (lockstep waits for one before the
    /// first sample so that it is not lost). Default: always.
    fn peer_connected(&self) -> bool {
        true
    }
}

impl Endpoint for DriverPorts {
    type Error = IoError;

    fn read_command(&mut self) -> Result<Option<Command>, IoError> {
        DriverPorts::read_command(self)
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), IoError> {
        DriverPorts::publish(self, m)
    }

    fn peer_connected(&self) -> bool {
        self.controller_connected()
    }
}
