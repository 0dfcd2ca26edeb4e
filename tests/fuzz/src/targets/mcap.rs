//! MCAP recordings as `pipebot plot` and `pipebot replay` read them, both through the shared
//! bounded reader `pipebot::mcap_in`.
//!
//! Seeds are recordings written here with the `mcap` crate the way the recorder writes them
//! (one JSON channel per topic with the recorder's JSON schema, chunks without compression,
//! the `pipebot` metadata record), plus an attachment, an unchunked file and a file cut short.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Cursor;

use pipebot::mcap_in::{self, Item};
use pipebot::plot::Recording;
use pipebot_msgs::{BusMessage, Topic, topics};

use crate::engine::{Features, Target};
use crate::mutate::{INTERESTING_INTS, Rng, interesting_float};
use crate::targets::config::MAX_ERROR_BYTES;

fn channel<T: BusMessage>(w: &mut mcap::Writer<Cursor<Vec<u8>>>, topic: Topic<T>) -> u16 {
    let schema = serde_json::to_vec(&pipebot_recorder::json_schema::<T>()).unwrap_or_default();
    let id = w
        .add_schema(T::TYPE_NAME, "jsonschema", &schema)
        .expect("schema written");
    w.add_channel(id, topic.name, "json", &BTreeMap::new())
        .expect("channel written")
}

fn message<T: BusMessage>(
    w: &mut mcap::Writer<Cursor<Vec<u8>>>,
    channel_id: u16,
    seq: u32,
    mut sample: T,
) {
    let stamp = 1_000_000_000 + u64::from(seq) * 5_000_000;
    sample.header_mut().stamp_ns = stamp;
    sample.header_mut().seq = u64::from(seq);
    let data = serde_json::to_vec(&sample).expect("a sample serialises");
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id,
            sequence: seq,
            log_time: stamp,
            publish_time: stamp,
        },
        &data,
    )
    .expect("message written");
}

/// A small recording as the recorder writes it; `chunked` false writes messages outside chunks,
/// `attachment` adds an attachment record.
pub fn sample_recording(chunked: bool, attachment: bool) -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .use_chunks(chunked)
        .chunk_size(Some(2048))
        .create(Cursor::new(Vec::new()))
        .expect("writer");
    let imu = channel(&mut w, topics::IMU);
    let attitude = channel(&mut w, topics::ATTITUDE);
    let pose = channel(&mut w, topics::POSE);
    let wheels = channel(&mut w, topics::WHEELS);
    let range = channel(&mut w, topics::RANGE);
    let ctl = channel(&mut w, topics::CONTROLLER_STATUS);
    let nav = channel(&mut w, topics::NAV);
    for seq in 0..12 {
        message(&mut w, imu, seq, pipebot_msgs::ImuSample::default());
        let mut a = pipebot_msgs::Attitude::default();
        a.header.source = 3;
        message(&mut w, attitude, seq, a);
        message(&mut w, pose, seq, pipebot_msgs::PoseEstimate::default());
        message(&mut w, wheels, seq, pipebot_msgs::WheelState::default());
        message(&mut w, range, seq, pipebot_msgs::RangeSample::default());
        message(&mut w, ctl, seq, pipebot_msgs::ControllerStatus::default());
        message(&mut w, nav, seq, pipebot_msgs::NavCommand::default());
    }
    if attachment {
        w.attach(&mcap::Attachment {
            log_time: 1,
            create_time: 2,
            name: "calibration.toml".to_owned(),
            media_type: "application/toml".to_owned(),
            data: Cow::Borrowed(b"[motor]\npolarity = [1, 1, 1]\n"),
        })
        .expect("attachment written");
    }
    let mut meta = BTreeMap::new();
    meta.insert("started_utc".to_owned(), "2026-12-24T07:00:00Z".to_owned());
    meta.insert("queue_full".to_owned(), "0".to_owned());
    w.write_metadata(&mcap::records::Metadata {
        name: "pipebot".to_owned(),
        metadata: meta,
    })
    .expect("metadata written");
    w.finish().expect("finished");
    w.into_inner().into_inner()
}

