//! Joint-space time-parameterization with `rsruckig` (const-generic DoF, no heap on the update
//! path). Every command the loop sends to the plant comes out of here, so position, velocity,
//! acceleration and jerk are continuous and within the arm's limits by construction, at chunk
//! switches and during fallback alike.

use std::sync::atomic::{AtomicBool, AtomicPtr, Ordering};
use std::sync::Arc;

use rsruckig::prelude::*;
use corridor_arm::{ArmLimits, BrakingEnvelope, ARM_DOF};

use crate::brake::JointBounds;

/// Ruckig error handler that propagates nothing: failures come back as [`RuckigResult`]
/// codes (mapped to [`MotionError`]) instead of `Err(String)`. Note that rsruckig formats its
/// message before calling the handler, so an error path does allocate; the loop only hands it
/// validated, in-limit targets, and the no-allocation test covers every path it takes.
#[derive(Debug, Default, Clone, Copy)]
pub struct CodesOnly;

impl RuckigErrorHandler for CodesOnly {
    fn handle_validation_error(_message: &str) -> Result<(), RuckigError> {
        Ok(())
    }
    fn handle_calculator_error(_message: &str) -> Result<(), RuckigError> {
        Ok(())
    }
}

/// Why a motion update failed (each Ruckig error code mapped, none transmuted).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MotionError {
    /// Invalid input (limits, states).
    #[error("ruckig: invalid input")]
    InvalidInput,
    /// Duration exceeds numerical limits.
    #[error("ruckig: trajectory duration out of range")]
    Duration,
    /// No profile within the position limits.
    #[error("ruckig: position limits cannot be respected")]
    PositionLimits,
    /// Zero limits conflict.
    #[error("ruckig: zero limits")]
    ZeroLimits,
    /// Step 1 / step 2 calculation failed.
    #[error("ruckig: calculation failed")]
    Calculation,
    /// Unclassified.
    #[error("ruckig: unclassified error")]
    Other,
    /// The step would leave a joint no room to brake within its limits (position, or the
    /// velocity envelope): refused, the command stays where it was (see [`crate::brake`]).
    #[error("joint {joint}: the step leaves no room to brake within its limits")]
    NoRoom {
        /// The joint (0-based).
        joint: u8,
    },
}

fn map(r: RuckigResult) -> Result<bool, MotionError> {
    match r {
        RuckigResult::Working => Ok(false),
        RuckigResult::Finished => Ok(true),
        RuckigResult::ErrorInvalidInput => Err(MotionError::InvalidInput),
        RuckigResult::ErrorTrajectoryDuration => Err(MotionError::Duration),
        RuckigResult::ErrorPositionalLimits => Err(MotionError::PositionLimits),
        RuckigResult::ErrorZeroLimits => Err(MotionError::ZeroLimits),
        RuckigResult::ErrorExecutionTimeCalculation | RuckigResult::ErrorSynchronizationCalculation => Err(MotionError::Calculation),
        _ => Err(MotionError::Other),
    }
}

/// The commanded joint state after an update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointState {
    /// Position (rad).
    pub q: [f64; ARM_DOF],
    /// Velocity (rad/s).
    pub qd: [f64; ARM_DOF],
    /// Acceleration (rad/s²).
    pub qdd: [f64; ARM_DOF],
    /// Jerk (rad/s³).
    pub qddd: [f64; ARM_DOF],
}

/// The joint-space motion generator: tracks one target at a time (a waypoint with a target
/// velocity and an arrival time), or brakes to rest.
pub struct Motion {
    otg: Ruckig<ARM_DOF, CodesOnly>,
    dt: f64,
    input: InputParameter<ARM_DOF>,
    /// The input the active trajectory was calculated for (advanced with it every update):
    /// a new calculation is due when `input` differs, as in `Ruckig::update`.
    computed_for: InputParameter<ARM_DOF>,
    computed: bool,
    prefetch: Option<Prefetch>,
    min_position: DataArrayOrVec<f64, ARM_DOF>,
    max_position: DataArrayOrVec<f64, ARM_DOF>,
    output: OutputParameter<ARM_DOF>,
    state: JointState,
    finished: bool,
    /// Braking (velocity interface): the guard has nothing left to refuse.
    braking: bool,
    /// What each joint's brake must respect (the limits at `limit_scale`, see [`crate::brake`]).
    bounds: [JointBounds; ARM_DOF],
    /// The arm's velocity envelope at `limit_scale`, for the tracking targets.
    envelope: Option<Envelope>,
    /// Fraction of the arm's velocity/acceleration/jerk limits used (safety margin).
    pub limit_scale: f64,
}

