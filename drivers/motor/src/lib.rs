//! Encoder and L298N motor driver of pipebot: wheel state for `pipebot/wheels`, voltage to
//! PWM duty, and the safety gate in front of the motors.
//!
//! A sans-IO state machine run on the serial link's real-time thread, like every pipebot device
//! driver: it never allocates, locks or logs on the per-report path (it counts instead,
//! [`MotorStats`]) and logs only when its state changes.
//!
//! # Safety gate (docs/architecture.md, "Safety gating")
//! The driver sends non-zero outputs only while **all** of these hold, otherwise it brakes:
//! * a motor command is *fresh*: `|now − cmd.header.stamp_ns| ≤ command_timeout_ms` plus the
//!   commands' measured delivery latency (a command stamped in the future beyond that is as
//!   untrustworthy as an old one). A controller in this thread hands its command over in the
//!   same wake-up (latency ~0: the timeout is the configured one); one in another process
//!   reaches the driver a scheduling delay later, and judging its commands by the configured
//!   timeout alone braked and released the motors ~190 times in 20 s. The latency is each
//!   command's age when it arrives, held at its peak over the last 10–20 s
//!   ([`MotorDriver::command_timeout_ns`]), and may add at most
//!   [`MotorDriverConfig::latency_allowance`] command timeouts, so a silent controller still
//!   brakes the motors within `(1 + latency_allowance) · command_timeout_ms`;
//! * the motors are *armed*: the latest `SafetyState` says `armed == 1` in mode `Normal` or
//!   `Recovering` and is fresh within `safety_timeout_ms`. With `arm_without_watchdog` (bench
//!   only) a missing or stale safety state does not gate, but a fresh one that says "disarmed"
//!   still does: a watchdog that is present and says stop always wins;
//! * a battery reading exists (from a `Status` since the last link up) and leaves at least
//!   [`MotorDriverConfig::min_supply_v`] after the bridge drop. Before the first reading the
//!   driver brakes rather than guess a voltage;
//! * calibration has not flagged a polarity mismatch ([`MotorDriver::set_known_polarity_mismatch`]).
//!
//! Drive outputs are sent only from [`MotorDriver::on_command`], once per fresh command; the
//! driver **never re-sends a command** to keep the motors running. [`MotorDriver::poll`] brakes
//! at once when the last output came from a command and the command or the safety state has
//! gone stale, and while gated it sends a full brake every
//! [`MotorDriverConfig::brake_repeat_ms`] (100 ms), so the MCU stays actively braked and its own
//! 250 ms timeout never has to act. Call `poll` right after `on_safety` for the lowest latency.
//!
//! A drive interrupted by the gate and resumed counts as a toggle
//! ([`MotorStats::drive_interruptions`]); the gate's state changes are logged at most once per
//! [`STATE_LOG_INTERVAL_NS`] for a repeated reason, with the count of those not logged.
//!
//! # Voltage to duty
//! `duty = V / (V_battery − bridge_drop_v)`, clamped to `±max_duty`, times the motor's
//! polarity, sent as `round(duty · 32767)`. The voltage actually applied (after the clamp) is
//! reported in `WheelState::applied_v`.
//!
//! # Wheel speed at low tick rates
//! See [`EdgeSpeedEstimator`]: the speed comes from the encoder edge times, not from the report
//! times, and decays towards 0 when edges stop arriving.
#![forbid(unsafe_code)]

use core::f64::consts::TAU;

use pipebot_config::{MotorConfig, RobotConfig};
use pipebot_msgs::{
    MotorCommand as BusMotorCommand, MotorMode as BusMotorMode, MotorModeCode, SafetyMode,
    SafetyState, WheelState,
};
use pipebot_wire::{
    EncoderConfigure, EncoderCounts, Faults, MOTOR_DUTY_FULL_SCALE, MessageType, MotorCommand,
    MotorMode, MotorSet, Nack, Outbox, Status, StatusConfigure, TimeBase,
};

/// Number of motors (one per arm).
pub const MOTORS: usize = 3;

/// A gate closing again for the reason last logged is logged at most this often, ns (10 s);
/// the line says how many closings were not logged in between.
pub const STATE_LOG_INTERVAL_NS: u64 = 10_000_000_000;

/// Length of one window of the command latency's peak hold, ns (10 s): the peak is that of
/// the current and the previous window.
pub const LATENCY_WINDOW_NS: u64 = 10_000_000_000;

/// A DC gear motor's steady-state electrical model (the paper's A.2 without the inductance):
/// `I = (V − k_e·ω_motor) / R`, torque at the wheel `τ = η · G · k_t · I` with `k_t = k_e`
/// in SI units.
///
/// The defaults reproduce the paper's operating point (section 3, "Maxon gear motor"): at
/// 12 V on the motor and 0.5 m/s (wheel 10 rad/s with R = 5 cm, motor 340 rad/s through the
/// default gear ratio 34) it draws about 0.47 A and delivers about 0.436 N·m at the wheel, i.e.
/// 8.7 N of traction per wheel. Stall current at 12 V is then 2.05 A (the L298N's 2 A rating)
/// and the no-load wheel speed 13 rad/s (0.65 m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorModel {
    /// Torque constant `k_t`, N·m/A, equal to the back-EMF constant `k_e` in V·s/rad (motor
    /// side of the gear). Default 0.0272.
    pub torque_constant_nm_per_a: f64,
    /// Terminal resistance `R_m`, Ω. Default 5.84.
    pub resistance_ohm: f64,
    /// Gear efficiency `η`, 0–1 (multiplies the torque through the gear). Default 1.0: the
    /// paper's operating point leaves no room for gear losses at the stated speed.
    pub gear_efficiency: f64,
}

impl Default for MotorModel {
    fn default() -> Self {
        Self {
            torque_constant_nm_per_a: 0.0272,
            resistance_ohm: 5.84,
            gear_efficiency: 1.0,
        }
    }
}

impl MotorModel {
    /// The model of the configured motors (`motor.torque_constant_nm_per_a`,
    /// `motor.winding_resistance_ohm`, `motor.gear_efficiency`; their defaults are
    /// [`MotorModel::default`]'s).
    pub fn from_config(motor: &MotorConfig) -> Self {
        Self {
            torque_constant_nm_per_a: motor.torque_constant_nm_per_a,
            resistance_ohm: motor.winding_resistance_ohm,
            gear_efficiency: motor.gear_efficiency,
        }
    }

    /// Steady-state motor current, A, at terminal voltage `volts` (V) and motor shaft speed
    /// `motor_speed_rad_s` (rad/s, same sign convention as the voltage).
    pub fn current_a(&self, volts: f64, motor_speed_rad_s: f64) -> f64 {
        (volts - self.torque_constant_nm_per_a * motor_speed_rad_s) / self.resistance_ohm
    }

    /// Torque at the wheel, N·m, for a motor current (A) through a gear of ratio `gear_ratio`.
    pub fn wheel_torque_nm(&self, current_a: f64, gear_ratio: f64) -> f64 {
        self.gear_efficiency * gear_ratio * self.torque_constant_nm_per_a * current_a
    }
}

/// Settings of the motor driver that are not (yet) keys of `[motor]` in the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorDriverConfig {
    /// Rate of the MCU's `Status` reports (battery, currents, faults), Hz. Default 10 (the
    /// same as `link.status_hz`; pass that value when a `LinkConfig` is at hand).
    pub status_hz: f64,
    /// While gated, a full brake is re-sent this often, ms. Default 100 (well inside the MCU's
    /// 250 ms motor timeout).
    pub brake_repeat_ms: f64,
    /// Smallest supply the bridge must leave (battery − bridge drop), V, for the driver to
    /// drive; below it the gate stays closed as "no battery". Default 1.0.
    pub min_supply_v: f64,
    /// A wheel with no encoder edge for this long reads exactly 0 rad/s, ms. Default 500.
    pub stopped_after_ms: f64,
    /// The commands' measured delivery latency extends the command timeout by at most this
    /// many command timeouts. Default 2 (10 ms configured: at most 30 ms in all).
    pub latency_allowance: f64,
}

impl Default for MotorDriverConfig {
    fn default() -> Self {
        Self {
            status_hz: 10.0,
            brake_repeat_ms: 100.0,
            min_supply_v: 1.0,
            stopped_after_ms: 500.0,
            latency_allowance: 2.0,
        }
    }
}

/// Why the safety gate is closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GateReason {
    /// No link to the MCU.
    LinkDown,
    /// Calibration found a wiring fault (`motor.wiring_fault`) it could not correct.
    PolarityMismatch,
    /// No `SafetyState` received yet.
    NoSafetyState,
    /// The latest `SafetyState` is older than `safety_timeout_ms`.
    StaleSafety,
    /// The latest `SafetyState` says disarmed (or a mode other than Normal/Recovering).
    NotArmed,
    /// No battery reading since the link came up (or too low to drive).
    NoBattery,
    /// No motor command received yet.
    NoCommand,
    /// The latest motor command is older than `command_timeout_ms`.
    StaleCommand,
    /// The latest motor command has a non-finite voltage or an unknown mode.
    InvalidCommand,
}

