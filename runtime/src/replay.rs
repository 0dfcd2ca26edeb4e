//! `pipebot replay`: publish a recording back on the bus under its own prefix (issue 8).
//!
//! The replay bus is a bus of its own (an iceoryx2 prefix other than the live `bus.prefix`,
//! `pipebot_replay_` by default), so services and tools run against a recorded run without
//! seeing or disturbing a live robot. Whatever the replay's own configuration says, it looks at
//! the bus it is aimed at (root and `--prefix`) and refuses (exit 2) when a live daemon holds
//! its mark there; while it plays it looks again once a second and stops (exit 1) if a daemon
//! has started there since. `pipebot/safety` and `pipebot/motor/cmd` are never
//! published, even there: a replay can never arm or drive a robot. Tools attach to the replay
//! bus through the usual configuration layer, e.g.
//! `PIPEBOT__BUS__PREFIX=pipebot_replay_ pipebot echo pipebot/imu`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, Publisher};
use pipebot_config::Config;
use pipebot_msgs::{BusMessage, Topic, topics};
use pipebot_recorder::{TopicVisitor, decode, with_topic};
use serde::de::DeserializeOwned;

use crate::{EXIT_FAILURE, EXIT_USAGE, logging};

/// The topics a replay never publishes: they arm and drive the motors.
pub const NEVER_REPLAYED: [&str; 2] = [topics::SAFETY.name, topics::MOTOR_CMD.name];

/// How often a running replay looks whether a daemon has started on its bus.
const DAEMON_LOOK_PERIOD: Duration = Duration::from_secs(1);

/// Arguments of `pipebot replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording; a rotated one as all its files, in order.
    #[arg(required = true, value_name = "FILE")]
    pub files: Vec<PathBuf>,
    /// Playback speed: 1 as recorded, 2 twice as fast, 0.5 half as fast.
    #[arg(long, default_value_t = 1.0, value_name = "X")]
    pub speed: f64,
    /// Shared-memory prefix of the replay bus; never the live bus's `bus.prefix`.
    #[arg(long, default_value = "pipebot_replay_", value_name = "P")]
    pub prefix: String,
    /// Only these topics, comma-separated (default: every recorded one but pipebot/safety
    /// and pipebot/motor/cmd, which are never replayed).
    #[arg(long, value_delimiter = ',', value_name = "TOPICS")]
    pub topics: Vec<String>,
    /// Wait this long after creating the publishers before the first sample, s (time for
    /// services and tools to attach).
    #[arg(long, default_value_t = 0.0, value_name = "S")]
    pub start_delay: f64,
    /// Re-stamp every `header.stamp_ns` to the replay's clock: the first sample gets the
    /// replay's start time, the others follow at the replayed pace (recorded intervals divided
    /// by --speed), so services that judge freshness against the clock accept them; other
    /// times inside the payloads stay as recorded.
    #[arg(long)]
    pub restamp: bool,
}

/// One recorded message to publish.
struct Recorded {
    log_time: u64,
    topic: usize,
    data: Vec<u8>,
}

