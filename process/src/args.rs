//! Flags several binaries share, to `#[command(flatten)]` into their own CLI (so each is
//! spelled, defaulted and documented once).

/// The iceoryx2 service-name prefix of a process that joins one arm's services.
#[derive(Debug, Clone, clap::Args)]
pub struct PrefixArgs {
    /// iceoryx2 service-name prefix (`{prefix}/chunk`, `/observation`, `/telemetry`, …): the
    /// same in every process of one arm.
    #[arg(long, default_value = corridor_ipc::DEFAULT_PREFIX)]
    pub prefix: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{Args, FromArgMatches};

    fn parse(argv: &[&str]) -> PrefixArgs {
        let m = PrefixArgs::augment_args(clap::Command::new("x")).get_matches_from(argv);
        PrefixArgs::from_arg_matches(&m).expect("the prefix parses")
    }

    #[test]
    fn the_prefix_defaults_to_the_ipc_crates() {
        assert_eq!(parse(&["x"]).prefix, corridor_ipc::DEFAULT_PREFIX);
        assert_eq!(parse(&["x", "--prefix", "arm2"]).prefix, "arm2");
    }
}
