//! `corridor`: the front door. `corridor run` starts `corridor-policy` and `corridor-executor`
//! as separate processes on private iceoryx2 services, runs episodes on the headless MuJoCo
//! arm, records what crosses the services, and writes a run report. `corridor bridge` relays
//! the services over Zenoh, for a policy on another machine (the `corridor-bridge` crate).
mod eval;
mod report;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand, ValueEnum};
use corridor_process::RunEvent;
use corridor_ipc::{flags, Services};
use indicatif::{ProgressBar, ProgressStyle};

/// CorridorVLA-RT: run a VLA policy's action chunks safely on a (simulated) robot arm.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run episodes end to end: policy process + executor process on the MuJoCo arm.
    Run(RunArgs),
    /// Relay the services over Zenoh, for a policy on another machine (robot side, policy
    /// side, or the latency bench): runs `corridor-bridge`, so `corridor bridge --help` is its help.
    #[command(disable_help_flag = true)]
    Bridge {
        /// `robot …`, `policy …` or `bench …` (see `corridor bridge --help`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0..)]
        args: Vec<String>,
    },
    /// The corridor study: train the ablation variants, evaluate them through the executor
    /// under nominal and harder conditions, inject faults; cached and resumable (docs/eval.md).
    Eval(eval::EvalArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
enum PolicyKind {
    /// The built-in scripted expert (no model needed).
    Expert,
    /// An ONNX policy bundle (`--bundle`).
    Onnx,
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
enum ClockKind {
    /// Lockstep simulated time: deterministic and faster than real time.
    Sim,
    /// Real time at 1 kHz (the executor's deployment mode).
    Wall,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Task: reach, push or pick_place.
    #[arg(long, default_value = "pick_place")]
    task: String,
    /// Episodes [range: 1 <= x <= 1000000]
    #[arg(long, default_value_t = 5, value_parser = flags::int::<u32>(1, 1_000_000))]
    episodes: u32,
    /// Seed of the first episode [range: 0 <= x <= 2^64-1]
    #[arg(long, default_value_t = 0, value_parser = flags::int::<u64>(0, u64::MAX))]
    seed: u64,
    /// Policy.
    #[arg(long, value_enum, default_value = "expert")]
    policy: PolicyKind,
    /// Policy bundle folder (with `--policy onnx`).
    #[arg(long)]
    bundle: Option<PathBuf>,
    /// Clock of the executor.
    #[arg(long, value_enum, default_value = "sim")]
    clock: ClockKind,
    /// Executor configuration (TOML; `corridor-executor --print-config` shows every key).
    #[arg(long)]
    executor_config: Option<PathBuf>,
    /// Run folder (default runs/<task>-<unix time>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Show the processes' logs (otherwise warnings only).
    #[arg(long)]
    verbose: bool,
    /// End the run with an error when the policy has sent no chunk this long after the start
    /// (s): it is not running on these services, or hangs [range: 0 <= x <= 86400]
    #[arg(long, default_value_t = 30.0, value_parser = flags::real(0.0, 86_400.0))]
    connect_timeout_s: f64,
    /// One more argument for `corridor-executor` (repeatable, in order), e.g. the harder
    /// conditions and injected faults of an evaluation: `--executor-arg=--fault=push`.
    #[arg(long = "executor-arg", value_name = "ARG", allow_hyphen_values = true)]
    executor_args: Vec<String>,
    /// One more argument for `corridor-policy` (repeatable, in order).
    #[arg(long = "policy-arg", value_name = "ARG", allow_hyphen_values = true)]
    policy_args: Vec<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Run(a) => run(a),
        Cmd::Eval(a) => eval::eval(a),
        Cmd::Bridge { args } => bridge(&args),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("corridor: error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `corridor bridge …`: replaced by `corridor-bridge …` (its own program, so that the main job
/// does not build Zenoh); signals and the exit code are then the bridge's own.
fn bridge(args: &[String]) -> Result<ExitCode, String> {
    use std::os::unix::process::CommandExt;
    let exe = sibling("corridor-bridge").map_err(|_| {
        "corridor-bridge is not built next to corridor (cargo build --release -p corridor-bridge --bin corridor-bridge)".to_string()
    })?;
    let e = Command::new(&exe).args(args).exec();
    Err(format!("cannot run {}: {e}", exe.display()))
}

fn sibling(name: &str) -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot locate myself: {e}"))?;
    let p = exe.with_file_name(name);
    if p.exists() {
        Ok(p)
    } else {
        Err(format!("{} not found next to {} (build it: cargo build --release -p corridor-executor-app -p corridor-model --bin corridor-executor --bin corridor-policy)", name, exe.display()))
    }
}

/// The cameras a vision bundle was trained on (its manifest's `[image]`); `None` for a state
/// bundle. The policy process checks the rest of the table when it loads the bundle.
#[derive(Debug)]
struct Vision {
    cameras: Vec<String>,
    width: u32,
    height: u32,
}

fn vision_of(bundle: &Path) -> Result<Option<Vision>, String> {
    let p = bundle.join("manifest.toml");
    let text = std::fs::read_to_string(&p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
    let t: toml::Table = text.parse().map_err(|e| format!("{}: {e}", p.display()))?;
    let Some(im) = t.get("image") else { return Ok(None) };
    let bad = |what: &str| format!("{}: [image] {what}", p.display());
    let cameras = im.get("cameras").and_then(|c| c.as_array()).ok_or_else(|| bad("needs cameras = [\"front\", …]"))?;
    let cameras: Vec<String> = cameras.iter().map(|c| c.as_str().map(str::to_owned).ok_or_else(|| bad("cameras must be strings"))).collect::<Result<_, _>>()?;
    let dim = |k: &str| im.get(k).and_then(|v| v.as_integer()).and_then(|v| u32::try_from(v).ok()).ok_or_else(|| bad(&format!("needs {k} (pixels)")));
    Ok(Some(Vision { cameras, width: dim("width")?, height: dim("height")? }))
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: kill(2) on a pid we spawned; no memory is involved.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
}

fn stop_child(mut child: Child, name: &str) {
    signal(&child, libc::SIGINT);
    let until = Instant::now() + Duration::from_secs(5);
    while Instant::now() < until {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!("corridor: {name} did not stop on SIGINT; killing it");
    let _ = child.kill();
    let _ = child.wait();
}

fn run(a: RunArgs) -> Result<ExitCode, String> {
    let stop = corridor_process::install_stop_handlers().map_err(|e| e.to_string())?;
    if a.policy == PolicyKind::Onnx && a.bundle.is_none() {
        return Err("--policy onnx needs --bundle DIR".into());
    }
    if let Some(b) = &a.bundle {
        if !b.join("manifest.toml").is_file() {
            return Err(format!("--bundle {}: no manifest.toml there (a policy bundle is a folder with manifest.toml, encoder.onnx, expert.onnx)", b.display()));
        }
    }
    let policy_bin = sibling("corridor-policy")?;
    let exec_bin = sibling("corridor-executor")?;
    let vision = match (&a.policy, &a.bundle) {
        (PolicyKind::Onnx, Some(b)) => vision_of(b)?,
        _ => None,
    };
    let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/{}-{stamp}", a.task)));
    std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let prefix = format!("corridor-run-{}", std::process::id());
    let log_env = if a.verbose { "info" } else { "warn" };

    // The recorder opens the services first, as a third, passive participant.
    let sv = Services::builder().prefix(prefix.clone()).node_name("corridor-run").open().map_err(|e| e.to_string())?;
    let obs_rx = sv.observation_subscriber().map_err(|e| e.to_string())?;
    let tel_rx = sv.telemetry_subscriber().map_err(|e| e.to_string())?;
    let chunk_rx = sv.chunk_subscriber().map_err(|e| e.to_string())?;
    // A vision bundle: a third process renders the cameras from the executor's scene states.
    let camera_services = if vision.is_some() { Some(sv.camera_services().map_err(|e| e.to_string())?) } else { None };
    let frame_rx = match &camera_services {
        Some(c) => Some(c.image_subscriber().map_err(|e| e.to_string())?),
        None => None,
    };
    let mut camera = match &vision {
        Some(v) => {
            let cam_bin = sibling("corridor-camera").map_err(|_| "a vision bundle needs corridor-camera next to corridor (cargo build --release -p corridor-camera)".to_string())?;
            let child = Command::new(&cam_bin)
                .args(["serve", "--prefix", &prefix, "--cameras", &v.cameras.join(","), "--width", &v.width.to_string(), "--height", &v.height.to_string()])
                .arg("--stats-json")
                .arg(out.join("camera_stats.json"))
                .env("RUST_LOG", log_env)
                .stdout(Stdio::null())
                .spawn()
                .map_err(|e| format!("cannot start {}: {e}", cam_bin.display()))?;
            Some(child)
        }
        None => None,
    };

    let mut pcmd = Command::new(&policy_bin);
    pcmd.arg("--prefix").arg(&prefix).env("RUST_LOG", log_env);
    if a.clock == ClockKind::Sim {
        // Infer only when the executor asks: the noise stream is then consumed in the same order
        // every run, so a lockstep run is reproducible.
        pcmd.arg("--lockstep");
    }
    match a.policy {
        PolicyKind::Expert => pcmd.args(["--mode", "expert"]),
        PolicyKind::Onnx => pcmd.args(["--mode", "onnx"]).arg("--bundle").arg(a.bundle.as_deref().unwrap_or(Path::new("."))),
    };
    pcmd.args(&a.policy_args);
    let policy = match pcmd.stdout(Stdio::null()).spawn() {
        Ok(p) => p,
        Err(e) => {
            if let Some(c) = camera.take() {
                stop_child(c, "corridor-camera");
            }
            return Err(format!("cannot start {}: {e}", policy_bin.display()));
        }
    };

    let summary_path = out.join("executor_summary.json");
    let mut ecmd = Command::new(&exec_bin);
    ecmd.args(["--task", &a.task, "--episodes", &a.episodes.to_string(), "--seed", &a.seed.to_string(), "--prefix", &prefix])
        .arg("--clock")
        .arg(if a.clock == ClockKind::Sim { "sim" } else { "wall" })
        .arg("--summary-json")
        .arg(&summary_path)
        .args(["--output", "jsonl"])
        // An evaluation: each episode starts from a clean executor (the harness is the operator).
        .arg("--reset-latch-each-episode")
        .env("RUST_LOG", log_env)
        .stdout(Stdio::piped());
    if let Some(c) = &a.executor_config {
        ecmd.arg("--config").arg(c);
    }
    if let Some(b) = &a.bundle {
        // The executor enforces the corridor the bundle was trained with.
        ecmd.arg("--bundle").arg(b);
    }
    if vision.is_some() {
        ecmd.arg("--publish-scene");
    }
    ecmd.args(&a.executor_args);
    let mut exec = match ecmd.spawn() {
        Ok(c) => c,
        Err(e) => {
            stop_child(policy, "corridor-policy");
            if let Some(c) = camera.take() {
                stop_child(c, "corridor-camera");
            }
            return Err(format!("cannot start {}: {e}", exec_bin.display()));
        }
    };
    let camera_note = camera.as_ref().map(|c| format!(", camera pid {}", c.id())).unwrap_or_default();
    println!("corridor run: {} × {} with the {:?} policy, {:?} clock; policy pid {}, executor pid {}{camera_note}; services {prefix}/*", a.episodes, a.task, a.policy, a.clock, policy.id(), exec.id());

    // Executor stdout (JSON lines, `corridor_process::RunEvent`) → progress bar, episode lines
    // and the run summary (a thread: reading blocks).
    let bar = ProgressBar::new(a.episodes as u64);
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} episodes {msg}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    let stdout = exec.stdout.take().ok_or("no executor stdout")?;
    let b2 = bar.clone();
    let reader = std::thread::spawn(move || {
        let mut summary = None;
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            match serde_json::from_str::<RunEvent>(&line) {
                Ok(RunEvent::Episode(e)) => {
                    b2.inc(1);
                    if b2.is_hidden() {
                        println!("{e}");
                    } else {
                        b2.println(e.to_string());
                    }
                }
                Ok(RunEvent::Summary(s)) => summary = Some(*s),
                Err(_) => b2.println(line),
            }
        }
        summary
    });

    let mut rec = report::Recording::default();
    let mut exit = None;
    let mut policy_died = None;
    let mut camera_died = None;
    let mut never_connected = false;
    let started = Instant::now();
    let mut policy = Some(policy);
    while exit.is_none() {
        let mut got = false;
        while let Ok(Some(o)) = obs_rx.try_receive() {
            rec.observation(&o);
            got = true;
        }
        while let Ok(Some(c)) = chunk_rx.try_receive() {
            rec.chunk(&c);
            got = true;
        }
        while let Ok(Some(t)) = tel_rx.try_receive() {
            rec.telemetry(&t);
            got = true;
        }
        if let Some(rx) = &frame_rx {
            while let Ok(Some(f)) = rx.try_receive() {
                rec.frame(&f);
                got = true;
            }
        }
        // A camera that exits ends the run like a policy that does: nothing would see again.
        if let Some(c) = camera.as_mut() {
            if let Ok(Some(st)) = c.try_wait() {
                camera_died = Some(st);
                camera = None;
                signal(&exec, libc::SIGINT);
            }
        }
        if stop.load(Ordering::Relaxed) {
            signal(&exec, libc::SIGINT);
        }
        // A policy that exits ends the run: the executor would only wait for chunks.
        if let Some(p) = policy.as_mut() {
            if let Ok(Some(st)) = p.try_wait() {
                policy_died = Some(st);
                policy = None;
                signal(&exec, libc::SIGINT);
            }
        }
        if !never_connected && rec.chunks.is_empty() && started.elapsed().as_secs_f64() > a.connect_timeout_s {
            never_connected = true;
            signal(&exec, libc::SIGINT);
        }
        if let Ok(Some(st)) = exec.try_wait() {
            exit = Some(st);
        }
        if !got {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    bar.finish_and_clear();
    if let Some(p) = policy {
        stop_child(p, "corridor-policy");
    }
    if let Some(c) = camera {
        stop_child(c, "corridor-camera");
    }
    let summary = reader.join().ok().flatten();
    if let Some(s) = &summary {
        println!("{}", s.human());
    }
    let status = exit.ok_or("executor did not finish")?;
    if let Some(st) = policy_died {
        return Err(format!("corridor-policy exited ({st}) before the run ended; its error is above"));
    }
    if let Some(st) = camera_died {
        return Err(format!("corridor-camera exited ({st}) before the run ended; its error is above"));
    }
    if never_connected {
        return Err(format!("corridor-policy sent no chunk within {} s (--connect-timeout-s); its log is above (--verbose for more)", a.connect_timeout_s));
    }

    let files = report::write_plots(&out, &rec, summary.as_ref())?;
    let smooth = report::smoothness(&rec);
    if let Some(sm) = &smooth {
        println!(
            "plans: {} chunks, mean squared jerk {:.3e} m²/s⁶; {} splices, velocity jump mean {:.4} m/s, p95 {:.4} m/s",
            sm.chunks, sm.mean_squared_jerk, sm.splices, sm.splice_jump_mean_mps, sm.splice_jump_p95_mps
        );
    }
    let run = serde_json::json!({
        "task": a.task,
        "policy": format!("{:?}", a.policy).to_lowercase(),
        "bundle": a.bundle.as_ref().map(|b| b.display().to_string()),
        "clock": format!("{:?}", a.clock).to_lowercase(),
        "episodes": a.episodes,
        "seed": a.seed,
        "executor": summary,
        "recorded": {"observations": rec.obs.len(), "chunks": rec.chunks.len(), "telemetry": rec.tel.len(), "frames": rec.frames.len()},
        "camera": vision.as_ref().map(|v| {
            // The camera's own statistics (frames, render time), written when it stopped.
            let stats = std::fs::read_to_string(out.join("camera_stats.json")).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
            serde_json::json!({"cameras": v.cameras, "width": v.width, "height": v.height, "stats": stats})
        }),
        "plan_smoothness": smooth,
        "plots": files,
    });
    let sp = out.join("summary.json");
    std::fs::write(&sp, serde_json::to_string_pretty(&run).map_err(|e| e.to_string())?).map_err(|e| format!("cannot write {}: {e}", sp.display()))?;
    let pngs: Vec<&String> = files.iter().filter(|f| f.ends_with(".png")).collect();
    println!("report: {} ({} files; plots: {})", sp.display(), files.len() + 1, if pngs.is_empty() { "none".to_string() } else { pngs.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ") });
    if stop.load(Ordering::Relaxed) {
        return Ok(ExitCode::from(130));
    }
    Ok(if status.success() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_connect_timeout_is_a_finite_number_of_seconds() {
        for bad in ["nan", "NaN", "inf", "-inf", "-1", "1e400", "x", ""] {
            let r = Cli::try_parse_from(["corridor", "run", "--connect-timeout-s", bad]);
            assert!(r.is_err(), "--connect-timeout-s {bad} accepted");
        }
        for good in ["0", "0.0", "30", "1e3"] {
            assert!(Cli::try_parse_from(["corridor", "run", "--connect-timeout-s", good]).is_ok(), "{good}");
        }
    }

    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<Cli>();
    }
}
