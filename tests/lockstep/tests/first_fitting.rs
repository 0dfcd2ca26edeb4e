//! A first fitting the rangefinder cannot see: a first straight of metres ending in
//! a tee passed straight on, or a branch taken.

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim, MissionSummary};
use pipebot_plant::sim_params;
use pipebot_route::RouteMap;

fn mission(toml: &str, name: &str, seed: u64) -> MissionSummary {
    let mut config = Config::default();
    config.sim.seed = seed;
    config.localizer.seed = seed;
    let route = RouteMap::from_toml_str(toml, name).expect("the network parses");
    let mut sim = MissionSim::new(&config, sim_params(&config, route));
    let m = sim.run(
        &MissionOptions {
            max_s: 600.0,
            max_dwell_s: 1.0,
            ..MissionOptions::default()
        },
        |_| {},
    );
    for s in &m.stops {
        eprintln!(
            "{name} seed {seed}: stop {} {:+.1} mm (σ {:.1} mm, estimate {:+.1} mm){}",
            s.label(),
            s.position_error_m * 1e3,
            s.std_m * 1e3,
            s.estimate_error_m * 1e3,
            if s.wall_seen { ", wall in view" } else { "" }
        );
    }
    eprintln!(
        "{name} seed {seed}: {:.1} s, {}",
        m.duration_s, m.final_state
    );
    m
}

#[test]
fn fig14_seed_1_reaches_b() {
    let m = mission(
        include_str!("../../../deploy/routes/fig14.toml"),
        "deploy/routes/fig14.toml",
        1,
    );
    check("fig14", 1, &m);
}

/// A generated-like route: a 7 m first straight into a tee the rangefinder cannot see
/// (`exit` straight on or a branch), a bend with its wall in view, B. The bend's wall is 5 m
/// past the tee, beyond the rangefinder's 4 m from the CT1 stop: nothing fixes that stop.
fn seven_metres_into_a_tee(exit: &str) -> String {
    format!(
        r#"
version = 1
name = "7 m into a tee ({exit})"
diameter_in = 14

[[segment]]
kind = "straight"
length_m = 7.0

[[segment]]
kind = "tee"
exit = "{exit}"

[[segment]]
kind = "straight"
length_m = 5.0

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "right"

[[segment]]
kind = "straight"
length_m = 2.0

[end]
cap_after_m = 0.0
"#
    )
}

/// Judges a mission over an invisible first tee: B reached, the blind stops within 3σ of
/// their marks and not on σ's of metres, the wall-in-view ones within 2 cm.
fn check(name: &str, seed: u64, m: &MissionSummary) {
    assert!(m.reached_b, "{name} seed {seed}: {}", m.final_state);
    for s in &m.stops {
        if s.wall_seen {
            assert!(
                s.position_error_m.abs() <= 0.02,
                "{name} seed {seed}: stop {} {:+.1} mm (wall in view)",
                s.label(),
                s.position_error_m * 1e3
            );
        } else {
            assert!(
                s.position_error_m.abs() <= 3.0 * s.std_m && s.std_m < 1.0,
                "{name} seed {seed}: blind stop {} {:+.1} mm, σ {:.1} mm",
                s.label(),
                s.position_error_m * 1e3,
                s.std_m * 1e3
            );
        }
    }
}

#[test]
fn a_seven_metre_first_straight_into_an_invisible_tee_reaches_b() {
    for exit in ["straight", "branch-left"] {
        let toml = seven_metres_into_a_tee(exit);
        let name = format!("7 m into a tee ({exit})");
        for seed in 1..=3 {
            let m = mission(&toml, &name, seed);
            check(&name, seed, &m);
            // The first stop is CT1's, made on the odometry (the tee is not in view).
            let first = m.stops.first().expect("a stop at CT1");
            assert_eq!(first.label(), "CT1");
            assert!(!first.wall_seen, "{name} seed {seed}: the tee seen?");
        }
    }
}
