//! The Mega firmware, emulated as a sans-IO discrete-event state machine in simulation time.
//!
//! Inputs: decoded host frames and receive errors with their arrival time, resets, knobs.
//! Outputs: encoded frames with the time they went on the line ([`Firmware::take_output`]).
//! [`Firmware::advance_to`] runs every due event (IMU slot, encoder report, sonar trigger and
//! echo, status, motor timeout, BMI160 transition, the UART starting a frame) in time order and
//! steps the plant to each. The runner thread calls it with the wall clock's simulation time
//! and sleeps until [`Firmware::deadline`].

use std::collections::VecDeque;
use std::f64::consts::TAU;
use std::sync::{Arc, Mutex, MutexGuard};

use pipebot_sim_ezo::{Circuit, CircuitFault, I2cFailure, I2cTransaction, SimBus, SimResult};

use pipebot_wire::{
    ANALOG_MAX_CHANNEL, ANALOG_MIN_PERIOD_MS, AnalogSample, I2C_RAW_MAX_LEN, I2cRawOp,
    I2cRawResult, I2cRawStatus,
};
use pipebot_wire::{BMI160_BURST_LEN, I2C_MAX_LEN, MOTOR_TIMEOUT_MS};
use pipebot_wire::{
    Capabilities, DecodeError, EncoderCounts, Faults, Frame, FrameBuf, HeartbeatReply, Hello,
    I2cReadReply, I2cStatus, I2cWriteReply, ImuBurst, Message, MessageType, MotorCommand,
    MotorMode, Nack, NackCode, PROTOCOL_VERSION, ResetCause, SONAR_MIN_PERIOD_MS, SonarEcho,
    SonarStatus, Status, encode_to_buf,
};

use crate::bmi160::Bmi160;
use crate::clock::SimClock;
use crate::config::VmcuConfig;
use crate::logs::{MotorLogEntry, MotorSource, SentFrame, Shared, Truth};
use crate::plant::{Plant, WheelDrive};
use crate::probes::raw_transaction_us;
use crate::uart::{Priority, Uart};

/// Width of the HC-SR04 trigger pulse, µs.
const TRIGGER_PULSE_US: u64 = 10;
/// Shortest spacing of rate-limited Nacks (framing, length, CRC failures), µs.
const NACK_LIMIT_US: u64 = 10_000;
/// Largest accepted sonar echo timeout, µs.
const SONAR_MAX_TIMEOUT_US: u32 = 60_000;
/// Shortest accepted IMU stream period, µs.
const IMU_MIN_PERIOD_US: u32 = 1000;
/// How often the probes' water is updated to the robot's position, µs: the probes settle with
/// time constants of tens of seconds, so 100 ms steps are continuous to them.
const WATER_STEP_US: u64 = 100_000;

/// A raw I²C request waiting for, or on, the bus.
#[derive(Debug, Clone, Copy)]
struct RawRequest {
    tag: u8,
    addr: u8,
    op: I2cRawOp,
    /// Write: `data[..len]`; read: `len` bytes.
    len: u8,
    data: [u8; I2C_RAW_MAX_LEN],
}

/// The raw transaction on the bus: when it started and ends, and its result.
#[derive(Debug, Clone, Copy)]
struct RawRunning {
    req: RawRequest,
    start: u64,
    end: u64,
    /// `None`: the emulated circuit stays silent (its fault `Silent`), nothing is reported; for
    /// a write, not known before its end.
    result: Option<I2cRawResult>,
}

#[derive(Debug, Clone, Copy)]
struct AnalogStream {
    channel: u8,
    period_us: u64,
    t0: u64,
    slot: u64,
}

impl AnalogStream {
    fn next(&self) -> u64 {
        self.t0 + self.slot * self.period_us
    }
}

/// A frame the firmware put on the line.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Outgoing {
    pub(crate) bytes: FrameBuf,
    pub(crate) log: SentFrame,
}

#[derive(Debug, Clone, Copy)]
struct ImuStream {
    addr: u8,
    start_reg: u8,
    len: u8,
    period_us: u64,
    t0: u64,
    slot: u64,
    missed: u16,
}

impl ImuStream {
    fn next(&self) -> u64 {
        self.t0 + self.slot * self.period_us
    }
}

