//! Cross-process test helpers: locating the workspace binaries, child-process guards, parsing
//! `/proc/<pid>/maps`, a self-checking chunk payload, and a telemetry/observation watcher.
//!
//! Used by `tests/ipc_zero_copy.rs`, `tests/faults.rs`, the `ipc-peer` helper binary and the
//! `bench-ipc` benchmark.

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use corridor::{ActionChunk, Observation, Telemetry, D_MAX, K_MAX, T_MAX};

/// Workspace root (the parent of this crate).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(".."))
}

/// The command that builds the binaries the fault tests drive.
pub const BUILD_HINT: &str = "cargo build -p corridor-executor-app -p corridor-model --bin corridor-executor --bin corridor-policy";

/// Path of a workspace binary (`corridor-executor`, `corridor-policy`): `$CORRIDOR_BIN_DIR` if
/// set, else `target/debug` (what `make test` / `cargo test --workspace` builds), else
/// `target/release`. Panics — failing the test, never skipping it — when it is missing.
pub fn workspace_bin(name: &str) -> PathBuf {
    let mut dirs = Vec::new();
    if let Some(d) = std::env::var_os("CORRIDOR_BIN_DIR") {
        dirs.push(PathBuf::from(d));
    }
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| workspace_root().join("target"));
    dirs.push(target.join("debug"));
    dirs.push(target.join("release"));
    for d in &dirs {
        let p = d.join(name);
        if p.is_file() {
            return p;
        }
    }
    panic!("binary `{name}` not found in {dirs:?}; build it first with `{BUILD_HINT}` (or `cargo test --workspace`, which builds every binary)");
}

/// A service prefix no other test (or other engineer's run) uses.
pub fn unique_prefix(tag: &str) -> String {
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    format!("cvt_{tag}_{}_{}_{nanos}", std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

/// Poll `f` every millisecond until it returns `Some`, or fail after `timeout` with `what`.
pub fn wait_for<T>(timeout: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> Result<T, String> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Ok(v);
        }
        if Instant::now() >= end {
            return Err(format!("timed out after {timeout:?} waiting for {what}"));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

// ---------------------------------------------------------------------------------------------
// Child processes

/// A child process that is killed (SIGKILL) and reaped when dropped, so a failing test leaves
/// no process behind.
#[derive(Debug)]
pub struct Proc {
    /// What it is (for messages).
    pub name: String,
    child: Option<Child>,
}

impl Proc {
    /// Spawn `cmd` (stdin null, stdout/stderr as configured by the caller or to a log file).
    pub fn spawn(name: &str, cmd: &mut Command) -> Self {
        let child = cmd.spawn().unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Self { name: name.to_owned(), child: Some(child) }
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map(Child::id).unwrap_or(0)
    }

    /// The child's stdout (if piped), taken once.
    pub fn take_stdout(&mut self) -> Option<ChildStdout> {
        self.child.as_mut().and_then(|c| c.stdout.take())
    }

    /// Its stderr, when spawned with `Stdio::piped()`.
    pub fn take_stderr(&mut self) -> Option<std::process::ChildStderr> {
        self.child.as_mut().and_then(|c| c.stderr.take())
    }

    /// The child's stdin (if piped), taken once.
    pub fn take_stdin(&mut self) -> Option<std::process::ChildStdin> {
        self.child.as_mut().and_then(|c| c.stdin.take())
    }

    /// Send a signal.
    pub fn signal(&self, sig: libc::c_int) {
        if let Some(c) = &self.child {
            // SAFETY: kill(2) on our own child's pid; no memory is involved.
            let rc = unsafe { libc::kill(c.id() as libc::pid_t, sig) };
            assert_eq!(rc, 0, "kill({}, {sig}) failed", self.name);
        }
    }

    /// Whether it has exited (reaps it if so).
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child.as_mut().and_then(|c| c.try_wait().ok().flatten())
    }

    /// Wait for the exit, at most `timeout` (then SIGKILL and fail).
    pub fn wait_timeout(&mut self, timeout: Duration) -> Result<ExitStatus, String> {
        let name = self.name.clone();
        let r = wait_for(timeout, &format!("{name} to exit"), || self.try_wait());
        if r.is_err() {
            self.kill();
        }
        r
    }

    /// SIGTERM and wait (bounded) for a clean exit.
    pub fn terminate(&mut self, timeout: Duration) -> Result<ExitStatus, String> {
        self.signal(libc::SIGTERM);
        self.wait_timeout(timeout)
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Forward a child's stdout lines into a channel from a reader thread.
pub fn line_reader(out: ChildStdout) -> std::sync::mpsc::Receiver<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines() {
            match line {
                Ok(l) => {
                    if tx.send(l).is_err() {
                        return;
                    }
                }
                Err(_) => return,
            }
        }
    });
    rx
}

// ---------------------------------------------------------------------------------------------
// /proc/<pid>/maps

/// One line of `/proc/<pid>/maps`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mapping {
    /// First address.
    pub start: usize,
    /// One past the last address.
    pub end: usize,
    /// Permissions (`rw-s`, …).
    pub perms: String,
    /// Offset of `start` in the mapped file.
    pub offset: u64,
    /// Mapped file or pseudo-path (`[heap]`, `[stack]`, empty for anonymous).
    pub path: String,
}

