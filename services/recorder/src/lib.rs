//! Records pipebot topics to MCAP files that Foxglove, the `mcap` tools and `pipebot plot`
//! read (the convention is in docs/recording.md).
//!
//! * One channel per topic, named as the iceoryx2 service (`pipebot/imu`); messages are
//!   `serde_json` of the `pipebot_msgs` type (what `pipebot echo --json` prints), each
//!   channel's schema a JSON Schema generated from the type ([`json_schema`]); `log_time` and
//!   `publish_time` are the sample's `header.stamp_ns`, `sequence` the low 32 bits of
//!   `header.seq`.
//! * The bus side ([`Recorder::poll`]) drains plain polled subscribers (a recorder costs the
//!   publishers nothing), serialises each sample and hands it to the writer thread through a
//!   bounded queue: a slow disk fills the queue, whose overflow is counted per topic
//!   (`queue_full`), and never blocks the bus. Samples lost before the recorder read them
//!   (its subscriber's queue overflowed) show as gaps in `header.seq` and are counted too
//!   (`seq_gaps`). Both are reported at the end and in each file's `pipebot` metadata.
//! * The writer closes a chunk at least every [`RecordOptions::flush_interval`] (500 ms by
//!   default) and syncs it to the disk, so a recording cut short by SIGKILL or power loss
//!   reads up to its last complete chunk: at most the last flush interval (plus the queue's
//!   backlog) is lost.
//! * Size- and age-based rotation: the first file is the path given, the next ones
//!   `<stem>_0002.mcap`, `<stem>_0003.mcap`, … ([`segment_path`]); each file declares every
//!   channel and reads on its own.
//! * Retention ([`Retention`], for a directory of the recorder's own files): the oldest
//!   files go to keep the total under a budget and the disk above a free-space floor; below
//!   the floor with nothing left to delete, samples are counted (`disk_full`), not written.
//!   Files count by the space they take on the disk (their blocks), reserves included.
//! * A recording never overwrites a file: each is created new (`O_EXCL`), and a name taken
//!   (a restart within the same second, a clock stepped back) becomes `<stem>-1.mcap`,
//!   `<stem>-2.mcap`, … ([`create_new`]). The writer holds a lock on the open file.
//! * A file cut short ([`repair()`]): its summary and footer are rebuilt from its complete
//!   records, the torn tail dropped and counted, the space reserved ahead given back, so
//!   that indexed readers open it.
#![warn(missing_docs)]

mod decode;
pub mod repair;
mod reserve;
mod retention;
mod writer;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{Sender, TrySendError};
use pipebot_bus::{Bus, BusError, JsonTap, Offered};
use pipebot_msgs::topics;

pub use decode::decode;
pub use repair::{
    Outcome as RepairOutcome, RepairError, Repaired, release_reserves, repair, repair_dir,
};
pub use retention::Retention;
// The schemas and the topic table live with the message types, shared with the Foxglove
// server; re-exported here, where the recorder's users have always found them.
pub use pipebot_msgs::{TopicVisitor, json_schema, with_topic};
pub use writer::{create_new, segment_path};

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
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
    /// A file could not be created or written.
    #[error("cannot {what} {}: {source}", path.display())]
    Io {
        /// What was being done.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The MCAP writer failed (usually an I/O error underneath).
    #[error("writing {}: {reason}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The error.
        reason: String,
    },
    /// The writer thread stopped (after an error it reports at [`Recorder::finish`]).
    #[error("the recorder's writer thread stopped")]
    WriterGone,
}

