//! Localisation on whole missions in lockstep: a global start (the position unknown
//! along the first straight; the navigator drives on while the filter converges) converges
//! before the first stop and the mission reaches B; a kidnap (the truth jumps by a segment,
//! unseen by the odometry) is detected from the measurement likelihood and stops the mission
//! with the loss and the last fix in its detail (the navigator does not trust a fix made while
//! holding still: see its crate docs). The default network with the map's straights off by up
//! to ±5 %, as in tests/mission.rs; figures are printed (`--nocapture`).

use pipebot_config::{Config, LocalizerInit};
use pipebot_lockstep::{Kidnap, MissionOptions, MissionSim, MissionSummary, map_truth_m};
use pipebot_msgs::LocalizerState;
use pipebot_plant::{MapPerturbation, sim_params};
use pipebot_route::RouteMap;

fn default_network() -> RouteMap {
    RouteMap::from_toml_str(
        include_str!("../../../deploy/routes/default.toml"),
        "deploy/routes/default.toml",
    )
    .expect("the default network parses")
}

/// The mission of tests/mission.rs (world `seed`, straights off by up to ±5 %) at the default
/// 0.2 m/s, the localizer started by `init`, the robot `start_m` (true metres) into the first
/// straight.
fn sim(seed: u64, init: LocalizerInit, start_m: f64) -> MissionSim {
    let mut config = Config::default();
    config.sim.seed = seed;
    config.localizer.seed = seed;
    config.localizer.init = init;
    let mut params = sim_params(&config, default_network());
    params.perturbation = Some(MapPerturbation {
        length_sigma_fraction: 0.025,
        max_sigmas: 2.0,
        ..MapPerturbation::new(seed)
    });
    params.start_m = start_m;
    MissionSim::new(&config, params)
}

fn options(kidnap: Option<Kidnap>) -> MissionOptions {
    MissionOptions {
        max_s: 300.0,
        max_dwell_s: 1.0,
        kidnap,
        ..MissionOptions::default()
    }
}

/// Runs `f` for every seed, two at a time (the machine's cores), in seed order.
fn par_seeds<T: Send>(seeds: &[u64], f: impl Fn(u64) -> T + Sync) -> Vec<T> {
    let f = &f;
    seeds
        .chunks(2)
        .flat_map(|pair| {
            std::thread::scope(|s| {
                let handles: Vec<_> = pair.iter().map(|&k| s.spawn(move || f(k))).collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a seed's run panicked"))
                    .collect::<Vec<_>>()
            })
        })
        .collect()
}

/// One published estimate against the truth.
#[derive(Debug, Clone, Copy)]
struct Sample {
    /// Mission time, s.
    t_s: f64,
    /// True position on the map (`map_truth_m`), m.
    truth_m: f64,
    /// True arc length along the true route, m.
    true_s_m: f64,
    arc_length_m: f64,
    std_m: f64,
    state: Option<LocalizerState>,
    converged: bool,
    range_updates: u64,
    lost_events: u64,
}

impl Sample {
    fn of(sim: &MissionSim) -> Self {
        let p = sim.pose();
        let plant = sim.cl.plant();
        let stats = sim.localizer.stats();
        Self {
            t_s: sim.mission_time_s(),
            truth_m: map_truth_m(plant),
            true_s_m: plant.state().s_m,
            arc_length_m: p.arc_length_m,
            std_m: p.std_m,
            state: p.state.get(),
            converged: p.converged == 1,
            range_updates: stats.range_updates,
            lost_events: stats.lost_events,
        }
    }

    fn error_m(&self) -> f64 {
        self.arc_length_m - self.truth_m
    }

    fn sigmas(&self) -> f64 {
        self.error_m().abs() / self.std_m
    }

    fn tracking(&self) -> bool {
        self.state == Some(LocalizerState::Tracking) && self.converged
    }
}

/// Runs the mission, sampling at every navigation step (what the navigator saw: the filter's
/// state between two steps is never seen by it).
fn run(sim: &mut MissionSim, opts: &MissionOptions) -> (MissionSummary, Vec<Sample>) {
    let mut samples = Vec::new();
    let mut seen = 0;
    let summary = sim.run(opts, |s| {
        if s.navigation_steps() != seen {
            seen = s.navigation_steps();
            samples.push(Sample::of(s));
        }
    });
    (summary, samples)
}

// ---------------------------------------------------------------------------------------
// Global start

/// A global start's figures.
struct GlobalStart {
    seed: u64,
    start_m: f64,
    /// The first estimate tracking and converged.
    at: Sample,
    /// True distance driven until then, m.
    driven_m: f64,
    /// CT1's stop mark on the map, m (`map_truth_m` puts the true mark there).
    ct1_mark_m: f64,
    /// The CT1 stop: the estimate's σ, the true distance past the mark (m) and the time (s).
    ct1_std_m: f64,
    ct1_error_m: f64,
    ct1_t_s: f64,
    /// Estimates outside 3σ from convergence to the CT1 stop, and their count.
    outside: (usize, usize),
    summary: MissionSummary,
}

