//! Real-time settings: each applied when the process may, a warning when not (a laptop or a
//! container without CAP_SYS_NICE still runs, just with more jitter).

use std::sync::atomic::{AtomicU64, Ordering};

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
///
/// A pinned control thread also has the executor's helper threads (trajectory prefetch, event
/// logger) leave its CPU ([`OffControlCpu`]), whether they were started before or after this.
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
        let allowed = affinity_of(0);
        // SAFETY: `set` is a properly sized, zero-initialised cpu_set_t; CPU_SET writes inside it.
        let r = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r == 0 {
            out.affinity = true;
            control_pinned(cpu, allowed);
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

// ---------------------------------------------------------------------------------------------
// Helper threads off the control CPU
// ---------------------------------------------------------------------------------------------

/// Bumped each time [`apply`] pins a control thread; 0: none pinned. One slot: a process has
/// one control thread (a second pin replaces the first, and helpers follow the newest).
static CONTROL_GEN: AtomicU64 = AtomicU64::new(0);
/// The pinned control CPU and the CPUs the process may use besides it, as of the last pin.
static CONTROL: std::sync::Mutex<Option<(usize, libc::cpu_set_t)>> = std::sync::Mutex::new(None);

fn affinity_of(tid: libc::pid_t) -> Option<libc::cpu_set_t> {
    // SAFETY: `set` is a properly sized, zero-initialised cpu_set_t; the kernel checks `tid`.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        (libc::sched_getaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0).then_some(set)
    }
}

/// The CPUs thread `tid` may run on, in increasing order (0: the calling thread); `None` when
/// the kernel does not say (no such thread).
pub fn cpus_of(tid: libc::pid_t) -> Option<Vec<usize>> {
    let set = affinity_of(tid)?;
    // SAFETY: CPU_ISSET reads inside the set.
    Some((0..libc::CPU_SETSIZE as usize).filter(|&c| unsafe { libc::CPU_ISSET(c, &set) }).collect())
}

fn control_pinned(cpu: usize, allowed: Option<libc::cpu_set_t>) {
    let Some(mut others) = allowed else { return };
    // SAFETY: CPU_CLR / CPU_COUNT only touch the set they are given.
    let any = unsafe {
        libc::CPU_CLR(cpu, &mut others);
        libc::CPU_COUNT(&others) > 0
    };
    if !any {
        return; // one CPU only: the helpers have nowhere else to go
    }
    *CONTROL.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some((cpu, others));
    CONTROL_GEN.fetch_add(1, Ordering::Release);
}

/// What a helper thread of the executor calls between jobs so that it runs on the CPUs the
/// control thread does not: each of its timer wake-ups is an interrupt on the CPU it sleeps on,
/// and on the control CPU that interrupt lands in the control thread's spin or compute (a VM
/// takes microseconds per interrupt). A helper started after [`apply`] inherited the control
/// thread's single-CPU affinity, one started before it may be scheduled there whenever the
/// control thread sleeps. One atomic load per call until a pin happens; then one
/// `sched_setaffinity` of the calling thread (never called on the control thread).
#[derive(Debug, Default)]
pub struct OffControlCpu {
    seen: u64,
}

impl OffControlCpu {
    /// Nothing applied yet.
    pub const fn new() -> Self {
        Self { seen: 0 }
    }

    /// Leave the control CPU if a control thread was pinned since the last call. Returns the
    /// CPU left, when this call moved the thread. A move the kernel refuses is not retried
    /// (retrying would be a syscall per poll).
    pub fn check(&mut self) -> Option<usize> {
        let g = CONTROL_GEN.load(Ordering::Acquire);
        if g == self.seen {
            return None;
        }
        self.seen = g;
        let (cpu, others) = (*CONTROL.lock().unwrap_or_else(std::sync::PoisonError::into_inner))?;
        // SAFETY: `others` is a valid cpu_set_t; pid 0 is this thread.
        let r = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &others) };
        (r == 0).then_some(cpu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cpus() -> Vec<usize> {
        cpus_of(0).expect("affinity readable")
    }

    /// A helper started after the pin (so it inherited the control CPU) moves off it on its
    /// next check, onto every other CPU the process had; with one CPU, nothing moves.
    #[test]
    fn helpers_leave_the_control_cpu() {
        let all = cpus();
        let control = *all.last().expect("at least one CPU");
        let rt = RtSettings { fifo_priority: None, cpu: Some(control), mlockall: false, ..RtSettings::default() };
        let (moved, after) = std::thread::spawn(move || {
            assert!(apply(&rt).affinity, "pinning to an allowed CPU works");
            std::thread::spawn(|| {
                let inherited = cpus();
                let moved = OffControlCpu::new().check();
                (inherited, moved, cpus())
            })
            .join()
            .expect("helper")
        })
        .join()
        .map(|(inherited, moved, after)| {
            assert_eq!(inherited, vec![control], "the helper inherited the pin");
            (moved, after)
        })
        .expect("control thread");
        if all.len() == 1 {
            assert_eq!((moved, after), (None, all), "one CPU: the helper stays");
        } else {
            assert_eq!(moved, Some(control));
            let expect: Vec<usize> = all.iter().copied().filter(|&c| c != control).collect();
            assert_eq!(after, expect, "the helper runs on the other CPUs");
        }
        // The same helper checking again, with no new pin, does not move.
        let mut off = OffControlCpu { seen: CONTROL_GEN.load(Ordering::Acquire) };
        assert_eq!(off.check(), None);
    }
}
