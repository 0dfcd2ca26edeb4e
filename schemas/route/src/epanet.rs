//! Route maps from a utility's EPANET network model (`.inp`): the path between two nodes
//! through pipes the robot fits, written in this crate's TOML format.
//!
//! What is read: `[JUNCTIONS]`, `[TANKS]` (elevations), `[RESERVOIRS]` (no usable elevation),
//! `[PIPES]`, `[PUMPS]`, `[VALVES]`, `[STATUS]`, `[COORDINATES]`, `[VERTICES]`, `[OPTIONS]`
//! `Units`; every other section is skipped. See `docs/epanet-import.md`.

use std::collections::{BinaryHeap, HashMap};
use std::fmt::{self, Write as _};
use std::io::Read as _;
use std::path::Path;

use crate::model::{
    MAX_BRANCH_DIAMETER_M, MAX_FLOW_M_S, MAX_ROUTE_LENGTH_M, MAX_STRAIGHT_LENGTH_M,
    MIN_BRANCH_DIAMETER_M, RouteMap,
};
use crate::{MAX_SEGMENTS, RouteError};

/// Largest `.inp` (or flows) file read, bytes (16 MiB): a city's network of ~100 000 pipes
/// takes 10–15 MB.
pub const MAX_INP_BYTES: u64 = 16 << 20;
/// Most nodes (junctions, reservoirs, tanks) in one network.
pub const MAX_INP_NODES: usize = 500_000;
/// Most links (pipes, pumps, valves) in one network.
pub const MAX_INP_LINKS: usize = 500_000;
/// Most `[VERTICES]` points in one network.
pub const MAX_INP_VERTICES: usize = 2_000_000;
/// Longest node or link ID, bytes (EPANET's own limit, `MAXID`).
pub const MAX_ID_BYTES: usize = 31;
/// Default plan deflection below which a joint between pipes is no fitting, degrees: push-on
/// and mechanical joints deflect up to about 5° without one (AWWA C600).
pub const DEFAULT_MIN_BEND_DEG: f64 = 5.0;
/// Default bend centreline radius, pipe diameters (a long-radius elbow): the model has none.
pub const DEFAULT_BEND_RADIUS_D: f64 = 1.5;
/// Most links meeting at a fitting on the path: a tee has 3, a cross 4; more is no fitting
/// (and bounds the work of finding its run).
pub const MAX_FITTING_LINKS: usize = 16;
/// Largest bend the importer writes, degrees: beyond it the path doubles back on itself.
pub const MAX_IMPORTED_BEND_DEG: f64 = 170.0;

/// An import failure: one line naming the file (and line) or the pipe or node at fault.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpanetError {
    /// The message, e.g. `net.inp:42: [PIPES]: diameter "x" is not a number`.
    pub message: String,
}

impl fmt::Display for EpanetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for EpanetError {}

/// `token` quoted for a message: at most 40 characters, control characters escaped, so that an
/// error stays one short line whatever the file holds.
fn quote(token: &str) -> String {
    const MAX: usize = 40;
    match token.char_indices().nth(MAX) {
        Some((cut, _)) => format!("{:?}…", &token[..cut]),
        None => format!("{token:?}"),
    }
}

fn err(message: impl Into<String>) -> EpanetError {
    EpanetError {
        message: message.into(),
    }
}

/// What to import and the robot it is for.
pub struct ImportOptions<'a> {
    /// Node ID of the insertion point A.
    pub from: String,
    /// Node ID of the extraction point B.
    pub to: String,
    /// Smallest pipe inner diameter the robot travels, m (`robot.min_pipe_diameter_m`).
    pub min_diameter_m: f64,
    /// Largest pipe inner diameter the robot travels, m (`robot.max_pipe_diameter_m`).
    pub max_diameter_m: f64,
    /// Bend centreline radius written, in pipe diameters (the model has no radii).
    pub bend_radius_d: f64,
    /// Smallest bend radius the robot passes at a diameter, m, if it is larger than
    /// `bend_radius_d` × D (the navigator's `min_bend_radius_m`).
    pub min_bend_radius_m: Option<&'a dyn Fn(f64) -> f64>,
    /// Plan-and-slope deflection below which a joint is not written as a bend, degrees.
    pub min_bend_deg: f64,
    /// Flows per pipe in the file's flow units (+ from node 1 to node 2): `(origin, CSV text)`.
    pub flows: Option<(String, String)>,
    /// Route name (default: from the file's title and the nodes).
    pub name: Option<String>,
    /// An end cap this far beyond B, m (default: an open pipe).
    pub end_cap_m: Option<f64>,
    /// The coordinate reference system of the model's `[COORDINATES]`, written as the map's
    /// `crs` (an EPANET file does not name it; default: none written).
    pub crs: Option<String>,
}

impl ImportOptions<'_> {
    /// Options for the path `from` → `to` with the format's diameter range and defaults.
    pub fn new(from: &str, to: &str) -> Self {
        ImportOptions {
            from: from.to_owned(),
            to: to.to_owned(),
            min_diameter_m: crate::MIN_DIAMETER_M,
            max_diameter_m: crate::MAX_DIAMETER_M,
            bend_radius_d: DEFAULT_BEND_RADIUS_D,
            min_bend_radius_m: None,
            min_bend_deg: DEFAULT_MIN_BEND_DEG,
            flows: None,
            name: None,
            end_cap_m: None,
            crs: None,
        }
    }
}

/// An imported route: the TOML text, the validated map, and what it was made from.
#[derive(Debug, Clone)]
pub struct Imported {
    /// The route map in this crate's TOML format, with comments naming pipes and nodes.
    pub toml: String,
    /// The same, parsed and validated.
    pub map: RouteMap,
    /// Link IDs along the path, A first.
    pub pipes: Vec<String>,
    /// Node IDs along the path, A first.
    pub nodes: Vec<String>,
    /// Sum of the path's pipe lengths, m.
    pub pipe_length_m: f64,
    /// What was approximated (tee angles, reservoir ends, pipes without flow), one line each.
    pub warnings: Vec<String>,
}

