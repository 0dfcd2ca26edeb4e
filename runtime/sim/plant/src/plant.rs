//! [`PhysicalPlant`]: the paper's robot (appendix A) in a pipe network, behind the virtual
//! MCU's [`Plant`] trait.
//!
//! State: arc length s and speed v along the route; the body's rotations relative to the pipe
//! frame, φ about y and ψ about z (A.4, A.5) and the roll γ about the pipe axis; the three
//! wheels' speeds and angles; the three gear motors (current, lagged torque: [`GearMotor`]);
//! the three arms' contact radii; the battery's state of charge.
//!
//! Pipe frame: x along travel, y left, z up. Wheel i touches the wall at
//! `r_i = D/2 (0, cos β_i, sin β_i)` with β = 0°, 240°, 120° (+ roll γ): wheel 1 at +y, wheels 2
//! and 3 at z = ∓0.433 D, so that the moments are A.4's and A.5's with L cos θ = D/2.
//! Per substep h (default 0.1 ms):
//!
//! ```text
//! contact speed   u_i = v cos φ cos ψ (1 − κ r_i·n) + φ̇ r_iz − ψ̇ r_iy       (κ, n: bend)
//! traction        F_i = k_c δ_i + c_s (R ω_i − u_i), δ̇_i = R ω_i − u_i (tangential
//!                 deflection), |F_i| ≤ μ N_i (else the wheel slides, F = ±μN)
//! wheel           J ω̇_i = τ_i − R F_i − b ω_i,  J = J_wheel + n² I_R (A.2, fourth line)
//! A.3             m v̇ = cos φ cos ψ Σ F_i − m g sin α + F_d(v − u_flow) − Σ c_rr N_i sgn u_i
//! A.4             I_yy φ̈ = cos φ Σ r_iz F_i − k_t φ − c_t φ̇
//! A.5             I_zz ψ̈ = −cos ψ Σ r_iy F_i − k_t ψ − c_t ψ̇
//! roll            I_xx γ̈ = −m g e sin γ − c_r γ̇                           (weakly damped)
//! arms            ρ̈_i = ω_a² (D/2 − ρ_i) − 2 ζ ω_a ρ̇_i, no contact while ρ_i < D/2 − 1 mm
//! ```
//!
//! The wheel speed is integrated implicitly in the contact term (stiff), everything else
//! semi-implicitly. k_t, c_t: the arm springs' small resistance to tilting the body; the
//! tilt is bounded by the pipe (`max_tilt_rad`). Gravity acts through the centre (no moment:
//! A.5's `mg cos α L sin θ₁` term belongs to the paper's linearisation about arm 1 and is left
//! out), and does not shift the wheels' normal forces. The drives reach the motors after
//! `actuation_delay_s`. In a bend the pipe frame turns at κv about the bend's axis and carries
//! the body with it (the wall guides it); φ, ψ stay relative to that frame, and the wheels'
//! different path lengths (1 − κ r_i·n) make equal voltages yaw the body (phase 3 steers
//! against that). The motors' speed–torque slope is stiff against the tilt springs `k_t`, so
//! with equal voltages the body all but keeps its heading and lags the bend until the tilt
//! stop `max_tilt_rad`, from where the wall carries it (ψ < 0 in a left bend, φ > 0 in an
//! upward one); after the bend the lag stays, relaxing only through k_t. Vertical bends
//! (`turn = "up"`/`"down"`) work like horizontal ones: the pipe frame turns about −y/+y (an
//! upward turn is a negative rate about the robot's y, REP-103), and gravity follows the
//! inclination, interpolated through the bend from the straight before to the one after.
//! The attitude can start deviated (`initial_attitude_rad`) or be set at run time
//! ([`PhysicalPlant::set_attitude`]); the arms ignore the tilt (contact radius D/2, normal
//! force and moment arms as untilted). Obstacles that block the robot (`blocks_at_m`) and the
//! route's end cap stop the body; the wheels then stall or slip, and their currents rise.
//! Obstacles with a height (`obstacles`) resist the body by Σ N_i tan θ while the wheels ride
//! up their edge ([`crate::network`]): a weak push stalls against them.
//!
//! Ground truth: the plant travels the TRUE network ([`PhysicalPlant::true_route`]): the map
//! `route` with its straights' lengths perturbed (`perturbation`, [`MapPerturbation`]); the
//! robot's map stays `route`. Every arc length of the plant (`start_m`, `blocks_at_m`,
//! `obstacles`, [`Plant::arc_length_m`]) is a true one; [`PhysicalPlant::map_arc_length_m`]
//! says where on the map the robot truly is (what a localizer should report).
//!
//! Sensors: the rangefinder's cone, noise and dropouts ([`crate::sensors`]); the IMU's white
//! noise and a constant bias per seed (quantisation is the vMCU register file's). The battery
//! carries the motors through the bridges' duty plus `battery.electronics_w` (companion computer
//! and MCU) at the terminal voltage.

use std::any::Any;
use std::collections::VecDeque;
use std::f64::consts::FRAC_PI_2;

use pipebot_config::{BatteryConfig, Config};
use pipebot_core::{HCSR04_HALF_ANGLE_DEG, SplitMix64};
use pipebot_plant_api::{ImuTruth, Plant, STANDARD_GRAVITY, WheelDrive};
use pipebot_route::{INCH_M, RANGEFINDER_MAX_RANGE_M, RouteMap, SegmentKind};
use pipebot_wire::MotorMode;

use crate::arms::ArmParams;
use crate::drag::DragModel;
use crate::motor::{GearMotor, GearMotorParams};
use crate::network::{MapPerturbation, Obstacle, corresponding_arc_length_m};
use crate::sensors::{SonarNoise, in_line_of_sight, step_in_cone};

/// Angular positions β of wheels 1, 2, 3 about the pipe axis (0 = +y, toward +z), rad.
pub const WHEEL_ANGLES_RAD: [f64; 3] = [0.0, 4.0 * FRAC_PI_2 * 2.0 / 3.0, 4.0 * FRAC_PI_2 / 3.0];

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

/// Parameters of [`PhysicalPlant`].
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
    /// [`PhysicalPlant::set_attitude`].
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

    /// The default configuration's plant on one straight pipe: length (m), diameter (m),
    /// inclination (degrees, + uphill), flow (m/s, + along travel), open at its end.
    pub fn straight(length_m: f64, diameter_m: f64, inclination_deg: f64, flow_m_s: f64) -> Self {
        let toml = format!(
            "name = \"straight\"\ndiameter_m = {diameter_m}\n[[segment]]\nkind = \"straight\"\n\
             length_m = {length_m}\ninclination_deg = {inclination_deg}\nflow_m_s = {flow_m_s}\n"
        );
        let route = RouteMap::from_toml_str(&toml, "straight").expect("a valid straight pipe");
        Self::from_config(&Config::default(), route)
    }

    /// A test helper: the default configuration's plant on a level straight of
    /// `straight_before_m` (m), a bend of centreline radius `bend_radius_m` (m) through
    /// `angle_deg` (degrees) toward `turn` (`"left"`, `"right"`, `"up"` or `"down"`), and a
    /// straight of `straight_after_m` (m), all of diameter `diameter_m` (m), no flow, open at
    /// the end. After a vertical bend the straight's inclination is ±`angle_deg` (up +).
    ///
    /// # Panics
    ///
    /// On an invalid route, with a message naming the problem: an unknown `turn`, a vertical
    /// bend beyond 90° (the pipe frame would be upside down, outside the route format's
    /// ±90° inclinations), or whatever the route parser rejects (a non-positive length,
    /// angle outside 0…180°, a radius below D/2, …).
    pub fn bend(
        diameter_m: f64,
        bend_radius_m: f64,
        angle_deg: f64,
        turn: &str,
        straight_before_m: f64,
        straight_after_m: f64,
    ) -> Self {
        let inclination_after_deg = match turn {
            "left" | "right" => 0.0,
            "up" | "down" => {
                assert!(
                    angle_deg <= 90.0,
                    "PhysicalPlantParams::bend: a vertical bend (turn = {turn:?}) of \
                     {angle_deg}° exceeds 90°: the straight after it would be upside down"
                );
                if turn == "up" { angle_deg } else { -angle_deg }
            }
            other => panic!(
                "PhysicalPlantParams::bend: turn {other:?} is not one of \"left\", \"right\", \
                 \"up\", \"down\""
            ),
        };
        let toml = format!(
            "name = \"bend\"\ndiameter_m = {diameter_m}\n\
             [[segment]]\nkind = \"straight\"\nlength_m = {straight_before_m}\n\
             [[segment]]\nkind = \"bend\"\nangle_deg = {angle_deg}\nradius_m = {bend_radius_m}\n\
             turn = \"{turn}\"\n\
             [[segment]]\nkind = \"straight\"\nlength_m = {straight_after_m}\n\
             inclination_deg = {inclination_after_deg}\n"
        );
        let route = RouteMap::from_toml_str(&toml, "bend")
            .unwrap_or_else(|e| panic!("PhysicalPlantParams::bend: invalid route: {e}"));
        Self::from_config(&Config::default(), route)
    }
}

