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
/// `deadline − spin`, then a busy-wait to the deadline, which removes the wake-up latency the
/// spin window covers.
///
/// The window is fixed ([`WallClock::fixed`]) or follows the sleep's own overshoot
/// ([`WallClock::adaptive`], the default): how late `clock_nanosleep` returns depends on the
/// kernel, the hypervisor and the load, and a fixed window either burns a core or misses the
/// tail (on this project's shared 2-core VMs the overshoot's p99 is ~200 µs, so 50 µs of spin
/// left most of the lateness in).
#[derive(Debug, Clone)]
pub struct WallClock {
    spin: SpinWindow,
    late: LateCounts,
}

/// Why deadlines were missed by more than [`LateCounts::THRESHOLD_NS`], counted by the wall
/// clock (two integers per sleep, no allocation): the attribution `bench-jitter` reports, and
/// the run summary's `late_ticks` (the executor process copies it there).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LateCounts {
    /// The spin began after the deadline: the sleep returned late (the spin window was too
    /// short for that wake-up, or the VM stalled during it), or the call itself came late (the
    /// previous tick ran long).
    pub woke_late: u64,
    /// The spin began before the deadline and still ended late: the thread lost its CPU while
    /// spinning (an interrupt, or on a VM the hypervisor running something else on that
    /// core), which no window can cover.
    pub lost_cpu_spinning: u64,
}

impl LateCounts {
    /// Lateness above this counts (ns); below it is the spin loop's own granularity.
    pub const THRESHOLD_NS: u64 = 2_000;

    /// Count one wait for `deadline_ns` whose spin began at `spin_from_ns` and ended at `end_ns`.
    fn count(&mut self, deadline_ns: u64, spin_from_ns: u64, end_ns: u64) {
        if end_ns > deadline_ns.saturating_add(Self::THRESHOLD_NS) {
            if spin_from_ns >= deadline_ns {
                self.woke_late += 1;
            } else {
                self.lost_cpu_spinning += 1;
            }
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::adaptive(SpinWindow::DEFAULT_MIN_NS, SpinWindow::DEFAULT_MAX_NS)
    }
}

impl WallClock {
    /// A fixed busy-wait window of `spin_ns` before each deadline (0: sleep to the deadline).
    pub fn fixed(spin_ns: u64) -> Self {
        Self { spin: SpinWindow::fixed(spin_ns), late: LateCounts::default() }
    }

    /// A window that tracks a high quantile of the sleep's overshoot, within `min_ns..=max_ns`.
    pub fn adaptive(min_ns: u64, max_ns: u64) -> Self {
        Self { spin: SpinWindow::adaptive(min_ns, max_ns), late: LateCounts::default() }
    }

    /// The busy-wait window the next sleep will use (ns).
    pub fn spin_ns(&self) -> u64 {
        self.spin.window_ns()
    }

    /// The deadlines missed so far, by cause.
    pub fn late_counts(&self) -> LateCounts {
        self.late
    }
}

/// The busy-wait window before a deadline: fixed, or the running estimate of a high quantile
/// ([`SpinWindow::QUANTILE`]) of how late `clock_nanosleep` returned, plus a margin, clamped.
///
/// The estimate is a stochastic quantile tracker: each overshoot above it moves it up by `UP`,
/// each one below it down by `UP·(1−q)/q`, so it settles where a fraction 1 − q of the
/// overshoots lies above it. O(1), no memory, no allocation: it runs on the control thread.
#[derive(Debug, Clone)]
pub struct SpinWindow {
    min_ns: u64,
    max_ns: u64,
    estimate_ns: f64,
}

impl SpinWindow {
    /// The quantile of the overshoot the adaptive window covers.
    pub const QUANTILE: f64 = 0.995;
    /// Step of the estimate per overshoot above it (ns).
    const UP_NS: f64 = 4_000.0;
    /// Added to the estimate: the spin must end after the wake-up, not at it.
    pub const MARGIN_NS: u64 = 10_000;
    /// Default bounds of the adaptive window (ns): at most a quarter of a 1 kHz period spins.
    pub const DEFAULT_MIN_NS: u64 = 50_000;
    /// See [`SpinWindow::DEFAULT_MIN_NS`].
    pub const DEFAULT_MAX_NS: u64 = 250_000;

    /// Always `spin_ns` (an adaptive window whose bounds are equal).
    pub fn fixed(spin_ns: u64) -> Self {
        Self::adaptive(spin_ns, spin_ns)
    }

    /// Adaptive within `min_ns..=max_ns` (a `max_ns` below `min_ns` is raised to it).
    pub fn adaptive(min_ns: u64, max_ns: u64) -> Self {
        Self { min_ns, max_ns: max_ns.max(min_ns), estimate_ns: 0.0 }
    }

    /// The window for the next sleep (ns).
    pub fn window_ns(&self) -> u64 {
        ((self.estimate_ns as u64).saturating_add(Self::MARGIN_NS)).clamp(self.min_ns, self.max_ns)
    }