fn global_start(seed: u64) -> GlobalStart {
    // Anywhere in the first 1.5 m of the 2 m straight (true metres), seed by seed.
    let start_m = 0.25 * (seed % 7) as f64;
    let mut sim = sim(seed, LocalizerInit::Global, start_m);
    let ct1 = sim.cl.plant().map_route().configuration(0).unwrap();
    let ct1_mark_m = ct1.start_m() - ct1.action().stop_distance_m;
    let (summary, samples) = run(&mut sim, &options(None));
    let first = samples.first().expect("estimates");
    assert_eq!(
        first.state,
        Some(LocalizerState::Converging),
        "seed {seed}: a global start converges first"
    );
    let k = samples
        .iter()
        .position(Sample::tracking)
        .unwrap_or_else(|| panic!("seed {seed}: never converged: {}", summary.final_state));
    let at = samples[k];
    let ct1_stop = summary
        .stops
        .first()
        .unwrap_or_else(|| panic!("seed {seed}: no stop: {}", summary.final_state));
    assert_eq!(ct1_stop.configuration, 0);
    let upto = samples[k..]
        .iter()
        .take_while(|s| s.t_s <= ct1_stop.t_s)
        .collect::<Vec<_>>();
    let outside = upto.iter().filter(|s| s.sigmas() > 3.0).count();
    GlobalStart {
        seed,
        start_m,
        at,
        driven_m: at.true_s_m - start_m,
        ct1_mark_m,
        ct1_std_m: ct1_stop.std_m,
        ct1_error_m: ct1_stop.position_error_m,
        ct1_t_s: ct1_stop.t_s,
        outside: (outside, upto.len()),
        summary,
    }
}

