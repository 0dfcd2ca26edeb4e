//! The probe service's decisions, without a bus: what to refuse at once, what to forward to
//! the node under which id, what to answer when the node's reply (or nothing) comes, and the
//! calibration record kept up to date. [`crate::service::ProbeService`] wires it to the bus.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Duration;

use pipebot_config::{ProbeCalibrations, ProbesConfig};
use pipebot_msgs::{
    CalPoint, FixedStr, MissionState, MissionStateCode, MissionStatus, PROBE_ALL, ProbeAction,
    ProbeReply, ProbeRequest, Quantity,
};

use crate::points;

/// How long the node has to answer a forwarded request: a reading cycle may be under way when
/// it arrives (every fitted circuit read once, about 4.2 s of EZO processing delays for five),
/// and a `List` or `Read` of five circuits takes about as long again (each circuit's reply
/// 0.3 to 1.3 s, docs/probes.md "Processing delays"), with re-reads of a circuit still
/// processing on top. 12 s covers both with room; a node that answers later is told apart
/// from a lost one by its id ([`ProbeCore::node_reply`]).
pub const NODE_TIMEOUT: Duration = Duration::from_secs(12);

/// Timed-out requests remembered, so that a calibration the node carries out after the
/// operator was told "no answer" still reaches the record.
const LATE_KEPT: usize = 4;

/// Bytes a [`ProbeReply::message`] holds.
const MESSAGE_CAPACITY: usize = 1000;

/// What the service does with a request.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Answer the requester with this now (a refusal, or busy); boxed, a reply being 1 KB.
    Answer(Box<ProbeReply>),
    /// Publish this on `pipebot/probe/cmd` and wait for the node's reply with its id.
    Forward(ProbeRequest),
}

/// What the service has done since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProbeStats {
    /// Requests forwarded to the node.
    pub forwarded: u64,
    /// Requests refused without asking the node (bad point or value, mission under way, not
    /// fitted, unknown action).
    pub refused: u64,
    /// Requests answered busy (another one was with the node).
    pub busy: u64,
    /// Forwarded requests the node did not answer in time.
    pub timeouts: u64,
    /// Node replies that came after their request had timed out.
    pub late_replies: u64,
    /// Node replies whose id matched no request of this service (dropped).
    pub unmatched_replies: u64,
    /// Calibration record updates that failed (the operator was told each time).
    pub record_failures: u64,
}

/// A request with the node.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    /// As the requester sent it.
    request: ProbeRequest,
    /// The id it was forwarded under.
    forwarded_id: u64,
    /// When to give up on the node, host monotonic ns.
    deadline_ns: u64,
}

/// The probe service's state: the mission (from `pipebot/mission/status`), the request with
/// the node, the calibration record's location.
#[derive(Debug)]
pub struct ProbeCore {
    record_path: PathBuf,
    fitted: Vec<Quantity>,
    max_age_days: u32,
    node_timeout_ns: u64,
    mission: Option<MissionStateCode>,
    in_flight: Option<InFlight>,
    late: VecDeque<InFlight>,
    next_id: u64,
    stats: ProbeStats,
}

/// Whether a mission in `state` is under way: the robot is in the pipe (or about to move off),
/// not at its launch tube. An ended mission (completed, failed, aborted, returned) or none is
/// not; a state this build does not know counts as under way.
pub fn under_way(state: MissionStateCode) -> bool {
    !matches!(
        state.get(),
        Some(
            MissionState::Idle
                | MissionState::Completed
                | MissionState::Failed
                | MissionState::Aborted
                | MissionState::Returned
        )
    )
}

