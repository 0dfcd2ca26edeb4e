//! The watchdog's decision: from the latest samples, the mode (starting, normal, recovering,
//! fault, safe stop), whether the motors are armed, and what a recovery asks the navigator.
//!
//! Pure logic on the samples' own stamps and a caller-given `now`: the daemon feeds it host
//! monotonic time, the lockstep simulator simulated time.

use pipebot_config::{Config, FailsafeAction, WatchdogConfig};
use pipebot_msgs::{
    Attitude, ConfigKind, ControllerStatus, FixedStr, Heartbeat, IMU_FLAG_ACCEL_SATURATED,
    IMU_FLAG_FROZEN, IMU_FLAG_GYRO_SATURATED, ImuSample, LinkState, LinkStats, MissionState,
    MissionStatus, MotorCommand, Phase, PoseEstimate, RangeSample, RangeStatus, RecoveryStep,
    SAFETY_FLAG_ATTITUDE, SAFETY_FLAG_BATTERY, SAFETY_FLAG_COMPONENT_DEAD,
    SAFETY_FLAG_ENCODER_DROPOUT, SAFETY_FLAG_ESTIMATE_INVALID, SAFETY_FLAG_FOREIGN_PUBLISHER,
    SAFETY_FLAG_IMU_FAULT, SAFETY_FLAG_LINK_DOWN, SAFETY_FLAG_MANUAL, SAFETY_FLAG_MCU_RESET,
    SAFETY_FLAG_NO_MISSION, SAFETY_FLAG_NO_PROGRESS, SAFETY_FLAG_RANGE_SILENT, SAFETY_FLAG_RETURN,
    SAFETY_FLAG_SLIP, SAFETY_FLAG_STALL, SafetyMode, SafetyReason, SafetyState, WheelState,
};

use crate::battery::BatteryMonitor;
use crate::persist::{Persist, nanos, secs};
use crate::recovery::{Outcome, Recovery};
use crate::stuck::{ProgressMonitor, SlipDetector, StallDetector, Stuck};

/// How far the other two wheels must have turned while one encoder stayed silent, rad (a
/// quarter turn: 8 cm of travel on the paper's wheels).
const DROPOUT_TURN_RAD: f64 = 1.5;

/// An encoder counts as silent only while its motor is driven at least this share of the
/// harder-driven of the other two (by the last motor command's voltages): in a tight bend the
/// steering drives the inner wheel at a few per cent of the outer ones, and it stands still.
const DROPOUT_DRIVE_SHARE: f64 = 0.3;

/// Getting stuck again this close (pose, m) …
const REPEAT_DISTANCE_M: f64 = 0.3;
/// … this soon after a recovery freed the robot counts as the same blockage, s.
const REPEAT_WINDOW_S: f64 = 30.0;

/// A mode change, for the log.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Mode before.
    pub from: SafetyMode,
    /// Mode after.
    pub to: SafetyMode,
    /// Why.
    pub reason: SafetyReason,
    /// What, in words.
    pub detail: String,
    /// The localizer's arc length at the change, m.
    pub position_m: f64,
}

/// Counters of what the watchdog has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WatchdogStats {
    /// Stuck detections (stall, slip, no progress), including during recoveries.
    pub stuck_events: u64,
    /// Recoveries begun.
    pub recoveries: u64,
    /// Recoveries that freed the robot.
    pub recovered: u64,
    /// Safe stops.
    pub safe_stops: u64,
    /// Entries into the fault mode.
    pub faults: u64,
    /// Returns asked of the navigator (battery).
    pub returns: u64,
    /// Attitude samples with a non-finite number (quaternion, angles, rates, bias).
    pub non_finite_attitudes: u64,
    /// Pose estimates with a non-finite arc length, σ, speed or distance to the next
    /// configuration (not used: the last finite one is kept).
    pub non_finite_poses: u64,
    /// New missions the per-mission state was cleared for (see [`Watchdog::on_mission`]).
    pub new_missions: u64,
}

/// Dead nodes remembered (their ids, so a node listed dead on every scan counts once).
const MAX_DEAD_NODES: usize = 32;

/// One failsafe condition the watchdog judges each step.
#[derive(Debug, Clone, Copy)]
struct Failsafe {
    flag: u32,
    reason: SafetyReason,
    action: FailsafeAction,
}

/// The watchdog.
pub struct Watchdog {
    cfg: WatchdogConfig,
    wheel_radius_m: f64,
    start_ns: Option<u64>,
    stall: StallDetector,
    slip: SlipDetector,
    progress: ProgressMonitor,
    recovery: Recovery,
    battery: BatteryMonitor,
    pending_stuck: Option<Stuck>,
    stuck_cause: Option<Stuck>,
    /// The last recovery that succeeded: where (pose, m), when (ns) and after how many
    /// attempts, so that getting stuck again at the same place escalates instead of
    /// starting over.
    last_freed: Option<(f64, u64, u32)>,
    last_step: RecoveryStep,

    link: Option<LinkStats>,
    mcu_resets: Option<u64>,
    reset_pending: bool,
    link_up: Persist,
    last_wheels_ns: Option<u64>,
    last_imu_ns: Option<u64>,
    imu_bad: Persist,
    last_range_ns: Option<u64>,
    last_echo_ns: Option<u64>,
    echo_expected: Persist,
    enc_counts: Option<[i32; 3]>,
    enc_silent: [Persist; 3],
    /// The other two wheels' angles when wheel k's count stopped, rad.
    enc_from: [Option<(f64, f64)>; 3],
    enc_angles: [f64; 3],
    /// The last motor command's voltages, V (what each wheel is asked to turn at).
    cmd_volts: [f64; 3],
    /// The last IMU sample's turn rates about the robot's y and z axes, rad/s.
    body_rates_rad_s: [f64; 2],
    /// Where the wheels meet the wall: half the pipe diameter the controller works in, m
    /// (0: none known yet).
    contact_radius_m: f64,
    attitude_bad: Persist,
    /// Attitude samples non-finite without a break, and invalid (or non-finite) without one.
    attitude_non_finite: Persist,
    attitude_invalid: Persist,
    /// Pose estimates non-finite without a break.
    pose_non_finite: Persist,
    /// How long the attitude may stay invalid with the link up before it counts as a failed
    /// estimator, s (see [`Watchdog::attitude_invalid_limit_s`]).
    attitude_invalid_limit_s: f64,
    controller: Option<ControllerStatus>,
    heartbeats: Vec<(FixedStr<24>, u64)>,
    pose: Option<PoseEstimate>,
    mission: Option<MissionStatus>,
    x_m: f64,
    phase: Phase,

    mode: SafetyMode,
    reason: SafetyReason,
    detail: FixedStr<48>,
    position_m: f64,
    flags: u32,
    latched_mission: Option<u32>,
    /// Dead nodes of watched components seen in iceoryx2's node list: id, name, first seen.
    dead_nodes: Vec<(String, String, u64)>,
    /// The mission the battery failsafe asked to return (`on_battery = "return"`), latched.
    returning: Option<u32>,
    /// A foreign publisher on a motion topic, as the service's bus scan last found it.
    foreign: Option<FixedStr<48>>,
    transition: Option<Transition>,
    messages: [Option<String>; 16],
    stats: WatchdogStats,
}

