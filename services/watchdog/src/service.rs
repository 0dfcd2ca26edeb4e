//! The watchdog on the bus: every sensor, command, pose, mission, link and heartbeat topic in;
//! `pipebot/safety` out at a fixed rate (its only publisher: iceoryx2 refuses a second one).
//!
//! Sans-loop: the owner calls [`WatchdogService::poll`] once per period (`watchdog.rate_hz`);
//! it drains the subscriptions, decides, publishes and logs mode changes.

use pipebot_bus::{Bus, BusError, Publisher, Subscriber};
use pipebot_config::Config;
use pipebot_msgs::{
    Attitude, ControllerStatus, Heartbeat, ImuSample, LinkStats, MissionStatus, MotorCommand,
    NavCommand, PoseEstimate, RangeSample, SafetyMode, SafetyState, WheelState, source, topics,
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
    attitude: Subscriber<Attitude>,
    controller: Subscriber<ControllerStatus>,
    range: Subscriber<RangeSample>,
    pose: Subscriber<PoseEstimate>,
    mission: Subscriber<MissionStatus>,
    link: Subscriber<LinkStats>,
    heartbeat: Subscriber<Heartbeat>,
    /// Read only to find foreign publishers (the navigator's commands reach the controller).
    nav: Subscriber<NavCommand>,
    safety: Publisher<SafetyState>,
    last: SafetyState,
    publish_failures: u64,
    iox_config: pipebot_bus::IceoryxConfig,
    last_node_scan_ns: u64,
    foreign_logged: Option<String>,
}

impl WatchdogService {
    /// Opens the ports on `bus`; fails when another watchdog already publishes
    /// `pipebot/safety`.
    pub fn new(bus: &Bus, config: &Config) -> Result<Self, BusError> {
        // Every input decides whether the motors are armed: only the daemon's samples count.
        Ok(Self {
            wd: Watchdog::new(config),
            wheels: bus.subscriber(&topics::WHEELS)?.only_from_daemon(bus),
            motor: bus.subscriber(&topics::MOTOR_CMD)?.only_from_daemon(bus),
            imu: bus.subscriber(&topics::IMU)?.only_from_daemon(bus),
            attitude: bus.subscriber(&topics::ATTITUDE)?.only_from_daemon(bus),
            controller: bus
                .subscriber(&topics::CONTROLLER_STATUS)?
                .only_from_daemon(bus),
            range: bus.subscriber(&topics::RANGE)?.only_from_daemon(bus),
            pose: bus.subscriber(&topics::POSE)?.only_from_daemon(bus),
            mission: bus
                .subscriber(&topics::MISSION_STATUS)?
                .only_from_daemon(bus),
            link: bus.subscriber(&topics::LINK)?.only_from_daemon(bus),
            heartbeat: bus.subscriber(&topics::HEARTBEAT)?.only_from_daemon(bus),
            nav: bus.subscriber(&topics::NAV)?.only_from_daemon(bus),
            safety: bus.publisher(&topics::SAFETY, source::id(source::WATCHDOG, 0))?,
            last: SafetyState::default(),
            publish_failures: 0,
            iox_config: bus.iceoryx2_config().clone(),
            last_node_scan_ns: 0,
            foreign_logged: None,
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

    /// Samples the watchdog's inputs refused because a process other than the daemon sent them.
    pub fn refused(&self) -> u64 {
        self.wheels.refused()
            + self.motor.refused()
            + self.imu.refused()
            + self.attitude.refused()
            + self.controller.refused()
            + self.range.refused()
            + self.pose.refused()
            + self.mission.refused()
            + self.link.refused()
            + self.heartbeat.refused()
            + self.nav.refused()
    }

    /// Looks for publishers that are not the daemon's on the topics whose content moves the
    /// robot, flags the first found on `pipebot/safety` and logs each new one once.
    fn scan_foreign(&mut self) {
        let found = [
            (topics::NAV.name, self.nav.foreign_publisher()),
            (topics::MOTOR_CMD.name, self.motor.foreign_publisher()),
            (
                topics::MISSION_STATUS.name,
                self.mission.foreign_publisher(),
            ),
            (topics::HEARTBEAT.name, self.heartbeat.foreign_publisher()),
        ]
        .into_iter()
        .find_map(|(topic, v)| v.map(|v| (topic, v)));
        let text = found.map(|(topic, v)| match v {
            pipebot_bus::daemon::Verdict::Foreign(pid) => {
                format!("foreign publisher {topic} pid {pid}")
            }
            other => format!("foreign publisher {topic}: {other}"),
        });
        if text != self.foreign_logged {
            if let Some(t) = &text {
                tracing::warn!(
                    refused = self.refused(),
                    "{t}: its samples are refused (nothing but the daemon moves the robot)"
                );
            } else {
                tracing::info!("no foreign publisher on the motion topics any more");
            }
            self.foreign_logged = text.clone();
        }
        self.wd.on_foreign_publisher(text.as_deref());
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
        while let Some(a) = self.attitude.receive_copy()? {
            self.wd.on_attitude(&a);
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
        // Drained so that foreign samples are counted as they come.
        while self.nav.receive()?.is_some() {}
        // iceoryx2's node list: a process killed outright leaves its node dead at once,
        // before its heartbeat goes stale.
        if now_ns.saturating_sub(self.last_node_scan_ns) >= NODE_SCAN_PERIOD_NS {
            self.last_node_scan_ns = now_ns;
            for n in pipebot_bus::dead_node_list(&self.iox_config) {
                self.wd.on_dead_node(&n.name, &n.id, now_ns);
            }
            self.scan_foreign();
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
