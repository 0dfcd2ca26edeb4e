//! The pipebot daemon and its command-line tools.
//!
//! The daemon:
//! * [`cli`]: the `pipebot` command: parses the verbs and hands each to its module.
//! * [`supervisor`]: runs components as named threads, restarts a panicked one a bounded
//!   number of times with backoff, stops everything within the configured timeout on
//!   SIGINT/SIGTERM, and tells systemd (`READY=1`, `STOPPING=1`).
//! * [`component`]: what a component is and the context it runs in (its own bus node, its
//!   heartbeat, the shutdown flag); [`components`]: every component, by name.
//! * [`navigation`]: the localizer and the navigator in one 50 Hz thread;
//!   [`controller_process`]: the controller in a process of its own (`--only controller`).
//! * [`rt`]: SCHED_FIFO, affinity and locked memory; [`sdwatchdog`]: the systemd watchdog
//!   keeper; [`notify`]: the `sd_notify` plumbing; [`logging`]: tracing to stderr or journald.
//!
//! The simulated run: [`simrun`] (the mission referee of `run --sim`), [`console`] (its live
//! line), [`campaign`] (many lockstep missions), [`resim`] (a recording's localizer again).
//!
//! The tools: [`tools`] (`list`, `echo`, `hz`), [`top`], [`record`] and [`replay`], [`plot`],
//! [`schema`], [`mission`], [`tune`], [`calibrate`], [`install`] (`install-service`),
//! [`route_cmd`] (`route import-epanet`); [`output`]: standard output of the tools (a closed
//! pipe ends a tool quietly); [`mcap_in`]: the one reader of recordings, bounded on any input.
#![warn(missing_docs)]

pub mod calibrate;
pub mod campaign;
pub mod cli;
pub mod component;
pub mod components;
pub mod console;
pub mod controller_process;
pub mod install;
pub mod logging;
pub mod mcap_in;
pub mod mission;
pub mod navigation;
pub mod notify;
pub mod output;
pub mod plot;
pub mod record;
pub mod replay;
pub mod resim;
pub mod route_cmd;
pub mod rt;
pub mod schema;
pub mod sdwatchdog;
pub mod simrun;
pub mod supervisor;
pub mod tools;
pub mod top;
pub mod tune;

/// Exit code for a usage or configuration error (as clap uses for bad arguments).
pub const EXIT_USAGE: u8 = 2;
/// Exit code for a runtime failure (bus unusable, component gave up).
pub const EXIT_FAILURE: u8 = 1;
