//! Never panic: mutated versions of the shipped maps and of hand-written fragments go through
//! the parser, the writer and the geometry helpers.

use pipebot_route::{
    MAX_BEND_RADIUS_M, MAX_BRANCH_DIAMETER_M, MAX_CAP_AFTER_M, MAX_DIAMETER_M, MAX_DWELL_S,
    MAX_OBSTACLES_PER_STRAIGHT, MAX_ROUTE_LENGTH_M, MAX_STOP_DISTANCE_M, MAX_STRAIGHT_LENGTH_M,
    MIN_BRANCH_DIAMETER_M, MIN_DIAMETER_M, RANGEFINDER_MAX_RANGE_M, RouteMap, SegmentKind,
};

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
    "length_m = 1e308",
    "length_m = 9999",
    "radius_m = 1e308",
    "radius_d = 1e308",
    "radius_m = 1000",
    "stop_distance_m = 1e308",
    "stop_distance_m = 10",
    "branch_diameter_m = 1e308",
    "branch_diameter_m = 3.6",
    "cap_after_m = 100",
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

/// Values a number in a map is swapped for: huge and tiny finite ones, and each bound and
/// just beyond it.
const EXTREMES: &[&str] = &[
    "1e308",
    "-1e308",
    "1.7976931348623157e308",
    "1e-308",
    "5e-324",
    "1e300",
    "1e20",
    "0",
    "-0.0",
    "180",
    "180.0001",
    "1000",
    "1000.001",
    "10000",
    "10000.5",
    "9999",
    "3600",
    "3601",
    "10",
    "10.001",
    "100",
    "100.5",
    "3.6576",
    "3.7",
    "0.0127",
    "0.012",
];

/// Replaces the number after the `n`-th `= ` (counted from a random start) with an extreme.
fn swap_number(rng: &mut Rng, chars: &mut Vec<char>) {
    let text: String = chars.iter().collect();
    let starts: Vec<usize> = text
        .match_indices("= ")
        .map(|(i, _)| i + 2)
        .filter(|&i| {
            text[i..]
                .chars()
                .next()
                .is_some_and(|c| c.is_ascii_digit() || c == '-')
        })
        .collect();
    if starts.is_empty() {
        return;
    }
    let at = starts[rng.below(starts.len())];
    let len = text[at..]
        .find(|c: char| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '+' | '_')))
        .unwrap_or(text.len() - at);
    let value = EXTREMES[rng.below(EXTREMES.len())];
    let out = format!("{}{value}{}", &text[..at], &text[at + len..]);
    *chars = out.chars().collect();
}

fn mutate(rng: &mut Rng, text: &str) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for _ in 0..=rng.below(4) {
        let at = rng.below(chars.len() + 1);
        match rng.below(8) {
            6 | 7 => swap_number(rng, &mut chars),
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

/// What the parser promises of every map it accepts: each value within its documented range,
/// every derived arc length finite and within the route limit, and room to stop before each
/// configuration and B (the check a NaN gap once passed).
fn assert_within_bounds(map: &RouteMap) {
    let total = map.total_length_m();
    assert!(total > 0.0 && total <= MAX_ROUTE_LENGTH_M, "total {total}");
    let mut prev_end = 0.0;
    for (i, seg) in map.segments().iter().enumerate() {
        assert!(
            seg.start_m >= prev_end && seg.end_m >= seg.start_m && seg.end_m <= total,
            "segment {i}: {seg:?}"
        );
        prev_end = seg.end_m;
        assert!((MIN_DIAMETER_M - 1e-9..=MAX_DIAMETER_M + 1e-9).contains(&seg.diameter_m));
        match &seg.kind {
            SegmentKind::Straight(st) => {
                assert!(
                    st.length_m > 0.0 && st.length_m <= MAX_STRAIGHT_LENGTH_M,
                    "{st:?}"
                );
                assert!(st.obstacles_at_m.len() <= MAX_OBSTACLES_PER_STRAIGHT);
            }
            SegmentKind::Bend(b) => {
                assert!(b.radius_m > 0.0 && b.radius_m <= MAX_BEND_RADIUS_M, "{b:?}");
                assert!(b.angle_deg > 0.0 && b.angle_deg <= 180.0, "{b:?}");
            }
            SegmentKind::Tee(t) => assert!(
                (MIN_BRANCH_DIAMETER_M - 1e-9..=MAX_BRANCH_DIAMETER_M + 1e-9)
                    .contains(&t.branch_diameter_m),
                "{t:?}"
            ),
        }
        if let Some(a) = seg.action() {
            assert!(
                (0.0..=MAX_STOP_DISTANCE_M).contains(&a.stop_distance_m),
                "{a:?}"
            );
            assert!((0.0..=MAX_DWELL_S).contains(&a.dwell_s), "{a:?}");
        }
    }
    let mut prev_end = 0.0;
    for c in map.configurations() {
        assert!(c.stop_at_m() >= prev_end - 1e-6, "{c:?}");
        prev_end = c.end_m();
    }
    assert!(map.end_stop_at_m() >= prev_end - 1e-6);
    let end = map.end();
    assert!((0.0..=MAX_STOP_DISTANCE_M).contains(&end.action.stop_distance_m));
    if let Some(cap) = end.cap_after_m {
        assert!((0.0..=MAX_CAP_AFTER_M).contains(&cap), "cap {cap}");
    }
}

fn exercise(map: &RouteMap, rng: &mut Rng) {
    let total = map.total_length_m();
    assert!(total.is_finite() && total > 0.0);
    assert_within_bounds(map);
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