impl Watchdog {
    /// A watchdog for the configured robot, starting (motors disarmed).
    pub fn new(config: &Config) -> Self {
        let cfg = config.watchdog.clone();
        Self {
            wheel_radius_m: config.robot.wheel_radius_m,
            start_ns: None,
            stall: StallDetector::new(&cfg),
            slip: SlipDetector::new(&cfg, &config.robot),
            progress: ProgressMonitor::new(&cfg),
            recovery: Recovery::new(&cfg),
            battery: BatteryMonitor::new(&config.battery, &cfg, config.robot.wheel_radius_m),
            pending_stuck: None,
            stuck_cause: None,
            last_freed: None,
            last_step: RecoveryStep::None,
            link: None,
            mcu_resets: None,
            reset_pending: false,
            link_up: Persist::default(),
            last_wheels_ns: None,
            last_imu_ns: None,
            imu_bad: Persist::default(),
            last_range_ns: None,
            last_echo_ns: None,
            echo_expected: Persist::default(),
            enc_counts: None,
            enc_silent: [Persist::default(); 3],
            enc_from: [None; 3],
            body_rates_rad_s: [0.0; 2],
            contact_radius_m: 0.0,
            enc_angles: [0.0; 3],
            cmd_volts: [0.0; 3],
            attitude_bad: Persist::default(),
            attitude_non_finite: Persist::default(),
            attitude_invalid: Persist::default(),
            pose_non_finite: Persist::default(),
            attitude_invalid_limit_s: {
                let align_s = config.attitude_align_s();
                2.0 * align_s + cfg.imu_fault_s
            },
            controller: None,
            heartbeats: Vec::new(),
            pose: None,
            mission: None,
            x_m: 0.0,
            phase: Phase::Idle,
            mode: SafetyMode::Starting,
            reason: SafetyReason::Starting,
            detail: FixedStr::new("starting"),
            position_m: f64::NAN,
            flags: 0,
            latched_mission: None,
            foreign: None,
            returning: None,
            dead_nodes: Vec::new(),
            transition: None,
            messages: Default::default(),
            stats: WatchdogStats::default(),
            cfg,
        }
    }

    /// How long the attitude may stay invalid with the link up before the watchdog treats
    /// the estimator as a failed sensor, s: two alignments (the filter aligns on
    /// `align_samples` at rest, and a robot settling after the brake may restart it once) plus
    /// `imu_fault_s`; 1.2 s by default. A non-finite attitude or pose counts after
    /// `imu_fault_s`, as a frozen IMU does.
    pub fn attitude_invalid_limit_s(&self) -> f64 {
        self.attitude_invalid_limit_s
    }

    /// The current mode.
    pub fn mode(&self) -> SafetyMode {
        self.mode
    }

    /// What the watchdog has counted.
    pub fn stats(&self) -> WatchdogStats {
        self.stats
    }

    /// The battery's bookkeeping.
    pub fn battery(&self) -> &BatteryMonitor {
        &self.battery
    }

    /// The last mode change, once (for the log).
    pub fn take_transition(&mut self) -> Option<Transition> {
        self.transition.take()
    }

    /// A wheel report (`pipebot/wheels`).
    pub fn on_wheels(&mut self, w: &WheelState) {
        let t = w.header.stamp_ns;
        self.last_wheels_ns = Some(t);
        self.x_m = w.angle_rad.iter().sum::<f64>() / 3.0 * self.wheel_radius_m;
        self.battery.on_wheels(w);
        self.slip.on_wheels(w);
        if let Some(s) = self.stall.on_wheels(w) {
            self.pending_stuck.get_or_insert(s);
        }
        // Encoder dropout: one wheel's count frozen while the robot travels on the other two
        // (both turning the same way, the common mode a real speed).
        if let Some(prev) = self.enc_counts {
            let moved: [bool; 3] = std::array::from_fn(|k| w.counts[k] != prev[k]);
            let min = self.cfg.stall_max_speed_rad_s;
            let pivots: [bool; 3] = std::array::from_fn(|k| self.contact_stands_still(k, w));
            for (k, onset) in self.enc_silent.iter_mut().enumerate() {
                let [a, b] = [(k + 1) % 3, (k + 2) % 3].map(|j| f64::from(w.speed_rad_s[j]));
                let travelling = a.abs() >= min && b.abs() >= min && a.signum() == b.signum();
                // A wheel the steering all but stops is expected to stand still.
                let others = [(k + 1) % 3, (k + 2) % 3].map(|j| self.cmd_volts[j].abs());
                let driven =
                    self.cmd_volts[k].abs() >= DROPOUT_DRIVE_SHARE * others[0].max(others[1]);
                // A moving wheel (or one hardly driven) clears its onset; a still one while the
                // robot travels starts or keeps it (reports between edges show no count change
                // either way), and the others must have turned a good way since (a rocking
                // body does not).
                if moved[k] || !driven || pivots[k] {
                    onset.reset();
                    self.enc_from[k] = None;
                } else if travelling {
                    onset.update(true, t);
                    self.enc_from[k]
                        .get_or_insert((w.angle_rad[(k + 1) % 3], w.angle_rad[(k + 2) % 3]));
                }
            }
        }
        self.enc_counts = Some(w.counts);
        self.enc_angles = w.angle_rad;
    }

    /// Whether wheel k's contact stands (nearly) still by the body's turn and the other two
    /// wheels: each contact rolls along the wall at `V − R (r cos βₖ − q sin βₖ)` (R the
    /// contact radius, q and r the body's rates about y and z, V the axis speed; the
    /// attitude filter's wheel-rate observer uses the same kinematics), so with V read from
    /// the other two, a body turning about a point near wheel k's contact (forced round a tee
    /// before its stop: worlds 340 and 464, the body yawing at up to 1.8 rad/s about a point
    /// near wheel 1) leaves that wheel still while it is driven like the others. Still means
    /// slower, along the others' direction, than the drive share of the faster of them
    /// (backwards included).
    fn contact_stands_still(&self, k: usize, w: &WheelState) -> bool {
        let rc = self.contact_radius_m;
        let [q, r] = self.body_rates_rad_s;
        if rc <= 0.0 {
            return false;
        }
        let c = |j: usize| {
            let b = pipebot_core::WHEEL_ANGLES_RAD[j];
            r * b.cos() - q * b.sin()
        };
        let u = |j: usize| f64::from(w.speed_rad_s[j]) * self.wheel_radius_m;
        let [a, b] = [(k + 1) % 3, (k + 2) % 3];
        let v = 0.5 * (u(a) + rc * c(a) + u(b) + rc * c(b));
        let expected = v - rc * c(k);
        let faster = u(a).abs().max(u(b).abs());
        // Signed along the drive: a contact the turn pushes backwards stands still too (the
        // motor drives it forward; it skids; world 340's wheel 1 at −0.05…−0.18 m/s).
        let along = expected * (u(a) + u(b)).signum();
        along.is_finite() && along < DROPOUT_DRIVE_SHARE * faster
    }

    /// The controller's motor command (`pipebot/motor/cmd`).
    pub fn on_motor_command(&mut self, c: &MotorCommand) {
        self.stall.on_command(c);
        self.cmd_volts = c.volts.map(f64::from);
        self.phase = c.phase.get().unwrap_or(Phase::Idle);
    }

