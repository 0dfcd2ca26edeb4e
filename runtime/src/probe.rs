//! `pipebot probe …`: list, read, calibrate or clear the water-quality probes (the EZO
//! circuits) by asking the probe service of a running daemon over the bus
//! ([`pipebot_bus::PROBE_SERVICE`]), which forwards to the real-time node and keeps the
//! calibration record on the robot (docs/probes.md, "Calibration").
//!
//! The words are checked here first, by the probe service's own rules
//! ([`pipebot_probes::points`]): an unknown probe, a point the circuit does not have, a missing,
//! non-numeric or out-of-range standard is one line naming the argument, exit 2, and nothing
//! is sent. Exit codes: 0 carried out, 1 refused or failed (the service's message says why) or
//! no daemon answering, 2 usage or configuration error.

use std::path::Path;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use pipebot_bus::PROBE_SERVICE;
use pipebot_daemon::exit::Exit;
use pipebot_daemon::logging;
use pipebot_msgs::{
    CalPoint, PROBE_ALL, ProbeAction, ProbeReply, ProbeRequest, Quantity, QuantityCode, source,
};
use pipebot_probes::points;

/// Default wait for the daemon's answer, s: the service gives the node
/// [`pipebot_probes::NODE_TIMEOUT`] (12 s) and then answers itself.
const DEFAULT_TIMEOUT_S: f64 = 15.0;
/// With no probe service on the bus the call gives up after this, s (as `pipebot mission`).
const NO_SERVER_TIMEOUT_S: f64 = 2.0;

/// `pipebot probe …`.
#[derive(Debug, Args)]
#[command(after_help = points_help())]
pub struct ProbeArgs {
    /// How long to wait for the daemon's answer, s [default: 15].
    #[arg(long, global = true, value_name = "S")]
    pub timeout: Option<f64>,
    /// What to ask for.
    #[command(subcommand)]
    pub command: ProbeCommand,
}

/// The probe requests.
#[derive(Debug, Subcommand)]
pub enum ProbeCommand {
    /// The fitted probes: each circuit's state and calibration points, with the date and age
    /// of its calibration from the record on the robot.
    List,
    /// One reading of every fitted probe, or of PROBE.
    Read {
        /// ph, orp, ec, do or rtd (default: all of them).
        probe: Option<String>,
    },
    /// Calibrate PROBE at POINT with the standard's VALUE, the robot in its launch tube (refused
    /// while a mission is under way); the date goes into the record on the robot.
    #[command(after_help = points_help())]
    Calibrate {
        /// ph, orp, ec, do or rtd.
        probe: Option<String>,
        /// The calibration point (below); for a one-point calibration (orp, rtd, ec one-point)
        /// the standard's value itself: `orp 225`.
        #[arg(allow_negative_numbers = true)]
        point: Option<String>,
        /// The standard's value: pH, µS/cm, mV or °C (none for ec dry, do atmospheric, do zero).
        #[arg(allow_negative_numbers = true)]
        value: Option<String>,
    },
    /// Clear PROBE's calibration, on the circuit and in the record.
    Clear {
        /// ph, orp, ec, do or rtd.
        probe: Option<String>,
    },
}

impl ProbeCommand {
    fn verb(&self) -> &'static str {
        match self {
            ProbeCommand::List => "list",
            ProbeCommand::Read { .. } => "read",
            ProbeCommand::Calibrate { .. } => "calibrate",
            ProbeCommand::Clear { .. } => "clear",
        }
    }
}

/// What each point means, per circuit, as the help shows it.
pub fn points_help() -> String {
    let mut out =
        String::from("Calibration points (pipebot probe calibrate PROBE POINT [VALUE]):\n");
    for q in points::PROBES {
        for p in points::points_of(q) {
            let typed = match p {
                CalPoint::Single => format!("{} VALUE", q.key()),
                p if points::takes_value(*p) => {
                    format!("{} {} VALUE", q.key(), points::point_key(*p))
                }
                p => format!("{} {}", q.key(), points::point_key(*p)),
            };
            out.push_str(&format!("  {typed:<18} {}\n", points::point_meaning(q, *p)));
        }
    }
    out.push_str(
        "Examples: ph mid 7.00, ph low 4.00, ph high 10.00; ec dry, then ec 12880 (one point) or \
         ec low 12880 and ec high 80000; do atmospheric, do zero; orp 225; rtd 100.0.\n\
         Ranges: pH 0-14, EC above 0 µS/cm, ORP -1019.9 to 1019.9 mV, RTD -126 to 1254 °C.",
    );
    out
}

/// The probe named by the argument `word`; the error names it.
fn probe_arg(word: &str) -> Result<Quantity, String> {
    points::probe(word).ok_or_else(|| {
        format!(
            "PROBE {word:?}: not a probe; expected one of {}",
            points::probe_keys()
        )
    })
}

