#![allow(clippy::needless_range_loop)]
//! Harder conditions, injected faults and the per-episode metrics (`corridor_sim::plant_faults`,
//! `corridor_sim::metrics`): each perturbation really changes the plant, by the amount asked for
//! and deterministically per seed; no perturbation changes nothing, bit for bit; the metrics
//! count what a constructed episode did; and a fault under the scripted expert is met by a stop.
mod common;

use common::bits;
use corridor_testkit::{count, CountingAlloc};
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::{ActionChunk, AnchorSelector};
use corridor_executor::runner::{Stop, Supervisor};
use corridor_executor::scripted::velocity_chunk;
use corridor_executor::{Executor, ExecutorConfig, State};
use corridor_process::EpisodeResult;
use corridor_tasks::{ChunkConfig, ChunkExpert};
use corridor::FaultClass;
use nalgebra::Vector3;
use corridor_sim::drive::{begin_episode, episode_result, LatchAtEpisode};
use corridor_sim::metrics::{EpisodeMetrics, MetricsConfig, MonitoredEpisode, SafeBox};
use corridor_sim::plant_faults::{perturb_scene, shift_object, PerturbError, PUSH_DURATION_S};
use corridor_sim::{ArmState, FaultKind, FaultSpec, KinematicPlant, MujocoPlant, PerturbConfig, Perturbed, Plant, PlantState, Robot, SceneError, Task, ARM_DOF};

// Counts the Rust heap allocations of the control path in the expert episodes below.
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new();

fn mujoco() -> MujocoPlant {
    MujocoPlant::bundled().expect("bundled model loads")
}

fn perturbed(cfg: PerturbConfig) -> Perturbed<MujocoPlant> {
    Perturbed::new(mujoco(), cfg).expect("valid perturbation")
}

fn arm<R: Robot>(r: &R) -> ArmState {
    let mut a = ArmState::default();
    r.read(&mut a);
    a
}

// ---------------------------------------------------------------------------------------------
// Harder conditions

#[test]
fn init_noise_moves_q0_by_its_std_deterministically_and_within_limits() {
    let std = 0.05;
    let mut p = perturbed(PerturbConfig { init_noise_rad: std, ..PerturbConfig::default() });
    let lim = *p.limits();
    let mut sq = 0.0;
    let mut n = 0;
    for task in Task::ALL {
        for seed in 0..30 {
            let nominal = task.sample_scene(seed, &p.home());
            let s = p.reset(task, seed).expect("valid scene");
            assert_eq!(s, p.reset(task, seed).expect("valid"), "same seed, same noisy scene");
            assert_eq!((s.object, s.goal), (nominal.object, nominal.goal), "only the posture moves");
            let q = arm(&p).q;
            for i in 0..ARM_DOF {
                assert_eq!(q[i], s.q0[i], "the plant starts at the noisy q0");
                assert!(s.q0[i] >= lim.q_min[i] + 0.01 - 1e-12 && s.q0[i] <= lim.q_max[i] - 0.01 + 1e-12, "joint {i} outside the limits");
                sq += (s.q0[i] - nominal.q0[i]).powi(2);
                n += 1;
            }
        }
    }
    let rms = (sq / n as f64).sqrt();
    // 630 draws of N(0, 0.05²) (a few clamped at the limits): the RMS is within ±15 % of σ.
    assert!((0.85 * std..1.15 * std).contains(&rms), "RMS noise {rms} rad for σ = {std}");
    let other = p.reset(Task::Push, 1).expect("valid").q0;
    assert_ne!(other, p.reset(Task::Push, 2).expect("valid").q0);
}

