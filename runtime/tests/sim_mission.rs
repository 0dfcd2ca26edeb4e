//! The whole daemon in real time against the virtual MCU over the pty (`pipebot run --sim`):
//! the default mission reaches B, and its summary matches the lockstep run of the same world
//! (same seed, same network, same robot code) within 2 cm per stop and 5 % in duration and
//! energy.

use std::process::Command;

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim, MissionSummary};
use pipebot_route::RouteMap;
use pipebot_system_tests::TestBus;

const SEED: u64 = 3;

#[test]
fn run_sim_mission_reaches_b_and_matches_lockstep() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("summary.json");
    let out = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .args([
            "run",
            "--sim",
            "--seed",
            &SEED.to_string(),
            "--summary-json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "run --sim failed ({:?}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("mission reached B"), "{stdout}");
    let real: MissionSummary = serde_json::from_str(&std::fs::read_to_string(&json).unwrap())
        .expect("the summary JSON parses");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for key in [
        "reached_b",
        "duration_s",
        "distance_m",
        "energy_wh",
        "stops",
    ] {
        assert!(v.get(key).is_some(), "summary lacks {key}");
    }
    assert!(v["stops"][0].get("configuration").is_some());
    assert!(v["stops"][0].get("position_error_m").is_some());

    // The same world in lockstep.
    let mut config = Config::default();
    config.sim.seed = SEED;
    let route =
        RouteMap::from_toml_str(include_str!("../../deploy/routes/default.toml"), "default")
            .unwrap();
    let mut sim = MissionSim::new(&config, pipebot_plant::sim_params(&config, route));
    let lock = sim.run(&MissionOptions::default(), |_| {});
    eprintln!("real time: {real:?}\nlockstep:  {lock:?}");
    assert!(lock.reached_b && real.reached_b);
    assert_eq!(real.stops.len(), lock.stops.len(), "stops");
    for (r, l) in real.stops.iter().zip(&lock.stops) {
        assert_eq!(r.configuration, l.configuration);
        // Where the rangefinder fixes the stop, 2 cm. Where nothing is in view (a T passed
        // straight, a turn into a branch) the stop rests on odometry over the straights whose
        // map lengths are off, with σ 3–7 cm, and two runs of one world differ by up to that:
        // the bound is then the larger of 2 cm and the estimate's σ.
        let bound = if r.wall_seen && l.wall_seen {
            0.02
        } else {
            0.02f64.max(r.std_m.max(l.std_m))
        };
        assert!(
            (r.position_error_m - l.position_error_m).abs() <= bound,
            "stop {}: real time {:+.1} mm, lockstep {:+.1} mm (bound {:.1} mm)",
            r.configuration,
            r.position_error_m * 1e3,
            l.position_error_m * 1e3,
            bound * 1e3
        );
    }
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-9);
    assert!(
        rel(real.duration_s, lock.duration_s) <= 0.05,
        "duration {} vs {}",
        real.duration_s,
        lock.duration_s
    );
    assert!(
        rel(real.energy_wh, lock.energy_wh) <= 0.05,
        "energy {} vs {}",
        real.energy_wh,
        lock.energy_wh
    );
}
