//! Steering through a configuration: phase 3 round a bend or into a tee's branch (phase 2
//! through a tee straight on), the turn's start measured once per engagement, and the
//! controller's turn status read back (complete, overshoot, no progress).

use pipebot_msgs::{ControllerStatus, NavCommand, Phase, PoseEstimate, TurnStatus};

use super::{Mode, Navigator, label};
use crate::plan::Maneuver;
use crate::text::fixed;

impl Navigator {
    /// Phase 3 through a turn (phase 2 at the steering speed through a tee straight on) until
    /// the estimate passes the configuration's end and the controller reports the turn done.
    pub(super) fn steer(&mut self, pose: &PoseEstimate, now: u64, lost: bool) -> NavCommand {
        let Mode::Steering {
            turn_start_m,
            turn_done,
            ..
        } = self.mode
        else {
            return self.hold(now);
        };
        let stop = &self.stops[self.target];
        let index = stop.index;
        match stop.maneuver {
            Maneuver::Straight => {
                if lost {
                    self.hold(now)
                } else if pose.arc_length_m >= stop.end_m {
                    self.next_stop(pose, now, lost)
                } else {
                    self.command(Phase::Track, self.cfg.steer_speed_m_s, index, now)
                }
            }
            Maneuver::Turn {
                angle_rad,
                plane_rad,
                radius_m,
            } => {
                if lost && !self.in_turn {
                    self.forget_turn_start();
                    return self.hold(now);
                }
                if turn_done && !lost && pose.arc_length_m >= stop.end_m {
                    return self.next_stop(pose, now, lost);
                }
                let start = match turn_start_m {
                    Some(t) => t,
                    None => {
                        let t = (stop.start_m - self.last_s).max(0.0);
                        if let Mode::Steering { turn_start_m, .. } = &mut self.mode {
                            *turn_start_m = Some(t);
                        }
                        t
                    }
                };
                let mut nav = self.command(Phase::Steer, self.cfg.steer_speed_m_s, index, now);
                nav.turn_angle_rad = angle_rad;
                nav.turn_plane_rad = plane_rad;
                nav.bend_radius_m = radius_m;
                nav.turn_start_m = start;
                nav
            }
            Maneuver::End => self.hold(now),
        }
    }

    /// Reads the controller's error check for the turn being steered: complete, overshoot
    /// (reported), no progress (the mission fails).
    pub(super) fn watch_turn(&mut self, ctl: &ControllerStatus, now: u64) -> Option<NavCommand> {
        let stop = self.stops.get(self.target)?;
        if !matches!(stop.maneuver, Maneuver::Turn { .. }) || ctl.config_index != stop.index {
            return None;
        }
        let Mode::Steering {
            turn_start_m: Some(_),
            turn_done,
            overshoot,
        } = &mut self.mode
        else {
            return None;
        };
        match TurnStatus::from_u8(ctl.turn_status) {
            Some(TurnStatus::Complete) => *turn_done = true,
            Some(TurnStatus::Overshoot) if !*overshoot => {
                *overshoot = true;
                self.detail = fixed(format_args!(
                    "{} turn overshoot at {:.2} m: {:.0} of {:.0} deg",
                    label(stop),
                    self.last_s,
                    f64::from(ctl.turn_reached_rad).to_degrees(),
                    f64::from(ctl.turn_target_rad).to_degrees()
                ));
            }
            Some(TurnStatus::NoProgress) if !*turn_done => {
                let (s, std) = (self.last_s, self.last_std);
                let reached = f64::from(ctl.turn_reached_rad).to_degrees();
                let target = f64::from(ctl.turn_target_rad).to_degrees();
                let label = label(stop);
                return Some(self.fail(
                    now,
                    format_args!(
                        "no progress in the {label} turn at {s:.2} m (std {std:.3}): {reached:.0} of {target:.0} deg"
                    ),
                ));
            }
            _ => {}
        }
        None
    }

    /// Whether the controller is inside the turn being steered (the hold is deferred).
    pub(super) fn turning(&self, ctl: &ControllerStatus) -> bool {
        let Mode::Steering {
            turn_start_m: Some(_),
            turn_done: false,
            ..
        } = self.mode
        else {
            return false;
        };
        let Some(stop) = self.stops.get(self.target) else {
            return false;
        };
        matches!(stop.maneuver, Maneuver::Turn { .. })
            && ctl.config_index == stop.index
            && matches!(
                TurnStatus::from_u8(ctl.turn_status),
                Some(TurnStatus::Turning | TurnStatus::Overshoot)
            )
    }

    /// After a hold the controller restarts the turn from where it is: its start is measured
    /// again when phase 3 is next commanded.
    pub(super) fn forget_turn_start(&mut self) {
        if let Mode::Steering {
            turn_start_m,
            turn_done: false,
            ..
        } = &mut self.mode
        {
            *turn_start_m = None;
        }
    }
}
