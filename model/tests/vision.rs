//! A vision bundle (`make_bundle.py --kind vision`: the linear bundle plus a uint8 camera input
//! whose mean brightness shifts the context): the manifest's `[image]` table and the graph's
//! `image` input are checked against each other; the frame reaches the model (two frames, two
//! chunks; the same frame, the same chunk); the policy refuses to run without a frame; and the
//! runner feeds it only a usable frame from `{prefix}/image` — the observation's own in lockstep,
//! one within the age bound otherwise — counting every chunk it could not compute.

mod common;

use std::time::Duration;

use common::*;
use corridor::msg::{cameras_hash, ActionChunk, ImageFrame, Observation, OBS_FLAG_REQUEST_CHUNK};
use corridor_ipc::{CameraServices, Publisher, Services, Subscriber};
use corridor_model::{BundleError, FrameGate, InferError, OnnxOptions, OnnxPolicy, Policy, Runner, RunnerConfig, StepOutcome};

const SIZE: u32 = 8;

fn frame(obs_seq: u64, time_ns: u64, brightness: u8) -> ImageFrame {
    let mut f = ImageFrame::zeroed();
    f.seq = obs_seq;
    f.obs_seq = obs_seq;
    f.time_ns = time_ns;
    f.views = 2;
    f.width = SIZE;
    f.height = SIZE;
    f.cameras_hash = cameras_hash(&["front", "side"]);
    let n = f.bytes();
    f.pixels[..n].iter_mut().enumerate().for_each(|(i, p)| *p = brightness.wrapping_add((i % 7) as u8));
    f
}

fn chunk_for(p: &mut OnnxPolicy, f: &ImageFrame) -> ActionChunk {
    let mut c = ActionChunk::zeroed();
    p.reseed(9);
    p.set_image(f).expect("set_image");
    p.infer(&observation(3, 0), &mut c).expect("infer");
    c
}

#[test]
fn the_frame_reaches_the_model_and_no_frame_means_no_chunk() {
    let dir = make_bundle("vision", &["--kind", "vision", "--size", "8"]);
    let mut p = OnnxPolicy::load(&dir, &OnnxOptions::default()).expect("load vision bundle");
    let spec = p.image_spec().expect("a vision bundle has an image spec");
    assert_eq!((spec.views, spec.width, spec.height, spec.max_age_ns), (2, SIZE, SIZE, 100_000_000));
    assert_eq!(spec.cameras_hash, cameras_hash(&["front", "side"]));

    let mut c = ActionChunk::zeroed();
    let e = p.infer(&observation(3, 0), &mut c).unwrap_err();
    assert!(matches!(&e, InferError::Observation(m) if m.contains("frame")), "{e}");

    let (dark, bright) = (frame(3, 0, 10), frame(3, 0, 200));
    let a = chunk_for(&mut p, &dark);
    let b = chunk_for(&mut p, &bright);
    let a2 = chunk_for(&mut p, &dark);
    assert_ne!(a.actions, b.actions, "the frame does not change the chunk: it never reached the model");
    assert_eq!(a.actions, a2.actions, "same frame, same seed, different chunk");
    // One frame per inference: the next one needs a new frame.
    assert!(p.infer(&observation(4, 0), &mut c).is_err());
}

#[test]
fn manifest_and_graph_must_agree_on_the_image() {
    let dir = make_bundle("vision-hash", &["--kind", "vision", "--size", "8"]);
    edit_manifest(&dir, "cameras = [\"front\", \"side\"]", "cameras = [\"side\", \"front\"]");
    let e = OnnxPolicy::load(&dir, &OnnxOptions::default()).unwrap_err();
    assert!(matches!(&e, BundleError::Manifest { field, .. } if field == "image.cameras_hash"), "{e}");

    let dir = make_bundle("vision-size", &["--kind", "vision", "--size", "8"]);
    edit_manifest(&dir, "width = 8", "width = 16");
    let e = OnnxPolicy::load(&dir, &OnnxOptions::default()).unwrap_err().to_string();
    assert!(e.contains("image") && e.contains("dimension"), "{e}");

    // A state graph with an [image] table: the graph has no `image` input.
    let dir = make_bundle("vision-noinput", &["--kind", "linear"]);
    let hash = cameras_hash(&["front"]);
    let p = dir.join("manifest.toml");
    let text = std::fs::read_to_string(&p).expect("read");
    std::fs::write(&p, format!("{text}\n[image]\ncameras = [\"front\"]\nwidth = 8\nheight = 8\ncameras_hash = {hash}\n")).expect("write");
    let e = OnnxPolicy::load(&dir, &OnnxOptions::default()).unwrap_err().to_string();
    assert!(e.contains("`image`") && e.contains("no such input"), "{e}");
}

