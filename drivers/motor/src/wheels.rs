//! What the MCU reports about the wheels and the supply: `Status` (battery, measured
//! currents, faults) and `EncoderCounts` turned into the `pipebot/wheels` state — counts
//! continuous across wraps and MCU resets, angles, edge-timed speeds, the applied voltages,
//! and currents measured or estimated from the motor model.

use pipebot_msgs::{MotorMode as BusMotorMode, MotorModeCode, WheelState};
use pipebot_wire::{EncoderCounts, Faults, Status, TimeBase};

use crate::{MOTORS, MotorDriver, Output};

impl MotorDriver {
    /// A `Status` report: battery voltage, measured currents, faults.
    pub fn on_status(&mut self, status: &Status) {
        self.stats.status_reports += 1;
        self.battery_v = Some(f64::from(status.battery_mv) / 1000.0);
        self.measured_current_a = status
            .motor_current_ma
            .map(|c| c.map(|ma| f64::from(ma) / 1000.0));
        if self.current_sense && self.measured_current_a.is_none() {
            if self.stats.current_sense_missing == 0 {
                tracing::warn!(
                    "motor: current_sense is configured but the MCU sends no currents; \
                     estimating from the motor model"
                );
            }
            self.stats.current_sense_missing += 1;
        }
        let was = self.faults.contains(Faults::MOTOR_TIMEOUT);
        let now = status.faults.contains(Faults::MOTOR_TIMEOUT);
        if now && !was {
            self.stats.mcu_motor_timeouts += 1;
            tracing::warn!("motor: MCU braked by its own motor timeout");
        }
        self.faults = status.faults;
    }

    /// An encoder report: cumulative counts (`encoder_polarity` applied, positive = forward; continuous
    /// across MCU resets), wheel angles and speeds, with the driver's current outputs, the
    /// battery voltage (NaN before the first `Status`) and currents. `frame_time_us` is the
    /// frame header's MCU time (counts latched).
    pub fn on_encoder_counts(
        &mut self,
        report: &EncoderCounts,
        frame_time_us: u32,
        time: &dyn TimeBase,
    ) -> WheelState {
        self.stats.encoder_reports += 1;
        let mut ws = WheelState::default();
        ws.header.stamp_ns = time.host_ns(frame_time_us);
        for i in 0..MOTORS {
            let raw = report.counts[i];
            let p = i64::from(self.encoder_polarity[i]);
            if let Some(last) = self.last_raw[i] {
                self.counts[i] =
                    self.counts[i].saturating_add(i64::from(raw.wrapping_sub(last)) * p);
            }
            self.last_raw[i] = Some(raw);
            let edge = report.last_edge_us[i];
            let cps = self.estimators[i].update(self.counts[i], edge, frame_time_us);
            self.speed_rad_s[i] = cps * self.rad_per_count;

            // Truncation intended: the published i32 counts wrap like the MCU's.
            ws.counts[i] = self.counts[i] as i32;
            ws.last_edge_ns[i] = if edge == 0 { 0 } else { time.host_ns(edge) };
            ws.angle_rad[i] = self.counts[i] as f64 * self.rad_per_count;
            ws.speed_rad_s[i] = self.speed_rad_s[i] as f32;
            ws.applied_v[i] = self.applied_v[i];
            ws.modes[i] = MotorModeCode::from(self.modes[i]);
        }
        ws.battery_v = self.battery_v.map_or(f32::NAN, |b| b as f32);
        match self.measured_current_a {
            Some(c) if self.current_sense => {
                ws.current_measured = 1;
                for ((current, &measured), &v) in
                    ws.current_a.iter_mut().zip(&c).zip(&self.applied_v)
                {
                    // The sense resistor gives a magnitude; its direction is the drive's.
                    let sign = if v < 0.0 { -1.0 } else { 1.0 };
                    *current = (sign * measured) as f32;
                }
            }
            _ => {
                for i in 0..MOTORS {
                    ws.current_a[i] = self.estimated_current_a(i) as f32;
                }
            }
        }
        ws.gated = u8::from(matches!(self.last_output, Some((Output::GateBrake, _))));
        // Wrapping like the message's counter.
        ws.gate_interruptions = self.stats.drive_interruptions as u32;
        ws
    }

