//! The scripted expert's script, shared by both adapters ([`crate::chunk`], [`crate::step`]).
//!
//! [`plan`] reads a [`WorldView`], decides which phase of the task it is in and writes the rest
//! of the task as a list of segments (straight moves to waypoints, gripper holds); a
//! [`Rollout`] turns that list into 50 ms steps on a predicted TCP pose.
//!
//! Motion: each move is an acceleration-limited pursuit of its waypoint (speed ≤ the segment's
//! speed, |Δv| ≤ [`ScriptConfig::accel`] per step, braking so that the TCP arrives at rest), so
//! the steps form smooth straight strokes with no corners and no speed jumps. The orientation
//! is servoed to [`tcp_down`] (the home orientation) at ≤ [`ScriptConfig::rot_step`] per step;
//! rotations are about the TCP, so they do not move it.
//!
//! Tasks:
//! * reach: go to the goal.
//! * push (gripper closed, a compact pusher the cube cannot slip into): rise if low, go above a
//!   stand-off point behind the cube (seen from the goal), descend to cube-centre height, push
//!   along the cube→goal direction until the pusher, [`PUSH_CONTACT`] behind the cube centre,
//!   has brought it onto the goal.
//! * pick_place: rise if low, go [`PICK_HOVER`] above the cube, descend to its centre, close,
//!   lift to [`CARRY_Z`], carry above the bin, lower to [`PLACE_Z`], open (the cube drops in),
//!   retreat to [`RETREAT_Z`].
//!
//! Every plan re-derives the phase from the view (held or not from the gripper command, the
//! finger opening and the cube's offset; pushing or not from where the pusher is relative to
//! the cube), so slips and misses are corrected at the rate the adapter replans.
use corridor_arm::pose::{rot_error, rot_exp};
use corridor_arm::Pose;
use nalgebra::{UnitQuaternion, Vector3};

use crate::geometry::{tcp_down, BIN_INNER_HALF, CARRY_Z, CUBE_HALF, GRIPPER_CLOSED, GRIPPER_OPEN, IN_BIN_MAX_Z, LOW_Z, PICK_HOVER, PLACE_Z, PUSH_CONTACT, PUSH_HOVER, RETREAT_Z};
use crate::task::Task;
use crate::view::WorldView;

type V = Vector3<f64>;

/// Script parameters (metres per 50 ms step unless noted).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScriptConfig {
    /// Transit speed (0.012 m/step = 0.24 m/s).
    pub max_step: f64,
    /// Speed near the object: descents, lifting, lowering (0.12 m/s).
    pub fine_step: f64,
    /// Pushing speed (0.08 m/s).
    pub push_step: f64,
    /// Largest change of the per-step displacement between steps (m/step²; 0.002 = 0.8 m/s²).
    pub accel: f64,
    /// Largest rotation per step (rad).
    pub rot_step: f64,
    /// Orientation errors above this (rad) are not corrected (an unexpected pose: the script
    /// does not swing the wrist around; it keeps the orientation instead).
    pub rot_correct_max: f64,
    /// TCP height when pushing or grasping.
    pub low_z: f64,
    /// Push: approach height above `low_z`.
    pub hover: f64,
    /// Push: pusher centre to cube centre at contact, along the push direction.
    pub push_contact: f64,
    /// Push: extra stand-off behind the contact point for the descent.
    pub push_standoff: f64,
    /// Pick: approach height above the cube centre.
    pub pick_hover: f64,
    /// Pick: TCP height of the lift and the carry.
    pub carry_z: f64,
    /// Pick: TCP height at which the cube is released over the bin.
    pub place_z: f64,
    /// Pick: TCP height of the final retreat.
    pub retreat_z: f64,
    /// Steps to hold while the gripper closes.
    pub close_steps: usize,
    /// Steps to hold while the gripper opens.
    pub open_steps: usize,
}

impl Default for ScriptConfig {
    fn default() -> Self {
        Self {
            max_step: 0.012,
            fine_step: 0.006,
            push_step: 0.004,
            accel: 0.002,
            rot_step: 0.04,
            rot_correct_max: 0.6,
            low_z: LOW_Z,
            hover: PUSH_HOVER,
            push_contact: PUSH_CONTACT,
            push_standoff: 0.012,
            pick_hover: PICK_HOVER,
            carry_z: CARRY_Z,
            place_z: PLACE_Z,
            retreat_z: RETREAT_Z,
            close_steps: 8,
            open_steps: 6,
        }
    }
}