    /// Record how late a sleep returned after the time it was asked to wake at (ns).
    pub fn record_overshoot(&mut self, overshoot_ns: u64) {
        let x = overshoot_ns as f64;
        if x > self.estimate_ns {
            self.estimate_ns += Self::UP_NS;
        } else {
            self.estimate_ns = (self.estimate_ns - Self::UP_NS * (1.0 - Self::QUANTILE) / Self::QUANTILE).max(0.0);
        }
        // Never above what the window can use: a long stall must not keep it pinned there.
        self.estimate_ns = self.estimate_ns.min(self.max_ns as f64);
    }
}

/// CLOCK_MONOTONIC now (ns): the messages' time base, shared with the policy process.
pub use corridor_ipc::time::monotonic_ns;

impl Clock for WallClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        let wake = deadline_ns.saturating_sub(self.spin.window_ns());
        if monotonic_ns() < wake {
            let ts = libc::timespec { tv_sec: (wake / 1_000_000_000) as libc::time_t, tv_nsec: (wake % 1_000_000_000) as libc::c_long };
            loop {
                // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
                let r = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
                if r != libc::EINTR {
                    break;
                }
            }
            self.spin.record_overshoot(monotonic_ns().saturating_sub(wake));
        }
        let spin_from = monotonic_ns();
        let mut now = spin_from;
        while now < deadline_ns {
            std::hint::spin_loop();
            now = monotonic_ns();
        }
        self.late.count(deadline_ns, spin_from, now);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_deadline_already_past_counts_as_a_late_wake() {
        let mut c = WallClock::default();
        assert_eq!(c.late_counts(), LateCounts::default());
        c.sleep_until(monotonic_ns().saturating_sub(1_000_000));
        assert_eq!(c.late_counts(), LateCounts { woke_late: 1, lost_cpu_spinning: 0 });
    }

    #[test]
    fn late_ticks_are_told_apart_by_when_the_spin_began() {
        let mut l = LateCounts::default();
        let d = 1_000_000;
        let t = LateCounts::THRESHOLD_NS;
        l.count(d, d - 50_000, d + 100); // on time (within the spin's granularity)
        l.count(d, d - 50_000, d + t); // exactly at the threshold: not counted
        assert_eq!(l, LateCounts::default());
        l.count(d, d - 50_000, d + t + 1); // spun from before the deadline, ended late
        l.count(d, d, d + 10_000); // began spinning at the deadline: woke late
        l.count(d, d + 9_000, d + 10_000); // woke after it
        assert_eq!(l, LateCounts { woke_late: 2, lost_cpu_spinning: 1 });
    }

    /// A seeded xorshift, so the test needs no RNG crate.
    fn xorshift(s: &mut u64) -> f64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        (*s >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn adaptive_window_settles_on_the_overshoots_high_quantile() {
        // Overshoots: 20 µs most of the time, a tail uniform in 60..160 µs 5 % of the time. The
        // 99.5 % quantile is then 150 µs (the tail's 90 % point); the window is that plus the margin.
        let mut w = SpinWindow::adaptive(30_000, 400_000);
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut windows = Vec::new();
        for i in 0..200_000 {
            let x = if xorshift(&mut s) < 0.05 { 60_000.0 + 100_000.0 * xorshift(&mut s) } else { 20_000.0 };
            w.record_overshoot(x as u64);
            if i >= 100_000 {
                windows.push(w.window_ns() as f64);
            }
        }
        let mean = windows.iter().sum::<f64>() / windows.len() as f64;
        let want = 150_000.0 + SpinWindow::MARGIN_NS as f64;
        assert!((mean - want).abs() < 15_000.0, "window {mean} ns, want about {want} ns");
    }

    #[test]
    fn adaptive_window_stays_within_its_bounds_and_a_fixed_one_never_moves() {
        let mut w = SpinWindow::adaptive(50_000, 120_000);
        assert_eq!(w.window_ns(), 50_000, "starts at its minimum");
        for _ in 0..10_000 {
            w.record_overshoot(5_000_000); // a stalled machine
        }
        assert_eq!(w.window_ns(), 120_000);
        // and it comes back down once the sleeps are punctual again
        for _ in 0..2_000_000 {
            w.record_overshoot(1_000);
        }
        assert_eq!(w.window_ns(), 50_000);
        let mut f = SpinWindow::fixed(70_000);
        f.record_overshoot(5_000_000);
        assert_eq!(f.window_ns(), 70_000);
        assert_eq!(WallClock::fixed(0).spin_ns(), 0);
    }

    #[test]
    fn wall_clock_returns_at_or_after_the_deadline() {
        for mut c in [WallClock::fixed(0), WallClock::fixed(50_000), WallClock::default()] {
            for _ in 0..20 {
                let d = monotonic_ns() + 300_000;
                c.sleep_until(d);
                assert!(monotonic_ns() >= d);
            }
        }
    }
}
