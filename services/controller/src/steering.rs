//! Phase 3: differential steering through bends and T-junctions (paper section 4.3).
//!
//! Wheel `k` touches the wall at the angle `β_k` about the robot's x axis (0 = +y; wheel 1 at
//! 0°, wheel 3 at 120°, wheel 2 at 240°, the geometry behind appendix B's B: φ̈ ∝ τ₃ − τ₂), at
//! `(y, z) = (D/2)(cos β_k, sin β_k)`. A bend of centreline radius `R_c` turning towards the
//! unit direction `n = (0, cos p, sin p)` (the bend plane's roll `p`; 0 = left) puts that contact
//! at the radius `R_c − (y, z)·n` about the bend centre, so rolling without slip needs
//!
//! ```text
//! ω_k = (v / R) (1 − κ (y_k, z_k)·n),   κ = 1/R_c            (the exact rule)
//! ```
//!
//! Wheels 2 and 3 sit at ±0.433 D in the bend plane of a turn about y. The paper's table 6 is
//! the rule of thumb: the inner wall's speed `ω_min = (v/R)(1 − κD/2)` and the outer's
//! `ω_max = (v/R)(1 + κD/2)` assigned per differential-motion type (φ_d ≷ 0, ψ_d ≷ 0).
//!
//! [`TurnCheck`] is the paper's error-check sub-module: it watches the rotation reached about
//! the turn axis (from the attitude) and reports completion, overshoot or no progress.

use nalgebra::{UnitQuaternion, Vector3};

pub use pipebot_core::WHEEL_ANGLES_RAD;

/// A turn whose plane is within this (sine of its roll) of horizontal is a left or right
/// turn, a plan bend.
const PLAN_PLANE_TOLERANCE: f64 = 1e-6;

/// How phase 3 assigns the wheel speeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SteeringRule {
    /// Each contact's radius about the bend centre (rolls without slip).
    Exact,
    /// The paper's table 6 (inner/outer wall speeds per differential-motion type).
    Table6,
}

/// The turn a phase-3 command asks for, in the robot's pipe frame at the turn's start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turn {
    /// Rotation to perform about [`Turn::axis`], rad (> 0).
    pub angle_rad: f64,
    /// Roll of the bend plane about x, rad: the centreline turns towards `(0, cos p, sin p)`.
    pub plane_rad: f64,
    /// Centreline radius of the bend, m.
    pub radius_m: f64,
    /// Distance along the pipe from where the turn was commanded to the bend's start, m.
    pub start_m: f64,
    /// Inclination of the pipe the turn starts in, rad (+ uphill; 0 when unknown). A left or
    /// right turn (plane 0 or π) is a plan bend: it turns the heading about the vertical,
    /// which on a slope is not the pipe frame's z.
    pub slope_rad: f64,
}

impl Turn {
    /// Unit direction towards the bend centre in the robot frame, `(0, cos p, sin p)`.
    pub fn normal(&self) -> Vector3<f64> {
        Vector3::new(0.0, self.plane_rad.cos(), self.plane_rad.sin())
    }

    /// Unit rotation axis in the robot frame: `x × n = (0, −sin p, cos p)` for a turn up or
    /// down or in an oblique plane (a turn up is a negative rotation about +y); for a left or
    /// right turn the vertical, `±(sin α, 0, cos α)` in a pipe inclined by α (a left turn is a
    /// positive rotation about it), so that the turn keeps the pipe's inclination as the
    /// route map's plan bends do.
    pub fn axis(&self) -> Vector3<f64> {
        let (sin_p, cos_p) = self.plane_rad.sin_cos();
        if sin_p.abs() < PLAN_PLANE_TOLERANCE && self.slope_rad.is_finite() {
            let (sin_a, cos_a) = self.slope_rad.sin_cos();
            return Vector3::new(sin_a, 0.0, cos_a) * cos_p.signum();
        }
        Vector3::new(0.0, -sin_p, cos_p)
    }

    /// Curvature of the centreline, 1/m.
    pub fn curvature(&self) -> f64 {
        1.0 / self.radius_m
    }

    /// Arc length of the bend's centreline, m.
    pub fn length_m(&self) -> f64 {
        self.angle_rad * self.radius_m
    }

