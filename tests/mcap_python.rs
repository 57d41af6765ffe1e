//! A recording opens in the reference Python `mcap` reader (the library
//! Foxglove's tooling is built on), its zstd chunks decompressed, and its
//! messages decode with the generic ROS 2 decoder of `mcap-ros2-support`
//! from the `ros2msg` definitions in the file alone (as Foxglove and
//! PlotJuggler decode them), with the channels, schemas, message counts
//! and metadata that flexlink promises.
//!
//! Skips (with a note) only if `python3 -c 'import mcap, mcap_ros2'`
//! fails outside CI; CI installs both (`pip install mcap
//! mcap-ros2-support`, in .ci/run).

use std::process::Command;

use flexlink::protocol::mode;
use flexlink::telemetry::{CycleRecord, Recorder, RecordingInfo};

const SCRIPT: &str = r#"
import json, math, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

counts, encodings, cycles, meta = {}, {}, {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    stats = {summary.channels[c].topic: n
             for c, n in summary.statistics.channel_message_counts.items()}
    meta["compression"] = sorted({i.compression for i in summary.chunk_indexes})
    for schema, channel, message, body in reader.iter_decoded_messages(log_time_order=False):
        t = channel.topic
        counts[t] = counts.get(t, 0) + 1
        encodings[t] = [channel.message_encoding, schema.encoding, schema.name]
        cycles.setdefault(t, []).append(body.cycle)
        if t == "/measurement" and body.cycle == 5:
            meta["theta_5"] = body.theta
            meta["log_time_5"] = message.log_time
        if t == "/measurement" and body.cycle == 7:
            meta["force_7_is_nan"] = math.isnan(body.force)
        if t == "/measurement" and body.cycle == 250:
            meta["watchdog_trips_250"] = body.watchdog_trips
        if t == "/timing" and body.cycle == 3:
            meta["busy_ns_3"] = body.busy_ns
        if t == "/mode":
            meta.setdefault("mode_names", []).append(body.name)
    for m in reader.iter_metadata():
        meta[m.name] = sorted(m.metadata.keys())
        if m.name == "flexlink-summary":
            meta["dropped"] = m.metadata["dropped"]
print(json.dumps({"counts": counts, "stats": stats, "encodings": encodings,
                  "first_cycles": {t: c[:3] for t, c in cycles.items()},
                  "meta": meta}))
"#;

fn python_has_mcap() -> bool {
    Command::new("python3")
        .args(["-c", "import mcap, mcap_ros2"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

#[test]
fn python_mcap_reads_the_recording() {
    if !python_has_mcap() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but python3 cannot import mcap and mcap_ros2 (.ci/run installs them)"
        );
        println!(
            "SKIPPED: python3 cannot import mcap and mcap_ros2 \
             (pip install mcap mcap-ros2-support to run this test)"
        );
        return;
    }
    let path = std::env::temp_dir().join(format!("flexlink-py-{}.mcap", std::process::id()));
    let n = 300u64;
    let info = RecordingInfo {
        config_toml: flexlink_model::config::DEFAULT_TOML.into(),
        gains_toml: flexlink_model::config::DEFAULT_GAINS_TOML.into(),
        ..Default::default()
    };
    let (mut rec, mut sink) = Recorder::start(&path, &info, n as usize).unwrap();
    for c in 0..n {
        let mut r = CycleRecord {
            cycle: c,
            time_ns: 1_000_000 + c * 100_000,
            // Three mode changes: IDLE → APPROACH → CONTACT → REGULATE.
            mode: match c {
                0..100 => mode::IDLE,
                100..200 => mode::APPROACH,
                200..250 => mode::CONTACT,
                _ => mode::REGULATE,
            },
            ..Default::default()
        };
        r.measurement.theta = c as f64 * 0.01;
        r.measurement.force = if c == 7 { f64::NAN } else { 0.0 };
        r.measurement.watchdog_trips = c / 100;
        r.timing.read_ns = c;
        r.timing.write_ns = 1;
        assert!(sink.push(&r));
    }
    rec.finish().unwrap();

    let out = Command::new("python3")
        .arg("-c")
        .arg(SCRIPT)
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "python failed:\n{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("{v}");

    for t in ["/measurement", "/command", "/truth", "/timing"] {
        assert_eq!(v["counts"][t], n, "{t}");
        assert_eq!(v["stats"][t], n, "{t}");
        assert_eq!(v["first_cycles"][t], serde_json::json!([0, 1, 2]), "{t}");
        assert_eq!(v["encodings"][t][0], "cdr");
        assert_eq!(v["encodings"][t][1], "ros2msg");
    }
    assert_eq!(v["counts"]["/mode"], 4);
    assert_eq!(v["first_cycles"]["/mode"], serde_json::json!([0, 100, 200]));
    assert_eq!(
        v["meta"]["mode_names"],
        serde_json::json!(["IDLE", "APPROACH", "CONTACT", "REGULATE"])
    );
    assert_eq!(v["encodings"]["/truth"][2], "flexlink/msg/PlantTruth");
    assert_eq!(v["meta"]["compression"], serde_json::json!(["zstd"]));
    assert_eq!(v["meta"]["force_7_is_nan"], true);
    assert_eq!(v["meta"]["theta_5"], 0.05);
    assert_eq!(v["meta"]["log_time_5"], 1_500_000);
    assert_eq!(v["meta"]["watchdog_trips_250"], 2);
    assert_eq!(v["meta"]["busy_ns_3"], 4);
    assert_eq!(v["meta"]["dropped"], "0");
    let keys = &v["meta"]["flexlink"];
    assert!(
        keys.as_array().unwrap().iter().any(|k| k == "config_toml"),
        "{keys}"
    );
    assert!(
        keys.as_array().unwrap().iter().any(|k| k == "gains_toml"),
        "{keys}"
    );
    std::fs::remove_file(&path).unwrap();
}
