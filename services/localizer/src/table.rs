//! The expected-range lookup table: the route crate's beam geometry
//! ([`RouteMap::expected_range_m`]) sampled over arc length once at construction, with each
//! reading's slope, its sensitivity to the lengths of the straights its beam runs along, the
//! levers of the straights, the soft edges of what is seen and the beam model's per-reading
//! constants (see the crate docs), so that an update costs two table reads per particle.
//!
//! Sensitivities: a particle carries its own relative length errors e for the straight it is in
//! (or the next one) and the two after ([`WINDOW`]); ℓⱼ = ∂r/∂eⱼ is computed here by lengthening
//! each straight of the map by 1 % and differencing. The lengthened map is never built: the
//! beam is walked over the map's own segments with that one straight (and its reflectors)
//! scaled ([`lengthened_range_m`], the same arithmetic as the route crate's beam on the
//! re-parsed map, to float rounding), so the build is linear in the route's length and number
//! of straights, and no straight is skipped near the route crate's length limits (a map
//! lengthened by 1 % may exceed them). Straights further along the beam than the window (rare:
//! a beam through three straights and two straight-on tees) enter as extra hit spread σ_map ℓ
//! instead.

use pipebot_route::{RouteMap, Segment, SegmentKind, TeeEntry, TeeExit};

/// Straights whose length errors a particle carries: the one it is in (or, inside a
/// configuration, the next one) and the following ones.
pub(crate) const WINDOW: usize = 3;

/// Grid step of the table, m.
pub(crate) const TABLE_STEP_M: f64 = 0.005;

/// Largest number of table entries (80 bytes each, plus 16 of levers: 48 MiB, which the
/// build does not exceed either): longer routes get a coarser grid, 5 mm up to 2.6 km, 9.5 mm
/// at 5 km, 1.9 cm at the route crate's 10 km limit, so that loading a route and setting up
/// the localizer stays within 64 MB (docs/scale.md).
pub(crate) const MAX_ENTRIES: usize = 1 << 19;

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

/// Where the table's lengthened readings come from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Lengthening {
    /// [`lengthened_range_m`]: the beam walked over the map with one straight scaled.
    Walk,
    /// The map re-parsed with one straight lengthened, for each straight (quadratic; the
    /// tests' reference).
    #[cfg(test)]
    Reparse,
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
/// (its listed reflectors with it), through a text round trip; `None` if the text does not
/// read back (a map within 1 % of the route crate's length limits). The reference of the
/// tests for [`lengthened_range_m`] (the build used it until the table grew quadratically in
/// the number of straights).
#[cfg(test)]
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

/// Below this remaining bend angle (rad) the beam is taken to look down the exit straight
/// (the route crate's value).
const ANGLE_EPSILON_RAD: f64 = 1e-9;

/// The map with one straight's length (and its reflectors' distances) scaled, as the beam
/// walk sees it: every other segment is the map's own.
struct Scaled<'a> {
    segs: &'a [Segment],
    /// Segment index of the scaled straight.
    k: usize,
    factor: f64,
    /// Its scaled length, m (what a re-parsed map's `length_m` would hold).
    len_k: f64,
    /// Its scaled extent `end_m − start_m`, m.
    extent_k: f64,
    cap_after_m: Option<f64>,
}

