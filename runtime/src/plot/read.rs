//! Reading a recording: MCAP records → the time series the panels draw.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use pipebot_msgs::topics;
use serde_json::Value;

use super::PlotError;

/// One plotted quantity: where it comes from and how it is read from a message's JSON.
#[derive(Debug, Clone, Copy)]
pub struct SeriesSpec {
    /// Id used by the panels.
    pub id: &'static str,
    /// Topic (MCAP channel) it is read from.
    pub topic: &'static str,
    /// Legend label.
    pub label: &'static str,
    /// The field it is read from (JSON pointer, for the warning about missing fields).
    pub field: &'static str,
    /// The value in the panel's unit: `None` when the message lacks the field, NaN for "no
    /// valid value in this sample" (a gap in the line).
    pub extract: fn(&Value) -> Option<f64>,
}

fn num(v: &Value, pointer: &str) -> Option<f64> {
    match v.pointer(pointer)? {
        // serde_json writes NaN and infinities as null.
        Value::Null => Some(f64::NAN),
        x => x.as_f64(),
    }
}

fn degrees(v: &Value, pointer: &str) -> Option<f64> {
    num(v, pointer).map(f64::to_degrees)
}

/// The phase's integer code: the JSON carries the name (`"Track"`), or the number for a code
/// the recording's writer did not know.
fn phase_code(v: &Value) -> Option<f64> {
    match v.pointer("/phase")? {
        Value::String(s) => Some(
            pipebot_msgs::Phase::ALL
                .iter()
                .find(|p| p.name() == s)
                .map_or(f64::NAN, |p| *p as u8 as f64),
        ),
        x => x.as_f64(),
    }
}

/// The range, NaN unless the measurement is valid (no echo is a gap, not a zero).
fn valid_range(v: &Value) -> Option<f64> {
    let r = num(v, "/range_m")?;
    let valid = pipebot_msgs::RangeStatus::Valid.name();
    Some(match v.pointer("/status") {
        Some(Value::String(s)) if s == valid => r,
        _ => f64::NAN,
    })
}

/// Every series the panels can draw.
pub const SERIES: &[SeriesSpec] = &[
    SeriesSpec {
        id: "phi",
        topic: topics::ATTITUDE.name,
        label: "φ",
        field: "/phi_rad",
        extract: |v| degrees(v, "/phi_rad"),
    },
    SeriesSpec {
        id: "psi",
        topic: topics::ATTITUDE.name,
        label: "ψ",
        field: "/psi_rad",
        extract: |v| degrees(v, "/psi_rad"),
    },
    SeriesSpec {
        id: "speed_odometry",
        topic: topics::CONTROLLER_STATUS.name,
        label: "odometry",
        field: "/speed_m_s",
        extract: |v| num(v, "/speed_m_s"),
    },
    SeriesSpec {
        id: "speed_reference",
        topic: topics::CONTROLLER_STATUS.name,
        label: "reference",
        field: "/speed_ref_m_s",
        extract: |v| num(v, "/speed_ref_m_s"),
    },
    SeriesSpec {
        id: "speed_localizer",
        topic: topics::POSE.name,
        label: "localizer",
        field: "/speed_m_s",
        extract: |v| num(v, "/speed_m_s"),
    },
    SeriesSpec {
        id: "wheel1",
        topic: topics::WHEELS.name,
        label: "wheel 1",
        field: "/speed_rad_s/0",
        extract: |v| num(v, "/speed_rad_s/0"),
    },
    SeriesSpec {
        id: "wheel2",
        topic: topics::WHEELS.name,
        label: "wheel 2",
        field: "/speed_rad_s/1",
        extract: |v| num(v, "/speed_rad_s/1"),
    },
    SeriesSpec {
        id: "wheel3",
        topic: topics::WHEELS.name,
        label: "wheel 3",
        field: "/speed_rad_s/2",
        extract: |v| num(v, "/speed_rad_s/2"),
    },
    SeriesSpec {
        id: "range",
        topic: topics::RANGE.name,
        label: "range",
        field: "/range_m",
        extract: valid_range,
    },
    SeriesSpec {
        id: "arc_length",
        topic: topics::POSE.name,
        label: "arc length from A",
        field: "/arc_length_m",
        extract: |v| num(v, "/arc_length_m"),
    },
    SeriesSpec {
        id: "distance_to_next",
        topic: topics::POSE.name,
        label: "to next configuration",
        field: "/distance_to_next_m",
        extract: |v| num(v, "/distance_to_next_m"),
    },
    SeriesSpec {
        id: "phase",
        topic: topics::CONTROLLER_STATUS.name,
        label: "phase",
        field: "/phase",
        extract: phase_code,
    },
];

/// The series with id `id`.
pub fn series_spec(id: &str) -> Option<&'static SeriesSpec> {
    SERIES.iter().find(|s| s.id == id)
}

/// One series read from a recording.
#[derive(Debug, Clone, Default)]
pub struct SeriesData {
    /// (log time in host CLOCK_MONOTONIC ns, value) in time order; NaN marks a gap.
    pub points: Vec<(u64, f64)>,
}

