//! The expected-range lookup table: the route crate's beam geometry
//! ([`RouteMap::expected_range_m`]) sampled over arc length once at construction, with each
//! reading's slope, its sensitivity to the lengths of the straights its beam runs along, the
//! levers of the straights, the soft edges of what is seen and the beam model's per-reading
//! constants (see the crate docs), so that an update costs two table reads per particle.
//!
//! Sensitivities: a particle carries its own relative length errors e for the straight it is in
//! (or the next one) and the two after ([`WINDOW`]); ℓⱼ = ∂r/∂eⱼ is computed here by lengthening
//! each straight of the map by 1 % (text round trip through the map's canonical TOML, the only
//! way to build a [`RouteMap`]) and differencing. Straights further along the beam than the
//! window (rare: a beam through three straights and two straight-on tees) enter as extra hit
//! spread σ_map ℓ instead.

use pipebot_route::{RouteMap, SegmentKind};

/// Straights whose length errors a particle carries: the one it is in (or, inside a
/// configuration, the next one) and the following ones.
pub(crate) const WINDOW: usize = 3;

/// Grid step of the table, m.
pub(crate) const TABLE_STEP_M: f64 = 0.005;

/// Largest number of table entries (80 bytes each, plus 16 of levers): longer routes get a
/// coarser grid.
const MAX_ENTRIES: usize = 1 << 20;

/// Steps per standard deviation of the measurement update's Gaussian table (a power of two).
pub(crate) const GAUSS_STEPS: f64 = 32.0;

/// Relative lengthening used to difference the readings.
const EPSILON: f64 = 0.01;

/// Straights further along the beam than the window that still count as extra spread.
const EXTRA: usize = 3;

/// How well the map's geometry places a reading along the route, m: where the reading changes
/// fast with s (inside a bend, the beam sweeping the exit straight's wall; a reflector coming
/// into view) a hit spreads by |dr/ds| times this, and across a jump by half the jump. Without
/// it a single reading at such a transition would pin s to a millimetre on the strength of an
/// idealised geometry and starve the particle cloud.
const GEOMETRY_SD_M: f64 = 0.01;

/// One grid point, 80 bytes (f64 throughout: conversions would cost more than the cache; the
/// particle cloud touches a few dozen neighbouring points per update, which stay in L1).
///
/// Every field is finite, also where no echo is expected (`r` 0, `p_echo`, `hit` and `short`
/// 0 there), so that the likelihood is one branch-free expression for every particle.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Entry {
    /// The map's expected reading, m; 0 where no echo is expected (`p_echo` 0).
    pub r: f64,
    /// Its change per grid step where it is continuous (0 across a jump), m.
    pub slope: f64,
    /// ∂r/∂e of the window's straights `base`, `base + 1`, `base + 2`, m.
    pub l: [f64; WINDOW],
    /// Ordinal (among the straights) of the window's first straight at this point.
    pub base: u32,
    /// [`GAUSS_STEPS`] / σ of a hit (σ_hit and the straights beyond the window), 1/m: a
    /// residual times this is the Gaussian table's position (a power of two, so the same
    /// numbers as scaling the residual by 1 / σ first).
    pub inv_sigma_steps: f64,
    /// `p_echo` z_hit / (σ √(2π) η): the hit density's factor, η its truncation to [0, max],
    /// 1/m (premultiplied: one multiplication less per particle).
    pub hit: f64,
    /// `p_echo` z_short λ / (1 − e^(−λ r)): the short readings' factor below a wall, 1/m.
    pub short: f64,
    /// Probability that the geometry gives an echo here at all: 1 (0) farther than a few
    /// [`GEOMETRY_SD_M`] inside (outside) the stretch where the map sees a wall, a normal CDF
    /// of the distance to the stretch's end in between (where the reading is borrowed from
    /// the nearest point that sees the wall); 0 where it is below 1e-6.
    pub p_echo: f64,
}

/// The beam model's weights (normalised to sum 1) and parameters.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BeamParams {
    pub sigma_hit_m: f64,
    pub z_hit: f64,
    pub z_short: f64,
    pub z_max: f64,
    pub z_rand: f64,
    pub lambda_short: f64,
    pub max_range_m: f64,
    pub map_error_fraction: f64,
}

