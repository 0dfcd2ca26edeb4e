//! `pipebot-wire`: the host ⇄ MCU wire protocol of pipebot and its codec.
//!
//! The companion computer talks to the Arduino Mega 2560 over USB serial in small binary frames.
//! The normative description, written so that the C firmware can be implemented from it alone,
//! is `schemas/PROTOCOL.md`; this crate is its Rust implementation, and the spec's test vectors
//! are checked against it by the crate's tests.
//!
//! On the wire every frame is
//!
//! ```text
//! 0x00 | COBS( version u8 | type u8 | seq u16 | time_us u32 | payload | CRC-32C u32 ) | 0x00
//! ```
//!
//! little-endian, with a fixed payload length per message type.
//!
//! * [`Message`] has one variant per message type, each holding a payload struct with typed
//!   fields; [`MessageType`] lists the type codes.
//! * [`Frame`] is a header plus a message; [`encode`] writes one frame (delimiters included) into
//!   a caller's buffer and [`encode_to_buf`] into a [`FrameBuf`]; neither allocates.
//! * [`Decoder`] is the streaming receiver: feed it arbitrary chunks, it yields frames, counts and
//!   drops corrupt ones in [`DecoderStats`], and resynchronises at the next delimiter. It never
//!   allocates and never panics.
//! * [`McuClock`] extends the 32-bit µs time stamps (which wrap after 71.6 min) to 64 bits.
//!
//! ```
//! use pipebot_wire::{Decoder, Frame, Message, MotorCommand, MotorMode, MotorSet, encode_to_buf};
//!
//! let frame = Frame::new(
//!     7,
//!     0,
//!     Message::MotorSet(MotorSet {
//!         motors: [MotorCommand { mode: MotorMode::Drive, duty: 16_000 }; 3],
//!     }),
//! );
//! let wire = encode_to_buf(&frame).unwrap();
//! let mut decoder = Decoder::new();
//! let mut got = None;
//! decoder.push(&wire, |result| got = Some(result));
//! assert_eq!(got, Some(Ok(frame)));
//! ```
#![no_std]
#![forbid(unsafe_code)]

mod bytes;
mod clock;
mod cobs;
mod crc;
mod decoder;
mod device;
mod error;
mod flags;
mod framing;
mod message;

pub use clock::McuClock;
pub use crc::{CRC32C, CRC32C_CHECK, crc32c};
pub use decoder::{Decoder, DecoderStats};
pub use device::{FixedOffset, Outbox, TimeBase};
pub use error::{DecodeError, EncodeError};
pub use flags::{Capabilities, Faults, ResetCause};
pub use framing::{Frame, FrameBuf, decode_raw, encode, encode_raw, encode_to_buf};
pub use message::{
    AnalogConfigure, AnalogSample, Direction, EncoderConfigure, EncoderCounts, Heartbeat,
    HeartbeatReply, Hello, HelloRequest, I2cRawOp, I2cRawRead, I2cRawResult, I2cRawStatus,
    I2cRawWrite, I2cRead, I2cReadReply, I2cStatus, I2cWrite, I2cWriteReply, ImuBurst,
    ImuStreamStart, ImuStreamStop, Message, MessageType, MotorCommand, MotorMode, MotorSet, Nack,
    NackCode, SonarConfigure, SonarEcho, SonarStatus, Status, StatusConfigure,
};

/// Version of the protocol described in `PROTOCOL.md`, sent in every frame header (byte 0).
///
/// Receivers drop frames of any other version (counted as [`DecoderStats::bad_version`]).
pub const PROTOCOL_VERSION: u8 = 3;

/// Default line rate in baud (8N1). Exact on the Mega's 16 MHz clock (UBRR = 1 with U2X), and
/// about 100 bytes per millisecond; 115 200 baud could not carry the IMU at 200 Hz plus the
/// encoder reports.
pub const DEFAULT_BAUD: u32 = 1_000_000;

/// The frame delimiter, sent before and after every COBS-encoded frame.
pub const DELIMITER: u8 = 0x00;

/// Length of the frame header in bytes: version u8, type u8, seq u16, time_us u32.
pub const HEADER_LEN: usize = 8;

/// Length of the CRC-32C trailer in bytes.
pub const CRC_LEN: usize = 4;

/// Largest payload of any message type, in bytes ([`I2cRawResult`]: 4 bytes of header fields
/// and 32 of data; version 2's largest was [`EncoderCounts`], 24).
pub const MAX_PAYLOAD_LEN: usize = 36;

/// Largest raw frame (header + payload + CRC, before COBS), in bytes.
pub const MAX_RAW_FRAME_LEN: usize = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN;

/// Largest COBS-encoded frame without its delimiters, in bytes. Raw frames are shorter than 254
/// bytes, so COBS adds exactly one byte. A receiver that collects more non-zero bytes than this
/// before a delimiter drops them as oversize.
pub const MAX_ENCODED_LEN: usize = MAX_RAW_FRAME_LEN + 1;

/// Largest frame on the wire, both delimiters included, in bytes: the buffer size [`encode`]
/// needs for any frame.
pub const MAX_FRAME_LEN: usize = MAX_ENCODED_LEN + 2;

/// Bytes a frame takes on the wire beyond its payload: header, CRC, one COBS code byte and two
/// delimiters.
pub const FRAME_OVERHEAD: usize = HEADER_LEN + CRC_LEN + 1 + 2;

/// The MCU brakes all motors by itself when no valid [`MotorSet`] arrived for this long, in
/// milliseconds.
pub const MOTOR_TIMEOUT_MS: u32 = 250;

/// First register of the BMI160 data burst (GYR_X low byte).
pub const BMI160_BURST_START: u8 = 0x0C;

/// Length of the BMI160 data burst in bytes: gyro, accel, sensortime and status (0x0C–0x1B).
pub const BMI160_BURST_LEN: usize = 16;

/// Most data bytes one [`I2cWrite`] or [`I2cRead`] transfers.
pub const I2C_MAX_LEN: usize = 16;

/// Most data bytes one [`I2cRawWrite`] or [`I2cRawRead`] transfers (version 3): the EZO
/// circuits' longest reply, and the Arduino `Wire` buffer the vendor library sizes to.
pub const I2C_RAW_MAX_LEN: usize = 32;

/// Largest count of the Mega's 10-bit ADC ([`AnalogSample::counts`]).
pub const ADC_MAX_COUNTS: u16 = 1023;

/// Highest ADC channel an [`AnalogConfigure`] may name: the Mega's A15.
pub const ANALOG_MAX_CHANNEL: u8 = 15;

/// Shortest analog sample period in milliseconds (100 Hz; 2.4 kB/s on the line).
pub const ANALOG_MIN_PERIOD_MS: u16 = 10;

/// Shortest HC-SR04 trigger period in milliseconds (the sensor needs ≥ 60 ms per measurement).
pub const SONAR_MIN_PERIOD_MS: u16 = 60;

/// Default HC-SR04 echo timeout in microseconds (the sensor's own no-echo pulse is about 38 ms).
pub const SONAR_DEFAULT_ECHO_TIMEOUT_US: u32 = 38_000;

/// Full-scale motor duty: `duty = ±32767` is 100 % PWM (see [`MotorCommand::duty`]).
pub const MOTOR_DUTY_FULL_SCALE: i16 = i16::MAX;

const _: () = assert!(message::max_payload_len() == MAX_PAYLOAD_LEN);
const _: () = assert!(
    MAX_RAW_FRAME_LEN < 254,
    "COBS overhead would exceed one byte"
);
