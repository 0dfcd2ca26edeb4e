//! [`ParticleFilter`]: the particles, the motion and measurement updates, resampling, the
//! kidnap detector and the published estimate. See the crate docs for the model.
//!
//! The measurement update's per-particle work, the beam model's likelihood in SIMD with its
//! scalar twin, is in `likelihood`; the Gaussian table it reads in `gauss`.

use pipebot_config::{LocalizerConfig, LocalizerInit};
use pipebot_msgs::{ConfigKind, Header, LocalizerState, PoseEstimate, RangeSample, RangeStatus};
use pipebot_route::{RouteMap, SegmentKind};

use wide::f64x4;

use crate::rng::Rng;
use crate::table::{BeamParams, RangeTable, WINDOW, window_bases};

mod gauss;
mod likelihood;

use gauss::GAUSS;
#[cfg(test)]
pub(crate) use gauss::gauss_for_test;
use likelihood::weigh;

/// Time constant of the speed's low-pass over the odometry, s.
const SPEED_TAU_S: f64 = 0.1;

/// Length errors and slip scales are drawn clipped to this many standard deviations.
const CLIP_SIGMAS: f64 = 3.0;

/// A range stamped further than this from the last odometry is not moved to its own time, s.
const MAX_SHIFT_S: f64 = 0.2;

/// Below this effective sample size (fraction of N) an update counts as degenerate: the
/// resampled copies are rejuvenated.
const DEGENERATE_ESS_FRACTION: f64 = 0.1;

/// An effective lookup position stays this far past the start of its straight (or the last
/// reflector passed), m.
const REGIME_MARGIN_M: f64 = 0.02;

/// Smallest normalised weight kept (its square and its products with any likelihood stay
/// normal numbers).
const WEIGHT_FLOOR: f64 = 1e-150;

/// Segments on either side of the estimate's segment over which a lost filter re-spreads.
const RESPREAD_SEGMENTS: usize = 2;

/// Net odometry travel, m, below which the robot counts as at rest between two range readings.
/// A robot at rest (a dwell, a pause, waiting at A) hears the same wall from the same spot 16
/// times a second, and those readings are not independent: their error is the same bias of
/// the echo, the map and the pipe. Applied at full rate they multiplied the weights by one
/// likelihood over and over — a two-minute dwell weighed 1,900 copies of a reading and the
/// cloud shrank to a millimetre (σ 0.001 m at B against centimetres of truth). At rest a
/// reading is therefore applied at most once per [`STILL_PERIOD_NS`]. 2 mm is below one
/// reading's travel at the approach speed (0.05 m/s at 16 Hz: 3 mm), so moving readings are
/// all applied, and above the encoders' jitter at rest, which a net displacement does not
/// accumulate.
const STILL_TRAVEL_M: f64 = 0.002;

/// At rest, the shortest time between two applied range readings, ns: about the time over
/// which the echo of a still robot decorrelates (flow noise, the arms settling), so a rest
/// still re-checks its position (and can find itself kidnapped, or fix itself after being
/// lost) without counting one reading sixteen times a second.
const STILL_PERIOD_NS: u64 = 1_000_000_000;

/// Counters of what the filter has done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FilterStats {
    /// Odometry steps applied.
    pub predicts: u64,
    /// Odometry steps refused (a non-finite distance, or one longer than the whole route:
    /// a corrupted count, not travel).
    pub rejected_odometry: u64,
    /// Range samples used (valid echoes, no-echoes and out-of-range echoes).
    pub range_updates: u64,
    /// Range samples skipped: status `Invalid` (or an unknown code, or a non-finite range).
    pub invalid_ranges: u64,
    /// Systematic resamplings (rejuvenations and re-spreads included).
    pub resamples: u64,
    /// Resamplings after a degenerate update (effective sample size below 10 %), whose copies
    /// were rejuvenated.
    pub rejuvenations: u64,
    /// Times the estimate was declared lost (and particles re-spread).
    pub lost_events: u64,
    /// Updates whose every likelihood vanished (weights reset to uniform).
    pub degenerate_updates: u64,
    /// Times the state (particles, weights, speed) came out non-finite (noise settings far
    /// out of range): each re-initialises the filter, spread over the route as lost.
    pub non_finite_resets: u64,
    /// Range samples not applied because the robot had not moved (2 mm of net odometry) since
    /// the last one the particles weighed and that one is less than a second old: repeats of
    /// one reading, not new evidence.
    pub still_skips: u64,
}

/// Per-segment constants of the route, for the particles' segment bookkeeping.
#[derive(Debug, Clone, Copy)]
struct Seg {
    start: f64,
    end: f64,
    /// Ordinal of the window's first straight here (see `table::window_bases`).
    base: u32,
    /// First and last index of the table's entries with this window (as floats, for the
    /// measurement update's SIMD compare; [1, 0]: none).
    window: [f64; 2],
    straight: bool,
    /// A straight with listed reflectors (whose levers come from the table).
    reflectors: bool,
}

/// The route's segments.
#[derive(Debug, Clone)]
struct Segments(Vec<Seg>);

