//! The two adapters over the one script: they agree on the first step for the same state, and
//! the per-step adapter's closed-loop differences (arrival tolerance, holds counted out, holds
//! already done, noise) do what they are for.
use corridor::msg::{layout, ActionChunk, Observation};
use corridor_arm::pose::rot_exp;
use corridor_tasks::geometry::{tcp_down, BIN_FLOOR_Z, CUBE_HALF, GRIPPER_CLOSED, GRIPPER_OPEN, PLACE_Z};
use corridor_tasks::rng::Rng;
use corridor_tasks::{ChunkConfig, ChunkExpert, Phase, StepConfig, StepExpert, Task, WorldView};
use nalgebra::{UnitQuaternion, Vector3};

fn wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.quaternion();
    [c.w, c.i, c.j, c.k]
}

/// An observation of `task` with the TCP at `ee` (pointing down, tilted by `tilt`).
fn obs(task: Task, ee: [f64; 3], object: [f64; 3], goal: [f64; 3], gripper: f64, width: f64, tilt: [f64; 3]) -> Observation {
    let mut o = Observation::zeroed();
    o.seq = 1;
    o.task_id = u32::from(task.id());
    o.n_joints = 7;
    o.qd[..7].copy_from_slice(&[0.05; 7]);
    o.ee_pos = ee;
    o.ee_quat = wxyz(&(rot_exp(&Vector3::from(tilt)) * tcp_down()));
    o.object = object;
    o.goal = goal;
    o.gripper = gripper;
    o.gripper_width = width;
    o
}

fn first_row(ex: &mut ChunkExpert, o: &Observation) -> ([f32; 7], Phase) {
    let mut c = ActionChunk::zeroed();
    let phase = ex.infer(o, &mut c).expect("chunk");
    let a = c.actions[0];
    assert_eq!(&a[layout::DP], &a[layout::DPOS]);
    let mut r = [0.0; 7];
    r[..3].copy_from_slice(&a[layout::DPOS]);
    r[3..6].copy_from_slice(&a[layout::DROT]);
    r[6] = a[layout::GRIPPER];
    (r, phase)
}

fn step_row(cfg: StepConfig, o: &Observation) -> [f32; 7] {
    let task = Task::from_task_id(o.task_id).expect("task");
    StepExpert::new(task, cfg, 0).act(&WorldView::from_observation(o)).map(|v| v as f32)
}

/// One state per phase of every task, none of them within the step adapter's arrival
/// tolerance of a waypoint: the default adapters take the same first step.
#[test]
fn first_steps_agree_in_every_phase() {
    let cube = [0.52, 0.05, CUBE_HALF];
    let push_goal = [0.60, -0.04, 0.0];
    let bin = [0.50, -0.16, 0.0];
    let tilt = [0.03, -0.02, 0.05];
    let cases = [
        (Phase::Reach, obs(Task::Reach, [0.45, 0.0, 0.32], cube, [0.55, 0.12, 0.2], GRIPPER_OPEN, 0.08, tilt)),
        (Phase::PushApproach, obs(Task::Push, [0.45, 0.0, 0.32], cube, push_goal, GRIPPER_OPEN, 0.08, tilt)),
        (Phase::PushApproach, obs(Task::Push, [0.50, 0.12, 0.04], cube, push_goal, GRIPPER_CLOSED, 0.0, tilt)),
        (Phase::PushDescend, obs(Task::Push, [0.475, 0.085, 0.09], cube, push_goal, GRIPPER_CLOSED, 0.0, tilt)),
        (Phase::Push, obs(Task::Push, [0.484, 0.079, 0.03], cube, push_goal, GRIPPER_CLOSED, 0.0, tilt)),
        (Phase::PushDone, obs(Task::Push, [0.56, 0.0, 0.03], [0.601, -0.041, CUBE_HALF], push_goal, GRIPPER_CLOSED, 0.0, tilt)),
        (Phase::PickApproach, obs(Task::PickPlace, [0.45, 0.0, 0.32], cube, bin, GRIPPER_OPEN, 0.08, tilt)),
        (Phase::PickApproach, obs(Task::PickPlace, [0.47, 0.0, 0.04], cube, bin, GRIPPER_OPEN, 0.08, tilt)),
        (Phase::PickDescend, obs(Task::PickPlace, [0.523, 0.052, 0.09], cube, bin, GRIPPER_OPEN, 0.08, tilt)),
        (Phase::Grasp, obs(Task::PickPlace, [0.52, 0.05, 0.026], cube, bin, GRIPPER_CLOSED, 0.07, tilt)),
        (Phase::Carry, obs(Task::PickPlace, [0.52, 0.05, 0.06], [0.52, 0.05, 0.06], bin, GRIPPER_CLOSED, 0.05, tilt)),
        (Phase::Carry, obs(Task::PickPlace, [0.50, -0.16, 0.12], [0.50, -0.16, 0.12], bin, GRIPPER_CLOSED, 0.05, tilt)),
        (Phase::Regrasp, obs(Task::PickPlace, [0.45, 0.0, 0.2], cube, bin, GRIPPER_CLOSED, 0.0, tilt)),
        (Phase::Release, obs(Task::PickPlace, [0.50, -0.16, 0.09], [0.50, -0.15, BIN_FLOOR_Z + CUBE_HALF], bin, GRIPPER_CLOSED, 0.06, tilt)),
        (Phase::Release, obs(Task::PickPlace, [0.50, -0.16, 0.09], [0.50, -0.15, BIN_FLOOR_Z + CUBE_HALF], bin, GRIPPER_OPEN, 0.08, tilt)),
    ];
    for (want, o) in cases {
        let (chunk, phase) = first_row(&mut ChunkExpert::new(ChunkConfig::default()), &o);
        assert_eq!(phase, want, "{o:?}");
        assert_eq!(chunk, step_row(StepConfig::noiseless(), &o), "{want:?}: first steps differ");
    }
}

