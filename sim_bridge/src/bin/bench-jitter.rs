//! `bench-jitter`: the full executor pipeline (validation, stitching, rsruckig, IK, corridor
//! monitor, MuJoCo step) on the bundled arm at the configured rate, with a scripted in-process
//! policy, measured two ways in the same run:
//!
//! * **executor**: absolute deadlines `t0 + k·period` through `WallClock` (clock_nanosleep
//!   TIMER_ABSTIME + a short spin);
//! * **naive**: the same work, then `std::thread::sleep(period − elapsed)` (the common robot
//!   script pattern).
//!
//! Lateness of both is measured against the ideal schedule `t0 + k·period` (wake time −
//! deadline); compute is the time of poll + offer + tick. The last stdout line is one JSON
//! object. A benchmark, not a test: no thresholds.

use std::time::Duration;

use clap::Parser;
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::{ActionChunk, AnchorSelector, Observation};
use corridor_executor::scripted::velocity_chunk;
use corridor_executor::clock::{monotonic_ns, Clock, WallClock};
use corridor_executor::stats::Histogram;
use corridor_executor::{Executor, ExecutorConfig, State};
use sim_bridge::MujocoPlant;

/// Executor vs naive-loop timing on the MuJoCo arm.
#[derive(Debug, Parser)]
#[command(name = "bench-jitter", version, about)]
struct Args {
    /// Duration of each of the two loops (s).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Control rate (Hz).
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Busy-wait window before each deadline of the executor loop (µs).
    #[arg(long, default_value_t = 50)]
    spin_us: u64,
    /// Simulated policy latency: a requested chunk arrives this long after its observation (ms).
    #[arg(long, default_value_t = 30.0)]
    latency_ms: f64,
    /// End-effector speed of the scripted policy (m/s).
    #[arg(long, default_value_t = 0.04)]
    speed: f64,
    /// Period of the policy's slow turn in the horizontal plane (s).
    #[arg(long, default_value_t = 10.0)]
    turn_period_s: f64,
    /// SCHED_FIFO priority (when permitted).
    #[arg(long, default_value_t = 80)]
    fifo_priority: i32,
    /// Pin to this CPU (default: the last allowed CPU).
    #[arg(long)]
    cpu: Option<usize>,
    /// Skip SCHED_FIFO, mlockall and affinity.
    #[arg(long)]
    no_rt: bool,
    /// Run only one loop: `executor` or `naive` (default both).
    #[arg(long)]
    only: Option<String>,
}

/// Steps per chunk (1 s at 50 ms): with the default request threshold a new chunk every ~0.5 s.
const T: usize = 20;
const STEP_NS: u64 = 50_000_000;

/// The scripted policy: answers an observation with a `T`-step straight line at `vel`.
struct Policy {
    seq: u64,
    selector: AnchorSelector,
    speed: f64,
    omega: f64,
    /// (delivery time, chunk)
    in_flight: Option<(u64, ActionChunk)>,
    latency_ns: u64,
    t0: u64,
    sent: u64,
}

impl Policy {
    fn new(args: &Args, t0: u64) -> Self {
        Self {
            seq: 1,
            selector: AnchorSelector::new(),
            speed: args.speed,
            omega: 2.0 * std::f64::consts::PI / args.turn_period_s,
            in_flight: None,
            latency_ns: (args.latency_ms * 1e6) as u64,
            t0,
            sent: 0,
        }
    }

    /// Called with every published observation (off the timed part of the tick).
    fn observe(&mut self, obs: &Observation) {
        if obs.flags & OBS_FLAG_REQUEST_CHUNK == 0 || self.in_flight.is_some() {
            return;
        }
        let th = self.omega * (obs.time_ns.saturating_sub(self.t0)) as f64 * 1e-9;
        let dt = STEP_NS as f64 * 1e-9;
        // the direction keeps turning along the chunk
        let (speed, omega) = (self.speed, self.omega);
        let vel = |i: usize| {
            let th_i = th + omega * dt * i as f64;
            [speed * th_i.cos(), speed * th_i.sin(), 0.0]
        };
        let c = match velocity_chunk(obs, self.seq, STEP_NS, T, vel, &mut self.selector) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("bench-jitter: anchor selection failed: {e:?}");
                return;
            }
        };
        self.seq += 1;
        self.sent += 1;
        self.in_flight = Some((obs.time_ns + self.latency_ns, c));
    }

    /// The chunk due by `now`, if any.
    fn poll(&mut self, now: u64) -> Option<ActionChunk> {
        match self.in_flight {
            Some((t, c)) if t <= now => {
                self.in_flight = None;
                Some(c)
            }
            _ => None,
        }
    }
}

