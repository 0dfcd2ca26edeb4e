//! A lost localizer: the robot holds where it is while the pose is unusable, the odometry
//! carries the last fix on, and the mission fails if the loss lasts or the fix that ends it
//! is somewhere the odometry says the robot cannot be (a kidnap, or a wrong collapse).

use pipebot_msgs::{NavCommand, PoseEstimate};

use super::{Navigator, secs};
use crate::text::fixed;

impl Navigator {
    /// While the localizer is lost: the hold begins (the last fix kept), the odometry is
    /// carried on, the mission fails after `lost_timeout_s`; when it tracks again the fix is
    /// checked against where the odometry says the robot is. `Some`: the command that ends
    /// the step (a failure); `None`: the state's own handler goes on.
    pub(super) fn follow_localizer(
        &mut self,
        pose: &PoseEstimate,
        now: u64,
        usable: bool,
        tracking: bool,
    ) -> Option<NavCommand> {
        if !usable {
            match self.lost_since {
                None => {
                    self.lost_since = Some(now);
                    self.lost_fix = (self.last_s, self.last_std);
                    self.lost_odometry_m = 0.0;
                    self.lost_step_ns = now;
                    self.detail = fixed(format_args!(
                        "localizer lost at {:.2} m: holding",
                        self.last_s
                    ));
                }
                Some(t0) if secs(now.saturating_sub(t0)) > self.opts.lost_timeout_s => {
                    let waited = secs(now.saturating_sub(t0));
                    let (s, std) = self.lost_fix;
                    return Some(self.fail(
                        now,
                        format_args!(
                            "localizer lost at {s:.2} m (std {std:.3} m) for {waited:.0} s: stopped"
                        ),
                    ));
                }
                Some(_) => {}
            }
        }
        if self.lost_since.is_some() {
            // The odometry goes on while the filter is lost (the robot brakes, or
            // finishes a turn).
            let dt = secs(now.saturating_sub(self.lost_step_ns));
            if pose.speed_m_s.is_finite() {
                self.lost_odometry_m += pose.speed_m_s * dt;
            }
            self.lost_step_ns = now;
            if tracking {
                self.lost_since = None;
                if let Some(cmd) = self.check_refix(pose, now) {
                    return Some(cmd);
                }
                self.detail = fixed(format_args!(
                    "localizer recovered at {:.2} m",
                    pose.arc_length_m
                ));
            }
        }
        None
    }

    /// A fix after a loss: accepted where the last fix carried on by the odometry since the
    /// loss says the robot is (within 3σ of each, 5 % of the odometry and
    /// `refix_margin_m`: a loss from a few misleading echoes, debris or a dropout burst, ends
    /// where it began); anywhere else the mission fails, naming both positions. The robot
    /// holds while lost, so such a fix comes from a stationary view, and a stationary view is
    /// ambiguous in a pipe — a wall, a valve or a bend's outer wall 0.7 m ahead look the same —
    /// so the filter's collapse onto one of the hypotheses its re-spread admits is chance, not
    /// evidence (on the default network 2 of 3 such fixes after a kidnap by a segment were
    /// metres off). Either the robot moved without the odometry seeing it (a kidnap: the
    /// mission's record of stops and turns no longer holds) or the fix is wrong: in both cases
    /// the mission stops for an operator. `None`: accepted.
    pub(super) fn check_refix(&mut self, pose: &PoseEstimate, now: u64) -> Option<NavCommand> {
        let (last, last_std) = self.lost_fix;
        let odometry = self.lost_odometry_m;
        let (s, std) = (pose.arc_length_m, pose.std_m);
        let off = s - (last + odometry);
        let tolerance = 3.0 * (last_std + std) + 0.05 * odometry.abs() + self.opts.refix_margin_m;
        if off.abs() <= tolerance {
            return None;
        }
        Some(self.fail(
            now,
            format_args!("localizer lost at {last:.2} m, re-fixed {off:+.2} m off at {s:.2} m"),
        ))
    }
}
