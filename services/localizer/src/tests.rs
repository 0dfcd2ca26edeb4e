//! Unit tests on synthetic inputs: the lookup table against the geometry, the noise model's
//! growth on odometry alone, fixes from a wall, the states, the estimate's fields, the beam
//! model's special readings, the kidnap detector, determinism.

use pipebot_config::{LocalizerConfig, LocalizerInit};
use pipebot_msgs::{
    ConfigKind, Header, LocalizerState, PoseEstimate, RangeSample, RangeStatus, WheelState,
};
use pipebot_route::RouteMap;

use crate::{ParticleFilter, WheelOdometry};

const HALF: f64 = 7.5 * std::f64::consts::PI / 180.0;
const DT_NS: u64 = 5_000_000;

fn default_route() -> RouteMap {
    RouteMap::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/routes/default.toml"
    ))
    .unwrap()
}

fn route(text: &str) -> RouteMap {
    RouteMap::from_toml_str(text, "test").unwrap()
}

/// One straight of `length` m, with an end cap at B or open.
fn straight(length: f64, cap: bool) -> RouteMap {
    let end = if cap {
        "[end]\ncap_after_m = 0.0\n"
    } else {
        ""
    };
    route(&format!(
        "name = \"straight\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\n\
         length_m = {length}\n{end}"
    ))
}

fn cfg(particles: u32, seed: u64) -> LocalizerConfig {
    LocalizerConfig {
        particles,
        seed,
        ..LocalizerConfig::default()
    }
}

fn sample(stamp_ns: u64, range: Option<f64>) -> RangeSample {
    RangeSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        range_m: range.map_or(f32::NAN, |r| r as f32),
        min_range_m: 0.02,
        max_range_m: 4.0,
        status: if range.is_some() {
            RangeStatus::Valid
        } else {
            RangeStatus::NoEcho
        }
        .into(),
        ..RangeSample::default()
    }
}

fn with_status(stamp_ns: u64, status: RangeStatus) -> RangeSample {
    RangeSample {
        status: status.into(),
        ..sample(stamp_ns, None)
    }
}

/// Drives a filter `distance` m at 1.2 mm per 5 ms with readings from `reading(s)` (the true
/// map arc length s) every 60 ms; returns the estimates after each range update with the
/// truth.
fn drive(
    f: &mut ParticleFilter,
    distance: f64,
    reading: impl Fn(f64) -> Option<f64>,
) -> Vec<(f64, PoseEstimate)> {
    let mut out = Vec::new();
    let (mut s, mut t) = (0.0, 0u64);
    let step = 0.0012;
    let mut k = 0u32;
    while s < distance {
        s += step;
        t += DT_NS;
        k += 1;
        f.predict(step, t);
        if k.is_multiple_of(12) {
            f.update_range(&sample(t, reading(s)));
            out.push((s, f.estimate()));
        }
    }
    out
}

/// Bit-exact bytes of an estimate (its likelihood may be NaN).
fn bits(e: &PoseEstimate) -> Vec<u64> {
    vec![
        e.header.stamp_ns,
        e.arc_length_m.to_bits(),
        e.std_m.to_bits(),
        e.speed_m_s.to_bits(),
        e.distance_to_next_m.to_bits(),
        u64::from(e.ess_fraction.to_bits()),
        u64::from(e.segment),
        u64::from(e.next_config),
        u64::from(e.likelihood.to_bits()),
        u64::from(e.next_kind.0),
        u64::from(e.converged),
        u64::from(e.state.0),
    ]
}

