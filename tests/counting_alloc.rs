//! The counting allocator and the "no allocation in the RT section" checks.
//!
//! This binary installs `CountingAlloc` as its global allocator. The strict
//! mode abort is verified by re-running this test binary as a child process
//! (selected by an environment variable) and checking how it died.

use std::process::Command;

use flexlink::protocol::clock::Wake;
use flexlink::protocol::{Command as WireCommand, Measurement};
use flexlink::rt::alloc::{self, CountingAlloc};
use flexlink::rt::events::event_queue;
use flexlink::rt::stats::{PhaseTimes, RtStats};
use flexlink::telemetry::{CycleRecord, Recorder, RecordingInfo};

#[global_allocator]
static A: CountingAlloc = CountingAlloc::new();

const CHILD_ENV: &str = "FLEXLINK_ALLOC_CHILD";

#[test]
fn counts_go_up_with_a_vec() {
    assert!(alloc::installed());
    let (a0, f0) = alloc::counts();
    let v: Vec<u64> = Vec::with_capacity(1000);
    let (a1, _) = alloc::counts();
    assert!(a1 > a0, "allocation not counted: {a0} -> {a1}");
    drop(std::hint::black_box(v));
    let (_, f1) = alloc::counts();
    assert!(f1 > f0, "free not counted: {f0} -> {f1}");
}

#[test]
fn rt_section_counts_allocations_of_this_thread_only() {
    // Not strict: the RT section only counts.
    let (g0, _) = alloc::rt_counts();
    let (t0, tf0) = alloc::thread_rt_counts();
    let v = alloc::rt_section(|| {
        assert!(alloc::in_rt_section());
        std::hint::black_box(vec![1u8; 64])
    });
    assert!(!alloc::in_rt_section());
    let (g1, _) = alloc::rt_counts();
    let (t1, tf1) = alloc::thread_rt_counts();
    assert!(g1 > g0, "RT allocation not counted process-wide");
    assert_eq!((t1 - t0, tf1 - tf0), (1, 0));
    // Outside the section nothing is an RT allocation or free.
    drop(v);
    drop(std::hint::black_box(vec![0u8; 64]));
    assert_eq!(alloc::thread_rt_counts(), (t1, tf1));
    // Another thread's RT section does not show in this thread's counts.
    std::thread::spawn(|| alloc::rt_section(|| drop(std::hint::black_box(vec![0u8; 8]))))
        .join()
        .unwrap();
    assert_eq!(alloc::thread_rt_counts(), (t1, tf1));
}

/// One cycle's worth of the RT-side pieces, run many times inside an RT
/// section: the recorder sink, the event queue, the statistics. None of
/// them may touch the allocator. (copper-rs keeps the same test.)
#[test]
fn rt_pieces_never_allocate() {
    let path = std::env::temp_dir().join(format!("flexlink-alloc-{}.mcap", std::process::id()));
    let (mut recorder, mut sink) = Recorder::start(&path, &RecordingInfo::default(), 256).unwrap();
    let (mut events, _rx) = event_queue::<flexlink::runtime::LoopEvent>(16);
    let mut stats = RtStats::new(100_000);
    let mut status = flexlink::protocol::ControllerStatus::default();

    // Other tests of this binary run in parallel (one of them allocates in
    // its RT section on purpose): check this thread's counters.
    let (r0, f0) = alloc::thread_rt_counts();
    alloc::enter_rt_section();
    for cycle in 0..20_000u64 {
        let tick = Wake {
            cycle,
            planned_ns: cycle * 100_000,
            woke_ns: cycle * 100_000 + 3_000 + (cycle % 97) * 50,
            latency_ns: 3_000 + (cycle % 97) * 50,
            missed: u64::from(cycle % 5_000 == 4_999),
        };
        stats.record_tick(&tick);
        stats.record_phases(&PhaseTimes {
            read_ns: 1_000,
            compute_ns: 10_000 + cycle % 1000,
            write_ns: 2_000,
        });
        if tick.missed > 0 {
            events.overrun(cycle, tick.missed);
        }
        // Overflows the queue: drops, no alloc.
        events.event(
            cycle,
            flexlink::runtime::LoopEvent::EventsLost { count: cycle },
        );
        let rec = CycleRecord {
            cycle,
            time_ns: tick.woke_ns,
            measurement: Measurement {
                seq: cycle + 1,
                theta: cycle as f64 * 1e-6,
                ..Default::default()
            },
            command: WireCommand {
                seq: cycle + 1,
                ..Default::default()
            },
            ..Default::default()
        };
        sink.push(&rec); // full ring drops, no alloc
        if cycle % 1000 == 0 {
            stats.fill_status(&mut status); // status rate
        }
        let _ = flexlink::protocol::clock::now_ns();
    }
    alloc::leave_rt_section();
    let (r1, f1) = alloc::thread_rt_counts();
    assert_eq!(
        (r1 - r0, f1 - f0),
        (0, 0),
        "allocator used inside the RT section"
    );
    assert_eq!(stats.ticks(), 20_000);
    assert!(events.dropped() > 0);
    assert_eq!(status.cycles, 19_001);

    recorder.finish().unwrap();
    std::fs::remove_file(&path).unwrap();
}

/// Run only as the child of `strict_mode_aborts_with_message`: allocates
/// inside an armed RT section, which must abort the process.
#[test]
fn strict_child() {
    let Ok(what) = std::env::var(CHILD_ENV) else {
        return; // not the child: nothing to do
    };
    alloc::set_strict(true);
    // Allowed: outside the RT section, strict mode does nothing.
    drop(std::hint::black_box(vec![0u8; 16]));
    let keep = if what == "free" {
        Some(std::hint::black_box(vec![0u8; 16]))
    } else {
        None
    };
    alloc::enter_rt_section();
    match keep {
        Some(v) => drop(v),
        None => drop(std::hint::black_box(vec![0u8; 16])),
    }
    alloc::leave_rt_section();
    // Reaching here means strict mode did not abort.
    println!("CHILD-SURVIVED");
}

fn run_child(what: &str) -> std::process::Output {
    Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "strict_child", "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, what)
        .output()
        .unwrap()
}

#[test]
fn strict_mode_aborts_with_message() {
    use std::os::unix::process::ExitStatusExt;
    for (what, message) in [
        ("alloc", alloc::ALLOC_ABORT_MESSAGE),
        ("free", alloc::FREE_ABORT_MESSAGE),
    ] {
        let out = run_child(what);
        let stderr = String::from_utf8_lossy(&out.stderr);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            out.status.signal(),
            Some(libc::SIGABRT),
            "{what}: child status {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}",
            out.status
        );
        assert!(
            stderr.contains(message.trim_end()),
            "{what}: stderr:\n{stderr}"
        );
        assert!(!stdout.contains("CHILD-SURVIVED"));
    }
}
