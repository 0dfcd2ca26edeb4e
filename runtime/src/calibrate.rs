//! `pipebot calibrate`: before first use, check what a wrong wiring would break and write
//! what was found to the calibration file the configuration layers over itself.
//!
//! 1. At rest (robot upright in a level pipe or on the bench): 2 s of IMU samples give the gyro
//!    bias and the direction of gravity in the sensor frame, hence the sensor's roll and pitch
//!    in the robot (`imu.mounting_rpy_deg`; yaw is unobservable from gravity and kept).
//! 2. Each motor alone is driven briefly at a low voltage: its own encoder must count, the
//!    other two must not. A wheel counting backwards means swapped motor leads
//!    (`motor.polarity = -1`; the encoder, on the motor shaft, is the reference of the wheel's
//!    direction). A motor that turns no wheel, or turns another motor's wheel, is a wiring
//!    fault that software cannot correct: `motor.wiring_fault` is set and the motor driver
//!    refuses to arm until the wiring is fixed and calibration rerun.
//!
//! Calibration plays controller and watchdog itself, so it refuses to run while a daemon
//! holds `pipebot/motor/cmd` or `pipebot/safety` on the same bus.

use std::time::{Duration, Instant};

use pipebot_bus::Bus;
use pipebot_msgs::{
    ImuSample, LinkState, MotorCommand, MotorMode, Phase, SafetyMode, SafetyState, WheelState,
    source, topics,
};
use pipebot_node::McuNode;

/// How calibration drives the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Voltage of each motor pulse, V.
    pub pulse_v: f32,
    /// Length of each motor pulse.
    pub pulse: Duration,
    /// IMU averaging time at rest.
    pub rest: Duration,
    /// Longest wait for the link and the IMU.
    pub startup_timeout: Duration,
    /// Encoder counts below which a wheel counts as not turning.
    pub min_counts: i64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            pulse_v: 3.0,
            pulse: Duration::from_millis(400),
            rest: Duration::from_secs(2),
            startup_timeout: Duration::from_secs(20),
            min_counts: 20,
        }
    }
}

/// What calibration found.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Drive direction per motor (+1 / −1).
    pub polarity: [i8; 3],
    /// Per motor: `None` if it turned its own wheel, else what is wrong.
    pub faults: [Option<String>; 3],
    /// Encoder counts of each wheel (columns) during each motor's pulse (rows).
    pub counts: [[i64; 3]; 3],
    /// Gyro bias at rest, rad/s, sensor axes.
    pub gyro_bias_rad_s: [f64; 3],
    /// Mean specific force at rest, m/s², sensor axes.
    pub gravity_m_s2: [f64; 3],
    /// Sensor mounting: roll, pitch from gravity, yaw as configured, degrees.
    pub mounting_rpy_deg: [f64; 3],
}

impl Calibration {
    /// True when no wiring fault was found.
    pub fn ok(&self) -> bool {
        self.faults.iter().all(Option::is_none)
    }

    /// The calibration file's text: TOML keys of the daemon's configuration, with comments.
    pub fn to_toml(&self, when: &str) -> String {
        let faults: Vec<String> = self
            .faults
            .iter()
            .enumerate()
            .filter_map(|(i, f)| f.as_ref().map(|f| format!("#   motor {}: {f}\n", i + 1)))
            .collect();
        format!(
            "# Written by `pipebot calibrate` on {when}. Layered over pipebot.toml; rerun\n\
             # calibrate after any change to the wiring or the IMU mounting.\n\
             #\n\
             # gyro bias at rest: [{:.5}, {:.5}, {:.5}] rad/s (the attitude filter tracks it online)\n\
             # gravity at rest:   [{:.3}, {:.3}, {:.3}] m/s² in sensor axes\n\
             # encoder counts per pulse (rows: motor driven, columns: wheel):\n\
             #   {:?}\n\
             #   {:?}\n\
             #   {:?}\n\
             {}\
             \n[motor]\n\
             polarity = [{}, {}, {}]\n\
             encoder_polarity = [1, 1, 1]\n\
             wiring_fault = [{}, {}, {}]\n\
             \n[imu]\n\
             mounting_rpy_deg = [{:.2}, {:.2}, {:.2}]\n",
            self.gyro_bias_rad_s[0],
            self.gyro_bias_rad_s[1],
            self.gyro_bias_rad_s[2],
            self.gravity_m_s2[0],
            self.gravity_m_s2[1],
            self.gravity_m_s2[2],
            self.counts[0],
            self.counts[1],
            self.counts[2],
            if faults.is_empty() {
                String::new()
            } else {
                format!(
                    "# WIRING FAULTS (the motor driver refuses to arm):\n{}",
                    faults.concat()
                )
            },
            self.polarity[0],
            self.polarity[1],
            self.polarity[2],
            self.faults[0].is_some(),
            self.faults[1].is_some(),
            self.faults[2].is_some(),
            self.mounting_rpy_deg[0],
            self.mounting_rpy_deg[1],
            self.mounting_rpy_deg[2],
        )
    }
}

/// Why calibration could not finish.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The bus refused (typically: the daemon is running and holds the exclusive topics).
    #[error(
        "{0} (is the daemon running? calibration drives the motors itself: stop it first, e.g. `systemctl stop pipebot`)"
    )]
    Bus(#[from] pipebot_bus::BusError),
    /// The MCU did not come up, or the IMU did not stream.
    #[error("{0}")]
    Startup(String),
}

