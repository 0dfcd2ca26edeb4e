//! The water-quality probes and the line pressure in the driver thread: the EZO circuits'
//! driver ([`pipebot_ezo::EzoBus`]) carried over the link's raw I²C messages, the pressure
//! transducer ([`pipebot_pressure::PressureSensor`]) fed by the MCU's analog stream, and the
//! probe commands of the daemon's probe service (`pipebot/probe/cmd` → `pipebot/probe/reply`).
//!
//! How the link carries the EZO transactions (docs/probes.md, "Host side"): each transaction
//! the driver's `poll` returns goes out as one `I2cRawWrite` or `I2cRawRead` with a fresh tag (a
//! counter of this link, never reused for a retry); the `I2cRawResult` with that tag is the
//! driver's `on_reply`; a result with any other tag is late (its transaction was timed out and
//! retried) and is dropped and counted; `Busy` (the MCU's raw queue was full, nothing was done)
//! sends the same transaction again 10 ms later with a new tag, within the driver's own
//! timeout. One transaction is outstanding at a time, as the driver wants.
//!
//! Reading cycles (RTD first, then pH, EC and DO compensated with its temperature, and ORP)
//! start every `probes.cycle_s` while the link is up, all mission long: the probes sit in the
//! flow and the measurement service picks the readings it needs. Every reading or fault the
//! driver reports is one `ProbeReading`; a failed circuit is a fault, never a value.
//!
//! Everything here is allocation-free after construction: fixed arrays for the requests in
//! progress, replies formatted with `core::fmt` into fixed buffers, faults logged only when a
//! circuit's status changes, counters for the rest ([`ProbeCounters`]).

use core::fmt::{self, Write as _};

use pipebot_bus::{Bus, Publisher, Subscriber};
use pipebot_config::ProbesConfig;
use pipebot_ezo::{
    Calibration, CalibrationState, Circuit, Command, CommandBytes, EzoBus, EzoBusConfig, EzoError,
    EzoEvent, Firmware, I2cFailure, I2cResult, I2cTransaction, ProbeConfig, QueueError, Reply,
};
use pipebot_msgs::{
    CalPoint, FixedStr, PROBE_FLAG_OUT_OF_SPEC, PROBE_FLAG_TEMP_COMPENSATED, PressureSample,
    ProbeAction, ProbeReading, ProbeReply, ProbeRequest, ProbeStatus, Quantity, source, topics,
};
use pipebot_pressure::{PressureConfig, PressureSensor};
use pipebot_wire::{
    AnalogConfigure, AnalogSample, I2cRawOp, I2cRawRead, I2cRawResult, I2cRawStatus, I2cRawWrite,
    MessageType, Nack, Outbox, TimeBase,
};

use crate::{NodeCounters, NodeError, publish};

const MS: u64 = 1_000_000;
/// A raw request the MCU answered `Busy` goes out again this much later (its queue of four
/// drains in ~12 ms of 32-byte reads).
const BUSY_RESEND_NS: u64 = 10 * MS;
/// A probe request not finished by then is answered refused (a calibration behind a cycle
/// takes ~3 s, a `Read` at most two cycles).
pub const REQUEST_TIMEOUT_NS: u64 = 20_000 * MS;
/// Probe requests in progress at once; another is answered refused (busy).
pub const MAX_REQUESTS: usize = 4;
/// Retry of a cycle the driver's queue could not take, ns.
const CYCLE_RETRY_NS: u64 = 100 * MS;
/// The circuits in the configuration's order (`probes.fitted`), for replies.
const ORDER: [Circuit; 5] = [
    Circuit::Rtd,
    Circuit::Ph,
    Circuit::Orp,
    Circuit::Ec,
    Circuit::Do,
];

/// What the probes' side of the driver thread dropped, refused or counted (all since start).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ProbeCounters {
    /// Reading cycles started.
    pub cycles: u64,
    /// Cycle starts the EZO driver's queue could not take (retried 100 ms later).
    pub cycles_deferred: u64,
    /// `ProbeReading`s published with a value.
    pub readings: u64,
    /// `ProbeReading`s published as a fault (no value).
    pub reading_faults: u64,
    /// Driver values of a quantity the bus messages do not carry (TDS, salinity, …: not
    /// enabled by this node's configuration), dropped.
    pub readings_unmapped: u64,
    /// `I2cRawResult`s whose tag was not the outstanding transaction's (late: it had been
    /// timed out), dropped.
    pub late_results: u64,
    /// Raw requests the MCU answered `Busy`, sent again with a new tag.
    pub busy_resends: u64,
    /// Nacks of raw requests and analog configurations.
    pub nacks: u64,
    /// `PressureSample`s published (values and faults).
    pub pressure_samples: u64,
    /// Of these, faults (open wire, short).
    pub pressure_faults: u64,
    /// Pressure samples lost (gaps in the MCU's sample index).
    pub pressure_lost: u64,
    /// Analog samples of a channel other than the transducer's, dropped.
    pub analog_other_channel: u64,
    /// Probe requests received from the daemon.
    pub requests: u64,
    /// Of these, answered refused (bad field, busy, link down, failed, timed out).
    pub requests_refused: u64,
    /// Probe requests stamped before this node subscribed (a restarted node's replay of the
    /// topic's last sample): not executed, not answered.
    pub requests_stale: u64,
    /// Probe requests of a publisher that is not the daemon's, ignored.
    pub requests_foreign: u64,
}

/// A fixed buffer `core::fmt` writes into, truncating (at a character boundary) what does not
/// fit: replies and details are formatted without allocating.
struct Text<const N: usize> {
    buf: [u8; N],
    len: usize,
}

impl<const N: usize> Text<N> {
    const fn new() -> Self {
        Self {
            buf: [0; N],
            len: 0,
        }
    }

    fn as_str(&self) -> &str {
        // Only whole characters are copied in.
        core::str::from_utf8(&self.buf[..self.len]).unwrap_or_default()
    }

    fn fixed<const M: usize>(&self) -> FixedStr<M> {
        FixedStr::new(self.as_str())
    }
}

impl<const N: usize> fmt::Write for Text<N> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let room = N - self.len;
        let mut n = s.len().min(room);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        // Truncation is not an error: the rest of the formatting is simply dropped.
        Ok(())
    }
}

/// The bus quantity a circuit's main reading is.
const fn quantity_of(c: Circuit) -> Quantity {
    match c {
        Circuit::Ph => Quantity::Ph,
        Circuit::Orp => Quantity::Orp,
        Circuit::Ec => Quantity::Conductivity,
        Circuit::Do => Quantity::DissolvedOxygen,
        Circuit::Rtd => Quantity::Temperature,
    }
}

/// The circuit that measures `q` (`None`: the pressure).
const fn circuit_of(q: Quantity) -> Option<Circuit> {
    match q {
        Quantity::Ph => Some(Circuit::Ph),
        Quantity::Orp => Some(Circuit::Orp),
        Quantity::Conductivity => Some(Circuit::Ec),
        Quantity::DissolvedOxygen => Some(Circuit::Do),
        Quantity::Temperature => Some(Circuit::Rtd),
        Quantity::Pressure => None,
    }
}

