//! The navigator driven through deploy/routes/default.toml with synthetic poses and controller
//! statuses (tests/common: a kinematic robot, a perfect localizer and the controller's phase-3
//! bookkeeping).
#![allow(missing_docs)]

mod common;

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use common::{DT_S, World, default_route, navigator, phase_of, state_of};
use pipebot_config::{MissionConfig, RobotConfig};
use pipebot_msgs::{LocalizerState, MeasureEvent, MissionState, NavCommand, Phase};
use pipebot_navigator::{MissionError, NavOutput, Navigator, check_segments, min_bend_radius_m};
use pipebot_route::{INCH_M, RouteMap, SegmentKind};

const D: f64 = 0.3556;
const RC: f64 = 1.5 * D;

/// Everything a whole mission produced.
struct Run {
    outputs: Vec<NavOutput>,
    world: World,
}

impl Run {
    fn states(&self) -> Vec<MissionState> {
        let mut v: Vec<MissionState> = Vec::new();
        for o in &self.outputs {
            let s = state_of(o);
            if v.last() != Some(&s) {
                v.push(s);
            }
        }
        v
    }

    fn measures(&self) -> Vec<(MeasureEvent, u64)> {
        self.outputs
            .iter()
            .filter_map(|o| o.measure.map(|m| (m, o.status.header.stamp_ns)))
            .collect()
    }

    /// The first phase-3 command for each configuration index.
    fn first_steer(&self, index: u32) -> Option<NavCommand> {
        self.outputs
            .iter()
            .map(|o| o.nav)
            .find(|n| n.phase.get() == Some(Phase::Steer) && n.config_index == index)
    }
}

fn run_mission(nav: &mut Navigator, world: World, limit_s: f64) -> Run {
    let mut world = world;
    let mut outputs = Vec::new();
    world.run_until(nav, limit_s, |o, _| {
        outputs.push(*o);
        state_of(o) == MissionState::Completed
    });
    Run { outputs, world }
}

