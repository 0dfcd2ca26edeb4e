//! What processes that died (SIGKILL, power loss, a systemd kill during boot) left on the bus,
//! found and removed before a participant attaches, and reported as it was removed.
//!
//! iceoryx2 0.10 removes a dead node's ports and services
//! ([`iceoryx2::node::DeadNodeView::blocking_remove_stale_resources`]), but not what a process
//! killed in the middle of creating something leaves, and such leftovers brick the bus:
//! * a service whose static config file is still in its creation state (mode 0600: created,
//!   written and fsync'ed, not yet made read-only). Every later open waits for its creator and
//!   fails with `HangsInCreation`, and iceoryx2's dead-node cleanup skips it (it reads as "does
//!   not exist" there). Seen after a SIGKILL during start-up in 4 of 25 tries.
//! * a service whose static config is complete but which nobody alive uses and whose dead
//!   users are gone (a cleaner killed half-way), with its shared memory.
//! * the files of a node killed while it was being created (a directory without a monitor, a
//!   monitor still in its "starting" state) or of a cleaner killed while removing a dead node's
//!   last files: iceoryx2 either never lists them or lists them as dead forever without being
//!   able to remove them.
//!
//! Whether a creator is gone is decided from facts a live process cannot lack: every live user
//! of a service (its creator from the first moment of creation, every opener) holds a service
//! tag in its node's directory for as long as it uses it, so a service no live node holds a tag
//! for has no live user. A node is alive when iceoryx2 reads it as alive (its monitor file is
//! locked by its process) or, for a node iceoryx2 cannot judge (half-created), when the process
//! whose pid iceoryx2 embedded in the node's id still runs.

use std::collections::{BTreeMap, BTreeSet};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

use iceoryx2::config::Config as IoxConfig;
use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::prelude::*;

use crate::Ipc;

/// Where POSIX shared memory lives on Linux (iceoryx2's segments, named after the prefix).
const SHM_DIR: &str = "/dev/shm";

/// Whether `s` is an iceoryx2 service hash (40 hex digits): what follows the prefix in the
/// file names of a service, and not the rest of a longer prefix sharing ours.
fn is_hash(s: &str) -> bool {
    s.len() == 40 && s.bytes().all(|b| b.is_ascii_hexdigit())
}

/// How long to wait for another process that is removing the same dead node.
const OTHER_CLEANER_WAIT: Duration = Duration::from_millis(200);

/// Mode of an iceoryx2 static file (service config, node details) while it is being created.
const CREATION_MODE: u32 = 0o600;

/// What one pass of [`remove_dead`] found and removed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Cleanup {
    /// Names of the dead nodes whose ports, services and files iceoryx2 removed.
    pub dead_nodes: Vec<String>,
    /// Nodes whose files this pass removed itself: killed while being created, or while a
    /// cleaner was removing them (iceoryx2 cannot remove these).
    pub half_created_nodes: usize,
    /// Services whose creator died before it finished creating them (the `HangsInCreation`
    /// case) and whose static config this pass removed.
    pub half_created_services: usize,
    /// Complete services nobody alive used (their last users died) that this pass removed,
    /// with their shared memory.
    pub orphaned_services: usize,
    /// Dead nodes that could not be removed, with why (named for the operator).
    pub failed: Vec<String>,
    /// How long the pass took.
    pub took: Duration,
}

impl Cleanup {
    /// Whether nothing was found.
    pub fn is_empty(&self) -> bool {
        self.removed() == 0 && self.failed.is_empty()
    }

    /// Nodes, services and files removed in all.
    pub fn removed(&self) -> usize {
        self.dead_nodes.len()
            + self.half_created_nodes
            + self.half_created_services
            + self.orphaned_services
    }

    /// Logs what was removed (one line) and each failure (one warning each).
    pub fn log(&self) {
        if self.removed() > 0 {
            tracing::info!(
                dead_nodes = self.dead_nodes.len(),
                names = %self.dead_nodes.join(","),
                half_created_nodes = self.half_created_nodes,
                half_created_services = self.half_created_services,
                orphaned_services = self.orphaned_services,
                took_ms = self.took.as_millis() as u64,
                "removed what processes that died left on the bus"
            );
        }
        for f in &self.failed {
            tracing::warn!("cannot remove a dead process's bus files: {f}");
        }
    }
}

