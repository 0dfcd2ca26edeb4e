//! Reading a recorded message back into its Rust type (for `pipebot replay`).
//!
//! serde_json writes a non-finite float as `null` (a rangefinder's `range_m` without an
//! echo is NaN), and refuses `null` for an `f32`. The message is therefore parsed into a
//! `serde_json::Value` and deserialised through [`Lenient`], which reads `null` as NaN where a
//! float is expected and forwards everything else unchanged.

use serde::de::value::{MapDeserializer, SeqDeserializer};
use serde::de::{DeserializeOwned, IntoDeserializer, Visitor};
use serde::forward_to_deserialize_any;
use serde_json::Value;

/// Decodes one recorded JSON message into `T` (`null` floats become NaN).
pub fn decode<T: DeserializeOwned>(data: &[u8]) -> Result<T, serde_json::Error> {
    let value: Value = serde_json::from_slice(data)?;
    T::deserialize(Lenient(&value))
}

/// A `serde_json::Value` deserializer that reads `null` as NaN for floats.
struct Lenient<'a>(&'a Value);

impl<'de> IntoDeserializer<'de, serde_json::Error> for Lenient<'_> {
    type Deserializer = Self;
    fn into_deserializer(self) -> Self {
        self
    }
}

impl<'de> serde::Deserializer<'de> for Lenient<'_> {
    type Error = serde_json::Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_unit(),
            Value::Bool(b) => visitor.visit_bool(*b),
            Value::Number(n) => {
                if let Some(u) = n.as_u64() {
                    visitor.visit_u64(u)
                } else if let Some(i) = n.as_i64() {
                    visitor.visit_i64(i)
                } else {
                    visitor.visit_f64(n.as_f64().unwrap_or(f64::NAN))
                }
            }
            Value::String(s) => visitor.visit_str(s),
            Value::Array(items) => {
                let mut seq = SeqDeserializer::new(items.iter().map(Lenient));
                let v = visitor.visit_seq(&mut seq)?;
                seq.end()?;
                Ok(v)
            }
            Value::Object(fields) => {
                let mut map =
                    MapDeserializer::new(fields.iter().map(|(k, v)| (k.as_str(), Lenient(v))));
                let v = visitor.visit_map(&mut map)?;
                map.end()?;
                Ok(v)
            }
        }
    }

    fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f32(f32::NAN),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f64(f64::NAN),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_none(),
            _ => visitor.visit_some(self),
        }
    }

    forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 char str string bytes byte_buf unit
        unit_struct newtype_struct seq tuple tuple_struct map struct enum identifier ignored_any
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_msgs::{
        FixedStr, MissionState, MissionStatus, RangeSample, RangeStatus, SafetyMode,
        SafetyModeCode, SafetyState,
    };

    #[test]
    fn round_trips_with_nan_codes_and_strings() {
        let mut r = RangeSample {
            range_m: f32::NAN,
            echo_us: 0,
            max_range_m: 4.0,
            status: RangeStatus::NoEcho.into(),
            ..Default::default()
        };
        r.header.stamp_ns = 123_456_789_012;
        r.header.seq = 42;
        r.header.source = 7;
        let json = serde_json::to_vec(&r).unwrap();
        assert!(String::from_utf8_lossy(&json).contains("\"range_m\":null"));
        let back: RangeSample = decode(&json).unwrap();
        assert!(back.range_m.is_nan());
        assert_eq!(back.header, r.header);
        assert_eq!(back.status, r.status);
        assert_eq!(back.max_range_m, 4.0);

        let s = SafetyState {
            mode: SafetyModeCode::from(SafetyMode::SafeStop),
            detail: FixedStr::new("stall: wheel 2 not turning at 1.2 A"),
            speed_m_s: 0.1,
            ..Default::default()
        };
        let back: SafetyState = decode(&serde_json::to_vec(&s).unwrap()).unwrap();
        assert_eq!(back, s);

        // A code this build does not know is written as its number and read back as such.
        let m = MissionStatus {
            state: pipebot_msgs::MissionStateCode(200),
            progress: 0.25,
            ..Default::default()
        };
        let back: MissionStatus = decode(&serde_json::to_vec(&m).unwrap()).unwrap();
        assert_eq!(back.state.0, 200);
        assert_eq!(back.progress, 0.25);
        let ok = MissionStatus {
            state: MissionState::Travelling.into(),
            ..Default::default()
        };
        let back: MissionStatus = decode(&serde_json::to_vec(&ok).unwrap()).unwrap();
        assert_eq!(back.state, ok.state);
    }

    #[test]
    fn bad_names_are_errors() {
        let r = RangeSample::default();
        let text = serde_json::to_string(&r)
            .unwrap()
            .replace("\"Valid\"", "\"Sideways\"");
        let e = decode::<RangeSample>(text.as_bytes()).unwrap_err();
        assert!(e.to_string().contains("Sideways"), "{e}");
    }
}

#[cfg(test)]
mod every_topic {
    use pipebot_msgs::{BusMessage, Topic, topics};
    use serde::de::DeserializeOwned;

    use crate::{TopicVisitor, with_topic};

    /// Serialises a sample with a non-trivial header and reads it back.
    struct RoundTrip;

    impl TopicVisitor for RoundTrip {
        type Output = (String, String);
        fn visit<T: BusMessage + DeserializeOwned>(self, _: Topic<T>) -> Self::Output {
            let mut s = T::default();
            let h = s.header_mut();
            h.stamp_ns = u64::MAX - 7;
            h.seq = 1 << 40;
            h.source = 0x0005_0001;
            let text = serde_json::to_string(&s).unwrap();
            let back: T = super::decode(text.as_bytes()).unwrap();
            (text, serde_json::to_string(&back).unwrap())
        }
    }

    #[test]
    fn every_topic_type_reads_back_what_was_recorded() {
        for t in topics::ALL {
            let (written, read) = with_topic(t.name, RoundTrip).expect("every topic is known");
            assert_eq!(written, read, "{}", t.name);
        }
    }
}
