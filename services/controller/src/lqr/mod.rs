//! Phase-1 stabiliser: LQR on appendix B's model (docs/architecture.md, Control).
//!
//! * [`StabiliserModel`]: A (4×4) and B (4×3) of B.4/B.5 for `x = [φ, φ̇, ψ, ψ̇]` and
//!   `u = [τ₁, τ₂, τ₃]` (wheel torques, N·m), from `[robot]` and the pipe diameter.
//! * [`riccati`]: continuous (B.9) and discrete algebraic Riccati solvers, ZOH discretisation.
//! * [`StabiliserDesign`]: both gains for one diameter, weights and loop period; the loop uses
//!   the discrete one, `u[k] = −K_d x[k]` held over the period (the continuous design with the
//!   paper's weights has poles far beyond what a 200 Hz loop realises).
//! * [`tune_lqr`] / [`TuneReport`]: what `pipebot tune lqr` prints.
//!
//! The discrete design uses the same Q and R per sample: the sampled cost
//! `Σ (xᵀQx + uᵀRu)·dt` differs from B.7 only by the common factor dt, which leaves K unchanged,
//! so `K_d → K` as `dt → 0`.

pub mod model;
mod report;
pub mod riccati;

pub use model::StabiliserModel;
pub use report::{TuneReport, tune_lqr};

use nalgebra::{Complex, DMatrix, Matrix3x4, Matrix4, Matrix4x3, Vector3, Vector4};
use pipebot_config::RobotConfig;
use serde::{Deserialize, Serialize};

/// A wheel's torque at the paper's operating point, N·m (docs/architecture.md, Control).
pub const WHEEL_TORQUE_LIMIT_NM: f64 = 0.44;

/// The paper's test pipe, 14 in, m.
pub const PIPE_14_IN_M: f64 = 14.0 * 0.0254;

/// The deviation the default weights are sized for: 20° on φ and ψ at once, at rest.
pub const DEFAULT_DESIGN_DEVIATION_RAD: f64 = 20.0 * std::f64::consts::PI / 180.0;

/// Errors of the LQR design.
#[derive(Debug, Clone, PartialEq)]
pub enum LqrError {
    /// A diagonal weight of Q or R is not a positive finite number.
    NonPositiveWeight {
        /// `"Q"` or `"R"`.
        matrix: &'static str,
        /// Index on the diagonal.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The pipe diameter is not a positive finite number.
    InvalidDiameter(f64),
    /// The loop period is not a positive finite number.
    InvalidDt(f64),
    /// A physical parameter of the model is not a positive finite number.
    InvalidParameter {
        /// Config key.
        name: &'static str,
        /// The offending value.
        value: f64,
    },
    /// Matrix sizes do not fit together.
    Dimension,
    /// A matrix holds NaN or infinity.
    NotFinite,
    /// R is not symmetric positive definite.
    RNotPositiveDefinite,
    /// A linear system to solve was singular.
    Singular,
    /// No stabilising solution exists: (A, B) is not stabilisable (or (A, Q) not detectable).
    NotStabilisable,
    /// An iteration did not converge.
    NoConvergence {
        /// Which solver.
        solver: &'static str,
    },
}

impl std::fmt::Display for LqrError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NonPositiveWeight {
                matrix,
                index,
                value,
            } => write!(
                f,
                "LQR weight {matrix}[{}] = {value} must be positive",
                index + 1
            ),
            Self::InvalidDiameter(d) => write!(f, "pipe diameter {d} m must be positive"),
            Self::InvalidDt(dt) => write!(f, "loop period {dt} s must be positive"),
            Self::InvalidParameter { name, value } => {
                write!(f, "{name} = {value} must be positive")
            }
            Self::Dimension => write!(f, "matrix dimensions do not match"),
            Self::NotFinite => write!(f, "matrix holds a non-finite value"),
            Self::RNotPositiveDefinite => write!(f, "R must be positive definite"),
            Self::Singular => write!(f, "singular linear system in the Riccati solver"),
            Self::NotStabilisable => {
                write!(
                    f,
                    "no stabilising LQR solution: the system is not stabilisable"
                )
            }
            Self::NoConvergence { solver } => write!(f, "{solver} did not converge"),
        }
    }
}

