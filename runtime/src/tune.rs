//! `pipebot tune gains` and `pipebot tune step`: the controller's gains as the daemon would
//! use them, and a closed-loop step response in lockstep simulation (docs/architecture.md, Control).
//!
//! * [`gains`] / [`GainsReport`]: the discrete LQR gain the controller takes from its
//!   schedule at a diameter, the loop rate, the torque limit, the common mode's PIDs, the
//!   speed reference's slope limit and the steering parameters, all from the configuration.
//! * [`step_response`] / [`StepReport`]: the robot's own chain (Mahony filter, controller,
//!   encoder speed estimator) closed around the physical plant with its mismatch to the design
//!   model on (BMI160 noise and bias, inertia 15 % off, 2 ms actuation delay, motor and gear
//!   lag, arm springs, traction limits), released from a deviation (φ₀, ψ₀) in phase 1 or 2,
//!   judged on the simulated truth.
//!
//! Both report as text or as one JSON object; the command-line wiring is in [`crate::cli`].

use std::fmt::Write as _;

use pipebot_config::{Config, Steering};
use pipebot_controller::{Controller, PidGains};
use pipebot_daemon::exit::Exit;
use pipebot_lockstep::{ClosedLoop, PLANT_STEP_S, Record};
use pipebot_msgs::Phase;
use pipebot_plant::{PhysicalPlantParams, PlantNoise};
use pipebot_route::RouteMap;
use serde_json::{Value, json};

/// The paper's test pipe, 14 in, m: the diameter without a route.
pub const DEFAULT_DIAMETER_M: f64 = 14.0 * 0.0254;

/// Length of the simulated straight, m.
pub const STEP_PIPE_LENGTH_M: f64 = 30.0;

/// Longest simulated run, s.
pub const MAX_DURATION_S: f64 = 120.0;

/// Shortest simulated run, s (the steady state is judged over the last second).
pub const MIN_DURATION_S: f64 = 1.0;

/// A settling time counts only if the quantity then stays in its band this long, s (otherwise
/// the run ended too soon to tell).
pub const SETTLE_HOLD_S: f64 = 0.5;

/// Band of the angle settling time, rad (2°).
pub const ANGLE_BAND_RAD: f64 = 2.0 * std::f64::consts::PI / 180.0;

/// Window of the moving mean the speed is judged on, s (the true speed carries the loop's
/// jitter).
pub const SPEED_MEAN_WINDOW_S: f64 = 0.1;

/// Longest the attitude filter may take to align before the release, s.
const ALIGN_MAX_S: f64 = 3.0;

const DEG: f64 = std::f64::consts::PI / 180.0;
use pipebot_core::STANDARD_GRAVITY;

/// Why a tune command failed: a [`Exit::Usage`] for a bad argument or configuration (exit
/// code 2; the message names the flag or key), a [`Exit::Failure`] when the simulation could
/// not run (exit code 1).
pub type TuneError = Exit;

/// `pipebot tune gains`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct GainsArgs {
    /// Pipe inner diameter, m (default: the route's first segment, else 14 in).
    #[arg(long, allow_negative_numbers = true, value_name = "M")]
    pub diameter: Option<f64>,
    /// One JSON object (keys diameter_m, dt, rate_hz, K_discrete, speed_pid, hold_pid,
    /// max_accel_m_s2, torque_limit_nm, steering).
    #[arg(long)]
    pub json: bool,
}

/// `pipebot tune step`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct StepArgs {
    /// Phase to release the robot in: stabilise (phase 1, holding position) or track (phase 2,
    /// tracking --speed).
    #[arg(long, default_value = "stabilise", value_name = "PHASE")]
    pub phase: String,
    /// Pipe inner diameter, m (default: the route's first segment, else 14 in).
    #[arg(long, allow_negative_numbers = true, value_name = "M")]
    pub diameter: Option<f64>,
    /// Speed to track, m/s (track only; default 0.2).
    #[arg(long, allow_negative_numbers = true, value_name = "M/S")]
    pub speed: Option<f64>,
    /// Initial rotation about y (φ), degrees.
    #[arg(
        long,
        default_value_t = 15.0,
        allow_negative_numbers = true,
        value_name = "DEG"
    )]
    pub phi: f64,
    /// Initial rotation about z (ψ), degrees.
    #[arg(
        long,
        default_value_t = 18.0,
        allow_negative_numbers = true,
        value_name = "DEG"
    )]
    pub psi: f64,
    /// Simulated time after the release, s.
    #[arg(
        long,
        default_value_t = 4.0,
        allow_negative_numbers = true,
        value_name = "S"
    )]
    pub duration: f64,
    /// Seed of the plant's noise and biases.
    #[arg(long, default_value_t = 7, value_name = "N")]
    pub seed: u64,
    /// One JSON object (settle_phi_s, settle_psi_s, settle_speed_s, … ; null where the
    /// quantity never settled).
    #[arg(long)]
    pub json: bool,
}