/// The request `command` sends; the error is the one-line usage message (exit 2).
pub fn build_request(command: &ProbeCommand) -> Result<ProbeRequest, String> {
    let missing_probe = || format!("PROBE: missing; expected one of {}", points::probe_keys());
    let (action, quantity, point, value): (ProbeAction, QuantityCode, CalPoint, f64) = match command
    {
        ProbeCommand::List => (ProbeAction::List, PROBE_ALL, CalPoint::Mid, 0.0),
        ProbeCommand::Read { probe: None } => (ProbeAction::Read, PROBE_ALL, CalPoint::Mid, 0.0),
        ProbeCommand::Read { probe: Some(p) } => {
            (ProbeAction::Read, probe_arg(p)?.into(), CalPoint::Mid, 0.0)
        }
        ProbeCommand::Clear { probe } => {
            let p = probe.as_deref().ok_or_else(missing_probe)?;
            (
                ProbeAction::ClearCalibration,
                probe_arg(p)?.into(),
                CalPoint::Mid,
                0.0,
            )
        }
        ProbeCommand::Calibrate {
            probe,
            point,
            value,
        } => {
            let probe = probe.as_deref().ok_or_else(missing_probe)?;
            let q = probe_arg(probe)?;
            let point = point.as_deref().ok_or_else(|| {
                format!(
                    "POINT: missing; {}'s points: {}",
                    q.key(),
                    points::point_list(q)
                )
            })?;
            let (q, p, v) = points::parse_calibration(probe, point, value.as_deref())?;
            (ProbeAction::Calibrate, q.into(), p, v)
        }
    };
    let mut request = ProbeRequest {
        request_id: pipebot_bus::monotonic_ns(),
        value,
        action: action.into(),
        quantity,
        point: point.into(),
        ..Default::default()
    };
    request.header.source = source::id(source::TOOL, 0);
    Ok(request)
}

/// Runs `pipebot probe …` with the configuration `config` (as `--config`).
pub fn main(config: Option<&Path>, args: &ProbeArgs) -> Result<ExitCode, Exit> {
    logging::init_tool();
    let request = build_request(&args.command).map_err(Exit::Usage)?;
    let timeout = args.timeout.unwrap_or(DEFAULT_TIMEOUT_S);
    crate::daemon_rpc::check_timeout(timeout)?;
    let reply = crate::daemon_rpc::call::<ProbeRequest, ProbeReply>(
        config,
        "pipebot-probe",
        PROBE_SERVICE,
        request,
        timeout,
        NO_SERVER_TIMEOUT_S,
    )?;
    print_reply(&args.command, &request, &reply)
}

fn print_reply(
    command: &ProbeCommand,
    request: &ProbeRequest,
    reply: &ProbeReply,
) -> Result<ExitCode, Exit> {
    let verb = command.verb();
    if reply.request_id != request.request_id {
        return Err(Exit::failure(format_args!(
            "probe {verb}: the probe service answered request {} instead of {}",
            reply.request_id, request.request_id
        )));
    }
    let message = reply.message.as_str();
    if reply.accepted != 1 {
        let why = if message.is_empty() {
            "refused, no reason given"
        } else {
            message
        };
        // One line: a list's lines joined.
        return Err(Exit::failure(format_args!(
            "probe {verb}: {}",
            why.lines().collect::<Vec<_>>().join("; ")
        )));
    }
    let printed = if message.is_empty() {
        crate::outln!("probe {verb}: done")
    } else {
        crate::output::text(&format!("{message}\n"))
    };
    Ok(crate::output::exit_code(printed, ExitCode::SUCCESS))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calibrate(probe: Option<&str>, point: Option<&str>, value: Option<&str>) -> ProbeCommand {
        ProbeCommand::Calibrate {
            probe: probe.map(str::to_owned),
            point: point.map(str::to_owned),
            value: value.map(str::to_owned),
        }
    }

    #[test]
    fn requests_carry_the_probe_point_and_standard() {
        let r = build_request(&calibrate(Some("ec"), Some("low"), Some("12880"))).unwrap();
        assert_eq!(r.action.get(), Some(ProbeAction::Calibrate));
        assert_eq!(r.quantity.get(), Some(Quantity::Conductivity));
        assert_eq!(r.point.get(), Some(CalPoint::Low));
        assert_eq!(r.value, 12880.0);
        assert_eq!(r.header.source, source::id(source::TOOL, 0));
        let r = build_request(&ProbeCommand::List).unwrap();
        assert_eq!(r.quantity, PROBE_ALL);
        let r = build_request(&ProbeCommand::Read { probe: None }).unwrap();
        assert_eq!(r.quantity, PROBE_ALL);
        let r = build_request(&ProbeCommand::Read {
            probe: Some("do".into()),
        })
        .unwrap();
        assert_eq!(r.quantity.get(), Some(Quantity::DissolvedOxygen));
        let r = build_request(&ProbeCommand::Clear {
            probe: Some("rtd".into()),
        })
        .unwrap();
        assert_eq!(r.action.get(), Some(ProbeAction::ClearCalibration));
    }

    #[test]
    fn missing_words_name_the_argument() {
        assert_eq!(
            build_request(&calibrate(None, None, None)).unwrap_err(),
            "PROBE: missing; expected one of rtd, ph, orp, ec, do"
        );
        assert_eq!(
            build_request(&calibrate(Some("ph"), None, None)).unwrap_err(),
            "POINT: missing; ph's points: mid, low, high"
        );
        assert!(
            build_request(&ProbeCommand::Clear { probe: None })
                .unwrap_err()
                .starts_with("PROBE: missing")
        );
        assert!(
            build_request(&ProbeCommand::Read {
                probe: Some("pressure".into())
            })
            .unwrap_err()
            .starts_with("PROBE \"pressure\": not a probe")
        );
    }

    #[test]
    fn the_help_names_every_point_of_every_circuit() {
        let help = points_help();
        for q in points::PROBES {
            for p in points::points_of(q) {
                assert!(help.contains(points::point_meaning(q, *p)), "{q:?} {p:?}");
            }
        }
        assert!(help.contains("ph mid VALUE"));
        assert!(help.contains("ec dry "));
        assert!(help.contains("orp VALUE"));
    }
}
