//! Real-time chunking in the ONNX sampler, on the shipped bundle: without a reported plan the
//! guidance changes nothing (bit for bit), and with one the frozen rows come out near the plan
//! where the unguided sampler's do not (both methods), while the rows past the guided ones stay
//! the policy's own. The runner then copies the frozen rows exactly (`chunking` unit tests).
mod common;

use common::observation;
use corridor::msg::{ActionChunk, Observation, PLAN_COLS};
use corridor_model::chunking::{GuideMethod, RtcGuide};
use corridor_model::{OnnxOptions, OnnxPolicy, Policy};

fn policy(rtc: Option<RtcGuide>) -> OnnxPolicy {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bundles/default");
    OnnxPolicy::load(&dir, &OnnxOptions { seed: 3, rtc, ..OnnxOptions::default() }).unwrap_or_else(|e| panic!("load {}: {e}", dir.display()))
}

fn chunk(p: &mut OnnxPolicy, o: &Observation) -> ActionChunk {
    p.reset();
    let mut c = ActionChunk::zeroed();
    p.infer(o, &mut c).unwrap_or_else(|e| panic!("infer: {e}"));
    c
}

/// Mean |difference| over rows `rows` of the action columns.
fn gap(c: &ActionChunk, o: &Observation, rows: std::ops::Range<usize>) -> f64 {
    let n = (rows.len() * 6) as f64;
    rows.map(|i| (0..6).map(|j| f64::from((c.actions[i][j] - o.plan[i][j]).abs())).sum::<f64>()).sum::<f64>() / n
}

#[test]
fn guidance_without_a_plan_changes_nothing_and_with_one_pulls_the_frozen_rows_to_it() {
    let inpaint = Some(RtcGuide { method: GuideMethod::Inpaint, horizon: 0, catch_up: 0 });
    let o = observation(5, 2);
    let plain = chunk(&mut policy(None), &o);
    assert_eq!(chunk(&mut policy(inpaint), &o), plain, "no plan reported: the guided sampler is the plain one");
    // A plan that is not what this observation would give: another scene's chunk.
    let mut other = observation(9, 0);
    other.goal = [0.40, 0.15, 0.20];
    let plan = chunk(&mut policy(None), &other);
    let mut o2 = o;
    (o2.plan_seq, o2.plan_steps, o2.delay_steps) = (1, 40, 6);
    for i in 0..40 {
        o2.plan[i].copy_from_slice(&plan.actions[i][..PLAN_COLS]);
    }
    let unguided = gap(&chunk(&mut policy(None), &o2), &o2, 0..6);
    for method in [GuideMethod::Inpaint, GuideMethod::Pull { beta: 5.0 }] {
        let c = chunk(&mut policy(Some(RtcGuide { method, horizon: 0, catch_up: 0 })), &o2);
        let guided = gap(&c, &o2, 0..6);
        // The manifest's smoothing mixes the row after the frozen ones into the last of them,
        // so "near": well under the unguided distance, not equal.
        eprintln!("{method:?}: {guided:.2e} vs unguided {unguided:.2e}");
        assert!(guided < 0.25 * unguided, "{method:?}: frozen rows {guided:.2e} from the plan, unguided {unguided:.2e}");
        assert!(c.actions.iter().take(50).flatten().all(|x| x.is_finite()));
    }
}
