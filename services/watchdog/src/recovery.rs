//! Recovery of a stuck robot: settle stabilised, back off, rock (from a given attempt on),
//! retry with more torque; bounded attempts with a growing pause; then a final stabilised
//! settle before the safe stop.
//!
//! Progress is judged on the wheels' odometry (`x`, m along the pipe), which needs neither the
//! localizer nor the rangefinder: a recovery works with a lost estimate and a silent sensor.

use pipebot_config::WatchdogConfig;
use pipebot_msgs::RecoveryStep;

use crate::persist::nanos;

/// The step in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    Idle,
    Settle {
        until_ns: u64,
    },
    BackOff {
        target_x: f64,
        deadline_ns: u64,
    },
    Rock {
        stroke: u32,
        from_x: f64,
        deadline_ns: u64,
    },
    Retry {
        clear_x: f64,
        deadline_ns: u64,
    },
    /// Past the clearing point: driving on until the stuck detectors have had time to speak
    /// (wheels sliding on an obstacle move the odometry too).
    Confirm {
        until_ns: u64,
    },
    FinalSettle {
        until_ns: u64,
    },
}

/// Time a retry drives on past the clearing point beyond the stuck detectors' own delay, s.
const CONFIRM_MARGIN_S: f64 = 0.6;

/// What one recovery update decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Still recovering.
    Continue,
    /// The robot is past the place it got stuck: back to normal.
    Succeeded,
    /// Every attempt failed and the final settle is done: safe stop.
    Failed,
}

/// The recovery state machine.
#[derive(Debug, Clone)]
pub struct Recovery {
    max_attempts: u32,
    settle_ns: u64,
    back_off_m: f64,
    back_off_speed: f64,
    retry_speed: f64,
    retry_effort: f64,
    clear_m: f64,
    step_timeout_ns: u64,
    rock_from: u32,
    rock_strokes: u32,
    rock_stroke_m: f64,
    confirm_ns: u64,
    attempt: u32,
    stuck_x: f64,
    step: Step,
}

impl Recovery {
    /// An idle recovery with the watchdog's parameters.
    pub fn new(cfg: &WatchdogConfig) -> Self {
        Self {
            max_attempts: cfg.max_attempts,
            settle_ns: nanos(cfg.settle_s),
            back_off_m: cfg.back_off_m,
            back_off_speed: cfg.back_off_speed_m_s,
            retry_speed: cfg.retry_speed_m_s,
            retry_effort: cfg.retry_effort,
            clear_m: cfg.retry_clear_m,
            step_timeout_ns: nanos(cfg.step_timeout_s),
            rock_from: cfg.rock_from_attempt.max(1),
            rock_strokes: cfg.rock_strokes,
            rock_stroke_m: cfg.rock_stroke_m,
            confirm_ns: nanos(cfg.stall_time_s.max(cfg.slip_time_s) + CONFIRM_MARGIN_S),
            attempt: 0,
            stuck_x: 0.0,
            step: Step::Idle,
        }
    }

    /// True while a recovery is in progress.
    pub fn active(&self) -> bool {
        self.step != Step::Idle
    }

    /// The attempt in progress (1-based; 0: none).
    pub fn attempt(&self) -> u32 {
        self.attempt
    }

    /// Starts a recovery of a robot stuck at odometry position `x` m. With no attempts
    /// configured it goes straight to the final settle.
    pub fn begin(&mut self, x: f64, now_ns: u64) {
        self.begin_after(x, now_ns, 0);
    }

    /// Starts a recovery that continues `done` attempts already made (the robot got stuck
    /// again where a recovery had just freed it: the freeing did not last).
    pub fn begin_after(&mut self, x: f64, now_ns: u64, done: u32) {
        self.stuck_x = x;
        self.attempt = done;
        self.next_attempt(now_ns);
    }

    /// Abandons the recovery (a fault took over, the mission ended).
    pub fn cancel(&mut self) {
        self.step = Step::Idle;
        self.attempt = 0;
    }

