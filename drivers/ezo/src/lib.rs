//! Sans-IO driver of pipebot for the Atlas Scientific EZO water-quality circuits — pH, ORP,
//! conductivity (EC), dissolved oxygen (DO) and RTD temperature — on the MCU's I2C bus.
//!
//! Like every pipebot device driver this is a state machine without I/O: [`EzoBus::poll`]
//! says which I2C transaction the MCU should perform next ([`I2cTransaction`]: write the
//! command bytes to an address, or read N bytes from it once the command's processing delay
//! has passed), [`EzoBus::on_reply`] takes the MCU's report of it, and the results come out of
//! [`EzoBus::pop_event`]. It never allocates, locks or logs (fixed-size queue and event ring,
//! counters in [`EzoStats`]).
//!
//! # Connection: I2C, at the default addresses
//! All five circuits sit on the MCU's I2C bus at their factory addresses (pH 0x63, ORP 0x62,
//! DO 0x61, EC 0x64, RTD 0x66), not on UARTs: the Mega has only three spare UARTs for five
//! circuits, and the I2C bridge already exists for the IMU. The circuits ship in UART mode and
//! are switched to I2C once (`I2C,<addr>` over UART, or the PGND/TX jumper at power-up).
//! docs/probes.md has the facts this crate relies on and where each comes from.
//!
//! # Protocol (datasheets, "I2C mode")
//! - A command is its ASCII text written to the address, without terminator or register
//!   byte ([`Command::encode`]); commands are case-insensitive.
//! - After the command's processing delay ([`Command::delay_ms`]: 900 ms for a pH or ORP
//!   reading and every `RT`, 600 ms for EC, DO and RTD readings, 1300 ms for a DO
//!   calibration, 300 ms for the rest) a plain read returns the response code, then ASCII
//!   text up to a NUL: 1 success, 2 syntax error, 254 still processing, 255 no data. The
//!   driver re-reads after a 254 ([`EzoBusConfig::pending_retry_ms`]), a bounded number of
//!   times.
//! - `Sleep` is never answered; any later command wakes the circuit.
//!
//! # Values, never guesses
//! A reply is decoded strictly ([`decode`]): numbers are `-?digits[.digits]` only, a reading
//! has exactly as many comma-separated fields as the circuit has outputs enabled
//! ([`EcOutputs`], [`DoOutputs`]), each inside the quantity's physical range
//! ([`Quantity::range`]), an `i` reply must name the right device type. Anything else is an
//! [`EzoError`] naming the circuit, the command and the bytes; so is a silent MCU (timeout),
//! a bus failure and the RTD's −1023 °C (no probe).
//!
//! # Temperature compensation
//! [`EzoBus::start_cycle`] reads the RTD first, then pH, EC and DO with `RT,<t>` (set the
//! compensation temperature and read), and ORP, which has no compensation, with `R`. Without
//! a valid temperature (RTD failed, absent, or outside [`EzoBusConfig::water_temp_range_c`])
//! they read with `R` and their [`ReadingFlags::temperature_compensated`] is false.
//!
//! # Example: the MCU link's side
//! ```
//! use pipebot_ezo::{Circuit, Command, EzoBus, EzoBusConfig, EzoEvent, I2cResult, I2cTransaction};
//!
//! let mut bus = EzoBus::new(EzoBusConfig::default()).unwrap();
//! bus.submit(Circuit::Ph, Command::Read).unwrap();
//! let mut now_ns = 0;
//! while !bus.is_idle() {
//!     // Perform each transaction on the MCU's bus and report its outcome.
//!     match bus.poll(now_ns) {
//!         Some(I2cTransaction::Write { addr, bytes }) => {
//!             assert_eq!((addr, bytes.as_bytes()), (0x63, &b"R"[..]));
//!             bus.on_reply(now_ns, I2cResult::Written);
//!         }
//!         Some(I2cTransaction::Read { addr, len }) => {
//!             assert_eq!((addr, len), (0x63, 32));
//!             bus.on_reply(now_ns, I2cResult::Read(b"\x017.012\0"));
//!         }
//!         None => now_ns += 10_000_000,
//!     }
//! }
//! let Some(EzoEvent::Reading(r)) = bus.pop_event() else { panic!("no reading") };
//! assert_eq!((r.value, r.unit.symbol()), (7.012, "pH"));
//! assert!(now_ns >= 900_000_000, "read after the 900 ms processing delay");
//! ```
#![forbid(unsafe_code)]

mod command;
mod driver;
pub mod reply;

use core::fmt;

