//! Campaigns: many lockstep missions over generated worlds
//! ([`crate::worlds`]) and seeds, in parallel over the cores, judged on the plant's truth.
//!
//! Mission `seed` is world `seed` ([`crate::worlds::generate_within`]) driven as
//! `pipebot run --sim --seed seed` drives its network ([`pipebot_plant::sim_params`]: the
//! straights off the map by σ 3 %, sensor noise, inertia error and actuation delay from the
//! same seed; the localizer seeded with it too), at the campaign's speed or, by default,
//! 0.1 m/s for even seeds and 0.3 m/s for odd ones. Dwells are capped at 1 s (what is measured
//! there does not move the robot). So a failure's seed re-runs alone, identically
//! ([`run_mission`]).
//!
//! The report ([`CampaignReport`]) gives the share reaching B, every failure with its seed and
//! class ([`FailureClass`]), the stops' true errors (wall in view or blind, per speed) and the
//! filter's consistency over every published pose: the share whose true error is outside 3σ,
//! and the RMS σ against the RMS true error (a consistent filter: about 0.3 % outside, ratio
//! about 1; an inflated σ shows as a ratio well above 1 even with nothing outside).

use std::collections::BTreeMap;
use std::fmt;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use pipebot_config::Config;
use serde::Serialize;

use crate::mission::{MissionOptions, MissionSim, StopSummary, map_truth_m};
use crate::worlds::{WorldLimits, generate_within};

/// How a campaign is run.
#[derive(Debug, Clone)]
pub struct CampaignOptions {
    /// The first mission's seed; missions take `first_seed`, `first_seed + 1`, ….
    pub first_seed: u64,
    /// Number of missions.
    pub missions: u64,
    /// Missions run at once (threads; at least 1).
    pub jobs: usize,
    /// Mission speed, m/s (`None`: 0.1 for even seeds, 0.3 for odd ones).
    pub speed_m_s: Option<f64>,
    /// The worlds' length range.
    pub limits: WorldLimits,
    /// Cap on each dwell, s.
    pub max_dwell_s: f64,
    /// The robot's configuration (seeds and speed are set per mission).
    pub config: Config,
}

impl Default for CampaignOptions {
    fn default() -> Self {
        Self {
            first_seed: 1,
            missions: 100,
            jobs: std::thread::available_parallelism().map_or(1, usize::from),
            speed_m_s: None,
            limits: WorldLimits::default(),
            max_dwell_s: 1.0,
            config: Config::default(),
        }
    }
}

/// The speed of mission `seed` under `opts`, m/s.
pub fn mission_speed_m_s(seed: u64, opts: &CampaignOptions) -> f64 {
    opts.speed_m_s
        .unwrap_or(if seed.is_multiple_of(2) { 0.1 } else { 0.3 })
}

/// Why a mission did not reach B.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum FailureClass {
    /// The start (or a global start's mark) never converged: "localizer unconverged at …".
    LocalizerUnconverged,
    /// The localizer lost the robot and did not recover in time: "localizer lost … stopped".
    LocalizerLost,
    /// The localizer was lost and re-fixed too far from where the robot was believed.
    ReFixedOff,
    /// The watchdog stopped the mission (stall, slip, attitude, …): "safe stop at …".
    SafeStop,
    /// No progress in a fitting's turn.
    StuckInTurn,
    /// Still under way when the campaign's time limit ran out.
    Timeout,
    /// The mission was aborted or returned (nothing in a campaign asks for either).
    AbortedOrReturned,
    /// The simulation itself failed (the attitude filter did not align, the navigator refused
    /// the map): a bug, never a navigation outcome.
    Panic,
    /// A failure whose detail matches none of the above.
    Other,
}

impl FailureClass {
    /// Short name, as printed.
    pub fn name(self) -> &'static str {
        match self {
            Self::LocalizerUnconverged => "localizer unconverged",
            Self::LocalizerLost => "localizer lost",
            Self::ReFixedOff => "re-fixed off",
            Self::SafeStop => "safe stop",
            Self::StuckInTurn => "stuck in a turn",
            Self::Timeout => "timeout",
            Self::AbortedOrReturned => "aborted/returned",
            Self::Panic => "simulation panic",
            Self::Other => "other",
        }
    }
}