/// The table over arc length.
#[derive(Debug, Clone)]
pub(crate) struct RangeTable {
    step: f64,
    inv_step: f64,
    /// Index of the last entry, as a float (the lookup's upper clamp).
    last: f64,
    /// The grid points' data.
    entries: Vec<Entry>,
    /// In a straight: how far the reading's distance runs along this straight, m — to the
    /// reflector if it lies in the straight (an obstacle), else to the straight's end
    /// (min(r, rest of the straight)); 0 in a configuration. A particle whose straight is
    /// (1 + e) times the map's reads what the map reads `lever × e` further back. Then the
    /// distance back to the last reflector passed (or the straight's start), m: the effective
    /// position never goes back past it.
    lever_back: Vec<[f64; 2]>,
    /// For each straight (by ordinal), the first arc length from which a particle's error for
    /// it has shaped the particle: where a reading first depends on it, or the straight's
    /// start, m (infinite past the last straight).
    seen_from: Vec<f64>,
}

/// 2⁵² + 2⁵¹: added to a number in [0, 2⁵¹) it leaves that number rounded to an integer in
/// the low mantissa bits (the hardware's round-to-nearest), without Rust's saturating
/// float-to-int cast (five instructions).
pub(crate) const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// `x` rounded to the nearest integer, for 0 ≤ x < 2⁵¹ (ties to even), as an index and as a
/// float (exact: the magic number's subtraction; no int-to-float conversion either).
#[inline(always)]
pub(crate) fn round_parts(x: f64) -> (usize, f64) {
    let t = x + ROUND_MAGIC;
    (
        (t.to_bits() - ROUND_MAGIC.to_bits()) as usize,
        t - ROUND_MAGIC,
    )
}

/// ⌊x⌋ for 0 ≤ x < 2⁵¹, give or take one at exact integers (ties round to even), which the
/// callers' linear interpolation does not mind; as an index and as a float. (x − ½ rounded:
/// in [−½, 0) that is 0, ties to even included, so no clamp at 0 is needed.)
#[inline(always)]
pub(crate) fn floor_parts(x: f64) -> (usize, f64) {
    round_parts(x - 0.5)
}

/// `x` rounded to the nearest integer, for 0 ≤ x < 2⁵¹ (ties to even).
#[cfg(test)]
pub(crate) fn round_index(x: f64) -> usize {
    round_parts(x).0
}

/// ⌊x⌋ as [`floor_parts`] gives it.
#[cfg(test)]
pub(crate) fn floor_index(x: f64) -> usize {
    floor_parts(x).0
}

/// Index of each segment's window base: the ordinal of the first straight at or after it.
pub(crate) fn window_bases(route: &RouteMap) -> Vec<u32> {
    let segs = route.segments();
    let mut bases = vec![0u32; segs.len()];
    let mut next = segs
        .iter()
        .filter(|s| matches!(s.kind, SegmentKind::Straight(_)))
        .count() as u32;
    for (k, seg) in segs.iter().enumerate().rev() {
        if matches!(seg.kind, SegmentKind::Straight(_)) {
            next -= 1;
        }
        bases[k] = next;
    }
    bases
}

/// Complementary error function (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let r = poly * (-z * z).exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Standard normal CDF.
fn phi(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

/// The map with straight `segment` (a segment index) lengthened by the factor `1 + EPSILON`
/// (its listed reflectors with it); `None` if the text does not read back (never expected:
/// lengthening keeps every stop distance valid).
fn lengthened(route: &RouteMap, segment: usize) -> Option<RouteMap> {
    let factor = 1.0 + EPSILON;
    let text = route.to_toml_string();
    let mut out = String::with_capacity(text.len() + 64);
    let mut index: Option<usize> = None;
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("[[segment]]") {
            index = Some(index.map_or(0, |i| i + 1));
        } else if t.starts_with("[end]") {
            index = None;
        } else if index == Some(segment) {
            if let Some(v) = t.strip_prefix("length_m = ")
                && let Ok(x) = v.trim().parse::<f64>()
            {
                out.push_str(&format!("length_m = {:?}\n", x * factor));
                continue;
            }
            if let Some(v) = t.strip_prefix("obstacles_at_m = [") {
                let list: Vec<String> = v
                    .trim_end_matches(']')
                    .split(',')
                    .filter_map(|x| x.trim().parse::<f64>().ok())
                    .map(|x| format!("{:?}", x * factor))
                    .collect();
                out.push_str(&format!("obstacles_at_m = [{}]\n", list.join(", ")));
                continue;
            }
        }
        out.push_str(line);
        out.push('\n');
    }
    RouteMap::from_toml_str(&out, "lengthened").ok()
}

