//! Request-response between pipebot processes, over iceoryx2's request-response pattern.
//!
//! A [`Server`] answers every pending request without blocking ([`Server::poll`], called from
//! the serving component's own loop); a [`Client`] sends one request and waits for its answer
//! up to a timeout ([`Client::call`]). Both are typed by [`BusMessage`]s, so the layout
//! versions in the type names are checked as for topics: a tool built against other layouts
//! is refused with a message naming both versions.
//!
//! iceoryx2 0.10 wakes nobody when a request or a response arrives, so both sides poll: the
//! server at its component's pace, the client with a short sleep while it waits.
//!
//! Like every port, servers and clients are bound to the thread that created them.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client as IoxClient;
use iceoryx2::port::server::Server as IoxServer;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::port_factory::client::ClientCreateError;
use iceoryx2::service::port_factory::request_response::PortFactory as RpcFactory;
use iceoryx2::service::port_factory::server::ServerCreateError;
use pipebot_msgs::BusMessage;

use crate::service::service_name;
use crate::{Bus, BusError, Ipc, monotonic_ns};

/// The navigator's mission service: [`pipebot_msgs::MissionRequest`] in,
/// [`pipebot_msgs::MissionReply`] out (`pipebot mission …`).
pub const MISSION_SERVICE: &str = "pipebot/mission/control";

/// The probe service: [`pipebot_msgs::ProbeRequest`] in, [`pipebot_msgs::ProbeReply`] out
/// (`pipebot probe …`: calibration and one-off reads of the water-quality probes).
pub const PROBE_SERVICE: &str = "pipebot/probe/control";

/// Servers a service admits: exactly one component answers, so no second daemon on the same
/// bus can take requests meant for the first.
const MAX_SERVERS: usize = 1;
/// Clients a service admits (tools attached at once).
const MAX_CLIENTS: usize = 16;
/// Nodes a service admits: the server's, the clients', and room for a restarting server.
const MAX_NODES: usize = 20;
/// Requests one client may have in flight; [`Client::call`] has one at a time, a retry after
/// "no server yet" may overlap the drop of the previous one.
const MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 4;
/// Responses buffered per request; [`Server::poll`] sends exactly one.
const RESPONSE_BUFFER: usize = 2;
/// How often a waiting [`Client::call`] looks for its answer.
const CALL_POLL: Duration = Duration::from_millis(1);

type Service<Req, Resp> = RpcFactory<Ipc, Req, (), Resp, ()>;

/// What an operator is told when no server answers on `name`.
fn no_server_hint(name: &str) -> String {
    match name {
        MISSION_SERVICE => {
            "no mission service on the bus: is the daemon running with the navigator?".to_owned()
        }
        PROBE_SERVICE => {
            "no probe service on the bus: is the daemon running with probes enabled?".to_owned()
        }
        _ => format!("no server for {name} on the bus: is the daemon running?"),
    }
}

/// Opens (or creates) the request-response service `name` with pipebot's limits.
fn open_service<Req: BusMessage, Resp: BusMessage>(
    bus: &Bus,
    name: &'static str,
) -> Result<Service<Req, Resp>, BusError> {
    let service_name = service_name(name)?;
    let result = bus
        .node()
        .service_builder(&service_name)
        .request_response::<Req, Resp>()
        .max_servers(MAX_SERVERS)
        .max_clients(MAX_CLIENTS)
        .max_nodes(MAX_NODES)
        .max_active_requests_per_client(MAX_ACTIVE_REQUESTS_PER_CLIENT)
        .max_response_buffer_size(RESPONSE_BUFFER)
        .open_or_create();
    let service = match result {
        Ok(s) => s,
        Err(RequestResponseOpenOrCreateError::RequestResponseOpenError(
            RequestResponseOpenError::IncompatibleRequestOrResponseType,
        )) => return Err(layout_mismatch::<Req, Resp>(bus, name, &service_name)),
        Err(RequestResponseOpenOrCreateError::RequestResponseOpenError(
            e @ (RequestResponseOpenError::InsufficientPermissions
            | RequestResponseOpenError::InternalFailure),
        )) => {
            return Err(crate::error::classify_access(
                &bus.options().root,
                bus.iceoryx2_config(),
                format!("open service {name}: {e:?}"),
            ));
        }
        Err(e) => return Err(BusError::iox(format!("open service {name}"), e)),
    };
    // Limits given to open_or_create are minimum requirements when the service exists: a
    // foreign process could have created it admitting several servers.
    let found = service.static_config().max_servers();
    if found != MAX_SERVERS {
        return Err(BusError::QosMismatch {
            topic: name.to_owned(),
            what: "max_servers",
            found,
            required: MAX_SERVERS,
        });
    }
    Ok(service)
}

