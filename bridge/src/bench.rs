//! `corridor bridge bench`: latency over the bridge on loopback.
//!
//! Starts `corridor bridge robot` (iceoryx2 prefix A, listening on a free 127.0.0.1 port) and
//! `corridor bridge policy` (prefix B, connecting to it) as two processes, then plays both ends
//! from this process, one message in flight:
//!
//! * **chunk hand-off**: as the policy, publish an `ActionChunk` (T = 50, D = 10, K = 3; all
//!   4,256 bytes travel) on B stamped with `CLOCK_MONOTONIC`; as the executor, receive it on
//!   A: latency = receive time − stamp (one way: B → policy bridge → Zenoh → robot bridge → A).
//! * **observation → chunk round trip**: as the executor, publish an `Observation` on A; as the
//!   policy, answer it at once on B with a chunk naming it (`obs_seq`, `obs_time_ns`); receive
//!   that on A: round trip = receive time − the observation's time (both directions, both
//!   bridges, no inference).
//!
//! Receivers here poll (yielding the CPU between tries); the bridges run as configured
//! (`--poll-us`). Quantiles come from [`corridor_ipc::stats::LatencyHistogram`].

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use corridor::{ActionChunk, Observation};
use corridor_ipc::stats::LatencyHistogram;
use corridor_ipc::time::monotonic_ns;
use corridor_ipc::{flags, Services, Subscriber};

use crate::{BenchError, BridgeError};

/// Options of `corridor bridge bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Measured samples per figure [range: 1 <= x <= 10000000]
    #[arg(long, default_value_t = 2000, value_parser = flags::int::<u32>(1, 10_000_000))]
    pub iters: u32,
    /// Unmeasured samples first [range: 0 <= x <= 10000000]
    #[arg(long, default_value_t = 200, value_parser = flags::int::<u32>(0, 10_000_000))]
    pub warmup: u32,
    /// Pause between samples (µs), so the bridges are asleep in their poll when a message
    /// comes, as between a robot's chunks [range: 0 <= x <= 1000000]
    #[arg(long, default_value_t = 1000, value_parser = flags::int::<u64>(0, 1_000_000))]
    pub gap_us: u64,
    /// The bridges' --poll-us [range: 1 <= x <= 1000000]
    #[arg(long, default_value_t = 100, value_parser = flags::int::<u64>(1, 1_000_000))]
    pub poll_us: u64,
    /// Measure raw Zenoh instead, for scale: the round trip of the same bytes between two Zenoh
    /// sessions of this process over loopback TCP (an echo callback answers), no iceoryx2, no
    /// bridge.
    #[arg(long)]
    pub raw_zenoh: bool,
    /// A Zenoh configuration file for both bridges (their endpoints are set by the bench).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<std::path::PathBuf>,
    /// Also write the result as JSON to this file (the object of the last output line:
    /// p50/p90/p99/max per figure in µs, samples, lost, load averages).
    #[arg(long, value_name = "FILE")]
    pub json: Option<std::path::PathBuf>,
    /// Show the bridges' logs.
    #[arg(long)]
    pub verbose: bool,
}

/// A child that is stopped (SIGTERM, then SIGKILL) when dropped.
struct Kid(Child, &'static str);

impl Drop for Kid {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child's pid; no memory is involved.
        unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM) };
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        tracing::warn!("bridge {} did not stop on SIGTERM; killing it", self.1);
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> Result<u16, BridgeError> {
    // Bound and released at once: another process could take it meanwhile, which only makes
    // the robot bridge fail to listen, with a clear error.
    let l = std::net::TcpListener::bind("127.0.0.1:0").map_err(BenchError::NoFreePort)?;
    Ok(l.local_addr().map(|a| a.port()).map_err(BenchError::NoFreePort)?)
}

fn chunk_template() -> ActionChunk {
    ActionChunk { session: 0x00be_0c4b, ..ActionChunk::example() }
}

