//! The `pipebot` command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::{Parser, Subcommand};
use pipebot_config::{Config, Loaded};

use pipebot_daemon::exit::Exit;
use pipebot_daemon::run::{RunRequest, load_config, load_route};
use pipebot_daemon::{bus_options, logging};

use crate::tools;

/// Onboard runtime of the pipebot in-pipe inspection robot.
#[derive(Debug, Parser)]
#[command(name = "pipebot", version, about, propagate_version = true)]
pub struct Cli {
    /// Configuration file (default: $PIPEBOT_CONFIG, else /etc/pipebot/pipebot.toml if it
    /// exists, else the compiled-in defaults).
    #[arg(long, short, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the daemon: every component as a supervised thread (or only some of them).
    Run {
        /// Comma-separated components to run in this process (others may run elsewhere on
        /// the same bus), e.g. `--only health`.
        #[arg(long, value_name = "COMPONENTS")]
        only: Option<String>,
        /// Start a virtual MCU (with its plant) in this process and run the configured (or the
        /// built-in default) network's mission against it; prints the robot's state once a
        /// second and a summary at the end; exits 0 when the robot reached B.
        #[arg(long)]
        sim: bool,
        /// With --sim: the simulated world's seed (noise, map error; `sim.seed`), 0 to
        /// 2⁶³−1: what a TOML integer holds, so a recording's configuration stays readable.
        #[arg(long, value_name = "N", requires = "sim",
              value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
        seed: Option<u64>,
        /// With --sim: the route map of the simulated network (and the mission's).
        #[arg(long, value_name = "FILE", requires = "sim")]
        network: Option<PathBuf>,
        /// With --sim: write the mission summary as JSON to FILE.
        #[arg(long, value_name = "FILE", requires = "sim")]
        summary_json: Option<PathBuf>,
        /// Record every topic to the MCAP file FILE (the `recorder` component, whatever
        /// `recorder.enabled` says; rotated as `[recorder]` says); e.g. for `pipebot plot`.
        #[arg(long, value_name = "FILE")]
        record: Option<PathBuf>,
        /// Serve the topics live to Foxglove on `foxglove.address` (sets `foxglove.enabled`
        /// for this run; with --only, name `foxglove` there); read-only.
        #[arg(long)]
        foxglove: bool,
    },
    /// Start the virtual MCU alone and print its serial port, for the daemon or any serial
    /// tool to attach to; runs until Ctrl-C.
    Sim {
        /// Route map whose pipe the plant drives in (today: the distance to the first wall
        /// the rangefinder would see; the physical simulator will use the whole network).
        #[arg(long, value_name = "FILE")]
        network: Option<PathBuf>,
        /// Also make this path a symlink to the pty (as a udev rule names the real MCU).
        #[arg(long, value_name = "PATH")]
        link: Option<PathBuf>,
    },
    /// Check the wiring and the IMU mounting before first use (the daemon must be stopped):
    /// pulses each motor, measures gyro bias and gravity at rest, writes the calibration file.
    Calibrate {
        /// Calibrate against a virtual MCU instead of the configured port.
        #[arg(long)]
        sim: bool,
        /// Where to write the result (default: `calibration.file` of the configuration,
        /// else ./calibration.toml).
        #[arg(long, short, value_name = "FILE")]
        output: Option<PathBuf>,
    },
    /// Estimate drag, wheel force, current, power, mission time and the inspection distance
    /// one battery charge allows, per segment of a route and in total.
    Plan {
        /// Route map (default: a straight pipe as long as one charge goes).
        route: Option<PathBuf>,
        /// Mission speed along the pipe, m/s.
        #[arg(long, default_value_t = 0.5, value_name = "M/S")]
        speed: f64,
        /// Flow speed for every segment, m/s, signed: + along the robot's travel, − against
        /// it (the paper's worst case: --flow=-0.7); default: each segment's own.
        #[arg(long, allow_negative_numbers = true, value_name = "M/S")]
        flow: Option<f64>,
        /// Pipe diameter for every segment, m (default: each segment's own; 14 in without a
        /// route).
        #[arg(long, value_name = "M")]
        diameter: Option<f64>,
        /// Battery capacity, Ah (default: battery.capacity_ah).
        #[arg(long, value_name = "AH")]
        battery_ah: Option<f64>,
        /// Draw of the electronics, W (default: battery.electronics_w; 0 reproduces the
        /// paper, which leaves it out).
        #[arg(long, value_name = "W")]
        electronics_w: Option<f64>,
        /// One JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Run many lockstep missions over generated networks and seeds, in parallel, and print
    /// the share reaching B, every failure with its seed, the stop errors and the filter's
    /// consistency (docs/campaigns.md); exits 0 when every mission reached B.
    Campaign(crate::campaign::CampaignArgs),
    /// Run many real-time missions (`run --sim --seed K`, each on a bus of its own), J at a
    /// time, and print how many reached B and kept their position, keeping each failure's
    /// recording; exits 0 when all did.
    Soak(crate::soak::SoakArgs),
    /// Print the controller's gains and how they were designed, or simulate its step response.
    #[command(subcommand)]
    Tune(TuneCommand),
    /// Make route maps from other sources: `route import-epanet NET.inp --from A --to B`.
    #[command(subcommand)]
    Route(crate::route_cmd::RouteCommand),
    /// Load and validate a configuration and print the effective result.
    CheckConfig {
        /// The file to check (default: as for --config).
        file: Option<PathBuf>,
    },
    /// Start, pause, resume or abort the mission, or show its status (asks the daemon's
    /// navigator over the bus).
    Mission(crate::mission::MissionArgs),
    /// List, read, calibrate or clear the water-quality probes (asks the daemon's probe
    /// service over the bus; calibrate at the launch tube, no mission under way).
    Probe(crate::probe::ProbeArgs),
    /// List pipebot's topics on the bus with their publisher and subscriber counts.
    List,
    /// Print live samples of a topic (polls; attaching costs the publisher nothing).
    Echo {
        /// Topic, e.g. pipebot/imu.
        topic: String,
        /// One JSON object per line instead of the debug format.
        #[arg(long)]
        json: bool,
        /// Stop after this many samples.
        #[arg(long, short = 'n', value_name = "N")]
        count: Option<u64>,
        /// Polling period, ms.
        #[arg(long, default_value_t = 10, value_name = "MS")]
        poll_ms: u64,
    },
    /// Record live topics to an MCAP file (Foxglove-readable), until Ctrl-C.
    Record(crate::record::RecordArgs),
    /// Publish a recording back on the bus under its own prefix (never on the live topics).
    Replay(crate::replay::ReplayArgs),
    /// Re-simulate a recording's localizer in lockstep and compare its poses (exit 1: diverged).
    Resim(crate::resim::ResimArgs),
    /// Live terminal view of a running daemon: topics, link, safety, controller, pose, mission.
    Top(crate::top::TopArgs),
    /// PNG plots of a recording: attitude, wheel speeds, speed, range, pose, phase.
    Plot(crate::plot::PlotArgs),
    /// The inspection report of recordings: one self-contained HTML page (mission, route,
    /// measurements by position, plots, alarms and faults, calibration), optionally CSV and
    /// GeoJSON of the measurements.
    Report(crate::report::ReportArgs),
    /// Message layouts for other languages (`--python`: ctypes structures for iceoryx2).
    Schema(crate::schema::SchemaArgs),
    /// Install the systemd units, the `pipebot` user, the udev rule and the default config.
    InstallService(crate::install::InstallArgs),
    /// Measure a topic's rate and jitter from the samples' own time stamps.
    Hz {
        /// Topic, e.g. pipebot/imu.
        topic: String,
        /// Samples per estimate.
        #[arg(long, default_value_t = 200, value_name = "N")]
        window: usize,
        /// Stop after this many seconds.
        #[arg(long, value_name = "S")]
        duration: Option<f64>,
    },
}

/// `pipebot tune …`.
#[derive(Debug, Subcommand)]
pub enum TuneCommand {
    /// The phase-1 stabiliser: A, B (appendix B), Q, R, the continuous-time K and the
    /// discrete K the loop uses at control.rate_hz.
    Lqr {
        /// Pipe inner diameter, m (default 14 in).
        #[arg(long, default_value_t = 0.3556, value_name = "M")]
        diameter: f64,
        /// Diagonal of Q (φ, φ̇, ψ, ψ̇); the paper's design problem is 200,10,200,10.
        #[arg(long, value_name = "Q1,Q2,Q3,Q4", value_delimiter = ',')]
        q: Option<Vec<f64>>,
        /// Diagonal of R (wheel torques 1–3); the paper's is 1,1,1.
        #[arg(long, value_name = "R1,R2,R3", value_delimiter = ',')]
        r: Option<Vec<f64>>,
        /// One JSON object (keys A, B, Q, R, K, K_discrete, dt).
        #[arg(long)]
        json: bool,
    },
    /// The gains in use from the configuration: the discrete LQR gain at the diameter, the
    /// loop rate, the torque limit, the speed and hold PIDs, the acceleration limit and the
    /// steering parameters.
    Gains(crate::tune::GainsArgs),
    /// A closed-loop step response in lockstep simulation (the robot's filter and controller
    /// around the physical plant, its mismatch on): settling times, overshoot, steady-state
    /// speed error, peak torque and voltage, saturation.
    Step(crate::tune::StepArgs),
}

fn tune(loaded: &Loaded, cmd: &TuneCommand) -> Result<ExitCode, Exit> {
    let report = |r: Result<String, crate::tune::TuneError>| {
        let text = r?;
        Ok(crate::output::exit_code(
            crate::output::text(&text),
            ExitCode::SUCCESS,
        ))
    };
    match cmd {
        TuneCommand::Gains(args) => {
            let route = load_route(loaded)?;
            let d = args
                .diameter
                .unwrap_or_else(|| crate::tune::default_diameter(route.as_ref()));
            report(crate::tune::gains(&loaded.config, d).map(|g| {
                if args.json {
                    format!("{}\n", g.to_json())
                } else {
                    g.to_text()
                }
            }))
        }
        TuneCommand::Step(args) => {
            let route = load_route(loaded)?;
            report(
                crate::tune::StepOptions::from_args(&loaded.config, route.as_ref(), args)
                    .and_then(|o| crate::tune::step_response(&loaded.config, &o))
                    .map(|s| {
                        if args.json {
                            format!("{}\n", s.to_json())
                        } else {
                            s.to_text()
                        }
                    }),
            )
        }
        TuneCommand::Lqr {
            diameter,
            q,
            r,
            json,
        } => {
            let defaults = pipebot_controller::lqr::LqrWeights::default();
            let q: [f64; 4] = match q.as_deref() {
                None => defaults.q,
                Some(&[a, b, c, d]) => [a, b, c, d],
                Some(v) => {
                    return Err(Exit::usage(format_args!(
                        "--q: expected 4 comma-separated weights (φ, φ̇, ψ, ψ̇), got {}",
                        v.len()
                    )));
                }
            };
            let r: [f64; 3] = match r.as_deref() {
                None => defaults.r,
                Some(&[a, b, c]) => [a, b, c],
                Some(v) => {
                    return Err(Exit::usage(format_args!(
                        "--r: expected 3 comma-separated weights (wheels 1–3), got {}",
                        v.len()
                    )));
                }
            };
            check_lqr_args(&loaded.config, *diameter, &q, &r).map_err(Exit::usage)?;
            let dt = 1.0 / loaded.config.control.rate_hz;
            let report =
                pipebot_controller::lqr::tune_lqr(&loaded.config.robot, *diameter, q, r, dt)
                    .map_err(|e| Exit::usage(format_args!("tune lqr: {e}")))?;
            let printed = if *json {
                crate::outln!("{}", report.to_json())
            } else {
                crate::out!("{report}")
            };
            Ok(crate::output::exit_code(printed, ExitCode::SUCCESS))
        }
    }
}

/// The largest LQR weight `tune lqr` takes (Q and R alike): ten thousand times the paper's
/// largest (200); the design is in ratios, and beyond this the Riccati solution loses its
/// digits.
pub const MAX_LQR_WEIGHT: f64 = 1e6;

/// Checks `tune lqr`'s numbers: the diameter within the robot's pipe range, every weight
/// finite, positive and at most [`MAX_LQR_WEIGHT`].
fn check_lqr_args(
    config: &Config,
    diameter: f64,
    q: &[f64; 4],
    r: &[f64; 3],
) -> Result<(), String> {
    let (lo, hi) = (
        config.robot.min_pipe_diameter_m,
        config.robot.max_pipe_diameter_m,
    );
    if !(diameter.is_finite() && (lo..=hi).contains(&diameter)) {
        return Err(format!(
            "--diameter {diameter:?} is out of range, expected {lo} to {hi} m \
             (robot.min_pipe_diameter_m to robot.max_pipe_diameter_m)"
        ));
    }
    for (flag, weights) in [("--q", &q[..]), ("--r", &r[..])] {
        for (i, &w) in weights.iter().enumerate() {
            if !(w.is_finite() && w > 0.0 && w <= MAX_LQR_WEIGHT) {
                return Err(format!(
                    "{flag}: weight {} = {w:?} is out of range: must be positive and at most \
                     {MAX_LQR_WEIGHT}",
                    i + 1
                ));
            }
        }
    }
    Ok(())
}

/// The ranges of `echo`'s and `hz`'s numbers.
fn check_tool_args(cmd: &Command) -> Result<(), String> {
    match *cmd {
        Command::Echo { count, poll_ms, .. } => {
            if count == Some(0) {
                return Err("--count 0: expected at least 1 sample".into());
            }
            if !(1..=tools::MAX_POLL_MS).contains(&poll_ms) {
                return Err(format!(
                    "--poll-ms {poll_ms}: expected 1 to {} ms",
                    tools::MAX_POLL_MS
                ));
            }
        }
        Command::Hz {
            window, duration, ..
        } => {
            if !(2..=tools::MAX_HZ_WINDOW).contains(&window) {
                return Err(format!(
                    "--window {window}: expected 2 to {} samples",
                    tools::MAX_HZ_WINDOW
                ));
            }
            if let Some(d) = duration
                && !(d.is_finite()
                    && (tools::MIN_HZ_DURATION_S..=tools::MAX_HZ_DURATION_S).contains(&d))
            {
                return Err(format!(
                    "--duration {d:?}: expected {} to {} s",
                    tools::MIN_HZ_DURATION_S,
                    tools::MAX_HZ_DURATION_S
                ));
            }
        }
        _ => {}
    }
    Ok(())
}

/// Entry point of the executable: the verb's exit code, or its error reported (the one place
/// an error of a verb becomes an exit code).
pub fn main() -> ExitCode {
    pipebot_daemon::exit::finish(verb(Cli::parse()))
}

/// Runs the verb `cli` names.
fn verb(cli: Cli) -> Result<ExitCode, Exit> {
    check_tool_args(&cli.command).map_err(Exit::usage)?;
    match cli.command {
        Command::CheckConfig { ref file } => {
            let file = file.clone().or(cli.config.clone());
            let l = load_config(file.as_deref())?;
            let route = load_route(&l)?;
            // What `run` would warn about (or refuse under systemd), said before it runs.
            for key in l.bench_only_keys() {
                eprintln!("pipebot: warning: {}", key.warning());
            }
            let printed = (|| {
                match &l.file {
                    Some(f) => crate::outln!("# effective configuration from {}", f.display())?,
                    None => crate::outln!("# effective configuration: compiled-in defaults")?,
                }
                if let (Some(path), Some(r)) = (l.route_map_path(), &route) {
                    crate::outln!(
                        "# route map {}: \"{}\", {} configurations, {:.2} m",
                        path.display(),
                        r.name(),
                        r.configuration_count(),
                        r.total_length_m()
                    )?;
                }
                crate::output::text(&l.config.to_toml())
            })();
            Ok(crate::output::exit_code(printed, ExitCode::SUCCESS))
        }
        Command::Run {
            ref only,
            sim,
            seed,
            ref network,
            ref summary_json,
            ref record,
            foxglove,
        } => {
            let mut loaded = load_config(cli.config.as_deref())?;
            let route = load_route(&loaded)?;
            if foxglove {
                loaded.config.foxglove.enabled = true;
            }
            if let Some(seed) = seed {
                loaded.config.sim.seed = seed;
            }
            let request = RunRequest {
                loaded,
                route,
                only: only.clone(),
                record: record.clone(),
            };
            if !sim {
                return pipebot_daemon::run::run(request, None);
            }
            // The simulated robot is given the map of the network it is in.
            let network = sim_network(network.as_deref(), &request.loaded)?;
            let mut world = crate::simrun::SimWorld::new(network, summary_json.clone());
            pipebot_daemon::run::run(request, Some(&mut world))
        }
        Command::Sim {
            ref network,
            ref link,
        } => {
            let loaded = load_config(cli.config.as_deref())?;
            sim(loaded, network.as_deref(), link.as_deref())
        }
        Command::Calibrate { sim, ref output } => {
            let loaded = load_config(cli.config.as_deref())?;
            calibrate(loaded, sim, output.as_deref())
        }
        Command::Plan {
            ref route,
            speed,
            flow,
            diameter,
            battery_ah,
            electronics_w,
            json,
        } => {
            let loaded = load_config(cli.config.as_deref())?;
            let mut params = pipebot_plant::PlanParams::from_config(&loaded.config);
            params.speed_m_s = speed;
            params.flow_m_s = flow;
            params.diameter_m = diameter;
            params.battery_ah = battery_ah;
            params.electronics_w = electronics_w;
            for (name, v, lo, hi) in [
                ("--speed", Some(speed), 0.01, 3.0),
                ("--flow", flow, -5.0, 5.0),
                ("--diameter", diameter, 0.2286, 0.508),
                ("--battery-ah", battery_ah, 0.01, 1000.0),
                ("--electronics-w", electronics_w, 0.0, 500.0),
            ] {
                if let Some(v) = v
                    && !(lo..=hi).contains(&v)
                {
                    return Err(Exit::usage(format_args!(
                        "{name} {v} is out of range, expected {lo} to {hi}"
                    )));
                }
            }
            let report = match route {
                Some(path) => {
                    let map = pipebot_route::RouteMap::load(path)
                        .map_err(|e| Exit::usage(format_args!("route map: {e}")))?;
                    pipebot_plant::plan(&map, &params)
                }
                None => pipebot_plant::plan_uniform(None, &params),
            };
            if let Some(why) = plan_not_finite(&report) {
                return Err(Exit::usage(format_args!("plan: not finite: {why}")));
            }
            let printed = if json {
                crate::outln!("{}", report.to_json())
            } else {
                crate::out!("{report}")
            };
            Ok(crate::output::exit_code(printed, ExitCode::SUCCESS))
        }
        Command::Tune(ref cmd) => {
            let loaded = load_config(cli.config.as_deref())?;
            tune(&loaded, cmd)
        }
        Command::Campaign(ref args) => crate::campaign::main(cli.config.as_deref(), args),
        Command::Soak(ref args) => crate::soak::main(cli.config.as_deref(), args),
        Command::Route(ref cmd) => crate::route_cmd::main(cli.config.as_deref(), cmd),
        Command::Mission(ref args) => crate::mission::main(cli.config.as_deref(), args),
        Command::Probe(ref args) => crate::probe::main(cli.config.as_deref(), args),
        Command::Record(ref args) => crate::record::main(cli.config.as_deref(), args),
        Command::Replay(ref args) => crate::replay::main(cli.config.as_deref(), args),
        Command::Resim(ref args) => crate::resim::main(cli.config.as_deref(), args),
        Command::Top(ref args) => crate::top::main(cli.config.as_deref(), args),
        Command::Plot(ref args) => crate::plot::main(cli.config.as_deref(), args),
        Command::Report(ref args) => crate::report::main(cli.config.as_deref(), args),
        Command::Schema(ref args) => crate::schema::main(cli.config.as_deref(), args),
        Command::InstallService(ref args) => crate::install::main(cli.config.as_deref(), args),
        Command::List => with_tool_bus(cli.config.as_deref(), "pipebot-list", tools::list),
        Command::Echo {
            ref topic,
            json,
            count,
            poll_ms,
        } => with_tool_bus(cli.config.as_deref(), "pipebot-echo", |bus| {
            tools::echo(bus, topic, json, count, poll_ms)
        }),
        Command::Hz {
            ref topic,
            window,
            duration,
        } => with_tool_bus(cli.config.as_deref(), "pipebot-hz", |bus| {
            tools::hz(bus, topic, window, duration)
        }),
    }
}

/// The first value of a plan that is not finite, by key path (`segments[0].drag_n is not
/// finite`); `None` when every number is finite or unbounded on purpose. serde_json writes
/// NaN and ±inf as null, and a plan has no optional field, so each null is one. The one
/// infinity the planner makes on purpose is one charge divided by no current (a segment, or
/// the whole route, that draws nothing from the battery: downhill with `--electronics-w 0`):
/// its range and endurance are unbounded, printed as such, and null in `--json`.
fn plan_not_finite(report: &pipebot_plant::PlanReport) -> Option<String> {
    fn nulls(v: &serde_json::Value, path: &str, out: &mut Vec<String>) {
        let key = |k: &str| {
            if path.is_empty() {
                k.to_owned()
            } else {
                format!("{path}.{k}")
            }
        };
        match v {
            serde_json::Value::Null => out.push(path.to_owned()),
            serde_json::Value::Array(a) => {
                for (i, v) in a.iter().enumerate() {
                    nulls(v, &format!("{path}[{i}]"), out);
                }
            }
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    nulls(v, &key(k), out);
                }
            }
            _ => {}
        }
    }
    let Ok(value) = serde_json::to_value(report) else {
        return Some("the plan cannot be checked".to_owned());
    };
    let mut found = Vec::new();
    nulls(&value, "", &mut found);
    let unbounded = |path: &str| -> bool {
        let infinite = |x: f64| x == f64::INFINITY;
        if let Some(rest) = path.strip_prefix("segments[") {
            let Some((i, field)) = rest.split_once("].") else {
                return false;
            };
            let Some(s) = i.parse::<usize>().ok().and_then(|i| report.segments.get(i)) else {
                return false;
            };
            field == "inspection_distance_m"
                && s.battery_current_a <= 0.0
                && infinite(s.inspection_distance_m)
        } else {
            (path == "endurance_s" && infinite(report.endurance_s))
                || (path == "inspection_distance_m"
                    && report.charge_ah <= 0.0
                    && infinite(report.inspection_distance_m))
        }
    };
    let path = found.into_iter().find(|p| !unbounded(p))?;
    Some(format!("{path} is not finite for these inputs"))
}

