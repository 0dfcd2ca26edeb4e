//! BMI160 IMU driver of pipebot: register-level initialisation over the MCU's I²C bridge, and
//! decoding of the streamed data bursts into `pipebot/imu` samples.
//!
//! A sans-IO state machine run on the serial link's real-time thread, like every pipebot device
//! driver: the link hands it the frames addressed to it, it answers with messages pushed into an
//! [`Outbox`]. It never sleeps (every wait is measured against the `now_ns` given to
//! [`Bmi160::poll`] and the reply handlers), and it never allocates, locks or logs on the
//! per-sample path (counters instead, [`Bmi160Stats`]); it logs only on state changes.
//!
//! # Initialisation (re-run on every [`Bmi160::on_link_up`])
//! 1. `ImuStreamStop` (a host restart may find the MCU still streaming);
//! 2. read CHIP_ID, refuse anything but 0xD1 ([`Bmi160Error::ChipId`] names the value read);
//! 3. CMD soft reset 0xB6, wait ≥ 1 ms; CMD accel normal 0x11, wait ≥ 4 ms; CMD gyro normal
//!    0x15, wait ≥ 80 ms (each wait counted from the write's reply);
//! 4. poll PMU_STATUS every 10 ms until both sensors read "normal"; after 100 ms the power
//!    commands are repeated (bounded), then [`Bmi160Error::PowerUp`];
//! 5. write ACC_CONF, ACC_RANGE, GYR_CONF, GYR_RANGE, read the four back and compare, read
//!    ERR_REG (fatal error or dropped command fails the init);
//! 6. optional fast offset compensation (`imu.fast_offset_compensation`), only once the
//!    integration says the robot is at rest ([`Bmi160::set_at_rest`]; skipped after
//!    [`Bmi160Options::foc_rest_timeout_ms`]): FOC_CONF (gyro, accel targets 0 g / 0 g / +1 g
//!    for an upright robot, mapped through the mounting), CMD 0x03, poll STATUS.foc_rdy, set
//!    the offset-enable bits of OFFSET_6 (0x77). Motion during the FOC discards its result.
//!    A later initialisation (link up after an MCU reset or a replug) writes back the offsets
//!    the last FOC found instead (OFFSET_0…OFFSET_6, a few ms instead of 250 ms and a robot at
//!    rest), so the stream resumes within a second of the MCU's return;
//! 7. read TEMPERATURE, then `ImuStreamStart { addr, start_reg: 0x0C, len: 16, period_us }`.
//!
//! Every request has a reply timeout (50 ms) and bounded retries (3), after which the driver
//! is [`Bmi160State::Failed`] with a reason. A failure of the link or the bus (no reply, an
//! I²C error) is transient: the whole initialisation runs again after
//! [`REINIT_BACKOFF_NS`] (doubling up to [`REINIT_BACKOFF_MAX_NS`]), so a stall of the serial
//! link during the start-up does not leave the robot without its IMU until the next link up.
//! A sensor that answers wrongly (CHIP_ID, power-up, read-back, ERR_REG, a rejected request)
//! stays failed until the next link up: retrying would not change what it says.
//!
//! # Samples
//! Gyro and accel are decoded with the configured ranges to rad/s and m/s² (g = 9.80665) and
//! rotated into the robot frame by `mounting_rpy_deg` (z-y-x). The temperature is not part of
//! the burst; it is read over I²C once a second and the latest value is carried in every
//! sample. Flags: `IMU_FLAG_FROZEN` (all six raw values unchanged for
//! [`Bmi160Options::frozen_bursts`] bursts), `…_SATURATED` (a raw axis at +32767 or −32768),
//! `IMU_FLAG_TIME_GAP` (sensortime skipped an ODR period, a burst index is missing, or the
//! MCU's `missed` counter grew), `IMU_FLAG_NOT_READY` (a data-ready bit clear: the data were
//! already read).
//!
//! # Time stamps
//! The burst's sensortime is the BMI160's 24-bit free-running counter (39.0625 µs per LSB,
//! wrapping every 655.36 s) latched at the read. The driver
//! 1. unwraps it to 64 bits, cross-checked against the MCU time that elapsed between bursts
//!    (a jump that the MCU time does not confirm means the chip restarted: the driver
//!    re-initialises it);
//! 2. floors it to the ODR grid (at ODR f the data registers update when sensortime crosses a
//!    multiple of 25 600/f ticks), which gives the sensortime at which the sample was taken;
//! 3. fits MCU time against sensortime with a running, exponentially weighted least-squares
//!    line ([`ClockFit`]: offset and rate, time constant 10 s, outliers rejected) over the
//!    pairs (read sensortime, frame header `time_us` + [`Bmi160Options::latch_delay_us`]), so
//!    neither the MCU's read jitter nor the sensor oscillator's rate error reaches the stamps;
//! 4. maps the sample's sensortime through the fit to MCU time, and that through the link's
//!    [`TimeBase`] to host CLOCK_MONOTONIC ns (`header.stamp_ns`).
//!
//! The sensor's digital filter delay (a few ms at normal bandwidth) is not compensated.
#![forbid(unsafe_code)]

mod config;
pub mod regs;
mod timefit;

#[cfg(test)]
mod tests;

use core::fmt;

use nalgebra::Vector3;
use pipebot_msgs::{
    IMU_FLAG_ACCEL_SATURATED, IMU_FLAG_FROZEN, IMU_FLAG_GYRO_SATURATED, IMU_FLAG_NOT_READY,
    IMU_FLAG_TIME_GAP, ImuSample,
};
use pipebot_wire::{
    I2C_MAX_LEN, I2cRead, I2cReadReply, I2cStatus, I2cWrite, I2cWriteReply, ImuBurst,
    ImuStreamStart, ImuStreamStop, McuClock, MessageType, Nack, NackCode, Outbox, TimeBase,
};

pub use config::{AccRange, Bmi160Config, Bmi160ConfigError, Bmi160Options, GyrRange, Odr};
pub use timefit::ClockFit;

/// Standard gravity, m/s²: the unit of the accelerometer range (defined in `pipebot-core`).
pub use pipebot_core::STANDARD_GRAVITY;

