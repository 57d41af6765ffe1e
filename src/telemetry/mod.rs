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
//! | topic          | schema (`ros2msg`)          | content                              |
//! |----------------|-----------------------------|--------------------------------------|
//! | `/measurement` | `flexlink/msg/Measurement`  | θ, θ̇, force, v_ps, seq, stamps, flags, watchdog trips |
//! | `/command`     | `flexlink/msg/Command`      | τ, v_pa, enable, mode, faults, seq   |
//! | `/truth`       | `flexlink/msg/PlantTruth`   | simulator ground truth               |
//! | `/timing`      | `flexlink/msg/Timing`       | wake latency, read/compute/write     |
//! | `/mode`        | `flexlink/msg/Mode`         | the mode, at the first cycle and on each change |
//!
//! Messages are CDR with a ROS 2 message definition per channel, which
//! Foxglove and PlotJuggler decode from the file alone (see [`schema`] for
//! the choice). MCAP chunks are zstd-compressed by the `mcap` crate (level
//! 3, on the writer thread, no worker threads) and carry no message indexes
//! (16 uncompressed bytes per message; readers scan a chunk without them).
//! Each message's `log_time` is the record's controller time `time_ns`, so
//! the five channels of one cycle line up in a plot. The file carries a
//! `flexlink` metadata record (config and gains TOML text, given at
//! creation) and, on a clean finish, a `flexlink-summary` record (cycles
//! written, records dropped).
//!
//! # A cut file, a full disk
//!
//! The writer builds each chunk in memory and writes it whole, about every
//! 1700 cycles (1 MiB uncompressed) and at least once a second, so a crash
//! or a kill loses at most that, and the file never holds a chunk header
//! without its data. flexlink's reader walks the file record by record and
//! reads every complete chunk of a cut file, reporting where it was cut
//! ([`RecordingWriter`], and `read_recording` in `flexlink-tools`). A write
//! error (`ENOSPC`) is logged by the writer thread when it happens, naming
//! the OS error; from then on the thread drains the ring and counts every
//! record as lost ([`Recorder::lost`]), so the RT loop never notices; the
//! daemon shows the count in its status and exit summary and exits 3.
//!
//! This is the writing side, which the daemon links. The reading side —
//! `read_recording`, which turns a file back into `Vec<CycleRecord>`, bit
//! for bit what was pushed, plus the metadata, and `export_csv`, a flat
//! table — is offline work and lives in `flexlink-tools`
//! (`flexlink_tools::telemetry`); it decodes with this module's [`schema`],
//! so the two sides share one definition of every message: one field table
//! per channel, from which the encoder, the decoder, the ROS 2 message
//! definition and the CSV columns all come (how to add a field: there).
//!
//! # Size and throughput
//!
//! A [`CycleRecord`] is 528 bytes in memory (the measurement with its v4
//! readback, which is not recorded), so a ring holding one second at 10 kHz
//! takes 5.3 MB. In the file, one cycle costs 644 bytes before
//! compression (four CDR messages and their MCAP record headers; `/mode`
//! only on change) and, measured on the default 3 s run (lockstep, 10 kHz),
//! 192 bytes after it with structural control and 125 without
//! (`crates/tools/tests/recording_disk.rs` holds it to ≤ 200): ≈ 1.9 MB/s
//! at 10 kHz, ≈ 7 GB per hour. The JSON encoding of format version 1 cost
//! 1.2 kB per cycle uncompressed, and still ≈ 265 bytes with zstd: full
//! 17-digit floats are close to incompressible as text, while the fixed
//! binary layout lets zstd match the repeated high bytes and the zero
//! channels of consecutive cycles. Encoding and compressing run on the
//! writer thread, never on the RT thread (their cost on one machine is in
//! README.md, *Performance*).

mod cdr;
pub mod record;
pub mod recorder;
pub mod schema;

use std::path::{Path, PathBuf};

pub use record::{CycleRecord, CycleTiming};
pub use recorder::{
    RecordSink, Recorder, RecorderOptions, RecordingInfo, RecordingSummary, RecordingWriter,
    SEGMENT_CHUNKS, segment_path,
};

/// Why recording or reading a recording failed. `Clone`, so that
/// [`Recorder::finish`] can return the same outcome every time it is called.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TelemetryError {
    /// A file operation failed (also an I/O error inside the MCAP layer,
    /// e.g. `ENOSPC` while a chunk is written: the OS error is named).
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done (`"create"`, `"read"`, `"write chunk"`…).
        op: &'static str,
        /// The OS error text, e.g. "No space left on device (os error 28)".
        error: String,
        /// The OS error number, when there is one (`libc::ENOSPC`…).
        errno: Option<i32>,
    },
    /// The MCAP layer failed for a reason other than I/O.
    Mcap {
        /// The file.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The `mcap` crate's error text.
        error: String,
    },
    /// A message did not decode as its channel's CDR layout.
    Decode {
        /// The topic.
        topic: &'static str,
        /// What was expected and what came.
        error: schema::DecodeError,
    },
    /// A channel uses a message encoding other than `cdr`.
    Encoding {
        /// The topic.
        topic: &'static str,
        /// The encoding found.
        found: String,
    },
    /// The recording is of another layout than the one this build reads
    /// ([`recorder::FORMAT_VERSION`]).
    FormatVersion {
        /// The file.
        path: PathBuf,
        /// Its `format_version`, if it has one.
        found: Option<String>,
        /// Its `flexlink_version`, if it has one.
        written_by: Option<String>,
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
            errno: e.raw_os_error(),
        }
    }

    /// A [`TelemetryError::Mcap`] for `op` on `path`, or a
    /// [`TelemetryError::Io`] when the MCAP layer failed on I/O: the mcap
    /// crate's own text for that ("I/O error from writing, or reading a
    /// compression stream") hides the cause, so the OS error is named.
    pub fn mcap(path: &Path, op: &'static str, e: &mcap::McapError) -> Self {
        match e {
            mcap::McapError::Io(io) => Self::io(path, op, io),
            other => Self::Mcap {
                path: path.to_path_buf(),
                op,
                error: other.to_string(),
            },
        }
    }

    /// The OS error number of an I/O failure, if any.
    pub fn errno(&self) -> Option<i32> {
        match self {
            Self::Io { errno, .. } => *errno,
            _ => None,
        }
    }
}

impl core::fmt::Display for TelemetryError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Io {
                path, op, error, ..
            } => {
                write!(f, "recording {}: {op} failed: {error}", path.display())
            }
            Self::Mcap { path, op, error } => {
                write!(f, "recording {}: MCAP {op} failed: {error}", path.display())
            }
            Self::Decode { topic, error } => {
                write!(f, "{topic} message: {error}")
            }
            Self::Encoding { topic, found } => write!(
                f,
                "{topic} channel has message encoding {found:?}: expected \"cdr\" \
                 (a recording of format version {})",
                recorder::FORMAT_VERSION
            ),
            Self::FormatVersion {
                path,
                found,
                written_by,
            } => {
                match found {
                    Some(v) => write!(f, "{}: recording format version {v}", path.display())?,
                    None => write!(
                        f,
                        "{}: the \"flexlink\" metadata has no format_version",
                        path.display()
                    )?,
                }
                if let Some(w) = written_by {
                    write!(f, " (written by flexlink {w})")?;
                }
                write!(
                    f,
                    ": expected format version {} (flexlink {} reads only its own layout; \
                     read the file with the flexlink that wrote it)",
                    recorder::FORMAT_VERSION,
                    env!("CARGO_PKG_VERSION")
                )
            }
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
        assert_eq!(CycleRecord::SIZE, 528);
    }
}
