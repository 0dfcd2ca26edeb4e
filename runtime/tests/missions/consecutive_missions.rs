//! Consecutive missions on one running daemon in real time (two, 60 s; ten with
//! `PIPEBOT_CONSECUTIVE_MISSIONS=10`, about 5 min, beyond CI's budget), the virtual MCU
//! restarted between them so that the robot starts again at A, as a robot reinserted for its next
//! inspection: `pipebot sim` (the MCU, behind a symlink as udev names the real one) and
//! `pipebot run` apart, the missions started with `pipebot mission start`. The first mission's
//! bends turn the driver thread's pipe frame; the MCU restart makes the attitude filter
//! re-align, its yaw back to 0. Before the re-base at a new mission id the second mission
//! started with ψ reading the first one's bends (here 90° − 45°) and failed; every one must
//! reach B.
//!
//! Nothing is judged on the wall clock's durations: only the missions' outcomes and the
//! daemon's own counts.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use pipebot_msgs::{MissionState, MissionStatus, topics};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::Daemon;

/// About 25 s of mission: a left 90° bend, a right 45° bend, B.
const NETWORK: &str = r#"
version = 1
name = "two bends"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 1.2
inclination_deg = 0.0

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"
dwell_s = 1

[[segment]]
kind = "straight"
length_m = 1.0
inclination_deg = 0.0

[[segment]]
kind = "bend"
angle_deg = 45
radius_d = 1.5
turn = "right"
dwell_s = 1

[[segment]]
kind = "straight"
length_m = 0.8
inclination_deg = 0.0

[end]
cap_after_m = 0.0
dwell_s = 1
"#;

/// Longest one mission may take before the test gives up on it (a loaded host runs slower;
/// this only ends a hung test).
const MISSION_LIMIT: Duration = Duration::from_secs(150);

fn pipebot(bus: &TestBus) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    c.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env());
    c
}

fn virtual_mcu(bus: &TestBus, network: &Path, link: &Path, dir: &Path, n: u32) -> Daemon {
    let _ = std::fs::remove_file(link);
    let mut cmd = pipebot(bus);
    cmd.args(["sim", "--network"])
        .arg(network)
        .arg("--link")
        .arg(link);
    let d = Daemon::spawn(&format!("sim-{n}"), cmd, dir);
    let end = Instant::now() + Duration::from_secs(20);
    while std::fs::symlink_metadata(link).is_err() {
        assert!(Instant::now() < end, "the virtual MCU made no link");
        std::thread::sleep(Duration::from_millis(20));
    }
    d
}

/// Waits for mission `id` to end; its last status.
fn wait_for_end(
    sub: &mut pipebot_bus::Subscriber<MissionStatus>,
    id: u32,
    daemon: &mut Daemon,
) -> MissionStatus {
    let end = Instant::now() + MISSION_LIMIT;
    let mut last = None;
    while Instant::now() < end {
        while let Some(st) = sub.receive_copy().expect("mission status") {
            if st.mission_id == id {
                last = Some(st);
            }
        }
        if let Some(st) = last
            && matches!(
                st.state.get(),
                Some(
                    MissionState::Completed
                        | MissionState::Failed
                        | MissionState::Aborted
                        | MissionState::Returned
                )
            )
        {
            return st;
        }
        assert!(
            daemon.unexpected_exit().is_none(),
            "the daemon exited:\n{}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!(
        "mission {id} did not end within {MISSION_LIMIT:?}: last {last:?}\n{}",
        daemon.stderr()
    );
}

/// How many missions: `PIPEBOT_CONSECUTIVE_MISSIONS` (2 to 100), else 2 (the second one is
/// the one a frame carried over fails; a third took CI 30 s and judged nothing new).
fn missions() -> u32 {
    std::env::var("PIPEBOT_CONSECUTIVE_MISSIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|n| (2..=100).contains(n))
        .unwrap_or(2)
}

#[test]
fn consecutive_missions_on_one_daemon_with_the_mcu_restarted_between_them_reach_b() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let network = dir.path().join("network.toml");
    std::fs::write(&network, NETWORK).unwrap();
    let link = dir.path().join("mcu");
    let mut sim = virtual_mcu(&bus, &network, &link, dir.path(), 1);
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT__LINK__PORT", &link).arg("run");
    let mut daemon = Daemon::spawn("daemon", cmd, dir.path());
    let test_bus = bus.open("consecutive-test");
    let mut status = test_bus
        .subscriber(&topics::MISSION_STATUS)
        .expect("mission status subscriber");

    for id in 1..=missions() {
        if id > 1 {
            // The robot is taken out and reinserted at A: a fresh virtual MCU and plant.
            sim.stop(Duration::from_secs(5));
            // Out of the pipe for a while: longer than the attitude filter's re-alignment gap
            // (`realign_gap_s`, 1 s), as any real reinsertion is.
            std::thread::sleep(Duration::from_secs(3));
            sim = virtual_mcu(&bus, &network, &link, dir.path(), id);
        }
        // The daemon checks the route and answers once the localizer is set up; the
        // navigator waits for the attitude and the watchdog before moving off.
        let out = pipebot(&bus)
            .args(["mission", "start", "--timeout", "60"])
            .arg(&network)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "mission {id} start refused: {}{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
            daemon.stderr()
        );
        let end = wait_for_end(&mut status, id, &mut daemon);
        assert_eq!(
            end.state.get(),
            Some(MissionState::Completed),
            "mission {id}: {}\n{}",
            end.detail.as_str(),
            daemon.stderr()
        );
        eprintln!(
            "mission {id}: {:?} after {:.1} s: {}",
            end.state.get(),
            end.elapsed_s,
            end.detail.as_str()
        );
    }
    daemon.stop(Duration::from_secs(10));
    sim.stop(Duration::from_secs(5));
}
