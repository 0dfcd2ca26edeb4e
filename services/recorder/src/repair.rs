//! Repair of a recording cut short (SIGKILL, power loss, a crash of the writer): such a file
//! has no summary and no footer, which the indexed readers (the `mcap` Python package's
//! `make_reader`, Foxglove) refuse, and it keeps the space its writer allocated ahead.
//!
//! The repair reads the file record by record, validating every length against the bytes
//! there are, every chunk against its CRC and every message against a declared channel; it
//! keeps every complete record (chunk, message index, schema, channel, attachment,
//! metadata) and cuts the file after the last one, dropping the torn tail (counted: bytes,
//! and why). It then gives back the blocks allocated past that point, writes the message
//! indexes of the last chunk if they were cut, and appends a data end, a summary (schemas,
//! channels, statistics, chunk, attachment and metadata indexes, summary offsets) and the
//! footer. The file is changed in place: a repair needs no second copy of a recording on a
//! nearly full card, and one interrupted half-way leaves a file the next repair finishes.
//!
//! A file being written is left alone: the writer holds an advisory lock (`flock`) on it,
//! which its death releases, so a repair can tell a live recording from a dead one.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{self, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use mcap::records::{Record, op};

/// The largest record a repair loads, bytes: 128 MiB (a pipebot chunk is 1 MiB). A larger
/// one is refused rather than read into memory.
pub const MAX_RECORD_BYTES: u64 = 128 << 20;

/// Bytes of the footer record (opcode, length, two offsets, a CRC).
const FOOTER_RECORD: u64 = 1 + 8 + 8 + 8 + 4;

/// The CRC-32 of MCAP (that of zlib).
const CRC32: crc::Crc<u32, crc::Table<16>> =
    crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISO_HDLC);

/// What a repair did to a file that had no footer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Repaired {
    /// Messages the file holds, every one readable through the new index.
    pub messages: u64,
    /// Chunks kept.
    pub chunks: u64,
    /// Bytes of the torn or unreadable tail dropped (0: the file ended on a record).
    pub dropped_bytes: u64,
    /// Why the tail was dropped, with its offset (`None` when nothing was).
    pub dropped_why: Option<String>,
    /// Message index records written again because the writer died while writing them.
    pub indexes_rebuilt: u64,
    /// Bytes allocated on the disk that the repair gave back (the writer's reserve).
    pub freed_bytes: u64,
    /// The file's length now, bytes.
    pub length: u64,
}

/// What [`repair`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// The file ends with its footer: nothing to do. `freed_bytes`: space still reserved
    /// past its end that was given back.
    AlreadyComplete {
        /// Bytes allocated past the end and given back.
        freed_bytes: u64,
    },
    /// The file had no footer and has one now.
    Repaired(Repaired),
}

/// Why a file could not be repaired.
#[derive(Debug, thiserror::Error)]
pub enum RepairError {
    /// Not an MCAP file (no magic, no header): nothing was changed.
    #[error("{}: not an MCAP recording: {reason}", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An MCAP file this repair does not handle (compressed chunks, huge records): nothing
    /// was changed.
    #[error("{}: cannot repair: {reason}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What it holds that the repair does not handle.
        reason: String,
    },
    /// Another process holds the file's lock: a recorder is writing it.
    #[error("{}: being written by a running recorder; left alone", path.display())]
    InUse {
        /// The file.
        path: PathBuf,
    },
    /// Stopped on request before anything was changed.
    #[error("{}: repair stopped before changing the file", path.display())]
    Cancelled {
        /// The file.
        path: PathBuf,
    },
    /// A read or write failed.
    #[error("cannot {what} {}: {source}", path.display())]
    Io {
        /// What was being done.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The error.
        source: io::Error,
    },
}

impl RepairError {
    /// Whether the file given is at fault (not MCAP, not repairable), as opposed to the
    /// system (I/O, a lock): a usage error for a command line.
    pub fn is_bad_file(&self) -> bool {
        matches!(self, Self::NotMcap { .. } | Self::Unsupported { .. })
    }
}

/// Repairs the recording at `path` if it has no footer (see the module's text); `cancel`
/// stops the read-only scan early, leaving the file as it was.
pub fn repair(path: &Path, cancel: &AtomicBool) -> Result<Outcome, RepairError> {
    let io_err = |what: &'static str| {
        move |source: io::Error| RepairError::Io {
            what,
            path: path.to_path_buf(),
            source,
        }
    };
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(io_err("open for repair"))?;
    match rustix::fs::flock(&file, rustix::fs::FlockOperation::NonBlockingLockExclusive) {
        Ok(()) => {}
        Err(rustix::io::Errno::WOULDBLOCK) => {
            return Err(RepairError::InUse {
                path: path.to_path_buf(),
            });
        }
        // No flock on this filesystem: the writer could not lock either.
        Err(_) => {}
    }
    let meta = file.metadata().map_err(io_err("read the size of"))?;
    if !meta.is_file() {
        return Err(RepairError::NotMcap {
            path: path.to_path_buf(),
            reason: "not a regular file".into(),
        });
    }
    let len = meta.len();
    let allocated_before = crate::retention::disk_bytes(&meta);
    let not_mcap = |reason: String| RepairError::NotMcap {
        path: path.to_path_buf(),
        reason,
    };
    let mut src = Source::new(&file, len).map_err(io_err("read"))?;
    let mut magic = [0u8; 8];
    if len < 8 {
        return Err(not_mcap(format!(
            "{len} bytes, shorter than the MCAP magic"
        )));
    }
    src.read_exact(&mut magic).map_err(io_err("read"))?;
    if magic != mcap::MAGIC {
        return Err(not_mcap("it does not begin with the MCAP magic".into()));
    }
    if is_complete(&file, len).map_err(io_err("read"))? {
        let freed = trim(&file, len, allocated_before).map_err(io_err("trim"))?;
        return Ok(Outcome::AlreadyComplete { freed_bytes: freed });
    }
    let scan = Scan::run(&mut src, cancel, path)?;
    let Some(scan) = scan else {
        return Err(RepairError::Cancelled {
            path: path.to_path_buf(),
        });
    };
    drop(src);
    let length = scan
        .write(&file, len)
        .map_err(io_err("write the summary of"))?;
    let allocated_after = file
        .metadata()
        .map(|m| crate::retention::disk_bytes(&m))
        .map_err(io_err("read the size of"))?;
    Ok(Outcome::Repaired(Repaired {
        messages: scan.stats.message_count,
        chunks: scan.chunks.len() as u64,
        dropped_bytes: len - scan.readable_end,
        dropped_why: scan.dropped_why,
        indexes_rebuilt: scan
            .rebuild
            .as_ref()
            .map_or(0, |r| r.values().filter(|v| !v.is_empty()).count() as u64),
        freed_bytes: allocated_before.saturating_sub(allocated_after),
        length,
    }))
}

/// What a repair of each footer-less recording in a directory came to.
#[derive(Debug)]
pub struct DirRepair {
    /// The file.
    pub path: PathBuf,
    /// What [`repair`] said.
    pub result: Result<Outcome, RepairError>,
}