impl GateReason {
    /// A short human-readable explanation.
    pub const fn describe(self) -> &'static str {
        match self {
            Self::LinkDown => "link to the MCU is down",
            Self::PolarityMismatch => {
                "calibration found a wiring fault (motor.wiring_fault): refusing to arm"
            }
            Self::NoSafetyState => "no safety state from the watchdog yet",
            Self::StaleSafety => "safety state is stale (watchdog silent)",
            Self::NotArmed => "watchdog says disarmed",
            Self::NoBattery => "no usable battery reading",
            Self::NoCommand => "no motor command yet",
            Self::StaleCommand => "motor command is stale (controller silent)",
            Self::InvalidCommand => "motor command has a non-finite voltage or unknown mode",
        }
    }
}

/// What the motor driver is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotorState {
    /// No link to the MCU.
    LinkDown,
    /// Braking because the gate is closed.
    Gated(GateReason),
    /// Applying motor commands.
    Driving,
}

/// Counters of the motor driver, since creation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotorStats {
    /// Motor commands received.
    pub commands_received: u64,
    /// Commands turned into a `MotorSet` (the gate was open).
    pub commands_applied: u64,
    /// Commands refused, or drives cut off by `poll`, because the command was stale or absent.
    pub gated_stale_command: u64,
    /// Commands refused, or drives cut off, because the safety state said disarmed, was
    /// missing or stale.
    pub gated_not_armed: u64,
    /// Commands refused because no usable battery reading existed.
    pub gated_no_battery: u64,
    /// Commands refused because of a known polarity mismatch.
    pub gated_polarity: u64,
    /// Commands refused as invalid (non-finite voltage, unknown mode).
    pub gated_invalid_command: u64,
    /// Drives cut off by `poll` because the command or the safety state went stale.
    pub drive_cut_offs: u64,
    /// Full-brake `MotorSet`s sent by the gate (link up, refusals, cut-offs, repeats).
    pub brakes_sent: u64,
    /// `MotorSet`s sent in total.
    pub motor_sets_sent: u64,
    /// Messages the outbox refused (full).
    pub outbox_full: u64,
    /// Nacks of this driver's messages.
    pub nacks: u64,
    /// `EncoderCounts` reports processed.
    pub encoder_reports: u64,
    /// `Status` reports processed.
    pub status_reports: u64,
    /// Times the MCU reported braking by its own motor timeout (rising edges).
    pub mcu_motor_timeouts: u64,
    /// Status reports without currents although `current_sense` is configured.
    pub current_sense_missing: u64,
    /// Drives the gate interrupted (driving, then braked by the gate for any reason): a
    /// steady loop has one per arming, and none in between.
    pub drive_interruptions: u64,
    /// Gate state changes not logged (the same reason again within
    /// [`STATE_LOG_INTERVAL_NS`]).
    pub state_logs_suppressed: u64,
    /// Largest age of a command on arrival (`now − stamp`), ns: the delivery latency.
    pub command_latency_max_ns: u64,
}

/// Wheel speed from encoder edge times, accurate at low tick rates; one per wheel.
///
/// The MCU reports, every period, the cumulative count and the MCU time of the last counted
/// edge. Between two reports in which the count changed, the speed is
/// `ω = Δcounts / Δt_edges`, the count difference over the time between the two reports' last
/// edges: exactly the edges counted over exactly the time they took, whatever the report rate
/// (at high tick rates this is the average over one report period; at low tick rates, one
/// count over the true edge interval, where counts per report period would read 0, 1, 0, 0, 1).
///
/// While no new edge arrives the last estimate is held, but once the time since the last edge
/// exceeds the last edge interval the wheel must be slower than one count over that time, so
/// `|ω| ≤ 1 count / (t_report − t_last_edge)`: a stopping wheel decays to 0 like 1/t instead of
/// holding its last speed. After `stopped_after_us` without an edge it reads exactly 0.
///
/// Times are MCU µs (wrapping `u32` differences, exact across the 71.6 min wrap); the result is
/// in counts per second.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EdgeSpeedEstimator {
    /// Cumulative count and MCU time of the last edge, at the last report where the count
    /// changed.
    last_change: Option<(i64, u32)>,
    /// Speed over the last edge interval, counts/s.
    rate_cps: f64,
    /// The last edge interval, µs.
    last_interval_us: u32,
    stopped_after_us: u32,
}

impl EdgeSpeedEstimator {
    /// An estimator that reads exactly 0 after `stopped_after_us` without an edge.
    pub fn new(stopped_after_us: u32) -> Self {
        Self {
            stopped_after_us,
            ..Self::default()
        }
    }

    /// Forgets the history (after an MCU reset the edge times restart).
    pub fn reset(&mut self) {
        *self = Self::new(self.stopped_after_us);
    }

    /// One report: cumulative `counts`, MCU time of the last edge `edge_us` (0 = no edge yet)
    /// and the report's latch time `report_us`. Returns the speed, counts/s.
    pub fn update(&mut self, counts: i64, edge_us: u32, report_us: u32) -> f64 {
        let Some((c0, e0)) = self.last_change else {
            if edge_us != 0 {
                self.last_change = Some((counts, edge_us));
            }
            self.rate_cps = 0.0;
            return 0.0;
        };
        // Saturating: cumulative counts come from the MCU's (a hostile or broken one can push
        // them to the i64 limits); the rate from a saturated difference is nonsense either way
        // but does not overflow.
        let dc = counts.saturating_sub(c0);
        if dc != 0 {
            let dt = edge_us.wrapping_sub(e0);
            if dt == 0 || dt > i32::MAX as u32 {
                // An edge time that did not advance: keep the history, trust nothing.
                self.rate_cps = 0.0;
            } else {
                self.rate_cps = dc as f64 * 1e6 / f64::from(dt);
                self.last_interval_us = dt;
            }
            self.last_change = Some((counts, edge_us));
            return self.rate_cps;
        }
        // No edge since the last change: bound the speed by one count over the time since.
        let since = report_us.wrapping_sub(e0);
        if since > i32::MAX as u32 {
            // The report was latched before the edge (reordering): hold.
            return self.rate_cps;
        }
        if since >= self.stopped_after_us {
            return 0.0;
        }
        if since > self.last_interval_us {
            let bound = 1e6 / f64::from(since);
            return self.rate_cps.clamp(-bound, bound);
        }
        self.rate_cps
    }
}

/// Kind of the last `MotorSet` sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    /// Outputs computed from a fresh command with the gate open.
    Command,
    /// A full brake forced by the gate.
    GateBrake,
}

#[derive(Debug, Clone, Copy)]
struct Safety {
    armed: bool,
    mode: Option<SafetyMode>,
    stamp_ns: u64,
}

/// The encoder + L298N driver and its safety gate.
#[derive(Debug, Clone)]
pub struct MotorDriver {
    polarity: [i8; MOTORS],
    encoder_polarity: [i8; MOTORS],
    bridge_drop_v: f64,
    max_duty: f64,
    command_timeout_ns: u64,
    latency_allowance_ns: u64,
    /// Peak command latency of the current and of the previous window, ns.
    latency_peak_ns: [u64; 2],
    latency_window_start_ns: Option<u64>,
    safety_timeout_ns: u64,
    arm_without_watchdog: bool,
    current_sense: bool,
    encoder_period_ms: u16,
    status_period_ms: u16,
    brake_repeat_ns: u64,
    min_supply_v: f64,
    rad_per_count: f64,
    gear_ratio: f64,
    model: MotorModel,

    link_up: bool,
    polarity_mismatch: bool,
    command: Option<BusMotorCommand>,
    safety: Option<Safety>,
    battery_v: Option<f64>,
    measured_current_a: Option<[f64; MOTORS]>,
    faults: Faults,

    last_output: Option<(Output, u64)>,
    applied_v: [f32; MOTORS],
    modes: [BusMotorMode; MOTORS],
    /// A configuration message was nacked: re-send on the next poll.
    reconfigure: bool,
    state: MotorState,
    /// The last gate reason logged and when, for the rate limit.
    logged: Option<(GateReason, u64)>,
    /// Whether the last transition to `Gated` was logged (so is the return to driving).
    gated_logged: bool,
    suppressed_since_log: u64,

    last_raw: [Option<i32>; MOTORS],
    counts: [i64; MOTORS],
    estimators: [EdgeSpeedEstimator; MOTORS],
    speed_rad_s: [f64; MOTORS],
    stats: MotorStats,
}

/// Milliseconds (f64) to nanoseconds, saturating at 0 for negative or NaN input.
fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).max(0.0) as u64
}