/// Wait after the soft reset command, ns (datasheet: ≥ 1 ms).
pub const SOFT_RESET_WAIT_NS: u64 = 1_000_000;
/// Wait after the accel normal-mode command, ns (≥ 4 ms).
pub const ACC_NORMAL_WAIT_NS: u64 = 4_000_000;
/// Wait after the gyro normal-mode command, ns (≥ 80 ms).
pub const GYR_NORMAL_WAIT_NS: u64 = 80_000_000;

/// Delay before re-sending a request the MCU answered with an error or a Busy nack, ns (2 ms).
const RETRY_DELAY_NS: u64 = 2_000_000;
/// Delay before re-sending an `ImuStreamStart` the MCU did not take, ns (10 ms).
const STREAM_RETRY_DELAY_NS: u64 = 10_000_000;
/// A sensortime step differing from the elapsed MCU time by more than this means the chip's
/// counter restarted (or a gap longer than its wrap), µs.
const SENSORTIME_JUMP_US: f64 = 500_000.0;

/// Wait before an initialisation that failed transiently (no reply, an I²C error) runs
/// again, ns (0.5 s; doubles at each further failure).
pub const REINIT_BACKOFF_NS: u64 = 500_000_000;
/// Longest wait between initialisations that keep failing transiently, ns (8 s).
pub const REINIT_BACKOFF_MAX_NS: u64 = 8_000_000_000;

const MS: u64 = 1_000_000;

/// One step of the initialisation sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum InitStep {
    /// Read CHIP_ID (0x00).
    ReadChipId,
    /// CMD soft reset (0xB6).
    SoftReset,
    /// CMD accel normal mode (0x11).
    AccNormal,
    /// CMD gyro normal mode (0x15).
    GyrNormal,
    /// Poll PMU_STATUS until both sensors are in normal mode.
    PollPmu,
    /// Write ACC_CONF.
    WriteAccConf,
    /// Write ACC_RANGE.
    WriteAccRange,
    /// Write GYR_CONF.
    WriteGyrConf,
    /// Write GYR_RANGE.
    WriteGyrRange,
    /// Read ACC_CONF…GYR_RANGE back and compare.
    VerifyConfig,
    /// Read ERR_REG.
    ReadErrReg,
    /// Wait until the robot is at rest for the FOC.
    WaitForRest,
    /// Write FOC_CONF.
    WriteFocConf,
    /// CMD start FOC (0x03).
    StartFoc,
    /// Poll STATUS until foc_rdy.
    PollFocRdy,
    /// Read OFFSET_0…OFFSET_6 (0x71–0x77): the FOC's offsets, kept for the next
    /// initialisation, and OFFSET_6's gyro offset MSBs.
    ReadOffsetEnable,
    /// Write OFFSET_6 with the offset-enable bits set.
    WriteOffsetEnable,
    /// Re-initialisation after a link up (an MCU reset, a replug): write back offset register
    /// OFFSET_0 + n found by this driver's last FOC instead of running a new one (250 ms and a
    /// robot at rest), OFFSET_6 with the enable bits last.
    RestoreOffset(u8),
    /// Read TEMPERATURE.
    ReadTemperature,
    /// Send `ImuStreamStart`.
    StartStream,
}

impl InitStep {
    /// What the step does, for messages.
    pub const fn describe(self) -> &'static str {
        match self {
            Self::ReadChipId => "read CHIP_ID",
            Self::SoftReset => "soft reset",
            Self::AccNormal => "accel normal mode command",
            Self::GyrNormal => "gyro normal mode command",
            Self::PollPmu => "read PMU_STATUS",
            Self::WriteAccConf => "write ACC_CONF",
            Self::WriteAccRange => "write ACC_RANGE",
            Self::WriteGyrConf => "write GYR_CONF",
            Self::WriteGyrRange => "write GYR_RANGE",
            Self::VerifyConfig => "read back the configuration",
            Self::ReadErrReg => "read ERR_REG",
            Self::WaitForRest => "wait for rest before offset compensation",
            Self::WriteFocConf => "write FOC_CONF",
            Self::StartFoc => "start offset compensation",
            Self::PollFocRdy => "read STATUS for foc_rdy",
            Self::ReadOffsetEnable => "read OFFSET_0…OFFSET_6",
            Self::WriteOffsetEnable => "enable offsets in OFFSET_6",
            Self::RestoreOffset(_) => "write back the previous offsets",
            Self::ReadTemperature => "read TEMPERATURE",
            Self::StartStream => "start the burst stream",
        }
    }
}

impl fmt::Display for InitStep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.describe())
    }
}

fn i2c_hint(status: &I2cStatus) -> &'static str {
    match status {
        I2cStatus::AddressNack => {
            " (no device acknowledges this address: sensor absent, unpowered, or SDO at the \
             other level?)"
        }
        I2cStatus::Timeout => " (bus held or too slow: check SDA/SCL wiring and pull-ups)",
        _ => "",
    }
}

