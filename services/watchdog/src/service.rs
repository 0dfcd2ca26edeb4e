//! The watchdog on the bus: every sensor, command, pose, mission, link and heartbeat topic in;
//! `pipebot/safety` out at a fixed rate (its only publisher: iceoryx2 refuses a second one).
//!
//! Sans-loop: the owner calls [`WatchdogService::poll`] once per period (`watchdog.rate_hz`);
//! it drains the subscriptions, decides, publishes and logs mode changes.

use pipebot_bus::{Bus, BusError, Publisher, Subscriber};
use pipebot_config::Config;
use pipebot_msgs::{
    ControllerStatus, Heartbeat, ImuSample, LinkStats, MissionStatus, MotorCommand, PoseEstimate,
    RangeSample, SafetyMode, SafetyState, WheelState, source, topics,
};

use crate::watchdog::Watchdog;

/// How often the watchdog reads iceoryx2's node list for dead nodes, ns (a directory scan).
const NODE_SCAN_PERIOD_NS: u64 = 250_000_000;

/// The watchdog with its bus ports.
pub struct WatchdogService {
    wd: Watchdog,
    wheels: Subscriber<WheelState>,
    motor: Subscriber<MotorCommand>,
    imu: Subscriber<ImuSample>,
    controller: Subscriber<ControllerStatus>,
    range: Subscriber<RangeSample>,
    pose: Subscriber<PoseEstimate>,
    mission: Subscriber<MissionStatus>,
    link: Subscriber<LinkStats>,
    heartbeat: Subscriber<Heartbeat>,
    safety: Publisher<SafetyState>,
    last: SafetyState,
    publish_failures: u64,
    iox_config: pipebot_bus::IceoryxConfig,
    last_node_scan_ns: u64,
}

impl WatchdogService {
    /// Opens the ports on `bus`; fails when another watchdog already publishes
    /// `pipebot/safety`.
    pub fn new(bus: &Bus, config: &Config) -> Result<Self, BusError> {
        Ok(Self {
            wd: Watchdog::new(config),
            wheels: bus.subscriber(&topics::WHEELS)?,
            motor: bus.subscriber(&topics::MOTOR_CMD)?,
            imu: bus.subscriber(&topics::IMU)?,
            controller: bus.subscriber(&topics::CONTROLLER_STATUS)?,
            range: bus.subscriber(&topics::RANGE)?,
            pose: bus.subscriber(&topics::POSE)?,
            mission: bus.subscriber(&topics::MISSION_STATUS)?,
            link: bus.subscriber(&topics::LINK)?,
            heartbeat: bus.subscriber(&topics::HEARTBEAT)?,
            safety: bus.publisher(&topics::SAFETY, source::id(source::WATCHDOG, 0))?,
            last: SafetyState::default(),
            publish_failures: 0,
            iox_config: bus.iceoryx2_config().clone(),
            last_node_scan_ns: 0,
        })
    }

    /// The decision logic.
    pub fn watchdog(&self) -> &Watchdog {
        &self.wd
    }

    /// The last published sample.
    pub fn last(&self) -> &SafetyState {
        &self.last
    }

    /// Safety samples that could not be published.
    pub fn publish_failures(&self) -> u64 {
        self.publish_failures
    }

    /// Drains the inputs, decides at `now_ns`, publishes `pipebot/safety` and logs a mode
    /// change. Inputs are fed in dependency order (commands before the wheels they explain).
    pub fn poll(&mut self, now_ns: u64) -> Result<&SafetyState, BusError> {
        while let Some(h) = self.heartbeat.receive_copy()? {
            self.wd.on_heartbeat(&h);
        }
        while let Some(l) = self.link.receive_copy()? {
            self.wd.on_link(&l);
        }
        while let Some(m) = self.mission.receive_copy()? {
            self.wd.on_mission(&m);
        }
        while let Some(c) = self.motor.receive_copy()? {
            self.wd.on_motor_command(&c);
        }
        while let Some(w) = self.wheels.receive_copy()? {
            self.wd.on_wheels(&w);
        }
        while let Some(i) = self.imu.receive_copy()? {
            self.wd.on_imu(&i);
        }
        while let Some(c) = self.controller.receive_copy()? {
            self.wd.on_controller_status(&c);
        }
        while let Some(p) = self.pose.receive_copy()? {
            self.wd.on_pose(&p);
        }
        while let Some(r) = self.range.receive_copy()? {
            self.wd.on_range(&r);
        }
        // iceoryx2's node list: a process killed outright leaves its node dead at once,
        // before its heartbeat goes stale.
        if now_ns.saturating_sub(self.last_node_scan_ns) >= NODE_SCAN_PERIOD_NS {
            self.last_node_scan_ns = now_ns;
            for n in pipebot_bus::dead_node_list(&self.iox_config) {
                self.wd.on_dead_node(&n.name, &n.id, now_ns);
            }
        }
        let s = self.wd.step(now_ns);
        if let Some(t) = self.wd.take_transition() {
            let at = t.position_m;
            match t.to {
                SafetyMode::SafeStop => tracing::error!(
                    reason = t.reason.name(),
                    position_m = at,
                    "ALARM: safe stop: {}",
                    t.detail
                ),
                SafetyMode::Fault | SafetyMode::Recovering => tracing::warn!(
                    reason = t.reason.name(),
                    position_m = at,
                    "watchdog {} -> {}: {}",
                    t.from.name(),
                    t.to.name(),
                    t.detail
                ),
                _ => tracing::info!(
                    reason = t.reason.name(),
                    "watchdog {} -> {}: {}",
                    t.from.name(),
                    t.to.name(),
                    t.detail
                ),
            }
        }
        match self.safety.publish(s) {
            Ok(_) => {}
            Err(e) => {
                self.publish_failures += 1;
                tracing::debug!("safety sample not published: {e}");
            }
        }
        self.last = s;
        Ok(&self.last)
    }
}
