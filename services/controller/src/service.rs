//! The controller as a bus service: reads `pipebot/nav`, runs one [`Controller::step`] per
//! attitude sample, publishes `pipebot/motor/cmd` and `pipebot/controller/status`.
//!
//! Sans-loop: the owner calls [`ControllerService::on_wheels`] and
//! [`ControllerService::on_attitude`] as samples arrive and [`ControllerService::poll`] on its
//! tick. In the daemon the driver thread (drivers/mcu) owns it, right behind the attitude
//! filter, so an IMU frame in and the motor frame out cost one wake-up (DESIGN.md, latency
//! budget); `pipebot run --only controller` runs it alone in its own process, woken by the
//! attitude samples. Neither path allocates or logs per sample.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use pipebot_bus::{Bus, BusError, Publisher, Subscriber};
use pipebot_config::Config;
use pipebot_msgs::{
    Attitude, ControllerStatus, ImuSample, MotorCommand, NavCommand, Phase, PhaseCode, WheelState,
    source, topics,
};
use pipebot_route::RouteMap;

use crate::controller::{ControlInputs, ControlOutput, Controller};
use crate::lqr::LqrError;

/// Wheel reports older than this (ns) are stale: the controller brakes (4 encoder periods at
/// 200 Hz, plus margin for the link).
pub const WHEELS_STALE_NS: u64 = 50_000_000;

/// Counters of the service's bus side (the controller's own are in its status).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ServiceCounters {
    /// Samples that could not be published.
    pub publish_failures: u64,
    /// Steps braked because the wheel reports were stale.
    pub stale_wheels: u64,
}

/// Where the robot starts: the pipe the gains and the attitude's pipe frame are set up for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPipe {
    /// Inner diameter, m.
    pub diameter_m: f64,
    /// Inclination, rad (+ uphill).
    pub inclination_rad: f64,
}

impl StartPipe {
    /// The route's first segment, or without a route the paper's 14-in test pipe, level.
    pub fn of(route: Option<&RouteMap>) -> Self {
        let d = route.and_then(|r| r.diameter_at(0.0));
        let incl = route.and_then(|r| r.inclination_at(0.0));
        Self {
            diameter_m: d.unwrap_or(crate::lqr::PIPE_14_IN_M),
            inclination_rad: incl.unwrap_or(0.0).to_radians(),
        }
    }
}

/// The controller with its bus ports.
pub struct ControllerService {
    controller: Controller,
    nav_sub: Subscriber<NavCommand>,
    nav: NavCommand,
    commands: Publisher<MotorCommand>,
    status: Publisher<ControllerStatus>,
    wheels: Option<WheelState>,
    last_step_ns: Option<u64>,
    last_input_ns: Option<u64>,
    period_ns: u64,
    counters: ServiceCounters,
    /// In the driver thread: the last output, held for [`ControllerService::take_command`]
    /// and published by [`ControllerService::publish_pending`] after the motor frame is out.
    deferred: bool,
    pending: Option<(MotorCommand, ControllerStatus)>,
    fresh: Option<MotorCommand>,
}

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A bus port could not be opened (e.g. a second publisher on `pipebot/motor/cmd`).
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The gains could not be designed for the configuration.
    #[error("controller gains: {0}")]
    Lqr(#[from] LqrError),
}

impl ControllerService {
    /// Opens the ports on `bus` (on the thread that will run it) and designs the gains for
    /// `start`.
    pub fn new(bus: &Bus, config: &Config, start: StartPipe) -> Result<Self, ServiceError> {
        let controller = Controller::from_config(config, start.diameter_m)?;
        let nav = NavCommand {
            config_index: u32::MAX,
            hold_arc_length_m: f64::NAN,
            diameter_m: start.diameter_m,
            ..NavCommand::default()
        };
        Ok(Self {
            controller,
            nav_sub: bus.subscriber(&topics::NAV)?,
            nav,
            commands: bus.publisher(&topics::MOTOR_CMD, source::id(source::CONTROLLER, 0))?,
            status: bus.publisher(
                &topics::CONTROLLER_STATUS,
                source::id(source::CONTROLLER, 0),
            )?,
            wheels: None,
            last_step_ns: None,
            last_input_ns: None,
            period_ns: (1e9 / config.control.rate_hz).round() as u64,
            counters: ServiceCounters::default(),
            deferred: false,
            pending: None,
            fresh: None,
        })
    }

    /// Holds each output for the caller instead of publishing it at once (the driver thread:
    /// it applies [`take_command`](Self::take_command) to the motor driver, writes the motor
    /// frame, and only then publishes with [`publish_pending`](Self::publish_pending), so the
    /// bus's per-subscriber deliveries are not on the way from the IMU to the motors).
    pub fn defer_publishing(&mut self) {
        self.deferred = true;
    }

