//! The clock of the contract: every `stamp_ns` and `deadline_ns` on the
//! wire is `CLOCK_MONOTONIC` of the host in nanoseconds, so the controller,
//! the plant simulator and any Rust driver read and sleep on this one
//! clock. Neither function allocates, locks or logs (both run in the loops).

/// `CLOCK_MONOTONIC` now [ns] (since an arbitrary fixed point, typically
/// boot).
///
/// Costs one vDSO call; no allocation, no lock. Returns 0 only if the clock
/// is unavailable, which Linux never reports for `CLOCK_MONOTONIC`.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Sleeps until `deadline_ns` on `CLOCK_MONOTONIC` (absolute,
/// `clock_nanosleep(TIMER_ABSTIME)`), restarting on `EINTR`; returns at
/// once if the deadline has passed. A loop that computes each deadline
/// from its first one (never from the wake-up) does not drift.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be
        // null for TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number instead of setting errno.
        if rc != libc::EINTR {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_moves_forward_and_a_past_deadline_returns_at_once() {
        let a = now_ns();
        sleep_until(a.saturating_sub(1_000_000));
        sleep_until(a + 1_000_000);
        let b = now_ns();
        assert!(
            b >= a + 1_000_000,
            "slept until {b}, deadline {}",
            a + 1_000_000
        );
    }
}
