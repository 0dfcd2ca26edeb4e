//! `pipebot mission …` from the outside: the built binary against a fake mission server in
//! this test process (on an isolated bus), and against no server at all.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use pipebot_bus::MISSION_SERVICE;
use pipebot_msgs::{
    FixedStr, MissionAction, MissionReply, MissionRequest, MissionState, MissionStateCode,
    MissionStatus,
};
use pipebot_system_tests::TestBus;

/// What the fake navigator refuses a start with.
const START_REFUSAL: &str = "route needs a 20.5 in pipe at segment 2: the robot fits 9 to 20 in";

fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    // No installed config and no stray overrides: the test bus only.
    cmd.env_remove("PIPEBOT_CONFIG")
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env());
    cmd
}

/// The status the fake navigator reports: travelling towards CT₂ of 5.
fn status() -> MissionStatus {
    MissionStatus {
        arc_length_m: 12.345,
        route_length_m: 31.6,
        elapsed_s: 252.4,
        eta_s: 61.0,
        progress: 0.3906,
        mission_id: 3,
        config_index: 1,
        config_count: 5,
        stops_done: 1,
        state: MissionStateCode::from(MissionState::Travelling),
        detail: FixedStr::new("towards tee at 12.80 m"),
        ..Default::default()
    }
}

