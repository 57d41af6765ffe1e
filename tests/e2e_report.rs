//! The demo's report end to end: every figure exists and parses, and
//! report.md holds exactly the metrics the demo printed.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

#[test]
fn demo_report_files_parse_and_match_the_printed_metrics() {
    let dir = tempfile::tempdir().unwrap();
    // A short run (1 s, contact at 0.6 s) keeps the test quick.
    let cfg = config_with(dir.path(), &[("scenario.duration", "1.0")]);
    let out = dir.path().join("out");
    plant();
    let o = Kid::spawn(
        Command::new(cli())
            .args(["demo", "--no-build", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_output(Duration::from_secs(600));
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("report written to"), "{stderr}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    // The table the demo printed is in report.md, to the character.
    let table: String = stdout
        .lines()
        .filter(|l| l.starts_with('|'))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(
        table.lines().count() >= 8,
        "no metrics table printed: {stdout}"
    );
    assert!(
        report.contains(&table),
        "report.md lacks the printed table:\n{table}\n---\n{report}"
    );
    for label in [
        "without structural control",
        "paper (Eq. 9 + Eq. 10)",
        "flexlink",
    ] {
        assert!(report.contains(label), "{label} missing from report.md");
    }
    for name in [
        "tip_displacement",
        "contact_force",
        "piezo_voltage",
        "modes",
        "timing",
    ] {
        let png = std::fs::read(out.join(format!("{name}.png"))).unwrap();
        let (w, h) = png_size(&png);
        assert!(w >= 800 && h >= 500, "{name}.png is {w}x{h}");
        let svg = std::fs::read_to_string(out.join(format!("{name}.svg"))).unwrap();
        roxmltree::Document::parse(&svg)
            .unwrap_or_else(|e| panic!("{name}.svg is not well-formed XML: {e}"));
        assert!(
            report.contains(&format!("{name}.png")) || report.contains(&format!("{name}.svg")),
            "{name} not linked"
        );
    }
    // And `flexlink report` over the same recordings gives the same table.
    let again = dir.path().join("again");
    let r = Command::new(cli())
        .arg("report")
        .arg(out.join("without.mcap"))
        .arg(out.join("paper.mcap"))
        .arg(out.join("flexlink.mcap"))
        .arg("--out")
        .arg(&again)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let table2: String = String::from_utf8_lossy(&r.stdout)
        .lines()
        .filter(|l| l.starts_with('|'))
        .collect::<Vec<_>>()
        .join("\n");
    assert_eq!(table, table2);
}
