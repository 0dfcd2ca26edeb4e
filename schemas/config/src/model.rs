//! The configuration model: one struct per section, every field with its unit.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Where the iceoryx2 bus lives.
    pub bus: BusConfig,
    /// Logging.
    pub log: LogConfig,
    /// Component supervision.
    pub supervisor: SupervisorConfig,
    /// Serial link to the MCU.
    pub link: LinkConfig,
    /// BMI160 IMU.
    pub imu: ImuConfig,
    /// Mahony attitude filter.
    pub attitude: AttitudeConfig,
    /// HC-SR04 rangefinder.
    pub sonar: SonarConfig,
    /// Physical robot (the paper's table A.2 by default).
    pub robot: RobotConfig,
    /// Encoders and L298N motor bridges.
    pub motor: MotorConfig,
    /// Motion control loop.
    pub control: ControlConfig,
    /// Particle-filter localizer.
    pub localizer: LocalizerConfig,
    /// Navigator and missions.
    pub mission: MissionConfig,
    /// Watchdog: arming, stuck-robot recovery, failsafes.
    pub watchdog: WatchdogConfig,
    /// Route map.
    pub route: RouteConfig,
    /// The virtual MCU and its plant (`pipebot sim`, `pipebot run --sim`, the HIL tests).
    pub sim: SimConfig,
    /// Where `pipebot calibrate` keeps what it measured.
    pub calibration: CalibrationConfig,
    /// The battery and the electronics' own draw (energy and range planning).
    pub battery: BatteryConfig,
    /// Real-time scheduling of the daemon's threads and locked memory.
    pub realtime: RealtimeConfig,
    /// The daemon's MCAP recorder.
    pub recorder: RecorderConfig,
    /// The live view: the topics served over the Foxglove WebSocket protocol.
    pub foxglove: FoxgloveConfig,
    /// Water-quality probes, the line-pressure transducer and the measurement at each stop.
    pub probes: ProbesConfig,
}

/// `[probes]`: the Atlas Scientific EZO circuits on the MCU's I²C bus, the ratiometric
/// line-pressure transducer on an MCU ADC pin, and the measurement at each stop (the settling
/// rule). Off in the compiled-in defaults (a robot without probes); docs/probes.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbesConfig {
    /// Read the probes and the transducer, and measure at every stop that names a
    /// measurement.
    pub enabled: bool,
    /// The EZO circuits fitted, by key: `rtd`, `ph`, `orp`, `ec`, `do` (each at its factory
    /// address).
    pub fitted: Vec<String>,
    /// A reading cycle (every fitted circuit once, the RTD first for the compensation) starts
    /// at most this often, s.
    pub cycle_s: f64,
    /// The MCU must report each I²C transaction within this, ms.
    pub reply_timeout_ms: u64,
    /// A pressure transducer is wired to `pressure_channel`.
    pub pressure: bool,
    /// ADC channel of the transducer (A0 is the battery divider).
    pub pressure_channel: u8,
    /// Pressure sampling period, ms.
    pub pressure_period_ms: u32,
    /// The transducer's full scale (its 4.5 V output), kPa gauge.
    pub pressure_full_scale_kpa: f64,
    /// Settling rule: the window the slope and spread are judged over, s.
    pub settle_window_s: f64,
    /// Settling rule: valid readings the window must hold.
    pub settle_min_samples: u32,
    /// Settling rule: give up this long after the dwell's start (the value is then flagged
    /// timed out), s.
    pub settle_timeout_s: f64,
    /// Settling rule: largest |slope| of the window's line fit, per minute, for pH, ORP (mV),
    /// EC (µS/cm), DO (mg/L), temperature (°C), in that order.
    pub settle_slope_per_min: [f64; 5],
    /// Settling rule: largest spread (standard deviation about the line fit), in the same
    /// order and units.
    pub settle_spread: [f64; 5],
    /// The probes' calibration record (dates and points), written by `pipebot probe
    /// calibrate`; relative to the config file's directory.
    pub calibration_file: PathBuf,
    /// A calibration older than this is flagged stale in every measurement, days.
    pub calibration_max_age_days: u32,
}

impl Default for ProbesConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            fitted: ["rtd", "ph", "orp", "ec", "do"].map(String::from).to_vec(),
            cycle_s: 2.0,
            reply_timeout_ms: 250,
            pressure: true,
            pressure_channel: 1,
            pressure_period_ms: 100,
            pressure_full_scale_kpa: 1000.0,
            settle_window_s: 30.0,
            settle_min_samples: 6,
            settle_timeout_s: 180.0,
            settle_slope_per_min: [0.003, 1.0, 5.0, 0.05, 0.05],
            settle_spread: [0.003, 1.0, 5.0, 0.02, 0.05],
            calibration_file: PathBuf::from("/var/lib/pipebot/probes.toml"),
            calibration_max_age_days: 30,
        }
    }
}

