//! Payloads sent by the MCU to the host (type codes 0x01–0x7F).
//!
//! Offsets in the docs are within the payload (the payload starts at frame byte 8); all
//! multi-byte fields are little-endian.

use super::{Payload, wire_enum};
use crate::bytes::{Reader, Writer};
use crate::flags::{Capabilities, Faults, ResetCause};
use crate::{BMI160_BURST_LEN, I2C_MAX_LEN};

/// Hello (0x01, 16 bytes): sent by the MCU after every reset (once its UART is up) and in
/// answer to a [`HelloRequest`](crate::HelloRequest). The host waits for it before configuring
/// and treats a changed `boot_count` as an MCU reset.
///
/// Header `time_us`: MCU time when the frame was assembled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Hello {
    /// Offset 0, u8: protocol version the firmware speaks (equals the header's version byte).
    pub protocol_version: u8,
    /// Offset 1, 8 bytes: firmware name and version in printable ASCII, NUL-padded at the end
    /// (e.g. `*b"pbm-1.0\0"`).
    pub firmware_id: [u8; 8],
    /// Offset 9, u32: boot counter kept in EEPROM, incremented at every reset before the first
    /// Hello (0 if [`Capabilities::PERSISTENT_BOOT_COUNT`] is not set).
    pub boot_count: u32,
    /// Offset 13, u16: capability flags.
    pub capabilities: Capabilities,
    /// Offset 15, u8: cause of the last reset (`MCUSR` copy).
    pub reset_cause: ResetCause,
}

impl Hello {
    /// `firmware_id` up to its first NUL byte.
    pub fn firmware_id_bytes(&self) -> &[u8] {
        let end = self.firmware_id.iter().position(|&b| b == 0).unwrap_or(8);
        &self.firmware_id[..end]
    }
}

impl Payload for Hello {
    const LEN: usize = 16;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.protocol_version);
        w.bytes(&self.firmware_id);
        w.u32(self.boot_count);
        w.u16(self.capabilities.0);
        w.u8(self.reset_cause.0);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            protocol_version: r.u8(),
            firmware_id: r.array(),
            boot_count: r.u32(),
            capabilities: Capabilities(r.u16()),
            reset_cause: ResetCause(r.u8()),
        })
    }
}

/// HeartbeatReply (0x02, 20 bytes): the MCU's immediate answer to a
/// [`Heartbeat`](crate::Heartbeat), for NTP-like clock synchronisation.
///
/// Header `time_us`: equals `mcu_tx_time_us`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct HeartbeatReply {
    /// Offset 0, u32: the heartbeat's `id`, echoed.
    pub id: u32,
    /// Offset 4, u64: the heartbeat's `host_time_us`, echoed unchanged.
    pub host_time_us: u64,
    /// Offset 12, u32: MCU time (µs) when the heartbeat's closing delimiter was received.
    pub mcu_rx_time_us: u32,
    /// Offset 16, u32: MCU time (µs) when this reply's first byte was handed to the UART.
    pub mcu_tx_time_us: u32,
}

impl Payload for HeartbeatReply {
    const LEN: usize = 20;

    fn write(&self, w: &mut Writer<'_>) {
        w.u32(self.id);
        w.u64(self.host_time_us);
        w.u32(self.mcu_rx_time_us);
        w.u32(self.mcu_tx_time_us);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            id: r.u32(),
            host_time_us: r.u64(),
            mcu_rx_time_us: r.u32(),
            mcu_tx_time_us: r.u32(),
        })
    }
}

/// Status (0x03, 19 bytes): periodic health report, every
/// [`StatusConfigure::period_ms`](crate::StatusConfigure) (default 100 ms).
///
/// Header `time_us`: MCU time when the battery voltage was sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Status {
    /// Offset 0, u16: battery voltage in millivolts.
    pub battery_mv: u16,
    /// Offset 2, u8 (bit 0 of the status-flags byte, bits 1–7 must be 0) and offsets 3, 5, 7,
    /// three u16: motor currents in milliamperes, motor 0..2. `None` when the L298N sense pins are
    /// not wired (flag bit 0 clear); the three fields must then be 0.
    pub motor_current_ma: Option<[u16; 3]>,
    /// Offset 9, u16: fault flags.
    pub faults: Faults,
    /// Offset 11, u32: frames the MCU received and rejected since boot (bad COBS, oversize,
    /// length, CRC, version, type or argument), wrapping.
    pub rx_frame_errors: u32,
    /// Offset 15, u32: frames the MCU dropped since boot because its transmit buffer was full
    /// (each also a sequence gap on the host), wrapping (protocol version 2).
    pub tx_frames_dropped: u32,
}

impl Status {
    /// Bit 0 of the status-flags byte (offset 2): motor currents are present.
    pub const FLAG_CURRENT_VALID: u8 = 1 << 0;
}

impl Payload for Status {
    const LEN: usize = 19;

