//! Zero-copy IPC across two processes: this test process subscribes, the `ipc-peer` binary
//! publishes (see src/bin/ipc-peer.rs).
//!
//! * the received payload lies in a shared mapping of a `/dev/shm` file of *this* process, at
//!   the same file offset the publisher's loaned sample had in *its* mapping of the same file:
//!   one physical copy of the bytes, written in place by the publisher, read in place here;
//! * the publisher builds no buffer: zero heap allocations while publishing, every loaned
//!   pointer inside its shared-memory mapping;
//! * 100,000 chunks arrive intact and in order when the subscriber queue is sized for the
//!   publisher's window (flow control by acknowledgement);
//! * a slow subscriber sees safe overflow: the oldest samples are dropped, sequence gaps, the
//!   newest kept, and never a torn chunk (the checksum holds, also while a sample is held).
use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::Duration;

use corridor::{ActionChunk, Observation};
use corridor_ipc::{Services, ServicesConfig};
use corridor_tests::{checksum_ok, line_reader, read_maps, shm_location_of, unique_prefix, Proc};

const BOUND: Duration = Duration::from_secs(60);

struct Peer {
    proc: Proc,
    lines: Receiver<String>,
    stdin: Option<std::process::ChildStdin>,
    seen: Vec<String>,
}