/// How to record.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The first file; rotated files are named after it ([`segment_path`]).
    pub path: PathBuf,
    /// Start a new file once this many bytes of messages are in the current one (`None`:
    /// never).
    pub rotate_bytes: Option<u64>,
    /// Start a new file once the current one is this old (`None`: never).
    pub rotate_after: Option<Duration>,
    /// Samples the queue between the bus side and the writer holds; beyond it samples are
    /// dropped and counted (`queue_full`).
    pub queue_len: usize,
    /// Longest time a written sample waits in an open chunk before the chunk is closed and
    /// synced: the most a crash can lose (plus the queue's backlog).
    pub flush_interval: Duration,
    /// Chunk size, bytes: a chunk closes when it reaches it even before `flush_interval`.
    pub chunk_bytes: u64,
    /// `fsync` each closed chunk (durable against power loss, not only against SIGKILL).
    pub sync: bool,
    /// Which older recordings to delete as this one grows (`None`: none; only for a
    /// directory that holds the recorder's files, never for a path a user gave).
    pub retention: Option<Retention>,
    /// Key-values of each file's `pipebot` metadata record (`version`, `started_utc`,
    /// `config`); the recorder adds `drops` and `segment` when it closes the file.
    pub metadata: BTreeMap<String, String>,
}

impl RecordOptions {
    /// Options for a recording at `path`: no rotation, a 4096-sample queue, a chunk closed
    /// every 500 ms, synced; metadata `version` and `started_utc` filled in.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        let mut metadata = BTreeMap::new();
        metadata.insert("version".into(), env!("CARGO_PKG_VERSION").to_owned());
        metadata.insert("started_utc".into(), utc_now());
        Self {
            path: path.into(),
            rotate_bytes: None,
            rotate_after: None,
            queue_len: 4096,
            flush_interval: Duration::from_millis(500),
            chunk_bytes: 1024 * 1024,
            sync: true,
            retention: None,
            metadata,
        }
    }

    fn check(&self) -> Result<(), RecordError> {
        let bad = |what, reason: String| Err(RecordError::BadOption { what, reason });
        if self.queue_len == 0 {
            return bad("queue length", "must be at least 1".into());
        }
        let (lo, hi) = writer::FLUSH_RANGE;
        if self.flush_interval < lo || self.flush_interval > hi {
            return bad(
                "flush interval",
                format!(
                    "{:?} is out of range, expected {lo:?} to {hi:?}",
                    self.flush_interval
                ),
            );
        }
        if self.rotate_bytes == Some(0) || self.rotate_after == Some(Duration::ZERO) {
            return bad("rotation", "0 means never: give None".into());
        }
        Ok(())
    }
}

/// Counts of one topic over a file or a whole recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicReport {
    /// The topic.
    pub topic: &'static str,
    /// Samples written to the file(s).
    pub written: u64,
    /// Samples dropped because the writer's queue was full (the disk was too slow).
    pub queue_full: u64,
    /// Samples lost before the recorder read them (gaps in `header.seq`).
    pub seq_gaps: u64,
    /// Samples not written because the disk was below the retention floor, or full.
    pub disk_full: u64,
}

/// The outcome of a recording.
#[derive(Debug)]
pub struct Report {
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
    /// Counts per recorded topic, over all files.
    pub topics: Vec<TopicReport>,
    /// The error that ended the recording early, if any (the files listed are closed).
    pub error: Option<RecordError>,
}

impl Report {
    /// Samples written in all.
    pub fn written(&self) -> u64 {
        self.topics.iter().map(|t| t.written).sum()
    }

    /// Samples dropped, lost or not written for want of disk, in all.
    pub fn dropped(&self) -> u64 {
        self.topics
            .iter()
            .map(|t| t.queue_full + t.seq_gaps + t.disk_full)
            .sum()
    }

    /// A table for a person: one line per topic.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{:<28} {:>9} {:>11} {:>9} {:>10}\n",
            "TOPIC", "WRITTEN", "QUEUE_FULL", "SEQ_GAPS", "DISK_FULL"
        );
        for t in &self.topics {
            s += &format!(
                "{:<28} {:>9} {:>11} {:>9} {:>10}\n",
                t.topic, t.written, t.queue_full, t.seq_gaps, t.disk_full
            );
        }
        s
    }
}

/// Per-topic drop counters, shared between the bus side and the writer.
#[derive(Debug, Default)]
pub(crate) struct TopicCounters {
    queue_full: AtomicU64,
    seq_gaps: AtomicU64,
}