impl Default for PhysicalPlantParams {
    fn default() -> Self {
        Self::straight(100.0, 14.0 * INCH_M, 0.0, 0.0)
    }
}

/// The plant's state, for tests and logs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    /// Arc length along the route, m.
    pub s_m: f64,
    /// Speed along the pipe, m/s.
    pub v_m_s: f64,
    /// Longitudinal acceleration, m/s².
    pub a_m_s2: f64,
    /// Rotation about y (A.4), rad.
    pub phi_rad: f64,
    /// Rate of φ, rad/s.
    pub phi_rate_rad_s: f64,
    /// Rotation about z (A.5), rad.
    pub psi_rad: f64,
    /// Rate of ψ, rad/s.
    pub psi_rate_rad_s: f64,
    /// Roll about the pipe axis, rad.
    pub roll_rad: f64,
    /// Roll rate, rad/s.
    pub roll_rate_rad_s: f64,
    /// Wheel speeds, rad/s.
    pub wheel_speed_rad_s: [f64; 3],
    /// Wheel angles, rad.
    pub wheel_angle_rad: [f64; 3],
    /// Traction forces of the wheels on the body, N.
    pub traction_n: [f64; 3],
    /// Whether each wheel slips (traction at its limit).
    pub slipping: [bool; 3],
    /// Contact radius of each arm's wheel, m.
    pub arm_radius_m: [f64; 3],
    /// Battery state of charge, 0–1.
    pub soc: f64,
    /// Battery current, A.
    pub battery_current_a: f64,
    /// Battery terminal voltage, V.
    pub battery_v: f64,
    /// Time simulated, s.
    pub time_s: f64,
}

/// Local pipe conditions, looked up once per step.
#[derive(Debug, Clone, Copy)]
struct Local {
    diameter_m: f64,
    sin_alpha: f64,
    cos_alpha: f64,
    flow_m_s: f64,
    /// Curvature of the centreline, 1/m.
    curvature: f64,
    /// Unit vector toward the centre of curvature (pipe frame).
    normal: [f64; 3],
    /// Unit rotation axis of the travel direction (pipe frame).
    axis: [f64; 3],
}

/// The paper's robot in a pipe network (see the module docs for the equations).
#[derive(Debug, Clone)]
pub struct PhysicalPlant {
    params: PhysicalPlantParams,
    true_route: RouteMap,
    sonar_rng: Option<SplitMix64>,
    range_z: f64,
    range_dropout: bool,
    accel_bias: [f64; 3],
    gyro_bias: [f64; 3],
    robot_to_sensor: [[f64; 3]; 3],
    iyy: f64,
    izz: f64,
    ixx: f64,
    st: PlantState,
    arm_rate: [f64; 3],
    deflection_m: [f64; 3],
    motors: [GearMotor; 3],
    queue: VecDeque<(f64, [WheelDrive; 3])>,
    active: [WheelDrive; 3],
    local: Local,
    rng: Option<SplitMix64>,
    noise_accel: [f64; 3],
    noise_gyro: [f64; 3],
    /// Elevation of the true route above its start every [`ELEVATION_STEP_M`] of arc length,
    /// m (the rise integrated from the inclination), for the line pressure.
    elevation_m: Vec<f64>,
}

/// Arc-length spacing of the elevation table, m.
const ELEVATION_STEP_M: f64 = 1.0;
/// Longest route the elevation table covers, m (beyond it the last elevation holds): bounds
/// its memory at 400 kB.
const ELEVATION_MAX_M: f64 = 50_000.0;

/// The rise of `route` above its start at every `ELEVATION_STEP_M`, by the trapezoidal rule
/// over the inclination (inside a configuration interpolated as the route does).
fn elevation_table(route: &RouteMap) -> Vec<f64> {
    let total = route.total_length_m();
    let total = if total.is_finite() {
        total.clamp(0.0, ELEVATION_MAX_M)
    } else {
        0.0
    };
    let n = (total / ELEVATION_STEP_M).ceil() as usize;
    let sin_at = |s: f64| {
        route
            .inclination_at(s.min(total))
            .unwrap_or(0.0)
            .to_radians()
            .sin()
    };
    let mut z = Vec::with_capacity(n + 1);
    z.push(0.0);
    let mut prev = sin_at(0.0);
    for i in 1..=n {
        let s1 = (i as f64 * ELEVATION_STEP_M).min(total);
        let s0 = ((i - 1) as f64 * ELEVATION_STEP_M).min(total);
        let next = sin_at(s1);
        let last = z.last().copied().unwrap_or(0.0);
        z.push(last + 0.5 * (prev + next) * (s1 - s0));
        prev = next;
    }
    z
}

fn mat_t_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[0][i] * v[0] + m[1][i] * v[1] + m[2][i] * v[2])
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

