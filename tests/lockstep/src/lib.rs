//! `pipebot-lockstep`: the onboard control chain closed around the physical plant in lockstep.
//!
//! What runs is the robot's own code — the Mahony filter ([`pipebot_attitude`]), the motion
//! controller ([`pipebot_controller`]) and the motor driver's encoder speed estimator — fed
//! with what the MCU would report: BMI160 readings quantised to the configured range's LSB at
//! the IMU rate, encoder counts quantised to the x4 resolution with the time of their last
//! edge, the battery voltage. The controller's voltages become PWM duties the way the motor
//! driver converts them (`duty = V / (V_battery − drop)`) and reach the plant one plant step
//! later plus the plant's own actuation delay.
//!
//! The plant is not the controller's design model: motor electrical and gear lag, traction
//! limits and slip, arm springs, inertia error, actuation delay and sensor noise are the
//! plant's ([`pipebot_plant::PhysicalPlant`]). Time is simulated (deterministic, as fast as
//! the host goes): tests judge rates and settling from the simulated clock.

pub mod campaign;
pub mod guard;
pub mod mission;
pub mod probes;
pub mod worlds;

pub use guard::{Guard, SafetyEvent};
pub use mission::{
    DwellRecord, Fault, Kidnap, KidnapRecord, MeasurementRecord, MissionOptions, MissionSim,
    MissionSummary, StopSummary, map_truth_m,
};
pub use probes::{ProbeOptions, SimProbes};

use nalgebra::{UnitQuaternion, Vector3};
use pipebot_attitude::{MahonyConfig, MahonyFilter, WheelGeometry};
use pipebot_config::Config;
use pipebot_controller::{ControlInputs, ControlOutput, Controller, ControllerParams, StartPipe};
use pipebot_motor::EdgeSpeedEstimator;
use pipebot_msgs::{
    Attitude, IMU_FLAG_FROZEN, ImuSample, MotorMode, NavCommand, Phase, PhaseCode, WheelState,
};
use pipebot_plant::{Lockstep, PhysicalPlant, PhysicalPlantParams, PlantState};
use pipebot_vmcu::{Plant, WheelDrive};
use pipebot_wire::MotorMode as WireMode;

/// Plant step, s (the MCU's 1 kHz loop).
pub const PLANT_STEP_S: f64 = 0.001;

/// One control step as the tests see it.
#[derive(Debug, Clone, Copy)]
pub struct Record {
    /// Simulated time, s.
    pub t_s: f64,
    /// The plant's true state after the step's inputs were taken.
    pub truth: PlantState,
    /// The attitude estimate the step ran on.
    pub attitude: Attitude,
    /// The controller's output.
    pub output: ControlOutput,
}

/// Sensor faults injected between the plant and the robot's code (what a broken part
/// reports), for the watchdog's fault-injection tests.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SensorFaults {
    /// The IMU repeats its last reading (a hung BMI160 behind a working bus).
    pub imu_frozen: bool,
    /// An encoder reports no edges (a broken wire): its count stays where it was.
    pub encoder_dead: [bool; 3],
}

/// Identical IMU readings in a row after which the sample is flagged frozen (the BMI160
/// driver's `frozen_bursts` default).
pub const FROZEN_SAMPLES: u32 = 20;

/// The chain and the plant.
pub struct ClosedLoop {
    ls: Lockstep<PhysicalPlant>,
    /// The attitude filter (the robot's, fed quantised IMU samples).
    pub filter: MahonyFilter,
    /// The motion controller under test.
    pub controller: Controller,
    /// The command the navigator would publish.
    pub nav: NavCommand,
    estimators: [EdgeSpeedEstimator; 3],
    counts: [i64; 3],
    last_edge_us: [u32; 3],
    rad_per_count: f64,
    accel_lsb: f64,
    gyro_lsb: f64,
    plant_steps_per_control: u64,
    drive: [WheelDrive; 3],
    bridge_drop_v: f64,
    max_duty: f64,
    imu_seq: u64,
    /// The motor driver's safety gate: while false the wheels are braked whatever the
    /// controller asks (a disarming watchdog).
    pub armed: bool,
    /// Control steps in which a drive output reached the plant while disarmed (must stay 0:
    /// the fault suites assert it, from the plant's side of the gate).
    pub drive_while_disarmed: u64,
    /// Injected sensor faults.
    pub faults: SensorFaults,
    last_raw: Option<ImuSample>,
    same_imu: u32,
    imu: ImuSample,
    wheels: WheelState,
    dead_counts: [i64; 3],
    motor_model: pipebot_motor::MotorModel,
    gear_ratio: f64,
    /// Counts the encoders had before the last [`ClosedLoop::restart_mcu`]: the motor driver
    /// keeps its counts going across an MCU reset, so the reported counts do not jump.
    count_offset: [i64; 3],
}