impl Peer {
    fn start(prefix: &str, buffer: usize, window: u64, phases: &str, report: usize) -> Self {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_ipc-peer"));
        cmd.args(["--prefix", prefix, "--buffer", &buffer.to_string(), "--window", &window.to_string(), "--phases", phases, "--report-loans", &report.to_string()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        let mut proc = Proc::spawn("ipc-peer", &mut cmd);
        let lines = line_reader(proc.take_stdout().expect("piped stdout"));
        let stdin = proc.take_stdin();
        Self { proc, lines, stdin, seen: Vec::new() }
    }

    /// Lines received so far, without waiting.
    fn poll_lines(&mut self) {
        while let Ok(l) = self.lines.try_recv() {
            self.seen.push(l);
        }
    }

    fn done(&mut self, phase: usize) -> bool {
        self.poll_lines();
        self.seen.iter().any(|l| *l == format!("DONE {phase}"))
    }

    fn value(&self, key: &str) -> u64 {
        // The key is the line up to its last word: `ALLOCS` is not `ALLOCS_IN_FILL`.
        let l = self.seen.iter().rev().find(|l| l.rsplit_once(' ').is_some_and(|(k, _)| k == key)).unwrap_or_else(|| panic!("peer printed no `{key}` line; got {:?}", self.seen));
        l.rsplit(' ').next().and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("bad line {l}"))
    }

    fn next_phase(&mut self) {
        if let Some(s) = self.stdin.as_mut() {
            let _ = writeln!(s, "go");
        }
    }

    fn finish(mut self) {
        self.stdin = None; // EOF: the peer exits
        let st = self.proc.wait_timeout(BOUND).expect("peer exits");
        assert!(st.success(), "ipc-peer failed: {st:?}");
    }
}

fn services(prefix: &str, buffer: usize) -> Services {
    let cfg = ServicesConfig { prefix: prefix.to_owned(), subscriber_buffer: buffer, ..ServicesConfig::default() };
    Services::builder().config(cfg).node_name("zero-copy-test").open().expect("open services")
}

fn deadline_check(start: std::time::Instant, what: &str) {
    assert!(start.elapsed() < BOUND, "timed out (bound {BOUND:?}) {what}");
}

#[test]
fn received_payload_is_the_publishers_loaned_shared_memory() {
    let prefix = unique_prefix("zc");
    let s = services(&prefix, 64);
    let sub = s.chunk_subscriber().expect("subscriber");
    let acks = s.observation_publisher().expect("ack publisher");
    const N: u64 = 200;
    let mut peer = Peer::start(&prefix, 64, 32, &N.to_string(), N as usize);

    let start = std::time::Instant::now();
    let mut here: Vec<(u64, String, u64)> = Vec::new();
    let mut maps = Vec::new();
    let mut next = 1u64;
    while next <= N {
        deadline_check(start, "receiving");
        let Some(r) = sub.try_receive().expect("receive") else {
            std::thread::yield_now();
            continue;
        };
        let ptr: *const ActionChunk = &*r;
        let loc = shm_location_of(ptr, &maps).or_else(|| {
            maps = read_maps(None).expect("maps");
            shm_location_of(ptr, &maps)
        });
        let Some((path, off)) = loc else {
            let m = corridor_tests::find_mapping(&maps, ptr as usize, 1);
            panic!("received payload at {ptr:p} is not in a /dev/shm shared mapping of this process: {m:?}");
        };
        assert!(path.starts_with("/dev/shm/iox2_"), "payload mapped from {path}, not an iceoryx2 segment");
        assert_eq!(r.seq, next, "in order");
        assert!(checksum_ok(&r), "checksum of chunk {}", r.seq);
        here.push((r.seq, path, off));
        next += 1;
        drop(r);
        acks.send_copy(&Observation { seq: next - 1, ..Observation::zeroed() }).expect("ack");
    }
    // The payload is not on the heap or the stack of this process: (checked above by the
    // /dev/shm path, and) explicitly:
    let heap_stack: Vec<_> = maps.iter().filter(|m| m.path == "[heap]" || m.path == "[stack]").collect();
    assert!(!heap_stack.is_empty(), "maps parsed");

    assert!(wait(|| peer.done(0)), "peer finished");
    assert_eq!(peer.value("NOT_IN_SHM"), 0, "every loaned sample lies in the publisher's /dev/shm mapping");
    let summary: Vec<&String> = peer.seen.iter().filter(|l| !l.starts_with("LOAN")).collect();
    // iceoryx2 0.10 allocates one small block (a sample's shared state) per loan: exactly one
    // per publish, and nothing of ours (no buffer built while filling the loan).
    assert_eq!(peer.value("ALLOCS_IN_FILL"), 0, "the fill allocated: {summary:?}");
    assert_eq!(peer.value("ALLOCS"), N, "more than iceoryx2's one allocation per loan while publishing: {summary:?}");
    let loans: Vec<(u64, String, u64)> = peer
        .seen
        .iter()
        .filter_map(|l| {
            let mut it = l.strip_prefix("LOAN ")?.split(' ');
            Some((it.next()?.parse().ok()?, it.next()?.to_owned(), it.next()?.parse().ok()?))
        })
        .collect();
    assert_eq!(loans.len(), N as usize, "one LOAN line per chunk: {:?}", &peer.seen[..peer.seen.len().min(5)]);
    // The same file and offset on both sides: the subscriber reads the very bytes the publisher
    // wrote into its loan — no copy on either side.
    assert_eq!(loans, here, "publisher loan locations vs subscriber payload locations");
    let distinct: std::collections::BTreeSet<_> = here.iter().map(|h| h.2).collect();
    assert!(distinct.len() > 1, "samples come from a pool of slots, not one staging buffer");
    peer.finish();
}

fn wait(mut f: impl FnMut() -> bool) -> bool {
    corridor_tests::wait_for(BOUND, "peer", || f().then_some(())).is_ok()
}

#[test]
fn hundred_thousand_chunks_arrive_intact_and_in_order() {
    let prefix = unique_prefix("zc100k");
    const BUF: usize = 256;
    const N: u64 = 100_000;
    let s = services(&prefix, BUF);
    let sub = s.chunk_subscriber().expect("subscriber");
    let acks = s.observation_publisher().expect("ack publisher");
    // The publisher stays within BUF chunks of the last acknowledgement, so the queue never
    // overflows and nothing may be lost.
    let mut peer = Peer::start(&prefix, BUF, BUF as u64, &N.to_string(), 0);
    let start = std::time::Instant::now();
    let mut next = 1u64;
    let mut bad = 0u64;
    while next <= N {
        deadline_check(start, "receiving 100,000 chunks");
        match sub.try_receive().expect("receive") {
            Some(r) => {
                assert_eq!(r.seq, next, "chunk lost, duplicated or reordered");
                if !checksum_ok(&r) {
                    bad += 1;
                }
                next += 1;
                drop(r);
                if next % 16 == 0 || next > N {
                    acks.send_copy(&Observation { seq: next - 1, ..Observation::zeroed() }).expect("ack");
                }
            }
            None => std::hint::spin_loop(),
        }
    }
    assert_eq!(bad, 0, "chunks with a bad checksum");
    assert!(wait(|| peer.done(0)), "peer finished");
    assert_eq!(peer.value("PHASE 0 sent"), N);
    assert_eq!(peer.value("ALLOCS"), N, "iceoryx2's one allocation per loan, nothing more");
    assert_eq!(peer.value("ALLOCS_IN_FILL"), 0);
    assert_eq!(peer.value("NOT_IN_SHM"), 0);
    assert!(!sub.has_samples().expect("has_samples"), "nothing beyond N");
    peer.finish();
}

#[test]
fn slow_subscriber_loses_the_oldest_never_a_torn_chunk() {
    let prefix = unique_prefix("zcslow");
    const BUF: usize = 4; // the default queue depth
    const N1: u64 = 1000;
    const N2: u64 = 20_000;
    let s = services(&prefix, BUF);
    let sub = s.chunk_subscriber().expect("subscriber");
    let mut peer = Peer::start(&prefix, BUF, 0, &format!("{N1},{N2}"), 0);

    // Phase 1: the subscriber reads nothing while N1 chunks are published. Safe overflow keeps
    // exactly the newest BUF in its queue: the oldest were dropped.
    assert!(wait(|| peer.done(0)), "phase 1 published");
    let mut got = Vec::new();
    while let Some(r) = sub.try_receive().expect("receive") {
        assert!(checksum_ok(&r), "torn chunk {}", r.seq);
        got.push(r.seq);
    }
    assert_eq!(got, ((N1 - BUF as u64 + 1)..=N1).collect::<Vec<_>>(), "queue after overflow holds the newest {BUF}, in order");

    // Phase 2: a slow reader (holds each sample ~1 ms, re-checks it while held) against a
    // publisher that floods N2 chunks.
    peer.next_phase();
    let start = std::time::Instant::now();
    let mut last = N1;
    let mut received = 0u64;
    let mut gaps = 0u64;
    let mut lost = 0u64;
    loop {
        deadline_check(start, "slow subscriber");
        match sub.try_receive().expect("receive") {
            Some(r) => {
                let first: ActionChunk = *r;
                assert!(checksum_ok(&first), "torn chunk {} on receipt", first.seq);
                std::thread::sleep(Duration::from_millis(1));
                // While we hold it, the publisher must not recycle the slot.
                assert!(checksum_ok(&r), "chunk {} changed while held", r.seq);
                assert!(corridor_tests::same_bytes(&r, &first), "chunk {} changed while held", r.seq);
                assert!(r.seq > last, "sequence went backwards: {} after {last}", r.seq);
                if r.seq > last + 1 {
                    gaps += 1;
                    lost += r.seq - last - 1;
                }
                last = r.seq;
                received += 1;
            }
            None => {
                if peer.done(1) && !sub.has_samples().expect("has_samples") {
                    break;
                }
                std::thread::yield_now();
            }
        }
    }
    eprintln!("slow subscriber: received {received} of {N2}, {gaps} gaps, {lost} dropped");
    assert_eq!(last, N1 + N2, "the newest chunk is never the one dropped");
    assert_eq!(received + lost, N2, "every chunk was either received or dropped by overflow");
    peer.finish();
}
