//! `pipebot resim FILE.mcap`: deterministic re-simulation of a recorded mission's localizer
//! (issue 19, item 5; docs/resim.md).
//!
//! The recording's wheel and range reports go, without a bus, a thread or a clock, through
//! the same [`ParticleFilter`] and [`WheelOdometry`] the navigation component runs, wired as
//! it wires them ([`crate::navigation`]): the filter built on the mission's route with the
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
//! Exit 0 when every recorded pose is reproduced, 1 with the first divergence (topic, stamp,
//! field, recorded against re-simulated), 2 for a file that is not a recording of a mission.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pipebot_config::Config;
use pipebot_localizer::{ParticleFilter, WheelOdometry};
use pipebot_msgs::{PoseEstimate, RangeSample, WheelState, topics};
use pipebot_recorder::decode;
use pipebot_route::RouteMap;
use serde_json::Value;

use crate::mcap_in::{self, Item};
use crate::{EXIT_FAILURE, EXIT_USAGE, outln};

/// HC-SR04 beam half-angle, degrees: the navigation component's (the sensor's 15° cone).
const SONAR_HALF_ANGLE_DEG: f64 = 7.5;

/// Reports before the first recorded pose tried as the first one the filter took: the
/// daemon's first step after the set-up takes at most a few steps' reports (20 ms each,
/// four wheel reports and about one echo per step); 400 cover two seconds of them.
const START_SEARCH: usize = 400;

/// The network of `pipebot run --sim` when none is named: the built-in default.
const DEFAULT_NETWORK: &str = include_str!("../../deploy/routes/default.toml");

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

    /// Echoes before wheel reports of the same stamp: the daemon feeds an echo before the
    /// first wheel report stamped at or after it.
    fn order(&self) -> u8 {
        match self {
            Input::Range(_) => 0,
            Input::Wheels(_) => 1,
        }
    }

    fn topic(&self) -> &'static str {
        match self {
            Input::Range(_) => topics::RANGE.name,
            Input::Wheels(_) => topics::WHEELS.name,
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
    /// The recorded `pipebot/pose` samples, each as decoded and as its JSON, in file order.
    pub poses: Vec<(PoseEstimate, Value)>,
    /// Messages on a localizer topic that do not decode (a damaged or foreign file).
    pub undecodable: u64,
    /// How the reading ended (complete, cut short, damaged).
    pub end: Option<mcap_in::End>,
}

/// Reads `path` with the shared bounded reader.
pub fn read(path: &Path) -> Result<Recording, mcap_in::InputError> {
    let mut rec = Recording::default();
    let mut channels: HashMap<u16, String> = HashMap::new();
    let scan = mcap_in::read_file(path, |item| match item {
        Item::Channel { id, topic, .. } => {
            channels.insert(id, topic.to_owned());
        }
        Item::Metadata { name, entries } if name == "pipebot" => {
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
                decode::<WheelState>(data).map(|w| rec.inputs.push(Input::Wheels(w)))
            } else if topic == topics::RANGE.name {
                decode::<RangeSample>(data).map(|r| rec.inputs.push(Input::Range(r)))
            } else if topic == topics::POSE.name {
                decode::<PoseEstimate>(data).and_then(|p| {
                    rec.poses.push((p, serde_json::from_slice(data)?));
                    Ok(())
                })
            } else {
                Ok(())
            };
            if ok.is_err() {
                rec.undecodable += 1;
            }
        }
    })?;
    // Stable: reports of one stamp and topic keep their recorded order.
    rec.inputs.sort_by_key(|i| (i.stamp_ns(), i.order()));
    rec.end = Some(scan.end);
    Ok(rec)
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
    /// The first divergence, if any.
    pub divergence: Option<Divergence>,
}

/// Feeds one report as [`crate::navigation`]'s `take_reports` does; whether the filter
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

/// Compares the estimate after a step with the recorded pose.
fn compare(filter: &ParticleFilter, recorded: &Value) -> Option<(String, String, String)> {
    let pose = filter.estimate_wall_relative();
    let resim = serde_json::to_value(pose).unwrap_or(Value::Null);
    first_difference("", recorded, &resim)
}