impl ClosedLoop {
    /// The chain of `config` (its `[control]`, `[attitude]`, `[imu]`, `[robot]`, `[motor]`)
    /// around a plant of `params`. The controller starts at the plant's starting diameter.
    ///
    /// # Panics
    /// When the controller's gains cannot be designed for the configuration (a test setup
    /// error), or the IMU rate is not a whole number of plant steps.
    pub fn new(config: &Config, params: PhysicalPlantParams) -> Self {
        let d0 = params
            .route
            .diameter_at(params.start_m)
            .unwrap_or_else(|| StartPipe::of(None).diameter_m);
        let cp = ControllerParams::from_config(config, d0);
        Self::with_controller(config, params, cp)
    }

    /// As [`ClosedLoop::new`] with explicit controller parameters.
    ///
    /// # Panics
    /// As [`ClosedLoop::new`].
    pub fn with_controller(
        config: &Config,
        params: PhysicalPlantParams,
        controller: ControllerParams,
    ) -> Self {
        let odr = f64::from(config.imu.odr_hz);
        let per = (1.0 / odr / PLANT_STEP_S).round() as u64;
        assert!(
            per >= 1 && ((per as f64) * PLANT_STEP_S - 1.0 / odr).abs() < 1e-9,
            "the IMU rate must be a whole number of 1 ms plant steps"
        );
        assert!(
            (config.control.rate_hz - odr).abs() < 1e-9,
            "the lockstep chain runs the controller on every IMU sample: control.rate_hz must \
             equal imu.odr_hz"
        );
        let d0 = controller.default_diameter_m;
        let controller = Controller::new(controller, &config.robot).expect("controller gains");
        let nav = NavCommand {
            config_index: u32::MAX,
            hold_arc_length_m: f64::NAN,
            ..NavCommand::default()
        };
        let counts_per_rev = f64::from(config.robot.encoder_ppr) * 4.0 * config.robot.gear_ratio;
        let mut filter = MahonyFilter::new(MahonyConfig::from_config(config));
        // As the daemon's driver thread: the wheels at the start pipe's wall.
        filter.set_wheel_geometry(Some(WheelGeometry {
            contact_radius_m: 0.5 * d0,
            wheel_radius_m: config.robot.wheel_radius_m,
            angles_rad: pipebot_controller::steering::WHEEL_ANGLES_RAD,
        }));
        Self {
            ls: Lockstep::new(PhysicalPlant::new(params), PLANT_STEP_S),
            filter,
            controller,
            nav,
            estimators: [EdgeSpeedEstimator::new(100_000); 3],
            counts: [0; 3],
            last_edge_us: [0; 3],
            rad_per_count: std::f64::consts::TAU / counts_per_rev,
            accel_lsb: f64::from(config.imu.accel_range_g) * 9.806_65 / 32768.0,
            gyro_lsb: f64::from(config.imu.gyro_range_dps).to_radians() / 32768.0,
            plant_steps_per_control: per,
            drive: [brake(); 3],
            bridge_drop_v: config.motor.bridge_drop_v,
            max_duty: config.motor.max_duty,
            imu_seq: 0,
            armed: true,
            drive_while_disarmed: 0,
            faults: SensorFaults::default(),
            last_raw: None,
            same_imu: 0,
            imu: ImuSample::default(),
            wheels: WheelState::default(),
            dead_counts: [0; 3],
            motor_model: pipebot_motor::MotorModel::from_config(&config.motor),
            gear_ratio: config.robot.gear_ratio,
            count_offset: [0; 3],
        }
    }

    /// The virtual MCU restarted with the robot put back at its insertion point: `plant` (a
    /// fresh one at A) replaces the plant, as a new `pipebot sim` does for a daemon that runs
    /// on. What the daemon's side sees of it is reproduced: the encoder counts go on from
    /// where they were (the motor driver adds its counts across an MCU reset) with their edge
    /// history forgotten, and the attitude filter re-aligns (the IMU stream stopped for
    /// longer than `realign_gap_s`), its yaw starting again from 0. Everything else — the
    /// controller, the filter's pipe frame and bias — is kept, as the daemon keeps it.
    pub fn restart_mcu(&mut self, plant: PhysicalPlant) {
        *self.ls.plant_mut() = plant;
        let a = self.ls.plant().wheel_angles_rad();
        #[allow(clippy::needless_range_loop)] // k walks four arrays of the same wheels
        for k in 0..3 {
            self.count_offset[k] = self.counts[k] - (a[k] / self.rad_per_count).floor() as i64;
            self.estimators[k].reset();
            self.last_edge_us[k] = 0;
        }
        self.drive = [brake(); 3];
        self.last_raw = None;
        self.same_imu = 0;
        self.filter.realign();
    }

    /// The plant.
    pub fn plant(&self) -> &PhysicalPlant {
        self.ls.plant()
    }

