//! Physics step and IK per control tick on the bundled arm.
//!
//! `cargo bench -p corridor-sim --bench step_ik`. First prints median/p99 over individually
//! timed ticks (criterion reports means and confidence intervals, not tails), then runs the
//! criterion benchmarks.
use std::hint::black_box;
use std::time::Instant;

use criterion::{criterion_group, Criterion};
use nalgebra::Vector3;
use corridor_executor::stats::Histogram;
use corridor_sim::{CartesianTracker, Ik, MjKinematics, MujocoPlant, Plant, Robot, PlantState, Pose, Task, TrackerConfig};

struct Rig {
    plant: MujocoPlant,
    tracker: CartesianTracker<MjKinematics>,
    state: PlantState,
    base: Pose,
    k: usize,
}

impl Rig {
    fn new() -> Self {
        let mut plant = MujocoPlant::bundled().expect("bundled model");
        let scene = plant.reset(Task::Reach, 1).expect("scene");
        let tracker = CartesianTracker::new(plant.mj_kinematics(), Ik::panda(), TrackerConfig::default(), plant.timestep(), &scene.q0);
        let mut state = PlantState::default();
        plant.read_world(&mut state);
        let base = state.arm.ee;
        Self { plant, tracker, state, base, k: 0 }
    }

    /// A new chunk-step target every 50 ticks: a 10 cm circle at 20 Hz steps.
    fn maybe_retarget(&mut self) {
        if self.k.is_multiple_of(50) {
            let ph = self.k as f64 * 1e-3;
            let t = Pose { pos: self.base.pos + Vector3::new(0.1 * ph.cos() - 0.1, 0.1 * ph.sin(), 0.0), rot: self.base.rot };
            self.tracker.set_target(&t);
        }
        self.k += 1;
    }

    fn ik(&mut self) -> [f64; 7] {
        self.maybe_retarget();
        *self.tracker.tick()
    }

    fn step(&mut self, q: &[f64; 7]) {
        self.plant.write_joint_targets(q).expect("valid");
        self.plant.step();
        self.plant.read_world(&mut self.state);
    }
}

/// The project's one latency estimator (HDR histogram), as the executor reports its ticks.
fn percentiles(name: &str, h: &Histogram) {
    let p = |f: f64| h.quantile(f) as f64 / 1000.0;
    println!("{name:<14} median {:>6.2} us   p99 {:>6.2} us   max {:>7.2} us   (n = {})", p(0.5), p(0.99), h.max() as f64 / 1000.0, h.count());
}

fn tails() {
    const N: usize = 20_000;
    let mut rig = Rig::new();
    for _ in 0..2_000 {
        let q = rig.ik();
        rig.step(&q);
    }
    let (mut t_step, mut t_ik, mut t_both) = (Histogram::new(), Histogram::new(), Histogram::new());
    for _ in 0..N {
        let t0 = Instant::now();
        let q = rig.ik();
        let t1 = Instant::now();
        rig.step(&q);
        let t2 = Instant::now();
        t_ik.record((t1 - t0).as_nanos() as u64);
        t_step.record((t2 - t1).as_nanos() as u64);
        t_both.record((t2 - t0).as_nanos() as u64);
    }
    println!("per-tick timings, bundled arm, 1 kHz, tracker IK budget 3 iterations:");
    percentiles("physics step", &t_step);
    percentiles("IK tick", &t_ik);
    percentiles("step + IK", &t_both);
    black_box(rig.state);
}

fn benches(c: &mut Criterion) {
    let mut rig = Rig::new();
    let q = rig.state.arm.q;
    c.bench_function("physics_step", |b| b.iter(|| rig.step(black_box(&q))));
    let mut rig = Rig::new();
    c.bench_function("ik_tick", |b| b.iter(|| black_box(rig.ik())));
    let mut rig = Rig::new();
    c.bench_function("step_plus_ik", |b| {
        b.iter(|| {
            let q = rig.ik();
            rig.step(&q);
        })
    });
    let plant = MujocoPlant::bundled().expect("bundled model");
    let mut kin = plant.mj_kinematics();
    let mut ik = Ik::panda();
    let home = corridor_sim::limits::PANDA_HOME;
    let target = Pose { pos: Vector3::new(0.55, 0.15, 0.1), rot: rig.base.rot };
    let mut out = [0.0; 7];
    c.bench_function("ik_solve_cold_to_1e-4", |b| b.iter(|| black_box(ik.solve(&mut kin, &target, &home, &mut out))));
}

criterion_group!(group, benches);

fn main() {
    tails();
    group();
    Criterion::default().configure_from_args().final_summary();
}
