//! Geometry helpers on small maps, against numbers computed by hand.

use std::f64::consts::PI;

use pipebot_route::{RouteMap, Side, TeeExit, Turn};

use crate::close;

/// D = 0.4 m throughout.
/// 0 straight 2.0 (4°, 0.5 m/s)      0 .. 2
/// 1 bend 90° left R 0.6             2 .. 2 + 0.3π
/// 2 straight 1.0 (0°, 0.1 m/s)      .. 3 + 0.3π
/// 3 tee run→straight, branch 0.3    .. 3.3 + 0.3π
/// 4 straight 3.0, obstacle at 2.0   .. 6.3 + 0.3π
/// 5 tee branch→run-right            .. 6.3 + 0.4π (π(0.4 + 0.4)/8 = 0.1π)
/// 6 straight 1.0                    .. 7.3 + 0.4π; end cap 0.5 beyond B
const MAP: &str = r#"
name = "geometry"
diameter_m = 0.4

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = 4
flow_m_s = 0.5

[[segment]]
kind = "bend"
angle_deg = 90
radius_m = 0.6
turn = "left"

[[segment]]
kind = "straight"
length_m = 1.0
flow_m_s = 0.1

[[segment]]
kind = "tee"
exit = "straight"
branch_diameter_m = 0.3

[[segment]]
kind = "straight"
length_m = 3.0
obstacles_at_m = [2.0]

[[segment]]
kind = "tee"
entry = "branch"
exit = "run-right"
dwell_s = 30

[[segment]]
kind = "straight"
length_m = 1.0

[end]
cap_after_m = 0.5
"#;

fn map() -> RouteMap {
    RouteMap::from_toml_str(MAP, "geometry.toml").unwrap_or_else(|e| panic!("{e}"))
}

const BEND_END: f64 = 2.0 + 0.3 * PI;

#[test]
fn arc_lengths_of_segments_and_configurations() {
    let m = map();
    close(m.total_length_m(), 7.3 + 0.4 * PI);
    let ends: Vec<f64> = m.segments().iter().map(|s| s.end_m).collect();
    let expected = [
        2.0,
        BEND_END,
        BEND_END + 1.0,
        BEND_END + 1.3,
        BEND_END + 4.3,
        BEND_END + 4.3 + 0.1 * PI,
        BEND_END + 5.3 + 0.1 * PI,
    ];
    assert_eq!(ends.len(), expected.len());
    for (a, e) in ends.iter().zip(expected) {
        close(*a, e);
    }
    for w in m.segments().windows(2) {
        assert_eq!(w[0].end_m, w[1].start_m);
    }
    let cts: Vec<(usize, f64, f64)> = m
        .configurations()
        .map(|c| (c.segment_index, c.start_m(), c.end_m()))
        .collect();
    assert_eq!(cts.iter().map(|c| c.0).collect::<Vec<_>>(), [1, 3, 5]);
    close(cts[0].1, 2.0);
    close(cts[0].2, BEND_END);
    close(cts[1].1, BEND_END + 1.0);
    close(cts[1].2, BEND_END + 1.3);
    close(cts[2].2, BEND_END + 4.3 + 0.1 * PI);
    // Stop points: 14 in before each configuration and before B.
    close(m.configuration(0).unwrap().stop_at_m(), 2.0 - 0.3556);
    close(m.end_stop_at_m(), m.total_length_m() - 0.3556);
    close(m.end_cap_at_m().unwrap(), m.total_length_m() + 0.5);
}

#[test]
fn segment_index_at_arc_length() {
    let m = map();
    assert_eq!(m.segment_index_at(0.0), Some(0));
    assert_eq!(m.segment_index_at(1.999), Some(0));
    assert_eq!(m.segment_index_at(2.0), Some(1));
    assert_eq!(m.segment_index_at(BEND_END + 0.5), Some(2));
    assert_eq!(m.segment_index_at(BEND_END + 1.1), Some(3));
    assert_eq!(m.segment_index_at(m.total_length_m()), Some(6));
    assert_eq!(m.segment_index_at(m.total_length_m() + 0.01), None);
    assert_eq!(m.segment_index_at(-0.01), None);
    assert_eq!(m.segment_index_at(f64::NAN), None);
    assert_eq!(m.segment_index_at(f64::INFINITY), None);
}

