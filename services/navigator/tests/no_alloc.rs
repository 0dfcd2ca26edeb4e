//! `Navigator::step` does not touch the heap (a counting global allocator proves it): a whole
//! mission through deploy/routes/default.toml, every state change and detail text included,
//! with a pause and resume, a lost localizer and its recovery. `start` may allocate (it plans
//! the route); only the steps and the pause/resume requests are counted.
#![allow(missing_docs, unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use common::{World, default_route, navigator, state_of};
use pipebot_msgs::{LocalizerState, MissionState};

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Only the measuring thread's allocations count (the test harness has threads of its own).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(Cell::get).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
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

fn counted<T>(f: impl FnOnce() -> T) -> T {
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    r
}

#[test]
fn a_whole_mission_steps_without_allocating() {
    let mut nav = navigator();
    nav.start(default_route(), 0).unwrap();
    let mut world = World {
        converge_at_ns: 2_000_000_000,
        ..World::default()
    };
    let mut steps = 0u32;
    let mut states = 0u32;
    let mut last = None;
    for k in 0..10_000u32 {
        // A pause on the first straight, a lost localizer on the second.
        if k == 200 {
            counted(|| nav.pause(world.t_ns)).unwrap();
        }
        if k == 260 {
            counted(|| nav.resume(world.t_ns)).unwrap();
        }
        if (900..960).contains(&k) {
            world.loc = LocalizerState::Lost;
        } else {
            world.loc = LocalizerState::Tracking;
        }
        let (pose, ctl, t) = (world.pose(), world.ctl(), world.t_ns);
        let out = counted(|| nav.step(&pose, &ctl, t));
        world.advance(&out.nav);
        steps += 1;
        let state = state_of(&out);
        if last != Some(state) {
            states += 1;
            last = Some(state);
        }
        if state == MissionState::Completed {
            break;
        }
    }
    assert_eq!(last, Some(MissionState::Completed));
    assert!(
        steps > 1000 && states > 15,
        "{steps} steps, {states} states"
    );
    assert_eq!(
        ALLOCS.load(Ordering::Relaxed),
        0,
        "allocations in {steps} steps"
    );
}