/// Where the script starts for a view (for logs and tests).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Reach: moving to the goal.
    Reach,
    /// Push: going above the stand-off point.
    PushApproach,
    /// Push: descending behind the cube.
    PushDescend,
    /// Push: pushing.
    Push,
    /// Push: the cube is on the goal.
    PushDone,
    /// Pick: going above the cube.
    PickApproach,
    /// Pick: descending onto the cube.
    PickDescend,
    /// Pick: closing on the cube.
    Grasp,
    /// Pick: holding the cube (lift, carry, lower, release, retreat).
    Carry,
    /// Pick: the gripper is closed on nothing: open.
    Regrasp,
    /// Pick: the cube is in the bin: open and retreat.
    Release,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Seg {
    /// Go to `to` at up to `speed` per step, gripper command `grip`.
    Move { to: V, speed: f64, grip: f64 },
    /// Stay for `steps` steps, gripper command `grip`.
    Hold { steps: usize, grip: f64 },
}

const SEGS: usize = 12;

/// The rest of a task as segments (at most 12; the longest script has 8).
#[derive(Clone, Copy, Debug)]
pub struct Script {
    segs: [Seg; SEGS],
    n: usize,
}

impl Script {
    /// Segments in the script.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether the script has no segment.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    fn new() -> Self {
        Self { segs: [Seg::Hold { steps: 0, grip: GRIPPER_OPEN }; SEGS], n: 0 }
    }
    fn push(&mut self, s: Seg) {
        if self.n < SEGS {
            self.segs[self.n] = s;
            self.n += 1;
        }
    }
    fn go(&mut self, to: V, speed: f64, grip: f64) {
        self.push(Seg::Move { to, speed, grip });
    }
    fn hold(&mut self, steps: usize, grip: f64) {
        self.push(Seg::Hold { steps, grip });
    }
}

fn dist_xy(a: &V, b: &V) -> f64 {
    ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt()
}

fn at_z(p: &V, z: f64) -> V {
    V::new(p.x, p.y, z)
}

/// The script for `task` from the world `w`, and the phase it starts in.
pub fn plan(task: Task, w: &WorldView, c: &ScriptConfig) -> (Script, Phase) {
    let mut sc = Script::new();
    let phase = match task {
        Task::Reach => {
            sc.go(w.goal, c.max_step, GRIPPER_OPEN);
            Phase::Reach
        }
        Task::Push => plan_push(w, c, &mut sc),
        Task::PickPlace => plan_pick_place(w, c, &mut sc),
    };
    (sc, phase)
}

fn plan_push(w: &WorldView, c: &ScriptConfig, sc: &mut Script) -> Phase {
    let (ee, cube, goal) = (w.ee.pos, w.object.pos, w.goal);
    let grip = GRIPPER_CLOSED; // a compact pusher the cube cannot slip between
    let mut to_goal = goal - cube;
    to_goal.z = 0.0;
    let dist = to_goal.norm();
    if dist < 0.004 {
        sc.hold(0, grip);
        return Phase::PushDone;
    }
    let d = to_goal * (1.0 / dist);
    let behind = at_z(&(cube - d * (c.push_contact + c.push_standoff)), c.low_z);
    let hover = at_z(&behind, c.low_z + c.hover);
    let end = at_z(&(goal - d * c.push_contact), c.low_z);
    let mut rel = ee - cube;
    rel.z = 0.0;
    let along = rel.x * d.x + rel.y * d.y;
    let lateral = (rel - d * along).norm();
    let low = ee.z < c.low_z + 0.02;
    let phase = if low && lateral < 0.012 && along < -CUBE_HALF - 0.004 && along > -(c.push_contact + c.push_standoff + 0.02) {
        Phase::Push
    } else if dist_xy(&ee, &behind) < 0.015 && ee.z < hover.z + 0.03 {
        Phase::PushDescend
    } else {
        Phase::PushApproach
    };
    if phase == Phase::PushApproach {
        if ee.z < c.low_z + c.hover - 0.02 {
            // Low (a push that lost the cube): straight up first, clear of the cube.
            sc.go(at_z(&ee, c.low_z + c.hover), c.fine_step, grip);
        }
        sc.go(hover, c.max_step, grip);
    }
    if phase != Phase::Push {
        sc.go(behind, c.fine_step, grip);
    }
    sc.go(end, c.push_step, grip);
    phase
}

