//! Plan coordinates: `crs`, `start_x`/`start_y` and each segment's `end_x`/`end_y` parse,
//! interpolate by arc length, write back; half-given or missing ones are refused at their
//! line; the EPANET import writes them from the model's `[COORDINATES]`, on the path's plan
//! polyline.

use std::path::Path;

use pipebot_route::epanet::{ImportOptions, import_epanet_file};
use pipebot_route::{ErrorKind, RouteMap};

use crate::{close, line_of};

const PLAN: &str = r#"name = "plan"
diameter_m = 0.3556
crs = "EPSG:27700"
start_x = 100.0
start_y = 200.0

[[segment]]
kind = "straight"
length_m = 4.0
end_x = 104.0
end_y = 200.0

[[segment]]
kind = "bend"
angle_deg = 90
radius_m = 0.5
turn = "left"

[[segment]]
kind = "straight"
length_m = 3.0
end_x = 104.5
end_y = 203.5
"#;

#[test]
fn plan_coordinates_interpolate_by_arc_length_and_write_back() {
    let map = RouteMap::from_toml_str(PLAN, "plan.toml").unwrap();
    assert_eq!(map.crs(), Some("EPSG:27700"));
    let a = map.plan_anchors();
    // A, the first straight's end and B; the bend carries none.
    assert_eq!(a.len(), 3);
    assert_eq!((a[0].0, a[0].1, a[0].2), (0.0, 100.0, 200.0));
    assert_eq!(map.segments()[1].plan_end, None);
    let (x, y) = map.plan_point_at(2.0).unwrap();
    close(x, 102.0);
    close(y, 200.0);
    // Between the first straight's end and B, in proportion of the arc length.
    let total = map.total_length_m();
    let mid = (4.0 + total) / 2.0;
    let (x, y) = map.plan_point_at(mid).unwrap();
    close(x, 104.25);
    close(y, 201.75);
    // Clamped at A and B; nothing for a non-finite arc length.
    assert_eq!(map.plan_point_at(-5.0), Some((100.0, 200.0)));
    assert_eq!(map.plan_point_at(total + 5.0), Some((104.5, 203.5)));
    assert_eq!(map.plan_point_at(f64::NAN), None);
    let again = RouteMap::from_toml_str(&map.to_toml_string(), "again").unwrap();
    assert_eq!(again, map);
    // A map without them has none.
    let plain: String = PLAN
        .lines()
        .filter(|l| !(l.starts_with("end_") || l.starts_with("start_") || l.starts_with("crs")))
        .map(|l| format!("{l}\n"))
        .collect();
    let map = RouteMap::from_toml_str(&plain, "plain.toml").unwrap();
    assert!(map.plan_anchors().is_empty());
    assert_eq!(map.plan_point_at(1.0), None);
    assert_eq!(map.crs(), None);
}

#[track_caller]
fn refused(text: &str, kind: ErrorKind, key: &str, line: usize, says: &str) {
    let e = RouteMap::from_toml_str(text, "plan.toml").expect_err("must be refused");
    let d = e.diagnostic().unwrap();
    assert_eq!((d.kind, d.key.as_str(), d.line), (kind, key, line), "{e}");
    assert!(
        e.to_string().starts_with(&format!("plan.toml:{line}:")),
        "{e}"
    );
    assert!(e.to_string().contains(says), "{e}");
}

