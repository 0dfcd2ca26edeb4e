//! Range, unit and cross-field checks of a parsed configuration.

use crate::model::{Config, FailsafeAction};

/// BMI160 output data rates (ODR code n gives 100·2^(n−8) Hz) usable by both accel and gyro
/// and streamable by the MCU (its shortest burst period is 1000 µs, so 1600 Hz is out).
pub const BMI160_ODRS_HZ: [u32; 6] = [25, 50, 100, 200, 400, 800];
/// Baud rates that the Mega's 16 MHz clock produces exactly (115 200 is 3.5 % off and cannot
/// carry the IMU stream).
pub const EXACT_BAUDS: [u32; 4] = [250_000, 500_000, 1_000_000, 2_000_000];

type Check = Result<(), (String, String)>;

fn fail(key: &str, message: String) -> Check {
    Err((key.to_owned(), message))
}

/// One end of an allowed interval.
#[derive(Debug, Clone, Copy)]
enum Bound {
    /// The value may equal it.
    Closed(f64),
    /// The value must lie strictly inside it.
    Open(f64),
    /// No limit on this side.
    Unbounded,
}

/// `value` finite and between `lo` and `hi`; the message names the allowed values.
fn interval(key: &str, value: f64, lo: Bound, hi: Bound, unit: &str) -> Check {
    let above = match lo {
        Bound::Closed(l) => value >= l,
        Bound::Open(l) => value > l,
        Bound::Unbounded => true,
    };
    let below = match hi {
        Bound::Closed(h) => value <= h,
        Bound::Open(h) => value < h,
        Bound::Unbounded => true,
    };
    if value.is_finite() && above && below {
        return Ok(());
    }
    let expected = match (lo, hi) {
        (Bound::Closed(l), Bound::Closed(h)) => format!("{l} to {h}"),
        _ => {
            let lower = match lo {
                Bound::Closed(l) => Some(format!("at least {l}")),
                Bound::Open(l) => Some(format!("more than {l}")),
                Bound::Unbounded => None,
            };
            let upper = match hi {
                Bound::Closed(h) => Some(format!("at most {h}")),
                Bound::Open(h) => Some(format!("less than {h}")),
                Bound::Unbounded => None,
            };
            let parts: Vec<String> = lower.into_iter().chain(upper).collect();
            if parts.is_empty() {
                "a finite number".to_owned()
            } else {
                parts.join(" and ")
            }
        }
    };
    let with_unit = |text: String| {
        if unit.is_empty() {
            text
        } else {
            format!("{text} {unit}")
        }
    };
    fail(
        key,
        format!(
            "{} is out of range, expected {}",
            with_unit(value.to_string()),
            with_unit(expected)
        ),
    )
}

/// Wheel reports the navigation thread may find queued per step: `pipebot/wheels` keeps 16
/// per subscriber, and a late step must not lose any.
const MAX_WHEEL_REPORTS_PER_STEP: f64 = 8.0;