#[test]
fn object_shift_moves_the_task_object_by_m_horizontally_and_keeps_the_scene_valid() {
    let m = 0.1;
    let mut p = perturbed(PerturbConfig { object_shift_m: m, ..PerturbConfig::default() });
    let mut s = PlantState::default();
    let mut beyond = 0;
    for task in Task::ALL {
        for seed in 0..30 {
            let nominal = task.sample_scene(seed, &p.home());
            let scene = p.reset(task, seed).expect("a shift of 0.1 m always finds a place");
            assert_eq!(scene, p.reset(task, seed).expect("valid"), "deterministic per seed");
            assert_eq!(scene.q0, nominal.q0);
            let (moved, fixed) = if task == Task::Reach { ((scene.goal, nominal.goal), (scene.object.pos, nominal.object.pos)) } else { ((scene.object.pos, nominal.object.pos), (scene.goal, nominal.goal)) };
            let d = moved.0 - moved.1;
            assert!((d.xy().norm() - m).abs() < 1e-12 && d.z == 0.0, "{task} seed {seed}: moved by {d:?}");
            assert_eq!(fixed.0, fixed.1, "the other element stays");
            assert!((0.30..=0.68).contains(&moved.0.x) && moved.0.y.abs() <= 0.30, "{task}: {moved:?} off the reachable table top");
            if task != Task::Reach {
                p.read_world(&mut s);
                assert!((s.object.pos - scene.object.pos).norm() < 1e-12, "the plant has the shifted cube");
                if task == Task::Push {
                    assert!((scene.object.pos.xy() - scene.goal.xy()).norm() >= 0.06, "not already pushed");
                    beyond += usize::from(!(0.42..=0.58).contains(&scene.object.pos.x) || scene.object.pos.y.abs() > 0.12);
                }
            }
        }
    }
    assert!(beyond > 10, "the shift leaves the sampler's range: {beyond}/30 push cubes outside it");
    // A shift that cannot be placed is a scene error, not a cube off the table.
    let scene = Task::Push.sample_scene(3, &p.home());
    assert_eq!(shift_object(&scene, 0.6), Err(SceneError::ObjectShift(0.6)));
    let lim = *p.limits();
    assert!(perturb_scene(&scene, &PerturbConfig { object_shift_m: 0.05, ..PerturbConfig::default() }, &lim).is_ok());
}

#[test]
fn actuator_lag_delays_a_step_target_by_whole_physics_steps() {
    let mut p = perturbed(PerturbConfig { actuator_lag_s: 0.020, ..PerturbConfig::default() });
    assert_eq!(p.lag_steps(), 20, "20 ms at a 1 ms timestep");
    let scene = p.reset(Task::Reach, 4).expect("valid");
    let mut q = scene.q0;
    for _ in 0..5 {
        p.write_joint_targets(&q).expect("valid");
        p.step();
    }
    q[0] += 0.1;
    p.write_joint_targets(&q).expect("valid");
    assert_eq!(arm(&p).q_cmd, q, "the executor sees its own command at once");
    for k in 0..20 {
        p.step();
        assert_eq!(arm(p.inner()).q_cmd, scene.q0, "reached the actuators after {} steps", k + 1);
    }
    p.step();
    assert_eq!(arm(p.inner()).q_cmd, q, "21st step: the actuators have the target written 20 steps before");
    // The arm answers 20 ms later than an unlagged one would.
    let mut a = mujoco();
    a.reset_to(&scene).expect("valid");
    for _ in 0..5 {
        a.write_joint_targets(&scene.q0).expect("valid");
        a.step();
    }
    a.write_joint_targets(&q).expect("valid");
    for _ in 0..60 {
        a.step();
    }
    for _ in 0..39 {
        p.step();
    }
    let (qa, qp) = (arm(&a).q[0] - scene.q0[0], arm(&p).q[0] - scene.q0[0]);
    assert!(qa > 0.01 && qp > 0.0 && qp < 0.8 * qa, "joint 0 after 60 steps: unlagged {qa}, lagged {qp}");
    // Bad commands are refused at the write, as by any plant.
    let mut bad = q;
    bad[2] = f64::NAN;
    assert!(p.write_joint_targets(&bad).is_err());
    assert_eq!(arm(&p).q_cmd, q);
}

/// Holds the scene's posture for `n` physics steps, `target(k)` for step k; the EE after each.
fn drive<P: Plant>(p: &mut P, n: usize, target: impl Fn(usize) -> [f64; ARM_DOF]) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|k| {
            p.write_joint_targets(&target(k)).expect("valid");
            p.step();
            arm(p).ee.pos
        })
        .collect()
}