/// Rz(yaw)·Ry(pitch)·Rx(roll).
fn rotation(roll: f64, pitch: f64, yaw: f64) -> [[f64; 3]; 3] {
    let (sr, cr, sp, cp, sy, cy) = (
        roll.sin(),
        roll.cos(),
        pitch.sin(),
        pitch.cos(),
        yaw.sin(),
        yaw.cos(),
    );
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

impl PhysicalPlant {
    /// Elevation of the true route at arc length `s_m` above its start, m.
    pub fn elevation_at(&self, s_m: f64) -> f64 {
        let Some(&last) = self.elevation_m.last() else {
            return 0.0;
        };
        if !s_m.is_finite() || s_m <= 0.0 {
            return 0.0;
        }
        let x = s_m / ELEVATION_STEP_M;
        let i = x.floor() as usize;
        match (self.elevation_m.get(i), self.elevation_m.get(i + 1)) {
            (Some(&a), Some(&b)) => a + (b - a) * (x - i as f64),
            (Some(&a), None) => a,
            _ => last,
        }
    }

    /// A plant at rest at `params.start_m`, arms on the wall, full drive off (coast).
    pub fn new(params: PhysicalPlantParams) -> Self {
        let [r, p, y] = params.mounting_rpy_deg.map(f64::to_radians);
        let s2r = rotation(r, p, y);
        let mut robot_to_sensor = [[0.0; 3]; 3];
        for (i, row) in robot_to_sensor.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = s2r[j][i];
            }
        }
        let k = 1.0 + params.inertia_error_fraction;
        let motors = [GearMotor::new(params.motor); 3];
        let true_route = params
            .perturbation
            .map_or_else(|| params.route.clone(), |p| p.apply(&params.route));
        let (mut accel_bias, mut gyro_bias) = ([0.0; 3], [0.0; 3]);
        if let Some(n) = params.noise {
            let mut rng = SplitMix64::new(n.seed ^ 0x4249_4153_4249_4153);
            accel_bias = [0; 3].map(|_| rng.gaussian() * n.accel_bias_sd_m_s2);
            gyro_bias = [0; 3].map(|_| rng.gaussian() * n.gyro_bias_sd_rad_s);
        }
        let mut plant = Self {
            true_route,
            sonar_rng: params
                .noise
                .map(|n| SplitMix64::new(n.seed ^ 0x534F_4E41_5253_4F4E)),
            range_z: 0.0,
            range_dropout: false,
            accel_bias,
            gyro_bias,
            robot_to_sensor,
            iyy: params.iyy_kg_m2 * k,
            izz: params.izz_kg_m2 * k,
            ixx: params.ixx_kg_m2 * k,
            st: PlantState {
                s_m: params.start_m,
                soc: params.initial_soc.clamp(0.0, 1.0),
                ..PlantState::default()
            },
            arm_rate: [0.0; 3],
            deflection_m: [0.0; 3],
            motors,
            queue: VecDeque::new(),
            active: [WheelDrive::COAST; 3],
            local: Local {
                diameter_m: 14.0 * INCH_M,
                sin_alpha: 0.0,
                cos_alpha: 1.0,
                flow_m_s: 0.0,
                curvature: 0.0,
                normal: [0.0, 1.0, 0.0],
                axis: [0.0, 0.0, 1.0],
            },
            rng: params.noise.map(|n| SplitMix64::new(n.seed)),
            noise_accel: [0.0; 3],
            noise_gyro: [0.0; 3],
            elevation_m: Vec::new(),
            params,
        };
        plant.elevation_m = elevation_table(&plant.true_route);
        plant.update_local();
        let r0 = plant.local.diameter_m / 2.0;
        plant.st.arm_radius_m = [r0; 3];
        plant.st.battery_v = plant.open_circuit_v();
        let [phi0, psi0] = plant.params.initial_attitude_rad;
        plant.set_attitude(phi0, psi0);
        plant
    }

    /// Sets the body's attitude relative to the local pipe frame: φ about the robot's y axis
    /// and ψ about its z axis (rad), each clamped to `max_tilt_rad` (a non-finite angle counts
    /// as 0); their rates become zero. Position, speed, roll, wheels and motors are kept. For
    /// tests that disturb the attitude at run time (the paper's table-4 initial deviations).
    pub fn set_attitude(&mut self, phi_rad: f64, psi_rad: f64) {
        let max = self.params.max_tilt_rad.abs();
        let bound = |a: f64| {
            if a.is_finite() {
                a.clamp(-max, max)
            } else {
                0.0
            }
        };
        self.st.phi_rad = bound(phi_rad);
        self.st.psi_rad = bound(psi_rad);
        self.st.phi_rate_rad_s = 0.0;
        self.st.psi_rate_rad_s = 0.0;
    }

    /// **Test fault** (a kidnap): moves the robot instantly to true arc length `s_m` (m along
    /// the true route, clamped to it; a non-finite value is ignored), as if it had been picked
    /// up and put down further on (or back). Everything the robot's own sensors integrate is
    /// kept — the wheel angles and speeds (the odometry sees no motion), the speed along the
    /// pipe, the motors and the delayed drive, the battery — and so is the attitude relative
    /// to the local pipe frame (φ, ψ, roll and their rates), which is what the state holds;
    /// the arms take the new pipe's radius at once. The IMU then reads the new segment's
    /// inclination and the rangefinder the new geometry. A jump across a straight-on tee keeps
    /// the travel direction; one across a bend leaves the body turned against its pipe frame,
    /// which no real robot can be, so tests should not jump across a turn.
    pub fn teleport_to_s(&mut self, s_m: f64) {
        if !s_m.is_finite() {
            return;
        }
        self.st.s_m = s_m.clamp(0.0, self.true_route.total_length_m());
        self.update_local();
        let r = self.local.diameter_m / 2.0;
        for (rho, rate) in self.st.arm_radius_m.iter_mut().zip(&mut self.arm_rate) {
            if (*rho - r).abs() > 1e-9 {
                *rho = r;
                *rate = 0.0;
            }
        }
    }

    /// A plant from a daemon configuration on `route`, boxed for the virtual MCU.
    pub fn boxed_from_config(config: &Config, route: RouteMap) -> Box<dyn Plant> {
        Box::new(Self::new(PhysicalPlantParams::from_config(config, route)))
    }

    /// The parameters.
    pub fn params(&self) -> &PhysicalPlantParams {
        &self.params
    }

    /// The state after the last step.
    pub fn state(&self) -> &PlantState {
        &self.st
    }

    /// The network the plant truly travels (the map perturbed; the map itself without a
    /// perturbation).
    pub fn true_route(&self) -> &RouteMap {
        &self.true_route
    }

    /// The robot's map (`params.route`).
    pub fn map_route(&self) -> &RouteMap {
        &self.params.route
    }

    /// True arc lengths of the configurations' starts, in route order, m.
    pub fn true_configuration_starts_m(&self) -> Vec<f64> {
        self.true_route
            .configurations()
            .map(|c| c.start_m())
            .collect()
    }

    /// Where on the map the robot truly is: its true arc length carried onto the map segment
    /// by segment (same segment, same fraction), m. What a localizer should estimate.
    pub fn map_arc_length_m(&self) -> f64 {
        self.map_arc_length_of_true_m(self.st.s_m)
    }

    /// A true arc length (m) carried onto the map, m.
    pub fn map_arc_length_of_true_m(&self, s_true_m: f64) -> f64 {
        corresponding_arc_length_m(&self.true_route, &self.params.route, s_true_m)
    }

    /// A map arc length (m) carried onto the true network, m.
    pub fn true_arc_length_of_map_m(&self, s_map_m: f64) -> f64 {
        corresponding_arc_length_m(&self.params.route, &self.true_route, s_map_m)
    }

    /// The IMU's constant biases in the sensor frame: specific force (m/s²) and rate (rad/s).
    pub fn imu_bias(&self) -> ([f64; 3], [f64; 3]) {
        (self.accel_bias, self.gyro_bias)
    }

    /// Adds a step or debris ring of `height_m` (m) `distance_m` ahead of the robot, m.
    pub fn obstacle_ahead(&mut self, distance_m: f64, height_m: f64) {
        self.params.obstacles.push(Obstacle {
            at_m: self.st.s_m + distance_m,
            height_m,
        });
    }

    /// The noise-free rangefinder reading: the nearest of what the cone sees on the true
    /// network ([`RouteMap::expected_range_m`]: the centreline's wall, the cone's hit on a
    /// bend's outer wall, the end cap; the localizer's geometry too) and the obstacles in the
    /// cone, m.
    pub fn range_truth_m(&self) -> Option<f64> {
        let s = self.st.s_m;
        let max = self.params.range_max_m;
        let route = &self.true_route;
        let half = self.params.sonar_half_angle_deg.to_radians();
        let mut best = route
            .expected_range_m(s, half, max)
            .unwrap_or(f64::INFINITY);
        let total = route.total_length_m();
        let d = self.local.diameter_m;
        let blocks = self.params.blocks_at_m.iter().map(|&b| (b, f64::INFINITY));
        let steps = self.params.obstacles.iter().map(|o| (o.at_m, o.height_m));
        for (at, h) in blocks.chain(steps) {
            let dist = at - s;
            if (0.0..=max).contains(&dist)
                && dist < best
                && (at > total || in_line_of_sight(route, s, at))
                && step_in_cone(h, d, dist, half)
            {
                best = dist;
            }
        }
        (best <= max).then_some(best)
    }

    /// Adds an obstacle the robot cannot pass, `distance_m` ahead of its position, m.
    pub fn block_ahead(&mut self, distance_m: f64) {
        self.params.blocks_at_m.push(self.st.s_m + distance_m);
    }

    /// Adds a slick stretch of wall from true arc length `from_m` to `to_m` where the
    /// wheel–wall friction coefficient is `mu` (see [`PhysicalPlantParams::slick_patches`]).
    pub fn add_slick_patch(&mut self, from_m: f64, to_m: f64, mu: f64) {
        self.params.slick_patches.push((from_m, to_m, mu));
    }

    /// Removes every blocking obstacle and every step.
    pub fn clear_blocks(&mut self) {
        self.params.blocks_at_m.clear();
        self.params.obstacles.clear();
    }

    /// Open-circuit battery voltage at the present charge: V_nom (0.95 + 0.10 SoC), V.
    pub fn open_circuit_v(&self) -> f64 {
        self.params.battery.nominal_v * (0.95 + 0.10 * self.st.soc)
    }

    fn nearest_block(&self) -> Option<f64> {
        let s = self.st.s_m;
        let cap = self
            .true_route
            .end_cap_at_m()
            .or(Some(self.true_route.total_length_m() + 0.5));
        self.params
            .blocks_at_m
            .iter()
            .copied()
            .chain(cap)
            .filter(|&b| b >= s - 1e-9)
            .min_by(f64::total_cmp)
    }

    fn update_local(&mut self) {
        let route = &self.true_route;
        let s = self.st.s_m.clamp(0.0, route.total_length_m());
        let d = route.diameter_at(s).unwrap_or(self.local.diameter_m);
        let alpha = route.inclination_at(s).unwrap_or(0.0).to_radians();
        let flow = route.flow_at(s).unwrap_or(0.0);
        let (mut curvature, mut normal) = (0.0, [0.0, 1.0, 0.0]);
        if let Some(seg) = route.segment_at(s) {
            match &seg.kind {
                SegmentKind::Bend(b) => {
                    curvature = 1.0 / b.radius_m.max(1e-3);
                    normal = b.turn.direction();
                }
                SegmentKind::Tee(t) => {
                    if let Some(side) = t.exit.turn() {
                        curvature = FRAC_PI_2 / seg.length_m().max(1e-3);
                        let r = side.roll_deg().to_radians();
                        normal = [0.0, r.cos(), r.sin()];
                    }
                }
                SegmentKind::Straight(_) => {}
            }
        }
        self.local = Local {
            diameter_m: d,
            sin_alpha: alpha.sin(),
            cos_alpha: alpha.cos(),
            flow_m_s: flow,
            curvature,
            normal,
            axis: [0.0, -normal[2], normal[1]],
        };
    }

    fn substep(&mut self, h: f64, block: Option<f64>) {
        let p = &self.params;
        let l = self.local;
        let st = &mut self.st;
        let half_d = l.diameter_m / 2.0;
        let r_w = p.arms.wheel_radius_m;
        let j = p.wheel_inertia_kg_m2 + p.motor.reflected_inertia_kg_m2();
        let cs = p.slip_coefficient_n_s_per_m;
        let kc = p.contact_stiffness_n_per_m.max(0.0);
        let tilt = st.phi_rad.cos() * st.psi_rad.cos();

        // Motors (with the delayed drive) on the wheel speeds.
        for (k, m) in self.motors.iter_mut().enumerate() {
            let d = &self.active[k];
            m.step(h, d.mode, d.duty, d.voltage_v, st.wheel_speed_rad_s[k]);
        }

        let mut fx = 0.0;
        let mut my = 0.0;
        let mut mz = 0.0;
        let mut roll_res = 0.0;
        let mut n_sum = 0.0;
        let mu = p
            .slick_patches
            .iter()
            .find(|&&(from, to, _)| (from..to).contains(&st.s_m))
            .map_or(p.arms.friction_coefficient, |&(_, _, mu)| mu);
        for (k, beta0) in WHEEL_ANGLES_RAD.iter().enumerate() {
            // Arm: follows the wall with its spring and damping.
            let wn = p.arms.natural_frequency_rad_s;
            let zeta = p.arms.damping_ratio;
            let rho = st.arm_radius_m[k];
            self.arm_rate[k] += h * (wn * wn * (half_d - rho) - 2.0 * zeta * wn * self.arm_rate[k]);
            let mut rho = rho + h * self.arm_rate[k];
            if rho >= half_d {
                rho = half_d;
                self.arm_rate[k] = self.arm_rate[k].min(0.0);
            }
            st.arm_radius_m[k] = rho;
            let contact = (1.0 - (half_d - rho) / 1e-3).clamp(0.0, 1.0);
            let n = p.arms.normal_force_at_radius_n(half_d) * contact;
            n_sum += n;

            let beta = beta0 + st.roll_rad;
            let (ry, rz) = (half_d * beta.cos(), half_d * beta.sin());
            let toward = ry * l.normal[1] + rz * l.normal[2];
            let u = st.v_m_s * tilt * (1.0 - l.curvature * toward) + st.phi_rate_rad_s * rz
                - st.psi_rate_rad_s * ry;
            let tau = self.motors[k].wheel_torque_nm();
            let w = st.wheel_speed_rad_s[k];
            let b = p.wheel_friction_nm_s;
            // Stick: F = k δ + c (R ω − u), δ̇ = R ω − u; implicit in ω (stiff).
            let delta = self.deflection_m[k];
            let c_eff = cs + kc * h;
            let mut w_new = (j * w + h * (tau - r_w * kc * delta + r_w * c_eff * u))
                / (j + h * (r_w * r_w * c_eff + b));
            let mut f = kc * delta + c_eff * (r_w * w_new - u);
            let limit = mu * n;
            st.slipping[k] = f.abs() > limit;
            if st.slipping[k] {
                // Slide: kinetic friction at the limit, the deflection at its elastic limit.
                f = limit * f.signum();
                w_new = (j * w + h * (tau - r_w * f)) / (j + h * b);
                self.deflection_m[k] = if kc > 0.0 { f / kc } else { 0.0 };
            } else {
                self.deflection_m[k] = delta + h * (r_w * w_new - u);
            }
            st.wheel_angle_rad[k] += 0.5 * (w + w_new) * h;
            st.wheel_speed_rad_s[k] = w_new;
            st.traction_n[k] = f;
            fx += f;
            my += rz * f;
            mz -= ry * f;
            roll_res += p.arms.rolling_coefficient * n * (u / 0.01).tanh();
        }

        // A.3: longitudinal.
        let drag = p.drag.force_n(st.v_m_s - l.flow_m_s);
        let gravity = p.mass_kg * STANDARD_GRAVITY * l.sin_alpha;
        let net = tilt * fx - gravity + drag - roll_res;
        let mut block = block;
        // A step whose edge the wheels are riding up: static-friction-like resistance
        // Σ N tan θ (the module docs of `network`); impassable ones block.
        let mut resist = 0.0_f64;
        for o in &p.obstacles {
            let slope = o.edge_slope(r_w);
            if slope.is_infinite() {
                if o.at_m >= st.s_m - 1e-9 {
                    block = Some(block.map_or(o.at_m, |b: f64| b.min(o.at_m)));
                }
            } else if slope > 0.0
                && st.s_m >= o.at_m - 1e-9
                && st.s_m < o.at_m + o.climb_length_m(r_w)
            {
                resist = resist.max(n_sum * slope);
            } else if slope > 0.0 && st.s_m < o.at_m && st.s_m + h * st.v_m_s.max(0.0) >= o.at_m {
                // Arriving at the face this substep.
                resist = resist.max(n_sum * slope);
            }
        }
        let mut v;
        if resist > 0.0 && st.v_m_s >= 0.0 && (st.v_m_s > 0.0 || net > 0.0) {
            if st.v_m_s <= 1e-12 && net <= resist {
                v = 0.0;
            } else {
                v = st.v_m_s + h * (net - resist) / p.mass_kg;
                if v < 0.0 && net <= resist {
                    v = 0.0;
                }
            }
        } else {
            v = st.v_m_s + h * net / p.mass_kg;
        }
        let mut s = st.s_m + h * v;
        if let Some(bk) = block
            && s >= bk
        {
            s = bk;
            v = v.min(0.0);
        }
        s = s.max(0.0);
        st.a_m_s2 = (v - st.v_m_s) / h;
        st.v_m_s = v;
        st.s_m = s;

        // A.4, A.5: rotations, not linearised; bounded by the pipe.
        let kt = p.tilt_stiffness_nm_per_rad;
        let ct = p.tilt_damping_nm_s_per_rad;
        let phi_acc = (st.phi_rad.cos() * my - kt * st.phi_rad - ct * st.phi_rate_rad_s) / self.iyy;
        let psi_acc = (st.psi_rad.cos() * mz - kt * st.psi_rad - ct * st.psi_rate_rad_s) / self.izz;
        st.phi_rate_rad_s += h * phi_acc;
        st.psi_rate_rad_s += h * psi_acc;
        st.phi_rad += h * st.phi_rate_rad_s;
        st.psi_rad += h * st.psi_rate_rad_s;
        let max = p.max_tilt_rad;
        for (ang, rate) in [
            (&mut st.phi_rad, &mut st.phi_rate_rad_s),
            (&mut st.psi_rad, &mut st.psi_rate_rad_s),
        ] {
            if ang.abs() > max {
                *ang = ang.clamp(-max, max);
                *rate = 0.0;
            }
        }
        // Roll: passive, weakly damped pendulum.
        let roll_acc =
            (-p.mass_kg * STANDARD_GRAVITY * l.cos_alpha * p.roll_offset_m * st.roll_rad.sin()
                - p.roll_damping_nm_s_per_rad * st.roll_rate_rad_s)
                / self.ixx;
        st.roll_rate_rad_s += h * roll_acc;
        st.roll_rad += h * st.roll_rate_rad_s;

        // Battery: motors through the bridges' duty, plus the electronics.
        let vt_prev = st.battery_v.max(1.0);
        let mut load = p.battery.electronics_w.max(0.0) / vt_prev;
        for (k, m) in self.motors.iter().enumerate() {
            if self.active[k].mode == MotorMode::Drive {
                load += (self.active[k].duty.abs() * m.current_a() * self.active[k].duty.signum())
                    .max(0.0);
            }
        }
        st.battery_current_a = load;
        let cap_as = p.battery.capacity_ah.max(1e-6) * 3600.0;
        st.soc = (st.soc - load * h / cap_as).clamp(0.0, 1.0);
        st.battery_v =
            p.battery.nominal_v * (0.95 + 0.10 * st.soc) - p.battery.internal_resistance_ohm * load;
        st.time_s += h;
    }

    fn specific_force_pipe(&self) -> [f64; 3] {
        let l = &self.local;
        let v = self.st.v_m_s;
        let ac = l.curvature * v * v;
        [
            self.st.a_m_s2 + STANDARD_GRAVITY * l.sin_alpha,
            ac * l.normal[1],
            ac * l.normal[2] + STANDARD_GRAVITY * l.cos_alpha,
        ]
    }
}

