//! Typed EZO commands, their exact ASCII encoding and their processing delays.

use core::fmt::{self, Write as _};

use crate::Circuit;

/// Longest command this driver writes, bytes. The Mega's `Wire` library buffers 32 bytes per
/// transmission; the longest command here (`Cal,high,10.000`) is 15.
pub const MAX_COMMAND_LEN: usize = 32;

/// A calibration command; which ones a circuit accepts is [`Calibration::applies_to`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Calibration {
    /// pH `Cal,mid,<pH>`: the first point; clears the low and high points (pH datasheet,
    /// "Calibration", I2C mode).
    PhMid(f64),
    /// pH `Cal,low,<pH>`: the acid point, after the mid point.
    PhLow(f64),
    /// pH `Cal,high,<pH>`: the base point, after the mid point.
    PhHigh(f64),
    /// EC `Cal,dry`: the zero of a dry probe, always first (EC datasheet, "Calibration").
    EcDry,
    /// EC `Cal,<µS/cm>`: single wet point after `Cal,dry`.
    EcSingle(f64),
    /// EC `Cal,low,<µS/cm>`: low wet point of a two-point calibration.
    EcLow(f64),
    /// EC `Cal,high,<µS/cm>`: high wet point of a two-point calibration.
    EcHigh(f64),
    /// DO `Cal`: the atmospheric (100 % saturation) point, probe in air (DO datasheet,
    /// "Calibration").
    DoAtmospheric,
    /// DO `Cal,0`: the zero point, probe in a zero-oxygen solution.
    DoZero,
    /// ORP `Cal,<mV>`: single point (ORP datasheet, "Calibration").
    Orp(f64),
    /// RTD `Cal,<°C>`: single point (RTD datasheet, "Calibration").
    Rtd(f64),
    /// `Cal,clear`: delete the calibration (all circuits).
    Clear,
    /// `Cal,?`: how many points are calibrated (all circuits).
    Query,
}

impl Calibration {
    /// Whether `circuit` has this calibration command.
    pub const fn applies_to(&self, circuit: Circuit) -> bool {
        matches!(
            (self, circuit),
            (
                Self::PhMid(_) | Self::PhLow(_) | Self::PhHigh(_),
                Circuit::Ph
            ) | (
                Self::EcDry | Self::EcSingle(_) | Self::EcLow(_) | Self::EcHigh(_),
                Circuit::Ec
            ) | (Self::DoAtmospheric | Self::DoZero, Circuit::Do)
                | (Self::Orp(_), Circuit::Orp)
                | (Self::Rtd(_), Circuit::Rtd)
                | (Self::Clear | Self::Query, _)
        )
    }
}

/// One EZO command, independent of the circuit it goes to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// `R`: one reading with the stored compensation temperature.
    Read,
    /// `RT,<°C>`: set the compensation temperature and take one reading (pH, EC, DO).
    ReadCompensated {
        /// Compensation temperature, °C.
        temp_c: f64,
    },
    /// `T,<°C>`: set the compensation temperature (pH, EC, DO).
    SetTemperature {
        /// Compensation temperature, °C.
        temp_c: f64,
    },
    /// `T,?`: the stored compensation temperature (pH, EC, DO).
    QueryTemperature,
    /// `K,<k>`: the conductivity probe's cell constant (EC only), 0.01 … 10 (1/cm).
    SetK(f64),
    /// `O,<EC|TDS|S|SG|mg|%>,<1|0>`: enable or disable one output of the EC or DO reading
    /// (EC and DO datasheets, "Enable/disable parameters").
    SetOutput {
        /// Which output.
        output: Output,
        /// Enabled.
        on: bool,
    },
    /// A `Cal` command.
    Calibrate(Calibration),
    /// `i`: device type and firmware version.
    Info,
    /// `Status`: reason of the last restart and supply voltage.
    Status,
    /// `Sleep`: low-power mode until the next command; never answered over I2C.
    Sleep,
}

/// One output field of the EC or DO reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// EC: conductivity (`EC`).
    Conductivity,
    /// EC: total dissolved solids (`TDS`).
    Tds,
    /// EC: salinity (`S`).
    Salinity,
    /// EC: specific gravity (`SG`).
    SpecificGravity,
    /// DO: mg/L (`mg`).
    MilligramPerLitre,
    /// DO: saturation (`%`).
    Saturation,
}

impl Output {
    /// The parameter as the `O` command spells it.
    pub const fn code(self) -> &'static str {
        match self {
            Self::Conductivity => "EC",
            Self::Tds => "TDS",
            Self::Salinity => "S",
            Self::SpecificGravity => "SG",
            Self::MilligramPerLitre => "mg",
            Self::Saturation => "%",
        }
    }

    /// The circuit that has this output.
    pub const fn circuit(self) -> Circuit {
        match self {
            Self::Conductivity | Self::Tds | Self::Salinity | Self::SpecificGravity => Circuit::Ec,
            Self::MilligramPerLitre | Self::Saturation => Circuit::Do,
        }
    }
}