/// The class of a mission that ended in `final_state` (`MissionSummary::final_state`,
/// "State: detail"); `None` when it completed.
pub fn classify(final_state: &str) -> Option<FailureClass> {
    let (state, detail) = final_state.split_once(':').unwrap_or((final_state, ""));
    Some(match state.trim() {
        "Completed" => return None,
        "Failed" => {
            if detail.contains("unconverged") {
                FailureClass::LocalizerUnconverged
            } else if detail.contains("re-fixed") {
                FailureClass::ReFixedOff
            } else if detail.contains("localizer lost") {
                FailureClass::LocalizerLost
            } else if detail.contains("safe stop") {
                FailureClass::SafeStop
            } else if detail.contains("no progress") {
                FailureClass::StuckInTurn
            } else {
                FailureClass::Other
            }
        }
        "Aborted" | "Returned" => FailureClass::AbortedOrReturned,
        _ => FailureClass::Timeout,
    })
}

/// One mission's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct MissionOutcome {
    /// The mission's seed (world, plant, localizer).
    pub seed: u64,
    /// Mission speed, m/s.
    pub speed_m_s: f64,
    /// The world, in one line.
    pub world: String,
    /// The world's length on the map, m.
    pub length_m: f64,
    /// Configurations (bends and tees) on the route.
    pub fittings: usize,
    /// The world's kind, for the report's breakdown ([`WorldKind`]).
    pub kind: WorldKind,
    /// The robot stopped at B.
    pub reached_b: bool,
    /// Why not.
    pub failure: Option<FailureClass>,
    /// The navigator's final state and detail (or the panic's message).
    pub final_state: String,
    /// Simulated mission time, s.
    pub duration_s: f64,
    /// The stops, against the truth.
    pub stops: Vec<StopSummary>,
    /// Published poses.
    pub poses: u64,
    /// Published poses whose true error was outside 3σ.
    pub outside_3sigma: u64,
    /// Σ true error² over the poses, m².
    pub sum_error2_m2: f64,
    /// Σ σ² over the poses, m².
    pub sum_std2_m2: f64,
    /// The same over the poses published as converged only (what the navigator trusts).
    pub converged: PoseConsistency,
}

/// Poses against the truth: how many, how many outside 3σ, Σ error², Σ σ².
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PoseConsistency {
    /// Poses.
    pub poses: u64,
    /// Of them, with the true error outside 3σ.
    pub outside_3sigma: u64,
    /// Σ true error², m².
    pub sum_error2_m2: f64,
    /// Σ σ², m².
    pub sum_std2_m2: f64,
}

impl PoseConsistency {
    fn add(&mut self, error_m: f64, std_m: f64) {
        self.poses += 1;
        self.outside_3sigma += u64::from(error_m.abs() > 3.0 * std_m);
        self.sum_error2_m2 += error_m * error_m;
        self.sum_std2_m2 += std_m * std_m;
    }

    fn merge(&mut self, o: &Self) {
        self.poses += o.poses;
        self.outside_3sigma += o.outside_3sigma;
        self.sum_error2_m2 += o.sum_error2_m2;
        self.sum_std2_m2 += o.sum_std2_m2;
    }

    /// RMS true error, m.
    pub fn rms_error_m(&self) -> f64 {
        (self.sum_error2_m2 / self.poses.max(1) as f64).sqrt()
    }

    /// RMS σ, m.
    pub fn rms_std_m(&self) -> f64 {
        (self.sum_std2_m2 / self.poses.max(1) as f64).sqrt()
    }

    /// Share outside 3σ, 0…1.
    pub fn outside_share(&self) -> f64 {
        self.outside_3sigma as f64 / self.poses.max(1) as f64
    }
}

