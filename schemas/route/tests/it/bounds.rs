//! Upper bounds of every numeric field and of the route's length: huge finite values (1e308)
//! are refused one error per field, naming the segment, the key and the range, before any
//! derived quantity (arc lengths, the stop gaps) is computed from them.

use pipebot_route::{ErrorKind, RouteMap};

use crate::line_of;

/// A valid map: straight, bend, straight, tee straight on, straight; cases edit one line.
const BASE: &str = r#"name = "bounds"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 2.0

[[segment]]
kind = "bend"
angle_deg = 90
radius_m = 0.6
turn = "left"

[[segment]]
kind = "straight"
length_m = 2.0
obstacles_at_m = [1.0]

[[segment]]
kind = "tee"
exit = "straight"
branch_diameter_m = 0.15

[[segment]]
kind = "straight"
length_m = 1.0

[end]
cap_after_m = 0.5
"#;

fn edit(from: &str, to: &str) -> String {
    assert!(BASE.contains(from), "{from:?} not in BASE");
    BASE.replacen(from, to, 1)
}

/// The single diagnostic of `text`: its kind, key, line and the whole one-line error.
#[track_caller]
fn only_error(text: &str) -> (ErrorKind, String, usize, String) {
    let all = RouteMap::diagnose(text, "bounds.toml");
    assert_eq!(
        all.len(),
        1,
        "expected one problem, got {all:#?}\n{}",
        text.chars().take(600).collect::<String>()
    );
    let e = RouteMap::from_toml_str(text, "bounds.toml").expect_err("accepted");
    let d = e.diagnostic().expect("a place in the file");
    assert_eq!(d, &all[0]);
    (d.kind, d.key.clone(), d.line, e.to_string())
}

#[test]
fn base_is_valid() {
    let map = RouteMap::from_toml_str(BASE, "bounds.toml").unwrap();
    assert_eq!(map.segments().len(), 5);
}

#[test]
fn a_straight_of_1e308_m_is_refused_naming_the_segment_and_the_range() {
    let text = edit("length_m = 2.0", "length_m = 1e308");
    let line = line_of(&text, "1e308");
    let (kind, key, at, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str(), at),
        (ErrorKind::OutOfRange, "segment[0].length_m", line)
    );
    assert_eq!(
        shown,
        format!(
            "bounds.toml:{line}:12: segment[0].length_m: straight length 1e308 m out of range, \
             expected 0 < length_m <= 10000"
        )
    );
}

#[test]
fn the_length_limits_are_inclusive() {
    let one = |len: &str| {
        format!(
            "name = \"one\"\ndiameter_m = 0.3556\n[[segment]]\nkind = \"straight\"\nlength_m = {len}\n"
        )
    };
    let map = RouteMap::from_toml_str(&one("10000"), "bounds.toml").unwrap();
    assert_eq!(map.total_length_m(), 10_000.0);
    let (kind, key, _, _) = only_error(&one("10000.5"));
    assert_eq!(
        (kind, key.as_str()),
        (ErrorKind::OutOfRange, "segment[0].length_m")
    );
    // Each straight within its limit, the route beyond its own: refused at the last segment.
    let (kind, key, _, _) = only_error(&edit("length_m = 1.0", "length_m = 10000"));
    assert_eq!((kind, key.as_str()), (ErrorKind::OutOfRange, "segment[4]"));
}

#[test]
fn a_bend_of_radius_1e308_and_180_degrees_is_refused_at_its_radius() {
    // The issue's case: an infinite arc length, then inf − inf = NaN in the end-gap check,
    // which passed.
    let text =
        edit("angle_deg = 90", "angle_deg = 180").replacen("radius_m = 0.6", "radius_m = 1e308", 1);
    let line = line_of(&text, "1e308");
    let (kind, key, at, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str(), at),
        (ErrorKind::OutOfRange, "segment[1].radius_m", line)
    );
    assert_eq!(
        shown,
        format!(
            "bounds.toml:{line}:12: segment[1].radius_m: bend radius 1e308 m out of range, \
             expected 0 < radius_m <= 1000"
        )
    );
}

