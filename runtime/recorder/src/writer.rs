//! The writer thread: MCAP files, chunk flushing, rotation, retention, the per-file metadata.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, RecvTimeoutError};
use mcap::records::{MessageHeader, Metadata};

use crate::retention;
use crate::{Item, RecordError, RecordOptions, TopicCounters, TopicReport};

/// Bytes a message record adds to its payload (opcode, length, channel, sequence, two times).
const MESSAGE_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// How often the writer checks the retention policy besides at start and at each rotation:
/// the open file grows against the budget, and other writers eat the free space.
const RETENTION_CHECK: Duration = Duration::from_secs(2);

/// One topic as the files declare it.
#[derive(Debug, Clone)]
pub(crate) struct ChannelSpec {
    pub topic: &'static str,
    pub type_name: &'static str,
    pub schema: Vec<u8>,
}

/// The file behind the MCAP writer: buffered, and made durable on every flush (the writer
/// flushes after closing a chunk), so a power loss, not only a SIGKILL, keeps every chunk
/// closed before it.
pub(crate) struct Sink {
    file: BufWriter<File>,
    sync: bool,
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()?;
        if self.sync {
            self.file.get_ref().sync_data()?;
        }
        Ok(())
    }
}

impl Seek for Sink {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

/// The path of segment `index` (1-based) of a recording named `base`: `base` itself first,
/// then `<stem>_0002.<ext>`, `<stem>_0003.<ext>`, … next to it.
pub fn segment_path(base: &Path, index: u32) -> PathBuf {
    if index <= 1 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let name = match base.extension() {
        Some(ext) => format!("{stem}_{index:04}.{}", ext.to_string_lossy()),
        None => format!("{stem}_{index:04}"),
    };
    base.with_file_name(name)
}

/// One open MCAP file.
pub(crate) struct Segment {
    writer: mcap::Writer<Sink>,
    path: PathBuf,
    index: u32,
    channel_ids: Vec<u16>,
    written: Vec<u64>,
    /// Samples of each topic not written while the disk was short of space (retention).
    disk_full: Vec<u64>,
    /// (queue_full, seq_gaps) of each topic when the file was opened.
    drops_at_open: Vec<(u64, u64)>,
    bytes: u64,
    opened: Instant,
    dirty: bool,
}

impl Segment {
    /// Creates segment `index` of the recording and declares every channel in it, so each
    /// file reads on its own.
    pub(crate) fn create(
        opts: &RecordOptions,
        channels: &[ChannelSpec],
        counters: &[TopicCounters],
        index: u32,
    ) -> Result<Self, RecordError> {
        let path = segment_path(&opts.path, index);
        let io = |e: std::io::Error| RecordError::Io {
            what: "create",
            path: path.clone(),
            source: e,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(&path).map_err(io)?;
        let sink = Sink {
            file: BufWriter::with_capacity(256 * 1024, file),
            sync: opts.sync,
        };
        let mcap_err = |e: mcap::McapError| RecordError::Mcap {
            path: path.clone(),
            reason: e.to_string(),
        };
        // Chunks are built in memory and written whole (no seeking back to patch a chunk
        // header), so a crash leaves at worst one truncated record at the end of the file.
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .chunk_size(Some(opts.chunk_bytes))
            .disable_seeking(true)
            .create(sink)
            .map_err(mcap_err)?;
        let mut channel_ids = Vec::with_capacity(channels.len());
        for c in channels {
            let schema = writer
                .add_schema(c.type_name, "jsonschema", &c.schema)
                .map_err(mcap_err)?;
            let id = writer
                .add_channel(schema, c.topic, "json", &BTreeMap::new())
                .map_err(mcap_err)?;
            channel_ids.push(id);
        }
        // The schemas and channels reach the disk at once: a file cut short later still
        // names its topics.
        writer.flush().map_err(mcap_err)?;
        Ok(Self {
            writer,
            path,
            index,
            channel_ids,
            written: vec![0; channels.len()],
            disk_full: vec![0; channels.len()],
            drops_at_open: counters.iter().map(TopicCounters::drops).collect(),
            bytes: 0,
            opened: Instant::now(),
            dirty: false,
        })
    }

    fn mcap_err(&self, e: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    fn write(&mut self, item: &Item) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id: self.channel_ids[item.channel as usize],
            // The convention: MCAP's 32-bit sequence is the low half of header.seq.
            sequence: item.seq as u32,
            log_time: item.stamp_ns,
            publish_time: item.stamp_ns,
        };
        self.writer
            .write_to_known_channel(&header, &item.data)
            .map_err(|e| self.mcap_err(e))?;
        self.written[item.channel as usize] += 1;
        self.bytes += item.data.len() as u64 + MESSAGE_OVERHEAD;
        self.dirty = true;
        Ok(())
    }

    /// Closes the open chunk and pushes it to the disk.
    fn flush(&mut self) -> Result<(), RecordError> {
        if self.dirty {
            self.writer.flush().map_err(|e| self.mcap_err(e))?;
            self.dirty = false;
        }
        Ok(())
    }

