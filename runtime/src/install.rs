//! `pipebot install-service`: lays down the systemd units, user, udev rule (issue 9).

use std::path::Path;
use std::process::ExitCode;

/// Arguments of `pipebot install-service`.
#[derive(Debug, clap::Args)]
pub struct InstallArgs {}

/// Runs `pipebot install-service`.
pub fn main(_config: Option<&Path>, _args: &InstallArgs) -> ExitCode {
    eprintln!("pipebot: install-service is not built yet");
    ExitCode::from(crate::EXIT_FAILURE)
}
