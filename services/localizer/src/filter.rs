//! [`ParticleFilter`]: the particles, the motion and measurement updates, resampling, the
//! kidnap detector and the published estimate. See the crate docs for the model.

use pipebot_config::{LocalizerConfig, LocalizerInit};
use pipebot_msgs::{ConfigKind, Header, LocalizerState, PoseEstimate, RangeSample, RangeStatus};
use pipebot_route::{RouteMap, SegmentKind};

use crate::rng::Rng;
use crate::table::{BeamParams, Entry, RangeTable, WINDOW, window_bases};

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

/// Counters of what the filter has done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FilterStats {
    /// Odometry steps applied.
    pub predicts: u64,
    /// Odometry steps refused (a non-finite distance).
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
}

/// Per-segment constants of the route, for the particles' segment bookkeeping.
#[derive(Debug, Clone, Copy)]
struct Seg {
    start: f64,
    end: f64,
    /// Ordinal of the window's first straight here (see `table::window_bases`).
    base: u32,
    straight: bool,
    /// A straight with listed reflectors (whose levers come from the table).
    reflectors: bool,
}

/// The route's segments.
#[derive(Debug, Clone)]
struct Segments(Vec<Seg>);

impl Segments {
    fn new(route: &RouteMap) -> Self {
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

/// One particle.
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
    particles: Vec<Particle>,
    /// Resampling target, swapped with `particles`.
    spare: Vec<Particle>,
    w: Vec<f64>,
    rng: Rng,
    state: LocalizerState,
    last_odometry_ns: Option<u64>,
    last_stamp_ns: u64,
    speed_m_s: f64,
    ess: f64,
    likelihood: f64,
    low_count: u32,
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
        let segs = Segments::new(&route);
        let mut f = Self {
            route,
            n,
            max_range_m,
            s_max,
            table,
            segs,
            noise,
            particles: vec![Particle::default(); n],
            spare: vec![Particle::default(); n],
            w: vec![1.0 / n as f64; n],
            rng: Rng::new(cfg.seed),
            state: LocalizerState::Idle,
            last_odometry_ns: None,
            last_stamp_ns: 0,
            speed_m_s: 0.0,
            ess: n as f64,
            likelihood: f64::NAN,
            low_count: 0,
            stats: FilterStats::default(),
            cfg,
        };
        let first_end = f.segs.0.first().map_or(0.0, |s| s.end);
        for i in 0..n {
            let s = match f.cfg.init {
                LocalizerInit::Insertion => (f.rng.gaussian() * f.cfg.init_std_m.abs()).max(0.0),
                LocalizerInit::Global => f.rng.unit() * first_end,
            };
            f.particles[i] = f.fresh(s.min(f.s_max));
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
        self.particles.iter().zip(&self.w).map(|(p, &w)| (p.s, w))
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
        (r.is_finite() && e.p_echo >= 0.5).then_some(r)
    }

    /// Grid step of the lookup table, m, and its number of entries.
    pub fn table_size(&self) -> (f64, usize) {
        (self.table.step_m(), self.table.len())
    }

    /// Motion update: the robot's odometry advanced by `delta_odometry_m` (m along the pipe:
    /// mean wheel angle × wheel radius) up to `stamp_ns` (host time, ns). Each particle moves
    /// by delta (1 + η) / (1 + e) in a straight (e its length error for the straight, η its
    /// slip scale there), delta (1 + η) in a configuration, plus white noise of
    /// `slip_noise_fraction` √|delta| (m, √m); see the crate docs. A non-finite delta is
    /// counted and ignored.
    pub fn predict(&mut self, delta_odometry_m: f64, stamp_ns: u64) {
        if !delta_odometry_m.is_finite() {
            self.stats.rejected_odometry += 1;
            return;
        }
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
        if delta_odometry_m == 0.0 {
            return;
        }
        // Uniform white noise of the same variance (the sum over many encoder steps is normal).
        let white = self.noise.white * delta_odometry_m.abs().sqrt() * 3f64.sqrt();
        let s_max = self.s_max;
        let segs = &self.segs;
        // A local copy keeps the generator's state in registers.
        let mut rng = self.rng.clone();
        let noise = self.noise;
        for p in &mut self.particles {
            let s = (p.s + delta_odometry_m * p.scale + white * rng.symmetric()).clamp(0.0, s_max);
            p.s = s;
            let k = p.seg as usize;
            let g = &segs.0[k];
            if s >= g.end || s < g.start {
                let k2 = segs.walk(k, s);
                if k2 != k {
                    cross(p, k, k2, segs, noise, &mut rng);
                }
            }
        }
        self.rng = rng;
    }

    /// Measurement update with one forward rangefinder sample: beam-model weights, effective
    /// sample size, systematic resampling below `resample_ess_fraction`, the kidnap detector.
    /// `Invalid` samples are counted and skipped.
    pub fn update_range(&mut self, sample: &RangeSample) {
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
        let c = &self.cfg;
        // Outcomes: an echo where the geometry gives one (hit, short, random), an echo in
        // open pipe (short or random), no echo where a wall is expected (the max-range spike
        // and the uniform part's density at max range: a missing echo is a max-range reading),
        // no echo in open pipe (the "hit" of open pipe, plus the same).
        let rand = c.z_rand / self.max_range_m;
        let no_echo_wall = c.z_max + rand;
        let no_echo_open = c.z_hit + c.z_max + rand;
        let open_short =
            c.z_short * c.lambda_short / (1.0 - (-c.lambda_short * self.max_range_m).exp());
        let decay = z.map_or(0.0, |z| (-c.lambda_short * z).exp());
        let table = &self.table;
        let segs = &self.segs;
        let gauss_table = &*GAUSS;
        // The weights sum to 1 before the update, so their sum after it is the mean
        // likelihood.
        let mut total = 0.0;
        match z {
            Some(z) => {
                let open = open_short * decay;
                for (p, w) in self.particles.iter_mut().zip(self.w.iter_mut()) {
                    let (r, e) = expected(p, shift, table, segs);
                    let like = if r.is_finite() {
                        let x = (z - r) * e.inv_sigma;
                        let hit = e.hit_norm * gauss(x, gauss_table);
                        // Branch-free: which side of the wall a particle is on is a coin
                        // toss near the estimate.
                        let short = f64::from(u8::from(z <= r)) * e.short_norm * decay;
                        e.p_echo * (hit + short - open) + open + rand
                    } else {
                        open + rand
                    };
                    *w *= like;
                    total += *w;
                }
            }
            None => {
                for (p, w) in self.particles.iter_mut().zip(self.w.iter_mut()) {
                    let (r, e) = expected(p, shift, table, segs);
                    let like = if r.is_finite() {
                        e.p_echo * (no_echo_wall - no_echo_open) + no_echo_open
                    } else {
                        no_echo_open
                    };
                    *w *= like;
                    total += *w;
                }
            }
        }
        let mean = total;
        if total > 0.0 && total.is_finite() {
            // Normalise, with a floor: particles far in the tails would otherwise sink into
            // subnormal numbers within a few dozen updates without resampling, where every
            // operation on them costs a hundred times more.
            let inv = 1.0 / total;
            let mut sq = 0.0;
            for w in &mut self.w {
                *w = (*w * inv).max(WEIGHT_FLOOR);
                sq += *w * *w;
            }
            self.ess = 1.0 / sq;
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
            let mut p = self.particles[j];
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
            self.spare[i] = p;
            target += step;
        }
        std::mem::swap(&mut self.particles, &mut self.spare);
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
        for (p, &w) in self.particles.iter().zip(&self.w) {
            for j in 0..WINDOW {
                let e = p.err[j];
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
            let mut p = self.particles[i];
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
            self.particles[i] = p;
        }
    }

    /// Lost: resample, then spread every other particle uniformly over the estimate's segment
    /// and `RESPREAD_SEGMENTS` on either side.
    fn respread(&mut self) {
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
            self.particles[i] = self.fresh(s);
        }
        self.ess = self.n as f64;
    }

    /// Weighted mean and standard deviation of the particles' arc lengths, m (one pass,
    /// about the first particle against cancellation).
    /// A particle's position as the navigator needs it: relative to the end of the straight it
    /// is in. `s` is proportional along the map's straight; with the particle's own length
    /// error `e` the true distance to the straight's end is `(end − s)(1 + e)`, so the map
    /// position at that true distance before the end is `s − (end − s)·e`. (What a stop mark
    /// before a configuration is measured against; at a wall the two agree with the reading.)
    fn wall_relative(&self, p: &Particle) -> f64 {
        let g = &self.segs.0[p.seg as usize];
        if g.straight && p.s >= g.start && p.s < g.end {
            p.s - (g.end - p.s) * p.err[0]
        } else {
            p.s
        }
    }

    fn mean_std(&self) -> (f64, f64) {
        self.mean_std_by(|p| p.s)
    }

    fn mean_std_by(&self, at: impl Fn(&Particle) -> f64) -> (f64, f64) {
        let origin = at(&self.particles[0]);
        let (mut m1, mut m2) = (0.0, 0.0);
        for (p, &w) in self.particles.iter().zip(&self.w) {
            let d = at(p) - origin;
            m1 += w * d;
            m2 += w * d * d;
        }
        (origin + m1, (m2 - m1 * m1).max(0.0).sqrt())
    }

    /// The estimate: weighted mean and standard deviation of the particles, the odometry's
    /// speed (low-passed over 0.1 s), the segment at the mean, the next configuration after
    /// the mean and the distance to its start (after the last one: the extraction point B,
    /// `next_config` = `u32::MAX`, `next_kind` = `Extraction`; at or past B: `None`, distance
    /// 0), the last update's effective sample size (before resampling) and mean likelihood
    /// (NaN before the first range update), the converged flag (std below `converged_std_m`,
    /// never while lost) and the state. `header.stamp_ns` is the stamp of the last input.
    pub fn estimate(&self) -> PoseEstimate {
        self.estimate_with(self.mean_std())
    }

    /// The estimate as the navigator needs it: each particle's position measured back from
    /// the end of the straight it is in with its own length error (`s − (end − s)·e`), so
    /// that a stop mark before a configuration is met at the true distance from it. Its σ
    /// over a straight is the straight's whole length uncertainty (honest about the distance
    /// to the next configuration); at a wall in view both estimates agree with the reading.
    pub fn estimate_wall_relative(&self) -> PoseEstimate {
        self.estimate_with(self.mean_std_by(|p| self.wall_relative(p)))
    }

    fn estimate_with(&self, (mean, std): (f64, f64)) -> PoseEstimate {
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
        let converged = std < self.cfg.converged_std_m && self.state != LocalizerState::Lost;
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

/// Steps per standard deviation of [`GAUSS`].
const GAUSS_STEPS: f64 = 32.0;

/// exp(−x²/2) for x = k / 32, k = 0…255 (x up to 8σ), then two zeros.
static GAUSS: std::sync::LazyLock<[f64; 258]> = std::sync::LazyLock::new(|| {
    std::array::from_fn(|k| {
        let x = k as f64 / GAUSS_STEPS;
        if k < 256 { (-0.5 * x * x).exp() } else { 0.0 }
    })
});

/// exp(−x²/2) from [`GAUSS`], linear between its points (relative error below
/// 1.2 |x² − 1| / 8192: 1e-3 at 3σ; 0 from 8σ on): the library's `exp` would cost more than
/// the rest of a particle's update, and a table gives the same result on every platform.
#[inline]
fn gauss(x: f64, table: &[f64; 258]) -> f64 {
    let u = (x.abs() * GAUSS_STEPS).min(256.0);
    let k = crate::table::floor_index(u).min(256);
    let f = u - k as f64;
    let (a, b) = (table[k], table[k + 1]);
    a + f * (b - a)
}

#[cfg(test)]
pub(crate) fn gauss_for_test(x: f64) -> f64 {
    gauss(x, &GAUSS)
}

/// The reading particle `p` expects (its lookup moved by `shift`, m; NaN: no echo) and the
/// table entry it comes from. In a straight the particle's own length error moves the lookup
/// (exact across the geometry's kinks: a particle whose straight is (1 + e) times the map's
/// reads what the map reads lever × e further back); the straights further on enter linearly
/// through the sensitivities. (Linear for the own straight too where the move would go back
/// past the straight's start or the last reflector passed, whose geometry is another.)
#[inline(always)]
fn expected<'t>(
    p: &Particle,
    shift: f64,
    table: &'t RangeTable,
    segs: &Segments,
) -> (f64, &'t Entry) {
    let x = p.s + shift;
    let g = &segs.0[p.seg as usize];
    let mut first = 0;
    let mut at = x;
    if g.straight {
        let [lever, back_max] = if g.reflectors {
            table.lever_back(x)
        } else {
            [g.end - x, x - g.start]
        };
        let back = lever * p.err[0];
        if lever > 0.0 && back < back_max - REGIME_MARGIN_M {
            at = x - back;
            first = 1;
        }
    }
    let (mut r, e) = table.lookup(at);
    if e.base == g.base {
        let own = if first == 0 { e.l[0] * p.err[0] } else { 0.0 };
        r += own + e.l[1] * p.err[1] + e.l[2] * p.err[2];
    } else {
        let dq = i64::from(e.base) - i64::from(g.base);
        for (j, &l) in e.l.iter().enumerate() {
            let q = j as i64 + dq;
            if (first as i64..WINDOW as i64).contains(&q) {
                r += l * p.err[q as usize];
            }
        }
    }
    (r, e)
}
