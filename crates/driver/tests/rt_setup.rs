//! The kit's real-time set-up (`DriverConfig::with_rt`) is the protocol
//! crate's, the one `flexlinkd` runs: an impossible set-up is refused by
//! name before any service opens, a step the machine refuses is a warning
//! (or, with `require`, an error), and a granted one is applied to the
//! calling thread.

use std::sync::Arc;

use flexlink_driver::{
    Driver, DriverConfig, DriverError, Pacing, RtSetup, RtSetupError, RtStep, RunSignals,
    StepOutcome,
};

fn config(rt: RtSetup) -> DriverConfig {
    DriverConfig::new(
        &format!("flexlink-test-{}-kit-rt", std::process::id()),
        Pacing::Lockstep,
        1000.0,
        0.005,
    )
    .unwrap()
    .with_rt(rt)
}

fn open(rt: RtSetup) -> Result<Driver, DriverError> {
    Driver::open_with_signals(config(rt), "kit-rt-test", Arc::new(RunSignals::default()))
}

#[test]
fn an_impossible_set_up_is_refused_by_name_before_anything_opens() {
    let e = open(RtSetup {
        priority: 150,
        ..RtSetup::default()
    })
    .err()
    .expect("priority 150 refused");
    assert!(
        matches!(
            e,
            DriverError::RealTime(RtSetupError::InvalidPriority { priority: 150, .. })
        ),
        "{e}"
    );
    assert!(
        e.to_string()
            .starts_with("real-time set-up: rt.priority = 150: expected 0 (no SCHED_FIFO) or 1..="),
        "{e}"
    );
}

#[test]
fn a_refused_step_is_a_warning_or_with_require_an_error() {
    std::thread::spawn(|| {
        // CPU 1000 fits a cpu_set_t but does not exist: the kernel refuses.
        let soft = RtSetup {
            cpu: Some(1000),
            ..RtSetup::default()
        };
        let driver = open(soft.clone()).expect("open");
        let report = driver.apply_rt().expect("a refusal is a warning");
        assert_eq!(
            report.outcome(RtStep::Affinity),
            StepOutcome::Failed {
                errno: libc::EINVAL
            }
        );
        drop(driver);
        let hard = open(RtSetup {
            require: true,
            ..soft
        })
        .expect("open");
        assert_eq!(
            hard.apply_rt().unwrap_err(),
            RtSetupError::Refused {
                step: RtStep::Affinity,
                errno: libc::EINVAL
            }
        );
    })
    .join()
    .unwrap();
}

#[test]
fn a_granted_step_applies_to_the_calling_thread() {
    std::thread::spawn(|| {
        let cpu = first_allowed_cpu();
        let driver = open(RtSetup {
            cpu: Some(cpu),
            require: true,
            ..RtSetup::default()
        })
        .expect("open");
        let report = driver.apply_rt().expect("pinning to an allowed CPU");
        assert_eq!(report.outcome(RtStep::Affinity), StepOutcome::Applied);
        assert_eq!(flexlink_driver::protocol::rt::affinity::current(), [cpu]);
    })
    .join()
    .unwrap();
}

fn first_allowed_cpu() -> usize {
    flexlink_driver::protocol::rt::affinity::current()[0]
}