    /// The newest command computed since the last call (deferred mode), for the motor driver.
    pub fn take_command(&mut self) -> Option<MotorCommand> {
        self.fresh.take()
    }

    /// Publishes the held output (deferred mode); nothing when none is held.
    pub fn publish_pending(&mut self) {
        if let Some((command, status)) = self.pending.take() {
            self.send(command, status);
        }
    }

    fn send(&mut self, command: MotorCommand, status: ControllerStatus) {
        if self.commands.publish(command).is_err() {
            self.counters.publish_failures += 1;
        }
        if self.status.publish(status).is_err() {
            self.counters.publish_failures += 1;
        }
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The bus-side counters.
    pub fn counters(&self) -> ServiceCounters {
        self.counters
    }

    /// The attitude estimate was re-based onto the controller's pipe frame (after a turn).
    pub fn attitude_rebased(&mut self) {
        self.controller.attitude_rebased();
    }

    /// A wheel report arrived.
    pub fn on_wheels(&mut self, w: &WheelState) {
        self.wheels = Some(*w);
    }

    fn publish(&mut self, out: &ControlOutput, now_ns: u64) {
        // The command's stamp is when it was computed (the motor driver judges its freshness
        // by it), not the measurement's, which is older by the link's latency.
        let mut command = out.command;
        command.header.stamp_ns = now_ns;
        if !self.deferred {
            self.send(command, out.status);
            return;
        }
        // Two steps in one wake-up (bursts read together): the older output goes out now, so
        // none is lost.
        if let Some((c, s)) = self.pending.replace((command, out.status)) {
            self.send(c, s);
        }
        self.fresh = Some(command);
    }

    /// An attitude estimate and the IMU sample it includes last (for the body rates) arrived
    /// at host time `now_ns`: runs one step and publishes. Returns the pipe-frame turn when a
    /// phase-3 turn completed (the caller may re-base its attitude filter by it and then call
    /// [`ControllerService::attitude_rebased`]).
    pub fn on_attitude(
        &mut self,
        imu: &ImuSample,
        att: &Attitude,
        now_ns: u64,
    ) -> Option<UnitQuaternion<f64>> {
        // At a control rate below the IMU's, every n-th sample (the gains are designed for
        // the control period).
        let stamp = att.header.stamp_ns;
        if self
            .last_input_ns
            .is_some_and(|t| stamp > t && stamp - t < self.period_ns * 9 / 10)
        {
            return None;
        }
        self.last_input_ns = Some(stamp);
        if let Ok(Some(nav)) = self.nav_sub.latest() {
            self.nav = nav;
        }
        self.last_step_ns = Some(now_ns);
        let Some(w) = self
            .wheels
            .filter(|w| now_ns.saturating_sub(w.header.stamp_ns) <= WHEELS_STALE_NS)
        else {
            if self.nav.phase != PhaseCode::from(Phase::Idle) {
                self.counters.stale_wheels += 1;
            }
            let out = self.controller.inputs_stale(att.header.stamp_ns);
            self.publish(&out, now_ns);
            return None;
        };
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            att.q_wxyz[0],
            att.q_wxyz[1],
            att.q_wxyz[2],
            att.q_wxyz[3],
        ));
        let rate = Vector3::new(
            f64::from(imu.gyro_rad_s[0] - att.gyro_bias_rad_s[0]),
            f64::from(imu.gyro_rad_s[1] - att.gyro_bias_rad_s[1]),
            f64::from(imu.gyro_rad_s[2] - att.gyro_bias_rad_s[2]),
        );
        let inputs = ControlInputs {
            stamp_ns: att.header.stamp_ns,
            attitude: q,
            attitude_valid: att.valid != 0,
            body_rate_rad_s: rate,
            wheel_speed_rad_s: w.speed_rad_s.map(f64::from),
            wheel_angle_rad: w.angle_rad,
            battery_v: f64::from(w.battery_v),
        };
        let out = self.controller.step(&self.nav, &inputs);
        self.publish(&out, now_ns);
        out.frame_turn
    }

    /// The owner's tick at host time `now_ns`: when no attitude sample came for three periods
    /// while a phase other than idle is commanded, counts a missed deadline and publishes a
    /// brake (the motor driver's command timeout would brake a moment later anyway; this keeps
    /// the status honest and the brake explicit).
    pub fn poll(&mut self, now_ns: u64) {
        if let Ok(Some(nav)) = self.nav_sub.latest() {
            self.nav = nav;
        }
        let late = self
            .last_step_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > 3 * self.period_ns);
        if late && self.nav.phase != PhaseCode::from(Phase::Idle) {
            self.last_step_ns = Some(now_ns);
            let out = self.controller.deadline_missed(now_ns);
            self.publish(&out, now_ns);
        }
    }
}