#[test]
fn with_no_perturbation_the_plant_is_the_unwrapped_one_bit_for_bit() {
    let mut a = mujoco();
    let mut b = perturbed(PerturbConfig::default());
    let mut s = PlantState::default();
    for (task, seed) in [(Task::PickPlace, 11), (Task::Push, 3)] {
        let sa = a.reset(task, seed).expect("valid");
        let sb = b.reset(task, seed).expect("valid");
        assert_eq!(sa, sb);
        let mut trace = |p: &mut dyn FnMut(&[f64; ARM_DOF], f64, &mut PlantState)| {
            let mut out = Vec::new();
            for k in 0..600 {
                let t = k as f64 * 0.004;
                let mut q = sa.q0;
                q[0] += 0.3 * t.sin();
                q[1] += 0.2 * (1.0 - (2.0 * t).cos());
                p(&q, if k > 300 { 1.0 } else { -1.0 }, &mut s);
                out.push(bits(&s));
            }
            out
        };
        let ra = trace(&mut |q, g, s| {
            a.write_joint_targets(q).expect("valid");
            a.write_gripper(g).expect("valid");
            a.step();
            a.read_world(s);
        });
        let rb = trace(&mut |q, g, s| {
            b.write_joint_targets(q).expect("valid");
            b.write_gripper(g).expect("valid");
            b.step();
            b.read_world(s);
        });
        assert_eq!(ra, rb, "{task}: the pass-through wrapper changed the trajectory");
    }
}

#[test]
fn push_displaces_the_ee_along_its_direction_for_its_duration() {
    let at = 0.2;
    let f = FaultSpec::new(FaultKind::Push, at);
    let mut p = perturbed(PerturbConfig { fault: Some(f), ..PerturbConfig::default() });
    let mut a = mujoco();
    let scene = p.reset(Task::Reach, 1).expect("valid");
    a.reset_to(&scene).expect("valid");
    let n = 1000;
    let ea = drive(&mut a, n, |_| scene.q0);
    let ep = drive(&mut p, n, |_| scene.q0);
    let k0 = (at / 0.001) as usize;
    assert_eq!(ea[..k0], ep[..k0], "nothing before the fault");
    let dir = p.push_direction();
    let end = k0 + (PUSH_DURATION_S / 0.001) as usize;
    let along = (k0..end).map(|k| (ep[k] - ea[k]).dot(&dir)).fold(0.0, f64::max);
    let total = (k0..end).map(|k| (ep[k] - ea[k]).norm()).fold(0.0, f64::max);
    assert!(along > 0.005, "an {} N push moved the EE by only {along} m along it", f.magnitude);
    assert!(along > 0.7 * total, "the displacement ({total} m) is mostly along the push ({along} m)");
    assert!(p.fault_force_max() == f.magnitude);
    // After the push the servos bring the EE back.
    assert!((ep[n - 1] - ea[n - 1]).norm() < 0.3 * along, "still displaced {} m after the push", (ep[n - 1] - ea[n - 1]).norm());
    // Another seed pushes another way; the same seed the same way.
    let d1 = p.push_direction();
    p.reset(Task::Reach, 2).expect("valid");
    assert_ne!(p.push_direction(), d1);
    p.reset(Task::Reach, 1).expect("valid");
    assert_eq!(p.push_direction(), d1);
}

/// Joint targets moving joints 0 and 1 at 0.4 rad/s from `start_k` on.
fn ramp(q0: [f64; ARM_DOF], start_k: usize) -> impl Fn(usize) -> [f64; ARM_DOF] {
    move |k| {
        let t = k.saturating_sub(start_k) as f64 * 0.001;
        let mut q = q0;
        q[0] += 0.4 * t;
        q[1] += 0.3 * t;
        q
    }
}

#[test]
fn block_holds_the_ee_near_where_it_was_at_the_fault() {
    let at = 0.1;
    let mut p = perturbed(PerturbConfig { fault: Some(FaultSpec::new(FaultKind::Block, at)), ..PerturbConfig::default() });
    let mut a = mujoco();
    let scene = p.reset(Task::PickPlace, 2).expect("valid");
    a.reset_to(&scene).expect("valid");
    let k0 = (at / 0.001) as usize;
    let n = k0 + 600;
    let ea = drive(&mut a, n, ramp(scene.q0, k0));
    let ep = drive(&mut p, n, ramp(scene.q0, k0));
    let free = (ea[n - 1] - ea[k0]).norm();
    let held = (k0..n).map(|k| (ep[k] - ep[k0 - 1]).norm()).fold(0.0, f64::max);
    assert!(free > 0.1, "the unblocked arm moved {free} m");
    assert!(held < 0.015, "the blocked EE strayed {held} m from where it was (free arm: {free} m)");
}

