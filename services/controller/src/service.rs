//! The controller as a bus service: reads `pipebot/nav`, runs one [`Controller::step`] per
//! attitude sample, publishes `pipebot/motor/cmd` and `pipebot/controller/status`.
//!
//! Sans-loop: the owner calls [`ControllerService::on_wheels`] and
//! [`ControllerService::on_attitude`] as samples arrive and [`ControllerService::poll`] on its
//! tick. In the daemon the driver thread (runtime/node) owns it, right behind the attitude
//! filter, so an IMU frame in and the motor frame out cost one wake-up (docs/architecture.md, latency
//! budget); `pipebot run --only controller` runs it alone in its own process, woken by the
//! attitude samples. Neither path allocates or logs per sample.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use pipebot_bus::{Bus, BusError, Publisher, Subscriber};
use pipebot_config::Config;
use pipebot_msgs::{
    Attitude, ControllerStatus, ImuSample, MissionState, MissionStatus, MotorCommand, NavCommand,
    Phase, PhaseCode, WheelState, source, topics,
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
    /// Attitude samples refused because they were measured before the last status published
    /// (after a missed deadline: stale by then; a step on one would stamp its status back).
    pub late_inputs: u64,
    /// Steps braked because the attitude estimate was two or more pipe-frame turns behind the
    /// controller (its filter missed a re-base; the frame it is in is unknown).
    pub frame_mismatches: u64,
    /// Times a restarted controller took over the attitude filter's turn count.
    pub frame_turns_adopted: u64,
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

/// Tells a new mission's start in `pipebot/mission/status`: a mission id not seen before
/// whose state is Starting (the robot at A, not moving yet). A component that first hears of
/// a mission already under way (restarted mid-mission) takes its id without a start: a
/// re-base then would take the robot's heading in a bend for its pipe's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MissionStart {
    last_id: Option<u32>,
    /// New missions seen starting.
    pub starts: u64,
}

impl MissionStart {
    /// Takes a status; true when it starts a new mission.
    pub fn on_status(&mut self, status: &MissionStatus) -> bool {
        let state = status.state.get();
        if matches!(state, Some(MissionState::Idle) | None) {
            return false;
        }
        let new = self.last_id != Some(status.mission_id);
        self.last_id = Some(status.mission_id);
        let start = new && state == Some(MissionState::Starting);
        if start {
            self.starts += 1;
        }
        start
    }
}

/// The controller with its bus ports.
pub struct ControllerService {
    controller: Controller,
    nav_sub: Subscriber<NavCommand>,
    nav: NavCommand,
    mission_sub: Subscriber<MissionStatus>,
    mission: MissionStart,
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
    /// Stamps of the last status and command sent, ns: neither topic's stamps go backwards.
    last_status_ns: u64,
    last_command_ns: u64,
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
            // Only the daemon's navigator commands motion.
            nav_sub: bus.subscriber(&topics::NAV)?.only_from_daemon(bus),
            nav,
            // A new mission re-bases the controller: only the daemon's navigator starts one.
            mission_sub: bus
                .subscriber(&topics::MISSION_STATUS)?
                .only_from_daemon(bus),
            mission: MissionStart::default(),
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
            last_status_ns: 0,
            last_command_ns: 0,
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

