//! The camera process's loop: newest scene state in, frame out.
//!
//! Frames follow the observations: the executor publishes a scene state with each observation
//! (20 Hz of simulated time), the node renders the newest one pending and publishes the frame
//! with that observation's sequence number and time. In lockstep the executor holds simulated
//! time while it waits for a chunk, so the state of the request is the newest and a policy waits
//! for its frame; on the wall clock frames arrive a render later than their observation, like a
//! real camera's, and a policy takes the newest one young enough (`ImageFrame::check_for`). A
//! node that falls behind skips states rather than queueing them (the services' safe overflow).

use std::time::{Duration, Instant};

use corridor::msg::SceneState;
use corridor_ipc::time::monotonic_ns;
use corridor_ipc::{PublishError, Services};

use crate::{CameraError, CameraRig};

/// What a serve run did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ServeStats {
    /// Frames published.
    pub frames: u64,
    /// Scene states skipped because a newer one was pending.
    pub skipped: u64,
    /// Scene states that could not be rendered (logged each).
    pub refused: u64,
    /// Render time per frame, all views (ms): p50, p99, max.
    pub render_ms: [f64; 3],
}

/// How long the loop sleeps when no scene state is pending.
const IDLE_POLL: Duration = Duration::from_micros(200);

/// Render and publish until `stop()` says so, or `max_frames` frames are out.
pub fn serve(rig: &mut CameraRig, services: &Services, max_frames: Option<u64>, stop: &dyn Fn() -> bool) -> Result<ServeStats, CameraError> {
    let cam = services.camera_services()?;
    let scenes = cam.scene_subscriber()?;
    let images = cam.image_publisher()?;
    let mut stats = ServeStats::default();
    let mut times_us: Vec<u64> = Vec::with_capacity(1 << 16);
    let mut seq = 0u64;
    let mut last_log = Instant::now();
    while !stop() && max_frames.is_none_or(|m| stats.frames < m) {
        let (latest, skipped) = scenes.try_receive_latest()?;
        stats.skipped += skipped as u64;
        let Some(state) = latest else {
            std::thread::sleep(IDLE_POLL);
            continue;
        };
        let state: SceneState = *state;
        let t0 = Instant::now();
        let r = images.publish_with(|f| {
            rig.render_frame(&state, f)?;
            f.seq = seq + 1;
            f.send_time_ns = monotonic_ns();
            Ok::<(), CameraError>(())
        });
        match r {
            Ok(_) => {
                seq += 1;
                stats.frames += 1;
                if times_us.len() < times_us.capacity() {
                    times_us.push(t0.elapsed().as_micros() as u64);
                }
            }
            Err(PublishError::Rejected(e)) => {
                stats.refused += 1;
                tracing::warn!(obs_seq = state.seq, error = %e, "scene state not rendered");
            }
            Err(PublishError::Ipc(e)) => return Err(e.into()),
        }
        if last_log.elapsed() > Duration::from_secs(10) {
            tracing::info!(frames = stats.frames, skipped = stats.skipped, "camera running");
            last_log = Instant::now();
        }
    }
    times_us.sort_unstable();
    let q = |p: f64| times_us.get(((times_us.len() as f64 - 1.0) * p).round() as usize).map_or(0.0, |v| *v as f64 / 1e3);
    stats.render_ms = [q(0.5), q(0.99), q(1.0)];
    Ok(stats)
}
