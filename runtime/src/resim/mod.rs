//! `pipebot resim FILE.mcap`: deterministic re-simulation of a recorded mission's localizer
//! and navigator (docs/resim.md). The navigator's half is [`navigator`]; what follows is the
//! localizer's.
//!
//! The recording's wheel and range reports go, without a bus, a thread or a clock, through
//! the same [`ParticleFilter`] and [`WheelOdometry`] the navigation component runs, wired as
//! it wires them ([`pipebot_daemon::navigation`]): the filter built on the mission's route with the
//! recorded configuration (its `pipebot` metadata's `config`: the seed, the particles, the
//! beam model), each wheel report's odometry one prediction, each echo fed before the first
//! wheel report stamped at or after it. The daemon published one pose per 50 Hz step, after
//! the reports queued since the previous step, stamped with the last input's stamp; so the
//! reports between two recorded poses' stamps are one step, and the re-simulated estimate
//! after them must equal the recorded pose field for field, bit for bit (only `header.seq`
//! and `header.source`, the publisher's, are not compared). Which report the first step began
//! with (the filter was set up on the route loader's thread at a moment no input records) is
//! found by trying the reports before the first pose, latest first, until one reproduces it.
//!
//! Exit 0 when every recorded pose, nav command, measure event and mission status is
//! reproduced, 1 with the first divergence of each half (topic, stamp, field, recorded
//! against re-simulated), 2 for a file that is not a recording of a mission.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pipebot_config::Config;
use pipebot_localizer::{ParticleFilter, WheelOdometry};
use pipebot_msgs::{
    BusMessage, ControllerStatus, MeasureEvent, MeasurementStatus, MissionStatus, NavCommand,
    PoseEstimate, RangeSample, SafetyState, WheelState, source, topics,
};
use pipebot_recorder::decode;
use pipebot_route::RouteMap;
use serde_json::Value;

use crate::mcap_in::{self, Item};

pub mod navigator;
use crate::outln;
use pipebot_daemon::exit::{Exit, verdict};

/// HC-SR04 beam half-angle, degrees: the navigation component's (the sensor's 15° cone).
use pipebot_core::HCSR04_HALF_ANGLE_DEG as SONAR_HALF_ANGLE_DEG;

/// Reports before the first recorded pose tried as the first one the filter took: the
/// daemon's first step after the set-up takes at most a few steps' reports (20 ms each,
/// four wheel reports and about one echo per step); 400 cover two seconds of them.
const START_SEARCH: usize = 400;

/// Poses reproduced from a start that settle it as the daemon's (one second of 50 Hz
/// poses): the search does not try earlier starts, and a divergence after them is reported.
const SURE_START_POSES: usize = 50;

/// The network of `pipebot run --sim` when none is named: the built-in default.
const DEFAULT_NETWORK: &str = include_str!("../../../deploy/routes/default.toml");

/// Arguments of `pipebot resim`.
#[derive(Debug, clap::Args)]
pub struct ResimArgs {
    /// The recording (`pipebot run --record FILE`, or one of the recorder's files).
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// The mission's route map: what `run --sim --network` was given (default: the recorded
    /// configuration's `route.map`, else the built-in default network, as `run --sim`).
    #[arg(long, value_name = "ROUTE")]
    pub network: Option<PathBuf>,
}

/// One recorded input of the localizer.
#[derive(Debug, Clone, Copy)]
pub enum Input {
    /// A `pipebot/range` report.
    Range(RangeSample),
    /// A `pipebot/wheels` report.
    Wheels(WheelState),
}

impl Input {
    /// The report's `header.stamp_ns`, host monotonic ns.
    pub fn stamp_ns(&self) -> u64 {
        match self {
            Input::Range(r) => r.header.stamp_ns,
            Input::Wheels(w) => w.header.stamp_ns,
        }
    }
}

/// What a recording holds for a re-simulation of its localizer.
#[derive(Debug, Default)]
pub struct Recording {
    /// The configuration the daemon ran with (the `pipebot` metadata's `config`), TOML.
    pub config_toml: Option<String>,
    /// Wheel and range reports in stamp order (echoes first on equal stamps).
    pub inputs: Vec<Input>,
    /// The recorded `pipebot/pose` samples, each as decoded and as its recorded JSON text,
    /// in file order.
    pub poses: Vec<(PoseEstimate, Vec<u8>)>,
    /// The navigator's inputs and outputs besides the poses (see [`navigator`]).
    pub mission: MissionRecord,
    /// Messages on a re-simulated topic that do not decode, or not back to the same text (a
    /// damaged or foreign file): not fed.
    pub undecodable: u64,
    /// How the reading ended (complete, cut short, damaged).
    pub end: Option<mcap_in::End>,
}

/// What a recording holds for a re-simulation of its navigator: each topic's samples from
/// the daemon's own publisher (its `header.source`), in publication order.
#[derive(Debug, Default)]
pub struct MissionRecord {
    /// `pipebot/nav` commands, decoded and as recorded.
    pub nav: Vec<(NavCommand, Vec<u8>)>,
    /// `pipebot/mission/status`, decoded and as recorded.
    pub status: Vec<(MissionStatus, Vec<u8>)>,
    /// `pipebot/mission/measure` events, decoded and as recorded.
    pub measure: Vec<(MeasureEvent, Vec<u8>)>,
    /// `pipebot/controller/status` samples (an input of every step).
    pub controller: Vec<ControllerStatus>,
    /// `pipebot/safety` states (an input of every step).
    pub safety: Vec<SafetyState>,
    /// `pipebot/measurement/status` samples (end a dwell that waits for a measurement).
    pub measurement: Vec<MeasurementStatus>,
    /// Samples of those topics from another publisher than the daemon's: not fed.
    pub foreign: u64,
}

