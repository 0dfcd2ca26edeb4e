//! The report's figures as inline SVG: charts of values along the arc length and traces
//! against time, the route's schematic with the stops and the measurements, and the
//! timeline of alarms and faults. Plain SVG elements, no script, sized by a `viewBox` so a
//! browser scales them to the page.

use std::fmt::Write;

use pipebot_route::{RouteMap, SegmentKind, TeeExit};

use super::esc;
use super::model::Severity;

/// Colours of the recordings' series, in order (repeated beyond six).
pub const PALETTE: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// The colour of recording `i`.
pub fn colour(i: usize) -> &'static str {
    PALETTE[i % PALETTE.len()]
}

/// Chart width, SVG units (the page scales it).
const W: f64 = 900.0;
/// Chart height.
const H: f64 = 260.0;
/// Margins: left, right, top, bottom.
const ML: f64 = 70.0;
const MR: f64 = 20.0;
const MT: f64 = 30.0;
const MB: f64 = 40.0;
/// Most points drawn per line: one min and one max per horizontal unit.
const MAX_LINE_POINTS: usize = 2 * (W as usize);

/// A series of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Stroke colour.
    pub colour: &'static str,
    /// The points (x, y); non-finite ones are gaps.
    pub points: Vec<(f64, f64)>,
    /// Draw each point as a marker with its values (measurements), rather than a line only.
    pub markers: bool,
    /// Per point: the ± horizontal error (σ of the arc length), drawn as a bar.
    pub x_error: Vec<f64>,
    /// Per point: the text of its tooltip (`<title>`).
    pub labels: Vec<String>,
    /// Dashed line (a second quantity of the same recording).
    pub dashed: bool,
}

impl Series {
    /// A line of `points`.
    pub fn line(name: impl Into<String>, colour: &'static str, points: Vec<(f64, f64)>) -> Self {
        Series {
            name: name.into(),
            colour,
            points,
            markers: false,
            x_error: Vec::new(),
            labels: Vec::new(),
            dashed: false,
        }
    }
}

/// A chart: axes, series and legend.
#[derive(Debug, Clone)]
pub struct Chart<'a> {
    /// Id of the `<svg>` element (for the tests and links).
    pub id: &'a str,
    /// Caption above the plot area.
    pub title: &'a str,
    /// x axis label with its unit.
    pub x_label: &'a str,
    /// y axis label with its unit.
    pub y_label: &'a str,
    /// The series.
    pub series: &'a [Series],
    /// Force the x range (route length); `None`: the data's.
    pub x_range: Option<(f64, f64)>,
}

/// "Nice" tick positions covering `lo..hi`, about five of them.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return vec![lo];
    }
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| span / s <= 6.0)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 && out.len() < 20 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

/// A tick's text: as many decimals as the step needs.
fn tick_text(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 || step <= 0.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}

/// The data's range with a margin; a single value gets ±1 (or ±10 %).
fn range(values: impl Iterator<Item = f64>, pad: bool) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return None;
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        let d = (hi.abs() * 0.1).max(1.0);
        return Some((lo - d, hi + d));
    }
    let m = if pad { (hi - lo) * 0.08 } else { 0.0 };
    Some((lo - m, hi + m))
}

/// At most [`MAX_LINE_POINTS`] points of `points` (sorted by x): per horizontal unit the
/// first, lowest and highest, so a spike survives the thinning.
fn thin(points: &[(f64, f64)], x0: f64, x1: f64) -> Vec<(f64, f64)> {
    if points.len() <= MAX_LINE_POINTS {
        return points.to_vec();
    }
    let buckets = MAX_LINE_POINTS / 2;
    let span = (x1 - x0).max(f64::MIN_POSITIVE);
    let mut out = Vec::with_capacity(MAX_LINE_POINTS + 2);
    let mut i = 0;
    while i < points.len() {
        let b = (((points[i].0 - x0) / span) * buckets as f64).floor();
        let mut lo = points[i];
        let mut hi = points[i];
        let mut gap = false;
        let mut j = i;
        while j < points.len() && (((points[j].0 - x0) / span) * buckets as f64).floor() == b {
            let p = points[j];
            if !p.1.is_finite() {
                gap = true;
            } else if !lo.1.is_finite() || p.1 < lo.1 {
                lo = p;
            } else if !hi.1.is_finite() || p.1 > hi.1 {
                hi = p;
            }
            j += 1;
        }
        let (a, b) = if lo.0 <= hi.0 { (lo, hi) } else { (hi, lo) };
        out.push(a);
        if b != a {
            out.push(b);
        }
        if gap {
            out.push((b.0, f64::NAN));
        }
        i = j.max(i + 1);
    }
    out
}