/// Reads an EPANET `.inp` file within [`MAX_INP_BYTES`] (a regular file only, never blocking).
pub fn read_bounded(path: &Path) -> Result<String, EpanetError> {
    let origin = path.display().to_string();
    let io = |e: std::io::Error| err(format!("{origin}: cannot read: {e}"));
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(err(format!(
            "{origin}: cannot read: it is not a regular file"
        )));
    }
    if meta.len() > MAX_INP_BYTES {
        return Err(err(format!(
            "{origin}: too large: {} bytes; at most {MAX_INP_BYTES} bytes (16 MiB) are accepted",
            meta.len()
        )));
    }
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY);
    }
    let file = options.open(path).map_err(io)?;
    if !file.metadata().map_err(io)?.is_file() {
        return Err(err(format!(
            "{origin}: cannot read: it is not a regular file"
        )));
    }
    let mut buf = Vec::new();
    file.take(MAX_INP_BYTES + 1)
        .read_to_end(&mut buf)
        .map_err(io)?;
    if buf.len() as u64 > MAX_INP_BYTES {
        return Err(err(format!(
            "{origin}: too large: it grew past {MAX_INP_BYTES} bytes (16 MiB) while read"
        )));
    }
    // Models exported on Windows are often Latin-1: IDs stay comparable either way.
    Ok(String::from_utf8_lossy(&buf).into_owned())
}

