//! Simulation side of pipebot: an emulator of the Atlas Scientific EZO circuits (pH, ORP,
//! EC, DO, RTD) at the level of their I2C command set, with probe physics. Never linked into
//! the robot's service.
//!
//! # The circuit
//! [`SimCircuit::write`] takes the command bytes exactly as written on the bus (ASCII,
//! case-insensitive) and [`SimCircuit::read`] answers as the datasheets' "I2C mode" pages say:
//! 254 until the command's processing delay has passed, then `1` and the reply text up to a
//! NUL (or `2` for a syntax error), then 255 ("no data") for every further read. The circuit
//! keeps its calibration (`Cal,?` tells how many points), its compensation temperature (`T`,
//! which `RT` also sets), the EC cell constant `K` and the EC/DO output selection (`O`) across
//! commands, as the real circuit keeps them in EEPROM. `Sleep` is not answered; any later
//! command wakes the circuit and is processed normally (the DO circuit on firmware 2.17
//! answered its waking command; I2C mode has no `*WA` message, that is UART only).
//!
//! # The probe ([`ProbeModel`])
//! The probe's signal settles to the water's truth ([`WaterState`], set by the caller, so the
//! simulation can vary it along the pipe) with a first-order lag (time constant tens of
//! seconds in flow), plus white noise, a slow linear drift, and per-probe errors that
//! calibration removes (pH: electrode offset and Nernst-slope error; EC: cell-constant error
//! and zero offset; DO: sensitivity and zero current; ORP and RTD: offset). The raw pH, EC
//! and DO depend on the water temperature the way the real sensors do — the Nernst slope
//! scales with absolute temperature, conductivity rises about 2 %/°C, the oxygen partial
//! pressure a galvanic probe senses is a saturation fraction of the temperature-dependent
//! solubility — and the circuit converts with *its* compensation temperature, so a reading
//! is right only when `RT`/`T` carried the water's temperature. A fouled probe is slow,
//! biased and wanders (never settles); a dry probe reads the out-of-water value (EC 0, DO air
//! saturation, pH and ORP erratic); a disconnected RTD reads −1023.
//!
//! # Faults ([`CircuitFault`])
//! Garbage bytes, a corrupt reply text, an absent circuit (address NACK), a circuit that
//! stays at 254, and a silent MCU (no report at all) — so the driver's error paths can be
//! driven in closed loop.
#![forbid(unsafe_code)]

mod physics;

use std::fmt::Write as _;

/// The five EZO circuits the emulator models. Defined here rather than taken from the
/// driver: the emulator is the independent side the driver is checked against, and the
/// simulation depends on no driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Circuit {
    /// EZO-pH.
    Ph,
    /// EZO-ORP.
    Orp,
    /// EZO-EC.
    Ec,
    /// EZO-DO.
    Do,
    /// EZO-RTD.
    Rtd,
}

impl Circuit {
    /// All five.
    pub const ALL: [Circuit; 5] = [Self::Ph, Self::Orp, Self::Ec, Self::Do, Self::Rtd];

    /// The factory I2C address (each datasheet's front page).
    pub const fn default_address(self) -> u8 {
        match self {
            Self::Ph => 0x63,
            Self::Orp => 0x62,
            Self::Ec => 0x64,
            Self::Do => 0x61,
            Self::Rtd => 0x66,
        }
    }

    /// The device code its `i` reply names (`?I,pH,2.16`).
    const fn device_code(self) -> &'static str {
        match self {
            Self::Ph => "pH",
            Self::Orp => "ORP",
            Self::Ec => "EC",
            Self::Do => "DO",
            Self::Rtd => "RTD",
        }
    }

    /// Whether the circuit takes `T` / `RT` temperature compensation (pH, EC, DO).
    const fn is_compensated(self) -> bool {
        matches!(self, Self::Ph | Self::Ec | Self::Do)
    }
}

impl std::fmt::Display for Circuit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Ph => "pH",
            Self::Orp => "ORP",
            Self::Ec => "EC",
            Self::Do => "DO",
            Self::Rtd => "RTD",
        })
    }
}

