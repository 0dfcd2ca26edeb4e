//! Scale figures for the default network and a generated 5 km main with 500
//! fittings, side by side: route load + check + localizer set-up (wall time and the process's
//! peak RSS, each route in a fresh process of this binary, so that one route's peak does not
//! hide the other's), the plant and navigator set-up of a lockstep mission, and the lockstep
//! speed (simulated / wall time) over a stretch of mission.
//!
//! `cargo run --release -p pipebot-lockstep --example scale [-- SECONDS]` (default 600 s of
//! simulated mission per route; the default network's mission ends at B sooner). The lockstep
//! figure runs on `long-visible`, the same size with every fitting in the rangefinder's view:
//! generated routes with blind fittings still fail early. Internal modes: `setup ROUTE`, `lockstep ROUTE SECONDS`, with
//! ROUTE `default`, `long`, `long-visible` or either with `:SEED`; `write-long PATH` writes the generated route's map.
#![allow(missing_docs)]

use std::process::{Command, ExitCode};
use std::time::Instant;

use pipebot_config::Config;
use pipebot_localizer::ParticleFilter;
use pipebot_lockstep::{MissionOptions, MissionSim};
use pipebot_plant::sim_params;
use pipebot_route::RouteMap;

#[path = "../../../services/localizer/benches/common/scale_route.rs"]
mod scale_route;
use scale_route::Fittings;

/// The generated main: seed, fittings, length (m).
const LONG: (u64, usize, f64) = (19, 500, 5000.0);

/// The route's map text: `default`, `long` (the generated main) or `long:SEED` (the same
/// size from another seed).
fn route_text(which: &str) -> Option<String> {
    match which.split_once(':') {
        None if which == "default" => {
            Some(include_str!("../../../deploy/routes/default.toml").to_owned())
        }
        None if which == "long" => Some(scale_route::scale_route_toml(
            LONG.0,
            LONG.1,
            LONG.2,
            Fittings::Mixed,
        )),
        None if which == "long-visible" => Some(scale_route::scale_route_toml(
            LONG.0,
            LONG.1,
            LONG.2,
            Fittings::Visible,
        )),
        Some((kind @ ("long" | "long-visible"), seed)) => {
            let seed = seed.parse().ok()?;
            let kinds = if kind == "long" {
                Fittings::Mixed
            } else {
                Fittings::Visible
            };
            Some(scale_route::scale_route_toml(seed, LONG.1, LONG.2, kinds))
        }
        _ => None,
    }
}

/// A `/proc/self/status` field, kB.
fn status_kb(key: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn setup(which: &str) -> ExitCode {
    let Some(text) = route_text(which) else {
        eprintln!(
            "scale: unknown route {which:?} (default, long, long-visible, or either with :SEED)"
        );
        return ExitCode::from(2);
    };
    let config = Config::default();
    let hwm_before = status_kb("VmHWM:").unwrap_or(0);
    let t0 = Instant::now();
    let route = match RouteMap::from_toml_str(&text, which) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("scale: {e}");
            return ExitCode::from(2);
        }
    };
    let t_load = t0.elapsed();
    let (total, fittings) = (route.total_length_m(), route.configuration_count());
    let f = ParticleFilter::new(
        route,
        &config.localizer,
        pipebot_plant::sensors::HCSR04_HALF_ANGLE_DEG.to_radians(),
        config.sonar.max_range_m,
    );
    let t_all = t0.elapsed();
    let (step, entries) = f.table_size();
    std::hint::black_box(&f);
    let hwm = status_kb("VmHWM:").unwrap_or(0);
    let rss = status_kb("VmRSS:").unwrap_or(0);
    println!(
        "setup {which}: {total:.1} m, {fittings} fittings, {} particles; load+check {:.1} ms, \
         +localizer {:.1} ms; table {entries} points at {:.2} mm; peak RSS {} kB (before {} kB), \
         RSS after {} kB",
        config.localizer.particles,
        t_load.as_secs_f64() * 1e3,
        t_all.as_secs_f64() * 1e3,
        step * 1e3,
        hwm,
        hwm_before,
        rss
    );
    ExitCode::SUCCESS
}

fn lockstep(which: &str, seconds: f64) -> ExitCode {
    let Some(text) = route_text(which) else {
        eprintln!(
            "scale: unknown route {which:?} (default, long, long-visible, or either with :SEED)"
        );
        return ExitCode::from(2);
    };
    let route = RouteMap::from_toml_str(&text, which).expect("checked by setup");
    let mut config = Config::default();
    config.sim.seed = 1;
    config.localizer.seed = 1;
    let t0 = Instant::now();
    let params = sim_params(&config, route);
    let mut sim = MissionSim::new(&config, params);
    let t_new = t0.elapsed();
    let t1 = Instant::now();
    let summary = sim.run(
        &MissionOptions {
            max_s: seconds,
            max_dwell_s: 1.0,
            ..MissionOptions::default()
        },
        |_| {},
    );
    let wall = t1.elapsed().as_secs_f64();
    // Stop errors against the truth: the coarser grid of a long route must not show here.
    let worst = |seen: bool| {
        summary
            .stops
            .iter()
            .filter(|s| s.wall_seen == seen)
            .map(|s| s.position_error_m.abs())
            .fold(0.0f64, f64::max)
            * 1e3
    };
    let simulated = sim.cl.time_s();
    println!(
        "lockstep {which}: set-up (plant, localizer, navigator) {:.1} ms; {simulated:.1} s \
         simulated in {wall:.2} s wall: {:.0}x real time; {:.1} m travelled, {} stops (worst \
         {:.1} mm wall in view, {:.1} mm blind), {}; peak RSS {} kB",
        t_new.as_secs_f64() * 1e3,
        simulated / wall,
        summary.distance_m,
        summary.stops.len(),
        worst(true),
        worst(false),
        summary.final_state,
        status_kb("VmHWM:").unwrap_or(0)
    );
    ExitCode::SUCCESS
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.iter().map(String::as_str).collect::<Vec<_>>()[..] {
        ["setup", which] => setup(which),
        ["lockstep", which, seconds] => match seconds.parse::<f64>() {
            Ok(s) if s > 0.0 && s.is_finite() => lockstep(which, s),
            _ => {
                eprintln!("scale: SECONDS must be a positive number, got {seconds:?}");
                ExitCode::from(2)
            }
        },
        ["write-long", path] => match std::fs::write(path, route_text("long").unwrap()) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("scale: {path}: {e}");
                ExitCode::from(2)
            }
        },
        [] | [_] => {
            let seconds = args.first().map_or("600", String::as_str);
            let exe = std::env::current_exe().expect("own path");
            for (mode, which) in [
                ("setup", "default"),
                ("setup", "long"),
                ("setup", "long-visible"),
                ("lockstep", "default"),
                ("lockstep", "long-visible"),
            ] {
                {
                    let mut cmd = Command::new(&exe);
                    cmd.arg(mode).arg(which);
                    if mode == "lockstep" {
                        cmd.arg(seconds);
                    }
                    match cmd.status() {
                        Ok(s) if s.success() => {}
                        other => {
                            eprintln!("scale: {mode} {which}: {other:?}");
                            return ExitCode::from(1);
                        }
                    }
                }
            }
            ExitCode::SUCCESS
        }
        _ => {
            eprintln!(
                "usage: scale [SECONDS] | setup ROUTE | lockstep ROUTE SECONDS | write-long PATH"
            );
            ExitCode::from(2)
        }
    }
}