#[test]
fn the_default_route_runs_from_a_to_b_through_its_five_configurations() {
    let route = default_route();
    assert_eq!(route.configuration_count(), 5);
    let marks: Vec<f64> = route.configurations().map(|c| c.stop_at_m()).collect();
    let starts: Vec<f64> = route.configurations().map(|c| c.start_m()).collect();
    let b_mark = route.end_stop_at_m();
    let mut nav = navigator();
    nav.start(route.clone(), 1_000_000_000).unwrap();
    assert_eq!(nav.state(), MissionState::Starting);
    let world = World {
        converge_at_ns: 2_000_000_000,
        ..World::default()
    };
    let run = run_mission(&mut nav, world, 200.0);
    let last = run.outputs.last().unwrap();
    assert_eq!(
        state_of(last),
        MissionState::Completed,
        "{:?}",
        last.status.detail
    );

    // The states in order: fig. 15, once per configuration, then B.
    use MissionState::*;
    let mut expected = vec![Starting];
    for _ in 0..5 {
        expected.extend([Travelling, Dwelling, Steering]);
    }
    expected.extend([Travelling, Dwelling, Completed]);
    assert_eq!(run.states(), expected);

    // Phases by state: phase 1 while dwelling, phase 2 travelling (and starting while the
    // pose converges), phase 3 (or phase 2 for the tee taken straight on) steering; the map's
    // diameter throughout.
    for o in &run.outputs {
        let phase = phase_of(o);
        match state_of(o) {
            Starting => assert_eq!(phase, Phase::Track),
            Dwelling | Completed => assert_eq!(phase, Phase::Stabilise),
            Travelling => assert!(matches!(phase, Phase::Track | Phase::Stabilise)),
            Steering => assert!(matches!(phase, Phase::Steer | Phase::Track)),
            s => panic!("unexpected state {s:?}"),
        }
        assert!((o.nav.diameter_m - D).abs() < 1e-12);
    }
    // Travelling at the mission speed, slowing to the approach speed before each mark.
    let track_speeds: Vec<f64> = run
        .outputs
        .iter()
        .filter(|o| state_of(o) == Travelling && phase_of(o) == Phase::Track)
        .map(|o| o.nav.speed_m_s)
        .collect();
    assert!(track_speeds.contains(&0.2) && track_speeds.contains(&0.05));
    assert!(track_speeds.iter().all(|&v| v == 0.2 || v == 0.05));

    // Phase 3 for the bends and the tee into the right branch, with the map's geometry.
    let tee_len = PI * (D + D) / 8.0;
    let cases = [
        (0, FRAC_PI_2, 0.0, RC),
        (2, FRAC_PI_4, PI, RC),
        (3, FRAC_PI_2, PI, tee_len / FRAC_PI_2),
        (4, FRAC_PI_2, 0.0, RC),
    ];
    for (index, angle, plane, radius) in cases {
        let n = run
            .first_steer(index)
            .unwrap_or_else(|| panic!("no steer for {index}"));
        assert!(
            (n.turn_angle_rad - angle).abs() < 1e-12,
            "CT{} angle",
            index + 1
        );
        assert!(
            (n.turn_plane_rad - plane).abs() < 1e-12,
            "CT{} plane",
            index + 1
        );
        assert!(
            (n.bend_radius_m - radius).abs() < 1e-12,
            "CT{} radius",
            index + 1
        );
        assert!((n.speed_m_s - 0.254).abs() < 1e-12);
        // The robot stopped at the mark, so the bend starts about a stop distance ahead.
        let stop = nav.stops()[index as usize];
        let expected = starts[index as usize] - stop.estimated_m;
        assert!((n.turn_start_m - expected).abs() < 1e-6, "CT{}", index + 1);
        assert!((n.turn_start_m - 0.3556).abs() < 0.01, "{}", n.turn_start_m);
    }
    // The tee into the branch: radius D/2 for equal run and branch, its arc the tee's length.
    assert!((tee_len / FRAC_PI_2 - D / 2.0).abs() < 1e-12);
    // The tee straight on: no phase 3, phase 2 at the steering speed.
    assert!(run.first_steer(1).is_none());
    assert!(run.outputs.iter().any(|o| state_of(o) == Steering
        && phase_of(o) == Phase::Track
        && o.nav.config_index == 1
        && (o.nav.speed_m_s - 0.254).abs() < 1e-12));

    // Measure events: started = 1 then 0 at every stop, with the map's dwell and measure.
    let events = run.measures();
    assert_eq!(events.len(), 12);
    let dwells = [2.0, 3.0, 2.0, 5.0, 3.0, 2.0];
    for (k, pair) in events.chunks(2).enumerate() {
        let ((start, t0), (end, t1)) = (pair[0], pair[1]);
        assert_eq!((start.started, end.started), (1, 0));
        assert_eq!((start.config_index, end.config_index), (k as u32, k as u32));
        assert_eq!(start.dwell_s, dwells[k]);
        let measure = if k == 1 || k == 3 {
            "water-quality"
        } else {
            ""
        };
        assert_eq!(start.measure.as_str(), measure);
        let dwelt = (t1 - t0) as f64 * 1e-9;
        assert!(
            dwelt >= dwells[k] && dwelt < dwells[k] + 2.0 * DT_S,
            "{dwelt}"
        );
    }

    // The stops on record, on their marks (the synthetic estimate is the truth).
    let stops = nav.stops();
    assert_eq!(stops.len(), 6);
    for (k, st) in stops.iter().enumerate() {
        assert_eq!(st.config_index, k as u32);
        let mark = if k < 5 { marks[k] } else { b_mark };
        assert_eq!(st.planned_m, mark);
        assert!((st.estimated_m - mark).abs() < 0.005, "{k}: {st:?}");
        assert!(st.commanded_at_m <= st.estimated_m + 1e-9 && st.std_m == 0.01);
    }
    assert_eq!(last.status.stops_done, 6);
    assert_eq!(last.status.config_index, 5);
    assert_eq!(last.status.config_count, 5);
    assert!(last.status.detail.as_str().starts_with("completed at B"));
    assert!(last.status.progress > 0.99);
    assert_eq!(last.status.eta_s, 0.0);

    // Completed: phase 1 held, never Idle.
    let mut world = run.world;
    for _ in 0..100 {
        let o = world.step(&mut nav);
        assert_eq!(phase_of(&o), Phase::Stabilise);
        assert_eq!(state_of(&o), Completed);
        assert!(o.measure.is_none());
    }
    assert!(world.v.abs() < 1e-12);
    assert!(nav.pause(world.t_ns).is_err());
    // A new mission may start after the last one ended.
    nav.start(default_route(), world.t_ns).unwrap();
    assert_eq!(nav.status().mission_id, 2);
    assert!(nav.stops().is_empty());
}

#[test]
fn starting_holds_phase_1_until_the_pose_is_usable_and_converged() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    // No usable pose yet (the localizer idle): phase 1. (Converging, the robot drives on to
    // converge: tests/localisation.rs.)
    let mut world = World {
        converged: false,
        loc: LocalizerState::Idle,
        ..World::default()
    };
    for _ in 0..100 {
        let o = world.step(&mut nav);
        assert_eq!(state_of(&o), MissionState::Starting);
        assert_eq!(phase_of(&o), Phase::Stabilise);
    }
    world.converged = true;
    world.loc = LocalizerState::Tracking;
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Travelling);
    assert_eq!(phase_of(&o), Phase::Track);
    assert_eq!(o.nav.speed_m_s, 0.2);
    assert!(o.status.detail.as_str().starts_with("travelling to CT1"));
}

#[test]
fn eta_and_progress_follow_the_route() {
    let route = default_route();
    let mut nav = navigator();
    nav.start(route.clone(), 0).unwrap();
    let mut world = World::default();
    let o = world.step(&mut nav);
    // At A: straights at 0.2 m/s, each configuration from its mark to its end at 0.254 m/s,
    // and 17 s of dwells.
    let steer: f64 = route
        .configurations()
        .map(|c| c.end_m() - c.stop_at_m())
        .sum();
    let b_mark = route.end_stop_at_m();
    let expected = (b_mark - steer) / 0.2 + steer / 0.254 + 17.0;
    assert!(
        (o.status.eta_s - expected).abs() < 1e-9,
        "{} {expected}",
        o.status.eta_s
    );
    assert_eq!(o.status.route_length_m, b_mark);
    assert_eq!(o.status.progress, 0.0);
    let mut last_eta = o.status.eta_s;
    let mut last_progress = 0.0f32;
    world.run_until(&mut nav, 200.0, |o, _| {
        assert!(
            o.status.eta_s <= last_eta + 1e-9,
            "{} > {last_eta}",
            o.status.eta_s
        );
        assert!(o.status.progress >= last_progress);
        last_eta = o.status.eta_s;
        last_progress = o.status.progress;
        state_of(o) == MissionState::Completed
    });
    assert_eq!(last_eta, 0.0);
}