impl ProbeCore {
    /// A service for the probes `config` describes, writing the record at
    /// `config.calibration_file` (already resolved against the config file's directory),
    /// giving the node `node_timeout` to answer; forwarded ids start at `first_id` (the
    /// daemon gives its start time, so a restarted service never reuses an id the node may
    /// still answer).
    pub fn new(config: &ProbesConfig, node_timeout: Duration, first_id: u64) -> Self {
        Self {
            record_path: config.calibration_file.clone(),
            fitted: config
                .fitted
                .iter()
                .filter_map(|k| points::probe(k))
                .collect(),
            max_age_days: config.calibration_max_age_days,
            node_timeout_ns: u64::try_from(node_timeout.as_nanos()).unwrap_or(u64::MAX),
            mission: None,
            in_flight: None,
            late: VecDeque::with_capacity(LATE_KEPT),
            next_id: first_id,
            stats: ProbeStats::default(),
        }
    }

    /// The calibration record's file.
    pub fn record_path(&self) -> &Path {
        &self.record_path
    }

    /// What the service has done.
    pub fn stats(&self) -> ProbeStats {
        self.stats
    }

    /// Whether a request is with the node.
    pub fn busy(&self) -> bool {
        self.in_flight.is_some()
    }

    /// The navigator's latest status (the daemon's only).
    pub fn mission_status(&mut self, status: &MissionStatus) {
        self.mission = Some(status.state);
    }

    /// Decides on `request`, received at `now_ns` (host monotonic).
    pub fn request(&mut self, request: &ProbeRequest, now_ns: u64) -> Step {
        // A refusal needs no node: given even while another request is with it.
        let quantity = match self.check(request) {
            Ok(q) => q,
            Err(why) => {
                self.stats.refused += 1;
                return Step::Answer(Box::new(reply_to(
                    request,
                    false,
                    &format!("refused: {why}"),
                )));
            }
        };
        if let Some(f) = &self.in_flight {
            self.stats.busy += 1;
            let what = what(&f.request);
            return Step::Answer(Box::new(reply_to(
                request,
                false,
                &format!(
                    "busy: the probe service is waiting for the node's answer to `{what}`; it \
                     takes one request at a time: try again once that one is answered"
                ),
            )));
        }
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        self.in_flight = Some(InFlight {
            request: *request,
            forwarded_id: id,
            deadline_ns: now_ns.saturating_add(self.node_timeout_ns),
        });
        self.stats.forwarded += 1;
        let mut cmd = ProbeRequest {
            request_id: id,
            quantity,
            ..*request
        };
        cmd.header = Default::default();
        Step::Forward(cmd)
    }

    /// The forwarded request could not be published (`why`): the answer to its requester.
    pub fn forward_failed(&mut self, why: &str) -> ProbeReply {
        let f = self.in_flight.take();
        let request = f.map(|f| f.request).unwrap_or_default();
        reply_to(
            &request,
            false,
            &format!("cannot send the request to the node: {why}"),
        )
    }

    /// The quantity to forward `request` with, or why it is refused before the node hears of
    /// it.
    fn check(&self, request: &ProbeRequest) -> Result<pipebot_msgs::QuantityCode, String> {
        let Some(action) = request.action.get() else {
            return Err(format!("unknown probe action code {}", request.action.0));
        };
        let single = || -> Result<Quantity, String> {
            let q = request
                .quantity
                .get()
                .and_then(|q| points::probe(q.key()))
                .ok_or_else(|| {
                    format!(
                        "quantity code {} is not a probe; expected one of {}",
                        request.quantity.0,
                        points::probe_keys()
                    )
                })?;
            if !self.fitted.contains(&q) {
                return Err(format!(
                    "{} is not fitted on this robot (probes.fitted: {})",
                    q.key(),
                    self.fitted_keys()
                ));
            }
            Ok(q)
        };
        match action {
            ProbeAction::List => Ok(PROBE_ALL),
            ProbeAction::Read if request.quantity == PROBE_ALL => Ok(PROBE_ALL),
            ProbeAction::Read => single().map(Into::into),
            ProbeAction::Calibrate | ProbeAction::ClearCalibration => {
                let q = single()?;
                if action == ProbeAction::Calibrate {
                    let point = request.point.get().ok_or_else(|| {
                        format!("calibration point code {} is unknown", request.point.0)
                    })?;
                    points::check_point(q, point)?;
                    points::check_value(q, point, request.value)?;
                }
                if let Some(state) = self.mission.filter(|s| under_way(*s)) {
                    let name = state
                        .get()
                        .map_or("in an unknown state", MissionState::name);
                    return Err(format!(
                        "a mission is under way ({name}): the probes are calibrated at the \
                         launch tube, before a mission or after it has ended"
                    ));
                }
                Ok(q.into())
            }
        }
    }

