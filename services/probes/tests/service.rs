//! The probe service against a real iceoryx2 bus: the service on a thread of its own, clients
//! calling `pipebot/probe/control`, and this test standing in for the real-time node — it
//! takes the forwarded commands from `pipebot/probe/cmd` and publishes the node's
//! `ProbeReply`s on `pipebot/probe/reply` itself (the end-to-end test with the real node comes
//! once both sides have landed). A reply from another process, which is not the daemon, is
//! shown to be ignored.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusError, BusOptions, PROBE_SERVICE};
use pipebot_config::{ProbeCalibrations, ProbesConfig};
use pipebot_msgs::{
    CalPoint, FixedStr, MissionState, MissionStatus, PROBE_ALL, ProbeAction, ProbeReply,
    ProbeRequest, Quantity, source, topics,
};
use pipebot_probes::{ProbeService, ProbeStats};

/// Longer than anything here takes on a loaded machine: only a hang gets there.
const HANG: Duration = Duration::from_secs(60);

/// An isolated bus: its own root directory and shared-memory prefix.
struct TestBus {
    dir: tempfile::TempDir,
    prefix: String,
}

impl TestBus {
    fn new() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let dir = tempfile::Builder::new()
            .prefix("pipebot-probes-test-")
            .tempdir()
            .unwrap();
        let prefix = format!(
            "pbpr{}_{}_",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        Self { dir, prefix }
    }

    fn options(&self, node: &str) -> BusOptions {
        options(&self.dir.path().join("bus"), &self.prefix, node)
    }

    fn record(&self) -> PathBuf {
        self.dir.path().join("probes.toml")
    }
}

fn options(root: &Path, prefix: &str, node: &str) -> BusOptions {
    BusOptions {
        root: Some(root.to_path_buf()),
        prefix: Some(prefix.to_owned()),
        node_name: node.to_owned(),
        cleanup_dead_nodes: false,
    }
}

/// The probe service polling every ms on its own thread until stopped.
struct ServiceThread {
    stop: Arc<AtomicBool>,
    refused_replies: Arc<AtomicU64>,
    thread: Option<JoinHandle<ProbeStats>>,
}

impl ServiceThread {
    fn start(bus: &TestBus, node_timeout: Duration) -> Self {
        let opts = bus.options("probe-service");
        let config = ProbesConfig {
            enabled: true,
            calibration_file: bus.record(),
            ..Default::default()
        };
        let stop = Arc::new(AtomicBool::new(false));
        let refused_replies = Arc::new(AtomicU64::new(0));
        let (flag, refused) = (stop.clone(), refused_replies.clone());
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = std::thread::spawn(move || {
            let bus = Bus::open(&opts).unwrap();
            let mut svc = ProbeService::new(&bus, &config, node_timeout).unwrap();
            ready_tx.send(()).unwrap();
            while !flag.load(Ordering::Relaxed) {
                svc.poll(pipebot_bus::monotonic_ns()).unwrap();
                refused.store(svc.refused_replies(), Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(1));
            }
            svc.stats()
        });
        ready_rx.recv().unwrap();
        Self {
            stop,
            refused_replies,
            thread: Some(thread),
        }
    }