impl core::fmt::Debug for Motion {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Motion").field("state", &self.state).field("finished", &self.finished).finish()
    }
}

impl Motion {
    /// A generator with period `dt` (s) and the arm's limits scaled by `limit_scale` (0, 1].
    pub fn new(dt: f64, limits: &ArmLimits, limit_scale: f64, q0: &[f64; ARM_DOF]) -> Self {
        let mut input = InputParameter::new(None);
        for i in 0..ARM_DOF {
            input.max_velocity[i] = limits.qd_max[i] * limit_scale;
            input.max_acceleration[i] = limits.qdd_max[i] * limit_scale;
            input.max_jerk[i] = limits.qddd_max[i] * limit_scale;
        }
        let mut minp = input.current_position.clone();
        let mut maxp = input.current_position.clone();
        for i in 0..ARM_DOF {
            minp[i] = limits.q_min[i];
            maxp[i] = limits.q_max[i];
        }
        input.min_position = Some(minp.clone());
        input.max_position = Some(maxp.clone());
        let computed_for = input.clone();
        let bounds = core::array::from_fn(|i| JointBounds {
            q_min: limits.q_min[i],
            q_max: limits.q_max[i],
            amax: limits.qdd_max[i] * limit_scale,
            jmax: limits.qddd_max[i] * limit_scale,
            envelope: limits.envelope.map(|e| (e[i], limit_scale)),
        });
        // The envelope the targets are planned within: the arm's, at the limit scale.
        let envelope = limits.envelope.map(|e| Envelope {
            speed: e.map(|e| BrakingEnvelope { offset: e.offset * limit_scale, deceleration: e.deceleration * limit_scale * limit_scale, ..e }),
            vmax: core::array::from_fn(|i| limits.qd_max[i] * limit_scale),
        });
        let mut m = Self {
            otg: Ruckig::new(None, dt),
            dt,
            input,
            computed_for,
            computed: false,
            prefetch: None,
            min_position: minp,
            max_position: maxp,
            output: OutputParameter::new(None),
            state: JointState::default(),
            finished: true,
            braking: false,
            bounds,
            envelope,
            limit_scale,
        };
        m.reset(q0);
        m
    }

    /// Forget all motion: at rest at `q`.
    pub fn reset(&mut self, q: &[f64; ARM_DOF]) {
        for (i, &qi) in q.iter().enumerate() {
            self.input.current_position[i] = qi;
            self.input.current_velocity[i] = 0.0;
            self.input.current_acceleration[i] = 0.0;
            self.input.target_position[i] = qi;
            self.input.target_velocity[i] = 0.0;
            self.input.target_acceleration[i] = 0.0;
        }
        self.position_mode();
        self.input.minimum_duration = None;
        self.computed = false;
        self.state = JointState { q: *q, ..JointState::default() };
        self.finished = true;
        self.braking = false;
    }

    /// Track `q` with velocity `qd` at arrival, arriving no earlier than `min_duration` s from
    /// now (Ruckig extends it when the limits need more). Target velocities are clipped to the
    /// velocity limits and to what the arm can still brake from before the joint limit it
    /// moves toward.
    pub fn track(&mut self, q: &[f64; ARM_DOF], qd: &[f64; ARM_DOF], min_duration: f64) {
        set_track(&mut self.input, &self.min_position, &self.max_position, self.envelope.as_ref(), q, qd, min_duration);
        self.braking = false;
    }

    fn position_mode(&mut self) {
        position_mode(&mut self.input, &self.min_position, &self.max_position);
    }

