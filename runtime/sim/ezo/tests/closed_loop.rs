//! The real driver (pipebot-ezo) against the emulator, in closed loop, for every circuit.

use pipebot_ezo::{
    Calibration as K, CalibrationState, Circuit, Command, DoOutputs, EcOutputs, EzoBus,
    EzoBusConfig, EzoError, EzoEvent, Firmware, I2cFailure, I2cResult, I2cTransaction, Quantity,
    Reading, Reply,
};
use pipebot_sim_ezo::{
    CircuitFault, ProbeCondition, ProbeModel, SimBus, SimCircuit, SimResult, WaterState,
};

/// The emulator's name for a circuit (it shares no type with the driver it checks).
fn sim(c: Circuit) -> pipebot_sim_ezo::Circuit {
    use pipebot_sim_ezo::Circuit as S;
    match c {
        Circuit::Ph => S::Ph,
        Circuit::Orp => S::Orp,
        Circuit::Ec => S::Ec,
        Circuit::Do => S::Do,
        Circuit::Rtd => S::Rtd,
    }
}

/// The driver's transaction as the simulated MCU performs it.
fn transaction(t: &I2cTransaction) -> pipebot_sim_ezo::I2cTransaction<'_> {
    match t {
        I2cTransaction::Write { addr, bytes } => pipebot_sim_ezo::I2cTransaction::Write {
            addr: *addr,
            bytes: bytes.as_bytes(),
        },
        I2cTransaction::Read { addr, len } => pipebot_sim_ezo::I2cTransaction::Read {
            addr: *addr,
            len: *len,
        },
    }
}

/// The simulated bus's failure as the MCU reports it to the driver.
fn failure(f: pipebot_sim_ezo::I2cFailure) -> I2cFailure {
    use pipebot_sim_ezo::I2cFailure as F;
    match f {
        F::AddressNack => I2cFailure::AddressNack,
        F::DataNack => I2cFailure::DataNack,
        F::BusTimeout => I2cFailure::BusTimeout,
        F::Bus => I2cFailure::Bus,
    }
}

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

struct Loop {
    bus: EzoBus,
    sim: SimBus,
    now: u64,
}

impl Loop {
    fn new(water: WaterState, seed: u64) -> Self {
        Self::with_config(EzoBusConfig::default(), water, seed)
    }

