//! Logging: tracing to stderr, or to journald when systemd runs the daemon.
//!
//! Lines for stderr are written by a thread of their own (`tracing-appender`'s non-blocking
//! writer): a thread that logs — the driver thread logs its state changes — only queues the
//! line. A `write` to a log file can block for tens of milliseconds while the file system
//! commits its journal under another process's writes (measured: the motor gate of a split
//! deployment braked between commands computed on time while a build ran beside it), and the
//! driver thread must never wait on a disk. A full queue drops the line and counts it
//! ([`dropped_lines`]); [`flush`] writes what is queued before the process exits.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::sync::OnceLock;

use pipebot_config::{LogConfig, LogSink};
use tracing_appender::non_blocking::{ErrorCounter, NonBlockingBuilder, WorkerGuard};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Filter directives always appended: iceoryx2 reports every failed operation, including
/// those pipebot expects and reports better itself (see `pipebot_bus`'s logging bridge).
const QUIET_ICEORYX2: &str = "iceoryx2=error";

/// Lines the writer thread queues before a logging thread's line is dropped (and counted).
const QUEUED_LINES: usize = 16_384;

/// The writer thread's guard: dropped by [`flush`], which writes out what is queued.
static WRITER: Mutex<Option<WorkerGuard>> = Mutex::new(None);
/// Lines dropped because the writer thread's queue was full.
static DROPPED: OnceLock<ErrorCounter> = OnceLock::new();

/// Log lines dropped so far because the writer thread fell behind (its queue full).
pub fn dropped_lines() -> usize {
    DROPPED.get().map_or(0, ErrorCounter::dropped_lines)
}

/// Writes out the queued log lines (waiting at most a second) and says on stderr how many
/// were dropped, if any. Called once before the process exits; later lines go nowhere.
pub fn flush() {
    let guard = WRITER.lock().ok().and_then(|mut g| g.take());
    if guard.is_some() {
        drop(guard);
        let n = dropped_lines();
        if n > 0 {
            eprintln!("pipebot: {n} log lines dropped (the log writer fell behind)");
        }
    }
}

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
    let (writer, guard) = NonBlockingBuilder::default()
        .lossy(true)
        .buffered_lines_limit(QUEUED_LINES)
        .thread_name("log")
        .finish(std::io::stderr());
    let installed = tracing_subscriber::registry()
        .with(filter)
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(writer.clone())
                // Colours for a person at a terminal only: a log file or a pipe gets plain text
                // (`key=value` that grep and the tests read).
                .with_ansi(std::io::stderr().is_terminal())
                .with_thread_names(true)
                .with_target(true),
        )
        .try_init();
    if installed.is_ok() {
        let _ = DROPPED.set(writer.error_counter());
        if let Ok(mut w) = WRITER.lock() {
            *w = Some(guard);
        }
    }
}

/// Logging for the short-lived tools (`list`, `echo`, `hz`): warnings and errors only.
pub fn init_tool() {
    init(&LogConfig {
        filter: "warn".to_owned(),
        sink: LogSink::Stderr,
    });
}
