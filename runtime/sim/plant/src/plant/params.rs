//! The plant's parameters: the paper's robot (table A.2) and a daemon configuration made
//! physical, the sensor noise, and the realistic and ideal worlds `run --sim` and the tests
//! start from.

use pipebot_config::{BatteryConfig, Config};
use pipebot_core::HCSR04_HALF_ANGLE_DEG;
use pipebot_plant_api::STANDARD_GRAVITY;
use pipebot_route::{INCH_M, RANGEFINDER_MAX_RANGE_M, RouteMap};

use crate::arms::ArmParams;
use crate::drag::DragModel;
use crate::motor::GearMotorParams;
use crate::network::{MapPerturbation, Obstacle};
use crate::sensors::SonarNoise;

/// Seeded sensor noise: the IMU's white noise and constant bias, the rangefinder's noise and
/// dropouts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantNoise {
    /// Seed of the generators.
    pub seed: u64,
    /// Standard deviation of each specific-force axis, m/s².
    pub accel_sd_m_s2: f64,
    /// Standard deviation of each rate axis, rad/s.
    pub gyro_sd_rad_s: f64,
    /// Standard deviation of the constant accelerometer bias per axis (drawn once per seed), m/s².
    pub accel_bias_sd_m_s2: f64,
    /// Standard deviation of the constant gyro bias per axis (drawn once per seed), rad/s.
    pub gyro_bias_sd_rad_s: f64,
    /// Rangefinder noise and dropouts.
    pub sonar: SonarNoise,
}

impl PlantNoise {
    /// The BMI160's noise densities (180 µg/√Hz, 0.007 °/s/√Hz) over 100 Hz; biases of σ 20 mg
    /// (data sheet zero-g offset ±40 mg typical, taken as 2σ) and σ 0.5 °/s (the data sheet's
    /// ±3 °/s typical zero-rate offset is untrimmed; 0.5 °/s is an assumed residual after the
    /// chip's offset compensation); the HC-SR04 per [`SonarNoise::default`].
    pub fn bmi160(seed: u64) -> Self {
        Self {
            seed,
            accel_sd_m_s2: 180e-6 * STANDARD_GRAVITY * 10.0,
            gyro_sd_rad_s: 0.007f64.to_radians() * 10.0,
            accel_bias_sd_m_s2: 0.020 * STANDARD_GRAVITY,
            gyro_bias_sd_rad_s: 0.5f64.to_radians(),
            sonar: SonarNoise::default(),
        }
    }

    /// No noise at all but the seed (each part can then be switched on alone).
    pub fn none(seed: u64) -> Self {
        Self {
            seed,
            accel_sd_m_s2: 0.0,
            gyro_sd_rad_s: 0.0,
            accel_bias_sd_m_s2: 0.0,
            gyro_bias_sd_rad_s: 0.0,
            sonar: SonarNoise {
                range_sd_m: 0.0,
                range_sd_fraction: 0.0,
                dropout_probability: 0.0,
            },
        }
    }
}

