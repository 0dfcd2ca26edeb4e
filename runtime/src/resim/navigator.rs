//! The navigator's half of `pipebot resim`: the recorded poses, controller status, safety
//! and measurement status go through the same [`Navigator`] the navigation component steps
//! ([`pipebot_navigator::NavigatorService::on_pose`]), and every `pipebot/nav` command,
//! `pipebot/mission/measure` event and `pipebot/mission/status` it publishes must come out as
//! recorded, field for field (docs/resim.md, "The navigator").
//!
//! The daemon steps the navigator at host time `now` with the *latest* controller status and
//! safety state its subscribers hold at that moment; the recording has `now` (each command's
//! stamp) but not what had arrived by then. The controller's status is stamped with its IMU
//! sample's time, which precedes its publication by the serial link's latency (milliseconds),
//! and the safety state at the start of the watchdog's poll; so the latest stamped at or
//! before `now` is only the likeliest: each step tries it first, then the earlier ones within
//! [`LATE_WINDOW_NS`] and those stamped up to [`EARLY_WINDOW_NS`] after `now`, and takes the
//! first that reproduces the step's outputs.
//! Where several do (most steps: the navigator reads the status only in a stop or a turn),
//! the untried ones are kept, and a later step that nothing reproduces takes the latest such
//! step again with the next candidate, as the localizer's re-simulation does with its echoes.

use pipebot_config::Config;
use pipebot_msgs::{ControllerStatus, MissionState, PoseEstimate, topics};
use pipebot_navigator::Navigator;
use pipebot_route::RouteMap;

use super::{Divergence, MissionRecord, compare_message};

/// A controller status or safety state stamped up to this long before a step may have been
/// published after it, ns: the status is stamped with its IMU sample's time (the link's
/// latency before the publication), the safety state at the start of the watchdog's poll,
/// which drains its inputs and, every 100 ms, scans the bus's node list before it publishes;
/// either thread may be preempted in between on a busy machine.
pub const LATE_WINDOW_NS: u64 = 50_000_000;

/// A status or safety state stamped up to this long after a step's `now` may have been read
/// by it (`now` is taken just before the subscribers are read), ns.
pub const EARLY_WINDOW_NS: u64 = 2_000_000;

/// The navigation component's silent step: with no pose for this long the navigator is
/// stepped on the last one, its speed zeroed (`runtime/daemon/src/navigation.rs`), ns.
pub const SILENT_STEP_NS: u64 = 100_000_000;

/// Steps taken back at most: a choice this many steps before a divergence is not reopened.
const BACKTRACK_STEPS: usize = 100;
/// Returns to an earlier choice at most without getting further than before (renewed
/// whenever the re-simulation passes the furthest step it had reached, as the localizer's).
const BACKTRACKS: usize = 200;

/// The outcome of a navigator re-simulation.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NavOutcome {
    /// Recorded `pipebot/nav` commands reproduced before the first divergence.
    pub identical_commands: usize,
    /// Recorded `pipebot/nav` commands.
    pub recorded_commands: usize,
    /// Recorded `pipebot/mission/status` samples reproduced.
    pub identical_statuses: usize,
    /// Recorded `pipebot/mission/status` samples.
    pub recorded_statuses: usize,
    /// Recorded `pipebot/mission/measure` events reproduced.
    pub identical_measures: usize,
    /// Steps made on the last pose with no new one (the component's silent steps).
    pub silent_steps: usize,
    /// Steps whose controller status was not the latest stamped at or before the step.
    pub late_controller: usize,
    /// Steps whose safety state was not the latest stamped at or before the step.
    pub late_safety: usize,
    /// The mission's start, ns (the `Starting` status's stamp), if one was recorded.
    pub start_ns: Option<u64>,
    /// The first divergence, if any.
    pub divergence: Option<Divergence>,
}

/// What one step read: the pose or the silent step, and the index of the controller status
/// and safety state held (`None`: none yet).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reading {
    pose: bool,
    controller: Option<usize>,
    safety: Option<usize>,
}

