//! Who may touch the services: file permissions, the directories iceoryx2 keeps its files in,
//! and removing the resources of dead nodes (so a restarted policy can take over the single
//! chunk-publisher slot of a predecessor that was SIGKILLed).
//!
//! ## What iceoryx2 0.10 offers for permissions
//! Nothing at run time: its [`Config`] has no permission setting. The modes are compile-time
//! constants of `iceoryx2-cal`, owner-only unless the cargo feature `dev_permissions` is
//! enabled (then group and others get read/write): shared memory `0600`
//! (`dynamic_storage/posix_shared_memory.rs`, `FINAL_PERMISSIONS`), static service and node
//! files `0400` (`static_storage/file.rs`), node monitors `0600` (`monitoring/file_lock.rs`).
//! Its directories are created `0750` (`static_storage/file.rs`: `DIR_PERMISSIONS`), and a
//! umask cannot narrow them: `iceoryx2-bb-posix` `Directory::create` re-applies the mode after
//! `mkdir` precisely to defeat the umask (`directory.rs`, `create_single_directory`). One file
//! is world-read/writable by design, the domain's node counter `/dev/shm/{prefix}…global_mgmt`
//! (`iceoryx2/src/node/global_management_segment.rs`, `.enable_global_access(true)`), shared
//! by every iceoryx2 user of the host; it holds a counter that feeds node ids (with the pid and
//! the time), no corridor data.
//!
//! So this module (called by [`ServicesBuilder::open`](crate::ServicesBuilder::open)):
//! * refuses to put files into an iceoryx2 directory that another user controls (owned by
//!   someone else, or writable by group/others and not ours): such a user could delete or
//!   replace our service files;
//! * narrows the directories it owns to `0700` (iceoryx2 leaves group `r-x`: names of services
//!   and nodes would be listable);
//! * checks that the files this process's node and services have on disk carry no group/other
//!   bits — a guard against a build in which some dependency enabled `dev_permissions`.

use std::ffi::OsStr;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::prelude::{CallbackProgression, SemanticString, SignalHandlingMode};

use crate::{IpcError, ServiceKind};

/// The iceoryx2 configuration every corridor process uses (built in code, so iceoryx2 never
/// looks for a config file): the defaults. One function, so the services, the dead-node
/// cleanup and the permission checks all look at the same directories.
pub fn iceoryx2_config() -> Config {
    Config::default()
}

fn to_path(bytes: &[u8]) -> PathBuf {
    PathBuf::from(OsStr::from_bytes(bytes))
}

/// The directory iceoryx2 keeps its service files in (`/tmp/iceoryx2/services` by default).
pub fn service_dir(cfg: &Config) -> PathBuf {
    to_path(cfg.global.service_dir().as_bytes())
}

/// The directory iceoryx2 keeps its node files in (`/tmp/iceoryx2/nodes` by default).
pub fn node_dir(cfg: &Config) -> PathBuf {
    to_path(cfg.global.node_dir().as_bytes())
}

/// The root of iceoryx2's files (`/tmp/iceoryx2` by default).
pub fn root_dir(cfg: &Config) -> PathBuf {
    to_path(cfg.global.root_path().as_bytes())
}

/// Where POSIX shared memory lives on Linux (iceoryx2's data segments, dynamic service state,
/// connections).
pub const SHM_DIR: &str = "/dev/shm";

/// The file-name prefix of everything iceoryx2 creates (`iox2_` by default).
pub fn file_prefix(cfg: &Config) -> String {
    String::from_utf8_lossy(cfg.global.prefix.as_bytes()).into_owned()
}

/// The one iceoryx2 file that is world-read/writable by design (see the module docs): the
/// domain's node counter in [`SHM_DIR`], whose name ends with this suffix.
pub fn global_counter_suffix(cfg: &Config) -> String {
    String::from_utf8_lossy(cfg.global.node.global_mgmt_suffix.as_bytes()).into_owned()
}

fn euid() -> u32 {
    // SAFETY: geteuid(2) takes no arguments, touches no memory and cannot fail.
    unsafe { libc::geteuid() }
}

/// Group and other permission bits.
pub const GROUP_OTHER_BITS: u32 = 0o077;

