//! Primitives every layer of pipebot shares, each defined once: physical constants, the
//! sensors' fixed geometry, the seeded random-number generator of the simulation and the
//! particle filter, and the attitude angle convention.
//!
//! It sits at the bottom of the workspace beside the schemas (it depends on nalgebra only), so
//! a driver, a service and the simulator that checks them use the same number for gravity and
//! the same noise stream for a seed.
//!
//! ```
//! use pipebot_core::{STANDARD_GRAVITY, SplitMix64};
//! let mut a = SplitMix64::new(7);
//! let mut b = SplitMix64::new(7);
//! assert_eq!(a.next_u64(), b.next_u64()); // a seed is a stream
//! assert!((STANDARD_GRAVITY - 9.806_65).abs() < 1e-12);
//! ```
#![forbid(unsafe_code)]

mod angles;
mod rng;

pub use angles::euler_zyx;
pub use rng::SplitMix64;

/// Standard gravity (CGPM 1901), m/s²: the unit of the IMU's accelerometer range and the
/// simulator's gravity; the attitude filter's local gravity defaults to it.
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// The HC-SR04 rangefinder's beam half-angle, degrees (its datasheet's 15° measuring cone):
/// what the localizer expects the sensor to see of a fitting and what the simulator's sonar
/// sees.
pub const HCSR04_HALF_ANGLE_DEG: f64 = 7.5;

/// Angular position of each wheel's contact about the robot's x axis, rad (0 = +y, toward +z):
/// three arms 120° apart, wheel 1 on +y.
pub const WHEEL_ANGLES_RAD: [f64; 3] = [
    0.0,
    4.0 * std::f64::consts::PI / 3.0,
    2.0 * std::f64::consts::PI / 3.0,
];
