//! `plant_sim`: the simulated rigid–flexible link behind the flexlink
//! protocol, run by the `flexlink-plant` binary.
//!
//! The simulator stands in for the bench: the link with its Hertz contact
//! ([`dynamics`]), the piezo amplifiers, motor drive and sensors
//! ([`devices`]), the amplifiers' command watchdog ([`watchdog`]) and fault
//! injection for interlock tests ([`inject`]), assembled into one pure,
//! clock-free [`plant::Plant`]. `flexlink-plant` is one implementation of
//! the driver kit's hardware trait ([`hardware::SimHardware`]): the kit's
//! loop ([`pacing`], `flexlink-driver`) drives it in lockstep or in real
//! time over any [`pacing::Endpoint`], exactly as it drives a real
//! driver's hardware.
//!
//! It takes the wire contract from `flexlink-protocol`, the protocol's
//! duties from `flexlink-driver`, and only `config` and `model` (plus the
//! RT set-up and logging in the binary) from the `flexlink` library; the controller never links this crate, and
//! neither does this crate link the offline tools (`flexlink-tools`). It integrates more modes than the controller was designed with
//! (default 8 against 4), so that spillover into unmodelled modes shows.
#![deny(missing_docs)]

pub mod devices;
pub mod dynamics;
pub mod hardware;
pub mod inject;
pub mod pacing;
pub mod plant;
pub mod watchdog;

pub use dynamics::{Drive, Dynamics, LinkError, LinkOutput, LinkParams};
pub use hardware::SimHardware;
pub use pacing::{Endpoint, Pacing, RunEnd, RunSignals, RunSummary};
pub use plant::{Plant, PlantError, PlantOptions, Watch};
