//! The line-pressure transducer of pipebot: a ratiometric analog sensor (0.5 … 4.5 V over
//! 0 … full scale, supplied from the MCU's 5 V and read by its ADC), counts to kPa.
//!
//! # Conversion
//! The transducer's output is a fixed fraction of its supply: 10 % of it at zero pressure,
//! 90 % at full scale (0.5 V and 4.5 V of 5 V). The Mega's ADC uses the same 5 V (AVCC) as
//! its reference, so `counts / 2^bits` *is* that fraction, whatever the supply really is:
//! `p = full_scale · (counts / 2^bits − 0.1) / 0.8`. A sagging 5 V rail moves both and cancels,
//! which is why the transducer is ratiometric and why the supply does not enter the pressure.
//! The supply only converts counts to volts for the fault thresholds and for messages.
//!
//! # Faults, never values
//! The output never leaves 0.5 … 4.5 V (± its tolerance) while the transducer works. Below
//! [`PressureConfig::open_below_v`] (0.25 V) the signal wire is open or the transducer
//! unpowered (the input's pull-down or the ADC's floating input reads near 0); above
//! [`PressureConfig::short_above_v`] (4.75 V) the signal is shorted to the supply. Both are
//! [`PressureFault`]s. Between the fault threshold and the 0.5 V / 4.5 V ends the value is
//! reported, flagged [`PressureReading::under_range`] / [`PressureReading::over_range`]
//! (a slightly negative gauge pressure is the transducer's offset tolerance, not a fault).
//!
//! A 0 … 1 MPa transducer on the 10-bit ADC resolves 1000 kPa / (0.8 · 1024) ≈ 1.22 kPa per
//! count; the paper's lines run 100 … 500 kPa.
#![forbid(unsafe_code)]

/// Output fraction of the supply at zero pressure (0.5 V of 5 V).
pub const ZERO_FRACTION: f64 = 0.1;
/// Output fraction of the supply at full scale (4.5 V of 5 V).
pub const FULL_SCALE_FRACTION: f64 = 0.9;

/// Typed configuration of the transducer and its ADC input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureConfig {
    /// Pressure at 4.5 V (90 % of the supply), kPa (gauge, as the transducer is).
    pub full_scale_kpa: f64,
    /// ADC resolution, bits (10 on the Mega).
    pub adc_bits: u8,
    /// Nominal supply and ADC reference, V (5.0).
    pub supply_v: f64,
    /// Below this the input is an open wire, V (0.25).
    pub open_below_v: f64,
    /// Above this the input is shorted to the supply, V (4.75).
    pub short_above_v: f64,
}

impl Default for PressureConfig {
    /// A 0 … 1.0 MPa transducer on the Mega's 10-bit ADC at 5 V.
    fn default() -> Self {
        Self {
            full_scale_kpa: 1000.0,
            adc_bits: 10,
            supply_v: 5.0,
            open_below_v: 0.25,
            short_above_v: 4.75,
        }
    }
}

/// A configuration that cannot describe a working transducer.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PressureConfigError {
    /// Full scale not finite or ≤ 0.
    #[error("pressure full scale {0} kPa must be finite and positive")]
    FullScale(f64),
    /// ADC bits outside 8 … 16.
    #[error("ADC resolution {0} bits outside 8 … 16")]
    AdcBits(u8),
    /// Supply not finite or ≤ 0.
    #[error("supply {0} V must be finite and positive")]
    Supply(f64),
    /// The fault thresholds do not bracket the 10 % … 90 % working band.
    #[error(
        "fault thresholds must satisfy 0 < open ({open} V) < 10 % and 90 % < short ({short} V) \
         < supply"
    )]
    Thresholds {
        /// Open-wire threshold, V.
        open: f64,
        /// Short threshold, V.
        short: f64,
    },
}

/// Why a sample is not a pressure.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PressureFault {
    /// Below the open-wire threshold: wire open or transducer unpowered.
    #[error(
        "pressure transducer open wire or unpowered: {volts:.3} V ({counts} counts) < {threshold_v} V"
    )]
    OpenWire {
        /// ADC counts.
        counts: u16,
        /// Input voltage at the nominal supply, V.
        volts: f64,
        /// The threshold, V.
        threshold_v: f64,
    },
    /// Above the short threshold: signal shorted to the supply.
    #[error(
        "pressure transducer signal shorted to supply: {volts:.3} V ({counts} counts) > {threshold_v} V"
    )]
    Short {
        /// ADC counts.
        counts: u16,
        /// Input voltage at the nominal supply, V.
        volts: f64,
        /// The threshold, V.
        threshold_v: f64,
    },
    /// More counts than the ADC can produce: a corrupt sample.
    #[error("pressure sample of {counts} counts exceeds the {bits}-bit ADC's range")]
    InvalidCounts {
        /// ADC counts.
        counts: u16,
        /// ADC resolution, bits.
        bits: u8,
    },
}

