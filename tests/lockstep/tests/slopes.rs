//! The pipe frame follows the slopes: after a horizontal bend in a sloped main the controller
//! holds the body aligned with the sloped exit straight, judged by the plant (which tilts the
//! body against its arm springs if the controller asks it to, so a wrong frame shows as a
//! true pitch in the pipe).

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim};
use pipebot_plant::sim_params;
use pipebot_route::RouteMap;

/// Level, up 8° by a vertical bend, a horizontal 90° bend in the +8° main, on at +8° to a
/// capped end (its wall in view for the last stop).
const SLOPED_BEND: &str = r#"
version = 1
name = "a bend on a slope"
diameter_in = 14

[[segment]]
kind = "straight"
length_m = 2.0

[[segment]]
kind = "bend"
angle_deg = 8
radius_d = 1.5
turn = "up"

[[segment]]
kind = "straight"
length_m = 3.0
inclination_deg = 8.0

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"

[[segment]]
kind = "straight"
length_m = 4.0
inclination_deg = 8.0

[end]
cap_after_m = 0.0
"#;

#[test]
fn after_a_horizontal_bend_in_a_sloped_main_the_body_lies_along_its_pipe() {
    let mut config = Config::default();
    config.sim.seed = 7;
    config.localizer.seed = 7;
    let route = RouteMap::from_toml_str(SLOPED_BEND, "a bend on a slope").expect("it parses");
    let last_straight_m = route.configurations().last().expect("two bends").end_m();
    let mut sim = MissionSim::new(&config, sim_params(&config, route));
    // The body's true pitch against its pipe on the last straight, from half a metre in (the
    // turn's own transient over), rad.
    let mut worst = 0.0f64;
    let mut samples = 0u32;
    let summary = sim.run(
        &MissionOptions {
            max_s: 600.0,
            max_dwell_s: 1.0,
            ..MissionOptions::default()
        },
        |s| {
            let truth = s.cl.plant().state();
            let map_s = s.cl.plant().map_arc_length_m();
            if map_s > last_straight_m + 0.5 {
                worst = worst.max(truth.phi_rad.abs());
                samples += 1;
            }
        },
    );
    eprintln!(
        "{}; largest true pitch in the exit pipe {:.2}° over {samples} steps",
        summary.final_state,
        worst.to_degrees()
    );
    assert!(summary.reached_b, "{}", summary.final_state);
    assert!(samples > 100, "the last straight was hardly driven");
    // The frame turned about the sloped z alone ends level: the body is held 8° off its pipe.
    assert!(
        worst < 2f64.to_radians(),
        "the body lay {:.2}° off its pipe after the bend",
        worst.to_degrees()
    );
}
