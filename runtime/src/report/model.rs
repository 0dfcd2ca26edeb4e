//! What the report says about one recording, worked out from its messages: the mission's
//! summary, the measurements by position, the alarms and faults in time order, the probes'
//! calibration state and the traces against time.

use std::collections::BTreeMap;

use pipebot_msgs::{
    ComponentState, MEAS_FLAG_CAL_STALE, MEAS_FLAG_FAULTS_SEEN, MEAS_FLAG_NO_READING,
    MEAS_FLAG_NOT_CALIBRATED, MEAS_FLAG_OUT_OF_CAL_RANGE, MEAS_FLAG_SETTLED,
    MEAS_FLAG_TEMP_COMPENSATED, MEAS_FLAG_TIMED_OUT, MissionState, MissionStatus, ProbeStatus,
    Quantity, SafetyMode, SafetyReason,
};

use super::load::Loaded;

/// `Measurement::calibration_age_days` of a probe never calibrated (or one that does not
/// calibrate, the pressure).
pub const NEVER_CALIBRATED_DAYS: u16 = u16::MAX;

/// `ProbeReading::calibration_points` before the circuit was asked (`Cal,?`).
pub const CAL_POINTS_UNKNOWN: u8 = u8::MAX;

/// Successive wheel samples further apart than this, s, are a gap in the energy integral
/// (counted), not one long step at the last power.
pub const ENERGY_GAP_S: f64 = 1.0;

/// The `MEAS_FLAG_*` bits and the words the report prints for them, in bit order.
pub const FLAG_WORDS: [(u16, &str); 8] = [
    (MEAS_FLAG_SETTLED, "settled"),
    (MEAS_FLAG_TIMED_OUT, "timed out"),
    (MEAS_FLAG_OUT_OF_CAL_RANGE, "out of calibration range"),
    (MEAS_FLAG_CAL_STALE, "calibration stale"),
    (MEAS_FLAG_NOT_CALIBRATED, "not calibrated"),
    (MEAS_FLAG_TEMP_COMPENSATED, "temperature compensated"),
    (MEAS_FLAG_NO_READING, "no reading"),
    (MEAS_FLAG_FAULTS_SEEN, "faults seen"),
];

/// The words of `flags` (unknown bits as `bit N`), in bit order.
pub fn flag_words(flags: u16) -> Vec<String> {
    let mut w: Vec<String> = FLAG_WORDS
        .iter()
        .filter(|(bit, _)| flags & bit != 0)
        .map(|(_, word)| (*word).to_owned())
        .collect();
    let known = FLAG_WORDS.iter().fold(0, |a, (b, _)| a | b);
    for bit in 0..16 {
        if flags & !known & (1 << bit) != 0 {
            w.push(format!("bit {bit}"));
        }
    }
    w
}

/// A quantity's name as a person reads it.
pub fn quantity_title(q: Quantity) -> &'static str {
    match q {
        Quantity::Ph => "pH",
        Quantity::Orp => "ORP",
        Quantity::Conductivity => "Conductivity (EC)",
        Quantity::DissolvedOxygen => "Dissolved oxygen",
        Quantity::Temperature => "Temperature",
        Quantity::Pressure => "Pressure",
    }
}

/// Unix seconds of an RFC 3339 UTC time as the recorder writes it (`2026-12-13T14:07:04Z`);
/// `None` for anything else.
pub fn parse_utc(text: &str) -> Option<i64> {
    let b = text.as_bytes();
    if b.len() != 20 || b[4] != b'-' || b[7] != b'-' || b[10] != b'T' || b[19] != b'Z' {
        return None;
    }
    let num = |r: std::ops::Range<usize>| -> Option<i64> {
        let s = text.get(r)?;
        s.bytes()
            .all(|c| c.is_ascii_digit())
            .then(|| s.parse().ok())?
    };
    let (y, m, d) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (hh, mm, ss) = (num(11..13)?, num(14..16)?, num(17..19)?);
    if !(1..=12).contains(&m) || !(1..=31).contains(&d) || hh > 23 || mm > 59 || ss > 60 {
        return None;
    }
    // Howard Hinnant's days-from-civil, the inverse of the recorder's formatting.
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some(days * 86_400 + hh * 3600 + mm * 60 + ss)
}