/// The records of an MCAP file from `start`: (offset of the opcode, opcode, body length as
/// written, body offset), recursing into uncompressed chunks.
fn records(data: &[u8], start: usize, end: usize, out: &mut Vec<(usize, u8, u64, usize)>) {
    let mut i = start;
    while i + 9 <= end && out.len() < 4096 {
        let op = data[i];
        let len = u64::from_le_bytes(data[i + 1..i + 9].try_into().unwrap_or([0; 8]));
        let body = i + 9;
        out.push((i, op, len, body));
        let Some(next) = usize::try_from(len).ok().and_then(|l| body.checked_add(l)) else {
            return;
        };
        if next > end {
            return;
        }
        if op == 0x06 {
            // Chunk: start, end, uncompressed size (u64 each), CRC (u32), compression
            // (string), records (u64 length and bytes).
            let c = body + 28;
            if let Some(clen) = data
                .get(c..c + 4)
                .map(|b| u32::from_le_bytes(b.try_into().unwrap_or([0; 4])) as usize)
                && clen == 0
                && c + 4 + 8 <= next
            {
                records(data, c + 12, next, out);
            }
        }
        i = next;
    }
}

/// The chunk whose body holds `offset`, as (body offset of the chunk record).
fn chunk_of(recs: &[(usize, u8, u64, usize)], offset: usize) -> Option<usize> {
    recs.iter()
        .filter(|r| {
            r.1 == 0x06 && r.3 <= offset && (offset as u64) < (r.3 as u64).saturating_add(r.2)
        })
        .map(|r| r.3)
        .next_back()
}

/// A structure-aware mutation of an MCAP file: record lengths, opcodes, chunk sizes and CRCs,
/// whole records duplicated or dropped, fields inside records set to edge values (with the
/// chunk's CRC cleared, which MCAP reads as "not computed", so the change gets past it).
pub fn mutate_mcap(rng: &mut Rng, data: &mut Vec<u8>) -> bool {
    let mut recs = Vec::new();
    records(data, 8, data.len(), &mut recs);
    if recs.is_empty() {
        return false;
    }
    let (at, op, len, body) = *rng.pick(&recs);
    let clear_crc = |data: &mut Vec<u8>, offset: usize| {
        let mut recs = Vec::new();
        records(data, 8, data.len(), &mut recs);
        if let Some(chunk) = chunk_of(&recs, offset)
            && let Some(crc) = data.get_mut(chunk + 24..chunk + 28)
        {
            crc.fill(0);
        }
    };
    match rng.below(8) {
        0 => {
            // The record's length: just off, huge, past the end, wrapping.
            let v = match rng.below(4) {
                0 => len.wrapping_add(1),
                1 => len.wrapping_sub(1),
                2 => (data.len() as u64).wrapping_sub(at as u64),
                _ => *rng.pick(INTERESTING_INTS),
            };
            data[at + 1..at + 9].copy_from_slice(&v.to_le_bytes());
            clear_crc(data, at);
        }
        1 => {
            data[at] = *rng.pick(&[
                0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0C, 0x0D,
                0x0E, 0x0F, 0x80, 0xFF,
            ]);
            clear_crc(data, at);
        }
        2 => {
            // A field inside the body: a string or array length, a time, a channel id.
            let end = (body as u64).saturating_add(len).min(data.len() as u64) as usize;
            if end <= body {
                return false;
            }
            let width = *rng.pick(&[1usize, 2, 4, 8]);
            let span = end - body;
            if span < width {
                return false;
            }
            let pos = body + rng.below(span - width + 1);
            let v = *rng.pick(INTERESTING_INTS);
            data[pos..pos + width].copy_from_slice(&v.to_le_bytes()[..width]);
            clear_crc(data, pos);
        }
        3 => {
            let end = (body as u64).saturating_add(len).min(data.len() as u64) as usize;
            if end <= body {
                return false;
            }
            let pos = body + rng.below(end - body);
            let mut tail = data[pos..end].to_vec();
            interesting_float(rng, &mut tail);
            if rng.one_in(2) && !tail.is_empty() {
                let i = rng.below(tail.len());
                tail[i] = *rng.pick(b"{}[]\",:0-.eE9nN");
            }
            data.splice(pos..end, tail);
            clear_crc(data, pos);
        }
        4 => {
            // A whole record duplicated (a channel declared twice, a chunk repeated).
            let end = (body as u64).saturating_add(len).min(data.len() as u64) as usize;
            let copy = data[at..end].to_vec();
            let to = rng.pick(&recs).0;
            data.splice(to..to, copy);
            clear_crc(data, to);
        }
        5 => {
            let end = (body as u64).saturating_add(len).min(data.len() as u64) as usize;
            data.drain(at..end);
            clear_crc(data, at.min(data.len().saturating_sub(1)));
        }
        6 if op == 0x06 => {
            // The chunk's uncompressed size or compression.
            if rng.one_in(2) {
                let v = *rng.pick(INTERESTING_INTS);
                if let Some(s) = data.get_mut(body + 16..body + 24) {
                    s.copy_from_slice(&v.to_le_bytes());
                }
            } else {
                let names: [&[u8]; 4] = [b"zstd", b"lz4", b"gzip", b"\xFF"];
                let name = *rng.pick(&names);
                let c = body + 28;
                if data.len() >= c + 4 {
                    data.splice(c..c + 4, (name.len() as u32).to_le_bytes());
                    data.splice(c + 4..c + 4, name.iter().copied());
                }
            }
        }
        _ => {
            // Cut inside the record (a recorder killed mid-write).
            let end = (body as u64).saturating_add(len).min(data.len() as u64) as usize;
            let cut = at + rng.below(end.saturating_sub(at) + 1);
            data.truncate(cut);
        }
    }
    true
}

