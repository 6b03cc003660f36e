//! The relay loop: one thread owns the iceoryx2 ports (they are not `Send`) and moves messages
//! between them and Zenoh.
//!
//! * **local → Zenoh**: each poll (`poll` apart, default 100 µs) takes what the local
//!   subscriber holds and puts it on the Zenoh key. Chunks and telemetry: only the newest (older
//!   pending ones are counted as dropped). Observations: every pending one, in order, because
//!   their flags (`OBS_FLAG_EPISODE_START`, `OBS_FLAG_REQUEST_CHUNK`) matter one by one and a
//!   policy drains and merges them itself; the local queue (4 deep, oldest overwritten) bounds
//!   them.
//! * **Zenoh → local**: Zenoh's receive thread drops each sample into a small inbox (chunks 1,
//!   telemetry 1, observations 4: the local services' own depth) that overwrites its oldest
//!   entry when full (counted as dropped) and wakes the loop, which checks the header
//!   ([`crate::wire::decode`]) and copies the payload straight into a loaned iceoryx2 sample.
//!
//! * **frames** (`--images`, both sides): the camera's `{prefix}/image` on the robot host goes
//!   to `{key}/image` and is published on the policy host's `{prefix}/image`, newest only each
//!   way (a 1-deep inbox), below the control data's priority so a 55 KB frame never holds up a
//!   chunk on the same link. The policy side judges each frame as it would a local one (camera
//!   names, episode, observation, age: `ImageFrame::check_for`).
//!
//! * **attached or not**: the robot side holds the executor's observation subscriber and the
//!   arm's chunk publisher only while a Zenoh peer subscribes to `{key}/observation` (a remote
//!   policy); the policy side subscribes to `{key}/observation` only while a local policy is
//!   there (the `Ports` type).
//!
//! Nothing is queued for later: a message is either forwarded at once or dropped for a newer
//! one. Zenoh publishes the newest-only channels with `CongestionControl::Drop` (a stalled link
//! drops instead of blocking the loop) and the observations with `CongestionControl::Block`
//! (none may be lost; a link blocked for 5 s is closed by Zenoh, and the remote policy is then
//! gone). What a stalled TCP connection delivers late is bounded by the inboxes and
//! judged by the executor, which refuses a chunk whose observation is older than its
//! `max_obs_age_ms` and stops the arm when no valid chunk comes for `stale_after_ms`.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use corridor::msg::ImageFrame;
use corridor::{ActionChunk, Observation, Telemetry};
use corridor_ipc::{Channel, Publisher, PublisherState, Services, Subscriber};
use serde::Serialize;
use zenoh::bytes::ZBytes;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::wire::{self, Reason, WireMessage};
use crate::BridgeError;

/// Which host the bridge runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Next to the executor: local observation and telemetry out, chunks in.
    Robot,
    /// Next to the policy: local chunks out, observation and telemetry in.
    Policy,
}

impl Role {
    /// `robot` or `policy`.
    pub fn name(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Policy => "policy",
        }
    }
}

/// Everything a bridge run needs.
#[derive(Debug)]
pub struct BridgeConfig {
    /// Robot or policy side.
    pub role: Role,
    /// iceoryx2 service prefix (`{prefix}/chunk`, …).
    pub prefix: String,
    /// Zenoh key prefix (`{key_prefix}/chunk`, …); both sides must use the same.
    pub key_prefix: String,
    /// The Zenoh session configuration.
    pub zenoh: zenoh::Config,
    /// How often the local subscribers are polled.
    pub poll: Duration,
    /// How often a summary line is logged (zero: only at exit).
    pub report_every: Duration,
    /// Where the final summary goes as JSON (also written on a clean exit after an error).
    pub summary_json: Option<PathBuf>,
    /// Also relay the camera's frames (`{prefix}/image`, robot → policy), for a vision policy.
    pub images: bool,
}

/// Direction of a relayed channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Direction {
    /// iceoryx2 → Zenoh.
    #[serde(rename = "local_to_zenoh")]
    Out,
    /// Zenoh → iceoryx2.
    #[serde(rename = "zenoh_to_local")]
    In,
}

