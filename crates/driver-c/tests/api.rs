//! `flexlink_driver_run` refuses bad options with FLEXLINK_ERROR_OPTIONS
//! before anything opens, naming the field in its log; the defaults are
//! the documented ones.

use core::ffi::c_void;
use std::ptr::{null, null_mut};

use flexlink_driver::{Command, Measurement};
use flexlink_driver_c::*;

unsafe extern "C" fn read(_: *mut c_void, _: *const FlexlinkTick, _: *mut Measurement) -> i32 {
    0
}
unsafe extern "C" fn apply(_: *mut c_void, _: *const Command) -> i32 {
    0
}
unsafe extern "C" fn safe(_: *mut c_void) -> i32 {
    0
}

fn callbacks() -> FlexlinkDriverCallbacks {
    FlexlinkDriverCallbacks {
        read: Some(read),
        apply: Some(apply),
        safe_state: Some(safe),
        user: null_mut(),
    }
}

fn run(o: &FlexlinkDriverOptions, c: &FlexlinkDriverCallbacks) -> i32 {
    // SAFETY: both point to valid structs; the strings are NULL or static
    // C strings; the callbacks do nothing.
    unsafe { flexlink_driver_run(o, c) }
}

#[test]
fn the_defaults_are_the_documented_ones() {
    let o = flexlink_driver_default_options();
    assert!(o.prefix.is_null() && o.iceoryx_config.is_null() && o.node_name.is_null());
    assert_eq!((o.rate_hz, o.watchdog_timeout_s), (10_000.0, 0.005));
    assert_eq!((o.lockstep, o.channels), (0, 4));
    assert_eq!(
        (o.rt_priority, o.rt_cpu, o.rt_lock_memory, o.rt_require),
        (0, -1, 0, 0)
    );
}

#[test]
fn bad_options_are_refused_before_anything_opens() {
    let good = flexlink_driver_default_options();
    // SAFETY: NULL is allowed and refused.
    let code = unsafe { flexlink_driver_run(null(), null()) };
    assert_eq!(code, FLEXLINK_ERROR_OPTIONS);
    let mut c = callbacks();
    c.apply = None;
    assert_eq!(run(&good, &c), FLEXLINK_ERROR_OPTIONS, "a NULL callback");
    let c = callbacks();
    for (what, o) in [
        (
            "rate 5 Hz",
            FlexlinkDriverOptions {
                rate_hz: 5.0,
                ..good
            },
        ),
        (
            "a 10 ms watchdog",
            FlexlinkDriverOptions {
                watchdog_timeout_s: 0.01,
                ..good
            },
        ),
        (
            "9 channels",
            FlexlinkDriverOptions {
                channels: 9,
                ..good
            },
        ),
        (
            "lockstep = 2",
            FlexlinkDriverOptions {
                lockstep: 2,
                ..good
            },
        ),
        (
            "priority 150",
            FlexlinkDriverOptions {
                rt_priority: 150,
                ..good
            },
        ),
        (
            "a prefix that is not UTF-8",
            FlexlinkDriverOptions {
                prefix: c"\xff".as_ptr(),
                ..good
            },
        ),
    ] {
        assert_eq!(run(&o, &c), FLEXLINK_ERROR_OPTIONS, "{what}");
    }
}
