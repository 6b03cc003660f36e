//! # corridor-ipc — iceoryx2 glue for the corridor messages
//!
//! Three publish/subscribe services, all opened (or created) at start-up by one [`Services`],
//! and the camera path's two, opened on request ([`Services::camera_services`]):
//!
//! | service                  | payload                         | who publishes | who subscribes |
//! |--------------------------|---------------------------------|---------------|----------------|
//! | `{prefix}/chunk`         | [`ActionChunk`]                 | policy        | executor       |
//! | `{prefix}/observation`   | [`Observation`]                 | executor      | policy         |
//! | `{prefix}/telemetry`     | [`Telemetry`]                   | executor      | tools          |
//! | `{prefix}/scene`         | [`SceneState`]                  | executor (sim)| camera         |
//! | `{prefix}/image`         | [`ImageFrame`]                  | camera        | vision policy  |
//!
//! The prefix defaults to [`DEFAULT_PREFIX`] (`"corridor"`); tests pass a unique one so they can
//! run in parallel without seeing each other's samples.
//!
//! ## Sizing and overflow behaviour
//! Everything is sized when the service is created ([`ServicesConfig`]): the subscriber queue
//! depth, the history a late subscriber gets, and the number of publishers, subscribers and
//! nodes. The services use iceoryx2's **safe overflow**: when a subscriber's queue is full, the
//! publisher overwrites the **oldest** unread sample with the newest, so a stalled reader never
//! blocks a writer and always finds the freshest data — what both a control loop (newest chunk)
//! and a policy (newest observation) want. The default history is 0: a process that joins late
//! does not get a stale chunk or observation replayed.
//!
//! If one process opens a service that another created, iceoryx2 treats the opener's settings
//! as minimum requirements; both processes should use the same [`ServicesConfig`] (the
//! defaults, in practice).
//!
//! ## One commanding publisher per arm, one executor per arm
//! `{prefix}/chunk` admits a single publisher ([`CHUNK_PUBLISHERS`]), whatever
//! [`ServicesConfig::max_publishers`] says (that applies to the camera services): a second
//! process that tries to command the arm gets
//! [`IpcError::ChunkPublisherTaken`] from [`Services::chunk_publisher`], while subscribers (the
//! executor, a recorder, telemetry readers) connect as before. A chunk service found with
//! another limit (created by a program with other settings) is refused
//! ([`IpcError::ChunkServiceShared`]), since iceoryx2 would accept it. A policy that was
//! SIGKILLed leaves its publisher registered until its dead node is cleaned up;
//! [`Services::chunk_publisher`] does that and retries for a bounded time
//! ([`ServicesBuilder::chunk_takeover_timeout`]), so its successor takes over.
//!
//! `{prefix}/observation` and `{prefix}/telemetry` admit a single publisher too
//! ([`EXECUTOR_PUBLISHERS`]), the executor (or, on a bus that reaches the executor only
//! over a network, the bridge that relays its messages): what a policy decides from must come
//! from the process that will check the chunk against it. A second publisher gets
//! [`IpcError::ExecutorPublisherTaken`] naming the holder, after the same dead-node take-over.
//!
//! ## Permissions
//! All files are owner-only (iceoryx2's defaults; see [`security`] for what iceoryx2 0.10 does
//! and does not offer, with references). [`ServicesBuilder::open`] refuses iceoryx2
//! directories another user controls, narrows the ones it owns to `0700`, and checks that its
//! own files have no group/other bits. Every corridor process must run as the same user.
//!
//! ## Hot-path contract
//! [`ServicesBuilder::open`] and the `*_publisher`/`*_subscriber` constructors allocate and may
//! take locks. Afterwards [`Subscriber::try_receive`], [`Subscriber::try_receive_latest`],
//! [`Publisher::publish_with`] and [`Publisher::send_copy`] do not allocate and never block:
//! they either return a sample, `None`, or an error value (all error types are `Copy`).
//! A publisher loans the sample for its next message ahead of time, right after each send (see
//! [Loan-ahead](Publisher#loan-ahead)): that is where a publish spends its loan, not before the
//! message goes out.
//!
//! ## Configuration and logging
//! The iceoryx2 [`Config`](iceoryx2::config::Config) is built in code (defaults) and handed to
//! the node, so iceoryx2 never searches for a config file and never prints its "no config file"
//! warning. Its log level is set to `Warn` unless the `IOX2_LOG_LEVEL` environment variable
//! says otherwise.
//!
//! ## Signals
//! By default the node installs **no** signal handlers ([`ServicesBuilder::handle_signals`]):
//! the process that owns the node decides how SIGINT/SIGTERM are handled (the policy and the
//! executor use their own flag).
#![warn(missing_docs)]

