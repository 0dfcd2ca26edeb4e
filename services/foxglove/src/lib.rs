//! Serves pipebot's topics live to Foxglove (or any client of the Foxglove WebSocket protocol,
//! subprotocol `foxglove.websocket.v1`), with the `foxglove` crate's WebSocket server
//! (docs/foxglove.md).
//!
//! * One channel per topic, named as the iceoryx2 service (`pipebot/imu`); messages are
//!   `serde_json` of the `pipebot_msgs` type, each channel's schema the JSON Schema the
//!   recordings carry ([`pipebot_msgs::json_schema`], through the same bus tap as the
//!   recorder's, [`pipebot_bus::json_tap()`]): what a viewer shows live is what it
//!   shows from a recording. A message's log time is the sample's own `header.stamp_ns` (host
//!   CLOCK_MONOTONIC, ns), never the time it was served.
//! * The bus side ([`FoxgloveServer::poll`]) drains plain polled subscribers (a viewer costs
//!   the publishers nothing), serialises each sample and hands it to the server thread
//!   through a bounded queue: when the server thread falls behind, the queue's overflow is
//!   counted per topic (`queue_full`) and never blocks the bus. Samples lost before the
//!   server read them (its subscriber's queue overflowed) show as gaps in `header.seq` and
//!   are counted too (`seq_gaps`). When either count rises, every client is told (a
//!   warning status, at most every [`STATUS_EVERY`]).
//! * Each client has its own backlog in the server ([`ServeOptions::client_backlog`]
//!   messages): a client that reads slower than the robot publishes loses its oldest queued
//!   messages, never slows the others or the robot.
//! * Read-only: the server advertises no capability, so a client can neither publish on a
//!   topic, call a service, nor set a parameter (the protocol's requests for those are
//!   answered with an error and go no further).
#![warn(missing_docs)]

#[cfg(feature = "client")]
pub mod client;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;

use crossbeam::channel::{Receiver, Sender, TrySendError};
use pipebot_bus::{Bus, BusError, JsonChannel, JsonTap, Offered};
use pipebot_msgs::topics;

/// The message encoding of every channel (the protocol's name for `serde_json` output).
pub const MESSAGE_ENCODING: &str = "json";

/// The schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// Why serving failed.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A topic name that is not a pipebot topic.
    #[error("unknown topic {name:?}; pipebot topics: {known}")]
    UnknownTopic {
        /// The name given.
        name: String,
        /// The topics there are, comma-separated.
        known: String,
    },
    /// An option out of range.
    #[error("{what}: {reason}")]
    BadOption {
        /// The option.
        what: &'static str,
        /// What is expected.
        reason: String,
    },
    /// The bus refused a subscriber.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The server could not listen on its address (taken, not this machine's, no permission).
    #[error("cannot listen on {address}: {reason}")]
    Listen {
        /// The address asked for.
        address: String,
        /// What the system said.
        reason: String,
    },
    /// The server thread could not be started.
    #[error("cannot start the server thread: {0}")]
    Thread(std::io::Error),
    /// The server thread ended (it panicked).
    #[error("the server thread stopped")]
    ServerGone,
}

/// The error for a topic name that is not a pipebot topic.
pub fn unknown_topic(name: &str) -> ServeError {
    let known: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
    ServeError::UnknownTopic {
        name: name.to_owned(),
        known: known.join(", "),
    }
}

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Where to listen (`127.0.0.1:8765`; port 0: any free port, see
    /// [`FoxgloveServer::local_addr`]).
    pub address: SocketAddr,
    /// Topics to serve; empty: every pipebot topic.
    pub topics: Vec<String>,
    /// Samples queued between the bus side and the server thread; overflow is dropped and
    /// counted (`queue_full`).
    pub queue_len: usize,
    /// Messages queued for each client in the server; a client further behind loses its
    /// oldest ones.
    pub client_backlog: usize,
    /// The server's name, shown by the viewer (the robot's id).
    pub name: String,
}

impl ServeOptions {
    /// Every topic on `address`, with the defaults of `[foxglove]`.
    pub fn new(address: SocketAddr) -> Self {
        Self {
            address,
            topics: Vec::new(),
            queue_len: 4096,
            client_backlog: 1024,
            name: "pipebot".into(),
        }
    }

    fn check(&self) -> Result<(), ServeError> {
        let bad = |what, reason: &str| {
            Err(ServeError::BadOption {
                what,
                reason: reason.into(),
            })
        };
        if self.queue_len == 0 {
            return bad("queue length", "must be at least 1");
        }
        if self.client_backlog == 0 {
            return bad("client backlog", "must be at least 1");
        }
        Ok(())
    }
}

