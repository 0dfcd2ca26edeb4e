//! Validated [`RouteMap`] → canonical TOML text (every value explicit).

use std::fmt::Write as _;

use crate::model::{Action, FORMAT_VERSION, RouteMap, SegmentKind, Turn};

/// A TOML float that reads back to the same `f64` (Rust's shortest round-trip form).
fn num(x: f64) -> String {
    let s = format!("{x:?}");
    if s.contains(['.', 'e', 'E']) || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

/// A TOML basic string on one line.
fn string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04X}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn action(out: &mut String, a: &Action) {
    let _ = writeln!(out, "dwell_s = {}", num(a.dwell_s));
    if let Some(m) = &a.measure {
        let _ = writeln!(out, "measure = {}", string(m));
    }
    let _ = writeln!(out, "stop_distance_m = {}", num(a.stop_distance_m));
}

impl RouteMap {
    /// The map as TOML in this crate's format, with every default written out; reading it back
    /// with [`RouteMap::from_toml_str`] gives an equal map.
    pub fn to_toml_string(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "version = {FORMAT_VERSION}");
        let _ = writeln!(out, "name = {}", string(&self.name));
        if let Some(note) = &self.note {
            let _ = writeln!(out, "note = {}", string(note));
        }
        let _ = writeln!(out, "diameter_m = {}", num(self.diameter_m));
        if let Some(crs) = self.crs() {
            let _ = writeln!(out, "crs = {}", string(crs));
        }
        if let Some(&(_, x, y)) = self.plan_anchors().first() {
            let _ = writeln!(out, "start_x = {}\nstart_y = {}", num(x), num(y));
        }
        for (i, seg) in self.segments.iter().enumerate() {
            let _ = writeln!(
                out,
                "\n[[segment]] # {i}: {:.3}..{:.3} m",
                seg.start_m, seg.end_m
            );
            let _ = writeln!(out, "kind = \"{}\"", seg.kind_name());
            if seg.diameter_m != self.diameter_m {
                let _ = writeln!(out, "diameter_m = {}", num(seg.diameter_m));
            }
            if let Some(note) = &seg.note {
                let _ = writeln!(out, "note = {}", string(note));
            }
            if let Some((x, y)) = seg.plan_end {
                let _ = writeln!(out, "end_x = {}\nend_y = {}", num(x), num(y));
            }
            match &seg.kind {
                SegmentKind::Straight(st) => {
                    let _ = writeln!(out, "length_m = {}", num(st.length_m));
                    let _ = writeln!(out, "inclination_deg = {}", num(st.inclination_deg));
                    let _ = writeln!(out, "flow_m_s = {}", num(st.flow_m_s));
                    if !st.obstacles_at_m.is_empty() {
                        let list: Vec<String> = st.obstacles_at_m.iter().map(|&x| num(x)).collect();
                        let _ = writeln!(out, "obstacles_at_m = [{}]", list.join(", "));
                    }
                }
                SegmentKind::Bend(b) => {
                    let _ = writeln!(out, "angle_deg = {}", num(b.angle_deg));
                    let _ = writeln!(out, "radius_m = {}", num(b.radius_m));
                    match b.turn {
                        Turn::Toward(side) => {
                            let _ = writeln!(out, "turn = \"{}\"", side.name());
                        }
                        Turn::Roll(deg) => {
                            let _ = writeln!(out, "turn_roll_deg = {}", num(deg));
                        }
                    }
                    action(&mut out, &b.action);
                }
                SegmentKind::Tee(t) => {
                    let _ = writeln!(out, "entry = \"{}\"", t.entry.name());
                    let _ = writeln!(out, "exit = \"{}\"", t.exit.name());
                    let _ = writeln!(out, "branch_diameter_m = {}", num(t.branch_diameter_m));
                    action(&mut out, &t.action);
                }
            }
        }
        let _ = writeln!(out, "\n[end]");
        if let Some(note) = &self.end.note {
            let _ = writeln!(out, "note = {}", string(note));
        }
        if let Some(cap) = self.end.cap_after_m {
            let _ = writeln!(out, "cap_after_m = {}", num(cap));
        }
        action(&mut out, &self.end.action);
        out
    }
}
