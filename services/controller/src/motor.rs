//! Torque to voltage through the motor model (paper A.2), so the stabiliser's torques and the
//! common mode's voltage meet in one per-wheel voltage.
//!
//! At steady current (the winding's L/R ≈ 0.1 ms is far below the 5 ms loop period),
//! `τ_w = η n k_t (V − k_e n ω_w) / R_m`, so a wheel torque `τ` at wheel speed `ω_w` needs
//! `V = (R_m / (η n k_t)) τ + k_e n ω_w`.

/// The inverted motor model of one wheel's gear motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorInversion {
    /// Volts per N·m of wheel torque at standstill, `R_m / (η n k_t)`, V/(N·m).
    pub volts_per_nm: f64,
    /// Back-EMF per wheel speed, `k_e n`, V per rad/s.
    pub back_emf_v_per_rad_s: f64,
}

impl MotorInversion {
    /// From the motor constants: `k_t = k_e` (N·m/A, motor side), winding resistance (Ω),
    /// gear ratio n and gear efficiency η.
    pub fn new(
        torque_constant_nm_per_a: f64,
        winding_resistance_ohm: f64,
        gear_ratio: f64,
        gear_efficiency: f64,
    ) -> Self {
        Self {
            volts_per_nm: winding_resistance_ohm
                / (gear_efficiency * gear_ratio * torque_constant_nm_per_a),
            back_emf_v_per_rad_s: torque_constant_nm_per_a * gear_ratio,
        }
    }

    /// From `[motor]` and `[robot]` of the configuration.
    pub fn from_config(config: &pipebot_config::Config) -> Self {
        let m = &config.motor;
        Self::new(
            m.torque_constant_nm_per_a,
            m.winding_resistance_ohm,
            config.robot.gear_ratio,
            m.gear_efficiency,
        )
    }

    /// Terminal voltage for a wheel torque (N·m) at a wheel speed (rad/s), V.
    pub fn voltage_for(&self, torque_nm: f64, wheel_speed_rad_s: f64) -> f64 {
        self.volts_per_nm * torque_nm + self.back_emf_v_per_rad_s * wheel_speed_rad_s
    }

    /// Wheel torque at a terminal voltage (V) and wheel speed (rad/s), N·m.
    pub fn torque_at(&self, volts: f64, wheel_speed_rad_s: f64) -> f64 {
        (volts - self.back_emf_v_per_rad_s * wheel_speed_rad_s) / self.volts_per_nm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproduces_the_papers_operating_point_and_inverts() {
        // 12 V at 10 rad/s (0.5 m/s): 0.47 A, 0.435 N·m at the wheel (drivers/motor).
        let m = MotorInversion::new(0.0272, 5.84, 34.0, 1.0);
        let tau = m.torque_at(12.0, 10.0);
        assert!((tau - 0.435).abs() < 0.002, "{tau}");
        assert!((m.voltage_for(tau, 10.0) - 12.0).abs() < 1e-12);
        // Standstill: volts per N·m = R_m / (n k_t).
        assert!((m.voltage_for(1.0, 0.0) - 5.84 / (34.0 * 0.0272)).abs() < 1e-12);
    }
}
