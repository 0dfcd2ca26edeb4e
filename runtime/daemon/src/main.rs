//! `pipebotd`: the daemon the robot's systemd unit starts. The same daemon runs under
//! `pipebot run`; this binary links nothing else (no simulator, no tools).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use pipebot_daemon::exit::Exit;
use pipebot_daemon::run::{RunRequest, load_config, load_route, run};

/// The pipebot daemon: every component as a supervised thread (or only some of them).
#[derive(Debug, Parser)]
#[command(name = "pipebotd", version, about)]
struct Args {
    /// Configuration file (default: $PIPEBOT_CONFIG, else /etc/pipebot/pipebot.toml if it
    /// exists, else the compiled-in defaults).
    #[arg(long, short, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Comma-separated components to run in this process (others may run elsewhere on the
    /// same bus), e.g. `--only health`.
    #[arg(long, value_name = "COMPONENTS")]
    only: Option<String>,
    /// Record every topic to the MCAP file FILE (the `recorder` component, whatever
    /// `recorder.enabled` says; rotated as `[recorder]` says).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
}

fn main() -> ExitCode {
    pipebot_daemon::exit::finish(daemon(Args::parse()))
}

fn daemon(args: Args) -> Result<ExitCode, Exit> {
    let loaded = load_config(args.config.as_deref())?;
    let route = load_route(&loaded)?;
    let request = RunRequest {
        loaded,
        route,
        only: args.only,
        record: args.record,
    };
    run(request, None)
}
