//! The image service end to end: a `corridor-camera serve` process renders the scene states this
//! test publishes on `{prefix}/scene` and publishes frames on `{prefix}/image`. Proves the
//! frame's layout (views, size, camera hash, and the pixels byte-for-byte what an in-process
//! [`CameraRig`] renders from the same state: `[views][height][width][3]`), its stamping (the
//! observation's seq, time and episode; frame seq strictly increasing), that frames differ when
//! the scene does (non-vacuity: the arm moved), and that a policy's check refuses a stale frame,
//! one from a later observation, one of another episode and one of other cameras.
#![allow(clippy::unwrap_used)]

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use corridor::msg::{cameras_hash, FrameError, FrameSpec, ImageFrame, SceneState};
use corridor::Observation;
use corridor_camera::{CameraRig, DEFAULT_CAMERAS};
use corridor_ipc::Services;
use corridor_sim::{MujocoPlant, Plant, Task};

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn prefix() -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    format!("cvt_camera_{}_{nanos}", std::process::id())
}

fn scene_of(task: Task, seed: u64, seq: u64, time_ns: u64, episode: u32) -> SceneState {
    let mut plant = MujocoPlant::bundled().unwrap();
    plant.reset(task, seed).unwrap();
    let mut s = SceneState::zeroed();
    assert!(plant.scene_state(&mut s));
    s.seq = seq;
    s.time_ns = time_ns;
    s.episode = episode;
    s.task_id = u32::from(task.id());
    s
}

fn wait_frame(sub: &corridor_ipc::Subscriber<ImageFrame>, obs_seq: u64) -> ImageFrame {
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(f) = sub.try_receive().unwrap() {
            if f.obs_seq == obs_seq {
                return *f;
            }
        }
        assert!(Instant::now() < end, "no frame for observation {obs_seq} within 30 s");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn camera_node_renders_stamps_and_frames_are_checked() {
    let prefix = prefix();
    let services = Services::builder().prefix(prefix.clone()).open().unwrap();
    let cam = services.camera_services().unwrap();
    let scenes = cam.scene_publisher().unwrap();
    let frames = cam.image_subscriber().unwrap();
    let bin = env!("CARGO_BIN_EXE_corridor-camera");
    let _child = Kill(Command::new(bin).args(["serve", "--prefix", &prefix, "--max-frames", "2"]).stdout(Stdio::null()).stderr(Stdio::inherit()).spawn().unwrap());
    // The camera subscribes once it is up; publish only then, so no state is lost.
    let end = Instant::now() + Duration::from_secs(30);
    while cam.scene_subscribers() == 0 {
        assert!(Instant::now() < end, "camera did not subscribe to the scene service");
        std::thread::sleep(Duration::from_millis(5));
    }

    let a = scene_of(Task::PickPlace, 3, 41, 2_000_000_000, 7);
    scenes.send_copy(&a).unwrap();
    let fa = wait_frame(&frames, 41);
    let mut b = scene_of(Task::PickPlace, 3, 42, 2_050_000_000, 7);
    b.qpos[0] += 0.4; // the first arm joint turned: the picture must change
    scenes.send_copy(&b).unwrap();
    let fb = wait_frame(&frames, 42);

    // Layout.
    let mut rig = CameraRig::bundled(&DEFAULT_CAMERAS, 64, 64).unwrap();
    assert_eq!((fa.views, fa.width, fa.height), (2, 64, 64));
    assert_eq!(fa.cameras_hash, cameras_hash(&DEFAULT_CAMERAS));
    assert_eq!(fa.bytes(), 2 * 64 * 64 * 3);
    let mut mine = vec![0u8; rig.frame_bytes()];
    rig.render(&a, &mut mine).unwrap();
    assert_eq!(fa.data(), &mine[..], "the served frame is not the rig's rendering of the same state");
    assert!(fa.pixels[fa.bytes()..].iter().all(|&x| x == 0), "bytes past the image data are not zero");
    assert_ne!(fa.data(), fb.data(), "frames of different scenes are identical");
    // Each view is a picture (not blank), and the two views differ.
    let n = 64 * 64 * 3;
    for v in 0..2 {
        let view = &fa.data()[v * n..(v + 1) * n];
        let (lo, hi) = (view.iter().min().unwrap(), view.iter().max().unwrap());
        assert!(hi - lo > 50, "view {v} has no contrast ({lo}..{hi})");
    }
    assert_ne!(&fa.data()[..n], &fa.data()[n..]);

    // Stamping.
    assert_eq!((fa.obs_seq, fa.time_ns, fa.episode), (41, 2_000_000_000, 7));
    assert_eq!((fb.obs_seq, fb.time_ns), (42, 2_050_000_000));
    assert!(fb.seq > fa.seq && fa.seq >= 1);
    assert!(fa.send_time_ns > 0);

    // The policy's check.
    let mut obs = Observation::zeroed();
    obs.seq = 42;
    obs.time_ns = 2_050_000_000;
    obs.episode = 7;
    let lockstep = FrameSpec { cameras_hash: cameras_hash(&DEFAULT_CAMERAS), views: 2, width: 64, height: 64, max_age_ns: 0 };
    assert_eq!(fb.check_for(&obs, &lockstep), Ok(()));
    assert_eq!(fa.check_for(&obs, &lockstep), Err(FrameError::Stale { age_ns: 50_000_000 }), "a frame of the previous observation is stale in lockstep");
    let wall = FrameSpec { max_age_ns: 100_000_000, ..lockstep };
    assert_eq!(fa.check_for(&obs, &wall), Ok(()), "a 50 ms old frame is young enough for a 100 ms bound");
    assert_eq!(fa.check_for(&obs, &FrameSpec { max_age_ns: 40_000_000, ..lockstep }), Err(FrameError::Stale { age_ns: 50_000_000 }));
    obs.seq = 41;
    obs.time_ns = 2_000_000_000;
    assert_eq!(fb.check_for(&obs, &wall), Err(FrameError::FromTheFuture));
    obs.episode = 8;
    assert_eq!(fa.check_for(&obs, &wall), Err(FrameError::OtherEpisode));
    obs.episode = 7;
    let other = FrameSpec { cameras_hash: cameras_hash(&["front"]), views: 1, ..lockstep };
    assert!(matches!(fa.check_for(&obs, &other), Err(FrameError::WrongCameras { .. })));
}

#[test]
fn bad_rig_settings_are_clear_errors() {
    let e = CameraRig::bundled(&["front", "nosuch"], 64, 64).unwrap_err();
    assert!(e.to_string().contains("no camera named `nosuch`"), "{e}");
    let e = CameraRig::bundled(&["front"], 128, 128).unwrap_err();
    assert!(e.to_string().contains("do not fit a frame"), "{e}");
    let e = CameraRig::bundled(&["front", "side", "front"], 32, 32).unwrap_err();
    assert!(e.to_string().contains("do not fit a frame"), "{e}");
}

#[test]
fn a_scene_of_another_model_or_with_nan_is_refused() {
    let mut rig = CameraRig::bundled(&["front"], 32, 32).unwrap();
    let mut buf = vec![0u8; rig.frame_bytes()];
    let mut s = scene_of(Task::Reach, 1, 1, 1, 0);
    rig.render(&s, &mut buf).unwrap();
    s.nq -= 1;
    assert!(rig.render(&s, &mut buf).unwrap_err().to_string().contains("nq"));
    s.nq += 1;
    s.qpos[3] = f64::NAN;
    assert!(rig.render(&s, &mut buf).unwrap_err().to_string().contains("non-finite"));
}
