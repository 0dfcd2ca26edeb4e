//! A PID for the common mode (phase-2 speed, phase-1 position): derivative on the measurement
//! through a first-order filter, output limits given per step (the mixer knows how much room
//! the differential modes leave), and anti-windup by conditional integration.
//!
//! Allocation-free and `Copy`; `dt` comes from the samples' stamps.

/// Gains and filter of a [`Pid`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidGains {
    /// Proportional gain, output per unit error.
    pub kp: f64,
    /// Integral gain, output per unit error per second.
    pub ki: f64,
    /// Derivative gain on the measurement, output per unit of measurement rate.
    pub kd: f64,
    /// Time constant of the derivative's low-pass, s (0: unfiltered).
    pub derivative_tau_s: f64,
}

/// One step's terms, for the controller status.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PidTerms {
    /// Proportional term.
    pub p: f64,
    /// Integral term (after this step's integration or its refusal).
    pub i: f64,
    /// Derivative term.
    pub d: f64,
    /// Output after the limits.
    pub output: f64,
    /// The output was limited.
    pub saturated: bool,
}

/// A PID with derivative on the measurement and conditional-integration anti-windup.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pid {
    /// Gains.
    pub gains: PidGains,
    integral: f64,
    last_measurement: Option<f64>,
    derivative: f64,
}

impl Pid {
    /// A PID at rest (no integral, no derivative history).
    pub fn new(gains: PidGains) -> Self {
        Self {
            gains,
            integral: 0.0,
            last_measurement: None,
            derivative: 0.0,
        }
    }

    /// Clears the integral and the derivative history.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.last_measurement = None;
        self.derivative = 0.0;
    }

    /// Bumpless start: sets the integral so that the next output equals `output` for this
    /// error and no derivative (the previous phase's command carries on).
    pub fn preload(&mut self, output: f64, error: f64, measurement: f64) {
        self.integral = output - self.gains.kp * error;
        self.last_measurement = Some(measurement);
        self.derivative = 0.0;
    }

    /// The integral term, output units.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// One step: `error = setpoint − measurement` (passed both so the derivative acts on the
    /// measurement alone), period `dt` (s), output limited to `[lo, hi]`. The integral only
    /// grows while the output is not limited in the direction it would push (conditional
    /// integration), and is clamped so it alone never exceeds the limits. A NaN limit gives a
    /// NaN output and leaves the state alone.
    pub fn update(&mut self, error: f64, measurement: f64, dt: f64, lo: f64, hi: f64) -> PidTerms {
        let g = self.gains;
        if lo.is_nan() || hi.is_nan() {
            // `clamp` would panic; a NaN output is the caller's to refuse (the controller
            // brakes on it). The state is left as it was.
            return PidTerms {
                output: f64::NAN,
                ..PidTerms::default()
            };
        }
        let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        let rate = match self.last_measurement {
            Some(m) if dt > 0.0 => (measurement - m) / dt,
            _ => 0.0,
        };
        self.last_measurement = Some(measurement);
        if g.derivative_tau_s > 0.0 && dt > 0.0 {
            let a = dt / (g.derivative_tau_s + dt);
            self.derivative += a * (rate - self.derivative);
        } else {
            self.derivative = rate;
        }
        let p = g.kp * error;
        let d = -g.kd * self.derivative;
        let candidate = self.integral + g.ki * error * dt;
        let unlimited = p + candidate + d;
        let pushes_out = (unlimited > hi && error > 0.0) || (unlimited < lo && error < 0.0);
        if !pushes_out {
            self.integral = candidate;
        }
        self.integral = self.integral.clamp(lo, hi);
        let raw = p + self.integral + d;
        let output = raw.clamp(lo, hi);
        PidTerms {
            p,
            i: self.integral,
            d,
            output,
            saturated: output != raw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pid(kp: f64, ki: f64, kd: f64) -> Pid {
        Pid::new(PidGains {
            kp,
            ki,
            kd,
            derivative_tau_s: 0.0,
        })
    }

    #[test]
    fn pi_removes_a_constant_disturbance_on_a_first_order_plant() {
        // y' = (u + d − y)/τ with d = −2: a P loop leaves an offset, the integral removes it.
        let (tau, dt) = (0.05, 0.005);
        let mut c = pid(2.0, 40.0, 0.0);
        let mut y = 0.0;
        for _ in 0..2000 {
            let u = c.update(1.0 - y, y, dt, -10.0, 10.0).output;
            y += dt * (u - 2.0 - y) / tau;
        }
        assert!((y - 1.0).abs() < 1e-3, "{y}");
        assert!((c.integral() - 3.0).abs() < 0.01, "{}", c.integral());
    }

    #[test]
    fn the_integral_does_not_wind_up_while_saturated() {
        let mut c = pid(1.0, 100.0, 0.0);
        for _ in 0..1000 {
            let t = c.update(5.0, 0.0, 0.01, -2.0, 2.0);
            assert!(t.saturated);
            assert_eq!(t.output, 2.0);
        }
        // Bounded by the limit: the first step with the error reversed comes off the limit.
        assert!(c.integral() <= 2.0);
        let t = c.update(-1.0, 0.0, 0.01, -2.0, 2.0);
        assert!(t.output < 2.0, "{t:?}");
    }

    #[test]
    fn derivative_acts_on_the_measurement_not_on_setpoint_steps() {
        let mut c = pid(0.0, 0.0, 1.0);
        c.update(0.0, 0.0, 0.01, -100.0, 100.0);
        // A setpoint step (error jumps, measurement constant): no derivative kick.
        assert_eq!(c.update(10.0, 0.0, 0.01, -100.0, 100.0).d, 0.0);
        // The measurement rising at 1 unit/s: D = −kd · 1.
        let t = c.update(10.0, 0.01, 0.01, -100.0, 100.0);
        assert!((t.d + 1.0).abs() < 1e-9, "{t:?}");
    }

    #[test]
    fn derivative_filter_smooths_a_step_in_the_measurement() {
        let mut c = Pid::new(PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 1.0,
            derivative_tau_s: 0.02,
        });
        c.update(0.0, 0.0, 0.005, -1e9, 1e9);
        let first = c.update(0.0, 1.0, 0.005, -1e9, 1e9).d;
        // Unfiltered the rate would be 200/s; the filter passes dt/(τ+dt) = 0.2 of it.
        assert!((first + 40.0).abs() < 1e-9, "{first}");
    }

    #[test]
    fn preload_makes_the_first_output_equal_the_previous_command() {
        let mut c = pid(3.0, 50.0, 0.1);
        c.preload(4.2, 0.1, 0.0);
        let t = c.update(0.1, 0.0, 0.0, -12.0, 12.0);
        assert!((t.output - 4.2).abs() < 1e-12, "{t:?}");
    }
}
