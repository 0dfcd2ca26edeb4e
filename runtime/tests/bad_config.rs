//! Bad configuration from the outside: `pipebot check-config` and `pipebot run` refuse
//! non-integers for integer keys, out-of-range numbers, files that are not small regular
//! files and calibration files that set more than calibration, each with one line and exit
//! code 2; `run` refuses bench-only keys under systemd and warns about them elsewhere.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use pipebot_system_tests::TestBus;

const BIN: &str = env!("CARGO_BIN_EXE_pipebot");

/// `pipebot` on `bus`, with no installed config, no stray overrides and not under systemd
/// (whatever runs the tests).
fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(BIN);
    for (k, _) in std::env::vars_os() {
        if k.to_string_lossy().starts_with("PIPEBOT__") {
            cmd.env_remove(k);
        }
    }
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("INVOCATION_ID")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("JOURNAL_STREAM")
        .env_remove("WATCHDOG_USEC")
        .env("NO_COLOR", "1")
        .envs(bus.pipebot_env());
    cmd
}

/// Runs `cmd` to its end, or kills it after two minutes (a hang: these take milliseconds).
fn output_within(mut cmd: Command) -> Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "still running after 2 minutes (hangs): {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

/// Exit code 2 and exactly the one line `expected` on stderr.
fn assert_refused(out: &Output, expected: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert_eq!(err.trim_end(), expected);
}

fn check_config(bus: &TestBus, file: &Path) -> Output {
    let mut cmd = pipebot(bus);
    cmd.arg("check-config").arg(file);
    output_within(cmd)
}

#[test]
fn integer_keys_refuse_floats_from_the_file_and_the_environment() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("a.toml");
    std::fs::write(&f, "[watchdog]\nmax_attempts = 2.7\n").unwrap();
    assert_refused(
        &check_config(&bus, &f),
        &format!(
            "pipebot: {}:2:1: watchdog.max_attempts: wrong type: expected an integer (0 to 100), found \
             2.7",
            f.display()
        ),
    );
    for sub in [&["check-config"][..], &["run", "--sim"]] {
        let mut cmd = pipebot(&bus);
        cmd.args(sub).env("PIPEBOT__WATCHDOG__MAX_ATTEMPTS", "nan");
        assert_refused(
            &output_within(cmd),
            "pipebot: environment variable PIPEBOT__WATCHDOG__MAX_ATTEMPTS: \
             watchdog.max_attempts: wrong type: expected an integer (0 to 100), found \"nan\"",
        );
    }
    let mut cmd = pipebot(&bus);
    cmd.arg("check-config")
        .env("PIPEBOT__SIM__SEED", "18446744073709551615");
    assert_refused(
        &output_within(cmd),
        "pipebot: environment variable PIPEBOT__SIM__SEED: sim.seed: wrong type: expected an \
         integer (0 to 9223372036854775807), found \"18446744073709551615\"",
    );
}

#[test]
fn float_keys_refuse_values_outside_their_documented_range() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("a.toml");
    std::fs::write(&f, "[attitude]\nkp = 1e308\n").unwrap();
    assert_refused(
        &check_config(&bus, &f),
        &format!(
            "pipebot: {}:2:1: attitude.kp: 1e308 rad/s is out of range, expected 0 to 50 rad/s",
            f.display()
        ),
    );
    for (var, value, expected) in [
        (
            "PIPEBOT__SIM__INERTIA_ERROR_FRACTION",
            "nan",
            "sim.inertia_error_fraction: NaN is out of range, expected -0.5 to 1",
        ),
        (
            "PIPEBOT__SIM__ACTUATION_DELAY_S",
            "-inf",
            "sim.actuation_delay_s: -inf s is out of range, expected 0 to 1 s",
        ),
        (
            "PIPEBOT__SIM__FAULT_HANG_CONTROL_AFTER_S",
            "-1",
            "sim.fault_hang_control_after_s: -1 s is out of range, expected 0 to 86400 s",
        ),
    ] {
        let mut cmd = pipebot(&bus);
        cmd.args(["run", "--sim"]).env(var, value);
        assert_refused(
            &output_within(cmd),
            &format!("pipebot: environment variable {var}: {expected}"),
        );
    }
}

#[test]
fn config_files_that_are_not_small_regular_files_are_refused_without_reading() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("fifo.toml");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    assert_refused(
        &check_config(&bus, &fifo),
        &format!(
            "pipebot: {}: cannot read config file: not a regular file (a FIFO); expected a TOML file",
            fifo.display()
        ),
    );
    assert_refused(
        &check_config(&bus, Path::new("/dev/zero")),
        "pipebot: /dev/zero: cannot read config file: not a regular file (a character device); \
         expected a TOML file",
    );
    // A 1 GB sparse file, under a 512 MiB address-space limit: refused from its size (it
    // used to be read whole, 2.1 GB resident, before its syntax error).
    let big = dir.path().join("big.toml");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(1 << 30)
        .unwrap();
    let mut cmd = Command::new("sh");
    cmd.arg("-c")
        .arg("ulimit -v 524288 && exec \"$0\" check-config \"$1\"")
        .arg(BIN)
        .arg(&big);
    let probe = pipebot(&bus);
    for (k, v) in probe.get_envs() {
        match v {
            Some(v) => cmd.env(k, v),
            None => cmd.env_remove(k),
        };
    }
    assert_refused(
        &output_within(cmd),
        &format!(
            "pipebot: {}: cannot read config file: 1073741824 bytes is larger than the 1048576 \
             bytes (1 MiB) a config file may have",
            big.display()
        ),
    );
}