/// The navigator of one candidate history, with where it stands in the recording.
#[derive(Clone)]
struct Sim {
    nav: Navigator,
    /// Next recorded pose to take.
    pose: usize,
    last_pose: Option<PoseEstimate>,
    /// Last pose step's `now` (a silent step comes [`SILENT_STEP_NS`] after it).
    last_step_ns: u64,
    controller: Option<usize>,
    safety: Option<usize>,
    /// Next measurement status to feed.
    measurement: usize,
    /// Next recorded mission status and measure event to compare.
    status: usize,
    measure: usize,
    silent_steps: usize,
    late_controller: usize,
    late_safety: usize,
}

/// Index of the last of `stamps` at or before `t`.
fn last_at_or_before(stamps: &[u64], t: u64) -> Option<usize> {
    stamps.partition_point(|&s| s <= t).checked_sub(1)
}

/// The samples a subscriber's `latest()` may have held at `now`, likeliest first: the last
/// stamped at or before `now`, then earlier ones within `late_ns` (published after `now`),
/// then later ones within [`EARLY_WINDOW_NS`]; never one before `held` (the subscriber had
/// read that one already).
fn candidates(stamps: &[u64], now: u64, late_ns: u64, held: Option<usize>) -> Vec<Option<usize>> {
    let floor = held;
    let ok = |i: Option<usize>| i >= floor;
    let mut out = Vec::new();
    let base = last_at_or_before(stamps, now);
    if ok(base) {
        out.push(base);
    }
    let mut i = base;
    while let Some(j) = i {
        let earlier = j.checked_sub(1);
        if !ok(earlier) || earlier.is_some_and(|e| stamps[e] + late_ns < now) {
            break;
        }
        // Before the first sample stamped within the window: the one held is the floor.
        out.push(earlier);
        i = earlier;
    }
    if !ok(base) {
        out.push(floor);
    }
    let mut next = base.map_or(0, |b| b + 1);
    while next < stamps.len() && stamps[next] <= now + EARLY_WINDOW_NS {
        out.push(Some(next));
        next += 1;
    }
    out.dedup();
    out
}

/// The recorded streams as the steps read them.
struct Streams<'a> {
    rec: &'a MissionRecord,
    poses: &'a [(PoseEstimate, Vec<u8>)],
    controller_ns: Vec<u64>,
    safety_ns: Vec<u64>,
}

impl Streams<'_> {
    /// The readings step `now` may have made from `sim`, likeliest first.
    fn readings(&self, sim: &Sim, now: u64) -> Vec<Reading> {
        let mut poses = Vec::with_capacity(2);
        if sim
            .poses_left(self)
            .first()
            .is_some_and(|(p, _)| p.header.stamp_ns <= now)
        {
            poses.push(true);
        }
        if sim.last_pose.is_some() && now.saturating_sub(sim.last_step_ns) >= SILENT_STEP_NS {
            poses.push(false);
        }
        let ctl = candidates(&self.controller_ns, now, LATE_WINDOW_NS, sim.controller);
        let safety = candidates(&self.safety_ns, now, LATE_WINDOW_NS, sim.safety);
        let mut out = Vec::new();
        for &pose in &poses {
            for &c in &ctl {
                out.push(Reading {
                    pose,
                    controller: c,
                    safety: safety[0],
                });
            }
            for &s in &safety[1..] {
                out.push(Reading {
                    pose,
                    controller: ctl[0],
                    safety: s,
                });
            }
        }
        out
    }
}