impl Chart<'_> {
    /// The chart as an `<svg>` element.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let xs = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0));
        let ys = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1));
        let (Some((x0, x1)), Some((y0, y1))) =
            (self.x_range.or_else(|| range(xs, false)), range(ys, true))
        else {
            let _ = write!(
                s,
                r#"<svg id="{}" class="chart empty" viewBox="0 0 {W} 60" role="img"><text x="10" y="35">{}: no data in the recording</text></svg>"#,
                esc(self.id),
                esc(self.title)
            );
            return s;
        };
        let (x0, x1) = if x1 > x0 {
            (x0, x1)
        } else {
            (x0 - 1.0, x0 + 1.0)
        };
        let px = |x: f64| ML + (x - x0) / (x1 - x0) * (W - ML - MR);
        let py = |y: f64| H - MB - (y - y0) / (y1 - y0) * (H - MT - MB);
        let _ = write!(
            s,
            r#"<svg id="{}" class="chart" viewBox="0 0 {W} {H}" role="img" aria-label="{}">"#,
            esc(self.id),
            esc(self.title)
        );
        let _ = write!(
            s,
            r#"<text class="title" x="{ML}" y="18">{}</text>"#,
            esc(self.title)
        );
        // Grid and ticks.
        let xt = ticks(x0, x1);
        let xstep = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
        for t in &xt {
            let x = px(*t);
            let _ = write!(
                s,
                r#"<line class="grid" x1="{x:.1}" y1="{MT}" x2="{x:.1}" y2="{:.1}"/><text class="tick" x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                H - MB,
                H - MB + 14.0,
                tick_text(*t, xstep)
            );
        }
        let yt = ticks(y0, y1);
        let ystep = if yt.len() > 1 { yt[1] - yt[0] } else { 1.0 };
        for t in &yt {
            let y = py(*t);
            let _ = write!(
                s,
                r#"<line class="grid" x1="{ML}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}"/><text class="tick" x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
                W - MR,
                ML - 6.0,
                y + 4.0,
                tick_text(*t, ystep)
            );
        }
        let _ = write!(
            s,
            r#"<rect class="frame" x="{ML}" y="{MT}" width="{:.1}" height="{:.1}"/>"#,
            W - ML - MR,
            H - MT - MB
        );
        let _ = write!(
            s,
            r#"<text class="axis" x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            (ML + W - MR) / 2.0,
            H - 6.0,
            esc(self.x_label)
        );
        let _ = write!(
            s,
            r#"<text class="axis" x="14" y="{:.1}" text-anchor="middle" transform="rotate(-90 14 {:.1})">{}</text>"#,
            (MT + H - MB) / 2.0,
            (MT + H - MB) / 2.0,
            esc(self.y_label)
        );
        for (k, ser) in self.series.iter().enumerate() {
            let mut pts: Vec<(f64, f64)> = ser.points.clone();
            if !ser.markers {
                pts = thin(&pts, x0, x1);
            }
            let _ = write!(
                s,
                r#"<g class="series" data-series="{}" data-points="{}">"#,
                esc(&ser.name),
                ser.points.len()
            );
            // The line, broken at gaps.
            let mut d = String::new();
            let mut pen = false;
            for &(x, y) in &pts {
                if !(x.is_finite() && y.is_finite()) {
                    pen = false;
                    continue;
                }
                let _ = write!(
                    d,
                    "{}{:.1},{:.1} ",
                    if pen { "L" } else { "M" },
                    px(x),
                    py(y)
                );
                pen = true;
            }
            if !d.is_empty() {
                let _ = write!(
                    s,
                    r#"<path d="{}" fill="none" stroke="{}" stroke-width="1.5"{}/>"#,
                    d.trim_end(),
                    ser.colour,
                    if ser.dashed {
                        r#" stroke-dasharray="6 4""#
                    } else {
                        ""
                    }
                );
            }
            if ser.markers {
                for (i, &(x, y)) in ser.points.iter().enumerate() {
                    if !(x.is_finite() && y.is_finite()) {
                        continue;
                    }
                    let e = ser.x_error.get(i).copied().unwrap_or(0.0);
                    if e.is_finite() && e > 0.0 {
                        let _ = write!(
                            s,
                            r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}"/>"#,
                            px((x - e).max(x0)),
                            py(y),
                            px((x + e).min(x1)),
                            py(y),
                            ser.colour
                        );
                    }
                    let label = ser.labels.get(i).map_or("", String::as_str);
                    let _ = write!(
                        s,
                        r#"<circle class="point" cx="{:.1}" cy="{:.1}" r="4" fill="{}" data-x="{x}" data-value="{y}"><title>{}</title></circle>"#,
                        px(x),
                        py(y),
                        ser.colour,
                        esc(label)
                    );
                }
            }
            let _ = write!(s, "</g>");
            // Legend: in the title's row, right-aligned, one entry per series.
            let n = self.series.len();
            let lx = W - MR - 190.0 * (n - k) as f64;
            let ly = 18.0;
            let _ = write!(
                s,
                r#"<line x1="{lx:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}" stroke-width="3"{}/><text class="legend" x="{:.1}" y="{ly:.1}">{}</text>"#,
                ly - 4.0,
                lx + 18.0,
                ly - 4.0,
                ser.colour,
                if ser.dashed {
                    r#" stroke-dasharray="6 4""#
                } else {
                    ""
                },
                lx + 24.0,
                esc(&ser.name)
            );
        }
        s.push_str("</svg>");
        s
    }
}

