//! Decoding of the I2C reply: the response code, then ASCII up to NUL, parsed strictly.

use core::fmt;

use crate::command::{Calibration, Command, CommandBytes};
use crate::{Circuit, EncodeError, Quantity};

/// Response code: the command was processed, data (if any) follows (datasheets, I2C
/// "Response codes").
pub const CODE_SUCCESS: u8 = 1;
/// Response code: the command was not understood.
pub const CODE_SYNTAX_ERROR: u8 = 2;
/// Response code: still processing, read again later.
pub const CODE_STILL_PROCESSING: u8 = 254;
/// Response code: nothing to send (no command pending, or its reply was already read).
pub const CODE_NO_DATA: u8 = 255;

/// Most reply bytes kept for error messages (status byte included).
pub const MAX_REPLY_LEN: usize = 40;

/// The RTD circuit reports this temperature when no probe is connected, °C (RTD datasheet,
/// "Taking reading").
pub const RTD_NO_PROBE_C: f64 = -1023.0;

/// A copy of the raw bytes read, for error messages.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct ReplyBytes {
    buf: [u8; MAX_REPLY_LEN],
    len: u8,
    /// More bytes were read than kept.
    truncated: bool,
}

impl ReplyBytes {
    /// The first [`MAX_REPLY_LEN`] bytes of `bytes`.
    pub fn new(bytes: &[u8]) -> Self {
        let n = bytes.len().min(MAX_REPLY_LEN);
        let mut buf = [0; MAX_REPLY_LEN];
        buf[..n].copy_from_slice(&bytes[..n]);
        Self {
            buf,
            len: n as u8,
            truncated: bytes.len() > n,
        }
    }

    /// The bytes kept.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..usize::from(self.len)]
    }
}

impl fmt::Display for ReplyBytes {
    /// Hex bytes, then the printable text in quotes: `[01 37 2e 30 00] "7.0"`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, b) in self.as_bytes().iter().enumerate() {
            if i > 0 {
                f.write_str(" ")?;
            }
            write!(f, "{b:02x}")?;
        }
        if self.truncated {
            f.write_str(" …")?;
        }
        f.write_str("] \"")?;
        for &b in self.as_bytes().iter().skip(1) {
            if b == 0 {
                break;
            }
            if (0x20..0x7f).contains(&b) {
                write!(f, "{}", b as char)?;
            } else {
                f.write_str("·")?;
            }
        }
        f.write_str("\"")
    }
}

impl fmt::Debug for ReplyBytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// Where an I2C transaction failed on the bus (as the MCU reports it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum I2cFailure {
    /// No device acknowledged the address (circuit absent, unpowered, in UART mode, or
    /// asleep on a firmware that does not wake over I2C).
    AddressNack,
    /// A data byte was not acknowledged.
    DataNack,
    /// The bus transaction did not finish in time (SCL held low…).
    BusTimeout,
    /// Any other bus error.
    Bus,
}

impl fmt::Display for I2cFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::AddressNack => {
                "address not acknowledged (circuit absent, unpowered or in UART mode?)"
            }
            Self::DataNack => "data byte not acknowledged",
            Self::BusTimeout => "bus timeout (SDA/SCL wiring, pull-ups?)",
            Self::Bus => "bus error",
        })
    }
}

/// Which half of a command/reply exchange an error happened in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Writing the command.
    Write,
    /// Reading the reply.
    Read,
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Write => "the write",
            Self::Read => "the reply read",
        })
    }
}

