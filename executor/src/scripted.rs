//! Scripted chunks for benchmarks and tests: a chunk whose commanded and planned EE motion
//! follow given per-step velocities, with anchors selected the way the monitor selects them.

use corridor::msg::layout;
use corridor::{ActionChunk, AnchorError, AnchorSelector, Observation, SelectionMode, T_MAX};

/// An empty chunk answering `obs` (its sequence, the observation it answers, `t` steps of
/// `step_ns`, the full action width), for a caller to fill in the actions and anchors.
pub fn answering(obs: &Observation, seq: u64, step_ns: u64, t: usize) -> ActionChunk {
    let mut c = ActionChunk::zeroed();
    c.seq = seq;
    c.answer(obs);
    c.send_time_ns = obs.time_ns;
    c.step_period_ns = step_ns;
    c.t = t.min(T_MAX) as u32;
    c.d = layout::D_MIN as u32;
    c
}

/// A chunk answering `obs`: `t` steps of `step_ns`, step `i` moving at `vel(i)` (m/s, world
/// frame), gripper open, planned Δp = commanded Δpos, K = 3 anchors (RDP with the default ε, 1 mm).
pub fn velocity_chunk(obs: &Observation, seq: u64, step_ns: u64, t: usize, vel: impl Fn(usize) -> [f64; 3], sel: &mut AnchorSelector) -> Result<ActionChunk, AnchorError> {
    let t = t.min(T_MAX);
    let mut c = answering(obs, seq, step_ns, t);
    c.k = 3;
    let dt = step_ns as f64 * 1e-9;
    let mut dp = [[0.0; 3]; T_MAX];
    for (i, d) in dp.iter_mut().enumerate().take(t) {
        let v = vel(i);
        for a in 0..3 {
            c.actions[i][layout::DPOS.start + a] = (v[a] * dt) as f32;
            c.actions[i][layout::DP.start + a] = (v[a] * dt) as f32;
            d[a] = c.actions[i][layout::DP.start + a] as f64;
        }
        c.actions[i][layout::GRIPPER] = *layout::GRIPPER_RANGE.start() as f32; // open
    }
    let s = sel.select(&dp[..t], 3, SelectionMode::default())?;
    for (k, &i) in s.indices().iter().enumerate() {
        let d = dp[i as usize];
        c.anchors[k] = [d[0] as f32, d[1] as f32, d[2] as f32];
    }
    Ok(c)
}