/// A vision bundle's runner on private services, the test playing camera and executor.
struct Rig {
    frames_tx: Publisher<ImageFrame>,
    obs_tx: Publisher<Observation>,
    obs_rx: Subscriber<Observation>,
    chunk_tx: Publisher<ActionChunk>,
    chunk_rx: Subscriber<ActionChunk>,
    runner: Runner<OnnxPolicy>,
    _cam: CameraServices,
    _sv: Services,
}

/// `lockstep`: the runner infers on request only and takes only the observation's own frame.
fn rig(tag: &str, lockstep: bool) -> Rig {
    let dir = make_bundle(tag, &["--kind", "vision", "--size", "8"]);
    let policy = OnnxPolicy::load(&dir, &OnnxOptions::default()).expect("load");
    let sv = Services::builder().prefix(unique_prefix(tag)).open().expect("services");
    let cam = sv.camera_services().expect("camera services");
    let gate = FrameGate::new(cam.image_subscriber().expect("image sub"), Duration::from_millis(30), lockstep);
    let runner = Runner::new(policy, &RunnerConfig { lockstep_only: lockstep, ..RunnerConfig::default() }).with_frames(gate);
    Rig {
        frames_tx: cam.image_publisher().expect("image pub"),
        obs_tx: sv.observation_publisher().expect("pub"),
        obs_rx: sv.observation_subscriber().expect("sub"),
        chunk_tx: sv.chunk_publisher().expect("pub"),
        chunk_rx: sv.chunk_subscriber().expect("sub"),
        runner,
        _cam: cam,
        _sv: sv,
    }
}

#[test]
fn the_runner_feeds_only_usable_frames() {
    let Rig { frames_tx, obs_tx, obs_rx, chunk_tx, chunk_rx, mut runner, .. } = rig("vision-runner", true);
    let ask = |seq| {
        let mut o = observation(seq, 0);
        o.flags = OBS_FLAG_REQUEST_CHUNK;
        o
    };

    // The observation's own frame: a chunk.
    let o = ask(5);
    frames_tx.send_copy(&frame(5, o.time_ns, 50)).expect("send frame");
    obs_tx.send_copy(&o).expect("send obs");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Sent { obs_seq: 5, .. }));
    assert_eq!(chunk_rx.try_receive().expect("rx").expect("chunk").obs_seq, 5);

    // Lockstep, the next request with only the previous frame: stale, no chunk.
    let o = ask(6);
    obs_tx.send_copy(&o).expect("send obs");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Dropped { .. }));
    assert_eq!(runner.counters().frames_missing, 1);
    assert!(chunk_rx.try_receive().expect("rx").is_none(), "a chunk from a stale frame was sent");

    // Another camera set: refused and counted as such.
    let o = ask(7);
    let mut wrong = frame(7, o.time_ns, 50);
    wrong.cameras_hash = cameras_hash(&["side", "front"]);
    frames_tx.send_copy(&wrong).expect("send frame");
    obs_tx.send_copy(&o).expect("send obs");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Dropped { .. }));
    assert_eq!((runner.counters().frames_missing, runner.counters().frames_wrong_cameras), (2, 1));

    // The right frame again: the policy answers (nothing stuck).
    let o = ask(8);
    frames_tx.send_copy(&frame(8, o.time_ns, 50)).expect("send frame");
    obs_tx.send_copy(&o).expect("send obs");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Sent { obs_seq: 8, .. }));
    assert_eq!(runner.counters().chunks_sent, 2);
}

#[test]
fn off_lockstep_a_frame_within_the_age_bound_is_used() {
    let Rig { frames_tx, obs_tx, obs_rx, chunk_tx, mut runner, .. } = rig("vision-wall", false);
    // The previous observation's frame (50 ms older, the bound is 100 ms): used.
    let o = observation(11, 0);
    frames_tx.send_copy(&frame(10, o.time_ns - 50_000_000, 50)).expect("send frame");
    obs_tx.send_copy(&o).expect("send obs");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Sent { obs_seq: 11, .. }));
    // 150 ms old: not used.
    let mut o = observation(14, 0);
    o.flags = OBS_FLAG_REQUEST_CHUNK;
    frames_tx.send_copy(&frame(11, o.time_ns - 150_000_000, 50)).expect("send frame");
    obs_tx.send_copy(&o).expect("send obs");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Dropped { .. }));
    assert_eq!(runner.counters().frames_missing, 1);
}
