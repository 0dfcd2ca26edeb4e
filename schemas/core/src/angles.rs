//! The attitude angle convention of every pipebot message and controller.

use nalgebra::UnitQuaternion;

/// z-y-x decomposition `q = Rz(yaw) ⊗ Ry(pitch) ⊗ Rx(roll)`: returns (roll, pitch, yaw), rad.
/// Pitch is clamped to ±90° at the singularity.
pub fn euler_zyx(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    (roll, pitch, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_the_angles_it_was_built_from() {
        for &(r, p, y) in &[(0.1, -0.2, 0.3), (-1.0, 0.5, -2.5), (0.0, 0.0, 3.0)] {
            let q = UnitQuaternion::from_euler_angles(r, p, y);
            let (r2, p2, y2) = euler_zyx(&q);
            assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (y - y2).abs() < 1e-12);
        }
        // The clamp at the singularity: no NaN from asin of 1 + ε.
        let q = UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0);
        assert!(euler_zyx(&q).1.is_finite());
    }
}
