//! The Gaussian of the rangefinder's hit model as a table: exp(−x²/2) at 1/32 σ steps, read
//! with linear interpolation. The library's `exp` would cost more than the rest of a
//! particle's update, and a table gives the same numbers on every platform.

use crate::table::GAUSS_STEPS;

/// Points of [`GAUSS`]: 256 steps to 8σ, zeros after, to a power of two so that a masked index
/// needs no bounds check.
pub(super) const GAUSS_LEN: usize = 512;

/// [`GAUSS`]'s type.
pub(super) type GaussTable = [[f64; 2]; GAUSS_LEN];

/// exp(−x²/2) for x = k / 32, k = 0…255 (x up to 8σ), zero from k = 256 on, each with the
/// difference to the next point: [value, next − value], one 16-byte load per lookup.
pub(super) static GAUSS: std::sync::LazyLock<GaussTable> = std::sync::LazyLock::new(|| {
    let value = |k: usize| {
        let x = k as f64 / GAUSS_STEPS;
        if k < 256 { (-0.5 * x * x).exp() } else { 0.0 }
    };
    std::array::from_fn(|k| [value(k), value(k + 1) - value(k)])
});

/// exp(−x²/2) from [`GAUSS`] for x = `u` / [`GAUSS_STEPS`] (`u` a residual's position in
/// the table, see `Entry::inv_sigma_steps`), linear between its points (relative error below
/// 1.2 |x² − 1| / 8192: 1e-3 at 3σ; 0 from 8σ on): the library's `exp` would cost more than
/// the rest of a particle's update, and a table gives the same result on every platform.
/// ⌊|u|⌋ by [`floor_parts`](crate::table::floor_parts), which gives it as a float too; NaN
/// reads as 8σ (0).
#[inline(always)]
pub(super) fn gauss_at(u: f64, table: &GaussTable) -> f64 {
    let u = u.abs();
    let u = if u < 256.0 { u } else { 256.0 };
    let (k, fk) = crate::table::floor_parts(u);
    // k ≤ 256 (255.5 rounds to even): the mask only tells the compiler so.
    let [a, d] = table[k & (GAUSS_LEN - 1)];
    a + (u - fk) * d
}

#[cfg(test)]
pub(crate) fn gauss_for_test(x: f64) -> f64 {
    gauss_at(x * GAUSS_STEPS, &GAUSS)
}
