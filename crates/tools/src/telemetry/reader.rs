//! Reading a recording back into [`CycleRecord`]s.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use super::TelemetryError;
use super::record::CycleRecord;
use super::recorder::{FORMAT_VERSION, METADATA_NAME, SUMMARY_METADATA_NAME};
use super::schema::{self, MESSAGE_ENCODING, MESSAGES, TOPICS};

/// A recording read back from an MCAP file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// One record per recorded cycle, in cycle order.
    pub records: Vec<CycleRecord>,
    /// The configuration TOML text of the run.
    pub config_toml: String,
    /// The gains TOML text of the run.
    pub gains_toml: String,
    /// All key/value pairs of the `flexlink` metadata record (the two texts
    /// above included).
    pub metadata: BTreeMap<String, String>,
    /// Records dropped by the RT sink, from the `flexlink-summary` record;
    /// `None` if the recording was not finished cleanly.
    pub dropped: Option<u64>,
    /// Cycles written, from the `flexlink-summary` record.
    pub cycles_written: Option<u64>,
    /// Where the file was cut, if it ends in the middle of a record (a full
    /// disk, a kill): everything before is read, the rest is lost.
    pub truncation: Option<Truncation>,
    /// The file's segment number in a long recording (0 for the first
    /// file; `flexlink::telemetry::SEGMENT_CHUNKS` chunks per file).
    pub segment: u32,
    /// The file the recording goes on in, if this segment was closed for
    /// the next one (from the `flexlink-summary` record).
    pub next_segment: Option<String>,
}

/// Where a cut recording stops being readable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Truncation {
    /// Bytes of the file that hold complete records (chunks).
    pub valid_bytes: u64,
    /// Size of the file [bytes].
    pub file_bytes: u64,
    /// Complete chunks read.
    pub chunks: u64,
}

impl Truncation {
    /// Bytes after the last complete record: the incomplete chunk that the
    /// cut left behind.
    pub fn lost_bytes(&self) -> u64 {
        self.file_bytes - self.valid_bytes
    }
}

impl Recording {
    /// Whether the recording was finished cleanly (its summary metadata is
    /// present).
    pub fn complete(&self) -> bool {
        self.dropped.is_some()
    }

    /// Cycle numbers missing between the first and the last record read
    /// (records the daemon dropped, e.g. with a full ring).
    pub fn gaps(&self) -> u64 {
        match (self.records.first(), self.records.last()) {
            (Some(a), Some(b)) => (b.cycle - a.cycle + 1).saturating_sub(self.records.len() as u64),
            _ => 0,
        }
    }

    /// Where a segmented recording goes on, in words, for `flexlink
    /// export` and `flexlink report` to print; `None` for the last (or
    /// only) file.
    pub fn segment_note(&self) -> Option<String> {
        self.next_segment.as_ref().map(|n| {
            format!(
                "segment {} of a longer recording: the run goes on in {n} (beside this file; \
                 flexlinkd closes a file every {} chunks so that its memory stays flat)",
                self.segment,
                flexlink::telemetry::SEGMENT_CHUNKS
            )
        })
    }

    /// What an incomplete recording lacks, in words, for `flexlink export`
    /// and `flexlink report` to print; `None` for a complete recording
    /// with nothing dropped.
    pub fn loss_note(&self) -> Option<String> {
        let span = |r: &Self| match (r.records.first(), r.records.last()) {
            (Some(a), Some(b)) => format!(
                "cycles {}..={} ({:.3} s)",
                a.cycle,
                b.cycle,
                b.time_ns.wrapping_sub(a.time_ns) as f64 * 1e-9
            ),
            _ => "no cycle".to_string(),
        };
        match (self.truncation, self.dropped) {
            (Some(t), _) => Some(format!(
                "the recording is cut: {} cycles read from {} complete chunks ({}), {} cycles \
                 missing among them; the last {} of {} bytes (an incomplete chunk) are lost, with \
                 every cycle recorded after cycle {} (the file has no summary, so their number is \
                 unknown: the daemon's log and `flexlink status` count them)",
                self.records.len(),
                t.chunks,
                span(self),
                self.gaps(),
                t.lost_bytes(),
                t.file_bytes,
                self.records.last().map_or(0, |r| r.cycle)
            )),
            (None, None) => Some(format!(
                "the recording was not finished (no summary): {} cycles read ({}), {} cycles \
                 missing among them; anything recorded after its last chunk is lost",
                self.records.len(),
                span(self),
                self.gaps()
            )),
            (None, Some(0)) => None,
            (None, Some(d)) => Some(format!(
                "{d} cycles were dropped while recording (the writer fell behind); {} cycles read ({})",
                self.records.len(),
                span(self)
            )),
        }
    }
}

