//! End-to-end latency of the driver thread: an IMU burst's frame bytes read from the
//! serial port → decoded sample → attitude → controller → the motor frame's bytes written, all
//! in one wake-up of the real [`McuNode`] against the virtual MCU over a pty, timed inside the
//! node with hdrhistogram ([`pipebot_node::ChainProbe`]); and the loop's period jitter (the
//! intervals between wake-ups that delivered IMU bursts, against the nominal period).
//!
//! In the same run, for reference at the same rate on the same CPU:
//! * **raw wake-up**: one iceoryx2 event (`notify` in one thread → `timed_wait` returning in
//!   another), time from just before the notify to just after the wake-up;
//! * **raw timer**: a thread sleeping to absolute deadlines at the rate, lateness of each
//!   wake-up.
//!
//! Each is measured idle and with a competing CPU load (a thread spinning on the other core),
//! at the BMI160's 200 Hz and 800 Hz. The driver thread, the listener and the sleeper run on
//! CPU 0, the load on CPU 1, the virtual MCU and the notifier where the scheduler puts them.
//! The table gives p50/p99/p99.9/max and the ratios the issue sets goals for: chain / raw
//! wake-up (goal ≤ 1.5 at p50 and p99) and loop jitter / raw timer jitter (goal ≤ 2 at p99).
//!
//! With `diag`, the same chain at 200 Hz side by side with and without the recorder
//! (every topic to an MCAP file, polled every 20 ms), the Foxglove server (every topic, polled
//! every 10 ms, with a WebSocket client subscribed to every channel reading all of it) and
//! eight diagnostic subscribers (each its own node, draining eight topics every 100 ms, as
//! `pipebot top` or `echo` do) attached, in alternating rounds; goal: the chain's p99 within
//! 10 % of the bare one.
//!
//! ```text
//! cargo bench -p pipebot-node --bench latency            # 10 s per case, about 3 min
//! PIPEBOT_BENCH_QUICK=1 cargo bench -p pipebot-node --bench latency   # 3 s per case
//! cargo bench -p pipebot-node --bench latency -- diag    # recorder, foxglove, 8 subscribers vs none
//! PIPEBOT_BENCH_FIFO=1 cargo bench -p pipebot-node --bench latency   # measured threads SCHED_FIFO 80
//! ```

use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use nix::sched::{CpuSet, sched_setaffinity};
use nix::unistd::Pid;
use pipebot_bus::{Bus, BusOptions, monotonic_ns};
use pipebot_config::Config;
use pipebot_controller::StartPipe;
use pipebot_foxglove::ServeOptions;
use pipebot_msgs::{LinkState, NavCommand, source, topics};
use pipebot_node::McuNode;
use pipebot_vmcu::{SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig};

/// CPU of the measured threads; the load runs on the other one.
const MEASURED_CPU: usize = 0;
const LOAD_CPU: usize = 1;

