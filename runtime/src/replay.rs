//! `pipebot replay`: publish a recording back on the bus under its own prefix.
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

use std::collections::{BTreeMap, HashMap};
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

use crate::mcap_in::{End, Item};
use crate::outln;
use pipebot_daemon::exit::{Exit, verdict};
use pipebot_daemon::logging;

/// The topics a replay never publishes: they arm and drive the motors.
pub const NEVER_REPLAYED: [&str; 2] = [topics::SAFETY.name, topics::MOTOR_CMD.name];

/// The slowest `--speed`: a thousandth of the recorded pace (an hour's recording in 41 days;
/// slower is no replay). Any faster bound than 0 keeps the waits finite.
pub const MIN_SPEED: f64 = 0.001;
/// The fastest `--speed`: a thousand times the recorded pace.
pub const MAX_SPEED: f64 = 1000.0;
/// The longest `--start-delay`, s.
pub const MAX_START_DELAY_S: f64 = 3600.0;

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
/// (SIGKILL, power loss) is read up to its last complete record, one damaged up to the
/// damage, with a warning. A file that is not a recording, or a set of files without a
/// sample to replay, is refused. The files' bytes, held in memory to publish them in time
/// order, are at most [`MAX_RECORDING_BYTES`](crate::mcap_in::MAX_RECORDING_BYTES) in all.
fn load(files: &[PathBuf], wanted: &[String]) -> Result<Loaded, Exit> {
    let mut sizes = 0u64;
    for path in files {
        let (_, len) = crate::mcap_in::open(path).map_err(Exit::from)?;
        sizes = sizes.saturating_add(len);
    }
    if files.len() > 1 && sizes > crate::mcap_in::MAX_RECORDING_BYTES {
        return Err(Exit::Usage(format!(
            "the {} files hold {sizes} bytes in all, more than the {} bytes (16 GiB) a replay \
             holds in memory",
            files.len(),
            crate::mcap_in::MAX_RECORDING_BYTES
        )));
    }
    let mut l = Loaded::default();
    let mut messages = 0u64;
    for path in files {
        let mut channels = HashMap::new();
        let scan = crate::mcap_in::read_file(path, |item| l.item(&mut channels, wanted, item))
            .map_err(Exit::from)?;
        messages += scan.messages;
        match &scan.end {
            End::Complete => {}
            End::Truncated { .. } => eprintln!(
                "pipebot: {}: cut short after {} messages (no MCAP data end: recorder killed \
                 or power lost?); replaying what it holds",
                path.display(),
                scan.messages
            ),
            End::Damaged { .. } => {
                eprintln!(
                    "pipebot: {}: {}; read up to there",
                    path.display(),
                    scan.end
                )
            }
        }
        if scan.compressed_chunks > 0 {
            eprintln!(
                "pipebot: {}: {} chunks compressed with {} skipped (this build reads \
                 uncompressed chunks only)",
                path.display(),
                scan.compressed_chunks,
                scan.compression.as_deref().unwrap_or("?")
            );
        }
    }
    if l.messages.is_empty() {
        let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
        let what = if messages == 0 {
            "the recording holds no messages".to_owned()
        } else if !wanted.is_empty() {
            format!(
                "none of its {messages} messages is on --topics {}",
                wanted.join(",")
            )
        } else {
            format!(
                "none of its {messages} messages is a JSON sample of a pipebot topic this build replays"
            )
        };
        return Err(Exit::Usage(format!(
            "{}: no pipebot samples to replay ({what})",
            names.join(", ")
        )));
    }
    // Files hold the topics in poll batches: publish in the samples' own time order (stable,
    // so one topic's samples keep their recorded order).
    l.messages.sort_by_key(|m| m.log_time);
    Ok(l)
}

/// How many samples `pipebot replay` would publish from the recording held in `bytes` (all
/// topics), the same reading as for a file: never panics, whatever `bytes` holds. An error
/// is the line replay would refuse the file with.
pub fn replayable_samples(bytes: &[u8]) -> Result<usize, String> {
    let mut l = Loaded::default();
    let mut channels = HashMap::new();
    let scan = crate::mcap_in::read_bytes(bytes, |item| l.item(&mut channels, &[], item))
        .map_err(|e| e.to_string())?;
    if l.messages.is_empty() {
        return Err(format!(
            "no pipebot samples to replay ({} messages read)",
            scan.messages
        ));
    }
    Ok(l.messages.len())
}

impl Loaded {
    /// Takes one item of a recording: its channels in `channels` (id → topic, JSON?).
    fn item(
        &mut self,
        channels: &mut HashMap<u16, (String, bool)>,
        wanted: &[String],
        item: Item<'_>,
    ) {
        match item {
            Item::Channel {
                id,
                topic,
                message_encoding,
            } => {
                channels.insert(id, (topic.to_owned(), message_encoding == "json"));
            }
            Item::Message {
                channel_id,
                log_time,
                data,
            } => match channels.get(&channel_id) {
                Some((name, json)) => self.keep(name, *json, wanted, log_time, data),
                None => skip(
                    self,
                    "(no channel record)",
                    "its channel was never declared",
                ),
            },
            Item::Metadata { .. } => {}
        }
    }

