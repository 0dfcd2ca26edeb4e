//! Stuck-robot detectors: stall (wheels commanded, not turning, current high), slip (wheels
//! turning, the wall ahead not coming closer) and no progress along the mission.

use pipebot_config::{RobotConfig, WatchdogConfig};
use pipebot_msgs::{MotorCommand, MotorMode, Phase, RangeSample, RangeStatus, WheelState};

use crate::persist::{Persist, secs};

/// What a detector found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stuck {
    /// Wheel `wheel` (0-based) commanded `volts` V, turning at `speed_rad_s`, drawing
    /// `current_a` A.
    Stall {
        /// Wheel index, 0–2.
        wheel: usize,
        /// Commanded voltage, V.
        volts: f64,
        /// Wheel speed, rad/s.
        speed_rad_s: f64,
        /// Measured or estimated current, A.
        current_a: f64,
    },
    /// The wheels' odometry moves at `wheel_m_s` while the wall ahead closes at `range_m_s`.
    Slip {
        /// Odometry speed, m/s.
        wheel_m_s: f64,
        /// Closing speed of the range to the wall ahead, m/s.
        range_m_s: f64,
    },
    /// The mission advanced `advanced_m` in `over_s` seconds.
    NoProgress {
        /// Distance advanced, m.
        advanced_m: f64,
        /// Time window, s.
        over_s: f64,
    },
}

impl std::fmt::Display for Stuck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::Stall {
                wheel,
                volts,
                speed_rad_s,
                current_a,
            } => write!(
                f,
                "stall: wheel {} at {volts:.1} V, {speed_rad_s:.2} rad/s, {current_a:.2} A",
                wheel + 1
            ),
            Self::Slip {
                wheel_m_s,
                range_m_s,
            } => write!(
                f,
                "slip: wheels {wheel_m_s:.3} m/s, wall closing {range_m_s:.3} m/s"
            ),
            Self::NoProgress { advanced_m, over_s } => {
                write!(f, "no progress: {advanced_m:.3} m in {over_s:.0} s")
            }
        }
    }
}

/// Stall of any one wheel: commanded at least `stall_min_volts`, slower than
/// `stall_max_speed_rad_s`, at least `stall_current_a`, for `stall_time_s`.
#[derive(Debug, Clone)]
pub struct StallDetector {
    min_v: f64,
    max_w: f64,
    min_i: f64,
    time_s: f64,
    volts: [f64; 3],
    driving: bool,
    held: Persist,
}

impl StallDetector {
    /// A detector with the watchdog's thresholds.
    pub fn new(cfg: &WatchdogConfig) -> Self {
        Self {
            min_v: cfg.stall_min_volts,
            max_w: cfg.stall_max_speed_rad_s,
            min_i: cfg.stall_current_a,
            time_s: cfg.stall_time_s,
            volts: [0.0; 3],
            driving: false,
            held: Persist::default(),
        }
    }

    /// The controller's latest motor command.
    pub fn on_command(&mut self, cmd: &MotorCommand) {
        // Only a robot asked to move can stall: holding (phase 1) against flow or slope draws
        // current at zero speed by design.
        let moving = matches!(cmd.phase.get(), Some(Phase::Track | Phase::Steer));
        self.driving = moving && cmd.modes.iter().all(|m| m.get() == Some(MotorMode::Drive));
        for k in 0..3 {
            self.volts[k] = f64::from(cmd.volts[k]);
        }
    }