impl std::error::Error for LqrError {}

/// Diagonal LQR weights: `Q = diag(q)` on `[φ, φ̇, ψ, ψ̇]`, `R = diag(r)` on the wheel torques.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LqrWeights {
    /// Diagonal of Q, per rad², (rad/s)².
    pub q: [f64; 4],
    /// Diagonal of R, per (N·m)².
    pub r: [f64; 3],
}

impl LqrWeights {
    /// The paper's design problem (B.7): `Q = diag(200, 10, 200, 10)`, `R = I`.
    pub const PAPER: Self = Self {
        q: [200.0, 10.0, 200.0, 10.0],
        r: [1.0, 1.0, 1.0],
    };

    /// Weights sized for the actuators: `Q = diag(1, 0.005, 1, 0.005)`, `R = I`.
    ///
    /// With R = I, a double-integrator channel `θ̈ = g·(mode torque)` gets the angle gain
    /// `√q_θ` in torque per rad along its mode direction, whatever `g` (the diameter). φ's mode is
    /// `[0, −1, 1]/√2` and ψ's `[−2, 1, 1]/√6`, so at rest with φ = ψ = θ₀ the worst wheel (2 or
    /// 3) asks `θ₀(√q_φ/√2 + √q_ψ/√6) = 1.115 θ₀` N·m: 0.389 N·m at 20°, inside the 0.44 N·m
    /// a wheel delivers (the limit is reached at 22.6°); the discrete gain at 200 Hz asks
    /// 0.353 N·m (14 in). The rate weight 0.005 puts the damping between 0.88 (9 in) and above 1
    /// (20 in); q_rate = 0 would give 0.71 everywhere. Closed-loop poles in a 14-in pipe:
    /// φ −17.9 ± 4.8i rad/s, ψ −28.9 and −16.2 rad/s (9 in: −16.2 ± 6.1i, −13.1 ± 7.0i; 20 in:
    /// −44.9, −31.1, −15.9, −14.9): a 20° deviation is under 2° within 0.5 s, and
    /// |s·dt| ≤ 0.22 at 200 Hz. The table-4 cases beyond 22.6° (−46/−37, +22/+46) ask up to
    /// 0.76 N·m linearly and saturate.
    pub const ACTUATOR_SIZED: Self = Self {
        q: [1.0, 0.005, 1.0, 0.005],
        r: [1.0, 1.0, 1.0],
    };

    /// Checks that every weight is a positive finite number.
    pub fn validate(&self) -> Result<(), LqrError> {
        for (matrix, values) in [("Q", &self.q[..]), ("R", &self.r[..])] {
            for (index, &value) in values.iter().enumerate() {
                if !(value.is_finite() && value > 0.0) {
                    return Err(LqrError::NonPositiveWeight {
                        matrix,
                        index,
                        value,
                    });
                }
            }
        }
        Ok(())
    }

    /// Q as a matrix.
    pub fn q_matrix(&self) -> Matrix4<f64> {
        Matrix4::from_diagonal(&Vector4::from(self.q))
    }

    /// R as a matrix.
    pub fn r_matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::from_diagonal(&Vector3::from(self.r))
    }
}

impl Default for LqrWeights {
    fn default() -> Self {
        Self::ACTUATOR_SIZED
    }
}

/// Both LQR gains of the stabiliser for one diameter, one set of weights and one loop period.
#[derive(Debug, Clone, PartialEq)]
pub struct StabiliserDesign {
    /// The model designed for.
    pub model: StabiliserModel,
    /// The weights.
    pub weights: LqrWeights,
    /// Loop period, s.
    pub dt: f64,
    /// Continuous gain (B.8), `u = −Kx`; rows = wheels 1–3, columns = φ, φ̇, ψ, ψ̇.
    pub k: Matrix3x4<f64>,
    /// Continuous Riccati solution (B.9).
    pub p: Matrix4<f64>,
    /// ZOH-discretised state matrix at `dt`.
    pub a_d: Matrix4<f64>,
    /// ZOH-discretised input matrix at `dt`.
    pub b_d: Matrix4x3<f64>,
    /// Discrete gain at `dt`, `u[k] = −K_d x[k]`: the one the loop uses.
    pub k_discrete: Matrix3x4<f64>,
    /// Discrete Riccati solution.
    pub p_discrete: Matrix4<f64>,
}

