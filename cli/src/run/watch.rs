//! The passive recorder (subscribers on the run's services) and the loop that supervises the
//! processes until the executor exits.
use std::process::ExitStatus;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use corridor::msg::ImageFrame;
use corridor::{ActionChunk, Observation, Telemetry};
use corridor_ipc::{CameraServices, Services, Subscriber};

use super::children::{signal, Children};
use crate::error::CliError;
use crate::report::Recording;

/// A third participant on the run's services: it only reads.
pub struct Recorder {
    obs: Subscriber<Observation>,
    tel: Subscriber<Telemetry>,
    chunks: Subscriber<ActionChunk>,
    frames: Option<Subscriber<ImageFrame>>,
    // Kept open for the ports' lifetime.
    _camera: Option<CameraServices>,
    _services: Services,
}

impl Recorder {
    /// Opened before the processes start, so that it sees their first messages; `images`: the
    /// camera's frames too.
    pub fn open(prefix: &str, images: bool) -> Result<Self, CliError> {
        let sv = Services::builder().prefix(prefix.to_owned()).node_name("corridor-run").open()?;
        let obs = sv.observation_subscriber()?;
        let tel = sv.telemetry_subscriber()?;
        let chunks = sv.chunk_subscriber()?;
        let camera = if images { Some(sv.camera_services()?) } else { None };
        let frames = match &camera {
            Some(c) => Some(c.image_subscriber()?),
            None => None,
        };
        Ok(Self { obs, tel, chunks, frames, _camera: camera, _services: sv })
    }

    /// Everything pending into `rec`; whether there was anything.
    fn drain(&self, rec: &mut Recording) -> bool {
        let mut got = false;
        while let Ok(Some(o)) = self.obs.try_receive() {
            rec.observation(&o);
            got = true;
        }
        while let Ok(Some(c)) = self.chunks.try_receive() {
            rec.chunk(&c);
            got = true;
        }
        while let Ok(Some(t)) = self.tel.try_receive() {
            rec.telemetry(&t);
            got = true;
        }
        if let Some(rx) = &self.frames {
            while let Ok(Some(f)) = rx.try_receive() {
                rec.frame(&f);
                got = true;
            }
        }
        got
    }
}

/// How the run ended.
#[derive(Debug)]
pub struct Ended {
    pub executor: ExitStatus,
    policy_died: Option<ExitStatus>,
    camera_died: Option<ExitStatus>,
    never_connected: bool,
}

impl Ended {
    /// An error when the run ended for another reason than the executor finishing: a policy or
    /// camera that exited, or a policy that never sent a chunk.
    pub fn check(&self, connect_timeout_s: f64) -> Result<(), CliError> {
        if let Some(status) = self.policy_died {
            return Err(CliError::ChildDied { name: "corridor-policy", status });
        }
        if let Some(status) = self.camera_died {
            return Err(CliError::ChildDied { name: "corridor-camera", status });
        }
        if self.never_connected {
            return Err(CliError::NeverConnected(connect_timeout_s));
        }
        Ok(())
    }
}

/// Record until the executor exits. The executor is asked to stop (SIGINT) when the run is
/// interrupted, when the policy or the camera exits (nothing would act or see again), and when
/// no chunk came within `connect_timeout_s`.
pub fn supervise(recorder: &Recorder, kids: &mut Children, stop: &AtomicBool, connect_timeout_s: f64) -> (Recording, Ended) {
    let mut rec = Recording::default();
    let (mut policy_died, mut camera_died, mut never_connected) = (None, None, false);
    let started = Instant::now();
    loop {
        let got = recorder.drain(&mut rec);
        if let Some(st) = kids.camera.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
            camera_died = Some(st);
            kids.camera = None;
            signal(&kids.exec, libc::SIGINT);
        }
        if stop.load(Ordering::Relaxed) {
            signal(&kids.exec, libc::SIGINT);
        }
        if let Some(st) = kids.policy.as_mut().and_then(|p| p.try_wait().ok().flatten()) {
            policy_died = Some(st);
            kids.policy = None;
            signal(&kids.exec, libc::SIGINT);
        }
        if !never_connected && rec.chunks.is_empty() && started.elapsed().as_secs_f64() > connect_timeout_s {
            never_connected = true;
            signal(&kids.exec, libc::SIGINT);
        }
        if let Ok(Some(executor)) = kids.exec.try_wait() {
            return (rec, Ended { executor, policy_died, camera_died, never_connected });
        }
        if !got {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}