/// Parameters of [`PhysicalPlant`](super::PhysicalPlant).
#[derive(Debug, Clone)]
pub struct PhysicalPlantParams {
    /// The robot's map of the pipe network; the plant travels it perturbed by `perturbation`.
    pub route: RouteMap,
    /// Perturbation of the map's straights giving the true network (`None`: the map is true).
    pub perturbation: Option<MapPerturbation>,
    /// Arc length at start, m.
    pub start_m: f64,
    /// Robot mass, kg (table A.2: 2.23).
    pub mass_kg: f64,
    /// Nominal moment of inertia about y, kg·m² (table A.2: 0.0126).
    pub iyy_kg_m2: f64,
    /// Nominal moment of inertia about z, kg·m² (table A.2: 0.0093).
    pub izz_kg_m2: f64,
    /// Moment of inertia about the pipe axis (roll), kg·m².
    pub ixx_kg_m2: f64,
    /// Fraction by which the true inertias differ from the nominal ones (−0.2…0.2 typical):
    /// I_true = I_nominal (1 + fraction), dimensionless.
    pub inertia_error_fraction: f64,
    /// Gear motors (all three alike).
    pub motor: GearMotorParams,
    /// Arms and wheel contact.
    pub arms: ArmParams,
    /// Drag curve.
    pub drag: DragModel,
    /// Wheel's own inertia about its axle, kg·m² (the rotor's n² I_R is added).
    pub wheel_inertia_kg_m2: f64,
    /// Viscous friction of wheel and gear, N·m·s/rad.
    pub wheel_friction_nm_s: f64,
    /// Damping of the contact's tangential deflection, N per m/s of slip.
    pub slip_coefficient_n_s_per_m: f64,
    /// Tangential stiffness of the contact (tyre and arm compliance), N/m: a sticking wheel
    /// deflects instead of creeping.
    pub contact_stiffness_n_per_m: f64,
    /// The arm springs' resistance to tilting the body (φ, ψ), N·m/rad.
    pub tilt_stiffness_nm_per_rad: f64,
    /// Damping of tilting, N·m·s/rad.
    pub tilt_damping_nm_s_per_rad: f64,
    /// Largest tilt φ, ψ the pipe allows, each, rad (default 50°, 0.8727 rad). At the limit
    /// the angle is clamped and its rate zeroed (a hard stop: the wall then carries the body
    /// round a bend).
    ///
    /// A fixed bound, not a function of D: the configuration has no body length, and the
    /// one geometric bound the model could derive, the arms' reach (a hub tilted by θ needs
    /// its arms out to D/(2 cos θ), reachable up to the 20-in `max_pipe_diameter_m`:
    /// θ ≤ acos(D / 20 in) = 45.6° in a 14-in pipe), is contradicted by the paper itself: its
    /// table 4 starts the stabiliser in the 14-in pipe from deviations of −46°/−37° and
    /// +22°/+46° (the first a 56° tilt of the hub's axis). 50° admits all of them with a
    /// little margin and still stops a runaway before the body lies across the pipe; the
    /// earlier 20° could not even set them up. Equal voltages in a bend leave the body
    /// lagging the pipe until this stop (see the module docs).
    pub max_tilt_rad: f64,
    /// Attitude at start relative to the local pipe frame, rad: [φ₀ about the robot's y axis,
    /// ψ₀ about its z axis] (rates zero), clamped to `max_tilt_rad`. Default [0, 0]. For
    /// closed-loop tests of the stabiliser from the paper's table-4 deviations; see also
    /// [`PhysicalPlant::set_attitude`](super::PhysicalPlant::set_attitude).
    pub initial_attitude_rad: [f64; 2],
    /// Offset of the centre of mass below the axis (roll restoring arm), m.
    pub roll_offset_m: f64,
    /// Damping of roll, N·m·s/rad (weak).
    pub roll_damping_nm_s_per_rad: f64,
    /// Battery.
    pub battery: BatteryConfig,
    /// State of charge at start, 0–1.
    pub initial_soc: f64,
    /// True arc lengths of obstacles the robot cannot pass (their face), m.
    pub blocks_at_m: Vec<f64>,
    /// Steps and debris with a height at true arc lengths (climbable or not), m.
    pub obstacles: Vec<Obstacle>,
    /// Slick stretches of wall (biofilm, silt): `(from_m, to_m, μ)` at true arc lengths, where
    /// the wheel–wall friction coefficient is μ instead of the arms'.
    pub slick_patches: Vec<(f64, f64, f64)>,
    /// Delay between a drive and the motors seeing it, s.
    pub actuation_delay_s: f64,
    /// Largest internal integration step, s.
    pub substep_s: f64,
    /// IMU mounting as roll, pitch, yaw, degrees (as `ImuConfig::mounting_rpy_deg`).
    pub mounting_rpy_deg: [f64; 3],
    /// IMU die temperature, °C.
    pub temperature_c: f64,
    /// Optional sensor noise (IMU white noise and bias, rangefinder noise and dropouts).
    pub noise: Option<PlantNoise>,
    /// Longest range the rangefinder sees, m.
    pub range_max_m: f64,
    /// Half-angle of the rangefinder's cone, degrees (HC-SR04: 7.5; 0: centreline ray only).
    pub sonar_half_angle_deg: f64,
    /// Line pressure at the route's start (arc length 0), kPa gauge: the head the main runs
    /// at. Along the route the pressure is this minus ρ·g·Δh for the pipe's rise Δh since the
    /// start (the static head; friction losses are not modelled). Default 300 kPa.
    pub line_head_kpa: f64,
    /// Density of the water, kg/m³ (default 999.5, fresh water at 12 °C).
    pub water_density_kg_m3: f64,
}