/// One cycle being read: the record its messages fill in, and which of
/// the per-cycle topics came (bit `i` for `TOPICS[i]`).
struct Cycle {
    record: CycleRecord,
    seen: u8,
}

/// What the walk over a file's records collects.
struct Collect<'a> {
    path: &'a Path,
    /// Channel id → index into TOPICS.
    channels: HashMap<u16, usize>,
    cycles: BTreeMap<u64, Cycle>,
    modes: BTreeMap<u64, u32>,
    info: Option<BTreeMap<String, String>>,
    summary: Option<BTreeMap<String, String>>,
}

impl Collect<'_> {
    fn take(&mut self, record: mcap::records::Record<'_>) -> Result<(), TelemetryError> {
        match record {
            mcap::records::Record::Channel(ch) => {
                if let Some(i) = TOPICS.iter().position(|t| *t == ch.topic) {
                    if ch.message_encoding != MESSAGE_ENCODING {
                        return Err(TelemetryError::Encoding {
                            topic: TOPICS[i],
                            found: ch.message_encoding,
                        });
                    }
                    self.channels.insert(ch.id, i);
                }
            }
            mcap::records::Record::Message { header, data } => {
                let Some(&i) = self.channels.get(&header.channel_id) else {
                    return Ok(());
                };
                // flexlink writes its metadata before any message: the
                // layout is known before the first one is decoded.
                if self.info.is_none() {
                    return Err(TelemetryError::NotARecording {
                        path: self.path.to_path_buf(),
                    });
                }
                let topic = TOPICS[i];
                let decode_err = |error| TelemetryError::Decode { topic, error };
                let cycle = schema::cycle_of(&data).map_err(decode_err)?;
                if i == schema::MODE {
                    let mut r = CycleRecord::default();
                    MESSAGES[i].decode_into(&data, &mut r).map_err(decode_err)?;
                    if self.modes.insert(cycle, r.mode).is_some() {
                        return Err(TelemetryError::DuplicateMessage { cycle, topic });
                    }
                    return Ok(());
                }
                let c = self.cycles.entry(cycle).or_insert_with(|| Cycle {
                    record: CycleRecord::default(),
                    seen: 0,
                });
                if c.seen & (1 << i) != 0 {
                    return Err(TelemetryError::DuplicateMessage { cycle, topic });
                }
                MESSAGES[i]
                    .decode_into(&data, &mut c.record)
                    .map_err(decode_err)?;
                c.seen |= 1 << i;
            }
            mcap::records::Record::Metadata(m) if m.name == METADATA_NAME => {
                let version = m.metadata.get("format_version");
                if version.map(String::as_str) != Some(FORMAT_VERSION) {
                    return Err(TelemetryError::FormatVersion {
                        path: self.path.to_path_buf(),
                        found: version.cloned(),
                        written_by: m.metadata.get("flexlink_version").cloned(),
                    });
                }
                self.info = Some(m.metadata.clone());
            }
            mcap::records::Record::Metadata(m) if m.name == SUMMARY_METADATA_NAME => {
                self.summary = Some(m.metadata.clone());
            }
            _ => {}
        }
        Ok(())
    }
}