/// The bus quantity of a driver value (`None`: one the bus messages do not carry).
const fn bus_quantity(q: pipebot_ezo::Quantity) -> Option<Quantity> {
    use pipebot_ezo::Quantity as Q;
    match q {
        Q::Ph => Some(Quantity::Ph),
        Q::Orp => Some(Quantity::Orp),
        Q::Conductivity => Some(Quantity::Conductivity),
        Q::DissolvedOxygen => Some(Quantity::DissolvedOxygen),
        Q::Temperature => Some(Quantity::Temperature),
        _ => None,
    }
}

/// Decimals of a value in replies (the circuits' own resolution).
const fn decimals(q: Quantity) -> usize {
    match q {
        Quantity::Ph | Quantity::Temperature => 3,
        Quantity::DissolvedOxygen => 2,
        Quantity::Orp | Quantity::Conductivity | Quantity::Pressure => 1,
    }
}

/// The calibration point's name in the configuration's and the CLI's words.
const fn point_key(p: CalPoint) -> &'static str {
    match p {
        CalPoint::Mid => "mid",
        CalPoint::Low => "low",
        CalPoint::High => "high",
        CalPoint::Dry => "dry",
        CalPoint::Single => "single",
        CalPoint::Atmospheric => "atmospheric",
        CalPoint::Zero => "zero",
    }
}

/// The points a circuit can be calibrated at.
const fn points_of(c: Circuit) -> &'static str {
    match c {
        Circuit::Ph => "mid, low, high",
        Circuit::Ec => "dry, single, low, high",
        Circuit::Do => "atmospheric, zero",
        Circuit::Orp | Circuit::Rtd => "single",
    }
}

/// The driver's calibration command for `point` with the standard's `value`; `None` when the
/// circuit has no such point (pH `dry`, …).
fn calibration(c: Circuit, point: CalPoint, value: f64) -> Option<Calibration> {
    Some(match (c, point) {
        (Circuit::Ph, CalPoint::Mid) => Calibration::PhMid(value),
        (Circuit::Ph, CalPoint::Low) => Calibration::PhLow(value),
        (Circuit::Ph, CalPoint::High) => Calibration::PhHigh(value),
        (Circuit::Ec, CalPoint::Dry) => Calibration::EcDry,
        (Circuit::Ec, CalPoint::Single) => Calibration::EcSingle(value),
        (Circuit::Ec, CalPoint::Low) => Calibration::EcLow(value),
        (Circuit::Ec, CalPoint::High) => Calibration::EcHigh(value),
        (Circuit::Do, CalPoint::Atmospheric) => Calibration::DoAtmospheric,
        (Circuit::Do, CalPoint::Zero) => Calibration::DoZero,
        (Circuit::Orp, CalPoint::Single) => Calibration::Orp(value),
        (Circuit::Rtd, CalPoint::Single) => Calibration::Rtd(value),
        _ => return None,
    })
}

/// The reading's status for a driver error: what the bus message can say of it.
fn status_of(e: &EzoError) -> ProbeStatus {
    match e {
        EzoError::NoProbe { .. }
        | EzoError::Bus {
            failure: I2cFailure::AddressNack,
            ..
        } => ProbeStatus::NoProbe,
        EzoError::Bus { .. } => ProbeStatus::BusError,
        EzoError::Timeout { .. } | EzoError::StillProcessing { .. } => ProbeStatus::Timeout,
        EzoError::Garbage { .. } | EzoError::NoData { .. } => ProbeStatus::Garbage,
        EzoError::Syntax { .. } | EzoError::Encode(_) => ProbeStatus::Syntax,
        EzoError::OutOfRange { .. } => ProbeStatus::OutOfRange,
        EzoError::LinkDown { .. } => ProbeStatus::LinkDown,
    }
}

/// The command a driver error concerns (`None`: nothing was encoded).
fn command_of(e: &EzoError) -> Option<CommandBytes> {
    match *e {
        EzoError::Syntax { command, .. }
        | EzoError::NoData { command, .. }
        | EzoError::StillProcessing { command, .. }
        | EzoError::Garbage { command, .. }
        | EzoError::OutOfRange { command, .. }
        | EzoError::NoProbe { command, .. }
        | EzoError::Timeout { command, .. }
        | EzoError::Bus { command, .. }
        | EzoError::LinkDown { command, .. } => Some(command),
        EzoError::Encode(_) => None,
    }
}

/// Whether a command is a reading (`R`, `RT,<t>`): only cycles send them.
fn is_reading(command: &CommandBytes) -> bool {
    command.as_bytes().first() == Some(&b'R')
}

/// A short account of a fault for `ProbeReading::detail` (40 bytes): what happened and the
/// command; the full error goes to the log when the circuit's status changes.
fn short_detail(e: &EzoError, out: &mut impl fmt::Write) -> fmt::Result {
    match e {
        EzoError::Syntax { command, .. } => write!(out, "code 2 to {command}"),
        EzoError::NoData { command, .. } => write!(out, "code 255 after {command}"),
        EzoError::StillProcessing { command, reads, .. } => {
            write!(out, "254 on {reads} reads of {command}")
        }
        EzoError::Garbage {
            command, reason, ..
        } => write!(out, "{command}: {reason}"),
        EzoError::OutOfRange { value, lo, hi, .. } => write!(out, "{value} outside {lo}..{hi}"),
        EzoError::NoProbe { .. } => out.write_str("no probe on the RTD (-1023)"),
        EzoError::Timeout {
            command, attempts, ..
        } => write!(out, "no MCU report, {attempts}x {command}"),
        EzoError::Bus {
            command,
            stage,
            failure,
            ..
        } => {
            let what = match failure {
                I2cFailure::AddressNack => "address NACK",
                I2cFailure::DataNack => "data NACK",
                I2cFailure::BusTimeout => "bus timeout",
                I2cFailure::Bus => "bus error",
            };
            let on = match stage {
                pipebot_ezo::Stage::Write => "write",
                pipebot_ezo::Stage::Read => "read",
            };
            write!(out, "{what} on {on} of {command}")
        }
        EzoError::LinkDown { command, .. } => write!(out, "link down, {command} dropped"),
        EzoError::Encode(e) => write!(out, "{e}"),
    }
}

const fn points(c: CalibrationState) -> u8 {
    match c {
        CalibrationState::Points(n) => n,
        CalibrationState::Unknown => u8::MAX,
    }
}

/// The tag allocation and the one outstanding raw transaction.
#[derive(Debug, Default)]
struct RawLink {
    next_tag: u8,
    /// The transaction the EZO driver waits for; its tag (`None`: answered `Busy`, to be sent
    /// again at `resend_at_ns`).
    outstanding: Option<(Option<u8>, I2cTransaction)>,
    resend_at_ns: u64,
}

impl RawLink {
    /// Sends `t` with a fresh tag.
    fn send(&mut self, t: I2cTransaction, out: &mut Outbox, counters: &mut NodeCounters) {
        let tag = self.next_tag;
        self.next_tag = self.next_tag.wrapping_add(1);
        self.outstanding = Some((Some(tag), t));
        let queued = match t {
            // The driver's commands are at most 15 bytes (32 fit).
            I2cTransaction::Write { addr, bytes } => {
                I2cRawWrite::new(tag, addr, bytes.as_bytes()).is_some_and(|w| out.push(w))
            }
            I2cTransaction::Read { addr, len } => out.push(I2cRawRead {
                tag,
                addr,
                count: len.min(pipebot_wire::I2C_RAW_MAX_LEN as u8),
            }),
        };
        if !queued {
            // The driver's timeout retries it.
            counters.send_failures += 1;
        }
    }
}

