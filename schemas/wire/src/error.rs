//! Encode and decode errors.

use core::fmt;

use crate::message::{MessageType, Nack, NackCode};

/// Why a frame could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodeError {
    /// The output buffer is shorter than the frame (see [`MessageType::wire_len`]).
    BufferTooSmall {
        /// Bytes the frame needs.
        needed: usize,
        /// Bytes the buffer has.
        available: usize,
    },
    /// A field holds a value the protocol cannot carry (e.g. a `len` above 16); the frame
    /// would be rejected by the receiver.
    InvalidField {
        /// Type of the message.
        msg_type: MessageType,
        /// Name of the field.
        field: &'static str,
    },
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BufferTooSmall { needed, available } => {
                write!(f, "frame needs {needed} bytes, buffer has {available}")
            }
            Self::InvalidField { msg_type, field } => {
                write!(
                    f,
                    "{} field `{field}` holds an invalid value",
                    msg_type.name()
                )
            }
        }
    }
}

impl core::error::Error for EncodeError {}

/// Why a received frame was dropped. Each variant is counted in one
/// [`DecoderStats`](crate::DecoderStats) field, named in its doc.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The bytes between two delimiters are not valid COBS (`cobs_errors`).
    Cobs,
    /// More than [`MAX_ENCODED_LEN`](crate::MAX_ENCODED_LEN) bytes arrived without a delimiter;
    /// they were dropped up to the next delimiter (`oversize_errors`).
    Oversize,
    /// The decoded frame is shorter than header + CRC (`length_errors`).
    TooShort {
        /// Decoded length in bytes.
        len: usize,
        /// Decoded byte 1 (the type byte) as received, 0 if the frame has fewer than 2 bytes;
        /// untrustworthy (no CRC covers it).
        msg_type: u8,
        /// Decoded bytes 2–3 (the sequence number) as received, 0 if the frame has fewer than
        /// 4 bytes; untrustworthy.
        seq: u16,
    },
    /// The CRC-32C does not match (`crc_errors`). Header fields are as received, untrustworthy.
    Crc {
        /// CRC carried by the frame.
        received: u32,
        /// CRC computed over header and payload.
        computed: u32,
        /// Type byte as received.
        msg_type: u8,
        /// Sequence number as received.
        seq: u16,
    },
    /// The header's version is not [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION)
    /// (`bad_version`). The CRC was valid, so the peer speaks another version.
    BadVersion {
        /// The version the frame carries.
        version: u8,
        /// Its type byte.
        msg_type: u8,
        /// Its sequence number.
        seq: u16,
    },
    /// The type code is not defined, or not accepted by this decoder's direction filter
    /// (`unknown_type`). Harmless: the following frames decode normally.
    UnknownType {
        /// The type byte.
        msg_type: u8,
        /// Its sequence number.
        seq: u16,
    },
    /// The payload length is wrong for the type (`length_errors`), even though the CRC matched.
    BadLength {
        /// The message type.
        msg_type: MessageType,
        /// Its sequence number.
        seq: u16,
        /// Payload length of this type.
        expected: usize,
        /// Payload length received.
        actual: usize,
    },
    /// A field holds a value it cannot take, e.g. an undefined enum code (`invalid_field`).
    InvalidField {
        /// The message type.
        msg_type: MessageType,
        /// Its sequence number.
        seq: u16,
        /// Name of the field.
        field: &'static str,
        /// Payload offset of the field (its first byte).
        offset: u8,
    },
}

impl DecodeError {
    /// The [`Nack`] a receiver (the MCU, or the virtual MCU) answers this error with
    /// (PROTOCOL.md section 5: the reference is taken from the COBS-decoded frame).
    pub fn to_nack(&self) -> Nack {
        let (ref_type, ref_seq, code, detail) = match *self {
            Self::Cobs | Self::Oversize => (0, 0, NackCode::BadFraming, 0),
            Self::TooShort { msg_type, seq, .. } => (msg_type, seq, NackCode::BadLength, 0),
            Self::Crc { msg_type, seq, .. } => (msg_type, seq, NackCode::BadCrc, 0),
            Self::BadVersion {
                version,
                msg_type,
                seq,
            } => (msg_type, seq, NackCode::BadVersion, version),
            Self::UnknownType { msg_type, seq } => (msg_type, seq, NackCode::UnknownType, 0),
            Self::BadLength { msg_type, seq, .. } => (msg_type.code(), seq, NackCode::BadLength, 0),
            Self::InvalidField {
                msg_type,
                seq,
                offset,
                ..
            } => (msg_type.code(), seq, NackCode::InvalidField, offset),
        };
        Nack {
            ref_type,
            ref_seq,
            code,
            detail,
        }
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cobs => write!(f, "malformed COBS"),
            Self::Oversize => write!(f, "oversize frame"),
            Self::TooShort { len, .. } => {
                write!(f, "frame of {len} bytes is shorter than header+CRC")
            }
            Self::Crc {
                received, computed, ..
            } => write!(
                f,
                "CRC mismatch: frame has {received:#010x}, computed {computed:#010x}"
            ),
            Self::BadVersion { version, .. } => write!(
                f,
                "protocol version {version}, expected {}",
                crate::PROTOCOL_VERSION
            ),
            Self::UnknownType { msg_type, seq } => {
                write!(f, "unknown message type {msg_type:#04x} (seq {seq})")
            }
            Self::BadLength {
                msg_type,
                seq,
                expected,
                actual,
            } => write!(
                f,
                "{} (seq {seq}) payload is {actual} bytes, expected {expected}",
                msg_type.name()
            ),
            Self::InvalidField {
                msg_type,
                seq,
                field,
                offset,
            } => write!(
                f,
                "{} (seq {seq}) field `{field}` (payload offset {offset}) holds an invalid value",
                msg_type.name()
            ),
        }
    }
}

impl core::error::Error for DecodeError {}
