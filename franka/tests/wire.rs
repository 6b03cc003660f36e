//! The libfranka v10 wire layouts, pinned: the sizes of docs/franka-protocol.md, the offset of
//! every field this client reads or writes, and a hash of each whole table. A failure means a
//! field moved, resized or was renamed: that breaks the protocol with every robot of this
//! version, so check it against libfranka's research-interface headers before re-pinning.
#![allow(clippy::unwrap_used)]

use corridor_franka::wire::{
    contiguous_end, Field, COLLISION_BEHAVIOR_LAYOUT, COLLISION_BEHAVIOR_SIZE, GRIPPER_GRASP_LAYOUT, GRIPPER_GRASP_SIZE, GRIPPER_STATE_LAYOUT,
    GRIPPER_STATE_SIZE, MOVE_REQUEST_LAYOUT, MOVE_REQUEST_SIZE, ROBOT_COMMAND_LAYOUT, ROBOT_COMMAND_SIZE, ROBOT_STATE_LAYOUT, ROBOT_STATE_SIZE,
};

/// FNV-1a over (name, offset, size) of every field.
fn hash(layout: &[Field]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |b: &[u8]| {
        for &x in b {
            h ^= u64::from(x);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for f in layout {
        eat(f.name.as_bytes());
        eat(&(f.offset as u64).to_le_bytes());
        eat(&(f.size as u64).to_le_bytes());
    }
    h
}

fn offset(layout: &[Field], name: &str) -> (usize, usize) {
    let f = layout.iter().find(|f| f.name == name).unwrap_or_else(|| panic!("no field {name}"));
    (f.offset, f.size)
}

#[test]
fn sizes_are_the_protocols() {
    assert_eq!(ROBOT_STATE_SIZE, 1377);
    assert_eq!(ROBOT_COMMAND_SIZE, 371);
    assert_eq!(MOVE_REQUEST_SIZE, 113);
    assert_eq!(COLLISION_BEHAVIOR_SIZE, 416);
    assert_eq!(GRIPPER_STATE_SIZE, 23);
    assert_eq!(GRIPPER_GRASP_SIZE, 40);
    for (layout, size) in [
        (&ROBOT_STATE_LAYOUT[..], ROBOT_STATE_SIZE),
        (&ROBOT_COMMAND_LAYOUT[..], ROBOT_COMMAND_SIZE),
        (&MOVE_REQUEST_LAYOUT[..], MOVE_REQUEST_SIZE),
        (&COLLISION_BEHAVIOR_LAYOUT[..], COLLISION_BEHAVIOR_SIZE),
        (&GRIPPER_STATE_LAYOUT[..], GRIPPER_STATE_SIZE),
        (&GRIPPER_GRASP_LAYOUT[..], GRIPPER_GRASP_SIZE),
    ] {
        assert_eq!(contiguous_end(layout), size, "packed, no gaps, no overlap");
    }
}

#[test]
fn the_fields_we_read_are_where_libfranka_puts_them() {
    let s = &ROBOT_STATE_LAYOUT;
    for (name, at, size) in [
        ("message_id", 0, 8),
        ("O_T_EE", 8, 64),
        ("O_T_EE_d", 72, 64),
        ("elbow", 496, 8),
        ("tau_J", 512, 28),
        ("q", 596, 28),
        ("q_d", 624, 28),
        ("dq", 652, 28),
        ("dq_d", 680, 28),
        ("ddq_d", 708, 28),
        ("tau_ext_hat_filtered", 840, 28),
        ("O_F_ext_hat_K", 868, 24),
        ("motion_generator_mode", 1288, 1),
        ("controller_mode", 1289, 1),
        ("errors", 1290, 41),
        ("reflex_reason", 1331, 41),
        ("robot_mode", 1372, 1),
        ("control_command_success_rate", 1373, 4),
    ] {
        assert_eq!(offset(s, name), (at, size), "RobotState.{name}");
    }
    let c = &ROBOT_COMMAND_LAYOUT;
    for (name, at, size) in [("message_id", 0, 8), ("q_c", 8, 56), ("motion_generation_finished", 313, 1), ("torque_command_finished", 370, 1)] {
        assert_eq!(offset(c, name), (at, size), "RobotCommand.{name}");
    }
    let m = &MOVE_REQUEST_LAYOUT;
    for (name, at, size) in
        [("controller_mode", 0, 4), ("motion_generator_mode", 4, 4), ("maximum_path_deviation", 8, 24), ("maximum_goal_pose_deviation", 32, 24)]
    {
        assert_eq!(offset(m, name), (at, size), "Move.{name}");
    }
    let g = &GRIPPER_STATE_LAYOUT;
    for (name, at, size) in [("message_id", 0, 4), ("width", 4, 8), ("max_width", 12, 8), ("is_grasped", 20, 1), ("temperature", 21, 2)] {
        assert_eq!(offset(g, name), (at, size), "GripperState.{name}");
    }
    assert_eq!(offset(&GRIPPER_GRASP_LAYOUT, "epsilon_inner"), (8, 8), "Grasp: the epsilons come right after the width");
}

/// The whole tables, as reviewed against libfranka-common `d96c221a` and franky-sim 1.0.4.
const PINNED: [(&str, u64); 6] = [
    ("RobotState", 0x0eba_82e2_6477_e1c8),
    ("RobotCommand", 0x9fa5_c1aa_c472_1fdb),
    ("Move::Request", 0x7876_ad9d_820c_7772),
    ("SetCollisionBehavior::Request", 0x34df_16de_668b_5de0),
    ("GripperState", 0x7de1_05b3_dfd8_98ea),
    ("Grasp::Request", 0xccd9_2957_ebc6_acec),
];

#[test]
fn layouts_are_pinned() {
    let tables: [&[Field]; 6] =
        [&ROBOT_STATE_LAYOUT, &ROBOT_COMMAND_LAYOUT, &MOVE_REQUEST_LAYOUT, &COLLISION_BEHAVIOR_LAYOUT, &GRIPPER_STATE_LAYOUT, &GRIPPER_GRASP_LAYOUT];
    let mut bad = Vec::new();
    for ((name, pinned), t) in PINNED.iter().zip(tables) {
        let got = hash(t);
        if got != *pinned {
            bad.push(format!("(\"{name}\", {got:#018x})"));
        }
    }
    assert!(bad.is_empty(), "a layout changed; after checking it against libfranka's headers, pin: {}", bad.join(", "));
}