impl Segments {
    fn new(route: &RouteMap, table: &RangeTable) -> Self {
        let bases = window_bases(route);
        Self(
            route
                .segments()
                .iter()
                .zip(bases)
                .map(|(s, base)| Seg {
                    start: s.start_m,
                    end: s.end_m,
                    base,
                    window: table.window(base),
                    straight: matches!(s.kind, SegmentKind::Straight(_)),
                    reflectors: s.straight().is_some_and(|st| !st.obstacles_at_m.is_empty()),
                })
                .collect(),
        )
    }

    /// Segment of arc length `s`, searched from `k`.
    #[inline]
    fn walk(&self, mut k: usize, s: f64) -> usize {
        let n = self.0.len();
        while k + 1 < n && s >= self.0[k].end {
            k += 1;
        }
        while k > 0 && s < self.0[k].start {
            k -= 1;
        }
        k
    }
}

/// The noise model's standard deviations.
#[derive(Debug, Clone, Copy)]
struct Noise {
    /// Relative length error of a straight (the map's), per particle and straight.
    map: f64,
    /// Relative odometry scale error in a straight (wheel slip), per particle and segment.
    slip: f64,
    /// Relative odometry scale error through a configuration, per particle and segment.
    fitting: f64,
    /// White noise, m per √m travelled.
    white: f64,
}

impl Noise {
    fn eta_sd(&self, straight: bool) -> f64 {
        if straight { self.slip } else { self.fitting }
    }
}

/// One particle, as the cold paths (drawing, segment crossings, resampling) handle it; the
/// filter keeps its particles in a [`Cloud`].
#[derive(Debug, Clone, Copy, Default)]
struct Particle {
    /// Arc length on the map, m.
    s: f64,
    /// Map metres per odometry metre here: (1 + η) / (1 + e₀) in a straight, 1 + η in a
    /// configuration.
    scale: f64,
    /// Relative odometry scale error (slip) in this segment.
    eta: f64,
    /// Relative length errors of the window's straights: the one the particle is in (inside a
    /// configuration: the next one) and the two after.
    err: [f64; WINDOW],
    /// Segment index.
    seg: u32,
}

impl Particle {
    fn rescale(&mut self, straight: bool) {
        self.scale = if straight {
            (1.0 + self.eta) / (1.0 + self.err[0])
        } else {
            1.0 + self.eta
        };
    }
}

/// The particles as a structure of arrays: each hot loop streams only the fields it needs
/// (`predict` arc length, scale and segment, `update_range` arc length, segment and length
/// errors, `estimate` arc length) in unit stride, four consecutive particles one SIMD load.
///
/// Arc length stays f64: on a route of kilometres an f32's step is 0.06–0.5 mm, the size of
/// one odometry step (about 1 mm at 200 Hz), so rounding would bias the motion. The length
/// errors and slip scales could be f32, but they enter f64 arithmetic with arc lengths and
/// the conversions would cost more than the memory they save at the sizes in use (10k
/// particles: 0.5 MB, in L2).
#[derive(Debug, Clone, Default)]
struct Cloud {
    /// Arc length on the map, m.
    s: Vec<f64>,
    /// Map metres per odometry metre (see [`Particle::scale`]).
    scale: Vec<f64>,
    /// Slip scale in the current segment.
    eta: Vec<f64>,
    /// Length errors of the window's straights, one vector per window position (the
    /// measurement update reads them for consecutive particles at once).
    err: [Vec<f64>; WINDOW],
    /// Segment index.
    seg: Vec<u32>,
}

impl Cloud {
    fn new(n: usize) -> Self {
        Self {
            s: vec![0.0; n],
            scale: vec![1.0; n],
            eta: vec![0.0; n],
            err: std::array::from_fn(|_| vec![0.0; n]),
            seg: vec![0; n],
        }
    }

    #[inline]
    fn get(&self, i: usize) -> Particle {
        Particle {
            s: self.s[i],
            scale: self.scale[i],
            eta: self.eta[i],
            err: std::array::from_fn(|j| self.err[j][i]),
            seg: self.seg[i],
        }
    }

    #[inline]
    fn set(&mut self, i: usize, p: Particle) {
        self.s[i] = p.s;
        self.scale[i] = p.scale;
        self.eta[i] = p.eta;
        for (e, &pe) in self.err.iter_mut().zip(&p.err) {
            e[i] = pe;
        }
        self.seg[i] = p.seg;
    }
}

/// A particle filter over arc length along a route map (see the crate docs).
///
/// Sans-IO: feed it odometry ([`ParticleFilter::predict`]) and range samples
/// ([`ParticleFilter::update_range`]) in time order and read [`ParticleFilter::estimate`].
/// Every buffer is allocated in [`ParticleFilter::new`]; the updates and the estimate do not
/// touch the heap.
#[derive(Debug, Clone)]
pub struct ParticleFilter {
    route: RouteMap,
    cfg: LocalizerConfig,
    n: usize,
    max_range_m: f64,
    s_max: f64,
    table: RangeTable,
    segs: Segments,
    noise: Noise,
    cloud: Cloud,
    /// Resampling target, swapped with `cloud`.
    spare: Cloud,
    w: Vec<f64>,
    rng: Rng,
    state: LocalizerState,
    last_odometry_ns: Option<u64>,
    last_stamp_ns: u64,
    speed_m_s: f64,
    ess: f64,
    likelihood: f64,
    low_count: u32,
    /// Net odometry since the last applied range reading, m, and that reading's stamp, ns;
    /// `None` when the particles have not weighed one since they were drawn or re-spread.
    moved_since_range_m: Option<(f64, u64)>,
    stats: FilterStats,
}

