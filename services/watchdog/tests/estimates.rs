//! A failed estimator is a failed sensor: an attitude that is non-finite, or stays invalid
//! while the IMU streams, and a non-finite pose are flagged (`estimate-invalid`) and get the
//! IMU fault's action (`on_imu_fault`: a safe stop by default), through the watchdog's API
//! with the samples of a real attitude filter.
#![allow(missing_docs)]

use pipebot_attitude::{MahonyConfig, MahonyFilter};
use pipebot_config::{Config, FailsafeAction};
use pipebot_msgs::{
    Attitude, Header, ImuSample, LinkState, LinkStats, MissionState, MissionStatus, PoseEstimate,
    RangeSample, SAFETY_FLAG_ESTIMATE_INVALID, SAFETY_FLAG_IMU_FAULT, SafetyMode, SafetyReason,
    SafetyState, WheelState,
};
use pipebot_watchdog::Watchdog;

const MS: u64 = 1_000_000;
const IMU_NS: u64 = 5 * MS; // 200 Hz
const STEP_NS: u64 = 20 * MS; // the watchdog's 50 Hz

/// A watchdog past its grace, the link up, no components watched, mission 1 travelling.
fn watchdog(on_imu_fault: FailsafeAction) -> (Watchdog, Config) {
    let mut c = Config::default();
    c.watchdog.components.clear();
    c.watchdog.on_imu_fault = on_imu_fault;
    let mut w = Watchdog::new(&c);
    w.on_link(&LinkStats {
        state: LinkState::Up.into(),
        ..LinkStats::default()
    });
    w.skip_grace(0);
    w.on_mission(&MissionStatus {
        mission_id: 1,
        state: MissionState::Travelling.into(),
        ..MissionStatus::default()
    });
    (w, c)
}

/// A level robot at rest, with a little sensor noise.
fn imu(t: u64) -> ImuSample {
    let k = t / IMU_NS;
    let n = |i: u64| ((k.wrapping_mul(2_654_435_761) + i * 97) % 1000) as f32 * 1e-5 - 5e-3;
    ImuSample {
        header: Header {
            stamp_ns: t,
            ..Header::default()
        },
        accel_m_s2: [0.05 + 10.0 * n(1), 10.0 * n(2), 9.806_65 + 10.0 * n(3)],
        gyro_rad_s: [n(4), n(5), n(6)],
        ..ImuSample::default()
    }
}

fn pose(t: u64, arc_length_m: f64) -> PoseEstimate {
    PoseEstimate {
        header: Header {
            stamp_ns: t,
            ..Header::default()
        },
        arc_length_m,
        std_m: 0.01,
        distance_to_next_m: 3.0,
        converged: 1,
        ..PoseEstimate::default()
    }
}

/// Runs `seconds` from t = 0: every 5 ms the IMU sample and `filter`'s estimate of it
/// (`spoil` may change what is published), the wheels and the range; every 20 ms the pose
/// (`pose_at`) and a watchdog step. Returns each step's time and safety sample.
fn run(
    w: &mut Watchdog,
    filter: &mut MahonyFilter,
    seconds: f64,
    spoil: impl Fn(u64, &mut Attitude),
    pose_at: impl Fn(u64) -> PoseEstimate,
) -> Vec<(u64, SafetyState)> {
    let end = (seconds * 1e9) as u64;
    let mut out = Vec::new();
    let mut t = IMU_NS;
    while t <= end {
        let s = imu(t);
        w.on_imu(&s);
        let mut a = filter.update(&s);
        spoil(t, &mut a);
        w.on_attitude(&a);
        let mut wh = WheelState::default();
        wh.header.stamp_ns = t;
        w.on_wheels(&wh);
        let mut r = RangeSample::default();
        r.header.stamp_ns = t;
        w.on_range(&r);
        if t.is_multiple_of(STEP_NS) {
            w.on_pose(&pose_at(t));
            out.push((t, w.step(t)));
        }
        t += IMU_NS;
    }
    out
}

fn first(out: &[(u64, SafetyState)], mode: SafetyMode) -> Option<&(u64, SafetyState)> {
    out.iter().find(|(_, s)| s.mode.get() == Some(mode))
}

#[test]
fn a_sound_filter_keeps_the_robot_armed() {
    let (mut w, _) = watchdog(FailsafeAction::SafeStop);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let out = run(&mut w, &mut f, 5.0, |_, _| {}, |t| pose(t, 1.0));
    // Aligning for the first 0.5 s is normal: never a fault.
    for (t, s) in &out {
        assert_eq!(
            s.mode.get(),
            Some(SafetyMode::Normal),
            "{} ms: {s:?}",
            t / MS
        );
        assert_eq!(s.armed, 1);
        assert_eq!(s.flags & SAFETY_FLAG_ESTIMATE_INVALID, 0);
    }
}

