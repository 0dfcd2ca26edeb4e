//! The documented range of every numeric key of the model (docs/configuration-bounds.md is
//! this table): finite at both ends, so no NaN, infinity or 1e308 reaches the state. The check
//! walks the configuration's numeric values ([`crate::leaves`]), so a key added to the model
//! without an entry here is refused by [`crate::Config::validate`] on the defaults themselves.

use crate::leaves::Number;

/// One end of a key's range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Limit {
    /// The value may equal it.
    Incl(f64),
    /// The value must stay strictly inside it.
    Excl(f64),
}

/// The range of one numeric key, with its unit and the reason for its ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyBounds {
    /// Dotted key; `[]` stands for any array index (`control.lqr_q[]`).
    pub key: &'static str,
    /// Lower end.
    pub min: Limit,
    /// Upper end.
    pub max: Limit,
    /// Unit as shown to the operator; empty for a plain number.
    pub unit: &'static str,
    /// Why the range is what it is, for the documentation.
    pub why: &'static str,
}

use Limit::{Excl as E, Incl as I};

/// The largest integer a TOML file can hold (and `check-config` print).
const TOML_INT_MAX: f64 = i64::MAX as f64;

const fn k(
    key: &'static str,
    min: Limit,
    max: Limit,
    unit: &'static str,
    why: &'static str,
) -> KeyBounds {
    KeyBounds {
        key,
        min,
        max,
        unit,
        why,
    }
}

