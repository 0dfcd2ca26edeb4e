//! `pipebotd`, the binary the robot's unit starts, on its own: against a virtual MCU over a
//! pty it comes up (READY=1 to a socket standing in for systemd, the link Up in its STATUS,
//! WATCHDOG=1 pets, the IMU streaming on the bus), stops on SIGTERM with STOPPING=1 and exit
//! 0; a bad configuration is one line naming the key, exit 2, before anything starts.

use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pipebot_config::Config;
use pipebot_msgs::topics;
use pipebot_system_tests::TestBus;
use pipebot_vmcu::{SimplePlant, VirtualMcu, VmcuConfig};

const PIPEBOTD: &str = env!("CARGO_BIN_EXE_pipebotd");

#[test]
fn the_daemon_binary_runs_the_robot_against_its_mcu_and_stops_on_sigterm() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let vmcu = VirtualMcu::spawn(
        VmcuConfig::from_config(&config),
        SimplePlant::boxed_from_config(&config),
    )
    .unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut child = Command::new(PIPEBOTD)
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("WATCHDOG_PID")
        .env("WATCHDOG_USEC", "400000")
        .envs(bus.pipebot_env())
        .env("PIPEBOT__LINK__PORT", vmcu.port_path())
        .env("NOTIFY_SOCKET", &sock_path)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    // Up: READY, then a STATUS with the link up, while the IMU samples come on the bus.
    let node = bus.open("pipebotd-test");
    let mut imu = node.subscriber(&topics::IMU).unwrap();
    let (mut notes, mut samples) = (Vec::<String>::new(), 0u64);
    let mut buf = [0u8; 4096];
    let until = Instant::now() + Duration::from_secs(60);
    while Instant::now() < until
        && !(notes.iter().any(|n| n.contains("READY=1"))
            && notes.iter().any(|n| n.contains("STATUS=link Up"))
            && notes.iter().filter(|n| n.contains("WATCHDOG=1")).count() >= 2
            && samples >= 100)
    {
        if let Ok(n) = sock.recv(&mut buf) {
            notes.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        while let Ok(Some(_)) = imu.receive_copy() {
            samples += 1;
        }
    }
    let term = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let stop_until = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Ok(n) = sock.recv(&mut buf) {
            notes.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if Instant::now() > stop_until {
            let _ = child.kill();
            break None;
        }
    };
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        notes.iter().any(|n| n.contains("READY=1")),
        "no READY=1: {notes:?}\n{stderr}"
    );
    assert!(
        notes.iter().any(|n| n.contains("STATUS=link Up")),
        "the link never came up: {notes:?}\n{stderr}"
    );
    assert!(samples >= 100, "{samples} IMU samples on the bus\n{stderr}");
    assert!(
        notes.iter().filter(|n| n.contains("WATCHDOG=1")).count() >= 2,
        "the systemd watchdog was not petted: {notes:?}\n{stderr}"
    );
    assert!(
        notes.iter().any(|n| n.contains("STOPPING=1")),
        "no STOPPING=1: {notes:?}\n{stderr}"
    );
    assert_eq!(status.and_then(|s| s.code()), Some(0), "{stderr}");
}

#[test]
fn a_bad_configuration_is_one_line_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("pipebot.toml");
    std::fs::write(&file, "[imu]\nodr_hz = 7\n").unwrap();
    let out = Command::new(PIPEBOTD)
        .env("PIPEBOT_CONFIG", "")
        .arg("--config")
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains(&format!("{}:2", file.display())) && err.contains("imu.odr_hz"),
        "{err}"
    );
    // An argument of the tools' `run` is a usage error here (clap's exit code 2).
    let out = Command::new(PIPEBOTD).arg("--sim").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn the_readme_row_of_pipebotd_names_options_it_takes() {
    let readme = include_str!("../../../README.md");
    let row = readme
        .lines()
        .find(|l| l.starts_with("| `pipebotd "))
        .expect("a README row for pipebotd");
    let out = Command::new(PIPEBOTD).arg("--help").output().unwrap();
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    let cell = row.split(" | ").next().unwrap();
    let options: Vec<&str> = cell
        .split(|c: char| !(c.is_ascii_lowercase() || c == '-'))
        .filter(|w| w.starts_with("--") && w.len() > 2)
        .collect();
    assert!(options.len() >= 3, "{options:?}");
    for o in options {
        assert!(help.contains(o), "pipebotd --help lacks {o}:\n{help}");
    }
}