/// `[recorder]`: the daemon's `recorder` component, writing the topics to MCAP files.
/// Off in the compiled-in defaults (tests, `run --sim` and a desktop `pipebot run` fill no
/// disk); on in the installed /etc/pipebot/pipebot.toml, so the robot under systemd records
/// every run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Run the recorder in `pipebot run` (`--only recorder` and `run --record` run it anyway).
    pub enabled: bool,
    /// Directory of the recordings, absolute; each daemon start begins
    /// `pipebot_<UTC start>.mcap`, rotated files are `…_0002.mcap`, `…_0003.mcap`, ….
    pub dir: PathBuf,
    /// Topics to record, e.g. `["pipebot/imu", "pipebot/attitude"]`; empty: every topic.
    pub topics: Vec<String>,
    /// Start a new file after this many MB (10⁶ bytes) of messages; 0: never.
    pub rotate_mb: u64,
    /// Start a new file after this many seconds; 0: never.
    pub rotate_s: u64,
    /// Samples queued between the bus and the disk writer; overflow is dropped and counted.
    pub queue: usize,
    /// Keep the recordings in `dir` under this many MB in all: the oldest `pipebot_*.mcap`
    /// go first (the one being written never); 0: no budget. At least `rotate_mb`.
    pub keep_mb: u64,
    /// Keep this many MB free on `dir`'s file system: the oldest recordings go, and with none
    /// left the recorder stops writing (counted as `disk_full`) until space is free; 0: no
    /// floor.
    pub min_free_mb: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            dir: PathBuf::from("/var/lib/pipebot/recordings"),
            topics: Vec::new(),
            rotate_mb: 256,
            rotate_s: 600,
            queue: 4096,
            keep_mb: 0,
            min_free_mb: 0,
        }
    }
}

/// `[foxglove]`: the daemon's `foxglove` component, serving the topics live to Foxglove (or
/// any client of its WebSocket protocol); read-only. Off by default (`pipebot run --foxglove`
/// turns it on for one run); docs/foxglove.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FoxgloveConfig {
    /// Run the server in `pipebot run` (`--foxglove` and `--only foxglove` run it anyway).
    pub enabled: bool,
    /// Where to listen, `IP:port`: loopback by default (reach it over an ssh tunnel);
    /// `0.0.0.0:8765` serves every network the robot is on; port 0: any free port (logged).
    pub address: String,
    /// Topics to serve, e.g. `["pipebot/attitude", "pipebot/safety"]`; empty: every topic.
    pub topics: Vec<String>,
    /// Samples queued between the bus and the server thread; overflow is dropped and counted.
    pub queue: usize,
    /// Messages queued in the server for each client; a client further behind loses its
    /// oldest ones (the robot and the other clients never wait for it).
    pub client_backlog: usize,
}

impl Default for FoxgloveConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            address: "127.0.0.1:8765".into(),
            topics: Vec::new(),
            queue: 4096,
            client_backlog: 1024,
        }
    }
}

/// `[battery]`: the robot's battery and the load of its electronics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryConfig {
    /// Nominal voltage, V.
    pub nominal_v: f64,
    /// Usable capacity, Ah (the paper's battery gives about 3 h at 1.41 A: ~4.2 Ah).
    pub capacity_ah: f64,
    /// Internal resistance, Ω (voltage sag under load).
    pub internal_resistance_ohm: f64,
    /// Draw of the companion computer, the MCU and the sensors, W (the paper leaves it out).
    pub electronics_w: f64,
    /// Fraction of the capacity kept in reserve when judging whether a route is feasible.
    pub reserve_fraction: f64,
}

impl Default for BatteryConfig {
    fn default() -> Self {
        Self {
            nominal_v: 12.0,
            capacity_ah: 4.23,
            internal_resistance_ohm: 0.1,
            electronics_w: 4.0,
            reserve_fraction: 0.2,
        }
    }
}

/// `[calibration]`: the file `pipebot calibrate` writes; it is layered over the config file
/// (and under the environment), so what it found overrides the file's values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Calibration file, relative to the config file's directory; empty: none. A named file
    /// that does not exist yet is not an error (the robot is not calibrated).
    pub file: PathBuf,
}

/// `[bus]`: the iceoryx2 bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// Directory of iceoryx2's service and node files. The daemon and every tool must agree;
    /// under systemd it is the unit's RuntimeDirectory (`/run/pipebot`), never plain /tmp,
    /// which `ProtectSystem=strict` hides and tmp cleaners empty.
    pub root: PathBuf,
    /// Prefix of iceoryx2's shared-memory segments (`/dev/shm/<prefix>…`).
    pub prefix: String,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            root: PathBuf::from("/tmp/pipebot/bus"),
            prefix: "pipebot_".to_owned(),
        }
    }
}

/// `[log]`: where log lines go and how many.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// `tracing` filter, e.g. `info` or `info,pipebot_link=debug`; `RUST_LOG` overrides it.
    pub filter: String,
    /// Log sink: `auto` (journald when run by systemd, else stderr), `stderr`, `journald`.
    pub sink: LogSink,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            filter: "info".to_owned(),
            sink: LogSink::Auto,
        }
    }
}

/// Where log lines go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogSink {
    /// journald under systemd (`JOURNAL_STREAM` set), stderr otherwise.
    Auto,
    /// Always stderr.
    Stderr,
    /// Always journald.
    Journald,
}

/// `[supervisor]`: how components are restarted and stopped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// Restarts of a panicked component before the daemon gives up on it (and exits non-zero
    /// so systemd restarts the whole daemon).
    pub max_restarts: u32,
    /// Delay before the first restart, ms; doubles with every further restart.
    pub restart_backoff_ms: u64,
    /// Upper bound of the restart delay of a critical component (mcu, controller, watchdog,
    /// navigation), ms.
    pub restart_backoff_max_ms: u64,
    /// Upper bound of the retry delay of a non-critical component (recorder, health,
    /// console), ms: those are retried for as long as the daemon runs and never stop it.
    pub retry_backoff_max_ms: u64,
    /// Longest wait for the motors' brake to be confirmed when a critical component is
    /// given up, before the process exits anyway, ms.
    pub safe_stop_timeout_ms: u64,
    /// Time components get to stop after SIGINT/SIGTERM, ms.
    pub shutdown_timeout_ms: u64,
    /// Rate of each component's heartbeat on `pipebot/heartbeat`, Hz.
    pub heartbeat_hz: f64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            max_restarts: 3,
            restart_backoff_ms: 200,
            restart_backoff_max_ms: 5_000,
            retry_backoff_max_ms: 30_000,
            safe_stop_timeout_ms: 2_000,
            shutdown_timeout_ms: 1_000,
            heartbeat_hz: 10.0,
        }
    }
}

