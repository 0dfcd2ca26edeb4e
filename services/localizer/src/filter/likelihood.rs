//! The measurement update's kernel: the likelihood of one rangefinder reading (an echo or
//! none) for every particle under the beam model, four particles at a time in SIMD where they
//! share a segment, the scalar path giving the same numbers bit for bit where they do not.

use wide::{f64x4, u64x4};

#[cfg(test)]
use super::gauss::GAUSS;
use super::gauss::{GAUSS_LEN, GaussTable, gauss_at};
use super::{ParticleFilter, REGIME_MARGIN_M, Seg};
use crate::table::{Entry, View, WINDOW};

/// The beam model's constants for one reading (see `update_range`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Reading {
    /// The echo's range, m (unused without an echo).
    z: f64,
    /// The particles' move to the reading's time, m.
    shift: f64,
    /// e^(−λ z): the short readings' density at z over its factor.
    decay: f64,
    /// The short readings' density at z in open pipe.
    open: f64,
    /// `open` plus the uniform part's density.
    open_rand: f64,
    /// No echo: the likelihood's change from open pipe to a wall, per unit of `p_echo`.
    wall: f64,
    /// No echo in open pipe.
    no_echo_open: f64,
    /// The rangefinder's maximum range, m: a particle expecting a reading beyond it
    /// expects no echo.
    max_range: f64,
}

/// What a particle's likelihood needs from its table entry.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Seen {
    inv_sigma_steps: f64,
    hit: f64,
    short: f64,
    p_echo: f64,
}

impl Seen {
    #[inline(always)]
    fn of(e: &Entry) -> Self {
        Self {
            inv_sigma_steps: e.inv_sigma_steps,
            hit: e.hit,
            short: e.short,
            p_echo: e.p_echo,
        }
    }

    /// As seen by a particle expecting `r` (m): beyond `max_range` no echo is expected. The
    /// table's points see what the map sees; a particle whose own straight is longer than
    /// the map's reads the wall further, and where its lookup cannot move (back past the
    /// straight's start: the sensitivity then applies linearly) the point's visibility is
    /// the map's — a particle of the true length error expected an echo the sonar could not
    /// give, and the no-echo readings on leaving a bend pinned the error to the wrong value
    /// (generated worlds 61 and 428).
    #[inline(always)]
    fn within(self, r: f64, max_range: f64) -> Self {
        let keep = f64::from(u8::from(r <= max_range));
        Self {
            hit: self.hit * keep,
            short: self.short * keep,
            p_echo: self.p_echo * keep,
            ..self
        }
    }
}

impl Reading {
    /// p(z | r) for a particle expecting `r` from a table entry with `e` (`ECHO`: a reading,
    /// else none). With an echo, per entry: hit · gauss + short · decay below the wall, the
    /// open pipe's short readings where no echo is expected, and the uniform part:
    /// p_echo (hit_norm g + short_norm decay − open) + open + rand, with the p_echo factors
    /// premultiplied in the table. Without one: the max-range spike where a wall is expected,
    /// the open pipe's "hit" where none is.
    #[inline(always)]
    fn likelihood<const ECHO: bool>(&self, r: f64, e: Seen, gauss_table: &GaussTable) -> f64 {
        if ECHO {
            let hit = e.hit * gauss_at((self.z - r) * e.inv_sigma_steps, gauss_table);
            // Branch-free (a select here compiles to a branch): which side of the wall a
            // particle is on is a coin toss near the estimate.
            let short = f64::from(u8::from(self.z <= r)) * e.short * self.decay;
            (hit + short) + (self.open_rand - e.p_echo * self.open)
        } else {
            e.p_echo * self.wall + self.no_echo_open
        }
    }
}

/// Particles per block of the measurement update (one `f64x4`: two SSE2 or NEON registers,
/// one AVX register).
pub(super) const BLOCK: usize = 4;

/// The measurement update's tables: the range table, the segments, the Gaussian.
pub(super) type Tables<'t> = (View<'t>, &'t [Seg], &'t GaussTable);

