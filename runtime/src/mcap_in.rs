//! Reading MCAP recordings that may be anything: the one reader of `pipebot plot`,
//! `pipebot replay` and any later tool that reads a recording.
//!
//! A recording comes from an SD card that may be damaged, a recorder killed half-way, or a
//! careless user (`pipebot plot /dev/zero`). This reader never panics, never hangs and never
//! allocates beyond its bounds on any input:
//!
//! * only a regular file is read, of at most [`MAX_RECORDING_BYTES`], judged from its
//!   metadata before a byte is read; it is streamed, record by record, never loaded whole;
//! * every record's length is checked against the bytes left (in the file, or in its chunk)
//!   and against [`MAX_RECORD_BYTES`] before anything is read or allocated for it, in `u64`
//!   without additions that could overflow;
//! * attachments are skipped unread (counted), chunks are read only uncompressed (compressed
//!   ones are skipped and counted: this build has no decompressor) and only after their CRC
//!   checks;
//! * every field is parsed from a bounds-checked slice: a string's length is never trusted
//!   to reserve memory.
//!
//! Why not the `mcap` crate's readers (0.26): its `ChunkFlattener` sets no record length
//! limit, so a length of 2⁶⁴−8 overflows `9 + len` (sans_io/linear_reader.rs); its
//! `parse_record` slices an attachment's body before checking it holds a CRC (a panic for a
//! body under 4 bytes, read.rs); a record inside an uncompressed chunk may claim more bytes
//! than the chunk has, underflowing the chunk's remaining count; and binrw reserves a
//! string's claimed length (up to 4 GiB) before reading it. The format itself is small: the
//! records read here are the header, channel, message, chunk, metadata, data end and footer.
//!
//! A file cut short (recorder killed, power lost) is read up to its last complete record
//! ([`End::Truncated`]); one damaged in the middle up to the damage ([`End::Damaged`]). A file
//! that does not start with the MCAP magic and a header record is [`NotMcap`].

use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};

use mcap::records::op;

/// The largest recording file read, bytes: 16 GiB. A recording of every topic grows by about
/// 0.63 MB/s (2.3 GB an hour, uncompressed JSON), so this is about 7 hours in one file, twice
/// the 8000 MB the installed recorder keeps in all; rotated files (256 MB by default) are far
/// below it.
pub const MAX_RECORDING_BYTES: u64 = 16 << 30;

/// The largest single record read, bytes: 128 MiB (the recorder's chunks are 1 MiB; its
/// repair has the same bound). Only one record is held at a time.
pub const MAX_RECORD_BYTES: u64 = 128 << 20;

/// Bytes of a record's opcode and length.
const RECORD_HEAD: u64 = 1 + 8;

/// The CRC-32 of MCAP chunks (that of zlib).
const CRC32: crc::Crc<u32, crc::Table<16>> =
    crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISO_HDLC);

/// What a recording holds, handed out as it is read.
#[derive(Debug, Clone, PartialEq)]
pub enum Item<'a> {
    /// A channel record: a topic and how its messages are encoded.
    Channel {
        /// Channel id, as messages name it.
        id: u16,
        /// Topic, e.g. `pipebot/imu`.
        topic: &'a str,
        /// Message encoding, `json` for pipebot's recorder.
        message_encoding: &'a str,
    },
    /// A message record.
    Message {
        /// The channel it was recorded on.
        channel_id: u16,
        /// Log time: the sample's `header.stamp_ns` for pipebot's recorder, ns.
        log_time: u64,
        /// The encoded message.
        data: &'a [u8],
    },
    /// A metadata record.
    Metadata {
        /// Its name (`pipebot` for the recorder's).
        name: &'a str,
        /// Its key/value pairs, in file order.
        entries: Vec<(&'a str, &'a str)>,
    },
}

