//! The Zenoh session configuration from the command line (and an optional Zenoh JSON5 file).

use std::path::PathBuf;

use crate::BridgeError;

/// The link protocols this build has (the `zenoh` features in Cargo.toml).
pub const PROTOCOLS: [&str; 2] = ["tcp", "tls"];

/// Gossip autoconnect for every mode: connect to nobody announced.
const NO_AUTOCONNECT: &str = r#"{ "router": [], "peer": [], "client": [] }"#;

/// Zenoh session mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Peer to peer (default): the two bridges connect directly.
    Peer,
    /// Client of a Zenoh router (`--connect` names the router).
    Client,
}

/// How the bridge reaches the other side over Zenoh.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh endpoint to connect to, e.g. `tcp/192.168.1.20:7447` or `tls/gpu-host:7447`
    /// (repeatable). Zenoh retries until it is reachable.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable). Without it (and
    /// without a --zenoh-config that says otherwise) the bridge does not listen at all.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Session mode [default: peer, or what --zenoh-config says].
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// A Zenoh configuration file (JSON5, Zenoh's own format: TLS certificates, user/password
    /// authentication, access control, …). --connect/--listen/--mode override its endpoints
    /// and mode.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Let Zenoh discover peers and connect to them: UDP multicast scouting, and connecting to
    /// the peers that gossip (peers telling each other about further peers) announces. Off by
    /// default, whatever --zenoh-config says: a bridge talks to the endpoints it is given, not
    /// to whatever answers on the LAN or is announced by a peer.
    #[arg(long)]
    pub scouting: bool,
}

impl ZenohArgs {
    /// Peer mode on loopback for tests and the benchmark: `listen` or `connect` one port, no
    /// scouting.
    pub fn loopback(listen: Option<u16>, connect: Option<u16>) -> Self {
        Self {
            connect: connect.map(|p| vec![format!("tcp/127.0.0.1:{p}")]).unwrap_or_default(),
            listen: listen.map(|p| vec![format!("tcp/127.0.0.1:{p}")]).unwrap_or_default(),
            ..Self::default()
        }
    }

    /// The Zenoh configuration these arguments describe.
    pub fn to_config(&self) -> Result<zenoh::Config, BridgeError> {
        let bad = |what: String, e: zenoh::Error| BridgeError::ZenohConfig { what, msg: crate::zenoh_msg(&e) };
        if self.zenoh_config.is_none() && self.connect.is_empty() && self.listen.is_empty() {
            return Err(BridgeError::NoEndpoint);
        }
        let mut c = match &self.zenoh_config {
            Some(p) => zenoh::Config::from_file(p).map_err(|e| bad(format!("cannot load {}", p.display()), e))?,
            None => zenoh::Config::default(),
        };
        let mode = match (self.mode, &self.zenoh_config) {
            (Some(Mode::Peer), _) | (None, None) => Some("peer"),
            (Some(Mode::Client), _) => Some("client"),
            (None, Some(_)) => None,
        };
        if let Some(m) = mode {
            c.insert_json5("mode", &json(&m)).map_err(|e| bad(format!("mode {m}"), e))?;
        }
        for e in self.connect.iter().chain(&self.listen) {
            let ep = e.parse::<zenoh::config::EndPoint>().map_err(|err| bad(format!("endpoint `{e}`"), err))?;
            let proto = ep.protocol().as_str().to_owned();
            if !PROTOCOLS.contains(&proto.as_str()) {
                return Err(BridgeError::ZenohConfig { what: format!("endpoint `{e}`"), msg: format!("protocol `{proto}` is not built into this bridge (it has {})", PROTOCOLS.join(", ")) });
            }
        }
        if !self.connect.is_empty() {
            c.insert_json5("connect/endpoints", &json(&self.connect)).map_err(|e| bad("--connect".into(), e))?;
        }
        if !self.listen.is_empty() || self.zenoh_config.is_none() {
            // Without a file, Zenoh's default peer listens on a random port of every interface;
            // a bridge that only connects out needs no open port.
            c.insert_json5("listen/endpoints", &json(&self.listen)).map_err(|e| bad("--listen".into(), e))?;
        }
        if !self.scouting {
            c.insert_json5("scouting/multicast/enabled", "false").map_err(|e| bad("scouting".into(), e))?;
            // Gossip itself stays on (Zenoh's peer routing uses it, and warns when it is off);
            // only the automatic connections to the peers it announces are switched off.
            c.insert_json5("scouting/gossip/autoconnect", NO_AUTOCONNECT).map_err(|e| bad("scouting".into(), e))?;
        }
        Ok(c)
    }
}

fn json<T: serde::Serialize + ?Sized>(v: &T) -> String {
    // Strings and lists of strings always serialize.
    serde_json::to_string(v).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_become_the_zenoh_config() {
        let c = ZenohArgs { connect: vec!["tcp/10.0.0.2:7447".into()], ..ZenohArgs::default() }.to_config().expect("valid");
        assert_eq!(c.get_json("mode").expect("mode"), "\"peer\"");
        assert_eq!(c.get_json("connect/endpoints").expect("connect"), "[\"tcp/10.0.0.2:7447\"]");
        assert_eq!(c.get_json("listen/endpoints").expect("listen"), "[]");
        assert_eq!(c.get_json("scouting/multicast/enabled").expect("scouting"), "false");
        let auto = c.get_json("scouting/gossip/autoconnect").expect("gossip");
        assert!(auto.contains("\"peer\":[]") || auto.contains("\"peer\":\"\""), "{auto}");
        let c = ZenohArgs::loopback(Some(7000), None).to_config().expect("valid");
        assert_eq!(c.get_json("listen/endpoints").expect("listen"), "[\"tcp/127.0.0.1:7000\"]");
    }

    #[test]
    fn no_endpoint_and_bad_endpoints_are_errors() {
        assert!(matches!(ZenohArgs::default().to_config(), Err(BridgeError::NoEndpoint)));
        let e = ZenohArgs { listen: vec!["nonsense".into()], ..ZenohArgs::default() }.to_config().expect_err("bad endpoint");
        assert!(e.to_string().contains("nonsense"), "{e}");
        let e = ZenohArgs { zenoh_config: Some("/nonexistent/z.json5".into()), ..ZenohArgs::default() }.to_config().expect_err("no file");
        assert!(e.to_string().contains("/nonexistent/z.json5"), "{e}");
    }

    #[test]
    fn a_config_file_is_read_and_flags_override_it() {
        let dir = std::env::temp_dir().join(format!("corridor-bridge-zcfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("z.json5");
        std::fs::write(&p, "{ mode: 'client', connect: { endpoints: ['tcp/10.1.1.1:7447'] }, // a comment\n }").expect("write");
        let c = ZenohArgs { zenoh_config: Some(p.clone()), ..ZenohArgs::default() }.to_config().expect("valid");
        assert_eq!(c.get_json("mode").expect("mode"), "\"client\"");
        assert_eq!(c.get_json("connect/endpoints").expect("connect"), "[\"tcp/10.1.1.1:7447\"]");
        let c = ZenohArgs { zenoh_config: Some(p), mode: Some(Mode::Peer), connect: vec!["tcp/10.2.2.2:7447".into()], ..ZenohArgs::default() }
            .to_config()
            .expect("valid");
        assert_eq!(c.get_json("mode").expect("mode"), "\"peer\"");
        assert_eq!(c.get_json("connect/endpoints").expect("connect"), "[\"tcp/10.2.2.2:7447\"]");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
