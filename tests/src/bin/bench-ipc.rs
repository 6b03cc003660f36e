//! `bench-ipc`: action-chunk hand-off latency through iceoryx2 (polled) beside a Unix-domain
//! socket carrying the same bytes, between two processes, in one run.
//!
//! ```text
//! cargo run --release -p corridor-tests --bin bench-ipc -- [--iters 20000] [--warmup 2000]
//!     [--no-pin] [--gap-us 0] [--phases iox,iox-header,uds,uds-blocking] [--breakdown]
//! ```
//! The bench process spawns itself as an echo peer; with two or more CPUs the bench is pinned to
//! CPU 0 and the echo to CPU 1 (`--no-pin`: wherever the scheduler puts them). Ping-pong, one
//! message in flight, both sides busy-polling:
//!
//! * **send**: stamp `CLOCK_MONOTONIC` (`t0`), build the whole 4,264-byte `ActionChunk` from a
//!   template and hand it off. iceoryx2: the policy's call, [`corridor_ipc::Publisher::publish_with`]:
//!   its closure copies the template straight into the sample in shared memory and sets the
//!   sequence number and `t0`, then the sample is sent (the publisher loaned and zeroed that
//!   sample after its previous send; the loan-ahead of `corridor-ipc`). Socket: copy the
//!   template into the send buffer, set the same fields, `write`.
//! * **receive**: iceoryx2 `receive` / non-blocking socket `read` in a loop; then **read the
//!   whole chunk** (a sum over every byte of the actions and anchors, checked against the
//!   template's; the executor reads the header, the T action rows and the K anchors it validates
//!   and integrates, 52 of the 67 cache lines for T = 50: this reads all of them), then read the
//!   clock (`t1`). Hand-off latency =
//!   `t1 − t0` (one way, same host clock). The socket's `read` already copied the chunk into
//!   the receiver's buffer; it reads that buffer the same way, so both sides do the same work.
//!   Phase `iox-header` is the same iceoryx2 hand-off with a receiver that reads only the
//!   header (sequence number, stamp) and never the body: shown for comparison, not the
//!   headline figure.
//! * **answer**: the echo builds a pong the same way (whole chunk from the template, carrying
//!   the measured latency), which the bench receives and reads the same way. Round trip = two
//!   hand-offs plus both reads. The next ping follows at once; `--gap-us N` makes the bench wait
//!   N µs (busy) first, so that every ping meets a receiver idle in its receive loop rather
//!   than one finishing its answer (both transports alike; on the project's VM it changes the
//!   figures by less than their run-to-run spread).
//!
//! A blocking-socket variant is measured too (the receiver sleeps in `read`). `--breakdown`
//! adds clock reads inside the iceoryx2 and polled-socket send paths (they inflate those
//! phases' totals by a few tens of ns) and prints where the one-way time goes.
//!
//! Prints a table, then one JSON line last: p50/p99 per transport and the socket/iceoryx2
//! ratios.
use std::convert::Infallible;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use corridor::ActionChunk;
use corridor_ipc::stats::LatencyHistogram;
use corridor_ipc::time::monotonic_ns;
use corridor_ipc::{flags, IpcError, PublishError, Publisher, Services, Subscriber};

const SIZE: usize = core::mem::size_of::<ActionChunk>();
const STOP: u64 = u64::MAX;

/// Action-chunk hand-off latency: iceoryx2 beside a Unix-domain socket, between two processes.
#[derive(Debug, clap::Parser)]
#[command(name = "bench-ipc")]
struct Cli {
    /// Measured round trips per phase [range: 1 <= x <= 10000000]
    #[arg(long, default_value_t = 20_000, value_parser = flags::int::<usize>(1, 10_000_000))]
    iters: usize,
    /// Unmeasured round trips first [range: 0 <= x <= 10000000]
    #[arg(long, default_value_t = 2_000, value_parser = flags::int::<usize>(0, 10_000_000))]
    warmup: usize,
    /// Leave both processes wherever the scheduler puts them.
    #[arg(long)]
    no_pin: bool,
    /// Busy wait before each ping (µs) [range: 0 <= x <= 1000000]
    #[arg(long, default_value_t = 0, value_parser = flags::int::<u64>(0, 1_000_000))]
    gap_us: u64,
    /// Phases, comma separated: iox, iox-header, uds, uds-blocking.
    #[arg(long, default_value = "iox,iox-header,uds,uds-blocking")]
    phases: String,
    /// Time the steps of the iceoryx2 and polled-socket send paths.
    #[arg(long)]
    breakdown: bool,
    /// `echo`: the echo peer the bench spawns.
    #[arg(long, hide = true)]
    role: Option<String>,
    /// The echo's service prefix.
    #[arg(long, hide = true)]
    prefix: Option<String>,
    /// The echo's socket.
    #[arg(long, hide = true)]
    socket: Option<String>,
    /// The echo's CPU [range: 0 <= x <= 1023]
    #[arg(long, hide = true, value_parser = flags::int::<usize>(0, 1023))]
    cpu: Option<usize>,
}