/// The refusal of a service whose request or response layout differs from this build's,
/// naming the type that differs with both versions.
fn layout_mismatch<Req: BusMessage, Resp: BusMessage>(
    bus: &Bus,
    name: &str,
    service_name: &ServiceName,
) -> BusError {
    let (ours, theirs) = match existing_type_names(bus, service_name) {
        Some((req, _)) if req != Req::TYPE_NAME => (Req::TYPE_NAME, format!("requests {req}")),
        Some((_, resp)) if resp != Resp::TYPE_NAME => {
            (Resp::TYPE_NAME, format!("responses {resp}"))
        }
        // Same names, other size or alignment: a build that changed a layout without
        // bumping its version.
        Some((req, resp)) => (
            Req::TYPE_NAME,
            format!("{req} -> {resp} of another size or alignment"),
        ),
        None => (
            Req::TYPE_NAME,
            "request/response types it does not disclose".to_owned(),
        ),
    };
    BusError::LayoutMismatch {
        topic: name.to_owned(),
        ours,
        theirs,
    }
}

/// The request and response type names an existing service was created with.
fn existing_type_names(bus: &Bus, name: &ServiceName) -> Option<(String, String)> {
    let details = <Ipc as iceoryx2::service::Service>::details(
        name,
        bus.iceoryx2_config(),
        MessagingPattern::RequestResponse,
    )
    .ok()??;
    let rr = details.static_details.request_response();
    Some((
        rr.request_message_type_details()
            .payload
            .type_name()
            .to_string(),
        rr.response_message_type_details()
            .payload
            .type_name()
            .to_string(),
    ))
}

/// The answering side of a request-response service.
///
/// [`Server::poll`] never blocks: call it from the component's loop (its tick or any wake-up);
/// a client waits as long as its own timeout for the next poll.
pub struct Server<Req: BusMessage, Resp: BusMessage> {
    port: IoxServer<Ipc, Req, (), Resp, ()>,
    service: Service<Req, Resp>,
    name: &'static str,
    answered: u64,
    send_failures: u64,
}

impl<Req: BusMessage, Resp: BusMessage> std::fmt::Debug for Server<Req, Resp> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server")
            .field("service", &self.name)
            .field("answered", &self.answered)
            .finish()
    }
}

impl<Req: BusMessage, Resp: BusMessage> Server<Req, Resp> {
    fn create(bus: &Bus, name: &'static str) -> Result<Self, BusError> {
        let service = open_service::<Req, Resp>(bus, name)?;
        let port = match service.server_builder().create() {
            Ok(p) => p,
            Err(ServerCreateError::ExceedsMaxSupportedServers) => {
                return Err(BusError::Iceoryx2 {
                    op: format!("serve {name}"),
                    detail: format!(
                        "the service already has its {MAX_SERVERS} server: is another pipebot \
                         daemon running on this bus?"
                    ),
                });
            }
            Err(e) => return Err(BusError::iox(format!("serve {name}"), e)),
        };
        Ok(Self {
            port,
            service,
            name,
            answered: 0,
            send_failures: 0,
        })
    }

