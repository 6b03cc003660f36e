//! A self-contained scripted expert that speaks the chunk protocol (for running without a
//! model). It reads an [`Observation`] (EE pose, object, goal, gripper command and opening,
//! task id), decides which phase of the task's script it is in, writes the rest of the script
//! as a list of segments (straight moves to waypoints, gripper holds), and rolls that list out
//! T steps **open-loop** on a predicted EE pose.
//!
//! Motion: each move is an acceleration-limited pursuit of its waypoint (speed ≤ the segment's
//! speed, |Δv| ≤ [`ExpertConfig::accel`] per step, braking so that the EE arrives at rest), so
//! a chunk is a sequence of smooth straight strokes with no corners for the executor's
//! time-parameterization to cut and no speed steps for the arm to lag behind. The first
//! step continues the velocity of the previous chunk at the splice point. The orientation
//! is servoed to "TCP pointing down, fingers along world y" (the home orientation the sim
//! experts keep) at ≤ [`ExpertConfig::rot_step`] per step; rotations are about the TCP, so
//! they do not move it. The chunk's commanded Δpos is the step, the planned realized Δp equals
//! it (the arm tracks with velocity feed-forward; contact phases are planned so that nothing
//! blocks the EE), the gripper column is the command (−1 open, +1 closed). Anchors are the Δp
//! of the steps [`AnchorSelector`] picks (RDP + minimax DP, DESIGN.md §3).
//!
//! Geometry: that of the bundled MuJoCo scene and `sim_bridge`'s own experts
//! (`sim_bridge/src/{task,expert}.rs`, mirrored as constants here so that the policy process
//! does not link MuJoCo): table top z = 0, cube half edge 2.5 cm resting at z = 2.5 cm, the
//! bin a mocap body at the goal with 7.2 cm inner half width and 5 cm walls; the TCP sits
//! between the finger pads, whose tips reach 9 mm below it.
//!
//! Tasks (ids as in `Observation::task_id`):
//! * 0 reach: go to the goal.
//! * 1 push (gripper closed, a compact pusher): rise if low, go above a stand-off point behind
//!   the cube (seen from the goal), descend to cube-centre height, push along the cube→goal
//!   direction until the pusher, 3.7 cm behind the cube centre, has brought it onto the goal.
//! * 2 pick_place: rise if low, go 10 cm above the cube, descend to its centre, close, lift to
//!   16 cm, carry above the bin, lower to 8.5 cm, open (the cube drops into the bin), retreat
//!   to 20 cm.
//!
//! Closed loop across chunks: every chunk re-derives the phase from the latest observation
//! (held or not from the gripper command, the finger opening and the cube's offset; pushing
//! or not from where the pusher is relative to the cube), so slips and misses are corrected at
//! the chunk rate.
//!
//! Why not `sim_bridge::Expert`: see `model/README.md` (it acts on sim_bridge's `PlantState`
//! per step, closed loop, and pulls MuJoCo and parquet into the policy process).

use corridor::geom::V3;
use corridor::msg::{layout, ActionChunk, Observation};
use corridor::{AnchorSelector, SelectionMode, T_MAX};

use crate::policy::{ChunkShape, InferError, Policy};

/// Half edge of the bundled cube (m); `sim_bridge::task::CUBE_HALF`.
pub const CUBE_HALF: f64 = 0.025;
/// Inner half width of the bundled bin (m); `sim_bridge::task::BIN_INNER_HALF`.
pub const BIN_INNER_HALF: f64 = 0.072;

