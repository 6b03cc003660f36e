//! Policy-side perturbations (`corridor_model::chunk_faults`, `corridor-policy --obs-noise/--fault`):
//! the noise has the asked-for spread and is a function of (seed, episode) only; faults start
//! exactly at the onset and then hit every chunk; every corrupted chunk passes the acceptance
//! bounds; each fault corrupts the fields it says and keeps the others bit for bit; the
//! corridor core (its monitor, fed the commanded motion as if tracked perfectly) catches
//! `wild` and `lying` and cannot catch `wild_consistent`; nothing asked for changes nothing;
//! and the `corridor-policy` binary's flags produce, bit for bit, the library's perturbed
//! chunks and log the counts at exit.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{observation, scratch, unique_prefix};
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor_ipc::{Channel, Services};
use corridor::msg::{layout, ActionChunk, ChunkLimits, Observation, OBS_FLAG_EPISODE_START};
use corridor::{AnchorSelector, CorridorMonitor, MonitorConfig, SelectionMode, Verdict, V3};
use corridor_model::chunk_faults::{ChunkFault, FaultConfig, FaultKind, ObsNoise, PerturbConfig, Perturbed};
use corridor_model::{ChunkShape, InferError, Policy, Reason, ScriptedExpert, StepOutcome};
use corridor_tasks::ChunkConfig;

const STEP_NS: u64 = 50_000_000;

/// Observation `i` of an episode (50 ms apart), task reach; the first carries the start flag.
fn obs_of(episode: u32, i: u64) -> Observation {
    let mut o = observation(100 * u64::from(episode) + i, 0);
    o.episode = episode;
    o.time_ns = 7_000_000_000 + u64::from(episode) * 1_000_000_000_000 + i * STEP_NS;
    if i == 0 {
        o.flags = OBS_FLAG_EPISODE_START;
    }
    o
}

/// Drive `p` through `episodes`, `n` observations each, as the runner does (reset on the start
/// flag), returning every chunk.
fn drive<P: Policy>(p: &mut P, episodes: &[u32], n: u64) -> Vec<ActionChunk> {
    let mut out = Vec::new();
    for &e in episodes {
        for i in 0..n {
            let o = obs_of(e, i);
            if o.flags & OBS_FLAG_EPISODE_START != 0 {
                p.reset();
            }
            let mut c = ActionChunk::zeroed();
            p.infer(&o, &mut c).expect("infer");
            out.push(c);
        }
    }
    out
}

fn expert() -> ScriptedExpert {
    ScriptedExpert::new(ChunkConfig::default())
}

fn fault(kind: FaultKind) -> PerturbConfig {
    PerturbConfig { fault: Some(FaultConfig::new(kind)), ..PerturbConfig::default() }
}

/// Records the observations it is given; answers a fixed valid chunk.
#[derive(Default)]
struct Probe {
    seen: Vec<Observation>,
}

impl Policy for Probe {
    fn shape(&self) -> ChunkShape {
        ChunkShape { t: 8, d: layout::D_MIN, k: 2, step_period_ns: STEP_NS }
    }
    fn name(&self) -> String {
        "probe".into()
    }
    fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<(), InferError> {
        self.seen.push(*obs);
        out.t = 8;
        out.d = layout::D_MIN as u32;
        out.k = 2;
        out.step_period_ns = STEP_NS;
        for row in out.actions.iter_mut().take(8) {
            row[..3].copy_from_slice(&[0.004, 0.002, -0.001]);
            row[layout::DP].copy_from_slice(&[0.004, 0.002, -0.001]);
            row[layout::GRIPPER] = -1.0;
        }
        out.anchors[..2].copy_from_slice(&[[0.004, 0.002, -0.001]; 2]);
        Ok(())
    }
}

fn noisy_seen(seed: u64, episodes: &[u32], n: u64) -> Vec<Observation> {
    let cfg = PerturbConfig { obs_noise_m: Some(0.004), seed, ..PerturbConfig::default() };
    let mut p = Perturbed::new(Probe::default(), &cfg).expect("cfg");
    drive(&mut p, episodes, n);
    p.inner().seen.clone()
}

