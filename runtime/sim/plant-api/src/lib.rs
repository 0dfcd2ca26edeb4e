//! The interface between the virtual MCU and the physical world it emulates the pins of: the
//! [`Plant`] trait, what an L298N channel applies ([`WheelDrive`]) and what an ideal IMU
//! measures ([`ImuTruth`]).
//!
//! The virtual MCU only ever asks the plant for what the Mega's pins and the BMI160 would see
//! (wheel angles, the IMU's specific force and rate in the sensor frame, the range ahead, the
//! battery and motor currents) and hands it the bridge outputs. A plant (the virtual MCU's
//! simple one, the paper's dynamics in `pipebot-plant`) implements the trait and drops in
//! without any change to the emulation; neither depends on the other.
#![forbid(unsafe_code)]

use std::any::Any;

use pipebot_wire::MotorMode;

/// Standard gravity, m/s² (the one definition is in `pipebot-core`).
pub use pipebot_core::STANDARD_GRAVITY;

/// Line pressure of a plant without hydraulics, kPa gauge: mid-range of the 100 … 500 kPa the
/// paper's distribution lines run at.
pub const DEFAULT_LINE_PRESSURE_KPA: f64 = 300.0;

/// What one L298N channel applies to its motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelDrive {
    /// Drive (PWM voltage), brake (terminals shorted) or coast (terminals open).
    pub mode: MotorMode,
    /// Effective PWM duty after the MCU's quantisation, −1…1 (sign = direction for `Drive`,
    /// brake strength as `|duty|` for `Brake`, 0 for `Coast`); wiring polarity applied.
    pub duty: f64,
    /// Mean voltage across the motor terminals for `Drive`: duty × battery voltage, V. The
    /// L298N's own drop (about 2 V at 1 A) is not subtracted: it belongs to the plant's motor
    /// model (and the host's). 0 for `Brake` and `Coast`.
    pub voltage_v: f64,
}

impl WheelDrive {
    /// Full brake.
    pub const BRAKE: Self = Self {
        mode: MotorMode::Brake,
        duty: 1.0,
        voltage_v: 0.0,
    };
    /// Coast (bridge disabled).
    pub const COAST: Self = Self {
        mode: MotorMode::Coast,
        duty: 0.0,
        voltage_v: 0.0,
    };
}

/// What an ideal IMU would measure, in the SENSOR frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuTruth {
    /// Specific force (acceleration minus gravity; +9.81 on the up axis at rest), m/s².
    pub specific_force_m_s2: [f64; 3],
    /// Angular rate, rad/s.
    pub rate_rad_s: [f64; 3],
    /// Die temperature, °C.
    pub temperature_c: f64,
}

/// The physical world as the MCU's sensors and actuators see it.
///
/// Time only advances through [`step`](Self::step), by true (host) seconds; the virtual MCU
/// steps the plant to every event it emulates, in steps of at most
/// `VmcuConfig::plant_step_us` (pipebot-vmcu). Every query answers for the
/// state after the last step.
pub trait Plant: Send + 'static {
    /// Advances the plant by `dt_s` seconds with the bridge outputs `drive` (motors 0, 1, 2)
    /// held constant.
    fn step(&mut self, dt_s: f64, drive: &[WheelDrive; 3]);
    /// Ideal IMU reading in the sensor frame (noise, if the plant models it, included).
    fn imu(&self) -> ImuTruth;
    /// Distance from the rangefinder to the surface ahead along its axis, m; `None` when
    /// nothing is in front (open pipe).
    fn range_ahead_m(&self) -> Option<f64>;
    /// Wheel angles, rad, cumulative, positive = driving the robot forward.
    fn wheel_angles_rad(&self) -> [f64; 3];
    /// Wheel angular speeds, rad/s, positive = forward.
    fn wheel_speeds_rad_s(&self) -> [f64; 3];
    /// Battery terminal voltage, V.
    fn battery_v(&self) -> f64;
    /// Motor currents, A, signed (positive = driving forward).
    fn motor_currents_a(&self) -> [f64; 3];
    /// Distance travelled along the pipe (route arc length) from the start, m.
    fn arc_length_m(&self) -> f64;
    /// Speed along the pipe, m/s.
    fn speed_m_s(&self) -> f64;
    /// Water pressure in the pipe at the robot, kPa gauge: what the line-pressure transducer
    /// on the MCU's ADC measures. The default is a constant [`DEFAULT_LINE_PRESSURE_KPA`] for
    /// a plant that models no hydraulics.
    fn line_pressure_kpa(&self) -> f64 {
        DEFAULT_LINE_PRESSURE_KPA
    }
    /// The plant as `Any`, so a test can downcast to the concrete plant to read its state.
    fn as_any(&self) -> &dyn Any;
    /// The plant as mutable `Any`, so a test can change it (move the wall, inject a fault).
    fn as_any_mut(&mut self) -> &mut dyn Any;
}
