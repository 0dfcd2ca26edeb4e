//! The BMI160's I²C register file, as far as the pipebot host driver uses it.
//!
//! What is emulated is listed in the crate docs ("BMI160").

use pipebot_wire::I2cStatus;

use crate::config::Bmi160Params;
use crate::plant::{ImuTruth, STANDARD_GRAVITY};

/// CHIP_ID of a BMI160.
pub const CHIP_ID_BMI160: u8 = 0xD1;

const REG_CHIP_ID: usize = 0x00;
const REG_ERR: usize = 0x02;
const REG_PMU_STATUS: usize = 0x03;
const REG_DATA_GYR: usize = 0x0C;
const REG_DATA_ACC: usize = 0x12;
const REG_SENSORTIME: usize = 0x18;
const REG_STATUS: usize = 0x1B;
const REG_TEMPERATURE: usize = 0x20;
const REG_ACC_CONF: usize = 0x40;
const REG_ACC_RANGE: usize = 0x41;
const REG_GYR_CONF: usize = 0x42;
const REG_GYR_RANGE: usize = 0x43;
const REG_FOC_CONF: usize = 0x69;
const REG_OFFSET: usize = 0x71;
const REG_OFFSET_EN: usize = 0x77;
const REG_CMD: usize = 0x7E;
const REG_COUNT: usize = 0x80;

const ERR_DROP_CMD: u8 = 1 << 6;
const STATUS_DRDY_ACC: u8 = 1 << 7;
const STATUS_DRDY_GYR: u8 = 1 << 6;
const STATUS_NVM_RDY: u8 = 1 << 4;
const STATUS_FOC_RDY: u8 = 1 << 3;
const OFFSET_EN_ACC: u8 = 1 << 6;
const OFFSET_EN_GYR: u8 = 1 << 7;

/// Soft-reset duration, µs.
pub const SOFT_RESET_US: u64 = 1_000;
/// Accelerometer start-up from suspend, µs.
pub const ACC_STARTUP_US: u64 = 4_000;
/// Gyro start-up from suspend, µs.
pub const GYR_STARTUP_US: u64 = 80_000;
/// Gyro start-up from fast start-up mode, µs.
pub const GYR_FAST_STARTUP_US: u64 = 10_000;
/// Fast offset compensation duration, µs.
pub const FOC_US: u64 = 250_000;
/// Accelerometer offset register resolution, g per LSB.
const ACC_OFFSET_G_PER_LSB: f64 = 0.0039;
/// Gyro offset register resolution, °/s per LSB.
const GYR_OFFSET_DPS_PER_LSB: f64 = 0.061;

/// Accelerometer power mode (PMU_STATUS bits 5:4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AccMode {
    /// 0: suspend.
    Suspend = 0,
    /// 1: normal.
    Normal = 1,
    /// 2: low power.
    LowPower = 2,
}

/// Gyro power mode (PMU_STATUS bits 3:2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GyrMode {
    /// 0: suspend.
    Suspend = 0,
    /// 1: normal.
    Normal = 1,
    /// 3: fast start-up.
    FastStartup = 3,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Action {
    Acc(AccMode),
    Gyr(GyrMode),
    Foc,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    done_at: u64,
    action: Action,
}

/// The register file and its timing. All times are simulation µs (MCU crystal, continuous).
#[derive(Debug, Clone)]
pub(crate) struct Bmi160 {
    params: Bmi160Params,
    regs: [u8; REG_COUNT],
    acc: AccMode,
    gyr: GyrMode,
    pending: Option<Pending>,
    booting_until: u64,
    foc_rdy: bool,
    acc_lsb_per_g: f64,
    gyr_lsb_per_dps: f64,
    acc_odr_code: u8,
    gyr_odr_code: u8,
    acc_read_sample: u64,
    gyr_read_sample: u64,
}

fn acc_scale(code: u8) -> Option<f64> {
    match code {
        0x03 => Some(16384.0),
        0x05 => Some(8192.0),
        0x08 => Some(4096.0),
        0x0C => Some(2048.0),
        _ => None,
    }
}

fn gyr_scale(code: u8) -> Option<f64> {
    match code {
        0x00 => Some(16.4),
        0x01 => Some(32.8),
        0x02 => Some(65.6),
        0x03 => Some(131.2),
        0x04 => Some(262.4),
        _ => None,
    }
}

