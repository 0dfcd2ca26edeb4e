//! Starting: driving on an unconverged estimate towards the first stop until the localizer
//! converges (or holding at its mark, and failing after `lost_timeout_s`), and choosing the
//! first stop ahead once it has.

use pipebot_msgs::{NavCommand, Phase, PoseEstimate};

use super::{Navigator, label, secs};
use crate::text::fixed;

impl Navigator {
    /// Starting on an estimate that has not converged (a global start: the position unknown
    /// along the first segment). A robot that stands still sees nothing new — with no wall in
    /// range, or a wall further than σ_map × distance allows, the filter cannot converge — so
    /// it drives on in phase 2 towards the first stop while the filter converges: at the
    /// mission speed while even the far side of the estimate (mean + 3σ) is short of the
    /// stop's approach zone, at the approach speed from there. Once the estimate reaches the
    /// stop's mark unconverged it holds in phase 1 — no stop is made, and no measurement
    /// started, on an estimate not known to be on the mark — and after `lost_timeout_s` held
    /// there the mission fails, naming the position and σ. A converged estimate hands over to
    /// Travelling (see [`Navigator::step`]), which makes the stop.
    pub(super) fn seek(&mut self, pose: &PoseEstimate, now: u64) -> NavCommand {
        let stop = &self.stops[self.target];
        let which = label(stop);
        let mark = stop.mark_m;
        let (s, std) = (pose.arc_length_m, pose.std_m);
        if s >= mark {
            let since = match self.seek_hold_since {
                Some(t) => t,
                None => {
                    self.seek_hold_since = Some(now);
                    self.detail = fixed(format_args!(
                        "starting: at {which} mark, std {std:.3} m: holding to converge"
                    ));
                    now
                }
            };
            let waited = secs(now.saturating_sub(since));
            if waited > self.opts.lost_timeout_s {
                return self.fail(
                    now,
                    format_args!(
                        "localizer unconverged at {which} mark {waited:.0} s: {s:.2} m, std {std:.3} m"
                    ),
                );
            }
            return self.hold(now);
        }
        if !self.seeking || self.seek_hold_since.is_some() {
            self.seeking = true;
            self.seek_hold_since = None;
            self.detail = fixed(format_args!(
                "starting: converging (std {std:.3} m), driving to {which}"
            ));
        }
        let v = pose.speed_m_s.max(0.0);
        let cruise = self.speed_m_s;
        let v_brake = cruise.max(v);
        let braking = v_brake * v_brake / (2.0 * self.opts.brake_decel_m_s2);
        let far = s + 3.0 * std;
        let speed = if mark - far > self.cfg.approach_distance_m + braking {
            cruise
        } else {
            self.cfg.approach_speed_m_s.min(cruise)
        };
        self.command(Phase::Track, speed, u32::MAX, now)
    }

    /// The first stop ahead of `s`: the first configuration not yet entered, or B.
    pub(super) fn first_target(&self, s: f64) -> usize {
        self.stops
            .iter()
            .position(|st| st.is_end() || st.start_m > s)
            .unwrap_or(self.stops.len().saturating_sub(1))
    }
}