    /// Keeps one message on topic `name` if it is replayed and `wanted`.
    fn keep(&mut self, name: &str, json: bool, wanted: &[String], log_time: u64, data: &[u8]) {
        if NEVER_REPLAYED.contains(&name) {
            skip(self, name, "never replayed (it arms or drives the motors)");
            return;
        }
        if !wanted.is_empty() && !wanted.iter().any(|w| w == name) {
            return;
        }
        let Some(info) = topics::by_name(name) else {
            skip(self, name, "not a pipebot topic of this build");
            return;
        };
        if !json {
            skip(self, name, "not JSON-encoded");
            return;
        }
        let topic = match self.topics.iter().position(|t| *t == info.name) {
            Some(i) => i,
            None => {
                self.topics.push(info.name);
                self.topics.len() - 1
            }
        };
        self.messages.push(Recorded {
            log_time,
            topic,
            data: data.to_vec(),
        });
    }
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
            } => start_ns.saturating_add((stamp_ns.saturating_sub(first_ns) as f64 / speed) as u64),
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

/// Checks the arguments against the live configuration.
fn check(args: &ReplayArgs, config: &Config) -> Result<(), String> {
    if !(args.speed.is_finite() && (MIN_SPEED..=MAX_SPEED).contains(&args.speed)) {
        return Err(format!(
            "--speed {:?}: expected a factor from {MIN_SPEED} to {MAX_SPEED} (as recorded: 1)",
            args.speed
        ));
    }
    if !(args.start_delay.is_finite() && (0.0..=MAX_START_DELAY_S).contains(&args.start_delay)) {
        return Err(format!(
            "--start-delay {:?}: expected 0 to {MAX_START_DELAY_S} s",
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
pub fn main(config: Option<&Path>, args: &ReplayArgs) -> Result<ExitCode, Exit> {
    logging::init_tool();
    let file = pipebot_config::find_config_file(config);
    let cfg = Config::load(file.as_deref()).map_err(Exit::usage)?.config;
    check(args, &cfg).map_err(Exit::Usage)?;
    let loaded = load(&args.files, &args.topics)?;
    for (topic, (n, why)) in &loaded.skipped {
        eprintln!("pipebot: {n} samples of {topic} left out: {why}");
    }
    let mut opts = pipebot_daemon::bus_options(&cfg, "pipebot-replay");
    opts.prefix = Some(args.prefix.clone());
    // The bus itself, not the configuration, says whether a robot is live there.
    if let Some(m) = pipebot_bus::live_daemon_refusal(&opts, "a replay").map_err(Exit::usage)? {
        return Err(Exit::usage(format_args!("{m}; pick another --prefix")));
    }
    let bus = Bus::open(&opts).map_err(Exit::failure)?;
    let mut pubs: Vec<Box<dyn Replayer>> = Vec::new();
    for t in &loaded.topics {
        match with_topic(t, MakeReplayer { bus: &bus }) {
            Some(Ok(p)) => pubs.push(p),
            Some(Err(e)) => return Err(Exit::failure(e)),
            None => return Err(Exit::usage(pipebot_recorder::unknown_topic(t))),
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
                return Err(Exit::failure(format_args!("{m}; stopped")));
            }
        }
        // A crafted recording may span 584 years: a wait beyond what Duration holds is
        // the longest one (Ctrl-C still ends it).
        let due = Duration::try_from_secs_f64((m.log_time - t0_log) as f64 * 1e-9 / args.speed)
            .unwrap_or(Duration::MAX);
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
    let printed = (|| {
        outln!("{:<28} {:>9} {:>7}", "TOPIC", "PUBLISHED", "FAILED")?;
        for (i, t) in loaded.topics.iter().enumerate() {
            outln!("{t:<28} {:>9} {:>7}", published[i], failed[i])?;
        }
        Ok(())
    })();
    let code = verdict(failed.iter().all(|&f| f == 0));
    Ok(crate::output::exit_code(printed, code))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recording(topic: &str, n: u64) -> Vec<u8> {
        let mut buf = Vec::new();
        {
            let mut w = mcap::WriteOptions::new()
                .compression(None)
                .create(std::io::Cursor::new(&mut buf))
                .unwrap();
            let ch = w
                .add_channel(0, topic, "json", &Default::default())
                .unwrap();
            for i in 0..n {
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: i as u32,
                        log_time: i,
                        publish_time: i,
                    },
                    b"{}",
                )
                .unwrap();
            }
            w.finish().unwrap();
        }
        buf
    }

    #[test]
    fn replayable_samples_are_counted_and_nothing_to_replay_is_refused() {
        assert_eq!(replayable_samples(&recording(topics::RANGE.name, 7)), Ok(7));
        assert_eq!(
            replayable_samples(&recording(topics::SAFETY.name, 7)),
            Err("no pipebot samples to replay (7 messages read)".into())
        );
        assert_eq!(
            replayable_samples(&recording(topics::RANGE.name, 0)),
            Err("no pipebot samples to replay (0 messages read)".into())
        );
        assert_eq!(
            replayable_samples(b"random bytes"),
            Err("not an MCAP file (no MCAP magic at its start)".into())
        );
    }

    #[test]
    fn restamping_saturates_instead_of_overflowing() {
        let r = Restamp::Now {
            start_ns: u64::MAX - 5,
            first_ns: 0,
            speed: MIN_SPEED,
        };
        assert_eq!(r.apply(u64::MAX), u64::MAX);
    }
}
