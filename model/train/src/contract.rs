//! The wire contract of `corridor::msg` (capacities, action columns, message layout tables,
//! executor states, fault classes, task ids, state fields) and the bundle's `[corridor]` section,
//! exported so the Python side never keeps copies of them (`corridor_vla.wire`).
use corridor::msg::{
    cameras_hash as rust_cameras_hash, layout, task, ActionChunk, ExecutorState, FrameError, FrameSpec, ImageFrame, MessageInfo, Observation, SceneState, StateField, Telemetry,
    CHUNK_ERROR_CLASSES, EXECUTOR_STATES, FAULT_COUNTERS, FAULT_NAMES, IMAGE_CHANNELS, IMAGE_PIXELS_MAX, MESSAGES,
    OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK, OBS_FLAG_SIM_CLOCK, PLAN_COLS, VIEWS_MAX,
};
use corridor::{CorridorSpace, CorridorSpec, SelectionMode, D_MAX, JOINTS_MAX};
use pyo3::exceptions::PyKeyError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList, PyTuple};

use crate::errors::{internal, value_err};

/// A layout table as a dict: name, type_name, size, align, layout_hash and fields, a list of
/// dicts with name, offset, kind ("u8" | "u32" | "u64" | "f32" | "f64") and shape (a tuple).
fn message_dict<'py>(py: Python<'py>, info: &MessageInfo) -> PyResult<Bound<'py, PyDict>> {
    let fields = PyList::empty(py);
    for f in info.fields {
        let d = PyDict::new(py);
        d.set_item("name", f.name)?;
        d.set_item("offset", f.offset)?;
        d.set_item("kind", f.kind.name())?;
        d.set_item("shape", PyTuple::new(py, f.shape())?)?;
        fields.append(d)?;
    }
    let d = PyDict::new(py);
    d.set_item("name", info.name)?;
    d.set_item("type_name", info.type_name)?;
    d.set_item("size", info.size)?;
    d.set_item("align", info.align)?;
    d.set_item("layout_hash", info.layout_hash())?;
    d.set_item("fields", fields)?;
    Ok(d)
}

/// A field value for the examples; every example number is an integer below 2^24, which the
/// u32, u64, f32 and f64 element types hold exactly; a u8 holds it modulo 251 (a prime, so the
/// bytes of a long array do not repeat with the 256-periodic pattern of a plain truncation and
/// still depend on the field's position).
trait ExampleValue {
    fn from_example(v: u32) -> Self;
}
impl ExampleValue for u8 {
    fn from_example(v: u32) -> Self {
        (v % 251) as u8
    }
}
impl ExampleValue for u32 {
    fn from_example(v: u32) -> Self {
        v
    }
}
impl ExampleValue for u64 {
    fn from_example(v: u32) -> Self {
        u64::from(v)
    }
}
impl ExampleValue for f32 {
    fn from_example(v: u32) -> Self {
        v as f32
    }
}
impl ExampleValue for f64 {
    fn from_example(v: u32) -> Self {
        f64::from(v)
    }
}

/// Element `j` (row-major) of the field at position `i` of its table holds `(i + 1) · 4096 + j`.
/// (Every field is in its table, a compile-time property of the tables; a name that were not
/// would get 0, which the mirror tests would report.)
fn example_value(info: &MessageInfo, field: &str, j: usize) -> u32 {
    info.fields.iter().position(|f| f.name == field).map_or(0, |i| ((i + 1) * 4096 + j) as u32)
}

/// Fill the named fields of `$m` (a `$ty`) through the Rust field access, not through the
/// table's offsets, which are what the Python mirror is tested against: scalars, 1-D arrays,
/// 2-D arrays. A field left out stays 0 and fails those tests.
macro_rules! fill_example {
    ($m:ident: $ty:ident, [$($s:ident),*], [$($a:ident),*], [$($a2:ident),*]) => {{
        let info = &$ty::INFO;
        $( $m.$s = ExampleValue::from_example(example_value(info, stringify!($s), 0)); )*
        $( for (j, x) in $m.$a.iter_mut().enumerate() { *x = ExampleValue::from_example(example_value(info, stringify!($a), j)); } )*
        $( for (j, x) in $m.$a2.as_flattened_mut().iter_mut().enumerate() { *x = ExampleValue::from_example(example_value(info, stringify!($a2), j)); } )*
    }};
}