/// A report period in ms for a rate in Hz (at least 1 ms; 0 Hz or NaN gives 1000 ms).
fn period_ms(rate_hz: f64) -> u16 {
    if rate_hz.is_finite() && rate_hz > 0.0 {
        (1000.0 / rate_hz).round().clamp(1.0, f64::from(u16::MAX)) as u16
    } else {
        1000
    }
}

fn wire_brake_all() -> MotorSet {
    MotorSet {
        motors: [MotorCommand::BRAKE; MOTORS],
    }
}

impl MotorDriver {
    /// A driver for the configured motors. The encoder resolution is `4 · encoder_ppr` counts
    /// per motor revolution and `gear_ratio` motor revolutions per wheel revolution; estimated
    /// currents use [`MotorModel::from_config`].
    pub fn new(motor: &MotorConfig, robot: &RobotConfig, driver: &MotorDriverConfig) -> Self {
        let counts_per_wheel_rev = 4.0 * f64::from(robot.encoder_ppr.max(1)) * robot.gear_ratio;
        let stopped_after_us = (driver.stopped_after_ms * 1e3).clamp(1.0, f64::from(u32::MAX));
        Self {
            polarity: motor.polarity.map(|p| if p < 0 { -1 } else { 1 }),
            encoder_polarity: motor.encoder_polarity.map(|p| if p < 0 { -1 } else { 1 }),
            bridge_drop_v: motor.bridge_drop_v,
            max_duty: motor.max_duty.clamp(0.0, 1.0),
            command_timeout_ns: ms_to_ns(motor.command_timeout_ms),
            latency_allowance_ns: ms_to_ns(
                motor.command_timeout_ms * driver.latency_allowance.max(0.0),
            ),
            latency_peak_ns: [0; 2],
            latency_window_start_ns: None,
            safety_timeout_ns: ms_to_ns(motor.safety_timeout_ms),
            arm_without_watchdog: motor.arm_without_watchdog,
            current_sense: motor.current_sense,
            encoder_period_ms: period_ms(motor.encoder_rate_hz),
            status_period_ms: period_ms(driver.status_hz),
            brake_repeat_ns: ms_to_ns(driver.brake_repeat_ms).max(1),
            min_supply_v: driver.min_supply_v,
            rad_per_count: TAU / counts_per_wheel_rev,
            gear_ratio: robot.gear_ratio,
            model: MotorModel::from_config(motor),
            link_up: false,
            polarity_mismatch: motor.wiring_fault.iter().any(|f| *f),
            command: None,
            safety: None,
            battery_v: None,
            measured_current_a: None,
            faults: Faults::empty(),
            last_output: None,
            applied_v: [0.0; MOTORS],
            modes: [BusMotorMode::Brake; MOTORS],
            reconfigure: false,
            state: MotorState::LinkDown,
            logged: None,
            gated_logged: true,
            suppressed_since_log: 0,
            last_raw: [None; MOTORS],
            counts: [0; MOTORS],
            estimators: [EdgeSpeedEstimator::new(stopped_after_us as u32); MOTORS],
            speed_rad_s: [0.0; MOTORS],
            stats: MotorStats::default(),
        }
    }

    /// The driver's state (as of the last decision).
    pub fn state(&self) -> MotorState {
        self.state
    }

    /// The counters.
    pub fn stats(&self) -> &MotorStats {
        &self.stats
    }

    /// The command timeout in force, ns: `command_timeout_ms` plus the peak delivery latency
    /// of the commands over the last 10–20 s, capped by the latency allowance.
    pub fn command_timeout_ns(&self) -> u64 {
        let peak = self.latency_peak_ns[0].max(self.latency_peak_ns[1]);
        self.command_timeout_ns + peak.min(self.latency_allowance_ns)
    }

    /// Takes an accepted command's age on arrival into the latency's peak hold.
    fn note_latency(&mut self, stamp_ns: u64, now_ns: u64) {
        let start = *self.latency_window_start_ns.get_or_insert(now_ns);
        if now_ns.saturating_sub(start) >= LATENCY_WINDOW_NS {
            // A window passed (two or more: the older peak is as old as both).
            let idle = now_ns.saturating_sub(start) >= 2 * LATENCY_WINDOW_NS;
            self.latency_peak_ns = [0, if idle { 0 } else { self.latency_peak_ns[0] }];
            self.latency_window_start_ns = Some(now_ns);
        }
        let age = now_ns.saturating_sub(stamp_ns);
        self.latency_peak_ns[0] = self.latency_peak_ns[0].max(age);
        self.stats.command_latency_max_ns = self.stats.command_latency_max_ns.max(age);
    }

    /// Latest battery voltage, V; `None` before the first `Status` since link up.
    pub fn battery_v(&self) -> Option<f64> {
        self.battery_v
    }

    /// Fault flags of the latest `Status`.
    pub fn faults(&self) -> Faults {
        self.faults
    }

    /// Wheel angle per encoder count, rad.
    pub fn rad_per_count(&self) -> f64 {
        self.rad_per_count
    }

    /// Calibration hook: `true` when a motor's drive direction was found not to match its
    /// encoder (a wrong `motor.polarity`). The gate then refuses to arm, and brakes, until
    /// cleared with `false`.
    pub fn set_known_polarity_mismatch(&mut self, mismatch: bool) {
        if mismatch != self.polarity_mismatch {
            if mismatch {
                tracing::error!("motor: {}", GateReason::PolarityMismatch.describe());
            } else {
                tracing::info!("motor: polarity mismatch cleared");
            }
        }
        self.polarity_mismatch = mismatch;
    }

    /// Whether the gate is open at host time `now_ns`, or why not.
    pub fn gate(&self, now_ns: u64) -> Result<(), GateReason> {
        if !self.link_up {
            return Err(GateReason::LinkDown);
        }
        if self.polarity_mismatch {
            return Err(GateReason::PolarityMismatch);
        }
        self.armed(now_ns)?;
        self.supply_v()?;
        match self.command {
            None => Err(GateReason::NoCommand),
            Some(c) if now_ns.abs_diff(c.header.stamp_ns) > self.command_timeout_ns() => {
                Err(GateReason::StaleCommand)
            }
            Some(_) => Ok(()),
        }
    }

    fn armed(&self, now_ns: u64) -> Result<(), GateReason> {
        let verdict = match self.safety {
            None => Err(GateReason::NoSafetyState),
            Some(s) if now_ns.abs_diff(s.stamp_ns) > self.safety_timeout_ns => {
                Err(GateReason::StaleSafety)
            }
            Some(s)
                if s.armed
                    && matches!(s.mode, Some(SafetyMode::Normal | SafetyMode::Recovering)) =>
            {
                Ok(())
            }
            Some(_) => Err(GateReason::NotArmed),
        };
        match verdict {
            // Bench mode: an absent or silent watchdog does not gate; one that says stop does.
            Err(GateReason::NoSafetyState | GateReason::StaleSafety)
                if self.arm_without_watchdog =>
            {
                Ok(())
            }
            v => v,
        }
    }

    /// Voltage available to the motors (battery − bridge drop), V.
    fn supply_v(&self) -> Result<f64, GateReason> {
        match self.battery_v {
            Some(b) if b - self.bridge_drop_v >= self.min_supply_v => Ok(b - self.bridge_drop_v),
            _ => Err(GateReason::NoBattery),
        }
    }

    fn count_gated(&mut self, reason: GateReason) {
        let s = &mut self.stats;
        match reason {
            GateReason::LinkDown => {}
            GateReason::PolarityMismatch => s.gated_polarity += 1,
            GateReason::NoSafetyState | GateReason::StaleSafety | GateReason::NotArmed => {
                s.gated_not_armed += 1
            }
            GateReason::NoBattery => s.gated_no_battery += 1,
            GateReason::NoCommand | GateReason::StaleCommand => s.gated_stale_command += 1,
            GateReason::InvalidCommand => s.gated_invalid_command += 1,
        }
    }

    fn set_state(&mut self, state: MotorState, now_ns: u64) {
        if state == self.state {
            return;
        }
        match state {
            MotorState::Driving if self.gated_logged => {
                tracing::info!("motor: gate open, driving")
            }
            MotorState::Driving => {}
            MotorState::Gated(reason) => {
                if self.state == MotorState::Driving {
                    self.stats.drive_interruptions += 1;
                }
                // The same reason again soon after: counted, logged with the next line.
                let repeat = self.logged.is_some_and(|(r, t)| {
                    r == reason && now_ns.saturating_sub(t) < STATE_LOG_INTERVAL_NS
                });
                self.gated_logged = !repeat;
                if repeat {
                    self.stats.state_logs_suppressed += 1;
                    self.suppressed_since_log += 1;
                } else {
                    tracing::warn!(
                        ?reason,
                        not_logged = self.suppressed_since_log,
                        interruptions = self.stats.drive_interruptions,
                        command_timeout_ms = self.command_timeout_ns() as f64 * 1e-6,
                        "motor: braking: {}",
                        reason.describe()
                    );
                    self.logged = Some((reason, now_ns));
                    self.suppressed_since_log = 0;
                }
            }
            MotorState::LinkDown => {
                self.gated_logged = true;
                tracing::info!("motor: link down")
            }
        }
        self.state = state;
    }

