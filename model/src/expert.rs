//! A self-contained scripted expert that speaks the chunk protocol (for running without a
//! model). It reads an [`Observation`] (EE position, object, goal, gripper, task id), picks
//! the phase of a waypoint script for the task, and rolls it forward T steps **open-loop** on a
//! predicted EE (and object) state: each step moves the predicted EE toward the current
//! waypoint by at most the phase's speed. The chunk's commanded Δpos is that step, the planned
//! realized Δp equals it (perfect tracking assumed), Δrot is 0 (the script keeps the
//! orientation), the gripper column is the command (−1 open, +1 closed, LIBERO). Anchors are the Δp of
//! the steps [`AnchorSelector`] picks (RDP + minimax DP, DESIGN.md §3).
//!
//! Tasks (ids as in `Observation::task_id`):
//! * 0 reach: go to the goal.
//! * 1 push: rise, go above a contact point behind the object (seen from the goal), descend,
//!   push along the object→goal direction until the predicted object reaches the goal.
//! * 2 pick_place: rise, go above the object, descend, close, lift, carry above the goal,
//!   lower, open, retreat upwards.
//!
//! Closed loop across chunks: every chunk re-derives the phase from the latest observation,
//! so tracking errors are corrected at the chunk rate.
//!
//! Why not `sim_bridge::Expert`: see `model/README.md` (it acts on sim_bridge's `PlantState`,
//! uses the [-1, 1] gripper convention, and pulls MuJoCo and parquet into the policy process).

use corridor::geom::V3;
use corridor::msg::{layout, ActionChunk, Observation};
use corridor::{AnchorSelector, SelectionMode, T_MAX};

use crate::policy::{ChunkShape, InferError, Policy};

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
    /// Speed near the object: descents, pushes, placing.
    pub fine_step: f64,
    /// Waypoint tolerance.
    pub tol: f64,
    /// Height of the transit waypoints above the object/goal.
    pub hover: f64,
    /// Pusher centre to object centre at contact.
    pub push_offset: f64,
    /// Steps to hold while the gripper closes or opens.
    pub grip_steps: usize,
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
            tol: 1e-3,
            hover: 0.08,
            push_offset: 0.04,
            grip_steps: 6,
            rdp_epsilon: 0.002,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    Reach,
    PushRise,
    PushOver,
    PushDescend,
    Push,
    PickRise,
    PickOver,
    PickDescend,
    Grasp(usize),
    Lift,
    Carry,
    Lower,
    Release(usize),
    Retreat,
    Done,
}

/// Predicted state during the open-loop rollout.
#[derive(Clone, Copy, Debug)]
struct Sim {
    p: V3,
    obj: V3,
    goal: V3,
    /// Commanded gripper (−1 open, +1 closed).
    grip: f64,
    /// Object minus EE while carried.
    carry: Option<V3>,
    /// Unit push direction (horizontal).
    u: V3,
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

/// The scripted expert policy.
#[derive(Debug)]
pub struct ScriptedExpert {
    cfg: ExpertConfig,
    selector: Box<AnchorSelector>,
    dp: [V3; T_MAX],
}

impl ScriptedExpert {
    /// A new expert; `t` and `k` are clamped to the message capacities.
    pub fn new(mut cfg: ExpertConfig) -> Self {
        cfg.t = cfg.t.clamp(1, T_MAX);
        cfg.k = cfg.k.clamp(1, corridor::K_MAX.min(cfg.t));
        Self { cfg, selector: Box::new(AnchorSelector::new()), dp: [[0.0; 3]; T_MAX] }
    }

    /// The configuration in force.
    pub fn config(&self) -> &ExpertConfig {
        &self.cfg
    }

    fn contact(&self, s: &Sim) -> V3 {
        sub(s.obj, scale(s.u, self.cfg.push_offset))
    }

