//! One bus hop between two processes: publish → (event wake-up | polling) → receive.
//!
//! Five variants, side by side in the criterion group `bus_hop`:
//!
//! | bench            | transport                                                        |
//! |------------------|------------------------------------------------------------------|
//! | `raw_polled`     | raw iceoryx2 publish-subscribe, receiver spins on `receive()`    |
//! | `raw_event`      | raw iceoryx2, `send()` + `notify()`, receiver in `timed_wait`    |
//! | `wrapper_polled` | `pipebot_bus::Publisher::publish` / `Subscriber::receive` spinning |
//! | `wrapper_event`  | `publish` (notifies) / `subscriber_with_wakeup` + `wait`         |
//! | `uds`            | a `std::os::unix::net::UnixStream`, blocking 64-byte read/write  |
//!
//! The payload is always 64 bytes (`ImuSample`; the socket sends 64 bytes holding its id and
//! flags). The bench binary re-executes itself
//! (`PIPEBOT_BENCH_ROLE=echo`) as the echo peer: the peer receives on `…/ping` and sends the
//! sample back on `…/pong`; the parent times round trips and reports a hop as RTT/2
//! (criterion's numbers are already halved). The raw services get the same QoS as the wrapper's
//! topics (`topics::IMU`'s: buffer 32, history 1, safe overflow; events with 16 listeners), so
//! a wrapper/raw difference is the wrapper's own code. Each variant runs on a fresh bus
//! (a temporary root and a `pbbench<pid>_` prefix), its peer starts when its bench starts and
//! stops (stop sample, closed socket or closed stdin) when it ends.
//!
//! After criterion's part (which reports means), every round trip of a fixed count (20 000
//! after 2 000 warm-up; quick mode 5 000 after 500) is recorded in an hdrhistogram and a table with p50/p99/p99.9 of the
//! one-way hop and the wrapper/raw ratios is printed to stdout.
//!
//! # Running
//!
//! ```text
//! cargo bench -p pipebot-bus --bench hop                      # full, about 1 min
//! PIPEBOT_BENCH_QUICK=1 cargo bench -p pipebot-bus --bench hop   # quick, < 30 s
//! cargo bench -p pipebot-bus --bench hop -- --quick          # same quick mode
//! cargo bench -p pipebot-bus --bench hop -- event            # only the variants matching "event"
//! ```
//!
//! Environment: `PIPEBOT_BENCH_QUICK=1` (short run), `PIPEBOT_BENCH_PIN=0` (do not pin the
//! parent and the peer to different CPUs), `PIPEBOT_BENCH_HIST=N` (round trips recorded per
//! variant in the histogram pass; 0 skips it).
//!
//! # Noise
//!
//! The polled variants spin in *both* processes: they need two free cores and are only
//! meaningful when the parent and the peer run on different CPUs (the bench pins them to the
//! first two CPUs it may use, with `sched_setaffinity`). On a loaded machine (e.g. 2 cores
//! shared with a compiler) a spinning process loses its CPU for whole scheduler slices, which
//! shows as milliseconds in p99/p99.9 and inflates the means; the event and socket variants
//! additionally pay the wake-up of a sleeping thread, which grows when the CPU is busy. Compare
//! the variants of one run, not runs of different days, and look at p50 before the tails.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use criterion::Criterion;
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use pipebot_bus::{Bus, BusOptions, Ipc, Publisher, Subscriber};
use pipebot_msgs::topics::IMU;
use pipebot_msgs::{ImuSample, Topic};

const ENV_ROLE: &str = "PIPEBOT_BENCH_ROLE";
const ENV_VARIANT: &str = "PIPEBOT_BENCH_VARIANT";
const ENV_ROOT: &str = "PIPEBOT_BENCH_ROOT";
const ENV_PREFIX: &str = "PIPEBOT_BENCH_PREFIX";
const ENV_SOCKET: &str = "PIPEBOT_BENCH_SOCKET";
const ENV_CPU: &str = "PIPEBOT_BENCH_CPU";
const ENV_QUICK: &str = "PIPEBOT_BENCH_QUICK";
const ENV_PIN: &str = "PIPEBOT_BENCH_PIN";
const ENV_HIST: &str = "PIPEBOT_BENCH_HIST";

