//! The bridge against the real processes, the only path between executor and policy being
//! Zenoh: `corridor-executor` and `corridor bridge robot` on one iceoryx2 prefix, `corridor
//! bridge policy` and `corridor-policy --mode expert` on another. Episodes run on the MuJoCo arm
//! in lockstep simulated time; the cut link and the wrong header on the kinematic mock in real
//! time (where staleness is measured in wall time, as on an arm).
//! Zenoh runs in peer mode on 127.0.0.1 with a fresh port per test and no multicast scouting,
//! so tests running at the same time never see each other.
//!
//! The camera's frames (`--images`): relayed bit for bit, a foreign header refused, and the
//! shipped vision bundle (`model/bundles/vision`) driving the arm with the camera node on the
//! robot host and the policy on the other bus.
//!
//! Binaries: `target/debug` (or `$CORRIDOR_BIN_DIR`, or `target/release`): build them with
//! `cargo build -p corridor-cli -p corridor-executor-app -p corridor-model -p corridor-bridge -p
//! corridor-camera --bins`. A missing binary fails the test.
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use corridor::{ActionChunk, AnchorSelector, Observation};
use corridor_bridge::zenoh::{self, Wait};
use corridor_bridge::{BridgeSummary, Direction, Header, ZenohArgs};
use corridor_tests::{fault, nonzero_faults, spawn_executor, spawn_policy, state, test_dir, unique_prefix, wait_for, workspace_bin, Proc, Watch};

const BOUND: Duration = Duration::from_secs(30);
/// As tests/faults.rs: a stale policy noticed after 300 ms, no latching (each stall is its own
/// stop-hold-resume).
const FAST_CONFIG: &str = "stale_after_ms = 300.0\n[fallback]\nlatch_after = 100000\n";

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    l.local_addr().expect("address").port()
}

/// `corridor bridge ROLE` on `prefix` ↔ Zenoh `key`, listening on or connecting to `port`.
/// Logs to `dir/TAG.err`, summary to `dir/TAG.json`.
fn spawn_bridge(role: &str, prefix: &str, key: &str, endpoint: (&str, u16), dir: &Path, tag: &str) -> (Proc, PathBuf) {
    spawn_bridge_with(role, prefix, key, endpoint, dir, tag, &[])
}

/// [`spawn_bridge`] with more arguments (`--images`).
fn spawn_bridge_with(role: &str, prefix: &str, key: &str, endpoint: (&str, u16), dir: &Path, tag: &str, extra: &[&str]) -> (Proc, PathBuf) {
    let summary = dir.join(format!("{tag}.json"));
    let _ = std::fs::remove_file(&summary);
    let err = std::fs::File::create(dir.join(format!("{tag}.err"))).expect("log file");
    let mut cmd = Command::new(workspace_bin("corridor"));
    cmd.args(["bridge", role, "--prefix", prefix, "--key-prefix", key, "--report-s", "1"])
        .arg(endpoint.0)
        .arg(format!("tcp/127.0.0.1:{}", endpoint.1))
        .arg("--summary-json")
        .arg(&summary)
        .args(extra)
        .env("RUST_LOG", "warn,corridor_bridge=info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(err));
    (Proc::spawn(tag, &mut cmd), summary)
}

/// SIGTERM a bridge, expect a clean exit, read its summary.
fn stop_bridge(p: &mut Proc, summary: &Path) -> BridgeSummary {
    let st = p.terminate(BOUND).unwrap_or_else(|e| panic!("{}: {e}", p.name));
    assert!(st.success(), "{} exit {st:?}", p.name);
    let text = std::fs::read_to_string(summary).unwrap_or_else(|e| panic!("{}: {e}", summary.display()));
    read_summary(&text)
}

fn read_summary(text: &str) -> BridgeSummary {
    // The summary is Serialize only (it is an output); read the numbers back by hand.
    let v: serde_json::Value = serde_json::from_str(text).expect("summary JSON");
    let channels = v["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| {
            let name: &'static str = match c["channel"].as_str() {
                Some("chunk") => "chunk",
                Some("observation") => "observation",
                Some("image") => "image",
                _ => "telemetry",
            };
            corridor_bridge::ChannelSummary {
                channel: name,
                direction: if c["direction"] == "local_to_zenoh" { Direction::Out } else { Direction::In },
                forwarded: c["forwarded"].as_u64().unwrap_or(0),
                dropped: c["dropped"].as_u64().unwrap_or(0),
                refused: c["refused"]
                    .as_object()
                    .map(|m| m.iter().map(|(k, n)| (corridor_bridge::Reason::ALL.iter().find(|r| r.name() == k).map(|r| r.name()).unwrap_or("?"), n.as_u64().unwrap_or(0))).collect())
                    .unwrap_or_default(),
                failed: c["failed"].as_u64().unwrap_or(0),
            }
        })
        .collect();
    BridgeSummary {
        role: if v["role"] == "robot" { corridor_bridge::Role::Robot } else { corridor_bridge::Role::Policy },
        prefix: v["prefix"].as_str().unwrap_or_default().into(),
        key_prefix: v["key_prefix"].as_str().unwrap_or_default().into(),
        uptime_s: v["uptime_s"].as_f64().unwrap_or(0.0),
        peers: v["peers"].as_u64().unwrap_or(0) as usize,
        channels,
    }
}

