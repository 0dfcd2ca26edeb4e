//! The wire decoder: byte streams through [`Decoder`] (COBS, CRC-32C, header, message fields),
//! as the host's link and the virtual MCU receive them.

use pipebot_wire::{
    CRC_LEN, DecodeError, Decoder, Direction, HEADER_LEN, MAX_RAW_FRAME_LEN, MessageType,
    PROTOCOL_VERSION, crc32c, decode_raw, encode_to_buf,
};

use crate::engine::{Features, Target};
use crate::mutate::{Rng, interesting_float, interesting_int};

const SPEC: &str = include_str!("../../../../schemas/PROTOCOL.md");

/// The `wire` test vectors of PROTOCOL.md section 10, as bytes.
pub fn spec_wire_vectors() -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut lines = SPEC.lines();
    while let Some(line) = lines.next() {
        if !(line.starts_with("Test vector `") && line.ends_with("` wire:")) {
            continue;
        }
        if lines.next() != Some("```hex") {
            continue;
        }
        let mut bytes = Vec::new();
        for l in lines.by_ref() {
            if l.starts_with("```") {
                break;
            }
            bytes.extend(
                l.split_whitespace()
                    .filter_map(|h| u8::from_str_radix(h, 16).ok()),
            );
        }
        out.push(bytes);
    }
    out
}