    /// A wheel report; returns the stall once it has lasted `stall_time_s`.
    ///
    /// A stall is the whole robot held: the wheels' common-mode speed below
    /// `stall_max_speed_rad_s` and at least one wheel driven hard and drawing current. The
    /// wheels of a held robot do not all stand still — the stabiliser's differential torques
    /// rock the body against the obstacle — so single wheels may turn; their mean does not.
    pub fn on_wheels(&mut self, w: &WheelState) -> Option<Stuck> {
        let t = w.header.stamp_ns;
        let mut worst: Option<Stuck> = None;
        let mean = w.speed_rad_s.iter().map(|&x| f64::from(x)).sum::<f64>() / 3.0;
        let all_slow = mean.abs() < self.max_w;
        for k in 0..3 {
            let v = self.volts[k];
            let speed = f64::from(w.speed_rad_s[k]);
            // The driver's figure: measured where the sense pins are wired, else its motor
            // model's estimate from the applied voltage and the speed.
            let current = f64::from(w.current_a[k]).abs();
            let pushing = v.abs() >= self.min_v && current >= self.min_i;
            let worse = match worst {
                Some(Stuck::Stall { current_a, .. }) => current > current_a,
                _ => true,
            };
            if pushing && worse {
                worst = Some(Stuck::Stall {
                    wheel: k,
                    volts: v,
                    speed_rad_s: speed,
                    current_a: current,
                });
            }
        }
        let stalled = self.driving && w.gated == 0 && all_slow && worst.is_some();
        if self.held.update(stalled, t) >= self.time_s {
            return worst;
        }
        None
    }

    /// Forgets every onset.
    pub fn reset(&mut self) {
        self.held.reset();
    }
}

/// Slip: the odometry moves while the wall ahead does not come closer at a matching rate.
///
/// Judged over windows of valid echoes at least [`SLIP_WINDOW_S`] apart, and only while the
/// odometry speed is at least `slip_min_speed_m_s` (a held robot cannot slip).
#[derive(Debug, Clone)]
pub struct SlipDetector {
    min_speed: f64,
    fraction: f64,
    time_s: f64,
    wheel_radius_m: f64,
    wheel_m_s: f64,
    echo: Option<(u64, f64)>,
    held: Persist,
    last: Option<Stuck>,
}

/// Echoes nearer than this fraction of the cone's pipe-wall distance are from something
/// ahead.
const WALL_FRACTION: f64 = 0.8;

/// Shortest time between the two echoes a range rate is taken from, s (the HC-SR04's ±3 mm
/// over 0.3 s: ±0.02 m/s).
pub const SLIP_WINDOW_S: f64 = 0.3;

impl SlipDetector {
    /// A detector with the watchdog's thresholds.
    pub fn new(cfg: &WatchdogConfig, robot: &RobotConfig) -> Self {
        Self {
            min_speed: cfg.slip_min_speed_m_s,
            fraction: cfg.slip_progress_fraction,
            time_s: cfg.slip_time_s,
            wheel_radius_m: robot.wheel_radius_m,
            wheel_m_s: 0.0,
            echo: None,
            held: Persist::default(),
            last: None,
        }
    }

    /// A wheel report (the odometry speed).
    pub fn on_wheels(&mut self, w: &WheelState) {
        let mean = w.speed_rad_s.iter().map(|&s| f64::from(s)).sum::<f64>() / 3.0;
        self.wheel_m_s = mean * self.wheel_radius_m;
        if self.wheel_m_s.abs() < self.min_speed {
            self.held.reset();
            self.echo = None;
        }
    }