/// Multiplies the weights `w` by the likelihood of `reading` for each particle (arc length
/// `s`, length errors `err`, segment `seg`) and returns their new sum.
///
/// [`BLOCK`] particles at a time in SIMD ([`likelihood_block`]) where the block's particles
/// share a segment, the common case; only the table reads are scalar. One particle after
/// another, a particle's chain of dependent operations (segment, lookup position, table
/// index, entry, reading, Gaussian, weight) is longer than what the processor overlaps and
/// every operation is an instruction of its own. Other blocks (particles in several segments,
/// in a straight with reflectors, reading a table point of another window) take the scalar
/// path, which computes the same numbers.
pub(super) fn weigh<const ECHO: bool>(
    reading: &Reading,
    tables: Tables<'_>,
    s: &[f64],
    err: &[Vec<f64>; WINDOW],
    seg: &[u32],
    w: &mut [f64],
) -> f64 {
    let (table, segs, gauss_table) = tables;
    let n = w.len();
    let (s, seg) = (&s[..n], &seg[..n]);
    let err: [&[f64]; WINDOW] = std::array::from_fn(|j| &err[j][..n]);
    let one = |i: usize| {
        let e = std::array::from_fn(|j| err[j][i]);
        let (r, k) = expected(s[i] + reading.shift, &e, &segs[seg[i] as usize], table);
        let seen = Seen::of(table.entry(k)).within(r, reading.max_range);
        reading.likelihood::<ECHO>(r, seen, gauss_table)
    };
    let mut total = f64x4::ZERO;
    let (w4, w_rest) = w.as_chunks_mut::<BLOCK>();
    let s4 = s.as_chunks::<BLOCK>().0;
    let k4 = seg.as_chunks::<BLOCK>().0;
    let [e0, e1, e2] = err.map(|e| e.as_chunks::<BLOCK>().0);
    let blocks = w4.iter_mut().zip(s4).zip(k4).zip(e0).zip(e1).zip(e2);
    for (c, (((((w, s), k), e0), e1), e2)) in blocks.enumerate() {
        let e = [f64x4::new(*e0), f64x4::new(*e1), f64x4::new(*e2)];
        let like = match likelihood_block::<ECHO>(reading, tables, f64x4::new(*s), e, *k) {
            Some(like) => like,
            None => {
                let i = c * BLOCK;
                f64x4::new([one(i), one(i + 1), one(i + 2), one(i + 3)])
            }
        };
        let v = f64x4::new(*w) * like;
        *w = v.to_array();
        total += v;
    }
    let mut rest = 0.0;
    for (l, w) in w_rest.iter_mut().enumerate() {
        *w *= one(n - n % BLOCK + l);
        rest += *w;
    }
    total.reduce_add() + rest
}

/// The likelihoods of a block of particles (arc lengths `x`, length errors `e`, segments
/// `k`) in SIMD, the same numbers as [`expected`] and [`Reading::likelihood`] give one by
/// one; `None` for the blocks the scalar path handles (see [`weigh`]).
#[inline(always)]
pub(super) fn likelihood_block<const ECHO: bool>(
    reading: &Reading,
    (table, segs, gauss_table): Tables<'_>,
    x: f64x4,
    e: [f64x4; WINDOW],
    k: [u32; BLOCK],
) -> Option<f64x4> {
    if k.iter().any(|&kl| kl != k[0]) {
        return None;
    }
    let g = &segs[k[0] as usize];
    if g.reflectors {
        return None;
    }
    let x = x + f64x4::splat(reading.shift);
    let zero = f64x4::ZERO;
    // The lookup position and the own error the sensitivities still apply (`moved_lookup`);
    // `own` is `None` where every lookup moved (the common case in a straight: l₀ · 0 adds
    // nothing, so leaving it out gives the same numbers).
    let (at, own) = if g.straight {
        let end = f64x4::splat(g.end);
        let moved_at = x + (x - end) * e[0];
        let moved = x.simd_lt(end) & moved_at.simd_gt(f64x4::splat(g.start + REGIME_MARGIN_M));
        if moved.all() {
            (moved_at, None)
        } else {
            (moved.select(moved_at, x), Some(moved.select(zero, e[0])))
        }
    } else {
        (x, Some(e[0]))
    };
    // The nearest grid points (`View::nearest`): positions are finite, so the clamps need not
    // mind NaN.
    let at = table
        .grid(at)
        .fast_max(zero)
        .fast_min(f64x4::splat(table.last()));
    let (index, at_index) = round_parts4(at);
    // Table points of another window than the segment's: the scalar path.
    let [lo, hi] = g.window;
    if (at_index.simd_lt(f64x4::splat(lo)) | at_index.simd_gt(f64x4::splat(hi))).any() {
        return None;
    }
    let off = at - at_index;
    let entries: [&Entry; BLOCK] = [
        table.entry(index[0]),
        table.entry(index[1]),
        table.entry(index[2]),
        table.entry(index[3]),
    ];
    let field = |f: fn(&Entry) -> f64| {
        f64x4::new([f(entries[0]), f(entries[1]), f(entries[2]), f(entries[3])])
    };
    let further = field(|en| en.l[1]) * e[1] + field(|en| en.l[2]) * e[2];
    let sensitivities = match own {
        Some(own) => field(|en| en.l[0]) * own + further,
        None => further,
    };
    let r = (field(|en| en.r) + field(|en| en.slope) * off) + sensitivities;
    // `Seen::within`: beyond the maximum range no echo is expected.
    let keep = r.simd_le(f64x4::splat(reading.max_range));
    let p_echo = keep.select(field(|en| en.p_echo), zero);
    if !ECHO {
        return Some(p_echo * f64x4::splat(reading.wall) + f64x4::splat(reading.no_echo_open));
    }
    // The Gaussian (`gauss_at`), its table read per lane.
    let z = f64x4::splat(reading.z);
    let u = ((z - r) * field(|en| en.inv_sigma_steps)).abs();
    let u = u.fast_min(f64x4::splat(256.0));
    let (k, fk) = round_parts4(u - f64x4::splat(0.5));
    let ad = |l: usize| gauss_table[k[l] & (GAUSS_LEN - 1)];
    let (a0, a1, a2, a3) = (ad(0), ad(1), ad(2), ad(3));
    let gauss = f64x4::new([a0[0], a1[0], a2[0], a3[0]])
        + (u - fk) * f64x4::new([a0[1], a1[1], a2[1], a3[1]]);
    let hit = keep.select(field(|en| en.hit), zero) * gauss;
    let short =
        (z.simd_le(r) & keep).select(field(|en| en.short) * f64x4::splat(reading.decay), zero);
    Some((hit + short) + (f64x4::splat(reading.open_rand) - p_echo * f64x4::splat(reading.open)))
}

