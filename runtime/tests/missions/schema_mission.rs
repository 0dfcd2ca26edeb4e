//! The schema check's mission, run once for the two tests that judge it: the recording's
//! messages against their schemas (`schema_valid`) and the live view's (`foxglove`).
//!
//! `pipebot run --sim --record --foxglove` on the short schema network with the probes on,
//! one `pipebot probe read` during it and, where Python has `websockets`, a Foxglove client
//! subscribed to every channel from before the probe read to the end. The two tests ran the
//! same 60 s mission each before (2026-12-25): one run saves CI a minute of its longest test
//! binary, and the live client and the recording now see the very same messages.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, ExitStatus, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, strip_ansi};

use super::fault_tolerance::pipebot;
use super::foxglove::{client, python, serving_address};
use super::schema_valid::{CONFIG, NETWORK};

/// What the Foxglove client attached to the mission reported.
pub(crate) struct ClientRun {
    /// Its JSON report (stdout after the subscription line).
    pub report: String,
    /// How it exited.
    pub status: ExitStatus,
    /// Its stderr.
    pub stderr: String,
}

/// The mission, ended.
pub(crate) struct SchemaMission {
    /// The mission's directory (its logs; the report of the recording is written here).
    pub dir: PathBuf,
    /// The route map run.
    pub network: PathBuf,
    /// The MCAP recording.
    pub recording: PathBuf,
    /// How `pipebot run --sim` exited.
    pub status: ExitStatus,
    /// Its stdout.
    pub stdout: String,
    /// Its stderr, colours stripped.
    pub stderr: String,
    /// The `pipebot probe read` made during the mission.
    pub probe_read: Output,
    /// The live client, where Python has `websockets` and `jsonschema`.
    pub client: Option<ClientRun>,
}

/// The mission, run by the first test that asks (the others wait for it).
pub(crate) fn schema_mission() -> &'static SchemaMission {
    static MISSION: OnceLock<SchemaMission> = OnceLock::new();
    MISSION.get_or_init(run)
}

fn run() -> SchemaMission {
    let bus = TestBus::new();
    // Kept for the process's life (both tests read it); under target/tmp, not /tmp.
    let dir = tempfile::Builder::new()
        .prefix("schema-mission-")
        .tempdir_in(env!("CARGO_TARGET_TMPDIR"))
        .unwrap()
        .keep();
    let network = dir.join("network.toml");
    std::fs::write(&network, NETWORK).unwrap();
    let config = dir.join("pipebot.toml");
    std::fs::write(
        &config,
        format!("{CONFIG}\n[foxglove]\naddress = \"127.0.0.1:0\"\n"),
    )
    .unwrap();
    let recording = dir.join("mission.mcap");
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT_CONFIG", &config)
        .args(["run", "--sim", "--foxglove", "--network"])
        .arg(&network)
        .arg("--record")
        .arg(&recording);
    let mut daemon = Daemon::spawn("run-sim", cmd, &dir);
    let started = Instant::now();
    let python = python();
    let client = python.map(|python| {
        let addr = serving_address(&mut daemon);
        assert!(addr.starts_with("127.0.0.1:"), "{addr}");
        client(&python, &addr, &[])
    });
    // Once the daemon is up (the client subscribed, or 5 s): one probe read over the probe
    // service fills the probe command and reply topics.
    while client.is_none() && started.elapsed() < Duration::from_secs(5) {
        assert!(daemon.exited().is_none(), "{}", daemon.stderr());
        std::thread::sleep(Duration::from_millis(100));
    }
    let probe_read = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", &config)
        .envs(bus.pipebot_env())
        .args(["probe", "read"])
        .output()
        .unwrap();
    // The mission ends by itself at B.
    let status = daemon.wait_exit(Duration::from_secs(300));
    let stdout = std::fs::read_to_string(dir.join("run-sim.stdout")).unwrap_or_default();
    // The client stops when the stopping daemon closes the connection.
    let client = client.map(|(mut child, mut out)| {
        let mut report = String::new();
        out.read_to_string(&mut report).unwrap();
        let status = child.wait().unwrap();
        let mut stderr = String::new();
        let _ = child.stderr.take().unwrap().read_to_string(&mut stderr);
        ClientRun {
            report,
            status,
            stderr,
        }
    });
    SchemaMission {
        dir,
        network,
        recording,
        status,
        stdout,
        stderr: strip_ansi(&daemon.stderr()),
        probe_read,
        client,
    }
}