#[derive(Debug, Clone, Copy)]
struct Sonar {
    period_us: u64,
    timeout_us: u64,
    next_trigger: u64,
    pending: Option<(u64, SonarEcho)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Ev {
    Bmi,
    MotorTimeout,
    Hello,
    SonarEnd,
    SonarTrigger,
    Imu,
    Encoder,
    Status,
    RawI2c,
    Analog,
    Water,
    Uart,
}

/// The emulated firmware and the plant behind it.
pub(crate) struct Firmware {
    cfg: VmcuConfig,
    clock: SimClock,
    plant: Box<dyn Plant>,
    shared: Arc<Mutex<Shared>>,
    bmi: Bmi160,
    uart: Uart,
    out: Vec<Outgoing>,
    /// Time the plant has been stepped to, simulation µs.
    sim_us: u64,
    boot_count: u32,
    boot_sim_us: u64,
    cause: ResetCause,
    seq: u16,
    booting_until: u64,
    hello_at: Option<u64>,
    host_seen: bool,
    imu: Option<ImuStream>,
    enc_period_us: u64,
    enc_next: Option<u64>,
    sonar: Option<Sonar>,
    status_period_us: u64,
    status_next: Option<u64>,
    motors: [MotorCommand; 3],
    motor_deadline: Option<u64>,
    motor_timeout: bool,
    enc_raw: [i64; 3],
    enc_offset: [i64; 3],
    enc_edge: [Option<u64>; 3],
    events: Faults,
    rx_errors: u32,
    /// Frames dropped for a full transmit buffer since this boot (`Status.tx_frames_dropped`).
    tx_dropped: u32,
    last_limited_nack: Option<u64>,
    sonar_stuck: bool,
    imu_present: bool,
    /// The EZO circuits on the I²C bus, in the water (they keep their power and state across
    /// an MCU reset: they are supplied by the robot, not by the Mega).
    ezo: SimBus,
    water_next: u64,
    raw_queue: VecDeque<RawRequest>,
    raw_running: Option<RawRunning>,
    analog: Option<AnalogStream>,
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Effective duty of a wire duty after `bits`-bit PWM quantisation, −1…1.
fn quantize(duty: i16, bits: u8) -> f64 {
    let shift = 15 - u32::from(bits.clamp(1, 15));
    let magnitude = i32::from(duty).abs().min(32767);
    let full = 32767 >> shift;
    let level = magnitude >> shift;
    f64::from(level) / f64::from(full) * f64::from(duty.signum())
}

impl Firmware {
    /// A firmware that has just powered up at simulation time 0.
    pub(crate) fn new(
        cfg: VmcuConfig,
        clock: SimClock,
        plant: Box<dyn Plant>,
        shared: Arc<Mutex<Shared>>,
    ) -> Self {
        let k = cfg.counts_per_wheel_rev / TAU;
        let enc_raw = plant.wheel_angles_rad().map(|a| (a * k).round() as i64);
        let us_per_byte = cfg.wire_time_us(1);
        let cfg_water = cfg.water.at(plant.arc_length_m());
        let cfg_ezo_seed = cfg.ezo_seed;
        let mut fw = Self {
            bmi: Bmi160::new(cfg.imu.clone()),
            uart: Uart::new(us_per_byte, cfg.tx_buffer_bytes),
            boot_count: cfg.boot_count,
            cfg,
            clock,
            plant,
            shared,
            out: Vec::new(),
            sim_us: 0,
            boot_sim_us: 0,
            cause: ResetCause::POWER_ON,
            seq: 0,
            booting_until: 0,
            hello_at: None,
            host_seen: false,
            imu: None,
            enc_period_us: 0,
            enc_next: None,
            sonar: None,
            status_period_us: 100_000,
            status_next: None,
            motors: [MotorCommand::BRAKE; 3],
            motor_deadline: None,
            motor_timeout: true,
            enc_raw,
            enc_offset: enc_raw,
            enc_edge: [None; 3],
            events: Faults::empty(),
            rx_errors: 0,
            tx_dropped: 0,
            last_limited_nack: None,
            sonar_stuck: false,
            imu_present: true,
            ezo: SimBus::new(cfg_water, cfg_ezo_seed),
            water_next: 0,
            raw_queue: VecDeque::new(),
            raw_running: None,
            analog: None,
        };
        for &(c, fault) in &fw.cfg.ezo_faults {
            fw.ezo.circuit_mut(c).set_fault(fault);
        }
        for &c in &fw.cfg.ezo_fouled {
            fw.ezo
                .circuit_mut(c)
                .set_condition(pipebot_sim_ezo::ProbeCondition::fouled(c));
        }
        fw.reboot(0, ResetCause::POWER_ON, true);
        fw
    }

    /// The MCU's `micros()` at simulation time `t` (wire form).
    pub(crate) fn mcu_time(&self, t: u64) -> u32 {
        // Truncation intended: micros() wraps at 2^32.
        self.cfg
            .clock_start_us
            .wrapping_add(t.saturating_sub(self.boot_sim_us) as u32)
    }

    /// Frames put on the line since the last call.
    pub(crate) fn take_output(&mut self) -> Vec<Outgoing> {
        std::mem::take(&mut self.out)
    }

    /// When the next event is due, simulation µs (`None`: nothing scheduled).
    pub(crate) fn deadline(&self) -> Option<u64> {
        self.next_event().map(|(t, _)| t)
    }

    fn next_event(&self) -> Option<(u64, Ev)> {
        let candidates = [
            (self.bmi.next_event(), Ev::Bmi),
            (self.motor_deadline, Ev::MotorTimeout),
            (self.hello_at, Ev::Hello),
            (
                self.sonar.and_then(|s| s.pending.map(|p| p.0)),
                Ev::SonarEnd,
            ),
            (self.sonar.map(|s| s.next_trigger), Ev::SonarTrigger),
            (self.imu.map(|s| s.next()), Ev::Imu),
            (self.enc_next, Ev::Encoder),
            (self.status_next, Ev::Status),
            (self.raw_running.map(|r| r.end), Ev::RawI2c),
            (self.analog.map(|a| a.next()), Ev::Analog),
            (Some(self.water_next), Ev::Water),
            (self.uart.next_start(), Ev::Uart),
        ];
        candidates
            .into_iter()
            .filter_map(|(t, ev)| t.map(|t| (t, ev)))
            .min()
    }

    /// Runs every event due at or before `t` and steps the plant to `t`.
    pub(crate) fn advance_to(&mut self, t: u64) {
        while let Some((e, ev)) = self.next_event() {
            if e > t {
                break;
            }
            let e = e.max(self.sim_us);
            self.step_plant_to(e);
            self.handle_event(e, ev);
        }
        self.step_plant_to(t);
    }

    fn handle_event(&mut self, e: u64, ev: Ev) {
        match ev {
            Ev::Bmi => {
                let truth = self.plant.imu();
                self.bmi.advance(e, &truth);
            }
            Ev::MotorTimeout => self.motor_timeout_expired(e),
            Ev::Hello => {
                self.send_hello(e);
                let repeat = u64::from(self.cfg.hello_repeat_ms.max(1)) * 1000;
                self.hello_at = (!self.host_seen).then_some(e + repeat);
            }
            Ev::SonarEnd => {
                if let Some(s) = self.sonar.as_mut()
                    && let Some((_, echo)) = s.pending.take()
                {
                    self.send(e, Priority::Stream, echo);
                }
            }
            Ev::SonarTrigger => self.sonar_trigger(e),
            Ev::Imu => self.imu_slot(e),
            Ev::Encoder => {
                let (counts, last_edge_us) = self.encoder_counts();
                self.send(
                    e,
                    Priority::Stream,
                    EncoderCounts {
                        counts,
                        last_edge_us,
                    },
                );
                self.enc_next = Some(e + self.enc_period_us);
            }
            Ev::Status => {
                self.send_status(e);
                self.status_next = Some(e + self.status_period_us);
            }
            Ev::RawI2c => self.raw_done(e),
            Ev::Analog => self.analog_slot(e),
            Ev::Water => {
                self.update_water(e);
                self.water_next = e + WATER_STEP_US;
            }
            Ev::Uart => self.start_frames(e),
        }
    }

    /// The EZO emulator's clock: true ns since spawn at simulation time `t`.
    fn ezo_ns(&self, t: u64) -> u64 {
        (self.clock.host_s(t) * 1e9).max(0.0) as u64
    }

    /// Moves the probes on to `t` in the water they were in, then puts them in the water at
    /// the robot's arc length now.
    fn update_water(&mut self, t: u64) {
        let ns = self.ezo_ns(t);
        self.ezo.advance(ns);
        let water = self.cfg.water.at(self.plant.arc_length_m());
        self.ezo.set_water(water);
    }