    /// The new missions this controller was re-based for.
    pub fn mission_starts(&self) -> u64 {
        self.mission.starts
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Navigator commands refused because a process other than the daemon published them.
    pub fn refused(&self) -> u64 {
        self.nav_sub.refused()
    }

    /// The bus-side counters.
    pub fn counters(&self) -> ServiceCounters {
        self.counters
    }

    /// A wheel report arrived.
    pub fn on_wheels(&mut self, w: &WheelState) {
        self.wheels = Some(*w);
    }

    fn publish(&mut self, out: &ControlOutput, now_ns: u64) {
        // The command's stamp is when it was computed (the motor driver judges its freshness
        // by it), not the measurement's, which is older by the link's latency. Host times of
        // one thread do not go backwards; the max keeps it so whoever calls.
        let mut command = out.command;
        command.header.stamp_ns = now_ns.max(self.last_command_ns);
        self.last_command_ns = command.header.stamp_ns;
        // Every status is stamped at or after the last (see `on_attitude` and `poll`).
        debug_assert!(out.status.header.stamp_ns >= self.last_status_ns);
        self.last_status_ns = out.status.header.stamp_ns;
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

    /// Matches the attitude estimate's pipe frame to the controller's before a step: `false`
    /// when the estimate is in a frame the controller cannot relate to its own.
    fn match_frame(&mut self, att: &Attitude) -> bool {
        let ours = self.controller.status().frame_turns;
        // The attitude counts in 16 bits: compare the low halves, wrapping.
        match (ours as u16).wrapping_sub(att.frame_turns) {
            // The filter has been re-based by every turn: the estimate is in the current
            // pipe frame.
            0 => {
                if self.controller.rebase_pending() {
                    self.controller.attitude_rebased();
                }
                true
            }
            // The last turn has not reached the filter yet: the controller's frame still
            // carries it.
            1 => true,
            // The filter is ahead: this controller restarted while the filter kept its turns;
            // the estimate is in the current pipe frame.
            lag if lag >= 0x8000 => {
                let ahead = u32::from(lag.wrapping_neg());
                self.controller.adopt_frame_turns(ours.wrapping_add(ahead));
                self.counters.frame_turns_adopted += 1;
                true
            }
            _ => {
                self.counters.frame_mismatches += 1;
                false
            }
        }
    }

    /// An attitude estimate and the IMU sample it includes last (for the body rates) arrived
    /// at host time `now_ns`: runs one step and publishes. Returns the pipe-frame turn when a
    /// phase-3 turn completed (the caller may re-base its attitude filter by it; the estimate's
    /// `frame_turns` tells the controller when it has, as after a re-base in another process
    /// by the status's `frame_turn_wxyz`).
    pub fn on_attitude(
        &mut self,
        imu: &ImuSample,
        att: &Attitude,
        now_ns: u64,
    ) -> Option<UnitQuaternion<f64>> {
        let stamp = att.header.stamp_ns;
        if stamp < self.last_status_ns {
            // Measured before the last status (a missed deadline's brake, stamped when it was
            // decided): stale by now, and a step on it would stamp its status back in time.
            self.counters.late_inputs += 1;
            return None;
        }
        // At a control rate below the IMU's, every n-th sample (the gains are designed for
        // the control period).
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
        if !self.match_frame(att) {
            let out = self.controller.inputs_stale(att.header.stamp_ns);
            self.publish(&out, now_ns);
            return None;
        }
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
        // Every status in order: a start published between two polls is not skipped over.
        while let Ok(Some(st)) = self.mission_sub.receive_copy() {
            if self.mission.on_status(&st) {
                self.controller.new_mission();
            }
        }
        let late = self
            .last_step_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > 3 * self.period_ns);
        if late && self.nav.phase != PhaseCode::from(Phase::Idle) {
            self.last_step_ns = Some(now_ns);
            // Stamped when decided, and never before the last status (an input stamp a clock
            // sync put slightly ahead of the host clock).
            let out = self
                .controller
                .deadline_missed(now_ns.max(self.last_status_ns));
            self.publish(&out, now_ns);
        }
    }
}

#[cfg(test)]
mod tests {
    use pipebot_bus::BusOptions;
    use pipebot_msgs::Header;

    use super::*;

    const MS: u64 = 1_000_000;

    /// The service on a bus of its own, the navigator's publisher and subscribers of what it
    /// publishes.
    struct Rig {
        _dir: tempfile::TempDir,
        svc: ControllerService,
        nav: Publisher<NavCommand>,
        status: Subscriber<ControllerStatus>,
        commands: Subscriber<MotorCommand>,
        _bus: Bus,
    }

