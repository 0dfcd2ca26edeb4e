//! The writer thread: MCAP files, chunk flushing, rotation, retention, the per-file metadata.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, RecvTimeoutError};
use mcap::records::{MessageHeader, Metadata};

use crate::reserve::{Reserve, Room, is_full_io};
use crate::retention;
use crate::{Item, RecordError, RecordOptions, TopicCounters, TopicReport};

/// Bytes a message record adds to its payload (opcode, length, channel, sequence, two times).
const MESSAGE_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// How often the writer checks the retention policy besides at start and at each rotation:
/// the open file grows against the budget, and other writers eat the free space.
const RETENTION_CHECK: Duration = Duration::from_secs(2);

/// One topic as the files declare it: its name, type and JSON Schema.
pub(crate) type ChannelSpec = pipebot_bus::JsonChannel;

/// The file behind the MCAP writer: buffered, and made durable on every flush (the writer
/// flushes after closing a chunk), so a power loss, not only a SIGKILL, keeps every chunk
/// closed before it.
pub(crate) struct Sink {
    file: BufWriter<File>,
    sync: bool,
    /// Bytes taken so far (the file's length once flushed), shared with the [`Segment`] for
    /// its [`Reserve`].
    pos: Arc<AtomicU64>,
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.pos.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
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

/// Highest collision suffix [`create_new`] tries (`<stem>-9999.<ext>`).
const MAX_SUFFIX: u32 = 9999;

/// `path` with the collision suffix `n` (`run.mcap`, 3 → `run-3.mcap`).
fn suffixed(path: &Path, n: u32) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(ext) => format!("{stem}-{n}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{n}"),
    };
    path.with_file_name(name)
}

/// Creates a new file at `path`, or, when that name is taken (a restart within the same
/// second, a clock stepped back, a name given twice), at `<stem>-1.<ext>`, `<stem>-2.<ext>`,
/// …: an existing file is never opened, let alone truncated (`O_EXCL`, so two recorders
/// racing for one name get two files). Returns the file and the name it got.
pub fn create_new(path: &Path) -> io::Result<(File, PathBuf)> {
    for n in 0..=MAX_SUFFIX {
        let p = if n == 0 {
            path.to_path_buf()
        } else {
            suffixed(path, n)
        };
        match OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&p)
        {
            Ok(f) => return Ok((f, p)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(e),
        }
    }
    Err(io::Error::new(
        io::ErrorKind::AlreadyExists,
        format!("the name and its {MAX_SUFFIX} numbered variants are all taken"),
    ))
}

/// Takes the advisory lock that tells a repair ([`crate::repair`]) the file is being
/// written; the kernel drops it when the writer closes the file or dies.
pub(crate) fn lock_for_writing(file: &File) {
    // A filesystem without flock (some network filesystems) records unlocked: a repair
    // there could not tell an open recording from a crashed one, hence the warning.
    if let Err(e) = rustix::fs::flock(file, rustix::fs::FlockOperation::NonBlockingLockExclusive) {
        tracing::warn!("cannot lock the recording ({e}): a repair would not know it is open");
    }
}