/// CPUs of the machine, read before any thread is pinned (a pinned thread's
/// `available_parallelism` is its mask's).
fn cpus() -> usize {
    static CPUS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *CPUS.get_or_init(|| thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Lets the calling thread run on every CPU again (threads inherit their creator's mask).
fn unpin() {
    let mut set = CpuSet::new();
    for cpu in 0..cpus() {
        let _ = set.set(cpu);
    }
    let _ = sched_setaffinity(Pid::from_raw(0), &set);
}

/// With `PIPEBOT_BENCH_FIFO=1`, the measured threads run SCHED_FIFO at priority 80, as the
/// installed configuration runs the driver thread (`realtime.driver_priority`); needs root or
/// an RLIMIT_RTPRIO, else it says so once and runs normally.
fn realtime() {
    if std::env::var("PIPEBOT_BENCH_FIFO").is_ok_and(|v| v == "1") && !set_fifo(80) {
        static WARNED: AtomicBool = AtomicBool::new(false);
        if !WARNED.swap(true, Ordering::Relaxed) {
            eprintln!("SCHED_FIFO refused (not root, no RLIMIT_RTPRIO): normal scheduling");
        }
    }
}

#[allow(unsafe_code)] // FFI: sched_setscheduler has no safe wrapper in libc or nix.
fn set_fifo(priority: i32) -> bool {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param that outlives the call; pid 0 is this thread.
    // RESET_ON_FORK: threads it starts (the diagnostics) run normally.
    unsafe {
        libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param) == 0
    }
}

fn pin(cpu: usize) {
    let mut set = CpuSet::new();
    if set.set(cpu).is_ok() {
        // Best effort: a machine with one CPU, or a cpuset without this one, runs unpinned.
        let _ = sched_setaffinity(Pid::from_raw(0), &set);
    }
}

fn hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}

/// A thread spinning on `LOAD_CPU` while it lives.
struct Load {
    stop: Arc<AtomicBool>,
    handle: Option<thread::JoinHandle<()>>,
}

impl Load {
    fn start(on: bool) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let handle = on.then(|| {
            let stop = stop.clone();
            thread::spawn(move || {
                pin(LOAD_CPU);
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    for i in 0..10_000u64 {
                        x = black_box(x.wrapping_mul(6364136223846793005).wrapping_add(i));
                    }
                }
                black_box(x);
            })
        });
        Self { stop, handle }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// A fresh bus for one case.
fn bus_options(tag: &str, dir: &tempfile::TempDir) -> BusOptions {
    BusOptions {
        root: Some(dir.path().join("bus")),
        prefix: Some(format!("pblat{}{tag}_", std::process::id())),
        ..BusOptions::new("bench")
    }
}

struct Chain {
    chain: Histogram<u64>,
    jitter: Histogram<u64>,
}

/// Diagnostic load on the bus of the chain: the recorder, the Foxglove server with a client
/// and eight subscribers, each in a thread of its own, until dropped.
/// Reads a diagnostic subscriber's queue empty, as a tool does; returns the samples read.
fn drain<T: pipebot_msgs::BusMessage>(sub: &mut pipebot_bus::Subscriber<T>) -> u64 {
    let mut n = 0;
    while let Ok(Some(_)) = sub.receive_copy() {
        n += 1;
    }
    n
}

struct Diagnostics {
    stop: Arc<AtomicBool>,
    threads: Vec<thread::JoinHandle<u64>>,
}

impl Diagnostics {
    fn start(opts: &BusOptions, dir: &std::path::Path) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        {
            let (opts, stop, path) = (opts.named("recorder"), stop.clone(), dir.join("rec.mcap"));
            threads.push(thread::spawn(move || {
                unpin();
                let bus = Bus::open(&opts).expect("recorder bus");
                let mut rec = pipebot_recorder::Recorder::start(
                    &bus,
                    &[],
                    pipebot_recorder::RecordOptions::new(path),
                )
                .expect("recorder");
                while !stop.load(Ordering::Relaxed) {
                    let _ = rec.poll();
                    thread::sleep(Duration::from_millis(20));
                }
                rec.finish().written()
            }));
        }
        {
            let (opts, stop) = (opts.named("foxglove"), stop.clone());
            threads.push(thread::spawn(move || {
                unpin();
                let bus = Bus::open(&opts).expect("foxglove bus");
                let any_port = "127.0.0.1:0".parse().expect("address");
                let mut server =
                    pipebot_foxglove::FoxgloveServer::start(&bus, ServeOptions::new(any_port))
                        .expect("foxglove server");
                let client = pipebot_foxglove::client::Client::subscribe_all(server.local_addr())
                    .expect("foxglove client");
                while !stop.load(Ordering::Relaxed) {
                    let _ = server.poll();
                    thread::sleep(Duration::from_millis(10));
                }
                let got = client.finish().expect("the client read");
                let stats = server.finish();
                let received: u64 = got.counts.values().map(|c| c.messages).sum();
                let wrong: u64 = got.counts.values().map(|c| c.wrong_time).sum();
                assert!(
                    received > 0,
                    "the Foxglove client received nothing: {stats:?}"
                );
                assert_eq!(wrong, 0, "log times not the samples' stamps");
                received
            }));
        }
        for i in 0..8 {
            let (opts, stop) = (opts.named(&format!("diag{i}")), stop.clone());
            threads.push(thread::spawn(move || {
                unpin();
                let bus = Bus::open(&opts).expect("diagnostic bus");
                let mut imu = bus.subscriber(&topics::IMU).expect("sub");
                let mut att = bus.subscriber(&topics::ATTITUDE).expect("sub");
                let mut wheels = bus.subscriber(&topics::WHEELS).expect("sub");
                let mut range = bus.subscriber(&topics::RANGE).expect("sub");
                let mut cmd = bus.subscriber(&topics::MOTOR_CMD).expect("sub");
                let mut status = bus.subscriber(&topics::CONTROLLER_STATUS).expect("sub");
                let mut link = bus.subscriber(&topics::LINK).expect("sub");
                let mut nav = bus.subscriber(&topics::NAV).expect("sub");
                let mut n = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    n += drain(&mut imu)
                        + drain(&mut att)
                        + drain(&mut wheels)
                        + drain(&mut range)
                        + drain(&mut cmd)
                        + drain(&mut status)
                        + drain(&mut link)
                        + drain(&mut nav);
                    thread::sleep(Duration::from_millis(100));
                }
                n
            }));
        }
        Self { stop, threads }
    }
}

