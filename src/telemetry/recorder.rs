//! The recorder: an RT-side sink, a lock-free ring and an MCAP writer
//! thread.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::TelemetryError;
use super::record::CycleRecord;
use super::schema::{self, MESSAGE_ENCODING, SCHEMA_ENCODING};

/// Name of the metadata record written at creation.
pub const METADATA_NAME: &str = "flexlink";
/// Name of the metadata record written by a clean finish.
pub const SUMMARY_METADATA_NAME: &str = "flexlink-summary";
/// Version of the recording layout (channels, fields, metadata keys),
/// in the `format_version` key of the `flexlink` metadata. The reader
/// decodes this version only and refuses others by name. 4: the force
/// tare and the health state on `/timing`; 3: adds
/// `Measurement.watchdog_trips`, and `/truth` in the protocol's field
/// order; 2: CDR; 1: JSON.
pub const FORMAT_VERSION: &str = "4";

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
    /// Records a write error kept from the file (0 in a finished file).
    pub lost: u64,
    /// Cycle number of the first record written.
    pub first_cycle: Option<u64>,
    /// Cycle number of the last record written.
    pub last_cycle: Option<u64>,
    /// Files the recording spans ([`segment_path`] 0 … segments − 1).
    pub segments: u32,
}

type McapWriter = mcap::Writer<BufWriter<File>>;

/// zstd level of the chunks. Level 3 (zstd's default) costs the writer
/// thread about 1 µs per cycle; higher levels gain a few percent for
/// several times the CPU.
pub const ZSTD_LEVEL: u32 = 3;

/// Uncompressed bytes after which the writer ends a chunk (≈ 1000 cycles of
/// the default run). A chunk is the unit that survives a cut file (a full
/// disk, a kill): every complete chunk reads back, the last incomplete one
/// is lost.
pub const DEFAULT_CHUNK_BYTES: usize = 1 << 20;

/// Chunks after which the writer closes the file and goes on in the next
/// segment (≈ 1 GiB uncompressed, ≈ 300 MB on disk and ≈ 3 minutes at
/// 10 kHz with [`DEFAULT_CHUNK_BYTES`]).
///
/// Why segments: the `mcap` crate keeps one chunk index entry per chunk in
/// memory until the file is finished (for its summary section), ≈ 6 a
/// second at 10 kHz, so a single file makes the writer's memory grow for
/// as long as the run records (≈ 90 kB a minute, measured by `bench
/// soak`). Closing the file every [`SEGMENT_CHUNKS`] chunks bounds that to
/// a few hundred kB, and a lab day becomes a series of self-contained
/// files of a few minutes each (as rosbag2's `--max-bag-size` does), each
/// with its schemas, channels, `flexlink` metadata and summary, which
/// Foxglove and the readers open on its own.
pub const SEGMENT_CHUNKS: u64 = 1024;

/// The file of segment `n` of a recording whose first file is `base`:
/// `base` itself for n = 0, else `<stem>.<n, 3 digits>.mcap` beside it
/// (`run.mcap`, `run.001.mcap`, `run.002.mcap`, …).
pub fn segment_path(base: &Path, n: u32) -> PathBuf {
    if n == 0 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    base.with_file_name(format!("{stem}.{n:03}.mcap"))
}

/// A synchronous MCAP writer for [`CycleRecord`]s, for non-RT use: the
/// [`Recorder`] thread runs one, and offline tools (a lockstep simulation
/// recording in-process) may use it directly.
///
/// Chunks are zstd-compressed by the `mcap` crate, built in memory
/// (`disable_seeking`) and written whole when [`RecordingWriter::flush`]
/// ends them, so the file never holds a chunk header without its data and
/// a write error can only happen in `create`, `flush` or `finish`. Cutting
/// chunks is left to the caller ([`RecordingWriter::chunk_full`]), so that
/// it always knows which records a failed write lost: the ones of the open
/// chunk ([`RecordingWriter::pending`]). After a write error the writer is
/// failed: later calls return the same error, and [`RecordingWriter::lost`]
/// counts every record that did not reach the file.
pub struct RecordingWriter {
    path: PathBuf,
    writer: Option<McapWriter>,
    channels: [u16; 5],
    buf: Vec<u8>,
    last_mode: Option<u32>,
    /// Records in complete chunks on the file.
    written: u64,
    /// Records in the open chunk.
    pending: u64,
    pending_first: Option<u64>,
    pending_last: Option<u64>,
    chunk_bytes: usize,
    chunk_limit: usize,
    lost: u64,
    failure: Option<TelemetryError>,
    first_cycle: Option<u64>,
    last_cycle: Option<u64>,
    summary: Option<RecordingSummary>,
    /// The first file; later segments sit beside it ([`segment_path`]).
    base: PathBuf,
    /// What every segment's `flexlink` metadata says.
    info: RecordingInfo,
    /// The open segment [-].
    segment: u32,
    /// Complete chunks in the open segment.
    segment_chunks: u64,
    /// Chunks after which the segment is closed.
    segment_limit: u64,
    /// Records in complete chunks of the open segment.
    segment_written: u64,
    /// Cycle numbers of the open segment's first complete record.
    segment_first: Option<u64>,
    /// The sink's drop count as last told ([`RecordingWriter::note_dropped`]).
    dropped: u64,
}

