//! A kinematic stand-in for the robot, the localizer and the controller, to drive the
//! navigator with synthetic poses and controller statuses.
#![allow(dead_code)]

use pipebot_config::{MissionConfig, RobotConfig};
use pipebot_msgs::{
    ControllerStatus, LocalizerState, MissionState, NavCommand, Phase, PoseEstimate, TurnStatus,
};
use pipebot_navigator::{NavOutput, Navigator};
use pipebot_route::RouteMap;

/// Pose rate period.
pub const DT_S: f64 = 0.05;
pub const DT_NS: u64 = 50_000_000;
/// The controller's speed slope limit, m/s².
pub const ACCEL_M_S2: f64 = 0.5;

pub fn default_route() -> RouteMap {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/routes/default.toml"
    );
    RouteMap::load(path).expect("deploy/routes/default.toml loads")
}

pub fn navigator() -> Navigator {
    Navigator::new(&MissionConfig::default(), &RobotConfig::default())
}

/// The controller's phase-3 bookkeeping, as `pipebot-controller` does it: a turn starts when
/// phase 3 is entered (or the index changes) for an index not yet completed; its reference
/// enters the bend `turn_start_m` of odometry later and completes `angle × radius` after that.
#[derive(Debug, Clone, Copy)]
pub struct FakeTurn {
    pub index: u32,
    pub entry_x: f64,
    pub start_m: f64,
    pub length_m: f64,
}

#[derive(Debug, Clone)]
pub struct World {
    /// True arc length and speed.
    pub s: f64,
    pub v: f64,
    pub t_ns: u64,
    /// Localizer.
    pub std_m: f64,
    pub loc: LocalizerState,
    pub converged: bool,
    /// Before this time the localizer reports itself converging, not converged.
    pub converge_at_ns: u64,
    /// Controller.
    pub phase: Phase,
    pub turn: Option<FakeTurn>,
    pub done_index: Option<u32>,
    pub turn_status: u8,
    pub nav_index: u32,
    /// Forces the reported turn status (overshoot, no progress) while inside a bend.
    pub force_turn_status: Option<u8>,
}

impl Default for World {
    fn default() -> Self {
        Self {
            s: 0.0,
            v: 0.0,
            t_ns: 1_000_000_000,
            std_m: 0.01,
            loc: LocalizerState::Tracking,
            converged: true,
            converge_at_ns: 0,
            phase: Phase::Idle,
            turn: None,
            done_index: None,
            turn_status: TurnStatus::Inactive.code(),
            nav_index: u32::MAX,
            force_turn_status: None,
        }
    }
}

impl World {
    pub fn pose(&self) -> PoseEstimate {
        let early = self.t_ns < self.converge_at_ns;
        let loc = if early {
            LocalizerState::Converging
        } else {
            self.loc
        };
        PoseEstimate {
            arc_length_m: self.s,
            std_m: self.std_m,
            speed_m_s: self.v,
            converged: u8::from(self.converged && !early),
            state: loc.into(),
            ..PoseEstimate::default()
        }
    }

    pub fn ctl(&self) -> ControllerStatus {
        ControllerStatus {
            phase: self.phase.into(),
            turn_status: self.turn_status,
            config_index: self.nav_index,
            speed_m_s: self.v as f32,
            ..ControllerStatus::default()
        }
    }

    /// One pose period under `nav`.
    pub fn advance(&mut self, nav: &NavCommand) {
        let phase = nav.phase.get().unwrap_or(Phase::Idle);
        let target_v = match phase {
            Phase::Idle | Phase::Stabilise => 0.0,
            Phase::Track | Phase::Steer => nav.speed_m_s,
        };
        if phase == Phase::Steer {
            let new =
                self.phase != Phase::Steer || self.turn.is_none_or(|t| t.index != nav.config_index);
            if new && self.done_index != Some(nav.config_index) {
                self.turn = Some(FakeTurn {
                    index: nav.config_index,
                    entry_x: self.s,
                    start_m: nav.turn_start_m.max(0.0),
                    length_m: nav.turn_angle_rad * nav.bend_radius_m,
                });
                self.turn_status = TurnStatus::Approaching.code();
            }
        } else {
            self.turn = None;
            self.turn_status = TurnStatus::Inactive.code();
        }
        self.phase = phase;
        self.nav_index = nav.config_index;
        let dv = (target_v - self.v).clamp(-ACCEL_M_S2 * DT_S, ACCEL_M_S2 * DT_S);
        self.v += dv;
        self.s += self.v * DT_S;
        if let Some(t) = self.turn
            && self.done_index != Some(t.index)
        {
            let d = self.s - t.entry_x - t.start_m;
            self.turn_status = if d >= t.length_m {
                TurnStatus::Complete
            } else if d >= 0.0 {
                TurnStatus::Turning
            } else {
                TurnStatus::Approaching
            }
            .code();
            if let Some(forced) = self.force_turn_status
                && d >= 0.0
            {
                self.turn_status = forced;
            }
            if self.turn_status == TurnStatus::Complete.code() {
                self.done_index = Some(t.index);
            }
        }
        self.t_ns += DT_NS;
    }

    /// One navigator step followed by one world period.
    pub fn step(&mut self, nav: &mut Navigator) -> NavOutput {
        let out = nav.step(&self.pose(), &self.ctl(), self.t_ns);
        self.advance(&out.nav);
        out
    }

    /// Steps until `done` holds for an output (or `limit_s` of simulated time passes).
    pub fn run_until(
        &mut self,
        nav: &mut Navigator,
        limit_s: f64,
        mut done: impl FnMut(&NavOutput, &World) -> bool,
    ) -> Option<NavOutput> {
        let steps = (limit_s / DT_S).ceil() as usize;
        for _ in 0..steps {
            let out = self.step(nav);
            if done(&out, self) {
                return Some(out);
            }
        }
        None
    }
}

pub fn state_of(out: &NavOutput) -> MissionState {
    out.status.state.get().expect("a known state")
}

pub fn phase_of(out: &NavOutput) -> Phase {
    out.nav.phase.get().expect("a known phase")
}
