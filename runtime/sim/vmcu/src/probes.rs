//! The water-quality probes and the line-pressure transducer behind the virtual MCU (protocol
//! version 3): the water chemistry along the route, the transducer's ADC counts, and the time
//! the Mega's TWI takes for a raw transaction at 100 kHz.

use pipebot_sim_ezo::WaterState;

/// A stretch of the route where the water differs from the base: a plume of high conductivity
/// and low ORP, as a loss of disinfectant residual (an intrusion of groundwater, a stagnant
/// dead end) shows. Inside `[start_m + ramp_m, end_m − ramp_m]` the water is the plume's; over
/// the `ramp_m` at each end it blends linearly from the base (the plume's edges are mixed by
/// the flow, not sharp).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plume {
    /// Arc length where the plume begins, m.
    pub start_m: f64,
    /// Arc length where it ends, m (> `start_m`).
    pub end_m: f64,
    /// Length of each blended edge, m (≥ 0; clamped to half the plume).
    pub ramp_m: f64,
    /// Conductivity inside, µS/cm (at 25 °C).
    pub ec_us_cm: f64,
    /// ORP inside, mV.
    pub orp_mv: f64,
    /// pH inside; `None` keeps the base's.
    pub ph: Option<f64>,
    /// Dissolved oxygen inside, mg/L; `None` keeps the base's.
    pub do_mg_l: Option<f64>,
}

impl Plume {
    /// Weight of the plume at arc length `s_m`, 0 (base water) … 1 (plume water).
    pub fn weight(&self, s_m: f64) -> f64 {
        if !(s_m.is_finite() && self.start_m.is_finite() && self.end_m.is_finite())
            || s_m <= self.start_m
            || s_m >= self.end_m
        {
            return 0.0;
        }
        let half = (self.end_m - self.start_m) / 2.0;
        let ramp = self.ramp_m.clamp(0.0, half);
        if ramp <= 0.0 {
            return 1.0;
        }
        let from_edge = (s_m - self.start_m).min(self.end_m - s_m);
        (from_edge / ramp).clamp(0.0, 1.0)
    }
}

/// The true water chemistry the probes see, as a function of the robot's arc length along the
/// route: a base water and any number of plumes (where plumes overlap, the later one wins in
/// proportion to its weight).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WaterProfile {
    /// The water outside every plume (default: chlorinated drinking water, pH 7.4, ORP
    /// 650 mV, 450 µS/cm, 9.5 mg/L, 12 °C).
    pub base: WaterState,
    /// The plumes, by arc length.
    pub plumes: Vec<Plume>,
}

impl WaterProfile {
    /// The base water with one plume between `start_m` and `end_m` (2 m edges) of 1500 µS/cm
    /// and 250 mV: the conductivity of mineralised groundwater and the ORP of water that has
    /// lost its free chlorine.
    pub fn with_plume(start_m: f64, end_m: f64) -> Self {
        Self {
            base: WaterState::default(),
            plumes: vec![Plume {
                start_m,
                end_m,
                ramp_m: 2.0,
                ec_us_cm: 1500.0,
                orp_mv: 250.0,
                ph: None,
                do_mg_l: None,
            }],
        }
    }

    /// The water at arc length `s_m`, m.
    pub fn at(&self, s_m: f64) -> WaterState {
        let mut w = self.base;
        for p in &self.plumes {
            let k = p.weight(s_m);
            if k <= 0.0 {
                continue;
            }
            let mix = |base: f64, plume: f64| base + k * (plume - base);
            w.ec_us_cm = mix(w.ec_us_cm, p.ec_us_cm);
            w.orp_mv = mix(w.orp_mv, p.orp_mv);
            if let Some(ph) = p.ph {
                w.ph = mix(w.ph, ph);
            }
            if let Some(d) = p.do_mg_l {
                w.do_mg_l = mix(w.do_mg_l, d);
            }
        }
        w
    }
}

/// The line-pressure transducer on an ADC pin: ratiometric, 10 % … 90 % of its 5 V supply
/// (0.5 … 4.5 V) over 0 … `full_scale_kpa` gauge, read by the Mega's 10-bit ADC against the same
/// supply (docs/probes.md, "Line pressure").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureParams {
    /// The ADC channel the transducer is wired to (0 … 15 = A0 … A15); sampling another channel
    /// reads a floating pin (`floating_counts`).
    pub channel: u8,
    /// Full scale of the transducer, kPa (gauge).
    pub full_scale_kpa: f64,
    /// What an unconnected ADC pin reads, counts.
    pub floating_counts: u16,
}

impl Default for PressureParams {
    /// A1 (the firmware's `PRESSURE_ADC_CHANNEL`; A0 is the battery divider), a 1 MPa
    /// transducer (the paper's lines run 100 … 500 kPa).
    fn default() -> Self {
        Self {
            channel: 1,
            full_scale_kpa: 1000.0,
            floating_counts: 0,
        }
    }
}

impl PressureParams {
    /// The ADC counts for a line pressure of `kpa`: `1024 · (0.1 + 0.8 · p / FS)`, truncated as
    /// the ADC does and saturated at 0 … 1023. A non-finite pressure reads 0 (an open wire).
    pub fn counts(&self, kpa: f64) -> u16 {
        let frac = 0.1 + 0.8 * kpa / self.full_scale_kpa;
        let c = (frac * 1024.0).floor();
        if c.is_finite() {
            c.clamp(0.0, 1023.0) as u16
        } else {
            0
        }
    }
}

/// SCL rate of raw transactions, Hz (PROTOCOL.md 8.9).
pub const RAW_I2C_HZ: u64 = 100_000;

/// Time the Mega's TWI takes at 100 kHz for a raw transaction moving `data_bytes` bytes, µs:
/// START, the address byte and each data byte take 9 SCL periods (8 bits and the
/// acknowledge), the START and STOP conditions about one period each.
pub fn raw_transaction_us(data_bytes: usize) -> u64 {
    let period_us = 1_000_000 / RAW_I2C_HZ;
    (data_bytes as u64 + 1) * 9 * period_us + 2 * period_us
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plume_blends_over_its_edges_and_is_absent_outside() {
        let w = WaterProfile::with_plume(100.0, 120.0);
        let base = WaterState::default();
        assert_eq!(w.at(50.0), base);
        assert_eq!(w.at(100.0), base);
        assert_eq!(w.at(f64::NAN), base);
        let mid = w.at(110.0);
        assert_eq!((mid.ec_us_cm, mid.orp_mv), (1500.0, 250.0));
        assert_eq!(mid.ph, base.ph);
        let edge = w.at(101.0);
        assert!((edge.ec_us_cm - (450.0 + 0.5 * 1050.0)).abs() < 1e-9);
        assert!((edge.orp_mv - (650.0 - 0.5 * 400.0)).abs() < 1e-9);
    }

    #[test]
    fn transducer_counts_follow_the_ratiometric_line_and_saturate() {
        let p = PressureParams::default();
        assert_eq!(p.counts(0.0), 102);
        assert_eq!(p.counts(300.0), 348);
        assert_eq!(p.counts(1000.0), 921);
        assert_eq!(p.counts(5000.0), 1023);
        assert_eq!(p.counts(-500.0), 0);
        assert_eq!(p.counts(f64::NAN), 0);
    }

    #[test]
    fn raw_transactions_take_the_time_of_100_khz() {
        // "R": START, address, 1 byte, STOP = 200 µs; a 32-byte read 2990 µs.
        assert_eq!(raw_transaction_us(1), 200);
        assert_eq!(raw_transaction_us(32), 2990);
    }
}
