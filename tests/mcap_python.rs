//! A recording opens in the reference Python `mcap` reader (the library
//! Foxglove's tooling is built on), with the channels, schemas, message
//! counts and metadata that flexlink promises.
//!
//! Skips (with a note) only if `python3 -c 'import mcap'` fails; CI
//! installs the package with `pip install mcap`.

use std::process::Command;

use flexlink::protocol::mode;
use flexlink::telemetry::{CycleRecord, Recorder, RecordingInfo};

const SCRIPT: &str = r#"
import json, sys
from mcap.reader import make_reader

counts, encodings, cycles, meta = {}, {}, {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    stats = {summary.channels[c].topic: n
             for c, n in summary.statistics.channel_message_counts.items()}
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        t = channel.topic
        counts[t] = counts.get(t, 0) + 1
        encodings[t] = [channel.message_encoding, schema.encoding, schema.name]
        body = json.loads(message.data)
        json.loads(schema.data)
        cycles.setdefault(t, []).append(body["cycle"])
        if t == "/measurement" and body["cycle"] == 5:
            meta["theta_5"] = body["theta"]
            meta["log_time_5"] = message.log_time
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
        .args(["-c", "import mcap"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

#[test]
fn python_mcap_reads_the_recording() {
    if !python_has_mcap() {
        println!("SKIPPED: python3 cannot import mcap (pip install mcap to run this test)");
        return;
    }
    let path = std::env::temp_dir().join(format!("flexlink-py-{}.mcap", std::process::id()));
    let n = 300u64;
    let info = RecordingInfo {
        config_toml: flexlink::config::DEFAULT_TOML.into(),
        gains_toml: flexlink::config::DEFAULT_GAINS_TOML.into(),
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
        assert_eq!(v["encodings"][t][0], "json");
        assert_eq!(v["encodings"][t][1], "jsonschema");
    }
    assert_eq!(v["counts"]["/mode"], 4);
    assert_eq!(v["first_cycles"]["/mode"], serde_json::json!([0, 100, 200]));
    assert_eq!(v["encodings"]["/truth"][2], "flexlink.PlantTruth");
    assert_eq!(v["meta"]["theta_5"], 0.05);
    assert_eq!(v["meta"]["log_time_5"], 1_500_000);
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
