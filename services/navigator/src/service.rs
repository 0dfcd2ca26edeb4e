//! The navigator on the bus: `pipebot/pose`, `pipebot/controller/status` and `pipebot/safety` in;
//! `pipebot/nav`, `pipebot/mission/status` and `pipebot/mission/measure` out; the mission
//! request-response service `pipebot/mission/control` answered.
//!
//! Sans-loop like the controller's service: the owner calls [`NavigatorService::on_pose`] per
//! pose sample and [`NavigatorService::poll`] on its tick (requests, status when due).

use std::path::Path;

use pipebot_bus::{Bus, BusError, Publisher, Server, Subscriber, rpc::MISSION_SERVICE};
use pipebot_config::Config;
use pipebot_msgs::{
    ControllerStatus, FixedStr, MeasureEvent, MissionAction, MissionReply, MissionRequest,
    MissionStatus, NavCommand, PoseEstimate, SafetyState, source, topics,
};
use pipebot_route::RouteMap;

use crate::{MissionError, NavOutput, Navigator, StopRecord};

/// Period of `pipebot/mission/status` when nothing changes, ns.
pub const STATUS_PERIOD_NS: u64 = 100_000_000;

/// The navigator with its bus ports.
pub struct NavigatorService {
    nav: Navigator,
    ctl_sub: Subscriber<ControllerStatus>,
    ctl: ControllerStatus,
    safety_sub: Subscriber<SafetyState>,
    nav_pub: Publisher<NavCommand>,
    status_pub: Publisher<MissionStatus>,
    measure_pub: Publisher<MeasureEvent>,
    server: Server<MissionRequest, MissionReply>,
    last_status_ns: u64,
    last_state: Option<pipebot_msgs::MissionStateCode>,
    publish_failures: u64,
}

impl NavigatorService {
    /// Opens the ports on `bus` (one mission server per bus: a second daemon is refused).
    pub fn new(bus: &Bus, config: &Config) -> Result<Self, BusError> {
        let src = source::id(source::NAVIGATOR, 0);
        Ok(Self {
            nav: Navigator::new(&config.mission, &config.robot),
            ctl_sub: bus.subscriber(&topics::CONTROLLER_STATUS)?,
            ctl: ControllerStatus::default(),
            safety_sub: bus.subscriber(&topics::SAFETY)?,
            nav_pub: bus.publisher(&topics::NAV, src)?,
            status_pub: bus.publisher(&topics::MISSION_STATUS, src)?,
            measure_pub: bus.publisher(&topics::MEASURE, src)?,
            server: bus.server(MISSION_SERVICE)?,
            last_status_ns: 0,
            last_state: None,
            publish_failures: 0,
        })
    }

    /// The state machine.
    pub fn navigator(&self) -> &Navigator {
        &self.nav
    }

    /// The stops made so far.
    pub fn stops(&self) -> &[StopRecord] {
        self.nav.stops()
    }

    /// Samples that could not be published.
    pub fn publish_failures(&self) -> u64 {
        self.publish_failures
    }

    /// Starts a mission on `route` (the daemon's autostart).
    pub fn start(&mut self, route: RouteMap, now_ns: u64) -> Result<(), MissionError> {
        let r = self.nav.start(route, now_ns);
        self.publish_status(now_ns);
        r
    }

    fn publish_status(&mut self, now_ns: u64) {
        let mut st = self.nav.status();
        st.header.stamp_ns = now_ns;
        self.last_status_ns = now_ns;
        self.last_state = Some(st.state);
        if self.status_pub.publish(st).is_err() {
            self.publish_failures += 1;
        }
    }

    fn publish(&mut self, out: &NavOutput, now_ns: u64) {
        if self.nav_pub.publish(out.nav).is_err() {
            self.publish_failures += 1;
        }
        if let Some(m) = out.measure
            && self.measure_pub.publish(m).is_err()
        {
            self.publish_failures += 1;
        }
        if self.last_state != Some(out.status.state)
            || now_ns.saturating_sub(self.last_status_ns) >= STATUS_PERIOD_NS
        {
            self.publish_status(now_ns);
        }
    }

    /// A pose estimate arrived at host time `now_ns`: one step of the mission.
    pub fn on_pose(&mut self, pose: &PoseEstimate, now_ns: u64) -> NavOutput {
        if let Ok(Some(c)) = self.ctl_sub.latest() {
            self.ctl = c;
        }
        if let Ok(Some(s)) = self.safety_sub.latest() {
            self.nav.on_safety(&s);
        }
        let out = self.nav.step(pose, &self.ctl, now_ns);
        self.publish(&out, now_ns);
        out
    }

    /// The owner's tick: answers mission requests and publishes the status when due.
    pub fn poll(&mut self, now_ns: u64) {
        let nav = &mut self.nav;
        let _ = self.server.poll(|req| answer(nav, req, now_ns));
        if now_ns.saturating_sub(self.last_status_ns) >= STATUS_PERIOD_NS
            || self.last_state != Some(self.nav.status().state)
        {
            self.publish_status(now_ns);
        }
    }
}

fn answer(nav: &mut Navigator, req: &MissionRequest, now_ns: u64) -> MissionReply {
    let result: Result<String, String> = match req.action.get() {
        Some(MissionAction::Status) => Ok("status".to_owned()),
        Some(MissionAction::Start) => {
            let path = req.route_path.as_str();
            match RouteMap::load(Path::new(path)) {
                Err(e) => Err(format!("route map: {e}")),
                Ok(route) => {
                    let name = route.name().to_owned();
                    nav.start_with_speed(route, req.speed_m_s, now_ns)
                        .map(|()| format!("started \"{name}\""))
                        .map_err(|e| e.to_string())
                }
            }
        }
        Some(MissionAction::Pause) => nav
            .pause(now_ns)
            .map(|()| "paused".to_owned())
            .map_err(|e| e.to_string()),
        Some(MissionAction::Resume) => nav
            .resume(now_ns)
            .map(|()| "resumed".to_owned())
            .map_err(|e| e.to_string()),
        Some(MissionAction::Abort) => nav
            .abort(now_ns)
            .map(|()| "aborted".to_owned())
            .map_err(|e| e.to_string()),
        None => Err(format!("unknown mission action {}", req.action.0)),
    };
    let mut status = nav.status();
    status.header.stamp_ns = now_ns;
    let (accepted, message) = match &result {
        Ok(m) => (1, m.as_str()),
        Err(m) => (0, m.as_str()),
    };
    MissionReply {
        status,
        accepted,
        message: FixedStr::new(message),
        ..MissionReply::default()
    }
}