    /// Answers every pending request with `handler`'s response, without blocking; returns how
    /// many were answered. Requests whose client gave up waiting are skipped by iceoryx2.
    ///
    /// The response's `header.seq` is set to this server's answer count and `header.stamp_ns`
    /// to now unless the handler set it.
    pub fn poll(&mut self, mut handler: impl FnMut(&Req) -> Resp) -> Result<usize, BusError> {
        let mut n = 0;
        loop {
            let request = match self.port.receive() {
                Ok(Some(r)) => r,
                Ok(None) => return Ok(n),
                Err(e) => return Err(BusError::iox(format!("receive on {}", self.name), e)),
            };
            let mut response = handler(request.payload());
            {
                let h = response.header_mut();
                h.seq = self.answered;
                if h.stamp_ns == 0 {
                    h.stamp_ns = monotonic_ns();
                }
            }
            match request.send_copy(response) {
                Ok(()) => {
                    self.answered += 1;
                    n += 1;
                }
                Err(e) => {
                    // The client went away meanwhile; the others still get their answers.
                    self.send_failures += 1;
                    tracing::debug!(service = self.name, error = ?e, "response not delivered");
                }
            }
        }
    }

    /// Takes the next pending request without answering it, for an answer that needs work the
    /// serving loop must not wait for (the navigator's route loading): answer it later with
    /// [`Server::answer`]. Never blocks.
    pub fn take(&mut self) -> Result<Option<Deferred<Req, Resp>>, BusError> {
        match self.port.receive() {
            Ok(r) => Ok(r.map(|active| Deferred { active })),
            Err(e) => Err(BusError::iox(format!("receive on {}", self.name), e)),
        }
    }

    /// Answers a request taken by [`Server::take`], with `header.seq` and `header.stamp_ns` as
    /// [`Server::poll`] sets them; false if its client has gone (counted in
    /// [`Server::send_failures`]).
    pub fn answer(&mut self, request: Deferred<Req, Resp>, mut response: Resp) -> bool {
        let h = response.header_mut();
        h.seq = self.answered;
        if h.stamp_ns == 0 {
            h.stamp_ns = monotonic_ns();
        }
        match request.active.send_copy(response) {
            Ok(()) => {
                self.answered += 1;
                true
            }
            Err(e) => {
                self.send_failures += 1;
                tracing::debug!(service = self.name, error = ?e, "response not delivered");
                false
            }
        }
    }

    /// Requests answered so far.
    pub fn answered(&self) -> u64 {
        self.answered
    }

    /// Responses that could not be delivered (the client left before the answer).
    pub fn send_failures(&self) -> u64 {
        self.send_failures
    }

    /// Clients currently connected to this service.
    pub fn client_count(&self) -> usize {
        self.service.dynamic_config().number_of_clients()
    }

    /// The service name.
    pub fn service(&self) -> &'static str {
        self.name
    }
}

/// A request taken by [`Server::take`] and not answered yet; dropped unanswered, its client
/// hears that the server went away without answering.
pub struct Deferred<Req: BusMessage, Resp: BusMessage> {
    active: iceoryx2::active_request::ActiveRequest<Ipc, Req, (), Resp, ()>,
}

impl<Req: BusMessage, Resp: BusMessage> Deferred<Req, Resp> {
    /// The request.
    pub fn request(&self) -> &Req {
        self.active.payload()
    }

    /// Whether its client still waits for the answer (false once it gave up or went away).
    pub fn client_waiting(&self) -> bool {
        self.active.is_connected()
    }
}

impl<Req: BusMessage, Resp: BusMessage> std::fmt::Debug for Deferred<Req, Resp> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Deferred")
            .field("client_waiting", &self.client_waiting())
            .finish()
    }
}

/// The asking side of a request-response service.
pub struct Client<Req: BusMessage, Resp: BusMessage> {
    port: IoxClient<Ipc, Req, (), Resp, ()>,
    service: Service<Req, Resp>,
    name: &'static str,
    seq: u64,
}

impl<Req: BusMessage, Resp: BusMessage> std::fmt::Debug for Client<Req, Resp> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("service", &self.name)
            .field("seq", &self.seq)
            .finish()
    }
}

