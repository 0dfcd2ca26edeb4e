//! `pipebot record`, `run --record` and `pipebot replay` from the outside: the built binary on
//! an isolated bus, the files read back by an independent reader (the `mcap` Python package,
//! through tests/mcap_read.py) and by the Rust `mcap` crate.
//!
//! The tests that need the Python reader skip, saying so, when python3 or its `mcap` package
//! is missing (`pip install mcap`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_msgs::{ImuSample, MotorCommand, RangeSample, RangeStatus, SafetyState, topics};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::Daemon;
use serde_json::Value;

fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env());
    cmd
}

/// The Python reader's view of `files`, or `None` (with the reason printed) when python3 or
/// its mcap package is missing.
fn python_read(files: &[PathBuf]) -> Option<Vec<Value>> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_read.py");
    let out = match Command::new("python3").arg(&script).args(files).output() {
        Ok(o) => o,
        Err(e) => {
            eprintln!(
                "SKIPPED: python3 not available ({e}); install python3 and `pip install mcap`"
            );
            return None;
        }
    };
    if out.status.code() == Some(3) {
        eprintln!(
            "SKIPPED: the python mcap package is missing ({}); `pip install mcap`",
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    assert!(
        out.status.success(),
        "mcap_read.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("reader output is JSON");
    Some(v["files"].as_array().unwrap().clone())
}

/// Messages the Rust mcap crate reads from `path` (up to the first error): (topic, log_time).
fn rust_read(path: &Path) -> (Vec<(String, u64)>, bool) {
    let buf = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let mut complete = true;
    for m in mcap::MessageStream::new(&buf).expect("MCAP magic") {
        match m {
            Ok(m) => out.push((m.channel.topic.clone(), m.log_time)),
            Err(_) => {
                complete = false;
                break;
            }
        }
    }
    (out, complete)
}

/// The per-topic lines of a recorder's table: topic → (written, queue_full, seq_gaps); its
/// last column, disk_full, must be 0 (no retention floor in these recordings).
fn parse_table(stdout: &str) -> BTreeMap<String, (u64, u64, u64)> {
    stdout
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            if f.len() == 5 && f[0].starts_with("pipebot/") {
                assert_eq!(f[4], "0", "disk_full of {}", f[0]);
                Some((
                    f[0].to_owned(),
                    (f[1].parse().ok()?, f[2].parse().ok()?, f[3].parse().ok()?),
                ))
            } else {
                None
            }
        })
        .collect()
}

