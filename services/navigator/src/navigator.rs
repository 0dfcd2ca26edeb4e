//! The mission state machine.

use core::fmt;

use pipebot_config::{MissionConfig, RobotConfig};
use pipebot_msgs::{
    ConfigKind, ControllerStatus, FixedStr, Header, LocalizerState, MeasureEvent, MissionState,
    MissionStatus, NavCommand, Phase, PoseEstimate, TurnStatus,
};
use pipebot_route::RouteMap;

use crate::MissionError;
use crate::plan::{Maneuver, Stop, check_route, plan};
use crate::text::fixed;

mod exit;
mod safety;
use exit::ExitView;
pub use exit::REVERSE_INDEX_BIT;
pub use safety::SAFETY_STALE_NS;
use safety::SafetyView;

/// How long the navigator holds for a lost localizer before it fails the mission, s.
pub const LOST_TIMEOUT_S: f64 = 30.0;

/// Tuning of the navigator that is not in `[mission]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavigatorOptions {
    /// How long to hold for a lost localizer before failing, s.
    pub lost_timeout_s: f64,
    /// Deceleration the approach zone allows for, m/s² (the controller's speed slope limit,
    /// `control.max_accel_m_s2`).
    pub brake_decel_m_s2: f64,
    /// Below this speed (estimate and odometry) the robot counts as stopped and the dwell
    /// begins, m/s.
    pub settled_speed_m_s: f64,
    /// The dwell begins at the latest this long after phase 1 was commanded, s.
    pub settle_timeout_s: f64,
    /// Once still, a stop further than this from its mark is corrected by a slow move, m.
    pub mark_tolerance_m: f64,
    /// The correction is made only when the estimate is this sure, m (std).
    pub reposition_std_m: f64,
    /// Corrections per stop at most.
    pub max_repositions: u32,
    /// A fix after a loss is accepted only within this of the last fix carried on by the
    /// odometry (plus 3σ of each and 5 % of the odometry), m; see [`Navigator::step`].
    pub refix_margin_m: f64,
}

impl Default for NavigatorOptions {
    fn default() -> Self {
        Self {
            lost_timeout_s: LOST_TIMEOUT_S,
            brake_decel_m_s2: 0.5,
            settled_speed_m_s: 0.01,
            settle_timeout_s: 2.0,
            mark_tolerance_m: 0.008,
            reposition_std_m: 0.015,
            max_repositions: 3,
            refix_margin_m: 0.05,
        }
    }
}

/// What one [`Navigator::step`] produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavOutput {
    /// The command for the controller (`pipebot/nav`).
    pub nav: NavCommand,
    /// The mission status (`pipebot/mission/status`).
    pub status: MissionStatus,
    /// At a dwell's start (`started` = 1) and end (0): the measurement hook
    /// (`pipebot/mission/measure`).
    pub measure: Option<MeasureEvent>,
}

/// One stop of a mission, for its summary (to compare against the simulator's truth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopRecord {
    /// Configuration index; the configuration count for B.
    pub config_index: u32,
    /// The planned stop mark, m from A (start − stop distance).
    pub planned_m: f64,
    /// Estimated arc length when phase 1 was commanded, m.
    pub commanded_at_m: f64,
    /// Estimated speed when phase 1 was commanded, m/s.
    pub commanded_speed_m_s: f64,
    /// Estimated arc length once stopped (the dwell's start), m.
    pub estimated_m: f64,
    /// Its standard deviation, m.
    pub std_m: f64,
    /// Time of the dwell's start, ns (the `now_ns` of [`Navigator::step`]).
    pub stamp_ns: u64,
    /// Time since the mission started, s.
    pub elapsed_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Idle,
    Starting,
    Travelling {
        /// Slowed to the approach speed for the current stop (latched).
        approach: bool,
    },
    /// Phase 1 commanded at a stop mark, waiting for the robot to be still; or, once still
    /// and sure it stopped off the mark, creeping back onto it (`correcting`).
    Stopping {
        since_ns: u64,
        at_m: f64,
        speed_m_s: f64,
        repositions: u32,
        correcting: bool,
    },
    Dwelling {
        since_ns: u64,
    },
    Steering {
        /// `turn_start_m` of the current phase-3 engagement; `None` until it is first
        /// commanded (again after a hold).
        turn_start_m: Option<f64>,
        /// The controller reported the turn complete.
        turn_done: bool,
        /// An overshoot was reported in the detail.
        overshoot: bool,
    },
    Completed,
    Failed,
    Aborted,
    /// Back at A after a return (battery).
    Returned,
}

