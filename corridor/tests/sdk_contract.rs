//! The Python SDK's contract file (`sdk/corridor_sdk/contract.json`) is what this crate defines:
//! capacities, action columns, observation flags, the message layout tables, executor states,
//! fault classes, task ids, state fields, the selection and space names and the chunk limits.
//! The SDK builds its ctypes mirrors and reads every such constant from that file (it ships in
//! the pip package, which has no Rust), so a contract change without regenerating it fails here.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use corridor::msg::{layout, task, ExecutorState, StateField, CHUNK_ERROR_CLASSES, EXECUTOR_STATES, FAULT_COUNTERS, FAULT_NAMES, MESSAGES};
use corridor::msg::{IMAGE_CHANNELS, IMAGE_PIXELS_MAX, OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK, OBS_FLAG_SIM_CLOCK, PLAN_COLS, VIEWS_MAX};
use corridor::{ChunkLimits, CorridorSpace, CorridorSpec, SelectionMode, DEFAULT_RDP_EPSILON, D_MAX, JOINTS_MAX, K_MAX, T_MAX};
use serde_json::{json, Map, Value};

/// Set to 1 to (re)write the file instead of checking it.
const WRITE_ENV: &str = "CORRIDOR_WRITE_SDK_CONTRACT";
const REGENERATE: &str = "CORRIDOR_WRITE_SDK_CONTRACT=1 cargo test -p corridor --test sdk_contract";

/// The file, from the workspace root.
const FILE: &str = "sdk/corridor_sdk/contract.json";

fn contract_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(FILE)
}

/// The contract as the SDK reads it: the same keys and values as the pyo3 extension's exports
/// (`corridor_vla._corridor`), plus the chunk limits.
fn contract() -> Value {
    let messages: Map<String, Value> = MESSAGES
        .iter()
        .map(|m| {
            let fields: Vec<Value> = m
                .fields
                .iter()
                .map(|f| json!({"name": f.name, "offset": f.offset, "kind": f.kind.name(), "shape": f.shape()}))
                .collect();
            let table = json!({"name": m.name, "type_name": m.type_name, "size": m.size, "align": m.align,
                               "layout_hash": m.layout_hash(), "fields": fields});
            (m.name.to_string(), table)
        })
        .collect();
    let widths: Map<String, Value> = (1..=JOINTS_MAX)
        .map(|n| (n.to_string(), Value::Object(StateField::ALL.iter().map(|f| (f.name().to_string(), json!(f.width(n)))).collect())))
        .collect();
    let limits = ChunkLimits::default();
    json!({
        "T_MAX": T_MAX, "K_MAX": K_MAX, "D_MAX": D_MAX, "JOINTS_MAX": JOINTS_MAX,
        "LAYOUT": {
            "DPOS": [layout::DPOS.start, layout::DPOS.end], "DROT": [layout::DROT.start, layout::DROT.end],
            "GRIPPER": layout::GRIPPER, "GRIPPER_RANGE": [f64::from(*layout::GRIPPER_RANGE.start()), f64::from(*layout::GRIPPER_RANGE.end())],
            "DP": [layout::DP.start, layout::DP.end], "D_MIN": layout::D_MIN,
        },
        "OBS_FLAG_REQUEST_CHUNK": OBS_FLAG_REQUEST_CHUNK, "OBS_FLAG_EPISODE_START": OBS_FLAG_EPISODE_START,
        "OBS_FLAG_SIM_CLOCK": OBS_FLAG_SIM_CLOCK, "PLAN_COLS": PLAN_COLS,
        "EXECUTOR_STATE_NAMES": ExecutorState::NAMES, "EXECUTOR_STATES": EXECUTOR_STATES,
        "FAULT_NAMES": FAULT_NAMES, "CHUNK_ERROR_CLASSES": CHUNK_ERROR_CLASSES, "FAULT_COUNTERS": FAULT_COUNTERS,
        "TASK_NAMES": task::NAMES, "STATE_FIELD_NAMES": StateField::NAMES,
        "SELECTION_NAMES": SelectionMode::NAMES, "DEFAULT_RDP_EPSILON": DEFAULT_RDP_EPSILON,
        "SPACE_NAMES": CorridorSpace::NAMES, "CORRIDOR_KEYS": CorridorSpec::KEYS,
        "MESSAGES": messages,
        // The tables' order (the JSON object's keys are written sorted).
        "MESSAGE_NAMES": MESSAGES.iter().map(|m| m.name).collect::<Vec<_>>(),
        "VIEWS_MAX": VIEWS_MAX, "IMAGE_PIXELS_MAX": IMAGE_PIXELS_MAX, "IMAGE_CHANNELS": IMAGE_CHANNELS,
        "state_field_widths": widths,
        "CHUNK_LIMITS": {
            "max_step_translation": limits.max_step_translation, "max_step_rotation": limits.max_step_rotation,
            "min_step_period_ns": limits.min_step_period_ns, "max_step_period_ns": limits.max_step_period_ns,
        },
    })
}

/// The top-level keys whose values differ (or that only one side has).
fn differing_keys(a: &Value, b: &Value) -> Vec<String> {
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else { return vec!["<the whole file>".into()] };
    let mut keys: Vec<String> = a.keys().chain(b.keys()).filter(|k| a.get(*k) != b.get(*k)).cloned().collect();
    keys.sort_unstable();
    keys.dedup();
    keys
}

#[test]
fn the_sdk_contract_file_is_what_the_crate_defines() {
    let want = contract();
    let path = contract_path();
    if std::env::var(WRITE_ENV).is_ok_and(|v| v == "1") {
        std::fs::write(&path, serde_json::to_string_pretty(&want).unwrap() + "\n").unwrap();
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{FILE}: {e}; write it with `{REGENERATE}`"));
    let have: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{FILE}: not JSON ({e}); rewrite it with `{REGENERATE}`"));
    assert!(
        have == want,
        "{FILE} is stale: it differs from the corridor crate's contract in {:?}. The Python SDK builds its message mirrors from it: \
         regenerate it with `{REGENERATE}` and commit it",
        differing_keys(&have, &want)
    );
}

#[test]
fn the_difference_names_the_keys_that_differ() {
    let a = json!({"T_MAX": 64, "K_MAX": 8, "TASK_NAMES": ["reach"]});
    let b = json!({"T_MAX": 64, "K_MAX": 9, "FAULT_NAMES": []});
    assert_eq!(differing_keys(&a, &b), ["FAULT_NAMES", "K_MAX", "TASK_NAMES"]);
    assert!(differing_keys(&a, &a).is_empty());
}
