//! Configuration of the virtual MCU: what `pipebot_config` says about the robot and the link,
//! plus the emulation's own knobs (boot timing, buffer sizes, fault injection).

use std::path::PathBuf;

use pipebot_config::{Config, SimWaterConfig};
use pipebot_sim_ezo::{Circuit, CircuitFault, WaterState};

use crate::probes::{Plume, PressureParams, WaterProfile};

/// Everything the virtual MCU needs; build it with [`VmcuConfig::from_config`] and adjust the
/// test knobs as needed. [`Default`] is `from_config(&Config::default())`.
#[derive(Debug, Clone, PartialEq)]
pub struct VmcuConfig {
    /// Line rate, baud (8N1: 10 bit times per byte on the wire).
    pub baud: u32,
    /// Pace the bytes to the host at `baud` (a pty itself transfers at memory speed). When
    /// false the virtual UART has no wire time and never overflows.
    pub pace_bytes: bool,
    /// MCU µs clock at every boot (wrapping u32; the default 4 000 000 000 wraps after ~4.9 min
    /// so that the host's wrap handling is exercised).
    pub clock_start_us: u32,
    /// How much faster the MCU crystal runs than the host clock, ppm.
    pub clock_drift_ppm: f64,
    /// Optional symlink kept pointing at the current pty slave (as a udev rule names the
    /// device); created or replaced at spawn and replug, removed at unplug and stop.
    pub link_path: Option<PathBuf>,
    /// Firmware id sent in `Hello`, printable ASCII NUL-padded.
    pub firmware_id: [u8; 8],
    /// Boot counter of the first boot (the EEPROM value at spawn); +1 at every later reset.
    pub boot_count: u32,
    /// Time from a reset to the first `Hello`, ms (the bootloader window; frames received in it
    /// are swallowed, as the Mega's bootloader does).
    pub boot_delay_ms: u32,
    /// Period of the repeated `Hello` until the first valid frame arrives, ms (PROTOCOL.md 8.1).
    pub hello_repeat_ms: u32,
    /// Emulate the Mega's DTR reset: a host opening the port reboots the MCU (cause EXTERNAL).
    /// Off by default; without it a host that opens the port before the MCU has heard a valid
    /// frame gets a `Hello` within ~10 ms of opening.
    pub reset_on_open: bool,
    /// The L298N current-sense pins are wired: `Hello` says `CURRENT_SENSE` and `Status`
    /// carries the plant's motor currents.
    pub current_sense: bool,
    /// Transmit buffer of the MCU's UART, bytes; a frame that does not fit is dropped whole and
    /// `TX_OVERFLOW` set.
    pub tx_buffer_bytes: usize,
    /// The BMI160 behind the I²C bridge.
    pub imu: Bmi160Params,
    /// The HC-SR04 rangefinder.
    pub sonar: SonarParams,
    /// Encoder counts per wheel revolution, x4 decoding (4 · PPR · gear ratio).
    pub counts_per_wheel_rev: f64,
    /// Wiring of each motor: +1, or −1 for a motor wired the other way round (a positive duty
    /// then turns the wheel backwards; the encoder is unaffected).
    pub motor_polarity: [i8; 3],
    /// PWM resolution of the bridge outputs, bits (8 = the Mega's `analogWrite`, duty
    /// `|duty| >> 7`; 15 = no quantisation).
    pub pwm_bits: u8,
    /// Longest plant integration step, µs of MCU time (the plant is stepped to every event in
    /// steps no longer than this).
    pub plant_step_us: u32,
    /// Corruption injector at spawn: flip one random bit in 1 of this many bytes sent to the
    /// host (0 = off); see [`VirtualMcu::set_corruption`](crate::VirtualMcu::set_corruption).
    pub corruption_one_in: u32,
    /// Seed of the corruption injector's random numbers.
    pub corruption_seed: u64,
    /// Entries kept in each of the frame log and the motor log (oldest dropped first).
    pub log_capacity: usize,
    /// The true water chemistry along the route, as the EZO probes see it (protocol version
    /// 3): a base water and plumes by arc length. Default: the base water everywhere.
    pub water: WaterProfile,
    /// The line-pressure transducer on the ADC (channel, full scale).
    pub pressure: PressureParams,
    /// Seed of the EZO circuits' noise.
    pub ezo_seed: u64,
    /// Faults the EZO circuits have from the start (e.g. [`CircuitFault::Absent`]: the address
    /// is not acknowledged); they persist across MCU resets, as the circuits keep their power.
    pub ezo_faults: Vec<(Circuit, CircuitFault)>,
    /// Circuits whose probe is fouled from the start (slow, biased, wandering: it never
    /// settles; `pipebot_sim_ezo::ProbeCondition::fouled`).
    pub ezo_fouled: Vec<Circuit>,
    /// Raw I²C requests the MCU holds, running one included (PROTOCOL.md 8.9: at least 2; the
    /// firmware holds 4); a request beyond it is answered `Busy`.
    pub raw_queue_len: usize,
}

/// The emulated BMI160 (docs/hardware.md) and its errors.
#[derive(Debug, Clone, PartialEq)]
pub struct Bmi160Params {
    /// 7-bit I²C address (0x68, or 0x69 with SDO high); other addresses NACK.
    pub address: u8,
    /// Value of CHIP_ID (0x00); 0xD1 for a BMI160, anything else to test the host's check.
    pub chip_id: u8,
    /// Accelerometer bias added to the plant's specific force, m/s², sensor axes.
    pub accel_bias_m_s2: [f64; 3],
    /// Gyro bias added to the plant's rate, rad/s, sensor axes.
    pub gyro_bias_rad_s: [f64; 3],
    /// SENSORTIME at spawn, ticks of 39.0625 µs (24 bits; set near 0xFF_FFFF to make the
    /// counter wrap early in a test instead of after 655 s).
    pub sensortime_start_ticks: u32,
}

