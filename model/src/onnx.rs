//! The ONNX policy: encoder once per chunk, expert N times in the flow-matching sampler.
//!
//! Sampler (docs/method.md, SmolVLA/LeRobot convention `z_s = (1−s)x + sξ`, s = 1 is noise):
//!
//! ```text
//! context, anchors_n = encoder(normalize(state), task)
//! z ← ξ ~ N(0, I)  (T×D, seeded ChaCha8)          s ← 1
//! repeat N times:  z ← z − Δ · expert(context, z, s);  s ← s − Δ        (Δ = 1/N)
//! actions = z ⊙ action_std + action_mean      anchors = anchors_n ⊙ anchor_std + anchor_mean
//! ```
//!
//! With real-time chunking's guidance on (`OnnxOptions::rtc`) and a plan reported in the
//! observation, each step also steers the rows the soft mask W weights toward that plan Y
//! (normalized): by inpainting, `z ← W·((1−s')Y + s'ξ) + (1−W)·(z − Δ·v)` with s' the flow time
//! after the step and ξ the chunk's noise, or by the paper's pull
//! `z ← z − Δ·v + Δ·min(β, (1−τ)/(τ r²))·W⊙(Y − (z − s·v))`, τ = 1 − s, with the identity in place
//! of the Jacobian, which ONNX Runtime cannot give ([`crate::chunking::GuideMethod`], docs/method.md).
//!
//! Sessions, input tensors and (pre-allocated) output tensors are created once in
//! [`OnnxPolicy::load`] and reused for every chunk.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use corridor::msg::{layout, ActionChunk, Observation};
use ort::environment::Environment;
use ort::memory::Allocator;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session};
use ort::value::{Outlet, Tensor, TensorElementType, ValueType};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::chunking::GuideMethod;
use crate::bundle::{AnchorSource, Bundle, BundleError, Manifest, ENCODER_FILE, EXPERT_FILE};
use corridor_bundle::RuntimeError;
use crate::noise::fill_standard_normal;
use crate::policy::{ChunkShape, InferError, Policy};

/// How to run the bundle.
#[derive(Clone, Debug)]
pub struct OnnxOptions {
    /// `libonnxruntime.so` to load; `None`: [`default_ort_lib`].
    pub ort_lib: Option<PathBuf>,
    /// Intra-op threads per session (default 1: the policy shares the machine with a
    /// real-time executor).
    pub intra_threads: usize,
    /// Seed of the noise generator.
    pub seed: u64,
    /// Real-time chunking's guidance: steers the sampler toward the plan an observation
    /// reports over their overlap ([`crate::chunking`]); `None`: unguided.
    pub rtc: Option<crate::chunking::RtcGuide>,
}

impl Default for OnnxOptions {
    fn default() -> Self {
        Self { ort_lib: None, intra_threads: 1, seed: 0, rtc: None }
    }
}

/// The ONNX Runtime library: `$ORT_DYLIB_PATH` at run time, else the path `make setup` baked in
/// at build time (`.cargo/config.toml`), else `libonnxruntime.so` from the loader's search path.
pub fn default_ort_lib() -> PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return PathBuf::from(p);
    }
    match option_env!("ORT_DYLIB_PATH") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from("libonnxruntime.so"),
    }
}

/// A failed ONNX Runtime call as the bundle's error.
fn ort_call(e: ort::Error) -> BundleError {
    RuntimeError::Call(e.into()).into()
}

/// ONNX Runtime allows one environment per process; every policy in the process shares it.
static ENV: Mutex<Option<Environment>> = Mutex::new(None);

fn environment(lib: &Path) -> Result<Environment, BundleError> {
    let mut guard = ENV.lock().map_err(|_| BundleError::from(RuntimeError::LockPoisoned))?;
    if let Some(env) = guard.as_ref() {
        return Ok(env.clone());
    }
    if !lib.exists() && lib.components().count() > 1 {
        return Err(RuntimeError::LibraryMissing(lib.to_path_buf()).into());
    }
    let env = ort::init_from(lib)
        .map_err(|e| RuntimeError::Load { library: lib.to_path_buf(), source: e.into() })?
        .with_name("corridor-policy")
        .with_telemetry(false)
        .build()
        .map_err(ort_call)?;
    *guard = Some(env.clone());
    Ok(env)
}

