//! Algebraic Riccati solvers on nalgebra (dynamic-size matrices; the stabiliser's are 4×4/4×3).
//!
//! * Continuous ARE (paper B.9), `AᵀP + PA − PBR⁻¹BᵀP + Q = 0`: the matrix sign function of the
//!   Hamiltonian `H = [[A, −G], [−Q, −Aᵀ]]`, `G = BR⁻¹Bᵀ`, by the scaled Newton iteration
//!   `Z ← (cZ + (cZ)⁻¹)/2`, `c = |det Z|^(−1/2n)` (needs only inverses: nalgebra 0.35 has a real
//!   Schur form but no ordered one). With `W = sign(H)`, the stabilising `P` solves
//!   `[W₁₂; W₂₂ + I] P = −[W₁₁ + I; W₂₁]` (least squares by SVD). The result is then polished by
//!   Newton–Kleinman steps (a Lyapunov solve each), which converge quadratically from there.
//! * Discrete ARE, `P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q`: the structure-preserving doubling
//!   algorithm (SDA), quadratically convergent:
//!   `A ← A(I + GH)⁻¹A`, `G ← G + A(I + GH)⁻¹GAᵀ`, `H ← H + AᵀH(I + GH)⁻¹A`, with `H → P`.
//! * Zero-order-hold discretisation by the exponential of `[[A, B], [0, 0]]·dt`.
//!
//! Both solvers check their answer (symmetric, residual small, closed loop stable) and report
//! [`LqrError::NotStabilisable`] when the stabilising solution does not exist.

use nalgebra::{Complex, DMatrix};

use super::LqrError;

/// A state-feedback design `u = −Kx` and the Riccati solution it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct LqrSolution {
    /// Gain, m×n.
    pub k: DMatrix<f64>,
    /// Stabilising solution of the Riccati equation, n×n, symmetric positive semi-definite.
    pub p: DMatrix<f64>,
}

const MAX_SIGN_ITERATIONS: usize = 100;
const MAX_SDA_ITERATIONS: usize = 200;
const MAX_NEWTON_STEPS: usize = 4;

