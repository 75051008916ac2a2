//! `tracing` initialisation: journald when running under systemd (`JOURNAL_STREAM` or
//! `INVOCATION_ID` set), else, or when the journal socket is missing, the fmt layer on
//! stderr (colour only on a terminal, never with `NO_COLOR`). Filter from `RUST_LOG`,
//! default `info`.
//!
//! `tracing` formats and writes: never log from the control cycle.

use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Where the logs go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogSink {
    Journald,
    Stderr,
    /// A global subscriber was already installed (by a test or an earlier call).
    AlreadyInitialised,
}

/// `true` when started by systemd (the service manager sets these for every unit).
pub fn under_systemd() -> bool {
    std::env::var_os("JOURNAL_STREAM").is_some() || std::env::var_os("INVOCATION_ID").is_some()
}

/// Colour escapes only on a terminal, and never when `NO_COLOR` is set to anything
/// non-empty (<https://no-color.org>).
pub fn colour_wanted(stderr_is_terminal: bool, no_color: Option<&std::ffi::OsStr>) -> bool {
    stderr_is_terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Installs the global subscriber; `default_filter` (e.g. `"info"`) applies when `RUST_LOG`
/// is unset or invalid.
pub fn init_logging(default_filter: &str) -> LogSink {
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let mut journal_error = None;
    let journald = if under_systemd() {
        match tracing_journald::layer() {
            Ok(l) => Some(l.with_syslog_identifier("dualvd".into())),
            Err(e) => {
                journal_error = Some(e);
                None
            }
        }
    } else {
        None
    };
    let sink = if journald.is_some() {
        LogSink::Journald
    } else {
        LogSink::Stderr
    };
    let fmt = journald.is_none().then(|| {
        tracing_subscriber::fmt::layer()
            .with_writer(std::io::stderr)
            .with_ansi(colour_wanted(
                std::io::IsTerminal::is_terminal(&std::io::stderr()),
                std::env::var_os("NO_COLOR").as_deref(),
            ))
    });
    let installed = tracing_subscriber::registry()
        .with(filter)
        .with(journald)
        .with(fmt)
        .try_init()
        .is_ok();
    if !installed {
        return LogSink::AlreadyInitialised;
    }
    if let Some(e) = journal_error {
        tracing::warn!(
            "running under systemd but the journal socket is unusable ({e}): logging to stderr"
        );
    }
    sink
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(colour_wanted(true, None));
        assert!(colour_wanted(true, Some(std::ffi::OsStr::new(""))));
        assert!(!colour_wanted(true, Some(std::ffi::OsStr::new("1"))));
        assert!(!colour_wanted(false, None));
    }

    #[test]
    fn init_twice_is_harmless() {
        let _ = init_logging("info");
        assert_eq!(init_logging("debug"), LogSink::AlreadyInitialised);
        tracing::info!("logging works");
    }
}
