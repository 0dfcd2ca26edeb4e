//! `pipebot soak`: real-time missions side by side, each a `pipebot run --sim` on a bus of
//! its own; the report names every failure, and a failed mission's log and recording are
//! kept. Judged on the missions' own summaries, never on the wall clock (the timeout case
//! only needs a mission that cannot finish in 2 s).

use std::process::Command;

/// One 1.5 m straight to an end cap: a mission of about 15 s.
const NETWORK: &str = r#"
version = 1
name = "one straight"
diameter_in = 14

[[segment]]
kind = "straight"
length_m = 1.5
inclination_deg = 0

[end]
cap_after_m = 0.0
dwell_s = 0
"#;

fn soak(dir: &std::path::Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .current_dir(dir)
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .arg("soak")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn soak_runs_missions_on_their_own_buses_and_keeps_a_failure() {
    let dir = tempfile::tempdir().unwrap();
    let net = dir.path().join("straight.toml");
    std::fs::write(&net, NETWORK).unwrap();
    let net = net.to_str().unwrap();
    let keep = dir.path().join("kept");
    let keep_s = keep.to_str().unwrap();

    let bad = soak(dir.path(), &["--jobs", "0"]);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("--jobs 0 is out of range"), "{err}");

    // Two at once: both reach B, their reports are their own (seeds 5 and 6), nothing kept.
    let out = soak(
        dir.path(),
        &[
            "--missions",
            "2",
            "--seed",
            "5",
            "--jobs",
            "2",
            "--network",
            net,
            "--keep",
            keep_s,
            "--json",
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{:?}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON report");
    assert_eq!(v["missions"], 2);
    assert_eq!(v["reached_b"], 2);
    assert_eq!(v["lost_localisation"], 0);
    let seeds: Vec<u64> = v["outcomes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds, [5, 6]);
    for o in v["outcomes"].as_array().unwrap() {
        assert_eq!(o["exit_code"], 0, "{o}");
        assert!(o["stops"].as_u64().unwrap() >= 1, "{o}");
        // The stop at B sees the end cap.
        let e = o["worst_wall_stop_m"].as_f64().unwrap();
        assert!(e != 0.0 && e.abs() < 0.04, "{o}");
        assert!(o["kept"].is_null(), "{o}");
    }
    assert!(!keep.exists(), "nothing failed, nothing kept");

    // A mission that cannot end within its 2 s: stopped, counted failed, its log kept.
    let out = soak(
        dir.path(),
        &[
            "--missions",
            "1",
            "--seed",
            "7",
            "--timeout",
            "2",
            "--network",
            net,
            "--keep",
            keep_s,
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("reached B: 0 of 1"), "{stdout}");
    assert!(
        stdout.contains("seed 7: stopped after the 2 s timeout"),
        "{stdout}"
    );
    let log = keep.join("seed-7").join("run.log");
    assert!(log.is_file(), "{stdout}");
}