/// `[link]`: the serial link to the Arduino Mega.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Serial device of the MCU (the udev rule names the Mega `/dev/pipebot-mcu`).
    pub port: String,
    /// Baud rate; 250 000, 500 000, 1 000 000 and 2 000 000 are exact on the Mega's 16 MHz.
    pub baud: u32,
    /// Time to wait for the MCU's hello after opening the port, ms (the bootloader alone
    /// takes about 500 ms).
    pub hello_timeout_ms: u64,
    /// First retry delay after the port exists but fails to open, or was lost while its path
    /// stayed, ms (doubles up to the maximum). An absent path (unplugged) is not backed off:
    /// it is looked for every 50 ms and opened as soon as it is back.
    pub reconnect_backoff_ms: u64,
    /// Longest retry delay for a port that exists but fails to open, ms.
    pub reconnect_backoff_max_ms: u64,
    /// Heartbeat (clock sync round trips) rate, Hz.
    pub heartbeat_hz: f64,
    /// Rate of the MCU's status reports (battery, currents, faults), Hz.
    pub status_hz: f64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            port: "/dev/pipebot-mcu".to_owned(),
            baud: 1_000_000,
            hello_timeout_ms: 3_000,
            reconnect_backoff_ms: 250,
            reconnect_backoff_max_ms: 5_000,
            heartbeat_hz: 5.0,
            status_hz: 10.0,
        }
    }
}

/// `[imu]`: the BMI160.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuConfig {
    /// I²C address: 0x68 (104), or 0x69 (105) with SDO high.
    pub i2c_address: u8,
    /// Output data rate of accelerometer and gyro, Hz: one of 25, 50, 100, 200, 400, 800.
    pub odr_hz: u32,
    /// Accelerometer range, ±g: 2, 4, 8 or 16.
    pub accel_range_g: u32,
    /// Gyro range, ±°/s: 125, 250, 500, 1000 or 2000.
    pub gyro_range_dps: u32,
    /// Mounting of the sensor in the robot frame as roll, pitch, yaw, degrees (applied
    /// z-y-x to bring sensor axes into robot axes).
    pub mounting_rpy_deg: [f64; 3],
    /// Run the BMI160's fast offset compensation at start when the robot is at rest.
    pub fast_offset_compensation: bool,
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            i2c_address: 0x68,
            odr_hz: 200,
            accel_range_g: 4,
            gyro_range_dps: 500,
            mounting_rpy_deg: [0.0; 3],
            fast_offset_compensation: true,
        }
    }
}

/// `[attitude]`: the Mahony attitude filter fed by the IMU.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttitudeConfig {
    /// Proportional gain on the accelerometer error, rad/s per unit error.
    pub kp: f64,
    /// Integral gain (gyro bias tracking while moving), 1/s²; 0 (off) by default: it learns a
    /// bend's accelerations as a heading drift (docs/attitude-rest.md).
    pub ki: f64,
    /// Time constant of the gyro bias low-pass while stationary, s.
    pub bias_tau_s: f64,
    /// Time constant of the gyro bias about y and z read from the wheels while driving, s of
    /// accepted driving; 0 switches it off (docs/attitude-rest.md).
    pub wheel_bias_tau_s: f64,
    /// The accelerometer correction is skipped while |‖a‖ − g| exceeds this, m/s².
    pub accel_reject_m_s2: f64,
    /// Rest detector: largest ‖ω − bias‖, rad/s.
    pub stationary_gyro_tol_rad_s: f64,
    /// Rest detector: largest |‖a‖ − g|, m/s² (wide enough for the BMI160's ±40 mg zero-g offset).
    pub stationary_accel_tol_m_s2: f64,
}

impl Default for AttitudeConfig {
    fn default() -> Self {
        Self {
            kp: 1.0,
            ki: 0.0,
            bias_tau_s: 300.0,
            wheel_bias_tau_s: 100.0,
            accel_reject_m_s2: 2.5,
            stationary_gyro_tol_rad_s: 0.03,
            stationary_accel_tol_m_s2: 0.8,
        }
    }
}

impl Config {
    /// Samples the attitude filter averages at rest for its initial alignment: 0.5 s of the
    /// IMU's output data rate, at least one. The watchdog's patience with an estimate not yet
    /// valid follows from it, so both read it here.
    pub fn attitude_align_samples(&self) -> u32 {
        ((0.5 * f64::from(self.imu.odr_hz.max(1))).round() as u32).max(1)
    }

    /// How long the attitude filter's initial alignment takes, s
    /// ([`Config::attitude_align_samples`] at the IMU's output data rate).
    pub fn attitude_align_s(&self) -> f64 {
        f64::from(self.attitude_align_samples()) / f64::from(self.imu.odr_hz.max(1))
    }
}

/// `[sonar]`: the forward rangefinder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SonarConfig {
    /// Sensor model; only `hcsr04` today (it does not work under water).
    pub kind: RangeSensorKind,
    /// Measurement period, ms (the HC-SR04 needs at least 60).
    pub period_ms: u32,
    /// Echo timeout after which the MCU reports "no echo", µs (the sensor's own is ~38 000).
    pub echo_timeout_us: u32,
    /// Medium between sensor and wall, which sets the speed of sound.
    pub medium: Medium,
    /// Temperature of the medium, °C.
    pub temperature_c: f64,
    /// Shortest distance the sensor measures, m (HC-SR04: 0.02).
    pub min_range_m: f64,
    /// Longest distance the sensor measures, m (HC-SR04: 4.0).
    pub max_range_m: f64,
}

