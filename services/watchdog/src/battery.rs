//! Battery range: the charge left (capacity minus the measured draw, coulomb counting on the
//! motor currents plus the electronics' own load) against the energy the robot needs per
//! metre (learned on the way, the planner's nominal figure until then), compared with the
//! distance to the nearest way out.

use pipebot_config::{BatteryConfig, WatchdogConfig};
use pipebot_msgs::WheelState;

use crate::persist::secs;

/// Energy bookkeeping of one mission.
#[derive(Debug, Clone)]
pub struct BatteryMonitor {
    capacity_wh: f64,
    electronics_w: f64,
    nominal_wh_per_m: f64,
    learn_m: f64,
    margin: f64,
    used_wh: f64,
    travelled_m: f64,
    last_stamp_ns: Option<u64>,
    last_x_m: Option<f64>,
    wheel_radius_m: f64,
    nominal_v: f64,
}

/// The battery's verdict.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryRange {
    /// Energy left, Wh.
    pub remaining_wh: f64,
    /// Energy per metre used for the judgement, Wh/m.
    pub wh_per_m: f64,
    /// Distance the remaining energy covers, m.
    pub range_m: f64,
}

impl BatteryMonitor {
    /// A full battery of `battery`'s capacity.
    pub fn new(battery: &BatteryConfig, cfg: &WatchdogConfig, wheel_radius_m: f64) -> Self {
        Self {
            capacity_wh: battery.capacity_ah * battery.nominal_v,
            electronics_w: battery.electronics_w,
            nominal_wh_per_m: cfg.battery_nominal_wh_per_m,
            learn_m: cfg.battery_learn_m,
            margin: cfg.battery_margin_fraction,
            used_wh: 0.0,
            travelled_m: 0.0,
            last_stamp_ns: None,
            last_x_m: None,
            wheel_radius_m,
            nominal_v: battery.nominal_v,
        }
    }

    /// A wheel report: integrates the draw since the last one and the distance travelled.
    /// Currents are the driver's (measured, or estimated from the motor model).
    pub fn on_wheels(&mut self, w: &WheelState) {
        let t = w.header.stamp_ns;
        let x = w.angle_rad.iter().sum::<f64>() / 3.0 * self.wheel_radius_m;
        if let (Some(t0), Some(x0)) = (self.last_stamp_ns, self.last_x_m) {
            let dt = secs(t.saturating_sub(t0));
            // Reports more than a second apart (a link outage) are not integrated: the draw in
            // between is unknown, and braked motors draw nothing.
            if dt > 0.0 && dt < 1.0 {
                let v = if w.battery_v.is_finite() && w.battery_v > 0.0 {
                    f64::from(w.battery_v)
                } else {
                    self.nominal_v
                };
                let motor_w: f64 = w.current_a.iter().map(|&i| v * f64::from(i).abs()).sum();
                self.used_wh += (motor_w + self.electronics_w) * dt / 3600.0;
            }
            self.travelled_m += (x - x0).abs();
        }
        self.last_stamp_ns = Some(t);
        self.last_x_m = Some(x);
    }

    /// Energy used so far, Wh.
    pub fn used_wh(&self) -> f64 {
        self.used_wh
    }

    /// What is left and how far it goes.
    pub fn range(&self) -> BatteryRange {
        let remaining_wh = (self.capacity_wh - self.used_wh).max(0.0);
        let wh_per_m = if self.travelled_m >= self.learn_m {
            (self.used_wh / self.travelled_m).max(self.nominal_wh_per_m * 0.1)
        } else {
            self.nominal_wh_per_m
        };
        BatteryRange {
            remaining_wh,
            wh_per_m,
            range_m: remaining_wh / wh_per_m,
        }
    }

    /// Whether the remaining range is short of `way_out_m` (the distance to the nearest exit)
    /// plus the margin; returns the range when it is.
    pub fn short_of(&self, way_out_m: f64) -> Option<BatteryRange> {
        let r = self.range();
        (r.range_m < way_out_m.max(0.0) * (1.0 + self.margin)).then_some(r)
    }
}

#[cfg(test)]
mod tests {
    use pipebot_config::Config;

    use super::*;

    #[test]
    fn the_draw_is_integrated_and_the_range_learned_from_it() {
        let c = Config::default();
        let mut b = BatteryMonitor::new(&c.battery, &c.watchdog, 0.05);
        let mut w = WheelState {
            battery_v: 12.0,
            current_a: [0.5; 3],
            ..WheelState::default()
        };
        // 100 s at 18 W + electronics while travelling 0.02 m/s: 2 m.
        for k in 0..=20_000u64 {
            w.header.stamp_ns = k * 5_000_000;
            let x = 0.02 * k as f64 * 0.005 / 0.05;
            w.angle_rad = [x; 3];
            b.on_wheels(&w);
        }
        let expect_wh = (18.0 + c.battery.electronics_w) * 100.0 / 3600.0;
        assert!((b.used_wh() - expect_wh).abs() < 1e-3, "{}", b.used_wh());
        let r = b.range();
        assert!((r.wh_per_m - expect_wh / 2.0).abs() < 1e-4, "{r:?}");
        assert!(b.short_of(r.range_m).is_some());
        assert!(b.short_of(r.range_m / 2.0).is_none());
    }
}