/// Repairs every `<prefix>*.mcap` file in `dir` that has no footer (the ones being written
/// are locked and skipped, empty ones skipped); returns what was done to each file that was
/// not already complete. Stops early (the file at hand left unchanged) once `cancel` is set.
pub fn repair_dir(dir: &Path, prefix: &str, cancel: &AtomicBool) -> io::Result<Vec<DirRepair>> {
    let mut paths: Vec<PathBuf> = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(prefix)
            && name.ends_with(".mcap")
            && entry.metadata().is_ok_and(|m| m.is_file() && m.len() > 0)
        {
            paths.push(entry.path());
        }
    }
    paths.sort();
    let mut done = Vec::new();
    for path in paths {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let result = repair(&path, cancel);
        if !matches!(result, Ok(Outcome::AlreadyComplete { freed_bytes: 0 })) {
            done.push(DirRepair { path, result });
        }
    }
    Ok(done)
}

/// Gives back the space allocated past the end of every `<prefix>*.mcap` file in `dir` that
/// no writer holds (reserves left by writers that died), without reading them: quick enough
/// to run before a new recording is created, so that a dead writer's reserve does not keep
/// the new one from starting on a nearly full disk. Returns the bytes freed.
pub fn release_reserves(dir: &Path, prefix: &str) -> io::Result<u64> {
    let mut freed = 0;
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        // Regular files only (opening a FIFO for writing would wait for a reader).
        if !(name.starts_with(prefix)
            && name.ends_with(".mcap")
            && entry.file_type().is_ok_and(|t| t.is_file()))
        {
            continue;
        }
        let Ok(file) = OpenOptions::new().read(true).write(true).open(entry.path()) else {
            continue;
        };
        if rustix::fs::flock(&file, rustix::fs::FlockOperation::NonBlockingLockExclusive)
            == Err(rustix::io::Errno::WOULDBLOCK)
        {
            continue;
        }
        let Ok(meta) = file.metadata() else {
            continue;
        };
        if meta.is_file() {
            freed += trim(&file, meta.len(), crate::retention::disk_bytes(&meta))?;
        }
    }
    Ok(freed)
}

/// Whether the file ends with a footer record and the magic.
fn is_complete(file: &File, len: u64) -> io::Result<bool> {
    let tail = FOOTER_RECORD + 8;
    if len < 8 + tail {
        return Ok(false);
    }
    let mut buf = [0u8; (FOOTER_RECORD + 8) as usize];
    // Positioned read: the scan's reader owns the file offset.
    std::os::unix::fs::FileExt::read_exact_at(file, &mut buf, len - tail)?;
    Ok(buf[0] == op::FOOTER && buf[1..9] == 20u64.to_le_bytes() && buf[29..] == *mcap::MAGIC)
}

/// Gives back the blocks allocated past `len` when there are any; returns the bytes freed.
fn trim(file: &File, len: u64, allocated: u64) -> io::Result<u64> {
    // Blocks round a file up by less than 64 KiB; more is a reserve.
    if allocated <= len + 64 * 1024 {
        return Ok(0);
    }
    crate::reserve::give_back(file, len)?;
    let after = crate::retention::disk_bytes(&file.metadata()?);
    Ok(allocated.saturating_sub(after))
}

/// The file read front to back, counting its position.
struct Source<'a> {
    r: BufReader<&'a File>,
    pos: u64,
    len: u64,
}