/// Every numeric key of the model and its range.
#[rustfmt::skip]
pub static BOUNDS: &[KeyBounds] = &[
    // [supervisor]
    k("supervisor.max_restarts", I(0.0), I(100.0), "", "a component failing 100 times is not coming back"),
    k("supervisor.restart_backoff_ms", I(1.0), I(60_000.0), "ms", "1 ms (tests) to a minute"),
    k("supervisor.restart_backoff_max_ms", I(1.0), I(3_600_000.0), "ms", "at most an hour between restarts; at least restart_backoff_ms"),
    k("supervisor.retry_backoff_max_ms", I(1.0), I(3_600_000.0), "ms", "at most an hour between retries; at least restart_backoff_ms"),
    k("supervisor.safe_stop_timeout_ms", I(100.0), I(30_000.0), "ms", "the brake is confirmed within a few status periods; longer only delays the exit"),
    k("supervisor.shutdown_timeout_ms", I(50.0), I(10_000.0), "ms", "within systemd's TimeoutStopSec (10 s)"),
    k("supervisor.heartbeat_hz", I(0.5), I(100.0), "Hz", "the watchdog's heartbeat_timeout_s needs a few beats; above 100 Hz only loads the bus"),
    // [link]
    k("link.baud", I(250_000.0), I(2_000_000.0), "baud", "one of the exact Mega rates 250 000, 500 000, 1 000 000, 2 000 000"),
    k("link.hello_timeout_ms", I(600.0), I(60_000.0), "ms", "the Mega's bootloader alone takes about 500 ms"),
    k("link.reconnect_backoff_ms", I(10.0), I(60_000.0), "ms", "no busy loop on a port that fails to open"),
    k("link.reconnect_backoff_max_ms", I(10.0), I(3_600_000.0), "ms", "at most an hour between attempts; at least reconnect_backoff_ms"),
    k("link.heartbeat_hz", I(0.1), I(50.0), "Hz", "clock sync needs a round trip now and then; 50 Hz already costs link bandwidth"),
    k("link.status_hz", I(0.5), I(100.0), "Hz", "battery and fault reports; the MCU's status period is in ms"),
    // [imu]
    k("imu.i2c_address", I(104.0), I(105.0), "", "a BMI160 answers at 0x68 or 0x69"),
    k("imu.odr_hz", I(25.0), I(800.0), "Hz", "one of 25, 50, 100, 200, 400, 800 (the MCU streams at most 1 kHz)"),
    k("imu.accel_range_g", I(2.0), I(16.0), "g", "one of 2, 4, 8, 16 (the BMI160's ranges)"),
    k("imu.gyro_range_dps", I(125.0), I(2000.0), "°/s", "one of 125, 250, 500, 1000, 2000 (the BMI160's ranges)"),
    k("imu.mounting_rpy_deg[]", I(-360.0), I(360.0), "°", "one turn either way"),
    // [attitude]
    k("attitude.kp", I(0.0), I(50.0), "rad/s", "Mahony gains are 0.5 to 10; kp·dt stays below 1 at 50 Hz and up"),
    k("attitude.ki", I(0.0), I(10.0), "1/s²", "0 (off) by default; bias tracking is slow: at most 0.1"),
    k("attitude.bias_tau_s", I(0.01), I(3600.0), "s", "one sample at 100 Hz to an hour"),
    k("attitude.wheel_bias_tau_s", I(0.0), I(3600.0), "s", "0 (off) or up to an hour of driving"),
    k("attitude.accel_reject_m_s2", I(0.01), I(20.0), "m/s²", "up to 2 g of disturbance"),
    k("attitude.stationary_gyro_tol_rad_s", I(0.001), I(1.0), "rad/s", "above the BMI160's noise, below any real motion"),
    k("attitude.stationary_accel_tol_m_s2", I(0.01), I(5.0), "m/s²", "above the zero-g offset, below half a g"),
    // [sonar]
    k("sonar.period_ms", I(60.0), I(10_000.0), "ms", "the HC-SR04 needs 60 ms between pings; 10 s is as good as none"),
    k("sonar.echo_timeout_us", I(1_000.0), I(60_000.0), "µs", "the sensor's own timeout is about 38 000 µs"),
    k("sonar.temperature_c", I(-20.0), I(60.0), "°C", "water mains in service, and a test pipe in the sun"),
    k("sonar.min_range_m", I(0.0), I(1.0), "m", "HC-SR04: 0.02 m"),
    k("sonar.max_range_m", I(0.1), I(50.0), "m", "HC-SR04: 4 m; underwater sensors reach tens of metres"),
    // [robot]
    k("robot.mass_kg", I(0.1), I(50.0), "kg", "a robot that fits a 9 to 20 in pipe (the paper's: 2.23 kg)"),
    k("robot.iyy_kg_m2", I(1e-5), I(10.0), "kg·m²", "around the paper's 0.0126"),
    k("robot.izz_kg_m2", I(1e-5), I(10.0), "kg·m²", "around the paper's 0.0093"),
    k("robot.hub_radius_m", I(0.005), I(0.5), "m", "fits inside a 1 m pipe"),
    k("robot.arm_length_m", I(0.01), I(1.0), "m", "fits inside a 2 m pipe"),
    k("robot.wheel_radius_m", I(0.005), I(0.3), "m", "fits inside the pipe"),
    k("robot.min_pipe_diameter_m", I(0.05), I(2.0), "m", "water mains from 2 in to 2 m"),
    k("robot.max_pipe_diameter_m", I(0.05), I(2.0), "m", "water mains from 2 in to 2 m"),
    k("robot.encoder_ppr", I(1.0), I(10_000.0), "", "pulses per motor revolution (the paper's: 11)"),
    k("robot.gear_ratio", I(1.0), I(1000.0), "", "direct drive to a 1000:1 gearbox"),
    // [motor]
    k("motor.encoder_rate_hz", I(10.0), I(1000.0), "Hz", "the MCU's encoder report period is at least 1 ms"),
    k("motor.bridge_drop_v", I(0.0), I(5.0), "V", "the L298N loses about 2 V"),
    k("motor.max_duty", I(0.0), I(1.0), "", "a PWM duty"),
    k("motor.polarity[]", I(-1.0), I(1.0), "", "+1 or -1"),
    k("motor.encoder_polarity[]", I(-1.0), I(1.0), "", "+1 or -1"),
    k("motor.command_timeout_ms", I(1.0), I(1000.0), "ms", "at least one control period; a second of a stale command is already too long"),
    k("motor.safety_timeout_ms", I(10.0), I(2000.0), "ms", "at least two safety periods at the highest watchdog rate"),
    k("motor.torque_constant_nm_per_a", I(1e-4), I(1.0), "N·m/A", "small DC gear motors: 0.005 to 0.1 (the paper's: 0.0272)"),
    k("motor.winding_resistance_ohm", I(0.01), I(1000.0), "Ω", "the paper's motor: 5.84 Ω"),
    k("motor.gear_efficiency", E(0.0), I(1.0), "", "an efficiency"),
    // [control]
    k("control.rate_hz", I(10.0), I(1600.0), "Hz", "at most the IMU's ODR"),
    k("control.max_voltage_v", I(0.5), I(24.0), "V", "a 12 V battery, 24 V at most"),
    k("control.lqr_q[]", E(0.0), I(1e6), "", "LQR weights are relative: six decades either side of 1"),
    k("control.lqr_r[]", E(0.0), I(1e6), "", "LQR weights are relative: six decades either side of 1"),
    k("control.speed_kp", I(0.0), I(1000.0), "V·s/m", "the paper's 8.73: 1000 V at 1 m/s of error is already saturated"),
    k("control.speed_ki", I(0.0), I(10_000.0), "V/m", "the paper's 322"),
    k("control.speed_kd", I(0.0), I(100.0), "V·s²/m", "the paper's 0.0073"),
    k("control.speed_derivative_tau_s", I(0.0), I(10.0), "s", "a low-pass of a few control periods"),
    k("control.max_accel_m_s2", E(0.0), I(10.0), "m/s²", "1 g of reference slope; the robot manages about 0.5"),
    k("control.hold_kp", I(0.0), I(10_000.0), "V/m", "default 200"),
    k("control.hold_ki", I(0.0), I(100_000.0), "V/(m·s)", "default 400"),
    k("control.hold_kd", I(0.0), I(1000.0), "V·s/m", "default 0"),
    k("control.steer_speed_gain_nm_s", I(0.0), I(10.0), "N·m·s/rad", "default 0.02; the motors give about 0.5 N·m"),
    k("control.steer_tolerance_deg", E(0.0), E(45.0), "°", "a turn must end well before the next quadrant"),
    k("control.steer_no_progress_s", E(0.0), I(600.0), "s", "default 3 s"),
    k("control.lqr_torque_limit_nm", E(0.0), I(10.0), "N·m", "the motors give about 0.5 N·m at the wheel"),
    // [localizer]
    k("localizer.rate_hz", I(5.0), I(200.0), "Hz", "the wheel reports queued per step must fit the bus queue"),
    k("localizer.particles", I(10.0), I(1_000_000.0), "", "2000 suit a Raspberry Pi; 10⁶ is about 16 MB"),
    k("localizer.seed", I(0.0), I(TOML_INT_MAX), "", "any seed check-config can print (a TOML integer)"),
    k("localizer.init_std_m", E(0.0), I(100.0), "m", "default 0.02"),
    k("localizer.slip_noise_fraction", I(0.0), I(1.0), "", "a fraction of the distance travelled"),
    k("localizer.map_error_fraction", I(0.0), I(0.5), "", "a map off by more than half is no map"),
    k("localizer.resample_ess_fraction", I(0.0), I(1.0), "", "a fraction of the particles"),
    k("localizer.converged_std_m", E(0.0), I(100.0), "m", "default 0.05"),
    k("localizer.sigma_hit_m", E(0.0), I(10.0), "m", "the HC-SR04's error is about 0.01 m"),
    k("localizer.z_hit", I(0.0), I(100.0), "", "beam-model weights are normalised; their sum is above 0"),
    k("localizer.z_short", I(0.0), I(100.0), "", "beam-model weights are normalised; their sum is above 0"),
    k("localizer.z_max", I(0.0), I(100.0), "", "beam-model weights are normalised; their sum is above 0"),
    k("localizer.z_rand", I(0.0), I(100.0), "", "beam-model weights are normalised; their sum is above 0"),
    k("localizer.lambda_short", E(0.0), I(100.0), "1/m", "default 1"),
    k("localizer.lost_after", I(1.0), I(1000.0), "", "range updates"),
    k("localizer.lost_likelihood", I(0.0), I(1.0), "", "a likelihood"),
    // [mission]
    k("mission.speed_m_s", E(0.0), I(3.0), "m/s", "the paper's robot does 0.2; `plan --speed` allows 3"),
    k("mission.steer_speed_m_s", E(0.0), I(3.0), "m/s", "the paper: 0.254 (10 in/s)"),
    k("mission.approach_speed_m_s", E(0.0), I(3.0), "m/s", "default 0.05"),
    k("mission.approach_distance_m", I(0.0), I(100.0), "m", "default 0.1"),
    k("mission.latency_s", I(0.0), I(1.0), "s", "measurement to motors; a second is a broken loop"),
    k("mission.max_dwell_s", I(0.0), I(86_400.0), "s", "a day"),
    k("mission.stop_std_m", E(0.0), I(100.0), "m", "default 0.05"),
    k("mission.cruise_effort", E(0.0), I(1.0), "", "a fraction of the supply voltage"),
    // [watchdog]
    k("watchdog.rate_hz", I(5.0), I(1000.0), "Hz", "two periods within motor.safety_timeout_ms"),
    k("watchdog.startup_grace_s", I(0.0), I(600.0), "s", "the MCU's boot and the first fixes take seconds"),
    k("watchdog.heartbeat_timeout_s", E(0.0), I(60.0), "s", "a dead component must be noticed within a minute"),
    k("watchdog.stall_min_volts", I(0.0), I(24.0), "V", "at most control.max_voltage_v's range"),
    k("watchdog.stall_max_speed_rad_s", E(0.0), I(1000.0), "rad/s", "default 1"),
    k("watchdog.stall_current_a", I(0.0), I(100.0), "A", "the L298N's limit is 2 A per channel"),
    k("watchdog.stall_time_s", E(0.0), I(600.0), "s", "default 0.5"),
    k("watchdog.slip_min_speed_m_s", E(0.0), I(3.0), "m/s", "within the mission speeds"),
    k("watchdog.slip_progress_fraction", I(0.0), I(1.0), "", "a fraction"),
    k("watchdog.slip_time_s", E(0.0), I(600.0), "s", "default 0.6"),
    k("watchdog.no_progress_m", E(0.0), I(1000.0), "m", "default 0.05"),
    k("watchdog.no_progress_s", E(0.0), I(86_400.0), "s", "a day"),
    k("watchdog.max_attempts", I(0.0), I(100.0), "", "recovery attempts"),
    k("watchdog.settle_s", I(0.0), I(600.0), "s", "doubled per attempt"),
    k("watchdog.back_off_m", I(0.0), I(10.0), "m", "default 0.05"),
    k("watchdog.back_off_speed_m_s", E(0.0), I(3.0), "m/s", "within the mission speeds"),
    k("watchdog.retry_speed_m_s", E(0.0), I(3.0), "m/s", "within the mission speeds"),
    k("watchdog.retry_effort", E(0.0), I(1.0), "", "a fraction of the supply voltage"),
    k("watchdog.retry_clear_m", E(0.0), I(10.0), "m", "default 0.05"),
    k("watchdog.step_timeout_s", E(0.0), I(600.0), "s", "default 1.5"),
    k("watchdog.rock_from_attempt", I(0.0), I(1000.0), "", "above max_attempts: never rock"),
    k("watchdog.rock_strokes", I(0.0), I(100.0), "", "back-and-forth strokes"),
    k("watchdog.rock_stroke_m", E(0.0), I(1.0), "m", "default 0.02"),
    k("watchdog.link_settle_s", I(0.0), I(600.0), "s", "default 0.5"),
    k("watchdog.imu_fault_s", E(0.0), I(60.0), "s", "the robot balances on the IMU: a minute without it is far too long"),
    k("watchdog.range_silent_s", E(0.0), I(86_400.0), "s", "the HC-SR04 does not work under water: a day"),
    k("watchdog.encoder_dropout_s", E(0.0), I(60.0), "s", "default 0.5"),
    k("watchdog.attitude_limit_deg", I(1.0), I(90.0), "°", "beyond 90° the robot is on its side"),
    k("watchdog.attitude_time_s", E(0.0), I(60.0), "s", "default 0.5"),
    k("watchdog.battery_margin_fraction", I(0.0), I(10.0), "", "a fraction of the distance back"),
    k("watchdog.battery_learn_m", I(0.0), I(100_000.0), "m", "at most the longest mission"),
    k("watchdog.battery_nominal_wh_per_m", E(0.0), I(10.0), "Wh/m", "default 0.003"),
    // [sim]
    k("sim.clock_drift_ppm", I(-1000.0), I(1000.0), "ppm", "a ceramic resonator is within 0.5 %"),
    k("sim.clock_start_us", I(0.0), I(u32::MAX as f64), "µs", "any start of the MCU's wrapping 32-bit clock"),
    k("sim.battery_v", I(3.0), I(30.0), "V", "one Li-ion cell to a 24 V pack"),
    k("sim.wall_distance_m", I(0.05), I(100.0), "m", "the simple plant's straight pipe"),
    k("sim.wheel_time_constant_s", I(0.001), I(10.0), "s", "the simple plant"),
    k("sim.wheel_speed_per_volt", I(0.01), I(100.0), "rad/s/V", "the simple plant"),
    k("sim.seed", I(0.0), I(TOML_INT_MAX), "", "any seed check-config can print (a TOML integer)"),
    k("sim.map_error_fraction", I(0.0), I(0.3), "", "the localizer's map_error_fraction is at most 0.5"),
    k("sim.obstacles[].at_m", I(0.0), I(100_000.0), "m", "along a route of at most 100 km"),
    k("sim.obstacles[].height_m", I(0.0), I(0.5), "m", "taller than any wheel"),
    k("sim.inertia_error_fraction", I(-0.5), I(1.0), "", "the plant's inertias from half to twice the model's"),
    k("sim.actuation_delay_s", I(0.0), I(1.0), "s", "a second of loop delay is a broken loop"),
    k("sim.fault_hang_control_after_s", I(0.0), I(86_400.0), "s", "tests only; 0: never"),
    k("sim.fault_hang_after_s", I(0.0), I(86_400.0), "s", "tests only; 0: never"),
    k("sim.fault_fail_after_s", I(0.0), I(86_400.0), "s", "tests only; 0: never"),
    // [battery]
    k("battery.nominal_v", I(3.0), I(48.0), "V", "one Li-ion cell to a 48 V pack"),
    k("battery.capacity_ah", I(0.001), I(100.0), "Ah", "the paper's 4.2 Ah; tests drain a few mAh to trip the battery failsafe"),
    k("battery.internal_resistance_ohm", I(0.0), I(5.0), "Ω", "default 0.1"),
    k("battery.electronics_w", I(0.0), I(100.0), "W", "a Raspberry Pi class computer draws about 4 W"),
    k("battery.reserve_fraction", I(0.0), I(0.9), "", "a fraction of the capacity"),
    // [realtime]
    k("realtime.driver_priority", I(1.0), I(99.0), "", "SCHED_FIFO priorities are 1 to 99"),
    k("realtime.controller_priority", I(1.0), I(99.0), "", "SCHED_FIFO priorities are 1 to 99"),
    k("realtime.watchdog_priority", I(0.0), I(99.0), "", "SCHED_FIFO 1 to 99; 0: normal scheduling"),
    k("realtime.other_priority", I(0.0), I(99.0), "", "SCHED_FIFO 1 to 99; 0: normal scheduling"),
    k("realtime.driver_cpus[]", I(0.0), I(1023.0), "", "a CPU set holds 1024 CPUs"),
    k("realtime.controller_cpus[]", I(0.0), I(1023.0), "", "a CPU set holds 1024 CPUs"),
    k("realtime.other_cpus[]", I(0.0), I(1023.0), "", "a CPU set holds 1024 CPUs"),
    k("realtime.prefault_stack_kib", I(0.0), I(1024.0), "KiB", "half the threads' 2 MiB stacks"),
    // [probes]
    k("probes.cycle_s", I(0.5), I(3600.0), "s", "a cycle of five circuits takes about 2 s; at least one an hour"),
    k("probes.reply_timeout_ms", I(10.0), I(10_000.0), "ms", "a 32-byte read is 3 ms at 100 kHz; 10 s is a dead MCU"),
    k("probes.pressure_channel", I(0.0), I(15.0), "", "the Mega's ADC channels A0 … A15"),
    k("probes.pressure_period_ms", I(10.0), I(60_000.0), "ms", "the MCU's AnalogConfigure bounds (≥ 10 ms), at least once a minute"),
    k("probes.pressure_full_scale_kpa", I(10.0), I(100_000.0), "kPa", "transducers of 10 kPa to 100 MPa; mains run 100–500 kPa"),
    k("probes.settle_window_s", I(2.0), I(600.0), "s", "a few readings to ten minutes"),
    k("probes.settle_min_samples", I(3.0), I(1000.0), "", "a line fit needs three points"),
    k("probes.settle_timeout_s", I(1.0), I(3600.0), "s", "at most the longest dwell (an hour)"),
    k("probes.settle_slope_per_min[]", E(0.0), I(1e6), "unit/min", "positive; per quantity"),
    k("probes.settle_spread[]", E(0.0), I(1e6), "unit", "positive; per quantity"),
    k("probes.calibration_max_age_days", I(1.0), I(3650.0), "days", "a day to ten years"),
    // [sim.water]
    k("sim.water.ph", I(0.0), I(14.0), "pH", "the pH scale"),
    k("sim.water.orp_mv", I(-1000.0), I(1000.0), "mV", "the EZO-ORP's range (±1019.9 mV)"),
    k("sim.water.ec_us_cm", I(0.1), I(200_000.0), "µS/cm", "pure water to brine"),
    k("sim.water.do_mg_l", I(0.0), I(50.0), "mg/L", "anoxic to supersaturated"),
    k("sim.water.temp_c", I(0.0), I(40.0), "°C", "water in a main"),
    k("sim.water.plumes[].start_m", I(0.0), I(100_000.0), "m", "along a route of at most 100 km"),
    k("sim.water.plumes[].end_m", I(0.0), I(100_000.0), "m", "along a route of at most 100 km; after start_m"),
    k("sim.water.plumes[].ramp_m", I(0.0), I(10_000.0), "m", "blended edges"),
    k("sim.water.plumes[].ec_us_cm", I(0.1), I(200_000.0), "µS/cm", "pure water to brine"),
    k("sim.water.plumes[].orp_mv", I(-1000.0), I(1000.0), "mV", "the EZO-ORP's range"),
    // [recorder]
    k("recorder.rotate_mb", I(0.0), I(1e6), "MB", "0: never; at most 1 TB per file"),
    k("recorder.rotate_s", I(0.0), I(1e6), "s", "0: never; at most 11 days per file"),
    k("recorder.queue", I(16.0), I(1e6), "samples", "a million samples is about 100 MB queued"),
    k("recorder.keep_mb", I(0.0), I(1e9), "MB", "0: no budget; at most 1 PB"),
    k("recorder.min_free_mb", I(0.0), I(1e9), "MB", "0: no floor; at most 1 PB"),
    // [foxglove]
    k("foxglove.queue", I(1.0), I(1e6), "samples", "1 (tests of the drop counter) to about 100 MB queued"),
    k("foxglove.client_backlog", I(16.0), I(1e6), "messages", "the server's control queue per client has this size too: below 16 a client could be cut off as it connects"),
];

