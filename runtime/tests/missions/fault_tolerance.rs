//! Only the safety path is critical: a recorder that cannot write (its
//! file on a 2 MiB tmpfs) is retried while `pipebot run --sim` still reaches B, with the alarm
//! on the bus (heartbeat state `Failed`) and in `pipebot top --once`; a critical component
//! that exhausts its restarts brakes the robot (confirmed by the driver thread) before the
//! process exits 1.
//!
//! The recorder test mounts a tmpfs and skips, saying so, where the process may not mount
//! (no CAP_SYS_ADMIN); CI runs as root.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use pipebot_msgs::{ComponentState, Heartbeat, topics};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, strip_ansi};

/// About 40 s of mission (the default network's is 85 s): long enough for the 2 MiB to fill
/// and the recorder to fail twice before B, with the bends the controller steers through.
pub(crate) const NETWORK: &str = r#"
version = 1
name = "recorder fault"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 2.5
inclination_deg = 0.0

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"
dwell_s = 1

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = 1.0

[[segment]]
kind = "bend"
angle_deg = 45
radius_d = 1.5
turn = "right"
dwell_s = 1

[[segment]]
kind = "straight"
length_m = 1.5
inclination_deg = 0.0

[end]
cap_after_m = 0.0
dwell_s = 1
"#;

pub(crate) fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .envs(bus.pipebot_env());
    cmd
}

/// A tmpfs of a few MiB on a temporary directory, unmounted when dropped.
struct SmallDisk(tempfile::TempDir);

impl SmallDisk {
    /// `None` where this process may not mount (no CAP_SYS_ADMIN).
    fn mount(mib: u32) -> Option<Self> {
        Self::mount_with(&format!("size={mib}m"))
    }

    /// A tmpfs mounted with `options`, e.g. `size=2m,ro`.
    fn mount_with(options: &str) -> Option<Self> {
        let dir = tempfile::tempdir().unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", options, "tmpfs"])
            .arg(dir.path())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Self(dir))
    }

    fn path(&self) -> &Path {
        self.0.path()
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(self.0.path()).status();
    }
}