    fn fitted_keys(&self) -> String {
        let keys: Vec<&str> = self.fitted.iter().map(|q| q.key()).collect();
        if keys.is_empty() {
            "none".to_owned()
        } else {
            keys.join(", ")
        }
    }

    /// The node's `reply`, received when the wall clock read `now_unix_s`: the answer to the
    /// request waiting for it, if it is that one's. A reply to a timed-out calibration still
    /// updates the record; any other reply is counted and dropped.
    pub fn node_reply(&mut self, reply: &ProbeReply, now_unix_s: u64) -> Option<ProbeReply> {
        if let Some(f) = self
            .in_flight
            .filter(|f| f.forwarded_id == reply.request_id)
        {
            self.in_flight = None;
            return Some(self.finish(&f.request, reply, now_unix_s));
        }
        if let Some(i) = self
            .late
            .iter()
            .position(|f| f.forwarded_id == reply.request_id)
        {
            let f = self.late.remove(i).expect("position is in range");
            self.stats.late_replies += 1;
            let answer = self.finish(&f.request, reply, now_unix_s);
            tracing::warn!(
                request = %what(&f.request),
                answer = answer.message.as_str(),
                "the node answered a probe request after it had timed out"
            );
            return None;
        }
        self.stats.unmatched_replies += 1;
        None
    }

    /// At `now_ns`: the answer to the request with the node if its time is up.
    pub fn expire(&mut self, now_ns: u64) -> Option<ProbeReply> {
        let f = self.in_flight.filter(|f| now_ns >= f.deadline_ns)?;
        self.in_flight = None;
        self.stats.timeouts += 1;
        if self.late.len() == LATE_KEPT {
            self.late.pop_front();
        }
        self.late.push_back(f);
        let secs = self.node_timeout_ns as f64 / 1e9;
        let mut text = format!(
            "no answer from the node within {secs:.1} s: is the mcu component running with \
             probes enabled, and the MCU link up?"
        );
        if matches!(
            f.request.action.get(),
            Some(ProbeAction::Calibrate | ProbeAction::ClearCalibration)
        ) {
            text.push_str(
                " The circuit may still have been changed: `pipebot probe list` shows its points",
            );
        }
        Some(reply_to(&f.request, false, &text))
    }

