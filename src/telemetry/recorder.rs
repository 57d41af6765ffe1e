//! The recorder: an RT-side sink, a lock-free ring and an MCAP writer
//! thread.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::TelemetryError;
use super::record::CycleRecord;
use super::schema::{self, ModeOut, TOPICS};

/// Name of the metadata record written at creation.
pub const METADATA_NAME: &str = "flexlink";
/// Name of the metadata record written by a clean finish.
pub const SUMMARY_METADATA_NAME: &str = "flexlink-summary";
/// Version of the recording layout (channels, fields, metadata keys).
pub const FORMAT_VERSION: &str = "1";

/// What a recording says about itself, stored in its `flexlink` metadata
/// record at creation.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecordingInfo {
    /// The full configuration TOML text the run used.
    pub config_toml: String,
    /// The gains TOML text the run used.
    pub gains_toml: String,
    /// Any further key/value pairs (e.g. `"mode" = "lockstep"`). The keys
    /// `config_toml`, `gains_toml`, `format_version` and `flexlink_version`
    /// are reserved and overwritten.
    pub extra: BTreeMap<String, String>,
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingSummary {
    /// The file.
    pub path: PathBuf,
    /// Records written.
    pub cycles_written: u64,
    /// Records the sink dropped because the ring was full.
    pub dropped: u64,
    /// Cycle number of the first record written.
    pub first_cycle: Option<u64>,
    /// Cycle number of the last record written.
    pub last_cycle: Option<u64>,
}

type McapWriter = mcap::Writer<BufWriter<File>>;

/// A synchronous MCAP writer for [`CycleRecord`]s, for non-RT use: the
/// [`Recorder`] thread runs one, and offline tools (a lockstep simulation
/// recording in-process) may use it directly.
pub struct RecordingWriter {
    path: PathBuf,
    writer: Option<McapWriter>,
    channels: [u16; 5],
    buf: Vec<u8>,
    last_mode: Option<u32>,
    written: u64,
    first_cycle: Option<u64>,
    last_cycle: Option<u64>,
    summary: Option<RecordingSummary>,
}

impl core::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .field("written", &self.written)
            .finish_non_exhaustive()
    }
}

