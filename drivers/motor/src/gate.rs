//! The safety gate in front of the motors: the conditions every drive needs (a fresh
//! command, an armed and fresh safety state, a usable battery, no known wiring fault), the
//! command latency's peak hold that stretches the command timeout, and the counting and
//! rate-limited logging of the gate's state changes (see the crate docs, "Safety gate").

use pipebot_msgs::{SafetyMode, SafetyState};

use crate::{MotorDriver, MotorState};

/// A gate closing again for the reason last logged is logged at most this often, ns (10 s);
/// the line says how many closings were not logged in between.
pub const STATE_LOG_INTERVAL_NS: u64 = 10_000_000_000;

/// Length of one window of the command latency's peak hold, ns (10 s): the peak is that of
/// the current and the previous window.
pub const LATENCY_WINDOW_NS: u64 = 10_000_000_000;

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
    /// Every condition holds again after an interrupted drive, but for less than the resume
    /// hold (`MotorDriverConfig::resume_hold_ms`): a stall's catch-up, in which commands and
    /// safety states arrive late and early by turns, brakes the motors once, not at each turn.
    Resuming,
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
            Self::Resuming => "conditions met again after an interrupted drive: holding",
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct Safety {
    armed: bool,
    mode: Option<SafetyMode>,
    stamp_ns: u64,
}

impl MotorDriver {
    /// The command timeout in force, ns: `command_timeout_ms` plus the peak delivery latency
    /// of the commands over the last 10–20 s, capped by the latency allowance.
    pub fn command_timeout_ns(&self) -> u64 {
        let peak = self.latency_peak_ns[0].max(self.latency_peak_ns[1]);
        self.command_timeout_ns + peak.min(self.latency_allowance_ns)
    }