/// Random states of every task: with the chunk's exact arrival, the step adapter's first step is
/// the chunk's first row, bit for bit after the f32 cast.
#[test]
fn first_steps_agree_on_random_states() {
    let mut rng = Rng::new(0xADA9, 0);
    let mut u = |lo: f64, hi: f64| rng.uniform(lo, hi);
    let exact = StepConfig { arrive_tol: 1e-6, ..StepConfig::noiseless() };
    let mut phases = std::collections::HashSet::new();
    for case in 0..3000 {
        let task = Task::ALL[case % 3];
        let object = [u(0.4, 0.6), u(-0.15, 0.15), if u(0.0, 1.0) < 0.7 { CUBE_HALF } else { u(0.03, 0.2) }];
        let goal = [u(0.4, 0.6), u(-0.2, 0.2), if task == Task::Reach { u(0.08, 0.4) } else { 0.0 }];
        let mut ee = [u(0.35, 0.65), u(-0.25, 0.25), u(0.02, 0.35)];
        if u(0.0, 1.0) < 0.4 {
            ee = [object[0] + u(-0.03, 0.03), object[1] + u(-0.03, 0.03), object[2] + u(-0.01, 0.12)];
        }
        let grip = if u(0.0, 1.0) < 0.5 { GRIPPER_OPEN } else { GRIPPER_CLOSED };
        let tilt = [u(-0.3, 0.3), u(-0.3, 0.3), u(-0.3, 0.3)];
        let o = obs(task, ee, object, goal, grip, u(0.0, 0.08), tilt);
        let (chunk, phase) = first_row(&mut ChunkExpert::new(ChunkConfig::default()), &o);
        phases.insert(format!("{phase:?}"));
        assert_eq!(chunk, step_row(exact, &o), "case {case} ({phase:?}): first steps differ");
    }
    assert!(phases.len() >= 9, "the random states cover most phases: {phases:?}");
}

/// Replanning every step, both adapters follow the same path (with the chunk's exact arrival,
/// so that the landing step is the same too): the chunk adapter continues the velocity of its
/// last chunk's first step, the step adapter that of its last step.
#[test]
fn replanned_every_step_the_adapters_follow_the_same_path() {
    let mut o = obs(Task::Reach, [0.45, 0.0, 0.32], [0.5, 0.0, CUBE_HALF], [0.58, -0.15, 0.12], GRIPPER_OPEN, 0.08, [0.1, 0.0, -0.1]);
    let mut chunk = ChunkExpert::new(ChunkConfig::default());
    let mut step = StepExpert::new(Task::Reach, StepConfig { arrive_tol: 1e-6, ..StepConfig::noiseless() }, 0);
    let mut moved = 0.0;
    for i in 0..60 {
        let (c, _) = first_row(&mut chunk, &o);
        let s = step.act(&WorldView::from_observation(&o));
        for k in 0..7 {
            assert!((f64::from(c[k]) - s[k]).abs() < 1e-6, "step {i} column {k}: chunk {} vs step {}", c[k], s[k]);
        }
        o.ee_pos = [o.ee_pos[0] + s[0], o.ee_pos[1] + s[1], o.ee_pos[2] + s[2]];
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o.ee_quat[0], o.ee_quat[1], o.ee_quat[2], o.ee_quat[3]));
        o.ee_quat = wxyz(&(rot_exp(&Vector3::new(s[3], s[4], s[5])) * q));
        o.seq += 1;
        moved += Vector3::new(s[0], s[1], s[2]).norm();
    }
    assert!(moved > 0.2, "it moved ({moved} m)");
    let err = (Vector3::from(o.ee_pos) - Vector3::from(o.goal)).norm();
    assert!(err < 1e-5, "and arrived ({err} m off)");
}

