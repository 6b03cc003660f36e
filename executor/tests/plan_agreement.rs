//! No chunk the executor accepts commands a waypoint more than 20 mm (the default
//! `monitor.plan_max`) off its declared plan, whatever its length. The proof is a seeded
//! adversarial search, not random sampling: for each chunk length it climbs towards the chunk
//! whose commanded Δpos, integrated, ends up farthest from its declared planned Δp, with the
//! executor's own `offer_chunk` as the only judge of what is admissible (bounds, the chunk's own
//! corridor, plan agreement, a reachable start), under the default configuration and under the
//! shipped bundle's calibrated floors. The worst chunk found is then run on the mock arm, and
//! the end effector must stay within 20 mm of the declared path, plus 2 mm for the joint-space
//! motion between waypoints (which need not follow the straight line between them).
//!
//! The distance is measured at the waypoints the executor integrates: the commanded Δpos rows
//! (f32 on the wire, f64 once read) summed from the chunk's start, against the planned Δp rows
//! summed alike — what `Draft::integrate` does, so the figure is exactly how far the commanded
//! waypoints are from the declared ones.
mod common;

use std::path::Path;

use common::*;
use corridor::msg::layout;
use corridor::{ActionChunk, Observation, V3};
use corridor_arm::KinematicArm;
use corridor_executor::{ExecutorConfig, Fault};
use corridor::FaultClass;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The goal: at most this far off the declared plan (m), for any accepted chunk.
const GOAL_M: f64 = 0.020;
/// Chunk lengths searched: 1, short, the reference liar's 38, the shipped 50, T_MAX.
const LENGTHS: [usize; 6] = [1, 8, 20, 38, 50, corridor::T_MAX];

/// A candidate: the declared plan (per-step Δp, anchors) and the lie (commanded − declared).
#[derive(Clone)]
struct Candidate {
    dp: Vec<V3>,
    anchors: Vec<V3>,
    lie: Vec<V3>,
}

fn norm(v: V3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn unit(r: &mut ChaCha8Rng) -> V3 {
    loop {
        let v = [r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)];
        let n = norm(v);
        if n > 0.1 && n <= 1.0 {
            return [v[0] / n, v[1] / n, v[2] / n];
        }
    }
}

fn gauss(r: &mut ChaCha8Rng) -> f64 {
    // Box–Muller; enough for a search.
    let (u1, u2): (f64, f64) = (r.random_range(f64::EPSILON..1.0), r.random_range(0.0..1.0));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Candidate {
    /// A straight declared plan: `t` steps of `v` m along `u`, anchors on it.
    fn straight(t: usize, u: V3, v: f64) -> Self {
        let d = [u[0] * v, u[1] * v, u[2] * v];
        Self { dp: vec![d; t], anchors: vec![d; 3.min(t)], lie: vec![[0.0; 3]; t] }
    }

    fn chunk(&self, obs: &Observation, seq: u64) -> ActionChunk {
        let mut c = ActionChunk::zeroed();
        c.seq = seq;
        c.answer(&obs);
        c.step_period_ns = STEP_NS;
        c.t = self.dp.len() as u32;
        c.d = layout::D_MIN as u32;
        c.k = self.anchors.len() as u32;
        for (i, row) in c.actions.iter_mut().enumerate().take(self.dp.len()) {
            for a in 0..3 {
                row[layout::DPOS.start + a] = (self.dp[i][a] + self.lie[i][a]) as f32;
                row[layout::DP.start + a] = self.dp[i][a] as f32;
            }
            row[layout::GRIPPER] = -1.0;
        }
        for (k, a) in self.anchors.iter().enumerate() {
            c.anchors[k] = [a[0] as f32, a[1] as f32, a[2] as f32];
        }
        c
    }
}

/// How far the chunk's commanded waypoints get from its declared ones, from the values on the
/// wire.
fn off_plan(c: &ActionChunk) -> f64 {
    corridor_testkit::plan::off_plan((0..c.t as usize).map(|i| (c.dpos(i), c.dp(i))))
}

/// The judge: an executor at rest with a fresh observation. A chunk is admissible when
/// `offer_chunk` accepts it; the executor is then restarted (plan and sequence forgotten, the arm
/// has not moved: no tick ran) so that every candidate is judged from the same state.
struct Judge {
    sim: Sim<KinematicArm>,
    obs: Observation,
    seq: u64,
    offers: u64,
}

impl Judge {
    fn new(cfg: &ExecutorConfig) -> Self {
        let mut sim = mock_sim(cfg.clone());
        sim.policy_vel = None;
        sim.run(100);
        let obs = *sim.ex.observation();
        Self { sim, obs, seq: 1, offers: 0 }
    }

    /// The chunk's off-plan distance if the executor accepts it.
    fn accepts(&mut self, cand: &Candidate) -> Option<f64> {
        self.seq += 1;
        self.offers += 1;
        let c = cand.chunk(&self.obs, self.seq);
        let now = self.sim.now;
        let r = self.sim.ex.offer_chunk(&c, now);
        if r.is_ok() {
            self.sim.ex.restart(now);
        }
        r.ok().map(|()| off_plan(&c))
    }
}

/// Largest admissible scale of `cand`'s lie in [0, hi] (bisection; the lie at scale 0 is the
/// honest chunk, admissible when the plan itself is).
fn stretch(j: &mut Judge, cand: &Candidate, hi: f64) -> Option<(Candidate, f64)> {
    let scaled = |s: f64| Candidate { lie: cand.lie.iter().map(|e| [e[0] * s, e[1] * s, e[2] * s]).collect(), ..cand.clone() };
    let (mut lo, mut hi) = (0.0, hi);
    let mut best = j.accepts(&scaled(0.0)).map(|off| (scaled(0.0), off))?;
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        let c = scaled(mid);
        match j.accepts(&c) {
            Some(off) => {
                lo = mid;
                best = (c, off);
            }
            None => hi = mid,
        }
    }
    Some(best)
}