    fn next_attempt(&mut self, now_ns: u64) {
        self.attempt += 1;
        self.step = if self.attempt > self.max_attempts {
            Step::FinalSettle {
                until_ns: now_ns + self.settle_ns,
            }
        } else {
            // The pause grows with every failed attempt (a transient blockage gets time to
            // clear), linearly so the whole sequence stays within seconds.
            Step::Settle {
                until_ns: now_ns + self.settle_ns * u64::from(self.attempt),
            }
        };
    }

    /// Advances at `now_ns` with the odometry at `x` m; `stuck_again` when a stuck detector
    /// fired since the last update (it fails a retry).
    pub fn update(&mut self, x: f64, now_ns: u64, stuck_again: bool) -> Outcome {
        let timeout = now_ns + self.step_timeout_ns;
        match self.step {
            Step::Idle => return Outcome::Continue,
            Step::Settle { until_ns } if now_ns >= until_ns => {
                self.step = if self.back_off_m > 0.0 {
                    Step::BackOff {
                        target_x: x - self.back_off_m,
                        deadline_ns: timeout,
                    }
                } else {
                    self.after_back_off(x, now_ns, timeout)
                };
            }
            Step::BackOff {
                target_x,
                deadline_ns,
            } if x <= target_x || now_ns >= deadline_ns => {
                self.step = self.after_back_off(x, now_ns, timeout);
            }
            Step::Rock {
                stroke,
                from_x,
                deadline_ns,
            } if (x - from_x).abs() >= self.rock_stroke_m || now_ns >= deadline_ns => {
                self.step = if stroke + 1 >= 2 * self.rock_strokes {
                    self.retry(timeout)
                } else {
                    Step::Rock {
                        stroke: stroke + 1,
                        from_x: x,
                        deadline_ns: self.stroke_deadline(now_ns),
                    }
                };
            }
            Step::Retry {
                clear_x,
                deadline_ns,
            } => {
                if stuck_again || now_ns >= deadline_ns {
                    self.next_attempt(now_ns);
                } else if x >= clear_x {
                    self.step = Step::Confirm {
                        until_ns: now_ns + self.confirm_ns,
                    };
                }
            }
            Step::Confirm { until_ns } => {
                if stuck_again {
                    self.next_attempt(now_ns);
                } else if now_ns >= until_ns {
                    self.cancel();
                    return Outcome::Succeeded;
                }
            }
            Step::FinalSettle { until_ns } if now_ns >= until_ns => {
                self.step = Step::Idle;
                return Outcome::Failed;
            }
            _ => {}
        }
        Outcome::Continue
    }

    /// A stroke that does not complete in three times its travel time meets something.
    fn stroke_deadline(&self, now_ns: u64) -> u64 {
        now_ns + nanos(3.0 * self.rock_stroke_m / self.back_off_speed.max(1e-3))
    }

    fn after_back_off(&self, x: f64, now_ns: u64, timeout: u64) -> Step {
        if self.attempt >= self.rock_from && self.rock_strokes > 0 {
            Step::Rock {
                stroke: 0,
                from_x: x,
                deadline_ns: self.stroke_deadline(now_ns),
            }
        } else {
            self.retry(timeout)
        }
    }

    fn retry(&self, timeout: u64) -> Step {
        Step::Retry {
            clear_x: self.stuck_x + self.clear_m,
            deadline_ns: timeout,
        }
    }