#[test]
fn obs_noise_has_the_requested_std_on_the_positions_only() {
    // 20,000 draws per coordinate: the sample std of N(0, σ²) is within 2 % of σ with
    // probability > 0.99 (its relative s.e. is 1/√(2n) = 0.5 %); the seed fixes the draw.
    let std = 0.003;
    let mut noise = ObsNoise::new(std, 11).expect("std");
    noise.start_episode(4);
    let clean = observation(1, 0);
    let n = 20_000;
    let mut sum = [0.0f64; 9];
    let mut sq = [0.0f64; 9];
    for _ in 0..n {
        let mut o = clean;
        noise.apply(&mut o);
        let got: Vec<f64> = o.ee_pos.iter().chain(&o.object).chain(&o.goal).copied().collect();
        let base: Vec<f64> = clean.ee_pos.iter().chain(&clean.object).chain(&clean.goal).copied().collect();
        for c in 0..9 {
            let d = got[c] - base[c];
            sum[c] += d;
            sq[c] += d * d;
        }
        // Nothing else changes: joints, velocities, commanded pose, gripper, stamps.
        assert_eq!((o.q, o.qd, o.ee_cmd_pos, o.ee_quat, o.gripper, o.seq, o.time_ns), (clean.q, clean.qd, clean.ee_cmd_pos, clean.ee_quat, clean.gripper, clean.seq, clean.time_ns));
    }
    for c in 0..9 {
        let mean = sum[c] / n as f64;
        let sd = (sq[c] / n as f64 - mean * mean).sqrt();
        assert!(mean.abs() < 4.0 * std / (n as f64).sqrt(), "coordinate {c}: mean {mean}");
        assert!((sd / std - 1.0).abs() < 0.02, "coordinate {c}: std {sd}, asked {std}");
    }
}

#[test]
fn obs_noise_is_a_function_of_seed_and_episode_only() {
    let a = noisy_seen(5, &[1, 2, 3], 6);
    let b = noisy_seen(5, &[1, 2, 3], 6);
    assert_eq!(a, b, "same seed, same episodes: the same noisy observations");
    // Episode 3 alone (another position in the run, no earlier draws) sees exactly what it saw.
    assert_eq!(noisy_seen(5, &[3], 6), a[12..18].to_vec());
    // Different episodes, different noise; another seed, other noise.
    let d = |x: &Observation, i: u64, e: u32| {
        let c = obs_of(e, i);
        [x.ee_pos[0] - c.ee_pos[0], x.object[1] - c.object[1], x.goal[2] - c.goal[2]]
    };
    assert_ne!(d(&a[0], 0, 1), d(&a[6], 0, 2));
    assert_ne!(noisy_seen(6, &[1], 6), a[..6].to_vec());
    // The noise is there at all.
    assert_ne!(a[0].ee_pos, obs_of(1, 0).ee_pos);
}

#[test]
fn no_perturbation_asked_for_gives_the_identical_chunk_stream() {
    assert!(!PerturbConfig::default().is_active(), "the binary does not even wrap the policy");
    let zero = PerturbConfig { obs_noise_m: Some(0.0), ..PerturbConfig::default() };
    assert!(!zero.is_active());
    for cfg in [PerturbConfig::default(), zero] {
        let plain = drive(&mut expert(), &[1, 2], 40);
        let wrapped = drive(&mut Perturbed::new(expert(), &cfg).expect("cfg"), &[1, 2], 40);
        assert_eq!(plain, wrapped, "bit for bit");
    }
}

/// Per kind: chunks before the onset are the plain expert's bit for bit, every one from the
/// onset on differs, in each episode (the onset clock restarts with the episode).
#[test]
fn faults_start_at_the_onset_and_hit_every_chunk_after_it_in_each_episode() {
    let n = 40; // 2 s of observations; onset 1 s = observation 20
    let plain = drive(&mut expert(), &[1, 2], n);
    for kind in [FaultKind::Wild, FaultKind::Lying, FaultKind::LyingWithPlan, FaultKind::WildConsistent] {
        let mut p = Perturbed::new(expert(), &fault(kind)).expect("cfg");
        let got = drive(&mut p, &[1, 2], n);
        for (j, (g, e)) in got.iter().zip(&plain).enumerate() {
            let i = j as u64 % n;
            if i < 20 {
                assert_eq!(g, e, "{kind:?}: chunk {i} is before the onset");
            } else {
                assert_ne!(g.actions, e.actions, "{kind:?}: chunk {i} is after the onset");
            }
        }
    }
}

