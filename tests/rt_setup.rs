//! `RtSetup::apply` with every step requested, in its own process (it locks
//! this test binary's memory). Whatever the machine permits, the report must
//! agree with what the kernel then says about this thread and process.

use flexlink::rt::setup::{RtSetup, RtStep, StepOutcome};

fn vm_locked_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmLck:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[test]
fn report_matches_the_kernel_state() {
    std::thread::Builder::new()
        .stack_size(4 << 20)
        .spawn(|| {
            // SAFETY: cpu_set_t is plain data, for which all zeroes is valid.
            let mut allowed: libc::cpu_set_t = unsafe { core::mem::zeroed() };
            // SAFETY: the size passed is that of `allowed`, which outlives
            // the call.
            let rc = unsafe {
                libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut allowed)
            };
            assert_eq!(rc, 0);
            let cpu = (0..1024)
                // SAFETY: reads a bit of an initialised set; c < CPU_SETSIZE.
                .find(|&c| unsafe { libc::CPU_ISSET(c, &allowed) })
                .unwrap();
            let setup = RtSetup {
                lock_memory: true,
                priority: 10,
                cpu: Some(cpu),
                require: false,
                ..RtSetup::default()
            };
            let report = setup
                .apply()
                .expect("require = false never fails on refusals");
            for f in report.failures() {
                // What the daemon would log as one warning per step.
                eprintln!("warning: {f}");
            }

            match report.outcome(RtStep::LockMemory) {
                StepOutcome::Applied => {
                    assert!(
                        vm_locked_kib().unwrap() > 0,
                        "mlockall applied but VmLck is 0"
                    );
                    assert_eq!(report.outcome(RtStep::PrefaultStack), StepOutcome::Applied);
                    assert_eq!(report.outcome(RtStep::PrefaultHeap), StepOutcome::Applied);
                }
                StepOutcome::Failed { errno } => {
                    assert!(
                        errno == libc::EPERM || errno == libc::ENOMEM,
                        "errno {errno}"
                    )
                }
                StepOutcome::Skipped => panic!("lock_memory was requested"),
            }

            // SAFETY: plain query for the calling thread.
            let policy = unsafe { libc::sched_getscheduler(0) };
            match report.outcome(RtStep::Scheduler) {
                StepOutcome::Applied => assert_eq!(policy, libc::SCHED_FIFO),
                StepOutcome::Failed { errno } => {
                    assert_eq!(errno, libc::EPERM);
                    assert_ne!(policy, libc::SCHED_FIFO);
                }
                StepOutcome::Skipped => panic!("priority was requested"),
            }

            // SAFETY: cpu_set_t is plain data, for which all zeroes is valid.
            let mut now: libc::cpu_set_t = unsafe { core::mem::zeroed() };
            // SAFETY: the size passed is that of `now`, which outlives the
            // call.
            unsafe {
                libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut now)
            };
            assert_eq!(report.outcome(RtStep::Affinity), StepOutcome::Applied);
            // SAFETY: counts the bits of an initialised set.
            assert_eq!(unsafe { libc::CPU_COUNT(&now) }, 1);

            // With require = true a refused step is an error naming it; if
            // everything was permitted, it succeeds.
            let strict = RtSetup {
                require: true,
                ..setup
            };
            match (report.failures().next(), strict.apply()) {
                (None, Ok(r)) => assert!(r.all_applied()),
                (Some(first), Err(e)) => {
                    let text = e.to_string();
                    assert!(text.contains(first.step.describe()), "{text}");
                    assert!(text.contains("rt setup is required"), "{text}");
                }
                (a, b) => panic!("soft and strict runs disagree: {a:?} vs {b:?}"),
            }
        })
        .unwrap()
        .join()
        .unwrap();
}