    /// Motor current of motor `i` from the model, A: drive `(V − k_e·G·ω)/R`, brake (terminals
    /// shorted) `−k_e·G·ω/R`, coast 0.
    pub(crate) fn estimated_current_a(&self, i: usize) -> f64 {
        let motor_speed = self.speed_rad_s[i] * self.gear_ratio;
        match self.modes[i] {
            BusMotorMode::Drive => self
                .model
                .current_a(f64::from(self.applied_v[i]), motor_speed),
            BusMotorMode::Brake => self.model.current_a(0.0, motor_speed),
            BusMotorMode::Coast => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use pipebot_config::MotorConfig;

    use pipebot_wire::{EncoderCounts, Faults, Outbox, Status};

    use crate::test_support::*;
    use crate::*;

    #[test]
    fn status_battery_currents_and_faults() {
        let mut d = driver(MotorConfig {
            current_sense: true,
            ..cfg()
        });
        let mut out = Outbox::new();
        d.on_link_up(0, &mut out);
        d.on_status(&Status {
            battery_mv: 11_870,
            motor_current_ma: Some([470, 0, 1_200]),
            faults: Faults::MOTOR_TIMEOUT,
            rx_frame_errors: 0,
            tx_frames_dropped: 0,
        });
        assert_eq!(d.battery_v(), Some(11.87));
        assert_eq!(d.stats().mcu_motor_timeouts, 1);
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert_eq!(ws.current_measured, 1);
        assert_eq!(ws.current_a, [0.47, 0.0, 1.2]);
        assert!((ws.battery_v - 11.87).abs() < 1e-6);
        assert_eq!(ws.gated, 1);
        // The fault stays set: not counted again; a new rising edge is.
        d.on_status(&status(11_870).with_faults(Faults::MOTOR_TIMEOUT));
        d.on_status(&status(11_870));
        d.on_status(&status(11_870).with_faults(Faults::MOTOR_TIMEOUT));
        assert_eq!(d.stats().mcu_motor_timeouts, 2);
        // current_sense configured but no currents: estimate, counted.
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert_eq!(ws.current_measured, 0);
        assert_eq!(d.stats().current_sense_missing, 3);
    }

    trait WithFaults {
        fn with_faults(self, f: Faults) -> Self;
    }

    impl WithFaults for Status {
        fn with_faults(mut self, f: Faults) -> Self {
            self.faults = f;
            self
        }
    }

    #[test]
    fn battery_nan_before_status() {
        let mut d = driver(cfg());
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert!(ws.battery_v.is_nan());
    }

    #[test]
    fn estimated_current_from_the_model() {
        let (mut d, mut out) = ready(cfg());
        let rpc = d.rad_per_count();
        // Wheel turning at 10 rad/s: counts per second = 10 / rad_per_count.
        let cps = 10.0 / rpc;
        let report = |d: &mut MotorDriver, t_us: u32| {
            let n = (cps * f64::from(t_us) * 1e-6).floor();
            let edge = (n / cps * 1e6).round() as u32;
            d.on_encoder_counts(
                &EncoderCounts {
                    counts: [n as i32; 3],
                    last_edge_us: [edge.max(1); 3],
                },
                t_us,
                &TB,
            )
        };
        d.on_command(&cmd([12.0, 0.0, 12.0], 0), 0, &mut out);
        report(&mut d, 1_000_000);
        report(&mut d, 1_005_000);
        let ws = report(&mut d, 1_010_000);
        assert!(
            (ws.speed_rad_s[0] - 10.0).abs() < 0.05,
            "{:?}",
            ws.speed_rad_s
        );
        assert_eq!(ws.current_measured, 0);
        assert!((ws.current_a[0] - 0.47).abs() < 0.01, "{:?}", ws.current_a);
        // 0 V drive against 10 rad/s: back-EMF drives current backwards.
        assert!(ws.current_a[1] < -1.0);
    }

    /// Simulates a wheel at a constant speed: x4 edges at exact times, reports every 5 ms.
    struct Wheel {
        cps: f64,
        stop_at_us: Option<u64>,
    }

    impl Wheel {
        /// Count and last edge time at MCU time `t_us` (edges at k / cps, k ≥ 1).
        fn at(&self, t_us: u64) -> (i32, u32) {
            let t_moving = self.stop_at_us.map_or(t_us, |s| t_us.min(s));
            let n = (self.cps * t_moving as f64 * 1e-6).floor();
            if n < 1.0 {
                return (0, 0);
            }
            let edge = (n / self.cps * 1e6).round() as u64;
            (n as i32, edge as u32)
        }
    }

    fn run_wheel(wheel: &Wheel, polarity: i8, until_us: u64) -> Vec<(u64, f32)> {
        let mut d = driver(MotorConfig {
            encoder_polarity: [polarity, 1, 1],
            ..cfg()
        });
        let mut speeds = vec![];
        let mut t = 5_000u64;
        while t <= until_us {
            let (n, edge) = wheel.at(t);
            let ws = d.on_encoder_counts(
                &EncoderCounts {
                    counts: [n, 0, 0],
                    last_edge_us: [edge, 0, 0],
                },
                t as u32,
                &TB,
            );
            speeds.push((t, ws.speed_rad_s[0]));
            t += 5_000;
        }
        speeds
    }

    #[test]
    fn velocity_accurate_at_high_tick_rate() {
        let d = driver(cfg());
        let omega = 10.0; // rad/s at the wheel: ~2381 counts/s, ~12 per report
        let wheel = Wheel {
            cps: omega / d.rad_per_count(),
            stop_at_us: None,
        };
        for (t, w) in run_wheel(&wheel, 1, 2_000_000).into_iter().skip(2) {
            assert!((f64::from(w) - omega).abs() < 0.02 * omega, "{t}: {w}");
        }
    }

    #[test]
    fn velocity_accurate_at_low_tick_rate_and_decays_when_stopped() {
        let d = driver(cfg());
        let omega = 0.05; // rad/s: ~11.9 counts/s, one edge every ~84 ms, reports every 5 ms
        let cps = omega / d.rad_per_count();
        assert!(cps < 12.0);
        let wheel = Wheel {
            cps,
            stop_at_us: Some(3_000_000),
        };
        let speeds = run_wheel(&wheel, 1, 6_000_000);
        // Accurate within 2 % once two edges have been seen (edge 2 at ~168 ms).
        for &(t, w) in speeds
            .iter()
            .filter(|(t, _)| (200_000..3_000_000).contains(t))
        {
            assert!(
                (f64::from(w) - omega).abs() < 0.02 * omega,
                "{t} µs: {w} rad/s"
            );
        }
        // A naive counts-per-report-period estimate would read 0 most of the time and
        // ~12× the speed at every edge: the edge times matter.
        // After the stop: decays monotonically, then exactly 0.
        let after: Vec<f32> = speeds
            .iter()
            .filter(|(t, _)| *t >= 3_000_000)
            .map(|&(_, w)| w)
            .collect();
        assert!(after.windows(2).all(|w| w[1] <= w[0]));
        let (_, at_3_4) = speeds.iter().find(|(t, _)| *t == 3_400_000).unwrap();
        assert!(f64::from(*at_3_4) < 0.5 * omega, "{at_3_4}");
        assert_eq!(*after.last().unwrap(), 0.0);
    }

    #[test]
    fn velocity_decays_when_a_fast_wheel_stops() {
        let d = driver(cfg());
        let omega = 10.0;
        let wheel = Wheel {
            cps: omega / d.rad_per_count(),
            stop_at_us: Some(1_000_000),
        };
        let speeds = run_wheel(&wheel, 1, 2_000_000);
        let (_, w) = speeds.iter().find(|(t, _)| *t == 1_020_000).unwrap();
        // 20 ms after the last edge: at most 1 count / 20 ms = 50 counts/s.
        assert!(f64::from(*w) <= 50.0 * d.rad_per_count() + 1e-6, "{w}");
        assert_eq!(speeds.last().unwrap().1, 0.0);
    }

    #[test]
    fn encoder_polarity_flips_counts_angle_and_speed() {
        let d = driver(cfg());
        let omega = 10.0;
        let wheel = Wheel {
            cps: omega / d.rad_per_count(),
            stop_at_us: None,
        };
        let fwd = run_wheel(&wheel, 1, 100_000);
        let rev = run_wheel(&wheel, -1, 100_000);
        let (_, w_fwd) = fwd.last().unwrap();
        let (_, w_rev) = rev.last().unwrap();
        assert!(*w_fwd > 9.8);
        assert!((w_fwd + w_rev).abs() < 1e-6, "{w_fwd} {w_rev}");

        let mut d = driver(MotorConfig {
            encoder_polarity: [1, -1, 1],
            // The drive polarity must not touch the counts.
            polarity: [-1, -1, -1],
            ..cfg()
        });
        let ws = d.on_encoder_counts(
            &EncoderCounts {
                counts: [100, 100, 100],
                last_edge_us: [10; 3],
            },
            20,
            &TB,
        );
        assert_eq!(ws.counts, [0; 3], "the first report is the reference");
        let ws = d.on_encoder_counts(
            &EncoderCounts {
                counts: [1596, 1596, 1596],
                last_edge_us: [1000; 3],
            },
            1010,
            &TB,
        );
        // 1496 counts = one wheel revolution (4 · 11 · 34).
        assert_eq!(ws.counts, [1496, -1496, 1496]);
        assert!((ws.angle_rad[0] - TAU).abs() < 1e-9);
        assert!((ws.angle_rad[1] + TAU).abs() < 1e-9);
        assert_eq!(ws.last_edge_ns, [1_000_000; 3]);
        assert_eq!(ws.header.stamp_ns, 1_010_000);
    }

    #[test]
    fn counts_continue_across_wrap_and_mcu_reset() {
        let mut d = driver(cfg());
        let mut out = Outbox::new();
        let rep = |c: i32| EncoderCounts {
            counts: [c; 3],
            last_edge_us: [5; 3],
        };
        d.on_encoder_counts(&rep(i32::MAX - 10), 10, &TB);
        let ws = d.on_encoder_counts(&rep(i32::MIN + 9), 20, &TB);
        assert_eq!(ws.counts[0], 20);
        // MCU reset: counts restart at 0; the published counts do not jump.
        d.on_link_up(0, &mut out);
        d.on_encoder_counts(&rep(0), 10, &TB);
        let ws = d.on_encoder_counts(&rep(5), 20, &TB);
        assert_eq!(ws.counts[0], 25);
    }
}
