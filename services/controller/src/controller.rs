//! The multi-phase motion controller (paper section 4; docs/architecture.md, Control): one `step` per
//! fresh sensor sample, turning the navigator's command, the attitude and the wheels into three
//! motor voltages.
//!
//! The three wheels act on three modes: the common mode (all wheels alike: force along the
//! pipe) and the two differential modes (φ, ψ). Appendix B's B has `B·[1 1 1]ᵀ = 0`, so
//!
//! * the LQR stabiliser gives differential wheel torques `τ_d = −K_d(D) x` (their sum is zero),
//!   with `x = [φ, φ̇, ψ, ψ̇]` the error between the robot's attitude and the reference (the
//!   current pipe frame; in phase 3 the frame rotated by the turn's progress);
//! * the common mode is a voltage `V_c`: phase 1 holds the odometry position (PID on x, the
//!   integral takes out flow and slope), phases 2 and 3 track the speed (the paper's PID on
//!   `v = Rω`, with the back-EMF of the speed reference fed forward);
//! * each wheel gets `V_k = V_c + k_e n (ω_k − ω̄) + (R_m/(η n k_t)) τ_k` (A.2 inverted): the
//!   differential torques arrive as torques whatever the wheels' own speeds.
//!
//! So the speed integral acts on the mean only and cannot wipe out the stabiliser's differential
//! torque, which three independent per-wheel PIDs would ([`MixMode::PerWheel`] keeps that
//! structure, the paper's fig. 8 taken literally, to show it in a test).
//!
//! Limits: the differential torques are scaled (direction kept) to the torque limit; when a
//! voltage would exceed the supply, the differential part keeps priority and the common mode
//! gives way, and the PID integrators stop integrating into the limit.
//!
//! Transitions are bumpless: the new phase's integrator is preloaded with the last common-mode
//! voltage and the speed reference starts from the measured speed.
//!
//! The loop allocates nothing (a counting-allocator test proves it): the gains come from a
//! schedule solved at construction ([`GainSchedule`]).

use nalgebra::{Matrix3x4, UnitQuaternion, Vector3, Vector4};
use pipebot_config::{Config, Steering};
use pipebot_core::euler_zyx;
use pipebot_msgs::{
    CONTROL_FLAG_ATTITUDE_INVALID, CONTROL_FLAG_INPUT_STALE, CONTROL_FLAG_TORQUE_LIMITED,
    CONTROL_FLAG_VOLTAGE_LIMITED, ControllerStatus, MotorCommand, MotorMode, MotorModeCode,
    NavCommand, Phase, PhaseCode,
};

use crate::lqr::{LqrError, LqrWeights};
use crate::motor::MotorInversion;
use crate::pid::{Pid, PidGains};
use crate::schedule::GainSchedule;
use crate::steering::{SteeringRule, Turn, TurnCheck, TurnStatus, twist_angle, wheel_speeds};

/// How far the body may turn ahead of a bend's reference before the reference is moved up to
/// it, rad (about 9°: above the stabiliser's error on a straight).
const EARLY_TURN_MARGIN_RAD: f64 = 0.15;

/// How the common and differential modes are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MixMode {
    /// Common mode (one PID on the mean) plus differential torques: what the robot runs.
    CommonDifferential,
    /// Three independent per-wheel PIDs plus the stabiliser's torques (the paper's fig. 8
    /// read literally). Kept to show in a test that the integrals then fight the stabiliser.
    PerWheel,
}

/// The controller's parameters (from `[control]`, `[robot]`, `[motor]`).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerParams {
    /// Nominal loop period, s (the discrete LQR is designed for it).
    pub dt_s: f64,
    /// Largest motor voltage commanded, V.
    pub max_voltage_v: f64,
    /// Voltage lost in the bridge, V (the supply limit is battery − drop).
    pub bridge_drop_v: f64,
    /// LQR weights.
    pub weights: LqrWeights,
    /// Largest differential wheel torque the stabiliser asks, N·m.
    pub torque_limit_nm: f64,
    /// Phase-2 PID on the common-mode speed (V per m/s, V per m, V per m/s²).
    pub speed: PidGains,
    /// Phase-1 PID on the common-mode position (V per m, V per m·s, V per m/s).
    pub hold: PidGains,
    /// Slope limit of the speed reference, m/s².
    pub max_accel_m_s2: f64,
    /// Phase-3 wheel-speed rule.
    pub steering: SteeringRule,
    /// Phase-3 differential wheel-speed feedback, N·m per rad/s.
    pub steer_speed_gain_nm_s: f64,
    /// Phase 3 completes within this of the target, rad.
    pub steer_tolerance_rad: f64,
    /// Phase 3 reports no progress after this long without advance, s.
    pub steer_no_progress_s: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Pipe diameter used until the navigator names one, m.
    pub default_diameter_m: f64,
    /// The motor model.
    pub motor: MotorInversion,
    /// Mode mixing.
    pub mix: MixMode,
}