/// Re-simulates the localizer on `rec`'s inputs with `config` on `route` and compares every
/// recorded pose.
pub fn localizer(rec: &Recording, config: &Config, route: &RouteMap) -> Outcome {
    let mut outcome = Outcome {
        identical_poses: 0,
        recorded_poses: rec.poses.len(),
        inputs_fed: 0,
        first_input: 0,
        divergence: None,
    };
    let Some((first, first_json)) = rec.poses.first() else {
        return outcome;
    };
    let t0 = first.header.stamp_ns;
    // The inputs up to the first pose's stamp: the first step ends with them.
    let end0 = rec.inputs.partition_point(|i| i.stamp_ns() <= t0);
    let recent = |upto: usize| {
        rec.inputs[upto.saturating_sub(4)..upto]
            .iter()
            .map(|i| (i.topic(), i.stamp_ns()))
            .collect::<Vec<_>>()
    };
    // Latest start first: the set-up ends just before a step, and earlier reports were
    // consumed without a filter.
    let mut found = None;
    let mut first_diff = None;
    for start in (end0.saturating_sub(START_SEARCH)..end0).rev() {
        let (mut f, mut o) = fresh(config, route);
        let mut changed = false;
        for i in &rec.inputs[start..end0] {
            changed |= feed(&mut f, &mut o, i);
        }
        if !changed {
            continue;
        }
        match compare(&f, first_json) {
            None => {
                found = Some((start, f, o));
                break;
            }
            Some(d) if first_diff.is_none() => first_diff = Some(d),
            Some(_) => {}
        }
    }
    let Some((start, mut filter, mut odometry)) = found else {
        let (field, recorded, resimulated) =
            first_diff.unwrap_or(("(any)".into(), first_json.to_string(), "none".into()));
        outcome.divergence = Some(Divergence {
            topic: topics::POSE.name,
            index: 0,
            stamp_ns: t0,
            field,
            recorded,
            resimulated,
            inputs: recent(end0),
        });
        return outcome;
    };
    outcome.first_input = start;
    outcome.inputs_fed = end0 - start;
    outcome.identical_poses = 1;
    let mut next = end0;
    for (k, (pose, json)) in rec.poses.iter().enumerate().skip(1) {
        let t = pose.header.stamp_ns;
        let end = next + rec.inputs[next..].partition_point(|i| i.stamp_ns() <= t);
        let mut changed = false;
        for i in &rec.inputs[next..end] {
            changed |= feed(&mut filter, &mut odometry, i);
        }
        outcome.inputs_fed += end - next;
        next = end;
        let diff = if changed {
            compare(&filter, json)
        } else {
            Some((
                "header.stamp_ns".into(),
                t.to_string(),
                "none (no input since the previous pose)".into(),
            ))
        };
        if let Some((field, recorded, resimulated)) = diff {
            outcome.divergence = Some(Divergence {
                topic: topics::POSE.name,
                index: k,
                stamp_ns: t,
                field,
                recorded,
                resimulated,
                inputs: recent(end),
            });
            return outcome;
        }
        outcome.identical_poses += 1;
    }
    outcome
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
pub fn main(_config: Option<&Path>, args: &ResimArgs) -> ExitCode {
    let usage = |m: String| {
        eprintln!("pipebot: resim: {m}");
        ExitCode::from(EXIT_USAGE)
    };
    let rec = match read(&args.file) {
        Ok(r) => r,
        Err(e) if e.is_bad_input() => return usage(e.to_string()),
        Err(e) => {
            eprintln!("pipebot: resim: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    let file = args.file.display();
    let Some(text) = rec.config_toml.as_deref() else {
        return usage(format!(
            "{file}: no recorded configuration (metadata pipebot.config): not a pipebot recording"
        ));
    };
    let config = match recorded_config(&args.file, text) {
        Ok(c) => c,
        Err(m) => return usage(m),
    };
    if rec.poses.is_empty() || !rec.inputs.iter().any(|i| matches!(i, Input::Wheels(_))) {
        return usage(format!(
            "{file}: no {} or no {} samples: not a recording of a mission",
            topics::POSE.name,
            topics::WHEELS.name
        ));
    }
    let route = match &args.network {
        Some(p) => RouteMap::load(p),
        None if !config.route.map.as_os_str().is_empty() => RouteMap::load(&config.route.map),
        None => RouteMap::from_toml_str(DEFAULT_NETWORK, "built-in default network"),
    };
    let route = match route {
        Ok(r) => r,
        Err(e) => return usage(format!("route map: {e}")),
    };
    let outcome = localizer(&rec, &config, &route);
    let mut lines = vec![format!(
        "{file}: {} of {} poses identical, from {} wheel and range reports (the first taken: \
         report {}); seed {}, {} particles, route \"{}\"; reading {}{}",
        outcome.identical_poses,
        outcome.recorded_poses,
        outcome.inputs_fed,
        outcome.first_input,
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
    let code = match &outcome.divergence {
        None => {
            lines.push("identical".into());
            ExitCode::SUCCESS
        }
        Some(d) => {
            lines.push(format!(
                "first divergence: {} #{} stamp {} ns: {}: recorded {} re-simulated {}",
                d.topic, d.index, d.stamp_ns, d.field, d.recorded, d.resimulated
            ));
            let inputs: Vec<String> = d.inputs.iter().map(|(t, s)| format!("{t} {s}")).collect();
            lines.push(format!("  last inputs: {}", inputs.join(", ")));
            ExitCode::from(EXIT_FAILURE)
        }
    };
    crate::output::exit_code(outln!("{}", lines.join("\n")), code)
}