/// The diameter a tune command uses without `--diameter`: the route's first segment, else
/// 14 in.
pub fn default_diameter(route: Option<&RouteMap>) -> f64 {
    route
        .and_then(|r| r.segments().first().map(|s| s.diameter_m))
        .unwrap_or(DEFAULT_DIAMETER_M)
}

/// Checks `--diameter` against the robot's range (`robot.min_pipe_diameter_m` to
/// `robot.max_pipe_diameter_m`).
pub fn check_diameter(config: &Config, diameter_m: f64) -> Result<(), TuneError> {
    let (lo, hi) = (
        config.robot.min_pipe_diameter_m,
        config.robot.max_pipe_diameter_m,
    );
    if diameter_m.is_finite() && (lo..=hi).contains(&diameter_m) {
        Ok(())
    } else {
        Err(TuneError::Usage(format!(
            "--diameter {diameter_m} is out of range, expected {lo} to {hi} m \
             (robot.min_pipe_diameter_m to robot.max_pipe_diameter_m)"
        )))
    }
}

fn controller(config: &Config, diameter_m: f64) -> Result<Controller, TuneError> {
    Controller::from_config(config, diameter_m)
        .map_err(|e| TuneError::Usage(format!("controller gains: {e}")))
}

fn steering_name(s: Steering) -> &'static str {
    match s {
        Steering::Exact => "exact",
        Steering::Table6 => "table6",
    }
}

/// What `pipebot tune gains` prints: the gains the controller runs with at one diameter.
#[derive(Debug, Clone, PartialEq)]
pub struct GainsReport {
    /// Pipe diameter, m.
    pub diameter_m: f64,
    /// Loop period, s.
    pub dt: f64,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// The discrete LQR gain in use, `τ = −K_d x`; rows = wheels 1–3, columns = φ, φ̇, ψ, ψ̇
    /// (N·m per rad, per rad/s).
    pub k_discrete: [[f64; 4]; 3],
    /// Largest differential wheel torque the stabiliser asks, N·m.
    pub torque_limit_nm: f64,
    /// Largest motor voltage commanded, V.
    pub max_voltage_v: f64,
    /// Phase-2/3 speed PID (V per m/s, V per m, V per m/s², s).
    pub speed_pid: PidGains,
    /// Phase-1 position hold PID (V per m, V per m·s, V per m/s, s).
    pub hold_pid: PidGains,
    /// Slope limit of the speed reference, m/s².
    pub max_accel_m_s2: f64,
    /// Phase-3 wheel-speed rule (`exact` or `table6`).
    pub steering_rule: &'static str,
    /// Phase-3 differential wheel-speed feedback, N·m per rad/s.
    pub steer_gain_nm_s: f64,
    /// Phase 3 completes within this of the target, °.
    pub steer_tolerance_deg: f64,
    /// Phase 3 reports no progress after this long without advance, s.
    pub steer_no_progress_s: f64,
}

/// The gains the controller of `config` uses in a pipe of `diameter_m` (checked against the
/// robot's range): `Controller::from_config(config, diameter_m).gain()` and its parameters.
pub fn gains(config: &Config, diameter_m: f64) -> Result<GainsReport, TuneError> {
    check_diameter(config, diameter_m)?;
    let c = controller(config, diameter_m)?;
    let k = c.gain();
    let p = c.params();
    let mut k_discrete = [[0.0; 4]; 3];
    for (i, row) in k_discrete.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = k[(i, j)];
        }
    }
    Ok(GainsReport {
        diameter_m,
        dt: p.dt_s,
        rate_hz: 1.0 / p.dt_s,
        k_discrete,
        torque_limit_nm: p.torque_limit_nm,
        max_voltage_v: p.max_voltage_v,
        speed_pid: p.speed,
        hold_pid: p.hold,
        max_accel_m_s2: p.max_accel_m_s2,
        steering_rule: steering_name(config.control.steering),
        steer_gain_nm_s: p.steer_speed_gain_nm_s,
        // The configured figure (the controller keeps it in radians).
        steer_tolerance_deg: config.control.steer_tolerance_deg,
        steer_no_progress_s: p.steer_no_progress_s,
    })
}