impl Sim {
    fn poses_left<'a>(&self, s: &Streams<'a>) -> &'a [(PoseEstimate, Vec<u8>)] {
        &s.poses[self.pose.min(s.poses.len())..]
    }

    /// Compares the recorded statuses stamped before `now` (or at it, `at_now`) with the
    /// navigator's current status; the first difference.
    fn statuses(&mut self, s: &Streams<'_>, now: u64, at_now: bool) -> Option<Divergence> {
        while let Some((st, text)) = s.rec.status.get(self.status) {
            let t = st.header.stamp_ns;
            if t > now || (t == now && !at_now) {
                break;
            }
            let mut mine = self.nav.status();
            mine.header.stamp_ns = t;
            if let Some((field, recorded, resimulated)) = compare_message(mine, text) {
                return Some(divergence(
                    topics::MISSION_STATUS.name,
                    self.status,
                    t,
                    field,
                    recorded,
                    resimulated,
                ));
            }
            self.status += 1;
        }
        None
    }

    /// One step at `now` with `reading`; compares its outputs with the recorded command `k`,
    /// the measure events and the statuses published with it. The first difference.
    fn step(
        &mut self,
        s: &Streams<'_>,
        k: usize,
        now: u64,
        reading: Reading,
    ) -> Option<Divergence> {
        let pose = if reading.pose {
            let p = s.poses[self.pose].0;
            self.pose += 1;
            self.last_pose = Some(p);
            self.last_step_ns = now;
            p
        } else {
            self.silent_steps += 1;
            self.last_step_ns = now;
            let mut p = self.last_pose.expect("a silent step follows a pose");
            p.speed_m_s = 0.0;
            p
        };
        let likeliest_ctl = last_at_or_before(&s.controller_ns, now).max(self.controller);
        let likeliest_safety = last_at_or_before(&s.safety_ns, now).max(self.safety);
        self.late_controller += usize::from(reading.controller != likeliest_ctl);
        self.late_safety += usize::from(reading.safety != likeliest_safety);
        self.controller = reading.controller;
        if reading.safety > self.safety {
            self.safety = reading.safety;
            if let Some(i) = reading.safety {
                self.nav.on_safety(&s.rec.safety[i]);
            }
        }
        while let Some(m) = s.rec.measurement.get(self.measurement)
            && m.header.stamp_ns <= now
        {
            self.nav.on_measurement_status(m);
            self.measurement += 1;
        }
        let ctl = self
            .controller
            .map_or_else(ControllerStatus::default, |i| s.rec.controller[i]);
        let out = self.nav.step(&pose, &ctl, now);
        let (nav, text) = &s.rec.nav[k];
        if let Some((field, recorded, resimulated)) = compare_message(out.nav, text) {
            return Some(divergence(
                topics::NAV.name,
                k,
                nav.header.stamp_ns,
                field,
                recorded,
                resimulated,
            ));
        }
        if let Some(m) = out.measure {
            let Some((rec, text)) = s.rec.measure.get(self.measure) else {
                return Some(divergence(
                    topics::MEASURE.name,
                    self.measure,
                    now,
                    "(event)".into(),
                    "none".into(),
                    serde_json::to_string(&m).unwrap_or_default(),
                ));
            };
            if let Some((field, recorded, resimulated)) = compare_message(m, text) {
                return Some(divergence(
                    topics::MEASURE.name,
                    self.measure,
                    rec.header.stamp_ns,
                    field,
                    recorded,
                    resimulated,
                ));
            }
            self.measure += 1;
        }
        if let Some((m, _)) = s.rec.measure.get(self.measure)
            && m.header.stamp_ns <= now
        {
            return Some(divergence(
                topics::MEASURE.name,
                self.measure,
                m.header.stamp_ns,
                "(event)".into(),
                serde_json::to_string(m).unwrap_or_default(),
                "none".into(),
            ));
        }
        self.statuses(s, now, true)
    }
}

fn divergence(
    topic: &'static str,
    index: usize,
    stamp_ns: u64,
    field: String,
    recorded: String,
    resimulated: String,
) -> Divergence {
    Divergence {
        topic,
        index,
        stamp_ns,
        field,
        recorded,
        resimulated,
        inputs: Vec::new(),
    }
}

/// A step taken with more readings left untried: the state before it.
struct Choice {
    k: usize,
    before: Sim,
    rest: Vec<Reading>,
}

