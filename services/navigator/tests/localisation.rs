//! The navigator while the localizer is not tracking: a global start (the estimate converging
//! while the robot drives to the first stop) and the fix after a loss (where it was lost, or
//! elsewhere: a kidnap), with the kinematic stand-in of tests/common.
#![allow(missing_docs)]

mod common;

use common::{DT_NS, World, default_route, navigator, phase_of, state_of};
use pipebot_msgs::{FixedStr, LocalizerState, MissionState, Phase, SafetyMode, SafetyState};
use pipebot_navigator::Navigator;

/// CT1's stop mark on the default network: 2.0 m − 14 in.
const CT1_MARK_M: f64 = 2.0 - 0.3556;

#[test]
fn a_converging_start_drives_to_the_first_mark_and_stops_only_once_converged() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    // Converging for the first 4 s (the world's clock starts at 1 s), with the wall in view
    // (σ 1 cm wall-relative): phase 2 at the mission speed.
    let mut world = World {
        converge_at_ns: 5_000_000_000,
        ..World::default()
    };
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Starting);
    assert_eq!(phase_of(&o), Phase::Track);
    assert_eq!(o.nav.speed_m_s, 0.2);
    let detail = o.status.detail.as_str();
    assert!(
        detail.starts_with("starting: converging (std 0.010 m), driving to CT1"),
        "{detail}"
    );
    let mut measured = false;
    let out = world
        .run_until(&mut nav, 10.0, |o, _| {
            measured |= o.measure.is_some();
            state_of(o) != MissionState::Starting
        })
        .expect("converged");
    assert!(!measured, "no measurement before the pose converged");
    // Converged on the way, well before the mark: the stop is made by Travelling.
    assert_eq!(state_of(&out), MissionState::Travelling);
    assert!(world.s > 0.5 && world.s < CT1_MARK_M - 0.5, "{}", world.s);
    let stop = world
        .run_until(&mut nav, 30.0, |o, _| {
            o.measure.is_some_and(|m| m.started == 1)
        })
        .expect("the CT1 stop");
    assert_eq!(stop.measure.unwrap().config_index, 0);
    assert!((world.s - CT1_MARK_M).abs() < 0.01, "{}", world.s);
}

#[test]
fn an_uncertain_converging_start_creeps_and_holds_at_the_mark() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    // Converging for good, σ 0.6 m (uniform over the 2 m straight, nothing in view): mean + 3σ
    // is in the approach zone from the start, so the robot creeps at the approach speed; at
    // the mark it holds, unmeasured; after 30 s there the mission fails, naming the mark, the
    // position and σ.
    let mut world = World {
        std_m: 0.6,
        converged: false,
        loc: LocalizerState::Converging,
        ..World::default()
    };
    let o = world.step(&mut nav);
    assert_eq!(phase_of(&o), Phase::Track);
    assert_eq!(o.nav.speed_m_s, 0.05);
    let at_mark = world
        .run_until(&mut nav, 60.0, |o, _| phase_of(o) == Phase::Stabilise)
        .expect("holds at the mark");
    assert_eq!(state_of(&at_mark), MissionState::Starting);
    assert!(world.s >= CT1_MARK_M && world.s < CT1_MARK_M + 0.01);
    let detail = at_mark.status.detail.as_str();
    assert!(
        detail.starts_with("starting: at CT1 mark, std 0.600 m: holding to converge"),
        "{detail}"
    );
    let t_hold = world.t_ns;
    let mut measured = false;
    let failed = world
        .run_until(&mut nav, 40.0, |o, _| {
            measured |= o.measure.is_some();
            assert_eq!(phase_of(o), Phase::Stabilise);
            state_of(o) == MissionState::Failed
        })
        .expect("failed");
    assert!(!measured);
    let waited = (world.t_ns - t_hold) as f64 * 1e-9;
    assert!((30.0..30.2).contains(&waited), "{waited}");
    let detail = failed.status.detail.as_str();
    assert!(
        detail.starts_with("localizer unconverged at CT1 mark 30 s: 1.6"),
        "{detail}"
    );
    assert!(detail.ends_with("std 0.600 m"), "{detail}");
}

#[test]
fn a_converging_start_that_converges_at_the_mark_makes_the_stop() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World {
        std_m: 0.3,
        converged: false,
        loc: LocalizerState::Converging,
        ..World::default()
    };
    world
        .run_until(&mut nav, 60.0, |o, _| phase_of(o) == Phase::Stabilise)
        .expect("holds at the mark");
    world.run_until(&mut nav, 5.0, |_, _| false);
    world.std_m = 0.01;
    world.converged = true;
    world.loc = LocalizerState::Tracking;
    let stop = world
        .run_until(&mut nav, 10.0, |o, _| {
            o.measure.is_some_and(|m| m.started == 1)
        })
        .expect("the CT1 stop");
    assert_eq!(stop.measure.unwrap().config_index, 0);
}

