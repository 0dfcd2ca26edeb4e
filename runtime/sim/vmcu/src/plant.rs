//! [`SimplePlant`], a straight level pipe with a wall ahead: the virtual MCU's own plant, for
//! tests of the link and the drivers that need no dynamics. The trait it implements lives in
//! `pipebot-plant-api`, so that the physical plant (`pipebot-plant`) drops in without
//! depending on the virtual MCU.

use std::any::Any;

pub use pipebot_plant_api::{ImuTruth, Plant, STANDARD_GRAVITY, WheelDrive};

use pipebot_config::Config;
use pipebot_wire::MotorMode;

use pipebot_core::SplitMix64;

/// What happens when the simple plant's robot reaches the wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WallContact {
    /// The wheels stall: forward wheel speeds are forced to 0 while pressing on the wall.
    #[default]
    Stall,
    /// The wheels keep turning and slip: encoders count, the robot does not move.
    Slip,
}

/// White noise on the simple plant's IMU truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuNoise {
    /// Seed of the noise generator.
    pub seed: u64,
    /// Standard deviation of each specific-force axis, m/s² (BMI160: about 0.018 at 100 Hz
    /// bandwidth).
    pub accel_sd_m_s2: f64,
    /// Standard deviation of each rate axis, rad/s (BMI160: about 0.0012 at 100 Hz
    /// bandwidth).
    pub gyro_sd_rad_s: f64,
}

impl ImuNoise {
    /// The BMI160's datasheet noise densities (180 µg/√Hz, 0.007 °/s/√Hz) over 100 Hz.
    pub fn bmi160(seed: u64) -> Self {
        Self {
            seed,
            accel_sd_m_s2: 180e-6 * STANDARD_GRAVITY * 10.0,
            gyro_sd_rad_s: 0.007f64.to_radians() * 10.0,
        }
    }
}

/// Parameters of [`SimplePlant`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimplePlantParams {
    /// Distance from the robot to the wall ahead at start, m; `None` = open pipe.
    pub wall_distance_m: Option<f64>,
    /// Time constant of a driven wheel's speed following its voltage, s (also a full brake's).
    pub wheel_time_constant_s: f64,
    /// Time constant of a coasting wheel's speed decay, s (friction only).
    pub coast_time_constant_s: f64,
    /// Steady-state wheel speed per volt, rad/s per V.
    pub wheel_speed_per_volt: f64,
    /// Motor winding resistance, Ω (for the currents).
    pub motor_resistance_ohm: f64,
    /// Battery open-circuit voltage, V.
    pub battery_v: f64,
    /// Battery internal resistance, Ω (sag = this × Σ|I|).
    pub battery_internal_ohm: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Sensor mounting as roll, pitch, yaw, degrees, applied z-y-x to bring sensor axes into
    /// robot axes (as `ImuConfig::mounting_rpy_deg`).
    pub mounting_rpy_deg: [f64; 3],
    /// IMU die temperature, °C.
    pub temperature_c: f64,
    /// Optional white noise on the IMU truth (default off).
    pub imu_noise: Option<ImuNoise>,
    /// Behaviour at the wall.
    pub wall_contact: WallContact,
}

impl SimplePlantParams {
    /// The simple plant of a daemon configuration (`[sim]`, `[robot]`, `[imu]`, `[sonar]`).
    pub fn from_config(config: &Config) -> Self {
        let wall = config.sim.wall_distance_m;
        Self {
            wall_distance_m: (wall.is_finite() && wall > 0.0).then_some(wall),
            wheel_time_constant_s: config.sim.wheel_time_constant_s,
            coast_time_constant_s: 1.0,
            wheel_speed_per_volt: config.sim.wheel_speed_per_volt,
            motor_resistance_ohm: 3.0,
            battery_v: config.sim.battery_v,
            battery_internal_ohm: 0.0,
            wheel_radius_m: config.robot.wheel_radius_m,
            mounting_rpy_deg: config.imu.mounting_rpy_deg,
            temperature_c: config.sonar.temperature_c,
            imu_noise: None,
            wall_contact: WallContact::Stall,
        }
    }
}