impl ParticleFilter {
    /// A filter on `route` with the `[localizer]` settings `cfg`, for a forward rangefinder of
    /// beam half-angle `sonar_half_angle_rad` (HC-SR04: 7.5°) and range `max_range_m` (4 m).
    /// Builds the expected-range table (every 5 mm of the route) and draws the particles
    /// (`cfg.init`: at A, N(0, `init_std_m`) clamped at A; or uniform over the first segment).
    /// The state is `Idle` until the first odometry.
    pub fn new(
        route: RouteMap,
        cfg: &LocalizerConfig,
        sonar_half_angle_rad: f64,
        max_range_m: f64,
    ) -> Self {
        let n = cfg.particles.max(1) as usize;
        let max_range_m = if max_range_m.is_finite() && max_range_m > 0.0 {
            max_range_m
        } else {
            pipebot_route::RANGEFINDER_MAX_RANGE_M
        };
        let total = route.total_length_m();
        let s_max = total + route.end().cap_after_m.unwrap_or(0.0);
        let nonneg = |x: f64| if x.is_finite() { x.max(0.0) } else { 0.0 };
        let (z_hit, z_short, z_max, z_rand) = (
            nonneg(cfg.z_hit),
            nonneg(cfg.z_short),
            nonneg(cfg.z_max),
            nonneg(cfg.z_rand),
        );
        let z_sum = z_hit + z_short + z_max + z_rand;
        let z_sum = if z_sum > 0.0 { z_sum } else { 1.0 };
        let map = nonneg(cfg.map_error_fraction);
        let slip = nonneg(cfg.slip_noise_fraction);
        let beam = BeamParams {
            sigma_hit_m: if cfg.sigma_hit_m > 0.0 {
                cfg.sigma_hit_m
            } else {
                0.02
            },
            z_hit: z_hit / z_sum,
            z_short: z_short / z_sum,
            z_max: z_max / z_sum,
            z_rand: z_rand / z_sum,
            lambda_short: if cfg.lambda_short > 0.0 {
                cfg.lambda_short
            } else {
                1.0
            },
            max_range_m,
            map_error_fraction: map,
        };
        let half = if sonar_half_angle_rad.is_finite() {
            sonar_half_angle_rad.max(0.0)
        } else {
            0.0
        };
        let table = RangeTable::build(&route, half, s_max, &beam);
        let mut cfg = cfg.clone();
        cfg.z_hit = beam.z_hit;
        cfg.z_short = beam.z_short;
        cfg.z_max = beam.z_max;
        cfg.z_rand = beam.z_rand;
        cfg.lambda_short = beam.lambda_short;
        cfg.sigma_hit_m = beam.sigma_hit_m;
        let noise = Noise {
            map,
            slip,
            fitting: map.max(slip),
            white: slip,
        };
        let segs = Segments::new(&route, &table);
        let rng = Rng::new(cfg.seed);
        let mut f = Self {
            route,
            n,
            max_range_m,
            s_max,
            table,
            segs,
            noise,
            cloud: Cloud::new(n),
            spare: Cloud::new(n),
            w: vec![1.0 / n as f64; n],
            rng,
            state: LocalizerState::Idle,
            last_odometry_ns: None,
            last_stamp_ns: 0,
            speed_m_s: 0.0,
            ess: n as f64,
            likelihood: f64::NAN,
            low_count: 0,
            moved_since_range_m: None,
            stats: FilterStats::default(),
            cfg,
        };
        let first_end = f.segs.0.first().map_or(0.0, |s| s.end);
        for i in 0..n {
            let s = match f.cfg.init {
                LocalizerInit::Insertion => (f.rng.gaussian() * f.cfg.init_std_m.abs()).max(0.0),
                LocalizerInit::Global => f.rng.unit() * first_end,
            };
            let p = f.fresh(s.min(f.s_max));
            f.cloud.set(i, p);
        }
        f
    }

    /// A particle at `s` with fresh length errors and slip scale.
    fn fresh(&mut self, s: f64) -> Particle {
        let k = self.segs.walk(0, s);
        let straight = self.segs.0[k].straight;
        let mut p = Particle {
            s,
            scale: 1.0,
            eta: self
                .rng
                .gaussian_clipped(self.noise.eta_sd(straight), CLIP_SIGMAS),
            err: [0.0; WINDOW],
            seg: k as u32,
        };
        for e in &mut p.err {
            *e = self.rng.gaussian_clipped(self.noise.map, CLIP_SIGMAS);
        }
        p.rescale(straight);
        p
    }

    /// The route map.
    pub fn route(&self) -> &RouteMap {
        &self.route
    }

