//! A campaign mission's trace, for finding out why a seed fails: prints the generated world's
//! map and where its fittings truly are, then every 0.1 s of simulated time the navigator's
//! phase, the true and estimated arc length, the estimate's error on the map and σ, the
//! localizer's state, the plant's true ψ and φ (relative to the true pipe's local axis)
//! beside the attitude filter's (relative to the start pipe's frame: lockstep never turns the
//! filter's frame, the controller keeps its own), the controller's turn progress and its φ, ψ
//! errors, the learnt gyro bias's error, and the navigator's status line; then the mission's
//! final state.
//!
//! `cargo run --release -p pipebot-lockstep --example trace -- SEED [SPEED_M_S]` runs mission
//! SEED as `pipebot campaign --seed SEED` does (same world, speed, seeds, dwell and limit);
//! `PIPEBOT__SECTION__KEY=value` in the environment overrides a configuration default.
#![allow(missing_docs)]

use std::process::ExitCode;

use pipebot_config::Config;
use pipebot_lockstep::campaign::{CampaignOptions, mission_speed_m_s, time_limit_s};
use pipebot_lockstep::{MissionOptions, MissionSim, worlds};

/// A range (m) or "-" for none.
fn fmt_range(r: Option<f64>) -> String {
    r.map_or_else(|| "-".to_owned(), |r| format!("{r:.3}"))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(seed) = args.first().and_then(|s| s.parse::<u64>().ok()) else {
        eprintln!("usage: trace SEED [SPEED_M_S] (SEED a whole number)");
        return ExitCode::from(2);
    };
    let mut opts = CampaignOptions::default();
    if let Some(v) = args.get(1) {
        match v.parse::<f64>() {
            Ok(v) if v > 0.0 && v <= 3.0 => opts.speed_m_s = Some(v),
            _ => {
                eprintln!("trace: SPEED_M_S {v:?} is not a speed in (0, 3] m/s");
                return ExitCode::from(2);
            }
        }
    }
    let speed = mission_speed_m_s(seed, &opts);
    let world = worlds::generate_within(seed, &opts.limits);
    println!("{}", world.toml);
    // The defaults with the process's `PIPEBOT__…` overrides, e.g. `PIPEBOT__ATTITUDE__KI=0`.
    let mut config = match Config::load(None) {
        Ok(loaded) => loaded.config,
        Err(e) => {
            eprintln!("trace: {e}");
            return ExitCode::from(2);
        }
    };
    config.sim.seed = seed;
    config.localizer.seed = seed;
    config.mission.speed_m_s = speed;
    let mission = MissionOptions {
        max_s: time_limit_s(
            world.route.total_length_m(),
            world.route.configuration_count(),
            speed,
        ),
        max_dwell_s: opts.max_dwell_s,
        ..MissionOptions::default()
    };
    let mut sim = MissionSim::new(&config, pipebot_plant::sim_params(&config, world.route));
    // Where each configuration is on the map and on the true network (the straights' lengths
    // are off by up to 9 %): a fitting is steered where the estimate puts the map's.
    let plant = sim.cl.plant();
    for (m, t) in plant
        .map_route()
        .configurations()
        .zip(plant.true_route().configurations())
    {
        println!(
            "{}: map {:.3}–{:.3} m, true {:.3}–{:.3} m",
            m.label(),
            m.segment.start_m,
            m.segment.end_m,
            t.segment.start_m,
            t.segment.end_m
        );
    }
    let mut next = 0.0;
    let summary = sim.run(&mission, |s| {
        let t = s.cl.time_s();
        if t < next {
            return;
        }
        next = t + 0.1;
        let truth = s.cl.plant().state();
        let est = s.cl.filter.last();
        let c = s.cl.controller.status();
        // The learnt gyro bias against the plant's, mrad/s: a yaw drift the estimate cannot see.
        let bias_err = (s.cl.filter.gyro_bias() - nalgebra::Vector3::from(s.cl.plant().imu_bias().1)) * 1e3;
        println!(
            "t {t:8.2} {:<9} s {:8.3} est {:8.3} err {:+.3} σ {:.3} {:?}  ψ true {:+.3} est {:+.3}  φ true {:+.3} est {:+.3}  turn {:.2}/{:.2} ({}) turns {} errs φ {:+.3} ψ {:+.3}  bias err {:+.2} {:+.2} {:+.2} mrad/s{} [{}] r {} map@truth {} map@est {}",
            format!("{:?}", s.cl.nav.phase.get()),
            truth.s_m,
            s.pose().arc_length_m,
            s.pose().arc_length_m - pipebot_lockstep::map_truth_m(s.cl.plant()),
            s.pose().std_m,
            s.localizer.state(),
            truth.psi_rad,
            est.psi_rad,
            truth.phi_rad,
            est.phi_rad,
            c.turn_reached_rad,
            c.turn_target_rad,
            c.turn_status,
            c.frame_turns,
            c.phi_err_rad,
            c.psi_err_rad,
            bias_err.x,
            bias_err.y,
            bias_err.z,
            if s.cl.filter.is_stationary() { " rest" } else { "" },
            s.nav.status().detail.as_str(),
            fmt_range(s.cl.plant().range_truth_m()),
            fmt_range(s.localizer.table_range_m(pipebot_lockstep::map_truth_m(s.cl.plant()))),
            fmt_range(s.localizer.table_range_m(s.pose().arc_length_m)),
        );
    });
    println!("final: {}", summary.final_state);
    ExitCode::SUCCESS
}
