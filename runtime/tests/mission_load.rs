//! `mission start` never holds up navigation: a running daemon (`pipebot
//! run --sim` on an isolated bus) is sent, mid-mission, a route map of 10⁶ segments (45 MB), a
//! FIFO with no writer, /dev/zero, 1 MiB of too many segments and two valid maps. Each is
//! refused with its reason, the mission goes on, and navigation never stalls on the loading:
//! judged from the `pipebot/pose` samples' own stamps (consecutive samples of the localizer's
//! publisher), not from the wall clock.
//!
//! What a stall looks like: a loader on the navigation thread blocks for ever on the FIFO,
//! for seconds on the 45 MB map (17 s for `plan` before the limits), and for hundreds of
//! milliseconds parsing the longest map in a debug build. The bound is therefore a stall, 25
//! periods (0.5 s at 50 Hz), not scheduling jitter: a CI machine shared with other work
//! delayed one step by 80 ms (4 periods) with the loader on its own thread, so a bound of two
//! periods judged the machine, not the daemon.
//!
//! Two of the maps cost the loader real work while the mission runs: a valid map of
//! `MAX_SEGMENTS` (parsed and checked, then refused: a mission is under way) and 1 MiB of
//! 23 000 segments (parsed, then refused for its segments). Where SCHED_FIFO is permitted the
//! daemon runs with `[realtime]` enabled, as the robot's unit runs it: then the judgement
//! holds with both cores busy with other work, and it is the route loading alone that is
//! judged (the loader runs with normal scheduling, the navigation thread real-time).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_bus::MISSION_SERVICE;
use pipebot_config::Config;
use pipebot_msgs::{
    FixedStr, MissionAction, MissionReply, MissionRequest, MissionState, source, topics,
};
use pipebot_route::{MAX_ROUTE_BYTES, MAX_SEGMENTS};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, strip_ansi};

const BIN: &str = env!("CARGO_BIN_EXE_pipebot");

/// Consecutive poses further apart than this many localizer periods are a stall (see above).
const STALL_PERIODS: u64 = 25;

/// Pose samples of the localizer's publisher: (seq, stamp ns), in arrival order.
struct PoseLog {
    samples: Arc<Mutex<Vec<(u64, u64)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl PoseLog {
    fn start(bus: &TestBus) -> Self {
        let opts = bus.options("pose-log");
        let samples = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (log, flag) = (samples.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let bus = pipebot_bus::Bus::open(&opts).unwrap();
            let mut sub = bus.subscriber(&topics::POSE).unwrap();
            let localizer = source::id(source::LOCALIZER, 0);
            while !flag.load(Ordering::Relaxed) {
                while let Some(p) = sub.receive_copy().unwrap() {
                    if p.header.source == localizer {
                        log.lock().unwrap().push((p.header.seq, p.header.stamp_ns));
                    }
                }
                // The topic queues 16 samples (320 ms at 50 Hz): polling this often keeps up.
                std::thread::sleep(Duration::from_millis(5));
            }
        });
        Self {
            samples,
            stop,
            thread: Some(thread),
        }
    }

    fn len(&self) -> usize {
        self.samples.lock().unwrap().len()
    }

    fn stop(mut self) -> Vec<(u64, u64)> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
        std::mem::take(&mut *self.samples.lock().unwrap())
    }
}

/// A mission request as `pipebot mission` sends it, without its local route check (a tool
/// that skipped it, or a file swapped after it).
fn request(action: MissionAction, route: &Path) -> MissionRequest {
    let mut r = MissionRequest {
        action: action.into(),
        ..Default::default()
    };
    r.header.source = source::id(source::TOOL, 0);
    r.route_path = FixedStr::new(route.to_str().unwrap());
    r
}

