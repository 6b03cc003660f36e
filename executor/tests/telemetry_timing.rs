//! Where the telemetry record goes out: the fixed-rate loop (`runner::run`) publishes it on the
//! tick after each observation, so the observation tick (the loop's heaviest after a waypoint
//! switch, with which it mostly coincides) does not also compute the timing percentiles; the
//! lockstep loop publishes it on the observation's own tick. Every observation gets its record.
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::AtomicBool;

use corridor::{Observation, Telemetry};
use corridor_arm::KinematicArm;
use corridor_executor::clock::SimClock;
use corridor_executor::runner::{self, Io, LoopStats, NoChunks, Sink, Stop, Until};
use corridor_executor::{Executor, ExecutorConfig};

#[derive(Default)]
struct Log {
    observations: Vec<u64>,
    telemetry: Vec<u64>,
}

struct Recorder(Rc<RefCell<Log>>);

impl Sink for Recorder {
    fn observation(&mut self, o: &Observation) {
        self.0.borrow_mut().observations.push(o.time_ns);
    }
    fn telemetry(&mut self, t: &Telemetry) {
        self.0.borrow_mut().telemetry.push(t.time_ns);
    }
}

fn run(lockstep: bool) -> (Log, u64) {
    let t0 = 1_000_000_000;
    let mut ex = Executor::new(ExecutorConfig::default(), KinematicArm::new(0.001), t0).expect("executor");
    let period = ex.period_ns();
    let (mut log, _h) = runner::spawn_logger(Box::leak(Box::new(AtomicBool::new(false)))).expect("logger");
    let rec = Rc::new(RefCell::new(Log::default()));
    let mut sink = Recorder(Rc::clone(&rec));
    let end = t0 + 1_000_000_000;
    let mut until = Until(|_: &mut Executor<KinematicArm>, now: u64| if now >= end { Stop::Stop } else { Stop::Continue });
    let shutdown = AtomicBool::new(false);
    let mut source = NoChunks;
    let mut io = Io { source: &mut source, sink: &mut sink, log: &mut log, supervisor: &mut until, shutdown: &shutdown };
    let mut clock = SimClock::new(t0);
    if lockstep {
        runner::run_lockstep(&mut ex, &mut clock, &mut io, &mut LoopStats::default(), std::time::Duration::from_millis(1));
    } else {
        runner::run(&mut ex, &mut clock, &mut io, &mut LoopStats::default());
    }
    drop(io);
    let log = std::mem::take(&mut *rec.borrow_mut());
    (log, period)
}

#[test]
fn the_fixed_rate_loop_publishes_telemetry_one_tick_after_its_observation() {
    let (log, period) = run(false);
    assert!(log.observations.len() >= 10, "observations were published: {}", log.observations.len());
    // The last observation's record would be on the tick after the run stopped.
    assert!(log.telemetry.len() + 1 >= log.observations.len() && log.telemetry.len() <= log.observations.len());
    for (o, t) in log.observations.iter().zip(&log.telemetry) {
        assert_eq!(*t, o + period, "telemetry of the observation at {o} ns");
    }
}

#[test]
fn the_lockstep_loop_publishes_telemetry_on_the_observation_tick() {
    let (log, _) = run(true);
    assert!(log.observations.len() >= 10);
    assert_eq!(log.telemetry, log.observations);
}