fn write_config(dir: &Path) -> PathBuf {
    let p = dir.join("executor.toml");
    std::fs::write(&p, FAST_CONFIG).expect("write config");
    p
}

/// Robot host: executor + robot bridge on `robot`; policy host: policy bridge + expert on
/// `policy`. The policy bridge listens (the GPU host), the robot bridge connects out.
struct Rig {
    dir: PathBuf,
    key: String,
    port: u16,
    robot: String,
    policy_bridge: (Proc, PathBuf),
    robot_bridge: (Proc, PathBuf),
    policy: Proc,
}

impl Rig {
    /// `lockstep`: the policy answers the executor's requests only (for `--clock sim`).
    fn start(tag: &str, lockstep: bool) -> Self {
        let robot = unique_prefix(&format!("{tag}_r"));
        let policy = unique_prefix(&format!("{tag}_p"));
        let dir = test_dir(&robot);
        let key = format!("cvt/{robot}");
        let port = free_port();
        let policy_bridge = spawn_bridge("policy", &policy, &key, ("--listen", port), &dir, "bridge-policy");
        let robot_bridge = spawn_bridge("robot", &robot, &key, ("--connect", port), &dir, "bridge-robot");
        let policy_proc = if lockstep {
            let log = |n: &str| Stdio::from(std::fs::File::create(dir.join(n)).expect("log file"));
            Proc::spawn(
                "policy",
                Command::new(workspace_bin("corridor-policy")).args(["--mode", "expert", "--lockstep", "--prefix", &policy]).stdin(Stdio::null()).stdout(log("policy.out")).stderr(log("policy.err")),
            )
        } else {
            spawn_policy(&policy, &dir, "policy")
        };
        Self { dir, key, port, robot, policy_bridge, robot_bridge, policy: policy_proc }
    }
}

#[test]
fn episodes_complete_with_the_policy_on_another_iceoryx2_bus_over_zenoh() {
    let t0 = Instant::now();
    let mut rig = Rig::start("zb_e2e", true);
    let summary = rig.dir.join("executor_summary.json");
    let mut ex = Proc::spawn(
        "executor",
        Command::new(workspace_bin("corridor-executor"))
            // The MuJoCo arm in lockstep simulated time: each chunk request waits for its
            // answer over the bridge, so the outcome does not depend on the machine's load.
            .args(["--task", "pick_place", "--episodes", "3", "--clock", "sim", "--reset-latch-each-episode", "--prefix", &rig.robot])
            .arg("--summary-json")
            .arg(&summary)
            .stdin(Stdio::null())
            .stdout(Stdio::from(std::fs::File::create(rig.dir.join("executor.out")).expect("log")))
            .stderr(Stdio::from(std::fs::File::create(rig.dir.join("executor.err")).expect("log"))),
    );
    let st = ex.wait_timeout(Duration::from_secs(90)).unwrap_or_else(|e| panic!("executor: {e}; logs in {}", rig.dir.display()));
    assert!(st.success(), "executor exit {st:?}; logs in {}", rig.dir.display());
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).expect("executor summary")).expect("JSON");
    let episodes = s["episodes"].as_array().expect("episodes");
    let ok = episodes.iter().filter(|e| e["success"] == true).count();
    let accepted = s["chunks_accepted"].as_u64().unwrap_or(0);
    eprintln!("executor: {ok}/{} successes, {accepted} chunks accepted, faults {}", episodes.len(), s["faults"]);
    assert_eq!((ok, episodes.len()), (3, 3), "every pick-and-place episode succeeds over the bridge; summary {s}");

    let st = rig.policy.terminate(BOUND).expect("policy stops");
    assert!(st.success(), "policy exit {st:?}");
    let robot = stop_bridge(&mut rig.robot_bridge.0, &rig.robot_bridge.1);
    let policy = stop_bridge(&mut rig.policy_bridge.0, &rig.policy_bridge.1);
    eprintln!("{}\n{}", robot.line(), policy.line());
    let chunks_in = robot.channel("chunk", Direction::In).expect("chunk channel");
    assert!(chunks_in.forwarded >= accepted && accepted > 0, "the executor's chunks came through the robot bridge: {chunks_in:?}, accepted {accepted}");
    assert_eq!(chunks_in.refused_total(), 0);
    let obs_in = policy.channel("observation", Direction::In).expect("observation channel");
    assert!(obs_in.forwarded > 0 && obs_in.refused_total() == 0, "{obs_in:?}");
    assert!(policy.channel("telemetry", Direction::In).expect("telemetry").forwarded > 0);
    assert!(robot.channel("image", Direction::Out).is_none() && policy.channel("image", Direction::In).is_none(), "frames are relayed only with --images");
    eprintln!("end to end over Zenoh in {:.1} s", t0.elapsed().as_secs_f64());
}

/// Wait (up to [`BOUND`]) until the log `path` holds one of `needles`.
fn wait_for_log(path: &Path, needles: &[&str]) {
    wait_for(BOUND, "a log line", || {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        needles.iter().any(|n| text.contains(n)).then_some(())
    })
    .unwrap_or_else(|e| panic!("{e}: none of {needles:?} in {}", path.display()));
}

