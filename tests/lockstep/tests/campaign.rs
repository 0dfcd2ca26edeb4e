//! Generated worlds and campaigns: every generated map is a valid
//! route within the generator's promises, over many seeds; a CI-sized campaign runs, classifies
//! its failures, reports figures consistent with its missions, and re-runs a seed alone
//! identically; a known-good world reaches B. The ≥ 99.5 % target is the navigation fixes'
//! (docs/campaigns.md has the baseline); the report is printed (`--nocapture`).

use std::collections::BTreeSet;

use pipebot_lockstep::campaign::{
    CampaignOptions, CampaignReport, FailureClass, mission_speed_m_s, run_campaign, run_mission,
};
use pipebot_lockstep::worlds::{
    BEND_ANGLE_RANGE_DEG, BEND_RADIUS_RANGE_D, MAX_FLOW_M_S, MAX_SLOPE_DEG, STRAIGHT_RANGE_M,
    TEE_WAYS, TeeWay, WorldLimits, generate, generate_within,
};
use pipebot_lockstep::{MissionOptions, MissionSim};
use pipebot_route::{
    INCH_M, MAX_DIAMETER_M, MIN_DIAMETER_M, RouteMap, SegmentKind, Side, TeeEntry, Turn,
};

/// Short worlds, so that a handful of missions fits a CI run.
const CI_LIMITS: WorldLimits = WorldLimits {
    min_length_m: 5.0,
    max_length_m: 16.0,
};

/// Seeds whose missions failed in the baseline campaign (docs/campaigns.md), with the class
/// they failed with then: the navigation fixes make them reach B (`regression_seeds_reach_b`,
/// to be un-ignored once they do).
const REGRESSION_SEEDS: &[(u64, FailureClass)] = &[
    // An invisible first tee: "localizer unconverged at CT1 mark".
    (2, FailureClass::LocalizerUnconverged),
    // A single straight to an open B: "localizer unconverged at B mark".
    (4, FailureClass::LocalizerUnconverged),
    // Holding at the CT1 mark to converge until the time limit.
    (153, FailureClass::Timeout),
    // Lost with σ 5 mm for 30 s.
    (15, FailureClass::LocalizerLost),
    // Lost, then re-fixed 0.39 m off.
    (10, FailureClass::ReFixedOff),
    // Watchdog: attitude ψ −37° after horizontal bends on slopes.
    (3, FailureClass::SafeStop),
    // Watchdog: attitude φ −40° (risers).
    (12, FailureClass::SafeStop),
    // Watchdog: encoder 1 silent 3 m into a 6 m world with a vertical bend.
    (40, FailureClass::SafeStop),
    // Watchdog: stuck, 2 attempts failed (stall).
    (52, FailureClass::SafeStop),
    // No progress in a turn: 37 of 90°.
    (86, FailureClass::StuckInTurn),
];

fn tee_way(entry: TeeEntry, exit: &str) -> TeeWay {
    *TEE_WAYS
        .iter()
        .find(|w| w.entry == entry.name() && w.exit == exit)
        .unwrap_or_else(|| panic!("a tee way the generator does not know: {exit}"))
}