/// Reads `path` and imports the route (see [`import_epanet_str`]).
pub fn import_epanet_file(path: &Path, opts: &ImportOptions<'_>) -> Result<Imported, EpanetError> {
    let text = read_bounded(path)?;
    import_epanet_str(&text, &path.display().to_string(), opts)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum NodeKind {
    Junction,
    Reservoir,
    Tank,
}

struct Node {
    id: String,
    kind: NodeKind,
    /// Elevation, model length units; a reservoir has none.
    elevation: Option<f64>,
    xy: Option<(f64, f64)>,
    links: Vec<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum LinkKind {
    Pipe,
    Pump,
    Valve,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Status {
    Open,
    Closed,
    CheckValve,
}

struct Link {
    id: String,
    kind: LinkKind,
    n1: usize,
    n2: usize,
    /// m (pipes).
    length_m: f64,
    /// m (pipes and valves).
    diameter_m: f64,
    status: Status,
    vertices: Vec<(f64, f64)>,
    /// m³/s, + from node 1 to node 2.
    flow_m3_s: Option<f64>,
}

/// Length unit (m per unit), diameter unit (m per unit) and flow unit (m³/s per unit).
fn units(name: &str) -> Option<(f64, f64, f64)> {
    const US: (f64, f64) = (0.3048, 0.0254);
    const SI: (f64, f64) = (1.0, 0.001);
    let gal = 3.785_411_784e-3;
    let q = match name.to_ascii_uppercase().as_str() {
        "CFS" => (US, 0.028_316_846_592),
        "GPM" => (US, gal / 60.0),
        "MGD" => (US, 1e6 * gal / 86_400.0),
        "IMGD" => (US, 1e6 * 4.546_09e-3 / 86_400.0),
        "AFD" => (US, 1_233.481_837_547_52 / 86_400.0),
        "LPS" => (SI, 1e-3),
        "LPM" => (SI, 1e-3 / 60.0),
        "MLD" => (SI, 1e3 / 86_400.0),
        "CMH" => (SI, 1.0 / 3_600.0),
        "CMD" => (SI, 1.0 / 86_400.0),
        "CMS" => (SI, 1.0),
        _ => return None,
    };
    Some((q.0.0, q.0.1, q.1))
}

struct Net {
    title: Option<String>,
    nodes: Vec<Node>,
    links: Vec<Link>,
    node_ix: HashMap<String, usize>,
    link_ix: HashMap<String, usize>,
    /// m³/s per flow unit.
    flow_unit_m3_s: f64,
    flow_unit: String,
}

/// One data line: 1-based line number and its whitespace-separated fields.
struct Line<'t> {
    no: usize,
    fields: Vec<&'t str>,
}

fn parse_net(text: &str, origin: &str) -> Result<Net, EpanetError> {
    let mut sections: HashMap<String, Vec<Line<'_>>> = HashMap::new();
    let mut section = String::new();
    let mut title: Option<String> = None;
    for (i, raw) in text.lines().enumerate() {
        let no = i + 1;
        let line = raw.split(';').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        if line.starts_with('[') {
            let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) else {
                return Err(err(format!(
                    "{origin}:{no}: malformed section header {}, expected [NAME]",
                    quote(line)
                )));
            };
            section = name.trim().to_ascii_uppercase();
            continue;
        }
        if section == "TITLE" {
            // The route's name: the title's first 80 characters, printable ones only.
            title
                .get_or_insert_with(|| line.chars().filter(|c| !c.is_control()).take(80).collect());
            continue;
        }
        if matches!(
            section.as_str(),
            "JUNCTIONS"
                | "RESERVOIRS"
                | "TANKS"
                | "PIPES"
                | "PUMPS"
                | "VALVES"
                | "STATUS"
                | "COORDINATES"
                | "VERTICES"
                | "OPTIONS"
        ) {
            sections.entry(section.clone()).or_default().push(Line {
                no,
                fields: line.split_whitespace().collect(),
            });
        } else if section.is_empty() {
            return Err(err(format!(
                "{origin}:{no}: data before any [SECTION] header: not an EPANET input file"
            )));
        }
    }
    let get = |s: &str| sections.get(s).map(Vec::as_slice).unwrap_or(&[]);

    // Units first: every length depends on them.
    let mut unit_name = "GPM".to_owned();
    for l in get("OPTIONS") {
        if l.fields[0].eq_ignore_ascii_case("units") {
            let Some(u) = l.fields.get(1) else {
                return Err(err(format!(
                    "{origin}:{}: [OPTIONS]: Units without a value",
                    l.no
                )));
            };
            if units(u).is_none() {
                return Err(err(format!(
                    "{origin}:{}: [OPTIONS]: unknown Units {}, expected CFS, GPM, MGD, IMGD, \
                     AFD, LPS, LPM, MLD, CMH, CMD or CMS",
                    l.no,
                    quote(u)
                )));
            }
            unit_name = u.to_ascii_uppercase();
        }
    }
    let (len_m, dia_m, flow_m3_s) = units(&unit_name).unwrap_or((0.3048, 0.0254, 1.0));

    let number = |l: &Line<'_>, sec: &str, i: usize, what: &str| -> Result<f64, EpanetError> {
        let Some(f) = l.fields.get(i) else {
            return Err(err(format!(
                "{origin}:{}: [{sec}]: missing {what} (field {})",
                l.no,
                i + 1
            )));
        };
        match f.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(err(format!(
                "{origin}:{}: [{sec}]: {what} {} is not a finite number",
                l.no,
                quote(f)
            ))),
        }
    };
    let id_of = |l: &Line<'_>, sec: &str, i: usize, what: &str| -> Result<String, EpanetError> {
        let Some(f) = l.fields.get(i) else {
            return Err(err(format!(
                "{origin}:{}: [{sec}]: missing {what} (field {})",
                l.no,
                i + 1
            )));
        };
        if f.len() > MAX_ID_BYTES {
            return Err(err(format!(
                "{origin}:{}: [{sec}]: {what} {} is longer than {MAX_ID_BYTES} bytes",
                l.no,
                quote(f)
            )));
        }
        // IDs are printed in messages and route comments: no control characters.
        if f.chars().any(char::is_control) {
            return Err(err(format!(
                "{origin}:{}: [{sec}]: {what} {} holds a control character",
                l.no,
                quote(f)
            )));
        }
        Ok((*f).to_owned())
    };

    let mut nodes: Vec<Node> = Vec::new();
    let mut node_ix = HashMap::new();
    for (sec, kind) in [
        ("JUNCTIONS", NodeKind::Junction),
        ("RESERVOIRS", NodeKind::Reservoir),
        ("TANKS", NodeKind::Tank),
    ] {
        for l in get(sec) {
            let id = id_of(l, sec, 0, "node ID")?;
            let elevation = match kind {
                NodeKind::Reservoir => {
                    number(l, sec, 1, "head")?;
                    None
                }
                _ => Some(number(l, sec, 1, "elevation")? * len_m),
            };
            if nodes.len() >= MAX_INP_NODES {
                return Err(err(format!(
                    "{origin}:{}: [{sec}]: more than {MAX_INP_NODES} nodes",
                    l.no
                )));
            }
            if node_ix.insert(id.clone(), nodes.len()).is_some() {
                return Err(err(format!(
                    "{origin}:{}: [{sec}]: node {id} is defined twice",
                    l.no
                )));
            }
            nodes.push(Node {
                id,
                kind,
                elevation,
                xy: None,
                links: Vec::new(),
            });
        }
    }

    let mut links: Vec<Link> = Vec::new();
    let mut link_ix = HashMap::new();
    for (sec, kind) in [
        ("PIPES", LinkKind::Pipe),
        ("PUMPS", LinkKind::Pump),
        ("VALVES", LinkKind::Valve),
    ] {
        for l in get(sec) {
            let id = id_of(l, sec, 0, "link ID")?;
            let end = |i: usize| -> Result<usize, EpanetError> {
                let n = id_of(l, sec, i, "node")?;
                node_ix.get(&n).copied().ok_or_else(|| {
                    err(format!(
                        "{origin}:{}: [{sec}]: {} {id}: unknown node {n}",
                        l.no,
                        kind_name(kind)
                    ))
                })
            };
            let (n1, n2) = (end(1)?, end(2)?);
            if n1 == n2 {
                return Err(err(format!(
                    "{origin}:{}: [{sec}]: {} {id} starts and ends at node {}",
                    l.no,
                    kind_name(kind),
                    nodes[n1].id
                )));
            }
            let (mut length_m, mut diameter_m, mut status) = (0.0, 0.0, Status::Open);
            match kind {
                LinkKind::Pipe => {
                    if l.fields.len() < 6 {
                        return Err(err(format!(
                            "{origin}:{}: [PIPES]: pipe {id}: {} fields, expected ID, node 1, \
                             node 2, length, diameter, roughness[, minor loss[, status]]",
                            l.no,
                            l.fields.len()
                        )));
                    }
                    length_m = number(l, sec, 3, "length")? * len_m;
                    diameter_m = number(l, sec, 4, "diameter")? * dia_m;
                    number(l, sec, 5, "roughness")?;
                    if l.fields.len() > 6 {
                        number(l, sec, 6, "minor loss")?;
                    }
                    if let Some(s) = l.fields.get(7) {
                        status = match s.to_ascii_uppercase().as_str() {
                            "OPEN" => Status::Open,
                            "CLOSED" => Status::Closed,
                            "CV" => Status::CheckValve,
                            _ => {
                                return Err(err(format!(
                                    "{origin}:{}: [PIPES]: pipe {id}: status {}, expected \
                                     Open, Closed or CV",
                                    l.no,
                                    quote(s)
                                )));
                            }
                        };
                    }
                    if length_m <= 0.0 || diameter_m <= 0.0 {
                        return Err(err(format!(
                            "{origin}:{}: [PIPES]: pipe {id}: length and diameter must be > 0",
                            l.no
                        )));
                    }
                }
                LinkKind::Valve => {
                    diameter_m = number(l, sec, 3, "diameter")? * dia_m;
                }
                LinkKind::Pump => {}
            }
            if links.len() >= MAX_INP_LINKS {
                return Err(err(format!(
                    "{origin}:{}: [{sec}]: more than {MAX_INP_LINKS} links",
                    l.no
                )));
            }
            if link_ix.insert(id.clone(), links.len()).is_some() {
                return Err(err(format!(
                    "{origin}:{}: [{sec}]: link {id} is defined twice",
                    l.no
                )));
            }
            nodes[n1].links.push(links.len());
            nodes[n2].links.push(links.len());
            links.push(Link {
                id,
                kind,
                n1,
                n2,
                length_m,
                diameter_m,
                status,
                vertices: Vec::new(),
                flow_m3_s: None,
            });
        }
    }

    for l in get("STATUS") {
        let id = id_of(l, "STATUS", 0, "link ID")?;
        let Some(&k) = link_ix.get(&id) else {
            return Err(err(format!(
                "{origin}:{}: [STATUS]: unknown link {id}",
                l.no
            )));
        };
        let Some(s) = l.fields.get(1) else {
            return Err(err(format!(
                "{origin}:{}: [STATUS]: link {id} without a status",
                l.no
            )));
        };
        match s.to_ascii_uppercase().as_str() {
            "CLOSED" => links[k].status = Status::Closed,
            "OPEN" if links[k].status == Status::Closed => links[k].status = Status::Open,
            // A pump speed or valve setting: the link stays what it is (the robot passes
            // neither).
            _ => {}
        }
    }

    for l in get("COORDINATES") {
        let id = id_of(l, "COORDINATES", 0, "node ID")?;
        let Some(&n) = node_ix.get(&id) else {
            return Err(err(format!(
                "{origin}:{}: [COORDINATES]: unknown node {id}",
                l.no
            )));
        };
        let x = number(l, "COORDINATES", 1, "x")?;
        let y = number(l, "COORDINATES", 2, "y")?;
        nodes[n].xy = Some((x, y));
    }

    let mut vertices = 0usize;
    for l in get("VERTICES") {
        let id = id_of(l, "VERTICES", 0, "link ID")?;
        let Some(&k) = link_ix.get(&id) else {
            return Err(err(format!(
                "{origin}:{}: [VERTICES]: unknown link {id}",
                l.no
            )));
        };
        let x = number(l, "VERTICES", 1, "x")?;
        let y = number(l, "VERTICES", 2, "y")?;
        vertices += 1;
        if vertices > MAX_INP_VERTICES {
            return Err(err(format!(
                "{origin}:{}: [VERTICES]: more than {MAX_INP_VERTICES} vertices",
                l.no
            )));
        }
        links[k].vertices.push((x, y));
    }

    Ok(Net {
        title,
        nodes,
        links,
        node_ix,
        link_ix,
        flow_unit_m3_s: flow_m3_s,
        flow_unit: unit_name,
    })
}