impl ControllerParams {
    /// From the daemon configuration; `diameter_m` is the pipe at the start (see
    /// [`crate::StartPipe::of`]). The hold PID shares the speed PID's derivative filter.
    pub fn from_config(config: &Config, diameter_m: f64) -> Self {
        let c = &config.control;
        Self {
            dt_s: 1.0 / c.rate_hz,
            max_voltage_v: c.max_voltage_v,
            bridge_drop_v: config.motor.bridge_drop_v,
            weights: LqrWeights {
                q: c.lqr_q,
                r: c.lqr_r,
            },
            torque_limit_nm: c.lqr_torque_limit_nm,
            speed: PidGains {
                kp: c.speed_kp,
                ki: c.speed_ki,
                kd: c.speed_kd,
                derivative_tau_s: c.speed_derivative_tau_s,
            },
            hold: PidGains {
                kp: c.hold_kp,
                ki: c.hold_ki,
                kd: c.hold_kd,
                derivative_tau_s: c.speed_derivative_tau_s,
            },
            max_accel_m_s2: c.max_accel_m_s2,
            steering: match c.steering {
                Steering::Exact => SteeringRule::Exact,
                Steering::Table6 => SteeringRule::Table6,
            },
            steer_speed_gain_nm_s: c.steer_speed_gain_nm_s,
            steer_tolerance_rad: c.steer_tolerance_deg.to_radians(),
            steer_no_progress_s: c.steer_no_progress_s,
            wheel_radius_m: config.robot.wheel_radius_m,
            default_diameter_m: diameter_m,
            motor: MotorInversion::from_config(config),
            mix: MixMode::CommonDifferential,
        }
    }
}

/// One step's sensor inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInputs {
    /// Time the inputs were measured (the IMU sample's stamp), ns.
    pub stamp_ns: u64,
    /// Robot orientation in the attitude estimate's pipe frame (`Attitude::q_wxyz`).
    pub attitude: UnitQuaternion<f64>,
    /// Whether the attitude estimate is valid.
    pub attitude_valid: bool,
    /// Body angular rate, gyro minus bias, robot frame, rad/s.
    pub body_rate_rad_s: Vector3<f64>,
    /// Wheel speeds, rad/s (positive forward).
    pub wheel_speed_rad_s: [f64; 3],
    /// Cumulative wheel angles, rad.
    pub wheel_angle_rad: [f64; 3],
    /// Battery voltage, V (NaN: unknown; the limit is then `max_voltage_v`).
    pub battery_v: f64,
}

/// One step's outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// The motor command to publish on `pipebot/motor/cmd` (header left to the publisher
    /// except the stamp).
    pub command: MotorCommand,
    /// The status to publish on `pipebot/controller/status`.
    pub status: ControllerStatus,
    /// A turn completed this step: the rotation from the old pipe frame to the new one (the
    /// controller already uses it; an attitude filter may re-base by it).
    pub frame_turn: Option<UnitQuaternion<f64>>,
}

/// Steps braked for a non-finite number (also counted in the status's `invalid_inputs`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NonFinite {
    /// Steps whose inputs held a non-finite number: attitude, body rate, wheel speeds or
    /// angles, or the navigator's speed in phases 2 and 3.
    pub inputs: u64,
    /// Steps whose own arithmetic came out non-finite from finite inputs (a gain far out of
    /// range): the command would have carried NaN or infinite volts.
    pub outputs: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct ActiveTurn {
    turn: Turn,
    /// Passed backwards (a commanded speed < 0: a return): the bend is entered from its end,
    /// and the rotation runs the other way about the same axis.
    reverse: bool,
    entry_x_m: f64,
    config_index: u32,
    done: bool,
}