/// Re-simulates the navigator of the first mission in `record` on `route` with `config`:
/// started at the recorded `Starting` status's stamp (the component's autostart: the
/// configured speed), stepped at every recorded command's stamp on the recorded poses.
/// `poses` are the recorded `pipebot/pose` samples in publication order.
pub fn navigator(
    record: &MissionRecord,
    poses: &[(PoseEstimate, Vec<u8>)],
    config: &Config,
    route: &RouteMap,
) -> NavOutcome {
    let streams = Streams {
        rec: record,
        poses,
        controller_ns: record
            .controller
            .iter()
            .map(|c| c.header.stamp_ns)
            .collect(),
        safety_ns: record.safety.iter().map(|c| c.header.stamp_ns).collect(),
    };
    let mut outcome = NavOutcome {
        recorded_commands: record.nav.len(),
        recorded_statuses: record.status.len(),
        ..NavOutcome::default()
    };
    let mut nav = Navigator::new(&config.mission, &config.robot);
    nav.set_wait_for_measurement(config.probes.enabled, config.probes.settle_timeout_s + 5.0);
    let mut sim = Sim {
        nav,
        pose: 0,
        last_pose: None,
        last_step_ns: 0,
        controller: None,
        safety: None,
        measurement: 0,
        status: 0,
        measure: 0,
        silent_steps: 0,
        late_controller: 0,
        late_safety: 0,
    };
    let start = record
        .status
        .iter()
        .find(|(s, _)| s.state.get() == Some(MissionState::Starting));
    let Some((start, _)) = start else {
        outcome.divergence = Some(divergence(
            topics::MISSION_STATUS.name,
            0,
            0,
            "state".into(),
            "no Starting status recorded".into(),
            "a mission".into(),
        ));
        return outcome;
    };
    let start_ns = start.header.stamp_ns;
    outcome.start_ns = Some(start_ns);
    // The statuses of the idle navigator before the start, then the start as the loader's
    // result is taken (`NavigatorService::poll`), and its `Starting` status.
    if let Some(d) = sim.statuses(&streams, start_ns, false) {
        outcome.divergence = Some(d);
        return outcome;
    }
    if let Err(e) = sim.nav.start_with_speed(route.clone(), 0.0, start_ns) {
        outcome.divergence = Some(divergence(
            topics::MISSION_STATUS.name,
            sim.status,
            start_ns,
            "state".into(),
            "Starting".into(),
            format!("refused: {e}"),
        ));
        return outcome;
    }
    if let Some(d) = sim.statuses(&streams, start_ns, true) {
        outcome.divergence = Some(d);
        return outcome;
    }
    let (identical, end, divergence) = run(&streams, sim);
    outcome.identical_commands = identical;
    outcome.identical_statuses = end.status;
    outcome.identical_measures = end.measure;
    outcome.silent_steps = end.silent_steps;
    outcome.late_controller = end.late_controller;
    outcome.late_safety = end.late_safety;
    outcome.divergence = divergence;
    outcome
}

