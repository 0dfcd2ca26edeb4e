//! EPANET import: routes from EPANET's example networks Net1–Net3 (US EPA,
//! public domain, as shipped by the `wntr` package; see tests/data/epanet/README.md) and the
//! refusals a path the robot cannot travel gets.

use std::path::{Path, PathBuf};

use pipebot_route::epanet::{ImportOptions, MAX_INP_BYTES, import_epanet_file, import_epanet_str};
use pipebot_route::{RouteMap, SegmentKind, Side, TeeEntry, TeeExit};

use crate::close;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/epanet")
        .join(name)
}

fn text(name: &str) -> String {
    std::fs::read_to_string(data(name)).expect("test network")
}

fn import(name: &str, a: &str, b: &str) -> pipebot_route::epanet::Imported {
    import_epanet_file(&data(name), &ImportOptions::new(a, b))
        .unwrap_or_else(|e| panic!("{name} {a}->{b}: {e}"))
}

fn error(name: &str, opts: &ImportOptions<'_>) -> String {
    import_epanet_file(&data(name), opts)
        .map(|i| i.toml)
        .expect_err("the import must be refused")
        .to_string()
}

#[test]
fn net3_163_to_166_is_two_14_in_straights_and_a_plan_bend() {
    let i = import("Net3.inp", "163", "166");
    assert_eq!(i.pipes, ["180", "181"]);
    assert_eq!(i.nodes, ["163", "164", "166"]);
    // 150 ft + 490 ft of pipe.
    close(i.pipe_length_m, 640.0 * 0.3048);
    // The text written is what was validated.
    let again = RouteMap::from_toml_str(&i.toml, "again").expect("the written text parses");
    assert_eq!(again, i.map);
    let segs = i.map.segments();
    assert_eq!(segs.len(), 3);
    let SegmentKind::Bend(b) = &segs[1].kind else {
        panic!("a bend at node 164: {:?}", segs[1]);
    };
    // From the coordinates 163 (25.39, 14.98), 164 (25.98, 15.14), 166 (26.48, 15.13) and the
    // elevations 5, 5, -2 ft over 150 and 490 ft of pipe: 16.3° right in plan and 0.82° down.
    let h1 = [0.59f64, 0.16];
    let h2 = [0.50f64, -0.01];
    let n1 = h1[0].hypot(h1[1]);
    let n2 = h2[0].hypot(h2[1]);
    let down = (-7.0f64 / 490.0).asin();
    let d1 = [h1[0] / n1, h1[1] / n1, 0.0];
    let d2 = [h2[0] / n2 * down.cos(), h2[1] / n2 * down.cos(), down.sin()];
    let expected = (d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2])
        .acos()
        .to_degrees();
    assert!(
        (b.angle_deg - expected).abs() < 1e-3,
        "{} {expected}",
        b.angle_deg
    );
    assert!((16.0..17.0).contains(&b.angle_deg));
    // Right (180°) and a little down (−90°): a roll just past 180°, i.e. about −177°.
    let roll = b.turn.roll_deg();
    assert!((-180.0..-170.0).contains(&roll), "roll {roll}");
    assert!((b.radius_m - 1.5 * 14.0 * 0.0254).abs() < 1e-4);
    // The bend's tangent length comes off both straights, so the route is as long as the
    // pipes less what the arc cuts off the corner: 2R tan(θ/2) − Rθ.
    let (r, th) = (b.radius_m, b.angle_deg.to_radians());
    assert!(
        (i.map.total_length_m() - (i.pipe_length_m - 2.0 * r * (th / 2.0).tan() + r * th)).abs()
            < 1e-3
    );
    for s in [&segs[0], &segs[2]] {
        close(s.diameter_m, 14.0 * 0.0254);
        let SegmentKind::Straight(st) = &s.kind else {
            panic!("a straight: {s:?}");
        };
        assert!(st.inclination_deg <= 0.0 && st.inclination_deg > -1.0);
    }
}

