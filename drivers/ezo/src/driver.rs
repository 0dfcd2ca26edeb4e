//! The driver object of one I2C bus: command queue, transactions, retries, timeouts, the
//! temperature-compensated measurement cycle and counters.

use crate::command::{Calibration, Command, CommandBytes};
use crate::reply::{self, Decoded, EzoError, I2cFailure, Reply, Stage};
use crate::{Circuit, DoOutputs, EcOutputs, Quantity, Unit};

/// Jobs the queue holds (a full cycle is 5, a calibration 2).
pub const QUEUE_CAPACITY: usize = 16;
/// Events held until [`EzoBus::pop_event`] (a cycle produces up to 9).
pub const EVENT_CAPACITY: usize = 32;

const MS: u64 = 1_000_000;

/// Where one circuit sits on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProbeConfig {
    /// 7-bit I2C address.
    pub address: u8,
    /// Whether the circuit is fitted (a cycle skips the others; commands to them are refused).
    pub enabled: bool,
}

/// Typed configuration of one EZO bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EzoBusConfig {
    /// Per circuit, indexed by [`Circuit::index`].
    pub probes: [ProbeConfig; 5],
    /// The EC circuit's enabled outputs (`O,…`), which fix the fields of its reading.
    pub ec_outputs: EcOutputs,
    /// The DO circuit's enabled outputs.
    pub do_outputs: DoOutputs,
    /// Bytes read per reply, status byte and NUL included (2 … 40; the longest reply, EC
    /// with all four outputs, is 30).
    pub read_len: u8,
    /// The MCU must report each I2C transaction within this, ms.
    pub reply_timeout_ms: u32,
    /// Transactions per stage (write, read) before a [`EzoError::Timeout`].
    pub max_attempts: u32,
    /// Wait before reading again after "still processing" (254), ms.
    pub pending_retry_ms: u32,
    /// Reads answered 254 before [`EzoError::StillProcessing`].
    pub max_pending_reads: u32,
    /// RTD readings outside this are not used for compensation, °C (water in a main).
    pub water_temp_range_c: (f64, f64),
}

impl Default for EzoBusConfig {
    /// All five circuits at their default addresses, EC and DO outputs at their defaults.
    fn default() -> Self {
        let probe = |c: Circuit| ProbeConfig {
            address: c.default_address(),
            enabled: true,
        };
        Self {
            probes: Circuit::ALL.map(probe),
            ec_outputs: EcOutputs::default(),
            do_outputs: DoOutputs::default(),
            read_len: 32,
            reply_timeout_ms: 250,
            max_attempts: 3,
            pending_retry_ms: 100,
            max_pending_reads: 10,
            water_temp_range_c: (-5.0, 60.0),
        }
    }
}

/// A configuration the driver refuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// An address outside 1 … 127.
    #[error("EZO {0}: I2C address {1:#04x} outside 0x01 … 0x7f")]
    Address(Circuit, u8),
    /// Two enabled circuits share an address.
    #[error("EZO {0} and {1} share I2C address {2:#04x}")]
    SharedAddress(Circuit, Circuit, u8),
    /// `read_len` outside 2 … 40.
    #[error("EZO read length {0} outside 2 … 40 bytes")]
    ReadLen(u8),
    /// A zero timeout, attempt count or retry delay.
    #[error("EZO {0} must be positive")]
    Zero(&'static str),
    /// No EC or DO output enabled.
    #[error("EZO {0}: no output enabled")]
    NoOutputs(Circuit),
    /// The water temperature range is empty or not finite.
    #[error("EZO water temperature range is empty or not finite")]
    WaterRange,
}