/// The counters of one relayed channel.
#[derive(Clone, Debug, Serialize)]
pub struct ChannelSummary {
    /// `chunk`, `observation`, `telemetry` or `image`.
    pub channel: &'static str,
    /// Which way.
    pub direction: Direction,
    /// Messages forwarded.
    pub forwarded: u64,
    /// Messages dropped because a newer one superseded them before they could be forwarded, or
    /// because they arrived while the side was detached (no policy to hand them to).
    pub dropped: u64,
    /// Messages refused (Zenoh → local only), by reason ([`Reason::name`]); zero counts left out.
    pub refused: std::collections::BTreeMap<&'static str, u64>,
    /// Forwarding failures (a loan, send or put that errored).
    pub failed: u64,
}

impl ChannelSummary {
    /// Total refusals.
    pub fn refused_total(&self) -> u64 {
        self.refused.values().sum()
    }
}

/// What a bridge run did.
#[derive(Clone, Debug, Serialize)]
pub struct BridgeSummary {
    /// Robot or policy.
    pub role: Role,
    /// iceoryx2 prefix.
    pub prefix: String,
    /// Zenoh key prefix.
    pub key_prefix: String,
    /// Seconds run.
    pub uptime_s: f64,
    /// Zenoh peers connected at the end.
    pub peers: usize,
    /// Per channel.
    pub channels: Vec<ChannelSummary>,
}

impl BridgeSummary {
    /// The channel `name` in `direction`.
    pub fn channel(&self, name: &str, direction: Direction) -> Option<&ChannelSummary> {
        self.channels.iter().find(|c| c.channel == name && c.direction == direction)
    }

    /// One line for the log.
    pub fn line(&self) -> String {
        let mut s = format!("bridge {} ({} ↔ {}), {:.0} s, {} peer(s):", self.role.name(), self.prefix, self.key_prefix, self.uptime_s, self.peers);
        for c in &self.channels {
            let arrow = match c.direction {
                Direction::Out => "→ zenoh",
                Direction::In => "← zenoh",
            };
            s.push_str(&format!(" {} {arrow}: {} forwarded, {} dropped, {} refused", c.channel, c.forwarded, c.dropped, c.refused_total()));
            if c.failed > 0 {
                s.push_str(&format!(", {} failed", c.failed));
            }
            s.push(';');
        }
        s.pop();
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Counters shared with Zenoh's receive threads

#[derive(Debug, Default)]
struct Counters {
    forwarded: AtomicU64,
    dropped: AtomicU64,
    failed: AtomicU64,
    refused: [AtomicU64; Reason::ALL.len()],
    /// A refusal reason already logged (each is logged once, then only counted).
    logged: [AtomicBool; Reason::ALL.len()],
    failure_logged: AtomicBool,
}

impl Counters {
    fn summary(&self, channel: &'static str, direction: Direction) -> ChannelSummary {
        let refused = Reason::ALL
            .iter()
            .filter_map(|r| {
                let n = self.refused[r.index()].load(Ordering::Relaxed);
                (n > 0).then_some((r.name(), n))
            })
            .collect();
        ChannelSummary {
            channel,
            direction,
            forwarded: self.forwarded.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            refused,
            failed: self.failed.load(Ordering::Relaxed),
        }
    }

    fn refuse(&self, channel: &str, e: &wire::WireError) {
        let r = e.reason();
        self.refused[r.index()].fetch_add(1, Ordering::Relaxed);
        if !self.logged[r.index()].swap(true, Ordering::Relaxed) {
            tracing::warn!("refused a {channel} from Zenoh: {e} (not forwarded; further refusals for this reason are only counted)");
        }
    }

    fn fail(&self, what: &str, e: &dyn std::fmt::Display) {
        self.failed.fetch_add(1, Ordering::Relaxed);
        if !self.failure_logged.swap(true, Ordering::Relaxed) {
            tracing::warn!("{what}: {e} (further failures are only counted)");
        }
    }
}

/// Wakes the loop when Zenoh delivered something.
#[derive(Debug, Default)]
struct Wake {
    pending: Mutex<bool>,
    cv: Condvar,
}

impl Wake {
    fn lock(&self) -> MutexGuard<'_, bool> {
        // A poisoned flag is still a flag: the panicking thread only ever set it.
        self.pending.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn notify(&self) {
        *self.lock() = true;
        self.cv.notify_one();
    }
    /// Wait until notified or `timeout` passed; clears the flag.
    fn wait(&self, timeout: Duration) {
        let mut g = self.lock();
        if !*g {
            g = match self.cv.wait_timeout(g, timeout) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
        *g = false;
    }
}

/// Zenoh samples waiting for the loop: at most `capacity`, the oldest dropped when full.
#[derive(Debug)]
struct Inbox {
    queue: Mutex<VecDeque<ZBytes>>,
    capacity: usize,
    counters: Arc<Counters>,
    wake: Arc<Wake>,
}

impl Inbox {
    fn lock(&self) -> MutexGuard<'_, VecDeque<ZBytes>> {
        self.queue.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn push(&self, payload: ZBytes) {
        {
            let mut q = self.lock();
            if q.len() >= self.capacity {
                q.pop_front();
                self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
            q.push_back(payload);
        }
        self.wake.notify();
    }
    fn pop(&self) -> Option<ZBytes> {
        self.lock().pop_front()
    }
}

// ---------------------------------------------------------------------------------------------
// The two kinds of relayed channel

/// Which local samples go out per poll.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Take {
    /// Only the newest; the older pending ones are dropped.
    Newest,
    /// Every pending one, in order.
    All,
}

/// local → Zenoh.
struct Outbound<T: WireMessage> {
    /// The local subscriber; `None` while the side is detached (robot side: no remote policy).
    sub: Option<Subscriber<T>>,
    publisher: zenoh::pubsub::Publisher<'static>,
    take: Take,
    counters: Arc<Counters>,
}

impl<T: WireMessage> std::fmt::Debug for Outbound<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbound").field("service", &T::SERVICE).field("take", &self.take).finish_non_exhaustive()
    }
}

impl<T: WireMessage> Outbound<T> {
    fn new(session: &Session, sub: Option<Subscriber<T>>, key: String, take: Take, priority: Priority, express: bool) -> Result<Self, BridgeError> {
        // Newest-only channels drop when Zenoh's queue is full (a newer message supersedes the
        // lost one anyway). A channel forwarding every message (observations: their flags count
        // one by one) waits for room instead: `Drop` loses a message silently once the queue has
        // been full for 1 ms (a transmit thread starved of CPU while a lockstep executor
        // publishes a burst), and a lost request or episode start leaves the executor waiting.
        let congestion = match take {
            Take::Newest => CongestionControl::Drop,
            Take::All => CongestionControl::Block,
        };
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .priority(priority)
            .express(express)
            .wait()
            .map_err(|e| BridgeError::Zenoh { what: format!("cannot declare a publisher on `{key}`"), msg: crate::zenoh_msg(&e) })?;
        Ok(Self { sub, publisher, take, counters: Arc::default() })
    }