/// Why a command cannot be encoded for a circuit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The circuit has no such command (e.g. `RT` on ORP, `Cal,dry` on pH).
    #[error("EZO {circuit} has no command {what}")]
    NotForCircuit {
        /// The circuit addressed.
        circuit: Circuit,
        /// The command, named.
        what: &'static str,
    },
    /// An argument is not finite or outside what the circuit accepts.
    #[error("EZO {circuit}: argument of {what} out of range (must be {range})")]
    Argument {
        /// The circuit addressed.
        circuit: Circuit,
        /// The command, named.
        what: &'static str,
        /// The accepted range, in words.
        range: &'static str,
    },
}

/// The encoded ASCII bytes of one command (no terminator: I2C frames it by the stop
/// condition).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct CommandBytes {
    buf: [u8; MAX_COMMAND_LEN],
    len: u8,
}

impl CommandBytes {
    const fn empty() -> Self {
        Self {
            buf: [0; MAX_COMMAND_LEN],
            len: 0,
        }
    }

    /// The bytes to write.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..usize::from(self.len)]
    }

    /// The command as text (always ASCII).
    pub fn as_str(&self) -> &str {
        core::str::from_utf8(self.as_bytes()).unwrap_or("?")
    }
}

impl fmt::Write for CommandBytes {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let start = usize::from(self.len);
        let end = start + s.len();
        let dst = self.buf.get_mut(start..end).ok_or(fmt::Error)?;
        dst.copy_from_slice(s.as_bytes());
        self.len = u8::try_from(end).map_err(|_| fmt::Error)?;
        Ok(())
    }
}

impl fmt::Debug for CommandBytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for CommandBytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Compensation temperatures the driver sends, °C (the RTD circuit's range, RTD datasheet
/// front page: −126 … 1254 °C; water in a main is 0 … 40 °C).
pub const COMPENSATION_RANGE_C: (f64, f64) = (-126.0, 1254.0);

fn check(
    circuit: Circuit,
    what: &'static str,
    v: f64,
    lo: f64,
    hi: f64,
    range: &'static str,
) -> Result<f64, EncodeError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(EncodeError::Argument {
            circuit,
            what,
            range,
        })
    }
}

