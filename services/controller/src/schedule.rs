//! Gain scheduling over the pipe diameter: the discrete LQR gain solved at start-up on a grid
//! spanning the robot's diameter range, interpolated linearly in the loop.
//!
//! Solving the Riccati equations allocates (nalgebra's dynamic matrices) and takes tens of
//! microseconds, so the loop never solves: a diameter change (the map's next segment) picks the
//! grid neighbours and blends their gains, without allocation. The interpolation error against
//! an exact redesign is tested below (< 1 % of the largest gain at 48 points over 9–20 in).

use nalgebra::Matrix3x4;
use pipebot_config::RobotConfig;

use crate::lqr::{LqrError, LqrWeights, StabiliserDesign};

/// Grid points between the smallest and largest diameter.
pub const GRID_POINTS: usize = 48;

/// Discrete stabiliser gains on a diameter grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GainSchedule {
    diameters_m: Vec<f64>,
    gains: Vec<Matrix3x4<f64>>,
    dt: f64,
}

impl GainSchedule {
    /// Solves the discrete design at `GRID_POINTS` diameters from 0.9× the robot's smallest to
    /// 1.1× its largest pipe, with `weights` at the loop period `dt` (s).
    pub fn new(robot: &RobotConfig, weights: &LqrWeights, dt: f64) -> Result<Self, LqrError> {
        let lo = 0.9 * robot.min_pipe_diameter_m;
        let hi = 1.1 * robot.max_pipe_diameter_m;
        if !(lo.is_finite() && hi > lo && lo > 0.0) {
            return Err(LqrError::InvalidDiameter(lo));
        }
        let mut diameters_m = Vec::with_capacity(GRID_POINTS);
        let mut gains = Vec::with_capacity(GRID_POINTS);
        for i in 0..GRID_POINTS {
            let d = lo + (hi - lo) * i as f64 / (GRID_POINTS - 1) as f64;
            let design = StabiliserDesign::new(robot, d, weights, dt)?;
            diameters_m.push(d);
            gains.push(design.k_discrete);
        }
        Ok(Self {
            diameters_m,
            gains,
            dt,
        })
    }

    /// Loop period the gains are for, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The diameter range covered, m (outside it the nearest end's gain is used).
    pub fn range_m(&self) -> (f64, f64) {
        (
            self.diameters_m[0],
            self.diameters_m[self.diameters_m.len() - 1],
        )
    }

    /// The discrete gain at `diameter_m`, interpolated between grid points (no allocation).
    pub fn gain(&self, diameter_m: f64) -> Matrix3x4<f64> {
        let d = &self.diameters_m;
        let n = d.len();
        if diameter_m.is_nan() || diameter_m <= d[0] {
            return self.gains[0];
        }
        if diameter_m >= d[n - 1] {
            return self.gains[n - 1];
        }
        let step = (d[n - 1] - d[0]) / (n - 1) as f64;
        let i = (((diameter_m - d[0]) / step) as usize).min(n - 2);
        let t = ((diameter_m - d[i]) / (d[i + 1] - d[i])).clamp(0.0, 1.0);
        self.gains[i] * (1.0 - t) + self.gains[i + 1] * t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolated_gains_match_an_exact_redesign() {
        let robot = RobotConfig::default();
        let w = LqrWeights::default();
        let s = GainSchedule::new(&robot, &w, 0.005).unwrap();
        for inches in [9.0, 10.3, 12.0, 14.0, 17.7, 20.0] {
            let d = inches * 0.0254;
            let exact = StabiliserDesign::new(&robot, d, &w, 0.005)
                .unwrap()
                .k_discrete;
            let err = (s.gain(d) - exact).amax() / exact.amax();
            assert!(err < 0.01, "{inches} in: relative error {err}");
        }
        // Outside the grid: the end's gain, not an extrapolation.
        assert_eq!(s.gain(0.01), s.gain(s.range_m().0));
        assert_eq!(s.gain(5.0), s.gain(s.range_m().1));
    }
}