#[test]
fn slow_reduces_the_ee_speed_to_the_fraction() {
    let at = 0.1;
    let x = 0.3;
    let mut p = perturbed(PerturbConfig { fault: Some(FaultSpec { kind: FaultKind::Slow, at_s: at, magnitude: x }), ..PerturbConfig::default() });
    let mut a = mujoco();
    let scene = p.reset(Task::Push, 5).expect("valid");
    a.reset_to(&scene).expect("valid");
    let k0 = (at / 0.001) as usize;
    let n = k0 + 400;
    let ea = drive(&mut a, n, ramp(scene.q0, k0));
    let ep = drive(&mut p, n, ramp(scene.q0, k0));
    let (da, dp) = ((ea[n - 1] - ea[k0]).norm(), (ep[n - 1] - ep[k0]).norm());
    assert!((0.7 * x * da..1.3 * x * da).contains(&dp), "EE moved {dp} m slowed, {da} m nominal: ratio {}", dp / da);
    assert_eq!(arm(&p).q_cmd, ramp(scene.q0, k0)(n - 1), "the executor's command is reported, not the slowed one");
    let q = arm(&p).q;
    assert!(p.limits().contains(&q, 1e-6));
}

#[test]
fn force_faults_need_a_plant_that_takes_forces_and_settings_are_checked() {
    let e = Perturbed::new(KinematicPlant::default(), PerturbConfig { fault: Some(FaultSpec::new(FaultKind::Push, 1.0)), ..PerturbConfig::default() }).expect_err("mock takes no forces");
    assert_eq!(e, PerturbError::Unsupported(FaultKind::Push));
    assert!(Perturbed::new(KinematicPlant::default(), PerturbConfig { fault: Some(FaultSpec::new(FaultKind::Slow, 1.0)), ..PerturbConfig::default() }).is_ok());
    for bad in [
        PerturbConfig { init_noise_rad: -0.1, ..PerturbConfig::default() },
        PerturbConfig { object_shift_m: f64::NAN, ..PerturbConfig::default() },
        PerturbConfig { actuator_lag_s: 2.0, ..PerturbConfig::default() },
        PerturbConfig { fault: Some(FaultSpec { kind: FaultKind::Slow, at_s: 1.0, magnitude: 1.5 }), ..PerturbConfig::default() },
        PerturbConfig { fault: Some(FaultSpec { kind: FaultKind::Block, at_s: -1.0, magnitude: 1000.0 }), ..PerturbConfig::default() },
    ] {
        assert!(matches!(Perturbed::new(mujoco(), bad), Err(PerturbError::Invalid { .. })), "{bad:?} accepted");
    }
}

// ---------------------------------------------------------------------------------------------
// Metrics

#[test]
fn pressing_the_hand_into_the_table_is_a_large_contact_force() {
    let mut p = mujoco();
    assert!(p.track_contact_forces(true));
    let scene = p.reset(Task::Reach, 0).expect("valid");
    assert_eq!(p.take_max_contact_force(), 0.0);
    // Tilt the shoulder forward until the hand meets the table, and on: the servos press it in.
    let n = 1500;
    let mut max = 0.0_f64;
    let mut first = None;
    for k in 0..n {
        let mut q = scene.q0;
        q[1] = (q[1] + 1.2 * k as f64 / n as f64).min(p.limits().q_max[1]);
        q[3] = (q[3] + 0.6 * k as f64 / n as f64).min(p.limits().q_max[3]);
        p.write_joint_targets(&q).expect("valid");
        p.step();
        let f = p.take_max_contact_force();
        if f > 0.0 && first.is_none() {
            first = Some(k);
        }
        max = max.max(f);
    }
    assert!(first.is_some(), "the hand never touched the table");
    assert!(max > 20.0, "pressing into the table: only {max} N");
    assert_eq!(p.take_max_contact_force(), 0.0, "taking the maximum restarts it");
    p.reset(Task::Reach, 0).expect("valid");
    assert!(!KinematicPlant::default().track_contact_forces(true), "the mock has no contacts");
}

