//! Reading a recording back into [`CycleRecord`]s.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use super::TelemetryError;
use super::record::CycleRecord;
use super::recorder::{METADATA_NAME, SUMMARY_METADATA_NAME};
use super::schema::{self, CommandMsg, MeasurementMsg, ModeIn, TOPICS, TimingMsg, TruthMsg};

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
}

impl Recording {
    /// Whether the recording was finished cleanly (its summary metadata is
    /// present).
    pub fn complete(&self) -> bool {
        self.dropped.is_some()
    }
}

#[derive(Default)]
struct Partial {
    m: Option<MeasurementMsg>,
    c: Option<CommandMsg>,
    t: Option<TruthMsg>,
    timing: Option<TimingMsg>,
}

fn set<T>(
    slot: &mut Option<T>,
    v: T,
    cycle: u64,
    topic: &'static str,
) -> Result<(), TelemetryError> {
    if slot.is_some() {
        return Err(TelemetryError::DuplicateMessage { cycle, topic });
    }
    *slot = Some(v);
    Ok(())
}

fn parse<'a, T: serde::Deserialize<'a>>(
    data: &'a [u8],
    topic: &'static str,
) -> Result<T, TelemetryError> {
    serde_json::from_slice(data).map_err(|e| TelemetryError::Json {
        topic,
        cycle: None,
        error: e.to_string(),
    })
}

/// Reads a recording written by [`super::Recorder`] or
/// [`super::RecordingWriter`].
///
/// The file is read whole into memory (≈ 1.1 kB per cycle). Messages are
/// matched by their `cycle` field; every cycle must have exactly one
/// message on each of `/measurement`, `/command`, `/truth` and `/timing`,
/// and the mode is carried forward from the last `/mode` message at or
/// before it. Unknown topics are ignored (later format versions may add
/// some).
pub fn read_recording(path: impl AsRef<Path>) -> Result<Recording, TelemetryError> {
    let path = path.as_ref();
    let buf = std::fs::read(path).map_err(|e| TelemetryError::io(path, "read", &e))?;
    let mcap_err = |e: mcap::McapError| TelemetryError::mcap(path, "read", &e);

    // Channel id → index into TOPICS.
    let mut channels: HashMap<u16, usize> = HashMap::new();
    let mut cycles: BTreeMap<u64, Partial> = BTreeMap::new();
    let mut modes: BTreeMap<u64, u32> = BTreeMap::new();
    let mut info: Option<BTreeMap<String, String>> = None;
    let mut summary: Option<BTreeMap<String, String>> = None;

    for record in mcap::read::ChunkFlattener::new(&buf).map_err(mcap_err)? {
        match record.map_err(mcap_err)? {
            mcap::records::Record::Channel(ch) => {
                if let Some(i) = TOPICS.iter().position(|t| *t == ch.topic) {
                    if ch.message_encoding != "json" {
                        return Err(TelemetryError::Encoding {
                            topic: TOPICS[i],
                            found: ch.message_encoding,
                        });
                    }
                    channels.insert(ch.id, i);
                }
            }
            mcap::records::Record::Message { header, data } => {
                let Some(&i) = channels.get(&header.channel_id) else {
                    continue;
                };
                let topic = TOPICS[i];
                match i {
                    0 => {
                        let m: MeasurementMsg = parse(&data, topic)?;
                        let p = cycles.entry(m.cycle).or_default();
                        set(&mut p.m, m, m.cycle, topic)?;
                    }
                    1 => {
                        let c: CommandMsg = parse(&data, topic)?;
                        let p = cycles.entry(c.cycle).or_default();
                        set(&mut p.c, c, c.cycle, topic)?;
                    }
                    2 => {
                        let t: TruthMsg = parse(&data, topic)?;
                        let p = cycles.entry(t.cycle).or_default();
                        set(&mut p.t, t, t.cycle, topic)?;
                    }
                    3 => {
                        let t: TimingMsg = parse(&data, topic)?;
                        let p = cycles.entry(t.cycle).or_default();
                        set(&mut p.timing, t, t.cycle, topic)?;
                    }
                    _ => {
                        let m: ModeIn = parse(&data, topic)?;
                        if modes.insert(m.cycle, m.mode).is_some() {
                            return Err(TelemetryError::DuplicateMessage {
                                cycle: m.cycle,
                                topic,
                            });
                        }
                    }
                }
            }
            mcap::records::Record::Metadata(m) if m.name == METADATA_NAME => {
                info = Some(m.metadata);
            }
            mcap::records::Record::Metadata(m) if m.name == SUMMARY_METADATA_NAME => {
                summary = Some(m.metadata);
            }
            _ => {}
        }
    }

    let metadata = info.ok_or_else(|| TelemetryError::NotARecording {
        path: path.to_path_buf(),
    })?;
    let mut records = Vec::with_capacity(cycles.len());
    let mut mode_iter = modes.into_iter().peekable();
    let mut mode: Option<u32> = None;
    for (cycle, p) in cycles {
        while let Some(&(c, m)) = mode_iter.peek() {
            if c > cycle {
                break;
            }
            mode = Some(m);
            mode_iter.next();
        }
        let missing = |topic| TelemetryError::MissingMessage { cycle, topic };
        let m = p.m.ok_or_else(|| missing(schema::TOPIC_MEASUREMENT))?;
        let c = p.c.ok_or_else(|| missing(schema::TOPIC_COMMAND))?;
        let t = p.t.ok_or_else(|| missing(schema::TOPIC_TRUTH))?;
        let timing = p.timing.ok_or_else(|| missing(schema::TOPIC_TIMING))?;
        let mode = mode.ok_or_else(|| missing(schema::TOPIC_MODE))?;
        records.push(schema::assemble(&m, &c, &t, &timing, mode));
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
    Ok(Recording {
        records,
        config_toml: metadata.get("config_toml").cloned().unwrap_or_default(),
        gains_toml: metadata.get("gains_toml").cloned().unwrap_or_default(),
        metadata,
        dropped,
        cycles_written,
    })
}