#[test]
fn configuration_at_and_next_configuration() {
    let m = map();
    assert!(m.configuration_at(1.0).is_none());
    let c = m.configuration_at(2.5).unwrap();
    assert_eq!(
        (c.index, c.segment_index, c.kind_name(), c.label().as_str()),
        (0, 1, "bend", "CT1")
    );
    assert_eq!(c.bend().unwrap().turn, Turn::Toward(Side::Left));
    let c = m.configuration_at(BEND_END + 1.1).unwrap();
    assert_eq!((c.index, c.kind_name()), (1, "tee"));
    assert_eq!(c.tee().unwrap().exit, TeeExit::Straight);
    // The end of a configuration belongs to the next segment.
    assert!(m.configuration_at(BEND_END).is_none());

    let n = m.next_configuration(0.5).unwrap();
    assert_eq!(n.configuration.index, 0);
    close(n.distance_m, 1.5);
    // At the start exactly: next, distance 0.
    let n = m.next_configuration(2.0).unwrap();
    assert_eq!(n.configuration.index, 0);
    close(n.distance_m, 0.0);
    // Inside CT1: the next one is CT2.
    let n = m.next_configuration(2.5).unwrap();
    assert_eq!(n.configuration.index, 1);
    close(n.distance_m, BEND_END + 1.0 - 2.5);
    let n = m.next_configuration(BEND_END + 2.0).unwrap();
    assert_eq!(n.configuration.index, 2);
    assert_eq!(n.configuration.action().dwell_s, 30.0);
    close(n.distance_m, 2.3);
    assert!(m.next_configuration(m.total_length_m() - 0.5).is_none());
    assert!(m.next_configuration(f64::NAN).is_none());
}

#[test]
fn inclination_flow_and_diameter_along_the_route() {
    let m = map();
    close(m.inclination_at(1.0).unwrap(), 4.0);
    // Half-way through the bend, half-way from 4° to 0°.
    close(m.inclination_at(2.0 + 0.15 * PI).unwrap(), 2.0);
    close(m.flow_at(2.0 + 0.15 * PI).unwrap(), 0.3);
    close(m.flow_at(BEND_END + 0.5).unwrap(), 0.1);
    close(m.diameter_at(3.0).unwrap(), 0.4);
    assert!(m.inclination_at(-1.0).is_none());
}

#[test]
fn wall_ahead_of_a_bend() {
    let m = map();
    // Outer wall: sqrt((R + D/2)^2 - R^2) = sqrt(0.8^2 - 0.6^2) = sqrt(0.28) past the bend start.
    let reach = 0.28_f64.sqrt();
    close(m.wall_ahead(0.0).unwrap(), 2.0 + reach);
    close(m.wall_ahead(1.0).unwrap(), 1.0 + reach);
    // 45° into the bend the remaining 45° still exceeds atan(reach / R) = 41.4°.
    close(m.wall_ahead(2.0 + 0.15 * PI).unwrap(), reach);
    // 60° in, 30° remain: the beam reaches the exit straight's outer wall,
    // (0.8 - 0.6 cos 30°) / sin 30° = 0.560770 m.
    let s = 2.0 + 0.6 * 60f64.to_radians();
    close(
        m.wall_ahead(s).unwrap(),
        (0.8 - 0.6 * 30f64.to_radians().cos()) / 0.5,
    );
    // Beyond the sensor's range: nothing.
    assert!(m.wall_ahead_within(0.0, 2.0).is_none());
    close(m.wall_ahead_within(0.0, 3.0).unwrap(), 2.0 + reach);
}