#[test]
fn pause_holds_phase_1_and_resume_returns_to_the_state() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World::default();
    world.run_until(&mut nav, 20.0, |_, w| w.s > 0.5).unwrap();
    nav.pause(world.t_ns).unwrap();
    assert_eq!(nav.state(), MissionState::Paused);
    assert_eq!(nav.pause(world.t_ns), Err(MissionError::AlreadyPaused));
    for _ in 0..40 {
        let o = world.step(&mut nav);
        assert_eq!(phase_of(&o), Phase::Stabilise);
        assert_eq!(state_of(&o), MissionState::Paused);
    }
    assert!(world.v.abs() < 1e-12);
    nav.resume(world.t_ns).unwrap();
    assert_eq!(nav.resume(world.t_ns), Err(MissionError::NotPaused));
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Travelling);
    assert_eq!((phase_of(&o), o.nav.speed_m_s), (Phase::Track, 0.2));

    // A pause during CT2's 3 s dwell stretches it by the pause.
    world
        .run_until(&mut nav, 60.0, |o, _| {
            o.measure
                .is_some_and(|m| m.config_index == 1 && m.started == 1)
        })
        .unwrap();
    let t_start = world.t_ns;
    world.run_until(&mut nav, 1.0, |_, _| false);
    nav.pause(world.t_ns).unwrap();
    world.run_until(&mut nav, 5.0, |o, _| {
        assert_eq!(phase_of(o), Phase::Stabilise);
        assert!(o.measure.is_none());
        false
    });
    nav.resume(world.t_ns).unwrap();
    assert_eq!(nav.state(), MissionState::Dwelling);
    world
        .run_until(&mut nav, 10.0, |o, _| {
            o.measure.is_some_and(|m| m.started == 0)
        })
        .unwrap();
    let dwelt = (world.t_ns - t_start) as f64 * 1e-9;
    assert!((dwelt - 8.0).abs() < 0.2, "{dwelt}");
}

#[test]
fn abort_stops_stabilised_for_good_and_closes_the_measurement() {
    let mut nav = navigator();
    assert_eq!(nav.abort(0), Err(MissionError::NoMission));
    nav.start(default_route(), 0).unwrap();
    assert!(matches!(
        nav.start(default_route(), 0),
        Err(MissionError::Busy { .. })
    ));
    let mut world = World::default();
    world
        .run_until(&mut nav, 60.0, |o, _| {
            o.measure.is_some_and(|m| m.started == 1)
        })
        .unwrap();
    nav.abort(world.t_ns).unwrap();
    assert_eq!(nav.state(), MissionState::Aborted);
    assert!(nav.status().detail.as_str().starts_with("aborted at 1.6"));
    let o = world.step(&mut nav);
    let m = o.measure.expect("the interrupted measurement is closed");
    assert_eq!((m.started, m.config_index), (0, 0));
    for _ in 0..100 {
        let o = world.step(&mut nav);
        assert_eq!(phase_of(&o), Phase::Stabilise);
        assert_eq!(state_of(&o), MissionState::Aborted);
    }
    assert!(matches!(
        nav.resume(world.t_ns),
        Err(MissionError::Ended {
            state: MissionState::Aborted
        })
    ));
    // Aborting while travelling.
    nav.start(default_route(), world.t_ns).unwrap();
    world = World {
        t_ns: world.t_ns,
        ..World::default()
    };
    world.run_until(&mut nav, 20.0, |_, w| w.s > 0.3).unwrap();
    nav.abort(world.t_ns).unwrap();
    let o = world.step(&mut nav);
    assert_eq!(phase_of(&o), Phase::Stabilise);
    assert!(o.measure.is_none());
}

#[test]
fn a_30_in_pipe_segment_is_refused_naming_segment_and_value() {
    let route = default_route();
    let robot = RobotConfig::default();
    assert_eq!(check_segments(&robot, route.segments()), Ok(()));
    // The route format itself refuses pipes over 20 in, so the 30-in segment is made by hand.
    let mut segments = route.segments().to_vec();
    segments[4].diameter_m = 30.0 * INCH_M;
    let err = check_segments(&robot, &segments).unwrap_err();
    assert!(matches!(
        err,
        MissionError::DiameterOutOfRange { segment: 4, diameter_m, .. } if diameter_m == 0.762
    ));
    let msg = err.to_string();
    assert!(msg.contains("segment 4"), "{msg}");
    assert!(msg.contains("0.7620 m (30.0 in)"), "{msg}");
    assert!(msg.contains("0.2286–0.5080 m"), "{msg}");

    // A tee's branch the robot turns into is checked too.
    let mut segments = route.segments().to_vec();
    if let SegmentKind::Tee(t) = &mut segments[7].kind {
        t.branch_diameter_m = 8.0 * INCH_M;
    }
    let err = check_segments(&robot, &segments).unwrap_err();
    assert!(matches!(
        err,
        MissionError::BranchDiameterOutOfRange { segment: 7, .. }
    ));
    assert!(err.to_string().contains("(8.0 in)"), "{err}");
}

