//! Payloads of protocol version 3 for the water-quality probes and the line pressure: raw I²C
//! transactions for the Atlas Scientific EZO circuits (a plain write of an ASCII command and a
//! plain read of the reply, no register phase, up to 32 bytes each) and the analog stream of
//! the pressure transducer.
//!
//! Why raw messages beside `I2cWrite`/`I2cRead`: those are register transactions (a register
//! byte first; a read writes the register pointer and reads after a repeated start) of at most
//! 16 bytes. An EZO read must not write anything first (a write would be a new command that
//! discards the pending reply), and its replies are up to 32 bytes (the Arduino `Wire` buffer
//! the vendor library sizes its commands and replies to).

use super::{Payload, wire_enum};
use crate::bytes::{Reader, Writer};
use crate::{ADC_MAX_COUNTS, I2C_RAW_MAX_LEN};

wire_enum! {
    /// Outcome of a raw I²C transaction, in [`I2cRawResult::status`].
    I2cRawStatus {
        /// 0: the transaction completed.
        Ok = 0,
        /// 1: no device acknowledged the address (circuit absent, unpowered, or asleep on a
        /// firmware that does not wake over I²C).
        AddressNack = 1,
        /// 2: the device did not acknowledge a data byte of a write.
        DataNack = 2,
        /// 3: the transaction did not finish in time (SCL held low, lost arbitration).
        Timeout = 3,
        /// 4: any other bus error.
        BusError = 4,
        /// 5: the MCU's raw-transaction queue was full; the request was not executed (the host
        /// may send it again later).
        Busy = 5,
    }
}

wire_enum! {
    /// Which raw request an [`I2cRawResult`] answers.
    I2cRawOp {
        /// 0: an [`I2cRawWrite`].
        Write = 0,
        /// 1: an [`I2cRawRead`].
        Read = 1,
    }
}

/// I2cRawResult (0x0A, 36 bytes, version 3): result of an [`I2cRawWrite`] or an
/// [`I2cRawRead`]. Every raw request that passed the checks of PROTOCOL.md section 5 is
/// answered by exactly one result sent or dropped (a queue-full request by one with
/// [`I2cRawStatus::Busy`]).
///
/// Header `time_us`: MCU time when the transaction started on the bus (for `Busy`: when the
/// request was refused).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct I2cRawResult {
    /// Offset 0, u8: the request's tag, echoed. The host gives each transaction a tag of its
    /// own, so that a late result of a transaction it timed out is never taken for its retry's.
    pub tag: u8,
    /// Offset 1, u8: which request this answers.
    pub op: I2cRawOp,
    /// Offset 2, u8: outcome.
    pub status: I2cRawStatus,
    /// Offset 3, u8: valid bytes in `data`, ≤ 32: the request's `count` for a read with status
    /// `Ok`, else 0. A receiver rejects a larger value (invalid field `len`) and a non-zero one
    /// with op `Write` (invalid field `op`) or a status other than `Ok` (invalid field
    /// `status`).
    pub len: u8,
    /// Offset 4, 32 bytes: the bytes read (for an EZO circuit: the response code, then ASCII
    /// text and a NUL); bytes past `len` are 0.
    pub data: [u8; I2C_RAW_MAX_LEN],
}

impl I2cRawResult {
    /// The valid bytes, `data[..len]`.
    pub fn bytes(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(I2C_RAW_MAX_LEN)]
    }

    /// A result without data (a write, or a failed or refused read).
    pub const fn without_data(tag: u8, op: I2cRawOp, status: I2cRawStatus) -> Self {
        Self {
            tag,
            op,
            status,
            len: 0,
            data: [0; I2C_RAW_MAX_LEN],
        }
    }

    /// A successful read of `bytes` (at most 32); `None` if `bytes` is too long.
    pub fn read_ok(tag: u8, bytes: &[u8]) -> Option<Self> {
        let mut data = [0; I2C_RAW_MAX_LEN];
        data.get_mut(..bytes.len())?.copy_from_slice(bytes);
        Some(Self {
            tag,
            op: I2cRawOp::Read,
            status: I2cRawStatus::Ok,
            len: u8::try_from(bytes.len()).ok()?,
            data,
        })
    }
}

impl Payload for I2cRawResult {
    const LEN: usize = 36;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.tag);
        w.u8(self.op.code());
        w.u8(self.status.code());
        w.u8(self.len);
        w.bytes(&self.data);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            tag: r.u8(),
            op: I2cRawOp::from_code(r.u8()).ok_or("op")?,
            status: I2cRawStatus::from_code(r.u8()).ok_or("status")?,
            len: r.u8(),
            data: r.array(),
        })
    }

    /// A `len` above 32 is reported at `len`; a non-zero `len` that the other fields say
    /// cannot carry data at the field that says so (`op` Write, then `status` other than Ok).
    fn check(&self) -> Result<(), &'static str> {
        if usize::from(self.len) > I2C_RAW_MAX_LEN {
            return Err("len");
        }
        if self.len != 0 && self.op != I2cRawOp::Read {
            return Err("op");
        }
        if self.len != 0 && self.status != I2cRawStatus::Ok {
            return Err("status");
        }
        Ok(())
    }
}