fn pid_json(g: &PidGains) -> Value {
    json!({
        "kp": g.kp,
        "ki": g.ki,
        "kd": g.kd,
        "derivative_tau_s": g.derivative_tau_s,
    })
}

impl GainsReport {
    /// One object: `diameter_m`, `dt`, `rate_hz`, `K_discrete` (rows wheels 1–3, columns φ,
    /// φ̇, ψ, ψ̇), `speed_pid` and `hold_pid` ({kp, ki, kd, derivative_tau_s}),
    /// `max_accel_m_s2`, `torque_limit_nm`, `max_voltage_v`, `steering` ({rule, gain_nm_s,
    /// tolerance_deg, no_progress_s}).
    pub fn to_json_value(&self) -> Value {
        json!({
            "diameter_m": self.diameter_m,
            "dt": self.dt,
            "rate_hz": self.rate_hz,
            "K_discrete": self.k_discrete,
            "speed_pid": pid_json(&self.speed_pid),
            "hold_pid": pid_json(&self.hold_pid),
            "max_accel_m_s2": self.max_accel_m_s2,
            "torque_limit_nm": self.torque_limit_nm,
            "max_voltage_v": self.max_voltage_v,
            "steering": {
                "rule": self.steering_rule,
                "gain_nm_s": self.steer_gain_nm_s,
                "tolerance_deg": self.steer_tolerance_deg,
                "no_progress_s": self.steer_no_progress_s,
            },
        })
    }

    /// [`Self::to_json_value`] as a compact string.
    pub fn to_json(&self) -> String {
        self.to_json_value().to_string()
    }

    /// Human-readable rendering.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "controller gains, pipe diameter {:.4} m ({:.1} in), loop {:.0} Hz (dt {} s)",
            self.diameter_m,
            self.diameter_m / 0.0254,
            self.rate_hz,
            self.dt
        );
        let _ = writeln!(
            out,
            "stabiliser (discrete LQR, differential torques tau = -K_d x, N m per rad and per rad/s):"
        );
        let _ = writeln!(
            out,
            "  {:>8}  {:>10} {:>10} {:>10} {:>10}",
            "K_d", "phi", "phi_dot", "psi", "psi_dot"
        );
        // Entries that are zero up to rounding (wheel 1 does not act on φ) print as 0.
        let scale = self
            .k_discrete
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let clean = |v: f64| if v.abs() <= 1e-12 * scale { 0.0 } else { v };
        for (i, row) in self.k_discrete.iter().enumerate() {
            let row = row.map(clean);
            let _ = writeln!(
                out,
                "  {:>8}  {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
                format!("wheel {}", i + 1),
                row[0],
                row[1],
                row[2],
                row[3]
            );
        }
        let _ = writeln!(
            out,
            "  torque limit {} N m per wheel; voltage limit {} V",
            self.torque_limit_nm, self.max_voltage_v
        );
        let s = &self.speed_pid;
        let _ = writeln!(
            out,
            "speed PID (phases 2, 3; common mode): kp {} V per m/s, ki {} V per m, kd {} V per m/s^2, \
             derivative tau {} s",
            s.kp, s.ki, s.kd, s.derivative_tau_s
        );
        let h = &self.hold_pid;
        let _ = writeln!(
            out,
            "hold PID (phase 1; common mode): kp {} V per m, ki {} V per m s, kd {} V per m/s, \
             derivative tau {} s",
            h.kp, h.ki, h.kd, h.derivative_tau_s
        );
        let _ = writeln!(
            out,
            "speed reference slope limit: {} m/s^2",
            self.max_accel_m_s2
        );
        let _ = writeln!(
            out,
            "steering (phase 3): rule {}, wheel-speed gain {} N m per rad/s, tolerance {} deg, \
             no progress after {} s",
            self.steering_rule,
            self.steer_gain_nm_s,
            self.steer_tolerance_deg,
            self.steer_no_progress_s
        );
        out
    }
}

