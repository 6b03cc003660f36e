//! Dead-node cleanup (so a restarted policy can take over the single chunk-publisher slot of a
//! predecessor that was SIGKILLed) and the one iceoryx2 configuration every corridor process
//! uses.

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode};

use crate::ServiceKind;

/// The iceoryx2 configuration every corridor process uses (built in code, so iceoryx2 never
/// looks for a config file): the defaults. One function, so the services and the dead-node
/// cleanup look at the same directories.
pub fn iceoryx2_config() -> Config {
    Config::default()
}

/// What [`cleanup_dead_nodes`] found and did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DeadNodeCleanup {
    /// Nodes seen dead (their process exited without removing its resources).
    pub dead: usize,
    /// Dead nodes whose resources were removed.
    pub cleaned: u64,
    /// Dead nodes that could not be removed (another process was removing them, or no
    /// permission).
    pub failed: u64,
}

/// Remove the resources of dead nodes — processes that died without cleaning up (SIGKILL, a
/// crash): their shared memory, files and the ports they held in services (a dead policy's
/// chunk publisher blocks the single publisher slot until this runs). iceoryx2 does it at the
/// creation of every node; this creates and drops one (with that automatic pass off, so the
/// counts are this call's). Waits at most `timeout` per dead node that another process is
/// removing at the same time.
pub fn cleanup_dead_nodes(timeout: core::time::Duration) -> DeadNodeCleanup {
    crate::quiet_iceoryx2_logs();
    let mut cfg = iceoryx2_config();
    cfg.global.node.cleanup_dead_nodes_on_creation = false;
    let mut r = DeadNodeCleanup::default();
    let _ = Node::<ServiceKind>::list(&cfg, |n| {
        if let NodeState::Dead(_) = n {
            r.dead += 1;
        }
        CallbackProgression::Continue
    });
    if let Ok(node) = NodeBuilder::new().config(&cfg).signal_handling_mode(SignalHandlingMode::Disabled).create::<ServiceKind>() {
        let s = node.blocking_cleanup_dead_nodes(timeout);
        r.cleaned = s.cleanups;
        r.failed = s.failed_cleanups;
    }
    r
}