    /// A rangefinder reading in a pipe of inner diameter `diameter_m` (0: unknown); returns
    /// the slip once it has lasted `slip_time_s`.
    ///
    /// Only echoes from something ahead count: beyond the distance where the cone meets the
    /// pipe wall (D/2 / tan(half angle), 1.4 m in the paper's 14-in pipe) the sensor hears the
    /// wall around it, at a range that does not change with travel.
    pub fn on_range(&mut self, r: &RangeSample, diameter_m: f64) -> Option<Stuck> {
        let t = r.header.stamp_ns;
        let half = f64::from(r.field_of_view_rad) / 2.0;
        let wall_m = if diameter_m > 0.0 && half > 0.0 {
            diameter_m / 2.0 / half.tan()
        } else {
            f64::INFINITY
        };
        let range = match r.status.get() {
            Some(RangeStatus::Valid)
                if r.range_m.is_finite() && f64::from(r.range_m) < WALL_FRACTION * wall_m =>
            {
                f64::from(r.range_m)
            }
            // Closer than the sensor measures: something is at the nose (what a robot pushing
            // at an obstacle sees), at most the minimum range away.
            Some(RangeStatus::OutOfRange) if r.min_range_m > 0.0 => f64::from(r.min_range_m),
            _ => {
                self.echo = None;
                self.held.reset();
                return None;
            }
        };
        let Some((t0, r0)) = self.echo else {
            self.echo = Some((t, range));
            return None;
        };
        let dt = secs(t.saturating_sub(t0));
        if dt < SLIP_WINDOW_S {
            return None;
        }
        self.echo = Some((t, range));
        let closing = (r0 - range) / dt;
        let v = self.wheel_m_s;
        let slipping = v.abs() >= self.min_speed && closing * v.signum() < self.fraction * v.abs();
        let since = self.held.since_ns();
        self.held.update(slipping, t);
        // The onset is the start of the first window that showed it.
        if slipping && since.is_none() {
            self.held = Persist::default();
            self.held.update(true, t0);
        }
        if slipping && self.held.held_s(t) >= self.time_s {
            self.last = Some(Stuck::Slip {
                wheel_m_s: v,
                range_m_s: closing,
            });
            return self.last;
        }
        None
    }

    /// Forgets the onset and the last echo.
    pub fn reset(&mut self) {
        self.held.reset();
        self.echo = None;
    }
}

/// No progress: while the mission is travelling, the pose advanced less than `no_progress_m`
/// over `no_progress_s`.
#[derive(Debug, Clone)]
pub struct ProgressMonitor {
    min_m: f64,
    window_s: f64,
    anchor: Option<(u64, f64)>,
}

impl ProgressMonitor {
    /// A monitor with the watchdog's thresholds.
    pub fn new(cfg: &WatchdogConfig) -> Self {
        Self {
            min_m: cfg.no_progress_m,
            window_s: cfg.no_progress_s,
            anchor: None,
        }
    }

    /// The pose at `t_ns` while the mission is (`travelling`) or is not under way.
    pub fn on_pose(&mut self, arc_length_m: f64, travelling: bool, t_ns: u64) -> Option<Stuck> {
        if !travelling || !arc_length_m.is_finite() {
            self.anchor = None;
            return None;
        }
        let (t0, s0) = *self.anchor.get_or_insert((t_ns, arc_length_m));
        let advanced = (arc_length_m - s0).abs();
        if advanced >= self.min_m {
            self.anchor = Some((t_ns, arc_length_m));
            return None;
        }
        let over = secs(t_ns.saturating_sub(t0));
        (over >= self.window_s).then_some(Stuck::NoProgress {
            advanced_m: advanced,
            over_s: over,
        })
    }

    /// Starts a fresh window.
    pub fn reset(&mut self) {
        self.anchor = None;
    }
}

#[cfg(test)]
mod tests {
    use pipebot_config::Config;
    use pipebot_msgs::{MotorModeCode, RangeStatusCode};

    use super::*;

    fn cmd(volts: f32) -> MotorCommand {
        MotorCommand {
            volts: [volts; 3],
            modes: [MotorModeCode::from(MotorMode::Drive); 3],
            phase: Phase::Track.into(),
            ..MotorCommand::default()
        }
    }

    /// A report at `speed` with the current a 6 V drive draws there (the driver's model).
    fn wheels(t_ms: u64, speed: f32) -> WheelState {
        let c = Config::default();
        let ke = c.motor.torque_constant_nm_per_a * c.robot.gear_ratio;
        let i = (6.0 - ke * f64::from(speed)) / c.motor.winding_resistance_ohm;
        let mut w = WheelState {
            speed_rad_s: [speed; 3],
            current_a: [i as f32; 3],
            ..WheelState::default()
        };
        w.header.stamp_ns = t_ms * 1_000_000;
        w
    }