impl RangeTable {
    /// Samples the geometry of `route` for a cone of `half_angle_rad` over [0, `s_max`].
    pub(crate) fn build(route: &RouteMap, half_angle_rad: f64, s_max: f64, p: &BeamParams) -> Self {
        let s_max = s_max.max(0.0);
        let mut step = TABLE_STEP_M;
        if s_max / step > (MAX_ENTRIES - 2) as f64 {
            step = s_max / (MAX_ENTRIES - 2) as f64;
        }
        let n = (s_max / step).ceil() as usize + 2;
        let max = p.max_range_m;
        let at = |i: usize| (i as f64 * step).min(s_max);
        let clamp_s = |s: f64| s.min(route.total_length_m());
        let bases = window_bases(route);
        let base_at = |s: f64| route.segment_index_at(clamp_s(s)).map_or(0, |k| bases[k]);
        let mut r = vec![f64::NAN; n];
        let mut base = vec![0u32; n];
        for i in 0..n {
            let s = at(i);
            r[i] = route
                .expected_range_m(clamp_s(s), half_angle_rad, max)
                .unwrap_or(f64::NAN);
            base[i] = base_at(s);
        }
        // Sensitivities to each straight, from the map with that straight lengthened.
        let mut l = vec![[0.0f64; WINDOW]; n];
        let mut extra_var = vec![0.0f64; n];
        let straights: Vec<usize> = route
            .segments()
            .iter()
            .enumerate()
            .filter(|(_, s)| matches!(s.kind, SegmentKind::Straight(_)))
            .map(|(k, _)| k)
            .collect();
        for (ord, &k) in straights.iter().enumerate() {
            let seg = &route.segments()[k];
            let Some(long) = lengthened(route, k) else {
                continue;
            };
            let len = seg.length_m();
            let cap = 1.5 * len + 0.05;
            let from = ((seg.start_m - 2.0 * max - 1.0).max(0.0) / step).floor() as usize;
            let to = ((seg.end_m / step).ceil() as usize + 1).min(n);
            for i in from..to {
                let s = clamp_s(at(i));
                let b = base[i] as usize;
                if ord < b || ord >= b + WINDOW + EXTRA || !r[i].is_finite() {
                    continue;
                }
                let s_long = if s >= seg.start_m {
                    if s >= seg.end_m {
                        continue;
                    }
                    seg.start_m + (s - seg.start_m) * (1.0 + EPSILON)
                } else {
                    s
                };
                let Some(r_long) = long.expected_range_m(s_long, half_angle_rad, max) else {
                    continue;
                };
                let d = (r_long - r[i]) / EPSILON;
                if !d.is_finite() || d.abs() > cap {
                    continue; // a jump (a reflector passing in or out of view), not a slope
                }
                let j = ord - b;
                if j < WINDOW {
                    l[i][j] = d;
                } else {
                    extra_var[i] += (p.map_error_fraction * d).powi(2);
                }
            }
        }
        // Spread from the geometry's steepness.
        for i in 0..n {
            if !r[i].is_finite() {
                continue;
            }
            let mut var = 0.0f64;
            for j in [i.wrapping_sub(1), i + 1] {
                if let Some(&rj) = r.get(j)
                    && rj.is_finite()
                {
                    let d = (rj - r[i]).abs();
                    let v = if d > 3.0 * step {
                        (d / 2.0).powi(2)
                    } else {
                        (d / step * GEOMETRY_SD_M).powi(2)
                    };
                    var = var.max(v);
                }
            }
            extra_var[i] += var;
        }
        // Soft edges of the stretches that see a wall: distance of each point to the nearest
        // change between echo and no echo, and the nearest point that sees the wall.
        let visible: Vec<bool> = r.iter().map(|x| x.is_finite()).collect();
        let mut edge = vec![f64::INFINITY; n];
        let mut donor = vec![usize::MAX; n];
        let reach = (4.0 * GEOMETRY_SD_M / step).ceil() as usize + 1;
        for i in 1..n {
            if visible[i] != visible[i - 1] {
                // The edge lies half-way between i − 1 and i.
                let lit = if visible[i] { i } else { i - 1 };
                for k in i.saturating_sub(reach)..(i + reach).min(n) {
                    let d = ((k as f64) - (i as f64 - 0.5)).abs() * step;
                    if d < edge[k] {
                        edge[k] = d;
                        donor[k] = lit;
                    }
                }
            }
        }
        // Levers of the current straight.
        let mut lever = vec![0.0f64; n];
        let mut back = vec![0.0f64; n];
        for seg in route.segments() {
            let SegmentKind::Straight(st) = &seg.kind else {
                continue;
            };
            let from = (seg.start_m / step).ceil() as usize;
            let to = ((seg.end_m / step).ceil() as usize).min(n);
            for i in from..to {
                let s = at(i);
                if s < seg.start_m || s >= seg.end_m {
                    continue;
                }
                let local = s - seg.start_m;
                let prev = st
                    .obstacles_at_m
                    .iter()
                    .copied()
                    .filter(|&x| x < local)
                    .fold(0.0f64, f64::max);
                back[i] = local - prev;
                if r[i].is_finite() {
                    lever[i] = r[i].min(seg.end_m - s).max(0.0);
                }
            }
        }
        let mut r_out = Vec::with_capacity(n);
        let mut entries = Vec::with_capacity(n);
        for i in 0..n {
            let (src, p_echo) = if visible[i] {
                (i, phi(edge[i] / GEOMETRY_SD_M))
            } else if donor[i] != usize::MAX {
                (donor[i], phi(-edge[i] / GEOMETRY_SD_M))
            } else {
                (i, 0.0)
            };
            let ri = r[src];
            let sigma = (p.sigma_hit_m * p.sigma_hit_m + extra_var[src]).sqrt();
            let (hit_norm, short_norm) = if ri.is_finite() {
                let trunc = (phi((max - ri) / sigma) - phi(-ri / sigma)).max(1e-3);
                let hit = p.z_hit / (sigma * (std::f64::consts::TAU).sqrt() * trunc);
                let short =
                    p.z_short * p.lambda_short / (1.0 - (-p.lambda_short * ri.max(1e-3)).exp());
                (hit, short)
            } else {
                (0.0, 0.0)
            };
            let seen = p_echo > 1e-6;
            r_out.push(if seen { ri } else { f64::NAN });
            let p_echo = if seen { p_echo } else { 0.0 };
            entries.push(Entry {
                r: 0.0,
                slope: 0.0,
                l: l[src],
                base: base[i],
                inv_sigma_steps: GAUSS_STEPS / sigma,
                hit: p_echo * hit_norm,
                short: p_echo * short_norm,
                p_echo,
            });
        }
        // Readings and their slopes per step (central where continuous on both sides).
        let continuous = |a: f64, b: f64| (b - a).abs() < 3.0 * step;
        for i in 0..n {
            let ri = r_out[i];
            let before = (i > 0 && continuous(r_out[i - 1], ri)).then(|| ri - r_out[i - 1]);
            let after = (i + 1 < n && continuous(ri, r_out[i + 1])).then(|| r_out[i + 1] - ri);
            let slope = match (before, after) {
                (Some(a), Some(b)) => (a + b) / 2.0,
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => 0.0,
            };
            // No echo: 0 with `p_echo` 0 (a NaN would poison the branch-free likelihood).
            entries[i].r = if ri.is_finite() { ri } else { 0.0 };
            entries[i].slope = slope;
        }
        let mut seen_from = vec![f64::INFINITY; straights.len() + WINDOW + 1];
        for (ord, &k) in straights.iter().enumerate() {
            seen_from[ord] = route.segments()[k].start_m;
        }
        for i in 0..n {
            for (j, &x) in l[i].iter().enumerate() {
                let ord = base[i] as usize + j;
                if x != 0.0 && ord < seen_from.len() {
                    seen_from[ord] = seen_from[ord].min(at(i));
                }
            }
        }
        let lever_back = lever.iter().zip(&back).map(|(&l, &b)| [l, b]).collect();
        Self {
            step,
            inv_step: 1.0 / step,
            last: (n - 1) as f64,
            entries,
            lever_back,
            seen_from,
        }
    }

