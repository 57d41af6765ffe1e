//! CSV export of a recording, for spreadsheets, pandas and gnuplot.
//!
//! The columns come from the writer's message tables
//! (`flexlink::telemetry::schema`): a field with a CSV column there is a
//! column here, so a field added to a table is exported without a change
//! in this file.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::protocol::MAX_CHANNELS;

use super::TelemetryError;
use super::reader::{Recording, read_recording};
use super::schema::{self, Value};

/// The number of piezo channels a CSV export shows: the largest `channels`
/// of any measurement or command, at most [`MAX_CHANNELS`].
pub fn csv_channels(rec: &Recording) -> usize {
    rec.records
        .iter()
        .map(|r| r.measurement.channels.max(r.command.channels) as usize)
        .max()
        .unwrap_or(0)
        .min(MAX_CHANNELS)
}

/// The header row for `m` channels: `cycle`, `time_ns` and `t_s`, then
/// the CSV column of every field of the message tables that has one
/// ([`schema::MESSAGES`], in channel and wire order), an array's column
/// once per channel (`v_ps0_V`…). Column names carry their SI unit.
pub fn csv_header(m: usize) -> Vec<String> {
    let mut h: Vec<String> = ["cycle", "time_ns", "t_s"].map(String::from).into();
    for f in columns() {
        match f.csv {
            Some(c) if c.contains("{}") => {
                h.extend((0..m).map(|i| c.replace("{}", &i.to_string())))
            }
            Some(c) => h.push(c.to_string()),
            None => {}
        }
    }
    h
}

/// The fields with a CSV column, in column order.
fn columns() -> impl Iterator<Item = &'static schema::Field> {
    schema::MESSAGES
        .iter()
        .flat_map(|msg| msg.fields.iter())
        .filter(|f| f.csv.is_some())
}

/// Formats a float so that it parses back to the same value: plain
/// decimals for ordinary magnitudes, exponent form otherwise; `NaN`,
/// `inf`, `-inf` for non-finite values.
fn num(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || (1e-4..1e15).contains(&a) || !v.is_finite() {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Writes `rec` as CSV: the [`csv_header`] row, then one row per cycle.
/// `t_s` is seconds since the first record's `time_ns`; `v_ps`, `v_pa` and
/// `applied_v_pa` show the first [`csv_channels`] channels.
pub fn export_csv(rec: &Recording, mut out: impl Write) -> std::io::Result<()> {
    let m = csv_channels(rec);
    writeln!(out, "{}", csv_header(m).join(","))?;
    let t0 = rec.records.first().map_or(0, |r| r.time_ns);
    write_rows(rec, m, t0, &mut out)?;
    out.flush()
}

/// Why a segmented run could not be exported whole.
#[derive(Debug)]
pub enum RunExportError {
    /// A segment could not be read.
    Read {
        /// The segment's file.
        path: PathBuf,
        /// What the reader said.
        source: TelemetryError,
    },
    /// The chain does not go on as a run's does: a segment's number is not
    /// the next one, or its configuration is not the first file's.
    Chain {
        /// The segment's file.
        path: PathBuf,
        /// What was expected of it.
        expected: String,
        /// What it holds.
        got: String,
    },
    /// Writing the CSV failed.
    Write(std::io::Error),
}

impl std::fmt::Display for RunExportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Read { path, source } => write!(f, "{}: {source}", path.display()),
            Self::Chain {
                path,
                expected,
                got,
            } => write!(
                f,
                "{}: not the next segment of the run: expected {expected}, got {got}",
                path.display()
            ),
            Self::Write(e) => write!(f, "writing the CSV: {e}"),
        }
    }
}

impl std::error::Error for RunExportError {}

/// Writes a whole segmented run as one CSV: the first file's header, then
/// the rows of every segment in order, following each file's
/// `next_segment` (a file beside it). `t_s` counts from the first
/// segment's first record, and the channels are the first segment's.
///
/// Why not one [`Recording`] of the whole run: a run of an hour at 10 kHz
/// holds 36 million cycles. Here one segment at a time is in memory (as
/// flexlinkd writes them: `flexlink::telemetry::SEGMENT_CHUNKS` chunks).
/// `seen` is called with every segment read, before its rows are written,
/// so that the caller can print its loss note. Returns the number of
/// segments written.
pub fn export_csv_run(
    first: &Path,
    mut out: impl Write,
    mut seen: impl FnMut(&Path, &Recording),
) -> Result<u32, RunExportError> {
    let read = |path: &Path| {
        read_recording(path).map_err(|source| RunExportError::Read {
            path: path.to_path_buf(),
            source,
        })
    };
    let rec = read(first)?;
    seen(first, &rec);
    let m = csv_channels(&rec);
    let t0 = rec.records.first().map_or(0, |r| r.time_ns);
    let config = rec.config_toml.clone();
    writeln!(out, "{}", csv_header(m).join(",")).map_err(RunExportError::Write)?;
    write_rows(&rec, m, t0, &mut out).map_err(RunExportError::Write)?;
    let (mut segment, mut next) = (rec.segment, rec.next_segment.clone());
    let mut written = 1;
    drop(rec);
    while let Some(name) = next {
        let path = first.with_file_name(&name);
        let rec = read(&path)?;
        seen(&path, &rec);
        if rec.segment != segment + 1 {
            return Err(RunExportError::Chain {
                path,
                expected: format!("segment {}", segment + 1),
                got: format!("segment {}", rec.segment),
            });
        }
        if rec.config_toml != config {
            return Err(RunExportError::Chain {
                path,
                expected: "the configuration of the first file".into(),
                got: "another configuration".into(),
            });
        }
        write_rows(&rec, m, t0, &mut out).map_err(RunExportError::Write)?;
        (segment, next) = (rec.segment, rec.next_segment.clone());
        written += 1;
    }
    out.flush().map_err(RunExportError::Write)?;
    Ok(written)
}

/// The data rows of `rec`: `m` channels, `t_s` from `t0`.
fn write_rows(rec: &Recording, m: usize, t0: u64, out: &mut impl Write) -> std::io::Result<()> {
    let mut row: Vec<String> = Vec::with_capacity(64);
    for r in &rec.records {
        row.clear();
        row.push(r.cycle.to_string());
        row.push(r.time_ns.to_string());
        row.push(num(r.time_ns.wrapping_sub(t0) as i64 as f64 * 1e-9));
        for f in columns() {
            match f.value(r) {
                Value::U64(v) => row.push(v.to_string()),
                Value::U32(v) => row.push(v.to_string()),
                Value::F64(v) => row.push(num(v)),
                Value::F64s(v) => row.extend(v[..m].iter().map(|&x| num(x))),
                Value::Bool(v) => row.push(u8::from(v).to_string()),
                Value::Str(v) => row.push(v.to_string()),
            }
        }
        writeln!(out, "{}", row.join(","))?;
    }
    Ok(())
}
