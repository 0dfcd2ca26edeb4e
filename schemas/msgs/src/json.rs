//! The JSON side of the topics, shared by the recorder and the Foxglove server: the JSON
//! Schema of a topic's messages ([`json_schema`]) and the typed topic for a name
//! ([`with_topic`]).
//!
//! The schema is generated from the message type's layout description ([`crate::layout`]).
//!
//! That description is built by the compiler from the Rust struct (each field's kind comes
//! from its type) and checked by pipebot-msgs' tests against serde's field list, so the
//! schema names every field serde writes, with the kind serde writes it as, and a new field
//! or message cannot be left out. The mapping, from what `serde_json` does with each kind:
//!
//! * every `f32`/`f64` is `"type": ["number", "null"]`: serde_json writes NaN and ±infinity
//!   as `null`, and any float on the bus can be one (NaN by design: a rangefinder's `range_m`
//!   without an echo, a `hold_arc_length_m` that means "where phase 1 began"; or a value not
//!   yet known, or written by another process on the topic). Whether `null` was NaN or which
//!   infinity is not recorded;
//! * integers are `"integer"` within their Rust type's range, never `null`;
//! * an enumeration code is its variant's name, or the bare number for a code this build does
//!   not know (as `pipebot echo --json` prints it);
//! * a fixed string is a string of at most its capacity;
//! * arrays have their exact length; objects list every field as required and no others.

use serde::de::DeserializeOwned;
use serde_json::{Map, Value, json};

use crate::layout::{self, CodeLayout, Kind, Prim, StructLayout};
use crate::{BusMessage, Topic, topics};

/// Something generic over the message type of a topic, called with the typed topic
/// ([`with_topic`]).
pub trait TopicVisitor {
    /// What the visit returns.
    type Output;
    /// Called with the typed topic.
    fn visit<T: BusMessage + DeserializeOwned>(self, topic: Topic<T>) -> Self::Output;
}

/// Calls `v` with the typed topic named `name`; `None` if no pipebot topic has that name.
pub fn with_topic<V: TopicVisitor>(name: &str, v: V) -> Option<V::Output> {
    macro_rules! try_topics {
        ($($t:ident),+) => {
            $(if name == topics::$t.name {
                return Some(v.visit(topics::$t));
            })+
        };
    }
    try_topics!(
        IMU,
        RANGE,
        WHEELS,
        ATTITUDE,
        POSE,
        NAV,
        MOTOR_CMD,
        SAFETY,
        HEARTBEAT,
        LINK,
        CONTROLLER_STATUS,
        MISSION_STATUS,
        MEASURE,
        PROBE_READING,
        PRESSURE,
        PROBE_CMD,
        PROBE_REPLY,
        MEASUREMENT,
        MEASUREMENT_STATUS
    );
    None
}

/// The JSON Schema of the messages of the topic named `name` ([`json_schema`] of its type);
/// `None` if no pipebot topic has that name.
pub fn json_schema_of(name: &str) -> Option<Value> {
    struct SchemaOf;
    impl TopicVisitor for SchemaOf {
        type Output = Value;
        fn visit<T: BusMessage + DeserializeOwned>(self, _topic: Topic<T>) -> Value {
            json_schema::<T>()
        }
    }
    with_topic(name, SchemaOf)
}

/// The JSON Schema (draft 2020-12) of `T`'s JSON encoding, titled with its type name.
pub fn json_schema<T: BusMessage>() -> Value {
    let described = layout::structs()
        .into_iter()
        .find(|s| s.type_name == Some(T::TYPE_NAME));
    let mut schema = match &described {
        Some(s) => of_struct(s),
        // Not reached for a topic (pipebot-msgs' tests describe every topic's payload): a
        // schema that accepts any object rather than one that rejects what is written.
        None => json!({ "type": "object" }),
    };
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
                 a float that is not finite (NaN, ±infinity) is written as null",
                T::TYPE_NAME
            )),
        );
    }
    schema
}

