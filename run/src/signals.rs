//! SIGINT and SIGTERM as a flag: every loop of every role polls it and stops cleanly; the
//! number of signals received lets the supervisor force a stop on the second one.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

static SHUTDOWN: AtomicBool = AtomicBool::new(false);
static FORCE: AtomicBool = AtomicBool::new(false);
static SIGNALS: AtomicUsize = AtomicUsize::new(0);

extern "C" fn on_signal(_: libc::c_int) {
    // Only async-signal-safe work here: atomic operations.
    if SIGNALS.fetch_add(1, Ordering::SeqCst) >= 1 {
        FORCE.store(true, Ordering::SeqCst);
    }
    SHUTDOWN.store(true, Ordering::SeqCst);
}

/// Installs the handler for SIGINT and SIGTERM and returns the flag it sets.
pub fn install() -> &'static AtomicBool {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: `on_signal` only touches atomics, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    &SHUTDOWN
}

/// The flag the second signal sets: stop now (kill what is left).
pub fn force() -> &'static AtomicBool {
    &FORCE
}