impl Default for SimplePlantParams {
    fn default() -> Self {
        Self::from_config(&Config::default())
    }
}

/// A robot on a straight, level pipe, driving toward a wall.
///
/// Each wheel's speed follows its drive through a first-order lag: toward
/// `wheel_speed_per_volt × V` with `wheel_time_constant_s` when driven, toward 0 at a rate
/// blending the brake and coast time constants by the brake duty when braked, and toward 0 with
/// `coast_time_constant_s` when coasting. The robot moves at the mean wheel speed × wheel
/// radius; at the wall it stops (see [`WallContact`]). The IMU sees gravity (+9.80665 m/s² on
/// the robot's z, upright), the longitudinal acceleration on x, no rotation, all rotated into
/// the sensor frame by the mounting; optional white noise.
#[derive(Debug, Clone)]
pub struct SimplePlant {
    params: SimplePlantParams,
    /// Robot frame → sensor frame rotation (transpose of the mounting).
    robot_to_sensor: [[f64; 3]; 3],
    wheel_speed: [f64; 3],
    wheel_angle: [f64; 3],
    position_m: f64,
    velocity_m_s: f64,
    accel_m_s2: f64,
    wall_at_m: Option<f64>,
    currents_a: [f64; 3],
    rng: Option<SplitMix64>,
    noise_accel: [f64; 3],
    noise_gyro: [f64; 3],
}

impl SimplePlant {
    /// A plant at rest at position 0.
    pub fn new(params: SimplePlantParams) -> Self {
        let [r, p, y] = params.mounting_rpy_deg.map(f64::to_radians);
        let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
        // Sensor → robot: Rz(y)·Ry(p)·Rx(r).
        let s2r = [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ];
        let mut robot_to_sensor = [[0.0; 3]; 3];
        for (i, row) in robot_to_sensor.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = s2r[j][i];
            }
        }
        Self {
            wall_at_m: params.wall_distance_m,
            rng: params.imu_noise.map(|n| SplitMix64::new(n.seed)),
            params,
            robot_to_sensor,
            wheel_speed: [0.0; 3],
            wheel_angle: [0.0; 3],
            position_m: 0.0,
            velocity_m_s: 0.0,
            accel_m_s2: 0.0,
            currents_a: [0.0; 3],
            noise_accel: [0.0; 3],
            noise_gyro: [0.0; 3],
        }
    }

    /// A plant from a daemon configuration, boxed for [`VirtualMcu::spawn`](crate::VirtualMcu::spawn).
    pub fn boxed_from_config(config: &Config) -> Box<dyn Plant> {
        Box::new(Self::new(SimplePlantParams::from_config(config)))
    }

    /// The parameters.
    pub fn params(&self) -> &SimplePlantParams {
        &self.params
    }

    /// Position along the pipe from the start, m.
    pub fn position_m(&self) -> f64 {
        self.position_m
    }

    /// Speed along the pipe, m/s.
    pub fn velocity_m_s(&self) -> f64 {
        self.velocity_m_s
    }

    /// Longitudinal acceleration over the last step, m/s².
    pub fn accel_m_s2(&self) -> f64 {
        self.accel_m_s2
    }

    /// Wheel speeds, rad/s.
    pub fn wheel_speeds(&self) -> [f64; 3] {
        self.wheel_speed
    }

    /// Position of the wall along the pipe, m (`None` = open pipe).
    pub fn wall_position_m(&self) -> Option<f64> {
        self.wall_at_m
    }

    /// Moves the wall to `distance_m` ahead of the robot's present position (`None` removes it).
    pub fn set_wall_distance_m(&mut self, distance_m: Option<f64>) {
        self.wall_at_m = distance_m.map(|d| self.position_m + d);
    }

    fn wheel_step(&self, omega: f64, drive: &WheelDrive, dt: f64) -> f64 {
        let p = &self.params;
        let tau = p.wheel_time_constant_s.max(1e-6);
        let tau_coast = p.coast_time_constant_s.max(1e-6);
        match drive.mode {
            MotorMode::Drive => {
                let target = p.wheel_speed_per_volt * drive.voltage_v;
                target + (omega - target) * (-dt / tau).exp()
            }
            MotorMode::Brake => {
                let d = drive.duty.abs().min(1.0);
                let rate = d / tau + (1.0 - d) / tau_coast;
                omega * (-dt * rate).exp()
            }
            MotorMode::Coast => omega * (-dt / tau_coast).exp(),
        }
    }
}