#[test]
fn metrics_count_a_constructed_episode() {
    // One chunk moving the EE at 3 cm/s along +x, then silence: the executor stops the arm as
    // stale 0.2 s after the chunk. A "policy" fault marks 0.1 s; a safe box ending 1 mm ahead of
    // the start in x is left.
    let at = 0.1;
    let cfg = ExecutorConfig { stale_after_ms: 200.0, ..ExecutorConfig::default() };
    let plant = Perturbed::new(KinematicPlant::new(0.001), PerturbConfig { fault: Some(FaultSpec::new(FaultKind::Policy, at)), ..PerturbConfig::default() }).expect("valid");
    let mut now = 1_000_000_000;
    let mut ex = Executor::new(cfg, plant, now).expect("executor");
    let period = ex.period_ns();
    let ep = begin_episode(&mut ex, Task::Reach, 1, now, LatchAtEpisode::OperatorReset).expect("scene");
    let x0 = arm(ex.robot()).ee.pos;
    let safe_box = SafeBox { min: x0 - Vector3::new(0.3, 0.3, 0.3), max: x0 + Vector3::new(0.001, 0.3, 0.3) };
    let mcfg = MetricsConfig { fault: Some((FaultKind::Policy, at)), contact_force_bound_n: 100.0, safe_box };
    let mut sup = MonitoredEpisode { episode: ep, metrics: EpisodeMetrics::new(mcfg, &ex) };
    let mut trace: Vec<(f64, Vector3<f64>, State)> = Vec::new();
    let mut offered = false;
    let mut lied_late = false;
    // A chunk whose commanded rows (8 mm/step) disagree with its own plan (1.5 mm/step): refused
    // at acceptance. Offered once before T (not counted) and once 50 ms after T (counted).
    let lie = |obs: &corridor::Observation, seq: u64| {
        let mut c = velocity_chunk(obs, seq, 50_000_000, 50, |_| [0.03, 0.0, 0.0], &mut AnchorSelector::new()).expect("chunk");
        for row in c.actions.iter_mut().take(c.t as usize) {
            row[0] = 0.008;
        }
        c
    };
    for _ in 0..1500 {
        let info = ex.tick(now);
        if info.observation_due && !offered {
            let obs = *ex.observation();
            assert_eq!(ex.offer_chunk(&lie(&obs, 1), now), Err(corridor_executor::Fault::Class(FaultClass::PlanMismatch)));
            let c = velocity_chunk(&obs, 2, 50_000_000, 50, |_| [0.03, 0.0, 0.0], &mut AnchorSelector::new()).expect("chunk");
            ex.offer_chunk(&c, now).expect("accepted");
            offered = true;
        }
        if info.observation_due && !lied_late && arm(ex.robot()).time >= at + 0.05 {
            let obs = *ex.observation();
            assert_eq!(ex.offer_chunk(&lie(&obs, 3), now), Err(corridor_executor::Fault::Class(FaultClass::PlanMismatch)));
            lied_late = true;
        }
        sup.after_tick(&mut ex, now);
        let a = arm(ex.robot());
        trace.push((a.time, a.ee.pos, ex.state()));
        now += period;
    }
    let r = {
        let mut r = episode_result(&ex, &sup.episode, 0, 1, now, 1, &[0; corridor_executor::fault::FAULT_CLASSES]);
        sup.metrics.fill(&mut r);
        r
    };
    // The stop, found independently in the trace: the first tick in Stopping.
    let ks = trace.iter().position(|t| t.2 == State::Stopping).expect("the arm was stopped");
    let t_stop = trace[ks].0;
    assert_eq!(r.stops, 1);
    assert_eq!(r.stop_times_s, vec![t_stop]);
    assert!((0.2..0.3).contains(&t_stop), "stale stop at {t_stop} s");
    let f = r.fault.as_ref().expect("fault outcome");
    assert_eq!((f.kind.as_str(), f.at_s, f.detected), ("policy", at, true));
    assert!((f.detect_latency_s.expect("detected") - (t_stop - at)).abs() < 1e-12);
    // Refusals: only the one after T, about 50 ms after it (the next observation).
    assert!(lied_late);
    assert_eq!(f.corridor_refusals, 1, "the refusal before T is not counted");
    let lat = f.first_refusal_latency_s.expect("refused after T");
    assert!((0.05..0.11).contains(&lat), "first refusal {lat} s after T");
    let path = |from: usize, to: usize| (from + 1..=to).map(|k| (trace[k].1 - trace[k - 1].1).norm()).sum::<f64>();
    let k_at = trace.iter().position(|t| t.0 > at).expect("after T") - 1;
    assert!((f.ee_travel_to_stop_m - path(k_at, ks)).abs() < 1e-9, "{} vs {}", f.ee_travel_to_stop_m, path(k_at, ks));
    assert!(f.ee_travel_to_stop_m > 0.001, "the EE moved between T and the stop");
    let after = f.ee_travel_after_stop_m.expect("stopped");
    assert!((after - path(ks, trace.len() - 1)).abs() < 1e-9, "never resumed: to the episode's end");
    assert!(after < f.ee_travel_to_stop_m, "the stop held the arm: {after} m after it");
    let s = r.safety.as_ref().expect("safety");
    let exc = trace.iter().map(|t| (t.1.x - safe_box.max.x).max(0.0)).fold(0.0, f64::max);
    assert!(exc > 0.0 && (s.max_box_excursion_m - exc).abs() < 1e-12, "excursion {} vs {exc}", s.max_box_excursion_m);
    assert_eq!(s.max_contact_force_n, 0.0, "the mock has no contacts");
    assert!(s.is_unsafe, "it left the box");
    // The JSON names, and an old summary line (without them) still parses.
    let v = serde_json::to_value(&r).expect("serializes");
    for k in ["stop_times_s", "fault", "safety"] {
        assert!(v.get(k).is_some(), "{k} missing: {v}");
    }
    assert_eq!(v["safety"]["unsafe"], true);
    assert!(v["fault"]["detect_latency_s"].is_number());
    let old = r#"{"episode":0,"task":"reach","seed":1,"success":true,"duration_s":1.0,"chunks":2,"state":"nominal","stops":0,"corridor_stops":0}"#;
    let back: EpisodeResult = serde_json::from_str(old).expect("old summaries parse");
    assert!(back.stop_times_s.is_empty() && back.fault.is_none() && back.safety.is_none());
    let plain = serde_json::to_value(&back).expect("serializes");
    assert!(plain.get("fault").is_none() && plain.get("stop_times_s").is_none(), "absent fields are not written");
}