/// What kind of world a mission ran in: the features the issue names as failing, first match
/// wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WorldKind {
    /// A straight from A to B: no fitting at all.
    NoFitting,
    /// The first fitting is a tee the rangefinder cannot see, after a straight over 1 m.
    InvisibleFirstTee,
    /// A tee turning up or down onto a vertical riser.
    Riser,
    /// None of the above.
    Other,
}

impl WorldKind {
    fn of(f: &crate::worlds::WorldFeatures, fittings: usize) -> Self {
        if fittings == 0 {
            Self::NoFitting
        } else if f.invisible_first_fitting {
            Self::InvisibleFirstTee
        } else if f.risers > 0 {
            Self::Riser
        } else {
            Self::Other
        }
    }

    /// Short name, as printed.
    pub fn name(self) -> &'static str {
        match self {
            Self::NoFitting => "no fitting",
            Self::InvisibleFirstTee => "invisible first tee",
            Self::Riser => "with a riser",
            Self::Other => "other",
        }
    }
}

/// The simulated-time limit of a mission on `length_m` of route with `fittings`
/// configurations at `speed` m/s, s: three times the driving time, a minute per stop and two
/// minutes to start (a global start's convergence, the alignment).
pub fn time_limit_s(length_m: f64, fittings: usize, speed_m_s: f64) -> f64 {
    3.0 * length_m / speed_m_s + 60.0 * (fittings as f64 + 1.0) + 120.0
}

/// Runs mission `seed` alone, as the campaign runs it (a failure's re-run).
pub fn run_mission(seed: u64, opts: &CampaignOptions) -> MissionOutcome {
    let speed = mission_speed_m_s(seed, opts);
    let world = generate_within(seed, &opts.limits);
    let fittings = world.route.configuration_count();
    let mut outcome = MissionOutcome {
        seed,
        speed_m_s: speed,
        world: world.features.summary(),
        length_m: world.route.total_length_m(),
        fittings,
        kind: WorldKind::of(&world.features, fittings),
        reached_b: false,
        failure: Some(FailureClass::Panic),
        final_state: String::new(),
        duration_s: 0.0,
        stops: Vec::new(),
        poses: 0,
        outside_3sigma: 0,
        sum_error2_m2: 0.0,
        sum_std2_m2: 0.0,
        converged: PoseConsistency::default(),
    };
    let mut config = opts.config.clone();
    config.sim.seed = seed;
    config.localizer.seed = seed;
    config.mission.speed_m_s = speed;
    let mission_opts = MissionOptions {
        max_s: time_limit_s(outcome.length_m, fittings, speed),
        max_dwell_s: opts.max_dwell_s,
        ..MissionOptions::default()
    };
    let route = world.route;
    // A panic is a simulation bug: it is reported as one mission's outcome, not the campaign's
    // end (nothing of the closure's state is used after it).
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
        let mut sim = MissionSim::new(&config, pipebot_plant::sim_params(&config, route));
        let mut seen = 0;
        let (mut n, mut outside, mut e2, mut s2) = (0u64, 0u64, 0.0f64, 0.0f64);
        let mut converged = PoseConsistency::default();
        let summary = sim.run(&mission_opts, |s| {
            if s.navigation_steps() == seen {
                return;
            }
            seen = s.navigation_steps();
            let p = s.pose();
            let err = p.arc_length_m - map_truth_m(s.cl.plant());
            n += 1;
            if err.abs() > 3.0 * p.std_m {
                outside += 1;
            }
            e2 += err * err;
            s2 += p.std_m * p.std_m;
            if p.converged == 1 {
                converged.add(err, p.std_m);
            }
        });
        (summary, n, outside, e2, s2, converged)
    }));
    match run {
        Ok((summary, n, outside, e2, s2, converged)) => {
            outcome.failure = if summary.reached_b {
                None
            } else {
                Some(classify(&summary.final_state).unwrap_or(FailureClass::Other))
            };
            outcome.reached_b = summary.reached_b;
            outcome.final_state = summary.final_state;
            outcome.duration_s = summary.duration_s;
            outcome.stops = summary.stops;
            outcome.poses = n;
            outcome.outside_3sigma = outside;
            outcome.sum_error2_m2 = e2;
            outcome.sum_std2_m2 = s2;
            outcome.converged = converged;
        }
        Err(payload) => {
            outcome.final_state = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_else(|| "panic".to_owned());
        }
    }
    outcome
}