#[test]
fn the_table_follows_the_route_geometry() {
    // The default network and a map with a tee entered from its branch and a shallow bend.
    let other = route(
        "name = \"mixed\"\ndiameter_m = 0.4\n\
         [[segment]]\nkind = \"straight\"\nlength_m = 1.5\n\
         [[segment]]\nkind = \"tee\"\nentry = \"branch\"\nexit = \"run-left\"\n\
         [[segment]]\nkind = \"straight\"\nlength_m = 2.0\nobstacles_at_m = [1.2]\n\
         [[segment]]\nkind = \"bend\"\nangle_deg = 20\nradius_m = 1.0\nturn = \"up\"\n\
         [[segment]]\nkind = \"straight\"\nlength_m = 1.0\ninclination_deg = 20\n\
         [end]\ncap_after_m = 0.3\n",
    );
    for map in [default_route(), other] {
        let f = ParticleFilter::new(map.clone(), &cfg(10, 1), HALF, 4.0);
        let (step, len) = f.table_size();
        assert!((step - 0.005).abs() < 1e-12);
        assert!(len as f64 * step >= map.total_length_m());
        let total = map.total_length_m();
        let (mut checked, mut differ) = (0, 0);
        let mut s = 0.0013;
        while s < total {
            let (t, g) = (f.table_range_m(s), map.expected_range_m(s, HALF, 4.0));
            checked += 1;
            let same = match (t, g) {
                (Some(a), Some(b)) => (a - b).abs() < 0.005,
                (None, None) => true,
                _ => false,
            };
            // Near a jump of the reading (a reflector passed, the edge of what is seen) the
            // table's nearer grid point may hold the other side.
            let near_jump =
                [-0.006, 0.006]
                    .iter()
                    .any(|d| match (map.expected_range_m(s + d, HALF, 4.0), g) {
                        (Some(a), Some(b)) => (a - b).abs() > 0.015,
                        (None, None) => false,
                        _ => true,
                    });
            if !same && !near_jump {
                differ += 1;
                eprintln!("{}: at {s:.4} table {t:?} geometry {g:?}", map.name());
            }
            s += 0.0017;
        }
        assert!(checked > 1000);
        assert_eq!(differ, 0, "{}", map.name());
    }
}

#[test]
fn odometry_alone_grows_the_spread_linearly_with_distance() {
    // An open straight: no echo anywhere, the estimate runs on odometry. The map's length
    // error (5 %) is persistent per particle, so the spread grows as 5 % of the distance, not
    // as its square root; slip and white noise add a little.
    let mut f = ParticleFilter::new(straight(30.0, false), &cfg(4000, 3), HALF, 4.0);
    let out = drive(&mut f, 20.0, |_| None);
    let at = |d: f64| {
        out.iter()
            .min_by(|a, b| (a.0 - d).abs().total_cmp(&(b.0 - d).abs()))
            .unwrap()
            .1
    };
    let (s5, s10, s20) = (at(5.0).std_m, at(10.0).std_m, at(20.0).std_m);
    let expected = |d: f64| (0.05f64.powi(2) * d * d + 0.01f64.powi(2) * d * d).sqrt();
    for (s, d) in [(s5, 5.0), (s10, 10.0), (s20, 20.0)] {
        assert!(
            (s / expected(d) - 1.0).abs() < 0.15,
            "after {d} m: {s} vs {}",
            expected(d)
        );
    }
    assert!(
        (s20 / s10 - 2.0).abs() < 0.2,
        "{s10} → {s20}: linear, not √2"
    );
    // The mean follows the odometry; no echo where none is expected fits.
    assert!((at(20.0).arc_length_m - 20.0).abs() < 0.1);
    assert!(at(20.0).likelihood > 0.8);
    assert_eq!(f.state(), LocalizerState::Tracking);
}

#[test]
fn a_wall_ahead_pins_the_estimate_and_its_spread() {
    // A 5 m straight to an end cap, perfect readings: the spread shrinks as the cap nears.
    let map = straight(5.0, true);
    let mut f = ParticleFilter::new(map, &cfg(2000, 5), HALF, 4.0);
    let out = drive(&mut f, 4.7, |s| Some(5.0 - s));
    for (s, e) in &out {
        let err = e.arc_length_m - s;
        assert!(
            err.abs() < 3.0 * e.std_m + 1e-3,
            "at {s}: {err} vs σ {}",
            e.std_m
        );
    }
    let last = out.last().unwrap().1;
    assert!(last.std_m < 0.02, "{}", last.std_m);
    assert!((last.arc_length_m - 4.7).abs() < 0.01);
    assert_eq!(last.converged, 1);
    assert!(f.stats().resamples > 0);
    // The speed comes from the odometry: 1.2 mm per 5 ms.
    assert!((last.speed_m_s - 0.24).abs() < 1e-6, "{}", last.speed_m_s);
}