impl Mapping {
    /// Whether `addr..addr+len` lies inside.
    pub fn contains(&self, addr: usize, len: usize) -> bool {
        addr >= self.start && addr.saturating_add(len) <= self.end
    }
    /// A shared mapping (`s` flag) of a POSIX shared-memory file under `/dev/shm`.
    pub fn is_posix_shm(&self) -> bool {
        self.path.starts_with("/dev/shm/") && self.perms.ends_with('s')
    }
    /// File offset of `addr` (which must lie inside).
    pub fn file_offset(&self, addr: usize) -> u64 {
        self.offset + (addr - self.start) as u64
    }
}

/// Parse `/proc/<pid>/maps` (`None`: this process).
pub fn read_maps(pid: Option<u32>) -> std::io::Result<Vec<Mapping>> {
    let path = match pid {
        Some(p) => format!("/proc/{p}/maps"),
        None => "/proc/self/maps".to_owned(),
    };
    let text = std::fs::read_to_string(path)?;
    Ok(text.lines().filter_map(parse_maps_line).collect())
}

fn parse_maps_line(line: &str) -> Option<Mapping> {
    // start-end perms offset dev inode path
    let mut it = line.splitn(6, ' ');
    let range = it.next()?;
    let perms = it.next()?.to_owned();
    let offset = u64::from_str_radix(it.next()?, 16).ok()?;
    let _dev = it.next()?;
    let _inode = it.next()?;
    let path = it.next().unwrap_or("").trim().to_owned();
    let (s, e) = range.split_once('-')?;
    Some(Mapping { start: usize::from_str_radix(s, 16).ok()?, end: usize::from_str_radix(e, 16).ok()?, perms, offset, path })
}

/// The mapping holding `addr..addr+len`, if any.
pub fn find_mapping(maps: &[Mapping], addr: usize, len: usize) -> Option<&Mapping> {
    maps.iter().find(|m| m.contains(addr, len))
}

/// Where `ptr` lives in this process: `Some((shm file, file offset))` when the whole `T` lies
/// in a shared mapping of a `/dev/shm` file, `None` otherwise (heap, stack, anonymous, …).
pub fn shm_location_of<T>(ptr: *const T, maps: &[Mapping]) -> Option<(String, u64)> {
    let addr = ptr as usize;
    let m = find_mapping(maps, addr, core::mem::size_of::<T>())?;
    m.is_posix_shm().then(|| (m.path.clone(), m.file_offset(addr)))
}

