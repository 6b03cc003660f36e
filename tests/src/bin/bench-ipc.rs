//! `bench-ipc`: action-chunk hand-off latency through iceoryx2 (polled) beside a Unix-domain
//! socket carrying the same bytes, between two processes, in one run.
//!
//! ```text
//! cargo run --release -p corridor-tests --bin bench-ipc -- [--iters 20000] [--warmup 2000] [--pin]
//! ```
//! The bench process spawns itself as an echo peer. Ping-pong, one message in flight: the
//! sender stamps `CLOCK_MONOTONIC` into the chunk and hands it off (iceoryx2: loan, write the
//! whole `ActionChunk` in place, send; socket: copy the chunk's bytes into a buffer, `write`);
//! the receiver busy-polls (iceoryx2 `receive`; socket: non-blocking `read`), and on the
//! complete chunk reads the clock: *hand-off latency* = receive time − stamp (one way, same
//! host clock). It answers with a chunk of the same size carrying that latency, which paces the
//! next ping. A blocking-socket variant is measured too (the receiver sleeps in `read`).
//!
//! Prints a table, then one JSON line last: p50/p99 per transport and the socket/iceoryx2
//! ratios.
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use corridor::ActionChunk;
use corridor_ipc::stats::LatencyHistogram;
use corridor_ipc::time::monotonic_ns;
use corridor_ipc::{Publisher, Services, Subscriber};

const SIZE: usize = core::mem::size_of::<ActionChunk>();
const STOP: u64 = u64::MAX;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned()
}

fn pin(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET and sched_setaffinity only
    // read/write that local set.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        let _ = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

fn template() -> ActionChunk {
    let mut c = ActionChunk::zeroed();
    c.t = 50;
    c.d = 10;
    c.k = 3;
    c.step_period_ns = 50_000_000;
    for (i, row) in c.actions.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (i * 16 + j) as f32 * 1e-4;
        }
    }
    c
}

fn as_bytes(c: &ActionChunk) -> &[u8] {
    c.as_bytes()
}

/// Byte offsets of the fields the socket path writes and reads, from the wire contract.
const SEQ: usize = core::mem::offset_of!(ActionChunk, seq);
const OBS_TIME: usize = core::mem::offset_of!(ActionChunk, obs_time_ns);
const SEND_TIME: usize = core::mem::offset_of!(ActionChunk, send_time_ns);

fn from_bytes(b: &[u8]) -> (u64, u64, u64) {
    let r = |o: usize| u64::from_ne_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]));
    (r(SEQ), r(OBS_TIME), r(SEND_TIME))
}

fn main() {
    assert_eq!(SIZE % 8, 0);
    let args: Vec<String> = std::env::args().collect();
    let r = if arg(&args, "--role").as_deref() == Some("echo") { echo(&args) } else { bench(&args) };
    if let Err(e) = r {
        eprintln!("bench-ipc: error: {e}");
        std::process::exit(2);
    }
}

struct Iox {
    _ping: Services,
    _pong: Services,
    tx: Publisher<ActionChunk>,
    rx: Subscriber<ActionChunk>,
}

fn iox(prefix: &str, leader: bool) -> Result<Iox, String> {
    let e = |e: corridor_ipc::IpcError| e.to_string();
    let ping = Services::builder().prefix(format!("{prefix}_ping")).node_name("bench-ipc").open().map_err(e)?;
    let pong = Services::builder().prefix(format!("{prefix}_pong")).node_name("bench-ipc").open().map_err(e)?;
    let (tx, rx) = if leader { (ping.chunk_publisher().map_err(e)?, pong.chunk_subscriber().map_err(e)?) } else { (pong.chunk_publisher().map_err(e)?, ping.chunk_subscriber().map_err(e)?) };
    Ok(Iox { _ping: ping, _pong: pong, tx, rx })
}

fn read_full(s: &mut UnixStream, buf: &mut [u8], poll: bool) -> Result<(), String> {
    let mut got = 0;
    while got < buf.len() {
        match s.read(&mut buf[got..]) {
            Ok(0) => return Err("socket closed".into()),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                debug_assert!(poll);
                std::hint::spin_loop();
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.to_string()),
        }
    }
    Ok(())
}