impl Drop for Diagnostics {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let received: u64 = self.threads.drain(..).map(|t| t.join().unwrap_or(0)).sum();
        assert!(received > 0, "the diagnostics received nothing");
    }
}

/// The real driver thread with the controller in it against the virtual MCU at `odr_hz`
/// (with the recorder and eight diagnostic subscribers attached when `diag`).
fn chain(odr_hz: u32, secs: f64, diag: bool) -> Chain {
    // In a thread of its own: it pins itself, and the caller stays free.
    thread::spawn(move || chain_on_this_thread(odr_hz, secs, diag))
        .join()
        .expect("chain thread")
}

fn chain_on_this_thread(odr_hz: u32, secs: f64, diag: bool) -> Chain {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut config = Config::default();
    config.imu.odr_hz = odr_hz;
    config.control.rate_hz = f64::from(odr_hz);
    config.motor.arm_without_watchdog = true;
    let vmcu = VirtualMcu::spawn(
        VmcuConfig::from_config(&config),
        Box::new(SimplePlant::new(SimplePlantParams::from_config(&config))),
    )
    .expect("spawn the virtual MCU");
    config.link.port = vmcu.port_path().display().to_string();
    let opts = bus_options(&format!("c{odr_hz}{}", u8::from(diag)), &dir);
    let bus = Bus::open(&opts).expect("bus");
    let mut node = McuNode::with_controller(&bus, &config, StartPipe::of(None)).expect("node");
    let mut nav_pub = bus
        .publisher(&topics::NAV, source::id(source::NAVIGATOR, 0))
        .expect("nav publisher");
    pin(MEASURED_CPU);
    realtime();
    node.enable_probe(f64::from(odr_hz));
    let hold = |now| NavCommand::hold_here(now, 14.0 * 0.0254);
    // Up and streaming first (the handshake and the IMU's configuration), then a warm-up.
    let t0 = Instant::now();
    let mut warm_until = None;
    let mut last_nav = Instant::now() - Duration::from_secs(1);
    loop {
        node.step();
        if last_nav.elapsed() >= Duration::from_millis(20) {
            last_nav = Instant::now();
            let _ = nav_pub.publish(hold(monotonic_ns()));
        }
        if warm_until.is_none() && node.link_state() == LinkState::Up {
            warm_until = Some(Instant::now() + Duration::from_secs(1));
        }
        if warm_until.is_some_and(|w| Instant::now() >= w) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the link did not come up"
        );
    }
    let diagnostics = diag.then(|| Diagnostics::start(&opts, dir.path()));
    // Their subscriptions are made before the measurement starts.
    let settle = Instant::now() + Duration::from_millis(500);
    while Instant::now() < settle {
        node.step();
    }
    if let Some(p) = node.probe_mut() {
        p.reset();
    }
    let end = Instant::now() + Duration::from_secs_f64(secs);
    while Instant::now() < end {
        node.step();
        if last_nav.elapsed() >= Duration::from_millis(20) {
            last_nav = Instant::now();
            let _ = nav_pub.publish(hold(monotonic_ns()));
        }
    }
    let p = node.probe_mut().expect("enabled").clone();
    drop(diagnostics);
    vmcu.stop();
    Chain {
        chain: p.chain_ns,
        jitter: p.jitter_ns,
    }
}