/// What a `Read` request collected of one circuit in its cycle.
#[derive(Debug, Clone, Copy, Default)]
enum Line {
    #[default]
    Missing,
    Value {
        value: f64,
        compensation_c: Option<f64>,
    },
    Fault(ProbeStatus),
}

/// What a `List` request learned of one circuit from its `i`.
#[derive(Debug, Clone, Copy)]
enum Info {
    NotFitted,
    Waiting,
    Answered(Firmware),
    Failed(ProbeStatus),
}

#[derive(Debug, Clone, Copy)]
enum Wait {
    /// `Calibrate` / `ClearCalibration`: the command's reply, then (`query`) the `Cal,?` the
    /// driver asks after every calibration command.
    Cal {
        circuit: Circuit,
        command: CommandBytes,
        query: bool,
    },
    /// `Read`: the readings of cycle `cycle` (`None`: the next cycle to start).
    Read {
        cycle: Option<u32>,
        lines: [Line; 5],
    },
    /// `List`: the `i` of every fitted circuit.
    List { info: [Info; 5] },
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    request: ProbeRequest,
    deadline_ns: u64,
    wait: Wait,
}

/// The probe commands: the daemon's requests and the node's answers.
struct Requests {
    sub: Subscriber<ProbeRequest>,
    reply_pub: Publisher<ProbeReply>,
    /// When the subscriber was opened, host ns: older requests are the topic's history.
    opened_ns: u64,
    /// In arrival order, contiguous.
    pending: [Option<Pending>; MAX_REQUESTS],
}

impl Requests {
    fn answer(
        &mut self,
        request: &ProbeRequest,
        accepted: bool,
        calibration_points: u8,
        message: &str,
        now_ns: u64,
        counters: &mut NodeCounters,
    ) {
        if !accepted {
            counters.probes.requests_refused += 1;
        }
        let mut r = ProbeReply {
            request_id: request.request_id,
            accepted: u8::from(accepted),
            calibration_points,
            quantity: request.quantity,
            message: FixedStr::new(message),
            ..ProbeReply::default()
        };
        r.header.stamp_ns = now_ns;
        publish(&mut self.reply_pub, r, counters);
    }

    fn refuse(
        &mut self,
        request: &ProbeRequest,
        message: fmt::Arguments<'_>,
        now_ns: u64,
        counters: &mut NodeCounters,
    ) {
        let mut t = Text::<248>::new();
        let _ = t.write_fmt(message);
        self.answer(request, false, u8::MAX, t.as_str(), now_ns, counters);
    }

    fn add(&mut self, p: Pending) -> bool {
        match self.pending.iter_mut().find(|s| s.is_none()) {
            Some(slot) => {
                *slot = Some(p);
                true
            }
            None => false,
        }
    }

    fn is_full(&self) -> bool {
        self.pending.iter().all(Option::is_some)
    }

    /// Removes request `i`, keeping the rest contiguous in arrival order.
    fn remove(&mut self, i: usize) -> Option<Pending> {
        let p = self.pending[i].take();
        let mut w = 0;
        for r in 0..MAX_REQUESTS {
            if let Some(p) = self.pending[r].take() {
                self.pending[w] = Some(p);
                w += 1;
            }
        }
        p
    }
}

/// The line-pressure transducer on its ADC channel.
struct Pressure {
    sensor: PressureSensor,
    channel: u8,
    period_ms: u16,
    publisher: Publisher<PressureSample>,
    /// The index the next sample should have (`None`: none seen since the link came up).
    expected: Option<u16>,
    /// Whether the last sample was a fault (for logging changes).
    faulty: Option<bool>,
}

/// The probes' hardware: the EZO circuits and the transducer.
struct Hardware {
    ezo: EzoBus,
    fitted: [bool; 5],
    reading_pub: Publisher<ProbeReading>,
    pressure: Option<Pressure>,
    raw: RawLink,
    /// The current (or last) cycle's number.
    cycle: u32,
    cycle_ns: u64,
    next_cycle_ns: u64,
    /// Per circuit: the last reading's status (for logging changes).
    last_status: [Option<ProbeStatus>; 5],
}

/// The probes' side of the driver thread.
pub(crate) struct Probes {
    hw: Option<Box<Hardware>>,
    requests: Requests,
    /// The link is up (between `LinkEvent::Up` and `LinkEvent::Down`).
    up: bool,
    /// The counters at the last log line.
    logged: ProbeCounters,
}

impl Probes {
    /// The probes of `config` on `bus`; with `enabled = false` only the command topic, whose
    /// requests are then answered refused.
    pub(crate) fn new(bus: &Bus, config: &ProbesConfig) -> Result<Self, NodeError> {
        let requests = Requests {
            // A probe command drives the MCU's bus: only the daemon's probe service.
            sub: bus.subscriber(&topics::PROBE_CMD)?.only_from_daemon(bus),
            reply_pub: bus.publisher(&topics::PROBE_REPLY, source::id(source::EZO, 0))?,
            opened_ns: pipebot_bus::monotonic_ns(),
            pending: [None; MAX_REQUESTS],
        };
        let hw = if config.enabled {
            Some(Box::new(Hardware::new(bus, config)?))
        } else {
            None
        };
        Ok(Self {
            hw,
            requests,
            up: false,
            logged: ProbeCounters::default(),
        })
    }

    /// The EZO driver, when the probes are enabled.
    pub(crate) fn ezo(&self) -> Option<&EzoBus> {
        self.hw.as_ref().map(|h| &h.ezo)
    }

    /// The pressure transducer, when enabled.
    pub(crate) fn pressure(&self) -> Option<&PressureSensor> {
        self.hw
            .as_ref()
            .and_then(|h| h.pressure.as_ref())
            .map(|p| &p.sensor)
    }

    /// The MCU said hello: the EC and DO outputs, each circuit's `Cal,?`, the analog stream
    /// (off after an MCU reset), and a cycle right away.
    pub(crate) fn on_link_up(
        &mut self,
        now_ns: u64,
        out: &mut Outbox,
        counters: &mut NodeCounters,
    ) {
        if self.hw.as_ref().is_some_and(|h| !h.ezo.is_idle()) {
            // A hello without a link loss (the MCU reset): what it was doing is gone, as if
            // the link had gone down.
            self.on_link_down(now_ns, counters);
        }
        self.up = true;
        let Some(hw) = self.hw.as_deref_mut() else {
            return;
        };
        hw.raw.outstanding = None;
        let _ = hw.ezo.configure_outputs();
        for c in Circuit::ALL {
            if hw.fitted[c.index()] {
                // So that readings carry the calibration state from the first cycle on.
                let _ = hw.ezo.submit(c, Command::Calibrate(Calibration::Query));
            }
        }
        if let Some(p) = hw.pressure.as_mut() {
            p.expected = None;
            if !out.push(AnalogConfigure {
                channel: p.channel,
                period_ms: p.period_ms,
            }) {
                counters.send_failures += 1;
            }
        }
        hw.next_cycle_ns = now_ns;
    }

