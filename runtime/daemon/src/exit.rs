//! What ends a command early, and the one place it becomes an exit code.
//!
//! Every verb of `pipebot` and `pipebotd` returns `Result<ExitCode, Exit>`: `Ok` is the code
//! its work earned (0, or 1 from [`verdict`] when the work was done and judged a failure, its
//! output saying why), `Err` is the one line that ended it early and the kind of error it
//! is. The verbs propagate it with `?`; the binaries' `main` converts once with [`finish`],
//! which prints `pipebot: <line>` to stderr and maps the kind to [`EXIT_USAGE`] or
//! [`EXIT_FAILURE`]. So a message is never printed without its code, nor a code chosen in two
//! places for one kind of error.
//!
//! Standard output is apart ([`crate::output`]): a closed reader ends a tool quietly with the
//! code its work earned, and only a failed write becomes an [`Exit::Failure`].

use std::fmt;
use std::process::ExitCode;

use crate::{EXIT_FAILURE, EXIT_USAGE};

/// What ends a command early: the one line said on stderr (after `pipebot: `) and its kind.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Exit {
    /// Bad usage, configuration or input (an argument, a file): exit code [`EXIT_USAGE`] (2).
    Usage(String),
    /// A runtime failure (the bus, a device, writing a file): exit code [`EXIT_FAILURE`] (1).
    Failure(String),
}

impl Exit {
    /// A usage, configuration or input error saying `line`.
    pub fn usage(line: impl fmt::Display) -> Self {
        Exit::Usage(line.to_string())
    }

    /// A runtime failure saying `line`.
    pub fn failure(line: impl fmt::Display) -> Self {
        Exit::Failure(line.to_string())
    }

    /// The same kind of error with `prefix: ` before its line (the verb it ended, as in
    /// `pipebot: plot: …`).
    pub fn prefixed(self, prefix: &str) -> Self {
        match self {
            Exit::Usage(line) => Exit::Usage(format!("{prefix}: {line}")),
            Exit::Failure(line) => Exit::Failure(format!("{prefix}: {line}")),
        }
    }

    /// The line said on stderr, without the `pipebot: ` prefix.
    pub fn line(&self) -> &str {
        match self {
            Exit::Usage(line) | Exit::Failure(line) => line,
        }
    }

    /// The process's exit code for this kind: [`EXIT_USAGE`] or [`EXIT_FAILURE`].
    pub fn code(&self) -> u8 {
        match self {
            Exit::Usage(_) => EXIT_USAGE,
            Exit::Failure(_) => EXIT_FAILURE,
        }
    }

    /// Prints `pipebot: <line>` to stderr and gives the exit code.
    pub fn report(self) -> ExitCode {
        eprintln!("pipebot: {}", self.line());
        ExitCode::from(self.code())
    }
}

impl fmt::Display for Exit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.line())
    }
}

impl std::error::Error for Exit {}

/// The exit code of a command that ran to its end: its own code, or its error reported.
pub fn finish(result: Result<ExitCode, Exit>) -> ExitCode {
    // The log lines still queued go out before the verdict's line.
    crate::logging::flush();
    match result {
        Ok(code) => code,
        Err(e) => e.report(),
    }
}

/// The exit code of work that was done and judged (a mission reached B, recordings
/// identical): 0 when `ok`, else [`EXIT_FAILURE`], with no line of its own (the work's output
/// says why).
pub fn verdict(ok: bool) -> ExitCode {
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_FAILURE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_maps_to_its_code_and_line() {
        let usage = Exit::usage("--speed 9 is out of range");
        assert_eq!(usage, Exit::Usage("--speed 9 is out of range".into()));
        assert_eq!(usage.code(), EXIT_USAGE);
        assert_eq!(usage.code(), 2);
        assert_eq!(usage.line(), "--speed 9 is out of range");
        assert_eq!(usage.to_string(), "--speed 9 is out of range");
        assert_eq!(usage.clone().report(), ExitCode::from(2));
        assert_eq!(finish(Err(usage)), ExitCode::from(2));

        let failure = Exit::failure(format_args!("cannot write {}: disk full", "a.mcap"));
        assert_eq!(
            failure,
            Exit::Failure("cannot write a.mcap: disk full".into())
        );
        assert_eq!(failure.code(), EXIT_FAILURE);
        assert_eq!(failure.code(), 1);
        assert_eq!(failure.line(), "cannot write a.mcap: disk full");
        assert_eq!(failure.to_string(), "cannot write a.mcap: disk full");
        assert_eq!(failure.clone().report(), ExitCode::from(1));
        assert_eq!(finish(Err(failure)), ExitCode::from(1));
    }

    #[test]
    fn a_prefix_keeps_the_kind() {
        let usage = Exit::usage("no such topic").prefixed("plot");
        assert_eq!(usage, Exit::Usage("plot: no such topic".into()));
        assert_eq!(usage.code(), EXIT_USAGE);
        let failure = Exit::failure("cannot write /x").prefixed("install-service");
        assert_eq!(
            failure,
            Exit::Failure("install-service: cannot write /x".into())
        );
        assert_eq!(failure.code(), EXIT_FAILURE);
    }

    #[test]
    fn a_command_that_ran_keeps_its_own_code() {
        assert_eq!(finish(Ok(ExitCode::SUCCESS)), ExitCode::SUCCESS);
        assert_eq!(finish(Ok(ExitCode::from(7))), ExitCode::from(7));
        assert_eq!(verdict(true), ExitCode::SUCCESS);
        assert_eq!(verdict(false), ExitCode::from(EXIT_FAILURE));
    }
}
