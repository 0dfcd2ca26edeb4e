//! iceoryx2's own log output, routed into `tracing`.
//!
//! iceoryx2 logs the failure of every operation it is asked to do, including the ones pipebot
//! expects and words better itself (a second publisher on an exclusive topic, say). Its
//! messages therefore go to target `iceoryx2` one level lower than iceoryx2 rates them
//! (error → warn, warn → info, …): pipebot's default filter shows only iceoryx2's errors and
//! fatal messages, `RUST_LOG=iceoryx2=debug` shows everything.

use std::sync::Once;

use iceoryx2::prelude::LogLevel;

struct TracingLogger;

impl iceoryx2_log::Log for TracingLogger {
    fn log(
        &self,
        log_level: LogLevel,
        origin: core::fmt::Arguments,
        formatted_message: core::fmt::Arguments,
    ) {
        match log_level {
            LogLevel::Fatal => tracing::error!(target: "iceoryx2", "{origin}: {formatted_message}"),
            LogLevel::Error => tracing::warn!(target: "iceoryx2", "{origin}: {formatted_message}"),
            LogLevel::Warn => tracing::info!(target: "iceoryx2", "{origin}: {formatted_message}"),
            LogLevel::Info => tracing::debug!(target: "iceoryx2", "{origin}: {formatted_message}"),
            LogLevel::Debug | LogLevel::Trace => {
                tracing::trace!(target: "iceoryx2", "{origin}: {formatted_message}")
            }
        }
    }
}

static LOGGER: TracingLogger = TracingLogger;
static INIT: Once = Once::new();

/// Installs the tracing bridge as iceoryx2's logger (idempotent; call before any other
/// iceoryx2 call, or iceoryx2 installs its own console logger first).
pub fn route_iceoryx2_logs_into_tracing() {
    INIT.call_once(|| {
        iceoryx2::prelude::set_logger(&LOGGER);
        // iceoryx2 checks its level before formatting: keep it at Warn (our info) unless the
        // operator asked for iceoryx2's details, so its debug output costs nothing.
        let verbose = std::env::var("RUST_LOG").is_ok_and(|f| f.contains("iceoryx2"));
        iceoryx2::prelude::set_log_level(if verbose {
            LogLevel::Trace
        } else {
            LogLevel::Warn
        });
    });
}