/// Decodes a recorded message, `fix` re-reading its `f64` fields exactly (serde_json's
/// default float parsing may be an ulp off, and the filter would then not get the numbers
/// the daemon had); `None` unless it serialises back to the very text recorded.
fn decode_exact<T: serde::Serialize + serde::de::DeserializeOwned>(
    data: &[u8],
    fix: impl FnOnce(&mut T),
) -> Option<T> {
    let mut m: T = decode(data).ok()?;
    fix(&mut m);
    (serde_json::to_vec(&m).ok()? == data).then_some(m)
}

/// The array of `N` numbers at `"key":[…]` in `data`, each parsed exactly (Rust's correctly
/// rounded `f64` parsing; `null` is NaN).
fn exact_f64s<const N: usize>(data: &[u8], key: &str) -> Option<[f64; N]> {
    let text = std::str::from_utf8(data).ok()?;
    let at = text.find(&format!("\"{key}\":["))? + key.len() + 4;
    let body = &text[at..at + text[at..].find(']')?];
    let mut out = [0.0; N];
    let mut parts = body.split(',');
    for o in &mut out {
        let p = parts.next()?.trim();
        *o = if p == "null" {
            f64::NAN
        } else {
            p.parse().ok()?
        };
    }
    parts.next().is_none().then_some(out)
}

/// Reads `path` with the shared bounded reader.
pub fn read(path: &Path) -> Result<Recording, mcap_in::InputError> {
    let mut rec = Recording::default();
    let mut channels: HashMap<u16, String> = HashMap::new();
    let scan = mcap_in::read_file(path, |item| match item {
        Item::Channel { id, topic, .. } => {
            channels.insert(id, topic.to_owned());
        }
        Item::Metadata {
            name: "pipebot",
            entries,
        } => {
            if let Some((_, v)) = entries.iter().find(|(k, _)| *k == "config") {
                rec.config_toml = Some((*v).to_owned());
            }
        }
        Item::Metadata { .. } => {}
        Item::Message {
            channel_id, data, ..
        } => {
            let Some(topic) = channels.get(&channel_id) else {
                return;
            };
            let ok = if topic == topics::WHEELS.name {
                decode_exact::<WheelState>(data, |w| {
                    if let Some(a) = exact_f64s(data, "angle_rad") {
                        w.angle_rad = a;
                    }
                })
                .map(|w| rec.inputs.push(Input::Wheels(w)))
            } else if topic == topics::RANGE.name {
                decode_exact::<RangeSample>(data, |_| {}).map(|r| rec.inputs.push(Input::Range(r)))
            } else if topic == topics::POSE.name {
                decode::<PoseEstimate>(data)
                    .ok()
                    .map(|p| rec.poses.push((p, data.to_vec())))
            } else {
                read_mission_message(&mut rec.mission, topic, data)
            };
            if ok.is_none() {
                rec.undecodable += 1;
            }
        }
    })?;
    rec.mission.sort();
    // Stable: reports of one stamp and topic keep their recorded order.
    rec.inputs
        .sort_by_key(|i| (i.stamp_ns(), matches!(i, Input::Wheels(_))));
    rec.end = Some(scan.end);
    Ok(rec)
}

/// Decodes `data` exactly: `Some(Some(m))` from the daemon's publisher `component`,
/// `Some(None)` from another (counted in `foreign`), `None` when it does not decode.
fn from_daemon<T: BusMessage + serde::Serialize + serde::de::DeserializeOwned>(
    foreign: &mut u64,
    component: u16,
    data: &[u8],
) -> Option<Option<T>> {
    let m = decode_exact::<T>(data, |_| {})?;
    if source::component(m.header().source) == component {
        Some(Some(m))
    } else {
        *foreign += 1;
        Some(None)
    }
}

/// Keeps `data` in `out` when it decodes exactly and comes from the daemon's publisher
/// `component`; `None` when it does not decode.
fn keep<T: BusMessage + serde::Serialize + serde::de::DeserializeOwned>(
    out: &mut Vec<T>,
    foreign: &mut u64,
    component: u16,
    data: &[u8],
) -> Option<()> {
    out.extend(from_daemon::<T>(foreign, component, data)?);
    Some(())
}

/// Like [`keep`], with the recorded text (an output, compared as text).
fn keep_text<T: BusMessage + serde::Serialize + serde::de::DeserializeOwned>(
    out: &mut Vec<(T, Vec<u8>)>,
    foreign: &mut u64,
    component: u16,
    data: &[u8],
) -> Option<()> {
    out.extend(from_daemon(foreign, component, data)?.map(|m| (m, data.to_vec())));
    Some(())
}

/// Reads a message of one of the navigator's topics into `m` (`Some(())` for other topics);
/// `None` when it does not decode exactly.
fn read_mission_message(m: &mut MissionRecord, topic: &str, data: &[u8]) -> Option<()> {
    let f = &mut m.foreign;
    match topic {
        t if t == topics::NAV.name => keep_text(&mut m.nav, f, source::NAVIGATOR, data),
        t if t == topics::MISSION_STATUS.name => {
            keep_text(&mut m.status, f, source::NAVIGATOR, data)
        }
        t if t == topics::MEASURE.name => keep_text(&mut m.measure, f, source::NAVIGATOR, data),
        t if t == topics::CONTROLLER_STATUS.name => {
            keep(&mut m.controller, f, source::CONTROLLER, data)
        }
        t if t == topics::SAFETY.name => keep(&mut m.safety, f, source::WATCHDOG, data),
        t if t == topics::MEASUREMENT_STATUS.name => {
            keep(&mut m.measurement, f, source::MEASUREMENT, data)
        }
        _ => Some(()),
    }
}