impl std::fmt::Display for GainsReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.to_text())
    }
}

/// The phase a step response is released in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepPhase {
    /// Phase 1: stabilise and hold position.
    Stabilise,
    /// Phase 2: stabilise and track a speed.
    Track,
}

impl StepPhase {
    /// The word of `--phase`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Stabilise => "stabilise",
            Self::Track => "track",
        }
    }

    fn phase(self) -> Phase {
        match self {
            Self::Stabilise => Phase::Stabilise,
            Self::Track => Phase::Track,
        }
    }
}

/// A checked step-response experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOptions {
    /// Phase released in.
    pub phase: StepPhase,
    /// Pipe diameter, m.
    pub diameter_m: f64,
    /// Speed to track, m/s (track only).
    pub speed_m_s: Option<f64>,
    /// Initial φ, °.
    pub phi_deg: f64,
    /// Initial ψ, °.
    pub psi_deg: f64,
    /// Simulated time after the release, s.
    pub duration_s: f64,
    /// Seed of the plant's noise.
    pub seed: u64,
}

/// Default `--speed` of the track phase, m/s.
pub const DEFAULT_SPEED_M_S: f64 = 0.2;

impl StepOptions {
    /// Checks the arguments against the configuration; `route` gives the default diameter.
    /// Errors name the flag (exit code 2).
    pub fn from_args(
        config: &Config,
        route: Option<&RouteMap>,
        a: &StepArgs,
    ) -> Result<Self, TuneError> {
        let phase = match a.phase.to_ascii_lowercase().as_str() {
            "stabilise" | "stabilize" => StepPhase::Stabilise,
            "track" => StepPhase::Track,
            other => {
                return Err(TuneError::Usage(format!(
                    "--phase {other:?}: unknown phase, expected stabilise or track"
                )));
            }
        };
        let diameter_m = a.diameter.unwrap_or_else(|| default_diameter(route));
        check_diameter(config, diameter_m)?;
        let max_tilt_deg = PhysicalPlantParams::straight(STEP_PIPE_LENGTH_M, diameter_m, 0.0, 0.0)
            .max_tilt_rad
            .to_degrees();
        for (name, v) in [("--phi", a.phi), ("--psi", a.psi)] {
            if !(v.is_finite() && v.abs() <= max_tilt_deg) {
                return Err(TuneError::Usage(format!(
                    "{name} {v} is out of range, expected -{max_tilt_deg:.0} to {max_tilt_deg:.0} \
                     degrees (the pipe wall stops the body there)"
                )));
            }
        }
        if !(a.duration.is_finite() && (MIN_DURATION_S..=MAX_DURATION_S).contains(&a.duration)) {
            return Err(TuneError::Usage(format!(
                "--duration {} is out of range, expected {MIN_DURATION_S} to {MAX_DURATION_S} s",
                a.duration
            )));
        }
        let speed_m_s = match (phase, a.speed) {
            (StepPhase::Stabilise, Some(_)) => {
                return Err(TuneError::Usage(
                    "--speed applies to --phase track only (phase 1 holds position)".into(),
                ));
            }
            (StepPhase::Stabilise, None) => None,
            (StepPhase::Track, v) => {
                let v = v.unwrap_or(DEFAULT_SPEED_M_S);
                if !(v.is_finite() && (0.01..=3.0).contains(&v)) {
                    return Err(TuneError::Usage(format!(
                        "--speed {v} is out of range, expected 0.01 to 3 m/s"
                    )));
                }
                // The straight must not end under the robot.
                let room = STEP_PIPE_LENGTH_M - 2.0;
                if v * a.duration > room {
                    return Err(TuneError::Usage(format!(
                        "--duration {} at --speed {v} runs {:.1} m, beyond the simulated \
                         {STEP_PIPE_LENGTH_M} m straight (at most {room} m)",
                        a.duration,
                        v * a.duration
                    )));
                }
                Some(v)
            }
        };
        let odr = f64::from(config.imu.odr_hz);
        let per = 1.0 / odr / PLANT_STEP_S;
        if (per - per.round()).abs() > 1e-9 || per.round() < 1.0 {
            return Err(TuneError::Usage(format!(
                "imu.odr_hz {odr} Hz: the lockstep simulation needs a whole number of 1 ms plant \
                 steps per IMU sample (e.g. 100 or 200 Hz)"
            )));
        }
        Ok(Self {
            phase,
            diameter_m,
            speed_m_s,
            phi_deg: a.phi,
            psi_deg: a.psi,
            duration_s: a.duration,
            seed: a.seed,
        })
    }
}