/// A measurement's place on the schematic: recording index, arc length, label.
#[derive(Debug, Clone)]
pub struct Mark {
    /// Which recording (its colour).
    pub recording: usize,
    /// Arc length from A, m.
    pub arc_length_m: f64,
    /// Tooltip text.
    pub label: String,
}

/// The route's centreline drawn in a plane: straights along the heading, bends turning it
/// by their angle's plan part (left and right; up and down bends are marked, not turned),
/// tees turning 90° when the robot takes the branch. Points every ≤ 0.5 % of the route.
struct Drawn {
    /// (arc length, x, y) along the drawing; y up.
    path: Vec<(f64, f64, f64)>,
}

impl Drawn {
    fn of(route: &RouteMap) -> Self {
        let total = route.total_length_m().max(1e-9);
        let step = total / 400.0;
        let (mut x, mut y, mut heading) = (0.0f64, 0.0f64, 0.0f64);
        let mut path = vec![(0.0, 0.0, 0.0)];
        for seg in route.segments() {
            let len = seg.length_m();
            // Heading change over the segment, rad (+ left).
            let turn = match &seg.kind {
                SegmentKind::Straight(_) => 0.0,
                SegmentKind::Bend(b) => {
                    b.angle_deg.to_radians() * b.turn.roll_deg().to_radians().cos()
                }
                SegmentKind::Tee(t) => match t.exit {
                    TeeExit::Straight => 0.0,
                    TeeExit::Branch(side) | TeeExit::Run(side) => {
                        std::f64::consts::FRAC_PI_2 * side.roll_deg().to_radians().cos()
                    }
                },
            };
            let n = ((len / step).ceil() as usize).clamp(1, 400);
            for i in 0..n {
                let ds = len / n as f64;
                let h = heading + turn * (i as f64 + 0.5) / n as f64;
                x += ds * h.cos();
                y += ds * h.sin();
                path.push((seg.start_m + ds * (i + 1) as f64, x, y));
            }
            heading += turn;
        }
        Drawn { path }
    }

    /// The drawing's point at arc length `s` (clamped to the route).
    fn at(&self, s: f64) -> (f64, f64) {
        let p = &self.path;
        let i = p.partition_point(|q| q.0 < s);
        if i == 0 {
            return (p[0].1, p[0].2);
        }
        if i >= p.len() {
            let l = p[p.len() - 1];
            return (l.1, l.2);
        }
        let (a, b) = (p[i - 1], p[i]);
        let f = if b.0 > a.0 {
            (s - a.0) / (b.0 - a.0)
        } else {
            0.0
        };
        (a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2))
    }
}