/// A lockstep run whose policy (`corridor-policy --mode expert --lockstep`) starts last:
/// `executor_args` on the robot bus, then (`bridged`) both bridges, the policy on a bus of its
/// own, or the policy on the executor's bus; the policy 400 ms after the executor is up.
struct LateRun {
    dir: PathBuf,
    ex: Proc,
    policy: Proc,
    bridges: Vec<(Proc, PathBuf)>,
}

fn late_policy(tag: &str, bridged: bool, executor_args: &[&str]) -> LateRun {
    let robot = unique_prefix(&format!("{tag}_r"));
    let dir = test_dir(&robot);
    let log = |n: &str| Stdio::from(std::fs::File::create(dir.join(n)).expect("log file"));
    let mut bridges = Vec::new();
    let policy = if bridged {
        let policy = unique_prefix(&format!("{tag}_p"));
        let (key, port) = (format!("cvt/{robot}"), free_port());
        bridges.push(spawn_bridge("policy", &policy, &key, ("--listen", port), &dir, "bridge-policy"));
        bridges.push(spawn_bridge("robot", &robot, &key, ("--connect", port), &dir, "bridge-robot"));
        wait_for_log(&dir.join("bridge-robot.err"), &["Zenoh peer connected"]);
        policy
    } else {
        robot.clone()
    };
    let ex = Proc::spawn(
        "executor",
        Command::new(workspace_bin("corridor-executor"))
            .args(["--clock", "sim", "--reset-latch-each-episode", "--prefix", &robot])
            .args(executor_args)
            .arg("--summary-json")
            .arg(dir.join("executor.json"))
            .stdin(Stdio::null())
            .stdout(log("executor.out"))
            .stderr(log("executor.err")),
    );
    // Up: waiting for its policy, or (a bridge passing for one) running already.
    wait_for_log(&dir.join("executor.err"), &["waiting for a policy to connect", "executor up"]);
    std::thread::sleep(Duration::from_millis(400));
    let policy = Proc::spawn(
        "policy",
        Command::new(workspace_bin("corridor-policy"))
            .args(["--mode", "expert", "--lockstep", "--prefix", &policy])
            // Each chunk sent, with the observation and the reason (episode start, request).
            .env("RUST_LOG", "info,corridor_model=debug")
            .stdin(Stdio::null())
            .stdout(log("policy.out"))
            .stderr(log("policy.err")),
    );
    LateRun { dir, ex, policy, bridges }
}

impl LateRun {
    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(name)).unwrap_or_default()
    }

    /// Stop the policy and the bridges (each a clean exit); the bridges' summaries.
    fn stop(&mut self) -> Vec<BridgeSummary> {
        // What the bridges still carry arrives first.
        std::thread::sleep(Duration::from_millis(300));
        let st = self.policy.terminate(BOUND).expect("policy stops");
        assert!(st.success(), "policy exit {st:?}; logs in {}", self.dir.display());
        self.bridges.iter_mut().map(|(p, summary)| stop_bridge(p, summary)).collect()
    }
}

/// (success, chunks, duration) per episode of an executor summary.
fn per_episode(s: &serde_json::Value) -> Vec<(bool, u64, f64)> {
    s["episodes"].as_array().expect("episodes").iter().map(|e| (e["success"] == true, e["chunks"].as_u64().unwrap_or(0), e["duration_s"].as_f64().unwrap_or(0.0))).collect()
}

#[test]
fn a_lockstep_executor_waits_for_a_policy_that_starts_behind_both_bridges() {
    let episodes = 2;
    let mut runs = Vec::new();
    for bridged in [false, true] {
        let mut r = late_policy(if bridged { "zb_late_z" } else { "zb_late_l" }, bridged, &["--task", "pick_place", "--episodes", "2"]);
        let st = r.ex.wait_timeout(Duration::from_secs(120)).unwrap_or_else(|e| panic!("executor: {e}; logs in {}", r.dir.display()));
        assert!(st.success(), "executor exit {st:?}; logs in {}", r.dir.display());
        let bridges = r.stop();
        if let [policy_side, robot_side] = &bridges[..] {
            // Every observation the robot bridge put on Zenoh reached the policy bridge (its
            // inbox may drop the oldest for a newer one, counted): none lost on the way.
            let out = robot_side.channel("observation", Direction::Out).expect("observations out");
            let inn = policy_side.channel("observation", Direction::In).expect("observations in");
            assert_eq!(inn.forwarded + inn.dropped, out.forwarded, "observations lost between the bridges: {out:?} {inn:?}; logs in {}", r.dir.display());
        }
        let s: serde_json::Value = serde_json::from_str(&r.log("executor.json")).expect("executor summary");
        let (ex_log, pol_log) = (r.log("executor.err"), r.log("policy.err"));
        let sent: Vec<&str> = pol_log.lines().filter(|l| l.contains("chunk sent")).collect();
        let where_ = if bridged { "behind the bridges" } else { "on the executor's bus" };
        eprintln!("policy {where_}: {:?}, {} chunks sent, first {:?}", per_episode(&s), sent.len(), sent.first());
        // The executor waited for the policy, and its first observation (the episode start)
        // was the policy's first answer: nothing lost, the policy reset at once.
        assert!(ex_log.contains("waiting for a policy to connect"), "{where_}: the executor did not wait for the policy; logs in {}", r.dir.display());
        let first = sent.first().unwrap_or_else(|| panic!("{where_}: no chunk sent; logs in {}", r.dir.display()));
        assert!(first.contains("obs_seq=0") && first.contains("EpisodeStart"), "{where_}: the first chunk answers {first}; logs in {}", r.dir.display());
        // One reset per episode (each episode start reached the policy), no request unanswered.
        assert_eq!(sent.iter().filter(|l| l.contains("EpisodeStart")).count(), episodes, "{where_}: episode starts seen by the policy; logs in {}", r.dir.display());
        assert!(!ex_log.contains("asking again"), "{where_}: a chunk request went unanswered; logs in {}", r.dir.display());
        assert!(per_episode(&s).iter().all(|e| e.0) && per_episode(&s).len() == episodes, "{where_}: {:?}", per_episode(&s));
        runs.push(s);
    }
    // Lockstep with the same answers: the same episodes, chunk for chunk, to the millisecond.
    assert_eq!(per_episode(&runs[1]), per_episode(&runs[0]), "behind the bridges vs on the executor's bus");
    assert_eq!(runs[1]["chunks_accepted"], runs[0]["chunks_accepted"]);
}

