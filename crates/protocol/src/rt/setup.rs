//! Real-time set-up of the calling thread: memory locking, prefaulting,
//! `SCHED_FIFO` and CPU affinity.
//!
//! A page fault costs microseconds to milliseconds, a preemption by a
//! normal task more; both are removed before the loop starts. The steps,
//! in order:
//!
//! 1. **Heap policy** (glibc only): `mallopt(M_TRIM_THRESHOLD, -1)` stops
//!    `free` from returning heap memory to the kernel, and
//!    `mallopt(M_MMAP_MAX, 0)` makes large blocks come from the (locked,
//!    reused) heap instead of fresh `mmap`s. Without this, memory freed at
//!    start-up would be unmapped and fault again on reuse.
//! 2. **`mlockall(MCL_CURRENT | MCL_FUTURE)`**: every page, present and
//!    future, stays resident.
//! 3. **Heap prefault**: allocate a block, touch one byte per page, free it.
//!    With step 1 the pages stay in the heap, resident and locked, for the
//!    allocations made after start-up (there should be none in the cycle,
//!    but the non-RT threads share the heap).
//! 4. **Stack prefault**: touch [`RtSetup::stack_prefault_bytes`] of this
//!    thread's stack, so the deepest cycle never faults. The thread must
//!    have been spawned with a stack at least that large plus margin
//!    (Rust's default 2 MiB is enough for the default 512 KiB).
//! 5. **CPU affinity** (`sched_setaffinity` for this thread) if a CPU is
//!    given.
//! 6. **`SCHED_FIFO`** at the priority, via `pthread_setschedparam` on this
//!    thread.
//!
//! Only the calling thread's scheduling and affinity change (threads spawned
//! *from* it inherit them, so spawn helper threads first). Containers and CI
//! usually refuse steps 2, 5 or 6 (`EPERM`, or `ENOMEM` for a small
//! `RLIMIT_MEMLOCK`). With `require = false` each refusal is reported in the
//! [`RtReport`] and the caller logs one warning per failed step; with
//! `require = true` the first refusal is an [`RtSetupError`] naming the step
//! and the errno text.
//!
//! This is the one implementation: `flexlinkd` (through `flexlink::rt`),
//! the simulator and the driver kit (`flexlink-driver`'s `DriverConfig::with_rt`, and
//! through it the C driver library) all call it, so a driver gets the same
//! set-up and the same warnings as the controller. It lives in the protocol
//! crate because a driver links only this crate and the kit; it needs
//! nothing beyond `libc`.

/// Default stack prefault [bytes].
pub const DEFAULT_STACK_PREFAULT: usize = 512 * 1024;
/// Default heap prefault [bytes].
pub const DEFAULT_HEAP_PREFAULT: usize = 8 * 1024 * 1024;

/// What to set up on the RT thread.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtSetup {
    /// Lock memory and prefault heap and stack (steps 1–4).
    pub lock_memory: bool,
    /// `SCHED_FIFO` priority, 1..=99; 0 leaves the scheduler alone.
    pub priority: i32,
    /// The CPU to pin the thread to, or `None`.
    pub cpu: Option<usize>,
    /// Treat any refused step as an error instead of a warning.
    pub require: bool,
    /// Stack to touch in step 4 [bytes].
    pub stack_prefault_bytes: usize,
    /// Heap block to touch in step 3 [bytes].
    pub heap_prefault_bytes: usize,
}

impl Default for RtSetup {
    /// Nothing requested: every step is skipped.
    fn default() -> Self {
        Self {
            lock_memory: false,
            priority: 0,
            cpu: None,
            require: false,
            stack_prefault_bytes: DEFAULT_STACK_PREFAULT,
            heap_prefault_bytes: DEFAULT_HEAP_PREFAULT,
        }
    }
}

/// The set-up steps, in the order [`RtSetup::apply`] runs them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtStep {
    /// `mallopt`: no heap trimming, no mmap for large blocks.
    HeapPolicy,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    LockMemory,
    /// Touch and free a heap block.
    PrefaultHeap,
    /// Touch the stack.
    PrefaultStack,
    /// `sched_setaffinity` on this thread.
    Affinity,
    /// `pthread_setschedparam(SCHED_FIFO)` on this thread.
    Scheduler,
}