    /// Number of particles.
    pub fn particle_count(&self) -> usize {
        self.n
    }

    /// The particles: arc length (m) and normalised weight of each.
    pub fn particles(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.cloud.s.iter().copied().zip(self.w.iter().copied())
    }

    /// What the filter is doing.
    pub fn state(&self) -> LocalizerState {
        self.state
    }

    /// Counters.
    pub fn stats(&self) -> FilterStats {
        self.stats
    }

    /// The expected reading at map arc length `s` from the filter's lookup table (the map's
    /// geometry, no length errors), m; `None`: no echo expected.
    pub fn table_range_m(&self, s: f64) -> Option<f64> {
        let (r, e) = self.table.lookup(s);
        (e.p_echo >= 0.5).then_some(r)
    }

    /// Grid step of the lookup table, m, and its number of entries.
    pub fn table_size(&self) -> (f64, usize) {
        (self.table.step_m(), self.table.len())
    }

    /// Motion update: the robot's odometry advanced by `delta_odometry_m` (m along the pipe:
    /// mean wheel angle × wheel radius) up to `stamp_ns` (host time, ns). Each particle moves
    /// by delta (1 + η) / (1 + e) in a straight (e its length error for the straight, η its
    /// slip scale there), delta (1 + η) in a configuration, plus white noise of
    /// `slip_noise_fraction` √|delta| (m, √m); see the crate docs. A non-finite delta, or one
    /// longer than the route (its end cap included; at least 1 m), is counted and ignored:
    /// no wheel report covers more than the whole map, and 1e308 made the speed's low-pass
    /// +inf, then inf − inf = NaN in every later estimate.
    pub fn predict(&mut self, delta_odometry_m: f64, stamp_ns: u64) {
        if !delta_odometry_m.is_finite() || delta_odometry_m.abs() > self.s_max.max(1.0) {
            self.stats.rejected_odometry += 1;
            return;
        }
        self.predict_finite(delta_odometry_m, stamp_ns);
        // The move clamps every particle onto the route and leaves the weights alone: only
        // the speed can come out non-finite here (the full check is the range update's).
        if !self.speed_m_s.is_finite() {
            self.reinitialise();
        }
    }

    fn predict_finite(&mut self, delta_odometry_m: f64, stamp_ns: u64) {
        self.stats.predicts += 1;
        if let Some(t0) = self.last_odometry_ns
            && stamp_ns > t0
        {
            let dt = (stamp_ns - t0) as f64 * 1e-9;
            let v = delta_odometry_m / dt;
            self.speed_m_s += dt / (SPEED_TAU_S + dt) * (v - self.speed_m_s);
        }
        self.last_odometry_ns = Some(stamp_ns);
        self.last_stamp_ns = stamp_ns;
        if self.state == LocalizerState::Idle {
            self.state = match self.cfg.init {
                LocalizerInit::Insertion if self.mean_std().1 < self.cfg.converged_std_m => {
                    LocalizerState::Tracking
                }
                _ => LocalizerState::Converging,
            };
        }
        if let Some((m, _)) = &mut self.moved_since_range_m {
            *m += delta_odometry_m;
        }
        if delta_odometry_m == 0.0 {
            return;
        }
        // Uniform white noise of the same variance (the sum over many encoder steps is normal).
        let white = self.noise.white * delta_odometry_m.abs().sqrt() * 3f64.sqrt();
        let s_max = self.s_max;
        let segs = &self.segs;
        let noise = self.noise;
        // A local copy keeps the generator's state in registers through the move; the
        // crossings, after it, draw from `self.rng` again.
        let mut noise_rng = self.rng.clone();
        let Cloud {
            s,
            scale,
            eta,
            err,
            seg,
        } = &mut self.cloud;
        // Slices, not the vectors: their pointers and lengths stay in registers (see
        // `table::View`).
        let (bounds, s) = (&segs.0[..], &mut s[..]);
        let [e0, e1, e2] = err;
        let step = |s: f64, scale: f64, u: f64| {
            clamp(s + delta_odometry_m * scale + white * u, 0.0, s_max)
        };
        let out = |x: f64, k: u32| {
            let g = &bounds[k as usize];
            (x >= g.end) | (x < g.start)
        };
        // Four particles at a time in SIMD (the same numbers as `step`: `fast_max`/`fast_min`
        // are the selects of `clamp`, and positions are finite), with 32 random bits each. The
        // bounds check is two vector compares where the four share a segment (the cloud spans a
        // segment or two); the rare crossing is handled after the loop.
        let mut crossed = false;
        {
            let (s4, s_rest) = s.as_chunks_mut::<4>();
            let (k4, k_rest) = scale[..].as_chunks::<4>();
            let (g4, g_rest) = seg.as_chunks::<4>();
            let (delta, white4) = (f64x4::splat(delta_odometry_m), f64x4::splat(white));
            let hi = f64x4::splat(s_max);
            for ((s, k), g) in s4.iter_mut().zip(k4).zip(g4) {
                let u = noise_rng.symmetric4();
                let x = f64x4::new(*s) + delta * f64x4::new(*k) + white4 * u;
                let x = x.fast_max(f64x4::ZERO).fast_min(hi);
                *s = x.to_array();
                if g.iter().all(|&gl| gl == g[0]) {
                    let b = &bounds[g[0] as usize];
                    let o = x.simd_ge(f64x4::splat(b.end)) | x.simd_lt(f64x4::splat(b.start));
                    crossed |= o.any();
                } else {
                    crossed |= (0..4).any(|l| out(s[l], g[l]));
                }
            }
            let u = noise_rng.symmetric4().to_array();
            for (((s, &k), &g), u) in s_rest.iter_mut().zip(k_rest).zip(g_rest).zip(u) {
                *s = step(*s, k, u);
                crossed |= out(*s, g);
            }
        }
        self.rng = noise_rng;
        let rng = &mut self.rng;
        if crossed {
            for i in 0..s.len() {
                let k = seg[i] as usize;
                let k2 = segs.walk(k, s[i]);
                if k2 != k {
                    let mut p = Particle {
                        s: s[i],
                        scale: scale[i],
                        eta: eta[i],
                        err: [e0[i], e1[i], e2[i]],
                        seg: seg[i],
                    };
                    cross(&mut p, k, k2, segs, noise, rng);
                    (scale[i], eta[i], seg[i]) = (p.scale, p.eta, p.seg);
                    [e0[i], e1[i], e2[i]] = p.err;
                }
            }
        }
    }

