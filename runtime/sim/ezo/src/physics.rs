//! Probe physics: first-order settling to the water's truth, noise, drift, fouling, dryness,
//! and the temperature dependence of the raw pH, EC and DO signals.

use crate::Circuit;

use pipebot_core::SplitMix64;

/// Temperature coefficient of conductivity, 1/°C (natural waters, about 2 %/°C).
pub(crate) const EC_ALPHA: f64 = 0.019;
/// What a disconnected RTD reads, °C (RTD datasheet).
pub(crate) const RTD_NO_PROBE: f64 = -1023.0;
/// R·ln10/F, mV/K: the Nernst slope per kelvin.
const NERNST_MV_PER_K: f64 = 0.198_416;

/// The Nernst slope at `temp_c`, mV per pH unit (59.16 at 25 °C).
pub(crate) fn nernst_mv_per_ph(temp_c: f64) -> f64 {
    NERNST_MV_PER_K * (temp_c + 273.15)
}

/// Oxygen solubility in fresh water at 101.325 kPa, mg/L (Benson & Krause 1984, as in
/// APHA 4500-O: 9.09 at 20 °C, 11.29 at 10 °C).
pub fn do_saturation_mg_l(temp_c: f64) -> f64 {
    let t = temp_c + 273.15;
    (-139.344_11 + 1.575_701e5 / t - 6.642_308e7 / t.powi(2) + 1.243_800e10 / t.powi(3)
        - 8.621_949e11 / t.powi(4))
    .exp()
}

/// The water the probes are in: the truth the simulation varies along the pipe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaterState {
    /// pH.
    pub ph: f64,
    /// Oxidation-reduction potential, mV.
    pub orp_mv: f64,
    /// Conductivity referred to 25 °C (specific conductance), µS/cm.
    pub ec_us_cm: f64,
    /// Dissolved oxygen, mg/L.
    pub do_mg_l: f64,
    /// Temperature, °C.
    pub temp_c: f64,
}

impl Default for WaterState {
    /// Chlorinated drinking water in a main: pH 7.4, ORP 650 mV, 450 µS/cm, 9.5 mg/L, 12 °C.
    fn default() -> Self {
        Self {
            ph: 7.4,
            orp_mv: 650.0,
            ec_us_cm: 450.0,
            do_mg_l: 9.5,
            temp_c: 12.0,
        }
    }
}

impl WaterState {
    /// The true value the `circuit` measures, in its unit.
    pub fn truth(&self, circuit: Circuit) -> f64 {
        match circuit {
            Circuit::Ph => self.ph,
            Circuit::Orp => self.orp_mv,
            Circuit::Ec => self.ec_us_cm,
            Circuit::Do => self.do_mg_l,
            Circuit::Rtd => self.temp_c,
        }
    }
}

/// The state of a probe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ProbeCondition {
    /// In the water and clean.
    Clean,
    /// Fouled (biofilm, scale): slower by `slowdown`, biased by `bias` (in the circuit's unit),
    /// and wandering as a random walk of `wander_per_sqrt_s` per √s: it never settles.
    Fouled {
        /// Factor on the time constant.
        slowdown: f64,
        /// Offset of the settled value, in the circuit's unit.
        bias: f64,
        /// Random-walk intensity, circuit unit per √s.
        wander_per_sqrt_s: f64,
    },
    /// Out of the water (in air): EC 0, DO air saturation, pH and ORP erratic.
    Dry,
    /// Not connected: the RTD reads −1023; the others read like a dry probe.
    Disconnected,
}

impl ProbeCondition {
    /// A typically fouled probe of `circuit`.
    pub fn fouled(circuit: Circuit) -> Self {
        let (bias, wander_per_sqrt_s) = match circuit {
            Circuit::Ph => (-0.25, 0.01),
            Circuit::Orp => (-80.0, 2.0),
            Circuit::Ec => (-40.0, 3.0),
            Circuit::Do => (-1.5, 0.05),
            Circuit::Rtd => (0.4, 0.01),
        };
        Self::Fouled {
            slowdown: 20.0,
            bias,
            wander_per_sqrt_s,
        }
    }
}