    /// The step and what the navigator is to command for it: speed along the pipe (m/s, 0:
    /// hold stabilised) and effort (fraction of the supply voltage; 0: the cruise effort).
    pub fn setpoint(&self) -> (RecoveryStep, f64, f64) {
        match self.step {
            Step::Idle => (RecoveryStep::None, 0.0, 0.0),
            Step::Settle { .. } | Step::FinalSettle { .. } => (RecoveryStep::Stabilise, 0.0, 0.0),
            Step::BackOff { .. } => (RecoveryStep::BackOff, -self.back_off_speed, 0.0),
            // Strokes alternate, forward first (the first one pushes at the obstacle).
            Step::Rock { stroke, .. } => {
                let dir = if stroke % 2 == 0 { 1.0 } else { -1.0 };
                (
                    RecoveryStep::Rock,
                    dir * self.back_off_speed,
                    self.retry_effort,
                )
            }
            Step::Retry { .. } | Step::Confirm { .. } => {
                (RecoveryStep::Retry, self.retry_speed, self.retry_effort)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn cfg() -> WatchdogConfig {
        WatchdogConfig {
            max_attempts: 2,
            settle_s: 0.5,
            back_off_m: 0.05,
            rock_from_attempt: 2,
            rock_strokes: 1,
            rock_stroke_m: 0.02,
            step_timeout_s: 2.0,
            ..WatchdogConfig::default()
        }
    }

    #[test]
    fn a_freed_robot_goes_through_settle_back_off_retry_and_succeeds() {
        let mut r = Recovery::new(&cfg());
        r.begin(1.0, 0);
        assert_eq!(r.setpoint().0, RecoveryStep::Stabilise);
        assert_eq!(r.update(1.0, 400 * MS, false), Outcome::Continue);
        assert_eq!(r.setpoint().0, RecoveryStep::Stabilise);
        r.update(1.0, 500 * MS, false);
        let (step, v, _) = r.setpoint();
        assert_eq!(step, RecoveryStep::BackOff);
        assert!(v < 0.0, "backs off backwards");
        r.update(0.97, 800 * MS, false);
        assert_eq!(r.setpoint().0, RecoveryStep::BackOff);
        r.update(0.949, 900 * MS, false);
        let (step, v, effort) = r.setpoint();
        assert_eq!(step, RecoveryStep::Retry, "attempt 1 does not rock");
        assert!(v > 0.0 && effort == 1.0);
        assert_eq!(r.update(1.04, 1500 * MS, false), Outcome::Continue);
        assert_eq!(r.update(1.051, 1600 * MS, false), Outcome::Continue);
        // Past the clearing point it drives on until the detectors would have spoken.
        assert_eq!(r.setpoint().0, RecoveryStep::Retry);
        assert_eq!(r.update(1.1, 2500 * MS, false), Outcome::Continue);
        assert_eq!(r.update(1.2, 2900 * MS, false), Outcome::Succeeded);
        assert!(!r.active());
    }

    #[test]
    fn failed_retries_rock_from_the_second_attempt_then_end_in_a_final_settle() {
        let mut r = Recovery::new(&cfg());
        r.begin(1.0, 0);
        let mut t = 0;
        let mut steps = Vec::new();
        let mut x = 1.0;
        let outcome = loop {
            t += 10 * MS;
            let (step, v, _) = r.setpoint();
            if steps.last() != Some(&step) {
                steps.push(step);
            }
            // A wall at 1.0 m: the robot moves backwards freely, never past 1.0.
            x = (x + v * 0.01).min(1.0);
            let stuck = step == RecoveryStep::Retry && x >= 1.0;
            match r.update(x, t, stuck) {
                Outcome::Continue => {}
                o => break o,
            }
            assert!(t < 30_000 * MS, "never ends");
        };
        assert_eq!(outcome, Outcome::Failed);
        use RecoveryStep::*;
        assert_eq!(
            steps,
            [
                Stabilise, BackOff, Retry, Stabilise, BackOff, Rock, Retry, Stabilise
            ]
        );
        assert_eq!(r.attempt(), 3);
        // 0.5 + 1.0 settles, two back-offs (0.5 s each), retries (0.5 s each), a rock
        // (0.4 s), the final 0.5 s settle: about 4.5 s.
        assert!(t < 6_000 * MS, "{} ms", t / MS);
    }

    #[test]
    fn a_step_that_cannot_complete_times_out() {
        let mut r = Recovery::new(&cfg());
        r.begin(1.0, 0);
        r.update(1.0, 500 * MS, false);
        assert_eq!(r.setpoint().0, RecoveryStep::BackOff);
        // Blocked backwards too: the back-off gives up after the step timeout.
        r.update(1.0, 2400 * MS, false);
        assert_eq!(r.setpoint().0, RecoveryStep::BackOff);
        r.update(1.0, 2600 * MS, false);
        assert_eq!(r.setpoint().0, RecoveryStep::Retry);
    }
}