/// The bytes of an example message (any of `MESSAGES`: `"ActionChunk"`, `"Observation"`,
/// `"Telemetry"`, `"SceneState"`, `"ImageFrame"`) in which element j of the i-th field (table
/// order) is `(i + 1) * 4096 + j` (for a u8 field, that modulo 251), for testing mirrors.
#[pyfunction]
pub(crate) fn example_bytes<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyBytes>> {
    let bytes = match name {
        "ActionChunk" => {
            let mut c = ActionChunk::zeroed();
            fill_example!(c: ActionChunk, [seq, session, obs_seq, obs_time_ns, obs_digest, send_time_ns, step_period_ns, t, d, k, flags, frozen, reserved], [], [actions, anchors]);
            c.as_bytes().to_vec()
        }
        "Observation" => {
            let mut o = Observation::zeroed();
            fill_example!(
                o: Observation,
                [seq, time_ns, episode, task_id, n_joints, flags, gripper, gripper_width, plan_seq, plan_steps, delay_steps],
                [q, qd, ee_pos, ee_quat, ee_cmd_pos, ee_cmd_quat, goal, object],
                [plan]
            );
            o.as_bytes().to_vec()
        }
        "Telemetry" => {
            let mut t = Telemetry::zeroed();
            fill_example!(
                t: Telemetry,
                [seq, time_ns, ticks, overruns, chunk_seq, chunk_age_ns, chunks_accepted, state, consecutive_outside, delta_chunk, tolerance, increment_distance, drift, reserved],
                [lateness_ns, compute_ns, faults, transitions_into, q_cmd, qd_cmd, qd_use, qdd_use, qddd_use],
                []
            );
            t.as_bytes().to_vec()
        }
        "SceneState" => {
            let mut s = SceneState::zeroed();
            fill_example!(s: SceneState, [seq, time_ns, episode, task_id, nq, nmocap], [qpos], [mocap_pos, mocap_quat]);
            s.as_bytes().to_vec()
        }
        "ImageFrame" => {
            // Boxed: the frame is 55 kB.
            let mut f = Box::new(ImageFrame::zeroed());
            fill_example!(f: ImageFrame, [seq, obs_seq, time_ns, send_time_ns, cameras_hash, episode, views, width, height], [pixels], []);
            f.as_bytes().to_vec()
        }
        other => {
            let names: Vec<&str> = MESSAGES.iter().map(|m| m.name).collect();
            return Err(PyKeyError::new_err(format!("no message {other:?}; the messages are {names:?}")));
        }
    };
    Ok(PyBytes::new(py, &bytes))
}

/// `corridor::msg::cameras_hash` of camera names in view order: the `cameras_hash` of an
/// `ImageFrame` with these views.
#[pyfunction]
pub(crate) fn cameras_hash(names: Vec<String>) -> u64 {
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    rust_cameras_hash(&refs)
}

