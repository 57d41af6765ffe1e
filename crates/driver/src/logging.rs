//! The logging set-up a driver needs, so that a driver crate depends on
//! the kit alone: a `tracing` subscriber on stderr, filtered by `RUST_LOG`.
//! The kit logs through `tracing` (start-up, the real-time set-up's
//! warnings) and so does iceoryx2; nothing is logged from the loop.

/// Installs a stderr `tracing` subscriber filtered by `RUST_LOG` (default:
/// `default_level`, e.g. `"info"`, with iceoryx2 at `warn`), as `flexlinkd`
/// does. A second call (or another subscriber already installed) changes
/// nothing.
pub fn init(default_level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(format!("{default_level},iceoryx2=warn"))
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}
