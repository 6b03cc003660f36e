//! The flow-matching sampler against hand-computable graphs (the `linear` bundle of
//! make_bundle.py: v = a·z + b·s + context), and load-time refusals.

#![allow(clippy::needless_range_loop)] // index loops mirror the formulas

mod common;

use common::*;
use corridor::msg::{layout, ActionChunk};
use corridor_model::{InferError, OnnxOptions, OnnxPolicy, Policy};

const N: usize = 10;
const T: usize = 50;
const D: usize = 10;
const K: usize = 3;

fn load(dir: &std::path::Path, seed: u64) -> OnnxPolicy {
    match OnnxPolicy::load(dir, &OnnxOptions { seed, ..OnnxOptions::default() }) {
        Ok(p) => p,
        Err(e) => panic!("load {}: {e}", dir.display()),
    }
}

/// Closed form of N Euler steps z ← z − Δ(a z + b s_i + c), s_i = 1 − iΔ, from z_0:
/// z_N = r^N z_0 − Δ Σ_{i<N} r^{N−1−i} (b s_i + c), r = 1 − aΔ.
fn euler_closed_form(z0: f64, a: f64, b: f64, c: f64) -> f64 {
    let dt = 1.0 / N as f64;
    let r = 1.0 - a * dt;
    let mut acc = r.powi(N as i32) * z0;
    for i in 0..N {
        let s_i = 1.0 - i as f64 * dt;
        acc -= dt * r.powi((N - 1 - i) as i32) * (b * s_i + c);
    }
    acc
}

fn check_chunk(chunk: &ActionChunk, expect: impl Fn(usize, usize) -> f64, anchors: &[[f64; 3]]) {
    assert_eq!((chunk.t, chunk.d, chunk.k), (T as u32, D as u32, K as u32));
    assert_eq!(chunk.step_period_ns, 50_000_000);
    let mut worst = 0.0f64;
    for tau in 0..T {
        for c in 0..D {
            let mut want = expect(tau, c) * ACTION_STD[c] + ACTION_MEAN[c];
            if c == layout::GRIPPER {
                want = want.clamp(-1.0, 1.0);
            }
            let got = chunk.actions[tau][c] as f64;
            // f32 arithmetic through ONNX Runtime: relative 1e-5 of the column's scale.
            let tol = 2e-5 * ACTION_STD[c].max(want.abs());
            assert!((got - want).abs() <= tol, "actions[{tau}][{c}] = {got}, closed form {want}");
            worst = worst.max((got - want).abs() / ACTION_STD[c]);
        }
        for c in D..corridor::D_MAX {
            assert_eq!(chunk.actions[tau][c], 0.0, "column {c} beyond D stays zero");
        }
    }
    for (k, a) in anchors.iter().enumerate() {
        for c in 0..3 {
            let got = chunk.anchors[k][c] as f64;
            assert!((got - a[c]).abs() <= 1e-7 + 1e-5 * a[c].abs(), "anchors[{k}][{c}] = {got}, expected {}", a[c]);
        }
    }
    assert!(worst.is_finite());
}

#[test]
fn chunk_equals_closed_form_euler_with_the_sampled_noise() {
    let (a, b) = (0.5, 0.25);
    let dir = make_bundle("linear", &["--kind", "linear", "--a", "0.5", "--b", "0.25"]);
    let mut policy = load(&dir, 42);
    assert_eq!(policy.context_shape(), &[1, D]);
    let obs = observation(7, 1);
    let mut chunk = ActionChunk::zeroed();
    policy.infer(&obs, &mut chunk).expect("infer");
    let noise: Vec<f64> = policy.last_noise().iter().map(|&x| x as f64).collect();
    assert_eq!(noise.len(), T * D);
    // The noise really is N(0, 1)-like (so the comparison below is not against zeros).
    let mean = noise.iter().sum::<f64>() / noise.len() as f64;
    let var = noise.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / noise.len() as f64;
    assert!(mean.abs() < 0.15 && (var - 1.0).abs() < 0.2, "noise mean {mean}, var {var}");
    let (ctx, anchors) = linear_encoder(&obs, D, K);
    check_chunk(&chunk, |tau, c| euler_closed_form(noise[tau * D + c], a, b, ctx[c]), &anchors);
    // And the noise matters: r^N = 0.95^10 ≈ 0.6, so a chunk from another seed differs.
    let mut other = load(&dir, 43);
    let mut chunk2 = ActionChunk::zeroed();
    other.infer(&obs, &mut chunk2).expect("infer");
    assert_ne!(chunk.actions, chunk2.actions);
}