/// Within the arrival tolerance the step adapter takes the waypoint as reached; the chunk,
/// rolled out on a predicted pose, lands on it first.
#[test]
fn step_adapter_arrives_within_its_tolerance() {
    let cube = [0.52, 0.05, CUBE_HALF];
    let o = obs(Task::PickPlace, [0.52, 0.05, CUBE_HALF + 0.0015], cube, [0.5, -0.16, 0.0], GRIPPER_OPEN, 0.08, [0.0; 3]);
    let (chunk, phase) = first_row(&mut ChunkExpert::new(ChunkConfig::default()), &o);
    assert_eq!(phase, Phase::PickDescend);
    assert!((chunk[2] + 0.0015).abs() < 1e-6 && chunk[6] == -1.0, "the chunk lands on the cube centre first: {chunk:?}");
    let s = step_row(StepConfig::noiseless(), &o);
    assert_eq!(&s[..3], &[0.0; 3], "the step adapter is there");
    assert_eq!(s[6], 1.0, "and closes");
}

/// A hold is counted out although the world changes under it, as a chunk executes it
/// open-loop: the release waits for the gripper instead of chasing the falling cube.
#[test]
fn holds_are_counted_out() {
    let cfg = StepConfig::noiseless();
    let bin = Vector3::new(0.5, -0.16, 0.0);
    let place = Vector3::new(bin.x, bin.y, PLACE_Z);
    let mut w = WorldView { ee: corridor_arm::Pose { pos: place, rot: tcp_down() }, gripper_cmd: GRIPPER_CLOSED, gripper_width: 2.0 * CUBE_HALF, goal: bin, ..WorldView::default() };
    w.object.pos = place;
    let mut ex = StepExpert::new(Task::PickPlace, cfg, 0);
    let a = ex.act(&w);
    assert_eq!((&a[..3], a[6]), (&[0.0; 3][..], GRIPPER_OPEN), "at the place height: open");
    // The fingers open, the cube falls: a fresh plan would read "not held, not in the bin yet"
    // and go after it.
    w.gripper_cmd = GRIPPER_OPEN;
    w.gripper_width = 0.065;
    w.object.pos.z = 0.07;
    let fresh = StepExpert::new(Task::PickPlace, cfg, 0).act(&w);
    assert!(fresh[2] < 0.0, "a fresh plan descends after the cube: {fresh:?}");
    for i in 1..cfg.script.open_steps {
        let a = ex.act(&w);
        assert_eq!((&a[..3], a[6]), (&[0.0; 3][..], GRIPPER_OPEN), "hold step {i}");
    }
    // In the bin now: retreat upwards.
    w.object.pos.z = BIN_FLOOR_Z + CUBE_HALF;
    let a = ex.act(&w);
    assert!(a[2] > 0.0 && a[6] == GRIPPER_OPEN, "retreats: {a:?}");
}

/// A grasp hold is held once: when the fingers stay wide (a cube gripped across its corners),
/// the lift follows instead of another hold.
#[test]
fn a_hold_already_in_force_is_done() {
    let cfg = StepConfig::noiseless();
    let cube = Vector3::new(0.52, 0.05, CUBE_HALF);
    let w = WorldView { ee: corridor_arm::Pose { pos: cube, rot: tcp_down() }, gripper_cmd: GRIPPER_CLOSED, gripper_width: 0.065, object: corridor_arm::Pose { pos: cube, rot: UnitQuaternion::identity() }, goal: Vector3::new(0.5, -0.16, 0.0) };
    let mut ex = StepExpert::new(Task::PickPlace, cfg, 0);
    for i in 0..cfg.script.close_steps {
        let a = ex.act(&w);
        assert_eq!((&a[..3], a[6]), (&[0.0; 3][..], GRIPPER_CLOSED), "closing, step {i}");
    }
    let a = ex.act(&w);
    assert!(a[2] > 0.0 && a[6] == GRIPPER_CLOSED, "lifts after {} steps: {a:?}", cfg.script.close_steps);
}

#[test]
fn noise_is_seeded_and_optional() {
    let o = obs(Task::Reach, [0.45, 0.0, 0.32], [0.5, 0.0, CUBE_HALF], [0.58, -0.15, 0.12], GRIPPER_OPEN, 0.08, [0.0; 3]);
    let w = WorldView::from_observation(&o);
    let run = |seed: u64, cfg: StepConfig| {
        let mut ex = StepExpert::new(Task::Reach, cfg, seed);
        (0..5).map(|_| ex.act(&w)).collect::<Vec<_>>()
    };
    let noisy = StepConfig::default();
    assert_eq!(run(3, noisy), run(3, noisy));
    assert_ne!(run(3, noisy), run(4, noisy));
    assert_eq!(run(3, StepConfig::noiseless()), run(4, StepConfig::noiseless()));
    // Noise does not leak into the velocity carried on: the noiseless part is the same path.
    let (a, b) = (run(3, noisy), run(3, StepConfig::noiseless()));
    for (x, y) in a.iter().zip(&b) {
        assert!((x[0] - y[0]).abs() < 6.0 * noisy.noise_pos && x[6] == y[6]);
    }
}
