//! Unit tests on synthetic IMU data from known trajectories.

use super::*;
use core::f64::consts::PI;

const DT_NS: u64 = 5_000_000; // 200 Hz
const G: f64 = STANDARD_GRAVITY;

/// The simulator's generator (SplitMix64, Box–Muller normals).
type Rng = pipebot_core::SplitMix64;

fn sample(stamp_ns: u64, a: Vector3<f64>, w: Vector3<f64>) -> ImuSample {
    ImuSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        accel_m_s2: [a.x as f32, a.y as f32, a.z as f32],
        gyro_rad_s: [w.x as f32, w.y as f32, w.z as f32],
        ..ImuSample::default()
    }
}

/// Specific force at rest for the orientation `q` (robot → navigation).
fn gravity_in_body(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    q.inverse_transform_vector(&Vector3::new(0.0, 0.0, G))
}

fn zyx(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll)
}

/// Feeds `n` rest samples at orientation `q` with gyro `bias`; returns the next stamp.
fn rest(f: &mut MahonyFilter, t: u64, n: u32, q: &UnitQuaternion<f64>, bias: Vector3<f64>) -> u64 {
    let a = gravity_in_body(q);
    let mut t = t;
    for _ in 0..n {
        f.update(&sample(t, a, bias));
        t += DT_NS;
    }
    t
}

/// Rotates at the constant body rate `w` for `seconds` with consistent (noise-free) accel,
/// starting from the true orientation `q`; returns (next stamp, final true orientation).
fn rotate(
    f: &mut MahonyFilter,
    t: u64,
    q: UnitQuaternion<f64>,
    w: Vector3<f64>,
    seconds: f64,
) -> (u64, UnitQuaternion<f64>) {
    let dt = DT_NS as f64 * 1e-9;
    let steps = (seconds / dt).round() as u32;
    let dq = UnitQuaternion::from_scaled_axis(w * dt);
    let (mut t, mut q) = (t, q);
    for _ in 0..steps {
        q *= dq; // true orientation at the stamp of this sample
        f.update(&sample(t, gravity_in_body(&q), w));
        t += DT_NS;
    }
    (t, q)
}

fn deg(x: f64) -> f64 {
    x.to_degrees()
}

#[test]
fn euler_decomposition_round_trips() {
    for &(r, p, y) in &[(0.3, -0.4, 1.2), (-1.0, 0.7, -2.5), (0.0, 0.0, 0.0)] {
        let (r2, p2, y2) = euler_zyx(&zyx(r, p, y));
        assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (y - y2).abs() < 1e-12);
        let q = UnitQuaternion::from_euler_angles(r, p, y);
        assert!(q.angle_to(&zyx(r, p, y)) < 1e-12);
    }
}

#[test]
fn static_alignment_on_a_tilted_sensor() {
    let (roll, pitch) = (20f64.to_radians(), -15f64.to_radians());
    let q = zyx(roll, pitch, 0.0);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let t = rest(&mut f, 1, 99, &q, Vector3::zeros());
    assert!(!f.is_aligned());
    assert_eq!(f.last().valid, 0);
    rest(&mut f, t, 20, &q, Vector3::zeros());
    let att = *f.last();
    assert!(f.is_aligned());
    assert_eq!(att.valid, 1);
    assert!(
        (deg(att.roll_rad) - 20.0).abs() < 0.01,
        "roll {}",
        deg(att.roll_rad)
    );
    assert!(
        (deg(att.phi_rad) + 15.0).abs() < 0.01,
        "phi {}",
        deg(att.phi_rad)
    );
    assert!(att.psi_rad.abs() < 1e-4);
    // Nose up (accel x positive: gravity component along +x) is a negative φ.
    let a = gravity_in_body(&q);
    assert!(a.x > 0.0);
}