/// One converted sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureReading {
    /// Line pressure, kPa (gauge).
    pub kpa: f64,
    /// Input voltage at the nominal supply, V.
    pub volts: f64,
    /// Below 0.5 V (the transducer's zero) but above the open-wire threshold.
    pub under_range: bool,
    /// Above 4.5 V (full scale) but below the short threshold.
    pub over_range: bool,
}

/// Counters of one transducer, since creation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PressureStats {
    /// Samples converted to a pressure.
    pub readings: u64,
    /// Of these, under or over range.
    pub out_of_band: u64,
    /// Open-wire faults.
    pub open_wire: u64,
    /// Short faults.
    pub shorts: u64,
    /// Samples beyond the ADC's range.
    pub invalid: u64,
}

/// The transducer: a validated configuration and counters.
#[derive(Debug, Clone)]
pub struct PressureSensor {
    config: PressureConfig,
    /// 2^bits, the ADC's full-scale divisor.
    full_counts: f64,
    stats: PressureStats,
}

impl PressureSensor {
    /// A converter for a valid configuration.
    pub fn new(config: PressureConfig) -> Result<Self, PressureConfigError> {
        let c = config;
        if !(c.full_scale_kpa.is_finite() && c.full_scale_kpa > 0.0) {
            return Err(PressureConfigError::FullScale(c.full_scale_kpa));
        }
        if !(8..=16).contains(&c.adc_bits) {
            return Err(PressureConfigError::AdcBits(c.adc_bits));
        }
        if !(c.supply_v.is_finite() && c.supply_v > 0.0) {
            return Err(PressureConfigError::Supply(c.supply_v));
        }
        let ok = c.open_below_v.is_finite()
            && c.short_above_v.is_finite()
            && c.open_below_v > 0.0
            && c.open_below_v < ZERO_FRACTION * c.supply_v
            && c.short_above_v > FULL_SCALE_FRACTION * c.supply_v
            && c.short_above_v < c.supply_v;
        if !ok {
            return Err(PressureConfigError::Thresholds {
                open: c.open_below_v,
                short: c.short_above_v,
            });
        }
        Ok(Self {
            config,
            full_counts: f64::from(1u32 << c.adc_bits),
            stats: PressureStats::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PressureConfig {
        &self.config
    }

    /// The counters.
    pub fn stats(&self) -> &PressureStats {
        &self.stats
    }

    /// Largest count the ADC produces (1023 for 10 bits).
    pub fn max_counts(&self) -> u16 {
        ((1u32 << self.config.adc_bits) - 1) as u16
    }

    /// ADC counts for a pressure (the inverse conversion, for simulation and tests; rounded
    /// and clamped to the ADC's range).
    pub fn counts_for_kpa(&self, kpa: f64) -> u16 {
        let frac = ZERO_FRACTION
            + (FULL_SCALE_FRACTION - ZERO_FRACTION) * kpa / self.config.full_scale_kpa;
        (frac * self.full_counts)
            .round()
            .clamp(0.0, f64::from(self.max_counts())) as u16
    }

    /// Converts one ADC sample.
    pub fn convert(&mut self, counts: u16) -> Result<PressureReading, PressureFault> {
        let c = &self.config;
        if counts > self.max_counts() {
            self.stats.invalid += 1;
            return Err(PressureFault::InvalidCounts {
                counts,
                bits: c.adc_bits,
            });
        }
        let frac = f64::from(counts) / self.full_counts;
        let volts = frac * c.supply_v;
        if volts < c.open_below_v {
            self.stats.open_wire += 1;
            return Err(PressureFault::OpenWire {
                counts,
                volts,
                threshold_v: c.open_below_v,
            });
        }
        if volts > c.short_above_v {
            self.stats.shorts += 1;
            return Err(PressureFault::Short {
                counts,
                volts,
                threshold_v: c.short_above_v,
            });
        }
        // Ratiometric: the fraction of the supply, not the volts, carries the pressure.
        let kpa = c.full_scale_kpa * (frac - ZERO_FRACTION) / (FULL_SCALE_FRACTION - ZERO_FRACTION);
        let under_range = frac < ZERO_FRACTION;
        let over_range = frac > FULL_SCALE_FRACTION;
        self.stats.readings += 1;
        if under_range || over_range {
            self.stats.out_of_band += 1;
        }
        Ok(PressureReading {
            kpa,
            volts,
            under_range,
            over_range,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor() -> PressureSensor {
        PressureSensor::new(PressureConfig::default()).unwrap()
    }

    /// Counts the ADC reads for `volts` from a transducer on a `supply` rail that is also the
    /// ADC's reference.
    fn adc(volts: f64, supply: f64) -> u16 {
        (volts / supply * 1024.0).floor().min(1023.0) as u16
    }

    #[test]
    fn hand_computed_points() {
        let mut s = sensor();
        // 0.5 V = 102.4 counts: zero; 4.5 V = 921.6: full scale; 2.5 V = 512: half.
        let r = s.convert(512).unwrap();
        assert!((r.kpa - 500.0).abs() < 1e-9, "{r:?}");
        assert!((r.volts - 2.5).abs() < 1e-9);
        let r = s.convert(102).unwrap();
        assert!((r.kpa - (-0.4 / 819.2 * 1000.0)).abs() < 1e-9);
        assert!(r.under_range, "just below 0.5 V");
        let r = s.convert(922).unwrap();
        assert!(r.over_range && (r.kpa - 1000.49).abs() < 0.01, "{r:?}");
        // One count ≈ 1.22 kPa.
        let d = s.convert(401).unwrap().kpa - s.convert(400).unwrap().kpa;
        assert!((d - 1000.0 / 819.2).abs() < 1e-9);
        // 300 kPa (a line in the paper's range): 0.5 + 4 · 0.3 = 1.7 V.
        let r = s.convert(adc(1.7, 5.0)).unwrap();
        assert!((r.kpa - 300.0).abs() < 1.3, "{r:?}");
    }

    #[test]
    fn the_supply_cancels() {
        // The 5 V rail sags to 4.7 V or rises to 5.2 V: the transducer's 1.7 V at 300 kPa
        // scales with it, and so does the ADC's reference.
        let mut s = sensor();
        for supply in [4.7, 5.0, 5.2] {
            let out = supply * (0.1 + 0.8 * 0.3);
            let r = s.convert(adc(out, supply)).unwrap();
            assert!((r.kpa - 300.0).abs() < 1.3, "supply {supply}: {r:?}");
        }
    }

    #[test]
    fn open_wire_and_short_are_faults_not_values() {
        let mut s = sensor();
        for counts in [0, 10, 51] {
            assert!(
                matches!(s.convert(counts), Err(PressureFault::OpenWire { .. })),
                "{counts}"
            );
        }
        for counts in [973, 1000, 1023] {
            assert!(
                matches!(s.convert(counts), Err(PressureFault::Short { .. })),
                "{counts}"
            );
        }
        assert!(matches!(
            s.convert(1024),
            Err(PressureFault::InvalidCounts { .. })
        ));
        assert!(matches!(
            s.convert(u16::MAX),
            Err(PressureFault::InvalidCounts { .. })
        ));
        // The thresholds: 0.25 V = 51.2 counts, 4.75 V = 972.8.
        assert!(s.convert(52).is_ok());
        assert!(s.convert(972).is_ok());
        let st = s.stats();
        assert_eq!(
            (st.open_wire, st.shorts, st.invalid, st.readings),
            (3, 3, 2, 2)
        );
        let e = s.convert(0).unwrap_err().to_string();
        assert!(e.contains("open wire"), "{e}");
    }

    #[test]
    fn every_count_converts_or_faults_and_round_trips() {
        let mut s = sensor();
        for counts in 0..=1023u16 {
            match s.convert(counts) {
                Ok(r) => {
                    // 0.25 V … 4.75 V: −62.5 … 1062.5 kPa.
                    assert!(r.kpa.is_finite() && r.kpa > -62.5 && r.kpa < 1062.5);
                    assert_eq!(s.counts_for_kpa(r.kpa), counts);
                }
                Err(PressureFault::OpenWire { .. }) => assert!(counts <= 51),
                Err(PressureFault::Short { .. }) => assert!(counts >= 973),
                Err(e) => panic!("{e}"),
            }
        }
    }

    #[test]
    fn other_ranges_and_resolutions() {
        let mut s = PressureSensor::new(PressureConfig {
            full_scale_kpa: 1600.0,
            adc_bits: 12,
            ..PressureConfig::default()
        })
        .unwrap();
        let r = s.convert(2048).unwrap();
        assert!((r.kpa - 800.0).abs() < 1e-9);
        assert_eq!(s.max_counts(), 4095);
    }

    #[test]
    fn bad_configurations_are_refused() {
        let d = PressureConfig::default();
        for c in [
            PressureConfig {
                full_scale_kpa: 0.0,
                ..d
            },
            PressureConfig {
                full_scale_kpa: f64::NAN,
                ..d
            },
            PressureConfig { adc_bits: 7, ..d },
            PressureConfig { adc_bits: 17, ..d },
            PressureConfig {
                supply_v: -5.0,
                ..d
            },
            PressureConfig {
                open_below_v: 0.6,
                ..d
            },
            PressureConfig {
                short_above_v: 4.4,
                ..d
            },
            PressureConfig {
                short_above_v: 5.0,
                ..d
            },
        ] {
            assert!(PressureSensor::new(c).is_err(), "{c:?}");
        }
    }
}