/// Rangefinder models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RangeSensorKind {
    /// The HC-SR04 ultrasonic module (air only).
    Hcsr04,
}

impl Default for SonarConfig {
    fn default() -> Self {
        Self {
            kind: RangeSensorKind::Hcsr04,
            min_range_m: 0.02,
            max_range_m: 4.0,
            period_ms: 60,
            echo_timeout_us: 38_000,
            medium: Medium::Air,
            temperature_c: 20.0,
        }
    }
}

/// What the rangefinder's sound travels through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Medium {
    /// Air: c ≈ 331.3 + 0.606·T m/s (a dry test pipe, as in the paper).
    Air,
    /// Fresh water: c ≈ 1481 m/s at 20 °C (needs an underwater sensor; not the HC-SR04).
    Water,
}

impl SonarConfig {
    /// Speed of sound in the configured medium, m/s.
    pub fn sound_speed_m_s(&self) -> f64 {
        match self.medium {
            Medium::Air => 331.3 + 0.606 * self.temperature_c,
            // Marczak's fit for fresh water, good to ~0.1 m/s over 0–95 °C; 1481 at 20 °C.
            Medium::Water => {
                let t = self.temperature_c;
                1402.385 + 5.038813 * t - 5.799136e-2 * t * t + 3.287156e-4 * t.powi(3)
                    - 1.398845e-6 * t.powi(4)
                    + 2.787860e-9 * t.powi(5)
            }
        }
    }
}

/// `[robot]`: the physical robot (defaults: the paper's table A.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// This robot's name in a fleet, written into its recordings and reports: 1 to 32
    /// characters of a-z, A-Z, 0-9, '_', '-'; empty: the computer's host name
    /// ([`crate::Config::robot_id`]).
    pub id: String,
    /// Total mass, kg.
    pub mass_kg: f64,
    /// Moment of inertia about the robot's y axis, kg·m².
    pub iyy_kg_m2: f64,
    /// Moment of inertia about the robot's z axis, kg·m².
    pub izz_kg_m2: f64,
    /// Radius of the central hub where the arms are hinged, m.
    pub hub_radius_m: f64,
    /// Length of each arm from hinge to wheel axle, m.
    pub arm_length_m: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Smallest pipe inner diameter the arms reach, m (9 in).
    pub min_pipe_diameter_m: f64,
    /// Largest pipe inner diameter the arms reach, m (20 in).
    pub max_pipe_diameter_m: f64,
    /// Encoder pulses per motor revolution per channel (x4 decoding gives four times this).
    pub encoder_ppr: u32,
    /// Gear ratio between motor and wheel.
    pub gear_ratio: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            id: String::new(),
            mass_kg: 2.23,
            iyy_kg_m2: 0.0126,
            izz_kg_m2: 0.0093,
            hub_radius_m: 0.045,
            arm_length_m: 0.17,
            wheel_radius_m: 0.05,
            min_pipe_diameter_m: 0.2286,
            max_pipe_diameter_m: 0.508,
            encoder_ppr: 11,
            gear_ratio: 34.0,
        }
    }
}

/// `[motor]`: encoders and L298N bridges, and the safety gate in front of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorConfig {
    /// Encoder report rate, Hz (`pipebot/wheels` is published at this rate).
    pub encoder_rate_hz: f64,
    /// Voltage the L298N loses between battery and motor, V (about 2 V at 1 A).
    pub bridge_drop_v: f64,
    /// Largest PWM duty the driver sends, 0–1.
    pub max_duty: f64,
    /// Drive direction of each motor: +1, or −1 for a motor whose leads are swapped (a positive
    /// voltage turns its wheel backwards); written by `pipebot calibrate`.
    pub polarity: [i8; 3],
    /// Counting direction of each encoder: +1, or −1 for an encoder that counts down when its
    /// wheel drives the robot forward.
    pub encoder_polarity: [i8; 3],
    /// Wiring faults `pipebot calibrate` found and could not correct (a motor that did not turn
    /// its wheel, or turned another one); the motor driver refuses to arm while any is set.
    pub wiring_fault: [bool; 3],
    /// A motor command older than this is stale and the driver brakes, ms (two control
    /// periods at 200 Hz).
    pub command_timeout_ms: f64,
    /// An "armed" safety state older than this is stale and the driver brakes, ms.
    pub safety_timeout_ms: f64,
    /// Arm without a watchdog on `pipebot/safety` (bench tests only; never on a robot in a
    /// pipe: a dead controller is then still caught by the command timeout, a dead watchdog
    /// is not).
    pub arm_without_watchdog: bool,
    /// Whether the L298N current-sense pins are wired to the MCU's ADC; otherwise currents
    /// are estimated from the motor model.
    pub current_sense: bool,
    /// Motor torque constant `k_t`, N·m/A (equal to the back-EMF constant in V·s/rad), motor
    /// side of the gear.
    pub torque_constant_nm_per_a: f64,
    /// Motor terminal (winding) resistance, Ω.
    pub winding_resistance_ohm: f64,
    /// Gear efficiency η, 0 < η ≤ 1 (multiplies the torque through the gear).
    pub gear_efficiency: f64,
}

