//! Recorder round-trip, drop counting and CSV tests: the writer of
//! `flexlink::telemetry` against the reader of this crate.

use std::path::PathBuf;
use std::time::Duration;

use super::*;
use crate::protocol::{MAX_CHANNELS, mode, plant_status};

/// A unique temporary file path for one test.
pub(crate) fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!(
        "flexlink-telemetry-{}-{name}.mcap",
        std::process::id()
    ))
}

/// splitmix64: deterministic, arbitrary bit patterns.
struct Bits(u64);
impl Bits {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Any f64 bit pattern (NaN payloads, subnormals, infinities included).
    fn any_f64(&mut self) -> f64 {
        f64::from_bits(self.next())
    }
    fn f64s(&mut self) -> [f64; MAX_CHANNELS] {
        core::array::from_fn(|_| self.any_f64())
    }
}

/// `n` records with arbitrary float bits and plausible integers.
pub(crate) fn records(n: u64) -> Vec<CycleRecord> {
    let mut b = Bits(42);
    (0..n)
        .map(|i| {
            let mut r = CycleRecord {
                cycle: 10 + i,
                time_ns: 1_000_000_000 + i * 100_000,
                mode: [mode::IDLE, mode::APPROACH, mode::CONTACT][(i / 7 % 3) as usize],
                ..Default::default()
            };
            let m = &mut r.measurement;
            m.seq = i + 1;
            m.stamp_ns = 2_000_000_000 + i * 100_000;
            m.command_seq = i;
            m.theta = b.any_f64();
            m.theta_dot = b.any_f64();
            m.force = b.any_f64();
            m.v_ps = b.f64s();
            m.channels = 4;
            m.status = plant_status::SIMULATED | plant_status::TRUTH_VALID;
            m.watchdog_trips = u64::MAX / 3 + i / 100;
            let t = &mut m.truth;
            t.tip_y = b.any_f64();
            t.tip_y_dot = b.any_f64();
            t.surface_y = b.any_f64();
            t.contact_force = b.any_f64();
            t.energy = b.any_f64();
            t.piezo_energy_removed = b.any_f64();
            t.applied_torque = b.any_f64();
            t.applied_v_pa = b.f64s();
            t.contact_onsets = (i / 3) as u32;
            t.reserved = (i % 5) as u32;
            t.last_onset_ns = u64::MAX - i;
            let c = &mut r.command;
            c.seq = i + 1;
            c.stamp_ns = 3_000_000_000 + i;
            c.measurement_seq = i + 1;
            c.torque = b.any_f64();
            c.v_pa = b.f64s();
            c.channels = 4;
            c.enable = (i % 2) as u32;
            c.mode = r.mode;
            c.faults = (b.next() & 0x1ff) as u32;
            r.timing = CycleTiming {
                wake_latency_ns: b.next() >> 40,
                read_ns: b.next() >> 44,
                compute_ns: b.next() >> 44,
                write_ns: b.next() >> 44,
                tare_offset_n: b.any_f64(),
                tare_sigma_n: b.any_f64(),
                tare_state: (i % 3) as u32,
                health: (i % 4) as u32,
            };
            r
        })
        .collect()
}

fn info() -> RecordingInfo {
    let mut extra = std::collections::BTreeMap::new();
    extra.insert("run".to_string(), "unit-test".to_string());
    RecordingInfo {
        config_toml: flexlink_model::config::DEFAULT_TOML.to_string(),
        gains_toml: flexlink_model::config::DEFAULT_GAINS_TOML.to_string(),
        extra,
    }
}

