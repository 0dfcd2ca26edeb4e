//! `pipebot plan` on route maps with huge finite values and on inputs whose plan is not
//! finite: one line on stderr, exit 2, nothing on stdout, never "inf" or "NaN" printed.

use std::path::Path;
use std::process::{Command, Output};

fn plan(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .arg("plan")
        .args(args)
        // No installed config and no stray overrides.
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .output()
        .unwrap()
}

/// Exit 2, nothing on stdout, exactly `line` on stderr.
#[track_caller]
fn assert_refused(out: &Output, line: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(2),
        "stderr {err:?}, stdout {stdout:?}"
    );
    assert!(out.stdout.is_empty(), "{stdout}");
    assert_eq!(err, format!("{line}\n"));
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_owned()
}

#[test]
fn a_straight_of_1e308_m_is_refused_not_planned_as_inf_s() {
    let dir = tempfile::tempdir().unwrap();
    let route = write(
        dir.path(),
        "long.toml",
        "name = \"long\"\ndiameter_m = 0.3556\n[[segment]]\nkind = \"straight\"\nlength_m = 1e308\n",
    );
    let line = format!(
        "pipebot: route map: {route}:5:12: segment[0].length_m: straight length 1e308 m out of \
         range, expected 0 < length_m <= 10000"
    );
    assert_refused(&plan(&[&route]), &line);
    assert_refused(&plan(&[&route, "--json"]), &line);
}

#[test]
fn a_bend_of_radius_1e308_is_refused_at_its_radius() {
    let dir = tempfile::tempdir().unwrap();
    let route = write(
        dir.path(),
        "bend.toml",
        "name = \"bend\"\ndiameter_m = 0.3556\n\
         [[segment]]\nkind = \"straight\"\nlength_m = 2.0\n\
         [[segment]]\nkind = \"bend\"\nangle_deg = 180\nradius_m = 1e308\nturn = \"left\"\n\
         [[segment]]\nkind = \"straight\"\nlength_m = 2.0\n",
    );
    assert_refused(
        &plan(&[&route]),
        &format!(
            "pipebot: route map: {route}:9:12: segment[1].radius_m: bend radius 1e308 m out of \
             range, expected 0 < radius_m <= 1000"
        ),
    );
}

#[test]
fn a_plan_that_draws_nothing_prints_unbounded_never_inf() {
    // Within every bound: a vertical drop with no electronics load draws no current, so one
    // charge would last "inf h" for "inf m" (printed so before). A range with nothing drawn
    // is unbounded, not an error: it is printed as such, and null in JSON.
    let dir = tempfile::tempdir().unwrap();
    let route = write(
        dir.path(),
        "drop.toml",
        "name = \"drop\"\ndiameter_m = 0.3556\n[[segment]]\nkind = \"straight\"\nlength_m = 100\n\
         inclination_deg = -90\n",
    );
    let no_inf = |text: &str| {
        for word in text.split(|c: char| c.is_whitespace() || c == ',') {
            let w = word.to_ascii_lowercase();
            assert!(!(w == "inf" || w == "nan" || w == "-inf"), "{text}");
        }
    };
    let out = plan(&[&route, "--electronics-w", "0"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("one charge: unbounded h, unbounded m of inspection"),
        "{text}"
    );
    no_inf(&text);
    let out = plan(&[&route, "--electronics-w", "0", "--json"]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        json["endurance_s"].is_null() && json["inspection_distance_m"].is_null(),
        "{json}"
    );
    assert!(json["segments"][0]["drag_n"].is_number(), "{json}");
    // With the electronics' draw the same route has a finite range.
    let out = plan(&[&route]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("one charge") && !text.contains("unbounded"),
        "{text}"
    );
    no_inf(&text);
}