    /// The rotation at the turn's end.
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(self.axis() * self.angle_rad)
    }

    /// The paper's differential-motion type: which of φ_d > 0, φ_d < 0, ψ_d > 0, ψ_d < 0
    /// the turn is closest to (the larger component of the axis).
    pub fn motion_type(&self) -> MotionType {
        let a = self.axis() * self.angle_rad.signum();
        if a.y.abs() > a.z.abs() {
            if a.y > 0.0 {
                MotionType::PhiPositive
            } else {
                MotionType::PhiNegative
            }
        } else if a.z > 0.0 {
            MotionType::PsiPositive
        } else {
            MotionType::PsiNegative
        }
    }
}

/// The four differential-motion types of table 6.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionType {
    /// φ_d > 0: wheel 1 mid, wheel 2 min, wheel 3 max.
    PhiPositive,
    /// φ_d < 0: wheel 1 mid, wheel 2 max, wheel 3 min.
    PhiNegative,
    /// ψ_d > 0: wheel 1 min, wheels 2 and 3 max.
    PsiPositive,
    /// ψ_d < 0: wheel 1 max, wheels 2 and 3 min.
    PsiNegative,
}

/// Contact offset of each wheel towards the bend centre, `(y_k, z_k)·n`, m.
pub fn contact_offsets_m(diameter_m: f64, normal: &Vector3<f64>) -> [f64; 3] {
    WHEEL_ANGLES_RAD.map(|b| 0.5 * diameter_m * (b.cos() * normal.y + b.sin() * normal.z))
}

/// Wheel speeds for passing `turn` at the centreline speed `speed_m_s` (m/s) in a pipe of
/// `diameter_m` with wheels of `wheel_radius_m`, rad/s.
pub fn wheel_speeds(
    rule: SteeringRule,
    turn: &Turn,
    speed_m_s: f64,
    diameter_m: f64,
    wheel_radius_m: f64,
) -> [f64; 3] {
    let w = speed_m_s / wheel_radius_m;
    let kappa = turn.curvature();
    match rule {
        SteeringRule::Exact => {
            contact_offsets_m(diameter_m, &turn.normal()).map(|off| w * (1.0 - kappa * off))
        }
        SteeringRule::Table6 => {
            let max = w * (1.0 + 0.5 * kappa * diameter_m);
            let min = w * (1.0 - 0.5 * kappa * diameter_m);
            let mid = 0.5 * (max + min);
            match turn.motion_type() {
                MotionType::PhiPositive => [mid, min, max],
                MotionType::PhiNegative => [mid, max, min],
                MotionType::PsiPositive => [min, max, max],
                MotionType::PsiNegative => [max, min, min],
            }
        }
    }
}

/// The rotation of `q` about the unit `axis` (twist of the swing–twist decomposition), rad in
/// (−π, π].
pub fn twist_angle(q: &UnitQuaternion<f64>, axis: &Vector3<f64>) -> f64 {
    let v = Vector3::new(q.i, q.j, q.k);
    let p = v.dot(axis);
    let a = 2.0 * p.atan2(q.w);
    if a > std::f64::consts::PI {
        a - std::f64::consts::TAU
    } else if a <= -std::f64::consts::PI {
        a + std::f64::consts::TAU
    } else {
        a
    }
}

/// Progress of a turn as the error check reports it (the bus schema's enumeration).
pub use pipebot_msgs::TurnStatus;

/// The error check: rotation reached against the target and against time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnCheck {
    /// Completion tolerance, rad.
    pub tolerance_rad: f64,
    /// Time without advance before "no progress", s.
    pub no_progress_s: f64,
    best_rad: f64,
    stalled_s: f64,
    status: TurnStatus,
}

/// Advance of the rotation that counts as progress, rad (0.5°).
const PROGRESS_STEP_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;

impl TurnCheck {
    /// A check with `tolerance_rad` and `no_progress_s`, inactive.
    pub fn new(tolerance_rad: f64, no_progress_s: f64) -> Self {
        Self {
            tolerance_rad,
            no_progress_s,
            best_rad: 0.0,
            stalled_s: 0.0,
            status: TurnStatus::Inactive,
        }
    }

    /// Starts watching a new turn.
    pub fn start(&mut self) {
        self.best_rad = 0.0;
        self.stalled_s = 0.0;
        self.status = TurnStatus::Approaching;
    }