    fn write(&self, w: &mut Writer<'_>) {
        w.u16(self.battery_mv);
        let (flags, currents) = match self.motor_current_ma {
            Some(c) => (Self::FLAG_CURRENT_VALID, c),
            None => (0, [0; 3]),
        };
        w.u8(flags);
        for c in currents {
            w.u16(c);
        }
        w.u16(self.faults.0);
        w.u32(self.rx_frame_errors);
        w.u32(self.tx_frames_dropped);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        let battery_mv = r.u16();
        let flags = r.u8();
        if flags & !Self::FLAG_CURRENT_VALID != 0 {
            return Err("status_flags");
        }
        let currents = [r.u16(), r.u16(), r.u16()];
        let motor_current_ma = if flags & Self::FLAG_CURRENT_VALID != 0 {
            Some(currents)
        } else {
            const NAME: [&str; 3] = [
                "motor_current_ma[0]",
                "motor_current_ma[1]",
                "motor_current_ma[2]",
            ];
            if let Some(i) = currents.iter().position(|&c| c != 0) {
                return Err(NAME[i]);
            }
            None
        };
        Ok(Self {
            battery_mv,
            motor_current_ma,
            faults: Faults(r.u16()),
            rx_frame_errors: r.u32(),
            tx_frames_dropped: r.u32(),
        })
    }
}

wire_enum! {
    /// Why a frame was rejected, in [`Nack::code`].
    NackCode {
        /// 1: the type code is not defined (or not one the receiver accepts).
        UnknownType = 1,
        /// 2: the frame is too short, or its payload length is wrong for its type.
        BadLength = 2,
        /// 3: the CRC did not match (`ref_type`/`ref_seq` are as received and untrustworthy).
        BadCrc = 3,
        /// 4: a field is out of range (`detail` = payload offset of the field).
        BadArgument = 4,
        /// 5: the request cannot be served now (e.g. an I²C request is still pending).
        Busy = 5,
        /// 6: the header's protocol version is not the receiver's.
        BadVersion = 6,
        /// 7: the COBS block structure is malformed, or the frame is oversize.
        BadFraming = 7,
        /// 8: a field holds a value it can never take (an undefined enum code, a `len`/`count`
        /// above 16, a 0/1 byte other than 0 or 1); `detail` = payload offset of the field
        /// (protocol version 2).
        InvalidField = 8,
    }
}

/// Nack (0x04, 5 bytes): the MCU rejected a received frame. Sent at most once per 10 ms for
/// frames whose CRC failed or that could not be decoded; always for a frame with a valid CRC
/// that is rejected.
///
/// Header `time_us`: MCU time when the offending frame was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Nack {
    /// Offset 0, u8: type code of the offending frame (0 if unknown).
    pub ref_type: u8,
    /// Offset 1, u16: sequence number of the offending frame (0 if unknown).
    pub ref_seq: u16,
    /// Offset 3, u8: why it was rejected.
    pub code: NackCode,
    /// Offset 4, u8: code-specific detail: payload offset of the bad field for
    /// [`NackCode::BadArgument`] and [`NackCode::InvalidField`] (never unknown), the received
    /// version for [`NackCode::BadVersion`], else 0.
    pub detail: u8,
}

impl Payload for Nack {
    const LEN: usize = 5;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.ref_type);
        w.u16(self.ref_seq);
        w.u8(self.code.code());
        w.u8(self.detail);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            ref_type: r.u8(),
            ref_seq: r.u16(),
            code: NackCode::from_code(r.u8()).ok_or("code")?,
            detail: r.u8(),
        })
    }
}

wire_enum! {
    /// Outcome of an I²C transaction.
    I2cStatus {
        /// 0: success.
        Ok = 0,
        /// 1: the device did not acknowledge its address (absent or wrong address).
        AddressNack = 1,
        /// 2: the device did not acknowledge a data byte.
        DataNack = 2,
        /// 3: the bus transaction did not finish in time (SCL held low, lost arbitration...).
        Timeout = 3,
        /// 4: any other bus error.
        BusError = 4,
    }
}

/// I2cReadReply (0x05, 19 bytes): result of an [`I2cRead`](crate::I2cRead).
///
/// Header `time_us`: MCU time when the read transaction started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct I2cReadReply {
    /// Offset 0, u8: the request's tag, echoed.
    pub tag: u8,
    /// Offset 1, u8: outcome.
    pub status: I2cStatus,
    /// Offset 2, u8: number of valid bytes in `data` (≤ 16; 0 unless `status` is `Ok`).
    pub len: u8,
    /// Offset 3, 16 bytes: the bytes read, from the requested register on; bytes past `len`
    /// are 0.
    pub data: [u8; I2C_MAX_LEN],
}

impl I2cReadReply {
    /// The valid bytes, `data[..len]`.
    pub fn bytes(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(I2C_MAX_LEN)]
    }
}

