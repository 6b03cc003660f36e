//! The policy host's monotonic clock (what `ActionChunk::send_time_ns` is stamped with): the
//! messages' one time base, shared with the executor.

pub use corridor_ipc::time::monotonic_ns;
