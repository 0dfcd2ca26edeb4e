//! Truth for the filter from the simulator's physical plant: the default network, its true
//! (perturbed) version, the robot driven by equal wheel voltages with the body held aligned
//! with the pipe (what the stabiliser does), wheel reports at 200 Hz and a range reading every
//! 60 ms with the HC-SR04's noise and dropouts.
#![allow(dead_code)]

use pipebot_config::{Config, LocalizerConfig};
use pipebot_localizer::{ParticleFilter, WheelOdometry};
use pipebot_msgs::{Header, PoseEstimate, RangeSample, RangeStatus};
use pipebot_plant::{MapPerturbation, PhysicalPlant, PhysicalPlantParams};
use pipebot_route::RouteMap;
use pipebot_vmcu::{Plant, WheelDrive};
use pipebot_wire::MotorMode;

/// Wheel report period, s (200 Hz).
pub const DT: f64 = 0.005;
/// Range period in wheel steps (60 ms).
pub const RANGE_EVERY: u32 = 12;

pub fn default_route() -> RouteMap {
    RouteMap::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/routes/default.toml"
    ))
    .expect("the default network")
}

pub fn half_angle() -> f64 {
    pipebot_plant::sensors::HCSR04_HALF_ANGLE_DEG.to_radians()
}

/// One published estimate with the truth at its time.
#[derive(Debug, Clone, Copy)]
pub struct Record {
    /// Plant time, s.
    pub t: f64,
    /// Where on the map the robot truly is, m.
    pub truth_m: f64,
    /// The estimate.
    pub est: PoseEstimate,
    /// Published after a range update (else after a wheel report).
    pub range: bool,
    /// The reading had an echo.
    pub echo: bool,
    /// The reading, m (`None`: no echo, or a wheel report).
    pub reading: Option<f64>,
}

impl Record {
    pub fn error(&self) -> f64 {
        self.est.arc_length_m - self.truth_m
    }
    pub fn ratio(&self) -> f64 {
        self.error().abs() / self.est.std_m.max(1e-12)
    }
}

pub fn range_sample(plant: &PhysicalPlant, stamp_ns: u64) -> RangeSample {
    let (range_m, status) = match plant.range_ahead_m() {
        Some(r) => (r as f32, RangeStatus::Valid),
        None => (f32::NAN, RangeStatus::NoEcho),
    };
    RangeSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        range_m,
        min_range_m: 0.02,
        max_range_m: 4.0,
        field_of_view_rad: (2.0 * half_angle()) as f32,
        status: status.into(),
        ..RangeSample::default()
    }
}

/// How odometry is fed to the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Feed {
    /// All of it.
    All,
    /// Nothing while the truth (map arc length) lies in [from, to) — no wheel reports, no
    /// ranges — and the odometry of that stretch is lost (the MCU restarted its counts): a
    /// kidnap forward by `to − from`.
    Omit { from_m: f64, to_m: f64 },
}

/// One drive through the default network.
#[derive(Debug, Clone)]
pub struct Setup {
    /// Seed of the plant (noise, dropouts, the true network).
    pub seed: u64,
    /// The filter's settings.
    pub cfg: LocalizerConfig,
    /// How odometry reaches the filter.
    pub feed: Feed,
    /// The true network's straights off by up to ± this fraction (N(0, it) clipped at ±it);
    /// `None`: the realistic plant's 3 % clipped at 9 %.
    pub map_error: Option<f64>,
    /// Equal voltage on the three motors, V (6 V: about 0.24 m/s).
    pub volts: f64,
}

impl Setup {
    /// The realistic plant of `seed`, the filter of `cfg`, 6 V, all odometry.
    pub fn new(seed: u64, cfg: &LocalizerConfig) -> Self {
        Self {
            seed,
            cfg: cfg.clone(),
            feed: Feed::All,
            map_error: None,
            volts: 6.0,
        }
    }
}

/// Drives the plant of `seed` through the default network with the filter of `cfg` and
/// returns every published estimate.
pub fn run(seed: u64, cfg: &LocalizerConfig, feed: Feed) -> (Vec<Record>, ParticleFilter) {
    run_setup(&Setup {
        feed,
        ..Setup::new(seed, cfg)
    })
}

/// [`run`] with every option.
pub fn run_setup(setup: &Setup) -> (Vec<Record>, ParticleFilter) {
    let (seed, cfg, feed) = (setup.seed, &setup.cfg, setup.feed);
    let config = Config::default();
    let route = default_route();
    let mut params = PhysicalPlantParams::realistic(&config, route.clone(), seed);
    if let Some(e) = setup.map_error {
        params.perturbation = Some(MapPerturbation {
            seed,
            length_sigma_fraction: e,
            max_sigmas: 1.0,
        });
    }
    let mut plant = PhysicalPlant::new(params);
    let mut filter = ParticleFilter::new(route, cfg, half_angle(), 4.0);
    let mut odo = WheelOdometry::from_robot(&config.robot);
    let volts = setup.volts;
    let drive = [WheelDrive {
        mode: MotorMode::Drive,
        duty: volts / 12.0,
        voltage_v: volts,
    }; 3];
    let end = plant.true_route().total_length_m() - 0.02;
    let mut out = Vec::with_capacity(20_000);
    let mut k = 0u32;
    while plant.state().s_m < end && plant.state().time_s < 150.0 {
        plant.step(DT, &drive);
        // The stabiliser keeps the body aligned with the pipe.
        plant.set_attitude(0.0, 0.0);
        k += 1;
        let t = plant.state().time_s;
        let stamp = (t * 1e9).round() as u64;
        let truth = plant.map_arc_length_m();
        let delta = odo.delta_from_angles(plant.wheel_angles_rad()).unwrap();
        if let Feed::Omit { from_m, to_m } = feed
            && truth >= from_m
            && truth < to_m
        {
            continue;
        }
        filter.predict(delta, stamp);
        out.push(Record {
            t,
            truth_m: truth,
            est: filter.estimate(),
            range: false,
            echo: false,
            reading: None,
        });
        if k.is_multiple_of(RANGE_EVERY) {
            let sample = range_sample(&plant, stamp);
            filter.update_range(&sample);
            out.push(Record {
                t,
                truth_m: truth,
                est: filter.estimate(),
                range: true,
                echo: sample.status.get() == Some(RangeStatus::Valid),
                reading: (sample.status.get() == Some(RangeStatus::Valid))
                    .then_some(f64::from(sample.range_m)),
            });
        }
    }
    (out, filter)
}