/// One expected tensor of a graph's contract. `dims[i] = None` means "any" (used for the batch
/// dimension only where noted); graphs may declare a dimension as dynamic (−1).
struct Expect<'a> {
    name: &'a str,
    ty: TensorElementType,
    dims: Vec<i64>,
    why: &'a str,
}

fn describe(outlets: &[Outlet]) -> String {
    let names: Vec<&str> = outlets.iter().map(|o| o.name()).collect();
    format!("{names:?}")
}

fn check_contract(graph: &'static str, kind: &str, outlets: &[Outlet], expected: &[Expect<'_>], allow_extra: bool) -> Result<(), BundleError> {
    for e in expected {
        let Some(o) = outlets.iter().find(|o| o.name() == e.name) else {
            return Err(BundleError::Tensor {
                graph,
                tensor: e.name.to_string(),
                problem: format!("no such {kind} (the graph's {kind}s are {})", describe(outlets)),
            });
        };
        let err = |problem: String| BundleError::Tensor { graph, tensor: e.name.to_string(), problem };
        let ValueType::Tensor { ty, shape, .. } = o.dtype() else {
            return Err(err(format!("is not a tensor ({:?})", o.dtype())));
        };
        if *ty != e.ty {
            return Err(err(format!("dtype is {ty}, the contract needs {}", e.ty)));
        }
        let dims: &[i64] = shape;
        if dims.len() != e.dims.len() {
            return Err(err(format!("shape {dims:?} has rank {}, the contract needs {:?} ({})", dims.len(), e.dims, e.why)));
        }
        for (i, (&g, &want)) in dims.iter().zip(&e.dims).enumerate() {
            // −1: dynamic in the graph, fixed by us at run time.
            if g != -1 && g != want {
                return Err(err(format!("dimension {i} is {g} in shape {dims:?}, the contract needs {:?} ({})", e.dims, e.why)));
            }
        }
    }
    if !allow_extra {
        if let Some(o) = outlets.iter().find(|o| !expected.iter().any(|e| e.name == o.name())) {
            return Err(BundleError::Tensor {
                graph,
                tensor: o.name().to_string(),
                problem: format!("unexpected {kind}; the contract's {kind}s are {:?}", expected.iter().map(|e| e.name).collect::<Vec<_>>()),
            });
        }
    }
    Ok(())
}

fn session(env: &Environment, path: &Path, threads: usize) -> Result<Session, BundleError> {
    let graph_err = |message: String| BundleError::Graph { file: path.to_path_buf(), message };
    let mut b = Session::builder(env)
        .map_err(|e| graph_err(e.to_string()))?
        .with_intra_threads(threads)
        .map_err(|e| graph_err(e.to_string()))?
        .with_inter_threads(1)
        .map_err(|e| graph_err(e.to_string()))?
        // Fusions, not the NCHWc layout of level 3: its convolution kernels block by the CPU's
        // vector width, so a vision encoder gave other bits on AVX-512 and AVX2 (docs/
        // reproducibility.md; state bundles give the same bits at both levels).
        .with_optimization_level(GraphOptimizationLevel::Level2)
        .map_err(|e| graph_err(e.to_string()))?;
    b.commit_from_file(path).map_err(|e| graph_err(e.to_string().replace('\n', " ")))
}

fn tensor_f32(shape: &[usize]) -> Result<Tensor<f32>, BundleError> {
    let n: usize = shape.iter().product();
    let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
    Tensor::from_array((dims, vec![0.0f32; n])).map_err(ort_call)
}

fn output_f32(shape: &[usize]) -> Result<Tensor<f32>, BundleError> {
    Tensor::<f32>::new(&Allocator::default(), shape.to_vec()).map_err(ort_call)
}