/// Runs the campaign: `opts.missions` missions over `opts.jobs` threads; `progress` sees each
/// outcome as it finishes (from the thread that ran it). The outcomes are in seed order.
pub fn run_campaign(
    opts: &CampaignOptions,
    progress: impl Fn(&MissionOutcome) + Sync,
) -> CampaignReport {
    let next = AtomicU64::new(0);
    let done = Mutex::new(Vec::with_capacity(opts.missions.min(1 << 20) as usize));
    let jobs = opts.jobs.max(1).min(opts.missions.max(1) as usize);
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= opts.missions {
                        break;
                    }
                    let o = run_mission(opts.first_seed.wrapping_add(k), opts);
                    progress(&o);
                    done.lock().unwrap_or_else(|e| e.into_inner()).push(o);
                }
            });
        }
    });
    let mut missions = done.into_inner().unwrap_or_else(|e| e.into_inner());
    missions.sort_by_key(|o| o.seed);
    CampaignReport::new(missions)
}

/// The distribution of one kind of stop's true errors.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StopStats {
    /// Mission speed, m/s.
    pub speed_m_s: f64,
    /// The rangefinder saw the wall that fixes the stop.
    pub wall_seen: bool,
    /// Stops.
    pub count: usize,
    /// Mean true error (+ past the mark), m.
    pub mean_m: f64,
    /// Median, 95th percentile and largest |true error|, m.
    pub median_abs_m: f64,
    /// See `median_abs_m`.
    pub p95_abs_m: f64,
    /// See `median_abs_m`.
    pub max_abs_m: f64,
    /// 95th percentile and largest |true error| / σ at the stop.
    pub p95_sigmas: f64,
    /// See `p95_sigmas`.
    pub max_sigmas: f64,
    /// Stops beyond the issue's target (wall in view: 2 cm at 0.1 m/s, 4 cm at 0.3 m/s and
    /// above, interpolated between; blind: 3σ).
    pub beyond_target: usize,
}

/// The issue's wall-in-view stop tolerance at `speed` m/s, m.
pub fn wall_stop_tolerance_m(speed_m_s: f64) -> f64 {
    (0.02 + (speed_m_s - 0.1) * 0.1).clamp(0.02, 0.04)
}

/// Nearest-rank percentile of sorted values (`q` in 0…1).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[k - 1]
}

impl StopStats {
    fn of(speed_m_s: f64, wall_seen: bool, stops: &[StopSummary]) -> Self {
        let mut abs: Vec<f64> = stops.iter().map(|s| s.position_error_m.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let mut sig: Vec<f64> = stops
            .iter()
            .map(|s| s.position_error_m.abs() / s.std_m)
            .collect();
        sig.sort_by(f64::total_cmp);
        let tol = wall_stop_tolerance_m(speed_m_s);
        let beyond = stops
            .iter()
            .filter(|s| {
                if wall_seen {
                    s.position_error_m.abs() > tol
                } else {
                    s.position_error_m.abs() > 3.0 * s.std_m
                }
            })
            .count();
        Self {
            speed_m_s,
            wall_seen,
            count: stops.len(),
            mean_m: stops.iter().map(|s| s.position_error_m).sum::<f64>() / stops.len() as f64,
            median_abs_m: percentile(&abs, 0.5),
            p95_abs_m: percentile(&abs, 0.95),
            max_abs_m: abs.last().copied().unwrap_or(f64::NAN),
            p95_sigmas: percentile(&sig, 0.95),
            max_sigmas: sig.last().copied().unwrap_or(f64::NAN),
            beyond_target: beyond,
        }
    }
}

/// A campaign's figures.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignReport {
    /// Missions run.
    pub missions: usize,
    /// Missions that reached B.
    pub reached_b: usize,
    /// Failures per class.
    pub failures_by_class: BTreeMap<FailureClass, usize>,
    /// Missions and those reaching B, per kind of world.
    pub by_world: BTreeMap<WorldKind, (usize, usize)>,
    /// Stop-error distributions, by speed and wall in view.
    pub stops: Vec<StopStats>,
    /// Published poses over all missions.
    pub poses: u64,
    /// Of them, with the true error outside 3σ.
    pub outside_3sigma: u64,
    /// RMS true error over the poses, m.
    pub rms_error_m: f64,
    /// RMS σ over the poses, m.
    pub rms_std_m: f64,
    /// The same over the poses published as converged.
    pub converged: PoseConsistency,
    /// Every mission, in seed order.
    pub outcomes: Vec<MissionOutcome>,
}

