//! `[realtime]` both ways, on a running daemon (`pipebot run --sim` on an isolated bus):
//! where permitted (root here, or a unit's LimitRTPRIO) the threads run SCHED_FIFO at their
//! class's priority on their CPUs and the memory is locked, as /proc shows; where refused
//! (RLIMIT_RTPRIO 0, a small RLIMIT_MEMLOCK, no CAP_SYS_NICE or CAP_IPC_LOCK) exactly one
//! warning per kind names the refusal and how to allow it, and the daemon runs normally.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, strip_ansi};

const BIN: &str = env!("CARGO_BIN_EXE_pipebot");

/// One thread of a process as /proc shows it.
#[derive(Debug)]
struct Task {
    policy: u32,
    rt_priority: u32,
    cpus: String,
}

/// The threads of `pid` by name (the last of a name wins; component names are unique).
fn tasks(pid: u32) -> BTreeMap<String, Task> {
    let mut out = BTreeMap::new();
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for t in dir.flatten() {
        let p = t.path();
        let (Ok(comm), Ok(stat), Ok(status)) = (
            std::fs::read_to_string(p.join("comm")),
            std::fs::read_to_string(p.join("stat")),
            std::fs::read_to_string(p.join("status")),
        ) else {
            continue;
        };
        // Fields after "pid (comm) ": state is field 3, rt_priority 40, policy 41.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        let f: Vec<&str> = rest.split(' ').collect();
        let cpus = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap_or("")
            .trim()
            .to_owned();
        out.insert(
            comm.trim().to_owned(),
            Task {
                rt_priority: f[37].parse().unwrap(),
                policy: f[38].parse().unwrap(),
                cpus,
            },
        );
    }
    out
}

const SCHED_OTHER: u32 = 0;
const SCHED_FIFO: u32 = 1;

fn write_config(dir: &Path, cpu: usize) -> std::path::PathBuf {
    let path = dir.join("realtime.toml");
    std::fs::write(
        &path,
        format!(
            "[realtime]\nenabled = true\ndriver_priority = 30\ncontroller_priority = 20\n\
             watchdog_priority = 15\nother_priority = 10\n\
             driver_cpus = [{cpu}]\nlock_memory = true\nprefault_stack_kib = 128\n"
        ),
    )
    .unwrap();
    path
}

/// The CPU the driver thread is pinned to: the last one (0 on a single core).
fn last_cpu() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from) - 1
}

fn daemon(bus: &TestBus, config: &Path, wrapper: &[&str], log_dir: &Path) -> Daemon {
    let mut cmd = match wrapper.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(BIN);
            c
        }
        None => Command::new(BIN),
    };
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .envs(bus.pipebot_env())
        .arg("--config")
        .arg(config)
        .args(["run", "--sim"]);
    Daemon::spawn("pipebot", cmd, log_dir)
}