#[test]
fn alignment_restarts_while_moving() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let q = UnitQuaternion::identity();
    let mut t = rest(&mut f, 1, 60, &q, Vector3::zeros());
    // A bump: ‖a‖ far from g (1.2 m/s², beyond the rest tolerance).
    f.update(&sample(t, Vector3::new(5.0, 0.0, G), Vector3::zeros()));
    t += DT_NS;
    rest(&mut f, t, 60, &q, Vector3::zeros());
    assert!(
        !f.is_aligned(),
        "the 100-sample average must restart after the bump"
    );
}

#[test]
fn constant_pitch_rate_integrates_to_the_right_angle() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let q0 = UnitQuaternion::identity();
    let t = rest(&mut f, 1, 120, &q0, Vector3::zeros());
    let (_, _) = rotate(&mut f, t, q0, Vector3::new(0.0, 0.5, 0.0), 1.0);
    let att = f.last();
    assert!((att.phi_rad - 0.5).abs() < 1e-3, "phi {}", att.phi_rad);
    assert!(att.psi_rad.abs() < 1e-6 && att.roll_rad.abs() < 1e-6);
    assert!((att.phi_rate_rad_s - 0.5).abs() < 1e-4);
}

#[test]
fn constant_yaw_rate_integrates_to_the_right_angle_without_accel_help() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let q0 = UnitQuaternion::identity();
    let t = rest(&mut f, 1, 120, &q0, Vector3::zeros());
    rotate(&mut f, t, q0, Vector3::new(0.0, 0.0, 0.5), 1.0);
    let att = f.last();
    assert!((att.psi_rad - 0.5).abs() < 1e-4, "psi {}", att.psi_rad);
    assert!((att.psi_rate_rad_s - 0.5).abs() < 1e-4);
    assert!(att.phi_rad.abs() < 1e-6);
}

#[test]
fn gyro_bias_converges_at_rest_and_tracks_a_change() {
    let bias = Vector3::new(0.010, -0.008, 0.012);
    let mut rng = Rng::new(7);
    // The learning law with a fast low-pass (the default, 300 s, is too slow to see a step in
    // a unit test; `a_slow_true_rotation_at_rest_is_not_learnt_as_bias` is why).
    let mut f = MahonyFilter::new(MahonyConfig {
        bias_tau_s: 1.0,
        ..MahonyConfig::default()
    });
    let q = zyx(0.05, -0.1, 0.0);
    let a0 = gravity_in_body(&q);
    let mut t = 1;
    let mut run = |f: &mut MahonyFilter, t: &mut u64, n: u32, b: Vector3<f64>| {
        for _ in 0..n {
            let na = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.02;
            let nw = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.002;
            f.update(&sample(*t, a0 + na, b + nw));
            *t += DT_NS;
        }
    };
    run(&mut f, &mut t, 400, bias);
    let err = (f.gyro_bias() - bias).norm();
    assert!(err < 5e-4, "bias error {err}");
    assert_eq!(f.last().stationary, 1);
    // The bias steps by 0.005 rad/s on z (about gravity: the integral term cannot see it).
    let bias2 = bias + Vector3::new(0.0, 0.0, 0.005);
    run(&mut f, &mut t, 1600, bias2);
    let err = (f.gyro_bias() - bias2).norm();
    assert!(err < 5e-4, "bias error after the step {err}");
    // Heading barely drifts at rest thanks to the estimate (uncorrected: 0.012 rad/s × 10 s).
    let psi = f.last().psi_rad;
    assert!(deg(psi).abs() < 0.5, "heading drift {}°", deg(psi));
    let b = f.last().gyro_bias_rad_s;
    assert!((f64::from(b[2]) - bias2.z).abs() < 5e-4);
}

#[test]
fn moving_is_not_stationary() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let q0 = UnitQuaternion::identity();
    let t = rest(&mut f, 1, 200, &q0, Vector3::zeros());
    assert!(f.is_stationary());
    rotate(&mut f, t, q0, Vector3::new(0.0, 0.0, 0.2), 0.5);
    assert!(!f.is_stationary());
    assert!(
        f.gyro_bias().norm() < 1e-6,
        "the rotation must not leak into the bias"
    );
}

