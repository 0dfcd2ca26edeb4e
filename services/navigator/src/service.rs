//! The navigator on the bus: `pipebot/pose`, `pipebot/controller/status`, `pipebot/safety` and
//! `pipebot/measurement/status` in;
//! `pipebot/nav`, `pipebot/mission/status` and `pipebot/mission/measure` out; the mission
//! request-response service `pipebot/mission/control` answered.
//!
//! Sans-loop like the controller's service: the owner calls [`NavigatorService::on_pose`] per
//! pose sample and [`NavigatorService::poll`] on its tick (requests, status when due).
//!
//! # Requests
//! Every request is checked field by field ([`check_request`]) before
//! anything is done with it: one out of bounds (an unknown action, a speed that is NaN or
//! above 3 m/s, a route path that is relative, not UTF-8 or has a NUL inside, a non-zero
//! reserved byte) is answered `accepted = 0` with `field: cause`, and counted
//! ([`NavigatorService::request_counts`]).
//!
//! # Mission start
//! A start names a route file, which may be large, a FIFO or on a slow disk: it is read,
//! parsed and checked on the [`RouteLoader`]'s thread, never in `poll`, which only hands the
//! file over and later takes the result without blocking. The request is answered when the
//! verdict is known — the file refused (one line naming it and the limit), a mission under way
//! ("a mission is already Travelling: abort it first", as before), the robot check failed,
//! or started once the owner's per-route data is built (the daemon: the localizer on the new
//! route) — so the reply still says whether the start was taken and why not; the client waits
//! for it within its timeout. Meanwhile every other request is answered at once, a second
//! start is refused ("a route map is being loaded already"), and the mission steps on. A
//! route is taken only in a safe state: no mission under way when its check arrives, and
//! the client still waiting when it is ready (a start whose client gave up is abandoned, not
//! started behind its back).

use std::time::Duration;

use pipebot_bus::rpc::Deferred;
use pipebot_bus::{Bus, BusError, Publisher, Server, Subscriber, rpc::MISSION_SERVICE};
use pipebot_config::Config;
use pipebot_msgs::{
    ControllerStatus, FixedStr, MeasureEvent, MeasurementStatus, MissionReply, MissionRequest,
    MissionStatus, NavCommand, PoseEstimate, SafetyState, source, topics,
};
use pipebot_route::RouteMap;

use crate::loader::{Loaded, LoaderGone, Prepare, RouteLoader, SpawnError};
use crate::{CheckedRequest, MissionError, NavOutput, Navigator, StopRecord, check_request};

/// Period of `pipebot/mission/status` when nothing changes, ns.
pub const STATUS_PERIOD_NS: u64 = 100_000_000;

/// Why the navigator's ports could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A bus port.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The route loader's thread.
    #[error(transparent)]
    Loader(#[from] SpawnError),
}

/// A start whose route is on the loader's thread.
struct PendingStart {
    /// The request to answer; `None` for the daemon's autostart.
    request: Option<Deferred<MissionRequest, MissionReply>>,
    path: String,
    speed_m_s: f64,
    since_ns: u64,
}

/// Counts of the mission starts through the loader.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StartCounts {
    /// Started.
    pub started: u64,
    /// Refused: the file, the robot check, a mission under way, a load under way.
    pub refused: u64,
    /// Dropped because the client gave up waiting before the verdict.
    pub abandoned: u64,
}

/// Counts of the mission requests taken from the bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RequestCounts {
    /// Requests taken.
    pub received: u64,
    /// Refused by [`check_request`] (a field out of its bounds): answered with the field and
    /// the cause, nothing done.
    pub invalid: u64,
    /// Failed receives on the service port (a request that may have been lost there).
    pub receive_errors: u64,
    /// Answers that could not be delivered (the client left before the answer).
    pub undelivered: u64,
}