/// One I2C transaction the simulated MCU performs for the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum I2cTransaction<'a> {
    /// Write these bytes to the 7-bit address `addr` (no register byte).
    Write {
        /// 7-bit address.
        addr: u8,
        /// The command bytes.
        bytes: &'a [u8],
    },
    /// A plain read of `len` bytes from `addr`.
    Read {
        /// 7-bit address.
        addr: u8,
        /// Bytes to read.
        len: u8,
    },
}

/// How a transaction failed on the simulated bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum I2cFailure {
    /// No device acknowledged the address.
    AddressNack,
    /// A data byte was not acknowledged.
    DataNack,
    /// The transaction did not finish in time.
    BusTimeout,
    /// Any other bus error.
    Bus,
}

use physics::ProbeState;
pub use physics::{ProbeCondition, ProbeModel, WaterState, do_saturation_mg_l};

/// Response code: success.
const OK: u8 = 1;
/// Response code: syntax error.
const SYNTAX: u8 = 2;
/// Response code: still processing.
const PENDING: u8 = 254;
/// Response code: no data.
const NO_DATA: u8 = 255;

const MS: u64 = 1_000_000;

/// A fault injected into one circuit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CircuitFault {
    /// Works.
    #[default]
    None,
    /// Every read returns random bytes.
    Garbage,
    /// Replies carry a corrupt text with a success code (`1` then `7.0.1`).
    Corrupt,
    /// The address is not acknowledged (circuit absent or unpowered).
    Absent,
    /// Every read answers 254 (a hung circuit).
    Busy,
    /// The MCU never reports the transaction (see [`SimBus::transact`]).
    Silent,
}

/// What the simulated MCU reports for one transaction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SimResult {
    /// The write completed.
    Written,
    /// The read completed with these bytes.
    Read(Vec<u8>),
    /// Failed on the bus.
    Failed(I2cFailure),
}

#[derive(Debug, Clone)]
struct Pending {
    ready_ns: u64,
    code: u8,
    text: String,
}

/// pH calibration: the points' references and electrode potentials.
#[derive(Debug, Clone, Copy, Default)]
struct PhCal {
    /// (reference pH, electrode mV) of the mid point.
    mid: Option<(f64, f64)>,
    /// Acid-side slope factor, from the low point.
    acid: Option<f64>,
    /// Base-side slope factor, from the high point.
    base: Option<f64>,
}

/// EC calibration, on the compensated reading.
#[derive(Debug, Clone, Copy, Default)]
struct EcCal {
    dry: Option<f64>,
    single: Option<(f64, f64)>,
    low: Option<(f64, f64)>,
    high: Option<(f64, f64)>,
}

/// DO calibration: probe signal (saturation fraction) in air and in zero solution.
#[derive(Debug, Clone, Copy, Default)]
struct DoCal {
    air: Option<f64>,
    zero: Option<f64>,
}

/// One emulated EZO circuit with its probe.
#[derive(Debug, Clone)]
pub struct SimCircuit {
    circuit: Circuit,
    address: u8,
    probe: ProbeState,
    fault: CircuitFault,
    /// Compensation temperature, °C (`T`, `RT`).
    comp_temp_c: f64,
    /// EC cell constant set with `K`.
    k: f64,
    /// EC outputs: EC, TDS, S, SG.
    ec_outputs: [bool; 4],
    /// DO outputs: mg/L, %.
    do_outputs: [bool; 2],
    ph_cal: PhCal,
    ec_cal: EcCal,
    do_cal: DoCal,
    /// Offset of ORP and RTD calibrations.
    offset_cal: Option<f64>,
    asleep: bool,
    pending: Option<Pending>,
    /// Extra processing time on every command, ms (a slow circuit: the driver re-reads).
    extra_delay_ms: u32,
    firmware: &'static str,
    supply_v: f64,
    commands: u64,
}