/// Runs calibration on `node` (built from a configuration with unit polarities, zero
/// mounting and no wiring faults, so raw directions are measured). `yaw_deg` is the
/// configured mounting yaw, kept.
pub fn measure(
    node: &mut McuNode,
    bus: &Bus,
    options: &Options,
    yaw_deg: f64,
) -> Result<Calibration, CalibrationError> {
    let mut commands = bus.publisher(&topics::MOTOR_CMD, source::id(source::TOOL, 1))?;
    let mut safety = bus.publisher(&topics::SAFETY, source::id(source::TOOL, 2))?;
    let mut imu = bus.subscriber(&topics::IMU)?;
    let mut wheels = bus.subscriber(&topics::WHEELS)?;

    let deadline = Instant::now() + options.startup_timeout;
    let mut streamed = 0;
    while streamed < 20 {
        node.step();
        while imu.receive()?.is_some() {
            if node.link_state() == LinkState::Up {
                streamed += 1;
            }
        }
        if Instant::now() > deadline {
            let why = node
                .link()
                .last_error()
                .map_or("no error reported".to_owned(), |e| e.to_string());
            return Err(CalibrationError::Startup(format!(
                "the MCU link or the IMU did not come up within {:?} (link {:?}: {why})",
                options.startup_timeout,
                node.link_state()
            )));
        }
    }

    // 1. At rest.
    let mut sum_a = [0.0f64; 3];
    let mut sum_g = [0.0f64; 3];
    let mut n = 0u32;
    let end = Instant::now() + options.rest;
    while Instant::now() < end {
        node.step();
        while let Some(s) = imu.receive_copy()? {
            accumulate(&s, &mut sum_a, &mut sum_g);
            n += 1;
        }
    }
    if n == 0 {
        return Err(CalibrationError::Startup("no IMU samples at rest".into()));
    }
    let gravity = sum_a.map(|v| v / f64::from(n));
    let gyro_bias = sum_g.map(|v| v / f64::from(n));
    let roll = gravity[1].atan2(gravity[2]);
    let pitch = (-gravity[0]).atan2(gravity[1].hypot(gravity[2]));

    // 2. One motor at a time.
    let mut counts = [[0i64; 3]; 3];
    let mut drive =
        |node: &mut McuNode, volts: [f32; 3], d: Duration| -> Result<[i64; 3], CalibrationError> {
            let mut first: Option<WheelState> = None;
            let mut last: Option<WheelState> = None;
            let end = Instant::now() + d;
            let mut next_cmd = Instant::now();
            while Instant::now() < end {
                if Instant::now() >= next_cmd {
                    next_cmd += Duration::from_millis(5);
                    let now = pipebot_bus::monotonic_ns();
                    let mut s = SafetyState {
                        armed: 1,
                        mode: SafetyMode::Normal.into(),
                        ..Default::default()
                    };
                    s.header.stamp_ns = now;
                    safety.publish(s)?;
                    let mut c = MotorCommand {
                        volts,
                        modes: [MotorMode::Drive.into(); 3],
                        phase: Phase::Track.into(),
                        ..Default::default()
                    };
                    c.header.stamp_ns = now;
                    commands.publish(c)?;
                }
                node.step();
                while let Some(w) = wheels.receive_copy()? {
                    first.get_or_insert(w);
                    last = Some(w);
                }
            }
            Ok(match (first, last) {
                (Some(a), Some(b)) => {
                    [0, 1, 2].map(|i| i64::from(b.counts[i].wrapping_sub(a.counts[i])))
                }
                _ => [0; 3],
            })
        };
    for (i, row) in counts.iter_mut().enumerate() {
        let mut volts = [0.0f32; 3];
        volts[i] = options.pulse_v;
        *row = drive(node, volts, options.pulse)?;
        // Let the wheel stop before the next pulse.
        drive(node, [0.0; 3], Duration::from_millis(300))?;
    }

    let mut polarity = [1i8; 3];
    let mut faults: [Option<String>; 3] = [None, None, None];
    for i in 0..3 {
        let own = counts[i][i];
        let (other, other_counts) = (0..3)
            .filter(|j| *j != i)
            .map(|j| (j, counts[i][j]))
            .max_by_key(|(_, c)| c.abs())
            .unwrap_or((i, 0));
        if own.abs() < options.min_counts {
            faults[i] = Some(if other_counts.abs() >= options.min_counts {
                format!(
                    "drives wheel {} instead of its own (motor leads swapped between arms?)",
                    other + 1
                )
            } else {
                format!(
                    "its wheel did not turn ({own} counts at {} V for {:?}): motor, bridge or encoder not connected",
                    options.pulse_v, options.pulse
                )
            });
        } else if other_counts.abs() * 4 > own.abs() {
            faults[i] = Some(format!(
                "wheel {} turned too ({other_counts} counts against {own}): encoder channels crossed?",
                other + 1
            ));
        } else if own < 0 {
            polarity[i] = -1;
        }
    }
    Ok(Calibration {
        polarity,
        faults,
        counts,
        gyro_bias_rad_s: gyro_bias,
        gravity_m_s2: gravity,
        mounting_rpy_deg: [roll.to_degrees(), pitch.to_degrees(), yaw_deg],
    })
}

fn accumulate(s: &ImuSample, a: &mut [f64; 3], g: &mut [f64; 3]) {
    for i in 0..3 {
        a[i] += f64::from(s.accel_m_s2[i]);
        g[i] += f64::from(s.gyro_rad_s[i]);
    }
}
