//! Frames for a recorded dataset, rendered after the fact from the scene each row records (arm
//! joints, fingers, cube pose, goal: corridor-record's dataset columns), so that recording stays as
//! fast as it is and the frames come from the same [`CameraRig`] as the live camera's.
//!
//! Output, next to the dataset's `data.parquet` (read by the training code, docs/vision.md):
//! `frames/frames.npy`, uint8 `[rows, views, height, width, 3]` in the parquet's row order
//! (NumPy's `.npy` format, version 1.0, C order), and `frames/meta.json` (cameras, size,
//! rows, the cameras' hash, the render time).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Instant;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_array::{Array, RecordBatch};
use corridor::msg::SceneState;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use corridor_sim::{MujocoPlant, Plant, Pose, Robot, Scene, Task};

use crate::{CameraError, CameraRig};

/// A dataset that cannot be rendered.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A column is missing or not what the recorder writes.
    #[error("`{name}` {problem}")]
    Column {
        /// The column.
        name: String,
        /// What is wrong with it.
        problem: ColumnProblem,
    },
    /// Reading the parquet file.
    #[error("{path}: {source}")]
    Parquet {
        /// The file.
        path: String,
        /// The reader's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// Reading a record batch.
    #[error(transparent)]
    Arrow(#[from] arrow_schema::ArrowError),
    /// A row whose task index names no task.
    #[error("row {row}: task_index {task_index}")]
    RowTask {
        /// The row.
        row: usize,
        /// Its task index.
        task_index: i64,
    },
    /// Fewer or more rows than the file's metadata says.
    #[error("read {done} rows, the file says {rows}")]
    RowCount {
        /// Rows read.
        done: usize,
        /// Rows in the metadata.
        rows: usize,
    },
    /// The plant gave no scene state to render.
    #[error("the plant has no scene state")]
    NoSceneState,
    /// A row's scene was refused.
    #[error("row scene: {0}")]
    RowScene(#[from] corridor_sim::SceneError),
}

/// What is wrong with a dataset column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ColumnProblem {
    /// Not in the file.
    #[error("is missing")]
    Missing,
    /// Not a fixed-size list.
    #[error("is not a fixed-size list")]
    NotFixedSizeList,
    /// Another width.
    #[error("has width {got}, expected {want}")]
    Width {
        /// The column's.
        got: usize,
        /// The recorder's.
        want: usize,
    },
    /// Another element type.
    #[error("is not {0}")]
    Type(&'static str),
}

fn column(name: &str, problem: ColumnProblem) -> CameraError {
    DatasetError::Column { name: name.to_owned(), problem }.into()
}

/// What a render-dataset run wrote.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct DatasetFrames {
    /// Camera names, view order.
    pub cameras: Vec<String>,
    /// Width of a view.
    pub width: u32,
    /// Height of a view.
    pub height: u32,
    /// Rows rendered (= the dataset's rows).
    pub rows: usize,
    /// [`corridor::msg::cameras_hash`] of the cameras.
    pub cameras_hash: u64,
    /// [`scene_hash`] of the scene rendered: frames of an older scene (another goal marker,
    /// other lights) are not the frames a policy sees now. 0 in frames written before it existed.
    #[serde(default)]
    pub scene_hash: u64,
    /// Wall time of the whole render (s).
    pub seconds: f64,
    /// The renderer (for the record).
    pub renderer: String,
}

/// FNV-1a 64 of the bundled scene's MJCF text ([`corridor::msg::cameras_hash`] of that one
/// string): what the camera renders, for telling frames of another scene apart.
pub fn scene_hash() -> u64 {
    corridor::msg::cameras_hash(&[corridor_sim::mujoco_plant::BUNDLED_MJCF])
}

impl DatasetFrames {
    /// Whether these frames are what a rig of `cameras` at `width` × `height` renders of the
    /// bundled scene now; `Err` says why not.
    pub fn matches(&self, cameras: &[String], width: u32, height: u32) -> Result<(), String> {
        if self.cameras != cameras || (self.width, self.height) != (width, height) {
            return Err(format!("they are {:?} at {}x{}, the rig is {:?} at {width}x{height}", self.cameras, self.width, self.height, cameras));
        }
        if self.scene_hash != scene_hash() {
            return Err(format!("they show another scene (hash {:#x}, the bundled scene's is {:#x})", self.scene_hash, scene_hash()));
        }
        Ok(())
    }
}

/// The `.npy` (format 1.0) header of a C-order uint8 array of `shape`: magic, version, header
/// length, then the dict padded with spaces to a multiple of 64 bytes and ended by a newline.
pub fn npy_header(shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut dict = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': {tuple}, }}");
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut h = Vec::with_capacity(10 + dict.len());
    h.extend_from_slice(b"\x93NUMPY\x01\x00");
    h.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    h.extend_from_slice(dict.as_bytes());
    h
}

fn io_err<'a>(what: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> CameraError + 'a {
    let f = corridor_process::ProcessError::io(what, path);
    move |source| CameraError::Process(f(source))
}

fn f32_column<'a>(batch: &'a RecordBatch, name: &str, width: usize) -> Result<&'a [f32], CameraError> {
    let col = batch.column_by_name(name).ok_or_else(|| column(name, ColumnProblem::Missing))?;
    let list = col.as_fixed_size_list_opt().ok_or_else(|| column(name, ColumnProblem::NotFixedSizeList))?;
    if list.value_length() as usize != width {
        return Err(column(name, ColumnProblem::Width { got: list.value_length() as usize, want: width }));
    }
    let values = list.values().as_primitive_opt::<Float32Type>().ok_or_else(|| column(name, ColumnProblem::Type("f32")))?;
    let off = list.offset() * width;
    Ok(&values.values()[off..off + list.len() * width])
}