impl Plant for PhysicalPlant {
    fn step(&mut self, dt_s: f64, drive: &[WheelDrive; 3]) {
        if dt_s <= 0.0 || !dt_s.is_finite() {
            return;
        }
        let now = self.st.time_s;
        self.queue
            .push_back((now + self.params.actuation_delay_s.max(0.0), *drive));
        while let Some(&(t, d)) = self.queue.front() {
            if t <= now + 1e-12 {
                self.active = d;
                self.queue.pop_front();
            } else {
                break;
            }
        }
        self.update_local();
        let block = self.nearest_block();
        let n = (dt_s / self.params.substep_s.max(1e-6)).ceil().max(1.0);
        let h = dt_s / n;
        for _ in 0..n as usize {
            self.substep(h, block);
        }
        if let (Some(rng), Some(nz)) = (self.rng.as_mut(), self.params.noise) {
            for k in 0..3 {
                self.noise_accel[k] = rng.gaussian() * nz.accel_sd_m_s2;
                self.noise_gyro[k] = rng.gaussian() * nz.gyro_sd_rad_s;
            }
        }
        if let (Some(rng), Some(nz)) = (self.sonar_rng.as_mut(), self.params.noise) {
            self.range_z = rng.gaussian();
            self.range_dropout = rng.unit() < nz.sonar.dropout_probability;
        }
    }