/// One loop's measurements.
#[derive(Debug)]
struct Run {
    name: &'static str,
    lateness: Histogram,
    compute: Histogram,
    /// Iterations whose compute ran past the period.
    overruns: u64,
    /// Iterations that woke a full period or more after their ideal deadline.
    missed: u64,
    /// Naive loop: |actual period − nominal| (how regular the loop is, ignoring drift).
    interval_error: Histogram,
    ticks: u64,
    chunks_sent: u64,
    chunks_accepted: u64,
    rejected: u64,
    transitions: [u64; 8],
    final_state: State,
    ee_travel_m: f64,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    Executor,
    Naive,
}

fn run(args: &Args, mode: Mode) -> Result<Run, String> {
    let cfg = ExecutorConfig { rate_hz: args.rate_hz, ..ExecutorConfig::default() };
    let plant = MujocoPlant::bundled().map_err(|e| format!("MuJoCo arm: {e}"))?;
    let now0 = monotonic_ns();
    let mut ex = Executor::new(cfg, plant, now0).map_err(|e| format!("executor: {e}"))?;
    let period = ex.period_ns();
    let n = (args.seconds * args.rate_hz).round() as u64;
    let mut clock = WallClock { spin_ns: args.spin_us * 1000 };
    let mut rejected = 0u64;
    let mut lateness = Histogram::new();
    let mut compute = Histogram::new();
    let mut interval_error = Histogram::new();
    let mut overruns = 0u64;
    let mut missed = 0u64;
    let mut travel = 0.0;
    let mut last_ee = ex.arm_state().ee.pos;
    // start on a clean boundary a little in the future
    let t0 = monotonic_ns() + 20 * period;
    let mut policy = Policy::new(args, t0);
    let mut prev_wake = 0u64;
    if mode == Mode::Naive {
        clock.sleep_until(t0);
    }
    for k in 0..n {
        let deadline = t0 + k * period;
        if mode == Mode::Executor {
            clock.sleep_until(deadline);
        }
        let wake = monotonic_ns();
        let late = wake.saturating_sub(deadline);
        lateness.record(late);
        if late >= period {
            missed += 1;
        }
        if mode == Mode::Naive && k > 0 {
            interval_error.record((wake - prev_wake).abs_diff(period));
        }
        prev_wake = wake;

        // timed: poll + offer + tick
        let start = monotonic_ns();
        if let Some(c) = policy.poll(wake) {
            if ex.offer_chunk(&c, wake).is_err() {
                rejected += 1;
            }
        }
        let info = ex.tick(wake);
        let done = monotonic_ns();
        let c = done - start;
        compute.record(c);
        if c > period {
            overruns += 1;
        }

        // untimed but in-loop: the in-process policy answers, the event queue is drained
        if info.observation_due {
            let obs = *ex.observation();
            policy.observe(&obs);
        }
        ex.drain_events(|_| {});
        let p = ex.arm_state().ee.pos;
        travel += (p - last_ee).norm();
        last_ee = p;

        if mode == Mode::Naive {
            let elapsed = monotonic_ns() - wake;
            if elapsed < period {
                std::thread::sleep(Duration::from_nanos(period - elapsed));
            }
        }
    }
    Ok(Run {
        name: if mode == Mode::Executor { "executor" } else { "naive" },
        lateness,
        compute,
        overruns,
        missed,
        interval_error,
        ticks: n,
        chunks_sent: policy.sent,
        chunks_accepted: ex.chunks_accepted(),
        rejected,
        transitions: *ex.transitions(),
        final_state: ex.state(),
        ee_travel_m: travel,
    })
}

/// SCHED_FIFO, mlockall and CPU affinity, each when permitted (a warning when not).
fn setup_rt(args: &Args) -> serde_json::Value {
    let mut fifo = false;
    let mut locked = false;
    let mut pinned: Option<usize> = None;
    if args.no_rt {
        eprintln!("bench-jitter: --no-rt: normal scheduling, no mlockall, no affinity");
    } else {
        // affinity
        // SAFETY: `set` is a properly sized, zero-initialized cpu_set_t; pid 0 is this thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0 {
                let allowed: Vec<usize> = (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect();
                let cpu = args.cpu.or(allowed.last().copied());
                if let Some(cpu) = cpu {
                    let mut one: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(cpu, &mut one);
                    if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &one) == 0 {
                        pinned = Some(cpu);
                    } else {
                        eprintln!("bench-jitter: warning: cannot pin to CPU {cpu}: {}", std::io::Error::last_os_error());
                    }
                }
            }
        }
        // mlockall
        // SAFETY: plain syscall without pointers.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            locked = true;
        } else {
            eprintln!("bench-jitter: warning: mlockall failed: {} (RLIMIT_MEMLOCK / CAP_IPC_LOCK)", std::io::Error::last_os_error());
        }
        // SCHED_FIFO
        let param = libc::sched_param { sched_priority: args.fifo_priority };
        // SAFETY: `param` is a valid sched_param; pid 0 is this thread.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            fifo = true;
        } else {
            eprintln!(
                "bench-jitter: warning: SCHED_FIFO {} not permitted: {} (needs CAP_SYS_NICE or an rtprio limit); normal scheduling",
                args.fifo_priority,
                std::io::Error::last_os_error()
            );
        }
    }
    serde_json::json!({ "sched_fifo": fifo, "mlockall": locked, "cpu": pinned })
}

