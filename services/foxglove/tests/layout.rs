//! deploy/foxglove-layout.json names only what the server serves: every message path is a
//! pipebot topic and a field of its schema, every indicator's value is a name the field can
//! take, every panel placed is configured; and it shows what the operator looks at first.

use std::collections::BTreeSet;
use std::path::Path;

use pipebot_msgs::{json_schema_of, topics};
use serde_json::Value;

fn layout() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/foxglove-layout.json");
    let text = std::fs::read_to_string(&path).unwrap();
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The schema of the field a message path `topic.a.b[1]` names, or why it names none.
fn field_schema(path: &str) -> Result<Value, String> {
    let (topic, fields) = path.split_once('.').unwrap_or((path, ""));
    let mut s = json_schema_of(topic).ok_or_else(|| format!("{topic}: not served"))?;
    for part in fields.split('.').filter(|p| !p.is_empty()) {
        let (name, indexed) = match part.split_once('[') {
            Some((n, _)) => (n, true),
            None => (part, false),
        };
        s = s["properties"][name].clone();
        if s.is_null() {
            return Err(format!("{path}: no field {name}"));
        }
        if indexed {
            s = s["items"].clone();
        }
    }
    Ok(s)
}

/// Every (key, value) pair of the panel configurations that is a message path.
fn message_paths(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, v) in m {
                match (k.as_str(), v) {
                    ("value" | "path" | "topicPath", Value::String(s)) => out.push(s.clone()),
                    _ => message_paths(v, out),
                }
            }
        }
        Value::Array(a) => a.iter().for_each(|v| message_paths(v, out)),
        _ => {}
    }
}

/// The panel ids the mosaic places.
fn placed(v: &Value, out: &mut BTreeSet<String>) {
    match v {
        Value::String(s) => {
            out.insert(s.clone());
        }
        Value::Object(m) => {
            placed(&m["first"], out);
            placed(&m["second"], out);
        }
        _ => panic!("not a layout node: {v}"),
    }
}

#[test]
fn the_layout_names_only_served_topics_and_fields() {
    let l = layout();
    let configs = l["configById"].as_object().expect("configById");
    let mut ids = BTreeSet::new();
    placed(&l["layout"], &mut ids);
    let configured: BTreeSet<String> = configs.keys().cloned().collect();
    assert_eq!(
        ids, configured,
        "every panel placed is configured, and no other"
    );
    let mut paths = Vec::new();
    message_paths(&l["configById"], &mut paths);
    assert!(paths.len() > 20, "{paths:?}");
    let mut problems = Vec::new();
    for p in &paths {
        if let Err(e) = field_schema(p) {
            problems.push(e);
        }
    }
    // Indicator rules compare a code with its names: each must be one the field can take.
    for (id, c) in configs
        .iter()
        .filter(|(id, _)| id.starts_with("Indicator!"))
    {
        let s = field_schema(c["path"].as_str().unwrap()).unwrap();
        let names = s["anyOf"][0]["enum"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        for r in c["rules"].as_array().unwrap() {
            if !names.contains(&r["rawValue"]) {
                problems.push(format!(
                    "{id}: {} is not a value of {}",
                    r["rawValue"], c["path"]
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    // What the operator looks at first, and what the issue lists.
    let shown: BTreeSet<&str> = paths
        .iter()
        .map(|p| p.split_once('.').map_or(p.as_str(), |(t, _)| t))
        .collect();
    for t in [
        topics::SAFETY.name,
        topics::MISSION_STATUS.name,
        topics::ATTITUDE.name,
        topics::WHEELS.name,
        topics::RANGE.name,
        topics::POSE.name,
        topics::MEASURE.name,
        topics::MEASUREMENT.name,
    ] {
        assert!(shown.contains(t), "the layout does not show {t}");
    }
    assert!(configs.contains_key("Indicator!safety") && configs.contains_key("Indicator!mission"));
}

/// The check above can fail: a misspelt field and an unknown topic are caught.
#[test]
fn a_wrong_path_is_caught() {
    assert!(field_schema("pipebot/attitude.phi_rad").is_ok());
    assert!(field_schema("pipebot/wheels.speed_rad_s[2]").is_ok());
    assert!(field_schema("pipebot/attitude.phi").is_err());
    assert!(field_schema("pipebot/attitudes.phi_rad").is_err());
}
