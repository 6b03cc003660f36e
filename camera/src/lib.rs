//! # corridor-camera — the simulated arm's fixed cameras
//!
//! A [`CameraRig`] renders the named fixed cameras of a MuJoCo model offscreen (MuJoCo's OpenGL
//! renderer on an EGL context: Mesa's software rasterizer on a machine without a GPU) from a
//! [`SceneState`], into the `[views][height][width][3]` byte layout of an [`ImageFrame`]. The
//! same rig serves two callers, so that training frames and live frames come from one code path
//! (docs/vision.md):
//!
//! * `corridor-camera serve`: subscribes to `{prefix}/scene` (the executor's `--publish-scene`),
//!   renders the newest scene state whenever one is pending, and publishes the frame on
//!   `{prefix}/image`, stamped with the observation the state belongs to ([`serve`]);
//! * `corridor-camera render-dataset` (feature `dataset`): poses the scene of every row of a
//!   recorded dataset and writes the frames next to it (`dataset`).
#![warn(missing_docs)]

use std::sync::Arc;

use corridor::msg::{cameras_hash, ImageFrame, SceneState, IMAGE_BYTES_MAX, IMAGE_CHANNELS, IMAGE_PIXELS_MAX, VIEWS_MAX};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

#[cfg(feature = "dataset")]
pub mod dataset;
pub mod serve;

/// The bundled scene's cameras, in view order (defined in the bundled MJCF).
pub const DEFAULT_CAMERAS: [&str; 2] = ["front", "side"];
/// The default resolution of each view (pixels).
pub const DEFAULT_SIZE: u32 = 64;