/// Counts of one served topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicCounts {
    /// The topic.
    pub topic: &'static str,
    /// Samples handed to the server (sent to every client subscribed at the time).
    pub served: u64,
    /// Samples dropped because the server thread's queue was full.
    pub queue_full: u64,
    /// Samples lost before the server read them (gaps in `header.seq`).
    pub seq_gaps: u64,
}

/// What a server has done so far.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stats {
    /// Counts per served topic, in channel order.
    pub topics: Vec<TopicCounts>,
    /// Clients connected now.
    pub clients: usize,
}

impl Stats {
    /// Samples served in all.
    pub fn served(&self) -> u64 {
        self.topics.iter().map(|t| t.served).sum()
    }

    /// Samples dropped or lost in all.
    pub fn dropped(&self) -> u64 {
        self.topics.iter().map(|t| t.queue_full + t.seq_gaps).sum()
    }
}

/// Per-topic counters, shared between the bus side and the server thread.
#[derive(Debug, Default)]
struct TopicCounters {
    served: AtomicU64,
    queue_full: AtomicU64,
    seq_gaps: AtomicU64,
}

/// A serialised sample on its way to the server thread.
struct Item {
    channel: u16,
    stamp_ns: u64,
    data: Vec<u8>,
}

/// The bus side of one served topic: its samples, as JSON, into the server thread's queue.
struct Tap {
    json: Box<dyn JsonTap>,
    channel: u16,
}

impl Tap {
    fn drain(&mut self, tx: &Sender<Item>, counters: &TopicCounters) -> Result<u64, ServeError> {
        let channel = self.channel;
        let (n, server_gone) = pipebot_bus::forward(
            self.json.as_mut(),
            &counters.queue_full,
            |stamp_ns, _seq, data| Item {
                channel,
                stamp_ns,
                data,
            },
            |item| match tx.try_send(item) {
                Ok(()) => Offered::Taken,
                Err(TrySendError::Full(_)) => Offered::Full,
                Err(TrySendError::Disconnected(_)) => Offered::Gone,
            },
        )?;
        if server_gone {
            return Err(ServeError::ServerGone);
        }
        counters
            .seq_gaps
            .store(self.json.missed(), Ordering::Relaxed);
        Ok(n)
    }
}

/// Subscribes to topic `name` as channel `channel`; `None` if no pipebot topic has that name.
fn open_tap(bus: &Bus, name: &str, channel: u16) -> Option<Result<(Tap, JsonChannel), ServeError>> {
    let opened = pipebot_bus::json_tap(bus, name)?;
    Some(
        opened
            .map(|(json, spec)| (Tap { json, channel }, spec))
            .map_err(ServeError::from),
    )
}

/// A running server: subscribers on the bus side, the WebSocket server on threads of its own
/// behind a bounded queue.
///
/// Ports are bound to the thread that created them: start, poll and finish the server on
/// one thread.
pub struct FoxgloveServer {
    taps: Vec<Tap>,
    tx: Option<Sender<Item>>,
    counters: Arc<[TopicCounters]>,
    names: Vec<&'static str>,
    clients: Arc<std::sync::atomic::AtomicUsize>,
    local_addr: SocketAddr,
    thread: Option<JoinHandle<()>>,
}

impl FoxgloveServer {
    /// Subscribes to the topics of `opts` and starts the server listening on its address;
    /// returns once it listens (or with the reason it cannot).
    pub fn start(bus: &Bus, opts: ServeOptions) -> Result<Self, ServeError> {
        opts.check()?;
        let mut names: Vec<&'static str> = Vec::new();
        if opts.topics.is_empty() {
            names.extend(topics::ALL.iter().map(|t| t.name));
        } else {
            for n in &opts.topics {
                let info = topics::by_name(n).ok_or_else(|| unknown_topic(n))?;
                if !names.contains(&info.name) {
                    names.push(info.name);
                }
            }
        }
        let mut taps = Vec::new();
        let mut channels = Vec::new();
        for (i, name) in names.iter().enumerate() {
            let (tap, spec) =
                open_tap(bus, name, i as u16).ok_or_else(|| unknown_topic(name))??;
            taps.push(tap);
            channels.push(spec);
        }
        let counters: Arc<[TopicCounters]> =
            (0..names.len()).map(|_| TopicCounters::default()).collect();
        let clients = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let (tx, rx) = crossbeam::channel::bounded(opts.queue_len);
        let (ready_tx, ready_rx) = crossbeam::channel::bounded(1);
        let c = counters.clone();
        let cl = clients.clone();
        let thread = std::thread::Builder::new()
            .name("foxglove-serve".into())
            .spawn(move || serve(opts, channels, rx, c, cl, ready_tx))
            .map_err(ServeError::Thread)?;
        let local_addr = match ready_rx.recv() {
            Ok(Ok(addr)) => addr,
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => {
                let _ = thread.join();
                return Err(ServeError::ServerGone);
            }
        };
        Ok(Self {
            taps,
            tx: Some(tx),
            counters,
            names,
            clients,
            local_addr,
            thread: Some(thread),
        })
    }