    fn send(&mut self, set: MotorSet, output: Output, now_ns: u64, out: &mut Outbox) {
        if !out.push(set) {
            self.stats.outbox_full += 1;
            return;
        }
        self.stats.motor_sets_sent += 1;
        if output == Output::GateBrake {
            self.stats.brakes_sent += 1;
        }
        self.last_output = Some((output, now_ns));
    }

    fn brake(&mut self, reason: GateReason, now_ns: u64, out: &mut Outbox) {
        self.applied_v = [0.0; MOTORS];
        self.modes = [BusMotorMode::Brake; MOTORS];
        self.send(wire_brake_all(), Output::GateBrake, now_ns, out);
        self.set_state(MotorState::Gated(reason), now_ns);
    }

    fn send_configuration(&mut self, out: &mut Outbox) {
        let ok = out.push(EncoderConfigure {
            period_ms: self.encoder_period_ms,
        }) & out.push(StatusConfigure {
            period_ms: self.status_period_ms,
        });
        if !ok {
            self.stats.outbox_full += 1;
        }
        self.reconfigure = !ok;
    }

    /// The link completed a handshake (also after an MCU reset): configure the encoder and
    /// status reports and brake all motors. Encoder history restarts (the next report is the
    /// new reference; published counts stay continuous).
    pub fn on_link_up(&mut self, now_ns: u64, out: &mut Outbox) {
        tracing::info!(
            encoder_period_ms = self.encoder_period_ms,
            status_period_ms = self.status_period_ms,
            "motor: configuring encoders and status, braking"
        );
        self.link_up = true;
        self.battery_v = None;
        self.measured_current_a = None;
        self.last_raw = [None; MOTORS];
        for e in &mut self.estimators {
            e.reset();
        }
        self.speed_rad_s = [0.0; MOTORS];
        self.send_configuration(out);
        let reason = self.gate(now_ns).err().unwrap_or(GateReason::NoCommand);
        self.brake(reason, now_ns, out);
    }

    /// The link went down: nothing is sent until the next link up; the battery reading is
    /// forgotten (a fresh `Status` is needed before driving again).
    pub fn on_link_down(&mut self) {
        self.link_up = false;
        self.battery_v = None;
        self.measured_current_a = None;
        self.last_output = None;
        self.applied_v = [0.0; MOTORS];
        self.set_state(MotorState::LinkDown, 0);
    }

    /// Timers: brakes at once when a drive's command or safety state went stale, and repeats
    /// the brake every `brake_repeat_ms` while gated. Never re-sends a drive.
    pub fn poll(&mut self, now_ns: u64, out: &mut Outbox) {
        if !self.link_up {
            return;
        }
        if self.reconfigure {
            self.send_configuration(out);
        }
        let Err(reason) = self.gate(now_ns) else {
            return;
        };
        match self.last_output {
            Some((Output::Command, _)) => {
                self.stats.drive_cut_offs += 1;
                self.count_gated(reason);
                self.brake(reason, now_ns, out);
            }
            Some((Output::GateBrake, t)) if now_ns.saturating_sub(t) < self.brake_repeat_ns => {
                self.set_state(MotorState::Gated(reason), now_ns);
            }
            _ => self.brake(reason, now_ns, out),
        }
    }

    /// The MCU rejected one of this driver's messages: a rejected configuration is re-sent, a
    /// rejected brake is repeated on the next poll; a rejected drive is not repeated.
    pub fn on_nack(&mut self, nack: &Nack, now_ns: u64, out: &mut Outbox) {
        let Some(ty) = MessageType::from_code(nack.ref_type) else {
            return;
        };
        match ty {
            MessageType::EncoderConfigure | MessageType::StatusConfigure => {
                self.stats.nacks += 1;
                tracing::warn!(?ty, code = ?nack.code, "motor: MCU rejected configuration, re-sending");
                self.reconfigure = true;
            }
            MessageType::MotorSet => {
                self.stats.nacks += 1;
                // Whatever it was, the MCU did not apply it: make the next poll brake now.
                self.last_output = None;
                self.poll(now_ns, out);
            }
            _ => {}
        }
    }

    /// A motor command from the controller (`pipebot/motor/cmd`). With the gate open it is
    /// converted and sent once; otherwise the driver brakes.
    pub fn on_command(&mut self, cmd: &BusMotorCommand, now_ns: u64, out: &mut Outbox) {
        self.stats.commands_received += 1;
        // Only a command fresh by the timeout in force counts: one already stale does not
        // stretch the timeout that refuses it (the peak grows by what was accepted).
        if now_ns.abs_diff(cmd.header.stamp_ns) <= self.command_timeout_ns() {
            self.note_latency(cmd.header.stamp_ns, now_ns);
        }
        self.command = Some(*cmd);
        if !self.link_up {
            return;
        }
        let supply = match self.gate(now_ns).and_then(|()| self.supply_v()) {
            Ok(s) => s,
            Err(reason) => {
                self.count_gated(reason);
                self.brake(reason, now_ns, out);
                return;
            }
        };
        let Some((set, applied, modes)) = self.convert(cmd, supply) else {
            self.count_gated(GateReason::InvalidCommand);
            self.brake(GateReason::InvalidCommand, now_ns, out);
            return;
        };
        self.applied_v = applied;
        self.modes = modes;
        self.stats.commands_applied += 1;
        self.send(set, Output::Command, now_ns, out);
        self.set_state(MotorState::Driving, now_ns);
    }

    /// Wire outputs, applied voltages (V, robot sense) and modes for a command; `None` if the
    /// command is invalid.
    fn convert(
        &self,
        cmd: &BusMotorCommand,
        supply_v: f64,
    ) -> Option<(MotorSet, [f32; MOTORS], [BusMotorMode; MOTORS])> {
        let mut set = wire_brake_all();
        let mut applied = [0.0f32; MOTORS];
        let mut modes = [BusMotorMode::Brake; MOTORS];
        for i in 0..MOTORS {
            let mode = cmd.modes[i].get()?;
            modes[i] = mode;
            set.motors[i] = match mode {
                BusMotorMode::Drive => {
                    let v = f64::from(cmd.volts[i]);
                    if !v.is_finite() {
                        return None;
                    }
                    let duty = (v / supply_v).clamp(-self.max_duty, self.max_duty);
                    applied[i] = (duty * supply_v) as f32;
                    let raw = (duty * f64::from(MOTOR_DUTY_FULL_SCALE)).round() as i16;
                    MotorCommand {
                        mode: MotorMode::Drive,
                        duty: raw * i16::from(self.polarity[i]),
                    }
                }
                BusMotorMode::Brake => MotorCommand::BRAKE,
                BusMotorMode::Coast => MotorCommand::COAST,
            };
        }
        Some((set, applied, modes))
    }

    /// A safety state from the watchdog (`pipebot/safety`). Takes effect at the next
    /// [`poll`](Self::poll) (brake) or command (drive).
    pub fn on_safety(&mut self, safety: &SafetyState, _now_ns: u64) {
        self.safety = Some(Safety {
            armed: safety.armed == 1,
            mode: safety.mode.get(),
            stamp_ns: safety.header.stamp_ns,
        });
    }

    /// A `Status` report: battery voltage, measured currents, faults.
    pub fn on_status(&mut self, status: &Status) {
        self.stats.status_reports += 1;
        self.battery_v = Some(f64::from(status.battery_mv) / 1000.0);
        self.measured_current_a = status
            .motor_current_ma
            .map(|c| c.map(|ma| f64::from(ma) / 1000.0));
        if self.current_sense && self.measured_current_a.is_none() {
            if self.stats.current_sense_missing == 0 {
                tracing::warn!(
                    "motor: current_sense is configured but the MCU sends no currents; \
                     estimating from the motor model"
                );
            }
            self.stats.current_sense_missing += 1;
        }
        let was = self.faults.contains(Faults::MOTOR_TIMEOUT);
        let now = status.faults.contains(Faults::MOTOR_TIMEOUT);
        if now && !was {
            self.stats.mcu_motor_timeouts += 1;
            tracing::warn!("motor: MCU braked by its own motor timeout");
        }
        self.faults = status.faults;
    }

