//! The diagnostic tools: `list`, `echo`, `hz`. They attach to a running daemon from another
//! process and poll at their own pace, so attaching one costs the publishers nothing.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusError};
use pipebot_msgs::{BusMessage, Topic, topics};

use crate::outln;
use crate::output::StdoutError;

/// The longest `echo --poll-ms`, ms: a slower poll loses samples of every fast topic.
pub const MAX_POLL_MS: u64 = 10_000;
/// The largest `hz --window`, samples (500 s of the IMU at 200 Hz).
pub const MAX_HZ_WINDOW: usize = 100_000;
/// The shortest `hz --duration`, s.
pub const MIN_HZ_DURATION_S: f64 = 0.1;
/// The longest `hz --duration`, s (a day; without --duration it runs until Ctrl-C).
pub const MAX_HZ_DURATION_S: f64 = 86_400.0;

/// A tool failure: bad usage (exit 2), the bus (exit 1), or standard output (closed: done,
/// quietly; otherwise exit 1).
#[derive(Debug)]
pub enum ToolError {
    /// The command line named something that does not exist.
    Usage(String),
    /// The bus refused or failed.
    Bus(BusError),
    /// Standard output closed or failed.
    Stdout(StdoutError),
}

impl From<StdoutError> for ToolError {
    fn from(e: StdoutError) -> Self {
        ToolError::Stdout(e)
    }
}

impl From<BusError> for ToolError {
    fn from(e: BusError) -> Self {
        ToolError::Bus(e)
    }
}

/// Calls `$body` with `$t` bound to the typed topic whose name is `$name`.
macro_rules! with_topic {
    ($name:expr, |$t:ident| $body:expr) => {{
        let name: &str = $name;
        if name == topics::IMU.name {
            let $t = topics::IMU;
            $body
        } else if name == topics::RANGE.name {
            let $t = topics::RANGE;
            $body
        } else if name == topics::WHEELS.name {
            let $t = topics::WHEELS;
            $body
        } else if name == topics::ATTITUDE.name {
            let $t = topics::ATTITUDE;
            $body
        } else if name == topics::POSE.name {
            let $t = topics::POSE;
            $body
        } else if name == topics::NAV.name {
            let $t = topics::NAV;
            $body
        } else if name == topics::MOTOR_CMD.name {
            let $t = topics::MOTOR_CMD;
            $body
        } else if name == topics::SAFETY.name {
            let $t = topics::SAFETY;
            $body
        } else if name == topics::HEARTBEAT.name {
            let $t = topics::HEARTBEAT;
            $body
        } else if name == topics::LINK.name {
            let $t = topics::LINK;
            $body
        } else if name == topics::CONTROLLER_STATUS.name {
            let $t = topics::CONTROLLER_STATUS;
            $body
        } else if name == topics::MISSION_STATUS.name {
            let $t = topics::MISSION_STATUS;
            $body
        } else if name == topics::MEASURE.name {
            let $t = topics::MEASURE;
            $body
        } else if name == topics::PROBE_READING.name {
            let $t = topics::PROBE_READING;
            $body
        } else if name == topics::PRESSURE.name {
            let $t = topics::PRESSURE;
            $body
        } else if name == topics::PROBE_CMD.name {
            let $t = topics::PROBE_CMD;
            $body
        } else if name == topics::PROBE_REPLY.name {
            let $t = topics::PROBE_REPLY;
            $body
        } else if name == topics::MEASUREMENT.name {
            let $t = topics::MEASUREMENT;
            $body
        } else if name == topics::MEASUREMENT_STATUS.name {
            let $t = topics::MEASUREMENT_STATUS;
            $body
        } else {
            Err(unknown_topic(name))
        }
    }};
}

fn unknown_topic(name: &str) -> ToolError {
    let names: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
    ToolError::Usage(format!(
        "unknown topic {name:?}; pipebot topics: {}",
        names.join(", ")
    ))
}

/// A flag that SIGINT/SIGTERM set, so a tool leaves the bus cleanly.
fn interrupted() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, flag.clone());
    }
    flag
}

/// `pipebot list`: pipebot's topics with publisher and subscriber counts, then any other
/// publish-subscribe services on the bus.
pub fn list(bus: &Bus) -> Result<(), ToolError> {
    let status = bus.topic_status()?;
    outln!("{:<20} {:<26} {:>4} {:>4}", "TOPIC", "TYPE", "PUB", "SUB")?;
    for t in &topics::ALL {
        match status.iter().find(|s| s.name == t.name) {
            Some(s) if s.compatible => outln!(
                "{:<20} {:<26} {:>4} {:>4}",
                s.name,
                s.type_name,
                s.publishers,
                s.subscribers
            )?,
            Some(s) => outln!(
                "{:<20} {:<26} {:>4} {:>4}  (layout differs from this build: {})",
                s.name,
                s.type_name,
                "?",
                "?",
                t.type_name
            )?,
            None => outln!("{:<20} {:<26} {:>4} {:>4}", t.name, "-", "-", "-")?,
        }
    }
    let others: Vec<_> = bus
        .services()?
        .into_iter()
        .filter(|s| topics::by_name(&s.name).is_none())
        .collect();
    if !others.is_empty() {
        outln!("\nother services:")?;
        for s in others {
            outln!("{:<20} {:<26} nodes {}", s.name, s.type_name, s.nodes)?;
        }
    }
    Ok(())
}

/// `pipebot echo TOPIC`: prints samples as they come (debug format or JSON lines).
pub fn echo(
    bus: &Bus,
    topic: &str,
    json: bool,
    count: Option<u64>,
    poll_ms: u64,
) -> Result<(), ToolError> {
    with_topic!(topic, |t| echo_typed(bus, &t, json, count, poll_ms))
}