    /// Measurement update with one forward rangefinder sample: beam-model weights, effective
    /// sample size, systematic resampling below `resample_ess_fraction`, the kidnap detector.
    /// `Invalid` samples are counted and skipped.
    pub fn update_range(&mut self, sample: &RangeSample) {
        self.update_range_inner(sample);
        self.guard_state();
    }

    /// Keeps NaN and infinity out of the state after a range update: when the particles, their
    /// weights or the speed are not all finite (nothing in the inputs can do it, they are
    /// checked; settings far out of range or a defect could), the filter is re-initialised
    /// ([`Self::reinitialise`]). One pass over the particles, as the estimate costs, at the
    /// range rate (16 Hz), beside the update's own passes.
    fn guard_state(&mut self) {
        let (mean, std) = self.mean_std();
        let weights = self.w.iter().sum::<f64>();
        if !(mean.is_finite()
            && std.is_finite()
            && weights.is_finite()
            && self.speed_m_s.is_finite())
        {
            self.reinitialise();
        }
    }

    /// Counted; the particles spread uniformly over the whole route with fresh errors, uniform
    /// weights, the speed and the kidnap count cleared, the state `Lost` (the navigator stops
    /// the mission; the filter converges again from the next readings).
    fn reinitialise(&mut self) {
        self.stats.non_finite_resets += 1;
        for i in 0..self.n {
            let s = self.rng.unit() * self.s_max;
            let p = self.fresh(s);
            self.cloud.set(i, p);
        }
        self.w.fill(1.0 / self.n as f64);
        self.speed_m_s = 0.0;
        self.ess = self.n as f64;
        self.low_count = 0;
        self.moved_since_range_m = None;
        self.state = LocalizerState::Lost;
    }