#[test]
fn states_follow_the_start_and_the_spread() {
    let map = default_route();
    let mut f = ParticleFilter::new(map.clone(), &cfg(1000, 1), HALF, 4.0);
    assert_eq!(f.state(), LocalizerState::Idle);
    assert_eq!(f.estimate().state.get(), Some(LocalizerState::Idle));
    f.predict(0.0, DT_NS);
    assert_eq!(f.state(), LocalizerState::Tracking);
    let e = f.estimate();
    // N(0, 2 cm) clamped at A.
    assert!(e.arc_length_m > 0.0 && e.arc_length_m < 0.02, "{e:?}");
    assert!(e.std_m > 0.005 && e.std_m < 0.02);
    assert!(f.particles().all(|(s, _)| s >= 0.0));

    let global = LocalizerConfig {
        init: LocalizerInit::Global,
        ..cfg(1000, 1)
    };
    let mut g = ParticleFilter::new(map, &global, HALF, 4.0);
    g.predict(0.0, DT_NS);
    assert_eq!(g.state(), LocalizerState::Converging);
    let e = g.estimate();
    // Uniform over the first straight (2 m): σ = 2 / √12.
    assert!((e.arc_length_m - 1.0).abs() < 0.1, "{e:?}");
    assert!((e.std_m - 2.0 / 12f64.sqrt()).abs() < 0.05);
    assert_eq!(e.converged, 0);
}

#[test]
fn the_estimate_names_the_next_configuration_and_b() {
    let map = default_route();
    let mut f = ParticleFilter::new(map.clone(), &cfg(500, 2), HALF, 4.0);
    f.predict(0.5, DT_NS);
    let e = f.estimate();
    assert_eq!(e.header.stamp_ns, DT_NS);
    assert_eq!((e.segment, e.next_config), (0, 0));
    assert_eq!(e.next_kind.get(), Some(ConfigKind::Bend));
    assert!((e.distance_to_next_m - (2.0 - e.arc_length_m)).abs() < 1e-9);
    // Past CT1 and into the straight before the tee CT2.
    f.predict(3.0, 2 * DT_NS);
    let e = f.estimate();
    assert_eq!((e.segment, e.next_config), (2, 1));
    assert_eq!(e.next_kind.get(), Some(ConfigKind::Tee));
    // Past the last configuration: B comes next.
    let last = map.configuration(map.configuration_count() - 1).unwrap();
    f.predict(last.end_m() + 0.5 - e.arc_length_m, 3 * DT_NS);
    let e = f.estimate();
    assert_eq!(e.next_config, u32::MAX);
    assert_eq!(e.next_kind.get(), Some(ConfigKind::Extraction));
    let total = map.total_length_m();
    assert!((e.distance_to_next_m - (total - e.arc_length_m)).abs() < 1e-9);
    // At B (the end cap stops the particles): nothing ahead.
    f.predict(10.0, 4 * DT_NS);
    let e = f.estimate();
    assert!((e.arc_length_m - total).abs() < 1e-9);
    assert_eq!(e.next_kind.get(), Some(ConfigKind::None));
    assert_eq!(e.distance_to_next_m, 0.0);
    assert_eq!(e.segment as usize, map.segments().len() - 1);
}

#[test]
fn invalid_samples_and_odometry_are_counted_and_skipped() {
    let mut f = ParticleFilter::new(straight(5.0, true), &cfg(500, 4), HALF, 4.0);
    f.predict(0.1, DT_NS);
    let before = bits(&f.estimate());
    f.update_range(&with_status(2 * DT_NS, RangeStatus::Invalid));
    f.update_range(&RangeSample {
        status: pipebot_msgs::RangeStatusCode(200),
        ..sample(2 * DT_NS, None)
    });
    f.update_range(&RangeSample {
        range_m: f32::NAN,
        ..sample(2 * DT_NS, Some(1.0))
    });
    f.predict(f64::NAN, 2 * DT_NS);
    f.predict(f64::INFINITY, 2 * DT_NS);
    assert_eq!(bits(&f.estimate()), before);
    let st = f.stats();
    assert_eq!((st.invalid_ranges, st.rejected_odometry), (3, 2));
    assert_eq!((st.range_updates, st.predicts), (0, 1));
}