fn echo_typed<T: BusMessage>(
    bus: &Bus,
    topic: &Topic<T>,
    json: bool,
    count: Option<u64>,
    poll_ms: u64,
) -> Result<(), ToolError> {
    let stop = interrupted();
    let mut sub = bus.subscriber(topic)?;
    let mut n = 0u64;
    let poll = Duration::from_millis(poll_ms.max(1));
    while !stop.load(Ordering::Relaxed) {
        while let Some(sample) = sub.receive()? {
            let line = if json {
                serde_json::to_string(sample.payload())
                    .unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
            } else {
                format!("{:?}", sample.payload())
            };
            outln!("{line}")?;
            n += 1;
            if count.is_some_and(|c| n >= c) {
                return Ok(());
            }
        }
        std::thread::sleep(poll);
    }
    if sub.missed() > 0 {
        eprintln!(
            "pipebot: {} samples of {} lost (echo fell behind)",
            sub.missed(),
            topic.name
        );
    }
    Ok(())
}

/// `pipebot hz TOPIC`: rate and jitter from the samples' own time stamps, once a second.
pub fn hz(bus: &Bus, topic: &str, window: usize, duration: Option<f64>) -> Result<(), ToolError> {
    if !(2..=MAX_HZ_WINDOW).contains(&window) {
        return Err(ToolError::Usage(format!(
            "--window {window}: expected 2 to {MAX_HZ_WINDOW} samples"
        )));
    }
    with_topic!(topic, |t| hz_typed(bus, &t, window, duration))
}

/// Rate statistics over a window of sample time stamps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateStats {
    /// Samples per second of sample time.
    pub rate_hz: f64,
    /// Mean interval, s.
    pub mean_s: f64,
    /// Standard deviation of the intervals, s.
    pub std_s: f64,
    /// Shortest interval, s.
    pub min_s: f64,
    /// Longest interval, s.
    pub max_s: f64,
}

/// Rate and jitter of a series of stamps (ns, ascending); `None` with fewer than two.
pub fn rate_stats(stamps_ns: &[u64]) -> Option<RateStats> {
    if stamps_ns.len() < 2 {
        return None;
    }
    let dts: Vec<f64> = stamps_ns
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]) as f64 * 1e-9)
        .collect();
    let mean = dts.iter().sum::<f64>() / dts.len() as f64;
    let var = dts.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / dts.len() as f64;
    Some(RateStats {
        rate_hz: if mean > 0.0 {
            1.0 / mean
        } else {
            f64::INFINITY
        },
        mean_s: mean,
        std_s: var.sqrt(),
        min_s: dts.iter().cloned().fold(f64::INFINITY, f64::min),
        max_s: dts.iter().cloned().fold(0.0, f64::max),
    })
}

fn hz_typed<T: BusMessage>(
    bus: &Bus,
    topic: &Topic<T>,
    window: usize,
    duration: Option<f64>,
) -> Result<(), ToolError> {
    let stop = interrupted();
    let mut sub = bus.subscriber(topic)?;
    let mut stamps: std::collections::VecDeque<u64> = std::collections::VecDeque::new();
    let start = Instant::now();
    let mut last_print = Instant::now();
    let mut first = true;
    loop {
        while let Some(s) = sub.receive()? {
            // The first delivery may be history from before we attached: skip it.
            if first {
                first = false;
                continue;
            }
            stamps.push_back(s.payload().header().stamp_ns);
            if stamps.len() > window {
                stamps.pop_front();
            }
        }
        let done = stop.load(Ordering::Relaxed)
            || duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d);
        if last_print.elapsed() >= Duration::from_secs(1) || done {
            last_print = Instant::now();
            let v: Vec<u64> = stamps.iter().copied().collect();
            match rate_stats(&v) {
                Some(r) => outln!(
                    "{}: rate {:.3} Hz  mean {:.3} ms  jitter(std) {:.3} ms  min {:.3} ms  max {:.3} ms  window {}  lost {}",
                    topic.name,
                    r.rate_hz,
                    r.mean_s * 1e3,
                    r.std_s * 1e3,
                    r.min_s * 1e3,
                    r.max_s * 1e3,
                    v.len(),
                    sub.missed()
                )?,
                None => outln!("{}: no new samples", topic.name)?,
            }
        }
        if done {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_from_stamps() {
        let stamps: Vec<u64> = (0..101).map(|i| i * 5_000_000).collect();
        let r = rate_stats(&stamps).unwrap();
        assert!((r.rate_hz - 200.0).abs() < 1e-9);
        assert!(r.std_s < 1e-12);
        let jittery = [0, 4_000_000, 10_000_000, 14_000_000, 20_000_000];
        let r = rate_stats(&jittery).unwrap();
        assert!((r.rate_hz - 200.0).abs() < 1e-9);
        assert!((r.std_s - 0.001).abs() < 1e-9);
        assert!((r.min_s - 0.004).abs() < 1e-12 && (r.max_s - 0.006).abs() < 1e-12);
        assert!(rate_stats(&[1]).is_none());
    }

    /// `echo` and `hz` reach every topic: the dispatch is written out by hand, and a topic
    /// added to `topics::ALL` without a branch here answered "unknown topic".
    #[test]
    fn every_topic_is_dispatched() {
        for t in topics::ALL {
            let found: Result<(&str, &str), ToolError> =
                with_topic!(t.name, |typed| Ok((typed.name, typed.info().type_name)));
            let (name, type_name) = found.unwrap_or_else(|_| panic!("{} not dispatched", t.name));
            assert_eq!((name, type_name), (t.name, t.type_name));
        }
    }
}
