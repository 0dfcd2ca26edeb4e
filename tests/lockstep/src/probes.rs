//! The water-quality probes and the line-pressure transducer in lockstep: the EZO emulator
//! ([`pipebot_sim_ezo::SimBus`]) in water that varies along the robot's true arc length, the
//! real EZO driver ([`pipebot_ezo::EzoBus`]) stepped in simulated time with the Mega's I²C
//! timing, its readings turned into the `ProbeReading`s the node publishes, and the plant's
//! line pressure through the real transducer conversion ([`pipebot_pressure`]) as
//! `PressureSample`s.
//!
//! The circuits run on a clock of their own ([`SimProbes::ezo_ns`]: the mission's plus an
//! offset) so that their bench calibration and a soak in the main's water take place before
//! the mission without the plant running through them.

use pipebot_config::{Config, ProbeCalibrations};
use pipebot_ezo::{
    Calibration as K, CalibrationState, Circuit, Command, EzoBus, EzoBusConfig, EzoError, EzoEvent,
    I2cFailure, I2cResult, I2cTransaction, Reading,
};
use pipebot_msgs::{
    FixedStr, PROBE_FLAG_OUT_OF_SPEC, PROBE_FLAG_TEMP_COMPENSATED, PressureSample, ProbeReading,
    ProbeStatus, Quantity,
};
use pipebot_pressure::{PressureConfig, PressureSensor};
use pipebot_sim_ezo::{ProbeCondition, SimBus, SimResult, WaterState};
use pipebot_vmcu::{PressureParams, WaterProfile, raw_transaction_us};

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

/// The wall-clock time the bench calibration is recorded at: 2026-12-22T16:39:14Z, two days
/// before [`NOW_UNIX_S`].
pub const CALIBRATED_UNIX_S: u64 = 1_797_957_554;
/// The wall-clock "now" of the simulated mission, for the calibrations' ages.
pub const NOW_UNIX_S: u64 = 1_798_130_354;

/// The MCU's report of a transaction reaches the host this long after the bus finished
/// (a frame on the serial link), ns.
const LINK_NS: u64 = MS;

/// What the probes of a simulated mission are in, and how they are.
#[derive(Debug, Clone)]
pub struct ProbeOptions {
    /// The water along the route, by the robot's **true** arc length (the plant's `s_m`).
    pub water: WaterProfile,
    /// Circuits whose probe is fouled for the whole mission (after the calibration).
    pub fouled: Vec<pipebot_sim_ezo::Circuit>,
    /// Seed of the probes' noise.
    pub seed: u64,
    /// Seconds the probes soak in the water at A before the mission, after the calibration.
    pub soak_s: u64,
}

impl Default for ProbeOptions {
    fn default() -> Self {
        Self {
            water: WaterProfile::default(),
            fouled: Vec::new(),
            seed: 1,
            soak_s: 300,
        }
    }
}

/// The bus message's quantity of a driver quantity (the secondary outputs have none).
fn msg_quantity(q: pipebot_ezo::Quantity) -> Option<Quantity> {
    use pipebot_ezo::Quantity as D;
    match q {
        D::Ph => Some(Quantity::Ph),
        D::Orp => Some(Quantity::Orp),
        D::Conductivity => Some(Quantity::Conductivity),
        D::DissolvedOxygen => Some(Quantity::DissolvedOxygen),
        D::Temperature => Some(Quantity::Temperature),
        _ => None,
    }
}

fn circuit_quantity(c: Circuit) -> Quantity {
    match c {
        Circuit::Ph => Quantity::Ph,
        Circuit::Orp => Quantity::Orp,
        Circuit::Ec => Quantity::Conductivity,
        Circuit::Do => Quantity::DissolvedOxygen,
        Circuit::Rtd => Quantity::Temperature,
    }
}

