//! The virtual MCU's time base.
//!
//! Internally everything runs on *simulation time*: µs of the MCU's crystal since spawn, a
//! continuous `u64` that never wraps and survives MCU resets. The MCU's `micros()` as sent on
//! the wire is derived from it per boot (see `Firmware::mcu_time`), and host instants map to and
//! from it through the drift.

use std::time::{Duration, Instant};

/// Maps host instants to simulation µs: `sim_us = elapsed_host_µs · (1 + drift_ppm·1e-6)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SimClock {
    epoch: Instant,
    rate: f64,
}

impl SimClock {
    /// A clock starting at 0 at `epoch`, running `drift_ppm` fast.
    pub(crate) fn new(epoch: Instant, drift_ppm: f64) -> Self {
        Self {
            epoch,
            rate: 1.0 + drift_ppm * 1e-6,
        }
    }

    /// MCU µs per host µs.
    pub(crate) fn rate(&self) -> f64 {
        self.rate
    }

    /// Simulation µs at a host instant (0 before the epoch).
    pub(crate) fn sim_us_at(&self, t: Instant) -> u64 {
        let us = t.saturating_duration_since(self.epoch).as_nanos() as f64 / 1000.0;
        // us + us·drift keeps the exact cases exact; the epsilon absorbs rounding below 1 ps.
        (us + us * (self.rate - 1.0) + 1e-6).floor() as u64
    }

    /// Simulation µs now.
    pub(crate) fn now_us(&self) -> u64 {
        self.sim_us_at(Instant::now())
    }

    /// The first host instant at which the clock reads at least `sim_us`.
    pub(crate) fn instant_of(&self, sim_us: u64) -> Instant {
        let ns = (sim_us as f64 * 1000.0 / self.rate).ceil() as u64 + 1;
        self.epoch + Duration::from_nanos(ns)
    }

    /// Host (true) seconds of a span of simulation µs.
    pub(crate) fn host_s(&self, sim_us: u64) -> f64 {
        sim_us as f64 / self.rate * 1e-6
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_drifts() {
        let epoch = Instant::now();
        let c = SimClock::new(epoch, 1000.0);
        for us in [0u64, 1, 999, 1_000_000, 300_000_000_000] {
            let at = c.instant_of(us);
            assert!(c.sim_us_at(at) >= us);
            assert!(c.sim_us_at(at) <= us + 1);
        }
        let one_s = epoch + Duration::from_secs(1);
        assert_eq!(c.sim_us_at(one_s), 1_001_000);
        assert!((c.host_s(1_001_000) - 1.0).abs() < 1e-9);
    }
}
