//! The watchdog's fault-injection suite in lockstep: each fault injected into a
//! whole mission on the default network, with the watchdog in the loop as the daemon runs it
//! (gating the motors, reaching the navigator), detected and handled as configured. Times are
//! simulated; detection delays are judged from the watchdog's own transitions.

use pipebot_config::{Config, FailsafeAction};
use pipebot_lockstep::{Fault, MissionOptions, MissionSim, MissionSummary, SafetyEvent};
use pipebot_msgs::{SafetyMode, SafetyReason};
use pipebot_plant::sim_params;
use pipebot_route::RouteMap;

fn default_network() -> RouteMap {
    RouteMap::from_toml_str(
        include_str!("../../../deploy/routes/default.toml"),
        "deploy/routes/default.toml",
    )
    .expect("the default network parses")
}

/// What a faulty mission did.
struct Run {
    summary: MissionSummary,
    events: Vec<SafetyEvent>,
    /// Mission time the robot first touched the injected obstacle, s.
    contact_s: Option<f64>,
    /// The plant's state of charge at the end.
    soc_end: f64,
    /// Every safety sample's alarm bit seen set.
    alarm: bool,
}

fn run(config: &Config, faults: Vec<Fault>) -> Run {
    let mut sim = MissionSim::new(config, sim_params(config, default_network()));
    let mut contact_s = None;
    let mut alarm = false;
    let summary = sim.run(
        &MissionOptions {
            max_s: 400.0,
            max_dwell_s: 1.0,
            faults,
            ..MissionOptions::default()
        },
        |m| {
            let p = m.cl.plant();
            if contact_s.is_none()
                && p.params()
                    .blocks_at_m
                    .iter()
                    .any(|&b| b - p.state().s_m < 0.01)
            {
                contact_s = Some(m.mission_time_s());
            }
            alarm |= m
                .guard()
                .and_then(|g| g.last())
                .is_some_and(|s| s.alarm == 1);
        },
    );
    let events = sim.guard().map(|g| g.events().to_vec()).unwrap_or_default();
    assert_eq!(
        sim.cl.drive_while_disarmed, 0,
        "drive reached the plant disarmed"
    );
    eprintln!("{}: {}", summary.reached_b, summary.final_state);
    for e in &events {
        let t = &e.transition;
        eprintln!(
            "  {:7.2} s {:?} -> {:?} ({:?}) at {:.2} m: {}",
            e.t_s, t.from, t.to, t.reason, t.position_m, t.detail
        );
    }
    Run {
        summary,
        events,
        contact_s,
        soc_end: sim.cl.plant().state().soc,
        alarm,
    }
}

fn first(run: &Run, to: SafetyMode) -> Option<&SafetyEvent> {
    run.events.iter().find(|e| e.transition.to == to)
}

/// The obstacle goes 0.1 m ahead of the robot 1 m into the first straight.
fn obstacle(clear_after_s: Option<f64>) -> Fault {
    Fault::Obstacle {
        at_m: 1.0,
        ahead_m: 0.1,
        clear_after_s,
    }
}

#[test]
fn a_transient_obstacle_is_detected_within_a_second_recovered_from_and_the_mission_completes() {
    let r = run(&Config::default(), vec![obstacle(Some(2.0))]);
    let contact = r.contact_s.expect("the robot reached the obstacle");
    let rec = first(&r, SafetyMode::Recovering).expect("a recovery");
    assert_eq!(rec.transition.reason, SafetyReason::Stall);
    let delay = rec.t_s - contact;
    eprintln!("stall detected {delay:.2} s after contact");
    assert!(
        (0.0..=1.0).contains(&delay),
        "detected {delay:.2} s after contact"
    );
    assert!(
        r.events
            .iter()
            .any(|e| e.transition.reason == SafetyReason::Recovered),
        "never recovered"
    );
    assert!(r.summary.reached_b, "{}", r.summary.final_state);
    assert!(first(&r, SafetyMode::SafeStop).is_none());
}

#[test]
fn a_persistent_obstacle_ends_in_a_safe_stop_within_ten_seconds_with_the_alarm_and_the_position() {
    let r = run(&Config::default(), vec![obstacle(None)]);
    let contact = r.contact_s.expect("the robot reached the obstacle");
    let stop = first(&r, SafetyMode::SafeStop).expect("a safe stop");
    let after = stop.t_s - contact;
    eprintln!("safe stop {after:.2} s after contact");
    assert!(after <= 10.0, "safe stop {after:.2} s after contact");
    assert_eq!(stop.transition.reason, SafetyReason::RecoveryFailed);
    assert!(r.alarm, "no alarm raised on pipebot/safety");
    assert!(!r.summary.reached_b);
    // The mission failed with the reason and the position: the estimate's, a few cm past the
    // obstacle's face at 1.10 m (wheels sliding against it move the odometry on).
    let f = &r.summary.final_state;
    assert!(f.starts_with("Failed: safe stop at 1."), "{f}");
    assert!(f.contains("stuck, 2 attempts failed: stall"), "{f}");
    assert!((stop.transition.position_m - 1.1).abs() < 0.15, "{f}");
}