/// Everything read from the files.
#[derive(Default)]
struct Loaded {
    topics: Vec<&'static str>,
    messages: Vec<Recorded>,
    /// Messages left out, by topic and why.
    skipped: BTreeMap<String, (u64, &'static str)>,
}

fn skip(l: &mut Loaded, topic: &str, why: &'static str) {
    l.skipped.entry(topic.to_owned()).or_insert((0, why)).0 += 1;
}

/// Reads the messages of `files`, keeping those `wanted` (all when empty); a file cut short
/// (SIGKILL, power loss) is read up to its last complete record, with a warning.
fn load(files: &[PathBuf], wanted: &[String]) -> Result<Loaded, String> {
    let mut l = Loaded::default();
    for path in files {
        let buf =
            std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let stream = mcap::MessageStream::new(&buf)
            .map_err(|e| format!("{}: not an MCAP file ({e})", path.display()))?;
        for (n, m) in stream.enumerate() {
            let m = match m {
                Ok(m) => m,
                Err(e) => {
                    eprintln!(
                        "pipebot: {} ends after {n} messages ({e}): replaying what it holds",
                        path.display()
                    );
                    break;
                }
            };
            let name = m.channel.topic.as_str();
            if NEVER_REPLAYED.contains(&name) {
                skip(
                    &mut l,
                    name,
                    "never replayed (it arms or drives the motors)",
                );
                continue;
            }
            if !wanted.is_empty() && !wanted.iter().any(|w| w == name) {
                continue;
            }
            let Some(info) = topics::by_name(name) else {
                skip(&mut l, name, "not a pipebot topic of this build");
                continue;
            };
            if m.channel.message_encoding != "json" {
                skip(&mut l, name, "not JSON-encoded");
                continue;
            }
            let topic = match l.topics.iter().position(|t| *t == info.name) {
                Some(i) => i,
                None => {
                    l.topics.push(info.name);
                    l.topics.len() - 1
                }
            };
            l.messages.push(Recorded {
                log_time: m.log_time,
                topic,
                data: m.data.into_owned(),
            });
        }
    }
    // Files hold the topics in poll batches: publish in the samples' own time order (stable,
    // so one topic's samples keep their recorded order).
    l.messages.sort_by_key(|m| m.log_time);
    Ok(l)
}

/// A typed publisher behind a topic-independent face.
trait Replayer {
    /// Publishes one recorded message, its stamp mapped by `stamp`.
    fn publish(&mut self, data: &[u8], stamp: &Restamp) -> Result<(), String>;
}

/// How replayed stamps are mapped.
enum Restamp {
    /// As recorded.
    Keep,
    /// `start_ns + (stamp − first_ns) / speed`.
    Now {
        start_ns: u64,
        first_ns: u64,
        speed: f64,
    },
}

impl Restamp {
    fn apply(&self, stamp_ns: u64) -> u64 {
        match *self {
            Restamp::Keep => stamp_ns,
            Restamp::Now {
                start_ns,
                first_ns,
                speed,
            } => start_ns + (stamp_ns.saturating_sub(first_ns) as f64 / speed) as u64,
        }
    }
}

struct Typed<T: BusMessage> {
    publisher: Publisher<T>,
}

impl<T: BusMessage + DeserializeOwned> Replayer for Typed<T> {
    fn publish(&mut self, data: &[u8], stamp: &Restamp) -> Result<(), String> {
        let mut msg: T = decode(data).map_err(|e| format!("cannot decode: {e}"))?;
        let h = msg.header_mut();
        h.stamp_ns = stamp.apply(h.stamp_ns);
        self.publisher
            .publish_verbatim(msg)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
}

struct MakeReplayer<'a> {
    bus: &'a Bus,
}

impl TopicVisitor for MakeReplayer<'_> {
    type Output = Result<Box<dyn Replayer>, String>;
    fn visit<T: BusMessage + DeserializeOwned>(self, topic: Topic<T>) -> Self::Output {
        let publisher = self
            .bus
            .publisher(
                &topic,
                pipebot_msgs::source::id(pipebot_msgs::source::TOOL, 1),
            )
            .map_err(|e| e.to_string())?;
        Ok(Box::new(Typed { publisher }))
    }
}

fn usage(m: String) -> ExitCode {
    eprintln!("pipebot: {m}");
    ExitCode::from(EXIT_USAGE)
}

/// Checks the arguments against the live configuration.
fn check(args: &ReplayArgs, config: &Config) -> Result<(), String> {
    if !(args.speed.is_finite() && args.speed > 0.0 && args.speed <= 1000.0) {
        return Err(format!(
            "--speed {}: expected a factor above 0 and at most 1000",
            args.speed
        ));
    }
    if !(args.start_delay.is_finite() && (0.0..=3600.0).contains(&args.start_delay)) {
        return Err(format!(
            "--start-delay {}: expected 0 to 3600 s",
            args.start_delay
        ));
    }
    if args.prefix == config.bus.prefix {
        return Err(format!(
            "--prefix {:?} is the live bus's prefix (bus.prefix): a replay runs on a bus of its own",
            args.prefix
        ));
    }
    if args.prefix.is_empty()
        || args.prefix.len() > 32
        || !args
            .prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(format!(
            "--prefix {:?}: expected 1 to 32 characters of a-z, 0-9, '_', '-'",
            args.prefix
        ));
    }
    for t in &args.topics {
        if NEVER_REPLAYED.contains(&t.as_str()) {
            return Err(format!(
                "--topics: {t} is never replayed (a replay must not arm or drive a robot)"
            ));
        }
        if topics::by_name(t).is_none() {
            return Err(format!("--topics: {}", pipebot_recorder::unknown_topic(t)));
        }
    }
    Ok(())
}

