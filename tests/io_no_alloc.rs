//! Proves that the per-cycle paths of both plant-link backends never
//! allocate: `read`, `write`, `read_command` and `publish`, over 100 000
//! lockstep cycles after a warm-up, with a counting global allocator.
//!
//! The allocator counts per thread (only inside a thread's RT section),
//! so other tests running in parallel cannot disturb the
//! count, and the count is of calls, not bytes: one allocation of any size
//! fails the test.

use flexlink::io::ipc::{
    IpcOptions, IpcPlantEndpoint, IpcPlantIo, StatusPublisher, StatusSubscriber,
};
use flexlink::io::{Endpoint, PlantIo, inprocess};
use flexlink::protocol::ControllerStatus;
use flexlink_conformance::{sample_command, sample_measurement};

// The project's counting allocator (counts per thread inside an RT
// section; `rt::alloc`), as flexlinkd installs it.
#[global_allocator]
static GLOBAL: flexlink::rt::alloc::CountingAlloc = flexlink::rt::alloc::CountingAlloc::new();

/// Allocations made by this thread while `f` runs.
fn allocations_in(f: impl FnOnce()) -> u64 {
    use flexlink::rt::alloc::{rt_section, thread_rt_counts};
    let (before, _) = thread_rt_counts();
    rt_section(f);
    thread_rt_counts().0 - before
}

const WARM_UP: u64 = 1_000;
const CYCLES: u64 = 100_000;

/// Lockstep cycles `first..first+n`; every tenth cycle the plant publishes
/// twice, so the newest-wins drain runs too. Checks that each read returns
/// the newest sample, so the loop cannot pass by doing nothing.
fn cycles<C: PlantIo, P: Endpoint>(c: &mut C, p: &mut P, first: u64, n: u64) {
    for k in first..first + n {
        if k % 10 == 0 {
            p.publish(&sample_measurement(k * 2)).unwrap();
        }
        p.publish(&sample_measurement(k * 2 + 1)).unwrap();
        let m = c.read().unwrap();
        assert_eq!(m.map(|m| m.seq), Some(k * 2 + 1), "cycle {k}: measurement");
        assert!(c.read().unwrap().is_none(), "cycle {k}: drained");
        let mut cmd = sample_command(k);
        cmd.measurement_seq = k * 2 + 1;
        c.write(&cmd).unwrap();
        let got = p.read_command().unwrap();
        assert_eq!(got.map(|c| c.seq), Some(k), "cycle {k}: command");
        assert!(p.read_command().unwrap().is_none(), "cycle {k}: drained");
    }
}

fn assert_no_allocations<C: PlantIo, P: Endpoint>(backend: &str, c: &mut C, p: &mut P) {
    cycles(c, p, 1, WARM_UP);
    let n = allocations_in(|| cycles(c, p, 1 + WARM_UP, CYCLES));
    assert_eq!(
        n, 0,
        "{backend}: {n} allocations in {CYCLES} cycles after warm-up (expected 0)"
    );
}

#[test]
fn counting_allocator_counts() {
    // Guard against a test that cannot fail: an allocation is seen.
    let n = allocations_in(|| {
        std::hint::black_box(vec![0u8; 16]);
    });
    assert_eq!(n, 1);
}

#[test]
fn inprocess_cycles_do_not_allocate() {
    let (mut c, mut p) = inprocess::pair();
    assert_no_allocations("inprocess", &mut c, &mut p);
}

#[test]
fn ipc_cycles_do_not_allocate() {
    let o = IpcOptions::new(format!("fltest/{}/noalloc", std::process::id()));
    let mut c = IpcPlantIo::open(&o).unwrap();
    let mut p = IpcPlantEndpoint::open(&o).unwrap();
    assert_no_allocations("ipc", &mut c, &mut p);
}

#[test]
fn status_publish_does_not_allocate() {
    let o = IpcOptions::new(format!("fltest/{}/noalloc-status", std::process::id()));
    let mut publisher = StatusPublisher::open(&o).unwrap();
    let mut sub = StatusSubscriber::open(&o).unwrap();
    let mut status = ControllerStatus::default();
    let mut run = |from: u64, n: u64| {
        for k in from..from + n {
            status.seq = k;
            publisher.publish(&status).unwrap();
            assert_eq!(sub.latest().unwrap().map(|s| s.seq), Some(k), "status {k}");
        }
    };
    run(1, WARM_UP);
    let n = allocations_in(|| run(1 + WARM_UP, CYCLES));
    assert_eq!(
        n, 0,
        "status: {n} allocations in {CYCLES} publishes after warm-up"
    );
}