/// Unix seconds as `2026-12-13 14:07:04 UTC` (`None` before 1970).
pub fn utc_text(unix_s: f64) -> Option<String> {
    if !(0.0..1e12).contains(&unix_s) {
        return None;
    }
    let t = pipebot_recorder::utc_from_unix(unix_s as u64);
    Some(format!("{} {} UTC", &t[..10], &t[11..19]))
}

/// One measurement of one quantity at one stop.
#[derive(Debug, Clone)]
pub struct Row {
    /// Mission it belongs to.
    pub mission_id: u32,
    /// Configuration index of the stop (the configuration count: B).
    pub config_index: u32,
    /// The configuration's name on the route map (may be empty).
    pub config_name: String,
    /// Estimated arc length of the stop, m from A.
    pub arc_length_m: f64,
    /// Its standard deviation, m.
    pub std_m: f64,
    /// The quantity (`None`: a code this build does not know, `quantity_code`).
    pub quantity: Option<Quantity>,
    /// The raw quantity code.
    pub quantity_code: u8,
    /// The value in the quantity's unit (meaningless with `no reading`).
    pub value: f64,
    /// `MEAS_FLAG_*` bits.
    pub flags: u16,
    /// Time from the dwell's start to the settled window's end (or the timeout), s.
    pub settling_s: f64,
    /// Valid readings in the window.
    pub samples: u16,
    /// Days since the probe's calibration ([`NEVER_CALIBRATED_DAYS`]: never).
    pub calibration_age_days: u16,
    /// When the measurement ended, host monotonic ns.
    pub stamp_ns: u64,
    /// When it ended, UTC text (`None` without the recording's start time).
    pub utc: Option<String>,
    /// The probe's calibration date worked back from the age (`None`: never, or no date).
    pub calibration_date: Option<String>,
}

impl Row {
    /// Whether the value means anything (the probe gave at least one valid reading).
    pub fn has_value(&self) -> bool {
        self.flags & MEAS_FLAG_NO_READING == 0 && self.value.is_finite()
    }

    /// The quantity's short key (`ec`, …; `quantity N` for an unknown code).
    pub fn quantity_key(&self) -> String {
        self.quantity.map_or_else(
            || format!("quantity {}", self.quantity_code),
            |q| q.key().to_owned(),
        )
    }

    /// The unit of the value (empty for an unknown quantity).
    pub fn unit(&self) -> &'static str {
        self.quantity.map_or("", Quantity::unit)
    }

    /// The stop's label: `CT3 (T1)`, `B`, or the index.
    pub fn stop_label(&self, config_count: Option<u32>) -> String {
        let base = if config_count == Some(self.config_index) {
            "B".to_owned()
        } else {
            format!("CT{}", u64::from(self.config_index) + 1)
        };
        if self.config_name.is_empty() {
            base
        } else {
            format!("{base} ({})", self.config_name)
        }
    }
}

/// How much an event matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// A change worth knowing (a mission state, a mode back to normal).
    Info,
    /// Something degraded: a probe fault, a recovery, a component degraded.
    Warning,
    /// An alarm or a failure: the operator has to act.
    Alarm,
}

impl Severity {
    /// The word shown.
    pub fn name(self) -> &'static str {
        match self {
            Severity::Info => "info",
            Severity::Warning => "warning",
            Severity::Alarm => "alarm",
        }
    }
}

/// One entry of the timeline.
#[derive(Debug, Clone)]
pub struct Event {
    /// Time from the report's time origin, s.
    pub t_s: f64,
    /// UTC text, when the recording's start is known.
    pub utc: Option<String>,
    /// Where it comes from: `safety`, `mission`, `heartbeat <component>`, `probe <key>`.
    pub source: String,
    /// What happened.
    pub what: String,
    /// How much it matters.
    pub severity: Severity,
}

/// One probe's state over the recording.
#[derive(Debug, Clone)]
pub struct Probe {
    /// Which probe.
    pub quantity: Quantity,
    /// Readings seen (`pipebot/probe/reading`).
    pub readings: u64,
    /// Faulty readings by status name.
    pub faults: BTreeMap<&'static str, u64>,
    /// The first fault's detail.
    pub first_fault: Option<String>,
    /// Calibration points the circuit last reported (`None`: not asked, or no readings).
    pub calibration_points: Option<u8>,
    /// The calibration age the measurements give, days (`None`: no measurement;
    /// `Some(NEVER_CALIBRATED_DAYS)`: never calibrated).
    pub calibration_age_days: Option<u16>,
    /// The calibration's date worked back from the age against the measurement's date.
    pub calibration_date: Option<String>,
    /// Whether a measurement said the calibration is stale.
    pub stale: bool,
    /// Whether a measurement said the probe is not calibrated.
    pub not_calibrated: bool,
    /// Measurements of it.
    pub measurements: u64,
}

