//! Replug within 1 s: the driver thread (`McuNode::step` in its loop, the
//! real drivers, the real bus) against the virtual MCU behind a udev-style symlink, emulating a
//! real Mega (DTR reset on open, 0.5 s bootloader). The virtual cable is pulled and plugged back
//! after down times of 0.2 s, 2 s and 6 s (the last beyond the old 4–5 s backoff cap); each
//! time the IMU stream must be back within 1 s of the MCU's return, judged on the MCU's own
//! clock (the virtual MCU's time of the replug and of its first IMU frame after it) and on the
//! samples' stamps (the first `pipebot/imu` sample after the replug against the replug's host
//! time), never on the test's sleeps. While the port is gone the driver thread keeps ticking
//! (the systemd watchdog guard relies on its ticks) and allocates nothing (a counting global
//! allocator, on that thread only; iceoryx2's own allocation per loaned sample is told apart
//! as in `no_alloc.rs`). A second rig without the DTR reset has the MCU reboot at the replug,
//! so the host opens the port while the bootloader still swallows bytes: nothing may be sent
//! into it, and the firmware's hello at its end brings the link up. `REPLUG_TRACE=1` prints
//! each replug's frames up to the first IMU burst and the link's open times.
//!
//! The latency distribution over 20 cycles: `cargo test -p pipebot-node --test replug --
//! --ignored --nocapture replug_latency_distribution`.
#![allow(missing_docs, unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::backtrace::Backtrace;
use std::cell::{Cell, RefCell};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusOptions};
use pipebot_config::Config;
use pipebot_link::LinkCounters;
use pipebot_msgs::{LinkState, topics};
use pipebot_node::McuNode;
use pipebot_vmcu::{SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig};
use pipebot_wire::MessageType;

struct Counting;
/// Allocations by pipebot's code on the driver thread while the port was absent.
static OURS: AtomicU64 = AtomicU64::new(0);
/// Allocations by iceoryx2 itself (one `Rc` per loaned sample in 0.10, see `no_alloc.rs`).
static ICEORYX2: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static CLASSIFYING: Cell<bool> = const { Cell::new(false) };
    /// Backtraces of the current step's allocations, unresolved: resolving symbols takes
    /// ~0.1 s the first time, which must not delay the step that reopens the port.
    static STEP: RefCell<Vec<Backtrace>> = const { RefCell::new(Vec::new()) };
}

fn record() {
    CLASSIFYING.with(|c| c.set(true));
    let trace = Backtrace::force_capture();
    STEP.with(|s| s.borrow_mut().push(trace));
    CLASSIFYING.with(|c| c.set(false));
}

/// The allocations of steps with the path absent throughout, classified by [`classify`].
static KEPT: Mutex<Vec<Backtrace>> = Mutex::new(Vec::new());

/// Ends a step's count: kept when the path was absent throughout (`keep`), else forgotten
/// (the step that finds the path back opens the port, which may allocate).
fn end_step(keep: bool) {
    let traces = STEP.with(|s| std::mem::take(&mut *s.borrow_mut()));
    if keep && !traces.is_empty() {
        KEPT.lock().unwrap().extend(traces);
    }
}

/// Sorts the kept allocations into pipebot's and iceoryx2's (on the test's thread: resolving
/// symbols is slow); prints the first of pipebot's.
fn classify() {
    for trace in KEPT.lock().unwrap().drain(..) {
        let trace = trace.to_string();
        if trace.contains("iceoryx2") {
            ICEORYX2.fetch_add(1, Ordering::Relaxed);
        } else if OURS.fetch_add(1, Ordering::Relaxed) == 0 {
            eprintln!("first allocation of pipebot's code with the port absent:\n{trace}");
        }
    }
}

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(Cell::get).unwrap_or(false)
            && !CLASSIFYING.try_with(Cell::get).unwrap_or(true)
        {
            record();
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

/// What the driver thread shows the test after every step.
#[derive(Debug, Default, Clone, Copy)]
struct View {
    counters: LinkCounters,
    state: Option<LinkState>,
    /// Steps run with the port's path absent before and after.
    absent_steps: u64,
    /// Longest time between two step returns with the path absent.
    absent_max_gap: Duration,
}

struct Rig {
    vmcu: Arc<VirtualMcu>,
    stop: Arc<AtomicBool>,
    view: Arc<Mutex<View>>,
    /// Stamps of every `pipebot/imu` sample received, ns.
    stamps: Arc<Mutex<Vec<u64>>>,
    threads: Vec<JoinHandle<()>>,
    _dir: tempfile::TempDir,
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        self.vmcu.stop();
    }
}

