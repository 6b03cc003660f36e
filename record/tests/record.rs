//! Demonstrations recorded through the executor mean what the executor does with them: replaying
//! a recorded episode's `action` stream as chunks, through a fresh executor on the same scene,
//! reproduces the episode (the same success, the EE path within a few millimetres), while the per-step recorder's
//! actions (relative to the measured pose, through a velocity-clamped tracker) do not.
use corridor::msg::{layout, ActionChunk, Observation};
use corridor_sim::episode::{EpisodeConfig, Frame, Runner};
use corridor_record::{ExecutorRecorder, RecordConfig};
use corridor_sim::{MujocoPlant, Task};

/// The executed row stream of a recording and, per frame, its position in it: consecutive
/// frames executing the same chunk row (the speed ramp from standstill) are one row.
fn row_stream(frames: &[Frame]) -> (Vec<[f64; 7]>, Vec<usize>) {
    let mut rows: Vec<[f64; 7]> = Vec::new();
    let mut at = Vec::with_capacity(frames.len());
    let mut last = None;
    for f in frames {
        if f.chunk_row.is_none() || f.chunk_row != last {
            rows.push(f.action);
        }
        last = f.chunk_row;
        at.push(rows.len() - 1);
    }
    (rows, at)
}

/// A "policy" that answers a request at frame `s` with `stream[at[s]..]` (past its end the last
/// row's gripper, no motion), planned Δp = Δpos.
fn replayer(stream: Vec<[f64; 7]>, at: Vec<usize>, first_seq: std::cell::Cell<Option<u64>>) -> impl FnMut(&Observation, &mut ActionChunk) -> bool {
    move |obs, c| {
        let s0 = *first_seq.get().get_or_insert(obs.seq);
        first_seq.set(Some(s0));
        let f = (obs.seq - s0) as usize;
        let s = at.get(f).copied().unwrap_or(stream.len());
        let t = 50;
        let last_grip = stream.last().map_or(-1.0, |r| r[layout::GRIPPER]);
        for i in 0..t {
            let row = stream.get(s + i).copied().unwrap_or([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, last_grip]);
            for (j, v) in row.iter().enumerate() {
                c.actions[i][j] = *v as f32;
            }
            for k in 0..3 {
                c.actions[i][layout::DP.start + k] = row[layout::DPOS.start + k] as f32;
            }
        }
        // Anchors: the planned Δp at three steps (the monitor re-selects its own steps).
        for (j, i) in [16usize, 33, 49].iter().enumerate() {
            c.anchors[j] = [c.actions[*i][7], c.actions[*i][8], c.actions[*i][9]];
        }
        c.t = t as u32;
        c.d = layout::D_MIN as u32;
        c.k = 3;
        c.step_period_ns = 50_000_000;
        true
    }
}

fn path(frames: &[Frame]) -> Vec<nalgebra::Vector3<f64>> {
    frames.iter().map(|f| f.state.arm.ee.pos).collect()
}

fn max_gap(a: &[nalgebra::Vector3<f64>], b: &[nalgebra::Vector3<f64>]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).fold(0.0, f64::max)
}

#[test]
fn replaying_executor_recorded_actions_reproduces_the_episode_and_step_recorded_ones_do_not() {
    // The executor's fixed-size workspaces are large for a debug build's default test stack.
    let h = std::thread::Builder::new().stack_size(64 << 20).spawn(replay_check).expect("thread");
    h.join().expect("replay check");
}