fn check_dims(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(), LqrError> {
    let n = a.nrows();
    let m = b.ncols();
    let ok = n > 0
        && m > 0
        && a.is_square()
        && b.nrows() == n
        && q.shape() == (n, n)
        && r.shape() == (m, m);
    if !ok {
        return Err(LqrError::Dimension);
    }
    if [a, b, q, r]
        .iter()
        .any(|x| x.iter().any(|v| !v.is_finite()))
    {
        return Err(LqrError::NotFinite);
    }
    if r.clone().cholesky().is_none() {
        return Err(LqrError::RNotPositiveDefinite);
    }
    Ok(())
}

fn sym(x: &DMatrix<f64>) -> DMatrix<f64> {
    (x + x.transpose()) * 0.5
}

fn norm1(x: &DMatrix<f64>) -> f64 {
    x.iter().map(|v| v.abs()).sum()
}

/// `ln |det X|` from an LU factorisation (no overflow for widely spread spectra).
fn ln_abs_det(x: &DMatrix<f64>) -> Option<f64> {
    let lu = x.clone().lu();
    let u = lu.u();
    let mut s = 0.0;
    for i in 0..u.nrows() {
        let d = u[(i, i)].abs();
        if d == 0.0 || !d.is_finite() {
            return None;
        }
        s += d.ln();
    }
    Some(s)
}

/// Eigenvalues of a real square matrix.
pub fn eigenvalues(x: &DMatrix<f64>) -> Vec<Complex<f64>> {
    x.complex_eigenvalues().iter().copied().collect()
}

/// Largest real part of the eigenvalues (continuous-time stability margin; < 0 is stable).
pub fn spectral_abscissa(x: &DMatrix<f64>) -> f64 {
    eigenvalues(x)
        .iter()
        .map(|z| z.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Largest eigenvalue modulus (discrete-time stability margin; < 1 is stable).
pub fn spectral_radius(x: &DMatrix<f64>) -> f64 {
    eigenvalues(x).iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// Solves the Lyapunov equation `FᵀX + XF + C = 0` by its Kronecker form (small n only).
pub fn lyapunov(f: &DMatrix<f64>, c: &DMatrix<f64>) -> Result<DMatrix<f64>, LqrError> {
    let n = f.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let ft = f.transpose();
    // Column-major vec: vec(MXN) = (Nᵀ ⊗ M) vec X.
    let l = eye.kronecker(&ft) + ft.kronecker(&eye);
    let rhs = -DMatrix::from_column_slice(n * n, 1, c.as_slice());
    let x = l.lu().solve(&rhs).ok_or(LqrError::Singular)?;
    Ok(sym(&DMatrix::from_column_slice(n, n, x.as_slice())))
}

/// Residual of the continuous ARE, `AᵀP + PA − PBR⁻¹BᵀP + Q`.
pub fn care_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> DMatrix<f64> {
    let rinv = r.clone().try_inverse().expect("R positive definite");
    a.transpose() * p + p * a - p * b * rinv * b.transpose() * p + q
}

/// Residual of the discrete ARE, `AᵀPA − P − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q`.
pub fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> DMatrix<f64> {
    let s = (r + b.transpose() * p * b)
        .try_inverse()
        .expect("R + BᵀPB positive definite");
    a.transpose() * p * a - p - a.transpose() * p * b * s * b.transpose() * p * a + q
}

/// Relative size of a residual: ‖res‖ / (‖Q‖ + ‖AᵀP‖ + ‖PA‖ …), 1-norms of the entries.
fn relative(res: &DMatrix<f64>, scale: f64) -> f64 {
    norm1(res) / scale.max(f64::MIN_POSITIVE)
}

/// Matrix sign function by the determinant-scaled Newton iteration.
fn sign_function(h: &DMatrix<f64>) -> Result<DMatrix<f64>, LqrError> {
    let dim = h.nrows() as f64;
    let mut z = h.clone();
    for _ in 0..MAX_SIGN_ITERATIONS {
        let lndet = ln_abs_det(&z).ok_or(LqrError::NotStabilisable)?;
        let c = (-lndet / dim).exp();
        let zs = &z * c;
        let zinv = zs.clone().try_inverse().ok_or(LqrError::NotStabilisable)?;
        let next = (zs + zinv) * 0.5;
        if next.iter().any(|v| !v.is_finite()) {
            return Err(LqrError::NotStabilisable);
        }
        let change = norm1(&(&next - &z));
        let size = norm1(&next);
        z = next;
        if change <= 1e-13 * size {
            return Ok(z);
        }
    }
    // Converged to a matrix squaring to I? Otherwise H had eigenvalues on the imaginary axis.
    let n = h.nrows();
    let err = norm1(&(&z * &z - DMatrix::<f64>::identity(n, n)));
    if err < 1e-8 * n as f64 {
        Ok(z)
    } else {
        Err(LqrError::NoConvergence {
            solver: "CARE sign function",
        })
    }
}

/// Stabilising solution `P` of the continuous ARE `AᵀP + PA − PBR⁻¹BᵀP + Q = 0` (B.9).
pub fn care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LqrError> {
    check_dims(a, b, q, r)?;
    let n = a.nrows();
    let rinv = r
        .clone()
        .try_inverse()
        .ok_or(LqrError::RNotPositiveDefinite)?;
    let g = sym(&(b * &rinv * b.transpose()));
    let q = sym(q);

    let mut h = DMatrix::<f64>::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(a);
    h.view_mut((0, n), (n, n)).copy_from(&(-&g));
    h.view_mut((n, 0), (n, n)).copy_from(&(-&q));
    h.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));

    let w = sign_function(&h)?;
    let eye = DMatrix::<f64>::identity(n, n);
    let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n))
        .copy_from(&w.view((0, n), (n, n)));
    lhs.view_mut((n, 0), (n, n))
        .copy_from(&(w.view((n, n), (n, n)) + &eye));
    let mut rhs = DMatrix::<f64>::zeros(2 * n, n);
    rhs.view_mut((0, 0), (n, n))
        .copy_from(&(-(w.view((0, 0), (n, n)) + &eye)));
    rhs.view_mut((n, 0), (n, n))
        .copy_from(&(-w.view((n, 0), (n, n))));
    let p = lhs
        .svd(true, true)
        .solve(&rhs, 1e-14)
        .map_err(|_| LqrError::NotStabilisable)?;
    let mut p = sym(&p);

    // Newton–Kleinman polish: K = R⁻¹BᵀP, (A − BK)ᵀP' + P'(A − BK) + Q + KᵀRK = 0.
    let scale =
        |p: &DMatrix<f64>| norm1(&q) + 2.0 * norm1(&(a.transpose() * p)) + norm1(&(p * &g * p));
    let mut best = relative(&care_residual(a, b, &q, r, &p), scale(&p));
    for _ in 0..MAX_NEWTON_STEPS {
        if best < 1e-15 {
            break;
        }
        let k = &rinv * b.transpose() * &p;
        let acl = a - b * &k;
        if spectral_abscissa(&acl) >= 0.0 {
            break;
        }
        let Ok(next) = lyapunov(&acl, &(&q + k.transpose() * r * &k)) else {
            break;
        };
        let res = relative(&care_residual(a, b, &q, r, &next), scale(&next));
        if res < best {
            best = res;
            p = next;
        } else {
            break;
        }
    }

    let k = &rinv * b.transpose() * &p;
    if best.is_nan() || best >= 1e-8 || spectral_abscissa(&(a - b * k)) >= 0.0 {
        return Err(LqrError::NotStabilisable);
    }
    Ok(p)
}

