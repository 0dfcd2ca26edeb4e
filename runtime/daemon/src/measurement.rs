//! The daemon's `measurement` component: the measurement at each stop
//! ([`pipebot_measurement::MeasurementService`]), polled every 100 ms on its own thread. Run
//! by `pipebot run` when `probes.enabled` (and by `--only measurement`); the navigation
//! component then makes the dwells wait for it.

use std::time::Duration;

use pipebot_measurement::MeasurementService;
use pipebot_msgs::ComponentState;

use crate::component::{Component, Context};

/// How often the service takes what arrived: the probes read every ~2 s and the pressure at
/// 10 Hz (queues of 16 and more), and the navigator waits on the status, so 100 ms costs a
/// dwell at most that.
pub const POLL: Duration = Duration::from_millis(100);

/// The measurement service in its thread.
pub struct MeasurementComponent;

impl Component for MeasurementComponent {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let config = ctx.config().clone();
        let mut svc =
            MeasurementService::new(ctx.bus(), &config, config.probes.calibration_file.clone())?;
        if !config.probes.enabled {
            tracing::warn!("probes.enabled is false: no stop will be measured");
        }
        while !ctx.should_stop() {
            svc.poll(pipebot_bus::monotonic_ns());
            ctx.tick(ComponentState::Running);
            ctx.sleep(POLL);
        }
        let (c, s) = (svc.core().counts(), svc.counts());
        tracing::info!(
            stops = c.stops,
            done = c.done,
            aborted = c.aborted,
            evicted = c.evicted,
            not_measured = c.not_measured,
            publish_failures = s.publish_failures,
            calibration_errors = s.calibration_errors,
            refused = svc.refused(),
            missed = svc.missed(),
            "measurement stopped"
        );
        Ok(())
    }
}
