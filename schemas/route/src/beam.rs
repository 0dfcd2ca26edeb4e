//! What the forward rangefinder's beam *cone* sees: the centreline ray of
//! [`RouteMap::wall_ahead_within`] plus the cone's edge against a bend's outer wall. One
//! geometry for the simulator's plant (sensor truth on its true network) and the localizer
//! (expected readings on the map).
//!
//! The HC-SR04 radiates a cone of about 15° full angle (data sheet: "measuring angle 15°"),
//! half-angle δ = 7.5°. The cone's edge toward a bend's outside meets the outer wall earlier
//! than the centreline ray: with the bend (centreline radius R, pipe D, outer radius
//! R_o = R + D/2) starting s_b ahead, its centre at (s_b, −R) in the beam's plane (x ahead, y
//! toward the outside), the edge ray (t cos δ, t sin δ) leaves the circle of radius R_o at the
//! larger root of t² − 2t (s_b cos δ − R sin δ) + s_b² + R² − R_o² = 0, which counts if it lies
//! inside the bend's remaining angle (otherwise the centreline's answer stands). From farther
//! than D/(2 tan δ) (1.35 m in a 14-in pipe) the edge ray would meet the straight's wall first
//! (at grazing incidence, no echo), so the steepest ray still entering the bend,
//! tan δ' = D/(2 s_b), is used: it meets the outer wall at the bend's entry, √(s_b² + D²/4)
//! away. Seen from inside a bend the remaining bend is treated as one starting here (the beam
//! along the tangent). A straight's walls run parallel to the beam: grazing, no echo. A tee
//! turned into (the open branch) gives no echo; a tee's far wall, the map's listed reflectors
//! and the end cap are the centreline ray's. The reading is the nearer of the centreline's and
//! the edge's, measured along the ray that returns the echo.

use crate::model::{RouteMap, SegmentKind, TeeEntry, TeeExit};

impl RouteMap {
    /// Expected reading of the forward rangefinder at arc length `s` (m from A) for a beam cone
    /// of half-angle `half_angle_rad` (HC-SR04: 7.5°; 0 or less: the centreline ray alone): the
    /// distance to the nearest wall the cone sees, m, at most `max_range_m`; `None` = no echo
    /// (open pipe, an open branch, beyond the range, outside the route, NaN).
    ///
    /// The nearer of [`RouteMap::wall_ahead_within`] (the centreline ray: the map's listed
    /// reflectors, a bend's outer wall, a tee's far wall, the end cap) and the cone edge's first
    /// hit on the outer wall of the first bend ahead (see the module docs of `beam` in the
    /// crate's source for the geometry).
    pub fn expected_range_m(&self, s: f64, half_angle_rad: f64, max_range_m: f64) -> Option<f64> {
        let centre = self.wall_ahead_within(s, max_range_m);
        let edge = self.cone_bend_hit_m(s, half_angle_rad, max_range_m);
        match (centre, edge) {
            (Some(c), Some(e)) => Some(c.min(e)),
            (c, e) => c.or(e),
        }
    }

