//! One `Controller::step` per phase (stabilise, track, steer inside a bend), ns.
//!
//! Inputs: a slightly tilted attitude (φ 2°, ψ −3°, with small body rates), wheels turning,
//! stamps advancing by 5 ms per call (200 Hz). Each phase cycles through a precomputed ring of
//! inputs so the bench never leaves the phase's regime however many iterations criterion runs;
//! in the bend the ring keeps the robot between the bend's start and 0.5 m into it (the bend is
//! 0.785 m long) with the attitude turned by the progress.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{UnitQuaternion, Vector3};
use pipebot_config::Config;
use pipebot_controller::{ControlInputs, Controller, ControllerParams};
use pipebot_msgs::{NavCommand, Phase, PhaseCode};

const DT_NS: u64 = 5_000_000;
const DT_S: f64 = 0.005;
const DIAMETER_M: f64 = 0.3556;
const WHEEL_RADIUS_M: f64 = 0.05;
const BEND_RADIUS_M: f64 = 0.5;
/// Inputs per ring: 2.5 s at 200 Hz.
const RING: usize = 500;

fn controller() -> Controller {
    let params = ControllerParams::from_config(&Config::default(), DIAMETER_M);
    assert_eq!(params.wheel_radius_m, WHEEL_RADIUS_M);
    Controller::new(params, &pipebot_config::RobotConfig::default()).expect("gains")
}

fn nav(phase: Phase, speed_m_s: f64) -> NavCommand {
    NavCommand {
        phase: PhaseCode::from(phase),
        speed_m_s,
        hold_arc_length_m: f64::NAN,
        diameter_m: DIAMETER_M,
        config_index: u32::MAX,
        ..NavCommand::default()
    }
}

fn steer_nav() -> NavCommand {
    NavCommand {
        turn_angle_rad: std::f64::consts::FRAC_PI_2,
        turn_plane_rad: 0.0,
        bend_radius_m: BEND_RADIUS_M,
        turn_start_m: 0.0,
        config_index: 1,
        ..nav(Phase::Steer, 0.2)
    }
}

/// A ring of inputs at `speed_m_s` along the pipe: `x(i)` the odometry position (m) of input
/// `i`, the attitude the tilt turned about z by `turn(x)` (rad).
fn ring(speed_m_s: f64, x: impl Fn(usize) -> f64, turn: impl Fn(f64) -> f64) -> Vec<ControlInputs> {
    let tilt = UnitQuaternion::from_euler_angles(0.0, 2f64.to_radians(), -3f64.to_radians());
    let w = speed_m_s / WHEEL_RADIUS_M;
    (0..RING)
        .map(|i| {
            let xi = x(i);
            let a = xi / WHEEL_RADIUS_M;
            let wobble = 0.02 * (i as f64 * 0.1).sin();
            ControlInputs {
                stamp_ns: 0,
                attitude: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn(xi)) * tilt,
                attitude_valid: true,
                body_rate_rad_s: Vector3::new(0.01, -0.02 + wobble, 0.015 - wobble),
                wheel_speed_rad_s: [w + 0.05, w - 0.03, w + 0.01],
                wheel_angle_rad: [a + 0.001, a - 0.002, a + 0.0005],
                battery_v: 11.1,
            }
        })
        .collect()
}

fn bench_phase(c: &mut Criterion, name: &str, nav: NavCommand, inputs: &[ControlInputs]) {
    let mut ctl = controller();
    let mut t = 1_000_000_000u64;
    let mut i = 0usize;
    let next = |t: &mut u64, i: &mut usize| {
        let mut inp = inputs[*i % inputs.len()];
        *i += 1;
        *t += DT_NS;
        inp.stamp_ns = *t;
        inp
    };
    // Into the phase (and, for steering, into the bend) before measuring.
    for _ in 0..50 {
        ctl.step(&nav, &next(&mut t, &mut i));
    }
    assert_eq!(ctl.phase(), nav.phase.get().unwrap());
    if nav.phase.get() == Some(Phase::Steer) {
        assert_eq!(ctl.status().turn_status, 2, "inside the bend, turning");
    }
    c.bench_function(name, |b| {
        b.iter(|| {
            let inp = next(&mut t, &mut i);
            black_box(ctl.step(black_box(&nav), black_box(&inp)))
        })
    });
}

fn bench_stabilise(c: &mut Criterion) {
    // Holding position: the wheels turn a little back and forth.
    let inputs = ring(0.0, |i| 0.002 * (i as f64 * 0.05).sin(), |_| 0.0);
    bench_phase(c, "step_stabilise", nav(Phase::Stabilise, 0.0), &inputs);
}

fn bench_track(c: &mut Criterion) {
    let inputs = ring(0.2, |i| 0.2 * DT_S * i as f64, |_| 0.0);
    bench_phase(c, "step_track", nav(Phase::Track, 0.2), &inputs);
}

fn bench_steer(c: &mut Criterion) {
    // From the bend's start to 0.5 m into it (of 0.785 m), the attitude turned by the progress;
    // the first input (x = 0) starts the turn, so the turn's entry is x = 0.
    let inputs = ring(
        0.2,
        |i| 0.2 * DT_S * i as f64,
        |x| (x / BEND_RADIUS_M).min(std::f64::consts::FRAC_PI_2),
    );
    bench_phase(c, "step_steer_in_bend", steer_nav(), &inputs);
}

criterion_group!(benches, bench_stabilise, bench_track, bench_steer);
criterion_main!(benches);
