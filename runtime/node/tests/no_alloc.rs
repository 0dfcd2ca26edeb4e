//! The driver thread's steady state does not touch the heap (a counting global allocator
//! proves it): against the virtual MCU over a pty, with the controller in the thread and the
//! motors armed, every wake-up reads frames, decodes IMU bursts, encoder counts and status,
//! runs the attitude filter and the controller, writes the motor frame and publishes the
//! samples — `McuNode::step` for a few hundred frames, counted on this thread only (the
//! virtual MCU's thread and the test's own publishing are not counted). The water-quality
//! probes are on: their reading cycles, the pressure stream, and two probe commands (a `Read`
//! and a calibration) answered within the counted window. Start-up (the link's
//! handshake, the IMU's configuration) may allocate and is not counted. iceoryx2 0.10's own
//! allocation per loaned sample is counted apart and reported (see [`ICEORYX2`]).
#![allow(missing_docs, unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusOptions, monotonic_ns};
use pipebot_config::Config;
use pipebot_controller::StartPipe;
use pipebot_msgs::{
    CalPoint, LinkState, NavCommand, ProbeAction, ProbeRequest, Quantity, source, topics,
};
use pipebot_node::McuNode;
use pipebot_vmcu::{SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig};

struct Counting;
/// Allocations on the driver thread by pipebot's code.
static OURS: AtomicU64 = AtomicU64::new(0);
/// Allocations by iceoryx2 itself: 0.10 allocates one `Rc` per loaned sample
/// (`ChunkMutSharedState`, eclipse-iceoryx/iceoryx2#101 "Introduce `Rc` with custom
/// allocator"), which pipebot cannot avoid short of patching it.
static ICEORYX2: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Only the driver thread's allocations count.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// Set while an allocation is classified (which allocates itself).
    static CLASSIFYING: Cell<bool> = const { Cell::new(false) };
}

/// Whose allocation this is, from its backtrace; the first of pipebot's is printed whole.
fn classify() {
    CLASSIFYING.with(|c| c.set(true));
    let trace = std::backtrace::Backtrace::force_capture().to_string();
    if trace.contains("iceoryx2") {
        ICEORYX2.fetch_add(1, Ordering::Relaxed);
    } else if OURS.fetch_add(1, Ordering::Relaxed) == 0 {
        eprintln!("first allocation of pipebot's code on the driver thread:\n{trace}");
    }
    CLASSIFYING.with(|c| c.set(false));
}

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(Cell::get).unwrap_or(false)
            && !CLASSIFYING.try_with(Cell::get).unwrap_or(true)
        {
            classify();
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

fn counting(on: bool) {
    COUNTING.with(|c| c.set(on));
}

#[test]
fn the_driver_threads_wake_ups_do_not_allocate() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = Config::default();
    config.motor.arm_without_watchdog = true;
    config.probes.enabled = true;
    config.probes.cycle_s = 1.0;
    let vmcu = VirtualMcu::spawn(
        VmcuConfig::from_config(&config),
        Box::new(SimplePlant::new(SimplePlantParams::from_config(&config))),
    )
    .unwrap();
    config.link.port = vmcu.port_path().display().to_string();
    let opts = BusOptions {
        root: Some(dir.path().join("bus")),
        prefix: Some(format!("pbnoalloc{}_", std::process::id())),
        ..BusOptions::new("noalloc")
    };
    let bus = Bus::open(&opts).unwrap();
    let mut node = McuNode::with_controller(&bus, &config, StartPipe::of(None)).unwrap();
    let mut nav_pub = bus
        .publisher(&topics::NAV, source::id(source::NAVIGATOR, 0))
        .unwrap();
    let mut probe_cmd = bus
        .publisher(&topics::PROBE_CMD, source::id(source::TOOL, 0))
        .unwrap();
    let mut probe_replies = bus.subscriber(&topics::PROBE_REPLY).unwrap();
    let hold = |now| NavCommand::hold_here(now, 14.0 * 0.0254);
    // Up, streaming and a second of warm-up (first samples, first commands, the statistics).
    let t0 = Instant::now();
    let mut warm_until = None;
    let mut nav_at = Instant::now();
    let mut step = |node: &mut McuNode, count: bool| {
        node.step();
        if Instant::now() >= nav_at {
            nav_at += Duration::from_millis(20);
            counting(false);
            nav_pub.publish(hold(monotonic_ns())).unwrap();
            counting(count);
        }
    };
    while warm_until.is_none_or(|w| Instant::now() < w) {
        step(&mut node, false);
        if warm_until.is_none() && node.link_state() == LinkState::Up {
            warm_until = Some(Instant::now() + Duration::from_secs(1));
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the link did not come up"
        );
    }
    let frames0 = node.link().stats().frames_ok;
    let samples0 = node.imu().stats().samples;
    let probes0 = node.counters().probes;
    for (id, action, point) in [
        (1, ProbeAction::Read, CalPoint::Mid),
        (2, ProbeAction::Calibrate, CalPoint::Single),
    ] {
        let mut r = ProbeRequest {
            request_id: id,
            value: 12.0,
            action: action.into(),
            quantity: Quantity::Temperature.into(),
            point: point.into(),
            ..ProbeRequest::default()
        };
        r.header.stamp_ns = monotonic_ns();
        probe_cmd.publish(r).unwrap();
    }
    // Counted by frames, not by time: 800 IMU samples is 4 s of MCU time at 200 Hz, two
    // probe cycles and more.
    counting(true);
    while node.imu().stats().samples < samples0 + 800 {
        step(&mut node, true);
    }
    counting(false);
    let probes = node.counters().probes;
    assert!(
        probes.readings - probes0.readings >= 5,
        "probe readings in the window: {probes:?}"
    );
    assert!(probes.pressure_samples - probes0.pressure_samples >= 30);
    let mut answered = Vec::new();
    while let Some(r) = probe_replies.receive_copy().unwrap() {
        assert_eq!(r.accepted, 1, "{r:?}");
        answered.push(r.request_id);
    }
    answered.sort_unstable();
    assert_eq!(
        answered,
        [1, 2],
        "both probe commands answered in the window"
    );
    let frames = node.link().stats().frames_ok - frames0;
    vmcu.stop();
    assert!(
        frames >= 800,
        "IMU bursts and encoder reports handled: {frames}"
    );
    assert_eq!(node.counters().publish_failures, 0);
    // The encoder reports reach the attitude filter's wheel-rate bias observer (held still:
    // its windows are too slow to learn from, but they are windows).
    let wb = node.counters().wheel_bias;
    assert!(
        wb.accepted + wb.too_slow + wb.turning + wb.disagreeing >= 1,
        "no window of wheel angles: {wb:?}"
    );
    let (ours, iceoryx2) = (
        OURS.load(Ordering::Relaxed),
        ICEORYX2.load(Ordering::Relaxed),
    );
    eprintln!(
        "{frames} frames: {ours} allocations by pipebot, {iceoryx2} by iceoryx2's sample loans"
    );
    assert_eq!(
        ours, 0,
        "allocations in {frames} frames on the driver thread (the first one's backtrace is above)"
    );
}
