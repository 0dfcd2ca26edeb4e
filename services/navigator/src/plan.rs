//! From a route map to the navigator's list of stops, and the check that the route fits the
//! robot.

use std::f64::consts::FRAC_PI_2;

use pipebot_config::RobotConfig;
use pipebot_msgs::{ConfigKind, FixedStr};
use pipebot_route::{INCH_M, RouteMap, Segment, SegmentKind, TeeEntry, TeeExit};

use crate::MissionError;

/// Slack on the diameter limits, m (a map written in inches rounds to a few µm).
const DIAMETER_TOLERANCE_M: f64 = 1e-6;
/// Slack on the bend-radius limit, m.
const RADIUS_TOLERANCE_M: f64 = 1e-9;

/// Smallest centreline radius of a bend the robot passes in a pipe of `diameter_m`, m.
///
/// The larger of two limits:
/// * **D/2**, the geometric floor: at R = D/2 the inner wall's radius about the bend centre is
///   zero, and phase 3's exact wheel-speed rule (ω ∝ 1 − κ·offset, offsets up to D/2) stops the
///   innermost contact; tighter than that there is no inner wall to roll on.
/// * **the arms' rigid reach**: in a pipe of diameter D each arm stands at the angle θ from the
///   axis with `hub_radius + arm_length·sin θ + wheel_radius = D/2`, so the wheel plane lies
///   `a = arm_length·cos θ` ahead of the hinges on the hub. With the wheels on the centreline's
///   circle and the robot's axis its tangent there, the hub at the hinges lies on the tangent
///   `a` away, `√(R² + a²)` from the bend centre, and its surface `hub_radius` further out; it
///   must stay inside the outer wall, `√(R² + a²) + r_h ≤ R + D/2`, i.e.
///   `R ≥ (a² − c²) / (2c)` with `c = D/2 − r_h`. This bites in small pipes, where the arms lie
///   nearly flat (9 in: 0.17 m, 0.75 D, for the paper's robot) and is far below D/2 from 12 in
///   up. The hub's own length beyond the hinges is not in the configuration and is not counted.
pub fn min_bend_radius_m(robot: &RobotConfig, diameter_m: f64) -> f64 {
    let half = diameter_m / 2.0;
    let floor = half;
    let reach = half - robot.hub_radius_m - robot.wheel_radius_m;
    if robot.arm_length_m.is_nan() || robot.arm_length_m <= 0.0 || !reach.is_finite() {
        return floor;
    }
    let sin_theta = (reach / robot.arm_length_m).clamp(0.0, 1.0);
    let a = robot.arm_length_m * (1.0 - sin_theta * sin_theta).sqrt();
    let c = half - robot.hub_radius_m;
    if c <= 0.0 {
        // The hub does not fit the pipe at all; the diameter check reports that.
        return floor;
    }
    floor.max((a * a - c * c) / (2.0 * c))
}

/// Checks that every segment fits the robot: each pipe the robot travels through (every
/// segment's diameter, and a tee's branch diameter when the robot enters or leaves through the
/// branch) within `min_pipe_diameter_m..=max_pipe_diameter_m`, and every bend's centreline
/// radius at least [`min_bend_radius_m`]. The error names the first offending segment (0-based,
/// as in the map's `segment[i]`) and the value.
pub fn check_segments(robot: &RobotConfig, segments: &[Segment]) -> Result<(), MissionError> {
    let (min_m, max_m) = (robot.min_pipe_diameter_m, robot.max_pipe_diameter_m);
    let fits = |d: f64| {
        d.is_finite() && d >= min_m - DIAMETER_TOLERANCE_M && d <= max_m + DIAMETER_TOLERANCE_M
    };
    for (segment, seg) in segments.iter().enumerate() {
        if !fits(seg.diameter_m) {
            return Err(MissionError::DiameterOutOfRange {
                segment,
                diameter_m: seg.diameter_m,
                min_m,
                max_m,
            });
        }
        match &seg.kind {
            SegmentKind::Bend(b) => {
                let min_radius_m = min_bend_radius_m(robot, seg.diameter_m);
                if b.radius_m.is_nan() || b.radius_m < min_radius_m - RADIUS_TOLERANCE_M {
                    return Err(MissionError::BendTooTight {
                        segment,
                        radius_m: b.radius_m,
                        min_radius_m,
                        diameter_m: seg.diameter_m,
                    });
                }
            }
            SegmentKind::Tee(t) => {
                let through_branch =
                    t.entry == TeeEntry::Branch || matches!(t.exit, TeeExit::Branch(_));
                if through_branch && !fits(t.branch_diameter_m) {
                    return Err(MissionError::BranchDiameterOutOfRange {
                        segment,
                        diameter_m: t.branch_diameter_m,
                        min_m,
                        max_m,
                    });
                }
            }
            SegmentKind::Straight(_) => {}
        }
    }
    Ok(())
}

/// [`check_segments`] over a route map.
pub fn check_route(robot: &RobotConfig, route: &RouteMap) -> Result<(), MissionError> {
    check_segments(robot, route.segments())
}

/// What the robot does after the dwell at a stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Maneuver {
    /// Phase 3: a rotation about the bend axis.
    Turn {
        angle_rad: f64,
        plane_rad: f64,
        radius_m: f64,
    },
    /// Phase 2 at the steering speed (a tee taken straight on).
    Straight,
    /// Nothing: the stop is B.
    End,
}