#[test]
fn start_refuses_a_route_the_robot_does_not_fit() {
    // A robot whose arms reach 12 in at most, on the 14-in default network.
    let robot = RobotConfig {
        max_pipe_diameter_m: 12.0 * INCH_M,
        ..RobotConfig::default()
    };
    let mut nav = Navigator::new(&MissionConfig::default(), &robot);
    let err = nav.start(default_route(), 0).unwrap_err();
    assert!(matches!(
        err,
        MissionError::DiameterOutOfRange { segment: 0, .. }
    ));
    assert!(
        err.to_string()
            .contains("segment 0: pipe diameter 0.3556 m (14.0 in)")
    );
    assert_eq!(nav.state(), MissionState::Idle);
    assert!(nav.status().detail.as_str().contains("segment 0"));
    // Nothing moves.
    let mut world = World::default();
    let o = world.step(&mut nav);
    assert_eq!(phase_of(&o), Phase::Idle);
}

#[test]
fn a_bend_too_tight_for_the_arms_is_refused() {
    let text = r#"
        name = "tight"
        diameter_in = 9
        [[segment]]
        kind = "straight"
        length_m = 2.0
        [[segment]]
        kind = "bend"
        angle_deg = 90
        radius_d = 0.5
        turn = "up"
        [[segment]]
        kind = "straight"
        length_m = 2.0
    "#;
    let route = RouteMap::from_toml_str(text, "tight.toml").unwrap();
    let robot = RobotConfig::default();
    let mut nav = navigator();
    let err = nav.start(route, 0).unwrap_err();
    let min = min_bend_radius_m(&robot, 9.0 * INCH_M);
    assert!(matches!(
        err,
        MissionError::BendTooTight { segment: 1, radius_m, min_radius_m, .. }
            if (radius_m - 0.1143).abs() < 1e-9 && min_radius_m == min
    ));
    let msg = err.to_string();
    assert!(
        msg.contains("segment 1: bend radius 0.1143 m below the 0.1712 m"),
        "{msg}"
    );
    // The same bend at 1.5 D passes.
    let ok = RouteMap::from_toml_str(&text.replace("0.5", "1.5"), "ok.toml").unwrap();
    nav.start(ok, 0).unwrap();
}

#[test]
fn a_lost_localizer_stops_the_robot_until_it_tracks_again() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World::default();
    world.run_until(&mut nav, 20.0, |_, w| w.s > 0.6).unwrap();
    world.loc = LocalizerState::Lost;
    world.std_m = 1.0;
    for _ in 0..100 {
        let o = world.step(&mut nav);
        assert_eq!(phase_of(&o), Phase::Stabilise);
        assert_eq!(state_of(&o), MissionState::Paused);
        assert!(
            o.status
                .detail
                .as_str()
                .starts_with("localizer lost at 0.6")
        );
    }
    // Re-spread and converging: still holding.
    world.loc = LocalizerState::Converging;
    let o = world.step(&mut nav);
    assert_eq!(phase_of(&o), Phase::Stabilise);
    world.loc = LocalizerState::Tracking;
    world.std_m = 0.01;
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Travelling);
    assert_eq!(phase_of(&o), Phase::Track);
    assert!(o.status.detail.as_str().starts_with("localizer recovered"));

    // Lost for longer than 30 s: failed, stabilised.
    world.run_until(&mut nav, 20.0, |_, w| w.s > 1.0).unwrap();
    world.loc = LocalizerState::Lost;
    let failed = world
        .run_until(&mut nav, 40.0, |o, _| state_of(o) == MissionState::Failed)
        .unwrap();
    let detail = failed.status.detail.as_str();
    assert!(
        detail.starts_with("localizer lost at 1.0") && detail.ends_with("for 30 s: stopped"),
        "{detail}"
    );
    world.loc = LocalizerState::Tracking;
    for _ in 0..20 {
        let o = world.step(&mut nav);
        assert_eq!(phase_of(&o), Phase::Stabilise);
        assert_eq!(state_of(&o), MissionState::Failed);
    }
}

#[test]
fn no_progress_in_a_turn_fails_the_mission_with_the_position() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World {
        force_turn_status: Some(pipebot_msgs::TurnStatus::NoProgress.code()),
        ..World::default()
    };
    let failed = world
        .run_until(&mut nav, 60.0, |o, _| state_of(o) == MissionState::Failed)
        .unwrap();
    let detail = failed.status.detail.as_str();
    assert!(
        detail.starts_with("no progress in the CT1 turn at 2.0"),
        "{detail}"
    );
    assert_eq!(failed.status.config_index, 0);
    assert_eq!(phase_of(&failed), Phase::Stabilise);
    let o = world.step(&mut nav);
    assert_eq!(phase_of(&o), Phase::Stabilise);
}

#[test]
fn an_overshoot_is_reported_and_the_mission_goes_on() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World {
        force_turn_status: Some(pipebot_msgs::TurnStatus::Overshoot.code()),
        ..World::default()
    };
    let o = world
        .run_until(&mut nav, 60.0, |o, _| {
            o.status.detail.as_str().contains("overshoot")
        })
        .unwrap();
    assert!(
        o.status
            .detail
            .as_str()
            .starts_with("CT1 turn overshoot at 2.0")
    );
    assert_eq!(state_of(&o), MissionState::Steering);
    world.force_turn_status = None;
    let run = run_mission(&mut nav, world, 200.0);
    assert_eq!(
        state_of(run.outputs.last().unwrap()),
        MissionState::Completed
    );
}