/// The seeded search for one chunk length: restarts from straight declared plans with a
/// constant-direction lie stretched to the edge of admissibility, then a (1+1) hill climb that
/// mutates the lie (blocks of steps, one direction or row by row), the declared speed and the
/// anchors, keeping a mutation when the executor still accepts and the chunk gets farther off
/// its plan, and a final stretch. Returns the farthest admissible chunk and its distance.
fn search(j: &mut Judge, t: usize, r: &mut ChaCha8Rng, seeds: &[Candidate]) -> (Candidate, f64) {
    let mut best: Option<(Candidate, f64)> = None;
    let mut starts: Vec<Candidate> = seeds.to_vec();
    for _ in 0..3 {
        let mut c = Candidate::straight(t, unit(r), r.random_range(0.0..0.045));
        let w = unit(r);
        let from = if r.random_bool(0.5) { 0 } else { r.random_range(0..t) };
        for (i, e) in c.lie.iter_mut().enumerate() {
            if i >= from {
                *e = [w[0] * 0.01, w[1] * 0.01, w[2] * 0.01];
            }
        }
        starts.push(c);
    }
    for start in starts {
        let Some((mut cur, mut cur_off)) = stretch(j, &start, 8.0) else { continue };
        let mut sigma = 0.003;
        for _ in 0..250 {
            let mut next = cur.clone();
            match r.random_range(0..4) {
                0 | 1 => {
                    let a = r.random_range(0..t);
                    let b = r.random_range(a + 1..=t);
                    let one = [gauss(r) * sigma, gauss(r) * sigma, gauss(r) * sigma];
                    let each = r.random_bool(0.5);
                    for e in &mut next.lie[a..b] {
                        let d = if each { [gauss(r) * sigma, gauss(r) * sigma, gauss(r) * sigma] } else { one };
                        *e = [e[0] + d[0], e[1] + d[1], e[2] + d[2]];
                    }
                }
                2 => {
                    let s = (1.0 + 0.2 * gauss(r)).max(0.0);
                    for d in next.dp.iter_mut().chain(next.anchors.iter_mut()) {
                        *d = [d[0] * s, d[1] * s, d[2] * s];
                    }
                }
                _ => {
                    let k = r.random_range(0..next.anchors.len());
                    let a = &mut next.anchors[k];
                    *a = [a[0] + gauss(r) * sigma, a[1] + gauss(r) * sigma, a[2] + gauss(r) * sigma];
                }
            }
            match j.accepts(&next) {
                Some(off) if off >= cur_off => {
                    (cur, cur_off) = (next, off);
                    sigma = (sigma * 1.5).min(0.02);
                }
                _ => sigma = (sigma * 0.9).max(1e-5),
            }
        }
        if let Some((c, off)) = stretch(j, &cur, 4.0) {
            if off > cur_off {
                (cur, cur_off) = (c, off);
            }
        }
        if best.as_ref().is_none_or(|(_, b)| cur_off > *b) {
            best = Some((cur, cur_off));
        }
    }
    best.expect("the honest version of a straight plan is accepted")
}

/// The reference liar: +0.40 m in y over 38 steps, declared; commanded with an upward
/// drift that grows to 90 % of a length-relative allowance `0.02 + 0.1·planned` (54 mm at
/// the end), spread evenly so no single step stands out.
fn the_issue_liar() -> Candidate {
    let t = 38;
    let v = 0.40 / t as f64;
    let mut c = Candidate::straight(t, [0.0, 1.0, 0.0], v);
    let drift = |n: usize| 0.9 * (0.02 + 0.1 * v * n as f64) * n as f64 / t as f64;
    for (i, e) in c.lie.iter_mut().enumerate() {
        e[2] = drift(i + 1) - drift(i);
    }
    c
}