/// `ImuSample::flags` of the sample that tells the peer to stop.
const STOP: u32 = 0x5354_4f50;
/// A round trip taking longer than this means the peer is gone: fail instead of hanging.
const TIMEOUT: Duration = Duration::from_secs(10);
/// How long an event wait blocks before checking for stop/timeout.
const WAIT_SLICE: Duration = Duration::from_millis(100);
/// Spins between two stop/timeout checks of a polling receiver.
const SPIN_CHECK: u32 = 4096;

/// Wrapper topics: pipebot's IMU QoS on bench-only names.
const WRAP_POLLED_PING: Topic<ImuSample> = Topic::new("bench/wrapper/polled/ping", IMU.qos);
const WRAP_POLLED_PONG: Topic<ImuSample> = Topic::new("bench/wrapper/polled/pong", IMU.qos);
const WRAP_EVENT_PING: Topic<ImuSample> = Topic::new("bench/wrapper/event/ping", IMU.qos);
const WRAP_EVENT_PONG: Topic<ImuSample> = Topic::new("bench/wrapper/event/pong", IMU.qos);
/// Listeners of the raw event services, as in the wrapper's `open_event`.
const RAW_MAX_LISTENERS: usize = 16;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Variant {
    RawPolled,
    RawEvent,
    WrapperPolled,
    WrapperEvent,
    Uds,
}

impl Variant {
    const ALL: [Variant; 5] = [
        Variant::RawPolled,
        Variant::RawEvent,
        Variant::WrapperPolled,
        Variant::WrapperEvent,
        Variant::Uds,
    ];

    fn name(self) -> &'static str {
        match self {
            Variant::RawPolled => "raw_polled",
            Variant::RawEvent => "raw_event",
            Variant::WrapperPolled => "wrapper_polled",
            Variant::WrapperEvent => "wrapper_event",
            Variant::Uds => "uds",
        }
    }

    fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }
}

/// The 64-byte payload: the round trip's id in `header.stamp_ns` (which the wrapper leaves
/// alone; it overwrites `seq` and `source`), `flags` = [`STOP`] to end the peer.
fn message(id: u64, flags: u32) -> ImuSample {
    let mut m = ImuSample {
        flags,
        ..Default::default()
    };
    m.header.stamp_ns = id;
    m
}

// ---------------------------------------------------------------------------------------------
// Endpoints: one side of a ping/pong pair.

/// One process's side of a bus variant: sends on one service, receives on the other.
trait Endpoint {
    fn send(&mut self, msg: ImuSample);
    fn try_recv(&mut self) -> Option<ImuSample>;
    /// Blocks until a wake-up or `timeout`; returns whether a wake-up came.
    fn wait(&mut self, timeout: Duration) -> bool;
    fn evented(&self) -> bool;
}

/// Raw iceoryx2 ports (fields drop in order: ports before the node).
struct RawEnd {
    tx: IoxPublisher<Ipc, ImuSample, ()>,
    rx: IoxSubscriber<Ipc, ImuSample, ()>,
    notifier: Option<Notifier<Ipc>>,
    listener: Option<Listener<Ipc>>,
    _node: Node<Ipc>,
}

fn service(name: &str) -> ServiceName {
    ServiceName::new(name).expect("service name")
}

impl RawEnd {
    fn open(options: &BusOptions, tx: &str, rx: &str, evented: bool) -> Self {
        let config = options.iceoryx2_config().expect("iceoryx2 config");
        let node = NodeBuilder::new()
            .name(&NodeName::new(&options.node_name).expect("node name"))
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .expect("create raw iceoryx2 node");
        let q = IMU.qos;
        let pubsub = |name: &str| {
            node.service_builder(&service(name))
                .publish_subscribe::<ImuSample>()
                .subscriber_max_buffer_size(q.buffer)
                .history_size(q.history)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .max_nodes(q.max_nodes)
                .subscriber_max_borrowed_samples(q.max_borrowed)
                .enable_safe_overflow(q.safe_overflow)
                .open_or_create()
                .expect("open raw publish-subscribe service")
        };
        let event = |name: &str| {
            node.service_builder(&service(name))
                .event()
                .max_notifiers(q.max_publishers.max(2))
                .max_listeners(RAW_MAX_LISTENERS)
                .max_nodes(q.max_nodes)
                .open_or_create()
                .expect("open raw event service")
        };
        let tx_port = pubsub(tx)
            .publisher_builder()
            .create()
            .expect("raw publisher");
        let rx_port = pubsub(rx)
            .subscriber_builder()
            .create()
            .expect("raw subscriber");
        let (notifier, listener) = if evented {
            (
                Some(event(tx).notifier_builder().create().expect("raw notifier")),
                Some(event(rx).listener_builder().create().expect("raw listener")),
            )
        } else {
            (None, None)
        };
        Self {
            tx: tx_port,
            rx: rx_port,
            notifier,
            listener,
            _node: node,
        }
    }
}