#[test]
fn the_calibration_file_may_set_only_calibration_keys() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let main = dir.path().join("pipebot.toml");
    std::fs::write(&main, "[calibration]\nfile = \"cal.toml\"\n").unwrap();
    let cal = dir.path().join("cal.toml");
    std::fs::write(
        &cal,
        "[motor]\npolarity = [1, -1, 1]\narm_without_watchdog = true\n",
    )
    .unwrap();
    for sub in [&["check-config"][..], &["run", "--sim"]] {
        let mut cmd = pipebot(&bus);
        cmd.arg("--config").arg(&main).args(sub);
        assert_refused(
            &output_within(cmd),
            &format!(
                "pipebot: {}:3:1: motor.arm_without_watchdog: not a calibration key: the \
                 calibration file may set only imu.mounting_rpy_deg, motor.encoder_polarity, \
                 motor.polarity, motor.wiring_fault (the rest belongs in the config file)",
                cal.display()
            ),
        );
    }
}

#[test]
fn bench_only_keys_are_refused_under_systemd() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let main = dir.path().join("pipebot.toml");
    std::fs::write(&main, "[motor]\narm_without_watchdog = true\n").unwrap();
    let sock = dir.path().join("notify.sock");
    let _listener = std::os::unix::net::UnixDatagram::bind(&sock).unwrap();
    for (var, value) in [
        ("INVOCATION_ID", "0123456789abcdef0123456789abcdef"),
        ("NOTIFY_SOCKET", sock.to_str().unwrap()),
    ] {
        let mut cmd = pipebot(&bus);
        cmd.arg("--config")
            .arg(&main)
            .args(["run", "--sim"])
            .env(var, value);
        assert_refused(
            &output_within(cmd),
            &format!(
                "pipebot: {}:2:1: motor.arm_without_watchdog: bench-only key set to true, \
                 refused under systemd ({var} is set): the motors arm with no watchdog on \
                 pipebot/safety, so a dead watchdog is not caught; remove it from that layer \
                 for a robot in a pipe",
                main.display()
            ),
        );
    }
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--sim"])
        .env("PIPEBOT__WATCHDOG__MANUAL", "true")
        .env("INVOCATION_ID", "0123456789abcdef0123456789abcdef");
    assert_refused(
        &output_within(cmd),
        "pipebot: environment variable PIPEBOT__WATCHDOG__MANUAL: watchdog.manual: bench-only \
         key set to true, refused under systemd (INVOCATION_ID is set): the motors are armed \
         with no mission active; remove it from that layer for a robot in a pipe",
    );
}

#[test]
fn bench_only_keys_are_warned_about_at_start_outside_systemd() {
    let bus = TestBus::new();
    let mut child = pipebot(&bus)
        .args(["run", "--sim"])
        .env("PIPEBOT__MOTOR__ARM_WITHOUT_WATCHDOG", "true")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut lines = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(120);
    while !lines
        .iter()
        .any(|l: &String| l.contains("all components up"))
    {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(l) => lines.push(l),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) if Instant::now() < deadline => {}
            Err(_) => break,
        }
    }
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let status = child.wait().unwrap();
    let all = lines.join("\n");
    assert!(
        lines.iter().any(|l| l.contains("all components up")),
        "never came up ({status}):\n{all}"
    );
    let warn = lines
        .iter()
        .position(|l| {
            l.contains("WARN")
                && l.contains(
                    "BENCH-ONLY KEY environment variable PIPEBOT__MOTOR__ARM_WITHOUT_WATCHDOG: \
                     motor.arm_without_watchdog = true",
                )
        })
        .unwrap_or_else(|| panic!("no WARN line naming the key and its layer:\n{all}"));
    let up = lines
        .iter()
        .position(|l| l.contains("all components up"))
        .unwrap();
    assert!(warn < up, "the warning comes at start:\n{all}");
}

/// `check-config` says which bench-only keys are on, from which layer, before `run` would
/// warn about (or refuse) them; the configuration is still printed, exit 0.
#[test]
fn check_config_names_the_bench_only_keys_that_are_on() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("bench.toml");
    std::fs::write(&f, "[watchdog]\nmanual = true\n").unwrap();
    let out = check_config(&bus, &f);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].starts_with(&format!(
            "pipebot: warning: BENCH-ONLY KEY {}:2:1: watchdog.manual = true: ",
            f.display()
        )),
        "{err}"
    );
    // Without it, nothing is said.
    std::fs::write(&f, "[watchdog]\nmanual = false\n").unwrap();
    let out = check_config(&bus, &f);
    assert_eq!(out.status.code(), Some(0));
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The live view's address and topics are refused before anything starts, naming the key and
/// where it was set: `run --foxglove` with a host name for an address, and a file naming a
/// topic pipebot does not have.
#[test]
fn a_bad_foxglove_address_or_topic_is_refused_naming_the_key() {
    let bus = TestBus::new();
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--sim", "--foxglove"])
        .env("PIPEBOT__FOXGLOVE__ADDRESS", "robot.local:8765");
    assert_refused(
        &output_within(cmd),
        "pipebot: environment variable PIPEBOT__FOXGLOVE__ADDRESS: foxglove.address: \
         \"robot.local:8765\" is not an IP address and port: expected e.g. \"127.0.0.1:8765\", \
         \"0.0.0.0:8765\" or \"[::1]:8765\"",
    );
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("a.toml");
    std::fs::write(
        &f,
        "[foxglove]\nenabled = true\ntopics = [\"pipebot/imu\", \"pipebot/nope\"]\n",
    )
    .unwrap();
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--sim"]).env("PIPEBOT_CONFIG", &f);
    let out = output_within(cmd);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.trim_end()
            .starts_with("pipebot: foxglove.topics[1]: unknown topic \"pipebot/nope\"; pipebot topics: pipebot/imu,"),
        "{err}"
    );
}
