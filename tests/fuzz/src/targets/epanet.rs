//! EPANET network models (`.inp`) through `pipebot_route::epanet::import_epanet_str`, the
//! parser behind `pipebot route import-epanet`: the network read, the path between two nodes
//! found and written as a route map, which must then read back.
//!
//! An input is a first line `FROM TO` (the two node IDs) and the `.inp` text after it.

use pipebot_route::RouteMap;
use pipebot_route::epanet::{ImportOptions, import_epanet_str};

use crate::engine::{Features, Target};
use crate::mutate::{Rng, toml_aware};
use crate::targets::config::MAX_ERROR_BYTES;

/// A network: its file name, its text and node pairs to import between.
type Network = (
    &'static str,
    &'static str,
    &'static [(&'static str, &'static str)],
);

/// EPANET's example networks, as the route crate's tests use them.
const NETWORKS: [Network; 3] = [
    (
        "Net1.inp",
        include_str!("../../../../schemas/route/tests/data/epanet/Net1.inp"),
        &[("10", "13"), ("9", "22")],
    ),
    (
        "Net2.inp",
        include_str!("../../../../schemas/route/tests/data/epanet/Net2.inp"),
        &[("1", "10")],
    ),
    (
        "Net3.inp",
        include_str!("../../../../schemas/route/tests/data/epanet/Net3.inp"),
        &[("163", "166"), ("181", "183"), ("241", "249")],
    ),
];

/// Section headers and keywords of the format, for the dictionary.
const WORDS: &[&str] = &[
    "[JUNCTIONS]\n",
    "[TANKS]\n",
    "[RESERVOIRS]\n",
    "[PIPES]\n",
    "[PUMPS]\n",
    "[VALVES]\n",
    "[STATUS]\n",
    "[COORDINATES]\n",
    "[VERTICES]\n",
    "[OPTIONS]\n",
    "[END]\n",
    " Units LPS\n",
    " Units GPM\n",
    " Closed",
    " Open",
    " CV",
    ";",
    "\t",
];

/// The EPANET import target.
#[derive(Debug, Default)]
pub struct Epanet;

/// The node IDs and the network of an input.
fn split(input: &[u8]) -> (String, String, String) {
    let text = String::from_utf8_lossy(input);
    let (head, body) = text.split_once('\n').unwrap_or((&text, ""));
    let mut ids = head.split_whitespace();
    let from = ids.next().unwrap_or("").to_owned();
    let to = ids.next().unwrap_or("").to_owned();
    (from, to, body.to_owned())
}

impl Target for Epanet {
    fn name(&self) -> &'static str {
        "epanet"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        let mut seeds = Vec::new();
        for (_, text, pairs) in NETWORKS {
            for (a, b) in pairs {
                seeds.push(format!("{a} {b}\n{text}").into_bytes());
            }
        }
        seeds.push(b"1 2\n".to_vec());
        seeds
    }

    fn dictionary(&self) -> Vec<Vec<u8>> {
        WORDS.iter().map(|w| w.as_bytes().to_vec()).collect()
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        if rng.one_in(5) {
            // Other end points: IDs from the first column of the network's lines.
            let text = String::from_utf8_lossy(data).into_owned();
            let ids: Vec<&str> = text
                .lines()
                .skip(1)
                .filter_map(|l| l.split_whitespace().next())
                .filter(|t| !t.starts_with(['[', ';']))
                .collect();
            if ids.is_empty() {
                return false;
            }
            let head = format!("{} {}", rng.pick(&ids), rng.pick(&ids));
            let end = data.iter().position(|&b| b == b'\n').unwrap_or(data.len());
            data.splice(..end, head.into_bytes());
            return true;
        }
        // Numbers swapped for hostile ones, lines dropped, duplicated and moved.
        toml_aware(rng, data, &[], self.max_len());
        true
    }

    fn grow_to(&self) -> usize {
        1 << 20
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        let (from, to, text) = split(input);
        match import_epanet_str(&text, "fuzz.inp", &ImportOptions::new(&from, &to)) {
            Ok(imported) => {
                features.add("ok-segments", imported.map.segments().len().min(64) as u64);
                for w in imported.warnings.iter().take(8) {
                    features.add_text("warning", w);
                }
                let total = imported.map.total_length_m();
                if !(total.is_finite() && total > 0.0 && imported.pipe_length_m.is_finite()) {
                    return Err(format!(
                        "imported a route of {total} m from pipes of {} m",
                        imported.pipe_length_m
                    ));
                }
                if let Err(e) = RouteMap::from_toml_str(&imported.toml, "imported") {
                    return Err(format!("the imported route map is refused: {e}"));
                }
                Ok(())
            }
            Err(e) => {
                let line = e.to_string();
                let shape = line.split_once(": ").map_or(line.as_str(), |(_, r)| r);
                features.add_text("err", shape);
                if line.trim().is_empty() || line.contains('\n') || line.len() > MAX_ERROR_BYTES {
                    return Err(format!(
                        "an import error that is not one line of at most {MAX_ERROR_BYTES} bytes: {}",
                        line.chars().take(200).collect::<String>()
                    ));
                }
                Ok(())
            }
        }
    }

    /// The network's nodes, links and vertices, the path search and the route written:
    /// a small multiple of the text.
    fn alloc_bound(&self, len: usize) -> usize {
        EPANET_ALLOC_BASE + EPANET_ALLOC_PER_BYTE * len
    }
}

/// Constant part of the EPANET import's allocation bound, bytes.
pub const EPANET_ALLOC_BASE: usize = 1 << 20;
/// Bytes allocated at most per byte of `.inp` text.
pub const EPANET_ALLOC_PER_BYTE: usize = 64;