impl<'a> Source<'a> {
    fn new(file: &'a File, len: u64) -> io::Result<Self> {
        let mut f = file;
        f.seek(SeekFrom::Start(0))?;
        Ok(Self {
            r: BufReader::with_capacity(1 << 20, file),
            pos: 0,
            len,
        })
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> io::Result<()> {
        self.r.read_exact(buf)?;
        self.pos += buf.len() as u64;
        Ok(())
    }
}

/// One record read whole.
struct Raw {
    op: u8,
    start: u64,
    end: u64,
    body: Vec<u8>,
}

/// The next record, or why there is none.
enum Next {
    Record(Raw),
    End,
    /// The bytes left are no complete record.
    Torn(String),
}

fn op_name(op: u8) -> String {
    let name = match op {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => return format!("opcode 0x{op:02x}"),
    };
    name.to_owned()
}

/// Reads the record at the source's position, checking its length against the file.
fn next_record(src: &mut Source, path: &Path) -> Result<Next, RepairError> {
    let start = src.pos;
    let left = src.len - start;
    if left == 0 {
        return Ok(Next::End);
    }
    let io = |source| RepairError::Io {
        what: "read",
        path: path.to_path_buf(),
        source,
    };
    if left < 9 {
        return Ok(Next::Torn(format!(
            "{left} bytes at offset {start}, less than a record header"
        )));
    }
    let mut head = [0u8; 9];
    src.read_exact(&mut head).map_err(io)?;
    let op = head[0];
    let len = u64::from_le_bytes(head[1..].try_into().unwrap_or_default());
    if op == 0 {
        return Ok(Next::Torn(format!(
            "bytes at offset {start} that are no record (opcode 0x00)"
        )));
    }
    if len > left - 9 {
        return Ok(Next::Torn(format!(
            "a {} record at offset {start} of {len} bytes with {} left",
            op_name(op),
            left - 9
        )));
    }
    if len > MAX_RECORD_BYTES {
        return Err(RepairError::Unsupported {
            path: path.to_path_buf(),
            reason: format!(
                "a {} record at offset {start} of {len} bytes (at most {MAX_RECORD_BYTES} handled)",
                op_name(op)
            ),
        });
    }
    let mut body = vec![0u8; len as usize];
    src.read_exact(&mut body).map_err(io)?;
    Ok(Next::Record(Raw {
        op,
        start,
        end: src.pos,
        body,
    }))
}

/// A chunk's index entry, as the summary will hold it.
#[derive(Debug, Clone)]
struct ChunkEntry {
    start_time: u64,
    end_time: u64,
    offset: u64,
    length: u64,
    index_offsets: BTreeMap<u16, u64>,
    index_length: u64,
    size: u64,
}

/// The message index records following the last chunk read, checked against its messages.
struct Group {
    chunk: usize,
    /// The chunk's messages per channel: (log time, offset in the chunk's records).
    entries: BTreeMap<u16, Vec<(u64, u64)>>,
    /// Index records seen that match: channel → file offset.
    seen: BTreeMap<u16, u64>,
    first: Option<u64>,
    /// Where the next index record of the group would begin.
    end: u64,
    ok: bool,
}

/// Running statistics of the messages kept.
#[derive(Debug, Default)]
struct Stats {
    message_count: u64,
    start_time: u64,
    end_time: u64,
    per_channel: BTreeMap<u16, u64>,
}

impl Stats {
    fn add(&mut self, channel: u16, log_time: u64) {
        if self.message_count == 0 || log_time < self.start_time {
            self.start_time = log_time;
        }
        if self.message_count == 0 || log_time > self.end_time {
            self.end_time = log_time;
        }
        self.message_count += 1;
        *self.per_channel.entry(channel).or_default() += 1;
    }
}

/// An attachment's index entry.
struct AttachmentEntry {
    offset: u64,
    length: u64,
    log_time: u64,
    create_time: u64,
    data_size: u64,
    name: String,
    media_type: String,
}

/// What the scan found in the file.
struct Scan {
    /// Raw schema and channel records by id, for the summary (copied verbatim).
    schemas: BTreeMap<u16, Vec<u8>>,
    channels: BTreeMap<u16, Vec<u8>>,
    chunks: Vec<ChunkEntry>,
    attachments: Vec<AttachmentEntry>,
    /// (offset, length, name) of each metadata record.
    metadata: Vec<(u64, u64, String)>,
    stats: Stats,
    /// Messages outside any chunk: the summary then lists no chunk, so that indexed readers
    /// read the file linearly and miss none.
    loose_messages: u64,
    /// The end of the last complete, valid record.
    readable_end: u64,
    /// Where the file is cut before the new records are appended.
    keep_end: u64,
    dropped_why: Option<String>,
    /// Message indexes of the last chunk to write again (the writer died writing them).
    rebuild: Option<BTreeMap<u16, Vec<(u64, u64)>>>,
}

/// Why a record ends the readable part of the file.
type Stop = String;

impl Scan {
    /// Scans the records after the magic; `None` if cancelled.
    fn run(
        src: &mut Source,
        cancel: &AtomicBool,
        path: &Path,
    ) -> Result<Option<Self>, RepairError> {
        let mut scan = Scan {
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            chunks: Vec::new(),
            attachments: Vec::new(),
            metadata: Vec::new(),
            stats: Stats::default(),
            loose_messages: 0,
            readable_end: 8,
            keep_end: 8,
            dropped_why: None,
            rebuild: None,
        };
        let not_mcap = |reason: String| RepairError::NotMcap {
            path: path.to_path_buf(),
            reason,
        };
        match next_record(src, path)? {
            Next::Record(r) if r.op == op::HEADER => {
                if let Err(e) = mcap::parse_record(r.op, &r.body) {
                    return Err(not_mcap(format!("its header record does not parse: {e}")));
                }
                scan.readable_end = r.end;
            }
            Next::Record(r) => {
                return Err(not_mcap(format!(
                    "its first record is a {}, not a header",
                    op_name(r.op)
                )));
            }
            Next::End | Next::Torn(_) => {
                return Err(not_mcap(
                    "it ends before its header record is complete".into(),
                ));
            }
        }
        let mut group: Option<Group> = None;
        loop {
            if cancel.load(Ordering::Relaxed) {
                return Ok(None);
            }
            let r = match next_record(src, path)? {
                Next::End => break,
                Next::Torn(why) => {
                    scan.dropped_why = Some(why);
                    break;
                }
                Next::Record(r) => r,
            };
            if r.op == op::MESSAGE_INDEX {
                match scan.message_index(&r, group.as_mut()) {
                    Ok(()) => {
                        scan.readable_end = r.end;
                        continue;
                    }
                    Err(why) => {
                        scan.dropped_why = Some(why);
                        break;
                    }
                }
            }
            if let Some(g) = group.take() {
                scan.close_group(g, false);
            }
            let accepted = match r.op {
                op::CHUNK => {
                    if let Ok(Record::Chunk { header, .. }) = mcap::parse_record(r.op, &r.body)
                        && !header.compression.is_empty()
                    {
                        // Refused rather than cut here: the rest of the file is likely good.
                        return Err(RepairError::Unsupported {
                            path: path.to_path_buf(),
                            reason: format!(
                                "a {}-compressed chunk at offset {} (pipebot writes and \
                                 repairs uncompressed chunks only)",
                                header.compression, r.start
                            ),
                        });
                    }
                    scan.chunk(&r).map(|g| group = Some(g))
                }
                op::SCHEMA => scan.schema(&r),
                op::CHANNEL => scan.channel(&r),
                op::MESSAGE => scan.loose_message(&r),
                op::ATTACHMENT => scan.attachment(&r),
                op::METADATA => match mcap::parse_record(r.op, &r.body) {
                    Ok(Record::Metadata(m)) => {
                        scan.metadata.push((r.start, r.end - r.start, m.name));
                        Ok(())
                    }
                    _ => Err(format!(
                        "a metadata record at offset {} does not parse",
                        r.start
                    )),
                },
                // The writer had begun to close the file: what it wrote of the summary is
                // replaced by a new one.
                op::DATA_END
                | op::CHUNK_INDEX
                | op::ATTACHMENT_INDEX
                | op::STATISTICS
                | op::METADATA_INDEX
                | op::SUMMARY_OFFSET
                | op::FOOTER => {
                    scan.dropped_why = Some(format!(
                        "the unfinished summary from offset {} (a {} record), rebuilt",
                        r.start,
                        op_name(r.op)
                    ));
                    break;
                }
                op::HEADER => Err(format!("a second header record at offset {}", r.start)),
                // Records of other kinds (application extensions) are kept as they are.
                _ => Ok(()),
            };
            match accepted {
                Ok(()) => scan.readable_end = r.end,
                Err(why) => {
                    scan.dropped_why = Some(why);
                    break;
                }
            }
        }
        scan.keep_end = scan.readable_end;
        if let Some(g) = group.take() {
            scan.close_group(g, true);
        }
        Ok(Some(scan))
    }

    fn schema(&mut self, r: &Raw) -> Result<(), Stop> {
        match mcap::parse_record(r.op, &r.body) {
            Ok(Record::Schema { header, .. }) if header.id != 0 => {
                insert_same(&mut self.schemas, header.id, &r.body, "schema", r.start)
            }
            _ => Err(format!(
                "a schema record at offset {} does not parse",
                r.start
            )),
        }
    }

    fn channel(&mut self, r: &Raw) -> Result<(), Stop> {
        match mcap::parse_record(r.op, &r.body) {
            Ok(Record::Channel(c))
                if c.schema_id == 0 || self.schemas.contains_key(&c.schema_id) =>
            {
                insert_same(&mut self.channels, c.id, &r.body, "channel", r.start)
            }
            _ => Err(format!(
                "a channel record at offset {} does not parse or names no declared schema",
                r.start
            )),
        }
    }

    fn loose_message(&mut self, r: &Raw) -> Result<(), Stop> {
        match mcap::parse_record(r.op, &r.body) {
            Ok(Record::Message { header, .. })
                if self.channels.contains_key(&header.channel_id) =>
            {
                self.stats.add(header.channel_id, header.log_time);
                self.loose_messages += 1;
                Ok(())
            }
            _ => Err(format!(
                "a message at offset {} does not parse or has no declared channel",
                r.start
            )),
        }
    }

