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
//! Left and right turns (bends and tee branches) are plan bends: the frame turns about the
//! vertical, `(sin α, 0, cos α)` in the pipe frame, and pitches with the interpolated
//! inclination, so that the gyro and gravity describe one frame on a slope too.
//! The attitude can start deviated (`initial_attitude_rad`) or be set at run time
//! ([`PhysicalPlant::set_attitude`]); the arms ignore the tilt (contact radius D/2, normal
//! force and moment arms as untilted). Obstacles that block the robot (`blocks_at_m`) and the
//! route's end cap stop the body; the wheels then stall or slip, and their currents rise.
//! Obstacles with a height (`obstacles`) resist the body by Σ N_i tan θ while the wheels ride
//! up their edge ([`crate::network`]): a weak push stalls against them.
//!
//! Ground truth: the plant travels the TRUE network ([`PhysicalPlant::true_route`]): the map
//! `route` with its straights' lengths perturbed (`perturbation`,
//! [`MapPerturbation`](crate::MapPerturbation)); the robot's map stays `route`. Every arc
//! length of the plant (`start_m`, `blocks_at_m`, `obstacles`, [`Plant::arc_length_m`]) is a
//! true one; [`PhysicalPlant::map_arc_length_m`] says where on the map the robot truly is
//! (what a localizer should report).
//!
//! Sensors: the rangefinder's cone, noise and dropouts ([`crate::sensors`]); the IMU's white
//! noise and a constant bias per seed (quantisation is the vMCU register file's). The battery
//! carries the motors through the bridges' duty plus `battery.electronics_w` (companion computer
//! and MCU) at the terminal voltage.
//!
//! The file holds the state and the plant's face (construction, ground truth, the [`Plant`]
//! trait); the substep's equations are in `dynamics`, the parameters in `params`, the route
//! fixtures tests and tools build worlds from in `fixtures`, and the hooks tests disturb the
//! world with (teleports, attitudes, steps, blocks, slick patches) in `hooks`.

use std::any::Any;
use std::collections::VecDeque;
use std::f64::consts::FRAC_PI_2;

use pipebot_config::Config;
use pipebot_core::SplitMix64;
use pipebot_plant_api::{ImuTruth, Plant, WheelDrive};
use pipebot_route::{INCH_M, RouteMap};

use crate::motor::GearMotor;
use crate::network::corresponding_arc_length_m;
use crate::sensors::{in_line_of_sight, step_in_cone};

mod dynamics;
mod fixtures;
mod hooks;
mod params;
#[cfg(test)]
mod tests;

pub use params::{PhysicalPlantParams, PlantNoise};

/// Angular positions β of wheels 1, 2, 3 about the pipe axis (0 = +y, toward +z), rad.
pub const WHEEL_ANGLES_RAD: [f64; 3] = [0.0, 4.0 * FRAC_PI_2 * 2.0 / 3.0, 4.0 * FRAC_PI_2 / 3.0];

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
    /// Rotation of the pipe frame per metre along the centreline, rad/m (pipe frame): κ
    /// about the bend's axis, plus a plan bend's change of inclination.
    turn_per_m: [f64; 3],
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
                turn_per_m: [0.0; 3],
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

    /// Open-circuit battery voltage at the present charge: V_nom (0.95 + 0.10 SoC), V.
    pub fn open_circuit_v(&self) -> f64 {
        self.params.battery.nominal_v * (0.95 + 0.10 * self.st.soc)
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
        let w_pipe = mat_t_vec(&body, l.turn_per_m.map(|a| a * st.v_m_s));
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
            - self.params.water_density_kg_m3
                * pipebot_plant_api::STANDARD_GRAVITY
                * self.elevation_at(self.st.s_m)
                / 1000.0
    }

    fn as_any(&self) -> &dyn Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}
