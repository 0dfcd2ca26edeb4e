//! What `pipebot top` shows, as plain data: one snapshot of the bus gathered by
//! [`super::gather`], rendered by [`super::view`] (the terminal UI) and [`super::text`]
//! (`--once`). The wording of every field lives here, so both show the same thing.

use pipebot_msgs::{
    ComponentState, ConfigKind, ControllerStatus, LinkState, LinkStats, LocalizerState,
    MissionState, MissionStatus, PoseEstimate, RecoveryStep, SafetyMode, SafetyReason, SafetyState,
};

/// Age of a sample beyond which a topic that still has publishers counts as silent, s.
pub const STALE_S: f64 = 2.0;

/// How a pipebot topic looks on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Presence {
    /// No service of that name exists (nobody ever published or subscribed).
    Absent,
    /// The service exists with a payload layout other than this build's (type name given).
    Incompatible(String),
    /// The service exists with this build's layout.
    Present {
        /// Publishers connected.
        publishers: usize,
        /// Subscribers connected, `pipebot top` itself not counted.
        subscribers: usize,
    },
}

/// One row of the topic table.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicRow {
    /// Service name, e.g. `pipebot/imu`.
    pub name: &'static str,
    /// Whether and how the service exists.
    pub presence: Presence,
    /// Samples per second over the window, judged from the samples' own stamps (`None`:
    /// fewer than two samples in the window).
    pub rate_hz: Option<f64>,
    /// Host monotonic time minus the stamp of the newest sample seen, s (`None`: none seen).
    pub age_s: Option<f64>,
    /// Samples received since `top` attached.
    pub received: u64,
    /// Samples lost before `top` read them (gaps in the publishers' sequence numbers).
    pub lost: u64,
}

impl TopicRow {
    /// A row for a topic not seen on the bus.
    pub fn absent(name: &'static str) -> Self {
        Self {
            name,
            presence: Presence::Absent,
            rate_hz: None,
            age_s: None,
            received: 0,
            lost: 0,
        }
    }

    /// Publishers connected (0 when absent or incompatible).
    pub fn publishers(&self) -> usize {
        match self.presence {
            Presence::Present { publishers, .. } => publishers,
            _ => 0,
        }
    }
}

/// One component, from its heartbeats.
#[derive(Debug, Clone, PartialEq)]
pub struct ComponentRow {
    /// Component name as the supervisor knows it.
    pub name: String,
    /// Life-cycle state of its last heartbeat (`None`: a code this build does not know).
    pub state: Option<ComponentState>,
    /// Times the supervisor restarted it.
    pub restarts: u32,
    /// Age of its last heartbeat, s.
    pub age_s: f64,
}

/// Everything `pipebot top` shows at one instant.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Snapshot {
    /// Where the bus is, e.g. `/run/pipebot/bus (prefix pipebot_)`.
    pub bus: String,
    /// Window the rates are judged over, s.
    pub window_s: f64,
    /// Every pipebot topic, in `topics::ALL` order.
    pub topics: Vec<TopicRow>,
    /// Last serial-link statistics.
    pub link: Option<LinkStats>,
    /// Last safety state of the watchdog.
    pub safety: Option<SafetyState>,
    /// Last controller status.
    pub controller: Option<ControllerStatus>,
    /// Last position estimate.
    pub pose: Option<PoseEstimate>,
    /// Last mission status.
    pub mission: Option<MissionStatus>,
    /// Components seen beating, by name.
    pub components: Vec<ComponentRow>,
}

/// How serious a line is (the UI colours it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Nominal.
    Ok,
    /// Worth a look (degraded, stale, recovering).
    Warn,
    /// An alarm: the robot needs an operator, or cannot move.
    Alarm,
}

/// One labelled line of a panel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Line {
    /// Short label, e.g. `mode`.
    pub label: &'static str,
    /// The value as shown.
    pub value: String,
    /// How serious it is.
    pub level: Level,
}

fn line(label: &'static str, value: String) -> Line {
    Line {
        label,
        value,
        level: Level::Ok,
    }
}

fn flagged(label: &'static str, value: String, level: Level) -> Line {
    Line {
        label,
        value,
        level,
    }
}

/// A panel: title and lines.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Panel {
    /// Title, e.g. `safety`.
    pub title: &'static str,
    /// Its lines; one "no sample" line when the topic is silent.
    pub lines: Vec<Line>,
}