/// A smooth φ/ψ/roll trajectory with gyro noise and bias, accel noise and the robot's
/// forward acceleration; after convergence the error stays under 1°.
/// Returns the largest φ/ψ/roll error after 3 s, degrees.
fn run_trajectory(lin_accel: f64, hint_fraction: f64) -> f64 {
    let bias = Vector3::new(0.006, -0.009, 0.004); // ≈ 0.5 °/s
    let mut rng = Rng::new(42);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let dt = DT_NS as f64 * 1e-9;
    let traj = |t: f64| -> (f64, f64, f64, f64, f64, f64) {
        let m = if t < 1.0 { 0.0 } else { 1.0 };
        let w1 = 2.0 * PI * 0.5;
        let w2 = 2.0 * PI * 0.3;
        let w3 = 2.0 * PI * 0.2;
        let tt = t - 1.0;
        (
            m * 0.05 * (w3 * tt).sin(),
            m * 0.05 * w3 * (w3 * tt).cos(),
            m * 0.3 * (w1 * tt).sin(),
            m * 0.3 * w1 * (w1 * tt).cos(),
            m * 0.25 * (w2 * tt).sin(),
            m * 0.25 * w2 * (w2 * tt).cos(),
        )
    };
    let mut max_err: f64 = 0.0;
    let mut max_rate_err: f64 = 0.0;
    let mut t_ns: u64 = 1_000;
    for k in 0..(12.0 / dt) as u32 {
        // Stamp jitter of ±0.2 ms.
        let jitter = ((rng.unit() - 0.5) * 4e5) as i64;
        let stamp = (t_ns as i64 + jitter) as u64;
        let t = stamp as f64 * 1e-9;
        let (r, rd, p, pd, y, yd) = traj(t);
        let q = zyx(r, p, y);
        let w = Vector3::new(
            rd - p.sin() * yd,
            r.cos() * pd + r.sin() * p.cos() * yd,
            -r.sin() * pd + r.cos() * p.cos() * yd,
        );
        // Forward acceleration pulses along the robot's x (0.3 m/s²).
        // Speeding up for 1 s, cruising 1 s, slowing down for 1 s, cruising 1 s.
        let lin = match (t as u32) % 4 {
            1 => lin_accel,
            3 => -lin_accel,
            _ => 0.0,
        };
        f.set_linear_accel_hint([lin * hint_fraction, 0.0, 0.0]);
        let a = gravity_in_body(&q)
            + Vector3::new(lin, 0.0, 0.0)
            + Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.018;
        let wm = w + bias + Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.0012;
        let att = f.update(&sample(stamp, a, wm));
        if std::env::var_os("ATT_TRACE").is_some() && k % 20 == 0 {
            eprintln!(
                "{t:.2} phi {:.3} psi {:.3} roll {:.3}",
                deg(att.phi_rad - p),
                deg(att.psi_rad - y),
                deg(att.roll_rad - r)
            );
        }
        if k as f64 * dt > 3.0 {
            assert_eq!(att.valid, 1);
            let e = deg(att.phi_rad - p)
                .abs()
                .max(deg(att.psi_rad - y).abs())
                .max(deg(att.roll_rad - r).abs());
            max_err = max_err.max(e);
            max_rate_err = max_rate_err
                .max((att.phi_rate_rad_s - pd).abs())
                .max((att.psi_rate_rad_s - yd).abs());
        }
        t_ns += DT_NS;
    }
    assert!(max_rate_err < 0.02, "max rate error {max_rate_err} rad/s");
    assert_eq!(f.stats().dt_rejected, 0);
    max_err
}

#[test]
fn trajectory_with_noise_and_bias_tracks_within_a_degree() {
    // Phase-2-like speed changes of 0.15 m/s² (0.35 m/s reached in ~2 s).
    let e = run_trajectory(0.15, 0.0);
    assert!(e < 1.0, "max error {e}°");
}