fn write_full(s: &mut UnixStream, buf: &[u8]) -> Result<(), String> {
    let mut put = 0;
    while put < buf.len() {
        match s.write(&buf[put..]) {
            Ok(n) => put += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock || e.kind() == std::io::ErrorKind::Interrupted => std::hint::spin_loop(),
            Err(e) => return Err(e.to_string()),
        }
    }
    Ok(())
}

fn echo(args: &[String]) -> Result<(), String> {
    let prefix = arg(args, "--prefix").ok_or("--prefix")?;
    let sock = arg(args, "--socket").ok_or("--socket")?;
    if args.iter().any(|a| a == "--pin") {
        pin(1);
    }
    // iceoryx2: receive a ping (polled), answer with its hand-off latency.
    let io = iox(&prefix, false)?;
    println!("READY");
    loop {
        let Some(s) = io.rx.try_receive().map_err(|e| e.to_string())? else {
            std::hint::spin_loop();
            continue;
        };
        let t1 = monotonic_ns();
        let (seq, sent) = (s.seq, s.send_time_ns);
        drop(s);
        io.tx
            .publish_with(|c: &mut ActionChunk| {
                c.seq = seq;
                c.obs_time_ns = t1.saturating_sub(sent);
                c.send_time_ns = monotonic_ns();
                Ok::<(), ()>(())
            })
            .map_err(|e| format!("{e:?}"))?;
        if seq == STOP {
            break;
        }
    }
    // Unix-domain socket, polled then blocking.
    let mut stream = UnixStream::connect(&sock).map_err(|e| e.to_string())?;
    let mut buf = vec![0u8; SIZE];
    let mut out = as_bytes(&template()).to_vec();
    for poll in [true, false] {
        stream.set_nonblocking(poll).map_err(|e| e.to_string())?;
        loop {
            read_full(&mut stream, &mut buf, poll)?;
            let t1 = monotonic_ns();
            let (seq, _, sent) = from_bytes(&buf);
            out[SEQ..SEQ + 8].copy_from_slice(&seq.to_ne_bytes());
            out[OBS_TIME..OBS_TIME + 8].copy_from_slice(&t1.saturating_sub(sent).to_ne_bytes());
            write_full(&mut stream, &out)?;
            if seq == STOP {
                break;
            }
        }
    }
    Ok(())
}

/// One transport's figures; the histograms are allocated up front, so recording inside the
/// ping-pong loop never allocates (a growing `Vec` would, mid-measurement).
#[derive(Default)]
struct Lat {
    one_way: LatencyHistogram,
    rtt: LatencyHistogram,
}