impl Mode {
    fn is_active(self) -> bool {
        matches!(
            self,
            Mode::Starting
                | Mode::Travelling { .. }
                | Mode::Stopping { .. }
                | Mode::Dwelling { .. }
                | Mode::Steering { .. }
        )
    }

    fn is_ended(self) -> bool {
        matches!(
            self,
            Mode::Completed | Mode::Failed | Mode::Aborted | Mode::Returned
        )
    }

    fn base_state(self) -> MissionState {
        match self {
            Mode::Idle => MissionState::Idle,
            Mode::Starting => MissionState::Starting,
            Mode::Travelling { .. } => MissionState::Travelling,
            Mode::Stopping { .. } | Mode::Dwelling { .. } => MissionState::Dwelling,
            Mode::Steering { .. } => MissionState::Steering,
            Mode::Completed => MissionState::Completed,
            Mode::Failed => MissionState::Failed,
            Mode::Aborted => MissionState::Aborted,
            Mode::Returned => MissionState::Returned,
        }
    }
}

/// `CT3` for a configuration, `B` for the end.
#[derive(Clone, Copy)]
struct Label {
    index: u32,
    end: bool,
    insertion: bool,
}

fn label(stop: &Stop) -> Label {
    Label {
        index: stop.index,
        end: stop.is_end(),
        insertion: stop.kind == ConfigKind::Insertion,
    }
}

impl fmt::Display for Label {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.insertion {
            f.write_str("A")
        } else if self.end {
            f.write_str("B")
        } else {
            write!(f, "CT{}", (self.index & !REVERSE_INDEX_BIT) + 1)
        }
    }
}

/// The map's word for a configuration kind.
fn kind_word(kind: ConfigKind) -> &'static str {
    match kind {
        ConfigKind::Bend => "bend",
        ConfigKind::Tee => "tee",
        ConfigKind::Extraction => "end",
        ConfigKind::Insertion => "insertion",
        ConfigKind::None => "none",
    }
}

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The mission state machine (see the crate docs for the diagram).
#[derive(Debug, Clone)]
pub struct Navigator {
    cfg: MissionConfig,
    robot: RobotConfig,
    opts: NavigatorOptions,
    route: Option<RouteMap>,
    stops: Vec<Stop>,
    records: Vec<StopRecord>,
    mode: Mode,
    /// Index into `stops` of the stop being approached, made or steered away from.
    target: usize,
    speed_m_s: f64,
    mission_id: u32,
    start_ns: u64,
    end_ns: Option<u64>,
    paused_since: Option<u64>,
    /// The last step held the robot for the pause (not deferred by a turn).
    pause_held: bool,
    lost_since: Option<u64>,
    /// The last fix before the loss and its σ, m.
    lost_fix: (f64, f64),
    /// While lost: the odometry's distance since the loss (the estimate's speed integrated),
    /// m, and the time of the last step it was integrated to.
    lost_odometry_m: f64,
    lost_step_ns: u64,
    /// Starting on an unconverged estimate: when the robot began holding at the first stop's
    /// mark for the filter to converge (see [`Navigator::seek`]).
    seek_hold_since: Option<u64>,
    /// Starting: phase 2 has been commanded while the estimate converges.
    seeking: bool,
    /// The last step found the controller inside a turn.
    in_turn: bool,
    last_s: f64,
    last_std: f64,
    detail: FixedStr<64>,
    pending_measure: Option<MeasureEvent>,
    status: MissionStatus,
    /// What the watchdog says (arming, recovery setpoints), and the pause it caused.
    safety: SafetyView,
    /// Heading back to A (a battery return): `stops` is the way back in the mirrored
    /// coordinate −s, so the travel, stop and steer logic runs unchanged; see `exit`.
    reverse: bool,
    /// The return the watchdog asked for.
    exit: ExitView,
}