    /// Compute, on the prefetch thread, the trajectory the loop will need `ticks_ahead`
    /// updates from now if it then calls [`Motion::track`] with these arguments: its start
    /// state is the active trajectory sampled where those updates will have taken it. When
    /// the time comes, [`Motion::update`] uses it only if the input is bitwise the one
    /// predicted (anything else, a brake, a new chunk, a late tick, is calculated on the
    /// spot, as without prefetching), so the commands are the same either way. Does nothing
    /// without a prefetch thread, while a job is out, or for `ticks_ahead` = 0. No allocation.
    pub fn prefetch(&mut self, ticks_ahead: u32, q: &[f64; ARM_DOF], qd: &[f64; ARM_DOF], min_duration: f64) {
        if ticks_ahead == 0 || !self.computed {
            return;
        }
        let Some(pf) = self.prefetch.as_mut() else { return };
        pf.collect();
        let Some(mut job) = pf.spare.take() else { return };
        job.input.copy_from(&self.input);
        // The same repeated additions as the updates that will get there (bitwise the same time).
        let mut t = self.output.time;
        for _ in 1..ticks_ahead {
            t += self.dt;
        }
        let mut section = Some(self.output.new_section);
        self.output.trajectory.at_time(
            t,
            &mut Some(&mut job.input.current_position),
            &mut Some(&mut job.input.current_velocity),
            &mut Some(&mut job.input.current_acceleration),
            &mut None,
            &mut section,
        );
        set_track(&mut job.input, &self.min_position, &self.max_position, self.envelope.as_ref(), q, qd, min_duration);
        pf.submit(job);
    }

    /// Start the prefetch thread (allocates its job and calculator, once). See
    /// [`Motion::prefetch`].
    pub fn start_prefetch(&mut self) -> std::io::Result<()> {
        if self.prefetch.is_none() {
            self.prefetch = Some(Prefetch::spawn(&self.input, self.dt)?);
        }
        Ok(())
    }

    /// A prefetch job is still being calculated (asked for, not yet answered).
    pub fn prefetch_pending(&self) -> bool {
        self.prefetch.as_ref().is_some_and(|p| p.spare.is_none() && p.slots.response.load(Ordering::Acquire).is_null())
    }

    /// Prefetched trajectories used, and calculated on the control thread despite a prefetch
    /// (mispredicted or late).
    pub fn prefetch_counts(&self) -> (u64, u64) {
        self.prefetch.as_ref().map_or((0, 0), |p| (p.hits, p.misses))
    }

    /// `Ruckig::update`, with the calculation taken from the prefetch thread when it did it.
    fn step(&mut self) -> Result<RuckigResult, MotionError> {
        if !self.computed || self.input != self.computed_for {
            let prefetched = self.prefetch.as_mut().is_some_and(|p| p.take_for(&self.input, &mut self.output.trajectory));
            if !prefetched {
                let r = self.otg.calculate(&self.input, &mut self.output.trajectory).map_err(|_| MotionError::Other)?;
                if r != RuckigResult::Working {
                    return Ok(r);
                }
            }
            self.output.time = 0.0;
            self.output.new_section = 0;
            self.output.did_section_change = false;
            self.output.new_calculation = true;
            self.computed_for.copy_from(&self.input);
            self.computed = true;
        } else {
            self.output.new_calculation = false;
        }
        let old_section = self.output.new_section;
        self.output.time += self.dt;
        let mut section = Some(old_section);
        self.output.trajectory.at_time(
            self.output.time,
            &mut Some(&mut self.output.new_position),
            &mut Some(&mut self.output.new_velocity),
            &mut Some(&mut self.output.new_acceleration),
            &mut Some(&mut self.output.new_jerk),
            &mut section,
        );
        self.output.new_section = section.unwrap_or(old_section);
        self.output.did_section_change = self.output.new_section > old_section;
        self.output.pass_to_input(&mut self.computed_for);
        Ok(if self.output.time > self.output.trajectory.get_duration() { RuckigResult::Finished } else { RuckigResult::Working })
    }

    /// Brake to rest as fast as the acceleration and jerk limits allow, each joint on its own
    /// time-optimal profile. Not time-synchronized and without position limits: rsruckig
    /// 3.0.1's synchronized velocity-interface profiles can exceed the jerk limit on the
    /// joints that do not set the duration (found by `tests/ruckig_oracle.rs` against the
    /// official Ruckig), and its position-limited variant still synchronizes; the unsynchronized
    /// brake matches the official Ruckig. It needs no position limits of its own: every state
    /// [`Motion::update`] commands while tracking leaves each joint the room this brake takes
    /// ([`crate::brake`]).
    pub fn brake(&mut self) {
        self.braking = true;
        self.input.control_interface = ControlInterface::Velocity;
        self.input.synchronization = Synchronization::None;
        self.input.min_position = None;
        self.input.max_position = None;
        for i in 0..ARM_DOF {
            self.input.target_velocity[i] = 0.0;
            self.input.target_acceleration[i] = 0.0;
        }
        self.input.minimum_duration = None;
    }