/// A probe's behaviour. Units are the circuit's reported unit (pH, mV, µS/cm, °C) except
/// where said (DO errors are fractions of saturation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeModel {
    /// First-order time constant in flow, s.
    pub time_constant_s: f64,
    /// White noise of one reading, standard deviation (EC: fraction of the reading; DO:
    /// fraction of saturation).
    pub noise_sd: f64,
    /// Linear drift, unit per hour (DO: saturation fraction per hour).
    pub drift_per_hour: f64,
    /// Uncalibrated offset (pH: electrode potential at pH 7, mV; EC: µS/cm; DO: saturation
    /// fraction of zero current; ORP mV; RTD °C).
    pub offset: f64,
    /// Uncalibrated slope error, fraction (pH: of the Nernst slope; EC: of the cell constant;
    /// DO: of the sensitivity).
    pub slope_error: f64,
    /// pH only: slope error on the base side (above pH 7), fraction; electrodes' acid and
    /// base slopes differ, which is what the third calibration point is for.
    pub base_slope_error: f64,
    /// The EC probe's true cell constant K, 1/cm (the circuit assumes its `K` setting).
    pub cell_constant: f64,
    /// Where the signal starts at the first step, circuit unit (`None`: at the truth).
    pub initial: Option<f64>,
    /// Clean, fouled, dry or disconnected.
    pub condition: ProbeCondition,
}

impl ProbeModel {
    /// A typical new probe of `circuit`, uncalibrated, starting away from the truth.
    pub fn typical(circuit: Circuit) -> Self {
        let (tau, noise, drift, offset, slope, initial) = match circuit {
            Circuit::Ph => (20.0, 0.000_4, 0.000_5, 12.0, -0.04, Some(7.0)),
            Circuit::Orp => (30.0, 0.2, 0.5, 8.0, 0.0, Some(200.0)),
            Circuit::Ec => (10.0, 0.001, 0.0, 3.0, 0.06, Some(0.0)),
            Circuit::Do => (30.0, 0.000_5, 0.000_5, 0.01, 0.3, Some(9.0)),
            Circuit::Rtd => (15.0, 0.002, 0.0, 0.15, 0.0, Some(20.0)),
        };
        Self {
            time_constant_s: tau,
            noise_sd: noise,
            drift_per_hour: drift,
            offset,
            slope_error: slope,
            base_slope_error: if circuit == Circuit::Ph { -0.07 } else { 0.0 },
            cell_constant: 1.0,
            initial,
            condition: ProbeCondition::Clean,
        }
    }

