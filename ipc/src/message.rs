//! The messages each service carries and the last segment of their service names.
use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use crate::{ActionChunk, ImageFrame, Observation, SceneState, Telemetry};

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
    /// Whether the service admits one publisher only ([`CHUNK_PUBLISHERS`](crate::CHUNK_PUBLISHERS),
    /// [`EXECUTOR_PUBLISHERS`](crate::EXECUTOR_PUBLISHERS)).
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