#[test]
fn strong_forward_acceleration_needs_the_odometry_hint() {
    let without = run_trajectory(0.3, 0.0);
    assert!(
        without > 1.0,
        "0.3 m/s² unaided should exceed 1°: {without}°"
    );
    // The hint from odometry, 10 % off, brings it back under 1°.
    let with = run_trajectory(0.3, 0.9);
    assert!(with < 1.0, "with the hint {with}°");
}

#[test]
fn bad_time_stamps_are_counted_and_not_integrated() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let q0 = UnitQuaternion::identity();
    let t = rest(&mut f, 1_000_000_000, 120, &q0, Vector3::zeros());
    let a = gravity_in_body(&q0);
    let spin = Vector3::new(0.0, 0.0, 1.0);
    let before = *f.last();
    // Duplicate and out-of-order stamps: refused, estimate unchanged.
    let r1 = f.update(&sample(t - DT_NS, a, spin));
    let r2 = f.update(&sample(t - 3 * DT_NS, a, spin));
    assert_eq!(r1, before);
    assert_eq!(r2, before);
    assert_eq!(f.stats().dt_rejected, 2);
    // A 100 ms gap: counted, not integrated (1 rad/s over 0.1 s would be 5.7°).
    f.update(&sample(t + 100_000_000, a, spin));
    assert_eq!(f.stats().gaps, 1);
    assert!(f.last().psi_rad.abs() < 1e-9);
    assert_eq!(f.last().valid, 1);
    // The next regular sample integrates one 5 ms step.
    f.update(&sample(t + 105_000_000, a, spin));
    assert!(
        (f.last().psi_rad - 0.005).abs() < 1e-6,
        "{}",
        f.last().psi_rad
    );
    // Non-finite input is refused.
    f.update(&sample(
        t + 110_000_000,
        Vector3::new(f64::NAN, 0.0, G),
        spin,
    ));
    assert_eq!(f.stats().non_finite, 1);
    // A 2 s gap restarts the alignment.
    f.update(&sample(t + 2_200_000_000, a, Vector3::zeros()));
    assert_eq!(f.stats().realignments, 1);
    assert_eq!(f.last().valid, 0);
    rest(&mut f, t + 2_205_000_000, 120, &q0, Vector3::zeros());
    assert_eq!(f.last().valid, 1);
}

#[test]
fn level_robot_in_an_inclined_pipe_reads_zero_phi() {
    let incl = 10f64.to_radians();
    // Level in the pipe = nose up by 10° in the world: Ry(−10°).
    let q = zyx(0.0, -incl, 0.0);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let t = rest(&mut f, 1, 150, &q, Vector3::zeros());
    assert!((deg(f.last().phi_rad) + 10.0).abs() < 0.01, "world pitch");
    f.set_pipe_frame(incl, 0.0);
    rest(&mut f, t, 5, &q, Vector3::zeros());
    let att = f.last();
    assert!(deg(att.phi_rad).abs() < 0.01, "phi {}", deg(att.phi_rad));
    assert!(att.psi_rad.abs() < 1e-4 && att.roll_rad.abs() < 1e-4);
    // A further nose-down pitch of 3° relative to the pipe reads φ = +3°.
    let q2 = q * zyx(0.0, 3f64.to_radians(), 0.0);
    rest(&mut f, t + 100 * DT_NS, 2000, &q2, Vector3::zeros());
    assert!(
        (deg(f.last().phi_rad) - 3.0).abs() < 0.05,
        "{}",
        deg(f.last().phi_rad)
    );
}

