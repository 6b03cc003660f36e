//! A flood from the policy's own session, across processes: the test is the only chunk
//! publisher, and after the real `corridor-executor` (MuJoCo arm, wall clock) has taken its
//! valid chunks it sends invalid ones as fast as it can while still answering every chunk
//! request. The chunk queue (4 deep) overflows and valid chunks are lost among the others, so
//! the executor declares a flood (`chunk_flood`), brings the arm to rest and refuses every
//! chunk while the flood lasts; once it ends, the policy's chunks are taken again.
use std::time::{Duration, Instant};

use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::{ActionChunk, AnchorSelector, Observation};
use corridor_tests::{fault, spawn_executor_on, state, test_dir, unique_prefix, Watch};

const BOUND: Duration = Duration::from_secs(30);
const STEP_NS: u64 = 50_000_000;

/// A valid chunk answering `obs`: 20 steps of 1 cm/s along ±x.
fn valid(obs: &Observation, seq: u64) -> ActionChunk {
    let dir = if (seq / 4) % 2 == 0 { 0.01 } else { -0.01 };
    let mut c = corridor_executor::scripted::velocity_chunk(obs, seq, STEP_NS, 20, |_| [dir, 0.0, 0.0], &mut AnchorSelector::new()).expect("chunk");
    c.session = 0xf100d;
    c
}

#[test]
fn a_flooding_sole_publisher_is_declared_and_the_arm_brought_to_rest() {
    let prefix = unique_prefix("flood");
    let dir = test_dir(&prefix);
    let cfg = dir.join("executor.toml");
    std::fs::write(&cfg, "[fallback]\nlatch_after = 100000\n").expect("config");
    let mut watch = Watch::new(&prefix, "flooder");
    let publisher = watch.services.chunk_publisher().expect("the only chunk publisher");
    let mut ex = spawn_executor_on("mujoco", &prefix, &cfg, &dir, "executor", None);
    let mut seq = 1;
    let mut answered = 0;
    // Answer the newest chunk request not answered yet.
    let mut answer = |w: &mut Watch, seq: &mut u64| {
        w.pump();
        if let Some(o) = w.observations.iter().rev().find(|o| o.flags & OBS_FLAG_REQUEST_CHUNK != 0).copied() {
            if o.seq > answered {
                answered = o.seq;
                publisher.send_copy(&valid(&o, *seq)).expect("send");
                *seq += 1;
            }
        }
    };
    // 1. A healthy policy: the arm runs.
    corridor_tests::wait_for(BOUND, "the executor takes the policy's chunks", || {
        answer(&mut watch, &mut seq);
        std::thread::sleep(Duration::from_millis(2));
        watch.last.filter(|t| t.chunks_accepted >= 3 && t.state == state::NOMINAL)
    })
    .expect("running");
    // 2. The flood: invalid chunks (T = 0) back to back, the requests still answered.
    watch.pump();
    let before = watch.last.expect("telemetry");
    let mut bad = ActionChunk::zeroed();
    bad.session = 0xf100d;
    let (t0, mut sent) = (Instant::now(), 0u64);
    while t0.elapsed() < Duration::from_millis(1500) {
        for _ in 0..1000 {
            publisher.send_copy(&bad).expect("send");
        }
        sent += 1000;
        answer(&mut watch, &mut seq);
    }
    let rate = sent as f64 / t0.elapsed().as_secs_f64();
    watch.pump();
    let during: Vec<_> = watch.telemetry.iter().filter(|t| t.faults[fault::CHUNK_FLOOD] > 0).copied().collect();
    let first = during.first().copied().unwrap_or_else(|| panic!("no flood declared at {rate:.0} chunks/s; last telemetry {:?}", watch.last.map(|t| corridor_tests::nonzero_faults(&t))));
    let last = *during.last().expect("declared");
    eprintln!(
        "flood: {sent} invalid chunks in {:?} ({rate:.0}/s); declared, chunk_flood {} by the end; state at the end of the flood {}",
        t0.elapsed(),
        last.faults[fault::CHUNK_FLOOD],
        state::name(last.state)
    );
    assert!(rate >= 50_000.0, "the flood must overflow the queue: {rate:.0} chunks/s");
    assert_eq!(last.chunks_accepted, first.chunks_accepted, "no chunk taken while the flood lasts");
    assert!(last.state == state::HOLDING || last.state == state::STOPPING, "the arm is brought to rest: {}", state::name(last.state));
    assert!(last.transitions_into[state::STOPPING as usize] > before.transitions_into[state::STOPPING as usize], "the flood stopped the arm");
    // At rest by the end: the last observations show no joint moving.
    let obs = watch.observations.last().copied().expect("observations");
    assert!(obs.qd[..7].iter().all(|v| v.abs() < 1e-2), "at rest: {:?}", &obs.qd[..7]);
    // 3. The flood over, the policy's chunks are taken again.
    let resumed_from = last.chunks_accepted;
    corridor_tests::wait_for(BOUND, "the policy resumes the arm", || {
        answer(&mut watch, &mut seq);
        std::thread::sleep(Duration::from_millis(2));
        watch.last.filter(|t| t.chunks_accepted > resumed_from && t.state == state::NOMINAL)
    })
    .expect("resumed");
    ex.terminate(Duration::from_secs(10)).expect("executor exits");
}
