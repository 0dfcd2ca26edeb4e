//! `pipebot mission …`: start, pause, resume or abort the robot's mission, or show its status,
//! by asking the navigator of a running daemon over the bus ([`pipebot_bus::MISSION_SERVICE`]).
//!
//! `start ROUTE` checks the route map here first, within the route crate's limits (a regular
//! file of at most 1 MiB and 2000 segments; a file that does not parse or breaks a limit is
//! refused with its one-line error and nothing is sent); the daemon reads it again itself, off
//! its navigation thread, and checks it against the robot. Its answer comes once the route is
//! loaded and the localizer set up on it (milliseconds for a short route, seconds for one of
//! a thousand segments), hence start's longer default timeout.
//!
//! Exit codes: 0 carried out, 1 refused by the daemon or no daemon answering, 2 usage or
//! configuration error.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Subcommand};
use pipebot_bus::MISSION_SERVICE;
use pipebot_msgs::{
    FixedStr, MissionAction, MissionReply, MissionRequest, MissionState, MissionStatus, source,
};

use pipebot_daemon::exit::Exit;
use pipebot_daemon::logging;

/// Highest mission speed accepted on the command line, m/s (as `pipebot plan`).
const MAX_SPEED_M_S: f64 = 3.0;
/// Default wait for the daemon's answer, s.
const DEFAULT_TIMEOUT_S: f64 = 2.0;
/// Default wait for the answer to `start`, s: the daemon answers once it has read the route
/// and set the localizer up on it, 13 s for a map of 2000 segments on an x86 laptop core
/// (a robot's ARM board is slower); a short route answers in milliseconds.
const START_TIMEOUT_S: f64 = 60.0;

/// `pipebot mission …`.
#[derive(Debug, Args)]
pub struct MissionArgs {
    /// How long to wait for the daemon's answer, s [default: 2, for start 60].
    #[arg(long, global = true, value_name = "S")]
    pub timeout: Option<f64>,
    /// What to ask for.
    #[command(subcommand)]
    pub command: MissionCommand,
}

/// The mission requests.
#[derive(Debug, Subcommand)]
pub enum MissionCommand {
    /// Start a mission along a route map (checked here, then by the daemon against the robot).
    Start {
        /// Route map file (made absolute before it is sent: the daemon reads it itself).
        route: PathBuf,
        /// Mission speed along straights, m/s (default: the daemon's mission.speed_m_s).
        #[arg(long, value_name = "M/S")]
        speed: Option<f64>,
    },
    /// Stop stabilised where the robot is, keeping the mission.
    Pause,
    /// Go on after a pause.
    Resume,
    /// End the mission, stopped stabilised.
    Abort,
    /// Show the mission's state, position on the route, times and detail.
    Status {
        /// One JSON object (the MissionStatus fields) instead of the text.
        #[arg(long)]
        json: bool,
    },
}

impl MissionCommand {
    fn action(&self) -> MissionAction {
        match self {
            MissionCommand::Start { .. } => MissionAction::Start,
            MissionCommand::Pause => MissionAction::Pause,
            MissionCommand::Resume => MissionAction::Resume,
            MissionCommand::Abort => MissionAction::Abort,
            MissionCommand::Status { .. } => MissionAction::Status,
        }
    }

    fn verb(&self) -> &'static str {
        match self {
            MissionCommand::Start { .. } => "start",
            MissionCommand::Pause => "pause",
            MissionCommand::Resume => "resume",
            MissionCommand::Abort => "abort",
            MissionCommand::Status { .. } => "status",
        }
    }
}

/// Runs `pipebot mission …` with the configuration `config` (as `--config`).
pub fn main(config: Option<&Path>, args: &MissionArgs) -> Result<ExitCode, Exit> {
    logging::init_tool();
    let request = build_request(&args.command).map_err(Exit::Usage)?;
    let timeout = args.timeout.unwrap_or(match args.command {
        MissionCommand::Start { .. } => START_TIMEOUT_S,
        _ => DEFAULT_TIMEOUT_S,
    });
    crate::daemon_rpc::check_timeout(timeout)?;
    // A start's long wait is for a daemon that is there; with none on the bus (yet) the call
    // gives up as soon as for the other commands.
    let reply = crate::daemon_rpc::call::<MissionRequest, MissionReply>(
        config,
        "pipebot-mission",
        MISSION_SERVICE,
        request,
        timeout,
        DEFAULT_TIMEOUT_S,
    )?;
    print_reply(&args.command, request.route_path.as_str(), &reply)
}

/// A refusal as the operator reads it: the daemon names a route-map problem without the
/// path (`route map:12:1: …`, `route map: cannot read …`: its reply carries 104 bytes, the
/// path up to 240), and the path it was sent is put back in, giving the same line as the
/// local check.
pub fn refusal_text(message: &str, route_path: &str) -> String {
    match message.strip_prefix("route map") {
        Some(rest) if rest.starts_with(':') && !route_path.is_empty() => {
            format!("route map: {route_path}{rest}")
        }
        _ => message.to_owned(),
    }
}

