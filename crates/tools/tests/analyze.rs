//! `flexlink analyze joint-damping` end to end: the figure files parse and
//! the JSON carries the three loci with the paper's claim.

#[test]
fn joint_damping_writes_the_figure_and_the_claim() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flexlink"))
        .args(["analyze", "joint-damping", "--json", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let loci = v["loci"].as_array().unwrap();
    assert_eq!(loci.len(), 3);
    let max = |i: usize| loci[i]["max_high_damping"].as_f64().unwrap();
    assert!(max(0) > 0.05, "K_m/K_e = 1: {}", max(0));
    assert!(max(1) < 1e-3, "K_m/K_e = 0.01: {}", max(1));
    assert!(max(2) < 1e-2, "this link: {}", max(2));
    assert!(loci[2]["stiffness_ratio"].as_f64().unwrap() < 0.05);
    for l in loci {
        assert_eq!(l["points"].as_array().unwrap().len(), 600);
    }
    let png = std::fs::File::open(dir.path().join("joint_damping.png")).unwrap();
    let info = png::Decoder::new(std::io::BufReader::new(png))
        .read_info()
        .unwrap();
    assert_eq!((info.info().width, info.info().height), (1500, 560));
    let svg = std::fs::read_to_string(dir.path().join("joint_damping.svg")).unwrap();
    roxmltree::Document::parse(&svg).unwrap();
}
