//! A kill during start-up does not brick the bus: `pipebot run --sim` is
//! SIGKILLed at 50 random (seeded) moments of its first 500 ms (what a power cut during boot or
//! a systemd kill does), and every start after such a kill publishes `pipebot/imu` within 2 s,
//! judged on the first sample's own stamp; the log of each start says what it removed, and at
//! the end the bus holds nothing of a dead process.
//!
//! Before the fix 4 of 25 such kills left a service half-created (its static config still in
//! its creation state): every later start failed with `HangsInCreation`, for good.
//!
//! `PIPEBOT_TEST_SEED=N` replays another sequence of kill moments.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use pipebot_msgs::topics;
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, strip_ansi};

/// Starts killed.
const KILLS: usize = 50;
/// Kills land in the first this many ms of a start.
const KILL_WINDOW_MS: u64 = 500;
/// The start after a kill publishes its first IMU sample within this long of being spawned.
const IMU_WITHIN_NS: u64 = 2_000_000_000;
/// Wall-clock patience for that sample before the test gives up (a failure, reported with the
/// start's log; the 2 s bound is judged on the sample's stamp, not on this).
const PATIENCE: Duration = Duration::from_secs(30);

/// xorshift64*: the kill moments, reproducible from the seed.
struct Rng(u64);

impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) % n
    }
}

/// The binary under test: this build's, or `$PIPEBOT_BIN` (e.g. an older build, to see the
/// test fail on it).
fn run_sim(bus: &TestBus, root: &Path) -> Command {
    let bin = std::env::var_os("PIPEBOT_BIN")
        .filter(|p| !p.is_empty())
        .unwrap_or_else(|| env!("CARGO_BIN_EXE_pipebot").into());
    let mut cmd = Command::new(bin);
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .env("PIPEBOT__BUS__ROOT", root)
        .args(["run", "--sim"]);
    cmd
}

/// The process that created the iceoryx2 object with this id (iceoryx2 0.10 embeds the
/// creator's pid in bits 64..96 of every node, port and service id).
fn creator(id: u128) -> u32 {
    (id >> 64) as u32
}

/// The iceoryx2 ids in a file name (decimal numbers too large for anything else).
fn ids_in(name: &str) -> Vec<u128> {
    name.split(['_', '.'])
        .filter_map(|t| t.parse::<u128>().ok())
        .filter(|&v| v > u64::MAX as u128)
        .collect()
}

/// Ids of every node with files on the bus: its directory under `nodes/`, its monitor files.
fn node_ids(root: &Path, prefix: &str) -> BTreeSet<u128> {
    let mut ids = BTreeSet::new();
    for e in std::fs::read_dir(root.join("nodes"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Ok(id) = name.parse::<u128>() {
            ids.insert(id);
        } else if let Some(rest) = name.strip_prefix(prefix) {
            ids.extend(ids_in(rest));
        }
    }
    ids
}

/// The shared-memory files of the bus (iceoryx2 names them after the prefix).
fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// Static service configs of the bus with their file modes.
fn static_configs(root: &Path, prefix: &str) -> Vec<(PathBuf, u32)> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::read_dir(root.join("services"))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter_map(|e| {
            let mode = e.metadata().ok()?.permissions().mode() & 0o777;
            Some((e.path(), mode))
        })
        .collect()
}

/// Sums `key=N` over the daemon's "removed what processes that died left" log lines.
fn logged_removals(log: &str, key: &str) -> u64 {
    strip_ansi(log)
        .lines()
        .filter(|l| l.contains("removed what processes that died left on the bus"))
        .filter_map(|l| {
            l.split_whitespace()
                .find_map(|w| w.strip_prefix(&format!("{key}=")))
                .and_then(|v| v.parse::<u64>().ok())
        })
        .sum()
}

