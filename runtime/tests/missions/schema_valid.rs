//! The recordings' JSON schemas say what is written: every message of a recorded
//! simulated mission validates against its channel's schema under a real JSON-Schema
//! validator (the Python `jsonschema` package, through tests/schema_valid.py, reading the
//! file with the `mcap` package), including the fields written as `null` (non-finite floats).
//!
//! The mission is the whole daemon against the virtual MCU (`pipebot run --sim --record`,
//! shared with the live view's test: `schema_mission`) on
//! a short network: a straight, a 90° bend with a dwell, a straight, a dwell at B (about 60 s
//! of mission), so the recording holds start-up, travel, steering, dwells and completion. The
//! water-quality probes are on (`[probes]`): the node reads the emulated EZO circuits and the
//! transducer over the pty, the measurement service measures at both stops and the navigator
//! waits for it, and one `pipebot probe read` during the mission goes through the probe
//! service to the node and back — so every topic carries messages. The recording is then
//! turned into the utility's report (`pipebot report … --csv`), whose measurements are the
//! simulated water's.
//!
//! Needs `python3` (`$PIPEBOT_PYTHON` names another interpreter) with `pip install jsonschema
//! mcap`. Without them the test says SKIPPED, except when `$PIPEBOT_PYTHON` is set (CI sets
//! it and installs both): then it fails.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use pipebot_msgs::topics;
use pipebot_system_tests::KeepOnFailure;
use serde_json::Value;

use super::schema_mission::schema_mission;

/// The simulated network: travel, a steered bend with a dwell, travel, a dwell at B.
pub(crate) const NETWORK: &str = r#"
version = 1
name = "schema check"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 1.2
inclination_deg = 0.0
flow_m_s = -0.2

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"
dwell_s = 2
measure = "water-quality"

[[segment]]
kind = "straight"
length_m = 1.0
inclination_deg = 0.0
flow_m_s = -0.1

[end]
cap_after_m = 0.0
dwell_s = 1
measure = "water-quality"
"#;

/// The probes on, with a settling window short enough for a test (three readings of the
/// circuits, one cycle every 2 s); no calibration record (the measurements say so).
pub(crate) const CONFIG: &str = r#"
[probes]
enabled = true
settle_window_s = 6.0
settle_min_samples = 3
settle_timeout_s = 20.0
calibration_file = "probes.toml"
"#;

/// The recorder's table on the daemon's stdout: topic → messages written to the file (the
/// drops are counted apart).
fn written_per_topic(stdout: &str) -> BTreeMap<String, u64> {
    stdout
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            if f.len() == 5 && f[0].starts_with("pipebot/") {
                Some((f[0].to_owned(), f[1].parse().ok()?))
            } else {
                None
            }
        })
        .collect()
}

/// The validator's report on `file`, or `None` (SKIPPED said) when Python or its packages
/// are missing outside CI.
fn validate(file: &Path) -> Option<Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/schema_valid.py");
    let ci = std::env::var("PIPEBOT_PYTHON").ok();
    let python = ci.clone().unwrap_or_else(|| "python3".into());
    let out = match Command::new(&python).arg(&script).arg(file).output() {
        Ok(o) => o,
        Err(e) => {
            assert!(ci.is_none(), "$PIPEBOT_PYTHON={python} cannot run: {e}");
            eprintln!(
                "SKIPPED: {python} not available ({e}); install python3 and \
                 `pip install jsonschema mcap`"
            );
            return None;
        }
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(3) {
        assert!(
            ci.is_none(),
            "$PIPEBOT_PYTHON={python}: {}; `pip install jsonschema mcap`",
            stderr.trim()
        );
        eprintln!("SKIPPED: {}; `pip install jsonschema mcap`", stderr.trim());
        return None;
    }
    assert!(out.status.success(), "schema_valid.py failed: {stderr}");
    let v: Value = serde_json::from_slice(&out.stdout).expect("the report is JSON");
    Some(v["files"][0].clone())
}

