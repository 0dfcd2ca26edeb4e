//! Recordings are never overwritten and always readable, from the outside:
//! the built binary on an isolated bus, the files judged by the `mcap` Python package's
//! default reader (`make_reader`, what tools built on it use) and the Rust `mcap` crate.
//!
//! Python: `$PIPEBOT_PYTHON`, else `python3`, with the `mcap` package (`pip install mcap`);
//! the tests that need it skip, saying so, when it is missing.

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_msgs::{ImuSample, topics};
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

/// What the Python `mcap` package makes of a file: `linear` messages read by its stream
/// reader up to the first error (`linear_error`), and through `make_reader` (the default,
/// indexed reader): `indexed` messages from `iter_messages()`, the summary's statistics
/// count, chunk indexes and channels, or `indexed_error`.
const PY_CHECK: &str = r#"
import json, sys
try:
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
except ImportError as e:
    print(f"python mcap package missing: {e}", file=sys.stderr)
    sys.exit(3)
out = {"linear": 0, "linear_error": None, "indexed_error": None}
with open(sys.argv[1], "rb") as f:
    try:
        for r in StreamReader(f, skip_magic=False).records:
            if isinstance(r, Message):
                out["linear"] += 1
    except Exception as e:
        out["linear_error"] = f"{type(e).__name__}: {e}"
with open(sys.argv[1], "rb") as f:
    try:
        reader = make_reader(f)
        summary = reader.get_summary()
        out["indexed"] = sum(1 for _ in reader.iter_messages())
        out["statistics"] = summary.statistics.message_count
        out["chunk_indexes"] = len(summary.chunk_indexes)
        out["channels"] = sorted(c.topic for c in summary.channels.values())
    except Exception as e:
        out["indexed_error"] = f"{type(e).__name__}: {e}"
print(json.dumps(out))
"#;