/// `[flow] noise_scale` (the sampling temperature) multiplies the drawn z_1, and the chunk is
/// still the closed-form Euler sum from that scaled noise; the stream itself does not change
/// with the scale, and scale 0 is the deterministic flow from z_1 = 0.
#[test]
fn noise_scale_multiplies_the_initial_noise() {
    let (a, b) = (0.5, 0.25);
    let full = make_bundle("linear-scale1", &["--kind", "linear", "--a", "0.5", "--b", "0.25"]);
    let obs = observation(7, 1);
    let (ctx, anchors) = linear_encoder(&obs, D, K);
    let mut p1 = load(&full, 42);
    let mut c1 = ActionChunk::zeroed();
    p1.infer(&obs, &mut c1).expect("infer");
    let base: Vec<f32> = p1.last_noise().to_vec();
    for scale in [0.5f32, 0.0] {
        let dir = make_bundle(&format!("linear-scale{scale}"), &["--kind", "linear", "--a", "0.5", "--b", "0.25"]);
        edit_manifest(&dir, "steps = 10", &format!("steps = 10\nnoise_scale = {scale:?}"));
        let mut p = load(&dir, 42);
        let mut c = ActionChunk::zeroed();
        p.infer(&obs, &mut c).expect("infer");
        for (got, b0) in p.last_noise().iter().zip(&base) {
            assert_eq!(*got, b0 * scale, "z_1 = scale x the unscaled stream");
        }
        let noise: Vec<f64> = p.last_noise().iter().map(|&x| x as f64).collect();
        check_chunk(&c, |tau, col| euler_closed_form(noise[tau * D + col], a, b, ctx[col]), &anchors);
        assert_ne!(c.actions, c1.actions, "scale {scale} changes the chunk (r^N = 0.6 keeps z_1 in it)");
    }
}

#[test]
fn chunk_equals_closed_form_euler_independent_of_noise() {
    // a = N makes r = 1 − aΔ = 0: the result no longer depends on z_0 and is, per element,
    // z_N = −Δ (b s_{N−1} + c) with s_{N−1} = Δ — computable by hand, no access to the noise.
    let (a, b) = (N as f64, 3.0);
    let dir = make_bundle("linear-a10", &["--kind", "linear", "--a", "10", "--b", "3"]);
    let mut policy = load(&dir, 1);
    for (i, task) in [0u32, 1, 2].into_iter().enumerate() {
        let mut obs = observation(100 + i as u64, task);
        obs.ee_pos[0] += 0.05 * i as f64;
        let mut chunk = ActionChunk::zeroed();
        policy.infer(&obs, &mut chunk).expect("infer");
        let (ctx, anchors) = linear_encoder(&obs, D, K);
        let dt = 1.0 / N as f64;
        check_chunk(&chunk, |_tau, c| -dt * (b * dt + ctx[c]), &anchors);
        assert!((euler_closed_form(123.0, a, b, ctx[0]) + dt * (b * dt + ctx[0])).abs() < 1e-12, "r = 0 removes z_0");
    }
}

#[test]
fn same_seed_same_chunks() {
    let dir = make_bundle("linear-seed", &["--kind", "linear"]);
    let (mut p1, mut p2) = (load(&dir, 9), load(&dir, 9));
    for seq in 1..4 {
        let obs = observation(seq, 2);
        let (mut c1, mut c2) = (ActionChunk::zeroed(), ActionChunk::zeroed());
        p1.infer(&obs, &mut c1).expect("infer");
        p2.infer(&obs, &mut c2).expect("infer");
        assert_eq!(c1, c2, "chunk {seq}");
    }
}