/// `dir` (if it exists) is controlled by this user only: not a symlink owned by someone else,
/// owned by us (then narrowed to `0700`) or by root without group/other write permission.
pub(crate) fn secure_dir(dir: &Path) -> Result<(), IpcError> {
    let insecure = |why: String| IpcError::InsecureDirectory { path: dir.to_path_buf(), why };
    let me = euid();
    let link = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(insecure(format!("cannot inspect it: {e}"))),
    };
    if link.file_type().is_symlink() && link.uid() != me && link.uid() != 0 {
        return Err(insecure(format!("it is a symbolic link owned by uid {}", link.uid())));
    }
    let m = std::fs::metadata(dir).map_err(|e| insecure(format!("cannot inspect it: {e}")))?;
    if !m.is_dir() {
        return Err(insecure("it is not a directory".to_owned()));
    }
    let mode = m.mode() & 0o7777;
    if m.uid() == me {
        if mode & GROUP_OTHER_BITS != 0 {
            std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(|e| insecure(format!("cannot narrow its mode {mode:o} to 700: {e}")))?;
        }
        Ok(())
    } else if m.uid() == 0 && mode & 0o022 == 0 {
        // Root's and not writable by anyone else: root can read everything anyway.
        Ok(())
    } else {
        Err(insecure(format!("it is owned by uid {} (mode {mode:o}), not by this user (uid {me}), who could delete or replace the service files in it", m.uid())))
    }
}

/// The iceoryx2 directories this process uses (root, services, nodes, and `own_node`'s).
pub(crate) fn directories(cfg: &Config, own_node: Option<u128>) -> Vec<PathBuf> {
    let mut v = vec![root_dir(cfg), service_dir(cfg), node_dir(cfg)];
    if let Some(id) = own_node {
        v.push(node_dir(cfg).join(id.to_string()));
    }
    v
}

/// A file whose mode gives group or others access.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Exposed {
    /// The file.
    pub path: PathBuf,
    /// Its permission bits.
    pub mode: u32,
}

/// Every entry of `dir` whose name starts with `prefix` and whose mode has group/other bits.
fn exposed_in(dir: &Path, prefix: &str, out: &mut Vec<Exposed>) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        if !e.file_name().as_bytes().starts_with(prefix.as_bytes()) {
            continue;
        }
        if let Ok(m) = e.metadata() {
            let mode = m.mode() & 0o7777;
            if mode & GROUP_OTHER_BITS != 0 {
                out.push(Exposed { path: e.path(), mode });
            }
        }
    }
}

/// Files of this node (its details, port and service tags, monitor) and the static configs of
/// `service_hashes` that give group or others access. Empty in a correct build.
pub(crate) fn exposed_files(cfg: &Config, node_id: u128, service_hashes: &[&str]) -> Vec<Exposed> {
    let prefix = file_prefix(cfg);
    let mut out = Vec::new();
    exposed_in(&node_dir(cfg).join(node_id.to_string()), &prefix, &mut out);
    exposed_in(&node_dir(cfg), &format!("{prefix}{node_id}."), &mut out);
    for h in service_hashes {
        exposed_in(&service_dir(cfg), &format!("{prefix}{h}"), &mut out);
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
        let d = std::env::temp_dir().join(format!("corridor-ipc-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&d).expect("scratch dir");
        d
    }

    fn mode(p: &Path) -> u32 {
        std::fs::metadata(p).map(|m| m.mode() & 0o7777).unwrap_or(0)
    }

    #[test]
    fn own_directories_are_narrowed_missing_ones_ignored() {
        let d = scratch("own");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).expect("chmod");
        assert!(secure_dir(&d).is_ok());
        assert_eq!(mode(&d), 0o700);
        assert!(secure_dir(&d.join("not-there")).is_ok(), "iceoryx2 creates it later");
        let f = d.join("file");
        std::fs::write(&f, b"").expect("file");
        assert!(matches!(secure_dir(&f), Err(IpcError::InsecureDirectory { .. })), "not a directory");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn directories_of_another_user_are_refused() {
        if euid() != 0 {
            // Only root can hand a directory to another user; root-owned ones are covered below.
            eprintln!("note: not root, the other-user case is not exercised");
            return;
        }
        let d = scratch("foreign");
        let nobody = 65534;
        std::os::unix::fs::chown(&d, Some(nobody), Some(nobody)).expect("chown");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        match secure_dir(&d) {
            Err(e @ IpcError::InsecureDirectory { .. }) => assert!(e.to_string().contains("owned by uid 65534"), "{e}"),
            other => panic!("a directory owned by another user must be refused: {other:?}"),
        }
        assert_eq!(mode(&d), 0o755, "left alone");
        // A symbolic link another user planted, even to a directory of ours.
        let own = scratch("target");
        let link = own.with_extension("link");
        std::os::unix::fs::symlink(&own, &link).expect("symlink");
        std::os::unix::fs::lchown(&link, Some(nobody), Some(nobody)).expect("lchown");
        assert!(matches!(secure_dir(&link), Err(IpcError::InsecureDirectory { .. })));
        for p in [&d, &own] {
            let _ = std::fs::remove_dir_all(p);
        }
        let _ = std::fs::remove_file(&link);
    }
}
