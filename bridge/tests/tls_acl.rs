//! The documented TLS + access-control setup (bridge/zenoh/*.json5) works as documented: the
//! two bridges, configured by those very files (paths and key prefix substituted), relay over
//! mutual TLS on loopback; a peer holding a certificate of the same CA but another name
//! connects and is refused everything by the access control (it cannot feed the policy fake
//! observations, nor read the chunks); a peer without a certificate cannot connect at all.
//!
//! Needs `openssl` (to make a throw-away CA) and the `corridor` binary (`cargo build -p
//! corridor-cli`); either missing fails the test.
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use corridor::{ActionChunk, Observation};
use corridor_bridge::zenoh::{self, Wait};
use corridor_ipc::Services;
use corridor_tests::{test_dir, unique_prefix, wait_for, workspace_bin, Proc};

const BOUND: Duration = Duration::from_secs(30);

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl").args(args).current_dir(dir).stdin(Stdio::null()).output().unwrap_or_else(|e| panic!("openssl (needed by this test): {e}"));
    assert!(out.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// A CA and certificates for `names` (CN = name, SAN = localhost and 127.0.0.1), in `dir`.
fn make_pki(dir: &Path, names: &[&str]) {
    openssl(dir, &["req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2", "-subj", "/CN=corridor-test-ca"]);
    std::fs::write(dir.join("leaf.ext"), "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n").expect("ext");
    for n in names {
        let (key, csr, crt) = (format!("{n}-key.pem"), format!("{n}.csr"), format!("{n}.pem"));
        openssl(dir, &["req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", &key, "-out", &csr, "-subj", &format!("/CN={n}")]);
        openssl(dir, &["x509", "-req", "-in", &csr, "-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial", "-out", &crt, "-days", "2", "-extfile", "leaf.ext"]);
    }
}

/// The shipped example config `name`, with its certificate paths pointing into `dir` and its
/// key prefix `corridor` replaced by `key`.
fn example_config(name: &str, dir: &Path, key: &str) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("zenoh").join(name);
    let text = std::fs::read_to_string(&src).unwrap_or_else(|e| panic!("{}: {e}", src.display()));
    assert!(text.contains("/etc/corridor/tls/") && text.contains("\"corridor/chunk\""), "{name} changed shape");
    let text = text.replace("/etc/corridor/tls/", &format!("{}/", dir.display())).replace("\"corridor/", &format!("\"{key}/"));
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write config");
    p
}

fn spawn_bridge(role: &str, prefix: &str, key: &str, config: &Path, endpoint: [&str; 2], dir: &Path) -> Proc {
    let mut cmd = Command::new(workspace_bin("corridor"));
    cmd.args(["bridge", role, "--prefix", prefix, "--key-prefix", key, "--report-s", "1", "--zenoh-config"])
        .arg(config)
        .args(endpoint)
        .arg("--summary-json")
        .arg(dir.join(format!("bridge-{role}.json")))
        .env("RUST_LOG", "warn,corridor_bridge=info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(dir.join(format!("bridge-{role}.err"))).expect("log")));
    Proc::spawn(&format!("bridge-{role}"), &mut cmd)
}

/// A peer of this process connecting to `port` over TLS, with `cert` (a name of `make_pki`) or
/// none.
fn tls_peer(dir: &Path, port: u16, cert: Option<&str>) -> zenoh::Session {
    let client = cert.map(|n| format!("enable_mtls: true, connect_certificate: '{d}/{n}.pem', connect_private_key: '{d}/{n}-key.pem',", d = dir.display())).unwrap_or_default();
    let text = format!(
        "{{ mode: 'peer', connect: {{ endpoints: ['tls/localhost:{port}'] }}, listen: {{ endpoints: [] }},
           scouting: {{ multicast: {{ enabled: false }}, gossip: {{ autoconnect: {{ router: [], peer: [], client: [] }} }} }},
           transport: {{ link: {{ tls: {{ root_ca_certificate: '{d}/ca.pem', {client} }} }} }} }}",
        d = dir.display()
    );
    let cfg = zenoh::Config::from_json5(&text).expect("peer config");
    zenoh::open(cfg).wait().expect("session")
}

fn peers(s: &zenoh::Session) -> usize {
    s.info().peers_zid().wait().count()
}