/// Steps the navigator at every recorded command from `sim` on, each with the first reading
/// that reproduces it; where nothing does, the latest step with readings left untried is
/// taken again with the next. Returns the commands reproduced and the end state, with the
/// first divergence (of the history that went furthest), if any.
fn run(s: &Streams<'_>, mut sim: Sim) -> (usize, Sim, Option<Divergence>) {
    let mut k = 0;
    let mut choices: Vec<Choice> = Vec::new();
    let mut forced: Option<Vec<Reading>> = None;
    let mut furthest: Option<(usize, Sim, Divergence)> = None;
    let mut backtracks = 0;
    let mut high = 0;
    while k < s.rec.nav.len() {
        if k > high {
            high = k;
            backtracks = 0;
        }
        let now = s.rec.nav[k].0.header.stamp_ns;
        // The statuses the component published between the previous step and this one.
        let mut pre = sim.clone();
        let d = pre.statuses(s, now, false);
        let readings = match (&d, forced.take()) {
            (Some(_), _) => Vec::new(),
            (None, Some(r)) => r,
            (None, None) => s.readings(&pre, now),
        };
        let mut first_diff = d;
        let mut matched = None;
        for (n, r) in readings.iter().enumerate() {
            let mut cand = pre.clone();
            match cand.step(s, k, now, *r) {
                None => {
                    matched = Some((cand, readings[n + 1..].to_vec()));
                    break;
                }
                Some(d) if first_diff.is_none() => first_diff = Some(d),
                Some(_) => {}
            }
        }
        if let Some((next, rest)) = matched {
            if !rest.is_empty() {
                choices.retain(|c| c.k + BACKTRACK_STEPS >= k);
                choices.push(Choice {
                    k,
                    before: sim.clone(),
                    rest,
                });
            }
            sim = next;
            k += 1;
            continue;
        }
        let d = first_diff.unwrap_or_else(|| {
            divergence(
                topics::NAV.name,
                k,
                now,
                "(step)".into(),
                "a step".into(),
                "no pose for it and none missing long enough for a silent step".into(),
            )
        });
        if furthest.as_ref().is_none_or(|(f, _, _)| k > *f) {
            furthest = Some((k, pre, d));
        }
        choices.retain(|c| c.k + BACKTRACK_STEPS >= k);
        let Some(c) = choices.pop().filter(|_| backtracks < BACKTRACKS) else {
            let (n, end, d) = furthest.expect("a divergence was recorded");
            return (n, end, Some(d));
        };
        backtracks += 1;
        k = c.k;
        sim = c.before;
        forced = Some(c.rest);
    }
    // The statuses published after the last step.
    let d = sim.statuses(s, u64::MAX, true);
    (k, sim, d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_msgs::{LocalizerState, MissionStatus, Phase, source};
    use pipebot_navigator::service::STATUS_PERIOD_NS;

    const MS: u64 = 1_000_000;
    const T0: u64 = 1_000_000_000;
    /// The synthetic link's latency: a controller status arrives this long after its stamp.
    const LINK_NS: u64 = 12 * MS;

    fn text<T: serde::Serialize>(m: &T) -> Vec<u8> {
        serde_json::to_vec(m).unwrap()
    }

    /// A daemon's history on the default network up to the first stop's dwell: a step every
    /// 20 ms on a pose of a robot that moves as commanded; a controller status every 5 ms,
    /// read by the step `LINK_NS` after its stamp. Its speed reads 0.05 m/s until 197 ms
    /// after the robot halted at the stop, 0 after: the stamp-latest status at the step 200
    /// ms after the halt says "still", the one the daemon had read does not, so the dwell
    /// begins a step later than the stamps alone make it.
    fn history() -> (
        MissionRecord,
        Vec<(PoseEstimate, Vec<u8>)>,
        Config,
        RouteMap,
    ) {
        let config = Config::default();
        let route = RouteMap::from_toml_str(super::super::DEFAULT_NETWORK, "default").unwrap();
        let mut nav = Navigator::new(&config.mission, &config.robot);
        nav.set_wait_for_measurement(config.probes.enabled, config.probes.settle_timeout_s + 5.0);
        let mut rec = MissionRecord::default();
        let mut poses = Vec::new();
        let publish_status = |rec: &mut MissionRecord, st: MissionStatus, now: u64| {
            let mut st = st;
            st.header.stamp_ns = now;
            st.header.seq = rec.status.len() as u64;
            st.header.source = source::id(source::NAVIGATOR, 0);
            rec.status.push((st, text(&st)));
        };
        nav.start_with_speed(route.clone(), 0.0, T0).unwrap();
        publish_status(&mut rec, nav.status(), T0);
        let (mut s, mut v) = (0.0f64, 0.0f64);
        let mut ctl_j = 0u64;
        let mut travelled = false;
        let mut halted_step: Option<u64> = None;
        let mut last_state = Some(nav.status().state);
        let mut last_status_ns = T0;
        for n in 1..3000u64 {
            let now = T0 + n * 20 * MS;
            // The statuses stamped up to the step's time.
            while T0 + ctl_j * 5 * MS <= now {
                let t = T0 + ctl_j * 5 * MS;
                let settled = halted_step.is_some_and(|m| t + 3 * MS >= T0 + (m + 10) * 20 * MS);
                let mut c = ControllerStatus {
                    speed_m_s: if settled { 0.0 } else { 0.05 },
                    config_index: u32::MAX,
                    ..ControllerStatus::default()
                };
                c.header.stamp_ns = t;
                c.header.seq = ctl_j;
                c.header.source = source::id(source::CONTROLLER, 0);
                rec.controller.push(c);
                ctl_j += 1;
            }
            let read = rec
                .controller
                .iter()
                .rev()
                .find(|c| c.header.stamp_ns + LINK_NS <= now)
                .copied()
                .unwrap_or_default();
            let mut pose = PoseEstimate {
                arc_length_m: s,
                std_m: 0.004,
                speed_m_s: v,
                converged: 1,
                state: LocalizerState::Tracking.into(),
                ..PoseEstimate::default()
            };
            pose.header.stamp_ns = now - MS;
            pose.header.seq = poses.len() as u64;
            pose.header.source = source::id(source::LOCALIZER, 0);
            poses.push((pose, text(&pose)));
            let out = nav.step(&pose, &read, now);
            let mut cmd = out.nav;
            cmd.header.seq = rec.nav.len() as u64;
            rec.nav.push((cmd, text(&cmd)));
            if let Some(mut m) = out.measure {
                m.header.seq = rec.measure.len() as u64;
                rec.measure.push((m, text(&m)));
            }
            if last_state != Some(out.status.state) || now - last_status_ns >= STATUS_PERIOD_NS {
                publish_status(&mut rec, out.status, now);
                last_state = Some(out.status.state);
                last_status_ns = now;
            }
            // The robot: at the commanded speed at once.
            v = match cmd.phase.get() {
                Some(Phase::Track | Phase::Steer) => cmd.speed_m_s,
                _ => 0.0,
            };
            travelled |= v > 0.0;
            if travelled && v == 0.0 && halted_step.is_none() {
                halted_step = Some(n);
            }
            s += v * 0.02;
            // The dwell's measure event: the stop has settled.
            if !rec.measure.is_empty() {
                break;
            }
        }
        assert_eq!(
            rec.status.last().unwrap().0.state.get(),
            Some(MissionState::Dwelling),
            "the history reaches the first dwell"
        );
        assert_eq!(rec.measure.len(), 1, "the dwell began");
        (rec, poses, config, route)
    }

    #[test]
    fn a_status_published_after_the_step_it_was_stamped_before_is_found() {
        let (rec, poses, config, route) = history();
        let out = navigator(&rec, &poses, &config, &route);
        assert_eq!(out.divergence, None);
        assert_eq!(out.identical_commands, rec.nav.len());
        assert_eq!(out.identical_statuses, rec.status.len());
        assert!(out.late_controller >= 1, "{out:?}");

        // The dwell's step is the one the history has: a day later it would part.
        let mut other = rec;
        let last = other.nav.len() - 1;
        other.nav[last].0.header.stamp_ns += 20 * MS;
        other.nav[last].1 = text(&other.nav[last].0);
        assert!(
            navigator(&other, &poses, &config, &route)
                .divergence
                .is_some()
        );
    }

    #[test]
    fn the_candidates_are_the_latest_stamped_then_the_later_published_then_the_earlier() {
        let stamps: Vec<u64> = (0..10).map(|k| k * 5 * MS).collect();
        // At 22 ms: 20 ms first, then 15, 10, 5 (within 20 ms), then none stamped later
        // within 2 ms (25 ms is 3 ms after).
        assert_eq!(
            candidates(&stamps, 22 * MS, 20 * MS, None),
            vec![Some(4), Some(3), Some(2), Some(1)]
        );
        // Never before the one already held.
        assert_eq!(
            candidates(&stamps, 22 * MS, 20 * MS, Some(3)),
            vec![Some(4), Some(3)]
        );
        // At 24 ms the one stamped 25 ms may have been read too.
        assert_eq!(
            candidates(&stamps, 24 * MS, 6 * MS, Some(4)),
            vec![Some(4), Some(5)]
        );
        // Before any: none held, or the first one stamped just after.
        assert_eq!(
            candidates(&stamps[1..], 4 * MS, 6 * MS, None),
            vec![None, Some(0)]
        );
    }
}
