//! How every cemd binary sets up its `tracing` output: to stderr, filtered by `RUST_LOG` (or the
//! binary's default), with ANSI colour only when stderr is a terminal and `NO_COLOR` is unset, so
//! that a log piped to a file (every component log of `cemd up` is) reads and greps as plain text.

use std::io::IsTerminal;

/// Whether log lines get ANSI colour: a terminal, and no `NO_COLOR` (<https://no-color.org>).
pub fn colour(is_terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    is_terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Installs the subscriber; `default_filter` applies where `RUST_LOG` is unset or unreadable.
pub fn init(default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(colour(std::io::stderr().is_terminal(), std::env::var_os("NO_COLOR")))
        .init();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(colour(true, None));
        assert!(!colour(false, None), "a pipe or a file");
        assert!(!colour(true, Some("1".into())), "NO_COLOR set");
        assert!(colour(true, Some("".into())), "NO_COLOR empty counts as unset (no-color.org)");
    }
}