/// The route's schematic: with a route map, its centreline in a plane with the
/// configurations, the stops and the measurements; without one, a straight line by arc
/// length from 0 to `length_m`.
pub fn schematic(route: Option<&RouteMap>, length_m: f64, marks: &[Mark]) -> String {
    let mut s = String::new();
    let (sw, sh) = (W, 380.0);
    let pad = 50.0;
    let drawn = route.map(Drawn::of);
    let total = route.map_or(length_m, RouteMap::total_length_m).max(1e-6);
    let pts: Vec<(f64, f64, f64)> = match &drawn {
        Some(d) => d.path.clone(),
        None => vec![(0.0, 0.0, 0.0), (total, total, 0.0)],
    };
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(_, x, y) in &pts {
        xmin = xmin.min(x);
        xmax = xmax.max(x);
        ymin = ymin.min(y);
        ymax = ymax.max(y);
    }
    let scale = ((sw - 2.0 * pad) / (xmax - xmin).max(1e-9))
        .min((sh - 2.0 * pad) / (ymax - ymin).max(1e-9));
    let ox = pad + ((sw - 2.0 * pad) - (xmax - xmin) * scale) / 2.0;
    let oy = pad + ((sh - 2.0 * pad) - (ymax - ymin) * scale) / 2.0;
    let map = |x: f64, y: f64| (ox + (x - xmin) * scale, sh - oy - (y - ymin) * scale);
    let at = |arc: f64| -> (f64, f64) {
        let (x, y) = match &drawn {
            Some(d) => d.at(arc),
            None => (arc.clamp(0.0, total), 0.0),
        };
        map(x, y)
    };
    let _ = write!(
        s,
        r#"<svg id="route-schematic" class="chart" viewBox="0 0 {sw} {sh}" role="img" aria-label="route schematic">"#
    );
    let mut d = String::new();
    for (i, &(_, x, y)) in pts.iter().enumerate() {
        let (a, b) = map(x, y);
        let _ = write!(d, "{}{a:.1},{b:.1} ", if i == 0 { "M" } else { "L" });
    }
    let _ = write!(
        s,
        r##"<path class="pipe" d="{}" fill="none" stroke="#9aa5b1" stroke-width="9" stroke-linecap="round"/>"##,
        d.trim_end()
    );
    let (ax, ay) = at(0.0);
    let (bx, by) = at(total);
    let _ = write!(
        s,
        r#"<text class="endpoint" x="{:.1}" y="{:.1}">A</text><text class="endpoint" x="{:.1}" y="{:.1}">B</text>"#,
        ax - 8.0,
        ay - 12.0,
        bx + 6.0,
        by - 12.0
    );
    if let Some(route) = route {
        for seg in route.segments() {
            if let SegmentKind::Straight(st) = &seg.kind {
                let (x, y) = at((seg.start_m + seg.end_m) / 2.0);
                let _ = write!(
                    s,
                    r#"<text class="seglen" x="{x:.1}" y="{:.1}" text-anchor="middle">{:.1} m</text>"#,
                    y + 20.0,
                    st.length_m
                );
            }
        }
        for c in route.configurations() {
            let (x, y) = at((c.start_m() + c.end_m()) / 2.0);
            let what = match (c.bend(), c.tee()) {
                (Some(b), _) => format!("bend {:.0}°", b.angle_deg),
                (_, Some(t)) => format!("tee {}", t.exit.name()),
                _ => String::new(),
            };
            let _ = write!(
                s,
                r##"<circle class="config" cx="{x:.1}" cy="{y:.1}" r="7" fill="#fff" stroke="#333" stroke-width="2"><title>{} {} at {:.2}–{:.2} m</title></circle><text class="configlabel" x="{:.1}" y="{:.1}">{} {}</text>"##,
                c.label(),
                esc(&what),
                c.start_m(),
                c.end_m(),
                x + 9.0,
                y - 9.0,
                c.label(),
                esc(&what)
            );
            let (sx, sy) = at(c.stop_at_m());
            let _ = write!(
                s,
                r##"<rect class="stop" x="{:.1}" y="{:.1}" width="6" height="6" fill="#333"><title>stop before {} at {:.2} m</title></rect>"##,
                sx - 3.0,
                sy - 3.0,
                c.label(),
                c.stop_at_m()
            );
        }
        let (sx, sy) = at(route.end_stop_at_m());
        let _ = write!(
            s,
            r##"<rect class="stop" x="{:.1}" y="{:.1}" width="6" height="6" fill="#333"><title>stop before B at {:.2} m</title></rect>"##,
            sx - 3.0,
            sy - 3.0,
            route.end_stop_at_m()
        );
    } else {
        for t in ticks(0.0, total) {
            let (x, y) = at(t);
            let _ = write!(
                s,
                r#"<text class="seglen" x="{x:.1}" y="{:.1}" text-anchor="middle">{t} m</text>"#,
                y + 24.0
            );
        }
    }
    for m in marks {
        let (x, y) = at(m.arc_length_m);
        let dy = -4.0 * m.recording as f64;
        let _ = write!(
            s,
            r#"<circle class="measured" cx="{x:.1}" cy="{:.1}" r="4" fill="{}" data-arc="{}"><title>{}</title></circle>"#,
            y + dy,
            colour(m.recording),
            m.arc_length_m,
            esc(&m.label)
        );
    }
    s.push_str("</svg>");
    s
}