/// The `/dev/shm` files a process has mapped right now.
pub fn shm_files_mapped_by(pid: u32) -> BTreeSet<PathBuf> {
    read_maps(Some(pid)).map(|m| m.into_iter().filter(|m| m.path.starts_with("/dev/shm/")).map(|m| PathBuf::from(m.path)).collect()).unwrap_or_default()
}

/// The entries of `/dev/shm` now.
pub fn dev_shm_entries() -> BTreeSet<PathBuf> {
    std::fs::read_dir("/dev/shm").map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect()).unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------
// Self-checking payload

/// A checksum over every field of the chunk except `obs_time_ns`, which carries it.
pub fn checksum(c: &ActionChunk) -> u64 {
    #[inline]
    fn mix(h: u64, w: u64) -> u64 {
        (h ^ w).wrapping_mul(0x0000_0100_0000_01b3).rotate_left(29)
    }
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for w in [c.seq, c.obs_seq, c.send_time_ns, c.step_period_ns, c.t as u64, c.d as u64, c.k as u64, c.flags as u64] {
        h = mix(h, w);
    }
    for row in &c.actions {
        for pair in row.chunks_exact(2) {
            h = mix(h, (pair[0].to_bits() as u64) << 32 | pair[1].to_bits() as u64);
        }
    }
    for a in &c.anchors {
        for x in a {
            h = mix(h, x.to_bits() as u64);
        }
    }
    h
}

/// Fill every byte of the chunk in place with a pattern derived from `seq`, and store the
/// checksum in `obs_time_ns`. Allocates nothing and builds no buffer: each field is written
/// directly where `c` points (the loaned shared-memory sample, in the publisher).
pub fn fill_pattern(c: &mut ActionChunk, seq: u64) {
    let mut x = seq.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    c.seq = seq;
    c.obs_seq = next();
    c.send_time_ns = next();
    c.step_period_ns = next();
    c.t = T_MAX as u32;
    c.d = D_MAX as u32;
    c.k = K_MAX as u32;
    c.flags = next() as u32;
    for row in c.actions.iter_mut() {
        for v in row.iter_mut() {
            *v = f32::from_bits((next() >> 40) as u32); // arbitrary bits, NaNs included
        }
    }
    for a in c.anchors.iter_mut() {
        for v in a.iter_mut() {
            *v = f32::from_bits(next() as u32);
        }
    }
    c.obs_time_ns = checksum(c);
}

/// Bitwise equality of two chunks (NaN payloads included, unlike `==`).
pub fn same_bytes(a: &ActionChunk, b: &ActionChunk) -> bool {
    checksum(a) == checksum(b)
        && a.obs_time_ns == b.obs_time_ns
        && a.actions.iter().flatten().zip(b.actions.iter().flatten()).all(|(x, y)| x.to_bits() == y.to_bits())
        && a.anchors.iter().flatten().zip(b.anchors.iter().flatten()).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Whether the chunk's checksum matches its content.
pub fn checksum_ok(c: &ActionChunk) -> bool {
    c.obs_time_ns == checksum(c)
}

// ---------------------------------------------------------------------------------------------
// Watching an executor from outside

/// Panda joint velocity limits (rad/s), the arm the executor drives (`corridor_arm::ArmLimits::panda`).
pub const PANDA_QD_MAX: [f64; 7] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];

/// Executor state values of `Telemetry::state`, from the wire contract
/// (`corridor::msg::ExecutorState`).
pub mod state {
    use corridor::ExecutorState;
    /// Idle.
    pub const IDLE: u32 = ExecutorState::Idle as u32;
    /// Nominal.
    pub const NOMINAL: u32 = ExecutorState::Nominal as u32;
    /// Stopping.
    pub const STOPPING: u32 = ExecutorState::Stopping as u32;
    /// Holding.
    pub const HOLDING: u32 = ExecutorState::Holding as u32;
    /// Latched.
    pub const LATCHED: u32 = ExecutorState::Latched as u32;
    /// Name of a state value.
    pub fn name(s: u32) -> &'static str {
        ExecutorState::from_u32(s).map_or("?", ExecutorState::name)
    }
}

