//! The wheel speed from encoder edge times (MCU µs), accurate at low tick rates where
//! counts per report period would read 0, 1, 0, 0, 1.

/// Wheel speed from encoder edge times, accurate at low tick rates; one per wheel.
///
/// The MCU reports, every period, the cumulative count and the MCU time of the last counted
/// edge. Between two reports in which the count changed, the speed is
/// `ω = Δcounts / Δt_edges`, the count difference over the time between the two reports' last
/// edges: exactly the edges counted over exactly the time they took, whatever the report rate
/// (at high tick rates this is the average over one report period; at low tick rates, one
/// count over the true edge interval, where counts per report period would read 0, 1, 0, 0, 1).
///
/// While no new edge arrives the last estimate is held, but once the time since the last edge
/// exceeds the last edge interval the wheel must be slower than one count over that time, so
/// `|ω| ≤ 1 count / (t_report − t_last_edge)`: a stopping wheel decays to 0 like 1/t instead of
/// holding its last speed. After `stopped_after_us` without an edge it reads exactly 0.
///
/// Times are MCU µs (wrapping `u32` differences, exact across the 71.6 min wrap); the result is
/// in counts per second.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EdgeSpeedEstimator {
    /// Cumulative count and MCU time of the last edge, at the last report where the count
    /// changed.
    last_change: Option<(i64, u32)>,
    /// Speed over the last edge interval, counts/s.
    rate_cps: f64,
    /// The last edge interval, µs.
    last_interval_us: u32,
    stopped_after_us: u32,
}

impl EdgeSpeedEstimator {
    /// An estimator that reads exactly 0 after `stopped_after_us` without an edge.
    pub fn new(stopped_after_us: u32) -> Self {
        Self {
            stopped_after_us,
            ..Self::default()
        }
    }

    /// Forgets the history (after an MCU reset the edge times restart).
    pub fn reset(&mut self) {
        *self = Self::new(self.stopped_after_us);
    }

    /// One report: cumulative `counts`, MCU time of the last edge `edge_us` (0 = no edge yet)
    /// and the report's latch time `report_us`. Returns the speed, counts/s.
    pub fn update(&mut self, counts: i64, edge_us: u32, report_us: u32) -> f64 {
        let Some((c0, e0)) = self.last_change else {
            if edge_us != 0 {
                self.last_change = Some((counts, edge_us));
            }
            self.rate_cps = 0.0;
            return 0.0;
        };
        // Saturating: cumulative counts come from the MCU's (a hostile or broken one can push
        // them to the i64 limits); the rate from a saturated difference is nonsense either way
        // but does not overflow.
        let dc = counts.saturating_sub(c0);
        if dc != 0 {
            let dt = edge_us.wrapping_sub(e0);
            if dt == 0 || dt > i32::MAX as u32 {
                // An edge time that did not advance: keep the history, trust nothing.
                self.rate_cps = 0.0;
            } else {
                self.rate_cps = dc as f64 * 1e6 / f64::from(dt);
                self.last_interval_us = dt;
            }
            self.last_change = Some((counts, edge_us));
            return self.rate_cps;
        }
        // No edge since the last change: bound the speed by one count over the time since.
        let since = report_us.wrapping_sub(e0);
        if since > i32::MAX as u32 {
            // The report was latched before the edge (reordering): hold.
            return self.rate_cps;
        }
        if since >= self.stopped_after_us {
            return 0.0;
        }
        if since > self.last_interval_us {
            let bound = 1e6 / f64::from(since);
            return self.rate_cps.clamp(-bound, bound);
        }
        self.rate_cps
    }
}

#[cfg(test)]
mod tests {

    use super::*;

    /// Cumulative counts at the ends of the i64 range (an MCU pushing its counters, 2³² reports
    /// of ±2³¹ counts): the difference saturates instead of overflowing.
    #[test]
    fn the_edge_speed_of_counts_at_the_i64_limits_does_not_overflow() {
        let mut e = EdgeSpeedEstimator::new(500_000);
        e.update(i64::MIN, 1_000, 1_000);
        let r = e.update(i64::MAX, 2_000, 2_000);
        assert!(r.is_finite() && r > 0.0, "{r}");
        let r = e.update(i64::MIN, 3_000, 3_000);
        assert!(r.is_finite() && r < 0.0, "{r}");
    }
}