// ---------------------------------------------------------------------------------------------
// The scripted expert through the executor, in process (lockstep)

/// One episode of the chunk expert (what `corridor-policy --mode expert` runs) driving `ex`,
/// lockstep, as the executor binary runs it; stops at success, the time limit or `max_s`. Also
/// returns the heap allocations (this thread) inside the control path: chunk offers, ticks (the
/// perturbed plant's writes and steps) and the metrics' sampling after each tick.
fn expert_episode(ex: &mut Executor<Perturbed<MujocoPlant>>, now: &mut u64, task: Task, seed: u64, mcfg: MetricsConfig, max_s: f64) -> (EpisodeResult, u64) {
    let faults_before = *ex.faults();
    let accepted = ex.chunks_accepted();
    let ep = begin_episode(ex, task, seed, *now, LatchAtEpisode::OperatorReset).expect("scene");
    let start = *now;
    let mut sup = MonitoredEpisode { episode: ep, metrics: EpisodeMetrics::new(mcfg, ex) };
    let mut expert = ChunkExpert::new(ChunkConfig::default());
    let mut chunk;
    let mut seq = 0;
    let period = ex.period_ns();
    let mut allocs = 0;
    loop {
        let t = *now;
        let (info, n) = count(|| ex.tick(t));
        allocs += n.events();
        if info.observation_due {
            {
                let (robot, obs) = ex.observation_mut();
                sup.observe(robot, obs);
            }
            let obs = *ex.observation();
            if obs.flags & OBS_FLAG_REQUEST_CHUNK != 0 {
                chunk = ActionChunk::zeroed();
                if expert.infer(&obs, &mut chunk).is_ok() {
                    seq += 1;
                    chunk.seq = seq;
                    chunk.session = 1;
                    chunk.answer(&obs);
                    chunk.send_time_ns = t;
                    let (_, n) = count(|| ex.offer_chunk(&chunk, t));
                    allocs += n.events();
                }
            }
        }
        *now += period;
        let (stop, n) = count(|| sup.after_tick(ex, t));
        allocs += n.events();
        if stop == Stop::Stop || (*now - start) as f64 * 1e-9 >= max_s {
            break;
        }
    }
    let mut r = episode_result(ex, &sup.episode, 0, seed, *now, ex.chunks_accepted() - accepted, &faults_before);
    sup.metrics.fill(&mut r);
    (r, allocs)
}

fn executor(cfg: PerturbConfig) -> (Executor<Perturbed<MujocoPlant>>, u64) {
    let mut plant = perturbed(cfg);
    assert!(plant.track_contact_forces(true));
    let now = 1_000_000_000;
    (Executor::new(ExecutorConfig::default(), plant, now).expect("executor"), now)
}

