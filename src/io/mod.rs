//! The controller's view of the plant, and the plant's view of the controller.
//!
//! One control cycle is *read → laws → write*, as in ros2_control's hardware
//! interface: [`PlantIo::read`] hands the RT loop the newest [`Measurement`]
//! that arrived since the previous cycle, the laws compute, and
//! [`PlantIo::write`] hands the [`Command`] back. The mirror trait
//! [`PlantEndpoint`] is what a plant, a simulator or a hardware driver sees.
//!
//! Why two small traits and several backends: the RT loop must not care
//! whether the plant is a simulator in another process ([`ipc`], iceoryx2
//! shared memory), a simulator on another thread of the same test
//! ([`inprocess`]), or a future amplifier driver linked into the daemon. All
//! backends pass one conformance suite ([`conformance`]), so the loop's tests
//! on one backend hold for the others.
//!
//! Both hot paths (`read`/`write`, `read_command`/`publish`) are
//! allocation-free, lock-free and never block after construction; the
//! `io_no_alloc` test binary checks this with a counting allocator. Each
//! backend names its own error type (an associated type, as plant-sim's
//! endpoint trait and the driver kit's do): iceoryx2's [`IoError`] for
//! [`ipc`], which carries only `Copy` data on the hot paths so that even a
//! failing cycle does not allocate, and `Infallible` for [`inprocess`]. The
//! loop never looks inside an error; it counts it.
//!
//! [`IoError`], [`ServiceKind`] and [`PortKind`] belong to the protocol
//! crate's service helpers (`flexlink_protocol::service`), which open the
//! iceoryx2 services for every backend and every driver; they are
//! re-exported here.

#[doc(hidden)]
pub mod conformance;
pub mod inprocess;
pub mod ipc;

pub use crate::protocol::service::{IoError, PortKind, ServiceKind};
use crate::protocol::{Command, Measurement};

/// The controller side of one control cycle (ros2_control's read/write).
///
/// Implementations must be allocation-free, lock-free and non-blocking in
/// both methods once constructed: they run on the RT thread every period.
pub trait PlantIo {
    /// What can go wrong in this backend. Building one must not allocate
    /// on the hot paths.
    type Error: core::fmt::Debug;

    /// The newest measurement that arrived since the previous call, or
    /// `None` if nothing new came. Older samples that arrived in between are
    /// drained and discarded (newest wins); their loss shows as a gap in
    /// [`Measurement::seq`].
    fn read(&mut self) -> Result<Option<Measurement>, Self::Error>;

    /// Hands `cmd` to the plant. It is delivered as is; the plant applies
    /// the newest command it has.
    fn write(&mut self, cmd: &Command) -> Result<(), Self::Error>;
}

/// The plant (or driver) side: the mirror of [`PlantIo`].
///
/// Same real-time rules as [`PlantIo`]: allocation-free, lock-free,
/// non-blocking.
pub trait PlantEndpoint {
    /// What can go wrong in this backend.
    type Error: core::fmt::Debug;

    /// The newest command that arrived since the previous call, or `None`
    /// if nothing new came (older ones are drained; newest wins).
    fn read_command(&mut self) -> Result<Option<Command>, Self::Error>;

    /// Publishes one measurement to the controller.
    fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error>;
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

impl<T: PlantEndpoint + ?Sized> PlantEndpoint for Box<T> {
    type Error = T::Error;

    fn read_command(&mut self) -> Result<Option<Command>, T::Error> {
        (**self).read_command()
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), T::Error> {
        (**self).publish(m)
    }
}