/// One open MCAP file.
pub(crate) struct Segment {
    writer: mcap::Writer<Sink>,
    path: PathBuf,
    index: u32,
    channel_ids: Vec<u16>,
    written: Vec<u64>,
    /// Samples of each topic not written while the disk was short of space (retention) or
    /// full (the reserve).
    disk_full: Vec<u64>,
    /// Space allocated ahead of the file's end.
    reserve: Reserve,
    /// Bytes the MCAP writer has written to the file (see [`Sink`]).
    pos: Arc<AtomicU64>,
    /// Chunks closed by a flush so far (others closed when full), for the summary's size.
    flushes: u64,
    /// Whether the disk was full at the last sample (to log the change once).
    full: bool,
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
        let wanted = segment_path(&opts.path, index);
        let io_err = |path: &Path, e: std::io::Error| RecordError::Io {
            what: "create",
            path: path.to_path_buf(),
            source: e,
        };
        if let Some(dir) = wanted.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| io_err(&wanted, e))?;
        }
        let (file, path) = create_new(&wanted).map_err(|e| io_err(&wanted, e))?;
        if path != wanted {
            tracing::warn!(
                taken = %wanted.display(),
                file = %path.display(),
                "a file of that name exists: recording to a new name instead"
            );
        }
        lock_for_writing(&file);
        let io = |e: std::io::Error| io_err(&path, e);
        let mut reserve = Reserve::new(file.try_clone().map_err(io)?, opts.chunk_bytes);
        let pos = Arc::new(AtomicU64::new(0));
        let sink = Sink {
            file: BufWriter::with_capacity(256 * 1024, file),
            sync: opts.sync,
            pos: pos.clone(),
        };
        // Room for the schemas and channels, and for closing the file at once.
        let declarations: u64 = channels.iter().map(|c| c.schema.len() as u64 + 256).sum();
        if reserve.make_room(0, declarations, 0) == Room::Full {
            let _ = std::fs::remove_file(&path);
            return Err(io(std::io::Error::from_raw_os_error(
                rustix::io::Errno::NOSPC.raw_os_error(),
            )));
        }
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
            reserve,
            pos,
            flushes: 0,
            full: false,
            drops_at_open: counters.iter().map(TopicCounters::drops).collect(),
            bytes: 0,
            opened: Instant::now(),
            dirty: false,
        })
    }

    /// The file's name as created.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, e: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// Writes one sample, or counts it as `disk_full` if the disk has no room for it.
    fn write(&mut self, item: &Item) -> Result<(), RecordError> {
        let bytes = item.data.len() as u64 + MESSAGE_OVERHEAD;
        let room = self
            .reserve
            .make_room(self.pos.load(Ordering::Relaxed), bytes, self.flushes);
        if (room == Room::Full) != self.full {
            self.full = room == Room::Full;
            if self.full {
                tracing::warn!(
                    file = %self.path.display(),
                    "recording paused: the disk is full; samples are counted as disk_full"
                );
            } else {
                tracing::info!(file = %self.path.display(), "recording resumed: the disk has room again");
            }
        }
        if self.full {
            self.disk_full[item.channel as usize] += 1;
            return Ok(());
        }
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
            self.flushes += 1;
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
        let io = |e| RecordError::Io {
            what: "close",
            path: self.path.clone(),
            source: e,
        };
        sink.flush().map_err(io)?;
        self.reserve
            .release(self.pos.load(Ordering::Relaxed))
            .map_err(io)?;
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
    // While a rotation failed for want of space: when to try again.
    let mut rotate_at: Option<Instant> = None;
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
            if (full || old) && rotate_at.is_none_or(|t| now >= t) {
                let next = match Segment::create(&opts, &channels, &counters, seg.index + 1) {
                    Ok(next) => next,
                    // No room for a new file: this one goes on (its reserve closes it).
                    Err(RecordError::Io { source, path, .. }) if is_full_io(&source) => {
                        if rotate_at.is_none() {
                            tracing::warn!(
                                file = %path.display(),
                                "cannot rotate: the disk is full; the open file goes on"
                            );
                        }
                        rotate_at = Some(now + RETENTION_CHECK);
                        continue;
                    }
                    Err(e) => return Err(e),
                };
                rotate_at = None;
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::MetadataExt;
    use std::process::Command;

    /// A tmpfs of a few MiB on a temporary directory, unmounted when dropped.
    struct SmallDisk(tempfile::TempDir);

    impl SmallDisk {
        /// `None` where this process may not mount (no CAP_SYS_ADMIN).
        fn mount(mib: u32) -> Option<Self> {
            let dir = tempfile::tempdir().unwrap();
            let ok = Command::new("mount")
                .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
                .arg(dir.path())
                .status()
                .is_ok_and(|s| s.success());
            ok.then_some(Self(dir))
        }
    }

    impl Drop for SmallDisk {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg("-l").arg(self.0.path()).status();
        }
    }

    fn item(seq: u64) -> Item {
        Item {
            channel: 0,
            stamp_ns: 1_000_000 * (seq + 1),
            seq,
            data: format!("{{\"seq\":{seq},\"pad\":\"{}\"}}", "x".repeat(200)).into_bytes(),
        }
    }

    #[test]
    fn a_name_taken_is_never_opened_and_the_next_free_one_is_used() {
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("run.mcap");
        let (_a, first) = create_new(&base).unwrap();
        let (_b, second) = create_new(&base).unwrap();
        assert_eq!(first, base);
        assert_eq!(second, dir.path().join("run-1.mcap"));
        // A rotated file whose name an older recording holds (its first file deleted by
        // retention, the clock back at the same second).
        let old = dir.path().join("run_0002.mcap");
        std::fs::write(&old, b"an older recording").unwrap();
        let opts = RecordOptions {
            sync: false,
            ..RecordOptions::new(&base)
        };
        let channels = vec![ChannelSpec {
            topic: "pipebot/imu",
            type_name: "pipebot.ImuSample",
            schema: b"{}".to_vec(),
        }];
        let counters: Arc<[TopicCounters]> = vec![TopicCounters::default()].into();
        let seg = Segment::create(&opts, &channels, &counters, 2).unwrap();
        assert_eq!(seg.path(), dir.path().join("run_0002-1.mcap"));
        assert_eq!(std::fs::read(&old).unwrap(), b"an older recording");
        // A dangling symlink is a name taken too: nothing is created through it.
        let target = dir.path().join("elsewhere.mcap");
        let link = dir.path().join("link.mcap");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let (_c, got) = create_new(&link).unwrap();
        assert_eq!(got, dir.path().join("link-1.mcap"));
        assert!(!target.exists());
    }

    #[test]
    fn a_full_disk_pauses_the_recording_and_the_file_still_closes_complete() {
        let Some(disk) = SmallDisk::mount(6) else {
            eprintln!("skipped: cannot mount a tmpfs here (needs CAP_SYS_ADMIN)");
            return;
        };
        // 2 MiB of someone else's file, freed halfway through.
        let filler = disk.0.path().join("filler");
        std::fs::write(&filler, vec![1u8; 2 << 20]).unwrap();
        let opts = RecordOptions {
            chunk_bytes: 64 * 1024,
            sync: false,
            ..RecordOptions::new(disk.0.path().join("full.mcap"))
        };
        let channels = vec![ChannelSpec {
            topic: "pipebot/imu",
            type_name: "pipebot.ImuSample",
            schema: b"{}".to_vec(),
        }];
        let counters: Arc<[TopicCounters]> = vec![TopicCounters::default()].into();
        let first = Segment::create(&opts, &channels, &counters, 1).unwrap();
        let (tx, rx) = crossbeam::channel::bounded(16);
        let writer = {
            let (opts, channels, counters) = (opts.clone(), channels.clone(), counters.clone());
            std::thread::spawn(move || run(rx, first, opts, channels, counters))
        };
        // 230 B a sample: 40 000 samples are 9 MB, more than the disk holds.
        let sent_before = 40_000;
        for seq in 0..sent_before {
            tx.send(item(seq)).unwrap();
        }
        std::fs::remove_file(&filler).unwrap();
        // The writer asks the disk again every 500 ms.
        std::thread::sleep(Duration::from_millis(1200));
        let sent_after = 5_000;
        for seq in sent_before..sent_before + sent_after {
            tx.send(item(seq)).unwrap();
        }
        drop(tx);
        let out = writer.join().unwrap();
        assert!(out.error.is_none(), "{:?}", out.error);
        let [(path, reports)] = &out.files[..] else {
            panic!("one file expected: {:?}", out.files)
        };
        let r = &reports[0];
        assert_eq!(r.written + r.disk_full, sent_before + sent_after);
        assert!(r.disk_full > 10_000, "the disk filled: {r:?}");

        // Complete: its summary says what was written, and every message reads.
        let buf = std::fs::read(path).unwrap();
        let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
        assert_eq!(summary.stats.unwrap().message_count, r.written);
        let seqs: Vec<u64> = mcap::MessageStream::new(&buf)
            .unwrap()
            .map(|m| u64::from(m.unwrap().sequence))
            .collect();
        assert_eq!(seqs.len() as u64, r.written);
        // The oldest samples first, then a gap, then samples from after the space came back.
        assert_eq!(seqs[0], 0);
        assert!(seqs.windows(2).all(|w| w[0] < w[1]));
        let resumed = seqs.iter().filter(|&&s| s >= sent_before).count() as u64;
        assert!(
            resumed > 1_000,
            "{resumed} samples written after space was freed"
        );
        // The space allocated ahead was given back.
        let meta = std::fs::metadata(path).unwrap();
        assert!(
            meta.blocks() * 512 <= meta.len() + 64 * 1024,
            "{} bytes allocated for a {} byte file",
            meta.blocks() * 512,
            meta.len()
        );
    }
}
