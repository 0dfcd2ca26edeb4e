//! `predict`, `update_range` and `estimate` do not touch the heap (a counting global allocator
//! proves it), through resampling, rejuvenation after a degenerate update, segment crossings,
//! a kidnap (lost, re-spread) and every kind of range sample.
#![allow(missing_docs, unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use pipebot_config::{LocalizerConfig, LocalizerInit};
use pipebot_localizer::ParticleFilter;
use pipebot_msgs::{Header, RangeSample, RangeStatus};
use pipebot_route::RouteMap;

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const HALF: f64 = 7.5 * std::f64::consts::PI / 180.0;

fn sample(stamp_ns: u64, status: RangeStatus, range: f64) -> RangeSample {
    RangeSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        range_m: range as f32,
        min_range_m: 0.02,
        max_range_m: 4.0,
        status: status.into(),
        ..RangeSample::default()
    }
}

/// Drives through the whole route with readings from the map, plus a stretch of wrong ones.
fn exercise(f: &mut ParticleFilter, map: &RouteMap) -> (u32, u32) {
    let (mut s, mut t, mut k) = (0.0, 0u64, 0u32);
    let (mut valid, mut lost) = (0, 0);
    while s < map.total_length_m() {
        s += 0.0015;
        t += 5_000_000;
        k += 1;
        f.predict(0.0015, t);
        let _ = f.estimate();
        if k.is_multiple_of(12) {
            let z = map.expected_range_m(s, HALF, 4.0);
            let wrong = (5.0..5.4).contains(&s);
            let sample = match (k / 12) % 17 {
                3 => sample(t, RangeStatus::Invalid, f64::NAN),
                7 => sample(t, RangeStatus::OutOfRange, f64::NAN),
                _ if wrong => sample(t, RangeStatus::Valid, 3.9),
                _ => match z {
                    Some(z) => sample(t, RangeStatus::Valid, z),
                    None => sample(t, RangeStatus::NoEcho, f64::NAN),
                },
            };
            valid += u32::from(sample.status.get() == Some(RangeStatus::Valid));
            f.update_range(&sample);
            lost += u32::from(f.state() == pipebot_msgs::LocalizerState::Lost);
            let _ = f.estimate();
        }
    }
    f.predict(f64::NAN, t);
    (valid, lost)
}

#[test]
fn updates_do_not_allocate() {
    let map = RouteMap::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/routes/default.toml"
    ))
    .unwrap();
    for init in [LocalizerInit::Insertion, LocalizerInit::Global] {
        let cfg = LocalizerConfig {
            particles: 1000,
            init,
            ..LocalizerConfig::default()
        };
        // Warm up the lazily built constants on another filter.
        let mut warm = ParticleFilter::new(map.clone(), &cfg, HALF, 4.0);
        warm.predict(0.01, 1);
        warm.update_range(&sample(1, RangeStatus::Valid, 1.0));
        let mut f = ParticleFilter::new(map.clone(), &cfg, HALF, 4.0);
        let before = ALLOCS.load(Ordering::Relaxed);
        let (valid, lost) = exercise(&mut f, &map);
        let after = ALLOCS.load(Ordering::Relaxed);
        let st = f.stats();
        assert!(valid > 500 && st.resamples > 10, "{st:?}");
        assert!(st.lost_events >= 1 && lost >= 1, "{st:?}");
        assert!(
            st.invalid_ranges > 10 && st.rejected_odometry == 1,
            "{st:?}"
        );
        if init == LocalizerInit::Global {
            assert!(st.rejuvenations >= 1, "{st:?}");
        }
        assert_eq!(after - before, 0, "{init:?}: the updates allocated");
    }
}
