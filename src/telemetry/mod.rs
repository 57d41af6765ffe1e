//! The cycle recorder: every control cycle, as it happened, in an MCAP file.
//!
//! The RT loop fills one fixed-size [`CycleRecord`] per cycle (measurement
//! with the plant's ground truth, command, mode, phase timings) and pushes
//! it into a [`RecordSink`]. The sink is the producer end of a lock-free,
//! wait-free SPSC ring ([`rtrb`], allocated once by [`Recorder::start`]);
//! `push` copies the record in and never blocks or allocates. When the ring
//! is full the record is dropped and counted — the loop's timing matters
//! more than a complete log. A writer thread drains the ring into an MCAP
//! file, one channel per concern:
//!
//! | topic          | schema                 | content                              |
//! |----------------|------------------------|--------------------------------------|
//! | `/measurement` | `flexlink.Measurement` | θ, θ̇, force, v_ps, seq, stamps, flags |
//! | `/command`     | `flexlink.Command`     | τ, v_pa, enable, mode, faults, seq   |
//! | `/truth`       | `flexlink.PlantTruth`  | simulator ground truth               |
//! | `/timing`      | `flexlink.Timing`      | wake latency, read/compute/write     |
//! | `/mode`        | `flexlink.Mode`        | the mode, at the first cycle and on each change |
//!
//! Messages are JSON with a JSON Schema per channel, which Foxglove and
//! PlotJuggler open directly (see [`schema`] for the choice and for how
//! NaN and infinities are kept exact). MCAP chunks are uncompressed (the
//! `mcap` crate is built without its compression features). Each message's
//! `log_time` is the record's controller time `time_ns`, so the five
//! channels of one cycle line up in a plot. The file carries a `flexlink`
//! metadata record (config and gains TOML text, given at creation) and, on
//! a clean finish, a `flexlink-summary` record (cycles written, records
//! dropped). The writer also flushes a chunk every second, so a crash loses
//! at most a second and `mcap recover` restores the rest.
//!
//! This is the writing side, which the daemon links. The reading side —
//! `read_recording`, which turns a file back into `Vec<CycleRecord>`, bit
//! for bit what was pushed, plus the metadata, and `export_csv`, a flat
//! table — is offline work and lives in `flexlink-tools`
//! (`flexlink_tools::telemetry`); it decodes with this module's [`schema`],
//! so the two sides share one definition of every message.
//!
//! # Size and throughput
//!
//! A [`CycleRecord`] is 432 bytes in memory, so a ring holding one second
//! at 10 kHz takes 4.3 MB. In the file, one cycle with 4 channels costs
//! about 1.1 kB (four JSON messages plus MCAP framing and message indexes;
//! `/mode` only on change): ≈ 11 MB/s at 10 kHz, ≈ 33 MB for the 3 s
//! reference run. Measured once on this 2-core VM (not a test): the writer
//! needs ≈ 3 µs per cycle in a release build, so it keeps up with 10 kHz
//! with a wide margin; a debug build needs ≈ 50 µs and falls behind at
//! 10 kHz, which the drop count then shows. Reading back costs ≈ 6 µs per
//! cycle (release).

pub mod record;
pub mod recorder;
pub mod schema;

use std::path::{Path, PathBuf};

pub use record::{CycleRecord, CycleTiming};
pub use recorder::{
    RecordSink, Recorder, RecorderOptions, RecordingInfo, RecordingSummary, RecordingWriter,
};

