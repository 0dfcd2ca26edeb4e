//! BMI160 register map (Bosch BST-BMI160-DS000, `bmi160_defs.h`): addresses, command codes and
//! bit fields, as named constants.

/// Chip identification, reads [`CHIP_ID_VALUE`].
pub const CHIP_ID: u8 = 0x00;
/// The value every BMI160 returns from [`CHIP_ID`].
pub const CHIP_ID_VALUE: u8 = 0xD1;
/// Error flags: bit 0 fatal error, bits 4:1 error code, bit 6 dropped command.
pub const ERR_REG: u8 = 0x02;
/// Power mode status: accel bits 5:4, gyro bits 3:2 (0 suspend, 1 normal, 2 low power,
/// 3 fast start-up).
pub const PMU_STATUS: u8 = 0x03;
/// First data register: GYR_X low byte; the 16-byte burst 0x0C–0x1B holds gyro xyz, accel
/// xyz (i16 LE), sensortime (u24 LE) and STATUS.
pub const DATA: u8 = 0x0C;
/// GYR_X low byte (gyro y and z follow, 2 bytes each).
pub const GYR_X_L: u8 = 0x0C;
/// ACC_X low byte (accel y and z follow, 2 bytes each).
pub const ACC_X_L: u8 = 0x12;
/// SENSORTIME, 24-bit little-endian, 39.0625 µs per LSB.
pub const SENSORTIME: u8 = 0x18;
/// Status: data-ready, NVM and FOC-ready bits.
pub const STATUS: u8 = 0x1B;
/// Die temperature, i16 LE: 0x0000 = 23 °C, 1/512 K per LSB, 0x8000 invalid.
pub const TEMPERATURE: u8 = 0x20;
/// Accelerometer configuration: bits 3:0 ODR, 6:4 bandwidth, 7 undersampling.
pub const ACC_CONF: u8 = 0x40;
/// Accelerometer range.
pub const ACC_RANGE: u8 = 0x41;
/// Gyro configuration: bits 3:0 ODR, 5:4 bandwidth.
pub const GYR_CONF: u8 = 0x42;
/// Gyro range.
pub const GYR_RANGE: u8 = 0x43;
/// Fast offset compensation configuration.
pub const FOC_CONF: u8 = 0x69;
/// First offset register (OFFSET_0, accel x); the seven offset registers are 0x71–0x77.
pub const OFFSET_0: u8 = 0x71;
/// OFFSET_6 (0x77): gyro offset MSBs in bits 5:0, offset enables in bits 7:6.
pub const OFFSET_6: u8 = 0x77;
/// Command register.
pub const CMD: u8 = 0x7E;

/// Length of the data burst from [`DATA`], bytes.
pub const BURST_LEN: u8 = 16;

/// Command codes for [`CMD`].
pub mod cmd {
    /// Start fast offset compensation.
    pub const START_FOC: u8 = 0x03;
    /// Accelerometer to normal mode (wait ≥ 4 ms).
    pub const ACC_NORMAL: u8 = 0x11;
    /// Gyro to normal mode (wait ≥ 80 ms).
    pub const GYR_NORMAL: u8 = 0x15;
    /// Flush the FIFO.
    pub const FIFO_FLUSH: u8 = 0xB0;
    /// Soft reset: all registers to their defaults (wait ≥ 1 ms).
    pub const SOFT_RESET: u8 = 0xB6;
}

/// Bits of [`STATUS`].
pub mod status {
    /// New accelerometer data.
    pub const DRDY_ACC: u8 = 1 << 7;
    /// New gyro data.
    pub const DRDY_GYR: u8 = 1 << 6;
    /// NVM ready.
    pub const NVM_RDY: u8 = 1 << 4;
    /// Fast offset compensation done.
    pub const FOC_RDY: u8 = 1 << 3;
}

/// Fields of [`PMU_STATUS`].
pub mod pmu {
    /// Power mode code "normal".
    pub const NORMAL: u8 = 1;

    /// Accelerometer power mode (bits 5:4).
    pub const fn acc(pmu_status: u8) -> u8 {
        (pmu_status >> 4) & 0b11
    }

    /// Gyro power mode (bits 3:2).
    pub const fn gyr(pmu_status: u8) -> u8 {
        (pmu_status >> 2) & 0b11
    }
}

/// Fields of [`ERR_REG`].
pub mod err {
    /// Fatal chip error.
    pub const FATAL: u8 = 1 << 0;
    /// A command was dropped.
    pub const DROP_CMD: u8 = 1 << 6;

    /// Error code (bits 4:1).
    pub const fn code(err_reg: u8) -> u8 {
        (err_reg >> 1) & 0x0F
    }
}

/// Fields of [`FOC_CONF`].
pub mod foc {
    /// Enable gyro offset compensation.
    pub const GYR_EN: u8 = 1 << 6;
    /// Accel target code: +1 g.
    pub const PLUS_1G: u8 = 1;
    /// Accel target code: −1 g.
    pub const MINUS_1G: u8 = 2;
    /// Accel target code: 0 g.
    pub const ZERO_G: u8 = 3;
    /// Shift of the x target (bits 5:4).
    pub const X_SHIFT: u8 = 4;
    /// Shift of the y target (bits 3:2).
    pub const Y_SHIFT: u8 = 2;
    /// Shift of the z target (bits 1:0).
    pub const Z_SHIFT: u8 = 0;
}

/// Bits of [`OFFSET_6`].
pub mod offset {
    /// Apply the gyro offsets.
    pub const GYR_OFF_EN: u8 = 1 << 7;
    /// Apply the accel offsets.
    pub const ACC_OFF_EN: u8 = 1 << 6;
}

/// Bandwidth code "normal" for ACC_CONF bits 6:4 / GYR_CONF bits 5:4.
pub const BANDWIDTH_NORMAL: u8 = 2;

/// Sensortime resolution, µs per LSB (1/25 600 s).
pub const SENSORTIME_US_PER_LSB: f64 = 39.0625;

/// The sensortime counter's modulus (24 bits; it wraps every 655.36 s).
pub const SENSORTIME_MODULUS: u32 = 1 << 24;
