//! No allocation per period: a counting global allocator watches 100 000
//! plant periods (with contact events, sensor noise, encoder quantisation,
//! the watchdog and fault injection all active) and must see zero
//! allocations, reallocations or frees on the stepping thread.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use common::*;
use plant_sim::inject::Injection;
use plant_sim::{Plant, PlantOptions, Watch};

struct Counting;

static EVENTS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if ARMED.with(Cell::get) {
        EVENTS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_period_never_allocates() {
    // The counter itself works: an armed allocation is seen.
    ARMED.with(|a| a.set(true));
    let probe = std::hint::black_box(vec![1u8; 16]);
    drop(probe);
    ARMED.with(|a| a.set(false));
    assert!(
        EVENTS.swap(0, Ordering::Relaxed) >= 2,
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
    ARMED.with(|a| a.set(true));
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
    ARMED.with(|a| a.set(false));
    let events = EVENTS.load(Ordering::Relaxed);
    assert!(onsets >= 1, "the run should hit the surface");
    assert!(checksum.is_finite());
    assert!((plant.time() - 10.0).abs() < 1e-9);
    assert_eq!(events, 0, "{events} allocator calls in {periods} periods");
}
