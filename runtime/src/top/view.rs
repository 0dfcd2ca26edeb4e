//! The terminal UI of `pipebot top`: one frame drawn from a [`Snapshot`] (ratatui). Drawing
//! is a pure function of the snapshot, so tests render it into ratatui's `TestBackend`.

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line as TextLine, Span};
use ratatui::widgets::{Block, Cell, Paragraph, Row, Table, Wrap};

use super::model::{Level, Panel, Snapshot, age_cell, count_cells, rate_cell, row_level, row_note};

/// Width of the topic table, columns (the panels share the rest).
const TABLE_WIDTH: u16 = 68;

fn style(level: Level) -> Style {
    match level {
        Level::Ok => Style::default(),
        Level::Warn => Style::default().fg(Color::Yellow),
        Level::Alarm => Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
    }
}

/// Draws the whole screen: title, alarms, topic table, safety, mission, controller, pose,
/// link and components.
pub fn render(frame: &mut Frame, s: &Snapshot) {
    let alarms = s.alarms();
    let panels = s.panels();
    let [safety, mission, controller, pose, link, components] = panels.as_slice() else {
        return;
    };
    let height = |p: &Panel| p.lines.len() as u16 + 2;
    let middle = height(mission).max(height(controller)).max(height(pose));
    let bottom = height(link).max(height(components));
    let rows = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(alarms.len().max(1) as u16 + 2),
        Constraint::Length(s.topics.len() as u16 + 3),
        Constraint::Length(middle),
        Constraint::Length(bottom),
        Constraint::Fill(1),
    ])
    .split(frame.area());

    let title = TextLine::from(vec![
        Span::styled("pipebot top", Style::default().add_modifier(Modifier::BOLD)),
        Span::raw(format!(
            "  bus {}  rates over {:.1} s  (q/Esc: quit)",
            s.bus, s.window_s
        )),
    ]);
    frame.render_widget(Paragraph::new(title), rows[0]);

    let alarm_lines: Vec<TextLine> = if alarms.is_empty() {
        vec![TextLine::styled("none", Style::default().fg(Color::Green))]
    } else {
        alarms
            .iter()
            .map(|a| TextLine::styled(a.clone(), style(Level::Alarm)))
            .collect()
    };
    let alarm_block = Block::bordered().title("alarms");
    let alarm_block = if alarms.is_empty() {
        alarm_block
    } else {
        alarm_block.border_style(style(Level::Alarm))
    };
    frame.render_widget(
        Paragraph::new(alarm_lines)
            .block(alarm_block)
            .wrap(Wrap { trim: true }),
        rows[1],
    );

    let [table_area, safety_area] =
        Layout::horizontal([Constraint::Length(TABLE_WIDTH), Constraint::Fill(1)]).areas(rows[2]);
    render_topics(frame, s, table_area);
    render_panel(frame, safety, safety_area);

    let [a, b, c] = Layout::horizontal([Constraint::Fill(1); 3]).areas(rows[3]);
    render_panel(frame, mission, a);
    render_panel(frame, controller, b);
    render_panel(frame, pose, c);

    let [a, b] = Layout::horizontal([Constraint::Fill(3), Constraint::Fill(2)]).areas(rows[4]);
    render_panel(frame, link, a);
    render_panel(frame, components, b);
}

fn render_topics(frame: &mut Frame, s: &Snapshot, area: Rect) {
    let header = Row::new(
        ["TOPIC", "RATE Hz", "AGE", "PUB", "SUB", "LOST"]
            .into_iter()
            .enumerate()
            .map(|(i, h)| {
                let l = TextLine::from(h);
                Cell::from(if i == 0 { l } else { l.right_aligned() })
            }),
    )
    .style(Style::default().add_modifier(Modifier::BOLD));
    let rows = s.topics.iter().map(|r| {
        let (p, sub) = count_cells(r);
        let lost =
            Cell::from(TextLine::from(r.lost.to_string()).right_aligned()).style(if r.lost > 0 {
                style(Level::Warn)
            } else {
                Style::default()
            });
        let name = match row_note(r) {
            Some(_) => format!("{} (layout!)", r.name),
            None => r.name.to_owned(),
        };
        let right = |t: String| Cell::from(TextLine::from(t).right_aligned());
        Row::new([
            Cell::from(name),
            right(rate_cell(r)),
            right(age_cell(r)),
            right(p),
            right(sub),
            lost,
        ])
        .style(style(row_level(r)))
    });
    let table = Table::new(
        rows,
        [
            Constraint::Length(27),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(4),
            Constraint::Length(4),
            Constraint::Length(6),
        ],
    )
    .header(header)
    .block(Block::bordered().title("topics"));
    frame.render_widget(table, area);
}

