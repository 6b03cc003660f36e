//! `corridor-camera`: the simulated arm's cameras, headless.
//!
//! `serve` renders the executor's scene states (`corridor-executor --publish-scene`) into frames
//! on `{prefix}/image` for a vision policy; `render-dataset` renders a recorded dataset's frames
//! for training; `snapshot` writes a task's initial scene as one PPM image per view.
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use corridor_camera::{serve, CameraError, CameraRig, DEFAULT_CAMERAS, DEFAULT_SIZE};
use corridor_ipc::{flags, Services};
use corridor_process::ProcessError;

#[derive(Parser, Debug)]
#[command(name = "corridor-camera", version, about = "Render the simulated arm's fixed cameras headless (MuJoCo offscreen rendering on EGL; Mesa's software rasterizer without a GPU)")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args, Debug, Clone)]
struct RigArgs {
    /// Cameras of the bundled scene, in view order (at most 2).
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_CAMERAS.map(String::from))]
    cameras: Vec<String>,
    /// Width of each view (pixels; width × height ≤ 96 × 96) [range: 1 <= x <= 9216]
    #[arg(long, default_value_t = DEFAULT_SIZE, value_parser = flags::int::<u32>(1, corridor::msg::IMAGE_PIXELS_MAX as u32))]
    width: u32,
    /// Height of each view (pixels) [range: 1 <= x <= 9216]
    #[arg(long, default_value_t = DEFAULT_SIZE, value_parser = flags::int::<u32>(1, corridor::msg::IMAGE_PIXELS_MAX as u32))]
    height: u32,
}

impl RigArgs {
    fn rig(&self) -> Result<CameraRig, CameraError> {
        let names: Vec<&str> = self.cameras.iter().map(String::as_str).collect();
        CameraRig::bundled(&names, self.width, self.height)
    }
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Render every scene state the executor publishes on `{prefix}/scene` (run it with
    /// `--publish-scene`) and publish the frames on `{prefix}/image`, stamped with the
    /// observation they show. Runs until SIGINT/SIGTERM.
    Serve {
        #[command(flatten)]
        rig: RigArgs,
        #[command(flatten)]
        services: corridor_process::PrefixArgs,
        /// Stop after this many frames (tests) [range: 1 <= x <= 2^64-1]
        #[arg(long, value_parser = flags::int::<u64>(1, u64::MAX))]
        max_frames: Option<u64>,
        /// Write the run's statistics (frames, render time percentiles) here as JSON.
        #[arg(long)]
        stats_json: Option<PathBuf>,
    },
    /// Render the frames of a recorded dataset (`sim-bridge record` output: data.parquet) into
    /// `DIR/frames/` (frames.npy, meta.json), for training a vision policy (needs a build with
    /// the `dataset` feature).
    RenderDataset {
        /// The dataset directory.
        dir: PathBuf,
        #[command(flatten)]
        rig: RigArgs,
        /// Render again even if `DIR/frames/` holds frames of the same cameras, size and scene
        /// (without it, such frames are kept and stale ones rendered again).
        #[arg(long)]
        force: bool,
    },
    /// Write one image (binary PPM) per view of a task's initial scene, to look at the cameras.
    Snapshot {
        #[command(flatten)]
        rig: RigArgs,
        /// Task (reach, push, pick_place).
        #[arg(long, default_value = "pick_place")]
        task: String,
        /// Scene seed [range: 0 <= x <= 2^64-1]
        #[arg(long, default_value_t = 0, value_parser = flags::int::<u64>(0, u64::MAX))]
        seed: u64,
        /// Output directory.
        #[arg(long, default_value = "runs/camera")]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    corridor_process::init_logging("info");
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("corridor-camera: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode, CameraError> {
    match cli.cmd {
        Cmd::Serve { rig, services: corridor_process::PrefixArgs { prefix }, max_frames, stats_json } => {
            corridor_process::install_stop_handlers()?;
            // SIGUSR1 is the operator's latch reset, meant for the executor: caught (and
            // ignored) here, so that one sent to the whole run does not end the camera.
            corridor_process::signals::install_reset_handler()?;
            let mut r = rig.rig()?;
            let services = Services::builder().prefix(prefix.clone()).node_name("corridor-camera").open()?;
            tracing::info!(prefix = %prefix, cameras = ?r.names(), width = r.width(), height = r.height(), "camera up; rendering scene states into frames");
            let stats = serve::serve(&mut r, &services, max_frames, &corridor_process::stop_requested)?;
            tracing::info!(frames = stats.frames, skipped = stats.skipped, refused = stats.refused, render_p50_ms = stats.render_ms[0], render_p99_ms = stats.render_ms[1], "camera stopped");
            if let Some(p) = stats_json {
                corridor_process::write_json(&p, &stats, true)?;
            }
            Ok(if corridor_process::stop_requested() { ExitCode::from(130) } else { ExitCode::SUCCESS })
        }
        Cmd::RenderDataset { dir, rig, force } => render_dataset(&dir, &rig, force),
        Cmd::Snapshot { rig, task, seed, out } => {
            let task = corridor_sim::Task::from_name(&task).ok_or(CameraError::UnknownTask(task))?;
            let mut r = rig.rig()?;
            let mut plant = corridor_sim::MujocoPlant::bundled()?;
            corridor_sim::Plant::reset(&mut plant, task, seed)?;
            let mut state = corridor::msg::SceneState::zeroed();
            corridor_sim::Plant::scene_state(&plant, &mut state);
            let mut buf = vec![0u8; r.frame_bytes()];
            r.render(&state, &mut buf)?;
            std::fs::create_dir_all(&out).map_err(ProcessError::io("cannot create", &out))?;
            let n = r.width() as usize * r.height() as usize * 3;
            for (v, name) in r.names().iter().enumerate() {
                let p = out.join(format!("{}_{}_{seed}.ppm", task.name(), name));
                let mut bytes = format!("P6\n{} {}\n255\n", r.width(), r.height()).into_bytes();
                bytes.extend_from_slice(&buf[v * n..(v + 1) * n]);
                std::fs::write(&p, bytes).map_err(ProcessError::io("cannot write", &p))?;
                println!("{}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `render-dataset`: the frames of a recorded dataset, unless those there are up to date.
#[cfg(feature = "dataset")]
fn render_dataset(dir: &std::path::Path, rig: &RigArgs, force: bool) -> Result<ExitCode, CameraError> {
    use corridor_camera::dataset;
    let meta = dir.join("frames").join("meta.json");
    let mut r = rig.rig()?;
    if meta.exists() && !force {
        let old = std::fs::read_to_string(&meta).ok().and_then(|t| serde_json::from_str::<dataset::DatasetFrames>(&t).ok());
        match old.map(|m| m.matches(r.names(), r.width(), r.height())) {
            Some(Ok(())) => {
                eprintln!("{} is up to date (same cameras, size and scene); --force renders again", meta.display());
                return Ok(ExitCode::SUCCESS);
            }
            Some(Err(why)) => eprintln!("the frames in {} are stale: {why}; rendering again", meta.display()),
            None => eprintln!("{} is unreadable; rendering again", meta.display()),
        }
    }
    let out = dataset::render_dataset(dir, &mut r, true)?;
    println!("rendered {} rows × {} views of {}x{} in {:.0} s into {}", out.rows, out.cameras.len(), out.width, out.height, out.seconds, dir.join("frames").display());
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "dataset"))]
fn render_dataset(_dir: &std::path::Path, _rig: &RigArgs, _force: bool) -> Result<ExitCode, CameraError> {
    Err(CameraError::NoDatasetSupport)
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
