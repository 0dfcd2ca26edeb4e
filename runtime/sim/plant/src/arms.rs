//! The three spring-loaded arms and the wheel–wall contact.
//!
//! Geometry: each arm is hinged on the hub at radius r_h, its axle at arm length L, the wheel of
//! radius R_w touching the wall, so `r_h + L cos θ + R_w = D/2` gives the arm angle θ from the
//! pipe's radial direction. The paper's A.6, cos θ = D/2L, has no hub nor wheel and exceeds 1
//! above D = 2L = 34 cm (a 20-in pipe would need cos θ = 1.49); the wheel forces' moment arm
//! about the centre is D/2 either way (what A.4 and A.5 write as L cos θ).
//!
//! Each arm's spring presses its wheel on the wall with
//! `N = N_ref + k (D_ref − D)/2` (more in a smaller pipe), traction is limited to μN
//! (the wheel slips beyond it), and rolling resistance is c_rr N per wheel.

use pipebot_config::RobotConfig;

/// Arm geometry, spring and contact constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmParams {
    /// Radius of the hinges on the hub, m.
    pub hub_radius_m: f64,
    /// Arm length hinge to axle, m.
    pub arm_length_m: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Normal force of each wheel on the wall at the reference diameter, N.
    pub preload_n: f64,
    /// Pipe diameter at which the preload is `preload_n`, m (14 in).
    pub reference_diameter_m: f64,
    /// Radial stiffness of each arm's spring at the wheel, N/m.
    pub stiffness_n_per_m: f64,
    /// Natural frequency of an arm's radial motion (spring against arm mass), rad/s.
    pub natural_frequency_rad_s: f64,
    /// Damping ratio of an arm's radial motion, dimensionless.
    pub damping_ratio: f64,
    /// Friction coefficient wheel–wall, dimensionless (traction limit μN).
    pub friction_coefficient: f64,
    /// Rolling resistance coefficient, dimensionless (c_rr N per wheel).
    pub rolling_coefficient: f64,
}

impl Default for ArmParams {
    fn default() -> Self {
        Self::from_robot(&RobotConfig::default())
    }
}

impl ArmParams {
    /// Geometry from `[robot]`, spring and contact defaults: 40 N preload in a 14-in pipe,
    /// 150 N/m, 40 rad/s, ζ 0.7, μ 0.6, c_rr 0.01.
    pub fn from_robot(robot: &RobotConfig) -> Self {
        Self {
            hub_radius_m: robot.hub_radius_m,
            arm_length_m: robot.arm_length_m,
            wheel_radius_m: robot.wheel_radius_m,
            preload_n: 40.0,
            reference_diameter_m: 0.3556,
            stiffness_n_per_m: 150.0,
            natural_frequency_rad_s: 40.0,
            damping_ratio: 0.7,
            friction_coefficient: 0.6,
            rolling_coefficient: 0.01,
        }
    }

    /// Arm angle from the radial direction in a pipe of diameter `d_m` (m), rad; clamped to
    /// the reachable 0…π/2 (arms fully out or folded).
    pub fn arm_angle_rad(&self, d_m: f64) -> f64 {
        let c = (d_m / 2.0 - self.hub_radius_m - self.wheel_radius_m) / self.arm_length_m;
        c.clamp(0.0, 1.0).acos()
    }

    /// Normal force of one wheel at contact radius `radius_m` (m), N (≥ 0).
    pub fn normal_force_at_radius_n(&self, radius_m: f64) -> f64 {
        (self.preload_n + self.stiffness_n_per_m * (self.reference_diameter_m / 2.0 - radius_m))
            .max(0.0)
    }

    /// Normal force of one wheel in a pipe of diameter `d_m` (m), N.
    pub fn normal_force_n(&self, d_m: f64) -> f64 {
        self.normal_force_at_radius_n(d_m / 2.0)
    }

    /// Traction limit of one wheel in a pipe of diameter `d_m` (m), μN, N.
    pub fn traction_limit_n(&self, d_m: f64) -> f64 {
        self.friction_coefficient * self.normal_force_n(d_m)
    }

    /// Rolling resistance of one wheel in a pipe of diameter `d_m` (m), c_rr N, N.
    pub fn rolling_resistance_n(&self, d_m: f64) -> f64 {
        self.rolling_coefficient * self.normal_force_n(d_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_spans_9_to_20_inches() {
        let a = ArmParams::default();
        let small = a.arm_angle_rad(0.2286);
        let large = a.arm_angle_rad(0.508);
        assert!(small > large && large > 0.0 && small < std::f64::consts::FRAC_PI_2);
        // Preload grows in a smaller pipe; traction covers the paper's 8.7 N in 20 in.
        assert!(a.normal_force_n(0.2286) > a.normal_force_n(0.508));
        assert!(a.traction_limit_n(0.508) > 8.7 * 1.5);
    }
}