#[test]
fn a_remote_policy_that_dies_is_a_lost_policy_to_the_executor() {
    // Many episodes: the run is still going when the policy is killed mid-way.
    let mut r = late_policy("zb_lost", true, &["--task", "reach", "--episodes", "200"]);
    wait_for(BOUND, "chunks over the bridges", || r.log("executor.err").contains("to=\"nominal\"").then_some(())).unwrap_or_else(|e| panic!("{e}; logs in {}", r.dir.display()));
    r.policy.signal(libc::SIGKILL);
    let killed = Instant::now();
    let st = r.ex.wait_timeout(BOUND).unwrap_or_else(|e| panic!("executor did not end after its policy died: {e}; logs in {}", r.dir.display()));
    let took = killed.elapsed();
    let ex_log = r.log("executor.err");
    // Seen as a local policy's death is (its chunk publisher gone, within the liveness period
    // plus the policy bridge's watch), not as 5 unanswered requests of --chunk-wait-ms each.
    assert_eq!(st.code(), Some(3), "executor exit {st:?} (3: policy lost); logs in {}", r.dir.display());
    assert!(ex_log.contains("policy gone"), "the executor did not see the policy leave; logs in {}", r.dir.display());
    assert!(!ex_log.contains("unanswered: lost"), "lost by unanswered requests, not by its departure; logs in {}", r.dir.display());
    assert!(took < Duration::from_secs(5), "policy loss noticed {took:?} after the kill; logs in {}", r.dir.display());
    let robot_log = r.log("bridge-robot.err");
    assert!(robot_log.contains("remote policy gone"), "{robot_log}");
    for (p, summary) in &mut r.bridges {
        stop_bridge(p, summary);
    }
    let _ = r.policy.wait_timeout(BOUND);
    eprintln!("policy killed: executor ended {took:?} later (policy lost)");
}

