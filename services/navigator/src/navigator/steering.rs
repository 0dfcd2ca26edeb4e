//! Steering through a configuration: phase 3 round a bend or into a tee's branch (phase 2
//! through a tee straight on), the turn's start measured once per engagement, and the
//! controller's turn status read back (complete, overshoot, no progress).

use pipebot_msgs::{ControllerStatus, NavCommand, Phase, PoseEstimate, TurnStatus};

use super::{Mode, Navigator, label};
use crate::plan::Maneuver;
use crate::text::fixed;

/// How far the body must have turned about the next fitting's turn axis, against the
/// controller's reference, before the navigator takes it as the pipe turning the robot, rad
/// (11.5°): a stabilised body holds within a few degrees, and the watchdog stops the robot
/// at 30°. The plant lets a body lag its pipe by up to 50° before the arms force it round, so
/// the gyro sees the fitting only once the body turns with it.
const ENTRY_TWIST_RAD: f64 = 0.2;

/// How far short of the fitting's start the estimate may be, beyond its 3σ, for a turn of the
/// body to count as that fitting, m.
const ENTRY_REACH_M: f64 = 0.1;

/// How far short of a fitting's start the estimate's 3σ must allow the robot for a turn that
/// made no progress to count as one that met a straight pipe, m: a confident robot stuck in
/// the bend fails the mission as before.
const SEEK_SHORT_M: f64 = 0.25;

/// Beyond the estimate's 3σ and the fitting's length, how much further a fitting whose turn
/// met a straight pipe is sought before the mission fails, m.
const SEEK_MARGIN_M: f64 = 0.5;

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

    /// A turning fitting the robot is already in before its stop: on a blind straight whose
    /// map length is off by more than the stop's distance, the pipe turns the robot before
    /// the estimate reaches the mark. When the body has turned `ENTRY_TWIST_RAD` about the
    /// fitting's own turn axis (in its sense) while the estimate allows the fitting (its 3σ
    /// reaches the start), the navigator steers it from here: phase 3 with the turn starting
    /// now, the controller taking the reference up to where the pipe has forced the body
    /// (`EARLY_TURN_MARGIN_RAD` in the controller). The stop and its measurement are not
    /// made (counted in [`Navigator::entered_unseen`], named in the detail): stopping in the
    /// bend would hold the body against its wall. The fitting may be beyond the target, past
    /// tees taken straight on that the estimate's 3σ also reaches (their stops are skipped
    /// too), also while passing one of them. Not on the way back to A.
    pub(super) fn entered_before_stop(
        &mut self,
        pose: &PoseEstimate,
        ctl: &ControllerStatus,
        now: u64,
        lost: bool,
    ) -> Option<NavCommand> {
        // Passing a tee straight on is phase 2 too: the next fitting may come first.
        let passing_straight = matches!(self.mode, Mode::Steering { .. })
            && matches!(
                self.stops.get(self.target).map(|s| s.maneuver),
                Some(Maneuver::Straight)
            );
        let before = passing_straight
            || matches!(
                self.mode,
                Mode::Travelling { .. }
                    | Mode::Seeking { .. }
                    | Mode::Stopping {
                        correcting: false,
                        ..
                    }
            );
        if lost || self.reverse || !before || self.paused_since.is_some() {
            return None;
        }
        // The first turning fitting from the target on, past any tee taken straight on the
        // estimate's 3σ also reaches (fittings closer together than σ: world 331's bend 0.7
        // m after a tee turned the robot while the estimate was still at the tee's stop).
        // Not past a turning one: a turn in another sense than the nearer fitting's is not
        // the farther one's.
        let s = pose.arc_length_m;
        let reach = s + 3.0 * pose.std_m + ENTRY_REACH_M;
        let (k, plane_rad) = self
            .stops
            .iter()
            .enumerate()
            .skip(self.target)
            .take_while(|(_, st)| reach >= st.start_m)
            .find_map(|(k, st)| match st.maneuver {
                Maneuver::Straight => None,
                Maneuver::Turn { plane_rad, .. } => Some(Some((k, plane_rad))),
                Maneuver::End => Some(None),
            })??;
        // The body's rotation about the turn axis (0, −sin p, cos p): the controller's pitch
        // and yaw errors are that rotation's components while it holds the straight.
        let twist = f64::from(ctl.psi_err_rad) * plane_rad.cos()
            - f64::from(ctl.phi_err_rad) * plane_rad.sin();
        if twist < ENTRY_TWIST_RAD {
            return None;
        }
        // Every stop skipped is counted: the fitting that turned the robot and the tees
        // before it passed straight on without their stops (not the target's, when it was
        // made: passing a tee, or seeking a fitting whose turn met a straight pipe).
        let stopped = passing_straight || matches!(self.mode, Mode::Seeking { .. });
        let skipped = (k - self.target + 1) as u32 - u32::from(stopped);
        self.entered_unseen = self.entered_unseen.saturating_add(skipped);
        self.target = k;
        self.steering_entered = true;
        self.mode = Mode::Steering {
            turn_start_m: Some(0.0),
            turn_done: false,
            overshoot: false,
        };
        self.detail = fixed(format_args!(
            "{} turned the robot at {:.2} m (std {:.2}): {}",
            label(&self.stops[k]),
            s,
            pose.std_m,
            if skipped == 0 {
                "steered from here"
            } else {
                "no stop"
            }
        ));
        Some(self.steer(pose, now, lost))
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
                // The estimate allows the robot well short of the fitting (its 3σ behind the
                // start by more than SEEK_SHORT_M): the turn met a straight pipe. Seek the
                // fitting further on, once.
                if s - 3.0 * std < stop.start_m - SEEK_SHORT_M
                    && self.sought_index != Some(stop.index)
                {
                    self.sought_index = Some(stop.index);
                    self.fittings_sought = self.fittings_sought.saturating_add(1);
                    self.mode = Mode::Seeking {
                        from_m: s,
                        give_up_after_m: 3.0 * std + (stop.end_m - stop.start_m) + SEEK_MARGIN_M,
                    };
                    // (The status line holds 64 characters.)
                    self.detail = fixed(format_args!(
                        "{label}: straight pipe at {s:.2} m (std {std:.3}), seeking it on"
                    ));
                    return Some(self.command(
                        Phase::Track,
                        self.cfg.approach_speed_m_s,
                        stop.index,
                        now,
                    ));
                }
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

    /// Phase 2 at the approach speed towards a fitting whose turn met a straight pipe, its
    /// reference straight again (the turn was not completed: the controller's frame never
    /// turned); [`Navigator::entered_before_stop`] steers it once the pipe turns the robot.
    pub(super) fn seek_fitting(&mut self, pose: &PoseEstimate, now: u64, lost: bool) -> NavCommand {
        let Mode::Seeking {
            from_m,
            give_up_after_m,
        } = self.mode
        else {
            return self.hold(now);
        };
        let stop = &self.stops[self.target];
        let index = stop.index;
        if lost {
            return self.hold(now);
        }
        if pose.arc_length_m - from_m > give_up_after_m {
            let label = label(stop);
            return self.fail(
                now,
                format_args!("{label} not found within {give_up_after_m:.2} m of {from_m:.2} m"),
            );
        }
        self.command(Phase::Track, self.cfg.approach_speed_m_s, index, now)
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