fn replay_check() {
    let task = Task::Push;
    let seed = 3;
    let cfg = RecordConfig { noise_drift: 0.0003, ..RecordConfig::default() };
    let mut rec = ExecutorRecorder::new(MujocoPlant::bundled().expect("bundled scene"), cfg.clone()).expect("recorder");
    let mut frames = Vec::new();
    let original = rec.run(task, seed, Some(&mut frames)).expect("episode");
    assert!(original.summary.success, "the expert succeeds on push seed {seed}");
    assert!(frames.len() > 40, "a real episode ({} frames)", frames.len());
    // Labels are commanded rows, the realized motion is its own column: they differ (extra-A
    // is not degenerate) yet agree on average (the arm did what it was told).
    let gap: f64 = frames.iter().map(|f| (nalgebra::Vector3::new(f.action[0], f.action[1], f.action[2]) - f.realized_delta).norm()).sum::<f64>() / frames.len() as f64;
    assert!(gap > 1e-5, "commanded Δpos and realized Δp are different columns (mean gap {gap})");
    assert!(frames.iter().all(|f| (nalgebra::Vector3::new(f.action[0], f.action[1], f.action[2]) - f.planned_delta).norm() < 1e-6), "planned Δp = executed Δpos");

    // Replay the executed stream through a fresh executor on the same scene.
    let (stream, at) = row_stream(&frames);
    assert!(stream.len() < frames.len(), "the start ramp stretches rows over frames");
    let mut replay = ExecutorRecorder::new(MujocoPlant::bundled().expect("bundled scene"), cfg.clone()).expect("recorder");
    let mut again = Vec::new();
    let r = replay.run_with(task, seed, Some(&mut again), &mut replayer(stream, at, std::cell::Cell::new(None))).expect("replay");
    let n = frames.len().min(again.len());
    let same = max_gap(&path(&frames[..n]), &path(&again[..n]));
    assert!(r.summary.success, "the replay succeeds too");
    // Not bit-exact: the executor's velocity at a waypoint looks one row ahead, and the row
    // after the last executed one of a chunk is the next chunk's first in the replay.
    assert!(same < 0.01, "replay follows the recorded EE path within 10 mm (worst {:.3} mm)", same * 1e3);

    // Non-vacuity: the per-step recorder's actions for the same scene, replayed the same way,
    // leave that episode's path by far more.
    let mut step = Runner::new(MujocoPlant::bundled().expect("bundled scene"), EpisodeConfig::default());
    let mut step_frames = Vec::new();
    let s = step.run(task, seed, Some(&mut step_frames)).expect("step episode");
    assert!(s.success);
    let step_stream: Vec<[f64; 7]> = step_frames.iter().map(|f| f.action).collect();
    let step_at: Vec<usize> = (0..step_stream.len()).collect();
    let mut replay = ExecutorRecorder::new(MujocoPlant::bundled().expect("bundled scene"), cfg).expect("recorder");
    let mut step_again = Vec::new();
    replay.run_with(task, seed, Some(&mut step_again), &mut replayer(step_stream, step_at, std::cell::Cell::new(None))).expect("replay");
    let n = step_frames.len().min(step_again.len());
    let off = max_gap(&path(&step_frames[..n]), &path(&step_again[..n]));
    assert!(off > 4.0 * same.max(1e-4), "per-step actions replayed through the executor leave their path: {:.2} mm vs {:.3} mm", off * 1e3, same * 1e3);
    eprintln!("replay: executor-recorded worst {:.4} mm, per-step-recorded worst {:.2} mm", same * 1e3, off * 1e3);
}

#[test]
fn a_settle_period_records_the_expert_crossing_the_success_radius_instead_of_stopping_at_its_edge() {
    let h = std::thread::Builder::new().stack_size(64 << 20).spawn(settle_check).expect("thread");
    h.join().expect("settle check");
}