impl EzoBusConfig {
    /// Checks the configuration.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for c in Circuit::ALL {
            let p = self.probes[c.index()];
            if !(1..=127).contains(&p.address) {
                return Err(ConfigError::Address(c, p.address));
            }
            for d in Circuit::ALL.into_iter().filter(|d| d.index() > c.index()) {
                let q = self.probes[d.index()];
                if p.enabled && q.enabled && p.address == q.address {
                    return Err(ConfigError::SharedAddress(c, d, p.address));
                }
            }
        }
        if !(2..=reply::MAX_REPLY_LEN as u8).contains(&self.read_len) {
            return Err(ConfigError::ReadLen(self.read_len));
        }
        for (v, name) in [
            (self.reply_timeout_ms, "reply_timeout_ms"),
            (self.max_attempts, "max_attempts"),
            (self.pending_retry_ms, "pending_retry_ms"),
            (self.max_pending_reads, "max_pending_reads"),
        ] {
            if v == 0 {
                return Err(ConfigError::Zero(name));
            }
        }
        if Circuit::Ec
            .fields(self.ec_outputs, self.do_outputs)
            .is_empty()
        {
            return Err(ConfigError::NoOutputs(Circuit::Ec));
        }
        if Circuit::Do
            .fields(self.ec_outputs, self.do_outputs)
            .is_empty()
        {
            return Err(ConfigError::NoOutputs(Circuit::Do));
        }
        let (lo, hi) = self.water_temp_range_c;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(ConfigError::WaterRange);
        }
        Ok(())
    }
}

/// One I2C transaction for the MCU to perform.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum I2cTransaction {
    /// Write the command bytes to the device (no register byte: EZO commands are raw ASCII).
    Write {
        /// 7-bit address.
        addr: u8,
        /// The command.
        bytes: CommandBytes,
    },
    /// Read `len` bytes from the device (a plain read: no register write before it, which
    /// the circuit would take for a new command).
    Read {
        /// 7-bit address.
        addr: u8,
        /// Bytes to read.
        len: u8,
    },
}

/// What the MCU reports for the last [`I2cTransaction`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum I2cResult<'a> {
    /// The write completed.
    Written,
    /// The read completed with these bytes.
    Read(&'a [u8]),
    /// The transaction failed on the bus.
    Failed(I2cFailure),
}

/// What the driver reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EzoEvent {
    /// One value of a reading (EC and DO replies give one per enabled output).
    Reading(Reading),
    /// A successful reply that is not a reading (calibration count, temperature, info…).
    Reply {
        /// The circuit.
        circuit: Circuit,
        /// The command.
        command: Command,
        /// Its decoded reply.
        reply: Reply,
    },
    /// A command failed: no value.
    Failed(EzoError),
    /// A measurement cycle finished (every circuit answered or failed).
    CycleDone {
        /// The RTD temperature pH, EC and DO were compensated with, °C; `None`: they read
        /// uncompensated.
        compensation_temp_c: Option<f64>,
    },
}

/// What `Cal,?` last said of a circuit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CalibrationState {
    /// Not asked yet, or a calibration command was sent since.
    #[default]
    Unknown,
    /// Number of calibrated points (0 = not calibrated; pH 1 mid, 2 mid+low, 3 mid+low+high;
    /// EC 1 dry+single, 2 dry+low+high; DO 1 atmospheric, 2 atmospheric+zero).
    Points(u8),
}

/// Quality flags of a [`Reading`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReadingFlags {
    /// Read with `RT,<t>` from a valid RTD temperature.
    pub temperature_compensated: bool,
    /// The compensation temperature sent, °C (`None` when uncompensated: the circuit used
    /// its stored `T`, 25 °C for pH and EC and 20 °C for DO unless set).
    pub compensation_temp_c: Option<f64>,
    /// The circuit's calibration state when the reading was taken.
    pub calibration: CalibrationState,
}

/// One value read from a circuit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// The circuit.
    pub circuit: Circuit,
    /// Its I2C address.
    pub address: u8,
    /// What was measured.
    pub quantity: Quantity,
    /// The value, in `unit`.
    pub value: f64,
    /// The unit.
    pub unit: Unit,
    /// Host time the circuit had the reading ready (command written + processing delay),
    /// ns (CLOCK_MONOTONIC, as given to `poll`/`on_reply`).
    pub stamp_ns: u64,
    /// Flags.
    pub flags: ReadingFlags,
}