/// A fake navigator: answers Status, accepts Pause, refuses Start (and everything else) with
/// a message; keeps every request it got.
struct FakeNavigator {
    requests: Arc<Mutex<Vec<MissionRequest>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeNavigator {
    fn start(bus: &TestBus) -> Self {
        let opts = bus.options("fake-navigator");
        let requests = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (log, flag) = (requests.clone(), stop.clone());
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = std::thread::spawn(move || {
            let bus = pipebot_bus::Bus::open(&opts).unwrap();
            let mut server = bus
                .server::<MissionRequest, MissionReply>(MISSION_SERVICE)
                .unwrap();
            ready_tx.send(()).unwrap();
            while !flag.load(Ordering::Relaxed) {
                server
                    .poll(|req| {
                        log.lock().unwrap().push(*req);
                        let mut reply = MissionReply {
                            status: status(),
                            ..Default::default()
                        };
                        match req.action.get() {
                            Some(MissionAction::Status) => reply.accepted = 1,
                            Some(MissionAction::Pause) => {
                                reply.accepted = 1;
                                reply.status.state = MissionState::Paused.into();
                                reply.message = FixedStr::new("paused at 12.35 m");
                            }
                            Some(MissionAction::Start) => {
                                reply.message = FixedStr::new(START_REFUSAL);
                            }
                            _ => reply.message = FixedStr::new("not in this test"),
                        }
                        reply
                    })
                    .unwrap();
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        ready_rx.recv().unwrap();
        Self {
            requests,
            stop,
            thread: Some(thread),
        }
    }

    fn requests(&self) -> Vec<MissionRequest> {
        self.requests.lock().unwrap().clone()
    }
}

impl Drop for FakeNavigator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(cmd: &mut Command) -> (Option<i32>, String, String) {
    let Output {
        status,
        stdout,
        stderr,
    } = cmd.output().unwrap();
    (
        status.code(),
        String::from_utf8(stdout).unwrap(),
        String::from_utf8(stderr).unwrap(),
    )
}

fn lab_route() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/routes/lab-straight.toml")
}

#[test]
fn status_prints_the_mission_readably_and_as_json() {
    let bus = TestBus::new();
    let nav = FakeNavigator::start(&bus);

    let (code, out, err) = run(pipebot(&bus).args(["mission", "status"]));
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(
        out,
        "mission        3\n\
         state          Travelling\n\
         configuration  2/5\n\
         progress       39.1 %\n\
         arc length     12.35 m of 31.60 m\n\
         elapsed        4 min 12 s\n\
         ETA            1 min 01 s\n\
         stops done     1\n\
         detail         towards tee at 12.80 m\n"
    );

    let (code, out, err) = run(pipebot(&bus).args(["mission", "status", "--json"]));
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(out.lines().count(), 1, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["state"], "Travelling");
    assert_eq!(v["mission_id"], 3);
    assert_eq!(v["config_index"], 1);
    assert_eq!(v["config_count"], 5);
    assert_eq!(v["arc_length_m"], 12.345);
    assert_eq!(v["detail"], "towards tee at 12.80 m");

    let requests = nav.requests();
    assert_eq!(requests.len(), 2);
    assert!(
        requests
            .iter()
            .all(|r| r.action.get() == Some(MissionAction::Status))
    );
}

#[test]
fn pause_is_accepted() {
    let bus = TestBus::new();
    let nav = FakeNavigator::start(&bus);
    let (code, out, err) = run(pipebot(&bus).args(["mission", "pause"]));
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(
        out,
        "mission pause: accepted: paused at 12.35 m\n\
         mission 3: Paused, configuration 2/5, 39.1 % (12.35 m of 31.60 m), ETA 1 min 01 s\n"
    );
    let requests = nav.requests();
    assert_eq!(requests.len(), 1);
    assert_eq!(requests[0].action.get(), Some(MissionAction::Pause));
    assert!(requests[0].route_path.is_empty());
}

#[test]
fn a_refused_start_exits_1_with_the_daemons_message() {
    let bus = TestBus::new();
    let nav = FakeNavigator::start(&bus);
    // A relative path, from another directory: the daemon gets it absolute.
    let dir = lab_route().parent().unwrap().canonicalize().unwrap();
    let (code, out, err) = run(pipebot(&bus).current_dir(&dir).args([
        "mission",
        "start",
        "lab-straight.toml",
        "--speed",
        "0.3",
    ]));
    assert_eq!(code, Some(1), "{out}{err}");
    assert_eq!(
        err.trim_end(),
        format!("pipebot: mission start refused: {START_REFUSAL}")
    );
    assert!(out.is_empty(), "{out}");
    let requests = nav.requests();
    assert_eq!(requests.len(), 1);
    let r = &requests[0];
    assert_eq!(r.action.get(), Some(MissionAction::Start));
    assert_eq!(r.speed_m_s, 0.3);
    assert_eq!(
        Path::new(r.route_path.as_str()),
        dir.join("lab-straight.toml")
    );
}

#[test]
fn a_route_that_does_not_parse_is_refused_locally_and_nothing_is_sent() {
    let bus = TestBus::new();
    let nav = FakeNavigator::start(&bus);
    let dir = tempfile::tempdir().unwrap();
    let route = dir.path().join("bad.toml");
    std::fs::write(
        &route,
        "name = \"bad\"\n\
         diameter_in = 14\n\
         \n\
         [[segment]]\n\
         kind = \"straight\"\n\
         length_m = 2.0\n\
         \n\
         [[segment]]\n\
         kind = \"bend\"\n\
         angle_deg = 200\n\
         radius_d = 1.5\n\
         turn = \"left\"\n",
    )
    .unwrap();
    let (code, out, err) = run(pipebot(&bus).args(["mission", "start"]).arg(&route));
    assert_eq!(code, Some(2), "{out}{err}");
    assert!(out.is_empty(), "{out}");
    let expected = format!("pipebot: route map: {}:10:", route.display());
    assert!(err.starts_with(&expected), "{err}");
    assert!(err.contains("segment[1].angle_deg"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");

    // A missing file and a bad speed are usage errors too.
    let (code, _, err) = run(pipebot(&bus).args(["mission", "start", "/nonexistent/route.toml"]));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("/nonexistent/route.toml"), "{err}");
    let (code, _, err) = run(pipebot(&bus)
        .args(["mission", "start", "--speed=-1"])
        .arg(lab_route()));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--speed"), "{err}");

    // The fake navigator counts requests: none came.
    assert!(nav.requests().is_empty());
}

#[test]
fn no_daemon_exits_1_with_a_clear_message() {
    let bus = TestBus::new();
    let (code, out, err) = run(pipebot(&bus).args(["mission", "status", "--timeout", "0.3"]));
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(out.is_empty(), "{out}");
    assert!(err.contains(MISSION_SERVICE), "{err}");
    assert!(
        err.contains("no mission service on the bus: is the daemon running with the navigator?"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}
