//! `pipebot route …`: route maps from other sources (today: a utility's EPANET model).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use pipebot_route::epanet::{self, ImportOptions};

use pipebot_daemon::exit::Exit;

/// `pipebot route …`.
#[derive(Debug, Subcommand)]
pub enum RouteCommand {
    /// Write the route map from node A to node B of an EPANET network model (.inp): the
    /// shortest path by length through pipes the robot fits, with straights, bends and tees
    /// from the model's lengths, elevations and plan geometry.
    ImportEpanet(ImportEpanetArgs),
}

/// `pipebot route import-epanet NET.inp --from NODE --to NODE`.
#[derive(Debug, Args)]
pub struct ImportEpanetArgs {
    /// The EPANET input file (at most 16 MiB).
    pub inp: PathBuf,
    /// Node ID of the insertion point A.
    #[arg(long, value_name = "NODE")]
    pub from: String,
    /// Node ID of the extraction point B.
    #[arg(long, value_name = "NODE")]
    pub to: String,
    /// Where to write the route map (default: standard output).
    #[arg(long, short, value_name = "ROUTE.toml")]
    pub output: Option<PathBuf>,
    /// Flows per pipe, CSV `pipe_id,flow` in the model's flow units (+ from node 1 to node 2,
    /// as EPANET reports them); pipes not listed get 0 m/s.
    #[arg(long, value_name = "FILE")]
    pub flows: Option<PathBuf>,
    /// Bend centreline radius, pipe diameters (the model has none); never below what the
    /// robot passes.
    #[arg(long, default_value_t = epanet::DEFAULT_BEND_RADIUS_D, value_name = "D")]
    pub bend_radius_d: f64,
    /// Deflections (plan and slope) smaller than this are pipe joints, not bends, degrees.
    #[arg(long, default_value_t = epanet::DEFAULT_MIN_BEND_DEG, value_name = "DEG")]
    pub min_bend_deg: f64,
    /// The route's name (default: the model's title and the two nodes).
    #[arg(long, value_name = "TEXT")]
    pub name: Option<String>,
    /// An end cap this far beyond B, m (default: the pipe goes on beyond B).
    #[arg(long, value_name = "M")]
    pub end_cap_m: Option<f64>,
    /// The coordinate reference system of the model's `[COORDINATES]` (e.g. EPSG:2227),
    /// written as the route's `crs` beside the plan coordinates (the .inp does not name it).
    #[arg(long, value_name = "NAME")]
    pub crs: Option<String>,
}

/// Runs `pipebot route …`: 0 when written, 2 for bad input or a path the robot cannot travel.
pub fn main(config: Option<&std::path::Path>, cmd: &RouteCommand) -> Result<ExitCode, Exit> {
    match cmd {
        RouteCommand::ImportEpanet(args) => import(config, args),
    }
}

fn import(config: Option<&std::path::Path>, args: &ImportEpanetArgs) -> Result<ExitCode, Exit> {
    let file = pipebot_config::find_config_file(config);
    let loaded = pipebot_config::Config::load(file.as_deref()).map_err(Exit::usage)?;
    if let Some(c) = args.end_cap_m
        && !(0.0..=pipebot_route::MAX_CAP_AFTER_M).contains(&c)
    {
        return Err(Exit::usage(format_args!(
            "--end-cap-m {c}: expected 0 to {} m",
            pipebot_route::MAX_CAP_AFTER_M
        )));
    }
    let robot = &loaded.config.robot;
    let min_radius = |d: f64| pipebot_navigator::min_bend_radius_m(robot, d);
    let mut opts = ImportOptions::new(&args.from, &args.to);
    opts.min_diameter_m = robot.min_pipe_diameter_m;
    opts.max_diameter_m = robot.max_pipe_diameter_m;
    opts.bend_radius_d = args.bend_radius_d;
    opts.min_bend_radius_m = Some(&min_radius);
    opts.min_bend_deg = args.min_bend_deg;
    opts.name = args.name.clone();
    opts.end_cap_m = args.end_cap_m;
    opts.crs = args.crs.clone();
    if let Some(path) = &args.flows {
        let text =
            epanet::read_bounded(path).map_err(|e| Exit::usage(format_args!("--flows: {e}")))?;
        opts.flows = Some((path.display().to_string(), text));
    }
    let imported = epanet::import_epanet_file(&args.inp, &opts)
        .map_err(|e| Exit::usage(format_args!("route import-epanet: {e}")))?;
    // The navigator's own check, as `mission start` will make it.
    pipebot_navigator::check_route(robot, &imported.map).map_err(|e| {
        Exit::usage(format_args!(
            "route import-epanet: the robot cannot travel this route: {e}"
        ))
    })?;
    for w in &imported.warnings {
        eprintln!("pipebot: warning: {w}");
    }
    eprintln!(
        "pipebot: route from node {} to node {}: {} links, {:.2} m of pipe, {} configurations, \
         {:.2} m along the centreline",
        args.from,
        args.to,
        imported.pipes.len(),
        imported.pipe_length_m,
        imported.map.configuration_count(),
        imported.map.total_length_m()
    );
    match &args.output {
        Some(path) => {
            std::fs::write(path, &imported.toml)
                .map_err(|e| Exit::failure(format_args!("cannot write {}: {e}", path.display())))?;
            Ok(ExitCode::SUCCESS)
        }
        None => {
            let printed = crate::output::text(&imported.toml);
            Ok(crate::output::exit_code(printed, ExitCode::SUCCESS))
        }
    }
}
