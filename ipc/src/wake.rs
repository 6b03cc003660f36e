//! The observation wake-up: the event service `{prefix}/wake`, which the observation
//! publisher notifies after every observation it sends, so that a policy blocks on a
//! [`WakeListener`] until one is there instead of polling the subscriber.
//!
//! ## What a notification costs the publisher
//! The notifier comes with the publisher ([`Services::observation_publisher`](crate::Services::observation_publisher)),
//! so every process that speaks for the executor (the executor, a bridge relaying its
//! observations) wakes the same listeners. A notification sets a bit in shared memory and, when
//! the listener is not already woken, sends one byte on its Unix datagram socket, which
//! iceoryx2 sets non-blocking (`O_NONBLOCK`): it never blocks, and it allocates nothing. With no listener it is a check of the
//! listener list in shared memory and nothing else. A failed notification is counted
//! ([`Publisher::wake_errors`](crate::Publisher::wake_errors)) and the observation still counts
//! as sent: a listener that misses one wakes at its timeout and finds the observation anyway.
//!
//! Like a publisher's first send to a new subscriber, the first notification after a listener
//! joined or left updates the notifier's connections (opens the listener's socket: that call
//! allocates); every notification after that does not (`executor/tests/no_alloc.rs`).
//!
//! ## Event ids
//! Every notification carries [`WAKE_OBSERVATION`]; a listener needs no id to act on one (it
//! takes the newest observation, whatever woke it).
use core::time::Duration;

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{EventId, ServiceName};
use iceoryx2::service::port_factory::event::PortFactory;

use crate::{IpcError, ServiceKind, ServicesConfig};

/// The service-name suffix: `{prefix}/wake`.
pub const WAKE_SERVICE: &str = "wake";

/// The event id of "an observation was published".
pub const WAKE_OBSERVATION: usize = 0;

/// Notifiers the wake-up service admits: the observation publisher's, and room for a successor
/// while a dead predecessor's is still registered.
pub const WAKE_NOTIFIERS: usize = 2;

/// Open (or create) `{prefix}/wake`: as many listeners as the observation service has
/// subscribers.
pub(crate) fn open_wake(node: &Node<ServiceKind>, c: &ServicesConfig) -> Result<PortFactory<ServiceKind>, IpcError> {
    let name = format!("{}/{}", c.prefix, WAKE_SERVICE);
    let service_name = ServiceName::new(&name).map_err(|_| IpcError::ServiceName { name: name.clone() })?;
    node.service_builder(&service_name)
        .event()
        .max_notifiers(WAKE_NOTIFIERS)
        .max_listeners(c.max_subscribers)
        .max_nodes(c.max_nodes)
        .open_or_create()
        .map_err(|source| IpcError::Event { name, source })
}

/// The notifier an observation publisher carries.
pub(crate) fn notifier(f: &PortFactory<ServiceKind>) -> Result<iceoryx2::port::notifier::Notifier<ServiceKind>, IpcError> {
    f.notifier_builder().default_event_id(EventId::new(WAKE_OBSERVATION)).create().map_err(IpcError::Notifier)
}

/// Blocks until an observation was published ([`Services::wake_listener`](crate::Services::wake_listener)).
/// Not `Send` (iceoryx2 `ipc::Service` ports are single-threaded).
///
/// # Example
/// ```rust
/// use std::time::Duration;
///
/// use corridor_ipc::{Observation, Services};
///
/// let prefix = format!("doc-wake-{}-{}", std::process::id(), corridor_ipc::time::monotonic_ns());
/// let services = Services::builder().prefix(prefix).open()?;
/// let publisher = services.observation_publisher()?;
/// let subscriber = services.observation_subscriber()?;
/// let wake = services.wake_listener()?;
///
/// // Nothing published: the wait ends at its timeout.
/// assert!(!wake.wait(Duration::from_millis(1))?);
/// publisher.send_copy(&Observation::zeroed())?;
/// // Published: the wait returns at once, and the observation is there.
/// assert!(wake.wait(Duration::from_secs(5))?);
/// assert!(subscriber.try_receive()?.is_some());
/// // The wake-up was taken: the next wait blocks again.
/// assert!(!wake.wait(Duration::ZERO)?);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug)]
pub struct WakeListener {
    inner: Listener<ServiceKind>,
}

impl WakeListener {
    pub(crate) fn new(f: &PortFactory<ServiceKind>) -> Result<Self, IpcError> {
        Ok(Self { inner: f.listener_builder().create().map_err(IpcError::Listener)? })
    }

    /// Block until an observation is published or `timeout` passes; whether one was. Takes
    /// every notification pending, so the next call blocks until the next observation. A
    /// signal that interrupts the wait ends it early (`Ok(false)`): the caller checks its stop
    /// flag. `Duration::ZERO` does not block.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        let mut woken = false;
        let r = if timeout.is_zero() { self.inner.try_wait(|_| woken = true) } else { self.inner.timed_wait(|_| woken = true, timeout) };
        match r {
            Ok(_) => Ok(woken),
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(woken),
            Err(e) => Err(IpcError::Wait(e)),
        }
    }
}