#[test]
fn special_readings_out_of_range_and_no_echo() {
    // 0.02 m before the cap the sensor reports "out of range" (closer than its minimum):
    // that fits a particle right at the cap, as a reading at the minimum.
    let map = straight(3.0, true);
    let mut f = ParticleFilter::new(map, &cfg(1000, 6), HALF, 4.0);
    f.predict(2.99, DT_NS);
    f.update_range(&with_status(DT_NS, RangeStatus::OutOfRange));
    assert!(f.estimate().likelihood > 1.0, "{:?}", f.estimate());
    // A missing echo where a wall is expected: the max-range spike, neither a fix nor a sign
    // of being lost (a dropout).
    let mut g = ParticleFilter::new(straight(3.0, true), &cfg(1000, 6), HALF, 4.0);
    g.predict(1.0, DT_NS);
    for k in 0..20 {
        g.update_range(&with_status((2 + k) * DT_NS, RangeStatus::NoEcho));
    }
    let e = g.estimate();
    assert!((e.likelihood - 0.075).abs() < 1e-6, "{e:?}");
    assert_eq!(g.state(), LocalizerState::Tracking);
    assert_eq!(g.stats().lost_events, 0);
    // In open pipe a missing echo is what is expected.
    let mut h = ParticleFilter::new(straight(10.0, false), &cfg(100, 6), HALF, 4.0);
    h.predict(1.0, DT_NS);
    h.update_range(&with_status(2 * DT_NS, RangeStatus::NoEcho));
    assert!((h.estimate().likelihood - 0.875).abs() < 1e-6);
}

#[test]
fn echoes_that_fit_nowhere_declare_the_estimate_lost() {
    // The filter believes it is 0.5 m into a 3 m straight to an end cap (the cap 2.5 m
    // ahead); the robot is really at 2.0 m and the sonar keeps reading 1.0 m (kidnapped):
    // after `lost_after` such echoes the state is Lost and half the particles are spread out
    // again; the echoes then fit the re-spread particles near 2.0 m and it tracks again.
    let c = cfg(2000, 7);
    let mut f = ParticleFilter::new(straight(3.0, true), &c, HALF, 4.0);
    f.predict(0.5, DT_NS);
    // The robot stands still, so its readings count once a second each.
    for k in 0..u64::from(c.lost_after) {
        assert_eq!(f.state(), LocalizerState::Tracking, "after {k}");
        f.update_range(&sample(2 * DT_NS + k * 1_000_000_000, Some(1.0)));
        assert!(f64::from(f.estimate().likelihood) < c.lost_likelihood);
    }
    assert_eq!(f.state(), LocalizerState::Lost);
    assert_eq!(f.stats().lost_events, 1);
    let e = f.estimate();
    assert_eq!(e.converged, 0);
    assert!(e.std_m > 0.3, "re-spread: {e:?}");
    // The robot drives on toward the cap; the filter gets its odometry again.
    let (mut t, mut truth) = (u64::from(c.lost_after) * 1_000_000_000, 2.0);
    let mut tracking_at = None;
    for k in 0..720u32 {
        t += DT_NS;
        truth += 0.0012;
        f.predict(0.0012, t);
        if k % 12 == 11 {
            f.update_range(&sample(t, Some(3.0 - truth)));
            let e = f.estimate();
            if f.state() == LocalizerState::Tracking {
                tracking_at.get_or_insert(truth);
                assert!(
                    (e.arc_length_m - truth).abs() < 3.0 * e.std_m,
                    "{e:?} vs {truth}"
                );
            }
        }
    }
    let at = tracking_at.expect("tracking again");
    assert!(at < 2.6, "tracking again only at {at}");
    let e = f.estimate();
    assert!(
        (e.arc_length_m - truth).abs() < 0.01 && e.std_m < 0.02,
        "{e:?} vs {truth}"
    );
}

#[test]
fn same_seed_same_inputs_same_estimates() {
    let map = default_route();
    let run = |seed: u64| {
        let mut f = ParticleFilter::new(map.clone(), &cfg(1500, seed), HALF, 4.0);
        let out = drive(&mut f, 6.0, |s| map.expected_range_m(s, HALF, 4.0));
        (
            out.iter().map(|(_, e)| bits(e)).collect::<Vec<_>>(),
            f.stats(),
        )
    };
    let (a, sa) = run(11);
    let (b, sb) = run(11);
    assert_eq!(a, b);
    assert_eq!(sa, sb);
    assert!(sa.resamples > 0);
    let (c, _) = run(12);
    assert_ne!(a, c);
}