    /// Grid step, m.
    pub(crate) fn step_m(&self) -> f64 {
        self.step
    }

    /// Number of entries.
    pub(crate) fn len(&self) -> usize {
        self.entries.len()
    }

    /// First and last index of the entries whose window starts at straight `base`, as floats
    /// ([1, 0] if there are none). The window bases grow along the route, so they are one
    /// stretch.
    pub(crate) fn window(&self, base: u32) -> [f64; 2] {
        let first = self.entries.iter().position(|e| e.base == base);
        let last = self.entries.iter().rposition(|e| e.base == base);
        match (first, last) {
            (Some(a), Some(b)) => [a as f64, b as f64],
            _ => [1.0, 0.0],
        }
    }

    /// The table as the hot loops read it (see [`View`]).
    #[inline]
    pub(crate) fn view(&self) -> View<'_> {
        View {
            entries: &self.entries,
            lever_back: &self.lever_back,
            inv_step: self.inv_step,
            last: self.last,
        }
    }

    /// The reading at `s` (the nearest grid point's, along its slope; 0 where `p_echo` is 0)
    /// and that point's entry.
    #[inline]
    pub(crate) fn lookup(&self, s: f64) -> (f64, &Entry) {
        self.view().lookup(s)
    }

    /// Whether a particle at `s` with window base `base` has been shaped by its error `j`.
    #[inline]
    pub(crate) fn seen(&self, base: u32, j: usize, s: f64) -> bool {
        self.seen_from
            .get(base as usize + j)
            .is_some_and(|&from| s >= from)
    }

    /// The lever and the distance back at the grid point nearest `s` (see the field), m.
    #[inline]
    pub(crate) fn lever_back(&self, s: f64) -> [f64; 2] {
        self.view().lever_back(s)
    }
}