fn kind_name(kind: LinkKind) -> &'static str {
    match kind {
        LinkKind::Pipe => "pipe",
        LinkKind::Pump => "pump",
        LinkKind::Valve => "valve",
    }
}

/// Reads `pipe_id,flow` lines (flow in the network's units, + from node 1 to node 2).
fn apply_flows(net: &mut Net, origin: &str, text: &str) -> Result<(), EpanetError> {
    let mut first = true;
    for (i, raw) in text.lines().enumerate() {
        let no = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 2 {
            return Err(err(format!(
                "{origin}:{no}: {} fields, expected pipe_id,flow",
                fields.len()
            )));
        }
        let header = std::mem::replace(&mut first, false);
        let Ok(q) = fields[1].parse::<f64>() else {
            if header {
                continue; // a header line such as `pipe_id,flow`
            }
            return Err(err(format!(
                "{origin}:{no}: flow {} is not a number",
                quote(fields[1])
            )));
        };
        if !q.is_finite() {
            return Err(err(format!(
                "{origin}:{no}: flow {} is not finite",
                quote(fields[1])
            )));
        }
        let Some(&k) = net.link_ix.get(fields[0]) else {
            return Err(err(format!(
                "{origin}:{no}: unknown pipe {}",
                quote(fields[0])
            )));
        };
        if net.links[k]
            .flow_m3_s
            .replace(q * net.flow_unit_m3_s)
            .is_some()
        {
            return Err(err(format!(
                "{origin}:{no}: pipe {} is given twice",
                fields[0]
            )));
        }
    }
    Ok(())
}

/// Why the robot cannot travel a link, or `None`.
fn blocked(link: &Link, opts: &ImportOptions<'_>) -> Option<String> {
    match link.kind {
        LinkKind::Pump => return Some(format!("pump {}: the robot cannot pass a pump", link.id)),
        LinkKind::Valve => {
            return Some(format!(
                "valve {}: the robot cannot pass a control valve",
                link.id
            ));
        }
        LinkKind::Pipe => {}
    }
    match link.status {
        Status::Closed => return Some(format!("pipe {} is closed", link.id)),
        Status::CheckValve => {
            return Some(format!(
                "pipe {} has a check valve (status CV): the robot cannot pass its flap",
                link.id
            ));
        }
        Status::Open => {}
    }
    let d = link.diameter_m;
    // 0.1 mm: a model's inch figures converted back and forth.
    if d < opts.min_diameter_m - 1e-4 {
        return Some(format!(
            "pipe {} is too small for the robot: {:.1} mm ({:.2} in), the robot needs at \
             least {:.1} mm",
            link.id,
            d * 1e3,
            d / 0.0254,
            opts.min_diameter_m * 1e3
        ));
    }
    if d > opts.max_diameter_m + 1e-4 {
        return Some(format!(
            "pipe {} is too large for the robot: {:.1} mm ({:.2} in), its arms reach at most \
             {:.1} mm",
            link.id,
            d * 1e3,
            d / 0.0254,
            opts.max_diameter_m * 1e3
        ));
    }
    None
}

/// Shortest path by length from `a` to `b` over the links `usable` admits: the links and
/// nodes in order, or `None`.
fn dijkstra(
    net: &Net,
    a: usize,
    b: usize,
    through_junctions_only: bool,
    usable: impl Fn(&Link) -> bool,
) -> Option<(Vec<usize>, Vec<usize>)> {
    #[derive(PartialEq)]
    struct Item(f64, usize);
    impl Eq for Item {}
    impl Ord for Item {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
        }
    }
    impl PartialOrd for Item {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    let n = net.nodes.len();
    let mut dist = vec![f64::INFINITY; n];
    let mut via: Vec<Option<usize>> = vec![None; n];
    let mut heap = BinaryHeap::new();
    dist[a] = 0.0;
    heap.push(Item(0.0, a));
    while let Some(Item(d, u)) = heap.pop() {
        if d > dist[u] {
            continue;
        }
        if u == b {
            break;
        }
        // The robot cannot travel through a tank or a reservoir: only start there.
        if u != a && net.nodes[u].kind != NodeKind::Junction && through_junctions_only {
            continue;
        }
        for &k in &net.nodes[u].links {
            let link = &net.links[k];
            if !usable(link) {
                continue;
            }
            let v = if link.n1 == u { link.n2 } else { link.n1 };
            let nd = d + link.length_m;
            if nd < dist[v] {
                dist[v] = nd;
                via[v] = Some(k);
                heap.push(Item(nd, v));
            }
        }
    }
    if !dist[b].is_finite() {
        return None;
    }
    let (mut links, mut nodes) = (Vec::new(), vec![b]);
    let mut u = b;
    while u != a {
        let k = via[u]?;
        links.push(k);
        let link = &net.links[k];
        u = if link.n1 == u { link.n2 } else { link.n1 };
        nodes.push(u);
    }
    links.reverse();
    nodes.reverse();
    Some((links, nodes))
}

