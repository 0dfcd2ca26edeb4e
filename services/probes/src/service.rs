//! The probe service on the bus: serves `pipebot/probe/control`, forwards to the node on
//! `pipebot/probe/cmd`, takes its answers from `pipebot/probe/reply` and the mission's state
//! from `pipebot/mission/status` (both from the daemon's publishers only). [`ProbeService::poll`]
//! never blocks: the request with the node is held as a [`Deferred`] answer.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use pipebot_bus::{Bus, BusError, Deferred, PROBE_SERVICE, Publisher, Server, Subscriber};
use pipebot_config::ProbesConfig;
use pipebot_msgs::{MissionStatus, ProbeReply, ProbeRequest, source, topics};

use crate::logic::{ProbeCore, ProbeStats, Step};

/// The probe service's ports and its [`ProbeCore`].
pub struct ProbeService {
    core: ProbeCore,
    server: Server<ProbeRequest, ProbeReply>,
    waiting: Option<Deferred<ProbeRequest, ProbeReply>>,
    cmd: Publisher<ProbeRequest>,
    replies: Subscriber<ProbeReply>,
    mission: Subscriber<MissionStatus>,
}

impl std::fmt::Debug for ProbeService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProbeService")
            .field("core", &self.core)
            .finish_non_exhaustive()
    }
}

impl ProbeService {
    /// The service for `config` (its `calibration_file` resolved already) on `bus`, giving the
    /// node `node_timeout` to answer ([`crate::NODE_TIMEOUT`] in the daemon). Fails when
    /// another probe service serves on this bus.
    pub fn new(bus: &Bus, config: &ProbesConfig, node_timeout: Duration) -> Result<Self, BusError> {
        Ok(Self {
            core: ProbeCore::new(config, node_timeout, pipebot_bus::monotonic_ns()),
            server: bus.server(PROBE_SERVICE)?,
            waiting: None,
            cmd: bus.publisher(&topics::PROBE_CMD, source::id(source::PROBES, 0))?,
            // The node's answers change the calibration record, the mission's state lets
            // calibrations through: only the daemon's count.
            replies: bus.subscriber(&topics::PROBE_REPLY)?.only_from_daemon(bus),
            mission: bus
                .subscriber(&topics::MISSION_STATUS)?
                .only_from_daemon(bus),
        })
    }

    /// Takes the mission's status, the node's replies and new requests; answers what can be
    /// answered. Never blocks. `now_ns` is host monotonic time (the timeouts), the record's
    /// dates come from the wall clock.
    pub fn poll(&mut self, now_ns: u64) -> Result<(), BusError> {
        while let Some(s) = self.mission.receive_copy()? {
            self.core.mission_status(&s);
        }
        while let Some(r) = self.replies.receive_copy()? {
            if let Some(answer) = self.core.node_reply(&r, unix_now_s()) {
                self.answer_waiting(answer);
            }
        }
        if let Some(answer) = self.core.expire(now_ns) {
            self.answer_waiting(answer);
        }
        while let Some(request) = self.server.take()? {
            match self.core.request(request.request(), now_ns) {
                Step::Answer(reply) => {
                    self.server.answer(request, *reply);
                }
                Step::Forward(mut cmd) => {
                    cmd.header.stamp_ns = now_ns;
                    match self.cmd.publish(cmd) {
                        Ok(_) => self.waiting = Some(request),
                        Err(e) => {
                            let reply = self.core.forward_failed(&e.to_string());
                            self.server.answer(request, reply);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Answers the request with the node (its requester may have gone: the record was
    /// updated all the same).
    fn answer_waiting(&mut self, reply: ProbeReply) {
        if let Some(request) = self.waiting.take() {
            self.server.answer(request, reply);
        }
    }

    /// The decisions and their counters.
    pub fn core(&self) -> &ProbeCore {
        &self.core
    }

    /// What the service has done.
    pub fn stats(&self) -> ProbeStats {
        self.core.stats()
    }

    /// Node replies dropped because their publisher was not the daemon's.
    pub fn refused_replies(&self) -> u64 {
        self.replies.refused()
    }

    /// Mission statuses dropped because their publisher was not the daemon's.
    pub fn refused_mission_status(&self) -> u64 {
        self.mission.refused()
    }
}

/// Seconds since 1970 by the wall clock (0 before it, which no robot's clock reads).
fn unix_now_s() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}
