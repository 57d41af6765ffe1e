//! Issue 12.9: more than eight `flexlink status --watch` at once. Each
//! watcher holds one subscriber of `<p>/status`; iceoryx2's default of 8
//! made the ninth, and every later `flexlink status`, fail with
//! ExceedsMaxSupportedSubscribers. The status service now allows 64, and
//! the one after those is told why in words.

mod common;

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// Watchers beyond iceoryx2's default of 8.
const WATCHERS: usize = 10;

#[test]
fn ten_status_watchers_and_one_more_status() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &REALTIME);
    let p = prefix("watchers");
    let _plant = realtime_plant(&cfg, &p);
    let _daemon = Kid::spawn(
        Command::new(daemon())
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &p, "--no-structural"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    // The daemon checks its loop and runs its pre-flight measurement before
    // it opens the status service; a watcher started earlier is told that
    // no controller answers. Wait for one plain status first (a hang guard,
    // not a timing check).
    let start = Instant::now();
    loop {
        let o = Command::new(cli())
            .args(["status", "--json", "--prefix", &p, "--timeout-ms", "2000"])
            .stdin(Stdio::null())
            .output()
            .unwrap();
        if o.status.success() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "the daemon never answered: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // Each watcher must print a status (the first line of its JSON stream).
    let mut watchers = Vec::new();
    let (tx, rx) = std::sync::mpsc::channel();
    for i in 0..WATCHERS {
        let mut w = Kid::spawn(
            Command::new(cli())
                .args(["status", "--watch", "--json", "--prefix", &p])
                .args(["--timeout-ms", "60000"])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped()),
        );
        let out = w.0.as_mut().unwrap().stdout.take().unwrap();
        let tx = tx.clone();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = std::io::BufReader::new(out).read_line(&mut line);
            let _ = tx.send((i, line));
        });
        watchers.push(w);
    }
    let start = Instant::now();
    let mut seen = vec![false; WATCHERS];
    while seen.iter().any(|s| !s) {
        let left = Duration::from_secs(120).saturating_sub(start.elapsed());
        let Ok((i, line)) = rx.recv_timeout(left) else {
            let failed: Vec<String> = watchers
                .iter_mut()
                .zip(&seen)
                .filter(|(_, s)| !**s)
                .map(|(w, _)| {
                    let mut err = String::new();
                    if let Some(mut e) = w.0.as_mut().and_then(|c| c.stderr.take()) {
                        use std::io::Read;
                        let _ = e.read_to_string(&mut err);
                    }
                    err
                })
                .collect();
            panic!("watchers without a status: {failed:?}");
        };
        let v: serde_json::Value =
            serde_json::from_str(&line).unwrap_or_else(|e| panic!("watcher {i}: {e}: {line:?}"));
        assert!(v["mode"].is_string(), "watcher {i}: {v}");
        seen[i] = true;
    }
    // While all of them watch, one more status works.
    let o = Command::new(cli())
        .args(["status", "--json", "--prefix", &p, "--timeout-ms", "10000"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "status beside {WATCHERS} watchers: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn the_watcher_after_the_last_slot_is_told_why() {
    use flexlink::io::ipc::{
        IpcOptions, STATUS_MAX_SUBSCRIBERS, StatusPublisher, StatusSubscriber,
    };
    let o = IpcOptions::new(prefix("slots"));
    let _publisher = StatusPublisher::open(&o).unwrap();
    let subscribers: Vec<_> = (0..STATUS_MAX_SUBSCRIBERS)
        .map(|_| StatusSubscriber::open(&o).unwrap())
        .collect();
    let err = StatusSubscriber::open(&o).err().expect("no slot left");
    let text = err.to_string();
    assert!(
        text.contains(&format!("all {STATUS_MAX_SUBSCRIBERS} subscriber slots"))
            && text.contains("close one"),
        "{text}"
    );
    drop(subscribers);
    assert!(
        StatusSubscriber::open(&o).is_ok(),
        "a slot frees when a watcher goes"
    );
}