    fn update_range_inner(&mut self, sample: &RangeSample) {
        let z = match sample.status.get() {
            Some(RangeStatus::Valid) => {
                let z = f64::from(sample.range_m);
                if !z.is_finite() || z < 0.0 {
                    self.stats.invalid_ranges += 1;
                    return;
                }
                (z < self.max_range_m).then_some(z)
            }
            Some(RangeStatus::NoEcho) => None,
            Some(RangeStatus::OutOfRange) => {
                let min = f64::from(sample.min_range_m);
                Some(
                    if min.is_finite() && min > 0.0 {
                        min
                    } else {
                        0.02
                    }
                    .min(self.max_range_m),
                )
            }
            Some(RangeStatus::Invalid) | None => {
                self.stats.invalid_ranges += 1;
                return;
            }
        };
        let stamp = sample.header.stamp_ns;
        if self.moved_since_range_m.is_some_and(|(m, at)| {
            m.abs() < STILL_TRAVEL_M && stamp.saturating_sub(at) < STILL_PERIOD_NS
        }) {
            self.stats.still_skips += 1;
            return;
        }
        self.moved_since_range_m = Some((0.0, stamp));
        self.stats.range_updates += 1;
        self.last_stamp_ns = self.last_stamp_ns.max(sample.header.stamp_ns);
        // Move the particles to the moment the sound hit the wall.
        let shift = match self.last_odometry_ns {
            Some(t) => {
                let dt = (sample.header.stamp_ns as f64 - t as f64) * 1e-9;
                self.speed_m_s * dt.clamp(-MAX_SHIFT_S, MAX_SHIFT_S)
            }
            None => 0.0,
        };
        let reading = self.reading(z, shift);
        let Cloud { s, err, seg, .. } = &self.cloud;
        // The weights sum to 1 before the update, so their sum after it is the mean
        // likelihood.
        let args = (self.table.view(), &self.segs.0[..], &*GAUSS);
        let total = if z.is_some() {
            weigh::<true>(&reading, args, s, err, seg, &mut self.w)
        } else {
            weigh::<false>(&reading, args, s, err, seg, &mut self.w)
        };
        let mean = total;
        if total > 0.0 && total.is_finite() {
            // Normalise, with a floor: particles far in the tails would otherwise sink into
            // subnormal numbers within a few dozen updates without resampling, where every
            // operation on them costs a hundred times more. Four partial sums of squares, so
            // that the pass vectorises.
            let inv = 1.0 / total;
            let mut sq = [0.0f64; 4];
            let (w4, rest) = self.w.as_chunks_mut::<4>();
            for w in w4 {
                for l in 0..4 {
                    let v = floor_weight(w[l] * inv);
                    w[l] = v;
                    sq[l] += v * v;
                }
            }
            for w in rest {
                *w = floor_weight(*w * inv);
                sq[0] += *w * *w;
            }
            self.ess = 1.0 / ((sq[0] + sq[1]) + (sq[2] + sq[3]));
        } else {
            self.stats.degenerate_updates += 1;
            self.w.fill(1.0 / self.n as f64);
            self.ess = self.n as f64;
        }
        self.likelihood = mean;

        // Kidnap detection on echoes (a missing echo is as often a dropout as a sign).
        if z.is_some() {
            if mean < self.cfg.lost_likelihood {
                self.low_count += 1;
            } else {
                self.low_count = 0;
            }
        }
        if self.cfg.lost_after > 0 && self.low_count >= self.cfg.lost_after {
            self.low_count = 0;
            self.stats.lost_events += 1;
            self.state = LocalizerState::Lost;
            self.respread();
            return;
        }
        if self.ess < DEGENERATE_ESS_FRACTION * self.n as f64 {
            self.rejuvenate();
        } else if self.ess < self.cfg.resample_ess_fraction * self.n as f64 {
            self.resample();
        }
        if matches!(
            self.state,
            LocalizerState::Converging | LocalizerState::Lost
        ) && self.low_count == 0
            && self.mean_std().1 < self.cfg.converged_std_m
        {
            self.state = LocalizerState::Tracking;
        }
    }

    /// For the tests: overwrites a particle's arc length, the speed or a weight, as a defect
    /// could leave them.
    #[cfg(test)]
    pub(crate) fn spoil(
        &mut self,
        particle_s: Option<(usize, f64)>,
        speed: Option<f64>,
        weight: Option<(usize, f64)>,
    ) {
        if let Some((i, v)) = particle_s {
            self.cloud.s[i] = v;
        }
        if let Some(v) = speed {
            self.speed_m_s = v;
        }
        if let Some((i, v)) = weight {
            self.w[i] = v;
        }
    }

    /// Low-variance (systematic) resampling; the weights become uniform. Unseen length errors
    /// of the copies are drawn anew.
    fn resample(&mut self) {
        self.stats.resamples += 1;
        let n = self.n;
        let step = 1.0 / n as f64;
        let mut target = self.rng.unit() * step;
        let mut j = 0;
        let mut cum = self.w[0];
        for i in 0..n {
            while target > cum && j + 1 < n {
                j += 1;
                cum += self.w[j];
            }
            let mut p = self.cloud.get(j);
            // Errors that have not shaped the particle yet are still their prior: drawn anew,
            // so that resampling's genetic drift cannot thin them out.
            let g = &self.segs.0[p.seg as usize];
            let mut fresh = false;
            for b in 0..WINDOW {
                if !self.table.seen(g.base, b, p.s) {
                    p.err[b] = self.rng.gaussian_clipped(self.noise.map, CLIP_SIGMAS);
                    fresh = true;
                }
            }
            if fresh {
                p.rescale(g.straight);
            }
            self.spare.set(i, p);
            target += step;
        }
        std::mem::swap(&mut self.cloud, &mut self.spare);
        self.w.fill(step);
    }

    /// Resampling after a degenerate update (ESS below `DEGENERATE_ESS_FRACTION` N: a reading
    /// far more precise than the cloud, as the first echo after a global start): the few
    /// surviving ancestors would leave only as many distinct length errors. Each copy but the
    /// first of an ancestor gets its seen length errors jittered by h σ (σ their posterior
    /// spread, h Silverman's bandwidth for the effective sample size), and in a straight its
    /// position moved along the reading's constraint, (1 + e) × lever = const, so that the
    /// copy still explains the reading.
    fn rejuvenate(&mut self) {
        self.stats.rejuvenations += 1;
        let mut mean = [0.0f64; WINDOW];
        let mut sq = [0.0f64; WINDOW];
        for (j, err) in self.cloud.err.iter().enumerate() {
            for (&e, &w) in err.iter().zip(&self.w) {
                mean[j] += w * e;
                sq[j] += w * e * e;
            }
        }
        let h = (4.0 / (3.0 * self.ess.max(1.0))).powf(0.2).clamp(0.1, 0.6);
        let sd: [f64; WINDOW] =
            std::array::from_fn(|j| h * (sq[j] - mean[j] * mean[j]).max(0.0).sqrt());
        self.resample();
        let limit = CLIP_SIGMAS * self.noise.map;
        let mut previous = f64::NAN;
        for i in 0..self.n {
            let mut p = self.cloud.get(i);
            // Copies of one ancestor are consecutive and equal.
            let copy = p.s == previous;
            previous = p.s;
            if !copy {
                continue;
            }
            let k = p.seg as usize;
            let (straight, base) = (self.segs.0[k].straight, self.segs.0[k].base);
            let s0 = p.s;
            for (j, &sd_j) in sd.iter().enumerate() {
                if !self.table.seen(base, j, s0) || sd_j <= 0.0 {
                    continue;
                }
                let old = p.err[j];
                let new = (old + sd_j * self.rng.gaussian()).clamp(-limit, limit);
                p.err[j] = new;
                if j == 0 && straight {
                    let lever = self.table.lever_back(p.s)[0];
                    let s = p.s + lever * (1.0 - (1.0 + old) / (1.0 + new));
                    p.s = s.clamp(self.segs.0[k].start, self.segs.0[k].end);
                }
            }
            p.rescale(straight);
            self.cloud.set(i, p);
        }
    }

