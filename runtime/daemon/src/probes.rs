//! The daemon's `probes` component: the probe service ([`pipebot_probes::ProbeService`]) on a
//! thread of its own, serving `pipebot probe …` (`pipebot/probe/control`) and forwarding to the
//! node's probe commands. Run by `pipebot run` when `probes.enabled` is true, and by
//! `--only probes` whatever it says. Its calibration record is `probes.calibration_file`,
//! which `run` has resolved against the config file's directory.

use std::time::Duration;

use pipebot_msgs::ComponentState;
use pipebot_probes::{NODE_TIMEOUT, ProbeService};

use crate::component::{Component, Context};

/// How often the service looks for requests and the node's replies: an operator's command
/// waits at most this long to be taken, against seconds of EZO processing.
pub const POLL: Duration = Duration::from_millis(10);

/// The probe service component.
pub struct Probes;

impl Component for Probes {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let probes = ctx.config().probes.clone();
        let mut svc = ProbeService::new(ctx.bus(), &probes, NODE_TIMEOUT)?;
        tracing::info!(
            record = %probes.calibration_file.display(),
            fitted = %probes.fitted.join(","),
            "probe service up (pipebot/probe/control)"
        );
        let mut last = svc.stats();
        while !ctx.should_stop() {
            svc.poll(pipebot_bus::monotonic_ns())?;
            let stats = svc.stats();
            if stats.timeouts > last.timeouts {
                tracing::warn!(
                    timeouts = stats.timeouts,
                    "the node did not answer a probe request in time"
                );
            }
            last = stats;
            ctx.tick(ComponentState::Running);
            ctx.sleep(POLL);
        }
        Ok(())
    }
}