/// Evaluation hygiene: an episode's noise is seeded from the policy's seed and the scene it
/// starts in, so its chunks do not depend on how many chunks the episodes before it drew.
#[test]
fn an_episodes_noise_does_not_depend_on_its_position_in_the_run() {
    let dir = make_bundle("linear-episode", &["--kind", "linear"]);
    let scene = |x: f64| {
        let mut o = observation(1, 1);
        o.object = [0.5 + x, 0.05, 0.02];
        o
    };
    let (a, b) = (scene(0.0), scene(0.03));
    let first = |p: &mut OnnxPolicy, o| {
        p.reset();
        let mut c = ActionChunk::zeroed();
        p.infer(o, &mut c).expect("infer");
        c
    };
    // Run 1: episode A (three chunks), then episode B. Run 2: episode B first.
    let mut run1 = load(&dir, 5);
    first(&mut run1, &a);
    for _ in 0..2 {
        let mut c = ActionChunk::zeroed();
        run1.infer(&a, &mut c).expect("infer");
    }
    let b_after_a = first(&mut run1, &b);
    let mut run2 = load(&dir, 5);
    let b_first = first(&mut run2, &b);
    assert_eq!(b_after_a, b_first, "episode B's chunks are the same wherever it runs");
    // Non-vacuity: without the per-episode seed the stream would have moved on, and other
    // scenes (or another base seed) draw other noise.
    let mut c = ActionChunk::zeroed();
    run2.infer(&b, &mut c).expect("infer");
    assert_ne!(c, b_first, "the second chunk of an episode draws new noise");
    assert_ne!(first(&mut load(&dir, 5), &a), b_first, "another scene, another stream");
    assert_ne!(first(&mut load(&dir, 6), &b), b_first, "another seed, another stream");
}

#[test]
fn nan_model_output_is_an_error_not_a_chunk() {
    let dir = make_bundle("nan", &["--kind", "nan"]);
    let mut policy = load(&dir, 0);
    let mut chunk = ActionChunk::zeroed();
    let r = policy.infer(&observation(1, 0), &mut chunk);
    assert!(matches!(r, Err(InferError::NonFiniteOutput { tensor: "v" })), "{r:?}");
}

#[test]
fn nan_observation_is_refused() {
    let dir = make_bundle("nanobs", &["--kind", "linear"]);
    let mut policy = load(&dir, 0);
    let mut obs = observation(1, 0);
    obs.object[1] = f64::NAN;
    let mut chunk = ActionChunk::zeroed();
    assert!(matches!(policy.infer(&obs, &mut chunk), Err(InferError::Observation(_))));
    obs.object[1] = 0.0;
    obs.n_joints = 5;
    assert!(matches!(policy.infer(&obs, &mut chunk), Err(InferError::Observation(_))), "bundle needs 7 joints");
}

/// Load must fail, and the message must name `needle`.
fn refused(dir: &std::path::Path, needle: &str) -> String {
    match OnnxPolicy::load(dir, &OnnxOptions::default()) {
        Ok(_) => panic!("{} loaded but should have been refused (expected a message naming `{needle}`)", dir.display()),
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains(needle), "message does not name `{needle}`: {msg}");
            assert!(!msg.contains('\n'), "one line: {msg}");
            msg
        }
    }
}