    /// The link went down: the driver fails what it had queued or in progress (published as
    /// `LinkDown`), the requests in progress are answered refused.
    pub(crate) fn on_link_down(&mut self, now_ns: u64, counters: &mut NodeCounters) {
        self.up = false;
        if let Some(hw) = self.hw.as_deref_mut() {
            hw.ezo.on_link_down();
            hw.raw.outstanding = None;
            hw.drain(&mut self.requests, now_ns, counters);
            if let Some(p) = hw.pressure.as_mut() {
                let mut s = PressureSample {
                    index: p.expected.unwrap_or(0),
                    status: ProbeStatus::LinkDown.into(),
                    ..PressureSample::default()
                };
                s.header.stamp_ns = now_ns;
                publish(&mut p.publisher, s, counters);
            }
        }
        while let Some(p) = self.requests.pending[0] {
            self.requests.remove(0);
            self.requests.refuse(
                &p.request,
                format_args!("MCU link down: the request was not completed"),
                now_ns,
                counters,
            );
        }
    }

    /// An `I2cRawResult` from the MCU, read at `now_ns`.
    pub(crate) fn on_raw_result(
        &mut self,
        r: &I2cRawResult,
        now_ns: u64,
        out: &mut Outbox,
        counters: &mut NodeCounters,
    ) {
        let Some(hw) = self.hw.as_deref_mut() else {
            counters.unrouted_frames += 1;
            return;
        };
        match hw.raw.outstanding {
            Some((Some(tag), t)) if tag == r.tag => {
                if r.status == I2cRawStatus::Busy {
                    counters.probes.busy_resends += 1;
                    hw.raw.outstanding = Some((None, t));
                    hw.raw.resend_at_ns = now_ns + BUSY_RESEND_NS;
                    return;
                }
                hw.raw.outstanding = None;
                let result = match (r.op, r.status) {
                    (I2cRawOp::Write, I2cRawStatus::Ok) => I2cResult::Written,
                    (I2cRawOp::Read, I2cRawStatus::Ok) => I2cResult::Read(r.bytes()),
                    (_, I2cRawStatus::AddressNack) => I2cResult::Failed(I2cFailure::AddressNack),
                    (_, I2cRawStatus::DataNack) => I2cResult::Failed(I2cFailure::DataNack),
                    (_, I2cRawStatus::Timeout) => I2cResult::Failed(I2cFailure::BusTimeout),
                    (_, I2cRawStatus::BusError | I2cRawStatus::Busy) => {
                        I2cResult::Failed(I2cFailure::Bus)
                    }
                };
                hw.ezo.on_reply(now_ns, result);
                // The next transaction in the same wake-up (a circuit freed, a read due).
                hw.pump(now_ns, out, counters);
                hw.drain(&mut self.requests, now_ns, counters);
            }
            _ => counters.probes.late_results += 1,
        }
    }

    /// An `AnalogSample`, stamped through the link's clock sync.
    pub(crate) fn on_analog(
        &mut self,
        s: &AnalogSample,
        clock: &dyn TimeBase,
        counters: &mut NodeCounters,
    ) {
        let Some(p) = self.hw.as_deref_mut().and_then(|h| h.pressure.as_mut()) else {
            counters.probes.analog_other_channel += 1;
            return;
        };
        if s.channel != p.channel {
            counters.probes.analog_other_channel += 1;
            return;
        }
        if let Some(expected) = p.expected {
            let gap = s.index.wrapping_sub(expected);
            // A jump backwards is a restarted stream (a new `AnalogConfigure`), not a loss.
            if gap < 0x8000 {
                counters.probes.pressure_lost += u64::from(gap);
            }
        }
        p.expected = Some(s.index.wrapping_add(1));
        let mut m = PressureSample {
            counts: s.counts,
            index: s.index,
            ..PressureSample::default()
        };
        m.header.stamp_ns = clock.host_ns(s.sample_time_us);
        let faulty = match p.sensor.convert(s.counts) {
            Ok(r) => {
                m.pressure_kpa = r.kpa;
                m.status = ProbeStatus::Ok.into();
                if r.under_range || r.over_range {
                    m.flags = PROBE_FLAG_OUT_OF_SPEC;
                }
                false
            }
            Err(e) => {
                m.status = ProbeStatus::SensorFault.into();
                counters.probes.pressure_faults += 1;
                if p.faulty != Some(true) {
                    tracing::warn!("line pressure: {e}");
                }
                true
            }
        };
        if p.faulty == Some(true) && !faulty {
            tracing::info!("line pressure: the transducer reads again");
        }
        p.faulty = Some(faulty);
        counters.probes.pressure_samples += 1;
        publish(&mut p.publisher, m, counters);
    }

    /// A nack of a raw request or of the analog configuration: counted (the EZO driver's
    /// timeout retries the transaction).
    pub(crate) fn on_nack(&mut self, nack: &Nack, counters: &mut NodeCounters) {
        counters.probes.nacks += 1;
        if nack.ref_type == MessageType::AnalogConfigure.code() {
            tracing::warn!(
                "the MCU refused the pressure stream's AnalogConfigure ({:?}, detail {})",
                nack.code,
                nack.detail
            );
        }
    }

    /// Every wake-up: the requests that came in, the cycle when due, the driver's timers and
    /// next transaction, and what it reported.
    pub(crate) fn poll(&mut self, now_ns: u64, out: &mut Outbox, counters: &mut NodeCounters) {
        while let Ok(Some(request)) = self.requests.sub.receive_copy() {
            self.on_request(request, now_ns, counters);
        }
        counters.probes.requests_foreign = self.requests.sub.refused();
        self.expire(now_ns, counters);
        let Some(hw) = self.hw.as_deref_mut() else {
            return;
        };
        if !self.up {
            return;
        }
        let unbound_read = self
            .requests
            .pending
            .iter()
            .flatten()
            .any(|p| matches!(p.wait, Wait::Read { cycle: None, .. }));
        if (now_ns >= hw.next_cycle_ns || unbound_read) && !hw.ezo.cycle_running() {
            match hw.ezo.start_cycle() {
                Ok(()) => {
                    hw.cycle = hw.cycle.wrapping_add(1);
                    counters.probes.cycles += 1;
                    // "At most this often": a cycle that overran its period is followed at once.
                    hw.next_cycle_ns = now_ns + hw.cycle_ns;
                    for p in self.requests.pending.iter_mut().flatten() {
                        if let Wait::Read {
                            cycle: c @ None, ..
                        } = &mut p.wait
                        {
                            *c = Some(hw.cycle);
                        }
                    }
                }
                Err(_) => {
                    counters.probes.cycles_deferred += 1;
                    hw.next_cycle_ns = now_ns + CYCLE_RETRY_NS;
                }
            }
        }
        hw.pump(now_ns, out, counters);
        hw.drain(&mut self.requests, now_ns, counters);
    }

