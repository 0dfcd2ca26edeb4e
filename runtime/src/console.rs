//! The live console of `pipebot run --sim`: once a second, one line of what the robot is
//! doing, read from the bus like any other diagnostic tool (polled, no listener).

use std::time::{Duration, Instant};

use pipebot_msgs::{ComponentState, RangeStatus, topics};

use pipebot_daemon::component::{Component, Context, Spec};

/// The console component of `pipebot run --sim`: one line a second of what the robot is
/// doing, under the tools' source id (no daemon component uses it).
pub fn spec() -> Spec {
    Spec {
        name: "console",
        source: pipebot_msgs::source::TOOL,
        about: "prints the robot's state once a second (run --sim)",
        factory: std::sync::Arc::new(|_| Ok(Box::new(Console))),
    }
}

/// Prints link state, IMU rate and reading, attitude, controller phase, range, wheel speeds
/// and speed along the pipe.
pub struct Console;

impl Component for Console {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let bus = ctx.bus();
        let mut imu = bus.subscriber(&topics::IMU)?;
        let mut range = bus.subscriber(&topics::RANGE)?;
        let mut wheels = bus.subscriber(&topics::WHEELS)?;
        let mut link = bus.subscriber(&topics::LINK)?;
        let mut control = bus.subscriber(&topics::CONTROLLER_STATUS)?;
        let mut attitude = bus.subscriber(&topics::ATTITUDE)?;
        let (mut last_control, mut last_attitude) = (None, None);
        let wheel_radius = ctx.config().robot.wheel_radius_m;
        let start = Instant::now();
        let mut next = start + Duration::from_secs(1);
        let (mut last_imu, mut last_range, mut last_wheels, mut last_link) =
            (None, None, None, None);
        let mut imu_stamps: (u64, u64, u64) = (0, 0, 0); // first, last, count this second
        while !ctx.should_stop() {
            while let Some(s) = imu.receive_copy()? {
                let t = s.header.stamp_ns;
                if imu_stamps.2 == 0 {
                    imu_stamps.0 = t;
                }
                imu_stamps.1 = t;
                imu_stamps.2 += 1;
                last_imu = Some(s);
            }
            if let Some(s) = range.latest()? {
                last_range = Some(s);
            }
            if let Some(s) = wheels.latest()? {
                last_wheels = Some(s);
            }
            if let Some(s) = link.latest()? {
                last_link = Some(s);
            }
            if let Some(s) = control.latest()? {
                last_control = Some(s);
            }
            if let Some(s) = attitude.latest()? {
                last_attitude = Some(s);
            }
            if Instant::now() >= next {
                next += Duration::from_secs(1);
                let rate = if imu_stamps.2 > 1 && imu_stamps.1 > imu_stamps.0 {
                    (imu_stamps.2 - 1) as f64 / ((imu_stamps.1 - imu_stamps.0) as f64 * 1e-9)
                } else {
                    0.0
                };
                imu_stamps = (0, 0, 0);
                let link_s = last_link
                    .and_then(|l| l.state.get())
                    .map_or("?", |s| s.name());
                let imu_s = last_imu.map_or("-".to_owned(), |s| {
                    format!(
                        "{rate:5.1} Hz a=[{:5.2} {:5.2} {:5.2}] m/s²",
                        s.accel_m_s2[0], s.accel_m_s2[1], s.accel_m_s2[2]
                    )
                });
                let range_s = last_range.map_or("-".to_owned(), |r| match r.status.get() {
                    Some(RangeStatus::Valid) => format!("{:.3} m", r.range_m),
                    Some(other) => other.name().to_owned(),
                    None => "?".to_owned(),
                });
                let wheel_s = last_wheels.map_or("-".to_owned(), |w| {
                    let mean = w.speed_rad_s.iter().map(|v| *v as f64).sum::<f64>() / 3.0;
                    format!(
                        "[{:5.2} {:5.2} {:5.2}] rad/s  v={:5.3} m/s  battery {:.1} V",
                        w.speed_rad_s[0],
                        w.speed_rad_s[1],
                        w.speed_rad_s[2],
                        mean * wheel_radius,
                        w.battery_v
                    )
                });
                let att_s = last_attitude.map_or("-".to_owned(), |a| {
                    if a.valid == 1 {
                        format!(
                            "φ {:+5.1}° ψ {:+5.1}°",
                            a.phi_rad.to_degrees(),
                            a.psi_rad.to_degrees()
                        )
                    } else {
                        "aligning".to_owned()
                    }
                });
                let phase_s = last_control
                    .and_then(|c| c.phase.get())
                    .map_or("-", |p| p.name());
                // The console is for a person watching: a closed or full stdout ends nothing.
                let _ = crate::outln!(
                    "t={:6.1}s  link {link_s:<11}  imu {imu_s}  {att_s}  phase {phase_s}  range {range_s}  wheels {wheel_s}",
                    start.elapsed().as_secs_f64()
                );
            }
            ctx.tick(ComponentState::Running);
            ctx.sleep(Duration::from_millis(50));
        }
        Ok(())
    }
}
