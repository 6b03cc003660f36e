//! The injected clock: wall time for real runs, simulated time for deterministic tests and fast
//! evaluation. The loop only ever asks "what time is it" and "wake me at this absolute time".

/// A monotonic nanosecond clock the loop can sleep on.
pub trait Clock {
    /// Current time (ns).
    fn now_ns(&self) -> u64;
    /// Return at (or just after) the absolute time `deadline_ns`; immediately if it passed.
    fn sleep_until(&mut self, deadline_ns: u64);
}

/// Simulated time: `sleep_until` jumps to the deadline, so a run is as fast as the compute and
/// bit-for-bit repeatable.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    now: u64,
}

impl SimClock {
    /// Starting at `t0_ns`.
    pub fn new(t0_ns: u64) -> Self {
        Self { now: t0_ns }
    }
    /// Advance by `dt_ns` (e.g. a simulated inference latency).
    pub fn advance(&mut self, dt_ns: u64) {
        self.now += dt_ns;
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        self.now = self.now.max(deadline_ns);
    }
}

/// CLOCK_MONOTONIC with absolute-deadline sleeps: `clock_nanosleep(TIMER_ABSTIME)` to
/// `deadline − spin`, then a short busy-wait, which removes most of the wake-up latency.
#[derive(Debug, Clone)]
pub struct WallClock {
    /// Busy-wait window before each deadline (ns).
    pub spin_ns: u64,
}

impl Default for WallClock {
    fn default() -> Self {
        Self { spin_ns: 50_000 }
    }
}

/// CLOCK_MONOTONIC now (ns): the messages' time base, shared with the policy process.
pub use corridor_ipc::time::monotonic_ns;

impl Clock for WallClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        let wake = deadline_ns.saturating_sub(self.spin_ns);
        if monotonic_ns() < wake {
            let ts = libc::timespec { tv_sec: (wake / 1_000_000_000) as libc::time_t, tv_nsec: (wake % 1_000_000_000) as libc::c_long };
            loop {
                // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
                let r = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
                if r != libc::EINTR {
                    break;
                }
            }
        }
        while monotonic_ns() < deadline_ns {
            std::hint::spin_loop();
        }
    }
}