impl TopicCounters {
    fn drops(&self) -> (u64, u64) {
        (writer::load(&self.queue_full), writer::load(&self.seq_gaps))
    }
}

/// A serialised sample on its way to the writer.
pub(crate) struct Item {
    channel: u16,
    stamp_ns: u64,
    seq: u64,
    data: Vec<u8>,
}

/// The error for a topic name that is not a pipebot topic.
pub fn unknown_topic(name: &str) -> RecordError {
    let known: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
    RecordError::UnknownTopic {
        name: name.to_owned(),
        known: known.join(", "),
    }
}

/// The bus side of one recorded topic: its samples, as JSON, into the writer's queue.
struct Tap {
    json: Box<dyn JsonTap>,
    channel: u16,
}

impl Tap {
    fn drain(&mut self, tx: &Sender<Item>, counters: &TopicCounters) -> Result<u64, RecordError> {
        let channel = self.channel;
        let (n, writer_gone) = pipebot_bus::forward(
            self.json.as_mut(),
            &counters.queue_full,
            |stamp_ns, seq, data| Item {
                channel,
                stamp_ns,
                seq,
                data,
            },
            |item| match tx.try_send(item) {
                Ok(()) => Offered::Taken,
                Err(TrySendError::Full(_)) => Offered::Full,
                Err(TrySendError::Disconnected(_)) => Offered::Gone,
            },
        )?;
        if writer_gone {
            return Err(RecordError::WriterGone);
        }
        counters
            .seq_gaps
            .store(self.json.missed(), Ordering::Relaxed);
        Ok(n)
    }
}

/// Subscribes to topic `name` as channel `channel`; `None` if no pipebot topic has that name.
fn open_tap(
    bus: &Bus,
    name: &str,
    channel: u16,
) -> Option<Result<(Tap, writer::ChannelSpec), RecordError>> {
    let opened = pipebot_bus::json_tap(bus, name)?;
    Some(
        opened
            .map(|(json, spec)| (Tap { json, channel }, spec))
            .map_err(RecordError::from),
    )
}

/// A running recording: subscribers on the bus side, a writer thread behind a bounded queue.
///
/// Ports are bound to the thread that created them: create, poll and finish the recorder on
/// one thread.
pub struct Recorder {
    path: PathBuf,
    taps: Vec<Tap>,
    tx: Option<Sender<Item>>,
    counters: Arc<[TopicCounters]>,
    names: Vec<&'static str>,
    writer: Option<JoinHandle<writer::WriterResult>>,
}

