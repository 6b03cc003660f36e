#![allow(dead_code)]
use corridor_sim::PlantState;

/// Every float of a state, as bits, for last-bit comparisons.
pub fn bits(s: &PlantState) -> Vec<u64> {
    let mut v = vec![s.arm.time.to_bits(), s.arm.gripper_cmd.to_bits(), u64::from(s.task.id())];
    v.extend(s.arm.q.iter().chain(&s.arm.qd).chain(&s.arm.q_cmd).chain(&s.fingers).map(|x| x.to_bits()));
    v.extend(s.arm.ee.pos.iter().chain(s.arm.ee.rot.coords.iter()).map(|x| x.to_bits()));
    v.extend(s.object.pos.iter().chain(s.object.rot.coords.iter()).map(|x| x.to_bits()));
    v.extend(s.goal.iter().map(|x| x.to_bits()));
    v
}
