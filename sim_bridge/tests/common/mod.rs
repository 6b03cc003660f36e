#![allow(dead_code)]
use sim_bridge::PlantState;

/// Every float of a state, as bits, for last-bit comparisons.
pub fn bits(s: &PlantState) -> Vec<u64> {
    let mut v = vec![s.time.to_bits(), s.gripper_cmd.to_bits(), u64::from(s.task.id())];
    v.extend(s.q.iter().chain(&s.qd).chain(&s.q_cmd).chain(&s.fingers).map(|x| x.to_bits()));
    v.extend(s.ee.pos.iter().chain(s.ee.rot.coords.iter()).map(|x| x.to_bits()));
    v.extend(s.object.pos.iter().chain(s.object.rot.coords.iter()).map(|x| x.to_bits()));
    v.extend(s.goal.iter().map(|x| x.to_bits()));
    v
}
