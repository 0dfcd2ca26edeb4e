//! The mission status the navigator publishes every step: state (a deferred pause or a lost
//! hold reads Paused), progress along the route, elapsed time and the time left to B.

use pipebot_msgs::{Header, MissionState, MissionStatus};

use super::{Mode, Navigator, REVERSE_INDEX_BIT, secs};

impl Navigator {
    /// Remaining time to B, s: the distance to each stop mark at the mission speed, each
    /// configuration from its mark to its end at the steering speed, and the dwells left.
    pub(super) fn eta_s(&self, now: u64) -> f64 {
        if !self.mode.is_active() || self.stops.is_empty() {
            return 0.0;
        }
        let now = self.paused_since.unwrap_or(now);
        let (cruise, steer) = (self.speed_m_s, self.cfg.steer_speed_m_s);
        let mut pos = self.last_s;
        let mut t = 0.0;
        for (j, stop) in self.stops.iter().enumerate().skip(self.target) {
            let here = j == self.target;
            let at_mark = here
                && matches!(
                    self.mode,
                    Mode::Stopping { .. } | Mode::Dwelling { .. } | Mode::Steering { .. }
                );
            if !at_mark {
                t += (stop.mark_m - pos).max(0.0) / cruise;
                pos = pos.max(stop.mark_m);
            }
            t += match (here, self.mode) {
                (true, Mode::Dwelling { since_ns }) => {
                    (stop.dwell_s - secs(now.saturating_sub(since_ns))).max(0.0)
                }
                (true, Mode::Steering { .. }) => 0.0,
                _ => stop.dwell_s,
            };
            if !stop.is_end() {
                t += (stop.end_m - pos.max(stop.mark_m)).max(0.0) / steer;
                pos = pos.max(stop.end_m);
            }
        }
        t
    }

    pub(super) fn refresh_status(&mut self, now: u64) {
        let route_length_m = match self.stops.last() {
            Some(b) if b.mark_m > 0.0 => b.mark_m,
            _ => self.route.as_ref().map_or(0.0, |r| r.total_length_m()),
        };
        let lost_hold = self.lost_since.is_some()
            && !self.in_turn
            && matches!(self.mode, Mode::Travelling { .. } | Mode::Steering { .. });
        let pause_hold = self.paused_since.is_some() && !self.in_turn;
        let state = if self.mode.is_active() && (pause_hold || lost_hold) {
            MissionState::Paused
        } else {
            self.mode.base_state()
        };
        let elapsed_s = match self.mode {
            Mode::Idle => 0.0,
            _ => secs(self.end_ns.unwrap_or(now).saturating_sub(self.start_ns)),
        };
        let config_index = match self.mode {
            Mode::Idle => u32::MAX,
            _ => self
                .stops
                .get(self.target)
                .map_or(u32::MAX, |st| st.index & !REVERSE_INDEX_BIT),
        };
        let progress = if route_length_m > 0.0 {
            (self.real_s() / route_length_m).clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.status = MissionStatus {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            arc_length_m: self.real_s(),
            route_length_m,
            elapsed_s,
            eta_s: self.eta_s(now),
            progress: progress as f32,
            mission_id: self.mission_id,
            config_index,
            config_count: self.stops.len().saturating_sub(1) as u32,
            stops_done: self.records.len() as u32,
            state: state.into(),
            reserved: [0; 3],
            detail: self.detail,
        };
    }
}