#[test]
fn a_filter_that_never_becomes_valid_is_a_failed_sensor() {
    // `attitude.kp = 1e308`: before, the filter published NaN with valid = 1 and the
    // watchdog, which did not read the attitude, stayed Normal and armed while the controller
    // braked on the NaN: the robot sat idle, nothing flagged. Now the filter re-initialises
    // and never becomes valid, and the watchdog stops the robot safely, as for a failed IMU.
    let (mut w, _) = watchdog(FailsafeAction::SafeStop);
    let limit = w.attitude_invalid_limit_s();
    assert!((limit - 1.2).abs() < 1e-9, "{limit}");
    let mut f = MahonyFilter::new(MahonyConfig {
        kp: 1e308,
        ..MahonyConfig::default()
    });
    let out = run(&mut w, &mut f, 3.0, |_, _| {}, |t| pose(t, 1.0));
    let (at, s) = first(&out, SafetyMode::SafeStop).expect("a safe stop");
    // The estimate is invalid from the first sample: the stop comes at the limit, within a
    // watchdog period.
    let at_s = *at as f64 * 1e-9;
    assert!(
        at_s >= limit && at_s <= limit + 0.05,
        "safe stop at {at_s} s, limit {limit} s"
    );
    assert_eq!(s.reason, SafetyReason::EstimateInvalid as u16);
    assert_ne!(s.flags & SAFETY_FLAG_ESTIMATE_INVALID, 0);
    assert_eq!(s.flags & SAFETY_FLAG_IMU_FAULT, 0, "the IMU itself is fine");
    assert_eq!((s.armed, s.alarm), (0, 1));
    assert!(
        s.detail.as_str().contains("attitude invalid"),
        "{}",
        s.detail.as_str()
    );
    assert!(f.stats().non_finite_state > 0);
    // Latched, as any safe stop.
    assert!(
        out.iter()
            .skip_while(|(t, _)| t < at)
            .all(|(_, s)| s.armed == 0)
    );
}

#[test]
fn non_finite_attitude_samples_trip_like_a_frozen_imu_and_a_pause_clears() {
    // A publisher that sends NaN (a broken or foreign filter): flagged after imu_fault_s, the
    // IMU fault's action; with "pause" it clears by itself once the samples are finite again.
    let (mut w, c) = watchdog(FailsafeAction::Pause);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let (from, to) = (2000 * MS, 3000 * MS);
    let out = run(
        &mut w,
        &mut f,
        5.0,
        |t, a| {
            if (from..to).contains(&t) {
                a.q_wxyz[0] = f64::NAN;
                a.psi_rad = f64::INFINITY;
            }
        },
        |t| pose(t, 1.0),
    );
    let (at, s) = first(&out, SafetyMode::Fault).expect("a fault");
    let held = (*at - from) as f64 * 1e-9;
    assert!(
        held >= c.watchdog.imu_fault_s && held <= c.watchdog.imu_fault_s + 0.03,
        "fault {held} s after the first NaN"
    );
    assert_eq!(s.reason, SafetyReason::EstimateInvalid as u16);
    assert_eq!(s.detail.as_str(), "attitude non-finite");
    assert_eq!(s.armed, 0);
    assert_eq!(w.stats().non_finite_attitudes, (to - from) / IMU_NS);
    // Before the NaN: normal; after it: normal and armed again.
    assert!(
        out.iter()
            .filter(|(t, _)| *t < from + 200 * MS)
            .all(|(_, s)| s.armed == 1)
    );
    let (_, last) = out.last().unwrap();
    assert_eq!(last.mode.get(), Some(SafetyMode::Normal));
    assert_eq!(last.armed, 1);
}

#[test]
fn a_non_finite_pose_is_flagged_not_used_and_acted_on() {
    let (mut w, c) = watchdog(FailsafeAction::SafeStop);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let from = 2000 * MS;
    let out = run(
        &mut w,
        &mut f,
        3.0,
        |_, _| {},
        |t| {
            if t >= from {
                pose(t, f64::NAN)
            } else {
                pose(t, 1.5)
            }
        },
    );
    let (at, s) = first(&out, SafetyMode::SafeStop).expect("a safe stop");
    let held = (*at - from) as f64 * 1e-9;
    assert!(
        held >= c.watchdog.imu_fault_s && held <= c.watchdog.imu_fault_s + 0.03,
        "{held} s"
    );
    assert_eq!(s.reason, SafetyReason::EstimateInvalid as u16);
    assert_eq!(s.detail.as_str(), "pose non-finite");
    // The position reported is the last finite pose, not NaN.
    assert_eq!(s.position_m, 1.5);
    assert!(w.stats().non_finite_poses >= 10);
}

#[test]
fn a_non_finite_stabiliser_error_counts_as_beyond_the_attitude_limit() {
    // NaN compares false with the limit: a controller reporting NaN errors (a NaN attitude
    // that got through) never tripped the attitude failsafe.
    let (mut w, c) = watchdog(FailsafeAction::SafeStop);
    let mut t = 0;
    let mut stopped = None;
    while t < 2000 * MS && stopped.is_none() {
        t += STEP_NS;
        let mut i = imu(t);
        i.header.stamp_ns = t;
        w.on_imu(&i);
        let mut wh = WheelState::default();
        wh.header.stamp_ns = t;
        w.on_wheels(&wh);
        let mut r = RangeSample::default();
        r.header.stamp_ns = t;
        w.on_range(&r);
        let mut s = pipebot_msgs::ControllerStatus {
            phase: pipebot_msgs::Phase::Track.into(),
            ..pipebot_msgs::ControllerStatus::default()
        };
        s.header.stamp_ns = t;
        if t >= 1000 * MS {
            s.phi_err_rad = f32::NAN;
        }
        w.on_controller_status(&s);
        let st = w.step(t);
        if st.mode.get() == Some(SafetyMode::SafeStop) {
            stopped = Some((t, st));
        }
    }
    let (at, s) = stopped.expect("a safe stop");
    let held = (at - 1000 * MS) as f64 * 1e-9;
    assert!(
        held >= c.watchdog.attitude_time_s && held <= c.watchdog.attitude_time_s + 0.03,
        "{held} s"
    );
    assert_eq!(s.reason, SafetyReason::Attitude as u16);
}