/// The reading's status of a driver error, as the node reports it.
fn error_status(e: &EzoError) -> ProbeStatus {
    match e {
        EzoError::NoProbe { .. } => ProbeStatus::NoProbe,
        EzoError::Timeout { .. } | EzoError::StillProcessing { .. } => ProbeStatus::Timeout,
        EzoError::Syntax { .. } => ProbeStatus::Syntax,
        EzoError::OutOfRange { .. } => ProbeStatus::OutOfRange,
        EzoError::Bus { failure, .. } if *failure == I2cFailure::AddressNack => {
            ProbeStatus::NoProbe
        }
        EzoError::Bus { .. } => ProbeStatus::BusError,
        EzoError::LinkDown { .. } => ProbeStatus::LinkDown,
        _ => ProbeStatus::Garbage,
    }
}

/// The probes, the driver and the transducer of one simulated robot.
pub struct SimProbes {
    sim: SimBus,
    bus: EzoBus,
    water: WaterProfile,
    pressure: PressureSensor,
    pressure_params: PressureParams,
    /// EZO time minus mission time, ns.
    offset_ns: u64,
    /// The MCU's report of the transaction in progress: when it reaches the host, and what.
    report: Option<(u64, Option<SimResult>)>,
    next_water_ns: u64,
    cycle_ns: u64,
    next_cycle_ns: u64,
    cycle: u32,
    pressure_period_ns: u64,
    next_pressure_ns: u64,
    pressure_index: u16,
    /// The calibration record the bench calibration wrote.
    pub calibrations: ProbeCalibrations,
    /// Readings and faults turned into bus messages so far.
    pub readings: u64,
    /// Of them, faults.
    pub faults: u64,
}

impl SimProbes {
    /// The probes of `config`'s `[probes]` in `opts.water`, calibrated on the bench (pH
    /// 7/4/10, EC dry/84/1413 µS/cm, DO zero and air, ORP 225 mV, RTD 25 °C) and soaked in
    /// the water at A for `opts.soak_s`.
    ///
    /// # Panics
    /// When the driver refuses the configuration or a calibration fails (a setup error).
    pub fn new(config: &Config, opts: &ProbeOptions) -> Self {
        let p = &config.probes;
        let mut ezo = EzoBusConfig {
            reply_timeout_ms: p.reply_timeout_ms as u32,
            ..EzoBusConfig::default()
        };
        for c in Circuit::ALL {
            ezo.probes[c.index()].enabled = p.fitted.iter().any(|k| k == circuit_quantity(c).key());
        }
        let mut me = Self {
            sim: SimBus::new(opts.water.at(0.0), opts.seed),
            bus: EzoBus::new(ezo).expect("the EZO driver's configuration"),
            water: opts.water.clone(),
            pressure: PressureSensor::new(PressureConfig {
                full_scale_kpa: p.pressure_full_scale_kpa,
                ..PressureConfig::default()
            })
            .expect("the transducer's configuration"),
            pressure_params: PressureParams {
                full_scale_kpa: p.pressure_full_scale_kpa,
                ..PressureParams::default()
            },
            offset_ns: 0,
            report: None,
            next_water_ns: 0,
            cycle_ns: (p.cycle_s * 1e9) as u64,
            next_cycle_ns: 0,
            cycle: 0,
            pressure_period_ns: u64::from(p.pressure_period_ms) * MS,
            next_pressure_ns: 0,
            pressure_index: 0,
            calibrations: ProbeCalibrations::default(),
            readings: 0,
            faults: 0,
        };
        me.calibrate();
        for &c in &opts.fouled {
            me.sim
                .circuit_mut(c)
                .set_condition(ProbeCondition::fouled(c));
        }
        let a = opts.water.at(0.0);
        me.sim.set_water(a);
        me.wait(opts.soak_s);
        me
    }

    /// The circuits' clock at mission time `t_ns`.
    pub fn ezo_ns(&self, t_ns: u64) -> u64 {
        t_ns + self.offset_ns
    }

    /// The water at true arc length `s_m`.
    pub fn water_at(&self, s_m: f64) -> WaterState {
        self.water.at(s_m)
    }

    /// The emulated circuits.
    pub fn sim(&self) -> &SimBus {
        &self.sim
    }

    /// The driver.
    pub fn driver(&self) -> &EzoBus {
        &self.bus
    }

