//! Attitude service of pipebot: a sans-IO Mahony filter over `pipebot/imu` that produces the
//! `pipebot/attitude` estimate relative to the local pipe frame.
//!
//! # Frames and conventions
//! - Robot (body) frame: x along the robot's axis (forward), y left, z up (the IMU samples are
//!   already in this frame: the driver applies the mounting).
//! - Navigation frame: z up (against gravity), x and y level, heading arbitrary (0 at the
//!   initial alignment): heading is unobservable from accelerometer and gyro.
//! - The filter's quaternion `q` rotates robot-frame vectors into the navigation frame.
//! - Pipe frame: x along the pipe segment, y left, z "up" in the pipe's vertical plane:
//!   `q_pipe = Rz(heading) ⊗ Ry(−inclination)` (inclination + uphill: nose up is a negative
//!   rotation about y in a z-up frame).
//! - Published attitude: `q_rel = q_pipe⁻¹ ⊗ q`, decomposed z-y-x (intrinsic):
//!   `q_rel = Rz(ψ) ⊗ Ry(φ) ⊗ Rx(roll)`. φ is the paper's rotation about the robot's y axis
//!   (positive = nose down, right-handed about y), ψ its rotation about z (positive = nose to the
//!   left). This is the same decomposition the physical plant uses for its true φ, ψ, roll.
//! - Rates: the bias-corrected gyro mapped to z-y-x Euler rates (the pipe frame is taken as
//!   fixed between [`MahonyFilter::set_pipe_frame`] calls).
//!
//! # Per step (Mahony, Hamel, Pflimlin 2008, with the explicit bias of the stationary detector)
//! ```text
//! dt  = (stamp − previous stamp)            (rejected if ≤ 0, a gap if > max_dt)
//! â   = a / ‖a‖,   v = R(q)ᵀ e_z            (estimated "up" seen in the body frame)
//! e   = â × v                               (skipped when |‖a‖ − g| > accel_reject)
//! I  += Ki·e·dt                             (clamped to ±integral_limit)
//! ω'  = ω − b + Kp·e + I
//! q   = q ⊗ exp(½ ω' dt)                    (exact exponential), normalised
//! ```
//! Implemented as predict-then-correct: `q⁻ = q ⊗ exp(½(ω − b)dt)`, `v` and `e` from `q⁻`,
//! then `q = q⁻ ⊗ exp(½(Kp·e + I)dt)` — the same ω' to first order, but the correction compares
//! the accelerometer with the attitude of its own instant (no one-sample lag, which at
//! 0.5 rad/s and 200 Hz left φ 1.6 mrad off after 1 s in the rate test).
//! The bias `b` is a first-order low-pass of ω while the robot is detected at rest (all three
//! axes, including the one about gravity that `I` cannot see); on entering rest the integral
//! term is folded into `b` (`b ← b − I`, `I ← 0`) so ω' is continuous. The published bias is
//! `b − I`.
//!
//! While the robot drives, the bias about y and z is also read from the wheels: their angles
//! say how the body turned (each contact rolls along the wall at V − R (r cos β − q sin β)),
//! and the gyro's integral over the same two seconds minus that turn is a bias sample
//! (module `wheel_rates`, [`WheelBiasConfig`]; on once [`MahonyFilter::set_wheel_geometry`]
//! names the pipe's radius). Without it the heading integrated the alignment's bias error for
//! a whole mission.
//!
//! No allocation in [`MahonyFilter::update`]: fixed-size nalgebra types only.
#![warn(missing_docs)]

use nalgebra::{Quaternion, UnitQuaternion, Vector2, Vector3};
use pipebot_msgs::{Attitude, Header, ImuSample};

mod wheel_rates;

use wheel_rates::WheelRateBias;
pub use wheel_rates::{WheelBiasConfig, WheelBiasStats, WheelGeometry};

/// Standard gravity, m/s² (defined in `pipebot-core`).
pub use pipebot_core::STANDARD_GRAVITY;
/// The attitude angle convention (defined in `pipebot-core`).
pub use pipebot_core::euler_zyx;

