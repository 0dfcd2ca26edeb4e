//! The navigator service's mission start through its route loader, on a real bus (iceoryx2
//! in a temporary root): `poll` never waits for the loader, other requests are answered
//! meanwhile, the start's reply comes with the verdict, a second start is refused while one
//! loads, and a start whose client gave up is not started.

use std::path::PathBuf;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel;
use pipebot_bus::{Bus, BusOptions, MISSION_SERVICE};
use pipebot_config::Config;
use pipebot_msgs::{FixedStr, MissionAction, MissionReply, MissionRequest, source};
use pipebot_navigator::NavigatorService;
use pipebot_route::RouteMap;

struct TestBus {
    dir: tempfile::TempDir,
    prefix: String,
}

impl TestBus {
    fn new(tag: &str) -> Self {
        Self {
            dir: tempfile::tempdir().unwrap(),
            prefix: format!("pbnavsvc{}{tag}_", std::process::id()),
        }
    }

    fn open(&self, node: &str) -> Bus {
        Bus::open(&BusOptions {
            root: Some(self.dir.path().join("bus")),
            prefix: Some(self.prefix.clone()),
            ..BusOptions::new(node)
        })
        .unwrap()
    }
}

fn default_route() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/routes/default.toml"
    ))
}

fn request(action: MissionAction, route: &str) -> MissionRequest {
    let mut r = MissionRequest {
        action: action.into(),
        ..Default::default()
    };
    r.header.source = source::id(source::TOOL, 0);
    r.route_path = FixedStr::new(route);
    r
}

/// One call from a tool on its own thread (ports are bound to their thread).
fn call_in_thread(
    bus: &TestBus,
    name: &str,
    req: MissionRequest,
    timeout: Duration,
) -> JoinHandle<Result<MissionReply, String>> {
    let opts = BusOptions {
        root: Some(bus.dir.path().join("bus")),
        prefix: Some(bus.prefix.clone()),
        ..BusOptions::new(name)
    };
    std::thread::spawn(move || {
        let bus = Bus::open(&opts).unwrap();
        let mut client = bus
            .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
            .unwrap();
        client.call(req, timeout).map_err(|e| e.to_string())
    })
}

/// A service whose per-route preparation waits for the test's go (a route that takes long to
/// set up), reporting when it begins.
fn gated_service(
    bus: &Bus,
) -> (
    NavigatorService<usize>,
    mpsc::Receiver<()>,
    channel::Sender<()>,
) {
    let (began_tx, began_rx) = mpsc::channel();
    let (go_tx, go_rx) = channel::unbounded::<()>();
    let prepare = move |r: &RouteMap| {
        let _ = began_tx.send(());
        let _ = go_rx.recv();
        r.segments().len()
    };
    let svc =
        NavigatorService::with_preparation(bus, &Config::default(), Box::new(prepare)).unwrap();
    (svc, began_rx, go_tx)
}

/// Polls `svc` until `done` holds, checking that no poll blocks (each returns well within a
/// second, however long the loader takes); what the polls returned.
fn poll_until(
    svc: &mut NavigatorService<usize>,
    mut done: impl FnMut(&NavigatorService<usize>) -> bool,
) -> Vec<usize> {
    let until = Instant::now() + Duration::from_secs(30);
    let mut got = Vec::new();
    while !done(svc) {
        let t0 = Instant::now();
        if let Some(p) = svc.poll(pipebot_bus::monotonic_ns()) {
            got.push(p);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(1),
            "poll blocked for {:?}",
            t0.elapsed()
        );
        assert!(Instant::now() < until, "condition not reached");
        std::thread::sleep(Duration::from_millis(2));
    }
    got
}

