//! flexlink-driver: the driver kit. A driver author implements
//! [`Hardware`] — read the sensors, apply the outputs, go to the safe state
//! — and the kit keeps every other duty of `docs/protocol.md`:
//!
//! - **pacing** ([`Pacing`]): in real time, one measurement per control
//!   period against absolute `CLOCK_MONOTONIC` deadlines, newest command
//!   applied and held (zero-order hold), late wake-ups caught up and
//!   counted; in lockstep, exactly one period per command, the first sample
//!   only once a controller is connected;
//! - **the watchdog** ([`Watchdog`]): no new command for the timeout
//!   (always below [`MAX_WATCHDOG_TIMEOUT_NS`], 10 ms) → [`Hardware::safe_state`]
//!   at once, even between two periods, `WATCHDOG_TRIPPED` on every sample
//!   while tripped and a trip count ([`Measurement::watchdog_trips`]) that
//!   only grows; cleared by the next command;
//! - **the single-instance check and the clean-up of dead nodes**
//!   ([`Driver::open`], through the protocol crate's
//!   [`flexlink_protocol::ports::DriverPorts`]);
//! - **sequence numbers and stamps**: `seq` 1, 2, 3… one per sample,
//!   `stamp_ns` strictly increasing (plant time in lockstep,
//!   `CLOCK_MONOTONIC` of the period in real time), `command_seq` the last
//!   command applied;
//! - **the status flags**: `ACTUATORS_ENABLED`, `WATCHDOG_TRIPPED` and
//!   `LOCKSTEP` from what the kit did; `SIMULATED`, `TRUTH_VALID`,
//!   `FINISHED` and `READBACK_VALID` from the hardware; every other bit 0;
//!   piezo entries beyond `channels`, the ground truth without
//!   `TRUTH_VALID` and the output readback without `READBACK_VALID`
//!   zeroed;
//! - **`enable = 0` and shutdown**: any command with `enable != 1` is the
//!   safe state; SIGINT/SIGTERM ([`RunSignals::install`]) → safe state, one
//!   last sample, return;
//! - **the real-time set-up** of the loop thread ([`DriverConfig::with_rt`],
//!   [`RtSetup`]): `SCHED_FIFO` at a priority, CPU affinity, `mlockall` and
//!   prefaulting, with one warning per step the machine refuses. It is the
//!   protocol crate's [`flexlink_protocol::rt`], the same code `flexlinkd`
//!   runs.
//!
//! A driver crate needs only this crate as a dependency: it re-exports the
//! wire types ([`Command`], [`Measurement`], …), the whole protocol crate
//! ([`protocol`]), `tracing` (for the driver's own log lines) and a logging
//! set-up ([`logging::init`]). `examples/driver-template/` in the repository
//! is a standalone crate to start from.
//!
//! ```no_run
//! use flexlink_driver::{Command, Driver, DriverConfig, Hardware, Measurement, Pacing, Tick};
//!
//! struct Bench; // your amplifiers, drive and force sensor
//!
//! impl Hardware for Bench {
//!     type Error = std::io::Error;
//!     fn channels(&self) -> u32 { 4 }
//!     fn apply(&mut self, cmd: &Command) -> Result<(), Self::Error> {
//!         // write cmd.torque [N·m] and cmd.v_pa[..4] [V] to the hardware
//!         Ok(())
//!     }
//!     fn safe_state(&mut self) -> Result<(), Self::Error> {
//!         // zero torque, zero volts, disable the amplifiers
//!         Ok(())
//!     }
//!     fn read(&mut self, _tick: &Tick, m: &mut Measurement) -> Result<(), Self::Error> {
//!         // m.theta = …; m.theta_dot = …; m.force = …; m.v_ps[..4] = …
//!         Ok(())
//!     }
//! }
//!
//! flexlink_driver::logging::init("info");
//! let config = DriverConfig::new("flexlink", Pacing::Realtime, 10_000.0, 0.005)?
//!     .with_rt(flexlink_driver::RtSetup { priority: 79, lock_memory: true, ..Default::default() });
//! let summary = Driver::open(config, "my-driver")?.run(&mut Bench)?;
//! eprintln!("{summary:?}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! `examples/fake_hardware.rs` is a whole driver in under 200 lines, and
//! the simulator `flexlink-plant` is one more implementation of
//! [`Hardware`]; `flexlink check-driver --prefix P` checks any running
//! driver, in whatever language, against the protocol.
//!
//! The per-period path ([`run`], [`Hardware`] calls excepted) neither
//! allocates, locks nor logs (tested with a counting allocator in
//! `tests/no_alloc.rs`); the hardware's own calls must keep to that too.
//!
//! Dependencies: `flexlink-protocol` (iceoryx2), `ctrlc`, `libc`,
//! `tracing`, `tracing-subscriber`. Nothing else of flexlink.

#![deny(missing_docs)]

mod driver;
mod hardware;
pub mod logging;
mod run;
mod watchdog;

pub use driver::{Driver, DriverConfig, DriverError};
/// The whole wire contract (`flexlink-protocol`), for what the kit does
/// not re-export by name.
pub use flexlink_protocol as protocol;
/// The contract's clock: `CLOCK_MONOTONIC` now [ns] and an absolute sleep
/// to a deadline [ns] (the protocol crate's, the one `flexlinkd` uses).
pub use flexlink_protocol::clock::{now_ns, sleep_until};
pub use flexlink_protocol::rt::setup::{RtReport, RtSetup, RtSetupError, RtStep, StepOutcome};
pub use flexlink_protocol::service::IoError;
pub use flexlink_protocol::{
    Command, DEFAULT_WATCHDOG_TIMEOUT_NS, Endpoint, MAX_CHANNELS, MAX_WATCHDOG_TIMEOUT_NS,
    Measurement, PROTOCOL_VERSION, Pacing, PlantTruth, plant_status,
};
pub use hardware::{Hardware, Tick};
pub use run::{
    EndpointCall, HardwareCall, MAX_CATCH_UP, RunEnd, RunError, RunSignals, RunSummary, Timing,
    TimingError, run,
};
/// `tracing`, for the driver's own log lines (`tracing::info!`, …).
pub use tracing;
pub use watchdog::Watchdog;