    /// Where the cone's edge (half-angle `half_angle_rad`) first meets a bend's outer wall, seen
    /// from arc length `s` (m): the distance along the edge ray, m, within `max_range_m`;
    /// `None` if the first bend ahead is not hit by the edge inside its angle, or a tee turned
    /// into or the route's end comes first.
    fn cone_bend_hit_m(&self, s: f64, half_angle_rad: f64, max_range_m: f64) -> Option<f64> {
        let first = self.segment_index_at(s)?;
        // `!(x > 0)` also refuses NaN.
        if half_angle_rad.is_nan() || half_angle_rad <= 0.0 || max_range_m.is_nan() {
            return None;
        }
        let mut d = 0.0_f64;
        for (i, seg) in self.segments.iter().enumerate().skip(first) {
            if d > max_range_m {
                return None;
            }
            let len = seg.end_m - seg.start_m;
            let local = if i == first {
                (s - seg.start_m).clamp(0.0, len)
            } else {
                0.0
            };
            match &seg.kind {
                SegmentKind::Straight(_) => d += len - local,
                SegmentKind::Tee(t) if t.entry == TeeEntry::Run && t.exit == TeeExit::Straight => {
                    d += len - local;
                }
                SegmentKind::Tee(_) => return None,
                SegmentKind::Bend(b) => {
                    let r = b.radius_m.max(1e-6);
                    let ro = r + seg.diameter_m / 2.0;
                    let remaining = b.angle_deg.to_radians() - local / r;
                    if remaining <= 1e-9 {
                        continue;
                    }
                    // The steepest ray of the cone that still enters the bend: steeper ones meet
                    // the straight's wall first, at grazing incidence.
                    let clear = (seg.diameter_m / 2.0) * (1.0 - 1e-9);
                    let delta = if d > 0.0 {
                        half_angle_rad.min(clear.atan2(d))
                    } else {
                        half_angle_rad
                    };
                    let (sn, cs) = delta.sin_cos();
                    let half_b = cs * d - sn * r;
                    let c = d * d + r * r - ro * ro;
                    let disc = half_b * half_b - c;
                    if disc < 0.0 {
                        return None;
                    }
                    let t = half_b + disc.sqrt();
                    let (x, y) = (t * cs, t * sn);
                    let angle = (x - d).atan2(y + r);
                    return (x >= d - 1e-12 && angle <= remaining && t <= max_range_m).then_some(t);
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use crate::{INCH_M, RouteMap};

    const HALF: f64 = 7.5 * std::f64::consts::PI / 180.0;

    fn bend_route(cap: bool) -> RouteMap {
        let end = if cap {
            "[end]\ncap_after_m = 0.0\n"
        } else {
            ""
        };
        RouteMap::from_toml_str(
            &format!(
                "name = \"bend\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\n\
                 length_m = 2.0\n[[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\n\
                 turn = \"left\"\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n{end}"
            ),
            "bend",
        )
        .unwrap()
    }

    #[test]
    fn the_cone_sees_a_bends_outer_wall_before_the_centreline() {
        let route = bend_route(false);
        for s in [0.0, 0.5, 1.0, 1.5, 2.0, 2.1] {
            let centre = route.wall_ahead_within(s, 4.0).unwrap();
            let edge = route.cone_bend_hit_m(s, HALF, 4.0).unwrap();
            assert!(edge < centre, "at {s}: {edge} vs {centre}");
            assert!(edge > 0.0);
            assert_eq!(route.expected_range_m(s, HALF, 4.0), Some(edge));
        }
        // With no cone, no edge: the centreline ray alone; at the bend's start √(R_o² − R²).
        assert!(route.cone_bend_hit_m(0.5, 0.0, 4.0).is_none());
        assert_eq!(
            route.expected_range_m(0.5, 0.0, 4.0),
            route.wall_ahead_within(0.5, 4.0)
        );
        let (d, r) = (14.0 * INCH_M, 1.5 * 14.0 * INCH_M);
        let reach = ((r + d / 2.0).powi(2) - r * r).sqrt();
        assert!((route.expected_range_m(2.0, 0.0, 4.0).unwrap() - reach).abs() < 1e-9);
        // From afar the steepest ray entering the bend meets the wall at its entry.
        let far = route.expected_range_m(0.0, HALF, 4.0).unwrap();
        assert!((far - (4.0 + d * d / 4.0).sqrt()).abs() < 1e-6, "{far}");
        // Beyond the range: nothing.
        assert!(route.cone_bend_hit_m(0.0, HALF, 1.0).is_none());
        assert!(route.expected_range_m(0.0, HALF, 1.0).is_none());
    }

    #[test]
    fn open_pipe_end_caps_and_bad_input() {
        let open = bend_route(false);
        let total = open.total_length_m();
        // In the exit straight, open pipe beyond B: no echo; with a cap, the cap.
        assert!(open.expected_range_m(total - 1.0, HALF, 4.0).is_none());
        let capped = bend_route(true);
        let r = capped.expected_range_m(total - 1.0, HALF, 4.0).unwrap();
        assert!((r - 1.0).abs() < 1e-9);
        assert!((capped.expected_range_m(total, HALF, 4.0).unwrap()).abs() < 1e-9);
        for s in [-0.1, total + 0.1, f64::NAN] {
            assert!(capped.expected_range_m(s, HALF, 4.0).is_none());
        }
        assert!(capped.expected_range_m(1.0, f64::NAN, 4.0).is_some());
        assert!(capped.expected_range_m(1.0, HALF, f64::NAN).is_none());
    }

    #[test]
    fn the_reading_never_grows_faster_than_the_robot_moves_along_a_straight() {
        // Approaching a bend the reading shrinks at about the robot's speed, and it is
        // continuous: the localizer's lookup table interpolates it.
        let route = bend_route(true);
        let mut last = route.expected_range_m(0.0, HALF, 4.0).unwrap();
        let mut s = 0.0;
        while s < 1.99 {
            s += 0.005;
            let r = route.expected_range_m(s, HALF, 4.0).unwrap();
            let step = last - r;
            assert!(step > 0.0 && step < 0.0055, "at {s}: {last} → {r}");
            last = r;
        }
    }
}