    /// Logs (at the link statistics' rate) what was refused or lost since the last time.
    pub(crate) fn log_changes(&mut self, counters: &NodeCounters) {
        let c = counters.probes;
        let l = self.logged;
        if c.requests_foreign != l.requests_foreign {
            tracing::warn!(
                refused = c.requests_foreign,
                "refused probe commands of a publisher that is not the daemon ({})",
                self.requests
                    .sub
                    .last_refused()
                    .map_or_else(|| "unknown".to_owned(), |v| v.to_string())
            );
        }
        if (
            c.late_results,
            c.busy_resends,
            c.pressure_lost,
            c.nacks,
            c.requests_stale,
        ) != (
            l.late_results,
            l.busy_resends,
            l.pressure_lost,
            l.nacks,
            l.requests_stale,
        ) {
            tracing::debug!(
                late_results = c.late_results,
                busy_resends = c.busy_resends,
                pressure_lost = c.pressure_lost,
                nacks = c.nacks,
                stale_requests = c.requests_stale,
                "probes: raw results dropped or resent, pressure samples lost"
            );
        }
        self.logged = c;
    }

    fn on_request(&mut self, request: ProbeRequest, now_ns: u64, counters: &mut NodeCounters) {
        let stamp = request.header.stamp_ns;
        if stamp != 0 && stamp < self.requests.opened_ns {
            // The topic's history replayed to this (new) subscriber: an old request, already
            // answered by the node that took it. Never executed twice.
            counters.probes.requests_stale += 1;
            return;
        }
        counters.probes.requests += 1;
        let r = &mut self.requests;
        if stamp == 0 {
            return r.refuse(
                &request,
                format_args!("request not stamped (header.stamp_ns is 0)"),
                now_ns,
                counters,
            );
        }
        let Some(action) = request.action.get() else {
            return r.refuse(
                &request,
                format_args!("unknown action code {}", request.action.0),
                now_ns,
                counters,
            );
        };
        let target = match action {
            ProbeAction::Calibrate | ProbeAction::ClearCalibration => {
                let Some(q) = request.quantity.get() else {
                    return r.refuse(
                        &request,
                        format_args!("unknown quantity code {}", request.quantity.0),
                        now_ns,
                        counters,
                    );
                };
                let Some(c) = circuit_of(q) else {
                    return r.refuse(
                        &request,
                        format_args!("{} has no calibration on the EZO bus", q.key()),
                        now_ns,
                        counters,
                    );
                };
                Some((q, c))
            }
            ProbeAction::List | ProbeAction::Read => None,
        };
        let point = if action == ProbeAction::Calibrate {
            let Some(p) = request.point.get() else {
                return r.refuse(
                    &request,
                    format_args!("unknown calibration point code {}", request.point.0),
                    now_ns,
                    counters,
                );
            };
            Some(p)
        } else {
            None
        };
        let Some(hw) = self.hw.as_deref_mut() else {
            return r.refuse(
                &request,
                format_args!("the probes are off ([probes] enabled = false)"),
                now_ns,
                counters,
            );
        };
        if !self.up {
            return r.refuse(&request, format_args!("MCU link down"), now_ns, counters);
        }
        if r.is_full() {
            return r.refuse(
                &request,
                format_args!("busy: {MAX_REQUESTS} probe requests in progress"),
                now_ns,
                counters,
            );
        }
        let deadline_ns = now_ns + REQUEST_TIMEOUT_NS;
        let wait = match (action, target) {
            (ProbeAction::Read, _) => Wait::Read {
                cycle: None,
                lines: [Line::Missing; 5],
            },
            (ProbeAction::List, _) => {
                let mut info = [Info::NotFitted; 5];
                for c in Circuit::ALL {
                    if !hw.fitted[c.index()] {
                        continue;
                    }
                    if hw.ezo.submit(c, Command::Info).is_err() {
                        // The `i`s already queued are answered to nobody: harmless.
                        return r.refuse(
                            &request,
                            format_args!("busy: the EZO command queue is full"),
                            now_ns,
                            counters,
                        );
                    }
                    info[c.index()] = Info::Waiting;
                }
                Wait::List { info }
            }
            (_, Some((q, c))) => {
                if !hw.fitted[c.index()] {
                    return r.refuse(
                        &request,
                        format_args!("{} is not fitted (probes.fitted)", q.key()),
                        now_ns,
                        counters,
                    );
                }
                let cal = match point {
                    Some(p) => match calibration(c, p, request.value) {
                        Some(cal) => cal,
                        None => {
                            return r.refuse(
                                &request,
                                format_args!(
                                    "{} has no calibration point {} (its points: {})",
                                    q.key(),
                                    point_key(p),
                                    points_of(c)
                                ),
                                now_ns,
                                counters,
                            );
                        }
                    },
                    None => Calibration::Clear,
                };
                let command = Command::Calibrate(cal);
                let bytes = match command.encode(c) {
                    Ok(b) => b,
                    Err(e) => return r.refuse(&request, format_args!("{e}"), now_ns, counters),
                };
                match hw.ezo.submit(c, command) {
                    Ok(()) => {}
                    Err(QueueError::Full) => {
                        return r.refuse(
                            &request,
                            format_args!("busy: the EZO command queue is full"),
                            now_ns,
                            counters,
                        );
                    }
                    Err(e) => return r.refuse(&request, format_args!("{e}"), now_ns, counters),
                }
                Wait::Cal {
                    circuit: c,
                    command: bytes,
                    query: false,
                }
            }
            // Calibrate and ClearCalibration always have a target.
            (_, None) => return,
        };
        r.add(Pending {
            request,
            deadline_ns,
            wait,
        });
    }

    /// Answers the requests whose time ran out.
    fn expire(&mut self, now_ns: u64, counters: &mut NodeCounters) {
        let mut i = 0;
        while i < MAX_REQUESTS {
            match self.requests.pending[i] {
                Some(p) if now_ns >= p.deadline_ns => {
                    self.requests.remove(i);
                    let r = &mut self.requests;
                    match p.wait {
                        Wait::Cal { query: true, .. } => r.answer(
                            &p.request,
                            true,
                            u8::MAX,
                            "calibrated; its Cal,? did not answer in time",
                            now_ns,
                            counters,
                        ),
                        Wait::Cal { circuit, .. } => r.refuse(
                            &p.request,
                            format_args!(
                                "EZO {circuit} did not answer the calibration within {} s",
                                REQUEST_TIMEOUT_NS / 1_000_000_000
                            ),
                            now_ns,
                            counters,
                        ),
                        Wait::Read { .. } | Wait::List { .. } => r.refuse(
                            &p.request,
                            format_args!(
                                "no answer from the probes within {} s",
                                REQUEST_TIMEOUT_NS / 1_000_000_000
                            ),
                            now_ns,
                            counters,
                        ),
                    }
                }
                _ => i += 1,
            }
        }
    }
}

