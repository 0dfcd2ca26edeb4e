//! Support for pipebot's system tests: isolated buses, child processes.
//!
//! Every test gets its own bus (a temporary root directory and a unique shared-memory
//! prefix), so tests run in parallel without seeing each other and leave nothing behind.
#![warn(missing_docs)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

use pipebot_bus::{Bus, BusOptions};

/// An isolated bus for one test; its directory is removed on drop.
pub struct TestBus {
    dir: tempfile::TempDir,
    prefix: String,
}

impl TestBus {
    /// A fresh bus with a unique root and prefix.
    pub fn new() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let dir = tempfile::Builder::new()
            .prefix("pipebot-test-")
            .tempdir()
            .expect("temp dir");
        let prefix = format!(
            "pbt{}_{}_",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        Self { dir, prefix }
    }

    /// The bus's root directory (iceoryx2's files live in `bus/` below it).
    pub fn root(&self) -> &Path {
        self.dir.path()
    }

    /// The bus's shared-memory prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Options for a participant named `node` on this bus.
    pub fn options(&self, node: &str) -> BusOptions {
        BusOptions {
            root: Some(self.root().join("bus")),
            prefix: Some(self.prefix.clone()),
            node_name: node.to_owned(),
            cleanup_dead_nodes: true,
        }
    }

    /// Opens a participant named `node`.
    pub fn open(&self, node: &str) -> Bus {
        Bus::open(&self.options(node)).expect("open the test bus")
    }

    /// Environment variables that point a `pipebot` process at this bus (and away from
    /// any installed /etc/pipebot/pipebot.toml).
    pub fn pipebot_env(&self) -> Vec<(String, String)> {
        vec![
            (
                "PIPEBOT__BUS__ROOT".into(),
                self.root().join("bus").display().to_string(),
            ),
            ("PIPEBOT__BUS__PREFIX".into(), self.prefix.clone()),
        ]
    }

    /// The same bus described to a re-executed test process (see [`child_bus_options`]).
    pub fn child_env(&self) -> Vec<(String, String)> {
        vec![
            (
                "PIPEBOT_TEST_BUS_ROOT".into(),
                self.root().join("bus").display().to_string(),
            ),
            ("PIPEBOT_TEST_BUS_PREFIX".into(), self.prefix.clone()),
        ]
    }
}

impl Default for TestBus {
    fn default() -> Self {
        Self::new()
    }
}

/// In a child process started with [`TestBus::child_env`]: options for that bus.
pub fn child_bus_options(node: &str) -> Option<BusOptions> {
    let root = std::env::var("PIPEBOT_TEST_BUS_ROOT").ok()?;
    let prefix = std::env::var("PIPEBOT_TEST_BUS_PREFIX").ok()?;
    Some(BusOptions {
        root: Some(PathBuf::from(root)),
        prefix: Some(prefix),
        node_name: node.to_owned(),
        cleanup_dead_nodes: false,
    })
}

/// A command that runs the current test binary again, executing only `test_name` (a test
/// that checks [`child_role`] and then acts as the child), on `bus`.
pub fn reexec(test_name: &str, role: &str, bus: &TestBus) -> Command {
    let exe = std::env::current_exe().expect("current test binary");
    let mut cmd = Command::new(exe);
    cmd.args(["--exact", test_name, "--nocapture", "--test-threads=1"])
        .env("PIPEBOT_TEST_ROLE", role)
        .envs(bus.child_env());
    cmd
}

/// The role this process was re-executed for, if any.
pub fn child_role() -> Option<String> {
    std::env::var("PIPEBOT_TEST_ROLE").ok()
}
/// The hardware-in-the-loop rig: driver thread against the virtual MCU over a pty.
pub mod hil;
/// `pipebot` daemons as child processes: the binary, stderr files, stopped on drop.
pub mod procs;

/// Keeps a real-time test's recording when the test fails: on drop while the thread panics,
/// copies the file (and its route map) to `keep_dir/failed-recordings/` (tests pass
/// `env!("CARGO_TARGET_TMPDIR")`, so it outlives the test's temporary directory) and prints
/// the `pipebot resim` command that turns the failure into a lockstep regression case. A
/// passing test keeps nothing.
pub struct KeepOnFailure {
    recording: PathBuf,
    network: Option<PathBuf>,
    dir: PathBuf,
    name: String,
}

impl KeepOnFailure {
    /// Guards `recording`, a mission on `network` (`None`: the built-in default network).
    pub fn new(recording: &Path, network: Option<&Path>, keep_dir: &Path, name: &str) -> Self {
        Self {
            recording: recording.to_owned(),
            network: network.map(Path::to_owned),
            dir: keep_dir.join("failed-recordings"),
            name: name.to_owned(),
        }
    }

    /// Where the recording is kept if the test fails.
    pub fn kept_path(&self) -> PathBuf {
        self.dir.join(format!("{}.mcap", self.name))
    }

    /// Copies the recording and the route; the `pipebot resim` command for them.
    fn keep(&self) -> std::io::Result<String> {
        std::fs::create_dir_all(&self.dir)?;
        let kept = self.kept_path();
        std::fs::copy(&self.recording, &kept)?;
        let mut command = format!("pipebot resim {}", kept.display());
        if let Some(n) = &self.network {
            let route = self.dir.join(format!("{}.route.toml", self.name));
            std::fs::copy(n, &route)?;
            command.push_str(&format!(" --network {}", route.display()));
        }
        Ok(command)
    }
}

impl Drop for KeepOnFailure {
    fn drop(&mut self) {
        if !std::thread::panicking() || !self.recording.exists() {
            return;
        }
        match self.keep() {
            Ok(command) => eprintln!("the failed run's recording is kept: {command}"),
            Err(e) => eprintln!(
                "the failed run's recording {} could not be kept in {}: {e}",
                self.recording.display(),
                self.dir.display()
            ),
        }
    }
}

#[cfg(test)]
mod keep_tests {
    use super::*;

    /// Runs `body` on a thread with a guard on `rec`; whether it panicked.
    fn guarded(rec: &Path, net: Option<&Path>, keep: &Path, body: fn()) -> bool {
        let (rec, net, keep) = (rec.to_owned(), net.map(Path::to_owned), keep.to_owned());
        std::thread::spawn(move || {
            let _k = KeepOnFailure::new(&rec, net.as_deref(), &keep, "case");
            body();
        })
        .join()
        .is_err()
    }

    #[test]
    fn a_failed_test_keeps_its_recording_and_route_and_a_passing_one_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (rec, net, keep) = (
            dir.path().join("m.mcap"),
            dir.path().join("n.toml"),
            dir.path().join("kept"),
        );
        std::fs::write(&rec, b"recording").unwrap();
        std::fs::write(&net, b"route").unwrap();
        assert!(!guarded(&rec, Some(&net), &keep, || {}));
        assert!(!keep.exists(), "a passing test kept something");
        assert!(guarded(&rec, Some(&net), &keep, || panic!(
            "the mission failed"
        )));
        let kept = keep.join("failed-recordings");
        assert_eq!(std::fs::read(kept.join("case.mcap")).unwrap(), b"recording");
        assert_eq!(
            std::fs::read(kept.join("case.route.toml")).unwrap(),
            b"route"
        );
    }
}
