//! The controller never emits a non-finite motor command: a non-finite input (attitude, body
//! rate, wheels, the navigator's speed) or a step whose arithmetic goes non-finite (a gain far
//! out of range) gives a braked, zero-volt command, is counted, and the next good step runs
//! normally.
#![allow(missing_docs)]

use nalgebra::{Matrix3x4, Quaternion, UnitQuaternion, Vector3};
use pipebot_config::Config;
use pipebot_controller::{ControlInputs, ControlOutput, Controller, ControllerParams};
use pipebot_msgs::{MotorCommand, MotorMode, NavCommand, Phase, PhaseCode};

const DT_NS: u64 = 5_000_000;
const D_M: f64 = 0.3556;

fn controller() -> Controller {
    let config = Config::default();
    Controller::new(ControllerParams::from_config(&config, D_M), &config.robot).unwrap()
}

fn nav(phase: Phase, speed_m_s: f64) -> NavCommand {
    NavCommand {
        phase: PhaseCode::from(phase),
        speed_m_s,
        hold_arc_length_m: f64::NAN,
        diameter_m: D_M,
        config_index: u32::MAX,
        effort: 1.0,
        ..NavCommand::default()
    }
}

/// Slightly tilted, rolling slowly forward: every term of the step is non-zero.
fn inputs(k: u64) -> ControlInputs {
    ControlInputs {
        stamp_ns: 1_000_000_000 + k * DT_NS,
        attitude: UnitQuaternion::from_euler_angles(0.0, 0.02, -0.03),
        attitude_valid: true,
        body_rate_rad_s: Vector3::new(0.0, 0.01, -0.02),
        wheel_speed_rad_s: [1.0, 1.1, 0.9],
        wheel_angle_rad: [k as f64 * 0.005; 3],
        battery_v: 12.0,
    }
}

fn finite(c: &MotorCommand) -> bool {
    c.volts.iter().all(|v| v.is_finite())
}

fn braked(out: &ControlOutput) -> bool {
    out.command.volts == [0.0; 3]
        && out
            .command
            .modes
            .iter()
            .all(|m| m.get() == Some(MotorMode::Brake))
}

fn driving(out: &ControlOutput) -> bool {
    finite(&out.command)
        && out
            .command
            .modes
            .iter()
            .all(|m| m.get() == Some(MotorMode::Drive))
        && out.command.volts.iter().any(|v| *v != 0.0)
}

#[test]
fn non_finite_inputs_brake_with_zero_volts_and_are_counted() {
    let mut c = controller();
    let mut k = 0;
    let run = |c: &mut Controller, n: &NavCommand, i: &ControlInputs| {
        let out = c.step(n, i);
        assert!(finite(&out.command), "non-finite command {:?}", out.command);
        out
    };
    for _ in 0..50 {
        k += 1;
        assert!(driving(&run(&mut c, &nav(Phase::Track, 0.2), &inputs(k))));
    }
    let nan_q = UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    type Spoil = fn(&mut NavCommand, &mut ControlInputs, UnitQuaternion<f64>);
    let cases: [(&str, Spoil); 9] = [
        ("NaN speed setpoint", |n, _, _| n.speed_m_s = f64::NAN),
        ("+inf speed setpoint", |n, _, _| n.speed_m_s = f64::INFINITY),
        ("-inf speed setpoint", |n, _, _| {
            n.speed_m_s = f64::NEG_INFINITY
        }),
        ("NaN attitude marked valid", |_, i, q| i.attitude = q),
        ("inf body rate", |_, i, _| {
            i.body_rate_rad_s.y = f64::INFINITY
        }),
        ("NaN wheel speed", |_, i, _| {
            i.wheel_speed_rad_s[1] = f64::NAN
        }),
        ("-inf wheel angle", |_, i, _| {
            i.wheel_angle_rad[2] = f64::NEG_INFINITY
        }),
        ("NaN steer speed", |n, _, _| {
            n.phase = PhaseCode::from(Phase::Steer);
            n.speed_m_s = f64::NAN;
        }),
        ("inf effort with an inf speed", |n, _, _| {
            n.effort = f32::INFINITY;
            n.speed_m_s = f64::INFINITY;
        }),
    ];
    let mut expected = 0;
    for (what, spoil) in cases {
        k += 1;
        let (mut n, mut i) = (nav(Phase::Track, 0.2), inputs(k));
        spoil(&mut n, &mut i, nan_q);
        let invalid_before = c.status().invalid_inputs;
        let out = run(&mut c, &n, &i);
        expected += 1;
        assert!(braked(&out), "{what}: not a zero brake: {:?}", out.command);
        assert_eq!(c.non_finite().inputs, expected, "{what}");
        assert_eq!(out.status.invalid_inputs, invalid_before + 1, "{what}");
        assert!(
            out.status.diff_torque_nm.iter().all(|v| v.is_finite())
                && out.status.common_v.is_finite()
                && out.status.phi_err_rad.is_finite(),
            "{what}: {:?}",
            out.status
        );
        // The next good step drives again: nothing non-finite was kept.
        k += 1;
        let out = run(&mut c, &nav(Phase::Track, 0.2), &inputs(k));
        assert!(driving(&out), "{what}: {:?}", out.command);
    }
    // NaN where the command means "not given" is not an error: the hold where phase 1
    // begins, the whole supply for a NaN effort, the diameter kept for a NaN one.
    for _ in 0..5 {
        k += 1;
        let mut n = nav(Phase::Stabilise, f64::NAN);
        n.effort = f32::NAN;
        n.diameter_m = f64::NAN;
        let out = run(&mut c, &n, &inputs(k));
        assert!(driving(&out), "{:?}", out.command);
    }
    assert_eq!(c.non_finite().inputs, expected);
    assert_eq!(c.non_finite().outputs, 0);
}