    /// `PIPEBOT_SIM_SEED=<n>` shifts every test's seed, to sweep the noise.
    fn with_config(config: EzoBusConfig, water: WaterState, seed: u64) -> Self {
        let shift: u64 = std::env::var("PIPEBOT_SIM_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(0);
        Self {
            bus: EzoBus::new(config).unwrap(),
            sim: SimBus::new(water, seed.wrapping_add(shift.wrapping_mul(1000))),
            now: 0,
        }
    }

    /// Runs the bus until it is idle; the MCU answers each transaction 1 ms later.
    fn run(&mut self) -> Vec<EzoEvent> {
        let mut events = vec![];
        let end = self.now + 120 * S;
        while !self.bus.is_idle() {
            assert!(self.now < end, "the bus never went idle");
            match self.bus.poll(self.now) {
                Some(t) => {
                    let r = self.sim.transact(self.now, &transaction(&t));
                    self.now += MS;
                    match r {
                        Some(SimResult::Written) => self.bus.on_reply(self.now, I2cResult::Written),
                        Some(SimResult::Read(b)) => {
                            self.bus.on_reply(self.now, I2cResult::Read(&b))
                        }
                        Some(SimResult::Failed(f)) => {
                            self.bus.on_reply(self.now, I2cResult::Failed(failure(f)))
                        }
                        None => {}
                    }
                }
                None => self.now += 5 * MS,
            }
            events.extend(std::iter::from_fn(|| self.bus.pop_event()));
        }
        self.sim.advance(self.now);
        events
    }

    fn command(&mut self, c: Circuit, cmd: Command) -> Vec<EzoEvent> {
        self.bus.submit(c, cmd).unwrap();
        self.run()
    }

    /// The one reply (or reading) of a command; panics on a failure.
    fn reply(&mut self, c: Circuit, cmd: Command) -> Reply {
        let ev = self.command(c, cmd);
        for e in &ev {
            if let EzoEvent::Failed(e) = e {
                panic!("{c} {cmd:?} failed: {e}");
            }
        }
        ev.iter()
            .find_map(|e| match e {
                EzoEvent::Reply { reply, command, .. } if command == &cmd => Some(*reply),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no reply to {cmd:?}: {ev:?}"))
    }

    fn read(&mut self, c: Circuit, cmd: Command) -> Reading {
        let ev = self.command(c, cmd);
        readings(&ev)
            .into_iter()
            .next()
            .unwrap_or_else(|| panic!("no reading from {c} {cmd:?}: {ev:?}"))
    }

    fn wait(&mut self, seconds: u64) {
        // The physics integrates exactly over any step; 1 s steps keep the fouled random walk
        // and a changing water state honest.
        for _ in 0..seconds {
            self.now += S;
            self.sim.advance(self.now);
        }
    }

    fn set_water(&mut self, f: impl FnOnce(&mut WaterState)) {
        let mut w = *self.sim.water();
        f(&mut w);
        self.sim.set_water(w);
    }

    fn cal_points(&mut self, c: Circuit) -> u8 {
        match self.reply(c, Command::Calibrate(K::Query)) {
            Reply::Calibration(n) => n,
            r => panic!("{r:?}"),
        }
    }
}

fn readings(ev: &[EzoEvent]) -> Vec<Reading> {
    ev.iter()
        .filter_map(|e| match e {
            EzoEvent::Reading(r) => Some(*r),
            _ => None,
        })
        .collect()
}

fn failures(ev: &[EzoEvent]) -> Vec<EzoError> {
    ev.iter()
        .filter_map(|e| match e {
            EzoEvent::Failed(e) => Some(*e),
            _ => None,
        })
        .collect()
}

fn water_25c() -> WaterState {
    WaterState {
        temp_c: 25.0,
        ..WaterState::default()
    }
}

#[test]
fn every_command_of_every_circuit_is_answered_and_decoded() {
    let mut l = Loop::new(water_25c(), 1);
    for c in Circuit::ALL {
        let r = l.read(c, Command::Read);
        assert_eq!(r.circuit, c);
        assert_eq!(r.address, c.default_address());
        assert_eq!(r.unit, r.quantity.unit());
        assert_eq!(
            l.reply(c, Command::Info),
            Reply::Info(Firmware {
                major: 2,
                minor: 16
            })
        );
        assert!(matches!(
            l.reply(c, Command::Status),
            Reply::Status { supply_v, .. } if (supply_v - 5.038).abs() < 1e-9
        ));
        assert_eq!(l.cal_points(c), 0, "{c} starts uncalibrated");
        assert_eq!(l.bus.calibration(c), CalibrationState::Points(0));
        assert_eq!(l.reply(c, Command::Calibrate(K::Clear)), Reply::Done);
        if c.is_compensated() {
            assert_eq!(
                l.reply(c, Command::SetTemperature { temp_c: 18.5 }),
                Reply::Done
            );
            assert_eq!(
                l.reply(c, Command::QueryTemperature),
                Reply::Temperature(18.5)
            );
            let r = l.read(c, Command::ReadCompensated { temp_c: 24.25 });
            assert!(r.flags.temperature_compensated);
            assert_eq!(
                l.reply(c, Command::QueryTemperature),
                Reply::Temperature(24.25),
                "RT sets T"
            );
            assert_eq!(l.sim.circuit(sim(c)).compensation_temp_c(), 24.25);
        }
    }
    assert_eq!(l.reply(Circuit::Ec, Command::SetK(1.0)), Reply::Done);
    // Calibration commands of each circuit, answered with success and counted by Cal,?.
    assert_eq!(
        l.reply(Circuit::Orp, Command::Calibrate(K::Orp(225.0))),
        Reply::Done
    );
    assert_eq!(l.cal_points(Circuit::Orp), 1);
    assert_eq!(
        l.reply(Circuit::Rtd, Command::Calibrate(K::Rtd(25.0))),
        Reply::Done
    );
    assert_eq!(l.cal_points(Circuit::Rtd), 1);
    assert_eq!(
        l.reply(Circuit::Do, Command::Calibrate(K::DoAtmospheric)),
        Reply::Done
    );
    assert_eq!(
        l.reply(Circuit::Do, Command::Calibrate(K::DoZero)),
        Reply::Done
    );
    assert_eq!(l.cal_points(Circuit::Do), 2);
    assert_eq!(
        l.reply(Circuit::Ec, Command::Calibrate(K::EcDry)),
        Reply::Done
    );
    assert_eq!(
        l.reply(Circuit::Ec, Command::Calibrate(K::EcLow(400.0))),
        Reply::Done
    );
    assert_eq!(l.cal_points(Circuit::Ec), 1);
    assert_eq!(
        l.reply(Circuit::Ec, Command::Calibrate(K::EcHigh(500.0))),
        Reply::Done
    );
    assert_eq!(l.cal_points(Circuit::Ec), 2);
    // Sleep: not answered, the circuit sleeps; the next command wakes it and is answered.
    for c in Circuit::ALL {
        let ev = l.command(c, Command::Sleep);
        assert!(failures(&ev).is_empty(), "{ev:?}");
        assert!(l.sim.circuit(sim(c)).is_asleep(), "{c}");
        assert!(matches!(l.reply(c, Command::Info), Reply::Info(_)), "{c}");
        assert!(!l.sim.circuit(sim(c)).is_asleep());
    }
    let st = *l.bus.stats();
    assert_eq!(
        (
            st.syntax_errors,
            st.garbage,
            st.timeouts,
            st.no_data,
            st.out_of_range
        ),
        (0, 0, 0, 0, 0),
        "{st:?}"
    );
    assert_eq!(
        st.pending_retries, 0,
        "the datasheet delays suffice: no 254 ever read"
    );
}

#[test]
fn the_emulator_answers_254_until_the_delay_then_the_reply_then_255() {
    let w = water_25c();
    let mut c = SimCircuit::new(sim(Circuit::Ph), ProbeModel::typical(sim(Circuit::Ph)), 3);
    let mut rnd = || 0u8;
    assert_eq!(c.read(0, 32, &mut rnd), [255], "nothing asked yet");
    c.write(0, b"r", &w); // commands are case-insensitive
    assert_eq!(c.read(899 * MS, 32, &mut rnd), [254]);
    let r = c.read(900 * MS, 32, &mut rnd);
    assert_eq!(r.len(), 32);
    assert_eq!(r[0], 1);
    assert!(r[1..].contains(&0));
    assert_eq!(c.read(901 * MS, 32, &mut rnd), [255], "read once");
    c.write(S, b"Cal,banana", &w);
    assert_eq!(c.read(S + 300 * MS, 8, &mut rnd), [2, 0, 0, 0, 0, 0, 0, 0]);
    c.write(2 * S, b"RT,abc", &w);
    assert_eq!(c.read(3 * S, 2, &mut rnd), [2, 0]);
    // ORP has no temperature compensation.
    let mut orp = SimCircuit::new(sim(Circuit::Orp), ProbeModel::typical(sim(Circuit::Orp)), 3);
    orp.write(0, b"RT,20", &w);
    assert_eq!(orp.read(S, 4, &mut rnd)[0], 2);
    // DO calibrations take 1300 ms.
    let mut d = SimCircuit::new(sim(Circuit::Do), ProbeModel::typical(sim(Circuit::Do)), 3);
    d.write(0, b"Cal", &w);
    assert_eq!(d.read(1299 * MS, 4, &mut rnd), [254]);
    assert_eq!(d.read(1300 * MS, 4, &mut rnd), [1, 0, 0, 0]);
}

#[test]
fn a_slow_circuit_is_re_read_until_it_answers() {
    let mut l = Loop::new(water_25c(), 2);
    l.sim.circuit_mut(sim(Circuit::Ph)).set_extra_delay_ms(250);
    let r = l.read(Circuit::Ph, Command::Read);
    assert_eq!(r.quantity, Quantity::Ph);
    assert_eq!(l.bus.stats().pending_retries, 3, "254 at +0, +100, +200 ms");
}

#[test]
fn ph_calibration_mid_low_high_changes_cal_query_and_removes_the_error() {
    let mut l = Loop::new(
        WaterState {
            ph: 7.0,
            ..water_25c()
        },
        4,
    );
    let settled_error = |l: &mut Loop, ph: f64| {
        l.set_water(|w| w.ph = ph);
        l.wait(300);
        l.read(Circuit::Ph, Command::Read).value - ph
    };
    // Uncalibrated: 12 mV offset (0.2 pH) and a 4 % slope error.
    let e7 = settled_error(&mut l, 7.0);
    assert!((e7 + 0.203).abs() < 0.01, "offset error at pH 7: {e7}");
    let e4 = settled_error(&mut l, 4.0);
    assert!(e4.abs() > 0.05, "{e4}");
    assert_eq!(l.cal_points(Circuit::Ph), 0);

    for (buffer, cal, points) in [
        (7.0, K::PhMid(7.0), 1),
        (4.0, K::PhLow(4.0), 2),
        (10.0, K::PhHigh(10.0), 3),
    ] {
        settled_error(&mut l, buffer);
        let ev = l.command(Circuit::Ph, Command::Calibrate(cal));
        assert!(failures(&ev).is_empty(), "{ev:?}");
        // The driver asked Cal,? by itself after the calibration.
        assert_eq!(
            l.bus.calibration(Circuit::Ph),
            CalibrationState::Points(points)
        );
        if points == 1 {
            // Mid only removes the offset, not the slope error.
            let e = settled_error(&mut l, 7.0);
            assert!(e.abs() < 0.002, "at 7 after mid: {e}");
            let e = settled_error(&mut l, 4.0);
            assert!(e.abs() > 0.05, "at 4 after mid only: {e}");
        }
        if points == 2 {
            // Mid and low correct the acid side; the base side's slope differs.
            let e = settled_error(&mut l, 4.0);
            assert!(e.abs() < 0.002, "at 4 after mid and low: {e}");
            let e = settled_error(&mut l, 10.0);
            assert!(e.abs() > 0.05, "at 10 before the high point: {e}");
        }
    }
    for ph in [4.0, 5.5, 7.0, 8.3, 10.0] {
        let e = settled_error(&mut l, ph);
        assert!(
            e.abs() <= 0.002,
            "pH {ph}: error {e} after 3-point calibration"
        );
    }
    let r = l.read(Circuit::Ph, Command::Read);
    assert_eq!(r.flags.calibration, CalibrationState::Points(3));

    // Cal,clear brings the error back.
    l.command(Circuit::Ph, Command::Calibrate(K::Clear));
    assert_eq!(l.bus.calibration(Circuit::Ph), CalibrationState::Points(0));
    assert!(settled_error(&mut l, 7.0).abs() > 0.1);
}

/// Calibrates every circuit the way its datasheet says, in 25 °C solutions.
fn calibrate_all(l: &mut Loop) {
    // pH: mid, low, high.
    for (ph, cal) in [
        (7.0, K::PhMid(7.0)),
        (4.0, K::PhLow(4.0)),
        (10.0, K::PhHigh(10.0)),
    ] {
        l.set_water(|w| w.ph = ph);
        l.wait(300);
        l.command(Circuit::Ph, Command::Calibrate(cal));
    }
    // EC: dry in air, then two wet points.
    l.sim
        .circuit_mut(sim(Circuit::Ec))
        .set_condition(ProbeCondition::Dry);
    l.wait(120);
    l.command(Circuit::Ec, Command::Calibrate(K::EcDry));
    l.sim
        .circuit_mut(sim(Circuit::Ec))
        .set_condition(ProbeCondition::Clean);
    for (ec, cal) in [(84.0, K::EcLow(84.0)), (1413.0, K::EcHigh(1413.0))] {
        l.set_water(|w| w.ec_us_cm = ec);
        l.wait(120);
        l.command(Circuit::Ec, Command::Calibrate(cal));
    }
    // DO: zero solution, then air.
    l.set_water(|w| w.do_mg_l = 0.0);
    l.wait(300);
    l.command(Circuit::Do, Command::Calibrate(K::DoZero));
    l.sim
        .circuit_mut(sim(Circuit::Do))
        .set_condition(ProbeCondition::Dry);
    l.wait(300);
    l.command(Circuit::Do, Command::Calibrate(K::DoAtmospheric));
    l.sim
        .circuit_mut(sim(Circuit::Do))
        .set_condition(ProbeCondition::Clean);
    // ORP: 225 mV solution. RTD: the 25 °C bath.
    l.set_water(|w| w.orp_mv = 225.0);
    l.wait(300);
    l.command(Circuit::Orp, Command::Calibrate(K::Orp(225.0)));
    l.command(Circuit::Rtd, Command::Calibrate(K::Rtd(25.0)));
    for (c, n) in [
        (Circuit::Ph, 3),
        (Circuit::Ec, 2),
        (Circuit::Do, 2),
        (Circuit::Orp, 1),
        (Circuit::Rtd, 1),
    ] {
        assert_eq!(l.bus.calibration(c), CalibrationState::Points(n), "{c}");
    }
}

fn cycle(l: &mut Loop) -> (Vec<Reading>, Vec<EzoEvent>) {
    l.bus.start_cycle().unwrap();
    let ev = l.run();
    assert!(
        matches!(ev.last(), Some(EzoEvent::CycleDone { .. })),
        "{ev:?}"
    );
    (readings(&ev), ev)
}

fn check_within_accuracy(rs: &[Reading], w: &WaterState) {
    assert_eq!(rs.len(), 5, "{rs:?}");
    for r in rs {
        let truth = w.truth(sim(r.circuit));
        let acc = r.quantity.accuracy(truth).unwrap();
        assert!(
            (r.value - truth).abs() <= acc,
            "{}: read {} {}, truth {truth}, accuracy ±{acc}",
            r.circuit,
            r.value,
            r.unit.symbol()
        );
    }
}

#[test]
fn calibrated_readings_settle_within_the_datasheet_accuracy_of_the_truth() {
    let mut l = Loop::new(water_25c(), 5);
    calibrate_all(&mut l);
    // The water of a main, at 25 °C first, then in the pipe at 11 °C (compensated by RT).
    for water in [
        WaterState {
            temp_c: 25.0,
            ..WaterState::default()
        },
        WaterState {
            temp_c: 11.0,
            ph: 8.1,
            ec_us_cm: 820.0,
            do_mg_l: 7.2,
            orp_mv: 420.0,
        },
    ] {
        l.sim.set_water(water);
        l.wait(300);
        for _ in 0..3 {
            let (rs, _) = cycle(&mut l);
            check_within_accuracy(&rs, &water);
            for r in rs.iter().filter(|r| r.circuit.is_compensated()) {
                assert!(r.flags.temperature_compensated, "{r:?}");
            }
        }
    }
}

#[test]
fn readings_before_settling_are_off_and_the_first_order_lag_shows() {
    let mut l = Loop::new(water_25c(), 6);
    calibrate_all(&mut l);
    l.set_water(|w| w.ph = 7.4);
    l.wait(300);
    // A step of the water's pH 7.4 -> 8.4; the 20 s time constant: 63 % after 20 s.
    l.set_water(|w| w.ph = 8.4);
    l.wait(19);
    let r = l.read(Circuit::Ph, Command::Read).value;
    let frac = (r - 7.4) / 1.0;
    assert!(
        (frac - 0.63).abs() < 0.05,
        "{frac} of the step after one time constant"
    );
    l.wait(200);
    assert!((l.read(Circuit::Ph, Command::Read).value - 8.4).abs() <= 0.002);
}

#[test]
fn rt_compensation_removes_the_temperature_error_and_a_sign_flip_would_not() {
    let mut l = Loop::new(water_25c(), 7);
    calibrate_all(&mut l);
    let cold = WaterState {
        temp_c: 6.0,
        ph: 8.6,
        ec_us_cm: 600.0,
        do_mg_l: 10.5,
        orp_mv: 500.0,
    };
    l.sim.set_water(cold);
    l.wait(300);
    // With the RTD's temperature: within accuracy.
    let (rs, ev) = cycle(&mut l);
    check_within_accuracy(&rs, &cold);
    assert!(
        matches!(ev.last(), Some(EzoEvent::CycleDone { compensation_temp_c: Some(t) }) if (t - 6.0).abs() < 0.05)
    );
    // Without (the circuits' stored 25 °C would do if T were never set) and with the sign
    // of the temperature flipped: outside it, for each of pH, EC and DO.
    for (c, q) in [
        (Circuit::Ph, Quantity::Ph),
        (Circuit::Ec, Quantity::Conductivity),
        (Circuit::Do, Quantity::DissolvedOxygen),
    ] {
        let truth = cold.truth(sim(c));
        let acc = q.accuracy(truth).unwrap();
        for wrong in [25.0, -6.0] {
            let v = l.read(c, Command::ReadCompensated { temp_c: wrong }).value;
            assert!(
                (v - truth).abs() > 3.0 * acc,
                "{c} with {wrong} °C reads {v}, truth {truth}"
            );
        }
        let v = l.read(c, Command::ReadCompensated { temp_c: 6.0 }).value;
        assert!((v - truth).abs() <= acc, "{c}: {v} vs {truth}");
    }
}

#[test]
fn garbage_silence_absence_and_hangs_give_errors_and_counters_never_a_value() {
    for fault in [
        CircuitFault::Garbage,
        CircuitFault::Corrupt,
        CircuitFault::Silent,
        CircuitFault::Absent,
        CircuitFault::Busy,
    ] {
        for c in Circuit::ALL {
            let mut l = Loop::new(water_25c(), 8);
            l.sim.circuit_mut(sim(c)).set_fault(fault);
            let (rs, ev) = cycle(&mut l);
            assert!(
                rs.iter().all(|r| r.circuit != c),
                "{fault:?} {c}: a value {rs:?}"
            );
            let f = failures(&ev);
            assert_eq!(f.len(), 1, "{fault:?} {c}: {f:?}");
            assert_eq!(f[0].circuit(), c);
            let text = f[0].to_string();
            assert!(text.contains(c.name()), "{text}");
            let st = *l.bus.stats();
            let counted = match (fault, f[0]) {
                (CircuitFault::Garbage | CircuitFault::Corrupt, EzoError::Garbage { .. }) => {
                    st.garbage
                }
                (CircuitFault::Garbage, EzoError::Syntax { .. }) => st.syntax_errors,
                (CircuitFault::Garbage, EzoError::NoData { .. }) => st.no_data,
                (CircuitFault::Garbage, EzoError::StillProcessing { .. }) => st.still_processing,
                (CircuitFault::Garbage, EzoError::OutOfRange { .. }) => st.out_of_range,
                (CircuitFault::Silent, EzoError::Timeout { .. }) => st.timeouts,
                (CircuitFault::Absent, EzoError::Bus { .. }) => st.bus_errors,
                (CircuitFault::Busy, EzoError::StillProcessing { .. }) => st.still_processing,
                (_, e) => panic!("{fault:?} {c}: unexpected {e}"),
            };
            assert!(counted >= 1, "{fault:?} {c}: {st:?}");
            // The other circuits still read; a failed RTD makes them uncompensated.
            assert_eq!(rs.len(), 4, "{fault:?} {c}");
            if c == Circuit::Rtd {
                assert!(rs.iter().all(|r| !r.flags.temperature_compensated));
            }
        }
    }
}

#[test]
fn a_disconnected_rtd_is_no_probe_and_the_cycle_reads_uncompensated() {
    let mut l = Loop::new(water_25c(), 9);
    l.sim
        .circuit_mut(sim(Circuit::Rtd))
        .set_condition(ProbeCondition::Disconnected);
    let (rs, ev) = cycle(&mut l);
    assert!(
        matches!(
            failures(&ev)[..],
            [EzoError::NoProbe {
                circuit: Circuit::Rtd,
                ..
            }]
        ),
        "{ev:?}"
    );
    assert_eq!(rs.len(), 4);
    assert!(rs.iter().all(|r| !r.flags.temperature_compensated));
    assert_eq!(l.bus.stats().uncompensated, 3);
}

/// Settling rule for the test: over a window, the spread and the end-to-end change of the
/// readings within the accuracy.
fn settled(values: &[f64], accuracy: f64) -> bool {
    let max = values.iter().cloned().fold(f64::MIN, f64::max);
    let min = values.iter().cloned().fold(f64::MAX, f64::min);
    let n = values.len() as f64;
    let xm = (n - 1.0) / 2.0;
    let ym = values.iter().sum::<f64>() / n;
    let slope = values
        .iter()
        .enumerate()
        .map(|(i, y)| (i as f64 - xm) * (y - ym))
        .sum::<f64>()
        / values
            .iter()
            .enumerate()
            .map(|(i, _)| (i as f64 - xm).powi(2))
            .sum::<f64>();
    max - min <= 2.0 * accuracy && (slope * (n - 1.0)).abs() <= accuracy
}

#[test]
fn a_fouled_probe_is_distinguishable_its_readings_never_settle() {
    for c in [Circuit::Ph, Circuit::Orp, Circuit::Ec, Circuit::Do] {
        let window = |condition: ProbeCondition| {
            let mut l = Loop::new(water_25c(), 10);
            let model = ProbeModel {
                condition,
                ..ProbeModel::typical(sim(c))
            };
            l.sim.replace(SimCircuit::new(sim(c), model, 11));
            l.wait(400);
            (0..20)
                .map(|_| {
                    l.wait(2);
                    l.read(c, Command::Read).value
                })
                .collect::<Vec<_>>()
        };
        let truth = water_25c().truth(sim(c));
        // The uncalibrated probe's own errors (slope, offset) scale the accuracy needed.
        let acc = match c {
            Circuit::Ec => 0.02 * truth,
            _ => c_quantity(c).accuracy(truth).unwrap(),
        };
        let clean = window(ProbeCondition::Clean);
        assert!(settled(&clean, acc), "{c} clean: {clean:?}");
        let fouled = window(ProbeCondition::fouled(sim(c)));
        assert!(!settled(&fouled, acc), "{c} fouled settled: {fouled:?}");
    }
}

fn c_quantity(c: Circuit) -> Quantity {
    match c {
        Circuit::Ph => Quantity::Ph,
        Circuit::Orp => Quantity::Orp,
        Circuit::Ec => Quantity::Conductivity,
        Circuit::Do => Quantity::DissolvedOxygen,
        Circuit::Rtd => Quantity::Temperature,
    }
}

#[test]
fn a_dry_probe_reads_the_out_of_water_values() {
    let mut l = Loop::new(water_25c(), 12);
    for c in [Circuit::Ec, Circuit::Do] {
        l.sim.circuit_mut(sim(c)).set_condition(ProbeCondition::Dry);
    }
    l.wait(300);
    let ec = l.read(Circuit::Ec, Command::Read).value;
    assert!(
        ec < 5.0,
        "dry EC reads its zero offset, not the water's 450: {ec}"
    );
    // DO in air: saturation (9.09 mg/L at the circuit's default 20 °C), times the
    // uncalibrated probe's 30 % sensitivity error.
    let d = l.read(Circuit::Do, Command::Read).value;
    assert!((d - 9.09 * 1.31).abs() < 0.1, "{d}");
}

#[test]
fn ec_output_fields_must_match_the_configuration() {
    // The circuit has TDS enabled too; a driver configured for EC only refuses the reply.
    let mut l = Loop::new(water_25c(), 13);
    let w = *l.sim.water();
    l.sim.circuit_mut(sim(Circuit::Ec)).write(0, b"O,TDS,1", &w);
    let ev = l.command(Circuit::Ec, Command::Read);
    assert!(readings(&ev).is_empty());
    assert!(matches!(
        failures(&ev)[..],
        [EzoError::Garbage {
            reason: "more fields than enabled",
            ..
        }]
    ));
    // Configured to match, and the circuits set up by the driver: two EC fields, two DO.
    let config = EzoBusConfig {
        ec_outputs: EcOutputs {
            tds: true,
            ..EcOutputs::default()
        },
        do_outputs: DoOutputs {
            mg_l: true,
            saturation: true,
        },
        ..EzoBusConfig::default()
    };
    let mut l = Loop::with_config(config, water_25c(), 13);
    l.bus.configure_outputs().unwrap();
    let ev = l.run();
    assert!(failures(&ev).is_empty(), "{ev:?}");
    l.wait(300);
    let rs = readings(&l.command(Circuit::Ec, Command::Read));
    let q: Vec<_> = rs.iter().map(|r| r.quantity).collect();
    assert_eq!(q, [Quantity::Conductivity, Quantity::Tds]);
    assert!(
        (rs[1].value - 0.54 * rs[0].value).abs() < 0.01 * rs[0].value,
        "{rs:?}"
    );
    let rs = readings(&l.command(Circuit::Do, Command::Read));
    let q: Vec<_> = rs.iter().map(|r| r.quantity).collect();
    assert_eq!(q, [Quantity::DissolvedOxygen, Quantity::OxygenSaturation]);
    assert_eq!(rs[1].unit.symbol(), "%");
}

#[test]
fn random_command_bytes_never_panic_the_emulator() {
    let w = water_25c();
    let mut state = 5u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 33) as u8
    };
    let words: [&[u8]; 12] = [
        b"R", b"RT,", b"Cal,", b"mid,", b"T,", b"?", b"K,", b"O,", b"-", b"1e308", b"nan", b"Sleep",
    ];
    for c in Circuit::ALL {
        let mut sim = SimCircuit::new(sim(c), ProbeModel::typical(sim(c)), 1);
        let mut now = 0;
        for _ in 0..20_000 {
            let mut cmd = vec![];
            for _ in 0..(next() % 4) {
                if next() % 2 == 0 {
                    cmd.extend_from_slice(words[usize::from(next()) % words.len()]);
                } else {
                    cmd.push(next());
                }
            }
            now += u64::from(next()) * 10 * MS;
            sim.write(now, &cmd, &w);
            let r = sim.read(
                now + u64::from(next()) * 10 * MS,
                usize::from(next() % 40),
                &mut || 0,
            );
            assert!(!r.is_empty());
            assert!(matches!(r[0], 1 | 2 | 254 | 255), "{c} {cmd:?} -> {r:?}");
        }
    }
}