/// What `pipebot plot` read from a recording.
#[derive(Debug, Default)]
pub struct Recording {
    series: BTreeMap<&'static str, SeriesData>,
    /// Messages per topic.
    messages: BTreeMap<String, u64>,
    /// Metadata record `pipebot`.
    metadata: BTreeMap<String, String>,
    warnings: Vec<String>,
}

/// Counters of what could not be used, reported as warnings.
#[derive(Default)]
struct Skipped {
    not_json: BTreeMap<String, u64>,
    bad_json: BTreeMap<String, u64>,
    unknown_channel: u64,
    missing_field: BTreeMap<(&'static str, &'static str), u64>,
    /// Finite values too large to draw, by series: the axis width would overflow.
    beyond: BTreeMap<(&'static str, &'static str), u64>,
}

/// Values beyond ±this are not drawn (a gap, counted): two of them of opposite sign, or one
/// and 0, would make the axis width overflow to infinity. Far beyond any physical value.
pub const MAX_PLOTTED: f64 = 1e300;

/// What a reader beside the plot wants of every JSON message: its topic, log time (ns) and
/// bytes (`pipebot report` reads its typed messages this way, in the same pass).
pub type Tap<'t> = &'t mut dyn FnMut(&str, u64, &[u8]);

/// A [`Recording`] being built from the items of a recording.
#[derive(Default)]
struct Builder<'t> {
    rec: Recording,
    skipped: Skipped,
    channels: HashMap<u16, (String, bool)>,
    total: u64,
    tap: Option<Tap<'t>>,
}

impl Builder<'_> {
    fn item(&mut self, item: crate::mcap_in::Item<'_>) {
        use crate::mcap_in::Item;
        match item {
            Item::Channel {
                id,
                topic,
                message_encoding,
            } => {
                self.channels
                    .insert(id, (topic.to_owned(), message_encoding == "json"));
            }
            Item::Metadata {
                name: "pipebot",
                entries,
            } => {
                self.rec.metadata = entries
                    .into_iter()
                    .map(|(k, v)| (k.to_owned(), v.to_owned()))
                    .collect();
            }
            Item::Metadata { .. } => {}
            Item::Message {
                channel_id,
                log_time,
                data,
            } => self.message(channel_id, log_time, data),
        }
    }

    fn message(&mut self, channel_id: u16, log_time: u64, data: &[u8]) {
        let skipped = &mut self.skipped;
        self.total += 1;
        let Some((topic, json)) = self.channels.get(&channel_id) else {
            skipped.unknown_channel += 1;
            return;
        };
        match self.rec.messages.get_mut(topic.as_str()) {
            Some(n) => *n += 1,
            None => {
                self.rec.messages.insert(topic.clone(), 1);
            }
        }
        if !json {
            *skipped.not_json.entry(topic.clone()).or_default() += 1;
            return;
        }
        if let Some(tap) = self.tap.as_mut() {
            tap(topic, log_time, data);
        }
        let specs = SERIES.iter().filter(|s| s.topic == topic);
        if specs.clone().next().is_none() {
            return; // a topic no panel draws
        }
        let value: Value = match serde_json::from_slice(data) {
            Ok(v) => v,
            Err(_) => {
                *skipped.bad_json.entry(topic.clone()).or_default() += 1;
                return;
            }
        };
        for spec in specs {
            match (spec.extract)(&value) {
                Some(y) => {
                    let y = if y.abs() > MAX_PLOTTED {
                        *skipped.beyond.entry((spec.topic, spec.field)).or_default() += 1;
                        f64::NAN
                    } else {
                        y
                    };
                    self.rec
                        .series
                        .entry(spec.id)
                        .or_default()
                        .points
                        .push((log_time, y));
                }
                None => {
                    *skipped
                        .missing_field
                        .entry((spec.topic, spec.field))
                        .or_default() += 1
                }
            }
        }
    }

    fn finish(mut self, scan: &crate::mcap_in::Scan) -> Recording {
        use crate::mcap_in::End;
        let total = self.total;
        let rec = &mut self.rec;
        match &scan.end {
            End::Complete => {}
            End::Damaged { .. } => rec.warnings.push(format!(
                "{}; plotting the {total} messages before the damage",
                scan.end
            )),
            End::Truncated { .. } => rec.warnings.push(format!(
                "truncated (no MCAP data end: recorder killed or power lost?); plotting the \
                 {total} messages up to its last complete record"
            )),
        }
        if scan.compressed_chunks > 0 {
            rec.warnings.push(format!(
                "{} chunks compressed with {} skipped (this build reads uncompressed chunks only)",
                scan.compressed_chunks,
                scan.compression.as_deref().unwrap_or("?")
            ));
        }
        rec.report_skipped(&self.skipped);
        for s in rec.series.values_mut() {
            // Chunks hold messages in arrival order; stamps of different sources interleave.
            s.points.sort_by_key(|p| p.0);
        }
        self.rec
    }
}