/// The processing delay of a parsed command, ms (datasheets, I2C command pages).
fn delay_ms(circuit: Circuit, head: &str, args: Option<&str>) -> u32 {
    match (head, args, circuit) {
        ("r", _, Circuit::Ph | Circuit::Orp) => 900,
        ("r", _, _) => 600,
        ("rt", _, _) => 900,
        ("cal", Some("?" | "clear"), _) => 300,
        ("cal", _, Circuit::Ph | Circuit::Orp) => 900,
        ("cal", _, Circuit::Do) => 1300,
        ("cal", _, Circuit::Ec | Circuit::Rtd) => 600,
        _ => 300,
    }
}

impl SimCircuit {
    /// A circuit at its default address with `probe`, noise from `seed`.
    pub fn new(circuit: Circuit, probe: ProbeModel, seed: u64) -> Self {
        Self {
            circuit,
            address: circuit.default_address(),
            probe: ProbeState::new(circuit, probe, seed),
            fault: CircuitFault::None,
            comp_temp_c: if circuit == Circuit::Do { 20.0 } else { 25.0 },
            k: 1.0,
            ec_outputs: [true, false, false, false],
            do_outputs: [true, false],
            ph_cal: PhCal::default(),
            ec_cal: EcCal::default(),
            do_cal: DoCal::default(),
            offset_cal: None,
            asleep: false,
            pending: None,
            extra_delay_ms: 0,
            firmware: "2.16",
            supply_v: 5.038,
            commands: 0,
        }
    }

    /// The circuit kind.
    pub fn circuit(&self) -> Circuit {
        self.circuit
    }

    /// Its I2C address.
    pub fn address(&self) -> u8 {
        self.address
    }

    /// Injects (or clears, with `None`) a fault.
    pub fn set_fault(&mut self, fault: CircuitFault) {
        self.fault = fault;
    }

    /// The injected fault.
    pub fn fault(&self) -> CircuitFault {
        self.fault
    }

    /// Changes the probe's condition (clean, fouled, dry, disconnected).
    pub fn set_condition(&mut self, condition: ProbeCondition) {
        self.probe.model.condition = condition;
    }

    /// The probe model.
    pub fn probe(&self) -> &ProbeModel {
        &self.probe.model
    }

    /// Extra processing time on every command, ms.
    pub fn set_extra_delay_ms(&mut self, ms: u32) {
        self.extra_delay_ms = ms;
    }

    /// Whether the circuit is asleep.
    pub fn is_asleep(&self) -> bool {
        self.asleep
    }

    /// The stored compensation temperature, °C.
    pub fn compensation_temp_c(&self) -> f64 {
        self.comp_temp_c
    }

    /// Commands received (syntax errors included).
    pub fn commands(&self) -> u64 {
        self.commands
    }

    /// Moves the probe's physics on to `now_ns` in `water`.
    pub fn advance(&mut self, now_ns: u64, water: &WaterState) {
        self.probe.advance(now_ns, water);
    }

    /// What the circuit would report now with `comp_temp_c` as compensation (the primary
    /// quantity, calibration applied, noise included; advances the noise sequence).
    fn measure(&mut self, water: &WaterState) -> Option<f64> {
        let tc = self.comp_temp_c;
        let v = match self.circuit {
            Circuit::Ph => {
                let e = self.probe.ph_electrode_mv(water);
                ph_from_mv(&self.ph_cal, e, tc)
            }
            Circuit::Orp => self.probe.orp_mv(water) + self.offset_cal.unwrap_or(0.0),
            Circuit::Rtd => {
                let t = self.probe.rtd_c(water)?;
                t + self.offset_cal.unwrap_or(0.0)
            }
            Circuit::Ec => {
                let raw = self.probe.ec_raw(water) * self.k / self.probe.model.cell_constant;
                let comp = raw / (1.0 + physics::EC_ALPHA * (tc - 25.0));
                ec_calibrated(&self.ec_cal, comp)
            }
            Circuit::Do => {
                let s = self.probe.do_signal(water);
                let z = self.do_cal.zero.unwrap_or(0.0);
                let sens = self.do_cal.air.map_or(1.0, |a| a - z);
                let sat = (s - z) / sens;
                sat * do_saturation_mg_l(tc)
            }
        };
        Some(v)
    }

