//! The gyro bias about the robot's y and z axes, read from the wheels while the robot drives.
//!
//! The accelerometer cannot see a rotation about gravity, and the rest detector learns the
//! bias only at rest; a mission at 0.1 m/s rests for seconds in an hour, so the alignment's
//! bias (half a second of samples, good to about 0.1 mrad/s per axis) was the heading's for
//! the whole mission, and 0.27 mrad/s of error turned the body 28° in its pipe over 1,700 s
//! (generated world 396: the wheels under-read, the localizer lost its position).
//!
//! The wheels see the body turn. Each wheel presses on the wall at `contact_radius_m` from
//! the robot's axis, at angle βₖ about x (0 = +y, toward +z), and rolls along it; a body
//! turning at q about y and r about z (the rates in the robot frame: the pipe's own turn in a
//! bend and the body's in its pipe together) moves the contact along the wall at
//!
//! ```text
//! uₖ = V − R (r cos βₖ − q sin βₖ)        (R the contact radius, V the axis speed)
//! ```
//!
//! so with three wheels 120° apart (Σ cos² βₖ = Σ sin² βₖ = 3/2, the cross sums 0)
//!
//! ```text
//! q = 2/(3R) Σ uₖ sin βₖ,     r = −2/(3R) Σ uₖ cos βₖ.
//! ```
//!
//! Over a window of wheel reports the wheels' turn (from their angles, not their speeds: the
//! encoder's quantisation telescopes) is compared with the gyro's integral over the same
//! span; the difference over the span is a bias sample, accepted only while the robot drives
//! (`min_speed_m_s`), turns hardly at all (`max_rate_rad_s`: a bend's kinematics also carry
//! the body's tilt in its pipe, and the real wheels scrub there) and agrees with the bias in
//! use to `max_disagreement_rad_s` (a slipping or stalled wheel, a dead encoder). Accepted
//! samples are low-passed into the bias with the time constant `tau_s` of accepted driving.
//! Roll (about x) moves no contact along the wall: that axis stays the rest detector's.

use nalgebra::{Vector2, Vector3};

/// Where the wheels meet the wall, for reading the body's turn rates from their angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGeometry {
    /// Distance from the robot's axis to each wheel's contact: the pipe's inner radius, m.
    pub contact_radius_m: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Each wheel's contact angle about the robot's x axis, rad (0 = +y, toward +z).
    pub angles_rad: [f64; 3],
}

/// Tuning of the wheel-rate bias observer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelBiasConfig {
    /// Time constant of the bias low-pass over accepted driving, s; 0 switches it off.
    pub tau_s: f64,
    /// Span of wheel reports compared as one sample, s.
    pub window_s: f64,
    /// Slowest mean wheel speed at the wall over a window that counts as driving, m/s.
    pub min_speed_m_s: f64,
    /// Fastest turn (wheels' or gyro's, y and z together) over a window that is learnt from,
    /// rad/s.
    pub max_rate_rad_s: f64,
    /// Largest difference between a window's sample and the bias in use that is believed,
    /// rad/s.
    pub max_disagreement_rad_s: f64,
    /// Longest span between two wheel reports that is compared; longer breaks the window, s.
    pub max_report_gap_s: f64,
}

impl Default for WheelBiasConfig {
    fn default() -> Self {
        Self {
            tau_s: 100.0,
            window_s: 2.0,
            min_speed_m_s: 0.02,
            max_rate_rad_s: 0.01,
            max_disagreement_rad_s: 0.005,
            max_report_gap_s: 0.5,
        }
    }
}

/// Counters of the observer's windows.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WheelBiasStats {
    /// Windows whose sample was learnt.
    pub accepted: u64,
    /// Windows too slow to count as driving.
    pub too_slow: u64,
    /// Windows turning faster than `max_rate_rad_s` (bends, steering).
    pub turning: u64,
    /// Windows whose sample disagreed with the bias in use (slip, a stalled wheel, a dead
    /// encoder).
    pub disagreeing: u64,
    /// Windows broken by a gap in the reports, a report out of order or a non-finite angle.
    pub broken: u64,
}

/// What the wheels and the gyro accumulated over the current window.
#[derive(Debug, Clone, Copy, Default)]
struct Window {
    /// The gyro's integral about y, z, rad.
    gyro: Vector2<f64>,
    /// The wheels' turn about y, z, rad.
    wheels: Vector2<f64>,
    /// Mean travel of the contacts, m.
    travel_m: f64,
    /// Span, s.
    span_s: f64,
}

/// The observer: fed the gyro's raw samples and the wheels' angles, it yields bias samples.
#[derive(Debug, Clone)]
pub(crate) struct WheelRateBias {
    cfg: WheelBiasConfig,
    geometry: Option<WheelGeometry>,
    /// ∫ raw gyro dt since the chain began, rad; at `gyro_stamp_ns`.
    gyro_cum: Vector3<f64>,
    gyro_stamp_ns: Option<u64>,
    /// The last raw gyro sample, rad/s (extrapolates the integral to a report's stamp).
    gyro_last: Vector3<f64>,
    /// The previous report: stamp, wheel angles (rad), the gyro integral at its stamp.
    last_report: Option<(u64, [f64; 3], Vector3<f64>)>,
    window: Window,
    stats: WheelBiasStats,
}