/// The motion controller.
#[derive(Debug, Clone)]
pub struct Controller {
    params: ControllerParams,
    schedule: GainSchedule,
    k: Matrix3x4<f64>,
    diameter_m: f64,
    phase: Phase,
    speed_pid: Pid,
    hold_pid: Pid,
    wheel_pids: [Pid; 3],
    wheel_hold_m: [f64; 3],
    v_ref: f64,
    hold_x_m: f64,
    frame: UnitQuaternion<f64>,
    turn: Option<ActiveTurn>,
    last_turn_index: Option<u32>,
    /// Inclination of the pipe the robot is in, rad (+ uphill; NaN: not known): the last
    /// phase-1/2 command's, then each completed turn's exit. The frame is levelled onto the
    /// exit's inclination when a turn completes ([`levelled_turn`]).
    pipe_inclination_rad: f64,
    check: TurnCheck,
    last_stamp_ns: Option<u64>,
    last_common_v: f64,
    status: ControllerStatus,
    non_finite: NonFinite,
}

impl Controller {
    /// Builds the controller for `robot` (its inertias and diameter range shape the gain
    /// schedule) and solves the schedule (allocates; call at start-up).
    pub fn new(
        params: ControllerParams,
        robot: &pipebot_config::RobotConfig,
    ) -> Result<Self, LqrError> {
        let schedule = GainSchedule::new(robot, &params.weights, params.dt_s)?;
        let diameter_m = params.default_diameter_m;
        let k = schedule.gain(diameter_m);
        let check = TurnCheck::new(params.steer_tolerance_rad, params.steer_no_progress_s);
        Ok(Self {
            speed_pid: Pid::new(params.speed),
            hold_pid: Pid::new(params.hold),
            wheel_pids: [Pid::new(params.speed); 3],
            wheel_hold_m: [0.0; 3],
            params,
            schedule,
            k,
            diameter_m,
            phase: Phase::Idle,
            v_ref: 0.0,
            hold_x_m: 0.0,
            frame: UnitQuaternion::identity(),
            turn: None,
            last_turn_index: None,
            pipe_inclination_rad: f64::NAN,
            check,
            last_stamp_ns: None,
            last_common_v: 0.0,
            status: ControllerStatus {
                frame_turn_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..ControllerStatus::default()
            },
            non_finite: NonFinite::default(),
        })
    }

    /// From the daemon configuration (robot, motor, control) at the starting diameter.
    pub fn from_config(config: &Config, diameter_m: f64) -> Result<Self, LqrError> {
        Self::new(
            ControllerParams::from_config(config, diameter_m),
            &config.robot,
        )
    }

    /// The parameters.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// The discrete LQR gain in use (rows wheels 1–3, columns φ, φ̇, ψ, ψ̇).
    pub fn gain(&self) -> &Matrix3x4<f64> {
        &self.k
    }

    /// Replaces the gain in use until the next diameter change (tuning and the tests that show
    /// a flipped sign breaks the loop).
    pub fn set_gain(&mut self, k: Matrix3x4<f64>) {
        self.k = k;
    }

    /// The phase running.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The last status.
    pub fn status(&self) -> &ControllerStatus {
        &self.status
    }

    /// Steps braked for a non-finite input or output.
    pub fn non_finite(&self) -> NonFinite {
        self.non_finite
    }

    /// The current pipe frame in the attitude estimate's frame (turned by each completed turn).
    pub fn pipe_frame(&self) -> UnitQuaternion<f64> {
        self.frame
    }

    /// The attitude estimate was re-based onto the current pipe frame: from now on its
    /// orientation is already relative to it.
    pub fn attitude_rebased(&mut self) {
        self.frame = UnitQuaternion::identity();
    }

    /// Whether a completed turn is still waiting for the attitude estimate to be re-based by
    /// it (the reference frame is not the estimate's own).
    pub fn rebase_pending(&self) -> bool {
        self.frame != UnitQuaternion::identity()
    }