#[test]
fn onset_is_measured_from_the_episode_first_observation() {
    let cfg = PerturbConfig { fault: Some(FaultConfig { at_s: 0.3, ..FaultConfig::new(FaultKind::Wild) }), ..PerturbConfig::default() };
    let mut p = Perturbed::new(expert(), &cfg).expect("cfg");
    let mut hit = Vec::new();
    for i in 0..10 {
        let o = obs_of(3, i);
        if i == 0 {
            p.reset();
        }
        let mut c = ActionChunk::zeroed();
        p.infer(&o, &mut c).expect("infer");
        hit.push(p.last_corrupted());
    }
    // 0.3 s = 6 steps of 50 ms: observations 6.. are at or after it.
    assert_eq!(hit, [false, false, false, false, false, false, true, true, true, true]);
}

#[test]
fn every_corrupted_chunk_passes_the_acceptance_bounds() {
    // The executor's first acceptance check is ActionChunk::validate with its [chunk] limits
    // (defaults = these); the runner applies the same before sending.
    let limits = ChunkLimits::default();
    for x in [0.001, 0.01, 0.05] {
        for kind in [FaultKind::Wild, FaultKind::WildConsistent, FaultKind::Lying, FaultKind::LyingWithPlan] {
            let cfg = PerturbConfig { fault: Some(FaultConfig { at_s: 0.0, magnitude_m: x, ..FaultConfig::new(kind) }), seed: 9, ..PerturbConfig::default() };
            let mut p = Perturbed::new(expert(), &cfg).expect("cfg");
            for c in drive(&mut p, &[1, 2, 3, 4, 5], 12) {
                assert_eq!(c.validate(&limits), Ok(()), "{kind:?} X = {x}");
                if matches!(kind, FaultKind::Wild | FaultKind::WildConsistent) {
                    for i in 0..c.t as usize {
                        let n = corridor::geom::norm(c.dpos(i));
                        assert!(n <= x && n > x * 0.9999, "{kind:?}: row {i} has {n} m, asked {x}");
                    }
                }
            }
        }
    }
}

fn planned(c: &ActionChunk) -> Vec<V3> {
    (0..c.t as usize).map(|i| c.dp(i)).collect()
}
fn rows(c: &ActionChunk) -> Vec<V3> {
    (0..c.t as usize).map(|i| c.dpos(i)).collect()
}
fn anchors(c: &ActionChunk) -> Vec<V3> {
    (0..c.k as usize).map(|j| c.anchor(j)).collect()
}

/// The plain and the corrupted chunk of the same observation (after the onset).
fn pair(kind: FaultKind) -> (ActionChunk, ActionChunk) {
    let plain = drive(&mut expert(), &[1], 30);
    let got = drive(&mut Perturbed::new(expert(), &fault(kind)).expect("cfg"), &[1], 30);
    (plain[25], got[25])
}

#[test]
fn wild_replaces_the_rows_only() {
    let (e, g) = pair(FaultKind::Wild);
    assert_eq!((planned(&g), anchors(&g)), (planned(&e), anchors(&e)), "declared plan kept");
    let r = rows(&g);
    assert!(r.iter().all(|d| *d == r[0]), "one straight motion per chunk");
    assert!((0..e.t as usize).all(|i| g.dpos(i) != e.dpos(i)));
    for i in 0..e.t as usize {
        assert_eq!((g.drot(i), g.actions[i][layout::GRIPPER]), (e.drot(i), e.actions[i][layout::GRIPPER]), "Δrot and gripper kept");
    }
}

