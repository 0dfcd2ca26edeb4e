//! The battery's return (`watchdog.on_battery = "return"`): when the watchdog sets
//! [`SAFETY_FLAG_RETURN`], the inspection ends and the robot heads for the nearer exit.
//!
//! * **On to B** when B is nearer: the remaining stops are still made (a bend or a tee is
//!   steered from a standstill at its mark) but without their dwells and measurements.
//! * **Back to A** otherwise: the stops become the configurations already passed, last first,
//!   each entered from its end, and A (arc length 0, where the robot was inserted) last. The
//!   way back is planned in the mirrored coordinate `p = −s`, in which it runs forwards, so the
//!   travel, stop and steer logic is the same code as on the way out; only the commanded speed
//!   is negated (the controller passes a bend backwards on a negative speed, see its
//!   `ActiveTurn::reverse`). A stop on the way back only steadies the robot for the turn: no
//!   dwell, no measurement, no stop record. The forward-looking rangefinder still sees the
//!   walls the robot backs away from, so the localizer keeps its fixes. The mission ends
//!   `Returned` at A, stopped stabilised.
//!
//! A return asked while steering through a configuration waits until the robot is out of it
//! (on a straight, in `Travelling`), so the turn in progress is completed, never reversed
//! halfway.

use pipebot_msgs::{ConfigKind, FixedStr, MeasureEvent, PoseEstimate, SAFETY_FLAG_RETURN};

use super::{Mode, Navigator, label};
use crate::plan::{Maneuver, Stop};
use crate::text::fixed;

/// Set in a configuration index on the way back, so that the controller, which steers each
/// configuration once, takes the bend passed backwards as a turn of its own.
pub const REVERSE_INDEX_BIT: u32 = 1 << 31;

/// What the navigator knows of the return.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct ExitView {
    /// The watchdog asked (a return is begun once per mission).
    asked: bool,
    /// Begun: heading on to B or back to A.
    begun: bool,
}

/// The pose in the mirrored coordinate of the way back (arc length and speed negated).
pub(super) fn mirror(pose: &PoseEstimate) -> PoseEstimate {
    PoseEstimate {
        arc_length_m: -pose.arc_length_m,
        speed_m_s: -pose.speed_m_s,
        ..*pose
    }
}

impl Navigator {
    /// +1 on the way out, −1 on the way back: the factor from the planning coordinate to the
    /// arc length from A.
    pub(super) fn dir(&self) -> f64 {
        if self.reverse { -1.0 } else { 1.0 }
    }

    /// The estimate's arc length from A, m (`last_s` is in the planning coordinate).
    pub(super) fn real_s(&self) -> f64 {
        self.dir() * self.last_s
    }

    /// Begins the return the watchdog asks for, once the robot is on a straight.
    pub(super) fn follow_exit(&mut self, now: u64, measure: &mut Option<MeasureEvent>) {
        if !self.mode.is_active() || self.exit.begun {
            return;
        }
        let fresh = self.safety_fresh(now);
        if !self.exit.asked {
            if fresh.is_none_or(|s| s.flags & SAFETY_FLAG_RETURN == 0) {
                return;
            }
            self.exit.asked = true;
        }
        let Some(route) = self.route.as_ref() else {
            return;
        };
        let s = self.real_s();
        let (back, on) = (s, route.total_length_m() - s);
        if on <= back {
            self.exit.begun = true;
            let mut skipped = 0;
            for stop in &mut self.stops[self.target..] {
                if stop.dwell_s > 0.0 || !stop.measure.is_empty() {
                    skipped += 1;
                }
                stop.dwell_s = 0.0;
                stop.measure = FixedStr::new("");
            }
            if matches!(self.mode, Mode::Dwelling { .. }) {
                // The measurement under way is cut short.
                *measure = Some(self.measure_event(0, now));
                self.mode = Mode::Dwelling { since_ns: now };
            }
            self.detail = fixed(format_args!(
                "battery: on to B ({on:.1} m), {skipped} stops' measurements skipped"
            ));
            return;
        }
        match self.mode {
            Mode::Travelling { .. } | Mode::Stopping { .. } | Mode::Dwelling { .. } => {}
            // Starting holds still; a turn in progress is finished first.
            _ => return,
        }
        self.exit.begun = true;
        if matches!(self.mode, Mode::Dwelling { .. }) {
            *measure = Some(self.measure_event(0, now));
        }
        let behind = &self.stops[..self.target];
        let mut back_stops: Vec<Stop> = behind
            .iter()
            .rev()
            .filter(|c| !c.is_end())
            .map(|c| Stop {
                index: c.index | REVERSE_INDEX_BIT,
                kind: c.kind,
                start_m: -c.end_m,
                end_m: -c.start_m,
                // As far from the configuration's end as the stop mark was from its start.
                mark_m: -(c.end_m + (c.start_m - c.mark_m)),
                dwell_s: 0.0,
                measure: FixedStr::new(""),
                maneuver: c.maneuver,
                way: c.way,
                // Unused on the way back (the commands carry NaN: the frame is the turned one).
                exit_inclination_rad: f64::NAN,
            })
            .collect();
        back_stops.push(Stop {
            index: REVERSE_INDEX_BIT | back_stops.len() as u32,
            kind: ConfigKind::Insertion,
            start_m: 0.0,
            end_m: 0.0,
            mark_m: 0.0,
            dwell_s: 0.0,
            measure: FixedStr::new(""),
            maneuver: Maneuver::End,
            way: "end",
            exit_inclination_rad: f64::NAN,
        });
        let turns = back_stops
            .iter()
            .filter(|st| matches!(st.maneuver, Maneuver::Turn { .. }))
            .count();
        self.stops = back_stops;
        self.target = 0;
        self.reverse = true;
        self.last_s = -self.last_s;
        self.lost_since = None;
        self.mode = Mode::Travelling { approach: false };
        self.detail = fixed(format_args!(
            "battery: back to A ({back:.1} m, {turns} turns), inspection ended"
        ));
    }

    /// At A after a return: the mission ends, stopped stabilised.
    pub(super) fn returned(&mut self, now: u64) -> pipebot_msgs::NavCommand {
        let (s, std) = (self.real_s(), self.last_std);
        let stop = &self.stops[self.target];
        let at = label(stop);
        self.end(
            Mode::Returned,
            now,
            format_args!("returned to {at} (battery): {s:.2} m, std {std:.3} m"),
        );
        self.hold(now)
    }
}
