//! Missions one after another on one robot: the same controller, attitude filter,
//! navigator and watchdog run every mission, the virtual MCU restarted with the robot back at A
//! between two of them (as a robot taken out and reinserted for its next inspection). Each
//! mission must start from a clean state: before the re-base at a new mission id the second
//! mission failed on the pipe frame the first one's bends had turned.

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim, MissionSummary};
use pipebot_plant::{MapPerturbation, sim_params};
use pipebot_route::RouteMap;

/// About 20 s of mission: a left 90° bend with a dwell, a right 45° bend, B.
const NETWORK: &str = r#"
version = 1
name = "two bends"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 1.2
inclination_deg = 0.0
flow_m_s = -0.2

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"
dwell_s = 1

[[segment]]
kind = "straight"
length_m = 1.0
inclination_deg = 0.0
flow_m_s = -0.1

[[segment]]
kind = "bend"
angle_deg = 45
radius_d = 1.5
turn = "right"
dwell_s = 1

[[segment]]
kind = "straight"
length_m = 0.8
inclination_deg = 0.0

[end]
cap_after_m = 0.0
dwell_s = 1
"#;

fn simulation(seed: u64) -> MissionSim {
    let mut config = Config::default();
    config.sim.seed = seed;
    config.localizer.seed = seed;
    let route = RouteMap::from_toml_str(NETWORK, "two bends").expect("the network parses");
    let mut params = sim_params(&config, route);
    params.perturbation = Some(MapPerturbation {
        length_sigma_fraction: 0.025,
        max_sigmas: 2.0,
        ..MapPerturbation::new(seed)
    });
    MissionSim::new(&config, params)
}

fn options() -> MissionOptions {
    MissionOptions {
        max_s: 200.0,
        max_dwell_s: 1.0,
        ..MissionOptions::default()
    }
}

/// Judges one completed mission: B reached, every stop with the wall in view on its mark.
fn check_reached(k: u32, m: &MissionSummary) {
    assert!(m.reached_b, "mission {k}: {}", m.final_state);
    // Two bends and B: the last stop is B's, called B (not "CT3").
    let labels: Vec<String> = m.stops.iter().map(|s| s.label()).collect();
    assert_eq!(labels, ["CT1", "CT2", "B"], "mission {k}: the stops");
    for s in &m.stops {
        if s.wall_seen {
            assert!(
                s.position_error_m.abs() <= 0.02,
                "mission {k}: stop {} {:+.1} mm from its mark",
                s.configuration,
                s.position_error_m * 1e3
            );
        }
    }
}

#[test]
fn ten_missions_with_the_mcu_restarted_at_a_between_them_all_reach_b() {
    let mut sim = simulation(3);
    let mut durations = Vec::new();
    for k in 1..=10u32 {
        if k > 1 {
            sim.restart_mcu_at_a();
        }
        let turns0 = sim.cl.controller.status().frame_turns;
        let m = sim.run(&options(), |_| {});
        check_reached(k, &m);
        // Both bends were turned in every mission (none skipped as "already done").
        assert_eq!(
            sim.cl.controller.status().frame_turns.wrapping_sub(turns0),
            2,
            "mission {k}: the controller's turns"
        );
        assert_eq!(sim.mission_starts(), u64::from(k), "mission {k}: re-bases");
        assert_eq!(
            sim.nav.status().mission_id,
            k,
            "one navigator, a new id each"
        );
        durations.push(m.duration_s);
        eprintln!(
            "mission {k}: {:.1} s, {} stops, {}",
            m.duration_s,
            m.stops.len(),
            m.final_state
        );
    }
    let g = sim.guard().expect("the watchdog ran").watchdog().stats();
    assert_eq!(
        g.new_missions, 10,
        "the watchdog cleared its state per mission"
    );
    assert_eq!(g.safe_stops, 0, "no safe stop in any mission");
    // Every mission the same work: none slowed by what an earlier one left.
    let (lo, hi) = durations
        .iter()
        .fold((f64::MAX, 0.0f64), |(lo, hi), &d| (lo.min(d), hi.max(d)));
    assert!(hi < 1.5 * lo, "mission durations {durations:?}");
}

#[test]
fn a_mission_aborted_after_its_first_bend_is_followed_by_one_that_completes() {
    let mut sim = simulation(5);
    let aborted = sim.run(
        &MissionOptions {
            abort_after_turns: Some(1),
            ..options()
        },
        |_| {},
    );
    assert!(
        aborted.final_state.starts_with("Aborted"),
        "the first mission: {}",
        aborted.final_state
    );
    // The robot stands past the first bend: the frame has turned by it.
    assert!(
        sim.cl.plant().state().s_m > 1.2,
        "aborted at {:.2} m",
        sim.cl.plant().state().s_m
    );
    sim.restart_mcu_at_a();
    let turns0 = sim.cl.controller.status().frame_turns;
    let next = sim.run(&options(), |_| {});
    check_reached(2, &next);
    // CT1 turned again: the aborted mission's last turned index is not this one's.
    assert_eq!(
        sim.cl.controller.status().frame_turns.wrapping_sub(turns0),
        2
    );
    let g = sim.guard().expect("the watchdog ran").watchdog().stats();
    assert_eq!(g.safe_stops, 0, "no safe stop after the abort");
}
