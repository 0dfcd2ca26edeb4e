//! Standard output of the command-line tools, written the way Unix tools write it.
//!
//! `println!` panics ("failed printing to stdout: Broken pipe") when the reader has gone, as
//! `pipebot check-config | head -1` does. Every tool prints through [`write()`] (or the
//! [`outln!`](crate::outln) / [`out!`](crate::out) macros) instead: a closed stdout is
//! [`StdoutError::Closed`], which the tool takes as "done": it stops, leaves the bus cleanly
//! (its publishers and subscribers dropped) and exits without a word, with the code its work
//! earned (0 for a tool that only prints), as ripgrep does. Any
//! other write error (a full disk behind `> file`) is one line on stderr and exit code 1.
//!
//! The process keeps SIGPIPE ignored (Rust's default), so a closed pipe is an error to handle,
//! never a signal that kills: the daemon (`pipebot run`) never dies of one; its console and
//! the simulated mission's summary stop printing and the mission goes on.

use std::fmt;
use std::io::{self, Write};
use std::process::ExitCode;

use crate::exit::Exit;

/// Why standard output could not be written.
#[derive(Debug)]
pub enum StdoutError {
    /// The reader went away (a closed pipe, `| head`): the tool is done, quietly.
    Closed,
    /// Writing failed otherwise (full disk, I/O error): reported, exit code 1.
    Failed(io::Error),
}

impl fmt::Display for StdoutError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StdoutError::Closed => f.write_str("standard output closed"),
            StdoutError::Failed(e) => write!(f, "cannot write to standard output: {e}"),
        }
    }
}

impl std::error::Error for StdoutError {}

impl From<io::Error> for StdoutError {
    fn from(e: io::Error) -> Self {
        if e.kind() == io::ErrorKind::BrokenPipe {
            StdoutError::Closed
        } else {
            StdoutError::Failed(e)
        }
    }
}

/// Writes `args` to standard output and flushes it, so a closed reader is seen here and not
/// at exit.
pub fn write(args: fmt::Arguments<'_>) -> Result<(), StdoutError> {
    let mut out = io::stdout().lock();
    out.write_fmt(args)?;
    out.flush()?;
    Ok(())
}

/// Writes `text` as it is (no newline added).
pub fn text(text: &str) -> Result<(), StdoutError> {
    write(format_args!("{text}"))
}

/// The exit code of a tool whose work ended with `code` and its printing with `result`:
/// `code` when everything was written or the reader had gone (quietly: nobody wanted the
/// rest, and the work's own outcome still counts), 1 with one line on stderr otherwise (an
/// [`Exit::Failure`] reported here, so that the work's own error can still follow it).
pub fn exit_code(result: Result<(), StdoutError>, code: ExitCode) -> ExitCode {
    match result {
        Ok(()) | Err(StdoutError::Closed) => code,
        Err(e @ StdoutError::Failed(_)) => Exit::failure(e).report(),
    }
}

/// `print!` for the tools: a [`Result`]`<(), `[`StdoutError`]`>` instead of a panic.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::output::write(format_args!($($arg)*))
    };
}

/// `println!` for the tools: a [`Result`]`<(), `[`StdoutError`]`>` instead of a panic.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::output::write(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::output::write(format_args!("{}\n", format_args!($($arg)*)))
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::EXIT_FAILURE;

    #[test]
    fn a_broken_pipe_is_closed_and_other_errors_fail() {
        assert!(matches!(
            StdoutError::from(io::Error::from(io::ErrorKind::BrokenPipe)),
            StdoutError::Closed
        ));
        assert!(matches!(
            StdoutError::from(io::Error::from_raw_os_error(libc::ENOSPC)),
            StdoutError::Failed(_)
        ));
        assert_eq!(
            exit_code(Err(StdoutError::Closed), ExitCode::SUCCESS),
            ExitCode::SUCCESS
        );
        assert_eq!(
            exit_code(
                Err(StdoutError::Failed(io::Error::from_raw_os_error(libc::EIO))),
                ExitCode::SUCCESS
            ),
            ExitCode::from(EXIT_FAILURE)
        );
        assert_eq!(exit_code(Ok(()), ExitCode::from(2)), ExitCode::from(2));
    }
}