impl Navigator {
    /// A navigator without a mission, for `cfg` (`[mission]`) and the robot `robot`
    /// (`[robot]`: the pipe diameters and arm geometry a route must fit).
    pub fn new(cfg: &MissionConfig, robot: &RobotConfig) -> Self {
        Self::with_options(cfg, robot, NavigatorOptions::default())
    }

    /// Like [`Navigator::new`] with explicit [`NavigatorOptions`].
    pub fn with_options(cfg: &MissionConfig, robot: &RobotConfig, opts: NavigatorOptions) -> Self {
        let mut nav = Self {
            cfg: cfg.clone(),
            robot: robot.clone(),
            opts,
            route: None,
            stops: Vec::new(),
            records: Vec::new(),
            mode: Mode::Idle,
            target: 0,
            speed_m_s: cfg.speed_m_s,
            mission_id: 0,
            start_ns: 0,
            end_ns: None,
            paused_since: None,
            pause_held: false,
            lost_since: None,
            lost_fix: (0.0, 0.0),
            lost_odometry_m: 0.0,
            lost_step_ns: 0,
            seek_hold_since: None,
            seeking: false,
            in_turn: false,
            last_s: 0.0,
            last_std: 0.0,
            detail: FixedStr::new("no mission"),
            pending_measure: None,
            status: MissionStatus::default(),
            safety: SafetyView::default(),
            reverse: false,
            exit: ExitView::default(),
        };
        nav.refresh_status(0);
        nav
    }

    /// Starts a mission on `route` at the configured speed (see
    /// [`Navigator::start_with_speed`]).
    pub fn start(&mut self, route: RouteMap, now_ns: u64) -> Result<(), MissionError> {
        self.start_with_speed(route, 0.0, now_ns)
    }

    /// Starts a mission on `route` along straights at `speed_m_s`, m/s (0: the configured
    /// `mission.speed_m_s`). Refused while a mission is under way (abort it first), for a
    /// speed that is not 0 or within 0 < speed ≤ [`MAX_REQUEST_SPEED_M_S`](crate::MAX_REQUEST_SPEED_M_S)
    /// (NaN included) and for a route that does not fit the robot ([`check_route`]); a
    /// refusal leaves the current state and puts the reason in the status's detail.
    pub fn start_with_speed(
        &mut self,
        route: RouteMap,
        speed_m_s: f64,
        now_ns: u64,
    ) -> Result<(), MissionError> {
        self.can_start()?;
        let speed_ok =
            speed_m_s == 0.0 || (speed_m_s > 0.0 && speed_m_s <= crate::MAX_REQUEST_SPEED_M_S);
        if !speed_ok {
            let e = MissionError::SpeedOutOfRange { speed_m_s };
            self.detail = FixedStr::new(&e.to_string());
            self.refresh_status(now_ns);
            return Err(e);
        }
        if let Err(e) = check_route(&self.robot, &route) {
            self.detail = FixedStr::new(&e.to_string());
            self.refresh_status(now_ns);
            return Err(e);
        }
        self.speed_m_s = if speed_m_s > 0.0 {
            speed_m_s
        } else {
            self.cfg.speed_m_s
        };
        self.stops = plan(&route, self.cfg.max_dwell_s);
        self.records = Vec::with_capacity(self.stops.len());
        self.route = Some(route);
        self.mission_id = self.mission_id.wrapping_add(1);
        self.start_ns = now_ns;
        self.end_ns = None;
        self.paused_since = None;
        self.pause_held = false;
        self.lost_since = None;
        self.seek_hold_since = None;
        self.seeking = false;
        self.in_turn = false;
        self.pending_measure = None;
        self.reverse = false;
        self.exit = ExitView::default();
        self.last_s = 0.0;
        self.last_std = 0.0;
        self.target = self.first_target(0.0);
        self.mode = Mode::Starting;
        self.detail = FixedStr::new("starting: waiting for a converged pose");
        self.refresh_status(now_ns);
        Ok(())
    }

