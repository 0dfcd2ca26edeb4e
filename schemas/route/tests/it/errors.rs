//! Every validation rule: the expected kind, key path and line (and where useful column and
//! message).

use pipebot_route::{ErrorKind, RouteError, RouteMap};

use crate::{line_of, nth_line_of};

/// A valid map; cases edit one line of it.
const BASE: &str = r#"name = "base"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 2.0
inclination_deg = 1.0
flow_m_s = 0.2

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"
dwell_s = 5

[[segment]]
kind = "straight"
length_m = 2.0

[[segment]]
kind = "tee"
entry = "run"
exit = "branch-right"
dwell_s = 10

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

#[track_caller]
fn err(text: &str) -> RouteError {
    match RouteMap::from_toml_str(text, "test.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e,
    }
}

/// Asserts the error's kind, key and line; returns its message.
#[track_caller]
fn expect(text: &str, kind: ErrorKind, key: &str, line: usize) -> String {
    let e = err(text);
    let d = e
        .diagnostic()
        .unwrap_or_else(|| panic!("no diagnostic: {e}"));
    assert_eq!((d.kind, d.key.as_str(), d.line), (kind, key, line), "{e}");
    assert_eq!(d.origin, "test.toml");
    let shown = e.to_string();
    assert!(!shown.contains('\n'), "multi-line: {shown}");
    assert!(
        shown.starts_with(&format!("test.toml:{line}:{}: ", d.column)),
        "{shown}"
    );
    d.message.clone()
}

#[test]
fn base_is_valid() {
    let map = RouteMap::from_toml_str(BASE, "test.toml").unwrap();
    assert_eq!(map.segments().len(), 5);
    assert_eq!(map.configuration_count(), 2);
}

#[test]
fn display_is_one_line_with_origin_line_column_key() {
    let text = edit("angle_deg = 90", "angle_deg = 200");
    let e = err(&text);
    let line = line_of(&text, "angle_deg = 200");
    assert_eq!(
        e.to_string(),
        format!(
            "test.toml:{line}:13: segment[1].angle_deg: bend angle 200 out of range, expected 0 < angle <= 180"
        )
    );
    assert_eq!(e.line(), Some(line));
    assert_eq!(e.column(), Some(13));
    assert_eq!(e.key(), Some("segment[1].angle_deg"));
}

#[test]
fn syntax_error_has_line_and_column() {
    let text = edit(
        "length_m = 2.0\ninclination_deg",
        "length_m = [2.0\ninclination_deg",
    );
    let e = err(&text);
    assert_eq!(e.kind(), ErrorKind::Syntax);
    assert_eq!(e.key(), Some(""));
    let line = e.line().unwrap();
    assert!(
        line == line_of(&text, "length_m = [2.0") || line == line_of(&text, "inclination_deg"),
        "{e}"
    );
    assert!(e.to_string().contains("TOML syntax error"), "{e}");

    let text = edit("name = \"base\"", "name = \"base");
    assert_eq!(err(&text).line(), Some(1));

    let text = edit("turn = \"left\"", "turn = \"left\"\nturn = \"right\"");
    let e = err(&text);
    assert_eq!(e.kind(), ErrorKind::Syntax);
    assert_eq!(e.line(), Some(line_of(&text, "turn = \"right\"")));
}

#[test]
fn unknown_keys_are_errors() {
    let text = edit(
        "diameter_m = 0.3556",
        "diameter_m = 0.3556\ncolour = \"blue\"",
    );
    let msg = expect(
        &text,
        ErrorKind::UnknownKey,
        "colour",
        line_of(&text, "colour"),
    );
    assert!(msg.contains("expected one of"), "{msg}");

    let text = edit("length_m = 1.0", "lenght_m = 1.0");
    let msg = expect(
        &text,
        ErrorKind::UnknownKey,
        "segment[4].lenght_m",
        line_of(&text, "lenght_m"),
    );
    assert!(msg.contains("did you mean `length_m`?"), "{msg}");

    // A key of another kind says whose it is.
    let text = edit("dwell_s = 5", "dwell_s = 5\nexit = \"straight\"");
    let msg = expect(
        &text,
        ErrorKind::UnknownKey,
        "segment[1].exit",
        line_of(&text, "exit = \"straight\""),
    );
    assert!(msg.contains("key of a tee"), "{msg}");

    let text = edit("cap_after_m = 0.5", "cap_after_m = 0.5\ncap_m = 1");
    expect(
        &text,
        ErrorKind::UnknownKey,
        "end.cap_m",
        line_of(&text, "cap_m = 1"),
    );
}