#[test]
fn a_pause_inside_a_turn_takes_effect_when_the_turn_completes() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World::default();
    world
        .run_until(&mut nav, 60.0, |_, w| {
            w.turn_status == pipebot_msgs::TurnStatus::Turning.code()
        })
        .unwrap();
    world.step(&mut nav);
    nav.pause(world.t_ns).unwrap();
    assert_eq!(nav.state(), MissionState::Steering);
    assert!(nav.status().detail.as_str().starts_with("pause pending"));
    // Phase 3 carries on to the turn's end, then phase 1.
    let mut steered = 0;
    let held = world
        .run_until(&mut nav, 10.0, |o, _| {
            if phase_of(o) == Phase::Steer {
                steered += 1;
            }
            phase_of(o) == Phase::Stabilise
        })
        .unwrap();
    assert!(steered > 5);
    assert_eq!(world.done_index, Some(0));
    assert_eq!(state_of(&held), MissionState::Paused);
    assert!(held.status.detail.as_str().starts_with("paused at 2.8"));
    world.run_until(&mut nav, 2.0, |o, _| {
        assert_eq!(phase_of(o), Phase::Stabilise);
        false
    });
    // Resumed: the turn is done and the estimate past the bend's end: on to CT2.
    nav.resume(world.t_ns).unwrap();
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Travelling);
    assert_eq!((phase_of(&o), o.nav.speed_m_s), (Phase::Track, 0.2));
    let run = run_mission(&mut nav, world, 200.0);
    assert_eq!(
        state_of(run.outputs.last().unwrap()),
        MissionState::Completed
    );
}

#[test]
fn a_pause_before_the_bend_starts_the_turn_again_from_where_the_robot_is() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World::default();
    // Steering towards CT1, still before its start.
    let first = world
        .run_until(&mut nav, 60.0, |o, _| phase_of(o) == Phase::Steer)
        .unwrap();
    world.run_until(&mut nav, 0.5, |_, _| false);
    assert_eq!(world.turn_status, 1);
    nav.pause(world.t_ns).unwrap();
    world.run_until(&mut nav, 1.0, |o, _| {
        assert_eq!(phase_of(o), Phase::Stabilise);
        false
    });
    nav.resume(world.t_ns).unwrap();
    let again = world.step(&mut nav);
    assert_eq!(phase_of(&again), Phase::Steer);
    let start = default_route().configuration(0).unwrap().start_m();
    assert!(again.nav.turn_start_m < first.nav.turn_start_m - 0.05);
    assert!((again.nav.turn_start_m - (start - again.status.arc_length_m)).abs() < 1e-9);
}

/// Feeds poses at a constant speed up to a stop mark and returns the arc length at which
/// phase 1 was first commanded.
fn stop_point(cfg: &MissionConfig, speed: f64, std_m: f64) -> (f64, Vec<(f64, f64)>) {
    let route = default_route();
    let mark = route.configuration(0).unwrap().stop_at_m();
    let mut nav = Navigator::new(cfg, &RobotConfig::default());
    nav.start_with_speed(route, speed, 0).unwrap();
    assert_eq!(nav.speed_m_s(), speed);
    let mut world = World {
        std_m,
        ..World::default()
    };
    let mut commanded = Vec::new();
    let mut s = mark - 1.0;
    while s < mark + 0.1 {
        world.s = s;
        world.v = speed;
        let o = nav.step(&world.pose(), &world.ctl(), world.t_ns);
        world.t_ns += 1_000_000;
        if phase_of(&o) == Phase::Stabilise && state_of(&o) == MissionState::Dwelling {
            return (s, commanded);
        }
        commanded.push((s, o.nav.speed_m_s));
        s += 0.0005;
    }
    panic!("never stopped");
}

#[test]
fn the_stop_comes_earlier_at_higher_speed_by_latency_times_speed() {
    let cfg = MissionConfig {
        latency_s: 0.2,
        ..MissionConfig::default()
    };
    let mark = default_route().configuration(0).unwrap().stop_at_m();
    let (slow, _) = stop_point(&cfg, 0.1, 0.01);
    let (fast, _) = stop_point(&cfg, 0.3, 0.01);
    assert!((slow - (mark - 0.02)).abs() <= 0.0006, "{slow} {mark}");
    assert!((fast - (mark - 0.06)).abs() <= 0.0006, "{fast} {mark}");
    assert!(((slow - fast) - 0.2 * (0.3 - 0.1)).abs() <= 0.0011);
}

#[test]
fn the_approach_begins_at_the_approach_distance_plus_the_braking_distance() {
    let cfg = MissionConfig::default();
    let mark = default_route().configuration(0).unwrap().stop_at_m();
    let (_, commanded) = stop_point(&cfg, 0.2, 0.01);
    let slowed = commanded.iter().find(|(_, v)| *v < 0.2).unwrap();
    // 0.1 m + 0.2² / (2 · 0.5) = 0.14 m before the mark.
    assert!(
        (mark - slowed.0 - 0.14).abs() <= 0.0006,
        "{}",
        mark - slowed.0
    );
    assert_eq!(slowed.1, 0.05);
    assert!(
        commanded
            .iter()
            .skip_while(|(_, v)| *v == 0.2)
            .all(|(_, v)| *v == 0.05)
    );
}