    /// Caps each dwell of the missions started from now on at `max_dwell_s`, s (0: as the map
    /// says; `[mission] max_dwell_s`): a simulation that runs several missions on one
    /// navigator, as the daemon does, sets its cap without a new navigator.
    pub fn set_max_dwell_s(&mut self, max_dwell_s: f64) {
        self.cfg.max_dwell_s = max_dwell_s;
    }

    /// Whether a start would be taken now: refused while a mission is under way (abort it
    /// first); a route is then still to be checked ([`check_route`]).
    pub fn can_start(&self) -> Result<(), MissionError> {
        if self.mode.is_active() {
            return Err(MissionError::Busy {
                state: self.state(),
            });
        }
        Ok(())
    }

    /// Pauses the mission: phase 1 where the robot is, until [`Navigator::resume`]. Inside a
    /// turn the hold begins when the turn completes (see the crate docs).
    pub fn pause(&mut self, now_ns: u64) -> Result<(), MissionError> {
        self.check_running()?;
        if self.paused_since.is_some() {
            return Err(MissionError::AlreadyPaused);
        }
        self.paused_since = Some(now_ns);
        self.pause_held = false;
        if self.in_turn {
            let stop = &self.stops[self.target];
            self.detail = fixed(format_args!(
                "pause pending: finishing the {} turn",
                label(stop)
            ));
        } else {
            self.detail = fixed(format_args!("paused at {:.2} m", self.real_s()));
        }
        self.refresh_status(now_ns);
        Ok(())
    }

    /// Resumes a paused mission in the state it was paused in (a dwell goes on for what was
    /// left of it).
    pub fn resume(&mut self, now_ns: u64) -> Result<(), MissionError> {
        self.check_running()?;
        let Some(since) = self.paused_since.take() else {
            return Err(MissionError::NotPaused);
        };
        let paused = now_ns.saturating_sub(since);
        match &mut self.mode {
            Mode::Stopping { since_ns, .. } | Mode::Dwelling { since_ns } => {
                *since_ns = since_ns.saturating_add(paused);
            }
            _ => {}
        }
        self.pause_held = false;
        self.detail = fixed(format_args!("resumed at {:.2} m", self.real_s()));
        self.refresh_status(now_ns);
        Ok(())
    }

    /// Aborts the mission: phase 1 (stabilised) from now on, state Aborted.
    pub fn abort(&mut self, now_ns: u64) -> Result<(), MissionError> {
        self.check_running()?;
        let s = self.real_s();
        self.end(Mode::Aborted, now_ns, format_args!("aborted at {s:.2} m"));
        self.refresh_status(now_ns);
        Ok(())
    }

    /// The mission status as of the last step or request.
    pub fn status(&self) -> MissionStatus {
        self.status
    }

    /// The mission state as of the last step or request.
    pub fn state(&self) -> MissionState {
        self.status.state.get().unwrap_or(MissionState::Idle)
    }

    /// The stops made so far in this mission, in order (B last once reached).
    pub fn stops(&self) -> &[StopRecord] {
        &self.records
    }

    /// The robot a route must fit (`[robot]`).
    pub fn robot(&self) -> &RobotConfig {
        &self.robot
    }

    /// The route of the current (or last) mission.
    pub fn route(&self) -> Option<&RouteMap> {
        self.route.as_ref()
    }

    /// The mission's speed along straights, m/s.
    pub fn speed_m_s(&self) -> f64 {
        self.speed_m_s
    }