    fn attachment(&mut self, r: &Raw) -> Result<(), Stop> {
        let bad = || format!("an attachment at offset {} does not parse", r.start);
        let a = parse_attachment(&r.body).ok_or_else(bad)?;
        self.attachments.push(AttachmentEntry {
            offset: r.start,
            length: r.end - r.start,
            log_time: a.log_time,
            create_time: a.create_time,
            data_size: a.data_size,
            name: a.name,
            media_type: a.media_type,
        });
        Ok(())
    }

    /// Checks a chunk and its records; returns the group its message indexes will form.
    fn chunk(&mut self, r: &Raw) -> Result<Group, Stop> {
        let (header, data) = match mcap::parse_record(r.op, &r.body) {
            Ok(Record::Chunk { header, data }) => (header, data),
            _ => return Err(format!("a chunk at offset {} does not parse", r.start)),
        };
        if !header.compression.is_empty() {
            return Err(format!("a chunk at offset {} is compressed", r.start));
        }
        let data: &[u8] = &data;
        if header.uncompressed_size != data.len() as u64 {
            return Err(format!(
                "a chunk at offset {} says {} bytes and holds {}",
                r.start,
                header.uncompressed_size,
                data.len()
            ));
        }
        if header.uncompressed_crc != 0 && CRC32.checksum(data) != header.uncompressed_crc {
            return Err(format!("a chunk at offset {} fails its CRC", r.start));
        }
        // The chunk's schemas and channels count only if the whole chunk is good.
        let mut schemas = BTreeMap::new();
        let mut channels = BTreeMap::new();
        let mut entries: BTreeMap<u16, Vec<(u64, u64)>> = BTreeMap::new();
        let mut at = 0usize;
        let bad = |what: &str, at: usize| {
            format!(
                "a chunk at offset {} holds {what} at byte {at} of its records",
                r.start
            )
        };
        while at < data.len() {
            let rest = &data[at..];
            if rest.len() < 9 {
                return Err(bad("a record cut short", at));
            }
            let op = rest[0];
            let len = u64::from_le_bytes(rest[1..9].try_into().unwrap_or_default());
            if len > (rest.len() - 9) as u64 {
                return Err(bad("a record longer than the chunk", at));
            }
            let body = &rest[9..9 + len as usize];
            match (op, mcap::parse_record(op, body)) {
                (op::SCHEMA, Ok(Record::Schema { header, .. })) if header.id != 0 => {
                    if let Some(old) = self.schemas.get(&header.id)
                        && old != body
                    {
                        return Err(bad("a schema redefined", at));
                    }
                    insert_same(&mut schemas, header.id, body, "schema", r.start)?;
                }
                (op::CHANNEL, Ok(Record::Channel(c)))
                    if c.schema_id == 0
                        || self.schemas.contains_key(&c.schema_id)
                        || schemas.contains_key(&c.schema_id) =>
                {
                    if let Some(old) = self.channels.get(&c.id)
                        && old != body
                    {
                        return Err(bad("a channel redefined", at));
                    }
                    insert_same(&mut channels, c.id, body, "channel", r.start)?;
                }
                (op::MESSAGE, Ok(Record::Message { header: m, .. }))
                    if self.channels.contains_key(&m.channel_id)
                        || channels.contains_key(&m.channel_id) =>
                {
                    entries
                        .entry(m.channel_id)
                        .or_default()
                        .push((m.log_time, at as u64));
                }
                (op::SCHEMA | op::CHANNEL | op::MESSAGE, _) => {
                    return Err(bad(&format!("a {} that does not parse", op_name(op)), at));
                }
                (op, _) => return Err(bad(&format!("a {} record", op_name(op)), at)),
            }
            at += 9 + len as usize;
        }
        self.schemas.append(&mut schemas);
        self.channels.append(&mut channels);
        let (mut start_time, mut end_time) = (u64::MAX, 0);
        for (&ch, list) in &entries {
            for &(t, _) in list {
                self.stats.add(ch, t);
                start_time = start_time.min(t);
                end_time = end_time.max(t);
            }
        }
        if start_time > end_time {
            (start_time, end_time) = (0, 0);
        }
        self.chunks.push(ChunkEntry {
            start_time,
            end_time,
            offset: r.start,
            length: r.end - r.start,
            index_offsets: BTreeMap::new(),
            index_length: 0,
            size: data.len() as u64,
        });
        Ok(Group {
            chunk: self.chunks.len() - 1,
            entries,
            seen: BTreeMap::new(),
            first: None,
            end: r.end,
            ok: true,
        })
    }

    /// A message index record: part of the last chunk's group if it follows it and matches
    /// its messages; otherwise kept but not referenced.
    fn message_index(&mut self, r: &Raw, group: Option<&mut Group>) -> Result<(), Stop> {
        let Ok(Record::MessageIndex(index)) = mcap::parse_record(r.op, &r.body) else {
            return Err(format!(
                "a message index at offset {} does not parse",
                r.start
            ));
        };
        let Some(g) = group else {
            return Ok(());
        };
        if !g.ok || g.end != r.start {
            g.ok = false;
            return Ok(());
        }
        let want = g.entries.get(&index.channel_id).map_or(&[][..], |v| &v[..]);
        let matches = index.records.len() == want.len()
            && index
                .records
                .iter()
                .zip(want)
                .all(|(e, &(t, o))| e.log_time == t && e.offset == o);
        if matches && !g.seen.contains_key(&index.channel_id) {
            g.seen.insert(index.channel_id, r.start);
            g.first.get_or_insert(r.start);
            g.end = r.end;
        } else {
            g.ok = false;
        }
        Ok(())
    }

    /// Decides how the chunk's index refers to its message indexes; `last`: nothing valid
    /// follows the group in the file.
    fn close_group(&mut self, g: Group, last: bool) {
        let complete = g.ok
            && g.entries
                .iter()
                .all(|(ch, v)| v.is_empty() || g.seen.contains_key(ch));
        let chunk = &mut self.chunks[g.chunk];
        if complete {
            chunk.index_offsets = g.seen;
            chunk.index_length = g.first.map_or(0, |f| g.end - f);
        } else if last {
            // Cut right after the chunk and write its indexes again.
            self.keep_end = chunk.offset + chunk.length;
            self.rebuild = Some(g.entries);
        }
        // Otherwise (a writer that wrote no indexes): the chunk is listed without them;
        // readers then scan it.
    }