/// Everything that can go wrong with one command: never a value.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EzoError {
    /// Response code 2.
    #[error("EZO {circuit}: syntax error (response code 2) to \"{command}\"")]
    Syntax {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
    },
    /// Response code 255 where a reply was due.
    #[error("EZO {circuit}: no data to send (response code 255) after \"{command}\"")]
    NoData {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
    },
    /// Response code 254 on every read within the retry bound.
    #[error("EZO {circuit}: still processing \"{command}\" after {reads} reads")]
    StillProcessing {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
        /// Reads that all answered 254.
        reads: u32,
    },
    /// A reply that does not decode: unknown response code, no NUL, non-ASCII, a field that
    /// is not a number, the wrong number of fields, another device's `i`…
    #[error("EZO {circuit}: reply to \"{command}\" is garbage ({reason}): {bytes}")]
    Garbage {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
        /// What is wrong with it.
        reason: &'static str,
        /// The bytes read.
        bytes: ReplyBytes,
    },
    /// A well-formed value outside the circuit's physical range.
    #[error(
        "EZO {circuit}: reply to \"{command}\" out of range: {quantity} {value} outside \
         {lo} … {hi}: {bytes}"
    )]
    OutOfRange {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
        /// The quantity of the field.
        quantity: Quantity,
        /// The value read.
        value: f64,
        /// Lower bound of the range.
        lo: f64,
        /// Upper bound of the range.
        hi: f64,
        /// The bytes read.
        bytes: ReplyBytes,
    },
    /// The RTD circuit reads −1023 °C: no probe connected.
    #[error(
        "EZO {circuit}: no temperature probe connected (reads -1023) after \"{command}\": {bytes}"
    )]
    NoProbe {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
        /// The bytes read.
        bytes: ReplyBytes,
    },
    /// The MCU never reported the transaction's outcome.
    #[error(
        "EZO {circuit}: no answer from the MCU to {stage} of \"{command}\" after {attempts} \
         attempts"
    )]
    Timeout {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
        /// Write or read.
        stage: Stage,
        /// Transactions issued.
        attempts: u32,
    },
    /// The I2C transaction failed on the bus.
    #[error("EZO {circuit}: I2C {failure} on {stage} of \"{command}\"")]
    Bus {
        /// The circuit.
        circuit: Circuit,
        /// The command sent.
        command: CommandBytes,
        /// Write or read.
        stage: Stage,
        /// What the MCU reported.
        failure: I2cFailure,
    },
    /// The link to the MCU went down with the command queued or in progress.
    #[error("EZO {circuit}: \"{command}\" dropped: link to the MCU down")]
    LinkDown {
        /// The circuit.
        circuit: Circuit,
        /// The command.
        command: CommandBytes,
    },
    /// The command could not be encoded for the circuit (nothing was sent).
    #[error(transparent)]
    Encode(#[from] EncodeError),
}

impl EzoError {
    /// The circuit the error concerns.
    pub fn circuit(&self) -> Circuit {
        match *self {
            Self::Syntax { circuit, .. }
            | Self::NoData { circuit, .. }
            | Self::StillProcessing { circuit, .. }
            | Self::Garbage { circuit, .. }
            | Self::OutOfRange { circuit, .. }
            | Self::NoProbe { circuit, .. }
            | Self::Timeout { circuit, .. }
            | Self::Bus { circuit, .. }
            | Self::LinkDown { circuit, .. } => circuit,
            Self::Encode(EncodeError::NotForCircuit { circuit, .. })
            | Self::Encode(EncodeError::Argument { circuit, .. }) => circuit,
        }
    }
}

/// Why the circuit last restarted (`Status` reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartReason {
    /// `P`: powered off.
    PowerOff,
    /// `S`: software reset.
    Software,
    /// `B`: brown out.
    BrownOut,
    /// `W`: watchdog.
    Watchdog,
    /// `U`: unknown.
    Unknown,
}

/// A firmware version `major.minor` from `i`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Firmware {
    /// Major version.
    pub major: u16,
    /// Minor version (`2.10` is minor 10).
    pub minor: u16,
}

/// Most fields one reading reply carries (EC with EC, TDS, salinity and specific gravity).
pub const MAX_FIELDS: usize = 4;

/// The values of one reading reply, in the circuit's output order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Values {
    items: [(Quantity, f64); MAX_FIELDS],
    len: u8,
}

impl Values {
    /// The (quantity, value) pairs.
    pub fn as_slice(&self) -> &[(Quantity, f64)] {
        &self.items[..usize::from(self.len)]
    }

    /// The value of `quantity`, if the reply carries it.
    pub fn get(&self, quantity: Quantity) -> Option<f64> {
        self.as_slice()
            .iter()
            .find(|(q, _)| *q == quantity)
            .map(|&(_, v)| v)
    }
}

/// A decoded successful reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reply {
    /// Success without data (`T,<t>`, `K,<k>`, `Cal,…` except `Cal,?`).
    Done,
    /// A reading (`R`, `RT`).
    Values(Values),
    /// `Cal,?`: calibrated points (pH 0–3, EC 0–2, DO 0–2, ORP and RTD 0–1).
    Calibration(u8),
    /// `T,?`: the stored compensation temperature, °C.
    Temperature(f64),
    /// `i`: the device type matched the circuit; its firmware.
    Info(Firmware),
    /// `Status`: last restart and supply voltage at VCC, V.
    Status {
        /// Why the circuit last restarted.
        restart: RestartReason,
        /// Supply voltage, V.
        supply_v: f64,
    },
}