impl Scaled<'_> {
    fn extent(&self, i: usize) -> f64 {
        if i == self.k {
            self.extent_k
        } else {
            self.segs[i].length_m()
        }
    }

    /// [`RouteMap::wall_ahead_within`] from segment `first`, `local` m into it.
    fn centre(&self, first: usize, local: f64, max_range_m: f64) -> Option<f64> {
        if max_range_m.is_nan() {
            return None;
        }
        let within = |d: f64| (d.is_finite() && d <= max_range_m).then_some(d.max(0.0));
        let mut d = 0.0_f64;
        let mut best = f64::INFINITY;
        for (i, seg) in self.segs.iter().enumerate().skip(first) {
            if d >= best || d > max_range_m {
                return within(best);
            }
            let local = if i == first {
                local.clamp(0.0, self.extent(i))
            } else {
                0.0
            };
            match &seg.kind {
                SegmentKind::Straight(st) => {
                    let (f, length) = if i == self.k {
                        (self.factor, self.len_k)
                    } else {
                        (1.0, st.length_m)
                    };
                    let obstacles = &st.obstacles_at_m;
                    let j = obstacles.partition_point(|&x| x * f < local);
                    if let Some(&x) = obstacles.get(j) {
                        return within(best.min(d + x * f - local));
                    }
                    d += length - local;
                }
                SegmentKind::Bend(b) => {
                    let r = b.radius_m;
                    let ro = r + seg.diameter_m / 2.0;
                    let remaining = b.angle_deg.to_radians() - local / r;
                    if remaining <= ANGLE_EPSILON_RAD {
                        continue;
                    }
                    let reach = (ro * ro - r * r).max(0.0).sqrt();
                    if remaining >= reach.atan2(r) {
                        return within(best.min(d + reach));
                    }
                    let side = (ro - r * remaining.cos()) / remaining.sin();
                    best = best.min(d + side);
                    d += 2.0 * r * (remaining / 2.0).sin();
                }
                SegmentKind::Tee(t) => match (t.entry, t.exit) {
                    (TeeEntry::Run, TeeExit::Straight) => d += self.extent(i) - local,
                    (TeeEntry::Run, _) => return within(best),
                    (TeeEntry::Branch, _) => {
                        let run = seg.diameter_m;
                        let len = self.extent(i);
                        let phi = if len > 0.0 {
                            std::f64::consts::FRAC_PI_2 * local / len
                        } else {
                            0.0
                        };
                        let cos = phi.cos();
                        if cos <= ANGLE_EPSILON_RAD {
                            return within(best);
                        }
                        let hit = (run - run / 2.0 * phi.sin()) / cos;
                        return within(best.min(d + hit));
                    }
                },
            }
        }
        if let Some(cap) = self.cap_after_m {
            best = best.min(d + cap);
        }
        within(best)
    }

    /// The route crate's cone-edge hit on the first bend ahead (see its `beam` module), from
    /// segment `first`, `local` m into it.
    fn cone(&self, first: usize, local: f64, half_angle_rad: f64, max_range_m: f64) -> Option<f64> {
        if half_angle_rad.is_nan() || half_angle_rad <= 0.0 || max_range_m.is_nan() {
            return None;
        }
        let mut d = 0.0_f64;
        for (i, seg) in self.segs.iter().enumerate().skip(first) {
            if d > max_range_m {
                return None;
            }
            let len = self.extent(i);
            let local = if i == first {
                local.clamp(0.0, len)
            } else {
                0.0
            };
            match &seg.kind {
                SegmentKind::Straight(_) => d += len - local,
                SegmentKind::Tee(t) if t.entry == TeeEntry::Run && t.exit == TeeExit::Straight => {
                    d += len - local;
                }
                SegmentKind::Tee(_) => return None,
                SegmentKind::Bend(b) => {
                    let r = b.radius_m.max(1e-6);
                    let ro = r + seg.diameter_m / 2.0;
                    let remaining = b.angle_deg.to_radians() - local / r;
                    if remaining <= 1e-9 {
                        continue;
                    }
                    let clear = (seg.diameter_m / 2.0) * (1.0 - 1e-9);
                    let delta = if d > 0.0 {
                        half_angle_rad.min(clear.atan2(d))
                    } else {
                        half_angle_rad
                    };
                    let (sn, cs) = delta.sin_cos();
                    let half_b = cs * d - sn * r;
                    let c = d * d + r * r - ro * ro;
                    let disc = half_b * half_b - c;
                    if disc < 0.0 {
                        return None;
                    }
                    let t = half_b + disc.sqrt();
                    let (x, y) = (t * cs, t * sn);
                    let angle = (x - d).atan2(y + r);
                    return (x >= d - 1e-12 && angle <= remaining && t <= max_range_m).then_some(t);
                }
            }
        }
        None
    }
}

