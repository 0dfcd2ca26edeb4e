//! The navigation component: the localizer (particle filter on the wheel odometry and the
//! rangefinder) and the navigator (the mission) back to back in one thread, woken by the
//! wheel reports. They share the mission's route: a mission started over
//! `pipebot/mission/control` with another route file re-creates the filter on it.

use std::sync::Arc;
use std::time::Duration;

use pipebot_localizer::{ParticleFilter, WheelOdometry};
use pipebot_msgs::{ComponentState, PoseEstimate, source, topics};
use pipebot_navigator::NavigatorService;
use pipebot_route::RouteMap;

use crate::component::{Component, Context};

/// HC-SR04 beam half-angle, degrees (the sensor's 15° cone).
const SONAR_HALF_ANGLE_DEG: f64 = 7.5;

/// With the wheels and the rangefinder silent (link down, MCU rebooting) no pose comes; the
/// navigator is then stepped on the last one (at rest) this often, ns, so that it still
/// follows the watchdog (pauses on its fault, resumes after it) and its status stays true.
const SILENT_STEP_NS: u64 = 100_000_000;

/// Localizer and navigator in one thread.
pub struct Navigation {
    /// The configured route (mission autostart), if any.
    pub route: Option<Arc<RouteMap>>,
}

impl Component for Navigation {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let config = ctx.config().clone();
        let bus = ctx.bus();
        let mut svc = NavigatorService::new(bus, &config)?;
        let mut wheels = bus.subscriber_with_wakeup(&topics::WHEELS)?;
        let mut range = bus.subscriber(&topics::RANGE)?;
        let mut pose_pub = bus.publisher(&topics::POSE, source::id(source::LOCALIZER, 0))?;
        let filter_for = |r: &RouteMap| {
            ParticleFilter::new(
                r.clone(),
                &config.localizer,
                SONAR_HALF_ANGLE_DEG.to_radians(),
                config.sonar.max_range_m,
            )
        };
        let mut filter: Option<ParticleFilter> = None;
        let mut odometry = WheelOdometry::from_robot(&config.robot);
        let mut mission_id = 0;
        if config.mission.autostart
            && let Some(route) = &self.route
        {
            match svc.start((**route).clone(), pipebot_bus::monotonic_ns()) {
                Ok(()) => tracing::info!(route = route.name(), "mission started (autostart)"),
                Err(e) => tracing::error!("mission refused: {e}"),
            }
        }
        let mut publish_failures = 0u64;
        let mut last_pose: Option<PoseEstimate> = None;
        let mut last_step_ns = 0u64;
        while !ctx.should_stop() {
            wheels.wait(Duration::from_millis(20))?;
            let now = pipebot_bus::monotonic_ns();
            svc.poll(now);
            let status = svc.navigator().status();
            if status.mission_id != mission_id {
                mission_id = status.mission_id;
                filter = svc.navigator().route().map(filter_for);
                odometry = WheelOdometry::from_robot(&config.robot);
                last_pose = None;
                tracing::info!(
                    mission = mission_id,
                    "localizer set up on the mission's route"
                );
            }
            let mut poses: [Option<PoseEstimate>; 2] = [None, None];
            while let Some(w) = wheels.receive_copy()? {
                if let (Some(f), Some(d)) = (filter.as_mut(), odometry.delta_m(&w)) {
                    f.predict(d, w.header.stamp_ns);
                    poses[0] = Some(f.estimate_wall_relative());
                }
            }
            while let Some(r) = range.receive_copy()? {
                if let Some(f) = filter.as_mut() {
                    f.update_range(&r);
                    poses[1] = Some(f.estimate_wall_relative());
                }
            }
            for pose in poses.into_iter().flatten() {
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