#[test]
fn a_global_start_converges_before_the_first_stop_and_reaches_b() {
    let seeds: Vec<u64> = (0..6).collect();
    let runs = par_seeds(&seeds, global_start);
    let worst_wall = runs
        .iter()
        .flat_map(|g| g.summary.stops.iter().filter(|s| s.wall_seen))
        .map(|s| s.position_error_m.abs())
        .fold(0.0, f64::max);
    eprintln!(
        "global start: worst wall-in-view stop over the missions {:.1} mm",
        worst_wall * 1e3
    );
    for g in &runs {
        let seed = g.seed;
        eprintln!(
            "seed {seed}: start {:.2} m in; converged after {:.2} m driven ({:.1} s), {:.2} m \
             before CT1's mark, σ {:.1} mm, error {:+.1} mm ({:.2}σ); CT1 stop {:+.1} mm from \
             the mark, σ {:.1} mm; outside 3σ until then {}/{}; {}",
            g.start_m,
            g.driven_m,
            g.at.t_s,
            g.ct1_mark_m - g.at.truth_m,
            g.at.std_m * 1e3,
            g.at.error_m() * 1e3,
            g.at.sigmas(),
            g.ct1_error_m * 1e3,
            g.ct1_std_m * 1e3,
            g.outside.0,
            g.outside.1,
            g.summary.final_state
        );
        assert!(g.at.std_m < 0.05, "seed {seed}");
        assert!(g.at.sigmas() <= 3.0, "seed {seed}: converged off the truth");
        assert!(
            g.at.truth_m < g.ct1_mark_m,
            "seed {seed}: converged only {:.3} m past CT1's mark",
            g.at.truth_m - g.ct1_mark_m
        );
        assert!(g.at.t_s < g.ct1_t_s, "seed {seed}");
        // The CT1 wall is in view at its stop: the stop is as good as after an insertion start.
        assert!(
            g.ct1_error_m.abs() <= 0.02,
            "seed {seed}: CT1 stop {:+.1} mm",
            g.ct1_error_m * 1e3
        );
        assert_eq!(g.outside.0, 0, "seed {seed}: estimates outside 3σ");
        assert!(
            g.summary.reached_b,
            "seed {seed}: {}",
            g.summary.final_state
        );
        assert_eq!(g.summary.stops.len(), 6, "seed {seed}");
        // And the rest of the mission as after an insertion start (tests/mission.rs).
        for s in g.summary.stops.iter().filter(|s| s.wall_seen) {
            assert!(
                s.position_error_m.abs() <= 0.02,
                "seed {seed}: stop {} {:+.1} mm from its mark (wall in view)",
                s.configuration,
                s.position_error_m * 1e3
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// Kidnapping

/// A kidnapped mission's figures.
#[derive(Debug)]
struct Kidnapped {
    seed: u64,
    kidnap: pipebot_lockstep::KidnapRecord,
    /// The estimate when the loss was declared, with the range updates since the jump and
    /// the true distance driven since it.
    lost: Option<(Sample, u64, f64)>,
    /// The first estimate tracking again after the loss (what the navigator checks), and the
    /// true distance driven from the loss to it.
    recovered: Option<(Sample, f64)>,
    /// False alarms before the jump.
    lost_before: u64,
    /// The last estimate before the loss (the navigator's last fix) and its σ, m.
    last_fix: (f64, f64),
    /// True distance driven from the loss to the end, m.
    driven_after_lost_m: f64,
    summary: MissionSummary,
}

fn kidnapped(seed: u64, kidnap: Kidnap) -> Kidnapped {
    let mut sim = sim(seed, LocalizerInit::Insertion, 0.0);
    let (summary, samples) = run(&mut sim, &options(Some(kidnap)));
    let k = sim.kidnapped().expect("the kidnap happened");
    let jump = samples
        .iter()
        .position(|s| s.t_s >= k.t_s)
        .expect("estimates after the jump");
    let lost_before = samples[jump].lost_events;
    let lost = samples[jump..]
        .iter()
        .position(|s| s.lost_events > lost_before)
        .map(|i| {
            let s = samples[jump + i];
            (
                s,
                s.range_updates - k.range_updates,
                s.true_s_m - k.to_true_m,
            )
        });
    let recovered = lost.and_then(|(l, _, _)| {
        samples
            .iter()
            .find(|s| s.t_s > l.t_s && s.state == Some(LocalizerState::Tracking))
            .map(|s| (*s, s.true_s_m - l.true_s_m))
    });
    let at = lost.map_or(samples.len() - 1, |(l, _, _)| {
        samples.iter().position(|s| s.t_s >= l.t_s).unwrap()
    });
    let before = samples[at.saturating_sub(1)];
    let end = samples.last().unwrap();
    Kidnapped {
        seed,
        kidnap: k,
        lost,
        recovered,
        lost_before,
        last_fix: (before.arc_length_m, before.std_m),
        driven_after_lost_m: end.true_s_m - samples[at].true_s_m,
        summary,
    }
}

fn print_kidnap(r: &Kidnapped) {
    let k = &r.kidnap;
    let lost = r.lost.map_or("not detected".to_string(), |(s, n, d)| {
        format!(
            "lost after {n} range updates, {:.2} s, {d:.2} m driven",
            s.t_s - k.t_s
        )
    });
    let rec = r.recovered.map_or("not recovered".to_string(), |(s, d)| {
        format!(
            "tracking again {:.1} s later, {d:.2} m driven, error {:+.1} mm, σ {:.1} mm ({:.2}σ)",
            s.t_s - r.lost.unwrap().0.t_s,
            s.error_m() * 1e3,
            s.std_m * 1e3,
            s.sigmas()
        )
    });
    let walls: Vec<String> = r
        .summary
        .stops
        .iter()
        .filter(|s| s.t_s > k.t_s)
        .map(|s| {
            format!(
                "CT{}{} {:+.1} mm",
                s.configuration + 1,
                if s.wall_seen { "(wall)" } else { "" },
                s.position_error_m * 1e3
            )
        })
        .collect();
    eprintln!(
        "seed {}: jump {:+.2} m at {:.1} s ({:.2} → {:.2} true m); {lost}; {rec}; stops after: \
         [{}]; {}",
        r.seed,
        k.to_true_m - k.from_true_m,
        k.t_s,
        k.from_true_m,
        k.to_true_m,
        walls.join(", "),
        r.summary.final_state
    );
}

/// Checks a kidnapped mission against what the system does (see the navigator's crate docs,
/// "Recovery after a loss"): no false alarm before the jump; the loss detected from the
/// likelihood within `max_updates` range updates of the jump; the robot held from then on; no
/// stop made after the jump; and the mission Failed naming the last fix — after 30 s lost,
/// or at once with the new fix when the filter re-fixes while the robot stands still (a fix
/// from a stationary view, which the navigator does not trust).
fn check_kidnap(r: &Kidnapped, max_updates: u64) {
    let seed = r.seed;
    assert_eq!(
        r.lost_before, 0,
        "seed {seed}: a false alarm before the jump"
    );
    let (lost, updates, _) = r
        .lost
        .unwrap_or_else(|| panic!("seed {seed}: not detected"));
    assert!(
        updates <= max_updates,
        "seed {seed}: detected after {updates} range updates"
    );
    assert!(!r.summary.reached_b, "seed {seed}");
    assert!(
        r.summary.stops.iter().all(|s| s.t_s < r.kidnap.t_s),
        "seed {seed}: a stop after the jump: {:?}",
        r.summary.stops
    );
    let (last, last_std) = r.last_fix;
    let detail = r
        .summary
        .final_state
        .strip_prefix("Failed: ")
        .unwrap_or_else(|| panic!("seed {seed}: {}", r.summary.final_state));
    match r.recovered {
        Some((fix, _)) if fix.t_s - lost.t_s <= 30.0 => {
            let head = format!("localizer lost at {last:.2} m, re-fixed ");
            let tail = format!(" off at {:.2} m", fix.arc_length_m);
            assert!(
                detail.starts_with(&head) && detail.ends_with(&tail),
                "seed {seed}: {detail}"
            );
        }
        _ => assert_eq!(
            detail,
            format!("localizer lost at {last:.2} m (std {last_std:.3} m) for 30 s: stopped"),
            "seed {seed}"
        ),
    }
    // Held: only the braking after the detection.
    assert!(
        r.driven_after_lost_m.abs() < 0.1,
        "seed {seed}: drove {:.2} m after the loss",
        r.driven_after_lost_m
    );
}

/// Forward by one segment: at 17 s the robot is 0.15 m into straight 2 (past CT1's bend) and
/// jumps 2.35 m (the straight and the tee CT2 taken straight on, which keeps the direction),
/// to 0.15 m into straight 3, 0.75 m before its gate valve. The valve's echo reads shorter
/// than the believed geometry (by 2.3 m), and the beam model's short readings explain that
/// well enough (mean likelihood above `lost_likelihood`) that most seeds detect the loss only
/// once the valve is passed: 5 range updates or 60–70 (0.8 m driven on the wrong belief).
/// Seeds 2 and 7 re-fix while holding (2: 1.25 m off the truth; 7: on it), 0 and 9 do not.
#[test]
fn a_kidnap_forward_by_a_segment_is_detected_and_stops_the_mission() {
    let runs = par_seeds(&[0, 2, 7, 9], |seed| {
        kidnapped(
            seed,
            Kidnap {
                at_s: 17.0,
                by_m: 2.35,
            },
        )
    });
    for r in &runs {
        print_kidnap(r);
        check_kidnap(r, 80);
    }
}

/// Backward by one segment: at 33 s the robot is 0.5 m into straight 3 and jumps back
/// 2.35 m into straight 2; the valve, now 2.7 m away, reads longer than expected: detected
/// after `lost_after` (5) echoes.
#[test]
fn a_kidnap_backward_by_a_segment_is_detected_and_stops_the_mission() {
    let runs = par_seeds(&[0, 1], |seed| {
        kidnapped(
            seed,
            Kidnap {
                at_s: 33.0,
                by_m: -2.35,
            },
        )
    });
    for r in &runs {
        print_kidnap(r);
        check_kidnap(r, 8);
    }
}

/// `cargo test --release -p pipebot-lockstep --test mission_localisation -- --ignored
/// --nocapture`: the same over 12 seeds each way.
#[test]
#[ignore = "long: 24 missions; run in release"]
fn kidnaps_over_12_seeds_each_way() {
    let seeds: Vec<u64> = (0..12).collect();
    for (at_s, by_m, max_updates) in [(17.0, 2.35, 80), (33.0, -2.35, 8)] {
        let runs = par_seeds(&seeds, |seed| kidnapped(seed, Kidnap { at_s, by_m }));
        for r in &runs {
            print_kidnap(r);
            check_kidnap(r, max_updates);
        }
    }
}

/// The truth the estimates are judged against is continuous where a configuration begins:
/// inside one it is the configuration's map start plus the true distance into it (standard
/// parts, the map's length), not the next one's start minus the distance to it, which carried
/// the error of the straight after it (world 428: a 0.23 m jump at a bend's start, so its
/// estimates counted as 37σ off there while they were 5 mm off).
#[test]
fn the_judged_truth_is_continuous_through_a_configuration() {
    let mut sim = sim(7, LocalizerInit::Insertion, 0.0);
    let plant = sim.cl.plant_mut();
    let starts = plant.true_configuration_starts_m().to_vec();
    let map = plant.map_route().clone();
    for (k, c) in map.configurations().enumerate() {
        let (ts, len) = (starts[k], c.end_m() - c.start_m());
        let mut at = |s: f64| {
            plant.teleport_to_s(s);
            map_truth_m(plant)
        };
        let (before, inside, after) = (at(ts - 0.001), at(ts + 0.001), at(ts + len - 0.001));
        assert!(
            (inside - before - 0.002).abs() < 1e-9,
            "CT{}: {before} → {inside}",
            k + 1
        );
        assert!(
            (after - (c.end_m() - 0.001)).abs() < 1e-9,
            "CT{}: {after}",
            k + 1
        );
    }
}