/// Longest string (a path, a filter, a port) any key may hold, bytes: PATH_MAX.
pub const MAX_STRING_BYTES: usize = 4096;

/// The longest a list of the model may be, and why.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ListBounds {
    /// Dotted key of the list.
    pub key: &'static str,
    /// Most entries.
    pub max: usize,
    /// Why, for the documentation.
    pub why: &'static str,
}

/// Every list (variable length) of the model and its longest length.
#[rustfmt::skip]
pub static LIST_BOUNDS: &[ListBounds] = &[
    ListBounds { key: "watchdog.components", max: 16, why: "names of `pipebot run --only` components; there are 9" },
    ListBounds { key: "sim.obstacles", max: 10_000, why: "one every 10 m of a 100 km route" },
    ListBounds { key: "realtime.driver_cpus", max: 1024, why: "a CPU set holds 1024 CPUs, each listed once" },
    ListBounds { key: "realtime.controller_cpus", max: 1024, why: "a CPU set holds 1024 CPUs, each listed once" },
    ListBounds { key: "realtime.other_cpus", max: 1024, why: "a CPU set holds 1024 CPUs, each listed once" },
    ListBounds { key: "recorder.topics", max: 64, why: "pipebot has fewer than 64 topics" },
    ListBounds { key: "foxglove.topics", max: 64, why: "pipebot has fewer than 64 topics" },
    ListBounds { key: "probes.fitted", max: 5, why: "five EZO circuits" },
    ListBounds { key: "sim.water.plumes", max: 1000, why: "one every 100 m of a 100 km route" },
    ListBounds { key: "sim.water.fouled", max: 5, why: "five EZO circuits" },
    ListBounds { key: "sim.water.absent", max: 5, why: "five EZO circuits" },
];