pub use command::{
    COMPENSATION_RANGE_C, Calibration, Command, CommandBytes, EncodeError, MAX_COMMAND_LEN, Output,
};
pub use driver::{
    CalibrationState, ConfigError, EVENT_CAPACITY, EzoBus, EzoBusConfig, EzoEvent, EzoStats,
    I2cResult, I2cTransaction, ProbeConfig, QUEUE_CAPACITY, QueueError, Reading, ReadingFlags,
};
pub use reply::{
    Decoded, EzoError, Firmware, I2cFailure, MAX_REPLY_LEN, Reply, ReplyBytes, RestartReason,
    Stage, Values, decode,
};

/// One of the five EZO circuits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Circuit {
    /// EZO-pH.
    Ph,
    /// EZO-ORP (oxidation-reduction potential).
    Orp,
    /// EZO-EC (conductivity).
    Ec,
    /// EZO-DO (dissolved oxygen).
    Do,
    /// EZO-RTD (temperature).
    Rtd,
}

impl Circuit {
    /// All five, in index order.
    pub const ALL: [Circuit; 5] = [Self::Ph, Self::Orp, Self::Ec, Self::Do, Self::Rtd];

    /// Index 0 … 4 into per-circuit arrays.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Factory I2C address (each datasheet's front page).
    pub const fn default_address(self) -> u8 {
        match self {
            Self::Ph => 0x63,
            Self::Orp => 0x62,
            Self::Ec => 0x64,
            Self::Do => 0x61,
            Self::Rtd => 0x66,
        }
    }

    /// Short name, as in messages.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Ph => "pH",
            Self::Orp => "ORP",
            Self::Ec => "EC",
            Self::Do => "DO",
            Self::Rtd => "RTD",
        }
    }

    /// Device types the circuit's `i` reply may carry (`?I,<type>,<version>`; DO firmware
    /// writes `DO` or `D.O.`).
    pub const fn device_codes(self) -> &'static [&'static str] {
        match self {
            Self::Ph => &["pH"],
            Self::Orp => &["ORP"],
            Self::Ec => &["EC"],
            Self::Do => &["DO", "D.O."],
            Self::Rtd => &["RTD"],
        }
    }

    /// Whether the circuit takes `T` / `RT` temperature compensation (pH, EC, DO).
    pub const fn is_compensated(self) -> bool {
        matches!(self, Self::Ph | Self::Ec | Self::Do)
    }

    /// The quantities a reading of this circuit carries, in reply order.
    pub fn fields(self, ec: EcOutputs, do_: DoOutputs) -> FieldList {
        let mut list = FieldList {
            items: [Quantity::Ph; reply::MAX_FIELDS],
            len: 0,
        };
        let mut push = |q| {
            list.items[usize::from(list.len)] = q;
            list.len += 1;
        };
        match self {
            Self::Ph => push(Quantity::Ph),
            Self::Orp => push(Quantity::Orp),
            Self::Rtd => push(Quantity::Temperature),
            Self::Ec => {
                // Fixed order of the EC reply (EC datasheet, "Enable/disable parameters").
                for (on, q) in [
                    (ec.conductivity, Quantity::Conductivity),
                    (ec.tds, Quantity::Tds),
                    (ec.salinity, Quantity::Salinity),
                    (ec.specific_gravity, Quantity::SpecificGravity),
                ] {
                    if on {
                        push(q);
                    }
                }
            }
            Self::Do => {
                for (on, q) in [
                    (do_.mg_l, Quantity::DissolvedOxygen),
                    (do_.saturation, Quantity::OxygenSaturation),
                ] {
                    if on {
                        push(q);
                    }
                }
            }
        }
        list
    }
}

impl fmt::Display for Circuit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The ordered quantities of one reading reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldList {
    items: [Quantity; reply::MAX_FIELDS],
    len: u8,
}

impl FieldList {
    /// The quantities.
    pub fn as_slice(&self) -> &[Quantity] {
        &self.items[..usize::from(self.len)]
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// The EC circuit's enabled outputs (`O,EC|TDS|S|SG,1|0`). Firmware 2.10 and later enables
/// only EC by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EcOutputs {
    /// Conductivity, µS/cm.
    pub conductivity: bool,
    /// Total dissolved solids, ppm.
    pub tds: bool,
    /// Salinity, PSU.
    pub salinity: bool,
    /// Specific gravity (sea water).
    pub specific_gravity: bool,
}

impl Default for EcOutputs {
    /// EC only (the default of firmware ≥ 2.10).
    fn default() -> Self {
        Self {
            conductivity: true,
            tds: false,
            salinity: false,
            specific_gravity: false,
        }
    }
}

/// The DO circuit's enabled outputs (`O,mg|%,1|0`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DoOutputs {
    /// Dissolved oxygen, mg/L.
    pub mg_l: bool,
    /// Saturation, %.
    pub saturation: bool,
}

