//! Hydrodynamic drag on the robot against its speed relative to the flow, through the paper's
//! table 3 (section 3.2, CFD at 100 kPa).
//!
//! Sign convention: the relative speed is `v_rel = v_robot − v_flow` along the direction of
//! travel (the paper's "opposite directions" rows are positive: the robot at 0.5 m/s against a
//! 0.7 m/s flow is `v_rel = 1.2`; its "in-direction motion" row is `v_rel = −0.2`), and the
//! drag force is signed along travel like the table: negative resists forward motion
//! (−25.9 N at 1.2 m/s), positive pushes the robot along (+0.6 N at −0.2 m/s).
//!
//! No single quadratic fits the five points (the coefficient F/v² ranges from 15 to 25), so
//! the table is interpolated with a monotone piecewise-cubic Hermite (Fritsch–Carlson) through
//! its points plus the origin (no drag at zero relative speed), and extrapolated beyond its
//! ends as `F = −k·v·|v|` with `k` matching the end point (k = 17.99 N·s²/m² above 1.2 m/s,
//! 15.0 below −0.2 m/s), continuous at the ends.
//!
//! Static line pressure does not change the drag: in an incompressible flow only pressure
//! differences act on the body, and the paper's table 2 (100–500 kPa at 1.2 m/s: −25.9 to
//! −18.3 N, no trend with pressure, "no meaningful correlation") is numerical scatter. It is not
//! modelled; the 100 kPa row (the largest drag, table 3's conditions) is used throughout.

/// Table 3 of the paper: (relative speed m/s, drag N), sorted by speed, plus the origin.
pub const TABLE3: [(f64, f64); 6] = [
    (-0.2, 0.6),
    (0.0, 0.0),
    (0.1, -0.2),
    (0.5, -6.2),
    (1.0, -14.4),
    (1.2, -25.9),
];

/// Drag through the paper's table 3 (monotone cubic interpolation, quadratic extrapolation).
#[derive(Debug, Clone, PartialEq)]
pub struct DragModel {
    points: Vec<(f64, f64)>,
    slopes: Vec<f64>,
    /// Scale on the whole curve (1 = the paper's robot), dimensionless.
    pub scale: f64,
}

impl Default for DragModel {
    fn default() -> Self {
        Self::from_points(&TABLE3)
    }
}

impl DragModel {
    /// A model through (relative speed m/s, drag N) points, strictly increasing in speed and
    /// monotone in drag; at least two points.
    pub fn from_points(points: &[(f64, f64)]) -> Self {
        assert!(points.len() >= 2, "at least two drag points");
        let n = points.len();
        let h: Vec<f64> = (0..n - 1).map(|k| points[k + 1].0 - points[k].0).collect();
        let d: Vec<f64> = (0..n - 1)
            .map(|k| (points[k + 1].1 - points[k].1) / h[k])
            .collect();
        let mut m = vec![0.0; n];
        m[0] = d[0];
        m[n - 1] = d[n - 2];
        for k in 1..n - 1 {
            m[k] = if d[k - 1] * d[k] <= 0.0 {
                0.0
            } else {
                // Fritsch–Butland weighted harmonic mean: monotone.
                let w1 = 2.0 * h[k] + h[k - 1];
                let w2 = h[k] + 2.0 * h[k - 1];
                (w1 + w2) / (w1 / d[k - 1] + w2 / d[k])
            };
        }
        // End slopes: keep monotone (no overshoot beyond 3× the secant).
        for (k, j) in [(0usize, 0usize), (n - 1, n - 2)] {
            if m[k] * d[j] <= 0.0 {
                m[k] = 0.0;
            } else if m[k].abs() > 3.0 * d[j].abs() {
                m[k] = 3.0 * d[j];
            }
        }
        Self {
            points: points.to_vec(),
            slopes: m,
            scale: 1.0,
        }
    }

    /// Drag force along travel, N (negative resists forward motion), at relative speed
    /// `v_rel_m_s = v_robot − v_flow`, m/s.
    pub fn force_n(&self, v_rel_m_s: f64) -> f64 {
        let p = &self.points;
        let n = p.len();
        let v = v_rel_m_s;
        let f = if v <= p[0].0 {
            let k = p[0].1 / (p[0].0 * p[0].0.abs());
            k * v * v.abs()
        } else if v >= p[n - 1].0 {
            let k = p[n - 1].1 / (p[n - 1].0 * p[n - 1].0.abs());
            k * v * v.abs()
        } else {
            let j = p.partition_point(|q| q.0 <= v).saturating_sub(1).min(n - 2);
            let (x0, y0) = p[j];
            let (x1, y1) = p[j + 1];
            let h = x1 - x0;
            let t = (v - x0) / h;
            let (t2, t3) = (t * t, t * t * t);
            let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
            let h10 = t3 - 2.0 * t2 + t;
            let h01 = -2.0 * t3 + 3.0 * t2;
            let h11 = t3 - t2;
            h00 * y0 + h10 * h * self.slopes[j] + h01 * y1 + h11 * h * self.slopes[j + 1]
        };
        f * self.scale
    }

    /// Drag force along travel, N, for a robot speed and a flow speed along travel, m/s.
    pub fn force_for_n(&self, robot_m_s: f64, flow_m_s: f64) -> f64 {
        self.force_n(robot_m_s - flow_m_s)
    }

    /// The magnitude resisting the robot, N (positive = against its motion): `−force_n`.
    pub fn resisting_n(&self, v_rel_m_s: f64) -> f64 {
        -self.force_n(v_rel_m_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn within_ten_percent_of_every_table_point() {
        let d = DragModel::default();
        for (v, f) in [
            (1.2, -25.9),
            (1.0, -14.4),
            (0.5, -6.2),
            (0.1, -0.2),
            (-0.2, 0.6),
        ] {
            let got = d.force_n(v);
            assert!((got - f).abs() <= 0.1 * f.abs(), "v {v}: {got} vs {f}");
        }
        assert_eq!(d.force_n(0.0), 0.0);
    }

    #[test]
    fn monotone_and_quadratic_beyond_the_table() {
        let d = DragModel::default();
        let mut last = f64::INFINITY;
        for k in -100..=300 {
            let f = d.force_n(f64::from(k) * 0.01);
            assert!(f <= last + 1e-12, "not monotone at {k}");
            last = f;
        }
        let k = 25.9 / 1.44;
        assert!((d.force_n(2.0) + k * 4.0).abs() < 1e-9);
        assert!((d.force_n(-1.0) - 15.0).abs() < 1e-9);
        // The paper's worst case: 0.5 m/s against a 0.7 m/s flow.
        assert!((d.force_for_n(0.5, -0.7) + 25.9).abs() < 1e-9);
    }
}