/// One pass at a time per process: iceoryx2 refuses a second cleaner in the same process (it
/// would count as "another instance is cleaning up") and two passes would race on the files.
static PASS: Mutex<()> = Mutex::new(());

/// Removes what dead processes left on the bus of `node` (a live node of this process, which
/// the removal of an orphaned service goes through), and says what it removed.
pub fn remove_dead(node: &Node<Ipc>) -> Cleanup {
    let _pass = PASS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let config: &IoxConfig = node.config();
    let started = std::time::Instant::now();
    let mut report = Cleanup::default();
    let layout = Layout::of(config);

    // What iceoryx2 reads of every node: alive, dead, or not its to judge.
    let mut alive = BTreeSet::new();
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(config, |state| {
        match state {
            NodeState::Alive(v) => {
                alive.insert(v.id().value());
            }
            NodeState::Dead(v) => dead.push(v),
            // Another user's node, or one iceoryx2 cannot read: never ours to judge.
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => {
                alive.insert(id.value());
            }
        }
        CallbackProgression::Continue
    });
    let dead_ids: BTreeSet<u128> = dead.iter().map(|v| v.id().value()).collect();

    // 1. Services nobody alive holds a tag for: half-created ones and orphans. First, because
    //    iceoryx2's cleanup of a dead node that used a service killed in creation (its dynamic
    //    config made but not sized) fails, and a failed cleanup drops the node's monitor and
    //    leaves the rest for good. The files are listed before the tags: a live creator makes
    //    its tag before its file.
    let statics = layout.static_configs();
    let Some(tags) = layout.service_tags() else {
        // A node directory that cannot be read may hold tags of a live user: touch nothing.
        return report;
    };
    let holder_alive = |node: u128| -> bool {
        alive.contains(&node) || (!dead_ids.contains(&node) && creator_alive(node))
    };
    for (hash, path, meta) in statics {
        let used = tags
            .get(&hash)
            .is_some_and(|holders| holders.iter().any(|&n| holder_alive(n)));
        if used {
            continue;
        }
        if meta.mode() & 0o777 == CREATION_MODE {
            // Only the static file exists (the rest is created after it is made read-only);
            // remove it if it is still the file listed (a new creator makes a new one).
            if still_same(&path, &meta) && std::fs::remove_file(&path).is_ok() {
                report.half_created_services += 1;
            }
        } else {
            let identity = static_config_identity(&path)
                .and_then(|(n, p)| ServiceName::new(&n).ok().map(|s| (n, s, p)));
            let Some((name, service, pattern)) = identity else {
                report.failed.push(format!(
                    "{} (nobody alive uses it): not a service config this build can read",
                    path.display()
                ));
                continue;
            };
            // SAFETY: no live process uses the service: every live user holds a service tag
            // for it from before it opens or creates any of its resources, and none does.
            #[allow(unsafe_code)] // iceoryx2 marks removing a service by force unsafe.
            let removed = unsafe { node.force_remove_service(&service, pattern) };
            match removed {
                Ok(true) => report.orphaned_services += 1,
                Ok(false) => {}
                Err(e) => report.failed.push(format!(
                    "service {name:?} (nobody alive uses it): removal failed: {e:?}"
                )),
            }
        }
    }

    // 2. iceoryx2's own cleanup of every node it reads as dead: its ports, its place in the
    //    services live nodes still use, its files.
    let mut unremovable = BTreeSet::new();
    for view in dead {
        let id = view.id().value();
        let name = view
            .details()
            .as_ref()
            .map(|d| d.name().as_str().to_owned());
        let Some(name) = name else {
            // Its details are gone: a cleaner died while removing it. iceoryx2 would clean it
            // with its global default configuration (another bus); step 3 removes its files.
            continue;
        };
        // iceoryx2 would list every shared-memory file of the system twice for each of the
        // node's ports (seconds with a thousand files in /dev/shm); most of its ports were in
        // services removed above, whose files one scan removes.
        let node_started = std::time::Instant::now();
        if let Err(e) = layout.detach(view.id(), id, config) {
            unremovable.insert(id);
            report.failed.push(format!("node {name:?} ({id}): {e}"));
            continue;
        }
        let detached = node_started.elapsed();
        let result = view.blocking_remove_stale_resources(OTHER_CLEANER_WAIT);
        tracing::debug!(
            node = %name,
            detach_ms = detached.as_secs_f64() * 1e3,
            total_ms = node_started.elapsed().as_secs_f64() * 1e3,
            ?result,
            "dead node"
        );
        match result {
            Ok(()) => report.dead_nodes.push(name),
            // Step 3 removes what a cleaner killed while removing this node left.
            Err(NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode)
                if layout.monitor_state_file_gone(id) => {}
            Err(e) => {
                unremovable.insert(id);
                report.failed.push(format!(
                    "node {name:?} ({id}): iceoryx2 cleanup failed: {e:?}"
                ));
            }
        }
    }

    // 3. Node files iceoryx2 cannot remove: a node whose process died while creating it, or
    //    a dead node a cleaner died while removing.
    for (id, files) in layout.node_files() {
        if alive.contains(&id) || unremovable.contains(&id) || creator_alive(id) {
            continue;
        }
        let mut removed = false;
        for f in &files.monitor {
            removed |= std::fs::remove_file(f).is_ok();
        }
        if let Some(dir) = &files.dir {
            // The files are read-only; the directory is ours to empty.
            removed |= std::fs::remove_dir_all(dir).is_ok();
        }
        if removed {
            report.half_created_nodes += 1;
        }
    }
    report.took = started.elapsed();
    report
}