#[test]
fn a_cut_link_stops_the_arm_and_a_restarted_bridge_resumes_it() {
    let t0 = Instant::now();
    let mut rig = Rig::start("zb_cut", false);
    let cfg = write_config(&rig.dir);
    let mut watch = Watch::new(&rig.robot, "bridge-cut-watch");
    let mut ex = spawn_executor(&rig.robot, &cfg, &rig.dir, "executor", None);
    let logs = rig.dir.display().to_string();

    // Waits for a stall to stop the arm, retrying when an episode boundary came in between
    // (the arm was already idle: not mid-motion).
    let mut stalls = 0;
    for attempt in 0..6 {
        let base = watch.last.map(|t| t.chunks_accepted).unwrap_or(0);
        let t = watch
            .until(BOUND, "nominal with chunks over the bridge", |t| t.state == state::NOMINAL && t.chunks_accepted >= base + 3)
            .unwrap_or_else(|e| panic!("attempt {attempt}: {e}; logs in {logs}"));
        let (stale0, gone0, stop0, idle0) = (t.faults[fault::STALE], t.faults[fault::POLICY_GONE], t.transitions_into[state::STOPPING as usize], t.transitions_into[state::IDLE as usize]);
        // First cut: the policy host's bridge freezes (SIGSTOP: its TCP connection stays
        // open, nothing crosses). Second cut: the robot's bridge dies (SIGKILL) and restarts.
        let freeze = stalls == 0;
        if freeze {
            rig.policy_bridge.0.signal(libc::SIGSTOP);
        } else {
            rig.robot_bridge.0.signal(libc::SIGKILL);
            rig.robot_bridge.0.wait_timeout(BOUND).expect("killed bridge reaped");
        }
        // A frozen link goes stale; a killed robot bridge is the executor's chunk publisher, so
        // its death is noticed at once (policy_gone).
        let r = watch.until(BOUND, "stale_chunk / policy_gone → stopping → holding", |t| {
            t.transitions_into[state::IDLE as usize] > idle0 || ((t.faults[fault::STALE] > stale0 || t.faults[fault::POLICY_GONE] > gone0) && t.state == state::HOLDING)
        });
        let t = r.unwrap_or_else(|e| panic!("the executor did not stop the arm after the link was cut: {e}; logs in {logs}"));
        let restore = |rig: &mut Rig| {
            if freeze {
                rig.policy_bridge.0.signal(libc::SIGCONT);
            } else {
                rig.robot_bridge = spawn_bridge("robot", &rig.robot, &rig.key, ("--connect", rig.port), &rig.dir, &format!("bridge-robot-{attempt}"));
            }
        };
        if t.transitions_into[state::IDLE as usize] > idle0 {
            eprintln!("attempt {attempt}: the episode ended around the cut; again");
            restore(&mut rig);
            continue;
        }
        let stop_faults = if freeze { (gone0, stale0 + 1) } else { (gone0 + 1, stale0) };
        assert_eq!((t.faults[fault::POLICY_GONE], t.faults[fault::STALE]), stop_faults, "one stopping fault per cut: stale_chunk (frozen) or policy_gone (killed)");
        assert_eq!(t.transitions_into[state::STOPPING as usize], stop0 + 1, "went through stopping");
        // The arm is at rest while held (the link still cut).
        let n = watch.observations.len();
        wait_for(BOUND, "observations while holding", || {
            watch.pump();
            (watch.observations.len() >= n + 2).then_some(())
        })
        .expect("observations");
        let last = watch.observations[watch.observations.len() - 1];
        assert!(last.qd[..7].iter().all(|v| v.abs() < 1e-2), "arm not at rest while holding: qd {:?}", &last.qd[..7]);
        assert_eq!(watch.last.map(|t| t.state), Some(state::HOLDING), "still holding while the link is cut");
        restore(&mut rig);
        // Resumes: fresh chunks are accepted again, Nominal.
        let base = t.chunks_accepted;
        let t = watch
            .until(BOUND, "nominal again after the link is back", |t| t.state == state::NOMINAL && t.chunks_accepted >= base + 3)
            .unwrap_or_else(|e| panic!("the executor did not resume after the link came back ({}): {e}; logs in {logs}", if freeze { "SIGCONT" } else { "restarted bridge" }));
        eprintln!("cut {} ({}) → stopped, held, resumed; faults {:?}", stalls + 1, if freeze { "policy bridge frozen" } else { "robot bridge killed and restarted" }, nonzero_faults(&t));
        assert_ne!(t.state, state::LATCHED);
        stalls += 1;
        if stalls == 2 {
            break;
        }
    }
    assert_eq!(stalls, 2, "both cuts landed mid-motion");
    let st = ex.terminate(BOUND).expect("executor stops on SIGTERM");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
    let _ = rig.policy.terminate(BOUND);
    let robot = stop_bridge(&mut rig.robot_bridge.0, &rig.robot_bridge.1);
    let policy = stop_bridge(&mut rig.policy_bridge.0, &rig.policy_bridge.1);
    eprintln!("{}\n{}\ntwo cuts in {:.1} s", robot.line(), policy.line(), t0.elapsed().as_secs_f64());
}

/// A Zenoh peer in this process, connected to the robot bridge listening on `port`.
fn test_peer(port: u16) -> zenoh::Session {
    let cfg = ZenohArgs::loopback(None, Some(port)).to_config().expect("config");
    zenoh::open(cfg).wait().expect("zenoh session")
}

/// A robot prefix of its own, its test directory, its Zenoh key prefix and a free port.
fn robot_side(tag: &str) -> (String, PathBuf, String, u16) {
    let robot = unique_prefix(tag);
    let dir = test_dir(&robot);
    let key = format!("cvt/{robot}");
    (robot, dir, key, free_port())
}

#[test]
fn the_robot_bridge_holds_the_chunk_publisher_only_while_a_remote_policy_subscribes() {
    let (robot, dir, key, port) = robot_side("zb_attach");
    let sv = corridor_ipc::Services::builder().prefix(robot.clone()).node_name("zb-attach-look").open().expect("services");
    let (mut bridge, _summary) = spawn_bridge("robot", &robot, &key, ("--listen", port), &dir, "bridge-robot");
    wait_for_log(&dir.join("bridge-robot.err"), &["relaying iceoryx2"]);
    let held = || (sv.chunk_publisher_state(), sv.participants(corridor_ipc::Channel::Observation).subscribers);
    // No remote policy: the bridge holds neither port, so an executor would wait.
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(held(), (corridor_ipc::PublisherState::Absent, 0), "the bridge holds a policy's ports with no remote policy");
    // A peer subscribing to the observations is a remote policy: both ports, as a local policy's.
    let peer = test_peer(port);
    let sub = peer.declare_subscriber(format!("{key}/observation")).wait().expect("subscriber");
    wait_for(BOUND, "the bridge attached", || (held() == (corridor_ipc::PublisherState::Alive, 1)).then_some(())).expect("attached for the remote policy");
    // It leaves: both ports close (to the executor, a policy that closed its chunk publisher).
    drop(sub);
    wait_for(BOUND, "the bridge detached", || (held() == (corridor_ipc::PublisherState::Absent, 0)).then_some(())).expect("detached when the remote policy left");
    // A local policy takes the arm meanwhile; a remote one arriving then is the bridge's
    // one-line error (exit 2), naming the holder: one commanding process per arm.
    let local = sv.chunk_publisher().expect("a local policy takes the chunk publisher");
    let _sub = peer.declare_subscriber(format!("{key}/observation")).wait().expect("subscriber");
    let st = bridge.wait_timeout(BOUND).expect("the bridge exits");
    assert_eq!(st.code(), Some(2), "bridge exit {st:?}");
    let log = std::fs::read_to_string(dir.join("bridge-robot.err")).unwrap_or_default();
    let last = log.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or_default();
    assert!(last.contains("another policy is already publishing chunks on") && last.contains(&format!("pid {}", std::process::id())), "{log}");
    drop(local);
    let _ = peer.close().wait();
}