    /// The raw signal calibrations are computed from (before calibration), with noise.
    fn raw_for_cal(&mut self, water: &WaterState) -> f64 {
        match self.circuit {
            Circuit::Ph => self.probe.ph_electrode_mv(water),
            Circuit::Orp => self.probe.orp_mv(water),
            Circuit::Rtd => self.probe.rtd_c(water).unwrap_or(physics::RTD_NO_PROBE),
            Circuit::Ec => {
                let raw = self.probe.ec_raw(water) * self.k / self.probe.model.cell_constant;
                raw / (1.0 + physics::EC_ALPHA * (self.comp_temp_c - 25.0))
            }
            Circuit::Do => self.probe.do_signal(water),
        }
    }

    fn cal_points(&self) -> u8 {
        match self.circuit {
            Circuit::Ph => {
                let c = &self.ph_cal;
                c.mid.is_some() as u8 + c.acid.is_some() as u8 + c.base.is_some() as u8
            }
            Circuit::Ec => {
                let c = &self.ec_cal;
                if c.low.is_some() && c.high.is_some() {
                    2
                } else if c.single.is_some() || c.low.is_some() || c.high.is_some() {
                    1
                } else {
                    0
                }
            }
            Circuit::Do => self.do_cal.air.is_some() as u8 + self.do_cal.zero.is_some() as u8,
            Circuit::Orp | Circuit::Rtd => self.offset_cal.is_some() as u8,
        }
    }

    fn reading_text(&mut self, water: &WaterState) -> String {
        let Some(v) = self.measure(water) else {
            return format!("{:.3}", physics::RTD_NO_PROBE);
        };
        match self.circuit {
            Circuit::Ph => format!("{:.3}", v.clamp(0.001, 14.0)),
            Circuit::Orp => format!("{:.1}", v.clamp(-1019.9, 1019.9)),
            Circuit::Rtd => format!("{:.3}", v.clamp(-126.0, 1254.0)),
            Circuit::Ec => {
                let ec = v.max(0.0);
                let mut out = String::new();
                let fields = [
                    ec,
                    ec * 0.54,
                    // Approximations (not PSS-78): sea water 53 mS/cm ≈ 34 PSU, SG 1.025.
                    (ec * 0.000_64).min(42.0),
                    1.0 + 0.000_75 * (ec * 0.000_64).min(42.0),
                ];
                for (i, (&on, v)) in self.ec_outputs.iter().zip(fields).enumerate() {
                    if !on {
                        continue;
                    }
                    if !out.is_empty() {
                        out.push(',');
                    }
                    let _ = match i {
                        0 | 1 if v >= 10_000.0 => write!(out, "{v:.0}"),
                        0 | 1 if v >= 100.0 => write!(out, "{v:.1}"),
                        0 | 1 => write!(out, "{v:.2}"),
                        2 => write!(out, "{v:.2}"),
                        _ => write!(out, "{v:.3}"),
                    };
                }
                out
            }
            Circuit::Do => {
                let mg = v.max(0.0);
                let pct = 100.0 * mg / do_saturation_mg_l(self.comp_temp_c);
                match self.do_outputs {
                    [true, true] => format!("{mg:.2},{pct:.1}"),
                    [false, true] => format!("{pct:.1}"),
                    _ => format!("{mg:.2}"),
                }
            }
        }
    }