/// What `pipebot tune step` prints. Times are from the release, s; `None` where the quantity
/// never settled (or stayed in its band less than [`SETTLE_HOLD_S`] before the run ended).
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    /// The experiment.
    pub options: StepOptions,
    /// Control period of the simulation (the IMU's), s.
    pub dt: f64,
    /// Control steps run after the release.
    pub steps: u64,
    /// |φ| stays below 2° from then on.
    pub settle_phi_s: Option<f64>,
    /// |φ| stays below 5 % of |φ₀| from then on (`None` for φ₀ = 0).
    pub settle_phi_5pct_s: Option<f64>,
    /// Largest φ of the sign opposite to φ₀, ° (`None` for φ₀ = 0).
    pub overshoot_phi_deg: Option<f64>,
    /// φ at the end, °.
    pub final_phi_deg: f64,
    /// |ψ| stays below 2° from then on.
    pub settle_psi_s: Option<f64>,
    /// |ψ| stays below 5 % of |ψ₀| from then on (`None` for ψ₀ = 0).
    pub settle_psi_5pct_s: Option<f64>,
    /// Largest ψ of the sign opposite to ψ₀, ° (`None` for ψ₀ = 0).
    pub overshoot_psi_deg: Option<f64>,
    /// ψ at the end, °.
    pub final_psi_deg: f64,
    /// Track: the speed (0.1 s mean) stays within 2 % of the target from then on.
    pub settle_speed_s: Option<f64>,
    /// Track: the speed (0.1 s mean) stays within 5 % of the target from then on.
    pub settle_speed_5pct_s: Option<f64>,
    /// Track: the largest speed (0.1 s mean) above the target, % of the target.
    pub overshoot_speed_pct: Option<f64>,
    /// Track: mean true speed over the last second minus the target, m/s.
    pub speed_error_m_s: Option<f64>,
    /// Track: [`Self::speed_error_m_s`] in % of the target.
    pub speed_error_pct: Option<f64>,
    /// Largest differential wheel torque the controller asked (status `diff_torque_nm`), N·m.
    pub peak_diff_torque_nm: f64,
    /// Largest |motor voltage| commanded, V.
    pub peak_volts_v: f64,
    /// Steps with a torque or voltage limit active (status `saturated_steps`).
    pub saturated_steps: u32,
}

/// Time from `t0` from which `inside` holds for every later sample, provided it then holds
/// for at least [`SETTLE_HOLD_S`] before the last sample.
fn settle_time(samples: impl IntoIterator<Item = (f64, bool)>, t0: f64, end: f64) -> Option<f64> {
    let mut since: Option<f64> = None;
    for (t, inside) in samples {
        if !inside {
            since = None;
        } else if since.is_none() {
            since = Some(t);
        }
    }
    let s = since?;
    (end - s >= SETTLE_HOLD_S - 1e-9).then(|| (s - t0).max(0.0))
}

/// Yaw of the z-y-x decomposition (as `pipebot_attitude::euler_zyx`), rad.
fn yaw_zyx(w: f64, x: f64, y: f64, z: f64) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// The angle metrics of one channel: (settle 2°, settle 5 %, overshoot °).
fn angle_metrics(
    rec: &[Record],
    t0: f64,
    initial_rad: f64,
    angle: impl Fn(&Record) -> f64,
) -> (Option<f64>, Option<f64>, Option<f64>) {
    let end = rec.last().map_or(t0, |r| r.t_s);
    let settle_2 = settle_time(
        rec.iter().map(|r| (r.t_s, angle(r).abs() < ANGLE_BAND_RAD)),
        t0,
        end,
    );
    if initial_rad == 0.0 {
        return (settle_2, None, None);
    }
    let band = 0.05 * initial_rad.abs();
    let settle_5 = settle_time(rec.iter().map(|r| (r.t_s, angle(r).abs() < band)), t0, end);
    let sign = initial_rad.signum();
    let over = rec
        .iter()
        .map(|r| -sign * angle(r))
        .fold(0.0f64, f64::max)
        .to_degrees();
    (settle_2, settle_5, Some(over))
}