impl WheelRateBias {
    pub(crate) fn new(cfg: WheelBiasConfig) -> Self {
        Self {
            cfg,
            geometry: None,
            gyro_cum: Vector3::zeros(),
            gyro_stamp_ns: None,
            gyro_last: Vector3::zeros(),
            last_report: None,
            window: Window::default(),
            stats: WheelBiasStats::default(),
        }
    }

    pub(crate) fn stats(&self) -> WheelBiasStats {
        self.stats
    }

    pub(crate) fn geometry(&self) -> Option<WheelGeometry> {
        self.geometry
    }

    /// A new geometry (or none): what was accumulated under the old one is dropped.
    pub(crate) fn set_geometry(&mut self, geometry: Option<WheelGeometry>) {
        self.geometry = geometry;
        self.restart();
    }

    /// Breaks the chain: the next gyro sample and report start it again.
    pub(crate) fn restart(&mut self) {
        self.gyro_stamp_ns = None;
        self.last_report = None;
        self.window = Window::default();
    }

    /// A raw gyro sample `w` (rad/s) integrated over `dt_s` up to `stamp_ns`; `None` for a
    /// sample not integrated (the first, or after a gap): the chain starts again there.
    pub(crate) fn on_gyro(&mut self, stamp_ns: u64, w: &Vector3<f64>, dt_s: Option<f64>) {
        match (dt_s, self.gyro_stamp_ns) {
            (Some(dt), Some(_)) => self.gyro_cum += w * dt,
            _ => {
                if self.gyro_stamp_ns.is_some() {
                    self.stats.broken += u64::from(self.window.span_s > 0.0);
                }
                self.restart();
                self.gyro_cum = Vector3::zeros();
            }
        }
        self.gyro_stamp_ns = Some(stamp_ns);
        self.gyro_last = *w;
    }

    /// A wheel report: the three wheels' angles (rad) at `stamp_ns`. Returns a bias sample
    /// about y and z (rad/s) and its weight in the low-pass when it closes a window that
    /// passes every test against `bias_yz`, the bias in use.
    pub(crate) fn on_wheels(
        &mut self,
        stamp_ns: u64,
        angles_rad: [f64; 3],
        bias_yz: Vector2<f64>,
    ) -> Option<(Vector2<f64>, f64)> {
        let (Some(g), Some(gyro_ns)) = (self.geometry, self.gyro_stamp_ns) else {
            return None;
        };
        if self.cfg.tau_s <= 0.0 {
            return None;
        }
        if !angles_rad.iter().all(|a| a.is_finite()) {
            self.break_window();
            return None;
        }
        // The gyro's integral at the report's own stamp, from the newest sample either side.
        let lead_s = (stamp_ns as f64 - gyro_ns as f64) * 1e-9;
        let cum = self.gyro_cum + self.gyro_last * lead_s;
        let (prev_ns, prev_angles, prev_cum) =
            self.last_report.replace((stamp_ns, angles_rad, cum))?;
        let span_s = (stamp_ns as f64 - prev_ns as f64) * 1e-9;
        if span_s <= 0.0 || span_s > self.cfg.max_report_gap_s {
            self.break_window();
            return None;
        }
        let gyro = cum - prev_cum;
        let (mut q, mut r, mut travel) = (0.0, 0.0, 0.0);
        for k in 0..3 {
            let d = g.wheel_radius_m * (angles_rad[k] - prev_angles[k]);
            let (sb, cb) = g.angles_rad[k].sin_cos();
            q += d * sb;
            r -= d * cb;
            travel += d / 3.0;
        }
        let scale = 2.0 / (3.0 * g.contact_radius_m);
        let w = &mut self.window;
        w.gyro += Vector2::new(gyro.y, gyro.z);
        w.wheels += Vector2::new(q, r) * scale;
        w.travel_m += travel;
        w.span_s += span_s;
        if w.span_s < self.cfg.window_s {
            return None;
        }
        let w = std::mem::take(&mut self.window);
        let t = w.span_s;
        let wheel_rate = w.wheels / t;
        let gyro_rate = w.gyro / t - bias_yz;
        let sample = (w.gyro - w.wheels) / t;
        if (w.travel_m / t).abs() < self.cfg.min_speed_m_s {
            self.stats.too_slow += 1;
            return None;
        }
        if wheel_rate.norm() > self.cfg.max_rate_rad_s || gyro_rate.norm() > self.cfg.max_rate_rad_s
        {
            self.stats.turning += 1;
            return None;
        }
        if (sample - bias_yz).amax() > self.cfg.max_disagreement_rad_s {
            self.stats.disagreeing += 1;
            return None;
        }
        self.stats.accepted += 1;
        Some((sample, t / (self.cfg.tau_s + t)))
    }

    fn break_window(&mut self) {
        self.stats.broken += 1;
        self.last_report = None;
        self.window = Window::default();
    }
}
