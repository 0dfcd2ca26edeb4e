//! No NaN or infinity enters the attitude filter's state, and none is ever published as a
//! valid estimate: non-finite or physically impossible samples are published invalid and
//! counted, a state gone non-finite (a huge gain) is counted and re-initialised from the next
//! finite sample, and non-finite settings are refused.
#![allow(missing_docs)]

use nalgebra::UnitQuaternion;
use pipebot_attitude::{MahonyConfig, MahonyFilter, attitude_is_finite};
use pipebot_msgs::{Attitude, Header, ImuSample};

const DT_NS: u64 = 5_000_000; // 200 Hz
const G: f32 = 9.806_65;

fn sample(stamp_ns: u64, accel: [f32; 3], gyro: [f32; 3]) -> ImuSample {
    ImuSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        accel_m_s2: accel,
        gyro_rad_s: gyro,
        ..ImuSample::default()
    }
}

/// A level robot at rest with a little deterministic sensor noise (the stationary detector
/// and the correction both see a non-zero error, as on the real sensor).
fn at_rest(k: u64) -> ([f32; 3], [f32; 3]) {
    let n = |i: u64| {
        ((k.wrapping_mul(2_654_435_761).wrapping_add(i * 97) % 1000) as f32 - 500.0) * 1e-5
    };
    (
        [0.05 + 10.0 * n(1), -0.03 + 10.0 * n(2), G + 10.0 * n(3)],
        [n(4), n(5), n(6)],
    )
}

/// Never NaN or infinite and valid at once; and in practice never non-finite at all.
fn check(a: &Attitude, what: &str) {
    assert!(
        attitude_is_finite(a),
        "{what}: a non-finite estimate was produced: {a:?}"
    );
}

#[test]
fn non_finite_and_impossible_samples_are_published_invalid_and_counted() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let mut t = 1_000_000_000;
    for k in 0..300 {
        let (a, w) = at_rest(k);
        check(&f.update(&sample(t, a, w)), "aligning");
        t += DT_NS;
    }
    assert!(f.is_valid(), "aligned and converged at rest");
    let good = *f.last();

    let (a, w) = at_rest(0);
    let bad: [(&str, [f32; 3], [f32; 3], bool); 8] = [
        ("NaN gyro", a, [f32::NAN, 0.0, 0.0], true),
        ("+inf accel", [0.0, 0.0, f32::INFINITY], w, true),
        ("-inf gyro", a, [0.0, f32::NEG_INFINITY, 0.0], true),
        // 1e308 does not fit an f32: on the bus it is +inf.
        ("1e308 accel", [1e308f64 as f32, 0.0, G], w, true),
        ("NaN accel", [f32::NAN; 3], w, true),
        // Finite but beyond any IMU: 3.4e38 rad/s, 1e30 m/s².
        ("f32::MAX gyro", a, [0.0, 0.0, f32::MAX], false),
        ("1e30 accel", [1e30, 0.0, G], w, false),
        ("-f32::MAX accel", [0.0, -f32::MAX, 0.0], w, false),
    ];
    let (mut non_finite, mut out_of_range) = (0, 0);
    for (what, a, w, nf) in bad {
        let out = f.update(&sample(t, a, w));
        t += DT_NS;
        check(&out, what);
        assert_eq!(out.valid, 0, "{what}: published valid");
        assert_eq!(
            out.header.stamp_ns,
            t - DT_NS,
            "{what}: stamped as the sample"
        );
        if nf {
            non_finite += 1;
        } else {
            out_of_range += 1;
        }
        assert_eq!(f.stats().non_finite, non_finite, "{what}");
        assert_eq!(f.stats().out_of_range, out_of_range, "{what}");
        // The state was never touched: still the estimate before the bad samples.
        assert_eq!(out.q_wxyz, good.q_wxyz, "{what}");
    }
    assert_eq!(f.stats().non_finite_state, 0);
    // The next finite sample carries on from the untouched state: valid at once.
    let (a, w) = at_rest(7);
    let out = f.update(&sample(t, a, w));
    check(&out, "after");
    assert_eq!(out.valid, 1);
    assert!((out.phi_rad - good.phi_rad).abs() < 1e-3);
}

#[test]
fn a_huge_gain_never_publishes_a_non_finite_or_valid_garbage_estimate() {
    // `attitude.kp = 1e308` made the correction's rotation vector overflow: a NaN
    // quaternion published with valid = 1, for ever. The configuration will bound the key;
    // the filter must hold whatever gain it is built with.
    for (kp, ki) in [
        (1e308, 0.02),
        (f64::INFINITY, 0.02),
        (f64::NAN, 0.02),
        (1e308, f64::INFINITY),
    ] {
        let cfg = MahonyConfig {
            kp,
            ki,
            ..MahonyConfig::default()
        };
        let mut f = MahonyFilter::new(cfg);
        let mut t = 1_000_000_000;
        for k in 0..2000 {
            let (a, w) = at_rest(k);
            let out = f.update(&sample(t, a, w));
            t += DT_NS;
            check(&out, &format!("kp {kp}, ki {ki}, sample {k}"));
            let q = f.orientation();
            assert!(
                q.coords.iter().all(|v| v.is_finite()),
                "kp {kp}, ki {ki}, sample {k}: the state carries {q:?}"
            );
        }
        let st = f.stats();
        assert!(
            st.non_finite_state >= 2,
            "kp {kp}, ki {ki}: the state went non-finite {} times in 10 s: each time the \
             filter re-aligned from the next finite samples and failed again",
            st.non_finite_state
        );
        // Re-initialised, not stuck: it re-aligned between the failures (an alignment takes
        // 100 samples, so at most one failure per 100 samples).
        assert_eq!(st.reinitialisations, st.non_finite_state, "{st:?}");
        assert!(st.non_finite_state <= 2000 / 100, "{st:?}");
    }
}

#[test]
fn non_finite_settings_are_refused_and_counted() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let mut t = 1_000_000_000;
    for k in 0..300 {
        let (a, w) = at_rest(k);
        f.update(&sample(t, a, w));
        t += DT_NS;
    }
    let before = *f.last();
    f.set_pipe_frame(f64::NAN, 0.0);
    f.set_pipe_frame(0.0, f64::INFINITY);
    f.turn_pipe_frame(&UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
        f64::NAN,
        0.0,
        0.0,
        0.0,
    )));
    // An infinite odometry hint turned â = a / ‖a‖ into inf / inf = NaN.
    f.set_linear_accel_hint([f64::INFINITY, 0.0, 0.0]);
    f.set_linear_accel_hint([0.0, f64::NAN, 0.0]);
    assert_eq!(f.stats().refused_settings, 5);
    assert_eq!(f.pipe_inclination_rad(), 0.0);
    for k in 0..400 {
        let (a, w) = at_rest(k);
        let out = f.update(&sample(t, a, w));
        t += DT_NS;
        check(&out, "after refused settings");
        assert_eq!(out.valid, 1);
    }
    assert!((f.last().phi_rad - before.phi_rad).abs() < 1e-3);
    assert_eq!(f.stats().non_finite_state, 0);
}