fn us(ns: u64) -> f64 {
    (ns as f64 / 1e3 * 100.0).round() / 100.0
}

fn summary(r: &Run) -> serde_json::Value {
    let [l50, l99, l999, lmax] = r.lateness.summary();
    let [c50, c99, _, cmax] = r.compute.summary();
    serde_json::json!({
        "lateness_us": { "p50": us(l50), "p99": us(l99), "p99_9": us(l999), "max": us(lmax) },
        "compute_us": { "p50": us(c50), "p99": us(c99), "max": us(cmax) },
        "overruns": r.overruns,
        "missed_periods": r.missed,
        "ticks": r.ticks,
    })
}

fn print_run(r: &Run) {
    let [l50, l99, l999, lmax] = r.lateness.summary();
    let [c50, c99, c999, cmax] = r.compute.summary();
    println!(
        "{:<8} lateness µs p50 {:>9.2}  p99 {:>9.2}  p99.9 {:>9.2}  max {:>9.2} | compute µs p50 {:>6.2}  p99 {:>6.2}  p99.9 {:>6.2}  max {:>7.2} | overruns {} missed {}",
        r.name,
        us(l50),
        us(l99),
        us(l999),
        us(lmax),
        us(c50),
        us(c99),
        us(c999),
        us(cmax),
        r.overruns,
        r.missed
    );
    if r.interval_error.count() > 0 {
        let [i50, i99, i999, imax] = r.interval_error.summary();
        println!(
            "{:<8} |period − nominal| µs p50 {:.2}  p99 {:.2}  p99.9 {:.2}  max {:.2} (drift accumulates into lateness)",
            r.name,
            us(i50),
            us(i99),
            us(i999),
            us(imax)
        );
    }
    println!(
        "{:<8} {} ticks, chunks sent {} accepted {} rejected {}, transitions into [Idle, Nominal, Stopping, Holding, Latched, ..] {:?}, final {:?}, EE travel {:.3} m",
        r.name, r.ticks, r.chunks_sent, r.chunks_accepted, r.rejected, r.transitions, r.final_state, r.ee_travel_m
    );
}

fn main() {
    let args = Args::parse();
    if !(args.seconds > 0.0 && args.rate_hz > 0.0 && args.turn_period_s > 0.0) {
        eprintln!("bench-jitter: --seconds, --rate-hz and --turn-period-s must be positive");
        std::process::exit(2);
    }
    let modes: Vec<Mode> = match args.only.as_deref() {
        None => vec![Mode::Executor, Mode::Naive],
        Some("executor") => vec![Mode::Executor],
        Some("naive") => vec![Mode::Naive],
        Some(o) => {
            eprintln!("bench-jitter: --only must be `executor` or `naive`, not `{o}`");
            std::process::exit(2);
        }
    };
    let rt = setup_rt(&args);
    println!(
        "bench-jitter: {} s per loop at {} Hz on the bundled MuJoCo arm, policy latency {} ms, rt {}",
        args.seconds, args.rate_hz, args.latency_ms, rt
    );
    let mut runs = Vec::new();
    for m in modes {
        match run(&args, m) {
            Ok(r) => {
                print_run(&r);
                runs.push(r);
            }
            Err(e) => {
                eprintln!("bench-jitter: {e}");
                std::process::exit(1);
            }
        }
    }
    let find = |name: &str| runs.iter().find(|r| r.name == name);
    let mut out = serde_json::json!({
        "bench": "jitter",
        "seconds": args.seconds,
        "rate_hz": args.rate_hz,
        "rt": rt,
    });
    if let Some(r) = find("executor") {
        out["executor"] = summary(r);
    }
    if let Some(r) = find("naive") {
        out["naive"] = summary(r);
    }
    if let (Some(e), Some(n)) = (find("executor"), find("naive")) {
        let (ep, np) = (e.lateness.quantile(0.99), n.lateness.quantile(0.99));
        out["ratio_naive_p99_over_executor_p99"] =
            if ep > 0 { serde_json::json!((np as f64 / ep as f64 * 100.0).round() / 100.0) } else { serde_json::Value::Null };
    }
    println!("{out}");
}