    /// Advance one period; returns the new commanded state. While tracking, a step after which
    /// some joint could no longer brake within its limits is refused
    /// ([`MotionError::NoRoom`]) and nothing changes: the caller brakes from the last state.
    pub fn update(&mut self) -> Result<&JointState, MotionError> {
        let mut r = self.step()?;
        if r == RuckigResult::ErrorPositionalLimits && !self.braking && self.input.target_velocity.iter().any(|v| *v != 0.0) {
            // Arriving with that velocity needs a profile that overshoots the target into a
            // limit (time synchronization can ask for one): arrive at rest instead.
            for i in 0..ARM_DOF {
                self.input.target_velocity[i] = 0.0;
            }
            r = self.step()?;
        }
        let finished = map(r)?;
        if !self.braking {
            let o = &self.output;
            for j in 0..ARM_DOF {
                if crate::brake::viable(o.new_position[j], o.new_velocity[j], o.new_acceleration[j], &self.bounds[j]).is_err() {
                    // The trajectory is forgotten: whatever comes next is calculated afresh.
                    self.computed = false;
                    return Err(MotionError::NoRoom { joint: j as u8 });
                }
            }
        }
        self.finished = finished;
        for i in 0..ARM_DOF {
            self.state.q[i] = self.output.new_position[i];
            self.state.qd[i] = self.output.new_velocity[i];
            self.state.qdd[i] = self.output.new_acceleration[i];
            self.state.qddd[i] = self.output.new_jerk[i];
        }
        self.output.pass_to_input(&mut self.input);
        Ok(&self.state)
    }

    /// The robot ran `periods` cycles without a command: it extrapolated the last one at
    /// constant acceleration. Continue from where that put it (the next update plans afresh
    /// from this state), so that the next command continues the robot's own motion instead of
    /// a profile it did not follow. Allocates nothing.
    pub fn extrapolate(&mut self, periods: u64) {
        let t = self.dt * periods as f64;
        for i in 0..ARM_DOF {
            let (q, v, a) = (self.state.q[i], self.state.qd[i], self.state.qdd[i]);
            self.state.q[i] = q + v * t + 0.5 * a * t * t;
            self.state.qd[i] = v + a * t;
            self.state.qddd[i] = 0.0;
            self.input.current_position[i] = self.state.q[i];
            self.input.current_velocity[i] = self.state.qd[i];
            self.input.current_acceleration[i] = a;
        }
    }

    /// The robot ran `periods` cycles without a command and extrapolated its command stream
    /// the way a Franka does (constant acceleration, integrated per cycle on its backward
    /// differences: `v += a·dt; q += v·dt`), from the last command `q`, its backward-difference
    /// velocity `v` and acceleration `a`. Continue from there: the next command's backward
    /// differences then follow on from the robot's own. The continuous-time state handed to the
    /// generator is the one whose samples have those differences: constant acceleration `a`, and
    /// the velocity half a cycle ahead of its backward difference (`v + a·dt/2`). Allocates
    /// nothing.
    pub fn extrapolate_stream(&mut self, q: &[f64; ARM_DOF], v: &[f64; ARM_DOF], a: &[f64; ARM_DOF], periods: u64) {
        let (n, dt) = (periods as f64, self.dt);
        for i in 0..ARM_DOF {
            let qn = q[i] + n * dt * v[i] + 0.5 * n * (n + 1.0) * a[i] * dt * dt;
            let vc = v[i] + n * a[i] * dt + 0.5 * a[i] * dt;
            self.state.q[i] = qn;
            self.state.qd[i] = vc;
            self.state.qdd[i] = a[i];
            self.state.qddd[i] = 0.0;
            self.input.current_position[i] = qn;
            self.input.current_velocity[i] = vc;
            self.input.current_acceleration[i] = a[i];
        }
    }

    /// Last commanded state.
    pub fn state(&self) -> &JointState {
        &self.state
    }

    /// The current target was reached (or the brake finished).
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// All joint speeds below `eps` rad/s and accelerations below `eps` rad/s².
    pub fn at_rest(&self, eps: f64) -> bool {
        self.state.qd.iter().all(|v| v.abs() < eps) && self.state.qdd.iter().all(|a| a.abs() < eps)
    }
}