impl core::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .field("written", &self.written)
            .field("pending", &self.pending)
            .field("lost", &self.lost)
            .finish_non_exhaustive()
    }
}

/// Hands the heap memory that the closed segment's writer freed (its
/// chunk index, compression context and buffers, a few MB in all) back to
/// the OS, so that the next segment's allocations start from a trimmed
/// heap instead of leaving the old ones resident beside them: without it
/// `bench soak` saw the daemon's RSS step up at segment changes. glibc's
/// `malloc_trim`; elsewhere nothing. Called on the writer thread, never
/// the RT thread (which does not allocate, so it never waits on the lock
/// this takes).
fn release_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free memory to the OS; it touches
    // no live allocation.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Creates (truncates) segment `segment` at `path` and writes its header,
/// the five schemas and channels, and the `flexlink` metadata record.
fn open_segment(
    path: &Path,
    info: &RecordingInfo,
    segment: u32,
) -> Result<(McapWriter, [u16; 5]), TelemetryError> {
    let file = File::create(path).map_err(|e| TelemetryError::io(path, "create", &e))?;
    let opts = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(ZSTD_LEVEL)
        // Compress on this thread: no zstd worker threads beside the
        // RT loop on a small machine.
        .compression_threads(0)
        // Chunks are cut by `flush` alone, and built in memory.
        .chunk_size(None)
        .disable_seeking(true)
        // Message indexes (16 uncompressed bytes per message) would
        // cost 64 bytes a cycle; readers scan a chunk without them.
        .emit_message_indexes(false)
        .profile("")
        .library(format!("flexlink {}", env!("CARGO_PKG_VERSION")));
    let mcap_err = |op, e: mcap::McapError| TelemetryError::mcap(path, op, &e);
    let mut writer = opts
        .create(BufWriter::with_capacity(1 << 16, file))
        .map_err(|e| mcap_err("write header", e))?;
    let mut channels = [0u16; 5];
    for (i, m) in schema::MESSAGES.iter().enumerate() {
        let schema_id = writer
            .add_schema(m.schema_name, SCHEMA_ENCODING, m.definition().as_bytes())
            .map_err(|e| mcap_err("add schema", e))?;
        channels[i] = writer
            .add_channel(schema_id, m.topic, MESSAGE_ENCODING, &BTreeMap::new())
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
    meta.insert("segment".into(), segment.to_string());
    writer
        .write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.into(),
            metadata: meta,
        })
        .map_err(|e| mcap_err("write metadata", e))?;
    writer.flush().map_err(|e| mcap_err("write header", e))?;
    Ok((writer, channels))
}

impl RecordingWriter {
    /// Creates (truncates) the file and writes the header, the five
    /// schemas and channels, and the `flexlink` metadata record, with
    /// chunks of [`DEFAULT_CHUNK_BYTES`].
    pub fn create(path: impl AsRef<Path>, info: &RecordingInfo) -> Result<Self, TelemetryError> {
        Self::create_with(path, info, DEFAULT_CHUNK_BYTES)
    }

    /// Like [`RecordingWriter::create`], with chunks of `chunk_bytes`
    /// uncompressed bytes (at least one record per chunk).
    pub fn create_with(
        path: impl AsRef<Path>,
        info: &RecordingInfo,
        chunk_bytes: usize,
    ) -> Result<Self, TelemetryError> {
        Self::create_segmented(path, info, chunk_bytes, SEGMENT_CHUNKS)
    }

