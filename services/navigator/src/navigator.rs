//! The mission state machine.
//!
//! This file holds the states, the mission's commands (start, pause, resume, abort), the
//! step that dispatches to the state's handler, and the commands and holds every state sends.
//! Each state's handler is an `impl Navigator` of its own: `starting` (converging on the way
//! to the first stop), `travelling`, `dwelling` (stopping on the mark and the dwell),
//! `steering` (turns and the controller's turn status), `lost` (a lost localizer and the
//! re-fix check), `exit` (the battery's return), `safety` (the watchdog's state), and
//! `status` (the published mission status).

use core::fmt;

use pipebot_config::{MissionConfig, RobotConfig};
use pipebot_msgs::{
    ConfigKind, ControllerStatus, FixedStr, Header, LocalizerState, MeasureEvent, MeasurementState,
    MeasurementStatus, MissionState, MissionStatus, NavCommand, Phase, PoseEstimate,
};
use pipebot_route::RouteMap;

use crate::MissionError;
use crate::plan::{Stop, check_route, plan};
use crate::text::fixed;

mod dwelling;
mod exit;
mod lost;
mod safety;
mod starting;
mod status;
mod steering;
mod travelling;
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
    /// The correction is made only when the estimate is this sure, m (std), or puts the
    /// robot off the mark by more than 3σ of itself.
    pub reposition_std_m: f64,
    /// Corrections per stop at most.
    pub max_repositions: u32,
    /// A fix after a loss is accepted only within this of the last fix carried on by the
    /// odometry (plus 3σ of each and 5 % of the odometry), m; see [`Navigator::step`].
    pub refix_margin_m: f64,
    /// A dwell at a stop whose map names a measurement lasts at least the map's `dwell_s`
    /// and until the measurement service reports the stop's measurement Done or Aborted
    /// (`probes.enabled`); off: the map's fixed dwell.
    pub wait_for_measurement: bool,
    /// The longest such dwell when `[mission] max_dwell_s` is 0 (no cap), s from the dwell's
    /// start: a dead measurement service costs at most this.
    pub measurement_wait_max_s: f64,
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
            wait_for_measurement: false,
            measurement_wait_max_s: 185.0,
        }
    }
}