    /// Writes the metadata, the summary and the footer, and closes the file.
    fn close(
        mut self,
        opts: &RecordOptions,
        channels: &[ChannelSpec],
        counters: &[TopicCounters],
    ) -> Result<(PathBuf, Vec<TopicReport>), RecordError> {
        let reports: Vec<TopicReport> = channels
            .iter()
            .zip(counters)
            .zip(self.written.iter().zip(&self.drops_at_open))
            .zip(&self.disk_full)
            .map(|(((c, k), (&written, &(full0, gaps0))), &disk_full)| {
                let (full, gaps) = k.drops();
                TopicReport {
                    topic: c.topic,
                    written,
                    queue_full: full - full0,
                    seq_gaps: gaps - gaps0,
                    disk_full,
                }
            })
            .collect();
        let mut meta = opts.metadata.clone();
        meta.insert("drops".into(), drops_json(&reports));
        meta.insert("segment".into(), self.index.to_string());
        self.writer
            .write_metadata(&Metadata {
                name: "pipebot".into(),
                metadata: meta,
            })
            .map_err(|e| self.mcap_err(e))?;
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        let mut sink = self.writer.into_inner();
        sink.flush().map_err(|e| RecordError::Io {
            what: "close",
            path: self.path.clone(),
            source: e,
        })?;
        Ok((self.path, reports))
    }
}

/// The per-topic counts of one file as the `drops` metadata value: a JSON object
/// `{"topic": {"written": n, "queue_full": n, "seq_gaps": n}, …}`.
fn drops_json(reports: &[TopicReport]) -> String {
    let mut m = serde_json::Map::new();
    for r in reports {
        m.insert(
            r.topic.to_owned(),
            serde_json::json!({
                "written": r.written,
                "queue_full": r.queue_full,
                "seq_gaps": r.seq_gaps,
                "disk_full": r.disk_full,
            }),
        );
    }
    serde_json::Value::Object(m).to_string()
}

/// What the writer thread returns.
pub(crate) struct WriterResult {
    /// The files closed, in order, and each one's counts.
    pub files: Vec<(PathBuf, Vec<TopicReport>)>,
    /// What ended the recording early.
    pub error: Option<RecordError>,
}

/// The retention policy's state in the writer: whether writing is paused for want of space.
struct Keeper {
    paused: bool,
    next_check: Instant,
}

impl Keeper {
    /// Applies the policy (if any) with `open` the file being written.
    fn check(&mut self, opts: &RecordOptions, open: &Path) {
        let Some(policy) = &opts.retention else {
            return;
        };
        let done = retention::enforce(policy, open);
        if done.short_of_space != self.paused {
            if done.short_of_space {
                tracing::warn!(
                    dir = %open.parent().unwrap_or(Path::new(".")).display(),
                    "recording paused: the disk is below its free-space floor with no old \
                     recording left to delete; samples are counted as disk_full"
                );
            } else {
                tracing::info!(file = %open.display(), "recording resumed: space is free again");
            }
            self.paused = done.short_of_space;
        }
        self.next_check = Instant::now() + RETENTION_CHECK;
    }
}

/// Runs the writer until the bus side hangs up: writes samples, closes a chunk every
/// `flush_interval`, rotates on size and age, applies the retention policy.
pub(crate) fn run(
    rx: Receiver<Item>,
    first: Segment,
    opts: RecordOptions,
    channels: Vec<ChannelSpec>,
    counters: Arc<[TopicCounters]>,
) -> WriterResult {
    let mut done = Vec::new();
    let mut seg = first;
    let mut keeper = Keeper {
        paused: false,
        next_check: Instant::now(),
    };
    keeper.check(&opts, &seg.path);
    let mut next_flush = Instant::now() + opts.flush_interval;
    let result = (|| -> Result<(), RecordError> {
        loop {
            let wait = next_flush.saturating_duration_since(Instant::now());
            match rx.recv_timeout(wait) {
                Ok(item) if keeper.paused => seg.disk_full[item.channel as usize] += 1,
                Ok(item) => seg.write(&item)?,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return Ok(()),
            }
            let now = Instant::now();
            if now >= next_flush {
                seg.flush()?;
                next_flush = now + opts.flush_interval;
            }
            let full = opts.rotate_bytes.is_some_and(|b| seg.bytes >= b);
            let old = opts.rotate_after.is_some_and(|d| seg.opened.elapsed() >= d);
            if full || old {
                let next = Segment::create(&opts, &channels, &counters, seg.index + 1)?;
                let closed = std::mem::replace(&mut seg, next);
                let path = closed.path.clone();
                done.push(closed.close(&opts, &channels, &counters)?);
                tracing::info!(file = %path.display(), "recording rotated");
                keeper.check(&opts, &seg.path);
                next_flush = Instant::now() + opts.flush_interval;
            } else if now >= keeper.next_check {
                keeper.check(&opts, &seg.path);
            }
        }
    })();
    let written_before: u64 = seg.written.iter().sum();
    let error = match seg.close(&opts, &channels, &counters) {
        Ok(last) => {
            done.push(last);
            result.err()
        }
        Err(e) => {
            tracing::error!(written_before, "cannot close the recording: {e}");
            Some(result.err().unwrap_or(e))
        }
    };
    WriterResult { files: done, error }
}

/// Bounds of the flush interval the options accept.
pub(crate) const FLUSH_RANGE: (Duration, Duration) =
    (Duration::from_millis(10), Duration::from_secs(10));

/// Marks a counter update visible to the writer's snapshot.
pub(crate) fn load(a: &std::sync::atomic::AtomicU64) -> u64 {
    a.load(Ordering::Relaxed)
}
