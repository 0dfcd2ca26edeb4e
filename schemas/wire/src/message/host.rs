//! Payloads sent by the host to the MCU (type codes 0x81–0xFF).
//!
//! Offsets in the docs are within the payload (the payload starts at frame byte 8); all
//! multi-byte fields are little-endian. The header `time_us` of a host → MCU frame is the low 32
//! bits of the host's monotonic µs clock, or 0; the MCU does not act on it.
//!
//! The codec rejects only values a field cannot take (undefined enum codes, a `len` beyond the
//! data array, a bool other than 0/1). Operational limits (7-bit address, sonar period ≥ 60 ms,
//! a zero period) are checked by the MCU, which answers a violation with a
//! [`Nack`](crate::Nack) `BadArgument`.

use super::{Payload, read_bool, wire_enum};
use crate::I2C_MAX_LEN;
use crate::bytes::{Reader, Writer};

/// HelloRequest (0x81, 0 bytes): asks the MCU to send a [`Hello`](crate::Hello) now, e.g. for a
/// host that opened the port without resetting the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct HelloRequest;

impl Payload for HelloRequest {
    const LEN: usize = 0;

    fn write(&self, _w: &mut Writer<'_>) {}

    fn read(_r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self)
    }
}

/// Heartbeat (0x82, 12 bytes): clock-sync probe; the MCU answers at once with a
/// [`HeartbeatReply`](crate::HeartbeatReply). It is not a motor keep-alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Heartbeat {
    /// Offset 0, u32: round-trip id chosen by the host (e.g. incrementing), echoed.
    pub id: u32,
    /// Offset 4, u64: host monotonic time (µs) when the frame was handed to the port, echoed.
    pub host_time_us: u64,
}

impl Payload for Heartbeat {
    const LEN: usize = 12;

    fn write(&self, w: &mut Writer<'_>) {
        w.u32(self.id);
        w.u64(self.host_time_us);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            id: r.u32(),
            host_time_us: r.u64(),
        })
    }
}

/// I2cWrite (0x83, 20 bytes): write `len` bytes to consecutive registers of an I²C device,
/// answered by an [`I2cWriteReply`](crate::I2cWriteReply) with the same tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct I2cWrite {
    /// Offset 0, u8: request tag chosen by the host, echoed in the reply.
    pub tag: u8,
    /// Offset 1, u8: 7-bit device address (BMI160: 0x68 or 0x69).
    pub addr: u8,
    /// Offset 2, u8: first register.
    pub reg: u8,
    /// Offset 3, u8: number of bytes to write, 0..=16 (0 writes only the register pointer).
    pub len: u8,
    /// Offset 4, 16 bytes: the bytes; bytes past `len` are sent as 0 and ignored.
    pub data: [u8; I2C_MAX_LEN],
}

impl I2cWrite {
    /// A write of `bytes` (at most 16) to `reg` of device `addr`; `None` if `bytes` is too long.
    pub fn new(tag: u8, addr: u8, reg: u8, bytes: &[u8]) -> Option<Self> {
        let mut data = [0; I2C_MAX_LEN];
        data.get_mut(..bytes.len())?.copy_from_slice(bytes);
        Some(Self {
            tag,
            addr,
            reg,
            len: u8::try_from(bytes.len()).ok()?,
            data,
        })
    }

    /// The bytes to write, `data[..len]`.
    pub fn bytes(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(I2C_MAX_LEN)]
    }
}

impl Payload for I2cWrite {
    const LEN: usize = 20;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.tag);
        w.u8(self.addr);
        w.u8(self.reg);
        w.u8(self.len);
        w.bytes(&self.data);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            tag: r.u8(),
            addr: r.u8(),
            reg: r.u8(),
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

/// I2cRead (0x84, 4 bytes): read `count` bytes from consecutive registers of an I²C device,
/// answered by an [`I2cReadReply`](crate::I2cReadReply) with the same tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct I2cRead {
    /// Offset 0, u8: request tag chosen by the host, echoed in the reply.
    pub tag: u8,
    /// Offset 1, u8: 7-bit device address.
    pub addr: u8,
    /// Offset 2, u8: first register.
    pub reg: u8,
    /// Offset 3, u8: number of bytes to read, 1..=16 (the codec rejects > 16; the MCU answers
    /// 0 with a `BadArgument` Nack).
    pub count: u8,
}

impl Payload for I2cRead {
    const LEN: usize = 4;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.tag);
        w.u8(self.addr);
        w.u8(self.reg);
        w.u8(self.count);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            tag: r.u8(),
            addr: r.u8(),
            reg: r.u8(),
            count: r.u8(),
        })
    }

    fn check(&self) -> Result<(), &'static str> {
        if usize::from(self.count) > I2C_MAX_LEN {
            return Err("count");
        }
        Ok(())
    }
}

/// ImuStreamStart (0x85, 7 bytes): start (or restart, resetting `index` and `missed`) a periodic
/// burst read, reported as [`ImuBurst`](crate::ImuBurst) frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ImuStreamStart {
    /// Offset 0, u8: 7-bit device address (BMI160: 0x68).
    pub addr: u8,
    /// Offset 1, u8: first register of the burst
    /// ([`BMI160_BURST_START`](crate::BMI160_BURST_START) = 0x0C).
    pub start_reg: u8,
    /// Offset 2, u8: burst length in bytes, 1..=16
    /// ([`BMI160_BURST_LEN`](crate::BMI160_BURST_LEN) = 16).
    pub len: u8,
    /// Offset 3, u32: read period in µs (5000 = 200 Hz); reads run on a fixed grid from the
    /// start, so the rate does not drift with read durations.
    pub period_us: u32,
}