    /// Cuts the file at `keep_end`, gives back the blocks past it, appends the rebuilt
    /// indexes, the data end, the summary and the footer, and syncs; returns the new length.
    fn write(&self, file: &File, len: u64) -> io::Result<u64> {
        let mut out = Vec::new();
        let base = self.keep_end;
        let mut chunks = self.chunks.clone();
        if let Some(rebuild) = &self.rebuild
            && let Some(last) = chunks.last_mut()
        {
            let first = base;
            for (&ch, entries) in rebuild.iter().filter(|(_, v)| !v.is_empty()) {
                last.index_offsets.insert(ch, base + out.len() as u64);
                let mut body = Vec::with_capacity(2 + 4 + 16 * entries.len());
                body.extend_from_slice(&ch.to_le_bytes());
                put_u32(&mut body, (16 * entries.len()) as u32);
                for &(t, o) in entries {
                    body.extend_from_slice(&t.to_le_bytes());
                    body.extend_from_slice(&o.to_le_bytes());
                }
                put_record(&mut out, op::MESSAGE_INDEX, &body);
            }
            last.index_length = base + out.len() as u64 - first;
        }
        // The data section's CRC is optional (0): the data was checked chunk by chunk.
        put_record(&mut out, op::DATA_END, &0u32.to_le_bytes());
        let summary_start = base + out.len() as u64;
        let summary_at = out.len();
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();
        let mut group = |out: &mut Vec<u8>, opcode: u8, f: &mut dyn FnMut(&mut Vec<u8>)| {
            let start = out.len();
            f(out);
            if out.len() > start {
                groups.push((opcode, base + start as u64, (out.len() - start) as u64));
            }
        };
        group(&mut out, op::SCHEMA, &mut |o| {
            for body in self.schemas.values() {
                put_record(o, op::SCHEMA, body);
            }
        });
        group(&mut out, op::CHANNEL, &mut |o| {
            for body in self.channels.values() {
                put_record(o, op::CHANNEL, body);
            }
        });
        // Indexed readers read only the chunks listed: with messages outside chunks, none
        // are listed and they read the whole file linearly.
        let listed: &[ChunkEntry] = if self.loose_messages > 0 {
            &[]
        } else {
            &chunks
        };
        group(&mut out, op::STATISTICS, &mut |o| {
            let mut b = Vec::new();
            b.extend_from_slice(&self.stats.message_count.to_le_bytes());
            b.extend_from_slice(&(self.schemas.len() as u16).to_le_bytes());
            put_u32(&mut b, self.channels.len() as u32);
            put_u32(&mut b, self.attachments.len() as u32);
            put_u32(&mut b, self.metadata.len() as u32);
            put_u32(&mut b, self.chunks.len() as u32);
            b.extend_from_slice(&self.stats.start_time.to_le_bytes());
            b.extend_from_slice(&self.stats.end_time.to_le_bytes());
            put_u32(&mut b, (10 * self.stats.per_channel.len()) as u32);
            for (&ch, &n) in &self.stats.per_channel {
                b.extend_from_slice(&ch.to_le_bytes());
                b.extend_from_slice(&n.to_le_bytes());
            }
            put_record(o, op::STATISTICS, &b);
        });
        group(&mut out, op::CHUNK_INDEX, &mut |o| {
            for c in listed {
                let mut b = Vec::new();
                for v in [c.start_time, c.end_time, c.offset, c.length] {
                    b.extend_from_slice(&v.to_le_bytes());
                }
                put_u32(&mut b, (10 * c.index_offsets.len()) as u32);
                for (&ch, &off) in &c.index_offsets {
                    b.extend_from_slice(&ch.to_le_bytes());
                    b.extend_from_slice(&off.to_le_bytes());
                }
                b.extend_from_slice(&c.index_length.to_le_bytes());
                put_str(&mut b, "");
                b.extend_from_slice(&c.size.to_le_bytes());
                b.extend_from_slice(&c.size.to_le_bytes());
                put_record(o, op::CHUNK_INDEX, &b);
            }
        });
        group(&mut out, op::ATTACHMENT_INDEX, &mut |o| {
            for a in &self.attachments {
                let mut b = Vec::new();
                for v in [a.offset, a.length, a.log_time, a.create_time, a.data_size] {
                    b.extend_from_slice(&v.to_le_bytes());
                }
                put_str(&mut b, &a.name);
                put_str(&mut b, &a.media_type);
                put_record(o, op::ATTACHMENT_INDEX, &b);
            }
        });
        group(&mut out, op::METADATA_INDEX, &mut |o| {
            for (offset, length, name) in &self.metadata {
                let mut b = Vec::new();
                b.extend_from_slice(&offset.to_le_bytes());
                b.extend_from_slice(&length.to_le_bytes());
                put_str(&mut b, name);
                put_record(o, op::METADATA_INDEX, &b);
            }
        });
        let summary_offset_start = base + out.len() as u64;
        for (opcode, start, length) in groups {
            let mut b = vec![opcode];
            b.extend_from_slice(&start.to_le_bytes());
            b.extend_from_slice(&length.to_le_bytes());
            put_record(&mut out, op::SUMMARY_OFFSET, &b);
        }
        out.push(op::FOOTER);
        out.extend_from_slice(&20u64.to_le_bytes());
        out.extend_from_slice(&summary_start.to_le_bytes());
        out.extend_from_slice(&summary_offset_start.to_le_bytes());
        let crc = CRC32.checksum(&out[summary_at..]);
        put_u32(&mut out, crc);
        out.extend_from_slice(mcap::MAGIC);

        // Cutting the file frees the blocks past the cut; a cut at the very end frees
        // nothing on some filesystems, hence the byte up and down.
        if base < len {
            file.set_len(base)?;
        } else {
            crate::reserve::give_back(file, base)?;
        }
        let mut f = file;
        f.seek(SeekFrom::Start(base))?;
        f.write_all(&out)?;
        file.sync_data()?;
        Ok(base + out.len() as u64)
    }
}

/// Inserts a schema or channel body under `id`; the same id again must be the same record.
fn insert_same(
    map: &mut BTreeMap<u16, Vec<u8>>,
    id: u16,
    body: &[u8],
    what: &str,
    offset: u64,
) -> Result<(), Stop> {
    match map.get(&id) {
        Some(old) if old != body => Err(format!(
            "{what} {id} redefined differently at offset {offset}"
        )),
        Some(_) => Ok(()),
        None => {
            map.insert(id, body.to_vec());
            Ok(())
        }
    }
}

/// The parts of an attachment record an index needs.
struct AttachmentHead {
    log_time: u64,
    create_time: u64,
    name: String,
    media_type: String,
    data_size: u64,
}

/// Parses an attachment record's body, checking every length (the `mcap` crate's parser
/// slices without checking on some crafted bodies) and the CRC when there is one.
fn parse_attachment(body: &[u8]) -> Option<AttachmentHead> {
    let mut at = 0usize;
    let take = |at: &mut usize, n: usize| -> Option<&[u8]> {
        let s = body.get(*at..at.checked_add(n)?)?;
        *at += n;
        Some(s)
    };
    let u64_at =
        |at: &mut usize| -> Option<u64> { Some(u64::from_le_bytes(take(at, 8)?.try_into().ok()?)) };
    let str_at = |at: &mut usize| -> Option<String> {
        let n = u32::from_le_bytes(take(at, 4)?.try_into().ok()?) as usize;
        String::from_utf8(take(at, n)?.to_vec()).ok()
    };
    let log_time = u64_at(&mut at)?;
    let create_time = u64_at(&mut at)?;
    let name = str_at(&mut at)?;
    let media_type = str_at(&mut at)?;
    let data_size = u64_at(&mut at)?;
    take(&mut at, usize::try_from(data_size).ok()?)?;
    let covered = at;
    let crc = u32::from_le_bytes(take(&mut at, 4)?.try_into().ok()?);
    if at != body.len() || (crc != 0 && CRC32.checksum(&body[..covered]) != crc) {
        return None;
    }
    Some(AttachmentHead {
        log_time,
        create_time,
        name,
        media_type,
        data_size,
    })
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    put_u32(out, s.len() as u32);
    out.extend_from_slice(s.as_bytes());
}

fn put_record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    out.push(opcode);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::writer::{self, ChannelSpec, Segment};
    use crate::{Item, RecordOptions, TopicCounters};
    use std::sync::Arc;