impl Default for Bmi160Params {
    fn default() -> Self {
        Self {
            address: 0x68,
            chip_id: crate::bmi160::CHIP_ID_BMI160,
            accel_bias_m_s2: [0.0; 3],
            gyro_bias_rad_s: [0.0; 3],
            sensortime_start_ticks: 0,
        }
    }
}

/// The emulated HC-SR04.
#[derive(Debug, Clone, PartialEq)]
pub struct SonarParams {
    /// True speed of sound in the medium, m/s (from `SonarConfig::sound_speed_m_s`).
    pub sound_speed_m_s: f64,
    /// Shortest distance that gives an echo, m (HC-SR04: 0.02).
    pub min_range_m: f64,
    /// Longest distance that gives an echo, m (HC-SR04: 4.0).
    pub max_range_m: f64,
    /// Delay from the trigger's rising edge to the echo's rising edge, µs: the 10 µs trigger
    /// pulse plus the module's 8-cycle 40 kHz burst and internal latency.
    pub echo_delay_us: u32,
}

impl Default for SonarParams {
    fn default() -> Self {
        Self {
            sound_speed_m_s: 331.3 + 0.606 * 20.0,
            min_range_m: 0.02,
            max_range_m: 4.0,
            echo_delay_us: 460,
        }
    }
}

impl VmcuConfig {
    /// The virtual MCU for a daemon configuration: link baud, `[sim]` clock and pacing,
    /// current sense, IMU address, the sonar's medium and range, the encoder resolution, the
    /// water along the route and the probes' faults (`[sim.water]`), the pressure
    /// transducer's channel and full scale (`[probes]`).
    pub fn from_config(config: &Config) -> Self {
        let r = &config.robot;
        Self {
            baud: config.link.baud,
            pace_bytes: config.sim.pace_bytes,
            clock_start_us: config.sim.clock_start_us,
            clock_drift_ppm: config.sim.clock_drift_ppm,
            link_path: None,
            firmware_id: *b"vmcu-1\0\0",
            boot_count: 1,
            boot_delay_ms: 50,
            hello_repeat_ms: 1000,
            reset_on_open: false,
            current_sense: config.motor.current_sense,
            tx_buffer_bytes: 256,
            imu: Bmi160Params {
                address: config.imu.i2c_address,
                ..Bmi160Params::default()
            },
            sonar: SonarParams {
                sound_speed_m_s: config.sonar.sound_speed_m_s(),
                min_range_m: config.sonar.min_range_m,
                max_range_m: config.sonar.max_range_m,
                ..SonarParams::default()
            },
            counts_per_wheel_rev: 4.0 * f64::from(r.encoder_ppr) * r.gear_ratio,
            motor_polarity: [1; 3],
            pwm_bits: 8,
            plant_step_us: 1000,
            corruption_one_in: 0,
            corruption_seed: 0x5EED_0FC0_440B,
            log_capacity: 65_536,
            water: water_profile(&config.sim.water),
            pressure: PressureParams {
                channel: config.probes.pressure_channel,
                full_scale_kpa: config.probes.pressure_full_scale_kpa,
                ..PressureParams::default()
            },
            ezo_seed: 0xE20_5EED,
            ezo_faults: circuits(&config.sim.water.absent)
                .map(|c| (c, CircuitFault::Absent))
                .collect(),
            ezo_fouled: circuits(&config.sim.water.fouled).collect(),
            raw_queue_len: 4,
        }
    }

    /// Wire time of `bytes` bytes at the configured baud, µs of MCU time (0 when not paced).
    pub fn wire_time_us(&self, bytes: usize) -> f64 {
        if self.pace_bytes && self.baud > 0 {
            bytes as f64 * 10.0e6 / f64::from(self.baud)
        } else {
            0.0
        }
    }
}

/// The water of `[sim.water]`: its base water and its plumes (which keep the base's pH and
/// DO: the configuration gives a plume its conductivity and ORP only).
pub fn water_profile(w: &SimWaterConfig) -> WaterProfile {
    WaterProfile {
        base: WaterState {
            ph: w.ph,
            orp_mv: w.orp_mv,
            ec_us_cm: w.ec_us_cm,
            do_mg_l: w.do_mg_l,
            temp_c: w.temp_c,
        },
        plumes: w
            .plumes
            .iter()
            .map(|p| Plume {
                start_m: p.start_m,
                end_m: p.end_m,
                ramp_m: p.ramp_m,
                ec_us_cm: p.ec_us_cm,
                orp_mv: p.orp_mv,
                ph: None,
                do_mg_l: None,
            })
            .collect(),
    }
}

/// The emulator's circuits named by the configuration's keys (`rtd`, `ph`, `orp`, `ec`,
/// `do`; validated by `pipebot_config`, an unknown key is skipped).
fn circuits(keys: &[String]) -> impl Iterator<Item = Circuit> + '_ {
    keys.iter().filter_map(|k| match k.as_str() {
        "ph" => Some(Circuit::Ph),
        "orp" => Some(Circuit::Orp),
        "ec" => Some(Circuit::Ec),
        "do" => Some(Circuit::Do),
        "rtd" => Some(Circuit::Rtd),
        _ => None,
    })
}

impl Default for VmcuConfig {
    fn default() -> Self {
        Self::from_config(&Config::default())
    }
}
