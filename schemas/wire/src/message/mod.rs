//! Message types: type codes, payload structs and their fixed-length payload codecs.
//!
//! Type codes 0x01–0x7F travel MCU → host, 0x81–0xFF host → MCU; 0x00 and 0x80 are never used.

mod host;
mod mcu;
mod probe;

pub use host::{
    EncoderConfigure, Heartbeat, HelloRequest, I2cRead, I2cWrite, ImuStreamStart, ImuStreamStop,
    MotorCommand, MotorMode, MotorSet, SonarConfigure, StatusConfigure,
};
pub use mcu::{
    EncoderCounts, HeartbeatReply, Hello, I2cReadReply, I2cStatus, I2cWriteReply, ImuBurst, Nack,
    NackCode, SonarEcho, SonarStatus, Status,
};
pub use probe::{
    AnalogConfigure, AnalogSample, I2cRawOp, I2cRawRead, I2cRawResult, I2cRawStatus, I2cRawWrite,
};

use crate::bytes::{Reader, Writer};
use crate::{CRC_LEN, FRAME_OVERHEAD, HEADER_LEN};

/// A fixed-length payload: its length and how its fields map to bytes.
pub(crate) trait Payload: Sized {
    /// Payload length in bytes.
    const LEN: usize;
    /// Writes the fields, little-endian, in wire order.
    fn write(&self, w: &mut Writer<'_>);
    /// Reads the fields; `Err(field name)` for a value the field cannot take (enum codes).
    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str>;
    /// Checks cross-field rules (length fields, must-be-zero bytes); `Err(field name)`.
    fn check(&self) -> Result<(), &'static str> {
        Ok(())
    }
}

