//! The `pipebot` executable from the outside: diagnostic tools attached from another
//! process, bad input, and a daemon killed with SIGKILL restarting cleanly.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_msgs::{ImuSample, source, topics};
use pipebot_system_tests::TestBus;

/// Sample-time spacing of the test publisher: 200 Hz.
const PERIOD_NS: u64 = 5_000_000;

fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    // No installed config and no stray overrides: the test bus only.
    cmd.env_remove("PIPEBOT_CONFIG")
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env());
    cmd
}

/// Publishes IMU samples on `bus` from a thread (ports are bound to their thread) until
/// dropped: sample `i` has stamp `i·5 ms` and accel x = `i`. Wall-clock pacing is faster
/// than the stamps, on purpose: rates must come from the stamps.
struct ImuPublisher {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ImuPublisher {
    fn start(bus: &TestBus) -> Self {
        let opts = bus.options("test-imu");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let bus = pipebot_bus::Bus::open(&opts).unwrap();
            let mut p = bus
                .publisher(&topics::IMU, source::id(source::BMI160, 0))
                .unwrap();
            ready_tx.send(()).unwrap();
            let mut i = 0u64;
            while !flag.load(Ordering::Relaxed) {
                let mut s = ImuSample::default();
                s.header.stamp_ns = 1_000_000_000 + i * PERIOD_NS;
                s.accel_m_s2 = [i as f32, 0.5, 9.81];
                s.sensor_time = i as u32;
                p.publish(s).unwrap();
                i += 1;
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        ready_rx.recv().unwrap();
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for ImuPublisher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{:?} failed: {}\n{}",
        cmd,
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn echo_in_another_process_receives_the_published_samples() {
    let bus = TestBus::new();
    let _p = ImuPublisher::start(&bus);
    let out = run_ok(pipebot(&bus).args(["echo", "pipebot/imu", "--json", "-n", "20"]));
    let samples: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(samples.len(), 20);
    let mut last_seq = None;
    for s in &samples {
        let seq = s["header"]["seq"].as_u64().unwrap();
        // Fields decode to what was published.
        assert_eq!(
            s["header"]["stamp_ns"].as_u64().unwrap(),
            1_000_000_000 + seq * PERIOD_NS
        );
        assert_eq!(s["accel_m_s2"][0].as_f64().unwrap(), seq as f64);
        assert_eq!(
            s["header"]["source"].as_u64().unwrap(),
            source::id(source::BMI160, 0) as u64
        );
        if let Some(l) = last_seq {
            assert!(seq > l, "samples out of order");
        }
        last_seq = Some(seq);
    }
    // The text format is the debug form.
    let text = run_ok(pipebot(&bus).args(["echo", "pipebot/imu", "-n", "1"]));
    assert!(text.starts_with("ImuSample { header: Header {"), "{text}");
}

#[test]
fn hz_reports_the_rate_of_the_sample_stamps() {
    let bus = TestBus::new();
    let _p = ImuPublisher::start(&bus);
    let out =
        run_ok(pipebot(&bus).args(["hz", "pipebot/imu", "--duration", "1.5", "--window", "50"]));
    let last = out.lines().last().unwrap();
    let rate: f64 = last
        .split("rate ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|r| r.parse().ok())
        .unwrap_or_else(|| panic!("no rate in {last:?}"));
    // Stamps are exactly 5 ms apart whatever the wall clock did.
    assert!((rate - 200.0).abs() < 0.01, "{last}");
    assert!(last.contains("jitter(std) 0.000 ms"), "{last}");
}

#[test]
fn list_shows_publishers_and_subscribers() {
    let bus = TestBus::new();
    let _p = ImuPublisher::start(&bus);
    let listener = bus.open("test-listener");
    let _s = listener.subscriber(&topics::IMU).unwrap();
    let out = run_ok(pipebot(&bus).arg("list"));
    let line = out
        .lines()
        .find(|l| l.starts_with("pipebot/imu "))
        .unwrap_or_else(|| panic!("{out}"));
    let cols: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(cols, ["pipebot/imu", "pipebot.ImuSample.v1", "1", "1"]);
    let safety = out
        .lines()
        .find(|l| l.starts_with("pipebot/safety "))
        .unwrap();
    assert!(
        safety.contains(" - "),
        "absent topic shown as present: {safety}"
    );
}

#[test]
fn unknown_topic_is_a_usage_error() {
    let bus = TestBus::new();
    let out = pipebot(&bus)
        .args(["echo", "pipebot/nope"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown topic \"pipebot/nope\"; pipebot topics: pipebot/imu"),
        "{err}"
    );
}

fn check_config(bus: &TestBus, text: &str, name: &str) -> (Output, String) {
    let path = bus.root().join(name);
    std::fs::File::create(&path)
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    let out = pipebot(bus)
        .args(["check-config", path.to_str().unwrap()])
        .output()
        .unwrap();
    (out, path.display().to_string())
}

/// One line on stderr, exit code 2, nothing on stdout, no panic.
fn assert_usage_error(out: &Output, expected: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(out.stdout.is_empty());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(expected), "expected {expected:?} in {err:?}");
}

#[test]
fn check_config_accepts_the_documented_default() {
    let bus = TestBus::new();
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/pipebot.toml");
    let out = run_ok(pipebot(&bus).args(["check-config", file]));
    assert!(out.contains("# route map "), "{out}");
    assert!(
        out.contains("[link]\nport = \"/dev/pipebot-mcu\"\nbaud = 1000000"),
        "{out}"
    );
}

#[test]
fn check_config_refuses_bad_input_with_exit_code_2_and_one_located_message() {
    let bus = TestBus::new();
    let (out, f) = check_config(
        &bus,
        "[link]\nport = \"/dev/x\"\nbaud_rate = 9600\n",
        "a.toml",
    );
    assert_usage_error(
        &out,
        &format!("{f}:3:1: link.baud_rate: unknown key; expected one of: baud,"),
    );
    let (out, f) = check_config(&bus, "[imu]\nodr_hz = \"fast\"\n", "b.toml");
    assert_usage_error(&out, &format!("{f}:2:1: imu.odr_hz: wrong type"));
    let (out, f) = check_config(&bus, "[sonar]\nperiod_ms = 10\n", "c.toml");
    assert_usage_error(
        &out,
        &format!("{f}:2:1: sonar.period_ms: 10 ms: the HC-SR04 needs at least 60 ms"),
    );
    let (out, f) = check_config(&bus, "[bus\nroot = 1\n", "d.toml");
    assert_usage_error(&out, &format!("{f}:1:"));

    let missing = bus.root().join("missing.toml");
    let out = pipebot(&bus)
        .args(["check-config", missing.to_str().unwrap()])
        .output()
        .unwrap();
    assert_usage_error(
        &out,
        &format!("{}: config file not found", missing.display()),
    );

    // A malformed route map named by the config.
    let route = bus.root().join("route.toml");
    std::fs::write(
        &route,
        "name = \"x\"\ndiameter_m = 0.3556\n[[segment]]\nkind = \"straight\"\nlength_m = -2.0\n",
    )
    .unwrap();
    let (out, _) = check_config(
        &bus,
        &format!("[route]\nmap = \"{}\"\n", route.display()),
        "e.toml",
    );
    assert_usage_error(
        &out,
        &format!("route map: {}:5:12: segment[0].length_m:", route.display()),
    );

    // The same rules apply to `run`.
    let out = pipebot(&bus)
        .args([
            "run",
            "--config",
            bus.root().join("a.toml").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_usage_error(&out, "link.baud_rate: unknown key");
    let out = pipebot(&bus)
        .args(["run", "--only", "nosuch"])
        .output()
        .unwrap();
    assert_usage_error(
        &out,
        "--only: unknown component \"nosuch\"; known components: health",
    );
    // An environment override with a typo.
    let out = pipebot(&bus)
        .args(["check-config"])
        .env("PIPEBOT__LINK__BAUDRATE", "9600")
        .output()
        .unwrap();
    assert_usage_error(
        &out,
        "environment variable PIPEBOT__LINK__BAUDRATE: link.baudrate: unknown key",
    );
}

/// A daemon that a failing test must not leave running.
struct KillOnDrop(std::process::Child);

impl std::ops::Deref for KillOnDrop {
    type Target = std::process::Child;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for KillOnDrop {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits (generously: shared machines are slow) for the next heartbeat of the daemon.
fn next_heartbeat(
    sub: &mut pipebot_bus::Subscriber<pipebot_msgs::Heartbeat>,
) -> pipebot_msgs::Heartbeat {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(h) = sub.receive_copy().unwrap() {
            return h;
        }
        assert!(Instant::now() < deadline, "no heartbeat from the daemon");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn daemon_killed_with_sigkill_restarts_cleanly_and_stops_on_sigterm() {
    let bus = TestBus::new();
    // The observer must not clean up itself: the daemon has to.
    let mut opts = bus.options("test-observer");
    opts.cleanup_dead_nodes = false;
    let observer = pipebot_bus::Bus::open(&opts).unwrap();
    let mut beats = observer.subscriber(&topics::HEARTBEAT).unwrap();

    let mut first = KillOnDrop(
        pipebot(&bus)
            .arg("run")
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // Fully up: a heartbeat from every component (each has its own bus node).
    let mut seen = std::collections::BTreeSet::new();
    while seen.len() < daemon_components() {
        let h = next_heartbeat(&mut beats);
        assert_eq!(h.pid, first.id());
        seen.insert(h.component.as_str().to_owned());
    }
    first.kill().unwrap(); // SIGKILL: no cleanup at all
    first.wait().unwrap();
    let dead_before = pipebot_bus::dead_nodes(observer.iceoryx2_config());
    assert!(dead_before >= 1, "SIGKILL left no dead node?");
    while beats.receive().unwrap().is_some() {}

    let mut second = KillOnDrop(
        pipebot(&bus)
            .arg("run")
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Fully up again: a heartbeat from every component of the new daemon (the publisher count
    // below is taken then; after only the first heartbeat the others may not have opened
    // theirs yet, which once read 2 of 4 in CI).
    let mut seen = std::collections::BTreeSet::new();
    while seen.len() < daemon_components() {
        let h = next_heartbeat(&mut beats);
        if h.pid == second.id() {
            assert_eq!(h.restarts, 0);
            seen.insert(h.component.as_str().to_owned());
        }
    }
    assert_eq!(
        pipebot_bus::dead_nodes(observer.iceoryx2_config()),
        0,
        "the restarted daemon left the killed one's node files behind"
    );
    // The dead daemon's publisher was cleaned up: exactly one heartbeat publisher remains.
    let status = observer.topic_status().unwrap();
    let hb = status
        .iter()
        .find(|t| t.name == "pipebot/heartbeat")
        .unwrap();
    // One heartbeat publisher per component of the running daemon, none of the killed one.
    assert_eq!(
        hb.publishers,
        daemon_components(),
        "stale publisher of the killed daemon left behind"
    );

    // SIGTERM: a clean stop with exit code 0 and the supervisor's stop message.
    let pid = second.id() as i32;
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status()
            .unwrap()
            .success()
    );
    let status = second.wait().unwrap();
    assert!(status.success(), "{status}");
    let mut log = String::new();
    for line in BufReader::new(second.stderr.take().unwrap()).lines() {
        log.push_str(&line.unwrap());
        log.push('\n');
    }
    assert!(log.contains("termination requested"), "{log}");
    assert!(log.contains("pipebot stopped"), "{log}");
    assert!(!log.contains("did not stop in time"), "{log}");
}

fn plan_json(args: &[&str]) -> serde_json::Value {
    let bus = TestBus::new();
    let out = run_ok(pipebot(&bus).arg("plan").args(args).arg("--json"));
    serde_json::from_str(&out).unwrap()
}

#[test]
fn plan_reproduces_the_papers_worst_case_and_the_cost_of_the_electronics() {
    // 20-in pipe, robot 0.5 m/s against a 0.7 m/s flow, the paper's 12 V battery (~3 h at
    // that current), electronics left out as in the paper.
    let paper = ["--diameter", "0.508", "--speed", "0.5", "--flow=-0.7"];
    let bare = plan_json(&[&paper[..], &["--electronics-w", "0"]].concat());
    let current = bare["current_a"].as_f64().unwrap();
    let distance = bare["inspection_distance_m"].as_f64().unwrap();
    assert!((current - 1.41).abs() <= 0.15 * 1.41, "current {current} A");
    assert!(
        (distance - 5400.0).abs() <= 0.10 * 5400.0,
        "distance {distance} m"
    );
    for key in ["drag_n", "force_per_wheel_n", "power_w", "duration_s"] {
        assert!(bare[key].as_f64().unwrap() > 0.0, "{key}");
    }
    assert!((bare["drag_n"].as_f64().unwrap() - 25.9).abs() < 2.6);
    // The default electronics load (battery.electronics_w = 4 W) shortens the range by the
    // share of the battery current it takes.
    let loaded = plan_json(&paper);
    let with = loaded["inspection_distance_m"].as_f64().unwrap();
    let i_motors = bare["battery_current_a"].as_f64().unwrap();
    let i_total = loaded["battery_current_a"].as_f64().unwrap();
    let expected = distance * i_motors / i_total;
    assert!(with < distance);
    assert!(
        (with - expected).abs() <= 0.01 * expected,
        "{with} m vs {expected} m"
    );
}

#[test]
fn plan_of_a_route_map_prints_each_segment_and_refuses_bad_input() {
    let bus = TestBus::new();
    let route = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/routes/default.toml");
    let out = run_ok(pipebot(&bus).args(["plan", route, "--speed", "0.15"]));
    assert!(out.contains("feasible"), "{out}");
    let v = plan_json(&[route, "--speed", "0.15"]);
    let segments = v["segments"].as_array().unwrap();
    assert!(segments.len() >= 5, "{v}");
    let out = pipebot(&bus)
        .args(["plan", "--diameter", "2.0"])
        .output()
        .unwrap();
    assert_usage_error(&out, "--diameter 2 is out of range");
    let out = pipebot(&bus)
        .args(["plan", "/nonexistent/route.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_tool_run_by_another_user_is_told_how_to_attach() {
    use std::os::unix::fs::PermissionsExt;
    let is_root = std::fs::metadata("/proc/self")
        .map(|m| std::os::unix::fs::MetadataExt::uid(&m) == 0)
        .unwrap_or(false);
    if !is_root || Command::new("runuser").arg("--help").output().is_err() {
        println!("skipped: needs root and runuser to act as another user");
        return;
    }
    let bus = TestBus::new();
    let _p = ImuPublisher::start(&bus);
    // Let the other user reach the bus directory (the temp dir is 0700) and the binary.
    std::fs::set_permissions(bus.root(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let exe = bus.root().join("pipebot");
    std::fs::copy(env!("CARGO_BIN_EXE_pipebot"), &exe).unwrap();
    std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = Command::new("runuser")
        .args(["-u", "nobody", "--"])
        .arg(&exe)
        .arg("list")
        .env("PIPEBOT_CONFIG", "")
        .envs(bus.pipebot_env())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("belongs to user 0"), "{err}");
    assert!(err.contains("sudo -u pipebot pipebot"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
}

#[test]
fn tune_lqr_prints_the_design_as_json_and_refuses_bad_weights() {
    let bus = TestBus::new();
    let out = run_ok(pipebot(&bus).args([
        "tune",
        "lqr",
        "--q",
        "200,10,200,10",
        "--r",
        "1,1,1",
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for key in ["A", "B", "Q", "R", "K", "K_discrete", "dt"] {
        assert!(v.get(key).is_some(), "missing {key}: {out}");
    }
    let k = v["K"].as_array().unwrap();
    assert_eq!(k.len(), 3, "rows = wheels");
    assert_eq!(k[0].as_array().unwrap().len(), 4, "columns = φ, φ̇, ψ, ψ̇");
    // Wheels 2 and 3 act oppositely on φ (B's columns 2 and 3 have opposite signs in row 2),
    // unlike the paper's printed K.
    let k21 = k[1][0].as_f64().unwrap();
    let k31 = k[2][0].as_f64().unwrap();
    assert!(k21 != 0.0 && (k21 + k31).abs() < 1e-9, "{k21} {k31}");
    assert!((v["dt"].as_f64().unwrap() - 0.005).abs() < 1e-12);
    let out = pipebot(&bus)
        .args(["tune", "lqr", "--q", "1,2"])
        .output()
        .unwrap();
    assert_usage_error(&out, "--q: expected 4 comma-separated weights");
    let out = pipebot(&bus)
        .args(["tune", "lqr", "--r", "1,-1,1"])
        .output()
        .unwrap();
    assert_usage_error(&out, "must be positive");
}

/// Components (threads with a heartbeat) of a plain `pipebot run`: mcu and controller share
/// the driver thread.
fn daemon_components() -> usize {
    pipebot_daemon::components::select(None, pipebot_controller::StartPipe::of(None), None)
        .unwrap()
        .len()
}

/// Names of the threads of process `pid` that are blocked writing to a pipe.
fn threads_in_pipe_write(pid: u32) -> Vec<String> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten();
    tasks
        .flatten()
        .filter(|t| {
            std::fs::read_to_string(t.path().join("wchan")).is_ok_and(|w| w.contains("pipe_write"))
        })
        .map(|t| {
            std::fs::read_to_string(t.path().join("comm"))
                .map_or_else(|_| "?".to_owned(), |c| c.trim().to_owned())
        })
        .collect()
}

/// A log nobody reads (a full pipe on stderr: a stuck journald, a terminal on hold) blocks
/// only the log writer thread: the driver thread and the components log through its queue,
/// so the IMU keeps streaming. With the lines written by the threads that log them, the
/// first thread to log into the full pipe stops there.
#[test]
fn a_daemon_whose_log_nobody_reads_keeps_streaming() {
    let bus = TestBus::new();
    let observer = bus.open("test-observer");
    let mut imu = observer.subscriber(&topics::IMU).unwrap();
    // A pipe of one page, which the start-up's lines fill: nobody reads it.
    let (_unread, write_end) = std::io::pipe().unwrap();
    nix::fcntl::fcntl(&write_end, nix::fcntl::FcntlArg::F_SETPIPE_SZ(4096)).unwrap();
    let mut daemon = KillOnDrop(
        pipebot(&bus)
            .args(["run", "--sim"])
            .env("RUST_LOG", "debug")
            .stdout(Stdio::null())
            .stderr(write_end)
            .spawn()
            .unwrap(),
    );
    let pid = daemon.id();
    let patience = Instant::now() + Duration::from_secs(60);
    let blocked = loop {
        let blocked = threads_in_pipe_write(pid);
        if !blocked.is_empty() {
            break blocked;
        }
        assert!(daemon.try_wait().unwrap().is_none(), "the daemon exited");
        assert!(Instant::now() < patience, "the log pipe never filled");
        std::thread::sleep(Duration::from_millis(50));
    };
    // The pipe is full from here on; the samples stamped after it must keep coming.
    let full_at = pipebot_bus::monotonic_ns();
    let mut stamps = Vec::new();
    while stamps.len() < 400 {
        match imu.receive_copy().unwrap() {
            Some(s) if s.header.stamp_ns > full_at => stamps.push(s.header.stamp_ns),
            Some(_) => {}
            None => {
                assert!(
                    Instant::now() < patience,
                    "{} IMU samples after the log pipe filled (threads in pipe_write: {:?})",
                    stamps.len(),
                    threads_in_pipe_write(pid)
                );
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
    // 400 samples at 200 Hz: about 2 s of stamps, the driver thread never waiting on the log.
    let span_s = (stamps[399] - stamps[0]) as f64 * 1e-9;
    assert!((1.9..2.2).contains(&span_s), "{span_s} s for 400 samples");
    let blocked_now = threads_in_pipe_write(pid);
    assert_eq!(blocked, ["log"], "blocked on the full pipe when it filled");
    assert_eq!(blocked_now, ["log"], "blocked on the full pipe 2 s later");
}