#[test]
fn heading_rebase_zeroes_psi_and_keeps_the_inclination() {
    let incl = 10f64.to_radians();
    let q0 = zyx(0.0, -incl, 0.0);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    f.set_pipe_frame(incl, 0.0);
    let t = rest(&mut f, 1, 150, &q0, Vector3::zeros());
    // Turn by 0.5 rad about the world's vertical (a bend into a level-heading change).
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5);
    let q1 = turn * q0;
    let w_body = q0.inverse_transform_vector(&Vector3::new(0.0, 0.0, 0.5));
    let (t, q) = rotate(&mut f, t, q0, w_body, 1.0);
    assert!(q.angle_to(&q1) < 1e-9);
    // Turning about the world vertical in an inclined pipe frame is not a pure ψ.
    assert!(f.last().psi_rad > 0.4, "psi before {}", f.last().psi_rad);
    f.rebase_heading();
    assert!((f.pipe_heading_rad() - 0.5).abs() < 2e-3);
    let t = rest(&mut f, t, 1, &q1, Vector3::zeros());
    let att = f.last();
    assert!(att.psi_rad.abs() < 1e-6, "psi after {}", att.psi_rad);
    assert!(
        deg(att.phi_rad).abs() < 0.05,
        "phi after {}",
        deg(att.phi_rad)
    );
    // Then a −0.2 rad turn about the robot's z reads ψ = −0.2 relative to the new heading.
    rotate(&mut f, t, q1, Vector3::new(0.0, 0.0, -0.2), 1.0);
    assert!(
        (f.last().psi_rad + 0.2).abs() < 2e-3,
        "{}",
        f.last().psi_rad
    );
}

#[test]
fn from_config_follows_the_odr() {
    let mut c = pipebot_config::Config::default();
    c.imu.odr_hz = 400;
    let m = MahonyConfig::from_config(&c);
    assert_eq!(m.align_samples, 200);
    assert_eq!(m.stationary_samples, 80);
    assert_eq!(m.kp, MahonyConfig::default().kp);
}

#[test]
fn turning_the_pipe_frame_up_a_riser_keeps_phi_and_psi_small() {
    // Level, then a 90° bend up: a rotation of −90° about the robot's y (nose up).
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let q0 = UnitQuaternion::identity();
    let t = rest(&mut f, 1, 150, &q0, Vector3::zeros());
    let (t, q) = rotate(
        &mut f,
        t,
        q0,
        Vector3::new(0.0, -std::f64::consts::FRAC_PI_2, 0.0),
        1.0,
    );
    // Relative to the level frame the z-y-x pitch sits at its singularity.
    assert!(
        (deg(f.last().phi_rad) + 90.0).abs() < 0.5,
        "{}",
        deg(f.last().phi_rad)
    );
    let bend = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2);
    f.turn_pipe_frame(&bend);
    assert!((deg(f.pipe_inclination_rad()) - 90.0).abs() < 1e-6);
    // A further 2° nose-down relative to the riser (no gyro rate: the accelerometer pulls
    // the estimate over with τ = 1/kp = 1 s) reads φ = +2°, ψ ≈ 0.
    let q2 = q * zyx(0.0, 2f64.to_radians(), 0.0);
    rest(&mut f, t, 1500, &q2, Vector3::zeros());
    let att = f.last();
    assert!(
        (deg(att.phi_rad) - 2.0).abs() < 0.1,
        "phi {}",
        deg(att.phi_rad)
    );
    assert!(deg(att.psi_rad).abs() < 0.1, "psi {}", deg(att.psi_rad));
}

/// Driving at a steady speed the IMU reads what it reads at rest; a slow heading change of
/// the drive (0.01 rad/s, under the gyro tolerance of the rest detector) must stay heading,
/// not be learnt as gyro bias, once the wheels say they turn. Without the wheel reports the
/// IMU-only detector takes the robot for at rest and the yaw estimate stays near 0 while the
/// truth turns (the defect the wheel veto fixes: the estimate and the truth parted by 23° on
/// a simulated mission).
#[test]
fn a_slow_turn_while_the_wheels_turn_is_not_learnt_as_bias() {
    let bias = Vector3::new(0.002, -0.001, 0.004);
    let yaw_rate = 0.01;
    let run = |wheels: bool| {
        // A fast bias low-pass, under which the veto is what keeps the turn out of the bias.
        let mut f = MahonyFilter::new(MahonyConfig {
            bias_tau_s: 1.0,
            ..MahonyConfig::default()
        });
        let q0 = UnitQuaternion::identity();
        let mut t = rest(&mut f, 0, 400, &q0, bias);
        assert!(f.is_valid());
        let dt = DT_NS as f64 * 1e-9;
        let dq = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, yaw_rate) * dt);
        let mut q = q0;
        for _ in 0..(20.0 / dt) as u32 {
            if wheels {
                f.note_wheel_speeds(t, [4.0, 4.0, 4.0]);
            }
            q *= dq;
            let w = Vector3::new(0.0, 0.0, yaw_rate) + bias;
            f.update(&sample(t, gravity_in_body(&q), w));
            t += DT_NS;
        }
        let (_, _, yaw) = euler_zyx(&f.orientation());
        (yaw, f.gyro_bias())
    };
    let truth = yaw_rate * 20.0;
    let (yaw, b) = run(true);
    assert!((yaw - truth).abs() < 0.005, "yaw {yaw} against {truth}");
    assert!((b - bias).norm() < 1e-3, "bias {b} against {bias}");
    let (yaw_imu_only, _) = run(false);
    assert!(
        (yaw_imu_only - truth).abs() > 0.1,
        "without the wheels the turn is absorbed: yaw {yaw_imu_only} against {truth}"
    );
}