#[test]
fn an_uncertain_estimate_creeps_to_the_mark_itself() {
    let cfg = MissionConfig {
        latency_s: 0.2,
        ..MissionConfig::default()
    };
    let mark = default_route().configuration(0).unwrap().stop_at_m();
    let (at, commanded) = stop_point(&cfg, 0.2, 0.08);
    // No latency advance: at the mark, at the approach speed.
    assert!(at >= mark && at < mark + 0.0006, "{at} {mark}");
    assert!(commanded.iter().rev().take(100).all(|(_, v)| *v == 0.05));
}

#[test]
fn a_start_at_a_speed_out_of_range_is_refused_and_nothing_starts() {
    // NaN and negative speeds used to fall back to the configured one silently, 1e308 was
    // taken as the mission speed.
    for speed in [f64::NAN, f64::INFINITY, -0.2, 1e308, 3.01] {
        let mut nav = navigator();
        let err = nav.start_with_speed(default_route(), speed, 0).unwrap_err();
        assert!(
            matches!(err, MissionError::SpeedOutOfRange { speed_m_s } if speed_m_s.to_bits() == speed.to_bits()),
            "{err:?}"
        );
        assert!(
            err.to_string()
                .ends_with("m/s out of range, expected 0 (the configured speed) or 0 < speed <= 3"),
            "{err}"
        );
        assert_eq!(nav.status().state.get(), Some(MissionState::Idle));
        assert!(nav.route().is_none());
        assert!(
            nav.status().detail.as_str().starts_with("mission speed"),
            "{:?}",
            nav.status().detail
        );
    }
    let mut nav = navigator();
    nav.start_with_speed(default_route(), 3.0, 0).unwrap();
    assert_eq!(nav.speed_m_s(), 3.0);
}

#[test]
fn the_route_formats_measure_limit_is_what_the_measure_event_carries() {
    let field = core::mem::size_of_val(&MeasureEvent::default().measure);
    assert_eq!(field, pipebot_route::MAX_MEASURE_BYTES);
}

/// Drives the default route's mission to `s` m (the estimate's σ `std_m`) and then reports the
/// body turned `psi_rad` in yaw against the controller's straight reference: the navigator's
/// next output.
fn turned_at(s: f64, std_m: f64, psi_rad: f32) -> (Navigator, NavOutput) {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World {
        std_m,
        ..World::default()
    };
    world
        .run_until(&mut nav, 60.0, |o, w| {
            state_of(o) == MissionState::Travelling && w.s >= s
        })
        .expect("travelling towards CT1");
    let ctl = pipebot_msgs::ControllerStatus {
        psi_err_rad: psi_rad,
        ..world.ctl()
    };
    let out = nav.step(&world.pose(), &ctl, world.t_ns);
    (nav, out)
}

/// A blind fitting truly before its map position: the pipe turns the robot while the estimate
/// is still short of the stop. Turned 0.3 rad in the sense of CT1's left bend (yaw +) with the
/// estimate's 3σ reaching the bend, the navigator steers CT1 from where it is, without the
/// stop; the same turn the other way, or with a confident estimate a metre short, is not CT1
/// and changes nothing (the watchdog judges it).
#[test]
fn a_fitting_that_turns_the_robot_before_its_stop_is_steered_from_there() {
    let (nav, out) = turned_at(1.0, 0.3, 0.3);
    assert_eq!(
        phase_of(&out),
        Phase::Steer,
        "{}",
        out.status.detail.as_str()
    );
    assert_eq!(out.nav.config_index, 0);
    assert_eq!(
        out.nav.turn_start_m, 0.0,
        "the turn starts where the robot is"
    );
    assert_eq!(nav.entered_unseen(), 1);
    assert!(nav.stops().is_empty(), "no stop was made");
    let detail = out.status.detail.as_str();
    assert!(
        detail.starts_with("CT1 turned the robot at 1.0") && detail.ends_with("no stop"),
        "{detail}"
    );

    let (nav, out) = turned_at(1.0, 0.3, -0.3);
    assert_eq!(phase_of(&out), Phase::Track, "a right turn is not CT1's");
    assert_eq!(nav.entered_unseen(), 0);

    let (nav, out) = turned_at(0.9, 0.005, 0.3);
    assert_eq!(phase_of(&out), Phase::Track, "CT1 is 1.1 m ahead at 5 mm σ");
    assert_eq!(nav.entered_unseen(), 0);
}

