//! The stderr logger every binary starts with.

/// Logs to stderr, filtered by `RUST_LOG` (else `default_filter`, e.g. `info` or
/// `warn,corridor_bridge=info`); colour only on a terminal; no module targets in the lines.
/// A second call does nothing.
pub fn init_logging(default_filter: &str) {
    init(default_filter, false);
}

/// As [`init_logging`], with each line's module target (`INFO corridor_policy: …`).
pub fn init_logging_with_targets(default_filter: &str) {
    init(default_filter, true);
}

fn init(default_filter: &str, targets: bool) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_target(targets).with_ansi(std::io::stderr().is_terminal()).with_writer(std::io::stderr).try_init();
}
