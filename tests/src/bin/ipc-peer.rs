//! `ipc-peer`: the publishing side of the cross-process zero-copy tests (tests/ipc_zero_copy.rs).
//!
//! ```text
//! ipc-peer --prefix P [--buffer B] [--window W] [--phases N1,N2,...] [--report-loans M]
//! ```
//! Opens the corridor services under `P` (subscriber queue depth `B`), waits for a subscriber on
//! `{P}/chunk`, then for each phase publishes the next `Ni` chunks with
//! [`corridor_ipc::Publisher::publish_with`]: the fill closure writes the self-checking pattern
//! ([`corridor_tests::fill_pattern`]) directly into the loaned sample and checks that the loaned
//! pointer lies in a shared mapping of a `/dev/shm` file of this process. With `--window W > 0`
//! it never runs more than `W` chunks ahead of the subscriber's acknowledgement (the subscriber
//! publishes the last sequence it consumed as `Observation::seq` on `{P}/observation`).
//! A counting global allocator (corridor-testkit) counts heap allocations, on any thread,
//! during the publishing loops.
//!
//! Prints `LOAN seq path offset` for the first `M` chunks, then per phase `PHASE i sent n`,
//! `NOT_IN_SHM n`, `ALLOCS n`, `DONE i`; between phases and before exiting it waits for a line
//! (or EOF) on stdin.
use std::io::BufRead;
use std::time::{Duration, Instant};

use corridor::ActionChunk;
use corridor_ipc::{flags, Channel, Services, ServicesConfig};
use corridor_testkit::{AllocScope, CountingAlloc};
use corridor_tests::{fill_pattern, find_mapping, read_maps};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::new();

/// The publishing side of the cross-process zero-copy tests.
#[derive(Debug, clap::Parser)]
#[command(name = "ipc-peer")]
struct Cli {
    /// iceoryx2 service-name prefix.
    #[arg(long)]
    prefix: String,
    /// Subscriber queue depth of the services [range: 1 <= x <= 1024]
    #[arg(long, default_value_t = 4, value_parser = flags::int::<usize>(1, 1024))]
    buffer: usize,
    /// Chunks at most ahead of the subscriber's acknowledgement; 0: no limit
    /// [range: 0 <= x <= 1000000000]
    #[arg(long, default_value_t = 0, value_parser = flags::int::<u64>(0, 1_000_000_000))]
    window: u64,
    /// Print `LOAN seq path offset` for this many first chunks [range: 0 <= x <= 1000000]
    #[arg(long = "report-loans", default_value_t = 0, value_parser = flags::int::<usize>(0, 1_000_000))]
    report: usize,
    /// Chunks of each phase, comma separated [range: 1 <= x <= 100000000]
    #[arg(long, value_delimiter = ',', default_value = "1000", value_parser = flags::int::<u64>(1, 100_000_000))]
    phases: Vec<u64>,
}

fn main() {
    if let Err(e) = run() {
        eprintln!("ipc-peer: error: {e}");
        std::process::exit(2);
    }
}

/// What ends the peer, one line on stderr.
#[derive(Debug, thiserror::Error)]
enum PeerError {
    #[error(transparent)]
    Ipc(#[from] corridor_ipc::IpcError),
    #[error("no subscriber on the chunk service within 30 s")]
    NoSubscriber,
    #[error("{0}")]
    Maps(#[source] std::io::Error),
    #[error("no acknowledgement past {0} within 30 s")]
    NoAck(u64),
    #[error("publish {seq}: {source}")]
    Publish {
        seq: u64,
        #[source]
        source: corridor_ipc::PublishError<std::convert::Infallible>,
    },
}

fn run() -> Result<(), PeerError> {
    let Cli { prefix, buffer, window, report, phases } = <Cli as clap::Parser>::parse();

    let cfg = ServicesConfig { prefix, subscriber_buffer: buffer, ..ServicesConfig::default() };
    let services = Services::builder().config(cfg).node_name("ipc-peer").open()?;
    let publisher = services.chunk_publisher()?;
    let acks = services.observation_subscriber()?;
    let t0 = Instant::now();
    while services.participants(Channel::Chunk).subscribers == 0 {
        if t0.elapsed() > Duration::from_secs(30) {
            return Err(PeerError::NoSubscriber);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    // The data segment holding every sample this publisher can loan is mapped when the
    // publisher is created; read the maps once, before the loops, so the loops allocate nothing.
    let maps = read_maps(None).map_err(PeerError::Maps)?;
    let mut loans: Vec<(u64, usize, u64)> = Vec::with_capacity(report);
    let stdin = std::io::stdin();
    let mut line = String::with_capacity(64);

    let mut seq = 0u64;
    let mut acked = 0u64;
    // Allocations inside the fill closures, over all phases so far.
    let mut in_fill = 0u64;
    for (i, &n) in phases.iter().enumerate() {
        let mut not_in_shm = 0u64;
        let phase = AllocScope::start();
        for _ in 0..n {
            seq += 1;
            if window > 0 {
                let wait = Instant::now();
                while seq - acked > window {
                    while let Ok(Some(a)) = acks.try_receive() {
                        acked = acked.max(a.seq);
                    }
                    if wait.elapsed() > Duration::from_secs(30) {
                        return Err(PeerError::NoAck(acked));
                    }
                    std::hint::spin_loop();
                }
            }
            let s = seq;
            let r = publisher.publish_with(|c: &mut ActionChunk| {
                let addr = c as *mut ActionChunk as usize;
                match find_mapping(&maps, addr, core::mem::size_of::<ActionChunk>()) {
                    Some(m) if m.is_posix_shm() => {
                        if loans.len() < report {
                            let idx = maps.iter().position(|x| x == m).unwrap_or(usize::MAX);
                            loans.push((s, idx, m.file_offset(addr)));
                        }
                    }
                    _ => not_in_shm += 1,
                }
                let fill = AllocScope::start();
                fill_pattern(c, s);
                in_fill += fill.global().events();
                Ok::<(), std::convert::Infallible>(())
            });
            r.map_err(|source| PeerError::Publish { seq: s, source })?;
        }
        let allocs = phase.global().events();
        for (s, idx, off) in loans.drain(..) {
            println!("LOAN {s} {} {off}", maps.get(idx).map(|m| m.path.as_str()).unwrap_or("?"));
        }
        println!("PHASE {i} sent {n}");
        println!("NOT_IN_SHM {not_in_shm}");
        println!("ALLOCS {allocs}");
        println!("ALLOCS_IN_FILL {in_fill}");
        println!("DONE {i}");
        line.clear();
        let _ = stdin.lock().read_line(&mut line); // go on (or exit) when told / on EOF
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