#[test]
fn starts_after_sigkills_during_start_up_publish_imu_within_2_s_and_leave_nothing_dead() {
    let seed = std::env::var("PIPEBOT_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(17u64);
    let mut rng = Rng(seed | 1);
    let bus = TestBus::new();
    let root = bus.root().join("bus");
    let logs = tempfile::tempdir().unwrap();
    let me = std::process::id();
    // The observer leaves the cleaning to the daemon, and creates the IMU topic itself before
    // any daemon runs, so that what it reads through was not made by a killed process.
    let mut opts = bus.options("test-observer");
    opts.root = Some(root.clone());
    opts.cleanup_dead_nodes = false;
    let observer = pipebot_bus::Bus::open(&opts).unwrap();
    let mut imu = observer.subscriber(&topics::IMU).unwrap();

    let mut latencies_ms = Vec::new();
    let mut spawn_start = |name: &str| -> (Daemon, u64) {
        while imu.receive().unwrap().is_some() {}
        let t0 = pipebot_bus::monotonic_ns();
        let mut d = Daemon::spawn(name, run_sim(&bus, &root), logs.path());
        let end = Instant::now() + PATIENCE;
        let stamp = loop {
            if let Some(s) = imu.receive_copy().unwrap()
                && s.header.stamp_ns >= t0
            {
                break s.header.stamp_ns;
            }
            if let Some(status) = d.unexpected_exit() {
                panic!("{name} exited ({status}):\n{}", d.stderr());
            }
            assert!(
                Instant::now() < end,
                "{name} published no IMU sample in {PATIENCE:?}:\n{}",
                d.stderr()
            );
            std::thread::sleep(Duration::from_millis(1));
        };
        (d, stamp - t0)
    };

    for i in 0..KILLS {
        let at = rng.below(KILL_WINDOW_MS + 1);
        let mut killed = Daemon::spawn(&format!("killed-{i}"), run_sim(&bus, &root), logs.path());
        std::thread::sleep(Duration::from_millis(at));
        killed.kill();

        // Everything of a node on the bus now is a dead process's (the observer aside).
        let dead: BTreeSet<u128> = node_ids(&root, bus.prefix())
            .into_iter()
            .filter(|&id| creator(id) != me)
            .collect();
        let (mut next, latency_ns) = spawn_start(&format!("next-{i}"));
        let log = next.stderr();
        assert!(
            latency_ns <= IMU_WITHIN_NS,
            "start {i} after a kill at {at} ms: first IMU sample {:.0} ms after the spawn \
             (seed {seed}):\n{log}",
            latency_ns as f64 * 1e-6
        );
        latencies_ms.push(latency_ns as f64 * 1e-6);
        // What the log says it removed is what was there: every dead node's files are gone,
        // and the count logged is theirs.
        let left: Vec<u128> = node_ids(&root, bus.prefix())
            .into_iter()
            .filter(|id| dead.contains(id))
            .collect();
        assert!(
            left.is_empty(),
            "start {i} (kill at {at} ms) left dead nodes {left:?}:\n{log}"
        );
        let logged =
            logged_removals(&log, "dead_nodes") + logged_removals(&log, "half_created_nodes");
        assert_eq!(
            logged,
            dead.len() as u64,
            "start {i} (kill at {at} ms): the log's count of removed nodes is not what was \
             there:\n{log}"
        );
        // SIGKILL again, once up: a start can die at any moment.
        next.kill();
    }

    // A last start: while it runs, everything on the bus is its own or the observer's.
    let (mut last, latency_ns) = spawn_start("last");
    latencies_ms.push(latency_ns as f64 * 1e-6);
    let live = [last.pid(), me];
    let foreign: Vec<u128> = node_ids(&root, bus.prefix())
        .into_iter()
        .filter(|&id| !live.contains(&creator(id)))
        .collect();
    assert!(foreign.is_empty(), "nodes of dead processes: {foreign:?}");
    let stale_shm: Vec<String> = shm_files(bus.prefix())
        .into_iter()
        .filter(|n| ids_in(n).iter().any(|&id| !live.contains(&creator(id))))
        .collect();
    assert!(
        stale_shm.is_empty(),
        "shared memory of dead processes: {stale_shm:?}"
    );
    // Every service is complete (a live creator's one in creation is let finish) and used.
    let tags: BTreeSet<String> = std::fs::read_dir(root.join("nodes"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_dir())
        .flat_map(|e| std::fs::read_dir(e.path()).unwrap().flatten())
        .filter_map(|f| {
            f.file_name()
                .to_string_lossy()
                .strip_suffix(".service_tag")
                .map(str::to_owned)
        })
        .collect();
    for (path, mode) in static_configs(&root, bus.prefix()) {
        let mut mode = mode;
        for _ in 0..50 {
            if mode != 0o600 {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
            mode = static_configs(&root, bus.prefix())
                .into_iter()
                .find(|(p, _)| *p == path)
                .map_or(0o400, |(_, m)| m);
        }
        assert_eq!(mode, 0o400, "{} stuck in creation", path.display());
        let name = path.file_stem().unwrap().to_string_lossy().into_owned();
        assert!(
            tags.contains(&name) || !path.exists(),
            "service {} is used by nobody alive",
            path.display()
        );
    }
    last.stop(Duration::from_secs(10));
    latencies_ms.sort_by(f64::total_cmp);
    eprintln!(
        "seed {seed}: {} starts after a kill, first IMU sample after spawn: median {:.0} ms, \
         max {:.0} ms",
        latencies_ms.len(),
        latencies_ms[latencies_ms.len() / 2],
        latencies_ms[latencies_ms.len() - 1]
    );
}