impl Plant for SimplePlant {
    fn step(&mut self, dt_s: f64, drive: &[WheelDrive; 3]) {
        if dt_s <= 0.0 {
            return;
        }
        let kv = self.params.wheel_speed_per_volt.max(1e-9);
        let r_m = self.params.motor_resistance_ohm.max(1e-6);
        for (i, d) in drive.iter().enumerate() {
            let before = self.wheel_speed[i];
            let mut after = self.wheel_step(before, d, dt_s);
            let at_wall = self.wall_at_m.is_some_and(|w| self.position_m >= w);
            if at_wall && self.params.wall_contact == WallContact::Stall && after > 0.0 {
                after = 0.0;
            }
            self.wheel_angle[i] += 0.5 * (before + after) * dt_s;
            self.wheel_speed[i] = after;
            let back_emf = after / kv;
            self.currents_a[i] = match d.mode {
                MotorMode::Drive => (d.voltage_v - back_emf) / r_m,
                MotorMode::Brake => -back_emf / r_m * d.duty.abs().min(1.0),
                MotorMode::Coast => 0.0,
            };
        }
        let v_before = self.velocity_m_s;
        let mut v = self.wheel_speed.iter().sum::<f64>() / 3.0 * self.params.wheel_radius_m;
        let mut x = self.position_m + 0.5 * (v_before + v) * dt_s;
        if let Some(w) = self.wall_at_m
            && x >= w
        {
            x = w;
            v = v.min(0.0);
        }
        self.position_m = x;
        self.velocity_m_s = v;
        self.accel_m_s2 = (v - v_before) / dt_s;
        if let (Some(rng), Some(n)) = (self.rng.as_mut(), self.params.imu_noise) {
            for k in 0..3 {
                self.noise_accel[k] = rng.gaussian() * n.accel_sd_m_s2;
                self.noise_gyro[k] = rng.gaussian() * n.gyro_sd_rad_s;
            }
        }
    }

    fn imu(&self) -> ImuTruth {
        let f_robot = [self.accel_m_s2, 0.0, STANDARD_GRAVITY];
        let mut f = [0.0; 3];
        for (i, out) in f.iter_mut().enumerate() {
            *out = (0..3)
                .map(|j| self.robot_to_sensor[i][j] * f_robot[j])
                .sum::<f64>()
                + self.noise_accel[i];
        }
        ImuTruth {
            specific_force_m_s2: f,
            rate_rad_s: self.noise_gyro,
            temperature_c: self.params.temperature_c,
        }
    }

    fn range_ahead_m(&self) -> Option<f64> {
        self.wall_at_m.map(|w| (w - self.position_m).max(0.0))
    }

    fn wheel_angles_rad(&self) -> [f64; 3] {
        self.wheel_angle
    }

    fn wheel_speeds_rad_s(&self) -> [f64; 3] {
        self.wheel_speed
    }

    fn battery_v(&self) -> f64 {
        let load: f64 = self.currents_a.iter().map(|i| i.abs()).sum();
        self.params.battery_v - self.params.battery_internal_ohm * load
    }

    fn motor_currents_a(&self) -> [f64; 3] {
        self.currents_a
    }

    fn arc_length_m(&self) -> f64 {
        self.position_m
    }