/// One bus per rig: the tests of this file run in parallel, and iceoryx2's shared memory is
/// named by the prefix alone.
fn bus(dir: &Path, rig_id: u32, name: &str) -> Bus {
    Bus::open(&BusOptions {
        root: Some(dir.join("bus")),
        prefix: Some(format!("pbreplug{}x{rig_id}_", std::process::id())),
        ..BusOptions::new(name)
    })
    .unwrap()
}

/// The virtual Mega behind `<tmp>/pipebot-mcu`, the driver thread on it, and a collector of
/// the IMU samples' stamps. `dtr_reset`: the host's open resets the Mega into its 0.5 s
/// bootloader (a stock board); without it the MCU reboots at the replug only, and the host
/// opens the port while the bootloader still runs.
fn rig(dtr_reset: bool) -> Rig {
    static RIGS: AtomicU32 = AtomicU32::new(0);
    let rig_id = RIGS.fetch_add(1, Ordering::Relaxed);
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pipebot-mcu");
    let mut config = Config::default();
    config.link.port = link.display().to_string();
    let vmcu = Arc::new(
        VirtualMcu::spawn(
            VmcuConfig {
                link_path: Some(link),
                // A Mega: the host's open pulls DTR and resets it into its 0.5 s bootloader.
                reset_on_open: dtr_reset,
                boot_delay_ms: 500,
                ..VmcuConfig::from_config(&config)
            },
            Box::new(SimplePlant::new(SimplePlantParams::from_config(&config))),
        )
        .unwrap(),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let view = Arc::new(Mutex::new(View::default()));
    let stamps = Arc::new(Mutex::new(Vec::new()));
    let root = dir.path().to_owned();
    let (stop1, view1, root1) = (stop.clone(), view.clone(), root.clone());
    let driver = std::thread::spawn(move || {
        let bus = bus(&root1, rig_id, "replug_mcu");
        let mut node = McuNode::new(&bus, &config).unwrap();
        let mut last_absent_return: Option<Instant> = None;
        while !stop1.load(Ordering::SeqCst) {
            let absent_before = node.link().port_absent();
            COUNTING.with(|c| c.set(absent_before));
            node.step();
            COUNTING.with(|c| c.set(false));
            // The step that finds the path back opens the port (that may allocate).
            let absent = absent_before && node.link().port_absent();
            end_step(absent);
            let now = Instant::now();
            let mut v = view1.lock().unwrap();
            v.counters = *node.link().core().counters();
            v.state = Some(node.link_state());
            if absent {
                v.absent_steps += 1;
                if let Some(last) = last_absent_return {
                    v.absent_max_gap = v.absent_max_gap.max(now - last);
                }
                last_absent_return = Some(now);
            } else {
                last_absent_return = None;
            }
        }
    });
    let (stop2, stamps2) = (stop.clone(), stamps.clone());
    let collector = std::thread::spawn(move || {
        let bus = bus(&root, rig_id, "replug_test");
        let mut imu = bus.subscriber(&topics::IMU).unwrap();
        while !stop2.load(Ordering::SeqCst) {
            while let Ok(Some(s)) = imu.receive_copy() {
                stamps2.lock().unwrap().push(s.header.stamp_ns);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    });
    Rig {
        vmcu,
        stop,
        view,
        stamps,
        threads: vec![driver, collector],
        _dir: dir,
    }
}

impl Rig {
    /// Waits (at most `limit`, a generous guard against a hang, not a measure) until `n` IMU
    /// samples stamped after `after_ns` have arrived; returns the first one's stamp.
    fn samples_after(&self, after_ns: u64, n: usize, limit: Duration) -> Option<u64> {
        let end = Instant::now() + limit;
        while Instant::now() < end {
            {
                let stamps = self.stamps.lock().unwrap();
                let mut later = stamps.iter().filter(|&&s| s > after_ns);
                if later.clone().count() >= n {
                    return later.next().copied();
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    fn view(&self) -> View {
        *self.view.lock().unwrap()
    }
}

/// One unplug / replug cycle, judged on the clocks.
#[derive(Debug, Clone, Copy)]
struct Cycle {
    down_s: f64,
    /// Replug → first IMU frame the MCU put on the line to the host, µs of MCU time.
    mcu_us: u64,
    /// Replug (host time) → stamp of the first `pipebot/imu` sample after it, ns.
    sample_ns: u64,
    /// Replug (host time) → the link's open of the returned port, ns.
    open_ns: u64,
    /// Driver steps while the path was absent, and the longest gap between two.
    absent_steps: u64,
    absent_max_gap: Duration,
}

fn cycle(rig: &Rig, down: Duration) -> Cycle {
    let vmcu = &rig.vmcu;
    let view0 = rig.view();
    vmcu.unplug();
    std::thread::sleep(down);
    vmcu.replug().unwrap();
    let plug = *vmcu.plug_log().last().unwrap();
    assert!(plug.plugged);
    let first_stamp = rig
        .samples_after(plug.host_ns, 20, Duration::from_secs(30))
        .unwrap_or_else(|| {
            panic!(
                "no IMU stream after a replug following {down:?} down: {:?}",
                rig.view()
            )
        });
    let first_frame = vmcu
        .frame_log()
        .into_iter()
        .find(|f| {
            f.msg_type == MessageType::ImuBurst && f.delivered && f.start_sim_us > plug.sim_time_us
        })
        .expect("an IMU frame after the replug in the MCU's log");
    if std::env::var_os("REPLUG_TRACE").is_some() {
        let mut last = None;
        for f in vmcu
            .frame_log()
            .iter()
            .filter(|f| f.start_sim_us > plug.sim_time_us)
        {
            if last != Some(f.msg_type) {
                eprintln!(
                    "  {:>7.1} ms {:?} boot {}",
                    (f.start_sim_us - plug.sim_time_us) as f64 / 1e3,
                    f.msg_type,
                    f.boot_count
                );
                last = Some(f.msg_type);
            }
            if f.msg_type == MessageType::ImuBurst {
                break;
            }
        }
    }
    let view = rig.view();
    if std::env::var_os("REPLUG_TRACE").is_some() {
        let c = view.counters;
        eprintln!(
            "  returned +{:.1} ms opened +{:.1} ms attempts {} probes {}",
            (c.port_returned_ns as f64 - plug.host_ns as f64) / 1e6,
            (c.opened_ns as f64 - plug.host_ns as f64) / 1e6,
            c.open_attempts,
            c.port_probes
        );
    }
    assert_eq!(view.counters.port_returns, view0.counters.port_returns + 1);
    Cycle {
        down_s: down.as_secs_f64(),
        mcu_us: first_frame.start_sim_us - plug.sim_time_us,
        sample_ns: first_stamp - plug.host_ns,
        open_ns: view.counters.opened_ns.saturating_sub(plug.host_ns),
        absent_steps: view.absent_steps - view0.absent_steps,
        absent_max_gap: view.absent_max_gap,
    }
}

fn up(rig: &Rig) {
    let t0 = pipebot_link::monotonic_ns();
    assert!(
        rig.samples_after(t0, 50, Duration::from_secs(30)).is_some(),
        "the stream did not start: {:?}",
        rig.view()
    );
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn report(cycles: &[Cycle]) {
    for c in cycles {
        eprintln!(
            "down {:.1} s: IMU back after {:.0} ms (MCU clock), first sample stamped {:.0} ms \
             after the replug, port opened after {:.0} ms; {} driver steps while absent \
             (longest gap {:.1} ms)",
            c.down_s,
            c.mcu_us as f64 / 1e3,
            c.sample_ns as f64 / 1e6,
            c.open_ns as f64 / 1e6,
            c.absent_steps,
            c.absent_max_gap.as_secs_f64() * 1e3
        );
    }
    let mut mcu: Vec<f64> = cycles.iter().map(|c| c.mcu_us as f64 / 1e3).collect();
    let mut stamp: Vec<f64> = cycles.iter().map(|c| c.sample_ns as f64 / 1e6).collect();
    let mut open: Vec<f64> = cycles.iter().map(|c| c.open_ns as f64 / 1e6).collect();
    for v in [&mut mcu, &mut stamp, &mut open] {
        v.sort_by(f64::total_cmp);
    }
    eprintln!(
        "{} replugs: stream back (MCU clock) p50 {:.0} ms max {:.0} ms; first sample stamp p50 \
         {:.0} ms max {:.0} ms; port open p50 {:.0} ms max {:.0} ms",
        cycles.len(),
        percentile(&mcu, 0.5),
        percentile(&mcu, 1.0),
        percentile(&stamp, 0.5),
        percentile(&stamp, 1.0),
        percentile(&open, 0.5),
        percentile(&open, 1.0),
    );
}

fn check(c: &Cycle) {
    assert!(
        c.mcu_us < 1_000_000,
        "IMU stream back {} µs (MCU clock) after a replug following {} s down",
        c.mcu_us,
        c.down_s
    );
    assert!(
        c.sample_ns < 1_000_000_000,
        "first IMU sample stamped {} ns after a replug following {} s down",
        c.sample_ns,
        c.down_s
    );
}

#[test]
fn replugs_answered_within_a_second_whatever_the_down_time() {
    let rig = rig(true);
    up(&rig);
    let mut cycles = Vec::new();
    for down_s in [0.2, 2.0, 6.0] {
        let c = cycle(&rig, Duration::from_secs_f64(down_s));
        check(&c);
        cycles.push(c);
        up(&rig);
    }
    report(&cycles);
    let view = rig.view();
    // The driver thread kept ticking with the port gone: it ticks every 5 ms; one step per
    // 50 ms and no pause of a second leave room for a loaded machine.
    for c in &cycles[1..] {
        assert!(
            c.absent_steps as f64 >= c.down_s * 20.0 * 0.5,
            "{} steps in {} s with the port absent",
            c.absent_steps,
            c.down_s
        );
    }
    assert!(
        view.absent_max_gap < Duration::from_secs(1),
        "the driver thread stalled {:?} with the port absent",
        view.absent_max_gap
    );
    // Looking for the absent port cost a stat(2) per 50 ms, not an open per look.
    assert!(view.counters.port_probes > 0);
    assert!(
        view.counters.open_attempts <= view.counters.reconnects + 1 + 3 * 3,
        "{:?}",
        view.counters
    );
    assert_eq!(view.counters.port_returns, 3);
    assert_eq!(view.counters.reconnects, 3);
    assert_eq!(view.state, Some(LinkState::Up));
    classify();
    let (ours, iceoryx2) = (
        OURS.load(Ordering::Relaxed),
        ICEORYX2.load(Ordering::Relaxed),
    );
    eprintln!(
        "with the port absent: {ours} allocations by pipebot, {iceoryx2} by iceoryx2's \
         sample loans"
    );
    assert_eq!(
        ours, 0,
        "the driver thread allocated with the port absent (first backtrace above)"
    );
}

#[test]
fn a_port_back_while_the_bootloader_runs_is_answered_when_it_ends() {
    let rig = rig(false);
    up(&rig);
    let mut cycles = Vec::new();
    for down_s in [0.2, 2.0] {
        let c = cycle(&rig, Duration::from_secs_f64(down_s));
        check(&c);
        // Opened inside the 0.5 s window in which the Mega swallows bytes: the link sends
        // nothing before the hello (its first HelloRequest is due 600 ms after the open), and
        // the hello the firmware sends at the window's end brings the link up.
        assert!(
            c.open_ns < 500_000_000,
            "opened {} ns after the replug",
            c.open_ns
        );
        cycles.push(c);
        up(&rig);
    }
    report(&cycles);
    let stats = rig.vmcu.stats();
    assert_eq!(
        stats.rx_ignored_booting, 0,
        "bytes sent into the bootloader"
    );
    assert_eq!(stats.resets, 2);
}

#[test]
#[ignore = "a measurement (about 40 s): run with --ignored --nocapture"]
fn replug_latency_distribution() {
    let rig = rig(true);
    up(&rig);
    let downs = [0.2, 0.5, 1.0, 2.0];
    let mut cycles = Vec::new();
    for i in 0..20 {
        let c = cycle(&rig, Duration::from_secs_f64(downs[i % downs.len()]));
        check(&c);
        cycles.push(c);
        up(&rig);
    }
    report(&cycles);
}