    /// A complete recording of `n` samples on two topics, in chunks of about 2 KiB.
    fn recording(dir: &Path, n: u64) -> PathBuf {
        let opts = RecordOptions {
            chunk_bytes: 2048,
            sync: false,
            ..RecordOptions::new(dir.join("full.mcap"))
        };
        let channels = vec![
            ChannelSpec {
                topic: "pipebot/imu",
                type_name: "pipebot.ImuSample",
                schema: br#"{"type":"object"}"#.to_vec(),
            },
            ChannelSpec {
                topic: "pipebot/range",
                type_name: "pipebot.RangeSample",
                schema: br#"{"type":"object","title":"range"}"#.to_vec(),
            },
        ];
        let counters: Arc<[TopicCounters]> =
            vec![TopicCounters::default(), TopicCounters::default()].into();
        let first = Segment::create(&opts, &channels, &counters, 1).unwrap();
        let (tx, rx) = crossbeam::channel::unbounded();
        for seq in 0..n {
            tx.send(Item {
                channel: (seq % 3 == 0) as u16,
                stamp_ns: 1_000_000 * (seq + 1),
                seq,
                data: format!("{{\"seq\":{seq},\"pad\":\"{}\"}}", "x".repeat(40)).into_bytes(),
            })
            .unwrap();
        }
        drop(tx);
        let out = writer::run(rx, first, opts, channels, counters);
        assert!(out.error.is_none());
        out.files[0].0.clone()
    }

    /// (start, end) of every top-level record of a well-formed file.
    fn records(buf: &[u8]) -> Vec<(usize, usize, u8)> {
        let mut v = Vec::new();
        let mut at = 8;
        while at + 9 <= buf.len() - 8 {
            let len = u64::from_le_bytes(buf[at + 1..at + 9].try_into().unwrap()) as usize;
            v.push((at, at + 9 + len, buf[at]));
            at += 9 + len;
        }
        v
    }

    /// Sequence numbers of the messages the mcap crate reads linearly, all without error.
    fn linear(buf: &[u8]) -> Vec<u32> {
        mcap::MessageStream::new(buf)
            .unwrap()
            .map(|m| m.unwrap().sequence)
            .collect()
    }

    /// Sequence numbers read through the summary's chunk indexes and message indexes (what
    /// an indexed reader does), checking the statistics on the way.
    fn indexed(buf: &[u8]) -> Vec<u32> {
        let summary = mcap::Summary::read(buf).unwrap().expect("a summary");
        let stats = summary.stats.as_ref().expect("statistics");
        let mut seqs = Vec::new();
        for ci in &summary.chunk_indexes {
            let from_chunk: Vec<u32> = summary
                .stream_chunk(buf, ci)
                .unwrap()
                .map(|m| m.unwrap().sequence)
                .collect();
            // A chunk of schemas and channels only has no message index.
            let indexed: usize = if ci.message_index_offsets.is_empty() {
                0
            } else {
                summary
                    .read_message_indexes(buf, ci)
                    .unwrap()
                    .values()
                    .map(Vec::len)
                    .sum()
            };
            assert_eq!(indexed, from_chunk.len(), "message indexes of {ci:?}");
            seqs.extend(from_chunk);
        }
        assert_eq!(stats.message_count, seqs.len() as u64);
        assert_eq!(stats.channel_count as usize, summary.channels.len());
        if !seqs.is_empty() {
            assert_eq!(summary.channels.len(), 2);
        }
        seqs
    }

    fn no_cancel() -> AtomicBool {
        AtomicBool::new(false)
    }

    #[test]
    fn every_cut_of_a_recording_repairs_to_its_complete_chunks() {
        let dir = tempfile::tempdir().unwrap();
        let full_path = recording(dir.path(), 300);
        let full = std::fs::read(&full_path).unwrap();
        let all = linear(&full);
        assert_eq!(all.len(), 300);
        let recs = records(&full);
        let data_end = recs.iter().find(|r| r.2 == op::DATA_END).unwrap().0;
        // Messages wholly in the chunks that end at or before each byte offset.
        let summary = mcap::Summary::read(&full).unwrap().unwrap();
        assert!(summary.chunk_indexes.len() > 8, "several chunks");
        let kept_at = |cut: usize| -> usize {
            summary
                .chunk_indexes
                .iter()
                .filter(|c| (c.chunk_start_offset + c.chunk_length) as usize <= cut)
                .map(|c| summary.stream_chunk(&full, c).unwrap().count())
                .sum()
        };
        // Every byte near each record boundary, and a stride through the rest.
        let mut cuts: Vec<usize> = recs
            .iter()
            .filter(|r| r.0 <= data_end)
            .flat_map(|r| [r.0.saturating_sub(1), r.0, r.0 + 1, r.0 + 9, r.1 - 1])
            .chain((0..data_end).step_by(173))
            .chain([data_end + 3, full.len() - 1])
            .collect();
        cuts.sort_unstable();
        cuts.dedup();
        let cut_path = dir.path().join("cut.mcap");
        let cancel = no_cancel();
        for cut in cuts {
            std::fs::write(&cut_path, &full[..cut]).unwrap();
            let result = repair(&cut_path, &cancel);
            if cut < recs[0].1 {
                // Before the header is whole there is no MCAP recording to keep.
                assert!(
                    matches!(result, Err(RepairError::NotMcap { .. })),
                    "cut {cut}: {result:?}"
                );
                assert_eq!(std::fs::read(&cut_path).unwrap(), &full[..cut], "unchanged");
                continue;
            }
            let Ok(Outcome::Repaired(r)) = result else {
                panic!("cut {cut}: {result:?}");
            };
            let buf = std::fs::read(&cut_path).unwrap();
            assert_eq!(r.length as usize, buf.len());
            let want = kept_at(cut.min(data_end));
            assert_eq!(r.messages as usize, want, "cut {cut}");
            assert_eq!(linear(&buf), all[..want], "cut {cut}: linear read");
            assert_eq!(indexed(&buf), all[..want], "cut {cut}: indexed read");
            assert_eq!(r.dropped_why.is_some(), r.dropped_bytes > 0, "{r:?}");
            assert!(r.dropped_bytes as usize <= cut, "{r:?}");
            // Repaired once is complete.
            assert_eq!(
                repair(&cut_path, &cancel).unwrap(),
                Outcome::AlreadyComplete { freed_bytes: 0 }
            );
        }
    }