/// The request `command` sends; for `start`, after loading its route map. The error is the
/// one-line usage message (exit 2).
pub fn build_request(command: &MissionCommand) -> Result<MissionRequest, String> {
    let mut request = MissionRequest {
        action: command.action().into(),
        ..Default::default()
    };
    request.header.source = source::id(source::TOOL, 0);
    if let MissionCommand::Start { route, speed } = command {
        if let Some(v) = *speed {
            if !(v.is_finite() && v > 0.0 && v <= MAX_SPEED_M_S) {
                return Err(format!(
                    "--speed {v} is out of range, expected 0 < M/S <= {MAX_SPEED_M_S}"
                ));
            }
            request.speed_m_s = v;
        }
        pipebot_route::RouteMap::load(route).map_err(|e| format!("route map: {e}"))?;
        let absolute = std::fs::canonicalize(route)
            .or_else(|_| std::path::absolute(route))
            .map_err(|e| format!("route map {}: {e}", route.display()))?;
        let text = absolute.to_str().ok_or_else(|| {
            format!(
                "route map {}: the path is not UTF-8 and cannot be sent to the daemon",
                absolute.display()
            )
        })?;
        let capacity = core::mem::size_of_val(&request.route_path);
        if text.len() > capacity {
            return Err(format!(
                "route map {text}: the path is {} bytes, a mission request carries at most \
                 {capacity}; move or link the file to a shorter path",
                text.len()
            ));
        }
        request.route_path = FixedStr::new(text);
    }
    Ok(request)
}

fn print_reply(
    command: &MissionCommand,
    route_path: &str,
    reply: &MissionReply,
) -> Result<ExitCode, Exit> {
    let verb = command.verb();
    let message = reply.message.as_str();
    if reply.accepted == 0 {
        let why = if message.is_empty() {
            "no reason given".to_owned()
        } else {
            refusal_text(message, route_path)
        };
        return Err(Exit::failure(format_args!("mission {verb} refused: {why}")));
    }
    let printed = match command {
        MissionCommand::Status { json: true } => {
            let line = serde_json::to_string(&reply.status).map_err(|e| {
                Exit::failure(format_args!("mission status: cannot write JSON: {e}"))
            })?;
            crate::outln!("{line}")
        }
        MissionCommand::Status { json: false } => (|| {
            if !message.is_empty() {
                crate::outln!("{message}")?;
            }
            crate::output::text(&status_text(&reply.status))
        })(),
        _ => (|| {
            if message.is_empty() {
                crate::outln!("mission {verb}: accepted")?;
            } else {
                crate::outln!("mission {verb}: accepted: {message}")?;
            }
            crate::outln!("{}", status_line(&reply.status))
        })(),
    };
    Ok(crate::output::exit_code(printed, ExitCode::SUCCESS))
}

fn state_name(status: &MissionStatus) -> String {
    match status.state.get() {
        Some(s) => s.name().to_owned(),
        None => format!("unknown state {}", status.state.0),
    }
}

/// Whether the mission is over (or none ran): no ETA then.
fn finished(status: &MissionStatus) -> bool {
    matches!(
        status.state.get(),
        None | Some(
            MissionState::Idle
                | MissionState::Completed
                | MissionState::Failed
                | MissionState::Aborted
        )
    )
}

/// "2/5" for the configuration CT₂ of five, "B" past the last one, "-" with none.
fn configuration(status: &MissionStatus) -> String {
    let (i, n) = (status.config_index, status.config_count);
    if i == u32::MAX {
        format!("-/{n}")
    } else if i >= n {
        format!("B (all {n} passed)")
    } else {
        format!("{}/{n}", i + 1)
    }
}

/// "42 s", "4 min 12 s", "1 h 02 min"; "-" when not a time.
fn duration(seconds: f64) -> String {
    if !seconds.is_finite() || seconds < 0.0 {
        return "-".to_owned();
    }
    let s = seconds.round() as u64;
    if s < 60 {
        format!("{seconds:.1} s")
    } else if s < 3600 {
        format!("{} min {:02} s", s / 60, s % 60)
    } else {
        format!("{} h {:02} min", s / 3600, (s % 3600) / 60)
    }
}

fn eta(status: &MissionStatus) -> String {
    if finished(status) || status.eta_s <= 0.0 {
        "-".to_owned()
    } else {
        duration(status.eta_s)
    }
}

/// The status in one line, after an accepted command.
pub fn status_line(status: &MissionStatus) -> String {
    format!(
        "mission {}: {}, configuration {}, {:.1} % ({:.2} m of {:.2} m), ETA {}",
        status.mission_id,
        state_name(status),
        configuration(status),
        status.progress * 100.0,
        status.arc_length_m,
        status.route_length_m,
        eta(status)
    )
}

