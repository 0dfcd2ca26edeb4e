//! Logging: tracing to stderr, or to journald when systemd runs the daemon.

use pipebot_config::{LogConfig, LogSink};
use std::io::IsTerminal;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Filter directives always appended: iceoryx2 reports every failed operation, including
/// those pipebot expects and reports better itself (see `pipebot_bus`'s logging bridge).
const QUIET_ICEORYX2: &str = "iceoryx2=error";

/// Installs the global tracing subscriber; `RUST_LOG` wins over `log.filter`.
pub fn init(config: &LogConfig) {
    let filter = std::env::var("RUST_LOG")
        .ok()
        .filter(|f| !f.is_empty())
        .unwrap_or_else(|| format!("{},{QUIET_ICEORYX2}", config.filter));
    let filter = EnvFilter::try_new(&filter).unwrap_or_else(|e| {
        eprintln!("pipebot: log filter {filter:?} is invalid ({e}); using \"info\"");
        EnvFilter::new("info")
    });
    let journald = match config.sink {
        LogSink::Journald => true,
        LogSink::Stderr => false,
        // systemd sets JOURNAL_STREAM when stderr goes to the journal.
        LogSink::Auto => std::env::var_os("JOURNAL_STREAM").is_some(),
    };
    if journald {
        match tracing_journald::layer() {
            Ok(layer) => {
                let _ = tracing_subscriber::registry()
                    .with(filter)
                    .with(layer.with_syslog_identifier("pipebot".to_owned()))
                    .try_init();
                return;
            }
            Err(e) => eprintln!("pipebot: journald unavailable ({e}); logging to stderr"),
        }
    }
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                // Colours for a person at a terminal only: a log file or a pipe gets plain text
                // (`key=value` that grep and the tests read).
                .with_ansi(std::io::stderr().is_terminal())
                .with_thread_names(true)
                .with_target(true),
        )
        .try_init();
}

/// Logging for the short-lived tools (`list`, `echo`, `hz`): warnings and errors only.
pub fn init_tool() {
    init(&LogConfig {
        filter: "warn".to_owned(),
        sink: LogSink::Stderr,
    });
}
