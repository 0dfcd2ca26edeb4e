//! Nothing but the daemon moves the robot: a process that is not the daemon publishing
//! `pipebot/nav`, `pipebot/motor/cmd` or `pipebot/safety` moves no wheel, and its samples are
//! counted as refused. Each case runs the daemon's real driver thread against the virtual MCU
//! (the rig) with the foreign publisher in another process, then shows the same samples from
//! the daemon's side do move the wheels, so a filter that let everything through, or nothing,
//! fails. What reached the motors is read from the virtual MCU's own log of motor frames.

use std::io::{BufRead, BufReader};
use std::process::{Child, Stdio};
use std::time::Duration;

use pipebot_bus::Bus;
use pipebot_config::Config;
use pipebot_msgs::{
    MotorCommand, MotorMode, NavCommand, Phase, SafetyMode, SafetyState, source, topics,
};
use pipebot_system_tests::hil::{Rig, RigOptions};
use pipebot_system_tests::{TestBus, child_bus_options, child_role, reexec};
use pipebot_vmcu::MotorSource;

const IN: f64 = 0.0254;

/// Child role: publish what the role names until stdin closes (a dozen lines of Python would
/// do the same; a re-executed test binary is simpler to ship). With `PIPEBOT_TEST_MARK=1` the
/// child first holds a daemon mark, as a `pipebot run --only …` process does.
fn foreign_publisher(role: &str) {
    let opts = child_bus_options("intruder").unwrap();
    let _mark = (std::env::var("PIPEBOT_TEST_MARK").as_deref() == Ok("1"))
        .then(|| pipebot_bus::daemon::DaemonMark::hold(&opts).unwrap());
    let bus = Bus::open(&opts).unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::stdin().read_line(&mut line);
        let _ = tx.send(());
    });
    let mut nav = bus
        .publisher(&topics::NAV, source::id(source::NAVIGATOR, 0))
        .ok();
    let mut cmd = (role == "motor-cmd").then(|| {
        bus.publisher(&topics::MOTOR_CMD, source::id(source::CONTROLLER, 0))
            .unwrap()
    });
    let mut safety = (role == "safety").then(|| {
        bus.publisher(&topics::SAFETY, source::id(source::WATCHDOG, 0))
            .unwrap()
    });
    if role != "nav" {
        nav = None;
    }
    println!("READY");
    loop {
        let now = pipebot_bus::monotonic_ns();
        if let Some(p) = nav.as_mut() {
            let mut n = track(0.3);
            n.header.stamp_ns = now;
            p.publish(n).unwrap();
        }
        if let Some(p) = cmd.as_mut() {
            p.publish(drive(now)).unwrap();
        }
        if let Some(p) = safety.as_mut() {
            p.publish(armed(now)).unwrap();
        }
        if rx.recv_timeout(Duration::from_millis(5)).is_ok() {
            return;
        }
    }
}

fn track(speed: f64) -> NavCommand {
    let mut n = NavCommand {
        speed_m_s: speed,
        hold_arc_length_m: f64::NAN,
        diameter_m: 14.0 * IN,
        config_index: u32::MAX,
        ..NavCommand::default()
    };
    n.phase = Phase::Track.into();
    n
}

fn drive(now: u64) -> MotorCommand {
    let mut c = MotorCommand {
        volts: [6.0; 3],
        modes: [MotorMode::Drive.into(); 3],
        phase: Phase::Track.into(),
        ..Default::default()
    };
    c.header.stamp_ns = now;
    c
}

fn armed(now: u64) -> SafetyState {
    let mut s = SafetyState {
        armed: 1,
        mode: SafetyMode::Normal.into(),
        ..Default::default()
    };
    s.header.stamp_ns = now;
    s
}

/// Starts the child of `test` in `role` and waits until it publishes.
fn spawn_child(test: &str, role: &str, bus: &TestBus, mark: bool) -> Child {
    let mut child = reexec(test, role, bus)
        .env("PIPEBOT_TEST_MARK", if mark { "1" } else { "0" })
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        assert!(
            out.read_line(&mut line).unwrap() > 0,
            "child ended before READY"
        );
        if line.trim_end().ends_with("READY") {
            break;
        }
    }
    // The child's test harness reports on stdout when it ends: keep the pipe open.
    std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
    child
}