/// Fault-counter indices of `Telemetry::faults`, taken from the executor itself
/// (`corridor_executor::Fault`), so the tests and the executor cannot disagree.
pub mod fault {
    use corridor::FaultClass;
    use corridor_executor::Fault;
    /// Stateless class `i` (`corridor::ChunkError::class`).
    pub const fn invalid(i: usize) -> usize {
        Fault::Invalid(i as u8).index()
    }
    /// seq_duplicate.
    pub const SEQ_DUPLICATE: usize = FaultClass::SeqDuplicate.index();
    /// seq_regression.
    pub const SEQ_REGRESSION: usize = FaultClass::SeqRegression.index();
    /// obs_too_old.
    pub const OBS_TOO_OLD: usize = FaultClass::ObsTooOld.index();
    /// obs_from_future.
    pub const OBS_FROM_FUTURE: usize = FaultClass::ObsFromFuture.index();
    /// obs_unknown.
    pub const OBS_UNKNOWN: usize = FaultClass::ObsUnknown.index();
    /// corridor_ceiling.
    pub const CORRIDOR_CEILING: usize = FaultClass::CorridorCeiling.index();
    /// corridor_violation.
    pub const CORRIDOR_VIOLATION: usize = FaultClass::CorridorViolation.index();
    /// stale_chunk.
    pub const STALE: usize = FaultClass::StaleChunk.index();
    /// ik_failure.
    pub const IK_FAILURE: usize = FaultClass::IkFailure.index();
    /// chunk_while_latched.
    pub const WHILE_LATCHED: usize = FaultClass::ChunkWhileLatched.index();
    /// plan_mismatch.
    pub const PLAN_MISMATCH: usize = FaultClass::PlanMismatch.index();
    /// chunk_flood.
    pub const CHUNK_FLOOD: usize = FaultClass::ChunkFlood.index();
    /// policy_gone.
    pub const POLICY_GONE: usize = FaultClass::PolicyGone.index();
    /// obs_digest.
    pub const OBS_DIGEST: usize = FaultClass::ObsDigest.index();
    /// Names as the executor prints them.
    pub fn name(i: usize) -> String {
        Fault::name_of(i).to_owned()
    }
}

/// Subscribes to an executor's telemetry and observations (default service sizing, like the
/// executor and the policy) and keeps what it saw.
#[derive(Debug)]
pub struct Watch {
    /// The test's own node and services.
    pub services: corridor_ipc::Services,
    tel: corridor_ipc::Subscriber<Telemetry>,
    obs: corridor_ipc::Subscriber<Observation>,
    /// Latest telemetry.
    pub last: Option<Telemetry>,
    /// Every telemetry record received (state, counters over time).
    pub telemetry: Vec<Telemetry>,
    /// Every observation received.
    pub observations: Vec<Observation>,
}

impl Watch {
    /// Open the services under `prefix` as node `name`.
    pub fn new(prefix: &str, name: &str) -> Self {
        let services = corridor_ipc::Services::builder().prefix(prefix).node_name(name).open().unwrap_or_else(|e| panic!("watch: {e}"));
        let tel = services.telemetry_subscriber().unwrap_or_else(|e| panic!("watch: {e}"));
        let obs = services.observation_subscriber().unwrap_or_else(|e| panic!("watch: {e}"));
        Self { services, tel, obs, last: None, telemetry: Vec::new(), observations: Vec::new() }
    }

    /// Take everything pending.
    pub fn pump(&mut self) {
        while let Ok(Some(t)) = self.tel.try_receive() {
            self.last = Some(*t);
            self.telemetry.push(*t);
        }
        while let Ok(Some(o)) = self.obs.try_receive() {
            self.observations.push(*o);
        }
    }