/// Largest |specific force| on an axis a sample may carry, m/s² (about 100 g; the BMI160's
/// widest range is ±16 g = 157 m/s²): beyond it the sample is refused as impossible.
pub const MAX_ACCEL_M_S2: f64 = 1000.0;

/// Largest |angular rate| on an axis a sample may carry, rad/s (the BMI160's widest range is
/// ±2000 °/s = 34.9 rad/s): beyond it the sample is refused as impossible.
pub const MAX_GYRO_RAD_S: f64 = 100.0;

/// Tuning of the [`MahonyFilter`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MahonyConfig {
    /// Proportional gain on the accelerometer error, rad/s per unit error (typ. 0.5–2).
    pub kp: f64,
    /// Integral gain (gyro bias tracking while moving), 1/s²; 0 by default: the integral learns
    /// the bends' accelerations as bias, and the yaw part of that drifts the heading
    /// (docs/attitude-rest.md, "The integral term").
    pub ki: f64,
    /// Local gravity, m/s².
    pub gravity_m_s2: f64,
    /// Samples averaged at rest for the initial alignment.
    pub align_samples: u32,
    /// Alignment: largest raw ‖ω‖ accepted as "at rest" (covers the untrimmed zero-rate
    /// offset; the mean ω over the alignment is taken as the initial bias), rad/s.
    pub align_gyro_tol_rad_s: f64,
    /// Rest detector: largest |‖a‖ − g|, m/s² (wide enough for the BMI160's ±40 mg zero-g offset).
    pub stationary_accel_tol_m_s2: f64,
    /// Rest detector: largest ‖ω − b‖, rad/s.
    pub stationary_gyro_tol_rad_s: f64,
    /// Rest detector: consecutive samples within both tolerances before "stationary".
    pub stationary_samples: u32,
    /// Rest detector: fastest wheel, rad/s, above which the robot is moving whatever the
    /// IMU says (see [`MahonyFilter::note_wheel_speeds`]). At a steady speed in a straight
    /// pipe the IMU reads exactly what it reads at rest, and a detector on the IMU alone
    /// learnt the heading corrections of the drive as gyro bias: ψ held at 0 in the estimate
    /// while the true ψ wandered to 23° over a 13 m mission. 0.2 rad/s (1 cm/s on 50 mm
    /// wheels) is below the slowest approach (1 rad/s) and above the holding jitter of a stop.
    pub stationary_wheel_tol_rad_s: f64,
    /// A wheel report older than this (by the IMU sample's stamp) no longer vetoes rest, s:
    /// with the encoders silent the IMU decides alone.
    pub wheel_report_max_age_s: f64,
    /// Time constant of the bias low-pass while stationary, s.
    pub bias_tau_s: f64,
    /// The bias about y and z read from the wheels while driving ([`WheelGeometry`] set).
    pub wheel_bias: WheelBiasConfig,
    /// Largest dt that is integrated, s; a longer gap is skipped (time base reset), counted.
    pub max_dt_s: f64,
    /// A gap longer than this restarts the alignment (estimate invalid until re-aligned), s.
    pub realign_gap_s: f64,
    /// The accelerometer correction is skipped while |‖a‖ − g| exceeds this, m/s².
    pub accel_reject_m_s2: f64,
    /// Magnitude limit of each component of the integral term, rad/s.
    pub integral_limit_rad_s: f64,
    /// The estimate becomes valid once the low-passed accelerometer error angle is below this
    /// after alignment, rad.
    pub converge_err_rad: f64,
    /// Time constant of the error low-pass used for convergence, s.
    pub converge_tau_s: f64,
}