    /// Moves the circuits' clock on by `seconds` (before the mission).
    fn wait(&mut self, seconds: u64) {
        for _ in 0..seconds {
            self.offset_ns += S;
            self.sim.advance(self.offset_ns);
        }
    }

    /// Runs the driver until idle, off the mission's clock (the bench).
    fn run_idle(&mut self) -> Vec<EzoEvent> {
        let mut events = Vec::new();
        let end = self.offset_ns + 120 * S;
        while !self.bus.is_idle() {
            assert!(self.offset_ns < end, "the EZO bus never went idle");
            let now = self.offset_ns;
            self.transact(now);
            if let Some((at, r)) = self.report.take() {
                self.offset_ns = self.offset_ns.max(at);
                deliver(&mut self.bus, at, r);
            } else {
                self.offset_ns += 5 * MS;
            }
            events.extend(std::iter::from_fn(|| self.bus.pop_event()));
        }
        self.sim.advance(self.offset_ns);
        events
    }

    /// One transaction of the driver at `now` (EZO ns), performed on the emulated bus; its
    /// report is due when the Mega's TWI at 100 kHz would have finished, plus the link.
    fn transact(&mut self, now: u64) {
        if self.report.is_some() {
            return;
        }
        let Some(t) = self.bus.poll(now) else { return };
        let (tx, bytes) = match &t {
            I2cTransaction::Write { addr, bytes } => (
                pipebot_sim_ezo::I2cTransaction::Write {
                    addr: *addr,
                    bytes: bytes.as_bytes(),
                },
                bytes.as_bytes().len(),
            ),
            I2cTransaction::Read { addr, len } => (
                pipebot_sim_ezo::I2cTransaction::Read {
                    addr: *addr,
                    len: *len,
                },
                usize::from(*len),
            ),
        };
        let result = self.sim.transact(now, &tx);
        let moved = match result {
            Some(SimResult::Failed(_)) => 0,
            _ => bytes,
        };
        let done = now + raw_transaction_us(moved) * 1000 + LINK_NS;
        // A silent MCU never reports: the driver's timeout runs.
        self.report = result.map(|r| (done, Some(r)));
    }

    fn command(&mut self, c: Circuit, cmd: Command) {
        self.bus
            .submit(c, cmd)
            .expect("the driver takes the command");
        let ev = self.run_idle();
        for e in &ev {
            if let EzoEvent::Failed(e) = e {
                panic!("bench calibration: {c:?} {cmd:?} failed: {e}");
            }
        }
    }

    fn set_water(&mut self, f: impl FnOnce(&mut WaterState)) {
        let mut w = *self.sim.water();
        f(&mut w);
        self.sim.set_water(w);
    }

    fn record(&mut self, c: Circuit, point: &str, value: f64) {
        self.command(c, Command::Calibrate(K::Query));
        let points = match self.bus.calibration(c) {
            CalibrationState::Points(n) => n,
            CalibrationState::Unknown => panic!("{c:?}: no Cal,? answer"),
        };
        self.calibrations.record(
            circuit_quantity(c).key(),
            point,
            value,
            points,
            CALIBRATED_UNIX_S,
        );
    }

    fn fitted(&self, c: Circuit) -> bool {
        self.bus.config().probes[c.index()].enabled
    }