fn stop_child(mut child: Child) {
    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
}

/// Motor frames the MCU received from the host that drive a wheel (not brake, not zero).
fn drive_frames(rig: &Rig) -> usize {
    rig.vmcu
        .motor_log()
        .iter()
        .filter(|e| {
            matches!(e.source, MotorSource::Host { .. })
                && e.outputs
                    .iter()
                    .any(|o| o.mode == pipebot_wire::MotorMode::Drive && o.duty != 0)
        })
        .count()
}

/// The largest wheel speed the encoders reported while collected, rad/s.
fn fastest_wheel(rig: &Rig) -> f32 {
    rig.wheels
        .iter()
        .flat_map(|w| w.speed_rad_s)
        .fold(0.0f32, |m, s| m.max(s.abs()))
}

/// Runs `rig` for `d` from a clean log and asserts that no wheel moved and that at least 50
/// samples were refused meanwhile (`what`: the intruder).
fn assert_still_while_refused(rig: &mut Rig, d: Duration, what: &str) {
    let before = rig.node.refused_foreign();
    rig.clear();
    rig.vmcu.clear_logs();
    rig.run_for(d);
    let refused = rig.node.refused_foreign() - before;
    assert_eq!(drive_frames(rig), 0, "a foreign {what} drove the wheels");
    let fastest = fastest_wheel(rig);
    assert!(fastest < 0.2, "wheels turned: {fastest} rad/s");
    assert!(
        refused >= 50,
        "{refused} refused samples of the foreign {what}"
    );
}

/// Runs `rig` for `d` beside a marked daemon child of `test` in `role`, and asserts that its
/// samples drove the wheels (the filter takes the daemon's own processes).
fn assert_a_daemon_process_moves_the_wheels(rig: &mut Rig, test: &str, role: &str, bus: &TestBus) {
    let child = spawn_child(test, role, bus, true);
    rig.clear();
    rig.vmcu.clear_logs();
    rig.run_for(Duration::from_millis(800));
    stop_child(child);
    assert!(
        drive_frames(rig) > 0,
        "a daemon process's {role} was refused"
    );
    let fastest = fastest_wheel(rig);
    assert!(fastest > 2.0, "{fastest} rad/s");
}

fn rig_with_controller(bus: &TestBus) -> Rig {
    use pipebot_plant::{PhysicalPlantParams, PlantNoise};
    let mut opts = RigOptions::new(Config::default());
    let mut plant = PhysicalPlantParams::straight(30.0, 14.0 * IN, 0.0, 0.0);
    plant.noise = Some(PlantNoise::bmi160(3));
    opts.physical = Some(plant);
    opts.controller = Some(pipebot_controller::StartPipe {
        diameter_m: 14.0 * IN,
        inclination_rad: 0.0,
    });
    let mut rig = Rig::start(bus, opts);
    rig.armed = true;
    rig.wait_streaming();
    rig.run_until("a valid attitude", Duration::from_secs(20), |r| {
        r.attitude.last().is_some_and(|a| a.valid == 1)
    });
    rig
}

#[test]
fn a_foreign_navigator_moves_no_wheel_and_is_counted() {
    const NAME: &str = "a_foreign_navigator_moves_no_wheel_and_is_counted";
    if let Some(role) = child_role() {
        return foreign_publisher(&role);
    }
    let bus = TestBus::new();
    let mut rig = rig_with_controller(&bus);
    let child = spawn_child(NAME, "nav", &bus, false);
    rig.run_for(Duration::from_millis(200));
    // Armed by the test's watchdog, a foreign Track at 0.3 m/s for 1.5 s.
    assert_still_while_refused(&mut rig, Duration::from_millis(1500), "navigator");
    stop_child(child);
    assert!(
        rig.status.iter().all(|s| s.phase != Phase::Track.into()),
        "the controller took the foreign command"
    );

    // The same command from the daemon's side moves the robot: the test has teeth.
    rig.clear();
    rig.nav = Some(track(0.3));
    rig.run_until("the controller tracking", Duration::from_secs(10), |r| {
        r.status
            .last()
            .is_some_and(|s| s.phase == Phase::Track.into())
    });
    rig.run_for(Duration::from_millis(800));
    assert!(drive_frames(&rig) > 0);
    assert!(fastest_wheel(&rig) > 2.0, "{} rad/s", fastest_wheel(&rig));
}