impl RecordingWriter {
    /// Creates (truncates) the file and writes the header, the five
    /// schemas and channels, and the `flexlink` metadata record.
    pub fn create(path: impl AsRef<Path>, info: &RecordingInfo) -> Result<Self, TelemetryError> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|e| TelemetryError::io(&path, "create", &e))?;
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(format!("flexlink {}", env!("CARGO_PKG_VERSION")));
        let mcap_err = |op, e: mcap::McapError| TelemetryError::mcap(&path, op, &e);
        let mut writer = opts
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(|e| mcap_err("write header", e))?;
        let mut channels = [0u16; 5];
        for (i, (topic, (name, schema))) in TOPICS.iter().zip(schema::schemas()).enumerate() {
            let data = serde_json::to_vec(&schema).map_err(|e| TelemetryError::Json {
                topic,
                cycle: None,
                error: e.to_string(),
            })?;
            let schema_id = writer
                .add_schema(name, "jsonschema", &data)
                .map_err(|e| mcap_err("add schema", e))?;
            channels[i] = writer
                .add_channel(schema_id, topic, "json", &BTreeMap::new())
                .map_err(|e| mcap_err("add channel", e))?;
        }
        let mut meta = info.extra.clone();
        meta.insert("config_toml".into(), info.config_toml.clone());
        meta.insert("gains_toml".into(), info.gains_toml.clone());
        meta.insert("format_version".into(), FORMAT_VERSION.into());
        meta.insert(
            "flexlink_version".into(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.into(),
                metadata: meta,
            })
            .map_err(|e| mcap_err("write metadata", e))?;
        Ok(Self {
            path,
            writer: Some(writer),
            channels,
            buf: Vec::with_capacity(2048),
            last_mode: None,
            written: 0,
            first_cycle: None,
            last_cycle: None,
            summary: None,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    fn writer(&mut self) -> Result<&mut McapWriter, TelemetryError> {
        match self.writer.as_mut() {
            Some(w) => Ok(w),
            None => Err(TelemetryError::Finished {
                path: self.path.clone(),
            }),
        }
    }

    fn put<T: serde::Serialize>(
        &mut self,
        idx: usize,
        cycle: u64,
        log_time: u64,
        publish_time: u64,
        msg: &T,
    ) -> Result<(), TelemetryError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).map_err(|e| TelemetryError::Json {
            topic: TOPICS[idx],
            cycle: Some(cycle),
            error: e.to_string(),
        })?;
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[idx],
            // MCAP sequences are u32: the cycle number, wrapping.
            sequence: cycle as u32,
            log_time,
            publish_time,
        };
        let path = self.path.clone();
        let buf = core::mem::take(&mut self.buf);
        let r = self.writer()?.write_to_known_channel(&header, &buf);
        self.buf = buf;
        r.map_err(|e| TelemetryError::mcap(&path, "write message", &e))
    }

    /// Writes one record: a message on `/measurement`, `/command`, `/truth`
    /// and `/timing`, and on `/mode` if the mode changed (or this is the
    /// first record). Every message's `log_time` is the record's `time_ns`;
    /// `publish_time` is the stamp of the message's source.
    pub fn write(&mut self, r: &CycleRecord) -> Result<(), TelemetryError> {
        if let Some(last) = self.last_cycle
            && r.cycle <= last
        {
            return Err(TelemetryError::CycleOrder {
                cycle: r.cycle,
                last,
            });
        }
        let t = r.time_ns;
        self.put(
            0,
            r.cycle,
            t,
            r.measurement.stamp_ns,
            &schema::measurement_msg(r),
        )?;
        self.put(1, r.cycle, t, r.command.stamp_ns, &schema::command_msg(r))?;
        self.put(2, r.cycle, t, r.measurement.stamp_ns, &schema::truth_msg(r))?;
        self.put(3, r.cycle, t, t, &schema::timing_msg(r))?;
        if self.last_mode != Some(r.mode) {
            self.put(
                4,
                r.cycle,
                t,
                t,
                &ModeOut {
                    cycle: r.cycle,
                    mode: r.mode,
                    name: schema::mode_name(r.mode),
                },
            )?;
            self.last_mode = Some(r.mode);
        }
        self.written += 1;
        self.first_cycle.get_or_insert(r.cycle);
        self.last_cycle = Some(r.cycle);
        Ok(())
    }

    /// Ends the current chunk and flushes it to the file, so that a crash
    /// after this loses nothing written so far (the file then lacks only
    /// its summary section, which `mcap recover` rebuilds).
    pub fn flush(&mut self) -> Result<(), TelemetryError> {
        let path = self.path.clone();
        self.writer()?
            .flush()
            .map_err(|e| TelemetryError::mcap(&path, "flush", &e))
    }

    /// Writes the `flexlink-summary` metadata (`cycles_written`, `dropped`,
    /// `first_cycle`, `last_cycle`), the MCAP summary section and footer,
    /// and syncs the file. Idempotent: later calls return the same summary.
    pub fn finish(&mut self, dropped: u64) -> Result<RecordingSummary, TelemetryError> {
        if let Some(s) = &self.summary {
            return Ok(s.clone());
        }
        let path = self.path.clone();
        let mut meta = BTreeMap::new();
        meta.insert("cycles_written".to_string(), self.written.to_string());
        meta.insert("dropped".to_string(), dropped.to_string());
        let opt = |c: Option<u64>| c.map_or_else(String::new, |c| c.to_string());
        meta.insert("first_cycle".to_string(), opt(self.first_cycle));
        meta.insert("last_cycle".to_string(), opt(self.last_cycle));
        let mut writer = match self.writer.take() {
            Some(w) => w,
            None => return Err(TelemetryError::Finished { path }),
        };
        let mcap_err = |op, e: mcap::McapError| TelemetryError::mcap(&path, op, &e);
        writer
            .write_metadata(&mcap::records::Metadata {
                name: SUMMARY_METADATA_NAME.into(),
                metadata: meta,
            })
            .map_err(|e| mcap_err("write summary metadata", e))?;
        writer.finish().map_err(|e| mcap_err("finish", e))?;
        let mut file = writer.into_inner();
        file.flush()
            .map_err(|e| TelemetryError::io(&path, "flush", &e))?;
        file.get_ref()
            .sync_all()
            .map_err(|e| TelemetryError::io(&path, "sync", &e))?;
        let s = RecordingSummary {
            path,
            cycles_written: self.written,
            dropped,
            first_cycle: self.first_cycle,
            last_cycle: self.last_cycle,
        };
        self.summary = Some(s.clone());
        Ok(s)
    }
}

/// Tuning of a [`Recorder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderOptions {
    /// Records the ring holds [-]; at least 1. A second of cycles
    /// (`rate_hz` records) rides out any stall of the disk that matters.
    pub capacity: usize,
    /// How long the writer sleeps when the ring is empty.
    pub poll_interval: Duration,
    /// How often the writer ends a chunk and flushes it to the file.
    pub flush_interval: Duration,
}

impl RecorderOptions {
    /// Defaults (5 ms poll, 1 s flush) for a ring of `capacity` records.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            capacity,
            poll_interval: Duration::from_millis(5),
            flush_interval: Duration::from_secs(1),
        }
    }
}

#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    pushed: AtomicU64,
    dropped: AtomicU64,
    written: AtomicU64,
}

/// The RT side of a [`Recorder`]: `push` never blocks and never allocates.
#[derive(Debug)]
pub struct RecordSink {
    producer: rtrb::Producer<CycleRecord>,
    shared: Arc<Shared>,
}