/// How the dwells that waited for a measurement ended, since the navigator was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MeasurementWaits {
    /// The measurement service reported the stop Done.
    pub done: u64,
    /// It reported the stop Aborted.
    pub aborted: u64,
    /// Neither came by the cap (`max_dwell_s`, or `measurement_wait_max_s` without one).
    pub capped: u64,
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
    /// A turn that made no progress with the estimate allowing the robot short of the
    /// fitting: the pipe is straight here. Phase 2 at the approach speed until the pipe turns
    /// the robot in the fitting's sense (then steered from there), or until the estimate has
    /// gone `give_up_after_m` past where the turn stalled (the mission fails).
    Seeking {
        /// Where the turn stalled (the estimate), m.
        from_m: f64,
        /// How far on the fitting may be, m.
        give_up_after_m: f64,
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
                | Mode::Seeking { .. }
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
            Mode::Steering { .. } | Mode::Seeking { .. } => MissionState::Steering,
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
    /// Stops of this mission skipped because the pipe turned the robot into a fitting before
    /// its stop (see [`Navigator::entered_unseen`]).
    entered_unseen: u32,
    /// Fittings of this mission whose turn stalled short of them and were sought further on
    /// (see [`Navigator::fittings_sought`]); the last one's index.
    fittings_sought: u32,
    sought_index: Option<u32>,
    /// The target's steering began because the pipe turned the robot (the entry check), not
    /// because the estimate reached it: only such a turn a watchdog retry goes on steering.
    steering_entered: bool,
    last_s: f64,
    last_std: f64,
    detail: FixedStr<64>,
    pending_measure: Option<MeasureEvent>,
    /// The current dwell's `MeasureEvent` stamp (what the measurement's status refers to),
    /// ns, and the last status of the measurement service for it.
    dwell_stamp_ns: u64,
    measured: Option<MeasurementStatus>,
    waits: MeasurementWaits,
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
            entered_unseen: 0,
            fittings_sought: 0,
            sought_index: None,
            steering_entered: false,
            last_s: 0.0,
            last_std: 0.0,
            detail: FixedStr::new("no mission"),
            pending_measure: None,
            dwell_stamp_ns: 0,
            measured: None,
            waits: MeasurementWaits::default(),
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
        self.entered_unseen = 0;
        self.fittings_sought = 0;
        self.sought_index = None;
        self.steering_entered = false;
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

    /// Makes the dwells at stops with a measurement wait for it (see
    /// [`NavigatorOptions::wait_for_measurement`]), each at most `wait_max_s` when `[mission]
    /// max_dwell_s` sets no cap.
    pub fn set_wait_for_measurement(&mut self, on: bool, wait_max_s: f64) {
        self.opts.wait_for_measurement = on;
        self.opts.measurement_wait_max_s = wait_max_s;
    }

    /// The measurement service's status (`pipebot/measurement/status`): one for the current
    /// dwell (its `started_ns` the dwell's `MeasureEvent` stamp, its configuration index the
    /// stop's) is what a waiting dwell ends on; any other is ignored.
    pub fn on_measurement_status(&mut self, st: &MeasurementStatus) {
        let Mode::Dwelling { .. } = self.mode else {
            return;
        };
        if self.reverse {
            return;
        }
        let Some(stop) = self.stops.get(self.target) else {
            return;
        };
        if st.started_ns != self.dwell_stamp_ns || st.config_index != stop.index {
            return;
        }
        if self.opts.wait_for_measurement
            && !stop.measure.is_empty()
            && st.state.get() == Some(MeasurementState::Measuring)
            && self
                .measured
                .is_none_or(|m| m.settled != st.settled || m.total != st.total)
        {
            self.detail = fixed(format_args!(
                "measuring at {}: {}/{} settled",
                label(stop),
                st.settled,
                st.total
            ));
        }
        self.measured = Some(*st);
    }

    /// How the dwells that waited for a measurement ended so far.
    pub fn measurement_waits(&self) -> MeasurementWaits {
        self.waits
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

    /// Stops of the current (or last) mission skipped because the pipe turned the robot into a
    /// fitting before its stop: the estimate put it further on than it was, by more than the
    /// stop's distance, so the navigator steered it without the stop and its measurement;
    /// tees passed straight on before it without their stops count too.
    pub fn entered_unseen(&self) -> u32 {
        self.entered_unseen
    }

    /// Fittings of the current (or last) mission whose turn made no progress where the
    /// estimate put them while it allowed the robot to be short of them (the pipe still
    /// straight): sought further on at the approach speed instead of failing the mission.
    pub fn fittings_sought(&self) -> u32 {
        self.fittings_sought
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
        if self.mode != Mode::Starting
            && !self.safety_recovering(now)
            && let Some(cmd) = self.follow_localizer(pose, now, usable, tracking)
        {
            return cmd;
        }
        let lost = self.lost_since.is_some();
        self.in_turn = self.turning(ctl);
        if let Some(cmd) = self.entered_before_stop(pose, ctl, now, lost) {
            return cmd;
        }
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
            Mode::Seeking { .. } => self.seek_fitting(pose, now, lost),
            _ => self.hold(now),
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

    /// Phase 1 where the robot is.
    fn hold(&self, now: u64) -> NavCommand {
        let index = match self.mode {
            Mode::Stopping { .. }
            | Mode::Dwelling { .. }
            | Mode::Steering { .. }
            | Mode::Seeking { .. } => self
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
        // The pipe the command ends in: the controller levels its frame onto it after a turn.
        // Not on the way back (its turns are the mirrored ones; the frame stays the turned one).
        let pipe_inclination_rad = match (&self.route, phase) {
            _ if self.reverse => f64::NAN,
            (None, _) | (_, Phase::Idle) => f64::NAN,
            (Some(_), Phase::Steer) => self
                .stops
                .get(self.target)
                .map_or(f64::NAN, |st| st.exit_inclination_rad),
            (Some(route), _) => {
                let s = self.real_s().clamp(0.0, route.total_length_m());
                route.inclination_at(s).unwrap_or(0.0).to_radians()
            }
        };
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
            pipe_inclination_rad: pipe_inclination_rad as f32,
        }
    }
}