#[test]
fn a_wrong_layout_hash_is_refused_and_nothing_reaches_the_executor() {
    let (robot, dir, key, port) = robot_side("zb_hash");
    let cfg = write_config(&dir);
    let mut watch = Watch::new(&robot, "bridge-hash-watch");
    let mut ex = spawn_executor(&robot, &cfg, &dir, "executor", None);
    let (mut bridge, summary) = spawn_bridge("robot", &robot, &key, ("--listen", port), &dir, "bridge-robot");
    watch.until(BOUND, "executor telemetry", |_| true).expect("executor up");

    let peer = test_peer(port);
    let obs_sub = peer.declare_subscriber(format!("{key}/observation")).wait().expect("subscriber");
    let chunks = peer.declare_publisher(format!("{key}/chunk")).wait().expect("publisher");
    // The newest observation that crossed the bridge.
    let latest_obs = || -> Option<Observation> {
        let mut o = None;
        while let Ok(Some(s)) = obs_sub.try_recv() {
            if let Ok(p) = corridor_bridge::decode::<Observation>(&s.payload().to_bytes()) {
                let mut m = Observation::zeroed();
                m.as_bytes_mut().copy_from_slice(p);
                o = Some(m);
            }
        }
        o
    };
    let mut sel = AnchorSelector::new();
    let mut seq = 0u64;
    // A chunk that the executor would accept: it answers a real, fresh observation.
    let mut valid_chunk = |o: &Observation| -> ActionChunk {
        seq += 1;
        let mut c = corridor_executor::scripted::velocity_chunk(o, seq, 50_000_000, 20, |_| [0.0, 0.0, 0.01], &mut sel).expect("chunk");
        c.session = 0x5eed;
        c
    };
    let send = |c: &ActionChunk, hash: u64| {
        let mut h = Header::of::<ActionChunk>();
        h.layout_hash = hash;
        let mut b = h.to_bytes().to_vec();
        b.extend_from_slice(c.as_bytes());
        chunks.put(b).wait().expect("put");
    };
    let wrong = ActionChunk::LAYOUT_HASH ^ 0x10;
    let first = wait_for(BOUND, "an observation over Zenoh", latest_obs).expect("observations cross the bridge");
    assert!(first.seq > 0);
    let accepted = |w: &mut Watch| {
        w.pump();
        w.last.map(|t| t.chunks_accepted).unwrap_or(0)
    };
    assert_eq!(accepted(&mut watch), 0);

    // 1. Wrong layout hash, every 50 ms for 1.5 s, each answering the newest observation.
    let mut bad = 0;
    let until = Instant::now() + Duration::from_millis(1500);
    while Instant::now() < until {
        if let Some(o) = latest_obs() {
            send(&valid_chunk(&o), wrong);
            bad += 1;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(bad >= 10, "sent {bad} chunks");
    watch.until(BOUND, "telemetry after the bad chunks", |_| true).expect("telemetry");
    let t = watch.last.expect("telemetry");
    assert_eq!(t.chunks_accepted, 0, "a chunk with a wrong layout hash reached the executor");
    assert!(nonzero_faults(&t).is_empty(), "nothing reached the executor, not even to be rejected: {:?}", nonzero_faults(&t));
    assert_eq!(t.state, state::IDLE);

    // 2. The same chunks with the right hash: accepted (the path works, so 1. was the hash).
    let t = watch
        .until(BOUND, "a correct chunk accepted", |t| {
            if let Some(o) = latest_obs() {
                send(&valid_chunk(&o), ActionChunk::LAYOUT_HASH);
            }
            std::thread::sleep(Duration::from_millis(20));
            t.chunks_accepted >= 1
        })
        .expect("the correct header is forwarded and accepted");
    let good_accepted = t.chunks_accepted;

    // 3. Wrong hash again, now that the path is proven: still nothing more accepted.
    std::thread::sleep(Duration::from_millis(200));
    let before = accepted(&mut watch);
    let mut bad_after = 0;
    for _ in 0..20 {
        if let Some(o) = latest_obs() {
            send(&valid_chunk(&o), wrong);
            bad_after += 1;
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(accepted(&mut watch), before, "a chunk with a wrong layout hash was accepted after the path was proven");
    drop(chunks);
    drop(obs_sub);
    let _ = peer.close().wait();

    let st = ex.terminate(BOUND).expect("executor stops");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
    let s = stop_bridge(&mut bridge, &summary);
    eprintln!("{}; {bad} + {bad_after} bad chunks sent, {good_accepted} good accepted", s.line());
    let c = s.channel("chunk", Direction::In).expect("chunk channel");
    // Each bad chunk was refused, or (sent 30 ms apart, so hardly ever) superseded in the
    // one-deep inbox by the next chunk before the loop took it.
    let refused = c.refused.get("layout_hash").copied().unwrap_or(0);
    let sent = (bad + bad_after) as u64;
    assert!(refused <= sent && refused + c.dropped >= sent, "every wrong header refused and counted: {c:?}, {sent} sent");
    assert_eq!(c.refused_total(), c.refused.get("layout_hash").copied().unwrap_or(0));
    assert!(c.forwarded >= 1);
    let log = std::fs::read_to_string(dir.join("bridge-robot.err")).unwrap_or_default();
    assert_eq!(log.matches("layout hash").count(), 1, "the refusal is logged once, then counted:\n{log}");
}

/// Two bridges with `--images`: the robot side on one prefix, the policy side (listening) on
/// another.
struct ImageBridges {
    robot: String,
    policy: String,
    dir: PathBuf,
    key: String,
    port: u16,
    pb: (Proc, PathBuf),
    rb: (Proc, PathBuf),
}

fn image_bridges(tag: &str) -> ImageBridges {
    let robot = unique_prefix(&format!("{tag}_r"));
    let policy = unique_prefix(&format!("{tag}_p"));
    let dir = test_dir(&robot);
    let key = format!("cvt/{robot}");
    let port = free_port();
    let pb = spawn_bridge_with("policy", &policy, &key, ("--listen", port), &dir, "bridge-policy", &["--images"]);
    let rb = spawn_bridge_with("robot", &robot, &key, ("--connect", port), &dir, "bridge-robot", &["--images"]);
    ImageBridges { robot, policy, dir, key, port, pb, rb }
}

#[test]
fn camera_frames_cross_bit_for_bit_with_images_and_a_foreign_frame_is_refused() {
    use corridor::msg::ImageFrame;
    let ImageBridges { robot, policy, dir, key, port, mut pb, mut rb } = image_bridges("zb_img");
    // The camera's side: the image publisher on the robot host; a vision policy's subscriber on
    // the policy host.
    let r = corridor_ipc::Services::builder().prefix(robot.clone()).node_name("zb-img-camera").open().expect("robot services");
    let camera = r.camera_services().expect("camera services").image_publisher().expect("image publisher");
    let p = corridor_ipc::Services::builder().prefix(policy.clone()).node_name("zb-img-policy").open().expect("policy services");
    let frames = p.camera_services().expect("camera services").image_subscriber().expect("image subscriber");
    let frame = |seq: u64| {
        let mut f = ImageFrame::zeroed();
        (f.seq, f.obs_seq, f.episode, f.views, f.width, f.height) = (seq, seq + 100, 3, 2, 64, 64);
        f.cameras_hash = corridor::msg::cameras_hash(&["front", "side"]);
        // Every byte of the payload depends on the sequence number: a frame mixed from two
        // others, or shifted, cannot compare equal.
        f.pixels.iter_mut().enumerate().for_each(|(i, b)| *b = (i as u64 * 31 + seq * 17) as u8);
        f
    };
    // Frames every 20 ms (a camera's rate) until one crosses (Zenoh discovery), then 20 more.
    let mut seq = 0;
    let mut got: Vec<ImageFrame> = Vec::new();
    let t0 = Instant::now();
    while got.len() < 20 {
        assert!(t0.elapsed() < BOUND, "no frame crossed the bridges in {BOUND:?}; logs in {}", dir.display());
        seq += 1;
        camera.send_copy(&frame(seq)).expect("publish");
        std::thread::sleep(Duration::from_millis(20));
        while let Some(m) = frames.try_receive().expect("receive") {
            got.push(*m);
        }
    }
    for f in &got {
        assert!(f.seq >= 1 && f.seq <= seq);
        assert_eq!(f.as_bytes(), frame(f.seq).as_bytes(), "frame {} arrived altered", f.seq);
    }
    assert!(got.windows(2).all(|w| w[0].seq < w[1].seq), "frames arrive in order, none twice");

    // A frame from another wire contract (wrong layout hash), put on the key by a third peer:
    // refused by the policy bridge, never published.
    let peer = test_peer(port);
    let bad = peer.declare_publisher(format!("{key}/image")).wait().expect("publisher");
    let mut h = Header::of::<ImageFrame>();
    h.layout_hash ^= 1;
    let mut bytes = h.to_bytes().to_vec();
    bytes.extend_from_slice(frame(9_999).as_bytes());
    let counted = || std::fs::read_to_string(dir.join("bridge-policy.err")).unwrap_or_default().contains("layout hash");
    wait_for(BOUND, "the wrong frame refused", || {
        bad.put(bytes.clone()).wait().expect("put");
        std::thread::sleep(Duration::from_millis(50));
        counted().then_some(())
    })
    .expect("the policy bridge logs the refusal");
    std::thread::sleep(Duration::from_millis(200));
    while let Some(m) = frames.try_receive().expect("receive") {
        assert_ne!(m.seq, 9_999, "a frame with a wrong layout hash reached the policy host");
    }
    drop(bad);
    let _ = peer.close().wait();

    let robot_s = stop_bridge(&mut rb.0, &rb.1);
    let policy_s = stop_bridge(&mut pb.0, &pb.1);
    eprintln!("{}\n{}", robot_s.line(), policy_s.line());
    let out = robot_s.channel("image", Direction::Out).expect("robot bridge relays frames");
    let inn = policy_s.channel("image", Direction::In).expect("policy bridge publishes frames");
    assert!(out.forwarded >= got.len() as u64 && inn.forwarded >= got.len() as u64, "{out:?} {inn:?}");
    assert!(inn.refused.get("layout_hash").copied().unwrap_or(0) >= 1, "{inn:?}");
}

/// The `"name":N` counter in the policy's closing `counters={…}` log line.
fn logged_counter(log: &str, name: &str) -> Option<u64> {
    let line = log.lines().rev().find(|l| l.contains("policy stopped"))?;
    let at = line.find(&format!("\"{name}\":"))? + name.len() + 3;
    line[at..].split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
}

#[test]
fn the_shipped_vision_policy_sees_the_arm_through_the_bridge() {
    // Robot host: executor (publishing scene states) + camera node + robot bridge; policy host:
    // policy bridge + the shipped vision bundle, which sends no chunk without its observation's
    // own frame (lockstep). So every accepted chunk is a frame that crossed Zenoh.
    let ImageBridges { robot, policy, dir, mut pb, mut rb, .. } = image_bridges("zb_vis");
    let log = |n: &str| Stdio::from(std::fs::File::create(dir.join(n)).expect("log file"));
    let bundle = corridor_tests::workspace_root().join("model/bundles/vision");
    let mut pol = Proc::spawn(
        "policy",
        Command::new(workspace_bin("corridor-policy"))
            .args(["--mode", "onnx", "--lockstep", "--prefix", &policy, "--frame-wait-ms", "20000"])
            .arg("--bundle")
            .arg(&bundle)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(log("policy.out"))
            .stderr(log("policy.err")),
    );
    let mut cam = Proc::spawn(
        "camera",
        Command::new(workspace_bin("corridor-camera")).args(["serve", "--prefix", &robot]).stdin(Stdio::null()).stdout(log("camera.out")).stderr(log("camera.err")),
    );
    let summary = dir.join("executor_summary.json");
    let mut ex = Proc::spawn(
        "executor",
        Command::new(workspace_bin("corridor-executor"))
            .args(["--task", "reach", "--episodes", "2", "--clock", "sim", "--publish-scene", "--reset-latch-each-episode", "--prefix", &robot])
            .arg("--summary-json")
            .arg(&summary)
            .stdin(Stdio::null())
            .stdout(log("executor.out"))
            .stderr(log("executor.err")),
    );
    let st = ex.wait_timeout(Duration::from_secs(240)).unwrap_or_else(|e| panic!("executor: {e}; logs in {}", dir.display()));
    assert!(st.success(), "executor exit {st:?}; logs in {}", dir.display());
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).expect("executor summary")).expect("JSON");
    let accepted = s["chunks_accepted"].as_u64().unwrap_or(0);
    let episodes = s["episodes"].as_array().map(|e| e.len()).unwrap_or(0);
    assert_eq!(episodes, 2, "{s}");
    let st = pol.terminate(BOUND).expect("policy stops");
    assert!(st.success(), "policy exit {st:?}");
    let _ = cam.terminate(BOUND);
    let robot_s = stop_bridge(&mut rb.0, &rb.1);
    let policy_s = stop_bridge(&mut pb.0, &pb.1);
    eprintln!("{}\n{}\nexecutor: {accepted} chunks accepted, faults {}", robot_s.line(), policy_s.line(), s["faults"]);
    let policy_log = std::fs::read_to_string(dir.join("policy.err")).unwrap_or_default();
    let missing = logged_counter(&policy_log, "frames_missing");
    let sent = logged_counter(&policy_log, "chunks_sent");
    eprintln!("policy: chunks_sent {sent:?}, frames_missing {missing:?}");
    // Each episode needs at least one chunk to move at all (a good reach may need only one);
    // each chunk needed its observation's frame on the policy host.
    assert!(accepted >= episodes as u64, "chunks accepted {accepted} in {episodes} episodes; logs in {}", dir.display());
    assert_eq!(missing, Some(0), "every chunk request found its frame over Zenoh; policy log in {}", dir.display());
    let out = robot_s.channel("image", Direction::Out).expect("robot bridge relays frames");
    let inn = policy_s.channel("image", Direction::In).expect("policy bridge publishes frames");
    assert!(inn.forwarded >= accepted && out.forwarded >= inn.forwarded, "{out:?} {inn:?}, {accepted} chunks");
    assert_eq!(inn.refused_total(), 0, "{inn:?}");
}