    /// A new mission starts (the robot at rest at its insertion point A): what the last one
    /// left is forgotten — the turn under way or half done when it ended or was aborted, the
    /// index of the last configuration turned (the next mission's first bend may carry the
    /// same index, and would not be turned), the turn check — and the reference frame is the
    /// attitude estimate's own, which the owner re-bases on the start pipe
    /// (`MahonyFilter::rebase_on_start_pipe` of pipebot-attitude). The turn count goes on: it only
    /// pairs turns with re-bases. Allocates nothing.
    pub fn new_mission(&mut self) {
        self.turn = None;
        self.last_turn_index = None;
        self.pipe_inclination_rad = f64::NAN;
        self.check.stop();
        self.frame = UnitQuaternion::identity();
    }

    /// Takes `turns` as the count of pipe-frame turns so far, with the attitude estimate
    /// already in the current pipe frame: a controller restarted mid-mission joins the attitude
    /// filter that kept counting.
    pub fn adopt_frame_turns(&mut self, turns: u32) {
        self.status.frame_turns = turns;
        self.frame = UnitQuaternion::identity();
    }

    /// Wheel odometry: position along the pipe (m) and speed (m/s) from the mean wheel.
    fn odometry(&self, inp: &ControlInputs) -> (f64, f64) {
        let r = self.params.wheel_radius_m;
        let a = inp.wheel_angle_rad;
        let w = inp.wheel_speed_rad_s;
        (
            r * (a[0] + a[1] + a[2]) / 3.0,
            r * (w[0] + w[1] + w[2]) / 3.0,
        )
    }

    /// A braking output (Idle, invalid or stale inputs): loops reset so the restart is clean.
    fn brake(&mut self, stamp_ns: u64, flags: u8) -> ControlOutput {
        self.speed_pid.reset();
        self.hold_pid.reset();
        for p in &mut self.wheel_pids {
            p.reset();
        }
        self.last_common_v = 0.0;
        self.v_ref = 0.0;
        self.phase = Phase::Idle;
        let mut status = self.status;
        status.header.stamp_ns = stamp_ns;
        status.steps += 1;
        status.phase = PhaseCode::from(Phase::Idle);
        status.flags = flags;
        status.diff_torque_nm = [0.0; 3];
        status.common_v = 0.0;
        self.status = status;
        let mut command = MotorCommand {
            volts: [0.0; 3],
            modes: [MotorModeCode::from(MotorMode::Brake); 3],
            phase: PhaseCode::from(Phase::Idle),
            ..MotorCommand::default()
        };
        command.header.stamp_ns = stamp_ns;
        ControlOutput {
            command,
            status,
            frame_turn: None,
        }
    }

    /// The deadline passed without fresh inputs: counts the miss and brakes (the driver's own
    /// command timeout would brake a moment later anyway; this keeps the status honest).
    pub fn deadline_missed(&mut self, now_ns: u64) -> ControlOutput {
        self.status.deadline_misses = self.status.deadline_misses.saturating_add(1);
        self.brake(now_ns, CONTROL_FLAG_INPUT_STALE)
    }

    /// The wheel (or other) inputs are stale: counts an invalid input and brakes.
    pub fn inputs_stale(&mut self, now_ns: u64) -> ControlOutput {
        self.status.invalid_inputs = self.status.invalid_inputs.saturating_add(1);
        self.brake(now_ns, CONTROL_FLAG_INPUT_STALE)
    }

    fn enter(&mut self, phase: Phase, nav: &NavCommand, x: f64, v: f64, inp: &ControlInputs) {
        let r = self.params.wheel_radius_m;
        let ke = self.params.motor.back_emf_v_per_rad_s;
        match phase {
            Phase::Idle => {}
            Phase::Stabilise => {
                self.hold_x_m = x;
                self.hold_pid.preload(self.last_common_v, 0.0, x);
                for k in 0..3 {
                    self.wheel_hold_m[k] = r * inp.wheel_angle_rad[k];
                    self.wheel_pids[k].gains = self.params.hold;
                    self.wheel_pids[k].preload(self.last_common_v, 0.0, self.wheel_hold_m[k]);
                }
            }
            Phase::Track | Phase::Steer => {
                if !matches!(self.phase, Phase::Track | Phase::Steer) {
                    self.v_ref = v;
                    let ff = ke * self.v_ref / r;
                    self.speed_pid.preload(self.last_common_v - ff, 0.0, v);
                    for k in 0..3 {
                        self.wheel_pids[k].gains = self.params.speed;
                        self.wheel_pids[k].preload(
                            self.last_common_v - ff,
                            0.0,
                            r * inp.wheel_speed_rad_s[k],
                        );
                    }
                }
            }
        }
        if phase == Phase::Steer {
            self.start_turn(nav, x);
        } else {
            self.turn = None;
            self.check.stop();
        }
        self.phase = phase;
    }

