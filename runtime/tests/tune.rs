//! `pipebot tune gains` and `pipebot tune step` from the outside: the built binary, JSON
//! output, and a bad argument refused with exit code 2.

use std::process::{Command, Output};

fn pipebot() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    // No installed config and no stray overrides: the compiled-in defaults.
    cmd.env_remove("PIPEBOT_CONFIG")
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG");
    for (k, _) in std::env::vars_os() {
        if k.to_string_lossy().starts_with("PIPEBOT__") {
            cmd.env_remove(k);
        }
    }
    cmd
}

fn json(args: &[&str]) -> serde_json::Value {
    let out = pipebot().args(args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{args:?} failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout.lines().count(), 1, "one JSON object: {stdout}");
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

fn assert_usage_error(out: &Output, expected: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(out.stdout.is_empty());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(expected), "expected {expected:?} in {err:?}");
}

#[test]
fn tune_gains_prints_the_discrete_gain_in_use() {
    let v = json(&["tune", "gains", "--json"]);
    let k = v["K_discrete"].as_array().expect("K_discrete");
    assert_eq!(k.len(), 3, "rows = wheels 1-3");
    let k: Vec<Vec<f64>> = k
        .iter()
        .map(|row| {
            let row = row.as_array().expect("a row");
            assert_eq!(row.len(), 4, "columns = φ, φ̇, ψ, ψ̇");
            row.iter().map(|x| x.as_f64().expect("a number")).collect()
        })
        .collect();
    assert!(k.iter().flatten().all(|x| x.is_finite()), "{k:?}");
    // B's columns 2 and 3 have opposite signs in the φ̈ row: so do the wheels' φ gains.
    assert!(
        k[1][0] != 0.0 && k[1][0].signum() == -k[2][0].signum(),
        "φ column {:?}",
        [k[0][0], k[1][0], k[2][0]]
    );
    assert!((v["diameter_m"].as_f64().unwrap() - 0.3556).abs() < 1e-9);
    assert!((v["dt"].as_f64().unwrap() - 0.005).abs() < 1e-12);
    for pid in ["speed_pid", "hold_pid"] {
        for key in ["kp", "ki", "kd", "derivative_tau_s"] {
            assert!(v[pid][key].is_number(), "{pid}.{key}: {v}");
        }
    }
    for key in ["max_accel_m_s2", "torque_limit_nm"] {
        assert!(v[key].is_number(), "{key}: {v}");
    }
    assert_eq!(v["steering"]["rule"], "exact");
    for key in ["gain_nm_s", "tolerance_deg", "no_progress_s"] {
        assert!(v["steering"][key].is_number(), "steering.{key}: {v}");
    }

    let out = pipebot().args(["tune", "gains"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("wheel 3") && text.contains("speed PID"),
        "{text}"
    );
}

#[test]
fn tune_step_stabilise_settles_within_a_second() {
    let v = json(&["tune", "step", "--json"]);
    for key in ["settle_phi_s", "settle_psi_s"] {
        let t = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} is not a number: {v}"));
        assert!((0.0..1.0).contains(&t), "{key} = {t}: {v}");
    }
    assert_eq!(v["phase"], "stabilise");
    assert!(v["settle_speed_s"].is_null(), "{v}");
    let peak = v["peak_diff_torque_nm"].as_f64().unwrap();
    assert!(peak > 0.0 && peak <= 0.44 + 1e-6, "{v}");
}

#[test]
fn tune_step_track_reaches_the_speed() {
    let v = json(&[
        "tune", "step", "--phase", "track", "--speed", "0.3", "--json",
    ]);
    let t = v["settle_speed_s"]
        .as_f64()
        .unwrap_or_else(|| panic!("settle_speed_s is not a number: {v}"));
    assert!(t < 4.0, "settle_speed_s = {t}: {v}");
    assert!((v["speed_m_s"].as_f64().unwrap() - 0.3).abs() < 1e-12);
    assert!(v["speed_error_pct"].as_f64().unwrap().abs() < 2.0, "{v}");
}

#[test]
fn tune_step_refuses_bad_arguments() {
    let out = pipebot()
        .args(["tune", "step", "--diameter", "2"])
        .output()
        .unwrap();
    assert_usage_error(&out, "--diameter");
    let out = pipebot()
        .args(["tune", "step", "--duration", "-1"])
        .output()
        .unwrap();
    assert_usage_error(&out, "--duration");
    let out = pipebot()
        .args(["tune", "step", "--phase", "steer"])
        .output()
        .unwrap();
    assert_usage_error(&out, "--phase");
    let out = pipebot()
        .args(["tune", "gains", "--diameter", "2"])
        .output()
        .unwrap();
    assert_usage_error(&out, "--diameter");
}
