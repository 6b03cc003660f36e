//! The crate's error type.
use std::path::PathBuf;

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::listener::{ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::NotifierCreateError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;

use crate::CHUNK_PUBLISHERS;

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
    /// An iceoryx2 directory is controlled by another user (see [`security`](crate::security)).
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
    /// The wake-up event service could not be opened or created (one of that name with
    /// smaller capacities exists).
    #[error("cannot open or create event service `{name}`: {source}")]
    Event {
        /// Service name.
        name: String,
        /// Cause.
        #[source]
        source: EventOpenOrCreateError,
    },
    /// The observation publisher's wake-up notifier could not be created.
    #[error("cannot create the wake-up notifier: {0}")]
    Notifier(#[source] NotifierCreateError),
    /// A wake-up listener could not be created (e.g. `max_subscribers` listeners exist).
    #[error("cannot create a wake-up listener: {0}")]
    Listener(#[source] ListenerCreateError),
    /// Waiting for a wake-up failed.
    #[error("cannot wait for a wake-up: {0}")]
    Wait(#[source] ListenerWaitError),
}