#[test]
fn a_step_whose_arithmetic_goes_non_finite_brakes_and_recovers() {
    // An infinite gain (a configuration far out of range reaching the stabiliser): the
    // torques come out inf − inf = NaN (or infinite, and their scaling to the torque limit
    // inf × 0 = NaN), and NaN volts went out to the motors.
    let mut c = controller();
    let good = *c.gain();
    c.set_gain(Matrix3x4::from_element(f64::INFINITY));
    for k in 1..=20 {
        let out = c.step(&nav(Phase::Track, 0.2), &inputs(k));
        assert!(finite(&out.command), "step {k}: {:?}", out.command);
        assert!(braked(&out), "step {k}: {:?}", out.command);
        assert!(out.status.common_v.is_finite() && out.status.speed_ref_m_s.is_finite());
    }
    assert_eq!(c.non_finite().outputs, 20);
    assert_eq!(c.non_finite().inputs, 0);
    assert_eq!(c.status().invalid_inputs, 20);
    // Back to a sane gain: the loops were reset by each brake, the next step drives.
    c.set_gain(good);
    let out = c.step(&nav(Phase::Track, 0.2), &inputs(21));
    assert!(driving(&out), "{:?}", out.command);
    assert_eq!(c.non_finite().outputs, 20);

    // The speed loop: a huge proportional gain drives the integrator to inf − inf.
    let config = Config::default();
    let mut p = ControllerParams::from_config(&config, D_M);
    p.speed.kp = 1e308;
    p.speed.kd = 1e308;
    let mut c = Controller::new(p, &config.robot).unwrap();
    for k in 1..=200 {
        let mut i = inputs(k);
        // An oscillating wheel speed: the derivative term swings by ±1e308 × 2e3.
        i.wheel_speed_rad_s = if k % 2 == 0 { [3.0; 3] } else { [-3.0; 3] };
        let out = c.step(&nav(Phase::Track, 0.2), &i);
        assert!(finite(&out.command), "step {k}: {:?}", out.command);
        assert!(out.status.common_v.is_finite(), "step {k}");
    }

    // Limits from a configuration far out of range: a NaN slope limit, supply or bridge drop
    // made `f64::clamp` panic in the step.
    for spoil in [
        (|p: &mut ControllerParams| p.max_accel_m_s2 = f64::NAN) as fn(&mut ControllerParams),
        |p| p.max_voltage_v = f64::NAN,
        |p| p.torque_limit_nm = f64::NAN,
    ] {
        let mut p = ControllerParams::from_config(&config, D_M);
        spoil(&mut p);
        let mut c = Controller::new(p, &config.robot).unwrap();
        for k in 1..=20 {
            let mut i = inputs(k);
            i.battery_v = f64::NAN;
            for phase in [Phase::Track, Phase::Stabilise] {
                let out = c.step(&nav(phase, 0.2), &i);
                assert!(finite(&out.command), "step {k}: {:?}", out.command);
            }
        }
    }
}