    /// The bench calibration, through the driver, recorded as `pipebot probe calibrate` does.
    fn calibrate(&mut self) {
        self.set_water(|w| w.temp_c = 25.0);
        if self.fitted(Circuit::Ph) {
            for (ph, cal, point) in [
                (7.0, K::PhMid(7.0), "mid"),
                (4.0, K::PhLow(4.0), "low"),
                (10.0, K::PhHigh(10.0), "high"),
            ] {
                self.set_water(|w| w.ph = ph);
                self.wait(300);
                self.command(Circuit::Ph, Command::Calibrate(cal));
                self.record(Circuit::Ph, point, ph);
            }
        }
        if self.fitted(Circuit::Ec) {
            let ec = pipebot_sim_ezo::Circuit::Ec;
            self.sim.circuit_mut(ec).set_condition(ProbeCondition::Dry);
            self.wait(120);
            self.command(Circuit::Ec, Command::Calibrate(K::EcDry));
            self.record(Circuit::Ec, "dry", 0.0);
            self.sim
                .circuit_mut(ec)
                .set_condition(ProbeCondition::Clean);
            for (v, cal, point) in [
                (84.0, K::EcLow(84.0), "low"),
                (1413.0, K::EcHigh(1413.0), "high"),
            ] {
                self.set_water(|w| w.ec_us_cm = v);
                self.wait(120);
                self.command(Circuit::Ec, Command::Calibrate(cal));
                self.record(Circuit::Ec, point, v);
            }
        }
        if self.fitted(Circuit::Do) {
            let d = pipebot_sim_ezo::Circuit::Do;
            self.set_water(|w| w.do_mg_l = 0.0);
            self.wait(300);
            self.command(Circuit::Do, Command::Calibrate(K::DoZero));
            self.record(Circuit::Do, "zero", 0.0);
            self.sim.circuit_mut(d).set_condition(ProbeCondition::Dry);
            self.wait(300);
            self.command(Circuit::Do, Command::Calibrate(K::DoAtmospheric));
            self.record(Circuit::Do, "atmospheric", 0.0);
            self.sim.circuit_mut(d).set_condition(ProbeCondition::Clean);
        }
        if self.fitted(Circuit::Orp) {
            self.set_water(|w| w.orp_mv = 225.0);
            self.wait(300);
            self.command(Circuit::Orp, Command::Calibrate(K::Orp(225.0)));
            self.record(Circuit::Orp, "single", 225.0);
        }
        if self.fitted(Circuit::Rtd) {
            self.command(Circuit::Rtd, Command::Calibrate(K::Rtd(25.0)));
            self.record(Circuit::Rtd, "single", 25.0);
        }
    }

    /// One step at mission time `t_ns` with the robot at true arc length `true_s_m` and the
    /// line at `line_kpa`: the reading cycles and the transducer's samples due, each handed to
    /// `reading` / `pressure` as the node would publish it (stamps on the mission's clock).
    pub fn step(
        &mut self,
        t_ns: u64,
        true_s_m: f64,
        line_kpa: f64,
        mut reading: impl FnMut(ProbeReading),
        mut pressure: impl FnMut(PressureSample),
    ) {
        let now = self.ezo_ns(t_ns);
        if now >= self.next_water_ns {
            // The probes see the water where the robot is (updated every 100 ms, as the
            // virtual MCU does).
            self.next_water_ns = now + 100 * MS;
            self.sim.set_water(self.water.at(true_s_m));
            self.sim.advance(now);
        }
        if now >= self.next_cycle_ns && !self.bus.cycle_running() {
            self.next_cycle_ns = now + self.cycle_ns;
            if self.bus.start_cycle().is_ok() {
                self.cycle = self.cycle.wrapping_add(1);
            }
        }
        // The report due by now, then the next transaction (one per step: the transaction
        // starts at this step's time, and it and its report take over a millisecond).
        if let Some((at, _)) = self.report
            && at <= now
        {
            let (at, r) = self.report.take().expect("checked");
            deliver(&mut self.bus, at, r);
        }
        self.transact(now);
        while let Some(e) = self.bus.pop_event() {
            if let Some(r) = self.to_reading(&e, t_ns) {
                self.readings += 1;
                if r.status.get() != Some(ProbeStatus::Ok) {
                    self.faults += 1;
                }
                reading(r);
            }
        }
        if self.pressure_period_ns > 0 && now >= self.next_pressure_ns {
            self.next_pressure_ns = now + self.pressure_period_ns;
            let counts = self.pressure_params.counts(line_kpa);
            let mut s = PressureSample {
                counts,
                index: self.pressure_index,
                ..PressureSample::default()
            };
            self.pressure_index = self.pressure_index.wrapping_add(1);
            s.header.stamp_ns = t_ns;
            match self.pressure.convert(counts) {
                Ok(r) => {
                    s.pressure_kpa = r.kpa;
                    s.status = ProbeStatus::Ok.into();
                    if r.under_range || r.over_range {
                        s.flags = PROBE_FLAG_OUT_OF_SPEC;
                    }
                }
                Err(_) => s.status = ProbeStatus::SensorFault.into(),
            }
            pressure(s);
        }
    }

