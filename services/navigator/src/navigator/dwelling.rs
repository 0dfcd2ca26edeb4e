//! Stopping and Dwelling at a stop: settling on the mark (creeping back onto it when the
//! robot stopped off it), the stop record, the dwell and its measurement events, then the
//! hand-over to Steering (or completion at B).

use pipebot_msgs::{
    ControllerStatus, Header, MeasureEvent, MeasurementState, NavCommand, Phase, PoseEstimate,
};

use super::{Mode, Navigator, StopRecord, kind_word, label, secs};
use crate::plan::Maneuver;
use crate::text::fixed;

impl Navigator {
    /// Phase 1 at the mark until the robot is still; then the dwell begins.
    pub(super) fn stopping(
        &mut self,
        pose: &PoseEstimate,
        ctl: &ControllerStatus,
        now: u64,
        lost: bool,
        measure: &mut Option<MeasureEvent>,
    ) -> NavCommand {
        let Mode::Stopping {
            since_ns,
            at_m,
            speed_m_s,
            repositions,
            correcting,
        } = self.mode
        else {
            return self.hold(now);
        };
        if lost {
            return self.hold(now);
        }
        let err = self.stops[self.target].mark_m - pose.arc_length_m;
        if correcting {
            // Creep onto the mark (either way), then settle again.
            if err.abs() <= 0.25 * self.opts.mark_tolerance_m
                || secs(now.saturating_sub(since_ns)) >= 10.0
            {
                self.mode = Mode::Stopping {
                    since_ns: now,
                    at_m,
                    speed_m_s,
                    repositions,
                    correcting: false,
                };
                return self.hold(now);
            }
            let slow = self.cfg.approach_speed_m_s;
            let v = (2.0 * err).clamp(-slow, slow);
            let v = if v.abs() < 0.01 {
                0.01f64.copysign(err)
            } else {
                v
            };
            return self.command(Phase::Track, v, u32::MAX, now);
        }
        let still = pose.speed_m_s.abs() <= self.opts.settled_speed_m_s
            && f64::from(ctl.speed_m_s).abs() <= self.opts.settled_speed_m_s;
        let timed_out = secs(now.saturating_sub(since_ns)) >= self.opts.settle_timeout_s;
        // A correction needs an estimate that can tell the robot is off: a sure one, or one
        // that puts the robot off by more than 3σ of itself (a watchdog retry drives a freed
        // robot on at its own speed, past the mark: world 249, 155 mm past with σ 17 mm).
        let off_for_sure = pose.std_m < self.opts.reposition_std_m || err.abs() > 3.0 * pose.std_m;
        if still
            && err.abs() > self.opts.mark_tolerance_m
            && off_for_sure
            && repositions < self.opts.max_repositions
        {
            self.mode = Mode::Stopping {
                since_ns: now,
                at_m,
                speed_m_s,
                repositions: repositions + 1,
                correcting: true,
            };
            return self.hold(now);
        }
        if (still || timed_out) && self.reverse {
            // A stop on the way back only steadies the robot for the turn behind it.
            self.mode = Mode::Dwelling { since_ns: now };
        } else if still || timed_out {
            let stop = &self.stops[self.target];
            let elapsed_s = secs(now.saturating_sub(self.start_ns));
            self.records.push(StopRecord {
                config_index: stop.index,
                planned_m: stop.mark_m,
                commanded_at_m: at_m,
                commanded_speed_m_s: speed_m_s,
                estimated_m: pose.arc_length_m,
                std_m: pose.std_m,
                stamp_ns: now,
                elapsed_s,
            });
            self.detail = if stop.measure.is_empty() {
                fixed(format_args!(
                    "dwelling at {} for {:.0} s",
                    label(stop),
                    stop.dwell_s
                ))
            } else {
                fixed(format_args!(
                    "dwelling at {}: {} for {:.0} s",
                    label(stop),
                    stop.measure,
                    stop.dwell_s
                ))
            };
            *measure = Some(self.measure_event(1, now));
            self.dwell_stamp_ns = now;
            self.measured = None;
            self.mode = Mode::Dwelling { since_ns: now };
        }
        self.hold(now)
    }

    /// Phase 1 for the dwell; then steering (or, at B, completion).
    pub(super) fn dwelling(
        &mut self,
        pose: &PoseEstimate,
        now: u64,
        lost: bool,
        measure: &mut Option<MeasureEvent>,
    ) -> NavCommand {
        let Mode::Dwelling { since_ns } = self.mode else {
            return self.hold(now);
        };
        let stop = &self.stops[self.target];
        let dwelt_s = secs(now.saturating_sub(since_ns));
        if dwelt_s < stop.dwell_s {
            return self.hold(now);
        }
        if self.opts.wait_for_measurement && !stop.measure.is_empty() && !self.reverse {
            // At least the map's dwell, then until the measurement is over or the cap.
            let cap_s = if self.cfg.max_dwell_s > 0.0 {
                self.cfg.max_dwell_s
            } else {
                self.opts.measurement_wait_max_s
            };
            match self.measured.and_then(|m| m.state.get()) {
                Some(MeasurementState::Done) => self.waits.done += 1,
                Some(MeasurementState::Aborted) => self.waits.aborted += 1,
                _ if dwelt_s >= cap_s => self.waits.capped += 1,
                _ => return self.hold(now),
            }
        }
        if self.reverse {
            if stop.is_end() {
                return self.returned(now);
            }
        } else {
            *measure = Some(self.measure_event(0, now));
        }
        let stop = &self.stops[self.target];
        if stop.is_end() {
            let (s, std) = (self.last_s, self.last_std);
            self.end(
                Mode::Completed,
                now,
                format_args!("completed at B: {s:.2} m, std {std:.3} m"),
            );
            return self.hold(now);
        }
        self.mode = Mode::Steering {
            turn_start_m: None,
            turn_done: false,
            overshoot: false,
        };
        self.detail = match stop.maneuver {
            Maneuver::Turn { angle_rad, .. } => fixed(format_args!(
                "steering through {}: {} {:.0} deg {}",
                label(stop),
                kind_word(stop.kind),
                angle_rad.to_degrees(),
                stop.way
            )),
            _ => fixed(format_args!("passing {}: tee straight on", label(stop))),
        };
        self.steer(pose, now, lost)
    }

    pub(super) fn measure_event(&self, started: u8, now: u64) -> MeasureEvent {
        let stop = &self.stops[self.target];
        MeasureEvent {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            arc_length_m: self.last_s,
            std_m: self.last_std,
            dwell_s: stop.dwell_s,
            config_index: stop.index,
            started,
            reserved: [0; 3],
            measure: stop.measure,
        }
    }
}