/// Sensortime ticks (25.6 kHz) at simulation time `t_us`.
fn ticks(t_us: u64) -> u64 {
    t_us * 16 / 625
}

/// Sensortime ticks per sample at ODR code `n` (100·2^(n−8) Hz).
fn ticks_per_sample(odr_code: u8) -> u64 {
    1u64 << (16 - u32::from(odr_code.clamp(1, 15)))
}

fn saturate(v: f64) -> i16 {
    v.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

impl Bmi160 {
    /// A powered-up BMI160 (both sensors suspended).
    pub(crate) fn new(params: Bmi160Params) -> Self {
        let mut b = Self {
            params,
            regs: [0; REG_COUNT],
            acc: AccMode::Suspend,
            gyr: GyrMode::Suspend,
            pending: None,
            booting_until: 0,
            foc_rdy: false,
            acc_lsb_per_g: 16384.0,
            gyr_lsb_per_dps: 16.4,
            acc_odr_code: 8,
            gyr_odr_code: 8,
            acc_read_sample: 0,
            gyr_read_sample: 0,
        };
        b.defaults();
        b
    }

    /// Back to power-on state at `t` (the device is then busy for the soft-reset time).
    pub(crate) fn soft_reset(&mut self, t: u64) {
        self.defaults();
        self.booting_until = t + SOFT_RESET_US;
    }

    /// Changes the CHIP_ID the device presents.
    pub(crate) fn set_chip_id(&mut self, id: u8) {
        self.params.chip_id = id;
        self.regs[REG_CHIP_ID] = id;
    }

    /// Current power modes.
    pub(crate) fn modes(&self) -> (AccMode, GyrMode) {
        (self.acc, self.gyr)
    }

    fn defaults(&mut self) {
        self.regs = [0; REG_COUNT];
        self.regs[REG_CHIP_ID] = self.params.chip_id;
        self.regs[REG_ACC_CONF] = 0x28;
        self.regs[REG_ACC_RANGE] = 0x03;
        self.regs[REG_GYR_CONF] = 0x28;
        self.regs[REG_GYR_RANGE] = 0x00;
        self.regs[0x44] = 0x0B; // MAG_CONF
        self.regs[0x45] = 0x88; // FIFO_DOWNS
        self.regs[0x46] = 0x80; // FIFO_CONFIG_0
        self.regs[0x47] = 0x10; // FIFO_CONFIG_1
        self.acc = AccMode::Suspend;
        self.gyr = GyrMode::Suspend;
        self.pending = None;
        self.foc_rdy = false;
        self.acc_lsb_per_g = 16384.0;
        self.gyr_lsb_per_dps = 16.4;
        self.acc_odr_code = 8;
        self.gyr_odr_code = 8;
    }

    /// When the next internal transition completes, if one is in progress.
    pub(crate) fn next_event(&self) -> Option<u64> {
        self.pending.map(|p| p.done_at)
    }

    /// Completes the transition due at or before `t`; `truth` is the plant at that time (FOC
    /// measures it).
    pub(crate) fn advance(&mut self, t: u64, truth: &ImuTruth) {
        let Some(p) = self.pending else { return };
        if p.done_at > t {
            return;
        }
        self.pending = None;
        match p.action {
            Action::Acc(m) => {
                self.acc = m;
                self.acc_read_sample = self.sample(p.done_at, self.acc_odr_code);
            }
            Action::Gyr(m) => {
                self.gyr = m;
                self.gyr_read_sample = self.sample(p.done_at, self.gyr_odr_code);
            }
            Action::Foc => self.finish_foc(truth),
        }
    }

    /// Whether the device answers its address at `t`.
    pub(crate) fn responding(&self, t: u64) -> bool {
        t >= self.booting_until
    }

    fn sample(&self, t: u64, odr_code: u8) -> u64 {
        ticks(t) / ticks_per_sample(odr_code)
    }

    fn acc_active(&self) -> bool {
        self.acc != AccMode::Suspend
    }

    fn gyr_active(&self) -> bool {
        self.gyr == GyrMode::Normal
    }

    /// Burst read of `out.len()` registers from `reg` at `t`.
    pub(crate) fn read(
        &mut self,
        t: u64,
        reg: u8,
        out: &mut [u8],
        truth: &ImuTruth,
    ) -> Result<(), I2cStatus> {
        self.advance(t, truth);
        if !self.responding(t) {
            return Err(I2cStatus::AddressNack);
        }
        let image = self.render(t, truth);
        let start = usize::from(reg);
        for (i, b) in out.iter_mut().enumerate() {
            *b = image.get(start + i).copied().unwrap_or(0);
        }
        let end = start + out.len();
        let covers = |lo: usize, hi: usize| start < hi && end > lo;
        if covers(REG_DATA_GYR, REG_DATA_GYR + 6) {
            self.gyr_read_sample = self.sample(t, self.gyr_odr_code);
        }
        if covers(REG_DATA_ACC, REG_DATA_ACC + 6) {
            self.acc_read_sample = self.sample(t, self.acc_odr_code);
        }
        if covers(REG_ERR, REG_ERR + 1) {
            self.regs[REG_ERR] = 0;
        }
        Ok(())
    }

    /// Burst write of `data` to consecutive registers from `reg` at `t`.
    pub(crate) fn write(
        &mut self,
        t: u64,
        reg: u8,
        data: &[u8],
        truth: &ImuTruth,
    ) -> Result<(), I2cStatus> {
        self.advance(t, truth);
        if !self.responding(t) {
            return Err(I2cStatus::AddressNack);
        }
        for (i, &v) in data.iter().enumerate() {
            let r = usize::from(reg) + i;
            match r {
                REG_CMD => {
                    self.command(t, v);
                    if !self.responding(t) {
                        break; // soft reset: the rest of the burst is lost
                    }
                }
                REG_ACC_CONF..REG_CMD => {
                    self.regs[r] = v;
                    self.config_written(r, v);
                }
                _ => {} // read-only or reserved
            }
        }
        Ok(())
    }

    fn config_written(&mut self, r: usize, v: u8) {
        match r {
            REG_ACC_CONF if (1..=12).contains(&(v & 0x0F)) => self.acc_odr_code = v & 0x0F,
            REG_GYR_CONF if (6..=13).contains(&(v & 0x0F)) => self.gyr_odr_code = v & 0x0F,
            REG_ACC_RANGE => {
                if let Some(s) = acc_scale(v & 0x0F) {
                    self.acc_lsb_per_g = s;
                }
            }
            REG_GYR_RANGE => {
                if let Some(s) = gyr_scale(v & 0x07) {
                    self.gyr_lsb_per_dps = s;
                }
            }
            _ => {}
        }
    }

    fn command(&mut self, t: u64, cmd: u8) {
        if cmd == 0xB6 {
            self.soft_reset(t);
            return;
        }
        if self.pending.is_some() {
            self.regs[REG_ERR] |= ERR_DROP_CMD;
            return;
        }
        let acc_delay = |from: AccMode, to: AccMode| match (from, to) {
            (a, b) if a == b => 0,
            (_, AccMode::Suspend) => 0,
            (AccMode::Suspend, _) => ACC_STARTUP_US,
            _ => 0,
        };
        let gyr_delay = |from: GyrMode, to: GyrMode| match (from, to) {
            (a, b) if a == b => 0,
            (_, GyrMode::Suspend) => 0,
            (GyrMode::Suspend, _) => GYR_STARTUP_US,
            (GyrMode::FastStartup, GyrMode::Normal) => GYR_FAST_STARTUP_US,
            _ => 0,
        };
        let action = match cmd {
            0x10 => Action::Acc(AccMode::Suspend),
            0x11 => Action::Acc(AccMode::Normal),
            0x12 => Action::Acc(AccMode::LowPower),
            0x14 => Action::Gyr(GyrMode::Suspend),
            0x15 => Action::Gyr(GyrMode::Normal),
            0x17 => Action::Gyr(GyrMode::FastStartup),
            0x03 => {
                self.foc_rdy = false;
                Action::Foc
            }
            _ => return, // 0xB0 FIFO flush and the rest: nothing to emulate
        };
        let delay = match action {
            Action::Acc(m) => acc_delay(self.acc, m),
            Action::Gyr(m) => gyr_delay(self.gyr, m),
            Action::Foc => FOC_US,
        };
        let p = Pending {
            done_at: t + delay,
            action,
        };
        if delay == 0 {
            self.pending = Some(p);
            self.advance(t, &ImuTruth::default());
        } else {
            self.pending = Some(p);
        }
    }

    fn measured_g(&self, truth: &ImuTruth) -> [f64; 3] {
        core::array::from_fn(|k| {
            (truth.specific_force_m_s2[k] + self.params.accel_bias_m_s2[k]) / STANDARD_GRAVITY
        })
    }

    fn measured_dps(&self, truth: &ImuTruth) -> [f64; 3] {
        core::array::from_fn(|k| {
            (truth.rate_rad_s[k] + self.params.gyro_bias_rad_s[k]).to_degrees()
        })
    }

    fn gyr_offset(&self, k: usize) -> i16 {
        let lo = u16::from(self.regs[REG_OFFSET + 3 + k]);
        let hi = u16::from((self.regs[REG_OFFSET_EN] >> (2 * k)) & 0x03);
        let raw = (hi << 8) | lo; // 10-bit two's complement
        ((raw << 6) as i16) >> 6
    }

    fn finish_foc(&mut self, truth: &ImuTruth) {
        let conf = self.regs[REG_FOC_CONF];
        if self.acc == AccMode::Normal {
            let g = self.measured_g(truth);
            for (k, shift) in [4u8, 2, 0].into_iter().enumerate() {
                let target = match (conf >> shift) & 0x03 {
                    1 => 1.0,
                    2 => -1.0,
                    3 => 0.0,
                    _ => continue,
                };
                let off = ((target - g[k]) / ACC_OFFSET_G_PER_LSB)
                    .round()
                    .clamp(-128.0, 127.0);
                self.regs[REG_OFFSET + k] = (off as i8) as u8;
            }
        }
        if self.gyr == GyrMode::Normal && conf & (1 << 6) != 0 {
            let dps = self.measured_dps(truth);
            let mut en = self.regs[REG_OFFSET_EN] & 0xC0;
            for (k, d) in dps.iter().enumerate() {
                let off = (-d / GYR_OFFSET_DPS_PER_LSB).round().clamp(-512.0, 511.0) as i16;
                let raw = (off as u16) & 0x03FF;
                self.regs[REG_OFFSET + 3 + k] = (raw & 0xFF) as u8;
                en |= ((raw >> 8) as u8 & 0x03) << (2 * k);
            }
            self.regs[REG_OFFSET_EN] = en;
        }
        self.foc_rdy = true;
    }

    fn accel_counts(&self, truth: &ImuTruth) -> [i16; 3] {
        if !self.acc_active() {
            return [0; 3];
        }
        let g = self.measured_g(truth);
        let en = self.regs[REG_OFFSET_EN] & OFFSET_EN_ACC != 0;
        core::array::from_fn(|k| {
            let off = if en {
                f64::from(self.regs[REG_OFFSET + k] as i8) * ACC_OFFSET_G_PER_LSB
            } else {
                0.0
            };
            saturate((g[k] + off) * self.acc_lsb_per_g)
        })
    }

    fn gyro_counts(&self, truth: &ImuTruth) -> [i16; 3] {
        if !self.gyr_active() {
            return [0; 3];
        }
        let dps = self.measured_dps(truth);
        let en = self.regs[REG_OFFSET_EN] & OFFSET_EN_GYR != 0;
        core::array::from_fn(|k| {
            let off = if en {
                f64::from(self.gyr_offset(k)) * GYR_OFFSET_DPS_PER_LSB
            } else {
                0.0
            };
            saturate((dps[k] + off) * self.gyr_lsb_per_dps)
        })
    }

    /// The register file as a read at `t` sees it.
    fn render(&self, t: u64, truth: &ImuTruth) -> [u8; REG_COUNT] {
        let mut r = self.regs;
        r[REG_PMU_STATUS] = ((self.acc as u8) << 4) | ((self.gyr as u8) << 2);
        for (k, v) in self.gyro_counts(truth).into_iter().enumerate() {
            r[REG_DATA_GYR + 2 * k..REG_DATA_GYR + 2 * k + 2].copy_from_slice(&v.to_le_bytes());
        }
        for (k, v) in self.accel_counts(truth).into_iter().enumerate() {
            r[REG_DATA_ACC + 2 * k..REG_DATA_ACC + 2 * k + 2].copy_from_slice(&v.to_le_bytes());
        }
        let st = ((ticks(t) + u64::from(self.params.sensortime_start_ticks)) & 0xFF_FFFF) as u32;
        r[REG_SENSORTIME..REG_SENSORTIME + 3].copy_from_slice(&st.to_le_bytes()[..3]);
        let mut status = STATUS_NVM_RDY;
        if self.foc_rdy {
            status |= STATUS_FOC_RDY;
        }
        if self.acc_active() && self.sample(t, self.acc_odr_code) > self.acc_read_sample {
            status |= STATUS_DRDY_ACC;
        }
        if self.gyr_active() && self.sample(t, self.gyr_odr_code) > self.gyr_read_sample {
            status |= STATUS_DRDY_GYR;
        }
        r[REG_STATUS] = status;
        let temp = if self.acc == AccMode::Suspend && self.gyr == GyrMode::Suspend {
            i16::MIN
        } else {
            saturate((truth.temperature_c - 23.0) * 512.0)
        };
        r[REG_TEMPERATURE..REG_TEMPERATURE + 2].copy_from_slice(&temp.to_le_bytes());
        r[REG_CMD] = 0;
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level() -> ImuTruth {
        ImuTruth {
            specific_force_m_s2: [0.0, 0.0, STANDARD_GRAVITY],
            rate_rad_s: [0.0; 3],
            temperature_c: 25.0,
        }
    }

    fn rd(b: &mut Bmi160, t: u64, reg: u8, n: usize) -> Vec<u8> {
        let mut out = vec![0; n];
        b.read(t, reg, &mut out, &level()).unwrap();
        out
    }

    fn wr(b: &mut Bmi160, t: u64, reg: u8, v: u8) {
        b.write(t, reg, &[v], &level()).unwrap();
    }

    fn i16_at(d: &[u8], i: usize) -> i16 {
        i16::from_le_bytes([d[i], d[i + 1]])
    }

    #[test]
    fn chip_id_and_power_modes() {
        let mut b = Bmi160::new(Bmi160Params::default());
        assert_eq!(rd(&mut b, 0, 0x00, 1), [0xD1]);
        assert_eq!(rd(&mut b, 0, 0x03, 1), [0x00]);
        // Temperature invalid while both suspended, data zero.
        assert_eq!(i16_at(&rd(&mut b, 0, 0x20, 2), 0), i16::MIN);
        assert_eq!(rd(&mut b, 0, 0x0C, 12), [0; 12]);
        wr(&mut b, 1000, 0x7E, 0x11);
        assert_eq!(rd(&mut b, 4999, 0x03, 1), [0x00]);
        // A command during the start-up is dropped.
        wr(&mut b, 2000, 0x7E, 0x15);
        assert_eq!(rd(&mut b, 5000, 0x03, 1), [0x10]);
        assert_eq!(rd(&mut b, 5000, 0x02, 1), [ERR_DROP_CMD]);
        assert_eq!(rd(&mut b, 5000, 0x02, 1), [0], "ERR_REG clears when read");
        wr(&mut b, 6000, 0x7E, 0x15);
        assert_eq!(rd(&mut b, 85_999, 0x03, 1), [0x10]);
        assert_eq!(rd(&mut b, 86_000, 0x03, 1), [0x14]);
        let t = rd(&mut b, 86_000, 0x20, 2);
        assert_eq!(i16_at(&t, 0), 1024, "25 °C");
        // Soft reset: busy for 1 ms, then defaults.
        wr(&mut b, 100_000, 0x41, 0x0C);
        wr(&mut b, 100_000, 0x7E, 0xB6);
        let mut one = [0u8];
        assert_eq!(
            b.read(100_500, 0x41, &mut one, &level()),
            Err(I2cStatus::AddressNack)
        );
        assert_eq!(rd(&mut b, 101_000, 0x41, 1), [0x03]);
        assert_eq!(rd(&mut b, 101_000, 0x03, 1), [0x00]);
    }

    #[test]
    fn ranges_scale_and_saturate() {
        let params = Bmi160Params {
            gyro_bias_rad_s: [0.0, 0.0, 100f64.to_radians()],
            ..Bmi160Params::default()
        };
        let mut b = Bmi160::new(params);
        wr(&mut b, 0, 0x7E, 0x11);
        wr(&mut b, 5000, 0x7E, 0x15);
        let t = 100_000;
        let d = rd(&mut b, t, 0x0C, 12);
        assert_eq!(i16_at(&d, 10), 16384);
        assert_eq!(i16_at(&d, 4), 1640);
        for (code, lsb) in [(0x05, 8192), (0x08, 4096), (0x0C, 2048)] {
            wr(&mut b, t, 0x41, code);
            assert_eq!(i16_at(&rd(&mut b, t, 0x0C, 12), 10), lsb);
        }
        wr(&mut b, t, 0x41, 0x07); // reserved: scaling unchanged
        assert_eq!(i16_at(&rd(&mut b, t, 0x0C, 12), 10), 2048);
        wr(&mut b, t, 0x43, 0x04); // ±125 °/s: 100 °/s fits
        assert_eq!(i16_at(&rd(&mut b, t, 0x0C, 6), 4), 26240);
        let mut hot = Bmi160::new(Bmi160Params {
            gyro_bias_rad_s: [0.0, 0.0, 200f64.to_radians()],
            ..Bmi160Params::default()
        });
        wr(&mut hot, 0, 0x7E, 0x15);
        wr(&mut hot, 80_000, 0x43, 0x04);
        assert_eq!(i16_at(&rd(&mut hot, 80_000, 0x0C, 6), 4), i16::MAX);
    }

    #[test]
    fn sensortime_drdy_and_foc() {
        let mut b = Bmi160::new(Bmi160Params {
            accel_bias_m_s2: [0.2, -0.1, 0.05],
            gyro_bias_rad_s: [0.01, -0.02, 0.0],
            ..Bmi160Params::default()
        });
        wr(&mut b, 0, 0x7E, 0x11);
        wr(&mut b, 4000, 0x7E, 0x15);
        let st = |d: &[u8]| u32::from_le_bytes([d[0], d[1], d[2], 0]);
        let a = rd(&mut b, 1_000_000, 0x18, 3);
        assert_eq!(st(&a), 25_600);
        // Wraps after 2^24 ticks (655.36 s).
        let w = rd(&mut b, 655_360_000 + 39, 0x18, 3);
        assert_eq!(st(&w), 0);
        // drdy: the burst shows it, then it is clear until the next 100 Hz sample.
        let t0 = 700_000_000;
        let burst = rd(&mut b, t0, 0x0C, 16);
        assert_eq!(burst[15] & 0xC0, 0xC0);
        assert_eq!(rd(&mut b, t0 + 1, 0x1B, 1)[0] & 0xC0, 0);
        assert_eq!(rd(&mut b, t0 + 10_001, 0x1B, 1)[0] & 0xC0, 0xC0);
        // FOC: x, y to 0 g, z to +1 g, gyro on.
        wr(&mut b, t0, 0x69, 0b0111_1101);
        wr(&mut b, t0, 0x7E, 0x03);
        assert_eq!(rd(&mut b, t0 + 1, 0x1B, 1)[0] & STATUS_FOC_RDY, 0);
        assert_eq!(b.next_event(), Some(t0 + FOC_US));
        b.advance(t0 + FOC_US, &level());
        assert_ne!(rd(&mut b, t0 + FOC_US, 0x1B, 1)[0] & STATUS_FOC_RDY, 0);
        let off = rd(&mut b, t0 + FOC_US, 0x71, 7);
        assert_eq!(off[0] as i8, -5); // −0.2 m/s² = −0.0204 g = −5.2 LSB
        wr(&mut b, t0 + FOC_US, 0x77, off[6] | 0xC0);
        let d = rd(&mut b, t0 + FOC_US, 0x0C, 12);
        for k in 0..3 {
            assert!(i16_at(&d, 2 * k).abs() <= 2, "gyro {k}: {d:?}");
        }
        assert!(i16_at(&d, 6).abs() < 70, "{d:?}");
        assert!(i16_at(&d, 8).abs() < 70, "{d:?}");
        assert!((i16_at(&d, 10) - 16384).abs() < 70, "{d:?}");
    }
}