/// Runs the step response: the plant a 30 m level straight of the diameter without flow, its
/// mismatch on (BMI160 noise with the post-calibration accelerometer offset σ 2 mg, inertia
/// 15 % off, 2 ms actuation delay); the attitude filter aligned with the robot held at
/// (φ₀, ψ₀), the pipe frame's heading the one the deviation implies; then released in the
/// phase for the duration. Judged on the plant's true state.
pub fn step_response(config: &Config, o: &StepOptions) -> Result<StepReport, TuneError> {
    // Designable? (ClosedLoop panics otherwise.)
    controller(config, o.diameter_m)?;
    let mut noise = PlantNoise::bmi160(o.seed);
    noise.accel_bias_sd_m_s2 = 0.002 * STANDARD_GRAVITY;
    let mut params = PhysicalPlantParams::straight(STEP_PIPE_LENGTH_M, o.diameter_m, 0.0, 0.0);
    params.noise = Some(noise);
    params.inertia_error_fraction = 0.15;
    params.actuation_delay_s = 0.002;
    let (phi0, psi0) = (o.phi_deg * DEG, o.psi_deg * DEG);
    let mut cl = ClosedLoop::new(config, params);
    if !cl.align_held(ALIGN_MAX_S, phi0, psi0) {
        return Err(TuneError::Failure(format!(
            "tune step: the attitude filter did not align within {ALIGN_MAX_S} s"
        )));
    }
    // Heading is not observable: the pipe frame's is the one the deviation implies.
    let st = *cl.plant().state();
    cl.filter.set_pipe_frame(0.0, 0.0);
    let q = cl.filter.orientation();
    let yaw = yaw_zyx(q.w, q.i, q.j, q.k);
    cl.filter.set_pipe_frame(0.0, yaw - st.psi_rad);

    cl.command(o.phase.phase(), o.speed_m_s.unwrap_or(0.0));
    let t0 = cl.time_s();
    let sat0 = cl.controller.status().saturated_steps;
    let dt = 1.0 / f64::from(config.imu.odr_hz);
    let mut rec: Vec<Record> = Vec::with_capacity((o.duration_s / dt).ceil() as usize + 1);
    cl.run(o.duration_s, |r| rec.push(*r));
    let last = rec
        .last()
        .ok_or_else(|| TuneError::Failure("tune step: no control step ran".into()))?;
    let end = last.t_s;

    let (settle_phi_s, settle_phi_5pct_s, overshoot_phi_deg) =
        angle_metrics(&rec, t0, phi0, |r| r.truth.phi_rad);
    let (settle_psi_s, settle_psi_5pct_s, overshoot_psi_deg) =
        angle_metrics(&rec, t0, psi0, |r| r.truth.psi_rad);

    let mut settle_speed_s = None;
    let mut settle_speed_5pct_s = None;
    let mut overshoot_speed_pct = None;
    let mut speed_error_m_s = None;
    let mut speed_error_pct = None;
    if let Some(v) = o.speed_m_s {
        let n = ((SPEED_MEAN_WINDOW_S / dt).round() as usize).max(1);
        let mean: Vec<(f64, f64)> = (0..rec.len())
            .map(|i| {
                let lo = (i + 1).saturating_sub(n);
                let m =
                    rec[lo..=i].iter().map(|r| r.truth.v_m_s).sum::<f64>() / (i - lo + 1) as f64;
                (rec[i].t_s, m)
            })
            .collect();
        settle_speed_s = settle_time(
            mean.iter().map(|&(t, m)| (t, (m - v).abs() <= 0.02 * v)),
            t0,
            end,
        );
        settle_speed_5pct_s = settle_time(
            mean.iter().map(|&(t, m)| (t, (m - v).abs() <= 0.05 * v)),
            t0,
            end,
        );
        let peak = mean.iter().map(|&(_, m)| m).fold(f64::MIN, f64::max);
        overshoot_speed_pct = Some(((peak - v) / v * 100.0).max(0.0));
        let tail: Vec<f64> = rec
            .iter()
            .filter(|r| r.t_s > end - 1.0)
            .map(|r| r.truth.v_m_s)
            .collect();
        let e = tail.iter().sum::<f64>() / tail.len() as f64 - v;
        speed_error_m_s = Some(e);
        speed_error_pct = Some(e / v * 100.0);
    }

    let peak_diff_torque_nm = rec
        .iter()
        .flat_map(|r| r.output.status.diff_torque_nm)
        .fold(0.0f64, |m, t| m.max(f64::from(t).abs()));
    let peak_volts_v = rec
        .iter()
        .flat_map(|r| r.output.command.volts)
        .fold(0.0f64, |m, v| m.max(f64::from(v).abs()));
    Ok(StepReport {
        options: *o,
        dt,
        steps: rec.len() as u64,
        settle_phi_s,
        settle_phi_5pct_s,
        overshoot_phi_deg,
        final_phi_deg: last.truth.phi_rad.to_degrees(),
        settle_psi_s,
        settle_psi_5pct_s,
        overshoot_psi_deg,
        final_psi_deg: last.truth.psi_rad.to_degrees(),
        settle_speed_s,
        settle_speed_5pct_s,
        overshoot_speed_pct,
        speed_error_m_s,
        speed_error_pct,
        peak_diff_torque_nm,
        peak_volts_v,
        saturated_steps: last.output.status.saturated_steps.saturating_sub(sat0),
    })
}