/// Checks one world's map against the generator's promises; returns the tee ways in it.
fn check_world(seed: u64, toml: &str, route: &RouteMap, limits: &WorldLimits) -> Vec<TeeWay> {
    // The text itself parses (what `generate` returned was parsed from it).
    let reparsed = RouteMap::from_toml_str(toml, "world").expect("the world's TOML parses");
    assert_eq!(&reparsed, route, "seed {seed}");
    let d = route.diameter_m();
    assert!(
        (MIN_DIAMETER_M - 1e-9..=MAX_DIAMETER_M + 1e-9).contains(&d),
        "seed {seed}: diameter {d}"
    );
    let total = route.total_length_m();
    assert!(
        total >= limits.min_length_m && total <= limits.max_length_m,
        "seed {seed}: {total} m outside {limits:?}"
    );
    let mut ways = Vec::new();
    let segs = route.segments();
    let mut incl_prev: Option<f64> = None;
    for (k, seg) in segs.iter().enumerate() {
        match &seg.kind {
            SegmentKind::Straight(s) => {
                assert!(
                    s.length_m >= STRAIGHT_RANGE_M.0 - 1e-9
                        && s.length_m <= STRAIGHT_RANGE_M.1 + 1e-9,
                    "seed {seed}: segment {k} straight {} m",
                    s.length_m
                );
                assert!(s.flow_m_s.abs() <= MAX_FLOW_M_S + 1e-9, "seed {seed}");
                let riser = s.inclination_deg.abs() == 90.0;
                assert!(
                    riser || s.inclination_deg.abs() <= MAX_SLOPE_DEG + 1e-9,
                    "seed {seed}: segment {k} slope {}°",
                    s.inclination_deg
                );
                if riser {
                    // A riser follows a tee turning up or down and ends in a vertical bend.
                    assert!(
                        matches!(segs[k - 1].kind, SegmentKind::Tee(_)),
                        "seed {seed}"
                    );
                    assert!(
                        matches!(segs[k + 1].kind, SegmentKind::Bend(_)),
                        "seed {seed}"
                    );
                }
                incl_prev = Some(s.inclination_deg);
            }
            SegmentKind::Bend(b) => {
                assert!(
                    b.angle_deg >= BEND_ANGLE_RANGE_DEG.0 - 1e-9
                        && b.angle_deg <= BEND_ANGLE_RANGE_DEG.1 + 1e-9,
                    "seed {seed}: bend {}°",
                    b.angle_deg
                );
                let r_d = b.radius_m / seg.diameter_m;
                assert!(
                    r_d >= BEND_RADIUS_RANGE_D.0 - 1e-9 && r_d <= BEND_RADIUS_RANGE_D.1 + 1e-9,
                    "seed {seed}: bend radius {r_d} D"
                );
                // The slopes on either side agree with the bend: a vertical bend changes the
                // slope by its angle, a horizontal one keeps it.
                let before = incl_prev.expect("a bend after a straight");
                let SegmentKind::Straight(after) = &segs[k + 1].kind else {
                    panic!("seed {seed}: a bend not followed by a straight");
                };
                let change = after.inclination_deg - before;
                match b.turn {
                    Turn::Toward(Side::Up) => {
                        assert!((change - b.angle_deg).abs() < 1e-6, "seed {seed}: {change}")
                    }
                    Turn::Toward(Side::Down) => {
                        assert!((change + b.angle_deg).abs() < 1e-6, "seed {seed}: {change}")
                    }
                    Turn::Toward(_) => assert!(change.abs() < 1e-9, "seed {seed}: {change}"),
                    Turn::Roll(r) => panic!("seed {seed}: a rolled bend {r}"),
                }
            }
            SegmentKind::Tee(t) => {
                ways.push(tee_way(t.entry, t.exit.name()));
                let SegmentKind::Straight(after) = &segs[k + 1].kind else {
                    panic!("seed {seed}: a tee not followed by a straight");
                };
                let before = incl_prev.expect("a tee after a straight");
                match t.exit.turn() {
                    Some(Side::Up) => assert_eq!((before, after.inclination_deg), (0.0, 90.0)),
                    Some(Side::Down) => {
                        assert_eq!((before, after.inclination_deg), (0.0, -90.0))
                    }
                    _ => assert_eq!(before, after.inclination_deg, "seed {seed}"),
                }
            }
        }
    }
    assert!(
        matches!(segs.last().map(|s| &s.kind), Some(SegmentKind::Straight(_))),
        "seed {seed}: B ends a straight"
    );
    ways
}