/// Real-time chunking's rows to guide and their weights (`corridor::rtc`): the soft mask over
/// a chunk of `t` steps when the observation reported `plan_steps` rows of the plan and a delay
/// of `delay_steps`, guiding `horizon` steps past the frozen ones. Returns `(frozen, weights)`;
/// the PyTorch serve path steers its sampler with exactly the policy process's weights.
#[pyfunction]
pub(crate) fn rtc_mask(delay_steps: u32, plan_steps: u32, t: usize, horizon: usize) -> PyResult<(usize, Vec<f32>)> {
    if t == 0 || t > corridor::T_MAX || plan_steps as usize > corridor::T_MAX {
        return Err(value_err(format!("t = {t} and plan_steps = {plan_steps} must be in 1..={0} and 0..={0}", corridor::T_MAX)));
    }
    let mut o = Observation::zeroed();
    (o.delay_steps, o.plan_steps) = (delay_steps, plan_steps);
    let frozen = corridor::rtc::frozen_steps(&o, t);
    let overlap = corridor::rtc::guided_overlap(frozen, (plan_steps as usize).min(t), horizon);
    let mut w = vec![0.0f32; t];
    corridor::rtc::soft_mask(frozen, overlap, &mut w);
    Ok((frozen, w))
}

/// `corridor::rtc::catch_up_weights` over `n` steps (0..=T_MAX): the real-time-chunking
/// catch-up's share per step.
#[pyfunction]
pub(crate) fn rtc_catch_up_weights(n: usize) -> PyResult<Vec<f32>> {
    if n > corridor::T_MAX {
        return Err(value_err(format!("n = {n} steps, at most T_MAX = {}", corridor::T_MAX)));
    }
    let mut w = vec![0.0f32; n];
    corridor::rtc::catch_up_weights(&mut w);
    Ok(w)
}

/// `corridor::rtc::guidance_weight`: the clipped weight of the RTC paper's guidance at flow
/// time `s` (1 noise, 0 data).
#[pyfunction]
pub(crate) fn rtc_guidance_weight(s: f32, beta: f32) -> f32 {
    corridor::rtc::guidance_weight(s, beta)
}

/// `corridor::msg::observation_digest` of an observation's bytes (`size_of::<Observation>()` of
/// them): for holding the SDK's Python digest (`corridor_vla.wire.observation_digest`) to the
/// Rust one.
#[pyfunction]
pub(crate) fn observation_digest(data: &[u8]) -> PyResult<u64> {
    if data.len() != core::mem::size_of::<Observation>() {
        return Err(value_err(format!("an Observation has {} bytes, got {}", core::mem::size_of::<Observation>(), data.len())));
    }
    Ok(corridor::msg::observation_digest(data))
}

/// `ImageFrame::check_for`: whether the frame (its bytes) may answer the observation (its bytes)
/// under the spec; `None`, or the error's kind (`"bad_shape"`, `"wrong_cameras"`, `"stale"`,
/// `"from_the_future"`, `"other_episode"`). For holding the SDK's Python check to the Rust one.
#[pyfunction]
#[pyo3(signature = (frame, obs, cameras_hash, views, width, height, max_age_ns))]
pub(crate) fn frame_check(
    frame: &[u8],
    obs: &[u8],
    cameras_hash: u64,
    views: u32,
    width: u32,
    height: u32,
    max_age_ns: u64,
) -> PyResult<Option<&'static str>> {
    let mut f = Box::new(ImageFrame::zeroed());
    let mut o = Observation::zeroed();
    for (what, dst, src) in [("frame", f.as_bytes_mut(), frame), ("obs", o.as_bytes_mut(), obs)] {
        if dst.len() != src.len() {
            return Err(value_err(format!("{what}: {} bytes, the message has {}", src.len(), dst.len())));
        }
        dst.copy_from_slice(src);
    }
    let spec = FrameSpec { cameras_hash, views, width, height, max_age_ns };
    Ok(match f.check_for(&o, &spec) {
        Ok(()) => None,
        Err(FrameError::BadShape { .. }) => Some("bad_shape"),
        Err(FrameError::WrongCameras { .. }) => Some("wrong_cameras"),
        Err(FrameError::Stale { .. }) => Some("stale"),
        Err(FrameError::FromTheFuture) => Some("from_the_future"),
        Err(FrameError::OtherEpisode) => Some("other_episode"),
        // Only the runner reports this one (no frame at all); check_for never does.
        Err(FrameError::NoFrame) => Some("no_frame"),
    })
}