/// How the reading of a recording ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// The data section ended with its data end or footer record: everything was read.
    Complete,
    /// The file stops before its data end (a recorder killed, power lost): read up to the
    /// last complete record, which ends at byte `offset`.
    Truncated {
        /// Where the incomplete tail begins, bytes from the start.
        offset: u64,
    },
    /// Something in the file is not MCAP: read up to it.
    Damaged {
        /// Where the damage is, bytes from the start.
        offset: u64,
        /// What is wrong there.
        why: String,
    },
}

impl std::fmt::Display for End {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            End::Complete => f.write_str("complete"),
            End::Truncated { offset } => write!(f, "cut short after byte {offset}"),
            End::Damaged { offset, why } => write!(f, "damaged at byte {offset}: {why}"),
        }
    }
}

/// What reading a recording found, besides the items.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Scan {
    /// Message records read.
    pub messages: u64,
    /// Channel records read.
    pub channels: u64,
    /// Chunks read.
    pub chunks: u64,
    /// Chunks skipped because they are compressed (this build reads uncompressed ones),
    /// with the first compression named.
    pub compressed_chunks: u64,
    /// The compression of the first skipped chunk, e.g. `zstd`.
    pub compression: Option<String>,
    /// Attachment records skipped unread.
    pub attachments: u64,
    /// How the reading ended.
    pub end: End,
}

/// Why a file is not read at all: it is not an MCAP recording.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("not an MCAP file ({0})")]
pub struct NotMcap(pub String);

/// Why a recording file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The file cannot be opened or its metadata read (exit code 2: the argument is wrong, e.g. no such file).
    #[error("cannot read {}: {source}", path.display())]
    Open {
        /// The file.
        path: PathBuf,
        /// The error.
        source: io::Error,
    },
    /// Not a regular file (a directory, a device such as /dev/zero, a FIFO, a socket).
    #[error("{}: not a regular file ({kind}); a recording is a regular file", path.display())]
    NotRegular {
        /// The file.
        path: PathBuf,
        /// What it is instead.
        kind: &'static str,
    },
    /// Larger than [`MAX_RECORDING_BYTES`].
    #[error(
        "{}: {len} bytes, more than the {MAX_RECORDING_BYTES} bytes (16 GiB) a recording may have",
        path.display()
    )]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its length, bytes.
        len: u64,
    },
    /// The file is not MCAP.
    #[error("{}: {source}", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: NotMcap,
    },
    /// Reading failed half-way (an I/O error of the disk): exit code 1.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The error.
        source: io::Error,
    },
}

impl InputError {
    /// Whether the file given is at fault (a usage error, exit code 2) rather than the
    /// system (exit code 1).
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, InputError::Read { .. })
    }
}

impl From<InputError> for pipebot_daemon::exit::Exit {
    /// A bad file is a usage error (exit code 2), a failed read a failure (exit code 1).
    fn from(e: InputError) -> Self {
        if e.is_bad_input() {
            Self::usage(e)
        } else {
            Self::failure(e)
        }
    }
}