impl Panel {
    fn missing(title: &'static str, topic: &str) -> Self {
        Panel {
            title,
            lines: vec![flagged("", format!("no sample on {topic}"), Level::Warn)],
        }
    }
}

impl Snapshot {
    /// Whether anything publishes on a pipebot topic (a daemon, or part of one, is running).
    pub fn daemon_present(&self) -> bool {
        self.topics.iter().any(|t| t.publishers() > 0)
    }

    /// The row of `topic`, if listed.
    pub fn topic(&self, name: &str) -> Option<&TopicRow> {
        self.topics.iter().find(|t| t.name == name)
    }

    /// The panels below the topic table, in display order.
    pub fn panels(&self) -> Vec<Panel> {
        vec![
            self.safety_panel(),
            self.mission_panel(),
            self.controller_panel(),
            self.pose_panel(),
            self.link_panel(),
            self.components_panel(),
        ]
    }

    /// The watchdog's state: mode, arming, reason, recovery, alarm.
    pub fn safety_panel(&self) -> Panel {
        let Some(s) = &self.safety else {
            return Panel::missing("safety", "pipebot/safety");
        };
        let mode = s.mode.get();
        let mode_level = match mode {
            Some(SafetyMode::Normal) => Level::Ok,
            Some(SafetyMode::Recovering | SafetyMode::Starting) => Level::Warn,
            _ => Level::Alarm,
        };
        let recovery = match s.recovery_step.get() {
            Some(RecoveryStep::None) | None if s.recovery_attempt == 0 => "none".to_owned(),
            step => format!(
                "{} (attempt {})",
                step.map_or("unknown", |r| r.name()),
                s.recovery_attempt
            ),
        };
        let mut lines = vec![
            flagged("mode", format!("{:?}", s.mode), mode_level),
            flagged(
                "armed",
                if s.armed == 1 { "yes" } else { "no" }.to_owned(),
                if s.armed == 1 { Level::Ok } else { Level::Warn },
            ),
            line("reason", reason_name(s.reason)),
            flagged(
                "recovery",
                recovery,
                if s.recovery_attempt > 0 {
                    Level::Warn
                } else {
                    Level::Ok
                },
            ),
            flagged(
                "alarm",
                if s.alarm == 1 { "RAISED" } else { "none" }.to_owned(),
                if s.alarm == 1 {
                    Level::Alarm
                } else {
                    Level::Ok
                },
            ),
        ];
        let flags = safety_flag_names(s.flags);
        if !flags.is_empty() {
            lines.push(flagged("flags", flags.join(" "), Level::Warn));
        }
        if !s.detail.is_empty() {
            lines.push(line("detail", s.detail.as_str().to_owned()));
        }
        Panel {
            title: "safety",
            lines,
        }
    }

    /// The navigator's mission: state, configuration, progress, times.
    pub fn mission_panel(&self) -> Panel {
        let Some(m) = &self.mission else {
            return Panel::missing("mission", "pipebot/mission/status");
        };
        let level = match m.state.get() {
            Some(MissionState::Failed) | None => Level::Alarm,
            Some(MissionState::Paused | MissionState::Aborted) => Level::Warn,
            _ => Level::Ok,
        };
        let config = if m.config_index == u32::MAX {
            "-".to_owned()
        } else if m.config_index >= m.config_count {
            format!("B ({} configurations)", m.config_count)
        } else {
            format!("{}/{}", m.config_index + 1, m.config_count)
        };
        let mut lines = vec![
            flagged(
                "state",
                format!("{:?} (mission {})", m.state, m.mission_id),
                level,
            ),
            line("config", format!("{config}  stops {}", m.stops_done)),
            line(
                "progress",
                format!(
                    "{:.1} %  {:.2} m of {:.2} m",
                    m.progress * 100.0,
                    m.arc_length_m,
                    m.route_length_m
                ),
            ),
            line("elapsed", duration(m.elapsed_s)),
            line("ETA", duration(m.eta_s)),
        ];
        if !m.detail.is_empty() {
            lines.push(line("detail", m.detail.as_str().to_owned()));
        }
        Panel {
            title: "mission",
            lines,
        }
    }