#[test]
fn every_message_of_a_recorded_mission_matches_its_schema() {
    let m = schema_mission();
    let _keep = KeepOnFailure::new(
        &m.recording,
        Some(&m.network),
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        "schema_valid",
    );
    assert!(
        m.status.success() && m.stdout.contains("mission reached B"),
        "run --sim failed ({:?}):\n{}\n{}",
        m.status,
        m.stdout,
        m.stderr
    );
    let written = written_per_topic(&m.stdout);
    let read = &m.probe_read;
    let read_out = String::from_utf8_lossy(&read.stdout);
    assert!(
        read.status.success() && read_out.contains("ph") && read_out.contains("rtd"),
        "pipebot probe read: {:?}\n{read_out}\n{}",
        read.status,
        String::from_utf8_lossy(&read.stderr)
    );
    report_of(&m.recording, &m.dir);

    let Some(report) = validate(&m.recording) else {
        return;
    };
    let channels = report["channels"].as_object().expect("channels");
    // Every topic is a channel, every channel carries messages (every schema is exercised).
    let names: Vec<&str> = channels.keys().map(String::as_str).collect();
    let mut all: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
    all.sort_unstable();
    assert_eq!(names, all, "one channel per topic");
    let mut total = 0;
    // Every channel is judged before the test fails, so a failure lists them all.
    let mut problems = Vec::new();
    for (topic, c) in channels {
        assert_eq!(
            c["schema_ok"], true,
            "{topic}: the schema is not JSON Schema"
        );
        assert_eq!(
            c["schema_name"],
            topics::by_name(topic).unwrap().type_name,
            "{topic}"
        );
        let messages = c["messages"].as_u64().unwrap();
        assert!(messages > 0, "{topic}: no messages recorded");
        // Every message read was validated: as many as the file's own statistics and the
        // recorder's count say it holds.
        assert_eq!(c["summary_count"].as_u64(), Some(messages), "{topic}");
        assert_eq!(written.get(topic).copied(), Some(messages), "{topic}");
        if c["validated"].as_u64() != Some(messages) {
            problems.push(format!(
                "{topic}: {} of {messages} messages rejected by their schema, e.g. {}",
                c["invalid"], c["errors"]
            ));
        }
        // The schema is not vacuous: altered messages are rejected.
        assert!(c["mutants"].as_u64().unwrap() >= 4, "{topic}");
        if c["mutants_rejected"] != c["mutants"] {
            problems.push(format!(
                "{topic}: the schema accepts {} of {} altered messages",
                c["mutants"].as_u64().unwrap() - c["mutants_rejected"].as_u64().unwrap(),
                c["mutants"]
            ));
        }
        // What serde writes for other values (a null float in each float field, an unknown
        // code) is accepted on every channel, whatever this mission happened to write.
        assert!(c["variants"].as_u64().unwrap() >= 1, "{topic}");
        if c["variants_accepted"] != c["variants"] {
            problems.push(format!(
                "{topic}: the schema rejects {} of {} messages with a null float or an \
                 unknown code",
                c["variants"].as_u64().unwrap() - c["variants_accepted"].as_u64().unwrap(),
                c["variants"]
            ));
        }
        total += messages;
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));

    // `pipebot schema --json` gives a consumer the same schemas without a recording.
    let out = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .args(["schema", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: Value = serde_json::from_slice(&out.stdout).expect("schema --json is JSON");
    for (topic, c) in channels {
        assert_eq!(
            printed[topic], c["schema"],
            "{topic}: schema --json differs"
        );
    }
    eprintln!("validated {total} messages on {} channels", channels.len());

    // The mission covered what it is meant to: travel, a dwell, the end at B.
    let states = &channels["pipebot/mission/status"]["strings"]["state"];
    for s in ["Travelling", "Dwelling", "Steering", "Completed"] {
        assert!(
            states.get(s).is_some(),
            "the mission was never {s}: {states}"
        );
    }
    // Null was written and validated: phase 1's "hold where it began" at the start and at
    // every dwell, which a `"type": "number"` schema rejected.
    let nulls = |topic: &str, field: &str| channels[topic]["nulls"][field].as_u64().unwrap_or(0);
    assert!(
        nulls("pipebot/nav", "hold_arc_length_m") > 0,
        "no null hold_arc_length_m: {}",
        channels["pipebot/nav"]["nulls"]
    );
    let all_nulls: u64 = channels
        .values()
        .flat_map(|c| c["nulls"].as_object().unwrap().values())
        .map(|n| n.as_u64().unwrap())
        .sum();
    let where_: BTreeMap<&str, &Value> = channels
        .iter()
        .filter(|(_, c)| !c["nulls"].as_object().unwrap().is_empty())
        .map(|(t, c)| (t.as_str(), &c["nulls"]))
        .collect();
    eprintln!("null values validated: {all_nulls} ({where_:?})");
}

/// The utility's report of the recording: both stops measured, each fitted quantity once per
/// stop with its flags. The emulated probes are new and uncalibrated (the virtual MCU's
/// circuits start away from the water, with a factory offset), so their values are judged
/// against the truth in the lockstep mission (tests/lockstep/tests/measurement.rs), not here;
/// here every one is flagged not calibrated (no record), none both settled and timed out, and
/// the line pressure — which needs no calibration — is the plant's 300 kPa head.
fn report_of(recording: &Path, dir: &Path) {
    let html = dir.join("report.html");
    let csv = dir.join("report.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .arg("report")
        .arg(recording)
        .arg("-o")
        .arg(&html)
        .arg("--csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "pipebot report: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (config, quantity, value, flags) =
        (col("config"), col("quantity"), col("value"), col("flags"));
    let mut seen: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let q = f[quantity];
        let v: f64 = f[value]
            .parse()
            .unwrap_or_else(|_| panic!("no value: {line}"));
        assert!(v.is_finite(), "{line}");
        assert!(
            f[flags].contains("settled") != f[flags].contains("timed out"),
            "settled or timed out, one of them: {line}"
        );
        if q == "pressure" {
            assert!((v - 300.0).abs() < 5.0, "{line}: the line is at 300 kPa");
        } else {
            assert!(f[flags].contains("not calibrated"), "{line}");
        }
        seen.entry(f[config].to_owned())
            .or_default()
            .push(q.to_owned());
    }
    // Two stops (the bend, configuration 0, and B), the six quantities each.
    assert_eq!(seen.len(), 2, "{text}");
    for qs in seen.values_mut() {
        qs.sort();
        assert_eq!(qs, &["do", "ec", "orp", "ph", "pressure", "rtd"], "{text}");
    }
    let page = std::fs::read_to_string(&html).unwrap();
    assert!(
        page.contains("µS/cm") && page.contains("<svg"),
        "the report's page"
    );
}

/// `pipebot schema --json` prints one JSON object naming every topic; a stdout that cannot be
/// written (a full disk: /dev/full) is one line and exit 1, not a panic.
#[test]
fn schema_json_prints_every_topic_and_reports_a_failed_write() {
    let out = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .args(["schema", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    for t in topics::ALL {
        assert_eq!(v[t.name]["title"], t.type_name, "{}", t.name);
    }
    let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
        eprintln!("SKIPPED the full-disk half: no /dev/full");
        return;
    };
    let out = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .args(["schema", "--json"])
        .stdout(full)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("cannot write to standard output"),
        "{stderr}"
    );
}