    /// The answer to `request` from the node's `reply`: the record updated after a
    /// calibration, the dates merged into a list.
    fn finish(
        &mut self,
        request: &ProbeRequest,
        reply: &ProbeReply,
        now_unix_s: u64,
    ) -> ProbeReply {
        let node_text = reply.message.as_str();
        let mut answer = reply_to(request, reply.accepted == 1, node_text);
        answer.calibration_points = reply.calibration_points;
        if reply.accepted != 1 {
            if node_text.is_empty() {
                answer.message = FixedStr::new("the node refused the request without a reason");
            }
            return answer;
        }
        let action = request.action.get();
        let quantity = request.quantity.get();
        match (action, quantity) {
            (Some(ProbeAction::List), _) => {
                let record = ProbeCalibrations::load(&self.record_path);
                answer.message = FixedStr::new(&merge_dates(
                    node_text,
                    record.as_ref().map_err(ToString::to_string),
                    now_unix_s,
                    self.max_age_days,
                ));
            }
            (Some(ProbeAction::Read), Some(q)) => {
                // A node that read every probe: only the one asked for.
                let lines: Vec<&str> = node_text
                    .lines()
                    .filter(|l| line_key(l) == Some(q.key()))
                    .collect();
                if !lines.is_empty() {
                    answer.message = FixedStr::new(&lines.join("\n"));
                }
            }
            (Some(ProbeAction::Calibrate), Some(q)) => {
                let point = request.point.get().unwrap_or(CalPoint::Single);
                let step = points::describe(q, point, request.value);
                let points_known = reply.calibration_points != u8::MAX;
                let result = self.update_record(|r| {
                    // Not knowing the circuit's points, the record claims none more than it had.
                    let points = if points_known {
                        reply.calibration_points
                    } else {
                        r.circuits.get(q.key()).map_or(0, |c| c.points)
                    };
                    r.record(
                        q.key(),
                        points::point_key(point),
                        request.value,
                        points,
                        now_unix_s,
                    );
                });
                let circuit = if points_known {
                    format!(
                        "the circuit reports {} calibration point{}",
                        reply.calibration_points,
                        if reply.calibration_points == 1 {
                            ""
                        } else {
                            "s"
                        }
                    )
                } else {
                    "the circuit did not report its calibration points".to_owned()
                };
                let text = match result {
                    Ok(()) => format!(
                        "calibrated {step}: {circuit}; recorded {} in {}",
                        utc(now_unix_s),
                        self.record_path.display()
                    ),
                    Err(e) => {
                        answer.accepted = 0;
                        format!(
                            "calibrated {step} ({circuit}), but the calibration record was NOT \
                             updated, so its date is not kept: {e}"
                        )
                    }
                };
                answer.message = FixedStr::new(&with_node_text(text, node_text));
            }
            (Some(ProbeAction::ClearCalibration), Some(q)) => {
                let result = self.update_record(|r| r.clear(q.key()));
                let text = match result {
                    Ok(()) => format!(
                        "cleared {}'s calibration; removed from {}",
                        q.key(),
                        self.record_path.display()
                    ),
                    Err(e) => {
                        answer.accepted = 0;
                        format!(
                            "cleared {}'s calibration on the circuit, but the calibration \
                             record was NOT updated and still shows the old one: {e}",
                            q.key()
                        )
                    }
                };
                answer.message = FixedStr::new(&with_node_text(text, node_text));
            }
            _ => {}
        }
        answer
    }

    /// Loads the record, changes it, writes it back whole; a record that does not parse is
    /// left as it is (writing over it would lose the other circuits' dates).
    fn update_record(&mut self, change: impl FnOnce(&mut ProbeCalibrations)) -> Result<(), String> {
        let result = ProbeCalibrations::load(&self.record_path).and_then(|mut r| {
            change(&mut r);
            r.save(&self.record_path)
        });
        result.map_err(|e| {
            self.stats.record_failures += 1;
            tracing::error!("probe calibration record not updated: {e}");
            e.to_string()
        })
    }
}

/// `text`, then the node's own words in parentheses when it gave any.
fn with_node_text(text: String, node_text: &str) -> String {
    if node_text.is_empty() {
        text
    } else {
        format!("{text} (node: {node_text})")
    }
}

/// A reply to `request` saying `message`.
fn reply_to(request: &ProbeRequest, accepted: bool, message: &str) -> ProbeReply {
    ProbeReply {
        request_id: request.request_id,
        accepted: u8::from(accepted),
        calibration_points: u8::MAX,
        quantity: request.quantity,
        message: FixedStr::new(message),
        ..Default::default()
    }
}

/// A request as the operator typed it (`calibrate ph mid 7`, `read`, `clear ec`).
fn what(request: &ProbeRequest) -> String {
    let q = request.quantity.get();
    match (request.action.get(), q) {
        (Some(ProbeAction::List), _) => "list".to_owned(),
        (Some(ProbeAction::Read), Some(q)) => format!("read {}", q.key()),
        (Some(ProbeAction::Read), None) => "read".to_owned(),
        (Some(ProbeAction::Calibrate), Some(q)) => match request.point.get() {
            Some(p) => format!("calibrate {}", points::describe(q, p, request.value)),
            None => format!("calibrate {}", q.key()),
        },
        (Some(ProbeAction::ClearCalibration), Some(q)) => format!("clear {}", q.key()),
        _ => format!("action {}", request.action.0),
    }
}