/// Waits (on the daemon's own log, not a clock margin) until `needle` appears.
fn wait_for(d: &mut Daemon, needle: &str) -> String {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let err = strip_ansi(&d.stderr());
        if err.contains(needle) {
            return err;
        }
        if let Some(s) = d.exited() {
            panic!("daemon exited ({s}) before {needle:?}:\n{err}");
        }
        assert!(Instant::now() < until, "no {needle:?} in 30 s:\n{err}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn tool_works(cmd: &[&str]) -> bool {
    Command::new(cmd[0])
        .args(&cmd[1..])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn permitted_threads_run_sched_fifo_at_their_priorities_with_memory_locked() {
    if !tool_works(&["chrt", "-f", "1", "true"]) {
        eprintln!(
            "SKIPPED: SCHED_FIFO is not permitted to this test process (no CAP_SYS_NICE and \
             RLIMIT_RTPRIO 0); the refused case is tested below"
        );
        return;
    }
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let cpu = last_cpu();
    let config = write_config(dir.path(), cpu);
    let mut d = daemon(&bus, &config, &[], dir.path());
    wait_for(&mut d, "all components up");
    let err = wait_for(&mut d, "MCU up");
    let threads = tasks(d.pid());
    let status = std::fs::read_to_string(format!("/proc/{}/status", d.pid())).unwrap();
    d.stop(Duration::from_secs(5));

    let mcu = threads.get("mcu").unwrap_or_else(|| panic!("{threads:?}"));
    assert_eq!(
        (mcu.policy, mcu.rt_priority),
        (SCHED_FIFO, 30),
        "{threads:?}"
    );
    assert_eq!(mcu.cpus, cpu.to_string(), "{threads:?}");
    for (other, priority) in [("health", 10), ("watchdog", 15), ("navigation", 10)] {
        let t = threads.get(other).unwrap_or_else(|| panic!("{threads:?}"));
        assert_eq!(
            (t.policy, t.rt_priority),
            (SCHED_FIFO, priority),
            "{other}: {threads:?}"
        );
        assert_ne!(t.cpus, cpu.to_string(), "{other} pinned: {threads:?}");
    }
    // Threads that are no component's keep normal scheduling.
    let signals = threads
        .get("signals")
        .unwrap_or_else(|| panic!("{threads:?}"));
    assert_eq!(signals.policy, SCHED_OTHER, "{threads:?}");
    let locked_kib: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmLck:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    assert!(locked_kib > 0, "no memory locked:\n{status}");
    assert!(!err.contains("refused"), "{err}");
}

#[test]
fn refused_real_time_warns_once_per_kind_and_the_daemon_runs_normally() {
    for tool in ["prlimit", "setpriv"] {
        if !tool_works(&[tool, "--version"]) {
            eprintln!("SKIPPED: {tool} (util-linux) is not installed");
            return;
        }
    }
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let cpu = last_cpu();
    let config = write_config(dir.path(), cpu);
    // As a robot without the unit's limits: RLIMIT_RTPRIO 0, 64 KiB of lockable memory, and
    // neither CAP_SYS_NICE nor CAP_IPC_LOCK (dropped from the bounding set, so not regained
    // by exec even as root).
    let wrapper = [
        "prlimit",
        "--rtprio=0:0",
        "--memlock=65536:65536",
        "setpriv",
        "--inh-caps=-all",
        "--bounding-set=-sys_nice,-ipc_lock",
        "--",
    ];
    let mut d = daemon(&bus, &config, &wrapper, dir.path());
    wait_for(&mut d, "all components up");
    // The daemon runs normally: the link comes up and the mission starts driving.
    wait_for(&mut d, "MCU up");
    let err = wait_for(&mut d, "mission started");
    let threads = tasks(d.pid());
    let still_running = d.exited().is_none();
    d.stop(Duration::from_secs(5));

    let lines = |needle: &str| -> Vec<&str> {
        err.lines()
            .filter(|l| l.contains("WARN") && l.contains(needle))
            .collect()
    };
    // Five component threads asked for SCHED_FIFO: one warning.
    let sched = lines("SCHED_FIFO priority");
    assert_eq!(sched.len(), 1, "{sched:#?}\n{err}");
    for needle in [
        "refused",
        "RLIMIT_RTPRIO is 0",
        "no CAP_SYS_NICE",
        // The limit that allows every class (the highest: the driver thread's 30), whichever
        // thread met the refusal first.
        "LimitRTPRIO=30",
        "AmbientCapabilities=CAP_SYS_NICE",
        "running with normal scheduling",
    ] {
        assert!(
            sched[0].contains(needle),
            "{needle:?} not in {:?}",
            sched[0]
        );
    }
    let mlock = lines("mlockall");
    assert_eq!(mlock.len(), 1, "{mlock:#?}\n{err}");
    for needle in [
        "refused",
        "RLIMIT_MEMLOCK is 64 KiB",
        "LimitMEMLOCK=infinity",
    ] {
        assert!(
            mlock[0].contains(needle),
            "{needle:?} not in {:?}",
            mlock[0]
        );
    }
    assert_eq!(lines("real-time").len(), 2, "{err}");
    assert!(still_running, "{err}");
    assert!(!err.contains("panicked"), "{err}");

    for (name, t) in &threads {
        assert_eq!(t.policy, SCHED_OTHER, "{name}: {threads:?}");
    }
    // Affinity needs no privilege: it still applies.
    let mcu = threads.get("mcu").unwrap_or_else(|| panic!("{threads:?}"));
    assert_eq!(mcu.cpus, cpu.to_string(), "{threads:?}");
}

#[test]
fn bad_realtime_settings_are_config_errors_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    for (text, expected) in [
        (
            "[realtime]\ndriver_priority = 0\n",
            "realtime.driver_priority: 0 is out of range, expected 1 to 99",
        ),
        (
            "[realtime]\nother_priority = 100\n",
            "realtime.other_priority: 100 is out of range, expected 0 to 99",
        ),
        (
            "[realtime]\ndriver_cpus = [1, 1]\n",
            "realtime.driver_cpus[1]: CPU 1 is listed twice",
        ),
        (
            "[realtime]\nprefault_stack_kib = 4096\n",
            "realtime.prefault_stack_kib: 4096 KiB is out of range, expected 0 to 1024 KiB",
        ),
    ] {
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, text).unwrap();
        let out = Command::new(BIN)
            .arg("check-config")
            .arg(&path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains(expected), "expected {expected:?} in {err:?}");
    }
}