/// A decoded read: still processing, or the reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    /// Response code 254: read again later.
    Pending,
    /// The reply.
    Reply(Reply),
}

/// Strict decimal number: `-?[0-9]+(\.[0-9]+)?`, nothing else (no sign `+`, exponent,
/// spaces, `nan`, `inf`).
pub fn parse_number(s: &[u8]) -> Option<f64> {
    let digits = s.strip_prefix(b"-").unwrap_or(s);
    let (int, frac) = match digits.iter().position(|&b| b == b'.') {
        Some(i) => (&digits[..i], Some(&digits[i + 1..])),
        None => (digits, None),
    };
    let all_digits = |p: &[u8]| !p.is_empty() && p.iter().all(u8::is_ascii_digit);
    if !all_digits(int) || frac.is_some_and(|f| !all_digits(f)) || s.len() > 24 {
        return None;
    }
    core::str::from_utf8(s).ok()?.parse().ok()
}

fn eq_ignore_case(a: &[u8], b: &[u8]) -> bool {
    a.eq_ignore_ascii_case(b)
}

/// Decodes the bytes read after `command` was sent to `circuit`. `fields` is the ordered
/// list of quantities a reading carries (the circuit's enabled outputs, [`Circuit::fields`]).
pub fn decode(
    circuit: Circuit,
    command: &Command,
    sent: CommandBytes,
    fields: &[Quantity],
    bytes: &[u8],
) -> Result<Decoded, EzoError> {
    let garbage = |reason| EzoError::Garbage {
        circuit,
        command: sent,
        reason,
        bytes: ReplyBytes::new(bytes),
    };
    let Some((&code, rest)) = bytes.split_first() else {
        return Err(garbage("empty read"));
    };
    match code {
        CODE_SUCCESS => {}
        CODE_SYNTAX_ERROR => {
            return Err(EzoError::Syntax {
                circuit,
                command: sent,
            });
        }
        CODE_STILL_PROCESSING => return Ok(Decoded::Pending),
        CODE_NO_DATA => {
            return Err(EzoError::NoData {
                circuit,
                command: sent,
            });
        }
        _ => return Err(garbage("unknown response code")),
    }
    let Some(nul) = rest.iter().position(|&b| b == 0) else {
        return Err(garbage("no NUL terminator within the bytes read"));
    };
    let text = &rest[..nul];
    if !text.iter().all(|b| (0x20..0x7f).contains(b)) {
        return Err(garbage("non-printable byte"));
    }
    let range_check = |q: Quantity, v: f64| -> Result<f64, EzoError> {
        let (lo, hi) = q.range();
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(EzoError::OutOfRange {
                circuit,
                command: sent,
                quantity: q,
                value: v,
                lo,
                hi,
                bytes: ReplyBytes::new(bytes),
            })
        }
    };
    let reply = match command {
        Command::Read | Command::ReadCompensated { .. } => {
            if fields.is_empty() || fields.len() > MAX_FIELDS {
                return Err(garbage("no output fields configured"));
            }
            let mut values = Values {
                items: [(Quantity::Ph, 0.0); MAX_FIELDS],
                len: 0,
            };
            let mut parts = text.split(|&b| b == b',');
            for &q in fields {
                let part = parts
                    .next()
                    .ok_or_else(|| garbage("fewer fields than enabled"))?;
                let v = parse_number(part).ok_or_else(|| garbage("field is not a number"))?;
                if q == Quantity::Temperature && v == RTD_NO_PROBE_C {
                    return Err(EzoError::NoProbe {
                        circuit,
                        command: sent,
                        bytes: ReplyBytes::new(bytes),
                    });
                }
                let v = range_check(q, v)?;
                values.items[usize::from(values.len)] = (q, v);
                values.len += 1;
            }
            if parts.next().is_some() {
                return Err(garbage("more fields than enabled"));
            }
            Reply::Values(values)
        }
        Command::Calibrate(Calibration::Query) => {
            let n = prefixed(text, b"?CAL,").ok_or_else(|| garbage("not ?Cal,<n>"))?;
            let max = match circuit {
                Circuit::Ph => 3,
                Circuit::Ec | Circuit::Do => 2,
                Circuit::Orp | Circuit::Rtd => 1,
            };
            match n {
                [d @ b'0'..=b'9'] if d - b'0' <= max => Reply::Calibration(d - b'0'),
                _ => {
                    return Err(garbage(
                        "calibration count not a digit within the circuit's points",
                    ));
                }
            }
        }
        Command::QueryTemperature => {
            let t = prefixed(text, b"?T,").ok_or_else(|| garbage("not ?T,<°C>"))?;
            let t = parse_number(t).ok_or_else(|| garbage("temperature is not a number"))?;
            Reply::Temperature(range_check(Quantity::Temperature, t)?)
        }
        Command::Info => {
            let body = prefixed(text, b"?I,").ok_or_else(|| garbage("not ?I,<type>,<version>"))?;
            let comma = body
                .iter()
                .position(|&b| b == b',')
                .ok_or_else(|| garbage("no firmware version"))?;
            let (kind, version) = (&body[..comma], &body[comma + 1..]);
            if !circuit
                .device_codes()
                .iter()
                .any(|c| eq_ignore_case(kind, c.as_bytes()))
            {
                return Err(garbage(
                    "device type is not this circuit's (wrong address?)",
                ));
            }
            Reply::Info(
                parse_firmware(version).ok_or_else(|| garbage("firmware not <major>.<minor>"))?,
            )
        }
        Command::Status => {
            let body =
                prefixed(text, b"?STATUS,").ok_or_else(|| garbage("not ?Status,<code>,<V>"))?;
            let (code, volts) = match body {
                [c, b',', v @ ..] => (*c, v),
                _ => return Err(garbage("restart code is not one letter")),
            };
            let restart = match code.to_ascii_uppercase() {
                b'P' => RestartReason::PowerOff,
                b'S' => RestartReason::Software,
                b'B' => RestartReason::BrownOut,
                b'W' => RestartReason::Watchdog,
                b'U' => RestartReason::Unknown,
                _ => return Err(garbage("unknown restart code")),
            };
            let v = parse_number(volts).ok_or_else(|| garbage("voltage is not a number"))?;
            Reply::Status {
                restart,
                supply_v: range_check(Quantity::SupplyVoltage, v)?,
            }
        }
        // Commands acknowledged by the code alone.
        Command::SetTemperature { .. }
        | Command::SetK(_)
        | Command::SetOutput { .. }
        | Command::Calibrate(_)
        | Command::Sleep => {
            if !text.is_empty() {
                return Err(garbage("data after a command that returns none"));
            }
            Reply::Done
        }
    };
    Ok(Decoded::Reply(reply))
}