impl Default for MotorConfig {
    fn default() -> Self {
        Self {
            encoder_rate_hz: 200.0,
            bridge_drop_v: 2.0,
            max_duty: 1.0,
            polarity: [1, 1, 1],
            encoder_polarity: [1, 1, 1],
            wiring_fault: [false; 3],
            command_timeout_ms: 10.0,
            safety_timeout_ms: 100.0,
            arm_without_watchdog: false,
            current_sense: false,
            torque_constant_nm_per_a: 0.0272,
            winding_resistance_ohm: 5.84,
            gear_efficiency: 1.0,
        }
    }
}

/// `[sim]`: the virtual MCU and the plant behind it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// How much faster the virtual MCU's crystal runs than the host clock, ppm.
    pub clock_drift_ppm: f64,
    /// The virtual MCU's µs clock at start (so its time does not start at the host's).
    pub clock_start_us: u32,
    /// Pace the virtual MCU's bytes at the link's baud rate (a pty ignores baud).
    pub pace_bytes: bool,
    /// Battery voltage of the plant, V.
    pub battery_v: f64,
    /// Distance from the robot to the wall ahead at start (the simple plant's straight
    /// pipe), m.
    pub wall_distance_m: f64,
    /// Time constant of the simple plant's wheel speed response to voltage, s.
    pub wheel_time_constant_s: f64,
    /// Wheel speed per volt at steady state of the simple plant, rad/s per V.
    pub wheel_speed_per_volt: f64,
    /// Seed of the physical plant's noise, IMU bias, sonar dropouts and map error (one seed:
    /// the same run twice).
    pub seed: u64,
    /// Standard deviation of the true straights' lengths against the map, as a fraction
    /// (real maps are inaccurate); 0: the map is the truth.
    pub map_error_fraction: f64,
    /// Steps and debris on the pipe floor that the map does not know, at true arc lengths.
    pub obstacles: Vec<SimObstacle>,
    /// How far the plant's true inertias are off the nominal `[robot]` values, as a fraction
    /// (+0.2: 20 % heavier), so the controller is never tested against its own design model.
    pub inertia_error_fraction: f64,
    /// Delay between a motor output and its effect in the plant, s (loop delay).
    pub actuation_delay_s: f64,
    /// Fault injection for the tests: the driver (control) thread hangs this long after it
    /// starts, s (0: never). A hung control loop must stop the systemd watchdog's pets.
    pub fault_hang_control_after_s: f64,
    /// Fault injection for the tests: the component the two faults below hit (`""`: none).
    pub fault_component: String,
    /// Fault injection for the tests: `fault_component`'s loop hangs (stops ticking) this long
    /// after the daemon starts, s (0: never).
    pub fault_hang_after_s: f64,
    /// Fault injection for the tests: `fault_component` fails this long after the daemon
    /// starts, and again at every restart, s (0: never).
    pub fault_fail_after_s: f64,
    /// The water along the simulated route, which the emulated probes sense.
    pub water: SimWaterConfig,
}

/// `[sim.water]`: the true water chemistry along the simulated route (the emulated EZO
/// probes settle towards it), and probe faults to inject.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimWaterConfig {
    /// pH outside every plume.
    pub ph: f64,
    /// ORP outside every plume, mV.
    pub orp_mv: f64,
    /// Conductivity at 25 °C outside every plume, µS/cm.
    pub ec_us_cm: f64,
    /// Dissolved oxygen outside every plume, mg/L.
    pub do_mg_l: f64,
    /// Water temperature, °C.
    pub temp_c: f64,
    /// Stretches of different water (a loss of disinfectant residual: high conductivity, low
    /// ORP), by true arc length.
    pub plumes: Vec<SimPlume>,
    /// Probes to foul (they drift and never settle), by key (`ph`, `orp`, `ec`, `do`, `rtd`).
    pub fouled: Vec<String>,
    /// Probes absent from the bus (their address NACKs), by key.
    pub absent: Vec<String>,
}

impl Default for SimWaterConfig {
    /// Chlorinated drinking water in a main: pH 7.4, ORP 650 mV, 450 µS/cm, 9.5 mg/L, 12 °C.
    fn default() -> Self {
        Self {
            ph: 7.4,
            orp_mv: 650.0,
            ec_us_cm: 450.0,
            do_mg_l: 9.5,
            temp_c: 12.0,
            plumes: Vec::new(),
            fouled: Vec::new(),
            absent: Vec::new(),
        }
    }
}

/// A plume in the simulated water.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimPlume {
    /// True arc length where it begins, m.
    pub start_m: f64,
    /// True arc length where it ends, m.
    pub end_m: f64,
    /// Length of each blended edge, m.
    #[serde(default = "default_ramp_m")]
    pub ramp_m: f64,
    /// Conductivity at 25 °C inside, µS/cm.
    pub ec_us_cm: f64,
    /// ORP inside, mV.
    pub orp_mv: f64,
}

fn default_ramp_m() -> f64 {
    2.0
}

/// A step or debris in the simulated pipe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimObstacle {
    /// True arc length of its face from the insertion point, m.
    pub at_m: f64,
    /// Height above the pipe wall, m (a step of the wheel radius or more cannot be climbed).
    pub height_m: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            clock_drift_ppm: 200.0,
            clock_start_us: 4_000_000_000,
            pace_bytes: true,
            battery_v: 12.0,
            wall_distance_m: 3.0,
            wheel_time_constant_s: 0.05,
            wheel_speed_per_volt: 1.0,
            seed: 0x5EED,
            map_error_fraction: 0.03,
            obstacles: Vec::new(),
            inertia_error_fraction: 0.15,
            actuation_delay_s: 0.002,
            fault_hang_control_after_s: 0.0,
            fault_component: String::new(),
            fault_hang_after_s: 0.0,
            fault_fail_after_s: 0.0,
            water: SimWaterConfig::default(),
        }
    }
}