/// A loaded bundle ready to sample chunks.
pub struct OnnxPolicy {
    manifest: Manifest,
    encoder: Session,
    expert: Session,
    encoder_run: RunOptions<HasSelectedOutputs>,
    expert_run: RunOptions<HasSelectedOutputs>,
    state: Tensor<f32>,
    task: Tensor<i64>,
    /// A vision bundle's frame, uint8 [1, V, H, W, 3] (`[image]`), as the frame carries it.
    image: Option<Tensor<u8>>,
    /// `set_image` was called since the last inference (a vision policy refuses to run on an
    /// old frame).
    image_fresh: bool,
    context: Tensor<f32>,
    z: Tensor<f32>,
    s: Tensor<f32>,
    noise: Vec<f32>,
    rng: ChaCha8Rng,
    /// `OnnxOptions::seed`: with the first observation of an episode it seeds that episode's
    /// noise stream ([`episode_noise_seed`]).
    base_seed: u64,
    /// `reset` was called (an episode started) and the episode's stream is not seeded yet.
    episode_pending: bool,
    context_shape: Vec<usize>,
    /// Workspace for the anchors of a bundle whose anchors come from its chunk
    /// (`AnchorSource::Chunk`), sized once here.
    selector: Box<corridor::AnchorSelector>,
    planned: [corridor::V3; corridor::T_MAX],
    /// The manifest's chunk smoothing (`None`: σ = 0).
    smoother: Option<crate::smooth::ChunkSmoother>,
    /// Real-time chunking's guidance (`None`: none).
    rtc: Option<crate::chunking::RtcGuide>,
    /// The guidance target (normalized, T×D) and the soft mask (per step), filled per chunk.
    guide_y: Vec<f32>,
    guide_w: Vec<f32>,
}

/// The noise seed of an episode: the policy's base seed mixed with what identifies the scene
/// at the episode's first chunk (task, cube and goal positions as observed). An episode's
/// samples then depend on its scene and on the policy's own answers, not on how many chunks
/// earlier episodes of the run drew (docs/method.md, "Evaluation").
pub fn episode_noise_seed(base: u64, obs: &Observation) -> u64 {
    // splitmix64 over the words, so that nearby positions give unrelated streams.
    fn mix(mut z: u64) -> u64 {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    let mut h = mix(base ^ 0x9E37_79B9_7F4A_7C15);
    let words = [u64::from(obs.task_id), obs.object[0].to_bits(), obs.object[1].to_bits(), obs.object[2].to_bits(), obs.goal[0].to_bits(), obs.goal[1].to_bits(), obs.goal[2].to_bits()];
    for w in words {
        h = mix(h ^ w);
    }
    h
}

impl std::fmt::Debug for OnnxPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPolicy").field("manifest", &self.manifest).field("context_shape", &self.context_shape).finish_non_exhaustive()
    }
}