impl Probe {
    fn new(quantity: Quantity) -> Self {
        Probe {
            quantity,
            readings: 0,
            faults: BTreeMap::new(),
            first_fault: None,
            calibration_points: None,
            calibration_age_days: None,
            calibration_date: None,
            stale: false,
            not_calibrated: false,
            measurements: 0,
        }
    }
}

/// `value` as the report prints it: the decimals the circuit resolves (EC to 1 µS/cm, pH to
/// 0.01, …).
pub fn format_value(q: Option<Quantity>, value: f64) -> String {
    let decimals = match q {
        Some(Quantity::Conductivity) => 0,
        Some(Quantity::Orp | Quantity::Pressure) => 1,
        Some(_) => 2,
        None => 3,
    };
    format!("{value:.decimals$}")
}

/// The energy the motors drew.
#[derive(Debug, Clone, Copy)]
pub struct Energy {
    /// ∫ Σ |applied voltage × current| dt over the three motors, Wh.
    pub motor_wh: f64,
    /// Wheel samples whose current was measured (the rest estimated from the motor model).
    pub measured: u64,
    /// Wheel samples used.
    pub samples: u64,
    /// Battery voltage at the first and the last wheel sample, V.
    pub battery_v: (f64, f64),
    /// Gaps longer than [`ENERGY_GAP_S`] left out of the integral.
    pub gaps: u64,
}

/// The mission's headline figures.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// The mission reported (the last one in the recording; 0 before any started).
    pub mission_id: Option<u32>,
    /// Other missions seen in the recording.
    pub other_missions: Vec<u32>,
    /// The route map the configuration in the recording names (`route.map`).
    pub route_in_config: Option<String>,
    /// `started_utc` of the recording's metadata, as written.
    pub started_utc: Option<String>,
    /// The robot that recorded it (`robot` of the metadata: `robot.id` or its host name).
    pub robot: Option<String>,
    /// Mission time, s (the last status's `elapsed_s`).
    pub duration_s: Option<f64>,
    /// Sum of |Δ arc length| of the poses during the mission, m.
    pub distance_m: Option<f64>,
    /// Farthest arc length reached, m.
    pub farthest_m: Option<f64>,
    /// The route's length to B's stop as the navigator reported it, m.
    pub route_length_m: Option<f64>,
    /// Configurations on the route, as the navigator reported them.
    pub config_count: Option<u32>,
    /// Stops made.
    pub stops_done: Option<u32>,
    /// The motors' energy.
    pub energy: Option<Energy>,
    /// The final state's name.
    pub outcome: Option<String>,
    /// The final status's detail.
    pub outcome_detail: String,
}

/// A series against time: (s from the time origin, value).
pub type Trace = Vec<(f64, f64)>;

/// The traces against time.
#[derive(Debug, Clone, Default)]
pub struct Traces {
    /// φ, degrees (`pipebot/attitude`).
    pub phi_deg: Trace,
    /// ψ, degrees.
    pub psi_deg: Trace,
    /// Speed along the pipe, m/s.
    pub speed_m_s: Trace,
    /// Where the speed comes from.
    pub speed_source: &'static str,
    /// Line pressure, kPa (`pipebot/pressure`, valid samples).
    pub pressure_kpa: Trace,
}

/// What the report shows of one recording.
#[derive(Debug, Clone)]
pub struct Inspection {
    /// The recording's file name, as the columns are headed.
    pub label: String,
    /// Its path, as given.
    pub path: String,
    /// The headline figures.
    pub summary: Summary,
    /// The measurements, by arc length.
    pub rows: Vec<Row>,
    /// The alarms, faults and state changes, in time order.
    pub events: Vec<Event>,
    /// Each probe seen, by quantity code.
    pub probes: BTreeMap<u8, Probe>,
    /// The traces against time.
    pub traces: Traces,
    /// Problems met while reading, one line each.
    pub warnings: Vec<String>,
    /// Time origin of the traces and the timeline: the mission's start, host monotonic ns.
    pub t0_ns: u64,
}