/// `file` with `record` (opcode, then body) inserted after its header record.
fn with_record_after_header(file: &[u8], opcode: u8, len: u64, body: &[u8]) -> Vec<u8> {
    let header_len = file.get(9..17).map_or(0, |b| {
        u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize
    });
    let at = (8 + 9 + header_len).min(file.len());
    let mut out = file[..at].to_vec();
    out.push(opcode);
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(body);
    out.extend_from_slice(&file[at..]);
    out
}

fn mcap_seeds() -> Vec<Vec<u8>> {
    let full = sample_recording(true, true);
    let mut cut = full.clone();
    cut.truncate(full.len() * 2 / 3);
    let plain = sample_recording(false, false);
    vec![
        // Issue 18's crafted files: an attachment (0x09) shorter than its CRC, and a record
        // length of 2^64 - 8 (which overflowed mcap 0.26's linear reader).
        with_record_after_header(&plain, 0x09, 2, &[0, 0]),
        with_record_after_header(&plain, 0x05, u64::MAX - 7, &[0; 16]),
        full,
        sample_recording(false, true),
        sample_recording(true, false),
        cut,
        mcap::MAGIC.to_vec(),
        Vec::new(),
    ]
}

fn check_line(what: &str, text: &str) -> Result<(), String> {
    if text.trim().is_empty() || text.contains('\n') {
        return Err(format!("{what} that is not one line: {text:?}"));
    }
    if text.len() > MAX_ERROR_BYTES {
        return Err(format!("{what} of {} bytes", text.len()));
    }
    Ok(())
}

/// `pipebot plot`'s reading: `Recording::from_bytes`.
#[derive(Debug, Default)]
pub struct Plot;

impl Target for Plot {
    fn name(&self) -> &'static str {
        "mcap-plot"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        mcap_seeds()
    }

    fn max_len(&self) -> usize {
        256 * 1024
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        mutate_mcap(rng, data)
    }

    /// Recordings are large: 1 MiB (records repeated).
    fn grow_to(&self) -> usize {
        1 << 20
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        match Recording::from_bytes(input) {
            Ok(rec) => {
                features.add("ok-topics", rec.topics().len() as u64);
                for w in rec.warnings().iter().take(16) {
                    features.add_text("warning", w);
                    check_line("a plot warning", w)?;
                }
                Ok(())
            }
            Err(e) => {
                features.add_text("err", &e);
                check_line("a plot error", &e)
            }
        }
    }

    /// The reader borrows every record from the input and holds one record's parsed fields at
    /// a time; what is kept is a small multiple of the file: every message is a record of at
    /// least 31 bytes and yields at most a few points of 16 bytes; every channel (at least 17
    /// bytes) a map entry and a copy of its topic.
    fn alloc_bound(&self, len: usize) -> usize {
        MCAP_ALLOC_BASE + MCAP_ALLOC_PER_BYTE * len
    }
}

/// Constant part of the MCAP readers' allocation bound, bytes.
pub const MCAP_ALLOC_BASE: usize = 1 << 20;
/// Bytes allocated at most per byte of MCAP file.
pub const MCAP_ALLOC_PER_BYTE: usize = 8;