/// [`round_parts`](crate::table::round_parts) per lane: the integers as indices and as floats.
#[inline(always)]
pub(super) fn round_parts4(x: f64x4) -> ([usize; BLOCK], f64x4) {
    use crate::table::ROUND_MAGIC;
    let magic = f64x4::splat(ROUND_MAGIC);
    let t = x + magic;
    let bits = t.to_bits() - u64x4::splat(ROUND_MAGIC.to_bits());
    let b = bits.to_array();
    (
        [b[0] as usize, b[1] as usize, b[2] as usize, b[3] as usize],
        t - magic,
    )
}

/// In a straight without reflectors ending at `end`: the lookup position of a particle at `x`
/// with length error `e` for it, and whether it moved. The particle reads what the map reads
/// the lever (end − x) times e further back, x + (x − end) e, unless that would go back to
/// within `REGIME_MARGIN_M` of the straight's start (`lo` is the start plus the margin) or it
/// is past the end. (The test "back < back_max − margin" with lever end − x and back_max
/// x − start, in fewer operations.)
#[inline(always)]
pub(super) fn moved_lookup(x: f64, e: f64, end: f64, lo: f64) -> (f64, bool) {
    let moved_at = x + (x - end) * e;
    let moved = (x < end) & (moved_at > lo);
    (if moved { moved_at } else { x }, moved)
}

/// The reading a particle at `x` (its arc length moved to the reading's time, m) with length
/// errors `err` in segment `g` expects (0 with `p_echo` 0 where no echo is expected), and the
/// table entry it comes from. In a straight the particle's own length error moves the lookup
/// (exact across the geometry's kinks: a particle whose straight is (1 + e) times the map's
/// reads what the map reads lever × e further back); the straights further on enter linearly
/// through the sensitivities. (Linear for the own straight too where the move would go back
/// past the straight's start or the last reflector passed, whose geometry is another.)
///
/// Branches only on what the segment decides (reflectors; a table point in another window
/// than the particle's segment, near a segment's end): the cloud is mostly in one segment, so
/// they are predicted; the rest are selects.
#[inline(always)]
pub(super) fn expected(x: f64, err: &[f64; WINDOW], g: &Seg, table: View<'_>) -> (f64, usize) {
    let (at, moved) = if g.reflectors {
        // The lever runs to the reflector in view, the way back to the last one passed.
        let [lever, back_max] = table.lever_back(x);
        let back = lever * err[0];
        let moved = (lever > 0.0) & (back < back_max - REGIME_MARGIN_M);
        (if moved { x - back } else { x }, moved)
    } else if g.straight {
        moved_lookup(x, err[0], g.end, g.start + REGIME_MARGIN_M)
    } else {
        (x, false)
    };
    // A moved lookup has taken the own straight's error into account already.
    let own = if moved { 0.0 } else { err[0] };
    let (r, i) = table.lookup_index(at);
    let e = table.entry(i);
    if e.base == g.base {
        (r + (e.l[0] * own + e.l[1] * err[1] + e.l[2] * err[2]), i)
    } else {
        (r + shifted(e, g.base, moved, err), i)
    }
}