    fn start_turn(&mut self, nav: &NavCommand, x: f64) {
        if self.last_turn_index == Some(nav.config_index) && nav.config_index != u32::MAX {
            // This configuration's turn is already done: keep tracking the speed.
            return;
        }
        if self
            .turn
            .is_some_and(|t| !t.done && t.config_index == nav.config_index)
        {
            // Back in phase 3 after a brake (a stale input, a missed deadline) in the middle
            // of this turn: the turn goes on from its progress. Started afresh it would measure
            // its progress from here and steer the robot back towards the pipe it came from.
            // (A hold the navigator asks for leaves phase 3 and ends the turn.)
            return;
        }
        let turn = Turn {
            angle_rad: nav.turn_angle_rad,
            plane_rad: nav.turn_plane_rad,
            radius_m: nav.bend_radius_m,
            start_m: nav.turn_start_m.max(0.0),
            slope_rad: if self.pipe_inclination_rad.is_finite() {
                self.pipe_inclination_rad
            } else {
                0.0
            },
        };
        let usable = turn.angle_rad.is_finite()
            && turn.angle_rad > 0.0
            && turn.plane_rad.is_finite()
            && turn.radius_m.is_finite()
            && turn.radius_m > 0.0
            && turn.start_m.is_finite();
        if usable {
            self.turn = Some(ActiveTurn {
                turn,
                reverse: nav.speed_m_s < 0.0,
                entry_x_m: x,
                config_index: nav.config_index,
                done: false,
            });
            self.check.start();
        } else {
            self.turn = None;
            self.check.stop();
        }
    }

