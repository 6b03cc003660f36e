//! Demonstration datasets: one parquet file with LeRobot-style columns plus a `meta.json`.
//!
//! Read in Python with one line: `pyarrow.parquet.read_table("<dir>/data.parquet")`
//! (or `pandas.read_parquet`). Columns (one row per chunk step, 20 Hz):
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `observation.state` | f32 × 8 | EE position (3), EE axis-angle (3), finger positions (2) — LIBERO layout |
//! | `observation.joint_pos` | f32 × 7 | arm joint positions [rad] |
//! | `observation.joint_vel` | f32 × 7 | arm joint velocities [rad/s] |
//! | `observation.environment_state` | f32 × 10 | cube position (3), cube quaternion wxyz (4), goal (3) |
//! | `observation.ee_pos` | f32 × 3 | realized EE position p_t [m] |
//! | `observation.ee_delta_pos` | f32 × 3 | p_t − p_{t−1} (0 at t = 0) [m] |
//! | `action` | f32 × 7 | dpos (3) [m], drot axis-angle (3) [rad], gripper [-1 open, +1 closed] |
//! | `action.realized_delta_pos` | f32 × 3 | p_{t+1} − p_t: the displacement this action produced [m] |
//! | `action.planned_delta_pos` | f32 × 3 | the displacement the action planned (the executed chunk row's Δp) [m] |
//! | `observation.ee_cmd_pos` | f32 × 3 | commanded EE position (FK of the joint command) [m] |
//! | `observation.gripper_cmd` | f32 × 1 | gripper command in force at the frame [-1 open, +1 closed] |
//! | `action.chunk_seq`, `action.chunk_row` | i64 | the chunk and row the executor was executing (−1: none, or recorded per step) |
//! | `task_index` | i64 | 0 reach, 1 push, 2 pick_place |
//! | `task` | string | language instruction |
//! | `episode_index`, `frame_index`, `index` | i64 | episode, frame in episode, global row |
//! | `timestamp` | f32 | frame_index / 20 [s] |
//! | `next.done` | bool | last frame of its episode |
//! | `episode_success` | bool | the episode's success flag, on every frame |
//! | `seed` | u64 | the episode's seed |
//! | `action.expert` | bool | the frame's row is the expert's (false: a takeover episode's policy part, a state without a label) |
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{BooleanBuilder, FixedSizeListBuilder, Float32Builder, Int64Builder, StringBuilder, UInt64Builder};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use corridor_sim::episode::{EpisodeSummary, Frame};

use crate::RecordError;

/// Fixed-size float column widths, in schema order.
const VEC_COLUMNS: [(&str, i32); 11] = [
    ("observation.state", 8),
    ("observation.joint_pos", 7),
    ("observation.joint_vel", 7),
    ("observation.environment_state", 10),
    ("observation.ee_pos", 3),
    ("observation.ee_delta_pos", 3),
    ("action", 7),
    ("action.realized_delta_pos", 3),
    ("action.planned_delta_pos", 3),
    ("observation.ee_cmd_pos", 3),
    ("observation.gripper_cmd", 1),
];

fn item_field() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float32, false))
}

/// The dataset's Arrow schema.
pub fn schema() -> SchemaRef {
    let mut fields: Vec<Field> = VEC_COLUMNS
        .iter()
        .map(|(name, n)| Field::new(*name, DataType::FixedSizeList(item_field(), *n), false))
        .collect();
    fields.push(Field::new("action.chunk_seq", DataType::Int64, false));
    fields.push(Field::new("action.chunk_row", DataType::Int64, false));
    fields.push(Field::new("task_index", DataType::Int64, false));
    fields.push(Field::new("task", DataType::Utf8, false));
    fields.push(Field::new("episode_index", DataType::Int64, false));
    fields.push(Field::new("frame_index", DataType::Int64, false));
    fields.push(Field::new("index", DataType::Int64, false));
    fields.push(Field::new("timestamp", DataType::Float32, false));
    fields.push(Field::new("next.done", DataType::Boolean, false));
    fields.push(Field::new("episode_success", DataType::Boolean, false));
    fields.push(Field::new("seed", DataType::UInt64, false));
    fields.push(Field::new("action.expert", DataType::Boolean, false));
    Arc::new(Schema::new(fields))
}

/// Streams episodes into `<dir>/data.parquet`.
#[derive(Debug)]
pub struct DatasetWriter {
    path: PathBuf,
    writer: Option<ArrowWriter<File>>,
    schema: SchemaRef,
    vecs: Vec<FixedSizeListBuilder<Float32Builder>>,
    chunk_seq: Int64Builder,
    chunk_row: Int64Builder,
    task_index: Int64Builder,
    task: StringBuilder,
    episode_index: Int64Builder,
    frame_index: Int64Builder,
    index: Int64Builder,
    timestamp: Float32Builder,
    done: BooleanBuilder,
    success: BooleanBuilder,
    seed: UInt64Builder,
    expert: BooleanBuilder,
    rows: usize,
    pending: usize,
}

