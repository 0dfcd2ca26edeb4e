//! What is on the bus: pipebot's topics with their port counts, and every service.

use std::path::PathBuf;

use iceoryx2::config::Config as IoxConfig;
use iceoryx2::prelude::*;
use pipebot_msgs::BusMessage;

use crate::service::service_name;
use crate::{Bus, BusError, Ipc};

/// Live state of one pipebot topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicStatus {
    /// Service name.
    pub name: &'static str,
    /// Payload type name with layout version.
    pub type_name: String,
    /// Publishers connected.
    pub publishers: usize,
    /// Subscribers connected.
    pub subscribers: usize,
    /// Whether the layout matches this build.
    pub compatible: bool,
}

/// One publish-subscribe service found on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceEntry {
    /// Service name.
    pub name: String,
    /// Payload type name.
    pub type_name: String,
    /// Nodes attached.
    pub nodes: usize,
}

pub(crate) fn services(
    config: &IoxConfig,
    root: &Option<PathBuf>,
) -> Result<Vec<ServiceEntry>, BusError> {
    let mut out = Vec::new();
    <Ipc as iceoryx2::service::Service>::list(config, |details| {
        if matches!(
            details.static_details.messaging_pattern(),
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(
                _
            )
        ) {
            out.push(ServiceEntry {
                name: details.static_details.name().to_string(),
                type_name: details
                    .static_details
                    .publish_subscribe()
                    .message_type_details()
                    .payload
                    .type_name()
                    .to_string(),
                nodes: details.dynamic_details.map(|d| d.nodes.len()).unwrap_or(0),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| crate::error::classify_access(root, config, format!("list services: {e:?}")))?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

fn status_of<T: BusMessage>(
    bus: &Bus,
    topic: &pipebot_msgs::Topic<T>,
    entries: &[ServiceEntry],
) -> Option<TopicStatus> {
    let entry = entries.iter().find(|e| e.name == topic.name)?;
    if entry.type_name != T::TYPE_NAME {
        return Some(TopicStatus {
            name: topic.name,
            type_name: entry.type_name.clone(),
            publishers: 0,
            subscribers: 0,
            compatible: false,
        });
    }
    // Opening an existing service is cheap and creates no port: it only reads the counts.
    let name = service_name(topic.name).ok()?;
    let service = bus
        .node()
        .service_builder(&name)
        .publish_subscribe::<T>()
        .open()
        .ok()?;
    Some(TopicStatus {
        name: topic.name,
        type_name: entry.type_name.clone(),
        publishers: service.dynamic_config().number_of_publishers(),
        subscribers: service.dynamic_config().number_of_subscribers(),
        compatible: true,
    })
}

pub(crate) fn topic_status(bus: &Bus) -> Result<Vec<TopicStatus>, BusError> {
    use pipebot_msgs::topics::*;
    let entries = bus.services()?;
    let all = [
        status_of(bus, &IMU, &entries),
        status_of(bus, &RANGE, &entries),
        status_of(bus, &WHEELS, &entries),
        status_of(bus, &ATTITUDE, &entries),
        status_of(bus, &POSE, &entries),
        status_of(bus, &NAV, &entries),
        status_of(bus, &MOTOR_CMD, &entries),
        status_of(bus, &SAFETY, &entries),
        status_of(bus, &HEARTBEAT, &entries),
        status_of(bus, &LINK, &entries),
        status_of(bus, &CONTROLLER_STATUS, &entries),
        status_of(bus, &MISSION_STATUS, &entries),
        status_of(bus, &MEASURE, &entries),
    ];
    Ok(all.into_iter().flatten().collect())
}

/// Times the node list is read when iceoryx2 gives it up half-way.
const LIST_ATTEMPTS: usize = 20;

/// Pause between two readings of the node list.
const LIST_RETRY: std::time::Duration = std::time::Duration::from_millis(5);

/// A live `pipebot run` process on the bus: it holds a node named
/// [`crate::daemon::DAEMON_NODE_NAME`] (its daemon mark) for as long as it runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveDaemon {
    /// Its process id.
    pub pid: u32,
    /// iceoryx2's id of its daemon mark, which embeds when the mark was made
    /// (CLOCK_MONOTONIC s and ns, the same clock in every process).
    pub mark_id: u128,
    /// Names of its live nodes (a component's node is named after the component).
    pub nodes: Vec<String>,
}

impl LiveDaemon {
    /// Whether this daemon made its mark before `other` did (of two daemons started at once,
    /// the older keeps the bus); ties go to the lower pid.
    pub fn older_than(&self, other: &LiveDaemon) -> bool {
        // UniqueSystemId: {seconds, nanoseconds, pid, counter} as one little-endian u128.
        let key = |d: &LiveDaemon| (d.mark_id as u32, (d.mark_id >> 32) as u32, d.pid);
        key(self) < key(other)
    }
}

/// The live daemons on the bus `config` describes, whatever the asking process's own
/// configuration says; this process is among them when it holds a mark. Reads the bus's
/// files: for start-up checks.
pub fn live_daemons(config: &IoxConfig) -> Vec<LiveDaemon> {
    // iceoryx2 gives up the whole list when a node's files change under it (another process
    // creating or removing a node at that moment): list again.
    let mut nodes: Vec<(u32, u128, String)> = Vec::new();
    for _ in 0..LIST_ATTEMPTS {
        nodes.clear();
        let listed = Node::<Ipc>::list(config, |state| {
            if let NodeState::Alive(view) = state {
                use iceoryx2::node::NodeView;
                let id = view.id().value();
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_owned())
                    .unwrap_or_default();
                nodes.push((crate::cleanup::creator_pid(id), id, name));
            }
            CallbackProgression::Continue
        });
        if listed.is_ok() {
            break;
        }
        std::thread::sleep(LIST_RETRY);
    }
    let mut daemons: Vec<LiveDaemon> = Vec::new();
    for (pid, id, name) in &nodes {
        if name != crate::daemon::DAEMON_NODE_NAME {
            continue;
        }
        match daemons.iter_mut().find(|d| d.pid == *pid) {
            Some(d) => d.mark_id = d.mark_id.min(*id),
            None => daemons.push(LiveDaemon {
                pid: *pid,
                mark_id: *id,
                nodes: nodes
                    .iter()
                    .filter(|(p, _, n)| p == pid && n != crate::daemon::DAEMON_NODE_NAME)
                    .map(|(_, _, n)| n.clone())
                    .collect(),
            }),
        }
    }
    daemons.sort_by_key(|d| d.pid);
    daemons
}

/// What a daemon process was asked to run, from its command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StartedWith {
    /// `pipebot run` without `--only`: every default component.
    Default,
    /// `pipebot run --only A,B`: these components.
    Only(Vec<String>),
}

/// What process `pid` was started to run (`--only` of its `run` command line), or `None` if
/// its command line cannot be read or holds no `run`.
pub fn started_with(pid: u32) -> Option<StartedWith> {
    let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let args: Vec<String> = raw
        .split(|&b| b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let run = args.iter().position(|a| a == "run")?;
    let mut rest = args[run + 1..].iter();
    while let Some(a) = rest.next() {
        let list = if a == "--only" {
            rest.next().cloned()
        } else {
            a.strip_prefix("--only=").map(str::to_owned)
        };
        if let Some(list) = list {
            return Some(StartedWith::Only(
                list.split(',')
                    .map(str::trim)
                    .filter(|n| !n.is_empty())
                    .map(str::to_owned)
                    .collect(),
            ));
        }
    }
    Some(StartedWith::Default)
}

/// One line for the operator when a live daemon runs on the bus `options` describe (their
/// root and prefix, not the caller's configuration): `what` (e.g. "a replay") must not
/// publish there. `None` when no daemon runs there.
pub fn live_daemon_refusal(
    options: &crate::BusOptions,
    what: &str,
) -> Result<Option<String>, BusError> {
    let config = options.iceoryx2_config()?;
    let me = std::process::id();
    let pids: Vec<String> = live_daemons(&config)
        .iter()
        .filter(|d| d.pid != me)
        .map(|d| d.pid.to_string())
        .collect();
    if pids.is_empty() {
        return Ok(None);
    }
    Ok(Some(format!(
        "a pipebot daemon (pid {}) runs on the bus at {} with prefix {}: {what} never publishes \
         on a live robot's bus",
        pids.join(", "),
        config.global.root_path(),
        config.global.prefix,
    )))
}