/// `lo <= value <= hi`.
fn range(key: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Check {
    interval(key, value, Bound::Closed(lo), Bound::Closed(hi), unit)
}

/// `value > 0`.
fn positive(key: &str, value: f64, unit: &str) -> Check {
    interval(key, value, Bound::Open(0.0), Bound::Unbounded, unit)
}

/// `value >= 0`.
fn non_negative(key: &str, value: f64, unit: &str) -> Check {
    interval(key, value, Bound::Closed(0.0), Bound::Unbounded, unit)
}

fn one_of(key: &str, value: u32, allowed: &[u32], unit: &str) -> Check {
    if allowed.contains(&value) {
        Ok(())
    } else {
        let list: Vec<String> = allowed.iter().map(u32::to_string).collect();
        fail(
            key,
            format!(
                "{value} {unit} is not supported, expected one of {}",
                list.join(", ")
            ),
        )
    }
}

impl Config {
    /// Checks ranges, units and the fields that depend on each other. The error is the dotted
    /// key at fault and a message saying what is expected.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let b = &self.bus;
        if !b.root.is_absolute() {
            return fail("bus.root", format!("{:?} must be an absolute path", b.root));
        }
        if b.prefix.is_empty()
            || b.prefix.len() > 32
            || !b
                .prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return fail(
                "bus.prefix",
                format!(
                    "{:?}: expected 1 to 32 characters of a-z, 0-9, '_', '-'",
                    b.prefix
                ),
            );
        }

        let s = &self.supervisor;
        range(
            "supervisor.max_restarts",
            s.max_restarts.into(),
            0.0,
            100.0,
            "",
        )?;
        range(
            "supervisor.restart_backoff_ms",
            s.restart_backoff_ms as f64,
            1.0,
            60_000.0,
            "ms",
        )?;
        if s.restart_backoff_max_ms < s.restart_backoff_ms {
            return fail(
                "supervisor.restart_backoff_max_ms",
                format!(
                    "{} ms is below supervisor.restart_backoff_ms ({} ms)",
                    s.restart_backoff_max_ms, s.restart_backoff_ms
                ),
            );
        }
        if s.retry_backoff_max_ms < s.restart_backoff_ms {
            return fail(
                "supervisor.retry_backoff_max_ms",
                format!(
                    "{} ms is below supervisor.restart_backoff_ms ({} ms)",
                    s.retry_backoff_max_ms, s.restart_backoff_ms
                ),
            );
        }
        range(
            "supervisor.retry_backoff_max_ms",
            s.retry_backoff_max_ms as f64,
            1.0,
            3_600_000.0,
            "ms",
        )?;
        range(
            "supervisor.safe_stop_timeout_ms",
            s.safe_stop_timeout_ms as f64,
            100.0,
            30_000.0,
            "ms",
        )?;
        range(
            "supervisor.shutdown_timeout_ms",
            s.shutdown_timeout_ms as f64,
            50.0,
            10_000.0,
            "ms",
        )?;
        range("supervisor.heartbeat_hz", s.heartbeat_hz, 0.5, 100.0, "Hz")?;

        let l = &self.link;
        if l.port.is_empty() {
            return fail(
                "link.port",
                "empty: expected a serial device such as /dev/ttyACM0".into(),
            );
        }
        one_of("link.baud", l.baud, &EXACT_BAUDS, "baud")?;
        range(
            "link.hello_timeout_ms",
            l.hello_timeout_ms as f64,
            600.0,
            60_000.0,
            "ms",
        )?;
        range(
            "link.reconnect_backoff_ms",
            l.reconnect_backoff_ms as f64,
            10.0,
            60_000.0,
            "ms",
        )?;
        if l.reconnect_backoff_max_ms < l.reconnect_backoff_ms {
            return fail(
                "link.reconnect_backoff_max_ms",
                format!(
                    "{} ms is below link.reconnect_backoff_ms ({} ms)",
                    l.reconnect_backoff_max_ms, l.reconnect_backoff_ms
                ),
            );
        }
        range("link.heartbeat_hz", l.heartbeat_hz, 0.1, 50.0, "Hz")?;

        let i = &self.imu;
        if !matches!(i.i2c_address, 0x68 | 0x69) {
            return fail(
                "imu.i2c_address",
                format!(
                    "{:#04x}: a BMI160 answers at 0x68 (SDO low) or 0x69 (SDO high)",
                    i.i2c_address
                ),
            );
        }
        one_of("imu.odr_hz", i.odr_hz, &BMI160_ODRS_HZ, "Hz")?;
        one_of("imu.accel_range_g", i.accel_range_g, &[2, 4, 8, 16], "g")?;
        one_of(
            "imu.gyro_range_dps",
            i.gyro_range_dps,
            &[125, 250, 500, 1000, 2000],
            "°/s",
        )?;
        for (n, a) in i.mounting_rpy_deg.iter().enumerate() {
            range(
                &format!("imu.mounting_rpy_deg[{n}]"),
                *a,
                -360.0,
                360.0,
                "°",
            )?;
        }

        let at = &self.attitude;
        non_negative("attitude.kp", at.kp, "rad/s")?;
        non_negative("attitude.ki", at.ki, "1/s²")?;
        positive("attitude.bias_tau_s", at.bias_tau_s, "s")?;
        positive("attitude.accel_reject_m_s2", at.accel_reject_m_s2, "m/s²")?;
        positive(
            "attitude.stationary_gyro_tol_rad_s",
            at.stationary_gyro_tol_rad_s,
            "rad/s",
        )?;
        positive(
            "attitude.stationary_accel_tol_m_s2",
            at.stationary_accel_tol_m_s2,
            "m/s²",
        )?;

        let lo = &self.localizer;
        range("localizer.rate_hz", lo.rate_hz, 5.0, 200.0, "Hz")?;
        let per_step = self.motor.encoder_rate_hz / lo.rate_hz;
        if per_step > MAX_WHEEL_REPORTS_PER_STEP {
            return fail(
                "localizer.rate_hz",
                format!(
                    "{} Hz: {per_step:.1} wheel reports (motor.encoder_rate_hz = {}) would \
                     queue per step, more than the {MAX_WHEEL_REPORTS_PER_STEP} the \
                     pipebot/wheels queue holds with margin; raise it to at least {:.1} Hz",
                    lo.rate_hz,
                    self.motor.encoder_rate_hz,
                    self.motor.encoder_rate_hz / MAX_WHEEL_REPORTS_PER_STEP
                ),
            );
        }
        range(
            "localizer.particles",
            lo.particles.into(),
            10.0,
            1_000_000.0,
            "",
        )?;
        positive("localizer.init_std_m", lo.init_std_m, "m")?;
        non_negative("localizer.slip_noise_fraction", lo.slip_noise_fraction, "")?;
        range(
            "localizer.map_error_fraction",
            lo.map_error_fraction,
            0.0,
            0.5,
            "",
        )?;
        range(
            "localizer.resample_ess_fraction",
            lo.resample_ess_fraction,
            0.0,
            1.0,
            "",
        )?;
        positive("localizer.converged_std_m", lo.converged_std_m, "m")?;
        positive("localizer.sigma_hit_m", lo.sigma_hit_m, "m")?;
        for (key, v) in [
            ("localizer.z_hit", lo.z_hit),
            ("localizer.z_short", lo.z_short),
            ("localizer.z_max", lo.z_max),
            ("localizer.z_rand", lo.z_rand),
        ] {
            non_negative(key, v, "")?;
        }
        if lo.z_hit + lo.z_short + lo.z_max + lo.z_rand <= 0.0 {
            return fail(
                "localizer.z_hit",
                "the beam model's weights z_hit, z_short, z_max, z_rand sum to 0".to_owned(),
            );
        }
        positive("localizer.lambda_short", lo.lambda_short, "1/m")?;
        range(
            "localizer.lost_after",
            lo.lost_after.into(),
            1.0,
            1000.0,
            "",
        )?;
        range(
            "localizer.lost_likelihood",
            lo.lost_likelihood,
            0.0,
            1.0,
            "",
        )?;

        let mi = &self.mission;
        positive("mission.speed_m_s", mi.speed_m_s, "m/s")?;
        positive("mission.steer_speed_m_s", mi.steer_speed_m_s, "m/s")?;
        positive("mission.approach_speed_m_s", mi.approach_speed_m_s, "m/s")?;
        non_negative("mission.approach_distance_m", mi.approach_distance_m, "m")?;
        range("mission.latency_s", mi.latency_s, 0.0, 1.0, "s")?;
        non_negative("mission.max_dwell_s", mi.max_dwell_s, "s")?;
        positive("mission.stop_std_m", mi.stop_std_m, "m")?;
        interval(
            "mission.cruise_effort",
            mi.cruise_effort,
            Bound::Open(0.0),
            Bound::Closed(1.0),
            "",
        )?;

        let w = &self.watchdog;
        range("watchdog.rate_hz", w.rate_hz, 5.0, 1000.0, "Hz")?;
        if 2000.0 / w.rate_hz > self.motor.safety_timeout_ms {
            return fail(
                "watchdog.rate_hz",
                format!(
                    "{} Hz: two periods ({:.0} ms) exceed motor.safety_timeout_ms ({} ms), so \
                     the motors would brake between safety samples",
                    w.rate_hz,
                    2000.0 / w.rate_hz,
                    self.motor.safety_timeout_ms
                ),
            );
        }
        for (key, action) in [
            ("watchdog.on_component_dead", w.on_component_dead),
            ("watchdog.on_link_down", w.on_link_down),
            ("watchdog.on_mcu_reset", w.on_mcu_reset),
            ("watchdog.on_imu_fault", w.on_imu_fault),
            ("watchdog.on_range_silent", w.on_range_silent),
            ("watchdog.on_encoder_dropout", w.on_encoder_dropout),
            ("watchdog.on_attitude", w.on_attitude),
        ] {
            if action == FailsafeAction::Return {
                return fail(
                    key,
                    "\"return\" is only for watchdog.on_battery (a robot that cannot trust its \
                     link, sensors or attitude must not drive a kilometre); use \"warn\", \
                     \"pause\" or \"safe-stop\""
                        .to_owned(),
                );
            }
        }
        non_negative("watchdog.startup_grace_s", w.startup_grace_s, "s")?;
        positive("watchdog.heartbeat_timeout_s", w.heartbeat_timeout_s, "s")?;
        for (i, c) in w.components.iter().enumerate() {
            if c.trim().is_empty() {
                return fail(
                    &format!("watchdog.components[{i}]"),
                    "empty component name".to_owned(),
                );
            }
        }
        non_negative("watchdog.stall_min_volts", w.stall_min_volts, "V")?;
        positive(
            "watchdog.stall_max_speed_rad_s",
            w.stall_max_speed_rad_s,
            "rad/s",
        )?;
        non_negative("watchdog.stall_current_a", w.stall_current_a, "A")?;
        positive("watchdog.stall_time_s", w.stall_time_s, "s")?;
        positive("watchdog.slip_min_speed_m_s", w.slip_min_speed_m_s, "m/s")?;
        range(
            "watchdog.slip_progress_fraction",
            w.slip_progress_fraction,
            0.0,
            1.0,
            "",
        )?;
        positive("watchdog.slip_time_s", w.slip_time_s, "s")?;
        positive("watchdog.no_progress_m", w.no_progress_m, "m")?;
        positive("watchdog.no_progress_s", w.no_progress_s, "s")?;
        range(
            "watchdog.max_attempts",
            w.max_attempts.into(),
            0.0,
            100.0,
            "",
        )?;
        non_negative("watchdog.settle_s", w.settle_s, "s")?;
        non_negative("watchdog.back_off_m", w.back_off_m, "m")?;
        positive("watchdog.back_off_speed_m_s", w.back_off_speed_m_s, "m/s")?;
        positive("watchdog.retry_speed_m_s", w.retry_speed_m_s, "m/s")?;
        interval(
            "watchdog.retry_effort",
            w.retry_effort,
            Bound::Open(0.0),
            Bound::Closed(1.0),
            "",
        )?;
        positive("watchdog.retry_clear_m", w.retry_clear_m, "m")?;
        positive("watchdog.step_timeout_s", w.step_timeout_s, "s")?;
        positive("watchdog.rock_stroke_m", w.rock_stroke_m, "m")?;
        non_negative("watchdog.link_settle_s", w.link_settle_s, "s")?;
        positive("watchdog.imu_fault_s", w.imu_fault_s, "s")?;
        positive("watchdog.range_silent_s", w.range_silent_s, "s")?;
        positive("watchdog.encoder_dropout_s", w.encoder_dropout_s, "s")?;
        range(
            "watchdog.attitude_limit_deg",
            w.attitude_limit_deg,
            1.0,
            90.0,
            "°",
        )?;
        positive("watchdog.attitude_time_s", w.attitude_time_s, "s")?;
        non_negative(
            "watchdog.battery_margin_fraction",
            w.battery_margin_fraction,
            "",
        )?;
        non_negative("watchdog.battery_learn_m", w.battery_learn_m, "m")?;
        positive(
            "watchdog.battery_nominal_wh_per_m",
            w.battery_nominal_wh_per_m,
            "Wh/m",
        )?;

        let so = &self.sonar;
        if so.period_ms < 60 {
            return fail(
                "sonar.period_ms",
                format!(
                    "{} ms: the HC-SR04 needs at least 60 ms between measurements",
                    so.period_ms
                ),
            );
        }
        range(
            "sonar.echo_timeout_us",
            so.echo_timeout_us.into(),
            1_000.0,
            60_000.0,
            "µs",
        )?;
        if so.echo_timeout_us as u64 >= so.period_ms as u64 * 1000 {
            return fail(
                "sonar.echo_timeout_us",
                format!(
                    "{} µs does not fit in sonar.period_ms ({} ms): the next trigger would cut the echo",
                    so.echo_timeout_us, so.period_ms
                ),
            );
        }
        range("sonar.temperature_c", so.temperature_c, -20.0, 60.0, "°C")?;

        let r = &self.robot;
        range("robot.mass_kg", r.mass_kg, 0.1, 50.0, "kg")?;
        range("robot.iyy_kg_m2", r.iyy_kg_m2, 1e-5, 10.0, "kg·m²")?;
        range("robot.izz_kg_m2", r.izz_kg_m2, 1e-5, 10.0, "kg·m²")?;
        range("robot.hub_radius_m", r.hub_radius_m, 0.005, 0.5, "m")?;
        range("robot.arm_length_m", r.arm_length_m, 0.01, 1.0, "m")?;
        range("robot.wheel_radius_m", r.wheel_radius_m, 0.005, 0.3, "m")?;
        range(
            "robot.min_pipe_diameter_m",
            r.min_pipe_diameter_m,
            0.05,
            2.0,
            "m",
        )?;
        range(
            "robot.max_pipe_diameter_m",
            r.max_pipe_diameter_m,
            0.05,
            2.0,
            "m",
        )?;
        if r.max_pipe_diameter_m <= r.min_pipe_diameter_m {
            return fail(
                "robot.max_pipe_diameter_m",
                format!(
                    "{} m must exceed robot.min_pipe_diameter_m ({} m)",
                    r.max_pipe_diameter_m, r.min_pipe_diameter_m
                ),
            );
        }
        // The wheel contact radius runs from hub + wheel (arm folded along the axis) to
        // hub + arm + wheel (arm radial): the pipe range must lie inside.
        let folded = r.hub_radius_m + r.wheel_radius_m;
        let reach = folded + r.arm_length_m;
        if r.min_pipe_diameter_m / 2.0 < folded {
            return fail(
                "robot.min_pipe_diameter_m",
                format!(
                    "{} m is narrower than the folded robot (2 × (hub_radius_m + wheel_radius_m) = {:.3} m)",
                    r.min_pipe_diameter_m,
                    2.0 * folded
                ),
            );
        }
        if r.max_pipe_diameter_m / 2.0 > reach {
            return fail(
                "robot.max_pipe_diameter_m",
                format!(
                    "{} m is wider than the arms reach (2 × (hub_radius_m + arm_length_m + wheel_radius_m) = {:.3} m)",
                    r.max_pipe_diameter_m,
                    2.0 * reach
                ),
            );
        }
        if r.encoder_ppr == 0 {
            return fail(
                "robot.encoder_ppr",
                "0: expected the encoder's pulses per revolution".into(),
            );
        }
        range("robot.gear_ratio", r.gear_ratio, 1.0, 1000.0, "")?;

        range("sonar.min_range_m", so.min_range_m, 0.0, 1.0, "m")?;
        range("sonar.max_range_m", so.max_range_m, 0.1, 50.0, "m")?;
        if so.max_range_m <= so.min_range_m {
            return fail(
                "sonar.max_range_m",
                format!(
                    "{} m must exceed sonar.min_range_m ({} m)",
                    so.max_range_m, so.min_range_m
                ),
            );
        }
        // The echo of the farthest wall must come back before the timeout.
        let flight_us = 2.0 * so.max_range_m / self.sonar.sound_speed_m_s() * 1e6;
        if flight_us > so.echo_timeout_us as f64 {
            return fail(
                "sonar.echo_timeout_us",
                format!(
                    "{} µs is shorter than the echo from sonar.max_range_m ({} m: {:.0} µs)",
                    so.echo_timeout_us, so.max_range_m, flight_us
                ),
            );
        }
        range("link.status_hz", l.status_hz, 0.5, 100.0, "Hz")?;

        let m = &self.motor;
        range(
            "motor.encoder_rate_hz",
            m.encoder_rate_hz,
            10.0,
            1000.0,
            "Hz",
        )?;
        range("motor.bridge_drop_v", m.bridge_drop_v, 0.0, 5.0, "V")?;
        range("motor.max_duty", m.max_duty, 0.0, 1.0, "")?;
        for (n, p) in m.polarity.iter().enumerate() {
            if !matches!(p, 1 | -1) {
                return fail(
                    &format!("motor.polarity[{n}]"),
                    format!("{p}: expected 1 or -1"),
                );
            }
        }
        range(
            "motor.command_timeout_ms",
            m.command_timeout_ms,
            1.0,
            1000.0,
            "ms",
        )?;
        range(
            "motor.safety_timeout_ms",
            m.safety_timeout_ms,
            10.0,
            2000.0,
            "ms",
        )?;
        positive(
            "motor.torque_constant_nm_per_a",
            m.torque_constant_nm_per_a,
            "N·m/A",
        )?;
        positive(
            "motor.winding_resistance_ohm",
            m.winding_resistance_ohm,
            "Ω",
        )?;
        interval(
            "motor.gear_efficiency",
            m.gear_efficiency,
            Bound::Open(0.0),
            Bound::Closed(1.0),
            "",
        )?;

        let sim = &self.sim;
        range(
            "sim.clock_drift_ppm",
            sim.clock_drift_ppm,
            -1000.0,
            1000.0,
            "ppm",
        )?;
        range("sim.battery_v", sim.battery_v, 3.0, 30.0, "V")?;
        range("sim.wall_distance_m", sim.wall_distance_m, 0.05, 100.0, "m")?;
        range(
            "sim.wheel_time_constant_s",
            sim.wheel_time_constant_s,
            0.001,
            10.0,
            "s",
        )?;
        range(
            "sim.wheel_speed_per_volt",
            sim.wheel_speed_per_volt,
            0.01,
            100.0,
            "rad/s/V",
        )?;
        range(
            "sim.map_error_fraction",
            sim.map_error_fraction,
            0.0,
            0.3,
            "",
        )?;
        range(
            "sim.fault_hang_after_s",
            sim.fault_hang_after_s,
            0.0,
            86_400.0,
            "s",
        )?;
        range(
            "sim.fault_fail_after_s",
            sim.fault_fail_after_s,
            0.0,
            86_400.0,
            "s",
        )?;
        for (n, o) in sim.obstacles.iter().enumerate() {
            range(
                &format!("sim.obstacles[{n}].at_m"),
                o.at_m,
                0.0,
                100_000.0,
                "m",
            )?;
            range(
                &format!("sim.obstacles[{n}].height_m"),
                o.height_m,
                0.0,
                0.5,
                "m",
            )?;
        }

        let bt = &self.battery;
        range("battery.nominal_v", bt.nominal_v, 3.0, 48.0, "V")?;
        range("battery.capacity_ah", bt.capacity_ah, 0.1, 100.0, "Ah")?;
        range(
            "battery.internal_resistance_ohm",
            bt.internal_resistance_ohm,
            0.0,
            5.0,
            "Ω",
        )?;
        range("battery.electronics_w", bt.electronics_w, 0.0, 100.0, "W")?;
        range(
            "battery.reserve_fraction",
            bt.reserve_fraction,
            0.0,
            0.9,
            "",
        )?;

        let c = &self.control;
        range("control.rate_hz", c.rate_hz, 10.0, 1600.0, "Hz")?;
        if c.rate_hz > i.odr_hz as f64 {
            return fail(
                "control.rate_hz",
                format!(
                    "{} Hz exceeds imu.odr_hz ({} Hz): the loop runs on IMU samples",
                    c.rate_hz, i.odr_hz
                ),
            );
        }
        range("control.max_voltage_v", c.max_voltage_v, 0.5, 24.0, "V")?;
        let period_ms = 1e3 / c.rate_hz;
        if m.command_timeout_ms < period_ms {
            return fail(
                "motor.command_timeout_ms",
                format!(
                    "{} ms is shorter than one control period ({period_ms:.1} ms at control.rate_hz): every command would be stale",
                    m.command_timeout_ms
                ),
            );
        }
        for (n, q) in c.lqr_q.iter().enumerate() {
            positive(&format!("control.lqr_q[{n}]"), *q, "")?;
        }
        for (n, r) in c.lqr_r.iter().enumerate() {
            positive(&format!("control.lqr_r[{n}]"), *r, "")?;
        }
        non_negative("control.speed_kp", c.speed_kp, "V·s/m")?;
        non_negative("control.speed_ki", c.speed_ki, "V/m")?;
        non_negative("control.speed_kd", c.speed_kd, "V·s²/m")?;
        non_negative(
            "control.speed_derivative_tau_s",
            c.speed_derivative_tau_s,
            "s",
        )?;
        positive("control.max_accel_m_s2", c.max_accel_m_s2, "m/s²")?;
        non_negative("control.hold_kp", c.hold_kp, "V/m")?;
        non_negative("control.hold_ki", c.hold_ki, "V/(m·s)")?;
        non_negative("control.hold_kd", c.hold_kd, "V·s/m")?;
        non_negative(
            "control.steer_speed_gain_nm_s",
            c.steer_speed_gain_nm_s,
            "N·m·s/rad",
        )?;
        interval(
            "control.steer_tolerance_deg",
            c.steer_tolerance_deg,
            Bound::Open(0.0),
            Bound::Open(45.0),
            "°",
        )?;
        positive("control.steer_no_progress_s", c.steer_no_progress_s, "s")?;
        positive("control.lqr_torque_limit_nm", c.lqr_torque_limit_nm, "N·m")?;

        let r = &self.recorder;
        if !r.dir.is_absolute() {
            return fail(
                "recorder.dir",
                format!("{:?} must be an absolute path", r.dir),
            );
        }
        range("recorder.rotate_mb", r.rotate_mb as f64, 0.0, 1e6, "MB")?;
        range("recorder.rotate_s", r.rotate_s as f64, 0.0, 1e6, "s")?;
        range("recorder.queue", r.queue as f64, 16.0, 1e6, "samples")?;
        range("recorder.keep_mb", r.keep_mb as f64, 0.0, 1e9, "MB")?;
        range("recorder.min_free_mb", r.min_free_mb as f64, 0.0, 1e9, "MB")?;
        if r.keep_mb > 0 && r.keep_mb < r.rotate_mb {
            return fail(
                "recorder.keep_mb",
                format!(
                    "{} MB is less than recorder.rotate_mb ({} MB): the file being written \
                     alone would outgrow the budget",
                    r.keep_mb, r.rotate_mb
                ),
            );
        }
        // Topic names are checked against pipebot's topics when the recorder starts (this
        // crate does not know them); here only their form.
        for (i, t) in r.topics.iter().enumerate() {
            if !t.starts_with("pipebot/") {
                return fail(
                    &format!("recorder.topics[{i}]"),
                    format!("{t:?}: expected a pipebot topic such as \"pipebot/imu\""),
                );
            }
        }
        self.realtime.validate()?;
        Ok(())
    }
}

