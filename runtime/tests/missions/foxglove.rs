//! The live view (`pipebot run --sim --foxglove`) from the outside, through a plain
//! Foxglove-protocol client in Python (tests/foxglove_client.py: the `websockets` package
//! for the socket, `jsonschema` for the messages):
//!
//! * on the schema check's mission (`schema_mission`, the one recorded for the schema check:
//!   every topic carries messages, the probes on, one `pipebot probe read`), the client
//!   subscribes to every channel advertised, and every
//!   channel delivers, every message validates against the schema its channel advertised
//!   (the recordings' schema), its log time is its own `header.stamp_ns`, and no publisher's
//!   stamps go back on a channel; the server is read-only (no capability advertised);
//! * a client that subscribes and never reads, with the server's queue at 1 sample: the
//!   daemon counts what it drops (`queue_full`) and the mission reaches B (the client's own
//!   backlog in the server, dropping its oldest, is tested in services/foxglove/tests/serve.rs,
//!   where the volume sent to it is known);
//! * the port taken by another program: the component fails with the address named, is
//!   retried (beaten for as Failed) while the robot drives on, to B.
//!
//! Needs Python with `pip install websockets jsonschema` (`$PIPEBOT_PYTHON` names the
//! interpreter). Without them the tests that need it say SKIPPED, except when
//! `$PIPEBOT_PYTHON` is set (CI sets it and installs both): then they fail.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, ChildStdout, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use pipebot_msgs::{ComponentState, topics};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, strip_ansi};
use serde_json::Value;

use super::fault_tolerance::pipebot;
use super::schema_mission::schema_mission;

/// The interpreter with `websockets` and `jsonschema`, or `None` (SKIPPED said) when there is
/// none outside CI.
pub(crate) fn python() -> Option<String> {
    let ci = std::env::var("PIPEBOT_PYTHON")
        .ok()
        .filter(|p| !p.is_empty());
    let python = ci.clone().unwrap_or_else(|| "python3".into());
    let why = match Command::new(&python)
        .args(["-c", "import websockets, jsonschema"])
        .output()
    {
        Ok(o) if o.status.success() => return Some(python),
        Ok(o) => String::from_utf8_lossy(&o.stderr)
            .lines()
            .last()
            .unwrap_or("")
            .to_owned(),
        Err(e) => format!("cannot run: {e}"),
    };
    assert!(
        ci.is_none(),
        "$PIPEBOT_PYTHON={python}: {why}; `pip install websockets jsonschema`"
    );
    eprintln!("SKIPPED: {python}: {why}; `pip install websockets jsonschema`");
    None
}