    /// Stops watching.
    pub fn stop(&mut self) {
        self.status = TurnStatus::Inactive;
    }

    /// The last status.
    pub fn status(&self) -> TurnStatus {
        self.status
    }

    /// One step: the rotation reached `reached_rad` about the turn axis, the target
    /// `target_rad`, whether the reference has entered (`in_bend`) and passed (`past_bend`)
    /// the bend, period `dt` (s).
    pub fn update(
        &mut self,
        reached_rad: f64,
        target_rad: f64,
        in_bend: bool,
        past_bend: bool,
        dt: f64,
    ) -> TurnStatus {
        if matches!(self.status, TurnStatus::Inactive | TurnStatus::Complete) {
            return self.status;
        }
        if reached_rad > self.best_rad + PROGRESS_STEP_RAD {
            self.best_rad = reached_rad;
            self.stalled_s = 0.0;
        } else if in_bend || past_bend {
            self.stalled_s += dt;
        }
        let err = target_rad - reached_rad;
        self.status = if reached_rad > target_rad + self.tolerance_rad {
            TurnStatus::Overshoot
        } else if past_bend && err.abs() <= self.tolerance_rad {
            TurnStatus::Complete
        } else if (in_bend || past_bend) && self.stalled_s >= self.no_progress_s {
            TurnStatus::NoProgress
        } else if in_bend || past_bend {
            TurnStatus::Turning
        } else {
            TurnStatus::Approaching
        };
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    const IN: f64 = 0.0254;

    fn bend(plane_deg: f64) -> Turn {
        Turn {
            angle_rad: FRAC_PI_2,
            plane_rad: plane_deg.to_radians(),
            radius_m: 18.0 * IN,
            start_m: 0.0,
            slope_rad: 0.0,
        }
    }

    /// Inclination (+ up) and heading (+ left) of the pipe axis `x` of a frame `q` given in
    /// the frame of a pipe inclined by `slope`, rad.
    fn direction_after(q: &UnitQuaternion<f64>, slope: f64) -> (f64, f64) {
        let before = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -slope);
        let x = (before * q) * Vector3::x();
        (x.z.asin(), x.y.atan2(x.x))
    }

    #[test]
    fn a_left_or_right_turn_on_a_slope_is_a_plan_bend_and_keeps_the_inclination() {
        let slope = -14.7f64.to_radians();
        for (plane, heading) in [(0.0, 1.0), (180.0, -1.0)] {
            for angle in [34.0f64, 90.0] {
                let t = Turn {
                    angle_rad: angle.to_radians(),
                    slope_rad: slope,
                    ..bend(plane)
                };
                let (inclination, h) = direction_after(&t.rotation(), slope);
                assert!(
                    (inclination - slope).abs() < 1e-12,
                    "{plane} {angle}: {inclination}"
                );
                assert!(
                    (h - heading * angle.to_radians()).abs() < 1e-12,
                    "{plane} {angle}: heading {h}"
                );
                // Its progress is measured about the same axis: the turn reaches its angle.
                let reached = twist_angle(&t.rotation(), &t.axis());
                assert!((reached - t.angle_rad).abs() < 1e-12, "{reached}");
            }
        }
        // About the tilted pipe's own z (the old axis) the 90° turn would end level.
        let old = UnitQuaternion::from_scaled_axis(Vector3::z() * FRAC_PI_2);
        assert!(direction_after(&old, slope).0.abs() < 1e-12);
        // A turn up or down is about the pipe's y, slope or not.
        let up = Turn {
            slope_rad: slope,
            ..bend(90.0)
        };
        assert_eq!(up.axis(), bend(90.0).axis());
        let (inclination, h) = direction_after(&up.rotation(), slope);
        assert!((inclination - (slope + FRAC_PI_2)).abs() < 1e-9 && h.abs() < 1e-9);
    }

    #[test]
    fn the_papers_bend_is_phi_negative_and_table6_gives_its_speed_ratio() {
        // Fig. 12: Ri 12 in, Ro 24 in (D 12 in, Rc 18 in), turn up: φ_d = −90°.
        let t = bend(90.0);
        assert_eq!(t.motion_type(), MotionType::PhiNegative);
        let w = wheel_speeds(SteeringRule::Table6, &t, 10.0 * IN, 12.0 * IN, 0.05);
        // ω2 : ω1 : ω3 = 46 : 34.5 : 23 rpm in the paper, i.e. Ro : Rc : Ri.
        assert!((w[1] / w[2] - 2.0).abs() < 1e-12, "{w:?}");
        assert!((w[0] / w[2] - 1.5).abs() < 1e-12, "{w:?}");
    }