/// One stop of the mission: a configuration, or B (the last one).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Stop {
    /// Configuration index; the configuration count for B.
    pub index: u32,
    pub kind: ConfigKind,
    /// Arc length of the configuration's start and end (B: both the route's length).
    pub start_m: f64,
    pub end_m: f64,
    /// The stop mark: start − stop distance.
    pub mark_m: f64,
    /// Dwell, s, after the `max_dwell_s` cap.
    pub dwell_s: f64,
    pub measure: FixedStr<32>,
    pub maneuver: Maneuver,
    /// Word for the turn's direction (`left`, `right`, `up`, `down`, `roll`), or the tee's way.
    pub way: &'static str,
    /// Inclination of the pipe after the configuration (the next straight's), rad, + uphill.
    pub exit_inclination_rad: f64,
}

impl Stop {
    pub(crate) fn is_end(&self) -> bool {
        self.maneuver == Maneuver::End
    }
}

fn side_word(roll_deg: f64) -> &'static str {
    const EPS: f64 = 1e-9;
    if roll_deg.abs() < EPS {
        "left"
    } else if (roll_deg - 90.0).abs() < EPS {
        "up"
    } else if (roll_deg - 180.0).abs() < EPS || (roll_deg + 180.0).abs() < EPS {
        "right"
    } else if (roll_deg + 90.0).abs() < EPS {
        "down"
    } else {
        "roll"
    }
}

/// The stops of `route` in travel order, B last; dwells capped at `max_dwell_s` when > 0.
pub(crate) fn plan(route: &RouteMap, max_dwell_s: f64) -> Vec<Stop> {
    let cap = |d: f64| {
        if max_dwell_s > 0.0 {
            d.min(max_dwell_s)
        } else {
            d
        }
    };
    let mut stops = Vec::with_capacity(route.configuration_count() + 1);
    let total = route.total_length_m();
    let inclination_after = |s: f64| {
        route
            .inclination_at((s + 1e-6).min(total))
            .unwrap_or(0.0)
            .to_radians()
    };
    for c in route.configurations() {
        let action = c.action();
        let (kind, maneuver, way) = match &c.segment.kind {
            SegmentKind::Bend(b) => (
                ConfigKind::Bend,
                Maneuver::Turn {
                    angle_rad: b.angle_deg.to_radians(),
                    plane_rad: b.turn.roll_deg().to_radians(),
                    radius_m: b.radius_m,
                },
                side_word(b.turn.roll_deg()),
            ),
            SegmentKind::Tee(t) => match t.exit.turn() {
                None => (ConfigKind::Tee, Maneuver::Straight, "straight"),
                Some(side) => (
                    ConfigKind::Tee,
                    // A 90° turn whose arc is the tee's path length (the route crate's quarter
                    // ellipse, π (D_run + D_branch) / 8), i.e. the constant curvature
                    // (π/2) / length the plant uses: radius = length / (π/2).
                    Maneuver::Turn {
                        angle_rad: FRAC_PI_2,
                        plane_rad: side.roll_deg().to_radians(),
                        radius_m: c.segment.length_m() / FRAC_PI_2,
                    },
                    side.name(),
                ),
            },
            // Configurations are bends and tees only.
            SegmentKind::Straight(_) => continue,
        };
        stops.push(Stop {
            index: c.index as u32,
            kind,
            start_m: c.start_m(),
            end_m: c.end_m(),
            mark_m: c.stop_at_m(),
            dwell_s: cap(action.dwell_s),
            measure: FixedStr::new(action.measure.as_deref().unwrap_or("")),
            maneuver,
            way,
            exit_inclination_rad: inclination_after(c.end_m()),
        });
    }
    let end = route.end();
    stops.push(Stop {
        index: route.configuration_count() as u32,
        kind: ConfigKind::Extraction,
        start_m: total,
        end_m: total,
        mark_m: route.end_stop_at_m(),
        dwell_s: cap(end.action.dwell_s),
        measure: FixedStr::new(end.action.measure.as_deref().unwrap_or("")),
        maneuver: Maneuver::End,
        way: "end",
        exit_inclination_rad: inclination_after(total),
    });
    stops
}

/// A diameter in inches, for messages.
pub(crate) fn inches(m: f64) -> f64 {
    m / INCH_M
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bend_radius_floor_is_half_the_diameter_from_12_in_up() {
        let robot = RobotConfig::default();
        for d_in in [12.0, 14.0, 16.0, 20.0] {
            let d = d_in * INCH_M;
            assert_eq!(min_bend_radius_m(&robot, d), d / 2.0, "{d_in} in");
        }
    }

    #[test]
    fn small_pipes_need_more_than_half_the_diameter() {
        let robot = RobotConfig::default();
        let d = 9.0 * INCH_M;
        let r = min_bend_radius_m(&robot, d);
        // a = 0.17 cos(asin(0.0193/0.17)) = 0.1689 m, c = 0.0693 m.
        assert!((r - 0.1711).abs() < 1e-3, "{r}");
        assert!(r > 0.74 * d && r < 0.76 * d);
    }
}