/// Wheel reports go stale: after `wheel_report_max_age_s` without one the IMU decides alone,
/// so a robot whose encoders fell silent still learns its bias at rest.
#[test]
fn a_stale_wheel_report_no_longer_vetoes_rest() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let q = UnitQuaternion::identity();
    let t = rest(&mut f, 0, 400, &q, Vector3::zeros());
    assert!(f.is_aligned() && f.is_stationary());
    f.note_wheel_speeds(t, [0.0, -5.0, 0.0]);
    let t = rest(&mut f, t, 45, &q, Vector3::zeros());
    assert!(
        !f.is_stationary(),
        "the wheels turned 0.22 s ago: not at rest"
    );
    rest(&mut f, t, 100, &q, Vector3::zeros());
    assert!(f.is_stationary(), "the report is stale: the IMU decides");
    f.note_wheel_speeds(t, [f64::NAN, 0.0, 0.0]);
    assert_eq!(f.stats().refused_settings, 1);
}

/// A robot held at a stop can still turn slowly (a disturbance torque the stabiliser only
/// counters if it sees it) with its wheels still, so nothing but the gyro tells the turn from
/// bias. With the default low-pass (`bias_tau_s` 300 s) a 0.0026 rad/s turn for 120 s — what
/// a lockstep mission's two-minute dwell showed: the plant's true ψ −17.6° against an estimate
/// of +0.35° with the old 1 s — is still seen as a turn; with 1 s it is absorbed.
#[test]
fn a_slow_true_rotation_at_rest_is_not_learnt_as_bias() {
    let bias = Vector3::new(0.002, -0.001, 0.004);
    let rate = 0.0026;
    let run = |tau: f64| {
        let mut f = MahonyFilter::new(MahonyConfig {
            bias_tau_s: tau,
            ..MahonyConfig::default()
        });
        let q0 = UnitQuaternion::identity();
        let mut t = rest(&mut f, 0, 400, &q0, bias);
        assert!(f.is_valid());
        let dt = DT_NS as f64 * 1e-9;
        let dq = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, rate) * dt);
        let mut q = q0;
        for _ in 0..(120.0 / dt) as u32 {
            q *= dq;
            f.update(&sample(
                t,
                gravity_in_body(&q),
                Vector3::new(0.0, 0.0, rate) + bias,
            ));
            t += DT_NS;
        }
        let (_, _, yaw) = euler_zyx(&f.orientation());
        yaw
    };
    let truth = rate * 120.0;
    let slow = run(MahonyConfig::default().bias_tau_s);
    // About r·t²/(2τ) is absorbed: 0.062 rad of the 0.312 (in a mission the stabiliser sees
    // the turn and stops it, so far less turn is there to absorb).
    assert!((slow - truth).abs() < 0.08, "yaw {slow} against {truth}");
    let fast = run(1.0);
    assert!(
        (fast - truth).abs() > 0.25,
        "a 1 s low-pass absorbs the turn: yaw {fast} against {truth}"
    );
}
