//! The components the daemon knows, by name (`pipebot run --only NAME,…`).
//!
//! Every driver and service of the daemon is registered here; each runs as a supervised
//! thread in `pipebot run`, or alone in its own process with `--only`.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use pipebot_controller::StartPipe;
use pipebot_msgs::ComponentState;
use pipebot_route::RouteMap;

use crate::component::{Component, Context, Spec};

/// Every component, in start order, for a robot starting in the paper's 14-in pipe.
pub fn all() -> Vec<Spec> {
    all_for(StartPipe::of(None), None)
}

/// Every component, in start order, for a robot starting in `start` (the route's first
/// segment) with the configured `route` (the mission's, when it starts by itself).
pub fn all_for(start: StartPipe, route: Option<Arc<RouteMap>>) -> Vec<Spec> {
    vec![
        Spec {
            name: "health",
            source: pipebot_msgs::source::SUPERVISOR,
            about: "daemon heartbeat; logs publishers appearing on and leaving pipebot's topics",
            factory: Arc::new(|_| Ok(Box::new(Health::default()))),
        },
        Spec {
            name: "mcu",
            source: pipebot_msgs::source::LINK,
            about: "serial link to the MCU and the BMI160, HC-SR04 and motor drivers (real-time thread)",
            factory: Arc::new(|_| Ok(Box::new(Mcu { start: None }))),
        },
        Spec {
            name: "controller",
            source: pipebot_msgs::source::CONTROLLER,
            about: "motion controller: stabiliser, speed tracking, steering (in the driver thread when run with mcu)",
            factory: Arc::new(move |_| {
                Ok(Box::new(crate::controller_process::ControllerAlone {
                    start,
                }))
            }),
        },
        Spec {
            name: "watchdog",
            source: pipebot_msgs::source::WATCHDOG,
            about: "arms the motors (pipebot/safety), recovers a stuck robot or stops it safely, failsafes",
            factory: Arc::new(|_| Ok(Box::new(WatchdogComponent))),
        },
        Spec {
            name: "navigation",
            source: pipebot_msgs::source::NAVIGATOR,
            about: "localizer (particle filter) and navigator (missions, pipebot/mission/control)",
            factory: Arc::new(move |_| {
                Ok(Box::new(crate::navigation::Navigation {
                    route: route.clone(),
                }))
            }),
        },
    ]
}

/// The MCAP recorder (`[recorder]`): into `file`, or a new file in `recorder.dir`. Not in
/// [`all_for`]: `pipebot run` adds it when `recorder.enabled` is true or `--record` is given;
/// `--only recorder` picks it whatever `enabled` says.
pub fn recorder(file: Option<std::path::PathBuf>) -> Spec {
    Spec {
        name: "recorder",
        source: pipebot_msgs::source::RECORDER,
        about: "records the topics to MCAP files ([recorder]; polls, costs the publishers nothing)",
        factory: {
            // Counts the starts, so a restarted recorder never overwrites the file before.
            let starts = Arc::new(std::sync::atomic::AtomicU32::new(0));
            Arc::new(move |_| {
                let start = starts.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                Ok(Box::new(crate::recorder::RecorderComponent {
                    file: file.clone(),
                    start,
                }))
            })
        },
    }
}

/// The live view (`[foxglove]`): the topics over the Foxglove WebSocket protocol. Not in
/// [`all_for`]: `pipebot run` adds it when `foxglove.enabled` is true or `--foxglove` is
/// given; `--only foxglove` picks it whatever `enabled` says.
pub fn foxglove() -> Spec {
    Spec {
        name: "foxglove",
        source: pipebot_msgs::source::FOXGLOVE,
        about: "serves the topics live to Foxglove over its WebSocket protocol ([foxglove]; read-only, polls)",
        factory: Arc::new(|_| Ok(Box::new(crate::foxglove::FoxgloveComponent))),
    }
}

/// The probe service (`[probes]`): `pipebot probe …` over `pipebot/probe/control`, forwarded
/// to the node. Not in [`all_for`]: `pipebot run` adds it when `probes.enabled` is true;
/// `--only probes` picks it whatever `enabled` says.
pub fn probes() -> Spec {
    Spec {
        name: "probes",
        source: pipebot_msgs::source::PROBES,
        about: "probe service: calibration and one-off reads of the water-quality probes (pipebot/probe/control)",
        factory: Arc::new(|_| Ok(Box::new(crate::probes::Probes))),
    }
}