impl Payload for ImuStreamStart {
    const LEN: usize = 7;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.addr);
        w.u8(self.start_reg);
        w.u8(self.len);
        w.u32(self.period_us);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            addr: r.u8(),
            start_reg: r.u8(),
            len: r.u8(),
            period_us: r.u32(),
        })
    }

    fn check(&self) -> Result<(), &'static str> {
        if usize::from(self.len) > I2C_MAX_LEN {
            return Err("len");
        }
        Ok(())
    }
}

/// ImuStreamStop (0x86, 0 bytes): stop the IMU stream (no effect if none runs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ImuStreamStop;

impl Payload for ImuStreamStop {
    const LEN: usize = 0;

    fn write(&self, _w: &mut Writer<'_>) {}

    fn read(_r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self)
    }
}

/// SonarConfigure (0x87, 7 bytes): configure the HC-SR04 measurements, reported as
/// [`SonarEcho`](crate::SonarEcho) frames. Disabled after reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SonarConfigure {
    /// Offset 0, u8 (0 or 1): measurements on.
    pub enabled: bool,
    /// Offset 1, u16: trigger period in ms, ≥ [`SONAR_MIN_PERIOD_MS`](crate::SONAR_MIN_PERIOD_MS)
    /// = 60.
    pub period_ms: u16,
    /// Offset 3, u32: echo timeout in µs (default
    /// [`SONAR_DEFAULT_ECHO_TIMEOUT_US`](crate::SONAR_DEFAULT_ECHO_TIMEOUT_US) = 38000).
    pub echo_timeout_us: u32,
}

impl Payload for SonarConfigure {
    const LEN: usize = 7;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(u8::from(self.enabled));
        w.u16(self.period_ms);
        w.u32(self.echo_timeout_us);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            enabled: read_bool(r, "enabled")?,
            period_ms: r.u16(),
            echo_timeout_us: r.u32(),
        })
    }
}

/// EncoderConfigure (0x88, 2 bytes): set the [`EncoderCounts`](crate::EncoderCounts) report
/// period. Counting itself never stops.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EncoderConfigure {
    /// Offset 0, u16: report period in ms; 0 = no reports (the default after reset).
    pub period_ms: u16,
}

impl Payload for EncoderConfigure {
    const LEN: usize = 2;

    fn write(&self, w: &mut Writer<'_>) {
        w.u16(self.period_ms);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self { period_ms: r.u16() })
    }
}

/// StatusConfigure (0x89, 2 bytes): set the [`Status`](crate::Status) report period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StatusConfigure {
    /// Offset 0, u16: report period in ms (default 100 after reset); 0 = no reports.
    pub period_ms: u16,
}

impl Payload for StatusConfigure {
    const LEN: usize = 2;

    fn write(&self, w: &mut Writer<'_>) {
        w.u16(self.period_ms);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self { period_ms: r.u16() })
    }
}

wire_enum! {
    /// What an L298N channel does.
    MotorMode {
        /// 0: enable low, the motor spins freely (`duty` ignored, send 0).
        Coast = 0,
        /// 1: drive with PWM `|duty|` in the direction of `duty`'s sign.
        Drive = 1,
        /// 2: short the motor (IN1 = IN2) with enable PWM `|duty|`; 32767 = full brake.
        Brake = 2,
    }
}

/// One motor's command inside a [`MotorSet`] (3 bytes: mode u8, duty i16).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MotorCommand {
    /// Byte 0: drive, brake or coast.
    pub mode: MotorMode,
    /// Bytes 1–2, i16: duty as a fraction of full scale, ±32767 = ±100 % PWM (−32768 counts as
    /// −32767); positive drives the robot forward. On the Mega's 8-bit PWM the MCU uses
    /// `|duty| >> 7` (0..255).
    pub duty: i16,
}

impl MotorCommand {
    /// Coast with zero duty.
    pub const COAST: Self = Self {
        mode: MotorMode::Coast,
        duty: 0,
    };
    /// Full brake.
    pub const BRAKE: Self = Self {
        mode: MotorMode::Brake,
        duty: i16::MAX,
    };
}

/// MotorSet (0x8A, 9 bytes): outputs of motors 0..2 (3 bytes each, motor i at offset 3·i), applied
/// on receipt. Also the motor keep-alive: when none arrives for
/// [`MOTOR_TIMEOUT_MS`](crate::MOTOR_TIMEOUT_MS) = 250 ms the MCU brakes all motors by itself and
/// sets [`Faults::MOTOR_TIMEOUT`](crate::Faults::MOTOR_TIMEOUT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MotorSet {
    /// Motors 0..2, in the order of [`EncoderCounts::counts`](crate::EncoderCounts).
    pub motors: [MotorCommand; 3],
}

impl Payload for MotorSet {
    const LEN: usize = 9;

    fn write(&self, w: &mut Writer<'_>) {
        for m in &self.motors {
            w.u8(m.mode.code());
            w.i16(m.duty);
        }
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        // One name per motor, so that a rejection names the offending byte.
        const MODE: [&str; 3] = ["motor[0].mode", "motor[1].mode", "motor[2].mode"];
        let mut motors = [MotorCommand::COAST; 3];
        for (m, name) in motors.iter_mut().zip(MODE) {
            *m = MotorCommand {
                mode: MotorMode::from_code(r.u8()).ok_or(name)?,
                duty: r.i16(),
            };
        }
        Ok(Self { motors })
    }
}