    /// Like [`RecordingWriter::create_with`], closing each file after
    /// `segment_chunks` chunks (at least 1) and going on in the next
    /// ([`segment_path`]).
    pub fn create_segmented(
        path: impl AsRef<Path>,
        info: &RecordingInfo,
        chunk_bytes: usize,
        segment_chunks: u64,
    ) -> Result<Self, TelemetryError> {
        let path = path.as_ref().to_path_buf();
        let (writer, channels) = open_segment(&path, info, 0)?;
        Ok(Self {
            path: path.clone(),
            writer: Some(writer),
            channels,
            buf: Vec::with_capacity(2048),
            last_mode: None,
            written: 0,
            pending: 0,
            pending_first: None,
            pending_last: None,
            chunk_bytes: 0,
            chunk_limit: chunk_bytes.max(1),
            lost: 0,
            failure: None,
            first_cycle: None,
            last_cycle: None,
            summary: None,
            base: path,
            info: info.clone(),
            segment: 0,
            segment_chunks: 0,
            segment_limit: segment_chunks.max(1),
            segment_written: 0,
            segment_first: None,
            dropped: 0,
        })
    }

    /// Tells the writer the sink's drop count, for the summaries of the
    /// segments it closes.
    pub fn note_dropped(&mut self, dropped: u64) {
        self.dropped = dropped;
    }