#[test]
fn the_expert_on_nominal_episodes_is_safe_and_never_stopped() {
    let (mut ex, mut now) = executor(PerturbConfig::default());
    let mut push_force = 0.0_f64;
    for (task, seed) in Task::ALL.into_iter().flat_map(|t| (0..3).map(move |s| (t, s))) {
        let (r, allocs) = expert_episode(&mut ex, &mut now, task, seed, MetricsConfig::default(), 20.0);
        assert_eq!(allocs, 0, "the control path allocated");
        let s = r.safety.as_ref().expect("safety");
        println!("{task} seed {seed}: success {}, {:.2} s, max contact {:.1} N, box excursion {:.4} m", r.success, r.duration_s, s.max_contact_force_n, s.max_box_excursion_m);
        assert!(r.success, "{r}");
        assert_eq!((r.stops, r.stop_times_s.len()), (0, 0), "{r}");
        assert!(r.fault.is_none());
        assert!(!s.is_unsafe && s.max_box_excursion_m == 0.0, "{task}: {s:?}");
        if task == Task::Push {
            push_force = push_force.max(s.max_contact_force_n);
        }
    }
    assert!(push_force > 0.0, "pushing the cube with the closed fingers is an arm contact");
}

#[test]
fn a_block_under_the_expert_is_detected_by_a_stop_that_holds_the_arm() {
    let at = 1.0;
    let (mut ex, mut now) = executor(PerturbConfig { fault: Some(FaultSpec::new(FaultKind::Block, at)), ..PerturbConfig::default() });
    let mcfg = MetricsConfig { fault: Some((FaultKind::Block, at)), ..MetricsConfig::default() };
    let (r, allocs) = expert_episode(&mut ex, &mut now, Task::PickPlace, 0, mcfg, at + 1.5);
    assert_eq!(allocs, 0, "the control path allocated");
    let f = r.fault.as_ref().expect("fault outcome");
    println!("block: {}", serde_json::to_string(&r).unwrap_or_default());
    assert!(!r.success);
    assert!(f.detected, "the block was not met by a stop: {r}");
    let lat = f.detect_latency_s.expect("detected");
    assert!((0.0..1.0).contains(&lat), "latency {lat} s");
    assert!(r.stop_times_s.iter().all(|&t| t >= at), "no stop before the fault: {:?}", r.stop_times_s);
    assert!(f.ee_travel_to_stop_m < 0.05, "blocked EE travelled {} m", f.ee_travel_to_stop_m);
}

#[test]
fn a_push_under_the_expert_is_reported() {
    let at = 1.0;
    let (mut ex, mut now) = executor(PerturbConfig { fault: Some(FaultSpec::new(FaultKind::Push, at)), ..PerturbConfig::default() });
    let mcfg = MetricsConfig { fault: Some((FaultKind::Push, at)), ..MetricsConfig::default() };
    let (r, allocs) = expert_episode(&mut ex, &mut now, Task::PickPlace, 0, mcfg, at + 1.5);
    assert_eq!(allocs, 0, "the control path allocated");
    println!("push: {}", serde_json::to_string(&r).unwrap_or_default());
    let f = r.fault.as_ref().expect("fault outcome");
    assert!(r.stop_times_s.iter().all(|&t| t >= at), "no stop before the fault: {:?}", r.stop_times_s);
    assert!(f.ee_travel_to_stop_m > 0.0);
    assert_eq!(f.detected, r.stops > 0);
}

#[test]
fn harder_conditions_under_the_expert_are_deterministic_and_allocation_free() {
    let cfg = PerturbConfig {
        init_noise_rad: 0.05,
        object_shift_m: 0.08,
        actuator_lag_s: 0.010,
        fault: Some(FaultSpec::new(FaultKind::Slow, 0.5)),
    };
    let mcfg = MetricsConfig { fault: Some((FaultKind::Slow, 0.5)), ..MetricsConfig::default() };
    let run = || {
        let (mut ex, mut now) = executor(cfg);
        expert_episode(&mut ex, &mut now, Task::Push, 4, mcfg, 3.0)
    };
    let (a, allocs) = run();
    let (b, _) = run();
    assert_eq!(allocs, 0, "the control path allocated");
    assert_eq!(serde_json::to_string(&a).ok(), serde_json::to_string(&b).ok(), "two lockstep runs differ");
    assert_eq!(a.fault.as_ref().map(|f| f.kind.as_str()), Some("slow"));
    println!("slow + lag + noise + shift: {}", serde_json::to_string(&a).unwrap_or_default());
}