#[test]
fn every_generated_world_is_a_valid_route_within_the_generators_promises() {
    let limits = WorldLimits::default();
    let mut ways = BTreeSet::new();
    let (mut invisible, mut capped, mut risers, mut long, mut short) = (0, 0, 0, 0, 0);
    let (mut turns, mut max_slope) = (BTreeSet::new(), 0.0f64);
    for seed in 0..1500u64 {
        let w = generate(seed);
        assert_eq!(w.seed, seed);
        for way in check_world(seed, &w.toml, &w.route, &limits) {
            ways.insert(way);
        }
        let f = &w.features;
        assert!((f.length_m - w.route.total_length_m()).abs() < 1e-9);
        assert!(((w.route.diameter_m() / INCH_M) - f.diameter_in).abs() < 1e-9);
        if f.invisible_first_fitting {
            invisible += 1;
            // A first straight longer than 1 m ending in a tee entered along its run, left
            // straight on or sideways: nothing the rangefinder sees.
            let first = w.route.segments()[0].straight().expect("a straight first");
            assert!(first.length_m > 1.0, "seed {seed}");
            let ct1 = w.route.configuration(0).expect("a first fitting");
            let tee = ct1.tee().expect("a tee");
            assert_eq!(tee.entry, TeeEntry::Run);
            assert!(matches!(
                tee.exit.turn(),
                None | Some(Side::Left | Side::Right)
            ));
            // Along the first straight the beam meets nothing before the tee's end (beyond
            // it, a later fitting may answer through a straight-on tee).
            for k in 0..20 {
                let s = first.length_m * f64::from(k) / 20.0;
                let echo = w.route.wall_ahead(s);
                assert!(
                    echo.is_none_or(|r| s + r >= ct1.end_m() - 1e-9),
                    "seed {seed}: an echo at {s} m: {echo:?}"
                );
            }
        }
        capped += usize::from(w.route.end_cap_at_m().is_some());
        risers += f.risers;
        long += usize::from(f.length_m > 250.0);
        short += usize::from(f.length_m < 10.0);
        max_slope = max_slope.max(f.max_slope_deg);
        for seg in w.route.segments() {
            if let SegmentKind::Bend(b) = &seg.kind
                && let Turn::Toward(side) = b.turn
            {
                turns.insert(side.name());
            }
        }
    }
    // The generator covers what it promises.
    assert_eq!(ways.len(), TEE_WAYS.len(), "tee ways seen: {ways:?}");
    assert_eq!(turns.len(), 4, "bend turns seen: {turns:?}");
    assert!(
        invisible > 200 && invisible < 600,
        "{invisible} invisible first fittings"
    );
    assert!(capped > 500 && capped < 1000, "{capped} capped");
    assert!(
        risers > 0 && long > 50 && short > 50,
        "{risers} {long} {short}"
    );
    assert!(max_slope > 14.0, "steepest slope {max_slope}°");
    // Deterministic: a seed names one world.
    assert_eq!(generate(77).toml, generate(77).toml);
    // Short limits are kept too.
    for seed in 0..300 {
        let w = generate_within(seed, &CI_LIMITS);
        check_world(seed, &w.toml, &w.route, &CI_LIMITS);
    }
}