/// The address of the daemon's line `foxglove: serving at ws://ADDR` (port 0 asked for).
pub(crate) fn serving_address(daemon: &mut Daemon) -> String {
    let t0 = Instant::now();
    loop {
        let stderr = strip_ansi(&daemon.stderr());
        if let Some(rest) = stderr.split("foxglove: serving at ws://").nth(1) {
            return rest
                .split_whitespace()
                .next()
                .unwrap_or_default()
                .to_owned();
        }
        if let Some(s) = daemon.unexpected_exit() {
            panic!("the daemon exited ({s}) before serving:\n{stderr}");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no `serving at` line within 120 s:\n{stderr}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Starts the client on `addr`; returns once it has subscribed to every channel.
pub(crate) fn client(python: &str, addr: &str, args: &[&str]) -> (Child, BufReader<ChildStdout>) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/foxglove_client.py");
    let mut child = Command::new(python)
        .arg(&script)
        .arg(format!("ws://{addr}"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    if !line.starts_with("subscribed ") {
        let _ = child.kill();
        let mut err = String::new();
        let _ = child.stderr.take().unwrap().read_to_string(&mut err);
        panic!("the client did not subscribe ({line:?}):\n{err}");
    }
    (child, out)
}

/// Waits for the mission's end at B (`run --sim` exits by itself); the limit only turns a
/// hang into a failure.
fn mission_end(daemon: &mut Daemon, logs: &Path) -> (ExitStatus, String, String) {
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = daemon.exited() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(400),
            "the mission did not end within 400 s:\n{}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let stdout = std::fs::read_to_string(logs.join("run-sim.stdout")).unwrap_or_default();
    (status, stdout, strip_ansi(&daemon.stderr()))
}

/// The value of `key=` on a log line (quotes removed).
fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let at = line.find(&format!(" {key}="))? + key.len() + 2;
    line[at..]
        .split_whitespace()
        .next()
        .map(|v| v.trim_matches('"'))
}

/// The component's final counts, from its `foxglove served` lines: topic → (served,
/// queue_full, seq_gaps).
fn served_counts(stderr: &str) -> BTreeMap<String, (u64, u64, u64)> {
    stderr
        .lines()
        .filter(|l| l.contains("foxglove served"))
        .filter_map(|l| {
            let n = |k| field(l, k)?.parse::<u64>().ok();
            Some((
                field(l, "topic")?.to_owned(),
                (n("served")?, n("queue_full")?, n("seq_gaps")?),
            ))
        })
        .collect()
}

#[test]
fn a_live_client_gets_every_channel_with_its_schema_at_its_stamps() {
    if python().is_none() {
        return;
    }
    let m = schema_mission();
    let c = m.client.as_ref().expect("the client ran");
    assert!(
        m.status.success() && m.stdout.contains("mission reached B"),
        "run --sim failed ({:?}):\n{}\n{}",
        m.status,
        m.stdout,
        m.stderr
    );
    assert!(
        m.probe_read.status.success(),
        "pipebot probe read: {}",
        String::from_utf8_lossy(&m.probe_read.stderr)
    );
    let client_err = &c.stderr;
    assert!(c.status.success(), "the client failed:\n{client_err}");
    let report: Value = serde_json::from_str(c.report.trim()).expect("the report is JSON");
    assert_eq!(report["closed_by_server"], true, "{client_err}");
    assert_eq!(
        report["server_info"]["capabilities"],
        serde_json::json!([]),
        "read-only: no clientPublish, services or parameters"
    );
    let channels = report["channels"].as_object().expect("channels");
    let mut names: Vec<&str> = channels.keys().map(String::as_str).collect();
    names.sort_unstable();
    let mut all: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
    all.sort_unstable();
    assert_eq!(names, all, "one channel per topic");
    let served = served_counts(&m.stderr);
    // Every channel is judged before the test fails, so a failure lists them all.
    let mut problems = Vec::new();
    let mut total = 0;
    for (topic, c) in channels {
        let info = topics::by_name(topic).unwrap();
        assert_eq!(c["encoding"], "json", "{topic}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["schema_name"], info.type_name, "{topic}");
        assert_eq!(
            c["schema_ok"], true,
            "{topic}: the schema is not JSON Schema"
        );
        let want = pipebot_msgs::json_schema_of(topic).unwrap();
        if c["schema"] != want {
            problems.push(format!("{topic}: not the recordings' schema"));
        }
        let messages = c["messages"].as_u64().unwrap();
        total += messages;
        let n = |k: &str| c[k].as_u64().unwrap_or(u64::MAX);
        if messages == 0 {
            problems.push(format!("{topic}: no message"));
        }
        if n("invalid") != 0 {
            problems.push(format!(
                "{topic}: {} of {messages} messages rejected by their schema, e.g. {}",
                c["invalid"], c["errors"]
            ));
        }
        if n("wrong_time") != 0 {
            problems.push(format!(
                "{topic}: {} of {messages} messages with a log time not their stamp",
                c["wrong_time"]
            ));
        }
        if n("backwards") != 0 {
            problems.push(format!("{topic}: {} stamps went back", c["backwards"]));
        }
        // What the client saw, the daemon counted as served.
        match served.get(topic.as_str()) {
            Some(&(s, _, _)) if s >= messages => {}
            other => problems.push(format!(
                "{topic}: the daemon counts {other:?} served, the client got {messages}"
            )),
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    eprintln!(
        "validated {total} live messages on {} channels",
        channels.len()
    );
}

#[test]
fn a_client_that_never_reads_loses_messages_not_the_robot() {
    let Some(python) = python() else {
        return;
    };
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let network = dir.path().join("network.toml");
    std::fs::write(&network, super::fault_tolerance::NETWORK).unwrap();
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT__FOXGLOVE__ADDRESS", "127.0.0.1:0")
        .env("PIPEBOT__FOXGLOVE__QUEUE", "1")
        .env("PIPEBOT__FOXGLOVE__CLIENT_BACKLOG", "16")
        .args(["run", "--sim", "--foxglove", "--network"])
        .arg(&network);
    let mut daemon = Daemon::spawn("run-sim", cmd, dir.path());
    let addr = serving_address(&mut daemon);
    let (mut child, _out) = client(&python, &addr, &["--never-read"]);
    let (status, stdout, stderr) = mission_end(&mut daemon, dir.path());
    let _ = child.kill();
    let _ = child.wait();
    // The robot's control path never waited for the client: the mission reached B.
    assert!(
        status.success() && stdout.contains("mission reached B"),
        "run --sim failed ({status:?}):\n{stdout}\n{stderr}"
    );
    let served = served_counts(&stderr);
    assert_eq!(served.len(), topics::ALL.len(), "{stderr}");
    let queue_full: u64 = served.values().map(|c| c.1).sum();
    let imu = served["pipebot/imu"];
    // The one-sample queue overflowed, and each overflow was counted.
    assert!(
        queue_full > 0,
        "no drop counted with a queue of 1: {served:?}"
    );
    assert!(imu.0 > 0, "no IMU sample served: {served:?}");
    eprintln!("served {served:?}");
}

#[test]
fn a_taken_port_fails_the_live_view_not_the_mission() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let address = taken.local_addr().unwrap().to_string();
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let network = dir.path().join("network.toml");
    std::fs::write(&network, super::fault_tolerance::NETWORK).unwrap();
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT__FOXGLOVE__ADDRESS", &address)
        .env("PIPEBOT__SUPERVISOR__RETRY_BACKOFF_MAX_MS", "400")
        .args(["run", "--sim", "--foxglove", "--network"])
        .arg(&network);
    let mut daemon = Daemon::spawn("run-sim", cmd, dir.path());
    let watcher = bus.open("watcher");
    let mut beats = watcher.subscriber(&topics::HEARTBEAT).unwrap();
    let mut poses = watcher.subscriber(&topics::POSE).unwrap();
    // Failed twice (retried), then the robot drives on: half a metre along the route after
    // the second failure, by its own pose estimate.
    let t0 = Instant::now();
    let mut failures = 0;
    let mut from_m = None;
    let mut at_m = 0.0;
    while from_m.is_none_or(|m| at_m < m + 0.5) {
        while let Some(h) = beats.receive_copy().unwrap() {
            if h.component.as_str() == "foxglove" && h.state.get() == Some(ComponentState::Failed) {
                failures = failures.max(h.restarts);
            }
        }
        while let Some(p) = poses.receive_copy().unwrap() {
            at_m = p.arc_length_m;
        }
        if failures >= 2 && from_m.is_none() {
            from_m = Some(at_m);
        }
        if let Some(s) = daemon.unexpected_exit() {
            panic!(
                "the daemon exited ({s}) with its live view failing:\n{}",
                daemon.stderr()
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "within 120 s: {failures} failures, the robot at {at_m:.2} m (from {from_m:?}):\n{}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // And on to B.
    let (status, stdout, stderr) = mission_end(&mut daemon, dir.path());
    assert!(
        status.success() && stdout.contains("mission reached B"),
        "run --sim failed ({status:?}):\n{stdout}\n{stderr}"
    );
    assert!(
        stderr.contains(&format!("foxglove: cannot listen on {address}: ")),
        "no error line naming {address}:\n{stderr}"
    );
    assert!(
        stderr.contains("not critical: the mission goes on"),
        "{stderr}"
    );
    drop(taken);
}