impl Hardware {
    fn new(bus: &Bus, config: &ProbesConfig) -> Result<Self, NodeError> {
        let mut probes = Circuit::ALL.map(|c| ProbeConfig {
            address: c.default_address(),
            enabled: false,
        });
        let mut fitted = [false; 5];
        for (i, key) in config.fitted.iter().enumerate() {
            let c = Quantity::from_key(key)
                .and_then(circuit_of)
                .ok_or_else(|| {
                    NodeError::Probes(format!(
                        "probes.fitted[{i}]: \"{key}\" is not an EZO circuit (rtd, ph, orp, ec, do)"
                    ))
                })?;
            probes[c.index()].enabled = true;
            fitted[c.index()] = true;
        }
        let ezo = EzoBus::new(EzoBusConfig {
            probes,
            reply_timeout_ms: u32::try_from(config.reply_timeout_ms).unwrap_or(u32::MAX),
            ..EzoBusConfig::default()
        })
        .map_err(|e| NodeError::Probes(e.to_string()))?;
        let pressure = if config.pressure {
            let sensor = PressureSensor::new(PressureConfig {
                full_scale_kpa: config.pressure_full_scale_kpa,
                ..PressureConfig::default()
            })
            .map_err(|e| NodeError::Probes(format!("probes.pressure_full_scale_kpa: {e}")))?;
            Some(Pressure {
                sensor,
                channel: config.pressure_channel,
                period_ms: u16::try_from(config.pressure_period_ms).map_err(|_| {
                    NodeError::Probes(format!(
                        "probes.pressure_period_ms: {} ms is more than the MCU's 65535",
                        config.pressure_period_ms
                    ))
                })?,
                publisher: bus.publisher(&topics::PRESSURE, source::id(source::PRESSURE, 0))?,
                expected: None,
                faulty: None,
            })
        } else {
            None
        };
        Ok(Self {
            ezo,
            fitted,
            reading_pub: bus.publisher(&topics::PROBE_READING, source::id(source::EZO, 0))?,
            pressure,
            raw: RawLink::default(),
            cycle: 0,
            cycle_ns: (config.cycle_s * 1e9) as u64,
            next_cycle_ns: 0,
            last_status: [None; 5],
        })
    }

    /// Sends the transaction the driver wants next, or again one answered `Busy`.
    fn pump(&mut self, now_ns: u64, out: &mut Outbox, counters: &mut NodeCounters) {
        if let Some(t) = self.ezo.poll(now_ns) {
            // A new transaction (or the driver's own retry of a timed-out one).
            self.raw.send(t, out, counters);
        } else if let Some((None, t)) = self.raw.outstanding
            && now_ns >= self.raw.resend_at_ns
        {
            self.raw.send(t, out, counters);
        }
    }

    /// Publishes what the driver reported and hands it to the requests waiting for it.
    fn drain(&mut self, requests: &mut Requests, now_ns: u64, counters: &mut NodeCounters) {
        while let Some(event) = self.ezo.pop_event() {
            match event {
                EzoEvent::Reading(r) => {
                    let Some(q) = bus_quantity(r.quantity) else {
                        counters.probes.readings_unmapped += 1;
                        continue;
                    };
                    let mut m = ProbeReading {
                        value: r.value,
                        compensation_c: r.flags.compensation_temp_c.unwrap_or(0.0) as f32,
                        cycle: self.cycle,
                        quantity: q.into(),
                        status: ProbeStatus::Ok.into(),
                        flags: if r.flags.temperature_compensated {
                            PROBE_FLAG_TEMP_COMPENSATED
                        } else {
                            0
                        },
                        calibration_points: points(r.flags.calibration),
                        ..ProbeReading::default()
                    };
                    m.header.stamp_ns = now_ns;
                    counters.probes.readings += 1;
                    publish(&mut self.reading_pub, m, counters);
                    self.note_status(r.circuit, ProbeStatus::Ok, None);
                    let line = Line::Value {
                        value: r.value,
                        compensation_c: r.flags.compensation_temp_c,
                    };
                    self.to_reads(requests, r.circuit, line);
                }
                EzoEvent::Failed(e) => {
                    let c = e.circuit();
                    let command = command_of(&e);
                    if let EzoError::Timeout { .. } = e
                        && let Some((_, t)) = self.raw.outstanding
                        && tx_addr(&t) == self.ezo.config().probes[c.index()].address
                    {
                        // The driver gave the transaction up: its result, if it ever comes,
                        // is late.
                        self.raw.outstanding = None;
                    }
                    if command.as_ref().is_some_and(is_reading) {
                        let status = status_of(&e);
                        let mut detail = Text::<40>::new();
                        let _ = short_detail(&e, &mut detail);
                        let mut m = ProbeReading {
                            cycle: self.cycle,
                            quantity: quantity_of(c).into(),
                            status: status.into(),
                            calibration_points: points(self.ezo.calibration(c)),
                            detail: detail.fixed(),
                            ..ProbeReading::default()
                        };
                        m.header.stamp_ns = now_ns;
                        counters.probes.reading_faults += 1;
                        publish(&mut self.reading_pub, m, counters);
                        self.note_status(c, status, Some(&e));
                        self.to_reads(requests, c, Line::Fault(status));
                    }
                    self.failed_for_requests(requests, &e, command, now_ns, counters);
                }
                EzoEvent::Reply {
                    circuit,
                    command,
                    reply,
                } => self.reply_for_requests(requests, circuit, command, reply, now_ns, counters),
                EzoEvent::CycleDone { .. } => self.cycle_done(requests, now_ns, counters),
            }
        }
    }

    /// Logs a circuit's reading status when it changes.
    fn note_status(&mut self, c: Circuit, status: ProbeStatus, e: Option<&EzoError>) {
        let last = &mut self.last_status[c.index()];
        if *last == Some(status) {
            return;
        }
        match e {
            Some(e) => tracing::warn!("probe {}: {} ({e})", quantity_of(c).key(), status.name()),
            None if last.is_some() => {
                tracing::info!("probe {}: reading again", quantity_of(c).key())
            }
            None => {}
        }
        *last = Some(status);
    }

    /// A reading or fault of `c` in the current cycle, for the `Read` requests bound to it.
    fn to_reads(&self, requests: &mut Requests, c: Circuit, line: Line) {
        for p in requests.pending.iter_mut().flatten() {
            if let Wait::Read {
                cycle: Some(n),
                lines,
            } = &mut p.wait
                && *n == self.cycle
            {
                lines[c.index()] = line;
            }
        }
    }

    fn cycle_done(&self, requests: &mut Requests, now_ns: u64, counters: &mut NodeCounters) {
        let mut i = 0;
        while i < MAX_REQUESTS {
            let Some(p) = requests.pending[i] else {
                break;
            };
            let Wait::Read {
                cycle: Some(n),
                lines,
            } = p.wait
            else {
                i += 1;
                continue;
            };
            if n != self.cycle {
                i += 1;
                continue;
            }
            requests.remove(i);
            let mut t = Text::<248>::new();
            let mut first = true;
            for c in ORDER.into_iter().filter(|c| self.fitted[c.index()]) {
                if !first {
                    let _ = t.write_str("\n");
                }
                first = false;
                let q = quantity_of(c);
                let _ = match lines[c.index()] {
                    Line::Value {
                        value,
                        compensation_c,
                    } => {
                        let _ = write!(
                            t,
                            "{} {value:.prec$} {}",
                            q.key(),
                            q.unit(),
                            prec = decimals(q)
                        );
                        match (c.is_compensated(), compensation_c) {
                            (true, Some(tc)) => write!(t, " (compensated {tc:.1} °C)"),
                            (true, None) => t.write_str(" (not compensated)"),
                            (false, _) => Ok(()),
                        }
                    }
                    Line::Fault(s) => write!(t, "{} {}", q.key(), s.name()),
                    Line::Missing => write!(t, "{} no reading", q.key()),
                };
            }
            if first {
                let _ = t.write_str("no EZO circuit fitted (probes.fitted)");
            }
            requests.answer(&p.request, true, u8::MAX, t.as_str(), now_ns, counters);
        }
    }