    /// An IMU sample (`pipebot/imu`).
    pub fn on_imu(&mut self, s: &ImuSample) {
        let t = s.header.stamp_ns;
        self.last_imu_ns = Some(t);
        let [_, q, r] = s.gyro_rad_s.map(f64::from);
        self.body_rates_rad_s = [q, r];
        let bad = s.flags & (IMU_FLAG_FROZEN | IMU_FLAG_ACCEL_SATURATED | IMU_FLAG_GYRO_SATURATED);
        self.imu_bad.update(bad != 0, t);
    }

    /// An attitude estimate (`pipebot/attitude`): non-finite or invalid for too long is a
    /// failed estimator, flagged and acted on as a failed IMU (`on_imu_fault`).
    pub fn on_attitude(&mut self, a: &Attitude) {
        let t = a.header.stamp_ns;
        let finite = a.is_finite();
        if !finite {
            self.stats.non_finite_attitudes += 1;
        }
        self.attitude_non_finite.update(!finite, t);
        self.attitude_invalid.update(!finite || a.valid == 0, t);
    }

    /// The controller's status (`pipebot/controller/status`): the stabiliser's errors.
    pub fn on_controller_status(&mut self, s: &ControllerStatus) {
        let d = f64::from(s.diameter_m);
        if d.is_finite() && d > 0.0 {
            self.contact_radius_m = 0.5 * d;
        }
        let limit = self.cfg.attitude_limit_deg.to_radians();
        // Phases 1 and 2: in phase 3 the reference turns with the bend and the errors run
        // large by design; the controller's own turn check (no progress, overshoot) covers it.
        let active = s
            .phase
            .get()
            .is_some_and(|p| matches!(p, Phase::Stabilise | Phase::Track));
        let (phi, psi) = (f64::from(s.phi_err_rad), f64::from(s.psi_err_rad));
        // A non-finite error is not within the limit (NaN compares false with everything).
        let off = if phi.is_finite() && psi.is_finite() {
            phi.abs().max(psi.abs())
        } else {
            f64::INFINITY
        };
        self.attitude_bad
            .update(active && off > limit, s.header.stamp_ns);
        self.controller = Some(*s);
    }

    /// A rangefinder reading (`pipebot/range`).
    pub fn on_range(&mut self, r: &RangeSample) {
        let t = r.header.stamp_ns;
        self.last_range_ns = Some(t);
        let valid = r.status.get() == Some(RangeStatus::Valid);
        if valid {
            self.last_echo_ns = Some(t);
        }
        // An echo is expected when the map puts a reflecting wall (a bend's outer wall, the
        // end cap) well inside the sensor's range.
        let expected = self.pose.is_some_and(|p| {
            let reflects = matches!(
                p.next_kind.get(),
                Some(ConfigKind::Bend | ConfigKind::Extraction | ConfigKind::None)
            );
            reflects
                && p.converged != 0
                && p.distance_to_next_m.is_finite()
                && p.distance_to_next_m < 0.8 * f64::from(r.max_range_m)
        });
        self.echo_expected.update(expected && !valid, t);
        // Slip is judged along straights (phase 2): through a bend or a tee the wall the cone
        // sees turns away and its range does not close with the travel.
        if self.phase != Phase::Track {
            self.slip.reset();
        } else if let Some(s) = self
            .slip
            .on_range(r, self.controller.map_or(0.0, |c| f64::from(c.diameter_m)))
        {
            self.pending_stuck.get_or_insert(s);
        }
    }

    /// A pose estimate (`pipebot/pose`).
    /// A non-finite one is counted and flagged (after `imu_fault_s` without a finite one, the
    /// IMU fault's action) and not used: the last finite pose stays.
    pub fn on_pose(&mut self, p: &PoseEstimate) {
        let finite = [p.arc_length_m, p.std_m, p.speed_m_s, p.distance_to_next_m]
            .iter()
            .all(|v| v.is_finite());
        self.pose_non_finite.update(!finite, p.header.stamp_ns);
        if !finite {
            self.stats.non_finite_poses += 1;
            return;
        }
        self.pose = Some(*p);
        let travelling = self.mode == SafetyMode::Normal
            && self
                .mission
                .is_some_and(|m| m.state.get() == Some(MissionState::Travelling));
        if let Some(s) = self
            .progress
            .on_pose(p.arc_length_m, travelling, p.header.stamp_ns)
        {
            self.pending_stuck.get_or_insert(s);
        }
    }

    /// The navigator's mission status (`pipebot/mission/status`).
    pub fn on_mission(&mut self, m: &MissionStatus) {
        // A new mission clears a latched safe stop: the operator has decided to go on.
        if let Some(id) = self.latched_mission
            && m.mission_id != id
            && matches!(
                m.state.get(),
                Some(MissionState::Starting | MissionState::Travelling)
            )
        {
            self.latched_mission = None;
            self.set(SafetyMode::Normal, SafetyReason::Operator, "new mission", 0);
        }
        if self.returning.is_some_and(|id| id != m.mission_id) {
            self.returning = None;
        }
        // A new mission starts at A: what the last one left behind is not this one's. The
        // last pose is the old route's (its arc length and next fitting would judge the echo
        // expected and the progress), a recovery under way or a freed spot belong to a place
        // the robot no longer is, and the stuck detectors' onsets to the last motion. The
        // sensor-health persistences and the battery stay: they are the robot's, not the
        // mission's.
        if m.state.get() == Some(MissionState::Starting)
            && self
                .mission
                .is_none_or(|old| old.mission_id != m.mission_id)
        {
            self.stats.new_missions += 1;
            self.pose = None;
            self.recovery.cancel();
            self.stuck_cause = None;
            self.last_freed = None;
            self.last_step = RecoveryStep::None;
            self.enc_from = [None; 3];
            self.reset_detectors();
            if self.mode == SafetyMode::Recovering {
                self.set(SafetyMode::Normal, SafetyReason::Operator, "new mission", 0);
            }
        }
        self.mission = Some(*m);
    }

    /// Link statistics (`pipebot/link`).
    pub fn on_link(&mut self, l: &LinkStats) {
        if let Some(before) = self.mcu_resets
            && l.mcu_resets > before
        {
            self.reset_pending = true;
            self.link_up.reset();
        }
        self.mcu_resets = Some(l.mcu_resets);
        self.link = Some(*l);
    }

    /// A component heartbeat (`pipebot/heartbeat`).
    pub fn on_heartbeat(&mut self, h: &Heartbeat) {
        let t = h.header.stamp_ns;
        match self.heartbeats.iter_mut().find(|(n, _)| *n == h.component) {
            Some((_, last)) => *last = t,
            None => self.heartbeats.push((h.component, t)),
        }
    }

    /// A dead node seen in iceoryx2's node list at `now_ns` (`name`: the node's name, which
    /// pipebot gives after the component; `id`: its unique id). A watched component whose
    /// node died counts as dead from the first sighting until it beats again — a second
    /// liveness signal beside the heartbeat, and the faster one after a SIGKILL.
    pub fn on_dead_node(&mut self, name: &str, id: &str, now_ns: u64) {
        if !self.cfg.components.iter().any(|c| c == name)
            || self.dead_nodes.iter().any(|(i, _, _)| i == id)
        {
            return;
        }
        if self.dead_nodes.len() >= MAX_DEAD_NODES {
            self.dead_nodes.remove(0);
        }
        self.dead_nodes
            .push((id.to_owned(), name.to_owned(), now_ns));
    }

    /// What the service's scan of the motion topics found: a description of a publisher that
    /// is not the daemon's (its samples are refused by the subscribers that act on them), or
    /// `None` when there is none. Flagged on `pipebot/safety`; the robot carries on.
    pub fn on_foreign_publisher(&mut self, found: Option<&str>) {
        self.foreign = found.map(FixedStr::new);
    }