    /// Takes an accepted command's age on arrival into the latency's peak hold.
    pub(crate) fn note_latency(&mut self, stamp_ns: u64, now_ns: u64) {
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
            Some(_) if self.hold_until_ns.is_some_and(|t| now_ns < t) => Err(GateReason::Resuming),
            Some(_) => Ok(()),
        }
    }

    /// A closed verdict at `now_ns`: while a resume hold runs, it starts again from now (the
    /// hold's own verdict excepted).
    pub(crate) fn extend_hold(&mut self, reason: GateReason, now_ns: u64) {
        if reason != GateReason::Resuming && self.hold_until_ns.is_some() {
            self.hold_until_ns = Some(now_ns.saturating_add(self.resume_hold_ns));
        }
    }

    pub(crate) fn armed(&self, now_ns: u64) -> Result<(), GateReason> {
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
    pub(crate) fn supply_v(&self) -> Result<f64, GateReason> {
        match self.battery_v {
            Some(b) if b - self.bridge_drop_v >= self.min_supply_v => Ok(b - self.bridge_drop_v),
            _ => Err(GateReason::NoBattery),
        }
    }

    pub(crate) fn count_gated(&mut self, reason: GateReason) {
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
            GateReason::Resuming => s.gated_resuming += 1,
        }
    }

    pub(crate) fn set_state(&mut self, state: MotorState, now_ns: u64) {
        if state == self.state {
            return;
        }
        match state {
            MotorState::Driving if self.gated_logged => {
                self.hold_until_ns = None;
                tracing::info!("motor: gate open, driving")
            }
            MotorState::Driving => self.hold_until_ns = None,
            // The hold after a brake already logged: not a brake of its own.
            MotorState::Gated(GateReason::Resuming) => {}
            MotorState::Gated(reason) => {
                if self.state == MotorState::Driving {
                    self.stats.drive_interruptions += 1;
                    self.hold_until_ns = Some(now_ns.saturating_add(self.resume_hold_ns));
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

    /// A safety state from the watchdog (`pipebot/safety`). Takes effect at the next
    /// [`poll`](Self::poll) (brake) or command (drive).
    pub fn on_safety(&mut self, safety: &SafetyState, _now_ns: u64) {
        self.safety = Some(Safety {
            armed: safety.armed == 1,
            mode: safety.mode.get(),
            stamp_ns: safety.header.stamp_ns,
        });
    }
}

#[cfg(test)]
mod tests {
    use pipebot_config::{MotorConfig, RobotConfig};
    use pipebot_msgs::SafetyMode;
    use pipebot_wire::{EncoderCounts, Outbox};

    use crate::test_support::*;
    use crate::*;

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
                // The hold would hide the flapping this compares against.
                resume_hold_ms: 0.0,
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

    /// The catch-up after a 220 ms stall of the driver's process, as a recorded mission on a
    /// loaded CI machine had it: commands computed on the stall's backlog arrive 2–4 ms and
    /// 35–45 ms old by turns, with the safety state fresh, before the stream is steady again.
    /// Returns whether the driver drove after each step.
    fn stall_and_catch_up(d: &mut MotorDriver, out: &mut Outbox) -> Vec<bool> {
        let mut drove = Vec::new();
        let mut step = |d: &mut MotorDriver, ms: u64, age: Option<u64>| {
            d.on_safety(&safety(true, SafetyMode::Normal, ms * MS), ms * MS);
            if let Some(age) = age {
                d.on_command(&cmd([6.0; 3], (ms - age) * MS), ms * MS, out);
            }
            d.poll(ms * MS, out);
            out.drain().count();
            drove.push(d.state() == MotorState::Driving);
        };
        for ms in (1_000..1_100).step_by(5) {
            step(d, ms, Some(1));
        }
        // Stalled from 1 100 to 1 320 ms; then the backlog's commands.
        let ages = [40, 3, 45, 4, 35, 2, 41, 3, 38, 4];
        for (k, &age) in ages.iter().enumerate() {
            step(d, 1_320 + 6 * k as u64, Some(age));
            step(d, 1_323 + 6 * k as u64, None);
        }
        for ms in (1_400..1_700).step_by(5) {
            step(d, ms, Some(1));
        }
        drove
    }

    #[test]
    fn a_stall_s_catch_up_brakes_once_and_drives_again_after_the_hold() {
        // Without the hold every turn of the catch-up is a brake and a drive again.
        let (mut d, mut out) = ready(cfg());
        stall_and_catch_up(&mut d, &mut out);
        assert!(
            d.stats().drive_interruptions >= 5,
            "no hold: {} interruptions",
            d.stats().drive_interruptions
        );

        let (mut d, mut out) = held_driver(cfg());
        let drove = stall_and_catch_up(&mut d, &mut out);
        assert_eq!(d.stats().drive_interruptions, 1, "one stall, one brake");
        assert!(d.stats().gated_resuming > 0);
        // Steady from 1 400 ms (the last late command at 1 374 ms, held until 1 474 ms or
        // so): driving again from 1 475 ms, at the latest a command period later.
        let first_again = drove
            .iter()
            .enumerate()
            .skip(20)
            .position(|(_, &x)| x)
            .map(|i| i + 20)
            .expect("driving again");
        // Steps: 20 before the stall, 20 of the catch-up, then one per 5 ms from 1 400 ms.
        let at_ms = 1_400 + 5 * (first_again - 40) as u64;
        assert!(
            (1_474..=1_480).contains(&at_ms),
            "driving again at {at_ms} ms"
        );
        assert!(drove[first_again..].iter().all(|&x| x), "and stays driving");
    }

    #[test]
    fn the_hold_follows_an_interruption_only() {
        // The first arming drives at once.
        let (mut d, mut out) = held_driver(cfg());
        d.on_safety(&safety(false, SafetyMode::Starting, 0), 0);
        d.on_command(&cmd([6.0; 3], 0), 0, &mut out);
        assert_eq!(d.state(), MotorState::Gated(GateReason::NotArmed));
        d.on_safety(&safety(true, SafetyMode::Normal, 5 * MS), 5 * MS);
        d.on_command(&cmd([6.0; 3], 5 * MS), 5 * MS, &mut out);
        assert_eq!(d.state(), MotorState::Driving, "armed: driving at once");
        // A disarm mid-drive, armed again 20 ms later: held 100 ms from the last disarmed
        // verdict, then driving; no second interruption.
        d.on_safety(&safety(false, SafetyMode::Fault, 10 * MS), 10 * MS);
        d.on_command(&cmd([6.0; 3], 10 * MS), 10 * MS, &mut out);
        d.on_command(&cmd([6.0; 3], 30 * MS), 30 * MS, &mut out);
        d.on_safety(&safety(true, SafetyMode::Normal, 31 * MS), 31 * MS);
        for ms in (35..=125).step_by(5) {
            d.on_command(&cmd([6.0; 3], ms * MS), ms * MS, &mut out);
            assert_eq!(
                d.state(),
                MotorState::Gated(GateReason::Resuming),
                "{ms} ms"
            );
        }
        d.on_command(&cmd([6.0; 3], 130 * MS), 130 * MS, &mut out);
        assert_eq!(d.state(), MotorState::Driving);
        assert!(!is_brake(motor_sets(&mut out).last().unwrap()));
        assert_eq!(d.stats().drive_interruptions, 1);
    }
}