impl Payload for I2cReadReply {
    const LEN: usize = 19;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.tag);
        w.u8(self.status.code());
        w.u8(self.len);
        w.bytes(&self.data);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            tag: r.u8(),
            status: I2cStatus::from_code(r.u8()).ok_or("status")?,
            len: r.u8(),
            data: r.array(),
        })
    }

    fn check(&self) -> Result<(), &'static str> {
        if usize::from(self.len) > I2C_MAX_LEN {
            return Err("len");
        }
        Ok(())
    }
}

/// I2cWriteReply (0x06, 2 bytes): result of an [`I2cWrite`](crate::I2cWrite).
///
/// Header `time_us`: MCU time when the write transaction started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct I2cWriteReply {
    /// Offset 0, u8: the request's tag, echoed.
    pub tag: u8,
    /// Offset 1, u8: outcome.
    pub status: I2cStatus,
}

impl Payload for I2cWriteReply {
    const LEN: usize = 2;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.tag);
        w.u8(self.status.code());
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            tag: r.u8(),
            status: I2cStatus::from_code(r.u8()).ok_or("status")?,
        })
    }
}

/// ImuBurst (0x07, 20 bytes): one streamed burst read, every
/// [`ImuStreamStart::period_us`](crate::ImuStreamStart).
///
/// Header `time_us`: MCU time immediately before the I²C burst read started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ImuBurst {
    /// Offset 0, u16: index of this burst's read slot since `ImuStreamStart` (first slot 0),
    /// wrapping. A gap with unchanged `missed` means frames were lost on the link.
    pub index: u16,
    /// Offset 2, u16: read slots since `ImuStreamStart` that the MCU could not deliver (I²C
    /// failure, or the previous burst still waiting to be sent), wrapping.
    pub missed: u16,
    /// Offset 4, 16 bytes: the raw bytes read from the configured start register (BMI160:
    /// 0x0C–0x1B, gyro xyz, accel xyz as i16 LE, sensortime u24 LE, status); bytes past the
    /// configured length are 0.
    pub data: [u8; BMI160_BURST_LEN],
}

impl Payload for ImuBurst {
    const LEN: usize = 20;

    fn write(&self, w: &mut Writer<'_>) {
        w.u16(self.index);
        w.u16(self.missed);
        w.bytes(&self.data);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            index: r.u16(),
            missed: r.u16(),
            data: r.array(),
        })
    }
}

wire_enum! {
    /// Outcome of one HC-SR04 measurement.
    SonarStatus {
        /// 0: an echo was measured.
        Ok = 0,
        /// 1: no echo before the echo timeout (nothing in range).
        NoEcho = 1,
        /// 2: the echo line was still high when the trigger was due; no measurement.
        Stuck = 2,
    }
}

/// SonarEcho (0x08, 9 bytes): one HC-SR04 measurement, every
/// [`SonarConfigure::period_ms`](crate::SonarConfigure) while enabled.
///
/// Header `time_us`: MCU time when the measurement ended (echo fall or timeout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SonarEcho {
    /// Offset 0, u32: MCU time (µs) of the trigger pulse's rising edge.
    pub trigger_time_us: u32,
    /// Offset 4, u32: echo pulse width in µs (distance = c·width/2); 0 unless `status` is `Ok`.
    pub echo_width_us: u32,
    /// Offset 8, u8: outcome.
    pub status: SonarStatus,
}

impl Payload for SonarEcho {
    const LEN: usize = 9;

    fn write(&self, w: &mut Writer<'_>) {
        w.u32(self.trigger_time_us);
        w.u32(self.echo_width_us);
        w.u8(self.status.code());
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            trigger_time_us: r.u32(),
            echo_width_us: r.u32(),
            status: SonarStatus::from_code(r.u8()).ok_or("status")?,
        })
    }
}

/// EncoderCounts (0x09, 24 bytes): cumulative x4 quadrature counts, every
/// [`EncoderConfigure::period_ms`](crate::EncoderConfigure).
///
/// Header `time_us`: MCU time when the counts were latched (all three together).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EncoderCounts {
    /// Offsets 0, 4, 8, three i32: cumulative counts of motors 0..2 since boot, wrapping;
    /// positive = the wheel drives the robot forward.
    pub counts: [i32; 3],
    /// Offsets 12, 16, 20, three u32: MCU time (µs) of each encoder's last counted edge
    /// (0 before its first edge).
    pub last_edge_us: [u32; 3],
}

impl Payload for EncoderCounts {
    const LEN: usize = 24;

    fn write(&self, w: &mut Writer<'_>) {
        for c in self.counts {
            w.i32(c);
        }
        for t in self.last_edge_us {
            w.u32(t);
        }
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            counts: [r.i32(), r.i32(), r.i32()],
            last_edge_us: [r.u32(), r.u32(), r.u32()],
        })
    }
}
