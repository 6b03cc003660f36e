//! Signals as flags. The handlers only store to atomics (async-signal-safe); the program polls
//! the flags where it can stop cleanly (a control loop after its tick, a serving loop between
//! polls). Installed with `SA_RESTART`, so a blocking read resumes after the signal.
use std::sync::atomic::{AtomicBool, Ordering};

use crate::ProcessError;

static STOP: AtomicBool = AtomicBool::new(false);
static RESET: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

extern "C" fn on_reset(_: libc::c_int) {
    RESET.store(true, Ordering::Relaxed);
}

fn install(sig: libc::c_int, handler: extern "C" fn(libc::c_int)) -> Result<(), ProcessError> {
    // SAFETY: `handler` is an `extern "C" fn(c_int)` that only stores to an atomic, which is
    // async-signal-safe; `sa` is fully initialised (zeroed, then the handler, an empty mask and
    // the flags set) before `sigaction` reads it.
    let rc = unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = handler as libc::sighandler_t;
        libc::sigemptyset(&mut sa.sa_mask);
        sa.sa_flags = libc::SA_RESTART;
        libc::sigaction(sig, &sa, std::ptr::null_mut())
    };
    if rc != 0 {
        return Err(ProcessError::Signal { signal: sig, source: std::io::Error::last_os_error() });
    }
    Ok(())
}

/// SIGINT and SIGTERM set the stop flag, which this returns (and [`stop_requested`] reads).
pub fn install_stop_handlers() -> Result<&'static AtomicBool, ProcessError> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        install(sig, on_stop)?;
    }
    Ok(&STOP)
}

/// SIGUSR1 sets the reset flag, which this returns (the operator's request to clear a latch;
/// [`take_reset`] reads and clears it).
pub fn install_reset_handler() -> Result<&'static AtomicBool, ProcessError> {
    install(libc::SIGUSR1, on_reset)?;
    Ok(&RESET)
}

/// Whether SIGINT/SIGTERM arrived.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Whether SIGUSR1 arrived since the last call.
pub fn take_reset() -> bool {
    RESET.swap(false, Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigterm_sets_the_stop_flag_and_sigusr1_the_reset_flag() {
        let stop = install_stop_handlers().expect("handlers");
        install_reset_handler().expect("handler");
        assert!(!take_reset());
        // SAFETY: raise(3) delivers the signal to this thread; the handlers are installed.
        unsafe { libc::raise(libc::SIGUSR1) };
        assert!(take_reset() && !take_reset(), "SIGUSR1 is taken once");
        // SAFETY: as above.
        unsafe { libc::raise(libc::SIGTERM) };
        assert!(stop.load(Ordering::Relaxed) && stop_requested());
    }
}
