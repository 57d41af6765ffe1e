//! The two ends of the per-cycle link, as traits: [`PlantIo`] is what the
//! controller's loop sees, [`Endpoint`] what a plant, a simulator or a
//! hardware driver sees.
//!
//! One control cycle is *read → laws → write*, as in ros2_control's
//! hardware interface: [`PlantIo::read`] hands the controller the newest
//! [`Measurement`] that arrived since the previous cycle, the laws compute,
//! and [`PlantIo::write`] hands the [`Command`] back; [`Endpoint`] is the
//! mirror. Both live here, in the contract's crate, because every side
//! links it: the controller's backends, the driver kit's loop (which runs
//! over any [`Endpoint`]) and the conformance suite (`flexlink-conformance`,
//! which every pair of backends passes) all name the same two traits. The
//! iceoryx2 implementations are the ready-made ports ([`ControllerPorts`],
//! [`DriverPorts`]).
//!
//! Both hot paths (`read`/`write`, `read_command`/`publish`) must be
//! allocation-free, lock-free and never block once constructed: they run
//! on an RT thread every period. Each implementation names its own error
//! (iceoryx2's [`IoError`], which carries only `Copy` data so that even a
//! failing cycle does not allocate; `Infallible` for an in-memory link);
//! the controller's loop never looks inside one, it counts it, and the
//! driver kit prints it.

use core::fmt;

use crate::ports::{ControllerPorts, DriverPorts};
use crate::service::IoError;
use crate::{Command, Measurement};

/// The controller side of one control cycle (ros2_control's read/write).
///
/// Implementations must be allocation-free, lock-free and non-blocking in
/// both methods once constructed.
pub trait PlantIo {
    /// What can go wrong in this backend.
    type Error: fmt::Debug;

    /// The newest measurement that arrived since the previous call, or
    /// `None` if nothing new came. Older samples that arrived in between are
    /// drained and discarded (newest wins); their loss shows as a gap in
    /// [`Measurement::seq`].
    fn read(&mut self) -> Result<Option<Measurement>, Self::Error>;

    /// Hands `cmd` to the plant. It is delivered as is; the plant applies
    /// the newest command it has.
    fn write(&mut self, cmd: &Command) -> Result<(), Self::Error>;
}

/// The plant (or driver) side: the mirror of [`PlantIo`]. Receive the
/// newest command, publish one measurement.
///
/// Same real-time rules as [`PlantIo`]: allocation-free, lock-free,
/// non-blocking.
pub trait Endpoint {
    /// What can go wrong in this backend.
    type Error: fmt::Debug + fmt::Display;

    /// The newest command that arrived since the previous call, or `None`
    /// if nothing new came (older ones are drained; newest wins).
    fn read_command(&mut self) -> Result<Option<Command>, Self::Error>;

    /// Publishes one measurement to the controller.
    fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error>;

    /// Whether a controller is attached (a lockstep driver waits for one
    /// before its first sample so that it is not lost). Default: always.
    fn peer_connected(&self) -> bool {
        true
    }
}

impl<T: PlantIo + ?Sized> PlantIo for Box<T> {
    type Error = T::Error;

    fn read(&mut self) -> Result<Option<Measurement>, T::Error> {
        (**self).read()
    }

    fn write(&mut self, cmd: &Command) -> Result<(), T::Error> {
        (**self).write(cmd)
    }
}

impl<T: Endpoint + ?Sized> Endpoint for Box<T> {
    type Error = T::Error;

    fn read_command(&mut self) -> Result<Option<Command>, T::Error> {
        (**self).read_command()
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), T::Error> {
        (**self).publish(m)
    }

    fn peer_connected(&self) -> bool {
        (**self).peer_connected()
    }
}

/// The controller's ports over iceoryx2: subscribes to `<p>/measurement`,
/// publishes `<p>/command`; every hot path is one
/// `loan_uninit → write_payload → send` and a short `receive` drain.
impl PlantIo for ControllerPorts {
    type Error = IoError;

    fn read(&mut self) -> Result<Option<Measurement>, IoError> {
        self.read_measurement()
    }

    fn write(&mut self, cmd: &Command) -> Result<(), IoError> {
        self.send_command(cmd)
    }
}

/// A driver's ports over iceoryx2: subscribes to `<p>/command`, publishes
/// `<p>/measurement`; the peer is the controller's measurement subscriber.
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