fn render_panel(frame: &mut Frame, p: &Panel, area: Rect) {
    let worst = p.lines.iter().map(|l| l.level).max().unwrap_or(Level::Ok);
    let lines: Vec<TextLine> = p
        .lines
        .iter()
        .map(|l| {
            let mut spans = Vec::with_capacity(2);
            if !l.label.is_empty() {
                spans.push(Span::styled(
                    format!("{:<9}", l.label),
                    Style::default().fg(Color::Cyan),
                ));
            }
            spans.push(Span::styled(l.value.clone(), style(l.level)));
            TextLine::from(spans)
        })
        .collect();
    let mut block = Block::bordered().title(p.title);
    if worst == Level::Alarm {
        block = block.border_style(style(Level::Alarm));
    }
    frame.render_widget(Paragraph::new(lines).block(block), area);
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::top::model::{ComponentRow, Presence, TopicRow};
    use pipebot_msgs::*;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    /// A robot travelling at 0.3 m/s towards a bend, then stalled in a safe stop.
    pub(crate) fn snapshot(alarm: bool) -> Snapshot {
        let topics = topics::ALL
            .iter()
            .map(|t| {
                let mut r = TopicRow::absent(t.name);
                r.presence = Presence::Present {
                    publishers: 1,
                    subscribers: 2,
                };
                r.rate_hz = Some(if t.name == topics::IMU.name {
                    200.0
                } else {
                    50.0
                });
                r.age_s = Some(0.004);
                r.received = 200;
                r
            })
            .collect();
        let safety = SafetyState {
            armed: u8::from(!alarm),
            mode: if alarm {
                SafetyMode::SafeStop
            } else {
                SafetyMode::Normal
            }
            .into(),
            reason: if alarm {
                SafetyReason::RecoveryFailed
            } else {
                SafetyReason::Nominal
            } as u16,
            recovery_attempt: u16::from(alarm) * 3,
            recovery_step: if alarm {
                RecoveryStep::Rock
            } else {
                RecoveryStep::None
            }
            .into(),
            alarm: u8::from(alarm),
            flags: if alarm { SAFETY_FLAG_STALL } else { 0 },
            detail: FixedStr::new(if alarm {
                "stall: wheel 2 not turning at 1.2 A"
            } else {
                ""
            }),
            ..Default::default()
        };
        Snapshot {
            bus: "/run/pipebot/bus (prefix pipebot_)".into(),
            window_s: 1.0,
            topics,
            link: Some(LinkStats {
                frames_ok: 12345,
                rtt_ns: 1_250_000,
                state: LinkState::Up.into(),
                ..Default::default()
            }),
            safety: Some(safety),
            controller: Some(ControllerStatus {
                phase: Phase::Track.into(),
                speed_m_s: 0.298,
                speed_ref_m_s: 0.3,
                config_index: u32::MAX,
                ..Default::default()
            }),
            pose: Some(PoseEstimate {
                arc_length_m: 12.345,
                std_m: 0.012,
                next_config: 1,
                next_kind: ConfigKind::Bend.into(),
                distance_to_next_m: 2.5,
                converged: 1,
                state: LocalizerState::Tracking.into(),
                ..Default::default()
            }),
            mission: Some(MissionStatus {
                state: MissionState::Travelling.into(),
                mission_id: 1,
                config_index: 1,
                config_count: 5,
                progress: 0.39,
                ..Default::default()
            }),
            components: vec![ComponentRow {
                name: "controller".into(),
                state: Some(ComponentState::Running),
                restarts: 0,
                age_s: 0.05,
            }],
        }
    }

    fn draw(s: &Snapshot, w: u16, h: u16) -> (Vec<String>, ratatui::buffer::Buffer) {
        let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
        t.draw(|f| render(f, s)).unwrap();
        let buf = t.backend().buffer().clone();
        let lines = (0..h)
            .map(|y| (0..w).map(|x| buf[(x, y)].symbol()).collect::<String>())
            .collect();
        (lines, buf)
    }

    fn find(lines: &[String], needle: &str) -> Option<(u16, u16)> {
        lines.iter().enumerate().find_map(|(y, l)| {
            l.find(needle)
                .map(|i| (l[..i].chars().count() as u16, y as u16))
        })
    }

    #[test]
    fn every_topic_row_and_panel_is_drawn() {
        let s = snapshot(false);
        let (lines, _) = draw(&s, 140, 52);
        let screen = lines.join("\n");
        for t in &topics::ALL {
            assert!(screen.contains(t.name), "{} missing:\n{screen}", t.name);
        }
        let imu = lines.iter().find(|l| l.contains("pipebot/imu ")).unwrap();
        assert!(imu.contains("200.0") && imu.contains("4 ms"), "{imu}");
        for text in [
            "Normal",
            "Travelling (mission 1)",
            "2/5",
            "Track",
            "12.345 m ± 0.012 m",
            "2 (bend) in 2.50 m",
            "Up  rtt 1.25 ms",
            "controller   Running",
            "alarms",
        ] {
            assert!(screen.contains(text), "{text:?} missing:\n{screen}");
        }
        assert!(!screen.contains("ALARM"), "{screen}");
    }

    #[test]
    fn an_alarm_is_shown_in_red() {
        let s = snapshot(true);
        let (lines, buf) = draw(&s, 140, 45);
        let screen = lines.join("\n");
        assert!(screen.contains("SafeStop"), "{screen}");
        assert!(screen.contains("Rock (attempt 3)"), "{screen}");
        let (x, y) = find(&lines, "ALARM SafeStop: RecoveryFailed")
            .unwrap_or_else(|| panic!("alarm line missing:\n{screen}"));
        assert!(
            screen.contains("stall: wheel 2 not turning at 1.2 A"),
            "{screen}"
        );
        assert_eq!(buf[(x, y)].fg, Color::Red);
        assert!(buf[(x, y)].modifier.contains(Modifier::BOLD));
    }

    #[test]
    fn a_small_terminal_does_not_panic() {
        let s = snapshot(true);
        for (w, h) in [(80, 24), (20, 5), (1, 1)] {
            let _ = draw(&s, w, h);
        }
        let _ = draw(&Snapshot::default(), 80, 24);
    }
}
