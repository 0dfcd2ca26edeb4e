//! The navigator under the watchdog (`pipebot/safety`): a fault or a silent watchdog pauses
//! the mission (resumed by itself when the watchdog is back to normal), a safe stop fails it
//! with the watchdog's reason and position, and a recovery's steps replace the mission's
//! commands (the navigator stays the single source of motion intent; the watchdog only asks).
//!
//! Without any safety sample (a bench set-up with `motor.arm_without_watchdog`) the navigator
//! runs on its own.

use pipebot_msgs::{NavCommand, Phase, RecoveryStep, SafetyMode, SafetyState};

use super::{Mode, Navigator};
use crate::text::fixed;

/// A safety sample older than this counts as a silent watchdog (the motor driver brakes at
/// `motor.safety_timeout_ms` anyway), ns.
pub const SAFETY_STALE_NS: u64 = 500_000_000;

/// What the navigator knows of the watchdog.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct SafetyView {
    last: Option<SafetyState>,
    /// The current pause was the watchdog's (so its end resumes the mission).
    paused: bool,
}

impl Navigator {
    /// The watchdog's latest `pipebot/safety` sample.
    pub fn on_safety(&mut self, s: &SafetyState) {
        self.safety.last = Some(*s);
    }

    /// Pauses, resumes or fails the mission as the watchdog says.
    pub(super) fn follow_safety(&mut self, now: u64) {
        let Some(s) = self.safety.last else {
            return;
        };
        if !self.mode.is_active() {
            self.safety.paused = false;
            return;
        }
        if self.mode == Mode::Starting && !self.seeking {
            // Waiting for a converged pose, holding: a disarmed watchdog only delays the start
            // (the motors are braked meanwhile). Driving to converge (a global start), the
            // robot moves: the watchdog is followed as on the way.
            return;
        }
        let stale = now.saturating_sub(s.header.stamp_ns) > SAFETY_STALE_NS;
        let mode = if stale { None } else { s.mode.get() };
        match mode {
            Some(SafetyMode::SafeStop) => {
                let at = f64::from(s.position_m);
                let _ = self.fail(
                    now,
                    format_args!("safe stop at {at:.2} m: {}", s.detail.as_str()),
                );
                self.safety.paused = false;
            }
            Some(SafetyMode::Normal | SafetyMode::Recovering) => {
                if self.safety.paused {
                    self.safety.paused = false;
                    let _ = self.resume(now);
                }
            }
            Some(SafetyMode::Fault | SafetyMode::Starting) | None => {
                if self.paused_since.is_none() {
                    self.paused_since = Some(now);
                    self.pause_held = false;
                    self.safety.paused = true;
                }
                if self.safety.paused {
                    let why = if stale {
                        "watchdog silent"
                    } else {
                        s.detail.as_str()
                    };
                    self.detail = fixed(format_args!(
                        "paused by the watchdog at {:.2} m: {why}",
                        self.real_s()
                    ));
                }
            }
        }
    }

    /// The watchdog's latest sample if it is fresh.
    pub(super) fn safety_fresh(&self, now: u64) -> Option<SafetyState> {
        self.safety
            .last
            .filter(|s| now.saturating_sub(s.header.stamp_ns) <= SAFETY_STALE_NS)
    }

    /// Whether a fresh safety sample says the watchdog is recovering a stuck robot.
    pub(super) fn safety_recovering(&self, now: u64) -> bool {
        self.safety.last.is_some_and(|s| {
            now.saturating_sub(s.header.stamp_ns) <= SAFETY_STALE_NS
                && s.mode.get() == Some(SafetyMode::Recovering)
        })
    }

    /// During a recovery, the watchdog's step replaces the mission's command: hold stabilised
    /// for a zero speed, otherwise phase 2 at its speed and effort.
    pub(super) fn recovery_override(&mut self, nav: &mut NavCommand, now: u64) {
        let Some(s) = self.safety.last else {
            return;
        };
        if !self.mode.is_active()
            || now.saturating_sub(s.header.stamp_ns) > SAFETY_STALE_NS
            || s.mode.get() != Some(SafetyMode::Recovering)
        {
            return;
        }
        let step = s.recovery_step.get().unwrap_or(RecoveryStep::None);
        let speed = f64::from(s.speed_m_s);
        let index = nav.config_index;
        *nav = if speed == 0.0 || !speed.is_finite() {
            self.hold(now)
        } else if speed > 0.0 && nav.phase.get() == Some(Phase::Steer) && self.steering_entered {
            // A retry forward in a fitting the pipe turned the robot into goes on turning:
            // driven straight, the body the pipe forces round would only be held against the
            // wall (world 465: the retry after a stall in a blind tee's riser ended in the
            // watchdog's φ limit). Not a turn the estimate alone began: during a recovery the
            // wheels slip and the estimate runs ahead of the robot (a slick patch before a
            // bend: steering the retry there took a wheel's grip for recovery).
            let mut steer = *nav;
            steer.speed_m_s = speed;
            steer
        } else {
            self.command(Phase::Track, speed, index, now)
        };
        nav.config_index = index;
        if s.effort > 0.0 && s.effort.is_finite() {
            nav.effort = s.effort;
        }
        self.detail = fixed(format_args!(
            "recovering: {} (attempt {}): {}",
            step.name(),
            s.recovery_attempt,
            s.detail.as_str()
        ));
    }
}