/// Declares a `u8`-coded enum with `from_code` / `code`.
macro_rules! wire_enum {
    (
        $(#[$doc:meta])*
        $name:ident {
            $( $(#[$vdoc:meta])* $variant:ident = $code:literal, )*
        }
    ) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u8)]
        pub enum $name {
            $( $(#[$vdoc])* $variant = $code, )*
        }

        impl $name {
            /// Every value, in code order.
            pub const ALL: &'static [Self] = &[$(Self::$variant),*];

            /// The value for a wire code, `None` for codes this protocol version does not define.
            pub const fn from_code(code: u8) -> Option<Self> {
                match code {
                    $( $code => Some(Self::$variant), )*
                    _ => None,
                }
            }

            /// The wire code.
            pub const fn code(self) -> u8 {
                self as u8
            }
        }
    };
}
pub(crate) use wire_enum;

/// Which way a message travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// From the MCU to the host (type codes 0x01–0x7F).
    McuToHost,
    /// From the host to the MCU (type codes 0x81–0xFF).
    HostToMcu,
}

macro_rules! messages {
    ( $( $(#[$doc:meta])* $name:ident = $code:literal; )* ) => {
        /// The message type code, byte 1 of the frame header.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(u8)]
        pub enum MessageType {
            $( $(#[$doc])* $name = $code, )*
        }

        impl MessageType {
            /// Every message type, in code order.
            pub const ALL: &'static [MessageType] = &[$(MessageType::$name),*];

            /// The type for a wire code, `None` for codes this protocol version does not define.
            pub const fn from_code(code: u8) -> Option<Self> {
                match code {
                    $( $code => Some(Self::$name), )*
                    _ => None,
                }
            }

            /// Fixed payload length of this type in bytes.
            pub const fn payload_len(self) -> usize {
                match self {
                    $( Self::$name => <$name as Payload>::LEN, )*
                }
            }

            /// The message's name as in `PROTOCOL.md`.
            pub const fn name(self) -> &'static str {
                match self {
                    $( Self::$name => stringify!($name), )*
                }
            }
        }

        /// One message: a variant per message type, each holding its payload.
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum Message {
            $( $(#[$doc])* $name($name), )*
        }

        impl Message {
            /// This message's type code.
            pub const fn msg_type(&self) -> MessageType {
                match self {
                    $( Self::$name(_) => MessageType::$name, )*
                }
            }

            pub(crate) fn write_payload(&self, w: &mut Writer<'_>) {
                match self {
                    $( Self::$name(p) => p.write(w), )*
                }
            }

            pub(crate) fn check(&self) -> Result<(), &'static str> {
                match self {
                    $( Self::$name(p) => p.check(), )*
                }
            }

            pub(crate) fn read_payload(
                ty: MessageType,
                payload: &[u8],
            ) -> Result<Self, &'static str> {
                let mut r = Reader::new(payload);
                let msg = match ty {
                    $( MessageType::$name => Self::$name(<$name as Payload>::read(&mut r)?), )*
                };
                msg.check()?;
                Ok(msg)
            }
        }

        $(
            impl From<$name> for Message {
                fn from(payload: $name) -> Self {
                    Self::$name(payload)
                }
            }
        )*
    };
}

messages! {
    /// 0x01, MCU → host: firmware identity and boot counter, after reset and on request.
    Hello = 0x01;
    /// 0x02, MCU → host: answer to a [`Heartbeat`], for clock synchronisation.
    HeartbeatReply = 0x02;
    /// 0x03, MCU → host: periodic health report (battery, currents, faults).
    Status = 0x03;
    /// 0x04, MCU → host: a received frame was rejected (error / NACK).
    Nack = 0x04;
    /// 0x05, MCU → host: result of an [`I2cRead`].
    I2cReadReply = 0x05;
    /// 0x06, MCU → host: result of an [`I2cWrite`].
    I2cWriteReply = 0x06;
    /// 0x07, MCU → host: one streamed IMU data burst.
    ImuBurst = 0x07;
    /// 0x08, MCU → host: one HC-SR04 measurement.
    SonarEcho = 0x08;
    /// 0x09, MCU → host: cumulative wheel-encoder counts.
    EncoderCounts = 0x09;
    /// 0x0A, MCU → host: result of an [`I2cRawWrite`] or [`I2cRawRead`] (version 3).
    I2cRawResult = 0x0A;
    /// 0x0B, MCU → host: one sample of the analog (line-pressure) stream (version 3).
    AnalogSample = 0x0B;
    /// 0x81, host → MCU: asks the MCU to send a [`Hello`].
    HelloRequest = 0x81;
    /// 0x82, host → MCU: clock-sync probe, answered by a [`HeartbeatReply`].
    Heartbeat = 0x82;
    /// 0x83, host → MCU: write bytes to an I²C device register.
    I2cWrite = 0x83;
    /// 0x84, host → MCU: read bytes from an I²C device register.
    I2cRead = 0x84;
    /// 0x85, host → MCU: start streaming periodic IMU bursts.
    ImuStreamStart = 0x85;
    /// 0x86, host → MCU: stop the IMU stream.
    ImuStreamStop = 0x86;
    /// 0x87, host → MCU: configure the HC-SR04 rangefinder.
    SonarConfigure = 0x87;
    /// 0x88, host → MCU: set the encoder report period.
    EncoderConfigure = 0x88;
    /// 0x89, host → MCU: set the status report period.
    StatusConfigure = 0x89;
    /// 0x8A, host → MCU: motor outputs; also the motor keep-alive.
    MotorSet = 0x8A;
    /// 0x8B, host → MCU: plain I²C write of up to 32 bytes, no register byte (version 3).
    I2cRawWrite = 0x8B;
    /// 0x8C, host → MCU: plain I²C read of up to 32 bytes, no write phase (version 3).
    I2cRawRead = 0x8C;
    /// 0x8D, host → MCU: start, restart or stop the analog sample stream (version 3).
    AnalogConfigure = 0x8D;
}

impl MessageType {
    /// The wire code.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// Which way this message travels (bit 7 of the code).
    pub const fn direction(self) -> Direction {
        if self.code() & 0x80 == 0 {
            Direction::McuToHost
        } else {
            Direction::HostToMcu
        }
    }

    /// Raw frame length of this type (header + payload + CRC, before COBS), in bytes.
    pub const fn raw_len(self) -> usize {
        HEADER_LEN + self.payload_len() + CRC_LEN
    }

    /// Length of this type's frame on the wire, COBS byte and both delimiters included.
    pub const fn wire_len(self) -> usize {
        self.payload_len() + FRAME_OVERHEAD
    }
}

impl MessageType {
    /// Payload offset of the field a decoder names when it rejects a frame of this type as
    /// holding an invalid value (the names [`DecodeError::InvalidField`](crate::DecodeError)
    /// carries); `None` for a name this type never reports. The MCU sends it as the `detail` of
    /// a `Nack` `InvalidField` (PROTOCOL.md section 5).
    pub fn field_offset(self, field: &str) -> Option<u8> {
        let offset = match (self, field) {
            (Self::Status, "status_flags") => 2,
            (Self::Status, "motor_current_ma[0]") => 3,
            (Self::Status, "motor_current_ma[1]") => 5,
            (Self::Status, "motor_current_ma[2]") => 7,
            (Self::Nack, "code") => 3,
            (Self::I2cReadReply, "status") => 1,
            (Self::I2cReadReply, "len") => 2,
            (Self::I2cWriteReply, "status") => 1,
            (Self::SonarEcho, "status") => 8,
            (Self::I2cWrite, "len") => 3,
            (Self::I2cRead, "count") => 3,
            (Self::ImuStreamStart, "len") => 2,
            (Self::SonarConfigure, "enabled") => 0,
            (Self::MotorSet, "motor[0].mode") => 0,
            (Self::MotorSet, "motor[1].mode") => 3,
            (Self::MotorSet, "motor[2].mode") => 6,
            (Self::I2cRawResult, "op") => 1,
            (Self::I2cRawResult, "status") => 2,
            (Self::I2cRawResult, "len") => 3,
            (Self::AnalogSample, "counts") => 3,
            (Self::I2cRawWrite, "len") => 2,
            (Self::I2cRawRead, "count") => 2,
            _ => return None,
        };
        Some(offset)
    }
}

impl Message {
    /// Fixed payload length of this message in bytes.
    pub const fn payload_len(&self) -> usize {
        self.msg_type().payload_len()
    }
}

/// Largest payload length over all message types.
pub(crate) const fn max_payload_len() -> usize {
    let mut max = 0;
    let mut i = 0;
    while i < MessageType::ALL.len() {
        let len = MessageType::ALL[i].payload_len();
        if len > max {
            max = len;
        }
        i += 1;
    }
    max
}

/// Reads a 0/1 byte as a `bool`; other values are invalid.
pub(crate) fn read_bool(r: &mut Reader<'_>, field: &'static str) -> Result<bool, &'static str> {
    match r.u8() {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(field),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_unique_and_in_range() {
        for (i, a) in MessageType::ALL.iter().enumerate() {
            assert_eq!(MessageType::from_code(a.code()), Some(*a));
            assert_ne!(a.code() & 0x7F, 0, "{a:?} uses a reserved code");
            for b in &MessageType::ALL[i + 1..] {
                assert_ne!(a.code(), b.code());
            }
        }
        assert_eq!(MessageType::from_code(0x00), None);
        assert_eq!(MessageType::from_code(0x80), None);
        assert_eq!(MessageType::Hello.direction(), Direction::McuToHost);
        assert_eq!(MessageType::MotorSet.direction(), Direction::HostToMcu);
    }
}