/// The report's figures are those of its missions.
fn check_report(r: &CampaignReport, missions: usize) {
    assert_eq!(r.missions, missions);
    assert_eq!(r.outcomes.len(), missions);
    let failures: Vec<_> = r.failures().collect();
    assert_eq!(r.reached_b + failures.len(), missions);
    assert_eq!(
        r.failures_by_class.values().sum::<usize>(),
        failures.len(),
        "every failure is classified once"
    );
    for o in &failures {
        assert!(o.failure.is_some(), "seed {}: unclassified", o.seed);
        assert_ne!(
            o.failure,
            Some(FailureClass::Panic),
            "seed {}: the simulation panicked: {}",
            o.seed,
            o.final_state
        );
    }
    for o in &r.outcomes {
        assert_eq!(o.reached_b, o.failure.is_none(), "seed {}", o.seed);
        assert!(
            o.poses > 0 && o.outside_3sigma <= o.poses,
            "seed {}",
            o.seed
        );
        let c = &o.converged;
        assert!(
            c.poses <= o.poses && c.outside_3sigma <= c.poses.min(o.outside_3sigma),
            "seed {}",
            o.seed
        );
        assert!(c.sum_error2_m2 <= o.sum_error2_m2 && c.sum_std2_m2 <= o.sum_std2_m2);
        if o.reached_b {
            // B's own stop is the last one.
            let last = o.stops.last().expect("a stop at B");
            assert_eq!(last.configuration as usize, o.fittings, "seed {}", o.seed);
        }
    }
    assert_eq!(
        r.by_world.values().map(|v| v.0).sum::<usize>(),
        missions,
        "every mission in one kind of world"
    );
    assert_eq!(r.by_world.values().map(|v| v.1).sum::<usize>(), r.reached_b);
    let stops: usize = r.outcomes.iter().map(|o| o.stops.len()).sum();
    assert_eq!(r.stops.iter().map(|s| s.count).sum::<usize>(), stops);
    assert_eq!(
        r.poses,
        r.outcomes.iter().map(|o| o.poses).sum::<u64>(),
        "poses"
    );
    assert!(r.rms_error_m.is_finite() && r.rms_std_m > 0.0);
    assert_eq!(
        r.converged.poses,
        r.outcomes.iter().map(|o| o.converged.poses).sum::<u64>()
    );
}

#[test]
fn a_ci_sized_campaign_runs_classifies_and_reruns_a_seed_alone() {
    let opts = CampaignOptions {
        first_seed: 1,
        missions: 6,
        jobs: 2,
        limits: CI_LIMITS,
        ..CampaignOptions::default()
    };
    let report = run_campaign(&opts, |o| {
        eprintln!(
            "seed {} {:.1} m/s {}: {}",
            o.seed, o.speed_m_s, o.world, o.final_state
        )
    });
    eprintln!("{report}");
    check_report(&report, 6);
    // The JSON report (`pipebot campaign --json`) carries the same figures.
    let json = serde_json::to_value(&report).expect("the report serialises");
    assert_eq!(json["missions"], 6);
    assert_eq!(json["reached_b"], report.reached_b);
    assert_eq!(json["outcomes"].as_array().map(Vec::len), Some(6));
    // Both speeds, alternating by seed.
    let speeds: BTreeSet<u64> = report
        .outcomes
        .iter()
        .map(|o| (o.speed_m_s * 10.0).round() as u64)
        .collect();
    assert_eq!(speeds, BTreeSet::from([1, 3]));
    // A seed re-runs alone identically (so a failure's seed is a regression case): the first
    // failure if there is one, else the first mission.
    let again = report
        .failures()
        .next()
        .unwrap_or(&report.outcomes[0])
        .clone();
    let alone = run_mission(again.seed, &opts);
    assert_eq!(alone.final_state, again.final_state);
    assert_eq!(alone.stops, again.stops);
    assert_eq!(alone.poses, again.poses);
}

#[test]
fn a_known_good_world_reaches_b_with_its_stops_on_the_mark() {
    // World 6 (checked in the baseline): a short world with a vertical bend, at 0.1 m/s.
    let opts = CampaignOptions {
        limits: CI_LIMITS,
        ..CampaignOptions::default()
    };
    let o = run_mission(6, &opts);
    eprintln!("seed 6: {} — {}", o.world, o.final_state);
    assert!(o.reached_b, "{}", o.final_state);
    for s in o.stops.iter().filter(|s| s.wall_seen) {
        assert!(s.position_error_m.abs() < 0.02, "{s:?}");
    }
}

/// World 32: its first straight is truly 9 % short, so the blind tee CT1 (entered along its
/// run, left by the branch) is 0.38 m before the map's; the robot stops by the map, and the
/// pipe starts turning under it before the bend's reference does. Held against the wall by a
/// reference that had not begun, the robot jammed 50° across the branch, carried the turn
/// into CT2 and was stopped by the watchdog (ψ 41°, docs/campaigns.md). The controller now
/// takes up the turn where the pipe forces the body round.
#[test]
fn a_blind_tee_before_its_map_position_is_turned_where_the_pipe_turns() {
    let o = run_mission(32, &CampaignOptions::default());
    eprintln!("seed 32: {} — {}", o.world, o.final_state);
    assert!(o.reached_b, "{}", o.final_state);
}