#[test]
fn wrong_types_are_errors() {
    let text = edit(
        "length_m = 2.0\ninclination",
        "length_m = \"two\"\ninclination",
    );
    let msg = expect(
        &text,
        ErrorKind::WrongType,
        "segment[0].length_m",
        line_of(&text, "\"two\""),
    );
    assert!(
        msg.contains("expected a number") && msg.contains("found a string"),
        "{msg}"
    );

    let text = edit("turn = \"left\"", "turn = 3");
    expect(
        &text,
        ErrorKind::WrongType,
        "segment[1].turn",
        line_of(&text, "turn = 3"),
    );

    let text = edit("name = \"base\"", "name = 7");
    expect(&text, ErrorKind::WrongType, "name", 1);

    let text = edit("[end]\ncap_after_m = 0.5\n", "")
        .replace("name = \"base\"", "name = \"base\"\nend = 3");
    expect(
        &text,
        ErrorKind::WrongType,
        "end",
        line_of(&text, "end = 3"),
    );

    let text = edit("dwell_s = 10", "dwell_s = true");
    expect(
        &text,
        ErrorKind::WrongType,
        "segment[3].dwell_s",
        line_of(&text, "dwell_s = true"),
    );
}

#[test]
fn missing_required_keys_point_at_their_table() {
    let text = edit("angle_deg = 90\n", "");
    let msg = expect(
        &text,
        ErrorKind::MissingKey,
        "segment[1].angle_deg",
        nth_line_of(&text, "[[segment]]", 1),
    );
    assert!(msg.contains("missing key `angle_deg`"), "{msg}");

    let text = edit("exit = \"branch-right\"\n", "");
    expect(
        &text,
        ErrorKind::MissingKey,
        "segment[3].exit",
        nth_line_of(&text, "[[segment]]", 3),
    );

    let text = edit("radius_d = 1.5\n", "");
    expect(
        &text,
        ErrorKind::MissingKey,
        "segment[1].radius_m",
        nth_line_of(&text, "[[segment]]", 1),
    );

    let text = edit("turn = \"left\"\n", "");
    expect(
        &text,
        ErrorKind::MissingKey,
        "segment[1].turn",
        nth_line_of(&text, "[[segment]]", 1),
    );

    let text = edit("length_m = 1.0\n", "");
    expect(
        &text,
        ErrorKind::MissingKey,
        "segment[4].length_m",
        nth_line_of(&text, "[[segment]]", 4),
    );

    let text = edit("kind = \"straight\"\nlength_m = 1.0", "length_m = 1.0");
    expect(
        &text,
        ErrorKind::MissingKey,
        "segment[4].kind",
        nth_line_of(&text, "[[segment]]", 4),
    );

    let text = edit("name = \"base\"\n", "");
    expect(&text, ErrorKind::MissingKey, "name", 1);

    let text = edit("diameter_m = 0.3556\n", "");
    expect(&text, ErrorKind::MissingKey, "diameter_m", 1);
}