    fn initial_phase(&self, task: u32, obs: &Observation, s: &Sim) -> Result<Phase, InferError> {
        let c = &self.cfg;
        Ok(match task {
            0 => Phase::Reach,
            1 => {
                if dist_xy(s.obj, s.goal) < c.tol * 5.0 {
                    Phase::Done
                } else {
                    let contact = self.contact(s);
                    let hover_z = s.obj[2] + c.hover;
                    if dist_xy(s.p, contact) < 0.015 && (s.p[2] - contact[2]).abs() < 0.015 {
                        Phase::Push
                    } else if dist_xy(s.p, contact) < 0.015 {
                        Phase::PushDescend
                    } else if s.p[2] >= hover_z - 0.01 {
                        Phase::PushOver
                    } else {
                        Phase::PushRise
                    }
                }
            }
            2 => {
                let holding = obs.gripper > 0.0 && norm(sub(s.obj, s.p)) < 0.04;
                let placed = norm(sub(s.obj, s.goal)) < 0.02;
                if holding {
                    if dist_xy(s.p, s.goal) < 0.01 {
                        Phase::Lower
                    } else {
                        Phase::Lift
                    }
                } else if placed {
                    if obs.gripper > 0.0 {
                        Phase::Release(0)
                    } else {
                        Phase::Retreat
                    }
                } else if obs.gripper > 0.0 {
                    // Closed on nothing: open before approaching.
                    Phase::Release(0)
                } else if dist_xy(s.p, s.obj) < 0.01 {
                    Phase::PickDescend
                } else if s.p[2] >= s.obj[2] + c.hover - 0.01 {
                    Phase::PickOver
                } else {
                    Phase::PickRise
                }
            }
            other => return Err(InferError::Observation(format!("task_id {other} unknown to the scripted expert (0 reach, 1 push, 2 pick_place)"))),
        })
    }

    /// Waypoint, gripper command and speed of `phase`, advancing through finished phases.
    fn plan(&self, phase: &mut Phase, s: &mut Sim) -> (V3, f64) {
        let c = &self.cfg;
        // A phase switch can finish several phases in one step (e.g. already above the
        // object); the chain is finite, the bound only guards against a script bug.
        for _ in 0..16 {
            // EE height that carries the object `hover` above the goal. It depends on the goal and
            // the grasp offset only, never on the (moving) predicted object, so the target is fixed.
            let carry_z = s.goal[2] + c.hover - s.carry.map_or(0.0, |off| off[2]);
            let reached = |target: V3| norm(sub(target, s.p)) <= c.tol;
            let (target, speed, next) = match *phase {
                Phase::Reach => (s.goal, c.max_step, Phase::Done),
                Phase::PushRise => ([s.p[0], s.p[1], s.obj[2] + c.hover], c.max_step, Phase::PushOver),
                Phase::PushOver => {
                    let k = self.contact(s);
                    ([k[0], k[1], s.obj[2] + c.hover], c.max_step, Phase::PushDescend)
                }
                Phase::PushDescend => (self.contact(s), c.fine_step, Phase::Push),
                Phase::Push => (sub(s.goal, scale(s.u, c.push_offset)), c.fine_step, Phase::Done),
                Phase::PickRise => ([s.p[0], s.p[1], s.obj[2] + c.hover], c.max_step, Phase::PickOver),
                Phase::PickOver => ([s.obj[0], s.obj[1], s.obj[2] + c.hover], c.max_step, Phase::PickDescend),
                Phase::PickDescend => (s.obj, c.fine_step, Phase::Grasp(0)),
                Phase::Grasp(n) => {
                    if n < c.grip_steps {
                        *phase = Phase::Grasp(n + 1);
                        return (s.p, 1.0);
                    }
                    s.carry = Some(sub(s.obj, s.p));
                    *phase = Phase::Lift;
                    continue;
                }
                Phase::Lift => ([s.p[0], s.p[1], carry_z], c.max_step, Phase::Carry),
                Phase::Carry => {
                    let off = s.carry.unwrap_or([0.0; 3]);
                    ([s.goal[0] - off[0], s.goal[1] - off[1], carry_z], c.max_step, Phase::Lower)
                }
                Phase::Lower => {
                    let off = s.carry.unwrap_or([0.0; 3]);
                    (sub(s.goal, off), c.fine_step, Phase::Release(0))
                }
                Phase::Release(n) => {
                    if n < c.grip_steps {
                        *phase = Phase::Release(n + 1);
                        return (s.p, -1.0);
                    }
                    s.carry = None;
                    *phase = Phase::Retreat;
                    continue;
                }
                Phase::Retreat => ([s.p[0], s.p[1], s.goal[2] + c.hover], c.max_step, Phase::Done),
                Phase::Done => return (s.p, s.grip),
            };
            if reached(target) {
                *phase = next;
                continue;
            }
            let d = sub(target, s.p);
            let n = norm(d);
            let step = if n > speed { scale(d, speed / n) } else { d };
            let grip = match *phase {
                Phase::Lift | Phase::Carry | Phase::Lower => 1.0,
                Phase::Reach | Phase::PushRise | Phase::PushOver | Phase::PushDescend | Phase::Push => -1.0,
                Phase::PickRise | Phase::PickOver | Phase::PickDescend | Phase::Retreat => -1.0,
                _ => s.grip,
            };
            return (add(s.p, step), grip);
        }
        (s.p, s.grip)
    }
}

impl Policy for ScriptedExpert {
    fn shape(&self) -> ChunkShape {
        ChunkShape { t: self.cfg.t, d: layout::D_MIN, k: self.cfg.k, step_period_ns: self.cfg.step_period_ns }
    }