    fn stop(mut self) -> ProbeStats {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for ServiceThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The node's side, in this test's thread: the commands it receives, the replies it sends.
struct NodeStandIn {
    _bus: Bus,
    cmd: pipebot_bus::Subscriber<ProbeRequest>,
    reply: pipebot_bus::Publisher<ProbeReply>,
}

impl NodeStandIn {
    fn attach(bus: &TestBus) -> Self {
        let b = Bus::open(&bus.options("node-stand-in")).unwrap();
        Self {
            cmd: b.subscriber(&topics::PROBE_CMD).unwrap(),
            reply: b
                .publisher(&topics::PROBE_REPLY, source::id(source::LINK, 0))
                .unwrap(),
            _bus: b,
        }
    }

    /// The next forwarded command (fails the test after [`HANG`]).
    fn next_command(&mut self) -> ProbeRequest {
        let end = Instant::now() + HANG;
        loop {
            if let Some(c) = self.cmd.receive_copy().unwrap() {
                return c;
            }
            assert!(Instant::now() < end, "no command reached the node");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn answer(&mut self, cmd: &ProbeRequest, accepted: bool, points: u8, message: &str) {
        let mut r = ProbeReply {
            request_id: cmd.request_id,
            accepted: u8::from(accepted),
            calibration_points: points,
            quantity: cmd.quantity,
            message: FixedStr::new(message),
            ..Default::default()
        };
        r.header.stamp_ns = pipebot_bus::monotonic_ns();
        self.reply.publish(r).unwrap();
    }
}

/// A client's call on its own thread (it waits while this thread plays the node).
fn call(bus: &TestBus, request: ProbeRequest) -> JoinHandle<Result<ProbeReply, BusError>> {
    static N: AtomicU32 = AtomicU32::new(0);
    let opts = bus.options(&format!("client-{}", N.fetch_add(1, Ordering::Relaxed)));
    std::thread::spawn(move || {
        let bus = Bus::open(&opts)?;
        let mut client = bus.client::<ProbeRequest, ProbeReply>(PROBE_SERVICE)?;
        client.call(request, HANG)
    })
}

fn calibrate(q: Quantity, point: CalPoint, value: f64, id: u64) -> ProbeRequest {
    ProbeRequest {
        request_id: id,
        value,
        action: ProbeAction::Calibrate.into(),
        quantity: q.into(),
        point: point.into(),
        ..Default::default()
    }
}

fn list(id: u64) -> ProbeRequest {
    ProbeRequest {
        request_id: id,
        action: ProbeAction::List.into(),
        quantity: PROBE_ALL,
        ..Default::default()
    }
}

#[test]
fn a_calibration_is_forwarded_answered_by_the_node_and_recorded() {
    let bus = TestBus::new();
    let svc = ServiceThread::start(&bus, HANG);
    let mut node = NodeStandIn::attach(&bus);

    let pending = call(&bus, calibrate(Quantity::Ph, CalPoint::Mid, 7.0, 41));
    let cmd = node.next_command();
    assert_ne!(cmd.request_id, 41, "forwarded under the service's own id");
    assert_eq!(cmd.action.get(), Some(ProbeAction::Calibrate));
    assert_eq!(cmd.quantity.get(), Some(Quantity::Ph));
    assert_eq!(cmd.point.get(), Some(CalPoint::Mid));
    assert_eq!(cmd.value, 7.0);
    assert_eq!(cmd.header.source, source::id(source::PROBES, 0));

    // While the node works on it, another request is answered busy at once.
    let busy = call(&bus, list(42)).join().unwrap().unwrap();
    assert_eq!(busy.accepted, 0);
    assert_eq!(busy.request_id, 42);
    assert!(
        busy.message.as_str().starts_with("busy: "),
        "{}",
        busy.message.as_str()
    );

    node.answer(&cmd, true, 1, "");
    let reply = pending.join().unwrap().unwrap();
    assert_eq!(reply.accepted, 1, "{}", reply.message.as_str());
    assert_eq!(reply.request_id, 41);
    assert_eq!(reply.calibration_points, 1);
    assert!(
        reply
            .message
            .as_str()
            .starts_with("calibrated ph mid 7: the circuit reports 1"),
        "{}",
        reply.message.as_str()
    );
    let record = ProbeCalibrations::load(&bus.record()).unwrap();
    assert_eq!(record.circuits["ph"].points, 1);
    assert_eq!(record.circuits["ph"].standards[0].value, 7.0);

    // The list the node gives comes back with the date merged in.
    let pending = call(&bus, list(43));
    let cmd = node.next_command();
    assert_eq!(cmd.quantity, PROBE_ALL);
    node.answer(&cmd, true, 255, "ph: 1 point\nec: 0 points");
    let reply = pending.join().unwrap().unwrap();
    let lines: Vec<&str> = reply.message.as_str().lines().collect();
    assert!(
        lines[0].starts_with("ph: 1 point, calibrated "),
        "{lines:?}"
    );
    assert!(lines[0].ends_with(" UTC, today"), "{lines:?}");
    assert_eq!(lines[1], "ec: 0 points, no calibration on record");

    let stats = svc.stop();
    assert_eq!(stats.forwarded, 2);
    assert_eq!(stats.busy, 1);
    assert_eq!(stats.unmatched_replies, 0);
}

#[test]
fn a_point_the_circuit_does_not_have_and_a_mission_under_way_are_refused_without_the_node() {
    let bus = TestBus::new();
    let svc = ServiceThread::start(&bus, HANG);
    let mut node = NodeStandIn::attach(&bus);
    let reply = call(&bus, calibrate(Quantity::Ph, CalPoint::Dry, 0.0, 1))
        .join()
        .unwrap()
        .unwrap();
    assert_eq!(reply.accepted, 0);
    assert_eq!(
        reply.message.as_str(),
        "refused: ph has no calibration point dry; its points: mid, low, high"
    );

    // The navigator (this process: the daemon's) reports a mission travelling.
    let b = Bus::open(&bus.options("navigator")).unwrap();
    let mut status = b
        .publisher(&topics::MISSION_STATUS, source::id(source::NAVIGATOR, 0))
        .unwrap();
    let mut s = MissionStatus {
        state: MissionState::Travelling.into(),
        ..Default::default()
    };
    s.header.stamp_ns = pipebot_bus::monotonic_ns();
    status.publish(s).unwrap();
    let reply = call(
        &bus,
        calibrate(Quantity::Conductivity, CalPoint::Dry, 0.0, 2),
    )
    .join()
    .unwrap()
    .unwrap();
    assert_eq!(reply.accepted, 0);
    assert!(
        reply
            .message
            .as_str()
            .starts_with("refused: a mission is under way (Travelling)"),
        "{}",
        reply.message.as_str()
    );
    // Reads go on during a mission.
    let pending = call(&bus, list(3));
    let cmd = node.next_command();
    node.answer(&cmd, true, 255, "ec: 2 points");
    assert_eq!(pending.join().unwrap().unwrap().accepted, 1);

    // Mission over: calibrations go through again.
    s.state = MissionState::Completed.into();
    status.publish(s).unwrap();
    let pending = call(
        &bus,
        calibrate(Quantity::Conductivity, CalPoint::Dry, 0.0, 4),
    );
    let cmd = node.next_command();
    assert_eq!(cmd.point.get(), Some(CalPoint::Dry));
    node.answer(&cmd, true, 0, "");
    assert_eq!(pending.join().unwrap().unwrap().accepted, 1);

    let stats = svc.stop();
    assert_eq!(stats.refused, 2);
    assert_eq!(stats.forwarded, 2);
}

#[test]
fn no_answer_from_the_node_is_answered_with_the_timeout_message() {
    let bus = TestBus::new();
    let svc = ServiceThread::start(&bus, Duration::from_millis(200));
    let reply = call(&bus, list(5)).join().unwrap().unwrap();
    assert_eq!(reply.accepted, 0);
    assert_eq!(reply.request_id, 5);
    assert_eq!(
        reply.message.as_str(),
        "no answer from the node within 0.2 s: is the mcu component running with probes \
         enabled, and the MCU link up?"
    );
    // Free again after the timeout.
    let reply = call(&bus, list(6)).join().unwrap().unwrap();
    assert!(
        reply.message.as_str().starts_with("no answer"),
        "{}",
        reply.message.as_str()
    );
    assert_eq!(svc.stop().timeouts, 2);
}

/// Child role of [`a_reply_from_a_process_that_is_not_the_daemon_is_ignored`]: publishes a
/// forged acceptance of request `PROBE_TEST_ID` on `pipebot/probe/reply`, says READY, and
/// stays until its stdin closes (its publisher stays listed meanwhile).
fn forger() {
    let root = PathBuf::from(std::env::var("PROBE_TEST_ROOT").unwrap());
    let prefix = std::env::var("PROBE_TEST_PREFIX").unwrap();
    let id: u64 = std::env::var("PROBE_TEST_ID").unwrap().parse().unwrap();
    let bus = Bus::open(&options(&root, &prefix, "forger")).unwrap();
    let mut p = bus
        .publisher(&topics::PROBE_REPLY, source::id(source::LINK, 0))
        .unwrap();
    let mut r = ProbeReply {
        request_id: id,
        accepted: 1,
        calibration_points: 3,
        message: FixedStr::new("FORGED"),
        ..Default::default()
    };
    r.header.stamp_ns = pipebot_bus::monotonic_ns();
    p.publish(r).unwrap();
    println!("READY");
    let mut line = String::new();
    let _ = std::io::stdin().read_line(&mut line);
}

#[test]
fn a_reply_from_a_process_that_is_not_the_daemon_is_ignored() {
    if std::env::var("PROBE_TEST_ROLE").as_deref() == Ok("forger") {
        forger();
        return;
    }
    let bus = TestBus::new();
    let svc = ServiceThread::start(&bus, HANG);
    let mut node = NodeStandIn::attach(&bus);
    let pending = call(&bus, calibrate(Quantity::Ph, CalPoint::Mid, 7.0, 8));
    let cmd = node.next_command();

    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "a_reply_from_a_process_that_is_not_the_daemon_is_ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("PROBE_TEST_ROLE", "forger")
        .env("PROBE_TEST_ROOT", bus.dir.path().join("bus"))
        .env("PROBE_TEST_PREFIX", &bus.prefix)
        .env("PROBE_TEST_ID", cmd.request_id.to_string())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    while !line.trim_end().ends_with("READY") {
        line.clear();
        assert!(
            out.read_line(&mut line).unwrap() > 0,
            "the forger ended early"
        );
    }
    std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));

    // The service has seen the forged reply and dropped it: its request still waits.
    let end = Instant::now() + HANG;
    while svc.refused_replies.load(Ordering::Relaxed) == 0 && !pending.is_finished() {
        assert!(
            Instant::now() < end,
            "the forged reply never reached the service"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(!pending.is_finished(), "answered by a forged reply");
    assert!(!bus.record().exists());

    // The daemon's own reply (this process) is the answer.
    node.answer(&cmd, true, 1, "from the daemon");
    let reply = pending.join().unwrap().unwrap();
    assert_eq!(reply.accepted, 1);
    assert!(
        reply.message.as_str().ends_with("(node: from the daemon)"),
        "{}",
        reply.message.as_str()
    );
    assert_eq!(reply.calibration_points, 1);
    assert_eq!(
        ProbeCalibrations::load(&bus.record()).unwrap().circuits["ph"].points,
        1
    );

    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
    let stats = svc.stop();
    assert_eq!(
        stats.unmatched_replies, 0,
        "the forged reply never got as far as matching"
    );
}