#[test]
fn unknown_words_are_errors() {
    let text = edit("kind = \"bend\"", "kind = \"elbow\"");
    let msg = expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[1].kind",
        line_of(&text, "elbow"),
    );
    assert!(msg.contains("straight, bend or tee"), "{msg}");

    let text = edit("turn = \"left\"", "turn = \"sideways\"");
    expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[1].turn",
        line_of(&text, "sideways"),
    );

    let text = edit("exit = \"branch-right\"", "exit = \"back\"");
    expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[3].exit",
        line_of(&text, "\"back\""),
    );

    let text = edit("entry = \"run\"", "entry = \"side\"");
    expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[3].entry",
        line_of(&text, "\"side\""),
    );

    let text = edit("name = \"base\"", "name = \"  \"");
    expect(&text, ErrorKind::InvalidValue, "name", 1);

    let text = edit("name = \"base\"", "version = 2\nname = \"base\"");
    expect(&text, ErrorKind::InvalidValue, "version", 1);

    let text = edit("dwell_s = 10", "measure = \"\"");
    expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[3].measure",
        line_of(&text, "measure = \"\""),
    );
}

#[test]
fn diameters_outside_9_to_20_inches_are_errors() {
    let text = edit("diameter_m = 0.3556", "diameter_m = 0.6");
    let msg = expect(&text, ErrorKind::OutOfRange, "diameter_m", 2);
    assert!(
        msg.contains("0.2286–0.508 m (9–20 in)") && msg.contains("cannot reach"),
        "{msg}"
    );

    let text = edit("diameter_m = 0.3556", "diameter_m = 0.1");
    let msg = expect(&text, ErrorKind::OutOfRange, "diameter_m", 2);
    assert!(msg.contains("9–20 in"), "{msg}");

    let text = edit(
        "kind = \"straight\"\nlength_m = 1.0",
        "kind = \"straight\"\ndiameter_in = 24\nlength_m = 1.0",
    );
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[4].diameter_in",
        line_of(&text, "diameter_in = 24"),
    );

    // The limits themselves are accepted, in either unit.
    for d in [
        "diameter_m = 0.2286",
        "diameter_m = 0.508",
        "diameter_in = 9",
        "diameter_in = 20",
    ] {
        let text = edit("diameter_m = 0.3556", d).replace("radius_d = 1.5", "radius_m = 0.6");
        RouteMap::from_toml_str(&text, "test.toml").unwrap_or_else(|e| panic!("{d}: {e}"));
    }

    let text = edit(
        "diameter_m = 0.3556",
        "diameter_m = 0.3556\ndiameter_in = 14",
    );
    expect(&text, ErrorKind::Conflict, "diameter_in", 3);

    // A branch the robot travels through must fit it too; one it passes need not.
    let text = edit(
        "exit = \"branch-right\"",
        "exit = \"branch-right\"\nbranch_diameter_in = 6",
    );
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[3].branch_diameter_in",
        line_of(&text, "branch_diameter_in"),
    );
    let text = edit(
        "exit = \"branch-right\"",
        "exit = \"straight\"\nbranch_diameter_in = 6",
    );
    RouteMap::from_toml_str(&text, "test.toml").unwrap();
}

#[test]
fn lengths_must_be_positive() {
    for bad in ["length_m = 0", "length_m = -1.5"] {
        let text = edit("length_m = 1.0", bad);
        let msg = expect(
            &text,
            ErrorKind::OutOfRange,
            "segment[4].length_m",
            line_of(&text, bad),
        );
        assert!(msg.contains("expected 0 < length_m <= 10000"), "{msg}");
    }
    let text = edit("length_m = 1.0", "length_m = nan");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[4].length_m",
        line_of(&text, "nan"),
    );
    let text = edit("length_m = 1.0", "length_m = inf");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[4].length_m",
        line_of(&text, "inf"),
    );
    let text = edit("cap_after_m = 0.5", "cap_after_m = -0.5");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "end.cap_after_m",
        line_of(&text, "-0.5"),
    );
    let text = edit("dwell_s = 5", "stop_distance_m = -0.1");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[1].stop_distance_m",
        line_of(&text, "-0.1"),
    );
}