/// One dataset row's scene, posed on `plant`, as a [`SceneState`].
fn row_scene(plant: &mut MujocoPlant, task: Task, q: &[f32], state: &[f32], env: &[f32], out: &mut SceneState) -> Result<(), CameraError> {
    let d = |x: &[f32]| -> Vec<f64> { x.iter().map(|v| f64::from(*v)).collect() };
    let (q, state, env) = (d(q), d(state), d(env));
    let object = Pose::from_pos_quat(&env[0..3], &env[3..7]);
    let goal = nalgebra::Vector3::new(env[7], env[8], env[9]);
    // The task's mocap bodies (goal marker, bin) come from reset_to; the posture from the row.
    let scene = Scene { task, seed: 0, q0: plant.home(), object, goal };
    plant.reset_to(&scene).map_err(DatasetError::RowScene)?;
    let mut qa = [0.0; corridor_sim::ARM_DOF];
    qa.copy_from_slice(&q[..corridor_sim::ARM_DOF]);
    plant.pose(&qa, [state[6], state[7]], &object);
    if !plant.scene_state(out) {
        return Err(DatasetError::NoSceneState.into());
    }
    Ok(())
}

/// Render every row of the dataset in `dir` with `rig`; writes `dir/frames/`.
pub fn render_dataset(dir: &Path, rig: &mut CameraRig, progress: bool) -> Result<DatasetFrames, CameraError> {
    let t0 = Instant::now();
    let data = dir.join("data.parquet");
    let file = File::open(&data).map_err(io_err("cannot open", &data))?;
    let parquet = |source| DatasetError::Parquet { path: data.display().to_string(), source };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet)?;
    let rows = builder.metadata().file_metadata().num_rows() as usize;
    let reader = builder.with_batch_size(4096).build().map_err(parquet)?;
    let out_dir = dir.join("frames");
    std::fs::create_dir_all(&out_dir).map_err(io_err("cannot create", &out_dir))?;
    // Written under a temporary name and renamed at the end: a killed run leaves no frames file
    // that looks complete.
    let tmp = out_dir.join("frames.npy.partial");
    let mut w = BufWriter::with_capacity(1 << 20, File::create(&tmp).map_err(io_err("cannot create", &tmp))?);
    let shape = [rows, rig.views(), rig.height() as usize, rig.width() as usize, 3];
    w.write_all(&npy_header(&shape)).map_err(io_err("cannot write", &tmp))?;
    let mut plant = MujocoPlant::bundled()?;
    let mut state = SceneState::zeroed();
    let mut buf = vec![0u8; rig.frame_bytes()];
    let bar = if progress { indicatif::ProgressBar::new(rows as u64) } else { indicatif::ProgressBar::hidden() };
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} rows, {per_sec}, eta {eta}").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()));
    let mut done = 0usize;
    for batch in reader {
        let batch = batch.map_err(DatasetError::Arrow)?;
        let q = f32_column(&batch, "observation.joint_pos", 7)?;
        let st = f32_column(&batch, "observation.state", 8)?;
        let env = f32_column(&batch, "observation.environment_state", 10)?;
        let task = batch.column_by_name("task_index").and_then(|c| c.as_primitive_opt::<Int64Type>()).ok_or_else(|| column("task_index", ColumnProblem::Type("i64")))?;
        for i in 0..batch.num_rows() {
            let t = Task::from_task_id(task.value(i) as u32).ok_or(DatasetError::RowTask { row: done + i, task_index: task.value(i) })?;
            row_scene(&mut plant, t, &q[i * 7..i * 7 + 7], &st[i * 8..i * 8 + 8], &env[i * 10..i * 10 + 10], &mut state)?;
            rig.render(&state, &mut buf)?;
            w.write_all(&buf).map_err(io_err("cannot write", &tmp))?;
        }
        done += batch.num_rows();
        bar.set_position(done as u64);
    }
    bar.finish_and_clear();
    if done != rows {
        return Err(DatasetError::RowCount { done, rows }.into());
    }
    w.flush().map_err(io_err("cannot write", &tmp))?;
    drop(w);
    let npy = out_dir.join("frames.npy");
    std::fs::rename(&tmp, &npy).map_err(io_err("cannot rename to", &npy))?;
    let meta = DatasetFrames {
        cameras: rig.names().to_vec(),
        width: rig.width(),
        height: rig.height(),
        rows,
        cameras_hash: rig.cameras_hash(),
        scene_hash: scene_hash(),
        seconds: t0.elapsed().as_secs_f64(),
        renderer: "corridor-camera (MuJoCo offscreen, EGL)".into(),
    };
    let mp = out_dir.join("meta.json");
    corridor_process::write_json(&mp, &meta, true)?;
    Ok(meta)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn frames_match_only_the_same_cameras_size_and_scene() {
        let names = vec!["front".to_string(), "side".to_string()];
        let m = DatasetFrames { cameras: names.clone(), width: 64, height: 64, rows: 1, cameras_hash: 0, scene_hash: scene_hash(), seconds: 0.0, renderer: String::new() };
        assert!(m.matches(&names, 64, 64).is_ok());
        assert!(m.matches(&names, 96, 64).unwrap_err().contains("96x64"));
        assert!(m.matches(&names[..1], 64, 64).is_err());
        let old = DatasetFrames { scene_hash: scene_hash() ^ 1, ..m.clone() };
        assert!(old.matches(&names, 64, 64).unwrap_err().contains("another scene"));
        // A meta.json from before the scene hash: read as 0, so stale.
        let text = r#"{"cameras":["front","side"],"width":64,"height":64,"rows":1,"cameras_hash":0,"seconds":1.0,"renderer":"x"}"#;
        let pre: DatasetFrames = serde_json::from_str(text).unwrap();
        assert_eq!(pre.scene_hash, 0);
        assert!(pre.matches(&names, 64, 64).is_err());
        // The hash is of the scene text: any edit changes it.
        assert_ne!(scene_hash(), corridor::msg::cameras_hash(&[&corridor_sim::mujoco_plant::BUNDLED_MJCF.replace("goal", "gaol")]));
    }
}