#[test]
fn net3_181_to_183_names_the_tee_and_slopes_from_the_elevations() {
    let i = import("Net3.inp", "181", "183");
    assert_eq!(i.pipes, ["195", "197", "199"]);
    let segs = i.map.segments();
    // Node 177 deflects 3.4° in plan: a pipe joint, no fitting; node 179 has three links.
    assert_eq!(
        segs.iter().map(|s| s.kind_name()).collect::<Vec<_>>(),
        ["straight", "straight", "tee", "straight"]
    );
    let SegmentKind::Tee(t) = &segs[2].kind else {
        unreachable!()
    };
    assert_eq!(t.exit, TeeExit::Straight);
    let SegmentKind::Straight(last) = &segs[3].kind else {
        unreachable!()
    };
    // 179 at 8 ft, 183 at 11 ft, 210 ft of pipe.
    assert!((last.inclination_deg - (3.0f64 / 210.0).asin().to_degrees()).abs() < 1e-3);
    // The run's plan deflection at the tee is not in the format: said, not dropped.
    assert!(
        i.warnings.iter().any(|w| w.contains("node 179")),
        "{:?}",
        i.warnings
    );
}

#[test]
fn a_branch_taken_is_left_or_right_from_the_plan() {
    // Net3 241 -> 249: pipe 281 (10 in, 445 ft) to node 247, where the robot leaves the run
    // (281 / 287) into the branch 285 (10 ft) to 249; coming back it enters from that branch
    // and turns into the run.
    let tee = |a: &str, b: &str| {
        import("Net3.inp", a, b)
            .map
            .segments()
            .iter()
            .find_map(|s| match &s.kind {
                SegmentKind::Tee(t) => Some((t.entry, t.exit)),
                _ => None,
            })
            .expect("a tee")
    };
    let (entry, exit) = tee("241", "249");
    assert_eq!(entry, TeeEntry::Run);
    let TeeExit::Branch(side) = exit else {
        panic!("{exit:?}")
    };
    // Turning left one way is turning right the other way.
    let (entry, exit) = tee("249", "241");
    assert_eq!(entry, TeeEntry::Branch);
    let TeeExit::Run(back) = exit else {
        panic!("{exit:?}")
    };
    assert_eq!((side, back), (Side::Left, Side::Right));
    // Straight on both ways through the tee of 237 -> 241.
    assert_eq!(tee("237", "241"), (TeeEntry::Run, TeeExit::Straight));
    assert_eq!(tee("241", "237"), (TeeEntry::Run, TeeExit::Straight));
}

#[test]
fn every_example_network_route_within_the_robot_parses() {
    // Every pair of junctions of Net1-3 the robot can travel between within the format's
    // bounds gives a valid map; none panics, every refusal is one line.
    let mut ok = 0;
    for f in ["Net1.inp", "Net2.inp", "Net3.inp"] {
        let t = text(f);
        let ids: Vec<&str> = t
            .split("[JUNCTIONS]")
            .nth(1)
            .unwrap()
            .split('[')
            .next()
            .unwrap()
            .lines()
            .filter_map(|l| l.split(';').next().unwrap().split_whitespace().next())
            .collect();
        for a in &ids {
            for b in ids.iter().step_by(3) {
                if a == b {
                    continue;
                }
                match import_epanet_str(&t, f, &ImportOptions::new(a, b)) {
                    Ok(i) => {
                        RouteMap::from_toml_str(&i.toml, f).expect("valid");
                        ok += 1;
                    }
                    Err(e) => assert!(!e.message.contains('\n'), "{e}"),
                }
            }
        }
    }
    assert!(ok > 20, "only {ok} routes imported");
}

#[test]
fn net1_a_long_main_is_kilometres_of_straights() {
    let i = import("Net1.inp", "10", "13");
    // 10530 + 5280 + 5280 ft.
    close(i.pipe_length_m, 21_090.0 * 0.3048);
    assert!(i.map.total_length_m() > 6_400.0);
    assert_eq!(i.map.configuration_count(), 2);
}

#[test]
fn a_pipe_too_small_is_named() {
    // Net1 31 -> 32 is pipe 31, 6 in.
    let e = error("Net1.inp", &ImportOptions::new("31", "32"));
    assert!(e.contains("pipe 31 is too small"), "{e}");
    assert!(e.contains("152.4 mm"), "{e}");
}

#[test]
fn a_pipe_too_large_is_named() {
    // Net3 River -> 60 is pipe 60, 24 in: beyond the arms' 20 in.
    let mut opts = ImportOptions::new("River", "60");
    opts.max_diameter_m = 0.508;
    let e = error("Net3.inp", &opts);
    assert!(e.contains("pipe 60 is too large"), "{e}");
}