    /// Within the start-up grace: only before the first arming (a watchdog that has armed, or
    /// one restarted mid-mission once it has, judges every failsafe at once).
    fn in_grace(&self, now_ns: u64) -> bool {
        self.mode == SafetyMode::Starting
            && self
                .start_ns
                .is_some_and(|s| secs(now_ns.saturating_sub(s)) < self.cfg.startup_grace_s)
    }

    /// Failsafe conditions at `now_ns`, with a message for each that holds.
    fn failsafes(&mut self, now_ns: u64) -> [(Failsafe, bool); 9] {
        let c = &self.cfg;
        let grace = self.in_grace(now_ns);
        let link_state = self.link.and_then(|l| l.state.get());
        let link_up = link_state == Some(LinkState::Up);
        let up_for = self.link_up.update(link_up, now_ns);
        if self.reset_pending && up_for >= c.link_settle_s {
            self.reset_pending = false;
        }
        let stale = |last: Option<u64>, limit: f64| {
            last.is_none_or(|t| secs(now_ns.saturating_sub(t)) > limit)
        };
        // The MCU gone quiet with the port still open: as bad as the link down.
        let mcu_silent = link_up
            && stale(self.last_wheels_ns, c.imu_fault_s)
            && stale(self.last_imu_ns, c.imu_fault_s);
        let link_down = !grace && (!link_up || mcu_silent);
        // IMU silence counts only once the link has been up that long: after an MCU reset or a
        // replug the link reports Up a few ms before the first burst arrives, and the last
        // sample is from before the reset.
        let imu_silent = up_for >= c.imu_fault_s && stale(self.last_imu_ns, c.imu_fault_s);
        let imu_fault = link_up
            && !mcu_silent
            && !grace
            && (self.imu_bad.held_s(now_ns) >= c.imu_fault_s || imu_silent);
        let range_silent = link_up
            && !grace
            && (stale(self.last_range_ns, c.range_silent_s)
                || self.echo_expected.held_s(now_ns) >= c.range_silent_s);
        let dropout = (0..3).find(|&k| {
            let turned = self.enc_from[k].is_some_and(|(a0, b0)| {
                let (a, b) = (self.enc_angles[(k + 1) % 3], self.enc_angles[(k + 2) % 3]);
                (a - a0).abs() >= DROPOUT_TURN_RAD && (b - b0).abs() >= DROPOUT_TURN_RAD
            });
            turned && self.enc_silent[k].held_s(now_ns) >= c.encoder_dropout_s
        });
        let attitude = self.attitude_bad.held_s(now_ns) >= c.attitude_time_s;
        // A failed estimator, judged as a failed IMU: only while the MCU talks (a silent or
        // reset one is its own fault), non-finite samples after `imu_fault_s`, an attitude
        // that stays invalid once the link has been up long enough to align.
        let limit = self.attitude_invalid_limit_s;
        let att_non_finite = self.attitude_non_finite.held_s(now_ns) >= c.imu_fault_s;
        let att_invalid = up_for >= limit && self.attitude_invalid.held_s(now_ns) >= limit;
        let pose_non_finite = self.pose_non_finite.held_s(now_ns) >= c.imu_fault_s;
        let estimate =
            link_up && !mcu_silent && !grace && (att_non_finite || att_invalid || pose_non_finite);
        let way_out = self.pose.map(|p| {
            let back = p.arc_length_m;
            let on = self
                .mission
                .map_or(f64::INFINITY, |m| m.route_length_m - m.arc_length_m);
            back.min(on).max(0.0)
        });
        let battery = way_out.and_then(|d| self.battery.short_of(d));
        let mut dead = None;
        if !grace && self.start_ns.is_some() {
            for name in &c.components {
                let beat = self
                    .heartbeats
                    .iter()
                    .find(|(n, _)| n.as_str() == name.as_str())
                    .map(|&(_, t)| t);
                if stale(beat, c.heartbeat_timeout_s) {
                    dead = Some(format!("component {name} dead (no heartbeat)"));
                    break;
                }
                let node_died = self
                    .dead_nodes
                    .iter()
                    .any(|(_, n, seen)| n == name && beat.is_none_or(|b| b <= *seen));
                if node_died {
                    dead = Some(format!("component {name} dead (its node died)"));
                    break;
                }
            }
        }

        let msg = &mut self.messages;
        msg[0] = link_down.then(|| {
            if mcu_silent {
                "link: MCU silent".to_owned()
            } else {
                format!("link {}", link_state.map_or("unknown", LinkState::name))
            }
        });
        msg[1] = self.reset_pending.then(|| "MCU reset".to_owned());
        msg[2] = imu_fault.then(|| {
            if stale(self.last_imu_ns, c.imu_fault_s) {
                "IMU silent".to_owned()
            } else {
                "IMU frozen or saturated".to_owned()
            }
        });
        msg[3] = range_silent.then(|| format!("no echo for {:.0} s", c.range_silent_s));
        msg[4] = dropout.map(|k| format!("encoder {} silent", k + 1));
        msg[5] = attitude.then(|| {
            let s = self.controller.unwrap_or_default();
            format!(
                "attitude φ {:.0}° ψ {:.0}°",
                f64::from(s.phi_err_rad).to_degrees(),
                f64::from(s.psi_err_rad).to_degrees()
            )
        });
        msg[6] = battery.map(|r| {
            format!(
                "battery: {:.1} m of range, {:.1} m out",
                r.range_m,
                way_out.unwrap_or(0.0)
            )
        });
        msg[7] = dead;
        msg[8] = estimate.then(|| {
            if att_non_finite {
                "attitude non-finite".to_owned()
            } else if pose_non_finite {
                "pose non-finite".to_owned()
            } else {
                format!("attitude invalid for {limit:.1} s")
            }
        });
        let f = |flag, reason, action| Failsafe {
            flag,
            reason,
            action,
        };
        [
            (
                f(
                    SAFETY_FLAG_LINK_DOWN,
                    SafetyReason::LinkDown,
                    c.on_link_down,
                ),
                link_down,
            ),
            (
                f(
                    SAFETY_FLAG_MCU_RESET,
                    SafetyReason::McuReset,
                    c.on_mcu_reset,
                ),
                self.reset_pending,
            ),
            (
                f(
                    SAFETY_FLAG_IMU_FAULT,
                    SafetyReason::ImuFault,
                    c.on_imu_fault,
                ),
                imu_fault,
            ),
            (
                f(
                    SAFETY_FLAG_RANGE_SILENT,
                    SafetyReason::RangeSilent,
                    c.on_range_silent,
                ),
                range_silent,
            ),
            (
                f(
                    SAFETY_FLAG_ENCODER_DROPOUT,
                    SafetyReason::EncoderDropout,
                    c.on_encoder_dropout,
                ),
                dropout.is_some(),
            ),
            (
                f(SAFETY_FLAG_ATTITUDE, SafetyReason::Attitude, c.on_attitude),
                attitude,
            ),
            (
                f(SAFETY_FLAG_BATTERY, SafetyReason::Battery, c.on_battery),
                battery.is_some(),
            ),
            (
                f(
                    SAFETY_FLAG_COMPONENT_DEAD,
                    SafetyReason::ComponentDead,
                    c.on_component_dead,
                ),
                self.messages[7].is_some(),
            ),
            (
                f(
                    SAFETY_FLAG_ESTIMATE_INVALID,
                    SafetyReason::EstimateInvalid,
                    c.on_imu_fault,
                ),
                estimate,
            ),
        ]
    }