/// What ends a bench (or its echo), one line on stderr.
#[derive(Debug, thiserror::Error)]
enum BenchError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Publish(#[from] PublishError<Infallible>),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("socket closed")]
    SocketClosed,
    #[error("unknown phase `{0}` (iox, iox-header, uds, uds-blocking)")]
    UnknownPhase(String),
    #[error("{what} {seq}: body sum {sum:#x}, template {want:#x}")]
    Body { what: &'static str, seq: u64, sum: u64, want: u64 },
    #[error("the echo needs {0}")]
    EchoArg(&'static str),
    #[error("cannot pin the echo to CPU {0}")]
    Pin(usize),
    #[error("echo did not subscribe")]
    EchoAbsent,
    #[error("the echo has no stdout")]
    EchoStdout,
    #[error("{transport} reply {got} for ping {want}")]
    Reply { transport: &'static str, got: u64, want: u64 },
}

fn pin(cpu: usize) -> bool {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET and sched_setaffinity only
    // read/write that local set.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

fn template() -> ActionChunk {
    ActionChunk::example()
}

/// Byte offsets of the fields the socket path writes and reads, from the wire contract.
const SEQ: usize = core::mem::offset_of!(ActionChunk, seq);
const SESSION: usize = core::mem::offset_of!(ActionChunk, session);
const OBS_SEQ: usize = core::mem::offset_of!(ActionChunk, obs_seq);
const OBS_TIME: usize = core::mem::offset_of!(ActionChunk, obs_time_ns);
const SEND_TIME: usize = core::mem::offset_of!(ActionChunk, send_time_ns);
/// Where the body (actions, anchors) starts: [`consume`] reads from here to the end.
const BODY: usize = core::mem::offset_of!(ActionChunk, actions);

/// Reads every byte of the chunk's body (actions and anchors; the header fields are read by
/// the caller): a wrapping sum of its 64-bit words, which the caller checks against the
/// template's, so the body is read for real. Not inlined, so both transports run the same code.
#[inline(never)]
fn consume(chunk: &[u8]) -> u64 {
    let body = chunk.get(BODY..).unwrap_or(&[]);
    body.chunks_exact(8).fold(0u64, |s, w| s.wrapping_add(u64::from_ne_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]])))
}

fn get(b: &[u8], o: usize) -> u64 {
    u64::from_ne_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]))
}

fn put(b: &mut [u8], o: usize, v: u64) {
    b[o..o + 8].copy_from_slice(&v.to_ne_bytes());
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// iceoryx2, the receiver reads the whole chunk (the headline figure).
    Iox,
    /// iceoryx2, the receiver reads the header only.
    IoxHeader,
    /// Unix-domain socket, non-blocking reads in a loop.
    Uds,
    /// Unix-domain socket, blocking reads.
    UdsBlocking,
}

impl Phase {
    fn parse(s: &str) -> Result<Self, BenchError> {
        Ok(match s {
            "iox" => Self::Iox,
            "iox-header" => Self::IoxHeader,
            "uds" => Self::Uds,
            "uds-blocking" => Self::UdsBlocking,
            _ => return Err(BenchError::UnknownPhase(s.to_owned())),
        })
    }
    fn label(self) -> &'static str {
        match self {
            Self::Iox => "iceoryx2 (polled)",
            Self::IoxHeader => "iceoryx2 (header only)",
            Self::Uds => "unix socket (polled)",
            Self::UdsBlocking => "unix socket (blocking)",
        }
    }
    fn reads_body(self) -> bool {
        self != Self::IoxHeader
    }
}

