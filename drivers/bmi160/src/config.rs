//! Typed BMI160 configuration: ODR, ranges, mounting, and the driver's own settings.

use nalgebra::{Rotation3, Vector3};
use pipebot_config::ImuConfig;

use crate::regs;

/// Output data rate, as the BMI160's ODR code `n` (rate = 100·2^(n−8) Hz).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Odr(u8);

impl Odr {
    /// The code for a rate in Hz usable by both accel (codes 1–12) and gyro (6–13): 25, 50,
    /// 100, 200, 400, 800 or 1600 Hz (`n = 8 + log2(Hz/100)`).
    pub const fn from_hz(hz: u32) -> Option<Self> {
        match hz {
            25 => Some(Self(6)),
            50 => Some(Self(7)),
            100 => Some(Self(8)),
            200 => Some(Self(9)),
            400 => Some(Self(10)),
            800 => Some(Self(11)),
            1600 => Some(Self(12)),
            _ => None,
        }
    }

    /// The register code (bits 3:0 of ACC_CONF and GYR_CONF).
    pub const fn code(self) -> u8 {
        self.0
    }

    /// The rate, Hz.
    pub const fn hz(self) -> u32 {
        // 100·2^(n−8) = 25 600 / 2^(16−n).
        25_600 >> (16 - self.0)
    }

    /// Sample period in sensortime ticks (39.0625 µs): 25 600 / rate, a power of two.
    pub const fn period_ticks(self) -> u32 {
        1 << (16 - self.0)
    }

    /// Sample period, µs (rounded).
    pub const fn period_us(self) -> u32 {
        (1_000_000 + self.hz() / 2) / self.hz()
    }
}

/// Accelerometer range (ACC_RANGE codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AccRange {
    /// ±2 g, 16384 LSB/g.
    G2,
    /// ±4 g, 8192 LSB/g.
    G4,
    /// ±8 g, 4096 LSB/g.
    G8,
    /// ±16 g, 2048 LSB/g.
    G16,
}

impl AccRange {
    /// The range for ±`g`.
    pub const fn from_g(g: u32) -> Option<Self> {
        match g {
            2 => Some(Self::G2),
            4 => Some(Self::G4),
            8 => Some(Self::G8),
            16 => Some(Self::G16),
            _ => None,
        }
    }

    /// The ACC_RANGE register code.
    pub const fn code(self) -> u8 {
        match self {
            Self::G2 => 0x03,
            Self::G4 => 0x05,
            Self::G8 => 0x08,
            Self::G16 => 0x0C,
        }
    }

    /// Sensitivity, LSB per g.
    pub const fn lsb_per_g(self) -> f64 {
        match self {
            Self::G2 => 16_384.0,
            Self::G4 => 8_192.0,
            Self::G8 => 4_096.0,
            Self::G16 => 2_048.0,
        }
    }
}

/// Gyro range (GYR_RANGE codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GyrRange {
    /// ±2000 °/s, 16.4 LSB/(°/s).
    Dps2000,
    /// ±1000 °/s, 32.8 LSB/(°/s).
    Dps1000,
    /// ±500 °/s, 65.6 LSB/(°/s).
    Dps500,
    /// ±250 °/s, 131.2 LSB/(°/s).
    Dps250,
    /// ±125 °/s, 262.4 LSB/(°/s).
    Dps125,
}

impl GyrRange {
    /// The range for ±`dps` °/s.
    pub const fn from_dps(dps: u32) -> Option<Self> {
        match dps {
            2000 => Some(Self::Dps2000),
            1000 => Some(Self::Dps1000),
            500 => Some(Self::Dps500),
            250 => Some(Self::Dps250),
            125 => Some(Self::Dps125),
            _ => None,
        }
    }

    /// The GYR_RANGE register code.
    pub const fn code(self) -> u8 {
        match self {
            Self::Dps2000 => 0x00,
            Self::Dps1000 => 0x01,
            Self::Dps500 => 0x02,
            Self::Dps250 => 0x03,
            Self::Dps125 => 0x04,
        }
    }