/// Why the driver gave up: [`Bmi160State::Failed`] until the next link up, or until the next
/// initialisation for a transient failure ([`Bmi160Error::is_transient`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Bmi160Error {
    /// CHIP_ID is not 0xD1.
    #[error(
        "BMI160 at {addr:#04x}: CHIP_ID reads {found:#04x}, expected 0xD1 (wrong sensor or wiring)"
    )]
    ChipId {
        /// 7-bit I²C address.
        addr: u8,
        /// The value read.
        found: u8,
    },
    /// No reply to a request, after all retries.
    #[error(
        "BMI160 at {addr:#04x}: no reply to \"{step}\" after {attempts} attempts (MCU's I²C \
         bridge not answering)"
    )]
    Timeout {
        /// 7-bit I²C address.
        addr: u8,
        /// The step that timed out.
        step: InitStep,
        /// Requests sent.
        attempts: u32,
    },
    /// The I²C transaction failed, after all retries.
    #[error(
        "BMI160 at {addr:#04x}: \"{step}\" failed with I²C status {status:?} after {attempts} \
         attempts{}", i2c_hint(.status)
    )]
    I2c {
        /// 7-bit I²C address.
        addr: u8,
        /// The failing step.
        step: InitStep,
        /// The last status.
        status: I2cStatus,
        /// Requests sent.
        attempts: u32,
    },
    /// The MCU rejected a request (bad argument, or busy after all retries).
    #[error("BMI160 at {addr:#04x}: the MCU rejected \"{step}\" with {code:?} (detail {detail})")]
    Rejected {
        /// 7-bit I²C address.
        addr: u8,
        /// The rejected step.
        step: InitStep,
        /// The Nack's code.
        code: NackCode,
        /// The Nack's detail byte.
        detail: u8,
    },
    /// Accel and gyro did not reach normal mode.
    #[error(
        "BMI160 at {addr:#04x}: PMU_STATUS reads {pmu:#04x} after {attempts} power-up attempts: \
         accel and gyro did not both reach normal mode"
    )]
    PowerUp {
        /// 7-bit I²C address.
        addr: u8,
        /// The last PMU_STATUS.
        pmu: u8,
        /// Power-up sequences sent.
        attempts: u32,
    },
    /// A configuration register does not read back what was written.
    #[error(
        "BMI160 at {addr:#04x}: register {reg:#04x} reads back {read:#04x}, wrote {wrote:#04x}"
    )]
    ConfigMismatch {
        /// 7-bit I²C address.
        addr: u8,
        /// Register address.
        reg: u8,
        /// Value written.
        wrote: u8,
        /// Value read back.
        read: u8,
    },
    /// ERR_REG reports a fatal error or a dropped command.
    #[error(
        "BMI160 at {addr:#04x}: ERR_REG reads {value:#04x} (fatal error, error code or dropped \
         command)"
    )]
    ErrReg {
        /// 7-bit I²C address.
        addr: u8,
        /// ERR_REG.
        value: u8,
    },
}

impl Bmi160Error {
    /// A failure of the link or the bus (no reply, an I²C error), not of the sensor: the
    /// driver initialises again after a back-off.
    pub fn is_transient(&self) -> bool {
        matches!(self, Self::Timeout { .. } | Self::I2c { .. })
    }
}

/// Where the driver is in its life cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bmi160State {
    /// No link to the MCU.
    LinkDown,
    /// Running the initialisation sequence, at this step.
    Initialising(InitStep),
    /// The MCU streams bursts; samples are decoded.
    Streaming,
    /// Initialisation failed; waiting for the next link up, or for the back-off of a
    /// transient failure.
    Failed(Bmi160Error),
}

