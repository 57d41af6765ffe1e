//! Recordings, read back: the offline side of [`flexlink::telemetry`].
//!
//! The daemon writes MCAP with [`flexlink::telemetry::Recorder`]; this
//! module reads it. [`read_recording`] turns a file back into
//! `Vec<CycleRecord>` — bit for bit what was pushed — plus the metadata;
//! reports and metrics work from that. [`export_csv`] writes a flat table.
//! Both decode with the writer's own [`schema`], so the two sides share one
//! definition of every message. Everything of the writing side is
//! re-exported here, so `flexlink_tools::telemetry` is the whole telemetry
//! API in one place.

pub mod csv;
pub mod reader;

pub use csv::{RunExportError, csv_channels, csv_header, export_csv, export_csv_run};
pub use flexlink::telemetry::*;
pub use reader::{Recording, read_recording};

#[cfg(test)]
mod tests;
