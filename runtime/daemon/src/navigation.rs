//! The navigation component: the localizer (particle filter on the wheel odometry and the
//! rangefinder) and the navigator (the mission) back to back in one thread, stepped at
//! `localizer.rate_hz` (50 Hz). Each step feeds the filter the wheel and range reports queued
//! since the last one, in stamp order, then publishes one pose and steps the navigator. Woken
//! by every 200 Hz wheel report instead, the thread cost three times the CPU (`cargo bench -p
//! pipebot --bench resources`) for a pose no consumer needs at that rate: the controller runs
//! on the IMU and the wheels in the driver thread, and the navigator's decisions move the
//! robot by a millimetre in 20 ms at the approach speed. The lockstep simulation steps its
//! navigation at the same rate. Both share the mission's route: a mission started over
//! `pipebot/mission/control` with another route file re-creates the filter on it, built with
//! the route's reading and checks on the navigator's route-loader thread (see
//! [`pipebot_navigator::service`]), so the steps go on meanwhile.

use std::sync::Arc;
use std::time::{Duration, Instant};

use pipebot_bus::{BusError, Subscriber};
use pipebot_core::HCSR04_HALF_ANGLE_DEG;
use pipebot_localizer::{ParticleFilter, WheelOdometry};
use pipebot_msgs::{ComponentState, PoseEstimate, RangeSample, WheelState, source, topics};
use pipebot_navigator::NavigatorService;
use pipebot_route::RouteMap;

use crate::component::{Component, Context};

/// With the wheels and the rangefinder silent (link down, MCU rebooting) no pose comes; the
/// navigator is then stepped on the last one (at rest) this often, ns, so that it still
/// follows the watchdog (pauses on its fault, resumes after it) and its status stays true.
const SILENT_STEP_NS: u64 = 100_000_000;

/// Range reports one step takes (the `pipebot/range` queue holds 8; more wait for the next).
const RANGE_BATCH: usize = 8;

/// Feeds the reports queued since the last step to the filter in stamp order: each wheel
/// report's odometry as its own prediction, each echo after the reports stamped before it.
/// (Taken as batches instead — the odometry as one prediction, then the echoes — the
/// estimates at the wall stops came out up to 17 mm off in lockstep against 6 mm.) Returns
/// whether the filter changed. With no filter (no mission) the reports are only consumed.
fn take_reports(
    mut filter: Option<&mut ParticleFilter>,
    odometry: &mut WheelOdometry,
    wheels: &mut Subscriber<WheelState>,
    range: &mut Subscriber<RangeSample>,
) -> Result<bool, BusError> {
    let mut echoes = [RangeSample::default(); RANGE_BATCH];
    let mut n_echoes = 0;
    while n_echoes < RANGE_BATCH
        && let Some(r) = range.receive_copy()?
    {
        echoes[n_echoes] = r;
        n_echoes += 1;
    }
    let mut next_echo = 0;
    let mut changed = false;
    while let Some(w) = wheels.receive_copy()? {
        while next_echo < n_echoes && echoes[next_echo].header.stamp_ns <= w.header.stamp_ns {
            if let Some(f) = filter.as_deref_mut() {
                f.update_range(&echoes[next_echo]);
                changed = true;
            }
            next_echo += 1;
        }
        if let (Some(d), Some(f)) = (odometry.delta_m(&w), filter.as_deref_mut()) {
            f.predict(d, w.header.stamp_ns);
            changed = true;
        }
    }
    for echo in &echoes[next_echo..n_echoes] {
        if let Some(f) = filter.as_deref_mut() {
            f.update_range(echo);
            changed = true;
        }
    }
    Ok(changed)
}

/// Localizer and navigator in one thread.
pub struct Navigation {
    /// The configured route (mission autostart), if any.
    pub route: Option<Arc<RouteMap>>,
}

