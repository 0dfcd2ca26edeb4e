//! Test support: route fixtures (one straight pipe; straight, bend, straight) made into the
//! default configuration's plant. Public because the tools (`pipebot tune`), the benches and
//! the lockstep tests build their worlds with them; they panic on a route they cannot build,
//! since a fixture that fails is a bug in the test or tool that asked for it, not a run-time
//! condition of the robot.

use pipebot_config::Config;
use pipebot_route::RouteMap;

use super::PhysicalPlantParams;

impl PhysicalPlantParams {
    /// The default configuration's plant on one straight pipe: length (m), diameter (m),
    /// inclination (degrees, + uphill), flow (m/s, + along travel), open at its end.
    pub fn straight(length_m: f64, diameter_m: f64, inclination_deg: f64, flow_m_s: f64) -> Self {
        let toml = format!(
            "name = \"straight\"\ndiameter_m = {diameter_m}\n[[segment]]\nkind = \"straight\"\n\
             length_m = {length_m}\ninclination_deg = {inclination_deg}\nflow_m_s = {flow_m_s}\n"
        );
        let route = RouteMap::from_toml_str(&toml, "straight").expect("a valid straight pipe");
        Self::from_config(&Config::default(), route)
    }

    /// A test helper: the default configuration's plant on a level straight of
    /// `straight_before_m` (m), a bend of centreline radius `bend_radius_m` (m) through
    /// `angle_deg` (degrees) toward `turn` (`"left"`, `"right"`, `"up"` or `"down"`), and a
    /// straight of `straight_after_m` (m), all of diameter `diameter_m` (m), no flow, open at
    /// the end. After a vertical bend the straight's inclination is ±`angle_deg` (up +).
    ///
    /// # Panics
    ///
    /// On an invalid route, with a message naming the problem: an unknown `turn`, a vertical
    /// bend beyond 90° (the pipe frame would be upside down, outside the route format's
    /// ±90° inclinations), or whatever the route parser rejects (a non-positive length,
    /// angle outside 0…180°, a radius below D/2, …).
    pub fn bend(
        diameter_m: f64,
        bend_radius_m: f64,
        angle_deg: f64,
        turn: &str,
        straight_before_m: f64,
        straight_after_m: f64,
    ) -> Self {
        let inclination_after_deg = match turn {
            "left" | "right" => 0.0,
            "up" | "down" => {
                assert!(
                    angle_deg <= 90.0,
                    "PhysicalPlantParams::bend: a vertical bend (turn = {turn:?}) of \
                     {angle_deg}° exceeds 90°: the straight after it would be upside down"
                );
                if turn == "up" { angle_deg } else { -angle_deg }
            }
            other => panic!(
                "PhysicalPlantParams::bend: turn {other:?} is not one of \"left\", \"right\", \
                 \"up\", \"down\""
            ),
        };
        let toml = format!(
            "name = \"bend\"\ndiameter_m = {diameter_m}\n\
             [[segment]]\nkind = \"straight\"\nlength_m = {straight_before_m}\n\
             [[segment]]\nkind = \"bend\"\nangle_deg = {angle_deg}\nradius_m = {bend_radius_m}\n\
             turn = \"{turn}\"\n\
             [[segment]]\nkind = \"straight\"\nlength_m = {straight_after_m}\n\
             inclination_deg = {inclination_after_deg}\n"
        );
        let route = RouteMap::from_toml_str(&toml, "bend")
            .unwrap_or_else(|e| panic!("PhysicalPlantParams::bend: invalid route: {e}"));
        Self::from_config(&Config::default(), route)
    }
}

#[cfg(test)]
mod tests {
    use pipebot_route::SegmentKind;

    use super::*;

    #[test]
    fn the_bend_helper_builds_straight_bend_straight() {
        for (turn, roll, incl) in [
            ("left", 0.0, 0.0),
            ("right", 180.0, 0.0),
            ("up", 90.0, 45.0),
            ("down", -90.0, -45.0),
        ] {
            let params = PhysicalPlantParams::bend(0.3048, 0.4572, 45.0, turn, 1.0, 2.0);
            let route = &params.route;
            let segs = route.segments();
            assert_eq!(segs.len(), 3, "{turn}");
            let SegmentKind::Bend(b) = &segs[1].kind else {
                panic!("{turn}: not a bend");
            };
            assert_eq!(
                (b.angle_deg, b.radius_m, b.turn.roll_deg()),
                (45.0, 0.4572, roll)
            );
            let total = route.total_length_m();
            assert!((total - 3.0 - 0.4572 * 45f64.to_radians()).abs() < 1e-9);
            assert_eq!(route.diameter_at(0.5), Some(0.3048));
            assert_eq!(route.inclination_at(0.5), Some(0.0));
            assert_eq!(route.inclination_at(total - 0.1), Some(incl));
            assert_eq!(
                params.max_tilt_rad,
                PhysicalPlantParams::default().max_tilt_rad
            );
        }
    }

    #[test]
    #[should_panic(expected = "is not one of \"left\", \"right\", \"up\", \"down\"")]
    fn the_bend_helper_rejects_an_unknown_turn() {
        let _ = PhysicalPlantParams::bend(0.3048, 0.4572, 90.0, "sideways", 1.0, 1.0);
    }

    #[test]
    #[should_panic(expected = "exceeds 90°")]
    fn the_bend_helper_rejects_a_vertical_bend_beyond_90_degrees() {
        let _ = PhysicalPlantParams::bend(0.3048, 0.4572, 120.0, "up", 1.0, 1.0);
    }

    #[test]
    #[should_panic(expected = "PhysicalPlantParams::bend: invalid route")]
    fn the_bend_helper_rejects_a_radius_below_half_the_diameter() {
        let _ = PhysicalPlantParams::bend(0.3048, 0.1, 90.0, "left", 1.0, 1.0);
    }
}