fn phases(cli: &Cli) -> Result<Vec<Phase>, BenchError> {
    cli.phases.split(',').map(Phase::parse).collect()
}

fn main() {
    assert_eq!(SIZE % 8, 0);
    let cli = <Cli as clap::Parser>::parse();
    let r = if cli.role.as_deref() == Some("echo") { echo(&cli) } else { bench(&cli) };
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

fn iox(prefix: &str, leader: bool) -> Result<Iox, BenchError> {
    let ping = Services::builder().prefix(format!("{prefix}_ping")).node_name("bench-ipc").open()?;
    let pong = Services::builder().prefix(format!("{prefix}_pong")).node_name("bench-ipc").open()?;
    let (tx, rx) = if leader { (ping.chunk_publisher()?, pong.chunk_subscriber()?) } else { (pong.chunk_publisher()?, ping.chunk_subscriber()?) };
    Ok(Iox { _ping: ping, _pong: pong, tx, rx })
}

/// Sends one chunk: the template, copied into the sample, with `edit` applied.
fn iox_send(tx: &Publisher<ActionChunk>, tpl: &ActionChunk, edit: impl FnOnce(&mut ActionChunk)) -> Result<(), BenchError> {
    tx.publish_with(|c| {
        *c = *tpl;
        edit(c);
        Ok::<(), Infallible>(())
    })?;
    Ok(())
}

fn read_full(s: &mut UnixStream, buf: &mut [u8], poll: bool) -> Result<(), BenchError> {
    let mut got = 0;
    while got < buf.len() {
        match s.read(&mut buf[got..]) {
            Ok(0) => return Err(BenchError::SocketClosed),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                debug_assert!(poll);
                std::hint::spin_loop();
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

fn write_full(s: &mut UnixStream, buf: &[u8]) -> Result<(), BenchError> {
    let mut put = 0;
    while put < buf.len() {
        match s.write(&buf[put..]) {
            Ok(n) => put += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock || e.kind() == std::io::ErrorKind::Interrupted => std::hint::spin_loop(),
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// Busy-waits `ns` before the next ping (`--gap-us`), so that the echo has finished what it
/// does after answering (iceoryx2: loaning its next sample ahead) and is back in its receive
/// loop, as for a policy publishing every few milliseconds.
fn idle(ns: u64) {
    if ns == 0 {
        return;
    }
    let until = monotonic_ns() + ns;
    while monotonic_ns() < until {
        std::hint::spin_loop();
    }
}

fn check_body(sum: u64, want: u64, what: &'static str, seq: u64) -> Result<(), BenchError> {
    if sum == want {
        Ok(())
    } else {
        Err(BenchError::Body { what, seq, sum, want })
    }
}

fn echo(cli: &Cli) -> Result<(), BenchError> {
    let prefix = cli.prefix.clone().ok_or(BenchError::EchoArg("--prefix"))?;
    let sock = cli.socket.clone().ok_or(BenchError::EchoArg("--socket"))?;
    if let Some(cpu) = cli.cpu {
        if !pin(cpu) {
            return Err(BenchError::Pin(cpu));
        }
    }
    let tpl = template();
    let want = consume(tpl.as_bytes());
    let io = iox(&prefix, false)?;
    println!("READY");
    let mut stream: Option<UnixStream> = None;
    let mut buf = vec![0u8; SIZE];
    let mut out = tpl.as_bytes().to_vec();
    // Pong fields: `obs_time_ns` = one-way latency (after reading the body), `session` = time
    // to receipt (before reading it), `obs_seq` = time to release the received sample.
    for phase in phases(cli)? {
        match phase {
            Phase::Iox | Phase::IoxHeader => loop {
                let Some(s) = io.rx.try_receive()? else {
                    std::hint::spin_loop();
                    continue;
                };
                let tr = monotonic_ns();
                let (seq, sent) = (s.seq, s.send_time_ns);
                if phase.reads_body() {
                    check_body(consume(s.as_bytes()), want, "ping", seq)?;
                }
                let td = monotonic_ns();
                drop(s);
                let te = monotonic_ns();
                iox_send(&io.tx, &tpl, |c| {
                    c.seq = seq;
                    c.session = tr.saturating_sub(sent);
                    c.obs_time_ns = td.saturating_sub(sent);
                    c.obs_seq = te.saturating_sub(td);
                    c.send_time_ns = monotonic_ns();
                })?;
                if seq == STOP {
                    break;
                }
            },
            Phase::Uds | Phase::UdsBlocking => {
                let st = match &mut stream {
                    Some(st) => st,
                    None => stream.insert(UnixStream::connect(&sock)?),
                };
                let poll = phase == Phase::Uds;
                st.set_nonblocking(poll)?;
                loop {
                    read_full(st, &mut buf, poll)?;
                    let tr = monotonic_ns();
                    let (seq, sent) = (get(&buf, SEQ), get(&buf, SEND_TIME));
                    check_body(consume(&buf), want, "ping", seq)?;
                    let td = monotonic_ns();
                    out.copy_from_slice(tpl.as_bytes());
                    put(&mut out, SEQ, seq);
                    put(&mut out, SESSION, tr.saturating_sub(sent));
                    put(&mut out, OBS_TIME, td.saturating_sub(sent));
                    put(&mut out, OBS_SEQ, 0);
                    put(&mut out, SEND_TIME, monotonic_ns());
                    write_full(st, &out)?;
                    if seq == STOP {
                        break;
                    }
                }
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
    /// `--breakdown`: time from `t0` to: the sample in hand, `publish_with`'s closure entered
    /// (iceoryx2) / the template copied (socket), the message built, the send returned, the receiver's receipt, the body read;
    /// and the receiver's release of the sample.
    steps: [LatencyHistogram; 6],
}

const STEPS: [&str; 6] = ["sample ready / template copied", "chunk written", "send returned", "receive returned", "body read (= one way)", "receiver: sample released (own time)"];

/// The bench side: this process, its echo child, both transports' ends, and the buffers the
/// ping-pong loops use (allocated before them).
struct Rig {
    iters: usize,
    warmup: usize,
    gap_ns: u64,
    breakdown: bool,
    pinned: bool,
    cpus: usize,
    io: Iox,
    listener: UnixListener,
    stream: Option<UnixStream>,
    sock: PathBuf,
    echo: Child,
    tpl: ActionChunk,
    /// [`consume`] of the template: what every received body must sum to.
    want: u64,
    out: Vec<u8>,
    buf: Vec<u8>,
}

impl Rig {
    /// Pins this process (with two or more CPUs, unless `--no-pin`), opens both transports and
    /// starts the echo, returning once it is subscribed.
    fn start(cli: &Cli) -> Result<Self, BenchError> {
        let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0);
        let pinned = !cli.no_pin && cpus >= 2 && pin(0);
        let prefix = format!("bench_ipc_{}", std::process::id());
        let sock = std::env::temp_dir().join(format!("bench_ipc_{}.sock", std::process::id()));
        let _ = std::fs::remove_file(&sock);
        let listener = UnixListener::bind(&sock)?;
        let io = iox(&prefix, true)?;
        let echo = spawn_echo(cli, &prefix, &sock, pinned)?;
        let t0 = Instant::now();
        while io._ping.participants(corridor_ipc::Channel::Chunk).subscribers == 0 {
            if t0.elapsed() > Duration::from_secs(10) {
                return Err(BenchError::EchoAbsent);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let tpl = template();
        let want = consume(tpl.as_bytes());
        let out = tpl.as_bytes().to_vec();
        Ok(Self { iters: cli.iters, warmup: cli.warmup, gap_ns: cli.gap_us * 1000, breakdown: cli.breakdown, pinned, cpus, io, listener, stream: None, sock, echo, tpl, want, out, buf: vec![0u8; SIZE] })
    }

    /// Ping-pong over iceoryx2.
    fn measure_iox(&mut self, phase: Phase) -> Result<Lat, BenchError> {
        let mut lat = Lat::default();
        let tpl = self.tpl;
        for i in 0..(self.warmup + self.iters + 1) {
            let seq = if i == self.warmup + self.iters { STOP } else { i as u64 };
            let (mut ta, mut tb) = (0, 0);
            idle(self.gap_ns);
            let t0 = monotonic_ns();
            if self.breakdown {
                // The same call, with clock reads at the closure's entry and exit.
                self.io.tx.publish_with(|c| {
                    ta = monotonic_ns();
                    *c = tpl;
                    c.seq = seq;
                    c.send_time_ns = t0;
                    tb = monotonic_ns();
                    Ok::<(), Infallible>(())
                })?;
            } else {
                iox_send(&self.io.tx, &tpl, |c| {
                    c.seq = seq;
                    c.send_time_ns = t0;
                })?;
            }
            let tc = if self.breakdown { monotonic_ns() } else { 0 };
            let reply = loop {
                if let Some(r) = self.io.rx.try_receive()? {
                    break r;
                }
                std::hint::spin_loop();
            };
            if phase.reads_body() {
                check_body(consume(reply.as_bytes()), self.want, "pong", reply.seq)?;
            }
            let t2 = monotonic_ns();
            if reply.seq != seq {
                return Err(BenchError::Reply { transport: "iceoryx2", got: reply.seq, want: seq });
            }
            if i >= self.warmup && seq != STOP {
                lat.one_way.record(reply.obs_time_ns);
                lat.rtt.record(t2 - t0);
                if self.breakdown {
                    for (h, v) in lat.steps.iter_mut().zip([ta - t0, tb - t0, tc - t0, reply.session, reply.obs_time_ns, reply.obs_seq]) {
                        h.record(v);
                    }
                }
            }
        }
        Ok(lat)
    }

    /// Ping-pong over the Unix-domain socket (polled, or blocking reads).
    fn measure_uds(&mut self, phase: Phase) -> Result<Lat, BenchError> {
        let mut lat = Lat::default();
        let Rig { iters, warmup, gap_ns, breakdown, want, ref tpl, ref listener, ref mut stream, ref mut out, ref mut buf, .. } = *self;
        let st = match stream {
            Some(st) => st,
            None => stream.insert(listener.accept()?.0),
        };
        let poll = phase == Phase::Uds;
        st.set_nonblocking(poll)?;
        for i in 0..(warmup + iters + 1) {
            let seq = if i == warmup + iters { STOP } else { i as u64 };
            idle(gap_ns);
            let t0 = monotonic_ns();
            out.copy_from_slice(tpl.as_bytes()); // build the bytes, like the chunk above
            let ta = if breakdown { monotonic_ns() } else { 0 };
            put(out, SEQ, seq);
            put(out, SEND_TIME, t0);
            write_full(st, out)?;
            let tc = if breakdown { monotonic_ns() } else { 0 };
            read_full(st, buf, poll)?;
            let rseq = get(buf, SEQ);
            check_body(consume(buf), want, "pong", rseq)?;
            let t2 = monotonic_ns();
            if rseq != seq {
                return Err(BenchError::Reply { transport: "socket", got: rseq, want: seq });
            }
            if i >= warmup && seq != STOP {
                lat.one_way.record(get(buf, OBS_TIME));
                lat.rtt.record(t2 - t0);
                if breakdown {
                    for (h, v) in lat.steps.iter_mut().zip([ta - t0, ta - t0, tc - t0, get(buf, SESSION), get(buf, OBS_TIME), 0]) {
                        h.record(v);
                    }
                }
            }
        }
        Ok(lat)
    }

    /// Waits for the echo (it exits after each phase's stop ping) and removes the socket.
    fn finish(mut self) -> Setup {
        let _ = self.echo.wait();
        let _ = std::fs::remove_file(&self.sock);
        Setup { iters: self.iters, gap_ns: self.gap_ns, breakdown: self.breakdown, pinned: self.pinned, cpus: self.cpus }
    }
}

/// The echo: this program again, `--role echo`, on the bench's prefix and socket; returns once
/// it said READY.
fn spawn_echo(cli: &Cli, prefix: &str, sock: &std::path::Path, pinned: bool) -> Result<Child, BenchError> {
    let exe = std::env::current_exe()?;
    let mut cmd = Command::new(exe);
    cmd.args(["--role", "echo", "--prefix", prefix, "--socket"]).arg(sock).stdout(Stdio::piped()).stdin(Stdio::null());
    cmd.args(["--phases", &cli.phases]);
    if pinned {
        cmd.args(["--cpu", "1"]);
    }
    let mut child = cmd.spawn()?;
    let mut ready = [0u8; 6];
    child.stdout.as_mut().ok_or(BenchError::EchoStdout)?.read_exact(&mut ready)?;
    Ok(child)
}

/// How a bench ran, for its report.
struct Setup {
    iters: usize,
    gap_ns: u64,
    breakdown: bool,
    pinned: bool,
    cpus: usize,
}

/// One-way p50/p99 and round-trip p50/p99 (ns) of `phase`; zeros when it was not run.
fn stats(results: &[(Phase, Lat)], p: Phase) -> [u64; 4] {
    results.iter().find(|(q, _)| *q == p).map(|(_, l)| [l.one_way.quantile(0.5), l.one_way.quantile(0.99), l.rtt.quantile(0.5), l.rtt.quantile(0.99)]).unwrap_or([0; 4])
}

/// The table (and with `--breakdown` the send path's steps) for a person.
fn print_table(setup: &Setup, results: &[(Phase, Lat)]) {
    println!(
        "chunk hand-off, {SIZE} bytes, {} samples per transport, two processes{}; the receiver reads the whole chunk (except \"header only\")",
        setup.iters,
        if setup.pinned { " (pinned to CPU 0/1)" } else { "" }
    );
    println!("{:<24} {:>10} {:>10} {:>12} {:>12}", "transport", "p50 [µs]", "p99 [µs]", "rtt p50", "rtt p99");
    for (phase, _) in results {
        let s = stats(results, *phase);
        println!("{:<24} {:>10.2} {:>10.2} {:>12.2} {:>12.2}", phase.label(), s[0] as f64 / 1e3, s[1] as f64 / 1e3, s[2] as f64 / 1e3, s[3] as f64 / 1e3);
    }
    if setup.breakdown {
        println!("breakdown (p50 of the time from the sender's stamp, µs; the clock reads add to each):");
        for (phase, l) in results.iter().filter(|(p, l)| matches!(p, Phase::Iox | Phase::IoxHeader | Phase::Uds) && l.steps[0].count() > 0) {
            let cells: Vec<String> = STEPS.iter().zip(&l.steps).map(|(n, h)| format!("{n} {:.3}", h.quantile(0.5) as f64 / 1e3)).collect();
            println!("  {:<22} {}", phase.label(), cells.join(" | "));
        }
    }
}

/// The JSON line a script reads: p50/p99 per transport and the socket/iceoryx2 ratios.
fn summary_json(setup: &Setup, results: &[(Phase, Lat)]) -> serde_json::Value {
    let i = stats(results, Phase::Iox);
    let h = stats(results, Phase::IoxHeader);
    let p = stats(results, Phase::Uds);
    let b = stats(results, Phase::UdsBlocking);
    let ratio = |a: u64, b: u64| if b == 0 || a == 0 { f64::NAN } else { a as f64 / b as f64 };
    serde_json::json!({
        "bench": "ipc",
        "payload_bytes": SIZE,
        "samples": setup.iters,
        "processes": 2,
        "pinned": setup.pinned,
        "cpus": setup.cpus,
        "receiver_reads": "whole chunk",
        "gap_ns": setup.gap_ns,
        "iceoryx2_p50_ns": i[0], "iceoryx2_p99_ns": i[1],
        "iceoryx2_header_only_p50_ns": h[0], "iceoryx2_header_only_p99_ns": h[1],
        "uds_p50_ns": p[0], "uds_p99_ns": p[1],
        "uds_blocking_p50_ns": b[0], "uds_blocking_p99_ns": b[1],
        "ratio_p50": ratio(p[0], i[0]), "ratio_p99": ratio(p[1], i[1]),
        "ratio_blocking_p50": ratio(b[0], i[0]), "ratio_blocking_p99": ratio(b[1], i[1]),
        "rtt_ns": {"iceoryx2": [i[2], i[3]], "iceoryx2_header_only": [h[2], h[3]], "uds": [p[2], p[3]], "uds_blocking": [b[2], b[3]]},
        "goal_p50_le_1us": i[0] > 0 && i[0] <= 1000,
        "goal_ratio_ge_8": ratio(p[0], i[0]) >= 8.0,
    })
}

fn bench(cli: &Cli) -> Result<(), BenchError> {
    let phase_list = phases(cli)?;
    let mut rig = Rig::start(cli)?;
    let mut results: Vec<(Phase, Lat)> = Vec::new();
    for &phase in &phase_list {
        let lat = match phase {
            Phase::Iox | Phase::IoxHeader => rig.measure_iox(phase)?,
            Phase::Uds | Phase::UdsBlocking => rig.measure_uds(phase)?,
        };
        results.push((phase, lat));
    }
    let setup = rig.finish();
    print_table(&setup, &results);
    println!("{}", summary_json(&setup, &results));
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