#[test]
fn wheels_slipping_on_an_impassable_slick_patch_end_in_a_safe_stop() {
    // A stretch where the wheels find almost no grip, in sight of the first bend's wall (within
    // the 1.1 m where the sensor hears it rather than the pipe around it).
    let r = run(
        &Config::default(),
        vec![Fault::Slick {
            from_m: 1.42,
            to_m: 1.62,
            mu: 0.02,
        }],
    );
    let rec = first(&r, SafetyMode::Recovering).expect("a recovery");
    assert_eq!(rec.transition.reason, SafetyReason::Slip);
    assert!(rec.transition.position_m > 1.35 && rec.transition.position_m < 1.75);
    // No retry gets across: a safe stop, the mission failed with the reason and position. (The
    // navigator leaves the localizer's disagreement with the sliding odometry to the
    // recovery meanwhile.)
    let stop = first(&r, SafetyMode::SafeStop).expect("a safe stop");
    assert_eq!(stop.transition.reason, SafetyReason::RecoveryFailed);
    assert!(
        stop.transition.detail.contains("slip"),
        "{}",
        stop.transition.detail
    );
    assert!(r.alarm);
    assert!(!r.summary.reached_b);
    let f = &r.summary.final_state;
    assert!(f.starts_with("Failed: safe stop at 1."), "{f}");
}

#[test]
fn a_dead_encoder_stops_the_robot_safely() {
    let r = run(
        &Config::default(),
        vec![Fault::EncoderDead {
            at_s: 6.0,
            wheel: 1,
        }],
    );
    let stop = first(&r, SafetyMode::SafeStop).expect("a safe stop");
    assert_eq!(stop.transition.reason, SafetyReason::EncoderDropout);
    assert!(
        stop.transition.detail.contains("encoder 2"),
        "{}",
        stop.transition.detail
    );
    let delay = stop.t_s - 6.0;
    assert!((0.0..=1.0).contains(&delay), "{delay:.2} s");
    assert!(!r.summary.reached_b);
}

#[test]
fn a_frozen_imu_stops_the_robot_safely() {
    let r = run(&Config::default(), vec![Fault::ImuFrozen { at_s: 6.0 }]);
    let stop = first(&r, SafetyMode::SafeStop).expect("a safe stop");
    assert_eq!(stop.transition.reason, SafetyReason::ImuFault);
    let delay = stop.t_s - 6.0;
    assert!((0.0..=0.5).contains(&delay), "{delay:.2} s");
}

#[test]
fn a_silent_rangefinder_is_flagged_and_handled_as_configured() {
    // Default: warn and go on (the localizer runs on odometry).
    let mut c = Config::default();
    c.watchdog.range_silent_s = 3.0;
    let r = run(&c, vec![Fault::RangeSilent { at_s: 2.0 }]);
    assert!(first(&r, SafetyMode::SafeStop).is_none());
    assert!(r.summary.reached_b, "{}", r.summary.final_state);
    // Configured to stop: a safe stop for a silent rangefinder.
    c.watchdog.on_range_silent = FailsafeAction::SafeStop;
    let r = run(&c, vec![Fault::RangeSilent { at_s: 2.0 }]);
    let stop = first(&r, SafetyMode::SafeStop).expect("a safe stop");
    assert_eq!(stop.transition.reason, SafetyReason::RangeSilent);
    assert!(!r.summary.reached_b);
}

#[test]
fn a_draining_battery_stops_the_robot_before_the_charge_runs_out() {
    // A battery a little too small for the default mission (about 0.12 Wh).
    let mut c = Config::default();
    c.battery.capacity_ah = 0.006;
    let r = run(&c, Vec::new());
    let stop = first(&r, SafetyMode::SafeStop).expect("a safe stop");
    assert_eq!(stop.transition.reason, SafetyReason::Battery);
    assert!(!r.summary.reached_b);
    eprintln!("state of charge at the end {:.3}", r.soc_end);
    assert!(r.soc_end > 0.05, "the charge ran out: {:.3}", r.soc_end);
}