    #[test]
    fn exact_speeds_follow_each_contacts_radius() {
        let d = 14.0 * IN;
        let left = bend(0.0);
        assert_eq!(left.motion_type(), MotionType::PsiPositive);
        let w = wheel_speeds(SteeringRule::Exact, &left, 0.2, d, 0.05);
        let w0 = 0.2 / 0.05;
        let k = left.curvature();
        // Wheel 1 on +y is on the inside of a left turn; wheels 2 and 3 at −D/4.
        assert!((w[0] - w0 * (1.0 - k * d / 2.0)).abs() < 1e-12);
        assert!((w[1] - w0 * (1.0 + k * d / 4.0)).abs() < 1e-12);
        assert!((w[2] - w[1]).abs() < 1e-12);
        // The mean is the centreline speed: the common mode is unchanged by the turn.
        assert!(((w[0] + w[1] + w[2]) / 3.0 - w0).abs() < 1e-12);
        // Up: wheels 2 and 3 at ∓0.433 D in the bend plane, wheel 1 on the neutral line.
        let up = bend(90.0);
        let w = wheel_speeds(SteeringRule::Exact, &up, 0.2, d, 0.05);
        let off = 3f64.sqrt() / 2.0 * d / 2.0;
        assert!((w[0] - w0).abs() < 1e-12);
        assert!((w[2] - w0 * (1.0 - k * off)).abs() < 1e-12, "{w:?}");
        assert!((w[1] - w0 * (1.0 + k * off)).abs() < 1e-12, "{w:?}");
    }

    #[test]
    fn table6_matches_the_exact_rule_in_sign_for_every_type() {
        for plane in [0.0, 90.0, 180.0, -90.0] {
            let t = bend(plane);
            let e = wheel_speeds(SteeringRule::Exact, &t, 0.2, 0.3, 0.05);
            let r = wheel_speeds(SteeringRule::Table6, &t, 0.2, 0.3, 0.05);
            for k in 0..3 {
                let (de, dr) = (e[k] - 4.0, r[k] - 4.0);
                assert!(
                    de.abs() < 1e-9 || de.signum() == dr.signum(),
                    "plane {plane}: wheel {} exact {e:?} table6 {r:?}",
                    k + 1
                );
            }
        }
    }

    #[test]
    fn twist_angle_extracts_the_rotation_about_an_axis() {
        let axis = Vector3::new(0.0, -1.0, 0.0);
        let q = UnitQuaternion::from_scaled_axis(axis * 1.2)
            * UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.1));
        assert!((twist_angle(&q, &axis) - 1.2).abs() < 0.01);
        assert!(twist_angle(&UnitQuaternion::identity(), &axis).abs() < 1e-12);
    }

    #[test]
    fn error_check_reports_each_outcome() {
        let target = FRAC_PI_2;
        let tol = 3f64.to_radians();
        let mut c = TurnCheck::new(tol, 1.0);
        c.start();
        assert_eq!(
            c.update(0.0, target, false, false, 0.01),
            TurnStatus::Approaching
        );
        assert_eq!(
            c.update(0.3, target, true, false, 0.01),
            TurnStatus::Turning
        );
        assert_eq!(
            c.update(target - 0.01, target, false, true, 0.01),
            TurnStatus::Complete
        );
        // Complete latches.
        assert_eq!(
            c.update(0.0, target, false, true, 0.01),
            TurnStatus::Complete
        );

        c.start();
        assert_eq!(
            c.update(target + 2.0 * tol, target, true, false, 0.01),
            TurnStatus::Overshoot
        );

        c.start();
        c.update(0.2, target, true, false, 0.01);
        let mut s = TurnStatus::Turning;
        for _ in 0..99 {
            s = c.update(0.2, target, true, false, 0.01);
        }
        assert_eq!(s, TurnStatus::Turning);
        assert_eq!(
            c.update(0.2, target, true, false, 0.02),
            TurnStatus::NoProgress
        );
    }
}