impl RtStep {
    /// All steps, in order.
    pub const ALL: [RtStep; 6] = [
        RtStep::HeapPolicy,
        RtStep::LockMemory,
        RtStep::PrefaultHeap,
        RtStep::PrefaultStack,
        RtStep::Affinity,
        RtStep::Scheduler,
    ];

    /// A short description naming the system call.
    pub fn describe(self) -> &'static str {
        match self {
            Self::HeapPolicy => "heap policy (mallopt M_TRIM_THRESHOLD/M_MMAP_MAX)",
            Self::LockMemory => "memory lock (mlockall MCL_CURRENT|MCL_FUTURE)",
            Self::PrefaultHeap => "heap prefault",
            Self::PrefaultStack => "stack prefault",
            Self::Affinity => "CPU affinity (sched_setaffinity)",
            Self::Scheduler => "SCHED_FIFO (pthread_setschedparam)",
        }
    }
}

impl core::fmt::Display for RtStep {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.describe())
    }
}

/// The outcome of one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// Not requested (or not applicable, e.g. `mallopt` outside glibc).
    Skipped,
    /// Done.
    Applied,
    /// Refused by the system with this errno.
    Failed {
        /// The errno (e.g. `libc::EPERM`).
        errno: i32,
    },
}

/// The outcome of every step of [`RtSetup::apply`], in [`RtStep::ALL`] order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtReport {
    /// One outcome per step.
    pub steps: [(RtStep, StepOutcome); 6],
}

impl RtReport {
    fn new() -> Self {
        Self {
            steps: RtStep::ALL.map(|s| (s, StepOutcome::Skipped)),
        }
    }

    fn set(&mut self, step: RtStep, outcome: StepOutcome) {
        for s in &mut self.steps {
            if s.0 == step {
                s.1 = outcome;
            }
        }
    }

    /// The outcome of one step.
    pub fn outcome(&self, step: RtStep) -> StepOutcome {
        self.steps
            .iter()
            .find(|s| s.0 == step)
            .map_or(StepOutcome::Skipped, |s| s.1)
    }

    /// The failed steps with their errno, for one warning each.
    pub fn failures(&self) -> impl Iterator<Item = StepFailure> + '_ {
        self.steps.iter().filter_map(|&(step, o)| match o {
            StepOutcome::Failed { errno } => Some(StepFailure { step, errno }),
            _ => None,
        })
    }

    /// Whether every requested step was applied.
    pub fn all_applied(&self) -> bool {
        self.failures().next().is_none()
    }
}

/// A refused step; its `Display` is the warning (or error) text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepFailure {
    /// The step.
    pub step: RtStep,
    /// The errno.
    pub errno: i32,
}

impl core::fmt::Display for StepFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} refused: {} (expected success; running without it)",
            self.step,
            std::io::Error::from_raw_os_error(self.errno)
        )
    }
}

/// Why [`RtSetup::apply`] failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtSetupError {
    /// `require = true` and a step was refused.
    Refused {
        /// The step.
        step: RtStep,
        /// The errno.
        errno: i32,
    },
    /// The priority is outside the `SCHED_FIFO` range.
    InvalidPriority {
        /// The priority asked for.
        priority: i32,
        /// The lowest allowed.
        min: i32,
        /// The highest allowed.
        max: i32,
    },
    /// The CPU index does not fit a `cpu_set_t`.
    InvalidCpu {
        /// The CPU asked for.
        cpu: usize,
        /// The number of CPUs a `cpu_set_t` holds.
        limit: usize,
    },
}

impl core::fmt::Display for RtSetupError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::Refused { step, errno } => write!(
                f,
                "{step} refused: {} (rt setup is required)",
                std::io::Error::from_raw_os_error(errno)
            ),
            Self::InvalidPriority { priority, min, max } => write!(
                f,
                "rt.priority = {priority}: expected 0 (no SCHED_FIFO) or {min}..={max}"
            ),
            Self::InvalidCpu { cpu, limit } => {
                write!(f, "rt.cpu = {cpu}: expected < {limit}")
            }
        }
    }
}

impl std::error::Error for RtSetupError {}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

