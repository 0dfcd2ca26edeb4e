//! `MahonyFilter::update` does not touch the heap (a counting global allocator proves it).
#![allow(missing_docs, unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use pipebot_attitude::{MahonyConfig, MahonyFilter};
use pipebot_msgs::{Header, ImuSample};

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
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn update_does_not_allocate() {
    let mut f = MahonyFilter::new(MahonyConfig::default());
    f.set_wheel_geometry(Some(pipebot_attitude::WheelGeometry {
        contact_radius_m: 0.18,
        wheel_radius_m: 0.05,
        angles_rad: [0.0, 4.2, 2.1],
    }));
    let samples: Vec<ImuSample> = (1..=2000u64)
        .map(|k| ImuSample {
            header: Header {
                stamp_ns: k * 5_000_000,
                ..Header::default()
            },
            accel_m_s2: [0.2, -0.1, 9.8],
            gyro_rad_s: if k > 300 {
                [0.1, -0.2, 0.3]
            } else {
                [0.001; 3]
            },
            ..ImuSample::default()
        })
        .collect();
    let before = ALLOCS.load(Ordering::Relaxed);
    let mut valid = 0u32;
    for (k, s) in samples.iter().enumerate() {
        valid += u32::from(f.update(s).valid);
        if k % 4 == 0 {
            // The wheel reports at 50 Hz: windows of driving compared with the gyro.
            let a = k as f64 * 0.01;
            f.note_wheel_speeds(s.header.stamp_ns, [2.0; 3]);
            f.note_wheel_angles(s.header.stamp_ns + 1_000_000, [a, a * 1.001, a]);
        }
    }
    f.set_pipe_frame(0.1, 0.2);
    f.rebase_heading();
    f.update(&samples[0]); // a refused (out-of-order) sample
    let after = ALLOCS.load(Ordering::Relaxed);
    assert!(valid > 1800);
    assert_eq!(after - before, 0, "update allocated");
}
