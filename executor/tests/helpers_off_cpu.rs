//! The executor's helper threads (trajectory prefetch, event logger) leave the control CPU once
//! the control thread is pinned (`rt::apply` with `rt.cpu`): each of their timer wake-ups would
//! otherwise be an interrupt in the control thread's spin or compute. Both are started before
//! the pin here, as `corridor-executor` starts them; the test reads their affinity from the
//! kernel by thread name, so it checks the threads the executor really runs.
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use corridor_arm::KinematicArm;
use corridor_executor::config::RtSettings;
use corridor_executor::{rt, runner, Executor, ExecutorConfig};

fn cpus_of(tid: i32) -> Vec<usize> {
    rt::cpus_of(tid).unwrap_or_else(|| panic!("affinity of {tid}"))
}

/// (tid, name) of every thread of this process.
fn threads() -> Vec<(i32, String)> {
    std::fs::read_dir("/proc/self/task")
        .expect("/proc/self/task")
        .filter_map(|e| {
            let e = e.ok()?;
            let tid = e.file_name().to_str()?.parse().ok()?;
            let name = std::fs::read_to_string(e.path().join("comm")).ok()?;
            Some((tid, name.trim().to_string()))
        })
        .collect()
}

#[test]
fn prefetch_and_logger_threads_leave_the_pinned_control_cpu() {
    let all = cpus_of(0);
    let control = *all.last().expect("a CPU");
    let cfg = ExecutorConfig::default();
    assert!(cfg.prefetch_ticks > 0, "the default runs the prefetch thread");
    let _ex = Executor::new(cfg, KinematicArm::new(0.001), 1_000_000_000).expect("executor");
    let (_log, _h) = runner::spawn_logger(Box::leak(Box::new(AtomicBool::new(false)))).expect("logger");
    // The kernel keeps 15 bytes of a name; a new thread names itself once it runs.
    let helpers = |ts: &[(i32, String)]| -> Vec<i32> { ts.iter().filter(|(_, n)| n == "executor-prefet" || n == "executor-log").map(|&(t, _)| t).collect() };
    let deadline = Instant::now() + Duration::from_secs(5);
    while helpers(&threads()).len() < 2 {
        assert!(Instant::now() < deadline, "both helper threads found: {:?}", threads());
        std::thread::sleep(Duration::from_millis(5));
    }

    let rt_cfg = RtSettings { fifo_priority: None, cpu: Some(control), mlockall: false, ..RtSettings::default() };
    let applied = std::thread::spawn(move || rt::apply(&rt_cfg)).join().expect("control thread");
    assert!(applied.affinity, "pinning to an allowed CPU works");

    let others: Vec<usize> = all.iter().copied().filter(|&c| c != control).collect();
    let want = if others.is_empty() { all.clone() } else { others };
    // The logger checks every 5 ms, the prefetch thread every 200 µs.
    loop {
        let now: Vec<(i32, Vec<usize>)> = helpers(&threads()).into_iter().map(|t| (t, cpus_of(t))).collect();
        assert_eq!(now.len(), 2);
        if now.iter().all(|(_, c)| *c == want) {
            break;
        }
        assert!(Instant::now() < deadline, "helpers still on {now:?}, expected {want:?} (control CPU {control})");
        std::thread::sleep(Duration::from_millis(10));
    }
}