/// The sensitivities' part of the reading where the table point's window (from `e.base`) is
/// not the particle's (from `base`): window positions shifted by the difference, errors outside
/// the particle's window (and its own straight's, if `moved`) left out.
#[inline(never)]
pub(super) fn shifted(e: &Entry, base: u32, moved: bool, err: &[f64; WINDOW]) -> f64 {
    let first = i64::from(moved);
    let dq = i64::from(e.base) - i64::from(base);
    let mut r = 0.0;
    for (j, &l) in e.l.iter().enumerate() {
        let q = j as i64 + dq;
        if (first..WINDOW as i64).contains(&q) {
            r += l * err[q as usize];
        }
    }
    r
}

impl ParticleFilter {
    /// The beam model's constants for the echo `z` (`None`: no echo), particles moved by
    /// `shift`. Outcomes: an echo where the geometry gives one (hit, short, random), an echo
    /// in open pipe (short or random), no echo where a wall is expected (the max-range spike
    /// and the uniform part's density at max range: a missing echo is a max-range reading),
    /// no echo in open pipe (the "hit" of open pipe, plus the same).
    pub(super) fn reading(&self, z: Option<f64>, shift: f64) -> Reading {
        let c = &self.cfg;
        let rand = c.z_rand / self.max_range_m;
        let no_echo_wall = c.z_max + rand;
        let no_echo_open = c.z_hit + c.z_max + rand;
        let open_short =
            c.z_short * c.lambda_short / (1.0 - (-c.lambda_short * self.max_range_m).exp());
        let decay = z.map_or(0.0, |z| (-c.lambda_short * z).exp());
        let open = open_short * decay;
        Reading {
            z: z.unwrap_or(0.0),
            shift,
            decay,
            open,
            open_rand: open + rand,
            wall: no_echo_wall - no_echo_open,
            no_echo_open,
            max_range: self.max_range_m,
        }
    }

    /// For the tests: each block of particles' SIMD likelihoods of the echo `z` (`None`: no
    /// echo) with the particles moved by `shift`, against the scalar path's, bit for bit;
    /// panics on a difference, returns the number of blocks the SIMD path took.
    #[cfg(test)]
    pub(crate) fn check_simd_likelihoods(&self, z: Option<f64>, shift: f64) -> usize {
        let reading = self.reading(z, shift);
        let tables = (self.table.view(), &self.segs.0[..], &*GAUSS);
        let c = &self.cloud;
        let mut simd = 0;
        for i in (0..self.n - self.n % BLOCK).step_by(BLOCK) {
            let lanes = |v: &[f64]| f64x4::new(std::array::from_fn(|l| v[i + l]));
            let e = [lanes(&c.err[0]), lanes(&c.err[1]), lanes(&c.err[2])];
            let k = std::array::from_fn(|l| c.seg[i + l]);
            let block = if z.is_some() {
                likelihood_block::<true>(&reading, tables, lanes(&c.s), e, k)
            } else {
                likelihood_block::<false>(&reading, tables, lanes(&c.s), e, k)
            };
            let Some(block) = block else { continue };
            simd += 1;
            for (l, &like) in block.to_array().iter().enumerate() {
                let p = c.get(i + l);
                let (table, segs, gauss) = tables;
                let (r, j) = expected(p.s + shift, &p.err, &segs[p.seg as usize], table);
                let seen = Seen::of(table.entry(j)).within(r, reading.max_range);
                let one = if z.is_some() {
                    reading.likelihood::<true>(r, seen, gauss)
                } else {
                    reading.likelihood::<false>(r, seen, gauss)
                };
                assert_eq!(like.to_bits(), one.to_bits(), "particle {}: {p:?}", i + l);
            }
        }
        simd
    }
}