#[test]
fn wheel_odometry_is_the_mean_wheel_arc() {
    let mut o = WheelOdometry::new(0.05);
    let ws = |a: [f64; 3]| WheelState {
        angle_rad: a,
        ..WheelState::default()
    };
    assert_eq!(o.delta_m(&ws([1.0, 2.0, 3.0])), Some(0.0));
    // In a bend the inner wheel turns less, the outer ones more: the mean is the centreline.
    let d = o.delta_m(&ws([1.5, 3.0, 4.5])).unwrap();
    assert!((d - 0.05 * 1.0).abs() < 1e-12, "{d}");
    assert_eq!(o.delta_m(&ws([f64::NAN, 0.0, 0.0])), None);
    assert!((o.delta_m(&ws([1.5, 3.0, 4.5])).unwrap()).abs() < 1e-12);
    let r = WheelOdometry::from_robot(&pipebot_config::RobotConfig::default());
    assert!((r.distance_m([2.0; 3]) - 2.0 * 0.05).abs() < 1e-12);
}

#[test]
fn the_simd_likelihoods_are_the_scalar_ones() {
    // Through the whole default network (straights, bends, tees, a reflector, walls coming
    // into view), from an insertion and a global start: every block the SIMD path takes gives
    // the scalar path's likelihoods bit for bit, with and without an echo.
    let map = default_route();
    for init in [LocalizerInit::Insertion, LocalizerInit::Global] {
        let c = LocalizerConfig {
            init,
            ..cfg(1000, 9)
        };
        let mut f = ParticleFilter::new(map.clone(), &c, HALF, 4.0);
        let (mut s, mut t, mut k) = (0.0, 0u64, 0u32);
        let mut simd = 0;
        while s < map.total_length_m() {
            s += 0.0015;
            t += DT_NS;
            k += 1;
            f.predict(0.0015, t);
            if k.is_multiple_of(12) {
                let z = map.expected_range_m(s, HALF, 4.0);
                for shift in [0.0, 0.004, -0.004] {
                    for reading in [z, Some(z.unwrap_or(3.0) + 0.05), None] {
                        simd += f.check_simd_likelihoods(reading, shift);
                    }
                }
                f.update_range(&sample(t, z));
            }
        }
        // Most blocks take the SIMD path.
        let blocks = (map.total_length_m() / 0.0015 / 12.0) as usize * 9 * 250;
        assert!(simd > blocks / 2, "{init:?}: {simd} of {blocks}");
    }
}

#[test]
fn the_gaussian_table_matches_the_library() {
    let mut x = 0.0f64;
    while x < 9.0 {
        let (a, b) = (crate::filter::gauss_for_test(x), (-0.5 * x * x).exp());
        let tol = if x < 7.5 {
            1.2 * (x * x - 1.0).abs() / 8192.0 + 1e-7
        } else {
            f64::INFINITY
        };
        assert!(((a - b) / b).abs() < tol, "{x}: {a} vs {b}");
        assert_eq!(a, crate::filter::gauss_for_test(-x));
        x += 0.0137;
    }
    assert_eq!(crate::filter::gauss_for_test(0.0), 1.0);
    assert_eq!(crate::filter::gauss_for_test(8.5), 0.0);
}

#[test]
fn index_rounding() {
    use crate::table::{floor_index, round_index};
    for (x, r) in [
        (0.0, 0),
        (0.49, 0),
        (0.51, 1),
        (1.5, 2),
        (2.5, 2),
        (3.2, 3),
        (1e9 + 0.7, 1_000_000_001),
    ] {
        assert_eq!(round_index(x), r, "{x}");
    }
    for x in [0.0, 0.3, 1.7, 255.99, 256.0, 17.25] {
        let k = floor_index(x);
        assert!(
            k as f64 <= x + 1e-12 && x - k as f64 <= 1.0 + 1e-12,
            "{x} → {k}"
        );
    }
}