    fn speed_m_s(&self) -> f64 {
        self.velocity_m_s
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

    fn drive(v: f64) -> [WheelDrive; 3] {
        [WheelDrive {
            mode: MotorMode::Drive,
            duty: v / 12.0,
            voltage_v: v,
        }; 3]
    }

    fn run(p: &mut SimplePlant, seconds: f64, d: &[WheelDrive; 3]) {
        let n = (seconds / 0.001).round() as usize;
        for _ in 0..n {
            p.step(0.001, d);
        }
    }

    #[test]
    fn first_order_lag_and_travel() {
        let mut p = SimplePlant::new(SimplePlantParams {
            wall_distance_m: None,
            ..SimplePlantParams::default()
        });
        // One time constant: 63 % of the steady state (6 V × 1 rad/s/V).
        run(&mut p, 0.05, &drive(6.0));
        let w = p.wheel_speeds()[0];
        assert!((w - 6.0 * (1.0 - (-1.0f64).exp())).abs() < 0.01, "{w}");
        run(&mut p, 1.0, &drive(6.0));
        assert!((p.wheel_speeds()[0] - 6.0).abs() < 1e-3);
        assert!((p.velocity_m_s() - 0.3).abs() < 1e-3);
        let x0 = p.position_m();
        run(&mut p, 1.0, &drive(6.0));
        assert!((p.position_m() - x0 - 0.3).abs() < 1e-3);
        // Wheel angle integrates speed.
        assert!(p.wheel_angles_rad()[1] > 6.0 * 1.9);
        // Brake stops within a few time constants; coast takes much longer.
        let mut q = p.clone();
        run(&mut p, 0.25, &[WheelDrive::BRAKE; 3]);
        run(&mut q, 0.25, &[WheelDrive::COAST; 3]);
        assert!(p.wheel_speeds()[0] < 0.1, "{:?}", p.wheel_speeds());
        assert!(q.wheel_speeds()[0] > 4.0, "{:?}", q.wheel_speeds());
    }

    #[test]
    fn stops_at_the_wall_and_reports_range() {
        let mut p = SimplePlant::new(SimplePlantParams {
            wall_distance_m: Some(0.2),
            ..SimplePlantParams::default()
        });
        assert_eq!(p.range_ahead_m(), Some(0.2));
        run(&mut p, 3.0, &drive(12.0));
        assert_eq!(p.range_ahead_m(), Some(0.0));
        assert_eq!(p.position_m(), 0.2);
        assert_eq!(p.wheel_speeds(), [0.0; 3], "stalled");
        p.set_wall_distance_m(Some(5.0));
        assert!((p.range_ahead_m().unwrap() - 5.0).abs() < 1e-12);
    }

    #[test]
    fn imu_sees_gravity_and_acceleration_in_the_sensor_frame() {
        let mut p = SimplePlant::new(SimplePlantParams {
            wall_distance_m: None,
            ..SimplePlantParams::default()
        });
        let at_rest = p.imu();
        assert_eq!(at_rest.specific_force_m_s2, [0.0, 0.0, STANDARD_GRAVITY]);
        p.step(0.001, &drive(12.0));
        assert!(p.imu().specific_force_m_s2[0] > 0.0);
        // Sensor yawed by 90°: the robot's x is the sensor's −y.
        let mut q = SimplePlant::new(SimplePlantParams {
            wall_distance_m: None,
            mounting_rpy_deg: [0.0, 0.0, 90.0],
            ..SimplePlantParams::default()
        });
        q.step(0.001, &drive(12.0));
        let f = q.imu().specific_force_m_s2;
        assert!(f[0].abs() < 1e-9 && f[1] < 0.0, "{f:?}");
        assert!((f[2] - STANDARD_GRAVITY).abs() < 1e-9);
        // Upside down (roll 180°): gravity on −z.
        let r = SimplePlant::new(SimplePlantParams {
            mounting_rpy_deg: [180.0, 0.0, 0.0],
            ..SimplePlantParams::default()
        });
        assert!((r.imu().specific_force_m_s2[2] + STANDARD_GRAVITY).abs() < 1e-9);
    }

    #[test]
    fn noise_is_seeded() {
        let params = SimplePlantParams {
            imu_noise: Some(ImuNoise::bmi160(3)),
            ..SimplePlantParams::default()
        };
        let mut a = SimplePlant::new(params.clone());
        let mut b = SimplePlant::new(params);
        a.step(0.001, &[WheelDrive::BRAKE; 3]);
        b.step(0.001, &[WheelDrive::BRAKE; 3]);
        assert_eq!(a.imu(), b.imu());
        assert_ne!(a.imu().rate_rad_s, [0.0; 3]);
    }
}
