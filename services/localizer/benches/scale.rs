//! Scale: the default network and a generated 5 km main with 500 fittings
//! side by side, at the default particle count: the localizer's set-up (the route parsed and
//! checked, the expected-range table built, the particles drawn) and one filter step (motion
//! update, range update, estimate) 1 m before the route's first fitting. Peak memory and the
//! lockstep speed are the `scale` example of pipebot-lockstep (docs/scale.md).
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use pipebot_config::LocalizerConfig;
use pipebot_localizer::ParticleFilter;
use pipebot_msgs::{Header, RangeSample, RangeStatus};
use pipebot_route::RouteMap;

#[path = "common/scale_route.rs"]
mod scale_route;

const HALF_ANGLE_RAD: f64 = 7.5 * std::f64::consts::PI / 180.0;

/// The two routes' names and map texts.
fn routes() -> [(&'static str, String); 2] {
    [
        (
            "default",
            include_str!("../../../deploy/routes/default.toml").to_owned(),
        ),
        (
            "5km-500",
            scale_route::scale_route_toml(19, 500, 5000.0, scale_route::Fittings::Mixed),
        ),
    ]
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

fn bench_setup(c: &mut Criterion) {
    let cfg = LocalizerConfig::default();
    let mut group = c.benchmark_group("scale_setup");
    group.sample_size(10);
    for (name, text) in routes() {
        group.bench_with_input(BenchmarkId::from_parameter(name), &text, |b, text| {
            b.iter(|| {
                let route = RouteMap::from_toml_str(black_box(text), name).expect("parses");
                black_box(ParticleFilter::new(route, &cfg, HALF_ANGLE_RAD, 4.0))
            })
        });
    }
    group.finish();
}

fn bench_step(c: &mut Criterion) {
    let cfg = LocalizerConfig::default();
    let mut group = c.benchmark_group(format!("scale_step_{}_particles", cfg.particles));
    for (name, text) in routes() {
        let route = RouteMap::from_toml_str(&text, name).expect("parses");
        let first = route.configuration(0).expect("a fitting").start_m();
        let mut f = ParticleFilter::new(route, &cfg, HALF_ANGLE_RAD, 4.0);
        // Travel to 1 m before the first fitting, with readings of it where it is in view.
        let mut t = 0u64;
        let (ds, steps) = (0.001, ((first - 1.0).max(0.0) / 0.001) as u32);
        for k in 0..steps {
            t += 5_000_000;
            f.predict(ds, t);
            if k.is_multiple_of(12) {
                let s = f.estimate().arc_length_m;
                if let Some(r) = f.table_range_m(s) {
                    f.update_range(&sample(t, r));
                }
            }
        }
        let s = f.estimate().arc_length_m;
        let z = f.table_range_m(s).unwrap_or(3.9);
        let mut forward = true;
        group.bench_function(BenchmarkId::from_parameter(name), |b| {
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
}

criterion_group!(benches, bench_setup, bench_step);
criterion_main!(benches);