fn position_mode(input: &mut InputParameter<ARM_DOF>, min: &DataArrayOrVec<f64, ARM_DOF>, max: &DataArrayOrVec<f64, ARM_DOF>) {
    input.control_interface = ControlInterface::Position;
    input.synchronization = Synchronization::Time;
    // Copies into the existing stack arrays: no allocation.
    if let Some(p) = input.min_position.as_mut() {
        p.clone_from(min);
    } else {
        input.min_position = Some(min.clone());
    }
    if let Some(p) = input.max_position.as_mut() {
        p.clone_from(max);
    } else {
        input.max_position = Some(max.clone());
    }
}

/// [`Motion::track`] on any input (the live one, or a prefetch job's).
fn set_track(
    input: &mut InputParameter<ARM_DOF>,
    min: &DataArrayOrVec<f64, ARM_DOF>,
    max: &DataArrayOrVec<f64, ARM_DOF>,
    envelope: Option<&Envelope>,
    q: &[f64; ARM_DOF],
    qd: &[f64; ARM_DOF],
    min_duration: f64,
) {
    position_mode(input, min, max);
    // Speed limits toward each side (the constant ones, or the envelope's where the segment
    // comes closest to that side's limit; a floor keeps Ruckig's limits non-zero, and the
    // viability guard in `update` has the last word).
    let mut up = [0.0; ARM_DOF];
    let mut down = [0.0; ARM_DOF];
    for i in 0..ARM_DOF {
        match envelope {
            Some(env) => {
                let (lo, hi) = (input.current_position[i].min(q[i]), input.current_position[i].max(q[i]));
                let e = &env.speed[i];
                up[i] = env.vmax[i].min(e.speed(e.upper - hi)).max(1e-3);
                down[i] = env.vmax[i].min(e.speed(lo - e.lower)).max(1e-3);
            }
            None => (up[i], down[i]) = (input.max_velocity[i], input.max_velocity[i]),
        }
    }
    if envelope.is_some() {
        let mins = input.min_velocity.get_or_insert(DataArrayOrVec::Stack([0.0; ARM_DOF]));
        for i in 0..ARM_DOF {
            input.max_velocity[i] = up[i];
            mins[i] = -down[i];
        }
    }
    for i in 0..ARM_DOF {
        input.target_position[i] = q[i];
        // Within the braking room left before the joint limit it moves toward: a target
        // velocity the arm cannot brake from before the limit makes a position-limited
        // Ruckig problem infeasible (a motion error, which latched the executor near the
        // limits). Half the acceleration limit, since the jerk limit lengthens the brake.
        let (room, vmax) = if qd[i] > 0.0 { (max[i] - q[i], up[i]) } else { (q[i] - min[i], down[i]) };
        let v_room = (input.max_acceleration[i] * room.max(0.0)).sqrt();
        let v = (0.95 * vmax).min(v_room);
        input.target_velocity[i] = qd[i].clamp(-v, v);
        input.target_acceleration[i] = 0.0;
    }
    input.minimum_duration = if min_duration > 0.0 { Some(min_duration) } else { None };
}

/// A velocity envelope at the motion's limit scale, with the constant limits it narrows.
#[derive(Debug, Clone, Copy)]
struct Envelope {
    speed: [BrakingEnvelope; ARM_DOF],
    vmax: [f64; ARM_DOF],
}

/// One trajectory calculation handed between the control thread and the prefetch thread.
struct Job {
    input: InputParameter<ARM_DOF>,
    traj: Trajectory<ARM_DOF>,
    result: RuckigResult,
}

/// The two one-slot mailboxes (each has one writer and one reader) and the stop flag.
struct Slots {
    request: AtomicPtr<Job>,
    response: AtomicPtr<Job>,
    stop: AtomicBool,
}

impl Slots {
    fn take(slot: &AtomicPtr<Job>) -> Option<Box<Job>> {
        let p = slot.swap(std::ptr::null_mut(), Ordering::AcqRel);
        // SAFETY: a non-null pointer in a slot always comes from `Box::into_raw` in `put`, and
        // the swap hands it to exactly one taker.
        (!p.is_null()).then(|| unsafe { Box::from_raw(p) })
    }

    fn put(slot: &AtomicPtr<Job>, job: Box<Job>) {
        // The protocol has one job: a slot is empty whenever its writer fills it.
        let old = slot.swap(Box::into_raw(job), Ordering::AcqRel);
        debug_assert!(old.is_null());
    }
}

