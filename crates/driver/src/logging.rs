//! The logging set-up a driver needs, so that a driver crate depends on
//! the kit alone: a `tracing` subscriber on stderr, filtered by `RUST_LOG`.
//! The kit logs through `tracing` (start-up, the real-time set-up's
//! warnings) and so does iceoryx2; nothing is logged from the loop.
//!
//! `RUST_LOG` takes a default level and per-target levels
//! (`debug`, `warn,my_driver=debug`), the syntax of `tracing-subscriber`'s
//! `Targets` filter: the same as `flexlinkd`'s `RUST_LOG` for these forms,
//! without its span and regex directives, which would pull a regex engine
//! into every driver.

use std::str::FromStr;

use tracing_subscriber::filter::{LevelFilter, Targets};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// The filter for `rust_log` (the value of `RUST_LOG`, if set): it if it
/// parses, else `default_level` (`"info"`, …; `info` if that does not
/// parse either) with iceoryx2 at `warn`.
pub fn filter(rust_log: Option<&str>, default_level: &str) -> Targets {
    if let Some(t) = rust_log
        .filter(|s| !s.trim().is_empty())
        .and_then(|s| Targets::from_str(s).ok())
    {
        return t;
    }
    let level = LevelFilter::from_str(default_level).unwrap_or(LevelFilter::INFO);
    Targets::new()
        .with_default(level)
        .with_target("iceoryx2", LevelFilter::WARN.min(level))
}

/// Installs a stderr `tracing` subscriber filtered by `RUST_LOG` (see
/// [`filter`]; default `default_level`, e.g. `"info"`, with iceoryx2 at
/// `warn`). A second call (or another subscriber already installed)
/// changes nothing.
pub fn init(default_level: &str) {
    let rust_log = std::env::var("RUST_LOG").ok();
    let _ = tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_target(false),
        )
        .with(filter(rust_log.as_deref(), default_level))
        .try_init();
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing::Level;
    use tracing_subscriber::filter::Targets;

    fn enabled(t: &Targets, target: &str, level: Level) -> bool {
        t.would_enable(target, &level)
    }

    #[test]
    fn rust_log_levels_and_targets_or_the_default() {
        let d = filter(None, "info");
        assert!(enabled(&d, "my_driver", Level::INFO));
        assert!(!enabled(&d, "my_driver", Level::DEBUG));
        assert!(!enabled(&d, "iceoryx2::node", Level::INFO));
        assert!(enabled(&d, "iceoryx2::node", Level::WARN));
        let t = filter(Some("warn,my_driver=debug"), "info");
        assert!(enabled(&t, "my_driver", Level::DEBUG));
        assert!(!enabled(&t, "other", Level::INFO));
        // Unparsable: the default.
        let bad = filter(Some("=]"), "debug");
        assert!(enabled(&bad, "x", Level::DEBUG));
        assert_eq!(filter(Some(""), "nonsense").to_string(), d.to_string());
    }
}
