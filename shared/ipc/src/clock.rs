//! CLOCK_MONOTONIC helpers: the one time base of both daemons (system-wide, so stamps taken in
//! the plant and in the controller can be subtracted).

/// CLOCK_MONOTONIC now, ns.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux, so the
    // call cannot fail (vDSO, no system call on x86-64/aarch64).
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute: no drift, EINTR resumed).
#[inline]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec, the remainder pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
        // A signal arrived: the caller polls its stop flag after the deadline; resume the sleep.
        if crate::signal::stop_requested() {
            return;
        }
    }
}

/// Busy-waits until `deadline_ns` (for the last few µs before a deadline).
#[inline]
pub fn spin_until_ns(deadline_ns: u64) {
    while now_ns() < deadline_ns {
        core::hint::spin_loop();
    }
}

/// Sleeps until `deadline_ns − margin_ns`, then spins to `deadline_ns`: wakes on time within the
/// spin loop's resolution while sleeping for most of the interval.
#[inline]
pub fn sleep_then_spin_until_ns(deadline_ns: u64, margin_ns: u64) {
    let early = deadline_ns.saturating_sub(margin_ns);
    if now_ns() < early {
        sleep_until_ns(early);
    }
    spin_until_ns(deadline_ns);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_sleeps_until() {
        let a = now_ns();
        sleep_until_ns(a + 2_000_000);
        let b = now_ns();
        assert!(b >= a + 2_000_000);
        sleep_then_spin_until_ns(b + 1_000_000, 200_000);
        assert!(now_ns() >= b + 1_000_000);
    }
}