/// The rest of `text` after `prefix` (compared ignoring ASCII case: EC answers `?CAL,`, the
/// others `?Cal,`).
fn prefixed<'a>(text: &'a [u8], prefix: &[u8]) -> Option<&'a [u8]> {
    let head = text.get(..prefix.len())?;
    eq_ignore_case(head, prefix).then(|| &text[prefix.len()..])
}

fn parse_firmware(v: &[u8]) -> Option<Firmware> {
    let dot = v.iter().position(|&b| b == b'.')?;
    let num = |p: &[u8]| -> Option<u16> {
        if p.is_empty() || p.len() > 4 || !p.iter().all(u8::is_ascii_digit) {
            return None;
        }
        core::str::from_utf8(p).ok()?.parse().ok()
    };
    Some(Firmware {
        major: num(&v[..dot])?,
        minor: num(&v[dot + 1..])?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_strict() {
        assert_eq!(parse_number(b"7.000"), Some(7.0));
        assert_eq!(parse_number(b"-1023.000"), Some(-1023.0));
        assert_eq!(parse_number(b"12880"), Some(12880.0));
        for bad in [
            &b""[..],
            b"-",
            b".5",
            b"5.",
            b"+5",
            b"1e3",
            b"nan",
            b"inf",
            b" 5",
            b"5 ",
            b"5..0",
            b"--5",
            b"0x10",
            b"1,5",
        ] {
            assert_eq!(parse_number(bad), None, "{:?}", core::str::from_utf8(bad));
        }
    }

    #[test]
    fn firmware_versions() {
        assert_eq!(
            parse_firmware(b"2.10"),
            Some(Firmware {
                major: 2,
                minor: 10
            })
        );
        assert_eq!(parse_firmware(b"2."), None);
        assert_eq!(parse_firmware(b"2"), None);
        assert!(parse_firmware(b"2.10") > parse_firmware(b"2.9"));
    }

    #[test]
    fn reply_bytes_display_shows_hex_and_text() {
        let b = ReplyBytes::new(b"\x017.a\x00");
        assert_eq!(b.to_string(), "[01 37 2e 61 00] \"7.a\"");
        let b = ReplyBytes::new(&[0xAA; 50]);
        assert!(b.to_string().contains("…"));
    }
}