type V3 = [f64; 3];

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit(a: V3) -> V3 {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

fn angle_deg(a: V3, b: V3) -> f64 {
    dot(a, b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// A straight piece of one pipe between two plan points (vertices or nodes).
struct Piece {
    link: usize,
    length_m: f64,
    /// Unit travel direction (east, north, up).
    dir: V3,
    inclination_deg: f64,
    flow_m_s: f64,
    diameter_m: f64,
    /// The node the piece ends at (`None`: a vertex inside its pipe).
    end_node: Option<usize>,
    /// Plan points of its start and end (the model's coordinates).
    plan: [(f64, f64); 2],
    from_node: usize,
    to_node: usize,
}

/// Plan direction leaving node `n` along link `k` (unit, z = 0), or `None` without geometry.
fn outward(net: &Net, k: usize, n: usize) -> Option<V3> {
    let link = &net.links[k];
    let here = net.nodes[n].xy?;
    let other = if link.n1 == n { link.n2 } else { link.n1 };
    // The first point away from the node: vertices from this end, then the far node.
    let vertices: Box<dyn Iterator<Item = &(f64, f64)>> = if link.n1 == n {
        Box::new(link.vertices.iter())
    } else {
        Box::new(link.vertices.iter().rev())
    };
    vertices.copied().chain(net.nodes[other].xy).find_map(|p| {
        let v = [p.0 - here.0, p.1 - here.1, 0.0];
        (dot(v, v) > 0.0).then(|| unit(v))
    })
}

enum Out {
    Straight {
        length_m: f64,
        inclination_deg: f64,
        flow_m_s: f64,
        diameter_m: f64,
        trim_start: f64,
        trim_end: f64,
        what: String,
        /// Where it ends along the pipes' model lengths from A (before the fittings' trims;
        /// after them once the straights are final), m.
        end_u: f64,
    },
    Bend {
        angle_deg: f64,
        roll_deg: f64,
        radius_m: f64,
        diameter_m: f64,
        what: String,
        end_u: f64,
    },
    Tee {
        entry: &'static str,
        exit: &'static str,
        branch_diameter_m: f64,
        diameter_m: f64,
        what: String,
        end_u: f64,
    },
}

impl Out {
    fn end_u(&self) -> f64 {
        match self {
            Out::Straight { end_u, .. } | Out::Bend { end_u, .. } | Out::Tee { end_u, .. } => {
                *end_u
            }
        }
    }
}

/// The plan point at `u` m along the pieces' model lengths from A: on the piece holding it,
/// in proportion (each piece's model length is its pipe's, shared out by plan length).
fn plan_at(pieces: &[Piece], u: f64) -> (f64, f64) {
    let mut at = 0.0;
    for p in pieces {
        if u <= at + p.length_m || std::ptr::eq(p, pieces.last().unwrap_or(p)) {
            let f = if p.length_m > 0.0 {
                ((u - at) / p.length_m).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let [a, b] = p.plan;
            return (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1));
        }
        at += p.length_m;
    }
    (0.0, 0.0)
}

fn side_word(roll: f64) -> Option<&'static str> {
    [
        (0.0, "left"),
        (90.0, "up"),
        (180.0, "right"),
        (-180.0, "right"),
        (-90.0, "down"),
    ]
    .into_iter()
    .find(|&(r, _)| (roll - r).abs() < 0.05)
    .map(|(_, w)| w)
}

/// Imports the route from `from` to `to` of the EPANET network in `text` (`origin` names it
/// in errors): the shortest path by length through pipes the robot fits, as a validated route
/// map. Refuses, naming the link, a path the robot cannot travel, and names the file and line
/// of any malformed line.
pub fn import_epanet_str(
    text: &str,
    origin: &str,
    opts: &ImportOptions<'_>,
) -> Result<Imported, EpanetError> {
    if !(opts.bend_radius_d.is_finite() && opts.bend_radius_d >= 0.5) {
        return Err(err(format!(
            "bend radius (--bend-radius-d) {} D: expected at least 0.5 D",
            opts.bend_radius_d
        )));
    }
    if !(opts.min_bend_deg.is_finite() && (0.0..=90.0).contains(&opts.min_bend_deg)) {
        return Err(err(format!(
            "smallest bend (--min-bend-deg) {}°: expected 0 to 90°",
            opts.min_bend_deg
        )));
    }
    let mut net = parse_net(text, origin)?;
    if let Some((forigin, ftext)) = &opts.flows {
        apply_flows(&mut net, forigin, ftext)?;
    }
    let node = |id: &str, which: &str| {
        net.node_ix.get(id).copied().ok_or_else(|| {
            err(format!(
                "{origin}: {which} node {} is not in the network (not a junction, reservoir \
                 or tank)",
                quote(id)
            ))
        })
    };
    let a = node(&opts.from, "--from")?;
    let b = node(&opts.to, "--to")?;
    if a == b {
        return Err(err(format!(
            "{origin}: --from and --to are the same node {}",
            opts.from
        )));
    }
    let Some((path, path_nodes)) = dijkstra(&net, a, b, true, |l| blocked(l, opts).is_none())
    else {
        // Say why: the first link the robot cannot pass on the shortest path over every link.
        return Err(match dijkstra(&net, a, b, false, |_| true) {
            Some((links, nodes)) => {
                let why: Vec<String> = links
                    .iter()
                    .filter_map(|&k| blocked(&net.links[k], opts))
                    .chain(nodes[1..nodes.len() - 1].iter().filter_map(|&n| {
                        let node = &net.nodes[n];
                        match node.kind {
                            NodeKind::Junction => None,
                            NodeKind::Tank => {
                                Some(format!("tank {}: the robot cannot pass a tank", node.id))
                            }
                            NodeKind::Reservoir => Some(format!(
                                "reservoir {}: the robot cannot pass a reservoir",
                                node.id
                            )),
                        }
                    }))
                    .collect();
                let more = match why.len() {
                    0 | 1 => String::new(),
                    n => format!(" (and {} more link(s) on it)", n - 1),
                };
                err(format!(
                    "{origin}: no path from node {} to node {} that the robot can travel; the \
                     shortest path over all links is blocked at {}{more}",
                    opts.from,
                    opts.to,
                    why.first().map_or("?", String::as_str)
                ))
            }
            None => err(format!(
                "{origin}: node {} and node {} are not connected",
                opts.from, opts.to
            )),
        });
    };
    let mut warnings = Vec::new();

    // The path as straight pieces, one per plan segment of each pipe.
    let mut pieces: Vec<Piece> = Vec::new();
    for (i, &k) in path.iter().enumerate() {
        let link = &net.links[k];
        let (from, to) = (path_nodes[i], path_nodes[i + 1]);
        let forward = link.n1 == from;
        let mut pts = Vec::with_capacity(link.vertices.len() + 2);
        for n in [from, to] {
            if net.nodes[n].xy.is_none() {
                return Err(err(format!(
                    "{origin}: node {} has no [COORDINATES]: the bends along the route cannot \
                     be told",
                    net.nodes[n].id
                )));
            }
        }
        pts.extend(net.nodes[from].xy);
        if forward {
            pts.extend(link.vertices.iter().copied());
        } else {
            pts.extend(link.vertices.iter().rev().copied());
        }
        pts.extend(net.nodes[to].xy);
        // (plan length, plan direction, plan ends) of each leg between points.
        type Leg = (f64, V3, [(f64, f64); 2]);
        let mut legs: Vec<Leg> = Vec::new();
        for w in pts.windows(2) {
            let v = [w[1].0 - w[0].0, w[1].1 - w[0].1, 0.0];
            let l = dot(v, v).sqrt();
            if l > 0.0 {
                legs.push((l, unit(v), [w[0], w[1]]));
            }
        }
        let plan: f64 = legs.iter().map(|l| l.0).sum();
        if legs.is_empty() || plan <= 0.0 {
            return Err(err(format!(
                "{origin}: pipe {}: its ends are at the same plan coordinates: its direction \
                 cannot be told",
                link.id
            )));
        }
        let dz = match (net.nodes[from].elevation, net.nodes[to].elevation) {
            (Some(z0), Some(z1)) => z1 - z0,
            _ => {
                let r = if net.nodes[from].kind == NodeKind::Reservoir {
                    from
                } else {
                    to
                };
                warnings.push(format!(
                    "pipe {}: reservoir {} has no elevation (only a head): taken as level",
                    link.id, net.nodes[r].id
                ));
                0.0
            }
        };
        if dz.abs() >= 0.9998 * link.length_m {
            return Err(err(format!(
                "{origin}: pipe {}: its ends' elevations differ by {:.2} m over {:.2} m of \
                 pipe: vertical or inconsistent, the robot's route format needs a slope within \
                 ±89°",
                link.id, dz, link.length_m
            )));
        }
        let incl = (dz / link.length_m).asin();
        let area = std::f64::consts::PI * link.diameter_m * link.diameter_m / 4.0;
        let flow_m_s = match link.flow_m3_s {
            Some(q) => {
                let v = if forward { q } else { -q } / area;
                if v.abs() > MAX_FLOW_M_S {
                    return Err(err(format!(
                        "pipe {}: flow {:.3} m/s beyond the format's ±{MAX_FLOW_M_S} m/s",
                        link.id, v
                    )));
                }
                v
            }
            None => {
                if opts.flows.is_some() {
                    warnings.push(format!("pipe {}: no flow given: 0 m/s written", link.id));
                }
                0.0
            }
        };
        let nlegs = legs.len();
        for (j, (l, h, plan_ends)) in legs.into_iter().enumerate() {
            pieces.push(Piece {
                link: k,
                length_m: link.length_m * l / plan,
                dir: [h[0] * incl.cos(), h[1] * incl.cos(), incl.sin()],
                inclination_deg: incl.to_degrees(),
                flow_m_s,
                diameter_m: link.diameter_m,
                end_node: (j + 1 == nlegs).then_some(to),
                plan: plan_ends,
                from_node: from,
                to_node: to,
            });
        }
    }

    // Pieces and joints → segments.
    let mut out: Vec<Out> = Vec::new();
    let piece_what = |p: &Piece| {
        format!(
            "pipe {} (node {} to {})",
            net.links[p.link].id, net.nodes[p.from_node].id, net.nodes[p.to_node].id
        )
    };
    let straight = |p: &Piece, end_u: f64| Out::Straight {
        length_m: p.length_m,
        inclination_deg: p.inclination_deg,
        flow_m_s: p.flow_m_s,
        diameter_m: p.diameter_m,
        trim_start: 0.0,
        trim_end: 0.0,
        what: piece_what(p),
        end_u,
    };
    let trim = |out: &mut Vec<Out>, end: f64| {
        if let Some(Out::Straight { trim_end, .. }) = out.last_mut() {
            *trim_end += end;
        }
    };
    let mut pending_trim = 0.0;
    // The model length from A to the end of piece i.
    let mut joint_u = 0.0;
    for i in 0..pieces.len() {
        let p = &pieces[i];
        joint_u += p.length_m;
        // A vertex deflecting less than the threshold: the same straight goes on.
        let merged = i > 0
            && pieces[i - 1].link == p.link
            && angle_deg(pieces[i - 1].dir, p.dir) < opts.min_bend_deg;
        if merged {
            if let Some(Out::Straight {
                length_m, end_u, ..
            }) = out.last_mut()
            {
                *length_m += p.length_m;
                *end_u = joint_u;
            }
        } else {
            out.push(straight(p, joint_u));
            if let Some(Out::Straight { trim_start, .. }) = out.last_mut() {
                *trim_start = pending_trim;
            }
        }
        pending_trim = 0.0;
        let Some(q) = pieces.get(i + 1) else {
            break;
        };
        let joint = p.end_node;
        let degree = joint.map_or(2, |n| net.nodes[n].links.len());
        if let Some(n) = joint.filter(|_| degree > MAX_FITTING_LINKS) {
            return Err(err(format!(
                "{origin}: node {}: {degree} links meet there, more than the \
                 {MAX_FITTING_LINKS} of any fitting the robot can pass",
                net.nodes[n].id
            )));
        }
        if let Some(n) = joint.filter(|_| degree >= 3) {
            // A tee (or a cross, modelled as a tee).
            let (e, x) = (p.link, q.link);
            let t = [p.dir[0], p.dir[1], 0.0];
            let t = if dot(t, t) > 0.0 { unit(t) } else { t };
            let dirs: Vec<(usize, V3)> = net.nodes[n]
                .links
                .iter()
                .filter_map(|&k| outward(&net, k, n).map(|d| (k, d)))
                .collect();
            let mut run = (e, x);
            let mut best = f64::INFINITY;
            for (i1, &(k1, d1)) in dirs.iter().enumerate() {
                for &(k2, d2) in &dirs[i1 + 1..] {
                    let c = dot(d1, d2);
                    if c < best {
                        best = c;
                        run = (k1, k2);
                    }
                }
            }
            let in_run = |k: usize| run.0 == k || run.1 == k;
            let xd = outward(&net, x, n).unwrap_or(t);
            let left = cross(t, xd)[2] >= 0.0;
            let turn = angle_deg(t, xd);
            let others: Vec<&Link> = net.nodes[n]
                .links
                .iter()
                .filter(|&&k| k != e && k != x)
                .map(|&k| &net.links[k])
                .collect();
            let (entry, exit, branch_d, run_d, trim_in, trim_out);
            if in_run(e) && in_run(x) {
                entry = "run";
                exit = "straight";
                let bd = others.iter().map(|l| l.diameter_m).fold(0.0, f64::max);
                branch_d = if bd > 0.0 { bd } else { p.diameter_m };
                run_d = p.diameter_m;
                trim_in = branch_d / 2.0;
                trim_out = branch_d / 2.0;
                if turn >= opts.min_bend_deg {
                    warnings.push(format!(
                        "node {}: the run deflects {turn:.1}° in plan; written as a straight tee",
                        net.nodes[n].id
                    ));
                }
            } else if in_run(e) {
                entry = "run";
                exit = if left { "branch-left" } else { "branch-right" };
                branch_d = q.diameter_m;
                run_d = p.diameter_m;
                trim_in = branch_d / 2.0;
                trim_out = run_d / 2.0;
                if (turn - 90.0).abs() >= opts.min_bend_deg {
                    warnings.push(format!(
                        "node {}: the branch leaves at {turn:.1}° in plan; written as a 90° tee",
                        net.nodes[n].id
                    ));
                }
            } else {
                entry = "branch";
                exit = if left { "run-left" } else { "run-right" };
                branch_d = p.diameter_m;
                run_d = q.diameter_m;
                trim_in = run_d / 2.0;
                trim_out = branch_d / 2.0;
                if (turn - 90.0).abs() >= opts.min_bend_deg {
                    warnings.push(format!(
                        "node {}: the branch joins at {turn:.1}° in plan; written as a 90° tee",
                        net.nodes[n].id
                    ));
                }
            }
            if degree > 3 {
                warnings.push(format!(
                    "node {}: {degree} links meet there: written as a tee",
                    net.nodes[n].id
                ));
            }
            if !(MIN_BRANCH_DIAMETER_M..=MAX_BRANCH_DIAMETER_M).contains(&branch_d) {
                return Err(err(format!(
                    "{origin}: node {}: branch diameter {:.1} mm outside the format's {:.1} to \
                     {:.1} mm",
                    net.nodes[n].id,
                    branch_d * 1e3,
                    MIN_BRANCH_DIAMETER_M * 1e3,
                    MAX_BRANCH_DIAMETER_M * 1e3
                )));
            }
            trim(&mut out, trim_in);
            pending_trim = trim_out;
            out.push(Out::Tee {
                entry,
                exit,
                branch_diameter_m: branch_d,
                diameter_m: run_d,
                what: format!(
                    "node {} (tee: {} links; pipe {} to {})",
                    net.nodes[n].id, degree, net.links[e].id, net.links[x].id
                ),
                end_u: joint_u + trim_out,
            });
            continue;
        }
        let theta = angle_deg(p.dir, q.dir);
        if theta < opts.min_bend_deg {
            continue;
        }
        let at = match joint {
            Some(n) => format!(
                "node {} (pipe {} to {})",
                net.nodes[n].id, net.links[p.link].id, net.links[q.link].id
            ),
            None => format!("a vertex of pipe {}", net.links[p.link].id),
        };
        if theta > MAX_IMPORTED_BEND_DEG {
            return Err(err(format!(
                "{origin}: {at}: the path turns back by {theta:.1}° (more than \
                 {MAX_IMPORTED_BEND_DEG}°): no bend the robot can take"
            )));
        }
        // The turn's direction in the upright pipe frame at the bend's start.
        let d1 = p.dir;
        let y_left = unit(cross([0.0, 0.0, 1.0], d1));
        let z_up = cross(d1, y_left);
        let c = dot(d1, q.dir);
        let v = [
            q.dir[0] - c * d1[0],
            q.dir[1] - c * d1[1],
            q.dir[2] - c * d1[2],
        ];
        let mut roll = dot(v, z_up).atan2(dot(v, y_left)).to_degrees();
        if roll <= -180.0 {
            roll += 360.0;
        }
        let d = p.diameter_m;
        let mut radius = opts.bend_radius_d * d;
        if let Some(f) = opts.min_bend_radius_m {
            radius = radius.max(f(d));
        }
        let tangent = radius * (theta.to_radians() / 2.0).tan();
        trim(&mut out, tangent);
        pending_trim = tangent;
        out.push(Out::Bend {
            angle_deg: theta,
            roll_deg: roll,
            radius_m: radius,
            diameter_m: d,
            what: at,
            end_u: joint_u + tangent,
        });
    }

    // Straights keep what their fittings leave; each within the format's bounds.
    let mut segs: Vec<Out> = Vec::with_capacity(out.len());
    for o in out {
        match o {
            Out::Straight {
                length_m,
                inclination_deg,
                flow_m_s,
                diameter_m,
                trim_start,
                trim_end,
                what,
                end_u,
            } => {
                let left = length_m - trim_start - trim_end;
                let start_u = end_u - trim_end - left;
                if left <= 0.001 {
                    return Err(err(format!(
                        "{origin}: {what}: {length_m:.3} m is too short for the fittings at its \
                         ends (they take {:.3} m of it)",
                        trim_start + trim_end
                    )));
                }
                let n = (left / MAX_STRAIGHT_LENGTH_M).ceil().max(1.0);
                for j in 0..n as usize {
                    segs.push(Out::Straight {
                        length_m: left / n,
                        inclination_deg,
                        flow_m_s,
                        diameter_m,
                        trim_start: 0.0,
                        trim_end: 0.0,
                        end_u: start_u + left * (j + 1) as f64 / n,
                        what: if n > 1.0 {
                            format!("{what}, part {} of {n} (at most 10 km a straight)", j + 1)
                        } else {
                            what.clone()
                        },
                    });
                }
            }
            o => segs.push(o),
        }
    }
    let pipe_length_m: f64 = path.iter().map(|&k| net.links[k].length_m).sum();
    if pipe_length_m > MAX_ROUTE_LENGTH_M {
        return Err(err(format!(
            "{origin}: the path from node {} to node {} is {:.3} km of pipe; a route is at most \
             {} km: choose a nearer --to",
            opts.from,
            opts.to,
            pipe_length_m / 1e3,
            MAX_ROUTE_LENGTH_M / 1e3
        )));
    }
    if segs.len() > MAX_SEGMENTS {
        return Err(err(format!(
            "{origin}: the path from node {} to node {} makes {} segments; a route has at most \
             {MAX_SEGMENTS}: choose a nearer --to",
            opts.from,
            opts.to,
            segs.len()
        )));
    }

    let plan: Vec<(f64, f64)> = segs.iter().map(|s| plan_at(&pieces, s.end_u())).collect();
    let toml = write_toml(&net, origin, opts, &path, &path_nodes, &segs, &plan);
    let map = RouteMap::from_toml_str(&toml, "imported route").map_err(|e| {
        // Name the pipe or node behind the segment the parser refused.
        let what = segment_index(&e)
            .and_then(|i| segs.get(i))
            .map(|s| match s {
                Out::Straight { what, .. } | Out::Bend { what, .. } | Out::Tee { what, .. } => {
                    format!(" ({what})")
                }
            })
            .unwrap_or_default();
        err(format!(
            "{origin}: the route from node {} to node {} is not one the robot can be sent \
             along: {e}{what}",
            opts.from, opts.to
        ))
    })?;
    Ok(Imported {
        toml,
        map,
        pipes: path.iter().map(|&k| net.links[k].id.clone()).collect(),
        nodes: path_nodes
            .iter()
            .map(|&n| net.nodes[n].id.clone())
            .collect(),
        pipe_length_m,
        warnings,
    })
}

/// The `N` of the first `segment[N]` in an error.
fn segment_index(e: &RouteError) -> Option<usize> {
    let s = e.to_string();
    let rest = &s[s.find("segment[")? + 8..];
    rest[..rest.find(']')?].parse().ok()
}

fn q(s: &str) -> String {
    let mut o = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            c if c.is_control() => {
                let _ = write!(o, "\\u{:04X}", c as u32);
            }
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

fn write_toml(
    net: &Net,
    origin: &str,
    opts: &ImportOptions<'_>,
    path: &[usize],
    nodes: &[usize],
    segs: &[Out],
    plan: &[(f64, f64)],
) -> String {
    let mut o = String::new();
    let file = Path::new(origin)
        .file_name()
        .map_or(origin.to_owned(), |f| f.to_string_lossy().into_owned());
    let _ = writeln!(
        o,
        "# Imported by `pipebot route import-epanet` from {file} ({} units), node {} to node {}:",
        net.flow_unit, opts.from, opts.to
    );
    let _ = writeln!(
        o,
        "# links {}",
        path.iter()
            .map(|&k| net.links[k].id.as_str())
            .collect::<Vec<_>>()
            .join(" ")
    );
    let _ = writeln!(
        o,
        "# nodes {}",
        nodes
            .iter()
            .map(|&n| net.nodes[n].id.as_str())
            .collect::<Vec<_>>()
            .join(" ")
    );
    let _ = writeln!(o, "version = 1");
    let name = opts.name.clone().unwrap_or_else(|| {
        let t = net.title.as_deref().unwrap_or(file.as_str());
        format!("{t}: node {} to {}", opts.from, opts.to)
    });
    let _ = writeln!(o, "name = {}", q(&name));
    let _ = writeln!(
        o,
        "note = {}",
        q(&format!(
            "imported from {file}: {} links, node {} to node {}",
            path.len(),
            opts.from,
            opts.to
        ))
    );
    let first_d = segs
        .iter()
        .find_map(|s| match s {
            Out::Straight { diameter_m, .. } => Some(*diameter_m),
            _ => None,
        })
        .unwrap_or(crate::MIN_DIAMETER_M);
    let _ = writeln!(o, "diameter_m = {first_d:.6}");
    // The plan coordinates, in the model's own units and system.
    if let Some(crs) = &opts.crs {
        let _ = writeln!(o, "crs = {}", q(crs));
    }
    if let Some((x, y)) = nodes.first().and_then(|&n| net.nodes[n].xy) {
        let _ = writeln!(o, "start_x = {x:?}\nstart_y = {y:?}");
    }
    for (s, (x, y)) in segs.iter().zip(plan) {
        let _ = writeln!(o);
        let at = format!("end_x = {x:?}\nend_y = {y:?}");
        match s {
            Out::Straight {
                length_m,
                inclination_deg,
                flow_m_s,
                diameter_m,
                what,
                ..
            } => {
                let _ = writeln!(o, "[[segment]] # {what}");
                let _ = writeln!(o, "kind = \"straight\"");
                let _ = writeln!(o, "{at}");
                let _ = writeln!(o, "diameter_m = {diameter_m:.6}");
                let _ = writeln!(o, "length_m = {length_m:.4}");
                let _ = writeln!(o, "inclination_deg = {inclination_deg:.4}");
                let _ = writeln!(o, "flow_m_s = {flow_m_s:.4}");
            }
            Out::Bend {
                angle_deg,
                roll_deg,
                radius_m,
                diameter_m,
                what,
                ..
            } => {
                let _ = writeln!(o, "[[segment]] # {what}");
                let _ = writeln!(o, "kind = \"bend\"");
                let _ = writeln!(o, "{at}");
                let _ = writeln!(o, "diameter_m = {diameter_m:.6}");
                let _ = writeln!(o, "angle_deg = {angle_deg:.3}");
                let _ = writeln!(o, "radius_m = {radius_m:.4}");
                match side_word(*roll_deg) {
                    Some(w) => {
                        let _ = writeln!(o, "turn = \"{w}\"");
                    }
                    None => {
                        let _ = writeln!(o, "turn_roll_deg = {roll_deg:.3}");
                    }
                }
            }
            Out::Tee {
                entry,
                exit,
                branch_diameter_m,
                diameter_m,
                what,
                ..
            } => {
                let _ = writeln!(o, "[[segment]] # {what}");
                let _ = writeln!(o, "kind = \"tee\"");
                let _ = writeln!(o, "{at}");
                let _ = writeln!(o, "diameter_m = {diameter_m:.6}");
                let _ = writeln!(o, "entry = \"{entry}\"");
                let _ = writeln!(o, "exit = \"{exit}\"");
                let _ = writeln!(o, "branch_diameter_m = {branch_diameter_m:.6}");
            }
        }
    }
    let _ = writeln!(o, "\n[end] # B: node {}", opts.to);
    if let Some(c) = opts.end_cap_m {
        let _ = writeln!(o, "cap_after_m = {c}");
    }
    o
}