/// `[realtime]` as the robot's unit runs the daemon, if this process may use SCHED_FIFO.
fn realtime_config(dir: &Path) -> Option<PathBuf> {
    let permitted = Command::new("chrt")
        .args(["-f", "1", "true"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !permitted {
        eprintln!("SCHED_FIFO not permitted: the daemon runs with normal scheduling");
        return None;
    }
    let cpu = std::thread::available_parallelism().map_or(1, usize::from) - 1;
    let path = dir.join("realtime.toml");
    std::fs::write(
        &path,
        format!(
            "[realtime]\nenabled = true\ndriver_priority = 30\ncontroller_priority = 20\n\
             other_priority = 10\ndriver_cpus = [{cpu}]\nlock_memory = true\n\
             prefault_stack_kib = 128\n"
        ),
    )
    .unwrap();
    Some(path)
}

/// A valid route map of `n` straights of 0.5 m, as text (about 45 bytes a segment).
fn straights(n: usize) -> String {
    let mut text = String::with_capacity(n * 46 + 64);
    text.push_str("name = \"a million\"\ndiameter_in = 14\n");
    for _ in 0..n {
        text.push_str("[[segment]]\nkind = \"straight\"\nlength_m = 0.5\n");
    }
    text
}

fn wait_for_log(d: &mut Daemon, needle: &str, limit: Duration) {
    let until = Instant::now() + limit;
    loop {
        let err = strip_ansi(&d.stderr());
        if err.contains(needle) {
            return;
        }
        if let Some(s) = d.exited() {
            panic!("daemon exited ({s}) before {needle:?}:\n{err}");
        }
        assert!(Instant::now() < until, "no {needle:?}:\n{err}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn huge_routes_and_fifos_sent_mid_mission_are_refused_and_navigation_keeps_its_rate() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let period_ns = (1e9 / Config::default().localizer.rate_hz) as u64;

    // The files: 10⁶ segments (the 43 MB map, here 45 MB), a FIFO nobody writes to.
    let huge = dir.path().join("huge.toml");
    std::fs::write(&huge, straights(1_000_000)).unwrap();
    assert!(std::fs::metadata(&huge).unwrap().len() > 40_000_000);
    let fifo = dir.path().join("fifo.toml");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    // Work for the loader: the most segments accepted (valid), and 1 MiB of too many.
    let longest = dir.path().join("longest.toml");
    std::fs::write(&longest, straights(MAX_SEGMENTS)).unwrap();
    let too_many = dir.path().join("too-many.toml");
    let text = straights(23_000);
    assert!(text.len() as u64 <= MAX_ROUTE_BYTES, "{}", text.len());
    std::fs::write(&too_many, &text).unwrap();
    let valid: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/routes/default.toml")
        .canonicalize()
        .unwrap();

    let poses = PoseLog::start(&bus);
    let mut cmd = Command::new(BIN);
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .envs(bus.pipebot_env());
    if let Some(config) = realtime_config(dir.path()) {
        cmd.arg("--config").arg(config);
    }
    cmd.args(["run", "--sim"]);
    let mut d = Daemon::spawn("pipebot", cmd, dir.path());
    wait_for_log(&mut d, "all components up", Duration::from_secs(60));

    let tool = bus.open("mission-load-test");
    let mut client = tool
        .client::<MissionRequest, MissionReply>(MISSION_SERVICE)
        .unwrap();
    let call = |client: &mut pipebot_bus::Client<MissionRequest, MissionReply>,
                r: MissionRequest| {
        client
            .call(r, Duration::from_secs(30))
            .unwrap_or_else(|e| panic!("no answer: {e}"))
    };
    // Mid-mission: travelling, with poses flowing.
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let st = call(&mut client, request(MissionAction::Status, Path::new("")));
        if st.status.state.get() == Some(MissionState::Travelling) && poses.len() > 25 {
            break;
        }
        assert!(Instant::now() < until, "the mission never travelled");
        std::thread::sleep(Duration::from_millis(100));
    }
    let (_, first_stamp) = *poses.samples.lock().unwrap().last().unwrap();

    // The local check of `pipebot mission start` refuses the big map before sending anything
    // (exit 2), naming the file and the limit.
    let out = Command::new(BIN)
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .args(["mission", "start"])
        .arg(&huge)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("{}: route map too large:", huge.display()))
            && err.contains("at most 1048576 bytes (1 MiB) are accepted"),
        "{err}"
    );

    // The daemon's own check, for a client that did not check: each refused with its reason.
    // The reply names the problem without the path (its message holds 104 bytes); the CLI
    // puts the path back in.
    let cases: [(&Path, &str); 6] = [
        (&huge, "route map: route map too large: "),
        (
            &fifo,
            "route map: cannot read route map: it is a FIFO, not a regular file",
        ),
        (
            Path::new("/dev/zero"),
            "route map: cannot read route map: it is a character device, not a regular file",
        ),
        (&too_many, "route map:"),
        // The state by then may be Travelling, Dwelling or Steering.
        (&longest, "a mission is already "),
        (&valid, "a mission is already "),
    ];
    let mut mission_id = None;
    for (path, reason) in &cases {
        let reply = call(&mut client, request(MissionAction::Start, path));
        let message = reply.message.as_str();
        assert_eq!(reply.accepted, 0, "{}: accepted: {message}", path.display());
        assert!(
            message.starts_with(reason)
                && (!reason.starts_with("a mission") || message.ends_with(": abort it first"))
                && (path != &too_many.as_path()
                    || message.ends_with(
                        ": segment[2000]: too many segments: the route has 23000, at most 2000 \
                         are accepted"
                    )),
            "{}: {message:?}, expected {reason:?}",
            path.display()
        );
        // The mission is the same one, still under way.
        let id = reply.status.mission_id;
        assert_eq!(*mission_id.get_or_insert(id), id);
        assert!(
            matches!(
                reply.status.state.get(),
                Some(MissionState::Travelling | MissionState::Dwelling | MissionState::Steering)
            ),
            "{:?}",
            reply.status.state
        );
    }
    // The daemon's memory: the 45 MB map, parsed, took the old daemon to 1.98 GB; the most the
    // loader may now hold is 1 MiB of text and its parse.
    let hwm_kb: u64 = std::fs::read_to_string(format!("/proc/{}/status", d.pid()))
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    eprintln!(
        "daemon peak resident memory after the starts: {:.1} MB",
        hwm_kb as f64 / 1024.0
    );
    assert!(hwm_kb < 300 * 1024, "daemon peak RSS {hwm_kb} kB");

    // And through the CLI, which passes its own check and is refused by the daemon: exit 1.
    let out = Command::new(BIN)
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .args(["mission", "start"])
        .arg(&valid)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with("pipebot: mission start refused: a mission is already ")
            && err.trim_end().ends_with(": abort it first"),
        "{err}"
    );
    drop(client);
    drop(tool);

    // The mission goes on: 8 s more of travel (a whole mission to B is sim_mission's job; the
    // suite runs each test binary in turn, and 60 s more here is 60 s more of CI), then the
    // daemon is stopped.
    let observer = bus.open("mission-observer");
    let mut status = observer
        .subscriber(&pipebot_msgs::topics::MISSION_STATUS)
        .unwrap();
    let until = Instant::now() + Duration::from_secs(8);
    let mut last = None;
    while Instant::now() < until {
        assert!(d.exited().is_none(), "the daemon stopped:\n{}", d.stderr());
        while let Some(m) = status.receive_copy().unwrap() {
            last = Some(m);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    d.stop(Duration::from_secs(10));
    let stderr = strip_ansi(&d.stderr());
    use pipebot_msgs::MissionState as S;
    let state = last.and_then(|m| m.state.get());
    assert!(
        matches!(
            state,
            Some(S::Starting | S::Travelling | S::Dwelling | S::Steering | S::Completed)
        ),
        "the mission did not go on: {state:?}\n{stderr}"
    );
    assert_eq!(
        stderr.matches("mission start refused").count(),
        7,
        "{stderr}"
    );

    // No stall, from the mission's travel to the stop.
    let samples = poses.stop();
    let judged: Vec<(u64, u64)> = samples
        .iter()
        .copied()
        .skip_while(|&(_, stamp)| stamp < first_stamp)
        .collect();
    let mut pairs = 0usize;
    let mut gaps = 0usize;
    let mut worst = 0u64;
    for w in judged.windows(2) {
        let ((seq0, t0), (seq1, t1)) = (w[0], w[1]);
        if seq1 != seq0 + 1 {
            gaps += 1; // samples this test missed: no pair to judge
            continue;
        }
        pairs += 1;
        assert!(t1 >= t0, "pose stamps went back: {t0} then {t1}");
        worst = worst.max(t1 - t0);
    }
    eprintln!(
        "{pairs} consecutive pose pairs judged ({gaps} gaps in this test's reception), \
         worst {:.1} ms apart (period {:.1} ms)",
        worst as f64 / 1e6,
        period_ns as f64 / 1e6
    );
    // Many seconds at 50 Hz: hundreds of steps, nearly all seen here.
    assert!(pairs > 300, "{pairs} pairs");
    assert!(gaps * 50 < pairs, "{gaps} gaps in {pairs} pairs");
    assert!(
        worst <= STALL_PERIODS * period_ns,
        "navigation stalled: consecutive poses {:.1} ms apart, more than {STALL_PERIODS} \
         periods ({:.1} ms)",
        worst as f64 / 1e6,
        (STALL_PERIODS * period_ns) as f64 / 1e6
    );
}

/// `pipebot plan`, `check-config` and `mission start` apply the same limits through
/// `RouteMap::load`: one line naming the file and the limit, exit 2, nothing sent.
#[test]
fn the_cli_refuses_routes_over_the_limits_with_exit_2() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(BIN)
            .env("PIPEBOT_CONFIG", "")
            .env_remove("RUST_LOG")
            .envs(bus.pipebot_env())
            .args(args)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let fifo = dir.path().join("fifo.toml");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let (code, err) = run(&["plan".as_ref(), fifo.as_os_str()]);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(
        err,
        format!(
            "pipebot: route map: {}: cannot read route map: it is a FIFO, not a regular file\n",
            fifo.display()
        )
    );

    let huge = dir.path().join("huge.toml");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(2 << 20)
        .unwrap();
    let config = dir.path().join("pipebot.toml");
    std::fs::write(&config, "[route]\nmap = \"huge.toml\"\n").unwrap();
    let (code, err) = run(&["check-config".as_ref(), config.as_os_str()]);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(
        err,
        format!(
            "pipebot: route map: {}: route map too large: 2097152 bytes (2 MiB); at most \
             1048576 bytes (1 MiB) are accepted\n",
            huge.display()
        )
    );

    // With no daemon, start's 60 s wait for the verdict does not apply: the call gives up
    // after the 2 s of the other commands (bounded loosely here: the machine may be busy).
    let valid = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/routes/default.toml");
    let t0 = Instant::now();
    let (code, err) = run(&["mission".as_ref(), "start".as_ref(), valid.as_os_str()]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("no mission service on the bus: is the daemon running with the navigator?")
            && err.contains("no answer within 2.0 s"),
        "{err}"
    );
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());

    let many = dir.path().join("many.toml");
    std::fs::write(&many, straights(MAX_SEGMENTS + 1)).unwrap();
    let (code, err) = run(&["mission".as_ref(), "start".as_ref(), many.as_os_str()]);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with(&format!("pipebot: route map: {}:", many.display()))
            && err.contains(
                "segment[2000]: too many segments: the route has 2001, at most 2000 are accepted"
            ),
        "{err}"
    );
}
