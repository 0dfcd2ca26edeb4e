//! The workspace's layers point one way: a crate's normal and build dependencies stay in its own
//! layer's allowed set, read from `cargo metadata`, and the robot's service binary links no
//! simulator, harness, plotting or terminal-UI code.
//!
//! The layers, bottom up (docs/layout.md): schemas (`schemas/*`) → the bus (`runtime/bus`) →
//! drivers (`drivers/*`) and services (`services/*`), side by side and blind to each other →
//! the real-time node that composes them (`runtime/node`) → the daemon (`runtime/daemon`) →
//! the tools (`runtime`, the `pipebot` command). The simulation (`runtime/sim/*`) stands on the
//! schemas alone; the test and tuning harness (`tests/lockstep`) on everything but the node,
//! the daemon and the tools. Dev-dependencies are free: a service's tests may run it against
//! the plant.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

use serde::Deserialize;

/// A layer of the workspace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Layer {
    Schema,
    Bus,
    Driver,
    Service,
    Sim,
    Node,
    Daemon,
    Harness,
    Tools,
    Tests,
}

use Layer::*;

impl Layer {
    /// The layer of the crate whose manifest is at `dir` (relative to the workspace root).
    fn of(dir: &str) -> Option<Layer> {
        let parts: Vec<&str> = dir.split('/').collect();
        Some(match parts.as_slice() {
            ["schemas", "wire", "fuzz"] => Tests,
            ["schemas", _] => Schema,
            ["runtime", "bus"] => Bus,
            ["drivers", _] => Driver,
            ["services", _] => Service,
            ["runtime", "sim", _] => Sim,
            ["runtime", "node"] => Node,
            ["runtime", "daemon"] => Daemon,
            ["runtime"] => Tools,
            ["tests", "lockstep"] => Harness,
            ["tests"] | ["tests", "fuzz"] => Tests,
            _ => return None,
        })
    }

    /// The layers a crate of this layer may depend on (normal and build dependencies).
    fn may_use(self) -> &'static [Layer] {
        match self {
            Schema => &[Schema],
            Bus => &[Schema],
            Driver => &[Schema, Bus],
            Service => &[Schema, Bus],
            Sim => &[Schema, Sim],
            Node => &[Schema, Bus, Driver, Service],
            Daemon => &[Schema, Bus, Driver, Service, Node],
            Harness => &[Schema, Bus, Driver, Service, Sim],
            Tools => &[Schema, Bus, Driver, Service, Sim, Node, Daemon, Harness],
            Tests => &[
                Schema, Bus, Driver, Service, Sim, Node, Daemon, Harness, Tools, Tests,
            ],
        }
    }
}

/// One workspace crate as the check sees it.
struct Crate {
    name: String,
    dir: String,
    /// Workspace crates it depends on, normal or build.
    deps: Vec<String>,
}

/// Every breach of the layer rules: unknown folders and upward (or sideways) dependencies.
fn breaches(crates: &[Crate]) -> Vec<String> {
    let layer: BTreeMap<&str, Option<Layer>> = crates
        .iter()
        .map(|c| (c.name.as_str(), Layer::of(&c.dir)))
        .collect();
    let mut out = Vec::new();
    for c in crates {
        let Some(own) = layer[c.name.as_str()] else {
            out.push(format!(
                "{} ({}): a folder the layer table does not know",
                c.name, c.dir
            ));
            continue;
        };
        for d in &c.deps {
            let Some(Some(theirs)) = layer.get(d.as_str()) else {
                continue;
            };
            if !own.may_use().contains(theirs) {
                out.push(format!(
                    "{} ({}, {own:?}) depends on {d} ({theirs:?}): {own:?} may use {:?} only",
                    c.name,
                    c.dir,
                    own.may_use()
                ));
            }
        }
    }
    out
}