    #[test]
    fn a_recording_larger_than_the_read_buffer_repairs_whole() {
        let dir = tempfile::tempdir().unwrap();
        let full = std::fs::read(recording(dir.path(), 40_000)).unwrap();
        assert!(full.len() > 3 << 20, "{} bytes", full.len());
        let recs = records(&full);
        let last_index = recs.iter().rfind(|r| r.2 == op::MESSAGE_INDEX).unwrap();
        let path = dir.path().join("cut.mcap");
        std::fs::write(&path, &full[..last_index.1 - 5]).unwrap();
        let Outcome::Repaired(r) = repair(&path, &no_cancel()).unwrap() else {
            panic!("repaired expected")
        };
        let buf = std::fs::read(&path).unwrap();
        let all = linear(&full);
        assert_eq!(linear(&buf), all);
        assert_eq!(indexed(&buf), all);
        assert_eq!(r.messages, 40_000);
        assert!(
            r.indexes_rebuilt >= 1,
            "the last index record was cut: {r:?}"
        );
    }

    #[test]
    fn a_cut_inside_the_last_chunks_message_indexes_rebuilds_them() {
        let dir = tempfile::tempdir().unwrap();
        let full_path = recording(dir.path(), 120);
        let full = std::fs::read(&full_path).unwrap();
        let recs = records(&full);
        // The second message index after the last chunk with two channels' messages.
        let i = recs
            .windows(3)
            .rposition(|w| {
                w[0].2 == op::CHUNK && w[1].2 == op::MESSAGE_INDEX && w[2].2 == op::MESSAGE_INDEX
            })
            .unwrap();
        let cut = recs[i + 2].0 + 5;
        let path = dir.path().join("cut.mcap");
        std::fs::write(&path, &full[..cut]).unwrap();
        let Outcome::Repaired(r) = repair(&path, &no_cancel()).unwrap() else {
            panic!("repaired expected")
        };
        assert!(r.indexes_rebuilt >= 1, "{r:?}");
        let buf = std::fs::read(&path).unwrap();
        assert_eq!(indexed(&buf), linear(&buf));
        assert_eq!(r.messages as usize, linear(&buf).len());
    }

    #[test]
    fn the_space_reserved_by_a_dead_writer_is_given_back() {
        let dir = tempfile::tempdir().unwrap();
        let full_path = recording(dir.path(), 100);
        let full = std::fs::read(&full_path).unwrap();
        let data_end = records(&full)
            .iter()
            .find(|r| r.2 == op::DATA_END)
            .unwrap()
            .0;
        let path = dir.path().join("reserved.mcap");
        std::fs::write(&path, &full[..data_end - 7]).unwrap();
        let f = File::options().write(true).open(&path).unwrap();
        if rustix::fs::fallocate(&f, rustix::fs::FallocateFlags::KEEP_SIZE, 0, 8 << 20).is_err() {
            eprintln!("skipped: this filesystem cannot allocate ahead");
            return;
        }
        drop(f);
        let before = crate::retention::disk_bytes(&std::fs::metadata(&path).unwrap());
        assert!(before >= 8 << 20);
        let Outcome::Repaired(r) = repair(&path, &no_cancel()).unwrap() else {
            panic!("repaired expected")
        };
        let meta = std::fs::metadata(&path).unwrap();
        use std::os::unix::fs::MetadataExt;
        assert!(
            meta.blocks() * 512 <= meta.len() + 64 * 1024,
            "{} bytes allocated for {}",
            meta.blocks() * 512,
            meta.len()
        );
        assert!(r.freed_bytes >= (8 << 20) - 64 * 1024, "{r:?}");
    }