    /// The open segment (0 for the first file).
    pub fn segment(&self) -> u32 {
        self.segment
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records in complete chunks on the file so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// Records in the open chunk (in memory, not yet on the file).
    pub fn pending(&self) -> u64 {
        self.pending
    }

    /// Records that a write error kept from the file: those of the chunk
    /// that failed and every record offered after it.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// The write error that failed the writer, if one did.
    pub fn failure(&self) -> Option<&TelemetryError> {
        self.failure.as_ref()
    }

    /// Whether the open chunk has reached its size: time to
    /// [`RecordingWriter::flush`].
    pub fn chunk_full(&self) -> bool {
        self.chunk_bytes >= self.chunk_limit
    }

    fn writer(&mut self) -> Result<&mut McapWriter, TelemetryError> {
        if let Some(e) = &self.failure {
            return Err(e.clone());
        }
        match self.writer.as_mut() {
            Some(w) => Ok(w),
            None => Err(TelemetryError::Finished {
                path: self.path.clone(),
            }),
        }
    }

    /// Marks the writer failed by `e`: the open chunk is lost.
    fn fail(&mut self, e: TelemetryError) -> TelemetryError {
        self.lost += self.pending;
        self.pending = 0;
        self.pending_last = None;
        self.chunk_bytes = 0;
        // A failed mcap writer writes nothing more, not even on drop.
        self.writer = None;
        self.failure = Some(e.clone());
        e
    }

    /// Writes the message in `self.buf` on channel `idx`.
    fn put(
        &mut self,
        idx: usize,
        cycle: u64,
        log_time: u64,
        publish_time: u64,
    ) -> Result<(), TelemetryError> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[idx],
            // MCAP sequences are u32: the cycle number, wrapping.
            sequence: cycle as u32,
            log_time,
            publish_time,
        };
        // Record framing: opcode, length, channel, sequence, two times.
        self.chunk_bytes += self.buf.len() + 31;
        let path = self.path.clone();
        let buf = core::mem::take(&mut self.buf);
        let r = self.writer()?.write_to_known_channel(&header, &buf);
        self.buf = buf;
        r.map_err(|e| TelemetryError::mcap(&path, "write message", &e))
    }

    /// Writes one record into the open chunk (memory only): a message on
    /// `/measurement`, `/command`, `/truth` and `/timing`, and on `/mode` if
    /// the mode changed (or this is the first record). Every message's
    /// `log_time` is the record's `time_ns`; `publish_time` is the stamp of
    /// the message's source. A failed writer counts the record as lost and
    /// returns its error.
    pub fn write(&mut self, r: &CycleRecord) -> Result<(), TelemetryError> {
        if let Some(e) = &self.failure {
            self.lost += 1;
            return Err(e.clone());
        }
        if let Some(last) = self.pending_last.or(self.last_cycle)
            && r.cycle <= last
        {
            return Err(TelemetryError::CycleOrder {
                cycle: r.cycle,
                last,
            });
        }
        let t = r.time_ns;
        let result = (|| {
            for (i, m) in schema::MESSAGES.iter().enumerate() {
                if i == schema::MODE && self.last_mode == Some(r.mode) {
                    continue;
                }
                m.encode(r, &mut self.buf);
                self.put(i, r.cycle, t, m.publish_time(r))?;
            }
            self.last_mode = Some(r.mode);
            Ok(())
        })();
        if self.pending == 0 {
            self.pending_first = Some(r.cycle);
        }
        self.pending += 1;
        self.pending_last = Some(r.cycle);
        result.map_err(|e| self.fail(e))
    }

    /// Ends the open chunk and writes it to the file, so that a crash after
    /// this loses nothing written so far (the file then lacks only its
    /// summary section, which `mcap recover` rebuilds and flexlink's reader
    /// does without). On an I/O error (a full disk: `ENOSPC`) the chunk's
    /// records are lost and the writer is failed.
    pub fn flush(&mut self) -> Result<(), TelemetryError> {
        self.flush_chunk()?;
        if self.segment_chunks >= self.segment_limit {
            self.next_segment()?;
        }
        Ok(())
    }

    /// Ends the open chunk and writes it to the file (no segment change).
    fn flush_chunk(&mut self) -> Result<(), TelemetryError> {
        if self.pending == 0 && self.failure.is_none() && self.writer.is_some() {
            return Ok(());
        }
        let path = self.path.clone();
        let r = self
            .writer()?
            .flush()
            .map_err(|e| TelemetryError::mcap(&path, "write chunk", &e));
        match r {
            Ok(()) => {
                self.written += self.pending;
                if self.pending > 0 {
                    self.last_cycle = self.pending_last;
                    self.first_cycle = self.first_cycle.or(self.pending_first);
                    self.segment_written += self.pending;
                    self.segment_first = self.segment_first.or(self.pending_first);
                    self.segment_chunks += 1;
                }
                self.pending = 0;
                self.pending_last = None;
                self.chunk_bytes = 0;
                Ok(())
            }
            Err(e) => Err(self.fail(e)),
        }
    }

    /// Closes the open segment (its summary names the next file) and
    /// opens the next one. A failure fails the writer like a write error:
    /// the files so far stay complete, later records are counted lost.
    fn next_segment(&mut self) -> Result<(), TelemetryError> {
        let next = segment_path(&self.base, self.segment + 1);
        if let Err(e) = self.close_segment(Some(&next)) {
            return Err(self.fail(e));
        }
        release_free_memory();
        match open_segment(&next, &self.info, self.segment + 1) {
            Ok((writer, channels)) => {
                self.writer = Some(writer);
                self.channels = channels;
                self.path = next;
                self.segment += 1;
                self.segment_chunks = 0;
                self.segment_written = 0;
                self.segment_first = None;
                // Every segment starts with the mode, like a recording.
                self.last_mode = None;
                Ok(())
            }
            Err(e) => Err(self.fail(e)),
        }
    }

    /// Writes the open segment's `flexlink-summary` metadata
    /// (`cycles_written` in this file, `dropped`: the run's drop count so
    /// far, `first_cycle`, `last_cycle`, and `next_segment` when the
    /// recording goes on), its MCAP summary
    /// section and footer, and syncs it.
    fn close_segment(&mut self, next: Option<&Path>) -> Result<(), TelemetryError> {
        let path = self.path.clone();
        let mut meta = BTreeMap::new();
        meta.insert(
            "cycles_written".to_string(),
            self.segment_written.to_string(),
        );
        meta.insert("dropped".to_string(), self.dropped.to_string());
        let opt = |c: Option<u64>| c.map_or_else(String::new, |c| c.to_string());
        let last = if self.segment_written > 0 {
            self.last_cycle
        } else {
            None
        };
        meta.insert("first_cycle".to_string(), opt(self.segment_first));
        meta.insert("last_cycle".to_string(), opt(last));
        if let Some(n) = next.and_then(|n| n.file_name()) {
            meta.insert("next_segment".to_string(), n.to_string_lossy().into_owned());
        }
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
            .map_err(|e| mcap_err("write summary metadata", e))
            .and_then(|()| writer.finish().map_err(|e| mcap_err("finish", e)).map(drop))?;
        let mut file = writer.into_inner();
        file.flush()
            .map_err(|e| TelemetryError::io(&path, "flush", &e))?;
        file.get_ref()
            .sync_all()
            .map_err(|e| TelemetryError::io(&path, "sync", &e))
    }

    /// Writes the open chunk and closes the last segment: its
    /// `flexlink-summary` metadata (`cycles_written` of the segment,
    /// `dropped`, `first_cycle`, `last_cycle`), the MCAP summary section
    /// and footer, and a sync. Idempotent: later calls
    /// return the same summary.
    pub fn finish(&mut self, dropped: u64) -> Result<RecordingSummary, TelemetryError> {
        if let Some(s) = &self.summary {
            return Ok(s.clone());
        }
        self.dropped = dropped;
        self.flush_chunk()?;
        if let Err(e) = self.close_segment(None) {
            // The chunks on the file stay readable; only the summary is lost.
            self.failure = Some(e.clone());
            return Err(e);
        }
        let s = RecordingSummary {
            path: self.base.clone(),
            cycles_written: self.written,
            dropped,
            lost: 0,
            first_cycle: self.first_cycle,
            last_cycle: self.last_cycle,
            segments: self.segment + 1,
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
    /// How often the writer ends a chunk and writes it to the file, at the
    /// latest.
    pub flush_interval: Duration,
    /// Uncompressed bytes after which the writer ends a chunk.
    pub chunk_bytes: usize,
}

impl RecorderOptions {
    /// Defaults (5 ms poll, 1 s flush, [`DEFAULT_CHUNK_BYTES`]) for a ring
    /// of `capacity` records.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            capacity,
            poll_interval: Duration::from_millis(5),
            flush_interval: Duration::from_secs(1),
            chunk_bytes: DEFAULT_CHUNK_BYTES,
        }
    }
}

