//! `corridor-policy bench`: latency of one chunk = encoder + N expert steps + de-normalization
//! + anchors + validation + iceoryx2 loan/send to a live subscriber, on the calling thread.
//!
//! A vision policy also takes its frame from `{prefix}/image` (published by the bench before
//! each chunk, a fixed test pattern): that copy is part of its chunk's latency.

use corridor::msg::{ActionChunk, ImageFrame, Observation, OBS_FLAG_REQUEST_CHUNK};
use corridor_ipc::stats::LatencyHistogram;
use corridor_ipc::{IpcError, Services};
use serde::Serialize;

use crate::clock::monotonic_ns;
use crate::policy::Policy;
use crate::runner::{FrameGate, Runner, RunnerConfig, StepOutcome};

/// One bench result (printed as a JSON line).
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// Always `"inference"`.
    pub bench: &'static str,
    /// Policy name.
    pub policy: String,
    /// Measured iterations.
    pub iters: usize,
    /// Chunk shape.
    pub t: usize,
    /// Chunk width.
    pub d: usize,
    /// Anchors.
    pub k: usize,
    /// Median chunk latency (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// Worst (µs).
    pub max_us: f64,
    /// Mean (µs).
    pub mean_us: f64,
    /// Chunks that were not sent (must be 0 for a meaningful figure).
    pub dropped: u64,
}

/// Why the bench failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// IPC set-up or transfer.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A chunk was not produced or not received.
    #[error("{0}")]
    Chunk(String),
}

/// Time `iters` chunks (after `warmup` unmeasured ones) for `policy`, each sent over a private
/// iceoryx2 service to a subscriber in this process that must receive it.
pub fn run_bench<P: Policy>(policy: P, iters: usize, warmup: usize) -> Result<BenchReport, BenchError> {
    let prefix = format!("corridor-bench-{}-{}", std::process::id(), monotonic_ns());
    let services = Services::builder().prefix(prefix).node_name("corridor-policy-bench").open()?;
    let chunks = services.chunk_publisher()?;
    let rx = services.chunk_subscriber()?;
    let shape = policy.shape();
    let name = policy.name();
    let spec = policy.image_spec();
    let mut runner = Runner::new(policy, &RunnerConfig { lockstep_only: true, ..RunnerConfig::default() });
    let camera = match spec {
        Some(_) => {
            let cam = services.camera_services()?;
            let tx = cam.image_publisher()?;
            runner = runner.with_frames(FrameGate::new(cam.image_subscriber()?, std::time::Duration::from_secs(1), true));
            Some((cam, tx))
        }
        None => None,
    };
    let mut frame = Box::new(ImageFrame::zeroed());
    if let Some(sp) = spec {
        (frame.views, frame.width, frame.height, frame.cameras_hash) = (sp.views, sp.width, sp.height, sp.cameras_hash);
        let n = sp.bytes();
        frame.pixels[..n].iter_mut().enumerate().for_each(|(i, p)| *p = (i * 37 % 251) as u8);
    }
    let mut obs = Observation::zeroed();
    obs.n_joints = 7;
    obs.ee_pos = [0.45, 0.0, 0.30];
    obs.object = [0.55, 0.05, 0.02];
    obs.goal = [0.60, -0.10, 0.02];
    obs.flags = OBS_FLAG_REQUEST_CHUNK;
    let mut lat = LatencyHistogram::new();
    for i in 0..(warmup + iters) {
        obs.seq = i as u64 + 1;
        obs.time_ns = monotonic_ns();
        obs.task_id = (i % 3) as u32;
        // Vary the state a little so no cache can make later runs trivially cheap.
        obs.q[0] = (i as f64 * 0.01).sin();
        if let Some((_, tx)) = &camera {
            (frame.seq, frame.obs_seq, frame.time_ns) = (obs.seq, obs.seq, obs.time_ns);
            tx.send_copy(&frame)?;
        }
        let t0 = monotonic_ns();
        let outcome = runner.answer(&obs, &chunks);
        let dt = monotonic_ns().saturating_sub(t0);
        match outcome {
            StepOutcome::Sent { .. } => {}
            other => return Err(BenchError::Chunk(format!("iteration {i}: no chunk ({other:?}), counters {:?}", runner.counters()))),
        }
        let got = rx.try_receive()?.ok_or_else(|| BenchError::Chunk(format!("iteration {i}: chunk not received")))?;
        let c: &ActionChunk = &got;
        if c.obs_seq != obs.seq {
            return Err(BenchError::Chunk(format!("iteration {i}: received chunk for obs {} instead of {}", c.obs_seq, obs.seq)));
        }
        if i >= warmup {
            lat.record(dt);
        }
    }
    // NaN, not 0, when nothing was measured (iters = 0): no figure rather than a fast one.
    let us = |ns: u64| if lat.count() == 0 { f64::NAN } else { ns as f64 / 1e3 };
    let c = runner.counters();
    Ok(BenchReport {
        bench: "inference",
        policy: name,
        iters,
        t: shape.t,
        d: shape.d,
        k: shape.k,
        p50_us: us(lat.quantile(0.5)),
        p99_us: us(lat.quantile(0.99)),
        max_us: us(lat.max()),
        mean_us: lat.mean() / 1e3,
        dropped: c.infer_bad_observation + c.infer_non_finite + c.infer_failed + c.invalid_chunks + c.ipc_errors + c.frames_missing,
    })
}