    /// The same probe without errors, noise or drift (exact readings once settled).
    pub fn ideal(circuit: Circuit) -> Self {
        Self {
            noise_sd: 0.0,
            drift_per_hour: 0.0,
            offset: 0.0,
            slope_error: 0.0,
            base_slope_error: 0.0,
            ..Self::typical(circuit)
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct ProbeState {
    pub(crate) model: ProbeModel,
    circuit: Circuit,
    /// The sensed value (circuit unit; DO in mg/L), lagging the truth.
    signal: f64,
    /// Random-walk deviation of a fouled probe.
    wander: f64,
    start_ns: Option<u64>,
    last_ns: u64,
    rng: SplitMix64,
}

impl ProbeState {
    pub(crate) fn new(circuit: Circuit, model: ProbeModel, seed: u64) -> Self {
        Self {
            model,
            circuit,
            signal: f64::NAN,
            wander: 0.0,
            start_ns: None,
            last_ns: 0,
            rng: SplitMix64::new(seed),
        }
    }

    fn target(&self, water: &WaterState) -> f64 {
        match self.model.condition {
            ProbeCondition::Clean => water.truth(self.circuit),
            ProbeCondition::Fouled { bias, .. } => water.truth(self.circuit) + bias,
            ProbeCondition::Dry | ProbeCondition::Disconnected => match self.circuit {
                Circuit::Ph => 7.0,
                Circuit::Orp => 0.0,
                Circuit::Ec => 0.0,
                Circuit::Do => do_saturation_mg_l(water.temp_c),
                Circuit::Rtd => water.temp_c,
            },
        }
    }

    pub(crate) fn advance(&mut self, now_ns: u64, water: &WaterState) {
        let target = self.target(water);
        let Some(_) = self.start_ns else {
            self.start_ns = Some(now_ns);
            self.last_ns = now_ns;
            self.signal = self.model.initial.unwrap_or(target);
            return;
        };
        let dt = now_ns.saturating_sub(self.last_ns) as f64 * 1e-9;
        self.last_ns = self.last_ns.max(now_ns);
        if dt <= 0.0 {
            return;
        }
        let (tau, wander) = match self.model.condition {
            ProbeCondition::Fouled {
                slowdown,
                wander_per_sqrt_s,
                ..
            } => (self.model.time_constant_s * slowdown, wander_per_sqrt_s),
            _ => (self.model.time_constant_s, 0.0),
        };
        // Exact first-order step for a target constant over the step.
        self.signal += (target - self.signal) * (1.0 - (-dt / tau.max(1e-3)).exp());
        if wander > 0.0 {
            self.wander += wander * dt.sqrt() * self.rng.gaussian();
        } else {
            self.wander = 0.0;
        }
    }

    fn drift(&self) -> f64 {
        let hours = self.last_ns.saturating_sub(self.start_ns.unwrap_or(0)) as f64 / 3.6e12;
        self.model.drift_per_hour * hours
    }

    /// Noise of one reading; a dry or disconnected pH or ORP electrode floats (×50).
    fn noise(&mut self) -> f64 {
        let k = match (self.model.condition, self.circuit) {
            (ProbeCondition::Dry | ProbeCondition::Disconnected, Circuit::Ph | Circuit::Orp) => {
                50.0
            }
            _ => 1.0,
        };
        k * self.model.noise_sd * self.rng.gaussian()
    }

    fn sensed(&self) -> f64 {
        if self.signal.is_nan() {
            0.0
        } else {
            self.signal + self.wander
        }
    }

    /// The pH electrode's potential, mV: offset + Nernst slope at the water's temperature
    /// (with the probe's slope error) × (7 − pH).
    pub(crate) fn ph_electrode_mv(&mut self, water: &WaterState) -> f64 {
        let ph = self.sensed() + self.drift() + self.noise();
        let slope_error = if ph > 7.0 {
            self.model.base_slope_error
        } else {
            self.model.slope_error
        };
        self.model.offset + (1.0 + slope_error) * nernst_mv_per_ph(water.temp_c) * (7.0 - ph)
    }

    pub(crate) fn orp_mv(&mut self, _water: &WaterState) -> f64 {
        self.sensed() + self.model.offset + self.drift() + self.noise()
    }

    /// The conductivity the cell measures at the water's temperature, µS/cm (before the
    /// circuit's K and temperature compensation).
    pub(crate) fn ec_raw(&mut self, water: &WaterState) -> f64 {
        let actual = self.sensed().max(0.0) * (1.0 + EC_ALPHA * (water.temp_c - 25.0));
        let raw = actual * (1.0 + self.model.slope_error) * (1.0 + self.noise())
            + self.model.offset
            + self.drift();
        raw.max(0.0)
    }

    /// The DO probe's signal as a fraction of saturation: the galvanic probe senses oxygen
    /// partial pressure, i.e. DO relative to the solubility at the water's temperature.
    pub(crate) fn do_signal(&mut self, water: &WaterState) -> f64 {
        let sat = self.sensed().max(0.0) / do_saturation_mg_l(water.temp_c);
        sat * (1.0 + self.model.slope_error) + self.model.offset + self.drift() + self.noise()
    }

    /// The RTD temperature, °C; `None` when disconnected.
    pub(crate) fn rtd_c(&mut self, _water: &WaterState) -> Option<f64> {
        if self.model.condition == ProbeCondition::Disconnected {
            return None;
        }
        Some(self.sensed() + self.model.offset + self.drift() + self.noise())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn oxygen_solubility_matches_the_tables() {
        // APHA 4500-O table: 14.62 at 0 °C, 11.29 at 10, 9.09 at 20, 7.56 at 30 (mg/L).
        for (t, c) in [(0.0, 14.62), (10.0, 11.29), (20.0, 9.09), (30.0, 7.56)] {
            let s = do_saturation_mg_l(t);
            assert!((s - c).abs() < 0.02, "{t} °C: {s}");
        }
    }

    #[test]
    fn first_order_settling_reaches_63_percent_at_one_time_constant() {
        let w = WaterState::default();
        let mut p = ProbeState::new(Circuit::Ph, ProbeModel::ideal(Circuit::Ph), 1);
        p.advance(0, &w);
        assert_eq!(p.sensed(), 7.0);
        for i in 1..=200 {
            p.advance(i * 100_000_000, &w); // 20 s in 0.1 s steps
        }
        let frac = (p.sensed() - 7.0) / (w.ph - 7.0);
        assert!((frac - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{frac}");
    }

    #[test]
    fn nernst_slope_is_59_16_mv_at_25_c() {
        assert!((nernst_mv_per_ph(25.0) - 59.16).abs() < 0.01);
    }
}