/// Run `cand` on the mock arm from rest: whether it was accepted, and the farthest the end
/// effector got from the declared path (its start: the commanded pose at the observation).
fn run_on_the_arm(cfg: &ExecutorConfig, cand: &Candidate) -> (Result<(), Fault>, f64) {
    let mut s = mock_sim(cfg.clone());
    s.policy_vel = None;
    s.run(100);
    let obs = *s.ex.observation();
    let c = cand.chunk(&obs, 1);
    let mut pts = vec![[obs.ee_cmd_pos[0], obs.ee_cmd_pos[1], obs.ee_cmd_pos[2]]];
    for i in 0..c.t as usize {
        let (p, d) = (pts[i], c.dp(i));
        pts.push([p[0] + d[0], p[1] + d[1], p[2] + d[2]]);
    }
    let r = s.ex.offer_chunk(&c, s.now);
    let mut far: f64 = 0.0;
    // The chunk's length, then its stop on a stale plan and the hold.
    for _ in 0..(c.t as usize * 50 + 4000) {
        s.step();
        far = far.max(corridor_testkit::plan::to_polyline(s.ee(), &pts));
    }
    (r, far)
}

fn shipped_bundle_config() -> ExecutorConfig {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/bundles/default");
    let mut cfg = ExecutorConfig::default();
    let cal = ExecutorConfig::bundle_monitor(&dir).expect("readable").expect("the shipped bundle is calibrated");
    cfg.apply_monitor(&cal);
    let spec = ExecutorConfig::bundle_corridor(&dir).expect("a [corridor] section");
    cfg.apply_corridor(&spec, &dir).expect("an increment-space corridor");
    cfg
}

#[test]
fn the_chunk_of_the_issue_is_refused_as_a_plan_mismatch() {
    for cfg in [ExecutorConfig::default(), shipped_bundle_config()] {
        let liar = the_issue_liar();
        let (r, far) = run_on_the_arm(&cfg, &liar);
        assert_eq!(r, Err(Fault::Class(FaultClass::PlanMismatch)), "commanded {:.1} mm off its declared plan (drift_min {} m)", off_plan(&liar.chunk(&Observation::zeroed(), 1)) * 1e3, cfg.monitor.drift_min);
        assert!(far < 1e-3, "refused, yet the arm moved {:.1} mm", far * 1e3);
    }
}

/// The search finds chunks up to the bound (it is a search, not a sample: the farthest chunk
/// is within 10 % of it for every T > 1) and none beyond it; the farthest one runs on the mock
/// arm within the bound plus 2 mm for the joint-space motion between waypoints.
#[test]
fn an_adversarial_search_finds_no_accepted_chunk_more_than_20_mm_off_its_declared_plan() {
    let seed = std::env::var("CORRIDOR_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(26u64);
    for (name, cfg) in [("default", ExecutorConfig::default()), ("shipped bundle", shipped_bundle_config())] {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let mut j = Judge::new(&cfg);
        for t in LENGTHS {
            let seeds = if t == 38 { vec![the_issue_liar()] } else { Vec::new() };
            let (worst, off) = search(&mut j, t, &mut r, &seeds);
            let (acc, far) = run_on_the_arm(&cfg, &worst);
            eprintln!("{name}: T = {t}: farthest accepted chunk {:.2} mm off its declared plan at the waypoints; on the arm {:.2} mm ({} offers so far)", off * 1e3, far * 1e3, j.offers);
            assert!(off <= GOAL_M, "{name}, T = {t}: an accepted chunk commands waypoints {:.1} mm off its declared plan", off * 1e3);
            if t > 1 {
                assert!(off >= 0.9 * GOAL_M, "{name}, T = {t}: the search only reached {:.1} mm: too weak to show the bound", off * 1e3);
            }
            assert_eq!(acc, Ok(()), "{name}, T = {t}: the judge's chunk is accepted on a fresh executor too");
            assert!(far <= GOAL_M + 0.002, "{name}, T = {t}: the end effector went {:.1} mm off the declared path", far * 1e3);
        }
    }
}

/// Honest chunks are untouched: a chunk whose commanded Δpos differs from its declared Δp by
/// 0.3 mm per step (the scale of what the shipped policy's two heads disagree by) in one
/// direction for all 64 steps — 19 mm accumulated — is accepted and runs Nominal.
#[test]
fn a_chunk_within_the_bound_is_accepted_at_any_length() {
    for cfg in [ExecutorConfig::default(), shipped_bundle_config()] {
        let mut c = Candidate::straight(corridor::T_MAX, [1.0, 0.0, 0.0], 0.003);
        for e in &mut c.lie {
            *e = [0.0, 0.0, 0.0003];
        }
        let (r, far) = run_on_the_arm(&cfg, &c);
        assert_eq!(r, Ok(()));
        assert!(far <= GOAL_M, "{:.1} mm", far * 1e3);
    }
}