    /// The plant, mutable (faults, obstacles, initial deviations).
    pub fn plant_mut(&mut self) -> &mut PhysicalPlant {
        self.ls.plant_mut()
    }

    /// Wheel angles as the encoders report them (counts × resolution), rad.
    pub fn encoder_angles_rad(&self) -> [f64; 3] {
        std::array::from_fn(|k| self.reported_count(k) as f64 * self.rad_per_count)
    }

    /// The count encoder `k` reports (a dead one: where it died).
    fn reported_count(&self, k: usize) -> i64 {
        if self.faults.encoder_dead[k] {
            self.dead_counts[k]
        } else {
            self.counts[k]
        }
    }

    /// The IMU sample of the last control step, as the BMI160 driver would publish it.
    pub fn imu_sample(&self) -> &ImuSample {
        &self.imu
    }

    /// The wheel report of the last control step, as the motor driver would publish it
    /// (currents estimated by the watchdog from the motor model: not measured).
    pub fn wheel_state(&self) -> &WheelState {
        &self.wheels
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.ls.time_s()
    }

    /// Sets the phase and the common fields of the navigator's command.
    pub fn command(&mut self, phase: Phase, speed_m_s: f64) {
        self.nav.phase = PhaseCode::from(phase);
        self.nav.speed_m_s = speed_m_s;
    }

    /// Runs braked until the attitude filter has aligned and reports a valid estimate (at most
    /// `max_s` seconds); returns whether it did.
    pub fn align(&mut self, max_s: f64) -> bool {
        let saved = self.nav.phase;
        self.nav.phase = PhaseCode::from(Phase::Idle);
        let end = self.time_s() + max_s;
        while self.time_s() < end {
            self.control_step();
            if self.filter.is_valid() {
                break;
            }
        }
        self.nav.phase = saved;
        self.filter.is_valid()
    }

    /// As [`ClosedLoop::align`] with the robot held at the deviation (φ, ψ) from the pipe,
    /// rad, the way an initial deviation is given by hand before the controller is released
    /// (paper table 4): without the hold the arm springs ease the body back during the
    /// alignment and the filter would take that motion for gyro bias.
    pub fn align_held(&mut self, max_s: f64, phi_rad: f64, psi_rad: f64) -> bool {
        let saved = self.nav.phase;
        self.nav.phase = PhaseCode::from(Phase::Idle);
        let end = self.time_s() + max_s;
        while self.time_s() < end {
            self.ls.plant_mut().set_attitude(phi_rad, psi_rad);
            self.control_step();
            if self.filter.is_valid() {
                break;
            }
        }
        self.ls.plant_mut().set_attitude(phi_rad, psi_rad);
        self.nav.phase = saved;
        self.filter.is_valid()
    }

    /// Runs for `seconds` of simulated time, calling `observe` after each control step.
    pub fn run(&mut self, seconds: f64, mut observe: impl FnMut(&Record)) {
        let end = self.time_s() + seconds - 0.5 * PLANT_STEP_S;
        while self.time_s() < end {
            let r = self.control_step();
            observe(&r);
        }
    }

    fn t_us(&self) -> u32 {
        (self.time_s() * 1e6).round() as u64 as u32
    }