/// A state gone non-finite (here the speed set to infinity or a weight to NaN, as a defect
/// or a setting far out of range could leave them) is counted and re-initialised at the next
/// input — spread over the route, lost — instead of carrying NaN into every later estimate;
/// readings then bring it back onto the robot's position.
#[test]
fn a_non_finite_state_is_re_initialised_from_the_next_input() {
    let mut f = ParticleFilter::new(straight(6.0, true), &cfg(500, 7), HALF, 4.0);
    let mut t = 1_000_000_000;
    f.predict(0.0, t);
    let finite = |e: &PoseEstimate| {
        [e.arc_length_m, e.std_m, e.speed_m_s, e.distance_to_next_m]
            .iter()
            .all(|v| v.is_finite())
    };
    // (A NaN arc length is clamped onto the route by the next move or resampled away by the
    // next reading, and NaN weights a reading meets are reset as a degenerate update: those
    // heal without the guard. A non-finite speed never did, and NaN weights carried NaN into
    // every estimate until the next reading.)
    for (what, spoil, range) in [
        (
            "infinite speed",
            (|f: &mut ParticleFilter| f.spoil(None, Some(f64::INFINITY), None)) as fn(&mut _),
            false,
        ),
        (
            "NaN particle and weight",
            |f| f.spoil(Some((17, f64::NAN)), None, Some((3, f64::NAN))),
            true,
        ),
        (
            "infinite speed",
            |f| f.spoil(None, Some(f64::INFINITY), None),
            true,
        ),
    ] {
        let resets = f.stats().non_finite_resets;
        spoil(&mut f);
        t += DT_NS;
        if range {
            f.update_range(&sample(t, Some(3.0)));
        } else {
            f.predict(0.001, t);
        }
        let e = f.estimate();
        assert!(finite(&e), "{what}: {e:?}");
        assert_eq!(
            f.stats().non_finite_resets,
            resets + 1,
            "{what}, range {range}"
        );
        assert_eq!(f.state(), LocalizerState::Lost, "{what}");
        assert_eq!(e.converged, 0, "{what}");
    }
    // The robot stands 3 m before the end cap: the readings fix it again (at rest one a
    // second counts: 25 s of them).
    for k in 0..5000 {
        t += DT_NS;
        f.predict(0.0, t);
        if k % 12 == 0 {
            f.update_range(&sample(t, Some(3.0)));
        }
        assert!(finite(&f.estimate()));
    }
    // Re-localised from the whole route onto the robot, as uncertain as a reading 3 m from
    // a wall leaves it (the straight's length error over those 3 m: about 0.1 m), the truth
    // inside its 3σ.
    let e = f.estimate();
    assert!(e.std_m < 0.15, "{e:?}");
    assert!((e.arc_length_m - 3.0).abs() < 3.0 * e.std_m, "{e:?}");
}

/// A robot inserted at A knows where it is on the map: converged from the start, although the
/// wall-relative σ it reports carries the first straight's whole length error (7 m × the map
/// error), which is what the navigator needs for a stop at a fitting it cannot see. A global
/// start (the position unknown along the straight) is not converged.
#[test]
fn an_insertion_start_is_converged_with_the_straights_length_error_in_its_sigma() {
    let map = straight(7.0, false);
    let mut f = ParticleFilter::new(map.clone(), &cfg(1000, 1), HALF, 4.0);
    f.predict(0.0, DT_NS);
    let c = LocalizerConfig::default().converged_std_m;
    let e = f.estimate_wall_relative();
    assert!(
        e.std_m > c,
        "the wall-relative σ {} m holds the straight's error",
        e.std_m
    );
    assert_eq!(e.converged, 1, "{e:?}");
    assert_eq!(f.estimate().converged, 1);
    // Moving off on odometry alone it stays so: its spread grows with the distance from A
    // (the map's length error over the travel, the slip), not by the straight's whole length.
    for k in 1..=20u64 {
        f.predict(0.01, DT_NS * (k + 1));
    }
    let e = f.estimate_wall_relative();
    assert_eq!(e.converged, 1, "after 0.2 m of odometry: {e:?}");
    assert!(f.estimate().std_m < 0.2 * e.std_m, "{:?}", f.estimate());

    let global = LocalizerConfig {
        init: LocalizerInit::Global,
        ..cfg(1000, 1)
    };
    let mut g = ParticleFilter::new(map, &global, HALF, 4.0);
    g.predict(0.0, DT_NS);
    assert_eq!(g.estimate_wall_relative().converged, 0);
}