    /// A raw request passed the checks: answered `Busy` if the queue is full, else queued and
    /// started if the bus is free.
    fn raw_request(&mut self, t: u64, req: RawRequest) {
        lock(&self.shared).stats.raw_requests += 1;
        let held = self.raw_queue.len() + usize::from(self.raw_running.is_some());
        if held >= self.cfg.raw_queue_len.max(1) {
            lock(&self.shared).stats.raw_busy += 1;
            let busy = I2cRawResult::without_data(req.tag, req.op, I2cRawStatus::Busy);
            self.send(t, Priority::Reply, busy);
            return;
        }
        self.raw_queue.push_back(req);
        if self.raw_running.is_none() {
            self.raw_start(t);
        }
    }

    /// Starts the next queued raw transaction at `t`. A read is answered by the emulated circuit
    /// at its start (its state when it clocks the bytes out); a write reaches the circuit at its
    /// end (the STOP condition ends an EZO command), so a write cut off by a reset is never
    /// processed. The result goes out when the TWI at 100 kHz would have finished: an address
    /// that no circuit acknowledges ends after the address byte.
    fn raw_start(&mut self, t: u64) {
        let Some(req) = self.raw_queue.pop_front() else {
            return;
        };
        let n = usize::from(req.len).min(I2C_RAW_MAX_LEN);
        let (result, moved) = match req.op {
            I2cRawOp::Read => {
                self.update_water(t);
                let ns = self.ezo_ns(t);
                let outcome = self.ezo.transact(
                    ns,
                    &I2cTransaction::Read {
                        addr: req.addr,
                        len: req.len,
                    },
                );
                self.raw_outcome(&req, outcome)
            }
            // Known at the end; its duration depends only on whether the address is answered.
            I2cRawOp::Write => (None, if self.ezo_answers(req.addr) { n } else { 0 }),
        };
        self.raw_running = Some(RawRunning {
            req,
            start: t,
            end: t + raw_transaction_us(moved),
            result,
        });
    }

    /// Whether a circuit acknowledges `addr` (present, not `Absent`).
    fn ezo_answers(&self, addr: u8) -> bool {
        Circuit::ALL.iter().any(|&c| {
            let sim = self.ezo.circuit(c);
            sim.address() == addr && sim.fault() != CircuitFault::Absent
        })
    }

    /// The result of a raw transaction's outcome on the emulated bus, and the data bytes the
    /// bus moved (`None`: unreported, a `Silent` circuit).
    fn raw_outcome(
        &mut self,
        req: &RawRequest,
        outcome: Option<SimResult>,
    ) -> (Option<I2cRawResult>, usize) {
        let n = usize::from(req.len).min(I2C_RAW_MAX_LEN);
        let failed = |status| I2cRawResult::without_data(req.tag, req.op, status);
        let (result, moved) = match outcome {
            None => (None, n),
            Some(SimResult::Written) => (Some(failed(I2cRawStatus::Ok)), n),
            Some(SimResult::Read(mut bytes)) => {
                // The master clocks `count` bytes whatever the circuit has: a short answer (a
                // lone 254 or 255) is padded with NULs, as the circuits clock them out.
                bytes.resize(n, 0);
                (I2cRawResult::read_ok(req.tag, &bytes[..n]), n)
            }
            // The address byte was not acknowledged: the master stops after it.
            Some(SimResult::Failed(I2cFailure::AddressNack)) => {
                (Some(failed(I2cRawStatus::AddressNack)), 0)
            }
            Some(SimResult::Failed(f)) => {
                let status = match f {
                    I2cFailure::DataNack => I2cRawStatus::DataNack,
                    I2cFailure::BusTimeout => I2cRawStatus::Timeout,
                    I2cFailure::AddressNack | I2cFailure::Bus => I2cRawStatus::BusError,
                };
                (Some(failed(status)), n)
            }
        };
        if result.is_none_or(|r| r.status != I2cRawStatus::Ok) {
            self.events |= Faults::I2C_ERROR;
        }
        (result, moved)
    }

    /// The running raw transaction ended at `e`: a write is delivered to its circuit now; the
    /// result is queued, stamped with the transaction's start, and the next one starts.
    fn raw_done(&mut self, e: u64) {
        let Some(mut run) = self.raw_running.take() else {
            return;
        };
        if run.req.op == I2cRawOp::Write {
            self.update_water(e);
            let ns = self.ezo_ns(e);
            let n = usize::from(run.req.len).min(I2C_RAW_MAX_LEN);
            let outcome = self.ezo.transact(
                ns,
                &I2cTransaction::Write {
                    addr: run.req.addr,
                    bytes: &run.req.data[..n],
                },
            );
            run.result = self.raw_outcome(&run.req, outcome).0;
        }
        match run.result {
            Some(result) => {
                let stamp = self.mcu_time(run.start);
                self.send_stamped(e, Priority::Reply, result.into(), stamp);
            }
            None => lock(&self.shared).stats.raw_unreported += 1,
        }
        self.raw_start(e);
    }

    fn analog_slot(&mut self, e: u64) {
        let Some(mut a) = self.analog else { return };
        let index = a.slot as u16; // wraps, as the wire index does
        a.slot += 1;
        self.analog = Some(a);
        let p = self.cfg.pressure;
        let counts = if a.channel == p.channel {
            p.counts(self.plant.line_pressure_kpa())
        } else {
            p.floating_counts.min(pipebot_wire::ADC_MAX_COUNTS)
        };
        let sample_time_us = self.mcu_time(e);
        let sample = AnalogSample {
            channel: a.channel,
            index,
            counts,
            sample_time_us,
        };
        if self.send(e, Priority::Stream, sample) {
            lock(&self.shared).stats.analog_samples += 1;
        }
    }

    fn step_plant_to(&mut self, t: u64) {
        let step = u64::from(self.cfg.plant_step_us.max(1));
        while self.sim_us < t {
            let next = (self.sim_us + step).min(t);
            let dt = self.clock.host_s(next - self.sim_us);
            let drive = self.drive_now(self.plant.battery_v());
            let before = self.plant.wheel_angles_rad();
            self.plant.step(dt, &drive);
            let after = self.plant.wheel_angles_rad();
            self.count_edges(before, after, self.sim_us, next);
            self.sim_us = next;
        }
    }

