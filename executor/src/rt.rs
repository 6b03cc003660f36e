//! Real-time settings: each applied when the process may, a warning when not (a laptop or a
//! container without CAP_SYS_NICE still runs, just with more jitter).

use crate::config::RtSettings;

/// What was applied.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtApplied {
    /// mlockall succeeded.
    pub mlockall: bool,
    /// SCHED_FIFO set.
    pub fifo: bool,
    /// CPU affinity set.
    pub affinity: bool,
}

/// Apply `rt` to the calling thread (call it from the control thread, before the loop).
pub fn apply(rt: &RtSettings) -> RtApplied {
    let mut out = RtApplied::default();
    if rt.mlockall {
        // SAFETY: mlockall has no memory-safety preconditions; failure is reported by the return value.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if r == 0 {
            out.mlockall = true;
        } else {
            tracing::warn!(error = %std::io::Error::last_os_error(), "mlockall not permitted; page faults may add latency");
        }
    }
    if let Some(cpu) = rt.cpu {
        // SAFETY: `set` is a properly sized, zero-initialised cpu_set_t; CPU_SET writes inside it.
        let r = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r == 0 {
            out.affinity = true;
        } else {
            tracing::warn!(cpu, error = %std::io::Error::last_os_error(), "CPU affinity not applied");
        }
    }
    if let Some(prio) = rt.fifo_priority {
        let param = libc::sched_param { sched_priority: prio };
        // SAFETY: `param` is a valid sched_param; 0 targets the calling thread.
        let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if r == 0 {
            out.fifo = true;
        } else {
            tracing::warn!(prio, error = %std::io::Error::last_os_error(), "SCHED_FIFO not permitted; running with normal scheduling");
        }
    }
    out
}