    /// The controller: phase, speed against its reference, attitude errors, step health.
    pub fn controller_panel(&self) -> Panel {
        let Some(c) = &self.controller else {
            return Panel::missing("controller", "pipebot/controller/status");
        };
        let flags = control_flag_names(c.flags);
        let mut lines = vec![
            line(
                "phase",
                if c.config_index == u32::MAX {
                    format!("{:?}", c.phase)
                } else {
                    format!("{:?} (configuration {})", c.phase, c.config_index + 1)
                },
            ),
            line(
                "speed",
                format!("{:+.3} m/s (ref {:+.3})", c.speed_m_s, c.speed_ref_m_s),
            ),
            line(
                "error",
                format!(
                    "φ {:+.2}°  ψ {:+.2}°",
                    f64::from(c.phi_err_rad).to_degrees(),
                    f64::from(c.psi_err_rad).to_degrees(),
                ),
            ),
            line("hold", format!("{:+.3} m", c.position_error_m)),
            line("steps", format!("{}  dt {:.1} ms", c.steps, c.dt_s * 1e3)),
            flagged(
                "skipped",
                format!("late {}  bad input {}", c.deadline_misses, c.invalid_inputs),
                Level::Ok,
            ),
            line("limited", format!("{} steps", c.saturated_steps)),
        ];
        if c.phase.get() == Some(pipebot_msgs::Phase::Steer) {
            lines.push(line(
                "turn",
                format!(
                    "{:.1}° of {:.1}°",
                    f64::from(c.turn_reached_rad).to_degrees(),
                    f64::from(c.turn_target_rad).to_degrees()
                ),
            ));
        }
        if !flags.is_empty() {
            lines.push(flagged("flags", flags.join(" "), Level::Warn));
        }
        Panel {
            title: "controller",
            lines,
        }
    }

    /// The localizer: arc length with its σ, speed, and the next configuration.
    pub fn pose_panel(&self) -> Panel {
        let Some(p) = &self.pose else {
            return Panel::missing("pose", "pipebot/pose");
        };
        let state_level = match p.state.get() {
            Some(LocalizerState::Tracking) => Level::Ok,
            Some(LocalizerState::Lost) | None => Level::Alarm,
            _ => Level::Warn,
        };
        let next = if p.next_config == u32::MAX {
            "none".to_owned()
        } else {
            let kind = match p.next_kind.get() {
                Some(ConfigKind::Extraction) => "extraction point B".to_owned(),
                Some(k) => k.name().to_lowercase(),
                None => "unknown".to_owned(),
            };
            format!(
                "{} ({kind}) in {:.2} m",
                p.next_config + 1,
                p.distance_to_next_m
            )
        };
        Panel {
            title: "pose",
            lines: vec![
                line("arc", format!("{:.3} m ± {:.3} m", p.arc_length_m, p.std_m)),
                line(
                    "speed",
                    format!("{:+.3} m/s  segment {}", p.speed_m_s, p.segment),
                ),
                line("next", next),
                flagged(
                    "state",
                    format!(
                        "{:?}{}",
                        p.state,
                        if p.converged == 1 { ", converged" } else { "" },
                    ),
                    state_level,
                ),
                line(
                    "filter",
                    format!(
                        "ESS {:.0} %  likelihood {:.2}",
                        p.ess_fraction * 100.0,
                        p.likelihood
                    ),
                ),
            ],
        }
    }