fn to_d<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> DMatrix<f64> {
    DMatrix::from_column_slice(R, C, m.as_slice())
}

fn from_d<const R: usize, const C: usize>(m: &DMatrix<f64>) -> nalgebra::SMatrix<f64, R, C> {
    nalgebra::SMatrix::<f64, R, C>::from_column_slice(m.as_slice())
}

impl StabiliserDesign {
    /// Builds the model and solves both Riccati equations.
    pub fn new(
        robot: &RobotConfig,
        diameter_m: f64,
        weights: &LqrWeights,
        dt: f64,
    ) -> Result<Self, LqrError> {
        weights.validate()?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(LqrError::InvalidDt(dt));
        }
        let model = StabiliserModel::new(robot, diameter_m)?;
        let a = to_d(&model.a);
        let b = to_d(&model.b);
        let q = to_d(&weights.q_matrix());
        let r = to_d(&weights.r_matrix());
        let cont = riccati::lqr(&a, &b, &q, &r)?;
        let (ad, bd) = riccati::zoh(&a, &b, dt)?;
        let disc = riccati::dlqr(&ad, &bd, &q, &r)?;
        Ok(Self {
            model,
            weights: *weights,
            dt,
            k: from_d(&cont.k),
            p: from_d(&cont.p),
            a_d: from_d(&ad),
            b_d: from_d(&bd),
            k_discrete: from_d(&disc.k),
            p_discrete: from_d(&disc.p),
        })
    }

    /// The same weights and period at another diameter (gains recomputed).
    pub fn redesign(&self, robot: &RobotConfig, diameter_m: f64) -> Result<Self, LqrError> {
        Self::new(robot, diameter_m, &self.weights, self.dt)
    }

    /// The loop's torques, N·m: `u = −K_d x`.
    pub fn torques(&self, x: &Vector4<f64>) -> Vector3<f64> {
        -(self.k_discrete * x)
    }

    /// Eigenvalues of `A − BK`, rad/s, sorted from the fastest.
    pub fn poles_continuous(&self) -> Vec<Complex<f64>> {
        sorted(riccati::eigenvalues(&to_d(
            &(self.model.a - self.model.b * self.k),
        )))
    }

    /// Eigenvalues of `A_d − B_d K_d` (z-plane), sorted from the largest `|ln z|`.
    pub fn poles_discrete(&self) -> Vec<Complex<f64>> {
        let mut z = riccati::eigenvalues(&to_d(&(self.a_d - self.b_d * self.k_discrete)));
        z.sort_by(|a, b| b.ln().norm().total_cmp(&a.ln().norm()));
        z
    }

    /// The discrete poles mapped back to the s-plane, `s = ln z / dt`, rad/s.
    pub fn poles_discrete_s(&self) -> Vec<Complex<f64>> {
        self.poles_discrete()
            .into_iter()
            .map(|z| z.ln() / self.dt)
            .collect()
    }

    /// Simulates the sampled loop on the design model (ZOH) from `x0` for `steps` periods and
    /// returns the largest wheel torque asked, N·m, and the final state.
    pub fn peak_torque_from(&self, x0: &Vector4<f64>, steps: usize) -> (f64, Vector4<f64>) {
        let mut x = *x0;
        let mut peak = 0.0f64;
        for _ in 0..steps {
            let u = self.torques(&x);
            peak = peak.max(u.amax());
            x = self.a_d * x + self.b_d * u;
        }
        (peak, x)
    }
}

fn sorted(mut v: Vec<Complex<f64>>) -> Vec<Complex<f64>> {
    v.sort_by(|a, b| a.re.total_cmp(&b.re));
    v
}

#[cfg(test)]
mod tests;