#[test]
fn a_bend_radius_in_diameters_is_bounded_in_metres() {
    let text = edit("radius_m = 0.6", "radius_d = 1e308");
    let (kind, key, _, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str()),
        (ErrorKind::OutOfRange, "segment[1].radius_d")
    );
    assert!(
        shown.ends_with(
            "segment[1].radius_d: bend radius 1e308 D (3.556e307 m) out of range, expected \
             radius_d × diameter <= 1000 m (2812.1 D in this 0.3556 m pipe)"
        ),
        "{shown}"
    );
    // 1000 m exactly (a gentle curve of the main laid with deflected joints) is taken.
    let text = edit("radius_m = 0.6", "radius_m = 1000");
    assert!(RouteMap::from_toml_str(&text, "bounds.toml").is_ok());
}

#[test]
fn a_route_longer_than_10_km_is_refused_at_the_segment_that_crosses_it() {
    let text =
        edit("length_m = 2.0", "length_m = 6000").replacen("length_m = 2.0", "length_m = 6000", 1);
    let line = crate::nth_line_of(&text, "[[segment]]", 2);
    let (kind, key, at, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str(), at),
        (ErrorKind::OutOfRange, "segment[2]", line)
    );
    assert_eq!(
        shown,
        format!(
            "bounds.toml:{line}:1: segment[2]: the route reaches 12000.94 m at the end of this \
             segment, more than the 10000 m a route may have"
        )
    );
}

#[test]
fn a_stop_distance_of_1e308_is_out_of_range_not_a_nan_gap() {
    let text = edit(
        "turn = \"left\"",
        "turn = \"left\"\nstop_distance_m = 1e308",
    );
    let line = line_of(&text, "1e308");
    let (kind, key, at, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str(), at),
        (ErrorKind::OutOfRange, "segment[1].stop_distance_m", line)
    );
    assert!(
        shown.ends_with(
            "segment[1].stop_distance_m: stop distance 1e308 m out of range, expected 0 <= \
             stop_distance_m <= 10"
        ),
        "{shown}"
    );
    let text = edit("cap_after_m = 0.5", "stop_distance_m = 1e308");
    let (kind, key, _, _) = only_error(&text);
    assert_eq!(
        (kind, key.as_str()),
        (ErrorKind::OutOfRange, "end.stop_distance_m")
    );
}

#[test]
fn an_end_cap_1e308_m_beyond_b_is_refused() {
    let text = edit("cap_after_m = 0.5", "cap_after_m = 1e308");
    let (kind, key, _, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str()),
        (ErrorKind::OutOfRange, "end.cap_after_m")
    );
    assert!(
        shown.ends_with(
            "end.cap_after_m: end cap distance 1e308 m out of range, expected 0 <= cap_after_m \
             <= 100"
        ),
        "{shown}"
    );
}

#[test]
fn a_branch_the_robot_only_passes_is_bounded_both_ways() {
    // Straight on through the tee: the branch is not traversed, but its width is the tee's
    // length along the path.
    for (value, shown_value) in [("1e308", "1e308"), ("1e-300", "1e-300")] {
        let text = edit(
            "branch_diameter_m = 0.15",
            &format!("branch_diameter_m = {value}"),
        );
        let (kind, key, _, shown) = only_error(&text);
        assert_eq!(
            (kind, key.as_str()),
            (ErrorKind::OutOfRange, "segment[3].branch_diameter_m")
        );
        assert!(
            shown.ends_with(&format!(
                "segment[3].branch_diameter_m: branch diameter {shown_value} m out of range, \
                 expected 0.0127 <= branch_diameter_m <= 3.6576 (0.5–144 in)"
            )),
            "{shown}"
        );
    }
}