impl RecordSink {
    /// Queues a copy of `record`. If the ring is full (the writer is
    /// behind, or finished), the record is dropped and counted. Returns
    /// whether it was queued. Wait-free, no allocation.
    #[inline]
    pub fn push(&mut self, record: &CycleRecord) -> bool {
        self.shared.pushed.fetch_add(1, Ordering::Relaxed);
        if self.producer.push(*record).is_ok() {
            true
        } else {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Records offered so far (queued + dropped).
    pub fn pushed(&self) -> u64 {
        self.shared.pushed.load(Ordering::Relaxed)
    }
}

enum State {
    Running(JoinHandle<Result<RecordingSummary, TelemetryError>>),
    Done(Result<RecordingSummary, TelemetryError>),
}

/// The non-RT half of the recorder: owns the writer thread.
///
/// Stop the RT loop, then call [`Recorder::finish`] (also on SIGTERM):
/// it drains the ring, writes the summary and closes the file. It is
/// idempotent, and `Drop` calls it, so the file is complete on every
/// orderly exit path.
pub struct Recorder {
    path: PathBuf,
    shared: Arc<Shared>,
    state: State,
}

impl core::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("written", &self.written())
            .field("dropped", &self.dropped())
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Creates the file at `path` and starts the writer thread, with a ring
    /// of `capacity` records and default options. Errors (file creation,
    /// header) surface here, before the RT loop starts.
    pub fn start(
        path: impl AsRef<Path>,
        info: &RecordingInfo,
        capacity: usize,
    ) -> Result<(Recorder, RecordSink), TelemetryError> {
        Self::start_with(path, info, RecorderOptions::with_capacity(capacity))
    }

    /// Like [`Recorder::start`], with explicit options.
    pub fn start_with(
        path: impl AsRef<Path>,
        info: &RecordingInfo,
        options: RecorderOptions,
    ) -> Result<(Recorder, RecordSink), TelemetryError> {
        if options.capacity == 0 {
            return Err(TelemetryError::ZeroCapacity);
        }
        let path = path.as_ref().to_path_buf();
        let mut out = RecordingWriter::create(&path, info)?;
        let (producer, mut consumer) = rtrb::RingBuffer::<CycleRecord>::new(options.capacity);
        let shared = Arc::new(Shared::default());
        let sh = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("flexlink-recorder".into())
            .spawn(move || {
                let mut last_flush = Instant::now();
                loop {
                    // Read the flag before draining: everything pushed
                    // before the stop request is then written.
                    let stopping = sh.stop.load(Ordering::Acquire);
                    let mut n = 0u64;
                    while let Ok(rec) = consumer.pop() {
                        out.write(&rec)?;
                        n += 1;
                    }
                    sh.written.store(out.written(), Ordering::Relaxed);
                    if stopping {
                        break;
                    }
                    if last_flush.elapsed() >= options.flush_interval {
                        out.flush()?;
                        last_flush = Instant::now();
                    }
                    if n == 0 {
                        std::thread::park_timeout(options.poll_interval);
                    }
                }
                out.finish(sh.dropped.load(Ordering::Relaxed))
            })
            .map_err(|e| TelemetryError::io(&path, "spawn writer thread", &e))?;
        Ok((
            Recorder {
                path,
                shared: Arc::clone(&shared),
                state: State::Running(thread),
            },
            RecordSink { producer, shared },
        ))
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records written to the file so far.
    pub fn written(&self) -> u64 {
        self.shared.written.load(Ordering::Relaxed)
    }

    /// Records the sink dropped so far.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Whether the writer thread is still running. It stops early only on
    /// an error (disk full, I/O error), which [`Recorder::finish`] then
    /// returns; meanwhile pushed records are dropped and counted. The daemon
    /// can poll this at a low rate to report a dead recorder early.
    pub fn writer_running(&self) -> bool {
        matches!(&self.state, State::Running(t) if !t.is_finished())
    }

    /// Drains the ring, writes the summary and closes the file, then joins
    /// the writer thread. Idempotent: later calls return the first result.
    /// Records pushed after this are dropped (and counted by the sink, but
    /// not in the file).
    pub fn finish(&mut self) -> Result<RecordingSummary, TelemetryError> {
        if let State::Running(_) = self.state {
            self.shared.stop.store(true, Ordering::Release);
            let done = match core::mem::replace(
                &mut self.state,
                State::Done(Err(TelemetryError::Finished {
                    path: self.path.clone(),
                })),
            ) {
                State::Running(t) => {
                    t.thread().unpark();
                    t.join().unwrap_or_else(|_| {
                        Err(TelemetryError::WriterPanicked {
                            path: self.path.clone(),
                        })
                    })
                }
                State::Done(r) => r,
            };
            self.state = State::Done(done);
        }
        match &self.state {
            State::Done(r) => r.clone(),
            State::Running(_) => Err(TelemetryError::Finished {
                path: self.path.clone(),
            }),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let State::Running(_) = self.state
            && let Err(e) = self.finish()
        {
            tracing::error!("recording not finished cleanly: {e}");
        }
    }
}