impl Endpoint for RawEnd {
    fn send(&mut self, msg: ImuSample) {
        self.tx
            .loan_uninit()
            .expect("raw loan")
            .write_payload(msg)
            .send()
            .expect("raw send");
        if let Some(n) = &self.notifier {
            n.notify().expect("raw notify");
        }
    }

    fn try_recv(&mut self) -> Option<ImuSample> {
        self.rx
            .receive()
            .expect("raw receive")
            .map(|s| *s.payload())
    }

    fn wait(&mut self, timeout: Duration) -> bool {
        let mut woken = false;
        self.listener
            .as_ref()
            .expect("raw listener")
            .timed_wait(|_| woken = true, timeout)
            .expect("raw timed_wait");
        woken
    }

    fn evented(&self) -> bool {
        self.listener.is_some()
    }
}

/// pipebot-bus ports (fields drop in order: ports before the bus).
struct WrapEnd {
    tx: Publisher<ImuSample>,
    rx: Subscriber<ImuSample>,
    evented: bool,
    _bus: Bus,
}

impl WrapEnd {
    fn open(
        options: &BusOptions,
        tx: &Topic<ImuSample>,
        rx: &Topic<ImuSample>,
        evented: bool,
        source: u32,
    ) -> Self {
        let bus = Bus::open(options).expect("open the bus");
        let tx = bus.publisher(tx, source).expect("wrapper publisher");
        let rx = if evented {
            bus.subscriber_with_wakeup(rx)
        } else {
            bus.subscriber(rx)
        }
        .expect("wrapper subscriber");
        Self {
            tx,
            rx,
            evented,
            _bus: bus,
        }
    }
}

impl Endpoint for WrapEnd {
    fn send(&mut self, msg: ImuSample) {
        self.tx.publish(msg).expect("wrapper publish");
    }

    fn try_recv(&mut self) -> Option<ImuSample> {
        self.rx
            .receive()
            .expect("wrapper receive")
            .map(|s| *s.payload())
    }

    fn wait(&mut self, timeout: Duration) -> bool {
        self.rx.wait(timeout).expect("wrapper wait")
    }

    fn evented(&self) -> bool {
        self.evented
    }
}

// ---------------------------------------------------------------------------------------------
// Links: blocking send/receive of one 64-byte message, whatever the transport.

trait Link {
    fn send(&mut self, msg: &ImuSample);
    /// The next message; `None` once `give_up` (called now and then while waiting) says so,
    /// or the other side is gone.
    fn recv(&mut self, give_up: &mut dyn FnMut() -> bool) -> Option<ImuSample>;
}

/// A bus endpoint made blocking: spinning when polled, sleeping in the listener when evented.
struct BusLink<E> {
    ep: E,
    /// A wake-up came and the queue has not been seen empty since.
    maybe_more: bool,
}

impl<E: Endpoint> Link for BusLink<E> {
    fn send(&mut self, msg: &ImuSample) {
        self.ep.send(*msg);
    }

    fn recv(&mut self, give_up: &mut dyn FnMut() -> bool) -> Option<ImuSample> {
        if self.ep.evented() {
            // Sleep, then receive: the wake-up is consumed before the sample is taken, so the
            // next wait blocks until the next sample's notification.
            loop {
                if self.maybe_more {
                    if let Some(m) = self.ep.try_recv() {
                        return Some(m);
                    }
                    self.maybe_more = false;
                }
                if !self.ep.wait(WAIT_SLICE) && give_up() {
                    return None;
                }
                // Also after a timeout: look once more in case a wake-up was lost.
                self.maybe_more = true;
            }
        } else {
            let mut spins: u32 = 0;
            loop {
                if let Some(m) = self.ep.try_recv() {
                    return Some(m);
                }
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(SPIN_CHECK) && give_up() {
                    return None;
                }
                std::hint::spin_loop();
            }
        }
    }
}