/// The true arc length of the robot at the end of a run, m.
fn truth_at_end(config: &Config, route: RouteMap, max_dwell_s: f64) -> (Run, f64) {
    let mut end_s = f64::NAN;
    let mut sim = MissionSim::new(config, sim_params(config, route));
    let summary = sim.run(
        &MissionOptions {
            max_s: 400.0,
            max_dwell_s,
            ..MissionOptions::default()
        },
        |m| end_s = m.cl.plant().state().s_m,
    );
    let events = sim.guard().map(|g| g.events().to_vec()).unwrap_or_default();
    assert_eq!(
        sim.cl.drive_while_disarmed, 0,
        "drive reached the plant disarmed"
    );
    eprintln!("{}", summary.final_state);
    for e in &events {
        let t = &e.transition;
        eprintln!(
            "  {:7.2} s {:?} -> {:?} ({:?}) at {:.2} m: {}",
            e.t_s, t.from, t.to, t.reason, t.position_m, t.detail
        );
    }
    let soc_end = sim.cl.plant().state().soc;
    (
        Run {
            summary,
            events,
            contact_s: None,
            soc_end,
            alarm: false,
        },
        end_s,
    )
}

#[test]
fn a_draining_battery_with_return_brings_the_robot_back_to_a_through_the_bend() {
    // The battery of the safe-stop test: it runs short in the first bend (CT1, 2.0–2.84 m),
    // where A is nearer than B; the robot finishes the turn, then backs through the bend to A.
    let mut c = Config::default();
    c.battery.capacity_ah = 0.006;
    c.watchdog.on_battery = FailsafeAction::Return;
    let (r, end_s) = truth_at_end(&c, default_network(), 1.0);
    assert!(
        r.summary.final_state.starts_with("Returned"),
        "{}",
        r.summary.final_state
    );
    assert!(first(&r, SafetyMode::SafeStop).is_none(), "no safe stop");
    let ask = r
        .events
        .iter()
        .find(|e| e.transition.reason == SafetyReason::Battery)
        .expect("the watchdog asked for the return");
    assert_eq!(ask.transition.to, SafetyMode::Normal);
    eprintln!(
        "return asked at {:.2} m, robot back at {end_s:.3} m (truth), {:.1} s, {:.3} of the charge left",
        ask.transition.position_m, r.summary.duration_s, r.soc_end
    );
    assert!(
        ask.transition.position_m > 1.0,
        "asked past the first straight"
    );
    // Back at the insertion point: within the mission's stop tolerance of A.
    assert!(end_s.abs() < 0.1, "ended {end_s:.3} m from A");
    assert!(r.soc_end > 0.05, "the charge ran out: {:.3}", r.soc_end);
}

#[test]
fn a_battery_short_nearer_b_goes_on_to_b_skipping_the_measurements() {
    // Past the half-way point the way out shrinks faster than the range (the margin is a
    // fraction of it), so only time spent without travel runs a battery short there: the
    // dwells: here CT4's (at 8.9 m) is as long as a real probe's (120 s).
    let long_dwell = include_str!("../../../deploy/routes/default.toml").replacen(
        "dwell_s = 5",
        "dwell_s = 120",
        1,
    );
    let route =
        RouteMap::from_toml_str(&long_dwell, "default.toml with a long CT4 dwell").expect("parses");
    let mut c = Config::default();
    c.battery.capacity_ah = 0.02;
    c.watchdog.on_battery = FailsafeAction::Return;
    let (r, end_s) = truth_at_end(&c, route, 0.0);
    let ask = r
        .events
        .iter()
        .find(|e| e.transition.reason == SafetyReason::Battery);
    eprintln!(
        "return asked at {:?} m, end at {end_s:.2} m, {:.3} of the charge left",
        ask.map(|e| e.transition.position_m),
        r.soc_end
    );
    let ask = ask.expect("the watchdog asked for the return");
    assert!(ask.transition.position_m > 6.7, "asked nearer B");
    assert!(r.summary.reached_b, "{}", r.summary.final_state);
    // The 120 s measurement under way was cut short, and CT5's and B's dwells skipped: from
    // the ask to B is the drive alone (4.5 m at 0.15 m/s with a stop and a turn).
    let rest = r.summary.duration_s - ask.t_s;
    eprintln!("B reached {rest:.1} s after the ask");
    assert!(rest < 60.0, "{rest:.1} s from the ask to B");
    assert!(first(&r, SafetyMode::SafeStop).is_none(), "no safe stop");
    assert!(r.soc_end > 0.0);
}
