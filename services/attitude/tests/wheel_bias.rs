//! The gyro bias about y and z learnt from the wheels while the robot drives: a body turning
//! slowly in a straight pipe (a controller holding a heading it has wrong), with the gyro's
//! bias shifted after the alignment, its wheels rolling as the kinematics of the contacts
//! say (`uₖ = V − R (r cos βₖ − q sin βₖ)`).

use nalgebra::{UnitQuaternion, Vector3};
use pipebot_attitude::{
    MahonyConfig, MahonyFilter, STANDARD_GRAVITY, WheelBiasConfig, WheelGeometry,
};
use pipebot_msgs::{Header, ImuSample};

const IMU_DT_NS: u64 = 5_000_000; // 200 Hz
const WHEEL_DT_NS: u64 = 20_000_000; // 50 Hz
/// The wheel reports come 3 ms after an IMU sample, not on one.
const WHEEL_OFFSET_NS: u64 = 3_000_000;
/// The controller's arm angles: 0, 240°, 120° about x from +y toward +z.
const ANGLES: [f64; 3] = [
    0.0,
    4.0 * std::f64::consts::PI / 3.0,
    2.0 * std::f64::consts::PI / 3.0,
];
const GEOMETRY: WheelGeometry = WheelGeometry {
    contact_radius_m: 0.19,
    wheel_radius_m: 0.05,
    angles_rad: ANGLES,
};
/// The bias the alignment measures, rad/s.
const B0: Vector3<f64> = Vector3::new(0.004, -0.006, 0.009);
/// What it became after the alignment (a temperature change), rad/s.
const SHIFT: Vector3<f64> = Vector3::new(0.0, 0.0003, -0.0004);

