//! # corridor-bundle — the policy bundle, checked without ONNX Runtime
//!
//! A bundle is a folder with `encoder.onnx`, `expert.onnx` and `manifest.toml`. This crate
//! reads and checks the manifest on its own (internal consistency) and checks that both graph
//! files are whole ONNX files ([`Bundle::open`]). The policy process (`corridor-model`) then
//! checks the manifest against the graphs' declared inputs and outputs with ONNX Runtime; the
//! executor, which links no ONNX Runtime, refuses with the same checks every bundle the policy
//! process would refuse on these grounds. The format is the I/O contract documented in
//! `model/README.md`.

use std::path::{Path, PathBuf};

use corridor::msg::{layout, state_dim, StateField};
use corridor::{CorridorSpec, D_MAX, JOINTS_MAX, K_MAX, T_MAX};
use serde::Deserialize;

/// The `format` string this version reads.
pub const BUNDLE_FORMAT: &str = "corridor-policy-bundle/v1";
/// The widest Gaussian the sampler smooths a chunk with (steps); `[flow] smooth_sigma` must
/// lie in `[0, SMOOTH_SIGMA_MAX]`.
pub const SMOOTH_SIGMA_MAX: f64 = 10.0;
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
    /// A graph file is not a whole ONNX model (truncated, padded, or another kind of file).
    #[error("{file}: not a whole ONNX model: {problem}")]
    NotOnnx {
        /// The graph file.
        file: PathBuf,
        /// Where its framing breaks.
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
    Runtime(#[from] RuntimeError),
}

/// Why ONNX Runtime could not be used (the policy process's; this crate links no ONNX Runtime,
/// so its errors arrive boxed).
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// A thread panicked while it held the process's one ONNX Runtime environment.
    #[error("environment lock poisoned")]
    LockPoisoned,
    /// The shared library is not where it was asked for.
    #[error("library {} not found (run `make setup` or pass --ort-lib)", .0.display())]
    LibraryMissing(PathBuf),
    /// The shared library did not load.
    #[error("cannot load {}: {source}", .library.display())]
    Load {
        /// The library.
        library: PathBuf,
        /// ONNX Runtime's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A call into ONNX Runtime failed (environment, run options, tensors).
    #[error("{0}")]
    Call(#[source] Box<dyn std::error::Error + Send + Sync>),
}

fn manifest_err(field: impl Into<String>, problem: impl Into<String>) -> BundleError {
    BundleError::Manifest { field: field.into(), problem: problem.into() }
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
    anchors: RawAnchors,
    #[serde(default)]
    tensors: TensorNames,
    // Optional here only so that its absence gets an error of its own (below), not serde's.
    corridor: Option<CorridorSpec>,
    // The run-time corridor's calibrated tolerances: the executor's to read and check
    // (`corridor_executor::config::MonitorCalibration`); the policy only lets it through.
    #[serde(default)]
    #[allow(dead_code)]
    monitor: Option<toml::Table>,
    /// A vision policy's camera input (docs/vision.md); absent for a state policy.
    #[serde(default)]
    image: Option<RawImage>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawImage {
    #[serde(default = "default_image_input")]
    input: String,
    cameras: Vec<String>,
    width: u32,
    height: u32,
    cameras_hash: u64,
    #[serde(default = "default_max_age_ms")]
    max_age_ms: f64,
}

fn default_image_input() -> String {
    "image".into()
}

fn default_max_age_ms() -> f64 {
    100.0
}

/// A vision bundle's camera input (manifest `[image]`): the encoder takes the frame's bytes as
/// they travel, uint8 `[1, views, height, width, 3]`, under the tensor name `input`.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageInput {
    /// Encoder input name.
    pub input: String,
    /// Camera names, view order (what the policy was trained on).
    pub cameras: Vec<String>,
    /// What a frame must be to be used (cameras, size, the wall-clock age bound).
    pub spec: corridor::msg::FrameSpec,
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
    #[serde(default = "default_noise_scale")]
    noise_scale: f32,
    #[serde(default)]
    smooth_sigma: f64,
}

impl Default for RawFlow {
    fn default() -> Self {
        Self { steps: default_steps(), noise_scale: default_noise_scale(), smooth_sigma: 0.0 }
    }
}

fn default_noise_scale() -> f32 {
    1.0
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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAnchors {
    mean: Vec<f64>,
    std: Vec<f64>,
    /// `"head"` (default): the encoder's anchor output; `"chunk"`: derived from the sampled chunk.
    #[serde(default)]
    source: Option<String>,
    /// With `source = "chunk"`: `"step"` or `"segment_mean"`.
    #[serde(default)]
    label: Option<String>,
}

/// Where a chunk's anchors come from (manifest `[anchors] source`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnchorSource {
    /// The encoder's anchor head (the CorridorVLA policy).
    Head,
    /// A policy trained without an anchor head (an ablation): the anchors are read off its own
    /// sampled chunk's planned Δp, at the steps the bundle's `[corridor]` selection picks, with
    /// this label (docs/method.md, "Policies without an anchor head").
    Chunk(corridor::AnchorLabel),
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
    /// Scale of the initial noise z_1 (the sampling temperature; 1 = the trained
    /// distribution, 0 = the deterministic flow from z_1 = 0; docs/method.md, "Sampling").
    pub noise_scale: f32,
    /// Standard deviation [chunk steps] of the Gaussian chunk smoothing applied to the
    /// sampled chunk's motion columns; 0 = none (docs/method.md, "Chunk smoothing").
    pub smooth_sigma: f64,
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
    /// Where the anchors come from.
    pub anchor_source: AnchorSource,
    /// Graph tensor names.
    pub tensors: TensorNames,
    /// The corridor the policy was trained with (`[corridor]`): what the executor checks its
    /// chunks against.
    pub corridor: CorridorSpec,
    /// The camera input of a vision policy (`[image]`); `None` for a state policy.
    pub image: Option<ImageInput>,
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

fn image_input(im: RawImage) -> Result<ImageInput, BundleError> {
    use corridor::msg::{cameras_hash, FrameSpec, IMAGE_PIXELS_MAX, VIEWS_MAX};
    let views = im.cameras.len();
    if views == 0 || views > VIEWS_MAX {
        return Err(manifest_err("image.cameras", format!("{views} cameras; 1..={VIEWS_MAX} fit a frame")));
    }
    if im.width == 0 || im.height == 0 || (im.width as usize) * (im.height as usize) > IMAGE_PIXELS_MAX {
        return Err(manifest_err("image.width", format!("{}x{} is not within 1..={IMAGE_PIXELS_MAX} pixels", im.width, im.height)));
    }
    let names: Vec<&str> = im.cameras.iter().map(String::as_str).collect();
    let hash = cameras_hash(&names);
    if hash != im.cameras_hash {
        return Err(manifest_err("image.cameras_hash", format!("{} is not the hash of the cameras {:?} ({hash})", im.cameras_hash, im.cameras)));
    }
    if !(im.max_age_ms.is_finite() && (0.0..=10_000.0).contains(&im.max_age_ms)) {
        return Err(manifest_err("image.max_age_ms", format!("{} not in [0, 10000]", im.max_age_ms)));
    }
    let spec = FrameSpec { cameras_hash: hash, views: views as u32, width: im.width, height: im.height, max_age_ns: (im.max_age_ms * 1e6).round() as u64 };
    Ok(ImageInput { input: im.input, cameras: im.cameras, spec })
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
        if !(raw.flow.noise_scale.is_finite() && (0.0..=1.0).contains(&raw.flow.noise_scale)) {
            return Err(manifest_err("flow.noise_scale", format!("{} not in [0, 1]", raw.flow.noise_scale)));
        }
        if !(raw.flow.smooth_sigma.is_finite() && (0.0..=SMOOTH_SIGMA_MAX).contains(&raw.flow.smooth_sigma)) {
            return Err(manifest_err("flow.smooth_sigma", format!("{} not in [0, {}] steps", raw.flow.smooth_sigma, SMOOTH_SIGMA_MAX)));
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
            let Some(sf) = StateField::from_name(f) else {
                return Err(manifest_err(format!("state.fields[{i}]"), format!("`{f}` is not one of {:?}", StateField::NAMES)));
            };
            if state_fields.contains(&sf) {
                return Err(manifest_err(format!("state.fields[{i}]"), format!("`{f}` listed twice")));
            }
            state_fields.push(sf);
        }
        let s_dim = state_dim(&state_fields, n_joints);
        let state = stats("state", raw.state.mean, raw.state.std, s_dim)?;
        let action = stats("action", raw.action.mean, raw.action.std, c.d)?;
        let anchor_source = match (raw.anchors.source.as_deref(), raw.anchors.label.as_deref()) {
            (None | Some("head"), None) => AnchorSource::Head,
            (None | Some("head"), Some(_)) => return Err(manifest_err("anchors.label", "only meaningful with source = \"chunk\"")),
            (Some("chunk"), Some(l)) => AnchorSource::Chunk(corridor::AnchorLabel::from_name(l).ok_or_else(|| {
                manifest_err("anchors.label", format!("`{l}` is not one of {:?}", corridor::AnchorLabel::NAMES))
            })?),
            (Some("chunk"), None) => return Err(manifest_err("anchors.label", "missing (source = \"chunk\" needs \"step\" or \"segment_mean\")")),
            (Some(other), _) => return Err(manifest_err("anchors.source", format!("`{other}` is not \"head\" or \"chunk\""))),
        };
        let anchors = stats("anchors", raw.anchors.mean, raw.anchors.std, 3)?;
        // The values were checked when the table was read (`CorridorSpec`'s Deserialize).
        let Some(corridor) = raw.corridor else {
            return Err(manifest_err(
                "corridor",
                format!("section missing: a bundle names the corridor it was trained with ({})", CorridorSpec::KEYS.join(", ")),
            ));
        };
        if corridor.k != c.k {
            return Err(manifest_err("corridor.k", format!("K = {} disagrees with chunk.k = {}", corridor.k, c.k)));
        }
        let image = match raw.image {
            None => None,
            Some(im) => Some(image_input(im)?),
        };
        Ok(Self {
            image,
            name: raw.name,
            version: raw.version,
            t: c.t,
            d: c.d,
            k: c.k,
            step_period_ns: (c.step_period_ms * 1e6).round() as u64,
            flow_steps: raw.flow.steps,
            noise_scale: raw.flow.noise_scale,
            smooth_sigma: raw.flow.smooth_sigma,
            anchor_source,
            state_fields,
            n_joints,
            state,
            action,
            anchors,
            tensors: raw.tensors,
            corridor,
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
        state_dim(&self.state_fields, self.n_joints)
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

/// Which graph files a check requires.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Graphs {
    /// Both must be present and whole (the policy process, which runs them).
    Required,
    /// Those present must be whole; a manifest-only folder passes (the executor, which runs no
    /// graph: e.g. the manifest a PyTorch checkpoint's server writes for it).
    IfPresent,
}

impl Bundle {
    /// Read the manifest and check that both graph files are present and whole ONNX models.
    pub fn open(dir: &Path) -> Result<Self, BundleError> {
        let manifest = Self::check(dir, Graphs::Required)?;
        Ok(Self { dir: dir.to_path_buf(), manifest, encoder: dir.join(ENCODER_FILE), expert: dir.join(EXPERT_FILE) })
    }

    /// The one validation of a bundle folder: the manifest, and the graph files as `graphs`
    /// says. Returns the checked manifest.
    pub fn check(dir: &Path, graphs: Graphs) -> Result<Manifest, BundleError> {
        if !dir.is_dir() {
            return Err(BundleError::Io {
                path: dir.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "bundle folder not found"),
            });
        }
        let manifest = Manifest::load(dir)?;
        for p in [dir.join(ENCODER_FILE), dir.join(EXPERT_FILE)] {
            if graphs == Graphs::IfPresent && !p.exists() {
                continue;
            }
            let bytes = std::fs::read(&p).map_err(|source| BundleError::Io { path: p.clone(), source })?;
            onnx_framing(&bytes).map_err(|problem| BundleError::NotOnnx { file: p.clone(), problem })?;
        }
        Ok(manifest)
    }
}

/// Whether `bytes` is a whole ONNX `ModelProto` at its top level: a protobuf message whose
/// every field (tag, wire type, length) fits exactly within the file, with an `ir_version`
/// (field 1) and a graph (field 7). A truncated, padded or foreign file fails; the graph's
/// contents are ONNX Runtime's to check.
pub fn onnx_framing(bytes: &[u8]) -> Result<(), String> {
    fn varint(b: &[u8], at: &mut usize) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = *b.get(*at).ok_or_else(|| format!("a varint runs past the end at byte {at}"))?;
            *at += 1;
            v |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(format!("a varint longer than 10 bytes ends at byte {at}"))
    }
    let (mut at, mut ir_version, mut graph) = (0usize, false, false);
    if bytes.is_empty() {
        return Err("the file is empty".into());
    }
    while at < bytes.len() {
        let start = at;
        let tag = varint(bytes, &mut at)?;
        let (field, wire) = (tag >> 3, tag & 7);
        let skip = match wire {
            0 => {
                varint(bytes, &mut at)?;
                0
            }
            1 => 8,
            2 => usize::try_from(varint(bytes, &mut at)?).map_err(|_| format!("field {field} at byte {start}: length does not fit"))?,
            5 => 4,
            w => return Err(format!("field {field} at byte {start} has wire type {w}, which a ModelProto does not use")),
        };
        if field == 0 {
            return Err(format!("field number 0 at byte {start}"));
        }
        at = at.checked_add(skip).filter(|&end| end <= bytes.len()).ok_or_else(|| format!("field {field} at byte {start} runs past the end of the file ({} bytes)", bytes.len()))?;
        ir_version |= field == 1 && wire == 0;
        graph |= field == 7 && wire == 2;
    }
    match (ir_version, graph) {
        (true, true) => Ok(()),
        (false, _) => Err("no ir_version".into()),
        (_, false) => Err("no graph".into()),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_shipped_graphs_are_whole_onnx_files_and_cut_ones_are_not() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/bundles/default");
        for f in [ENCODER_FILE, EXPERT_FILE] {
            let b = std::fs::read(dir.join(f)).unwrap();
            assert_eq!(onnx_framing(&b), Ok(()), "{f}");
            for cut in [1, 100, b.len() / 2, b.len() - 1] {
                assert!(onnx_framing(&b[..cut]).is_err(), "{f} cut to {cut} bytes accepted");
            }
            let mut padded = b.clone();
            padded.extend_from_slice(&[0xff; 3]);
            assert!(onnx_framing(&padded).is_err(), "{f} with trailing bytes accepted");
        }
        assert!(onnx_framing(b"").is_err());
        assert!(onnx_framing(b"format = \"not onnx\"\n").is_err());
    }

    const CORRIDOR: &str = "[corridor]\nselection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 3\n";

    /// A valid manifest (T = 50, K = 3, state `q, gripper`: S = 8) followed by `corridor`.
    fn manifest(corridor: &str) -> String {
        let ones = |n: usize| format!("[{}]", vec!["1.0"; n].join(", "));
        let zeros = |n: usize| format!("[{}]", vec!["0.0"; n].join(", "));
        format!(
            "format = \"{BUNDLE_FORMAT}\"\nname = \"t\"\nversion = \"0\"\n\
             [chunk]\nt = 50\nd = 10\nk = 3\nstep_period_ms = 50.0\n\
             [state]\nfields = [\"q\", \"gripper\"]\nn_joints = 7\nmean = {}\nstd = {}\n\
             [action]\nmean = {}\nstd = {}\n\
             [anchors]\nmean = {}\nstd = {}\n{corridor}",
            zeros(8),
            ones(8),
            zeros(10),
            ones(10),
            zeros(3),
            ones(3)
        )
    }

    fn parse(corridor: &str) -> Result<Manifest, String> {
        Manifest::parse(&manifest(corridor), Path::new("bundle/manifest.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn the_corridor_section_is_read() {
        let m = parse(CORRIDOR).unwrap();
        assert_eq!(m.corridor, CorridorSpec::from_keys("rdp", Some(0.001), "increment", 1.0, 3).unwrap());
        assert_eq!(m.state_dim(), 8);
        assert_eq!(m.state_fields, [StateField::Q, StateField::Gripper]);
        let u = parse("[corridor]\nselection = \"uniform\"\nspace = \"position\"\nsigma = 0.5\nk = 3\n").unwrap();
        assert_eq!(u.corridor.rdp_epsilon(), None);
    }

    #[test]
    fn a_missing_or_bad_corridor_section_is_refused_naming_the_key() {
        let e = parse("").unwrap_err();
        assert!(e.starts_with("manifest field `corridor`: section missing") && e.contains("selection, rdp_epsilon, space, sigma, k"), "{e}");
        let bad = |from: &str, to: &str| parse(&CORRIDOR.replacen(from, to, 1)).unwrap_err();
        let cases = [
            (bad("\"rdp\"", "\"rpd\""), "`selection` = \"rpd\" is not one of"),
            (bad("\"increment\"", "\"joint\""), "`space` = \"joint\" is not one of"),
            (bad("rdp_epsilon = 0.001\n", ""), "`rdp_epsilon` (metres) is required"),
            (bad("0.001", "-1.0"), "`rdp_epsilon` = -1 must be finite and >= 0"),
            (bad("sigma = 1.0", "sigma = -2.0"), "`sigma` = -2 must be finite and >= 0"),
            (bad("sigma = 1.0\n", ""), "missing field `sigma`"),
            (bad("k = 3", "k = 9"), "`k` = 9 is not in 1..=8"),
            (bad("k = 3", "k = 3\nalpha = 2.0"), "unknown field `alpha`"),
            (bad("k = 3", "k = 2"), "manifest field `corridor.k`: K = 2 disagrees with chunk.k = 3"),
        ];
        for (e, want) in cases {
            assert!(e.contains(want), "got {e:?}, want it to contain {want:?}");
            assert!(e.contains("manifest.toml") || e.contains("corridor"), "{e}");
        }
    }

    #[test]
    fn the_anchor_source_is_read_and_checked() {
        // `manifest()` puts its argument right after `[anchors] std`, so these keys land there.
        assert_eq!(parse(CORRIDOR).unwrap().anchor_source, AnchorSource::Head);
        let with = |keys: &str| parse(&format!("{keys}{CORRIDOR}"));
        assert_eq!(with("source = \"head\"\n").unwrap().anchor_source, AnchorSource::Head);
        assert_eq!(with("source = \"chunk\"\nlabel = \"segment_mean\"\n").unwrap().anchor_source, AnchorSource::Chunk(corridor::AnchorLabel::SegmentMean));
        assert_eq!(with("source = \"chunk\"\nlabel = \"step\"\n").unwrap().anchor_source, AnchorSource::Chunk(corridor::AnchorLabel::Step));
        let cases = [
            (with("source = \"chunk\"\n"), "manifest field `anchors.label`: missing"),
            (with("source = \"chunk\"\nlabel = \"median\"\n"), "`median` is not one of"),
            (with("label = \"step\"\n"), "only meaningful with source = \"chunk\""),
            (with("source = \"oracle\"\n"), "manifest field `anchors.source`: `oracle`"),
        ];
        for (r, want) in cases {
            let e = r.unwrap_err();
            assert!(e.contains(want), "got {e:?}, want it to contain {want:?}");
        }
    }
}