#[test]
fn a_pump_and_a_closed_pipe_are_named() {
    // Net1: the pump 9 joins reservoir 9 and junction 10.
    let e = error("Net1.inp", &ImportOptions::new("9", "10"));
    assert!(e.contains("pump 9"), "{e}");
    // Net3: pipe 330 (60 -> 601) is closed; 601 -> 61 is open.
    let mut opts = ImportOptions::new("601", "60");
    opts.max_diameter_m = 0.8;
    let e = error("Net3.inp", &opts);
    assert!(e.contains("pipe 330 is closed"), "{e}");
}

const SMALL: &str = "[TITLE]
small test network
[JUNCTIONS]
 A  100
 B  100
 C  101
 D  100
[PIPES]
 P1  A  B  100  12  100  0  Open
 P2  B  C  100  12  100  0  Open
 P3  C  D  100  12  100  0  CV
[VALVES]
 V1  B  D  12  PRV  50  0
[COORDINATES]
 A  0    0
 B  100  0
 C  100  100
 D  0    100
[OPTIONS]
 Units  GPM
[END]
";

#[test]
fn a_valve_and_a_check_valve_are_named() {
    let e = import_epanet_str(SMALL, "small.inp", &ImportOptions::new("B", "D"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("valve V1"), "{e}");
    let e = import_epanet_str(SMALL, "small.inp", &ImportOptions::new("C", "D"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("pipe P3 has a check valve"), "{e}");
}

#[test]
fn a_left_turn_uphill_and_flows_in_si_units() {
    let net = SMALL
        .replace("Units  GPM", "Units  LPS")
        .replace("12  100  0  Open", "300  100  0  Open")
        .replace(" V1  B  D  12  PRV  50  0\n", "");
    let mut opts = ImportOptions::new("A", "C");
    // 70.686 L/s through 300 mm is 1 m/s, from B to C; 35.343 L/s from B to A (against the
    // robot going A to B).
    opts.flows = Some((
        "flows.csv".into(),
        "pipe_id,flow\nP1,-35.343\nP2,70.686\n".into(),
    ));
    let i = import_epanet_str(&net, "small.inp", &opts).expect("imports");
    let segs = i.map.segments();
    let SegmentKind::Bend(b) = &segs[1].kind else {
        panic!("{:?}", segs[1]);
    };
    // East level, then north rising 1 m over 100 m: a left turn tilted slightly up.
    let rise = (1.0f64 / 100.0).asin();
    close(b.angle_deg, 90.0);
    assert!(
        b.turn.roll_deg() > 0.0 && b.turn.roll_deg() < 1.0,
        "{:?}",
        b.turn
    );
    let (SegmentKind::Straight(s0), SegmentKind::Straight(s2)) = (&segs[0].kind, &segs[2].kind)
    else {
        panic!()
    };
    assert!((s0.flow_m_s + 0.5).abs() < 1e-3, "{}", s0.flow_m_s);
    assert!((s2.flow_m_s - 1.0).abs() < 1e-3, "{}", s2.flow_m_s);
    assert!((s2.inclination_deg - rise.to_degrees()).abs() < 1e-3);
    close(segs[0].diameter_m, 0.3);
}

#[test]
fn malformed_lines_are_named_with_file_and_line() {
    let bad = SMALL.replace(" P2  B  C  100  12", " P2  B  C  1x0  12");
    let e = import_epanet_str(&bad, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("small.inp:10: [PIPES]"), "{e}");
    assert!(e.contains("length \"1x0\""), "{e}");
    let bad = SMALL.replace(" P2  B  C  100  12  100  0  Open", " P2  B  C  100");
    let e = import_epanet_str(&bad, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("small.inp:10: [PIPES]: pipe P2: 4 fields"),
        "{e}"
    );
    let bad = SMALL.replace(" P2  B  C ", " P2  B  Q ");
    let e = import_epanet_str(&bad, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("small.inp:10: [PIPES]: pipe P2: unknown node Q"),
        "{e}"
    );
    let bad = SMALL.replace("Units  GPM", "Units  GALLONS");
    let e = import_epanet_str(&bad, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("small.inp:20: [OPTIONS]: unknown Units"),
        "{e}"
    );
    let mut opts = ImportOptions::new("A", "C");
    opts.flows = Some(("flows.csv".into(), "P1,1\nP9,2\n".into()));
    let e = import_epanet_str(SMALL, "small.inp", &opts)
        .unwrap_err()
        .to_string();
    assert_eq!(e, "flows.csv:2: unknown pipe \"P9\"");
    // A token of 10 kB is quoted by its first 40 characters, a control character escaped.
    let bad = SMALL.replace(
        "12  100  0  CV",
        &format!("12  100  0  \u{1b}{}", "x".repeat(10_000)),
    );
    let e = import_epanet_str(&bad, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(e.len() < 200 && e.contains("status \"\\u{1b}xxx"), "{e}");
    let e = import_epanet_str(
        SMALL,
        "small.inp",
        &ImportOptions::new("A", &"y".repeat(10_000)),
    )
    .unwrap_err()
    .to_string();
    assert!(e.len() < 200, "{e}");
    let bad = SMALL.replace(" D  0    100", " D\u{7}  0    100");
    let e = import_epanet_str(&bad, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("holds a control character"), "{e}");
}

#[test]
fn an_unknown_node_is_named() {
    let e = error("Net3.inp", &ImportOptions::new("163", "nowhere"));
    assert!(
        e.contains("--to node \"nowhere\" is not in the network"),
        "{e}"
    );
    let e = error("Net3.inp", &ImportOptions::new("163", "163"));
    assert!(e.contains("the same node"), "{e}");
}

#[test]
fn a_pipe_too_short_for_its_fittings_and_a_route_too_long_are_refused() {
    let net = SMALL.replace(" P2  B  C  100", " P2  B  C  0.5");
    let e = import_epanet_str(&net, "small.inp", &ImportOptions::new("A", "C"))
        .map(|i| i.toml)
        .unwrap_err()
        .to_string();
    assert!(e.contains("pipe P2"), "{e}");
    let net = SMALL
        .replace(" P1  A  B  100", " P1  A  B  20000")
        .replace(" P2  B  C  100", " P2  B  C  20000");
    let e = import_epanet_str(&net, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("12.192 km of pipe; a route is at most 10 km"),
        "{e}"
    );
}

#[test]
fn a_straight_longer_than_10_km_is_split() {
    let net = SMALL.replace(" P1  A  B  100", " P1  A  B  32000");
    let i = import_epanet_str(&net, "small.inp", &ImportOptions::new("A", "B")).expect("imports");
    assert_eq!(
        i.map.segments().len(),
        1 + (32_000.0 * 0.3048 / 10_000.0f64).floor() as usize
    );
    close(i.map.total_length_m(), 32_000.0 * 0.3048);
}

#[test]
fn only_a_regular_file_within_the_limit_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let e = import_epanet_file(dir.path(), &ImportOptions::new("A", "B")).unwrap_err();
    assert!(e.message.contains("not a regular file"), "{e}");
    // A FIFO with no writer: refused from its metadata, never opened (that would block).
    let fifo = dir.path().join("net.inp");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let e = import_epanet_file(&fifo, &ImportOptions::new("A", "B")).unwrap_err();
    assert!(e.message.contains("not a regular file"), "{e}");
    let big = dir.path().join("big.inp");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(MAX_INP_BYTES + 1).unwrap();
    let e = import_epanet_file(&big, &ImportOptions::new("A", "B")).unwrap_err();
    assert!(e.message.contains("too large"), "{e}");
}

#[test]
fn flows_from_an_epanet_hydraulic_run_are_signed_along_the_travel() {
    // Net3 at t = 0 from EPANET 2.2 (tests/data/epanet/Net3-flows-t0.csv, GPM): pipe 285
    // (247 -> 249, 12 in) carries 2.6218 GPM from 247 to 249; pipe 281 (241 -> 247, 10 in)
    // -28.5975 GPM, i.e. from 247 to 241.
    let csv = std::fs::read_to_string(data("Net3-flows-t0.csv")).unwrap();
    let gpm = 3.785_411_784e-3 / 60.0;
    let area = |d_in: f64| std::f64::consts::PI * (d_in * 0.0254).powi(2) / 4.0;
    let v285 = 2.6218 * gpm / area(12.0);
    let v281 = -28.5975 * gpm / area(10.0);
    for (a, b, expected) in [("249", "241", [-v285, -v281]), ("241", "249", [v281, v285])] {
        let mut opts = ImportOptions::new(a, b);
        opts.flows = Some(("Net3-flows-t0.csv".into(), csv.clone()));
        let i = import_epanet_file(&data("Net3.inp"), &opts).expect("imports");
        let flows: Vec<f64> = i
            .map
            .segments()
            .iter()
            .filter_map(|s| match &s.kind {
                SegmentKind::Straight(st) => Some(st.flow_m_s),
                _ => None,
            })
            .collect();
        assert_eq!(flows.len(), 2);
        // The written figure has 4 decimals.
        for (got, want) in flows.iter().zip(expected) {
            assert!(
                (got - want).abs() < 1e-4,
                "{a}->{b}: {flows:?} vs {expected:?}"
            );
        }
        assert!(
            i.warnings.is_empty(),
            "every pipe has a flow: {:?}",
            i.warnings
        );
    }
}

#[test]
fn a_tank_on_the_way_is_named_and_a_tank_may_be_an_end() {
    let net = SMALL
        .replace(" B  100\n", "")
        .replace("[PIPES]", "[TANKS]\n B  100  10  0  20  50  0\n[PIPES]");
    let e = import_epanet_str(&net, "small.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("tank B: the robot cannot pass a tank"), "{e}");
    import_epanet_str(&net, "small.inp", &ImportOptions::new("A", "B")).expect("to the tank");
}

#[test]
fn mutated_networks_are_refused_or_imported_never_a_panic() {
    // Byte edits of Net3 (digits, signs, separators, huge exponents) at seeded places: every
    // outcome is a valid map or a one-line error.
    let base = text("Net3.inp").into_bytes();
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let alphabet = b"0123456789-.e;[] \t\nXE308";
    let (mut imported, mut refused) = (0, 0);
    for _ in 0..300 {
        let mut t = base.clone();
        for _ in 0..1 + next() % 4 {
            let at = (next() as usize) % t.len();
            match next() % 3 {
                0 => t[at] = alphabet[(next() as usize) % alphabet.len()],
                1 => {
                    t.remove(at);
                }
                _ => t.splice(at..at, b"e308".iter().copied()).for_each(drop),
            }
        }
        let t = String::from_utf8_lossy(&t);
        match import_epanet_str(&t, "m.inp", &ImportOptions::new("163", "166")) {
            Ok(i) => {
                RouteMap::from_toml_str(&i.toml, "m").expect("valid");
                imported += 1;
            }
            Err(e) => {
                assert!(!e.message.contains('\n'), "{e}");
                refused += 1;
            }
        }
    }
    assert!(
        imported > 0 && refused > 0,
        "{imported} imported, {refused} refused"
    );
}

#[test]
fn slope_changes_are_vertical_bends() {
    // Level, then up 17.1 ft over 98.4 ft of pipe (the slope is asin(Δz / L) = 10.0°, the plan
    // one straight line), then level: a bend up and a bend down of that angle.
    let i = import("vertical.inp", "A", "D");
    let segs = i.map.segments();
    let rise = (17.1f64 / 98.4).asin().to_degrees();
    let bends: Vec<(f64, f64)> = segs
        .iter()
        .filter_map(|s| match &s.kind {
            SegmentKind::Bend(b) => Some((b.angle_deg, b.turn.roll_deg())),
            _ => None,
        })
        .collect();
    assert_eq!(bends.len(), 2, "{}", i.toml);
    assert!(
        (bends[0].0 - rise).abs() < 1e-3 && bends[0].1 == 90.0,
        "{bends:?}"
    );
    assert!(
        (bends[1].0 - rise).abs() < 1e-3 && bends[1].1 == -90.0,
        "{bends:?}"
    );
    let SegmentKind::Straight(mid) = &segs[2].kind else {
        panic!("{:?}", segs[2])
    };
    assert!((mid.inclination_deg - rise).abs() < 1e-3);
}

#[test]
fn a_node_where_too_many_links_meet_is_refused() {
    // B joins 20 pipes: no fitting.
    let mut net = String::from("[JUNCTIONS]\n A 0\n B 0\n C 0\n");
    for k in 0..18 {
        net.push_str(&format!(" N{k} 0\n"));
    }
    net.push_str("[PIPES]\n P1 A B 100 12 100\n P2 B C 100 12 100\n");
    for k in 0..18 {
        net.push_str(&format!(" Q{k} B N{k} 100 12 100\n"));
    }
    net.push_str("[COORDINATES]\n A 0 0\n B 100 0\n C 200 0\n");
    for k in 0..18 {
        net.push_str(&format!(" N{k} 100 {}\n", k + 1));
    }
    let e = import_epanet_str(&net, "star.inp", &ImportOptions::new("A", "C"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("node B: 20 links meet there"), "{e}");
}
