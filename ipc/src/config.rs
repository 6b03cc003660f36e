//! Start-up sizing of the services and the builder that creates the node and opens them.
use std::time::Duration;

use iceoryx2::node::NodeBuilder;
use iceoryx2::prelude::{LogLevel, NodeName, SignalHandlingMode};
use iceoryx2::service::port_factory::PortFactory as _;

use crate::services::open_service;
use crate::wake::open_wake;
use crate::{iceoryx2_config, security, ActionChunk, IpcError, Observation, ServiceKind, Services, Telemetry};
use crate::{CHUNK_TAKEOVER_TIMEOUT, DEFAULT_PREFIX};

/// Start-up sizing of the three services (see the crate docs for the overflow behaviour).
///
/// # Example
/// Safe overflow: a subscriber that falls behind finds the newest samples, never blocks the
/// publisher.
/// ```rust
/// use corridor_ipc::{Observation, Services};
///
/// let prefix = format!("doc-overflow-{}-{}", std::process::id(), corridor_ipc::time::monotonic_ns());
/// let services = Services::builder().prefix(prefix).subscriber_buffer(2).open()?;
/// assert_eq!(services.config().subscriber_buffer, 2);
/// let publisher = services.observation_publisher()?;
/// let subscriber = services.observation_subscriber()?;
/// let mut obs = Observation::zeroed();
/// for seq in 1..=5 {
///     obs.seq = seq;
///     publisher.send_copy(&obs)?;
/// }
/// // 1, 2 and 3 were overwritten; of the two kept, the older is skipped.
/// let (latest, skipped) = subscriber.try_receive_latest()?;
/// assert_eq!((latest.map(|o| o.seq), skipped), (Some(5), 1));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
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
    /// always admits [`CHUNK_PUBLISHERS`](crate::CHUNK_PUBLISHERS) (one commanding process per arm), the observation
    /// and telemetry services [`EXECUTOR_PUBLISHERS`](crate::EXECUTOR_PUBLISHERS) (one executor per arm).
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
///
/// # Example
/// The sizing is checked before anything is created:
/// ```rust
/// use corridor_ipc::{IpcError, Services};
///
/// let r = Services::builder().prefix("doc-unused").subscriber_buffer(0).open();
/// assert!(matches!(r, Err(IpcError::Config { what: "subscriber_buffer" })));
/// ```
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

    /// Create the node and open or create the three services and the wake-up.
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
        // With the observation service, so whoever finds that one finds its wake-up too.
        let wake = open_wake(&node, c)?;
        // iceoryx2 created what was missing (0750 directories): narrow ours, and check that
        // its files of this node and these services are owner-only.
        let node_id = node.id().value();
        for d in security::directories(&iox_config, Some(node_id)) {
            security::secure_dir(&d)?;
        }
        let hashes = [chunk.service_hash().as_str(), observation.service_hash().as_str(), telemetry.service_hash().as_str(), wake.service_hash().as_str()];
        if let Some(e) = security::exposed_files(&iox_config, node_id, &hashes).into_iter().next() {
            return Err(IpcError::Permissions { path: e.path, mode: e.mode });
        }
        Ok(Services { node, config: self.config, takeover: self.takeover, chunk, observation, telemetry, wake })
    }
}

/// Sets iceoryx2's log level to `Warn` unless `IOX2_LOG_LEVEL` is set. Idempotent.
pub fn quiet_iceoryx2_logs() {
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Warn);
}
