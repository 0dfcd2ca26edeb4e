//! One Mahony update (aligned, moving), ns.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pipebot_attitude::{MahonyConfig, MahonyFilter};
use pipebot_msgs::{Header, ImuSample};

fn sample(stamp_ns: u64, gyro: [f32; 3]) -> ImuSample {
    ImuSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        accel_m_s2: [0.3, -0.2, 9.79],
        gyro_rad_s: gyro,
        ..ImuSample::default()
    }
}

fn bench_update(c: &mut Criterion) {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let mut t = 0u64;
    for _ in 0..200 {
        t += 5_000_000;
        f.update(&sample(t, [0.0; 3]));
    }
    assert!(f.is_valid());
    c.bench_function("mahony_update", |b| {
        b.iter(|| {
            t += 5_000_000;
            black_box(f.update(black_box(&sample(t, [0.2, 0.1, -0.3]))))
        })
    });
}

criterion_group!(benches, bench_update);
criterion_main!(benches);
