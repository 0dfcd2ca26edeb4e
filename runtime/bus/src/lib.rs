//! The typed zero-copy bus of pipebot, over iceoryx2.
//!
//! * [`Bus`] is one iceoryx2 node with pipebot's settings: its root path (where iceoryx2 keeps
//!   its files; a hardened systemd unit or a /tmp cleaner must not take it away), a prefix for
//!   its shared-memory segments, dead-node cleanup at start (a daemon killed with SIGKILL
//!   restarts cleanly) and iceoryx2's own logging routed into `tracing`.
//! * [`Publisher`] and [`Subscriber`] are typed by a [`pipebot_msgs::Topic`], so the QoS of a
//!   topic is the one fixed in `pipebot-msgs` and nowhere else. Publishers fill in the header's
//!   sequence number and source and notify the topic's event service after each send.
//! * Services wake up through those events ([`Bus::subscriber_with_wakeup`], [`Waiter`]); diagnostic
//!   tools poll a plain [`Subscriber`] at their own pace, and because a tool opens no listener,
//!   attaching it costs the publisher nothing: a notify costs one system call per *listener*.
//! * [`json_tap()`] is such a subscriber for a topic named at run time, handing out its samples
//!   as JSON with their stamps: the bus side of the recorder and of the Foxglove server.
//!
//! Ports are bound to the thread that created them (iceoryx2's `ipc::Service` ports are not
//! `Send`): each component opens its own [`Bus`] on its own thread.
//!
//! A range sample published and taken back, on a bus of its own in a temporary directory (a
//! diagnostic tool in another process does the same with the daemon's root and prefix):
//!
//! ```
//! use pipebot_bus::{Bus, BusOptions};
//! use pipebot_msgs::{RangeSample, source, topics};
//!
//! let dir = tempfile::tempdir()?;
//! let bus = Bus::open(&BusOptions {
//!     root: Some(dir.path().join("bus")),
//!     prefix: Some(format!("pbdoc{}_", std::process::id())),
//!     ..BusOptions::new("doc-example")
//! })?;
//! let mut subscriber = bus.subscriber(&topics::RANGE)?;
//! let mut publisher = bus.publisher(&topics::RANGE, source::id(source::TOOL, 0))?;
//! let sent = RangeSample {
//!     range_m: 0.42,
//!     ..Default::default()
//! };
//! let seq = publisher.publish(sent)?;
//! let got = subscriber.receive_copy()?.expect("the sample just sent");
//! assert_eq!((got.range_m, got.header.seq), (0.42, seq));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod cleanup;
pub mod daemon;
mod error;
mod inventory;
pub mod json_tap;
mod logging;
mod publisher;
pub mod rpc;
mod service;
mod subscriber;
mod waiter;

use std::path::PathBuf;

use iceoryx2::config::Config as IoxConfig;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

pub use cleanup::Cleanup;
pub use error::BusError;
/// iceoryx2's configuration (where the bus lives), for callers that scan the bus themselves.
pub use iceoryx2::config::Config as IceoryxConfig;
pub use inventory::{
    LiveDaemon, ServiceEntry, StartedWith, TopicStatus, live_daemon_refusal, live_daemons,
    started_with,
};
pub use json_tap::{JsonChannel, JsonSample, JsonTap, Offered, OpenedTap, forward, json_tap};
pub use logging::route_iceoryx2_logs_into_tracing;
pub use publisher::Publisher;
pub use rpc::{Client, Deferred, MISSION_SERVICE, PROBE_SERVICE, Server};
pub use subscriber::{Received, Subscriber};
pub use waiter::{WaitEvent, Waiter};

/// The iceoryx2 service type pipebot uses: inter-process, shared memory.
pub type Ipc = ipc::Service;

/// Where the bus lives and what this participant is called.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusOptions {
    /// Directory for iceoryx2's service and node files. `None` keeps iceoryx2's default
    /// (`/tmp/iceoryx2/`), which a hardened unit with `ProtectSystem=strict` or a tmp cleaner
    /// would take away; the daemon's config sets it.
    pub root: Option<PathBuf>,
    /// Prefix of iceoryx2's shared-memory segments and files (`iox2_` by default); two buses
    /// with different prefixes never see each other.
    pub prefix: Option<String>,
    /// Name of this node as shown by `pipebot list` (component name or tool name).
    pub node_name: String,
    /// Remove what processes that died (SIGKILL, power loss) left on the bus when this node is
    /// created ([`cleanup::remove_dead`]); tools that may run as another user leave that to
    /// the daemon.
    pub cleanup_dead_nodes: bool,
}