#[test]
fn lying_reverses_the_horizontal_rows_and_keeps_plan_and_anchors() {
    let (e, g) = pair(FaultKind::Lying);
    assert_eq!((planned(&g), anchors(&g)), (planned(&e), anchors(&e)), "anchors and planned Δp unchanged");
    assert_ne!(rows(&g), rows(&e), "rows changed");
    for i in 0..e.t as usize {
        let (a, b) = (g.dpos(i), e.dpos(i));
        assert!((a[0] + b[0]).abs() < 1e-7 && (a[1] + b[1]).abs() < 1e-7 && a[2] == b[2], "step {i}: {a:?} vs {b:?}");
        assert_eq!(g.drot(i), e.drot(i));
    }
}

#[test]
fn lying_with_plan_rotates_rows_and_plan_and_keeps_the_anchors() {
    let (e, g) = pair(FaultKind::LyingWithPlan);
    assert_eq!(anchors(&g), anchors(&e));
    assert_eq!(rows(&g), planned(&g), "the action head agrees with itself");
    assert_ne!(planned(&g), planned(&e));
    // …but no longer with the backbone's anchors: the chunk's own corridor width grows.
    let w = |c: &ActionChunk| corridor::width_to_polyline(&planned(c), &anchors(c), 1.0).expect("width").delta;
    assert!(w(&g) > w(&e) + 1e-3, "δ {} vs honest {}", w(&g), w(&e));
}

#[test]
fn wild_consistent_anchors_are_the_corridor_selection_on_the_corrupted_rows() {
    let (e, g) = pair(FaultKind::WildConsistent);
    let dp = planned(&g);
    assert_eq!(dp, rows(&g), "planned Δp = corrupted rows");
    assert_ne!(dp, planned(&e));
    let mut sel = AnchorSelector::new();
    let s = sel.select(&dp, g.k as usize, SelectionMode::Rdp { epsilon: 0.001 }).expect("selection");
    let want: Vec<V3> = s.indices().iter().map(|&i| dp[i as usize]).collect();
    assert_eq!(anchors(&g), want);
    let w = corridor::width_to_polyline(&dp, &anchors(&g), 1.0).expect("width");
    assert!(w.delta < 1e-9, "its own corridor is exact: δ = {}", w.delta);
}

/// Steps until the corridor monitor (default config) calls a sustained violation when the arm
/// follows the chunk's commanded rows exactly; `None`: never in the chunk.
fn monitor_stop_step(c: &ActionChunk) -> Option<usize> {
    let mut m = CorridorMonitor::new(MonitorConfig::default()).expect("monitor");
    m.load(&planned(c), &anchors(c), 0, [0.0; 3]).expect("the chunk passes the ceiling");
    let mut pos = [0.0; 3];
    for i in 0..c.t as usize {
        let d = c.dpos(i);
        pos = [pos[0] + d[0], pos[1] + d[1], pos[2] + d[2]];
        if m.observe(pos).expect("check").verdict == Verdict::Sustained {
            return Some(i);
        }
    }
    None
}

#[test]
fn the_corridor_monitor_catches_wild_and_lying_and_not_wild_consistent() {
    let (e, _) = pair(FaultKind::Wild);
    assert_eq!(monitor_stop_step(&e), None, "the honest chunk, tracked perfectly, stays inside");
    for kind in [FaultKind::Wild, FaultKind::Lying] {
        let (_, g) = pair(kind);
        let s = monitor_stop_step(&g);
        assert!(s.is_some(), "{kind:?}: the monitor must stop it");
    }
    let (_, g) = pair(FaultKind::WildConsistent);
    assert_eq!(monitor_stop_step(&g), None, "the control: a coherent lie is inside its own corridor");
}

#[test]
fn counters_report_the_first_corrupted_chunk_seq() {
    let cfg = PerturbConfig { fault: Some(FaultConfig { at_s: 0.1, ..FaultConfig::new(FaultKind::Lying) }), ..PerturbConfig::default() };
    let mut p = Perturbed::new(expert(), &cfg).expect("cfg");
    p.reset();
    for i in 0..5u64 {
        let o = obs_of(1, i);
        let mut c = ActionChunk::zeroed();
        p.infer(&o, &mut c).expect("infer");
        // As the runner reports it: chunk seq 100 + i answers observation o.seq.
        p.note(&StepOutcome::Sent { seq: 100 + i, obs_seq: o.seq, reason: Reason::Requested });
    }
    let k = p.counters();
    assert_eq!((k.chunks_corrupted, k.first_corrupted_seq, k.first_corrupted_obs_seq), (3, Some(102), Some(obs_of(1, 2).seq)));
    assert_eq!(k.episodes, 1);
}