/// Errors of the camera node.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The model has no camera of this name.
    #[error("the model has no camera named `{0}` (the bundled scene has: front, side)")]
    NoSuchCamera(String),
    /// Views or resolution beyond the frame's capacity.
    #[error("{views} views of {width}x{height} do not fit a frame (at most {VIEWS_MAX} views of {IMAGE_PIXELS_MAX} pixels, e.g. 96x96)")]
    TooLarge {
        /// Views asked for.
        views: usize,
        /// Width asked for.
        width: u32,
        /// Height asked for.
        height: u32,
    },
    /// The scene state does not fit this model (another scene, or a corrupt message).
    #[error("scene state has nq = {nq}, nmocap = {nmocap}; the model has {model_nq}, {model_nmocap}")]
    SceneMismatch {
        /// As received.
        nq: u32,
        /// As received.
        nmocap: u32,
        /// The model's.
        model_nq: usize,
        /// The model's.
        model_nmocap: usize,
    },
    /// A scene state failed its check (NaN, counts).
    #[error("bad scene state: {0}")]
    BadScene(#[from] corridor::msg::SceneError),
    /// The model did not compile.
    #[error("cannot load the scene model: {0:?}")]
    Model(MjModelError),
    /// The simulated arm (the scene a snapshot or a dataset row is posed on).
    #[error("cannot load the scene model: {0}")]
    Sim(#[from] corridor_sim::SimError),
    /// The scene of a snapshot or a dataset row was refused.
    #[error("scene: {0}")]
    Scene(#[from] corridor_sim::SceneError),
    /// A task name that is not one of the tasks.
    #[error("unknown task `{0}` (reach, push, pick_place)")]
    UnknownTask(String),
    /// The OpenGL/EGL renderer failed (no EGL library, no display driver, …).
    #[error("offscreen renderer: {0:?} (headless rendering needs libEGL and Mesa's drivers: apt install libegl1 libegl-mesa0 libgl1-mesa-dri)")]
    Renderer(RendererError),
    /// iceoryx2.
    #[error(transparent)]
    Ipc(#[from] corridor_ipc::IpcError),
    /// Reading or writing a file (frames, statistics, snapshots).
    #[error(transparent)]
    Process(#[from] corridor_process::ProcessError),
    /// A dataset that cannot be rendered (missing column, wrong width, …).
    #[cfg(feature = "dataset")]
    #[error("dataset: {0}")]
    Dataset(#[from] dataset::DatasetError),
    /// The renderer was built without its RGB buffer.
    #[error("renderer has no RGB buffer")]
    NoRgbBuffer,
    /// `render-dataset` in a build without the `dataset` feature.
    #[error("this corridor-camera was built without the `dataset` feature (cargo build -p corridor-camera --features dataset)")]
    NoDatasetSupport,
}

/// Renders named fixed cameras of a model from scene states. Sizes are fixed at construction;
/// [`CameraRig::render`] writes into a caller's buffer.
pub struct CameraRig {
    data: MjData<Arc<MjModel>>,
    renderer: MjRenderer,
    cameras: Vec<usize>,
    names: Vec<String>,
    width: u32,
    height: u32,
    hash: u64,
}

impl core::fmt::Debug for CameraRig {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CameraRig").field("cameras", &self.names).field("width", &self.width).field("height", &self.height).finish_non_exhaustive()
    }
}

impl CameraRig {
    /// A rig on the bundled scene ([`corridor_sim::BUNDLED_MJCF`]).
    pub fn bundled(cameras: &[&str], width: u32, height: u32) -> Result<Self, CameraError> {
        let model = MjModel::from_xml_string(corridor_sim::BUNDLED_MJCF).map_err(CameraError::Model)?;
        Self::new(Arc::new(model), cameras, width, height)
    }

    /// A rig rendering `cameras` (view order) of `model` at `width` × `height`.
    pub fn new(model: Arc<MjModel>, cameras: &[&str], width: u32, height: u32) -> Result<Self, CameraError> {
        if cameras.is_empty() || cameras.len() > VIEWS_MAX || width == 0 || height == 0 || (width as usize) * (height as usize) > IMAGE_PIXELS_MAX {
            return Err(CameraError::TooLarge { views: cameras.len(), width, height });
        }
        let mut ids = Vec::with_capacity(cameras.len());
        for name in cameras {
            let id = model.name_to_id(MjtObjBase::mjOBJ_CAMERA, name).ok_or_else(|| CameraError::NoSuchCamera((*name).to_owned()))?;
            ids.push(id);
        }
        let renderer = MjRenderer::builder().width(width).height(height).rgb(true).depth(false).build(&model).map_err(CameraError::Renderer)?;
        let data = MjData::new(Arc::clone(&model));
        Ok(Self { data, renderer, cameras: ids, names: cameras.iter().map(|s| (*s).to_owned()).collect(), width, height, hash: cameras_hash(cameras) })
    }

    /// The camera names, in view order.
    pub fn names(&self) -> &[String] {
        &self.names
    }
    /// Width of a view.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height of a view.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Number of views.
    pub fn views(&self) -> usize {
        self.cameras.len()
    }
    /// [`cameras_hash`] of the camera names.
    pub fn cameras_hash(&self) -> u64 {
        self.hash
    }
    /// Bytes of one frame's image data.
    pub fn frame_bytes(&self) -> usize {
        self.views() * self.width as usize * self.height as usize * IMAGE_CHANNELS
    }

    /// Render every view of `state` into `out` (`[views][height][width][3]`, at least
    /// [`CameraRig::frame_bytes`] long).
    pub fn render(&mut self, state: &SceneState, out: &mut [u8]) -> Result<(), CameraError> {
        state.validate()?;
        let model_nq = self.data.qpos().len();
        let model_nmocap = self.data.mocap_pos().len();
        if state.nq as usize != model_nq || state.nmocap as usize != model_nmocap {
            return Err(CameraError::SceneMismatch { nq: state.nq, nmocap: state.nmocap, model_nq, model_nmocap });
        }
        self.data.qpos_mut().copy_from_slice(&state.qpos[..model_nq]);
        self.data.mocap_pos_mut().copy_from_slice(&state.mocap_pos[..model_nmocap]);
        self.data.mocap_quat_mut().copy_from_slice(&state.mocap_quat[..model_nmocap]);
        // The renderer draws bodies and cameras where the position stage put them (mj_camlight,
        // part of it, places the cameras); velocities are irrelevant to a picture.
        self.data.forward();
        let n = self.width as usize * self.height as usize * IMAGE_CHANNELS;
        for (v, cam) in self.cameras.iter().enumerate() {
            self.renderer.set_camera(MjvCamera::new_fixed(*cam));
            self.renderer.sync_data(&mut self.data).map_err(CameraError::Renderer)?;
            self.renderer.render().map_err(CameraError::Renderer)?;
            let rgb = self.renderer.rgb_flat().ok_or_else(|| CameraError::NoRgbBuffer)?;
            out[v * n..(v + 1) * n].copy_from_slice(&rgb[..n]);
        }
        Ok(())
    }

    /// Render `state` into `frame` and stamp it (the observation's sequence, time and episode;
    /// `seq` and `send_time_ns` are the caller's).
    pub fn render_frame(&mut self, state: &SceneState, frame: &mut ImageFrame) -> Result<(), CameraError> {
        let n = self.frame_bytes();
        debug_assert!(n <= IMAGE_BYTES_MAX);
        self.render(state, &mut frame.pixels[..n])?;
        frame.obs_seq = state.seq;
        frame.time_ns = state.time_ns;
        frame.episode = state.episode;
        frame.cameras_hash = self.hash;
        frame.views = self.views() as u32;
        frame.width = self.width;
        frame.height = self.height;
        Ok(())
    }
}