    fn count_edges(&mut self, before: [f64; 3], after: [f64; 3], t0: u64, t1: u64) {
        let k = self.cfg.counts_per_wheel_rev / TAU;
        for i in 0..3 {
            let (x0, x1) = (before[i] * k, after[i] * k);
            let c1 = x1.round() as i64;
            if c1 == self.enc_raw[i] {
                continue;
            }
            let c1f = c1 as f64;
            // round() changes value at the half-integers: the last edge is the one into c1.
            let boundary = if c1 > self.enc_raw[i] {
                c1f - 0.5
            } else {
                c1f + 0.5
            };
            let frac = if (x1 - x0).abs() > 1e-12 {
                ((boundary - x0) / (x1 - x0)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            self.enc_raw[i] = c1;
            self.enc_edge[i] = Some(t0 + (frac * (t1 - t0) as f64).round() as u64);
        }
    }

    fn encoder_counts(&self) -> ([i32; 3], [u32; 3]) {
        // Truncation intended: the counts wrap as i32.
        let counts =
            core::array::from_fn(|i| self.enc_raw[i].wrapping_sub(self.enc_offset[i]) as i32);
        let edges = core::array::from_fn(|i| {
            self.enc_edge[i]
                .filter(|&t| t >= self.boot_sim_us)
                .map_or(0, |t| self.mcu_time(t))
        });
        (counts, edges)
    }

    fn drive_now(&self, battery_v: f64) -> [WheelDrive; 3] {
        core::array::from_fn(|i| {
            let c = self.motors[i];
            match c.mode {
                MotorMode::Drive => {
                    let d = quantize(c.duty, self.cfg.pwm_bits)
                        * f64::from(self.cfg.motor_polarity[i].signum());
                    WheelDrive {
                        mode: MotorMode::Drive,
                        duty: d,
                        voltage_v: d * battery_v,
                    }
                }
                MotorMode::Brake => WheelDrive {
                    mode: MotorMode::Brake,
                    duty: quantize(c.duty, self.cfg.pwm_bits).abs(),
                    voltage_v: 0.0,
                },
                MotorMode::Coast => WheelDrive::COAST,
            }
        })
    }

    /// Queues a frame at `t`, stamped with the MCU time at `t`; false if the buffer was full.
    ///
    /// A dropped frame uses up a sequence number (PROTOCOL.md 4.2): frames are numbered when
    /// they start on the line, so the counter skips one here and the host sees the drop as a
    /// gap exactly where the firmware (which numbers at queueing) would put it.
    fn send(&mut self, t: u64, prio: Priority, msg: impl Into<Message>) -> bool {
        let stamp = self.mcu_time(t);
        self.send_stamped(t, prio, msg.into(), stamp)
    }

    /// [`send`](Self::send) with the header time stamp `time_us` (an event earlier than `t`).
    fn send_stamped(&mut self, t: u64, prio: Priority, msg: Message, time_us: u32) -> bool {
        let ok = self.uart.enqueue(t, prio, msg, time_us);
        if !ok {
            self.events |= Faults::TX_OVERFLOW;
            self.seq = self.seq.wrapping_add(1);
            self.tx_dropped = self.tx_dropped.wrapping_add(1);
            lock(&self.shared).stats.tx_overflows += 1;
        }
        ok
    }

    fn start_frames(&mut self, t: u64) {
        while let Some((q, start)) = self.uart.start_next(t) {
            let mut msg = q.msg;
            let mut time_us = q.time_us;
            if let Message::HeartbeatReply(r) = &mut msg {
                r.mcu_tx_time_us = self.mcu_time(start);
                time_us = r.mcu_tx_time_us;
            }
            let frame = Frame::new(self.seq, time_us, msg);
            self.seq = self.seq.wrapping_add(1);
            match encode_to_buf(&frame) {
                Ok(bytes) => {
                    let mut sh = lock(&self.shared);
                    sh.stats.frames_sent += 1;
                    match frame.msg_type() {
                        MessageType::ImuBurst => sh.stats.imu_bursts += 1,
                        MessageType::SonarEcho => sh.stats.sonar_echoes += 1,
                        _ => {}
                    }
                    drop(sh);
                    self.out.push(Outgoing {
                        bytes,
                        log: SentFrame {
                            seq: frame.seq,
                            msg_type: frame.msg_type(),
                            time_us,
                            start_sim_us: start,
                            boot_count: self.boot_count,
                            delivered: false,
                            touched: false,
                        },
                    });
                }
                Err(e) => tracing::warn!("virtual MCU cannot encode {frame:?}: {e}"),
            }
        }
    }

    fn reboot(&mut self, t: u64, cause: ResetCause, first: bool) {
        if !first {
            self.boot_count = self.boot_count.wrapping_add(1);
            lock(&self.shared).stats.resets += 1;
        }
        lock(&self.shared).stats.boot_count = self.boot_count;
        self.boot_sim_us = t;
        self.cause = cause;
        self.seq = 0;
        self.uart.clear(t);
        self.imu = None;
        self.enc_period_us = 0;
        self.enc_next = None;
        self.sonar = None;
        // A transaction on the bus when the Mega resets is cut off: nothing reports it.
        self.raw_queue.clear();
        self.raw_running = None;
        self.analog = None;
        self.booting_until = t + u64::from(self.cfg.boot_delay_ms) * 1000;
        self.hello_at = Some(self.booting_until);
        self.host_seen = false;
        self.status_period_us = 100_000;
        self.status_next = Some(self.booting_until + self.status_period_us);
        self.motors = [MotorCommand::BRAKE; 3];
        self.motor_deadline = None;
        self.motor_timeout = true;
        self.log_motor(t, MotorSource::Reset);
        let truth = self.plant.imu();
        self.bmi.advance(t, &truth);
        self.bmi.soft_reset(t);
        self.enc_offset = self.enc_raw;
        self.enc_edge = [None; 3];
        self.events = Faults::empty();
        self.rx_errors = 0;
        self.tx_dropped = 0;
        self.last_limited_nack = None;
        tracing::debug!(
            boot_count = self.boot_count,
            cause = cause.0,
            "virtual MCU boot"
        );
    }

    fn log_motor(&self, t: u64, source: MotorSource) {
        let entry = MotorLogEntry {
            sim_time_us: t,
            mcu_time_us: self.mcu_time(t),
            boot_count: self.boot_count,
            source,
            outputs: self.motors,
        };
        lock(&self.shared).log_motor(entry);
    }

    fn send_hello(&mut self, t: u64) {
        let mut capabilities = Capabilities::PERSISTENT_BOOT_COUNT;
        if self.cfg.current_sense {
            capabilities |= Capabilities::CURRENT_SENSE;
        }
        let hello = Hello {
            protocol_version: PROTOCOL_VERSION,
            firmware_id: self.cfg.firmware_id,
            boot_count: self.boot_count,
            capabilities,
            reset_cause: self.cause,
        };
        self.send(t, Priority::Reply, hello);
    }

    fn send_status(&mut self, t: u64) {
        let battery_mv = (self.plant.battery_v() * 1000.0)
            .round()
            .clamp(0.0, 65_535.0) as u16;
        let motor_current_ma = self.cfg.current_sense.then(|| {
            self.plant
                .motor_currents_a()
                .map(|i| (i.abs() * 1000.0).round().min(65_535.0) as u16)
        });
        let mut faults = self.events;
        if self.motor_timeout {
            faults |= Faults::MOTOR_TIMEOUT;
        }
        if self.cause.contains(ResetCause::BROWN_OUT) {
            faults |= Faults::BROWNOUT_RESET;
        }
        if self.cause.contains(ResetCause::WATCHDOG) {
            faults |= Faults::WATCHDOG_RESET;
        }
        let status = Status {
            battery_mv,
            motor_current_ma,
            faults,
            rx_frame_errors: self.rx_errors,
            tx_frames_dropped: self.tx_dropped,
        };
        if self.send(t, Priority::Stream, status) {
            self.events = Faults::empty();
        }
    }

    fn motor_timeout_expired(&mut self, t: u64) {
        self.motor_deadline = None;
        self.motors = [MotorCommand::BRAKE; 3];
        self.motor_timeout = true;
        lock(&self.shared).stats.motor_timeouts += 1;
        self.log_motor(t, MotorSource::Timeout);
        self.send_status(t);
    }

    fn i2c_read(&mut self, t: u64, addr: u8, reg: u8, out: &mut [u8]) -> Result<(), I2cStatus> {
        let r = if addr != self.cfg.imu.address || !self.imu_present {
            Err(I2cStatus::AddressNack)
        } else {
            let truth = self.plant.imu();
            self.bmi.read(t, reg, out, &truth)
        };
        if r.is_err() {
            self.events |= Faults::I2C_ERROR;
        }
        r
    }

    fn i2c_write(&mut self, t: u64, addr: u8, reg: u8, data: &[u8]) -> Result<(), I2cStatus> {
        let r = if addr != self.cfg.imu.address || !self.imu_present {
            Err(I2cStatus::AddressNack)
        } else {
            let truth = self.plant.imu();
            self.bmi.write(t, reg, data, &truth)
        };
        if r.is_err() {
            self.events |= Faults::I2C_ERROR;
        }
        r
    }

    fn imu_slot(&mut self, e: u64) {
        let Some(mut s) = self.imu else { return };
        let index = s.slot as u16; // wraps, as the wire index does
        s.slot += 1;
        let mut data = [0u8; BMI160_BURST_LEN];
        let len = usize::from(s.len).min(BMI160_BURST_LEN);
        let delivered = !self.uart.imu_pending(e)
            && self
                .i2c_read(e, s.addr, s.start_reg, &mut data[..len])
                .is_ok()
            && self.send(
                e,
                Priority::Stream,
                ImuBurst {
                    index,
                    missed: s.missed,
                    data,
                },
            );
        if !delivered {
            s.missed = s.missed.wrapping_add(1);
            self.events |= Faults::IMU_OVERRUN;
            lock(&self.shared).stats.imu_missed += 1;
        }
        self.imu = Some(s);
    }

    fn sonar_trigger(&mut self, e: u64) {
        let Some(mut s) = self.sonar else { return };
        s.next_trigger = e + s.period_us;
        let trigger_time_us = self.mcu_time(e);
        if self.sonar_stuck {
            self.events |= Faults::SONAR_STUCK;
            self.sonar = Some(s);
            self.send(
                e,
                Priority::Stream,
                SonarEcho {
                    trigger_time_us,
                    echo_width_us: 0,
                    status: SonarStatus::Stuck,
                },
            );
            return;
        }
        let p = &self.cfg.sonar;
        let width_us = self
            .plant
            .range_ahead_m()
            .filter(|d| (p.min_range_m..=p.max_range_m).contains(d))
            .map(|d| (2.0 * d / p.sound_speed_m_s * 1e6 * self.clock.rate()).round() as u64);
        let fall = width_us.map(|w| e + TRIGGER_PULSE_US + u64::from(p.echo_delay_us) + w);
        s.pending = Some(match (fall, width_us) {
            (Some(end), Some(w)) if end - e <= s.timeout_us => (
                end,
                SonarEcho {
                    trigger_time_us,
                    echo_width_us: w as u32,
                    status: SonarStatus::Ok,
                },
            ),
            _ => (
                e + s.timeout_us,
                SonarEcho {
                    trigger_time_us,
                    echo_width_us: 0,
                    status: SonarStatus::NoEcho,
                },
            ),
        });
        self.sonar = Some(s);
    }

    /// A frame passed the codec's checks; `rx` = arrival of its closing delimiter.
    pub(crate) fn on_frame(&mut self, frame: Frame, rx: u64) {
        let t = rx.max(self.sim_us);
        self.advance_to(t);
        if t < self.booting_until {
            lock(&self.shared).stats.rx_ignored_booting += 1;
            return;
        }
        if !self.host_seen {
            self.host_seen = true;
            self.hello_at = None;
        }
        match frame.msg {
            Message::HelloRequest(_) => self.send_hello(t),
            Message::Heartbeat(h) => {
                let reply = HeartbeatReply {
                    id: h.id,
                    host_time_us: h.host_time_us,
                    mcu_rx_time_us: self.mcu_time(rx.max(self.boot_sim_us)),
                    mcu_tx_time_us: 0, // filled in when it starts on the line
                };
                self.send(t, Priority::Reply, reply);
            }
            Message::I2cWrite(w) => {
                if w.addr > 0x7F {
                    return self.reject(t, &frame, 1);
                }
                let status = match self.i2c_write(t, w.addr, w.reg, w.bytes()) {
                    Ok(()) => I2cStatus::Ok,
                    Err(s) => s,
                };
                self.send(t, Priority::Reply, I2cWriteReply { tag: w.tag, status });
            }
            Message::I2cRead(r) => {
                if r.addr > 0x7F {
                    return self.reject(t, &frame, 1);
                }
                if r.count == 0 {
                    return self.reject(t, &frame, 3);
                }
                let mut data = [0u8; I2C_MAX_LEN];
                let n = usize::from(r.count).min(I2C_MAX_LEN);
                let reply = match self.i2c_read(t, r.addr, r.reg, &mut data[..n]) {
                    Ok(()) => I2cReadReply {
                        tag: r.tag,
                        status: I2cStatus::Ok,
                        len: r.count,
                        data,
                    },
                    Err(status) => I2cReadReply {
                        tag: r.tag,
                        status,
                        len: 0,
                        data: [0; I2C_MAX_LEN],
                    },
                };
                self.send(t, Priority::Reply, reply);
            }
            Message::ImuStreamStart(s) => {
                if s.addr > 0x7F {
                    return self.reject(t, &frame, 0);
                }
                if s.len == 0 {
                    return self.reject(t, &frame, 2);
                }
                if s.period_us < IMU_MIN_PERIOD_US {
                    return self.reject(t, &frame, 3);
                }
                self.imu = Some(ImuStream {
                    addr: s.addr,
                    start_reg: s.start_reg,
                    len: s.len,
                    period_us: u64::from(s.period_us),
                    t0: t,
                    slot: 0,
                    missed: 0,
                });
            }
            Message::ImuStreamStop(_) => self.imu = None,
            Message::SonarConfigure(c) => {
                if c.period_ms < SONAR_MIN_PERIOD_MS {
                    return self.reject(t, &frame, 1);
                }
                if c.echo_timeout_us == 0 || c.echo_timeout_us > SONAR_MAX_TIMEOUT_US {
                    return self.reject(t, &frame, 3);
                }
                self.sonar = c.enabled.then_some(Sonar {
                    period_us: u64::from(c.period_ms) * 1000,
                    timeout_us: u64::from(c.echo_timeout_us),
                    next_trigger: t,
                    pending: None,
                });
            }
            Message::EncoderConfigure(c) => {
                self.enc_period_us = u64::from(c.period_ms) * 1000;
                self.enc_next = (c.period_ms > 0).then_some(t);
            }
            Message::StatusConfigure(c) => {
                self.status_period_us = u64::from(c.period_ms) * 1000;
                self.status_next = (c.period_ms > 0).then_some(t + self.status_period_us);
            }
            Message::I2cRawWrite(w) => {
                if w.addr > 0x7F {
                    return self.reject(t, &frame, 1);
                }
                if w.len == 0 {
                    return self.reject(t, &frame, 2);
                }
                let req = RawRequest {
                    tag: w.tag,
                    addr: w.addr,
                    op: I2cRawOp::Write,
                    len: w.len,
                    data: w.data,
                };
                self.raw_request(t, req);
            }
            Message::I2cRawRead(r) => {
                if r.addr > 0x7F {
                    return self.reject(t, &frame, 1);
                }
                if r.count == 0 {
                    return self.reject(t, &frame, 2);
                }
                let req = RawRequest {
                    tag: r.tag,
                    addr: r.addr,
                    op: I2cRawOp::Read,
                    len: r.count,
                    data: [0; I2C_RAW_MAX_LEN],
                };
                self.raw_request(t, req);
            }
            Message::AnalogConfigure(c) => {
                if c.channel > ANALOG_MAX_CHANNEL {
                    return self.reject(t, &frame, 0);
                }
                if c.period_ms != 0 && c.period_ms < ANALOG_MIN_PERIOD_MS {
                    return self.reject(t, &frame, 1);
                }
                self.analog = (c.period_ms > 0).then_some(AnalogStream {
                    channel: c.channel,
                    period_us: u64::from(c.period_ms) * 1000,
                    t0: t,
                    slot: 0,
                });
            }
            Message::MotorSet(m) => {
                self.motors = m.motors;
                self.motor_deadline = Some(rx.max(t) + u64::from(MOTOR_TIMEOUT_MS) * 1000);
                lock(&self.shared).stats.motor_sets += 1;
                self.log_motor(t, MotorSource::Host { seq: frame.seq });
                if self.motor_timeout {
                    self.motor_timeout = false;
                    self.send_status(t);
                }
            }
            // MCU → host types never get here: the decoder counts them as unknown.
            _ => {}
        }
    }

    fn reject(&mut self, t: u64, frame: &Frame, detail: u8) {
        self.rx_errors = self.rx_errors.wrapping_add(1);
        lock(&self.shared).stats.app_rejected += 1;
        self.nack(
            t,
            Nack {
                ref_type: frame.msg_type().code(),
                ref_seq: frame.seq,
                code: NackCode::BadArgument,
                detail,
            },
        );
    }

    fn nack(&mut self, t: u64, nack: Nack) {
        if self.send(t, Priority::Reply, nack) {
            lock(&self.shared).stats.nacks_sent += 1;
        }
    }

    /// A received frame failed the checks of PROTOCOL.md section 5.
    pub(crate) fn on_rx_error(&mut self, err: DecodeError, rx: u64) {
        let t = rx.max(self.sim_us);
        self.advance_to(t);
        if t < self.booting_until {
            lock(&self.shared).stats.rx_ignored_booting += 1;
            return;
        }
        self.rx_errors = self.rx_errors.wrapping_add(1);
        let limited = matches!(
            err,
            DecodeError::Cobs
                | DecodeError::Oversize
                | DecodeError::TooShort { .. }
                | DecodeError::Crc { .. }
        );
        if limited {
            if self
                .last_limited_nack
                .is_some_and(|last| t < last + NACK_LIMIT_US)
            {
                return;
            }
            self.last_limited_nack = Some(t);
        }
        self.nack(t, err.to_nack());
    }

    /// A host opened the port (seen by the reader at `t`).
    pub(crate) fn on_host_attached(&mut self, t: u64) {
        self.advance_to(t);
        if self.cfg.reset_on_open {
            self.reboot(t, ResetCause::EXTERNAL, false);
        } else if !self.host_seen && t >= self.booting_until {
            // The Hello repeat that "happens" to fall right after the open.
            self.send_hello(t);
            self.hello_at = Some(t + u64::from(self.cfg.hello_repeat_ms.max(1)) * 1000);
        }
    }

    /// Reboots at `t`.
    pub(crate) fn reset(&mut self, t: u64, cause: ResetCause) {
        self.advance_to(t);
        self.reboot(t, cause, false);
    }

    /// Runs `f` on the plant at `t`.
    pub(crate) fn with_plant(&mut self, t: u64, f: impl FnOnce(&mut dyn Plant)) {
        self.advance_to(t);
        f(&mut *self.plant);
    }

    /// Knob: the HC-SR04's echo line is stuck high.
    pub(crate) fn set_sonar_stuck(&mut self, stuck: bool) {
        self.sonar_stuck = stuck;
    }

    /// Knob: the BMI160 answers its address.
    pub(crate) fn set_imu_present(&mut self, present: bool) {
        self.imu_present = present;
    }

    /// Knob: the CHIP_ID the BMI160 presents.
    pub(crate) fn set_chip_id(&mut self, id: u8) {
        self.bmi.set_chip_id(id);
    }

    /// Runs `f` on the EZO circuits at `t` (their probes moved on to `t` first).
    pub(crate) fn with_ezo(&mut self, t: u64, f: impl FnOnce(&mut SimBus)) {
        self.advance_to(t);
        self.update_water(t);
        f(&mut self.ezo);
    }

    /// Replaces the water profile at `t` (the probes see it from now on, through their lag).
    pub(crate) fn set_water(&mut self, t: u64, water: crate::probes::WaterProfile) {
        self.advance_to(t);
        self.update_water(t);
        self.cfg.water = water;
        self.update_water(t);
    }

    /// Ground truth at `t`.
    pub(crate) fn truth(&mut self, t: u64) -> Truth {
        self.advance_to(t);
        let (encoder_counts, encoder_last_edge_us) = self.encoder_counts();
        let battery_v = self.plant.battery_v();
        Truth {
            mcu_time_us: self.mcu_time(t),
            sim_time_us: t,
            host_time_s: self.clock.host_s(t),
            boot_count: self.boot_count,
            imu: self.plant.imu(),
            range_ahead_m: self.plant.range_ahead_m(),
            arc_length_m: self.plant.arc_length_m(),
            speed_m_s: self.plant.speed_m_s(),
            wheel_angles_rad: self.plant.wheel_angles_rad(),
            wheel_speeds_rad_s: self.plant.wheel_speeds_rad_s(),
            battery_v,
            motor_currents_a: self.plant.motor_currents_a(),
            encoder_counts,
            encoder_last_edge_us,
            motor_outputs: self.motors,
            wheel_drive: self.drive_now(battery_v),
            motor_timeout: self.motor_timeout,
            accel_mode: self.bmi.modes().0,
            gyro_mode: self.bmi.modes().1,
            water: self.cfg.water.at(self.plant.arc_length_m()),
            line_pressure_kpa: self.plant.line_pressure_kpa(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{SimplePlant, SimplePlantParams};
    use pipebot_wire::{
        Decoder, Direction, EncoderConfigure, Heartbeat, I2cRead, I2cWrite, ImuStreamStart,
        MotorSet, SonarConfigure, StatusConfigure,
    };
    use std::time::Instant;

    struct Rig {
        fw: Firmware,
        dec: Decoder,
        got: Vec<(u64, Frame)>,
        seq: u16,
    }

    impl Rig {
        fn new(cfg: VmcuConfig, params: SimplePlantParams) -> Self {
            let shared = Arc::new(Mutex::new(Shared::new(1000)));
            let clock = SimClock::new(Instant::now(), cfg.clock_drift_ppm);
            let fw = Firmware::new(cfg, clock, Box::new(SimplePlant::new(params)), shared);
            Self {
                fw,
                dec: Decoder::accepting(Direction::McuToHost),
                got: Vec::new(),
                seq: 0,
            }
        }

        fn run(&mut self, t: u64) {
            self.fw.advance_to(t);
            for o in self.fw.take_output() {
                let mut frames = Vec::new();
                self.dec.push(&o.bytes, |r| frames.push(r.unwrap()));
                for f in frames {
                    self.got.push((o.log.start_sim_us, f));
                }
            }
        }

        fn host(&mut self, t: u64, msg: impl Into<Message>) {
            self.run(t);
            let f = Frame::new(self.seq, 0, msg);
            self.seq += 1;
            self.fw.on_frame(f, t);
            self.run(t);
        }

        fn of(&self, ty: MessageType) -> Vec<(u64, Frame)> {
            self.got
                .iter()
                .filter(|(_, f)| f.msg_type() == ty)
                .copied()
                .collect()
        }
    }

    fn cfg() -> VmcuConfig {
        VmcuConfig {
            clock_drift_ppm: 0.0,
            ..VmcuConfig::default()
        }
    }

    #[test]
    fn quantizes_like_the_mega() {
        assert_eq!(quantize(32767, 8), 1.0);
        assert_eq!(quantize(-32768, 8), -1.0);
        assert_eq!(quantize(127, 8), 0.0);
        assert_eq!(quantize(128, 8), 1.0 / 255.0);
        assert_eq!(quantize(16384, 15), 16384.0 / 32767.0);
    }

    #[test]
    fn boots_repeats_hello_then_serves() {
        let mut r = Rig::new(cfg(), SimplePlantParams::default());
        r.run(49_999);
        assert!(r.got.is_empty());
        r.run(50_000);
        let h = r.of(MessageType::Hello);
        assert_eq!(h.len(), 1);
        assert_eq!(h[0].1.seq, 0);
        assert_eq!(h[0].1.time_us, 4_000_050_000);
        r.run(1_060_000);
        assert_eq!(r.of(MessageType::Hello).len(), 2, "repeated after 1 s");
        assert_eq!(r.of(MessageType::Status).len(), 10);
        r.host(
            1_100_000,
            Heartbeat {
                id: 9,
                host_time_us: 77,
            },
        );
        let Message::HeartbeatReply(hb) = r.of(MessageType::HeartbeatReply)[0].1.msg else {
            panic!()
        };
        assert_eq!((hb.id, hb.host_time_us), (9, 77));
        assert_eq!(hb.mcu_rx_time_us, 4_001_100_000);
        r.run(3_100_000);
        assert_eq!(
            r.of(MessageType::Hello).len(),
            2,
            "no repeat after a valid frame"
        );
        // Bad arguments are nacked with the field offset.
        r.host(
            3_200_000,
            SonarConfigure {
                enabled: true,
                period_ms: 59,
                echo_timeout_us: 38_000,
            },
        );
        r.host(
            3_200_000,
            I2cRead {
                tag: 1,
                addr: 0x68,
                reg: 0,
                count: 0,
            },
        );
        r.run(3_300_000);
        let n: Vec<_> = r
            .of(MessageType::Nack)
            .iter()
            .map(|(_, f)| match f.msg {
                Message::Nack(n) => (n.ref_type, n.code, n.detail),
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(
            n,
            [
                (0x87, NackCode::BadArgument, 1),
                (0x84, NackCode::BadArgument, 3)
            ]
        );
    }

    #[test]
    fn streams_on_the_grid_and_times_out_the_motors() {
        let mut r = Rig::new(cfg(), SimplePlantParams::default());
        let t = 100_000;
        r.host(t, I2cWrite::new(1, 0x68, 0x7E, &[0x11]).unwrap());
        r.host(
            t,
            ImuStreamStart {
                addr: 0x68,
                start_reg: 0x0C,
                len: 16,
                period_us: 5000,
            },
        );
        r.host(t, EncoderConfigure { period_ms: 5 });
        r.host(t, StatusConfigure { period_ms: 0 });
        r.host(
            t,
            MotorSet {
                motors: [MotorCommand {
                    mode: MotorMode::Drive,
                    duty: 16384,
                }; 3],
            },
        );
        r.run(t + 1_000_000);
        let bursts = r.of(MessageType::ImuBurst);
        assert_eq!(bursts.len(), 201);
        for (k, (_, f)) in bursts.iter().enumerate() {
            assert_eq!(f.time_us, 4_000_000_000 + t as u32 + 5000 * k as u32);
            let Message::ImuBurst(b) = f.msg else {
                panic!()
            };
            assert_eq!(b.index as usize, k);
            assert_eq!(b.missed, 0);
        }
        // The accelerometer started 4 ms after its command: bursts from then on see gravity.
        let z = |f: &Frame| match f.msg {
            Message::ImuBurst(b) => i16::from_le_bytes([b.data[10], b.data[11]]),
            _ => unreachable!(),
        };
        assert_eq!(z(&bursts[0].1), 0);
        assert!(
            (z(&bursts[1].1) - 16384).abs() < 1000,
            "{}",
            z(&bursts[1].1)
        );
        assert_eq!(
            r.fw.truth(t + 1_000_000).accel_mode,
            crate::bmi160::AccMode::Normal
        );
        // Motor timeout 250 ms after the MotorSet: a Status with MOTOR_TIMEOUT at that time.
        let statuses = r.of(MessageType::Status);
        let timeout: Vec<_> = statuses
            .iter()
            .filter(|(_, f)| matches!(f.msg, Message::Status(s) if s.faults.contains(Faults::MOTOR_TIMEOUT)))
            .collect();
        assert_eq!(timeout.len(), 1, "{statuses:?}");
        assert_eq!(timeout[0].1.time_us, 4_000_000_000 + t as u32 + 250_000);
        let enc = r.of(MessageType::EncoderCounts);
        let Message::EncoderCounts(last) = enc.last().unwrap().1.msg else {
            panic!()
        };
        assert!(last.counts[0] > 100, "{last:?}");
    }

    #[test]
    fn sonar_measures_the_wall() {
        let mut r = Rig::new(
            cfg(),
            SimplePlantParams {
                wall_distance_m: Some(1.0),
                ..SimplePlantParams::default()
            },
        );
        r.host(
            100_000,
            SonarConfigure {
                enabled: true,
                period_ms: 60,
                echo_timeout_us: 38_000,
            },
        );
        r.run(400_000);
        let echoes = r.of(MessageType::SonarEcho);
        assert_eq!(echoes.len(), 5);
        let c = 331.3 + 0.606 * 20.0;
        let expect = (2.0 / c * 1e6_f64).round() as u32;
        for (k, (_, f)) in echoes.iter().enumerate() {
            let Message::SonarEcho(e) = f.msg else {
                panic!()
            };
            assert_eq!(e.status, SonarStatus::Ok);
            assert_eq!(e.echo_width_us, expect);
            assert_eq!(e.trigger_time_us, 4_000_100_000 + 60_000 * k as u32);
            assert_eq!(f.time_us, e.trigger_time_us + 10 + 460 + expect);
        }
    }

    /// A reset cuts the raw transaction on the bus and the queue behind it (nothing reports
    /// them: the host's timeout does) and stops the analog stream. A write cut before its STOP
    /// never reaches the circuit; one that completed does, and the circuit keeps it across the
    /// MCU's reset (its supply is the robot's).
    #[test]
    fn a_reset_drops_the_raw_queue_and_the_analog_stream_but_not_the_circuits_state() {
        use pipebot_wire::{AnalogConfigure, I2cRawRead, I2cRawWrite};
        let mut r = Rig::new(cfg(), SimplePlantParams::default());
        let boot = 100_000; // past the boot window
        r.host(boot, StatusConfigure { period_ms: 0 });
        r.host(
            boot,
            AnalogConfigure {
                channel: 1,
                period_ms: 10,
            },
        );
        r.host(boot + 1, I2cRawWrite::new(1, 0x63, b"R").unwrap());
        for tag in 2..5 {
            r.host(
                boot + 2,
                I2cRawRead {
                    tag,
                    addr: 0x63,
                    count: 32,
                },
            );
        }
        r.run(boot + 100); // "R" (200 µs) still on the bus
        assert!(r.of(MessageType::I2cRawResult).is_empty());
        r.fw.reset(boot + 100, ResetCause::EXTERNAL);
        r.run(boot + 500_000);
        let results = r.of(MessageType::I2cRawResult);
        assert!(results.is_empty(), "{results:?}");
        let samples = r.of(MessageType::AnalogSample);
        assert!(
            samples.iter().all(|(t, _)| *t <= boot + 100),
            "no sample after the reset: {samples:?}"
        );
        let results = |r: &Rig| -> Vec<I2cRawResult> {
            r.of(MessageType::I2cRawResult)
                .into_iter()
                .filter_map(|(_, f)| match f.msg {
                    Message::I2cRawResult(x) => Some(x),
                    _ => None,
                })
                .collect()
        };
        // The cut "R" never reached the circuit: it has nothing to send.
        let again = boot + 1_500_000;
        r.host(again, StatusConfigure { period_ms: 0 });
        let read = |tag| I2cRawRead {
            tag,
            addr: 0x63,
            count: 8,
        };
        r.host(again, read(9));
        r.run(again + 10_000);
        assert_eq!(results(&r)[0].data[0], 255, "{:?}", results(&r));
        // A complete "R" before a reset: its reply waits for the next boot.
        r.host(again + 20_000, I2cRawWrite::new(10, 0x63, b"R").unwrap());
        r.run(again + 30_000);
        r.fw.reset(again + 30_000, ResetCause::EXTERNAL);
        let later = again + 1_500_000;
        r.host(later, StatusConfigure { period_ms: 0 });
        r.host(later, read(11));
        r.run(later + 10_000);
        let got = results(&r);
        assert_eq!(got.len(), 3, "{got:?}");
        assert_eq!((got[2].tag, got[2].status), (11, I2cRawStatus::Ok));
        assert_eq!(
            got[2].data[0], 1,
            "the reading survived the MCU's reset: {got:?}"
        );
    }
}
