//! Travelling: phase 2 along a straight towards the next stop, slowing in its approach zone
//! and handing over to Stopping at its mark (advanced by the latency when the estimate is
//! confident).

use pipebot_msgs::{NavCommand, Phase, PoseEstimate};

use super::{Mode, Navigator, label};
use crate::text::fixed;

impl Navigator {
    /// Phase 2 towards the current stop, slowing for it and stopping at its mark.
    pub(super) fn travel(&mut self, pose: &PoseEstimate, now: u64, lost: bool) -> NavCommand {
        let Mode::Travelling { approach } = self.mode else {
            return self.hold(now);
        };
        if lost {
            return self.hold(now);
        }
        let stop = &self.stops[self.target];
        let mark = stop.mark_m;
        let s = pose.arc_length_m;
        let v = pose.speed_m_s.max(0.0);
        let cruise = self.speed_m_s;
        let slow = self.cfg.approach_speed_m_s.min(cruise);
        let mut approach = approach;
        if !approach {
            let v_brake = cruise.max(v);
            let braking = v_brake * v_brake / (2.0 * self.opts.brake_decel_m_s2);
            if mark - s <= self.cfg.approach_distance_m + braking {
                approach = true;
                self.mode = Mode::Travelling { approach };
                self.detail = fixed(format_args!(
                    "approaching {} (mark {:.2} m)",
                    label(stop),
                    self.dir() * mark
                ));
            }
        }
        let confident = pose.std_m < self.cfg.stop_std_m;
        let trigger = mark - self.cfg.latency_s * v;
        if (confident && s >= trigger) || s >= mark {
            self.mode = Mode::Stopping {
                since_ns: now,
                at_m: s,
                speed_m_s: v,
                repositions: 0,
                correcting: false,
            };
            let stop = &self.stops[self.target];
            let at = self.dir() * s;
            self.detail = if confident {
                fixed(format_args!("stopping at {} ({at:.2} m)", label(stop)))
            } else {
                fixed(format_args!(
                    "stopping at {} ({at:.2} m), std {:.3} m",
                    label(stop),
                    pose.std_m
                ))
            };
            return self.hold(now);
        }
        let speed = if approach { slow } else { cruise };
        self.command(Phase::Track, speed, u32::MAX, now)
    }

    /// From a configuration's end to the next stop.
    pub(super) fn next_stop(&mut self, pose: &PoseEstimate, now: u64, lost: bool) -> NavCommand {
        self.target = (self.target + 1).min(self.stops.len() - 1);
        self.steering_entered = false;
        self.mode = Mode::Travelling { approach: false };
        self.detail_travelling();
        self.travel(pose, now, lost)
    }

    pub(super) fn detail_travelling(&mut self) {
        let stop = &self.stops[self.target];
        self.detail = fixed(format_args!(
            "{} to {} (stop at {:.2} m)",
            if self.reverse {
                "returning"
            } else {
                "travelling"
            },
            label(stop),
            self.dir() * stop.mark_m
        ));
    }
}