/// Counters of one bus, since creation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EzoStats {
    /// Commands written (acknowledged writes, retries included).
    pub sent: u64,
    /// Replies decoded successfully.
    pub ok: u64,
    /// Response code 2.
    pub syntax_errors: u64,
    /// Response code 254 seen (each one re-read later).
    pub pending_retries: u64,
    /// Commands that stayed at 254 past the bound.
    pub still_processing: u64,
    /// Response code 255 where a reply was due.
    pub no_data: u64,
    /// Replies that did not decode.
    pub garbage: u64,
    /// Values outside the circuit's physical range.
    pub out_of_range: u64,
    /// RTD readings of −1023 (no probe).
    pub no_probe: u64,
    /// Transactions the MCU did not report in time.
    pub timeouts: u64,
    /// Transactions that failed on the bus.
    pub bus_errors: u64,
    /// `on_reply` with no transaction outstanding, or of the wrong kind.
    pub stale_replies: u64,
    /// Commands refused before sending (wrong circuit, bad argument, circuit disabled).
    pub refused: u64,
    /// Commands refused because the queue was full.
    pub queue_full: u64,
    /// Events dropped because nobody drained them.
    pub events_dropped: u64,
    /// Reading values produced.
    pub readings: u64,
    /// Of these, read uncompensated because no valid temperature was available.
    pub uncompensated: u64,
}