/// The measurement at each stop (`[probes]`). Not in [`all_for`]: `pipebot run` adds it when
/// `probes.enabled` is true; `--only measurement` picks it whatever `enabled` says.
pub fn measurement() -> Spec {
    Spec {
        name: "measurement",
        source: pipebot_msgs::source::MEASUREMENT,
        about: "measurement at each stop: the probes' settled values and the line pressure (pipebot/measurement)",
        factory: Arc::new(|_| Ok(Box::new(crate::measurement::MeasurementComponent))),
    }
}

/// The driver thread hosting the controller: what `mcu` and `controller` in one process
/// become (one wake-up from IMU frame to motor frame).
fn mcu_with_controller(start: StartPipe) -> Spec {
    Spec {
        name: "mcu",
        source: pipebot_msgs::source::LINK,
        about: "serial link, drivers, attitude filter and motion controller (real-time thread)",
        factory: Arc::new(move |_| Ok(Box::new(Mcu { start: Some(start) }))),
    }
}

/// The driver thread: owns the serial port, runs the drivers back to back (and the
/// controller behind them when `start` is set).
struct Mcu {
    start: Option<StartPipe>,
}

impl Component for Mcu {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let mut node = match self.start {
            Some(start) => pipebot_node::McuNode::with_controller(ctx.bus(), ctx.config(), start)?,
            None => pipebot_node::McuNode::new(ctx.bus(), ctx.config())?,
        };
        let hang_after = ctx.config().sim.fault_hang_control_after_s;
        let started = std::time::Instant::now();
        let mut safe_stop = SafeStopProgress::Idle;
        while !ctx.should_stop() {
            if hang_after > 0.0 && started.elapsed().as_secs_f64() >= hang_after {
                // Injected fault: the loop hangs (no ticks) until shutdown.
                ctx.sleep(Duration::from_millis(100));
                continue;
            }
            safe_stop = safe_stop.advance(ctx, &mut node);
            node.step();
            let state = if node.link_state() == pipebot_msgs::LinkState::Up {
                ComponentState::Running
            } else {
                ComponentState::Degraded
            };
            ctx.tick(state);
        }
        Ok(())
    }
}

/// The driver thread's part in the supervisor's safe stop (a critical component was given
/// up): brake, hold the brake, and confirm once a brake frame went out to the MCU after the
/// request — or, with the link down, once the MCU's own 250 ms `MotorSet` timeout has passed.
#[derive(Debug, Clone, Copy)]
enum SafeStopProgress {
    /// Not asked for.
    Idle,
    /// Brake held since `at`; `brakes` brake frames had been sent before it.
    Braking { at: std::time::Instant, brakes: u64 },
    /// Confirmed to the supervisor.
    Confirmed,
}

impl SafeStopProgress {
    fn advance(self, ctx: &Context, node: &mut pipebot_node::McuNode) -> Self {
        match self {
            Self::Idle if ctx.safe_stop_requested() => {
                node.hold_brake();
                Self::Braking {
                    at: std::time::Instant::now(),
                    brakes: node.motor().stats().brakes_sent,
                }
            }
            Self::Braking { at, brakes } => {
                let motor = node.motor();
                let braked = matches!(motor.state(), pipebot_motor::MotorState::Gated(_))
                    && motor.stats().brakes_sent > brakes;
                let link_down = node.link_state() != pipebot_msgs::LinkState::Up
                    && at.elapsed() >= Duration::from_millis(300);
                if braked || link_down {
                    tracing::warn!(
                        brakes_sent = motor.stats().brakes_sent - brakes,
                        link = ?node.link_state(),
                        "safe stop: motors braked"
                    );
                    ctx.confirm_safe_stop();
                    Self::Confirmed
                } else {
                    self
                }
            }
            other => other,
        }
    }
}

/// The watchdog: decides and publishes `pipebot/safety` at `watchdog.rate_hz`, on a timer of
/// its own (it must keep its rate when every other component has gone quiet).
struct WatchdogComponent;

impl Component for WatchdogComponent {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let mut svc = pipebot_watchdog::WatchdogService::new(ctx.bus(), ctx.config())?;
        let period_ns = (1e9 / ctx.config().watchdog.rate_hz) as u64;
        let mut next = pipebot_bus::monotonic_ns();
        while !ctx.should_stop() {
            let now = pipebot_bus::monotonic_ns();
            svc.poll(now)?;
            let state = match svc.last().mode.get() {
                Some(pipebot_msgs::SafetyMode::Normal | pipebot_msgs::SafetyMode::Recovering) => {
                    ComponentState::Running
                }
                _ => ComponentState::Degraded,
            };
            ctx.tick(state);
            // Fixed rate without drift; after a stall (a suspended VM) start afresh.
            next += period_ns;
            let now = pipebot_bus::monotonic_ns();
            if next <= now {
                next = now + period_ns;
            }
            std::thread::sleep(Duration::from_nanos(next - now));
        }
        Ok(())
    }
}