/// `pipebot replay`'s reading: `pipebot::replay::replayable_samples`, the same reading as
/// for a file (the shared bounded reader `mcap_in` and replay's handling of every item), and
/// `mcap_in::read_bytes` on its own, whose counts must match the items it hands out.
#[derive(Debug, Default)]
pub struct Replay;

impl Target for Replay {
    fn name(&self) -> &'static str {
        "mcap-replay"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        mcap_seeds()
    }

    fn max_len(&self) -> usize {
        256 * 1024
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        mutate_mcap(rng, data)
    }

    /// Recordings are large: 1 MiB (records repeated).
    fn grow_to(&self) -> usize {
        1 << 20
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        match pipebot::replay::replayable_samples(input) {
            Ok(n) => features.add("samples", u64::from(64 - (n as u64).leading_zeros())),
            Err(e) => {
                features.add_text("refused", &e);
                check_line("a replay refusal", &e)?;
            }
        }
        let mut items = [0u64; 3];
        match mcap_in::read_bytes(input, |item| match item {
            Item::Channel { .. } => items[0] += 1,
            Item::Message { .. } => items[1] += 1,
            Item::Metadata { .. } => items[2] += 1,
        }) {
            Ok(scan) => {
                let end = scan.end.to_string();
                features.add_text("end", &end);
                check_line("a recording's end", &end)?;
                features.add(
                    "skipped",
                    scan.attachments.min(3) << 8 | scan.compressed_chunks.min(3),
                );
                if scan.messages != items[1] || scan.channels != items[0] {
                    return Err(format!(
                        "the scan counts {} channels and {} messages, {} and {} were handed out",
                        scan.channels, scan.messages, items[0], items[1]
                    ));
                }
                Ok(())
            }
            Err(e) => {
                let e = e.to_string();
                features.add_text("err", &e);
                check_line("a reader error", &e)
            }
        }
    }

    fn alloc_bound(&self, len: usize) -> usize {
        MCAP_ALLOC_BASE + MCAP_ALLOC_PER_BYTE * len
    }
}

/// `pipebot resim`'s reading: `pipebot::resim::read` (the shared bounded reader on a file,
/// the wheel, range and pose samples decoded, the inputs sorted by stamp).
#[derive(Debug)]
pub struct Resim {
    file: std::path::PathBuf,
}

impl Resim {
    /// The target, with its scratch recording in the temporary directory.
    pub fn new() -> Self {
        let dir = std::env::temp_dir().join(format!("pipebot-fuzz-{}-resim", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch directory");
        Self {
            file: dir.join("fuzz.mcap"),
        }
    }
}

impl Default for Resim {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Resim {
    fn drop(&mut self) {
        if let Some(dir) = self.file.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

impl Target for Resim {
    fn name(&self) -> &'static str {
        "mcap-resim"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        mcap_seeds()
    }

    fn max_len(&self) -> usize {
        256 * 1024
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        mutate_mcap(rng, data)
    }

    fn grow_to(&self) -> usize {
        1 << 20
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        std::fs::write(&self.file, input).map_err(|e| format!("scratch file: {e}"))?;
        match pipebot::resim::read(&self.file) {
            Ok(rec) => {
                features.add(
                    "inputs",
                    u64::from(64 - (rec.inputs.len() as u64).leading_zeros()),
                );
                features.add(
                    "poses",
                    u64::from(64 - (rec.poses.len() as u64).leading_zeros()),
                );
                features.add("undecodable", rec.undecodable.min(4));
                if let Some(end) = &rec.end {
                    let end = end.to_string();
                    features.add_text("end", &end);
                    check_line("a recording's end", &end)?;
                }
                if rec
                    .inputs
                    .windows(2)
                    .any(|w| w[0].stamp_ns() > w[1].stamp_ns())
                {
                    return Err("resim's inputs are not in stamp order".to_owned());
                }
                Ok(())
            }
            Err(e) => {
                let e = e.to_string();
                let shape = e.split_once(": ").map_or(e.as_str(), |(_, r)| r);
                features.add_text("err", shape);
                check_line("a resim error", &e)
            }
        }
    }

    /// The decoded samples (a wheel or range sample is 56–136 bytes for a message of at least
    /// 31) and each pose kept twice, decoded and as a JSON value.
    fn alloc_bound(&self, len: usize) -> usize {
        MCAP_ALLOC_BASE + 32 * len
    }
}