/// A Unix-domain stream socket carrying the same 64 bytes.
struct UdsLink {
    stream: UnixStream,
    buf: [u8; 64],
}

impl UdsLink {
    fn new(stream: UnixStream) -> Self {
        Self {
            stream,
            buf: [0; 64],
        }
    }
}

impl Link for UdsLink {
    fn send(&mut self, msg: &ImuSample) {
        self.buf[..8].copy_from_slice(&msg.header.stamp_ns.to_le_bytes());
        self.buf[8..12].copy_from_slice(&msg.flags.to_le_bytes());
        self.stream.write_all(&self.buf).expect("socket write");
    }

    fn recv(&mut self, _give_up: &mut dyn FnMut() -> bool) -> Option<ImuSample> {
        // Blocking; the parent's read timeout and the peer's shutdown-on-stdin-EOF end it.
        self.stream.read_exact(&mut self.buf).ok()?;
        Some(message(
            u64::from_le_bytes(self.buf[..8].try_into().expect("8 bytes")),
            u32::from_le_bytes(self.buf[8..12].try_into().expect("4 bytes")),
        ))
    }
}

// ---------------------------------------------------------------------------------------------
// The echo peer (child process).

fn peer_main() {
    let variant = std::env::var(ENV_VARIANT)
        .ok()
        .and_then(|v| Variant::from_name(&v))
        .expect("PIPEBOT_BENCH_VARIANT names a variant");
    if let Some(cpu) = std::env::var(ENV_CPU).ok().and_then(|c| c.parse().ok()) {
        pin_to(cpu);
    }
    let stop = Arc::new(AtomicBool::new(false));

    let mut link: Box<dyn Link> = match variant {
        Variant::Uds => {
            let path = std::env::var(ENV_SOCKET).expect("PIPEBOT_BENCH_SOCKET");
            let stream = UnixStream::connect(&path).expect("connect to the parent's socket");
            let shutdown = stream.try_clone().expect("clone the socket");
            watch_stdin(stop.clone(), Some(shutdown));
            Box::new(UdsLink::new(stream))
        }
        v => {
            watch_stdin(stop.clone(), None);
            let options = bus_options_from_env(&format!("bench-peer-{}", v.name()));
            open_link(v, &options, Side::Peer)
        }
    };
    println!("ready");
    std::io::stdout().flush().expect("flush stdout");

    let mut give_up = || stop.load(Ordering::Relaxed);
    while let Some(m) = link.recv(&mut give_up) {
        if m.flags == STOP {
            break;
        }
        link.send(&m);
    }
}