/// Why a command was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum QueueError {
    /// The queue holds [`QUEUE_CAPACITY`] jobs.
    #[error("EZO command queue full ({QUEUE_CAPACITY} jobs)")]
    Full,
    /// The circuit is not enabled in the configuration.
    #[error("EZO {0} is not enabled on this bus")]
    Disabled(Circuit),
    /// The command does not apply to the circuit or its argument is out of range.
    #[error(transparent)]
    Encode(#[from] crate::EncodeError),
    /// A cycle is already running.
    #[error("EZO measurement cycle already running")]
    CycleRunning,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Job {
    circuit: Circuit,
    command: Command,
    bytes: CommandBytes,
    in_cycle: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Write issued, waiting for the MCU's report.
    Writing { deadline_ns: u64 },
    /// Written; the reply can be read from `ready_ns` on.
    Waiting { ready_ns: u64 },
    /// Read issued, waiting for the MCU's report.
    Reading { deadline_ns: u64 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Active {
    job: Job,
    phase: Phase,
    write_attempts: u32,
    read_attempts: u32,
    pending_reads: u32,
    /// When the circuit had (or will have) the reply ready, ns.
    stamp_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum CycleState {
    Idle,
    /// Waiting for the RTD reading.
    Temperature,
    /// pH, ORP, EC, DO jobs outstanding.
    Probes {
        remaining: u8,
        temp_c: Option<f64>,
    },
}

/// The EZO circuits of one I2C bus: a sans-IO state machine.
///
/// The caller (the MCU link) performs the [`I2cTransaction`]s [`poll`](Self::poll) returns,
/// one at a time, and reports each outcome with [`on_reply`](Self::on_reply). Circuits process
/// in parallel: while the pH circuit takes its 900 ms, the driver writes to EC and DO.
#[derive(Debug, Clone)]
pub struct EzoBus {
    config: EzoBusConfig,
    queue: [Option<Job>; QUEUE_CAPACITY],
    active: [Option<Active>; 5],
    /// The circuit whose transaction the MCU has not reported yet.
    outstanding: Option<Circuit>,
    events: [Option<EzoEvent>; EVENT_CAPACITY],
    event_head: usize,
    event_len: usize,
    calibration: [CalibrationState; 5],
    /// Where the measurement cycle is.
    cycle: CycleState,
    stats: EzoStats,
}

impl EzoBus {
    /// A driver for a validated configuration.
    pub fn new(config: EzoBusConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            queue: [None; QUEUE_CAPACITY],
            active: [None; 5],
            outstanding: None,
            events: [None; EVENT_CAPACITY],
            event_head: 0,
            event_len: 0,
            calibration: [CalibrationState::Unknown; 5],
            cycle: CycleState::Idle,
            stats: EzoStats::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EzoBusConfig {
        &self.config
    }

    /// The counters.
    pub fn stats(&self) -> &EzoStats {
        &self.stats
    }

    /// What `Cal,?` last said of `circuit`.
    pub fn calibration(&self, circuit: Circuit) -> CalibrationState {
        self.calibration[circuit.index()]
    }

    /// Whether nothing is queued, in progress or outstanding.
    pub fn is_idle(&self) -> bool {
        self.queue.iter().all(Option::is_none)
            && self.active.iter().all(Option::is_none)
            && self.outstanding.is_none()
    }

    /// Whether a measurement cycle is running.
    pub fn cycle_running(&self) -> bool {
        self.cycle != CycleState::Idle
    }

    /// Queues `command` for `circuit`. Commands to one circuit run in order; to different
    /// circuits, concurrently.
    pub fn submit(&mut self, circuit: Circuit, command: Command) -> Result<(), QueueError> {
        self.enqueue(circuit, command, false)
    }

    fn enqueue(
        &mut self,
        circuit: Circuit,
        command: Command,
        in_cycle: bool,
    ) -> Result<(), QueueError> {
        if !self.config.probes[circuit.index()].enabled {
            self.stats.refused += 1;
            return Err(QueueError::Disabled(circuit));
        }
        let bytes = match command.encode(circuit) {
            Ok(b) => b,
            Err(e) => {
                self.stats.refused += 1;
                return Err(e.into());
            }
        };
        let Some(slot) = self.queue.iter_mut().find(|j| j.is_none()) else {
            self.stats.queue_full += 1;
            return Err(QueueError::Full);
        };
        *slot = Some(Job {
            circuit,
            command,
            bytes,
            in_cycle,
        });
        Ok(())
    }

    /// The link to the MCU went down: every queued and in-progress command fails with
    /// [`EzoError::LinkDown`] (the MCU lost whatever it was doing), a running cycle is
    /// abandoned without [`EzoEvent::CycleDone`]. Calibration states are kept: the circuits
    /// keep theirs.
    pub fn on_link_down(&mut self) {
        self.outstanding = None;
        self.cycle = CycleState::Idle;
        for c in Circuit::ALL {
            if let Some(a) = self.active[c.index()].take() {
                self.push_event(EzoEvent::Failed(EzoError::LinkDown {
                    circuit: c,
                    command: a.job.bytes,
                }));
            }
        }
        for i in 0..QUEUE_CAPACITY {
            if let Some(j) = self.queue[i].take() {
                self.push_event(EzoEvent::Failed(EzoError::LinkDown {
                    circuit: j.circuit,
                    command: j.bytes,
                }));
            }
        }
    }

    /// Queues the `O` commands that make the EC and DO circuits' outputs match the
    /// configuration (run once after power-up: the circuits keep them, but a replaced circuit
    /// comes with its factory outputs). Six commands.
    pub fn configure_outputs(&mut self) -> Result<(), QueueError> {
        use crate::Output as O;
        let ec = self.config.ec_outputs;
        let do_ = self.config.do_outputs;
        let wanted = [
            (O::Conductivity, ec.conductivity),
            (O::Tds, ec.tds),
            (O::Salinity, ec.salinity),
            (O::SpecificGravity, ec.specific_gravity),
            (O::MilligramPerLitre, do_.mg_l),
            (O::Saturation, do_.saturation),
        ];
        let needed = wanted
            .iter()
            .filter(|(o, _)| self.config.probes[o.circuit().index()].enabled)
            .count();
        if self.queue.iter().filter(|j| j.is_none()).count() < needed {
            self.stats.queue_full += 1;
            return Err(QueueError::Full);
        }
        for (output, on) in wanted {
            if self.config.probes[output.circuit().index()].enabled {
                self.enqueue(output.circuit(), Command::SetOutput { output, on }, false)?;
            }
        }
        Ok(())
    }

    /// Starts a measurement cycle: RTD first, then pH, EC and DO with `RT,<t>` from its
    /// reading (plain `R`, flagged uncompensated, without a valid one) and ORP with `R`.
    /// Ends with [`EzoEvent::CycleDone`].
    pub fn start_cycle(&mut self) -> Result<(), QueueError> {
        if self.cycle != CycleState::Idle {
            return Err(QueueError::CycleRunning);
        }
        let free = self.queue.iter().filter(|j| j.is_none()).count();
        if free < 4 {
            self.stats.queue_full += 1;
            return Err(QueueError::Full);
        }
        if self.config.probes[Circuit::Rtd.index()].enabled {
            self.enqueue(Circuit::Rtd, Command::Read, true)?;
            self.cycle = CycleState::Temperature;
        } else {
            self.start_probe_reads(None);
        }
        Ok(())
    }

    fn start_probe_reads(&mut self, temp_c: Option<f64>) {
        let mut remaining = 0;
        for c in [Circuit::Ph, Circuit::Ec, Circuit::Do, Circuit::Orp] {
            if !self.config.probes[c.index()].enabled {
                continue;
            }
            let command = match temp_c {
                Some(t) if c.is_compensated() => Command::ReadCompensated { temp_c: t },
                _ => Command::Read,
            };
            // Room was checked in `start_cycle`; a refusal here is counted and skipped.
            if self.enqueue(c, command, true).is_ok() {
                remaining += 1;
            }
        }
        if remaining == 0 {
            self.cycle = CycleState::Idle;
            self.push_event(EzoEvent::CycleDone {
                compensation_temp_c: temp_c,
            });
        } else {
            self.cycle = CycleState::Probes { remaining, temp_c };
        }
    }

    /// The next event, oldest first.
    pub fn pop_event(&mut self) -> Option<EzoEvent> {
        if self.event_len == 0 {
            return None;
        }
        let e = self.events[self.event_head].take();
        self.event_head = (self.event_head + 1) % EVENT_CAPACITY;
        self.event_len -= 1;
        e
    }

    fn push_event(&mut self, e: EzoEvent) {
        if self.event_len == EVENT_CAPACITY {
            self.stats.events_dropped += 1;
            return;
        }
        self.events[(self.event_head + self.event_len) % EVENT_CAPACITY] = Some(e);
        self.event_len += 1;
    }

    fn addr(&self, c: Circuit) -> u8 {
        self.config.probes[c.index()].address
    }

    fn timeout_ns(&self) -> u64 {
        u64::from(self.config.reply_timeout_ms) * MS
    }

    /// The next I2C transaction to perform, if one is due at `now_ns` (host ns). Also runs
    /// the timeouts. At most one transaction is outstanding at a time.
    pub fn poll(&mut self, now_ns: u64) -> Option<I2cTransaction> {
        if let Some(c) = self.outstanding {
            return self.check_timeout(c, now_ns);
        }
        // Replies first: they free circuits for the next command.
        let due = Circuit::ALL
            .into_iter()
            .filter_map(|c| match self.active[c.index()] {
                Some(Active {
                    phase: Phase::Waiting { ready_ns },
                    ..
                }) if now_ns >= ready_ns => Some((ready_ns, c)),
                _ => None,
            })
            .min_by_key(|&(t, _)| t);
        if let Some((_, c)) = due {
            return Some(self.issue_read(c, now_ns));
        }
        // The oldest queued job whose circuit is free. The queue is kept contiguous in arrival
        // order (`compact_queue`), so one circuit's jobs run in the order submitted.
        let pos = self
            .queue
            .iter()
            .position(|j| j.is_some_and(|j| self.active[j.circuit.index()].is_none()))?;
        let job = self.queue[pos].take()?;
        self.compact_queue();
        self.active[job.circuit.index()] = Some(Active {
            job,
            phase: Phase::Writing {
                deadline_ns: now_ns.saturating_add(self.timeout_ns()),
            },
            write_attempts: 1,
            read_attempts: 0,
            pending_reads: 0,
            stamp_ns: now_ns,
        });
        self.outstanding = Some(job.circuit);
        Some(I2cTransaction::Write {
            addr: self.addr(job.circuit),
            bytes: job.bytes,
        })
    }

    /// Keeps queued jobs contiguous and in arrival order.
    fn compact_queue(&mut self) {
        let mut w = 0;
        for r in 0..QUEUE_CAPACITY {
            if let Some(j) = self.queue[r].take() {
                self.queue[w] = Some(j);
                w += 1;
            }
        }
    }

    fn issue_read(&mut self, c: Circuit, now_ns: u64) -> I2cTransaction {
        let deadline_ns = now_ns.saturating_add(self.timeout_ns());
        if let Some(a) = self.active[c.index()].as_mut() {
            a.phase = Phase::Reading { deadline_ns };
            a.read_attempts += 1;
        }
        self.outstanding = Some(c);
        I2cTransaction::Read {
            addr: self.addr(c),
            len: self.config.read_len,
        }
    }

    fn check_timeout(&mut self, c: Circuit, now_ns: u64) -> Option<I2cTransaction> {
        let a = self.active[c.index()]?;
        let (deadline_ns, stage, attempts) = match a.phase {
            Phase::Writing { deadline_ns } => (deadline_ns, Stage::Write, a.write_attempts),
            Phase::Reading { deadline_ns } => (deadline_ns, Stage::Read, a.read_attempts),
            Phase::Waiting { .. } => {
                // Not outstanding after all; cannot happen, recover.
                self.outstanding = None;
                return None;
            }
        };
        if now_ns < deadline_ns {
            return None;
        }
        self.stats.timeouts += 1;
        self.outstanding = None;
        if attempts >= self.config.max_attempts {
            self.fail(
                c,
                EzoError::Timeout {
                    circuit: c,
                    command: a.job.bytes,
                    stage,
                    attempts,
                },
            );
            return None;
        }
        // Re-issue the same transaction: re-writing a command restarts its processing, which
        // every command here tolerates (a repeated `Cal` point sets the same point).
        match stage {
            Stage::Write => {
                let deadline_ns = now_ns.saturating_add(self.timeout_ns());
                if let Some(a) = self.active[c.index()].as_mut() {
                    a.write_attempts += 1;
                    a.stamp_ns = now_ns;
                    a.phase = Phase::Writing { deadline_ns };
                }
                self.outstanding = Some(c);
                Some(I2cTransaction::Write {
                    addr: self.addr(c),
                    bytes: a.job.bytes,
                })
            }
            Stage::Read => Some(self.issue_read(c, now_ns)),
        }
    }

    /// The MCU's report of the outstanding transaction, at `now_ns` (host ns).
    pub fn on_reply(&mut self, now_ns: u64, result: I2cResult<'_>) {
        let Some(c) = self.outstanding else {
            self.stats.stale_replies += 1;
            return;
        };
        let Some(a) = self.active[c.index()] else {
            self.outstanding = None;
            self.stats.stale_replies += 1;
            return;
        };
        match (a.phase, result) {
            (Phase::Writing { .. }, I2cResult::Written) => {
                self.outstanding = None;
                self.stats.sent += 1;
                let delay = u64::from(a.job.command.delay_ms(c)) * MS;
                if !a.job.command.expects_reply() {
                    // `Sleep`: reading would wake the circuit; the write is all there is.
                    self.stats.ok += 1;
                    self.complete(c, Reply::Done);
                    return;
                }
                let ready_ns = now_ns.saturating_add(delay);
                if let Some(a) = self.active[c.index()].as_mut() {
                    a.phase = Phase::Waiting { ready_ns };
                    a.stamp_ns = ready_ns;
                }
            }
            (Phase::Reading { .. }, I2cResult::Read(bytes)) => {
                self.outstanding = None;
                let fields = c.fields(self.config.ec_outputs, self.config.do_outputs);
                match reply::decode(c, &a.job.command, a.job.bytes, fields.as_slice(), bytes) {
                    Ok(Decoded::Pending) => {
                        self.stats.pending_retries += 1;
                        let reads = a.pending_reads + 1;
                        if reads >= self.config.max_pending_reads {
                            self.stats.still_processing += 1;
                            self.fail(
                                c,
                                EzoError::StillProcessing {
                                    circuit: c,
                                    command: a.job.bytes,
                                    reads,
                                },
                            );
                        } else if let Some(a) = self.active[c.index()].as_mut() {
                            a.pending_reads = reads;
                            a.read_attempts = 0;
                            let retry = u64::from(self.config.pending_retry_ms) * MS;
                            a.phase = Phase::Waiting {
                                ready_ns: now_ns.saturating_add(retry),
                            };
                        }
                    }
                    Ok(Decoded::Reply(r)) => {
                        self.stats.ok += 1;
                        self.complete(c, r);
                    }
                    Err(e) => {
                        match e {
                            EzoError::Syntax { .. } => self.stats.syntax_errors += 1,
                            EzoError::NoData { .. } => self.stats.no_data += 1,
                            EzoError::OutOfRange { .. } => self.stats.out_of_range += 1,
                            EzoError::NoProbe { .. } => self.stats.no_probe += 1,
                            _ => self.stats.garbage += 1,
                        }
                        self.fail(c, e);
                    }
                }
            }
            (Phase::Writing { .. } | Phase::Reading { .. }, I2cResult::Failed(failure)) => {
                self.outstanding = None;
                self.stats.bus_errors += 1;
                let stage = if matches!(a.phase, Phase::Writing { .. }) {
                    Stage::Write
                } else {
                    Stage::Read
                };
                self.fail(
                    c,
                    EzoError::Bus {
                        circuit: c,
                        command: a.job.bytes,
                        stage,
                        failure,
                    },
                );
            }
            // A write report for a read or the reverse: not ours (a late report of a timed
            // out transaction); the deadline still runs.
            _ => self.stats.stale_replies += 1,
        }
    }

    fn complete(&mut self, c: Circuit, r: Reply) {
        let Some(a) = self.active[c.index()].take() else {
            return;
        };
        match r {
            Reply::Values(values) => {
                let compensation = match a.job.command {
                    Command::ReadCompensated { temp_c } => Some(temp_c),
                    _ => None,
                };
                for &(quantity, value) in values.as_slice() {
                    self.stats.readings += 1;
                    if c.is_compensated() && compensation.is_none() {
                        self.stats.uncompensated += 1;
                    }
                    self.push_event(EzoEvent::Reading(Reading {
                        circuit: c,
                        address: self.addr(c),
                        quantity,
                        value,
                        unit: quantity.unit(),
                        stamp_ns: a.stamp_ns,
                        flags: ReadingFlags {
                            temperature_compensated: compensation.is_some(),
                            compensation_temp_c: compensation,
                            calibration: self.calibration[c.index()],
                        },
                    }));
                }
                if a.job.in_cycle && c == Circuit::Rtd {
                    let (lo, hi) = self.config.water_temp_range_c;
                    let t = values
                        .get(Quantity::Temperature)
                        .filter(|t| (lo..=hi).contains(t));
                    self.start_probe_reads(t);
                }
            }
            Reply::Calibration(n) => {
                self.calibration[c.index()] = CalibrationState::Points(n);
                self.push_event(EzoEvent::Reply {
                    circuit: c,
                    command: a.job.command,
                    reply: r,
                });
            }
            _ => {
                if let Command::Calibrate(cal) = a.job.command
                    && cal != Calibration::Query
                {
                    // The state changed: ask again, so that readings carry it.
                    self.calibration[c.index()] = CalibrationState::Unknown;
                    let _ = self.enqueue(c, Command::Calibrate(Calibration::Query), false);
                }
                self.push_event(EzoEvent::Reply {
                    circuit: c,
                    command: a.job.command,
                    reply: r,
                });
            }
        }
        if a.job.in_cycle && c != Circuit::Rtd {
            self.cycle_job_done();
        }
    }

    fn fail(&mut self, c: Circuit, e: EzoError) {
        let Some(a) = self.active[c.index()].take() else {
            return;
        };
        self.push_event(EzoEvent::Failed(e));
        if a.job.in_cycle {
            if c == Circuit::Rtd {
                self.start_probe_reads(None);
            } else {
                self.cycle_job_done();
            }
        }
    }

    fn cycle_job_done(&mut self) {
        if let CycleState::Probes { remaining, temp_c } = self.cycle {
            if remaining <= 1 {
                self.cycle = CycleState::Idle;
                self.push_event(EzoEvent::CycleDone {
                    compensation_temp_c: temp_c,
                });
            } else {
                self.cycle = CycleState::Probes {
                    remaining: remaining - 1,
                    temp_c,
                };
            }
        }
    }
}