/// `[control]`: the motion control loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Control loop rate, Hz (runs on IMU samples, so at most the IMU's ODR).
    pub rate_hz: f64,
    /// Largest motor voltage the controller commands, V.
    pub max_voltage_v: f64,
    /// Diagonal of the LQR state weight Q on [φ, φ̇, ψ, ψ̇], per rad² and per (rad/s)².
    pub lqr_q: [f64; 4],
    /// Diagonal of the LQR input weight R on the three wheel torques, per (N·m)².
    pub lqr_r: [f64; 3],
    /// Phase-2 speed PID (common-mode speed), proportional gain, V per m/s.
    pub speed_kp: f64,
    /// Phase-2 speed PID, integral gain, V per m (of integrated speed error).
    pub speed_ki: f64,
    /// Phase-2 speed PID, derivative gain, V·s²/m (V per m/s²).
    pub speed_kd: f64,
    /// Time constant of the low-pass on the speed PID's derivative (taken on the
    /// measurement), s; 0: no filter.
    pub speed_derivative_tau_s: f64,
    /// Slope limit of the speed reference, m/s².
    pub max_accel_m_s2: f64,
    /// Phase-1 position hold (common mode), proportional gain, V per m.
    pub hold_kp: f64,
    /// Phase-1 position hold, integral gain, V per m·s.
    pub hold_ki: f64,
    /// Phase-1 position hold, derivative gain, V per m/s.
    pub hold_kd: f64,
    /// Phase-3 wheel-speed assignment in bends: `exact` or `table6`.
    pub steering: Steering,
    /// Phase-3 differential wheel-speed feedback gain, N·m per rad/s.
    pub steer_speed_gain_nm_s: f64,
    /// Phase 3: the turn is complete within this of the target rotation, °.
    pub steer_tolerance_deg: f64,
    /// Phase 3 reports "no progress" when the rotation has not advanced for this long, s.
    pub steer_no_progress_s: f64,
    /// Largest differential wheel torque the LQR stabiliser asks, N·m.
    pub lqr_torque_limit_nm: f64,
}

/// How phase 3 assigns the wheel speeds in a bend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Steering {
    /// From each wheel's contact radius about the bend centre.
    Exact,
    /// The paper's table 6 rule.
    Table6,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            rate_hz: 200.0,
            max_voltage_v: 12.0,
            lqr_q: [1.0, 0.005, 1.0, 0.005],
            lqr_r: [1.0, 1.0, 1.0],
            // The paper's table B.1.
            speed_kp: 8.7313,
            speed_ki: 322.416,
            speed_kd: 0.0073,
            speed_derivative_tau_s: 0.02,
            max_accel_m_s2: 0.5,
            hold_kp: 200.0,
            hold_ki: 400.0,
            hold_kd: 0.0,
            steering: Steering::Exact,
            steer_speed_gain_nm_s: 0.02,
            steer_tolerance_deg: 3.0,
            steer_no_progress_s: 3.0,
            lqr_torque_limit_nm: 0.44,
        }
    }
}

/// `[route]`: the route map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RouteConfig {
    /// Route map file (TOML, see schemas/route); a relative path is relative to the config
    /// file's directory. Empty: no mission (the compiled-in default).
    pub map: PathBuf,
}

impl Default for RouteConfig {
    fn default() -> Self {
        Self {
            map: PathBuf::new(),
        }
    }
}

/// How the localizer's particles start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LocalizerInit {
    /// At the insertion point A with `init_std_m`.
    Insertion,
    /// Uniform over the first segment (position unknown).
    Global,
}

/// `[localizer]`: the particle filter over arc length along the route.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalizerConfig {
    /// Rate of the navigation thread's step, Hz: the wheel and range reports since the last
    /// step in stamp order, then one estimate on `pipebot/pose` and one navigator step.
    pub rate_hz: f64,
    /// Number of particles (2000 suits a Raspberry Pi class CPU at the wheel rate).
    pub particles: u32,
    /// Seed of the filter's random numbers (the same seed and inputs: the same estimate).
    pub seed: u64,
    /// Where the particles start.
    pub init: LocalizerInit,
    /// Spread of the start at the insertion point, m.
    pub init_std_m: f64,
    /// Odometry noise: standard deviation per metre travelled (wheel slip), fraction.
    pub slip_noise_fraction: f64,
    /// How far the map's straights may be off, as a fraction of their length (the filter
    /// keeps at least this uncertainty on odometry alone).
    pub map_error_fraction: f64,
    /// Resample when the effective sample size falls below this fraction of the particles.
    pub resample_ess_fraction: f64,
    /// The estimate counts as converged below this standard deviation, m.
    pub converged_std_m: f64,
    /// Beam model: standard deviation of a hit around the expected range, m.
    pub sigma_hit_m: f64,
    /// Beam model: weight of a hit.
    pub z_hit: f64,
    /// Beam model: weight of an unexpected short reading (debris, a step).
    pub z_short: f64,
    /// Beam model: weight of a max-range reading (no echo).
    pub z_max: f64,
    /// Beam model: weight of a random reading.
    pub z_rand: f64,
    /// Beam model: rate of the short readings' exponential, 1/m.
    pub lambda_short: f64,
    /// Consecutive range updates with a mean likelihood below `lost_likelihood` before the
    /// estimate is declared lost (kidnapped) and recovered.
    pub lost_after: u32,
    /// Mean measurement likelihood below which an update counts toward `lost_after`.
    pub lost_likelihood: f64,
}