#[test]
fn bend_angle_must_be_in_0_to_180() {
    for bad in [
        "angle_deg = 0",
        "angle_deg = -30",
        "angle_deg = 180.5",
        "angle_deg = 200",
    ] {
        let text = edit("angle_deg = 90", bad);
        let msg = expect(
            &text,
            ErrorKind::OutOfRange,
            "segment[1].angle_deg",
            line_of(&text, bad),
        );
        assert!(
            msg.ends_with("out of range, expected 0 < angle <= 180"),
            "{msg}"
        );
    }
    let text = edit("angle_deg = 90", "angle_deg = 180");
    RouteMap::from_toml_str(&text, "test.toml").unwrap();
}

#[test]
fn bend_radius_below_half_the_diameter_cannot_be_negotiated() {
    let text = edit("radius_d = 1.5", "radius_m = 0.1");
    let msg = expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[1].radius_m",
        line_of(&text, "radius_m = 0.1"),
    );
    assert!(
        msg.contains("cannot be negotiated") && msg.contains("half the pipe diameter"),
        "{msg}"
    );

    let text = edit("radius_d = 1.5", "radius_d = 0.4");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[1].radius_d",
        line_of(&text, "radius_d = 0.4"),
    );

    let text = edit("radius_d = 1.5", "radius_d = 0.5");
    RouteMap::from_toml_str(&text, "test.toml").unwrap();

    let text = edit("radius_d = 1.5", "radius_d = -1");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[1].radius_d",
        line_of(&text, "radius_d = -1"),
    );

    let text = edit("radius_d = 1.5", "radius_d = 1.5\nradius_m = 0.5");
    expect(
        &text,
        ErrorKind::Conflict,
        "segment[1].radius_d",
        line_of(&text, "radius_d = 1.5"),
    );

    let text = edit("turn = \"left\"", "turn = \"left\"\nturn_roll_deg = 30");
    expect(
        &text,
        ErrorKind::Conflict,
        "segment[1].turn_roll_deg",
        line_of(&text, "turn_roll_deg"),
    );

    let text = edit("turn = \"left\"", "turn_roll_deg = 400");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[1].turn_roll_deg",
        line_of(&text, "turn_roll_deg"),
    );
}

#[test]
fn tee_exits_must_suit_the_entry_side() {
    let text = edit(
        "entry = \"run\"\nexit = \"branch-right\"",
        "entry = \"branch\"\nexit = \"straight\"",
    );
    let msg = expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[3].exit",
        line_of(&text, "exit = \"straight\""),
    );
    assert!(
        msg.contains("faces the run's wall") && msg.contains("run-left"),
        "{msg}"
    );

    let text = edit(
        "entry = \"run\"\nexit = \"branch-right\"",
        "entry = \"branch\"\nexit = \"branch-up\"",
    );
    expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[3].exit",
        line_of(&text, "branch-up"),
    );

    let text = edit("exit = \"branch-right\"", "exit = \"run-left\"");
    let msg = expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[3].exit",
        line_of(&text, "run-left"),
    );
    assert!(msg.contains("branch-right"), "{msg}");

    // Entry defaults to the run.
    let text = edit("entry = \"run\"\n", "").replace("branch-right", "run-up");
    expect(
        &text,
        ErrorKind::InvalidValue,
        "segment[3].exit",
        line_of(&text, "run-up"),
    );

    let text = edit(
        "entry = \"run\"\nexit = \"branch-right\"",
        "entry = \"branch\"\nexit = \"run-down\"",
    );
    RouteMap::from_toml_str(&text, "test.toml").unwrap();
}

#[test]
fn dwell_must_be_within_an_hour() {
    for bad in ["dwell_s = -1", "dwell_s = 3601"] {
        let text = edit("dwell_s = 10", bad);
        let msg = expect(
            &text,
            ErrorKind::OutOfRange,
            "segment[3].dwell_s",
            line_of(&text, bad),
        );
        assert!(msg.contains("0 <= dwell_s <= 3600"), "{msg}");
    }
    let text = edit("dwell_s = 10", "dwell_s = 3600");
    RouteMap::from_toml_str(&text, "test.toml").unwrap();
    let text = edit("cap_after_m = 0.5", "dwell_s = -3");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "end.dwell_s",
        line_of(&text, "dwell_s = -3"),
    );
}