/// Poll until `f` returns `Some`, yielding in between; `None` after `timeout` or on `stop`.
fn poll<T>(timeout: Duration, stop: &AtomicBool, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end || stop.load(Ordering::Relaxed) {
            return None;
        }
        std::thread::yield_now();
    }
}

/// The newest pending message satisfying `pred`, if any.
fn take<T: corridor_ipc::Message>(sub: &Subscriber<T>, pred: impl Fn(&T) -> bool) -> Option<T> {
    let mut found = None;
    while let Ok(Some(m)) = sub.try_receive() {
        if pred(&m) {
            found = Some(*m);
        }
    }
    found
}

/// Record one sample's outcome: its latency (when `measured`, i.e. past the warm-up), or a lost
/// message; an error when the wait ended because of SIGINT/SIGTERM.
fn tally(got: Option<u64>, measured: bool, h: &mut LatencyHistogram, lost: &mut u64, stop: &AtomicBool) -> Result<(), BridgeError> {
    match got {
        Some(ns) if measured => h.record(ns),
        Some(_) => {}
        None if stop.load(Ordering::Relaxed) => return Err(BenchError::Interrupted.into()),
        None => *lost += 1,
    }
    Ok(())
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg").map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" ")).unwrap_or_else(|_| "?".into())
}