    fn imu(&self) -> ImuTruth {
        let st = &self.st;
        let body = rotation(st.roll_rad, st.phi_rad, st.psi_rad);
        let f_body = mat_t_vec(&body, self.specific_force_pipe());
        let l = &self.local;
        let pipe_rate = l.curvature * st.v_m_s;
        let w_pipe = mat_t_vec(&body, l.axis.map(|a| a * pipe_rate));
        // The body's own rates relative to the pipe from the z-y-x angle rates
        // (R = Rz(ψ) Ry(φ) Rx(roll)): at large tilts ψ̇ is not a body-z rate alone, and a
        // filter integrating the gyro must end where the angles say.
        let (sr, cr) = st.roll_rad.sin_cos();
        let (sp, cp) = st.phi_rad.sin_cos();
        let (dr, dp, dy) = (st.roll_rate_rad_s, st.phi_rate_rad_s, st.psi_rate_rad_s);
        let w_body = [
            w_pipe[0] + dr - sp * dy,
            w_pipe[1] + cr * dp + sr * cp * dy,
            w_pipe[2] - sr * dp + cr * cp * dy,
        ];
        let f = mat_vec(&self.robot_to_sensor, f_body);
        let w = mat_vec(&self.robot_to_sensor, w_body);
        ImuTruth {
            specific_force_m_s2: [0, 1, 2].map(|k| f[k] + self.accel_bias[k] + self.noise_accel[k]),
            rate_rad_s: [0, 1, 2].map(|k| w[k] + self.gyro_bias[k] + self.noise_gyro[k]),
            temperature_c: self.params.temperature_c,
        }
    }

    fn range_ahead_m(&self) -> Option<f64> {
        let r = self.range_truth_m()?;
        let Some(nz) = self.params.noise else {
            return Some(r);
        };
        if self.range_dropout {
            return None;
        }
        Some((r + self.range_z * nz.sonar.sd_m(r)).clamp(0.0, self.params.range_max_m))
    }

    fn wheel_angles_rad(&self) -> [f64; 3] {
        self.st.wheel_angle_rad
    }

    fn wheel_speeds_rad_s(&self) -> [f64; 3] {
        self.st.wheel_speed_rad_s
    }

    fn battery_v(&self) -> f64 {
        self.st.battery_v
    }

    fn motor_currents_a(&self) -> [f64; 3] {
        self.motors.map(|m| m.current_a())
    }

    fn arc_length_m(&self) -> f64 {
        self.st.s_m
    }

    fn speed_m_s(&self) -> f64 {
        self.st.v_m_s
    }

    /// `line_head_kpa − ρ·g·Δh / 1000`, Δh the true route's rise from its start to the
    /// robot (linear between the table's metres).
    fn line_pressure_kpa(&self) -> f64 {
        self.params.line_head_kpa
            - self.params.water_density_kg_m3 * STANDARD_GRAVITY * self.elevation_at(self.st.s_m)
                / 1000.0
    }

    fn as_any(&self) -> &dyn Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive3(v: [f64; 3]) -> [WheelDrive; 3] {
        v.map(|v| WheelDrive {
            mode: MotorMode::Drive,
            duty: v / 12.0,
            voltage_v: v,
        })
    }

    fn run(p: &mut PhysicalPlant, seconds: f64, d: &[WheelDrive; 3]) {
        for _ in 0..(seconds / 0.001).round() as usize {
            p.step(0.001, d);
        }
    }

    fn mean_current(p: &PhysicalPlant) -> f64 {
        p.motor_currents_a().iter().sum::<f64>() / 3.0
    }

    #[test]
    fn equal_voltages_drive_straight_without_rotation() {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
        run(&mut p, 3.0, &drive3([12.0; 3]));
        let s = p.state();
        // 12 V less the L298N's 2 V: no-load 10 V / (k_e n) × R = 0.54 m/s, less the rolling
        // resistance and the slip.
        assert!(s.v_m_s > 0.45 && s.v_m_s < 0.545, "{}", s.v_m_s);
        assert!(s.phi_rad.abs() < 1e-9 && s.psi_rad.abs() < 1e-9, "{s:?}");
        assert!(p.imu().rate_rad_s.iter().all(|w| w.abs() < 1e-9));
        assert!((p.imu().specific_force_m_s2[2] - STANDARD_GRAVITY).abs() < 1e-6);
        // Wheel angle follows travel (small slip).
        let travelled = s.wheel_angle_rad[0] * 0.05;
        assert!((travelled - s.s_m).abs() / s.s_m < 0.05);
    }

    #[test]
    fn a_voltage_differential_rotates_with_the_right_sign() {
        // More on wheel 3 (+z) than on wheel 2 (−z): φ grows (A.4).
        let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
        run(&mut p, 0.1, &drive3([6.0, 4.0, 8.0]));
        assert!(p.state().phi_rate_rad_s > 0.0, "{:?}", p.state());
        assert!(p.imu().rate_rad_s[1] > 0.0);
        // More on wheel 1 (+y) than on 2 and 3: ψ falls (A.5).
        let mut q = PhysicalPlant::new(PhysicalPlantParams::default());
        run(&mut q, 0.1, &drive3([8.0, 6.0, 6.0]));
        assert!(q.state().psi_rate_rad_s < 0.0, "{:?}", q.state());
        assert!(q.state().phi_rate_rad_s.abs() < 1e-9);
    }

    #[test]
    fn a_blocked_robot_stops_and_its_current_rises() {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
        run(&mut p, 2.0, &drive3([6.0; 3]));
        let free = mean_current(&p);
        p.block_ahead(0.1);
        assert!((p.range_ahead_m().unwrap() - 0.1).abs() < 1e-9);
        run(&mut p, 2.0, &drive3([6.0; 3]));
        let s = p.state();
        assert!(s.v_m_s.abs() < 1e-6, "{}", s.v_m_s);
        let stalled = mean_current(&p);
        assert!(stalled > 3.0 * free, "{stalled} vs {free}");
        // 6 V: the motor's stall torque is below the traction limit: the wheels stall.
        assert!(s.wheel_speed_rad_s.iter().all(|w| w.abs() < 0.02), "{s:?}");
        assert_eq!(s.slipping, [false; 3]);
        let angle = s.wheel_angle_rad;
        // 12 V: beyond the traction limit the wheels spin and slip; the current is what the
        // traction limit lets the motor deliver.
        run(&mut p, 1.0, &drive3([12.0; 3]));
        let s = p.state();
        assert_eq!(s.slipping, [true; 3]);
        assert!(s.v_m_s.abs() < 1e-6 && s.wheel_angle_rad[0] > angle[0] + 1.0);
        let par = p.params();
        let limit = par.arms.traction_limit_n(14.0 * INCH_M);
        let i_slip = limit * par.arms.wheel_radius_m / par.motor.wheel_torque_per_a();
        let i = mean_current(&p);
        assert!((i - i_slip).abs() / i_slip < 0.1, "{i} vs {i_slip}");
    }

    #[test]
    fn uphill_needs_more_current_and_flow_slows_the_robot() {
        let cur = |incl: f64, flow: f64| {
            let mut p = PhysicalPlant::new(PhysicalPlantParams::straight(
                100.0,
                14.0 * INCH_M,
                incl,
                flow,
            ));
            run(&mut p, 3.0, &drive3([10.0; 3]));
            (mean_current(&p), p.state().v_m_s)
        };
        let (flat_i, flat_v) = cur(0.0, 0.0);
        let (hill_i, hill_v) = cur(15.0, 0.0);
        assert!(
            hill_i > flat_i + 0.05 && hill_v < flat_v,
            "{hill_i} {flat_i}"
        );
        let (_, against_v) = cur(0.0, -0.7);
        assert!(against_v < flat_v - 0.02, "{against_v} vs {flat_v}");
    }