    /// One control step on fresh inputs under the navigator's command.
    pub fn step(&mut self, nav: &NavCommand, inp: &ControlInputs) -> ControlOutput {
        let p = &self.params;
        let nominal = p.dt_s;
        let dt = match self.last_stamp_ns {
            Some(last) if inp.stamp_ns > last => {
                let dt = (inp.stamp_ns - last) as f64 * 1e-9;
                if dt > 5.0 * nominal { nominal } else { dt }
            }
            _ => nominal,
        };
        self.last_stamp_ns = Some(inp.stamp_ns);

        let requested = nav.phase.get().unwrap_or(Phase::Idle);
        if requested == Phase::Idle {
            self.turn = None;
            self.check.stop();
            return self.brake(inp.stamp_ns, 0);
        }
        let finite = inp
            .wheel_speed_rad_s
            .iter()
            .chain(inp.wheel_angle_rad.iter())
            .chain(inp.body_rate_rad_s.iter())
            .all(|v| v.is_finite())
            && inp.attitude.coords.iter().all(|v| v.is_finite());
        if !inp.attitude_valid || !finite {
            if !finite {
                self.non_finite.inputs += 1;
            }
            self.status.invalid_inputs = self.status.invalid_inputs.saturating_add(1);
            return self.brake(inp.stamp_ns, CONTROL_FLAG_ATTITUDE_INVALID);
        }
        // The speed to track (phases 2 and 3; phase 1 ignores it). NaN elsewhere in the
        // command means "not given" (hold where phase 1 begins, all the supply, the diameter
        // kept) and is handled where it is read.
        if matches!(requested, Phase::Track | Phase::Steer) && !nav.speed_m_s.is_finite() {
            self.non_finite.inputs += 1;
            self.status.invalid_inputs = self.status.invalid_inputs.saturating_add(1);
            return self.brake(inp.stamp_ns, 0);
        }

        // Gains for the pipe the robot is in.
        if nav.diameter_m.is_finite()
            && nav.diameter_m > 0.0
            && (nav.diameter_m - self.diameter_m).abs() > 1e-4
        {
            self.diameter_m = nav.diameter_m;
            self.k = self.schedule.gain(self.diameter_m);
        }

        // The pipe the robot is in, while it is on a straight (phase 3's is the exit's).
        let commanded_inclination = f64::from(nav.pipe_inclination_rad);
        if requested != Phase::Steer && commanded_inclination.is_finite() {
            self.pipe_inclination_rad = commanded_inclination;
        }

        let (x, v) = self.odometry(inp);
        let new_turn = requested == Phase::Steer
            && self.phase == Phase::Steer
            && self.turn.is_none_or(|t| t.config_index != nav.config_index)
            && self.last_turn_index != Some(nav.config_index);
        if requested != self.phase || new_turn {
            self.enter(requested, nav, x, v, inp);
        }
        let p = &self.params;
        let r = p.wheel_radius_m;
        let ke = p.motor.back_emf_v_per_rad_s;
        let mut flags = 0u8;
        let mut status = self.status;

        // Reference attitude: the pipe frame, turned by the bend's progress in phase 3.
        let q_cur = self.frame.inverse() * inp.attitude;
        let mut q_ref = UnitQuaternion::identity();
        let mut w_ref = Vector3::zeros();
        let mut frame_turn = None;
        let mut steer_speeds = None;
        status.turn_reached_rad = 0.0;
        status.turn_target_rad = 0.0;
        if let Some(t) = self.turn.as_mut().filter(|t| !t.done) {
            let turn = t.turn;
            // A bend's axis is the same in the frames before and after it, so a bend passed
            // backwards is the same turn with the distance and the rotation counted negative.
            let sign = if t.reverse { -1.0 } else { 1.0 };
            let mut d = sign * (x - t.entry_x_m) - turn.start_m;
            let len = turn.length_m();
            // The pipe turns the robot where the fitting truly is, which a blind fitting's
            // estimate can put decimetres off: once the body has turned further than the
            // reference would have it (the arms force it round), the reference takes up the
            // turn from there instead of holding the body against the wall.
            let reached = sign * twist_angle(&q_cur, &turn.axis());
            let forced = reached - EARLY_TURN_MARGIN_RAD;
            if forced > 0.0 && turn.curvature() > 0.0 {
                let d_forced = (forced / turn.curvature()).min(len);
                if d_forced > d {
                    t.entry_x_m += sign * (d - d_forced);
                    d = d_forced;
                }
            }
            let in_bend = d >= 0.0 && d < len;
            let past = d >= len;
            let theta = sign * turn.curvature() * clamp_or_nan(d, 0.0, len);
            q_ref = UnitQuaternion::from_scaled_axis(turn.axis() * theta);
            if in_bend {
                w_ref = turn.axis() * (turn.curvature() * v);
                steer_speeds = Some(wheel_speeds(
                    p.steering,
                    &turn,
                    self.v_ref,
                    self.diameter_m,
                    r,
                ));
            }
            let st = self
                .check
                .update(reached, turn.angle_rad, in_bend, past, dt);
            status.turn_reached_rad = reached as f32;
            status.turn_target_rad = turn.angle_rad as f32;
            if st == TurnStatus::Complete {
                t.done = true;
                let turned = if t.reverse {
                    turn.rotation().inverse()
                } else {
                    turn.rotation()
                };
                let rot = levelled_turn(&turned, self.pipe_inclination_rad, commanded_inclination);
                if commanded_inclination.is_finite() {
                    self.pipe_inclination_rad = commanded_inclination;
                }
                self.frame *= rot;
                frame_turn = Some(rot);
                self.last_turn_index = Some(t.config_index);
                let q = rot.quaternion();
                status.frame_turns = status.frame_turns.wrapping_add(1);
                status.frame_turn_wxyz = [q.w, q.i, q.j, q.k];
            }
        }
        status.turn_status = self.check.status().code();
        let q_cur = self.frame.inverse() * inp.attitude;
        let q_err = q_ref.inverse() * q_cur;
        let (_, phi, psi) = euler_zyx(&q_err);
        let w_err = inp.body_rate_rad_s - q_cur.inverse_transform_vector(&w_ref);
        let state = Vector4::new(phi, w_err.y, psi, w_err.z);

        // Differential torques: the stabiliser, plus the steering's wheel-speed feedback.
        let mut tau = -(self.k * state);
        let w = inp.wheel_speed_rad_s;
        let w_mean = (w[0] + w[1] + w[2]) / 3.0;
        if let Some(wd) = steer_speeds {
            let wd_mean = (wd[0] + wd[1] + wd[2]) / 3.0;
            for k in 0..3 {
                tau[k] += p.steer_speed_gain_nm_s * ((wd[k] - wd_mean) - (w[k] - w_mean));
            }
        }
        let peak = tau.amax();
        if peak > p.torque_limit_nm {
            tau *= p.torque_limit_nm / peak;
            flags |= CONTROL_FLAG_TORQUE_LIMITED;
        }

        // Supply limit, then the differential part, which has priority over the common mode.
        let mut v_lim = p.max_voltage_v;
        if inp.battery_v.is_finite() && inp.battery_v > 0.0 {
            v_lim = v_lim.min((inp.battery_v - p.bridge_drop_v).max(0.0));
        }
        let mut delta = [0.0; 3];
        for k in 0..3 {
            delta[k] = ke * (w[k] - w_mean) + p.motor.volts_per_nm * tau[k];
        }
        let dmax = delta.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        if dmax > v_lim && dmax > 0.0 {
            let s = v_lim / dmax;
            delta.iter_mut().for_each(|d| *d *= s);
            flags |= CONTROL_FLAG_VOLTAGE_LIMITED;
        }
        let dhi = delta.iter().fold(f64::MIN, |m, &d| m.max(d));
        let dlo = delta.iter().fold(f64::MAX, |m, &d| m.min(d));
        let (mut lo, mut hi) = (-v_lim - dlo, v_lim - dhi);
        // Cruising (phases 2 and 3) the common mode keeps to the navigator's effort, leaving
        // torque in hand for a recovery retry; the hold (phase 1) has the whole supply.
        let effort = f64::from(nav.effort);
        let cruise_lim = if self.phase != Phase::Stabilise && effort > 0.0 && effort < 1.0 {
            effort * v_lim
        } else {
            v_lim
        };
        lo = lo.max(-cruise_lim);
        hi = hi.min(cruise_lim);

        // Common mode.
        let target = if self.phase == Phase::Stabilise {
            0.0
        } else {
            nav.speed_m_s
        };
        let step = p.max_accel_m_s2 * dt;
        self.v_ref += clamp_or_nan(target - self.v_ref, -step, step);
        let mut volts = [0.0; 3];
        let common;
        match p.mix {
            MixMode::CommonDifferential => {
                common = if self.phase == Phase::Stabilise {
                    let t = self.hold_pid.update(self.hold_x_m - x, x, dt, lo, hi);
                    flags |= if t.saturated {
                        CONTROL_FLAG_VOLTAGE_LIMITED
                    } else {
                        0
                    };
                    t.output
                } else {
                    let ff = ke * self.v_ref / r;
                    let t = self
                        .speed_pid
                        .update(self.v_ref - v, v, dt, lo - ff, hi - ff);
                    flags |= if t.saturated {
                        CONTROL_FLAG_VOLTAGE_LIMITED
                    } else {
                        0
                    };
                    ff + t.output
                };
                for k in 0..3 {
                    volts[k] = clamp_or_nan(common + delta[k], -v_lim, v_lim);
                }
            }
            MixMode::PerWheel => {
                let ff = ke * self.v_ref / r;
                for k in 0..3 {
                    let diff = p.motor.volts_per_nm * tau[k];
                    let (lo_k, hi_k) = (
                        (-v_lim - diff).max(-cruise_lim),
                        (v_lim - diff).min(cruise_lim),
                    );
                    let out = if self.phase == Phase::Stabilise {
                        let xk = r * inp.wheel_angle_rad[k];
                        self.wheel_pids[k]
                            .update(self.wheel_hold_m[k] - xk, xk, dt, lo_k, hi_k)
                            .output
                    } else {
                        let vk = r * w[k];
                        ff + self.wheel_pids[k]
                            .update(self.v_ref - vk, vk, dt, lo_k - ff, hi_k - ff)
                            .output
                    };
                    volts[k] = clamp_or_nan(out + diff, -v_lim, v_lim);
                }
                common = (volts[0] + volts[1] + volts[2]) / 3.0;
            }
        }
        let sane = volts.iter().all(|v| v.is_finite())
            && common.is_finite()
            && self.v_ref.is_finite()
            && tau.iter().all(|t| t.is_finite())
            && phi.is_finite()
            && psi.is_finite();
        if !sane {
            // Finite inputs, non-finite arithmetic: a gain far out of range (an infinite one
            // makes the torques inf − inf = NaN, or inf scaled to the limit inf × 0). Brake, which
            // also resets the loops, rather than send NaN volts; keep a turn completed this
            // step (the controller's frame has turned already).
            self.non_finite.outputs += 1;
            self.status.invalid_inputs = self.status.invalid_inputs.saturating_add(1);
            self.status.frame_turns = status.frame_turns;
            self.status.frame_turn_wxyz = status.frame_turn_wxyz;
            self.status.turn_status = status.turn_status;
            let mut out = self.brake(inp.stamp_ns, 0);
            out.frame_turn = frame_turn;
            return out;
        }
        self.last_common_v = common;

        status.header.stamp_ns = inp.stamp_ns;
        status.steps += 1;
        status.phase = PhaseCode::from(self.phase);
        status.phi_err_rad = phi as f32;
        status.psi_err_rad = psi as f32;
        status.speed_m_s = v as f32;
        status.speed_ref_m_s = self.v_ref as f32;
        status.position_error_m = if self.phase == Phase::Stabilise {
            (x - self.hold_x_m) as f32
        } else {
            0.0
        };
        status.diff_torque_nm = [tau[0] as f32, tau[1] as f32, tau[2] as f32];
        status.common_v = common as f32;
        status.dt_s = dt as f32;
        status.diameter_m = self.diameter_m as f32;
        status.config_index = nav.config_index;
        status.flags = flags;
        if flags & (CONTROL_FLAG_TORQUE_LIMITED | CONTROL_FLAG_VOLTAGE_LIMITED) != 0 {
            status.saturated_steps = status.saturated_steps.saturating_add(1);
        }
        self.status = status;

        let mut command = MotorCommand {
            volts: volts.map(|v| v as f32),
            modes: [MotorModeCode::from(MotorMode::Drive); 3],
            phase: PhaseCode::from(self.phase),
            ..MotorCommand::default()
        };
        command.header.stamp_ns = inp.stamp_ns;
        ControlOutput {
            command,
            status,
            frame_turn,
        }
    }
}

