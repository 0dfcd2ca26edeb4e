//! Test hooks: what a closed-loop test or a campaign does to the world from outside the
//! robot — a disturbed attitude, a kidnap (teleport), steps and blocks ahead, slick stretches
//! of wall. Kept apart from the dynamics, which see them only through the state and the
//! parameters they change.

use super::PhysicalPlant;
use crate::network::Obstacle;

impl PhysicalPlant {
    /// Sets the body's attitude relative to the local pipe frame: φ about the robot's y axis
    /// and ψ about its z axis (rad), each clamped to `max_tilt_rad` (a non-finite angle counts
    /// as 0); their rates become zero. Position, speed, roll, wheels and motors are kept. For
    /// tests that disturb the attitude at run time (the paper's table-4 initial deviations).
    pub fn set_attitude(&mut self, phi_rad: f64, psi_rad: f64) {
        let max = self.params.max_tilt_rad.abs();
        let bound = |a: f64| {
            if a.is_finite() {
                a.clamp(-max, max)
            } else {
                0.0
            }
        };
        self.st.phi_rad = bound(phi_rad);
        self.st.psi_rad = bound(psi_rad);
        self.st.phi_rate_rad_s = 0.0;
        self.st.psi_rate_rad_s = 0.0;
    }

    /// **Test fault** (a kidnap): moves the robot instantly to true arc length `s_m` (m along
    /// the true route, clamped to it; a non-finite value is ignored), as if it had been picked
    /// up and put down further on (or back). Everything the robot's own sensors integrate is
    /// kept — the wheel angles and speeds (the odometry sees no motion), the speed along the
    /// pipe, the motors and the delayed drive, the battery — and so is the attitude relative
    /// to the local pipe frame (φ, ψ, roll and their rates), which is what the state holds;
    /// the arms take the new pipe's radius at once. The IMU then reads the new segment's
    /// inclination and the rangefinder the new geometry. A jump across a straight-on tee keeps
    /// the travel direction; one across a bend leaves the body turned against its pipe frame,
    /// which no real robot can be, so tests should not jump across a turn.
    pub fn teleport_to_s(&mut self, s_m: f64) {
        if !s_m.is_finite() {
            return;
        }
        self.st.s_m = s_m.clamp(0.0, self.true_route.total_length_m());
        self.update_local();
        let r = self.local.diameter_m / 2.0;
        for (rho, rate) in self.st.arm_radius_m.iter_mut().zip(&mut self.arm_rate) {
            if (*rho - r).abs() > 1e-9 {
                *rho = r;
                *rate = 0.0;
            }
        }
    }

    /// Adds a step or debris ring of `height_m` (m) `distance_m` ahead of the robot, m.
    pub fn obstacle_ahead(&mut self, distance_m: f64, height_m: f64) {
        self.params.obstacles.push(Obstacle {
            at_m: self.st.s_m + distance_m,
            height_m,
        });
    }

    /// Adds an obstacle the robot cannot pass, `distance_m` ahead of its position, m.
    pub fn block_ahead(&mut self, distance_m: f64) {
        self.params.blocks_at_m.push(self.st.s_m + distance_m);
    }

    /// Adds a slick stretch of wall from true arc length `from_m` to `to_m` where the
    /// wheel–wall friction coefficient is `mu` (see
    /// [`PhysicalPlantParams::slick_patches`](super::PhysicalPlantParams::slick_patches)).
    pub fn add_slick_patch(&mut self, from_m: f64, to_m: f64, mu: f64) {
        self.params.slick_patches.push((from_m, to_m, mu));
    }

    /// Removes every blocking obstacle and every step.
    pub fn clear_blocks(&mut self) {
        self.params.blocks_at_m.clear();
        self.params.obstacles.clear();
    }
}