impl OnnxPolicy {
    /// Open the bundle in `dir`, load both graphs, and check them against the manifest and
    /// each other. Every refusal names the file, manifest field or tensor at fault.
    pub fn load(dir: &Path, opts: &OnnxOptions) -> Result<Self, BundleError> {
        let bundle = Bundle::open(dir)?;
        let m = bundle.manifest.clone();
        let lib = opts.ort_lib.clone().unwrap_or_else(default_ort_lib);
        let env = environment(&lib)?;
        let threads = opts.intra_threads.max(1);
        let encoder = session(&env, &bundle.encoder, threads)?;
        let expert = session(&env, &bundle.expert, threads)?;
        let n = &m.tensors;
        let s_dim = m.state_dim() as i64;
        let (t, d, k) = (m.t as i64, m.d as i64, m.k as i64);

        let mut inputs = vec![
            Expect { name: &n.state, ty: TensorElementType::Float32, dims: vec![1, s_dim], why: "[1, S], S from manifest state.fields" },
            Expect { name: &n.task, ty: TensorElementType::Int64, dims: vec![1], why: "[1], the task id" },
        ];
        if let Some(im) = &m.image {
            let sp = &im.spec;
            inputs.push(Expect {
                name: &im.input,
                ty: TensorElementType::Uint8,
                dims: vec![1, i64::from(sp.views), i64::from(sp.height), i64::from(sp.width), 3],
                why: "[1, V, H, W, 3] uint8 from manifest image.cameras, image.height, image.width",
            });
        }
        check_contract(ENCODER_FILE, "input", encoder.inputs(), &inputs, false)?;
        // The context's shape comes from the encoder; it must be fully known (batch 1).
        let ctx_out = encoder.outputs().iter().find(|o| o.name() == n.context).ok_or_else(|| BundleError::Tensor {
            graph: ENCODER_FILE,
            tensor: n.context.clone(),
            problem: format!("no such output (the graph's outputs are {})", describe(encoder.outputs())),
        })?;
        let ctx_dims: Vec<i64> = match ctx_out.dtype() {
            ValueType::Tensor { shape, .. } => shape.iter().enumerate().map(|(i, &x)| if i == 0 && x == -1 { 1 } else { x }).collect(),
            other => {
                return Err(BundleError::Tensor { graph: ENCODER_FILE, tensor: n.context.clone(), problem: format!("is not a tensor ({other:?})") })
            }
        };
        if ctx_dims.is_empty() || ctx_dims[0] != 1 || ctx_dims.iter().any(|&x| x <= 0) {
            return Err(BundleError::Tensor {
                graph: ENCODER_FILE,
                tensor: n.context.clone(),
                problem: format!("shape {ctx_dims:?} must be static with batch 1, e.g. [1, C]"),
            });
        }
        check_contract(
            ENCODER_FILE,
            "output",
            encoder.outputs(),
            &[
                Expect { name: &n.context, ty: TensorElementType::Float32, dims: ctx_dims.clone(), why: "the context" },
                Expect { name: &n.anchors, ty: TensorElementType::Float32, dims: vec![1, k, 3], why: "[1, K, 3], K from manifest chunk.k" },
            ],
            true,
        )?;
        check_contract(
            EXPERT_FILE,
            "input",
            expert.inputs(),
            &[
                Expect { name: &n.context, ty: TensorElementType::Float32, dims: ctx_dims.clone(), why: "the encoder's context output" },
                Expect { name: &n.z, ty: TensorElementType::Float32, dims: vec![1, t, d], why: "[1, T, D] from manifest chunk.t, chunk.d" },
                Expect { name: &n.s, ty: TensorElementType::Float32, dims: vec![1], why: "[1], the flow time" },
            ],
            false,
        )?;
        check_contract(
            EXPERT_FILE,
            "output",
            expert.outputs(),
            &[Expect { name: &n.v, ty: TensorElementType::Float32, dims: vec![1, t, d], why: "[1, T, D] from manifest chunk.t, chunk.d" }],
            true,
        )?;

        let context_shape: Vec<usize> = ctx_dims.iter().map(|&x| x as usize).collect();
        let (tu, du, ku) = (m.t, m.d, m.k);
        let rt = ort_call;
        let encoder_run = RunOptions::new().map_err(rt)?.with_outputs(
            OutputSelector::no_default()
                .with(n.context.clone())
                .with(n.anchors.clone())
                .preallocate(n.context.clone(), output_f32(&context_shape)?)
                .preallocate(n.anchors.clone(), output_f32(&[1, ku, 3])?),
        );
        let expert_run = RunOptions::new()
            .map_err(rt)?
            .with_outputs(OutputSelector::no_default().with(n.v.clone()).preallocate(n.v.clone(), output_f32(&[1, tu, du])?));
        let task = Tensor::from_array((vec![1i64], vec![0i64])).map_err(rt)?;
        let image = match &m.image {
            Some(im) => {
                let sp = &im.spec;
                let dims = vec![1i64, i64::from(sp.views), i64::from(sp.height), i64::from(sp.width), 3];
                Some(Tensor::from_array((dims, vec![0u8; sp.bytes()])).map_err(rt)?)
            }
            None => None,
        };
        Ok(Self {
            image,
            image_fresh: false,
            state: tensor_f32(&[1, m.state_dim()])?,
            task,
            context: tensor_f32(&context_shape)?,
            z: tensor_f32(&[1, tu, du])?,
            s: tensor_f32(&[1])?,
            noise: vec![0.0; tu * du],
            rng: ChaCha8Rng::seed_from_u64(opts.seed),
            base_seed: opts.seed,
            episode_pending: false,
            context_shape,
            selector: Box::new(corridor::AnchorSelector::new()),
            planned: [[0.0; 3]; corridor::T_MAX],
            smoother: crate::smooth::ChunkSmoother::new(m.t, m.smooth_sigma),
            rtc: opts.rtc,
            guide_y: vec![0.0; tu * du],
            guide_w: vec![0.0; tu],
            encoder,
            expert,
            encoder_run,
            expert_run,
            manifest: m,
        })
    }