/// Stabilising solution `P` of the discrete ARE
/// `P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q`.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LqrError> {
    check_dims(a, b, q, r)?;
    let n = a.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let rinv = r
        .clone()
        .try_inverse()
        .ok_or(LqrError::RNotPositiveDefinite)?;
    let mut ak = a.clone();
    let mut gk = sym(&(b * &rinv * b.transpose()));
    let mut hk = sym(q);
    let mut converged = false;
    for _ in 0..MAX_SDA_ITERATIONS {
        let w = (&eye + &gk * &hk)
            .try_inverse()
            .ok_or(LqrError::NotStabilisable)?;
        let a_next = &ak * &w * &ak;
        let g_next = sym(&(&gk + &ak * &w * &gk * ak.transpose()));
        let h_next = sym(&(&hk + ak.transpose() * &hk * &w * &ak));
        if h_next.iter().any(|v| !v.is_finite()) {
            return Err(LqrError::NotStabilisable);
        }
        let change = norm1(&(&h_next - &hk));
        let size = norm1(&h_next);
        ak = a_next;
        gk = g_next;
        hk = h_next;
        if change <= 1e-14 * size {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(LqrError::NoConvergence {
            solver: "DARE doubling",
        });
    }
    let p = hk;
    let k = dlqr_gain(a, b, r, &p)?;
    let scale = norm1(q) + norm1(&p) + norm1(&(a.transpose() * &p * a));
    let res = relative(&dare_residual(a, b, q, r, &p), scale);
    if res.is_nan() || res >= 1e-8 || spectral_radius(&(a - b * k)) >= 1.0 {
        return Err(LqrError::NotStabilisable);
    }
    Ok(p)
}

fn dlqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LqrError> {
    let s = r + b.transpose() * p * b;
    s.cholesky()
        .map(|c| c.solve(&(b.transpose() * p * a)))
        .ok_or(LqrError::Singular)
}

/// Continuous LQR: `K = R⁻¹BᵀP` with `P` from [`care`] (B.8, B.9).
pub fn lqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<LqrSolution, LqrError> {
    let p = care(a, b, q, r)?;
    let rinv = r
        .clone()
        .try_inverse()
        .ok_or(LqrError::RNotPositiveDefinite)?;
    let k = rinv * b.transpose() * &p;
    Ok(LqrSolution { k, p })
}

/// Discrete LQR for `x[k+1] = A x[k] + B u[k]`: `K = (R + BᵀPB)⁻¹BᵀPA` with `P` from [`dare`].
pub fn dlqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<LqrSolution, LqrError> {
    let p = dare(a, b, q, r)?;
    let k = dlqr_gain(a, b, r, &p)?;
    Ok(LqrSolution { k, p })
}