/// Loads the configuration (its error is a usage error, exit code 2), opens the bus as the
/// tool `name` and runs `f` on it.
fn with_tool_bus(
    config: Option<&std::path::Path>,
    name: &str,
    f: impl FnOnce(&pipebot_bus::Bus) -> Result<(), tools::ToolError>,
) -> Result<ExitCode, Exit> {
    logging::init_tool();
    let loaded = load_config(config)?;
    let mut opts = bus_options(&loaded.config, name);
    // Tools may run as another user; cleaning up is the daemon's job.
    opts.cleanup_dead_nodes = false;
    let bus = pipebot_bus::Bus::open(&opts).map_err(Exit::failure)?;
    match f(&bus) {
        Ok(()) => Ok(ExitCode::SUCCESS),
        Err(tools::ToolError::Usage(m)) => Err(Exit::Usage(m)),
        Err(tools::ToolError::Bus(e)) => Err(Exit::failure(e)),
        Err(tools::ToolError::Stdout(e)) => Ok(crate::output::exit_code(Err(e), ExitCode::SUCCESS)),
    }
}

/// The default network of `pipebot run --sim` when the configuration names no route map.
const DEFAULT_NETWORK: &str = include_str!("../../deploy/routes/default.toml");

/// What the virtual MCU's plant is.
pub(crate) enum SimPlant {
    /// The physical plant driving through this network.
    Physical(pipebot_route::RouteMap),
    /// The simple plant with its wheels free, as on a bench stand (calibration).
    Bench,
}

