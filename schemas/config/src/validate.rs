//! Range, unit and cross-field checks of a parsed configuration.

use crate::bounds::{MAX_STRING_BYTES, bounds_of, list_bounds_of};
use crate::error::quote;
use crate::leaves::{Leaf, leaves};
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

/// Wheel reports the navigation thread may find queued per step: `pipebot/wheels` keeps 16
/// per subscriber, and a late step must not lose any.
const MAX_WHEEL_REPORTS_PER_STEP: f64 = 8.0;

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

/// A robot id as `robot.id` takes it (and as a topic path can carry it): 1 to 32 characters
/// of a-z, A-Z, 0-9, '_', '-'.
pub fn is_robot_id(id: &str) -> bool {
    (1..=32).contains(&id.len())
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

impl Config {
    /// This robot's name: `robot.id`, or where it is empty the host name (from
    /// `/proc/sys/kernel/hostname`) with any other character than a-z, A-Z, 0-9, '_', '-'
    /// made '-' and cut to 32 characters; `pipebot` if there is none.
    pub fn robot_id(&self) -> String {
        if !self.robot.id.is_empty() {
            return self.robot.id.clone();
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let id: String = host
            .trim()
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                    c
                } else {
                    '-'
                }
            })
            .take(32)
            .collect();
        if id.is_empty() {
            "pipebot".to_owned()
        } else {
            id
        }
    }

    /// Checks ranges, units and the fields that depend on each other. The error is the dotted
    /// key at fault and a message saying what is expected.
    ///
    /// Order: the keys whose own message says more than a range (a set of values), then every
    /// numeric key against its documented range ([`crate::BOUNDS`]), then the checks across
    /// keys, which can therefore rely on finite, in-range values and never blame a key for
    /// another key's NaN.
    pub fn validate(&self) -> Result<(), (String, String)> {
        self.validate_sets()?;
        self.validate_ranges()?;
        self.validate_across()?;
        self.realtime.validate()
    }

    /// Every numeric value of the model within its documented range, every list within its
    /// longest length, every string within [`crate::MAX_STRING_BYTES`]; a numeric key or a
    /// list without an entry in [`crate::BOUNDS`] or [`crate::LIST_BOUNDS`] is refused (a key
    /// of the model added without its bound).
    fn validate_ranges(&self) -> Check {
        let leaves = leaves(self).map_err(|e| ("(config)".to_owned(), e))?;
        for (key, leaf) in leaves {
            match leaf {
                Leaf::Num(value) => {
                    let Some(b) = bounds_of(&key) else {
                        return fail(
                            &key,
                            "has no documented range (schemas/config/src/bounds.rs): a key of \
                             the model added without one"
                                .to_owned(),
                        );
                    };
                    b.check(value).or_else(|message| fail(&key, message))?;
                }
                Leaf::List(n) => {
                    let Some(b) = list_bounds_of(&key) else {
                        return fail(
                            &key,
                            "has no documented length (schemas/config/src/bounds.rs): a list \
                             of the model added without one"
                                .to_owned(),
                        );
                    };
                    if n > b.max {
                        return fail(&key, format!("{n} entries, expected at most {}", b.max));
                    }
                }
                Leaf::Str(len) if len > MAX_STRING_BYTES => {
                    return fail(
                        &key,
                        format!("{len} bytes long, expected at most {MAX_STRING_BYTES}"),
                    );
                }
                Leaf::Str(_) => {}
            }
        }
        Ok(())
    }

    /// Keys with a set of allowed values, or a message of their own.
    fn validate_sets(&self) -> Check {
        let b = &self.bus;
        if !b.root.is_absolute() {
            return fail(
                "bus.root",
                format!(
                    "{} must be an absolute path",
                    quote(&b.root.to_string_lossy())
                ),
            );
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
                    "{}: expected 1 to 32 characters of a-z, 0-9, '_', '-'",
                    quote(&b.prefix)
                ),
            );
        }
        if !self.robot.id.is_empty() && !is_robot_id(&self.robot.id) {
            return fail(
                "robot.id",
                format!(
                    "{}: expected 1 to 32 characters of a-z, A-Z, 0-9, '_', '-' (or empty: the \
                     host name)",
                    quote(&self.robot.id)
                ),
            );
        }
        let l = &self.link;
        if l.port.is_empty() {
            return fail(
                "link.port",
                "empty: expected a serial device such as /dev/ttyACM0".into(),
            );
        }
        one_of("link.baud", l.baud, &EXACT_BAUDS, "baud")?;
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
        if self.sonar.period_ms < 60 {
            return fail(
                "sonar.period_ms",
                format!(
                    "{} ms: the HC-SR04 needs at least 60 ms between measurements",
                    self.sonar.period_ms
                ),
            );
        }
        if self.robot.encoder_ppr == 0 {
            return fail(
                "robot.encoder_ppr",
                "0: expected the encoder's pulses per revolution".into(),
            );
        }
        let m = &self.motor;
        for (key, signs) in [
            ("motor.polarity", m.polarity),
            ("motor.encoder_polarity", m.encoder_polarity),
        ] {
            for (n, p) in signs.iter().enumerate() {
                if !matches!(p, 1 | -1) {
                    return fail(&format!("{key}[{n}]"), format!("{p}: expected 1 or -1"));
                }
            }
        }
        let w = &self.watchdog;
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
        for (i, c) in w.components.iter().enumerate() {
            if c.trim().is_empty() {
                return fail(
                    &format!("watchdog.components[{i}]"),
                    "empty component name".to_owned(),
                );
            }
        }
        let r = &self.recorder;
        if !r.dir.is_absolute() {
            return fail(
                "recorder.dir",
                format!(
                    "{} must be an absolute path",
                    quote(&r.dir.to_string_lossy())
                ),
            );
        }
        // Topic names are checked against pipebot's topics when the recorder starts (this
        // crate does not know them); here only their form.
        for (i, t) in r.topics.iter().enumerate() {
            if !t.starts_with("pipebot/") {
                return fail(
                    &format!("recorder.topics[{i}]"),
                    format!(
                        "{}: expected a pipebot topic such as \"pipebot/imu\"",
                        quote(t)
                    ),
                );
            }
        }
        self.validate_foxglove()?;
        self.validate_probes()
    }

    /// `[foxglove]`: the address is an IP address and a port (no host name: the daemon must
    /// not wait for a resolver to start), the topics are pipebot topics by their form.
    fn validate_foxglove(&self) -> Check {
        let f = &self.foxglove;
        if f.address.parse::<std::net::SocketAddr>().is_err() {
            return fail(
                "foxglove.address",
                format!(
                    "{} is not an IP address and port: expected e.g. \"127.0.0.1:8765\", \
                     \"0.0.0.0:8765\" or \"[::1]:8765\"",
                    quote(&f.address)
                ),
            );
        }
        for (i, t) in f.topics.iter().enumerate() {
            if !t.starts_with("pipebot/") {
                return fail(
                    &format!("foxglove.topics[{i}]"),
                    format!(
                        "{}: expected a pipebot topic such as \"pipebot/imu\"",
                        quote(t)
                    ),
                );
            }
        }
        Ok(())
    }

    /// `[probes]` and `[sim.water]`: the circuits named are EZO circuits.
    fn validate_probes(&self) -> Check {
        const CIRCUITS: [&str; 5] = ["rtd", "ph", "orp", "ec", "do"];
        let lists = [
            ("probes.fitted", &self.probes.fitted),
            ("sim.water.fouled", &self.sim.water.fouled),
            ("sim.water.absent", &self.sim.water.absent),
        ];
        for (key, list) in lists {
            for (i, c) in list.iter().enumerate() {
                if !CIRCUITS.contains(&c.as_str()) {
                    return fail(
                        &format!("{key}[{i}]"),
                        format!(
                            "{}: expected one of the EZO circuits {}",
                            quote(c),
                            CIRCUITS.join(", ")
                        ),
                    );
                }
            }
        }
        Ok(())
    }

    /// Keys that depend on each other (every value already in range).
    fn validate_across(&self) -> Check {
        for (i, p) in self.sim.water.plumes.iter().enumerate() {
            if p.end_m <= p.start_m {
                return fail(
                    &format!("sim.water.plumes[{i}].end_m"),
                    format!(
                        "{} m is not after start_m ({} m): a plume is a stretch of pipe",
                        p.end_m, p.start_m
                    ),
                );
            }
        }
        let s = &self.supervisor;
        for key in [
            "supervisor.restart_backoff_max_ms",
            "supervisor.retry_backoff_max_ms",
        ] {
            let v = if key.ends_with("restart_backoff_max_ms") {
                s.restart_backoff_max_ms
            } else {
                s.retry_backoff_max_ms
            };
            if v < s.restart_backoff_ms {
                return fail(
                    key,
                    format!(
                        "{v} ms is below supervisor.restart_backoff_ms ({} ms)",
                        s.restart_backoff_ms
                    ),
                );
            }
        }
        let l = &self.link;
        if l.reconnect_backoff_max_ms < l.reconnect_backoff_ms {
            return fail(
                "link.reconnect_backoff_max_ms",
                format!(
                    "{} ms is below link.reconnect_backoff_ms ({} ms)",
                    l.reconnect_backoff_max_ms, l.reconnect_backoff_ms
                ),
            );
        }

        let lo = &self.localizer;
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
        if lo.z_hit + lo.z_short + lo.z_max + lo.z_rand <= 0.0 {
            return fail(
                "localizer.z_hit",
                "the beam model's weights z_hit, z_short, z_max, z_rand sum to 0".to_owned(),
            );
        }

        let w = &self.watchdog;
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

        let so = &self.sonar;
        if so.echo_timeout_us as u64 >= so.period_ms as u64 * 1000 {
            return fail(
                "sonar.echo_timeout_us",
                format!(
                    "{} µs does not fit in sonar.period_ms ({} ms): the next trigger would cut the echo",
                    so.echo_timeout_us, so.period_ms
                ),
            );
        }

        let r = &self.robot;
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

        let c = &self.control;
        if c.rate_hz > self.imu.odr_hz as f64 {
            return fail(
                "control.rate_hz",
                format!(
                    "{} Hz exceeds imu.odr_hz ({} Hz): the loop runs on IMU samples",
                    c.rate_hz, self.imu.odr_hz
                ),
            );
        }
        let period_ms = 1e3 / c.rate_hz;
        if self.motor.command_timeout_ms < period_ms {
            return fail(
                "motor.command_timeout_ms",
                format!(
                    "{} ms is shorter than one control period ({period_ms:.1} ms at control.rate_hz): every command would be stale",
                    self.motor.command_timeout_ms
                ),
            );
        }

        let r = &self.recorder;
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
        Ok(())
    }
}

impl crate::model::RealtimeConfig {
    /// `[realtime]`: no CPU listed twice (the numbers and priorities are in [`crate::BOUNDS`]).
    fn validate(&self) -> Check {
        for (key, cpus) in [
            ("realtime.driver_cpus", &self.driver_cpus),
            ("realtime.controller_cpus", &self.controller_cpus),
            ("realtime.other_cpus", &self.other_cpus),
        ] {
            for (n, cpu) in cpus.iter().enumerate() {
                if cpus[..n].contains(cpu) {
                    return fail(&format!("{key}[{n}]"), format!("CPU {cpu} is listed twice"));
                }
            }
        }
        Ok(())
    }
}
