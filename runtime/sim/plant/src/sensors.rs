//! Sensor truth beyond the route crate's centreline ray: the HC-SR04's beam cone against a
//! bend's outer wall and against obstacles, its range noise and dropouts.
//!
//! The HC-SR04 radiates a cone of about 15° full angle (data sheet: "measuring angle 15°"),
//! half-angle δ = 7.5° ([`HCSR04_HALF_ANGLE_DEG`]). What the cone sees of the network itself —
//! the centreline ray ([`RouteMap::wall_ahead_within`]), the cone edge's earlier hit on a
//! bend's outer wall, an open branch (no echo), a tee's far wall, the end cap — is the route
//! crate's [`RouteMap::expected_range_m`], the one geometry the plant (on its true network) and
//! the localizer (on its map) share. This module adds what the map does not know: obstacles.
//!
//! An obstacle of height h on the wall s ahead is seen when the cone's edge reaches below its
//! top: h > D/2 − s tan δ; an impassable block always. Either only in line of sight (no bend
//! or tee turned into between). Its reading is its distance along the axis.
//!
//! Noise (the data sheet gives a 3 mm resolution; the spread grows with range from the echo's
//! timing jitter): σ = 3 mm + 0.3 % of the range; dropouts (a missed or too weak echo) with a
//! given probability per reading give `None`, which the vMCU turns into its 38 ms timeout's
//! "no echo".

use pipebot_route::{RouteMap, SegmentKind, TeeEntry, TeeExit};

/// The HC-SR04's beam half-angle, degrees (15° full cone); defined in `pipebot-core`.
pub use pipebot_core::HCSR04_HALF_ANGLE_DEG;

/// Range noise and dropouts of the forward rangefinder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarNoise {
    /// Constant part of the range's standard deviation, m (3 mm).
    pub range_sd_m: f64,
    /// Part of the standard deviation proportional to the range, dimensionless (0.003).
    pub range_sd_fraction: f64,
    /// Probability that a reading with an echo reports none, 0–1 (0.02).
    pub dropout_probability: f64,
}

impl Default for SonarNoise {
    /// 3 mm + 0.3 % of range, 2 % dropouts.
    fn default() -> Self {
        Self {
            range_sd_m: 0.003,
            range_sd_fraction: 0.003,
            dropout_probability: 0.02,
        }
    }
}

impl SonarNoise {
    /// Standard deviation of a reading of `range_m`, m.
    pub fn sd_m(&self, range_m: f64) -> f64 {
        self.range_sd_m + self.range_sd_fraction * range_m.abs()
    }
}

/// Whether the beam from arc length `from` (m) reaches arc length `to` (m) along the pipe without
/// a bend or a tee turned into in between.
pub fn in_line_of_sight(route: &RouteMap, from: f64, to: f64) -> bool {
    if to < from {
        return false;
    }
    let Some(first) = route.segment_index_at(from) else {
        return false;
    };
    for seg in route.segments().iter().skip(first) {
        if seg.start_m > to {
            break;
        }
        let straight_on = match &seg.kind {
            SegmentKind::Straight(_) => true,
            SegmentKind::Tee(t) => t.entry == TeeEntry::Run && t.exit == TeeExit::Straight,
            SegmentKind::Bend(_) => false,
        };
        if !straight_on && seg.end_m > from + 1e-12 {
            return false;
        }
    }
    true
}

/// Whether an obstacle of height `height_m` on the wall of a pipe of diameter `diameter_m`,
/// `distance_m` ahead, is inside a cone of half-angle `half_angle_rad`: h > D/2 − s tan δ.
pub fn step_in_cone(height_m: f64, diameter_m: f64, distance_m: f64, half_angle_rad: f64) -> bool {
    height_m > diameter_m / 2.0 - distance_m.max(0.0) * half_angle_rad.max(0.0).tan()
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_route::INCH_M;

    fn bend_route() -> RouteMap {
        RouteMap::from_toml_str(
            "name = \"bend\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\n\
             length_m = 2.0\n[[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\n\
             turn = \"left\"\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n",
            "bend",
        )
        .unwrap()
    }

    #[test]
    fn the_cone_sees_a_bends_outer_wall_before_the_centreline() {
        // The shared geometry (the route crate's) with the HC-SR04's cone.
        let route = bend_route();
        let half = HCSR04_HALF_ANGLE_DEG.to_radians();
        for s in [0.0, 0.5, 1.0, 1.5, 2.0, 2.1] {
            let centre = route.wall_ahead_within(s, 4.0).unwrap();
            let cone = route.expected_range_m(s, half, 4.0).unwrap();
            assert!(cone < centre, "at {s}: {cone} vs {centre}");
            assert!(cone > 0.0);
        }
        // With no cone, the centreline; at the bend's start √(R_o² − R²).
        assert_eq!(
            route.expected_range_m(0.5, 0.0, 4.0),
            route.wall_ahead_within(0.5, 4.0)
        );
        let (d, r) = (14.0 * INCH_M, 1.5 * 14.0 * INCH_M);
        let reach = ((r + d / 2.0).powi(2) - r * r).sqrt();
        assert!((route.wall_ahead_within(2.0, 4.0).unwrap() - reach).abs() < 1e-9);
        // Beyond the range: nothing.
        assert!(route.expected_range_m(0.0, half, 1.0).is_none());
    }

    #[test]
    fn steps_enter_the_cone_with_distance_and_sight_stops_at_bends() {
        let half = HCSR04_HALF_ANGLE_DEG.to_radians();
        let d = 14.0 * INCH_M;
        assert!(!step_in_cone(0.02, d, 0.2, half));
        assert!(step_in_cone(0.02, d, 1.3, half));
        assert!(step_in_cone(0.2, d, 0.0, half));
        let route = bend_route();
        assert!(in_line_of_sight(&route, 0.0, 1.9));
        assert!(!in_line_of_sight(&route, 0.0, 3.0));
        assert!(!in_line_of_sight(&route, 1.0, 0.5));
    }
}