#[test]
fn more_than_1000_obstacles_in_one_straight_are_refused() {
    let many: Vec<String> = (0..1001).map(|i| format!("{}", i as f64 * 0.001)).collect();
    let text = edit(
        "obstacles_at_m = [1.0]",
        &format!("obstacles_at_m = [{}]", many.join(", ")),
    );
    let (kind, key, _, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str()),
        (ErrorKind::OutOfRange, "segment[2].obstacles_at_m")
    );
    assert!(
        shown.ends_with(
            "segment[2].obstacles_at_m: 1001 obstacles, at most 1000 are accepted per straight"
        ),
        "{shown}"
    );
    let fits: Vec<String> = (0..1000).map(|i| format!("{}", i as f64 * 0.001)).collect();
    let text = edit(
        "obstacles_at_m = [1.0]",
        &format!("obstacles_at_m = [{}]", fits.join(", ")),
    );
    assert!(RouteMap::from_toml_str(&text, "bounds.toml").is_ok());
}

#[test]
fn every_violation_is_its_own_error_in_file_order() {
    let text = edit("length_m = 2.0", "length_m = 1e308")
        .replacen("radius_m = 0.6", "radius_m = 1e300", 1)
        .replacen("branch_diameter_m = 0.15", "branch_diameter_m = 1e9", 1)
        .replacen("cap_after_m = 0.5", "cap_after_m = 1e200", 1);
    let keys: Vec<String> = RouteMap::diagnose(&text, "bounds.toml")
        .into_iter()
        .map(|d| {
            assert_eq!(d.kind, ErrorKind::OutOfRange, "{d:?}");
            d.key
        })
        .collect();
    assert_eq!(
        keys,
        [
            "segment[0].length_m",
            "segment[1].radius_m",
            "segment[3].branch_diameter_m",
            "end.cap_after_m"
        ]
    );
}

#[test]
fn every_accepted_map_has_finite_arc_lengths_within_the_route_limit() {
    // Just inside every bound at once: the derived quantities stay finite.
    let text = edit("length_m = 2.0", "length_m = 5000")
        .replacen("angle_deg = 90", "angle_deg = 180", 1)
        .replacen("radius_m = 0.6", "radius_m = 1000", 1)
        .replacen("branch_diameter_m = 0.15", "branch_diameter_m = 3.6576", 1)
        .replacen("cap_after_m = 0.5", "cap_after_m = 100", 1);
    let map = RouteMap::from_toml_str(&text, "bounds.toml").unwrap();
    let total = map.total_length_m();
    assert!(total.is_finite() && total <= 10_000.0, "{total}");
    for s in map.segments() {
        assert!(s.start_m.is_finite() && s.end_m.is_finite() && s.end_m >= s.start_m);
    }
    assert!(map.end_cap_at_m().is_some_and(f64::is_finite));
    assert!(map.end_stop_at_m().is_finite());
}

#[test]
fn a_measure_name_longer_than_the_measure_event_carries_is_refused() {
    // pipebot/mission/measure carries 32 bytes of it: a longer name was cut silently.
    let fits = "m".repeat(32);
    let text = edit(
        "turn = \"left\"",
        &format!("turn = \"left\"\nmeasure = \"{fits}\""),
    );
    assert!(RouteMap::from_toml_str(&text, "bounds.toml").is_ok());
    let long = "water-quality-and-turbidity-probe";
    assert_eq!(long.len(), 33);
    let text = edit(
        "turn = \"left\"",
        &format!("turn = \"left\"\nmeasure = \"{long}\""),
    );
    let (kind, key, _, shown) = only_error(&text);
    assert_eq!(
        (kind, key.as_str()),
        (ErrorKind::OutOfRange, "segment[1].measure")
    );
    assert!(
        shown.ends_with(
            "segment[1].measure: measure name is 33 bytes, at most 32 are accepted (what \
             pipebot/mission/measure carries)"
        ),
        "{shown}"
    );
}