/// COBS encoding of `raw` (no delimiters), as PROTOCOL.md section 3 defines it.
pub fn cobs_encode(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8];
    let mut code_at = 0;
    let mut code = 1u8;
    for &b in raw {
        if b == 0 {
            out[code_at] = code;
            code_at = out.len();
            out.push(0);
            code = 1;
        } else {
            out.push(b);
            code += 1;
            if code == 0xFF {
                out[code_at] = code;
                code_at = out.len();
                out.push(0);
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out
}

/// COBS decoding, lenient: what a damaged frame decodes to as far as it goes.
fn cobs_decode_lenient(enc: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < enc.len() {
        let code = enc[i] as usize;
        if code == 0 {
            break;
        }
        let end = (i + code).min(enc.len());
        out.extend_from_slice(&enc[i + 1..end]);
        i = end;
        if code < 0xFF && i < enc.len() {
            out.push(0);
        }
    }
    out
}

/// A raw frame of `ty` with `payload` (padded or cut to the type's length) and a valid CRC.
fn raw_frame(ty: MessageType, seq: u16, time_us: u32, payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![PROTOCOL_VERSION, ty.code()];
    raw.extend_from_slice(&seq.to_le_bytes());
    raw.extend_from_slice(&time_us.to_le_bytes());
    let mut p = payload.to_vec();
    p.resize(ty.payload_len(), 0);
    raw.extend_from_slice(&p);
    fix_crc(&mut raw);
    raw
}

fn fix_crc(raw: &mut Vec<u8>) {
    if raw.len() < CRC_LEN {
        raw.resize(CRC_LEN, 0);
    }
    let body = raw.len() - CRC_LEN;
    let crc = crc32c(&raw[..body]);
    raw[body..].copy_from_slice(&crc.to_le_bytes());
}

fn framed(raw: &[u8]) -> Vec<u8> {
    let mut f = vec![0u8];
    f.extend(cobs_encode(raw));
    f.push(0);
    f
}

/// The wire decoder target.
#[derive(Debug, Default)]
pub struct Wire;

fn kind(e: &DecodeError) -> (u64, u64) {
    match *e {
        DecodeError::Cobs => (0, 0),
        DecodeError::Oversize => (1, 0),
        DecodeError::TooShort { len, .. } => (2, len as u64),
        DecodeError::Crc { .. } => (3, 0),
        DecodeError::BadVersion { version, .. } => (4, u64::from(version.min(2))),
        DecodeError::UnknownType { msg_type, .. } => (5, u64::from(msg_type)),
        DecodeError::BadLength {
            msg_type, actual, ..
        } => (6, u64::from(msg_type.code()) << 8 | actual as u64),
        DecodeError::InvalidField {
            msg_type, field, ..
        } => {
            let mut h = u64::from(msg_type.code());
            for b in field.bytes() {
                h = h.wrapping_mul(31).wrapping_add(u64::from(b));
            }
            (7, h)
        }
    }
}

/// Checks one decoder outcome: a frame must re-encode to itself, an invalid field must have
/// the payload offset the MCU's Nack reports.
fn check(
    result: &Result<pipebot_wire::Frame, DecodeError>,
    features: &mut Features,
) -> Result<(), &'static str> {
    match result {
        Ok(frame) => {
            features.add("ok", u64::from(frame.msg_type().code()));
            let Ok(wire) = encode_to_buf(frame) else {
                return Err("a decoded frame does not encode");
            };
            let mut again = None;
            Decoder::new().push(&wire, |r| again = Some(r));
            if again != Some(Ok(*frame)) {
                return Err("a decoded frame does not re-encode to itself");
            }
        }
        Err(e) => {
            let (k, detail) = kind(e);
            features.add("err", k << 32 | detail);
            if let DecodeError::InvalidField {
                msg_type, field, ..
            } = e
                && msg_type.field_offset(field).is_none()
            {
                return Err("an invalid field without a payload offset for the Nack");
            }
        }
    }
    Ok(())
}

impl Target for Wire {
    fn name(&self) -> &'static str {
        "wire"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        let vectors = spec_wire_vectors();
        let mut seeds = vectors.clone();
        seeds.push(vectors.concat());
        // One frame of every type with a zero payload and a valid CRC, and all of them in a row.
        let all: Vec<u8> = MessageType::ALL
            .iter()
            .flat_map(|&ty| framed(&raw_frame(ty, 7, 1000, &[])))
            .collect();
        seeds.push(all);
        // Line noise between frames, a frame split by a delimiter, an oversize run.
        let mut noisy = vec![0x55; 9];
        noisy.extend(vectors.concat());
        noisy.extend([0x13, 0x00, 0x00, 0x7F]);
        seeds.push(noisy);
        seeds.push(vec![0x01; MAX_RAW_FRAME_LEN * 3]);
        seeds
    }

    fn dictionary(&self) -> Vec<Vec<u8>> {
        let mut d: Vec<Vec<u8>> = MessageType::ALL
            .iter()
            .map(|&ty| framed(&raw_frame(ty, 0, 0, &[0xFF; 32])))
            .collect();
        d.push(vec![0]);
        d.push(vec![0, 0]);
        d.push(vec![0xFF]);
        d
    }

    fn max_len(&self) -> usize {
        4096
    }

    /// A stream has no end: 64 KiB in one push (a frame is at most 39 bytes).
    fn grow_to(&self) -> usize {
        64 << 10
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        // Frames are the runs between delimiters.
        let mut frames: Vec<(usize, usize)> = Vec::new();
        let mut start = 0;
        for (i, &b) in data.iter().enumerate() {
            if b == 0 {
                if i > start {
                    frames.push((start, i));
                }
                start = i + 1;
            }
        }
        if data.len() > start {
            frames.push((start, data.len()));
        }
        if frames.is_empty() || rng.one_in(6) {
            // A new frame of any type, with random payload bytes and a valid CRC.
            let ty = *rng.pick(MessageType::ALL);
            let payload: Vec<u8> = (0..ty.payload_len())
                .map(|_| rng.next_u64() as u8)
                .collect();
            let raw = raw_frame(ty, rng.next_u64() as u16, rng.next_u64() as u32, &payload);
            let at = frames
                .get(rng.below(frames.len() + 1))
                .map_or(data.len(), |f| f.0);
            data.splice(at..at, framed(&raw));
            return true;
        }
        // One frame decoded, changed inside, its CRC recomputed (so that the change reaches
        // the header and field checks), encoded again.
        let (s, e) = *rng.pick(&frames);
        let mut raw = cobs_decode_lenient(&data[s..e]);
        match rng.below(6) {
            0 => {
                // Another type, payload fitted to it (or one byte off).
                let ty = *rng.pick(MessageType::ALL);
                let mut len = HEADER_LEN + ty.payload_len() + CRC_LEN;
                if rng.one_in(4) {
                    len = if rng.one_in(2) {
                        len + 1
                    } else {
                        len.saturating_sub(1)
                    };
                }
                raw.resize(len, 0);
                if raw.len() > 1 {
                    raw[1] = ty.code();
                }
            }
            1 if raw.len() > HEADER_LEN => {
                // A payload field set to an edge value.
                let mut payload = raw[HEADER_LEN..].to_vec();
                if rng.one_in(2) {
                    interesting_int(rng, &mut payload);
                } else {
                    interesting_float(rng, &mut payload);
                }
                raw.splice(HEADER_LEN.., payload);
            }
            2 if !raw.is_empty() => {
                let i = rng.below(raw.len());
                raw[i] = rng.next_u64() as u8;
            }
            3 if !raw.is_empty() => {
                raw[0] = *rng.pick(&[0, 1, 2, 0xFF]);
            }
            4 => {
                let n = rng.below(raw.len() + 1);
                raw.truncate(n);
            }
            _ => interesting_int(rng, &mut raw),
        }
        if !rng.one_in(8) {
            fix_crc(&mut raw);
        }
        data.splice(s..e, cobs_encode(&raw));
        true
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        let mut broken: Option<&'static str> = None;
        let mut results = 0u64;
        let mut d = Decoder::new();
        d.push(input, |r| {
            results += 1;
            if let Err(e) = check(&r, features) {
                broken.get_or_insert(e);
            }
        });
        let stats = *d.stats();
        if stats.bytes != input.len() as u64 || stats.frames + stats.rejected() != results {
            return Err(format!(
                "decoder counters {stats:?} disagree with {results} outcomes"
            ));
        }
        features.add("frames", u64::from(64 - results.leading_zeros()));

        // The host's decoder (MCU-to-host types only) on the same bytes, fed byte by byte.
        let mut host = Decoder::accepting(Direction::McuToHost);
        let mut host_results = 0u64;
        for &b in input {
            if let Some(r) = host.feed(b) {
                host_results += 1;
                if let Ok(f) = &r
                    && f.msg_type().direction() != Direction::McuToHost
                {
                    broken.get_or_insert("the host decoder took a host-to-MCU frame");
                }
            }
        }
        if host_results != results || host.stats().rejected() + host.stats().frames != results {
            broken.get_or_insert("the host decoder saw other frames than the plain one");
        }

        // The input as one raw frame (after COBS), as the decoder hands it to `decode_raw`.
        if input.len() <= MAX_RAW_FRAME_LEN + 8
            && let Err(e) = check(&decode_raw(input), features)
        {
            broken.get_or_insert(e);
        }
        match broken {
            Some(b) => Err(b.to_owned()),
            None => Ok(()),
        }
    }

    /// The decoder never allocates: 0 bytes, whatever the input.
    fn alloc_bound(&self, _len: usize) -> usize {
        0
    }
}
