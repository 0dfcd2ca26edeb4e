//! The filter's deterministic random numbers: xoshiro256++ (Blackman & Vigna, 2019) seeded
//! through SplitMix64, with uniform doubles from the top 53 bits and normal deviates by
//! Box–Muller (both of a pair used). Written out here (30 lines) rather than taken from `rand`:
//! the stream must stay bit-identical across dependency updates, because the same seed and
//! inputs must give the same estimates (replays, tests).

use std::f64::consts::TAU;

/// xoshiro256++ with a Box–Muller normal generator.
#[derive(Debug, Clone)]
pub(crate) struct Rng {
    s: [u64; 4],
    spare: Option<f64>,
}

impl Rng {
    /// A generator whose state is four SplitMix64 outputs of `seed` (never all zero).
    pub(crate) fn new(seed: u64) -> Self {
        let mut split = pipebot_core::SplitMix64::new(seed);
        let s = [
            split.next_u64(),
            split.next_u64(),
            split.next_u64(),
            split.next_u64(),
        ];
        Self { s, spare: None }
    }

    /// The next 64 random bits.
    #[inline]
    pub(crate) fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    #[inline]
    pub(crate) fn unit(&mut self) -> f64 {
        // Through i64: one instruction on x86-64 (u64 → f64 is a sequence).
        ((self.next_u64() >> 11) as i64) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Four independent uniforms in [−1, 1) from two draws, 32 bits each (the motion update's
    /// white noise: half the generator's work per particle; 2³² levels are far finer than the
    /// noise needs). Each 32-bit half becomes the top of the mantissa of a number in [1, 2),
    /// mapped by 2x − 3 (exact): integer shifts and an or, which SIMD has, where it has no
    /// integer-to-float conversion (x86-64 before AVX-512).
    #[inline(always)]
    pub(crate) fn symmetric4(&mut self) -> wide::f64x4 {
        use wide::{f64x4, u64x4};
        let (a, b) = (self.next_u64(), self.next_u64());
        let halves = u64x4::new([a & 0xFFFF_FFFF, a >> 32, b & 0xFFFF_FFFF, b >> 32]);
        let one = f64x4::from_bits((halves << 20) | u64x4::splat(0x3FF0_0000_0000_0000));
        one * f64x4::splat(2.0) - f64x4::splat(3.0)
    }

    /// [`Rng::symmetric4`]'s mapping for one draw in scalar code: the reference its test
    /// compares with.
    #[cfg(test)]
    fn symmetric_pair(&mut self) -> [f64; 2] {
        const ONE: u64 = 0x3FF0_0000_0000_0000;
        let b = self.next_u64();
        let lo = f64::from_bits(((b & 0xFFFF_FFFF) << 20) | ONE);
        let hi = f64::from_bits(((b >> 32) << 20) | ONE);
        [lo * 2.0 - 3.0, hi * 2.0 - 3.0]
    }

    /// A standard normal deviate.
    pub(crate) fn gaussian(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1 = 1.0 - self.unit(); // (0, 1]: ln is finite
        let u2 = self.unit();
        let r = (-2.0 * u1.ln()).sqrt();
        let (sn, cs) = (TAU * u2).sin_cos();
        self.spare = Some(r * sn);
        r * cs
    }

    /// A normal deviate of standard deviation `sd`, clipped to ±`clip` standard deviations.
    pub(crate) fn gaussian_clipped(&mut self, sd: f64, clip: f64) -> f64 {
        sd * self.gaussian().clamp(-clip, clip)
    }
}

#[cfg(test)]
mod tests {
    use super::Rng;

    #[test]
    fn symmetric4_is_uniform_and_independent() {
        let mut g = Rng::new(11);
        let n = 100_000;
        let (mut sum, mut sq, mut cross) = ([0.0f64; 4], [0.0f64; 4], [0.0f64; 3]);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for _ in 0..n {
            let u = g.symmetric4().to_array();
            for k in 0..4 {
                sum[k] += u[k];
                sq[k] += u[k] * u[k];
                lo = lo.min(u[k]);
                hi = hi.max(u[k]);
            }
            for k in 0..3 {
                cross[k] += u[k] * u[k + 1];
            }
        }
        let m = f64::from(n);
        for k in 0..4 {
            assert!((sum[k] / m).abs() < 0.01, "{}", sum[k] / m);
            assert!((sq[k] / m - 1.0 / 3.0).abs() < 0.005, "{}", sq[k] / m);
        }
        for c in cross {
            assert!((c / m).abs() < 0.005, "{}", c / m);
        }
        assert!(lo >= -1.0 && hi < 1.0 && lo < -0.999 && hi > 0.999);
        // The SIMD mapping is the scalar one, bit for bit.
        let (mut a, mut b) = (Rng::new(5), Rng::new(5));
        for _ in 0..1000 {
            let four = a.symmetric4().to_array().map(f64::to_bits);
            let [p, q] = [b.symmetric_pair(), b.symmetric_pair()];
            assert_eq!(four, [p[0], p[1], q[0], q[1]].map(f64::to_bits));
        }
    }

    #[test]
    fn reference_stream_and_moments() {
        // xoshiro256++ from the state {1, 2, 3, 4}: the reference implementation's first
        // outputs.
        let mut r = Rng {
            s: [1, 2, 3, 4],
            spare: None,
        };
        assert_eq!(r.next_u64(), 41_943_041);
        assert_eq!(r.next_u64(), 58_720_359);
        assert_eq!(r.next_u64(), 3_588_806_011_781_223);

        let mut g = Rng::new(7);
        let n = 200_000;
        let (mut sum, mut sq, mut u_sum) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let z = g.gaussian();
            sum += z;
            sq += z * z;
            u_sum += g.unit();
        }
        let n = f64::from(n);
        assert!((sum / n).abs() < 0.01, "{}", sum / n);
        assert!((sq / n - 1.0).abs() < 0.01, "{}", sq / n);
        assert!((u_sum / n - 0.5).abs() < 0.005);
        // Same seed, same stream.
        let (mut a, mut b) = (Rng::new(3), Rng::new(3));
        for _ in 0..100 {
            assert_eq!(a.gaussian().to_bits(), b.gaussian().to_bits());
        }
    }
}