fn plan_pick_place(w: &WorldView, c: &ScriptConfig, sc: &mut Script) -> Phase {
    let (ee, cube, bin) = (w.ee.pos, w.object.pos, w.goal);
    let closed = w.gripper_cmd > 0.0;
    let width = w.gripper_width;
    let near = (cube - ee).norm() < 0.03;
    let in_bin = (cube.x - bin.x).abs() < BIN_INNER_HALF - 0.005 && (cube.y - bin.y).abs() < BIN_INNER_HALF - 0.005 && cube.z < IN_BIN_MAX_Z;
    let above_bin = at_z(&bin, c.carry_z);
    let place = at_z(&bin, c.place_z);
    let retreat = at_z(&bin, c.retreat_z);
    let (open, shut) = (GRIPPER_OPEN, GRIPPER_CLOSED);
    let carry = |sc: &mut Script, from: &V| {
        sc.go(at_z(from, c.carry_z), c.fine_step, shut);
        sc.go(above_bin, c.max_step, shut);
        sc.go(place, c.fine_step, shut);
        sc.hold(c.open_steps, open);
        sc.go(retreat, c.max_step, open);
    };
    if closed && near && width > 0.02 {
        // Holding the cube, or closing on it.
        let phase = if width > 2.0 * CUBE_HALF + 0.004 {
            sc.hold(c.close_steps, shut);
            Phase::Grasp
        } else {
            Phase::Carry
        };
        if dist_xy(&ee, &bin) < 0.01 && ee.z < c.carry_z + 0.01 {
            // Already over the bin (lowering): no need to go back up.
            sc.go(place, c.fine_step, shut);
            sc.hold(c.open_steps, open);
            sc.go(retreat, c.max_step, open);
        } else {
            carry(sc, &ee);
        }
        return phase;
    }
    if in_bin {
        if closed {
            sc.hold(c.open_steps, open);
        }
        sc.go(at_z(&ee, ee.z.max(c.retreat_z)), c.max_step, open);
        return Phase::Release;
    }
    let mut phase = Phase::PickApproach;
    if closed {
        // Closed on nothing (a miss or a drop): open before approaching again.
        sc.hold(c.open_steps, open);
        phase = Phase::Regrasp;
    }
    let over = at_z(&cube, cube.z + c.pick_hover);
    if !closed && dist_xy(&ee, &cube) < 0.008 && ee.z < over.z + 0.02 {
        phase = Phase::PickDescend;
    } else {
        if ee.z < cube.z + c.pick_hover - 0.03 {
            sc.go(at_z(&ee, over.z), c.fine_step, open);
        }
        sc.go(over, c.max_step, open);
    }
    sc.go(cube, c.fine_step, open);
    sc.hold(c.close_steps, shut);
    carry(sc, &cube);
    phase
}

/// One step of a rollout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ScriptStep {
    /// TCP displacement (world frame) [m].
    pub dpos: V,
    /// Rotation increment (world-frame axis-angle, applied on the left) [rad].
    pub drot: V,
    /// Gripper command.
    pub grip: f64,
    /// When the step belongs to a hold: `(steps held so far, including this one, of steps)`.
    pub hold: Option<(usize, usize)>,
}

/// When a move counts as arrived, and whether a hold can be skipped: the two places where a
/// rollout on a predicted pose (the chunk) and one on the measured pose (the step adapter)
/// must differ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Arrival {
    /// A move is done within this distance of its waypoint (and at ≤ one acceleration step of
    /// speed) [m].
    pub tol: f64,
    /// The gripper command in force and for how many steps it has been: a hold with that
    /// command is already done when it has lasted that long.
    pub grip_age: Option<(f64, usize)>,
}

impl Arrival {
    /// On a predicted pose: the rollout lands on every waypoint exactly and holds in full.
    pub const EXACT: Arrival = Arrival { tol: 1e-6, grip_age: None };
}

/// Rolls a [`Script`] out step by step from a start pose and velocity.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rollout {
    script: Script,
    cfg: ScriptConfig,
    arrival: Arrival,
    p: V,
    v: V,
    q: UnitQuaternion<f64>,
    correct_rot: bool,
    /// Active segment.
    j: usize,
    /// Steps spent in the current hold.
    held: usize,
    grip: f64,
}