/// The table's slices and constants copied out of it: a loop over the particles that reads
/// them from locals keeps them in registers, where the same loop through `&RangeTable` reloads
/// them after every store of a weight (the compiler cannot tell that the store does not
/// change the table).
#[derive(Debug, Clone, Copy)]
pub(crate) struct View<'t> {
    entries: &'t [Entry],
    lever_back: &'t [[f64; 2]],
    inv_step: f64,
    /// Index of the last entry, as a float.
    last: f64,
}

impl<'t> View<'t> {
    /// The grid point nearest `s` (clamped to the table; NaN: the first) and the offset of `s`
    /// from it, in steps (within ±½). The clamps are selects (`maxsd`/`minsd`), the rounding
    /// [`round_parts`].
    #[inline(always)]
    fn nearest(&self, s: f64) -> (usize, f64) {
        let x = s * self.inv_step;
        let x = if x > 0.0 { x } else { 0.0 };
        let x = if x < self.last { x } else { self.last };
        let (i, fi) = round_parts(x);
        (i, x - fi)
    }

    /// The reading at `s` (the nearest grid point's, along its slope; 0 where `p_echo` is 0)
    /// and that point's entry.
    #[inline(always)]
    pub(crate) fn lookup(&self, s: f64) -> (f64, &'t Entry) {
        let (r, i) = self.lookup_index(s);
        (r, &self.entries[i])
    }

    /// As [`View::lookup`], with the entry's index.
    #[inline(always)]
    pub(crate) fn lookup_index(&self, s: f64) -> (f64, usize) {
        let (i, off) = self.nearest(s);
        let e = &self.entries[i];
        (e.r + e.slope * off, i)
    }

    /// Entry `i`.
    #[inline(always)]
    pub(crate) fn entry(&self, i: usize) -> &'t Entry {
        &self.entries[i]
    }

    /// Arc lengths in grid steps.
    #[inline(always)]
    pub(crate) fn grid(&self, s: wide::f64x4) -> wide::f64x4 {
        s * wide::f64x4::splat(self.inv_step)
    }

    /// Index of the last entry, as a float.
    #[inline(always)]
    pub(crate) fn last(&self) -> f64 {
        self.last
    }

    /// The lever and the distance back at the grid point nearest `s`, m (see
    /// [`RangeTable::lever_back`]).
    #[inline(always)]
    pub(crate) fn lever_back(&self, s: f64) -> [f64; 2] {
        self.lever_back[self.nearest(s).0]
    }
}
