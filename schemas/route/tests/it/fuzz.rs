//! Never panic: mutated versions of the shipped maps and of hand-written fragments go through
//! the parser, the writer and the geometry helpers.

use pipebot_route::{RANGEFINDER_MAX_RANGE_M, RouteMap};

/// xorshift64*: deterministic, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
    fn f64(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

const SNIPPETS: &[&str] = &[
    "=",
    "[",
    "]",
    "[[segment]]",
    "[end]",
    "\"",
    "#",
    "\n",
    ".",
    ",",
    "{",
    "}",
    "-",
    "0",
    "1e999",
    "nan",
    "-inf",
    "0x7f",
    "é",
    "\u{7}",
    "kind = \"bend\"",
    "kind = \"tee\"",
    "kind = \"straight\"",
    "angle_deg = 180",
    "radius_d = 0.5",
    "radius_m = 1e-300",
    "turn_roll_deg = -360",
    "entry = \"branch\"",
    "exit = \"run-up\"",
    "exit = \"straight\"",
    "length_m = 1e-9",
    "length_m = 1e300",
    "stop_distance_m = 0",
    "dwell_s = 3600",
    "cap_after_m = 1e308",
    "obstacles_at_m = [0, 1e-9, 2]",
    "diameter_in = 9",
    "diameter_m = 0.508",
    "segment = []",
    "measure = \"x\"",
    "branch_diameter_m = 1e-300",
    "9223372036854775808",
    "0b101",
    "true",
    "1979-05-27T07:32:00Z",
    "'''",
    "\"\"\"",
];

fn mutate(rng: &mut Rng, text: &str) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for _ in 0..=rng.below(4) {
        let at = rng.below(chars.len() + 1);
        match rng.below(6) {
            0 => {
                let end = (at + rng.below(12)).min(chars.len());
                chars.drain(at..end);
            }
            1 | 2 => {
                let snippet = SNIPPETS[rng.below(SNIPPETS.len())];
                let insert = if rng.below(2) == 0 {
                    format!("\n{snippet}\n")
                } else {
                    snippet.to_string()
                };
                chars.splice(at..at, insert.chars());
            }
            3 if at < chars.len() => {
                chars[at] = SNIPPETS[rng.below(SNIPPETS.len())]
                    .chars()
                    .next()
                    .unwrap_or('x');
            }
            4 => chars.truncate(at),
            _ => {
                // Duplicate a stretch (repeated tables, keys, segments).
                let end = (at + rng.below(200)).min(chars.len());
                let copy: Vec<char> = chars[at..end].to_vec();
                let to = rng.below(chars.len() + 1);
                chars.splice(to..to, copy);
            }
        }
    }
    chars.into_iter().collect()
}

fn exercise(map: &RouteMap, rng: &mut Rng) {
    let total = map.total_length_m();
    assert!(total.is_finite() && total > 0.0);
    // Round trip holds for every valid map, not only the shipped ones.
    let written = map.to_toml_string();
    let again = RouteMap::from_toml_str(&written, "rewritten")
        .unwrap_or_else(|e| panic!("rewritten map invalid: {e}\n{written}"));
    assert_eq!(map, &again, "{written}");
    let specials = [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        -1e-300,
        0.0,
        total,
        total + 1e-9,
    ];
    for k in 0..40 {
        let s = if k < specials.len() {
            specials[k]
        } else {
            rng.f64() * total * 1.2 - 0.1 * total
        };
        let _ = map.segment_index_at(s);
        let _ = map.configuration_at(s);
        if let Some(n) = map.next_configuration(s) {
            assert!(n.distance_m >= 0.0, "s {s}: {n:?}");
        }
        let _ = (map.inclination_at(s), map.flow_at(s), map.diameter_at(s));
        if let Some(w) = map.wall_ahead(s) {
            assert!(
                (0.0..=RANGEFINDER_MAX_RANGE_M).contains(&w),
                "s {s}: wall {w}"
            );
        }
        let _ = map.wall_ahead_within(s, f64::NAN);
        let _ = map.wall_ahead_within(s, f64::INFINITY);
    }
}

#[test]
fn mutated_maps_never_panic() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/routes");
    let mut seeds: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| std::fs::read_to_string(e.ok()?.path()).ok())
        .collect();
    seeds.sort();
    assert!(!seeds.is_empty());
    seeds.push(String::new());
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let (mut valid, mut invalid) = (0, 0);
    for i in 0..4000 {
        let seed = &seeds[i % seeds.len()];
        let text = mutate(&mut rng, seed);
        let diags = RouteMap::diagnose(&text, "fuzz.toml");
        match RouteMap::from_toml_str(&text, "fuzz.toml") {
            Ok(map) => {
                assert!(diags.is_empty());
                valid += 1;
                exercise(&map, &mut rng);
            }
            Err(e) => {
                invalid += 1;
                let d = e.diagnostic().expect("text errors carry a place");
                assert_eq!(diags.first(), Some(d));
                assert!(d.line >= 1 && d.column >= 1);
                let shown = e.to_string();
                assert!(!shown.contains('\n'), "{shown}");
                assert!(shown.starts_with("fuzz.toml:"), "{shown}");
            }
        }
    }
    // The mutations must exercise both sides.
    assert!(
        valid > 100 && invalid > 100,
        "valid {valid}, invalid {invalid}"
    );
}