    /// Sensitivity, LSB per °/s.
    pub const fn lsb_per_dps(self) -> f64 {
        match self {
            Self::Dps2000 => 16.4,
            Self::Dps1000 => 32.8,
            Self::Dps500 => 65.6,
            Self::Dps250 => 131.2,
            Self::Dps125 => 262.4,
        }
    }
}

/// Driver settings that are not keys of `[imu]` in the configuration (defaults documented per
/// field).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bmi160Options {
    /// Time to wait for the reply to an I²C request, ms. Default 50.
    pub reply_timeout_ms: u64,
    /// Retries of a failed or unanswered request (and of the power-up sequence) before the
    /// driver gives up, count. Default 3.
    pub max_retries: u32,
    /// Interval between PMU_STATUS polls, ms. Default 10.
    pub pmu_poll_interval_ms: u64,
    /// Time PMU_STATUS may take to show both sensors in normal mode after the gyro wait, ms,
    /// before the power-up commands are repeated. Default 100.
    pub pmu_timeout_ms: u64,
    /// Time to wait for [`Bmi160::set_at_rest`](crate::Bmi160::set_at_rest) before skipping
    /// fast offset compensation, ms. Default 10 000.
    pub foc_rest_timeout_ms: u64,
    /// Interval between STATUS polls for foc_rdy, ms. Default 20.
    pub foc_poll_interval_ms: u64,
    /// Time the FOC may take, ms (the datasheet gives about 250 ms). Default 1000.
    pub foc_timeout_ms: u64,
    /// Interval of the TEMPERATURE reads while streaming, ms. Default 1000.
    pub temperature_period_ms: u64,
    /// Consecutive bursts with all six raw values unchanged after which samples are flagged
    /// `IMU_FLAG_FROZEN`. Default 20.
    pub frozen_bursts: u32,
    /// Delay from the burst frame's MCU time stamp to the BMI160 latching the burst, µs: at
    /// 400 kHz the address, register pointer, repeated start and read address take about
    /// 3 × 9 bits × 2.5 µs. Default 70.
    pub latch_delay_us: f64,
    /// Time constant of the sensortime → MCU time fit, s. Default 10.
    pub time_fit_window_s: f64,
}

impl Default for Bmi160Options {
    fn default() -> Self {
        Self {
            reply_timeout_ms: 50,
            max_retries: 3,
            pmu_poll_interval_ms: 10,
            pmu_timeout_ms: 100,
            foc_rest_timeout_ms: 10_000,
            foc_poll_interval_ms: 20,
            foc_timeout_ms: 1_000,
            temperature_period_ms: 1_000,
            frozen_bursts: 20,
            latch_delay_us: 70.0,
            time_fit_window_s: 10.0,
        }
    }
}

/// A configuration the driver cannot run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Bmi160ConfigError {
    /// `imu.odr_hz` is not a BMI160 rate.
    #[error("imu.odr_hz = {0} Hz: the BMI160 runs at 25, 50, 100, 200, 400, 800 or 1600 Hz")]
    Odr(u32),
    /// `imu.odr_hz` is above what the MCU streams.
    #[error(
        "imu.odr_hz = {0} Hz: the MCU streams IMU bursts at most every 1000 µs (PROTOCOL.md \
         6.14), so at most 800 Hz"
    )]
    OdrTooFastForStream(u32),
    /// `imu.accel_range_g` is not a BMI160 range.
    #[error("imu.accel_range_g = {0}: expected 2, 4, 8 or 16")]
    AccRange(u32),
    /// `imu.gyro_range_dps` is not a BMI160 range.
    #[error("imu.gyro_range_dps = {0}: expected 125, 250, 500, 1000 or 2000")]
    GyrRange(u32),
    /// `imu.i2c_address` is not a BMI160 address.
    #[error("imu.i2c_address = {0:#04x}: a BMI160 answers at 0x68 (SDO low) or 0x69 (SDO high)")]
    Address(u8),
}