/// One lane of the timeline: a recording's events (t in s, severity, text).
pub struct Lane<'a> {
    /// The recording's label.
    pub label: &'a str,
    /// Its events.
    pub events: Vec<(f64, Severity, String)>,
    /// Its mission's duration, s (the lane's length).
    pub duration_s: f64,
}

/// The colour of a severity.
pub fn severity_colour(s: Severity) -> &'static str {
    match s {
        Severity::Info => "#6b7785",
        Severity::Warning => "#e8a317",
        Severity::Alarm => "#c62828",
    }
}

/// Every event on a time axis, one lane per recording.
pub fn timeline(lanes: &[Lane<'_>]) -> String {
    let mut s = String::new();
    let lane_h = 40.0;
    let h = MT + MB + lane_h * lanes.len().max(1) as f64;
    let t1 = lanes
        .iter()
        .flat_map(|l| l.events.iter().map(|e| e.0).chain([l.duration_s]))
        .filter(|t| t.is_finite())
        .fold(1.0f64, f64::max);
    let t0 = lanes
        .iter()
        .flat_map(|l| l.events.iter().map(|e| e.0))
        .filter(|t| t.is_finite())
        .fold(0.0f64, f64::min);
    let left = 150.0;
    let px = |t: f64| left + (t - t0) / (t1 - t0) * (W - left - MR);
    let _ = write!(
        s,
        r#"<svg id="timeline" class="chart" viewBox="0 0 {W} {h}" role="img" aria-label="timeline of alarms and faults">"#
    );
    let xt = ticks(t0, t1);
    let step = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
    for t in &xt {
        let x = px(*t);
        let _ = write!(
            s,
            r#"<line class="grid" x1="{x:.1}" y1="{MT}" x2="{x:.1}" y2="{:.1}"/><text class="tick" x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            h - MB,
            h - MB + 14.0,
            tick_text(*t, step)
        );
    }
    let _ = write!(
        s,
        r#"<text class="axis" x="{:.1}" y="{:.1}" text-anchor="middle">time from the mission's start, s</text>"#,
        (left + W - MR) / 2.0,
        h - 6.0
    );
    for (i, lane) in lanes.iter().enumerate() {
        let y = MT + lane_h * (i as f64 + 0.5);
        let _ = write!(
            s,
            r##"<text class="legend" x="6" y="{:.1}" fill="{}">{}</text><line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ccc" stroke-width="2"/>"##,
            y + 4.0,
            colour(i),
            esc(lane.label),
            px(t0),
            px(lane.duration_s.max(t0))
        );
        for (t, sev, text) in &lane.events {
            if !t.is_finite() {
                continue;
            }
            let r = match sev {
                Severity::Info => 4.0,
                Severity::Warning => 6.0,
                Severity::Alarm => 8.0,
            };
            let _ = write!(
                s,
                r#"<circle class="event {}" cx="{:.1}" cy="{y:.1}" r="{r}" fill="{}" data-t="{t:.3}"><title>{t:.1} s: {}</title></circle>"#,
                sev.name(),
                px(*t),
                severity_colour(*sev),
                esc(text)
            );
        }
    }
    s.push_str("</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 10.0), [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(-0.37, 0.52);
        assert!(t.len() >= 3 && t.len() <= 10, "{t:?}");
        assert_eq!(ticks(3.0, 3.0), [3.0]);
    }

    #[test]
    fn thinning_keeps_spikes_and_bounds_the_points() {
        let mut pts: Vec<(f64, f64)> = (0..100_000).map(|i| (i as f64, 0.0)).collect();
        pts[54_321].1 = 99.0;
        let t = thin(&pts, 0.0, 99_999.0);
        assert!(t.len() <= MAX_LINE_POINTS + 2, "{}", t.len());
        assert!(t.iter().any(|p| p.1 == 99.0));
    }

    #[test]
    fn a_chart_without_data_says_so() {
        let c = Chart {
            id: "x",
            title: "φ <none>",
            x_label: "t",
            y_label: "deg",
            series: &[],
            x_range: None,
        };
        let svg = c.render();
        assert!(
            svg.contains("no data") && svg.contains("&lt;none&gt;"),
            "{svg}"
        );
    }
}