/// The MCAP magic that opens (and closes) a file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Reads a recording written by [`super::Recorder`] or
/// [`super::RecordingWriter`].
///
/// The file is read whole into memory (compressed, ≈ 0.1 kB per cycle).
/// Its records are walked one by one, so that a file cut by a full disk or
/// a kill reads up to its last complete record (chunk): the cut is
/// reported in [`Recording::truncation`], not as an error. Messages are
/// decoded with the writer's message tables ([`schema::MESSAGES`]) and
/// matched by their `cycle` field; every cycle must have exactly one
/// message on each of `/measurement`, `/command`, `/truth` and `/timing`,
/// and the mode is carried forward from the last `/mode` message at or
/// before it. Topics of other tools are ignored.
///
/// Only recordings of this build's
/// [`FORMAT_VERSION`](super::recorder::FORMAT_VERSION) are read; another
/// version is refused by name ([`TelemetryError::FormatVersion`]) rather
/// than decoded with a layout it was not written with. Why not decode the
/// older versions too: that would keep every earlier layout as a second
/// table beside the one the writer uses — the duplication that the tables
/// are there to remove — for recordings of a 0.1 that nobody keeps.
pub fn read_recording(path: impl AsRef<Path>) -> Result<Recording, TelemetryError> {
    let path = path.as_ref();
    let buf = std::fs::read(path).map_err(|e| TelemetryError::io(path, "read", &e))?;
    let mcap_err = |e: mcap::McapError| TelemetryError::mcap(path, "read", &e);

    if buf.len() < MAGIC.len() || &buf[..MAGIC.len()] != MAGIC {
        return Err(mcap_err(mcap::McapError::BadMagic));
    }
    // The top-level records: opcode (1 byte), length (u64 LE), body. The
    // footer's closing magic ends a finished file; a record that runs past
    // the end of the buffer is where a cut file stops.
    let mut at = MAGIC.len();
    let mut chunks = 0u64;
    let mut truncation = None;
    let mut c = Collect {
        path,
        channels: HashMap::new(),
        cycles: BTreeMap::new(),
        modes: BTreeMap::new(),
        info: None,
        summary: None,
    };
    let mut finished = false;
    while at < buf.len() && !finished {
        let rest = &buf[at..];
        let cut = rest.len() < 9 || {
            let len = u64::from_le_bytes(rest[1..9].try_into().unwrap_or([0xff; 8]));
            len > (rest.len() - 9) as u64
        };
        if cut {
            if rest == MAGIC {
                break;
            }
            truncation = Some(Truncation {
                valid_bytes: at as u64,
                file_bytes: buf.len() as u64,
                chunks,
            });
            break;
        }
        let op = rest[0];
        let len = u64::from_le_bytes(rest[1..9].try_into().unwrap_or_default()) as usize;
        let body = &rest[9..9 + len];
        at += 9 + len;
        match mcap::read::parse_record(op, body).map_err(mcap_err)? {
            mcap::records::Record::Chunk { header, data } => {
                chunks += 1;
                for r in mcap::read::ChunkReader::new(header, &data).map_err(mcap_err)? {
                    c.take(r.map_err(mcap_err)?)?;
                }
            }
            mcap::records::Record::Footer(_) => finished = true,
            r => c.take(r)?,
        }
    }
    let Collect {
        cycles,
        modes,
        info,
        summary,
        ..
    } = c;
    let metadata = info.ok_or_else(|| TelemetryError::NotARecording {
        path: path.to_path_buf(),
    })?;
    let mut records = Vec::with_capacity(cycles.len());
    let mut mode_iter = modes.into_iter().peekable();
    let mut mode: Option<u32> = None;
    for (cycle, c) in cycles {
        while let Some(&(at, m)) = mode_iter.peek() {
            if at > cycle {
                break;
            }
            mode = Some(m);
            mode_iter.next();
        }
        if let Some(i) = (0..TOPICS.len()).find(|&i| i != schema::MODE && c.seen & (1 << i) == 0) {
            return Err(TelemetryError::MissingMessage {
                cycle,
                topic: TOPICS[i],
            });
        }
        let mode = mode.ok_or(TelemetryError::MissingMessage {
            cycle,
            topic: schema::TOPIC_MODE,
        })?;
        records.push(CycleRecord { mode, ..c.record });
    }

    let number =
        |map: &BTreeMap<String, String>, key: &'static str| -> Result<u64, TelemetryError> {
            let text = map
                .get(key)
                .ok_or(TelemetryError::MetadataKey { key, found: None })?;
            text.parse().map_err(|_| TelemetryError::MetadataKey {
                key,
                found: Some(text.clone()),
            })
        };
    let (dropped, cycles_written) = match &summary {
        Some(s) => (
            Some(number(s, "dropped")?),
            Some(number(s, "cycles_written")?),
        ),
        None => (None, None),
    };
    // Format 2 files written before segments carry no "segment": 0.
    let segment = match metadata.get("segment") {
        None => 0,
        Some(text) => text.parse().map_err(|_| TelemetryError::MetadataKey {
            key: "segment",
            found: Some(text.clone()),
        })?,
    };
    let next_segment = summary
        .as_ref()
        .and_then(|s| s.get("next_segment").cloned());
    Ok(Recording {
        records,
        config_toml: metadata.get("config_toml").cloned().unwrap_or_default(),
        gains_toml: metadata.get("gains_toml").cloned().unwrap_or_default(),
        metadata,
        dropped,
        cycles_written,
        truncation,
        segment,
        next_segment,
    })
}