/// One iceoryx2 event between two threads at `rate_hz`: notify → wake-up, ns.
fn raw_wakeup(rate_hz: u32, secs: f64) -> Histogram<u64> {
    let dir = tempfile::tempdir().expect("temp dir");
    let opts = bus_options(&format!("w{rate_hz}"), &dir);
    let config = opts.iceoryx2_config().expect("config");
    let sent = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let name: ServiceName = "bench/wakeup".try_into().expect("service name");
    let ready = Arc::new(AtomicBool::new(false));
    let listener = {
        let (config, sent, stop, ready, name) = (
            config.clone(),
            sent.clone(),
            stop.clone(),
            ready.clone(),
            name,
        );
        thread::spawn(move || {
            pin(MEASURED_CPU);
            realtime();
            let node = NodeBuilder::new()
                .config(&config)
                .create::<ipc::Service>()
                .expect("node");
            let event = node
                .service_builder(&name)
                .event()
                .open_or_create()
                .expect("event service");
            let listener = event.listener_builder().create().expect("listener");
            ready.store(true, Ordering::Release);
            let mut h = hist();
            while !stop.load(Ordering::Relaxed) {
                if let Ok(n) = listener.timed_wait(|_| {}, Duration::from_millis(100))
                    && n > 0
                {
                    let woke = monotonic_ns();
                    h.saturating_record(woke.saturating_sub(sent.load(Ordering::Acquire)).max(1));
                }
            }
            h
        })
    };
    while !ready.load(Ordering::Acquire) {
        thread::sleep(Duration::from_millis(1));
    }
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .expect("node");
    let event = node
        .service_builder(&name)
        .event()
        .open_or_create()
        .expect("event service");
    let notifier = event.notifier_builder().create().expect("notifier");
    let period = Duration::from_secs_f64(1.0 / f64::from(rate_hz));
    let end = Instant::now() + Duration::from_secs_f64(secs);
    let mut next = Instant::now();
    while Instant::now() < end {
        next += period;
        thread::sleep(next.saturating_duration_since(Instant::now()));
        sent.store(monotonic_ns(), Ordering::Release);
        let _ = notifier.notify();
    }
    stop.store(true, Ordering::Relaxed);
    listener.join().expect("listener thread")
}