/// The stop points of the map where the rangefinder sees a wall (the bends' outer walls and
/// the end cap): configuration start (or B) − stop distance, m.
pub fn seen_stop_points(route: &RouteMap) -> Vec<f64> {
    let mut v: Vec<f64> = route
        .configurations()
        .filter(|c| c.bend().is_some())
        .map(|c| c.stop_at_m())
        .collect();
    if route.end().cap_after_m.is_some() {
        v.push(route.end_stop_at_m());
    }
    v
}

/// Runs `f(seed)` for every seed, on all cores.
pub fn par_seeds<T: Send>(seeds: std::ops::Range<u64>, f: impl Fn(u64) -> T + Sync) -> Vec<T> {
    let seeds: Vec<u64> = seeds.collect();
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    let chunk = seeds.len().div_ceil(threads).max(1);
    std::thread::scope(|scope| {
        let handles: Vec<_> = seeds
            .chunks(chunk)
            .map(|part| {
                let f = &f;
                scope.spawn(move || part.iter().map(|&s| f(s)).collect::<Vec<T>>())
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a seed's run panicked"))
            .collect()
    })
}

/// Honesty figures of a set of published estimates.
#[derive(Debug, Clone, Copy, Default)]
pub struct Honesty {
    /// Estimates.
    pub count: usize,
    /// Estimates whose true error lies inside 3σ.
    pub inside: usize,
    /// Estimates after range updates with an echo, and how many of them lie outside 3σ.
    pub echoes: usize,
    pub echoes_outside: usize,
    /// Largest |error| / σ.
    pub worst_ratio: f64,
    /// Largest |error|, m.
    pub worst_error_m: f64,
    /// Root mean square of error / σ.
    pub rms_ratio: f64,
}

impl Honesty {
    pub fn of<'a>(records: impl IntoIterator<Item = &'a Record>) -> Self {
        let mut h = Honesty::default();
        let mut sq = 0.0;
        for r in records {
            h.count += 1;
            let ratio = r.ratio();
            h.inside += usize::from(ratio <= 3.0);
            if r.echo {
                h.echoes += 1;
                h.echoes_outside += usize::from(ratio > 3.0);
            }
            h.worst_ratio = h.worst_ratio.max(ratio);
            h.worst_error_m = h.worst_error_m.max(r.error().abs());
            sq += ratio * ratio;
        }
        h.rms_ratio = (sq / h.count.max(1) as f64).sqrt();
        h
    }

    pub fn merge(parts: &[Honesty]) -> Self {
        let mut h = Honesty::default();
        let mut sq = 0.0;
        for p in parts {
            h.count += p.count;
            h.inside += p.inside;
            h.echoes += p.echoes;
            h.echoes_outside += p.echoes_outside;
            h.worst_ratio = h.worst_ratio.max(p.worst_ratio);
            h.worst_error_m = h.worst_error_m.max(p.worst_error_m);
            sq += p.rms_ratio * p.rms_ratio * p.count as f64;
        }
        h.rms_ratio = (sq / h.count.max(1) as f64).sqrt();
        h
    }

    /// Fraction of the estimates inside 3σ.
    pub fn coverage(&self) -> f64 {
        self.inside as f64 / self.count.max(1) as f64
    }
}

/// The walls the rangefinder sees on the map: the bends' starts (their outer walls) and B
/// with an end cap, m.
pub fn seen_walls(route: &RouteMap) -> Vec<f64> {
    let mut v: Vec<f64> = route
        .configurations()
        .filter(|c| c.bend().is_some())
        .map(|c| c.start_m())
        .collect();
    if route.end().cap_after_m.is_some() {
        v.push(route.total_length_m());
    }
    v
}

/// The largest σ published while the truth was less than `within` m before any of `walls`, m.
pub fn worst_std_before(records: &[Record], walls: &[f64], within: f64) -> f64 {
    records
        .iter()
        .filter(|r| {
            walls
                .iter()
                .any(|w| r.truth_m < *w && r.truth_m >= w - within)
        })
        .map(|r| r.est.std_m)
        .fold(0.0, f64::max)
}

/// The largest σ published while the truth was within ±2 cm of any of `points`, m.
pub fn worst_std_near(records: &[Record], points: &[f64]) -> f64 {
    records
        .iter()
        .filter(|r| points.iter().any(|p| (r.truth_m - p).abs() < 0.02))
        .map(|r| r.est.std_m)
        .fold(0.0, f64::max)
}