impl PhysicalPlantParams {
    /// A plant of a daemon configuration (`[robot]`, `[motor]`, `[battery]`, `[imu]`,
    /// `[sonar]`) on `route`.
    pub fn from_config(config: &Config, route: RouteMap) -> Self {
        let r = &config.robot;
        Self {
            route,
            perturbation: None,
            start_m: 0.0,
            mass_kg: r.mass_kg,
            iyy_kg_m2: r.iyy_kg_m2,
            izz_kg_m2: r.izz_kg_m2,
            ixx_kg_m2: 0.012,
            inertia_error_fraction: 0.0,
            motor: GearMotorParams::from_config(config),
            arms: ArmParams::from_robot(r),
            drag: DragModel::default(),
            wheel_inertia_kg_m2: 5.0e-5,
            wheel_friction_nm_s: 2.0e-4,
            slip_coefficient_n_s_per_m: 600.0,
            contact_stiffness_n_per_m: 2.0e4,
            tilt_stiffness_nm_per_rad: 0.05,
            tilt_damping_nm_s_per_rad: 0.01,
            max_tilt_rad: 50f64.to_radians(),
            initial_attitude_rad: [0.0, 0.0],
            roll_offset_m: 0.003,
            roll_damping_nm_s_per_rad: 0.002,
            battery: config.battery.clone(),
            initial_soc: 1.0,
            blocks_at_m: Vec::new(),
            obstacles: Vec::new(),
            slick_patches: Vec::new(),
            actuation_delay_s: 0.0,
            substep_s: 1.0e-4,
            mounting_rpy_deg: config.imu.mounting_rpy_deg,
            temperature_c: config.sonar.temperature_c,
            noise: None,
            range_max_m: config.sonar.max_range_m.min(RANGEFINDER_MAX_RANGE_M),
            sonar_half_angle_deg: HCSR04_HALF_ANGLE_DEG,
            line_head_kpa: pipebot_plant_api::DEFAULT_LINE_PRESSURE_KPA,
            water_density_kg_m3: 999.5,
        }
    }

    /// The realistic plant for `run --sim`: [`PhysicalPlantParams::from_config`] with the
    /// BMI160/HC-SR04 noise ([`PlantNoise::bmi160`]) and the map perturbed
    /// ([`MapPerturbation::new`]), all from `seed` (deterministic).
    pub fn realistic(config: &Config, route: RouteMap, seed: u64) -> Self {
        Self {
            noise: Some(PlantNoise::bmi160(seed)),
            perturbation: Some(MapPerturbation::new(seed)),
            ..Self::from_config(config, route)
        }
    }

    /// The same plant with no noise and the map true (the beam cone and obstacles stay).
    pub fn ideal(self) -> Self {
        Self {
            noise: None,
            perturbation: None,
            ..self
        }
    }
}

impl Default for PhysicalPlantParams {
    fn default() -> Self {
        Self::straight(100.0, 14.0 * INCH_M, 0.0, 0.0)
    }
}
