//! A lost policy in the lockstep loop (`runner::run_lockstep_with`), in process: a policy that
//! stops answering is lost after `lost_after_misses` unanswered requests (the run ends at rest,
//! `policy_gone` counted once), and a source that reports its policy gone ends the run without
//! waiting for any request.
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use corridor::ActionChunk;
use corridor_arm::KinematicArm;
use corridor_executor::clock::SimClock;
use corridor_executor::runner::{self, ChunkSource, Io, Lockstep, LoopStats, OnLost, PolicyLink, RunEnd, Stop, Until};
use corridor_executor::{Executor, ExecutorConfig, Fault, State};
use corridor::FaultClass;

/// Answers nothing; says what `link` says, and reports one loss when `gone` is set.
struct Silent {
    link: PolicyLink,
    lost: bool,
}
impl ChunkSource for Silent {
    fn poll(&mut self, _f: &mut dyn FnMut(&ActionChunk)) {}
    fn link(&self) -> PolicyLink {
        self.link
    }
    fn take_lost(&mut self) -> bool {
        core::mem::replace(&mut self.lost, false)
    }
}

fn run(source: &mut Silent, opts: Lockstep, max_ticks: u64) -> (RunEnd, Executor<KinematicArm>, Duration) {
    let t0 = 1_000_000_000;
    let mut ex = Executor::new(ExecutorConfig::default(), KinematicArm::new(0.001), t0).expect("executor");
    let (mut log, _h) = runner::spawn_logger(Box::leak(Box::new(AtomicBool::new(false)))).expect("logger");
    let mut sink = runner::NullSink;
    let mut until = Until(|ex: &mut Executor<KinematicArm>, _now: u64| if ex.ticks() >= max_ticks { Stop::Stop } else { Stop::Continue });
    let shutdown = AtomicBool::new(false);
    let mut io = Io { source, sink: &mut sink, log: &mut log, supervisor: &mut until, shutdown: &shutdown };
    let started = Instant::now();
    let end = runner::run_lockstep_with(&mut ex, &mut SimClock::new(t0), &mut io, &mut LoopStats::default(), opts);
    (end, ex, started.elapsed())
}

#[test]
fn unanswered_requests_lose_the_policy_after_the_set_count() {
    let wait = Duration::from_millis(50);
    let mut s = Silent { link: PolicyLink::Connected, lost: false };
    let (end, ex, took) = run(&mut s, Lockstep { wait, lost_after_misses: 3, on_lost: OnLost::End }, 1_000_000);
    assert_eq!(end, RunEnd::PolicyLost);
    assert_eq!(ex.fault_count(Fault::Class(FaultClass::PolicyGone)), 1);
    assert_ne!(ex.state(), State::Nominal);
    assert!(took >= 3 * wait && took < 3 * wait + Duration::from_secs(1), "three waits, then the end: {took:?}");
    // 0: never (the loop runs on to its supervisor's stop).
    let mut s = Silent { link: PolicyLink::Connected, lost: false };
    let (end, ex, _) = run(&mut s, Lockstep { wait: Duration::from_millis(5), lost_after_misses: 0, on_lost: OnLost::End }, 400);
    assert_eq!((end, ex.fault_count(Fault::Class(FaultClass::PolicyGone))), (RunEnd::Finished, 0));
}

#[test]
fn a_policy_reported_gone_ends_the_run_without_a_wait() {
    let mut s = Silent { link: PolicyLink::Gone, lost: true };
    let (end, ex, took) = run(&mut s, Lockstep { wait: Duration::from_secs(2), lost_after_misses: 5, on_lost: OnLost::End }, 1_000_000);
    assert_eq!(end, RunEnd::PolicyLost);
    assert_eq!(ex.fault_count(Fault::Class(FaultClass::PolicyGone)), 1);
    assert!(took < Duration::from_millis(500), "no request waited for a dead policy: {took:?}");
}
