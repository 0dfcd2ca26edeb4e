//! The pipebot daemon: what the robot's systemd unit runs (`pipebotd`), and what
//! `pipebot run` runs with the simulated world beside it.
//!
//! * [`run`]: the daemon from its configuration to its exit code; a [`run::Companion`] is what
//!   a caller runs beside it in the same process (the tools' simulated world).
//! * [`supervisor`]: runs components as named threads, restarts a panicked one a bounded
//!   number of times with backoff, stops everything within the configured timeout on
//!   SIGINT/SIGTERM, and tells systemd (`READY=1`, `STOPPING=1`).
//! * [`component`]: what a component is and the context it runs in (its own bus node, its
//!   heartbeat, the shutdown flag); [`components`]: every component, by name.
//! * [`navigation`]: the localizer and the navigator in one 50 Hz thread;
//!   [`controller_process`]: the controller in a process of its own (`--only controller`);
//!   [`recorder`]: the MCAP recorder component; [`foxglove`]: the live view over the
//!   Foxglove WebSocket protocol; [`probes`]: the probe service component.
//! * [`rt`]: SCHED_FIFO, affinity and locked memory; [`sdwatchdog`]: the systemd watchdog
//!   keeper; [`notify`]: the `sd_notify` plumbing; [`logging`]: tracing to stderr or journald;
//!   [`output`]: standard output that a closed pipe ends quietly; [`exit`]: what ends a command
//!   early ([`exit::Exit`]) and the one place it becomes an exit code.
//!
//! It links the real-time node, the services and the bus, never the simulator, the test
//! harness, plotting or a terminal UI (a test in `tests/tests/layers.rs` holds it to that).
//!
//! ```no_run
//! use pipebot_daemon::run::{RunRequest, run};
//! let loaded = pipebot_daemon::run::load_config(None).expect("a valid configuration");
//! let route = pipebot_daemon::run::load_route(&loaded).expect("a valid route map");
//! let outcome = run(RunRequest { loaded, route, only: None, record: None }, None);
//! let code = pipebot_daemon::exit::finish(outcome);
//! # let _ = code;
//! ```
#![warn(missing_docs)]

pub mod component;
pub mod components;
pub mod controller_process;
pub mod exit;
pub mod foxglove;
pub mod logging;
pub mod measurement;
pub mod navigation;
pub mod notify;
pub mod output;
pub mod probes;
pub mod recorder;
pub mod rt;
pub mod run;
pub mod sdwatchdog;
pub mod supervisor;

pub use run::bus_options;

/// Exit code for a usage or configuration error (as clap uses for bad arguments):
/// [`exit::Exit::Usage`]'s.
pub const EXIT_USAGE: u8 = 2;
/// Exit code for a runtime failure (bus unusable, component gave up): [`exit::Exit::Failure`]'s
/// and a failed [`exit::verdict`]'s.
pub const EXIT_FAILURE: u8 = 1;