impl Recorder {
    /// Subscribes to `topic_names` (every pipebot topic when empty), creates the first file
    /// and starts the writer thread.
    pub fn start(
        bus: &Bus,
        topic_names: &[String],
        mut opts: RecordOptions,
    ) -> Result<Self, RecordError> {
        opts.check()?;
        let mut names: Vec<&str> = Vec::new();
        if topic_names.is_empty() {
            names.extend(topics::ALL.iter().map(|t| t.name));
        } else {
            for n in topic_names {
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
        let first = writer::Segment::create(&opts, &channels, &counters, 1)?;
        // The name taken may differ from the one asked for (it existed): the rotated files
        // are named after the one taken, so they never collide with the older recording's.
        opts.path = first.path().to_path_buf();
        let path = opts.path.clone();
        let (tx, rx) = crossbeam::channel::bounded(opts.queue_len);
        let c = counters.clone();
        let writer = std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || writer::run(rx, first, opts, channels, c))
            .map_err(|e| RecordError::Io {
                what: "start the writer thread for",
                path: PathBuf::from("the recording"),
                source: e,
            })?;
        Ok(Self {
            path,
            taps,
            tx: Some(tx),
            counters,
            names: names.clone(),
            writer: Some(writer),
        })
    }

    /// The first file, as created: the path asked for, or `<stem>-N.<ext>` when a file of
    /// that name existed.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// The topics recorded, in channel order.
    pub fn topics(&self) -> &[&'static str] {
        &self.names
    }

    /// Drains every subscriber into the queue; returns the samples taken off the bus.
    /// Call it more often than the shortest topic queue fills (IMU: 32 samples at 200 Hz,
    /// 160 ms); every 10–50 ms is right.
    pub fn poll(&mut self) -> Result<u64, RecordError> {
        let Some(tx) = &self.tx else {
            return Err(RecordError::WriterGone);
        };
        let mut n = 0;
        for (tap, counters) in self.taps.iter_mut().zip(self.counters.iter()) {
            n += tap.drain(tx, counters)?;
        }
        Ok(n)
    }

    /// Stops: hangs up the queue, lets the writer write what is queued, close the file and
    /// exit; returns what was recorded.
    pub fn finish(mut self) -> Report {
        self.tx = None;
        let writer::WriterResult { files, error } = match self.writer.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) | None => writer::WriterResult {
                files: Vec::new(),
                error: Some(RecordError::WriterGone),
            },
        };
        let mut topics: Vec<TopicReport> = self
            .names
            .iter()
            .map(|&topic| TopicReport {
                topic,
                written: 0,
                queue_full: 0,
                seq_gaps: 0,
                disk_full: 0,
            })
            .collect();
        for (_, per_file) in &files {
            for (sum, f) in topics.iter_mut().zip(per_file) {
                sum.written += f.written;
                sum.queue_full += f.queue_full;
                sum.seq_gaps += f.seq_gaps;
                sum.disk_full += f.disk_full;
            }
        }
        Report {
            files: files.into_iter().map(|(p, _)| p).collect(),
            topics,
            error,
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // Dropped without finish (a panic on the bus side): still close the file.
        self.tx = None;
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

/// The current UTC time as RFC 3339 (`2026-12-13T14:07:04Z`), for the files' metadata.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    utc_from_unix(secs)
}

/// Unix seconds as an RFC 3339 UTC time (Howard Hinnant's days-to-civil algorithm).
pub fn utc_from_unix(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formatting() {
        assert_eq!(utc_from_unix(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_from_unix(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_from_unix(1_797_170_824), "2026-12-13T14:07:04Z");
    }

    #[test]
    fn segment_names() {
        let p = std::path::Path::new("/data/run.mcap");
        assert_eq!(segment_path(p, 1), p);
        assert_eq!(
            segment_path(p, 2),
            std::path::Path::new("/data/run_0002.mcap")
        );
        assert_eq!(
            segment_path(std::path::Path::new("x"), 12),
            std::path::Path::new("x_0012")
        );
    }
}

#[cfg(test)]
mod queue_tests {
    use super::*;
    use pipebot_msgs::ImuSample;
    use pipebot_system_tests::TestBus;

    #[test]
    fn a_full_queue_counts_drops_instead_of_blocking() {
        let bus = TestBus::new();
        let node = bus.open("queue-test");
        let mut publisher = node.publisher(&topics::IMU, 1).unwrap();
        let (mut tap, _spec) = open_tap(&node, topics::IMU.name, 0).unwrap().unwrap();
        // A writer that never reads: the queue holds 3 samples.
        let (tx, rx) = crossbeam::channel::bounded::<Item>(3);
        for i in 0..10u64 {
            let mut s = ImuSample::default();
            s.header.stamp_ns = 1_000 + i;
            publisher.publish(s).unwrap();
        }
        let counters = TopicCounters::default();
        let started = std::time::Instant::now();
        let taken = tap.drain(&tx, &counters).unwrap();
        assert_eq!(taken, 10, "every sample was taken off the bus");
        assert_eq!(counters.drops(), (7, 0), "7 dropped on the full queue");
        assert_eq!(rx.len(), 3);
        // What was queued is the oldest, in order.
        let seqs: Vec<u64> = rx.try_iter().map(|i| i.seq).collect();
        assert_eq!(seqs, vec![0, 1, 2]);
        // Not blocked: drain returned at once (a blocking send would never return here).
        assert!(started.elapsed() < std::time::Duration::from_secs(5));
    }
}
