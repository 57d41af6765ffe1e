//! The kit's per-period path never allocates: 100 000 lockstep periods and
//! 2 000 real-time periods of `flexlink_driver::run`, around hardware and an
//! endpoint that do not allocate either, with a counting allocator armed
//! after a warm-up. (flexlink-plant runs the same loop around the
//! simulated plant; plant-sim's own test covers the plant.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use flexlink_driver::{Endpoint, Hardware, Pacing, RunEnd, RunSignals, Tick, Timing, run};
use flexlink_protocol::{Command, Measurement, plant_status};

std::thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}
static EVENTS: AtomicU64 = AtomicU64::new(0);

struct Counting;

fn note() {
    if ARMED.try_with(Cell::get).unwrap_or(false) {
        EVENTS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller keeps GlobalAlloc's contract, passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        // SAFETY: the caller keeps GlobalAlloc's contract, passed on unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: the caller keeps GlobalAlloc's contract, passed on unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller keeps GlobalAlloc's contract, passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// A joint that integrates its torque; finishes after `periods`.
struct Joint {
    theta: f64,
    torque: f64,
    periods: u64,
    end: u64,
}

impl Hardware for Joint {
    type Error = core::convert::Infallible;
    fn channels(&self) -> u32 {
        4
    }
    fn apply(&mut self, cmd: &Command) -> Result<(), Self::Error> {
        self.torque = cmd.torque;
        Ok(())
    }
    fn safe_state(&mut self) -> Result<(), Self::Error> {
        self.torque = 0.0;
        Ok(())
    }
    fn read(&mut self, tick: &Tick, m: &mut Measurement) -> Result<(), Self::Error> {
        self.periods += tick.periods;
        self.theta += self.torque * 1e-6 * tick.periods as f64;
        m.theta = self.theta;
        m.v_ps[..4].fill(self.theta);
        if self.periods >= self.end {
            m.status |= plant_status::FINISHED;
        }
        Ok(())
    }
}

/// A controller in one slot: answers every sample with a command (lockstep)
/// or offers a new one every period (real time); arms the counter after
/// `warmup` samples.
struct Answer {
    slot: Option<Command>,
    seq: u64,
    samples: u64,
    warmup: u64,
}

impl Endpoint for Answer {
    type Error = core::convert::Infallible;
    fn read_command(&mut self) -> Result<Option<Command>, Self::Error> {
        Ok(self.slot.take())
    }
    fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error> {
        self.samples += 1;
        if self.samples == self.warmup {
            ARMED.with(|a| a.set(true));
        }
        if m.status & plant_status::FINISHED != 0 {
            ARMED.with(|a| a.set(false));
        }
        self.seq += 1;
        self.slot = Some(Command {
            seq: self.seq,
            measurement_seq: m.seq,
            torque: 0.1,
            channels: 4,
            // Every 97th command is a safe one: both output paths run.
            enable: u32::from(!self.seq.is_multiple_of(97)),
            ..Command::default()
        });
        Ok(())
    }
}

fn periods_without_allocation(pacing: Pacing, rate_hz: f64, periods: u64) {
    // The counter itself works: an armed allocation is seen.
    ARMED.with(|a| a.set(true));
    drop(std::hint::black_box(vec![1u8; 16]));
    ARMED.with(|a| a.set(false));
    assert!(
        EVENTS.swap(0, Ordering::Relaxed) >= 2,
        "the counter does not count"
    );

    let timing = Timing::new(pacing, rate_hz, 0.005).unwrap();
    let mut hw = Joint {
        theta: 0.0,
        torque: 0.0,
        periods: 0,
        end: periods,
    };
    let mut ep = Answer {
        slot: None,
        seq: 0,
        samples: 0,
        warmup: 100,
    };
    let s = run(&mut hw, &mut ep, &timing, &RunSignals::default()).unwrap();
    ARMED.with(|a| a.set(false));
    assert_eq!(s.end, RunEnd::Finished);
    assert!(ep.samples > 100, "{} samples", ep.samples);
    let events = EVENTS.swap(0, Ordering::Relaxed);
    assert_eq!(
        events, 0,
        "{events} allocator calls in {} samples ({pacing:?})",
        ep.samples
    );
}

#[test]
fn lockstep_periods_never_allocate() {
    periods_without_allocation(Pacing::Lockstep, 10_000.0, 100_000);
}

#[test]
fn realtime_periods_never_allocate() {
    periods_without_allocation(Pacing::Realtime, 10_000.0, 2_000);
}