    /// The address the server listens on (the port chosen when port 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The topics served, in channel order.
    pub fn topics(&self) -> &[&'static str] {
        &self.names
    }

    /// Drains every subscriber into the queue; returns the samples taken off the bus.
    /// Call it more often than the shortest topic queue fills (IMU: 32 samples at 200 Hz,
    /// 160 ms); every 10–50 ms is right.
    pub fn poll(&mut self) -> Result<u64, ServeError> {
        let Some(tx) = &self.tx else {
            return Err(ServeError::ServerGone);
        };
        let mut n = 0;
        for (tap, counters) in self.taps.iter_mut().zip(self.counters.iter()) {
            n += tap.drain(tx, counters)?;
        }
        Ok(n)
    }

    /// The counts so far.
    pub fn stats(&self) -> Stats {
        let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
        Stats {
            topics: self
                .names
                .iter()
                .zip(self.counters.iter())
                .map(|(&topic, c)| TopicCounts {
                    topic,
                    served: load(&c.served),
                    queue_full: load(&c.queue_full),
                    seq_gaps: load(&c.seq_gaps),
                })
                .collect(),
            clients: self.clients.load(Ordering::Relaxed),
        }
    }

    /// Stops: hangs up the queue, lets the server thread serve what is queued, close the
    /// connections and exit; returns the final counts.
    pub fn finish(mut self) -> Stats {
        self.stop();
        let mut stats = self.stats();
        stats.clients = 0;
        stats
    }

    fn stop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// `[::1]` for an IPv6 address: the server joins host and port as `host:port`.
fn host_of(addr: &SocketAddr) -> String {
    match addr {
        SocketAddr::V4(a) => a.ip().to_string(),
        SocketAddr::V6(a) => format!("[{}]", a.ip()),
    }
}

/// How often the clients are told about samples not served, at most.
pub const STATUS_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// The id of the warning the clients see when samples were not served (replaced, not
/// repeated, as the count grows).
pub const DROPPED_STATUS_ID: &str = "pipebot-not-served";

/// Tells every client (a warning in the viewer's problems list) how many samples were not
/// served when that count rose past `told`; the count now.
fn tell_drops(
    handle: &foxglove::WebSocketServerHandle,
    counters: &[TopicCounters],
    told: u64,
) -> u64 {
    let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
    let queue_full: u64 = counters.iter().map(|c| load(&c.queue_full)).sum();
    let seq_gaps: u64 = counters.iter().map(|c| load(&c.seq_gaps)).sum();
    let dropped = queue_full + seq_gaps;
    if dropped > told {
        let message = format!(
            "pipebot: {dropped} samples not served ({queue_full} with the server's queue full, \
             {seq_gaps} lost before it read them); the robot is unaffected"
        );
        handle.publish_status(
            foxglove::websocket::Status::warning(message).with_id(DROPPED_STATUS_ID),
        );
    }
    dropped
}

/// The server thread: its own single-worker runtime for the connections, one channel per
/// topic; logs each queued sample at its own stamp until the bus side hangs up.
fn serve(
    opts: ServeOptions,
    specs: Vec<JsonChannel>,
    rx: Receiver<Item>,
    counters: Arc<[TopicCounters]>,
    clients: Arc<std::sync::atomic::AtomicUsize>,
    ready: Sender<Result<SocketAddr, ServeError>>,
) {
    let address = opts.address.to_string();
    let listen_error = |reason: String| ServeError::Listen {
        address: address.clone(),
        reason,
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("foxglove-io")
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            let _ = ready.send(Err(ServeError::Thread(e)));
            return;
        }
    };
    let context = foxglove::Context::new();
    let mut channels = Vec::with_capacity(specs.len());
    for s in specs {
        let schema = foxglove::Schema::new(s.type_name, SCHEMA_ENCODING, s.schema);
        let built = context
            .channel_builder(s.topic)
            .message_encoding(MESSAGE_ENCODING)
            .schema(schema)
            .build_raw();
        match built {
            Ok(c) => channels.push(c),
            Err(e) => {
                let _ = ready.send(Err(listen_error(format!("channel {}: {e}", s.topic))));
                return;
            }
        }
    }
    // No capabilities, no services, no parameter handler, no listener: nothing a client
    // sends can reach the robot.
    let started = context
        .websocket_server()
        .name(opts.name.clone())
        .bind(host_of(&opts.address), opts.address.port())
        .message_backlog_size(opts.client_backlog)
        .capabilities([])
        .tokio_runtime(runtime.handle())
        .start_blocking();
    let handle = match started {
        Ok(h) => h,
        Err(e) => {
            let reason = match e {
                foxglove::FoxgloveError::Bind(io) => io.to_string(),
                other => other.to_string(),
            };
            let _ = ready.send(Err(listen_error(reason)));
            return;
        }
    };
    let port = handle.port();
    let local = SocketAddr::new(opts.address.ip(), port);
    if ready.send(Ok(local)).is_err() {
        return;
    }
    // Wake at least every 100 ms to refresh the client count when the robot is quiet.
    let tick = std::time::Duration::from_millis(100);
    let mut last_status = std::time::Instant::now();
    let mut told = 0;
    loop {
        match rx.recv_timeout(tick) {
            Ok(item) => {
                let ch = &channels[usize::from(item.channel)];
                ch.log_with_meta(
                    &item.data,
                    foxglove::PartialMetadata {
                        log_time: Some(item.stamp_ns),
                    },
                );
                counters[usize::from(item.channel)]
                    .served
                    .fetch_add(1, Ordering::Relaxed);
            }
            Err(crossbeam::channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam::channel::RecvTimeoutError::Disconnected) => break,
        }
        clients.store(handle.client_count(), Ordering::Relaxed);
        if last_status.elapsed() >= STATUS_EVERY {
            last_status = std::time::Instant::now();
            told = tell_drops(&handle, &counters, told);
        }
    }
    handle.stop().wait_blocking();
    drop(channels);
    runtime.shutdown_timeout(std::time::Duration::from_millis(500));
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_msgs::ImuSample;
    use pipebot_system_tests::TestBus;