#[derive(Deserialize)]
struct Metadata {
    packages: Vec<Package>,
    workspace_members: Vec<String>,
    workspace_root: String,
    resolve: Option<Resolve>,
}

#[derive(Deserialize)]
struct Package {
    id: String,
    name: String,
    manifest_path: String,
    dependencies: Vec<Dependency>,
}

#[derive(Deserialize)]
struct Dependency {
    name: String,
    kind: Option<String>,
    path: Option<String>,
}

#[derive(Deserialize)]
struct Resolve {
    nodes: Vec<Node>,
}

#[derive(Deserialize)]
struct Node {
    id: String,
    deps: Vec<NodeDep>,
}

#[derive(Deserialize)]
struct NodeDep {
    pkg: String,
    dep_kinds: Vec<DepKind>,
}

#[derive(Deserialize)]
struct DepKind {
    kind: Option<String>,
}

fn metadata(resolve: bool) -> Metadata {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(&root)
        .args(["metadata", "--format-version", "1", "--offline", "--locked"]);
    if !resolve {
        cmd.arg("--no-deps");
    }
    let out = cmd.output().expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("cargo metadata's JSON")
}

fn workspace_crates(m: &Metadata) -> Vec<Crate> {
    let root = Path::new(&m.workspace_root);
    m.packages
        .iter()
        .filter(|p| m.workspace_members.contains(&p.id))
        .map(|p| {
            let dir = Path::new(&p.manifest_path)
                .parent()
                .unwrap()
                .strip_prefix(root)
                .unwrap()
                .to_string_lossy()
                .into_owned();
            let deps = p
                .dependencies
                .iter()
                .filter(|d| d.path.is_some() && d.kind.as_deref() != Some("dev"))
                .map(|d| d.name.clone())
                .collect();
            Crate {
                name: p.name.clone(),
                dir,
                deps,
            }
        })
        .collect()
}

#[test]
fn every_crate_depends_only_on_the_layers_below_it() {
    let m = metadata(false);
    let crates = workspace_crates(&m);
    assert!(crates.len() >= 20, "{} crates", crates.len());
    let found = breaches(&crates);
    assert!(found.is_empty(), "layer breaches:\n{}", found.join("\n"));
}

#[test]
fn the_check_catches_an_upward_a_sideways_and_an_unknown_dependency() {
    let c = |name: &str, dir: &str, deps: &[&str]| Crate {
        name: name.into(),
        dir: dir.into(),
        deps: deps.iter().map(|d| (*d).to_owned()).collect(),
    };
    let crates = [
        c("msgs", "schemas/msgs", &[]),
        c("bus", "runtime/bus", &["msgs"]),
        c("motor", "drivers/motor", &["msgs", "bus"]),
        c("controller", "services/controller", &["msgs", "bus"]),
        c("vmcu", "runtime/sim/vmcu", &["msgs"]),
        c("node", "runtime/node", &["motor", "controller"]),
    ];
    assert!(breaches(&crates).is_empty(), "{:?}", breaches(&crates));
    // The old tree's faults, one at a time.
    for (bad, what) in [
        (c("mcu", "drivers/mcu", &["controller"]), "Driver"),
        (c("attitude", "services/attitude", &["motor"]), "Service"),
        (c("plant", "runtime/sim/plant", &["bus"]), "Sim"),
        (c("daemonish", "runtime/node", &["vmcu"]), "Node"),
    ] {
        let mut all: Vec<Crate> = crates.iter().map(|k| c(&k.name, &k.dir, &[])).collect();
        let name = bad.name.clone();
        all.push(bad);
        let found = breaches(&all);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(
            found[0].starts_with(&name) && found[0].contains(what),
            "{found:?}"
        );
    }
    let found = breaches(&[c("x", "drivers/a/b", &[])]);
    assert_eq!(
        found,
        ["x (drivers/a/b): a folder the layer table does not know"]
    );
}

