//! `pipebot plot`: PNG plots of a recording (issue 8).

use std::path::Path;
use std::process::ExitCode;

/// Arguments of `pipebot plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {}

/// Runs `pipebot plot`.
pub fn main(_config: Option<&Path>, _args: &PlotArgs) -> ExitCode {
    eprintln!("pipebot: plot is not built yet");
    ExitCode::from(crate::EXIT_FAILURE)
}