#[test]
fn recorder_round_trips_bit_exactly() {
    let path = temp_path("roundtrip");
    let recs = records(2_000);
    let (mut rec, mut sink) = Recorder::start(&path, &info(), recs.len()).unwrap();
    for r in &recs {
        assert!(sink.push(r));
    }
    assert!(rec.writer_running());
    let s = rec.finish().unwrap();
    assert!(!rec.writer_running());
    assert_eq!(s.cycles_written, 2_000);
    assert_eq!(s.dropped, 0);
    assert_eq!((s.first_cycle, s.last_cycle), (Some(10), Some(2_009)));
    // Idempotent, and Drop after finish is harmless.
    assert_eq!(rec.finish().unwrap(), s);
    drop(rec);

    let back = read_recording(&path).unwrap();
    assert_eq!(back.records.len(), recs.len());
    for (a, b) in recs.iter().zip(&back.records) {
        assert!(a.bit_eq(b), "cycle {}:\n{a:?}\n{b:?}", a.cycle);
    }
    assert_eq!(back.config_toml, flexlink_model::config::DEFAULT_TOML);
    assert_eq!(back.gains_toml, flexlink_model::config::DEFAULT_GAINS_TOML);
    assert_eq!(back.metadata["run"], "unit-test");
    assert_eq!(back.metadata["format_version"], recorder::FORMAT_VERSION);
    assert_eq!(back.dropped, Some(0));
    assert_eq!(back.cycles_written, Some(2_000));
    assert!(back.complete());
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn slow_writer_drops_and_counts() {
    let path = temp_path("drops");
    // The writer sleeps an hour between polls: after its first (empty)
    // poll, only the ring's 8 slots can take records until finish wakes it.
    let opts = RecorderOptions {
        capacity: 8,
        poll_interval: Duration::from_secs(3600),
        flush_interval: Duration::from_secs(3600),
        chunk_bytes: recorder::DEFAULT_CHUNK_BYTES,
    };
    let (mut rec, mut sink) = Recorder::start_with(&path, &info(), opts).unwrap();
    let recs = records(1_000);
    let accepted = recs.iter().filter(|r| sink.push(r)).count() as u64;
    assert_eq!(sink.pushed(), 1_000);
    assert_eq!(sink.dropped(), 1_000 - accepted);
    assert!(sink.dropped() > 0);
    let s = rec.finish().unwrap();
    assert_eq!(s.cycles_written, accepted);
    assert_eq!(s.dropped, 1_000 - accepted);
    assert_eq!(rec.dropped(), s.dropped);
    let back = read_recording(&path).unwrap();
    assert_eq!(back.dropped, Some(s.dropped));
    assert_eq!(back.records.len() as u64, accepted);
    // What was kept is exact, including the carried-forward mode.
    for b in &back.records {
        let a = &recs[(b.cycle - 10) as usize];
        assert!(a.bit_eq(b), "cycle {}", b.cycle);
    }
    // Pushing after finish only drops.
    assert!(!(0..20).all(|_| sink.push(&recs[0])));
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn drop_without_finish_still_completes_the_file() {
    let path = temp_path("drop-finishes");
    let recs = records(50);
    {
        let (_rec, mut sink) = Recorder::start(&path, &info(), 64).unwrap();
        for r in &recs {
            sink.push(r);
        }
    }
    let back = read_recording(&path).unwrap();
    assert!(back.complete());
    assert_eq!(back.records.len(), 50);
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn csv_has_header_and_one_row_per_cycle() {
    let path = temp_path("csv");
    let mut recs = records(25);
    // Readable values in the first record, to check formatting.
    recs[0].measurement.theta = 0.25;
    recs[0].measurement.force = 1e-9;
    recs[0].command.torque = f64::NAN;
    let mut w = RecordingWriter::create(&path, &info()).unwrap();
    for r in &recs {
        w.write(r).unwrap();
    }
    w.finish(0).unwrap();
    let back = read_recording(&path).unwrap();
    let mut out = Vec::new();
    export_csv(&back, &mut out).unwrap();
    let text = String::from_utf8(out).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 1 + 25);
    let header: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(header.len(), csv_header(4).len());
    assert_eq!(csv_channels(&back), 4);
    assert!(header.contains(&"v_ps3_V") && !header.contains(&"v_ps4_V"));
    for l in &lines[1..] {
        assert_eq!(l.split(',').count(), header.len(), "{l}");
    }
    let row: Vec<&str> = lines[1].split(',').collect();
    let col = |name: &str| row[header.iter().position(|h| *h == name).unwrap()];
    assert_eq!(col("cycle"), "10");
    assert_eq!(col("t_s"), "0");
    assert_eq!(col("theta_rad"), "0.25");
    assert_eq!(col("force_N"), "1e-9");
    assert_eq!(col("torque_Nm"), "NaN");
    assert_eq!(col("mode_name"), "IDLE");
    assert_eq!(col("truth_valid"), "1");
    assert_eq!(
        col("watchdog_trips"),
        back.records[0].measurement.watchdog_trips.to_string()
    );
    // The columns of the old export are all still there.
    for name in [
        "cycle",
        "time_ns",
        "t_s",
        "stamp_ns",
        "theta_rad",
        "theta_dot_rad_s",
        "force_N",
        "v_ps0_V",
        "torque_Nm",
        "v_pa3_V",
        "mode",
        "mode_name",
        "enable",
        "faults",
        "status",
        "truth_valid",
        "tip_y_m",
        "tip_y_dot_m_s",
        "surface_y_m",
        "truth_force_N",
        "energy_J",
        "piezo_energy_removed_J",
        "applied_torque_Nm",
        "applied_v_pa0_V",
        "contact_onsets",
        "last_onset_ns",
        "wake_latency_ns",
        "read_ns",
        "compute_ns",
        "write_ns",
    ] {
        assert!(header.contains(&name), "no column {name}");
    }
    // Every float column parses back to the recorded value.
    for (r, l) in back.records.iter().zip(&lines[1..]) {
        let cells: Vec<&str> = l.split(',').collect();
        let v: f64 = cells[header.iter().position(|h| *h == "theta_dot_rad_s").unwrap()]
            .parse()
            .unwrap();
        assert!(
            v.to_bits() == r.measurement.theta_dot.to_bits()
                || (v.is_nan() && r.measurement.theta_dot.is_nan())
        );
    }
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn writer_rejects_out_of_order_cycles_and_use_after_finish() {
    let path = temp_path("order");
    let recs = records(3);
    let mut w = RecordingWriter::create(&path, &info()).unwrap();
    w.write(&recs[1]).unwrap();
    let e = w.write(&recs[0]).unwrap_err();
    assert_eq!(
        e,
        TelemetryError::CycleOrder {
            cycle: 10,
            last: 11
        }
    );
    assert!(
        e.to_string().contains("expected strictly increasing"),
        "{e}"
    );
    let s = w.finish(3).unwrap();
    assert_eq!(w.finish(3).unwrap(), s);
    assert!(matches!(
        w.write(&recs[2]),
        Err(TelemetryError::Finished { .. })
    ));
    let back = read_recording(&path).unwrap();
    assert_eq!(back.dropped, Some(3));
    assert_eq!(back.records.len(), 1);
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn reading_errors_are_typed() {
    let missing = temp_path("does-not-exist");
    assert!(matches!(
        read_recording(&missing),
        Err(TelemetryError::Io { op: "read", .. })
    ));
    let junk = temp_path("junk");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let e = read_recording(&junk).unwrap_err();
    assert!(matches!(e, TelemetryError::Mcap { .. }), "{e}");
    std::fs::remove_file(&junk).unwrap();

    // A valid MCAP without our metadata is not a recording.
    let foreign = temp_path("foreign");
    {
        let f = std::fs::File::create(&foreign).unwrap();
        let mut w = mcap::Writer::new(std::io::BufWriter::new(f)).unwrap();
        w.finish().unwrap();
    }
    assert!(matches!(
        read_recording(&foreign),
        Err(TelemetryError::NotARecording { .. })
    ));
    std::fs::remove_file(&foreign).unwrap();
    assert!(matches!(
        Recorder::start(temp_path("zero"), &info(), 0),
        Err(TelemetryError::ZeroCapacity)
    ));
    assert!(matches!(
        Recorder::start("/nonexistent-dir/x.mcap", &info(), 4),
        Err(TelemetryError::Io { op: "create", .. })
    ));
}

/// A file like a recording of format `version` (a finished MCAP with the
/// `flexlink` metadata and one channel, holding a message of this build's
/// layout).
fn write_with_version(path: &std::path::Path, version: Option<&str>) {
    let f = std::fs::File::create(path).unwrap();
    let mut w = mcap::Writer::new(std::io::BufWriter::new(f)).unwrap();
    let mut meta = std::collections::BTreeMap::new();
    if let Some(v) = version {
        meta.insert("format_version".to_string(), v.to_string());
    }
    meta.insert("flexlink_version".to_string(), "0.0.9".to_string());
    w.write_metadata(&mcap::records::Metadata {
        name: recorder::METADATA_NAME.into(),
        metadata: meta,
    })
    .unwrap();
    let m = schema::MESSAGES[0];
    let s = w
        .add_schema(m.schema_name, "ros2msg", m.definition().as_bytes())
        .unwrap();
    let ch = w
        .add_channel(s, m.topic, "cdr", &std::collections::BTreeMap::new())
        .unwrap();
    let mut data = vec![0, 1, 0, 0];
    data.extend_from_slice(&[0; 8]);
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        },
        &data,
    )
    .unwrap();
    w.finish().unwrap();
}

#[test]
fn a_recording_of_another_format_version_is_refused_by_name() {
    let path = temp_path("old-format");
    write_with_version(&path, Some("2"));
    let e = read_recording(&path).unwrap_err();
    assert_eq!(
        e,
        TelemetryError::FormatVersion {
            path: path.clone(),
            found: Some("2".into()),
            written_by: Some("0.0.9".into()),
        }
    );
    let text = e.to_string();
    assert!(
        text.contains("recording format version 2 (written by flexlink 0.0.9)"),
        "{text}"
    );
    assert!(
        text.contains(&format!(
            "expected format version {}",
            recorder::FORMAT_VERSION
        )),
        "{text}"
    );
    write_with_version(&path, None);
    let text = read_recording(&path).unwrap_err().to_string();
    assert!(text.contains("has no format_version"), "{text}");
    // This build's own version gets past the check, to the message (which
    // is a bare cycle number, too short for /measurement).
    write_with_version(&path, Some(recorder::FORMAT_VERSION));
    match read_recording(&path).unwrap_err() {
        TelemetryError::Decode { topic, error } => {
            assert_eq!(topic, "/measurement");
            assert!(error.expected.starts_with("seq"), "{error}");
        }
        e => panic!("expected a decode error, got {e}"),
    }
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn a_cut_file_reads_to_its_last_complete_chunk_and_says_what_is_lost() {
    let path = temp_path("cut");
    let recs = records(3_000);
    // Small chunks: a dozen of them.
    let mut w = RecordingWriter::create_with(&path, &info(), 64 * 1024).unwrap();
    let mut complete_after = Vec::new();
    for r in &recs {
        w.write(r).unwrap();
        if w.chunk_full() {
            w.flush().unwrap();
            complete_after.push((std::fs::metadata(&path).unwrap().len(), w.written()));
        }
    }
    w.finish(0).unwrap();
    assert!(complete_after.len() >= 4, "{complete_after:?}");
    let whole = std::fs::read(&path).unwrap();
    // Cut in the middle of chunk k+1: exactly the first k chunks' records.
    for &(end, written) in &complete_after[..3] {
        let cut = end as usize + 1000;
        std::fs::write(&path, &whole[..cut]).unwrap();
        let back = read_recording(&path).unwrap();
        assert_eq!(back.records.len() as u64, written);
        for (a, b) in recs.iter().zip(&back.records) {
            assert!(a.bit_eq(b), "cycle {}", a.cycle);
        }
        assert!(!back.complete());
        let t = back.truncation.expect("a cut file");
        assert_eq!(t.valid_bytes, end);
        assert_eq!(t.file_bytes, cut as u64);
        assert_eq!(t.lost_bytes(), 1000);
        let note = back.loss_note().unwrap();
        assert!(note.contains("the recording is cut"), "{note}");
        assert!(note.contains(&format!("{} cycles read", written)), "{note}");
        assert!(note.contains("1000 of"), "{note}");
    }
    // Cut exactly at a chunk boundary: nothing incomplete, but no summary.
    let (end, written) = complete_after[1];
    std::fs::write(&path, &whole[..end as usize]).unwrap();
    let back = read_recording(&path).unwrap();
    assert_eq!(back.records.len() as u64, written);
    assert_eq!(back.truncation, None);
    assert!(back.loss_note().unwrap().contains("not finished"));
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn a_write_error_names_the_os_error() {
    // /dev/full fails every write with ENOSPC, like a full disk.
    let e = RecordingWriter::create("/dev/full", &info()).unwrap_err();
    assert_eq!(e.errno(), Some(libc::ENOSPC), "{e}");
    let text = e.to_string();
    assert!(text.contains("No space left on device"), "{text}");
    assert!(!text.contains("compression stream"), "{text}");
}

#[test]
fn a_long_recording_is_split_into_segments_that_each_read_on_their_own() {
    use flexlink::telemetry::segment_path;
    let base = temp_path("segments");
    let recs = records(3_000);
    // Small chunks, two per segment: several files.
    let mut w = RecordingWriter::create_segmented(&base, &info(), 64 * 1024, 2).unwrap();
    for r in &recs {
        w.write(r).unwrap();
        if w.chunk_full() {
            w.flush().unwrap();
        }
    }
    let summary = w.finish(7).unwrap();
    assert!(summary.segments >= 3, "{summary:?}");
    assert_eq!(summary.cycles_written, recs.len() as u64);
    assert_eq!(summary.path, base);
    // Follow the chain from the first file: every cycle once, in order,
    // each file complete with its own metadata and mode.
    let mut back = Vec::new();
    let mut path = base.clone();
    for n in 0..summary.segments {
        assert_eq!(path, segment_path(&base, n));
        let r = read_recording(&path).unwrap();
        assert_eq!(r.segment, n);
        assert!(r.complete(), "segment {n}");
        // The run's drop count so far when the segment was closed.
        let last = n == summary.segments - 1;
        assert_eq!(r.dropped, Some(if last { 7 } else { 0 }));
        assert_eq!(r.cycles_written, Some(r.records.len() as u64));
        assert_eq!(r.config_toml, info().config_toml);
        back.extend(r.records.iter().copied());
        match &r.next_segment {
            Some(next) => {
                assert!(r.segment_note().unwrap().contains(next.as_str()));
                path = base.with_file_name(next);
            }
            None => {
                assert_eq!(n, summary.segments - 1, "the chain ends at the last file");
                assert!(r.segment_note().is_none());
            }
        }
    }
    assert_eq!(back.len(), recs.len());
    for (a, b) in recs.iter().zip(&back) {
        assert!(a.bit_eq(b), "cycle {}", a.cycle);
    }
    // Exported whole, segment by segment, it is the CSV of the whole run
    // in one piece, and every segment was seen once.
    let mut run_csv = Vec::new();
    let mut seen = Vec::new();
    let n = crate::telemetry::export_csv_run(&base, &mut run_csv, |p, r| {
        seen.push((p.to_path_buf(), r.segment));
    })
    .unwrap();
    assert_eq!(n, summary.segments);
    assert_eq!(
        seen,
        (0..summary.segments)
            .map(|k| (segment_path(&base, k), k))
            .collect::<Vec<_>>()
    );
    let whole = Recording {
        records: back.clone(),
        ..read_recording(&base).unwrap()
    };
    let mut one_csv = Vec::new();
    crate::telemetry::export_csv(&whole, &mut one_csv).unwrap();
    assert!(run_csv == one_csv, "the run's CSV differs from the whole");
    // A missing segment stops the export with its name.
    std::fs::remove_file(segment_path(&base, 1)).unwrap();
    let e = crate::telemetry::export_csv_run(&base, std::io::sink(), |_, _| {}).unwrap_err();
    assert!(
        e.to_string()
            .contains(&*segment_path(&base, 1).to_string_lossy()),
        "{e}"
    );
    assert_eq!(
        segment_path(&base, 2)
            .file_name()
            .unwrap()
            .to_string_lossy(),
        format!("{}.002.mcap", base.file_stem().unwrap().to_string_lossy())
    );
    for n in 0..summary.segments {
        let _ = std::fs::remove_file(segment_path(&base, n));
    }
}