#[test]
fn shape_dtype_and_manifest_mismatches_are_refused_with_the_offending_name() {
    // Graphs built for D = 12, manifest says D = 10: the expert's `z` disagrees.
    let dir = make_bundle("graph-d12", &["--kind", "linear", "--graph-d", "12"]);
    let msg = refused(&dir, "`z`");
    assert!(msg.contains("expert.onnx") && msg.contains("12"), "{msg}");

    // Wrong dtype of `z`.
    let dir = make_bundle("z-double", &["--kind", "linear", "--z-dtype", "double"]);
    let msg = refused(&dir, "`z`");
    assert!(msg.contains("dtype"), "{msg}");

    // The manifest's state fields (consistent with its own statistics) make S = 14, the
    // encoder's `state` input is [1, 17].
    let dir = make_bundle("fields", &["--kind", "linear", "--manifest-fields", "q,gripper,ee_pos,object"]);
    let msg = refused(&dir, "`state`");
    assert!(msg.contains("encoder.onnx") && msg.contains("17"), "{msg}");

    // Manifest edits on a good bundle.
    let good = make_bundle("good", &["--kind", "linear"]);
    assert!(OnnxPolicy::load(&good, &OnnxOptions::default()).is_ok(), "the unedited bundle loads");
    let cases: &[(&str, &str, &str)] = &[
        ("t = 50", "t = 40", "`z`"),
        ("k = 3", "k = 4", "corridor.k"), // chunk.k only: the manifest disagrees with itself
        (r#"v = "v""#, r#"v = "velocity""#, "`velocity`"),
        ("[action]\nmean = [0.001, ", "[action]\nmean = [", "action.mean"),
        ("std = [1.0, 1.5, 2.0,", "std = [0.0, 1.5, 2.0,", "state.std"),
        (r#""object""#, r#""objekt""#, "state.fields[3]"),
        ("steps = 10", "steps = 0", "flow.steps"),
        ("steps = 10", "steps = 10\nnoise_scale = 1.5", "flow.noise_scale"),
        ("steps = 10", "steps = 10\nnoise_scale = nan", "flow.noise_scale"),
        ("steps = 10", "steps = 10\nnoise_scale = -0.1", "flow.noise_scale"),
        ("steps = 10", "steps = 10\nsmooth_sigma = -1.0", "flow.smooth_sigma"),
        ("steps = 10", "steps = 10\nsmooth_sigma = inf", "flow.smooth_sigma"),
        ("steps = 10", "steps = 10\nsmooth_sigma = 11.0", "flow.smooth_sigma"),
        ("step_period_ms = 50.0", "step_period_ms = 50.0\ncolour = 3", "colour"),
    ];
    let copy_good = || {
        let dir = scratch("edited");
        for f in ["encoder.onnx", "expert.onnx", "manifest.toml"] {
            std::fs::copy(good.join(f), dir.join(f)).expect("copy bundle");
        }
        dir
    };
    for (from, to, needle) in cases {
        let dir = copy_good();
        edit_manifest(&dir, from, to);
        refused(&dir, needle);
    }
    // K = 4 in chunk.k and corridor.k (a consistent manifest), but the encoder's `anchors` is
    // [1, 3, 3].
    let dir = copy_good();
    edit_manifest(&dir, "k = 3", "k = 4");
    edit_manifest(&dir, "k = 3", "k = 4");
    refused(&dir, "`anchors`");
}

#[test]
fn missing_and_corrupt_files_are_refused_with_the_file_name() {
    let good = make_bundle("files", &["--kind", "linear"]);
    let copy = |tag: &str| {
        let dir = scratch(tag);
        for f in ["encoder.onnx", "expert.onnx", "manifest.toml"] {
            std::fs::copy(good.join(f), dir.join(f)).expect("copy bundle");
        }
        dir
    };
    let dir = copy("no-expert");
    std::fs::remove_file(dir.join("expert.onnx")).expect("rm");
    refused(&dir, "expert.onnx");

    let dir = copy("no-manifest");
    std::fs::remove_file(dir.join("manifest.toml")).expect("rm");
    refused(&dir, "manifest.toml");

    let dir = copy("corrupt-encoder");
    std::fs::write(dir.join("encoder.onnx"), b"this is not a protobuf \x00\xff\x13").expect("write");
    refused(&dir, "encoder.onnx");

    let dir = copy("truncated-expert");
    let bytes = std::fs::read(good.join("expert.onnx")).expect("read");
    std::fs::write(dir.join("expert.onnx"), &bytes[..bytes.len() / 2]).expect("write");
    refused(&dir, "expert.onnx");

    let dir = copy("bad-toml");
    std::fs::write(dir.join("manifest.toml"), "format = \"corridor-policy-bundle/v1\"\n[chunk\n").expect("write");
    refused(&dir, "manifest.toml");

    refused(&good.join("does-not-exist"), "does-not-exist");
}
