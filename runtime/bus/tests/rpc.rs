//! Request-response on the bus: a server in one thread, clients in another, each on a bus of
//! its own (unique root and prefix), as two processes would be.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusError, BusOptions, MISSION_SERVICE, PROBE_SERVICE};
use pipebot_msgs::{
    FixedStr, ImuSample, MissionAction, MissionReply, MissionRequest, MissionState,
    MissionStateCode, ProbeReply, ProbeRequest,
};

/// An isolated bus: its own root directory and shared-memory prefix.
struct TestBus {
    dir: tempfile::TempDir,
    prefix: String,
}

impl TestBus {
    fn new() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let dir = tempfile::Builder::new()
            .prefix("pipebot-rpc-test-")
            .tempdir()
            .unwrap();
        let prefix = format!(
            "pbrpc{}_{}_",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        Self { dir, prefix }
    }

    fn options(&self, node: &str) -> BusOptions {
        BusOptions {
            root: Some(self.dir.path().join("bus")),
            prefix: Some(self.prefix.clone()),
            node_name: node.to_owned(),
            cleanup_dead_nodes: true,
        }
    }

    fn open(&self, node: &str) -> Bus {
        Bus::open(&self.options(node)).unwrap()
    }
}

/// The answer of the test server: the request's speed doubled in `arc_length_m`, its action
/// in `mission_id`, its seq in `config_index`; Start refused with a message.
fn answer(req: &MissionRequest) -> MissionReply {
    let mut r = MissionReply::default();
    r.status.arc_length_m = req.speed_m_s * 2.0;
    r.status.mission_id = u32::from(req.action.0);
    r.status.config_index = req.header.seq as u32;
    r.status.state = MissionStateCode::from(MissionState::Travelling);
    if req.action.get() == Some(MissionAction::Start) {
        r.accepted = 0;
        r.message = FixedStr::new(&format!("refused {}", req.route_path));
    } else {
        r.accepted = 1;
    }
    r
}

/// A mission server on its own thread (ports are bound to their thread), polling every ms
/// until dropped.
struct ServerThread {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<u64>>,
}

impl ServerThread {
    fn start(bus: &TestBus) -> Self {
        Self::start_with(bus, Duration::ZERO, Duration::from_millis(1))
    }