/// Crates the robot's service must not link: the simulation, the harness, plotting and the
/// terminal UI.
const NOT_IN_THE_SERVICE: &[&str] = &[
    "pipebot-vmcu",
    "pipebot-plant",
    "pipebot-plant-api",
    "pipebot-lockstep",
    "plotters",
    "ratatui",
    "crossterm",
];

/// The crates `root` links: its normal (and build) dependencies, transitively.
fn linked_by(m: &Metadata, root: &str) -> BTreeSet<String> {
    let resolve = m.resolve.as_ref().expect("resolved metadata");
    let name_of: BTreeMap<&str, &str> = m
        .packages
        .iter()
        .map(|p| (p.id.as_str(), p.name.as_str()))
        .collect();
    let nodes: BTreeMap<&str, &Node> = resolve.nodes.iter().map(|n| (n.id.as_str(), n)).collect();
    let start = m
        .packages
        .iter()
        .find(|p| p.name == root && m.workspace_members.contains(&p.id))
        .unwrap_or_else(|| panic!("{root} is not a workspace crate"));
    let mut seen = BTreeSet::new();
    let mut stack = vec![start.id.as_str()];
    while let Some(id) = stack.pop() {
        if !seen.insert(id) {
            continue;
        }
        for d in &nodes[id].deps {
            if d.dep_kinds.iter().any(|k| k.kind.as_deref() != Some("dev")) {
                stack.push(d.pkg.as_str());
            }
        }
    }
    seen.into_iter().map(|id| name_of[id].to_owned()).collect()
}

#[test]
fn the_service_links_no_simulator_harness_plotting_or_terminal_ui() {
    let m = metadata(true);
    let daemon = linked_by(&m, "pipebot-daemon");
    let bad: Vec<&&str> = NOT_IN_THE_SERVICE
        .iter()
        .filter(|c| daemon.contains(**c))
        .collect();
    assert!(bad.is_empty(), "the service links {bad:?}");
    // The check can fail: the tools link them all.
    let tools = linked_by(&m, "pipebot");
    for c in NOT_IN_THE_SERVICE {
        assert!(tools.contains(*c), "the tools do not link {c}");
    }
    assert!(daemon.contains("iceoryx2") && daemon.contains("pipebot-node"));
}

/// The repository stands alone: no tracked file points at the team's brief outside it (the
/// design and hardware notes live in docs/, in the project's own words) or at a path of the
/// machine it was written on.
#[test]
fn no_file_names_a_path_outside_the_repository() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new("git")
        .current_dir(&root)
        .args(["ls-files", "-z"])
        .output()
        .expect("git runs");
    if !out.status.success() {
        // Not a git checkout (a source tarball): nothing to list.
        return;
    }
    // Built from parts, so that this file, which must name them, does not itself read as a
    // pointer outside the repository to a reader (or a grep) of its text.
    let brief = ["..", "/", "shared"].concat();
    let design = ["DESIGN", ".md"].concat();
    let hardware = ["HARDWARE", ".md"].concat();
    let machine = ["/", "work", "/"].concat();
    let ci = ["/", "check", "/"].concat();
    let outside = [brief, design, hardware, machine, ci];
    let mut found = Vec::new();
    let files: Vec<&[u8]> = out
        .stdout
        .split(|b| *b == 0)
        .filter(|f| !f.is_empty())
        .collect();
    assert!(files.len() > 100, "{} tracked files", files.len());
    for f in files {
        let name = String::from_utf8_lossy(f).into_owned();
        let Ok(text) = std::fs::read_to_string(root.join(&name)) else {
            continue; // binary files
        };
        for (i, line) in text.lines().enumerate() {
            if let Some(p) = outside.iter().find(|p| line.contains(p.as_str())) {
                found.push(format!("{name}:{}: {p}", i + 1));
            }
        }
    }
    assert!(
        found.is_empty(),
        "paths outside the repository:\n{}",
        found.join("\n")
    );
}
