//! The JSON Schema of a topic's messages, derived from the message type itself.
//!
//! The schema is generated from serde's JSON of the type's default sample rather than
//! written by hand or derived with another macro crate: it then describes exactly what the
//! recorder writes (the same `serde_json` output `pipebot echo --json` prints), it cannot
//! drift from the layout, and the message crate needs no extra dependency. The default
//! sample tells integers (`0`) from floats (`0.0`) and gives every array its length. Only
//! single `type` keywords are used (no `["number", "null"]` unions), which every JSON-schema
//! consumer, Foxglove included, understands; a non-finite float (a rangefinder's NaN without
//! an echo) is written by serde_json as `null`, which the field descriptions say.

use pipebot_msgs::BusMessage;
use serde_json::{Map, Value, json};

/// The JSON Schema (draft 2020-12) of `T`'s JSON encoding, titled with its type name.
pub fn json_schema<T: BusMessage>() -> Value {
    let sample = serde_json::to_value(T::default()).unwrap_or(Value::Null);
    let mut schema = of_value(&sample);
    if let Value::Object(m) = &mut schema {
        m.insert(
            "$schema".into(),
            json!("https://json-schema.org/draft/2020-12/schema"),
        );
        m.insert("title".into(), json!(T::TYPE_NAME));
        m.insert(
            "description".into(),
            json!(format!(
                "{} as JSON (serde_json); header.stamp_ns is host CLOCK_MONOTONIC ns; \
                 non-finite floats are written as null",
                T::TYPE_NAME
            )),
        );
    }
    schema
}

/// The schema of one value of the default sample.
fn of_value(v: &Value) -> Value {
    match v {
        Value::Null => json!({}),
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(_) => json!({ "type": "integer" }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Array(items) => {
            let item = items.first().map_or_else(|| json!({}), of_value);
            json!({
                "type": "array",
                "items": item,
                "minItems": items.len(),
                "maxItems": items.len(),
            })
        }
        Value::Object(fields) => {
            let mut props = Map::new();
            for (k, v) in fields {
                props.insert(k.clone(), of_value(v));
            }
            let required: Vec<&String> = fields.keys().collect();
            json!({ "type": "object", "properties": props, "required": required })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_msgs::{ImuSample, RangeSample, SafetyState};

    #[test]
    fn imu_schema_describes_its_json() {
        let s = json_schema::<ImuSample>();
        assert_eq!(s["title"], "pipebot.ImuSample.v1");
        assert_eq!(s["type"], "object");
        let h = &s["properties"]["header"];
        assert_eq!(h["properties"]["stamp_ns"]["type"], "integer");
        assert_eq!(h["properties"]["seq"]["type"], "integer");
        let a = &s["properties"]["accel_m_s2"];
        assert_eq!(a["type"], "array");
        assert_eq!(a["items"]["type"], "number");
        assert_eq!(a["maxItems"], 3);
        assert_eq!(s["properties"]["sensor_time"]["type"], "integer");
        assert!(
            s["required"]
                .as_array()
                .unwrap()
                .iter()
                .any(|r| r == "gyro_rad_s")
        );
    }

    #[test]
    fn codes_and_strings_are_strings() {
        let s = json_schema::<RangeSample>();
        assert_eq!(s["properties"]["status"]["type"], "string");
        assert_eq!(s["properties"]["range_m"]["type"], "number");
        let s = json_schema::<SafetyState>();
        assert_eq!(s["properties"]["detail"]["type"], "string");
        assert_eq!(s["properties"]["mode"]["type"], "string");
    }
}