/// Picks the components named in `only` (comma-separated), or all of them, for a robot
/// starting in `start`. `mcu` and `controller` in one process become one driver thread that
/// hosts the controller.
pub fn select(
    only: Option<&str>,
    start: StartPipe,
    route: Option<Arc<RouteMap>>,
) -> Result<Vec<Spec>, String> {
    let picked = pick(only, start, route)?;
    let with_mcu = picked.iter().any(|s| s.name == "mcu");
    let with_controller = picked.iter().any(|s| s.name == "controller");
    if !(with_mcu && with_controller) {
        return Ok(picked);
    }
    Ok(picked
        .into_iter()
        .filter(|s| s.name != "controller")
        .map(|s| {
            if s.name == "mcu" {
                mcu_with_controller(start)
            } else {
                s
            }
        })
        .collect())
}

fn pick(
    only: Option<&str>,
    start: StartPipe,
    route: Option<Arc<RouteMap>>,
) -> Result<Vec<Spec>, String> {
    let mut all = all_for(start, route);
    let Some(only) = only else {
        return Ok(all);
    };
    all.extend([recorder(None), foxglove(), probes(), measurement()]);
    let mut picked = Vec::new();
    for name in only.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        match all.iter().find(|s| s.name == name) {
            Some(s) if !picked.iter().any(|p: &Spec| p.name == name) => picked.push(s.clone()),
            Some(_) => {}
            None => {
                let known: Vec<&str> = all.iter().map(|s| s.name).collect();
                return Err(format!(
                    "--only: unknown component {name:?}; known components: {}",
                    known.join(", ")
                ));
            }
        }
    }
    if picked.is_empty() {
        return Err("--only: no component named".to_owned());
    }
    Ok(picked)
}

/// Publishes the daemon's heartbeat and logs, every few seconds, the topics whose publisher
/// count changed — the first thing to look at when a sensor goes quiet.
#[derive(Default)]
struct Health {
    publishers: BTreeMap<&'static str, usize>,
    /// Log lines dropped when last said.
    dropped_lines: usize,
}

impl Component for Health {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        // Listing the topics opens every service (~0.4 % of a core every 2 s): every 10 s.
        let scan_every = Duration::from_secs(10);
        let mut last_scan: Option<std::time::Instant> = None;
        while !ctx.should_stop() {
            ctx.tick(ComponentState::Running);
            if last_scan.is_none_or(|t| t.elapsed() >= scan_every) {
                last_scan = Some(std::time::Instant::now());
                let dropped = crate::logging::dropped_lines();
                if dropped != self.dropped_lines {
                    tracing::warn!(
                        dropped_lines = dropped,
                        "log lines dropped: the log writer fell behind"
                    );
                    self.dropped_lines = dropped;
                }
                match ctx.bus().topic_status() {
                    Ok(topics) => {
                        for t in topics {
                            let before = self.publishers.insert(t.name, t.publishers);
                            if before != Some(t.publishers) {
                                tracing::info!(
                                    topic = t.name,
                                    publishers = t.publishers,
                                    subscribers = t.subscribers,
                                    "topic publishers changed"
                                );
                            }
                        }
                    }
                    Err(e) => tracing::warn!("cannot list the bus topics: {e}"),
                }
            }
            ctx.sleep(Duration::from_millis(100));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    /// Every sample names its sender by source id (recordings keep it); two components under
    /// one id cannot be told apart. (A recorder sharing the console's (the tools') id also counted 18 000
    /// false lost heartbeats in one `run --sim`, before subscribers counted gaps per publisher
    /// port.)
    #[test]
    fn the_components_of_a_process_have_their_own_source_ids() {
        let mut specs = super::all();
        specs.extend([
            super::recorder(None),
            super::foxglove(),
            super::probes(),
            super::measurement(),
        ]);
        for (i, a) in specs.iter().enumerate() {
            // The tools' id, which `run --sim`'s console sends under.
            assert_ne!(a.source, pipebot_msgs::source::TOOL, "{}", a.name);
            for b in &specs[i + 1..] {
                assert_ne!(
                    a.source, b.source,
                    "{} and {} share a source id",
                    a.name, b.name
                );
            }
        }
    }
}