impl crate::model::RealtimeConfig {
    /// `[realtime]`: priorities within SCHED_FIFO's 1–99, CPU numbers within a CPU set.
    fn validate(&self) -> Check {
        for (key, prio, lowest) in [
            ("realtime.driver_priority", self.driver_priority, 1),
            ("realtime.controller_priority", self.controller_priority, 1),
            ("realtime.other_priority", self.other_priority, 0),
        ] {
            range(key, f64::from(prio), f64::from(lowest), 99.0, "")?;
        }
        for (key, cpus) in [
            ("realtime.driver_cpus", &self.driver_cpus),
            ("realtime.controller_cpus", &self.controller_cpus),
            ("realtime.other_cpus", &self.other_cpus),
        ] {
            for (n, cpu) in cpus.iter().enumerate() {
                if usize::from(*cpu) >= 1024 {
                    return fail(
                        &format!("{key}[{n}]"),
                        format!("CPU {cpu} is out of range, expected 0 to 1023"),
                    );
                }
                if cpus[..n].contains(cpu) {
                    return fail(&format!("{key}[{n}]"), format!("CPU {cpu} is listed twice"));
                }
            }
        }
        range(
            "realtime.prefault_stack_kib",
            f64::from(self.prefault_stack_kib),
            0.0,
            1024.0,
            "KiB",
        )
    }
}