fn settle_check() {
    let (task, seed) = (Task::Reach, 5);
    let mut cut = Vec::new();
    let base = RecordConfig { noise_drift: 0.0003, ..RecordConfig::default() };
    let a = ExecutorRecorder::new(MujocoPlant::bundled().expect("bundled scene"), base.clone()).expect("recorder").run(task, seed, Some(&mut cut)).expect("episode");
    let mut settled = Vec::new();
    let cfg = RecordConfig { settle_s: 1.0, ..base };
    let b = ExecutorRecorder::new(MujocoPlant::bundled().expect("bundled scene"), cfg).expect("recorder").run(task, seed, Some(&mut settled)).expect("episode");
    assert!(a.summary.success && b.summary.success, "the expert succeeds on reach seed {seed} either way");
    // One second at the chunk step rate (20 Hz) more, within a frame of rounding.
    let extra = settled.len() as i64 - cut.len() as i64;
    assert!((19..=21).contains(&extra), "settle adds ~20 frames ({} vs {})", settled.len(), cut.len());
    // Same scene, same noise, same executor: the common prefix is the same episode.
    let n = cut.len();
    assert!(max_gap(&path(&cut), &path(&settled[..n])) < 1e-9, "the settled recording starts as the cut one");
    let dist = |f: &Frame| (f.state.arm.ee.pos - f.state.goal).norm();
    let at_cut = dist(&cut[n - 1]);
    let at_end = dist(&settled[settled.len() - 1]);
    assert!(at_cut < 0.03, "the cut recording ends near the success radius ({:.1} mm)", at_cut * 1e3);
    assert!(at_end < 0.5 * at_cut, "the settled one goes on to the target: {:.1} mm at the end vs {:.1} mm at success", at_end * 1e3, at_cut * 1e3);
    // The frame where the cut recording ended is labelled with motion in the settled one.
    let step = |f: &Frame| nalgebra::Vector3::new(f.action[0], f.action[1], f.action[2]).norm();
    assert!(step(&settled[n]) > 1e-4, "motion on through the radius ({:.2} mm/step)", step(&settled[n]) * 1e3);
}

#[test]
fn a_takeover_episode_labels_only_the_experts_rows() {
    let h = std::thread::Builder::new().stack_size(64 << 20).spawn(takeover_check).expect("thread");
    h.join().expect("takeover check");
}

fn takeover_check() {
    let (task, seed) = (Task::Push, 4);
    // The "policy": a second, noise-free expert (its chunks are valid and get the arm going),
    // so the hand-over is visible only in the sequence numbers and the flag.
    let mut other = corridor_tasks::ChunkExpert::new(corridor_tasks::ChunkConfig::default());
    let mut asked = 0u32;
    let mut policy = |o: &Observation, c: &mut ActionChunk| {
        asked += 1;
        other.infer(o, c).is_ok()
    };
    let cfg = RecordConfig { noise_drift: 0.0003, ..RecordConfig::default() };
    let mut rec = ExecutorRecorder::new(MujocoPlant::bundled().expect("bundled scene"), cfg).expect("recorder");
    let mut frames = Vec::new();
    let switch_s = 2.0;
    let r = rec.run_takeover(task, seed, Some(&mut frames), &mut policy, switch_s).expect("episode");
    assert!(r.summary.success, "the expert finishes the episode");
    assert!(asked >= 2, "the policy answered the requests before the hand-over ({asked})");
    let first = frames.iter().position(|f| f.expert_label).expect("the expert took over");
    assert!(frames[first..].iter().all(|f| f.expert_label), "one hand-over: expert rows to the end");
    // The policy's rows run until the expert's first chunk is spliced in, after the switch time.
    let t_first = frames[first].timestamp;
    assert!(t_first >= switch_s && t_first < switch_s + 2.0, "hand-over at {t_first} s for a switch at {switch_s} s");
    let seq_of = |f: &Frame| f.chunk_row.map(|(s, _)| s);
    let last_policy = frames[..first].iter().filter_map(seq_of).max().expect("policy rows");
    assert!(frames[first..].iter().filter_map(seq_of).all(|s| s > last_policy), "expert chunks follow the policy's");
    // Non-vacuity: the plain recording of the same episode labels every frame.
    let mut plain = Vec::new();
    let mut rec = ExecutorRecorder::new(MujocoPlant::bundled().expect("bundled scene"), RecordConfig { noise_drift: 0.0003, ..RecordConfig::default() }).expect("recorder");
    rec.run(task, seed, Some(&mut plain)).expect("episode");
    assert!(plain.iter().all(|f| f.expert_label));
}
