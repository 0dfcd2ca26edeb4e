//! The controller in a process of its own (`pipebot run --only controller`), beside a process
//! running `mcu` (the driver thread, the attitude filter).
//!
//! It is woken by the attitude samples the driver thread publishes and runs one control step
//! per sample, as the controller in the driver thread does, in a thread of the `controller`
//! real-time class (`[realtime]`, runtime/daemon/src/rt.rs). Two things cross the processes:
//! * its motor commands reach the driver thread a scheduling delay after their stamp; the
//!   motor driver's command timeout is stretched by the measured delay (pipebot-motor), so
//!   the gate does not brake and release the motors between two commands;
//! * the pipe frame follows the bends: each completed phase-3 turn is counted and carried by
//!   every `pipebot/controller/status` (`frame_turns`, `frame_turn_wxyz`); the driver thread
//!   re-bases its attitude filter once per new count, and the estimates say by how many
//!   turns their filter has been re-based (`Attitude::frame_turns`), so the controller knows
//!   which frame each one is in. A lost status is no lost re-base: the next repeats it.

use std::time::Duration;

use pipebot_controller::{ControllerService, ServiceCounters, StartPipe};
use pipebot_msgs::{ComponentState, ImuSample, topics};

use crate::component::{Component, Context};

/// How often the controller's bus-side counters are logged when they changed.
const COUNTERS_LOG_EVERY: Duration = Duration::from_secs(10);

/// The `controller` component when `mcu` runs in another process.
pub struct ControllerAlone {
    /// The pipe the robot starts in (the gains are designed for it).
    pub start: StartPipe,
}

impl Component for ControllerAlone {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let mut svc = ControllerService::new(ctx.bus(), ctx.config(), self.start)?;
        // The controller acts on these: only the daemon's drivers count.
        let mut attitude = ctx
            .bus()
            .subscriber_with_wakeup(&topics::ATTITUDE)?
            .only_from_daemon(ctx.bus());
        let mut imu = ctx
            .bus()
            .subscriber(&topics::IMU)?
            .only_from_daemon(ctx.bus());
        let mut wheels = ctx
            .bus()
            .subscriber(&topics::WHEELS)?
            .only_from_daemon(ctx.bus());
        let period = Duration::from_secs_f64(1.0 / ctx.config().control.rate_hz);
        let (mut current, mut pending): (Option<ImuSample>, Option<ImuSample>) = (None, None);
        let mut logged = ServiceCounters::default();
        let mut last_log = std::time::Instant::now();
        while !ctx.should_stop() {
            attitude.wait(period)?;
            while let Some(w) = wheels.receive_copy()? {
                svc.on_wheels(&w);
            }
            while let Some(a) = attitude.receive_copy()? {
                // The IMU sample the estimate includes last: the newest not after it.
                loop {
                    match pending {
                        Some(i) if i.header.stamp_ns <= a.header.stamp_ns => {
                            current = Some(i);
                            pending = None;
                        }
                        Some(_) => break,
                        None => match imu.receive_copy()? {
                            Some(i) => pending = Some(i),
                            None => break,
                        },
                    }
                }
                if let Some(i) = current {
                    // The turn, if one completed, reaches the filter through the status.
                    let _ = svc.on_attitude(&i, &a, pipebot_bus::monotonic_ns());
                }
            }
            svc.poll(pipebot_bus::monotonic_ns());
            ctx.tick(ComponentState::Running);
            if last_log.elapsed() >= COUNTERS_LOG_EVERY && svc.counters() != logged {
                last_log = std::time::Instant::now();
                logged = svc.counters();
                log_counters(&logged);
            }
        }
        Ok(())
    }
}

/// One line with the counters (every `COUNTERS_LOG_EVERY` at most, when they changed).
fn log_counters(c: &ServiceCounters) {
    tracing::info!(
        late_inputs = c.late_inputs,
        stale_wheels = c.stale_wheels,
        frame_mismatches = c.frame_mismatches,
        frame_turns_adopted = c.frame_turns_adopted,
        publish_failures = c.publish_failures,
        "controller: inputs refused or braked on so far"
    );
}
