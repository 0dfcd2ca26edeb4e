//! `pipebot schema`: message layouts for other languages (issue 8).

use std::path::Path;
use std::process::ExitCode;

/// Arguments of `pipebot schema`.
#[derive(Debug, clap::Args)]
pub struct SchemaArgs {}

/// Runs `pipebot schema`.
pub fn main(_config: Option<&Path>, _args: &SchemaArgs) -> ExitCode {
    eprintln!("pipebot: schema is not built yet");
    ExitCode::from(crate::EXIT_FAILURE)
}