    /// Lost: resample, then spread every other particle uniformly over the estimate's segment
    /// and `RESPREAD_SEGMENTS` on either side.
    fn respread(&mut self) {
        self.moved_since_range_m = None;
        self.resample();
        let (mean, _) = self.mean_std();
        let k = self.segs.walk(0, mean.clamp(0.0, self.s_max));
        let last = self.segs.0.len().saturating_sub(1);
        let lo = self.segs.0[k.saturating_sub(RESPREAD_SEGMENTS)].start;
        let hi = if k + RESPREAD_SEGMENTS >= last {
            self.s_max
        } else {
            self.segs.0[k + RESPREAD_SEGMENTS].end
        };
        for i in (1..self.n).step_by(2) {
            let s = lo + self.rng.unit() * (hi - lo);
            let p = self.fresh(s);
            self.cloud.set(i, p);
        }
        self.ess = self.n as f64;
    }

    /// A particle's position as the navigator needs it: relative to the end of the straight it
    /// is in. `s` is proportional along the map's straight; with the particle's own length
    /// error `e` the true distance to the straight's end is `(end − s)(1 + e)`, so the map
    /// position at that true distance before the end is `s − (end − s)·e`. (What a stop mark
    /// before a configuration is measured against; at a wall the two agree with the reading.)
    #[inline(always)]
    fn wall_relative(&self, i: usize) -> f64 {
        let s = self.cloud.s[i];
        let g = &self.segs.0[self.cloud.seg[i] as usize];
        if g.straight && s >= g.start && s < g.end {
            s - (g.end - s) * self.cloud.err[0][i]
        } else {
            s
        }
    }

    /// Weighted mean and standard deviation of the particles' arc lengths, m.
    fn mean_std(&self) -> (f64, f64) {
        moments_of(&self.cloud.s, &self.w)
    }

    /// Weighted mean and standard deviation of the particles' wall-relative positions, m.
    fn mean_std_wall_relative(&self) -> (f64, f64) {
        moments(&self.w, self.wall_relative(0), |i| self.wall_relative(i))
    }

    /// The estimate: weighted mean and standard deviation of the particles, the odometry's
    /// speed (low-passed over 0.1 s), the segment at the mean, the next configuration after
    /// the mean and the distance to its start (after the last one: the extraction point B,
    /// `next_config` = `u32::MAX`, `next_kind` = `Extraction`; at or past B: `None`, distance
    /// 0), the last update's effective sample size (before resampling) and mean likelihood
    /// (NaN before the first range update), the converged flag (the particles' spread along
    /// the map below `converged_std_m`, never while lost) and the state. `header.stamp_ns` is the stamp of the last input.
    pub fn estimate(&self) -> PoseEstimate {
        let m = self.mean_std();
        self.estimate_with(m, m.1)
    }

    /// The estimate as the navigator needs it: each particle's position measured back from
    /// the end of the straight it is in with its own length error (`s − (end − s)·e`), so
    /// that a stop mark before a configuration is met at the true distance from it. Its σ
    /// over a straight is the straight's whole length uncertainty (honest about the distance
    /// to the next configuration); at a wall in view both estimates agree with the reading.
    pub fn estimate_wall_relative(&self) -> PoseEstimate {
        self.estimate_with(self.mean_std_wall_relative(), self.mean_std().1)
    }

