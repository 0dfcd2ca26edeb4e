//! Frames: header + message + CRC-32C, COBS-encoded between two delimiters.

use core::ops::Deref;

use crate::bytes::{Reader, Writer};
use crate::error::{DecodeError, EncodeError};
use crate::message::{Message, MessageType};
use crate::{CRC_LEN, DELIMITER, HEADER_LEN, MAX_FRAME_LEN, MAX_RAW_FRAME_LEN, PROTOCOL_VERSION};
use crate::{cobs, crc::crc32c};

/// One frame: the header fields and the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// Header byte 0: protocol version, [`PROTOCOL_VERSION`] for every frame this crate decodes.
    pub version: u8,
    /// Header bytes 2–3: sequence number, incremented by 1 (wrapping) per frame sent, counted
    /// separately in each direction, starting at 0 after reset (MCU) or port open (host).
    pub seq: u16,
    /// Header bytes 4–7: the sender's µs clock. MCU → host: the MCU's `micros()` at the moment
    /// the message's doc names (wraps after 71.6 min; extend it with
    /// [`McuClock`](crate::McuClock)). Host → MCU: the low 32 bits of the host's monotonic µs
    /// clock, or 0; the MCU ignores it.
    pub time_us: u32,
    /// The message; its type is header byte 1.
    pub msg: Message,
}

impl Frame {
    /// A frame of the current [`PROTOCOL_VERSION`].
    pub fn new(seq: u16, time_us: u32, msg: impl Into<Message>) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            seq,
            time_us,
            msg: msg.into(),
        }
    }

    /// The message type.
    pub const fn msg_type(&self) -> MessageType {
        self.msg.msg_type()
    }

    /// Length of this frame on the wire, delimiters included.
    pub const fn wire_len(&self) -> usize {
        self.msg_type().wire_len()
    }
}

/// Writes the raw frame (header + payload + CRC-32C, before COBS) into `out`; returns its
/// length, [`MessageType::raw_len`].
pub fn encode_raw(frame: &Frame, out: &mut [u8]) -> Result<usize, EncodeError> {
    let ty = frame.msg_type();
    frame
        .msg
        .check()
        .map_err(|field| EncodeError::InvalidField {
            msg_type: ty,
            field,
        })?;
    let needed = ty.raw_len();
    let available = out.len();
    let out = out
        .get_mut(..needed)
        .ok_or(EncodeError::BufferTooSmall { needed, available })?;
    let body_len = needed - CRC_LEN;
    let mut w = Writer::new(out);
    w.u8(frame.version);
    w.u8(ty.code());
    w.u16(frame.seq);
    w.u32(frame.time_us);
    frame.msg.write_payload(&mut w);
    debug_assert_eq!(w.pos(), body_len, "{} payload length", ty.name());
    let crc = crc32c(out.get(..body_len).unwrap_or_default());
    if let Some(tail) = out.get_mut(body_len..) {
        tail.copy_from_slice(&crc.to_le_bytes());
    }
    Ok(needed)
}

/// Encodes `frame` into `out` as it goes on the wire: delimiter, COBS-encoded raw frame,
/// delimiter. Returns the number of bytes written, [`MessageType::wire_len`] (at most
/// [`MAX_FRAME_LEN`]). Allocation-free.
pub fn encode(frame: &Frame, out: &mut [u8]) -> Result<usize, EncodeError> {
    let needed = frame.wire_len();
    if out.len() < needed {
        return Err(EncodeError::BufferTooSmall {
            needed,
            available: out.len(),
        });
    }
    let mut raw = [0u8; MAX_RAW_FRAME_LEN];
    let raw_len = encode_raw(frame, &mut raw)?;
    let (head, rest) = out.split_at_mut(1);
    head[0] = DELIMITER;
    let cobs_len =
        cobs::encode(&raw[..raw_len], rest).map_err(|_| EncodeError::BufferTooSmall {
            needed,
            available: out.len(),
        })?;
    let end = 1 + cobs_len;
    *out.get_mut(end).ok_or(EncodeError::BufferTooSmall {
        needed,
        available: end,
    })? = DELIMITER;
    debug_assert_eq!(end + 1, needed);
    Ok(end + 1)
}

/// Encodes `frame` into a new [`FrameBuf`].
pub fn encode_to_buf(frame: &Frame) -> Result<FrameBuf, EncodeError> {
    let mut buf = FrameBuf {
        bytes: [0; MAX_FRAME_LEN],
        len: 0,
    };
    buf.len = encode(frame, &mut buf.bytes)?;
    Ok(buf)
}

/// Parses a raw frame (header + payload + CRC, after COBS decoding and without delimiters).
///
/// Checks, in this order: length ≥ header + CRC, CRC, version, type code, payload length for
/// the type, field values.
pub fn decode_raw(raw: &[u8]) -> Result<Frame, DecodeError> {
    if raw.len() < HEADER_LEN + CRC_LEN {
        // The Nack reference of a short frame: the decoded bytes 1 and 2–3 where present.
        let byte = |i: usize| raw.get(i).copied();
        let seq = match (byte(2), byte(3)) {
            (Some(lo), Some(hi)) => u16::from_le_bytes([lo, hi]),
            _ => 0,
        };
        return Err(DecodeError::TooShort {
            len: raw.len(),
            msg_type: byte(1).unwrap_or(0),
            seq,
        });
    }
    let (body, crc_bytes) = raw.split_at(raw.len() - CRC_LEN);
    let mut header = Reader::new(body);
    let version = header.u8();
    let type_code = header.u8();
    let seq = header.u16();
    let time_us = header.u32();
    let received = Reader::new(crc_bytes).u32();
    let computed = crc32c(body);
    if received != computed {
        return Err(DecodeError::Crc {
            received,
            computed,
            msg_type: type_code,
            seq,
        });
    }
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::BadVersion {
            version,
            msg_type: type_code,
            seq,
        });
    }
    let msg_type = MessageType::from_code(type_code).ok_or(DecodeError::UnknownType {
        msg_type: type_code,
        seq,
    })?;
    let payload = body.get(HEADER_LEN..).unwrap_or_default();
    if payload.len() != msg_type.payload_len() {
        return Err(DecodeError::BadLength {
            msg_type,
            seq,
            expected: msg_type.payload_len(),
            actual: payload.len(),
        });
    }
    let msg =
        Message::read_payload(msg_type, payload).map_err(|field| DecodeError::InvalidField {
            msg_type,
            seq,
            field,
            // Every name the payload readers report is in the table (a test checks each).
            offset: msg_type.field_offset(field).unwrap_or(0),
        })?;
    Ok(Frame {
        version,
        seq,
        time_us,
        msg,
    })
}

/// One encoded frame in a fixed buffer of [`MAX_FRAME_LEN`] bytes; derefs to the wire bytes.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct FrameBuf {
    bytes: [u8; MAX_FRAME_LEN],
    len: usize,
}

impl FrameBuf {
    /// The wire bytes, delimiters included.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }

    /// Number of wire bytes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false: a frame has at least its delimiters and header.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Deref for FrameBuf {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        self.as_bytes()
    }
}

impl AsRef<[u8]> for FrameBuf {
    fn as_ref(&self) -> &[u8] {
        self.as_bytes()
    }
}

impl core::fmt::Debug for FrameBuf {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "FrameBuf(")?;
        for (i, b) in self.as_bytes().iter().enumerate() {
            if i > 0 {
                write!(f, " ")?;
            }
            write!(f, "{b:02x}")?;
        }
        write!(f, ")")
    }
}