/// The validated, typed configuration the driver runs with.
#[derive(Debug, Clone, PartialEq)]
pub struct Bmi160Config {
    /// 7-bit I²C address.
    pub addr: u8,
    /// Output data rate of accel and gyro.
    pub odr: Odr,
    /// Accelerometer range.
    pub acc_range: AccRange,
    /// Gyro range.
    pub gyr_range: GyrRange,
    /// Sensor → robot frame rotation (`v_robot = R · v_sensor`), from `mounting_rpy_deg`
    /// applied z-y-x: `R = Rz(yaw) · Ry(pitch) · Rx(roll)`.
    pub mounting: Rotation3<f64>,
    /// Run fast offset compensation during init (when at rest).
    pub fast_offset_compensation: bool,
    /// The driver's own settings.
    pub options: Bmi160Options,
}

impl Bmi160Config {
    /// Validates and types an `[imu]` section.
    pub fn new(imu: &ImuConfig, options: Bmi160Options) -> Result<Self, Bmi160ConfigError> {
        if !matches!(imu.i2c_address, 0x68 | 0x69) {
            return Err(Bmi160ConfigError::Address(imu.i2c_address));
        }
        let odr = Odr::from_hz(imu.odr_hz).ok_or(Bmi160ConfigError::Odr(imu.odr_hz))?;
        if odr.period_us() < 1_000 {
            return Err(Bmi160ConfigError::OdrTooFastForStream(imu.odr_hz));
        }
        let acc_range = AccRange::from_g(imu.accel_range_g)
            .ok_or(Bmi160ConfigError::AccRange(imu.accel_range_g))?;
        let gyr_range = GyrRange::from_dps(imu.gyro_range_dps)
            .ok_or(Bmi160ConfigError::GyrRange(imu.gyro_range_dps))?;
        let [roll, pitch, yaw] = imu.mounting_rpy_deg.map(f64::to_radians);
        Ok(Self {
            addr: imu.i2c_address,
            odr,
            acc_range,
            gyr_range,
            mounting: Rotation3::from_euler_angles(roll, pitch, yaw),
            fast_offset_compensation: imu.fast_offset_compensation,
            options,
        })
    }

    /// ACC_CONF value: normal bandwidth, no undersampling, the ODR.
    pub fn acc_conf(&self) -> u8 {
        (regs::BANDWIDTH_NORMAL << 4) | self.odr.code()
    }

    /// GYR_CONF value: normal bandwidth, the ODR.
    pub fn gyr_conf(&self) -> u8 {
        (regs::BANDWIDTH_NORMAL << 4) | self.odr.code()
    }

    /// FOC_CONF value: gyro FOC on, and accel targets for the robot upright at rest (gravity
    /// reaction +1 g along the robot's +z), expressed in sensor axes through the mounting.
    /// An accel axis is given a ±1 g target only if it lies within 10° of the vertical, 0 g if
    /// within 10° of horizontal; with a skewed mounting accel FOC is left off (gyro only).
    pub fn foc_conf(&self) -> u8 {
        let up_in_sensor = self.mounting.inverse() * Vector3::z();
        let cos10 = 10f64.to_radians().cos();
        let sin10 = 10f64.to_radians().sin();
        let mut targets = [0u8; 3];
        for (t, &c) in targets.iter_mut().zip(up_in_sensor.iter()) {
            *t = if c >= cos10 {
                regs::foc::PLUS_1G
            } else if c <= -cos10 {
                regs::foc::MINUS_1G
            } else if c.abs() <= sin10 {
                regs::foc::ZERO_G
            } else {
                return regs::foc::GYR_EN;
            };
        }
        regs::foc::GYR_EN
            | (targets[0] << regs::foc::X_SHIFT)
            | (targets[1] << regs::foc::Y_SHIFT)
            | (targets[2] << regs::foc::Z_SHIFT)
    }
}
