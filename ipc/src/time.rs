//! The time base of the corridor messages: `ActionChunk::send_time_ns`, `Observation::time_ns`
//! and `Telemetry` time stamps taken on a real clock are all `CLOCK_MONOTONIC` nanoseconds, so
//! the policy and the executor on one host can subtract each other's stamps.

/// `CLOCK_MONOTONIC` now, in nanoseconds since an unspecified start (boot, on Linux).
///
/// Cannot fail on Linux; were `clock_gettime` ever to fail this returns 0 rather than panic,
/// because it is called from the control loop.
///
/// # Example
/// ```rust
/// use corridor_ipc::time::monotonic_ns;
///
/// let sent = monotonic_ns(); // what a policy stamps into `ActionChunk::send_time_ns`
/// std::thread::sleep(std::time::Duration::from_millis(1));
/// let age_ns = monotonic_ns() - sent; // what the executor computes on receipt
/// assert!(age_ns >= 1_000_000);
/// ```
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec that outlives the call; CLOCK_MONOTONIC is
    // always supported on Linux, so the call only writes `ts`.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    // Both fields are non-negative for CLOCK_MONOTONIC; saturate rather than wrap regardless.
    (ts.tv_sec as u64).saturating_mul(1_000_000_000).saturating_add(ts.tv_nsec as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_nanoseconds() {
        let a = monotonic_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_ns();
        assert!(a > 0 && b >= a + 2_000_000, "{a} → {b}");
        assert!(b - a < 10_000_000_000, "not nanoseconds: {}", b - a);
    }
}
