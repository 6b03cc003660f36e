//! The bundled scene's geometry, defined once. `sim/assets/panda_scene.xml` is built to
//! these numbers; the scene sampler, the success predicates, the scripted expert and the mock
//! plant all read them from here.
use core::f64::consts::PI;

use nalgebra::{Quaternion, Unit, UnitQuaternion, Vector3};

/// Table top height [m]: the world's z = 0, where the arm's base stands.
pub const TABLE_Z: f64 = 0.0;
/// Half edge of the cube [m]; resting on the table its centre is at this height.
pub const CUBE_HALF: f64 = 0.025;
/// Largest yaw the scene sampler gives the cube [rad] (±45°: any rotation of a cube about z
/// is within 45° of one that faces the fingers).
pub const CUBE_YAW_MAX: f64 = PI / 4.0;

/// Inner half width of the bin [m] (walls centred at ±0.076, 4 mm half thick).
pub const BIN_INNER_HALF: f64 = 0.072;
/// Height of the bin's walls above the table [m].
pub const BIN_WALL_HEIGHT: f64 = 0.05;
/// Top of the bin's floor above the table [m] (8 mm plate).
pub const BIN_FLOOR_Z: f64 = 0.008;
/// How far the finger tips reach below the TCP [m] (the TCP sits between the pads).
pub const FINGER_TIP_BELOW_TCP: f64 = 0.009;
/// Radius of the closed fingers seen as a pusher, around the TCP [m].
pub const PUSHER_RADIUS: f64 = 0.012;

/// Reach: success radius of the TCP around the target [m].
pub const REACH_TOL: f64 = 0.02;
/// Push: success radius, cube centre to goal in the table plane [m].
pub const PUSH_TOL: f64 = 0.03;
/// Push: the cube counts as on the table while its centre is below this height [m].
pub const ON_TABLE_MAX_Z: f64 = CUBE_HALF + 0.015;
/// Pick-place: the cube counts as inside the bin while its centre is below this height [m]
/// (resting on the floor it is at `BIN_FLOOR_Z + CUBE_HALF` = 3.3 cm; held above the walls
/// it is higher than `BIN_WALL_HEIGHT`).
pub const IN_BIN_MAX_Z: f64 = 0.06;
/// Pick-place: the gripper counts as released above this opening [m] (the cube's width + 5 mm).
pub const RELEASED_WIDTH: f64 = 2.0 * CUBE_HALF + 0.005;

/// The script's TCP height when pushing or grasping: the cube centre's [m].
pub const LOW_Z: f64 = CUBE_HALF;
/// Push: approach height above [`LOW_Z`] [m].
pub const PUSH_HOVER: f64 = 0.08;
/// Push: pusher centre to cube centre at contact, along the push direction [m].
pub const PUSH_CONTACT: f64 = CUBE_HALF + PUSHER_RADIUS;
/// Pick: approach height above the cube centre [m].
pub const PICK_HOVER: f64 = 0.10;
/// Pick: TCP height of the lift and the carry [m] (the cube's bottom clears the bin walls).
pub const CARRY_Z: f64 = 0.16;
/// Pick: TCP height at which the cube is released over the bin [m]; lowering to the floor
/// would drive the finger tips into it, so the cube drops the last few centimetres.
pub const PLACE_Z: f64 = 0.085;
/// Pick: TCP height of the final retreat [m].
pub const RETREAT_Z: f64 = 0.20;

/// Gripper command "open" (LIBERO's convention: −1 open … +1 closed).
pub const GRIPPER_OPEN: f64 = -1.0;
/// Gripper command "closed".
pub const GRIPPER_CLOSED: f64 = 1.0;

/// The TCP pointing down, fingers along world y (a rotation by π about x): the home
/// orientation, which the script keeps. Built from its exact quaternion (0, 1, 0, 0) so that
/// no rounding of cos(π/2) leaks into the rotation errors.
pub fn tcp_down() -> UnitQuaternion<f64> {
    Unit::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// A yaw about world z by `yaw` [rad].
pub fn yaw(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
}

// The numbers fit together (checked when the crate compiles): at cube-centre height the finger
// tips stay above the table; carrying and placing, the bottom of a held cube clears the bin's
// walls; a cube resting on the bin floor counts as in the bin, one on a wall top does not.
const _: () = assert!(LOW_Z - FINGER_TIP_BELOW_TCP > TABLE_Z);
const _: () = assert!(CARRY_Z - CUBE_HALF > BIN_WALL_HEIGHT && PLACE_Z - CUBE_HALF > BIN_WALL_HEIGHT);
const _: () = assert!(BIN_FLOOR_Z + CUBE_HALF < IN_BIN_MAX_Z && BIN_WALL_HEIGHT + CUBE_HALF > IN_BIN_MAX_Z);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn down_is_pi_about_x() {
        let d = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
        assert!(tcp_down().angle_to(&d) < 1e-12);
        assert!((tcp_down() * Vector3::z()).z < -1.0 + 1e-12, "the TCP's z axis points down");
    }
}