    /// The serial link: state, round trip, frame and error counters, clock sync.
    pub fn link_panel(&self) -> Panel {
        let Some(l) = &self.link else {
            return Panel::missing("link", "pipebot/link");
        };
        let errors = l.crc_errors
            + l.length_errors
            + l.invalid_fields
            + l.cobs_errors
            + l.oversize_errors
            + l.version_errors;
        Panel {
            title: "link",
            lines: vec![
                flagged(
                    "state",
                    format!(
                        "{:?}  rtt {:.2} ms  boot {}",
                        l.state,
                        l.rtt_ns as f64 * 1e-6,
                        l.boot_counter
                    ),
                    if l.state.get() == Some(LinkState::Up) {
                        Level::Ok
                    } else {
                        Level::Alarm
                    },
                ),
                line(
                    "frames",
                    format!(
                        "rx {}  tx {}  bytes rx {}  tx {}",
                        l.frames_ok, l.frames_tx, l.bytes_rx, l.bytes_tx
                    ),
                ),
                flagged(
                    "errors",
                    format!(
                        "crc {}  len {}  field {}  cobs {}  size {}  ver {}",
                        l.crc_errors,
                        l.length_errors,
                        l.invalid_fields,
                        l.cobs_errors,
                        l.oversize_errors,
                        l.version_errors,
                    ),
                    if errors > 0 || l.nacks > 0 {
                        Level::Warn
                    } else {
                        Level::Ok
                    },
                ),
                line(
                    "ignored",
                    format!(
                        "unknown {}  nack {}  resync {}",
                        l.unknown_types, l.nacks, l.resyncs
                    ),
                ),
                flagged(
                    "lost",
                    format!(
                        "seq {} (MCU dropped {})  late {}  dup {}  jumps {}",
                        l.seq_lost,
                        l.mcu_tx_dropped,
                        l.seq_late,
                        l.seq_duplicates,
                        l.seq_discontinuities
                    ),
                    if l.seq_lost > 0 || l.seq_discontinuities > 0 {
                        Level::Warn
                    } else {
                        Level::Ok
                    },
                ),
                line(
                    "clock",
                    format!(
                        "offset {}  drift {:+.0} ppb",
                        offset(l.clock_offset_ns),
                        l.clock_drift_ppb
                    ),
                ),
                flagged(
                    "restarts",
                    format!("reconnects {}  MCU resets {}", l.reconnects, l.mcu_resets),
                    if l.mcu_resets > 0 || l.reconnects > 0 {
                        Level::Warn
                    } else {
                        Level::Ok
                    },
                ),
            ],
        }
    }

    /// The components seen beating, one line each.
    pub fn components_panel(&self) -> Panel {
        if self.components.is_empty() {
            return Panel::missing("components", "pipebot/heartbeat");
        }
        Panel {
            title: "components",
            lines: self
                .components
                .iter()
                .map(|c| {
                    let silent = c.age_s > STALE_S;
                    let state = c.state.map_or("unknown", |s| s.name());
                    flagged(
                        "",
                        format!(
                            "{:<12} {state:<9} restarts {}{}",
                            c.name,
                            c.restarts,
                            if silent {
                                format!("  silent {:.1} s", c.age_s)
                            } else {
                                String::new()
                            }
                        ),
                        if silent || c.state == Some(ComponentState::Failed) {
                            Level::Alarm
                        } else if c.restarts > 0 || c.state != Some(ComponentState::Running) {
                            Level::Warn
                        } else {
                            Level::Ok
                        },
                    )
                })
                .collect(),
        }
    }

    /// Alarms and faults an operator must see, worst first; empty when all is nominal.
    pub fn alarms(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !self.daemon_present() {
            out.push(format!(
                "no pipebot daemon on the bus at {}: no topic has a publisher",
                self.bus
            ));
            return out;
        }
        match &self.safety {
            Some(s) => {
                let mode = s.mode.get();
                if s.alarm == 1
                    || matches!(mode, Some(SafetyMode::SafeStop | SafetyMode::Fault) | None)
                {
                    let mut a = format!("ALARM {:?}: {}", s.mode, reason_name(s.reason));
                    if !s.detail.is_empty() {
                        a.push_str(&format!(" ({})", s.detail.as_str()));
                    }
                    let flags = safety_flag_names(s.flags);
                    if !flags.is_empty() {
                        a.push_str(&format!(" [{}]", flags.join(" ")));
                    }
                    out.push(a);
                }
            }
            None => out.push("no safety state: is the watchdog running?".to_owned()),
        }
        if let Some(row) = self.topic(pipebot_msgs::topics::SAFETY.name)
            && let Some(age) = row.age_s
            && age > STALE_S
        {
            out.push(format!(
                "safety state is {age:.1} s old: the watchdog is silent"
            ));
        }
        if let Some(l) = &self.link
            && l.state.get() != Some(LinkState::Up)
        {
            out.push(format!("serial link {:?}", l.state));
        }
        if let Some(m) = &self.mission
            && m.state.get() == Some(MissionState::Failed)
        {
            out.push(format!("mission failed: {}", m.detail.as_str()));
        }
        if let Some(p) = &self.pose
            && p.state.get() == Some(LocalizerState::Lost)
        {
            out.push("localizer lost: re-spreading particles".to_owned());
        }
        for c in &self.components {
            if c.age_s > STALE_S {
                out.push(format!("component {} silent for {:.1} s", c.name, c.age_s));
            } else if c.state == Some(ComponentState::Failed) {
                // Only non-critical components are beaten for as Failed (the supervisor
                // retries them; a critical one given up stops its process).
                out.push(format!(
                    "component {} Failed ({} failures), retrying; the daemon's log has the error",
                    c.name, c.restarts
                ));
            }
        }
        out
    }
}

