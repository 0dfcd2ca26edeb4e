//! Routes imported from EPANET's example networks run to B in lockstep: the
//! controller, localizer and navigator against the physical plant on the imported network,
//! with the map's straights off by up to ±5 % as in `tests/mission.rs`.

use std::path::{Path, PathBuf};

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim, MissionSummary};
use pipebot_plant::{MapPerturbation, sim_params};
use pipebot_route::RouteMap;
use pipebot_route::epanet::{ImportOptions, import_epanet_file};

fn net(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../schemas/route/tests/data/epanet")
        .join(name)
}

/// The route `a` → `b` of `file` as `pipebot route import-epanet` writes it for the default
/// robot (its diameter range and smallest bend radius).
fn imported(file: &str, a: &str, b: &str, config: &Config) -> RouteMap {
    let robot = &config.robot;
    let min_radius = |d: f64| pipebot_navigator::min_bend_radius_m(robot, d);
    let mut opts = ImportOptions::new(a, b);
    opts.min_diameter_m = robot.min_pipe_diameter_m;
    opts.max_diameter_m = robot.max_pipe_diameter_m;
    opts.min_bend_radius_m = Some(&min_radius);
    // B closed by a cap the rangefinder sees, as on the project's own networks: the simulated
    // world ends 0.5 m past an open B, so a blind stop after a long straight (σ metres) would
    // run into the end of the world rather than into more pipe.
    opts.end_cap_m = Some(0.0);
    let i = import_epanet_file(&net(file), &opts).unwrap_or_else(|e| panic!("{e}"));
    pipebot_navigator::check_route(robot, &i.map).expect("the navigator accepts the route");
    // What the file on disk would hold reads back to the same map.
    assert_eq!(
        RouteMap::from_toml_str(&i.toml, "imported").expect("parses"),
        i.map
    );
    i.map
}

fn mission(file: &str, a: &str, b: &str, seed: u64, speed: f64, max_s: f64) -> MissionSummary {
    let mut config = Config::default();
    config.sim.seed = seed;
    config.mission.speed_m_s = speed;
    config.localizer.seed = seed;
    let route = imported(file, a, b, &config);
    let mut params = sim_params(&config, route);
    params.perturbation = Some(MapPerturbation {
        length_sigma_fraction: 0.025,
        max_sigmas: 2.0,
        ..MapPerturbation::new(seed)
    });
    let mut sim = MissionSim::new(&config, params);
    sim.run(
        &MissionOptions {
            max_s,
            max_dwell_s: 1.0,
            ..MissionOptions::default()
        },
        |_| {},
    )
}

fn report(what: &str, m: &MissionSummary) {
    eprintln!(
        "{what}: reached B {}, {:.0} s, {:.1} m, {} stops, outside 3σ {} of {}: {}",
        m.reached_b,
        m.duration_s,
        m.distance_m,
        m.stops.len(),
        m.outside_3sigma.0,
        m.outside_3sigma.1,
        m.final_state
    );
    for s in &m.stops {
        eprintln!(
            "  {} {:+.1} mm (σ {:.1} mm, wall {})",
            s.configuration,
            s.position_error_m * 1e3,
            s.std_m * 1e3,
            s.wall_seen
        );
    }
}

/// Net3, node 163 to 166: 150 ft and 490 ft of 14-in main, a 16° bend to the right and
/// slightly down at node 164 (195 m): reaches B, stopping at the bend within the tolerance of
/// `tests/mission.rs` (wall in view) or within 3σ.
#[test]
fn net3_163_to_166_reaches_b() {
    check("Net3.inp", "163", "166", &[1, 2, 3]);
}

/// The project's `vertical.inp`: 10 m level, 30 m at +10°, 10 m level, the slope changes
/// imported as a bend up and a bend down (50 m): reaches B, the bends' stops within 3σ.
#[test]
fn vertical_bends_from_the_elevations_reach_b() {
    check("vertical.inp", "A", "D", &[1, 2]);
}

/// Longer imported routes (140-350 m, 8-21 simulated minutes each, about 1 min of test time
/// in all): Net3 249 -> 241 (entering a tee from its branch), Net3 207 -> 208 (a bend after
/// 90 m), Net2 15 -> 25 (two bends, 350 m). Run with
/// `cargo test -p pipebot-lockstep --test epanet -- --ignored --nocapture`.
#[test]
#[ignore = "about a minute: cargo test -p pipebot-lockstep --test epanet -- --ignored"]
fn longer_imported_routes_reach_b() {
    let mut failed = Vec::new();
    for (f, a, b) in [
        ("Net3.inp", "249", "241"),
        ("Net3.inp", "207", "208"),
        ("Net2.inp", "15", "25"),
    ] {
        if std::panic::catch_unwind(|| check(f, a, b, &[1])).is_err() {
            failed.push(format!("{f} {a}->{b}"));
        }
    }
    assert!(failed.is_empty(), "did not reach B: {failed:?}");
}

/// Net3 241 -> 249: 445 ft of 10-in pipe to a tee at node 247 whose branch the robot takes,
/// then 10 ft. Fails today ("safe stop at 135.64 m: attitude φ -0° ψ 37°", no stop at the
/// tee, which is at 135.5 m): a long first straight ending in a tee whose branch is taken, the
/// invisible first fitting (docs/campaigns.md). Kept so that its fix shows here.
#[test]
#[ignore = "fails until the invisible first fitting is steered"]
fn net3_241_to_249_a_branch_as_first_fitting_reaches_b() {
    check("Net3.inp", "241", "249", &[1]);
}

fn check(file: &str, a: &str, b: &str, seeds: &[u64]) {
    for &seed in seeds {
        let m = mission(file, a, b, seed, 0.3, 60_000.0);
        report(&format!("{file} {a}->{b} seed {seed}"), &m);
        assert!(
            m.reached_b,
            "{file} {a}->{b} seed {seed}: {}",
            m.final_state
        );
        for s in &m.stops {
            if s.wall_seen {
                assert!(
                    s.position_error_m.abs() <= 0.04,
                    "{}: {:+.1} mm",
                    s.configuration,
                    s.position_error_m * 1e3
                );
            } else {
                assert!(
                    s.position_error_m.abs() <= 3.0 * s.std_m,
                    "{}: {:+.1} mm, σ {:.1} mm",
                    s.configuration,
                    s.position_error_m * 1e3,
                    s.std_m * 1e3
                );
            }
        }
    }
}

/// Any imported route to B in lockstep: `EPANET_INP=net.inp EPANET_FROM=A EPANET_TO=B cargo
/// test -p pipebot-lockstep --test epanet -- --ignored --nocapture any_imported_route`
/// (optional `EPANET_SEEDS=1,2,3`).
#[test]
#[ignore = "needs EPANET_INP, EPANET_FROM and EPANET_TO"]
fn any_imported_route_reaches_b() {
    let var = |k: &str| std::env::var(k).unwrap_or_else(|_| panic!("set {k}"));
    let inp = var("EPANET_INP");
    let seeds: Vec<u64> = std::env::var("EPANET_SEEDS")
        .unwrap_or_else(|_| "1".into())
        .split(',')
        .map(|s| {
            s.trim()
                .parse()
                .expect("EPANET_SEEDS: comma-separated integers")
        })
        .collect();
    let inp = std::fs::canonicalize(&inp).unwrap_or_else(|e| panic!("{inp}: {e}"));
    check(
        inp.to_str().expect("a UTF-8 path"),
        &var("EPANET_FROM"),
        &var("EPANET_TO"),
        &seeds,
    );
}