use core::fmt::Debug;
use core::ops::Deref;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use iceoryx2::node::{Node, NodeBuilder, NodeCreationFailure};
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{ipc, CallbackProgression, LogLevel, NodeName, ServiceName, SignalHandlingMode, ZeroCopySend};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;

pub use corridor::msg::{ActionChunk, ImageFrame, Observation, SceneState, Telemetry};

pub mod flags;
pub mod security;
pub mod stats;
pub mod time;

pub use security::{cleanup_dead_nodes, iceoryx2_config, DeadNodeCleanup};

/// Publishers the chunk service admits: one commanding process per arm.
pub const CHUNK_PUBLISHERS: usize = 1;

/// Publishers the observation and telemetry services admit: the executor (or the bridge that
/// relays its messages).
pub const EXECUTOR_PUBLISHERS: usize = 1;

/// How long [`Services::chunk_publisher`] keeps trying to take the chunk-publisher slot by
/// default (cleaning up dead nodes in between) before it reports the slot taken.
pub const CHUNK_TAKEOVER_TIMEOUT: Duration = Duration::from_secs(1);

/// The service-name prefix of a production deployment.
pub const DEFAULT_PREFIX: &str = "corridor";

/// The iceoryx2 service flavour used everywhere: inter-process, single-threaded ports.
pub type ServiceKind = ipc::Service;

mod sealed {
    pub trait Sealed {}
    impl Sealed for corridor::msg::ActionChunk {}
    impl Sealed for corridor::msg::Observation {}
    impl Sealed for corridor::msg::Telemetry {}
    impl Sealed for corridor::msg::SceneState {}
    impl Sealed for corridor::msg::ImageFrame {}
}

/// A corridor message that travels over one of the services. Sealed: only [`ActionChunk`],
/// [`Observation`], [`Telemetry`], [`SceneState`] and [`ImageFrame`] implement it.
pub trait Message: sealed::Sealed + ZeroCopySend + Debug + Copy + 'static {
    /// Last segment of the service name (`{prefix}/{SERVICE}`).
    const SERVICE: &'static str;
    /// Whether the service admits one publisher only ([`CHUNK_PUBLISHERS`],
    /// [`EXECUTOR_PUBLISHERS`]).
    const EXCLUSIVE: bool;
    /// An all-zero value, used to initialise a loaned sample in place before it is filled.
    const ZEROED: Self;
}

impl Message for ActionChunk {
    const SERVICE: &'static str = "chunk";
    const EXCLUSIVE: bool = true;
    const ZEROED: Self = ActionChunk::zeroed();
}

impl Message for Observation {
    const SERVICE: &'static str = "observation";
    const EXCLUSIVE: bool = true;
    const ZEROED: Self = Observation::zeroed();
}

impl Message for Telemetry {
    const SERVICE: &'static str = "telemetry";
    const EXCLUSIVE: bool = true;
    const ZEROED: Self = Telemetry::zeroed();
}

impl Message for SceneState {
    const SERVICE: &'static str = "scene";
    const EXCLUSIVE: bool = false;
    const ZEROED: Self = SceneState::zeroed();
}

impl Message for ImageFrame {
    const SERVICE: &'static str = "image";
    const EXCLUSIVE: bool = false;
    const ZEROED: Self = ImageFrame::zeroed();
}

