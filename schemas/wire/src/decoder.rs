//! The streaming frame decoder.

use crate::error::DecodeError;
use crate::framing::{Frame, decode_raw};
use crate::message::Direction;
use crate::{DELIMITER, MAX_ENCODED_LEN, MAX_RAW_FRAME_LEN, cobs};

/// Counters of a [`Decoder`], since construction or [`Decoder::reset_stats`].
///
/// Every byte sequence between two delimiters is either a valid frame (`frames`), empty (not
/// counted: back-to-back delimiters are normal), or counted in exactly one error field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecoderStats {
    /// Bytes fed, delimiters included.
    pub bytes: u64,
    /// Valid frames delivered.
    pub frames: u64,
    /// Malformed COBS ([`DecodeError::Cobs`]).
    pub cobs_errors: u64,
    /// More than [`MAX_ENCODED_LEN`] bytes without a delimiter ([`DecodeError::Oversize`]).
    pub oversize_errors: u64,
    /// Too short, or wrong payload length for the type ([`DecodeError::TooShort`],
    /// [`DecodeError::BadLength`]).
    pub length_errors: u64,
    /// CRC mismatch ([`DecodeError::Crc`]).
    pub crc_errors: u64,
    /// Valid CRC but another protocol version ([`DecodeError::BadVersion`]).
    pub bad_version: u64,
    /// Valid CRC but an undefined or unaccepted type code ([`DecodeError::UnknownType`]).
    pub unknown_type: u64,
    /// Valid CRC and length but an impossible field value ([`DecodeError::InvalidField`]).
    pub invalid_field: u64,
}

impl DecoderStats {
    /// All dropped frames: the sum of the error counters.
    pub fn rejected(&self) -> u64 {
        self.cobs_errors
            + self.oversize_errors
            + self.length_errors
            + self.crc_errors
            + self.bad_version
            + self.unknown_type
            + self.invalid_field
    }

    fn count(&mut self, err: &DecodeError) {
        let counter = match err {
            DecodeError::Cobs => &mut self.cobs_errors,
            DecodeError::Oversize => &mut self.oversize_errors,
            DecodeError::TooShort { .. } | DecodeError::BadLength { .. } => &mut self.length_errors,
            DecodeError::Crc { .. } => &mut self.crc_errors,
            DecodeError::BadVersion { .. } => &mut self.bad_version,
            DecodeError::UnknownType { .. } => &mut self.unknown_type,
            DecodeError::InvalidField { .. } => &mut self.invalid_field,
        };
        *counter += 1;
    }
}

/// Streaming decoder: feed it the received bytes in chunks of any size; it yields each frame
/// as its closing delimiter arrives.
///
/// It holds one fixed buffer of [`MAX_ENCODED_LEN`] bytes, never allocates and never panics.
/// A corrupt frame is counted in [`DecoderStats`], reported as an `Err`, and dropped; decoding
/// resumes at the next delimiter, so the frame after line noise is not lost (every frame is
/// preceded by its own delimiter). The start of the stream counts as a delimiter.
#[derive(Debug, Clone)]
pub struct Decoder {
    buf: [u8; MAX_ENCODED_LEN],
    len: usize,
    overflow: bool,
    accept: Option<Direction>,
    stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// A decoder that accepts frames of every message type (both directions).
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_ENCODED_LEN],
            len: 0,
            overflow: false,
            accept: None,
            stats: DecoderStats {
                bytes: 0,
                frames: 0,
                cobs_errors: 0,
                oversize_errors: 0,
                length_errors: 0,
                crc_errors: 0,
                bad_version: 0,
                unknown_type: 0,
                invalid_field: 0,
            },
        }
    }

    /// A decoder that accepts only messages travelling `direction`, e.g.
    /// [`Direction::McuToHost`] on the host; the others count as unknown types (so a looped-back
    /// command is never mistaken for MCU data).
    pub const fn accepting(direction: Direction) -> Self {
        let mut d = Self::new();
        d.accept = Some(direction);
        d
    }

    /// Feeds one byte; returns the outcome when it closes a non-empty frame.
    pub fn feed(&mut self, byte: u8) -> Option<Result<Frame, DecodeError>> {
        self.stats.bytes += 1;
        if byte != DELIMITER {
            if !self.overflow {
                match self.buf.get_mut(self.len) {
                    Some(slot) => {
                        *slot = byte;
                        self.len += 1;
                    }
                    None => self.overflow = true,
                }
            }
            return None;
        }
        let len = core::mem::replace(&mut self.len, 0);
        let result = if core::mem::replace(&mut self.overflow, false) {
            Err(DecodeError::Oversize)
        } else if len == 0 {
            return None;
        } else {
            self.decode(len)
        };
        match &result {
            Ok(_) => self.stats.frames += 1,
            Err(e) => self.stats.count(e),
        }
        Some(result)
    }

    /// Feeds a chunk of bytes, calling `on_frame` with the outcome of every non-empty frame it
    /// closes, in order. Errors are already counted in [`stats`](Self::stats) when reported.
    pub fn push(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Result<Frame, DecodeError>)) {
        for &b in bytes {
            if let Some(result) = self.feed(b) {
                on_frame(result);
            }
        }
    }

    /// The counters.
    pub fn stats(&self) -> &DecoderStats {
        &self.stats
    }

    /// Zeroes the counters (e.g. after the MCU's hello, to forget the boot noise).
    pub fn reset_stats(&mut self) {
        self.stats = DecoderStats::default();
    }

    /// Drops a partly received frame without counting it (e.g. after reopening the port).
    pub fn clear(&mut self) {
        self.len = 0;
        self.overflow = false;
    }

    /// Whether bytes of an unfinished frame are buffered.
    pub fn in_frame(&self) -> bool {
        self.len > 0 || self.overflow
    }

    fn decode(&self, len: usize) -> Result<Frame, DecodeError> {
        let encoded = self.buf.get(..len).unwrap_or_default();
        let mut raw = [0u8; MAX_RAW_FRAME_LEN];
        let raw_len = cobs::decode(encoded, &mut raw).map_err(|_| DecodeError::Cobs)?;
        let frame = decode_raw(raw.get(..raw_len).unwrap_or_default())?;
        match self.accept {
            Some(dir) if frame.msg_type().direction() != dir => Err(DecodeError::UnknownType {
                msg_type: frame.msg_type().code(),
                seq: frame.seq,
            }),
            _ => Ok(frame),
        }
    }
}