    /// An encoder report: cumulative counts (`encoder_polarity` applied, positive = forward; continuous
    /// across MCU resets), wheel angles and speeds, with the driver's current outputs, the
    /// battery voltage (NaN before the first `Status`) and currents. `frame_time_us` is the
    /// frame header's MCU time (counts latched).
    pub fn on_encoder_counts(
        &mut self,
        report: &EncoderCounts,
        frame_time_us: u32,
        time: &dyn TimeBase,
    ) -> WheelState {
        self.stats.encoder_reports += 1;
        let mut ws = WheelState::default();
        ws.header.stamp_ns = time.host_ns(frame_time_us);
        for i in 0..MOTORS {
            let raw = report.counts[i];
            let p = i64::from(self.encoder_polarity[i]);
            if let Some(last) = self.last_raw[i] {
                self.counts[i] =
                    self.counts[i].saturating_add(i64::from(raw.wrapping_sub(last)) * p);
            }
            self.last_raw[i] = Some(raw);
            let edge = report.last_edge_us[i];
            let cps = self.estimators[i].update(self.counts[i], edge, frame_time_us);
            self.speed_rad_s[i] = cps * self.rad_per_count;

            // Truncation intended: the published i32 counts wrap like the MCU's.
            ws.counts[i] = self.counts[i] as i32;
            ws.last_edge_ns[i] = if edge == 0 { 0 } else { time.host_ns(edge) };
            ws.angle_rad[i] = self.counts[i] as f64 * self.rad_per_count;
            ws.speed_rad_s[i] = self.speed_rad_s[i] as f32;
            ws.applied_v[i] = self.applied_v[i];
            ws.modes[i] = MotorModeCode::from(self.modes[i]);
        }
        ws.battery_v = self.battery_v.map_or(f32::NAN, |b| b as f32);
        match self.measured_current_a {
            Some(c) if self.current_sense => {
                ws.current_measured = 1;
                for ((current, &measured), &v) in
                    ws.current_a.iter_mut().zip(&c).zip(&self.applied_v)
                {
                    // The sense resistor gives a magnitude; its direction is the drive's.
                    let sign = if v < 0.0 { -1.0 } else { 1.0 };
                    *current = (sign * measured) as f32;
                }
            }
            _ => {
                for i in 0..MOTORS {
                    ws.current_a[i] = self.estimated_current_a(i) as f32;
                }
            }
        }
        ws.gated = u8::from(matches!(self.last_output, Some((Output::GateBrake, _))));
        // Wrapping like the message's counter.
        ws.gate_interruptions = self.stats.drive_interruptions as u32;
        ws
    }