/// The watchdog's recovery of a stall in a fitting being steered: a retry forward goes on
/// steering the turn at the retry's speed (driven straight, a body the pipe forces round is
/// only held against the wall until the attitude limit stops the robot: generated world 465,
/// a stall in a blind tee's riser); backing off is straight, at the back-off's speed.
#[test]
fn a_recovery_retry_in_a_fitting_being_steered_keeps_steering() {
    use pipebot_msgs::{FixedStr, RecoveryStep, SafetyMode, SafetyState};
    let (mut nav, out) = turned_at(1.0, 0.3, 0.3);
    assert_eq!(phase_of(&out), Phase::Steer);
    let turn = out.nav;
    let world = World::default();
    let recover = |nav: &mut Navigator, step: RecoveryStep, speed: f32, t: u64| {
        let mut s = SafetyState {
            armed: 1,
            mode: SafetyMode::Recovering.into(),
            recovery_step: step.into(),
            recovery_attempt: 1,
            speed_m_s: speed,
            effort: 1.5,
            detail: FixedStr::new("stall: wheel 3"),
            ..SafetyState::default()
        };
        s.header.stamp_ns = t;
        nav.on_safety(&s);
        let pose = pipebot_msgs::PoseEstimate {
            arc_length_m: 1.0,
            std_m: 0.3,
            ..world.pose()
        };
        let ctl = pipebot_msgs::ControllerStatus {
            psi_err_rad: 0.3,
            ..world.ctl()
        };
        nav.step(&pose, &ctl, t)
    };
    let t = world.t_ns + 20_000_000;
    let retry = recover(&mut nav, RecoveryStep::Retry, 0.05, t);
    assert_eq!(
        phase_of(&retry),
        Phase::Steer,
        "{}",
        retry.status.detail.as_str()
    );
    assert_eq!(retry.nav.speed_m_s, f64::from(0.05f32));
    assert_eq!(retry.nav.effort, 1.5);
    assert_eq!(
        (
            retry.nav.turn_angle_rad,
            retry.nav.turn_plane_rad,
            retry.nav.config_index
        ),
        (turn.turn_angle_rad, turn.turn_plane_rad, turn.config_index)
    );
    let back = recover(&mut nav, RecoveryStep::BackOff, -0.05, t + 20_000_000);
    assert_eq!(phase_of(&back), Phase::Track);
    assert_eq!(back.nav.speed_m_s, f64::from(-0.05f32));

    // A turn the estimate began (not the pipe): a retry is straight, as before (a slick patch
    // before a bend: the sliding wheels run the estimate ahead of the robot).
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World::default();
    world
        .run_until(&mut nav, 60.0, |o, _| phase_of(o) == Phase::Steer)
        .expect("steering CT1");
    let retry = recover(&mut nav, RecoveryStep::Retry, 0.05, world.t_ns + 20_000_000);
    assert_eq!(
        phase_of(&retry),
        Phase::Track,
        "{}",
        retry.status.detail.as_str()
    );
}

/// A tee taken straight on, then 0.5 m on a left bend, at the end of a 6 m blind straight.
const TEE_THEN_BEND: &str = r#"
version = 1
name = "tee then bend"
diameter_in = 14

[[segment]]
kind = "straight"
length_m = 6.0
inclination_deg = 0

[[segment]]
kind = "tee"
entry = "run"
exit = "straight"

[[segment]]
kind = "straight"
length_m = 0.5
inclination_deg = 0

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = 0
"#;

/// World 331: fittings closer together than the estimate's σ. The pipe turns the robot in the
/// bend after a tee while the estimate is still before the tee (or passing it): the body's
/// turn in the bend's sense, with the 3σ reaching the bend, is taken as the bend, the tee's
/// stop skipped with the bend's. A turn the other way is no fitting's (the bend is the first
/// turning one), and a confident estimate short of the bend changes nothing.
#[test]
fn a_bend_beyond_a_tee_passed_straight_on_is_steered_when_it_turns_the_robot() {
    let route = RouteMap::from_toml_str(TEE_THEN_BEND, "tee then bend").unwrap();
    let at = |std_m: f64, psi: f32, until: &dyn Fn(&NavOutput, &World) -> bool| {
        let mut nav = navigator();
        nav.start(route.clone(), 0).unwrap();
        let mut world = World {
            std_m,
            ..World::default()
        };
        let reached = world
            .run_until(&mut nav, 120.0, |o, w| until(o, w))
            .is_some();
        assert!(reached, "the condition was never met");
        let ctl = pipebot_msgs::ControllerStatus {
            psi_err_rad: psi,
            ..world.ctl()
        };
        let out = nav.step(&world.pose(), &ctl, world.t_ns);
        (nav, out)
    };
    let travelling = |_: &NavOutput, w: &World| w.s >= 5.5;
    let (nav, out) = at(0.6, 0.3, &travelling);
    assert_eq!(
        phase_of(&out),
        Phase::Steer,
        "{}",
        out.status.detail.as_str()
    );
    assert_eq!(out.nav.config_index, 1, "the bend (CT2), not the tee");
    assert_eq!(out.nav.turn_start_m, 0.0);
    assert_eq!(nav.entered_unseen(), 2, "the tee's stop and the bend's");
    assert!(
        out.status
            .detail
            .as_str()
            .starts_with("CT2 turned the robot"),
        "{}",
        out.status.detail.as_str()
    );
    let (nav, out) = at(0.6, -0.3, &travelling);
    assert_eq!(
        phase_of(&out),
        Phase::Track,
        "a right turn is not the bend's"
    );
    assert_eq!(nav.entered_unseen(), 0);
    let (nav, out) = at(0.005, 0.3, &travelling);
    assert_eq!(
        phase_of(&out),
        Phase::Track,
        "the bend is 0.5 m on at 5 mm σ"
    );
    assert_eq!(nav.entered_unseen(), 0);

    // Passing the tee (its stop made): the bend's turn is steered, its stop alone skipped.
    let passing = |o: &NavOutput, _: &World| o.status.detail.as_str().starts_with("passing CT1");
    let (nav, out) = at(0.6, 0.3, &passing);
    assert_eq!(
        phase_of(&out),
        Phase::Steer,
        "{}",
        out.status.detail.as_str()
    );
    assert_eq!(out.nav.config_index, 1);
    assert_eq!(nav.entered_unseen(), 1);
}

