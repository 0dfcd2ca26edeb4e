//! The report page: one self-contained HTML file (inline CSS and SVG, no script, no fonts
//! or anything else fetched), readable offline and printable.

use std::collections::BTreeMap;
use std::fmt::Write;

use pipebot_msgs::{MEAS_FLAG_FAULTS_SEEN, MEAS_FLAG_NO_READING, MEAS_FLAG_TIMED_OUT, Quantity};
use pipebot_route::RouteMap;

use super::esc;
use super::model::{
    Inspection, NEVER_CALIBRATED_DAYS, Row, flag_words, format_value, quantity_title,
};
use super::svg::{self, Chart, Lane, Mark, Series, colour};

const STYLE: &str = r#"
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif;
       margin: 24px auto; max-width: 1100px; color: #1d2733; padding: 0 16px; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; border-bottom: 2px solid #d6dde4; padding-bottom: 4px; margin-top: 1.8em; }
h3 { font-size: 1.05em; margin-bottom: 0.3em; }
p.note, .note { color: #55616e; font-size: 0.88em; }
table { border-collapse: collapse; margin: 8px 0 12px; font-size: 0.9em; }
th, td { border: 1px solid #d6dde4; padding: 4px 8px; text-align: left; vertical-align: top; }
th { background: #eef2f6; }
div.wide { overflow-x: auto; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.plume td.value { background: #fde2e1; font-weight: bold; }
td.bad, span.bad { color: #b71c1c; font-weight: bold; }
span.warn { color: #9a6700; }
.swatch { display: inline-block; width: 12px; height: 12px; border-radius: 2px; margin-right: 4px;
          vertical-align: -1px; }
svg.chart { width: 100%; height: auto; display: block; margin: 6px 0 14px; }
svg text { font-family: inherit; font-size: 12px; fill: #1d2733; }
svg text.title { font-size: 14px; font-weight: bold; }
svg text.tick { font-size: 11px; fill: #55616e; }
svg text.axis { font-size: 12px; fill: #33404d; }
svg text.endpoint { font-size: 16px; font-weight: bold; }
svg text.seglen { font-size: 11px; fill: #55616e; }
svg line.grid { stroke: #e3e8ed; stroke-width: 1; }
svg rect.frame { fill: none; stroke: #9aa5b1; stroke-width: 1; }
.sev-alarm { color: #c62828; font-weight: bold; }
.sev-warning { color: #9a6700; }
.sev-info { color: #55616e; }
@media print { h2 { page-break-after: avoid; } svg.chart { page-break-inside: avoid; } }
"#;

/// What the page is made of.
pub struct Page<'a> {
    /// The recordings, in the order given.
    pub inspections: &'a [Inspection],
    /// The route given with `--route`: its file and map.
    pub route: Option<(&'a str, &'a RouteMap)>,
    /// The tool's version, printed in the footer.
    pub version: &'a str,
}

fn opt<T>(v: Option<T>, f: impl Fn(T) -> String) -> String {
    v.map_or_else(|| "—".to_owned(), f)
}

fn duration(s: f64) -> String {
    let t = s.max(0.0).round() as u64;
    if t >= 3600 {
        format!("{} h {:02} min {:02} s", t / 3600, t / 60 % 60, t % 60)
    } else {
        format!("{} min {:02} s", t / 60, t % 60)
    }
}

/// The measurement table's rows: one per stop and quantity (a quantity measured twice at
/// one stop in a recording gets a second row), in arc-length order; per row, each
/// recording's measurement.
type Keyed<'a> = Vec<((u32, u8, usize), Vec<Option<&'a Row>>)>;

fn keyed(inspections: &[Inspection]) -> Keyed<'_> {
    let mut table: BTreeMap<(u32, u8, usize), Vec<Option<&Row>>> = BTreeMap::new();
    for (i, ins) in inspections.iter().enumerate() {
        let mut seen: BTreeMap<(u32, u8), usize> = BTreeMap::new();
        for r in &ins.rows {
            let n = seen.entry((r.config_index, r.quantity_code)).or_default();
            let cells = table
                .entry((r.config_index, r.quantity_code, *n))
                .or_insert_with(|| vec![None; inspections.len()]);
            cells[i] = Some(r);
            *n += 1;
        }
    }
    let mut rows: Keyed<'_> = table.into_iter().collect();
    let arc = |cells: &[Option<&Row>]| {
        cells
            .iter()
            .flatten()
            .map(|r| r.arc_length_m)
            .fold(f64::INFINITY, f64::min)
    };
    rows.sort_by(|a, b| {
        arc(&a.1)
            .total_cmp(&arc(&b.1))
            .then(a.0.1.cmp(&b.0.1))
            .then(a.0.2.cmp(&b.0.2))
    });
    rows
}

/// Whether a measurement stands out from the others of its quantity in the same recording
/// (the plume the table shades): with three or more values, farther from their median than
/// three times their median absolute deviation and than 10 % of the median.
fn outliers(ins: &Inspection) -> Vec<bool> {
    let mut out = vec![false; ins.rows.len()];
    let mut by_q: BTreeMap<u8, Vec<usize>> = BTreeMap::new();
    for (i, r) in ins.rows.iter().enumerate() {
        if r.has_value() {
            by_q.entry(r.quantity_code).or_default().push(i);
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    for idx in by_q.values().filter(|v| v.len() >= 3) {
        let vals: Vec<f64> = idx.iter().map(|&i| ins.rows[i].value).collect();
        let m = median(vals.clone());
        let mad = median(vals.iter().map(|v| (v - m).abs()).collect());
        for &i in idx {
            let d = (ins.rows[i].value - m).abs();
            out[i] = d > 3.0 * mad.max(1e-9) && d > 0.1 * m.abs();
        }
    }
    out
}

impl Page<'_> {
    /// The whole page.
    pub fn render(&self) -> String {
        let ins = self.inspections;
        let mut h = String::new();
        let route_name = self
            .route
            .map(|(_, r)| r.name().to_owned())
            .or_else(|| ins.iter().find_map(|i| i.summary.route_in_config.clone()));
        let title = match &route_name {
            Some(n) => format!("Inspection report — {n}"),
            None => "Inspection report".to_owned(),
        };
        let _ = write!(
            h,
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
            esc(&title),
            esc(&title)
        );
        let _ = writeln!(
            h,
            "<p class=\"note\">{} recording(s) of the in-pipe inspection robot: {}.</p>",
            ins.len(),
            ins.iter()
                .enumerate()
                .map(|(i, x)| format!(
                    "<span class=\"swatch\" style=\"background:{}\"></span>{}",
                    colour(i),
                    esc(&x.path)
                ))
                .collect::<Vec<_>>()
                .join(", ")
        );
        self.summary(&mut h);
        self.schematic(&mut h);
        self.measurements(&mut h);
        self.quantity_plots(&mut h);
        self.traces(&mut h);
        self.alarms(&mut h);
        self.calibration(&mut h);
        let warnings: Vec<(usize, &String)> = ins
            .iter()
            .enumerate()
            .flat_map(|(i, x)| x.warnings.iter().map(move |w| (i, w)))
            .collect();
        if !warnings.is_empty() {
            let _ = writeln!(h, "<h2 id=\"reading\">Reading the recordings</h2>\n<ul>");
            for (i, w) in warnings {
                let _ = writeln!(h, "<li>{}: {}</li>", esc(&ins[i].label), esc(w));
            }
            let _ = writeln!(h, "</ul>");
        }
        let _ = writeln!(
            h,
            "<p class=\"note\">Made by <code>pipebot report</code> {} from the robot's MCAP \
             recordings. Times are the recordings' own stamps; UTC times are worked out from \
             each recording's start time.</p>\n</body>\n</html>",
            esc(self.version)
        );
        h
    }

    fn summary(&self, h: &mut String) {
        let ins = self.inspections;
        let _ = writeln!(
            h,
            "<h2 id=\"mission\">The mission</h2>\n<table id=\"summary\">"
        );
        let head: String = ins
            .iter()
            .enumerate()
            .map(|(i, x)| {
                format!(
                    "<th><span class=\"swatch\" style=\"background:{}\"></span>{}</th>",
                    colour(i),
                    esc(&x.label)
                )
            })
            .collect();
        let _ = writeln!(h, "<tr><th></th>{head}</tr>");
        let mut row = |name: &str, cell: &dyn Fn(&Inspection) -> String| {
            let cells: String = ins
                .iter()
                .map(|x| format!("<td>{}</td>", cell(x)))
                .collect();
            let _ = writeln!(h, "<tr><th>{name}</th>{cells}</tr>");
        };
        let route = self.route;
        row("Route", &|x| match route {
            Some((file, r)) => format!(
                "{} ({}, {:.2} m, {} configurations)",
                esc(r.name()),
                esc(file),
                r.total_length_m(),
                r.configuration_count()
            ),
            None => opt(x.summary.route_in_config.as_deref(), |f| {
                format!("{} (from the recorded configuration)", esc(f))
            }),
        });
        row("Date (UTC)", &|x| {
            opt(
                x.summary
                    .started_utc
                    .as_deref()
                    .and_then(super::model::parse_utc)
                    .and_then(|u| super::model::utc_text(u as f64)),
                |t| format!("recording started {t}"),
            )
        });
        row("Robot", &|x| opt(x.summary.robot.as_deref(), esc));
        row("Mission", &|x| opt(x.summary.mission_id, |i| i.to_string()));
        row("Duration", &|x| opt(x.summary.duration_s, duration));
        row("Distance travelled", &|x| {
            opt(x.summary.distance_m, |d| {
                format!(
                    "{d:.2} m{}",
                    opt(x.summary.farthest_m, |f| format!(
                        " (farthest {f:.2} m from A)"
                    ))
                )
            })
        });
        row("Energy (motors)", &|x| {
            opt(x.summary.energy, |e| {
                let current = if e.measured == e.samples {
                    "measured current"
                } else if e.measured == 0 {
                    "current estimated from the motor model"
                } else {
                    "current partly measured"
                };
                format!(
                    "{:.2} Wh ({current}); battery {:.2} V → {:.2} V{}",
                    e.motor_wh,
                    e.battery_v.0,
                    e.battery_v.1,
                    if e.gaps > 0 {
                        format!(
                            "; {} gaps over {} s left out",
                            e.gaps,
                            super::model::ENERGY_GAP_S
                        )
                    } else {
                        String::new()
                    }
                )
            })
        });
        row("Stops", &|x| {
            opt(x.summary.stops_done, |s| {
                format!(
                    "{s} of {}",
                    opt(x.summary.config_count, |c| format!("{} (and B)", c))
                )
            })
        });
        row("Measurements", &|x| x.rows.len().to_string());
        row("Outcome", &|x| {
            opt(x.summary.outcome.as_deref(), |o| {
                let class = if o == "Completed" {
                    ""
                } else {
                    " class=\"bad\""
                };
                let detail = if x.summary.outcome_detail.is_empty() {
                    String::new()
                } else {
                    format!(": {}", esc(&x.summary.outcome_detail))
                };
                format!("<span{class}>{}</span>{detail}", esc(o))
            })
        });
        let _ = writeln!(h, "</table>");
        let _ = writeln!(
            h,
            "<p class=\"note\">Date: the recorder's start time (<code>started_utc</code> of \
             the file's metadata; a recording cut short has none). Duration: the last \
             mission status's elapsed time. Distance: the sum of the localizer's moves along \
             the pipe (<code>pipebot/pose</code>), back-offs included. Energy: the three \
             motors' applied voltage × current (<code>pipebot/wheels</code>) integrated over \
             the mission; the electronics' own draw is not recorded. Outcome: the last \
             <code>pipebot/mission/status</code>.</p>"
        );
    }

    fn length_m(&self) -> f64 {
        self.route.map_or_else(
            || {
                self.inspections
                    .iter()
                    .flat_map(|x| {
                        x.rows
                            .iter()
                            .map(|r| r.arc_length_m)
                            .chain(x.summary.route_length_m)
                            .chain(x.summary.farthest_m)
                    })
                    .filter(|v| v.is_finite())
                    .fold(1.0, f64::max)
            },
            |(_, r)| r.total_length_m(),
        )
    }

    fn schematic(&self, h: &mut String) {
        let marks: Vec<Mark> = self
            .inspections
            .iter()
            .enumerate()
            .flat_map(|(i, x)| {
                x.rows.iter().map(move |r| Mark {
                    recording: i,
                    arc_length_m: r.arc_length_m,
                    label: format!(
                        "{}: {} {} {} at {:.2} ± {:.2} m",
                        x.label,
                        r.quantity_key(),
                        if r.has_value() {
                            format_value(r.quantity, r.value)
                        } else {
                            "no reading".into()
                        },
                        r.unit(),
                        r.arc_length_m,
                        r.std_m
                    ),
                })
            })
            .collect();
        let _ = writeln!(h, "<h2 id=\"route\">The route</h2>");
        let _ = writeln!(
            h,
            "{}",
            svg::schematic(self.route.map(|r| r.1), self.length_m(), &marks)
        );
        let note = match self.route {
            Some(_) => {
                "The route map's centreline unrolled in a plane (left and right bends \
                        turn the drawing, up and down ones do not), with its straights' \
                        lengths, its configurations (circles), the stops before each of them \
                        and before B (squares) and where each measurement was taken (dots, \
                        one colour per recording)."
            }
            None => {
                "No route map given (<code>--route</code>): the route drawn as a straight \
                     line by arc length from A, with where each measurement was taken."
            }
        };
        let _ = writeln!(h, "<p class=\"note\">{note}</p>");
    }

    fn measurements(&self, h: &mut String) {
        let ins = self.inspections;
        let _ = writeln!(h, "<h2 id=\"measurements\">Measurements by position</h2>");
        if ins.iter().all(|x| x.rows.is_empty()) {
            let _ = writeln!(
                h,
                "<p id=\"no-measurements\" class=\"bad\">No measurements in {} \
                 (no <code>pipebot/measurement</code> messages).</p>",
                if ins.len() == 1 {
                    "this recording"
                } else {
                    "these recordings"
                }
            );
            return;
        }
        let flagged: Vec<Vec<bool>> = ins.iter().map(outliers).collect();
        let _ = writeln!(h, "<div class=\"wide\"><table id=\"measurement-table\">");
        let mut head = String::from(
            "<tr><th rowspan=\"2\">Stop</th><th rowspan=\"2\">Quantity</th><th rowspan=\"2\">Unit</th>",
        );
        for (i, x) in ins.iter().enumerate() {
            let _ = write!(
                head,
                "<th colspan=\"5\"><span class=\"swatch\" style=\"background:{}\"></span>{}</th>",
                colour(i),
                esc(&x.label)
            );
        }
        head.push_str("</tr><tr>");
        for _ in ins {
            head.push_str("<th>Value</th><th>Arc length ± σ, m</th><th>Settling, s</th><th>Flags</th><th>Calibration</th>");
        }
        head.push_str("</tr>");
        let _ = writeln!(h, "{head}");
        let config_count = ins
            .iter()
            .find_map(|x| x.summary.config_count)
            .or_else(|| self.route.map(|(_, r)| r.configuration_count() as u32));
        for (_, cells) in keyed(ins) {
            let Some(first) = cells.iter().flatten().next() else {
                continue;
            };
            let plume = cells.iter().enumerate().any(|(i, c)| {
                c.is_some_and(|r| {
                    ins[i]
                        .rows
                        .iter()
                        .position(|x| std::ptr::eq(x, r))
                        .is_some_and(|k| flagged[i][k])
                })
            });
            let _ = write!(
                h,
                "<tr{}><td>{}</td><td>{}</td><td>{}</td>",
                if plume { " class=\"plume\"" } else { "" },
                esc(&first.stop_label(config_count)),
                esc(&first
                    .quantity
                    .map_or_else(|| first.quantity_key(), |q| quantity_title(q).to_owned())),
                esc(first.unit())
            );
            for c in &cells {
                match c {
                    None => h.push_str("<td colspan=\"5\" class=\"note\">not measured</td>"),
                    Some(r) => {
                        let value = if r.has_value() {
                            format_value(r.quantity, r.value)
                        } else {
                            "no reading".into()
                        };
                        let bad = r.flags
                            & (MEAS_FLAG_NO_READING | MEAS_FLAG_TIMED_OUT | MEAS_FLAG_FAULTS_SEEN)
                            != 0;
                        let cal = if r.calibration_age_days == NEVER_CALIBRATED_DAYS {
                            if r.quantity == Some(Quantity::Pressure) {
                                "—".to_owned()
                            } else {
                                "never".to_owned()
                            }
                        } else {
                            format!(
                                "{} d{}",
                                r.calibration_age_days,
                                opt(r.calibration_date.as_deref(), |d| format!(" ({d})"))
                            )
                        };
                        let _ = write!(
                            h,
                            "<td class=\"num value\">{}</td><td class=\"num\">{:.2} ± {:.2}</td><td class=\"num\">{:.1}</td><td{}>{}</td><td>{}</td>",
                            esc(&value),
                            r.arc_length_m,
                            r.std_m,
                            r.settling_s,
                            if bad { " class=\"bad\"" } else { "" },
                            esc(&flag_words(r.flags).join(", ")),
                            esc(&cal)
                        );
                    }
                }
            }
            let _ = writeln!(h, "</tr>");
        }
        let _ = writeln!(h, "</table></div>");
        let _ = writeln!(
            h,
            "<p class=\"note\">From <code>pipebot/measurement</code>: the mean of the settling \
             window at each stop, the stop's arc length from A with the localizer's σ, the \
             time from the dwell's start to the settled window's end, the measurement's flags \
             and the probe's calibration age (its date worked back from the measurement's \
             date). A shaded row stands out from its quantity's other values in the same \
             recording.</p>"
        );
    }

    fn quantity_plots(&self, h: &mut String) {
        let ins = self.inspections;
        let mut quantities: Vec<Quantity> = ins
            .iter()
            .flat_map(|x| x.rows.iter().filter_map(|r| r.quantity))
            .collect();
        quantities.sort_by_key(|q| *q as u8);
        quantities.dedup();
        if quantities.is_empty() {
            return;
        }
        let _ = writeln!(h, "<h2 id=\"along\">Along the route</h2>");
        let x_range = Some((0.0, self.length_m()));
        for q in quantities {
            let series: Vec<Series> = ins
                .iter()
                .enumerate()
                .map(|(i, x)| {
                    let rows: Vec<&Row> = x
                        .rows
                        .iter()
                        .filter(|r| r.quantity == Some(q) && r.has_value())
                        .collect();
                    Series {
                        name: x.label.clone(),
                        colour: colour(i),
                        points: rows.iter().map(|r| (r.arc_length_m, r.value)).collect(),
                        markers: true,
                        x_error: rows.iter().map(|r| r.std_m).collect(),
                        labels: rows
                            .iter()
                            .map(|r| {
                                format!(
                                    "{} {} at {:.2} ± {:.2} m ({})",
                                    format_value(r.quantity, r.value),
                                    q.unit(),
                                    r.arc_length_m,
                                    r.std_m,
                                    flag_words(r.flags).join(", ")
                                )
                            })
                            .collect(),
                        dashed: false,
                    }
                })
                .collect();
            let missing: usize = ins
                .iter()
                .flat_map(|x| &x.rows)
                .filter(|r| r.quantity == Some(q) && !r.has_value())
                .count();
            let title = format!("{} along the route", quantity_title(q));
            let y = format!("{}, {}", quantity_title(q), q.unit());
            let id = format!("plot-{}", q.key());
            let chart = Chart {
                id: &id,
                title: &title,
                x_label: "arc length from A, m",
                y_label: &y,
                series: &series,
                x_range,
            };
            let _ = writeln!(h, "{}", chart.render());
            if missing > 0 {
                let _ = writeln!(
                    h,
                    "<p class=\"note\">{missing} measurement(s) without a reading are not plotted.</p>"
                );
            }
        }
    }

    fn traces(&self, h: &mut String) {
        let ins = self.inspections;
        let _ = writeln!(h, "<h2 id=\"traces\">During the mission</h2>");
        let two = |f: &dyn Fn(&Inspection) -> &Vec<(f64, f64)>| -> Vec<Series> {
            ins.iter()
                .enumerate()
                .map(|(i, x)| Series::line(x.label.clone(), colour(i), f(x).clone()))
                .collect()
        };
        let charts: [(&str, &str, &str, Vec<Series>); 4] = [
            (
                "trace-phi",
                "Attitude φ (pipebot/attitude)",
                "φ, degrees",
                two(&|x| &x.traces.phi_deg),
            ),
            (
                "trace-psi",
                "Attitude ψ (pipebot/attitude)",
                "ψ, degrees",
                two(&|x| &x.traces.psi_deg),
            ),
            (
                "trace-speed",
                "Speed along the pipe",
                "speed, m/s",
                two(&|x| &x.traces.speed_m_s),
            ),
            (
                "trace-pressure",
                "Line pressure (pipebot/pressure)",
                "gauge pressure, kPa",
                two(&|x| &x.traces.pressure_kpa),
            ),
        ];
        for (id, title, y, series) in &charts {
            let chart = Chart {
                id,
                title,
                x_label: "time from the mission's start, s",
                y_label: y,
                series,
                x_range: None,
            };
            let _ = writeln!(h, "{}", chart.render());
        }
        let sources: Vec<String> = ins
            .iter()
            .map(|x| format!("{}: {}", esc(&x.label), x.traces.speed_source))
            .collect();
        let _ = writeln!(
            h,
            "<p class=\"note\">Against each recording's own time from its mission's start. \
             Speed from {}. Pressure: the valid samples of the line-pressure transducer.</p>",
            sources.join("; ")
        );
    }

    fn alarms(&self, h: &mut String) {
        let ins = self.inspections;
        let _ = writeln!(h, "<h2 id=\"alarms\">Alarms and faults</h2>");
        let lanes: Vec<Lane<'_>> = ins
            .iter()
            .map(|x| Lane {
                label: &x.label,
                events: x
                    .events
                    .iter()
                    .map(|e| (e.t_s, e.severity, format!("{}: {}", e.source, e.what)))
                    .collect(),
                duration_s: x.summary.duration_s.unwrap_or(0.0),
            })
            .collect();
        let _ = writeln!(h, "{}", svg::timeline(&lanes));
        for (i, x) in ins.iter().enumerate() {
            let _ = writeln!(
                h,
                "<h3><span class=\"swatch\" style=\"background:{}\"></span>{}</h3>",
                colour(i),
                esc(&x.label)
            );
            if x.events.is_empty() {
                let _ = writeln!(
                    h,
                    "<p class=\"note\">No alarm, fault or state change recorded.</p>"
                );
                continue;
            }
            let _ = writeln!(
                h,
                "<table class=\"events\"><tr><th>Time, s</th><th>UTC</th><th>Severity</th><th>Source</th><th>What</th></tr>"
            );
            for e in &x.events {
                let _ = writeln!(
                    h,
                    "<tr><td class=\"num\">{:.1}</td><td>{}</td><td class=\"sev-{}\">{}</td><td>{}</td><td>{}</td></tr>",
                    e.t_s,
                    esc(e.utc.as_deref().unwrap_or("—")),
                    e.severity.name(),
                    e.severity.name(),
                    esc(&e.source),
                    esc(&e.what)
                );
            }
            let _ = writeln!(h, "</table>");
        }
        let _ = writeln!(
            h,
            "<p class=\"note\">From the watchdog's <code>pipebot/safety</code> (each change of \
             mode, reason or alarm), the navigator's <code>pipebot/mission/status</code> (each \
             change of state), the components' <code>pipebot/heartbeat</code> (each change \
             of state or restart after the start) and the probes' \
             <code>pipebot/probe/reading</code> (the first fault of each kind per probe, with \
             the count).</p>"
        );
    }

    fn calibration(&self, h: &mut String) {
        let ins = self.inspections;
        let _ = writeln!(
            h,
            "<h2 id=\"calibration\">Probes and their calibration</h2>"
        );
        let mut codes: Vec<u8> = ins.iter().flat_map(|x| x.probes.keys().copied()).collect();
        codes.sort_unstable();
        codes.dedup();
        if codes.is_empty() {
            let _ = writeln!(
                h,
                "<p class=\"note\">No probe readings or measurements recorded.</p>"
            );
            return;
        }
        let _ = writeln!(
            h,
            "<table id=\"calibration-table\"><tr><th>Probe</th><th>Recording</th><th>Calibration points</th><th>Calibration age</th><th>Calibrated on</th><th>Readings</th><th>Faults</th></tr>"
        );
        for code in codes {
            for (i, x) in ins.iter().enumerate() {
                let Some(p) = x.probes.get(&code) else {
                    continue;
                };
                let points = match p.calibration_points {
                    None => "not reported".to_owned(),
                    Some(0) => "0 (not calibrated)".to_owned(),
                    Some(n) => n.to_string(),
                };
                let age = match p.calibration_age_days {
                    None => "—".to_owned(),
                    Some(NEVER_CALIBRATED_DAYS) if p.quantity == Quantity::Pressure => {
                        "does not calibrate".into()
                    }
                    Some(NEVER_CALIBRATED_DAYS) => {
                        "<span class=\"bad\">never calibrated</span>".into()
                    }
                    Some(d) => format!(
                        "{d} days{}",
                        if p.stale {
                            " <span class=\"warn\">(stale)</span>"
                        } else {
                            ""
                        }
                    ),
                };
                let faults = if p.faults.is_empty() {
                    "none".to_owned()
                } else {
                    let list: Vec<String> =
                        p.faults.iter().map(|(k, n)| format!("{k} × {n}")).collect();
                    format!(
                        "<span class=\"bad\">{}</span>{}",
                        esc(&list.join(", ")),
                        opt(p.first_fault.as_deref(), |f| format!(
                            "<br><span class=\"note\">first: {}</span>",
                            esc(f)
                        ))
                    )
                };
                let _ = writeln!(
                    h,
                    "<tr><td>{}</td><td><span class=\"swatch\" style=\"background:{}\"></span>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"num\">{}</td><td>{}</td></tr>",
                    esc(quantity_title(p.quantity)),
                    colour(i),
                    esc(&x.label),
                    esc(&points),
                    age,
                    esc(p.calibration_date.as_deref().unwrap_or("—")),
                    p.readings,
                    faults
                );
            }
        }
        let _ = writeln!(h, "</table>");
        let _ = writeln!(
            h,
            "<p class=\"note\">Calibration points: what each circuit last reported \
             (<code>Cal,?</code>, in <code>pipebot/probe/reading</code>). Age: the \
             measurements' <code>calibration_age_days</code>; the date is the measurement's \
             UTC date less that age.</p>"
        );
    }
}