fn secs(v: Option<f64>) -> String {
    v.map_or_else(|| "never".to_owned(), |t| format!("{t:.3} s"))
}

impl StepReport {
    /// One object: the experiment (`phase`, `diameter_m`, `speed_m_s`, `phi0_deg`, `psi0_deg`,
    /// `duration_s`, `seed`, `dt`, `steps`), the settling times (`settle_phi_s`,
    /// `settle_phi_5pct_s`, `settle_psi_s`, `settle_psi_5pct_s`, `settle_speed_s`,
    /// `settle_speed_5pct_s`; s from the release), the overshoots (`overshoot_phi_deg`,
    /// `overshoot_psi_deg`, `overshoot_speed_pct`), `final_phi_deg`, `final_psi_deg`,
    /// `speed_error_m_s`, `speed_error_pct`, `peak_diff_torque_nm`, `peak_volts_v`,
    /// `saturated_steps`. `null` where a quantity never settled or does not apply.
    pub fn to_json_value(&self) -> Value {
        let o = &self.options;
        json!({
            "phase": o.phase.name(),
            "diameter_m": o.diameter_m,
            "speed_m_s": o.speed_m_s,
            "phi0_deg": o.phi_deg,
            "psi0_deg": o.psi_deg,
            "duration_s": o.duration_s,
            "seed": o.seed,
            "dt": self.dt,
            "steps": self.steps,
            "settle_phi_s": self.settle_phi_s,
            "settle_phi_5pct_s": self.settle_phi_5pct_s,
            "overshoot_phi_deg": self.overshoot_phi_deg,
            "final_phi_deg": self.final_phi_deg,
            "settle_psi_s": self.settle_psi_s,
            "settle_psi_5pct_s": self.settle_psi_5pct_s,
            "overshoot_psi_deg": self.overshoot_psi_deg,
            "final_psi_deg": self.final_psi_deg,
            "settle_speed_s": self.settle_speed_s,
            "settle_speed_5pct_s": self.settle_speed_5pct_s,
            "overshoot_speed_pct": self.overshoot_speed_pct,
            "speed_error_m_s": self.speed_error_m_s,
            "speed_error_pct": self.speed_error_pct,
            "peak_diff_torque_nm": self.peak_diff_torque_nm,
            "peak_volts_v": self.peak_volts_v,
            "saturated_steps": self.saturated_steps,
        })
    }

    /// [`Self::to_json_value`] as a compact string.
    pub fn to_json(&self) -> String {
        self.to_json_value().to_string()
    }