/// Errors of this crate. The iceoryx2 causes are kept as sources (all `Copy` enums).
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The prefix or a derived service name is not a valid iceoryx2 name.
    #[error("invalid service name `{name}`")]
    ServiceName {
        /// The offending name.
        name: String,
    },
    /// The node name is not a valid iceoryx2 node name.
    #[error("invalid node name `{name}`")]
    NodeName {
        /// The offending name.
        name: String,
    },
    /// A capacity of the configuration is zero.
    #[error("invalid IPC configuration: {what} must be at least 1")]
    Config {
        /// Which setting.
        what: &'static str,
    },
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node: {0}")]
    Node(#[source] NodeCreationFailure),
    /// A service could not be opened or created (e.g. an incompatible existing service of the
    /// same name: other message layout, or smaller capacities).
    #[error("cannot open or create service `{name}`: {source}")]
    Service {
        /// Service name.
        name: String,
        /// Cause.
        #[source]
        source: PublishSubscribeOpenOrCreateError,
    },
    /// Another process holds the chunk service's single publisher slot (and kept it for the
    /// whole take-over timeout: it is alive, or its dead node could not be removed).
    #[error("another policy is already publishing chunks on {service} (held by {holders}); one commanding process per arm: stop it first")]
    ChunkPublisherTaken {
        /// Full service name.
        service: String,
        /// Who holds it (`pid N`, as iceoryx2 reports the publisher's node).
        holders: String,
    },
    /// Another process holds the single publisher slot of `{prefix}/observation` or
    /// `{prefix}/telemetry` (and kept it for the whole take-over timeout): another executor, or
    /// a process posing as one.
    #[error("another executor is already publishing on {service} (held by {holders}); one executor per arm: stop it first")]
    ExecutorPublisherTaken {
        /// Full service name.
        service: String,
        /// Who holds it (`pid N`, as iceoryx2 reports the publisher's node).
        holders: String,
    },
    /// A single-publisher service (chunk, observation, telemetry) exists with another
    /// publisher limit (created by a program with other settings); using it would let a
    /// second process command the arm or speak for the executor.
    #[error("service `{name}` admits {max_publishers} publishers, not {CHUNK_PUBLISHERS}: it was created by a program with other settings; stop it (or use another prefix)")]
    ChunkServiceShared {
        /// Service name.
        name: String,
        /// Its publisher limit.
        max_publishers: usize,
    },
    /// An iceoryx2 directory is controlled by another user (see [`security`]).
    #[error("refusing the iceoryx2 directory {}: {why}", path.display())]
    InsecureDirectory {
        /// The directory.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// A file of this process's node or services gives group or others access (a build with
    /// iceoryx2's `dev_permissions` feature).
    #[error("iceoryx2 file {} has mode {mode:o}, readable or writable by other users (was iceoryx2 built with its `dev_permissions` feature?)", path.display())]
    Permissions {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// A publisher port could not be created (e.g. `max_publishers` reached).
    #[error("cannot create a publisher on `{service}`: {source}")]
    Publisher {
        /// Service suffix.
        service: &'static str,
        /// Cause.
        #[source]
        source: PublisherCreateError,
    },
    /// A subscriber port could not be created (e.g. `max_subscribers` reached).
    #[error("cannot create a subscriber on `{service}`: {source}")]
    Subscriber {
        /// Service suffix.
        service: &'static str,
        /// Cause.
        #[source]
        source: SubscriberCreateError,
    },
    /// No sample could be loaned (all loaned samples are still held).
    #[error("cannot loan a sample: {0}")]
    Loan(#[source] LoanError),
    /// A sample could not be delivered.
    #[error("cannot send a sample: {0}")]
    Send(#[source] SendError),
    /// Receiving failed (too many samples borrowed, or a broken connection).
    #[error("cannot receive a sample: {0}")]
    Receive(#[source] ReceiveError),
}

/// Start-up sizing of the three services (see the crate docs for the overflow behaviour).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServicesConfig {
    /// Service-name prefix (`{prefix}/chunk`, …).
    pub prefix: String,
    /// Samples a new subscriber receives from before it connected. 0: none (default).
    pub history: usize,
    /// Queue depth of each subscriber (≥ 1). With safe overflow the oldest sample is dropped
    /// when it is full. Default 4.
    pub subscriber_buffer: usize,
    /// Samples a subscriber may hold at once (≥ 1). Default 2.
    pub subscriber_max_borrowed: usize,
    /// Publishers per camera service (scene, image; ≥ 1). Default 2. The chunk service
    /// always admits [`CHUNK_PUBLISHERS`] (one commanding process per arm), the observation
    /// and telemetry services [`EXECUTOR_PUBLISHERS`] (one executor per arm).
    pub max_publishers: usize,
    /// Subscribers per service (≥ 1). Default 4 (executor, recorder, tools).
    pub max_subscribers: usize,
    /// Nodes that may open a service (≥ 1). Default 8.
    pub max_nodes: usize,
}

impl Default for ServicesConfig {
    fn default() -> Self {
        Self {
            prefix: DEFAULT_PREFIX.to_owned(),
            history: 0,
            subscriber_buffer: 4,
            subscriber_max_borrowed: 2,
            max_publishers: 2,
            max_subscribers: 4,
            max_nodes: 8,
        }
    }
}

/// Builds [`Services`]: `Services::builder().prefix("test-42").node_name("policy").open()?`.
#[derive(Clone, Debug)]
pub struct ServicesBuilder {
    config: ServicesConfig,
    node_name: Option<String>,
    handle_signals: bool,
    takeover: Duration,
}

impl Default for ServicesBuilder {
    fn default() -> Self {
        Self { config: ServicesConfig::default(), node_name: None, handle_signals: false, takeover: CHUNK_TAKEOVER_TIMEOUT }
    }
}

impl ServicesBuilder {
    /// Service-name prefix (default [`DEFAULT_PREFIX`]).
    pub fn prefix(mut self, prefix: impl Into<String>) -> Self {
        self.config.prefix = prefix.into();
        self
    }
    /// Replace the whole sizing.
    pub fn config(mut self, config: ServicesConfig) -> Self {
        self.config = config;
        self
    }
    /// History for late subscribers (default 0).
    pub fn history(mut self, n: usize) -> Self {
        self.config.history = n;
        self
    }
    /// Subscriber queue depth (default 4).
    pub fn subscriber_buffer(mut self, n: usize) -> Self {
        self.config.subscriber_buffer = n;
        self
    }
    /// Publishers per camera service (default 2; chunk, observation, telemetry: always 1).
    pub fn max_publishers(mut self, n: usize) -> Self {
        self.config.max_publishers = n;
        self
    }
    /// Subscribers per service (default 4).
    pub fn max_subscribers(mut self, n: usize) -> Self {
        self.config.max_subscribers = n;
        self
    }
    /// Node name shown by iceoryx2 tools (default: iceoryx2's empty name).
    pub fn node_name(mut self, name: impl Into<String>) -> Self {
        self.node_name = Some(name.into());
        self
    }
    /// How long [`Services::chunk_publisher`] tries to take the chunk-publisher slot (default
    /// [`CHUNK_TAKEOVER_TIMEOUT`]).
    pub fn chunk_takeover_timeout(mut self, d: Duration) -> Self {
        self.takeover = d;
        self
    }
    /// Let iceoryx2 install its SIGINT/SIGTERM handlers (default `false`: the process owns
    /// signal handling).
    pub fn handle_signals(mut self, yes: bool) -> Self {
        self.handle_signals = yes;
        self
    }

    /// Create the node and open or create the three services.
    pub fn open(self) -> Result<Services, IpcError> {
        let c = &self.config;
        for (what, v) in [
            ("subscriber_buffer", c.subscriber_buffer),
            ("subscriber_max_borrowed", c.subscriber_max_borrowed),
            ("max_publishers", c.max_publishers),
            ("max_subscribers", c.max_subscribers),
            ("max_nodes", c.max_nodes),
        ] {
            if v == 0 {
                return Err(IpcError::Config { what });
            }
        }
        quiet_iceoryx2_logs();
        // A config built in code: iceoryx2 only looks for config files (and warns when it finds
        // none) when a node is created without one.
        let iox_config = iceoryx2_config();
        // Before anything is written: no files into a directory another user controls.
        for d in security::directories(&iox_config, None) {
            security::secure_dir(&d)?;
        }
        let mut builder = NodeBuilder::new().config(&iox_config).signal_handling_mode(if self.handle_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        });
        if let Some(name) = &self.node_name {
            let n = NodeName::new(name).map_err(|_| IpcError::NodeName { name: name.clone() })?;
            builder = builder.name(&n);
        }
        let node = builder.create::<ServiceKind>().map_err(IpcError::Node)?;
        let chunk = open_service::<ActionChunk>(&node, c)?;
        let observation = open_service::<Observation>(&node, c)?;
        let telemetry = open_service::<Telemetry>(&node, c)?;
        // iceoryx2 created what was missing (0750 directories): narrow ours, and check that
        // its files of this node and these services are owner-only.
        let node_id = node.id().value();
        for d in security::directories(&iox_config, Some(node_id)) {
            security::secure_dir(&d)?;
        }
        let hashes = [chunk.service_hash().as_str(), observation.service_hash().as_str(), telemetry.service_hash().as_str()];
        if let Some(e) = security::exposed_files(&iox_config, node_id, &hashes).into_iter().next() {
            return Err(IpcError::Permissions { path: e.path, mode: e.mode });
        }
        Ok(Services { node, config: self.config, takeover: self.takeover, chunk, observation, telemetry })
    }
}

/// Sets iceoryx2's log level to `Warn` unless `IOX2_LOG_LEVEL` is set. Idempotent.
pub fn quiet_iceoryx2_logs() {
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Warn);
}

fn open_service<T: Message>(node: &Node<ServiceKind>, c: &ServicesConfig) -> Result<PortFactory<ServiceKind, T, ()>, IpcError> {
    let name = format!("{}/{}", c.prefix, T::SERVICE);
    let service_name = ServiceName::new(&name).map_err(|_| IpcError::ServiceName { name: name.clone() })?;
    // CHUNK_PUBLISHERS and EXECUTOR_PUBLISHERS are both 1 (asserted below).
    let publishers = if T::EXCLUSIVE { CHUNK_PUBLISHERS } else { c.max_publishers };
    let factory = node
        .service_builder(&service_name)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .history_size(c.history)
        .subscriber_max_buffer_size(c.subscriber_buffer)
        .subscriber_max_borrowed_samples(c.subscriber_max_borrowed)
        .max_publishers(publishers)
        .max_subscribers(c.max_subscribers)
        .max_nodes(c.max_nodes)
        .open_or_create()
        .map_err(|source| IpcError::Service { name: name.clone(), source })?;
    // On open, iceoryx2 takes `max_publishers` as a minimum: an existing single-publisher
    // service that admits more would be accepted, so check the limit it was created with.
    let max_publishers = factory.static_config().max_publishers();
    if T::EXCLUSIVE && max_publishers != CHUNK_PUBLISHERS {
        return Err(IpcError::ChunkServiceShared { name, max_publishers });
    }
    Ok(factory)
}

const _: () = assert!(CHUNK_PUBLISHERS == 1 && EXECUTOR_PUBLISHERS == 1);

/// The node and the three services. Create ports from it at start-up; it must outlive them
/// (ports keep the node's resources referenced, so dropping it early is safe but pointless).
#[derive(Debug)]
pub struct Services {
    node: Node<ServiceKind>,
    config: ServicesConfig,
    takeover: Duration,
    chunk: PortFactory<ServiceKind, ActionChunk, ()>,
    observation: PortFactory<ServiceKind, Observation, ()>,
    telemetry: PortFactory<ServiceKind, Telemetry, ()>,
}

impl Services {
    /// A builder with the default sizing and prefix.
    pub fn builder() -> ServicesBuilder {
        ServicesBuilder::default()
    }

    /// The sizing in force.
    pub fn config(&self) -> &ServicesConfig {
        &self.config
    }

    /// The iceoryx2 node (for `wait`, listing, …).
    pub fn node(&self) -> &Node<ServiceKind> {
        &self.node
    }

    /// Publishers and subscribers currently attached to `channel` (all processes). Lets a
    /// process wait until its peer is connected before it sends something it must not lose.
    pub fn participants(&self, channel: Channel) -> Participants {
        let (p, s) = match channel {
            Channel::Chunk => {
                let d = self.chunk.dynamic_config();
                (d.number_of_publishers(), d.number_of_subscribers())
            }
            Channel::Observation => {
                let d = self.observation.dynamic_config();
                (d.number_of_publishers(), d.number_of_subscribers())
            }
            Channel::Telemetry => {
                let d = self.telemetry.dynamic_config();
                (d.number_of_publishers(), d.number_of_subscribers())
            }
        };
        Participants { publishers: p, subscribers: s }
    }

    /// Full service name of message type `T` under this prefix.
    pub fn service_name<T: Message>(&self) -> String {
        format!("{}/{}", self.config.prefix, T::SERVICE)
    }

    /// Publisher of action chunks (the policy): the service's single publisher slot. If it is
    /// held, dead nodes are cleaned up (a SIGKILLed predecessor's port stays registered until
    /// then) and the creation retried until the take-over timeout; then
    /// [`IpcError::ChunkPublisherTaken`], naming the holder.
    pub fn chunk_publisher(&self) -> Result<Publisher<ActionChunk>, IpcError> {
        self.exclusive_publisher(&self.chunk, |service, holders| IpcError::ChunkPublisherTaken { service, holders })
    }

    /// The single publisher slot of `factory`'s service: if it is held, dead nodes are
    /// cleaned up and the creation retried until the take-over timeout; then `taken`.
    fn exclusive_publisher<T: Message>(&self, factory: &PortFactory<ServiceKind, T, ()>, taken: fn(String, String) -> IpcError) -> Result<Publisher<T>, IpcError> {
        let deadline = Instant::now() + self.takeover;
        loop {
            match factory.publisher_builder().create() {
                Ok(inner) => return Ok(Publisher::new(inner)),
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {}
                Err(source) => return Err(IpcError::Publisher { service: T::SERVICE, source }),
            }
            if Instant::now() >= deadline {
                return Err(taken(self.service_name::<T>(), publisher_holders(factory)));
            }
            // Only the nodes attached to this service; waits (bounded) for a removal that
            // another process is doing at the same time instead of skipping it.
            let r = factory.blocking_cleanup_dead_nodes(Duration::from_millis(100));
            if r.cleanups == 0 {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }

    /// Whether the chunk service's publisher (the policy) is there, and whether its process
    /// lives: iceoryx2's node liveness for the node that registered the publisher port. A
    /// SIGKILLed policy leaves its port registered until someone removes its dead node, so a
    /// port count alone would call it present; its node is `Dead` from the moment the process
    /// is gone. Reads node files and allocates: call it at a low rate, off a control tick.
    pub fn chunk_publisher_state(&self) -> PublisherState {
        let mut ids = [None; CHUNK_PUBLISHERS];
        let mut n = 0;
        self.chunk.dynamic_config().list_publishers(|p| {
            if n < ids.len() {
                ids[n] = Some(p.node_id);
            }
            n += 1;
            CallbackProgression::Continue
        });
        if n == 0 {
            return PublisherState::Absent;
        }
        let mut state = PublisherState::Alive;
        let listed = self.chunk.nodes(|node| {
            if ids.iter().flatten().any(|id| id == node.node_id()) {
                if let iceoryx2::node::NodeState::Dead(_) = node {
                    state = PublisherState::Dead;
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        });
        // A node list that cannot be read says nothing about the policy: not a death.
        let _ = listed;
        state
    }

    /// Subscriber of action chunks (the executor).
    pub fn chunk_subscriber(&self) -> Result<Subscriber<ActionChunk>, IpcError> {
        make_subscriber(&self.chunk, self.config.subscriber_buffer)
    }
    /// Publisher of observations (the executor): the service's single publisher slot, taken
    /// over from a dead holder like [`Services::chunk_publisher`]; held by a live process:
    /// [`IpcError::ExecutorPublisherTaken`].
    pub fn observation_publisher(&self) -> Result<Publisher<Observation>, IpcError> {
        self.exclusive_publisher(&self.observation, |service, holders| IpcError::ExecutorPublisherTaken { service, holders })
    }
    /// Subscriber of observations (the policy).
    pub fn observation_subscriber(&self) -> Result<Subscriber<Observation>, IpcError> {
        make_subscriber(&self.observation, self.config.subscriber_buffer)
    }
    /// Publisher of telemetry (the executor): single, as [`Services::observation_publisher`].
    pub fn telemetry_publisher(&self) -> Result<Publisher<Telemetry>, IpcError> {
        self.exclusive_publisher(&self.telemetry, |service, holders| IpcError::ExecutorPublisherTaken { service, holders })
    }
    /// Subscriber of telemetry (tools).
    pub fn telemetry_subscriber(&self) -> Result<Subscriber<Telemetry>, IpcError> {
        make_subscriber(&self.telemetry, self.config.subscriber_buffer)
    }

    /// The camera path's two services, `{prefix}/scene` ([`SceneState`], simulation → camera)
    /// and `{prefix}/image` ([`ImageFrame`], camera → policy). Opened on request, not by
    /// [`ServicesBuilder::open`]: only a deployment with a camera uses them.
    pub fn camera_services(&self) -> Result<CameraServices, IpcError> {
        Ok(CameraServices {
            scene: open_service::<SceneState>(&self.node, &self.config)?,
            image: open_service::<ImageFrame>(&self.node, &self.config)?,
            buffer: self.config.subscriber_buffer,
        })
    }
}

/// The scene-state and image services ([`Services::camera_services`]). Same sizing and overflow
/// behaviour as the other services: a reader that falls behind finds the newest frame.
#[derive(Debug)]
pub struct CameraServices {
    scene: PortFactory<ServiceKind, SceneState, ()>,
    image: PortFactory<ServiceKind, ImageFrame, ()>,
    buffer: usize,
}

impl CameraServices {
    /// Publisher of scene states (the simulation).
    pub fn scene_publisher(&self) -> Result<Publisher<SceneState>, IpcError> {
        make_publisher(&self.scene)
    }
    /// Subscriber of scene states (the camera).
    pub fn scene_subscriber(&self) -> Result<Subscriber<SceneState>, IpcError> {
        make_subscriber(&self.scene, self.buffer)
    }
    /// Publisher of frames (the camera).
    pub fn image_publisher(&self) -> Result<Publisher<ImageFrame>, IpcError> {
        make_publisher(&self.image)
    }
    /// Subscriber of frames (a vision policy).
    pub fn image_subscriber(&self) -> Result<Subscriber<ImageFrame>, IpcError> {
        make_subscriber(&self.image, self.buffer)
    }
    /// Subscribers attached to the scene service (all processes): the simulation can wait for
    /// its camera.
    pub fn scene_subscribers(&self) -> usize {
        self.scene.dynamic_config().number_of_subscribers()
    }
    /// Subscribers attached to the image service (all processes).
    pub fn image_subscribers(&self) -> usize {
        self.image.dynamic_config().number_of_subscribers()
    }
    /// Publishers attached to the image service (all processes): a policy can wait for its camera.
    pub fn image_publishers(&self) -> usize {
        self.image.dynamic_config().number_of_publishers()
    }
}

/// `pid N[, pid M]` of the nodes holding publishers of `factory`'s service, as iceoryx2 records
/// them.
fn publisher_holders<T: Message>(factory: &PortFactory<ServiceKind, T, ()>) -> String {
    let mut pids = Vec::new();
    factory.dynamic_config().list_publishers(|p| {
        match p.node_id.pid::<ServiceKind>() {
            Ok(pid) => pids.push(format!("pid {pid}")),
            Err(_) => pids.push("a process of unknown pid".to_owned()),
        }
        CallbackProgression::Continue
    });
    if pids.is_empty() {
        // Released between the attempt and this look: the next start will get it.
        "a process that just released it".to_owned()
    } else {
        pids.join(", ")
    }
}

/// One of the three services.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// `{prefix}/chunk`.
    Chunk,
    /// `{prefix}/observation`.
    Observation,
    /// `{prefix}/telemetry`.
    Telemetry,
}

/// The chunk publisher as [`Services::chunk_publisher_state`] sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PublisherState {
    /// No publisher port registered (no policy yet, or it left cleanly, or its dead node was
    /// removed).
    Absent,
    /// A publisher whose process is alive.
    Alive,
    /// A publisher registered by a process that died without removing it (SIGKILL, a crash).
    Dead,
}

/// Ports attached to a service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Participants {
    /// Publishers.
    pub publishers: usize,
    /// Subscribers.
    pub subscribers: usize,
}

fn make_publisher<T: Message>(f: &PortFactory<ServiceKind, T, ()>) -> Result<Publisher<T>, IpcError> {
    let inner = f.publisher_builder().create().map_err(|source| IpcError::Publisher { service: T::SERVICE, source })?;
    Ok(Publisher::new(inner))
}

fn make_subscriber<T: Message>(f: &PortFactory<ServiceKind, T, ()>, buffer: usize) -> Result<Subscriber<T>, IpcError> {
    let inner = f
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|source| IpcError::Subscriber { service: T::SERVICE, source })?;
    Ok(Subscriber { inner })
}

/// Why [`Publisher::publish_with`] did not send.
#[derive(Debug, thiserror::Error)]
pub enum PublishError<E> {
    /// The fill closure refused; the loaned sample was returned unsent.
    #[error("sample not sent: {0}")]
    Rejected(E),
    /// Loan or send failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// A typed publisher. Not `Send` (iceoryx2 `ipc::Service` ports are single-threaded).
///
/// ## Loan-ahead
/// The publisher keeps the sample for its *next* message loaned and zeroed in advance: one is
/// loaned when the publisher is created, and after every [`Publisher::publish_with`] the next
/// one is loaned and zeroed before it returns ([`Publisher::send_copy`] overwrites a whole
/// sample anyway and loans as it sends). Publishing then starts on memory this core already owns, so the
/// two costs that otherwise sit between "the message is ready" and "the subscriber has it" leave
/// that path: the loan itself (it reclaims the samples subscribers returned, cache lines another
/// core wrote last) and the first write to each cache line of the sample (a read-for-ownership
/// that must invalidate the copies the subscriber's core kept from reading it last time: about
/// 0.6 µs for an [`ActionChunk`] between two cores of the project's VM). The loan and the zeroing
/// still happen, once per message, just after the previous send rather than inside the next.
/// The spare is one of the publisher's loans (iceoryx2's `max_loaned_samples`, 2 by default;
/// the data segment is sized for them), invisible to subscribers.
///
/// After a send, the sample's cache lines are pushed towards the shared last-level cache
/// (`cldemote` on x86-64, a no-op hint on processors without it), so the subscriber's core reads
/// them from there instead of snooping this core's private caches.
///
/// Together, on the project's 2-core VM (`bench-ipc`, a receiver that reads the whole chunk):
/// chunk hand-off p50 about 2.0 → 1.2 µs. The price is paid after the send: `publish_with`
/// returns about 1 µs later than it did (the next loan and its zeroing), off the hand-off path.
pub struct Publisher<T: Message> {
    /// The next sample: loaned, zero-initialised, not sent. `None` only when loaning ahead
    /// failed (then the next publish loans, and reports the error if it fails again).
    spare: core::cell::Cell<Option<iceoryx2::sample_mut::SampleMut<ServiceKind, T, ()>>>,
    inner: iceoryx2::port::publisher::Publisher<ServiceKind, T, ()>,
}

impl<T: Message> Debug for Publisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let spare = self.spare.take();
        let armed = spare.is_some();
        self.spare.set(spare);
        f.debug_struct("Publisher").field("inner", &self.inner).field("spare_loaned", &armed).finish()
    }
}

/// Pushes the cache lines of `len` bytes at `p` out of this core's private caches towards the
/// shared last-level cache, where another core finds them sooner (x86-64 `cldemote`: a hint
/// that changes no data; processors without it execute its encoding as a no-op). `p..p + len`
/// must be mapped (the callers pass a sample of a live publisher).
#[inline]
fn demote(p: *const u8, len: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let mut a = p as usize & !63;
        let end = p as usize + len;
        while a < end {
            // SAFETY: `cldemote` only hints where a cache line should live: it changes no memory
            // and no register or flag, and on processors that lack it its encoding is a no-op.
            // `a` lies in a line of `p..p + len`, which the caller keeps mapped.
            unsafe { core::arch::asm!("cldemote [{0}]", in(reg) a, options(nostack, preserves_flags, readonly)) };
            a += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (p, len);
}

impl<T: Message> Publisher<T> {
    fn new(inner: iceoryx2::port::publisher::Publisher<ServiceKind, T, ()>) -> Self {
        let p = Self { spare: core::cell::Cell::new(None), inner };
        p.loan_ahead();
        p
    }

    /// Loan and zero the next sample, unless one is waiting. A failure is not an error here:
    /// the next publish loans again and reports it.
    fn loan_ahead(&self) {
        let spare = self.spare.take();
        self.spare.set(spare.or_else(|| self.inner.loan_uninit().ok().map(|s| s.write_payload(T::ZEROED))));
    }

    /// The zero-initialised sample to publish next: the spare, or a fresh loan.
    fn take_sample(&self) -> Result<iceoryx2::sample_mut::SampleMut<ServiceKind, T, ()>, IpcError> {
        match self.spare.take() {
            Some(s) => Ok(s),
            None => Ok(self.inner.loan_uninit().map_err(IpcError::Loan)?.write_payload(T::ZEROED)),
        }
    }

    /// Send `sample` and demote its lines (still mapped: the publisher's data segment lives as
    /// long as the publisher).
    fn send_sample(&self, sample: iceoryx2::sample_mut::SampleMut<ServiceKind, T, ()>) -> Result<usize, IpcError> {
        let p = sample.payload() as *const T as *const u8;
        let r = sample.send().map_err(IpcError::Send);
        demote(p, core::mem::size_of::<T>());
        r
    }

    /// Zero-copy publish: takes a zero-initialised sample in shared memory (loaned ahead, see
    /// [Loan-ahead](Publisher#loan-ahead)), lets `fill` write the message directly there, and
    /// sends it only if `fill` returns `Ok`. On `Err` nothing is sent (so a failed inference or
    /// validation never reaches a subscriber; the sample is zeroed again and kept for the next
    /// publish). Returns the number of subscribers reached. Allocates nothing.
    pub fn publish_with<E>(&self, fill: impl FnOnce(&mut T) -> Result<(), E>) -> Result<usize, PublishError<E>> {
        // All corridor messages are plain numbers and arrays: zero is a valid value for every
        // field, so `fill` edits a fully initialised message.
        let mut sample = self.take_sample()?;
        match fill(sample.payload_mut()) {
            Ok(()) => {
                let r = self.send_sample(sample);
                self.loan_ahead();
                Ok(r?)
            }
            Err(e) => {
                *sample.payload_mut() = T::ZEROED;
                self.spare.set(Some(sample));
                Err(PublishError::Rejected(e))
            }
        }
    }

    /// Copy `value` into a sample in shared memory and send it. Returns the number of
    /// subscribers reached. No loan-ahead here: the copy overwrites the whole sample anyway, so
    /// zeroing a spare after each send would be work for nothing (the executor sends its
    /// observations and telemetry this way, from its control tick).
    pub fn send_copy(&self, value: &T) -> Result<usize, IpcError> {
        let sample = match self.spare.take() {
            Some(mut s) => {
                *s.payload_mut() = *value;
                s
            }
            None => self.inner.loan_uninit().map_err(IpcError::Loan)?.write_payload(*value),
        };
        self.send_sample(sample)
    }
}

/// A typed, non-blocking subscriber.
#[derive(Debug)]
pub struct Subscriber<T: Message> {
    inner: iceoryx2::port::subscriber::Subscriber<ServiceKind, T, ()>,
}

/// A received sample, read in place from shared memory; derefs to the message. Dropping it
/// returns the memory to the publisher, so do not hold more than
/// [`ServicesConfig::subscriber_max_borrowed`] at once.
#[derive(Debug)]
pub struct Received<T: Message> {
    sample: iceoryx2::sample::Sample<ServiceKind, T, ()>,
}

impl<T: Message> Deref for Received<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Message> Subscriber<T> {
    /// The oldest pending sample, or `None`. Never blocks, allocates nothing.
    pub fn try_receive(&self) -> Result<Option<Received<T>>, IpcError> {
        Ok(self.inner.receive().map_err(IpcError::Receive)?.map(|sample| Received { sample }))
    }

    /// Drain the queue and return the newest pending sample (older ones are released), plus
    /// the number of older samples skipped. Never blocks, allocates nothing. Use it once per
    /// tick when only the freshest message matters.
    pub fn try_receive_latest(&self) -> Result<(Option<Received<T>>, usize), IpcError> {
        let mut latest = None;
        let mut skipped = 0usize;
        while let Some(s) = self.try_receive()? {
            if latest.replace(s).is_some() {
                skipped += 1;
            }
        }
        Ok((latest, skipped))
    }

    /// Whether a sample is pending.
    pub fn has_samples(&self) -> Result<bool, IpcError> {
        self.inner.has_samples().map_err(|e| IpcError::Receive(ReceiveError::ConnectionFailure(e)))
    }
}