/// Nodes of live processes that are being created right now on the bus `config` describes:
/// their files are on disk (iceoryx2 writes a node's details before its monitor) but iceoryx2
/// does not list them yet. Reads the bus's files: for start-up checks.
pub fn nodes_being_created(config: &IoxConfig) -> Vec<u128> {
    let mut listed = BTreeSet::new();
    let _ = Node::<Ipc>::list(config, |state| {
        listed.insert(state.node_id().value());
        CallbackProgression::Continue
    });
    Layout::of(config)
        .node_files()
        .into_keys()
        .filter(|id| !listed.contains(id) && creator_alive(*id))
        .collect()
}

/// Whether the process that created the iceoryx2 object with unique id `id` still runs.
/// iceoryx2 0.10's ids (`UniqueSystemId`) are `{seconds, nanoseconds, pid, counter}` as u32s
/// read as one little-endian u128, so the pid is bits 64..96 (a unit test holds this against
/// `UniqueNodeId::pid`). A zombie is dead; a process of another user (EPERM) is alive.
pub fn creator_alive(id: u128) -> bool {
    let pid = creator_pid(id);
    if pid == std::process::id() {
        return true;
    }
    let Some(p) = rustix::process::Pid::from_raw(pid as i32) else {
        return false;
    };
    match rustix::process::test_kill_process(p) {
        Ok(()) => !is_zombie(pid),
        Err(rustix::io::Errno::SRCH) => false,
        Err(_) => true,
    }
}

/// The pid embedded in an iceoryx2 unique id (see [`creator_alive`]).
pub fn creator_pid(id: u128) -> u32 {
    (id >> 64) as u32
}

fn is_zombie(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.rsplit_once(')')
                .and_then(|(_, rest)| rest.trim_start().chars().next())
        })
        .is_some_and(|state| state == 'Z' || state == 'X')
}

fn still_same(path: &Path, seen: &std::fs::Metadata) -> bool {
    std::fs::symlink_metadata(path)
        .is_ok_and(|m| m.ino() == seen.ino() && m.dev() == seen.dev() && m.mode() == seen.mode())
}

/// The service name and messaging pattern a complete static config file records.
fn static_config_identity(path: &Path) -> Option<(String, MessagingPattern)> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut name = None;
    let mut pattern = None;
    for line in text.lines() {
        let line = line.trim();
        if let Some(v) = line.strip_prefix("service_name") {
            let v = v.trim_start().strip_prefix('=')?.trim();
            name = Some(v.strip_prefix('"')?.strip_suffix('"')?.to_owned());
        } else if let Some(p) = line.strip_prefix("[messaging_pattern.")
            && pattern.is_none()
        {
            // `[messaging_pattern.PublishSubscribe]`, then its subtables
            // (`[messaging_pattern.PublishSubscribe.message_type_details.header]`).
            let kind = p.split(['.', ']']).next().unwrap_or_default();
            pattern = match kind {
                "PublishSubscribe" => Some(MessagingPattern::PublishSubscribe),
                "Event" => Some(MessagingPattern::Event),
                "RequestResponse" => Some(MessagingPattern::RequestResponse),
                "Blackboard" => Some(MessagingPattern::Blackboard),
                _ => return None,
            };
        }
    }
    Some((name?, pattern?))
}