    fn name(&self) -> String {
        "scripted-expert".into()
    }

    fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<(), InferError> {
        obs.validate().map_err(|e| InferError::Observation(e.to_string()))?;
        let mut dir = sub(obs.goal, obs.object);
        dir[2] = 0.0;
        let dn = norm(dir);
        let u = if dn > 1e-9 { scale(dir, 1.0 / dn) } else { [1.0, 0.0, 0.0] };
        let mut s = Sim { p: obs.ee_pos, obj: obs.object, goal: obs.goal, grip: obs.gripper.clamp(-1.0, 1.0), carry: None, u };
        if obs.task_id == 2 && obs.gripper > 0.0 && norm(sub(s.obj, s.p)) < 0.04 {
            s.carry = Some(sub(s.obj, s.p));
        }
        let mut phase = self.initial_phase(obs.task_id, obs, &s)?;
        let t = self.cfg.t;
        for i in 0..t {
            let (next_p, grip) = self.plan(&mut phase, &mut s);
            let step = sub(next_p, s.p);
            s.p = next_p;
            s.grip = grip;
            if let Some(off) = s.carry {
                s.obj = add(s.p, off);
            } else if phase == Phase::Push {
                // In contact: the object sits push_offset ahead of the pusher.
                let ahead = add(s.p, scale(s.u, self.cfg.push_offset));
                s.obj = [ahead[0], ahead[1], s.obj[2]];
            }
            let row = &mut out.actions[i];
            for c in 0..3 {
                row[layout::DPOS.start + c] = step[c] as f32;
                row[layout::DROT.start + c] = 0.0;
                row[layout::DP.start + c] = step[c] as f32;
            }
            row[layout::GRIPPER] = grip as f32;
            // What the executor's monitor will see: the f32 values actually sent.
            self.dp[i] = [row[layout::DP.start] as f64, row[layout::DP.start + 1] as f64, row[layout::DP.start + 2] as f64];
        }
        let k = self.cfg.k;
        let sel = self.selector.select(&self.dp[..t], k, SelectionMode::Rdp { epsilon: self.cfg.rdp_epsilon })?;
        for (j, &idx) in sel.indices().iter().enumerate() {
            let d = self.dp[idx as usize];
            out.anchors[j] = [d[0] as f32, d[1] as f32, d[2] as f32];
        }
        out.t = t as u32;
        out.d = layout::D_MIN as u32;
        out.k = k as u32;
        out.step_period_ns = self.cfg.step_period_ns;
        Ok(())
    }
}