#[test]
fn a_recorder_that_cannot_write_is_an_alarm_and_the_mission_still_reaches_b() {
    let Some(disk) = SmallDisk::mount(2) else {
        eprintln!("skipped: cannot mount a tmpfs here (needs CAP_SYS_ADMIN)");
        return;
    };
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    let network = logs.path().join("network.toml");
    std::fs::write(&network, NETWORK).unwrap();
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--sim", "--network"])
        .arg(&network)
        .arg("--record")
        .arg(disk.path().join("mission.mcap"));
    let mut daemon = Daemon::spawn("run-sim", cmd, logs.path());

    // The alarm on the bus: the supervisor beats for the recorder as Failed, with a failure
    // count that grows as it is retried.
    let watcher = bus.open("watcher");
    let mut beats = watcher.subscriber(&topics::HEARTBEAT).unwrap();
    let mut failed: Vec<Heartbeat> = Vec::new();
    let t0 = Instant::now();
    while failed.is_empty() || failed.last().is_some_and(|h| h.restarts < 2) {
        while let Some(h) = beats.receive_copy().unwrap() {
            if h.component.as_str() == "recorder" && h.state.get() == Some(ComponentState::Failed) {
                failed.push(h);
            }
        }
        if let Some(s) = daemon.unexpected_exit() {
            panic!(
                "the daemon exited ({s}) while its recorder failed:\n{}",
                daemon.stderr()
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no Failed recorder heartbeat with 2 failures within 60 s ({} seen):\n{}",
            failed.len(),
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        failed.windows(2).all(|w| w[0].restarts <= w[1].restarts),
        "{failed:?}"
    );
    eprintln!(
        "the recorder failed twice {:.1} s after the start",
        t0.elapsed().as_secs_f64()
    );

    // The alarm in top, while the mission goes on.
    let top = pipebot(&bus).args(["top", "--once"]).output().unwrap();
    let shown = String::from_utf8_lossy(&top.stdout);
    assert!(
        shown
            .lines()
            .any(|l| l.contains("recorder") && l.contains("Failed") && l.starts_with('!')),
        "top --once shows no recorder alarm:\n{shown}"
    );
    assert!(
        shown.contains("component recorder Failed ("),
        "no recorder line under ALARMS:\n{shown}"
    );

    // The mission reaches B: `run --sim` exits 0 by itself.
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = daemon.exited() {
            break s;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(400),
            "the mission did not end within 400 s:\n{}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let stderr = strip_ansi(&daemon.stderr());
    let stdout = std::fs::read_to_string(logs.path().join("run-sim.stdout")).unwrap_or_default();
    assert!(status.success(), "exit {status}:\n{stdout}\n{stderr}");
    assert!(
        stderr.contains("not critical: the mission goes on"),
        "the recorder's failures are not logged as such:\n{stderr}"
    );
    assert!(!stderr.contains("given up"), "{stderr}");
}

/// `[recorder] enabled = true` (the daemon's own recorder, no `--record`), its directory on a
/// read-only file system, and no MCU: the recorder is retried well beyond
/// `supervisor.max_restarts`, beaten for as Failed, and the daemon keeps running.
#[test]
fn the_configured_recorder_failing_never_stops_the_daemon() {
    let Some(disk) = SmallDisk::mount_with("size=2m,ro") else {
        eprintln!("skipped: cannot mount a tmpfs here (needs CAP_SYS_ADMIN)");
        return;
    };
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT__RECORDER__ENABLED", "true")
        .env("PIPEBOT__RECORDER__DIR", disk.path())
        .env("PIPEBOT__LINK__PORT", logs.path().join("no-such-mcu"))
        .env("PIPEBOT__SUPERVISOR__MAX_RESTARTS", "1")
        .env("PIPEBOT__SUPERVISOR__RETRY_BACKOFF_MAX_MS", "400")
        .arg("run");
    let mut daemon = Daemon::spawn("run", cmd, logs.path());
    let watcher = bus.open("watcher");
    let mut beats = watcher.subscriber(&topics::HEARTBEAT).unwrap();
    let t0 = Instant::now();
    let mut most = 0;
    while most < 5 {
        while let Some(h) = beats.receive_copy().unwrap() {
            if h.component.as_str() == "recorder" && h.state.get() == Some(ComponentState::Failed) {
                most = most.max(h.restarts);
            }
        }
        if let Some(s) = daemon.unexpected_exit() {
            panic!(
                "the daemon exited ({s}) while its recorder failed:\n{}",
                daemon.stderr()
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the recorder was not beaten for as Failed 5 times within 60 s (most {most}):\n{}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(daemon.unexpected_exit().is_none(), "{}", daemon.stderr());
    let status = daemon.stop(Duration::from_secs(10));
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{}",
        daemon.stderr()
    );
}

/// A critical component (navigation, failed by `sim.fault_fail_after_s` mid-mission and at
/// every restart) exhausts `supervisor.max_restarts`: the driver thread holds the brake and
/// confirms a brake frame went out to the (virtual) MCU, and only then does the process exit 1.
#[test]
fn a_critical_component_given_up_brakes_the_robot_before_the_process_exits_1() {
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT__SIM__FAULT_COMPONENT", "navigation")
        .env("PIPEBOT__SIM__FAULT_FAIL_AFTER_S", "12")
        .env("PIPEBOT__SUPERVISOR__MAX_RESTARTS", "1")
        .args(["run", "--sim"]);
    let mut daemon = Daemon::spawn("run-sim", cmd, logs.path());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = daemon.exited() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the daemon did not exit after navigation failed:\n{}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let stderr = strip_ansi(&daemon.stderr());
    assert_eq!(status.code(), Some(1), "{stderr}");
    let at = |needle: &str| {
        stderr
            .find(needle)
            .unwrap_or_else(|| panic!("no {needle:?} in the log:\n{stderr}"))
    };
    let failed = at("test fault: failing (sim.fault_fail_after_s)");
    let given_up = at("critical component failed and is given up after 1 restarts");
    let hold = at("motors: braking and holding the brake (safe stop)");
    let braked = at("safe stop: motors braked");
    let confirmed = at("safe stop: the driver thread braked the motors and holds them braked");
    assert!(
        failed < given_up && given_up < hold && hold < braked && braked < confirmed,
        "out of order:\n{stderr}"
    );
    // The confirmation names the brake frames the motor driver sent after the request.
    let line = stderr[braked..].lines().next().unwrap();
    let sent: u64 = line
        .split("brakes_sent=")
        .nth(1)
        .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no brakes_sent in {line:?}"));
    assert!(sent >= 1, "{line}");
}