impl Default for LocalizerConfig {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            particles: 2000,
            seed: 1,
            init: LocalizerInit::Insertion,
            init_std_m: 0.02,
            slip_noise_fraction: 0.01,
            map_error_fraction: 0.05,
            resample_ess_fraction: 0.5,
            converged_std_m: 0.05,
            sigma_hit_m: 0.02,
            z_hit: 0.8,
            z_short: 0.05,
            z_max: 0.05,
            z_rand: 0.1,
            lambda_short: 1.0,
            lost_after: 5,
            lost_likelihood: 0.05,
        }
    }
}

/// `[mission]`: the navigator's mission from A to B.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionConfig {
    /// Speed along straights, m/s.
    pub speed_m_s: f64,
    /// Speed through bends and T-junctions (phase 3), m/s (the paper: 10 in/s).
    pub steer_speed_m_s: f64,
    /// Speed for the last approach to a stop mark, m/s.
    pub approach_speed_m_s: f64,
    /// Distance before a stop mark where the approach speed begins, m.
    pub approach_distance_m: f64,
    /// Latency from a wheel or range measurement to the motors acting on it, s (the navigator
    /// stops this much earlier at speed).
    pub latency_s: f64,
    /// Start the configured route's mission when the daemon starts (`run --sim` does).
    pub autostart: bool,
    /// Cap on each dwell, s (0: as the map says); the simulated default network uses short
    /// dwells anyway.
    pub max_dwell_s: f64,
    /// A stop is made only once the estimate's standard deviation is below this, m; with a
    /// larger one the robot creeps at the approach speed until it is (or passes the mark).
    pub stop_std_m: f64,
    /// Fraction of the supply voltage the common mode may use while cruising, 0–1; the rest is
    /// the torque a recovery retry has in hand.
    pub cruise_effort: f64,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            speed_m_s: 0.2,
            steer_speed_m_s: 0.254,
            approach_speed_m_s: 0.05,
            approach_distance_m: 0.1,
            latency_s: 0.02,
            autostart: false,
            max_dwell_s: 0.0,
            stop_std_m: 0.05,
            cruise_effort: 0.8,
        }
    }
}

/// What the watchdog does when a failsafe trips.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FailsafeAction {
    /// Flag it in `pipebot/safety` and log it; keep going.
    Warn,
    /// Brake (mode `Fault`) and pause the mission; resume by itself once the cause clears.
    Pause,
    /// Safe stop: brake, raise the alarm, fail the mission with the reason and position.
    SafeStop,
    /// Battery only (`on_battery`): end the inspection and drive to the nearer exit — back to
    /// the insertion point A in reverse, through the bends and tees behind, or on to B with
    /// the remaining measurements skipped.
    Return,
}

