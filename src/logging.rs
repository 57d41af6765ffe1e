//! Logging set-up shared by the binaries.
//!
//! Levels (after iceoryx2's BEST_PRACTICES): `error` — the process cannot go
//! on or an operator must act (a latched fault); `warn` — degraded but
//! running (RT set-up refused, rate-limited overruns, rejected requests);
//! `info` — lifecycle (start, mode changes, shutdown, summaries); `debug` and
//! `trace` — development detail. Nothing is ever logged from the RT thread:
//! it hands fixed-size events to a logger thread. iceoryx2 logs through the
//! same subscriber (its `tracing` feature). Logs go to stderr, so stdout
//! carries only results (tables, JSON) and stays machine-readable.

/// Installs a stderr `tracing` subscriber filtered by `RUST_LOG` (default:
/// `default_level`, with iceoryx2 at warn). Safe to call twice.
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