    fn failed_for_requests(
        &self,
        requests: &mut Requests,
        e: &EzoError,
        command: Option<CommandBytes>,
        now_ns: u64,
        counters: &mut NodeCounters,
    ) {
        let c = e.circuit();
        let Some(command) = command else {
            return;
        };
        let query = Command::Calibrate(Calibration::Query).encode(c).ok();
        let info = Command::Info.encode(c).ok();
        for i in 0..MAX_REQUESTS {
            let Some(mut p) = requests.pending[i] else {
                break;
            };
            match &mut p.wait {
                Wait::Cal {
                    circuit,
                    command: sent,
                    query: false,
                } if *circuit == c && *sent == command => {
                    requests.remove(i);
                    requests.refuse(&p.request, format_args!("{e}"), now_ns, counters);
                    return;
                }
                Wait::Cal {
                    circuit,
                    query: true,
                    ..
                } if *circuit == c && Some(command) == query => {
                    requests.remove(i);
                    let mut t = Text::<248>::new();
                    let _ = write!(t, "calibrated; its Cal,? failed: {e}");
                    requests.answer(&p.request, true, u8::MAX, t.as_str(), now_ns, counters);
                    return;
                }
                Wait::List { info: list } if Some(command) == info => {
                    if let Info::Waiting = list[c.index()] {
                        list[c.index()] = Info::Failed(status_of(e));
                        requests.pending[i] = Some(p);
                        self.list_if_done(requests, i, now_ns, counters);
                        return;
                    }
                }
                _ => {}
            }
        }
    }

    fn reply_for_requests(
        &self,
        requests: &mut Requests,
        c: Circuit,
        command: Command,
        reply: Reply,
        now_ns: u64,
        counters: &mut NodeCounters,
    ) {
        let Ok(bytes) = command.encode(c) else {
            return;
        };
        for i in 0..MAX_REQUESTS {
            let Some(mut p) = requests.pending[i] else {
                break;
            };
            match (&mut p.wait, reply) {
                (
                    Wait::Cal {
                        circuit,
                        command: sent,
                        query: query @ false,
                    },
                    _,
                ) if *circuit == c && *sent == bytes => {
                    // Done: the driver asks `Cal,?` next.
                    *query = true;
                    requests.pending[i] = Some(p);
                    return;
                }
                (
                    Wait::Cal {
                        circuit,
                        query: true,
                        ..
                    },
                    Reply::Calibration(n),
                ) if *circuit == c => {
                    requests.remove(i);
                    let q = quantity_of(c);
                    let mut t = Text::<248>::new();
                    let _ = match p.request.action.get() {
                        Some(ProbeAction::ClearCalibration) => {
                            write!(t, "{} calibration cleared; Cal,? {n}", q.key())
                        }
                        _ => {
                            let point = p.request.point.get();
                            let _ = write!(
                                t,
                                "{} calibrated at {}",
                                q.key(),
                                point.map_or("?", point_key)
                            );
                            // Dry, air and zero need no standard's value.
                            if !matches!(
                                point,
                                Some(CalPoint::Dry | CalPoint::Atmospheric | CalPoint::Zero)
                            ) {
                                let _ = write!(t, " {} {}", p.request.value, q.unit());
                            }
                            write!(t, "; Cal,? {n}")
                        }
                    };
                    requests.answer(&p.request, true, n, t.as_str(), now_ns, counters);
                    return;
                }
                (Wait::List { info }, Reply::Info(fw))
                    if matches!(command, Command::Info)
                        && matches!(info[c.index()], Info::Waiting) =>
                {
                    info[c.index()] = Info::Answered(fw);
                    requests.pending[i] = Some(p);
                    self.list_if_done(requests, i, now_ns, counters);
                    return;
                }
                _ => {}
            }
        }
    }

    /// Answers `List` request `i` once every fitted circuit answered its `i`.
    fn list_if_done(
        &self,
        requests: &mut Requests,
        i: usize,
        now_ns: u64,
        counters: &mut NodeCounters,
    ) {
        let Some(Pending {
            request,
            wait: Wait::List { info },
            ..
        }) = requests.pending[i]
        else {
            return;
        };
        if info.iter().any(|s| matches!(s, Info::Waiting)) {
            return;
        }
        requests.remove(i);
        let mut t = Text::<248>::new();
        for (n, c) in ORDER.into_iter().enumerate() {
            if n > 0 {
                let _ = t.write_str("\n");
            }
            let key = quantity_of(c).key();
            let addr = self.ezo.config().probes[c.index()].address;
            let _ = match info[c.index()] {
                Info::NotFitted | Info::Waiting => write!(t, "{key}: not fitted"),
                Info::Answered(fw) => {
                    let _ = write!(
                        t,
                        "{key}: EZO-{} {}.{} at 0x{addr:02x}, cal ",
                        c.name(),
                        fw.major,
                        fw.minor
                    );
                    match self.ezo.calibration(c) {
                        CalibrationState::Points(p) => write!(t, "{p}"),
                        CalibrationState::Unknown => t.write_str("?"),
                    }
                }
                Info::Failed(ProbeStatus::NoProbe) => {
                    write!(t, "{key}: absent (no ACK at 0x{addr:02x})")
                }
                Info::Failed(s) => write!(t, "{key}: {} at 0x{addr:02x}", s.name()),
            };
        }
        requests.answer(&request, true, u8::MAX, t.as_str(), now_ns, counters);
    }
}