/// The schema of a struct: every field required, no others.
fn of_struct(s: &StructLayout) -> Value {
    let mut props = Map::new();
    for f in &s.fields {
        props.insert(f.name.to_owned(), of_kind(&f.kind));
    }
    let required: Vec<&str> = s.fields.iter().map(|f| f.name).collect();
    json!({
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": false,
    })
}

/// The schema of one field kind, as serde_json writes it.
fn of_kind(kind: &Kind) -> Value {
    match kind {
        Kind::Prim(p) => of_prim(*p),
        Kind::Array(k, n) => json!({
            "type": "array",
            "items": of_kind(k),
            "minItems": n,
            "maxItems": n,
        }),
        // At most N bytes of UTF-8, so at most N characters.
        Kind::Str(n) => json!({ "type": "string", "maxLength": n }),
        Kind::Code(c) => of_code(c),
        Kind::Struct(s) => of_struct(s),
    }
}

/// A scalar: integers within their type's range; floats may be `null` (not finite).
fn of_prim(p: Prim) -> Value {
    let (min, max): (i128, i128) = match p {
        Prim::F32 | Prim::F64 => {
            return json!({
                "type": ["number", "null"],
                "description": format!("{}; null: not finite (NaN or ±infinity)", p.rust_name()),
            });
        }
        Prim::U8 => (0, u8::MAX.into()),
        Prim::U16 => (0, u16::MAX.into()),
        Prim::U32 => (0, u32::MAX.into()),
        Prim::U64 => (0, u64::MAX.into()),
        Prim::I8 => (i8::MIN.into(), i8::MAX.into()),
        Prim::I16 => (i16::MIN.into(), i16::MAX.into()),
        Prim::I32 => (i32::MIN.into(), i32::MAX.into()),
        Prim::I64 => (i64::MIN.into(), i64::MAX.into()),
    };
    json!({ "type": "integer", "minimum": bound(min), "maximum": bound(max) })
}

/// An integer bound as a JSON number (every bound fits an `i64` or a `u64`).
fn bound(v: i128) -> Value {
    match (i64::try_from(v), u64::try_from(v)) {
        (Ok(i), _) => json!(i),
        (_, Ok(u)) => json!(u),
        _ => Value::Null,
    }
}