/// Script parameters (metres per chunk step unless noted).
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertConfig {
    /// Chunk length T.
    pub t: usize,
    /// Anchors K.
    pub k: usize,
    /// Chunk step period (ns).
    pub step_period_ns: u64,
    /// Transit speed (0.012 m/step = 0.24 m/s at 20 Hz).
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
    /// TCP height when pushing or grasping (cube-centre height).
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
    /// RDP tolerance of the anchor selection.
    pub rdp_epsilon: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            t: 50,
            k: 3,
            step_period_ns: 50_000_000,
            max_step: 0.012,
            fine_step: 0.006,
            push_step: 0.004,
            accel: 0.002,
            rot_step: 0.04,
            rot_correct_max: 0.6,
            low_z: CUBE_HALF,
            hover: 0.08,
            push_contact: CUBE_HALF + 0.012,
            push_standoff: 0.012,
            pick_hover: 0.10,
            carry_z: 0.16,
            place_z: 0.085,
            retreat_z: 0.20,
            close_steps: 8,
            open_steps: 6,
            rdp_epsilon: 0.002,
        }
    }
}

/// Where the script starts for an observation (for logs and tests).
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
    Move { to: V3, speed: f64, grip: f64 },
    /// Stay for `steps` steps, gripper command `grip`.
    Hold { steps: usize, grip: f64 },
}

const SEGS: usize = 12;

#[derive(Clone, Copy, Debug)]
struct Script {
    segs: [Seg; SEGS],
    n: usize,
}