    fn range(t_ms: u64, r: f32) -> RangeSample {
        let mut s = RangeSample {
            range_m: r,
            status: RangeStatusCode::from(RangeStatus::Valid),
            ..RangeSample::default()
        };
        s.header.stamp_ns = t_ms * 1_000_000;
        s
    }

    #[test]
    fn a_blocked_wheel_stalls_after_the_stall_time_and_a_turning_one_never() {
        let c = Config::default();
        let mut d = StallDetector::new(&c.watchdog);
        d.on_command(&cmd(6.0));
        let mut found = None;
        for t in (0..2000).step_by(5) {
            if let Some(s) = d.on_wheels(&wheels(t, 0.0)) {
                found = Some((t, s));
                break;
            }
        }
        let (t, s) = found.expect("a stall");
        assert!((500..=505).contains(&t), "detected at {t} ms");
        assert!(matches!(s, Stuck::Stall { wheel: 0, .. }), "{s}");
        // At its free speed the back-EMF leaves little current: no stall.
        let mut d = StallDetector::new(&c.watchdog);
        d.on_command(&cmd(6.0));
        let free = 6.0 / (c.motor.torque_constant_nm_per_a * c.robot.gear_ratio);
        for t in (0..2000).step_by(5) {
            assert_eq!(d.on_wheels(&wheels(t, free as f32 * 0.95)), None);
        }
        // A braked (not driven) robot does not stall.
        let mut d = StallDetector::new(&c.watchdog);
        d.on_command(&MotorCommand::default());
        for t in (0..2000).step_by(5) {
            assert_eq!(d.on_wheels(&wheels(t, 0.0)), None);
        }
    }

    #[test]
    fn wheels_turning_while_the_wall_stays_put_is_slip_and_a_closing_wall_is_not() {
        let c = Config::default();
        let w = (0.1 / c.robot.wheel_radius_m) as f32;
        let mut d = SlipDetector::new(&c.watchdog, &c.robot);
        let mut detected = None;
        for k in 0..40u64 {
            let t = k * 65;
            d.on_wheels(&wheels(t, w));
            if let Some(s) = d.on_range(&range(t, 2.0), 0.0) {
                detected = Some((t, s));
                break;
            }
        }
        let (t, s) = detected.expect("slip");
        // The onset is the first window's start; 0.6 s later, at the next echo.
        assert!((550..=900).contains(&t), "detected at {t} ms: {s}");
        // Moving at the odometry's speed towards the wall: no slip.
        let mut d = SlipDetector::new(&c.watchdog, &c.robot);
        for k in 0..100u64 {
            let t = k * 65;
            d.on_wheels(&wheels(t, w));
            let r = 3.0 - 0.1 * t as f32 * 1e-3;
            assert_eq!(d.on_range(&range(t, r), 0.0), None, "at {t} ms");
        }
        // Backwards with the wall receding: no slip either (the sign matters).
        let mut d = SlipDetector::new(&c.watchdog, &c.robot);
        for k in 0..100u64 {
            let t = k * 65;
            d.on_wheels(&wheels(t, -w));
            let r = 1.0 + 0.1 * t as f32 * 1e-3;
            assert_eq!(d.on_range(&range(t, r), 0.0), None, "at {t} ms");
        }
    }

    #[test]
    fn no_progress_needs_the_whole_window() {
        let c = Config::default();
        let mut m = ProgressMonitor::new(&c.watchdog);
        let w = c.watchdog.no_progress_s;
        let at = |s: f64| (s * 1e9) as u64;
        assert_eq!(m.on_pose(1.0, true, at(0.0)), None);
        assert_eq!(m.on_pose(1.01, true, at(w - 0.1)), None);
        assert!(m.on_pose(1.01, true, at(w + 0.1)).is_some());
        // Progress restarts the window; not travelling clears it.
        assert_eq!(m.on_pose(1.2, true, at(w + 0.2)), None);
        assert_eq!(m.on_pose(1.2, false, at(3.0 * w)), None);
        assert_eq!(m.on_pose(1.2, true, at(3.0 * w + 1.0)), None);
    }
}