#[test]
fn the_documented_tls_and_access_control_admit_the_two_bridges_and_nobody_else() {
    let t0 = Instant::now();
    let robot = unique_prefix("zb_tls_r");
    let policy = unique_prefix("zb_tls_p");
    let dir = test_dir(&robot);
    make_pki(&dir, &["gpu-host", "robot-1", "rogue"]);
    let key = format!("cvt/{robot}");
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("port").port();
    let pcfg = example_config("policy-host.json5", &dir, &key);
    let rcfg = example_config("robot-host.json5", &dir, &key);

    // The test plays the executor on the robot's bus and the policy on the GPU host's.
    let sa = Services::builder().prefix(robot.clone()).node_name("tls-executor").open().expect("services");
    let sb = Services::builder().prefix(policy.clone()).node_name("tls-policy").open().expect("services");
    let obs_pub = sa.observation_publisher().expect("port");
    let chunk_sub = sa.chunk_subscriber().expect("port");
    let obs_sub = sb.observation_subscriber().expect("port");
    let chunk_pub = sb.chunk_publisher().expect("port");
    let mut pb = spawn_bridge("policy", &policy, &key, &pcfg, ["--listen", &format!("tls/127.0.0.1:{port}")], &dir);
    let mut rb = spawn_bridge("robot", &robot, &key, &rcfg, ["--connect", &format!("tls/localhost:{port}")], &dir);
    let logs = dir.display().to_string();

    // 1. Both ways over mutual TLS.
    let mut obs = Observation::zeroed();
    let seen = wait_for(BOUND, "an observation over TLS", || {
        obs.seq += 1;
        let _ = obs_pub.send_copy(&obs);
        std::thread::sleep(Duration::from_millis(20));
        let mut got = None;
        while let Ok(Some(o)) = obs_sub.try_receive() {
            got = Some(o.seq);
        }
        got
    })
    .unwrap_or_else(|e| panic!("{e}; logs in {logs}"));
    assert!(seen > 0);
    let mut chunk = ActionChunk::zeroed();
    wait_for(BOUND, "a chunk over TLS", || {
        chunk.seq += 1;
        let _ = chunk_pub.send_copy(&chunk);
        std::thread::sleep(Duration::from_millis(20));
        chunk_sub.try_receive().ok().flatten().map(|_| ())
    })
    .unwrap_or_else(|e| panic!("{e}; logs in {logs}"));

    // 2. A peer with a certificate of our CA, but not the robot's name: it connects (TLS lets
    //    it in) and the access control refuses everything it sends or asks for.
    let rogue = tls_peer(&dir, port, Some("rogue"));
    wait_for(BOUND, "the rogue peer connected", || (peers(&rogue) > 0).then_some(())).expect("a CA-signed peer connects over mTLS");
    let stolen = rogue.declare_subscriber(format!("{key}/chunk")).wait().expect("subscriber");
    let fake = rogue.declare_publisher(format!("{key}/observation")).wait().expect("publisher");
    let mut fake_obs = Observation::zeroed();
    fake_obs.seq = 0xbad;
    let mut bytes = Vec::new();
    corridor_bridge::encode(&fake_obs, &mut bytes);
    let until = Instant::now() + Duration::from_millis(1500);
    let (mut chunks_through, mut fake_seen) = (0, 0);
    while Instant::now() < until {
        fake.put(bytes.clone()).wait().expect("put");
        chunk.seq += 1;
        let _ = chunk_pub.send_copy(&chunk);
        std::thread::sleep(Duration::from_millis(30));
        while let Ok(Some(_)) = chunk_sub.try_receive() {
            chunks_through += 1;
        }
        while let Ok(Some(o)) = obs_sub.try_receive() {
            fake_seen += usize::from(o.seq == 0xbad);
        }
    }
    assert!(peers(&rogue) > 0, "the rogue stayed connected (so the refusals are the access control's)");
    assert!(chunks_through > 10, "the bridges kept relaying meanwhile: {chunks_through} chunks");
    assert_eq!(fake_seen, 0, "a fake observation from a peer the access control does not admit reached the policy");
    let mut leaked = 0;
    while let Ok(Some(_)) = stolen.try_recv() {
        leaked += 1;
    }
    assert_eq!(leaked, 0, "a peer the access control does not admit received chunks");
    let _ = rogue.close().wait();

    // 3. No certificate: no connection.
    let anonymous = tls_peer(&dir, port, None);
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(peers(&anonymous), 0, "a peer without a client certificate connected to an mTLS listener");
    let _ = anonymous.close().wait();

    for p in [&mut rb, &mut pb] {
        let st = p.terminate(BOUND).expect("bridge stops");
        assert!(st.success(), "{} exit {st:?}", p.name);
    }
    let ps = std::fs::read_to_string(dir.join("bridge-policy.json")).expect("summary");
    let ps: serde_json::Value = serde_json::from_str(&ps).expect("JSON");
    eprintln!("over mTLS with access control: {chunks_through} chunks through while the rogue was refused; {:.1} s; policy bridge {}", t0.elapsed().as_secs_f64(), ps["channels"]);
}
