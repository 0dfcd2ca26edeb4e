//! Which processes on the bus are the daemon, and whether a publisher belongs to one.
//!
//! Motion intent has one source, the daemon's own components, so every subscriber that acts on
//! a sample that can move a wheel (`pipebot/nav`, `pipebot/motor/cmd`, `pipebot/safety`, the
//! mission status the watchdog arms by) asks who sent it. A publisher is the daemon's when its
//! iceoryx2 node was created by
//! * this process (the daemon in one process, and every in-process test harness), or
//! * another live process that holds a [`DaemonMark`] on the same bus (root and prefix) and
//!   runs the same executable as this one (`pipebot run --only …` split over processes).
//!
//! Both facts come from places a stray script cannot fake by accident: the node id iceoryx2
//! creates embeds its creator's pid, and `/proc/<pid>/exe` names the program. Someone with the
//! daemon's user rights and intent could still forge a mark by running a copy of pipebot; the
//! bus is private to that user (0750), which is where that boundary lies.

use std::path::{Path, PathBuf};

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::{Bus, BusError, BusOptions, IceoryxConfig, Ipc};

/// Name of the node every `pipebot run` process holds for as long as it runs.
pub const DAEMON_NODE_NAME: &str = "pipebot-daemon";

/// A running daemon process's mark on the bus: an iceoryx2 node named [`DAEMON_NODE_NAME`].
/// Dropped when the daemon stops (a SIGKILLed one leaves a dead node, which never counts).
#[derive(Debug)]
pub struct DaemonMark {
    _bus: Bus,
}

impl DaemonMark {
    /// Opens the bus as this process's daemon node (removing what dead processes left, as every
    /// [`Bus::open`] does).
    pub fn hold(options: &BusOptions) -> Result<Self, BusError> {
        Ok(Self {
            _bus: Bus::open(&options.named(DAEMON_NODE_NAME))?,
        })
    }
}

/// The pids of the live processes holding a [`DaemonMark`] on the bus `config` describes
/// (this one included when it holds one). Allocates and reads the bus's files: for start-up
/// checks and the first sample of a new publisher, not for a control loop.
pub fn live_daemon_pids(config: &IceoryxConfig) -> Vec<u32> {
    let mut pids = Vec::new();
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Alive(view) = state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == DAEMON_NODE_NAME)
            && let Ok(pid) = view.id().pid::<Ipc>()
        {
            let pid = pid.value() as u32;
            if !pids.contains(&pid) {
                pids.push(pid);
            }
        }
        CallbackProgression::Continue
    });
    pids
}

/// The process that created the node `node` (iceoryx2 embeds it in the id), if readable.
pub fn node_pid(node: &iceoryx2::identifiers::UniqueNodeId) -> Option<u32> {
    node.pid::<Ipc>().ok().map(|p| p.value() as u32)
}

/// Whether process `pid` runs the same program as this process: the executable at the same
/// path. A binary replaced on disk since a process started (an upgrade while a split daemon
/// runs, its units restarted one by one) still counts: the kernel then names the old file
/// `<path> (deleted)`, and the path is what an installation manages. `false` when either
/// cannot be read (another user's process, a process that exited).
pub fn same_executable(pid: u32) -> bool {
    same_program(
        Path::new(&format!("/proc/{pid}/exe")),
        Path::new("/proc/self/exe"),
    )
}

/// Whether the executable links `theirs` and `ours` (`/proc/<pid>/exe`) name the same path,
/// a deleted (replaced) file counting as its path.
fn same_program(theirs: &Path, ours: &Path) -> bool {
    fn program(link: &Path) -> Option<PathBuf> {
        let target = std::fs::read_link(link).ok()?;
        let text = target.to_string_lossy();
        Some(PathBuf::from(
            text.strip_suffix(" (deleted)").unwrap_or(&text),
        ))
    }
    matches!((program(theirs), program(ours)), (Some(t), Some(o)) if t == o)
}

/// Why a publisher's samples are, or are not, taken as the daemon's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Created in this process.
    ThisProcess,
    /// Created by another live daemon process (same executable, holds a [`DaemonMark`]).
    DaemonProcess(u32),
    /// Created by process `pid`, which is not a daemon of this bus.
    Foreign(u32),
    /// The publisher is not (or no longer) listed on the topic, or its creator is unknown.
    Unknown,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Verdict::ThisProcess => write!(f, "this process"),
            Verdict::DaemonProcess(pid) => write!(f, "daemon process {pid}"),
            Verdict::Foreign(pid) => write!(f, "process {pid}, not the daemon"),
            Verdict::Unknown => write!(f, "a publisher of unknown origin"),
        }
    }
}

impl Verdict {
    /// Whether samples with this verdict may be acted on.
    pub fn trusted(self) -> bool {
        matches!(self, Verdict::ThisProcess | Verdict::DaemonProcess(_))
    }
}

/// Judges the creator `pid` of a publisher's node on the bus `config`.
pub fn judge_pid(config: &IceoryxConfig, pid: u32) -> Verdict {
    if pid == std::process::id() {
        return Verdict::ThisProcess;
    }
    if live_daemon_pids(config).contains(&pid) && same_executable(pid) {
        Verdict::DaemonProcess(pid)
    } else {
        Verdict::Foreign(pid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(tag: &str) -> BusOptions {
        let dir =
            std::env::temp_dir().join(format!("pipebot-daemon-test-{tag}-{}", std::process::id()));
        BusOptions {
            root: Some(dir),
            prefix: Some(format!("pbdt{tag}{}_", std::process::id())),
            ..BusOptions::new("test")
        }
    }

    #[test]
    fn a_held_mark_lists_this_process_and_dropping_it_removes_it() {
        let opts = options("mark");
        let config = opts.iceoryx2_config().unwrap();
        assert!(!live_daemon_pids(&config).contains(&std::process::id()));
        let mark = DaemonMark::hold(&opts).unwrap();
        assert_eq!(live_daemon_pids(&config), vec![std::process::id()]);
        drop(mark);
        assert!(live_daemon_pids(&config).is_empty());
    }

    #[test]
    fn a_program_replaced_on_disk_is_still_the_same_program() {
        let dir = tempfile::tempdir().unwrap();
        let link = |name: &str, target: &str| {
            let p = dir.path().join(name);
            std::os::unix::fs::symlink(target, &p).unwrap();
            p
        };
        let running = link("old", "/usr/bin/pipebot (deleted)");
        let upgraded = link("new", "/usr/bin/pipebot");
        let other = link("other", "/usr/bin/python3");
        assert!(same_program(&running, &upgraded));
        assert!(!same_program(&other, &upgraded));
        assert!(!same_program(&dir.path().join("missing"), &upgraded));
    }

    #[test]
    fn this_process_is_trusted_and_an_unmarked_one_is_not() {
        let opts = options("judge");
        let config = opts.iceoryx2_config().unwrap();
        assert_eq!(judge_pid(&config, std::process::id()), Verdict::ThisProcess);
        // pid 1 runs another program and holds no mark on this bus.
        assert_eq!(judge_pid(&config, 1), Verdict::Foreign(1));
        assert!(!Verdict::Foreign(1).trusted());
        assert!(same_executable(std::process::id()));
        assert!(!same_executable(1) || std::process::id() == 1);
    }
}