    #[test]
    fn a_full_queue_counts_drops_instead_of_blocking() {
        let bus = TestBus::new();
        let node = bus.open("foxglove-queue-test");
        let mut publisher = node.publisher(&topics::IMU, 1).unwrap();
        let (mut tap, spec) = open_tap(&node, topics::IMU.name, 0).unwrap().unwrap();
        assert_eq!(spec.type_name, "pipebot.ImuSample.v1");
        // A server thread that never reads: the queue holds 3 samples.
        let (tx, rx) = crossbeam::channel::bounded::<Item>(3);
        for i in 0..10u64 {
            let mut s = ImuSample::default();
            s.header.stamp_ns = 1_000 + i;
            publisher.publish(s).unwrap();
        }
        let counters = TopicCounters::default();
        let taken = tap.drain(&tx, &counters).unwrap();
        assert_eq!(taken, 10, "every sample was taken off the bus");
        assert_eq!(counters.queue_full.load(Ordering::Relaxed), 7);
        assert_eq!(counters.seq_gaps.load(Ordering::Relaxed), 0);
        // What was queued is the oldest, in order, at its own stamps.
        let stamps: Vec<u64> = rx.try_iter().map(|i| i.stamp_ns).collect();
        assert_eq!(stamps, vec![1_000, 1_001, 1_002]);
    }

    #[test]
    fn an_unknown_topic_and_a_zero_queue_are_refused() {
        let bus = TestBus::new();
        let node = bus.open("foxglove-options-test");
        let mut o = ServeOptions::new("127.0.0.1:0".parse().unwrap());
        o.topics = vec!["pipebot/nope".into()];
        let e = FoxgloveServer::start(&node, o.clone()).err().unwrap();
        assert!(e.to_string().contains("\"pipebot/nope\""), "{e}");
        o.topics.clear();
        o.queue_len = 0;
        let e = FoxgloveServer::start(&node, o).err().unwrap();
        assert!(e.to_string().contains("queue length"), "{e}");
    }

    /// A second server on the address of a first fails at start, naming the address.
    #[test]
    fn a_taken_port_fails_at_start_naming_the_address() {
        let bus = TestBus::new();
        let node = bus.open("foxglove-port-test");
        let mut o = ServeOptions::new("127.0.0.1:0".parse().unwrap());
        o.topics = vec![topics::IMU.name.into()];
        let first = FoxgloveServer::start(&node, o.clone()).unwrap();
        o.address = first.local_addr();
        let e = FoxgloveServer::start(&node, o).err().unwrap();
        let want = format!("cannot listen on {}", first.local_addr());
        assert!(e.to_string().starts_with(&want), "{e}");
        first.finish();
    }
}