/// Clock of the recording: host monotonic stamps to UTC, from the metadata's start time
/// taken as the first message's stamp (the recorder writes `started_utc` as it opens the
/// file; its first sample follows within its first poll, so the error is about a second).
struct Clock {
    first_ns: u64,
    started_unix: Option<i64>,
}

impl Clock {
    fn unix(&self, stamp_ns: u64) -> Option<f64> {
        let dt = (stamp_ns as f64 - self.first_ns as f64) / 1e9;
        self.started_unix.map(|s| s as f64 + dt)
    }
    fn utc(&self, stamp_ns: u64) -> Option<String> {
        self.unix(stamp_ns).and_then(utc_text)
    }
}

fn seconds(stamp_ns: u64, t0_ns: u64) -> f64 {
    (stamp_ns as f64 - t0_ns as f64) / 1e9
}

/// `route.map` of the effective configuration the recorder wrote into the metadata.
fn route_in_config(config: Option<&str>) -> Option<String> {
    let v: toml::Table = toml::from_str(config?).ok()?;
    let map = v.get("route")?.get("map")?.as_str()?;
    (!map.is_empty()).then(|| map.to_owned())
}

/// The statuses of the mission the report is about: the last mission id seen (0 only when
/// no mission ever started).
fn mission_statuses(all: &[MissionStatus]) -> (Option<u32>, Vec<&MissionStatus>, Vec<u32>) {
    let mut ids: Vec<u32> = all
        .iter()
        .map(|m| m.mission_id)
        .filter(|&i| i != 0)
        .collect();
    ids.dedup();
    let mut distinct = ids.clone();
    distinct.sort_unstable();
    distinct.dedup();
    let Some(&id) = ids.last() else {
        return (all.first().map(|_| 0), all.iter().collect(), Vec::new());
    };
    distinct.retain(|&i| i != id);
    (
        Some(id),
        all.iter().filter(|m| m.mission_id == id).collect(),
        distinct,
    )
}