/// Zero-order-hold discretisation: `[[A_d, B_d], [0, I]] = exp([[A, B], [0, 0]]·dt)`.
pub fn zoh(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    dt: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), LqrError> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(LqrError::InvalidDt(dt));
    }
    let n = a.nrows();
    let m = b.ncols();
    if !a.is_square() || b.nrows() != n {
        return Err(LqrError::Dimension);
    }
    let mut mat = DMatrix::<f64>::zeros(n + m, n + m);
    mat.view_mut((0, 0), (n, n)).copy_from(&(a * dt));
    mat.view_mut((0, n), (n, m)).copy_from(&(b * dt));
    let e = mat.exp();
    Ok((
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(r: usize, c: usize, v: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(r, c, v)
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn scalar_care_closed_form() {
        // 2aP − b²P²/r + q = 0 → P = r(a + √(a² + b²q/r))/b².
        for &(a, b, q, r) in &[
            (1.0, 1.0, 1.0, 1.0),
            (-2.0, 0.5, 3.0, 0.1),
            (5.0, 2.0, 0.01, 10.0),
            (0.0, 300.0, 200.0, 1.0),
        ] {
            let p = care(
                &m(1, 1, &[a]),
                &m(1, 1, &[b]),
                &m(1, 1, &[q]),
                &m(1, 1, &[r]),
            )
            .unwrap();
            let want = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
            assert!(
                close(p[(0, 0)], want, 1e-10),
                "{a} {b} {q} {r}: {} vs {want}",
                p[(0, 0)]
            );
        }
    }

    #[test]
    fn scalar_dare_closed_form() {
        // P = a²P − a²b²P²/(r + b²P) + q → b²P² + (r − a²r − qb²)P − qr = 0.
        for &(a, b, q, r) in &[
            (1.0, 1.0, 1.0, 1.0),
            (1.2, 0.5, 3.0, 0.1),
            (0.5, 2.0, 0.01, 10.0),
        ] {
            let p = dare(
                &m(1, 1, &[a]),
                &m(1, 1, &[b]),
                &m(1, 1, &[q]),
                &m(1, 1, &[r]),
            )
            .unwrap();
            let bb = r - a * a * r - q * b * b;
            let want = (-bb + (bb * bb + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
            assert!(
                close(p[(0, 0)], want, 1e-10),
                "{a} {b} {q} {r}: {} vs {want}",
                p[(0, 0)]
            );
        }
        // Golden ratio: a = b = q = r = 1 gives P = (1 + √5)/2.
        let p = dare(
            &m(1, 1, &[1.0]),
            &m(1, 1, &[1.0]),
            &m(1, 1, &[1.0]),
            &m(1, 1, &[1.0]),
        )
        .unwrap();
        assert!(close(p[(0, 0)], (1.0 + 5f64.sqrt()) / 2.0, 1e-12));
    }

    #[test]
    fn double_integrator_care_known_p() {
        // ẍ = u, Q = diag(q1, q2), R = r: P = [[√(q1 k2), √(q1 r)], [√(q1 r), r k2]]
        // with k2 = √((q2 + 2√(q1 r))/r); K = [√(q1/r), k2].
        for &(q1, q2, r) in &[(1.0, 0.0, 1.0), (200.0, 10.0, 1.0), (4.0, 1.0, 0.25)] {
            let a = m(2, 2, &[0.0, 1.0, 0.0, 0.0]);
            let b = m(2, 1, &[0.0, 1.0]);
            let sol = lqr(&a, &b, &m(2, 2, &[q1, 0.0, 0.0, q2]), &m(1, 1, &[r])).unwrap();
            let k2 = ((q2 + 2.0 * (q1 * r).sqrt()) / r).sqrt();
            let p12 = (q1 * r).sqrt();
            let want = m(2, 2, &[(q1 * r).sqrt() * k2, p12, p12, r * k2]);
            assert!(
                (&sol.p - &want).norm() < 1e-9 * want.norm(),
                "{} vs {want}",
                sol.p
            );
            assert!(close(sol.k[(0, 0)], (q1 / r).sqrt(), 1e-10));
            assert!(close(sol.k[(0, 1)], k2, 1e-10));
        }
    }

    #[test]
    fn double_integrator_dare_residual_and_limit() {
        // ZOH of ẍ = u is exact: A_d = [[1, h], [0, 1]], B_d = [h²/2, h].
        let a = m(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = m(2, 1, &[0.0, 1.0]);
        let h = 0.005;
        let (ad, bd) = zoh(&a, &b, h).unwrap();
        assert!((&ad - m(2, 2, &[1.0, h, 0.0, 1.0])).norm() < 1e-15);
        assert!((&bd - m(2, 1, &[h * h / 2.0, h])).norm() < 1e-15);
        // Per-sample weights Q·h, R·h make the discrete design tend to the continuous one.
        let q = m(2, 2, &[4.0, 0.0, 0.0, 1.0]);
        let r = m(1, 1, &[1.0]);
        let d = dlqr(&ad, &bd, &(&q * h), &(&r * h)).unwrap();
        let res = dare_residual(&ad, &bd, &(&q * h), &(&r * h), &d.p);
        assert!(res.norm() < 1e-12 * d.p.norm(), "{res}");
        let c = lqr(&a, &b, &q, &r).unwrap();
        assert!(
            (&d.k - &c.k).norm() < 0.02 * c.k.norm(),
            "{} vs {}",
            d.k,
            c.k
        );
        assert!(spectral_radius(&(&ad - &bd * &d.k)) < 1.0);
    }

    #[test]
    fn unstabilisable_is_an_error() {
        // An unstable mode the input cannot reach.
        let a = m(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let b = m(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = m(1, 1, &[1.0]);
        assert!(care(&a, &b, &q, &r).is_err());
        let (ad, bd) = zoh(&a, &b, 0.01).unwrap();
        assert!(dare(&ad, &bd, &q, &r).is_err());
        // A double integrator with no input at all.
        let a = m(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = m(2, 1, &[0.0, 0.0]);
        assert!(care(&a, &b, &q, &r).is_err());
    }

    #[test]
    fn lyapunov_solves() {
        let f = m(2, 2, &[-1.0, 2.0, 0.0, -3.0]);
        let c = m(2, 2, &[1.0, 0.5, 0.5, 2.0]);
        let x = lyapunov(&f, &c).unwrap();
        let res = f.transpose() * &x + &x * &f + &c;
        assert!(res.norm() < 1e-12);
    }
}