impl RtSetup {
    /// Checks the parameters without changing anything: the priority is 0
    /// or within `SCHED_FIFO`'s range, the CPU fits a `cpu_set_t`.
    pub fn validate(&self) -> Result<(), RtSetupError> {
        if self.priority != 0 {
            // SAFETY: plain queries.
            let (min, max) = unsafe {
                (
                    libc::sched_get_priority_min(libc::SCHED_FIFO),
                    libc::sched_get_priority_max(libc::SCHED_FIFO),
                )
            };
            if self.priority < min || self.priority > max {
                return Err(RtSetupError::InvalidPriority {
                    priority: self.priority,
                    min,
                    max,
                });
            }
        }
        let cpu_limit = 8 * core::mem::size_of::<libc::cpu_set_t>();
        if let Some(cpu) = self.cpu
            && cpu >= cpu_limit
        {
            return Err(RtSetupError::InvalidCpu {
                cpu,
                limit: cpu_limit,
            });
        }
        Ok(())
    }

    /// Applies the set-up to the calling thread; see the module docs for the
    /// steps. Call it on the RT thread itself, before the loop.
    ///
    /// Returns the per-step report; with `require = true` the first refused
    /// step is an error instead. Invalid parameters are an error either way,
    /// and are checked before anything changes.
    pub fn apply(&self) -> Result<RtReport, RtSetupError> {
        self.validate()?;
        let mut report = RtReport::new();
        let mut record = |step: RtStep, outcome: StepOutcome| -> Result<(), RtSetupError> {
            report.set(step, outcome);
            match outcome {
                StepOutcome::Failed { errno } if self.require => {
                    Err(RtSetupError::Refused { step, errno })
                }
                _ => Ok(()),
            }
        };

        if self.lock_memory {
            record(RtStep::HeapPolicy, heap_policy())?;
            // SAFETY: no pointers involved.
            let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
            record(
                RtStep::LockMemory,
                if rc == 0 {
                    StepOutcome::Applied
                } else {
                    StepOutcome::Failed { errno: errno() }
                },
            )?;
            prefault_heap(self.heap_prefault_bytes);
            record(RtStep::PrefaultHeap, StepOutcome::Applied)?;
            prefault_stack(self.stack_prefault_bytes);
            record(RtStep::PrefaultStack, StepOutcome::Applied)?;
        }

        if let Some(cpu) = self.cpu {
            // SAFETY: cpu_set_t is plain data; CPU_SET is bounds-checked
            // above; pid 0 is the calling thread.
            let rc = unsafe {
                let mut set: libc::cpu_set_t = core::mem::zeroed();
                libc::CPU_ZERO(&mut set);
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            record(
                RtStep::Affinity,
                if rc == 0 {
                    StepOutcome::Applied
                } else {
                    StepOutcome::Failed { errno: errno() }
                },
            )?;
        }

        if self.priority != 0 {
            let param = libc::sched_param {
                sched_priority: self.priority,
            };
            // SAFETY: valid param; pthread_self is the calling thread.
            // pthread_setschedparam returns the error number.
            let rc = unsafe {
                libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param)
            };
            record(
                RtStep::Scheduler,
                if rc == 0 {
                    StepOutcome::Applied
                } else {
                    StepOutcome::Failed { errno: rc }
                },
            )?;
        }
        Ok(report)
    }
}

#[cfg(target_env = "gnu")]
fn heap_policy() -> StepOutcome {
    // SAFETY: mallopt takes plain integers.
    let ok = unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, -1) == 1 && libc::mallopt(libc::M_MMAP_MAX, 0) == 1
    };
    if ok {
        StepOutcome::Applied
    } else {
        // mallopt does not set errno; EINVAL is the only documented cause.
        StepOutcome::Failed {
            errno: libc::EINVAL,
        }
    }
}

#[cfg(not(target_env = "gnu"))]
fn heap_policy() -> StepOutcome {
    StepOutcome::Skipped
}

const PAGE: usize = 4096;

fn prefault_heap(bytes: usize) {
    if bytes == 0 {
        return;
    }
    let mut block = vec![0u8; bytes];
    // calloc may hand out untouched zero pages: write one byte per page.
    for i in (0..bytes).step_by(PAGE) {
        // SAFETY: i < bytes; volatile so the writes are not elided.
        unsafe { core::ptr::write_volatile(block.as_mut_ptr().add(i), 1) };
    }
    drop(core::hint::black_box(block));
}