    /// The manifest in force.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Shape of the context tensor, as the encoder declares it.
    pub fn context_shape(&self) -> &[usize] {
        &self.context_shape
    }

    /// The initial noise z_1 (normalized, T×D row-major) of the most recent chunk.
    pub fn last_noise(&self) -> &[f32] {
        &self.noise
    }

    /// Restart the noise stream from `seed`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    fn encode(&mut self, obs: &Observation) -> Result<[[f32; 3]; corridor::K_MAX], InferError> {
        let m = &self.manifest;
        let rt = |e: ort::Error| InferError::Runtime(e.to_string());
        {
            let (_, st) = self.state.try_extract_tensor_mut::<f32>().map_err(rt)?;
            corridor::msg::write_state(&m.state_fields, obs, m.n_joints, st).map_err(|e| InferError::Observation(e.to_string()))?;
            for ((x, mean), std) in st.iter_mut().zip(&m.state.mean).zip(&m.state.std) {
                *x = (*x - mean) / std;
            }
            if st.iter().any(|x| !x.is_finite()) {
                return Err(InferError::Observation("normalized state is not finite".into()));
            }
            let (_, task) = self.task.try_extract_tensor_mut::<i64>().map_err(rt)?;
            task[0] = i64::from(obs.task_id);
        }
        let n = &m.tensors;
        let out = match (&self.image, &m.image) {
            (Some(img), Some(im)) => {
                if !self.image_fresh {
                    return Err(InferError::Observation("a vision policy needs the observation's frame (none was set)".into()));
                }
                self.image_fresh = false;
                self.encoder.run_with_options(ort::inputs![n.state.as_str() => &self.state, n.task.as_str() => &self.task, im.input.as_str() => img], &self.encoder_run)
            }
            _ => self.encoder.run_with_options(ort::inputs![n.state.as_str() => &self.state, n.task.as_str() => &self.task], &self.encoder_run),
        }
        .map_err(rt)?;
        let ctx = out.get(n.context.as_str()).ok_or_else(|| InferError::Runtime(format!("encoder returned no `{}`", n.context)))?;
        let (_, ctx) = ctx.try_extract_tensor::<f32>().map_err(rt)?;
        if ctx.iter().any(|x| !x.is_finite()) {
            return Err(InferError::NonFiniteOutput { tensor: "context" });
        }
        let (_, dst) = self.context.try_extract_tensor_mut::<f32>().map_err(rt)?;
        if dst.len() != ctx.len() {
            return Err(InferError::Runtime(format!("encoder `{}` has {} values, expected {}", n.context, ctx.len(), dst.len())));
        }
        dst.copy_from_slice(ctx);
        let an = out.get(n.anchors.as_str()).ok_or_else(|| InferError::Runtime(format!("encoder returned no `{}`", n.anchors)))?;
        let (_, an) = an.try_extract_tensor::<f32>().map_err(rt)?;
        if an.len() != m.k * 3 {
            return Err(InferError::Runtime(format!("encoder `{}` has {} values, expected {}", n.anchors, an.len(), m.k * 3)));
        }
        let mut anchors = [[0.0f32; 3]; corridor::K_MAX];
        for (j, a) in anchors.iter_mut().enumerate().take(m.k) {
            for c in 0..3 {
                a[c] = an[j * 3 + c] * m.anchors.std[c] + m.anchors.mean[c];
            }
        }
        if anchors.iter().flatten().any(|x| !x.is_finite()) {
            return Err(InferError::NonFiniteOutput { tensor: "anchors" });
        }
        Ok(anchors)
    }

    /// Set up the guidance toward the plan `obs` reports; whether there is any.
    fn prepare_guidance(&mut self, obs: &Observation) -> bool {
        let m = &self.manifest;
        let Some(g) = self.rtc.filter(|g| g.method != GuideMethod::None) else { return false };
        let frozen = crate::chunking::frozen_steps(obs, m.t);
        let overlap = crate::chunking::guided_overlap(frozen, (obs.plan_steps as usize).min(m.t), g.horizon);
        if overlap == 0 {
            return false;
        }
        crate::chunking::soft_mask(frozen, overlap, &mut self.guide_w);
        let cols = m.d.min(corridor::msg::PLAN_COLS);
        for i in 0..m.t {
            for c in 0..m.d {
                // Columns the plan does not report are not guided (their weight is 0 below).
                self.guide_y[i * m.d + c] = if i < overlap && c < cols { (obs.plan[i][c] - m.action.mean[c]) / m.action.std[c] } else { 0.0 };
            }
        }
        true
    }

    fn sample(&mut self, guided: bool) -> Result<(), InferError> {
        let rt = |e: ort::Error| InferError::Runtime(e.to_string());
        let n_steps = self.manifest.flow_steps;
        let dt = 1.0f32 / n_steps as f32;
        fill_standard_normal(&mut self.rng, &mut self.noise);
        // The stream is drawn whatever the scale, so a chunk's noise does not depend on it.
        let scale = self.manifest.noise_scale;
        if scale != 1.0 {
            self.noise.iter_mut().for_each(|x| *x *= scale);
        }
        {
            let (_, z) = self.z.try_extract_tensor_mut::<f32>().map_err(rt)?;
            z.copy_from_slice(&self.noise);
        }
        let names = &self.manifest.tensors;
        for i in 0..n_steps {
            // s_i = 1 − i·Δ, computed from i (not by repeated subtraction) so it is exact at
            // the grid points.
            let s_i = 1.0f32 - i as f32 * dt;
            {
                let (_, s) = self.s.try_extract_tensor_mut::<f32>().map_err(rt)?;
                s[0] = s_i;
            }
            let out = self
                .expert
                .run_with_options(
                    ort::inputs![names.context.as_str() => &self.context, names.z.as_str() => &self.z, names.s.as_str() => &self.s],
                    &self.expert_run,
                )
                .map_err(rt)?;
            let v = out.get(names.v.as_str()).ok_or_else(|| InferError::Runtime(format!("expert returned no `{}`", names.v)))?;
            let (_, v) = v.try_extract_tensor::<f32>().map_err(rt)?;
            let (_, z) = self.z.try_extract_tensor_mut::<f32>().map_err(rt)?;
            if v.len() != z.len() {
                return Err(InferError::Runtime(format!("expert `{}` has {} values, expected {}", names.v, v.len(), z.len())));
            }
            let mut finite = true;
            match (guided, self.rtc.map(|g| g.method)) {
                (true, Some(method)) => {
                    let (d, cols) = (self.manifest.d, self.manifest.d.min(corridor::msg::PLAN_COLS));
                    // The flow time after this step, exact at the grid points as above.
                    let s_next = 1.0f32 - (i + 1) as f32 * dt;
                    for (j, (zz, vv)) in z.iter_mut().zip(v).enumerate() {
                        let (row, col) = (j / d, j % d);
                        let w = if col < cols { self.guide_w[row] } else { 0.0 };
                        match method {
                            GuideMethod::Inpaint => {
                                let stepped = *zz - dt * vv;
                                *zz = w * ((1.0 - s_next) * self.guide_y[j] + s_next * self.noise[j]) + (1.0 - w) * stepped;
                            }
                            GuideMethod::None => *zz -= dt * vv,
                            GuideMethod::Pull { beta } => {
                                let k = dt * crate::chunking::guidance_weight(s_i, beta);
                                let x_hat = *zz - s_i * vv;
                                *zz += -dt * vv + k * w * (self.guide_y[j] - x_hat);
                            }
                        }
                        finite &= zz.is_finite();
                    }
                }
                _ => {
                    for (zz, vv) in z.iter_mut().zip(v) {
                        *zz -= dt * vv;
                        finite &= zz.is_finite();
                    }
                }
            }
            if !finite {
                return Err(InferError::NonFiniteOutput { tensor: "v" });
            }
        }
        Ok(())
    }
}

