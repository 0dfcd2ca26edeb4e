//! Probe service of pipebot: calibration and one-off reads of the water-quality probes (the
//! EZO circuits, docs/probes.md "Calibration"), asked for by `pipebot probe …` over the
//! request-response service `pipebot/probe/control`.
//!
//! The service checks a request (a point the circuit has, a standard in its range, the
//! circuit fitted, no mission under way for a calibration) and forwards it to the real-time
//! node on `pipebot/probe/cmd` under an id of its own, then answers with the node's reply
//! from `pipebot/probe/reply` (the daemon's only), or with "no answer" after
//! [`NODE_TIMEOUT`]. One request is with the node at a time; others are answered busy at
//! once, never queued behind a calibration of several seconds. After an accepted
//! calibration it updates the calibration record (`probes.calibration_file`,
//! [`pipebot_config::ProbeCalibrations`]); a list shows each circuit's date and age from it.
//!
//! * [`points`]: the circuits' calibration points and standards, shared with the CLI.
//! * [`logic`]: the decisions without a bus ([`ProbeCore`]).
//! * [`service`]: the bus ports around it ([`ProbeService`]).

pub mod logic;
pub mod points;
pub mod service;

pub use logic::{NODE_TIMEOUT, ProbeCore, ProbeStats, Step};
pub use service::ProbeService;