impl Script {
    fn new() -> Self {
        Self { segs: [Seg::Hold { steps: 0, grip: -1.0 }; SEGS], n: 0 }
    }
    fn push(&mut self, s: Seg) {
        if self.n < SEGS {
            self.segs[self.n] = s;
            self.n += 1;
        }
    }
    fn go(&mut self, to: V3, speed: f64, grip: f64) {
        self.push(Seg::Move { to, speed, grip });
    }
    fn hold(&mut self, steps: usize, grip: f64) {
        self.push(Seg::Hold { steps, grip });
    }
}

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn norm(a: V3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
fn dist_xy(a: V3, b: V3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}
fn at_z(p: V3, z: f64) -> V3 {
    [p[0], p[1], z]
}

/// Quaternion (w, x, y, z) product.
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}
fn qconj(a: [f64; 4]) -> [f64; 4] {
    [a[0], -a[1], -a[2], -a[3]]
}
fn qnormalize(a: [f64; 4]) -> [f64; 4] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3]).sqrt();
    if n > 1e-12 {
        [a[0] / n, a[1] / n, a[2] / n, a[3] / n]
    } else {
        [1.0, 0.0, 0.0, 0.0]
    }
}
/// Rotation vector of a unit quaternion (shortest way).
fn qlog(q: [f64; 4]) -> V3 {
    let q = if q[0] < 0.0 { [-q[0], -q[1], -q[2], -q[3]] } else { q };
    let s = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if s < 1e-12 {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(q[0]);
    scale([q[1], q[2], q[3]], angle / s)
}
fn qexp(v: V3) -> [f64; 4] {
    let a = norm(v);
    if a < 1e-12 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let (s, c) = (0.5 * a).sin_cos();
    [c, v[0] / a * s, v[1] / a * s, v[2] / a * s]
}

/// The TCP pointing down, fingers along world y (rotation by π about x): the orientation
/// `sim_bridge`'s experts hold.
const DOWN: [f64; 4] = [0.0, 1.0, 0.0, 0.0];

/// What the expert remembers of its last chunk (for velocity continuity at the splice).
#[derive(Clone, Copy, Debug)]
struct LastChunk {
    obs_seq: u64,
    t: usize,
    /// EE position of the observation it was planned from.
    ee: V3,
}

/// The scripted expert policy.
#[derive(Debug)]
pub struct ScriptedExpert {
    cfg: ExpertConfig,
    selector: Box<AnchorSelector>,
    dp: [V3; T_MAX],
    /// Δpos of the last chunk sent (as sent, f32 → f64).
    last_dp: [V3; T_MAX],
    last: Option<LastChunk>,
    phase: Option<Phase>,
}

impl ScriptedExpert {
    /// A new expert; `t` and `k` are clamped to the message capacities.
    pub fn new(mut cfg: ExpertConfig) -> Self {
        cfg.t = cfg.t.clamp(1, T_MAX);
        cfg.k = cfg.k.clamp(1, corridor::K_MAX.min(cfg.t));
        Self { cfg, selector: Box::new(AnchorSelector::new()), dp: [[0.0; 3]; T_MAX], last_dp: [[0.0; 3]; T_MAX], last: None, phase: None }
    }

    /// The configuration in force.
    pub fn config(&self) -> &ExpertConfig {
        &self.cfg
    }

    /// The phase the last chunk started in.
    pub fn last_phase(&self) -> Option<Phase> {
        self.phase
    }

    /// Velocity (m/step) the arm is commanded to move at when a chunk for `obs` is spliced in:
    /// the last executed step of the previous chunk, or zero at rest / without one.
    fn splice_velocity(&self, obs: &Observation) -> V3 {
        let Some(last) = self.last else { return [0.0; 3] };
        let n = obs.n_joints.min(corridor::JOINTS_MAX as u32) as usize;
        let resting = obs.qd[..n].iter().all(|v| v.abs() < 1e-3);
        if resting || obs.seq <= last.obs_seq {
            return [0.0; 3];
        }
        let used = obs.seq - last.obs_seq;
        if used > last.t as u64 {
            return [0.0; 3];
        }
        self.last_dp[used as usize - 1]
    }

    /// Realized minus planned EE displacement over the part of the last chunk executed before
    /// `obs` (None without a previous chunk in this episode): how honest the plan was.
    pub fn plan_error(&self, obs: &Observation) -> Option<V3> {
        let last = self.last?;
        let used = usize::try_from(obs.seq.checked_sub(last.obs_seq)?).ok()?.min(last.t);
        let planned = self.last_dp[..used].iter().fold(last.ee, |acc, d| add(acc, *d));
        Some(sub(obs.ee_pos, planned))
    }

    fn script_push(&self, obs: &Observation, sc: &mut Script) -> Phase {
        let c = &self.cfg;
        let (ee, cube, goal) = (obs.ee_pos, obs.object, obs.goal);
        let grip = 1.0; // closed: a compact pusher the cube cannot slip between
        let mut to_goal = sub(goal, cube);
        to_goal[2] = 0.0;
        let dist = norm(to_goal);
        if dist < 0.004 {
            sc.hold(0, grip);
            return Phase::PushDone;
        }
        let d = scale(to_goal, 1.0 / dist);
        let behind = at_z(sub(cube, scale(d, c.push_contact + c.push_standoff)), c.low_z);
        let hover = at_z(behind, c.low_z + c.hover);
        let end = at_z(sub(goal, scale(d, c.push_contact)), c.low_z);
        let mut rel = sub(ee, cube);
        rel[2] = 0.0;
        let along = rel[0] * d[0] + rel[1] * d[1];
        let lateral = norm(sub(rel, scale(d, along)));
        let low = ee[2] < c.low_z + 0.02;
        let phase = if low && lateral < 0.012 && along < -CUBE_HALF - 0.004 && along > -(c.push_contact + c.push_standoff + 0.02) {
            Phase::Push
        } else if dist_xy(ee, behind) < 0.015 && ee[2] < hover[2] + 0.03 {
            Phase::PushDescend
        } else {
            Phase::PushApproach
        };
        if phase == Phase::PushApproach {
            if ee[2] < c.low_z + c.hover - 0.02 {
                // Low (a push that lost the cube): straight up first, clear of the cube.
                sc.go(at_z(ee, c.low_z + c.hover), c.fine_step, grip);
            }
            sc.go(hover, c.max_step, grip);
        }
        if phase != Phase::Push {
            sc.go(behind, c.fine_step, grip);
        }
        sc.go(end, c.push_step, grip);
        phase
    }

    fn script_pick_place(&self, obs: &Observation, sc: &mut Script) -> Phase {
        let c = &self.cfg;
        let (ee, cube, bin) = (obs.ee_pos, obs.object, obs.goal);
        let closed = obs.gripper > 0.0;
        let width = obs.gripper_width;
        let near = norm(sub(cube, ee)) < 0.03;
        let in_bin = (cube[0] - bin[0]).abs() < BIN_INNER_HALF - 0.005 && (cube[1] - bin[1]).abs() < BIN_INNER_HALF - 0.005 && cube[2] < 0.06;
        let above_bin = at_z(bin, c.carry_z);
        let place = at_z(bin, c.place_z);
        let retreat = at_z(bin, c.retreat_z);
        let carry = |sc: &mut Script, from: V3| {
            sc.go(at_z(from, c.carry_z), c.fine_step, 1.0);
            sc.go(above_bin, c.max_step, 1.0);
            sc.go(place, c.fine_step, 1.0);
            sc.hold(c.open_steps, -1.0);
            sc.go(retreat, c.max_step, -1.0);
        };
        if closed && near && width > 0.02 {
            // Holding the cube, or closing on it.
            let phase = if width > 2.0 * CUBE_HALF + 0.004 {
                sc.hold(c.close_steps, 1.0);
                Phase::Grasp
            } else {
                Phase::Carry
            };
            if dist_xy(ee, bin) < 0.01 && ee[2] < c.carry_z + 0.01 {
                // Already over the bin (lowering): no need to go back up.
                sc.go(place, c.fine_step, 1.0);
                sc.hold(c.open_steps, -1.0);
                sc.go(retreat, c.max_step, -1.0);
            } else {
                carry(sc, ee);
            }
            return phase;
        }
        if in_bin {
            if closed {
                sc.hold(c.open_steps, -1.0);
            }
            sc.go(at_z(ee, ee[2].max(c.retreat_z)), c.max_step, -1.0);
            return Phase::Release;
        }
        let mut phase = Phase::PickApproach;
        if closed {
            // Closed on nothing (a miss or a drop): open before approaching again.
            sc.hold(c.open_steps, -1.0);
            phase = Phase::Regrasp;
        }
        let over = at_z(cube, cube[2] + c.pick_hover);
        if !closed && dist_xy(ee, cube) < 0.008 && ee[2] < over[2] + 0.02 {
            phase = Phase::PickDescend;
        } else {
            if ee[2] < cube[2] + c.pick_hover - 0.03 {
                sc.go(at_z(ee, over[2]), c.fine_step, -1.0);
            }
            sc.go(over, c.max_step, -1.0);
        }
        sc.go(cube, c.fine_step, -1.0);
        sc.hold(c.close_steps, 1.0);
        carry(sc, cube);
        phase
    }
}

impl Policy for ScriptedExpert {
    fn shape(&self) -> ChunkShape {
        ChunkShape { t: self.cfg.t, d: layout::D_MIN, k: self.cfg.k, step_period_ns: self.cfg.step_period_ns }
    }

    fn name(&self) -> String {
        "scripted-expert".into()
    }

    fn reset(&mut self) {
        self.last = None;
        self.phase = None;
    }

    fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<(), InferError> {
        obs.validate().map_err(|e| InferError::Observation(e.to_string()))?;
        let c = self.cfg.clone();
        let mut sc = Script::new();
        let phase = match obs.task_id {
            0 => {
                sc.go(obs.goal, c.max_step, -1.0);
                Phase::Reach
            }
            1 => self.script_push(obs, &mut sc),
            2 => self.script_pick_place(obs, &mut sc),
            other => return Err(InferError::Observation(format!("task_id {other} unknown to the scripted expert (0 reach, 1 push, 2 pick_place)"))),
        };
        let v0 = self.splice_velocity(obs);
        let err = self.plan_error(obs);
        tracing::debug!(
            plan_error_mm = err.map(|e| norm(e) * 1e3),
            obs_seq = obs.seq,
            ?phase,
            ee = ?obs.ee_pos,
            object = ?obs.object,
            goal = ?obs.goal,
            gripper = obs.gripper,
            width = obs.gripper_width,
            v0 = ?v0,
            "expert chunk"
        );

        // Orientation: toward DOWN unless the error is implausibly large.
        let mut q = qnormalize(obs.ee_quat);
        let correct_rot = norm(qlog(qmul(DOWN, qconj(q)))) <= c.rot_correct_max;

        let t = c.t;
        let a = c.accel.max(1e-6);
        let mut p = obs.ee_pos;
        let mut v = v0;
        let mut j = 0usize; // segment
        let mut held = 0usize; // steps spent in the current hold
        let mut grip = obs.gripper.clamp(-1.0, 1.0);
        for i in 0..t {
            let mut step = [0.0; 3];
            // Find the active segment (finished ones take no step); the bound only guards
            // against a script bug.
            for _ in 0..=SEGS {
                if j >= sc.n {
                    v = [0.0; 3];
                    break;
                }
                match sc.segs[j] {
                    Seg::Hold { steps, grip: g } => {
                        if held < steps {
                            held += 1;
                            grip = g;
                            v = [0.0; 3];
                            break;
                        }
                        held = 0;
                        j += 1;
                    }
                    Seg::Move { to, speed, grip: g } => {
                        let e = sub(to, p);
                        let dist = norm(e);
                        if dist < 1e-6 && norm(v) <= a {
                            j += 1;
                            continue;
                        }
                        grip = g;
                        // Fastest speed from which braking at `b` < `a` per step stops at
                        // `to`; the margin lets the last step land exactly (no overshoot and
                        // step back) within the acceleration limit.
                        let b = 0.75 * a;
                        let s_stop = -0.5 * b + (0.25 * b * b + 2.0 * b * dist).sqrt();
                        let s_des = speed.min(s_stop);
                        let v_des = if dist > 1e-12 { scale(e, s_des / dist) } else { [0.0; 3] };
                        let mut dv = sub(v_des, v);
                        let n = norm(dv);
                        if n > a {
                            dv = scale(dv, a / n);
                        }
                        let mut vn = add(v, dv);
                        if dist <= a && norm(sub(e, v)) <= a {
                            vn = e; // land on the waypoint (within the acceleration limit)
                        }
                        step = vn;
                        v = vn;
                        break;
                    }
                }
            }
            p = add(p, step);
            let mut r = [0.0; 3];
            if correct_rot {
                r = qlog(qmul(DOWN, qconj(q)));
                let n = norm(r);
                if n > c.rot_step {
                    r = scale(r, c.rot_step / n);
                }
                if n < 1e-4 {
                    r = [0.0; 3];
                }
                q = qnormalize(qmul(qexp(r), q));
            }
            let row = &mut out.actions[i];
            for k in 0..3 {
                row[layout::DPOS.start + k] = step[k] as f32;
                row[layout::DROT.start + k] = r[k] as f32;
                row[layout::DP.start + k] = step[k] as f32;
            }
            row[layout::GRIPPER] = grip as f32;
            // What the executor's monitor will see: the f32 values actually sent.
            self.dp[i] = [row[layout::DP.start] as f64, row[layout::DP.start + 1] as f64, row[layout::DP.start + 2] as f64];
        }
        let k = c.k;
        let sel = self.selector.select(&self.dp[..t], k, SelectionMode::Rdp { epsilon: c.rdp_epsilon })?;
        for (jj, &idx) in sel.indices().iter().enumerate() {
            let d = self.dp[idx as usize];
            out.anchors[jj] = [d[0] as f32, d[1] as f32, d[2] as f32];
        }
        out.t = t as u32;
        out.d = layout::D_MIN as u32;
        out.k = k as u32;
        out.step_period_ns = c.step_period_ns;
        self.last_dp[..t].copy_from_slice(&self.dp[..t]);
        self.last = Some(LastChunk { obs_seq: obs.seq, t, ee: obs.ee_pos });
        self.phase = Some(phase);
        Ok(())
    }
}