    fn set(&mut self, mode: SafetyMode, reason: SafetyReason, detail: &str, _flags: u32) {
        if mode == self.mode && reason == self.reason {
            return;
        }
        let position_m = self.pose.map_or(f64::NAN, |p| p.arc_length_m);
        self.transition = Some(Transition {
            from: self.mode,
            to: mode,
            reason,
            detail: detail.to_owned(),
            position_m,
        });
        match mode {
            SafetyMode::SafeStop => self.stats.safe_stops += 1,
            SafetyMode::Fault if self.mode != SafetyMode::Fault => self.stats.faults += 1,
            _ => {}
        }
        self.mode = mode;
        self.reason = reason;
        self.detail = FixedStr::new(detail);
        self.position_m = position_m;
    }

    fn safe_stop(&mut self, reason: SafetyReason, detail: &str) {
        self.recovery.cancel();
        self.latched_mission = Some(self.mission.map_or(0, |m| m.mission_id));
        self.set(SafetyMode::SafeStop, reason, detail, 0);
    }

    fn reset_detectors(&mut self) {
        self.stall.reset();
        self.slip.reset();
        self.progress.reset();
        self.pending_stuck = None;
    }

    /// Decides the mode at `now_ns` and returns the `pipebot/safety` sample (header stamp
    /// `now_ns`; the caller sets the source and sequence number).
    pub fn step(&mut self, now_ns: u64) -> SafetyState {
        self.start_ns.get_or_insert(now_ns);
        let checks = self.failsafes(now_ns);
        let mut flags = 0u32;
        let mut stop: Option<(SafetyReason, usize)> = None;
        let mut pause: Option<(SafetyReason, usize)> = None;
        let mut go_back: Option<usize> = None;
        for (i, (fs, holds)) in checks.iter().enumerate() {
            if !holds {
                continue;
            }
            flags |= fs.flag;
            match fs.action {
                FailsafeAction::SafeStop if stop.is_none() => stop = Some((fs.reason, i)),
                FailsafeAction::Pause if pause.is_none() => pause = Some((fs.reason, i)),
                FailsafeAction::Return if go_back.is_none() => go_back = Some(i),
                _ => {}
            }
        }
        // A return is asked once per mission and stays asked: the robot heading for the exit
        // draws on, and the shortfall it answers only grows.
        let mut new_return = None;
        if let Some(i) = go_back
            && self.returning.is_none()
            && self.latched_mission.is_none()
            && self.mission.is_some_and(|m| {
                matches!(
                    m.state.get(),
                    Some(
                        MissionState::Travelling | MissionState::Steering | MissionState::Dwelling
                    )
                )
            })
        {
            self.returning = self.mission.map(|m| m.mission_id);
            self.stats.returns += 1;
            new_return = Some(self.messages[i].clone().unwrap_or_default());
        }
        if self.returning.is_some() {
            flags |= SAFETY_FLAG_RETURN;
        }
        let stuck = self.pending_stuck.take();
        if let Some(s) = stuck {
            self.stats.stuck_events += 1;
            flags |= match s {
                Stuck::Stall { .. } => SAFETY_FLAG_STALL,
                Stuck::Slip { .. } => SAFETY_FLAG_SLIP,
                Stuck::NoProgress { .. } => SAFETY_FLAG_NO_PROGRESS,
            };
        }
        self.flags = flags;

        if self.latched_mission.is_some() {
            // Safe stop holds until a new mission starts.
        } else if let Some((reason, i)) = stop {
            let detail = self.messages[i].clone().unwrap_or_default();
            self.safe_stop(reason, &detail);
        } else if let Some((reason, i)) = pause {
            self.recovery.cancel();
            self.stuck_cause = None;
            self.reset_detectors();
            let detail = self.messages[i].clone().unwrap_or_default();
            self.set(SafetyMode::Fault, reason, &detail, flags);
        } else if self.in_grace(now_ns) && self.mode == SafetyMode::Starting && !self.ready(now_ns)
        {
            // Still starting: the link, the IMU and the components are coming up.
        } else if self.recovery.active() {
            let attempt = self.recovery.attempt();
            match self.recovery.update(self.x_m, now_ns, stuck.is_some()) {
                Outcome::Continue => {
                    let detail = format!(
                        "{} (attempt {})",
                        self.stuck_cause.map(|s| s.to_string()).unwrap_or_default(),
                        self.recovery.attempt()
                    );
                    self.set(SafetyMode::Recovering, self.reason, &detail, flags);
                    self.detail = FixedStr::new(&detail);
                }
                Outcome::Succeeded => {
                    self.stats.recovered += 1;
                    self.last_freed = Some((self.pose_m(), now_ns, attempt));
                    let detail = format!("recovered on attempt {attempt}");
                    self.stuck_cause = None;
                    self.set(SafetyMode::Normal, SafetyReason::Recovered, &detail, flags);
                }
                Outcome::Failed => {
                    let detail = format!(
                        "stuck, {} attempts failed: {}",
                        self.cfg.max_attempts,
                        self.stuck_cause.map(|s| s.to_string()).unwrap_or_default()
                    );
                    self.stuck_cause = None;
                    self.safe_stop(SafetyReason::RecoveryFailed, &detail);
                }
            }
            let step = self.recovery.setpoint().0;
            if step != self.last_step {
                self.last_step = step;
                self.reset_detectors();
            }
        } else if let Some(s) = stuck
            && self.mission_under_way()
        {
            self.stats.recoveries += 1;
            self.stuck_cause = Some(s);
            let here = self.pose_m();
            let done = match self.last_freed {
                Some((at, t, n))
                    if (here - at).abs() < REPEAT_DISTANCE_M
                        && secs(now_ns.saturating_sub(t)) < REPEAT_WINDOW_S =>
                {
                    n
                }
                _ => 0,
            };
            self.recovery.begin_after(self.x_m, now_ns, done);
            self.last_step = self.recovery.setpoint().0;
            self.reset_detectors();
            let reason = match s {
                Stuck::Stall { .. } => SafetyReason::Stall,
                Stuck::Slip { .. } => SafetyReason::Slip,
                Stuck::NoProgress { .. } => SafetyReason::NoProgress,
            };
            if self.cfg.max_attempts == 0 {
                self.safe_stop(reason, &s.to_string());
            } else {
                let detail = format!("{s} (attempt {})", self.recovery.attempt());
                self.set(SafetyMode::Recovering, reason, &detail, flags);
            }
        } else if let Some(why) = new_return {
            let detail = format!("{why}: return to the nearer exit");
            self.set(SafetyMode::Normal, SafetyReason::Battery, &detail, flags);
        } else if self.mode != SafetyMode::Normal {
            self.set(SafetyMode::Normal, SafetyReason::Nominal, "nominal", flags);
        }
        self.sample(now_ns)
    }

    fn pose_m(&self) -> f64 {
        self.pose.map_or(f64::NAN, |p| p.arc_length_m)
    }