/// The status as `pipebot mission status` prints it: one field per line.
pub fn status_text(status: &MissionStatus) -> String {
    let mut out = String::new();
    let mut line = |key: &str, value: String| out.push_str(&format!("{key:<14} {value}\n"));
    let mission = if status.mission_id == 0 {
        "none yet".to_owned()
    } else {
        status.mission_id.to_string()
    };
    line("mission", mission);
    line("state", state_name(status));
    line("configuration", configuration(status));
    line("progress", format!("{:.1} %", status.progress * 100.0));
    line(
        "arc length",
        format!(
            "{:.2} m of {:.2} m",
            status.arc_length_m, status.route_length_m
        ),
    );
    line("elapsed", duration(status.elapsed_s));
    line("ETA", eta(status));
    line("stops done", status.stops_done.to_string());
    let detail = status.detail.as_str();
    line(
        "detail",
        if detail.is_empty() {
            "-".to_owned()
        } else {
            detail.to_owned()
        },
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_msgs::MissionStateCode;

    fn travelling() -> MissionStatus {
        MissionStatus {
            arc_length_m: 12.345,
            route_length_m: 31.6,
            elapsed_s: 252.4,
            eta_s: 61.0,
            progress: 0.3906,
            mission_id: 3,
            config_index: 1,
            config_count: 5,
            stops_done: 1,
            state: MissionStateCode::from(MissionState::Travelling),
            detail: FixedStr::new("towards tee at 12.80 m"),
            ..Default::default()
        }
    }

    #[test]
    fn status_text_shows_every_field_readably() {
        let text = status_text(&travelling());
        assert_eq!(
            text,
            "mission        3\n\
             state          Travelling\n\
             configuration  2/5\n\
             progress       39.1 %\n\
             arc length     12.35 m of 31.60 m\n\
             elapsed        4 min 12 s\n\
             ETA            1 min 01 s\n\
             stops done     1\n\
             detail         towards tee at 12.80 m\n"
        );
    }

    #[test]
    fn configuration_and_eta_edge_cases() {
        let mut s = travelling();
        s.config_index = 5;
        assert_eq!(configuration(&s), "B (all 5 passed)");
        s.config_index = u32::MAX;
        assert_eq!(configuration(&s), "-/5");
        s.state = MissionStateCode::from(MissionState::Completed);
        assert_eq!(eta(&s), "-");
        s.state = MissionStateCode(200);
        assert_eq!(state_name(&s), "unknown state 200");
        assert_eq!(duration(3.0 * 3600.0 + 125.0), "3 h 02 min");
        assert_eq!(duration(f64::NAN), "-");
    }

    #[test]
    fn requests_other_than_start_carry_no_route() {
        let r = build_request(&MissionCommand::Abort).unwrap();
        assert_eq!(r.action.get(), Some(MissionAction::Abort));
        assert!(r.route_path.is_empty());
        assert_eq!(r.speed_m_s, 0.0);
        let err = build_request(&MissionCommand::Start {
            route: PathBuf::from("/nonexistent/route.toml"),
            speed: Some(9.0),
        })
        .unwrap_err();
        assert!(err.contains("--speed 9"), "{err}");
    }

    #[test]
    fn a_route_refusal_gets_its_path_back() {
        assert_eq!(
            refusal_text(
                "route map:6003:1: segment[2000]: too many segments",
                "/srv/routes/main.toml"
            ),
            "route map: /srv/routes/main.toml:6003:1: segment[2000]: too many segments"
        );
        assert_eq!(
            refusal_text(
                "route map: cannot read route map: it is a FIFO, not a regular file",
                "/r.toml"
            ),
            "route map: /r.toml: cannot read route map: it is a FIFO, not a regular file"
        );
        let busy = "a mission is already Travelling: abort it first";
        assert_eq!(refusal_text(busy, "/r.toml"), busy);
    }

    #[test]
    fn start_checks_the_route_limits_before_sending() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("route.toml");
        assert!(
            std::process::Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .unwrap()
                .success()
        );
        let start = |route: &Path| {
            build_request(&MissionCommand::Start {
                route: route.to_path_buf(),
                speed: None,
            })
        };
        assert_eq!(
            start(&fifo).unwrap_err(),
            format!(
                "route map: {}: cannot read route map: it is a FIFO, not a regular file",
                fifo.display()
            )
        );
        let huge = dir.path().join("huge.toml");
        std::fs::File::create(&huge)
            .unwrap()
            .set_len(pipebot_route::MAX_ROUTE_BYTES + 1)
            .unwrap();
        assert_eq!(
            start(&huge).unwrap_err(),
            format!(
                "route map: {}: route map too large: 1048577 bytes; at most 1048576 bytes \
                 (1 MiB) are accepted",
                huge.display()
            )
        );
    }
}