/// The Python reader's view of `file` ([`PY_CHECK`]), or `None` (the reason printed) when
/// Python or its `mcap` package is missing.
fn python_check(file: &Path) -> Option<Value> {
    let python = std::env::var("PIPEBOT_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = match Command::new(&python)
        .args(["-c", PY_CHECK])
        .arg(file)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            eprintln!(
                "SKIPPED: {python} not available ({e}); install python3 and `pip install mcap`"
            );
            return None;
        }
    };
    if out.status.code() == Some(3) {
        eprintln!(
            "SKIPPED: {}; `pip install mcap`",
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    assert!(
        out.status.success(),
        "the python check failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("the check prints JSON"))
}

/// Messages the Rust `mcap` crate reads linearly from `path` up to the first error, and
/// whether it read to the end without one.
fn rust_read(path: &Path) -> (usize, bool) {
    let buf = std::fs::read(path).unwrap();
    let mut n = 0;
    for m in mcap::MessageStream::new(&buf).expect("MCAP magic") {
        match m {
            Ok(_) => n += 1,
            Err(_) => return (n, false),
        }
    }
    (n, true)
}

/// Bytes allocated to `path` on the disk.
fn allocated(path: &Path) -> u64 {
    std::fs::metadata(path).unwrap().blocks() * 512
}

/// Waits until `topic` carries samples on `bus` (the daemon is up).
fn wait_for_attitude(bus: &TestBus, daemon: &mut Daemon, limit: Duration) {
    let node = bus.open("wait");
    let mut sub = node.subscriber(&topics::ATTITUDE).unwrap();
    let end = Instant::now() + limit;
    while sub.receive().unwrap().is_none() {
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

/// Runs `pipebot record --repair file`: (exit code, stdout, stderr).
fn repair(bus: &TestBus, file: &Path) -> (Option<i32>, String, String) {
    let out = pipebot(bus)
        .args(["record", "--repair"])
        .arg(file)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_killed_mission_recording_is_repaired_and_opens_in_the_default_python_reader() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("mission.mcap");
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--sim", "--record"]).arg(&file);
    let mut daemon = Daemon::spawn("run-sim", cmd, dir.path());
    wait_for_attitude(&bus, &mut daemon, Duration::from_secs(60));
    // Several chunks (one closes every 500 ms) and one open when the kill comes.
    std::thread::sleep(Duration::from_millis(3300));
    daemon.kill();

    let (rust_before, complete) = rust_read(&file);
    assert!(!complete, "a killed recorder wrote no footer");
    assert!(
        rust_before > 500,
        "{rust_before} messages in 3 s of a mission"
    );
    let len_before = std::fs::metadata(&file).unwrap().len();
    // The writer's reserve (two chunks and the summary's room) outlives it.
    let reserved = allocated(&file) > len_before + (1 << 20);

    let (code, stdout, stderr) = repair(&bus, &file);
    assert_eq!(code, Some(0), "{stdout}{stderr}");
    assert!(stdout.contains("repaired"), "{stdout}");
    eprintln!("{stdout}");
    assert_eq!(stdout.lines().count(), 1, "one line: {stdout}");
    let (rust_after, complete) = rust_read(&file);
    assert!(
        complete,
        "the Rust reader reads the repaired file to its end"
    );
    assert_eq!(rust_after, rust_before, "every message read before is kept");
    let buf = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
    assert_eq!(summary.stats.unwrap().message_count, rust_after as u64);
    if reserved {
        assert!(
            allocated(&file) <= std::fs::metadata(&file).unwrap().len() + 64 * 1024,
            "the reserve was given back: {} bytes allocated for {}",
            allocated(&file),
            std::fs::metadata(&file).unwrap().len()
        );
    } else {
        eprintln!("note: no reserve left to give back on this filesystem");
    }

    // Done twice: complete already, unchanged.
    let (code, stdout, _) = repair(&bus, &file);
    assert_eq!(code, Some(0));
    assert!(stdout.contains("already complete"), "{stdout}");
    assert_eq!(std::fs::read(&file).unwrap(), buf);

    let Some(py) = python_check(&file) else {
        return;
    };
    assert!(py["linear_error"].is_null(), "{py}");
    assert!(py["indexed_error"].is_null(), "{py}");
    assert_eq!(py["linear"], rust_before as u64, "{py}");
    assert_eq!(py["indexed"], rust_before as u64, "{py}");
    assert_eq!(py["statistics"], rust_before as u64, "{py}");
    assert!(py["chunk_indexes"].as_u64().unwrap() >= 4, "{py}");
    assert_eq!(
        py["channels"].as_array().unwrap().len(),
        topics::ALL.len(),
        "{py}"
    );
}

/// Publishes IMU samples at 200 Hz on `bus` until `stop`.
fn publish_imu(bus: &TestBus, stop: Arc<AtomicBool>) -> JoinHandle<()> {
    let opts = bus.options("test-publisher");
    std::thread::spawn(move || {
        let node = pipebot_bus::Bus::open(&opts).unwrap();
        let mut imu = node.publisher(&topics::IMU, 11).unwrap();
        while !stop.load(Ordering::Relaxed) {
            let mut s = ImuSample::default();
            s.header.stamp_ns = pipebot_bus::monotonic_ns();
            imu.publish(s).unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
    })
}

/// A recording of the test publisher's IMU by `pipebot record -o file`, SIGKILLed after
/// `secs`; returns the messages a linear read recovers from it.
fn killed_recording(bus: &TestBus, dir: &Path, file: &Path, secs: f64) -> usize {
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish_imu(bus, stop.clone());
    let mut cmd = pipebot(bus);
    cmd.args(["record", "pipebot/imu", "--flush-ms", "100", "-o"])
        .arg(file);
    let mut rec = Daemon::spawn("killed-record", cmd, dir);
    std::thread::sleep(Duration::from_secs_f64(secs));
    rec.kill();
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    let (n, complete) = rust_read(file);
    assert!(!complete && n > 50, "{n} messages, complete {complete}");
    n
}

/// A configuration file whose `[recorder]` records IMU into `rec_dir`.
fn recorder_config(dir: &Path, rec_dir: &Path) -> PathBuf {
    let path = dir.join("pipebot.toml");
    std::fs::write(
        &path,
        format!(
            "[recorder]\nenabled = true\ndir = {:?}\ntopics = [\"pipebot/imu\"]\nrotate_s = 0\n",
            rec_dir.display().to_string()
        ),
    )
    .unwrap();
    path
}

/// The daemon's recordings in `dir`, sorted.
fn own_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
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
}

#[test]
fn the_daemon_recorder_repairs_a_cut_recording_in_its_directory_at_start() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let rec_dir = dir.path().join("recordings");
    std::fs::create_dir_all(&rec_dir).unwrap();
    // A recording cut by a kill, named as the daemon names its own.
    let cut = rec_dir.join("pipebot_20200101T000000Z.mcap");
    let recovered = killed_recording(&bus, dir.path(), &cut, 2.0);
    let reserved = allocated(&cut) > std::fs::metadata(&cut).unwrap().len() + (1 << 20);
    // A file that is not a recording, under the daemon's prefix: named in a warning, kept.
    let junk = rec_dir.join("pipebot_20200101T000001Z.mcap");
    std::fs::write(&junk, "not a recording").unwrap();

    let config = recorder_config(dir.path(), &rec_dir);
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish_imu(&bus, stop.clone());
    let mut cmd = pipebot(&bus);
    cmd.arg("-c")
        .arg(&config)
        .args(["run", "--only", "recorder"]);
    let mut daemon = Daemon::spawn("recorder", cmd, dir.path());
    let end = Instant::now() + Duration::from_secs(60);
    while !daemon.stderr().contains("recording cut short repaired") {
        assert!(
            daemon.unexpected_exit().is_none() && Instant::now() < end,
            "no repair: {}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(700));
    let status = daemon.stop(Duration::from_secs(10));
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    let stderr = daemon.stderr();
    assert!(status.is_some_and(|s| s.success()), "{stderr}");
    assert!(
        stderr.contains("pipebot_20200101T000001Z.mcap: not an MCAP recording"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&junk).unwrap(), b"not a recording");
    if reserved {
        // Given back before the new file was created, then the file repaired.
        assert!(
            stderr.contains("space reserved by recordings cut short given back"),
            "{stderr}"
        );
        let len = std::fs::metadata(&cut).unwrap().len();
        assert!(allocated(&cut) <= len + 64 * 1024, "{}", allocated(&cut));
    }

    let (n, complete) = rust_read(&cut);
    assert!(complete, "repaired at start");
    assert_eq!(n, recovered);
    // The new recording is there too, complete, and was not taken for a dead one.
    let files = own_files(&rec_dir);
    assert_eq!(files.len(), 3, "{files:?}");
    let (new_msgs, complete) = rust_read(&files[2]);
    assert!(
        complete && new_msgs > 50,
        "{new_msgs} messages in the new file"
    );

    let Some(py) = python_check(&cut) else {
        return;
    };
    assert!(py["indexed_error"].is_null(), "{py}");
    assert_eq!(py["indexed"], recovered as u64, "{py}");
    assert_eq!(py["statistics"], recovered as u64, "{py}");
}

#[test]
fn a_cut_file_is_refused_by_the_default_python_reader_until_repaired() {
    // The fault itself, so that the repair's test above cannot pass against a reader that
    // would have opened the cut file anyway.
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("cut.mcap");
    let recovered = killed_recording(&bus, dir.path(), &file, 1.5);
    let Some(before) = python_check(&file) else {
        return;
    };
    assert!(!before["indexed_error"].is_null(), "{before}");
    assert_eq!(before["linear"], recovered as u64, "{before}");
    let (code, stdout, stderr) = repair(&bus, &file);
    assert_eq!(code, Some(0), "{stdout}{stderr}");
    let after = python_check(&file).unwrap();
    assert!(after["indexed_error"].is_null(), "{after}");
    assert_eq!(after["indexed"], recovered as u64, "{after}");
}

#[test]
fn repair_refuses_what_is_not_a_recording_with_one_line() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "a route, not a recording\n".repeat(10)).unwrap();
    let (code, stdout, stderr) = repair(&bus, &text);
    assert_eq!(code, Some(2), "{stdout}{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("notes.mcap") && stderr.contains("not an MCAP recording"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read_to_string(&text).unwrap(),
        "a route, not a recording\n".repeat(10)
    );
    let (code, _, stderr) = repair(&bus, &dir.path().join("missing.mcap"));
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("missing.mcap"), "{stderr}");
}

/// The daemon recorder's file name for unix second `s` (`pipebot_<UTC>.mcap`).
fn daemon_name(s: u64) -> String {
    let stamp: String = pipebot_recorder::utc_from_unix(s)
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .collect();
    format!("pipebot_{stamp}.mcap")
}

#[test]
fn a_name_taken_gets_a_new_file_and_nothing_is_overwritten() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish_imu(&bus, stop.clone());

    // `pipebot record -o F` twice at once, then once more: three files, none truncated.
    let f = dir.path().join("run.mcap");
    let record = || {
        let mut c = pipebot(&bus);
        c.args(["record", "pipebot/imu", "--duration", "1", "-o"])
            .arg(&f)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        c.spawn().unwrap()
    };
    let (a, b) = (record(), record());
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    for o in [&a, &b] {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let taken = dir.path().join("run-1.mcap");
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&a.stderr),
        String::from_utf8_lossy(&b.stderr)
    );
    assert!(
        said.contains(&format!("to {}", f.display()))
            && said.contains(&format!("to {} ({} exists", taken.display(), f.display())),
        "each names the file it writes: {said}"
    );
    let first = std::fs::read(&f).unwrap();
    let second = std::fs::read(&taken).unwrap();
    let out = record().wait_with_output().unwrap();
    assert!(out.status.success());
    let third = dir.path().join("run-2.mcap");
    assert!(
        String::from_utf8_lossy(&out.stdout).contains(&third.display().to_string()),
        "the report lists the file written: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert_eq!(std::fs::read(&f).unwrap(), first, "run.mcap untouched");
    assert_eq!(
        std::fs::read(&taken).unwrap(),
        second,
        "run-1.mcap untouched"
    );
    for p in [&f, &taken, &third] {
        let (n, complete) = rust_read(p);
        assert!(complete && n > 50, "{}: {n} messages", p.display());
    }

    // The daemon's recorder restarted within the same second (or on a clock stepped back):
    // every name it could pick in the next 30 s holds an earlier recording.
    let rec_dir = dir.path().join("recordings");
    std::fs::create_dir_all(&rec_dir).unwrap();
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs();
    let earlier: Vec<PathBuf> = (now..now + 30)
        .map(|s| {
            let p = rec_dir.join(daemon_name(s));
            std::fs::write(&p, &first).unwrap();
            p
        })
        .collect();
    let config = recorder_config(dir.path(), &rec_dir);
    let mut cmd = pipebot(&bus);
    cmd.arg("-c")
        .arg(&config)
        .args(["run", "--only", "recorder"]);
    let mut daemon = Daemon::spawn("recorder", cmd, dir.path());
    std::thread::sleep(Duration::from_millis(1500));
    let status = daemon.stop(Duration::from_secs(10));
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    assert!(status.is_some_and(|s| s.success()), "{}", daemon.stderr());
    for p in &earlier {
        assert_eq!(
            std::fs::read(p).unwrap(),
            first,
            "{} overwritten",
            p.display()
        );
    }
    let new: Vec<PathBuf> = own_files(&rec_dir)
        .into_iter()
        .filter(|p| !earlier.contains(p))
        .collect();
    let [new] = &new[..] else {
        panic!("one new recording expected: {new:?}")
    };
    let name = new.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        earlier
            .iter()
            .any(|p| p.with_extension("").display().to_string() + "-1.mcap"
                == new.display().to_string()),
        "{name} is an earlier name with -1"
    );
    assert!(
        daemon.stderr().contains("recording to a new name instead"),
        "{}",
        daemon.stderr()
    );
    let (n, complete) = rust_read(new);
    assert!(complete && n > 50, "{name}: {n} messages");
}

#[test]
fn run_record_file_again_writes_file_1_and_repairs_the_cut_file() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bench.mcap");
    let recovered = killed_recording(&bus, dir.path(), &file, 1.5);
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = publish_imu(&bus, stop.clone());
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--only", "recorder", "--record"])
        .arg(&file);
    let mut daemon = Daemon::spawn("recorder-again", cmd, dir.path());
    let end = Instant::now() + Duration::from_secs(60);
    while !daemon.stderr().contains("recording cut short repaired") {
        assert!(
            daemon.unexpected_exit().is_none() && Instant::now() < end,
            "no repair: {}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(700));
    let status = daemon.stop(Duration::from_secs(10));
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    assert!(status.is_some_and(|s| s.success()), "{}", daemon.stderr());
    assert_eq!(
        rust_read(&file),
        (recovered, true),
        "repaired, nothing lost"
    );
    let (n, complete) = rust_read(&dir.path().join("bench-1.mcap"));
    assert!(complete && n > 50, "the new recording: {n} messages");
}
