//! `pipebot top`: the live terminal view of a running daemon (issue 8).

use std::path::Path;
use std::process::ExitCode;

/// Arguments of `pipebot top`.
#[derive(Debug, clap::Args)]
pub struct TopArgs {}

/// Runs `pipebot top`.
pub fn main(_config: Option<&Path>, _args: &TopArgs) -> ExitCode {
    eprintln!("pipebot: top is not built yet");
    ExitCode::from(crate::EXIT_FAILURE)
}