/// Starts the virtual MCU described by `config` with `plant` behind it.
pub(crate) fn spawn_vmcu(
    config: &Config,
    link: Option<&std::path::Path>,
    plant: SimPlant,
) -> Result<pipebot_vmcu::VirtualMcu, Exit> {
    let mut vcfg = pipebot_vmcu::VmcuConfig::from_config(config);
    vcfg.link_path = link.map(std::path::Path::to_path_buf);
    // A real IMU is never noise-free (and the driver rightly flags constant readings as
    // frozen), so the simulated robot gets the BMI160's datasheet noise.
    let plant: Box<dyn pipebot_vmcu::Plant> = match plant {
        SimPlant::Physical(route) => {
            // Noise, IMU bias, sonar dropouts and a true network whose straights differ from
            // the map by a few per cent (real maps are inaccurate), all from one seed.
            Box::new(pipebot_plant::PhysicalPlant::new(
                pipebot_plant::sim_params(config, route),
            ))
        }
        SimPlant::Bench => {
            let mut params = pipebot_vmcu::SimplePlantParams::from_config(config);
            params.imu_noise = Some(pipebot_vmcu::ImuNoise::bmi160(0x5EED));
            Box::new(pipebot_vmcu::SimplePlant::new(params))
        }
    };
    pipebot_vmcu::VirtualMcu::spawn(vcfg, plant)
        .map_err(|e| Exit::failure(format_args!("cannot start the virtual MCU: {e}")))
}