/// Files of one node found under the node directory.
#[derive(Default)]
struct NodeFiles {
    monitor: Vec<PathBuf>,
    dir: Option<PathBuf>,
}

/// Where iceoryx2 0.10 keeps a bus's files (`<root>/services/`, `<root>/nodes/`), by name.
struct Layout {
    prefix: String,
    services: PathBuf,
    static_suffix: String,
    nodes: PathBuf,
    monitor_suffix: String,
    tag_suffix: String,
    port_tag_suffix: String,
}

impl Layout {
    fn of(config: &IoxConfig) -> Self {
        let g = &config.global;
        Self {
            prefix: g.prefix.to_string(),
            services: PathBuf::from(g.service_dir().to_string()),
            static_suffix: g.service.static_config_storage_suffix.to_string(),
            nodes: PathBuf::from(g.node_dir().to_string()),
            monitor_suffix: g.node.monitor_suffix.to_string(),
            tag_suffix: g.node.service_tag_suffix.to_string(),
            port_tag_suffix: g.node.port_tag_suffix.to_string(),
        }
    }

    /// `(hash, path, metadata)` of every static service config of this prefix.
    fn static_configs(&self) -> Vec<(String, PathBuf, std::fs::Metadata)> {
        let Ok(dir) = std::fs::read_dir(&self.services) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for entry in dir.flatten() {
            let file = entry.file_name();
            let Some(hash) = file
                .to_str()
                .and_then(|n| n.strip_prefix(&self.prefix))
                .and_then(|n| n.strip_suffix(&self.static_suffix))
                .filter(|h| is_hash(h))
            else {
                continue;
            };
            if let Ok(meta) = entry.metadata()
                && meta.is_file()
            {
                out.push((hash.to_owned(), entry.path(), meta));
            }
        }
        out
    }

    /// Service hash → the nodes holding a tag for it; `None` if a node directory of this bus
    /// cannot be read.
    fn service_tags(&self) -> Option<BTreeMap<String, Vec<u128>>> {
        let mut tags: BTreeMap<String, Vec<u128>> = BTreeMap::new();
        let Ok(dir) = std::fs::read_dir(&self.nodes) else {
            return Some(tags);
        };
        for entry in dir.flatten() {
            let Some(id) = entry
                .file_name()
                .to_str()
                .and_then(|n| n.parse::<u128>().ok())
            else {
                continue;
            };
            if !entry.file_type().is_ok_and(|t| t.is_dir()) {
                continue;
            }
            let Ok(files) = std::fs::read_dir(entry.path()) else {
                return None;
            };
            for f in files.flatten() {
                if let Some(hash) = f
                    .file_name()
                    .to_str()
                    .and_then(|n| n.strip_prefix(&self.prefix))
                    .and_then(|n| n.strip_suffix(&self.tag_suffix))
                    .filter(|h| is_hash(h))
                {
                    tags.entry(hash.to_owned()).or_default().push(id);
                }
            }
        }
        Some(tags)
    }

    /// Every node id with files of this prefix under the node directory (its monitor files,
    /// and its directory when that holds files of this prefix or nothing at all).
    fn node_files(&self) -> BTreeMap<u128, NodeFiles> {
        let mut out: BTreeMap<u128, NodeFiles> = BTreeMap::new();
        let Ok(dir) = std::fs::read_dir(&self.nodes) else {
            return out;
        };
        for entry in dir.flatten() {
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            if let Ok(id) = name.parse::<u128>() {
                if entry.file_type().is_ok_and(|t| t.is_dir()) && self.dir_is_ours(&entry.path()) {
                    out.entry(id).or_default().dir = Some(entry.path());
                }
                continue;
            }
            let Some(rest) = name.strip_prefix(&self.prefix) else {
                continue;
            };
            let Some((id, suffix)) = rest.split_once('.') else {
                continue;
            };
            let Ok(id) = id.parse::<u128>() else { continue };
            let suffix = format!(".{suffix}");
            if suffix.starts_with(&self.monitor_suffix) {
                out.entry(id).or_default().monitor.push(entry.path());
            }
        }
        out
    }

