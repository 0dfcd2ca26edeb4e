//! Encoder and L298N motor driver of pipebot: wheel state for `pipebot/wheels`, voltage to
//! PWM duty, and the safety gate in front of the motors.
//!
//! A sans-IO state machine run on the serial link's real-time thread, like every pipebot device
//! driver: it never allocates, locks or logs on the per-report path (it counts instead,
//! [`MotorStats`]) and logs only when its state changes.
//!
//! The driver's state and its link events (link up and down, polls, nacks, commands) are
//! here; the gate's conditions and logging are in `gate`, the voltage-to-duty conversion in
//! `duty`, the wheel state from the MCU's reports in `wheels`, with [`EdgeSpeedEstimator`]
//! and [`MotorModel`] in modules of their own.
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
//! After the gate **interrupted a drive**, it opens again only once all of these have held for
//! [`MotorDriverConfig::resume_hold_ms`] (100 ms) without a break: every closed verdict in
//! that time starts the hold again ([`GateReason::Resuming`] while it runs). A stall of the
//! driver's process is followed by a catch-up in which the backlog's commands arrive too old
//! and fresh enough by turns, and the watchdog may judge the MCU silent for a poll; without the
//! hold the motors were braked and released at each turn (5 times in one 220 ms stall on a
//! loaded CI machine). The first arming, with no drive interrupted, is not held.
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
use pipebot_msgs::{MotorCommand as BusMotorCommand, MotorMode as BusMotorMode};
use pipebot_wire::{
    EncoderConfigure, Faults, MessageType, MotorSet, Nack, Outbox, StatusConfigure,
};

mod duty;
mod edge_speed;
mod gate;
mod model;
#[cfg(test)]
mod test_support;
mod wheels;

pub use edge_speed::EdgeSpeedEstimator;
pub use gate::{GateReason, LATENCY_WINDOW_NS, STATE_LOG_INTERVAL_NS};
pub use model::MotorModel;

use duty::wire_brake_all;
use gate::Safety;

/// Number of motors (one per arm).
pub const MOTORS: usize = 3;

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
    /// After the gate interrupted a drive, it opens again only once its conditions have held
    /// this long without a break, ms. Default 100.
    pub resume_hold_ms: f64,
}

impl Default for MotorDriverConfig {
    fn default() -> Self {
        Self {
            status_hz: 10.0,
            brake_repeat_ms: 100.0,
            min_supply_v: 1.0,
            stopped_after_ms: 500.0,
            latency_allowance: 2.0,
            resume_hold_ms: 100.0,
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
    /// Commands refused because the gate was waiting out its resume hold after an
    /// interrupted drive ([`MotorDriverConfig::resume_hold_ms`]).
    pub gated_resuming: u64,
}

/// Kind of the last `MotorSet` sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    /// Outputs computed from a fresh command with the gate open.
    Command,
    /// A full brake forced by the gate.
    GateBrake,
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
    resume_hold_ns: u64,
    /// After an interrupted drive: the gate stays closed until this host time, ns, pushed on
    /// by every closed verdict; `None` once driving again.
    hold_until_ns: Option<u64>,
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
            resume_hold_ns: ms_to_ns(driver.resume_hold_ms),
            hold_until_ns: None,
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
        self.extend_hold(reason, now_ns);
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
                self.extend_hold(reason, now_ns);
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
}

#[cfg(test)]
mod tests {

    use pipebot_wire::{EncoderConfigure, Message, MessageType, Nack, Outbox, StatusConfigure};

    use crate::test_support::*;
    use crate::*;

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
}