    /// Ready to arm before the start-up grace ends: the link up, the IMU streaming (an IMU
    /// whose initialisation is slow or retried keeps the watchdog starting, not armed and
    /// then stopped by its silence) and every watched component beating.
    fn ready(&self, now_ns: u64) -> bool {
        let link_up = self
            .link
            .is_some_and(|l| l.state.get() == Some(LinkState::Up));
        let imu = self
            .last_imu_ns
            .is_some_and(|t| secs(now_ns.saturating_sub(t)) <= self.cfg.imu_fault_s);
        let beating = self.cfg.components.iter().all(|name| {
            self.heartbeats
                .iter()
                .any(|(n, _)| n.as_str() == name.as_str())
        });
        link_up && imu && beating
    }

    /// A mission holds the motors: from its start to its end, paused included (holding
    /// stabilised in the flow needs the stabiliser). Idle, completed, failed, aborted and
    /// returned missions leave the motors disarmed.
    fn mission_active(&self) -> bool {
        self.mission.is_some_and(|m| {
            matches!(
                m.state.get(),
                Some(
                    MissionState::Starting
                        | MissionState::Travelling
                        | MissionState::Dwelling
                        | MissionState::Steering
                        | MissionState::Paused
                )
            )
        })
    }

    /// Whether the motors may be driven: the watchdog nominal or recovering, and a mission
    /// active or the bench's manual mode on.
    fn may_arm(&self) -> bool {
        matches!(self.mode, SafetyMode::Normal | SafetyMode::Recovering)
            && (self.cfg.manual || self.mission_active())
    }

    fn mission_under_way(&self) -> bool {
        self.mission.is_none_or(|m| {
            matches!(
                m.state.get(),
                Some(MissionState::Travelling | MissionState::Steering | MissionState::Starting)
            )
        })
    }

    fn sample(&self, now_ns: u64) -> SafetyState {
        let (step, speed, effort) = if self.mode == SafetyMode::Recovering {
            self.recovery.setpoint()
        } else {
            (RecoveryStep::None, 0.0, 0.0)
        };
        let mut flags = self.flags;
        if self.cfg.manual {
            flags |= SAFETY_FLAG_MANUAL;
        } else if self.mode == SafetyMode::Normal && !self.mission_active() {
            flags |= SAFETY_FLAG_NO_MISSION;
        }
        if self.foreign.is_some() {
            flags |= SAFETY_FLAG_FOREIGN_PUBLISHER;
        }
        let mut s = SafetyState {
            armed: u8::from(self.may_arm()),
            mode: self.mode.into(),
            reason: self.reason as u16,
            recovery_attempt: if self.mode == SafetyMode::Recovering {
                self.recovery.attempt() as u16
            } else {
                0
            },
            recovery_step: step.into(),
            alarm: u8::from(self.mode == SafetyMode::SafeStop),
            speed_m_s: speed as f32,
            effort: effort as f32,
            flags,
            position_m: self.position_m as f32,
            detail: match &self.foreign {
                Some(f) if self.mode == SafetyMode::Normal => *f,
                _ => self.detail,
            },
            ..SafetyState::default()
        };
        s.header.stamp_ns = now_ns;
        s
    }

    /// Seconds since the first step (for tests and the log).
    pub fn uptime_s(&self, now_ns: u64) -> f64 {
        self.start_ns
            .map_or(0.0, |s| secs(now_ns.saturating_sub(s)))
    }

    /// Ends a grace period early (the lockstep simulator starts with everything up).
    pub fn skip_grace(&mut self, now_ns: u64) {
        self.start_ns = Some(now_ns.saturating_sub(nanos(self.cfg.startup_grace_s) + 1));
    }
}

#[cfg(test)]
mod tests {
    use pipebot_config::Config;
    use pipebot_msgs::{LinkState, LinkStats, MissionState, MissionStatus};

    use super::*;

    const MS: u64 = 1_000_000;

    /// A watchdog past its grace with the link up, no components to watch and mission 1
    /// under way (the motors are armed only while a mission runs).
    fn armed() -> Watchdog {
        let mut w = idle(false);
        w.on_mission(&MissionStatus {
            mission_id: 1,
            state: MissionState::Travelling.into(),
            ..MissionStatus::default()
        });
        w
    }

    /// A watchdog past its grace with the link up and no mission (manual mode as given).
    fn idle(manual: bool) -> Watchdog {
        let mut c = Config::default();
        c.watchdog.components.clear();
        c.watchdog.manual = manual;
        let mut w = Watchdog::new(&c);
        w.on_link(&link(LinkState::Up));
        w.skip_grace(0);
        w
    }

    #[test]
    fn the_motors_are_armed_only_while_a_mission_runs_or_in_the_manual_mode() {
        let mut w = idle(false);
        alive(&mut w, 10 * MS);
        let s = w.step(10 * MS);
        assert_eq!(s.mode.get(), Some(SafetyMode::Normal));
        assert_eq!(s.armed, 0, "no mission: disarmed");
        assert_ne!(s.flags & SAFETY_FLAG_NO_MISSION, 0);
        let mut t = 20 * MS;
        for (state, armed) in [
            (MissionState::Starting, 1),
            (MissionState::Travelling, 1),
            (MissionState::Dwelling, 1),
            (MissionState::Steering, 1),
            // Holding stabilised in the flow needs the stabiliser.
            (MissionState::Paused, 1),
            (MissionState::Completed, 0),
            (MissionState::Idle, 0),
            (MissionState::Travelling, 1),
            (MissionState::Aborted, 0),
            (MissionState::Failed, 0),
            (MissionState::Returned, 0),
        ] {
            w.on_mission(&MissionStatus {
                mission_id: 1,
                state: state.into(),
                ..MissionStatus::default()
            });
            alive(&mut w, t);
            let s = w.step(t);
            assert_eq!(s.armed, armed, "{state:?}");
            assert_eq!(
                s.flags & SAFETY_FLAG_NO_MISSION != 0,
                armed == 0,
                "{state:?}"
            );
            t += 10 * MS;
        }
        let mut m = idle(true);
        alive(&mut m, 10 * MS);
        let s = m.step(10 * MS);
        assert_eq!(s.armed, 1, "manual mode: armed without a mission");
        assert_ne!(s.flags & SAFETY_FLAG_MANUAL, 0);
        assert_eq!(s.flags & SAFETY_FLAG_NO_MISSION, 0);
        // A fault disarms in the manual mode too.
        m.on_link(&link(LinkState::Down));
        let s = m.step(20 * MS);
        assert_eq!(s.armed, 0);
    }

    #[test]
    fn a_foreign_publisher_is_flagged_and_named_while_the_robot_carries_on() {
        let mut w = armed();
        alive(&mut w, 10 * MS);
        w.on_foreign_publisher(Some("foreign publisher pipebot/nav pid 4242"));
        let s = w.step(10 * MS);
        assert_eq!(s.armed, 1);
        assert_ne!(s.flags & SAFETY_FLAG_FOREIGN_PUBLISHER, 0);
        assert_eq!(s.detail.as_str(), "foreign publisher pipebot/nav pid 4242");
        w.on_foreign_publisher(None);
        alive(&mut w, 20 * MS);
        let s = w.step(20 * MS);
        assert_eq!(s.flags & SAFETY_FLAG_FOREIGN_PUBLISHER, 0);
    }

    fn link(state: LinkState) -> LinkStats {
        LinkStats {
            state: state.into(),
            ..LinkStats::default()
        }
    }

