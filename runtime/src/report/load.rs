//! Reading one recording for the report: the plot's reader ([`crate::plot::read`]) draws the
//! attitude and speed series, and its tap hands every other message the report needs to a
//! typed decoder here, in the same single pass over the file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pipebot_daemon::exit::Exit;
use pipebot_msgs::{
    Heartbeat, Measurement, MissionStatus, PoseEstimate, PressureSample, ProbeReading, SafetyState,
    WheelState, topics,
};
use serde::de::DeserializeOwned;

use crate::plot::read::Recording;

/// Everything the report takes from one recording, in time order per topic.
#[derive(Debug, Default)]
pub struct Loaded {
    /// The file read.
    pub path: PathBuf,
    /// The plot's view of it: the φ/ψ and speed series, the metadata, the warnings.
    pub plot: Recording,
    /// `pipebot/measurement`.
    pub measurements: Vec<Measurement>,
    /// `pipebot/mission/status`.
    pub mission: Vec<MissionStatus>,
    /// `pipebot/safety`.
    pub safety: Vec<SafetyState>,
    /// `pipebot/heartbeat`.
    pub heartbeats: Vec<Heartbeat>,
    /// `pipebot/probe/reading`.
    pub readings: Vec<ProbeReading>,
    /// `pipebot/pressure`.
    pub pressure: Vec<PressureSample>,
    /// `pipebot/pose`: (stamp ns, arc length m) of each pose (for the distance travelled).
    pub poses: Vec<(u64, f64)>,
    /// `pipebot/wheels`.
    pub wheels: Vec<WheelState>,
    /// The earliest log time of any message, ns (the recording's start on the stamps' clock).
    pub first_stamp_ns: Option<u64>,
    /// The latest log time of any message, ns.
    pub last_stamp_ns: Option<u64>,
    /// Messages of the report's topics that did not decode as their type, per topic.
    pub undecodable: BTreeMap<&'static str, u64>,
}

/// Decodes `data` as `T` onto `into`, or counts it as undecodable under `topic`.
fn decode<T: DeserializeOwned>(
    data: &[u8],
    into: &mut Vec<T>,
    undecodable: &mut BTreeMap<&'static str, u64>,
    topic: &'static str,
) {
    match serde_json::from_slice(data) {
        Ok(v) => into.push(v),
        Err(_) => *undecodable.entry(topic).or_default() += 1,
    }
}

impl Loaded {
    fn message(&mut self, topic: &str, log_time: u64, data: &[u8]) {
        self.first_stamp_ns = Some(self.first_stamp_ns.map_or(log_time, |t| t.min(log_time)));
        self.last_stamp_ns = Some(self.last_stamp_ns.map_or(log_time, |t| t.max(log_time)));
        let u = &mut self.undecodable;
        match topic {
            t if t == topics::MEASUREMENT.name => {
                decode(data, &mut self.measurements, u, topics::MEASUREMENT.name)
            }
            t if t == topics::MISSION_STATUS.name => {
                decode(data, &mut self.mission, u, topics::MISSION_STATUS.name)
            }
            t if t == topics::SAFETY.name => decode(data, &mut self.safety, u, topics::SAFETY.name),
            t if t == topics::HEARTBEAT.name => {
                decode(data, &mut self.heartbeats, u, topics::HEARTBEAT.name)
            }
            t if t == topics::PROBE_READING.name => {
                decode(data, &mut self.readings, u, topics::PROBE_READING.name)
            }
            t if t == topics::PRESSURE.name => {
                decode(data, &mut self.pressure, u, topics::PRESSURE.name)
            }
            t if t == topics::WHEELS.name => decode(data, &mut self.wheels, u, topics::WHEELS.name),
            t if t == topics::POSE.name => {
                let mut p: Vec<PoseEstimate> = Vec::with_capacity(1);
                decode(data, &mut p, u, topics::POSE.name);
                self.poses
                    .extend(p.iter().map(|p| (p.header.stamp_ns, p.arc_length_m)));
            }
            _ => {}
        }
    }

    /// Every problem met while reading, one line each: the plot reader's (truncation,
    /// damage, skipped messages) and the messages that did not decode as their type.
    pub fn warnings(&self) -> Vec<String> {
        let mut w: Vec<String> = self.plot.warnings().to_vec();
        for (topic, n) in &self.undecodable {
            w.push(format!(
                "{n} messages on {topic} did not decode as their message type; left out"
            ));
        }
        w
    }
}

/// Reads the recording at `path`. A file that cannot be read or is not MCAP, and a
/// recording with neither a mission status nor a measurement, are usage errors (exit code 2)
/// naming the file.
pub fn load(path: &Path) -> Result<Loaded, Exit> {
    let mut l = Loaded {
        path: path.to_path_buf(),
        ..Loaded::default()
    };
    let plot = {
        let mut tap = |topic: &str, t: u64, data: &[u8]| l.message(topic, t, data);
        Recording::read_with(path, &mut tap)?
    };
    l.plot = plot;
    // Chunks hold messages in arrival order; stamps of different sources interleave.
    l.measurements.sort_by_key(|m| m.header.stamp_ns);
    l.mission.sort_by_key(|m| m.header.stamp_ns);
    l.safety.sort_by_key(|m| m.header.stamp_ns);
    l.heartbeats.sort_by_key(|m| m.header.stamp_ns);
    l.readings.sort_by_key(|m| m.header.stamp_ns);
    l.pressure.sort_by_key(|m| m.header.stamp_ns);
    l.wheels.sort_by_key(|m| m.header.stamp_ns);
    l.poses.sort_by_key(|p| p.0);
    if l.mission.is_empty() && l.measurements.is_empty() {
        let present = l.plot.topics();
        return Err(Exit::usage(format_args!(
            "{}: no mission status ({}) and no measurement ({}) in this recording (it has: {})",
            path.display(),
            topics::MISSION_STATUS.name,
            topics::MEASUREMENT.name,
            if present.is_empty() {
                "no messages".to_owned()
            } else {
                present.join(", ")
            }
        )));
    }
    Ok(l)
}