impl BusOptions {
    /// Options for a participant called `node_name` on iceoryx2's default location.
    pub fn new(node_name: &str) -> Self {
        Self {
            root: None,
            prefix: None,
            node_name: node_name.to_owned(),
            cleanup_dead_nodes: true,
        }
    }

    /// The same bus, another participant name.
    pub fn named(&self, node_name: &str) -> Self {
        Self {
            node_name: node_name.to_owned(),
            ..self.clone()
        }
    }

    /// The iceoryx2 configuration file (`iceoryx2.toml`) of this bus, for iceoryx2's own tools
    /// (`iox2 service list`) and other iceoryx2 programs: they read no pipebot setting, only
    /// `./config/iceoryx2.toml`, `~/.config/iceoryx2/iceoryx2.toml` or
    /// `/etc/iceoryx2/iceoryx2.toml`, and iceoryx2's defaults (root `/tmp/iceoryx2/`, prefix
    /// `iox2_`) differ from pipebot's. Every setting is written, so they open services as the
    /// daemon does.
    pub fn iceoryx2_toml(&self) -> Result<String, BusError> {
        let config = self.iceoryx2_config()?;
        let body = toml::to_string(&config).map_err(|e| BusError::BadOption {
            what: "bus configuration",
            value: format!("{:?}", self.root),
            reason: format!("cannot be written as iceoryx2.toml: {e}"),
        })?;
        Ok(format!(
            "# iceoryx2 configuration of pipebot's bus, written by pipebot (`pipebot schema \
             --iceoryx2`,\n# `pipebot install-service`): iceoryx2's tools find the daemon's \
             services with it.\n{body}"
        ))
    }

    /// The iceoryx2 configuration these options describe; built from iceoryx2's defaults
    /// rather than its global config so no "No config file was loaded" warning is printed.
    pub fn iceoryx2_config(&self) -> Result<IoxConfig, BusError> {
        let mut config = IoxConfig::default();
        if let Some(root) = &self.root {
            let text = root.to_string_lossy();
            let text = if text.ends_with('/') {
                text.into_owned()
            } else {
                format!("{text}/")
            };
            let path =
                iceoryx2::prelude::Path::new(text.as_bytes()).map_err(|e| BusError::BadOption {
                    what: "bus root path",
                    value: root.display().to_string(),
                    reason: format!("{e:?} (must be an absolute path of at most 255 bytes)"),
                })?;
            config.global.set_root_path(&path);
        }
        if let Some(prefix) = &self.prefix {
            config.global.prefix =
                FileName::new(prefix.as_bytes()).map_err(|e| BusError::BadOption {
                    what: "bus prefix",
                    value: prefix.clone(),
                    reason: format!("{e:?} (letters, digits, '_', '-', '.')"),
                })?;
        }
        // Connections a port keeps to publishers (clients, servers) that left while their
        // samples were still queued: iceoryx2's default of 128 costs each subscriber 0.46 MB
        // of private memory (3.6 kB per slot), 8 MB for the daemon's 17 subscribers; a port
        // that reads its queue every period needs a few. Local to this process's ports.
        config
            .defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer = EXPIRED_CONNECTIONS;
        config
            .defaults
            .request_response
            .client_expired_connection_buffer = EXPIRED_CONNECTIONS;
        config
            .defaults
            .request_response
            .server_expired_connection_buffer = EXPIRED_CONNECTIONS;
        // What processes killed by SIGKILL or power loss left is removed by [`Bus::open`]
        // itself (`cleanup::remove_dead`: iceoryx2's dead-node cleanup and what it does not
        // cover, counted), not by iceoryx2 on node creation and drop, where it is uncounted and
        // a second cleaner in this process would make ours fail.
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        Ok(config)
    }
}

/// Expired connections (publishers that left with samples still queued) each port keeps
/// readable until it drains them; beyond that the oldest one's samples are dropped (iceoryx2
/// warns).
pub const EXPIRED_CONNECTIONS: usize = 4;

/// One participant on the pipebot bus: an iceoryx2 node with pipebot's settings.
pub struct Bus {
    node: Node<Ipc>,
    config: IoxConfig,
    options: BusOptions,
    cleanup: Cleanup,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("options", &self.options)
            .finish()
    }
}