#[test]
fn a_foreign_controller_moves_no_wheel_and_is_counted() {
    const NAME: &str = "a_foreign_controller_moves_no_wheel_and_is_counted";
    if let Some(role) = child_role() {
        return foreign_publisher(&role);
    }
    let bus = TestBus::new();
    // The foreign process holds pipebot/motor/cmd (exclusive) before the driver thread starts.
    let child = spawn_child(NAME, "motor-cmd", &bus, false);
    let mut opts = RigOptions::new(Config::default());
    opts.publish_commands = false;
    let mut rig = Rig::start(&bus, opts);
    rig.armed = true;
    rig.wait_streaming();
    assert_still_while_refused(&mut rig, Duration::from_millis(1000), "controller");
    stop_child(child);
    // The same commands from a daemon process (a `pipebot run --only controller` holds a
    // daemon mark and runs the same program) are taken.
    assert_a_daemon_process_moves_the_wheels(&mut rig, NAME, "motor-cmd", &bus);
}

#[test]
fn a_foreign_watchdog_arms_nothing_and_is_counted() {
    const NAME: &str = "a_foreign_watchdog_arms_nothing_and_is_counted";
    if let Some(role) = child_role() {
        return foreign_publisher(&role);
    }
    let bus = TestBus::new();
    // The foreign process holds pipebot/safety (exclusive) and says "armed" every 5 ms.
    let child = spawn_child(NAME, "safety", &bus, false);
    let mut opts = RigOptions::new(Config::default());
    opts.publish_safety = false;
    let mut rig = Rig::start(&bus, opts);
    rig.wait_streaming();
    rig.command = Some([6.0; 3]);
    assert_still_while_refused(&mut rig, Duration::from_millis(1000), "watchdog");
    stop_child(child);
    assert!(
        rig.wheels.iter().all(|w| w.gated == 1),
        "the motor driver's gate opened"
    );
    // A daemon process's watchdog (holding a daemon mark, the same program) does arm them.
    assert_a_daemon_process_moves_the_wheels(&mut rig, NAME, "safety", &bus);
}

