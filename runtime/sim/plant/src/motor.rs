//! The gear motor of each arm, by the paper's eq. A.2, with the electrical lag of the winding
//! and a gear lag.
//!
//! ```text
//! L di/dt = V − R i − k_e n ω_w            (A.2, first line; ω_w the wheel speed, n the ratio)
//! τ_m     = k_t i                          (A.2, third line; k_t = k_e in SI units)
//! τ_w     = η n τ_m, followed through a first-order gear lag τ_g (backlash and compliance)
//! ```
//!
//! A.2's fourth line (the shaft's acceleration) belongs to the plant's wheel dynamics
//! ([`crate::PhysicalPlant`]), which adds the rotor's reflected inertia n² I_R to the wheel's.
//! The defaults are the numbers of the motor driver (drivers/motor: k_t = k_e = 0.0272,
//! R = 5.84 Ω, n = 34 from the configuration), which reproduce the paper's operating point
//! (section 3.3): at 12 V and 0.5 m/s (wheel 10 rad/s, R_wheel = 5 cm) the motor draws 0.47 A
//! and gives 0.435 N·m at the wheel, 8.7 N of traction.

use pipebot_config::{Config, RobotConfig};
use pipebot_wire::MotorMode;

/// Constants of one gear motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GearMotorParams {
    /// Torque constant k_t = back-EMF constant k_e (motor side), N·m/A = V·s/rad.
    pub torque_constant_nm_per_a: f64,
    /// Terminal resistance R_m, Ω.
    pub resistance_ohm: f64,
    /// Terminal inductance L_m, H (electrical time constant L/R ≈ 0.1 ms).
    pub inductance_h: f64,
    /// Gear reduction ratio n (motor turns per wheel turn), dimensionless.
    pub gear_ratio: f64,
    /// Gear efficiency η on the torque, 0–1.
    pub gear_efficiency: f64,
    /// Time constant of the gear lag between motor torque and wheel torque, s.
    pub gear_lag_s: f64,
    /// Rotor inertia I_R (motor side), kg·m².
    pub rotor_inertia_kg_m2: f64,
    /// Voltage lost in the H-bridge (L298N) while it conducts, V (the mean loss is |duty| × it).
    pub bridge_drop_v: f64,
}

impl Default for GearMotorParams {
    fn default() -> Self {
        Self {
            torque_constant_nm_per_a: 0.0272,
            resistance_ohm: 5.84,
            inductance_h: 0.6e-3,
            gear_ratio: 34.0,
            gear_efficiency: 1.0,
            gear_lag_s: 0.004,
            rotor_inertia_kg_m2: 1.0e-6,
            bridge_drop_v: 0.0,
        }
    }
}

impl GearMotorParams {
    /// The defaults with the gear ratio of `[robot]` and the bridge drop of `[motor]`.
    pub fn from_config(config: &Config) -> Self {
        Self::from_robot(&config.robot, config.motor.bridge_drop_v)
    }

    /// The defaults with the gear ratio of `robot` and a bridge drop, V.
    pub fn from_robot(robot: &RobotConfig, bridge_drop_v: f64) -> Self {
        Self {
            gear_ratio: robot.gear_ratio,
            bridge_drop_v,
            ..Self::default()
        }
    }

    /// Wheel torque per ampere, η n k_t, N·m/A.
    pub fn wheel_torque_per_a(&self) -> f64 {
        self.gear_efficiency * self.gear_ratio * self.torque_constant_nm_per_a
    }

    /// Back-EMF at a wheel speed, k_e n ω_w, V (ω_w in rad/s).
    pub fn back_emf_v(&self, wheel_speed_rad_s: f64) -> f64 {
        self.torque_constant_nm_per_a * self.gear_ratio * wheel_speed_rad_s
    }

    /// Steady-state current, A, at terminal voltage `volts` (V) and wheel speed (rad/s).
    pub fn steady_current_a(&self, volts: f64, wheel_speed_rad_s: f64) -> f64 {
        (volts - self.back_emf_v(wheel_speed_rad_s)) / self.resistance_ohm
    }

    /// Current needed for a wheel torque, A (torque in N·m).
    pub fn current_for_torque_a(&self, wheel_torque_nm: f64) -> f64 {
        wheel_torque_nm / self.wheel_torque_per_a()
    }

    /// Terminal voltage needed for a wheel torque (N·m) at a wheel speed (rad/s), V.
    pub fn voltage_for(&self, wheel_torque_nm: f64, wheel_speed_rad_s: f64) -> f64 {
        self.current_for_torque_a(wheel_torque_nm) * self.resistance_ohm
            + self.back_emf_v(wheel_speed_rad_s)
    }

