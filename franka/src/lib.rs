//! # corridor-franka — a Franka (FR3/Panda) behind `corridor_arm::Robot`
//!
//! A Rust client of the libfranka network protocol, robot server version 10 and gripper server
//! version 3: what libfranka 0.18 to 0.21 and the simulator franky-sim 1.0.4 speak.
//!
//! * [`wire`]: the messages, encoded and decoded field by field in little-endian, with layout
//!   tables checked at compile time against the protocol's sizes (state 1377 B, command 371 B,
//!   Move 113 B, …);
//! * [`FrankaRobot`]: the TCP command channel (Connect with a version check, Move, StopMove,
//!   AutomaticErrorRecovery, SetCollisionBehavior, SetJointImpedance, each status a typed
//!   error) and the 1 kHz UDP state/command exchange (message ids echoed,
//!   `motion_generation_finished`, robot mode and error flags decoded);
//! * [`FrankaArm`]: [`corridor_arm::Robot`] on top, the robot's packets as the clock, each
//!   command checked against the limits the real robot's reflexes enforce ([`StreamCheck`]);
//! * [`Gripper`]: the Franka Hand (homing, move, grasp, stop), and [`GripperWorker`], the
//!   thread that drives it for [`FrankaArm`]'s `write_gripper`.
//!
//! No simulator and no libfranka are linked: the dependencies are corridor-arm, thiserror,
//! tracing and libc (`poll(2)`).
//!
//! ## Why not libfranka-rs
//! The crate `libfranka-rs` (0.9.0, April 2022, by Marco Boneberger) is a port of libfranka
//! 0.9. It was read before writing this one, and replaced rather than used or forked:
//! * it speaks robot protocol **version 5**, whose RobotState is all f64 and laid out
//!   differently (no accelerometers; the v10 state is f32 and 1377 bytes), so a current robot
//!   or franky-sim refuses or misreads it; porting it means rewriting every wire struct, which
//!   is most of what this crate is;
//! * its API is libfranka's: `control(callback)` owns the thread and calls the user back every
//!   millisecond, while the executor ticks [`corridor_arm::Robot`] itself (read, compute,
//!   write, step), so it would be used through an adapter thread and a hand-off, the latency we
//!   want to avoid;
//! * it is licensed EUPL-1.2-or-later, this workspace Apache-2.0.
//!
//! The protocol here was written from libfranka's research-interface headers and its
//! `robot_impl.cpp`/`control_loop.cpp` (see `docs/franka-protocol.md`), then checked against
//! franky-sim (`tests/franky_sim.rs`).
//!
//! ## What a real robot adds
//! franky-sim checks nothing the real robot's controller checks (start pose, velocity,
//! acceleration and jerk discontinuities, collisions): a stream it accepts can still trip a
//! reflex on a real FR3. This crate sends commands unfiltered; keeping them inside
//! [`corridor_arm::ArmLimits::fr3`] is the executor's job.
#![warn(missing_docs)]
#![allow(clippy::needless_range_loop)]

pub mod arm;
pub mod error;
pub mod gripper;
mod net;
pub mod robot;
#[cfg(feature = "stand-in")]
pub mod stand_in;
pub mod stream;
pub mod wire;

pub use arm::{ArmConfig, FrankaArm, FRANKA_HOME};
pub use error::FrankaError;
pub use gripper::{Gripper, GripperDrive, GripperWorker};
pub use robot::{Config, FrankaRobot, LoopStats};
pub use stream::{StreamCheck, StreamExcess, StreamPeaks, StreamState};
pub use wire::{CollisionBehavior, ErrorFlags, MoveRequest, MoveStatus, RobotMode, RobotState};
