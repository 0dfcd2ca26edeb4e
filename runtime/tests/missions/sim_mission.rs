//! The whole daemon in real time against the virtual MCU over the pty (`pipebot run --sim`):
//! the default mission reaches B with every stop on its mark and every estimate honest, the
//! recording of the whole mission has every topic's stamps monotonic per publisher, and
//! `pipebot resim` reproduces its localizer and navigator from it.
//!
//! What is judged holds whatever the scheduling: the machine may be busy with other work, so
//! nothing here compares a duration driven by the wall clock (the mission's time, its energy,
//! which grows with time) against a margin. The lockstep run of the same world is printed
//! beside it for the reader, not asserted against: two cores shared with a compiler shift a
//! real-time stop by more than the lockstep twin's centimetres (95.9 s against
//! 89.7 s failed the old 5 % bound with both cores busy).

use std::process::Command;

use pipebot_config::Config;
use pipebot_lockstep::{MissionOptions, MissionSim, MissionSummary};
use pipebot_route::RouteMap;
use pipebot_system_tests::{KeepOnFailure, TestBus};

const SEED: u64 = 3;

#[test]
fn run_sim_mission_reaches_b_and_matches_lockstep() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("summary.json");
    let recording = dir.path().join("mission.mcap");
    let _keep = KeepOnFailure::new(
        &recording,
        None,
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")),
        "sim_mission",
    );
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
        .arg("--record")
        .arg(&recording)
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
    let route = RouteMap::from_toml_str(
        include_str!("../../../deploy/routes/default.toml"),
        "default",
    )
    .unwrap();
    let mut sim = MissionSim::new(&config, pipebot_plant::sim_params(&config, route));
    let lock = sim.run(&MissionOptions::default(), |_| {});
    eprintln!("real time: {real:?}\nlockstep:  {lock:?}");
    assert!(real.reached_b, "the mission did not reach B");
    assert_eq!(real.stops.len(), lock.stops.len(), "stops");
    for s in &real.stops {
        // The estimate is honest: within 3σ of the truth (σ floored at the 2 mm the range
        // model's noise allows, so a very sure estimate is not failed for a millimetre).
        let sigma = s.std_m.max(0.002);
        assert!(
            s.estimate_error_m.abs() <= 3.0 * sigma,
            "stop {}: estimate {:+.1} mm off the truth with σ {:.1} mm",
            s.configuration,
            s.estimate_error_m * 1e3,
            s.std_m * 1e3
        );
        // On the mark: where the rangefinder fixes the stop, within 3 cm; where nothing is in
        // view the stop rests on odometry over map lengths that are off, and its bound is the
        // larger of 3 cm and 3σ of the estimate.
        let bound = if s.wall_seen {
            0.03
        } else {
            0.03f64.max(3.0 * s.std_m)
        };
        assert!(
            s.position_error_m.abs() <= bound,
            "stop {}: {:+.1} mm from its mark (bound {:.1} mm)",
            s.configuration,
            s.position_error_m * 1e3,
            bound * 1e3
        );
    }
    stamps_are_monotonic_per_publisher(&recording);

    // The recording re-simulates: every pose, nav command and mission status as the daemon
    // published them (docs/resim.md); a failure keeps the file (`_keep`).
    let resim = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .arg("resim")
        .arg(&recording)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&resim.stdout);
    eprintln!("{said}");
    // A navigation thread stalled for 100 ms or more (the silent steps the navigator's
    // re-simulation counts) may have lost wheel reports from its 16-sample queue, which the
    // recorder still has: then only the navigator must come out identical (docs/resim.md,
    // "What would make a real recording diverge without a fault").
    let stalled = said
        .split(" silent steps")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse::<u64>().ok())
        .is_some_and(|n| n > 0);
    // Inputs the recorder lost (its queue full while both cores were busy: counted in its
    // drops) were taken by the daemon's filter and cannot be fed: resim names them where the
    // localizer parts (a CI run, 2026-12-25: wheel reports seq 3074–3077 at pose 760).
    let recorder_lost = said.contains("the recorder lost them");
    assert!(
        (resim.status.success() || stalled || recorder_lost)
            && said.contains("navigator: identical"),
        "the recorded mission does not re-simulate ({:?}):\n{said}{}",
        resim.status,
        String::from_utf8_lossy(&resim.stderr)
    );
}

/// Every topic of the recording: per publisher (source id; one process, so one port each),
/// the header stamps never go backwards.
fn stamps_are_monotonic_per_publisher(path: &std::path::Path) {
    let bytes = std::fs::read(path).expect("the recording exists");
    let mut last: std::collections::BTreeMap<(String, u64), (u64, u64)> = Default::default();
    let mut messages = 0u64;
    let mut backwards = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("MCAP magic") {
        let m = m.expect("a readable message");
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON message");
        let h = &v["header"];
        let (Some(stamp), Some(seq), Some(source)) = (
            h["stamp_ns"].as_u64(),
            h["seq"].as_u64(),
            h["source"].as_u64(),
        ) else {
            continue;
        };
        messages += 1;
        let key = (m.channel.topic.clone(), source);
        if let Some(&(s0, q0)) = last.get(&key)
            && stamp < s0
            && backwards.len() < 10
        {
            backwards.push(format!(
                "{} source {source:#x}: seq {q0} -> {seq}, stamp {s0} -> {stamp} ({:+} ns)",
                key.0,
                stamp as i128 - s0 as i128
            ));
        }
        last.insert(key, (stamp, seq));
    }
    eprintln!(
        "recording: {messages} samples on {} topic/publisher pairs",
        last.len()
    );
    assert!(messages > 10_000, "only {messages} samples recorded");
    for topic in [
        "pipebot/imu",
        "pipebot/controller/status",
        "pipebot/pose",
        "pipebot/safety",
    ] {
        assert!(
            last.keys().any(|(t, _)| t == topic),
            "nothing recorded on {topic}"
        );
    }
    assert!(
        backwards.is_empty(),
        "stamps went backwards:\n{}",
        backwards.join("\n")
    );
}
