//! The policy bundle: a folder with `encoder.onnx`, `expert.onnx` and `manifest.toml`.
//!
//! This module reads and checks the manifest on its own (internal consistency); the checks of
//! the manifest against the graphs' declared inputs and outputs live in [`crate::onnx`].
//! The format is the I/O contract documented in `model/README.md`.

use std::path::{Path, PathBuf};

use corridor::msg::{layout, Observation};
use corridor::{D_MAX, JOINTS_MAX, K_MAX, T_MAX};
use serde::Deserialize;

/// The `format` string this version reads.
pub const BUNDLE_FORMAT: &str = "corridor-policy-bundle/v1";
/// File names inside a bundle folder.
pub const MANIFEST_FILE: &str = "manifest.toml";
/// Encoder graph file.
pub const ENCODER_FILE: &str = "encoder.onnx";
/// Expert graph file.
pub const EXPERT_FILE: &str = "expert.onnx";

/// Everything that can be wrong with a bundle. Each message names the offending file, field or
/// tensor.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// A file is missing or unreadable.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The manifest is not valid TOML for this format.
    #[error("{path}: {message}")]
    ManifestSyntax {
        /// The manifest.
        path: PathBuf,
        /// Parser message (names the key).
        message: String,
    },
    /// A manifest field has an unusable value.
    #[error("manifest field `{field}`: {problem}")]
    Manifest {
        /// Dotted field name, e.g. `state.std`.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// ONNX Runtime refused to load a graph (corrupt or unsupported file).
    #[error("{file}: ONNX Runtime cannot load it: {message}")]
    Graph {
        /// The graph file.
        file: PathBuf,
        /// ONNX Runtime's message.
        message: String,
    },
    /// A graph's declared input/output disagrees with the manifest or the other graph.
    #[error("{graph}: tensor `{tensor}`: {problem}")]
    Tensor {
        /// `encoder.onnx` or `expert.onnx`.
        graph: &'static str,
        /// Tensor name.
        tensor: String,
        /// What is wrong.
        problem: String,
    },
    /// ONNX Runtime itself could not be loaded or initialised.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
}

fn manifest_err(field: impl Into<String>, problem: impl Into<String>) -> BundleError {
    BundleError::Manifest { field: field.into(), problem: problem.into() }
}

/// One source of numbers in the state vector, in manifest order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StateField {
    /// Joint positions, `n_joints` values.
    Q,
    /// Joint velocities, `n_joints` values.
    Qd,
    /// EE position, 3.
    EePos,
    /// EE quaternion (w, x, y, z), 4.
    EeQuat,
    /// Gripper opening, 1.
    Gripper,
    /// Task object position, 3.
    Object,
    /// Task goal position, 3.
    Goal,
}

impl StateField {
    /// Manifest spellings.
    pub const NAMES: [(&'static str, StateField); 7] = [
        ("q", StateField::Q),
        ("qd", StateField::Qd),
        ("ee_pos", StateField::EePos),
        ("ee_quat", StateField::EeQuat),
        ("gripper", StateField::Gripper),
        ("object", StateField::Object),
        ("goal", StateField::Goal),
    ];

    fn parse(s: &str) -> Option<Self> {
        Self::NAMES.iter().find(|(n, _)| *n == s).map(|(_, f)| *f)
    }

    /// Number of values this field contributes.
    pub fn width(self, n_joints: usize) -> usize {
        match self {
            StateField::Q | StateField::Qd => n_joints,
            StateField::EePos | StateField::Object | StateField::Goal => 3,
            StateField::EeQuat => 4,
            StateField::Gripper => 1,
        }
    }

    /// Append this field of `obs` (as f32) to `out` starting at `at`; returns the new offset.
    /// The caller sized `out` from [`Manifest::state_dim`].
    pub fn write(self, obs: &Observation, n_joints: usize, out: &mut [f32], at: usize) -> usize {
        let src: &[f64] = match self {
            StateField::Q => &obs.q[..n_joints],
            StateField::Qd => &obs.qd[..n_joints],
            StateField::EePos => &obs.ee_pos,
            StateField::EeQuat => &obs.ee_quat,
            StateField::Gripper => core::slice::from_ref(&obs.gripper),
            StateField::Object => &obs.object,
            StateField::Goal => &obs.goal,
        };
        for (o, s) in out[at..at + src.len()].iter_mut().zip(src) {
            *o = *s as f32;
        }
        at + src.len()
    }
}

/// Tensor names inside the graphs (manifest `[tensors]`, every key optional).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TensorNames {
    /// Encoder input, f32 [1, S].
    pub state: String,
    /// Encoder input, i64 [1].
    pub task: String,
    /// Encoder output and expert input, f32, fixed shape [1, …].
    pub context: String,
    /// Encoder output, f32 [1, K, 3] (normalized).
    pub anchors: String,
    /// Expert input, f32 [1, T, D].
    pub z: String,
    /// Expert input, f32 [1].
    pub s: String,
    /// Expert output, f32 [1, T, D].
    pub v: String,
}