    fn rig(name: &str) -> Rig {
        let dir = tempfile::tempdir().unwrap();
        let opts = BusOptions {
            root: Some(dir.path().join("bus")),
            prefix: Some(format!("ctl{}{name}_", std::process::id())),
            ..BusOptions::new(name)
        };
        let bus = Bus::open(&opts).unwrap();
        let svc = ControllerService::new(&bus, &Config::default(), StartPipe::of(None)).unwrap();
        let mut nav = bus
            .publisher(&topics::NAV, source::id(source::NAVIGATOR, 0))
            .unwrap();
        nav.publish(NavCommand::hold_here(0, 0.3556)).unwrap();
        Rig {
            status: bus.subscriber(&topics::CONTROLLER_STATUS).unwrap(),
            commands: bus.subscriber(&topics::MOTOR_CMD).unwrap(),
            svc,
            nav,
            _bus: bus,
            _dir: dir,
        }
    }

    fn imu(stamp_ns: u64) -> ImuSample {
        ImuSample {
            header: Header {
                stamp_ns,
                ..Header::default()
            },
            accel_m_s2: [0.0, 0.0, 9.81],
            ..ImuSample::default()
        }
    }

    fn attitude(stamp_ns: u64, frame_turns: u16) -> Attitude {
        Attitude {
            header: Header {
                stamp_ns,
                ..Header::default()
            },
            q_wxyz: [1.0, 0.0, 0.0, 0.0],
            valid: 1,
            frame_turns,
            ..Attitude::default()
        }
    }

    fn wheels(stamp_ns: u64) -> WheelState {
        WheelState {
            header: Header {
                stamp_ns,
                ..Header::default()
            },
            battery_v: 12.6,
            ..WheelState::default()
        }
    }

    fn step(r: &mut Rig, stamp_ns: u64, now_ns: u64) {
        r.svc.on_wheels(&wheels(stamp_ns));
        r.svc
            .on_attitude(&imu(stamp_ns), &attitude(stamp_ns, 0), now_ns);
    }

    fn drain<T: pipebot_msgs::BusMessage>(sub: &mut Subscriber<T>) -> Vec<T> {
        std::iter::from_fn(|| sub.receive_copy().unwrap()).collect()
    }

    fn stamps<T: pipebot_msgs::BusMessage>(samples: &[T]) -> Vec<u64> {
        samples.iter().map(|s| s.header().stamp_ns).collect()
    }

    fn assert_monotonic(what: &str, stamps: &[u64]) {
        for w in stamps.windows(2) {
            assert!(w[1] >= w[0], "{what} went back: {stamps:?}");
        }
    }

    /// Issue 17, item 8: a missed deadline's brake is stamped with host time; the attitude
    /// sample measured before it, arriving after it, was stepped on and stamped the status
    /// 0.3–2.5 ms back.
    #[test]
    fn a_deadline_brake_then_a_late_attitude_sample_keeps_the_stamps_monotonic() {
        let mut r = rig("deadline");
        let t0 = 1_000 * MS;
        step(&mut r, t0, t0 + MS);
        step(&mut r, t0 + 5 * MS, t0 + 6 * MS);
        // Nothing for 20 ms: the owner's tick at t0 + 26 ms brakes for the missed deadline.
        r.svc.poll(t0 + 26 * MS);
        assert_eq!(r.svc.controller().status().deadline_misses, 1);
        // Then the sample measured at t0 + 10 ms arrives (a burst held up in the link): stale
        // since the deadline, refused and counted.
        step(&mut r, t0 + 10 * MS, t0 + 27 * MS);
        assert_eq!(r.svc.counters().late_inputs, 1);
        // The first sample measured after the deadline runs a normal step.
        step(&mut r, t0 + 30 * MS, t0 + 31 * MS);
        step(&mut r, t0 + 35 * MS, t0 + 36 * MS);
        let status = drain(&mut r.status);
        assert_eq!(
            stamps(&status),
            [t0, t0 + 5 * MS, t0 + 26 * MS, t0 + 30 * MS, t0 + 35 * MS]
        );
        assert_eq!(status[2].flags & pipebot_msgs::CONTROL_FLAG_INPUT_STALE, 8);
        assert_eq!(status[3].flags & pipebot_msgs::CONTROL_FLAG_INPUT_STALE, 0);
        assert_eq!(status[3].phase, PhaseCode::from(Phase::Stabilise));
        let commands = drain(&mut r.commands);
        assert_eq!(commands.len(), 5);
        assert_monotonic("pipebot/motor/cmd", &stamps(&commands));
    }

