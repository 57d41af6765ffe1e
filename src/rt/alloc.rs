//! A counting global allocator that makes "no allocation in the cycle"
//! checkable (STYLE.md §5).
//!
//! [`CountingAlloc`] forwards to the system allocator and counts every
//! allocation and free in process-wide relaxed atomics. Each thread carries
//! an "RT section" flag ([`enter_rt_section`] / [`leave_rt_section`]); the
//! control loop sets it around the work of one cycle. Any allocator call
//! made by a thread inside its RT section is counted in [`rt_counts`]
//! (process-wide) and [`thread_rt_counts`] (that thread), so a test can
//! assert that many cycles allocated nothing. With strict mode
//! armed ([`set_strict`], the daemon's `--strict-rt`), such a call instead
//! writes a fixed message to stderr with `libc::write` — no formatting, no
//! allocation, since the allocator is the one thing that cannot be used
//! here — and aborts the process, so the offending stack shows in a core
//! dump or debugger.
//!
//! Frees count as RT violations too: `free` takes the same allocator locks
//! as `malloc` and can return memory to the kernel, so it is no more
//! real-time safe.
//!
//! A binary (or test binary) opts in with
//! `#[global_allocator] static A: CountingAlloc = CountingAlloc::new();`.
//! Without that, the counters stay at zero and [`installed`] is `false`.

use core::alloc::{GlobalAlloc, Layout};
use core::cell::Cell;
use core::sync::atomic::{AtomicBool, AtomicU64, Ordering};

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static FREES: AtomicU64 = AtomicU64::new(0);
static RT_ALLOCS: AtomicU64 = AtomicU64::new(0);
static RT_FREES: AtomicU64 = AtomicU64::new(0);
static STRICT: AtomicBool = AtomicBool::new(false);
static INSTALLED: AtomicBool = AtomicBool::new(false);

thread_local! {
    // Const-initialised `Cell<bool>` has no destructor and needs no lazy
    // initialisation, so reading it from inside the allocator never
    // allocates or recurses.
    static IN_RT: Cell<bool> = const { Cell::new(false) };
    // This thread's RT-section (allocations, frees); same properties.
    static THREAD_RT: Cell<(u64, u64)> = const { Cell::new((0, 0)) };
}

/// The message written to stderr before a strict-mode abort on allocation.
pub const ALLOC_ABORT_MESSAGE: &str =
    "flexlink: FATAL: heap allocation inside an RT section (strict RT mode); aborting\n";
/// The message written to stderr before a strict-mode abort on a free.
pub const FREE_ABORT_MESSAGE: &str =
    "flexlink: FATAL: heap free inside an RT section (strict RT mode); aborting\n";

/// A global allocator that counts allocations and frees and polices RT
/// sections; it forwards the work to [`std::alloc::System`].
#[derive(Debug, Default)]
pub struct CountingAlloc {
    _private: (),
}

impl CountingAlloc {
    /// The allocator, for `#[global_allocator]`.
    pub const fn new() -> Self {
        Self { _private: () }
    }
}

#[inline]
fn in_rt() -> bool {
    // During thread teardown the slot may be gone: treat as outside.
    IN_RT.try_with(Cell::get).unwrap_or(false)
}

#[cold]
fn die(message: &str) -> ! {
    // SAFETY: writing a valid buffer to fd 2; abort never returns.
    unsafe {
        libc::write(libc::STDERR_FILENO, message.as_ptr().cast(), message.len());
        libc::abort()
    }
}

#[inline]
fn on_alloc() {
    ALLOCS.fetch_add(1, Ordering::Relaxed);
    if !INSTALLED.load(Ordering::Relaxed) {
        INSTALLED.store(true, Ordering::Relaxed);
    }
    if in_rt() {
        RT_ALLOCS.fetch_add(1, Ordering::Relaxed);
        let _ = THREAD_RT.try_with(|c| {
            let (a, f) = c.get();
            c.set((a + 1, f));
        });
        if STRICT.load(Ordering::Relaxed) {
            die(ALLOC_ABORT_MESSAGE);
        }
    }
}

#[inline]
fn on_free() {
    FREES.fetch_add(1, Ordering::Relaxed);
    if in_rt() {
        RT_FREES.fetch_add(1, Ordering::Relaxed);
        let _ = THREAD_RT.try_with(|c| {
            let (a, f) = c.get();
            c.set((a, f + 1));
        });
        if STRICT.load(Ordering::Relaxed) {
            die(FREE_ABORT_MESSAGE);
        }
    }
}

// SAFETY: every call is forwarded unchanged to `System`, which upholds the
// GlobalAlloc contract; the bookkeeping touches only atomics and a
// const-initialised thread-local, and never allocates.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        on_alloc();
        // SAFETY: forwarded with the caller's layout.
        unsafe { std::alloc::System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        on_alloc();
        // SAFETY: forwarded with the caller's layout.
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        on_free();
        // SAFETY: `ptr` came from `System` with this layout.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // A reallocation is an allocation and a free.
        on_alloc();
        on_free();
        // SAFETY: forwarded unchanged.
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

/// Marks the calling thread as inside an RT section.
#[inline]
pub fn enter_rt_section() {
    IN_RT.with(|f| f.set(true));
}

/// Marks the calling thread as outside an RT section.
#[inline]
pub fn leave_rt_section() {
    IN_RT.with(|f| f.set(false));
}

/// Whether the calling thread is inside an RT section.
#[inline]
pub fn in_rt_section() -> bool {
    in_rt()
}

/// Runs `f` inside an RT section, restoring the previous state afterwards
/// (also if `f` panics — though the unwinding itself allocates and would
/// abort in strict mode).
pub fn rt_section<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            IN_RT.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(IN_RT.with(|c| c.replace(true)));
    f()
}

/// Arms (`true`) or disarms strict mode process-wide: when armed, any
/// allocator call from a thread inside its RT section aborts the process.
pub fn set_strict(on: bool) {
    STRICT.store(on, Ordering::SeqCst);
}

/// Whether strict mode is armed.
pub fn strict() -> bool {
    STRICT.load(Ordering::SeqCst)
}

/// Process-wide `(allocations, frees)` since start; a `realloc` counts as
/// one of each. Both stay 0 unless [`CountingAlloc`] is the global allocator.
pub fn counts() -> (u64, u64) {
    (
        ALLOCS.load(Ordering::Relaxed),
        FREES.load(Ordering::Relaxed),
    )
}

/// Process-wide `(allocations, frees)` made by threads inside an RT section.
pub fn rt_counts() -> (u64, u64) {
    (
        RT_ALLOCS.load(Ordering::Relaxed),
        RT_FREES.load(Ordering::Relaxed),
    )
}

/// The calling thread's `(allocations, frees)` made inside its RT
/// sections; unaffected by other threads, so a test can check one loop
/// while others run.
pub fn thread_rt_counts() -> (u64, u64) {
    THREAD_RT.with(Cell::get)
}

/// Whether [`CountingAlloc`] is the global allocator of this process (it has
/// served at least one allocation, which any Rust program does before
/// `main`).
pub fn installed() -> bool {
    INSTALLED.load(Ordering::Relaxed)
}