    #[test]
    fn reserves_of_dead_writers_are_released_and_those_of_live_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let full = std::fs::read(recording(dir.path(), 50)).unwrap();
        let reserve = |name: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, &full[..full.len() / 2]).unwrap();
            let f = File::options().write(true).open(&p).unwrap();
            let ok = rustix::fs::fallocate(&f, rustix::fs::FallocateFlags::KEEP_SIZE, 0, 4 << 20);
            (p, f, ok.is_ok())
        };
        let (dead, f, ok) = reserve("pipebot_1.mcap");
        drop(f);
        let (live, writer, _) = reserve("pipebot_2.mcap");
        writer::lock_for_writing(&writer);
        let (other, _f, _) = reserve("survey.mcap");
        if !ok {
            eprintln!("skipped: this filesystem cannot allocate ahead");
            return;
        }
        let freed = release_reserves(dir.path(), "pipebot_").unwrap();
        assert!(freed >= (4 << 20) - 64 * 1024, "{freed}");
        let disk = |p: &Path| crate::retention::disk_bytes(&std::fs::metadata(p).unwrap());
        assert!(disk(&dead) <= (full.len() / 2 + 64 * 1024) as u64);
        assert!(disk(&live) >= 4 << 20, "the open file keeps its reserve");
        assert!(disk(&other) >= 4 << 20, "not the recorder's: untouched");
        assert_eq!(std::fs::read(&dead).unwrap(), &full[..full.len() / 2]);
    }

    #[test]
    fn not_mcap_and_complete_files_are_said_so_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let cancel = no_cancel();
        let text = dir.path().join("notes.mcap");
        std::fs::write(&text, "these are not the bytes you are looking for\n").unwrap();
        let e = repair(&text, &cancel).unwrap_err();
        assert!(e.is_bad_file(), "{e}");
        assert!(e.to_string().contains("not an MCAP recording"), "{e}");
        assert_eq!(
            std::fs::read(&text).unwrap(),
            b"these are not the bytes you are looking for\n"
        );
        let empty = dir.path().join("empty.mcap");
        std::fs::write(&empty, b"").unwrap();
        assert!(matches!(
            repair(&empty, &cancel),
            Err(RepairError::NotMcap { .. })
        ));
        let full = recording(dir.path(), 10);
        let bytes = std::fs::read(&full).unwrap();
        assert_eq!(
            repair(&full, &cancel).unwrap(),
            Outcome::AlreadyComplete { freed_bytes: 0 }
        );
        assert_eq!(std::fs::read(&full).unwrap(), bytes);
        assert!(matches!(
            repair(&dir.path().join("missing.mcap"), &cancel),
            Err(RepairError::Io { .. })
        ));
    }

    #[test]
    fn a_file_being_written_is_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path(), 50);
        let full = std::fs::read(&path).unwrap();
        std::fs::write(&path, &full[..full.len() / 2]).unwrap();
        // A writer's lock, as Segment::create takes it (another open file description).
        let writer = File::options().write(true).open(&path).unwrap();
        writer::lock_for_writing(&writer);
        let e = repair(&path, &no_cancel()).unwrap_err();
        assert!(matches!(e, RepairError::InUse { .. }), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), &full[..full.len() / 2]);
        drop(writer);
        assert!(matches!(
            repair(&path, &no_cancel()),
            Ok(Outcome::Repaired(_))
        ));
    }

    #[test]
    fn a_cancelled_repair_changes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path(), 50);
        let full = std::fs::read(&path).unwrap();
        std::fs::write(&path, &full[..full.len() - 100]).unwrap();
        let e = repair(&path, &AtomicBool::new(true)).unwrap_err();
        assert!(matches!(e, RepairError::Cancelled { .. }), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), &full[..full.len() - 100]);
    }

    /// Sets the u64 at `at` to `v`.
    fn poke(buf: &mut [u8], at: usize, v: u64) {
        buf[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }

    /// Repairs `bytes`; if the repair succeeded, the file must be complete and scan again
    /// with nothing dropped and the same count.
    fn survives(dir: &Path, bytes: &[u8]) -> Result<Outcome, RepairError> {
        let path = dir.join("hostile.mcap");
        std::fs::write(&path, bytes).unwrap();
        let cancel = no_cancel();
        let result = repair(&path, &cancel);
        if let Ok(Outcome::Repaired(r)) = &result {
            let again = repair(&path, &cancel).unwrap();
            assert_eq!(again, Outcome::AlreadyComplete { freed_bytes: 0 });
            // Our own scan of the repaired data section agrees with the repair.
            let file = File::open(&path).unwrap();
            let len = file.metadata().unwrap().len();
            let mut src = Source::new(&file, len).unwrap();
            let mut magic = [0u8; 8];
            src.read_exact(&mut magic).unwrap();
            let scan = Scan::run(&mut src, &cancel, &path).unwrap().unwrap();
            assert_eq!(scan.stats.message_count, r.messages);
            assert!(scan.rebuild.is_none());
        }
        result
    }

    #[test]
    fn hostile_bytes_never_panic() {
        let dir = tempfile::tempdir().unwrap();
        let full = std::fs::read(recording(dir.path(), 80)).unwrap();
        let recs = records(&full);
        let data_end = recs.iter().find(|r| r.2 == op::DATA_END).unwrap().0;
        let open = &full[..data_end];
        let first_chunk = recs.iter().find(|r| r.2 == op::CHUNK).unwrap().0;
        let an_index = recs.iter().find(|r| r.2 == op::MESSAGE_INDEX).unwrap().0;
        // Crafted lengths: a record, a chunk's data, a record inside a chunk, a schema's
        // data and a message index's array, each set to huge and to off-by-one values.
        for (at, what) in [
            (first_chunk + 1, "record length"),
            (first_chunk + 9 + 24 + 4 + 4, "chunk compressed size"),
            (first_chunk + 9 + 24 + 4 + 4 + 8 + 1, "inner record length"),
            (first_chunk + 9 + 16, "chunk uncompressed size"),
            (an_index + 9 + 2, "message index byte length"),
        ] {
            for v in [u64::MAX, u64::MAX / 2, 1 << 40, 0, 1, 7, 8, 9, 23] {
                let mut b = open.to_vec();
                poke(&mut b, at, v);
                let r = survives(dir.path(), &b);
                assert!(
                    !matches!(r, Err(RepairError::Io { .. })),
                    "{what} = {v}: {r:?}"
                );
            }
        }
        // An attachment whose lengths promise more than it holds, and one with a bad CRC.
        let mut attach = Vec::new();
        attach.extend_from_slice(&1u64.to_le_bytes());
        attach.extend_from_slice(&2u64.to_le_bytes());
        put_str(&mut attach, "a");
        put_str(&mut attach, "text/plain");
        attach.extend_from_slice(&(1u64 << 40).to_le_bytes());
        let mut b = open.to_vec();
        put_record(&mut b, op::ATTACHMENT, &attach);
        let r = survives(dir.path(), &b).unwrap();
        assert!(
            matches!(&r, Outcome::Repaired(x) if x.dropped_why.is_some()),
            "{r:?}"
        );
        let mut attach = attach[..attach.len() - 8].to_vec();
        attach.extend_from_slice(&3u64.to_le_bytes());
        attach.extend_from_slice(b"abc");
        attach.extend_from_slice(&1234u32.to_le_bytes());
        let mut b = open.to_vec();
        put_record(&mut b, op::ATTACHMENT, &attach);
        assert!(matches!(
            survives(dir.path(), &b).unwrap(),
            Outcome::Repaired(x) if x.dropped_why.as_deref().is_some_and(|w| w.contains("attachment"))
        ));
        // A record too large to load is refused, not read into memory.
        let mut b = open.to_vec();
        b.push(0x90);
        b.extend_from_slice(&(MAX_RECORD_BYTES + 1).to_le_bytes());
        b.resize(b.len() + MAX_RECORD_BYTES as usize + 1, 0);
        let e = survives(dir.path(), &b).unwrap_err();
        assert!(e.is_bad_file(), "{e}");
        // A message on a channel never declared, outside and inside a chunk.
        let mut msg = Vec::new();
        msg.extend_from_slice(&77u16.to_le_bytes());
        msg.extend_from_slice(&[0u8; 4 + 16]);
        let mut b = open.to_vec();
        put_record(&mut b, op::MESSAGE, &msg);
        let r = survives(dir.path(), &b).unwrap();
        assert!(
            matches!(&r, Outcome::Repaired(x) if x.dropped_bytes == 9 + msg.len() as u64),
            "{r:?}"
        );
        let mut inner = Vec::new();
        put_record(&mut inner, op::MESSAGE, &msg);
        let mut chunk = Vec::new();
        for v in [0u64, 0, inner.len() as u64] {
            chunk.extend_from_slice(&v.to_le_bytes());
        }
        put_u32(&mut chunk, 0);
        put_str(&mut chunk, "");
        chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&inner);
        let mut b = open.to_vec();
        put_record(&mut b, op::CHUNK, &chunk);
        assert!(
            matches!(survives(dir.path(), &b).unwrap(), Outcome::Repaired(x) if x.dropped_bytes > 0)
        );
        // A compressed chunk is refused with a line saying so, the file unchanged.
        let mut z = chunk.clone();
        let at = 28;
        z.splice(at..at + 4, {
            let mut s = Vec::new();
            put_str(&mut s, "zstd");
            s
        });
        let mut b = open.to_vec();
        put_record(&mut b, op::CHUNK, &z);
        let e = survives(dir.path(), &b).unwrap_err();
        assert!(e.to_string().contains("zstd-compressed"), "{e}");
        // Pseudo-random damage: bytes overwritten anywhere after the header.
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        // PIPEBOT_REPAIR_FUZZ=N runs N rounds instead of 300 (a longer search by hand).
        let rounds = std::env::var("PIPEBOT_REPAIR_FUZZ")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(300);
        for _ in 0..rounds {
            let mut b = open.to_vec();
            let cut = 40 + (rnd() as usize) % (b.len() - 40);
            b.truncate(cut);
            for _ in 0..1 + rnd() % 4 {
                let at = 30 + (rnd() as usize) % (b.len() - 30);
                b[at] = rnd() as u8;
            }
            let r = survives(dir.path(), &b);
            assert!(!matches!(r, Err(RepairError::Io { .. })), "{r:?}");
        }
    }
}
