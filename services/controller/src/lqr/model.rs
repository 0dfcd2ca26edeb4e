//! The stabiliser's linear model, appendix B (B.1–B.5), built from `[robot]` and the pipe diameter.
//!
//! State `x = [φ, φ̇, ψ, ψ̇]` (rad, rad/s; rotations about the robot's y and z axes relative to the
//! local pipe frame), input `u = [τ₁, τ₂, τ₃]`, the **wheel torques** in N·m (B.2), which act on
//! the wall through the traction forces `Fᵢ = τᵢ/R` (A.1, R the wheel radius).
//!
//! The wheels touch the wall at the radius `D/2`, the moment arm (the paper's `L cos θ` with
//! A.6's `cos θ = D/2L`, which exceeds 1 for pipes over 34 cm, so only `L cos θ = D/2` is kept). Wheel 1 lies in the x–y
//! plane, wheels 2 and 3 at ±120° from it, i.e. at `±(√3/2)(D/2) = ±0.433 D` from the axis in the
//! bend plane and at `−D/4` along wheel 1's direction. A forward force at a wheel therefore turns
//! the robot about y with arm `±0.433 D` and about z with arm `D/2` (wheel 1) or `−D/4`
//! (wheels 2, 3). Linearised about `x = 0`, A.4 and A.5 read
//!
//! ```text
//! I_yy φ̈ = (√3/2)(D/2)(F₃ − F₂)
//! I_zz ψ̈ = (D/2)((F₂ + F₃)/2 − F₁)          (− m g cos α · L sin θ₁, a constant disturbance)
//! ```
//!
//! so `ẋ = A x + B u` with (B.4, B.5)
//!
//! ```text
//!     ⎡0 1 0 0⎤        ⎡      0             0              0      ⎤
//! A = ⎢0 0 0 0⎥    B = ⎢      0       −√3D/(4R I_yy)  √3D/(4R I_yy)⎥
//!     ⎢0 0 0 1⎥        ⎢      0             0              0      ⎥
//!     ⎣0 0 0 0⎦        ⎣−D/(2R I_zz)   D/(4R I_zz)    D/(4R I_zz) ⎦
//! ```
//!
//! Each row of B sums to zero, `B·[1 1 1]ᵀ = 0`: equal torques (the common mode, which moves the
//! robot along the pipe, A.3) do not rotate it, so the stabiliser acts on the two differential
//! modes only. The paper's numbers (D ≈ 18 cm) give ±123.72, −193.55 and 96.77.

use nalgebra::{Matrix4, Matrix4x3, Vector3};
use pipebot_config::RobotConfig;

use super::LqrError;

/// Appendix B's linear model of the stabiliser at one pipe diameter.
#[derive(Debug, Clone, PartialEq)]
pub struct StabiliserModel {
    /// Pipe inner diameter the model is for, m.
    pub diameter_m: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Moment of inertia about y, kg·m².
    pub iyy_kg_m2: f64,
    /// Moment of inertia about z, kg·m².
    pub izz_kg_m2: f64,
    /// State matrix (B.4), x = [φ, φ̇, ψ, ψ̇].
    pub a: Matrix4<f64>,
    /// Input matrix (B.5), u = wheel torques [τ₁, τ₂, τ₃] in N·m.
    pub b: Matrix4x3<f64>,
}

impl StabiliserModel {
    /// Builds A and B (B.4, B.5) from the robot's inertias and wheel radius and the pipe diameter.
    pub fn new(robot: &RobotConfig, diameter_m: f64) -> Result<Self, LqrError> {
        if !(diameter_m.is_finite() && diameter_m > 0.0) {
            return Err(LqrError::InvalidDiameter(diameter_m));
        }
        for (name, v) in [
            ("robot.iyy_kg_m2", robot.iyy_kg_m2),
            ("robot.izz_kg_m2", robot.izz_kg_m2),
            ("robot.wheel_radius_m", robot.wheel_radius_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(LqrError::InvalidParameter { name, value: v });
            }
        }
        let d = diameter_m;
        let rw = robot.wheel_radius_m;
        let by = 3f64.sqrt() * d / (4.0 * rw * robot.iyy_kg_m2);
        let bz = d / (4.0 * rw * robot.izz_kg_m2);
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, 1.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            0.0, 0.0, 0.0, 0.0,
        );
        #[rustfmt::skip]
        let b = Matrix4x3::new(
            0.0,        0.0, 0.0,
            0.0,        -by, by,
            0.0,        0.0, 0.0,
            -2.0 * bz,  bz,  bz,
        );
        Ok(Self {
            diameter_m,
            wheel_radius_m: rw,
            iyy_kg_m2: robot.iyy_kg_m2,
            izz_kg_m2: robot.izz_kg_m2,
            a,
            b,
        })
    }

    /// Moment arm of a wheel's traction force about the axis, m: the contact radius `D/2`.
    pub fn moment_arm_m(&self) -> f64 {
        self.diameter_m / 2.0
    }

    /// Offset of wheels 2 and 3 from the axis in the bend plane, m: `(√3/2)(D/2) ≈ 0.433 D`.
    pub fn lateral_offset_m(&self) -> f64 {
        3f64.sqrt() / 2.0 * self.moment_arm_m()
    }

    /// Traction forces `Fᵢ = τᵢ/R` (A.1) of wheel torques, N.
    pub fn traction_forces(&self, torques_nm: &Vector3<f64>) -> Vector3<f64> {
        torques_nm / self.wheel_radius_m
    }
}