    fn put(&self, msg: &T) {
        let mut buf = Vec::new();
        wire::encode(msg, &mut buf);
        match self.publisher.put(buf).wait() {
            Ok(()) => {
                self.counters.forwarded.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.counters.fail(&format!("cannot put a {} on Zenoh", T::SERVICE), &e),
        }
    }

    /// Forward what is pending; returns how many went out.
    fn pump(&self) -> usize {
        let Some(sub) = &self.sub else { return 0 };
        match self.take {
            Take::Newest => match sub.try_receive_latest() {
                Ok((Some(m), skipped)) => {
                    self.counters.dropped.fetch_add(skipped as u64, Ordering::Relaxed);
                    self.put(&m);
                    1
                }
                Ok((None, _)) => 0,
                Err(e) => {
                    self.counters.fail(&format!("cannot receive a local {}", T::SERVICE), &e);
                    0
                }
            },
            Take::All => {
                let mut n = 0;
                // Bounded by the local queue's depth: the publisher overwrites, it never grows.
                loop {
                    match sub.try_receive() {
                        Ok(Some(m)) => {
                            self.put(&m);
                            n += 1;
                        }
                        Ok(None) => return n,
                        Err(e) => {
                            self.counters.fail(&format!("cannot receive a local {}", T::SERVICE), &e);
                            return n;
                        }
                    }
                }
            }
        }
    }
}

/// Zenoh → local.
struct Inbound<T: WireMessage> {
    inbox: Arc<Inbox>,
    key: String,
    /// The local publisher; `None` while the side is detached (robot side: no remote policy):
    /// what arrives then is dropped.
    publisher: Option<Publisher<T>>,
    /// The Zenoh subscriber; `None` while not subscribed (policy side, observations: no local
    /// policy). Dropping it undeclares it.
    sub: Option<zenoh::pubsub::Subscriber<()>>,
}

impl<T: WireMessage> std::fmt::Debug for Inbound<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inbound").field("service", &T::SERVICE).field("capacity", &self.inbox.capacity).finish_non_exhaustive()
    }
}

