//! Whole missions in lockstep: the robot's controller, localizer and navigator
//! against the physical plant driving a true network whose straights are off the map.

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim, MissionSummary};
use pipebot_plant::{MapPerturbation, sim_params};
use pipebot_route::RouteMap;

fn default_network() -> RouteMap {
    RouteMap::from_toml_str(
        include_str!("../../../deploy/routes/default.toml"),
        "deploy/routes/default.toml",
    )
    .expect("the default network parses")
}

/// A mission at `speed` m/s on the default network, world `seed`, the map's straights off by
/// up to ±5 % (σ 2.5 %, at most 2σ), dwells capped at 1 s.
fn mission(seed: u64, speed: f64) -> MissionSummary {
    let mut config = Config::default();
    config.sim.seed = seed;
    config.mission.speed_m_s = speed;
    config.localizer.seed = seed;
    let mut params = sim_params(&config, default_network());
    params.perturbation = Some(MapPerturbation {
        length_sigma_fraction: 0.025,
        max_sigmas: 2.0,
        ..MapPerturbation::new(seed)
    });
    let mut sim = MissionSim::new(&config, params);
    sim.run(
        &MissionOptions {
            max_s: 600.0,
            max_dwell_s: 1.0,
            ..MissionOptions::default()
        },
        |_| {},
    )
}

fn check(speed: f64, wall_tolerance_m: f64, seeds: std::ops::Range<u64>) {
    let mut worst_wall = 0.0f64;
    let mut worst_sigma = 0.0f64;
    let (mut outside, mut poses) = (0u64, 0u64);
    for seed in seeds {
        let m = mission(seed, speed);
        assert!(m.reached_b, "seed {seed} at {speed} m/s: {}", m.final_state);
        outside += m.outside_3sigma.0;
        poses += m.outside_3sigma.1;
        for s in &m.stops {
            if s.wall_seen {
                worst_wall = worst_wall.max(s.position_error_m.abs());
                assert!(
                    s.position_error_m.abs() <= wall_tolerance_m,
                    "seed {seed} at {speed} m/s: stop {} {:+.1} mm from its mark (wall in view)",
                    s.configuration,
                    s.position_error_m * 1e3
                );
            } else {
                let ratio = s.position_error_m.abs() / s.std_m;
                worst_sigma = worst_sigma.max(ratio);
                assert!(
                    ratio <= 3.0,
                    "seed {seed} at {speed} m/s: stop {} {:+.1} mm from its mark, σ {:.1} mm",
                    s.configuration,
                    s.position_error_m * 1e3,
                    s.std_m * 1e3
                );
            }
        }
    }
    eprintln!(
        "{speed} m/s: worst wall-in-view stop {:.1} mm, worst other stop {worst_sigma:.2}σ, \
         estimates outside 3σ {outside} of {poses}",
        worst_wall * 1e3
    );
}

#[test]
fn missions_reach_b_and_stop_on_the_mark_at_0_1_m_s() {
    check(0.1, 0.02, 0..20);
}

#[test]
fn missions_reach_b_and_stop_on_the_mark_at_0_3_m_s() {
    check(0.3, 0.04, 0..20);
}