/// Ends the peer when the parent closes our stdin (or dies).
fn watch_stdin(stop: Arc<AtomicBool>, socket: Option<UnixStream>) {
    std::thread::spawn(move || {
        let mut sink = Vec::new();
        let _ = std::io::stdin().read_to_end(&mut sink);
        stop.store(true, Ordering::Relaxed);
        if let Some(s) = socket {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
    });
}

fn bus_options_from_env(node_name: &str) -> BusOptions {
    BusOptions {
        root: Some(PathBuf::from(
            std::env::var(ENV_ROOT).expect("PIPEBOT_BENCH_ROOT"),
        )),
        prefix: Some(std::env::var(ENV_PREFIX).expect("PIPEBOT_BENCH_PREFIX")),
        node_name: node_name.to_owned(),
        cleanup_dead_nodes: true,
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Side {
    /// Sends on ping, receives on pong.
    Parent,
    /// Receives on ping, sends on pong.
    Peer,
}

fn open_link(variant: Variant, options: &BusOptions, side: Side) -> Box<dyn Link> {
    let source = pipebot_msgs::source::id(pipebot_msgs::source::SIM, side as u16);
    let orient = |ping: &'static str, pong: &'static str| match side {
        Side::Parent => (ping, pong),
        Side::Peer => (pong, ping),
    };
    let orient_t = |ping: Topic<ImuSample>, pong: Topic<ImuSample>| match side {
        Side::Parent => (ping, pong),
        Side::Peer => (pong, ping),
    };
    match variant {
        Variant::RawPolled => {
            let (tx, rx) = orient("bench/raw/polled/ping", "bench/raw/polled/pong");
            bus_link(RawEnd::open(options, tx, rx, false))
        }
        Variant::RawEvent => {
            let (tx, rx) = orient("bench/raw/event/ping", "bench/raw/event/pong");
            bus_link(RawEnd::open(options, tx, rx, true))
        }
        Variant::WrapperPolled => {
            let (tx, rx) = orient_t(WRAP_POLLED_PING, WRAP_POLLED_PONG);
            bus_link(WrapEnd::open(options, &tx, &rx, false, source))
        }
        Variant::WrapperEvent => {
            let (tx, rx) = orient_t(WRAP_EVENT_PING, WRAP_EVENT_PONG);
            bus_link(WrapEnd::open(options, &tx, &rx, true, source))
        }
        Variant::Uds => unreachable!("the socket link is not a bus link"),
    }
}

fn bus_link<E: Endpoint + 'static>(ep: E) -> Box<dyn Link> {
    Box::new(BusLink {
        ep,
        maybe_more: false,
    })
}

// ---------------------------------------------------------------------------------------------
// The parent: peers, round trips, criterion, histograms.

struct Env {
    dir: tempfile::TempDir,
    options: BusOptions,
    peer_cpu: Option<usize>,
}

impl Drop for Env {
    /// iceoryx2 keeps a 16-byte `…global_mgmt` segment per prefix in /dev/shm after its last
    /// node is gone; the prefix is this run's own, so remove whatever is left under it.
    fn drop(&mut self) {
        let Some(prefix) = &self.options.prefix else {
            return;
        };
        let Ok(entries) = std::fs::read_dir("/dev/shm") else {
            return;
        };
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix.as_str()) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// A running echo peer and the parent's side of its link.
struct Peer {
    variant: Variant,
    link: Option<Box<dyn Link>>,
    child: Child,
    stdin: Option<ChildStdin>,
    next_id: u64,
}

impl Peer {
    fn spawn(env: &Env, variant: Variant) -> Self {
        let mut cmd = Command::new(std::env::current_exe().expect("current_exe"));
        cmd.env(ENV_ROLE, "echo")
            .env(ENV_VARIANT, variant.name())
            .env(ENV_ROOT, env.options.root.as_ref().expect("bus root"))
            .env(ENV_PREFIX, env.options.prefix.as_ref().expect("bus prefix"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        if let Some(cpu) = env.peer_cpu {
            cmd.env(ENV_CPU, cpu.to_string());
        }
        // The parent's ports exist before the peer's, so neither side's first sample can go
        // to a service without its subscriber.
        let (link, listener) = match variant {
            Variant::Uds => {
                let path = env.dir.path().join("uds.sock");
                let _ = std::fs::remove_file(&path);
                let listener = UnixListener::bind(&path).expect("bind the bench socket");
                cmd.env(ENV_SOCKET, &path);
                (None, Some(listener))
            }
            v => {
                let options = env.options.named(&format!("bench-parent-{}", v.name()));
                (Some(open_link(v, &options, Side::Parent)), None)
            }
        };
        let mut child = cmd.spawn().expect("spawn the echo peer");
        let link = match listener {
            Some(l) => {
                let (stream, _) = l.accept().expect("accept the peer's connection");
                stream
                    .set_read_timeout(Some(TIMEOUT))
                    .expect("socket timeout");
                Box::new(UdsLink::new(stream)) as Box<dyn Link>
            }
            None => link.expect("bus link"),
        };
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("peer stdout"))
            .read_line(&mut line)
            .expect("read the peer's ready line");
        assert_eq!(
            line.trim(),
            "ready",
            "echo peer of {} failed",
            variant.name()
        );
        let stdin = child.stdin.take();
        Self {
            variant,
            link: Some(link),
            child,
            stdin,
            next_id: 1,
        }
    }

    /// One ping → pong; waits for the pong carrying this ping's id.
    #[inline]
    fn round_trip(&mut self) {
        let id = self.next_id;
        self.next_id += 1;
        let link = self.link.as_mut().expect("link");
        link.send(&message(id, 0));
        let mut since: Option<Instant> = None;
        let mut give_up = || since.get_or_insert_with(Instant::now).elapsed() > TIMEOUT;
        loop {
            match link.recv(&mut give_up) {
                Some(m) if m.header.stamp_ns == id => return,
                Some(_) => continue,
                None => panic!(
                    "{}: no pong for ping {id} within {TIMEOUT:?}: the echo peer is stuck or gone",
                    self.variant.name()
                ),
            }
        }
    }

    /// `iters` round trips; returns the total one-way time (RTT/2 summed).
    fn timed(&mut self, iters: u64) -> Duration {
        let t0 = Instant::now();
        for _ in 0..iters {
            self.round_trip();
        }
        t0.elapsed() / 2
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Some(mut link) = self.link.take() {
            if self.variant != Variant::Uds {
                link.send(&message(0, STOP));
            }
            // Our ports (or the socket) go away before we wait for the peer.
            drop(link);
        }
        drop(self.stdin.take());
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => {
                    if !status.success() {
                        eprintln!("echo peer of {} exited with {status}", self.variant.name());
                    }
                    return;
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    eprintln!(
                        "echo peer of {} did not stop; killing it",
                        self.variant.name()
                    );
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    return;
                }
            }
        }
    }
}

/// The first two CPUs this process may run on, if there are two.
fn two_cpus() -> Option<(usize, usize)> {
    let set = rustix::thread::sched_getaffinity(None).ok()?;
    let mut cpus = (0..rustix::thread::CpuSet::MAX_CPU).filter(|&c| set.is_set(c));
    Some((cpus.next()?, cpus.next()?))
}

fn pin_to(cpu: usize) {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    if let Err(e) = rustix::thread::sched_setaffinity(None, &set) {
        eprintln!("could not pin to CPU {cpu}: {e}");
    }
}

/// Criterion options that take a value (so that value is not taken for a filter).
const VALUE_OPTIONS: &[&str] = &[
    "-c",
    "--color",
    "-s",
    "--save-baseline",
    "-b",
    "--baseline",
    "--baseline-lenient",
    "--load-baseline",
    "--profile-time",
    "--sample-size",
    "--warm-up-time",
    "--measurement-time",
    "--nresamples",
    "--noise-threshold",
    "--confidence-level",
    "--significance-level",
    "--plotting-backend",
    "--output-format",
    "--format",
];

struct Args {
    quick: bool,
    test: bool,
    list: bool,
    exact: bool,
    filter: Option<String>,
}

fn parse_args() -> Args {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut filter = None;
    let mut skip_value = false;
    for a in &args {
        if skip_value {
            skip_value = false;
        } else if a.starts_with('-') {
            skip_value = VALUE_OPTIONS.contains(&a.as_str());
        } else if filter.is_none() {
            filter = Some(a.clone());
        }
    }
    let has = |f: &str| args.iter().any(|a| a == f);
    Args {
        quick: has("--quick") || std::env::var(ENV_QUICK).is_ok_and(|v| v == "1"),
        test: has("--test"),
        list: has("--list"),
        exact: has("--exact"),
        filter,
    }
}

impl Args {
    fn selects(&self, v: Variant) -> bool {
        let id = format!("bus_hop/{}", v.name());
        match &self.filter {
            None => true,
            Some(f) if self.exact => id == *f,
            Some(f) => id.contains(f.as_str()),
        }
    }
}

struct Stats {
    variant: Variant,
    hist: Histogram<u64>,
}

fn histogram_pass(env: &Env, variant: Variant, warmup: u64, count: u64) -> Stats {
    let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("histogram");
    let mut peer = Peer::spawn(env, variant);
    for _ in 0..warmup {
        peer.round_trip();
    }
    for _ in 0..count {
        let t0 = Instant::now();
        peer.round_trip();
        let one_way = (t0.elapsed().as_nanos() as u64 / 2).max(1);
        hist.saturating_record(one_way);
    }
    Stats { variant, hist }
}

fn us(ns: f64) -> f64 {
    ns / 1000.0
}

fn print_table(stats: &[Stats], warmup: u64, count: u64) {
    println!();
    println!(
        "bus_hop: one-way hop = RTT/2, hdrhistogram of {count} round trips per variant \
         (after {warmup} warm-up), µs"
    );
    println!(
        "{:<16} {:>9} {:>9} {:>9} {:>9} {:>10}",
        "variant", "p50", "p99", "p99.9", "mean", "max"
    );
    for s in stats {
        let h = &s.hist;
        println!(
            "{:<16} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>10.1}",
            s.variant.name(),
            us(h.value_at_quantile(0.50) as f64),
            us(h.value_at_quantile(0.99) as f64),
            us(h.value_at_quantile(0.999) as f64),
            us(h.mean()),
            us(h.max() as f64),
        );
    }
    let find = |v: Variant| stats.iter().find(|s| s.variant == v).map(|s| &s.hist);
    let pairs = [
        ("polled", Variant::WrapperPolled, Variant::RawPolled),
        ("event", Variant::WrapperEvent, Variant::RawEvent),
    ];
    let mut header_printed = false;
    for (label, wrapper, raw) in pairs {
        let (Some(w), Some(r)) = (find(wrapper), find(raw)) else {
            continue;
        };
        if !header_printed {
            println!(
                "{:<16} {:>9} {:>9} {:>9} {:>9}",
                "wrapper/raw", "p50", "p99", "p99.9", "mean"
            );
            header_printed = true;
        }
        let q = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64;
        println!(
            "{:<16} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
            label,
            q(w, 0.5) / q(r, 0.5),
            q(w, 0.99) / q(r, 0.99),
            q(w, 0.999) / q(r, 0.999),
            w.mean() / r.mean(),
        );
    }
}

fn parent_main() {
    let args = parse_args();
    let pin = std::env::var(ENV_PIN).map_or(true, |v| v != "0");
    let peer_cpu = match (pin, two_cpus()) {
        (true, Some((mine, theirs))) => {
            pin_to(mine);
            eprintln!("hop bench: parent pinned to CPU {mine}, echo peers to CPU {theirs}");
            Some(theirs)
        }
        (true, None) => {
            eprintln!(
                "hop bench: fewer than 2 CPUs available; the polled variants spin on one core \
                 and are meaningless"
            );
            None
        }
        (false, _) => None,
    };
    let dir = tempfile::Builder::new()
        .prefix("pipebot-hop-bench")
        .tempdir()
        .expect("temporary directory");
    let env = Env {
        options: BusOptions {
            root: Some(dir.path().join("bus")),
            prefix: Some(format!("pbbench{}_", std::process::id())),
            node_name: "bench-parent".to_owned(),
            cleanup_dead_nodes: true,
        },
        dir,
        peer_cpu,
    };

    let mut c = Criterion::default();
    if args.quick {
        c = c
            .warm_up_time(Duration::from_millis(300))
            .measurement_time(Duration::from_secs(1))
            .sample_size(10);
    } else {
        c = c
            .warm_up_time(Duration::from_secs(2))
            .measurement_time(Duration::from_secs(5))
            .sample_size(100);
    }
    let mut c = c.configure_from_args();
    {
        let mut group = c.benchmark_group("bus_hop");
        for v in Variant::ALL {
            let mut peer: Option<Peer> = None;
            group.bench_function(v.name(), |b| {
                let p = peer.get_or_insert_with(|| Peer::spawn(&env, v));
                b.iter_custom(|iters| p.timed(iters));
            });
            drop(peer);
        }
        group.finish();
    }
    c.final_summary();

    if args.list {
        return;
    }
    let (warmup, count) = if args.test {
        (10, 100)
    } else if args.quick {
        (500, 5_000)
    } else {
        (2_000, 20_000)
    };
    let count = std::env::var(ENV_HIST)
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(count);
    if count == 0 {
        return;
    }
    let stats: Vec<Stats> = Variant::ALL
        .into_iter()
        .filter(|&v| args.selects(v))
        .map(|v| histogram_pass(&env, v, warmup, count))
        .collect();
    print_table(&stats, warmup, count);
}

fn main() {
    pipebot_bus::route_iceoryx2_logs_into_tracing();
    if std::env::var(ENV_ROLE).is_ok_and(|r| r == "echo") {
        peer_main();
    } else {
        parent_main();
    }
}
