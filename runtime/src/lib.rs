//! The `pipebot` command: the one command a user types. `pipebot run` runs the daemon
//! (`pipebot-daemon`, the library the robot's unit runs as `pipebotd`), with the simulated
//! world beside it for `run --sim`; every other verb is a tool.
//!
//! * [`cli`]: the verbs, each handed to its module; each returns its exit code or the
//!   [`Exit`](pipebot_daemon::exit::Exit) that ended it, which `cli::main` reports once.
//! * The simulated run: [`simrun`] (the world beside the daemon and the mission referee of
//!   `run --sim`), [`console`] (its live line), [`campaign`] (many lockstep missions),
//!   [`soak`] (many real-time missions), [`resim`] (a recording's localizer again).
//! * The tools: [`tools`] (`list`, `echo`, `hz`), [`top`], [`record`] and [`replay`], [`plot`],
//!   [`schema`], [`mission`] and [`probe`] (both over [`daemon_rpc`]), [`tune`], [`calibrate`],
//!   [`install`] (`install-service`), [`report`] (the inspection report of recordings),
//!   [`route_cmd`] (`route import-epanet`); [`mcap_in`]: the one reader of recordings,
//!   bounded on any input.
#![warn(missing_docs)]

pub mod calibrate;
pub mod campaign;
pub mod cli;
pub mod console;
pub mod daemon_rpc;
pub mod install;
pub mod mcap_in;
pub mod mission;
pub mod plot;
pub mod probe;
pub mod record;
pub mod replay;
pub mod report;
pub mod resim;
pub mod route_cmd;
pub mod schema;
pub mod simrun;
pub mod soak;
pub mod tools;
pub mod top;
pub mod tune;

/// The exit codes, defined once for the daemon and the tools; every verb's error is a
/// [`pipebot_daemon::exit::Exit`], which [`cli::main`] turns into one of them.
pub use pipebot_daemon::{EXIT_FAILURE, EXIT_USAGE};
/// Standard output of the tools, shared with the daemon: a closed pipe ends a tool quietly.
pub use pipebot_daemon::{out, outln, output};