#[test]
fn inclination_and_flow_are_bounded() {
    for bad in ["inclination_deg = 91", "inclination_deg = -90.5"] {
        let text = edit("inclination_deg = 1.0", bad);
        expect(
            &text,
            ErrorKind::OutOfRange,
            "segment[0].inclination_deg",
            line_of(&text, bad),
        );
    }
    let text = edit("inclination_deg = 1.0", "inclination_deg = -90");
    RouteMap::from_toml_str(&text, "test.toml").unwrap();
    let text = edit("flow_m_s = 0.2", "flow_m_s = 20");
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[0].flow_m_s",
        line_of(&text, "flow_m_s = 20"),
    );
}

#[test]
fn obstacles_must_lie_in_their_straight() {
    let text = edit(
        "length_m = 1.0",
        "length_m = 1.0\nobstacles_at_m = [0.5, 1.5]",
    );
    expect(
        &text,
        ErrorKind::OutOfRange,
        "segment[4].obstacles_at_m[1]",
        line_of(&text, "obstacles_at_m"),
    );
    let text = edit(
        "length_m = 1.0",
        "length_m = 1.0\nobstacles_at_m = [0.5, \"x\"]",
    );
    expect(
        &text,
        ErrorKind::WrongType,
        "segment[4].obstacles_at_m[1]",
        line_of(&text, "obstacles_at_m"),
    );
    let text = edit("length_m = 1.0", "length_m = 1.0\nobstacles_at_m = 0.5");
    expect(
        &text,
        ErrorKind::WrongType,
        "segment[4].obstacles_at_m",
        line_of(&text, "obstacles_at_m"),
    );
}

#[test]
fn empty_routes_are_errors() {
    let text = "name = \"nothing\"\ndiameter_m = 0.3556\n";
    let msg = expect(text, ErrorKind::EmptyRoute, "segment", 1);
    assert!(msg.contains("empty route"), "{msg}");
    let text = "name = \"nothing\"\ndiameter_m = 0.3556\nsegment = []\n";
    expect(text, ErrorKind::EmptyRoute, "segment", 3);
    let text = "name = \"nothing\"\ndiameter_m = 0.3556\nsegment = 5\n";
    expect(text, ErrorKind::WrongType, "segment", 3);
    let text = "name = \"nothing\"\ndiameter_m = 0.3556\nsegment = [1]\n";
    expect(text, ErrorKind::WrongType, "segment[0]", 3);
}

#[test]
fn configurations_closer_than_the_stop_distance_are_errors() {
    // 0.2 m between the bend and the tee: the robot cannot stop 0.3556 m before the tee.
    let text = edit(
        "kind = \"straight\"\nlength_m = 2.0\n\n[[segment]]\nkind = \"tee\"",
        "kind = \"straight\"\nlength_m = 0.2\n\n[[segment]]\nkind = \"tee\"",
    );
    let msg = expect(
        &text,
        ErrorKind::TooClose,
        "segment[3]",
        nth_line_of(&text, "[[segment]]", 3),
    );
    assert!(
        msg.contains("tee CT2 (segment[3])") && msg.contains("bend CT1 (segment[1])"),
        "{msg}"
    );
    assert!(msg.contains("cannot stop before it"), "{msg}");

    // With a shorter stop distance it fits.
    let text = text.replace("dwell_s = 10", "dwell_s = 10\nstop_distance_m = 0.15");
    RouteMap::from_toml_str(&text, "test.toml").unwrap();

    // Exactly the stop distance is enough.
    let text = edit(
        "kind = \"straight\"\nlength_m = 2.0\n\n[[segment]]\nkind = \"tee\"",
        "kind = \"straight\"\nlength_m = 0.3556\n\n[[segment]]\nkind = \"tee\"",
    );
    RouteMap::from_toml_str(&text, "test.toml").unwrap();

    // Two configurations back to back.
    let text = edit("[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n\n", "");
    let msg = expect(
        &text,
        ErrorKind::TooClose,
        "segment[2]",
        nth_line_of(&text, "[[segment]]", 2),
    );
    assert!(
        msg.contains("segment[1]") && msg.contains("starts 0.000 m"),
        "{msg}"
    );

    // The first configuration too close to A.
    let text = edit("length_m = 2.0\ninclination", "length_m = 0.3\ninclination");
    let msg = expect(
        &text,
        ErrorKind::TooClose,
        "segment[1]",
        nth_line_of(&text, "[[segment]]", 1),
    );
    assert!(msg.contains("after A"), "{msg}");

    // B too close behind the last configuration, with and without an [end] table.
    let text = edit("length_m = 1.0", "length_m = 0.3");
    let msg = expect(&text, ErrorKind::TooClose, "end", line_of(&text, "[end]"));
    assert!(msg.contains("tee CT2 (segment[3])"), "{msg}");
    let text = edit("length_m = 1.0", "length_m = 0.3").replace("[end]\ncap_after_m = 0.5\n", "");
    expect(
        &text,
        ErrorKind::TooClose,
        "end",
        nth_line_of(&text, "[[segment]]", 4),
    );
}