impl MissionRecord {
    /// Each topic in publication order (`header.seq`: the recorder's order across a file's
    /// chunks need not be).
    fn sort(&mut self) {
        self.nav.sort_by_key(|(m, _)| m.header.seq);
        self.status.sort_by_key(|(m, _)| m.header.seq);
        self.measure.sort_by_key(|(m, _)| m.header.seq);
        self.controller.sort_by_key(|m| m.header.seq);
        self.safety.sort_by_key(|m| m.header.seq);
        self.measurement.sort_by_key(|m| m.header.seq);
    }
}

/// The first place where the re-simulation and the recording part.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// The topic, `pipebot/pose`.
    pub topic: &'static str,
    /// Index of the recorded sample on its topic (0: the first).
    pub index: usize,
    /// The recorded sample's `header.stamp_ns`, ns.
    pub stamp_ns: u64,
    /// The field (`arc_length_m`, `header.stamp_ns`, …).
    pub field: String,
    /// The recorded value (JSON).
    pub recorded: String,
    /// The re-simulated value (JSON; `none` when no estimate could be made).
    pub resimulated: String,
    /// The last inputs fed before the comparison, newest last (topic, stamp ns).
    pub inputs: Vec<(&'static str, u64)>,
}

/// The outcome of a re-simulation.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Recorded poses reproduced before the first divergence (all of them when none).
    pub identical_poses: usize,
    /// Recorded poses.
    pub recorded_poses: usize,
    /// Inputs (wheel and range reports) fed to the filter.
    pub inputs_fed: usize,
    /// Index of the first input the daemon's filter took.
    pub first_input: usize,
    /// Steps taken again with fewer echoes because a later pose parted (the echo counts'
    /// search, `run_steps`), for the start kept.
    pub taken_back: usize,
    /// The first divergence, if any.
    pub divergence: Option<Divergence>,
    /// Input reports missing from the recording (their publisher's `header.seq` skips them)
    /// between the last pose reproduced and the divergence: the recorder lost them (its
    /// `drops`), and the daemon's filter took what the re-simulation cannot.
    pub lost_before_divergence: Option<Lost>,
}

/// A run of input reports one publisher sent and the recording lacks.
#[derive(Debug, Clone, PartialEq)]
pub struct Lost {
    /// Their topic.
    pub topic: &'static str,
    /// The publisher's `header.seq` of the first and last missing.
    pub seqs: (u64, u64),
    /// Stamp of the report after them, ns.
    pub before_ns: u64,
}