/// Why recording or reading a recording failed. `Clone`, so that
/// [`Recorder::finish`] can return the same outcome every time it is called.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TelemetryError {
    /// A file operation failed.
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done (`"create"`, `"read"`, `"sync"`…).
        op: &'static str,
        /// The OS error text.
        error: String,
    },
    /// The MCAP layer failed (includes I/O errors while writing).
    Mcap {
        /// The file.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The `mcap` crate's error text.
        error: String,
    },
    /// A message could not be encoded or decoded as JSON.
    Json {
        /// The topic.
        topic: &'static str,
        /// The cycle, when known.
        cycle: Option<u64>,
        /// serde_json's error text.
        error: String,
    },
    /// A channel uses a message encoding other than `json`.
    Encoding {
        /// The topic.
        topic: &'static str,
        /// The encoding found.
        found: String,
    },
    /// The file has no `flexlink` metadata record.
    NotARecording {
        /// The file.
        path: PathBuf,
    },
    /// A cycle lacks its message on a topic.
    MissingMessage {
        /// The cycle.
        cycle: u64,
        /// The topic.
        topic: &'static str,
    },
    /// A cycle has two messages on one topic.
    DuplicateMessage {
        /// The cycle.
        cycle: u64,
        /// The topic.
        topic: &'static str,
    },
    /// A summary metadata value is missing or not a number.
    MetadataKey {
        /// The key.
        key: &'static str,
        /// The text found, if any.
        found: Option<String>,
    },
    /// A record's cycle number did not increase.
    CycleOrder {
        /// The record's cycle.
        cycle: u64,
        /// The previous record's cycle.
        last: u64,
    },
    /// The ring capacity was 0.
    ZeroCapacity,
    /// The writer has already finished (or failed before).
    Finished {
        /// The file.
        path: PathBuf,
    },
    /// The writer thread panicked; the file may lack its summary.
    WriterPanicked {
        /// The file.
        path: PathBuf,
    },
}

impl TelemetryError {
    /// A [`TelemetryError::Io`] for `op` on `path`.
    pub fn io(path: &Path, op: &'static str, e: &std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            op,
            error: e.to_string(),
        }
    }

    /// A [`TelemetryError::Mcap`] for `op` on `path`.
    pub fn mcap(path: &Path, op: &'static str, e: &mcap::McapError) -> Self {
        Self::Mcap {
            path: path.to_path_buf(),
            op,
            error: e.to_string(),
        }
    }
}

impl core::fmt::Display for TelemetryError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Io { path, op, error } => {
                write!(f, "recording {}: {op} failed: {error}", path.display())
            }
            Self::Mcap { path, op, error } => {
                write!(f, "recording {}: MCAP {op} failed: {error}", path.display())
            }
            Self::Json {
                topic,
                cycle: Some(c),
                error,
            } => write!(f, "{topic} message of cycle {c}: invalid JSON: {error}"),
            Self::Json {
                topic,
                cycle: None,
                error,
            } => write!(
                f,
                "{topic} message: expected a flexlink JSON message: {error}"
            ),
            Self::Encoding { topic, found } => write!(
                f,
                "{topic} channel has message encoding {found:?}: expected \"json\""
            ),
            Self::NotARecording { path } => write!(
                f,
                "{}: no \"flexlink\" metadata record: expected a flexlink recording",
                path.display()
            ),
            Self::MissingMessage { cycle, topic } => write!(
                f,
                "cycle {cycle} has no {topic} message: expected one per cycle"
            ),
            Self::DuplicateMessage { cycle, topic } => write!(
                f,
                "cycle {cycle} has two {topic} messages: expected at most one"
            ),
            Self::MetadataKey { key, found: None } => write!(
                f,
                "flexlink-summary metadata lacks {key:?}: expected a count"
            ),
            Self::MetadataKey {
                key,
                found: Some(t),
            } => write!(
                f,
                "flexlink-summary metadata {key} = {t:?}: expected an unsigned integer"
            ),
            Self::CycleOrder { cycle, last } => write!(
                f,
                "record cycle {cycle} after cycle {last}: expected strictly increasing cycle numbers"
            ),
            Self::ZeroCapacity => write!(f, "recorder capacity is 0: expected at least 1 record"),
            Self::Finished { path } => write!(
                f,
                "recording {}: already finished (or failed): expected an open recording",
                path.display()
            ),
            Self::WriterPanicked { path } => write!(
                f,
                "recording {}: the writer thread panicked; the file may be incomplete",
                path.display()
            ),
        }
    }
}

impl std::error::Error for TelemetryError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_size_is_as_documented() {
        assert_eq!(CycleRecord::SIZE, 432);
    }
}
