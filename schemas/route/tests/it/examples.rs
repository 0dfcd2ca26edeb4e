//! Every map shipped in deploy/routes/ loads, validates and survives a round trip.

use std::path::PathBuf;

use pipebot_route::{RouteMap, SegmentKind, TeeExit};

use crate::close;

const ROUTES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/routes");

fn route_files() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(ROUTES)
        .expect("deploy/routes exists")
        .map(|e| e.expect("readable entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

fn load(name: &str) -> RouteMap {
    let path = PathBuf::from(ROUTES).join(name);
    RouteMap::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn every_shipped_route_validates_and_round_trips() {
    let files = route_files();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for expected in ["default.toml", "fig14.toml", "lab-straight.toml"] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} missing: {names:?}"
        );
    }
    for path in &files {
        let text = std::fs::read_to_string(path).unwrap();
        let diags = RouteMap::diagnose(&text, &path.display().to_string());
        assert!(diags.is_empty(), "{}: {diags:#?}", path.display());
        let map = RouteMap::load(path).unwrap_or_else(|e| panic!("{e}"));
        let written = map.to_toml_string();
        let again = RouteMap::from_toml_str(&written, "written").unwrap_or_else(|e| {
            panic!("{}: rewritten map invalid: {e}\n{written}", path.display())
        });
        assert_eq!(map, again, "{}: round trip changed the map", path.display());
        // Writing is stable too.
        assert_eq!(written, again.to_toml_string());
    }
}

#[test]
fn lab_straight_is_the_papers_experiment() {
    let map = load("lab-straight.toml");
    assert_eq!(map.segments().len(), 1);
    assert_eq!(map.configuration_count(), 0);
    close(map.diameter_m(), 14.0 * 0.0254);
    close(map.total_length_m(), 3.048);
    assert_eq!(map.end().cap_after_m, Some(0.0));
    // Stop 14 in before the end cap.
    close(map.end_stop_at_m(), 3.048 - 0.3556);
    // The rangefinder sees the cap from the stop point, 14 in away.
    close(map.wall_ahead(map.end_stop_at_m()).unwrap(), 0.3556);
    // From A the cap is 3.048 m off: within the HC-SR04's 4 m.
    close(map.wall_ahead(0.0).unwrap(), 3.048);
}

#[test]
fn default_route_suits_a_short_sim_mission() {
    let map = load("default.toml");
    // The simulator's default network: 4–6 configurations over 8–15 m.
    assert!(
        (4..=6).contains(&map.configuration_count()),
        "{}",
        map.configuration_count()
    );
    assert!(
        (8.0..=15.0).contains(&map.total_length_m()),
        "{} m",
        map.total_length_m()
    );
    let kinds: Vec<&str> = map.configurations().map(|c| c.kind_name()).collect();
    assert!(kinds.contains(&"bend"), "{kinds:?}");
    let exits: Vec<TeeExit> = map
        .configurations()
        .filter_map(|c| c.tee())
        .map(|t| t.exit)
        .collect();
    assert!(exits.contains(&TeeExit::Straight), "{exits:?}");
    assert!(
        exits.iter().any(|e| matches!(e, TeeExit::Branch(_))),
        "{exits:?}"
    );
    let mut dwell = map.end().action.dwell_s;
    for c in map.configurations() {
        let d = c.action().dwell_s;
        assert!((2.0..=5.0).contains(&d), "{} dwell {d}", c.label());
        dwell += d;
    }
    // At 0.15 m/s the whole mission, dwells included, takes a minute or two.
    let seconds = map.total_length_m() / 0.15 + dwell;
    assert!((60.0..=120.0).contains(&seconds), "{seconds} s");
    for seg in map.segments() {
        close(seg.diameter_m, map.diameter_m());
        if let SegmentKind::Straight(st) = &seg.kind {
            assert!(st.inclination_deg.abs() <= 5.0 && st.flow_m_s.abs() <= 0.5);
        }
    }
}

#[test]
fn fig14_starts_with_a_tee_taken_straight() {
    let map = load("fig14.toml");
    let ct1 = map.configuration(0).unwrap();
    assert_eq!(ct1.label(), "CT1");
    assert_eq!(ct1.tee().map(|t| t.exit), Some(TeeExit::Straight));
    assert!(map.configuration_count() >= 4);
    // Water-quality stops at the junctions: about a minute each.
    let tees: Vec<_> = map.configurations().filter(|c| c.tee().is_some()).collect();
    assert!(tees.len() >= 2);
    assert!(tees.iter().all(|c| c.action().dwell_s == 60.0));
}