/// The network the simulator drives: the given route map, else the configured one, else the
/// built-in default.
fn sim_network(
    explicit: Option<&std::path::Path>,
    loaded: &Loaded,
) -> Result<pipebot_route::RouteMap, Exit> {
    let path = explicit
        .map(std::path::Path::to_path_buf)
        .or_else(|| loaded.route_map_path());
    let result = match &path {
        Some(p) => pipebot_route::RouteMap::load(p),
        None => pipebot_route::RouteMap::from_toml_str(DEFAULT_NETWORK, "built-in default network"),
    };
    result.map_err(|e| Exit::usage(format_args!("route map: {e}")))
}

fn calibrate(
    loaded: Loaded,
    sim: bool,
    output: Option<&std::path::Path>,
) -> Result<ExitCode, Exit> {
    logging::init(&loaded.config.log);
    let out = output.map(std::path::Path::to_path_buf).unwrap_or_else(|| {
        let f = &loaded.config.calibration.file;
        if f.as_os_str().is_empty() {
            PathBuf::from("calibration.toml")
        } else if f.is_absolute() {
            f.clone()
        } else {
            loaded
                .file
                .as_deref()
                .and_then(std::path::Path::parent)
                .unwrap_or(std::path::Path::new(""))
                .join(f)
        }
    });
    // Measure raw directions: no corrections of a previous calibration applied.
    let mut config = loaded.config.clone();
    let yaw = config.imu.mounting_rpy_deg[2];
    config.motor.polarity = [1; 3];
    config.motor.encoder_polarity = [1; 3];
    config.motor.wiring_fault = [false; 3];
    config.imu.mounting_rpy_deg = [0.0; 3];
    config.imu.fast_offset_compensation = false;
    // Calibration runs with the wheels free (robot on a stand): in a pipe every wheel would
    // roll along with the one being driven.
    let _vmcu = if sim {
        let v = spawn_vmcu(&config, None, SimPlant::Bench)?;
        config.link.port = v.port_path().display().to_string();
        Some(v)
    } else {
        None
    };
    // It drives the motors and publishes the sensors: never beside a live daemon.
    let opts = bus_options(&config, "pipebot-calibrate");
    if let Some(m) = pipebot_bus::live_daemon_refusal(&opts, "calibration").map_err(Exit::usage)? {
        return Err(Exit::usage(format_args!("{m}; stop the daemon first")));
    }
    let bus = pipebot_bus::Bus::open(&opts).map_err(Exit::failure)?;
    let mut node = pipebot_node::McuNode::new(&bus, &config).map_err(Exit::failure)?;
    // The products are the calibration file and the exit code: what is printed is for a
    // person watching, and a closed stdout (or a full disk behind it) must not stop the
    // measurement or the motors' test half-way.
    let _ = crate::outln!(
        "calibrating on {} (keep the robot upright and at rest; its wheels will turn briefly)",
        config.link.port
    );
    let result =
        crate::calibrate::measure(&mut node, &bus, &crate::calibrate::Options::default(), yaw);
    let cal = result.map_err(|e| Exit::failure(format_args!("calibration failed: {e}")))?;
    let when = format!(
        "unix time {}",
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs())
    );
    std::fs::write(&out, cal.to_toml(&when))
        .map_err(|e| Exit::failure(format_args!("cannot write {}: {e}", out.display())))?;
    let _ = crate::outln!(
        "motor polarity {:?}; IMU mounting roll {:.2}°, pitch {:.2}°; gyro bias [{:.4}, {:.4}, {:.4}] rad/s",
        cal.polarity,
        cal.mounting_rpy_deg[0],
        cal.mounting_rpy_deg[1],
        cal.gyro_bias_rad_s[0],
        cal.gyro_bias_rad_s[1],
        cal.gyro_bias_rad_s[2]
    );
    for (i, f) in cal.faults.iter().enumerate() {
        if let Some(f) = f {
            let _ = crate::outln!("WIRING FAULT motor {}: {f}", i + 1);
        }
    }
    let _ = crate::outln!("written to {}", out.display());
    if cal.ok() {
        Ok(ExitCode::SUCCESS)
    } else {
        Err(Exit::failure(
            "wiring faults found: the motor driver will refuse to arm until they are fixed and calibration is rerun",
        ))
    }
}

fn sim(
    loaded: Loaded,
    network: Option<&std::path::Path>,
    link: Option<&std::path::Path>,
) -> Result<ExitCode, Exit> {
    logging::init(&loaded.config.log);
    let route = sim_network(network, &loaded)?;
    let name = route.name().to_owned();
    let vmcu = spawn_vmcu(&loaded.config, link, SimPlant::Physical(route))?;
    // The virtual MCU is the product and runs until Ctrl-C whoever reads these lines.
    let _ = crate::outln!(
        "virtual MCU on {} (network \"{name}\")",
        vmcu.port_path().display()
    );
    if let Some(l) = vmcu.link_path() {
        let _ = crate::outln!("  (symlink {})", l.display());
    }
    let _ = crate::outln!(
        "attach with: PIPEBOT__LINK__PORT={} pipebot run",
        vmcu.link_path().unwrap_or(&vmcu.port_path()).display()
    );
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    vmcu.run_until(&stop);
    Ok(ExitCode::SUCCESS)
}
