//! `pipebot plot` end to end: a recording whose plotted values come from the input, read and
//! drawn to a PNG by `pipebot::plot::plot` (the y range of a panel holding 0 and 1.7e308 once
//! overflowed to infinity and hung plotters' key-point loop, issue 18).
//!
//! Generation-based: the input is read 9 bytes at a time, a selector byte (which series of
//! `pipebot::plot::read::SERIES`, and whether the value is taken from [`INTERESTING_FLOATS`]
//! or as the next 8 bytes' f64) and 8 bytes; each becomes one message on the series' topic,
//! written with the `mcap` crate as the recorder writes (a non-finite value as `null`, as
//! `serde_json` writes it). The mutators work on those bytes.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::PathBuf;

use pipebot::plot::read::SERIES;
use pipebot::plot::{PANEL_HEIGHT_MIN, PlotArgs, plot};
use serde_json::Value;

use crate::engine::{Features, Target};
use crate::mutate::{INTERESTING_FLOATS, Rng};

/// Most messages drawn per input.
pub const MAX_MESSAGES: usize = 256;

/// The plot target, with its scratch recording and image.
#[derive(Debug)]
pub struct PlotDraw {
    file: PathBuf,
    png: PathBuf,
}

impl PlotDraw {
    /// The target, its scratch files in the temporary directory.
    pub fn new() -> Self {
        let dir = std::env::temp_dir().join(format!("pipebot-fuzz-{}-plot", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch directory");
        Self {
            file: dir.join("fuzz.mcap"),
            png: dir.join("fuzz.png"),
        }
    }
}

impl Default for PlotDraw {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for PlotDraw {
    fn drop(&mut self) {
        if let Some(dir) = self.file.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// A default sample of the topic `topic` as JSON, if the plot draws it.
fn sample(topic: &str) -> Option<Value> {
    use pipebot_msgs::topics;
    let v = if topic == topics::ATTITUDE.name {
        serde_json::to_value(pipebot_msgs::Attitude::default())
    } else if topic == topics::CONTROLLER_STATUS.name {
        serde_json::to_value(pipebot_msgs::ControllerStatus::default())
    } else if topic == topics::POSE.name {
        serde_json::to_value(pipebot_msgs::PoseEstimate::default())
    } else if topic == topics::WHEELS.name {
        serde_json::to_value(pipebot_msgs::WheelState::default())
    } else if topic == topics::RANGE.name {
        serde_json::to_value(pipebot_msgs::RangeSample::default())
    } else {
        return None;
    };
    v.ok()
}

/// The recording an input describes.
pub fn recording(input: &[u8]) -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .create(Cursor::new(Vec::new()))
        .expect("writer");
    let mut channels: BTreeMap<&str, u16> = BTreeMap::new();
    for (seq, chunk) in input.chunks(9).take(MAX_MESSAGES).enumerate() {
        let selector = chunk[0];
        let spec = &SERIES[usize::from(selector & 0x7F) % SERIES.len()];
        let mut raw = [0u8; 8];
        raw[..chunk.len() - 1].copy_from_slice(&chunk[1..]);
        let value = if selector & 0x80 != 0 {
            INTERESTING_FLOATS[usize::from(raw[0]) % INTERESTING_FLOATS.len()]
        } else {
            f64::from_le_bytes(raw)
        };
        let Some(mut msg) = sample(spec.topic) else {
            continue;
        };
        if let Some(slot) = msg.pointer_mut(spec.field) {
            *slot = serde_json::Number::from_f64(value).map_or(Value::Null, Value::Number);
        }
        let stamp = 1_000_000_000 + seq as u64 * 10_000_000;
        if let Some(h) = msg.pointer_mut("/header/stamp_ns") {
            *h = Value::from(stamp);
        }
        let id = *channels.entry(spec.topic).or_insert_with(|| {
            w.add_channel(0, spec.topic, "json", &BTreeMap::new())
                .expect("channel")
        });
        let data = serde_json::to_vec(&msg).unwrap_or_default();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: seq as u32,
                log_time: stamp,
                publish_time: stamp,
            },
            &data,
        )
        .expect("message");
    }
    w.finish().expect("finished");
    w.into_inner().into_inner()
}

impl Target for PlotDraw {
    fn name(&self) -> &'static str {
        "plot-draw"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        let at = |series: &str, v: f64| {
            let i = SERIES.iter().position(|s| s.id == series).unwrap_or(0) as u8;
            let mut b = vec![i];
            b.extend_from_slice(&v.to_le_bytes());
            b
        };
        vec![
            // Issue 18: one panel holding 0 and 1.7e308.
            [at("phi", 0.0), at("phi", 1.7e308)].concat(),
            [at("range", 1.0), at("range", 2.0), at("range", 1.5)].concat(),
            [
                at("wheel1", -1e308),
                at("wheel2", 1e308),
                at("speed_odometry", f64::NAN),
            ]
            .concat(),
            [
                at("arc_length", 5e-324),
                at("arc_length", -0.0),
                at("phase", 3.0),
            ]
            .concat(),
            at("psi", 1.0),
        ]
    }

    fn max_len(&self) -> usize {
        9 * MAX_MESSAGES
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        let n = data.len() / 9;
        match rng.below(4) {
            0 if n > 0 => {
                // A value from the table of edge floats.
                let i = rng.below(n) * 9;
                data[i] |= 0x80;
                data[i + 1] = rng.next_u64() as u8;
            }
            1 if n > 0 => {
                let i = rng.below(n) * 9;
                let v = *rng.pick(INTERESTING_FLOATS) * if rng.one_in(2) { 1.0 } else { 0.5 };
                data[i] &= 0x7F;
                data[i + 1..i + 9].copy_from_slice(&v.to_le_bytes());
            }
            2 if n > 0 => {
                // Another series for a message.
                let i = rng.below(n) * 9;
                data[i] = (data[i] & 0x80) | rng.below(SERIES.len()) as u8;
            }
            _ if data.len() + 9 <= self.max_len() => {
                let mut b = vec![rng.below(SERIES.len()) as u8];
                b.extend_from_slice(&rng.pick(INTERESTING_FLOATS).to_le_bytes());
                let at = rng.below(n + 1) * 9;
                data.splice(at..at.min(data.len()), b);
            }
            _ => return false,
        }
        true
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        std::fs::write(&self.file, recording(input)).map_err(|e| format!("scratch file: {e}"))?;
        let args = PlotArgs {
            file: self.file.clone(),
            topics: None,
            output: Some(self.png.clone()),
            width: 200,
            panel_height: PANEL_HEIGHT_MIN,
        };
        match plot(&args) {
            Ok(report) => {
                features.add("panels", report.panels.len() as u64);
                if !report.duration_s.is_finite() {
                    return Err(format!("a plot of {} s", report.duration_s));
                }
                Ok(())
            }
            Err(e) => {
                let line = e.to_string();
                features.add_text("err", &line);
                if line.contains('\n') || line.trim().is_empty() {
                    return Err(format!("a plot error that is not one line: {line:?}"));
                }
                Ok(())
            }
        }
    }

    /// The series read (16 bytes a point), plotters' image (3 bytes a pixel, 200 × 760 at
    /// most here) and the PNG encoder's buffers.
    fn alloc_bound(&self, len: usize) -> usize {
        (8 << 20) + 64 * len
    }
}