    /// The estimate of `mean` and `std`, m, from a filter whose particles spread `spread_m`
    /// (m) along the map.
    fn estimate_with(&self, (mean, std): (f64, f64), spread_m: f64) -> PoseEstimate {
        let total = self.route.total_length_m();
        let segment = self
            .route
            .segment_index_at(mean.clamp(0.0, total))
            .unwrap_or(0) as u32;
        let (next_config, next_kind, distance) = match self.route.next_configuration(mean) {
            Some(up) => {
                let kind = if up.configuration.bend().is_some() {
                    ConfigKind::Bend
                } else {
                    ConfigKind::Tee
                };
                (up.configuration.index as u32, kind, up.distance_m)
            }
            None if mean < total => (u32::MAX, ConfigKind::Extraction, total - mean),
            None => (u32::MAX, ConfigKind::None, 0.0),
        };
        // Converged is the filter's own spread along the map (from A), not the σ reported: a
        // wall-relative σ carries the whole straight's length error, which a robot inserted
        // at A (a known position) has from the start without being any less sure where it is
        // on the map. Taken from it, a normal start at A counted as unconverged and waited at
        // the first mark for a fix that a fitting the rangefinder cannot see never gives.
        let converged = spread_m < self.cfg.converged_std_m && self.state != LocalizerState::Lost;
        PoseEstimate {
            header: Header {
                stamp_ns: self.last_stamp_ns,
                ..Header::default()
            },
            arc_length_m: mean,
            std_m: std,
            speed_m_s: self.speed_m_s,
            distance_to_next_m: distance,
            ess_fraction: (self.ess / self.n as f64) as f32,
            segment,
            next_config,
            likelihood: self.likelihood as f32,
            next_kind: next_kind.into(),
            converged: u8::from(converged),
            state: self.state.into(),
            reserved: [0; 5],
        }
    }
}

/// Weighted mean and standard deviation of `v` over the weights `w` (normalised), in one pass
/// about the first value (against cancellation). Four partial sums each: a single one would be
/// a chain of dependent additions, one per particle (four cycles each), the whole cost of the
/// estimate; four lanes of unit-stride loads vectorise.
fn moments_of(v: &[f64], w: &[f64]) -> (f64, f64) {
    let n = w.len();
    let v = &v[..n];
    let origin = v[0];
    let (mut m1, mut m2) = (f64x4::ZERO, f64x4::ZERO);
    let (v4, v_rest) = v.as_chunks::<4>();
    let (w4, w_rest) = w.as_chunks::<4>();
    let o = f64x4::splat(origin);
    for (v, w) in v4.iter().zip(w4) {
        let d = f64x4::new(*v) - o;
        let wd = f64x4::new(*w) * d;
        m1 += wd;
        m2 += wd * d;
    }
    let (mut r1, mut r2) = (0.0, 0.0);
    for (&v, &w) in v_rest.iter().zip(w_rest) {
        let d = v - origin;
        r1 += w * d;
        r2 += w * d * d;
    }
    let m1 = m1.reduce_add() + r1;
    let m2 = m2.reduce_add() + r2;
    (origin + m1, (m2 - m1 * m1).max(0.0).sqrt())
}

/// [`moments_of`] for values computed per particle, `at(i)` (about `origin`).
#[inline(always)]
fn moments(w: &[f64], origin: f64, at: impl Fn(usize) -> f64) -> (f64, f64) {
    let (mut m1, mut m2) = ([0.0f64; 4], [0.0f64; 4]);
    let (w4, rest) = w.as_chunks::<4>();
    for (c, w) in w4.iter().enumerate() {
        for l in 0..4 {
            let d = at(4 * c + l) - origin;
            m1[l] += w[l] * d;
            m2[l] += w[l] * d * d;
        }
    }
    for (i, &w) in rest.iter().enumerate() {
        let d = at(4 * w4.len() + i) - origin;
        m1[0] += w * d;
        m2[0] += w * d * d;
    }
    let m1 = (m1[0] + m1[1]) + (m1[2] + m1[3]);
    let m2 = (m2[0] + m2[1]) + (m2[2] + m2[3]);
    (origin + m1, (m2 - m1 * m1).max(0.0).sqrt())
}

/// Particle `p` moved from segment `from` into `to`: shift its window of length errors (fresh
/// ones for straights entering it), draw its slip scale for the new segment.
#[inline(never)]
fn cross(p: &mut Particle, from: usize, to: usize, segs: &Segments, noise: Noise, rng: &mut Rng) {
    let (b0, b1) = (segs.0[from].base, segs.0[to].base);
    if b1 > b0 {
        for _ in 0..(b1 - b0).min(WINDOW as u32) {
            p.err.rotate_left(1);
            p.err[WINDOW - 1] = rng.gaussian_clipped(noise.map, CLIP_SIGMAS);
        }
    } else if b1 < b0 {
        for _ in 0..(b0 - b1).min(WINDOW as u32) {
            p.err.rotate_right(1);
            p.err[0] = rng.gaussian_clipped(noise.map, CLIP_SIGMAS);
        }
    }
    let straight = segs.0[to].straight;
    p.eta = rng.gaussian_clipped(noise.eta_sd(straight), CLIP_SIGMAS);
    p.seg = to as u32;
    p.rescale(straight);
}

/// `x` clamped to [`lo`, `hi`] by two selects (`maxsd`, `minsd`); NaN gives `lo`. (`f64::clamp`
/// checks lo ≤ hi on every call and keeps NaN.)
#[inline(always)]
fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    let x = if x > lo { x } else { lo };
    if x < hi { x } else { hi }
}

/// A normalised weight, floored at [`WEIGHT_FLOOR`] (a select: `maxpd` when vectorised).
#[inline(always)]
fn floor_weight(w: f64) -> f64 {
    if w > WEIGHT_FLOOR { w } else { WEIGHT_FLOOR }
}
