//! # corridor-bridge — the corridor services over Zenoh, for a policy on another machine
//!
//! The executor and the policy talk over three iceoryx2 services on one host
//! ([`corridor_ipc`]). This crate relays them between a local iceoryx2 bus and Zenoh key
//! expressions, so the policy can run on a GPU host while the executor stays next to the arm:
//!
//! ```text
//!  robot host                                                 GPU host
//!  corridor-executor ── iceoryx2 ── corridor bridge robot ══ Zenoh ══ corridor bridge policy ── iceoryx2 ── policy
//!    {prefix}/observation  ──────▶ {key}/observation ══════════════▶ {prefix}/observation ──▶
//!    {prefix}/telemetry    ──────▶ {key}/telemetry   ══════════════▶ {prefix}/telemetry   ──▶
//!    {prefix}/chunk        ◀────── {key}/chunk       ◀══════════════ {prefix}/chunk       ◀──
//!    {prefix}/image        ──────▶ {key}/image       ══════════════▶ {prefix}/image       ──▶  (--images: a vision policy's camera frames)
//! ```
//!
//! * [`wire`]: the bytes on a Zenoh key, a fixed header (magic, version, type name, size,
//!   layout hash) and the raw `#[repr(C)]` message; a receiver refuses a header that is not
//!   its own type, size and layout.
//! * [`relay`]: the loop ([`relay::run`]) with its counters; the robot side is the arm's one
//!   chunk publisher while a remote policy is there, and only then (a lockstep executor waits
//!   for the remote policy as for a local one; one that leaves is a lost policy).
//! * [`zconfig`]: the Zenoh session from `--connect`/`--listen`/`--zenoh-config`.
//! * [`cli`]: `corridor bridge robot|policy|bench` (the `corridor-bridge` binary, which `corridor bridge` runs).
//! * [`bench`]: hand-off and round-trip latency over two bridges on loopback.
//!
//! **Safety.** The executor stays on the robot host and keeps every check it has: a chunk whose
//! observation is older than `max_obs_age_ms` is refused, and no valid chunk for
//! `stale_after_ms` stops the arm (Stopping → Holding). The bridge adds no buffering that could
//! replay old chunks: it forwards the newest and drops what a newer message superseded.
#![warn(missing_docs)]

pub mod bench;
pub mod cli;
pub mod relay;
pub mod wire;
pub mod zconfig;

pub use relay::{run, BridgeConfig, BridgeSummary, ChannelSummary, Direction, Role};
pub use wire::{decode, encode, Header, Reason, WireError, WireMessage, HEADER_LEN};
pub use zconfig::ZenohArgs;
/// The Zenoh crate this bridge is built on (for tools and tests that speak to a bridge).
pub use zenoh;

/// Errors of a bridge run, each one line for the user.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The local iceoryx2 services (including: another policy holds the chunk publisher).
    #[error("iceoryx2: {0}")]
    Ipc(#[from] corridor_ipc::IpcError),
    /// Robot side: a local policy already publishes chunks for the arm.
    #[error("another policy is already publishing chunks on {service}; one commanding process per arm: stop it first")]
    ChunkPublisherHeld {
        /// Full service name.
        service: String,
    },
    /// The Zenoh session or a declaration failed.
    #[error("zenoh: {what}: {msg}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's message.
        msg: String,
    },
    /// The Zenoh configuration (file, endpoints) is invalid.
    #[error("zenoh configuration: {what}: {msg}")]
    ZenohConfig {
        /// Which part.
        what: String,
        /// Zenoh's message.
        msg: String,
    },
    /// Neither an endpoint nor a configuration file: the bridge would reach nobody.
    #[error("no Zenoh endpoint: give --connect ENDPOINT (e.g. tcp/192.168.1.20:7447) or --listen ENDPOINT (e.g. tcp/0.0.0.0:7447), or --zenoh-config FILE")]
    NoEndpoint,
    /// A Zenoh key expression built from the key prefix is invalid.
    #[error("invalid Zenoh key `{key}` (from --key-prefix): {msg}")]
    KeyExpr {
        /// The key.
        key: String,
        /// Why.
        msg: String,
    },
    /// A file could not be written.
    #[error("{what} {path}: {msg}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The file.
        path: String,
        /// Cause.
        msg: String,
    },
    /// The benchmark could not run.
    #[error("bench: {0}")]
    Bench(#[from] BenchError),
}

/// Why `corridor bridge bench` could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// `--iters 0`.
    #[error("--iters must be at least 1")]
    NoIters,
    /// No loopback port to listen on.
    #[error("no free port: {0}")]
    NoFreePort(#[source] std::io::Error),
    /// A bridge process did not start.
    #[error("cannot start {} {role}: {source}", .exe.display())]
    Spawn {
        /// The `corridor-bridge` program.
        exe: std::path::PathBuf,
        /// `robot` or `policy`.
        role: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The two bridges found no path to each other.
    #[error("the two bridges did not connect within 20 s (run with --verbose to see their logs)")]
    BridgesApart,
    /// Observations crossed, chunks did not.
    #[error("chunks did not cross the bridges within 20 s")]
    ChunksStuck,
    /// `--raw-zenoh`: the two sessions found no path to each other.
    #[error("the two Zenoh sessions did not connect within 20 s")]
    SessionsApart,
    /// SIGINT/SIGTERM during a wait.
    #[error("interrupted")]
    Interrupted,
    /// `--json FILE` could not be written.
    #[error(transparent)]
    Write(#[from] corridor_process::ProcessError),
}

/// Zenoh's error text without the source locations it appends (`… at /path/file.rs:183.`):
/// a user reads the message, not Zenoh's file names.
pub fn zenoh_msg(e: &zenoh::Error) -> String {
    let mut s = e.to_string();
    // Each error of a chain ends its own text with " at FILE:LINE."; remove every one.
    let mut from = 0;
    while let Some(i) = s[from..].find(" at ").map(|i| i + from) {
        let rest = &s[i + 4..];
        let end = rest.find(".rs:").and_then(|j| {
            let digits = rest[j + 4..].bytes().take_while(u8::is_ascii_digit).count();
            (digits > 0 && rest[j + 4 + digits..].starts_with('.') && !rest[..j].contains(' ')).then_some(j + 4 + digits + 1)
        });
        match end {
            Some(n) => s.replace_range(i..i + 4 + n, ""),
            None => from = i + 4,
        }
    }
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn zenoh_messages_lose_their_source_locations() {
        let e: zenoh::Error = "Unicast not supported for x protocol at /root/.cargo/registry/src/z/zenoh-link-1.10.2/src/lib.rs:183. - Caused by nope at src/a.rs:7.".into();
        assert_eq!(super::zenoh_msg(&e), "Unicast not supported for x protocol - Caused by nope");
        let e: zenoh::Error = "look at this: nothing to strip".into();
        assert_eq!(super::zenoh_msg(&e), "look at this: nothing to strip");
    }
}
