//! Measurement of pipebot at each stop: the water-quality probes (EZO pH, ORP, EC, DO, RTD)
//! and the line pressure, measured while the robot dwells stabilised at a configuration's
//! mark, each quantity's value taken once its readings have settled (docs/probes.md,
//! "Measurement at a stop").
//!
//! [`MeasurementCore`] is sans-IO: it is fed the navigator's
//! [`MeasureEvent`](pipebot_msgs::MeasureEvent)s, the node's
//! [`ProbeReading`](pipebot_msgs::ProbeReading)s and
//! [`PressureSample`](pipebot_msgs::PressureSample)s with their own stamps, and the
//! calibration record read by its owner; it produces one
//! [`Measurement`](pipebot_msgs::Measurement) per quantity and a
//! [`MeasurementStatus`](pipebot_msgs::MeasurementStatus), which the navigator waits on.
//! [`MeasurementService`] wires it to the bus.
//!
//! # The settling rule
//! A stop's measurement begins at a `MeasureEvent` with `started` = 1 naming a measurement;
//! readings stamped at or after the dwell's start count. For each probe, on each valid
//! reading: the window is the last `settle_window_s` ending at that reading, and it must lie
//! wholly after the dwell's start; it must hold at least `settle_min_samples` valid readings
//! (three at the least: a line needs them); the least-squares line through them must have
//! |slope| ≤ `settle_slope_per_min` and the readings' standard deviation about it
//! ≤ `settle_spread` (per quantity). Then the quantity is settled, and its value is the line's
//! value at the window's end — not the window's mean, which lags a probe still creeping by
//! half a window's slope, and the end is where the truth is compared (the robot is still).
//!
//! The pressure does not settle (the transducer answers in milliseconds; the main's pressure
//! moves with demand): its measurement is the window's mean once a whole window of at least
//! `settle_min_samples` valid samples lies inside the dwell, with the spread about the mean
//! and the line's slope reported, not judged.
//!
//! A quantity not settled `settle_timeout_s` after the dwell's start, or when the dwell ends
//! first (`started` = 0), is published flagged timed out (never settled), with its last
//! window's value (the window ending at its last valid reading); with no valid reading at all,
//! flagged no reading. The stop is Done when every quantity is settled or timed out, Aborted
//! when the dwell ended first.
//!
//! # Bounds
//! Each quantity's window holds at most [`MAX_WINDOW_SAMPLES`] readings; the oldest is
//! pushed out (and counted) when it is full. Readings that are not used are counted by why
//! ([`MeasurementCounts`]).

mod core;
pub mod service;
pub mod settle;

pub use core::{
    MAX_WINDOW_SAMPLES, MeasurementCore, MeasurementCounts, MeasurementParams, NO_CALIBRATION_AGE,
};
pub use service::{MeasurementService, ServiceCounts};