/// Waits until `topic` carries samples on `bus` (the daemon is up).
fn wait_for_samples(bus: &TestBus, daemon: &mut Daemon, limit: Duration) {
    let node = bus.open("wait");
    let mut sub = node.subscriber(&topics::ATTITUDE).unwrap();
    let end = Instant::now() + limit;
    loop {
        if sub.receive().unwrap().is_some() {
            return;
        }
        assert!(
            daemon.unexpected_exit().is_none(),
            "daemon exited: {}",
            daemon.stderr()
        );
        assert!(
            Instant::now() < end,
            "no attitude samples: {}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Checks one complete recording read by Python against the recorder's counts.
fn check_complete(file: &Value, counts: &BTreeMap<String, (u64, u64, u64)>, robot: &str) {
    let path = file["path"].as_str().unwrap();
    assert!(file["truncated"].is_null(), "{path}: {}", file["truncated"]);
    let msgs = file["messages"].as_array().unwrap();
    assert_eq!(
        file["indexed_count"].as_u64(),
        Some(msgs.len() as u64),
        "{path}: the indexed reader sees another count"
    );
    // Every channel JSON with a JSON schema named as the type.
    for (_, ch) in file["channels"].as_object().unwrap() {
        assert_eq!(ch["message_encoding"], "json");
        let schema = &file["schemas"][ch["schema_id"].to_string()];
        assert_eq!(schema["encoding"], "jsonschema", "{ch}");
        let info = topics::by_name(ch["topic"].as_str().unwrap()).expect("a pipebot topic");
        assert_eq!(schema["name"], info.type_name);
        assert_eq!(schema["data"]["type"], "object");
        assert_eq!(
            schema["data"]["properties"]["header"]["properties"]["seq"]["type"],
            "integer"
        );
    }
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    // (topic, source) → last seq, for contiguity.
    let mut last: BTreeMap<(String, u64), u64> = BTreeMap::new();
    for m in msgs {
        let topic = m[0].as_str().unwrap().to_owned();
        let (sequence, log_time, payload) = (m[1].as_u64().unwrap(), m[2].as_u64().unwrap(), &m[3]);
        let h = &payload["header"];
        assert_eq!(
            log_time,
            h["stamp_ns"].as_u64().unwrap(),
            "log_time is the stamp"
        );
        let seq = h["seq"].as_u64().unwrap();
        assert_eq!(sequence, seq & 0xFFFF_FFFF);
        *per_topic.entry(topic.clone()).or_default() += 1;
        let (_, full, gaps) = counts[&topic];
        let key = (topic.clone(), h["source"].as_u64().unwrap());
        if let Some(prev) = last.insert(key, seq)
            && full == 0
            && gaps == 0
        {
            // A publisher restarting starts again at 0; otherwise every sample, in order.
            assert!(
                seq == prev + 1 || seq == 0,
                "{path}: {topic} seq {prev} then {seq} with no drops reported"
            );
        }
    }
    for (topic, &(written, _, _)) in counts {
        assert_eq!(
            per_topic.get(topic).copied().unwrap_or(0),
            written,
            "{path}: {topic}: the file holds another count than the recorder wrote"
        );
    }
    // The metadata says the same.
    let meta = &file["metadata"]["pipebot"];
    let drops: Value = serde_json::from_str(meta["drops"].as_str().unwrap()).unwrap();
    for (topic, &(written, full, gaps)) in counts {
        assert_eq!(drops[topic]["written"], written, "{topic}");
        assert_eq!(drops[topic]["queue_full"], full, "{topic}");
        assert_eq!(drops[topic]["seq_gaps"], gaps, "{topic}");
        assert_eq!(drops[topic]["disk_full"], 0, "{topic}");
    }
    assert!(meta["config"].as_str().unwrap().contains("[recorder]"));
    assert!(!meta["version"].as_str().unwrap().is_empty());
    assert!(meta["started_utc"].as_str().unwrap().ends_with('Z'));
    // The robot that recorded it, by name.
    assert_eq!(meta["robot"], robot, "{path}");
}

#[test]
fn a_recorded_simulated_mission_reads_back_in_full() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let during = dir.path().join("daemon.mcap");
    let standalone = dir.path().join("standalone.mcap");
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--sim", "--record"])
        .arg(&during)
        .env("PIPEBOT__ROBOT__ID", "elm-1");
    let mut daemon = Daemon::spawn("run-sim", cmd, dir.path());
    wait_for_samples(&bus, &mut daemon, Duration::from_secs(30));
    let out = pipebot(&bus)
        .args(["record", "--duration", "3", "-o"])
        .arg(&standalone)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "record failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    daemon.stop(Duration::from_secs(10));
    let counts = parse_table(&stdout);
    assert_eq!(counts.len(), topics::ALL.len(), "every topic: {stdout}");
    // 3 s of the running robot.
    for t in [
        "pipebot/imu",
        "pipebot/attitude",
        "pipebot/wheels",
        "pipebot/heartbeat",
    ] {
        assert!(counts[t].0 >= 50, "{t}: {stdout}");
    }
    let daemon_counts = parse_table(
        &std::fs::read_to_string(dir.path().join("run-sim.stdout")).unwrap_or_default(),
    );
    assert!(
        daemon_counts
            .get("pipebot/imu")
            .is_some_and(|c| c.0 > counts["pipebot/imu"].0),
        "run --record printed its counts and recorded longer: {daemon_counts:?}\n{}",
        daemon.stderr()
    );

    // Every component heartbeats under its own source id: no false gaps (the recorder and
    // the console once shared one and counted thousands).
    for c in [&counts, &daemon_counts] {
        assert_eq!(c["pipebot/heartbeat"].2, 0, "heartbeat seq gaps: {c:?}");
    }

    // The Rust reader first (always available).
    for (path, c) in [(&standalone, &counts), (&during, &daemon_counts)] {
        let (msgs, complete) = rust_read(path);
        assert!(complete, "{} closed properly", path.display());
        assert_eq!(msgs.len() as u64, c.values().map(|v| v.0).sum::<u64>());
    }
    let Some(files) = python_read(&[standalone.clone(), during.clone()]) else {
        return;
    };
    // `pipebot record` without a robot.id names the robot by its host name.
    let host = pipebot_config::Config::default().robot_id();
    assert!(pipebot_config::is_robot_id(&host), "{host}");
    check_complete(&files[0], &counts, &host);
    check_complete(&files[1], &daemon_counts, "elm-1");
}

/// Publishes IMU samples (and, with `all`, range, safety and motor samples) at 200 Hz on
/// `bus` until `stop`; returns every IMU (seq, stamp) sent.
fn publish(bus: &TestBus, all: bool, stop: Arc<AtomicBool>) -> JoinHandle<Vec<(u64, u64)>> {
    let opts = bus.options("test-publisher");
    std::thread::spawn(move || {
        let node = pipebot_bus::Bus::open(&opts).unwrap();
        let mut imu = node.publisher(&topics::IMU, 11).unwrap();
        let mut range = node.publisher(&topics::RANGE, 12).unwrap();
        let mut safety = node.publisher(&topics::SAFETY, 13).unwrap();
        let mut motor = node.publisher(&topics::MOTOR_CMD, 14).unwrap();
        let mut sent = Vec::new();
        let mut i = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let now = pipebot_bus::monotonic_ns();
            let x = i as f32 * 0.001;
            let mut s = ImuSample {
                accel_m_s2: [x, -x, 9.81 + x],
                gyro_rad_s: [0.1 * x, 0.0, -0.25],
                temperature_c: 21.5,
                sensor_time: i as u32 * 128,
                ..Default::default()
            };
            s.header.stamp_ns = now;
            let seq = imu.publish(s).unwrap();
            sent.push((seq, now));
            if all && i.is_multiple_of(4) {
                let mut r = RangeSample {
                    range_m: if i.is_multiple_of(8) {
                        f32::NAN
                    } else {
                        1.25 + x
                    },
                    status: if i.is_multiple_of(8) {
                        RangeStatus::NoEcho.into()
                    } else {
                        RangeStatus::Valid.into()
                    },
                    max_range_m: 4.0,
                    ..Default::default()
                };
                r.header.stamp_ns = now;
                range.publish(r).unwrap();
                let mut a = SafetyState {
                    armed: 1,
                    ..Default::default()
                };
                a.header.stamp_ns = now;
                safety.publish(a).unwrap();
                let mut m = MotorCommand {
                    volts: [3.0, 3.0, 3.0],
                    ..Default::default()
                };
                m.header.stamp_ns = now;
                motor.publish(m).unwrap();
            }
            i += 1;
            std::thread::sleep(Duration::from_millis(5));
        }
        sent
    })
}

#[test]
fn a_killed_recorder_leaves_a_file_readable_up_to_its_last_chunk() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("killed.mcap");
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish(&bus, false, stop.clone());
    let mut cmd = pipebot(&bus);
    cmd.args(["record", "pipebot/imu", "--flush-ms", "200", "-o"])
        .arg(&file);
    let mut rec = Daemon::spawn("record", cmd, dir.path());
    std::thread::sleep(Duration::from_secs(3));
    let kill_ns = pipebot_bus::monotonic_ns();
    rec.kill();
    stop.store(true, Ordering::Relaxed);
    let sent = publisher.join().unwrap();

    let (rust, complete) = rust_read(&file);
    assert!(!complete, "a killed recorder wrote no footer");
    // Everything older than the flush bound (200 ms, plus the poll and a wide margin for a
    // loaded machine: 1 s) is in the file, in order, without a gap.
    let bound_ns = 1_000_000_000;
    let first = rust
        .first()
        .expect("samples in the killed recorder's file")
        .1;
    let expected: Vec<u64> = sent
        .iter()
        .filter(|(_, t)| *t >= first && *t + bound_ns <= kill_ns)
        .map(|(_, t)| *t)
        .collect();
    assert!(
        expected.len() >= 200,
        "the test ran long enough: {}",
        expected.len()
    );
    let got: Vec<u64> = rust.iter().map(|(_, t)| *t).collect();
    assert!(
        got.len() >= expected.len() && got[..expected.len()] == expected[..],
        "{} of the {} samples older than the bound are in the file",
        got.len(),
        expected.len()
    );
    let Some(files) = python_read(std::slice::from_ref(&file)) else {
        return;
    };
    let py: Vec<u64> = files[0]["messages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m[2].as_u64().unwrap())
        .collect();
    assert_eq!(py, got, "Python reads what Rust reads");
    assert_eq!(files[0]["schemas"].as_object().unwrap().len(), 1);
}

#[test]
fn rotation_makes_files_that_each_read_alone() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish(&bus, false, stop.clone());
    let by_time = dir.path().join("t.mcap");
    let by_size = dir.path().join("s.mcap");
    let mut a = pipebot(&bus);
    a.args([
        "record",
        "pipebot/imu",
        "--rotate-s",
        "0.5",
        "--duration",
        "2.2",
        "-o",
    ])
    .arg(&by_time);
    let mut b = pipebot(&bus);
    b.args([
        "record",
        "pipebot/imu",
        "--rotate-mb",
        "0.03",
        "--duration",
        "2.2",
        "-o",
    ])
    .arg(&by_size);
    for c in [&mut a, &mut b] {
        c.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
    }
    let (a, b) = (a.spawn().unwrap(), b.spawn().unwrap());
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    for (out, base) in [(a, &by_time), (b, &by_size)] {
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{stdout}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let files: Vec<PathBuf> = (1..)
            .map(|i| pipebot_recorder::segment_path(base, i))
            .take_while(|p| p.exists())
            .collect();
        assert!(files.len() >= 3, "{}: {files:?}\n{stdout}", base.display());
        // The recorder lists the same files.
        for f in &files {
            assert!(stdout.contains(&f.display().to_string()), "{stdout}");
        }
        let counts = parse_table(&stdout);
        let mut stamps = Vec::new();
        for f in &files {
            let (msgs, complete) = rust_read(f);
            assert!(complete, "{} reads alone", f.display());
            stamps.extend(msgs.iter().map(|m| m.1));
        }
        assert_eq!(stamps.len() as u64, counts["pipebot/imu"].0);
        assert!(
            stamps.windows(2).all(|w| w[0] < w[1]),
            "no sample twice or out of order"
        );
        let Some(read) = python_read(&files) else {
            continue;
        };
        let mut seqs = Vec::new();
        for (i, f) in read.iter().enumerate() {
            assert!(f["truncated"].is_null());
            assert_eq!(
                f["indexed_count"].as_u64().unwrap() as usize,
                f["messages"].as_array().unwrap().len()
            );
            assert_eq!(
                f["schemas"].as_object().unwrap().len(),
                1,
                "each file has its schema"
            );
            assert_eq!(f["metadata"]["pipebot"]["segment"], (i + 1).to_string());
            seqs.extend(
                f["messages"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|m| m[3]["header"]["seq"].as_u64().unwrap()),
            );
        }
        if counts["pipebot/imu"].1 == 0 && counts["pipebot/imu"].2 == 0 {
            assert!(
                seqs.windows(2).all(|w| w[1] == w[0] + 1),
                "nothing lost at the rotations"
            );
        }
    }
}