    /// Whether a node directory belongs to this prefix: it holds a file of it (its details, a
    /// service or port tag), or nothing.
    fn dir_is_ours(&self, dir: &Path) -> bool {
        let Ok(files) = std::fs::read_dir(dir) else {
            return false;
        };
        let mut empty = true;
        for f in files.flatten() {
            empty = false;
            let name = f.file_name();
            let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(&self.prefix)) else {
                continue;
            };
            let tag = rest.strip_suffix(&self.tag_suffix).is_some_and(is_hash);
            let port = rest
                .strip_suffix(&self.port_tag_suffix)
                .is_some_and(|p| p.parse::<u128>().is_ok());
            if tag || port || rest.starts_with("node.") {
                return true;
            }
        }
        empty
    }

    /// Takes dead node `id` out of the services still used by live nodes (iceoryx2 removes
    /// its ports there, with their tags), then removes the files of its other ports (their
    /// services are gone, so nobody alive maps them) and their tags, so that iceoryx2's
    /// cleanup of the node has only the node itself left to remove.
    fn detach(
        &self,
        node: &iceoryx2::identifiers::UniqueNodeId,
        id: u128,
        config: &IoxConfig,
    ) -> Result<(), String> {
        use iceoryx2::service::internal::ServiceInternal;
        use iceoryx2::service::service_hash::ServiceHash;
        let dir = self.nodes.join(id.to_string());
        let Ok(entries) = std::fs::read_dir(&dir) else {
            return Ok(());
        };
        for f in entries.flatten() {
            let name = f.file_name();
            let Some(hash) = name
                .to_str()
                .and_then(|n| n.strip_prefix(&self.prefix))
                .and_then(|n| n.strip_suffix(&self.tag_suffix))
                .filter(|h| is_hash(h))
            else {
                continue;
            };
            let static_config = self
                .services
                .join(format!("{}{hash}{}", self.prefix, self.static_suffix));
            if !static_config.exists() {
                // The service is gone; so is the node's place in it.
                let _ = std::fs::remove_file(f.path());
                continue;
            }
            let hash = ServiceHash::try_from(hash).map_err(|e| format!("service {hash}: {e:?}"))?;
            <Ipc as ServiceInternal<Ipc>>::__internal_remove_node_from_service(node, &hash, config)
                .map_err(|e| format!("taking it out of service {}: {e:?}", hash.as_str()))?;
        }
        // The ports left are those of services removed: their data segments and connections.
        let mut ports = BTreeSet::new();
        let mut tags = Vec::new();
        for f in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            if let Some(port) = f
                .file_name()
                .to_str()
                .and_then(|n| n.strip_prefix(&self.prefix))
                .and_then(|n| n.strip_suffix(&self.port_tag_suffix))
                .and_then(|n| n.parse::<u128>().ok())
            {
                ports.insert(port);
                tags.push(f.path());
            }
        }
        if ports.is_empty() {
            return Ok(());
        }
        for f in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
            let name = f.file_name();
            let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(&self.prefix)) else {
                continue;
            };
            // `<hash>_<id>[_<id>].<suffix>`: a port's data segment or connection.
            let Some((hash, ids)) = rest.split_once('_') else {
                continue;
            };
            if !is_hash(hash) {
                continue;
            }
            let ids = ids.split_once('.').map_or(ids, |(ids, _)| ids);
            if ids
                .split('_')
                .filter_map(|t| t.parse::<u128>().ok())
                .any(|p| ports.contains(&p))
            {
                let _ = std::fs::remove_file(f.path());
            }
        }
        for t in tags {
            let _ = std::fs::remove_file(t);
        }
        Ok(())
    }

    fn monitor_path(&self, id: u128) -> PathBuf {
        self.nodes
            .join(format!("{}{id}{}", self.prefix, self.monitor_suffix))
    }

    /// A dead node whose monitor state file is gone: a cleaner was killed while removing its
    /// last files (iceoryx2 then reads it as "being cleaned up" forever).
    fn monitor_state_file_gone(&self, id: u128) -> bool {
        !self.monitor_path(id).exists()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn options(tag: &str) -> crate::BusOptions {
        crate::BusOptions {
            root: Some(
                std::env::temp_dir()
                    .join(format!("pipebot-cleanup-test-{tag}-{}", std::process::id())),
            ),
            prefix: Some(format!("pbcl{tag}{}_", std::process::id())),
            ..crate::BusOptions::new("test")
        }
    }

    #[test]
    fn a_static_config_names_its_service_and_pattern() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (
                "service_name = \"pipebot/imu\"\n[messaging_pattern.PublishSubscribe]\n\
                 max_subscribers = 8\n[messaging_pattern.PublishSubscribe.message_type_details.header]\n",
                MessagingPattern::PublishSubscribe,
            ),
            (
                "service_name = \"pipebot/imu\"\n[messaging_pattern.Event]\nmax_notifiers = 2\n",
                MessagingPattern::Event,
            ),
            (
                "service_name = \"pipebot/mission/control\"\n[messaging_pattern.RequestResponse]\n\
                 [messaging_pattern.RequestResponse.request_message_type_details.header]\n",
                MessagingPattern::RequestResponse,
            ),
        ];
        for (text, pattern) in cases {
            let p = dir.path().join("s.service");
            std::fs::write(&p, text).unwrap();
            let (name, got) = static_config_identity(&p).unwrap();
            assert!(name.starts_with("pipebot/"), "{name}");
            assert_eq!(got, pattern, "{text}");
        }
    }

    #[test]
    fn the_pid_decoded_from_a_node_id_is_the_creators() {
        let bus = crate::Bus::open(&options("pid")).unwrap();
        let id = bus.node().id();
        assert_eq!(
            creator_pid(id.value()),
            id.pid::<Ipc>().unwrap().value() as u32
        );
        assert_eq!(creator_pid(id.value()), std::process::id());
        assert!(creator_alive(id.value()));
    }

    #[test]
    fn a_half_created_service_of_a_dead_creator_is_removed_and_a_live_ones_kept() {
        let opts = options("half");
        let bus = crate::Bus::open(&opts).unwrap();
        let config = bus.iceoryx2_config().clone();
        let layout = Layout::of(&config);
        std::fs::create_dir_all(&layout.services).unwrap();
        let stuck = |hash: &str| {
            let p = layout
                .services
                .join(format!("{}{hash}{}", layout.prefix, layout.static_suffix));
            std::fs::write(&p, b"service_hash = \"x\"\n").unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
            p
        };
        // Its creator (a node of a process that no longer runs: pid 0x7fff_fff0 is above
        // Linux's pid limit) held the tag.
        let dead_file = stuck("0000000000000000000000000000000000000001");
        let dead_node: u128 = (0x7fff_fff0u128 << 64) | 7;
        let dead_dir = layout.nodes.join(dead_node.to_string());
        std::fs::create_dir_all(&dead_dir).unwrap();
        std::fs::write(
            dead_dir.join(format!(
                "{}0000000000000000000000000000000000000001{}",
                layout.prefix, layout.tag_suffix
            )),
            b"",
        )
        .unwrap();
        // A live node (ours) is creating this one right now.
        let live_file = stuck("0000000000000000000000000000000000000002");
        let live_dir = layout.nodes.join(bus.node().id().value().to_string());
        std::fs::write(
            live_dir.join(format!(
                "{}0000000000000000000000000000000000000002{}",
                layout.prefix, layout.tag_suffix
            )),
            b"",
        )
        .unwrap();
        let report = remove_dead(bus.node());
        assert_eq!(report.half_created_services, 1, "{report:?}");
        assert_eq!(report.half_created_nodes, 1, "{report:?}");
        assert!(!dead_file.exists());
        assert!(!dead_dir.exists());
        assert!(live_file.exists(), "a live creator's service was removed");
        std::fs::remove_file(&live_file).unwrap();
        drop(bus);
        let _ = std::fs::remove_dir_all(opts.root.unwrap());
    }
}
