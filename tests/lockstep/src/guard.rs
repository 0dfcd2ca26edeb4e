//! The watchdog in the lockstep loop, wired as the daemon wires it: fed the wheel reports,
//! motor commands, IMU samples, controller status, ranges, poses and mission status the bus
//! would carry, deciding at `watchdog.rate_hz`, its `SafetyState` gating the motors (the motor
//! driver's gate) and reaching the navigator.
//!
//! The lockstep world has no separate processes, heartbeats or serial link: the component
//! list is empty and the link is reported up, so the failsafes judged are the robot's own
//! (stuck, sensors, attitude, battery).

use pipebot_config::Config;
use pipebot_msgs::{
    ControllerStatus, LinkState, LinkStats, MissionStatus, MotorCommand, PoseEstimate, RangeSample,
    SafetyMode, SafetyState,
};
use pipebot_watchdog::{Transition, Watchdog};

use crate::ClosedLoop;

/// One mode change of the watchdog, at simulated time.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyEvent {
    /// Simulated time, s (from the start of the run).
    pub t_s: f64,
    /// The change.
    pub transition: Transition,
}

/// The watchdog and its gate on the closed loop.
pub struct Guard {
    wd: Watchdog,
    period_ns: u64,
    next_ns: u64,
    last: Option<SafetyState>,
    events: Vec<SafetyEvent>,
    t0_ns: u64,
}

impl Guard {
    /// A watchdog of `config` (its `[watchdog]`, without components to watch).
    pub fn new(config: &Config) -> Self {
        let mut c = config.clone();
        c.watchdog.components.clear();
        Self {
            wd: Watchdog::new(&c),
            period_ns: (1e9 / c.watchdog.rate_hz) as u64,
            next_ns: 0,
            last: None,
            events: Vec::new(),
            t0_ns: 0,
        }
    }

    /// Starts at `t_ns`: the link is up, the start-up grace is over (the simulated robot
    /// starts with everything running).
    pub fn start(&mut self, t_ns: u64) {
        let link = LinkStats {
            state: LinkState::Up.into(),
            ..LinkStats::default()
        };
        self.wd.on_link(&link);
        self.wd.skip_grace(t_ns);
        self.next_ns = t_ns;
        self.t0_ns = t_ns;
    }

    /// The decision logic.
    pub fn watchdog(&self) -> &Watchdog {
        &self.wd
    }

    /// The last safety sample.
    pub fn last(&self) -> Option<&SafetyState> {
        self.last.as_ref()
    }

    /// Every mode change so far.
    pub fn events(&self) -> &[SafetyEvent] {
        &self.events
    }

    /// After a control step of `cl` (its motor command `cmd`, its `status`): feeds the
    /// samples of that step.
    pub fn on_control(&mut self, cl: &ClosedLoop, cmd: &MotorCommand, status: &ControllerStatus) {
        self.wd.on_motor_command(cmd);
        self.wd.on_wheels(cl.wheel_state());
        self.wd.on_imu(cl.imu_sample());
        self.wd.on_controller_status(status);
    }

    /// A rangefinder reading.
    pub fn on_range(&mut self, r: &RangeSample) {
        self.wd.on_range(r);
    }

    /// A pose estimate.
    pub fn on_pose(&mut self, p: &PoseEstimate) {
        self.wd.on_pose(p);
    }

    /// The navigator's status.
    pub fn on_mission(&mut self, m: &MissionStatus) {
        self.wd.on_mission(m);
    }

    /// Decides when a period has passed at `t_ns` and gates `cl` by the result; returns the
    /// new sample, if one was made.
    pub fn step(&mut self, t_ns: u64, cl: &mut ClosedLoop) -> Option<SafetyState> {
        if t_ns < self.next_ns {
            return None;
        }
        self.next_ns += self.period_ns;
        let s = self.wd.step(t_ns);
        if let Some(transition) = self.wd.take_transition() {
            self.events.push(SafetyEvent {
                t_s: t_ns.saturating_sub(self.t0_ns) as f64 * 1e-9,
                transition,
            });
        }
        cl.armed = s.armed == 1
            && matches!(
                s.mode.get(),
                Some(SafetyMode::Normal | SafetyMode::Recovering)
            );
        self.last = Some(s);
        Some(s)
    }
}