/// Works out what the report shows of the recording `l`.
pub fn inspection(l: &Loaded) -> Inspection {
    let first_ns = l.first_stamp_ns.unwrap_or(0);
    let started_utc = l.plot.started_utc().map(str::to_owned);
    // A rotated recording's later files carry the first file's `started_utc`: their first
    // stamp is not that time, so their samples get no UTC time.
    let later_segment = l.plot.metadata("segment").filter(|s| *s != "1");
    let clock = Clock {
        first_ns,
        started_unix: started_utc
            .as_deref()
            .and_then(parse_utc)
            .filter(|_| later_segment.is_none()),
    };
    let (mission_id, statuses, other_missions) = mission_statuses(&l.mission);
    // The mission's start: its first status's stamp less its elapsed time.
    let start_ns = statuses
        .iter()
        .find(|m| m.state.get().is_some_and(|s| s != MissionState::Idle))
        .map(|m| {
            let back = if m.elapsed_s.is_finite() && m.elapsed_s >= 0.0 {
                (m.elapsed_s * 1e9) as u64
            } else {
                0
            };
            m.header.stamp_ns.saturating_sub(back).max(first_ns)
        });
    let t0_ns = start_ns.unwrap_or(first_ns);
    let end_ns = statuses
        .last()
        .map(|m| m.header.stamp_ns)
        .or(l.last_stamp_ns)
        .unwrap_or(t0_ns);
    let in_mission = |t: u64| statuses.is_empty() || (t >= t0_ns && t <= end_ns);

    let mut summary = Summary {
        mission_id,
        other_missions,
        route_in_config: route_in_config(l.plot.metadata("config")),
        started_utc,
        robot: l.plot.metadata("robot").map(str::to_owned),
        ..Summary::default()
    };
    if let Some(last) = statuses.last() {
        summary.duration_s = last.elapsed_s.is_finite().then_some(last.elapsed_s);
        summary.route_length_m = last
            .route_length_m
            .is_finite()
            .then_some(last.route_length_m);
        summary.config_count = Some(last.config_count);
        summary.stops_done = Some(last.stops_done);
        summary.outcome = Some(last.state.get().map_or_else(
            || format!("unknown ({})", last.state.0),
            |s| s.name().to_owned(),
        ));
        summary.outcome_detail = last.detail.as_str().to_owned();
    }
    // Distance: every move along the pipe counts, back-offs of a recovery included.
    let poses: Vec<f64> = l
        .poses
        .iter()
        .filter(|(t, s)| in_mission(*t) && s.is_finite())
        .map(|p| p.1)
        .collect();
    if !poses.is_empty() {
        summary.distance_m = Some(poses.windows(2).map(|w| (w[1] - w[0]).abs()).sum());
        summary.farthest_m = poses.iter().copied().reduce(f64::max);
    }
    summary.energy = energy(l, &in_mission);

    let mut rows: Vec<Row> = l
        .measurements
        .iter()
        .map(|m| {
            let utc_unix = clock.unix(m.header.stamp_ns);
            let age = m.calibration_age_days;
            Row {
                mission_id: m.mission_id,
                config_index: m.config_index,
                config_name: m.config_name.as_str().to_owned(),
                arc_length_m: m.arc_length_m,
                std_m: m.std_m,
                quantity: m.quantity.get(),
                quantity_code: m.quantity.0,
                value: m.value,
                flags: m.flags,
                settling_s: f64::from(m.settling_s),
                samples: m.samples,
                calibration_age_days: age,
                stamp_ns: m.header.stamp_ns,
                utc: utc_unix.and_then(utc_text),
                calibration_date: (age != NEVER_CALIBRATED_DAYS)
                    .then_some(())
                    .and(utc_unix)
                    .and_then(|u| utc_text(u - f64::from(age) * 86_400.0))
                    .map(|t| t[..10].to_owned()),
            }
        })
        .collect();
    rows.sort_by(|a, b| {
        a.arc_length_m
            .total_cmp(&b.arc_length_m)
            .then(a.quantity_code.cmp(&b.quantity_code))
            .then(a.stamp_ns.cmp(&b.stamp_ns))
    });

    let mut events = Vec::new();
    let mut push = |stamp: u64, source: String, what: String, severity: Severity| {
        events.push(Event {
            t_s: seconds(stamp, t0_ns),
            utc: clock.utc(stamp),
            source,
            what,
            severity,
        });
    };
    safety_events(l, &mut push);
    let mut last_state = None;
    for m in &statuses {
        let state = m.state.get();
        if state == last_state {
            continue;
        }
        last_state = state;
        let name = state.map_or_else(|| format!("unknown ({})", m.state.0), |s| s.name().into());
        let sev = match state {
            Some(MissionState::Failed) => Severity::Alarm,
            Some(MissionState::Aborted | MissionState::Returned) => Severity::Warning,
            None => Severity::Warning,
            _ => Severity::Info,
        };
        let detail = m.detail.as_str();
        let what = if detail.is_empty() {
            format!(
                "mission {}: {name} at {:.2} m",
                m.mission_id, m.arc_length_m
            )
        } else {
            format!(
                "mission {}: {name} at {:.2} m: {detail}",
                m.mission_id, m.arc_length_m
            )
        };
        push(m.header.stamp_ns, "mission".into(), what, sev);
    }
    heartbeat_events(l, &mut push);
    let probes = probes(l, &rows, &mut push);
    events.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));

    let series = |id: &str| -> Trace {
        l.plot
            .series(id)
            .map(|s| {
                s.points
                    .iter()
                    .filter(|p| in_mission(p.0))
                    .map(|&(t, v)| (seconds(t, t0_ns), v))
                    .collect()
            })
            .unwrap_or_default()
    };
    let (speed_m_s, speed_source) = match series("speed_localizer") {
        s if !s.is_empty() => (s, "the localizer's estimate (pipebot/pose speed_m_s)"),
        _ => (
            series("speed_odometry"),
            "the wheel odometry (pipebot/controller/status speed_m_s)",
        ),
    };
    let traces = Traces {
        phi_deg: series("phi"),
        psi_deg: series("psi"),
        speed_m_s,
        speed_source,
        pressure_kpa: l
            .pressure
            .iter()
            .filter(|p| p.status.get() == Some(ProbeStatus::Ok) && in_mission(p.header.stamp_ns))
            .map(|p| (seconds(p.header.stamp_ns, t0_ns), p.pressure_kpa))
            .collect(),
    };
    let mut warnings = l.warnings();
    if let Some(seg) = later_segment {
        warnings.push(format!(
            "file {seg} of a rotated recording: its started_utc is the first file's, so no UTC \
             times are given for its samples"
        ));
    }
    if !summary.other_missions.is_empty() {
        warnings.push(format!(
            "the recording holds other missions too ({}); the summary is of mission {}",
            summary
                .other_missions
                .iter()
                .map(u32::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            mission_id.unwrap_or(0)
        ));
    }
    let label = l.path.file_name().map_or_else(
        || l.path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    Inspection {
        label,
        path: l.path.display().to_string(),
        summary,
        rows,
        events,
        probes,
        traces,
        warnings,
        t0_ns,
    }
}

fn energy(l: &Loaded, in_mission: &dyn Fn(u64) -> bool) -> Option<Energy> {
    let w: Vec<_> = l
        .wheels
        .iter()
        .filter(|w| in_mission(w.header.stamp_ns))
        .collect();
    let (first, last) = (w.first()?, w.last()?);
    let mut e = Energy {
        motor_wh: 0.0,
        measured: w.iter().filter(|w| w.current_measured != 0).count() as u64,
        samples: w.len() as u64,
        battery_v: (f64::from(first.battery_v), f64::from(last.battery_v)),
        gaps: 0,
    };
    let mut joules = 0.0;
    for pair in w.windows(2) {
        let dt = seconds(pair[1].header.stamp_ns, pair[0].header.stamp_ns);
        if !(dt > 0.0 && dt <= ENERGY_GAP_S) {
            e.gaps += u64::from(dt > ENERGY_GAP_S);
            continue;
        }
        let p: f64 = (0..3)
            .map(|i| f64::from(pair[0].applied_v[i]) * f64::from(pair[0].current_a[i]))
            .filter(|p| p.is_finite())
            .map(f64::abs)
            .sum();
        joules += p * dt;
    }
    e.motor_wh = joules / 3600.0;
    Some(e)
}

fn safety_events(l: &Loaded, push: &mut impl FnMut(u64, String, String, Severity)) {
    let mut last: Option<(u8, u16, u8)> = None;
    for s in &l.safety {
        let key = (s.mode.0, s.reason, s.alarm);
        if last == Some(key) {
            continue;
        }
        let alarm_was = last.is_some_and(|k| k.2 != 0);
        last = Some(key);
        let mode = s.mode.get().map_or_else(
            || format!("unknown ({})", s.mode.0),
            |m| m.name().to_owned(),
        );
        let reason = u8::try_from(s.reason)
            .ok()
            .and_then(SafetyReason::from_u8)
            .map_or_else(|| format!("reason {}", s.reason), |r| r.name().to_owned());
        let detail = s.detail.as_str();
        let at = if s.position_m.is_finite() {
            format!(" at {:.2} m", s.position_m)
        } else {
            String::new()
        };
        let (sev, head) = if s.alarm != 0 {
            (Severity::Alarm, "alarm raised: ")
        } else if alarm_was {
            (Severity::Info, "alarm cleared: ")
        } else {
            match s.mode.get() {
                Some(SafetyMode::Normal | SafetyMode::Starting) => (Severity::Info, ""),
                _ => (Severity::Warning, ""),
            }
        };
        let detail = if detail.is_empty() {
            String::new()
        } else {
            format!(": {detail}")
        };
        push(
            s.header.stamp_ns,
            "safety".into(),
            format!("{head}{mode} ({reason}){at}{detail}"),
            sev,
        );
    }
}

fn heartbeat_events(l: &Loaded, push: &mut impl FnMut(u64, String, String, Severity)) {
    let mut last: BTreeMap<String, (u8, u32)> = BTreeMap::new();
    for h in &l.heartbeats {
        let name = h.component.as_str().to_owned();
        let state = h.state.get();
        let prev = last.insert(name.clone(), (h.state.0, h.restarts));
        let sev = match state {
            Some(ComponentState::Failed) => Severity::Alarm,
            Some(ComponentState::Degraded) | None => Severity::Warning,
            _ => Severity::Info,
        };
        let state_name =
            state.map_or_else(|| format!("unknown ({})", h.state.0), |s| s.name().into());
        let what = match prev {
            // A component's first beat: news only when it is not starting or running.
            None if matches!(
                state,
                Some(ComponentState::Starting | ComponentState::Running)
            ) =>
            {
                continue;
            }
            None => format!("{name}: {state_name}"),
            Some((_, restarts)) if h.restarts > restarts => {
                format!("{name}: restarted ({} restarts), {state_name}", h.restarts)
            }
            Some((code, _)) if code != h.state.0 => {
                // Starting → Running is the normal start, not news.
                if code == ComponentState::Starting as u8 && state == Some(ComponentState::Running)
                {
                    continue;
                }
                let from = ComponentState::from_u8(code).map_or("unknown", ComponentState::name);
                format!("{name}: {from} → {state_name}")
            }
            Some(_) => continue,
        };
        let sev = if prev.is_some_and(|p| h.restarts > p.1) {
            sev.max(Severity::Warning)
        } else {
            sev
        };
        push(h.header.stamp_ns, format!("heartbeat {name}"), what, sev);
    }
}

fn probes(
    l: &Loaded,
    rows: &[Row],
    push: &mut impl FnMut(u64, String, String, Severity),
) -> BTreeMap<u8, Probe> {
    let mut probes: BTreeMap<u8, Probe> = BTreeMap::new();
    let mut first_fault: BTreeMap<(u8, &'static str), (u64, String)> = BTreeMap::new();
    for r in &l.readings {
        let Some(q) = r.quantity.get() else { continue };
        let p = probes.entry(q as u8).or_insert_with(|| Probe::new(q));
        p.readings += 1;
        if r.calibration_points != CAL_POINTS_UNKNOWN {
            p.calibration_points = Some(r.calibration_points);
        }
        let status = r.status.get();
        if status == Some(ProbeStatus::Ok) {
            continue;
        }
        let name = status.map_or("unknown status", ProbeStatus::name);
        *p.faults.entry(name).or_default() += 1;
        let detail = r.detail.as_str().to_owned();
        if p.first_fault.is_none() {
            p.first_fault = Some(format!("{name}: {detail}"));
        }
        first_fault
            .entry((q as u8, name))
            .or_insert((r.header.stamp_ns, detail));
    }
    for ((code, name), (stamp, detail)) in first_fault {
        let Some(q) = Quantity::from_u8(code) else {
            continue;
        };
        let n = probes
            .get(&code)
            .and_then(|p| p.faults.get(name))
            .copied()
            .unwrap_or(0);
        let detail = if detail.is_empty() {
            String::new()
        } else {
            format!(": {detail}")
        };
        push(
            stamp,
            format!("probe {}", q.key()),
            format!("{} probe: {name} (first of {n}){detail}", quantity_title(q)),
            Severity::Warning,
        );
    }
    for r in rows {
        let Some(q) = r.quantity else { continue };
        let p = probes.entry(q as u8).or_insert_with(|| Probe::new(q));
        p.measurements += 1;
        p.calibration_age_days = Some(r.calibration_age_days);
        p.calibration_date.clone_from(&r.calibration_date);
        p.stale |= r.flags & MEAS_FLAG_CAL_STALE != 0;
        p.not_calibrated |= r.flags & MEAS_FLAG_NOT_CALIBRATED != 0;
    }
    probes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_parses_back_what_the_recorder_writes() {
        for secs in [0u64, 951_782_400, 1_797_170_824, 4_102_444_799] {
            let text = pipebot_recorder::utc_from_unix(secs);
            assert_eq!(parse_utc(&text), Some(secs as i64), "{text}");
        }
        for bad in [
            "",
            "2026-12-13 14:07:04Z",
            "2026-13-13T14:07:04Z",
            "2026-12-13T14:07:0xZ",
        ] {
            assert_eq!(parse_utc(bad), None, "{bad}");
        }
        assert_eq!(
            utc_text(1_797_170_824.4).as_deref(),
            Some("2026-12-13 14:07:04 UTC")
        );
        assert_eq!(utc_text(-1.0), None);
    }

    #[test]
    fn every_flag_has_its_word_and_unknown_bits_are_named() {
        assert_eq!(flag_words(0), Vec::<String>::new());
        assert_eq!(
            flag_words(MEAS_FLAG_SETTLED | MEAS_FLAG_TEMP_COMPENSATED),
            ["settled", "temperature compensated"]
        );
        let all = FLAG_WORDS.iter().fold(0, |a, (b, _)| a | b);
        assert_eq!(flag_words(all).len(), 8);
        assert_eq!(flag_words(1 << 12), ["bit 12"]);
    }

    #[test]
    fn the_route_comes_from_the_recorded_configuration() {
        assert_eq!(
            route_in_config(Some("[route]\nmap = \"/etc/pipebot/routes/main.toml\"\n")),
            Some("/etc/pipebot/routes/main.toml".into())
        );
        assert_eq!(route_in_config(Some("[route]\nmap = \"\"\n")), None);
        assert_eq!(route_in_config(Some("not toml [")), None);
        assert_eq!(route_in_config(None), None);
    }
}