/// `[watchdog]`: arming of the motors, stuck-robot detection and recovery, failsafes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogConfig {
    /// Rate of `pipebot/safety`, Hz (the motor driver's `safety_timeout_ms` must cover at
    /// least two periods).
    pub rate_hz: f64,
    /// Time after start-up before missing components and sensors count as faults, s.
    pub startup_grace_s: f64,
    /// Bench work only: arm the motors with no mission active (the mode `pipebot/safety`
    /// shows as `SAFETY_FLAG_MANUAL`). Off, the motors are armed only while a mission runs.
    pub manual: bool,
    /// Components whose heartbeat must stay fresh (names as in `pipebot run --only`; a
    /// component not running in any process counts as dead once the grace has passed).
    pub components: Vec<String>,
    /// A heartbeat older than this counts as a dead component, s.
    pub heartbeat_timeout_s: f64,
    /// What a dead component does.
    pub on_component_dead: FailsafeAction,

    /// Stall: a wheel commanded at least this voltage, V …
    pub stall_min_volts: f64,
    /// … turning slower than this, rad/s …
    pub stall_max_speed_rad_s: f64,
    /// … drawing at least this current (measured, or estimated from the motor model), A …
    pub stall_current_a: f64,
    /// … for this long, s.
    pub stall_time_s: f64,
    /// Slip: the wheels' odometry speed at least this, m/s …
    pub slip_min_speed_m_s: f64,
    /// … while the rangefinder's range to the wall ahead closes at less than this fraction of
    /// it …
    pub slip_progress_fraction: f64,
    /// … for this long, s.
    pub slip_time_s: f64,
    /// No progress: a travelling mission that advanced less than `no_progress_m` …
    pub no_progress_m: f64,
    /// … in this long, s.
    pub no_progress_s: f64,

    /// Recovery attempts before a safe stop.
    pub max_attempts: u32,
    /// Stabilised pause before each attempt (doubled after every failed one), s.
    pub settle_s: f64,
    /// Distance to back off before a retry, m.
    pub back_off_m: f64,
    /// Speed of the back-off and of the rocking, m/s.
    pub back_off_speed_m_s: f64,
    /// Speed of a retry, m/s.
    pub retry_speed_m_s: f64,
    /// Effort of a retry and of the rocking (fraction of the supply voltage), 0–1.
    pub retry_effort: f64,
    /// A retry has freed the robot once it is this far past the place it got stuck, m.
    pub retry_clear_m: f64,
    /// Longest one recovery step may take before the attempt counts as failed, s.
    pub step_timeout_s: f64,
    /// From this attempt on, rock before retrying (1: always; above max_attempts: never).
    pub rock_from_attempt: u32,
    /// Rocking: back-and-forth strokes.
    pub rock_strokes: u32,
    /// Rocking: length of one stroke, m.
    pub rock_stroke_m: f64,

    /// Serial link down.
    pub on_link_down: FailsafeAction,
    /// MCU reset (a new boot counter).
    pub on_mcu_reset: FailsafeAction,
    /// The link must be up this long after a reset or a reconnect before the fault clears, s.
    pub link_settle_s: f64,
    /// IMU frozen or saturated for longer than `imu_fault_s`, or silent that long.
    pub on_imu_fault: FailsafeAction,
    /// How long IMU samples may be frozen, saturated or missing, s.
    pub imu_fault_s: f64,
    /// No echo from the rangefinder for longer than `range_silent_s`.
    pub on_range_silent: FailsafeAction,
    /// How long the rangefinder may stay without a valid echo, s.
    pub range_silent_s: f64,
    /// One wheel's encoder silent while the other two turn.
    pub on_encoder_dropout: FailsafeAction,
    /// How long one encoder may stay silent while the other two turn, s.
    pub encoder_dropout_s: f64,
    /// Attitude (|φ| or |ψ| of the stabiliser) beyond `attitude_limit_deg`.
    pub on_attitude: FailsafeAction,
    /// Largest |φ| or |ψ| before the attitude failsafe trips, °.
    pub attitude_limit_deg: f64,
    /// How long the attitude may stay beyond the limit, s.
    pub attitude_time_s: f64,
    /// Remaining battery range below the distance back to the insertion point plus margin
    /// (`return` allowed here only).
    pub on_battery: FailsafeAction,
    /// Margin on the distance back, as a fraction of it.
    pub battery_margin_fraction: f64,
    /// Distance over which the energy per metre is learned before the battery failsafe
    /// judges, m (until then the planner's nominal figure is used).
    pub battery_learn_m: f64,
    /// Nominal energy per metre of travel before one has been measured, Wh/m.
    pub battery_nominal_wh_per_m: f64,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            startup_grace_s: 3.0,
            manual: false,
            components: vec!["mcu".to_owned(), "navigation".to_owned()],
            heartbeat_timeout_s: 0.5,
            on_component_dead: FailsafeAction::Pause,
            stall_min_volts: 2.0,
            stall_max_speed_rad_s: 1.0,
            stall_current_a: 0.5,
            stall_time_s: 0.5,
            slip_min_speed_m_s: 0.02,
            slip_progress_fraction: 0.3,
            slip_time_s: 0.6,
            no_progress_m: 0.05,
            no_progress_s: 30.0,
            max_attempts: 2,
            settle_s: 0.3,
            back_off_m: 0.05,
            back_off_speed_m_s: 0.1,
            retry_speed_m_s: 0.1,
            retry_effort: 1.0,
            retry_clear_m: 0.05,
            step_timeout_s: 1.5,
            rock_from_attempt: 2,
            rock_strokes: 1,
            rock_stroke_m: 0.02,
            on_link_down: FailsafeAction::Pause,
            on_mcu_reset: FailsafeAction::Pause,
            link_settle_s: 0.5,
            on_imu_fault: FailsafeAction::SafeStop,
            imu_fault_s: 0.2,
            on_range_silent: FailsafeAction::Warn,
            range_silent_s: 10.0,
            on_encoder_dropout: FailsafeAction::SafeStop,
            encoder_dropout_s: 0.5,
            on_attitude: FailsafeAction::SafeStop,
            attitude_limit_deg: 30.0,
            attitude_time_s: 0.5,
            on_battery: FailsafeAction::SafeStop,
            battery_margin_fraction: 0.2,
            battery_learn_m: 1.0,
            battery_nominal_wh_per_m: 0.003,
        }
    }
}

/// `[realtime]`: SCHED_FIFO priorities and CPU affinity of the daemon's threads by class
/// (driver thread, controller, the others), locked memory and pre-faulted stacks. Where the
/// system refuses (no CAP_SYS_NICE and RLIMIT_RTPRIO too low, RLIMIT_MEMLOCK limited) the
/// daemon warns once per kind and runs with normal scheduling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Apply the settings below; off: every thread normal (SCHED_OTHER), nothing locked.
    pub enabled: bool,
    /// SCHED_FIFO priority of the driver thread (`mcu`: serial link, drivers, attitude and
    /// the controller when it runs in the same process), 1–99.
    pub driver_priority: u8,
    /// SCHED_FIFO priority of the controller in a thread of its own (`--only controller`),
    /// 1–99.
    pub controller_priority: u8,
    /// SCHED_FIFO priority of the watchdog's thread (it arms the motors at 50 Hz; late by
    /// `motor.safety_timeout_ms`, the robot brakes), 1–99; 0: normal scheduling. Its CPUs are
    /// `other_cpus`.
    pub watchdog_priority: u8,
    /// SCHED_FIFO priority of every other component thread, 1–99; 0: normal scheduling.
    pub other_priority: u8,
    /// CPUs (numbers as in /proc/cpuinfo) the driver thread may run on; empty: any.
    pub driver_cpus: Vec<u16>,
    /// CPUs the controller thread may run on; empty: any.
    pub controller_cpus: Vec<u16>,
    /// CPUs the other component threads may run on; empty: any.
    pub other_cpus: Vec<u16>,
    /// Lock the daemon's memory, present and future (`mlockall(MCL_CURRENT | MCL_FUTURE)`),
    /// so the control loop never waits for a page to be read back in.
    pub lock_memory: bool,
    /// Stack touched in each real-time thread before its component runs, so its first
    /// deep call does not page-fault, KiB (at most 1024; the threads' stacks are 2 MiB).
    pub prefault_stack_kib: u32,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            driver_priority: 80,
            controller_priority: 75,
            watchdog_priority: 70,
            other_priority: 0,
            driver_cpus: Vec::new(),
            controller_cpus: Vec::new(),
            other_cpus: Vec::new(),
            lock_memory: true,
            prefault_stack_kib: 256,
        }
    }
}