/// World 646: a 41 m blind straight drawn 3 % long, the estimate 2.4 m ahead of the truth
/// (σ 2.2 m): the navigator steered the tee's turn in the straight pipe before it, and the
/// turn made no progress. With the estimate allowing the robot short of the fitting, the
/// navigator seeks it further on (phase 2 at the approach speed, the reference straight)
/// and steers it when the pipe turns the robot; not found within 3σ and the fitting's
/// length after, the mission fails naming it. A confident estimate in the bend still fails
/// at once (`no_progress_in_a_turn_fails_the_mission_with_the_position`).
#[test]
fn a_turn_that_meets_a_straight_pipe_seeks_its_fitting_further_on() {
    let seek = |psi_later: f32| {
        let mut nav = navigator();
        nav.start(default_route(), 0).unwrap();
        let mut world = World {
            std_m: 0.5,
            force_turn_status: Some(pipebot_msgs::TurnStatus::NoProgress.code()),
            ..World::default()
        };
        let mut last = String::new();
        let o = world
            .run_until(&mut nav, 60.0, |o, _| {
                last = o.status.detail.as_str().to_owned();
                o.status.detail.as_str().ends_with("seeking it on")
            })
            .unwrap_or_else(|| panic!("the stalled turn is not sought further on: {last}"));
        assert_eq!(state_of(&o), MissionState::Steering);
        assert_eq!(phase_of(&o), Phase::Track);
        assert_eq!(o.nav.config_index, 0);
        assert!(o.nav.speed_m_s > 0.0);
        assert_eq!(nav.fittings_sought(), 1);
        world.force_turn_status = None;
        // The pipe turns the robot in CT1's sense (left) 0.4 m on, or never.
        let from = world.s;
        world.run_until(&mut nav, 60.0, |o, w| {
            w.s >= from + 0.4 || state_of(o) == MissionState::Failed
        });
        let ctl = pipebot_msgs::ControllerStatus {
            psi_err_rad: psi_later,
            ..world.ctl()
        };
        let o = nav.step(&world.pose(), &ctl, world.t_ns);
        (nav, world, o)
    };
    let (nav, _, o) = seek(0.3);
    assert_eq!(phase_of(&o), Phase::Steer, "{}", o.status.detail.as_str());
    assert_eq!(o.nav.turn_start_m, 0.0);
    assert!(
        o.status.detail.as_str().ends_with("steered from here"),
        "{}",
        o.status.detail.as_str()
    );
    assert_eq!(nav.entered_unseen(), 0, "CT1's stop was made");

    let (mut nav, mut world, o) = seek(0.0);
    assert_eq!(phase_of(&o), Phase::Track);
    let failed = world
        .run_until(&mut nav, 60.0, |o, _| state_of(o) == MissionState::Failed)
        .expect("not found: the mission fails");
    let detail = failed.status.detail.as_str();
    assert!(detail.starts_with("CT1 not found"), "{detail}");
}

/// Drives the default route to CT1's stop; as phase 1 is commanded there the robot is put
/// `past_m` beyond the mark with σ `std_m` (a watchdog retry that freed a slipping robot
/// drives it on at the retry's speed, past the mark: world 249 at 0.3 m/s, 155 mm past with σ
/// 17 mm). Returns the speeds commanded until the dwell began and the robot's distance past
/// the mark then.
fn pushed_past_the_mark(past_m: f64, std_m: f64) -> (Vec<f64>, f64) {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mark = default_route().configuration(0).unwrap().stop_at_m();
    let mut world = World::default();
    world
        .run_until(&mut nav, 120.0, |o, _| phase_of(o) == Phase::Stabilise)
        .expect("the stop at CT1");
    world.s = mark + past_m;
    world.v = 0.0;
    world.std_m = std_m;
    let mut speeds = Vec::new();
    world
        .run_until(&mut nav, 60.0, |o, _| {
            speeds.push(o.nav.speed_m_s);
            o.measure.is_some_and(|m| m.started == 1)
        })
        .expect("the dwell begins");
    (speeds, world.s - mark)
}

#[test]
fn a_robot_pushed_well_past_its_mark_goes_back_even_on_an_estimate_too_loose_to_fine_tune() {
    // 155 mm past with σ 17 mm: 9σ, beyond any doubt; it used to dwell there (σ above the
    // 15 mm a fine correction needs).
    let (speeds, off) = pushed_past_the_mark(0.155, 0.017);
    assert!(speeds.iter().any(|v| *v < 0.0), "no move back: {speeds:?}");
    assert!(off.abs() < 0.01, "dwelt {:+.1} mm from the mark", off * 1e3);
    // 30 mm past with the same σ (under 2σ): not worth a move the estimate cannot confirm.
    let (speeds, off) = pushed_past_the_mark(0.030, 0.017);
    assert!(speeds.iter().all(|v| *v >= 0.0), "moved back: {speeds:?}");
    assert!((off - 0.030).abs() < 0.002, "{off}");
    // A sure estimate is corrected as before.
    let (speeds, off) = pushed_past_the_mark(0.030, 0.004);
    assert!(
        speeds.iter().any(|v| *v < 0.0) && off.abs() < 0.008,
        "{off}"
    );
}