    /// Rotor inertia reflected to the wheel, n² I_R, kg·m².
    pub fn reflected_inertia_kg_m2(&self) -> f64 {
        self.gear_ratio * self.gear_ratio * self.rotor_inertia_kg_m2
    }
}

/// One gear motor's state: winding current and lagged wheel torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GearMotor {
    /// The constants.
    pub params: GearMotorParams,
    current_a: f64,
    torque_nm: f64,
}

impl GearMotor {
    /// A motor at rest (no current).
    pub fn new(params: GearMotorParams) -> Self {
        Self {
            params,
            current_a: 0.0,
            torque_nm: 0.0,
        }
    }

    /// Winding current, A (signed, + drives forward).
    pub fn current_a(&self) -> f64 {
        self.current_a
    }

    /// Torque delivered at the wheel after the gear lag, N·m.
    pub fn wheel_torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Advances the motor by `dt_s` seconds with the bridge in `mode` at `duty` (−1…1) and
    /// `voltage_v` across the bridge output (V), the wheel turning at `wheel_speed_rad_s`.
    ///
    /// The current is integrated exactly over the step for the voltage and back-EMF held
    /// (stable for any step); braking shorts the winding for `|duty|` of the time, coasting
    /// opens it (the current decays through the freewheel diodes with L/R).
    pub fn step(
        &mut self,
        dt_s: f64,
        mode: MotorMode,
        duty: f64,
        voltage_v: f64,
        wheel_speed_rad_s: f64,
    ) {
        let p = &self.params;
        let emf = p.back_emf_v(wheel_speed_rad_s);
        let target = match mode {
            MotorMode::Drive => {
                // The bridge loses its drop while it conducts, i.e. for |duty| of the
                // period: the mean is duty·(V_battery − drop), not duty·V_battery − drop
                // (which would be a 2 V dead band around zero that no L298N has).
                let d = duty.clamp(-1.0, 1.0);
                let v = voltage_v.signum() * (voltage_v.abs() - d.abs() * p.bridge_drop_v).max(0.0);
                (v - emf) / p.resistance_ohm
            }
            MotorMode::Brake => -emf / p.resistance_ohm * duty.abs().min(1.0),
            MotorMode::Coast => 0.0,
        };
        let tau_e = (p.inductance_h / p.resistance_ohm).max(1e-9);
        self.current_a = target + (self.current_a - target) * (-dt_s / tau_e).exp();
        let torque_target = p.wheel_torque_per_a() * self.current_a;
        let a = if p.gear_lag_s > 0.0 {
            (-dt_s / p.gear_lag_s).exp()
        } else {
            0.0
        };
        self.torque_nm = torque_target + (self.torque_nm - torque_target) * a;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproduces_the_papers_operating_point() {
        let p = GearMotorParams::default();
        // 0.5 m/s on a 5 cm wheel: 10 rad/s.
        let i = p.steady_current_a(12.0, 10.0);
        assert!((i - 0.47).abs() / 0.47 < 0.15, "{i} A");
        let force = p.wheel_torque_per_a() * i / 0.05;
        assert!((force - 8.7).abs() / 8.7 < 0.15, "{force} N");
        // Dynamic motor settles to the steady state; the lags delay it.
        let mut m = GearMotor::new(p);
        m.step(1e-4, MotorMode::Drive, 1.0, 12.0, 10.0);
        assert!(m.current_a() < i * 0.9 && m.current_a() > 0.0);
        for _ in 0..1000 {
            m.step(1e-4, MotorMode::Drive, 1.0, 12.0, 10.0);
        }
        assert!((m.current_a() - i).abs() < 1e-6);
        assert!(
            (m.wheel_torque_nm() - 0.435).abs() < 0.01,
            "{}",
            m.wheel_torque_nm()
        );
        // Stall current at 12 V within the L298N's 2 A.
        assert!((p.steady_current_a(12.0, 0.0) - 2.05).abs() < 0.01);
    }

    #[test]
    fn brake_and_coast() {
        let mut m = GearMotor::new(GearMotorParams::default());
        m.step(0.01, MotorMode::Brake, 1.0, 0.0, 10.0);
        assert!(m.current_a() < 0.0, "braking current opposes motion");
        for _ in 0..100 {
            m.step(1e-3, MotorMode::Coast, 0.0, 0.0, 10.0);
        }
        assert!(m.current_a().abs() < 1e-9);
    }
}