#[test]
fn replay_reproduces_the_recording_and_never_publishes_safety_or_motor_commands() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("replay.mcap");
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish(&bus, true, stop.clone());
    let out = pipebot(&bus)
        .args([
            "record",
            "pipebot/imu",
            "pipebot/range",
            "pipebot/safety",
            "pipebot/motor/cmd",
            "--duration",
            "1.5",
            "-o",
        ])
        .arg(&file)
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    let counts = parse_table(&stdout);
    assert!(counts["pipebot/safety"].0 > 0 && counts["pipebot/motor/cmd"].0 > 0);

    // What the file holds, per topic: the JSON text the recorder wrote.
    let buf = std::fs::read(&file).unwrap();
    let mut recorded: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        recorded
            .entry(m.channel.topic.clone())
            .or_default()
            .push(String::from_utf8(m.data.into_owned()).unwrap());
    }
    assert!(
        recorded["pipebot/range"]
            .iter()
            .any(|v| v.contains("\"range_m\":null")),
        "a NaN range is in the recording"
    );

    // Subscribers on the replay bus before the replay starts.
    let prefix = format!("{}rp_", bus.prefix());
    let mut opts = bus.options("replay-listener");
    opts.prefix = Some(prefix.clone());
    let node = pipebot_bus::Bus::open(&opts).unwrap();
    let mut imu = node.subscriber(&topics::IMU).unwrap();
    let mut range = node.subscriber(&topics::RANGE).unwrap();
    let mut safety = node.subscriber(&topics::SAFETY).unwrap();
    let mut motor = node.subscriber(&topics::MOTOR_CMD).unwrap();
    let mut child = pipebot(&bus)
        .args(["replay", "--speed", "3", "--prefix", &prefix])
        .arg(&file)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (mut got_imu, mut got_range) = (Vec::new(), Vec::new());
    let mut forbidden = 0;
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        while let Some(s) = imu.receive_copy().unwrap() {
            // Serialised as the recorder does: equal text is equal values (NaN included).
            got_imu.push(serde_json::to_string(&s).unwrap());
        }
        while let Some(s) = range.receive_copy().unwrap() {
            got_range.push(serde_json::to_string(&s).unwrap());
        }
        while safety.receive().unwrap().is_some() {
            forbidden += 1;
        }
        while motor.receive().unwrap().is_some() {
            forbidden += 1;
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(Instant::now() < end, "replay did not end");
        std::thread::sleep(Duration::from_millis(1));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "replay failed: {stderr}");
    assert!(
        stderr.contains("pipebot/safety left out: never replayed"),
        "{stderr}"
    );
    assert!(
        stderr.contains("pipebot/motor/cmd left out: never replayed"),
        "{stderr}"
    );
    assert_eq!(forbidden, 0, "a replay published safety or motor samples");
    assert_eq!(imu.missed(), 0, "the test subscriber kept up");
    // The same samples, in the same order, with the same values (header included).
    assert_eq!(got_imu.len(), recorded["pipebot/imu"].len());
    assert!(got_imu == recorded["pipebot/imu"], "IMU samples differ");
    assert!(
        got_range == recorded["pipebot/range"],
        "range samples differ"
    );

    // --restamp: the same samples on the replay's clock, at the replayed pace.
    let before = pipebot_bus::monotonic_ns();
    let mut child = pipebot(&bus)
        .args([
            "replay",
            "--speed",
            "3",
            "--restamp",
            "--topics",
            "pipebot/imu",
        ])
        .args(["--prefix", &prefix])
        .arg(&file)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut restamped = Vec::new();
    loop {
        while let Some(s) = imu.receive_copy().unwrap() {
            restamped.push(s);
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(Instant::now() < end, "replay --restamp did not end");
        std::thread::sleep(Duration::from_millis(1));
    }
    let after = pipebot_bus::monotonic_ns();
    assert!(child.wait().unwrap().success());
    let rec: Vec<(u64, u64)> = recorded["pipebot/imu"]
        .iter()
        .map(|t| {
            let v: Value = serde_json::from_str(t).unwrap();
            (
                v["header"]["seq"].as_u64().unwrap(),
                v["header"]["stamp_ns"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(restamped.len(), rec.len());
    let first = restamped[0].header.stamp_ns;
    assert!(
        before <= first && first <= after,
        "the first stamp is the replay's start"
    );
    for (s, (seq, stamp)) in restamped.iter().zip(&rec) {
        assert_eq!(s.header.seq, *seq);
        let want = (stamp - rec[0].1) as f64 / 3.0;
        let got = (s.header.stamp_ns - first) as f64;
        assert!(
            (got - want).abs() <= 1.0,
            "interval {got} ns, recorded/3 {want} ns"
        );
    }

    // Asking for them, or for the live bus, is refused.
    let out = pipebot(&bus)
        .args(["replay", "--topics", "pipebot/safety", "--prefix", &prefix])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("never replayed"));
    let out = pipebot(&bus)
        .args(["replay", "--prefix", bus.prefix()])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("live bus"));
}

#[test]
fn record_refuses_an_unknown_topic_naming_it() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let out = pipebot(&bus)
        .args(["record", "pipebot/imu", "pipebot/nope", "-o"])
        .arg(dir.path().join("x.mcap"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("unknown topic \"pipebot/nope\""),
        "{stderr}"
    );
    assert!(!dir.path().join("x.mcap").exists());
}

/// A configuration file for `bus`'s tests with the given `[recorder]` body.
fn config_file(dir: &Path, recorder: &str) -> PathBuf {
    let path = dir.join("pipebot.toml");
    std::fs::write(&path, format!("[recorder]\n{recorder}\n")).unwrap();
    path
}

#[test]
fn the_daemon_component_records_into_its_directory_as_configured() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let rec_dir = dir.path().join("recordings");
    // Earlier recordings (8 MB each, named as the recorder names them) and a file that is not
    // the recorder's: a 15 MB budget deletes the oldest recording, and nothing else. The open
    // file counts with the 6.3 MB its writer allocates ahead (22.3 MB in all, 14.3 after one
    // deletion; 16.1 and 8.1 where the filesystem cannot allocate ahead).
    std::fs::create_dir_all(&rec_dir).unwrap();
    let old = |name: &str| {
        let p = rec_dir.join(name);
        std::fs::write(&p, vec![0u8; 8_000_000]).unwrap();
        p
    };
    let oldest = old("pipebot_20200101T000000Z.mcap");
    let older = old("pipebot_20200102T000000Z.mcap");
    let foreign = old("survey_20200101.mcap");
    let recorder = |extra: &str| {
        config_file(
            dir.path(),
            &format!(
                "enabled = true\ndir = {:?}\ntopics = [\"pipebot/imu\"]\nrotate_s = 0\n\
                 queue = 64\nrotate_mb = 1\n{extra}",
                rec_dir.display().to_string()
            ),
        )
    };
    let record = |config: &Path| {
        let stop = Arc::new(AtomicBool::new(false));
        let publisher = publish(&bus, false, stop.clone());
        let mut cmd = pipebot(&bus);
        cmd.arg("-c")
            .arg(config)
            .args(["run", "--only", "recorder"]);
        let mut daemon = Daemon::spawn("recorder", cmd, dir.path());
        std::thread::sleep(Duration::from_millis(1500));
        let status = daemon.stop(Duration::from_secs(5));
        stop.store(true, Ordering::Relaxed);
        publisher.join().unwrap();
        assert!(status.is_some_and(|s| s.success()), "{}", daemon.stderr());
        daemon.stderr()
    };
    let own = || -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&rec_dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("pipebot_")
            })
            .collect();
        v.sort();
        v
    };
    record(&recorder("keep_mb = 15"));
    assert!(!oldest.exists(), "the oldest recording went for the budget");
    assert!(older.exists() && foreign.exists());
    let files = own();
    assert_eq!(files.len(), 2, "{files:?}");
    assert_eq!(files[0], older);
    let name = files[1].file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("pipebot_") && name.ends_with("Z.mcap") && name.len() == 29,
        "pipebot_<UTC start>.mcap: {name}"
    );
    let (msgs, complete) = rust_read(&files[1]);
    assert!(complete, "closed on SIGTERM");
    assert!(msgs.len() > 50 && msgs.iter().all(|m| m.0 == "pipebot/imu"));

    // A free-space floor no disk meets: every older recording goes, the new file is still a
    // complete MCAP with its channel, and what was not written is counted, not silently lost.
    std::thread::sleep(Duration::from_millis(1100)); // a new UTC second: a new file name
    let stderr = record(&recorder("min_free_mb = 1000000000"));
    assert!(!older.exists() && foreign.exists(), "{stderr}");
    let files = own();
    assert_eq!(files.len(), 1, "{files:?}");
    let (msgs, complete) = rust_read(&files[0]);
    assert!(complete && msgs.is_empty(), "{} messages", msgs.len());
    assert!(stderr.contains("recording paused"), "{stderr}");
    let disk_full = stderr
        .lines()
        .find(|l| l.contains("recorded") && l.contains("pipebot/imu"))
        .and_then(|l| l.split("disk_full=").nth(1))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse::<u64>().ok());
    assert!(disk_full.is_some_and(|n| n > 50), "{disk_full:?}: {stderr}");

    // Unknown topics and bad values are refused before anything starts, naming the key.
    let config = config_file(dir.path(), "enabled = true\ntopics = [\"pipebot/nope\"]");
    let out = pipebot(&bus)
        .arg("-c")
        .arg(&config)
        .arg("run")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("recorder.topics[0]") && stderr.contains("pipebot/nope"),
        "{stderr}"
    );
    let config = config_file(dir.path(), "dir = \"relative/dir\"");
    let out = pipebot(&bus)
        .arg("-c")
        .arg(&config)
        .arg("check-config")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("recorder.dir"));
}