impl Component for Navigation {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let config = ctx.config().clone();
        let bus = ctx.bus();
        // The localizer on a started route is built on the route loader's thread with the
        // route's check: seconds for a long route (its range table), which this thread must
        // not spend between two steps.
        let prepare = {
            let (localizer, max_range_m) = (config.localizer.clone(), config.sonar.max_range_m);
            move |r: &RouteMap| {
                ParticleFilter::new(
                    r.clone(),
                    &localizer,
                    HCSR04_HALF_ANGLE_DEG.to_radians(),
                    max_range_m,
                )
            }
        };
        let mut svc = NavigatorService::with_preparation(bus, &config, Box::new(prepare))?;
        // With probes, a stop that names a measurement lasts until it is over (the
        // measurement component's Done), at most its settling timeout and a margin for the
        // status to arrive when the mission sets no dwell cap.
        svc.set_wait_for_measurement(config.probes.enabled, config.probes.settle_timeout_s + 5.0);
        // The localizer steers the mission: only the daemon's drivers count.
        let mut wheels = bus.subscriber(&topics::WHEELS)?.only_from_daemon(bus);
        let mut range = bus.subscriber(&topics::RANGE)?.only_from_daemon(bus);
        let mut pose_pub = bus.publisher(&topics::POSE, source::id(source::LOCALIZER, 0))?;
        let mut filter: Option<ParticleFilter> = None;
        let mut odometry = WheelOdometry::from_robot(&config.robot);
        if config.mission.autostart
            && let Some(route) = &self.route
        {
            // Set up on the loader's thread like a requested start: the steps begin at once
            // (a long route's localizer takes seconds, past the loop's watchdog deadline).
            match svc.autostart((**route).clone(), pipebot_bus::monotonic_ns()) {
                Ok(()) => tracing::info!(
                    route = route.name(),
                    "mission autostart: setting up the localizer on the route"
                ),
                Err(e) => tracing::error!("mission refused: {e}"),
            }
        }
        let mut publish_failures = 0u64;
        let mut last_pose: Option<PoseEstimate> = None;
        let mut last_step_ns = 0u64;
        let period = Duration::from_secs_f64(1.0 / config.localizer.rate_hz);
        let mut next_step = Instant::now();
        while !ctx.should_stop() {
            // A late step is not caught up with a burst: the queued reports are one batch.
            let now = Instant::now();
            next_step = (next_step + period).max(now);
            std::thread::sleep(next_step - now);
            let now = pipebot_bus::monotonic_ns();
            if let Some(new_filter) = svc.poll(now) {
                filter = Some(new_filter);
                odometry = WheelOdometry::from_robot(&config.robot);
                last_pose = None;
                tracing::info!(
                    mission = svc.navigator().status().mission_id,
                    "localizer set up on the mission's route"
                );
            }
            let stepped = take_reports(filter.as_mut(), &mut odometry, &mut wheels, &mut range)?;
            if stepped && let Some(f) = filter.as_ref() {
                let pose = f.estimate_wall_relative();
                if pose_pub.publish(pose).is_err() {
                    publish_failures += 1;
                }
                last_step_ns = pipebot_bus::monotonic_ns();
                svc.on_pose(&pose, last_step_ns);
                last_pose = Some(pose);
            }
            let now = pipebot_bus::monotonic_ns();
            if let Some(mut pose) = last_pose
                && now.saturating_sub(last_step_ns) >= SILENT_STEP_NS
            {
                // Not republished: the localizer has nothing new to say. No speed either: the
                // motors stop without the link (gate, MCU timeout), and a stale speed would be
                // integrated or extrapolated as if the robot still moved.
                pose.speed_m_s = 0.0;
                last_step_ns = now;
                svc.on_pose(&pose, now);
            }
            ctx.tick(ComponentState::Running);
        }
        if publish_failures > 0 {
            tracing::warn!(publish_failures, "pose samples not published");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_bus::{Bus, BusOptions};
    use pipebot_config::Config;
    use pipebot_msgs::RangeStatus;

    fn filter(config: &Config, route: &RouteMap) -> ParticleFilter {
        ParticleFilter::new(
            route.clone(),
            &config.localizer,
            HCSR04_HALF_ANGLE_DEG.to_radians(),
            config.sonar.max_range_m,
        )
    }

    fn wheel(k: u32, config: &Config) -> WheelState {
        let mut w = WheelState::default();
        w.header.stamp_ns = u64::from(k) * 5_000_000;
        // 1 cm per report on every wheel.
        w.angle_rad = [f64::from(k) * 0.01 / config.robot.wheel_radius_m; 3];
        w
    }

    #[test]
    fn an_echo_meets_the_odometry_up_to_its_own_stamp() {
        let dir = tempfile::tempdir().unwrap();
        let bus = Bus::open(&BusOptions {
            root: Some(dir.path().join("bus")),
            prefix: Some(format!("pbnav{}_", std::process::id())),
            ..BusOptions::new("nav")
        })
        .unwrap();
        let config = Config::default();
        let route = RouteMap::from_toml_str(
            include_str!("../../../deploy/routes/default.toml"),
            "default",
        )
        .unwrap();
        let mut wheels = bus.subscriber(&topics::WHEELS).unwrap();
        let mut range = bus.subscriber(&topics::RANGE).unwrap();
        let mut wheels_pub = bus
            .publisher(&topics::WHEELS, source::id(source::MOTOR, 0))
            .unwrap();
        let mut range_pub = bus
            .publisher(&topics::RANGE, source::id(source::HCSR04, 0))
            .unwrap();
        // Reports at 0, 5, 10, 15, 20 ms and an echo at 12 ms, queued as in one step.
        let reports: Vec<WheelState> = (0..5).map(|k| wheel(k, &config)).collect();
        let mut echo = RangeSample {
            range_m: 2.0,
            status: RangeStatus::Valid.into(),
            ..RangeSample::default()
        };
        echo.header.stamp_ns = 12_000_000;
        for w in &reports {
            wheels_pub.publish(*w).unwrap();
        }
        range_pub.publish(echo).unwrap();

        let mut under_test = filter(&config, &route);
        let mut odometry = WheelOdometry::from_robot(&config.robot);
        assert!(
            take_reports(
                Some(&mut under_test),
                &mut odometry,
                &mut wheels,
                &mut range
            )
            .unwrap()
        );
        assert!(
            wheels.receive_copy().unwrap().is_none() && range.receive_copy().unwrap().is_none()
        );

        // By hand: the reports to 10 ms, the echo, the reports to 20 ms.
        let deltas: Vec<f64> = {
            let mut o = WheelOdometry::from_robot(&config.robot);
            reports.iter().map(|w| o.delta_m(w).unwrap()).collect()
        };
        let mut in_order = filter(&config, &route);
        let mut batched = filter(&config, &route);
        for (w, d) in reports.iter().zip(&deltas) {
            if w.header.stamp_ns == 15_000_000 {
                in_order.update_range(&echo);
            }
            in_order.predict(*d, w.header.stamp_ns);
            batched.predict(*d, w.header.stamp_ns);
        }
        // And with the echo after all the odometry, the order this replaced.
        batched.update_range(&echo);

        let got = under_test.estimate_wall_relative();
        let want = in_order.estimate_wall_relative();
        let other = batched.estimate_wall_relative();
        assert_eq!(
            (got.arc_length_m, got.std_m),
            (want.arc_length_m, want.std_m)
        );
        assert_ne!(
            (got.arc_length_m, got.std_m),
            (other.arc_length_m, other.std_m),
            "the test cannot tell the orders apart"
        );
    }
}