/// [`RouteMap::expected_range_m`] at arc length `s_long` (m, on the lengthened map) of the map
/// with straight `k` (a segment index) lengthened by `factor` (its listed reflectors with it),
/// without building that map: the segments before `k` are the map's, those after it shifted.
/// `None` = no echo, also for an `s_long` outside the lengthened route, or a `k` that is not a
/// straight. A walk of the few segments within the beam's range: the table calls it once per
/// grid point near each straight.
pub(crate) fn lengthened_range_m(
    route: &RouteMap,
    k: usize,
    factor: f64,
    s_long: f64,
    half_angle_rad: f64,
    max_range_m: f64,
) -> Option<f64> {
    let segs = route.segments();
    let st = segs.get(k)?.straight()?;
    let start_k = segs[k].start_m;
    let len_k = st.length_m * factor;
    // The re-parsed map's end of `k`: its start plus its length, as the parser sums them.
    let end_k = start_k + len_k;
    let scaled = Scaled {
        segs,
        k,
        factor,
        len_k,
        extent_k: end_k - start_k,
        cap_after_m: route.end().cap_after_m,
    };
    let shift = end_k - segs[k].end_m;
    let total = route.total_length_m() + shift;
    if !(0.0..=total).contains(&s_long) {
        return None;
    }
    let (first, local) = if s_long < start_k {
        let f = route.segment_index_at(s_long)?;
        (f, s_long - segs[f].start_m)
    } else if s_long < end_k || k + 1 == segs.len() {
        (k, s_long - start_k)
    } else {
        // Past the scaled straight: its followers' starts moved by the lengthening (the
        // parser's sums, to rounding), so search on their ends shifted.
        let rest = &segs[k + 1..];
        let j = rest.partition_point(|seg| seg.end_m + shift <= s_long);
        let f = (k + 1 + j).min(segs.len() - 1);
        (f, s_long - (segs[f].start_m + shift))
    };
    let centre = scaled.centre(first, local, max_range_m);
    let edge = scaled.cone(first, local, half_angle_rad, max_range_m);
    match (centre, edge) {
        (Some(c), Some(e)) => Some(c.min(e)),
        (c, e) => c.or(e),
    }
}

impl RangeTable {
    /// Samples the geometry of `route` for a cone of `half_angle_rad` over [0, `s_max`].
    pub(crate) fn build(route: &RouteMap, half_angle_rad: f64, s_max: f64, p: &BeamParams) -> Self {
        Self::build_with(route, half_angle_rad, s_max, p, Lengthening::Walk)
    }