/// The name of a `SafetyState::reason` code.
pub fn reason_name(code: u16) -> String {
    u8::try_from(code)
        .ok()
        .and_then(SafetyReason::from_u8)
        .map_or_else(|| format!("unknown({code})"), |r| r.name().to_owned())
}

/// Short names of the `SAFETY_FLAG_*` bits set in `flags`; bits this tool has no name for
/// (a newer watchdog) as one hexadecimal mask, so none goes unshown.
pub fn safety_flag_names(flags: u32) -> Vec<String> {
    use pipebot_msgs::*;
    let named = [
        (SAFETY_FLAG_STALL, "stall"),
        (SAFETY_FLAG_SLIP, "slip"),
        (SAFETY_FLAG_NO_PROGRESS, "no-progress"),
        (SAFETY_FLAG_COMPONENT_DEAD, "component-dead"),
        (SAFETY_FLAG_LINK_DOWN, "link-down"),
        (SAFETY_FLAG_MCU_RESET, "mcu-reset"),
        (SAFETY_FLAG_IMU_FAULT, "imu-fault"),
        (SAFETY_FLAG_RANGE_SILENT, "range-silent"),
        (SAFETY_FLAG_ENCODER_DROPOUT, "encoder-dropout"),
        (SAFETY_FLAG_ATTITUDE, "attitude"),
        (SAFETY_FLAG_BATTERY, "battery"),
        (SAFETY_FLAG_RETURN, "return"),
        (SAFETY_FLAG_NO_MISSION, "no-mission"),
        (SAFETY_FLAG_MANUAL, "manual"),
        (SAFETY_FLAG_FOREIGN_PUBLISHER, "foreign-publisher"),
        (SAFETY_FLAG_ESTIMATE_INVALID, "estimate-invalid"),
    ];
    let mut out: Vec<String> = named
        .iter()
        .filter(|(bit, _)| flags & bit != 0)
        .map(|(_, name)| (*name).to_owned())
        .collect();
    let rest = named.iter().fold(flags, |f, (bit, _)| f & !bit);
    if rest != 0 {
        out.push(format!("0x{rest:x}"));
    }
    out
}

/// Short names of the `CONTROL_FLAG_*` bits set in `flags`.
pub fn control_flag_names(flags: u8) -> Vec<&'static str> {
    use pipebot_msgs::*;
    [
        (CONTROL_FLAG_ATTITUDE_INVALID, "attitude-invalid"),
        (CONTROL_FLAG_TORQUE_LIMITED, "torque-limited"),
        (CONTROL_FLAG_VOLTAGE_LIMITED, "voltage-limited"),
        (CONTROL_FLAG_INPUT_STALE, "input-stale"),
    ]
    .into_iter()
    .filter(|(bit, _)| flags & bit != 0)
    .map(|(_, name)| name)
    .collect()
}

/// A clock offset, ns, as ms below a second and s above (host and MCU clocks start apart).
pub fn offset(ns: i64) -> String {
    if ns.unsigned_abs() < 1_000_000_000 {
        format!("{:+.3} ms", ns as f64 * 1e-6)
    } else {
        format!("{:+.6} s", ns as f64 * 1e-9)
    }
}

/// `s` seconds as `1 min 05 s` (or `-` when not finite or negative).
pub fn duration(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "-".to_owned();
    }
    let total = s.round() as u64;
    if total >= 60 {
        format!("{} min {:02} s", total / 60, total % 60)
    } else {
        format!("{total} s")
    }
}

/// The topic table's rate cell, Hz.
pub fn rate_cell(r: &TopicRow) -> String {
    r.rate_hz.map_or("-".to_owned(), |v| format!("{v:.1}"))
}

/// The topic table's age cell: ms below 10 s, s above.
pub fn age_cell(r: &TopicRow) -> String {
    match r.age_s {
        None => "-".to_owned(),
        Some(a) if a < 10.0 => format!("{:.0} ms", a.max(0.0) * 1e3),
        Some(a) => format!("{a:.0} s"),
    }
}