/// An enumeration code: a known variant's name, or the number of one this build does not know.
/// The `type` is given besides the `anyOf`: viewers that map a schema to field types
/// (Foxglove, Lichtblick) read only `type`, and refuse a whole channel with a property that
/// has none.
fn of_code(c: &CodeLayout) -> Value {
    let names: Vec<&str> = c.variants.iter().map(|(n, _)| *n).collect();
    let known: Vec<u8> = c.variants.iter().map(|(_, v)| *v).collect();
    json!({
        "type": ["string", "integer"],
        "description": format!("{} code: its name, or the number of an unknown code", c.name),
        "anyOf": [
            { "type": "string", "enum": names },
            { "type": "integer", "minimum": 0, "maximum": 255, "not": { "enum": known } },
        ],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Header, ImuSample, NavCommand, Phase, PhaseCode, RangeSample, SafetyState};

    #[test]
    fn imu_schema_describes_its_json() {
        let s = json_schema::<ImuSample>();
        assert_eq!(s["title"], "pipebot.ImuSample.v1");
        assert_eq!(s["type"], "object");
        assert_eq!(s["additionalProperties"], false);
        let h = &s["properties"]["header"];
        assert_eq!(h["properties"]["stamp_ns"]["type"], "integer");
        assert_eq!(h["properties"]["stamp_ns"]["maximum"], u64::MAX);
        assert_eq!(h["properties"]["seq"]["type"], "integer");
        let a = &s["properties"]["accel_m_s2"];
        assert_eq!(a["type"], "array");
        assert_eq!(a["items"]["type"], json!(["number", "null"]));
        assert_eq!(a["maxItems"], 3);
        assert_eq!(s["properties"]["sensor_time"]["type"], "integer");
        assert_eq!(s["properties"]["sensor_time"]["maximum"], u32::MAX);
        let required = s["required"].as_array().unwrap();
        assert!(required.iter().any(|r| r == "gyro_rad_s"));
        assert_eq!(required.len(), s["properties"].as_object().unwrap().len());
    }

    #[test]
    fn codes_and_strings_are_strings_floats_nullable() {
        let s = json_schema::<RangeSample>();
        let status = &s["properties"]["status"]["anyOf"];
        assert_eq!(status[0]["enum"][1], "NoEcho");
        assert_eq!(status[1]["type"], "integer");
        assert_eq!(
            s["properties"]["range_m"]["type"],
            json!(["number", "null"])
        );
        let s = json_schema::<NavCommand>();
        assert_eq!(
            s["properties"]["hold_arc_length_m"]["type"],
            json!(["number", "null"])
        );
        assert_eq!(s["properties"]["config_index"]["type"], "integer");
        let s = json_schema::<SafetyState>();
        assert_eq!(s["properties"]["detail"]["type"], "string");
        assert_eq!(s["properties"]["detail"]["maxLength"], 48);
        assert_eq!(s["properties"]["reason"]["maximum"], u16::MAX);
    }

    /// What serde_json writes for non-finite floats and an unknown code is what the schema
    /// allows there, and the schema names exactly the keys serde writes.
    #[test]
    fn what_serde_writes_matches_the_schema_types() {
        let mut nav = NavCommand::hold_here(7, 0.3556);
        nav.speed_m_s = f64::INFINITY;
        nav.phase = PhaseCode(200);
        let v = serde_json::to_value(nav).unwrap();
        assert_eq!(v["hold_arc_length_m"], Value::Null);
        assert_eq!(v["speed_m_s"], Value::Null);
        assert_eq!(v["phase"], 200);
        assert_eq!(
            serde_json::to_value(PhaseCode::from(Phase::Steer)).unwrap(),
            "Steer"
        );
        let s = json_schema::<NavCommand>();
        let keys = |o: &Value| {
            let mut k: Vec<String> = o.as_object().unwrap().keys().cloned().collect();
            k.sort();
            k
        };
        assert_eq!(keys(&v), keys(&s["properties"]));
        assert_eq!(
            keys(&serde_json::to_value(Header::default()).unwrap()),
            keys(&s["properties"]["header"]["properties"])
        );
        let phase = &s["properties"]["phase"]["anyOf"];
        assert!(
            phase[0]["enum"]
                .as_array()
                .unwrap()
                .contains(&json!("Steer"))
        );
        assert!(
            phase[1]["not"]["enum"]
                .as_array()
                .unwrap()
                .contains(&json!(3))
        );
    }

    /// Every property, however deep, has a `type` that is one JSON type, that type or null
    /// (a float), or a code's string-or-integer: what schema-to-datatype readers handle.
    #[test]
    fn every_property_has_a_type() {
        fn walk(path: &str, s: &Value) {
            let types: Vec<&str> = match &s["type"] {
                Value::String(t) => vec![t.as_str()],
                Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
                other => panic!("{path}: no type ({other})"),
            };
            let simple = ["boolean", "string", "number", "integer", "object", "array"];
            match types.as_slice() {
                [t] | [t, "null"] if simple.contains(t) => {}
                ["string", "integer"] => assert!(s.get("anyOf").is_some(), "{path}"),
                other => panic!("{path}: type {other:?}"),
            }
            if let Some(props) = s["properties"].as_object() {
                for (k, v) in props {
                    walk(&format!("{path}.{k}"), v);
                }
            }
            if let Some(items) = s.get("items") {
                walk(&format!("{path}[]"), items);
            }
        }
        for t in topics::ALL {
            walk(t.name, &json_schema_of(t.name).unwrap());
        }
    }

    #[test]
    fn every_topic_has_a_described_schema() {
        for t in topics::ALL {
            let s = json_schema_of(t.name).expect("a topic");
            assert_eq!(s["title"], t.type_name);
            assert!(s.get("properties").is_some(), "{}: no layout", t.name);
        }
    }
}