impl Default for TensorNames {
    fn default() -> Self {
        Self {
            state: "state".into(),
            task: "task".into(),
            context: "context".into(),
            anchors: "anchors".into(),
            z: "z".into(),
            s: "s".into(),
            v: "v".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawManifest {
    format: String,
    name: String,
    version: String,
    chunk: RawChunk,
    #[serde(default)]
    flow: RawFlow,
    state: RawState,
    action: RawStats,
    anchors: RawStats,
    #[serde(default)]
    tensors: TensorNames,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChunk {
    t: usize,
    d: usize,
    k: usize,
    step_period_ms: f64,
    #[serde(default = "default_layout")]
    layout: String,
}

fn default_layout() -> String {
    "corridor-v1".into()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFlow {
    #[serde(default = "default_steps")]
    steps: usize,
}

impl Default for RawFlow {
    fn default() -> Self {
        Self { steps: default_steps() }
    }
}

fn default_steps() -> usize {
    10
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawState {
    fields: Vec<String>,
    #[serde(default = "default_joints")]
    n_joints: usize,
    mean: Vec<f64>,
    std: Vec<f64>,
}

fn default_joints() -> usize {
    7
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStats {
    mean: Vec<f64>,
    std: Vec<f64>,
}

/// Normalization statistics `x_norm = (x − mean) / std`, stored as f32 (the graphs' dtype).
#[derive(Clone, Debug, PartialEq)]
pub struct Stats {
    /// Per-component mean.
    pub mean: Vec<f32>,
    /// Per-component standard deviation (> 0).
    pub std: Vec<f32>,
}

/// A checked manifest.
#[derive(Clone, Debug, PartialEq)]
pub struct Manifest {
    /// Model name.
    pub name: String,
    /// Model version.
    pub version: String,
    /// Chunk length T.
    pub t: usize,
    /// Extended-action width D.
    pub d: usize,
    /// Anchor count K.
    pub k: usize,
    /// Chunk step period (ns).
    pub step_period_ns: u64,
    /// Flow (Euler) steps N.
    pub flow_steps: usize,
    /// State vector composition.
    pub state_fields: Vec<StateField>,
    /// Joints taken from `q`/`qd`.
    pub n_joints: usize,
    /// State normalization (length S).
    pub state: Stats,
    /// Action normalization (length D).
    pub action: Stats,
    /// Anchor normalization (length 3).
    pub anchors: Stats,
    /// Graph tensor names.
    pub tensors: TensorNames,
}

fn stats(field: &str, mean: Vec<f64>, std: Vec<f64>, len: usize) -> Result<Stats, BundleError> {
    if mean.len() != len {
        return Err(manifest_err(format!("{field}.mean"), format!("has {} values, expected {len}", mean.len())));
    }
    if std.len() != len {
        return Err(manifest_err(format!("{field}.std"), format!("has {} values, expected {len}", std.len())));
    }
    if let Some(i) = mean.iter().position(|x| !x.is_finite()) {
        return Err(manifest_err(format!("{field}.mean"), format!("value {i} is not finite")));
    }
    if let Some(i) = std.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
        return Err(manifest_err(format!("{field}.std"), format!("value {i} = {} is not a positive finite number", std[i])));
    }
    Ok(Stats { mean: mean.iter().map(|x| *x as f32).collect(), std: std.iter().map(|x| *x as f32).collect() })
}

impl Manifest {
    /// Parse and check a manifest text (`origin` names it in errors).
    pub fn parse(text: &str, origin: &Path) -> Result<Self, BundleError> {
        let raw: RawManifest =
            toml::from_str(text).map_err(|e| BundleError::ManifestSyntax { path: origin.to_path_buf(), message: e.to_string().replace('\n', " ") })?;
        if raw.format != BUNDLE_FORMAT {
            return Err(manifest_err("format", format!("`{}` is not `{BUNDLE_FORMAT}`", raw.format)));
        }
        let c = &raw.chunk;
        if !(1..=T_MAX).contains(&c.t) {
            return Err(manifest_err("chunk.t", format!("T = {} not in 1..={T_MAX}", c.t)));
        }
        if !(layout::D_MIN..=D_MAX).contains(&c.d) {
            return Err(manifest_err("chunk.d", format!("D = {} not in {}..={D_MAX}", c.d, layout::D_MIN)));
        }
        if c.k == 0 || c.k > K_MAX || c.k > c.t {
            return Err(manifest_err("chunk.k", format!("K = {} not in 1..=min({K_MAX}, T)", c.k)));
        }
        if c.layout != "corridor-v1" {
            return Err(manifest_err(
                "chunk.layout",
                format!("`{}` unknown; only `corridor-v1` (dpos 0..3, drot 3..6, gripper 6, dp 7..10) is defined", c.layout),
            ));
        }
        if !(c.step_period_ms.is_finite() && c.step_period_ms >= 1.0 && c.step_period_ms <= 1000.0) {
            return Err(manifest_err("chunk.step_period_ms", format!("{} not in [1, 1000]", c.step_period_ms)));
        }
        if raw.flow.steps == 0 || raw.flow.steps > 1000 {
            return Err(manifest_err("flow.steps", format!("N = {} not in 1..=1000", raw.flow.steps)));
        }
        let n_joints = raw.state.n_joints;
        if n_joints == 0 || n_joints > JOINTS_MAX {
            return Err(manifest_err("state.n_joints", format!("{n_joints} not in 1..={JOINTS_MAX}")));
        }
        if raw.state.fields.is_empty() {
            return Err(manifest_err("state.fields", "is empty"));
        }
        let mut state_fields = Vec::with_capacity(raw.state.fields.len());
        for (i, f) in raw.state.fields.iter().enumerate() {
            let Some(sf) = StateField::parse(f) else {
                let names: Vec<&str> = StateField::NAMES.iter().map(|(n, _)| *n).collect();
                return Err(manifest_err(format!("state.fields[{i}]"), format!("`{f}` is not one of {names:?}")));
            };
            if state_fields.contains(&sf) {
                return Err(manifest_err(format!("state.fields[{i}]"), format!("`{f}` listed twice")));
            }
            state_fields.push(sf);
        }
        let s_dim: usize = state_fields.iter().map(|f| f.width(n_joints)).sum();
        let state = stats("state", raw.state.mean, raw.state.std, s_dim)?;
        let action = stats("action", raw.action.mean, raw.action.std, c.d)?;
        let anchors = stats("anchors", raw.anchors.mean, raw.anchors.std, 3)?;
        Ok(Self {
            name: raw.name,
            version: raw.version,
            t: c.t,
            d: c.d,
            k: c.k,
            step_period_ns: (c.step_period_ms * 1e6).round() as u64,
            flow_steps: raw.flow.steps,
            state_fields,
            n_joints,
            state,
            action,
            anchors,
            tensors: raw.tensors,
        })
    }

    /// Read `dir/manifest.toml`.
    pub fn load(dir: &Path) -> Result<Self, BundleError> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| BundleError::Io { path: path.clone(), source })?;
        Self::parse(&text, &path)
    }

    /// Length S of the state vector.
    pub fn state_dim(&self) -> usize {
        self.state_fields.iter().map(|f| f.width(self.n_joints)).sum()
    }
}

/// A bundle folder whose manifest has been read and whose graph files exist.
#[derive(Clone, Debug)]
pub struct Bundle {
    /// The folder.
    pub dir: PathBuf,
    /// The checked manifest.
    pub manifest: Manifest,
    /// `dir/encoder.onnx`.
    pub encoder: PathBuf,
    /// `dir/expert.onnx`.
    pub expert: PathBuf,
}

impl Bundle {
    /// Read the manifest and check that both graph files are present and readable.
    pub fn open(dir: &Path) -> Result<Self, BundleError> {
        if !dir.is_dir() {
            return Err(BundleError::Io {
                path: dir.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "bundle folder not found"),
            });
        }
        let manifest = Manifest::load(dir)?;
        let encoder = dir.join(ENCODER_FILE);
        let expert = dir.join(EXPERT_FILE);
        for p in [&encoder, &expert] {
            std::fs::File::open(p).map_err(|source| BundleError::Io { path: p.clone(), source })?;
        }
        Ok(Self { dir: dir.to_path_buf(), manifest, encoder, expert })
    }
}