/// The address a transaction goes to.
fn tx_addr(t: &I2cTransaction) -> u8 {
    match *t {
        I2cTransaction::Write { addr, .. } | I2cTransaction::Read { addr, .. } => addr,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_bus::BusOptions;
    use pipebot_wire::Message;

    fn bus(dir: &tempfile::TempDir, name: &str) -> Bus {
        Bus::open(&BusOptions {
            root: Some(dir.path().join("bus")),
            prefix: Some(format!("pbprobeunit{name}{}_", std::process::id())),
            ..BusOptions::new(name)
        })
        .unwrap()
    }

    /// The raw messages the probes queued, taken.
    fn sent(out: &mut Outbox) -> Vec<Message> {
        out.drain().collect()
    }

    fn tag_of(m: &Message) -> u8 {
        match m {
            Message::I2cRawWrite(w) => w.tag,
            Message::I2cRawRead(r) => r.tag,
            other => panic!("not a raw request: {other:?}"),
        }
    }

    /// The link's side of the EZO transactions, with the real driver and the MCU's results
    /// fed by hand: every transaction a fresh tag; `Busy` sends the same request again 10 ms
    /// later with a new tag; the result of the new tag is the driver's, the old one's (and any
    /// other) is late, dropped and counted; a transaction the driver timed out and re-issued
    /// gets a new tag, and the timed-out one's result is late too.
    #[test]
    fn tags_are_fresh_busy_is_resent_and_late_results_are_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let bus = bus(&dir, "tags");
        let config = ProbesConfig {
            enabled: true,
            fitted: vec!["ph".into()],
            pressure: false,
            ..ProbesConfig::default()
        };
        let mut p = Probes::new(&bus, &config).unwrap();
        let mut c = NodeCounters::default();
        let mut out = Outbox::new();
        let t0 = 1_000_000_000;
        p.on_link_up(t0, &mut out, &mut c);
        assert!(sent(&mut out).is_empty(), "no pressure stream configured");
        p.poll(t0, &mut out, &mut c);
        // The pH's `Cal,?` (queued at link up) goes first.
        let first = sent(&mut out);
        assert_eq!(first.len(), 1, "one transaction at a time: {first:?}");
        let Message::I2cRawWrite(w) = first[0] else {
            panic!("{first:?}")
        };
        assert_eq!((w.addr, w.bytes()), (0x63, &b"Cal,?"[..]));
        p.poll(t0 + MS, &mut out, &mut c);
        assert!(sent(&mut out).is_empty(), "nothing before its result");

        // Busy: not before 10 ms, then the same bytes under a new tag.
        let busy = I2cRawResult::without_data(w.tag, I2cRawOp::Write, I2cRawStatus::Busy);
        p.on_raw_result(&busy, t0 + 2 * MS, &mut out, &mut c);
        assert_eq!(c.probes.busy_resends, 1);
        p.poll(t0 + 5 * MS, &mut out, &mut c);
        assert!(sent(&mut out).is_empty(), "resent 10 ms later, not at once");
        p.poll(t0 + 13 * MS, &mut out, &mut c);
        let again = sent(&mut out);
        let Message::I2cRawWrite(w2) = again[0] else {
            panic!("{again:?}")
        };
        assert_eq!((w2.addr, w2.bytes()), (0x63, &b"Cal,?"[..]));
        assert_ne!(w2.tag, w.tag, "a new tag for the resend");

        // The old tag's result is late; the new tag's is the driver's.
        let ok = |tag| I2cRawResult::without_data(tag, I2cRawOp::Write, I2cRawStatus::Ok);
        p.on_raw_result(&ok(w.tag), t0 + 14 * MS, &mut out, &mut c);
        assert_eq!(c.probes.late_results, 1);
        assert!(sent(&mut out).is_empty());
        p.on_raw_result(&ok(w2.tag), t0 + 15 * MS, &mut out, &mut c);
        assert_eq!(
            p.ezo().unwrap().stats().sent,
            1,
            "the write reached the driver once"
        );
        // The first cycle's RTD is not fitted: the pH's `RT`/`R` waits behind its `Cal,?`.
        // Read the `Cal,?` after its 300 ms.
        let t1 = t0 + 15 * MS + 300 * MS;
        p.poll(t1, &mut out, &mut c);
        let read = sent(&mut out);
        let Message::I2cRawRead(r) = read[0] else {
            panic!("{read:?}")
        };
        assert_ne!(r.tag, w2.tag);
        // No result: the driver times out after 250 ms and reads again, under a new tag.
        p.poll(t1 + 251 * MS, &mut out, &mut c);
        let retry = sent(&mut out);
        assert_eq!(retry.len(), 1, "{retry:?}");
        let r2 = tag_of(&retry[0]);
        assert_ne!(r2, r.tag, "a retry gets a new tag");
        let reply = I2cRawResult::read_ok(r.tag, b"\x01?Cal,2\0").unwrap();
        p.on_raw_result(&reply, t1 + 252 * MS, &mut out, &mut c);
        assert_eq!(
            c.probes.late_results, 2,
            "the timed-out read's result is late"
        );
        assert_eq!(
            p.ezo().unwrap().calibration(Circuit::Ph),
            CalibrationState::Unknown
        );
        let reply = I2cRawResult::read_ok(r2, b"\x01?Cal,2\0").unwrap();
        p.on_raw_result(&reply, t1 + 253 * MS, &mut out, &mut c);
        assert_eq!(
            p.ezo().unwrap().calibration(Circuit::Ph),
            CalibrationState::Points(2)
        );
        assert_eq!(p.ezo().unwrap().stats().stale_replies, 0);
    }

    /// With the probes off every request is answered, refused, naming why; an unknown action
    /// is refused as such even then.
    #[test]
    fn with_the_probes_off_requests_are_answered_refused() {
        let dir = tempfile::tempdir().unwrap();
        let bus = bus(&dir, "off");
        let mut p = Probes::new(&bus, &ProbesConfig::default()).unwrap();
        let mut cmd = bus
            .publisher(&topics::PROBE_CMD, source::id(source::TOOL, 0))
            .unwrap();
        let mut replies = bus.subscriber(&topics::PROBE_REPLY).unwrap();
        let mut c = NodeCounters::default();
        let mut out = Outbox::new();
        for (id, action) in [(1, 1), (2, 42)] {
            let mut r = ProbeRequest {
                request_id: id,
                ..ProbeRequest::default()
            };
            r.action.0 = action;
            r.header.stamp_ns = pipebot_bus::monotonic_ns();
            cmd.publish(r).unwrap();
        }
        p.poll(pipebot_bus::monotonic_ns(), &mut out, &mut c);
        let got: Vec<ProbeReply> = std::iter::from_fn(|| replies.receive_copy().unwrap()).collect();
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!((got[0].request_id, got[0].accepted), (1, 0));
        assert_eq!(
            got[0].message.as_str(),
            "the probes are off ([probes] enabled = false)"
        );
        assert_eq!(got[1].message.as_str(), "unknown action code 42");
        assert_eq!((c.probes.requests, c.probes.requests_refused), (2, 2));
        assert!(out.is_empty());
    }

    #[test]
    fn text_truncates_at_a_character_boundary_without_failing() {
        let mut t = Text::<6>::new();
        write!(t, "ab°C{}", 12).unwrap();
        // "ab°C" is 5 bytes; "1" fits, "2" not.
        assert_eq!(t.as_str(), "ab°C1");
        let mut t = Text::<3>::new();
        t.write_str("a°°").unwrap();
        assert_eq!(t.as_str(), "a°");
        let mut t = Text::<2>::new();
        t.write_str("a°").unwrap();
        assert_eq!(t.as_str(), "a", "never half a character");
    }

    #[test]
    fn every_point_a_circuit_has_maps_to_its_command_and_no_other() {
        use CalPoint as P;
        let has = |c, p| calibration(c, p, 7.0).is_some();
        for c in Circuit::ALL {
            for &p in CalPoint::ALL {
                let listed = points_of(c).split(", ").any(|k| k == point_key(p));
                assert_eq!(has(c, p), listed, "{c} {p:?}");
                if let Some(cal) = calibration(c, p, 7.0) {
                    assert!(cal.applies_to(c), "{c} {p:?}");
                }
            }
        }
        assert!(!has(Circuit::Ph, P::Dry));
        assert_eq!(
            calibration(Circuit::Ph, P::Mid, 7.0),
            Some(Calibration::PhMid(7.0))
        );
    }

    #[test]
    fn the_short_detail_of_a_nack_names_it_and_the_command_in_40_bytes() {
        let e = EzoError::Bus {
            circuit: Circuit::Ph,
            command: Command::ReadCompensated { temp_c: 12.0 }
                .encode(Circuit::Ph)
                .unwrap(),
            stage: pipebot_ezo::Stage::Write,
            failure: I2cFailure::AddressNack,
        };
        let mut t = Text::<40>::new();
        short_detail(&e, &mut t).unwrap();
        assert_eq!(t.as_str(), "address NACK on write of RT,12.00");
        assert_eq!(status_of(&e), ProbeStatus::NoProbe);
        assert!(is_reading(&command_of(&e).unwrap()));
    }
}
