//! The hot path allocates nothing: a counting global allocator (Rust heap, corridor-testkit)
//! plus MuJoCo's `mju_user_malloc` hook (C heap) around many control ticks on both plants.
use std::sync::atomic::{AtomicUsize, Ordering};

use corridor_testkit::{AllocScope, CountingAlloc};

use corridor::msg::SceneState;
use nalgebra::Vector3;
use corridor_sim::{
    action_to_ee_target, ActionLimits, CartesianTracker, Ik, KinematicPlant, Kinematics, MujocoPlant, Plant, Robot, PlantState, Pose, Task,
    TrackerConfig,
};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::new();

/// MuJoCo's allocations (C heap), counted by the `mju_user_malloc` hook.
static C_ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe extern "C" fn mj_malloc(size: usize) -> *mut libc::c_void {
    C_ALLOCS.fetch_add(1, Ordering::Relaxed);
    let size = size.div_ceil(64).max(1) * 64;
    // SAFETY: 64 is a power of two and size a multiple of it, as aligned_alloc requires.
    unsafe { libc::aligned_alloc(64, size) }
}

unsafe extern "C" fn mj_free(ptr: *mut libc::c_void) {
    // SAFETY: ptr came from aligned_alloc (ours or MuJoCo's default allocator, which on Linux is
    // aligned_alloc as well), both released by free.
    unsafe { libc::free(ptr) }
}

/// A measuring window over both heaps: Rust allocations on this thread, MuJoCo allocations
/// (MuJoCo runs on this thread only).
struct Armed {
    rust: AllocScope,
    c0: usize,
}

fn arm() -> Armed {
    Armed { rust: AllocScope::start(), c0: C_ALLOCS.load(Ordering::Relaxed) }
}

/// (Rust, MuJoCo) allocations since `arm`.
fn disarm(a: Armed) -> (u64, usize) {
    (a.rust.thread().events(), C_ALLOCS.load(Ordering::Relaxed) - a.c0)
}

/// 10 chunk steps × 50 ticks of: action → EE target → tracker (IK) → write → step → read, plus
/// a full IK solve and rejected commands, and per chunk step the scene state a camera renders
/// from (what `corridor-executor --publish-scene` copies out with each observation). Returns
/// whether the plant has a scene state.
fn hot_loop<P: Plant, K: Kinematics>(plant: &mut P, tracker: &mut CartesianTracker<K>, ik: &mut Ik, kin: &mut dyn Kinematics) -> bool {
    let mut s = PlantState::default();
    let mut scene = SceneState::zeroed();
    let mut has_scene = true;
    let lim = ActionLimits::default();
    let mut q = [0.0; 7];
    for k in 0..10 {
        plant.read_world(&mut s);
        has_scene &= plant.scene_state(&mut scene);
        let a = [0.004, if k % 2 == 0 { 0.003 } else { -0.003 }, -0.002, 0.0, 0.0, 0.02, if k > 5 { 1.0 } else { -1.0 }];
        let t = action_to_ee_target(&s.arm.ee, &a, &lim).expect("finite action");
        plant.write_gripper(t.gripper).expect("valid");
        tracker.set_target(&t.pose);
        for _ in 0..50 {
            let qc = *tracker.tick();
            plant.write_joint_targets(&qc).expect("valid");
            plant.step();
            plant.read_world(&mut s);
        }
        let target = Pose { pos: s.arm.ee.pos + Vector3::new(0.02, -0.01, 0.0), rot: s.arm.ee.rot };
        let _ = ik.solve(kin, &target, &s.arm.q, &mut q).expect("finite");
        let mut bad = s.arm.q;
        bad[2] = f64::NAN;
        assert!(plant.write_joint_targets(&bad).is_err());
        assert!(plant.write_joint_targets(&bad[..3]).is_err());
    }
    has_scene
}

#[test]
fn hot_path_allocates_nothing() {
    // SAFETY: set before any MuJoCo object exists and before other threads use MuJoCo (this is the
    // only test in this binary); the hooks are a valid malloc/free pair.
    unsafe {
        mujoco_rs::mujoco_c::mju_user_malloc = Some(mj_malloc);
        mujoco_rs::mujoco_c::mju_user_free = Some(mj_free);
    }

    // The counter sees allocations when armed.
    let a = arm();
    let v = std::hint::black_box(vec![1u8; 16]);
    drop(v);
    assert_eq!(disarm(a), (1, 0), "the counting allocator does not count");

    // MuJoCo plant.
    let mut plant = MujocoPlant::bundled().expect("bundled");
    let scene = plant.reset(Task::PickPlace, 5).expect("valid");
    let mut tracker = CartesianTracker::new(plant.mj_kinematics(), Ik::panda(), TrackerConfig::default(), plant.timestep(), &scene.q0);
    let mut ik = Ik::panda();
    let mut kin = plant.mj_kinematics();
    assert!(C_ALLOCS.load(Ordering::Relaxed) > 0, "the MuJoCo allocation hook is not active");
    hot_loop(&mut plant, &mut tracker, &mut ik, &mut kin); // warm-up
    let a = arm();
    assert!(hot_loop(&mut plant, &mut tracker, &mut ik, &mut kin), "the MuJoCo plant gave no scene state");
    plant.reset_to(&scene).expect("valid");
    let (rust, c) = disarm(a);
    assert_eq!((rust, c), (0, 0), "MuJoCo hot path allocated: {rust} Rust, {c} MuJoCo allocations");

    // Mock plant, boxed kinematics (the executor's default tracker type).
    let mut mock = KinematicPlant::default();
    let scene = mock.reset(Task::Push, 5).expect("valid");
    let mut tracker = CartesianTracker::new(mock.make_kinematics(), Ik::panda(), TrackerConfig::default(), mock.timestep(), &scene.q0);
    let mut kin = mock.make_kinematics();
    hot_loop(&mut mock, &mut tracker, &mut ik, &mut *kin);
    let a = arm();
    assert!(!hot_loop(&mut mock, &mut tracker, &mut ik, &mut *kin), "the kinematic mock has no scene to render");
    let (rust, c) = disarm(a);
    assert_eq!((rust, c), (0, 0), "mock hot path allocated: {rust} Rust, {c} MuJoCo allocations");
}