    /// The stale-wheels brake is stamped with the attitude's time; so is the step after it.
    #[test]
    fn a_stale_wheels_brake_then_a_normal_step_keeps_the_stamps_monotonic() {
        let mut r = rig("stale");
        let t0 = 1_000 * MS;
        step(&mut r, t0, t0 + MS);
        // (The topic's queue is shorter than the test: drained as it goes.)
        let mut status = drain(&mut r.status);
        let mut commands = drain(&mut r.commands);
        // The wheel reports stop; the attitude goes on: braked for stale wheels after 50 ms.
        for k in 1..=12 {
            let t = t0 + k * 5 * MS;
            r.svc.on_attitude(&imu(t), &attitude(t, 0), t + MS);
            status.extend(drain(&mut r.status));
            commands.extend(drain(&mut r.commands));
        }
        assert!(r.svc.counters().stale_wheels >= 1);
        // A deadline on top (the owner's tick, 20 ms of silence), then the wheels resume.
        r.svc.poll(t0 + 81 * MS);
        step(&mut r, t0 + 85 * MS, t0 + 86 * MS);
        status.extend(drain(&mut r.status));
        commands.extend(drain(&mut r.commands));
        assert_eq!(status.len(), 15);
        assert_monotonic("pipebot/controller/status", &stamps(&status));
        let last = status.last().unwrap();
        assert_eq!(last.header.stamp_ns, t0 + 85 * MS);
        assert_eq!(last.flags & pipebot_msgs::CONTROL_FLAG_INPUT_STALE, 0);
        assert_monotonic("pipebot/motor/cmd", &stamps(&commands));
        drop(r.nav);
    }

    /// A controller restarted mid-mission counts no turns while the attitude filter of the
    /// driver thread has been re-based by two: it takes the filter's count (its estimate is in
    /// the current pipe frame). An estimate two turns behind the controller's cannot be
    /// related to its frame: braked and counted.
    #[test]
    fn the_controller_takes_over_the_filters_turn_count_and_brakes_on_a_frame_it_cannot_know() {
        let mut r = rig("frames");
        let t0 = 1_000 * MS;
        r.svc.on_wheels(&wheels(t0));
        r.svc.on_attitude(&imu(t0), &attitude(t0, 2), t0 + MS);
        assert_eq!(r.svc.counters().frame_turns_adopted, 1);
        assert_eq!(r.svc.controller().status().frame_turns, 2);
        let status = drain(&mut r.status);
        assert_eq!(status[0].frame_turns, 2);
        assert_eq!(status[0].flags & pipebot_msgs::CONTROL_FLAG_INPUT_STALE, 0);
        // The same count: a normal step.
        let t = t0 + 5 * MS;
        r.svc.on_wheels(&wheels(t));
        r.svc.on_attitude(&imu(t), &attitude(t, 2), t + MS);
        // One behind (the last turn on its way to the filter): steps on.
        let t = t0 + 10 * MS;
        r.svc.on_wheels(&wheels(t));
        r.svc.on_attitude(&imu(t), &attitude(t, 1), t + MS);
        assert_eq!(r.svc.counters().frame_mismatches, 0);
        // Two behind: braked.
        let t = t0 + 15 * MS;
        r.svc.on_wheels(&wheels(t));
        r.svc.on_attitude(&imu(t), &attitude(t, 0), t + MS);
        assert_eq!(r.svc.counters().frame_mismatches, 1);
        let status = drain(&mut r.status);
        assert_eq!(status.len(), 3);
        assert_eq!(status[1].flags & pipebot_msgs::CONTROL_FLAG_INPUT_STALE, 0);
        assert_ne!(status[2].flags & pipebot_msgs::CONTROL_FLAG_INPUT_STALE, 0);
    }
}
