//! Every configuration key has a domain enforced at load: random and extreme values for every
//! key give either a clear one-line error that names the key, or an executor that runs (ticks,
//! takes chunks, falls back) without a panic. Seeded; `CORRIDOR_TEST_CASES` values per key.
mod common;

use std::panic::{catch_unwind, AssertUnwindSafe};

use common::Sim;
use corridor_arm::KinematicArm;
use corridor_executor::ExecutorConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Clone, Copy)]
enum Kind {
    Float,
    Int,
    Bool,
    Text,
    OptInt,
}

/// (section, key, kind): every key `--print-config` shows.
const KEYS: &[(&str, &str, Kind)] = &[
    ("", "rate_hz", Kind::Float),
    ("", "obs_period_ms", Kind::Float),
    ("", "limit_scale", Kind::Float),
    ("", "max_obs_age_ms", Kind::Float),
    ("", "stale_after_ms", Kind::Float),
    ("", "on_policy_lost", Kind::Text),
    ("", "ik_iters_per_tick", Kind::Int),
    ("", "request_threshold", Kind::Float),
    ("", "corridor_enabled", Kind::Bool),
    ("", "flood_ticks", Kind::Int),
    ("", "start_grace_steps", Kind::Int),
    ("", "start_ramp_ms", Kind::Float),
    ("chunk", "max_step_translation", Kind::Float),
    ("chunk", "max_step_rotation", Kind::Float),
    ("chunk", "min_step_period_ms", Kind::Float),
    ("chunk", "max_step_period_ms", Kind::Float),
    ("monitor", "delta_ceiling", Kind::Float),
    ("monitor", "delta_min", Kind::Float),
    ("monitor", "alpha", Kind::Float),
    ("monitor", "drift_min", Kind::Float),
    ("monitor", "drift_frac", Kind::Float),
    ("monitor", "plan_max", Kind::Float),
    ("monitor", "drift_every", Kind::Int),
    ("monitor", "sustain_checks", Kind::Int),
    ("monitor", "drift_sustain_checks", Kind::Int),
    ("monitor", "sigma", Kind::Float),
    ("monitor", "selection", Kind::Text),
    ("monitor", "rdp_epsilon", Kind::Float),
    ("fallback", "latch_after", Kind::Int),
    ("fallback", "latch_window_s", Kind::Float),
    ("fallback", "rest_velocity", Kind::Float),
    ("services", "prefix", Kind::Text),
    ("rt", "fifo_priority", Kind::OptInt),
    ("rt", "cpu", Kind::OptInt),
    ("rt", "mlockall", Kind::Bool),
    ("rt", "spin_min_us", Kind::Int),
    ("rt", "spin_max_us", Kind::Int),
];

fn value(kind: Kind, r: &mut ChaCha8Rng) -> String {
    const FLOATS: &[&str] = &["nan", "inf", "-inf", "0.0", "-0.0", "-1.0", "1e-300", "1e30", "1e308", "0.5", "1.0", "50.0", "1000.0"];
    const INTS: &[&str] = &["0", "1", "-1", "3", "64", "65", "1000", "1001", "4294967295", "9223372036854775807"];
    const TEXT: &[&str] = &["\"rdp\"", "\"uniform\"", "\"\"", "\"a b\"", "\"corridor-x\"", "\"../../etc\"", "\"ünïcode\"", "3", "\"finish_chunk\""];
    match kind {
        Kind::Float => {
            if r.random_bool(0.5) {
                FLOATS[r.random_range(0..FLOATS.len())].to_string()
            } else {
                // log-uniform over many decades, either sign
                let m = 10f64.powf(r.random_range(-9.0..9.0)) * if r.random_bool(0.8) { 1.0 } else { -1.0 };
                format!("{m:e}")
            }
        }
        Kind::Int | Kind::OptInt => {
            if r.random_bool(0.5) {
                INTS[r.random_range(0..INTS.len())].to_string()
            } else {
                r.random_range(-5i64..200).to_string()
            }
        }
        Kind::Bool => ["true", "false", "1", "\"yes\""][r.random_range(0..4)].to_string(),
        Kind::Text => TEXT[r.random_range(0..TEXT.len())].to_string(),
    }
}

fn cases() -> usize {
    std::env::var("CORRIDOR_TEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(6)
}

#[test]
fn random_and_extreme_values_for_every_key_never_panic() {
    let seed = std::env::var("CORRIDOR_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(11u64);
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let (mut ran, mut refused) = (0usize, 0usize);
    for &(section, key, kind) in KEYS {
        for _ in 0..cases() {
            let v = value(kind, &mut r);
            let text = if section.is_empty() { format!("{key} = {v}\n") } else { format!("[{section}]\n{key} = {v}\n") };
            let dotted = if section.is_empty() { key.to_string() } else { format!("{section}.{key}") };
            let outcome = catch_unwind(AssertUnwindSafe(|| match ExecutorConfig::from_toml_str(&text, "t.toml") {
                Err(e) => Err(e.to_string()),
                Ok(cfg) => {
                    let mut s = match corridor_executor::Executor::new(cfg.clone(), KinematicArm::new(0.001), 1_000_000_000) {
                        Ok(ex) => Sim::from_executor(ex),
                        Err(e) => return Err(e.to_string()),
                    };
                    s.run(400);
                    Ok(())
                }
            }));
            match outcome {
                Err(_) => panic!("`{dotted} = {v}` panicked"),
                Ok(Ok(())) => ran += 1,
                Ok(Err(msg)) => {
                    refused += 1;
                    assert!(!msg.contains('\n'), "`{dotted} = {v}`: the error is one line: {msg:?}");
                    assert!(msg.contains(key), "`{dotted} = {v}`: the error names the key: {msg}");
                }
            }
        }
    }
    // Both outcomes occur (the test is not vacuous either way).
    assert!(ran > 0 && refused > 0, "ran {ran}, refused {refused}");
}

#[test]
fn the_values_that_used_to_crash_or_disable_checks_are_refused() {
    for (text, key) in [
        ("[chunk]\nmin_step_period_ms = 0.0\n", "chunk.min_step_period_ms"),
        ("[chunk]\nmax_step_rotation = nan\n", "chunk.max_step_rotation"),
        ("[chunk]\nmax_step_translation = -0.01\n", "chunk.max_step_translation"),
        ("[chunk]\nmax_step_period_ms = 1e30\n", "chunk.max_step_period_ms"),
        ("stale_after_ms = inf\n", "stale_after_ms"),
        ("max_obs_age_ms = inf\n", "max_obs_age_ms"),
    ] {
        let e = ExecutorConfig::from_toml_str(text, "t.toml").expect_err(text);
        assert!(e.to_string().contains(key), "{text}: {e}");
    }
    let e = ExecutorConfig::from_toml_str("[monitor]\nalpah = 1.0\n", "t.toml").expect_err("typo");
    assert!(e.to_string().contains("alpah") && !e.to_string().contains('\n'), "{e}");
}
