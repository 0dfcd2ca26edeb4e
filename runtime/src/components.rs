//! The components the daemon knows, by name (`pipebot run --only NAME,…`).
//!
//! Drivers and services register here as they land; each runs as a supervised thread in
//! `pipebot run`, or alone in its own process with `--only`.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use pipebot_msgs::ComponentState;

use crate::component::{Component, Context, Spec};

/// Every component, in start order.
pub fn all() -> Vec<Spec> {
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
            factory: Arc::new(|_| Ok(Box::new(Mcu))),
        },
    ]
}

/// The console of `pipebot run --sim`: one line a second of what the robot is doing.
pub fn console() -> Spec {
    Spec {
        name: "console",
        source: pipebot_msgs::source::TOOL,
        about: "prints the robot's state once a second (run --sim)",
        factory: Arc::new(|_| Ok(Box::new(crate::console::Console))),
    }
}

/// The driver thread: owns the serial port, runs the drivers back to back.
struct Mcu;

impl Component for Mcu {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let mut node = pipebot_mcu::McuNode::new(ctx.bus(), ctx.config())?;
        while !ctx.should_stop() {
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

/// Picks the components named in `only` (comma-separated), or all of them.
pub fn select(only: Option<&str>) -> Result<Vec<Spec>, String> {
    let all = all();
    let Some(only) = only else {
        return Ok(all);
    };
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
}

impl Component for Health {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let scan_every = Duration::from_secs(2);
        let mut last_scan: Option<std::time::Instant> = None;
        while !ctx.should_stop() {
            ctx.tick(ComponentState::Running);
            if last_scan.is_none_or(|t| t.elapsed() >= scan_every) {
                last_scan = Some(std::time::Instant::now());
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