/// World 163: a 20 m first straight (σ 0.95 m at its end) into a blind tee taken into its
/// branch, truly 0.5 m before the map's; the robot, still travelling to the stop, was turned
/// by the pipe against a straight reference and stopped by the watchdog (ψ 40°). The
/// navigator now steers a fitting that turns the robot before its stop (docs/campaigns.md).
#[test]
fn a_blind_tee_that_turns_the_robot_before_its_stop_is_steered() {
    let o = run_mission(163, &CampaignOptions::default());
    eprintln!("seed 163: {} — {}", o.world, o.final_state);
    assert!(o.reached_b, "{}", o.final_state);
}

/// World `seed`'s mission for its first `max_s` of simulated time: its state then and the
/// true arc length reached, m.
fn first_seconds(seed: u64, max_s: f64) -> (String, f64) {
    let opts = CampaignOptions::default();
    let world = generate_within(seed, &opts.limits);
    let mut config = opts.config.clone();
    config.sim.seed = seed;
    config.localizer.seed = seed;
    config.mission.speed_m_s = mission_speed_m_s(seed, &opts);
    let mission = MissionOptions {
        max_s,
        max_dwell_s: opts.max_dwell_s,
        ..MissionOptions::default()
    };
    let mut sim = MissionSim::new(&config, pipebot_plant::sim_params(&config, world.route));
    let summary = sim.run(&mission, |_| {});
    let s = sim.cl.plant().state().s_m;
    eprintln!(
        "seed {seed} after {max_s} s: {} at {s:.2} m",
        summary.final_state
    );
    (summary.final_state, s)
}

/// World 465: CT2 is a blind tee taken up into a riser, truly 0.4 m beyond its map position
/// with the estimate 0.5 m short (σ 0.53 m); the robot stalled against it, and the
/// watchdog's retry drove straight while the pipe forced the body round, until the attitude
/// limit stopped it (φ −40°). A retry in a fitting being steered now goes on steering. Judged
/// on the first 150 s of simulated time (the stall is at 88 s, CT2 passed at 92 s).
#[test]
fn a_stall_in_a_blind_riser_is_retried_steering() {
    let (state, s) = first_seconds(465, 150.0);
    assert!(!state.starts_with("Failed"), "{state}");
    assert!(s > 26.0, "CT2 (true 24.35–24.58 m) not passed: {s:.2} m");
}

/// World 61: out of a 90° bend up into a 4.1 m straight (truly 6.5 % longer) whose end the
/// sonar reaches only at its maximum range. Particles of the true length error expected the
/// end wall's echo from the map's table (their lookup cannot move back past the straight's
/// start), the no-echo readings eliminated them, and the first echo found the estimate 0.13 m
/// off with σ 16 mm: lost. A particle expecting a reading beyond the maximum range now
/// expects no echo. Judged on the first 60 s (lost at 15 s before).
#[test]
fn a_wall_entering_the_sonars_range_after_a_bend_keeps_the_estimate() {
    let (state, s) = first_seconds(61, 60.0);
    assert!(!state.starts_with("Failed"), "{state}");
    assert!(s > 6.0, "not past CT3 (true 6.61 m): {s:.2} m");
}

#[test]
#[ignore = "the baseline's failures; un-ignore once the navigation fixes make them reach B"]
fn regression_seeds_reach_b() {
    let opts = CampaignOptions::default();
    for &(seed, was) in REGRESSION_SEEDS {
        let o = run_mission(seed, &opts);
        assert!(
            o.reached_b,
            "seed {seed} (was {}): {}",
            was.name(),
            o.final_state
        );
    }
}