#[test]
fn wall_ahead_through_a_tee_to_an_obstacle_and_a_stem_wall() {
    let m = map();
    // From the exit straight of the bend: through the run of CT2 (0.3 m) to the obstacle 2.0 m
    // into the following straight.
    let s = BEND_END + 0.2;
    close(m.wall_ahead(s).unwrap(), 0.8 + 0.3 + 2.0);
    // Just before the obstacle, and past it: the far wall of the run of CT3 (D_run = 0.4 m
    // beyond its mouth).
    let obstacle = BEND_END + 1.3 + 2.0;
    close(m.wall_ahead(obstacle - 0.1).unwrap(), 0.1);
    close(m.wall_ahead(obstacle + 0.5).unwrap(), 0.5 + 0.4);
    // Half-way through the turn (45°): (D - D/2 sin 45°) / cos 45°.
    let ct3 = m.configuration(2).unwrap();
    let half = (ct3.start_m() + ct3.end_m()) / 2.0;
    let phi = PI / 4.0;
    close(
        m.wall_ahead(half).unwrap(),
        (0.4 - 0.2 * phi.sin()) / phi.cos(),
    );
    // In the last straight: the end cap 0.5 m beyond B.
    let total = m.total_length_m();
    close(m.wall_ahead(total - 0.8).unwrap(), 1.3);
    close(m.wall_ahead(total).unwrap(), 0.5);
    assert!(m.wall_ahead(total + 0.1).is_none());
    assert!(m.wall_ahead(f64::NAN).is_none());
}

#[test]
fn wall_ahead_sees_nothing_down_open_pipe_or_past_a_branch_turn() {
    let text = r#"
name = "branch"
diameter_m = 0.4
[[segment]]
kind = "straight"
length_m = 1.0
[[segment]]
kind = "tee"
exit = "branch-up"
[[segment]]
kind = "straight"
length_m = 1.0
"#;
    let m = RouteMap::from_toml_str(text, "branch.toml").unwrap();
    // The beam looks on along the run, which the map does not describe.
    assert!(m.wall_ahead(0.0).is_none());
    assert!(m.wall_ahead(1.1).is_none());
    // After the turn: open pipe beyond B, no cap.
    assert!(m.wall_ahead(1.0 + 0.1 * PI + 0.1).is_none());
    let tee = m.configuration(0).unwrap().tee().unwrap();
    assert_eq!(tee.exit.turn(), Some(Side::Up));
    close(m.total_length_m(), 2.0 + 0.1 * PI);
}

#[test]
fn wall_ahead_past_a_shallow_bend_sees_the_end_cap() {
    // A 10° bend of R = 1 m in a 0.4 m pipe: atan(sqrt(1.2^2 - 1)) = 33.6° > 10°, so the beam
    // passes into the exit straight; it would meet its outer wall (1.2 - cos 10°) / sin 10° =
    // 1.239 m on, but the end cap lies nearer: chord 2 sin 5° = 0.1743 m, then 0.5 m.
    let text = r#"
name = "shallow"
diameter_m = 0.4
[[segment]]
kind = "straight"
length_m = 1.0
[[segment]]
kind = "bend"
angle_deg = 10
radius_m = 1.0
turn = "right"
[[segment]]
kind = "straight"
length_m = 0.5
[end]
cap_after_m = 0.0
"#;
    let m = RouteMap::from_toml_str(text, "shallow.toml").unwrap();
    close(
        m.wall_ahead(0.0).unwrap(),
        1.0 + 2.0 * 5f64.to_radians().sin() + 0.5,
    );
    // Without the cap, the exit straight's outer wall.
    let open =
        RouteMap::from_toml_str(&text.replace("cap_after_m = 0.0", ""), "open.toml").unwrap();
    let side = (1.2 - 10f64.to_radians().cos()) / 10f64.to_radians().sin();
    close(open.wall_ahead(0.0).unwrap(), 1.0 + side);
}

#[test]
fn turn_directions_and_axes() {
    assert_eq!(Turn::Toward(Side::Left).rotation_axis(), [0.0, 0.0, 1.0]);
    assert_eq!(Turn::Toward(Side::Up).rotation_axis(), [0.0, -1.0, 0.0]);
    assert_eq!(Turn::Toward(Side::Down).direction(), [0.0, 0.0, -1.0]);
    let [x, y, z] = Turn::Roll(90.0).direction();
    close(x, 0.0);
    close(y, 0.0);
    close(z, 1.0);
    assert_eq!(Turn::Toward(Side::Right).roll_deg(), 180.0);
}