impl Command {
    /// The command's name for messages (`"RT"`, `"Cal,mid"`, …).
    pub const fn name(&self) -> &'static str {
        match self {
            Self::Read => "R",
            Self::ReadCompensated { .. } => "RT",
            Self::SetTemperature { .. } => "T",
            Self::QueryTemperature => "T,?",
            Self::SetK(_) => "K",
            Self::SetOutput { .. } => "O",
            Self::Calibrate(c) => match c {
                Calibration::PhMid(_) => "Cal,mid",
                Calibration::PhLow(_) => "Cal,low",
                Calibration::PhHigh(_) => "Cal,high",
                Calibration::EcDry => "Cal,dry",
                Calibration::EcSingle(_) => "Cal,<µS/cm>",
                Calibration::EcLow(_) => "Cal,low",
                Calibration::EcHigh(_) => "Cal,high",
                Calibration::DoAtmospheric => "Cal",
                Calibration::DoZero => "Cal,0",
                Calibration::Orp(_) => "Cal,<mV>",
                Calibration::Rtd(_) => "Cal,<°C>",
                Calibration::Clear => "Cal,clear",
                Calibration::Query => "Cal,?",
            },
            Self::Info => "i",
            Self::Status => "Status",
            Self::Sleep => "Sleep",
        }
    }

    /// Whether the circuit answers this command with a reading (or several, EC and DO).
    pub const fn is_reading(&self) -> bool {
        matches!(self, Self::Read | Self::ReadCompensated { .. })
    }

    /// Whether the command is answered at all over I2C (`Sleep` is not: reading after it would
    /// wake the circuit).
    pub const fn expects_reply(&self) -> bool {
        !matches!(self, Self::Sleep)
    }

    /// The exact ASCII bytes of this command for `circuit`, or why it cannot be sent there.
    pub fn encode(&self, circuit: Circuit) -> Result<CommandBytes, EncodeError> {
        let what = self.name();
        let compensated = matches!(circuit, Circuit::Ph | Circuit::Ec | Circuit::Do);
        let not_for = Err(EncodeError::NotForCircuit { circuit, what });
        let (lo, hi) = COMPENSATION_RANGE_C;
        let temp_range = "finite, -126 … 1254 °C";
        let mut b = CommandBytes::empty();
        // Writes into a 32-byte buffer of at most ~16 characters; an overflow would be a bug
        // here, reported as an argument error rather than a panic.
        let res = match *self {
            Self::Read => b.write_str("R"),
            Self::ReadCompensated { temp_c } => {
                if !compensated {
                    return not_for;
                }
                let t = check(circuit, what, temp_c, lo, hi, temp_range)?;
                write!(b, "RT,{t:.2}")
            }
            Self::SetTemperature { temp_c } => {
                if !compensated {
                    return not_for;
                }
                let t = check(circuit, what, temp_c, lo, hi, temp_range)?;
                write!(b, "T,{t:.2}")
            }
            Self::QueryTemperature => {
                if !compensated {
                    return not_for;
                }
                b.write_str("T,?")
            }
            Self::SetK(k) => {
                if circuit != Circuit::Ec {
                    return not_for;
                }
                let k = check(circuit, what, k, 0.01, 10.0, "0.01 … 10")?;
                write!(b, "K,{k:.2}")
            }
            Self::SetOutput { output, on } => {
                if output.circuit() != circuit {
                    return not_for;
                }
                write!(b, "O,{},{}", output.code(), u8::from(on))
            }
            Self::Calibrate(cal) => {
                if !cal.applies_to(circuit) {
                    return not_for;
                }
                match cal {
                    Calibration::PhMid(v) => {
                        let v = check(circuit, what, v, 0.0, 14.0, "0 … 14 pH")?;
                        write!(b, "Cal,mid,{v:.2}")
                    }
                    Calibration::PhLow(v) => {
                        let v = check(circuit, what, v, 0.0, 14.0, "0 … 14 pH")?;
                        write!(b, "Cal,low,{v:.2}")
                    }
                    Calibration::PhHigh(v) => {
                        let v = check(circuit, what, v, 0.0, 14.0, "0 … 14 pH")?;
                        write!(b, "Cal,high,{v:.2}")
                    }
                    Calibration::EcDry => b.write_str("Cal,dry"),
                    // EC cannot be calibrated to zero conductivity (EC datasheet).
                    Calibration::EcSingle(v) => {
                        let v = check(circuit, what, v, 1.0, 500_000.0, "1 … 500000 µS/cm")?;
                        write!(b, "Cal,{v:.0}")
                    }
                    Calibration::EcLow(v) => {
                        let v = check(circuit, what, v, 1.0, 500_000.0, "1 … 500000 µS/cm")?;
                        write!(b, "Cal,low,{v:.0}")
                    }
                    Calibration::EcHigh(v) => {
                        let v = check(circuit, what, v, 1.0, 500_000.0, "1 … 500000 µS/cm")?;
                        write!(b, "Cal,high,{v:.0}")
                    }
                    Calibration::DoAtmospheric => b.write_str("Cal"),
                    Calibration::DoZero => b.write_str("Cal,0"),
                    Calibration::Orp(v) => {
                        let v = check(circuit, what, v, -1019.9, 1019.9, "±1019.9 mV")?;
                        write!(b, "Cal,{v:.1}")
                    }
                    Calibration::Rtd(v) => {
                        let v = check(circuit, what, v, lo, hi, temp_range)?;
                        write!(b, "Cal,{v:.2}")
                    }
                    Calibration::Clear => b.write_str("Cal,clear"),
                    Calibration::Query => b.write_str("Cal,?"),
                }
            }
            Self::Info => b.write_str("i"),
            Self::Status => b.write_str("Status"),
            Self::Sleep => b.write_str("Sleep"),
        };
        match res {
            Ok(()) => Ok(b),
            Err(_) => Err(EncodeError::Argument {
                circuit,
                what,
                range: "shorter than 32 characters",
            }),
        }
    }

    /// The processing delay after writing this command before its reply can be read, ms
    /// (docs/probes.md, "Processing delays": each datasheet's I2C command pages).
    pub const fn delay_ms(&self, circuit: Circuit) -> u32 {
        match (self, circuit) {
            (Self::Read, Circuit::Ph | Circuit::Orp) => 900,
            (Self::Read, Circuit::Ec | Circuit::Do | Circuit::Rtd) => 600,
            (Self::ReadCompensated { .. }, _) => 900,
            (Self::Calibrate(Calibration::Clear | Calibration::Query), _) => 300,
            (Self::Calibrate(_), Circuit::Ph | Circuit::Orp) => 900,
            (Self::Calibrate(_), Circuit::Ec | Circuit::Rtd) => 600,
            (Self::Calibrate(_), Circuit::Do) => 1300,
            (Self::Sleep, _) => 0,
            _ => 300,
        }
    }
}