    /// A driver event as the node publishes it (`None`: not a reading of a primary quantity).
    fn to_reading(&self, e: &EzoEvent, t_ns: u64) -> Option<ProbeReading> {
        let mut r = ProbeReading {
            cycle: self.cycle,
            calibration_points: 255,
            ..ProbeReading::default()
        };
        match e {
            EzoEvent::Reading(Reading {
                quantity,
                value,
                stamp_ns,
                flags,
                ..
            }) => {
                r.quantity = msg_quantity(*quantity)?.into();
                r.value = *value;
                r.header.stamp_ns = stamp_ns.saturating_sub(self.offset_ns);
                r.status = ProbeStatus::Ok.into();
                if flags.temperature_compensated {
                    r.flags |= PROBE_FLAG_TEMP_COMPENSATED;
                }
                r.compensation_c = flags.compensation_temp_c.unwrap_or(0.0) as f32;
                if let CalibrationState::Points(n) = flags.calibration {
                    r.calibration_points = n;
                }
            }
            EzoEvent::Failed(err) => {
                r.quantity = circuit_quantity(err.circuit()).into();
                r.status = error_status(err).into();
                // When the failure was known: now.
                r.header.stamp_ns = t_ns;
                r.detail = FixedStr::new(&err.to_string());
            }
            _ => return None,
        }
        Some(r)
    }
}

fn deliver(bus: &mut EzoBus, at: u64, r: Option<SimResult>) {
    match r {
        Some(SimResult::Written) => bus.on_reply(at, I2cResult::Written),
        Some(SimResult::Read(b)) => bus.on_reply(at, I2cResult::Read(&b)),
        Some(SimResult::Failed(f)) => {
            use pipebot_sim_ezo::I2cFailure as F;
            let f = match f {
                F::AddressNack => I2cFailure::AddressNack,
                F::DataNack => I2cFailure::DataNack,
                F::BusTimeout => I2cFailure::BusTimeout,
                F::Bus => I2cFailure::Bus,
            };
            bus.on_reply(at, I2cResult::Failed(f));
        }
        None => {}
    }
}

/// The ORP and pH drift and the probe's offsets are the emulator's; nothing here corrects
/// them: the only knowledge of the truth is the calibration on the bench.
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_calibrated_probes_read_the_water_at_a_within_accuracy() {
        let mut config = Config::default();
        config.probes.enabled = true;
        let mut p = SimProbes::new(&config, &ProbeOptions::default());
        assert_eq!(p.calibrations.age_days("ph", NOW_UNIX_S), Some(2));
        let w = p.water_at(0.0);
        let mut got = Vec::new();
        let mut kpa = Vec::new();
        for k in 0..6_000u64 {
            p.step(k * MS, 0.0, 300.0, |r| got.push(r), |s| kpa.push(s));
        }
        assert!(kpa.len() >= 59 && kpa.iter().all(|s| (s.pressure_kpa - 300.0).abs() < 1.3));
        let ok: Vec<_> = got
            .iter()
            .filter(|r| r.status.get() == Some(ProbeStatus::Ok))
            .collect();
        assert!(ok.len() >= 10, "{got:?}");
        for r in ok {
            let q = r.quantity.get().unwrap();
            let truth = match q {
                Quantity::Ph => w.ph,
                Quantity::Orp => w.orp_mv,
                Quantity::Conductivity => w.ec_us_cm,
                Quantity::DissolvedOxygen => w.do_mg_l,
                _ => w.temp_c,
            };
            let acc = match q {
                Quantity::Ph => 0.002,
                Quantity::Orp => 1.0,
                Quantity::Conductivity => 0.02 * truth,
                Quantity::DissolvedOxygen => 0.05,
                _ => 0.10 + 0.0017 * truth.abs(),
            };
            assert!(
                (r.value - truth).abs() <= acc,
                "{q:?}: {} vs {truth}",
                r.value
            );
            assert!(r.header.stamp_ns < 6 * S);
        }
    }
}
