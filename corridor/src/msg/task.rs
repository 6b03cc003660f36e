//! Task ids, the `Observation::task_id` values (and the datasets' `task_index`, and the policy
//! graphs' `task` input): the index into the bundled tasks.

/// Move the TCP to a point.
pub const REACH: u32 = 0;
/// Push the cube into a goal region.
pub const PUSH: u32 = 1;
/// Pick the cube up and place it in the bin.
pub const PICK_PLACE: u32 = 2;

/// Number of tasks.
pub const COUNT: usize = 3;
/// Short names, indexed by id.
pub const NAMES: [&str; COUNT] = ["reach", "push", "pick_place"];

/// Name of task `id`.
pub const fn name_of(id: u32) -> Option<&'static str> {
    if (id as usize) < COUNT {
        Some(NAMES[id as usize])
    } else {
        None
    }
}

/// Id of the task named `name`.
pub fn from_name(name: &str) -> Option<u32> {
    NAMES.iter().position(|n| *n == name).map(|i| i as u32)
}