/// `x` limited to `[lo, hi]`, NaN when a limit is NaN (where `f64::clamp` panics): a limit
/// from a configuration far out of range becomes a NaN output, which the step's check turns
/// into a brake.
fn clamp_or_nan(x: f64, lo: f64, hi: f64) -> f64 {
    if lo <= hi { x.clamp(lo, hi) } else { f64::NAN }
}

/// The pipe frame's turn at a completed turn, levelled onto the exit pipe: `turn` (in the
/// frame of a pipe inclined `from_rad`, no roll) followed by the rotation that puts the frame
/// at the exit's inclination `to_rad` with no roll, keeping the heading the turn gave it. A
/// horizontal bend in a sloped main turns about the sloped frame's own z, which alone would
/// tilt the exit frame (a 90° bend in a +8° pipe ended level, its pitch turned into roll);
/// the map says how the next straight lies. Either inclination unknown (NaN): `turn` as it is.
pub fn levelled_turn(
    turn: &UnitQuaternion<f64>,
    from_rad: f64,
    to_rad: f64,
) -> UnitQuaternion<f64> {
    if !(from_rad.is_finite() && to_rad.is_finite()) {
        return *turn;
    }
    let pipe = |inclination: f64, heading: f64| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -inclination)
    };
    let before = pipe(from_rad, 0.0);
    let turned = before * turn;
    // The heading of the turned pipe's axis; of its side axis when the axis is near vertical
    // (a riser), where the axis has no heading to speak of.
    let x = turned * Vector3::x();
    let heading = if x.x.hypot(x.y) > 0.2 {
        x.y.atan2(x.x)
    } else {
        let y = turned * Vector3::y();
        (-y.x).atan2(y.y)
    };
    before.inverse() * pipe(to_rad, heading)
}