    /// Motor current of motor `i` from the model, A: drive `(V − k_e·G·ω)/R`, brake (terminals
    /// shorted) `−k_e·G·ω/R`, coast 0.
    fn estimated_current_a(&self, i: usize) -> f64 {
        let motor_speed = self.speed_rad_s[i] * self.gear_ratio;
        match self.modes[i] {
            BusMotorMode::Drive => self
                .model
                .current_a(f64::from(self.applied_v[i]), motor_speed),
            BusMotorMode::Brake => self.model.current_a(0.0, motor_speed),
            BusMotorMode::Coast => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_msgs::{Header, PhaseCode};
    use pipebot_wire::{FixedOffset, Message};

    const MS: u64 = 1_000_000;
    const TB: FixedOffset = FixedOffset { host_ns_at_zero: 0 };

    fn cfg() -> MotorConfig {
        MotorConfig::default()
    }

    fn driver(motor: MotorConfig) -> MotorDriver {
        MotorDriver::new(
            &motor,
            &RobotConfig::default(),
            &MotorDriverConfig::default(),
        )
    }

    fn cmd(volts: [f32; 3], stamp_ns: u64) -> BusMotorCommand {
        BusMotorCommand {
            header: Header {
                stamp_ns,
                ..Header::default()
            },
            volts,
            modes: [MotorModeCode::from(BusMotorMode::Drive); 3],
            phase: PhaseCode::default(),
        }
    }

    fn safety(armed: bool, mode: SafetyMode, stamp_ns: u64) -> SafetyState {
        SafetyState {
            header: Header {
                stamp_ns,
                ..Header::default()
            },
            armed: u8::from(armed),
            mode: mode.into(),
            ..SafetyState::default()
        }
    }

    fn status(battery_mv: u16) -> Status {
        Status {
            battery_mv,
            motor_current_ma: None,
            faults: Faults::empty(),
            rx_frame_errors: 0,
            tx_frames_dropped: 0,
        }
    }

    fn motor_sets(out: &mut Outbox) -> Vec<MotorSet> {
        out.drain()
            .filter_map(|m| match m {
                Message::MotorSet(s) => Some(s),
                _ => None,
            })
            .collect()
    }

    fn is_brake(s: &MotorSet) -> bool {
        s.motors == [MotorCommand::BRAKE; 3]
    }

    /// A driver with link up, a 14 V battery (12 V after the 2 V drop) and a fresh armed
    /// safety state at t = 0.
    fn ready(motor: MotorConfig) -> (MotorDriver, Outbox) {
        let mut d = driver(motor);
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        d.on_status(&status(14_000));
        d.on_safety(&safety(true, SafetyMode::Normal, 0), 0);
        out.drain().count();
        (d, out)
    }

    #[test]
    fn model_reproduces_the_papers_operating_point() {
        let m = MotorModel::default();
        let r = RobotConfig::default();
        // 0.5 m/s on a 5 cm wheel = 10 rad/s at the wheel, 340 rad/s at the motor.
        let wheel = 0.5 / r.wheel_radius_m;
        let i = m.current_a(12.0, wheel * r.gear_ratio);
        assert!((i - 0.47).abs() < 0.01, "current {i} A");
        let torque = m.wheel_torque_nm(i, r.gear_ratio);
        assert!((torque - 0.44).abs() < 0.01, "wheel torque {torque} N·m");
        let force = torque / r.wheel_radius_m;
        assert!((force - 8.7).abs() < 0.1, "traction {force} N");
        // Stall current within the L298N's rating, plausible no-load speed.
        assert!((m.current_a(12.0, 0.0) - 2.05).abs() < 0.01);
    }

    #[test]
    fn link_up_configures_and_brakes() {
        let mut d = driver(cfg());
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        let msgs: Vec<Message> = out.drain().collect();
        assert_eq!(
            msgs,
            vec![
                Message::EncoderConfigure(EncoderConfigure { period_ms: 5 }),
                Message::StatusConfigure(StatusConfigure { period_ms: 100 }),
                Message::MotorSet(wire_brake_all()),
            ]
        );
        assert_eq!(d.state(), MotorState::Gated(GateReason::NoSafetyState));
        assert_eq!(d.stats().brakes_sent, 1);
    }

    #[test]
    fn duty_conversion_sign_and_polarity() {
        let (mut d, mut out) = ready(MotorConfig {
            polarity: [1, -1, 1],
            ..cfg()
        });
        // 12 V supply: +6 V = 50 %, −3 V = −25 %, +12 V = 100 %.
        d.on_command(&cmd([6.0, 6.0, -3.0], 0), 0, &mut out);
        let s = motor_sets(&mut out);
        assert_eq!(s.len(), 1);
        assert_eq!(
            s[0].motors,
            [
                MotorCommand {
                    mode: MotorMode::Drive,
                    duty: 16_384
                },
                MotorCommand {
                    mode: MotorMode::Drive,
                    duty: -16_384
                },
                MotorCommand {
                    mode: MotorMode::Drive,
                    duty: -8_192
                },
            ]
        );
        assert_eq!(d.state(), MotorState::Driving);
        assert_eq!(d.stats().commands_applied, 1);

        // Applied voltages are reported in the robot's forward sense, polarity undone.
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert_eq!(ws.applied_v, [6.0, 6.0, -3.0]);
        assert_eq!(ws.gated, 0);
        assert_eq!(ws.battery_v, 14.0);
        assert_eq!(ws.modes, [MotorModeCode::from(BusMotorMode::Drive); 3]);
    }

    trait TestDefault {
        fn default_for_test() -> Self;
    }
    impl TestDefault for EncoderCounts {
        fn default_for_test() -> Self {
            EncoderCounts {
                counts: [0; 3],
                last_edge_us: [0; 3],
            }
        }
    }

    #[test]
    fn duty_uses_the_measured_battery_and_clamps() {
        let (mut d, mut out) = ready(MotorConfig {
            max_duty: 0.8,
            ..cfg()
        });
        d.on_status(&status(8_000)); // 6 V after the drop
        d.on_command(&cmd([3.0, 20.0, -20.0], 0), 0, &mut out);
        let s = motor_sets(&mut out);
        assert_eq!(s[0].motors[0].duty, 16_384, "3 V of 6 V");
        assert_eq!(s[0].motors[1].duty, 26_214, "clamped to +0.8");
        assert_eq!(s[0].motors[2].duty, -26_214, "clamped to −0.8");
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert!((ws.applied_v[1] - 4.8).abs() < 1e-6);
        assert!((ws.applied_v[2] + 4.8).abs() < 1e-6);
    }

    #[test]
    fn command_modes_follow_the_l298n_table() {
        let (mut d, mut out) = ready(cfg());
        let mut c = cmd([5.0, 5.0, 5.0], 0);
        c.modes = [
            BusMotorMode::Drive.into(),
            BusMotorMode::Brake.into(),
            BusMotorMode::Coast.into(),
        ];
        d.on_command(&c, 0, &mut out);
        let s = motor_sets(&mut out);
        assert_eq!(s[0].motors[0].mode, MotorMode::Drive);
        assert_eq!(s[0].motors[1], MotorCommand::BRAKE);
        assert_eq!(s[0].motors[2], MotorCommand::COAST);

        // Unknown mode or non-finite voltage: brake everything.
        c.modes[2] = MotorModeCode(77);
        d.on_command(&c, 0, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        d.on_command(&cmd([f32::NAN, 0.0, 0.0], 0), 0, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        assert_eq!(d.stats().gated_invalid_command, 2);
    }

    #[test]
    fn no_battery_reading_brakes() {
        let mut d = driver(cfg());
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        d.on_safety(&safety(true, SafetyMode::Normal, 0), 0);
        out.drain().count();
        d.on_command(&cmd([6.0; 3], 0), 0, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        assert_eq!(d.state(), MotorState::Gated(GateReason::NoBattery));
        assert_eq!(d.stats().gated_no_battery, 1);
        // After a link down/up the old reading no longer counts.
        d.on_status(&status(12_000));
        d.on_link_down();
        d.on_link_up(MS, &mut out);
        out.drain().count();
        d.on_command(&cmd([6.0; 3], MS), MS, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
    }

    #[test]
    fn stale_or_disarmed_safety_brakes() {
        let (mut d, mut out) = ready(cfg()); // safety stamped at 0, timeout 100 ms
        d.on_command(&cmd([6.0; 3], 100 * MS), 100 * MS, &mut out);
        assert!(!is_brake(&motor_sets(&mut out)[0]), "fresh at 100 ms");
        d.on_command(&cmd([6.0; 3], 101 * MS), 101 * MS, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]), "stale after 100 ms");
        assert_eq!(d.state(), MotorState::Gated(GateReason::StaleSafety));

        for (armed, mode) in [
            (false, SafetyMode::Normal),
            (true, SafetyMode::SafeStop),
            (true, SafetyMode::Fault),
            (true, SafetyMode::Starting),
        ] {
            d.on_safety(&safety(armed, mode, 200 * MS), 200 * MS);
            d.on_command(&cmd([6.0; 3], 200 * MS), 200 * MS, &mut out);
            assert!(is_brake(&motor_sets(&mut out)[0]), "{armed} {mode:?}");
            assert_eq!(d.state(), MotorState::Gated(GateReason::NotArmed));
        }
        d.on_safety(&safety(true, SafetyMode::Recovering, 200 * MS), 200 * MS);
        d.on_command(&cmd([6.0; 3], 200 * MS), 200 * MS, &mut out);
        assert!(!is_brake(&motor_sets(&mut out)[0]), "recovering is armed");
    }

    #[test]
    fn safety_going_stale_while_driving_brakes_in_poll() {
        let (mut d, mut out) = ready(cfg());
        let mut t = 0;
        // Commands every 5 ms keep it driving while the safety state is fresh.
        while t <= 100 * MS {
            d.on_command(&cmd([6.0; 3], t), t, &mut out);
            d.poll(t, &mut out);
            assert!(motor_sets(&mut out).iter().all(|s| !is_brake(s)), "{t}");
            t += 5 * MS;
        }
        // 101 ms: the safety state is stale: poll brakes at once, before any new command.
        d.poll(101 * MS, &mut out);
        let s = motor_sets(&mut out);
        assert_eq!(s.len(), 1);
        assert!(is_brake(&s[0]));
        assert_eq!(d.stats().drive_cut_offs, 1);
        assert_eq!(d.stats().gated_not_armed, 1);
    }

    /// Commands every 5 ms computed in another process and handed to the driver `late` ms
    /// after their stamp (the driver thread picks them up at its next wake-up), polled every
    /// millisecond, from `from_ms` for `n` commands; returns the drive interruptions counted.
    fn cross_process_stream(
        d: &mut MotorDriver,
        out: &mut Outbox,
        from_ms: u64,
        n: u64,
        late: impl Fn(u64) -> u64,
    ) -> u64 {
        let before = d.stats().drive_interruptions;
        let mut arrivals: Vec<(u64, u64)> = (0..n)
            .map(|k| {
                let stamp = from_ms + 5 * k;
                (stamp + late(k), stamp)
            })
            .collect();
        arrivals.sort_unstable();
        let end = arrivals.last().map_or(from_ms, |a| a.0);
        let mut next = 0;
        for ms in from_ms..=end {
            // The safety state stays fresh (the watchdog's own rate).
            d.on_safety(&safety(true, SafetyMode::Normal, ms * MS), ms * MS);
            while next < arrivals.len() && arrivals[next].0 == ms {
                d.on_command(&cmd([6.0; 3], arrivals[next].1 * MS), ms * MS, out);
                next += 1;
            }
            d.poll(ms * MS, out);
            out.drain().count();
        }
        d.stats().drive_interruptions - before
    }

    #[test]
    fn a_controller_in_another_process_late_by_its_scheduling_does_not_flap_the_gate() {
        let (mut d, mut out) = ready(cfg());
        // Picked up 5–7 ms after the stamp, now and then 9 ms: the command held between two
        // arrivals is then up to 9 + 5 = 14 ms old, past the configured 10 ms. Judged by the
        // configured timeout alone this braked and released the motors every few commands.
        let late = |k: u64| if k.is_multiple_of(37) { 9 } else { 5 + k % 3 };
        let mut fixed = MotorDriver::new(
            &cfg(),
            &RobotConfig::default(),
            &MotorDriverConfig {
                latency_allowance: 0.0,
                ..MotorDriverConfig::default()
            },
        );
        fixed.on_link_up(0, &mut out);
        fixed.on_status(&status(14_000));
        let flaps = cross_process_stream(&mut fixed, &mut out, 0, 4_000, late);
        assert!(
            flaps > 50,
            "the configured timeout alone: {flaps} interruptions"
        );
        let toggles = cross_process_stream(&mut d, &mut out, 0, 4_000, late);
        assert_eq!(toggles, 0, "drive interrupted {toggles} times");
        assert_eq!(d.state(), MotorState::Driving);
        assert_eq!(d.stats().command_latency_max_ns, 9 * MS);
        // The timeout in force: the configured 10 ms plus the peak latency.
        assert_eq!(d.command_timeout_ns(), 19 * MS);

        // The controller falls silent: the drive is cut off within the timeout in force,
        // and never later than (1 + allowance) command timeouts.
        let last = 5 * 3_999;
        let mut braked_at = None;
        for ms in last + 7..last + 100 {
            d.on_safety(&safety(true, SafetyMode::Normal, ms * MS), ms * MS);
            d.poll(ms * MS, &mut out);
            if braked_at.is_none() && motor_sets(&mut out).iter().any(is_brake) {
                braked_at = Some(ms - last);
            }
        }
        assert_eq!(braked_at, Some(20), "ms after the last command's stamp");
        assert_eq!(d.stats().drive_interruptions, 1);
    }

    #[test]
    fn the_latency_allowance_is_capped_and_a_stale_command_does_not_stretch_it() {
        let (mut d, mut out) = ready(cfg());
        // Commands always 9 ms late: accepted (≤ 10 ms), the timeout grows to 19 ms; then
        // 18 ms late: accepted under 19 ms, it would grow to 28 ms but the cap is 2 × 10 ms.
        cross_process_stream(&mut d, &mut out, 0, 100, |_| 9);
        assert_eq!(d.command_timeout_ns(), 19 * MS);
        cross_process_stream(&mut d, &mut out, 600, 100, |_| 18);
        assert_eq!(d.command_timeout_ns(), 28 * MS);
        cross_process_stream(&mut d, &mut out, 1_200, 100, |_| 25);
        assert_eq!(d.command_timeout_ns(), 30 * MS, "capped at (1 + 2) × 10 ms");
        // 35 ms late: stale by the 30 ms in force, refused, and the peak stays.
        d.on_command(&cmd([6.0; 3], 2_000 * MS), 2_035 * MS, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        assert_eq!(d.stats().command_latency_max_ns, 25 * MS);

        // The peak is held for 10–20 s, then the timeout returns to the configured one.
        let mut fresh = ready(cfg()).0;
        cross_process_stream(&mut fresh, &mut out, 0, 10, |_| 8);
        assert_eq!(fresh.command_timeout_ns(), 18 * MS);
        cross_process_stream(&mut fresh, &mut out, 12_000, 10, |_| 0);
        assert_eq!(
            fresh.command_timeout_ns(),
            18 * MS,
            "held over the previous window"
        );
        cross_process_stream(&mut fresh, &mut out, 24_000, 10, |_| 0);
        assert_eq!(fresh.command_timeout_ns(), 10 * MS);
    }

    #[test]
    fn a_flapping_gate_is_counted_and_logged_at_most_every_ten_seconds() {
        let (mut d, mut out) = ready(cfg());
        // A controller that is silent 30 ms after every command: each drive is cut off.
        for k in 0..100u64 {
            let t = k * 40;
            d.on_safety(&safety(true, SafetyMode::Normal, t * MS), t * MS);
            d.on_command(&cmd([6.0; 3], t * MS), t * MS, &mut out);
            d.poll((t + 35) * MS, &mut out);
        }
        assert_eq!(d.stats().drive_interruptions, 100);
        // Every wheel report carries the count: a recording shows flaps that fall between two
        // reports.
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert_eq!(ws.gate_interruptions, 100);
        // 4 s: the first closing for a stale command is logged, the 99 after it within 10 s
        // are not.
        assert_eq!(d.stats().state_logs_suppressed, 99);
        // Ten seconds later the same reason is logged again.
        d.on_safety(&safety(true, SafetyMode::Normal, 14_000 * MS), 14_000 * MS);
        d.on_command(&cmd([6.0; 3], 14_000 * MS), 14_000 * MS, &mut out);
        d.poll(14_035 * MS, &mut out);
        assert_eq!(d.stats().drive_interruptions, 101);
        assert_eq!(d.stats().state_logs_suppressed, 99);
        // A different reason is logged at once.
        d.on_command(&cmd([6.0; 3], 14_040 * MS), 14_040 * MS, &mut out);
        d.on_safety(
            &safety(false, SafetyMode::SafeStop, 14_041 * MS),
            14_041 * MS,
        );
        d.poll(14_041 * MS, &mut out);
        assert_eq!(d.state(), MotorState::Gated(GateReason::NotArmed));
        assert_eq!(d.stats().state_logs_suppressed, 99);
    }

    #[test]
    fn stale_command_brakes_within_the_timeout_and_never_repeats_the_drive() {
        let (mut d, mut out) = ready(MotorConfig {
            arm_without_watchdog: true,
            ..cfg()
        });
        d.on_command(&cmd([6.0; 3], 0), 0, &mut out);
        let s = motor_sets(&mut out);
        assert!(!is_brake(&s[0]));
        let mut first_brake = None;
        let mut brakes = Vec::new();
        for ms in 1..=1_000u64 {
            d.poll(ms * MS, &mut out);
            for s in motor_sets(&mut out) {
                assert!(is_brake(&s), "a drive was re-sent at {ms} ms");
                first_brake.get_or_insert(ms);
                brakes.push(ms);
            }
        }
        // command_timeout_ms = 10: fresh up to 10 ms, braked at the first poll after.
        assert_eq!(first_brake, Some(11));
        // Then every 100 ms.
        assert_eq!(&brakes[..4], &[11, 111, 211, 311]);
        assert_eq!(d.state(), MotorState::Gated(GateReason::StaleCommand));
        assert_eq!(d.stats().drive_cut_offs, 1);

        // A command that is already stale when it arrives is not applied.
        d.on_command(&cmd([6.0; 3], 500 * MS), 511 * MS, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        // Nor one stamped in the future beyond the timeout.
        d.on_command(&cmd([6.0; 3], 600 * MS), 511 * MS, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
    }

    #[test]
    fn arm_without_watchdog() {
        let mut d = driver(MotorConfig {
            arm_without_watchdog: true,
            ..cfg()
        });
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        d.on_status(&status(14_000));
        out.drain().count();
        // No safety state at all: drives.
        d.on_command(&cmd([6.0; 3], 0), 0, &mut out);
        assert!(!is_brake(&motor_sets(&mut out)[0]));
        // A fresh "disarmed" still wins.
        d.on_safety(&safety(false, SafetyMode::SafeStop, MS), MS);
        d.on_command(&cmd([6.0; 3], MS), MS, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        // Once that state is stale the bench mode drives again.
        d.on_command(&cmd([6.0; 3], 200 * MS), 200 * MS, &mut out);
        assert!(!is_brake(&motor_sets(&mut out)[0]));

        // Without the option the same sequence never drives.
        let mut d = driver(cfg());
        d.on_link_up(0, &mut out);
        d.on_status(&status(14_000));
        out.drain().count();
        d.on_command(&cmd([6.0; 3], 0), 0, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        assert_eq!(d.state(), MotorState::Gated(GateReason::NoSafetyState));
    }

    #[test]
    fn brakes_every_100_ms_while_gated() {
        let mut d = driver(cfg());
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        let mut times = vec![];
        for s in motor_sets(&mut out) {
            assert!(is_brake(&s));
            times.push(0);
        }
        for ms in 1..=1_000u64 {
            d.poll(ms * MS, &mut out);
            for s in motor_sets(&mut out) {
                assert!(is_brake(&s));
                times.push(ms);
            }
        }
        let expected: Vec<u64> = (0..=10).map(|k| k * 100).collect();
        assert_eq!(times, expected);
        // No gap ever approaches the MCU's 250 ms timeout.
        assert!(times.windows(2).all(|w| w[1] - w[0] <= 100));
        assert_eq!(d.stats().brakes_sent, 11);

        // Link down: silence.
        d.on_link_down();
        d.poll(5_000 * MS, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn polarity_mismatch_refuses_to_arm() {
        let (mut d, mut out) = ready(cfg());
        d.set_known_polarity_mismatch(true);
        d.on_command(&cmd([6.0; 3], 0), 0, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        assert_eq!(d.state(), MotorState::Gated(GateReason::PolarityMismatch));
        assert_eq!(d.stats().gated_polarity, 1);
        d.set_known_polarity_mismatch(false);
        d.on_command(&cmd([6.0; 3], 0), 0, &mut out);
        assert!(!is_brake(&motor_sets(&mut out)[0]));
    }

    #[test]
    fn nacked_brake_is_repeated_at_once() {
        let mut d = driver(cfg());
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        out.drain().count();
        let nack = Nack {
            ref_type: MessageType::MotorSet.code(),
            ref_seq: 2,
            code: pipebot_wire::NackCode::BadCrc,
            detail: 0,
        };
        d.on_nack(&nack, MS, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        let nack = Nack {
            ref_type: MessageType::StatusConfigure.code(),
            ..nack
        };
        d.on_nack(&nack, 2 * MS, &mut out);
        d.poll(3 * MS, &mut out);
        let msgs: Vec<Message> = out.drain().collect();
        assert!(msgs.contains(&Message::StatusConfigure(StatusConfigure {
            period_ms: 100
        })));
    }

    #[test]
    fn status_battery_currents_and_faults() {
        let mut d = driver(MotorConfig {
            current_sense: true,
            ..cfg()
        });
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        d.on_status(&Status {
            battery_mv: 11_870,
            motor_current_ma: Some([470, 0, 1_200]),
            faults: Faults::MOTOR_TIMEOUT,
            rx_frame_errors: 0,
            tx_frames_dropped: 0,
        });
        assert_eq!(d.battery_v(), Some(11.87));
        assert_eq!(d.stats().mcu_motor_timeouts, 1);
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert_eq!(ws.current_measured, 1);
        assert_eq!(ws.current_a, [0.47, 0.0, 1.2]);
        assert!((ws.battery_v - 11.87).abs() < 1e-6);
        assert_eq!(ws.gated, 1);
        // The fault stays set: not counted again; a new rising edge is.
        d.on_status(&status(11_870).with_faults(Faults::MOTOR_TIMEOUT));
        d.on_status(&status(11_870));
        d.on_status(&status(11_870).with_faults(Faults::MOTOR_TIMEOUT));
        assert_eq!(d.stats().mcu_motor_timeouts, 2);
        // current_sense configured but no currents: estimate, counted.
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert_eq!(ws.current_measured, 0);
        assert_eq!(d.stats().current_sense_missing, 3);
    }

    trait WithFaults {
        fn with_faults(self, f: Faults) -> Self;
    }
    impl WithFaults for Status {
        fn with_faults(mut self, f: Faults) -> Self {
            self.faults = f;
            self
        }
    }

    #[test]
    fn battery_nan_before_status() {
        let mut d = driver(cfg());
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert!(ws.battery_v.is_nan());
    }

    #[test]
    fn estimated_current_from_the_model() {
        let (mut d, mut out) = ready(cfg());
        let rpc = d.rad_per_count();
        // Wheel turning at 10 rad/s: counts per second = 10 / rad_per_count.
        let cps = 10.0 / rpc;
        let report = |d: &mut MotorDriver, t_us: u32| {
            let n = (cps * f64::from(t_us) * 1e-6).floor();
            let edge = (n / cps * 1e6).round() as u32;
            d.on_encoder_counts(
                &EncoderCounts {
                    counts: [n as i32; 3],
                    last_edge_us: [edge.max(1); 3],
                },
                t_us,
                &TB,
            )
        };
        d.on_command(&cmd([12.0, 0.0, 12.0], 0), 0, &mut out);
        report(&mut d, 1_000_000);
        report(&mut d, 1_005_000);
        let ws = report(&mut d, 1_010_000);
        assert!(
            (ws.speed_rad_s[0] - 10.0).abs() < 0.05,
            "{:?}",
            ws.speed_rad_s
        );
        assert_eq!(ws.current_measured, 0);
        assert!((ws.current_a[0] - 0.47).abs() < 0.01, "{:?}", ws.current_a);
        // 0 V drive against 10 rad/s: back-EMF drives current backwards.
        assert!(ws.current_a[1] < -1.0);
    }

    /// Simulates a wheel at a constant speed: x4 edges at exact times, reports every 5 ms.
    struct Wheel {
        cps: f64,
        stop_at_us: Option<u64>,
    }

    impl Wheel {
        /// Count and last edge time at MCU time `t_us` (edges at k / cps, k ≥ 1).
        fn at(&self, t_us: u64) -> (i32, u32) {
            let t_moving = self.stop_at_us.map_or(t_us, |s| t_us.min(s));
            let n = (self.cps * t_moving as f64 * 1e-6).floor();
            if n < 1.0 {
                return (0, 0);
            }
            let edge = (n / self.cps * 1e6).round() as u64;
            (n as i32, edge as u32)
        }
    }

    fn run_wheel(wheel: &Wheel, polarity: i8, until_us: u64) -> Vec<(u64, f32)> {
        let mut d = driver(MotorConfig {
            encoder_polarity: [polarity, 1, 1],
            ..cfg()
        });
        let mut speeds = vec![];
        let mut t = 5_000u64;
        while t <= until_us {
            let (n, edge) = wheel.at(t);
            let ws = d.on_encoder_counts(
                &EncoderCounts {
                    counts: [n, 0, 0],
                    last_edge_us: [edge, 0, 0],
                },
                t as u32,
                &TB,
            );
            speeds.push((t, ws.speed_rad_s[0]));
            t += 5_000;
        }
        speeds
    }

    #[test]
    fn velocity_accurate_at_high_tick_rate() {
        let d = driver(cfg());
        let omega = 10.0; // rad/s at the wheel: ~2381 counts/s, ~12 per report
        let wheel = Wheel {
            cps: omega / d.rad_per_count(),
            stop_at_us: None,
        };
        for (t, w) in run_wheel(&wheel, 1, 2_000_000).into_iter().skip(2) {
            assert!((f64::from(w) - omega).abs() < 0.02 * omega, "{t}: {w}");
        }
    }

    #[test]
    fn velocity_accurate_at_low_tick_rate_and_decays_when_stopped() {
        let d = driver(cfg());
        let omega = 0.05; // rad/s: ~11.9 counts/s, one edge every ~84 ms, reports every 5 ms
        let cps = omega / d.rad_per_count();
        assert!(cps < 12.0);
        let wheel = Wheel {
            cps,
            stop_at_us: Some(3_000_000),
        };
        let speeds = run_wheel(&wheel, 1, 6_000_000);
        // Accurate within 2 % once two edges have been seen (edge 2 at ~168 ms).
        for &(t, w) in speeds
            .iter()
            .filter(|(t, _)| (200_000..3_000_000).contains(t))
        {
            assert!(
                (f64::from(w) - omega).abs() < 0.02 * omega,
                "{t} µs: {w} rad/s"
            );
        }
        // A naive counts-per-report-period estimate would read 0 most of the time and
        // ~12× the speed at every edge: the edge times matter.
        // After the stop: decays monotonically, then exactly 0.
        let after: Vec<f32> = speeds
            .iter()
            .filter(|(t, _)| *t >= 3_000_000)
            .map(|&(_, w)| w)
            .collect();
        assert!(after.windows(2).all(|w| w[1] <= w[0]));
        let (_, at_3_4) = speeds.iter().find(|(t, _)| *t == 3_400_000).unwrap();
        assert!(f64::from(*at_3_4) < 0.5 * omega, "{at_3_4}");
        assert_eq!(*after.last().unwrap(), 0.0);
    }

    #[test]
    fn velocity_decays_when_a_fast_wheel_stops() {
        let d = driver(cfg());
        let omega = 10.0;
        let wheel = Wheel {
            cps: omega / d.rad_per_count(),
            stop_at_us: Some(1_000_000),
        };
        let speeds = run_wheel(&wheel, 1, 2_000_000);
        let (_, w) = speeds.iter().find(|(t, _)| *t == 1_020_000).unwrap();
        // 20 ms after the last edge: at most 1 count / 20 ms = 50 counts/s.
        assert!(f64::from(*w) <= 50.0 * d.rad_per_count() + 1e-6, "{w}");
        assert_eq!(speeds.last().unwrap().1, 0.0);
    }

    #[test]
    fn encoder_polarity_flips_counts_angle_and_speed() {
        let d = driver(cfg());
        let omega = 10.0;
        let wheel = Wheel {
            cps: omega / d.rad_per_count(),
            stop_at_us: None,
        };
        let fwd = run_wheel(&wheel, 1, 100_000);
        let rev = run_wheel(&wheel, -1, 100_000);
        let (_, w_fwd) = fwd.last().unwrap();
        let (_, w_rev) = rev.last().unwrap();
        assert!(*w_fwd > 9.8);
        assert!((w_fwd + w_rev).abs() < 1e-6, "{w_fwd} {w_rev}");

        let mut d = driver(MotorConfig {
            encoder_polarity: [1, -1, 1],
            // The drive polarity must not touch the counts.
            polarity: [-1, -1, -1],
            ..cfg()
        });
        let ws = d.on_encoder_counts(
            &EncoderCounts {
                counts: [100, 100, 100],
                last_edge_us: [10; 3],
            },
            20,
            &TB,
        );
        assert_eq!(ws.counts, [0; 3], "the first report is the reference");
        let ws = d.on_encoder_counts(
            &EncoderCounts {
                counts: [1596, 1596, 1596],
                last_edge_us: [1000; 3],
            },
            1010,
            &TB,
        );
        // 1496 counts = one wheel revolution (4 · 11 · 34).
        assert_eq!(ws.counts, [1496, -1496, 1496]);
        assert!((ws.angle_rad[0] - TAU).abs() < 1e-9);
        assert!((ws.angle_rad[1] + TAU).abs() < 1e-9);
        assert_eq!(ws.last_edge_ns, [1_000_000; 3]);
        assert_eq!(ws.header.stamp_ns, 1_010_000);
    }

    #[test]
    fn counts_continue_across_wrap_and_mcu_reset() {
        let mut d = driver(cfg());
        let mut out = Outbox::new();
        let rep = |c: i32| EncoderCounts {
            counts: [c; 3],
            last_edge_us: [5; 3],
        };
        d.on_encoder_counts(&rep(i32::MAX - 10), 10, &TB);
        let ws = d.on_encoder_counts(&rep(i32::MIN + 9), 20, &TB);
        assert_eq!(ws.counts[0], 20);
        // MCU reset: counts restart at 0; the published counts do not jump.
        d.on_link_up(0, &mut out);
        d.on_encoder_counts(&rep(0), 10, &TB);
        let ws = d.on_encoder_counts(&rep(5), 20, &TB);
        assert_eq!(ws.counts[0], 25);
    }

    proptest::proptest! {
        #[test]
        fn duty_never_exceeds_max_and_keeps_the_sign(v in -100.0f32..100.0, mv in 3_000u16..30_000) {
            let (mut d, mut out) = ready(MotorConfig { max_duty: 0.9, ..cfg() });
            d.on_status(&status(mv));
            d.on_command(&cmd([v; 3], 0), 0, &mut out);
            let s = motor_sets(&mut out);
            let m = s[0].motors[0];
            proptest::prop_assert_eq!(m.mode, MotorMode::Drive);
            proptest::prop_assert!(i32::from(m.duty).abs() <= (0.9f64 * 32767.0).round() as i32);
            proptest::prop_assert!(f32::from(m.duty) * v >= 0.0);
        }
    }

    /// Cumulative counts at the ends of the i64 range (an MCU pushing its counters, 2³² reports
    /// of ±2³¹ counts): the difference saturates instead of overflowing.
    #[test]
    fn the_edge_speed_of_counts_at_the_i64_limits_does_not_overflow() {
        let mut e = EdgeSpeedEstimator::new(500_000);
        e.update(i64::MIN, 1_000, 1_000);
        let r = e.update(i64::MAX, 2_000, 2_000);
        assert!(r.is_finite() && r > 0.0, "{r}");
        let r = e.update(i64::MIN, 3_000, 3_000);
        assert!(r.is_finite() && r < 0.0, "{r}");
    }
}