/// Touches `bytes` of stack below the caller's frame, one page at a time.
#[inline(never)]
fn prefault_stack(bytes: usize) {
    // A fixed-size frame per call; recurse until `bytes` are covered.
    const CHUNK: usize = 64 * 1024;
    #[inline(never)]
    fn touch(remaining: usize) {
        let mut buf = [0u8; CHUNK];
        for i in (0..CHUNK).step_by(PAGE) {
            // SAFETY: in bounds; volatile so the frame is really written.
            unsafe { core::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
        }
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
        // Used after the recursive call, so the frame stays live under it
        // (no tail call can reuse it).
        core::hint::black_box(&buf);
    }
    if bytes > 0 {
        touch(bytes);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_requested_skips_everything() {
        let r = RtSetup::default().apply().unwrap();
        assert!(r.steps.iter().all(|s| s.1 == StepOutcome::Skipped));
        assert!(r.all_applied());
    }

    #[test]
    fn invalid_parameters_are_errors_before_any_change() {
        let e = RtSetup {
            priority: 150,
            ..RtSetup::default()
        }
        .apply()
        .unwrap_err();
        assert!(matches!(
            e,
            RtSetupError::InvalidPriority { priority: 150, .. }
        ));
        assert!(
            e.to_string().starts_with("rt.priority = 150: expected"),
            "{e}"
        );
        let e = RtSetup {
            cpu: Some(1 << 20),
            ..RtSetup::default()
        }
        .apply()
        .unwrap_err();
        assert!(matches!(e, RtSetupError::InvalidCpu { .. }), "{e}");
    }

    #[test]
    fn affinity_to_an_allowed_cpu_applies_on_this_thread_only() {
        std::thread::spawn(|| {
            // SAFETY: cpu_set_t is plain data, for which all zeroes is valid.
            let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
            // SAFETY: the size passed is that of `set`, which outlives the call.
            let rc = unsafe {
                libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set)
            };
            assert_eq!(rc, 0);
            let cpu = (0..1024)
                // SAFETY: reads a bit of an initialised set; c < CPU_SETSIZE.
                .find(|&c| unsafe { libc::CPU_ISSET(c, &set) })
                .unwrap();
            let r = RtSetup {
                cpu: Some(cpu),
                require: true,
                ..RtSetup::default()
            }
            .apply()
            .unwrap();
            assert_eq!(r.outcome(RtStep::Affinity), StepOutcome::Applied);
            // SAFETY: cpu_set_t is plain data, for which all zeroes is valid.
            let mut now: libc::cpu_set_t = unsafe { core::mem::zeroed() };
            // SAFETY: the size passed is that of `now`, which outlives the
            // calls; the macros read bits of that initialised set.
            unsafe {
                libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut now);
                assert_eq!(libc::CPU_COUNT(&now), 1);
                assert!(libc::CPU_ISSET(cpu, &now));
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_cpu_outside_the_allowed_set_is_reported_or_required() {
        std::thread::spawn(|| {
            // CPU 1000 fits a cpu_set_t but does not exist: EINVAL.
            let soft = RtSetup {
                cpu: Some(1000),
                ..RtSetup::default()
            };
            let r = soft.apply().unwrap();
            assert_eq!(
                r.outcome(RtStep::Affinity),
                StepOutcome::Failed {
                    errno: libc::EINVAL
                }
            );
            let f: Vec<StepFailure> = r.failures().collect();
            assert_eq!(f.len(), 1);
            assert!(
                f[0].to_string()
                    .starts_with("CPU affinity (sched_setaffinity) refused: Invalid argument"),
                "{}",
                f[0]
            );
            let hard = RtSetup {
                require: true,
                ..soft
            };
            let e = hard.apply().unwrap_err();
            assert_eq!(
                e,
                RtSetupError::Refused {
                    step: RtStep::Affinity,
                    errno: libc::EINVAL
                }
            );
            assert!(e.to_string().contains("Invalid argument"), "{e}");
        })
        .join()
        .unwrap();
    }
}
