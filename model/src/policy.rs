//! What every policy (ONNX or scripted) offers the runner.

use corridor::msg::{ActionChunk, FrameSpec, ImageFrame, Observation};

/// Shape and timing of the chunks a policy produces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkShape {
    /// Steps T.
    pub t: usize,
    /// Width D.
    pub d: usize,
    /// Anchors K.
    pub k: usize,
    /// Chunk step period (ns).
    pub step_period_ns: u64,
}

/// Why a policy produced no chunk for an observation. The runner counts each class.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    /// The observation cannot be used (non-finite values, wrong joint count, unknown task).
    #[error("unusable observation: {0}")]
    Observation(String),
    /// A model output contains NaN or infinity.
    #[error("model output `{tensor}` is not finite")]
    NonFiniteOutput {
        /// Which output.
        tensor: &'static str,
    },
    /// ONNX Runtime failed during a run.
    #[error("ONNX Runtime run failed: {0}")]
    Runtime(String),
    /// The planned displacements admit no anchor selection.
    #[error("anchor selection failed: {0}")]
    Anchors(#[from] corridor::AnchorError),
}

/// A chunk-producing policy.
///
/// Contract: [`Policy::infer`] writes `t`, `d`, `k`, `step_period_ns`, `actions[..t][..d]` and
/// `anchors[..k]` of `out` (which arrives zeroed) and leaves the stamps (`seq`, `obs_seq`,
/// `obs_time_ns`, `send_time_ns`) to the runner. It returns an error instead of writing a
/// non-finite number. The runner still runs [`ActionChunk::validate`] before sending.
pub trait Policy {
    /// Chunk shape.
    fn shape(&self) -> ChunkShape;
    /// Human-readable name (logs, bench output).
    fn name(&self) -> String;
    /// A new episode starts: drop any internal state.
    fn reset(&mut self) {}
    /// Compute the chunk for `obs` into `out`.
    fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<(), InferError>;
    /// What frames a vision policy needs (its bundle's `[image]`); `None` (default): no camera.
    fn image_spec(&self) -> Option<FrameSpec> {
        None
    }
    /// The frame the next [`Policy::infer`] sees; the runner has checked it against the
    /// observation (`ImageFrame::check_for`). Must not allocate.
    fn set_image(&mut self, _frame: &ImageFrame) -> Result<(), InferError> {
        Ok(())
    }
}