impl Default for MahonyConfig {
    fn default() -> Self {
        Self {
            kp: 1.0,
            ki: 0.0,
            gravity_m_s2: STANDARD_GRAVITY,
            align_samples: 100,
            align_gyro_tol_rad_s: 0.1,
            stationary_accel_tol_m_s2: 0.8,
            stationary_gyro_tol_rad_s: 0.03,
            stationary_samples: 40,
            stationary_wheel_tol_rad_s: 0.2,
            wheel_report_max_age_s: 0.25,
            bias_tau_s: 300.0,
            wheel_bias: WheelBiasConfig::default(),
            max_dt_s: 0.05,
            realign_gap_s: 1.0,
            accel_reject_m_s2: 2.5,
            integral_limit_rad_s: 0.1,
            converge_err_rad: 2.0f64.to_radians(),
            converge_tau_s: 0.2,
        }
    }
}

impl MahonyConfig {
    /// The filter as the daemon configuration sets it: the gains `kp`, `ki`, the bias time
    /// constant, the accelerometer rejection and the rest detector's tolerances come from
    /// `[attitude]`; the rest-detector window and the alignment length follow the IMU's output
    /// data rate (0.2 s and 0.5 s), and the largest integrated dt is at least 5 sample periods.
    /// The other fields keep their defaults.
    pub fn from_config(config: &pipebot_config::Config) -> Self {
        let odr = f64::from(config.imu.odr_hz.max(1));
        let d = Self::default();
        let a = &config.attitude;
        Self {
            kp: a.kp,
            ki: a.ki,
            bias_tau_s: a.bias_tau_s,
            wheel_bias: WheelBiasConfig {
                tau_s: a.wheel_bias_tau_s,
                ..d.wheel_bias
            },
            accel_reject_m_s2: a.accel_reject_m_s2,
            stationary_gyro_tol_rad_s: a.stationary_gyro_tol_rad_s,
            stationary_accel_tol_m_s2: a.stationary_accel_tol_m_s2,
            align_samples: config.attitude_align_samples(),
            stationary_samples: ((0.2 * odr).round() as u32).max(1),
            max_dt_s: d.max_dt_s.max(5.0 / odr),
            ..d
        }
    }
}

/// Counters of the filter's input handling.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MahonyStats {
    /// Samples passed to [`MahonyFilter::update`].
    pub samples: u64,
    /// Samples refused for a non-positive dt (duplicate or out-of-order time stamp).
    pub dt_rejected: u64,
    /// Samples after a gap longer than `max_dt_s` (not integrated across).
    pub gaps: u64,
    /// Alignments restarted (after a gap longer than `realign_gap_s`).
    pub realignments: u64,
    /// Samples refused for non-finite values.
    pub non_finite: u64,
    /// Steps whose accelerometer correction was skipped (‖a‖ far from g).
    pub accel_rejected: u64,
    /// Samples refused for a finite value beyond any IMU ([`MAX_ACCEL_M_S2`],
    /// [`MAX_GYRO_RAD_S`]).
    pub out_of_range: u64,
    /// Steps whose state (orientation, bias, integral, error) came out non-finite (a gain or
    /// tolerance far out of range): each re-initialises the filter.
    pub non_finite_state: u64,
    /// Re-initialisations after a non-finite state: orientation, integral and (when it was
    /// the non-finite part) bias forgotten, the alignment started again from the next sample.
    pub reinitialisations: u64,
    /// Pipe frames, turns and odometry hints refused for non-finite values.
    pub refused_settings: u64,
}

/// The Mahony attitude filter (sans-IO: feed it [`ImuSample`]s, get [`Attitude`]s).
#[derive(Debug, Clone)]
pub struct MahonyFilter {
    cfg: MahonyConfig,
    /// Robot → navigation frame.
    q: UnitQuaternion<f64>,
    /// Navigation → pipe frame orientation (pipe → navigation rotation).
    q_pipe: UnitQuaternion<f64>,
    pipe_inclination_rad: f64,
    pipe_heading_rad: f64,
    bias: Vector3<f64>,
    integral: Vector3<f64>,
    last_stamp_ns: Option<u64>,
    aligned: bool,
    valid: bool,
    align_count: u32,
    align_accel: Vector3<f64>,
    align_gyro: Vector3<f64>,
    still_count: u32,
    stationary: bool,
    err_lp: f64,
    accel_hint: Vector3<f64>,
    /// Stamp of the last wheel report whose fastest wheel turned faster than
    /// `stationary_wheel_tol_rad_s`, ns.
    wheels_turning_ns: Option<u64>,
    wheel_rates: WheelRateBias,
    stats: MahonyStats,
    last: Attitude,
}

