//! flexlink: hard-real-time impact control of a flexible-link manipulator.
//!
//! The library holds everything both processes share, and everything the
//! controller needs; the plant's dynamics live in `plant-sim`, which links
//! only [`protocol`], [`config`] and [`model`] from here.
#![deny(missing_docs)]

pub mod analysis;
pub mod config;
pub mod controller;
pub mod design;
pub mod io;
pub mod law;
pub mod logging;
pub mod metrics;
pub mod model;
pub mod protocol;
pub mod report;
pub mod rt;
pub mod runtime;
pub mod supervisor;
pub mod telemetry;
