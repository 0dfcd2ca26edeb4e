//! Left and right turns on a slope are plan bends: the pipe keeps its inclination and turns its
//! heading by the bend's angle, and the body comes out of each aligned with its pipe.
//!
//! A main sloping down 14.7° (generated world 636's) with two 90° bends and a 34° bend to the
//! left, a 90° tee branch to the left, a 90° bend to the right into a level pipe and a 60° one
//! to the left into an 8° climb (the last two change the inclination as they turn), at
//! 0.1 m/s. The plant's truth
//! is the body's yaw ψ and pitch φ relative to the pipe it is in; the controller only sees the
//! attitude filter's estimate, which integrates the plant's gyro and is levelled by its
//! accelerometer. Before the turns were plan bends in the plant and the controller, the pipe
//! frame turned about its own tilted z while gravity kept the exit inclined: each 90° left
//! turn left the body yawed +2.6° in its pipe and the errors added up (+0.045 rad after one
//! bend; world 636 was yawed 27° after 22 turns and lost its position).

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim};
use pipebot_plant::sim_params;
use pipebot_route::RouteMap;

const NETWORK: &str = r#"
version = 1
name = "sloped plan bends"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = -14.7

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = -14.7

[[segment]]
kind = "bend"
angle_deg = 34
radius_d = 2.0
turn = "left"

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = -14.7

[[segment]]
kind = "tee"
entry = "run"
exit = "branch-left"
branch_diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = -14.7

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = -14.7

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "right"

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = 0.0

[[segment]]
kind = "bend"
angle_deg = 60
radius_d = 1.5
turn = "left"

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = 8.0

[end]
cap_after_m = 0.0
dwell_s = 1
"#;

#[test]
fn the_body_leaves_each_turn_on_a_slope_aligned_with_its_pipe() {
    let mut config = Config::default();
    config.sim.seed = 636;
    config.localizer.seed = 636;
    config.sim.map_error_fraction = 0.0;
    config.mission.speed_m_s = 0.1;
    let route = RouteMap::from_toml_str(NETWORK, "sloped").expect("the network parses");
    let mut sim = MissionSim::new(&config, sim_params(&config, route));
    // The body's true yaw in its pipe on each turn's straight from 3 s after the turn (the
    // last value before the next turn), and the largest anywhere there.
    let mut turns = 0;
    let mut after_turn: Vec<f64> = Vec::new();
    let mut worst: f64 = 0.0;
    let mut worst_phi: f64 = 0.0;
    let mut turned_at_s = 0.0;
    let summary = sim.run(
        &MissionOptions {
            max_s: 600.0,
            max_dwell_s: 1.0,
            ..MissionOptions::default()
        },
        |s| {
            let c = s.cl.controller.status();
            let (psi, phi) = (s.cl.plant().state().psi_rad, s.cl.plant().state().phi_rad);
            if c.frame_turns != turns {
                turns = c.frame_turns;
                turned_at_s = s.cl.time_s();
                after_turn.push(f64::NAN);
            }
            if turns > 0 && s.cl.time_s() - turned_at_s > 3.0 && c.turn_target_rad == 0.0 {
                if let Some(last) = after_turn.last_mut() {
                    *last = psi;
                }
                worst = worst.max(psi.abs());
                worst_phi = worst_phi.max(phi.abs());
            }
        },
    );
    eprintln!(
        "{}; ψ in the pipe after each turn: {:?} rad; worst on a straight {worst:.4} rad, \
         φ {worst_phi:.4} rad (the pitch is the stabiliser's own offset on any straight)",
        summary.final_state,
        after_turn
            .iter()
            .map(|p| (p * 1e4).round() / 1e4)
            .collect::<Vec<_>>()
    );
    assert!(summary.reached_b, "{}", summary.final_state);
    assert_eq!(after_turn.len(), 6, "six turns: {after_turn:?}");
    // 0.6°: the stabiliser's own error on a straight is a few mrad; one turn about the tilted
    // axis left 45–60 mrad, and the left turns in a row add up; without the plant's pitch
    // through the two turns that change the inclination, 11 mrad after them.
    for (k, psi) in after_turn.iter().enumerate() {
        assert!(
            psi.abs() < 0.01,
            "after turn {}: the body is yawed {:+.1}° in its pipe",
            k + 1,
            psi.to_degrees()
        );
    }
    assert!(worst < 0.015, "yawed up to {:.1}°", worst.to_degrees());
}