/// Reads the MCAP recording held in `bytes`, handing each channel, message and metadata
/// record to `on` in file order. The entry point for fuzzing: never panics, and allocates
/// no more than one record's parsed fields at a time.
pub fn read_bytes(bytes: &[u8], mut on: impl FnMut(Item<'_>)) -> Result<Scan, NotMcap> {
    let mut src = Bytes { buf: bytes, pos: 0 };
    match walk(&mut src, &mut on) {
        Ok(scan) => Ok(scan),
        Err(WalkError::NotMcap(e)) => Err(e),
        // Reading a slice cannot fail.
        Err(WalkError::Io(e)) => Err(NotMcap(format!("unreadable: {e}"))),
    }
}

/// [`read_bytes`] without looking at the items: what the recording holds and how it ends.
pub fn scan_bytes(bytes: &[u8]) -> Result<Scan, NotMcap> {
    read_bytes(bytes, |_| {})
}

/// Checks that `path` is a regular file of at most [`MAX_RECORDING_BYTES`] and opens it,
/// judging from the opened file's own metadata (no window for a swap between the check and
/// the read). Gives the file and its length.
pub fn open(path: &Path) -> Result<(File, u64), InputError> {
    let open_err = |source| InputError::Open {
        path: path.to_path_buf(),
        source,
    };
    // O_NONBLOCK: opening a FIFO for reading would wait for a writer for ever.
    let file = {
        use std::os::unix::fs::OpenOptionsExt;
        std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(path)
            .map_err(open_err)?
    };
    let meta = file.metadata().map_err(open_err)?;
    let kind = {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        if t.is_file() {
            None
        } else if t.is_dir() {
            Some("a directory")
        } else if t.is_char_device() {
            Some("a character device")
        } else if t.is_block_device() {
            Some("a block device")
        } else if t.is_fifo() {
            Some("a FIFO")
        } else if t.is_socket() {
            Some("a socket")
        } else {
            Some("not a file")
        }
    };
    if let Some(kind) = kind {
        return Err(InputError::NotRegular {
            path: path.to_path_buf(),
            kind,
        });
    }
    if meta.len() > MAX_RECORDING_BYTES {
        return Err(InputError::TooLarge {
            path: path.to_path_buf(),
            len: meta.len(),
        });
    }
    Ok((file, meta.len()))
}

/// Reads the recording at `path` (checked as [`open`] does), streaming it record by record,
/// handing each channel, message and metadata record to `on`.
pub fn read_file(path: &Path, mut on: impl FnMut(Item<'_>)) -> Result<Scan, InputError> {
    let (file, len) = open(path)?;
    let mut src = FileSource {
        reader: BufReader::with_capacity(256 * 1024, file),
        len,
        pos: 0,
        buf: Vec::new(),
    };
    walk(&mut src, &mut on).map_err(|e| match e {
        WalkError::NotMcap(source) => InputError::NotMcap {
            path: path.to_path_buf(),
            source,
        },
        WalkError::Io(source) => InputError::Read {
            path: path.to_path_buf(),
            source,
        },
    })
}

/// Bytes read in order from a file or a slice.
trait Source {
    /// Bytes read so far.
    fn offset(&self) -> u64;
    /// Bytes left.
    fn remaining(&self) -> u64;
    /// The next `n` bytes (`n` at most [`Source::remaining`]); an `UnexpectedEof` when the
    /// file shrank meanwhile.
    fn take(&mut self, n: u64) -> io::Result<&[u8]>;
}

struct Bytes<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl Source for Bytes<'_> {
    fn offset(&self) -> u64 {
        self.pos as u64
    }
    fn remaining(&self) -> u64 {
        (self.buf.len() - self.pos) as u64
    }
    fn take(&mut self, n: u64) -> io::Result<&[u8]> {
        let n = usize::try_from(n).map_err(|_| io::Error::from(io::ErrorKind::UnexpectedEof))?;
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| io::Error::from(io::ErrorKind::UnexpectedEof))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
}

struct FileSource {
    reader: BufReader<File>,
    /// The length the metadata gave: nothing past it is read.
    len: u64,
    pos: u64,
    /// The current record, reused: it grows with the bytes actually read, never with a
    /// claimed length.
    buf: Vec<u8>,
}

impl Source for FileSource {
    fn offset(&self) -> u64 {
        self.pos
    }
    fn remaining(&self) -> u64 {
        self.len.saturating_sub(self.pos)
    }
    fn take(&mut self, n: u64) -> io::Result<&[u8]> {
        self.buf.clear();
        let got = (&mut self.reader).take(n).read_to_end(&mut self.buf)? as u64;
        self.pos += got;
        if got < n {
            return Err(io::Error::from(io::ErrorKind::UnexpectedEof));
        }
        Ok(&self.buf)
    }
}

enum WalkError {
    NotMcap(NotMcap),
    Io(io::Error),
}

fn not_mcap(why: &str) -> WalkError {
    WalkError::NotMcap(NotMcap(why.to_owned()))
}

/// What the next record is: its opcode, its body's length, where it starts.
struct Head {
    opcode: u8,
    len: u64,
    at: u64,
}

/// Reads a record's opcode and length, `None` when fewer than 9 bytes are left.
fn head(src: &mut impl Source) -> Result<Option<Head>, io::Error> {
    if src.remaining() < RECORD_HEAD {
        return Ok(None);
    }
    let at = src.offset();
    let b = src.take(RECORD_HEAD)?;
    let mut len = [0u8; 8];
    len.copy_from_slice(&b[1..9]);
    Ok(Some(Head {
        opcode: b[0],
        len: u64::from_le_bytes(len),
        at,
    }))
}

/// Why a record of length `len` with `left` bytes after its head cannot be read, if so:
/// `Some(true)` for damage (a length no record has), `Some(false)` for a cut.
fn oversized(len: u64, left: u64) -> Option<bool> {
    if len > MAX_RECORD_BYTES {
        Some(true)
    } else if len > left {
        Some(false)
    } else {
        None
    }
}

fn walk(src: &mut impl Source, on: &mut dyn FnMut(Item<'_>)) -> Result<Scan, WalkError> {
    let magic_len = mcap::MAGIC.len() as u64;
    if src.remaining() == 0 {
        return Err(not_mcap("the file is empty"));
    }
    let magic_ok =
        src.remaining() >= magic_len && src.take(magic_len).map_err(WalkError::Io)? == mcap::MAGIC;
    if !magic_ok {
        return Err(not_mcap("no MCAP magic at its start"));
    }
    let Some(first) = head(src).map_err(WalkError::Io)? else {
        return Err(not_mcap("it ends before its header record"));
    };
    if first.opcode != op::HEADER {
        return Err(not_mcap(&format!(
            "its first record is opcode 0x{:02x}, not a header",
            first.opcode
        )));
    }
    if oversized(first.len, src.remaining()).is_some() {
        return Err(not_mcap("its header record runs past the end of the file"));
    }
    src.take(first.len).map_err(WalkError::Io)?;
    let mut scan = Scan {
        messages: 0,
        channels: 0,
        chunks: 0,
        compressed_chunks: 0,
        compression: None,
        attachments: 0,
        end: End::Complete,
    };
    loop {
        let at = src.offset();
        let Some(h) = head(src).map_err(WalkError::Io)? else {
            scan.end = End::Truncated { offset: at };
            return Ok(scan);
        };
        match oversized(h.len, src.remaining()) {
            Some(true) => {
                scan.end = End::Damaged {
                    offset: h.at,
                    why: format!(
                        "a record of {} bytes, more than the {MAX_RECORD_BYTES} a record may have",
                        h.len
                    ),
                };
                return Ok(scan);
            }
            Some(false) => {
                scan.end = End::Truncated { offset: h.at };
                return Ok(scan);
            }
            None => {}
        }
        if h.opcode == op::ATTACHMENT {
            // Skipped unread: nothing of a recording's samples is in one.
            scan.attachments += 1;
            skip(src, h.len).map_err(WalkError::Io)?;
            continue;
        }
        if !matters(h.opcode, false) {
            if h.opcode == 0 {
                scan.end = End::Damaged {
                    offset: h.at,
                    why: "opcode 0x00 is no MCAP record".into(),
                };
                return Ok(scan);
            }
            if h.opcode == op::DATA_END || h.opcode == op::FOOTER {
                scan.end = End::Complete;
                return Ok(scan);
            }
            skip(src, h.len).map_err(WalkError::Io)?;
            continue;
        }
        let body = match src.take(h.len) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {
                scan.end = End::Truncated { offset: h.at };
                return Ok(scan);
            }
            Err(e) => return Err(WalkError::Io(e)),
        };
        if let Err(end) = record(h.opcode, body, h.at, false, &mut scan, on) {
            scan.end = end;
            return Ok(scan);
        }
    }
}

/// Whether a record with `opcode` is parsed (the others are skipped unread).
fn matters(opcode: u8, in_chunk: bool) -> bool {
    match opcode {
        op::CHANNEL | op::MESSAGE => true,
        op::CHUNK | op::METADATA => !in_chunk,
        _ => false,
    }
}

/// Passes over `n` bytes without keeping them (one bounded buffer at a time).
fn skip(src: &mut impl Source, n: u64) -> io::Result<()> {
    let mut left = n;
    while left > 0 {
        let step = left.min(1 << 20);
        src.take(step)?;
        left -= step;
    }
    Ok(())
}

/// Handles one record's `body`, which starts at byte `at` + 9. `Err` is where reading stops.
fn record(
    opcode: u8,
    body: &[u8],
    at: u64,
    in_chunk: bool,
    scan: &mut Scan,
    on: &mut dyn FnMut(Item<'_>),
) -> Result<(), End> {
    let damaged = |what: &str| End::Damaged {
        offset: at,
        why: format!("its {what} record does not parse"),
    };
    let mut c = Cur { b: body, pos: 0 };
    match opcode {
        op::CHANNEL => {
            let (id, _schema, topic, enc, _meta) =
                (|| Some((c.u16()?, c.u16()?, c.str()?, c.str()?, c.map()?)))()
                    .ok_or_else(|| damaged("channel"))?;
            scan.channels += 1;
            on(Item::Channel {
                id,
                topic,
                message_encoding: enc,
            });
        }
        op::MESSAGE => {
            let (channel_id, _seq, log_time, _publish) =
                (|| Some((c.u16()?, c.u32()?, c.u64()?, c.u64()?)))()
                    .ok_or_else(|| damaged("message"))?;
            scan.messages += 1;
            on(Item::Message {
                channel_id,
                log_time,
                data: c.rest(),
            });
        }
        op::METADATA => {
            let (name, entries) =
                (|| Some((c.str()?, c.map()?)))().ok_or_else(|| damaged("metadata"))?;
            on(Item::Metadata { name, entries });
        }
        op::CHUNK if !in_chunk => chunk(body, at, scan, on)?,
        _ => {}
    }
    Ok(())
}

/// Reads the records of a chunk whose body is `body` (the chunk record starts at `at`).
fn chunk(body: &[u8], at: u64, scan: &mut Scan, on: &mut dyn FnMut(Item<'_>)) -> Result<(), End> {
    let damaged = |why: String| End::Damaged { offset: at, why };
    let mut c = Cur { b: body, pos: 0 };
    let (_start, _end, uncompressed_size, crc, compression, compressed_size) =
        (|| Some((c.u64()?, c.u64()?, c.u64()?, c.u32()?, c.str()?, c.u64()?)))()
            .ok_or_else(|| damaged("its chunk header does not parse".into()))?;
    let records = c.bytes(compressed_size).ok_or_else(|| {
        damaged(format!(
            "its chunk claims {compressed_size} bytes of records, more than it holds"
        ))
    })?;
    if !compression.is_empty() {
        scan.compressed_chunks += 1;
        scan.compression
            .get_or_insert_with(|| printable_name(compression));
        return Ok(());
    }
    if uncompressed_size != compressed_size {
        return Err(damaged(format!(
            "its uncompressed chunk claims {uncompressed_size} bytes but holds {compressed_size}"
        )));
    }
    if crc != 0 && CRC32.checksum(records) != crc {
        return Err(damaged("its chunk fails its CRC".into()));
    }
    scan.chunks += 1;
    let base = at + RECORD_HEAD + c.pos as u64 - compressed_size;
    let mut inner = Bytes {
        buf: records,
        pos: 0,
    };
    loop {
        let here = base + inner.offset();
        let h = match head(&mut inner) {
            Ok(Some(h)) => h,
            Ok(None) if inner.remaining() == 0 => return Ok(()),
            _ => {
                return Err(End::Damaged {
                    offset: here,
                    why: "a record in a chunk is cut by the chunk's end".into(),
                });
            }
        };
        if h.len > inner.remaining() {
            return Err(End::Damaged {
                offset: here,
                why: format!(
                    "a record of {} bytes runs past the end of its chunk ({} bytes left)",
                    h.len,
                    inner.remaining()
                ),
            });
        }
        let Ok(body) = inner.take(h.len) else {
            return Err(End::Damaged {
                offset: here,
                why: "a record in a chunk is cut by the chunk's end".into(),
            });
        };
        match h.opcode {
            op::ATTACHMENT => scan.attachments += 1,
            op::CHUNK => {
                return Err(End::Damaged {
                    offset: here,
                    why: "a chunk inside a chunk".into(),
                });
            }
            0 => {
                return Err(End::Damaged {
                    offset: here,
                    why: "opcode 0x00 is no MCAP record".into(),
                });
            }
            o if matters(o, true) => record(o, body, here, true, scan, on)?,
            _ => {}
        }
    }
}

/// A bounds-checked little-endian reader over one record's body.
struct Cur<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cur<'a> {
    fn bytes(&mut self, n: u64) -> Option<&'a [u8]> {
        let n = usize::try_from(n).ok()?;
        let end = self.pos.checked_add(n)?;
        let s = self.b.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }
    fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        self.bytes(N as u64)?.try_into().ok()
    }
    fn u16(&mut self) -> Option<u16> {
        self.array().map(u16::from_le_bytes)
    }
    fn u32(&mut self) -> Option<u32> {
        self.array().map(u32::from_le_bytes)
    }
    fn u64(&mut self) -> Option<u64> {
        self.array().map(u64::from_le_bytes)
    }
    fn str(&mut self) -> Option<&'a str> {
        let n = self.u32()?;
        std::str::from_utf8(self.bytes(u64::from(n))?).ok()
    }
    /// A `map<string, string>`: its length in bytes, then key/value pairs filling it.
    fn map(&mut self) -> Option<Vec<(&'a str, &'a str)>> {
        let n = self.u32()?;
        let mut m = Cur {
            b: self.bytes(u64::from(n))?,
            pos: 0,
        };
        let mut out = Vec::new();
        while m.pos < m.b.len() {
            out.push((m.str()?, m.str()?));
        }
        Some(out)
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = &self.b[self.pos.min(self.b.len())..];
        self.pos = self.b.len();
        s
    }
}