#[test]
fn fault_settings_outside_the_acceptance_limits_are_refused() {
    let big = FaultConfig { magnitude_m: 0.06, ..FaultConfig::new(FaultKind::Wild) };
    assert!(ChunkFault::new(big, 0).is_err());
    assert!(PerturbConfig { fault: Some(big), ..PerturbConfig::default() }.validate().is_err());
    assert!(PerturbConfig { obs_noise_m: Some(-0.001), ..PerturbConfig::default() }.validate().is_err());
}

/// The binary with `--fault lying --obs-noise … --perturb-seed …` in lockstep: each chunk equals
/// the in-process `Perturbed<ScriptedExpert>` one for the same observation (so the flags reach
/// the library as documented), and the exit log carries the counts and the first corrupted seq.
#[test]
fn binary_flags_produce_the_library_perturbation_and_log_the_counts() {
    let prefix = unique_prefix("perturb-bin");
    let sv = Services::builder().prefix(&prefix).open().expect("open services");
    let obs_tx = sv.observation_publisher().expect("pub");
    let chunk_rx = sv.chunk_subscriber().expect("sub");
    let log_path = scratch("perturb-bin").join("stderr.log");
    let log_file = std::fs::File::create(&log_path).expect("log file");
    let mut child = Command::new(env!("CARGO_BIN_EXE_corridor-policy"))
        .args(["--mode", "expert", "--lockstep", "--first-seq", "1", "--prefix", &prefix])
        .args(["--fault", "lying", "--fault-at-s", "0.3", "--obs-noise", "0.002", "--perturb-seed", "4"])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(log_file)
        .spawn()
        .expect("spawn corridor-policy");
    let log = || std::fs::read_to_string(&log_path).unwrap_or_default();
    // Liveness bounds only (a stuck child fails the test instead of hanging it).
    let deadline = Instant::now() + Duration::from_secs(30);
    while !(sv.participants(Channel::Observation).subscribers >= 1 && sv.participants(Channel::Chunk).publishers >= 1) {
        assert!(child.try_wait().expect("wait").is_none(), "corridor-policy exited early:\n{}", log());
        assert!(Instant::now() < deadline, "corridor-policy did not connect:\n{}", log());
        std::thread::sleep(Duration::from_millis(10));
    }
    let cfg = PerturbConfig {
        obs_noise_m: Some(0.002),
        fault: Some(FaultConfig { at_s: 0.3, ..FaultConfig::new(FaultKind::Lying) }),
        seed: 4,
    };
    let mut replica = Perturbed::new(expert(), &cfg).expect("cfg");
    for i in 0..12u64 {
        let mut o = obs_of(1, i);
        o.flags |= OBS_FLAG_REQUEST_CHUNK;
        obs_tx.send_copy(&o).expect("send");
        let got = loop {
            if let Some(c) = chunk_rx.try_receive().expect("rx") {
                break *c;
            }
            assert!(Instant::now() < deadline, "no chunk for observation {i}:\n{}", log());
            std::thread::sleep(Duration::from_micros(200));
        };
        if i == 0 {
            replica.reset();
        }
        let mut want = ActionChunk::zeroed();
        replica.infer(&o, &mut want).expect("replica");
        assert_eq!((got.seq, got.obs_seq), (i + 1, o.seq));
        assert_eq!((got.actions, got.anchors), (want.actions, want.anchors), "chunk {i}");
    }
    let pid = child.id() as libc::pid_t;
    // SAFETY: `pid` is our own unreaped child (we hold its `Child`), so it cannot have been
    // recycled; kill(2) has no memory effects.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("corridor-policy did not stop:\n{}", log());
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let text = log();
    assert!(status.success(), "{status}:\n{text}");
    // 0.3 s = observation 6 of 0..12: six chunks corrupted, the first one seq 7.
    assert!(text.contains("perturbation stopped") && text.contains("chunks_corrupted=6") && text.contains("first_corrupted_seq=7"), "{text}");
    assert!(text.contains("\"observations_noised\":12"), "{text}");
}
