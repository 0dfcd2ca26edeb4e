//! Components in separate processes are as steady as in one: a whole
//! simulated mission with the controller in a process of its own (`pipebot run --only
//! controller`) beside `pipebot run --sim --only mcu,watchdog,navigation,health` on one bus,
//! both real-time scheduled as configured. Judged from the recorded samples:
//! * the mission reaches B and its stops are on their marks;
//! * the motor gate does not interrupt a controller that kept computing (at most
//!   `MAX_UNEXPLAINED` late deliveries in a mission): every drive the gate interrupted
//!   mid-mission (the motor driver's count in each `pipebot/wheels` report) falls
//!   where the controller's commands themselves paused for longer than
//!   `motor.command_timeout_ms` (the simulator's own stalls on a loaded machine, which brake
//!   one process alike), or the watchdog's safety states for longer than
//!   `motor.safety_timeout_ms` (late when both cores are busy, where SCHED_FIFO is refused
//!   to its thread), or the watchdog said disarmed; before the timeout followed the commands'
//!   cross-process latency, the gate braked and released the motors between commands
//!   computed on time, and before the gate held a resumed drive for 100 ms, it did so at each
//!   turn of the catch-up after one stall;
//! * the pipe frame follows the bends: the driver thread's attitude filter is re-based once
//!   per turn the controller completes (`Attitude::frame_turns` counts them, shortly after the
//!   controller's status announces each), and in the straight after each bend the estimate
//!   reads the robot aligned with the pipe (ψ near 0, where the start frame reads 45°–90°);
//! * no topic's stamps go backwards, per publisher.
//!
//! Wall-clock time is only waited on (the processes coming up), never asserted.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use pipebot_config::Config;
use pipebot_lockstep::MissionSummary;
use pipebot_msgs::{
    Attitude, ControllerStatus, Heartbeat, MotorCommand, SafetyState, WheelState, topics,
};
use pipebot_system_tests::procs::{Daemon, strip_ansi};
use pipebot_system_tests::{KeepOnFailure, TestBus};

const SEED: u64 = 3;
const MS: u64 = 1_000_000;

/// Interruptions of the drive that the pauses of the commands and safety states do not
/// explain, at most, in one mission (see where it is asserted).
const MAX_UNEXPLAINED: usize = 4;

/// Turns the default network's mission makes: the 90° bend, the 45° bend, the T-junction
/// taken into its branch and the last 90° bend (the first T is passed straight on).
const TURNS: u16 = 4;

fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        // As a split deployment runs: the driver thread and the controller SCHED_FIFO (where
        // the system refuses it, one warning and normal scheduling: judged the same).
        .env("PIPEBOT__REALTIME__ENABLED", "true");
    cmd
}

/// One recorded sample: its topic's samples keep the recording's order.
struct Recording {
    samples: BTreeMap<String, Vec<serde_json::Value>>,
}

impl Recording {
    fn read(path: &Path) -> Self {
        let buf = std::fs::read(path).expect("the recording exists");
        let mut samples: BTreeMap<String, Vec<serde_json::Value>> = BTreeMap::new();
        for m in mcap::MessageStream::new(&buf).expect("MCAP magic") {
            let m = m.expect("the recording reads to its end");
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON sample");
            samples.entry(m.channel.topic.clone()).or_default().push(v);
        }
        Self { samples }
    }

    fn of<T: serde::de::DeserializeOwned>(&self, topic: &str) -> Vec<T> {
        self.samples
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic} samples recorded"))
            .iter()
            .map(|v| {
                let mut v = v.clone();
                nan_as_huge(&mut v);
                serde_json::from_value(v).expect("sample of the topic's type")
            })
            .collect()
    }
}

/// JSON has no NaN (a battery voltage not yet read is recorded as `null`): read as a huge
/// number, so that any check on such a value fails rather than passes.
fn nan_as_huge(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Null => *v = serde_json::json!(1e300),
        serde_json::Value::Array(a) => a.iter_mut().for_each(nan_as_huge),
        serde_json::Value::Object(o) => o.values_mut().for_each(nan_as_huge),
        _ => {}
    }
}

