//! Expert success, episode determinism and the dataset round trip.
//!
//! The full 100-episodes-per-task figure comes from
//! `cargo run --release -p corridor-record --bin sim-bridge -- eval -n 100` (docs/performance.md); here a
//! smaller seeded count keeps `cargo test` fast in debug builds.
use corridor_record::dataset::DatasetWriter;
use corridor_sim::episode::{episode_seed, EpisodeConfig, Frame, Runner};
use corridor_sim::{KinematicPlant, MujocoPlant, Plant, Task};

const N: u64 = 10;

fn success_rate<P: Plant>(runner: &mut Runner<P>, task: Task) -> (u64, u64) {
    let mut ok = 0;
    for i in 0..N {
        let s = runner.run(task, episode_seed(0, task, i), None).expect("episode runs");
        ok += u64::from(s.success);
    }
    (ok, N)
}

fn assert_rate(name: &str, task: Task, (ok, n): (u64, u64)) {
    // ≥ 95 %, rounded up: all of 10.
    let need = (0.95 * n as f64).ceil() as u64;
    assert!(ok >= need, "{name} {task}: {ok}/{n} successes, need {need}");
}

#[test]
fn mujoco_expert_reach() {
    let mut r = Runner::new(MujocoPlant::bundled().expect("bundled"), EpisodeConfig::default());
    assert_rate("mujoco", Task::Reach, success_rate(&mut r, Task::Reach));
}

#[test]
fn mujoco_expert_push() {
    let mut r = Runner::new(MujocoPlant::bundled().expect("bundled"), EpisodeConfig::default());
    assert_rate("mujoco", Task::Push, success_rate(&mut r, Task::Push));
}

#[test]
fn mujoco_expert_pick_place() {
    let mut r = Runner::new(MujocoPlant::bundled().expect("bundled"), EpisodeConfig::default());
    assert_rate("mujoco", Task::PickPlace, success_rate(&mut r, Task::PickPlace));
}

#[test]
fn mock_expert_all_tasks() {
    let mut r = Runner::new(KinematicPlant::default(), EpisodeConfig::default());
    for task in Task::ALL {
        assert_rate("mock", task, success_rate(&mut r, task));
    }
}

fn frame_bits(f: &[Frame]) -> Vec<u64> {
    let mut v = Vec::new();
    for fr in f {
        v.extend(fr.action.iter().map(|x| x.to_bits()));
        v.extend(fr.ee_delta.iter().chain(fr.realized_delta.iter()).map(|x| x.to_bits()));
        v.extend(fr.state.arm.q.iter().chain(&fr.state.arm.qd).chain(fr.state.object.pos.iter()).map(|x| x.to_bits()));
    }
    v
}

#[test]
fn episodes_are_bit_deterministic() {
    let mut a = Runner::new(MujocoPlant::bundled().expect("bundled"), EpisodeConfig::default());
    let mut b = Runner::new(MujocoPlant::bundled().expect("bundled"), EpisodeConfig::default());
    let (mut fa, mut fb, mut fc) = (Vec::new(), Vec::new(), Vec::new());
    let sa = a.run(Task::PickPlace, 42, Some(&mut fa)).expect("runs");
    let _ = a.run(Task::Push, 43, None).expect("runs");
    let sb = b.run(Task::PickPlace, 42, Some(&mut fb)).expect("runs");
    let sc = a.run(Task::PickPlace, 42, Some(&mut fc)).expect("runs");
    assert_eq!(sa, sb);
    assert_eq!(sa, sc);
    assert!(!fa.is_empty());
    assert_eq!(frame_bits(&fa), frame_bits(&fb), "fresh plants, same seed: different trajectories");
    assert_eq!(frame_bits(&fa), frame_bits(&fc), "reused plant, same seed: different trajectories");
    // Frame bookkeeping: the delta of frame k+1 is the realized delta of frame k.
    for k in 0..fa.len() - 1 {
        assert_eq!(fa[k].realized_delta, fa[k + 1].ee_delta);
        assert_eq!(fa[k].frame_index, k);
    }
    // Noise makes different seeds differ.
    let mut fd = Vec::new();
    let _ = b.run(Task::PickPlace, 7, Some(&mut fd)).expect("runs");
    assert_ne!(frame_bits(&fa), frame_bits(&fd));
}

#[test]
fn dataset_round_trip() {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let dir = std::env::temp_dir().join(format!("sim_bridge_ds_{}", std::process::id()));
    let mut w = DatasetWriter::create(&dir).expect("create");
    let mut r = Runner::new(KinematicPlant::default(), EpisodeConfig::default());
    let mut total = 0;
    for (e, task) in Task::ALL.into_iter().enumerate() {
        let mut frames = Vec::new();
        let s = r.run(task, e as u64, Some(&mut frames)).expect("runs");
        total += frames.len();
        w.add_episode(e, &s, &frames).expect("adds");
    }
    assert_eq!(w.rows(), total);
    let path = w.finish().expect("finishes");
    let reader = SerializedFileReader::new(std::fs::File::open(&path).expect("open")).expect("parquet");
    let meta = reader.metadata();
    assert_eq!(meta.file_metadata().num_rows() as usize, total);
    let cols: Vec<String> = meta.file_metadata().schema_descr().columns().iter().map(|c| c.path().string()).collect();
    for want in ["observation.state", "action", "observation.ee_delta_pos", "task_index", "episode_index", "frame_index", "timestamp", "episode_success"] {
        assert!(cols.iter().any(|c| c.starts_with(want)), "missing column {want}: {cols:?}");
    }
    // Python reads it in one line, when the project's venv is there.
    let py = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    if py.exists() {
        let code = format!(
            "import pyarrow.parquet as pq; t = pq.read_table({:?}); assert t.num_rows == {total}; \
             a = t.column('action').to_pylist(); assert len(a[0]) == 7; \
             assert len(t.column('observation.state')[0]) == 8; print(t.num_rows)",
            path.display().to_string()
        );
        let out = std::process::Command::new(&py).args(["-c", &code]).output().expect("python runs");
        assert!(out.status.success(), "pyarrow failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