    /// Takes a command written to the circuit at `now_ns` in `water`.
    pub fn write(&mut self, now_ns: u64, bytes: &[u8], water: &WaterState) {
        self.advance(now_ns, water);
        self.commands += 1;
        // Any command wakes a sleeping circuit, and is processed.
        self.asleep = false;
        let text = std::str::from_utf8(bytes)
            .unwrap_or("\u{fffd}")
            .to_ascii_lowercase();
        let (head, args) = match text.split_once(',') {
            Some((h, a)) => (h.to_owned(), Some(a.to_owned())),
            None => (text.clone(), None),
        };
        let result = self.execute(&head, args.as_deref(), water);
        if head == "sleep" && result.is_ok() {
            self.asleep = true;
            self.pending = None;
            return;
        }
        let (code, text) = match result {
            Ok(t) => (OK, t),
            Err(()) => (SYNTAX, String::new()),
        };
        let delay = if code == OK {
            delay_ms(self.circuit, &head, args.as_deref())
        } else {
            300
        } + self.extra_delay_ms;
        self.pending = Some(Pending {
            ready_ns: now_ns + u64::from(delay) * MS,
            code,
            text,
        });
    }

    fn execute(
        &mut self,
        head: &str,
        args: Option<&str>,
        water: &WaterState,
    ) -> Result<String, ()> {
        let c = self.circuit;
        let compensated = c.is_compensated();
        let num = |s: &str| -> Result<f64, ()> {
            let v: f64 = s.parse().map_err(|_| ())?;
            if v.is_finite() { Ok(v) } else { Err(()) }
        };
        // A compensation temperature outside the RTD's range is refused (our assumption: the
        // datasheets do not say).
        let temp = |s: &str| {
            num(s).and_then(|t| {
                if (-126.0..=1254.0).contains(&t) {
                    Ok(t)
                } else {
                    Err(())
                }
            })
        };
        match (head, args) {
            ("r", None) => Ok(self.reading_text(water)),
            ("rt", Some(t)) if compensated => {
                self.comp_temp_c = temp(t)?;
                Ok(self.reading_text(water))
            }
            ("t", Some("?")) if compensated => Ok(format!("?T,{:.2}", self.comp_temp_c)),
            ("t", Some(t)) if compensated => {
                self.comp_temp_c = temp(t)?;
                Ok(String::new())
            }
            ("k", Some("?")) if c == Circuit::Ec => Ok(format!("?K,{:.2}", self.k)),
            ("k", Some(k)) if c == Circuit::Ec => {
                let k = num(k)?;
                if !(0.01..=10.0).contains(&k) {
                    return Err(());
                }
                self.k = k;
                Ok(String::new())
            }
            ("o", Some(a)) if matches!(c, Circuit::Ec | Circuit::Do) => self.set_output(a),
            ("i", None) => Ok(format!("?I,{},{}", c.device_code(), self.firmware)),
            ("status", None) => Ok(format!("?Status,P,{:.3}", self.supply_v)),
            ("sleep", None) => Ok(String::new()),
            ("cal", a) => self.calibrate(a, water),
            _ => Err(()),
        }
    }

    fn set_output(&mut self, a: &str) -> Result<String, ()> {
        let (name, on) = a.split_once(',').ok_or(())?;
        let on = match on {
            "1" => true,
            "0" => false,
            _ => return Err(()),
        };
        let slot = match (self.circuit, name) {
            (Circuit::Ec, "ec") => &mut self.ec_outputs[0],
            (Circuit::Ec, "tds") => &mut self.ec_outputs[1],
            (Circuit::Ec, "s") => &mut self.ec_outputs[2],
            (Circuit::Ec, "sg") => &mut self.ec_outputs[3],
            (Circuit::Do, "mg") => &mut self.do_outputs[0],
            (Circuit::Do, "%") => &mut self.do_outputs[1],
            _ => return Err(()),
        };
        *slot = on;
        Ok(String::new())
    }