/// Waits until `daemon` logs `line` (or exits, or `limit` passes).
fn wait_for_log(daemon: &mut Daemon, line: &str, limit: Duration) {
    let end = Instant::now() + limit;
    while !daemon.stderr().contains(line) {
        assert!(
            daemon.exited().is_none(),
            "{} exited: {}",
            daemon.name(),
            daemon.stderr()
        );
        assert!(
            Instant::now() < end,
            "{} did not log {line:?}:\n{}",
            daemon.name(),
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_controller_in_its_own_process_drives_a_whole_mission_without_flapping() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("summary.json");
    let record = dir.path().join("mission.mcap");
    let _keep = KeepOnFailure::new(
        &record,
        None,
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        "split_processes",
    );

    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--only", "controller"]);
    let mut controller = Daemon::spawn("controller", cmd, dir.path());
    wait_for_log(
        &mut controller,
        "all components up",
        Duration::from_secs(60),
    );

    let out = pipebot(&bus)
        .args([
            "run",
            "--sim",
            "--seed",
            &SEED.to_string(),
            "--only",
            "mcu,watchdog,navigation,health",
            "--summary-json",
        ])
        .arg(&json)
        .arg("--record")
        .arg(&record)
        .output()
        .unwrap();
    let sim_log = strip_ansi(&String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(controller.exited().is_none(), "{}", controller.stderr());
    let controller_pid = controller.pid();
    controller.stop(Duration::from_secs(5));
    let controller_log = strip_ansi(&controller.stderr());
    assert!(
        out.status.success(),
        "run --sim failed ({:?}):\n{stdout}\n{sim_log}\n--- controller:\n{controller_log}",
        out.status
    );
    let components: Vec<&str> = sim_log
        .lines()
        .find(|l| l.contains("pipebot starting"))
        .and_then(|l| l.split("components=").nth(1))
        .expect("the start line names the components")
        .split(',')
        .collect();
    assert!(
        components.contains(&"mcu") && !components.contains(&"controller"),
        "the simulator's process runs no controller of its own: {components:?}"
    );

    // The mission reached B, its stops on their marks: 2 cm where the rangefinder fixes the
    // stop (the wall in view), else the estimate's 3σ (odometry over straights whose map
    // lengths are off).
    let summary: MissionSummary =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    eprintln!("{summary:?}");
    assert!(summary.reached_b, "{stdout}");
    assert_eq!(summary.stops.len(), 6, "stops: {:?}", summary.stops);
    for s in &summary.stops {
        let bound = if s.wall_seen {
            0.02
        } else {
            0.02f64.max(3.0 * s.std_m)
        };
        assert!(
            s.position_error_m.abs() <= bound,
            "stop {} is {:+.1} mm off its mark (bound {:.1} mm)",
            s.configuration,
            s.position_error_m * 1e3,
            bound * 1e3
        );
    }

    let rec = Recording::read(&record);

    // The controller ran in the other process: its heartbeats carry that process's id.
    let beats: Vec<Heartbeat> = rec.of(topics::HEARTBEAT.name);
    let pids: Vec<u32> = beats
        .iter()
        .filter(|b| b.component.as_str() == "controller")
        .map(|b| b.pid)
        .collect();
    assert!(!pids.is_empty(), "no heartbeat of the controller recorded");
    assert!(pids.iter().all(|&p| p == controller_pid), "{pids:?}");

    // No topic's stamps go backwards, per publisher.
    for (topic, samples) in &rec.samples {
        let mut last: BTreeMap<u64, u64> = BTreeMap::new();
        for v in samples {
            let h = &v["header"];
            let (source, stamp) = (
                h["source"].as_u64().unwrap(),
                h["stamp_ns"].as_u64().unwrap(),
            );
            if let Some(&before) = last.get(&source) {
                assert!(
                    stamp >= before,
                    "{topic} from source {source:#x} went back {:.3} ms",
                    (before - stamp) as f64 * 1e-6
                );
            }
            last.insert(source, stamp);
        }
    }

    // The motor gate closes only where the commands paused. Every wheel report carries the
    // motor driver's count of interrupted drives, so a brake and the next drive that fall
    // between two reports count too.
    let timeout_ns = (Config::default().motor.command_timeout_ms * 1e6) as u64;
    let wheels: Vec<WheelState> = rec.of(topics::WHEELS.name);
    let commands: Vec<MotorCommand> = rec.of(topics::MOTOR_CMD.name);
    let first_open = wheels
        .iter()
        .position(|w| w.gated == 0)
        .expect("the gate opened");
    // The last report with the gate open: the disarm at B closes it for good after it.
    let last_open = wheels.iter().rposition(|w| w.gated == 0).unwrap();
    let mut interruptions: Vec<u64> = Vec::new();
    for p in wheels[first_open..=last_open].windows(2) {
        let n = p[1]
            .gate_interruptions
            .wrapping_sub(p[0].gate_interruptions);
        assert!(n < 1_000, "the interruption count went back");
        interruptions.extend(std::iter::repeat_n(p[1].header.stamp_ns, n as usize));
    }
    // Pauses of the command stream longer than the timeout, as (last before, first after),
    // and of the watchdog's safety states longer than theirs (where SCHED_FIFO is refused
    // the watchdog is a normal thread, late on a machine with both cores busy, and the gate
    // rightly brakes).
    let safety_timeout_ns = (Config::default().motor.safety_timeout_ms * 1e6) as u64;
    let safety: Vec<SafetyState> = rec.of(topics::SAFETY.name);
    let gaps = |stamps: Vec<u64>, limit: u64| -> Vec<(u64, u64)> {
        stamps
            .windows(2)
            .map(|p| (p[0], p[1]))
            .filter(|(a, b)| b - a > limit)
            .collect()
    };
    let command_pauses = gaps(
        commands.iter().map(|c| c.header.stamp_ns).collect(),
        timeout_ns,
    );
    let safety_pauses = gaps(
        safety.iter().map(|s| s.header.stamp_ns).collect(),
        safety_timeout_ns,
    );
    let mut pauses = command_pauses.clone();
    pauses.extend(&safety_pauses);
    // Mid-mission disarms, as (first, last disarmed safety state): the watchdog's own
    // failsafes (after a stall of its process it may judge the MCU silent for a poll) close
    // the gate rightly.
    let in_mission = wheels[first_open].header.stamp_ns..wheels[last_open].header.stamp_ns;
    let mut disarms: Vec<(u64, u64)> = Vec::new();
    let mut disarm_details = Vec::new();
    let mut was_armed = true;
    for st in safety
        .iter()
        .filter(|s| in_mission.contains(&s.header.stamp_ns))
    {
        let t = st.header.stamp_ns;
        if st.armed == 0 {
            if was_armed {
                disarms.push((t, t));
                disarm_details.push(format!(
                    "{:.3} s {:?}: {}",
                    t as f64 * 1e-9,
                    st.mode.get(),
                    st.detail.as_str()
                ));
            } else if let Some(d) = disarms.last_mut() {
                d.1 = t;
            }
        }
        was_armed = st.armed != 0;
    }
    pauses.extend(&disarms);
    // A wheel report is stamped when its counts were latched and tells the gate's state when
    // it was read: the gate closed after the report before it was read (≥ its stamp − one
    // 5 ms report period) and before this one was (its stamp plus the link's delay, which a
    // stall of the simulator stretches). One pause closes the gate once.
    let mut used = vec![false; pauses.len()];
    let mut unexplained = Vec::new();
    for &c in &interruptions {
        let pause = pauses
            .iter()
            .enumerate()
            .position(|(i, &(a, b))| !used[i] && b > c.saturating_sub(10 * MS) && a < c + 100 * MS);
        match pause {
            Some(i) => used[i] = true,
            None => unexplained.push(c),
        }
    }
    let longest = |p: &[(u64, u64)]| p.iter().map(|(a, b)| b - a).max().unwrap_or(0) as f64 * 1e-6;
    eprintln!(
        "{} wheel reports, {} commands, {} safety states; drives interrupted mid-mission: {} \
         ({} where the commands paused > {} ms or the safety states > {} ms: {} and {} pauses, \
         longest {:.1} and {:.1} ms, or the watchdog disarmed: {} times {:?})",
        wheels.len(),
        commands.len(),
        safety.len(),
        interruptions.len(),
        interruptions.len() - unexplained.len(),
        timeout_ns / MS,
        safety_timeout_ns / MS,
        command_pauses.len(),
        safety_pauses.len(),
        longest(&command_pauses),
        longest(&safety_pauses),
        disarms.len(),
        disarm_details,
    );
    let braking: Vec<&str> = sim_log
        .lines()
        .filter(|l| l.contains("motor: braking"))
        .collect();
    // A command delivered later than the timeout in force while its stamps kept time: on a
    // shared VM without a real-time kernel this happened 0 to 2 times in a mission of 18 000
    // commands (CI-like runs since the log writer got its own thread, both processes
    // SCHED_FIFO); a gate that flaps between commands computed on time does it at every
    // latency spike. More than a handful is a failure.
    assert!(
        unexplained.len() <= MAX_UNEXPLAINED,
        "the gate braked and released the motors {} times while the controller computed its \
         commands and the watchdog its safety states on time (at {:?} s); the driver's \
         braking lines:\n{}",
        unexplained.len(),
        unexplained
            .iter()
            .map(|&c| c as f64 * 1e-9)
            .collect::<Vec<_>>(),
        braking.join("\n")
    );

    // The pipe frame follows the bends.
    let attitude: Vec<Attitude> = rec.of(topics::ATTITUDE.name);
    let status: Vec<ControllerStatus> = rec.of(topics::CONTROLLER_STATUS.name);
    let last_status = status.last().unwrap();
    assert_eq!(last_status.frame_turns, u32::from(TURNS), "turns completed");
    // Each turn re-bases the filter once, in order.
    let mut changes = Vec::new();
    for p in attitude.windows(2) {
        if p[1].frame_turns != p[0].frame_turns {
            assert_eq!(
                p[1].frame_turns,
                p[0].frame_turns + 1,
                "re-based by more than one turn at once"
            );
            changes.push((p[1].header.stamp_ns, p[1].frame_turns));
        }
    }
    assert_eq!(attitude[0].frame_turns, 0);
    assert_eq!(changes.len(), usize::from(TURNS), "re-bases: {changes:?}");
    for &(at, turns) in &changes {
        // The status that announced the turn came first; the re-base follows within a few
        // attitude samples (counted, not timed).
        let announced = status
            .iter()
            .find(|s| s.frame_turns == u32::from(turns))
            .expect("the controller announced the turn")
            .header
            .stamp_ns;
        assert!(
            announced <= at,
            "turn {turns} re-based before it was announced"
        );
        let between = attitude
            .iter()
            .filter(|a| a.header.stamp_ns > announced && a.header.stamp_ns < at)
            .count();
        assert!(
            between <= 40,
            "turn {turns}: re-based {between} samples late"
        );
        // In the straight after the bend (1–3 s on) the estimate is in the new pipe frame.
        let after: Vec<f64> = attitude
            .iter()
            .filter(|a| {
                a.header.stamp_ns > at + 1_000 * MS
                    && a.header.stamp_ns < at + 3_000 * MS
                    && a.valid == 1
            })
            .map(|a| a.psi_rad.to_degrees().abs())
            .collect();
        assert!(after.len() > 100, "turn {turns}: {} estimates", after.len());
        let worst = after.iter().copied().fold(0.0, f64::max);
        assert!(
            worst < 5.0,
            "turn {turns}: ψ up to {worst:.1}° in the straight after the bend"
        );
    }
    assert!(
        !controller_log.contains("panicked"),
        "controller:\n{controller_log}"
    );
}