#[test]
fn measure_defaults_to_a_minute_of_dwell() {
    let text = edit("dwell_s = 10", "measure = \"water-quality\"");
    let map = RouteMap::from_toml_str(&text, "test.toml").unwrap();
    let tee = map.configuration(1).unwrap();
    assert_eq!(tee.action().dwell_s, 60.0);
    assert_eq!(tee.action().measure.as_deref(), Some("water-quality"));
    let bend = map.configuration(0).unwrap();
    assert_eq!(bend.action().dwell_s, 5.0);
    assert_eq!(bend.action().measure, None);
    assert!((bend.action().stop_distance_m - 0.3556).abs() < 1e-12);
}

#[test]
fn diagnose_lists_every_problem_in_file_order() {
    let text = edit("angle_deg = 90", "angle_deg = 200")
        .replace("length_m = 1.0", "length_m = -1")
        .replace("inclination_deg = 1.0", "inclination_deg = 100");
    let diags = RouteMap::diagnose(&text, "test.toml");
    let keys: Vec<&str> = diags.iter().map(|d| d.key.as_str()).collect();
    assert_eq!(
        keys,
        [
            "segment[0].inclination_deg",
            "segment[1].angle_deg",
            "segment[4].length_m"
        ]
    );
    assert!(RouteMap::diagnose(BASE, "test.toml").is_empty());
}

#[test]
fn load_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, edit("angle_deg = 90", "angle_deg = 0")).unwrap();
    let e = RouteMap::load(&path).unwrap_err();
    let origin = path.display().to_string();
    assert_eq!(e.origin(), origin);
    assert!(
        e.to_string()
            .starts_with(&format!("{origin}:12:13: segment[1].angle_deg: ")),
        "{e}"
    );

    let e = RouteMap::load(dir.path().join("missing.toml")).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Io);
    assert!(
        e.to_string()
            .contains("missing.toml: cannot read route map"),
        "{e}"
    );
}

#[test]
fn inline_tables_and_roll_angles_are_accepted() {
    let text = r#"name = "inline"
diameter_in = 12
segment = [
  { kind = "straight", length_m = 1.0 },
  { kind = "bend", angle_deg = 45, radius_m = 0.5, turn_roll_deg = 270 },
  { kind = "straight", length_m = 1.0 },
]
"#;
    let map = RouteMap::from_toml_str(text, "inline.toml").unwrap();
    let bend = map.configuration(0).unwrap().bend().unwrap();
    assert_eq!(bend.turn.roll_deg(), -90.0);
    let text = text.replace("angle_deg = 45", "angle_deg = 450");
    expect(&text, ErrorKind::OutOfRange, "segment[1].angle_deg", 5);
}