impl Policy for OnnxPolicy {
    fn shape(&self) -> ChunkShape {
        let m = &self.manifest;
        ChunkShape { t: m.t, d: m.d, k: m.k, step_period_ns: m.step_period_ns }
    }

    fn name(&self) -> String {
        format!("{} {}", self.manifest.name, self.manifest.version)
    }

    fn reset(&mut self) {
        self.episode_pending = true;
    }

    fn image_spec(&self) -> Option<corridor::msg::FrameSpec> {
        self.manifest.image.as_ref().map(|im| im.spec)
    }

    fn set_image(&mut self, frame: &corridor::msg::ImageFrame) -> Result<(), InferError> {
        let rt = |e: ort::Error| InferError::Runtime(e.to_string());
        let Some(img) = self.image.as_mut() else { return Ok(()) };
        let (_, dst) = img.try_extract_tensor_mut::<u8>().map_err(rt)?;
        let src = frame.data();
        if src.len() != dst.len() {
            return Err(InferError::Observation(format!("frame has {} bytes of image, the bundle needs {}", src.len(), dst.len())));
        }
        dst.copy_from_slice(src);
        self.image_fresh = true;
        Ok(())
    }

    fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<(), InferError> {
        obs.validate().map_err(|e| InferError::Observation(e.to_string()))?;
        if (obs.n_joints as usize) < self.manifest.n_joints {
            return Err(InferError::Observation(format!("{} joints, the bundle needs {}", obs.n_joints, self.manifest.n_joints)));
        }
        if self.episode_pending {
            self.reseed(episode_noise_seed(self.base_seed, obs));
            self.episode_pending = false;
        }
        let anchors = self.encode(obs)?;
        let guided = self.prepare_guidance(obs);
        self.sample(guided)?;
        let m = &self.manifest;
        let rt = |e: ort::Error| InferError::Runtime(e.to_string());
        let (_, z) = self.z.try_extract_tensor::<f32>().map_err(rt)?;
        out.t = m.t as u32;
        out.d = m.d as u32;
        out.k = m.k as u32;
        out.step_period_ns = m.step_period_ns;
        for (i, row) in out.actions.iter_mut().enumerate().take(m.t) {
            for c in 0..m.d {
                row[c] = z[i * m.d + c] * m.action.std[c] + m.action.mean[c];
            }
            // The gripper is a bounded actuator command: a flow sample that overshoots [-1, 1]
            // by a little means "fully open/closed", so it is clamped (NaN was excluded above).
            row[layout::GRIPPER] = row[layout::GRIPPER].clamp(-1.0, 1.0);
        }
        if let Some(sm) = self.smoother.as_mut() {
            sm.apply(&mut out.actions[..m.t]);
        }
        match m.anchor_source {
            AnchorSource::Head => out.anchors[..m.k].copy_from_slice(&anchors[..m.k]),
            AnchorSource::Chunk(label) => {
                // No anchor head: the anchors are read off the chunk's own planned Δp, with the
                // selection and label the policy was trained with (docs/method.md).
                for (p, row) in self.planned.iter_mut().zip(&out.actions[..m.t]) {
                    *p = [f64::from(row[layout::DP.start]), f64::from(row[layout::DP.start + 1]), f64::from(row[layout::DP.start + 2])];
                }
                let planned = &self.planned[..m.t];
                let sel = self.selector.select(planned, m.k, m.corridor.selection).map_err(|e| InferError::Runtime(format!("anchors from the chunk: {e}")))?;
                let mut an = [[0.0f64; 3]; corridor::K_MAX];
                corridor::anchor_labels(planned, sel.indices(), label, &mut an).map_err(|e| InferError::Runtime(format!("anchors from the chunk: {e}")))?;
                for (o, a) in out.anchors.iter_mut().zip(&an[..m.k]) {
                    *o = [a[0] as f32, a[1] as f32, a[2] as f32];
                }
            }
        }
        Ok(())
    }
}
