//! The route map: TOML text through `RouteMap::from_toml_str` (what `RouteMap::load` runs
//! once the file is read within its limits), then the writer and the geometry helpers on
//! every map it accepts.

use pipebot_route::{MAX_ROUTE_BYTES, MAX_SEGMENTS, RANGEFINDER_MAX_RANGE_M, RouteMap};

use crate::engine::{Features, Target};
use crate::mutate::{Rng, toml_aware, toml_keys};
use crate::targets::config::MAX_ERROR_BYTES;

/// The shipped route maps.
pub const DEPLOY_ROUTES: [&str; 3] = [
    include_str!("../../../../deploy/routes/default.toml"),
    include_str!("../../../../deploy/routes/fig14.toml"),
    include_str!("../../../../deploy/routes/lab-straight.toml"),
];

/// Route-map fragments the shipped maps do not have: every segment kind and key.
const FRAGMENTS: &[&str] = &[
    "[[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\nturn_roll_deg = 0\n",
    "[[segment]]\nkind = \"bend\"\nangle_deg = 180\nradius_m = 1e308\n",
    "[[segment]]\nkind = \"tee\"\nentry = \"run\"\nexit = \"branch-left\"\nbranch_diameter_m = 0.3\n",
    "[[segment]]\nkind = \"tee\"\nentry = \"branch\"\nexit = \"run-up\"\n",
    "[[segment]]\nkind = \"straight\"\nlength_m = 1e308\nobstacles_at_m = [0, 1e-9, 2]\n",
    "[end]\ncap_after_m = 1e308\nstop_distance_m = 0\ndwell_s = 3600\nmeasure = \"x\"\n",
    "diameter_m = 0.508\ndiameter_in = 9\n",
];

/// The route-map target.
#[derive(Debug)]
pub struct Route {
    keys: Vec<Vec<u8>>,
}

impl Route {
    /// The target, its key dictionary taken from the shipped maps and the fragments.
    pub fn new() -> Self {
        let mut texts: Vec<&str> = DEPLOY_ROUTES.to_vec();
        texts.extend_from_slice(FRAGMENTS);
        Self {
            keys: toml_keys(&texts),
        }
    }
}

impl Default for Route {
    fn default() -> Self {
        Self::new()
    }
}

/// What every accepted map promises: finite lengths, a written form that reads back the same,
/// geometry helpers that answer finite values.
fn check_map(map: &RouteMap, features: &mut Features) -> Result<(), String> {
    let total = map.total_length_m();
    if !(total.is_finite() && total > 0.0) {
        return Err(format!("accepted a route of length {total} m"));
    }
    features.add(
        "ok-configurations",
        map.configuration_count().min(64) as u64,
    );
    let written = map.to_toml_string();
    match RouteMap::from_toml_str(&written, "written") {
        Ok(again) if again.segments().len() == map.segments().len() => {}
        Ok(_) => return Err("the written map reads back with another segment count".to_owned()),
        Err(e) => return Err(format!("the written map is refused: {e}")),
    }
    for s in [
        0.0,
        total * 0.5,
        total,
        total + 1.0,
        -1.0,
        f64::NAN,
        f64::INFINITY,
    ] {
        for v in [
            map.diameter_at(s),
            map.inclination_at(s),
            map.flow_at(s),
            map.wall_ahead(s),
        ]
        .into_iter()
        .flatten()
        {
            if !v.is_finite() {
                return Err(format!("a geometry helper answered {v} at s = {s}"));
            }
        }
        if let Some(w) = map.wall_ahead_within(s, RANGEFINDER_MAX_RANGE_M)
            && !w.is_finite()
        {
            return Err(format!("wall_ahead_within answered {w} at s = {s}"));
        }
        let _ = map.next_configuration(s);
        let _ = map.configuration_at(s);
    }
    Ok(())
}

impl Target for Route {
    fn name(&self) -> &'static str {
        "route"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        let mut seeds: Vec<Vec<u8>> = DEPLOY_ROUTES
            .iter()
            .map(|r| r.as_bytes().to_vec())
            .collect();
        for f in FRAGMENTS {
            seeds.push(format!("{}{f}", DEPLOY_ROUTES[2]).into_bytes());
        }
        seeds.push(Vec::new());
        // One segment over the limit, counted before any segment is validated.
        let mut many = String::from("version = 1\nname = \"many\"\ndiameter_m = 0.3\n");
        for _ in 0..=MAX_SEGMENTS {
            many.push_str("[[segment]]\nkind = \"straight\"\nlength_m = 1\n");
        }
        many.push_str("[end]\n");
        seeds.push(many.into_bytes());
        seeds
    }

    fn dictionary(&self) -> Vec<Vec<u8>> {
        let mut d = self.keys.clone();
        d.extend(FRAGMENTS.iter().map(|f| f.as_bytes().to_vec()));
        d
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        toml_aware(rng, data, &self.keys, self.max_len());
        true
    }

    /// `RouteMap::load` hands the parser files of up to [`MAX_ROUTE_BYTES`].
    fn grow_to(&self) -> usize {
        MAX_ROUTE_BYTES as usize
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        let text = String::from_utf8_lossy(input);
        match RouteMap::from_toml_str(&text, "fuzz.toml") {
            Ok(map) => check_map(&map, features),
            Err(e) => {
                features.add_text("kind", &format!("{:?}", e.kind()));
                let line = e.to_string();
                let shape = e.diagnostic().map_or(line.as_str(), |d| d.message.as_str());
                features.add_text("err", shape);
                if line.contains('\n') || line.trim().is_empty() {
                    return Err(format!("a route error that is not one line: {line:?}"));
                }
                if line.len() > MAX_ERROR_BYTES {
                    return Err(format!(
                        "a route error of {} bytes: {}…",
                        line.len(),
                        line.chars().take(160).collect::<String>()
                    ));
                }
                Ok(())
            }
        }
    }

    /// The TOML document tree and the segments: up to 93 bytes per byte of text measured
    /// (`x = [1, 1, …]` of 1 MiB: 98 MB; a map of 1 MiB: 75 MB), plus the fixed tables.
    fn alloc_bound(&self, len: usize) -> usize {
        ROUTE_ALLOC_BASE + ROUTE_ALLOC_PER_BYTE * len
    }
}

/// Constant part of the route map's allocation bound, bytes.
pub const ROUTE_ALLOC_BASE: usize = 1 << 20;
/// Bytes allocated at most per byte of route-map text.
pub const ROUTE_ALLOC_PER_BYTE: usize = 128;