/// The probe key a line of the node's list or read starts with (`ph: …`, `ec …`).
fn line_key(line: &str) -> Option<&'static str> {
    let word = line
        .split(|c: char| c.is_whitespace() || c == ':' || c == ',')
        .next()?;
    points::probe(&word.to_ascii_lowercase()).map(Quantity::key)
}

/// `unix_s` as `2026-12-20 09:14 UTC`.
fn utc(unix_s: u64) -> String {
    let dt = pipebot_config::probe_record::datetime(unix_s);
    match (dt.date, dt.time) {
        (Some(d), Some(t)) => format!(
            "{:04}-{:02}-{:02} {:02}:{:02} UTC",
            d.year, d.month, d.day, t.hour, t.minute
        ),
        _ => dt.to_string(),
    }
}

/// When circuit `c` was last calibrated, as [`utc`] writes it (shown in UTC whatever offset
/// the file was written with; the file's own text when it is no UTC date-time).
fn calibrated_at(c: &pipebot_config::probe_record::CircuitCalibration) -> String {
    pipebot_config::probe_record::unix_s(&c.calibrated)
        .map_or_else(|| c.calibrated.to_string(), utc)
}

/// "today", "1 day ago", "12 days ago".
fn age(days: u32) -> String {
    match days {
        0 => "today".to_owned(),
        1 => "1 day ago".to_owned(),
        d => format!("{d} days ago"),
    }
}

/// The node's list with each probe line's calibration date and age from `record` appended
/// (`ph … 3 points, calibrated 2026-12-20 09:14 UTC, 4 days ago`), at `now_unix_s`; a
/// calibration older than `max_age_days` is called stale. Written short (the date alone and
/// the age in days) when the full form does not fit a reply, and never cut without saying so.
pub fn merge_dates(
    node_text: &str,
    record: Result<&ProbeCalibrations, String>,
    now_unix_s: u64,
    max_age_days: u32,
) -> String {
    let record = match record {
        Ok(r) => r,
        Err(e) => {
            return fit(format!(
                "{node_text}\ncalibration record unreadable, no dates shown: {e}"
            ));
        }
    };
    let suffix = |key: &str, short: bool| -> String {
        let Some(c) = record.circuits.get(key) else {
            return if short {
                ", no cal. record"
            } else {
                ", no calibration on record"
            }
            .to_owned();
        };
        let when = if short {
            calibrated_at(c).chars().take(10).collect()
        } else {
            calibrated_at(c)
        };
        match record.age_days(key, now_unix_s) {
            Some(d) => {
                let stale = if d > max_age_days { ", STALE" } else { "" };
                if short {
                    format!(", cal. {when}, {d} d{stale}")
                } else {
                    format!(", calibrated {when}, {}{stale}", age(d))
                }
            }
            None => format!(", last step {when}, no points"),
        }
    };
    let build = |short: bool| -> String {
        node_text
            .lines()
            .map(|l| match line_key(l) {
                Some(k) => format!("{l}{}", suffix(k, short)),
                None => l.to_owned(),
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let long = build(false);
    if long.len() <= MESSAGE_CAPACITY {
        return long;
    }
    fit(build(true))
}

/// `text` cut to a reply's capacity with a visible mark when it does not fit.
fn fit(text: String) -> String {
    if text.len() <= MESSAGE_CAPACITY {
        return text;
    }
    const MARK: &str = " [cut: reply full]";
    let mut end = MESSAGE_CAPACITY - MARK.len();
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}{MARK}", &text[..end])
}

#[cfg(test)]
mod tests;
