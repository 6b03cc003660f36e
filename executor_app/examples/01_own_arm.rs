//! Example 01 — the executor on your own arm.
//!
//! Everything an arm needs is the `corridor_arm::Robot` trait; everything the executor process
//! needs around it is `corridor_executor_app`. This file uses `corridor-arm`,
//! `corridor-executor` and `corridor-executor-app` only — no simulator (an out-of-tree driver
//! crate depends on `corridor-executor-app` with `default-features = false`, which leaves the
//! simulated arm's binaries out).
//!
//! `MyArm` stands in for a real driver: it keeps the last command and "measures" a first-order
//! lag behind it. On hardware, `write_joint_targets` would hand the targets to the driver's
//! real-time interface (e.g. a lock-free single-slot buffer read by libfranka's callback) and
//! `read` would copy the latest measured state from it: nothing in these calls may allocate,
//! block or take a lock the driver's slower thread holds.
//!
//! Run it (then start a policy on the same prefix, e.g. example 02):
//! ```sh
//! cargo run -p corridor-executor-app --example 01_own_arm -- --prefix demo --seconds 30
//! cargo run -p corridor-executor-app --example 02_publish_chunks -- --prefix demo --seconds 30
//! ```
use std::process::ExitCode;

use clap::Parser;
use corridor_arm::{check_gripper, check_joint_targets, ArmLimits, ArmState, CommandError, Kinematics, PandaDh, Robot, ARM_DOF, PANDA_HOME};
use corridor_executor_app::{self as app, Process, ProcessArgs};
use corridor_executor::runner::{Stop, Until};

/// A Panda-like arm: analytic kinematics, 1 kHz command period, 10 ms tracking lag.
#[derive(Debug)]
struct MyArm {
    limits: ArmLimits,
    kin: PandaDh,
    dt: f64,
    time: f64,
    q: [f64; ARM_DOF],
    qd: [f64; ARM_DOF],
    q_cmd: [f64; ARM_DOF],
    gripper: f64,
}

impl MyArm {
    fn connect() -> Self {
        Self { limits: ArmLimits::panda(), kin: PandaDh::default(), dt: 0.001, time: 0.0, q: PANDA_HOME, qd: [0.0; ARM_DOF], q_cmd: PANDA_HOME, gripper: -1.0 }
    }
}

impl Robot for MyArm {
    fn timestep(&self) -> f64 {
        self.dt
    }
    fn limits(&self) -> &ArmLimits {
        &self.limits
    }
    fn home(&self) -> [f64; ARM_DOF] {
        PANDA_HOME
    }
    fn read(&self, out: &mut ArmState) {
        out.time = self.time;
        out.q = self.q;
        out.qd = self.qd;
        out.q_cmd = self.q_cmd;
        out.gripper_cmd = self.gripper;
        out.gripper_width = 0.04 * (1.0 - self.gripper);
        // A driver reports the measured flange/TCP pose; here: forward kinematics.
        out.ee = self.kin.clone().ee_pose(&self.q);
    }
    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        // The same checks every arm applies: length, finite, within the joint limits.
        self.q_cmd = check_joint_targets(q, &self.limits)?;
        Ok(())
    }
    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.gripper = check_gripper(cmd)?;
        Ok(())
    }
    fn step(&mut self) {
        for i in 0..ARM_DOF {
            self.qd[i] = (self.q_cmd[i] - self.q[i]) / 0.01;
            self.q[i] += self.qd[i] * self.dt;
        }
        self.time += self.dt;
    }
    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        Box::new(self.kin.clone())
    }
}

/// Example 01: the executor process on your own arm.
#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// Stop after this long (s); 0: until Ctrl-C [range: 0 <= x <= 86400]
    #[arg(long, default_value_t = 0.0, value_parser = corridor_ipc::flags::real(0.0, 86_400.0))]
    seconds: f64,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    app::init_logging();
    let run = || -> Result<ExitCode, app::AppError> {
        let Some(cfg) = cli.process.load_config()? else { return Ok(ExitCode::SUCCESS) };
        let mut p = Process::start(&cli.process, cfg, MyArm::connect(), "my-arm")?;
        let end = p.now() + (cli.seconds * 1e9) as u64;
        let forever = cli.seconds <= 0.0;
        p.run(&mut Until(|_: &mut corridor_executor::Executor<MyArm>, now: u64| if forever || now < end { Stop::Continue } else { Stop::Stop }));
        let (_, code) = p.finish("my-task")?;
        Ok(code)
    };
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("01_own_arm: error: {e}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
