//! `pipebot record`: record live topics to an MCAP file (issue 8).

use std::path::Path;
use std::process::ExitCode;

/// Arguments of `pipebot record`.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {}

/// Runs `pipebot record`.
pub fn main(_config: Option<&Path>, _args: &RecordArgs) -> ExitCode {
    eprintln!("pipebot: record is not built yet");
    ExitCode::from(crate::EXIT_FAILURE)
}
