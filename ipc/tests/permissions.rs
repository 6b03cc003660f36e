//! The files the services live in are readable and writable by the owning user only: every
//! shared-memory file this process maps under /dev/shm or whose name carries one of its ports,
//! the services' static configs in iceoryx2's service directory, the wake-up listener's socket,
//! this node's files, and the directories they are in (narrowed by corridor-ipc from iceoryx2's
//! 0750).

use std::collections::BTreeSet;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use corridor::msg::{ActionChunk, Observation, Telemetry};
use corridor_ipc::security::{self, GROUP_OTHER_BITS, SHM_DIR};
use corridor_ipc::{iceoryx2_config, Services};

fn unique_prefix(tag: &str) -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    format!("corridor-test-{tag}-{}-{nanos}", std::process::id())
}

fn mode(p: &Path) -> u32 {
    std::fs::metadata(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).mode() & 0o7777
}

fn entries(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir).map(|d| d.flatten().map(|e| e.path()).collect()).unwrap_or_default()
}

fn name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

#[test]
fn service_files_are_owner_only() {
    let cfg = iceoryx2_config();
    let prefix = security::file_prefix(&cfg);
    let services = Services::builder().prefix(unique_prefix("perm")).node_name("perm-test").open().expect("open");
    // Every port kind on every service, and a sample through each: all data segments and
    // connections exist.
    let (cp, cs) = (services.chunk_publisher().expect("pub"), services.chunk_subscriber().expect("sub"));
    let (op, os) = (services.observation_publisher().expect("pub"), services.observation_subscriber().expect("sub"));
    let (tp, ts) = (services.telemetry_publisher().expect("pub"), services.telemetry_subscriber().expect("sub"));
    // The observation publisher's wake-up notifier, and a listener (its socket and event state).
    let wake = services.wake_listener().expect("listener");
    cp.send_copy(&ActionChunk::zeroed()).expect("send");
    op.send_copy(&Observation::zeroed()).expect("send");
    tp.send_copy(&Telemetry::zeroed()).expect("send");
    assert!(cs.try_receive().expect("rx").is_some() && os.try_receive().expect("rx").is_some() && ts.try_receive().expect("rx").is_some());
    assert!(wake.wait(std::time::Duration::from_secs(5)).expect("wait"), "the observation woke the listener");

    // This node's own directory: its details, and one tag per service and per port.
    let node_id = services.node().id().value();
    let node_dir = security::node_dir(&cfg).join(node_id.to_string());
    let tags = entries(&node_dir);
    let tagged = |suffix: &str| -> Vec<String> {
        tags.iter().map(|p| name(p)).filter_map(|n| n.strip_prefix(&prefix).and_then(|n| n.strip_suffix(suffix)).map(str::to_owned)).collect()
    };
    let service_hashes = tagged(".service_tag");
    let port_ids = tagged(".port_tag");
    assert_eq!(service_hashes.len(), 4, "one tag per service (three publish-subscribe, the wake-up): {tags:?}");
    assert_eq!(port_ids.len(), 8, "one tag per port (three publishers, three subscribers, a notifier, a listener): {tags:?}");

    let mut files: BTreeSet<PathBuf> = tags.into_iter().collect();
    // The node's monitor files.
    files.extend(entries(&security::node_dir(&cfg)).into_iter().filter(|p| name(p).starts_with(&format!("{prefix}{node_id}."))));
    // The services' static configs.
    let service_files: Vec<PathBuf> = entries(&security::service_dir(&cfg)).into_iter().filter(|p| service_hashes.iter().any(|h| name(p).starts_with(&format!("{prefix}{h}")))).collect();
    assert_eq!(service_files.len(), 4, "{service_files:?}");
    files.extend(service_files);
    // Shared memory: what this process maps (dynamic service state, data segments,
    // connections), and every file named after one of its ports (data segments, connections).
    let maps = std::fs::read_to_string("/proc/self/maps").expect("maps");
    let mapped: BTreeSet<PathBuf> = maps.lines().filter_map(|l| l.split_whitespace().nth(5)).filter(|p| p.starts_with(SHM_DIR)).map(PathBuf::from).collect();
    let by_port: Vec<PathBuf> = entries(Path::new(SHM_DIR)).into_iter().filter(|p| port_ids.iter().any(|id| name(p).contains(&format!("_{id}")))).collect();
    let kinds = |suffix: &str| mapped.iter().chain(&by_port).filter(|p| name(p).ends_with(suffix)).collect::<BTreeSet<_>>().len();
    assert!(kinds(".dynamic") >= 3 && kinds(".data") >= 3 && kinds(".connection") >= 3, "shared memory of 3 services, 3 publishers, 3 connections: {mapped:?} {by_port:?}");
    assert!(by_port.iter().any(|p| name(p).ends_with(".event_mgmt")), "the listener's event state: {by_port:?}");
    files.extend(mapped);
    files.extend(by_port);
    // The listener's socket, in iceoryx2's root directory, named after its port.
    let sockets: Vec<PathBuf> = entries(&security::root_dir(&cfg)).into_iter().filter(|p| name(p).ends_with(".event") && port_ids.iter().any(|id| name(p).contains(id))).collect();
    assert_eq!(sockets.len(), 1, "one listener socket: {sockets:?}");
    files.extend(sockets);

    let counter = security::global_counter_suffix(&cfg);
    let mut exposed = Vec::new();
    for f in &files {
        if name(f).ends_with(&counter) {
            // iceoryx2's domain-wide node counter: world-writable by design (see the
            // corridor-ipc security docs); not a file of these services.
            eprintln!("note: {} is {:o} (iceoryx2's shared node counter)", f.display(), mode(f));
            continue;
        }
        let m = mode(f);
        if m & GROUP_OTHER_BITS != 0 {
            exposed.push((f.clone(), format!("{m:o}")));
        }
    }
    eprintln!("checked {} files, e.g. {:?}", files.len(), files.iter().take(4).collect::<Vec<_>>());
    assert!(exposed.is_empty(), "files readable or writable by group/others: {exposed:?}");

    // The directories: narrowed to owner-only by corridor-ipc (when this user owns them; a
    // root-owned root directory, seen by another user, is left alone and only checked for
    // group/other write permission).
    // SAFETY: geteuid(2) takes no arguments and cannot fail.
    let me = unsafe { libc::geteuid() };
    for d in [security::root_dir(&cfg), security::service_dir(&cfg), security::node_dir(&cfg), node_dir] {
        let md = std::fs::metadata(&d).expect("directory");
        let m = md.mode() & 0o7777;
        if md.uid() == me {
            assert_eq!(m & GROUP_OTHER_BITS, 0, "{} is {m:o}", d.display());
        } else {
            assert_eq!(m & 0o022, 0, "{} (uid {}) is {m:o}", d.display(), md.uid());
        }
    }
}