/// Rows buffered before a record batch is flushed.
const BATCH_ROWS: usize = 8192;

impl DatasetWriter {
    /// Creates `dir` (if needed) and `dir/data.parquet`.
    pub fn create(dir: &Path) -> Result<Self, RecordError> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join("data.parquet");
        let file = File::create(&path)?;
        let schema = schema();
        let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
        let writer = ArrowWriter::try_new(file, Arc::clone(&schema), Some(props))?;
        let vecs = VEC_COLUMNS
            .iter()
            .map(|(_, n)| FixedSizeListBuilder::new(Float32Builder::new(), *n).with_field(item_field()))
            .collect();
        Ok(Self {
            path,
            writer: Some(writer),
            schema,
            vecs,
            chunk_seq: Int64Builder::new(),
            chunk_row: Int64Builder::new(),
            task_index: Int64Builder::new(),
            task: StringBuilder::new(),
            episode_index: Int64Builder::new(),
            frame_index: Int64Builder::new(),
            index: Int64Builder::new(),
            timestamp: Float32Builder::new(),
            done: BooleanBuilder::new(),
            success: BooleanBuilder::new(),
            seed: UInt64Builder::new(),
            expert: BooleanBuilder::new(),
            rows: 0,
            pending: 0,
        })
    }

    /// Rows written so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Appends one episode's frames.
    pub fn add_episode(&mut self, episode_index: usize, summary: &EpisodeSummary, frames: &[Frame]) -> Result<(), RecordError> {
        for (k, f) in frames.iter().enumerate() {
            let s = &f.state;
            let aa = s.arm.ee.axis_angle();
            let oq = s.object.quat_wxyz();
            let cols: [&[f64]; 11] = [
                &[s.arm.ee.pos.x, s.arm.ee.pos.y, s.arm.ee.pos.z, aa.x, aa.y, aa.z, s.fingers[0], s.fingers[1]],
                &s.arm.q,
                &s.arm.qd,
                &[s.object.pos.x, s.object.pos.y, s.object.pos.z, oq[0], oq[1], oq[2], oq[3], s.goal.x, s.goal.y, s.goal.z],
                &[s.arm.ee.pos.x, s.arm.ee.pos.y, s.arm.ee.pos.z],
                &[f.ee_delta.x, f.ee_delta.y, f.ee_delta.z],
                &f.action,
                &[f.realized_delta.x, f.realized_delta.y, f.realized_delta.z],
                &[f.planned_delta.x, f.planned_delta.y, f.planned_delta.z],
                &[f.ee_cmd.x, f.ee_cmd.y, f.ee_cmd.z],
                &[s.arm.gripper_cmd],
            ];
            for (b, vals) in self.vecs.iter_mut().zip(cols) {
                for v in vals {
                    b.values().append_value(*v as f32);
                }
                b.append(true);
            }
            let (cs, cr) = f.chunk_row.map_or((-1, -1), |(q, r)| (q as i64, r as i64));
            self.chunk_seq.append_value(cs);
            self.chunk_row.append_value(cr);
            self.task_index.append_value(i64::from(summary.task.id()));
            self.task.append_value(summary.task.instruction());
            self.episode_index.append_value(episode_index as i64);
            self.frame_index.append_value(f.frame_index as i64);
            self.index.append_value(self.rows as i64);
            self.timestamp.append_value(f.timestamp as f32);
            self.done.append_value(k + 1 == frames.len());
            self.success.append_value(summary.success);
            self.seed.append_value(summary.seed);
            self.expert.append_value(f.expert_label);
            self.rows += 1;
            self.pending += 1;
        }
        if self.pending >= BATCH_ROWS {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        if self.pending == 0 {
            return Ok(());
        }
        let mut cols: Vec<ArrayRef> = self.vecs.iter_mut().map(|b| Arc::new(b.finish()) as ArrayRef).collect();
        cols.push(Arc::new(self.chunk_seq.finish()));
        cols.push(Arc::new(self.chunk_row.finish()));
        cols.push(Arc::new(self.task_index.finish()));
        cols.push(Arc::new(self.task.finish()));
        cols.push(Arc::new(self.episode_index.finish()));
        cols.push(Arc::new(self.frame_index.finish()));
        cols.push(Arc::new(self.index.finish()));
        cols.push(Arc::new(self.timestamp.finish()));
        cols.push(Arc::new(self.done.finish()));
        cols.push(Arc::new(self.success.finish()));
        cols.push(Arc::new(self.seed.finish()));
        cols.push(Arc::new(self.expert.finish()));
        let batch = RecordBatch::try_new(Arc::clone(&self.schema), cols)?;
        let w = self.writer.as_mut().ok_or(RecordError::WriterClosed)?;
        w.write(&batch)?;
        self.pending = 0;
        Ok(())
    }

    /// Flushes and closes the file; returns its path.
    pub fn finish(mut self) -> Result<PathBuf, RecordError> {
        self.flush()?;
        let w = self.writer.take().ok_or(RecordError::WriterClosed)?;
        w.close()?;
        Ok(self.path)
    }
}