/// Counters of the BMI160 driver, since creation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Bmi160Stats {
    /// Initialisation sequences started (link ups and chip restarts).
    pub init_runs: u64,
    /// Initialisation sequences that reached streaming.
    pub init_completed: u64,
    /// Initialisations that ended in `Failed`.
    pub init_failed: u64,
    /// Initialisations run again after a transient failure (no link up in between).
    pub init_retries: u64,
    /// I²C requests sent (retries included).
    pub i2c_requests: u64,
    /// Requests re-sent after a timeout, an I²C error or a retryable nack.
    pub i2c_retries: u64,
    /// Requests whose reply did not arrive in time.
    pub timeouts: u64,
    /// Replies with a status other than Ok (or a short read).
    pub i2c_errors: u64,
    /// Replies whose tag matched no outstanding request (late replies to retried requests).
    pub stale_replies: u64,
    /// Nacks of this driver's messages.
    pub nacks: u64,
    /// Messages the outbox refused (full).
    pub outbox_full: u64,
    /// Power-up sequences repeated because PMU_STATUS did not show normal mode in time.
    pub power_retries: u64,
    /// Fast offset compensations completed and enabled.
    pub foc_done: u64,
    /// FOCs skipped because the robot was not at rest in time.
    pub foc_skipped: u64,
    /// FOCs discarded because the robot moved during them.
    pub foc_aborted: u64,
    /// FOCs that did not finish in time.
    pub foc_failed: u64,
    /// Initialisations that wrote back the previous FOC's offsets instead of running one.
    pub foc_restored: u64,
    /// Bursts received.
    pub bursts: u64,
    /// Bursts ignored because the driver was not streaming.
    pub bursts_ignored: u64,
    /// Samples published.
    pub samples: u64,
    /// Samples flagged `IMU_FLAG_FROZEN`.
    pub frozen: u64,
    /// Samples flagged `IMU_FLAG_ACCEL_SATURATED`.
    pub accel_saturated: u64,
    /// Samples flagged `IMU_FLAG_GYRO_SATURATED`.
    pub gyro_saturated: u64,
    /// Samples flagged `IMU_FLAG_TIME_GAP`.
    pub time_gaps: u64,
    /// Samples flagged `IMU_FLAG_NOT_READY`.
    pub not_ready: u64,
    /// ODR periods the sensortime skipped (samples never read).
    pub missed_samples: u64,
    /// Bursts lost on the link (gaps in the burst index).
    pub lost_bursts: u64,
    /// Read slots the MCU reported missing (growth of `ImuBurst::missed`).
    pub mcu_missed: u64,
    /// Sensortime jumps not confirmed by the MCU clock (chip restarts); each re-initialises.
    pub sensortime_jumps: u64,
    /// Bursts rejected by the time fit as outliers.
    pub time_fit_outliers: u64,
    /// Temperature reads completed.
    pub temperature_reads: u64,
    /// Temperature reads that failed or timed out.
    pub temperature_failures: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Request {
    Read { reg: u8, count: u8 },
    Write { reg: u8, value: u8 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Purpose {
    Init(InitStep),
    Temperature,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Failure {
    Timeout,
    I2c(I2cStatus),
    Nack(NackCode, u8),
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    tag: u8,
    req: Request,
    purpose: Purpose,
    /// Requests sent so far for this purpose.
    attempts: u32,
    /// Timeout (in flight) or re-send time (not in flight).
    deadline_ns: u64,
    in_flight: bool,
    last_failure: Failure,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Down,
    Init {
        step: InitStep,
        /// Earliest host time for the step's request (datasheet waits, poll intervals).
        not_before_ns: u64,
        /// When the step (or the polling) began, for its own timeout.
        since_ns: u64,
    },
    Streaming,
    Failed(Bmi160Error),
}

/// Burst-to-burst tracking while streaming.
#[derive(Debug, Clone, Copy)]
struct Track {
    index: u16,
    missed: u16,
    st_raw: u32,
    st_ext: u64,
    sample_ext: u64,
    mcu_us: u64,
    raw: [i16; 6],
    same_run: u32,
}

/// The BMI160 driver.
#[derive(Debug, Clone)]
pub struct Bmi160 {
    cfg: Bmi160Config,
    gyro_scale: f64,
    accel_scale: f64,
    phase: Phase,
    pending: Option<Pending>,
    tag: u8,
    at_rest: bool,
    power_attempts: u32,
    offset6: u8,
    /// OFFSET_0…OFFSET_6 as the last FOC left them (enable bits set), written back by later
    /// initialisations: the offsets belong to the sensor, not to the MCU's boot.
    foc_offsets: Option<[u8; 7]>,
    /// Offsets read by the FOC in progress, kept once enabled.
    foc_read: [u8; 7],
    temperature_c: f32,
    next_temperature_ns: u64,
    reinit_requested: bool,
    /// When a transiently failed initialisation runs again (set by the first poll after it
    /// failed), host ns.
    reinit_at_ns: Option<u64>,
    /// The wait before the next such run, ns.
    reinit_backoff_ns: u64,
    clock: McuClock,
    fit: ClockFit,
    track: Option<Track>,
    frozen: bool,
    stats: Bmi160Stats,
}

impl Bmi160 {
    /// A driver for the configured BMI160, idle until [`on_link_up`](Self::on_link_up).
    pub fn new(
        imu: &pipebot_config::ImuConfig,
        options: Bmi160Options,
    ) -> Result<Self, Bmi160ConfigError> {
        Ok(Self::with_config(Bmi160Config::new(imu, options)?))
    }

    /// A driver for an already typed configuration.
    pub fn with_config(cfg: Bmi160Config) -> Self {
        let window = cfg.options.time_fit_window_s * f64::from(cfg.odr.hz());
        Self {
            gyro_scale: core::f64::consts::PI / 180.0 / cfg.gyr_range.lsb_per_dps(),
            accel_scale: STANDARD_GRAVITY / cfg.acc_range.lsb_per_g(),
            phase: Phase::Down,
            pending: None,
            tag: 0,
            at_rest: false,
            power_attempts: 0,
            offset6: 0,
            foc_offsets: None,
            foc_read: [0; 7],
            temperature_c: f32::NAN,
            next_temperature_ns: 0,
            reinit_requested: false,
            reinit_at_ns: None,
            reinit_backoff_ns: REINIT_BACKOFF_NS,
            clock: McuClock::new(),
            fit: ClockFit::new(window),
            track: None,
            frozen: false,
            stats: Bmi160Stats::default(),
            cfg,
        }
    }

    /// The typed configuration.
    pub fn config(&self) -> &Bmi160Config {
        &self.cfg
    }

    /// The driver's state.
    pub fn state(&self) -> Bmi160State {
        match self.phase {
            Phase::Down => Bmi160State::LinkDown,
            Phase::Init { step, .. } => Bmi160State::Initialising(step),
            Phase::Streaming => Bmi160State::Streaming,
            Phase::Failed(e) => Bmi160State::Failed(e),
        }
    }

    /// The counters.
    pub fn stats(&self) -> &Bmi160Stats {
        &self.stats
    }

    /// Latest die temperature, °C (NaN before the first read).
    pub fn temperature_c(&self) -> f32 {
        self.temperature_c
    }

    /// The sensortime → MCU time fit.
    pub fn clock_fit(&self) -> &ClockFit {
        &self.fit
    }

    /// Tells the driver whether the robot is at rest, upright and level, so that fast offset
    /// compensation may run (the accel FOC takes the gravity it sees as +1 g along the robot's
    /// z axis). Set by the integration, e.g. from the wheels being braked and still. Motion
    /// reported during a running FOC discards its result.
    pub fn set_at_rest(&mut self, at_rest: bool) {
        self.at_rest = at_rest;
    }

    /// The link completed a handshake (also after an MCU reset): stop any stream and run the
    /// whole initialisation from the CHIP_ID check. `now_ns`: host CLOCK_MONOTONIC, ns.
    pub fn on_link_up(&mut self, now_ns: u64, out: &mut Outbox) {
        self.reinit_backoff_ns = REINIT_BACKOFF_NS;
        self.restart(now_ns, out);
    }

    /// The link went down: forget outstanding requests until the next link up.
    pub fn on_link_down(&mut self) {
        if self.phase != Phase::Down {
            tracing::info!(addr = self.cfg.addr, "bmi160: link down");
        }
        self.phase = Phase::Down;
        self.pending = None;
        self.track = None;
    }

    fn restart(&mut self, now_ns: u64, out: &mut Outbox) {
        tracing::info!(
            addr = self.cfg.addr,
            odr_hz = self.cfg.odr.hz(),
            "bmi160: initialising"
        );
        self.stats.init_runs += 1;
        self.pending = None;
        self.track = None;
        self.reinit_requested = false;
        self.reinit_at_ns = None;
        self.power_attempts = 0;
        self.push(ImuStreamStop, out);
        self.goto(InitStep::ReadChipId, now_ns, 0);
        self.advance(now_ns, out);
    }

    fn push(&mut self, msg: impl Into<pipebot_wire::Message>, out: &mut Outbox) -> bool {
        let ok = out.push(msg);
        if !ok {
            self.stats.outbox_full += 1;
        }
        ok
    }

    fn goto(&mut self, step: InitStep, now_ns: u64, wait_ns: u64) {
        tracing::debug!(addr = self.cfg.addr, %step, "bmi160: init step");
        self.phase = Phase::Init {
            step,
            not_before_ns: now_ns + wait_ns,
            since_ns: now_ns,
        };
    }

    /// Stays in the current step and polls again after `wait_ns` (keeps the step's start).
    fn poll_again(&mut self, now_ns: u64, wait_ns: u64) {
        if let Phase::Init { not_before_ns, .. } = &mut self.phase {
            *not_before_ns = now_ns + wait_ns;
        }
    }

    fn fail(&mut self, error: Bmi160Error) {
        tracing::error!(addr = self.cfg.addr, "{error}");
        self.stats.init_failed += 1;
        self.phase = Phase::Failed(error);
        self.pending = None;
    }

    fn send(
        &mut self,
        req: Request,
        purpose: Purpose,
        attempts: u32,
        now_ns: u64,
        out: &mut Outbox,
    ) {
        self.tag = self.tag.wrapping_add(1);
        let tag = self.tag;
        let addr = self.cfg.addr;
        match req {
            Request::Read { reg, count } => self.push(
                I2cRead {
                    tag,
                    addr,
                    reg,
                    count,
                },
                out,
            ),
            Request::Write { reg, value } => {
                let mut data = [0; I2C_MAX_LEN];
                data[0] = value;
                self.push(
                    I2cWrite {
                        tag,
                        addr,
                        reg,
                        len: 1,
                        data,
                    },
                    out,
                )
            }
        };
        // A request the outbox refused is not sent: its timeout re-sends it like a lost one.
        self.stats.i2c_requests += 1;
        self.pending = Some(Pending {
            tag,
            req,
            purpose,
            attempts: attempts + 1,
            deadline_ns: now_ns + self.cfg.options.reply_timeout_ms * MS,
            in_flight: true,
            last_failure: Failure::Timeout,
        });
    }

    /// Issues the current init step's request if it is due; steps without a request
    /// (waiting for rest, starting the stream) are handled here.
    fn advance(&mut self, now_ns: u64, out: &mut Outbox) {
        loop {
            let Phase::Init {
                step,
                not_before_ns,
                since_ns,
            } = self.phase
            else {
                return;
            };
            if self.pending.is_some() || now_ns < not_before_ns {
                return;
            }
            use InitStep::*;
            let req = match step {
                ReadChipId => Request::Read {
                    reg: regs::CHIP_ID,
                    count: 1,
                },
                SoftReset => Request::Write {
                    reg: regs::CMD,
                    value: regs::cmd::SOFT_RESET,
                },
                AccNormal => Request::Write {
                    reg: regs::CMD,
                    value: regs::cmd::ACC_NORMAL,
                },
                GyrNormal => Request::Write {
                    reg: regs::CMD,
                    value: regs::cmd::GYR_NORMAL,
                },
                PollPmu => Request::Read {
                    reg: regs::PMU_STATUS,
                    count: 1,
                },
                WriteAccConf => Request::Write {
                    reg: regs::ACC_CONF,
                    value: self.cfg.acc_conf(),
                },
                WriteAccRange => Request::Write {
                    reg: regs::ACC_RANGE,
                    value: self.cfg.acc_range.code(),
                },
                WriteGyrConf => Request::Write {
                    reg: regs::GYR_CONF,
                    value: self.cfg.gyr_conf(),
                },
                WriteGyrRange => Request::Write {
                    reg: regs::GYR_RANGE,
                    value: self.cfg.gyr_range.code(),
                },
                VerifyConfig => Request::Read {
                    reg: regs::ACC_CONF,
                    count: 4,
                },
                ReadErrReg => Request::Read {
                    reg: regs::ERR_REG,
                    count: 1,
                },
                WaitForRest => {
                    if self.at_rest {
                        tracing::info!("bmi160: at rest, running fast offset compensation");
                        self.goto(WriteFocConf, now_ns, 0);
                    } else if now_ns - since_ns >= self.cfg.options.foc_rest_timeout_ms * MS {
                        tracing::warn!(
                            "bmi160: robot not at rest within {} ms, skipping fast offset \
                             compensation",
                            self.cfg.options.foc_rest_timeout_ms
                        );
                        self.stats.foc_skipped += 1;
                        self.goto(ReadTemperature, now_ns, 0);
                    } else {
                        // Re-checked on every poll.
                        return;
                    }
                    continue;
                }
                WriteFocConf => Request::Write {
                    reg: regs::FOC_CONF,
                    value: self.cfg.foc_conf(),
                },
                StartFoc => Request::Write {
                    reg: regs::CMD,
                    value: regs::cmd::START_FOC,
                },
                PollFocRdy => Request::Read {
                    reg: regs::STATUS,
                    count: 1,
                },
                ReadOffsetEnable => Request::Read {
                    reg: regs::OFFSET_0,
                    count: 7,
                },
                RestoreOffset(i) => Request::Write {
                    reg: regs::OFFSET_0 + i,
                    value: self.foc_offsets.map_or(0, |o| o[usize::from(i).min(6)]),
                },
                WriteOffsetEnable => Request::Write {
                    reg: regs::OFFSET_6,
                    value: self.offset6 | regs::offset::GYR_OFF_EN | regs::offset::ACC_OFF_EN,
                },
                ReadTemperature => Request::Read {
                    reg: regs::TEMPERATURE,
                    count: 2,
                },
                StartStream => {
                    self.start_stream(now_ns, out);
                    return;
                }
            };
            self.send(req, Purpose::Init(step), 0, now_ns, out);
            return;
        }
    }

    fn start_stream(&mut self, now_ns: u64, out: &mut Outbox) {
        let start = ImuStreamStart {
            addr: self.cfg.addr,
            start_reg: regs::DATA,
            len: regs::BURST_LEN,
            period_us: self.cfg.odr.period_us(),
        };
        if !self.push(start, out) {
            self.poll_again(now_ns, STREAM_RETRY_DELAY_NS);
            return;
        }
        tracing::info!(
            addr = self.cfg.addr,
            odr_hz = self.cfg.odr.hz(),
            period_us = start.period_us,
            temperature_c = self.temperature_c,
            "bmi160: streaming"
        );
        self.stats.init_completed += 1;
        self.reinit_backoff_ns = REINIT_BACKOFF_NS;
        self.phase = Phase::Streaming;
        self.track = None;
        self.clock.reset();
        self.fit.reset();
        self.frozen = false;
        self.next_temperature_ns = now_ns + self.cfg.options.temperature_period_ms * MS;
    }

    /// Timers: waits, reply timeouts, retries, periodic temperature reads, and a re-init
    /// after a detected chip restart. Call on every turn of the link's loop.
    pub fn poll(&mut self, now_ns: u64, out: &mut Outbox) {
        match self.phase {
            Phase::Down => return,
            Phase::Failed(e) => {
                if !e.is_transient() {
                    return;
                }
                let at = *self
                    .reinit_at_ns
                    .get_or_insert(now_ns + self.reinit_backoff_ns);
                if now_ns >= at {
                    self.reinit_backoff_ns =
                        (2 * self.reinit_backoff_ns).min(REINIT_BACKOFF_MAX_NS);
                    self.stats.init_retries += 1;
                    self.restart(now_ns, out);
                }
                return;
            }
            Phase::Init { .. } | Phase::Streaming => {}
        }
        if self.reinit_requested {
            self.restart(now_ns, out);
            return;
        }
        if let Some(p) = self.pending {
            if now_ns < p.deadline_ns {
                return;
            }
            if p.in_flight {
                self.stats.timeouts += 1;
            }
            self.pending = None;
            match p.purpose {
                Purpose::Temperature => {
                    if p.in_flight {
                        self.stats.temperature_failures += 1;
                    }
                }
                Purpose::Init(step) => {
                    if p.attempts > self.cfg.options.max_retries {
                        let error = self.exhausted(step, p);
                        self.fail(error);
                        return;
                    }
                    self.stats.i2c_retries += 1;
                    self.send(p.req, p.purpose, p.attempts, now_ns, out);
                    return;
                }
            }
        }
        match self.phase {
            Phase::Init { .. } => self.advance(now_ns, out),
            Phase::Streaming if now_ns >= self.next_temperature_ns => {
                self.next_temperature_ns = now_ns + self.cfg.options.temperature_period_ms * MS;
                self.send(
                    Request::Read {
                        reg: regs::TEMPERATURE,
                        count: 2,
                    },
                    Purpose::Temperature,
                    0,
                    now_ns,
                    out,
                );
            }
            _ => {}
        }
    }

    fn exhausted(&self, step: InitStep, p: Pending) -> Bmi160Error {
        let addr = self.cfg.addr;
        let attempts = p.attempts;
        match p.last_failure {
            Failure::Timeout => Bmi160Error::Timeout {
                addr,
                step,
                attempts,
            },
            Failure::I2c(status) => Bmi160Error::I2c {
                addr,
                step,
                status,
                attempts,
            },
            Failure::Nack(code, detail) => Bmi160Error::Rejected {
                addr,
                step,
                code,
                detail,
            },
        }
    }

    /// A request failed in a way worth retrying: re-send after a short delay, or give up.
    fn retry_later(&mut self, p: Pending, failure: Failure, now_ns: u64) {
        match p.purpose {
            Purpose::Temperature => self.stats.temperature_failures += 1,
            Purpose::Init(step) => {
                let p = Pending {
                    in_flight: false,
                    deadline_ns: now_ns + RETRY_DELAY_NS,
                    last_failure: failure,
                    ..p
                };
                if p.attempts > self.cfg.options.max_retries {
                    let error = self.exhausted(step, p);
                    self.fail(error);
                } else {
                    self.pending = Some(p);
                }
            }
        }
    }

    /// Takes the outstanding request if `tag` answers it.
    fn take_pending(&mut self, tag: u8, read: bool) -> Option<Pending> {
        match self.pending {
            Some(p)
                if p.in_flight && p.tag == tag && matches!(p.req, Request::Read { .. }) == read =>
            {
                self.pending = None;
                Some(p)
            }
            _ => {
                self.stats.stale_replies += 1;
                None
            }
        }
    }

    /// The reply to one of this driver's `I2cRead`s.
    pub fn on_i2c_read_reply(&mut self, reply: &I2cReadReply, now_ns: u64, out: &mut Outbox) {
        let Some(p) = self.take_pending(reply.tag, true) else {
            return;
        };
        let Request::Read { count, .. } = p.req else {
            return;
        };
        if reply.status != I2cStatus::Ok || reply.len != count {
            self.stats.i2c_errors += 1;
            self.retry_later(p, Failure::I2c(reply.status), now_ns);
            return;
        }
        let bytes = reply.bytes();
        match p.purpose {
            Purpose::Temperature => self.set_temperature(bytes),
            Purpose::Init(step) => self.init_read_done(step, bytes, now_ns),
        }
        self.advance(now_ns, out);
    }

    /// The reply to one of this driver's `I2cWrite`s.
    pub fn on_i2c_write_reply(&mut self, reply: &I2cWriteReply, now_ns: u64, out: &mut Outbox) {
        let Some(p) = self.take_pending(reply.tag, false) else {
            return;
        };
        if reply.status != I2cStatus::Ok {
            self.stats.i2c_errors += 1;
            self.retry_later(p, Failure::I2c(reply.status), now_ns);
            return;
        }
        if let Purpose::Init(step) = p.purpose {
            use InitStep::*;
            match step {
                SoftReset => self.goto(AccNormal, now_ns, SOFT_RESET_WAIT_NS),
                AccNormal => self.goto(GyrNormal, now_ns, ACC_NORMAL_WAIT_NS),
                GyrNormal => self.goto(PollPmu, now_ns, GYR_NORMAL_WAIT_NS),
                WriteAccConf => self.goto(WriteAccRange, now_ns, 0),
                WriteAccRange => self.goto(WriteGyrConf, now_ns, 0),
                WriteGyrConf => self.goto(WriteGyrRange, now_ns, 0),
                WriteGyrRange => self.goto(VerifyConfig, now_ns, 0),
                WriteFocConf => self.goto(StartFoc, now_ns, 0),
                StartFoc => self.goto(
                    PollFocRdy,
                    now_ns,
                    self.cfg.options.foc_poll_interval_ms * MS,
                ),
                WriteOffsetEnable => {
                    tracing::info!("bmi160: fast offset compensation done, offsets enabled");
                    self.stats.foc_done += 1;
                    let mut kept = self.foc_read;
                    kept[6] = self.offset6 | regs::offset::GYR_OFF_EN | regs::offset::ACC_OFF_EN;
                    self.foc_offsets = Some(kept);
                    self.goto(ReadTemperature, now_ns, 0);
                }
                RestoreOffset(i) if i < 6 => self.goto(RestoreOffset(i + 1), now_ns, 0),
                RestoreOffset(_) => {
                    tracing::info!("bmi160: previous offsets written back and enabled");
                    self.stats.foc_restored += 1;
                    self.goto(ReadTemperature, now_ns, 0);
                }
                _ => {}
            }
        }
        self.advance(now_ns, out);
    }

    fn set_temperature(&mut self, bytes: &[u8]) {
        if let [lo, hi] = *bytes {
            let raw = i16::from_le_bytes([lo, hi]);
            self.temperature_c = if raw == i16::MIN {
                f32::NAN
            } else {
                23.0 + f32::from(raw) / 512.0
            };
            self.stats.temperature_reads += 1;
        }
    }

    fn init_read_done(&mut self, step: InitStep, bytes: &[u8], now_ns: u64) {
        use InitStep::*;
        let addr = self.cfg.addr;
        let first = bytes.first().copied().unwrap_or(0);
        let opts = self.cfg.options;
        match step {
            ReadChipId => {
                if first == regs::CHIP_ID_VALUE {
                    self.goto(SoftReset, now_ns, 0);
                } else {
                    self.fail(Bmi160Error::ChipId { addr, found: first });
                }
            }
            PollPmu => {
                let normal = regs::pmu::acc(first) == regs::pmu::NORMAL
                    && regs::pmu::gyr(first) == regs::pmu::NORMAL;
                let Phase::Init { since_ns, .. } = self.phase else {
                    return;
                };
                if normal {
                    self.goto(WriteAccConf, now_ns, 0);
                } else if now_ns - since_ns < opts.pmu_timeout_ms * MS {
                    self.poll_again(now_ns, opts.pmu_poll_interval_ms * MS);
                } else if self.power_attempts < opts.max_retries {
                    self.power_attempts += 1;
                    self.stats.power_retries += 1;
                    tracing::warn!(
                        pmu_status = first,
                        "bmi160: sensors not in normal mode, repeating the power-up commands"
                    );
                    self.goto(AccNormal, now_ns, 0);
                } else {
                    self.fail(Bmi160Error::PowerUp {
                        addr,
                        pmu: first,
                        attempts: self.power_attempts + 1,
                    });
                }
            }
            VerifyConfig => {
                let wrote = [
                    self.cfg.acc_conf(),
                    self.cfg.acc_range.code(),
                    self.cfg.gyr_conf(),
                    self.cfg.gyr_range.code(),
                ];
                for (i, (&w, &r)) in wrote.iter().zip(bytes).enumerate() {
                    if w != r {
                        self.fail(Bmi160Error::ConfigMismatch {
                            addr,
                            reg: regs::ACC_CONF + i as u8,
                            wrote: w,
                            read: r,
                        });
                        return;
                    }
                }
                self.goto(ReadErrReg, now_ns, 0);
            }
            ReadErrReg => {
                let code = regs::err::code(first);
                if first & (regs::err::FATAL | regs::err::DROP_CMD) != 0 || matches!(code, 1 | 2) {
                    self.fail(Bmi160Error::ErrReg { addr, value: first });
                } else if self.cfg.fast_offset_compensation && self.foc_offsets.is_some() {
                    self.goto(RestoreOffset(0), now_ns, 0);
                } else if self.cfg.fast_offset_compensation {
                    self.goto(WaitForRest, now_ns, 0);
                } else {
                    self.goto(ReadTemperature, now_ns, 0);
                }
            }
            PollFocRdy => {
                let Phase::Init { since_ns, .. } = self.phase else {
                    return;
                };
                if !self.at_rest {
                    tracing::warn!("bmi160: robot moved during offset compensation, discarding it");
                    self.stats.foc_aborted += 1;
                    self.goto(ReadTemperature, now_ns, 0);
                } else if first & regs::status::FOC_RDY != 0 {
                    self.goto(ReadOffsetEnable, now_ns, 0);
                } else if now_ns - since_ns < opts.foc_timeout_ms * MS {
                    self.poll_again(now_ns, opts.foc_poll_interval_ms * MS);
                } else {
                    tracing::warn!(
                        "bmi160: offset compensation not done within {} ms, continuing without",
                        opts.foc_timeout_ms
                    );
                    self.stats.foc_failed += 1;
                    self.goto(ReadTemperature, now_ns, 0);
                }
            }
            ReadOffsetEnable => {
                let n = bytes.len().min(7);
                self.foc_read = [0; 7];
                self.foc_read[..n].copy_from_slice(&bytes[..n]);
                self.offset6 = self.foc_read[6];
                self.goto(WriteOffsetEnable, now_ns, 0);
            }
            ReadTemperature => {
                self.set_temperature(bytes);
                self.goto(StartStream, now_ns, 0);
            }
            _ => {}
        }
    }

    /// The MCU rejected one of this driver's messages.
    pub fn on_nack(&mut self, nack: &Nack, now_ns: u64, _out: &mut Outbox) {
        let retryable = matches!(
            nack.code,
            NackCode::Busy | NackCode::BadCrc | NackCode::BadFraming
        );
        match MessageType::from_code(nack.ref_type) {
            Some(MessageType::I2cRead | MessageType::I2cWrite) => {
                let Some(p) = self.pending.filter(|p| p.in_flight) else {
                    return;
                };
                self.stats.nacks += 1;
                self.pending = None;
                let failure = Failure::Nack(nack.code, nack.detail);
                match p.purpose {
                    _ if retryable => self.retry_later(p, failure, now_ns),
                    Purpose::Temperature => self.stats.temperature_failures += 1,
                    Purpose::Init(step) => {
                        let error = self.exhausted(
                            step,
                            Pending {
                                last_failure: failure,
                                ..p
                            },
                        );
                        self.fail(error);
                    }
                }
            }
            Some(MessageType::ImuStreamStart) => {
                self.stats.nacks += 1;
                if self.phase != Phase::Streaming {
                    return;
                }
                if retryable {
                    tracing::warn!(code = ?nack.code, "bmi160: ImuStreamStart nacked, re-sending");
                    self.goto(InitStep::StartStream, now_ns, STREAM_RETRY_DELAY_NS);
                } else {
                    self.fail(Bmi160Error::Rejected {
                        addr: self.cfg.addr,
                        step: InitStep::StartStream,
                        code: nack.code,
                        detail: nack.detail,
                    });
                }
            }
            Some(MessageType::ImuStreamStop) => self.stats.nacks += 1,
            _ => {}
        }
    }

    /// One streamed burst: decoded, flagged and time-stamped in the robot frame; `None` unless
    /// streaming. `frame_time_us` is the frame header's MCU time (just before the read).
    pub fn on_imu_burst(
        &mut self,
        burst: &ImuBurst,
        frame_time_us: u32,
        time: &dyn TimeBase,
    ) -> Option<ImuSample> {
        if self.phase != Phase::Streaming || self.reinit_requested {
            self.stats.bursts_ignored += 1;
            return None;
        }
        self.stats.bursts += 1;
        let d = &burst.data;
        let word = |i: usize| i16::from_le_bytes([d[2 * i], d[2 * i + 1]]);
        let raw = [word(0), word(1), word(2), word(3), word(4), word(5)];
        let st_raw = u32::from_le_bytes([d[12], d[13], d[14], 0]);
        let status = d[15];
        let mcu_us = self.clock.extend(frame_time_us);
        let period = u64::from(self.cfg.odr.period_ticks());
        let mut flags = 0;

        let (st_ext, sample_ext, same_run) = match self.track {
            Some(t) => {
                let dticks = st_raw.wrapping_sub(t.st_raw) & (regs::SENSORTIME_MODULUS - 1);
                let d_st_us = f64::from(dticks) * regs::SENSORTIME_US_PER_LSB;
                let d_mcu_us = mcu_us.saturating_sub(t.mcu_us) as f64;
                if (d_st_us - d_mcu_us).abs() > SENSORTIME_JUMP_US {
                    // The MCU clock does not confirm the step: the chip's counter restarted
                    // (a reset loses the configuration too), or the gap exceeded the wrap.
                    tracing::warn!(
                        sensortime_step_us = d_st_us,
                        mcu_step_us = d_mcu_us,
                        "bmi160: sensortime jumped, chip restarted? re-initialising"
                    );
                    self.stats.sensortime_jumps += 1;
                    self.reinit_requested = true;
                    return None;
                }
                let st_ext = t.st_ext + u64::from(dticks);
                let sample_ext = st_ext - st_ext % period;
                let n = (sample_ext - t.sample_ext) / period;
                if n >= 2 {
                    flags |= IMU_FLAG_TIME_GAP;
                    self.stats.missed_samples += n - 1;
                }
                let di = burst.index.wrapping_sub(t.index);
                if di > 1 {
                    flags |= IMU_FLAG_TIME_GAP;
                    self.stats.lost_bursts += u64::from(di - 1);
                }
                let dm = burst.missed.wrapping_sub(t.missed);
                if dm > 0 {
                    flags |= IMU_FLAG_TIME_GAP;
                    self.stats.mcu_missed += u64::from(dm);
                }
                // A second read of the same sample (sensortime moved on, grid sample did not)
                // neither extends nor breaks a frozen run.
                let duplicate = n == 0 && st_ext != t.st_ext;
                let same_run = if raw != t.raw {
                    1
                } else if duplicate {
                    t.same_run
                } else {
                    t.same_run.saturating_add(1)
                };
                (st_ext, sample_ext, same_run)
            }
            None => {
                let st_ext = u64::from(st_raw);
                (st_ext, st_ext - st_ext % period, 1)
            }
        };
        self.track = Some(Track {
            index: burst.index,
            missed: burst.missed,
            st_raw,
            st_ext,
            sample_ext,
            mcu_us,
            raw,
            same_run,
        });

        let frozen = same_run >= self.cfg.options.frozen_bursts.max(2);
        if frozen != self.frozen {
            if frozen {
                tracing::warn!(bursts = same_run, "bmi160: readings frozen");
            } else {
                tracing::info!("bmi160: readings change again");
            }
            self.frozen = frozen;
        }
        if frozen {
            flags |= IMU_FLAG_FROZEN;
            self.stats.frozen += 1;
        }
        let saturated = |v: &[i16]| v.iter().any(|&x| x == i16::MAX || x == i16::MIN);
        if saturated(&raw[3..]) {
            flags |= IMU_FLAG_ACCEL_SATURATED;
            self.stats.accel_saturated += 1;
        }
        if saturated(&raw[..3]) {
            flags |= IMU_FLAG_GYRO_SATURATED;
            self.stats.gyro_saturated += 1;
        }
        let ready = regs::status::DRDY_ACC | regs::status::DRDY_GYR;
        if status & ready != ready {
            flags |= IMU_FLAG_NOT_READY;
            self.stats.not_ready += 1;
        }
        if flags & IMU_FLAG_TIME_GAP != 0 {
            self.stats.time_gaps += 1;
        }

        // Time: fit (read sensortime → MCU read time), then map the sample's grid time.
        // The counter read is the floor of the true time: its mean is half a tick later.
        let x_read = (st_ext as f64 + 0.5) * regs::SENSORTIME_US_PER_LSB;
        let y_read = mcu_us as f64 + self.cfg.options.latch_delay_us;
        if !self.fit.update(x_read, y_read) {
            self.stats.time_fit_outliers += 1;
        }
        let x_sample = sample_ext as f64 * regs::SENSORTIME_US_PER_LSB;
        let t_mcu = self.fit.map(x_sample).unwrap_or(y_read).max(0.0);
        let whole = t_mcu.floor();
        // Truncation intended: the wire form of an MCU time is its low 32 bits.
        let wire_us = (whole as u64 & u64::from(u32::MAX)) as u32;
        let frac_ns = ((t_mcu - whole) * 1e3) as u64;

        let g = |i: usize| f64::from(raw[i]);
        let gyro = self.cfg.mounting * (Vector3::new(g(0), g(1), g(2)) * self.gyro_scale);
        let accel = self.cfg.mounting * (Vector3::new(g(3), g(4), g(5)) * self.accel_scale);

        let mut sample = ImuSample {
            accel_m_s2: [accel.x as f32, accel.y as f32, accel.z as f32],
            gyro_rad_s: [gyro.x as f32, gyro.y as f32, gyro.z as f32],
            temperature_c: self.temperature_c,
            // Truncation intended: the published sensortime is the chip's 24-bit value.
            sensor_time: (sample_ext % u64::from(regs::SENSORTIME_MODULUS)) as u32,
            flags,
            ..ImuSample::default()
        };
        // Saturating: the host time is any `TimeBase`'s, up to u64::MAX.
        sample.header.stamp_ns = time.host_ns(wire_us).saturating_add(frac_ns);
        self.stats.samples += 1;
        Some(sample)
    }
}
