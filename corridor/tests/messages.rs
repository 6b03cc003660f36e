//! Message validation: every check has its own error variant and class; a valid chunk passes;
//! random bytes never panic.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
mod common;

use common::{cases, rng};
use corridor::msg::{layout, CHUNK_ERROR_CLASSES};
use corridor::{ActionChunk, ChunkError, ChunkLimits, Observation, ObservationError};
use rand::Rng;

/// The contract's sample chunk, which validates.
fn valid() -> ActionChunk {
    ActionChunk::example()
}

#[test]
fn each_check_maps_to_its_own_error() {
    let lim = ChunkLimits::default();
    assert_eq!(valid().validate(&lim), Ok(()));
    let cases: Vec<(Box<dyn Fn(&mut ActionChunk)>, ChunkError)> = vec![
        (Box::new(|c| c.t = 0), ChunkError::BadSteps { t: 0 }),
        (Box::new(|c| c.t = 65), ChunkError::BadSteps { t: 65 }),
        (Box::new(|c| c.d = 9), ChunkError::BadWidth { d: 9 }),
        (Box::new(|c| c.d = 17), ChunkError::BadWidth { d: 17 }),
        (Box::new(|c| c.k = 0), ChunkError::BadAnchors { k: 0 }),
        (Box::new(|c| c.k = 9), ChunkError::BadAnchors { k: 9 }),
        (Box::new(|c| { c.t = 2; c.k = 3 }), ChunkError::BadAnchors { k: 3 }),
        (Box::new(|c| c.step_period_ns = 0), ChunkError::BadStepPeriod { ns: 0 }),
        (Box::new(|c| c.actions[7][4] = f32::NAN), ChunkError::NonFiniteAction { step: 7, col: 4 }),
        (Box::new(|c| c.actions[3][9] = f32::INFINITY), ChunkError::NonFiniteAction { step: 3, col: 9 }),
        (Box::new(|c| c.anchors[2][1] = f32::NAN), ChunkError::NonFiniteAnchor { k: 2 }),
        (Box::new(|c| c.actions[5][1] = 0.2), ChunkError::TranslationTooLarge { step: 5 }),
        (Box::new(|c| c.actions[6][5] = 1.0), ChunkError::RotationTooLarge { step: 6 }),
        (Box::new(|c| c.actions[8][layout::GRIPPER] = -1.5), ChunkError::GripperOutOfRange { step: 8 }),
        (Box::new(|c| c.actions[9][layout::DP.start + 2] = -0.3), ChunkError::DisplacementTooLarge { step: 9 }),
        (Box::new(|c| c.anchors[1] = [0.0, 0.0, 0.4]), ChunkError::AnchorTooLarge { k: 1 }),
        (Box::new(|c| c.flags = 0x10), ChunkError::ReservedFlags { flags: 0x10 }),
    ];
    let mut seen = [false; CHUNK_ERROR_CLASSES];
    for (mutate, want) in cases {
        let mut c = valid();
        mutate(&mut c);
        assert_eq!(c.validate(&lim), Err(want));
        seen[want.class()] = true;
        assert!(!want.to_string().is_empty());
        assert!(!ChunkError::CLASS_NAMES[want.class()].is_empty());
    }
    assert!(seen.iter().all(|s| *s), "every class exercised");
    // values beyond the used T/D/K are ignored (garbage in unused capacity is harmless)
    let mut c = valid();
    c.actions[60][0] = f32::NAN;
    c.actions[0][15] = f32::NAN;
    c.anchors[7][0] = f32::NAN;
    assert_eq!(c.validate(&lim), Ok(()));
}

#[test]
fn random_bytes_never_panic_and_do_not_validate() {
    let mut r = rng(40);
    let lim = ChunkLimits::default();
    let mut accepted = 0;
    for _ in 0..cases(2000) {
        let mut c = ActionChunk::zeroed();
        // SAFETY: ActionChunk is repr(C) plain old data of integers and floats, for which
        // every bit pattern is a valid value; we overwrite exactly its size in bytes.
        let bytes = unsafe { std::slice::from_raw_parts_mut(&mut c as *mut ActionChunk as *mut u8, std::mem::size_of::<ActionChunk>()) };
        r.fill(bytes);
        if c.validate(&lim).is_ok() {
            accepted += 1;
        }
    }
    assert_eq!(accepted, 0);
}

#[test]
fn observation_validation() {
    let mut o = Observation::zeroed();
    assert_eq!(o.validate(), Err(ObservationError::BadJointCount { n: 0 }));
    o.n_joints = 7;
    assert_eq!(o.validate(), Ok(()));
    o.qd[3] = f64::NAN;
    assert_eq!(o.validate(), Err(ObservationError::NonFinite));
    o.qd[3] = 0.0;
    o.q[8] = f64::NAN; // beyond n_joints: ignored
    assert_eq!(o.validate(), Ok(()));
    o.n_joints = 10;
    assert_eq!(o.validate(), Err(ObservationError::BadJointCount { n: 10 }));
}

#[test]
fn message_sizes_are_fixed() {
    // the chunk is the big one; its size is part of the IPC contract (docs/contract.md)
    assert_eq!(std::mem::size_of::<ActionChunk>(), 7 * 8 + 6 * 4 + 64 * 16 * 4 + 8 * 3 * 4);
    assert!(std::mem::size_of::<corridor::Telemetry>() < 1024);
}