/// Run the benchmark; `exe` is the `corridor-bridge` program (`exe robot …`).
pub fn run(a: &BenchArgs, exe: &Path, stop: &AtomicBool) -> Result<(), BridgeError> {
    if a.iters == 0 {
        return Err(BenchError::NoIters.into());
    }
    if a.raw_zenoh {
        return raw_zenoh(a, stop);
    }
    let tag = format!("cvbb_{}", std::process::id());
    let (pa, pb, key) = (format!("{tag}_robot"), format!("{tag}_policy"), format!("corridor-bench/{tag}"));
    let port = free_port()?;
    let spawn = |role: &'static str, prefix: &str, endpoint: [&str; 2]| -> Result<Kid, BridgeError> {
        let mut cmd = Command::new(exe);
        cmd.args([role, "--prefix", prefix, "--key-prefix", &key, "--report-s", "0"])
            .args(endpoint)
            .arg("--poll-us")
            .arg(a.poll_us.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        if let Some(z) = &a.zenoh_config {
            cmd.arg("--zenoh-config").arg(z);
        }
        if !a.verbose {
            cmd.stderr(Stdio::null());
        }
        cmd.spawn().map(|c| Kid(c, role)).map_err(|source| BenchError::Spawn { exe: exe.to_path_buf(), role, source }.into())
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // The executor's side (A) and the policy's side (B), opened before the bridges so that
    // the bench is the executor and the policy of its own services.
    let sa = Services::builder().prefix(pa.clone()).node_name("bench-executor").open()?;
    let sb = Services::builder().prefix(pb.clone()).node_name("bench-policy").open()?;
    let obs_pub = sa.observation_publisher()?;
    let chunk_sub = sa.chunk_subscriber()?;
    let obs_sub = sb.observation_subscriber()?;
    let chunk_pub = sb.chunk_publisher()?;
    let _robot = spawn("robot", &pa, ["--listen", &endpoint])?;
    let _policy = spawn("policy", &pb, ["--connect", &endpoint])?;

    // Wait for the path: observations A → B until one arrives.
    let mut obs = Observation::zeroed();
    let mut oseq = 0u64;
    let connected = poll(Duration::from_secs(20), stop, || {
        oseq += 1;
        obs.seq = oseq;
        obs.time_ns = monotonic_ns();
        let _ = obs_pub.send_copy(&obs);
        std::thread::sleep(Duration::from_millis(20));
        take(&obs_sub, |_| true)
    });
    if connected.is_none() {
        return Err(BenchError::BridgesApart.into());
    }
    // ... and chunks B → A (the robot bridge's chunk subscription may come a moment later).
    let mut chunk = chunk_template();
    let mut cseq = 0u64;
    let ready = poll(Duration::from_secs(20), stop, || {
        cseq += 1;
        chunk.seq = cseq;
        let _ = chunk_pub.send_copy(&chunk);
        std::thread::sleep(Duration::from_millis(20));
        take(&chunk_sub, |_| true)
    });
    if ready.is_none() {
        return Err(BenchError::ChunksStuck.into());
    }
    let load_before = load_average();
    let gap = Duration::from_micros(a.gap_us);
    let timeout = Duration::from_secs(2);

    let mut handoff = LatencyHistogram::new();
    let mut lost = 0u64;
    for i in 0..(a.warmup + a.iters) {
        std::thread::sleep(gap);
        cseq += 1;
        chunk.seq = cseq;
        chunk.send_time_ns = monotonic_ns();
        chunk_pub.send_copy(&chunk)?;
        let want = cseq;
        let got = poll(timeout, stop, || take(&chunk_sub, |c| c.seq == want).map(|c| monotonic_ns().saturating_sub(c.send_time_ns)));
        tally(got, i >= a.warmup, &mut handoff, &mut lost, stop)?;
    }

    let mut rtt = LatencyHistogram::new();
    for i in 0..(a.warmup + a.iters) {
        std::thread::sleep(gap);
        oseq += 1;
        obs.seq = oseq;
        obs.time_ns = monotonic_ns();
        obs_pub.send_copy(&obs)?;
        let want = oseq;
        let Some(o) = poll(timeout, stop, || take(&obs_sub, |o| o.seq == want)) else {
            tally(None, false, &mut rtt, &mut lost, stop)?;
            continue;
        };
        cseq += 1;
        chunk.seq = cseq;
        chunk.answer(&o);
        chunk.send_time_ns = monotonic_ns();
        chunk_pub.send_copy(&chunk)?;
        let got = poll(timeout, stop, || take(&chunk_sub, |c| c.obs_seq == want).map(|c| monotonic_ns().saturating_sub(c.obs_time_ns)));
        tally(got, i >= a.warmup, &mut rtt, &mut lost, stop)?;
    }
    let load_after = load_average();

    let us = |ns: u64| ns as f64 / 1e3;
    println!("corridor bridge bench: two bridges on loopback (Zenoh peer, tcp/127.0.0.1), bridge poll {} µs, gap {} µs, ActionChunk {} B (T=50, D=10, K=3)", a.poll_us, a.gap_us, size_of::<ActionChunk>());
    println!("{:<34} {:>8} {:>9} {:>9} {:>9} {:>9}", "", "samples", "p50 µs", "p99 µs", "p99.9 µs", "max µs");
    for (name, h) in [("chunk hand-off (policy → executor)", &handoff), ("observation → chunk round trip", &rtt)] {
        println!("{:<34} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>9.1}", name, h.count(), us(h.quantile(0.5)), us(h.quantile(0.99)), us(h.quantile(0.999)), us(h.max()));
    }
    println!("lost: {lost}; load average before {load_before}, after {load_after}");
    let q = |h: &LatencyHistogram| {
        serde_json::json!({"p50": us(h.quantile(0.5)), "p90": us(h.quantile(0.9)), "p99": us(h.quantile(0.99)), "max": us(h.max()), "n": h.count()})
    };
    let j = serde_json::json!({
        "bench": "corridor-bridge",
        "poll_us": a.poll_us,
        "gap_us": a.gap_us,
        "iters": a.iters,
        "warmup": a.warmup,
        "chunk_bytes": size_of::<ActionChunk>(),
        "lost": lost,
        "handoff_us": q(&handoff),
        "round_trip_us": q(&rtt),
        "load_before": load_before,
        "load_after": load_after,
    });
    println!("{j}");
    write_json(a, &j)
}

/// `--json FILE`: the result object, pretty-printed.
fn write_json(a: &BenchArgs, j: &serde_json::Value) -> Result<(), BridgeError> {
    let Some(path) = &a.json else { return Ok(()) };
    Ok(corridor_process::write_json(path, j, true).map_err(BenchError::Write)?)
}

/// `--raw-zenoh`: two sessions, one listening and echoing every sample from its callback, one
/// connecting, sending the encoded chunk and polling for the echo.
fn raw_zenoh(a: &BenchArgs, stop: &AtomicBool) -> Result<(), BridgeError> {
    use zenoh::qos::CongestionControl;
    use zenoh::Wait;
    let z = |what: &str, e: zenoh::Error| BridgeError::Zenoh { what: what.to_owned(), msg: crate::zenoh_msg(&e) };
    let port = free_port()?;
    let key = format!("corridor-bench/raw{}", std::process::id());
    let echo = zenoh::open(crate::ZenohArgs::loopback(Some(port), None).to_config()?).wait().map_err(|e| z("echo session", e))?;
    let back = echo.declare_publisher(format!("{key}/back")).congestion_control(CongestionControl::Drop).express(true).wait().map_err(|e| z("publisher", e))?;
    let _echo_sub = echo
        .declare_subscriber(format!("{key}/out"))
        .callback(move |s| {
            let _ = back.put(s.payload().clone()).wait();
        })
        .wait()
        .map_err(|e| z("subscriber", e))?;
    let ping = zenoh::open(crate::ZenohArgs::loopback(None, Some(port)).to_config()?).wait().map_err(|e| z("ping session", e))?;
    let rx = ping.declare_subscriber(format!("{key}/back")).wait().map_err(|e| z("subscriber", e))?;
    let tx = ping.declare_publisher(format!("{key}/out")).congestion_control(CongestionControl::Drop).express(true).wait().map_err(|e| z("publisher", e))?;
    let mut bytes = Vec::new();
    crate::wire::encode(&chunk_template(), &mut bytes);
    let ready = poll(Duration::from_secs(20), stop, || {
        let _ = tx.put(bytes.clone()).wait();
        std::thread::sleep(Duration::from_millis(20));
        rx.try_recv().ok().flatten()
    });
    if ready.is_none() {
        return Err(BenchError::SessionsApart.into());
    }
    while let Ok(Some(_)) = rx.try_recv() {}
    let load_before = load_average();
    let mut rtt = LatencyHistogram::new();
    let mut lost = 0u64;
    for i in 0..(a.warmup + a.iters) {
        std::thread::sleep(Duration::from_micros(a.gap_us));
        let t0 = monotonic_ns();
        tx.put(bytes.clone()).wait().map_err(|e| z("put", e))?;
        let got = poll(Duration::from_secs(2), stop, || rx.try_recv().ok().flatten().map(|_| monotonic_ns().saturating_sub(t0)));
        tally(got, i >= a.warmup, &mut rtt, &mut lost, stop)?;
    }
    let us = |ns: u64| ns as f64 / 1e3;
    let load_after = load_average();
    println!("raw Zenoh round trip, two sessions of one process over tcp/127.0.0.1, {} B, gap {} µs: {} samples, p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; lost {lost}; load average before {load_before}, after {load_after}",
        bytes.len(), a.gap_us, rtt.count(), us(rtt.quantile(0.5)), us(rtt.quantile(0.99)), us(rtt.max()));
    let j = serde_json::json!({
        "bench": "raw-zenoh",
        "gap_us": a.gap_us,
        "iters": a.iters,
        "warmup": a.warmup,
        "bytes": bytes.len(),
        "lost": lost,
        "round_trip_us": {"p50": us(rtt.quantile(0.5)), "p90": us(rtt.quantile(0.9)), "p99": us(rtt.quantile(0.99)), "max": us(rtt.max()), "n": rtt.count()},
        "load_before": load_before,
        "load_after": load_after,
    });
    write_json(a, &j)
}