/// A thread sleeping to absolute deadlines at `rate_hz`: the lateness of each wake-up, ns.
fn raw_timer(rate_hz: u32, secs: f64) -> Histogram<u64> {
    thread::spawn(move || {
        pin(MEASURED_CPU);
        realtime();
        let mut h = hist();
        let period = Duration::from_secs_f64(1.0 / f64::from(rate_hz));
        let end = Instant::now() + Duration::from_secs_f64(secs);
        let mut next = Instant::now();
        while Instant::now() < end {
            next += period;
            thread::sleep(next.saturating_duration_since(Instant::now()));
            let late = Instant::now().saturating_duration_since(next);
            h.saturating_record((late.as_nanos() as u64).max(1));
        }
        h
    })
    .join()
    .expect("timer thread")
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn row(name: &str, h: &Histogram<u64>) {
    println!(
        "| {name:<34} | {:>8} | {:>8.1} | {:>8.1} | {:>8.1} | {:>8.1} |",
        h.len(),
        us(h.value_at_quantile(0.5)),
        us(h.value_at_quantile(0.99)),
        us(h.value_at_quantile(0.999)),
        us(h.max()),
    );
}

fn ratio(a: &Histogram<u64>, b: &Histogram<u64>, q: f64) -> f64 {
    a.value_at_quantile(q) as f64 / b.value_at_quantile(q).max(1) as f64
}

fn main() {
    let _ = cpus();
    let quick = std::env::var("PIPEBOT_BENCH_QUICK").is_ok_and(|v| v == "1")
        || std::env::args().any(|a| a == "--quick");
    let secs = if quick { 3.0 } else { 10.0 };
    if std::env::args().any(|a| a == "diag") {
        return diag_main(secs);
    }
    let cpus = cpus();
    println!(
        "# pipebot driver-thread latency, {secs} s per case, {cpus} CPUs (measured on CPU {MEASURED_CPU}, load on CPU {LOAD_CPU}), µs"
    );
    let mut summary = Vec::new();
    for odr in [200u32, 800] {
        for load in [false, true] {
            let what = if load { "loaded" } else { "idle" };
            let c = {
                let _l = Load::start(load);
                chain(odr, secs, false)
            };
            let w = {
                let _l = Load::start(load);
                raw_wakeup(odr, secs)
            };
            let t = {
                let _l = Load::start(load);
                raw_timer(odr, secs)
            };
            println!();
            println!("## {odr} Hz, {what}");
            println!(
                "| {:<34} | {:>8} | {:>8} | {:>8} | {:>8} | {:>8} |",
                "", "samples", "p50", "p99", "p99.9", "max"
            );
            println!(
                "|{:-<36}|{:-<10}|{:-<10}|{:-<10}|{:-<10}|{:-<10}|",
                "", "", "", "", "", ""
            );
            row("chain: IMU bytes read → motor written", &c.chain);
            row("raw iceoryx2 event wake-up", &w);
            row("loop period jitter", &c.jitter);
            row("raw timer wake-up lateness", &t);
            summary.push((
                odr,
                what,
                ratio(&c.chain, &w, 0.5),
                ratio(&c.chain, &w, 0.99),
                ratio(&c.jitter, &t, 0.99),
            ));
        }
    }
    println!();
    println!("## ratios (goals: chain/wake-up ≤ 1.5 at p50 and p99; jitter/timer ≤ 2 at p99)");
    println!("| case | chain/wake-up p50 | chain/wake-up p99 | jitter/timer p99 |");
    println!("|---|---|---|---|");
    for (odr, what, a, b, c) in summary {
        println!("| {odr} Hz {what} | {a:.2} | {b:.2} | {c:.2} |");
    }
}

/// The chain with and without the recorder, the Foxglove server with a client subscribed to
/// everything, and eight diagnostic subscribers, alternating.
fn diag_main(secs: f64) {
    let rounds = 3;
    let (mut bare, mut loaded) = (hist(), hist());
    for _ in 0..rounds {
        bare.add(chain(200, secs, false).chain)
            .expect("same bounds");
        loaded
            .add(chain(200, secs, true).chain)
            .expect("same bounds");
    }
    let cpus = cpus();
    println!("# chain at 200 Hz, {rounds} alternating rounds of {secs} s each, {cpus} CPUs, µs");
    println!(
        "| {:<34} | {:>8} | {:>8} | {:>8} | {:>8} | {:>8} |",
        "", "samples", "p50", "p99", "p99.9", "max"
    );
    println!(
        "|{:-<36}|{:-<10}|{:-<10}|{:-<10}|{:-<10}|{:-<10}|",
        "", "", "", "", "", ""
    );
    row("no diagnostics", &bare);
    row("recorder, foxglove, 8 subscribers", &loaded);
    println!(
        "p99 ratio (goal < 1.10): {:.3}; p50 ratio {:.3}",
        ratio(&loaded, &bare, 0.99),
        ratio(&loaded, &bare, 0.5)
    );
}