impl Recording {
    /// Reads the MCAP file at `path` (a regular file of at most
    /// [`MAX_RECORDING_BYTES`](crate::mcap_in::MAX_RECORDING_BYTES), streamed); a truncated
    /// or damaged file gives what precedes the damage and a warning.
    pub fn read(path: &Path) -> Result<Self, PlotError> {
        let mut b = Builder::default();
        let scan = crate::mcap_in::read_file(path, |item| b.item(item))?;
        Ok(b.finish(&scan))
    }

    /// [`Recording::read`], handing every JSON message (any topic) to `tap` as it is read.
    pub fn read_with(path: &Path, tap: Tap<'_>) -> Result<Self, PlotError> {
        let mut b = Builder {
            tap: Some(tap),
            ..Builder::default()
        };
        let scan = crate::mcap_in::read_file(path, |item| b.item(item))?;
        Ok(b.finish(&scan))
    }

    /// Reads a recording held in memory (what [`Recording::read`] does with a file's bytes):
    /// never panics, whatever `buf` holds.
    pub fn from_bytes(buf: &[u8]) -> Result<Self, String> {
        let mut b = Builder::default();
        let scan =
            crate::mcap_in::read_bytes(buf, |item| b.item(item)).map_err(|e| e.to_string())?;
        Ok(b.finish(&scan))
    }

    fn report_skipped(&mut self, s: &Skipped) {
        for (topic, n) in &s.not_json {
            self.warnings.push(format!(
                "{n} messages on {topic} are not JSON-encoded; skipped"
            ));
        }
        for (topic, n) in &s.bad_json {
            self.warnings.push(format!(
                "{n} messages on {topic} did not parse as JSON; skipped"
            ));
        }
        if s.unknown_channel > 0 {
            self.warnings.push(format!(
                "{} messages on channels without a channel record; skipped",
                s.unknown_channel
            ));
        }
        for ((topic, field), n) in &s.missing_field {
            self.warnings.push(format!(
                "{n} messages on {topic} lack the field {field}; not plotted"
            ));
        }
        for ((topic, field), n) in &s.beyond {
            self.warnings.push(format!(
                "{n} values of {topic} {field} beyond ±{MAX_PLOTTED:e}; not plotted"
            ));
        }
    }

    /// Problems met while reading (truncation, skipped messages), one line each.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// True when the series `id` has at least one sample.
    pub fn has_series(&self, id: &str) -> bool {
        self.series.get(id).is_some_and(|s| !s.points.is_empty())
    }

    /// The series `id`, if the recording has samples of it.
    pub fn series(&self, id: &str) -> Option<&SeriesData> {
        self.series.get(id).filter(|s| !s.points.is_empty())
    }

    /// Topics with messages in the recording, with their message counts.
    pub fn topics(&self) -> Vec<String> {
        self.messages
            .iter()
            .map(|(t, n)| format!("{t} ({n})"))
            .collect()
    }

    /// Messages read on `topic`.
    pub fn message_count(&self, topic: &str) -> u64 {
        self.messages.get(topic).copied().unwrap_or(0)
    }

    /// A key of the recorder's `pipebot` metadata record (`version`, `started_utc`,
    /// `config`, `segment`, `drops`), when present.
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata.get(key).map(String::as_str)
    }

    /// `started_utc` of the recorder's `pipebot` metadata record, when present.
    pub fn started_utc(&self) -> Option<&str> {
        self.metadata.get("started_utc").map(String::as_str)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_series_reads_a_default_message_of_its_topic() {
        use pipebot_msgs::*;
        let json = |t: &str| -> Value {
            match t {
                "pipebot/attitude" => serde_json::to_value(Attitude::default()),
                "pipebot/controller/status" => serde_json::to_value(ControllerStatus::default()),
                "pipebot/pose" => serde_json::to_value(PoseEstimate::default()),
                "pipebot/wheels" => serde_json::to_value(WheelState::default()),
                "pipebot/range" => serde_json::to_value(RangeSample::default()),
                other => panic!("no sample for {other}"),
            }
            .unwrap()
        };
        for s in SERIES {
            assert!(
                topics::by_name(s.topic).is_some(),
                "{}: unknown topic {}",
                s.id,
                s.topic
            );
            let v = (s.extract)(&json(s.topic));
            assert!(v.is_some(), "{}: field {} missing", s.id, s.field);
        }
        let status = ControllerStatus {
            phase: Phase::Steer.into(),
            ..Default::default()
        };
        assert_eq!(
            phase_code(&serde_json::to_value(status).unwrap()),
            Some(3.0)
        );
        let mut r = RangeSample {
            range_m: 1.5,
            status: RangeStatus::NoEcho.into(),
            ..Default::default()
        };
        assert!(
            valid_range(&serde_json::to_value(r).unwrap())
                .unwrap()
                .is_nan()
        );
        r.status = RangeStatus::Valid.into();
        assert_eq!(valid_range(&serde_json::to_value(r).unwrap()), Some(1.5));
    }

    #[test]
    fn not_mcap_is_refused() {
        assert!(
            Recording::from_bytes(b"hello")
                .unwrap_err()
                .contains("not an MCAP")
        );
    }
}