    /// Feeds fresh IMU and wheel samples at `t` (the MCU is talking).
    fn alive(w: &mut Watchdog, t: u64) {
        let mut i = ImuSample::default();
        i.header.stamp_ns = t;
        i.accel_m_s2 = [0.0, 0.0, 9.81 + (t % 7) as f32 * 1e-3];
        w.on_imu(&i);
        wheels_and_sonar(w, t);
    }

    /// Feeds fresh wheel and sonar samples at `t` (the MCU talks, its IMU silent).
    fn wheels_and_sonar(w: &mut Watchdog, t: u64) {
        let mut s = WheelState::default();
        s.header.stamp_ns = t;
        w.on_wheels(&s);
        let mut r = RangeSample::default();
        r.header.stamp_ns = t;
        w.on_range(&r);
    }

    /// Wheel 1 stands still while wheels 2 and 3 turn at 8 rad/s for 3 s, its motor driven at
    /// `volts_1` against 6 V on the others: the reason the watchdog stops for, if any.
    fn still_wheel_1(phase: Phase, volts_1: f32) -> Option<u16> {
        still_wheel_1_yawing(phase, volts_1, 0.0)
    }

    /// [`still_wheel_1`] in a 14-inch pipe with the body yawing at `yaw_rad_s` meanwhile.
    fn still_wheel_1_yawing(phase: Phase, volts_1: f32, yaw_rad_s: f32) -> Option<u16> {
        let mut w = armed();
        let mut t = 0;
        let mut angle = 0.0;
        while t < 3000 * MS {
            t += 20 * MS;
            let mut i = ImuSample::default();
            i.header.stamp_ns = t;
            i.accel_m_s2 = [0.0, 0.0, 9.81 + (t % 7) as f32 * 1e-3];
            i.gyro_rad_s = [0.0, 0.0, yaw_rad_s];
            w.on_imu(&i);
            let mut status = ControllerStatus {
                phase: phase.into(),
                diameter_m: 0.3556,
                ..ControllerStatus::default()
            };
            status.header.stamp_ns = t;
            w.on_controller_status(&status);
            let mut c = MotorCommand::default();
            c.header.stamp_ns = t;
            c.phase = phase.into();
            c.volts = [volts_1, 6.0, 6.0];
            w.on_motor_command(&c);
            angle += 8.0 * 0.02;
            let mut s = WheelState::default();
            s.header.stamp_ns = t;
            s.speed_rad_s = [0.0, 8.0, 8.0];
            s.angle_rad = [0.0, angle, angle];
            s.counts = [0, (angle * 100.0) as i32, (angle * 100.0) as i32];
            w.on_wheels(&s);
            let mut r = RangeSample::default();
            r.header.stamp_ns = t;
            w.on_range(&r);
            let st = w.step(t);
            if st.mode.get() == Some(SafetyMode::SafeStop) {
                return Some(st.reason);
            }
        }
        None
    }

    #[test]
    fn a_wheel_the_steering_all_but_stops_is_not_a_dead_encoder() {
        // The inner wheel of a tight bend: driven at 3 % of the outer ones, it stands still.
        assert_eq!(still_wheel_1(Phase::Steer, 0.2), None);
        // Driven like the others and still, its encoder is dead.
        let dead = Some(SafetyReason::EncoderDropout as u16);
        assert_eq!(still_wheel_1(Phase::Track, 6.0), dead);
        assert_eq!(still_wheel_1(Phase::Steer, 3.0), dead);
    }

    #[test]
    fn a_wheel_the_body_pivots_on_is_not_a_dead_encoder() {
        // Forced round a tee on a straight command (worlds 340, 464): the body yaws about a
        // point near wheel 1 (+y), whose contact the turn would push backwards; driven
        // forward like the others, it stands still.
        assert_eq!(still_wheel_1_yawing(Phase::Track, 6.0, 2.0), None);
        // Yawing the other way the turn pushes wheel 1 on: its stillness is a dead encoder,
        // and so it is under a yaw too slow to stop its contact.
        let dead = Some(SafetyReason::EncoderDropout as u16);
        assert_eq!(still_wheel_1_yawing(Phase::Track, 6.0, -2.0), dead);
        assert_eq!(still_wheel_1_yawing(Phase::Track, 6.0, 0.1), dead);
    }

    #[test]
    fn a_stabiliser_error_beyond_the_limit_stops_safely_in_phase_2_but_not_in_phase_3() {
        for (phase, stops) in [(Phase::Track, true), (Phase::Steer, false)] {
            let mut w = armed();
            let mut t = 0;
            let mut mode = SafetyMode::Starting;
            while t < 2000 * MS {
                t += 20 * MS;
                alive(&mut w, t);
                let mut s = ControllerStatus {
                    phase: phase.into(),
                    ..ControllerStatus::default()
                };
                s.header.stamp_ns = t;
                // 35° off from 1 s on.
                if t >= 1000 * MS {
                    s.psi_err_rad = 35f32.to_radians();
                }
                w.on_controller_status(&s);
                mode = w.step(t).mode.get().unwrap();
                if mode == SafetyMode::SafeStop {
                    break;
                }
            }
            assert_eq!(mode == SafetyMode::SafeStop, stops, "{phase:?}");
            if stops {
                // After the 0.5 s the limit may be exceeded.
                assert!((1500 * MS..=1560 * MS).contains(&t), "{} ms", t / MS);
            }
        }
    }

    #[test]
    fn a_paused_fault_clears_by_itself_and_a_safe_stop_holds_until_a_new_mission() {
        let mut w = armed();
        let mut t = 20 * MS;
        alive(&mut w, t);
        assert_eq!(w.step(t).mode.get(), Some(SafetyMode::Normal));
        // Link down: disarmed, Fault, flag set; link back: normal again.
        w.on_link(&link(LinkState::Down));
        t += 20 * MS;
        let s = w.step(t);
        assert_eq!(s.mode.get(), Some(SafetyMode::Fault));
        assert_eq!(s.armed, 0);
        assert_ne!(s.flags & SAFETY_FLAG_LINK_DOWN, 0);
        assert_eq!(s.reason, SafetyReason::LinkDown as u16);
        w.on_link(&link(LinkState::Up));
        t += 20 * MS;
        alive(&mut w, t);
        let s = w.step(t);
        assert_eq!(s.mode.get(), Some(SafetyMode::Normal));
        assert_eq!(s.armed, 1);
        // A frozen IMU (safe-stop by default): latched, alarm raised, even once it clears.
        let mission = |id, state: MissionState| MissionStatus {
            mission_id: id,
            state: state.into(),
            ..MissionStatus::default()
        };
        w.on_mission(&mission(1, MissionState::Travelling));
        for _ in 0..20 {
            t += 20 * MS;
            let mut i = ImuSample::default();
            i.header.stamp_ns = t;
            i.flags = IMU_FLAG_FROZEN;
            w.on_imu(&i);
            w.step(t);
        }
        let s = w.step(t);
        assert_eq!(s.mode.get(), Some(SafetyMode::SafeStop));
        assert_eq!((s.armed, s.alarm), (0, 1));
        for _ in 0..10 {
            t += 20 * MS;
            alive(&mut w, t);
            assert_eq!(w.step(t).mode.get(), Some(SafetyMode::SafeStop));
        }
        // The operator starts a new mission: armed again.
        w.on_mission(&mission(2, MissionState::Starting));
        t += 20 * MS;
        alive(&mut w, t);
        assert_eq!(w.step(t).mode.get(), Some(SafetyMode::Normal));
    }

