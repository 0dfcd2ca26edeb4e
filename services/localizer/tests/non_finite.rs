//! No NaN or infinity enters the particle filter's state or its estimate: impossible odometry
//! is refused and counted, and a state gone non-finite (noise settings far out of range) is
//! counted and re-initialised — spread over the whole route, `Lost` — from the next input.
#![allow(missing_docs)]

mod common;

use pipebot_config::Config;
use pipebot_localizer::ParticleFilter;
use pipebot_msgs::{Header, LocalizerState, PoseEstimate, RangeSample, RangeStatus};

const DT_NS: u64 = 5_000_000;

fn filter(cfg: &pipebot_config::LocalizerConfig) -> ParticleFilter {
    ParticleFilter::new(common::default_route(), cfg, common::half_angle(), 4.0)
}

fn finite(p: &PoseEstimate) -> bool {
    [p.arc_length_m, p.std_m, p.speed_m_s, p.distance_to_next_m]
        .iter()
        .all(|v| v.is_finite())
        && p.ess_fraction.is_finite()
}

fn echo(stamp_ns: u64, range_m: f32) -> RangeSample {
    RangeSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        range_m,
        min_range_m: 0.02,
        max_range_m: 4.0,
        status: RangeStatus::Valid.into(),
        ..RangeSample::default()
    }
}

#[test]
fn impossible_odometry_is_refused_and_the_estimate_stays_finite() {
    // A wheel report 1e308 m on from the last (a corrupted count): the speed's low-pass went
    // to +inf, then inf − inf = NaN, and every later estimate carried a NaN speed. A step
    // longer than the whole route (13.4 m here) is no travel either.
    let cfg = Config::default().localizer;
    let mut f = filter(&cfg);
    let mut t = 1_000_000_000;
    for _ in 0..100 {
        f.predict(0.001, t);
        t += DT_NS;
    }
    let before = f.estimate();
    for (k, d) in [1e308, -1e308, f64::MAX, 1e6, -500.0]
        .into_iter()
        .enumerate()
    {
        f.predict(d, t);
        t += DT_NS;
        let e = f.estimate();
        assert!(finite(&e), "delta {d}: {e:?}");
        assert_eq!(f.stats().rejected_odometry, k as u64 + 1, "delta {d}");
        assert!(
            (e.arc_length_m - before.arc_length_m).abs() < 0.01,
            "delta {d} moved it"
        );
    }
    for k in 0..200 {
        f.predict(0.001, t);
        t += DT_NS;
        if k % 12 == 0 {
            f.update_range(&echo(t, 2.0));
        }
        let e = f.estimate();
        assert!(finite(&e), "{e:?}");
    }
    assert!(f.estimate().speed_m_s > 0.1 && f.estimate().speed_m_s < 0.3);
    assert_eq!(f.stats().non_finite_resets, 0);
}

#[test]
fn noise_settings_far_out_of_range_never_give_a_non_finite_estimate() {
    // Noise settings far out of range (the configuration will bound them; the filter must
    // hold whatever it is built with): length errors and slip scales near 1e308. (This held
    // before the state guard too: the construction's checks and the clamps keep the cloud
    // finite; the guard is tested on a corrupted state in the crate's unit tests.)
    let mut cfg = Config::default().localizer;
    cfg.map_error_fraction = 1e308;
    cfg.slip_noise_fraction = 1e308;
    cfg.particles = 200;
    let mut f = filter(&cfg);
    let mut t = 1_000_000_000;
    for k in 0..400u32 {
        f.predict(0.001, t);
        let e = f.estimate();
        assert!(finite(&e), "step {k} (predict): {e:?}");
        if k % 12 == 0 {
            f.update_range(&echo(t, 1.5));
            let e = f.estimate();
            assert!(finite(&e), "step {k} (range): {e:?}");
        }
        t += DT_NS;
    }
    // Whether or not the state had to be re-initialised, what came out was finite; a reset
    // says so.
    if f.stats().non_finite_resets > 0 {
        assert_eq!(f.state(), LocalizerState::Lost);
    }
}
