//! Running fit of MCU time against BMI160 sensortime.

/// Rate bounds of the fit: the BMI160's internal oscillator is specified to a few percent at
/// worst; anything outside is a bad fit, not a clock.
const RATE_MIN: f64 = 0.97;
const RATE_MAX: f64 = 1.03;
/// Points before the fitted rate replaces the nominal 1.
const MIN_POINTS_FOR_RATE: u64 = 20;
/// Spread of the fitted sensortimes (EW variance, µs²) before the rate is trusted: (50 ms)².
const MIN_SPREAD_US2: f64 = 2.5e9;
/// A point further than this from the fit is an outlier and is not fitted, µs.
const OUTLIER_US: f64 = 2_000.0;
/// This many outliers in a row mean the clocks jumped: the fit restarts.
const OUTLIERS_BEFORE_RESET: u32 = 20;

/// Exponentially weighted least-squares line `y = my + b·(x − mx)` through
/// (sensortime µs, MCU µs) pairs: offset and relative rate of the two clocks, tracked with a
/// time constant of `window` points, in O(1) time and memory per point.
///
/// Until `window` points have been seen the weights are uniform (a plain least-squares fit
/// over all points so far); the rate is taken as 1 until 20 points spanning at least ~50 ms are
/// in; points more than 2 ms off the line are not fitted (counted as outliers), and 20 of them
/// in a row restart the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFit {
    alpha_min: f64,
    n: u64,
    mx: f64,
    my: f64,
    cxx: f64,
    cxy: f64,
    outliers_in_row: u32,
}

impl ClockFit {
    /// A fit with a time constant of `window` points (at least 1).
    pub fn new(window: f64) -> Self {
        Self {
            alpha_min: 1.0 / window.max(1.0),
            n: 0,
            mx: 0.0,
            my: 0.0,
            cxx: 0.0,
            cxy: 0.0,
            outliers_in_row: 0,
        }
    }

    /// Forgets all points.
    pub fn reset(&mut self) {
        *self = Self::new(1.0 / self.alpha_min);
    }

    /// Points fitted so far.
    pub fn points(&self) -> u64 {
        self.n
    }

    /// The fitted rate `dy/dx` (MCU µs per sensortime µs), 1 while too few points.
    pub fn rate(&self) -> f64 {
        if self.n < MIN_POINTS_FOR_RATE || self.cxx < MIN_SPREAD_US2 {
            return 1.0;
        }
        (self.cxy / self.cxx).clamp(RATE_MIN, RATE_MAX)
    }

    /// The fitted `y` at `x`; `None` before the first point.
    pub fn map(&self, x: f64) -> Option<f64> {
        (self.n > 0).then(|| self.my + self.rate() * (x - self.mx))
    }

    /// Adds a point; `false` if it was rejected as an outlier.
    pub fn update(&mut self, x: f64, y: f64) -> bool {
        if self.n >= MIN_POINTS_FOR_RATE
            && let Some(pred) = self.map(x)
            && (y - pred).abs() > OUTLIER_US
        {
            self.outliers_in_row += 1;
            if self.outliers_in_row < OUTLIERS_BEFORE_RESET {
                return false;
            }
            self.reset();
        }
        self.outliers_in_row = 0;
        self.n += 1;
        let alpha = (1.0 / self.n as f64).max(self.alpha_min);
        let dx = x - self.mx;
        let dy = y - self.my;
        self.mx += alpha * dx;
        self.my += alpha * dy;
        self.cxx = (1.0 - alpha) * (self.cxx + alpha * dx * dx);
        self.cxy = (1.0 - alpha) * (self.cxy + alpha * dx * dy);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_offset_and_rate() {
        let mut f = ClockFit::new(2000.0);
        assert_eq!(f.map(0.0), None);
        // MCU = 1.004 · sensor + 12345, sampled every 5 ms of sensor time.
        for k in 0..5000 {
            let x = f64::from(k) * 5000.0;
            assert!(f.update(x, 1.004 * x + 12_345.0));
        }
        assert!((f.rate() - 1.004).abs() < 1e-9);
        let x = 5000.0 * 5000.0;
        assert!((f.map(x).unwrap() - (1.004 * x + 12_345.0)).abs() < 1e-3);
    }

    #[test]
    fn rejects_outliers_and_restarts_after_a_jump() {
        let mut f = ClockFit::new(100.0);
        for k in 0..100 {
            let x = f64::from(k) * 5000.0;
            f.update(x, x + 7.0);
        }
        assert!(!f.update(500_000.0, 500_007.0 + 10_000.0));
        assert!((f.map(500_000.0).unwrap() - 500_007.0).abs() < 1e-6);
        // A lasting jump of 1 s: after 20 rejected points the fit restarts on the new offset.
        let mut accepted = 0;
        for k in 100..140 {
            let x = f64::from(k) * 5000.0;
            if f.update(x, x + 1_000_007.0) {
                accepted += 1;
            }
        }
        assert!(accepted > 0);
        assert!((f.map(700_000.0).unwrap() - 1_700_007.0).abs() < 1e-6);
    }
}