#[test]
fn a_start_is_answered_with_its_verdict_while_the_service_answers_the_rest() {
    let bus = TestBus::new("a");
    let node = bus.open("navigation");
    let (mut svc, began, go) = gated_service(&node);
    let route = default_route();
    let first = call_in_thread(
        &bus,
        "tool-1",
        request(MissionAction::Start, route.to_str().unwrap()),
        Duration::from_secs(30),
    );
    // The route is checked, then its preparation begins and waits.
    poll_until(&mut svc, |_| began.try_recv().is_ok());
    assert!(svc.loading());

    // Meanwhile: a status request is answered at once, a second start refused.
    let status = call_in_thread(
        &bus,
        "tool-2",
        request(MissionAction::Status, ""),
        Duration::from_secs(30),
    );
    poll_until(&mut svc, |_| status.is_finished());
    let reply = status.join().unwrap().unwrap();
    assert_eq!(reply.accepted, 1);
    assert_eq!(reply.status.mission_id, 0);
    let second = call_in_thread(
        &bus,
        "tool-3",
        request(MissionAction::Start, route.to_str().unwrap()),
        Duration::from_secs(30),
    );
    poll_until(&mut svc, |_| second.is_finished());
    let reply = second.join().unwrap().unwrap();
    assert_eq!(reply.accepted, 0);
    // The reply holds 104 bytes: the path (last) is cut where the checkout's path is long.
    let message = reply.message.as_str();
    let (advice, loading) = message
        .split_once("; loading ")
        .unwrap_or_else(|| panic!("no path in {message:?}"));
    assert!(
        advice.starts_with("a route map is being loaded already (for ")
            && advice.ends_with(" s): wait for that start's answer"),
        "{message}"
    );
    assert!(
        !loading.is_empty() && route.to_str().unwrap().starts_with(loading),
        "{message}"
    );
    assert!(!first.is_finished(), "the first start was answered early");

    // The preparation ends: the first start is accepted, and poll hands over what was built.
    go.send(()).unwrap();
    let built = poll_until(&mut svc, |_| first.is_finished());
    assert_eq!(built, vec![11]);
    let reply = first.join().unwrap().unwrap();
    assert_eq!(reply.accepted, 1, "{}", reply.message.as_str());
    assert_eq!(reply.message.as_str(), "started \"sim default\"");
    assert_eq!(reply.status.mission_id, 1);
    assert_eq!(svc.navigator().route().unwrap().name(), "sim default");

    // A start while the mission is under way: refused as before, after the file's check.
    let third = call_in_thread(
        &bus,
        "tool-4",
        request(MissionAction::Start, route.to_str().unwrap()),
        Duration::from_secs(30),
    );
    poll_until(&mut svc, |_| third.is_finished());
    let reply = third.join().unwrap().unwrap();
    assert_eq!(reply.accepted, 0);
    assert_eq!(
        reply.message.as_str(),
        "a mission is already Starting: abort it first"
    );
    let counts = svc.start_counts();
    assert_eq!(
        (counts.started, counts.refused, counts.abandoned),
        (1, 2, 0)
    );
}

#[test]
fn a_fifo_start_is_refused_and_the_next_start_goes_through() {
    let bus = TestBus::new("b");
    let node = bus.open("navigation");
    let mut svc =
        NavigatorService::with_preparation(&node, &Config::default(), Box::new(|_| 0usize))
            .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("route.toml");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let refused = call_in_thread(
        &bus,
        "tool-1",
        request(MissionAction::Start, fifo.to_str().unwrap()),
        Duration::from_secs(30),
    );
    poll_until(&mut svc, |_| refused.is_finished());
    let reply = refused.join().unwrap().unwrap();
    assert_eq!(reply.accepted, 0);
    assert_eq!(
        reply.message.as_str(),
        "route map: cannot read route map: it is a FIFO, not a regular file"
    );
    let ok = call_in_thread(
        &bus,
        "tool-2",
        request(MissionAction::Start, default_route().to_str().unwrap()),
        Duration::from_secs(30),
    );
    let built = poll_until(&mut svc, |_| ok.is_finished());
    assert_eq!(built.len(), 1);
    assert_eq!(ok.join().unwrap().unwrap().accepted, 1);
}

#[test]
fn a_start_whose_client_gave_up_is_not_started() {
    let bus = TestBus::new("c");
    let node = bus.open("navigation");
    let (mut svc, began, go) = gated_service(&node);
    let route = default_route();
    let impatient = call_in_thread(
        &bus,
        "tool-1",
        request(MissionAction::Start, route.to_str().unwrap()),
        Duration::from_millis(300),
    );
    poll_until(&mut svc, |_| began.try_recv().is_ok());
    poll_until(&mut svc, |_| impatient.is_finished());
    let err = impatient.join().unwrap().unwrap_err();
    assert!(err.contains("did not answer within 0.3 s"), "{err}");
    // The service notices the client left, then the preparation ends: nothing is started.
    poll_until(&mut svc, |s| s.start_counts().abandoned == 1);
    go.send(()).unwrap();
    let built = poll_until(&mut svc, |s| !s.loader_busy());
    assert!(built.is_empty(), "{built:?}");
    assert_eq!(svc.navigator().status().mission_id, 0);
    assert!(svc.navigator().route().is_none());

    // The loader is free again: the next start goes through.
    let next = call_in_thread(
        &bus,
        "tool-2",
        request(MissionAction::Start, route.to_str().unwrap()),
        Duration::from_secs(30),
    );
    poll_until(&mut svc, |_| began.try_recv().is_ok());
    go.send(()).unwrap();
    let built = poll_until(&mut svc, |_| next.is_finished());
    assert_eq!(built, vec![11]);
    assert_eq!(next.join().unwrap().unwrap().accepted, 1);
}