    /// [`RangeTable::build`] with the lengthened readings from `how`. Linear in the route's
    /// length and number of segments, and in place: the entries hold the raw readings, the
    /// sensitivities and (in `inv_sigma_steps`) the extra variance until they are finished, so
    /// the peak memory is the table's own (96 bytes a point) plus the list of the points where
    /// an echo starts or stops.
    fn build_with(
        route: &RouteMap,
        half_angle_rad: f64,
        s_max: f64,
        p: &BeamParams,
        how: Lengthening,
    ) -> Self {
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
        // Raw readings (NaN: no echo) and window bases; `inv_sigma_steps` holds the extra
        // variance until the entries are finished.
        let mut entries = vec![Entry::default(); n];
        for (i, e) in entries.iter_mut().enumerate() {
            let s = at(i);
            e.r = route
                .expected_range_m(clamp_s(s), half_angle_rad, max)
                .unwrap_or(f64::NAN);
            e.base = base_at(s);
        }
        // Sensitivities to each straight, from the map with that straight lengthened.
        let straights: Vec<usize> = route
            .segments()
            .iter()
            .enumerate()
            .filter(|(_, s)| matches!(s.kind, SegmentKind::Straight(_)))
            .map(|(k, _)| k)
            .collect();
        for (ord, &k) in straights.iter().enumerate() {
            let seg = &route.segments()[k];
            #[cfg(not(test))]
            let Lengthening::Walk = how;
            #[cfg(test)]
            let long = match how {
                Lengthening::Walk => None,
                Lengthening::Reparse => match lengthened(route, k) {
                    Some(m) => Some(m),
                    None => continue,
                },
            };
            let len = seg.length_m();
            let cap = 1.5 * len + 0.05;
            let from = ((seg.start_m - 2.0 * max - 1.0).max(0.0) / step).floor() as usize;
            let to = ((seg.end_m / step).ceil() as usize + 1).min(n);
            for (i, e) in entries.iter_mut().enumerate().take(to).skip(from) {
                let s = clamp_s(at(i));
                let b = e.base as usize;
                if ord < b || ord >= b + WINDOW + EXTRA || !e.r.is_finite() {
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
                #[cfg(test)]
                let r_long = match &long {
                    Some(m) => m.expected_range_m(s_long, half_angle_rad, max),
                    None => {
                        lengthened_range_m(route, k, 1.0 + EPSILON, s_long, half_angle_rad, max)
                    }
                };
                #[cfg(not(test))]
                let r_long =
                    lengthened_range_m(route, k, 1.0 + EPSILON, s_long, half_angle_rad, max);
                let Some(r_long) = r_long else {
                    continue;
                };
                let d = (r_long - e.r) / EPSILON;
                if !d.is_finite() || d.abs() > cap {
                    continue; // a jump (a reflector passing in or out of view), not a slope
                }
                let j = ord - b;
                if j < WINDOW {
                    e.l[j] = d;
                } else {
                    e.inv_sigma_steps += (p.map_error_fraction * d).powi(2);
                }
            }
        }
        // Spread from the geometry's steepness (reads the neighbours' raw readings only).
        for i in 0..n {
            let ri = entries[i].r;
            if !ri.is_finite() {
                continue;
            }
            let mut var = 0.0f64;
            for j in [i.wrapping_sub(1), i + 1] {
                if let Some(rj) = entries.get(j).map(|e| e.r)
                    && rj.is_finite()
                {
                    let d = (rj - ri).abs();
                    let v = if d > 3.0 * step {
                        (d / 2.0).powi(2)
                    } else {
                        (d / step * GEOMETRY_SD_M).powi(2)
                    };
                    var = var.max(v);
                }
            }
            entries[i].inv_sigma_steps += var;
        }
        // Levers of the current straight.
        let mut lever_back = vec![[0.0f64; 2]; n];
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
                // Ascending: the last one before `local` (a binary search, not a scan of up to
                // MAX_OBSTACLES_PER_STRAIGHT per grid point).
                let obstacles = &st.obstacles_at_m;
                let before = obstacles.partition_point(|&x| x < local);
                let prev = before.checked_sub(1).map_or(0.0, |j| obstacles[j].max(0.0));
                let ri = entries[i].r;
                let lever = if ri.is_finite() {
                    ri.min(seg.end_m - s).max(0.0)
                } else {
                    0.0
                };
                lever_back[i] = [lever, local - prev];
            }
        }
        // Where each straight's error first shapes a particle (from the points' own
        // sensitivities, before the soft edges borrow them).
        let mut seen_from = vec![f64::INFINITY; straights.len() + WINDOW + 1];
        for (ord, &k) in straights.iter().enumerate() {
            seen_from[ord] = route.segments()[k].start_m;
        }
        for (i, e) in entries.iter().enumerate() {
            for (j, &x) in e.l.iter().enumerate() {
                let ord = e.base as usize + j;
                if x != 0.0 && ord < seen_from.len() {
                    seen_from[ord] = seen_from[ord].min(at(i));
                }
            }
        }
        // Soft edges of the stretches that see a wall: the changes between echo and no echo
        // (edge `i` lies half-way between points i − 1 and i).
        // Each with the point beside it that sees the wall (decided now, from the raw
        // readings: a finished point without an echo of its own may hold a borrowed one).
        let edges: Vec<(usize, usize)> = (1..n)
            .filter(|&i| entries[i].r.is_finite() != entries[i - 1].r.is_finite())
            .map(|i| (i, if entries[i].r.is_finite() { i } else { i - 1 }))
            .collect();
        let reach = (4.0 * GEOMETRY_SD_M / step).ceil() as usize + 1;
        // Point k: the nearest edge i with k − reach < i ≤ k + reach (the earlier one of two
        // as near), its distance, and the point beside it that sees the wall. `lo` follows k.
        let nearest_edge = |k: usize, lo: &mut usize| -> Option<(f64, usize)> {
            while *lo < edges.len() && edges[*lo].0 + reach <= k {
                *lo += 1;
            }
            let mut best: Option<(f64, usize)> = None;
            for &(i, lit) in edges[*lo..].iter().take_while(|&&(i, _)| i <= k + reach) {
                let d = ((k as f64) - (i as f64 - 0.5)).abs() * step;
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, lit));
                }
            }
            best
        };
        // The finished entry of a point from the raw data of point `src` (itself, or the
        // point that sees the wall nearest one that does not).
        let finish = |e: &Entry, src: &Entry, p_echo: f64| -> Entry {
            let ri = src.r;
            let sigma = (p.sigma_hit_m * p.sigma_hit_m + src.inv_sigma_steps).sqrt();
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
            let p_echo = if seen { p_echo } else { 0.0 };
            Entry {
                // The final reading (NaN where none is expected) until the slopes are taken.
                r: if seen { ri } else { f64::NAN },
                slope: 0.0,
                l: src.l,
                base: e.base,
                inv_sigma_steps: GAUSS_STEPS / sigma,
                hit: p_echo * hit_norm,
                short: p_echo * short_norm,
                p_echo,
            }
        };
        // First the points that see no wall (they borrow from points that do, whose raw data
        // must still be there); then those that do, each from itself. The raw readings decide
        // which is which, so mark the first kind before any is finished (a finished one may
        // borrow a reading).
        let dark: Vec<usize> = (0..n).filter(|&k| !entries[k].r.is_finite()).collect();
        let mut lo = 0;
        for &k in &dark {
            let (src, p_echo) = match nearest_edge(k, &mut lo) {
                Some((d, lit)) => (lit, phi(-d / GEOMETRY_SD_M)),
                None => (k, 0.0),
            };
            entries[k] = finish(&entries[k], &entries[src], p_echo);
        }
        let mut lo = 0;
        let mut dark = dark.into_iter().peekable();
        for (k, e) in entries.iter_mut().enumerate() {
            if dark.next_if_eq(&k).is_some() {
                continue;
            }
            let d = nearest_edge(k, &mut lo).map_or(f64::INFINITY, |(d, _)| d);
            *e = finish(e, e, phi(d / GEOMETRY_SD_M));
        }
        // Readings and their slopes per step (central where continuous on both sides).
        let continuous = |a: f64, b: f64| (b - a).abs() < 3.0 * step;
        let mut before_r = f64::NAN;
        for i in 0..n {
            let ri = entries[i].r;
            let after_r = entries.get(i + 1).map_or(f64::NAN, |e| e.r);
            let before = (i > 0 && continuous(before_r, ri)).then_some(ri - before_r);
            let after = (i + 1 < n && continuous(ri, after_r)).then_some(after_r - ri);
            let slope = match (before, after) {
                (Some(a), Some(b)) => (a + b) / 2.0,
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => 0.0,
            };
            // No echo: 0 with `p_echo` 0 (a NaN would poison the branch-free likelihood).
            entries[i].r = if ri.is_finite() { ri } else { 0.0 };
            entries[i].slope = slope;
            before_r = ri;
        }
        Self {
            step,
            inv_step: 1.0 / step,
            last: (n - 1) as f64,
            entries,
            lever_back,
            seen_from,
        }
    }

    /// The table as it was built before the in-place, linear build (a vector per quantity,
    /// the lengthened readings from `how`): the tests' reference.
    #[cfg(test)]
    fn build_reference(
        route: &RouteMap,
        half_angle_rad: f64,
        s_max: f64,
        p: &BeamParams,
        how: Lengthening,
    ) -> Self {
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
            let long = match how {
                Lengthening::Walk => None,
                Lengthening::Reparse => match lengthened(route, k) {
                    Some(m) => Some(m),
                    None => continue,
                },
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
                let r_long = match &long {
                    Some(m) => m.expected_range_m(s_long, half_angle_rad, max),
                    None => {
                        lengthened_range_m(route, k, 1.0 + EPSILON, s_long, half_angle_rad, max)
                    }
                };
                let Some(r_long) = r_long else {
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
                // Ascending: the last one before `local` (a binary search, not a scan of up to
                // MAX_OBSTACLES_PER_STRAIGHT per grid point).
                let obstacles = &st.obstacles_at_m;
                let before = obstacles.partition_point(|&x| x < local);
                let prev = before.checked_sub(1).map_or(0.0, |j| obstacles[j].max(0.0));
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
    /// Binary searches: the filter asks once per segment, and a scan of the whole table per
    /// segment was quadratic in the route's length.
    pub(crate) fn window(&self, base: u32) -> [f64; 2] {
        let first = self.entries.partition_point(|e| e.base < base);
        let end = self.entries.partition_point(|e| e.base <= base);
        if first < end {
            [first as f64, (end - 1) as f64]
        } else {
            [1.0, 0.0]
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

#[cfg(test)]
#[path = "../benches/common/scale_route.rs"]
mod scale_route;

#[cfg(test)]
mod scale_tests {
    use super::*;

    const HALF: f64 = 7.5 * std::f64::consts::PI / 180.0;

    fn params() -> BeamParams {
        BeamParams {
            sigma_hit_m: 0.02,
            z_hit: 0.85,
            z_short: 0.05,
            z_max: 0.05,
            z_rand: 0.05,
            lambda_short: 1.0,
            max_range_m: 4.0,
            map_error_fraction: 0.025,
        }
    }

    /// The shipped routes and a few generated multi-fitting ones, with their names.
    fn routes() -> Vec<(String, RouteMap)> {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/routes");
        let mut out = Vec::new();
        for entry in std::fs::read_dir(dir).expect("deploy/routes") {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let name = path.display().to_string();
                out.push((name, RouteMap::load(&path).expect("a shipped route loads")));
            }
        }
        assert!(out.len() >= 3, "the shipped routes: {}", out.len());
        for (seed, fittings, length) in [(1, 12, 60.0), (2, 30, 150.0), (3, 60, 250.0)] {
            let text =
                scale_route::scale_route_toml(seed, fittings, length, scale_route::Fittings::Mixed);
            let name = format!("generated seed {seed}");
            let map = RouteMap::from_toml_str(&text, &name).expect("a generated route parses");
            assert_eq!(map.configuration_count(), fittings);
            out.push((name, map));
        }
        out
    }

    fn close(a: f64, b: f64) -> bool {
        a == b || (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
    }

    fn assert_tables_equal(name: &str, new: &RangeTable, old: &RangeTable) -> usize {
        assert_eq!(new.len(), old.len(), "{name}");
        assert_eq!(new.step_m(), old.step_m(), "{name}");
        let mut nonzero = 0;
        for (i, (a, b)) in new.entries.iter().zip(&old.entries).enumerate() {
            let at = i as f64 * new.step_m();
            assert_eq!(a.base, b.base, "{name} at {at:.3} m");
            for (x, y) in [
                (a.r, b.r),
                (a.slope, b.slope),
                (a.inv_sigma_steps, b.inv_sigma_steps),
                (a.hit, b.hit),
                (a.short, b.short),
                (a.p_echo, b.p_echo),
            ]
            .into_iter()
            .chain(a.l.iter().copied().zip(b.l.iter().copied()))
            {
                assert!(close(x, y), "{name} at {at:.3} m: {a:?} vs {b:?}");
            }
            nonzero += a.l.iter().filter(|&&x| x != 0.0).count();
        }
        assert_eq!(new.lever_back, old.lever_back, "{name}");
        assert_eq!(new.seen_from.len(), old.seen_from.len(), "{name}");
        for (a, b) in new.seen_from.iter().zip(&old.seen_from) {
            assert!(close(*a, *b), "{name}: seen from {a} vs {b}");
        }
        nonzero
    }

    #[test]
    fn the_linear_table_equals_the_reparsed_one_on_shipped_and_generated_routes() {
        let p = params();
        for (name, route) in routes() {
            let s_max = route.total_length_m() + route.end().cap_after_m.unwrap_or(0.0);
            let new = RangeTable::build_with(&route, HALF, s_max, &p, Lengthening::Walk);
            let old = RangeTable::build_reference(&route, HALF, s_max, &p, Lengthening::Reparse);
            let nonzero = assert_tables_equal(&name, &new, &old);
            // The comparison means something only where sensitivities exist.
            assert!(nonzero > 100, "{name}: {nonzero} sensitivities");
        }
    }

    #[test]
    fn the_in_place_build_is_the_vector_build_bit_for_bit() {
        let p = params();
        for (name, route) in routes() {
            let s_max = route.total_length_m() + route.end().cap_after_m.unwrap_or(0.0);
            let new = RangeTable::build(&route, HALF, s_max, &p);
            let old = RangeTable::build_reference(&route, HALF, s_max, &p, Lengthening::Walk);
            assert_eq!(new.len(), old.len(), "{name}");
            let bits = |e: &Entry| {
                let mut v = vec![e.r, e.slope, e.inv_sigma_steps, e.hit, e.short, e.p_echo];
                v.extend(e.l);
                (e.base, v.into_iter().map(f64::to_bits).collect::<Vec<_>>())
            };
            for (i, (a, b)) in new.entries.iter().zip(&old.entries).enumerate() {
                assert_eq!(bits(a), bits(b), "{name} point {i}: {a:?} vs {b:?}");
            }
            assert_eq!(new.lever_back, old.lever_back, "{name}");
            assert_eq!(new.seen_from, old.seen_from, "{name}");
            assert_eq!((new.step, new.last), (old.step, old.last), "{name}");
        }
    }

    /// The old and the new build side by side on generated routes of growing size (a
    /// measurement, ignored by default: `cargo test --release -p pipebot-localizer --lib --
    /// --ignored --nocapture build_times`); the tables must still agree.
    #[test]
    #[ignore]
    fn build_times_old_and_new() {
        let p = params();
        for (fittings, length) in [(50, 500.0), (125, 1250.0), (250, 2500.0), (500, 5000.0)] {
            let text =
                scale_route::scale_route_toml(19, fittings, length, scale_route::Fittings::Mixed);
            let route = RouteMap::from_toml_str(&text, "generated").unwrap();
            let s_max = route.total_length_m();
            let t0 = std::time::Instant::now();
            let new = RangeTable::build(&route, HALF, s_max, &p);
            let t_new = t0.elapsed();
            let t0 = std::time::Instant::now();
            let old = RangeTable::build_reference(&route, HALF, s_max, &p, Lengthening::Reparse);
            let t_old = t0.elapsed();
            assert_tables_equal("generated", &new, &old);
            eprintln!(
                "{fittings} fittings, {:.0} m, {} points at {:.2} mm: new {:.1} ms, old {:.1} ms",
                route.total_length_m(),
                new.len(),
                new.step_m() * 1e3,
                t_new.as_secs_f64() * 1e3,
                t_old.as_secs_f64() * 1e3
            );
        }
    }

    #[test]
    fn lengthened_readings_equal_the_reparsed_map_at_every_grid_point() {
        // Before, inside and just past each straight, also where the table would not ask.
        for (name, route) in routes() {
            for (k, seg) in route.segments().iter().enumerate() {
                if seg.straight().is_none() {
                    continue;
                }
                let long = lengthened(&route, k).expect("the reference map parses");
                let top = long.total_length_m();
                let from = (seg.start_m - 9.0).max(0.0);
                let to = (seg.end_m * (1.0 + EPSILON) + 2.0).min(top);
                let mut s = from;
                while s <= to {
                    let a = lengthened_range_m(&route, k, 1.0 + EPSILON, s, HALF, 4.0);
                    let b = long.expected_range_m(s, HALF, 4.0);
                    match (a, b) {
                        (Some(a), Some(b)) => {
                            assert!(close(a, b), "{name} straight {k} at {s}: {a} vs {b}")
                        }
                        (None, None) => {}
                        _ => panic!("{name} straight {k} at {s}: {a:?} vs {b:?}"),
                    }
                    s += 0.0037;
                }
                // Unscaled, the walk is the route crate's beam itself.
                let mut s = from;
                while s <= seg.end_m {
                    assert_eq!(
                        lengthened_range_m(&route, k, 1.0, s, HALF, 4.0),
                        route.expected_range_m(s, HALF, 4.0),
                        "{name} straight {k} at {s}"
                    );
                    s += 0.0053;
                }
            }
        }
    }

    #[test]
    fn a_straight_too_long_to_lengthen_through_the_parser_still_gets_its_sensitivity() {
        // 9950 m lengthened by 1 % exceeds the 10 km limit: the reference cannot be built, and
        // the table used to skip the straight. From local u the lengthened map shows the bend
        // 1.01 (L − u) ahead, which the map itself shows from L − 1.01 (L − u).
        let text = "version = 1\nname = \"long\"\ndiameter_m = 0.3556\n[[segment]]\n\
                    kind = \"straight\"\nlength_m = 9950.0\n[[segment]]\nkind = \"bend\"\n\
                    angle_deg = 90\nradius_d = 1.5\nturn = \"left\"\n[[segment]]\n\
                    kind = \"straight\"\nlength_m = 2.0\n[end]\ncap_after_m = 0.0\n";
        let route = RouteMap::from_toml_str(text, "long").unwrap();
        assert!(lengthened(&route, 0).is_none(), "the parser refuses it");
        let f = 1.0 + EPSILON;
        for u in [9946.5, 9948.0, 9949.0, 9949.9] {
            let s_long = u * f;
            let a = lengthened_range_m(&route, 0, f, s_long, HALF, 4.0).expect("in range");
            let same = 9950.0 - f * (9950.0 - u);
            let b = route.expected_range_m(same, HALF, 4.0).unwrap();
            assert!((a - b).abs() < 1e-6, "at {u}: {a} vs {b}");
            let r = route.expected_range_m(u, HALF, 4.0).unwrap();
            // Farther from the bend than the map says: a longer reading, a nonzero ℓ.
            assert!(a > r + 1e-4, "at {u}: {r} → {a}");
        }
        // Not a straight, or outside the route: nothing.
        assert!(lengthened_range_m(&route, 1, f, 1.0, HALF, 4.0).is_none());
        assert!(lengthened_range_m(&route, 0, f, -1.0, HALF, 4.0).is_none());
        assert!(lengthened_range_m(&route, 0, f, f64::NAN, HALF, 4.0).is_none());
    }

    #[test]
    fn a_route_near_the_length_limit_keeps_every_straights_sensitivity() {
        // 9946 m: lengthening its first straight by 1 % breaks the 10 km route limit, which
        // made the old build skip that straight (its ℓ 0 all along its end).
        let text = "version = 1\nname = \"limit\"\ndiameter_m = 0.3556\n[[segment]]\n\
                    kind = \"straight\"\nlength_m = 9940.0\n[[segment]]\nkind = \"bend\"\n\
                    angle_deg = 90\nradius_d = 1.5\nturn = \"left\"\n[[segment]]\n\
                    kind = \"straight\"\nlength_m = 5.0\n[end]\ncap_after_m = 0.0\n";
        let route = RouteMap::from_toml_str(text, "limit").unwrap();
        assert!(
            lengthened(&route, 0).is_none(),
            "the parser refuses the lengthened map"
        );
        let table = RangeTable::build(&route, HALF, route.total_length_m(), &params());
        assert!(table.len() <= MAX_ENTRIES, "{}", table.len());
        let end = route.segments()[0].end_m;
        let mut s = end - 3.0;
        while s < end - 0.05 {
            let (r, e) = table.lookup(s);
            assert!(r > 0.0 && e.base == 0, "at {s}: {r} {e:?}");
            assert!(e.l[0] > 0.0, "at {s}: {e:?}");
            s += 0.25;
        }
        assert!(table.seen(0, 0, end - 1.0));
    }

    #[test]
    fn windows_and_levers_match_their_scans() {
        let p = params();
        for (name, route) in routes() {
            let s_max = route.total_length_m();
            let table = RangeTable::build(&route, HALF, s_max, &p);
            let straights = window_bases(&route).into_iter().max().unwrap_or(0) + 2;
            for base in 0..straights {
                let first = table.entries.iter().position(|e| e.base == base);
                let last = table.entries.iter().rposition(|e| e.base == base);
                let scan = match (first, last) {
                    (Some(a), Some(b)) => [a as f64, b as f64],
                    _ => [1.0, 0.0],
                };
                assert_eq!(table.window(base), scan, "{name} base {base}");
            }
            for (i, lb) in table.lever_back.iter().enumerate() {
                let s = (i as f64 * table.step_m()).min(s_max);
                let Some(seg) = route.segment_at(s) else {
                    continue;
                };
                let Some(st) = seg.straight() else { continue };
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
                assert_eq!(lb[1], local - prev, "{name} at {s}");
            }
        }
    }
}