    #[test]
    fn reaches_the_papers_operating_point_in_the_worst_case() {
        // 20 in, 0.7 m/s against the robot, 12 V on the motors: the robot settles where the
        // motors' force balances drag and rolling; near 0.5 m/s and 0.47 A.
        let mut params = PhysicalPlantParams::straight(100.0, 0.508, 0.0, -0.7);
        params.motor.bridge_drop_v = 0.0;
        let mut p = PhysicalPlant::new(params);
        run(&mut p, 4.0, &drive3([12.0; 3]));
        let s = p.state();
        assert!((s.v_m_s - 0.5).abs() < 0.075, "{}", s.v_m_s);
        let i = mean_current(&p);
        assert!((i - 0.47).abs() / 0.47 < 0.15, "{i}");
        assert!(p.battery_v() < 12.6 && s.soc < 1.0);
    }

    #[test]
    fn a_left_bend_turns_the_imu_and_yaws_the_body() {
        let route = RouteMap::from_toml_str(
            "name = \"bend\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\n\
             length_m = 0.5\n[[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\n\
             turn = \"left\"\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n",
            "bend",
        )
        .unwrap();
        let mut p = PhysicalPlant::new(PhysicalPlantParams::from_config(&Config::default(), route));
        let mut s_in_bend = None;
        for _ in 0..3000 {
            p.step(0.001, &drive3([8.0; 3]));
            if p.state().s_m > 0.7 {
                s_in_bend = Some(p.imu());
                break;
            }
        }
        let imu = s_in_bend.expect("reached the bend");
        let kv = p.state().v_m_s / (1.5 * 14.0 * INCH_M);
        let rate_z = imu.rate_rad_s[2] - p.state().psi_rate_rad_s;
        assert!((rate_z - kv).abs() < 0.05 * kv + 1e-3, "{rate_z} vs {kv}");
        // Centripetal acceleration toward +y (left).
        assert!(imu.specific_force_m_s2[1] > 0.0);
        // Equal voltages: wheel 1 (+y, inside the turn) has the shorter path and overdrives
        // (it pushes, the outer ones brake), so the body yaws toward the outside (ψ < 0)
        // until steered: what phase 3 has to correct.
        let st = p.state();
        assert!(st.psi_rad < -1e-3, "{st:?}");
        assert!(st.traction_n[0] > 0.0 && st.traction_n[1] < st.traction_n[0]);
    }

    #[test]
    fn seeded_noise_is_deterministic() {
        let params = PhysicalPlantParams {
            noise: Some(PlantNoise::bmi160(9)),
            ..PhysicalPlantParams::default()
        };
        let mut a = PhysicalPlant::new(params.clone());
        let mut b = PhysicalPlant::new(params);
        a.block_ahead(1.0);
        b.block_ahead(1.0);
        for _ in 0..50 {
            a.step(0.001, &drive3([5.0; 3]));
            b.step(0.001, &drive3([5.0; 3]));
            assert_eq!(a.range_ahead_m(), b.range_ahead_m());
        }
        assert_eq!(a.imu(), b.imu());
    }

    fn bend_route() -> RouteMap {
        RouteMap::from_toml_str(
            "name = \"bend\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\n\
             length_m = 3.0\n[[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\n\
             turn = \"left\"\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n\
             [[segment]]\nkind = \"tee\"\nentry = \"run\"\nexit = \"branch-right\"\n\
             [[segment]]\nkind = \"straight\"\nlength_m = 3.0\n[end]\ncap_after_m = 0.0\n",
            "bend",
        )
        .unwrap()
    }

    #[test]
    fn the_true_network_is_the_map_perturbed_and_maps_back() {
        let params = PhysicalPlantParams {
            perturbation: Some(MapPerturbation::new(3)),
            ..PhysicalPlantParams::from_config(&Config::default(), bend_route())
        };
        let p = PhysicalPlant::new(params.clone());
        assert_eq!(
            p.true_route(),
            PhysicalPlant::new(params.clone()).true_route()
        );
        assert_ne!(p.true_route(), p.map_route());
        let truth = p.true_configuration_starts_m();
        let map: Vec<f64> = p
            .map_route()
            .configurations()
            .map(|c| c.start_m())
            .collect();
        assert_eq!(truth.len(), map.len());
        for (t, m) in truth.iter().zip(&map) {
            assert!((p.map_arc_length_of_true_m(*t) - m).abs() < 1e-9);
            assert!((p.true_arc_length_of_map_m(*m) - t).abs() < 1e-9);
        }
        assert!(truth.windows(2).all(|w| w[0] < w[1]));
        // The plant's dynamics run on the truth: the diameter and the bend are where the true
        // network has them; ideal() restores the map.
        let ideal = PhysicalPlant::new(params.ideal());
        assert_eq!(ideal.true_route(), ideal.map_route());
        assert_eq!(ideal.map_arc_length_m(), 0.0);
    }

    #[test]
    fn the_cone_sees_the_bend_wall_before_the_centreline() {
        let route = bend_route();
        let cone = PhysicalPlant::new(PhysicalPlantParams::from_config(
            &Config::default(),
            route.clone(),
        ));
        let mut params = PhysicalPlantParams::from_config(&Config::default(), route.clone());
        params.sonar_half_angle_deg = 0.0;
        let ray = PhysicalPlant::new(params);
        let (c, r) = (cone.range_truth_m().unwrap(), ray.range_truth_m().unwrap());
        assert!(c < r - 0.05, "{c} vs {r}");
        assert!((r - route.wall_ahead_within(0.0, 4.0).unwrap()).abs() < 1e-12);
        assert_eq!(cone.range_ahead_m(), Some(c));
    }