impl<T: WireMessage> Inbound<T> {
    /// Not yet subscribed on Zenoh ([`Inbound::subscribe`]).
    fn new(publisher: Option<Publisher<T>>, key: String, capacity: usize, wake: Arc<Wake>) -> Self {
        let inbox = Arc::new(Inbox { queue: Mutex::new(VecDeque::with_capacity(capacity)), capacity, counters: Arc::default(), wake });
        Self { inbox, key, publisher, sub: None }
    }

    /// [`Inbound::new`] and subscribed at once.
    fn subscribed(session: &Session, publisher: Option<Publisher<T>>, key: String, capacity: usize, wake: Arc<Wake>) -> Result<Self, BridgeError> {
        let mut i = Self::new(publisher, key, capacity, wake);
        i.subscribe(session)?;
        Ok(i)
    }

    /// Declare the Zenoh subscriber (if not declared).
    fn subscribe(&mut self, session: &Session) -> Result<(), BridgeError> {
        if self.sub.is_some() {
            return Ok(());
        }
        let ib = self.inbox.clone();
        let key = self.key.clone();
        let sub = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                // A delete on the key carries no message.
                if sample.kind() == SampleKind::Put {
                    ib.push(sample.payload().clone());
                }
            })
            .wait()
            .map_err(|e| BridgeError::Zenoh { what: format!("cannot declare a subscriber on `{key}`"), msg: crate::zenoh_msg(&e) })?;
        self.sub = Some(sub);
        Ok(())
    }

    /// Undeclare the Zenoh subscriber; what it left in the inbox is dropped.
    fn unsubscribe(&mut self) {
        if let Some(sub) = self.sub.take() {
            if let Err(e) = sub.undeclare().wait() {
                tracing::warn!("undeclaring the Zenoh subscriber on `{}`: {}", self.key, crate::zenoh_msg(&e));
            }
        }
        while self.inbox.pop().is_some() {
            self.counters().dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn counters(&self) -> &Counters {
        &self.inbox.counters
    }

    /// Forward what arrived; returns how many went out.
    fn pump(&self) -> usize {
        let mut n = 0;
        // At most `capacity` entries are there, plus what arrives meanwhile (bounded by the
        // link's rate); each is handled at once.
        while let Some(payload) = self.inbox.pop() {
            let bytes = payload.to_bytes();
            let c = self.counters();
            match wire::decode::<T>(&bytes) {
                Err(e) => c.refuse(T::SERVICE, &e),
                Ok(p) => match &self.publisher {
                    // Detached: nobody local to hand it to.
                    None => {
                        c.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    Some(publisher) => match publisher.publish_with(|m| {
                        m.bytes_mut().copy_from_slice(p);
                        Ok::<(), std::convert::Infallible>(())
                    }) {
                        Ok(_) => {
                            c.forwarded.fetch_add(1, Ordering::Relaxed);
                            n += 1;
                        }
                        Err(e) => c.fail(&format!("cannot publish a {} locally", T::SERVICE), &e),
                    },
                },
            }
        }
        n
    }
}

/// The ports of one side.
///
/// Each side stands in for the other side's endpoint on its own bus only while that endpoint is
/// there, so that a lockstep executor waits for the remote policy as for a local one
/// ("attached"):
/// * robot side: while some remote peer subscribes to `{key}/observation` (a remote policy:
///   `corridor bridge policy` with a policy attached, or the Python SDK over Zenoh), the bridge
///   holds the executor's `{prefix}/observation` subscriber and the arm's one `{prefix}/chunk`
///   publisher, exactly what a local policy holds; without one it holds neither, so the
///   executor waits for a policy before its first episode, and a remote policy that leaves is a
///   chunk publisher that left: the executor's lost policy.
/// * policy side: while a local policy is there (a live `{prefix}/chunk` publisher and an
///   `{prefix}/observation` subscriber, what the executor waits for), the bridge subscribes to
///   `{key}/observation` on Zenoh; without one it does not, so the robot side sees no remote
///   policy.
enum Ports {
    Robot {
        // Kept for its lifetime: dropping it undeclares the listener. First, so that it is
        // dropped before the publisher it listens on (fields drop in order; the other way
        // round Zenoh logs an error for a listener the publisher already took along).
        _matching: zenoh::matching::MatchingListener<()>,
        obs: Outbound<Observation>,
        tel: Outbound<Telemetry>,
        chunk: Inbound<ActionChunk>,
        image: Option<Outbound<ImageFrame>>,
        /// A remote peer subscribes to `{key}/observation` (set by the matching listener).
        remote: Arc<AtomicBool>,
    },
    Policy {
        chunk: Outbound<ActionChunk>,
        obs: Inbound<Observation>,
        tel: Inbound<Telemetry>,
        image: Option<Inbound<ImageFrame>>,
        /// A local policy is there (set by the watcher thread, [`watch_local_policy`]).
        local: Arc<AtomicBool>,
    },
}

impl Ports {
    fn pump(&self) -> usize {
        match self {
            // Inbound first: a chunk waiting is what the arm needs soonest. A frame before the
            // observation on the policy side: a lockstep request's policy then finds its frame.
            Ports::Robot { obs, tel, chunk, image, .. } => chunk.pump() + obs.pump() + image.as_ref().map_or(0, |i| i.pump()) + tel.pump(),
            Ports::Policy { chunk, obs, tel, image, .. } => image.as_ref().map_or(0, |i| i.pump()) + obs.pump() + chunk.pump() + tel.pump(),
        }
    }

    /// Attach to or detach from the local bus as the other side's endpoint came or went.
    fn follow(&mut self, services: &Services, session: &Session) -> Result<(), BridgeError> {
        match self {
            Ports::Robot { obs, chunk, remote, .. } => {
                let want = remote.load(Ordering::Acquire);
                if want && chunk.publisher.is_none() {
                    // The subscriber first: once the executor sees the chunk publisher, its
                    // first observation has somewhere to go.
                    obs.sub = Some(services.observation_subscriber()?);
                    chunk.publisher = Some(services.chunk_publisher()?);
                    tracing::info!(
                        "remote policy there (a Zenoh subscriber of {}): holding {} and {} for it, as a local policy would",
                        obs.publisher.key_expr(),
                        services.service_name::<ActionChunk>(),
                        services.service_name::<Observation>()
                    );
                } else if !want && chunk.publisher.is_some() {
                    chunk.publisher = None;
                    obs.sub = None;
                    tracing::warn!(
                        "remote policy gone (no Zenoh subscriber of {} left): closed {}; the executor sees a lost policy",
                        obs.publisher.key_expr(),
                        services.service_name::<ActionChunk>()
                    );
                }
            }
            Ports::Policy { obs, local, .. } => {
                let want = local.load(Ordering::Acquire);
                if want && obs.sub.is_none() {
                    obs.subscribe(session)?;
                    tracing::info!("local policy there on {}: subscribed to {} for it", services.service_name::<ActionChunk>(), obs.key);
                } else if !want && obs.sub.is_some() {
                    obs.unsubscribe();
                    tracing::warn!("local policy gone from {}: unsubscribed from {}; the robot side sees a lost policy", services.service_name::<ActionChunk>(), obs.key);
                }
            }
        }
        Ok(())
    }

    fn summaries(&self) -> Vec<ChannelSummary> {
        match self {
            Ports::Robot { obs, tel, chunk, image, .. } => {
                let mut v = vec![
                    obs.counters.summary("observation", Direction::Out),
                    tel.counters.summary("telemetry", Direction::Out),
                    chunk.counters().summary("chunk", Direction::In),
                ];
                v.extend(image.as_ref().map(|i| i.counters.summary("image", Direction::Out)));
                v
            }
            Ports::Policy { chunk, obs, tel, image, .. } => {
                let mut v = vec![
                    chunk.counters.summary("chunk", Direction::Out),
                    obs.counters().summary("observation", Direction::In),
                    tel.counters().summary("telemetry", Direction::In),
                ];
                v.extend(image.as_ref().map(|i| i.counters().summary("image", Direction::In)));
                v
            }
        }
    }
}

/// Local depth of the observation inbox: the local services' subscriber queue depth.
const OBSERVATION_INBOX: usize = 4;

/// How often the policy side looks for its local policy: the executor's own period for
/// watching its policy, so a local policy that leaves is seen as soon on either host.
const LOCAL_POLICY_PERIOD: Duration = Duration::from_millis(50);

/// The policy side's watcher: every [`LOCAL_POLICY_PERIOD`] it asks iceoryx2 whether a local
/// policy is there (a live chunk publisher and an observation subscriber, the executor's own
/// test) and sets `present`, waking the loop on a change. Its own thread and node: the check
/// reads node files and allocates, which must not delay a chunk in the relay loop (and ports
/// of this flavour are single-threaded).
fn watch_local_policy(prefix: String, present: Arc<AtomicBool>, wake: Arc<Wake>, stop: Arc<AtomicBool>) -> Result<std::thread::JoinHandle<()>, BridgeError> {
    std::thread::Builder::new()
        .name("bridge-watch".into())
        .spawn(move || {
            let services = match Services::builder().prefix(prefix).node_name("corridor-bridge-policy-watch").open() {
                Ok(s) => s,
                Err(e) => {
                    tracing::error!("cannot watch for the local policy: {e}; observations are not relayed");
                    return;
                }
            };
            while !stop.load(Ordering::Relaxed) {
                let here = services.chunk_publisher_state() == PublisherState::Alive && services.participants(Channel::Observation).subscribers >= 1;
                if present.swap(here, Ordering::AcqRel) != here {
                    wake.notify();
                }
                std::thread::sleep(LOCAL_POLICY_PERIOD);
            }
        })
        .map_err(|e| BridgeError::Io { what: "cannot start the thread", path: "bridge-watch".into(), msg: e.to_string() })
}

/// Open the iceoryx2 services and the Zenoh session, then relay until `stop` is set. Returns
/// the counters (also logged every `report_every` and at the end).
pub fn run(cfg: BridgeConfig, stop: &AtomicBool) -> Result<BridgeSummary, BridgeError> {
    let node = format!("corridor-bridge-{}", cfg.role.name());
    let services = Services::builder().prefix(cfg.prefix.clone()).node_name(node).open()?;
    let key = |channel: &str| format!("{}/{channel}", cfg.key_prefix);
    for k in [key("chunk"), key("observation"), key("telemetry"), key("image")] {
        let ke = zenoh::key_expr::KeyExpr::try_from(k.as_str()).map_err(|e| BridgeError::KeyExpr { key: k.clone(), msg: crate::zenoh_msg(&e) })?;
        // A wildcard would subscribe to other arms' keys and cannot be put on.
        if ke.is_wild() {
            return Err(BridgeError::KeyExpr { key: k, msg: "wildcards (`*`, `**`, `$*`) are not allowed: one concrete key per arm".into() });
        }
    }
    // On the robot, a policy already commanding the arm is the error to report before anything
    // touches the network. The bridge takes the chunk publisher only once a remote policy is
    // there; taking it now to test would show the executor a policy that came and went.
    if cfg.role == Role::Robot && services.chunk_publisher_state() == PublisherState::Alive {
        return Err(BridgeError::ChunkPublisherHeld { service: services.service_name::<ActionChunk>() });
    }
    let session = zenoh::open(cfg.zenoh).wait().map_err(|e| BridgeError::Zenoh { what: "cannot open the Zenoh session".into(), msg: crate::zenoh_msg(&e) })?;
    let wake = Arc::new(Wake::default());
    let cameras = if cfg.images { Some(services.camera_services()?) } else { None };
    let watch_stop = Arc::new(AtomicBool::new(false));
    let mut watcher = None;
    // Control data (chunks, observations) at real-time priority, sent at once (express: not
    // batched); frames between them (sent at once, but a 55 KB frame must not delay a chunk);
    // telemetry below, batched, so it never delays a chunk on the same link. Frames and
    // telemetry are relayed whether or not a policy is attached: they are nobody's cue to start.
    let mut ports = match cfg.role {
        Role::Robot => {
            let obs = Outbound::new(&session, None, key("observation"), Take::All, Priority::RealTime, true)?;
            let remote = Arc::new(AtomicBool::new(false));
            let (r, w) = (remote.clone(), wake.clone());
            let matching = obs
                .publisher
                .matching_listener()
                .callback(move |m| {
                    r.store(m.matching(), Ordering::Release);
                    w.notify();
                })
                .wait()
                .map_err(|e| BridgeError::Zenoh { what: format!("cannot watch the subscribers of `{}`", key("observation")), msg: crate::zenoh_msg(&e) })?;
            Ports::Robot {
                obs,
                tel: Outbound::new(&session, Some(services.telemetry_subscriber()?), key("telemetry"), Take::Newest, Priority::DataLow, false)?,
                chunk: Inbound::subscribed(&session, None, key("chunk"), 1, wake.clone())?,
                image: match &cameras {
                    Some(c) => Some(Outbound::new(&session, Some(c.image_subscriber()?), key("image"), Take::Newest, Priority::InteractiveHigh, true)?),
                    None => None,
                },
                remote,
                _matching: matching,
            }
        }
        Role::Policy => {
            let local = Arc::new(AtomicBool::new(false));
            watcher = Some(watch_local_policy(cfg.prefix.clone(), local.clone(), wake.clone(), watch_stop.clone())?);
            Ports::Policy {
                chunk: Outbound::new(&session, Some(services.chunk_subscriber()?), key("chunk"), Take::Newest, Priority::RealTime, true)?,
                obs: Inbound::new(Some(services.observation_publisher()?), key("observation"), OBSERVATION_INBOX, wake.clone()),
                tel: Inbound::subscribed(&session, Some(services.telemetry_publisher()?), key("telemetry"), 1, wake.clone())?,
                image: match &cameras {
                    Some(c) => Some(Inbound::subscribed(&session, Some(c.image_publisher()?), key("image"), 1, wake.clone())?),
                    None => None,
                },
                local,
            }
        }
    };
    precise_sleeps();
    let channels = if cfg.images { "chunk,observation,telemetry,image" } else { "chunk,observation,telemetry" };
    let peers = || session.info().peers_zid().wait().count();
    tracing::info!(
        role = cfg.role.name(),
        "relaying iceoryx2 {}/{{{channels}}} ↔ Zenoh {}/{{{channels}}} (Zenoh id {}); polling every {} µs; {}",
        cfg.prefix,
        cfg.key_prefix,
        session.zid(),
        cfg.poll.as_micros(),
        match cfg.role {
            Role::Robot => "waiting for a remote policy before opening the chunk publisher",
            Role::Policy => "waiting for a local policy before subscribing to observations",
        }
    );
    let started = Instant::now();
    let summary = |ports: &Ports, peers: usize| BridgeSummary {
        role: cfg.role,
        prefix: cfg.prefix.clone(),
        key_prefix: cfg.key_prefix.clone(),
        uptime_s: started.elapsed().as_secs_f64(),
        peers,
        channels: ports.summaries(),
    };
    let mut next_report = started + cfg.report_every;
    let mut last_peers = 0usize;
    let mut next_peer_check = started;
    let mut failed = None;
    while !stop.load(Ordering::Relaxed) {
        if let Err(e) = ports.follow(&services, &session) {
            failed = Some(e);
            break;
        }
        let moved = ports.pump();
        let now = Instant::now();
        if now >= next_peer_check {
            next_peer_check = now + Duration::from_millis(500);
            let p = peers();
            if p != last_peers {
                if p > last_peers {
                    tracing::info!("Zenoh peer connected ({p} now)");
                } else {
                    tracing::warn!("Zenoh peer lost ({p} now): nothing is relayed until it is back; the executor stops the arm if chunks stay away");
                }
                last_peers = p;
            }
        }
        if !cfg.report_every.is_zero() && now >= next_report {
            next_report = now + cfg.report_every;
            tracing::info!("{}", summary(&ports, last_peers).line());
        }
        if moved == 0 {
            wake.wait(cfg.poll);
        }
    }
    let s = summary(&ports, peers());
    tracing::info!("stopping: {}", s.line());
    watch_stop.store(true, Ordering::Relaxed);
    if let Some(h) = watcher {
        let _ = h.join();
    }
    drop(ports);
    if let Err(e) = session.close().wait() {
        tracing::warn!("closing the Zenoh session: {e}");
    }
    if let Some(p) = &cfg.summary_json {
        let text = serde_json::to_string_pretty(&s).map_err(|e| BridgeError::Io { what: "cannot serialize the summary", path: p.display().to_string(), msg: e.to_string() })?;
        std::fs::write(p, text).map_err(|e| BridgeError::Io { what: "cannot write", path: p.display().to_string(), msg: e.to_string() })?;
    }
    match failed {
        Some(e) => Err(e),
        None => Ok(s),
    }
}

/// Timer slack of 1 µs for this thread, so a 100 µs poll sleeps ~100 µs, not the default
/// slack's extra 50 µs.
fn precise_sleeps() {
    // SAFETY: prctl(PR_SET_TIMERSLACK) takes an integer argument and touches no memory of ours;
    // it only changes this thread's timer slack. A failure leaves the default slack (harmless).
    let _ = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong) };
}