/// Trajectory calculation off the control thread: one job in circulation (the control thread
/// holds it as `spare`, or it sits in a slot, or the thread works on it), so nothing is
/// allocated after [`Prefetch::spawn`] and neither side ever waits for the other.
struct Prefetch {
    slots: Arc<Slots>,
    spare: Option<Box<Job>>,
    thread: Option<std::thread::JoinHandle<()>>,
    hits: u64,
    misses: u64,
}

impl Prefetch {
    fn spawn(template: &InputParameter<ARM_DOF>, dt: f64) -> std::io::Result<Self> {
        let slots = Arc::new(Slots { request: AtomicPtr::new(std::ptr::null_mut()), response: AtomicPtr::new(std::ptr::null_mut()), stop: AtomicBool::new(false) });
        let job = Box::new(Job { input: template.clone(), traj: Trajectory::new(None), result: RuckigResult::Error });
        let s = Arc::clone(&slots);
        let thread = std::thread::Builder::new().name("executor-prefetch".into()).spawn(move || {
            let mut otg = Ruckig::<ARM_DOF, CodesOnly>::new(None, dt);
            let mut off = crate::rt::OffControlCpu::new();
            while !s.stop.load(Ordering::Acquire) {
                off.check();
                match Slots::take(&s.request) {
                    Some(mut job) => {
                        job.result = otg.calculate(&job.input, &mut job.traj).unwrap_or(RuckigResult::Error);
                        Slots::put(&s.response, job);
                    }
                    // A job is asked for a few control periods ahead: polling at a fraction of
                    // a period is quick enough and keeps every syscall off the control thread.
                    None => std::thread::sleep(std::time::Duration::from_micros(200)),
                }
            }
        })?;
        Ok(Self { slots, spare: Some(job), thread: Some(thread), hits: 0, misses: 0 })
    }

    /// Take back a finished job, if one is waiting.
    fn collect(&mut self) {
        if self.spare.is_none() {
            self.spare = Slots::take(&self.slots.response);
        }
    }

    fn submit(&mut self, job: Box<Job>) {
        Slots::put(&self.slots.request, job);
    }

    /// The prefetched trajectory, swapped into `traj`, if it was calculated for exactly
    /// `input` (and succeeded).
    fn take_for(&mut self, input: &InputParameter<ARM_DOF>, traj: &mut Trajectory<ARM_DOF>) -> bool {
        let waiting = self.spare.is_none();
        self.collect();
        let hit = match self.spare.as_mut() {
            Some(job) if job.result == RuckigResult::Working && job.input == *input => {
                std::mem::swap(traj, &mut job.traj);
                // Used once: a second identical input (after a reset) is calculated anew.
                job.result = RuckigResult::Error;
                true
            }
            _ => false,
        };
        if hit {
            self.hits += 1;
        } else if waiting {
            self.misses += 1;
        }
        hit
    }
}

impl Drop for Prefetch {
    fn drop(&mut self) {
        self.slots.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        drop(Slots::take(&self.slots.request));
        drop(Slots::take(&self.slots.response));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fast_waypoint_next_to_a_joint_limit_is_tracked_without_a_motion_error() {
        let limits = ArmLimits::panda();
        let mut q0 = limits.mid();
        q0[0] = limits.q_max[0] - 0.1;
        let mut m = Motion::new(0.001, &limits, 0.9, &q0);
        let mut q = q0;
        q[0] = limits.q_max[0] - 0.005;
        let qd = [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        // Unclipped, this target cannot be met: braking from 2 rad/s needs v²/2a ≈ 0.15 rad,
        // 5 mrad are left.
        assert!(qd[0] * qd[0] / (2.0 * limits.qdd_max[0]) > 10.0 * (limits.q_max[0] - q[0]));
        // As the executor tracks a chunk: a waypoint each step (50 ms), the last one at rest.
        m.track(&q, &qd, 0.05);
        for tick in 0..50 {
            let s = m.update().unwrap_or_else(|e| panic!("tick {tick}: {e:?}"));
            assert!(s.q[0] <= limits.q_max[0] + 1e-9, "tick {tick}: beyond the limit");
        }
        let mut last = q;
        last[0] = limits.q_max[0] - 0.002;
        m.track(&last, &[0.0; ARM_DOF], 0.05);
        for tick in 50..1000 {
            let s = m.update().unwrap_or_else(|e| panic!("tick {tick}: {e:?}"));
            assert!(s.q[0] <= limits.q_max[0] + 1e-9, "tick {tick}: beyond the limit");
        }
        assert!((m.state().q[0] - last[0]).abs() < 1e-6, "reached the last waypoint");
    }
}