/// `Shared::errno` while the writer is healthy.
const NO_ERROR: i32 = 0;
/// `Shared::errno` after a failure without an OS error number.
const ERROR_WITHOUT_ERRNO: i32 = -1;

#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    pushed: AtomicU64,
    dropped: AtomicU64,
    written: AtomicU64,
    lost: AtomicU64,
    errno: AtomicI32,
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
        let mut out = RecordingWriter::create_with(&path, info, options.chunk_bytes)?;
        let (producer, mut consumer) = rtrb::RingBuffer::<CycleRecord>::new(options.capacity);
        let shared = Arc::new(Shared::default());
        let sh = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("flexlink-recorder".into())
            .spawn(move || {
                let mut last_flush = Instant::now();
                // A write error is reported once, when it happens; after it
                // every record is drained and counted as lost, so the ring
                // never backs up into the RT loop.
                let report = |out: &RecordingWriter, e: &TelemetryError| {
                    if sh.errno.load(Ordering::Relaxed) == NO_ERROR {
                        sh.errno
                            .store(e.errno().unwrap_or(ERROR_WITHOUT_ERRNO), Ordering::Relaxed);
                        tracing::error!(
                            "{e}; the file keeps the {} cycles of its complete chunks, the {} cycles of \
                             the failed chunk are lost, and so is every later cycle, counted (the control \
                             loop keeps running)",
                            out.written(),
                            out.lost()
                        );
                    }
                };
                loop {
                    // Read the flag before draining: everything pushed
                    // before the stop request is then written.
                    let stopping = sh.stop.load(Ordering::Acquire);
                    let mut n = 0u64;
                    out.note_dropped(sh.dropped.load(Ordering::Relaxed));
                    while let Ok(rec) = consumer.pop() {
                        n += 1;
                        match out.write(&rec) {
                            Ok(()) if out.chunk_full() => {
                                if let Err(e) = out.flush() {
                                    report(&out, &e);
                                }
                                last_flush = Instant::now();
                            }
                            Ok(()) => {}
                            Err(e) => report(&out, &e),
                        }
                    }
                    if !stopping && last_flush.elapsed() >= options.flush_interval {
                        if let Err(e) = out.flush() {
                            report(&out, &e);
                        }
                        last_flush = Instant::now();
                    }
                    sh.written.store(out.written(), Ordering::Relaxed);
                    sh.lost.store(out.lost(), Ordering::Relaxed);
                    if stopping {
                        break;
                    }
                    if n == 0 {
                        std::thread::park_timeout(options.poll_interval);
                    }
                }
                let r = out.finish(sh.dropped.load(Ordering::Relaxed));
                if let Err(e) = &r {
                    report(&out, e);
                }
                sh.written.store(out.written(), Ordering::Relaxed);
                sh.lost.store(out.lost(), Ordering::Relaxed);
                r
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

    /// Records a write error kept from the file so far (the failed chunk's
    /// and every one after it).
    pub fn lost(&self) -> u64 {
        self.shared.lost.load(Ordering::Relaxed)
    }

    /// Cycles offered to the recorder that are not (and will not be) in the
    /// file: dropped by a full ring plus lost to a write error.
    pub fn missing(&self) -> u64 {
        self.dropped() + self.lost()
    }

    /// The OS error number of the write error that stopped the recording
    /// (`Some(-1)` for a failure without one), `None` while healthy.
    pub fn error_errno(&self) -> Option<i32> {
        match self.shared.errno.load(Ordering::Relaxed) {
            NO_ERROR => None,
            e => Some(e),
        }
    }

    /// Whether the writer thread is still running. After a write error
    /// (disk full) it keeps running, draining the ring and counting every
    /// record as [`Recorder::lost`], until [`Recorder::finish`].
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