/// Widths of the state fields for `n_joints` joints, by name.
#[pyfunction]
pub(crate) fn state_field_widths(py: Python<'_>, n_joints: usize) -> PyResult<Bound<'_, PyDict>> {
    if n_joints == 0 || n_joints > JOINTS_MAX {
        return Err(value_err(format!("n_joints = {n_joints} is not in 1..={JOINTS_MAX}")));
    }
    let d = PyDict::new(py);
    for f in StateField::ALL {
        d.set_item(f.name(), f.width(n_joints))?;
    }
    Ok(d)
}

/// The body of a bundle manifest's `[corridor]` table, checked and written by the Rust type the
/// policy process and the executor read it into.
#[pyfunction]
#[pyo3(signature = (selection, rdp_epsilon, space, sigma, k))]
pub(crate) fn corridor_section(selection: &str, rdp_epsilon: Option<f64>, space: &str, sigma: f64, k: usize) -> PyResult<String> {
    let spec = CorridorSpec::from_keys(selection, rdp_epsilon, space, sigma, k)
        .map_err(|e| value_err(format!("[corridor] {e}")))?;
    let mut out = String::new();
    spec.write_toml(&mut out).map_err(internal)?;
    Ok(out)
}

/// The contract's constants and tables (its functions are registered with the module's).
pub(crate) fn add_constants(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("D_MAX", D_MAX)?;
    m.add("JOINTS_MAX", JOINTS_MAX)?;
    let cols = PyDict::new(py);
    cols.set_item("DPOS", (layout::DPOS.start, layout::DPOS.end))?;
    cols.set_item("DROT", (layout::DROT.start, layout::DROT.end))?;
    cols.set_item("GRIPPER", layout::GRIPPER)?;
    cols.set_item("GRIPPER_RANGE", (*layout::GRIPPER_RANGE.start(), *layout::GRIPPER_RANGE.end()))?;
    cols.set_item("DP", (layout::DP.start, layout::DP.end))?;
    cols.set_item("D_MIN", layout::D_MIN)?;
    m.add("LAYOUT", cols)?;
    m.add("OBS_FLAG_REQUEST_CHUNK", OBS_FLAG_REQUEST_CHUNK)?;
    m.add("OBS_FLAG_EPISODE_START", OBS_FLAG_EPISODE_START)?;
    m.add("OBS_FLAG_SIM_CLOCK", OBS_FLAG_SIM_CLOCK)?;
    m.add("PLAN_COLS", PLAN_COLS)?;
    m.add("EXECUTOR_STATE_NAMES", ExecutorState::NAMES.to_vec())?;
    m.add("EXECUTOR_STATES", EXECUTOR_STATES)?;
    m.add("FAULT_NAMES", FAULT_NAMES.to_vec())?;
    m.add("CHUNK_ERROR_CLASSES", CHUNK_ERROR_CLASSES)?;
    m.add("FAULT_COUNTERS", FAULT_COUNTERS)?;
    m.add("TASK_NAMES", task::NAMES.to_vec())?;
    m.add("STATE_FIELD_NAMES", StateField::NAMES.to_vec())?;
    m.add("SELECTION_NAMES", SelectionMode::NAMES.to_vec())?;
    m.add("DEFAULT_RDP_EPSILON", corridor::DEFAULT_RDP_EPSILON)?;
    m.add("SPACE_NAMES", CorridorSpace::NAMES.to_vec())?;
    m.add("CORRIDOR_KEYS", CorridorSpec::KEYS.to_vec())?;
    let msgs = PyDict::new(py);
    for info in MESSAGES {
        msgs.set_item(info.name, message_dict(py, info)?)?;
    }
    m.add("MESSAGES", msgs)?;
    m.add("VIEWS_MAX", VIEWS_MAX)?;
    m.add("IMAGE_PIXELS_MAX", IMAGE_PIXELS_MAX)?;
    m.add("IMAGE_CHANNELS", IMAGE_CHANNELS)?;
    Ok(())
}