impl CampaignReport {
    /// The figures of `outcomes`.
    pub fn new(outcomes: Vec<MissionOutcome>) -> Self {
        let mut failures_by_class = BTreeMap::new();
        for f in outcomes.iter().filter_map(|o| o.failure) {
            *failures_by_class.entry(f).or_insert(0) += 1;
        }
        let mut by_world = BTreeMap::new();
        for o in &outcomes {
            let e: &mut (usize, usize) = by_world.entry(o.kind).or_default();
            e.0 += 1;
            e.1 += usize::from(o.reached_b);
        }
        // Speeds keyed in mm/s, so 0.1 and 0.1000001 are one bucket.
        let mut groups: BTreeMap<(i64, bool), Vec<StopSummary>> = BTreeMap::new();
        for o in &outcomes {
            for s in &o.stops {
                groups
                    .entry(((o.speed_m_s * 1e3).round() as i64, s.wall_seen))
                    .or_default()
                    .push(*s);
            }
        }
        let stops = groups
            .iter()
            .map(|(&(mm_s, wall), v)| StopStats::of(mm_s as f64 * 1e-3, wall, v))
            .collect();
        let poses: u64 = outcomes.iter().map(|o| o.poses).sum();
        let e2: f64 = outcomes.iter().map(|o| o.sum_error2_m2).sum();
        let s2: f64 = outcomes.iter().map(|o| o.sum_std2_m2).sum();
        let n = poses.max(1) as f64;
        let mut converged = PoseConsistency::default();
        for o in &outcomes {
            converged.merge(&o.converged);
        }
        Self {
            missions: outcomes.len(),
            reached_b: outcomes.iter().filter(|o| o.reached_b).count(),
            failures_by_class,
            by_world,
            stops,
            poses,
            outside_3sigma: outcomes.iter().map(|o| o.outside_3sigma).sum(),
            rms_error_m: (e2 / n).sqrt(),
            rms_std_m: (s2 / n).sqrt(),
            converged,
            outcomes,
        }
    }

    /// Share of the missions that reached B, 0…1.
    pub fn reached_share(&self) -> f64 {
        self.reached_b as f64 / self.missions.max(1) as f64
    }

    /// Share of the poses outside 3σ, 0…1.
    pub fn outside_share(&self) -> f64 {
        self.outside_3sigma as f64 / self.poses.max(1) as f64
    }

    /// RMS σ / RMS true error (≈ 1 when consistent; ≫ 1 inflated, ≪ 1 overconfident).
    pub fn std_to_error_ratio(&self) -> f64 {
        self.rms_std_m / self.rms_error_m
    }

    /// The missions that did not reach B.
    pub fn failures(&self) -> impl Iterator<Item = &MissionOutcome> {
        self.outcomes.iter().filter(|o| !o.reached_b)
    }
}