fn bench(args: &[String]) -> Result<(), String> {
    let iters: usize = arg(args, "--iters").and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let warmup: usize = arg(args, "--warmup").and_then(|s| s.parse().ok()).unwrap_or(2_000);
    let pinned = args.iter().any(|a| a == "--pin");
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0);
    if pinned {
        pin(0);
    }
    let prefix = format!("bench_ipc_{}", std::process::id());
    let sock = std::env::temp_dir().join(format!("bench_ipc_{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&sock);
    let listener = UnixListener::bind(&sock).map_err(|e| e.to_string())?;
    let io = iox(&prefix, true)?;

    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut cmd = Command::new(exe);
    cmd.args(["--role", "echo", "--prefix", &prefix, "--socket"]).arg(&sock).stdout(Stdio::piped()).stdin(Stdio::null());
    if pinned {
        cmd.arg("--pin");
    }
    let mut child = cmd.spawn().map_err(|e| e.to_string())?;
    let mut ready = [0u8; 6];
    child.stdout.as_mut().ok_or("stdout")?.read_exact(&mut ready).map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    while io._ping.participants(corridor_ipc::Channel::Chunk).subscribers == 0 {
        if t0.elapsed() > Duration::from_secs(10) {
            return Err("echo did not subscribe".into());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let tpl = template();

    // iceoryx2
    let mut iox_lat = Lat::default();
    for i in 0..(warmup + iters + 1) {
        let seq = if i == warmup + iters { STOP } else { i as u64 };
        let t0 = monotonic_ns();
        io.tx
            .publish_with(|c: &mut ActionChunk| {
                *c = tpl; // the whole chunk, written in place into shared memory
                c.seq = seq;
                c.send_time_ns = t0;
                Ok::<(), ()>(())
            })
            .map_err(|e| format!("{e:?}"))?;
        let reply = loop {
            if let Some(r) = io.rx.try_receive().map_err(|e| e.to_string())? {
                break r;
            }
            std::hint::spin_loop();
        };
        let t2 = monotonic_ns();
        if reply.seq != seq {
            return Err(format!("iceoryx2 reply {} for ping {seq}", reply.seq));
        }
        if i >= warmup && seq != STOP {
            iox_lat.one_way.record(reply.obs_time_ns);
            iox_lat.rtt.record(t2 - t0);
        }
    }

    // Unix-domain socket, the same bytes
    let (mut stream, _) = listener.accept().map_err(|e| e.to_string())?;
    let mut out = as_bytes(&tpl).to_vec();
    let mut buf = vec![0u8; SIZE];
    let mut uds = [Lat::default(), Lat::default()];
    for (k, poll) in [true, false].into_iter().enumerate() {
        stream.set_nonblocking(poll).map_err(|e| e.to_string())?;
        for i in 0..(warmup + iters + 1) {
            let seq = if i == warmup + iters { STOP } else { i as u64 };
            let t0 = monotonic_ns();
            out.copy_from_slice(as_bytes(&tpl)); // build the bytes, like the chunk above
            out[SEQ..SEQ + 8].copy_from_slice(&seq.to_ne_bytes());
            out[SEND_TIME..SEND_TIME + 8].copy_from_slice(&t0.to_ne_bytes());
            write_full(&mut stream, &out)?;
            read_full(&mut stream, &mut buf, poll)?;
            let t2 = monotonic_ns();
            let (rseq, lat, _) = from_bytes(&buf);
            if rseq != seq {
                return Err(format!("socket reply {rseq} for ping {seq}"));
            }
            if i >= warmup && seq != STOP {
                uds[k].one_way.record(lat);
                uds[k].rtt.record(t2 - t0);
            }
        }
    }
    let _ = child.wait();
    let _ = std::fs::remove_file(&sock);

    let [up, ub] = uds;
    let stats = |l: &Lat| -> [u64; 4] { [l.one_way.quantile(0.5), l.one_way.quantile(0.99), l.rtt.quantile(0.5), l.rtt.quantile(0.99)] };
    let i = stats(&iox_lat);
    let p = stats(&up);
    let b = stats(&ub);
    println!("chunk hand-off, {SIZE} bytes, {iters} samples per transport, two processes{}", if pinned { " (pinned to CPU 0/1)" } else { "" });
    println!("{:<24} {:>10} {:>10} {:>12} {:>12}", "transport", "p50 [µs]", "p99 [µs]", "rtt p50", "rtt p99");
    for (name, s) in [("iceoryx2 (polled)", i), ("unix socket (polled)", p), ("unix socket (blocking)", b)] {
        println!("{:<24} {:>10.2} {:>10.2} {:>12.2} {:>12.2}", name, s[0] as f64 / 1e3, s[1] as f64 / 1e3, s[2] as f64 / 1e3, s[3] as f64 / 1e3);
    }
    let ratio = |a: u64, b: u64| if b == 0 { f64::NAN } else { a as f64 / b as f64 };
    let js = serde_json::json!({
        "bench": "ipc",
        "payload_bytes": SIZE,
        "samples": iters,
        "processes": 2,
        "pinned": pinned,
        "cpus": cpus,
        "iceoryx2_p50_ns": i[0], "iceoryx2_p99_ns": i[1],
        "uds_p50_ns": p[0], "uds_p99_ns": p[1],
        "uds_blocking_p50_ns": b[0], "uds_blocking_p99_ns": b[1],
        "ratio_p50": ratio(p[0], i[0]), "ratio_p99": ratio(p[1], i[1]),
        "ratio_blocking_p50": ratio(b[0], i[0]), "ratio_blocking_p99": ratio(b[1], i[1]),
        "rtt_ns": {"iceoryx2": [i[2], i[3]], "uds": [p[2], p[3]], "uds_blocking": [b[2], b[3]]},
        "goal_p50_le_1us": i[0] <= 1000,
        "goal_ratio_ge_5": ratio(p[0], i[0]) >= 5.0,
    });
    println!("{js}");
    Ok(())
}