/// A name read from the file (a chunk's compression), as a warning may print it: control
/// characters escaped and at most 32 characters, so a crafted name cannot break the one-line
/// warning or fill the terminal.
fn printable_name(name: &str) -> String {
    const MOST: usize = 32;
    let escaped: String = name.chars().flat_map(char::escape_debug).collect();
    if escaped.chars().count() <= MOST {
        escaped
    } else {
        let head: String = escaped.chars().take(MOST).collect();
        format!("{head}… ({} bytes)", name.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_compression_name_from_the_file_prints_on_one_short_line() {
        assert_eq!(printable_name("zstd"), "zstd");
        assert_eq!(printable_name("zs\ntd"), "zs\\ntd");
        let long = printable_name(&"x".repeat(10_000));
        assert!(
            long.starts_with("xxxx") && long.ends_with("… (10000 bytes)"),
            "{long}"
        );
        assert!(long.chars().count() < 64, "{long}");
    }

    fn rec(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut v = vec![opcode];
        v.extend_from_slice(&(body.len() as u64).to_le_bytes());
        v.extend_from_slice(body);
        v
    }

    fn s(text: &str) -> Vec<u8> {
        let mut v = (text.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(text.as_bytes());
        v
    }

    fn header() -> Vec<u8> {
        let mut v = mcap::MAGIC.to_vec();
        v.extend(rec(
            op::HEADER,
            &[s("").as_slice(), s("test").as_slice()].concat(),
        ));
        v
    }

    fn channel(id: u16, topic: &str) -> Vec<u8> {
        let mut b = id.to_le_bytes().to_vec();
        b.extend_from_slice(&0u16.to_le_bytes());
        b.extend(s(topic));
        b.extend(s("json"));
        b.extend_from_slice(&0u32.to_le_bytes());
        rec(op::CHANNEL, &b)
    }

    fn message(ch: u16, t: u64, data: &[u8]) -> Vec<u8> {
        let mut b = ch.to_le_bytes().to_vec();
        b.extend_from_slice(&1u32.to_le_bytes());
        b.extend_from_slice(&t.to_le_bytes());
        b.extend_from_slice(&t.to_le_bytes());
        b.extend_from_slice(data);
        rec(op::MESSAGE, &b)
    }

    /// A message read: channel, log time, data.
    type Read = (u16, u64, Vec<u8>);

    fn messages(bytes: &[u8]) -> (Result<Scan, NotMcap>, Vec<Read>) {
        let mut got = Vec::new();
        let r = read_bytes(bytes, |i| {
            if let Item::Message {
                channel_id,
                log_time,
                data,
            } = i
            {
                got.push((channel_id, log_time, data.to_vec()));
            }
        });
        (r, got)
    }

    #[test]
    fn what_is_not_mcap_is_refused() {
        assert_eq!(scan_bytes(b""), Err(NotMcap("the file is empty".into())));
        assert_eq!(
            scan_bytes(b"hello"),
            Err(NotMcap("no MCAP magic at its start".into()))
        );
        assert_eq!(
            scan_bytes(&[0u8; 4096]),
            Err(NotMcap("no MCAP magic at its start".into()))
        );
        assert_eq!(
            scan_bytes(mcap::MAGIC),
            Err(NotMcap("it ends before its header record".into()))
        );
        let mut v = mcap::MAGIC.to_vec();
        v.extend(rec(op::MESSAGE, &[0; 22]));
        assert_eq!(
            scan_bytes(&v),
            Err(NotMcap(
                "its first record is opcode 0x05, not a header".into()
            ))
        );
    }

    #[test]
    fn huge_record_lengths_are_damage_not_an_overflow() {
        for len in [
            u64::MAX,
            u64::MAX - 7,
            u64::MAX - 8,
            1 << 63,
            MAX_RECORD_BYTES + 1,
        ] {
            let mut v = header();
            v.extend(channel(1, "pipebot/imu"));
            v.extend(message(1, 5, b"{}"));
            let at = v.len() as u64;
            v.push(op::MESSAGE);
            v.extend_from_slice(&len.to_le_bytes());
            v.extend_from_slice(&[0; 64]);
            let (r, got) = messages(&v);
            let scan = r.unwrap();
            assert_eq!(got.len(), 1);
            assert_eq!(
                scan.end,
                End::Damaged {
                    offset: at,
                    why: format!(
                        "a record of {len} bytes, more than the {MAX_RECORD_BYTES} a record may have"
                    )
                }
            );
        }
    }

    #[test]
    fn attachments_are_skipped_whatever_their_length() {
        for body in [&b""[..], b"abc", b"abcd", &[0xff; 40]] {
            let mut v = header();
            v.extend(rec(op::ATTACHMENT, body));
            v.extend(channel(1, "pipebot/imu"));
            v.extend(message(1, 7, b"{}"));
            let (r, got) = messages(&v);
            let scan = r.unwrap();
            assert_eq!(scan.attachments, 1);
            assert_eq!(got, vec![(1, 7, b"{}".to_vec())]);
            assert_eq!(
                scan.end,
                End::Truncated {
                    offset: v.len() as u64
                }
            );
        }
    }

    fn chunk_of(records: &[u8], crc: u32, claimed: u64) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&claimed.to_le_bytes());
        b.extend_from_slice(&crc.to_le_bytes());
        b.extend(s(""));
        b.extend_from_slice(&claimed.to_le_bytes());
        b.extend_from_slice(records);
        rec(op::CHUNK, &b)
    }

    #[test]
    fn a_record_inside_a_chunk_cannot_claim_more_than_the_chunk() {
        let mut inner = channel(1, "pipebot/imu");
        inner.extend(message(1, 3, b"{}"));
        // A message claiming 2^64-8 bytes, then one claiming a little more than is left.
        for len in [u64::MAX - 7, 100] {
            let mut records = inner.clone();
            records.push(op::MESSAGE);
            records.extend_from_slice(&len.to_le_bytes());
            records.extend_from_slice(&[0; 30]);
            let n = records.len() as u64;
            let mut v = header();
            v.extend(chunk_of(&records, CRC32.checksum(&records), n));
            let (r, got) = messages(&v);
            let scan = r.unwrap();
            assert_eq!(got.len(), 1, "the message before the damage is read");
            assert!(
                matches!(&scan.end, End::Damaged { why, .. } if why.contains("runs past the end of its chunk")),
                "{:?}",
                scan.end
            );
        }
        // A chunk claiming more records than it holds, and one failing its CRC.
        let n = inner.len() as u64;
        let mut short = header();
        short.extend(chunk_of(&inner, 0, n + 1));
        assert_eq!(
            scan_bytes(&short).unwrap().end,
            End::Damaged {
                offset: header().len() as u64,
                why: format!(
                    "its chunk claims {} bytes of records, more than it holds",
                    n + 1
                )
            }
        );
        let mut bad = header();
        bad.extend(chunk_of(&inner, 12345, n));
        let (r, got) = messages(&bad);
        assert!(got.is_empty());
        assert_eq!(
            r.unwrap().end,
            End::Damaged {
                offset: header().len() as u64,
                why: "its chunk fails its CRC".into()
            }
        );
        let mut good = header();
        good.extend(chunk_of(&inner, CRC32.checksum(&inner), n));
        good.extend(rec(op::DATA_END, &0u32.to_le_bytes()));
        let (r, got) = messages(&good);
        assert_eq!(got, vec![(1, 3, b"{}".to_vec())]);
        assert_eq!(r.unwrap().end, End::Complete);
    }

    #[test]
    fn string_lengths_are_never_trusted() {
        // A channel whose topic claims 4 GiB.
        let mut b = 1u16.to_le_bytes().to_vec();
        b.extend_from_slice(&0u16.to_le_bytes());
        b.extend_from_slice(&u32::MAX.to_le_bytes());
        b.extend_from_slice(b"pipebot");
        let mut v = header();
        let at = v.len() as u64;
        v.extend(rec(op::CHANNEL, &b));
        assert_eq!(
            scan_bytes(&v).unwrap().end,
            End::Damaged {
                offset: at,
                why: "its channel record does not parse".into()
            }
        );
    }

    #[test]
    fn what_the_mcap_crate_writes_reads_back() {
        let mut buf = Vec::new();
        {
            let mut w = mcap::WriteOptions::new()
                .compression(None)
                .chunk_size(Some(200))
                .create(std::io::Cursor::new(&mut buf))
                .unwrap();
            let ch = w
                .add_channel(0, "pipebot/range", "json", &Default::default())
                .unwrap();
            for i in 0..50u64 {
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: i as u32,
                        log_time: i,
                        publish_time: i,
                    },
                    format!("{{\"i\":{i}}}").as_bytes(),
                )
                .unwrap();
            }
            w.finish().unwrap();
        }
        let (r, got) = messages(&buf);
        let scan = r.unwrap();
        assert_eq!(scan.end, End::Complete);
        assert!(scan.chunks > 1);
        assert_eq!(got.len(), 50);
        assert_eq!(got[49].2, b"{\"i\":49}");
        // Every prefix reads without a panic, as a recording cut at that byte.
        for n in 0..buf.len() {
            let _ = scan_bytes(&buf[..n]);
        }
        // Every byte overwritten with each of these values reads without a panic, and never
        // yields more messages than were written (a length can only cut, not invent).
        for i in 0..buf.len() {
            for v in [0x00, 0x01, 0x7f, 0x80, 0xfe, 0xff] {
                let mut m = buf.clone();
                m[i] = v;
                if let Ok(scan) = scan_bytes(&m) {
                    assert!(scan.messages <= 50, "byte {i} = {v:#x}: {scan:?}");
                }
            }
        }
    }
}