    fn calibrate(&mut self, args: Option<&str>, water: &WaterState) -> Result<String, ()> {
        let num = |s: &str| -> Result<f64, ()> {
            let v: f64 = s.parse().map_err(|_| ())?;
            if v.is_finite() { Ok(v) } else { Err(()) }
        };
        match args {
            Some("?") => return Ok(format!("?Cal,{}", self.cal_points())),
            Some("clear") => {
                self.ph_cal = PhCal::default();
                self.ec_cal = EcCal::default();
                self.do_cal = DoCal::default();
                self.offset_cal = None;
                return Ok(String::new());
            }
            _ => {}
        }
        let raw = self.raw_for_cal(water);
        let tc = self.comp_temp_c;
        match (self.circuit, args) {
            (Circuit::Ph, Some(a)) => {
                let (point, v) = a.split_once(',').ok_or(())?;
                let v = num(v)?;
                if !(0.0..=14.0).contains(&v) {
                    return Err(());
                }
                let nernst = physics::nernst_mv_per_ph(tc);
                match point {
                    "mid" => {
                        // A new mid point clears the others (pH datasheet).
                        self.ph_cal = PhCal {
                            mid: Some((v, raw)),
                            ..PhCal::default()
                        };
                    }
                    "low" | "high" => {
                        let (vm, em) = self.ph_cal.mid.unwrap_or((7.0, 0.0));
                        if (v - vm).abs() < 0.5 || (point == "low") != (v < vm) {
                            return Err(());
                        }
                        let g = (raw - em) / (nernst * (vm - v));
                        if !(0.3..=2.0).contains(&g) {
                            return Err(());
                        }
                        if point == "low" {
                            self.ph_cal.acid = Some(g);
                        } else {
                            self.ph_cal.base = Some(g);
                        }
                    }
                    _ => return Err(()),
                }
            }
            (Circuit::Ec, Some("dry")) => self.ec_cal.dry = Some(raw),
            (Circuit::Ec, Some(a)) => {
                let (point, v) = match a.split_once(',') {
                    Some((p, v)) => (p, num(v)?),
                    None => ("single", num(a)?),
                };
                if v <= 0.0 {
                    return Err(());
                }
                match point {
                    "single" => {
                        self.ec_cal.single = Some((raw, v));
                        self.ec_cal.low = None;
                        self.ec_cal.high = None;
                    }
                    "low" => self.ec_cal.low = Some((raw, v)),
                    "high" => self.ec_cal.high = Some((raw, v)),
                    _ => return Err(()),
                }
            }
            (Circuit::Do, None) => self.do_cal.air = Some(raw),
            (Circuit::Do, Some("0")) => self.do_cal.zero = Some(raw),
            (Circuit::Orp | Circuit::Rtd, Some(a)) => {
                let v = num(a)?;
                if raw == physics::RTD_NO_PROBE {
                    return Err(());
                }
                self.offset_cal = Some(v - raw);
            }
            _ => return Err(()),
        }
        Ok(String::new())
    }

    /// Answers a read of `len` bytes at `now_ns`.
    pub fn read(&mut self, now_ns: u64, len: usize, rng_bytes: &mut impl FnMut() -> u8) -> Vec<u8> {
        let len = len.max(1);
        match self.fault {
            CircuitFault::Garbage => return (0..len).map(|_| rng_bytes()).collect(),
            CircuitFault::Busy => return vec![PENDING],
            _ => {}
        }
        if self.asleep {
            return vec![NO_DATA];
        }
        let Some(p) = self.pending.as_ref() else {
            return vec![NO_DATA];
        };
        if now_ns < p.ready_ns {
            return vec![PENDING];
        }
        let p = self.pending.take().unwrap_or(Pending {
            ready_ns: 0,
            code: NO_DATA,
            text: String::new(),
        });
        let mut out = vec![p.code];
        if p.code == OK {
            if self.fault == CircuitFault::Corrupt {
                out.extend_from_slice(b"7.0.1");
            } else {
                out.extend_from_slice(p.text.as_bytes());
            }
        }
        out.push(0);
        // The circuit clocks out as many bytes as the master asks for: NUL padding.
        out.resize(len.max(out.len()), 0);
        out.truncate(len);
        out
    }
}

fn ph_from_mv(cal: &PhCal, e: f64, tc: f64) -> f64 {
    let (vm, em) = cal.mid.unwrap_or((7.0, 0.0));
    let nernst = physics::nernst_mv_per_ph(tc);
    // Two-point: the one measured slope serves both sides.
    let acid = cal.acid.or(cal.base).unwrap_or(1.0);
    let base = cal.base.or(cal.acid).unwrap_or(1.0);
    // A potential above the mid point's is the acid side (E falls as pH rises).
    let g = if e > em { acid } else { base };
    vm - (e - em) / (nernst * g)
}