/// The case through the whole daemon: `pipebot run --sim`, the mission paused by the
/// operator, and a foreign process publishing Track at 0.3 m/s on `pipebot/nav` for 3 s. The
/// robot holds (its wheels and its pose do not move off), the mission stays Paused, and the
/// watchdog names the intruder on `pipebot/safety` while keeping the motors armed for the
/// stabiliser.
#[test]
fn a_foreign_navigator_does_not_move_a_paused_mission_of_the_daemon() {
    const NAME: &str = "a_foreign_navigator_does_not_move_a_paused_mission_of_the_daemon";
    if let Some(role) = child_role() {
        return foreign_publisher(&role);
    }
    use pipebot_msgs::{MissionState, MissionStatus, PoseEstimate, SAFETY_FLAG_FOREIGN_PUBLISHER};
    use pipebot_system_tests::procs::{Daemon, pipebot_bin};
    use std::process::Command;
    use std::time::Instant;

    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(pipebot_bin());
    cmd.args(["run", "--sim", "--seed", "1"])
        .env("PIPEBOT_CONFIG", "")
        .env("NO_COLOR", "1")
        .envs(bus.pipebot_env());
    let mut daemon = Daemon::spawn("daemon", cmd, dir.path());
    let me = bus.open("observer");
    let mut status = me.subscriber(&topics::MISSION_STATUS).unwrap();
    let mut safety = me.subscriber(&topics::SAFETY).unwrap();
    let mut pose = me.subscriber(&topics::POSE).unwrap();
    let mut wheels = me.subscriber(&topics::WHEELS).unwrap();
    let mut last_status: Option<MissionStatus> = None;
    let mut last_pose: Option<PoseEstimate> = None;
    let mut drain = |status: &mut pipebot_bus::Subscriber<MissionStatus>,
                     pose: &mut pipebot_bus::Subscriber<PoseEstimate>| {
        while let Some(s) = status.receive_copy().unwrap() {
            last_status = Some(s);
        }
        while let Some(p) = pose.receive_copy().unwrap() {
            last_pose = Some(p);
        }
        (last_status, last_pose)
    };
    // Travelling along the first straight, past 0.3 m.
    let limit = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(
            Instant::now() < limit,
            "the mission never travelled:\n{}",
            daemon.stderr()
        );
        assert!(daemon.unexpected_exit().is_none(), "{}", daemon.stderr());
        let (s, p) = drain(&mut status, &mut pose);
        if s.is_some_and(|s| s.state.get() == Some(MissionState::Travelling))
            && p.is_some_and(|p| p.arc_length_m > 0.3)
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = Command::new(pipebot_bin())
        .args(["mission", "pause"])
        .env("PIPEBOT_CONFIG", "")
        .envs(bus.pipebot_env())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Held: Paused, and the hold settled (1 s).
    let limit = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(Instant::now() < limit, "never paused:\n{}", daemon.stderr());
        let (s, _) = drain(&mut status, &mut pose);
        if s.is_some_and(|s| s.state.get() == Some(MissionState::Paused)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(1));
    let (_, before) = drain(&mut status, &mut pose);
    let before = before.unwrap().arc_length_m;
    while wheels.receive().unwrap().is_some() {}
    while safety.receive().unwrap().is_some() {}

    let child = spawn_child(NAME, "nav", &bus, false);
    let child_pid = child.id();
    let t0 = pipebot_bus::monotonic_ns();
    let mut flagged: Option<SafetyState> = None;
    let mut speeds = Vec::new();
    while pipebot_bus::monotonic_ns() - t0 < 3_000_000_000 {
        while let Some(w) = wheels.receive_copy().unwrap() {
            speeds.push(w.speed_rad_s);
        }
        while let Some(s) = safety.receive_copy().unwrap() {
            if s.flags & SAFETY_FLAG_FOREIGN_PUBLISHER != 0 && flagged.is_none() {
                flagged = Some(s);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    stop_child(child);
    let (s, after) = drain(&mut status, &mut pose);
    let after = after.unwrap().arc_length_m;
    let stderr = daemon.stderr();
    daemon.stop(Duration::from_secs(10));

    assert_eq!(
        s.unwrap().state.get(),
        Some(MissionState::Paused),
        "{stderr}"
    );
    assert!(
        (after - before).abs() < 0.02,
        "the paused robot moved {:.3} m while a foreign process published Track",
        after - before
    );
    // Travel at 0.3 m/s turns the wheels at 6 rad/s together; holding stabilised, the
    // stabiliser turns them against each other (up to about 1 rad/s each) but not together.
    let fastest = speeds
        .iter()
        .map(|w| (w[0] + w[1] + w[2]) / 3.0)
        .fold(0.0f32, |m, s| m.max(s.abs()));
    assert!(speeds.len() > 100, "{} wheel reports", speeds.len());
    assert!(
        fastest < 1.0,
        "the wheels turned together at {fastest} rad/s"
    );
    let flagged = flagged.expect("the watchdog never flagged the foreign publisher");
    assert_eq!(flagged.armed, 1, "the hold needs the stabiliser");
    assert!(
        flagged.detail.as_str().contains(&child_pid.to_string()),
        "detail {:?} does not name pid {child_pid}",
        flagged.detail.as_str()
    );
    assert!(
        stderr.contains("refused samples of a publisher that is not the daemon"),
        "the refusals were not counted in the log:\n{stderr}"
    );
}