/// The first run of reports missing from `rec`'s inputs that may have been stamped in
/// `(after_ns, until_ns]` (between the reports around them).
fn lost_between(rec: &Streams, after_ns: u64, until_ns: u64) -> Option<Lost> {
    let wheels = rec.wheels.iter().map(|w| (topics::WHEELS.name, w.header));
    let echoes = rec.echoes.iter().map(|r| (topics::RANGE.name, r.header));
    let mut last: BTreeMap<(&'static str, u32), (u64, u64)> = BTreeMap::new();
    let mut found: Option<Lost> = None;
    let mut by_seq: Vec<(&'static str, pipebot_msgs::Header)> = wheels.chain(echoes).collect();
    by_seq.sort_by_key(|(t, h)| (*t, h.source, h.seq));
    for (topic, h) in by_seq {
        if let Some((prev, prev_ns)) = last.insert((topic, h.source), (h.seq, h.stamp_ns))
            && h.seq > prev + 1
            && h.stamp_ns > after_ns
            && prev_ns < until_ns
            && found.as_ref().is_none_or(|f| h.stamp_ns < f.before_ns)
        {
            found = Some(Lost {
                topic,
                seqs: (prev + 1, h.seq - 1),
                before_ns: h.stamp_ns,
            });
        }
    }
    found
}

/// Feeds one report as [`pipebot_daemon::navigation`]'s `take_reports` does; whether the filter
/// changed (a wheel report with a non-finite angle is ignored, as there).
fn feed(filter: &mut ParticleFilter, odometry: &mut WheelOdometry, input: &Input) -> bool {
    match input {
        Input::Range(r) => {
            filter.update_range(r);
            true
        }
        Input::Wheels(w) => match odometry.delta_m(w) {
            Some(d) => {
                filter.predict(d, w.header.stamp_ns);
                true
            }
            None => false,
        },
    }
}

/// The first field where `recorded` and `resim` differ, as (path, recorded, re-simulated);
/// `header.seq` and `header.source` are the publisher's and not compared.
fn first_difference(
    path: &str,
    recorded: &Value,
    resim: &Value,
) -> Option<(String, String, String)> {
    if matches!(path, "header.seq" | "header.source") {
        return None;
    }
    match (recorded, resim) {
        (Value::Object(a), Value::Object(b)) => {
            for (k, va) in a {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                let d = match b.get(k) {
                    Some(vb) => first_difference(&p, va, vb),
                    None => Some((p, va.to_string(), "absent".into())),
                };
                if d.is_some() {
                    return d;
                }
            }
            b.keys()
                .find(|k| !a.contains_key(*k))
                .map(|k| (format!("{path}.{k}"), "absent".into(), b[k].to_string()))
        }
        _ if recorded == resim => None,
        _ => Some((path.to_owned(), recorded.to_string(), resim.to_string())),
    }
}

/// A fresh filter and odometry as the navigation component sets them up for a mission.
fn fresh(config: &Config, route: &RouteMap) -> (ParticleFilter, WheelOdometry) {
    (
        ParticleFilter::new(
            route.clone(),
            &config.localizer,
            SONAR_HALF_ANGLE_DEG.to_radians(),
            config.sonar.max_range_m,
        ),
        WheelOdometry::from_robot(&config.robot),
    )
}

/// Compares the estimate after a step with the recorded pose (see [`compare_message`]).
fn compare(filter: &ParticleFilter, recorded_text: &[u8]) -> Option<(String, String, String)> {
    compare_message(filter.estimate_wall_relative(), recorded_text)
}

/// Compares a re-simulated message with the recorded one: the text the daemon's recorder
/// wrote against the text of `msg` (with the recorded publisher's `header.seq` and
/// `header.source`), so that no float is compared through a parser; on a difference, the
/// first field that differs, as (path, recorded, re-simulated).
fn compare_message<T: BusMessage + serde::Serialize>(
    mut msg: T,
    recorded_text: &[u8],
) -> Option<(String, String, String)> {
    let recorded: Value = serde_json::from_slice(recorded_text).unwrap_or(Value::Null);
    msg.header_mut().seq = recorded["header"]["seq"].as_u64().unwrap_or(0);
    msg.header_mut().source = recorded["header"]["source"]
        .as_u64()
        .and_then(|s| u32::try_from(s).ok())
        .unwrap_or(0);
    let text = serde_json::to_vec(&msg).unwrap_or_default();
    if text == recorded_text {
        return None;
    }
    // Through the text, as the recorder wrote it: an `f32` field becomes the same number
    // (`to_value` would widen it to an `f64` the text never holds).
    let resim = serde_json::from_slice(&text).unwrap_or(Value::Null);
    Some(first_difference("", &recorded, &resim).unwrap_or_else(|| {
        // Two texts of numbers a parser reads as one: say so rather than nothing.
        (
            "(text)".into(),
            String::from_utf8_lossy(recorded_text).into_owned(),
            String::from_utf8_lossy(&text).into_owned(),
        )
    }))
}

/// The localizer's inputs as the navigation component takes them.
struct Streams {
    /// `pipebot/wheels` reports in stamp order.
    wheels: Vec<WheelState>,
    /// `pipebot/range` reports in publication order (`header.seq`): the order they queue
    /// in, which is not their stamps' when a no-echo report, stamped at the trigger, is
    /// published at the echo timeout.
    echoes: Vec<RangeSample>,
    /// The navigation steps' times: the recorded `pipebot/nav` stamps, in order (each step
    /// publishes its pose, then its command stamped with the step's `now`).
    steps_ns: Vec<u64>,
    /// The MCU's echo timeout (`sonar.echo_timeout_us`), ns: a no-echo report leaves it that
    /// long after its stamp, the trigger.
    echo_timeout_ns: u64,
}

impl Streams {
    fn of(rec: &Recording, config: &Config) -> Self {
        let mut s = Streams {
            wheels: Vec::new(),
            echoes: Vec::new(),
            steps_ns: rec
                .mission
                .nav
                .iter()
                .map(|(n, _)| n.header.stamp_ns)
                .collect(),
            echo_timeout_ns: u64::from(config.sonar.echo_timeout_us) * 1_000,
        };
        for i in &rec.inputs {
            match i {
                Input::Wheels(w) => s.wheels.push(*w),
                Input::Range(r) => s.echoes.push(*r),
            }
        }
        s.echoes.sort_by_key(|r| r.header.seq);
        s
    }
}

/// The filter and odometry of one candidate history, with where it stands in the inputs.
#[derive(Clone)]
struct Sim {
    filter: ParticleFilter,
    odometry: WheelOdometry,
    /// The next wheel report to take.
    wheel: usize,
    /// The next echo to take.
    echo: usize,
}

impl Sim {
    /// One navigation step as `take_reports` makes it: the wheel reports `wheel..wheel_end`
    /// and the echoes `echo..echo + echoes`, each echo before the first wheel report stamped
    /// at or after it, the rest after the last. Whether the filter changed.
    fn step(&mut self, rec: &Streams, wheel_end: usize, echoes: usize) -> bool {
        let batch = &rec.echoes[self.echo..self.echo + echoes];
        let mut next = 0;
        let mut changed = false;
        for w in &rec.wheels[self.wheel..wheel_end] {
            while next < batch.len() && batch[next].header.stamp_ns <= w.header.stamp_ns {
                changed |= feed(
                    &mut self.filter,
                    &mut self.odometry,
                    &Input::Range(batch[next]),
                );
                next += 1;
            }
            changed |= feed(&mut self.filter, &mut self.odometry, &Input::Wheels(*w));
        }
        for e in &batch[next..] {
            changed |= feed(&mut self.filter, &mut self.odometry, &Input::Range(*e));
        }
        self.wheel = wheel_end;
        self.echo += echoes;
        changed
    }

    /// The last inputs taken, newest last (topic, stamp ns).
    fn recent(&self, rec: &Streams) -> Vec<(&'static str, u64)> {
        let mut v: Vec<(&'static str, u64)> = rec.wheels[self.wheel.saturating_sub(3)..self.wheel]
            .iter()
            .map(|w| (topics::WHEELS.name, w.header.stamp_ns))
            .chain(
                rec.echoes[self.echo.saturating_sub(2)..self.echo]
                    .iter()
                    .map(|r| (topics::RANGE.name, r.header.stamp_ns)),
            )
            .collect();
        v.sort_by_key(|(_, s)| *s);
        v
    }
}

/// Range reports one navigation step takes at most (the component's `RANGE_BATCH`).
const RANGE_BATCH: usize = 8;

/// Echoes a step whose pose is stamped `t` may take from `sim.echo` on: at most a batch, and
/// none stamped after `t` (the pose would carry its stamp).
fn echoes_up_to(rec: &Streams, sim: &Sim, t: u64) -> usize {
    rec.echoes[sim.echo..]
        .iter()
        .take(RANGE_BATCH)
        .take_while(|r| r.header.stamp_ns <= t)
        .count()
}

/// When echo `r` was published, as far as its own fields tell, ns: the MCU reports an echo
/// when it ends (`echo_us` after the trigger, which is the stamp) and "no echo" at the echo
/// timeout; the link adds a millisecond or two.
fn published_ns(rec: &Streams, r: &RangeSample) -> u64 {
    let after_ns = match r.echo_us {
        0 => rec.echo_timeout_ns,
        us => u64::from(us) * 1_000,
    };
    r.header.stamp_ns + after_ns
}

/// The echo counts a step whose pose is stamped `t` is tried with, likeliest first: as many
/// of the `n` queued as were published before the step's own time (its command's stamp),
/// then all of them down to none. With no command recorded, all first.
fn echo_counts(rec: &Streams, sim: &Sim, t: u64, n: usize) -> Vec<usize> {
    let likely = rec
        .steps_ns
        .get(rec.steps_ns.partition_point(|&s| s < t))
        .map_or(n, |&now| {
            rec.echoes[sim.echo..sim.echo + n]
                .iter()
                .take_while(|r| published_ns(rec, r) <= now)
                .count()
        });
    std::iter::once(likely)
        .chain((0..=n).rev().filter(|&m| m != likely))
        .collect()
}

/// A step where fewer echoes than the number taken were not tried: the state before it, to
/// come back to if a later pose cannot be reproduced.
struct Choice {
    /// The step (recorded pose index).
    k: usize,
    /// The state before the step.
    before: Sim,
    /// Inputs fed before the step.
    fed: usize,
    /// Echo counts not tried, in order.
    rest: Vec<usize>,
}

/// Steps taken back at most: a choice this many poses before a divergence is not reopened.
const BACKTRACK_POSES: usize = 100;
/// Returns to an earlier choice at most without getting further than before: a late echo
/// costs one (about every 15 poses of a loaded run), so the budget is renewed whenever the
/// re-simulation passes the furthest pose it had reached (spent over a whole run, it ran out
/// 2,930 poses into a 4,530-pose mission recorded with both cores busy).
const BACKTRACKS: usize = 200;

/// Runs the steps of the recorded poses `from..` on `sim`: each step takes the wheel reports
/// up to the pose's stamp and as many of the queued echoes as reproduce the pose, all of
/// them tried first (an echo published late, after the step that took the wheel reports
/// around its stamp, waits for the next step, as in the daemon). Two counts can reproduce a
/// pose alike (a no-echo update in an open pipe leaves the estimate as it was, to the bit,
/// but its renormalised weights an ulp off), so when a later pose cannot be reproduced the
/// latest such step is taken again with fewer echoes. Returns the poses reproduced, the
/// inputs fed and the first divergence (of the history that went furthest).
fn run_steps(rec: &Streams, poses: &[(PoseEstimate, Vec<u8>)], mut sim: Sim, from: usize) -> Steps {
    let mut fed = 0;
    let mut k = from;
    let mut taken_back = 0;
    let mut choices: Vec<Choice> = Vec::new();
    let mut forced: Option<Vec<usize>> = None;
    let mut furthest: Option<(usize, usize, Divergence)> = None;
    let mut backtracks = 0;
    let mut high = from;
    while k < poses.len() {
        if k > high {
            high = k;
            backtracks = 0;
        }
        let (pose, text) = &poses[k];
        let t = pose.header.stamp_ns;
        let wheel_end =
            sim.wheel + rec.wheels[sim.wheel..].partition_point(|w| w.header.stamp_ns <= t);
        let counts = forced
            .take()
            .unwrap_or_else(|| echo_counts(rec, &sim, t, echoes_up_to(rec, &sim, t)));
        let mut first_diff = None;
        let mut matched = None;
        for (n, &m) in counts.iter().enumerate() {
            let mut cand = sim.clone();
            let changed = cand.step(rec, wheel_end, m);
            let diff = if changed {
                compare(&cand.filter, text)
            } else {
                Some((
                    "header.stamp_ns".into(),
                    t.to_string(),
                    "none (no input since the previous pose)".into(),
                ))
            };
            match diff {
                None => {
                    matched = Some((cand, counts[n + 1..].to_vec()));
                    break;
                }
                Some(d) if first_diff.is_none() => first_diff = Some((d, cand.recent(rec))),
                Some(_) => {}
            }
        }
        if let Some((next, rest)) = matched {
            if !rest.is_empty() {
                // Only the recent ones: each holds a filter (its table included).
                choices.retain(|c| c.k + BACKTRACK_POSES >= k);
                choices.push(Choice {
                    k,
                    before: sim.clone(),
                    fed,
                    rest,
                });
            }
            fed += (next.wheel - sim.wheel) + (next.echo - sim.echo);
            sim = next;
            k += 1;
            continue;
        }
        if let Some(((field, recorded, resimulated), inputs)) = first_diff
            && furthest.as_ref().is_none_or(|(f, _, _)| k - from > *f)
        {
            let d = Divergence {
                topic: topics::POSE.name,
                index: k,
                stamp_ns: t,
                field,
                recorded,
                resimulated,
                inputs,
            };
            furthest = Some((k - from, fed, d));
        }
        choices.retain(|c| c.k + BACKTRACK_POSES >= k);
        let Some(c) = choices.pop().filter(|_| backtracks < BACKTRACKS) else {
            let (n, fed, d) = furthest.expect("a divergence was recorded");
            return Steps {
                identical: n,
                fed,
                divergence: Some(d),
                taken_back,
            };
        };
        backtracks += 1;
        taken_back += 1;
        k = c.k;
        sim = c.before;
        fed = c.fed;
        forced = Some(c.rest);
    }
    Steps {
        identical: poses.len() - from,
        fed,
        divergence: None,
        taken_back,
    }
}

/// What [`run_steps`] made of the recorded poses.
struct Steps {
    /// Poses reproduced.
    identical: usize,
    /// Inputs fed.
    fed: usize,
    divergence: Option<Divergence>,
    /// Steps taken again with another echo count.
    taken_back: usize,
}

/// Re-simulates the localizer on `rec`'s inputs with `config` on `route` and compares every
/// recorded pose. The first step's start (the filter set up between two steps, the reports
/// before it consumed without one) is searched: each wheel report before the first pose, the
/// latest first, with the echoes stamped after the report before it; of the starts that
/// reproduce the first pose, the first that reproduces them all, else the one that goes
/// furthest.
pub fn localizer(recording: &Recording, config: &Config, route: &RouteMap) -> Outcome {
    let rec = &Streams::of(recording, config);
    let mut best = Outcome {
        identical_poses: 0,
        recorded_poses: recording.poses.len(),
        inputs_fed: 0,
        first_input: 0,
        taken_back: 0,
        divergence: None,
        lost_before_divergence: None,
    };
    let Some((first, _)) = recording.poses.first() else {
        return best;
    };
    let t0 = first.header.stamp_ns;
    let end0 = rec.wheels.partition_point(|w| w.header.stamp_ns <= t0);
    let base = {
        let (filter, odometry) = fresh(config, route);
        Sim {
            filter,
            odometry,
            wheel: 0,
            echo: 0,
        }
    };
    let mut first_divergence = None;
    for start in (end0.saturating_sub(START_SEARCH)..=end0).rev() {
        let echo = match start.checked_sub(1) {
            Some(p) => {
                let after = rec.wheels[p].header.stamp_ns;
                rec.echoes.partition_point(|r| r.header.stamp_ns <= after)
            }
            None => 0,
        };
        let mut sim = base.clone();
        sim.wheel = start;
        sim.echo = echo;
        let Steps {
            identical,
            fed,
            divergence,
            taken_back,
        } = run_steps(rec, &recording.poses, sim, 0);
        if identical == 0 {
            // The latest start with an input to show, not one that took none.
            let took_none = |d: &Option<Divergence>| {
                d.as_ref().is_none_or(|d| d.resimulated.starts_with("none"))
            };
            if took_none(&first_divergence) {
                first_divergence = divergence;
            }
            continue;
        }
        if identical > best.identical_poses {
            best.identical_poses = identical;
            best.inputs_fed = fed;
            best.first_input = start;
            best.taken_back = taken_back;
            best.divergence = divergence;
        }
        // A start that reproduces a second of poses is the start: another one that matches
        // the first poses does so only while the robot is at rest, and parts within a few.
        if best.divergence.is_none() || identical >= SURE_START_POSES {
            break;
        }
    }
    if best.identical_poses == 0 {
        best.divergence = first_divergence;
    }
    if let Some(d) = &best.divergence {
        let after = d
            .index
            .checked_sub(1)
            .and_then(|i| recording.poses.get(i))
            .map_or(0, |(p, _)| p.header.stamp_ns);
        best.lost_before_divergence = lost_between(rec, after, d.stamp_ns);
    }
    best
}

/// The line that reports a divergence.
fn divergence_line(d: &Divergence) -> String {
    format!(
        "first divergence: {} #{} stamp {} ns: {}: recorded {} re-simulated {}",
        d.topic, d.index, d.stamp_ns, d.field, d.recorded, d.resimulated
    )
}

/// The configuration recorded in the file's metadata, loaded and validated as a config file.
fn recorded_config(path: &Path, text: &str) -> Result<Config, String> {
    let tmp = std::env::temp_dir().join(format!("pipebot-resim-{}.toml", std::process::id()));
    std::fs::write(&tmp, text).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    let loaded = Config::load_with_env(Some(&tmp), std::iter::empty());
    let _ = std::fs::remove_file(&tmp);
    loaded.map(|l| l.config).map_err(|e| {
        format!(
            "{}: the recorded configuration (metadata pipebot.config) does not load: {e}",
            path.display()
        )
    })
}

/// `pipebot resim FILE`: exit 0 identical, 1 diverged, 2 not a recording of a mission.
pub fn main(_config: Option<&Path>, args: &ResimArgs) -> Result<ExitCode, Exit> {
    resim(args).map_err(|e| e.prefixed("resim"))
}

fn resim(args: &ResimArgs) -> Result<ExitCode, Exit> {
    let rec = read(&args.file)?;
    let file = args.file.display();
    let Some(text) = rec.config_toml.as_deref() else {
        return Err(Exit::usage(format_args!(
            "{file}: no recorded configuration (metadata pipebot.config): not a pipebot recording"
        )));
    };
    let config = recorded_config(&args.file, text).map_err(Exit::Usage)?;
    if rec.poses.is_empty() || !rec.inputs.iter().any(|i| matches!(i, Input::Wheels(_))) {
        return Err(Exit::usage(format_args!(
            "{file}: no {} or no {} samples: not a recording of a mission",
            topics::POSE.name,
            topics::WHEELS.name
        )));
    }
    let route = match &args.network {
        Some(p) => RouteMap::load(p),
        None if !config.route.map.as_os_str().is_empty() => RouteMap::load(&config.route.map),
        None => RouteMap::from_toml_str(DEFAULT_NETWORK, "built-in default network"),
    };
    let route = route.map_err(|e| Exit::usage(format_args!("route map: {e}")))?;
    let outcome = localizer(&rec, &config, &route);
    let mut lines = vec![format!(
        "{file}: {} of {} poses identical, from {} wheel and range reports (the first taken: \
         report {}; {} steps taken again); seed {}, {} particles, route \"{}\"; reading {}{}",
        outcome.identical_poses,
        outcome.recorded_poses,
        outcome.inputs_fed,
        outcome.first_input,
        outcome.taken_back,
        config.localizer.seed,
        config.localizer.particles,
        route.name(),
        rec.end.as_ref().map_or("?".into(), ToString::to_string),
        if rec.undecodable > 0 {
            format!(", {} messages undecodable", rec.undecodable)
        } else {
            String::new()
        }
    )];
    let mut identical = true;
    match &outcome.divergence {
        None => lines.push("localizer: identical".into()),
        Some(d) => {
            identical = false;
            lines.push(divergence_line(d));
            let inputs: Vec<String> = d.inputs.iter().map(|(t, s)| format!("{t} {s}")).collect();
            lines.push(format!("  last inputs: {}", inputs.join(", ")));
            if let Some(l) = &outcome.lost_before_divergence {
                lines.push(format!(
                    "  the recording lacks {} seq {}–{} (before the report stamped {} ns): \
                     the recorder lost them (its drops), the daemon's filter took them",
                    l.topic, l.seqs.0, l.seqs.1, l.before_ns
                ));
            }
            if outcome.identical_poses == 0 {
                lines.push(
                    "  no start of the filter reproduces the first pose: another route \
                     (--network), configuration or build than the daemon's?"
                        .into(),
                );
            }
        }
    }
    // The navigator on the recorded poses: what it decides from them is judged whether or
    // not the localizer reproduced them all.
    let nav = navigator::navigator(&rec.mission, &rec.poses, &config, &route);
    lines.push(format!(
        "navigator: {} of {} commands, {} of {} statuses, {} measure events identical; \
         {} silent steps, {} steps on a controller status published late, {} on a late \
         safety state{}",
        nav.identical_commands,
        nav.recorded_commands,
        nav.identical_statuses,
        nav.recorded_statuses,
        nav.identical_measures,
        nav.silent_steps,
        nav.late_controller,
        nav.late_safety,
        if rec.mission.foreign > 0 {
            format!(
                "; {} samples of another publisher not fed",
                rec.mission.foreign
            )
        } else {
            String::new()
        }
    ));
    match &nav.divergence {
        None => lines.push("navigator: identical".into()),
        Some(d) => {
            identical = false;
            lines.push(divergence_line(d));
        }
    }
    if identical {
        lines.push("identical".into());
    }
    let code = verdict(identical);
    Ok(crate::output::exit_code(
        outln!("{}", lines.join("\n")),
        code,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_msgs::RangeStatus;

    const T0: u64 = 1_000_000_000;
    const MS: u64 = 1_000_000;

    /// A daemon's history on the default network: a wheel report every 5 ms (2 mm each),
    /// arriving 0.5 ms after its stamp; an echo every 60 ms, arriving 1 ms after its stamp,
    /// but the `late`th a no-echo report arriving 38 ms after it (at the echo timeout); a
    /// step every 20 ms taking what has arrived, as `take_reports` does, and publishing a pose.
    fn history(late: usize) -> (Recording, Config, RouteMap) {
        history_on(DEFAULT_NETWORK, |j| j == late)
    }

    /// A 20 m straight: no wall within the sonar's 4 m reach of the robot's first metre.
    const OPEN_PIPE: &str = r#"
version = 1
name = "open pipe"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 20.0
inclination_deg = 0.0

[end]
cap_after_m = 0.0
"#;

    /// [`history`] on `network`, the echoes `no_echo` picks reported as "no echo".
    fn history_on(network: &str, no_echo: impl Fn(usize) -> bool) -> (Recording, Config, RouteMap) {
        let config = Config::default();
        let route = RouteMap::from_toml_str(network, "history").unwrap();
        let wheels: Vec<WheelState> = (0..400u64)
            .map(|k| {
                let mut w = WheelState::default();
                w.header.stamp_ns = T0 + k * 5 * MS;
                w.header.seq = k;
                w.angle_rad = [k as f64 * 0.002 / config.robot.wheel_radius_m; 3];
                w
            })
            .collect();
        let echoes: Vec<(u64, RangeSample)> = (0..33u64)
            .map(|j| {
                let mut r = RangeSample {
                    range_m: 1.0,
                    min_range_m: 0.02,
                    max_range_m: 4.0,
                    status: RangeStatus::Valid.into(),
                    ..RangeSample::default()
                };
                r.header.stamp_ns = T0 + j * 60 * MS + 2 * MS;
                r.header.seq = j;
                // An echo's report leaves the MCU as the echo ends, "no echo" at the
                // configured timeout.
                r.echo_us = 1_000;
                let mut arrives = r.header.stamp_ns + MS;
                if no_echo(j as usize) {
                    r.range_m = f32::NAN;
                    r.status = RangeStatus::NoEcho.into();
                    r.echo_us = 0;
                    arrives = r.header.stamp_ns + u64::from(config.sonar.echo_timeout_us) * 1_000;
                }
                (arrives, r)
            })
            .collect();
        let (mut f, mut o) = fresh(&config, &route);
        let (mut wi, mut ei) = (0, 0);
        let mut poses = Vec::new();
        let mut steps = Vec::new();
        for n in 0..100u64 {
            let now = T0 + n * 20 * MS + 10 * MS;
            let mut batch = Vec::new();
            while ei < echoes.len() && echoes[ei].0 <= now && batch.len() < RANGE_BATCH {
                batch.push(echoes[ei].1);
                ei += 1;
            }
            let mut next = 0;
            let mut changed = false;
            while wi < wheels.len() && wheels[wi].header.stamp_ns + MS / 2 <= now {
                let w = wheels[wi];
                while next < batch.len() && batch[next].header.stamp_ns <= w.header.stamp_ns {
                    changed |= feed(&mut f, &mut o, &Input::Range(batch[next]));
                    next += 1;
                }
                changed |= feed(&mut f, &mut o, &Input::Wheels(w));
                wi += 1;
            }
            for e in &batch[next..] {
                changed |= feed(&mut f, &mut o, &Input::Range(*e));
            }
            if changed {
                let mut pose = f.estimate_wall_relative();
                pose.header.seq = poses.len() as u64;
                pose.header.source = 7;
                poses.push((pose, serde_json::to_vec(&pose).unwrap()));
                // The step's command, stamped with its time.
                let mut nav = NavCommand::default();
                nav.header.stamp_ns = now;
                steps.push((nav, Vec::new()));
            }
        }
        let mut inputs: Vec<Input> = wheels.iter().map(|w| Input::Wheels(*w)).collect();
        inputs.extend(echoes.iter().map(|(_, r)| Input::Range(*r)));
        inputs.sort_by_key(|i| (i.stamp_ns(), matches!(i, Input::Wheels(_))));
        let rec = Recording {
            config_toml: None,
            inputs,
            poses,
            mission: MissionRecord {
                nav: steps,
                ..MissionRecord::default()
            },
            undecodable: 0,
            end: None,
        };
        (rec, config, route)
    }

    #[test]
    fn a_late_echo_is_fed_in_the_step_that_took_it() {
        let (rec, config, route) = history(10);
        let out = localizer(&rec, &config, &route);
        assert_eq!(out.divergence, None);
        assert_eq!(out.identical_poses, rec.poses.len());
        assert!(rec.poses.len() > 90);

        // The case is one: in stamp order the late echo meets other odometry.
        let (mut f, mut o) = fresh(&config, &route);
        for i in &rec.inputs {
            feed(&mut f, &mut o, i);
        }
        let last = &rec.poses.last().unwrap().1;
        assert!(
            compare(&f, last).is_some(),
            "stamp order gives the same filter"
        );
    }

    #[test]
    fn a_no_echo_in_an_open_pipe_is_fed_in_the_step_its_publication_makes_likeliest() {
        // Every report "no echo", published at the timeout: fed a step early, the update
        // leaves the estimate as it was, to the bit, and only a later pose parts.
        let (mut rec, config, route) = history_on(OPEN_PIPE, |_| true);
        let out = localizer(&rec, &config, &route);
        assert_eq!(out.divergence, None);
        assert_eq!(out.identical_poses, rec.poses.len());
        // The publication times put each one in its step first time.
        assert_eq!(out.taken_back, 0);
        // Without the steps' times (a recording without the navigator) the search finds them
        // only by taking steps again (6 here), which a long loaded run can run out of.
        rec.mission.nav.clear();
        let out = localizer(&rec, &config, &route);
        assert_eq!(out.divergence, None);
        assert!(
            out.taken_back > 0,
            "the case does not need the publication times"
        );
    }

    #[test]
    fn an_altered_echo_diverges_at_its_step() {
        let (mut rec, config, route) = history(usize::MAX);
        let at = rec
            .inputs
            .iter()
            .position(|i| matches!(i, Input::Range(r) if r.header.seq == 12))
            .unwrap();
        let Input::Range(r) = &mut rec.inputs[at] else {
            unreachable!()
        };
        r.range_m += 0.3;
        let stamp = r.header.stamp_ns;
        let d = localizer(&rec, &config, &route)
            .divergence
            .expect("a divergence");
        assert_eq!(d.topic, topics::POSE.name);
        // The first pose after the echo, not one before.
        assert!(d.stamp_ns >= stamp && d.stamp_ns < stamp + 20 * MS, "{d:?}");
    }

    #[test]
    fn wheel_reports_the_recorder_lost_are_named_at_the_divergence() {
        let (mut rec, config, route) = history(usize::MAX);
        assert_eq!(
            localizer(&rec, &config, &route).lost_before_divergence,
            None
        );
        // Seq 200 and 201 taken by the daemon's filter, lost by the recorder.
        rec.inputs
            .retain(|i| !matches!(i, Input::Wheels(w) if (200..=201).contains(&w.header.seq)));
        let out = localizer(&rec, &config, &route);
        let d = out.divergence.clone().expect("a divergence");
        let lost = out
            .lost_before_divergence
            .clone()
            .unwrap_or_else(|| panic!("the loss named: {out:?}"));
        assert_eq!((lost.topic, lost.seqs), (topics::WHEELS.name, (200, 201)));
        assert_eq!(lost.before_ns, T0 + 202 * 5 * MS);
        // At the step that took the first of them (stamped 1 000 ms after the first report).
        assert!(
            (T0 + 1_000 * MS..lost.before_ns).contains(&d.stamp_ns),
            "{d:?}"
        );
        // An altered report is no loss.
        let (mut rec, config, route) = history(usize::MAX);
        if let Some(Input::Wheels(w)) = rec
            .inputs
            .iter_mut()
            .find(|i| matches!(i, Input::Wheels(w) if w.header.seq == 200))
        {
            w.angle_rad[0] += 0.01;
        }
        let out = localizer(&rec, &config, &route);
        assert!(out.divergence.is_some());
        assert_eq!(out.lost_before_divergence, None);
    }
}