    /// One step at the pose rate: the latest pose estimate and controller status, and the
    /// current time `now_ns` (monotonic, ns). Does not allocate, but for the one plan of the
    /// way back when a return to A begins.
    pub fn step(&mut self, pose: &PoseEstimate, ctl: &ControllerStatus, now_ns: u64) -> NavOutput {
        let mut measure = self.pending_measure.take();
        let mirrored;
        let pose = if self.reverse {
            mirrored = exit::mirror(pose);
            &mirrored
        } else {
            pose
        };
        let finite =
            pose.arc_length_m.is_finite() && pose.std_m.is_finite() && pose.speed_m_s.is_finite();
        let loc = pose.state.get();
        let usable = finite
            && matches!(
                loc,
                Some(LocalizerState::Tracking | LocalizerState::Converging)
            );
        let tracking = finite && loc == Some(LocalizerState::Tracking);
        if usable {
            self.last_s = pose.arc_length_m;
            self.last_std = pose.std_m;
        }
        self.follow_safety(now_ns);
        self.follow_exit(now_ns, &mut measure);
        let mut nav = match self.mode {
            Mode::Idle => self.command(Phase::Idle, 0.0, u32::MAX, now_ns),
            m if m.is_ended() => self.hold(now_ns),
            _ => self.step_active(pose, ctl, now_ns, usable, tracking, &mut measure),
        };
        self.recovery_override(&mut nav, now_ns);
        self.refresh_status(now_ns);
        NavOutput {
            nav,
            status: self.status,
            measure,
        }
    }