/// The topic table's publisher and subscriber cells.
pub fn count_cells(r: &TopicRow) -> (String, String) {
    match &r.presence {
        Presence::Absent => ("-".into(), "-".into()),
        Presence::Incompatible(_) => ("?".into(), "?".into()),
        Presence::Present {
            publishers,
            subscribers,
        } => (publishers.to_string(), subscribers.to_string()),
    }
}

/// How serious a topic row is: silent with publishers, or samples lost.
pub fn row_level(r: &TopicRow) -> Level {
    match &r.presence {
        Presence::Incompatible(_) => Level::Alarm,
        Presence::Present { publishers, .. } if *publishers > 0 => {
            if r.age_s.is_none_or(|a| a > STALE_S) {
                Level::Warn
            } else {
                Level::Ok
            }
        }
        _ => Level::Ok,
    }
}

/// The note after a topic row (layout mismatch), if any.
pub fn row_note(r: &TopicRow) -> Option<String> {
    match &r.presence {
        Presence::Incompatible(t) => Some(format!("layout {t} differs from this build")),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_and_reasons_read_well() {
        assert_eq!(duration(65.4), "1 min 05 s");
        assert_eq!(duration(9.6), "10 s");
        assert_eq!(duration(f64::NAN), "-");
        assert_eq!(reason_name(3), "Stall");
        assert_eq!(reason_name(900), "unknown(900)");
        assert_eq!(
            safety_flag_names(
                pipebot_msgs::SAFETY_FLAG_STALL | pipebot_msgs::SAFETY_FLAG_BATTERY | 1 << 30
            ),
            ["stall", "battery", "0x40000000"]
        );
        // Every bit the watchdog defines today (0 to 15) has a name: a new flag without one
        // shows as a mask here first.
        let all = (0..16).fold(0u32, |m, b| m | 1 << b);
        let names = safety_flag_names(all);
        assert_eq!(names.len(), 16, "{names:?}");
        assert!(names.iter().all(|n| !n.starts_with("0x")), "{names:?}");
        assert_eq!(
            safety_flag_names(pipebot_msgs::SAFETY_FLAG_ESTIMATE_INVALID),
            ["estimate-invalid"]
        );
    }

    #[test]
    fn no_publisher_means_no_daemon() {
        let mut s = Snapshot {
            bus: "/tmp/b (prefix x_)".into(),
            topics: vec![TopicRow::absent("pipebot/imu")],
            ..Default::default()
        };
        assert!(!s.daemon_present());
        assert!(
            s.alarms()[0].contains("no pipebot daemon"),
            "{:?}",
            s.alarms()
        );
        s.topics[0].presence = Presence::Present {
            publishers: 1,
            subscribers: 0,
        };
        assert!(s.daemon_present());
        assert_eq!(s.alarms(), ["no safety state: is the watchdog running?"]);
    }

    /// A non-critical component the supervisor beats for as Failed is an alarm, with its
    /// failure count, in the alarm list and in the components panel.
    #[test]
    fn a_failed_component_is_an_alarm() {
        let s = Snapshot {
            topics: vec![TopicRow {
                presence: Presence::Present {
                    publishers: 1,
                    subscribers: 0,
                },
                ..TopicRow::absent("pipebot/heartbeat")
            }],
            components: vec![
                ComponentRow {
                    name: "recorder".into(),
                    state: Some(ComponentState::Failed),
                    restarts: 4,
                    age_s: 0.1,
                },
                ComponentRow {
                    name: "health".into(),
                    state: Some(ComponentState::Running),
                    restarts: 0,
                    age_s: 0.1,
                },
            ],
            ..Default::default()
        };
        let alarms = s.alarms();
        assert!(
            alarms
                .iter()
                .any(|a| a.starts_with("component recorder Failed (4 failures)")),
            "{alarms:?}"
        );
        assert!(!alarms.iter().any(|a| a.contains("health")), "{alarms:?}");
        let panel = s.components_panel();
        assert_eq!(panel.lines[0].level, Level::Alarm);
        assert!(
            panel.lines[0].value.contains("Failed"),
            "{:?}",
            panel.lines[0]
        );
        assert_eq!(panel.lines[1].level, Level::Ok);
    }
}