    /// A new mission forgets the last one's pose: at the end of mission 1 the end cap was
    /// 0.2 m ahead and no echo came (the rangefinder counted as silent); mission 2 starts at
    /// A, and the same silence is not judged on mission 1's fitting.
    #[test]
    fn a_new_mission_does_not_judge_the_rangefinder_on_the_last_missions_pose() {
        let mut w = armed();
        let silent_s = w.cfg.range_silent_s;
        let mut pose = PoseEstimate {
            arc_length_m: 12.0,
            distance_to_next_m: 0.2,
            converged: 1,
            next_kind: ConfigKind::Extraction.into(),
            ..PoseEstimate::default()
        };
        pose.header.stamp_ns = MS;
        w.on_pose(&pose);
        let run = |w: &mut Watchdog, from: u64| -> SafetyState {
            let mut last = None;
            let end = from + ((silent_s + 0.5) * 1e9) as u64;
            let mut t = from;
            while t <= end {
                // As `alive`, but every range report a missing echo.
                let mut i = ImuSample::default();
                i.header.stamp_ns = t;
                i.accel_m_s2 = [0.0, 0.0, 9.81 + (t % 7) as f32 * 1e-3];
                w.on_imu(&i);
                let mut ws = WheelState::default();
                ws.header.stamp_ns = t;
                w.on_wheels(&ws);
                let mut r = RangeSample {
                    max_range_m: 4.0,
                    status: RangeStatus::NoEcho.into(),
                    ..RangeSample::default()
                };
                r.header.stamp_ns = t;
                w.on_range(&r);
                last = Some(w.step(t));
                t += 50 * MS;
            }
            last.unwrap()
        };
        let s = run(&mut w, 2 * MS);
        assert_ne!(
            s.flags & SAFETY_FLAG_RANGE_SILENT,
            0,
            "mission 1: the end cap unheard"
        );
        let t2 = 2 * MS + ((silent_s + 1.0) * 1e9) as u64;
        w.on_mission(&MissionStatus {
            mission_id: 2,
            state: MissionState::Starting.into(),
            ..MissionStatus::default()
        });
        // Mission 1 was first heard of under way: mission 2 is the first start seen.
        assert_eq!(w.stats().new_missions, 1);
        let s = run(&mut w, t2);
        assert_eq!(
            s.flags & SAFETY_FLAG_RANGE_SILENT,
            0,
            "mission 2 at A: nothing expected"
        );
        // Its later statuses are the same mission.
        w.on_mission(&MissionStatus {
            mission_id: 2,
            state: MissionState::Travelling.into(),
            ..MissionStatus::default()
        });
        assert_eq!(w.stats().new_missions, 1);
    }

    #[test]
    fn missing_components_count_as_dead_after_the_grace_only() {
        let c = Config::default();
        let mut w = Watchdog::new(&c);
        w.on_link(&link(LinkState::Up));
        let mut t = 0;
        let mut first_fault = None;
        while t < 5000 * MS {
            t += 20 * MS;
            alive(&mut w, t);
            let s = w.step(t);
            if s.mode.get() == Some(SafetyMode::Fault) && first_fault.is_none() {
                first_fault = Some((t, s));
            }
        }
        let (at, s) = first_fault.expect("the missing components are a fault");
        assert!(at >= 3000 * MS, "before the grace ended: {} ms", at / MS);
        assert_eq!(s.reason, SafetyReason::ComponentDead as u16);
        assert!(s.detail.as_str().contains("mcu"), "{}", s.detail.as_str());
    }

    #[test]
    fn a_late_imu_keeps_the_watchdog_starting_and_a_silent_one_stops_it_after_the_grace() {
        let c = Config::default();
        let beat_all = |w: &mut Watchdog, t: u64| {
            for name in &c.watchdog.components {
                let mut h = Heartbeat::default();
                h.header.stamp_ns = t;
                h.component = FixedStr::new(name);
                w.on_heartbeat(&h);
            }
        };
        // The link up and every component beating, wheels and sonar talking; the IMU's
        // initialisation is retried and its first sample comes 2 s in.
        for imu_from in [Some(2000 * MS), None] {
            let mut w = Watchdog::new(&c);
            w.on_link(&link(LinkState::Up));
            let mut t = 0;
            let mut armed_at = None;
            let mut stopped_at = None;
            while t < 6000 * MS && stopped_at.is_none() {
                t += 20 * MS;
                beat_all(&mut w, t);
                if imu_from.is_some_and(|from| t >= from) {
                    alive(&mut w, t);
                } else {
                    wheels_and_sonar(&mut w, t);
                }
                let s = w.step(t);
                if s.mode.get() == Some(SafetyMode::Normal) && armed_at.is_none() {
                    armed_at = Some(t);
                }
                if s.mode.get() == Some(SafetyMode::SafeStop) {
                    stopped_at = Some((t, s.reason));
                }
            }
            match imu_from {
                Some(from) => {
                    assert_eq!(armed_at, Some(from), "normal with the first IMU sample");
                    assert_eq!(stopped_at, None);
                }
                None => {
                    assert_eq!(armed_at, None);
                    let (at, reason) = stopped_at.expect("a silent IMU stops the robot");
                    let grace = (c.watchdog.startup_grace_s * 1e3) as u64 * MS;
                    assert!((grace..grace + 100 * MS).contains(&at), "{} ms", at / MS);
                    assert_eq!(reason, SafetyReason::ImuFault as u16);
                }
            }
        }
    }

    #[test]
    fn a_dead_node_is_a_dead_component_at_once_until_it_beats_again() {
        let c = Config::default();
        let mut w = Watchdog::new(&c);
        w.on_link(&link(LinkState::Up));
        let beat = |w: &mut Watchdog, name: &str, t: u64| {
            let mut h = Heartbeat::default();
            h.header.stamp_ns = t;
            h.component = FixedStr::new(name);
            w.on_heartbeat(&h);
        };
        let mut t = 0;
        let mode_at = |w: &mut Watchdog, t: u64, nav_beats: bool| {
            alive(w, t);
            beat(w, "mcu", t);
            if nav_beats {
                beat(w, "navigation", t);
            }
            w.step(t)
        };
        while t < 4000 * MS {
            t += 20 * MS;
            let s = mode_at(&mut w, t, true);
            assert_ne!(
                s.mode.get(),
                Some(SafetyMode::Fault),
                "{}",
                s.detail.as_str()
            );
        }
        // Killed: no more beats; the node list shows it dead on the next scan.
        let killed = t;
        w.on_dead_node("health", "1", t); // not watched: ignored
        w.on_dead_node("navigation", "2a", t);
        t += 20 * MS;
        let s = mode_at(&mut w, t, false);
        assert_eq!(s.mode.get(), Some(SafetyMode::Fault));
        assert_eq!(s.reason, SafetyReason::ComponentDead as u16);
        assert!(
            s.detail
                .as_str()
                .contains("navigation dead (its node died)"),
            "{}",
            s.detail.as_str()
        );
        assert!(((t - killed) as f64) < c.watchdog.heartbeat_timeout_s * 1e9);
        // Restarted: it beats again; the old node, still listed, does not count twice.
        t += 200 * MS;
        w.on_dead_node("navigation", "2a", t);
        let mut normal = false;
        for _ in 0..100 {
            t += 20 * MS;
            normal |= mode_at(&mut w, t, true).mode.get() == Some(SafetyMode::Normal);
        }
        assert!(normal, "back to normal once it beats again");
    }
}