/// The longest length of list `key`.
pub fn list_bounds_of(key: &str) -> Option<&'static ListBounds> {
    let generic = generic_key(key);
    LIST_BOUNDS.iter().find(|b| b.key == generic)
}

/// The range of `key` (`control.lqr_q[1]` finds `control.lqr_q[]`).
pub fn bounds_of(key: &str) -> Option<&'static KeyBounds> {
    let generic = generic_key(key);
    BOUNDS.iter().find(|b| b.key == generic)
}

/// `key` with every array index replaced by `[]`.
fn generic_key(key: &str) -> String {
    let mut out = String::with_capacity(key.len());
    let mut in_index = false;
    for c in key.chars() {
        match c {
            '[' => {
                in_index = true;
                out.push_str("[]");
            }
            ']' => in_index = false,
            _ if in_index => {}
            _ => out.push(c),
        }
    }
    out
}

/// A number as an operator reads it: plain, or with an exponent when it is very large or
/// very small (1e308 rather than 309 digits).
pub(crate) fn show(v: f64) -> String {
    if v == TOML_INT_MAX {
        return i64::MAX.to_string();
    }
    let a = v.abs();
    if v.is_finite() && a != 0.0 && !(1e-6..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

fn show_int(v: i128) -> String {
    v.to_string()
}

impl KeyBounds {
    /// The allowed values in words, with the unit: `0 to 100 rad/s`, `more than 0 and at
    /// most 1`.
    pub fn expected(&self) -> String {
        let text = match (self.min, self.max) {
            (I(l), I(h)) => format!("{} to {}", show(l), show(h)),
            (l, h) => {
                let lower = match l {
                    I(l) => format!("at least {}", show(l)),
                    E(l) => format!("more than {}", show(l)),
                };
                let upper = match h {
                    I(h) => format!("at most {}", show(h)),
                    E(h) => format!("less than {}", show(h)),
                };
                format!("{lower} and {upper}")
            }
        };
        with_unit(text, self.unit)
    }

    fn contains(&self, v: f64) -> bool {
        let above = match self.min {
            I(l) => v >= l,
            E(l) => v > l,
        };
        let below = match self.max {
            I(h) => v <= h,
            E(h) => v < h,
        };
        v.is_finite() && above && below
    }

    /// Ok if `value` (the value of `key`, an instance of this entry) lies in the range;
    /// otherwise the one-line message.
    pub(crate) fn check(&self, value: Number) -> Result<(), String> {
        let (inside, shown) = match value {
            Number::Float(v) => (self.contains(v), show(v)),
            // Outside i64 nothing is in range (no TOML file can say it, check-config could not
            // print it); inside, f64 rounding only matters beyond 2^53, where the only limits
            // are the seeds' (0 and i64::MAX).
            Number::Int(v) => (
                i64::try_from(v).is_ok() && self.contains(v as f64),
                show_int(v),
            ),
        };
        if inside {
            Ok(())
        } else {
            Err(format!(
                "{} is out of range, expected {}",
                with_unit(shown, self.unit),
                self.expected()
            ))
        }
    }
}

fn with_unit(text: String, unit: &str) -> String {
    if unit.is_empty() {
        text
    } else {
        format!("{text} {unit}")
    }
}