impl Default for DoOutputs {
    /// mg/L only.
    fn default() -> Self {
        Self {
            mg_l: true,
            saturation: false,
        }
    }
}

/// What a value measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Quantity {
    /// pH.
    Ph,
    /// Oxidation-reduction potential, mV.
    Orp,
    /// Conductivity at 25 °C (compensated), µS/cm.
    Conductivity,
    /// Total dissolved solids, ppm.
    Tds,
    /// Salinity, PSU.
    Salinity,
    /// Specific gravity, dimensionless.
    SpecificGravity,
    /// Dissolved oxygen, mg/L.
    DissolvedOxygen,
    /// Dissolved-oxygen saturation, %.
    OxygenSaturation,
    /// Temperature, °C.
    Temperature,
    /// A circuit's supply voltage (`Status`), V.
    SupplyVoltage,
}

impl Quantity {
    /// The unit values of this quantity are in.
    pub const fn unit(self) -> Unit {
        match self {
            Self::Ph => Unit::Ph,
            Self::Orp => Unit::Millivolt,
            Self::Conductivity => Unit::MicrosiemensPerCm,
            Self::Tds => Unit::Ppm,
            Self::Salinity => Unit::Psu,
            Self::SpecificGravity => Unit::Dimensionless,
            Self::DissolvedOxygen => Unit::MilligramPerLitre,
            Self::OxygenSaturation => Unit::Percent,
            Self::Temperature => Unit::Celsius,
            Self::SupplyVoltage => Unit::Volt,
        }
    }

    /// The circuit's physical range (inclusive); a value outside it is an error, never a
    /// reading (docs/probes.md, "Ranges").
    pub const fn range(self) -> (f64, f64) {
        match self {
            Self::Ph => (0.0, 14.0),
            Self::Orp => (-1019.9, 1019.9),
            Self::Conductivity | Self::Tds => (0.0, 500_000.0),
            Self::Salinity => (0.0, 42.0),
            Self::SpecificGravity => (1.0, 1.3),
            Self::DissolvedOxygen => (0.0, 100.0),
            Self::OxygenSaturation => (0.0, 400.0),
            Self::Temperature => COMPENSATION_RANGE_C,
            Self::SupplyVoltage => (0.0, 6.0),
        }
    }

    /// The circuit's stated accuracy at `value`, in the quantity's unit (datasheet front
    /// pages: pH ±0.002, ORP ±1 mV, EC ±2 %, DO ±0.05 mg/L, RTD ±(0.10 + 0.0017·|t|) °C);
    /// `None` for quantities the datasheets give none for. The probe's own settling, fouling
    /// and calibration come on top.
    pub fn accuracy(self, value: f64) -> Option<f64> {
        match self {
            Self::Ph => Some(0.002),
            Self::Orp => Some(1.0),
            Self::Conductivity => Some(0.02 * value.abs()),
            Self::DissolvedOxygen => Some(0.05),
            Self::Temperature => Some(0.10 + 0.0017 * value.abs()),
            _ => None,
        }
    }

    /// Name for messages.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Ph => "pH",
            Self::Orp => "ORP",
            Self::Conductivity => "conductivity",
            Self::Tds => "TDS",
            Self::Salinity => "salinity",
            Self::SpecificGravity => "specific gravity",
            Self::DissolvedOxygen => "dissolved oxygen",
            Self::OxygenSaturation => "oxygen saturation",
            Self::Temperature => "temperature",
            Self::SupplyVoltage => "supply voltage",
        }
    }
}

impl fmt::Display for Quantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Units of [`Reading`] values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Unit {
    /// pH (dimensionless, on the pH scale).
    Ph,
    /// mV.
    Millivolt,
    /// µS/cm.
    MicrosiemensPerCm,
    /// ppm.
    Ppm,
    /// Practical salinity units.
    Psu,
    /// No unit.
    Dimensionless,
    /// mg/L.
    MilligramPerLitre,
    /// %.
    Percent,
    /// °C.
    Celsius,
    /// V.
    Volt,
}

impl Unit {
    /// The unit's symbol (`"µS/cm"`, `"°C"`; empty when dimensionless).
    pub const fn symbol(self) -> &'static str {
        match self {
            Self::Ph => "pH",
            Self::Millivolt => "mV",
            Self::MicrosiemensPerCm => "µS/cm",
            Self::Ppm => "ppm",
            Self::Psu => "PSU",
            Self::Dimensionless => "",
            Self::MilligramPerLitre => "mg/L",
            Self::Percent => "%",
            Self::Celsius => "°C",
            Self::Volt => "V",
        }
    }
}

#[cfg(test)]
mod tests;