#[test]
fn the_autostart_is_prepared_off_the_thread_too() {
    let bus = TestBus::new("d");
    let node = bus.open("navigation");
    let (mut svc, began, go) = gated_service(&node);
    let route = RouteMap::load(default_route()).unwrap();
    svc.autostart(route.clone(), pipebot_bus::monotonic_ns())
        .unwrap();
    // Not started until prepared; the polls go on meanwhile.
    poll_until(&mut svc, |_| began.try_recv().is_ok());
    assert_eq!(svc.navigator().status().mission_id, 0);
    assert!(
        svc.autostart(route.clone(), 0).is_err(),
        "a second autostart"
    );
    go.send(()).unwrap();
    let built = poll_until(&mut svc, |s| s.navigator().status().mission_id == 1);
    assert_eq!(built, vec![11]);
    assert_eq!(
        svc.autostart(route, 0).unwrap_err().to_string(),
        "a mission is already Starting: abort it first"
    );
}

#[test]
fn malformed_requests_are_refused_naming_the_field_and_counted() {
    let bus = TestBus::new("e");
    let node = bus.open("navigation");
    let mut svc =
        NavigatorService::with_preparation(&node, &Config::default(), Box::new(|_| 0usize))
            .unwrap();
    let route = default_route();
    let mut unknown = request(MissionAction::Status, "");
    unknown.action = pipebot_msgs::MissionActionCode(9);
    let relative = request(MissionAction::Start, "deploy/routes/default.toml");
    // A speed no robot reaches used to start the mission at that speed.
    let mut fast = request(MissionAction::Start, route.to_str().unwrap());
    fast.speed_m_s = 1e308;
    let mut nan = request(MissionAction::Start, route.to_str().unwrap());
    nan.speed_m_s = f64::NAN;
    // A NUL inside the path used to cut it silently (here to the shipped route).
    let mut raw = [0u8; 240];
    let cut = format!("{}\0.bak", route.display());
    raw[..cut.len()].copy_from_slice(cut.as_bytes());
    let mut nul = request(MissionAction::Start, "");
    nul.route_path = FixedStr::from_bytes(raw);
    let cases = [
        (
            unknown,
            "action: unknown code 9, expected 0 status, 1 start, 2 pause, 3 resume or 4 abort"
                .to_owned(),
        ),
        (
            relative,
            "route_path: \"deploy/routes/default.toml\" is not absolute, expected a path from /"
                .to_owned(),
        ),
        (
            fast,
            "speed_m_s: 1e308 m/s out of range, expected 0 (the configured speed) or 0 < \
             speed_m_s <= 3"
                .to_owned(),
        ),
        (
            nan,
            "speed_m_s: NaN m/s out of range, expected 0 (the configured speed) or 0 < \
             speed_m_s <= 3"
                .to_owned(),
        ),
        (
            nul,
            format!(
                "route_path: NUL at offset {} inside the path (text follows it)",
                route.display().to_string().len()
            ),
        ),
    ];
    for (i, (req, expected)) in cases.iter().enumerate() {
        let call = call_in_thread(&bus, &format!("tool-{i}"), *req, Duration::from_secs(30));
        poll_until(&mut svc, |_| call.is_finished());
        let reply = call.join().unwrap().unwrap();
        assert_eq!(reply.accepted, 0, "{expected}");
        assert_eq!(reply.message.as_str(), expected);
    }
    assert_eq!(svc.navigator().status().mission_id, 0, "a mission started");
    assert!(!svc.loading() && !svc.loader_busy());
    let counts = svc.request_counts();
    assert_eq!((counts.received, counts.invalid), (5, 5), "{counts:?}");
    assert_eq!(counts.receive_errors, 0);
    // The service still starts a well-formed request.
    let ok = call_in_thread(
        &bus,
        "tool-ok",
        request(MissionAction::Start, route.to_str().unwrap()),
        Duration::from_secs(30),
    );
    poll_until(&mut svc, |_| ok.is_finished());
    assert_eq!(ok.join().unwrap().unwrap().accepted, 1);
    assert_eq!(svc.request_counts().received, 6);
}