    fn step_active(
        &mut self,
        pose: &PoseEstimate,
        ctl: &ControllerStatus,
        now: u64,
        usable: bool,
        tracking: bool,
        measure: &mut Option<MeasureEvent>,
    ) -> NavCommand {
        // The controller's error check on the turn being steered.
        if let Some(cmd) = self.watch_turn(ctl, now) {
            return cmd;
        }
        // The localizer: hold while it is lost, fail when it stays lost or comes back
        // somewhere else. The position named is the last fix before the loss, not where the
        // robot is: a loss means it is not where the filter thought. Not while the watchdog
        // recovers a stuck robot: wheels spinning or sliding then move the odometry and not the
        // robot, the filter disagrees with its own motion model by design, and the recovery's
        // outcome (freed, or a safe stop) is the watchdog's to decide.
        if self.mode != Mode::Starting && !self.safety_recovering(now) {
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
                        return self.fail(
                            now,
                            format_args!(
                                "localizer lost at {s:.2} m (std {std:.3} m) for {waited:.0} s: stopped"
                            ),
                        );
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
                        return cmd;
                    }
                    self.detail = fixed(format_args!(
                        "localizer recovered at {:.2} m",
                        pose.arc_length_m
                    ));
                }
            }
        }
        let lost = self.lost_since.is_some();
        self.in_turn = self.turning(ctl);
        if self.paused_since.is_some() && !self.in_turn {
            if !self.pause_held {
                self.pause_held = true;
                self.detail = fixed(format_args!("paused at {:.2} m", self.last_s));
            }
            self.forget_turn_start();
            return self.hold(now);
        }
        match self.mode {
            Mode::Starting => {
                if tracking && pose.converged == 1 {
                    self.target = self.first_target(pose.arc_length_m);
                    self.mode = Mode::Travelling { approach: false };
                    self.detail_travelling();
                    self.travel(pose, now, lost)
                } else if usable {
                    self.seek(pose, now)
                } else {
                    self.hold(now)
                }
            }
            Mode::Travelling { .. } => self.travel(pose, now, lost),
            Mode::Stopping { .. } => self.stopping(pose, ctl, now, lost, measure),
            Mode::Dwelling { .. } => self.dwelling(pose, now, lost, measure),
            Mode::Steering { .. } => self.steer(pose, now, lost),
            _ => self.hold(now),
        }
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
    fn check_refix(&mut self, pose: &PoseEstimate, now: u64) -> Option<NavCommand> {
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
    fn seek(&mut self, pose: &PoseEstimate, now: u64) -> NavCommand {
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

    /// Phase 2 towards the current stop, slowing for it and stopping at its mark.
    fn travel(&mut self, pose: &PoseEstimate, now: u64, lost: bool) -> NavCommand {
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

    /// Phase 1 at the mark until the robot is still; then the dwell begins.
    fn stopping(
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
        if still
            && err.abs() > self.opts.mark_tolerance_m
            && pose.std_m < self.opts.reposition_std_m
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
            self.mode = Mode::Dwelling { since_ns: now };
        }
        self.hold(now)
    }

    /// Phase 1 for the dwell; then steering (or, at B, completion).
    fn dwelling(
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
        if secs(now.saturating_sub(since_ns)) < stop.dwell_s {
            return self.hold(now);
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

    /// Phase 3 through a turn (phase 2 at the steering speed through a tee straight on) until
    /// the estimate passes the configuration's end and the controller reports the turn done.
    fn steer(&mut self, pose: &PoseEstimate, now: u64, lost: bool) -> NavCommand {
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

    /// From a configuration's end to the next stop.
    fn next_stop(&mut self, pose: &PoseEstimate, now: u64, lost: bool) -> NavCommand {
        self.target = (self.target + 1).min(self.stops.len() - 1);
        self.mode = Mode::Travelling { approach: false };
        self.detail_travelling();
        self.travel(pose, now, lost)
    }

    /// Reads the controller's error check for the turn being steered: complete, overshoot
    /// (reported), no progress (the mission fails).
    fn watch_turn(&mut self, ctl: &ControllerStatus, now: u64) -> Option<NavCommand> {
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
    fn turning(&self, ctl: &ControllerStatus) -> bool {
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
    fn forget_turn_start(&mut self) {
        if let Mode::Steering {
            turn_start_m,
            turn_done: false,
            ..
        } = &mut self.mode
        {
            *turn_start_m = None;
        }
    }

    fn fail(&mut self, now: u64, why: fmt::Arguments<'_>) -> NavCommand {
        self.end(Mode::Failed, now, why);
        self.hold(now)
    }

    fn end(&mut self, mode: Mode, now: u64, why: fmt::Arguments<'_>) {
        if matches!(self.mode, Mode::Dwelling { .. }) && mode != Mode::Completed {
            // The measurement is cut short: close it.
            self.pending_measure = Some(self.measure_event(0, now));
        }
        self.detail = fixed(why);
        self.mode = mode;
        self.end_ns = Some(now);
        self.paused_since = None;
        self.pause_held = false;
        self.in_turn = false;
    }

    fn check_running(&self) -> Result<(), MissionError> {
        match self.mode {
            Mode::Idle => Err(MissionError::NoMission),
            m if m.is_ended() => Err(MissionError::Ended {
                state: m.base_state(),
            }),
            _ => Ok(()),
        }
    }

    /// The first stop ahead of `s`: the first configuration not yet entered, or B.
    fn first_target(&self, s: f64) -> usize {
        self.stops
            .iter()
            .position(|st| st.is_end() || st.start_m > s)
            .unwrap_or(self.stops.len().saturating_sub(1))
    }

    fn detail_travelling(&mut self) {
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

    fn measure_event(&self, started: u8, now: u64) -> MeasureEvent {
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

    /// Phase 1 where the robot is.
    fn hold(&self, now: u64) -> NavCommand {
        let index = match self.mode {
            Mode::Stopping { .. } | Mode::Dwelling { .. } | Mode::Steering { .. } => self
                .stops
                .get(self.target)
                .filter(|st| !st.is_end())
                .map_or(u32::MAX, |st| st.index),
            _ => u32::MAX,
        };
        self.command(Phase::Stabilise, 0.0, index, now)
    }

    fn command(&self, phase: Phase, speed_m_s: f64, config_index: u32, now: u64) -> NavCommand {
        let diameter_m = match (&self.route, phase) {
            (_, Phase::Idle) | (None, _) => 0.0,
            (Some(route), _) => {
                let s = self.real_s().clamp(0.0, route.total_length_m());
                route.diameter_at(s).unwrap_or(route.diameter_m())
            }
        };
        let speed_m_s = if self.reverse { -speed_m_s } else { speed_m_s };
        NavCommand {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            speed_m_s,
            hold_arc_length_m: f64::NAN,
            turn_angle_rad: 0.0,
            turn_plane_rad: 0.0,
            bend_radius_m: 0.0,
            turn_start_m: 0.0,
            diameter_m,
            config_index,
            phase: phase.into(),
            reserved: [0; 3],
            effort: self.cfg.cruise_effort as f32,
            reserved2: 0,
        }
    }

    /// Remaining time to B, s: the distance to each stop mark at the mission speed, each
    /// configuration from its mark to its end at the steering speed, and the dwells left.
    fn eta_s(&self, now: u64) -> f64 {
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

    fn refresh_status(&mut self, now: u64) {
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