/// The navigator with its bus ports; `P` is what the owner builds per route off its thread
/// (see [`NavigatorService::with_preparation`]).
pub struct NavigatorService<P: Send + 'static = ()> {
    nav: Navigator,
    loader: RouteLoader<P>,
    pending: Option<PendingStart>,
    starts: StartCounts,
    ctl_sub: Subscriber<ControllerStatus>,
    ctl: ControllerStatus,
    safety_sub: Subscriber<SafetyState>,
    measurement_sub: Subscriber<MeasurementStatus>,
    nav_pub: Publisher<NavCommand>,
    status_pub: Publisher<MissionStatus>,
    measure_pub: Publisher<MeasureEvent>,
    server: Server<MissionRequest, MissionReply>,
    last_status_ns: u64,
    last_state: Option<pipebot_msgs::MissionStateCode>,
    publish_failures: u64,
    requests: RequestCounts,
}

impl NavigatorService<()> {
    /// Opens the ports on `bus` (one mission server per bus: a second daemon is refused).
    pub fn new(bus: &Bus, config: &Config) -> Result<Self, ServiceError> {
        Self::with_preparation(bus, config, Box::new(|_: &RouteMap| ()))
    }
}

impl<P: Send + 'static> NavigatorService<P> {
    /// Opens the ports on `bus` (one mission server per bus: a second daemon is refused) and
    /// starts the route loader, which runs `prepare` on each route about to be started; what
    /// it builds is handed back by [`NavigatorService::poll`] with the start.
    pub fn with_preparation(
        bus: &Bus,
        config: &Config,
        prepare: Prepare<P>,
    ) -> Result<Self, ServiceError> {
        let src = source::id(source::NAVIGATOR, 0);
        Ok(Self {
            nav: Navigator::new(&config.mission, &config.robot),
            loader: RouteLoader::spawn(&config.robot, prepare)?,
            pending: None,
            starts: StartCounts::default(),
            ctl_sub: bus
                .subscriber(&topics::CONTROLLER_STATUS)?
                .only_from_daemon(bus),
            ctl: ControllerStatus::default(),
            // The watchdog's recovery asks the navigator for motion: only the daemon's counts.
            safety_sub: bus.subscriber(&topics::SAFETY)?.only_from_daemon(bus),
            // A measurement's status ends a dwell, after which the robot moves on: only the
            // daemon's measurement service counts.
            measurement_sub: bus
                .subscriber(&topics::MEASUREMENT_STATUS)?
                .only_from_daemon(bus),
            nav_pub: bus.publisher(&topics::NAV, src)?,
            status_pub: bus.publisher(&topics::MISSION_STATUS, src)?,
            measure_pub: bus.publisher(&topics::MEASURE, src)?,
            server: bus.server(MISSION_SERVICE)?,
            last_status_ns: 0,
            last_state: None,
            publish_failures: 0,
            requests: RequestCounts::default(),
        })
    }

    /// The state machine.
    pub fn navigator(&self) -> &Navigator {
        &self.nav
    }

    /// Makes the dwells at stops with a measurement wait for it
    /// ([`Navigator::set_wait_for_measurement`]; the daemon: `probes.enabled`, and
    /// `probes.settle_timeout_s` plus a margin).
    pub fn set_wait_for_measurement(&mut self, on: bool, wait_max_s: f64) {
        self.nav.set_wait_for_measurement(on, wait_max_s);
    }

    /// The stops made so far.
    pub fn stops(&self) -> &[StopRecord] {
        self.nav.stops()
    }

    /// Samples that could not be published.
    pub fn publish_failures(&self) -> u64 {
        self.publish_failures
    }

    /// The mission starts through the loader so far.
    pub fn start_counts(&self) -> StartCounts {
        self.starts
    }

    /// The mission requests taken from the bus so far.
    pub fn request_counts(&self) -> RequestCounts {
        RequestCounts {
            undelivered: self.server.send_failures(),
            ..self.requests
        }
    }

    /// Whether a start's route is being loaded (its request not answered yet).
    pub fn loading(&self) -> bool {
        self.pending.is_some()
    }

    /// Whether the loader's thread still works on a job (also one of an abandoned start).
    pub fn loader_busy(&self) -> bool {
        self.loader.busy()
    }

    /// Starts a mission on `route` now, on the calling thread (tests and tools; what `prepare`
    /// would build for it is the caller's to build).
    pub fn start(&mut self, route: RouteMap, now_ns: u64) -> Result<(), MissionError> {
        let r = self.nav.start(route, now_ns);
        self.publish_status(now_ns);
        r
    }

    /// The daemon's autostart on the configured `route`: checked here against the robot, then
    /// prepared on the loader's thread like a requested start; [`NavigatorService::poll`]
    /// starts the mission and hands over what was built once it is ready (a long route's
    /// localizer takes seconds, which the first steps must not wait for). Refused while a
    /// mission is under way or a start loads.
    pub fn autostart(&mut self, route: RouteMap, now_ns: u64) -> Result<(), MissionError> {
        self.nav.can_start()?;
        crate::check_route(self.nav.robot(), &route)?;
        if self.pending.is_some() || self.loader.prepare(Box::new(route)).is_err() {
            return Err(MissionError::Busy {
                state: self.nav.state(),
            });
        }
        self.pending = Some(PendingStart {
            request: None,
            path: "the configured route".to_owned(),
            speed_m_s: 0.0,
            since_ns: now_ns,
        });
        Ok(())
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
        // Every status in order (a Done is not to be skipped for a later Idle).
        while let Ok(Some(m)) = self.measurement_sub.receive_copy() {
            self.nav.on_measurement_status(&m);
        }
        let out = self.nav.step(pose, &self.ctl, now_ns);
        self.publish(&out, now_ns);
        out
    }

    /// The owner's tick: answers mission requests, takes the route loader's result, and
    /// publishes the status when due. Never blocks. Returns what `prepare` built for a mission
    /// started in this call (the owner sets up on it: the route is
    /// [`Navigator::route`]).
    pub fn poll(&mut self, now_ns: u64) -> Option<P> {
        loop {
            let request = match self.server.take() {
                Ok(Some(r)) => r,
                Ok(None) => break,
                Err(e) => {
                    self.requests.receive_errors += 1;
                    tracing::warn!("mission requests: {e}");
                    break;
                }
            };
            self.on_request(request, now_ns);
        }
        let started = self.on_loader(now_ns);
        if now_ns.saturating_sub(self.last_status_ns) >= STATUS_PERIOD_NS
            || self.last_state != Some(self.nav.status().state)
        {
            self.publish_status(now_ns);
        }
        started
    }

    fn on_request(&mut self, request: Deferred<MissionRequest, MissionReply>, now_ns: u64) {
        self.requests.received += 1;
        let req = *request.request();
        let (path, speed_m_s) = match check_request(&req) {
            Err(e) => {
                // Before anything is done with it: no file is opened for a bad path.
                self.requests.invalid += 1;
                tracing::warn!(field = e.field(), "mission request refused: {e}");
                let reply = self.reply(false, &e.to_string(), now_ns);
                self.server.answer(request, reply);
                return;
            }
            Ok(CheckedRequest::Start {
                route_path,
                speed_m_s,
            }) => (route_path.to_owned(), speed_m_s),
            Ok(other) => {
                let reply = answer(&mut self.nav, other, now_ns);
                self.server.answer(request, reply);
                return;
            }
        };
        if let Some(p) = &self.pending {
            let why = format!(
                // The path last: a reply holds 104 bytes, and a long path must not cut off
                // what the operator is to do.
                "a route map is being loaded already (for {:.1} s): wait for that start's \
                 answer; loading {}",
                Duration::from_nanos(now_ns.saturating_sub(p.since_ns)).as_secs_f64(),
                p.path,
            );
            self.refuse(Some(request), &path, &why, now_ns);
            return;
        }
        if self.loader.busy() || !self.loader.check(&path) {
            // Still building for a start whose client gave up (or the thread is gone).
            self.refuse(
                Some(request),
                &path,
                "the route loader is still busy with an abandoned start: retry shortly",
                now_ns,
            );
            return;
        }
        tracing::info!(route = %path, "mission start: loading the route map");
        self.pending = Some(PendingStart {
            request: Some(request),
            path,
            speed_m_s,
            since_ns: now_ns,
        });
    }

    fn reply(&self, accepted: bool, message: &str, now_ns: u64) -> MissionReply {
        let mut status = self.nav.status();
        status.header.stamp_ns = now_ns;
        MissionReply {
            status,
            accepted: u8::from(accepted),
            message: FixedStr::new(message),
            ..MissionReply::default()
        }
    }

    fn refuse(
        &mut self,
        request: Option<Deferred<MissionRequest, MissionReply>>,
        route: &str,
        why: &str,
        now_ns: u64,
    ) {
        self.starts.refused += 1;
        match request {
            Some(request) => {
                tracing::warn!(route, "mission start refused: {why}");
                let reply = self.reply(false, why, now_ns);
                self.server.answer(request, reply);
            }
            None => tracing::error!(route, "mission autostart refused: {why}"),
        }
    }

    /// Takes the loader's result, if any, and moves the pending start on.
    fn on_loader(&mut self, now_ns: u64) -> Option<P> {
        if let Some(p) = &self.pending
            && p.request.as_ref().is_some_and(|r| !r.client_waiting())
        {
            // The client gave up: nothing is started that nobody was told about. A result
            // still to come is dropped when it arrives.
            let p = self.pending.take()?;
            self.starts.abandoned += 1;
            tracing::warn!(
                route = %p.path,
                "mission start abandoned: the client stopped waiting before the route was \
                 loaded"
            );
        }
        let loaded = match self.loader.try_take() {
            Ok(Some(l)) => l,
            Ok(None) => return None,
            Err(LoaderGone) => {
                let p = self.pending.take()?;
                self.refuse(
                    p.request,
                    &p.path,
                    &format!("mission start failed: {LoaderGone}"),
                    now_ns,
                );
                return None;
            }
        };
        let Some(p) = self.pending.take() else {
            return None; // the result of an abandoned start
        };
        match loaded {
            Loaded::Checked { result, took, .. } => {
                tracing::debug!(route = %p.path, took_ms = took.as_millis(), "route map checked");
                let route = match result {
                    Ok(r) => r,
                    Err(why) => {
                        self.refuse(p.request, &p.path, &why, now_ns);
                        return None;
                    }
                };
                if let Err(e) = self.nav.can_start() {
                    self.refuse(p.request, &p.path, &e.to_string(), now_ns);
                    return None;
                }
                match self.loader.prepare(route) {
                    Ok(()) => self.pending = Some(p),
                    Err(_) => self.refuse(
                        p.request,
                        &p.path,
                        "mission start failed: the route loader took no job",
                        now_ns,
                    ),
                }
                None
            }
            Loaded::Prepared {
                route,
                prepared,
                took,
            } => {
                tracing::debug!(route = %p.path, took_ms = took.as_millis(), "route prepared");
                let name = route.name().to_owned();
                match self.nav.start_with_speed(*route, p.speed_m_s, now_ns) {
                    Ok(()) => {
                        self.starts.started += 1;
                        if p.request.is_some() {
                            tracing::info!(route = %p.path, name = %name, "mission started");
                        } else {
                            tracing::info!(route = %name, "mission started (autostart)");
                        }
                        if let Some(request) = p.request {
                            let reply = self.reply(true, &format!("started \"{name}\""), now_ns);
                            self.server.answer(request, reply);
                        }
                        Some(prepared)
                    }
                    Err(e) => {
                        self.refuse(p.request, &p.path, &e.to_string(), now_ns);
                        None
                    }
                }
            }
        }
    }
}

/// The answer to a checked request other than a start (which the loader answers).
fn answer(nav: &mut Navigator, req: CheckedRequest<'_>, now_ns: u64) -> MissionReply {
    let result: Result<String, String> = match req {
        CheckedRequest::Status => Ok("status".to_owned()),
        CheckedRequest::Start { .. } => Err("mission start is answered by the loader".to_owned()),
        CheckedRequest::Pause => nav
            .pause(now_ns)
            .map(|()| "paused".to_owned())
            .map_err(|e| e.to_string()),
        CheckedRequest::Resume => nav
            .resume(now_ns)
            .map(|()| "resumed".to_owned())
            .map_err(|e| e.to_string()),
        CheckedRequest::Abort => nav
            .abort(now_ns)
            .map(|()| "aborted".to_owned())
            .map_err(|e| e.to_string()),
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