/// The rotation step toward [`tcp_down`] from `q`, at most `max` rad.
fn rot_toward_down(q: &UnitQuaternion<f64>, max: f64) -> V {
    let mut r = rot_error(&tcp_down(), q);
    let n = r.norm();
    if n > max {
        r *= max / n;
    }
    if n < 1e-4 {
        r = V::zeros();
    }
    r
}

/// The script's orientation step from `q`: toward [`tcp_down`], or none when the error is
/// implausibly large (an unexpected pose: the script does not swing the wrist around).
pub(crate) fn rot_servo(q: &UnitQuaternion<f64>, cfg: &ScriptConfig) -> V {
    if corrects_rotation(q, cfg) {
        rot_toward_down(q, cfg.rot_step)
    } else {
        V::zeros()
    }
}

fn corrects_rotation(q: &UnitQuaternion<f64>, cfg: &ScriptConfig) -> bool {
    rot_error(&tcp_down(), q).norm() <= cfg.rot_correct_max
}

impl Rollout {
    /// A rollout of `script` from the TCP pose `start` moving at `v0` (m/step) with the gripper
    /// command `grip0` in force.
    pub fn new(script: Script, cfg: &ScriptConfig, arrival: Arrival, start: &Pose, v0: V, grip0: f64) -> Self {
        // The check is made once, at the start: a rollout that corrects keeps correcting.
        let correct_rot = corrects_rotation(&start.rot, cfg);
        Self { script, cfg: *cfg, arrival, p: start.pos, v: v0, q: start.rot, correct_rot, j: 0, held: 0, grip: grip0.clamp(-1.0, 1.0) }
    }

    /// Starts at segment `first` instead of the first one (segments before it count as done).
    pub fn starting_at(mut self, first: usize) -> Self {
        self.j = first.min(self.script.n);
        self
    }

    /// Segments left, the active one included.
    pub fn remaining(&self) -> usize {
        self.script.n - self.j.min(self.script.n)
    }

    /// The next step.
    pub fn next_step(&mut self) -> ScriptStep {
        let a = self.cfg.accel.max(1e-6);
        let mut step = V::zeros();
        let mut hold = None;
        // Find the active segment (finished ones take no step); the bound only guards against
        // a script bug.
        for _ in 0..=SEGS {
            if self.j >= self.script.n {
                self.v = V::zeros();
                break;
            }
            match self.script.segs[self.j] {
                Seg::Hold { steps, grip } => {
                    let done_already = self.held == 0 && self.arrival.grip_age.is_some_and(|(g, age)| g == grip && age >= steps);
                    if !done_already && self.held < steps {
                        self.held += 1;
                        self.grip = grip;
                        self.v = V::zeros();
                        hold = Some((self.held, steps));
                        break;
                    }
                    self.held = 0;
                    self.j += 1;
                }
                Seg::Move { to, speed, grip } => {
                    let e = to - self.p;
                    let dist = e.norm();
                    if dist < self.arrival.tol && self.v.norm() <= a {
                        self.j += 1;
                        continue;
                    }
                    self.grip = grip;
                    // Fastest speed from which braking at `b` < `a` per step stops at `to`;
                    // the margin lets the last step land exactly (no overshoot and step back)
                    // within the acceleration limit.
                    let b = 0.75 * a;
                    let s_stop = -0.5 * b + (0.25 * b * b + 2.0 * b * dist).sqrt();
                    let s_des = speed.min(s_stop);
                    let v_des = if dist > 1e-12 { e * (s_des / dist) } else { V::zeros() };
                    let mut dv = v_des - self.v;
                    let n = dv.norm();
                    if n > a {
                        dv *= a / n;
                    }
                    let mut vn = self.v + dv;
                    if dist <= a && (e - self.v).norm() <= a {
                        vn = e; // land on the waypoint (within the acceleration limit)
                    }
                    step = vn;
                    self.v = vn;
                    break;
                }
            }
        }
        self.p += step;
        let mut r = V::zeros();
        if self.correct_rot {
            r = rot_toward_down(&self.q, self.cfg.rot_step);
            self.q = rot_exp(&r) * self.q;
            self.q.renormalize();
        }
        ScriptStep { dpos: step, drot: r, grip: self.grip, hold }
    }
}