fn ec_calibrated(cal: &EcCal, comp: f64) -> f64 {
    let zero = cal.dry.unwrap_or(0.0);
    if let (Some((rl, vl)), Some((rh, vh))) = (cal.low, cal.high)
        && (rh - rl).abs() > f64::EPSILON
    {
        return vl + (comp - rl) * (vh - vl) / (rh - rl);
    }
    let point = cal.single.or(cal.high).or(cal.low);
    match point {
        Some((r, v)) if (r - zero).abs() > f64::EPSILON => (comp - zero) * v / (r - zero),
        _ => comp - zero,
    }
}

/// The five circuits on one simulated I2C bus behind the MCU, in the water.
#[derive(Debug, Clone)]
pub struct SimBus {
    circuits: Vec<SimCircuit>,
    water: WaterState,
    rng: pipebot_core::SplitMix64,
    transactions: u64,
}

impl SimBus {
    /// All five circuits at their default addresses with typical probes, in `water`.
    pub fn new(water: WaterState, seed: u64) -> Self {
        let circuits = Circuit::ALL
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                SimCircuit::new(c, ProbeModel::typical(c), seed ^ ((i as u64 + 1) * 0x9E37))
            })
            .collect();
        Self {
            circuits,
            water,
            rng: pipebot_core::SplitMix64::new(seed ^ 0xB05),
            transactions: 0,
        }
    }

    /// The water the probes are in (changes take effect through the probes' lag).
    pub fn set_water(&mut self, water: WaterState) {
        self.water = water;
    }

    /// The water state.
    pub fn water(&self) -> &WaterState {
        &self.water
    }

    /// The circuit of kind `c`.
    pub fn circuit_mut(&mut self, c: Circuit) -> &mut SimCircuit {
        let i = self
            .circuits
            .iter()
            .position(|s| s.circuit == c)
            .unwrap_or(0);
        &mut self.circuits[i]
    }

    /// The circuit of kind `c`.
    pub fn circuit(&self, c: Circuit) -> &SimCircuit {
        let i = self
            .circuits
            .iter()
            .position(|s| s.circuit == c)
            .unwrap_or(0);
        &self.circuits[i]
    }

    /// Replaces the circuit of the same kind.
    pub fn replace(&mut self, circuit: SimCircuit) {
        let c = circuit.circuit;
        *self.circuit_mut(c) = circuit;
    }

    /// Transactions performed.
    pub fn transactions(&self) -> u64 {
        self.transactions
    }

    /// Moves every probe on to `now_ns`.
    pub fn advance(&mut self, now_ns: u64) {
        for c in &mut self.circuits {
            c.advance(now_ns, &self.water);
        }
    }

    /// Performs one transaction at `now_ns`; `None` when the MCU stays silent (a
    /// [`CircuitFault::Silent`] circuit).
    pub fn transact(&mut self, now_ns: u64, t: &I2cTransaction) -> Option<SimResult> {
        self.transactions += 1;
        let addr = match t {
            I2cTransaction::Write { addr, .. } | I2cTransaction::Read { addr, .. } => *addr,
        };
        let water = self.water;
        let rng = &mut self.rng;
        let Some(c) = self.circuits.iter_mut().find(|c| c.address == addr) else {
            return Some(SimResult::Failed(I2cFailure::AddressNack));
        };
        match c.fault {
            CircuitFault::Silent => return None,
            CircuitFault::Absent => return Some(SimResult::Failed(I2cFailure::AddressNack)),
            _ => {}
        }
        Some(match t {
            I2cTransaction::Write { bytes, .. } => {
                c.write(now_ns, bytes, &water);
                SimResult::Written
            }
            I2cTransaction::Read { len, .. } => {
                c.advance(now_ns, &water);
                SimResult::Read(c.read(now_ns, usize::from(*len), &mut || rng.next_u64() as u8))
            }
        })
    }
}
