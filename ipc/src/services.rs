//! The open services and the ports they create: one exclusive publisher slot per
//! single-publisher service (taken over from a dead holder), subscribers, participant counts.
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::prelude::{CallbackProgression, ServiceName};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;

use crate::{ActionChunk, ImageFrame, IpcError, Message, Observation, Publisher, SceneState, ServiceKind, ServicesBuilder, ServicesConfig, Subscriber, Telemetry};
use crate::wake::{self, WakeListener};
use crate::{CHUNK_PUBLISHERS, EXECUTOR_PUBLISHERS};

pub(crate) fn open_service<T: Message>(node: &Node<ServiceKind>, c: &ServicesConfig) -> Result<PortFactory<ServiceKind, T, ()>, IpcError> {
    let name = format!("{}/{}", c.prefix, T::SERVICE);
    let service_name = ServiceName::new(&name).map_err(|_| IpcError::ServiceName { name: name.clone() })?;
    // CHUNK_PUBLISHERS and EXECUTOR_PUBLISHERS are both 1 (asserted below).
    let publishers = if T::EXCLUSIVE { CHUNK_PUBLISHERS } else { c.max_publishers };
    let factory = node
        .service_builder(&service_name)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .history_size(c.history)
        .subscriber_max_buffer_size(c.subscriber_buffer.max(crate::RECORDER_BUFFER))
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

/// The node, the three services and the observation wake-up (`{prefix}/wake`). Create ports from it at start-up; it must outlive them
/// (ports keep the node's resources referenced, so dropping it early is safe but pointless).
///
/// # Example
/// A policy's chunk publisher and an executor's chunk subscriber (in one process here; in a
/// deployment each opens its own `Services` on the same prefix):
/// ```rust
/// use std::convert::Infallible;
/// use std::time::Duration;
///
/// use corridor_ipc::{ActionChunk, Channel, IpcError, Services};
///
/// // A prefix of its own, so runs in parallel do not see each other's samples.
/// let prefix = format!("doc-services-{}-{}", std::process::id(), corridor_ipc::time::monotonic_ns());
/// let services = Services::builder().prefix(prefix).node_name("doc").chunk_takeover_timeout(Duration::from_millis(50)).open()?;
/// let publisher = services.chunk_publisher()?;
/// let subscriber = services.chunk_subscriber()?;
/// assert_eq!(services.participants(Channel::Chunk), corridor_ipc::Participants { publishers: 1, subscribers: 1 });
///
/// // Written in place in shared memory, sent only when the closure returns Ok.
/// let reached = publisher.publish_with(|c: &mut ActionChunk| {
///     c.seq = 42;
///     Ok::<(), Infallible>(())
/// })?;
/// assert_eq!(reached, 1);
/// let (latest, skipped) = subscriber.try_receive_latest()?;
/// assert_eq!((latest.map(|c| c.seq), skipped), (Some(42), 0));
///
/// // One commanding process per arm: a second chunk publisher is refused, naming the holder.
/// assert!(matches!(services.chunk_publisher(), Err(IpcError::ChunkPublisherTaken { .. })));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug)]
pub struct Services {
    pub(crate) node: Node<ServiceKind>,
    pub(crate) config: ServicesConfig,
    pub(crate) takeover: Duration,
    pub(crate) chunk: PortFactory<ServiceKind, ActionChunk, ()>,
    pub(crate) observation: PortFactory<ServiceKind, Observation, ()>,
    pub(crate) telemetry: PortFactory<ServiceKind, Telemetry, ()>,
    pub(crate) wake: iceoryx2::service::port_factory::event::PortFactory<ServiceKind>,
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
        let (mut dead, mut seen) = (false, false);
        let listed = self.chunk.nodes(|node| {
            if ids.iter().flatten().any(|id| id == node.node_id()) {
                if let iceoryx2::node::NodeState::Dead(_) = node {
                    dead = true;
                    return CallbackProgression::Stop;
                }
                seen = true;
            }
            CallbackProgression::Continue
        });
        publisher_state(n, dead, seen, listed.is_ok())
    }

    /// Subscriber of action chunks (the executor).
    pub fn chunk_subscriber(&self) -> Result<Subscriber<ActionChunk>, IpcError> {
        make_subscriber(&self.chunk, self.config.subscriber_buffer)
    }
    /// Publisher of observations (the executor): the service's single publisher slot, taken
    /// over from a dead holder like [`Services::chunk_publisher`]; held by a live process:
    /// [`IpcError::ExecutorPublisherTaken`]. It notifies `{prefix}/wake` after every
    /// observation it sends ([`crate::wake`]).
    pub fn observation_publisher(&self) -> Result<Publisher<Observation>, IpcError> {
        let p = self.exclusive_publisher(&self.observation, |service, holders| IpcError::ExecutorPublisherTaken { service, holders })?;
        Ok(p.with_wake(wake::notifier(&self.wake)?))
    }
    /// Subscriber of observations (the policy).
    pub fn observation_subscriber(&self) -> Result<Subscriber<Observation>, IpcError> {
        make_subscriber(&self.observation, self.config.subscriber_buffer)
    }
    /// A listener of `{prefix}/wake`: blocks until the next observation is published, so a
    /// policy waits without polling ([`WakeListener::wait`]).
    pub fn wake_listener(&self) -> Result<WakeListener, IpcError> {
        WakeListener::new(&self.wake)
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

/// The verdict of [`Services::chunk_publisher_state`] from what it read: `publishers` ports
/// registered, whether one's node is listed dead, whether one's node is listed at all (alive, or
/// in a state that says nothing), whether the node list could be read.
///
/// A registered port whose node is no longer listed belongs to a dead node being cleaned up (a
/// node is listed before it opens ports, and removed after a clean exit closed them): dead, not
/// alive. Read as alive, a policy killed once was seen alive again and then gone again, and the
/// executor counted one death twice.
fn publisher_state(publishers: usize, dead: bool, seen: bool, list_read: bool) -> PublisherState {
    if publishers == 0 {
        PublisherState::Absent
    } else if dead || (list_read && !seen) {
        PublisherState::Dead
    } else {
        // A node list that cannot be read says nothing about the policy: not a death.
        PublisherState::Alive
    }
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
    Ok(Subscriber::new(inner))
}

#[cfg(test)]
mod publisher_state_tests {
    use super::{publisher_state, PublisherState};

    #[test]
    fn a_port_whose_node_is_gone_from_the_list_is_dead_not_alive() {
        assert_eq!(publisher_state(0, false, false, true), PublisherState::Absent);
        assert_eq!(publisher_state(1, false, true, true), PublisherState::Alive);
        assert_eq!(publisher_state(1, true, true, true), PublisherState::Dead);
        // The race that counted one death twice: the dead node's files removed, its port still listed.
        assert_eq!(publisher_state(1, false, false, true), PublisherState::Dead);
        // An unreadable node list is no evidence of a death.
        assert_eq!(publisher_state(1, false, false, false), PublisherState::Alive);
    }
}