/// Runs `pipebot replay`.
pub fn main(config: Option<&Path>, args: &ReplayArgs) -> ExitCode {
    logging::init_tool();
    let file = pipebot_config::find_config_file(config);
    let cfg = match Config::load(file.as_deref()) {
        Ok(l) => l.config,
        Err(e) => return usage(e.to_string()),
    };
    if let Err(m) = check(args, &cfg) {
        return usage(m);
    }
    let loaded = match load(&args.files, &args.topics) {
        Ok(l) => l,
        Err(m) => return usage(m),
    };
    for (topic, (n, why)) in &loaded.skipped {
        eprintln!("pipebot: {n} samples of {topic} left out: {why}");
    }
    let mut opts = crate::cli::bus_options(&cfg, "pipebot-replay");
    opts.prefix = Some(args.prefix.clone());
    // The bus itself, not the configuration, says whether a robot is live there.
    match pipebot_bus::live_daemon_refusal(&opts, "a replay") {
        Ok(None) => {}
        Ok(Some(m)) => return usage(format!("{m}; pick another --prefix")),
        Err(e) => return usage(e.to_string()),
    }
    let bus = match Bus::open(&opts) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("pipebot: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    let mut pubs: Vec<Box<dyn Replayer>> = Vec::new();
    for t in &loaded.topics {
        match with_topic(t, MakeReplayer { bus: &bus }) {
            Some(Ok(p)) => pubs.push(p),
            Some(Err(e)) => {
                eprintln!("pipebot: {e}");
                return ExitCode::from(EXIT_FAILURE);
            }
            None => return usage(pipebot_recorder::unknown_topic(t).to_string()),
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    let span_s = match (loaded.messages.first(), loaded.messages.last()) {
        (Some(a), Some(b)) => (b.log_time - a.log_time) as f64 * 1e-9,
        _ => 0.0,
    };
    eprintln!(
        "replaying {} samples of {} topics ({span_s:.1} s recorded, speed {}) on bus prefix {}; \
         attach with PIPEBOT__BUS__PREFIX={} pipebot echo TOPIC",
        loaded.messages.len(),
        loaded.topics.len(),
        args.speed,
        args.prefix,
        args.prefix
    );
    let delay_until = Instant::now() + Duration::from_secs_f64(args.start_delay);
    while Instant::now() < delay_until && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut published = vec![0u64; loaded.topics.len()];
    let mut failed = vec![0u64; loaded.topics.len()];
    let t0_log = loaded.messages.first().map_or(0, |m| m.log_time);
    let t0 = Instant::now();
    let stamp = if args.restamp {
        Restamp::Now {
            start_ns: pipebot_bus::monotonic_ns(),
            first_ns: t0_log,
            speed: args.speed,
        }
    } else {
        Restamp::Keep
    };
    let mut next_look = Instant::now() + DAEMON_LOOK_PERIOD;
    for m in &loaded.messages {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if Instant::now() >= next_look {
            next_look += DAEMON_LOOK_PERIOD;
            if let Ok(Some(m)) = pipebot_bus::live_daemon_refusal(&opts, "a replay") {
                eprintln!("pipebot: {m}; stopped");
                return ExitCode::from(EXIT_FAILURE);
            }
        }
        let due = Duration::from_secs_f64((m.log_time - t0_log) as f64 * 1e-9 / args.speed);
        loop {
            let elapsed = t0.elapsed();
            if elapsed >= due || stop.load(Ordering::Relaxed) {
                break;
            }
            // Short sleeps: Ctrl-C stays prompt across a long gap in the recording.
            std::thread::sleep((due - elapsed).min(Duration::from_millis(50)));
        }
        match pubs[m.topic].publish(&m.data, &stamp) {
            Ok(()) => published[m.topic] += 1,
            Err(e) => {
                if failed[m.topic] == 0 {
                    eprintln!("pipebot: {}: {e}", loaded.topics[m.topic]);
                }
                failed[m.topic] += 1;
            }
        }
    }
    println!("{:<28} {:>9} {:>7}", "TOPIC", "PUBLISHED", "FAILED");
    for (i, t) in loaded.topics.iter().enumerate() {
        println!("{t:<28} {:>9} {:>7}", published[i], failed[i]);
    }
    if failed.iter().any(|&f| f > 0) {
        ExitCode::from(EXIT_FAILURE)
    } else {
        ExitCode::SUCCESS
    }
}