#[test]
fn the_watchdog_is_followed_while_driving_to_converge() {
    // Driving to converge, the robot moves: a watchdog fault pauses it, and a safe stop fails
    // the mission, as on the way (holding to converge, neither would matter).
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World {
        converged: false,
        loc: LocalizerState::Converging,
        ..World::default()
    };
    let safety = |mode: SafetyMode, t_ns: u64| {
        let mut s = SafetyState {
            armed: u8::from(mode == SafetyMode::Normal),
            mode: mode.into(),
            position_m: 0.4,
            detail: FixedStr::new("stall: wheel 2"),
            ..SafetyState::default()
        };
        s.header.stamp_ns = t_ns;
        s
    };
    nav.on_safety(&safety(SafetyMode::Normal, world.t_ns));
    for _ in 0..40 {
        nav.on_safety(&safety(SafetyMode::Normal, world.t_ns));
        let o = world.step(&mut nav);
        assert_eq!(phase_of(&o), Phase::Track);
    }
    for _ in 0..10 {
        nav.on_safety(&safety(SafetyMode::Fault, world.t_ns));
        let o = world.step(&mut nav);
        assert_eq!(state_of(&o), MissionState::Paused);
    }
    assert_eq!(phase_of(&world.step(&mut nav)), Phase::Stabilise);
    nav.on_safety(&safety(SafetyMode::Normal, world.t_ns));
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Starting);
    assert_eq!(phase_of(&o), Phase::Track);
    nav.on_safety(&safety(SafetyMode::SafeStop, world.t_ns));
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Failed);
    assert!(
        o.status
            .detail
            .as_str()
            .starts_with("safe stop at 0.40 m: stall"),
        "{}",
        o.status.detail.as_str()
    );
}

/// A mission of the default network driven until `at(world)`, then lost for 3 s (holding)
/// while the truth jumps by `jump_m`, then tracking again where the robot truly is.
fn lose_and_jump(at: impl Fn(&World) -> bool, jump_m: f64) -> (Navigator, World) {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World::default();
    world
        .run_until(&mut nav, 200.0, |_, w| at(w))
        .expect("reached the kidnap point");
    world.loc = LocalizerState::Lost;
    world.std_m = 1.0;
    world.s += jump_m;
    let steps = 3_000_000_000 / DT_NS;
    for _ in 0..steps {
        let o = world.step(&mut nav);
        assert_eq!(phase_of(&o), Phase::Stabilise);
        assert_eq!(state_of(&o), MissionState::Paused);
    }
    world.loc = LocalizerState::Tracking;
    world.std_m = 0.01;
    (nav, world)
}

#[test]
fn a_fix_where_the_robot_was_lost_resumes_the_mission() {
    // Lost at 3.35 m travelling at 0.2 m/s: the robot brakes (4 cm of odometry) and the fix
    // comes back there: accepted.
    let (mut nav, mut world) = lose_and_jump(|w| w.s > 3.35, 0.0);
    let o = world.step(&mut nav);
    assert_eq!(state_of(&o), MissionState::Travelling);
    assert_eq!(phase_of(&o), Phase::Track);
    assert!(
        o.status
            .detail
            .as_str()
            .starts_with("localizer recovered at 3.3"),
        "{}",
        o.status.detail.as_str()
    );
    let o = world
        .run_until(&mut nav, 200.0, |o, _| {
            state_of(o) == MissionState::Completed
        })
        .expect("reaches B");
    assert_eq!(nav.stops().len(), 6, "{}", o.status.detail.as_str());
}

#[test]
fn a_fix_elsewhere_after_a_loss_stops_the_mission_naming_both() {
    // Lost at 3.35 m, the robot carried 2.35 m on (a kidnap by a segment), the fix there:
    // the mission fails, naming the last fix and the new one; phase 1 for good.
    for (jump, want) in [
        (2.35, "localizer lost at 3.35 m, re-fixed +2.3"),
        (-2.35, "localizer lost at 3.35 m, re-fixed -2.3"),
        // Beyond the tolerance (3σ of 1 cm each, 5 cm, 5 % of the 4 cm braking): 12 cm.
        (0.2, "localizer lost at 3.35 m, re-fixed +0.2"),
    ] {
        let (mut nav, mut world) = lose_and_jump(|w| w.s >= 3.35, jump);
        let o = world.step(&mut nav);
        assert_eq!(state_of(&o), MissionState::Failed, "jump {jump}");
        assert_eq!(phase_of(&o), Phase::Stabilise);
        let detail = o.status.detail.as_str();
        assert!(detail.starts_with(want), "jump {jump}: {detail}");
        for _ in 0..20 {
            let o = world.step(&mut nav);
            assert_eq!(phase_of(&o), Phase::Stabilise);
            assert_eq!(state_of(&o), MissionState::Failed);
        }
    }
}

#[test]
fn the_odometry_while_lost_in_a_turn_carries_the_last_fix_on() {
    // Lost inside the CT1 turn: the hold waits for the turn's end, so the robot drives on
    // while lost; the fix after it is where the odometry says: accepted.
    let (mut nav, mut world) = {
        let mut nav = navigator();
        nav.start(default_route(), 0).unwrap();
        let mut world = World::default();
        world
            .run_until(&mut nav, 100.0, |_, w| {
                w.turn_status == pipebot_msgs::TurnStatus::Turning.code() && w.s > 2.1
            })
            .expect("inside the CT1 turn");
        (nav, world)
    };
    let lost_at = world.s;
    world.loc = LocalizerState::Lost;
    world.std_m = 1.0;
    world
        .run_until(&mut nav, 20.0, |o, w| {
            phase_of(o) == Phase::Stabilise && w.v.abs() < 1e-6
        })
        .expect("held after the turn");
    assert!(world.s - lost_at > 0.5, "drove on {}", world.s - lost_at);
    world.loc = LocalizerState::Tracking;
    world.std_m = 0.01;
    let o = world.step(&mut nav);
    // Accepted, and past CT1's end with the turn complete: on to CT2.
    assert_eq!(
        state_of(&o),
        MissionState::Travelling,
        "{}",
        o.status.detail.as_str()
    );
    assert!(o.status.detail.as_str().starts_with("travelling to CT2"));
}