    /// Pump until `pred` holds for the latest telemetry; returns it.
    pub fn until(&mut self, timeout: Duration, what: &str, mut pred: impl FnMut(&Telemetry) -> bool) -> Result<Telemetry, String> {
        let r = wait_for(timeout, what, || {
            self.pump();
            self.last.filter(|t| pred(t))
        });
        r.map_err(|e| match self.last {
            Some(t) => format!("{e}; last telemetry: state {}, accepted {}, faults {:?}, transitions {:?}", state::name(t.state), t.chunks_accepted, nonzero_faults(&t), t.transitions_into),
            None => format!("{e}; no telemetry received"),
        })
    }

    /// Latest observation.
    pub fn last_observation(&mut self) -> Option<Observation> {
        self.pump();
        self.observations.last().copied()
    }
}

/// `name=count` for the non-zero fault counters.
pub fn nonzero_faults(t: &Telemetry) -> Vec<(String, u64)> {
    t.faults.iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, c)| (fault::name(i), *c)).collect()
}

/// Start `corridor-executor` on the kinematic mock plant with wall clock, many episodes (so it
/// runs until terminated), a config file and a prefix; stdout/stderr to `log_dir`.
pub fn spawn_executor(prefix: &str, config: &Path, log_dir: &Path, tag: &str, summary: Option<&Path>) -> Proc {
    spawn_executor_on("mock", prefix, config, log_dir, tag, summary)
}

/// [`spawn_executor`] on another plant (`mock` or `mujoco`).
pub fn spawn_executor_on(plant: &str, prefix: &str, config: &Path, log_dir: &Path, tag: &str, summary: Option<&Path>) -> Proc {
    let mut cmd = Command::new(workspace_bin("corridor-executor"));
    cmd.args(["--plant", plant, "--task", "pick_place", "--episodes", "100000", "--clock", "wall", "--prefix", prefix])
        .arg("--config")
        .arg(config)
        .stdin(Stdio::null())
        .stdout(log_file(log_dir, &format!("{tag}.out")))
        .stderr(log_file(log_dir, &format!("{tag}.err")));
    if let Some(s) = summary {
        cmd.arg("--summary-json").arg(s);
    }
    Proc::spawn(tag, &mut cmd)
}

/// Start `corridor-policy --mode expert` answering every observation (`--threshold 1`, so a
/// short staleness limit never fires while it is healthy).
pub fn spawn_policy(prefix: &str, log_dir: &Path, tag: &str) -> Proc {
    let mut cmd = Command::new(workspace_bin("corridor-policy"));
    cmd.args(["--mode", "expert", "--prefix", prefix, "--threshold", "1.0"])
        .stdin(Stdio::null())
        .stdout(log_file(log_dir, &format!("{tag}.out")))
        .stderr(log_file(log_dir, &format!("{tag}.err")));
    Proc::spawn(tag, &mut cmd)
}

fn log_file(dir: &Path, name: &str) -> Stdio {
    match std::fs::File::create(dir.join(name)) {
        Ok(f) => Stdio::from(f),
        Err(_) => Stdio::null(),
    }
}

/// A fresh folder for one test's logs and config files (under the target directory).
pub fn test_dir(prefix: &str) -> PathBuf {
    let d = workspace_root().join("target").join("corridor-tests").join(prefix);
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("cannot create {}: {e}", d.display()));
    d
}

/// Let iceoryx2 remove the resources of dead nodes (processes that died without cleaning up):
/// [`corridor_ipc::cleanup_dead_nodes`], waiting at most 100 ms per node another process is
/// removing. Returns (nodes seen dead, cleaned, failed) as reported by iceoryx2.
pub fn cleanup_dead_nodes() -> (usize, u64, u64) {
    let r = corridor_ipc::cleanup_dead_nodes(Duration::from_millis(100));
    (r.dead, r.cleaned, r.failed)
}
