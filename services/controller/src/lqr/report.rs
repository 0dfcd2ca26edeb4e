//! `pipebot tune lqr`: the design problem and both gains, as text or one JSON object.

use std::fmt::Write as _;

use nalgebra::{Complex, Matrix3, Matrix3x4, Matrix4, Matrix4x3};
use pipebot_config::RobotConfig;
use serde_json::{Value, json};

use super::{LqrError, LqrWeights, StabiliserDesign};

/// What `pipebot tune lqr` prints.
#[derive(Debug, Clone, PartialEq)]
pub struct TuneReport {
    /// Pipe diameter, m.
    pub diameter_m: f64,
    /// Loop period of the discrete design, s.
    pub dt: f64,
    /// State matrix (B.4).
    pub a: Matrix4<f64>,
    /// Input matrix (B.5), input = wheel torques in N·m.
    pub b: Matrix4x3<f64>,
    /// State weight.
    pub q: Matrix4<f64>,
    /// Input weight.
    pub r: Matrix3<f64>,
    /// Continuous gain; rows = wheels 1–3, columns = φ, φ̇, ψ, ψ̇.
    pub k: Matrix3x4<f64>,
    /// Discrete gain at `dt` (the one in use).
    pub k_discrete: Matrix3x4<f64>,
    /// Continuous closed-loop poles, rad/s (fastest first).
    pub poles: Vec<Complex<f64>>,
    /// Discrete closed-loop poles, z-plane.
    pub poles_discrete: Vec<Complex<f64>>,
}

/// Designs the stabiliser for `diameter_m` with `Q = diag(q)`, `R = diag(r)` and the loop
/// period `dt`, and reports it.
pub fn tune_lqr(
    robot: &RobotConfig,
    diameter_m: f64,
    q: [f64; 4],
    r: [f64; 3],
    dt: f64,
) -> Result<TuneReport, LqrError> {
    let design = StabiliserDesign::new(robot, diameter_m, &LqrWeights { q, r }, dt)?;
    Ok(TuneReport::from_design(&design))
}

fn rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Value {
    Value::Array(
        (0..R)
            .map(|i| Value::Array((0..C).map(|j| json!(m[(i, j)])).collect()))
            .collect(),
    )
}

fn render<const R: usize, const C: usize>(
    out: &mut String,
    name: &str,
    m: &nalgebra::SMatrix<f64, R, C>,
    row_names: Option<&[&str; R]>,
) {
    let _ = writeln!(out, "{name} =");
    for i in 0..R {
        let label = row_names.map_or(String::new(), |n| format!("{:>8} ", n[i]));
        let _ = write!(out, "  {label}[");
        for j in 0..C {
            let _ = write!(out, " {:>11.4}", m[(i, j)]);
        }
        let _ = writeln!(out, " ]");
    }
}

fn complex(z: &Complex<f64>) -> String {
    if z.im.abs() < 1e-9 * (1.0 + z.re.abs()) {
        format!("{:.3}", z.re)
    } else {
        format!("{:.3}{:+.3}i", z.re, z.im)
    }
}

impl TuneReport {
    /// The report of a design.
    pub fn from_design(d: &StabiliserDesign) -> Self {
        Self {
            diameter_m: d.model.diameter_m,
            dt: d.dt,
            a: d.model.a,
            b: d.model.b,
            q: d.weights.q_matrix(),
            r: d.weights.r_matrix(),
            k: d.k,
            k_discrete: d.k_discrete,
            poles: d.poles_continuous(),
            poles_discrete: d.poles_discrete(),
        }
    }

    /// One object with keys `A`, `B`, `Q`, `R`, `K`, `K_discrete` (matrices as arrays of rows;
    /// K's rows = wheels 1–3, columns = φ, φ̇, ψ, ψ̇) and `dt` (s).
    pub fn to_json_value(&self) -> Value {
        json!({
            "A": rows(&self.a),
            "B": rows(&self.b),
            "Q": rows(&self.q),
            "R": rows(&self.r),
            "K": rows(&self.k),
            "K_discrete": rows(&self.k_discrete),
            "dt": self.dt,
        })
    }

    /// [`Self::to_json_value`] as a compact string.
    pub fn to_json(&self) -> String {
        self.to_json_value().to_string()
    }

    /// Human-readable rendering.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "LQR stabiliser, pipe diameter {:.4} m ({:.1} in), x = [phi, phi_dot, psi, psi_dot], \
             u = wheel torques [N m], u = -K x",
            self.diameter_m,
            self.diameter_m / 0.0254
        );
        render(&mut out, "A", &self.a, None);
        render(&mut out, "B", &self.b, None);
        render(&mut out, "Q", &self.q, None);
        render(&mut out, "R", &self.r, None);
        let wheels = ["wheel 1", "wheel 2", "wheel 3"];
        render(&mut out, "K (continuous)", &self.k, Some(&wheels));
        let poles: Vec<String> = self.poles.iter().map(complex).collect();
        let _ = writeln!(out, "  poles of A - BK [rad/s]: {}", poles.join(", "));
        render(
            &mut out,
            &format!(
                "K_discrete (in use, dt = {} s, {:.0} Hz)",
                self.dt,
                1.0 / self.dt
            ),
            &self.k_discrete,
            Some(&wheels),
        );
        let zs: Vec<String> = self.poles_discrete.iter().map(complex).collect();
        let ss: Vec<String> = self
            .poles_discrete
            .iter()
            .map(|z| complex(&(z.ln() / self.dt)))
            .collect();
        let _ = writeln!(out, "  poles of A_d - B_d K_d [z]: {}", zs.join(", "));
        let _ = writeln!(out, "  as ln(z)/dt [rad/s]: {}", ss.join(", "));
        out
    }
}

impl std::fmt::Display for TuneReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.to_text())
    }
}