    /// Starts the thread now, the server after `delay`, polling every `period`; returns
    /// without waiting for the server when `delay` is non-zero.
    fn start_with(bus: &TestBus, delay: Duration, period: Duration) -> Self {
        let opts = bus.options("test-server");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = std::thread::spawn(move || {
            std::thread::sleep(delay);
            let bus = Bus::open(&opts).unwrap();
            let mut server = bus
                .server::<MissionRequest, MissionReply>(MISSION_SERVICE)
                .unwrap();
            assert_eq!(server.service(), MISSION_SERVICE);
            let _ = ready_tx.send(());
            while !flag.load(Ordering::Relaxed) {
                server.poll(answer).unwrap();
                std::thread::sleep(period);
            }
            server.answered()
        });
        if delay.is_zero() {
            ready_rx.recv().unwrap();
        }
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops the server; returns how many requests it answered.
    fn stop(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for ServerThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn request(action: MissionAction, speed: f64) -> MissionRequest {
    MissionRequest {
        speed_m_s: speed,
        action: action.into(),
        route_path: FixedStr::new("/routes/lab.toml"),
        ..Default::default()
    }
}

#[test]
fn request_and_response_round_trip_between_threads() {
    let bus = TestBus::new();
    let server = ServerThread::start(&bus);
    let node = bus.open("test-client");
    let mut client = node
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap();
    assert_eq!(client.server_count(), 1);
    assert_eq!(client.service(), MISSION_SERVICE);

    let reply = client
        .call(request(MissionAction::Pause, 0.25), Duration::from_secs(5))
        .unwrap();
    assert_eq!(reply.accepted, 1);
    assert_eq!(reply.status.arc_length_m, 0.5);
    assert_eq!(reply.status.mission_id, MissionAction::Pause as u32);
    assert_eq!(reply.status.state.get(), Some(MissionState::Travelling));
    // The server stamps its answers and numbers them.
    assert_eq!(reply.header.seq, 0);
    assert!(reply.header.stamp_ns > 0);

    let refused = client
        .call(request(MissionAction::Start, 0.1), Duration::from_secs(5))
        .unwrap();
    assert_eq!(refused.accepted, 0);
    assert_eq!(refused.message.as_str(), "refused /routes/lab.toml");
    assert_eq!(server.stop(), 2);
}

#[test]
fn several_requests_in_a_row_each_get_their_own_answer() {
    let bus = TestBus::new();
    let server = ServerThread::start(&bus);
    let node = bus.open("test-client");
    let mut client = node
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap();
    for i in 0..50u32 {
        let action = MissionAction::ALL[i as usize % MissionAction::ALL.len()];
        let reply = client
            .call(request(action, f64::from(i)), Duration::from_secs(5))
            .unwrap();
        assert_eq!(reply.status.arc_length_m, f64::from(2 * i), "call {i}");
        assert_eq!(reply.status.mission_id, action as u32, "call {i}");
        // The client numbers its requests.
        assert_eq!(reply.status.config_index, i, "call {i}");
        assert_eq!(reply.header.seq, u64::from(i));
    }
    // A second client on another node shares the server.
    let other = bus.open("test-client-2");
    let mut second = other
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap();
    let reply = second
        .call(request(MissionAction::Status, 3.0), Duration::from_secs(5))
        .unwrap();
    assert_eq!(reply.status.arc_length_m, 6.0);
    assert_eq!(server.stop(), 51);
}

#[test]
fn a_call_made_before_the_server_starts_is_answered_once_it_does() {
    let bus = TestBus::new();
    let node = bus.open("test-client");
    let mut client = node
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap();
    assert_eq!(client.server_count(), 0);
    let server =
        ServerThread::start_with(&bus, Duration::from_millis(300), Duration::from_millis(1));
    let reply = client
        .call(request(MissionAction::Resume, 1.5), Duration::from_secs(10))
        .unwrap();
    assert_eq!(reply.status.arc_length_m, 3.0);
    // Sent again while nobody listened, answered exactly once.
    assert_eq!(server.stop(), 1);
}

#[test]
fn a_server_polling_slowly_is_waited_for() {
    let bus = TestBus::new();
    // A navigator polling at its 10 Hz tick.
    let server = ServerThread::start_with(&bus, Duration::ZERO, Duration::from_millis(100));
    let node = bus.open("test-client");
    let mut client = node
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap();
    for i in 0..3 {
        let reply = client
            .call(request(MissionAction::Pause, 1.0), Duration::from_secs(5))
            .unwrap();
        assert_eq!(reply.status.config_index, i);
    }
    assert_eq!(server.stop(), 3);
}

#[test]
fn no_server_times_out_naming_the_service() {
    let bus = TestBus::new();
    let node = bus.open("test-client");
    let mut client = node
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap();
    let start = Instant::now();
    let err = client
        .call(
            request(MissionAction::Status, 0.0),
            Duration::from_millis(300),
        )
        .unwrap_err();
    let waited = start.elapsed();
    assert!(
        waited >= Duration::from_millis(300) && waited < Duration::from_secs(3),
        "{waited:?}"
    );
    let text = err.to_string();
    assert!(text.contains(MISSION_SERVICE), "{text}");
    assert!(
        text.contains("no mission service on the bus: is the daemon running with the navigator?"),
        "{text}"
    );
}

#[test]
fn no_probe_service_names_the_probes_setting() {
    let bus = TestBus::new();
    let node = bus.open("test-client");
    let mut client = node
        .client::<ProbeRequest, ProbeReply>(PROBE_SERVICE)
        .unwrap();
    let err = client
        .call(ProbeRequest::default(), Duration::from_millis(100))
        .unwrap_err();
    let text = err.to_string();
    assert!(text.contains(PROBE_SERVICE), "{text}");
    assert!(
        text.contains("no probe service on the bus: is the daemon running with probes enabled?"),
        "{text}"
    );
}

#[test]
fn a_second_server_is_refused() {
    let bus = TestBus::new();
    let _server = ServerThread::start(&bus);
    let node = bus.open("test-second-server");
    let err = node
        .server::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap_err();
    let text = err.to_string();
    assert!(text.contains(MISSION_SERVICE), "{text}");
    assert!(text.contains("another pipebot daemon"), "{text}");
}

#[test]
fn other_layouts_are_refused_naming_both_versions() {
    let bus = TestBus::new();
    let node = bus.open("test-layouts");
    // A service of this name made by a build whose requests are another type.
    let _foreign = node
        .server::<ImuSample, MissionReply>(MISSION_SERVICE)
        .unwrap();
    let err = node
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap_err();
    match &err {
        BusError::LayoutMismatch {
            topic,
            ours,
            theirs,
        } => {
            assert_eq!(topic, MISSION_SERVICE);
            assert_eq!(*ours, "pipebot.MissionRequest.v1");
            assert!(theirs.contains("pipebot.ImuSample.v1"), "{theirs}");
        }
        e => panic!("expected a layout mismatch, got {e}"),
    }

    // Same request type, other response type: the response is named.
    static NAME: &str = "pipebot/test/layouts";
    let _foreign = node.server::<MissionRequest, ImuSample>(NAME).unwrap();
    let err = node
        .client::<MissionRequest, MissionReply>(NAME)
        .unwrap_err();
    let text = err.to_string();
    assert!(text.contains(NAME), "{text}");
    assert!(text.contains("pipebot.ImuSample.v1"), "{text}");
    assert!(text.contains("pipebot.MissionReply.v1"), "{text}");
}