/// AnalogSample (0x0B, 9 bytes, version 3): one sample of the configured analog channel
/// (the line-pressure transducer), every [`AnalogConfigure::period_ms`] on a fixed grid.
///
/// Header `time_us`: equals `sample_time_us`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AnalogSample {
    /// Offset 0, u8: the ADC channel sampled (Mega: 0 … 15 for A0 … A15).
    pub channel: u8,
    /// Offset 1, u16: index of this sample's slot since the `AnalogConfigure` that started the
    /// stream (first slot 0), wrapping; a gap means samples were lost (on the line, or dropped
    /// by the MCU for a full transmit buffer).
    pub index: u16,
    /// Offset 3, u16: the conversion result, 0 … 1023 counts of the 10-bit ADC against its
    /// reference (AVcc, 5 V on the Mega); a receiver rejects larger values.
    pub counts: u16,
    /// Offset 5, u32: MCU time (µs) when the conversion started (also in the header).
    pub sample_time_us: u32,
}

impl Payload for AnalogSample {
    const LEN: usize = 9;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.channel);
        w.u16(self.index);
        w.u16(self.counts);
        w.u32(self.sample_time_us);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            channel: r.u8(),
            index: r.u16(),
            counts: r.u16(),
            sample_time_us: r.u32(),
        })
    }

    fn check(&self) -> Result<(), &'static str> {
        if self.counts > ADC_MAX_COUNTS {
            return Err("counts");
        }
        Ok(())
    }
}

/// I2cRawWrite (0x8B, 35 bytes, version 3): write `len` bytes to an I²C device with no register
/// byte (an EZO command: its ASCII text, no terminator; the stop condition ends it), answered by
/// an [`I2cRawResult`] with the same tag and op `Write`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct I2cRawWrite {
    /// Offset 0, u8: request tag chosen by the host, echoed in the result.
    pub tag: u8,
    /// Offset 1, u8: 7-bit device address (EZO pH: 0x63); > 0x7F is `BadArgument`.
    pub addr: u8,
    /// Offset 2, u8: bytes to write, 1 … 32; 0 is `BadArgument`, > 32 an invalid field.
    pub len: u8,
    /// Offset 3, 32 bytes: the bytes; bytes past `len` are sent as 0 and ignored.
    pub data: [u8; I2C_RAW_MAX_LEN],
}

impl I2cRawWrite {
    /// A write of `bytes` (at most 32) to device `addr`; `None` if `bytes` is too long.
    pub fn new(tag: u8, addr: u8, bytes: &[u8]) -> Option<Self> {
        let mut data = [0; I2C_RAW_MAX_LEN];
        data.get_mut(..bytes.len())?.copy_from_slice(bytes);
        Some(Self {
            tag,
            addr,
            len: u8::try_from(bytes.len()).ok()?,
            data,
        })
    }

    /// The bytes to write, `data[..len]`.
    pub fn bytes(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(I2C_RAW_MAX_LEN)]
    }
}

impl Payload for I2cRawWrite {
    const LEN: usize = 35;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.tag);
        w.u8(self.addr);
        w.u8(self.len);
        w.bytes(&self.data);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            tag: r.u8(),
            addr: r.u8(),
            len: r.u8(),
            data: r.array(),
        })
    }

    fn check(&self) -> Result<(), &'static str> {
        if usize::from(self.len) > I2C_RAW_MAX_LEN {
            return Err("len");
        }
        Ok(())
    }
}

/// I2cRawRead (0x8C, 3 bytes, version 3): a plain read of `count` bytes from an I²C device (a
/// START, the address with the read bit, the bytes, a STOP: nothing is written first),
/// answered by an [`I2cRawResult`] with the same tag and op `Read`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct I2cRawRead {
    /// Offset 0, u8: request tag chosen by the host, echoed in the result.
    pub tag: u8,
    /// Offset 1, u8: 7-bit device address; > 0x7F is `BadArgument`.
    pub addr: u8,
    /// Offset 2, u8: bytes to read, 1 … 32; 0 is `BadArgument`, > 32 an invalid field.
    pub count: u8,
}

impl Payload for I2cRawRead {
    const LEN: usize = 3;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.tag);
        w.u8(self.addr);
        w.u8(self.count);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            tag: r.u8(),
            addr: r.u8(),
            count: r.u8(),
        })
    }

    fn check(&self) -> Result<(), &'static str> {
        if usize::from(self.count) > I2C_RAW_MAX_LEN {
            return Err("count");
        }
        Ok(())
    }
}

/// AnalogConfigure (0x8D, 3 bytes, version 3): start, restart (index back to 0) or stop the
/// analog stream of [`AnalogSample`]s. One channel streams at a time: a new configure replaces
/// the previous one. Off after reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AnalogConfigure {
    /// Offset 0, u8: ADC channel, 0 … 15 (A0 … A15 on the Mega); > 15 is `BadArgument`.
    pub channel: u8,
    /// Offset 1, u16: sample period in ms, ≥ [`ANALOG_MIN_PERIOD_MS`](crate::ANALOG_MIN_PERIOD_MS)
    /// = 10 (smaller non-zero values are `BadArgument`); 0 stops the stream.
    pub period_ms: u16,
}

impl Payload for AnalogConfigure {
    const LEN: usize = 3;

    fn write(&self, w: &mut Writer<'_>) {
        w.u8(self.channel);
        w.u16(self.period_ms);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, &'static str> {
        Ok(Self {
            channel: r.u8(),
            period_ms: r.u16(),
        })
    }
}