    /// One control period: read the sensors, run the filter and the controller, hold the drive
    /// over the period's plant steps (updating the encoders' edge times on each).
    pub fn control_step(&mut self) -> Record {
        let t_ns = (self.time_s() * 1e9).round() as u64;
        let imu = self.ls.plant().imu();
        let mut s = ImuSample::default();
        s.header.stamp_ns = t_ns;
        s.header.seq = self.imu_seq;
        self.imu_seq += 1;
        for k in 0..3 {
            s.accel_m_s2[k] = ((imu.specific_force_m_s2[k] / self.accel_lsb)
                .round()
                .clamp(-32768.0, 32767.0)
                * self.accel_lsb) as f32;
            s.gyro_rad_s[k] = ((imu.rate_rad_s[k] / self.gyro_lsb)
                .round()
                .clamp(-32768.0, 32767.0)
                * self.gyro_lsb) as f32;
        }
        s.temperature_c = imu.temperature_c as f32;
        if self.faults.imu_frozen
            && let Some(last) = self.last_raw
        {
            s.accel_m_s2 = last.accel_m_s2;
            s.gyro_rad_s = last.gyro_rad_s;
            s.temperature_c = last.temperature_c;
        }
        let same = self
            .last_raw
            .is_some_and(|l| l.accel_m_s2 == s.accel_m_s2 && l.gyro_rad_s == s.gyro_rad_s);
        self.same_imu = if same { self.same_imu + 1 } else { 0 };
        if self.same_imu >= FROZEN_SAMPLES {
            s.flags |= IMU_FLAG_FROZEN;
        }
        self.last_raw = Some(s);
        self.imu = s;
        let att = self.filter.update(&s);

        let report_us = self.t_us();
        let mut speed = [0.0; 3];
        let mut angle = [0.0; 3];
        for k in 0..3 {
            if !self.faults.encoder_dead[k] {
                self.dead_counts[k] = self.counts[k];
            }
            let count = self.reported_count(k);
            let edge = if self.faults.encoder_dead[k] {
                0
            } else {
                self.last_edge_us[k]
            };
            let cps = self.estimators[k].update(count, edge, report_us);
            speed[k] = cps * self.rad_per_count;
            angle[k] = count as f64 * self.rad_per_count;
        }
        // As the driver does with each wheel report (see pipebot_node): the next IMU sample's
        // rest detector knows whether the wheels turn.
        self.filter.note_wheel_speeds(t_ns, speed);
        self.filter.note_wheel_angles(t_ns, angle);
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            att.q_wxyz[0],
            att.q_wxyz[1],
            att.q_wxyz[2],
            att.q_wxyz[3],
        ));
        let bias = self.filter.gyro_bias();
        let rate = Vector3::new(
            f64::from(s.gyro_rad_s[0]),
            f64::from(s.gyro_rad_s[1]),
            f64::from(s.gyro_rad_s[2]),
        ) - bias;
        let battery = self.ls.plant().battery_v();
        let inputs = ControlInputs {
            stamp_ns: t_ns,
            attitude: q,
            attitude_valid: att.valid != 0,
            body_rate_rad_s: rate,
            wheel_speed_rad_s: speed,
            wheel_angle_rad: angle,
            battery_v: battery,
        };
        let out = self.controller.step(&self.nav, &inputs);
        let truth = *self.ls.plant().state();
        let mut w = WheelState {
            speed_rad_s: speed.map(|x| x as f32),
            angle_rad: angle,
            counts: std::array::from_fn(|k| self.reported_count(k) as i32),
            applied_v: out.command.volts,
            modes: out.command.modes,
            battery_v: battery as f32,
            gated: u8::from(!self.armed),
            ..WheelState::default()
        };
        w.header.stamp_ns = t_ns;
        // The motor driver's current estimate from the motor model (no sense pins).
        for (k, (current, &w_k)) in w.current_a.iter_mut().zip(&speed).enumerate() {
            let v = if self.armed && w.modes[k].get() == Some(MotorMode::Drive) {
                f64::from(w.applied_v[k])
            } else {
                0.0
            };
            *current = self.motor_model.current_a(v, w_k * self.gear_ratio) as f32;
        }
        self.wheels = w;

        // The motor driver's conversion to duty, the MCU applying it.
        let supply = (battery - self.bridge_drop_v).max(1.0);
        for k in 0..3 {
            let mode = out.command.modes[k].get().unwrap_or(MotorMode::Brake);
            let mode = if self.armed { mode } else { MotorMode::Brake };
            self.drive[k] = match mode {
                MotorMode::Drive => {
                    let duty = (f64::from(out.command.volts[k]) / supply)
                        .clamp(-self.max_duty, self.max_duty);
                    WheelDrive {
                        mode: WireMode::Drive,
                        duty,
                        voltage_v: duty * battery,
                    }
                }
                _ => brake(),
            };
        }
        // What the plant's MCU applies, judged on its side of the gate.
        if !self.armed && self.drive.iter().any(|d| d.mode == WireMode::Drive) {
            self.drive_while_disarmed += 1;
        }
        for _ in 0..self.plant_steps_per_control {
            let before = self.ls.plant().wheel_angles_rad();
            let t0 = self.time_s();
            self.ls.step(&self.drive);
            let a = self.ls.plant().wheel_angles_rad();
            for k in 0..3 {
                let c = (a[k] / self.rad_per_count).floor() as i64 + self.count_offset[k];
                if c != self.counts[k] {
                    // The last edge crossed inside this step, interpolated like a capture
                    // timer would time it.
                    let edge = if c > self.counts[k] { c } else { c + 1 };
                    let at = (edge - self.count_offset[k]) as f64 * self.rad_per_count;
                    let span = a[k] - before[k];
                    let f = if span.abs() > 1e-15 {
                        ((at - before[k]) / span).clamp(0.0, 1.0)
                    } else {
                        1.0
                    };
                    let t = t0 + f * PLANT_STEP_S;
                    self.counts[k] = c;
                    self.last_edge_us[k] = ((t * 1e6).round() as u64 as u32).max(1);
                }
            }
        }
        Record {
            t_s: t_ns as f64 * 1e-9,
            truth,
            attitude: att,
            output: out,
        }
    }
}

fn brake() -> WheelDrive {
    WheelDrive {
        mode: WireMode::Brake,
        duty: 1.0,
        voltage_v: 0.0,
    }
}