    #[test]
    fn a_teleport_moves_the_truth_and_nothing_the_robot_integrates() {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::from_config(
            &Config::default(),
            bend_route(),
        ));
        run(&mut p, 1.0, &drive3([6.0; 3]));
        p.set_attitude(0.01, -0.02);
        let before = *p.state();
        let range_before = p.range_truth_m();
        // From the first straight into the second, 0.5 m before the tee: position and geometry
        // change, what the robot integrates does not.
        let to = p.true_route().configuration(1).unwrap().start_m() - 0.5;
        p.teleport_to_s(to);
        let after = *p.state();
        assert_eq!(after.s_m, to);
        assert_eq!(after.wheel_angle_rad, before.wheel_angle_rad);
        assert_eq!(after.wheel_speed_rad_s, before.wheel_speed_rad_s);
        assert_eq!(after.v_m_s, before.v_m_s);
        assert_eq!(
            (after.phi_rad, after.psi_rad, after.roll_rad),
            (before.phi_rad, before.psi_rad, before.roll_rad)
        );
        assert_eq!(after.soc, before.soc);
        assert_ne!(p.range_truth_m(), range_before);
        // Backwards too, clamped to the route; a non-finite target is ignored.
        p.teleport_to_s(-3.0);
        assert_eq!(p.state().s_m, 0.0);
        p.teleport_to_s(f64::NAN);
        assert_eq!(p.state().s_m, 0.0);
        p.teleport_to_s(1e6);
        assert_eq!(p.state().s_m, p.true_route().total_length_m());
        // It keeps running from there.
        run(&mut p, 0.1, &drive3([6.0; 3]));
        assert!(p.state().s_m.is_finite());
    }

    #[test]
    fn steps_are_seen_once_inside_the_cone() {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
        p.obstacle_ahead(0.5, 0.02);
        // D/2 − s tan 7.5° = 0.178 − 0.066 > 0.02: below the cone.
        assert_eq!(p.range_truth_m(), None);
        let mut q = PhysicalPlant::new(PhysicalPlantParams::default());
        q.obstacle_ahead(1.3, 0.02);
        assert!((q.range_truth_m().unwrap() - 1.3).abs() < 1e-9);
        q.obstacle_ahead(0.4, 0.16);
        assert!((q.range_truth_m().unwrap() - 0.4).abs() < 1e-9);
    }

    #[test]
    fn a_low_step_is_climbed_and_a_high_one_stalls_the_robot() {
        let climb = |height: f64, volts: f64| {
            let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
            run(&mut p, 1.0, &drive3([volts; 3]));
            let free = mean_current(&p);
            p.obstacle_ahead(0.2, height);
            let face = p.state().s_m + 0.2;
            run(&mut p, 3.0, &drive3([volts; 3]));
            (p.state().s_m - face, mean_current(&p) / free, *p.state())
        };
        let (past, _, st) = climb(0.003, 12.0);
        assert!(past > 0.5 && st.v_m_s > 0.3, "{past} {st:?}");
        let (past, ratio, st) = climb(0.015, 12.0);
        // It rides partly up the edge on its momentum, then stops there.
        let edge = Obstacle {
            at_m: 0.0,
            height_m: 0.015,
        }
        .climb_length_m(0.05);
        assert!(past < edge && st.v_m_s.abs() < 1e-6, "{past} {st:?}");
        assert!(ratio > 3.0, "{ratio}");
        // 15 mm needs tan θ = 0.79 > μ = 0.6: the wheels slip at their traction limit.
        assert_eq!(st.slipping, [true; 3]);
        // A weak push stalls against the low step too.
        let (past, ratio, st) = climb(0.003, 4.0);
        assert!(
            past < 0.017 && st.v_m_s.abs() < 1e-6 && ratio > 2.0,
            "{past} {ratio} {st:?}"
        );
        // 4 V: the motors' stall torque is below the traction limit: the wheels stall.
        assert_eq!(st.slipping, [false; 3]);
        assert!(
            st.wheel_speed_rad_s.iter().all(|w| w.abs() < 0.05),
            "{st:?}"
        );
    }

    fn sonar_only(dropout: f64, sd_m: f64) -> PhysicalPlantParams {
        let mut n = PlantNoise::none(11);
        n.sonar = SonarNoise {
            range_sd_m: sd_m,
            range_sd_fraction: 0.0,
            dropout_probability: dropout,
        };
        PhysicalPlantParams {
            noise: Some(n),
            ..PhysicalPlantParams::straight(1.0, 14.0 * INCH_M, 0.0, 0.0)
        }
    }

    #[test]
    fn dropouts_match_their_probability_and_noise_its_sigma() {
        let mut p = PhysicalPlant::new(sonar_only(0.1, 0.0));
        p.block_ahead(0.8);
        let coast = [WheelDrive::COAST; 3];
        let n = 20_000;
        let mut dropped = 0;
        for _ in 0..n {
            p.step(0.001, &coast);
            match p.range_ahead_m() {
                None => dropped += 1,
                Some(r) => assert!((r - 0.8).abs() < 1e-9),
            }
        }
        let rate = f64::from(dropped) / f64::from(n);
        assert!((rate - 0.1).abs() < 0.01, "{rate}");

        let mut q = PhysicalPlant::new(sonar_only(0.0, 0.01));
        q.block_ahead(0.8);
        let (mut sum, mut sq) = (0.0, 0.0);
        for _ in 0..n {
            q.step(0.001, &coast);
            let e = q.range_ahead_m().unwrap() - 0.8;
            sum += e;
            sq += e * e;
        }
        let mean = sum / f64::from(n);
        let sd = (sq / f64::from(n) - mean * mean).sqrt();
        assert!(mean.abs() < 5e-4 && (sd - 0.01).abs() < 5e-4, "{mean} {sd}");
        // The default: 3 mm + 0.3 % of range.
        assert!((SonarNoise::default().sd_m(2.0) - 0.009).abs() < 1e-12);
    }

    #[test]
    fn imu_bias_is_constant_per_seed() {
        let make = |seed| {
            let mut n = PlantNoise::bmi160(seed);
            n.accel_sd_m_s2 = 0.0;
            n.gyro_sd_rad_s = 0.0;
            PhysicalPlant::new(PhysicalPlantParams {
                noise: Some(n),
                ..PhysicalPlantParams::default()
            })
        };
        let mut a = make(5);
        let (ab, gb) = a.imu_bias();
        assert_eq!(make(5).imu_bias(), (ab, gb));
        assert_ne!(make(6).imu_bias(), (ab, gb));
        assert!(
            ab.iter()
                .all(|b| b.abs() < 5.0 * 0.02 * STANDARD_GRAVITY && *b != 0.0)
        );
        assert!(
            gb.iter()
                .all(|b| b.abs() < 5.0 * 0.5f64.to_radians() && *b != 0.0)
        );
        let first = a.imu();
        run(&mut a, 0.5, &[WheelDrive::COAST; 3]);
        assert_eq!(a.imu(), first);
        assert_eq!(a.imu_bias(), (ab, gb));
        for (w, b) in first.rate_rad_s.iter().zip(gb) {
            assert!((w - b).abs() < 1e-12);
        }
        assert!((first.specific_force_m_s2[2] - STANDARD_GRAVITY - ab[2]).abs() < 1e-9);
    }

    #[test]
    fn the_electronics_draw_drains_the_battery_faster() {
        let soc = |electronics_w: f64| {
            let mut params = PhysicalPlantParams::default();
            params.battery.electronics_w = electronics_w;
            let mut p = PhysicalPlant::new(params);
            run(&mut p, 2.0, &drive3([10.0; 3]));
            (p.state().soc, p.state().battery_current_a)
        };
        assert!(Config::default().battery.electronics_w > 0.0);
        let (with, i_with) = soc(Config::default().battery.electronics_w);
        let (without, i_without) = soc(0.0);
        assert!(with < without, "{with} vs {without}");
        let expected = Config::default().battery.electronics_w / 12.0;
        assert!((i_with - i_without - expected).abs() / expected < 0.15);
    }

    #[test]
    fn the_papers_table_4_deviations_can_be_set_and_hold_at_rest() {
        let deg = f64::to_radians;
        // Table 4's initial deviations (φ₀, ψ₀) in the 14-in pipe: within the default limit.
        assert!(PhysicalPlantParams::default().max_tilt_rad > deg(46.0));
        for (phi0, psi0) in [(-46.0, -37.0), (22.0, 46.0)] {
            let mut p = PhysicalPlant::new(PhysicalPlantParams {
                initial_attitude_rad: [deg(phi0), deg(psi0)],
                ..PhysicalPlantParams::default()
            });
            let st = *p.state();
            assert_eq!((st.phi_rad, st.psi_rad), (deg(phi0), deg(psi0)));
            assert_eq!((st.phi_rate_rad_s, st.psi_rate_rad_s), (0.0, 0.0));
            // The IMU sees the tilt: specific force (Rz(ψ) Ry(φ))ᵀ (0, 0, g) = (−g sin φ, 0,
            // g cos φ) (a yaw about the pipe's z leaves gravity alone).
            let f = p.imu().specific_force_m_s2;
            let g = STANDARD_GRAVITY;
            let (sp, cp) = st.phi_rad.sin_cos();
            let expected = [-g * sp, 0.0, g * cp];
            for (a, b) in f.iter().zip(expected) {
                assert!((a - b).abs() < 1e-9, "{f:?} vs {expected:?}");
            }
            // Equal zero drives (the bridges short the motors): the robot stays put; only the
            // arm springs' weak tilt stiffness lets the attitude relax, against the braked
            // wheels, by about 1°/s.
            run(&mut p, 3.0, &drive3([0.0; 3]));
            let st = *p.state();
            assert!(st.s_m.abs() < 1e-3 && st.v_m_s.abs() < 1e-3, "{st:?}");
            for (now, start) in [(st.phi_rad, phi0), (st.psi_rad, psi0)] {
                let now = now.to_degrees();
                assert!(now.is_finite() && now * start > 0.0, "{st:?}");
                assert!(
                    now.abs() <= start.abs() && now.abs() > start.abs() - 5.0,
                    "{st:?}"
                );
            }
            // Equal drives move it, tilted as it is, without blowing up.
            run(&mut p, 2.0, &drive3([6.0; 3]));
            let st = *p.state();
            assert!(st.v_m_s > 0.2 && st.s_m > 0.4, "{st:?}");
            assert!(st.phi_rad.abs() < deg(46.0) && st.psi_rad.abs() < deg(46.0));
        }
    }

    #[test]
    fn set_attitude_clamps_to_the_limit_and_zeroes_the_rates() {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
        run(&mut p, 0.2, &drive3([6.0, 4.0, 8.0]));
        assert!(p.state().phi_rate_rad_s != 0.0);
        let (s, v) = (p.state().s_m, p.state().v_m_s);
        p.set_attitude(0.3, -0.2);
        let st = *p.state();
        assert_eq!((st.phi_rad, st.psi_rad), (0.3, -0.2));
        assert_eq!((st.phi_rate_rad_s, st.psi_rate_rad_s), (0.0, 0.0));
        assert_eq!((st.s_m, st.v_m_s), (s, v));
        let max = p.params().max_tilt_rad;
        p.set_attitude(2.0, -2.0);
        assert_eq!((p.state().phi_rad, p.state().psi_rad), (max, -max));
        p.set_attitude(f64::NAN, f64::INFINITY);
        assert_eq!((p.state().phi_rad, p.state().psi_rad), (0.0, 0.0));
        let q = PhysicalPlant::new(PhysicalPlantParams {
            initial_attitude_rad: [-3.0, 3.0],
            ..PhysicalPlantParams::default()
        });
        assert_eq!((q.state().phi_rad, q.state().psi_rad), (-max, max));
    }

    #[test]
    fn an_upward_bend_pitches_the_imu_and_leaves_gravity_along_x() {
        // The paper's fig. 12 bend: R = 18 in in a 12-in pipe, turned upward, then vertical.
        let (d, r) = (12.0 * INCH_M, 18.0 * INCH_M);
        let mut p = PhysicalPlant::new(PhysicalPlantParams::bend(d, r, 90.0, "up", 0.5, 2.0));
        let (bend_start, bend_end) = (0.5, 0.5 + r * FRAC_PI_2);
        let g = STANDARD_GRAVITY;
        let mut in_bend = 0;
        let mut lowest_v = f64::INFINITY;
        while p.state().s_m < bend_end + 0.25 {
            p.step(0.001, &drive3([6.0; 3]));
            let st = *p.state();
            let imu = p.imu();
            assert!(
                st.s_m.is_finite() && st.v_m_s.is_finite() && st.phi_rad.is_finite(),
                "{st:?}"
            );
            assert!(
                imu.specific_force_m_s2
                    .iter()
                    .chain(&imu.rate_rad_s)
                    .all(|x| x.is_finite())
            );
            assert!(st.time_s < 40.0, "stuck at {st:?}");
            if st.time_s > 0.5 {
                lowest_v = lowest_v.min(st.v_m_s);
            }
            if st.s_m > bend_start + 0.02 && st.s_m < bend_end - 0.02 {
                in_bend += 1;
                // REP-103: a positive rotation about +y takes x toward −z (nose down), so
                // turning up is a negative rate about y: the pipe frame turns at −κv (the
                // route's `rotation_axis` for "up" is −y), and the body adds its own φ̇
                // relative to that frame.
                let pipe_rate_y = imu.rate_rad_s[1] - st.phi_rate_rad_s;
                let kv = st.v_m_s / r;
                assert!(
                    (pipe_rate_y + kv).abs() < 0.01 * kv + 1e-6,
                    "{pipe_rate_y} vs −{kv}"
                );
                assert!(imu.rate_rad_s[0].abs() < 1e-3 * kv + 1e-9);
                // Equal voltages: wheel 3 (+z, inside) has the shorter path and overdrives,
                // so the body pitches toward the outside (φ > 0, nose down relative to the
                // pipe): the lag phase 3 steers against.
                assert!(st.phi_rad > -1e-6, "{st:?}");
            }
        }
        assert!(in_bend > 1000, "{in_bend} steps in the bend");
        // It never stopped, not at the bend's ends either; climbing slows it down.
        assert!(lowest_v > 0.01, "{lowest_v}");
        let st = *p.state();
        assert!(st.phi_rad > 0.5, "the body lags the bend: {st:?}");
        // Vertical now: gravity's reaction along the pipe's +x, seen by the tilted body as
        // (g cos φ, 0, g sin φ).
        let f = p.imu().specific_force_m_s2;
        let (sp, cp) = st.phi_rad.sin_cos();
        assert!(
            (cp * f[0] + sp * f[2] - g).abs() < 0.01 * g,
            "{f:?} at φ {}",
            st.phi_rad
        );
        assert!((-sp * f[0] + cp * f[2]).abs() < 0.01 * g, "{f:?}");
        assert!(f[1].abs() < 0.01 * g, "{f:?}");
        // Once the body is aligned with the pipe (what the stabiliser does), it points up:
        // +g on x. It keeps climbing.
        p.set_attitude(0.0, 0.0);
        let f = p.imu().specific_force_m_s2;
        assert!(
            (f[0] - g).abs() < 0.01 * g && f[2].abs() < 0.01 * g,
            "{f:?}"
        );
        let s = st.s_m;
        run(&mut p, 2.0, &drive3([6.0; 3]));
        let st = *p.state();
        assert!(st.s_m > s + 0.1 && st.v_m_s > 0.05, "{st:?}");
        let f = p.imu().specific_force_m_s2;
        let (sp, cp) = st.phi_rad.sin_cos();
        assert!((cp * f[0] + sp * f[2] - g).abs() < 0.01 * g, "{f:?}");
    }

    #[test]
    fn a_downward_bend_pitches_the_other_way() {
        let (d, r) = (12.0 * INCH_M, 18.0 * INCH_M);
        let mut p = PhysicalPlant::new(PhysicalPlantParams::bend(d, r, 90.0, "down", 0.5, 2.0));
        let bend_end = 0.5 + r * FRAC_PI_2;
        let mut checked = false;
        while p.state().s_m < bend_end + 0.25 {
            p.step(0.001, &drive3([6.0; 3]));
            let st = *p.state();
            assert!(st.time_s < 20.0, "stuck at {st:?}");
            if !checked && st.s_m > 0.8 {
                let rate = p.imu().rate_rad_s[1] - st.phi_rate_rad_s;
                let kv = st.v_m_s / r;
                assert!((rate - kv).abs() < 0.01 * kv, "{rate} vs {kv}");
                assert!(st.phi_rad < 0.0, "{st:?}");
                checked = true;
            }
        }
        assert!(checked);
        p.set_attitude(0.0, 0.0);
        let f = p.imu().specific_force_m_s2;
        assert!(
            (f[0] + STANDARD_GRAVITY).abs() < 0.01 * STANDARD_GRAVITY,
            "{f:?}"
        );
    }

    #[test]
    fn the_bend_helper_builds_straight_bend_straight() {
        for (turn, roll, incl) in [
            ("left", 0.0, 0.0),
            ("right", 180.0, 0.0),
            ("up", 90.0, 45.0),
            ("down", -90.0, -45.0),
        ] {
            let params = PhysicalPlantParams::bend(0.3048, 0.4572, 45.0, turn, 1.0, 2.0);
            let route = &params.route;
            let segs = route.segments();
            assert_eq!(segs.len(), 3, "{turn}");
            let SegmentKind::Bend(b) = &segs[1].kind else {
                panic!("{turn}: not a bend");
            };
            assert_eq!(
                (b.angle_deg, b.radius_m, b.turn.roll_deg()),
                (45.0, 0.4572, roll)
            );
            let total = route.total_length_m();
            assert!((total - 3.0 - 0.4572 * 45f64.to_radians()).abs() < 1e-9);
            assert_eq!(route.diameter_at(0.5), Some(0.3048));
            assert_eq!(route.inclination_at(0.5), Some(0.0));
            assert_eq!(route.inclination_at(total - 0.1), Some(incl));
            assert_eq!(
                params.max_tilt_rad,
                PhysicalPlantParams::default().max_tilt_rad
            );
        }
    }

    #[test]
    #[should_panic(expected = "is not one of \"left\", \"right\", \"up\", \"down\"")]
    fn the_bend_helper_rejects_an_unknown_turn() {
        let _ = PhysicalPlantParams::bend(0.3048, 0.4572, 90.0, "sideways", 1.0, 1.0);
    }

    #[test]
    #[should_panic(expected = "exceeds 90°")]
    fn the_bend_helper_rejects_a_vertical_bend_beyond_90_degrees() {
        let _ = PhysicalPlantParams::bend(0.3048, 0.4572, 120.0, "up", 1.0, 1.0);
    }

    #[test]
    #[should_panic(expected = "PhysicalPlantParams::bend: invalid route")]
    fn the_bend_helper_rejects_a_radius_below_half_the_diameter() {
        let _ = PhysicalPlantParams::bend(0.3048, 0.1, 90.0, "left", 1.0, 1.0);
    }

    /// The line pressure falls by ρ·g·Δh as the pipe rises: on a 5° uphill straight, 50 m in
    /// is 4.36 m higher, 42.7 kPa less than the 300 kPa head at the start; a level pipe keeps
    /// the head, and a plant of another head starts there.
    #[test]
    fn line_pressure_follows_the_elevation_along_the_route() {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::straight(100.0, 0.3048, 5.0, 0.0));
        assert!((p.line_pressure_kpa() - 300.0).abs() < 1e-9);
        p.teleport_to_s(50.0);
        let dh = 50.0 * 5f64.to_radians().sin();
        assert!((p.elevation_at(50.0) - dh).abs() < 1e-9);
        let want = 300.0 - 999.5 * STANDARD_GRAVITY * dh / 1000.0;
        assert!(
            (p.line_pressure_kpa() - want).abs() < 1e-6,
            "{}",
            p.line_pressure_kpa()
        );
        assert!((p.line_pressure_kpa() - 257.3).abs() < 0.1);
        // Halfway between the table's metres, linear.
        assert!((p.elevation_at(50.5) - 50.5 * 5f64.to_radians().sin()).abs() < 1e-9);
        let mut level = PhysicalPlant::new(PhysicalPlantParams {
            line_head_kpa: 450.0,
            ..PhysicalPlantParams::straight(100.0, 0.3048, 0.0, 0.0)
        });
        level.teleport_to_s(80.0);
        assert_eq!(level.line_pressure_kpa(), 450.0);
        assert_eq!(level.elevation_at(f64::NAN), 0.0);
    }
}
