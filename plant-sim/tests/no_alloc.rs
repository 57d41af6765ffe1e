//! No allocation per period: a counting global allocator watches 100 000
//! plant periods (with contact events, sensor noise, encoder quantisation,
//! the watchdog and fault injection all active) and must see zero
//! allocations, reallocations or frees on the stepping thread.

mod common;

use common::*;
use flexlink::rt::alloc::{CountingAlloc, enter_rt_section, leave_rt_section, thread_rt_counts};
use plant_sim::inject::Injection;
use plant_sim::{Plant, PlantOptions, Watch};

// The project's counting allocator (`flexlink::rt::alloc`): this thread's
// allocator calls inside its RT section are counted (a realloc as two).
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::new();

/// This thread's allocator calls (allocations and frees) in RT sections.
fn events() -> u64 {
    let (a, f) = thread_rt_counts();
    a + f
}

#[test]
fn a_period_never_allocates() {
    // The counter itself works: an armed allocation is seen.
    let before = events();
    enter_rt_section();
    let probe = std::hint::black_box(vec![1u8; 16]);
    drop(probe);
    leave_rt_section();
    assert!(
        events() - before >= 2,
        "the counting allocator is not counting"
    );

    let mut c = cfg();
    c.plant.sensors.force_noise = 0.05;
    c.plant.sensors.vps_noise = 0.01;
    c.plant.sensors.encoder_resolution = 1e-5;
    let inj: Vec<Injection> = ["force:nan@1x10", "seq:repeat@2", "vps:inf@3"]
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
    let mut plant = Plant::new(
        &c,
        &PlantOptions {
            injections: inj,
            ..PlantOptions::default()
        },
    )
    .unwrap();
    let mut ctl = TestController::new(0.11);
    let mut m = plant.initial_measurement();
    let periods = 100_000_u64;
    let mut onsets = 0;
    let mut checksum = 0.0;
    let before = events();
    enter_rt_section();
    for k in 0..periods {
        let cmd = ctl.answer(&m);
        // Realtime-style so the watchdog path runs too; every 1000th period
        // goes without a command.
        let fresh = k % 1000 != 999;
        let watch = if fresh { Watch::Heard } else { Watch::Silent };
        m = plant.step(fresh.then_some(&cmd), watch);
        onsets = m.truth.contact_onsets;
        checksum += m.truth.energy;
    }
    leave_rt_section();
    let events = events() - before;
    assert!(onsets >= 1, "the run should hit the surface");
    assert!(checksum.is_finite());
    assert!((plant.time() - 10.0).abs() < 1e-9);
    assert_eq!(events, 0, "{events} allocator calls in {periods} periods");
}
