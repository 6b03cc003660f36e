//! Allocation-free timing statistics: the workspace's one latency histogram
//! ([`corridor_ipc::stats::LatencyHistogram`], HDR, 2 significant digits), under the name the
//! executor has always used for it.

pub use corridor_ipc::stats::LatencyHistogram;
/// The executor's tick-timing histogram (lateness, compute).
pub use corridor_ipc::stats::LatencyHistogram as Histogram;
