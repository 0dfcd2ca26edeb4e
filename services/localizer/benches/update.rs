//! One motion update plus one range update (and the estimate) of the particle filter, for
//! 1k, 10k and 100k particles, and each alone for 10k, on the default network 1 m before its
//! first bend (the wall in view); and the expected-range lookup for 10k positions: the
//! filter's table against the route crate's geometry.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use pipebot_config::LocalizerConfig;
use pipebot_localizer::ParticleFilter;
use pipebot_msgs::{Header, RangeSample, RangeStatus};
use pipebot_route::RouteMap;

const HALF_ANGLE_RAD: f64 = 7.5 * std::f64::consts::PI / 180.0;

fn route() -> RouteMap {
    RouteMap::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/routes/default.toml"
    ))
    .expect("the default network")
}

/// A filter whose particles have travelled 1 m from A with readings of the bend ahead.
fn filter(particles: u32) -> (ParticleFilter, u64) {
    let cfg = LocalizerConfig {
        particles,
        ..LocalizerConfig::default()
    };
    let mut f = ParticleFilter::new(route(), &cfg, HALF_ANGLE_RAD, 4.0);
    let mut t = 0u64;
    for k in 0..1000u32 {
        t += 5_000_000;
        f.predict(0.001, t);
        if k.is_multiple_of(12) {
            let s = f.estimate().arc_length_m;
            f.update_range(&sample(t, f.table_range_m(s).unwrap()));
        }
    }
    (f, t)
}

fn sample(stamp_ns: u64, range_m: f64) -> RangeSample {
    RangeSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        range_m: range_m as f32,
        min_range_m: 0.02,
        max_range_m: 4.0,
        status: RangeStatus::Valid.into(),
        ..RangeSample::default()
    }
}

fn bench_update(c: &mut Criterion) {
    let mut group = c.benchmark_group("predict_and_update_range");
    for n in [1_000u32, 10_000, 100_000] {
        let (mut f, mut t) = filter(n);
        let s = f.estimate().arc_length_m;
        let z = f.table_range_m(s).unwrap();
        let mut forward = true;
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                // Back and forth by 1.2 mm (0.24 m/s at 200 Hz) so that the cloud stays put.
                t += 5_000_000;
                f.predict(if forward { 0.0012 } else { -0.0012 }, t);
                forward = !forward;
                f.update_range(black_box(&sample(t, z)));
                black_box(f.estimate())
            })
        });
    }
    group.finish();

    // The two halves alone, 10k particles (the robot predicts at 200 Hz, updates at 16 Hz).
    let (mut f, mut t) = filter(10_000);
    let s = f.estimate().arc_length_m;
    let z = f.table_range_m(s).unwrap();
    let mut forward = true;
    c.bench_function("predict/10000", |b| {
        b.iter(|| {
            t += 5_000_000;
            f.predict(black_box(if forward { 0.0012 } else { -0.0012 }), t);
            forward = !forward;
        })
    });
    c.bench_function("update_range/10000", |b| {
        b.iter(|| f.update_range(black_box(&sample(t, z))))
    });
    c.bench_function("estimate/10000", |b| b.iter(|| black_box(f.estimate())));
}

fn bench_lookup(c: &mut Criterion) {
    let (f, _) = filter(1_000);
    let route = route();
    let positions: Vec<f64> = (0..10_000).map(|i| 0.5 + i as f64 * 1.2e-3).collect();
    let mut group = c.benchmark_group("expected_range_10k_positions");
    group.bench_function("table", |b| {
        b.iter(|| {
            positions
                .iter()
                .map(|&s| f.table_range_m(black_box(s)).unwrap_or(0.0))
                .sum::<f64>()
        })
    });
    group.bench_function("geometry", |b| {
        b.iter(|| {
            positions
                .iter()
                .map(|&s| {
                    route
                        .expected_range_m(black_box(s), HALF_ANGLE_RAD, 4.0)
                        .unwrap_or(0.0)
                })
                .sum::<f64>()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_update, bench_lookup);
criterion_main!(benches);
