//! `pipebot replay`: publish a recording back on the bus under its own prefix (issue 8).

use std::path::Path;
use std::process::ExitCode;

/// Arguments of `pipebot replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {}

/// Runs `pipebot replay`.
pub fn main(_config: Option<&Path>, _args: &ReplayArgs) -> ExitCode {
    eprintln!("pipebot: replay is not built yet");
    ExitCode::from(crate::EXIT_FAILURE)
}
