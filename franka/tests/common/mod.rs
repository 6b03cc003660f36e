//! franky-sim as a separate process, from the project's own venv (`make setup-franka`).
#![allow(dead_code, clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// franky-sim runs a 1 kHz Python loop and its ports are fixed: one at a time per process.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

pub fn serial() -> MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

pub fn venv() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv-franka")
}

/// The venv's executable `name`, or a failure naming the make target.
pub fn venv_bin(name: &str) -> PathBuf {
    let p = venv().join("bin").join(name);
    assert!(p.exists(), "{} not found: run `make setup-franka` (scripts/setup_franka.sh) to create .venv-franka with franky-sim 1.0.4", p.display());
    p
}

/// A loopback address of its own per test binary (franky-sim's ports are fixed; other test
/// binaries may run a franky-sim at the same time).
pub fn host(n: u8) -> String {
    format!("127.0.{}.{n}", 80 + std::process::id() % 100)
}

/// A running franky-sim, killed on drop.
pub struct FrankySim {
    pub child: Child,
    pub host: String,
}

impl FrankySim {
    pub fn start(host: &str) -> Self {
        let mut cmd = Command::new(venv_bin("franky-sim"));
        cmd.args(["--simulator", "mujoco", "--hostname", host]);
        Self::spawn(cmd, host)
    }

    /// franky-sim with the task library's cube and bin (scripts/franky_objects.py), its objects'
    /// side channel on `host:port`.
    pub fn start_with_objects(host: &str, port: u16) -> Self {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/franky_objects.py");
        let mut cmd = Command::new(venv_bin("python"));
        cmd.arg(script).args(["--hostname", host, "--object-port", &port.to_string()]);
        Self::spawn(cmd, host)
    }

    fn spawn(mut cmd: Command, host: &str) -> Self {
        let mut child = cmd
            .env("PYTHONUNBUFFERED", "1")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn franky-sim");
        let out = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if line.contains("Connect to the server using") {
                    let _ = tx.send(());
                }
            }
        });
        let t0 = Instant::now();
        if rx.recv_timeout(Duration::from_secs(60)).is_err() {
            let _ = child.kill();
            panic!("franky-sim did not come up on {host} within 60 s");
        }
        eprintln!("franky-sim up on {host} after {:.1} s", t0.elapsed().as_secs_f64());
        Self { child, host: host.to_owned() }
    }

    /// SIGKILL, as a crash.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for FrankySim {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A minimum-jerk blend from 0 to 1 over s in [0, 1] (zero velocity, acceleration at both ends).
pub fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}