impl<Req: BusMessage, Resp: BusMessage> Client<Req, Resp> {
    fn create(bus: &Bus, name: &'static str) -> Result<Self, BusError> {
        let service = open_service::<Req, Resp>(bus, name)?;
        let port = match service.client_builder().create() {
            Ok(p) => p,
            Err(ClientCreateError::ExceedsMaxSupportedClients) => {
                return Err(BusError::Iceoryx2 {
                    op: format!("connect to {name}"),
                    detail: format!(
                        "the service already has its {} clients; detach a tool and retry",
                        service.static_config().max_clients()
                    ),
                });
            }
            Err(e) => return Err(BusError::iox(format!("connect to {name}"), e)),
        };
        Ok(Self {
            port,
            service,
            name,
            seq: 0,
        })
    }

    /// Sends `request` and waits up to `timeout` for its answer.
    ///
    /// The request's `header.seq` is set to this client's call count and `header.stamp_ns` to
    /// now unless the caller set it. While no server is connected the request is sent again
    /// every few ms (a server starting within the timeout still gets it); once a server has
    /// taken it, it is never sent twice. With no answer in time the error names the service
    /// and says whether any server took the request.
    pub fn call(&mut self, mut request: Req, timeout: Duration) -> Result<Resp, BusError> {
        let deadline = Instant::now() + timeout;
        {
            let h = request.header_mut();
            h.seq = self.seq;
            if h.stamp_ns == 0 {
                h.stamp_ns = monotonic_ns();
            }
        }
        self.seq += 1;
        loop {
            let pending = self
                .port
                .send_copy(request)
                .map_err(|e| BusError::iox(format!("send a request to {}", self.name), e))?;
            if pending.number_of_server_connections() > 0 {
                return self.wait_for(&pending, deadline, timeout);
            }
            drop(pending);
            if Instant::now() >= deadline {
                return Err(BusError::Iceoryx2 {
                    op: format!("call {}", self.name),
                    detail: format!(
                        "{} (no answer within {:.1} s)",
                        no_server_hint(self.name),
                        timeout.as_secs_f64()
                    ),
                });
            }
            std::thread::sleep(CALL_POLL);
        }
    }

    fn wait_for(
        &self,
        pending: &iceoryx2::pending_response::PendingResponse<Ipc, Req, (), Resp, ()>,
        deadline: Instant,
        timeout: Duration,
    ) -> Result<Resp, BusError> {
        let receive = || {
            pending
                .receive()
                .map(|r| r.map(|r| *r.payload()))
                .map_err(|e| BusError::iox(format!("receive from {}", self.name), e))
        };
        loop {
            if let Some(resp) = receive()? {
                return Ok(resp);
            }
            if !pending.is_connected() {
                // The server sends before it lets the request go: look once more.
                if let Some(resp) = receive()? {
                    return Ok(resp);
                }
                return Err(BusError::Iceoryx2 {
                    op: format!("call {}", self.name),
                    detail: "the server took the request and went away without answering (did \
                             the daemon stop or restart?)"
                        .to_owned(),
                });
            }
            if Instant::now() >= deadline {
                return Err(BusError::Iceoryx2 {
                    op: format!("call {}", self.name),
                    detail: format!(
                        "the server took the request but did not answer within {:.1} s (is the \
                         daemon overloaded or stuck?)",
                        timeout.as_secs_f64()
                    ),
                });
            }
            std::thread::sleep(CALL_POLL);
        }
    }

    /// Servers currently connected to this service (0: nobody would answer now).
    pub fn server_count(&self) -> usize {
        self.service.dynamic_config().number_of_servers()
    }

    /// The service name.
    pub fn service(&self) -> &'static str {
        self.name
    }
}

impl Bus {
    /// The server of the request-response service `name` (e.g. [`MISSION_SERVICE`]); a
    /// service admits one server.
    pub fn server<Req: BusMessage, Resp: BusMessage>(
        &self,
        name: &'static str,
    ) -> Result<Server<Req, Resp>, BusError> {
        Server::create(self, name)
    }

    /// A client of the request-response service `name`; the service need not have a server
    /// yet ([`Client::call`] waits for one up to its timeout).
    pub fn client<Req: BusMessage, Resp: BusMessage>(
        &self,
        name: &'static str,
    ) -> Result<Client<Req, Resp>, BusError> {
        Client::create(self, name)
    }
}
