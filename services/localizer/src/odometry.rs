//! [`WheelOdometry`]: the robot's distance along the pipe from the three wheels.

use pipebot_config::RobotConfig;
use pipebot_msgs::WheelState;

/// Odometry along the pipe from [`WheelState`] reports: the mean of the three wheels'
/// cumulative angles × the wheel radius. In a bend the centreline's arc is the mean of the
/// three contacts' arcs (the wheels sit at 120°, so their offsets from the axis cancel), so
/// the mean is the centreline distance there too.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelOdometry {
    wheel_radius_m: f64,
    last_m: Option<f64>,
}

impl WheelOdometry {
    /// Odometry for wheels of `wheel_radius_m` (m).
    pub fn new(wheel_radius_m: f64) -> Self {
        Self {
            wheel_radius_m,
            last_m: None,
        }
    }

    /// Odometry for the `[robot]` configuration's wheels.
    pub fn from_robot(robot: &RobotConfig) -> Self {
        Self::new(robot.wheel_radius_m)
    }

    /// Distance along the pipe of cumulative wheel angles `angle_rad`, m.
    pub fn distance_m(&self, angle_rad: [f64; 3]) -> f64 {
        angle_rad.iter().sum::<f64>() / 3.0 * self.wheel_radius_m
    }

    /// Distance travelled since the previous report, m (0 for the first; `None` for a report
    /// with a non-finite angle, which is then ignored).
    pub fn delta_m(&mut self, wheels: &WheelState) -> Option<f64> {
        self.delta_from_angles(wheels.angle_rad)
    }

    /// [`WheelOdometry::delta_m`] from the cumulative angles themselves.
    pub fn delta_from_angles(&mut self, angle_rad: [f64; 3]) -> Option<f64> {
        let d = self.distance_m(angle_rad);
        if !d.is_finite() {
            return None;
        }
        let delta = self.last_m.map_or(0.0, |last| d - last);
        self.last_m = Some(d);
        Some(delta)
    }
}