#[test]
fn half_given_or_missing_plan_coordinates_are_refused_at_their_line() {
    let t = PLAN.replacen("end_y = 200.0\n", "", 1);
    refused(
        &t,
        ErrorKind::MissingKey,
        "segment[0].end_y",
        line_of(&t, "end_x = 104.0"),
        "`end_x` without `end_y`",
    );
    let t = PLAN.replacen("start_x = 100.0\n", "", 1);
    refused(
        &t,
        ErrorKind::MissingKey,
        "start_x",
        line_of(&t, "start_y"),
        "`start_y` without `start_x`",
    );
    let t = PLAN.replacen("start_x = 100.0\nstart_y = 200.0\n", "", 1);
    refused(
        &t,
        ErrorKind::MissingKey,
        "start_x",
        line_of(&t, "[[segment]]"),
        "plan position of A",
    );
    let t = PLAN.replacen("end_x = 104.5\nend_y = 203.5\n", "", 1);
    refused(
        &t,
        ErrorKind::MissingKey,
        "segment[2].end_x",
        crate::nth_line_of(&t, "[[segment]]", 2),
        "its end is B",
    );
    let t = PLAN.replacen("end_x = 104.0", "end_x = 1e12", 1);
    refused(
        &t,
        ErrorKind::OutOfRange,
        "segment[0].end_x",
        line_of(&t, "end_x = 1e12"),
        "beyond",
    );
    let t = PLAN.replacen("end_y = 200.0", "end_y = \"north\"", 1);
    refused(
        &t,
        ErrorKind::WrongType,
        "segment[0].end_y",
        line_of(&t, "north"),
        "expected a number",
    );
    let t = PLAN.replacen("crs = \"EPSG:27700\"", "crs = \"\"", 1);
    refused(&t, ErrorKind::InvalidValue, "crs", 3, "reference system");
    let t = PLAN.replacen("end_x = 104.0", "end_xx = 104.0", 1);
    refused(
        &t,
        ErrorKind::UnknownKey,
        "segment[0].end_xx",
        line_of(&t, "end_xx"),
        "did you mean `end_x`",
    );
}

/// The path's plan polyline: node and vertex coordinates of Net3 163 → 164 → 166 (no
/// vertices on pipes 180 and 181).
fn net3_node(id: &str) -> (f64, f64) {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/epanet/Net3.inp"),
    )
    .unwrap();
    let coords = text.split("[COORDINATES]").nth(1).unwrap();
    coords
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .find(|f| f.first() == Some(&id))
        .map(|f| (f[1].parse().unwrap(), f[2].parse().unwrap()))
        .unwrap()
}

fn distance_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let t = (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
    (p.0 - a.0 - t * dx).hypot(p.1 - a.1 - t * dy)
}

#[test]
fn the_epanet_import_writes_the_plan_coordinates_on_the_path() {
    let mut opts = ImportOptions::new("163", "166");
    opts.crs = Some("local schematic".into());
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/epanet/Net3.inp");
    let i = import_epanet_file(&path, &opts).unwrap();
    let map = &i.map;
    assert_eq!(map.crs(), Some("local schematic"));
    let a = map.plan_anchors();
    // A and every segment's end.
    assert_eq!(a.len(), map.segments().len() + 1);
    let (n163, n164, n166) = (net3_node("163"), net3_node("164"), net3_node("166"));
    assert_eq!((a[0].1, a[0].2), n163);
    let b = a[a.len() - 1];
    close(b.1, n166.0);
    close(b.2, n166.1);
    close(b.0, map.total_length_m());
    // Every anchor lies on the path's plan polyline, in order along it.
    for &(_, x, y) in a {
        let d =
            distance_to_segment((x, y), n163, n164).min(distance_to_segment((x, y), n164, n166));
        assert!(d < 1e-9, "({x}, {y}) is {d} off the path");
    }
    // The bend's tangent points straddle node 164: the first straight ends before it,
    // the bend ends after it.
    let before = (a[1].1 - n163.0).hypot(a[1].2 - n163.1);
    let node = (n164.0 - n163.0).hypot(n164.1 - n163.1);
    assert!(before < node, "{before} {node}");
    assert!(distance_to_segment((a[2].1, a[2].2), n164, n166) < 1e-9);
    // The text written says so and reads back the same.
    assert!(i.toml.contains("crs = \"local schematic\""), "{}", i.toml);
    assert_eq!(&RouteMap::from_toml_str(&i.toml, "again").unwrap(), map);
}