impl Bus {
    /// Opens the bus: routes iceoryx2's logging into tracing, creates this participant's node
    /// and, if asked, removes what processes that died left on the bus, logging what it
    /// removed. Signal handling stays with the caller.
    pub fn open(options: &BusOptions) -> Result<Self, BusError> {
        route_iceoryx2_logs_into_tracing();
        let config = options.iceoryx2_config()?;
        if let Some(root) = &options.root {
            std::fs::create_dir_all(root).map_err(|e| BusError::Io {
                what: "creating the bus root",
                path: root.clone(),
                source: e,
            })?;
        }
        let name = NodeName::new(&options.node_name).map_err(|e| BusError::BadOption {
            what: "node name",
            value: options.node_name.clone(),
            reason: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| error::classify_access(&options.root, &config, format!("{e:?}")))?;
        let cleanup = if options.cleanup_dead_nodes {
            let c = cleanup::remove_dead(&node);
            c.log();
            c
        } else {
            Cleanup::default()
        };
        Ok(Self {
            node,
            config,
            options: options.clone(),
            cleanup,
        })
    }

    /// What opening this bus removed of processes that died (empty unless it was asked to).
    pub fn cleanup(&self) -> &Cleanup {
        &self.cleanup
    }

    /// The options this bus was opened with.
    pub fn options(&self) -> &BusOptions {
        &self.options
    }

    /// The underlying iceoryx2 node (for the benchmarks and for what the wrapper lacks).
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// The iceoryx2 configuration in use.
    pub fn iceoryx2_config(&self) -> &IoxConfig {
        &self.config
    }

    /// The root directory of the bus as iceoryx2 sees it.
    pub fn root_path(&self) -> PathBuf {
        PathBuf::from(self.config.global.root_path().to_string())
    }

    /// A publisher on `topic` whose samples carry `source` (see `pipebot_msgs::source`).
    pub fn publisher<T: pipebot_msgs::BusMessage>(
        &self,
        topic: &pipebot_msgs::Topic<T>,
        source: u32,
    ) -> Result<Publisher<T>, BusError> {
        Publisher::create(self, topic, source)
    }

    /// A polled subscriber on `topic` (what diagnostic tools use: no listener, no cost to
    /// the publisher).
    pub fn subscriber<T: pipebot_msgs::BusMessage>(
        &self,
        topic: &pipebot_msgs::Topic<T>,
    ) -> Result<Subscriber<T>, BusError> {
        Subscriber::create(self, topic, false)
    }

    /// A subscriber on `topic` with an event listener, for services that sleep until data
    /// arrives (attach it to a [`Waiter`] or call [`Subscriber::wait`]).
    pub fn subscriber_with_wakeup<T: pipebot_msgs::BusMessage>(
        &self,
        topic: &pipebot_msgs::Topic<T>,
    ) -> Result<Subscriber<T>, BusError> {
        Subscriber::create(self, topic, true)
    }

    /// Publisher/subscriber counts of every pipebot topic that exists on this bus.
    pub fn topic_status(&self) -> Result<Vec<TopicStatus>, BusError> {
        inventory::topic_status(self)
    }

    /// Every publish-subscribe service on this bus, pipebot's or not.
    pub fn services(&self) -> Result<Vec<ServiceEntry>, BusError> {
        inventory::services(&self.config, &self.options.root)
    }
}

/// Nodes on the bus whose process died without cleaning up (what a SIGKILL leaves).
pub fn dead_nodes(config: &IoxConfig) -> usize {
    let mut dead = 0;
    let _ = Node::<Ipc>::list(config, |state| {
        if matches!(state, NodeState::Dead(_)) {
            dead += 1;
        }
        CallbackProgression::Continue
    });
    dead
}

/// A node on the bus whose process died without cleaning up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadNode {
    /// The node's name (pipebot names a component's node after the component).
    pub name: String,
    /// iceoryx2's unique id of the node, hex (a restarted component gets a new one).
    pub id: String,
}

/// The dead nodes on the bus, with their names (allocates: for a watchdog's slow poll, not
/// for a control loop). A node whose details cannot be read is listed with an empty name.
pub fn dead_node_list(config: &IoxConfig) -> Vec<DeadNode> {
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(DeadNode {
                name: view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_owned())
                    .unwrap_or_default(),
                id: view.id().to_string(),
            });
        }
        CallbackProgression::Continue
    });
    dead
}

/// Host monotonic time in ns (CLOCK_MONOTONIC), the time base of every `Header::stamp_ns`;
/// the same clock in every process, so stamps from different components compare.
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}