impl MahonyFilter {
    /// A filter that has not aligned yet; the pipe frame is level with heading 0.
    pub fn new(config: MahonyConfig) -> Self {
        Self {
            cfg: config,
            q: UnitQuaternion::identity(),
            q_pipe: UnitQuaternion::identity(),
            pipe_inclination_rad: 0.0,
            pipe_heading_rad: 0.0,
            bias: Vector3::zeros(),
            integral: Vector3::zeros(),
            last_stamp_ns: None,
            aligned: false,
            valid: false,
            align_count: 0,
            align_accel: Vector3::zeros(),
            align_gyro: Vector3::zeros(),
            still_count: 0,
            stationary: false,
            err_lp: 0.0,
            accel_hint: Vector3::zeros(),
            wheels_turning_ns: None,
            wheel_rates: WheelRateBias::new(config.wheel_bias),
            stats: MahonyStats::default(),
            last: Attitude::default(),
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &MahonyConfig {
        &self.cfg
    }

    /// Input-handling counters.
    pub fn stats(&self) -> MahonyStats {
        self.stats
    }

    /// Whether the initial alignment is done.
    pub fn is_aligned(&self) -> bool {
        self.aligned
    }

    /// Whether the estimate is aligned and converged (the `valid` flag).
    pub fn is_valid(&self) -> bool {
        self.valid
    }

    /// Whether the rest detector currently sees the robot at rest.
    pub fn is_stationary(&self) -> bool {
        self.stationary
    }

    /// Orientation of the robot frame in the navigation frame (z up, heading from alignment).
    pub fn orientation(&self) -> UnitQuaternion<f64> {
        self.q
    }

    /// The gyro bias estimate in use (`b − I`), rad/s.
    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.bias - self.integral
    }

    /// The last estimate produced (default before the first sample).
    pub fn last(&self) -> &Attitude {
        &self.last
    }

    /// The pipe segment's inclination, rad (+ uphill).
    pub fn pipe_inclination_rad(&self) -> f64 {
        self.pipe_inclination_rad
    }

    /// The pipe segment's heading in the navigation frame, rad.
    pub fn pipe_heading_rad(&self) -> f64 {
        self.pipe_heading_rad
    }

    /// Re-bases the pipe frame on a mission's start pipe of inclination `inclination_rad`
    /// (rad, + uphill, from the map), its heading the robot's own (at A the robot stands
    /// aligned with its pipe), so φ and ψ read the robot against the pipe it is in, whatever
    /// the bends of an earlier mission turned the frame by and wherever a re-alignment (an
    /// MCU restart) put the estimate's yaw. Call with the estimate valid: an alignment still
    /// to come would reset the yaw under the new frame.
    pub fn rebase_on_start_pipe(&mut self, inclination_rad: f64) {
        let (_, _, yaw) = euler_zyx(&self.orientation());
        self.set_pipe_frame(inclination_rad, yaw);
    }

    /// Sets the local pipe frame: the segment's inclination (rad, + uphill: from the map) and
    /// its heading in the navigation frame (rad, about z).
    /// Non-finite angles are refused (counted in [`MahonyStats::refused_settings`]).
    pub fn set_pipe_frame(&mut self, inclination_rad: f64, heading_rad: f64) {
        if !(inclination_rad.is_finite() && heading_rad.is_finite()) {
            self.stats.refused_settings += 1;
            return;
        }
        self.pipe_inclination_rad = inclination_rad;
        self.pipe_heading_rad = heading_rad;
        self.q_pipe = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading_rad)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -inclination_rad);
    }

    /// Turns the pipe frame by `rotation` (expressed in the current pipe frame): after a bend
    /// the new segment's frame is the old one turned by the bend (exact for any bend plane,
    /// where a heading and an inclination would meet the z-y-x singularity of a vertical
    /// pipe). The kept inclination and heading are re-derived from the new frame.
    /// A rotation with a non-finite component is refused (counted).
    pub fn turn_pipe_frame(&mut self, rotation: &UnitQuaternion<f64>) {
        if !rotation.coords.iter().all(|v| v.is_finite()) {
            self.stats.refused_settings += 1;
            return;
        }
        self.q_pipe *= rotation;
        let (_, pitch, yaw) = euler_zyx(&self.q_pipe);
        self.pipe_inclination_rad = -pitch;
        self.pipe_heading_rad = yaw;
    }

    /// Sets the robot's current heading (z-y-x yaw of the navigation-frame orientation) as the
    /// pipe's heading, keeping the inclination: after a configuration has been passed, the
    /// robot is taken to be aligned with the new segment, so ψ reads 0.
    pub fn rebase_heading(&mut self) {
        let (_, _, yaw) = euler_zyx(&self.q);
        self.set_pipe_frame(self.pipe_inclination_rad, yaw);
    }

    /// The robot's own linear acceleration in the robot frame, m/s², when known (e.g. the
    /// along-pipe acceleration from the wheel odometry on x); subtracted from the specific
    /// force before the gravity correction, so that speeding up is not read as a pitch
    /// (0.3 m/s² forward would otherwise tilt the estimate toward 1.75°). Kept until changed;
    /// zero by default. The rest detector and the alignment use the raw accelerometer.
    /// A non-finite hint is refused (counted; an infinite one made the correction NaN).
    pub fn set_linear_accel_hint(&mut self, accel_robot_m_s2: [f64; 3]) {
        if !accel_robot_m_s2.iter().all(|v| v.is_finite()) {
            self.stats.refused_settings += 1;
            return;
        }
        self.accel_hint = Vector3::from(accel_robot_m_s2);
    }

    /// The wheels' speeds at `stamp_ns` (the wheel report's stamp), rad/s: while any wheel
    /// turns faster than `stationary_wheel_tol_rad_s`, and for `wheel_report_max_age_s`
    /// after the last report that said so, the robot is not at rest (no bias learning; the
    /// initial alignment is the IMU's alone). A report with a non-finite speed is refused
    /// (counted).
    pub fn note_wheel_speeds(&mut self, stamp_ns: u64, speed_rad_s: [f64; 3]) {
        if !speed_rad_s.iter().all(|v| v.is_finite()) {
            self.stats.refused_settings += 1;
            return;
        }
        if speed_rad_s
            .iter()
            .any(|w| w.abs() > self.cfg.stationary_wheel_tol_rad_s)
        {
            self.wheels_turning_ns = Some(stamp_ns);
        }
    }

    /// The wheels' contact geometry (the pipe's radius changes with the route): with one set,
    /// [`note_wheel_angles`](Self::note_wheel_angles) learns the gyro bias about y and z while
    /// the robot drives (`wheel_rates` module). A geometry that is not finite and positive is
    /// refused (counted) and the observer switched off.
    pub fn set_wheel_geometry(&mut self, geometry: Option<WheelGeometry>) {
        let valid = geometry.is_none_or(|g| {
            g.contact_radius_m.is_finite()
                && g.contact_radius_m > 0.0
                && g.wheel_radius_m.is_finite()
                && g.wheel_radius_m > 0.0
                && g.angles_rad.iter().all(|a| a.is_finite())
        });
        if !valid {
            self.stats.refused_settings += 1;
        }
        self.wheel_rates.set_geometry(geometry.filter(|_| valid));
    }

    /// The wheels' contact geometry in use, if any.
    pub fn wheel_geometry(&self) -> Option<WheelGeometry> {
        self.wheel_rates.geometry()
    }

    /// Counters of the wheel-rate bias observer's windows.
    pub fn wheel_bias_stats(&self) -> WheelBiasStats {
        self.wheel_rates.stats()
    }

    /// A wheel report's angles (rad, each wheel's own, as the encoders count them) at
    /// `stamp_ns`: compared with the gyro over windows of driving, they correct the bias
    /// about y and z (see [`WheelBiasConfig`]).
    pub fn note_wheel_angles(&mut self, stamp_ns: u64, angles_rad: [f64; 3]) {
        if !self.aligned {
            return;
        }
        let b = self.gyro_bias();
        if let Some((sample, gain)) =
            self.wheel_rates
                .on_wheels(stamp_ns, angles_rad, Vector2::new(b.y, b.z))
        {
            self.bias.y += (sample.x - b.y) * gain;
            self.bias.z += (sample.y - b.z) * gain;
        }
    }

    /// Whether a recent wheel report says the robot moves (at the IMU sample's `stamp_ns`).
    fn wheels_turning(&self, stamp_ns: u64) -> bool {
        self.wheels_turning_ns.is_some_and(|t| {
            stamp_ns < t || (stamp_ns - t) as f64 * 1e-9 <= self.cfg.wheel_report_max_age_s
        })
    }

    /// Restarts the alignment (the estimate is invalid until the robot has been at rest for
    /// `align_samples`); bias and pipe frame are kept.
    pub fn realign(&mut self) {
        self.wheel_rates.restart();
        self.aligned = false;
        self.valid = false;
        self.align_count = 0;
        self.align_accel = Vector3::zeros();
        self.align_gyro = Vector3::zeros();
        self.integral = Vector3::zeros();
    }

    /// Processes one IMU sample and returns the estimate (also kept as [`Self::last`]).
    ///
    /// Samples with a non-positive dt are refused: the previous estimate is returned unchanged
    /// (with its old stamp) and the refusal counted. Samples with a non-finite value or one
    /// beyond any IMU ([`MAX_ACCEL_M_S2`], [`MAX_GYRO_RAD_S`]) are refused and counted too,
    /// and answered with the previous estimate stamped as the sample and marked invalid. A
    /// state gone non-finite is counted and re-initialised (invalid until re-aligned): no
    /// estimate with a non-finite number is ever returned.
    pub fn update(&mut self, s: &ImuSample) -> Attitude {
        self.stats.samples += 1;
        let a = Vector3::new(
            f64::from(s.accel_m_s2[0]),
            f64::from(s.accel_m_s2[1]),
            f64::from(s.accel_m_s2[2]),
        );
        let w = Vector3::new(
            f64::from(s.gyro_rad_s[0]),
            f64::from(s.gyro_rad_s[1]),
            f64::from(s.gyro_rad_s[2]),
        );
        if !a.iter().chain(w.iter()).all(|x| x.is_finite()) {
            self.stats.non_finite += 1;
            return self.refuse(s.header);
        }
        if a.amax() > MAX_ACCEL_M_S2 || w.amax() > MAX_GYRO_RAD_S {
            self.stats.out_of_range += 1;
            return self.refuse(s.header);
        }
        let stamp = s.header.stamp_ns;
        let dt = match self.last_stamp_ns {
            None => None,
            Some(prev) if stamp <= prev => {
                self.stats.dt_rejected += 1;
                return self.last;
            }
            Some(prev) => {
                let dt = (stamp - prev) as f64 * 1e-9;
                if dt > self.cfg.max_dt_s {
                    self.stats.gaps += 1;
                    if dt > self.cfg.realign_gap_s && self.aligned {
                        self.stats.realignments += 1;
                        self.realign();
                    }
                    None
                } else {
                    Some(dt)
                }
            }
        };
        self.last_stamp_ns = Some(stamp);
        self.wheel_rates.on_gyro(stamp, &w, dt);

        let a_norm = a.norm();
        let g_dev = (a_norm - self.cfg.gravity_m_s2).abs();
        let wheels_turning = self.wheels_turning(stamp);
        self.detect_rest(g_dev, &w, dt, wheels_turning);

        if !self.aligned {
            self.accumulate_alignment(&a, &w, g_dev);
        } else if let Some(dt) = dt {
            let ac = a - self.accel_hint;
            self.step(&ac, ac.norm(), g_dev, &w, dt);
        }

        // A gain or tolerance far out of range (kp = 1e308 overflows the correction's
        // rotation vector) can make the state non-finite from finite samples: carried on, it
        // would stay NaN for ever. Start again from the next sample instead.
        if !self.state_is_finite() {
            self.stats.non_finite_state += 1;
            self.reinitialise();
        }
        let mut out = self.output(s.header, &w);
        if !attitude_is_finite(&out) {
            // Not reachable from a finite state and sample; kept so that nothing non-finite
            // ever leaves the filter.
            self.stats.non_finite_state += 1;
            self.reinitialise();
            out = self.output(s.header, &Vector3::zeros());
        }
        self.last = out;
        self.last
    }

    /// A refused sample: the previous estimate, stamped as the sample and marked invalid (the
    /// attitude at this instant is not known); the state is untouched.
    fn refuse(&mut self, header: Header) -> Attitude {
        self.last = Attitude {
            header,
            valid: 0,
            ..self.last
        };
        self.last
    }

    fn state_is_finite(&self) -> bool {
        self.q.coords.iter().all(|v| v.is_finite())
            && self.bias.iter().all(|v| v.is_finite())
            && self.integral.iter().all(|v| v.is_finite())
            && self.err_lp.is_finite()
    }

    /// After a non-finite state: the orientation, the integral term and the convergence
    /// error are forgotten (the bias too when it is the non-finite part), and the alignment
    /// starts again from the next sample; the estimate is invalid until it is done.
    fn reinitialise(&mut self) {
        self.stats.reinitialisations += 1;
        self.realign();
        self.q = UnitQuaternion::identity();
        if !self.bias.iter().all(|v| v.is_finite()) {
            self.bias = Vector3::zeros();
        }
        self.err_lp = 0.0;
        self.still_count = 0;
        self.stationary = false;
    }

    fn detect_rest(&mut self, g_dev: f64, w: &Vector3<f64>, dt: Option<f64>, wheels: bool) {
        let still = !wheels
            && g_dev < self.cfg.stationary_accel_tol_m_s2
            && (w - self.bias).norm() < self.cfg.stationary_gyro_tol_rad_s;
        if still {
            self.still_count = self.still_count.saturating_add(1);
        } else {
            self.still_count = 0;
        }
        let now = self.still_count >= self.cfg.stationary_samples;
        if now && !self.stationary {
            // Fold the integral term into the explicit bias: ω' stays continuous.
            self.bias -= self.integral;
            self.integral = Vector3::zeros();
        }
        self.stationary = now;
        if now
            && self.aligned
            && let Some(dt) = dt
        {
            let alpha = dt / (self.cfg.bias_tau_s + dt);
            self.bias += (w - self.bias) * alpha;
        }
    }

    /// The alignment is the IMU's alone: a braked robot creeps down a slope or with the flow
    /// (14 mm/s in a generated world) with its wheels turning, but it does not turn, and the
    /// mission cannot start before the alignment.
    fn accumulate_alignment(&mut self, a: &Vector3<f64>, w: &Vector3<f64>, g_dev: f64) {
        if g_dev >= self.cfg.stationary_accel_tol_m_s2 || w.norm() >= self.cfg.align_gyro_tol_rad_s
        {
            // Moving (or shaken): start the average again.
            self.align_count = 0;
            self.align_accel = Vector3::zeros();
            self.align_gyro = Vector3::zeros();
            return;
        }
        self.align_count += 1;
        self.align_accel += a;
        self.align_gyro += w;
        if self.align_count >= self.cfg.align_samples.max(1) {
            let n = f64::from(self.align_count);
            let am = self.align_accel / n;
            let roll = am.y.atan2(am.z);
            let pitch = (-am.x).atan2((am.y * am.y + am.z * am.z).sqrt());
            self.q = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
            // At rest the gyro reads its bias (the earth rate, < 73 µrad/s, is neglected).
            self.bias = self.align_gyro / n;
            self.integral = Vector3::zeros();
            self.aligned = true;
            self.err_lp = 0.0;
        }
    }

    fn step(&mut self, a: &Vector3<f64>, a_norm: f64, g_dev: f64, w: &Vector3<f64>, dt: f64) {
        // Predict with the bias-corrected gyro (exact exponential), then correct against the
        // accelerometer of the same instant: no one-sample lag of the correction at a steady
        // rate (the textbook order compares this sample's accel with the previous attitude).
        let q_pred = self.q * UnitQuaternion::from_scaled_axis((w - self.bias) * dt);
        let mut e = Vector3::zeros();
        if a_norm > 1e-6 && g_dev <= self.cfg.accel_reject_m_s2 {
            let ah = a / a_norm;
            // Estimated "up" in the body frame: third row of R(q), i.e. Rᵀ e_z.
            let v = q_pred.inverse_transform_vector(&Vector3::z());
            e = ah.cross(&v);
            if self.cfg.ki > 0.0 && !self.stationary {
                let lim = self.cfg.integral_limit_rad_s;
                self.integral += e * (self.cfg.ki * dt);
                self.integral = self.integral.map(|x| x.clamp(-lim, lim));
            }
        } else {
            self.stats.accel_rejected += 1;
        }
        let correction = UnitQuaternion::from_scaled_axis((e * self.cfg.kp + self.integral) * dt);
        self.q = UnitQuaternion::new_normalize(*(q_pred * correction).quaternion());

        let alpha = dt / (self.cfg.converge_tau_s + dt);
        self.err_lp += (e.norm().min(1.0).asin() - self.err_lp) * alpha;
        if !self.valid && self.err_lp < self.cfg.converge_err_rad {
            self.valid = true;
        }
    }

    fn output(&self, header: Header, w: &Vector3<f64>) -> Attitude {
        let q_rel = self.q_pipe.inverse() * self.q;
        let (roll, phi, psi) = euler_zyx(&q_rel);
        let wc = w - self.gyro_bias();
        let (roll_rate, phi_rate, psi_rate) = euler_rates_zyx(roll, phi, &wc);
        let qr: &Quaternion<f64> = q_rel.quaternion();
        let b = self.gyro_bias();
        Attitude {
            header,
            q_wxyz: [qr.w, qr.i, qr.j, qr.k],
            phi_rad: phi,
            psi_rad: psi,
            roll_rad: roll,
            phi_rate_rad_s: phi_rate,
            psi_rate_rad_s: psi_rate,
            roll_rate_rad_s: roll_rate,
            gyro_bias_rad_s: [b.x as f32, b.y as f32, b.z as f32],
            valid: u8::from(self.valid),
            stationary: u8::from(self.stationary),
            frame_turns: 0,
        }
    }
}

/// Whether every number of an estimate is finite: [`Attitude::is_finite`].
pub fn attitude_is_finite(a: &Attitude) -> bool {
    a.is_finite()
}

/// Body rates `ω` (rad/s) to z-y-x Euler rates at (roll, pitch): returns (roll rate, pitch
/// rate, yaw rate), rad/s. Near pitch ±90° the cosine is floored at 1e-6.
pub fn euler_rates_zyx(roll: f64, pitch: f64, w: &Vector3<f64>) -> (f64, f64, f64) {
    let (sr, cr) = roll.sin_cos();
    let cp = pitch.cos();
    let cp = if cp.abs() < 1e-6 {
        1e-6f64.copysign(cp)
    } else {
        cp
    };
    let tp = pitch.sin() / cp;
    let roll_rate = w.x + (sr * w.y + cr * w.z) * tp;
    let pitch_rate = cr * w.y - sr * w.z;
    let yaw_rate = (sr * w.y + cr * w.z) / cp;
    (roll_rate, pitch_rate, yaw_rate)
}

#[cfg(test)]
mod tests;
