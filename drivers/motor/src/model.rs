//! The gear motor's electrical model the driver estimates currents with when the MCU
//! measures none: steady state, `I = (V − k_e·ω_motor) / R`, and the torque it gives at the
//! wheel.

use pipebot_config::MotorConfig;

/// A DC gear motor's steady-state electrical model (the paper's A.2 without the inductance):
/// `I = (V − k_e·ω_motor) / R`, torque at the wheel `τ = η · G · k_t · I` with `k_t = k_e`
/// in SI units.
///
/// The defaults reproduce the paper's operating point (section 3, "Maxon gear motor"): at
/// 12 V on the motor and 0.5 m/s (wheel 10 rad/s with R = 5 cm, motor 340 rad/s through the
/// default gear ratio 34) it draws about 0.47 A and delivers about 0.436 N·m at the wheel, i.e.
/// 8.7 N of traction per wheel. Stall current at 12 V is then 2.05 A (the L298N's 2 A rating)
/// and the no-load wheel speed 13 rad/s (0.65 m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorModel {
    /// Torque constant `k_t`, N·m/A, equal to the back-EMF constant `k_e` in V·s/rad (motor
    /// side of the gear). Default 0.0272.
    pub torque_constant_nm_per_a: f64,
    /// Terminal resistance `R_m`, Ω. Default 5.84.
    pub resistance_ohm: f64,
    /// Gear efficiency `η`, 0–1 (multiplies the torque through the gear). Default 1.0: the
    /// paper's operating point leaves no room for gear losses at the stated speed.
    pub gear_efficiency: f64,
}

impl Default for MotorModel {
    fn default() -> Self {
        Self {
            torque_constant_nm_per_a: 0.0272,
            resistance_ohm: 5.84,
            gear_efficiency: 1.0,
        }
    }
}

impl MotorModel {
    /// The model of the configured motors (`motor.torque_constant_nm_per_a`,
    /// `motor.winding_resistance_ohm`, `motor.gear_efficiency`; their defaults are
    /// [`MotorModel::default`]'s).
    pub fn from_config(motor: &MotorConfig) -> Self {
        Self {
            torque_constant_nm_per_a: motor.torque_constant_nm_per_a,
            resistance_ohm: motor.winding_resistance_ohm,
            gear_efficiency: motor.gear_efficiency,
        }
    }

    /// Steady-state motor current, A, at terminal voltage `volts` (V) and motor shaft speed
    /// `motor_speed_rad_s` (rad/s, same sign convention as the voltage).
    pub fn current_a(&self, volts: f64, motor_speed_rad_s: f64) -> f64 {
        (volts - self.torque_constant_nm_per_a * motor_speed_rad_s) / self.resistance_ohm
    }

    /// Torque at the wheel, N·m, for a motor current (A) through a gear of ratio `gear_ratio`.
    pub fn wheel_torque_nm(&self, current_a: f64, gear_ratio: f64) -> f64 {
        self.gear_efficiency * gear_ratio * self.torque_constant_nm_per_a * current_a
    }
}

#[cfg(test)]
mod tests {
    use pipebot_config::RobotConfig;

    use super::*;

    #[test]
    fn model_reproduces_the_papers_operating_point() {
        let m = MotorModel::default();
        let r = RobotConfig::default();
        // 0.5 m/s on a 5 cm wheel = 10 rad/s at the wheel, 340 rad/s at the motor.
        let wheel = 0.5 / r.wheel_radius_m;
        let i = m.current_a(12.0, wheel * r.gear_ratio);
        assert!((i - 0.47).abs() < 0.01, "current {i} A");
        let torque = m.wheel_torque_nm(i, r.gear_ratio);
        assert!((torque - 0.44).abs() < 0.01, "wheel torque {torque} N·m");
        let force = torque / r.wheel_radius_m;
        assert!((force - 8.7).abs() < 0.1, "traction {force} N");
        // Stall current within the L298N's rating, plausible no-load speed.
        assert!((m.current_a(12.0, 0.0) - 2.05).abs() < 0.01);
    }
}
