//! SIGINT/SIGTERM → a stop flag. The handler only stores to an atomic (async-signal-safe); the
//! loops poll [`stop_requested`] once per period and then flush, summarise and exit 0.

use core::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::Relaxed);
    STOP.store(true, Ordering::Release);
}

/// Installs the handler for SIGINT and SIGTERM (without SA_RESTART, so a blocking wait returns
/// EINTR and the loop notices the flag promptly).
pub fn install() -> std::io::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is a valid "no flags, empty mask" value; we then set the
        // handler to an `extern "C" fn(c_int)` that only touches atomics (async-signal-safe).
        let rc = unsafe {
            let mut sa: libc::sigaction = core::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = 0;
            libc::sigaction(sig, &sa, core::ptr::null_mut())
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// True once SIGINT or SIGTERM arrived (or [`request_stop`] was called).
#[inline]
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Acquire)
}

/// Asks the loops to stop as if a signal had arrived.
pub fn request_stop() {
    STOP.store(true, Ordering::Release);
}

/// The signal that stopped the process (0 if none).
pub fn signal_number() -> i32 {
    SIGNAL.load(Ordering::Relaxed)
}

/// The name of a signal number, for the summary line.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        0 => "none",
        _ => "signal",
    }
}