impl fmt::Display for CampaignReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "reached B: {} of {} ({:.1} %)",
            self.reached_b,
            self.missions,
            100.0 * self.reached_share()
        )?;
        for (class, n) in &self.failures_by_class {
            writeln!(f, "  failed: {:<27} {n}", class.name())?;
        }
        for (kind, (n, at_b)) in &self.by_world {
            writeln!(f, "  world {:<29} {at_b} of {n} reached B", kind.name())?;
        }
        if self.reached_b < self.missions {
            writeln!(f, "failures (re-run one: pipebot campaign --seed N):")?;
            for o in self.failures() {
                writeln!(
                    f,
                    "  seed {:>6} {:.1} m/s [{}] {}: {} — {}",
                    o.seed,
                    o.speed_m_s,
                    o.failure.map_or("?", FailureClass::name),
                    o.world,
                    o.final_state,
                    format_args!("{:.0} s", o.duration_s)
                )?;
            }
        }
        writeln!(
            f,
            "stops (true error, + past the mark)   n   mean mm  |e| p50  p95   max mm  \
             p95 σ  max σ  beyond target"
        )?;
        for s in &self.stops {
            let target = if s.wall_seen {
                format!(
                    "{} (> {:.0} mm)",
                    s.beyond_target,
                    wall_stop_tolerance_m(s.speed_m_s) * 1e3
                )
            } else {
                format!("{} (> 3σ)", s.beyond_target)
            };
            writeln!(
                f,
                "  {:.2} m/s {:<24} {:>5} {:>+8.1} {:>8.1} {:>5.1} {:>8.1} {:>6.2} {:>6.2}  {target}",
                s.speed_m_s,
                if s.wall_seen { "wall in view" } else { "blind" },
                s.count,
                s.mean_m * 1e3,
                s.median_abs_m * 1e3,
                s.p95_abs_m * 1e3,
                s.max_abs_m * 1e3,
                s.p95_sigmas,
                s.max_sigmas
            )?;
        }
        writeln!(
            f,
            "filter consistency: {} of {} poses outside 3σ ({:.2} %; consistent: 0.3 %), \
             RMS σ {:.1} mm vs RMS error {:.1} mm (ratio {:.2})",
            self.outside_3sigma,
            self.poses,
            100.0 * self.outside_share(),
            self.rms_std_m * 1e3,
            self.rms_error_m * 1e3,
            self.std_to_error_ratio()
        )?;
        let c = &self.converged;
        writeln!(
            f,
            "  of them converged: {} of {} outside 3σ ({:.2} %), RMS σ {:.1} mm vs RMS error \
             {:.1} mm (ratio {:.2})",
            c.outside_3sigma,
            c.poses,
            100.0 * c.outside_share(),
            c.rms_std_m() * 1e3,
            c.rms_error_m() * 1e3,
            c.rms_std_m() / c.rms_error_m()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_navigators_failure_details_are_classified() {
        let cases = [
            (
                "Failed: localizer unconverged at CT1 mark 30 s: 7.64 m, std 0.427 m",
                FailureClass::LocalizerUnconverged,
            ),
            (
                "Failed: localizer lost at 0.36 m (std 0.412 m) for 30 s: stopped",
                FailureClass::LocalizerLost,
            ),
            (
                "Failed: localizer lost at 3.10 m, re-fixed +4.20 m off at 7.30 m",
                FailureClass::ReFixedOff,
            ),
            (
                "Failed: safe stop at 4.00 m: attitude φ −0° ψ −40°",
                FailureClass::SafeStop,
            ),
            (
                "Failed: no progress in the CT2 turn at 5.00 m (std 0.01): 3 of 90 deg",
                FailureClass::StuckInTurn,
            ),
            ("Running: CT3 ahead", FailureClass::Timeout),
            ("Aborted: by request", FailureClass::AbortedOrReturned),
            ("Failed: something new", FailureClass::Other),
        ];
        for (text, class) in cases {
            assert_eq!(classify(text), Some(class), "{text}");
        }
        assert_eq!(classify("Completed: at B"), None);
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&v, 0.5), 2.0);
        assert_eq!(percentile(&v, 0.95), 4.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn the_wall_tolerance_is_the_issues() {
        assert!((wall_stop_tolerance_m(0.1) - 0.02).abs() < 1e-12);
        assert!((wall_stop_tolerance_m(0.3) - 0.04).abs() < 1e-12);
    }
}