fn sample(stamp_ns: u64, q: &UnitQuaternion<f64>, w: Vector3<f64>) -> ImuSample {
    let a = q.inverse_transform_vector(&Vector3::new(0.0, 0.0, STANDARD_GRAVITY));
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

/// How a drive goes: the true body rates (rad/s, robot frame) and the axis speed (m/s).
#[derive(Clone, Copy)]
struct Drive {
    rate: Vector3<f64>,
    speed_m_s: f64,
    /// A wheel whose encoder stopped counting.
    dead_wheel: Option<usize>,
    /// Flip the sign of the turn in the wheels' kinematics (what a sign error would read).
    wheel_sign: f64,
}

const DRIVE: Drive = Drive {
    rate: Vector3::new(0.0, -0.0004, 0.0005),
    speed_m_s: 0.1,
    dead_wheel: None,
    wheel_sign: 1.0,
};

/// Aligns at rest, then drives for `seconds`; returns the filter and the true orientation.
fn run(
    geometry: Option<WheelGeometry>,
    drive: Drive,
    seconds: f64,
) -> (MahonyFilter, UnitQuaternion<f64>) {
    run_with(MahonyConfig::default(), geometry, drive, seconds)
}

fn run_with(
    config: MahonyConfig,
    geometry: Option<WheelGeometry>,
    drive: Drive,
    seconds: f64,
) -> (MahonyFilter, UnitQuaternion<f64>) {
    let mut f = MahonyFilter::new(config);
    f.set_wheel_geometry(geometry);
    let mut q = UnitQuaternion::identity();
    let mut t = 0;
    for _ in 0..200 {
        f.update(&sample(t, &q, B0));
        t += IMU_DT_NS;
    }
    assert!(f.is_aligned());
    let dt = IMU_DT_NS as f64 * 1e-9;
    let mut angles = [0.0; 3];
    let mut next_wheel = t + WHEEL_OFFSET_NS;
    let mut last_wheel = t;
    let end = t + (seconds * 1e9) as u64;
    while t < end {
        // The wheel reports that fall before this sample, with the contacts' travel since the
        // last one at the true rates.
        while next_wheel <= t {
            let span = (next_wheel - last_wheel) as f64 * 1e-9;
            for (k, a) in angles.iter_mut().enumerate() {
                if drive.dead_wheel == Some(k) {
                    continue;
                }
                let (sb, cb) = ANGLES[k].sin_cos();
                let u = drive.speed_m_s
                    - drive.wheel_sign
                        * GEOMETRY.contact_radius_m
                        * (drive.rate.z * cb - drive.rate.y * sb);
                *a += u * span / GEOMETRY.wheel_radius_m;
            }
            f.note_wheel_speeds(next_wheel, [drive.speed_m_s / GEOMETRY.wheel_radius_m; 3]);
            f.note_wheel_angles(next_wheel, angles);
            last_wheel = next_wheel;
            next_wheel += WHEEL_DT_NS;
        }
        q *= UnitQuaternion::from_scaled_axis(drive.rate * dt);
        f.update(&sample(t, &q, drive.rate + B0 + SHIFT));
        t += IMU_DT_NS;
    }
    (f, q)
}

/// The shift left in the bias about y and z, as a fraction of the shift.
fn left(f: &MahonyFilter) -> (f64, f64) {
    let b = f.gyro_bias() - B0;
    ((SHIFT.y - b.y) / SHIFT.y, (SHIFT.z - b.z) / SHIFT.z)
}

#[test]
fn driving_learns_the_bias_about_y_and_z_from_the_wheels() {
    let (f, _) = run(Some(GEOMETRY), DRIVE, 400.0);
    let (y, z) = left(&f);
    let s = f.wheel_bias_stats();
    // 400 s of driving at τ = 100 s: e⁻⁴ ≈ 2 % of the shift is left.
    assert!(
        y.abs() < 0.05 && z.abs() < 0.05,
        "left of the shift: y {y:.3}, z {z:.3}; {s:?}"
    );
    assert!(s.accepted >= 190, "{s:?}");
    // Roll is not the wheels' to see.
    assert!((f.gyro_bias().x - B0.x).abs() < 1e-9);
}

#[test]
fn without_the_wheels_the_shift_stays_and_turns_the_heading() {
    let (f, q) = run(None, DRIVE, 400.0);
    let (y, z) = left(&f);
    assert!(y > 0.99 && z > 0.99, "y {y:.3}, z {z:.3}");
    assert_eq!(f.wheel_bias_stats().accepted, 0);
    // The heading drifts by the shift: 0.4 mrad/s for 400 s is 0.16 rad.
    let (_, _, yaw_est) = pipebot_attitude::euler_zyx(&f.orientation());
    let (_, _, yaw) = pipebot_attitude::euler_zyx(&q);
    assert!((yaw_est - yaw).abs() > 0.1, "{yaw_est} vs {yaw}");
    let (g, q) = run(Some(GEOMETRY), DRIVE, 400.0);
    let (_, _, yaw_est) = pipebot_attitude::euler_zyx(&g.orientation());
    let (_, _, yaw) = pipebot_attitude::euler_zyx(&q);
    // With them, only what the shift turned before it was learnt (τ × shift = 0.04 rad).
    assert!((yaw_est - yaw).abs() < 0.05, "{yaw_est} vs {yaw}");
}

#[test]
fn a_sign_error_in_the_wheels_turn_is_not_learnt_as_bias() {
    // The true turn (0.5 mrad/s about z) read with its sign flipped would put twice the turn
    // into the bias: the test of the kinematics' sign.
    let flipped = Drive {
        wheel_sign: -1.0,
        ..DRIVE
    };
    let (f, _) = run(Some(GEOMETRY), flipped, 400.0);
    let (y, z) = left(&f);
    assert!(y.abs() > 1.0 && z.abs() > 1.0, "y {y:.3}, z {z:.3}");
}

#[test]
fn standing_turning_and_a_dead_encoder_teach_nothing() {
    let still = Drive {
        speed_m_s: 0.0,
        rate: Vector3::zeros(),
        ..DRIVE
    };
    let (f, _) = run(Some(GEOMETRY), still, 60.0);
    let s = f.wheel_bias_stats();
    assert_eq!(s.accepted, 0, "{s:?}");
    assert!(s.too_slow >= 25, "{s:?}");

    // A bend: 0.1 rad/s about z.
    let bend = Drive {
        rate: Vector3::new(0.0, 0.0, 0.1),
        ..DRIVE
    };
    let (f, _) = run(Some(GEOMETRY), bend, 20.0);
    let s = f.wheel_bias_stats();
    assert_eq!(s.accepted, 0, "{s:?}");
    assert!(s.turning >= 8, "{s:?}");

    // Wheel 1's encoder silent: the two others alone read a turn of V·(2/3R) sin β… that the
    // gyro does not see.
    let dead = Drive {
        dead_wheel: Some(1),
        ..DRIVE
    };
    let (f, _) = run(Some(GEOMETRY), dead, 60.0);
    let s = f.wheel_bias_stats();
    assert_eq!(s.accepted, 0, "{s:?}");
    assert!(s.turning + s.disagreeing >= 25, "{s:?}");
    assert!((f.gyro_bias() - B0).norm() < 1e-6, "{}", f.gyro_bias() - B0);
}

#[test]
fn a_geometry_that_is_not_a_geometry_is_refused() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    f.set_wheel_geometry(Some(WheelGeometry {
        contact_radius_m: f64::NAN,
        ..GEOMETRY
    }));
    assert_eq!(f.wheel_geometry(), None);
    assert_eq!(f.stats().refused_settings, 1);
    f.set_wheel_geometry(Some(GEOMETRY));
    assert_eq!(f.wheel_geometry(), Some(GEOMETRY));
    // Off by configuration: a geometry, but nothing learnt.
    let off = MahonyConfig {
        wheel_bias: WheelBiasConfig {
            tau_s: 0.0,
            ..WheelBiasConfig::default()
        },
        ..MahonyConfig::default()
    };
    let (g, _) = run_with(off, Some(GEOMETRY), DRIVE, 60.0);
    assert_eq!(g.wheel_bias_stats(), Default::default());
    assert!((g.gyro_bias() - B0).norm() < 1e-6);
}