    /// Human-readable rendering: a table.
    pub fn to_text(&self) -> String {
        let o = &self.options;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "step response, phase {}, pipe {:.4} m ({:.1} in), {} s simulated at {:.0} Hz \
             (lockstep, plant mismatch on, seed {})",
            o.phase.name(),
            o.diameter_m,
            o.diameter_m / 0.0254,
            o.duration_s,
            1.0 / self.dt,
            o.seed
        );
        let _ = writeln!(
            out,
            "  {:<7} {:>10} {:>13} {:>13} {:>11} {:>12}",
            "", "start", "settle 2°/2%", "settle 5 %", "overshoot", "end"
        );
        let _ = writeln!(
            out,
            "  {:<7} {:>10} {:>13} {:>13} {:>11} {:>12}",
            "phi",
            format!("{:.1}°", o.phi_deg),
            secs(self.settle_phi_s),
            secs(self.settle_phi_5pct_s),
            self.overshoot_phi_deg
                .map_or("-".into(), |v| format!("{v:.2}°")),
            format!("{:.2}°", self.final_phi_deg)
        );
        let _ = writeln!(
            out,
            "  {:<7} {:>10} {:>13} {:>13} {:>11} {:>12}",
            "psi",
            format!("{:.1}°", o.psi_deg),
            secs(self.settle_psi_s),
            secs(self.settle_psi_5pct_s),
            self.overshoot_psi_deg
                .map_or("-".into(), |v| format!("{v:.2}°")),
            format!("{:.2}°", self.final_psi_deg)
        );
        if let Some(v) = o.speed_m_s {
            let _ = writeln!(
                out,
                "  {:<7} {:>10} {:>13} {:>13} {:>11} {:>12}",
                "speed",
                format!("0→{v} m/s"),
                secs(self.settle_speed_s),
                secs(self.settle_speed_5pct_s),
                self.overshoot_speed_pct
                    .map_or("-".into(), |p| format!("{p:.2} %")),
                self.speed_error_m_s
                    .map_or("-".into(), |e| format!("{:+.4} m/s", e)),
            );
            let _ = writeln!(
                out,
                "  steady-state speed error (mean of the last second): {:+.4} m/s ({:+.2} %)",
                self.speed_error_m_s.unwrap_or(f64::NAN),
                self.speed_error_pct.unwrap_or(f64::NAN)
            );
        }
        let _ = writeln!(
            out,
            "  peak differential torque {:.3} N m, peak |V| {:.2} V, saturated steps {} of {}",
            self.peak_diff_torque_nm, self.peak_volts_v, self.saturated_steps, self.steps
        );
        let _ = writeln!(
            out,
            "  (settled: stays in the band to the end, at least {SETTLE_HOLD_S} s; speed as its \
             {SPEED_MEAN_WINDOW_S} s mean; from the simulated truth)"
        );
        out
    }
}

impl std::fmt::Display for StepReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.to_text())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settle_time_needs_the_band_to_hold_to_the_end() {
        let s = |v: &[(f64, bool)]| settle_time(v.iter().copied(), 0.0, v.last().unwrap().0);
        assert_eq!(
            s(&[
                (0.0, false),
                (0.2, true),
                (0.4, false),
                (0.6, true),
                (1.2, true)
            ]),
            Some(0.6)
        );
        assert_eq!(s(&[(0.0, true), (1.0, true)]), Some(0.0));
        assert_eq!(s(&[(0.0, false), (0.9, true), (1.0, true)]), None);
        assert_eq!(s(&[(0.0, true), (1.0, false)]), None);
    }

    #[test]
    fn yaw_matches_the_zyx_decomposition() {
        let (yaw, pitch, roll) = (0.4f64, -0.2f64, 0.3f64);
        let (cy, sy) = ((yaw / 2.0).cos(), (yaw / 2.0).sin());
        let (cp, sp) = ((pitch / 2.0).cos(), (pitch / 2.0).sin());
        let (cr, sr) = ((roll / 2.0).cos(), (roll / 2.0).sin());
        let w = cr * cp * cy + sr * sp * sy;
        let x = sr * cp * cy - cr * sp * sy;
        let y = cr * sp * cy + sr * cp * sy;
        let z = cr * cp * sy - sr * sp * cy;
        assert!((yaw_zyx(w, x, y, z) - yaw).abs() < 1e-12);
    }

    #[test]
    fn gains_refuse_a_diameter_outside_the_robot() {
        let c = Config::default();
        let e = gains(&c, 2.0).unwrap_err();
        assert!(
            matches!(&e, TuneError::Usage(m) if m.starts_with("--diameter 2 ")),
            "{e}"
        );
        let g = gains(&c, DEFAULT_DIAMETER_M).unwrap();
        assert!((g.dt - 0.005).abs() < 1e-12);
    }
}
