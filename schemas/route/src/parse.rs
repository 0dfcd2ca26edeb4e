//! TOML text → validated [`RouteMap`], collecting every problem with its place in the file.
//!
//! This file reads the document: the header, the list of segments, the `[end]` table, the
//! keys each table may hold and the checks across segments (total length, stops), then
//! assigns arc lengths. Each segment kind is read in `segment`; what any TOML file needs —
//! typed reads with "expected …" messages (`fields`) and the problems collected, cut and
//! placed by line and column (`diagnostics`) — is apart from the route's own words.

use std::ops::Range;

use toml::de::{DeTable, DeValue};

use crate::error::{Diagnostic, ErrorKind};
use crate::load::MAX_SEGMENTS;
use crate::model::{
    End, FORMAT_VERSION, INCH_M, MAX_BRANCH_DIAMETER_M, MAX_DIAMETER_M, MAX_ROUTE_LENGTH_M,
    MIN_BRANCH_DIAMETER_M, MIN_DIAMETER_M, RouteMap, Segment, SegmentKind,
};

mod diagnostics;
mod fields;
mod plan;
mod segment;

use diagnostics::{fmt_list, levenshtein, n, quoted, type_name};
use fields::{Field, Tbl};

/// Slack for comparisons of lengths computed from sums of decimal inputs, m.
const LENGTH_TOLERANCE_M: f64 = 1e-6;

/// Slack for the diameter range (so `diameter_in = 9` and `diameter_m = 0.2286` both pass).
const DIAMETER_TOLERANCE_M: f64 = 1e-9;

const ROOT_KEYS: &[&str] = &[
    "version",
    "name",
    "note",
    "diameter_m",
    "diameter_in",
    "segment",
    "end",
    "crs",
    "start_x",
    "start_y",
];

const STRAIGHT_KEYS: &[&str] = &[
    "kind",
    "note",
    "diameter_m",
    "diameter_in",
    "length_m",
    "inclination_deg",
    "flow_m_s",
    "obstacles_at_m",
    "end_x",
    "end_y",
];

const BEND_KEYS: &[&str] = &[
    "kind",
    "note",
    "diameter_m",
    "diameter_in",
    "angle_deg",
    "radius_m",
    "radius_d",
    "turn",
    "turn_roll_deg",
    "dwell_s",
    "measure",
    "stop_distance_m",
    "end_x",
    "end_y",
];

const TEE_KEYS: &[&str] = &[
    "kind",
    "note",
    "diameter_m",
    "diameter_in",
    "entry",
    "exit",
    "branch_diameter_m",
    "branch_diameter_in",
    "dwell_s",
    "measure",
    "stop_distance_m",
    "end_x",
    "end_y",
];

const END_KEYS: &[&str] = &[
    "note",
    "cap_after_m",
    "dwell_s",
    "measure",
    "stop_distance_m",
];

/// Segment as parsed, before arc lengths are assigned.
struct Parsed {
    kind: SegmentKind,
    diameter_m: f64,
    note: Option<String>,
    span: Range<usize>,
    /// Plan coordinates of the segment's end (`end_x`, `end_y`).
    plan_end: Option<(f64, f64)>,
}

struct Parser<'t> {
    text: &'t str,
    origin: &'t str,
    /// Problems found, not yet placed (line and column 0); at most `2 * MAX_DIAGNOSTICS`.
    diags: Vec<Diagnostic>,
    /// Problems left out of `diags` because earlier ones in file order filled it.
    dropped: usize,
    /// Byte offset of the first problem left out (in file order).
    first_dropped: usize,
    /// Once the list was cut: the offset of the last problem kept. A problem found later at or
    /// after it would be cut too, so it is only counted.
    cutoff: usize,
}

/// Parse and validate; on failure every problem found, in file order.
pub(crate) fn parse(text: &str, origin: &str) -> Result<RouteMap, Vec<Diagnostic>> {
    let mut p = Parser {
        text,
        origin,
        diags: Vec::new(),
        dropped: 0,
        first_dropped: usize::MAX,
        cutoff: usize::MAX,
    };
    let doc = match DeTable::parse(text) {
        Ok(doc) => doc,
        Err(e) => {
            let span = e.span().unwrap_or(0..0);
            p.push(
                &span,
                "",
                ErrorKind::Syntax,
                format!("TOML syntax error: {}", e.message()),
            );
            return Err(p.finish());
        }
    };
    let map = p.document(doc.get_ref());
    if !p.diags.is_empty() {
        return Err(p.finish());
    }
    match map {
        Some(map) => Ok(map),
        None => {
            // Every path that returns None records a diagnostic first; keep the promise anyway.
            p.push(&(0..0), "", ErrorKind::InvalidValue, "invalid route map");
            Err(p.finish())
        }
    }
}

impl<'t> Parser<'t> {
    /// Reports keys not in `allowed`; `kind` names the table for the message.
    fn check_keys(&mut self, t: &Tbl<'_, '_>, what: &str) {
        let allowed = t.allowed;
        for (key, _) in t.table.iter() {
            let name: &str = key.get_ref();
            if allowed.contains(&name) || self.counted_only(&key.span()) {
                continue;
            }
            let owner = [
                ("a straight", STRAIGHT_KEYS),
                ("a bend", BEND_KEYS),
                ("a tee", TEE_KEYS),
                ("the [end] table", END_KEYS),
                ("the map header", ROOT_KEYS),
            ]
            .into_iter()
            .find(|(_, keys)| keys.contains(&name))
            .map(|(owner, _)| owner);
            let hint = match owner {
                Some(owner) => format!(" ({} is a key of {owner})", quoted(name)),
                // Only keys within two characters of the name's length can be within two
                // edits of it: a long garbage key (a fuzzer's, 6 kB) costs nothing then, where
                // the distance to each of the allowed keys took 1.8 s for one such map.
                None => allowed
                    .iter()
                    .filter(|k| name.chars().count().abs_diff(k.chars().count()) <= 2)
                    .map(|k| (levenshtein(name, k), *k))
                    .filter(|(d, k)| *d <= 2 && *d < k.len() / 2 + 1)
                    .min()
                    .map(|(_, k)| format!(" (did you mean `{k}`?)"))
                    .unwrap_or_default(),
            };
            self.push(
                &key.span(),
                &t.key(name),
                ErrorKind::UnknownKey,
                format!(
                    "unknown key {} in {what}{hint}; expected one of: {}",
                    quoted(name),
                    fmt_list(allowed)
                ),
            );
        }
    }

    /// A diameter given in metres (`key_m`) or inches (`key_in`), exactly one of them.
    /// `traversed`: the robot travels through this pipe, so it must be in the supported range.
    fn diameter(
        &mut self,
        t: &Tbl<'_, '_>,
        key_m: &str,
        key_in: &str,
        required: bool,
        traversed: bool,
    ) -> Field<f64> {
        let m = self.number(t, key_m, "inner diameter in metres");
        let inch = self.number(t, key_in, "inner diameter in inches");
        let (d, span, key) = match (m, inch) {
            (Field::Got(_, _), Field::Got(_, span)) => {
                self.push(
                    &span,
                    &t.key(key_in),
                    ErrorKind::Conflict,
                    format!("give either `{key_m}` or `{key_in}`, not both"),
                );
                return Field::Bad;
            }
            (Field::Bad, _) | (_, Field::Bad) => return Field::Bad,
            (Field::Got(d, span), Field::Absent) => (d, span, key_m),
            (Field::Absent, Field::Got(d, span)) => (d * INCH_M, span, key_in),
            (Field::Absent, Field::Absent) => {
                if required {
                    self.missing(
                        t,
                        key_m,
                        &format!("the pipe's inner diameter in metres (or `{key_in}` in inches)"),
                    );
                    return Field::Bad;
                }
                return Field::Absent;
            }
        };
        let given = if key == key_in {
            format!("{} in ({} m)", n(d / INCH_M), n(d))
        } else {
            format!("{} m ({:.1} in)", n(d), d / INCH_M)
        };
        // Comparisons are written so that a NaN fails them (it cannot reach here: `number`
        // refuses it, and a finite inch value times INCH_M stays finite).
        if traversed {
            let above_min = d >= MIN_DIAMETER_M - DIAMETER_TOLERANCE_M;
            let below_max = d <= MAX_DIAMETER_M + DIAMETER_TOLERANCE_M;
            if !above_min {
                self.push(
                    &span,
                    &t.key(key),
                    ErrorKind::OutOfRange,
                    format!(
                        "diameter {given} is below the robot's range \
                         {MIN_DIAMETER_M}–{MAX_DIAMETER_M} m (9–20 in): its arms cannot fold that far"
                    ),
                );
                return Field::Bad;
            }
            if !below_max {
                self.push(
                    &span,
                    &t.key(key),
                    ErrorKind::OutOfRange,
                    format!(
                        "diameter {given} is beyond the robot's range \
                         {MIN_DIAMETER_M}–{MAX_DIAMETER_M} m (9–20 in): its arms cannot reach the wall"
                    ),
                );
                return Field::Bad;
            }
        } else {
            // A branch the robot only passes: any real pipe size, its width being the tee's
            // length straight on.
            let ok = (MIN_BRANCH_DIAMETER_M - DIAMETER_TOLERANCE_M
                ..=MAX_BRANCH_DIAMETER_M + DIAMETER_TOLERANCE_M)
                .contains(&d);
            let given = if key == key_in {
                format!("{} in", n(d / INCH_M))
            } else {
                format!("{} m", n(d))
            };
            let range = if key == key_in {
                format!(
                    "{} <= {key} <= {}",
                    n(MIN_BRANCH_DIAMETER_M / INCH_M),
                    n(MAX_BRANCH_DIAMETER_M / INCH_M)
                )
            } else {
                format!(
                    "{MIN_BRANCH_DIAMETER_M} <= {key} <= {MAX_BRANCH_DIAMETER_M} ({}–{} in)",
                    n(MIN_BRANCH_DIAMETER_M / INCH_M),
                    n(MAX_BRANCH_DIAMETER_M / INCH_M)
                )
            };
            if !self.ensure(
                ok,
                &span,
                t.key(key),
                format!("branch diameter {given} out of range, expected {range}"),
            ) {
                return Field::Bad;
            }
        }
        Field::Got(d, span)
    }

    fn document(&mut self, root: &DeTable<'_>) -> Option<RouteMap> {
        let root = Tbl {
            table: root,
            span: 0..0,
            path: String::new(),
            allowed: ROOT_KEYS,
        };
        self.check_keys(&root, "the map header");

        if let Field::Got(v, span) = self.number(&root, "version", "the format version")
            && v != FORMAT_VERSION as f64
        {
            self.push(
                &span,
                "version",
                ErrorKind::InvalidValue,
                format!(
                    "route-map format version {} is not supported, expected version = {FORMAT_VERSION}",
                    n(v)
                ),
            );
        }

        let name = match self.string(&root, "name", "the route's name") {
            Field::Got(s, span) => {
                if s.trim().is_empty() {
                    self.push(
                        &span,
                        "name",
                        ErrorKind::InvalidValue,
                        "the route's name must not be empty",
                    );
                    None
                } else {
                    Some(s)
                }
            }
            Field::Bad => None,
            Field::Absent => {
                self.missing(&root, "name", "the route's name (a string)");
                None
            }
        };
        let note = self.text_field(&root, "note");
        let crs = self.crs(&root);
        let plan_start = self.plan_point(&root, "start_x", "start_y", "A");
        let diameter = match self.diameter(&root, "diameter_m", "diameter_in", true, true) {
            Field::Got(d, _) => Some(d),
            _ => None,
        };

        let mut parsed: Vec<Option<Parsed>> = Vec::new();
        match root.get("segment") {
            None => self.push(
                &(0..0),
                "segment",
                ErrorKind::EmptyRoute,
                "empty route: no [[segment]] tables; a route needs at least one segment from A to B",
            ),
            Some(v) => match v.get_ref() {
                DeValue::Array(items) if items.is_empty() => self.push(
                    &v.span(),
                    "segment",
                    ErrorKind::EmptyRoute,
                    "empty route: a route needs at least one segment from A to B",
                ),
                DeValue::Array(items) if items.len() > MAX_SEGMENTS => {
                    // Before any segment is looked at: per-segment work is what a huge map
                    // would make expensive.
                    self.push(
                        &items[MAX_SEGMENTS].span(),
                        &format!("segment[{MAX_SEGMENTS}]"),
                        ErrorKind::TooManySegments,
                        format!(
                            "too many segments: the route has {}, at most {MAX_SEGMENTS} are accepted",
                            items.len()
                        ),
                    );
                    return None;
                }
                DeValue::Array(items) => {
                    for (i, item) in items.iter().enumerate() {
                        let path = format!("segment[{i}]");
                        match item.get_ref() {
                            DeValue::Table(table) => {
                                let t = Tbl {
                                    table,
                                    span: item.span(),
                                    path,
                                    allowed: &[],
                                };
                                parsed.push(self.segment(&t, diameter));
                            }
                            other => {
                                let found = type_name(other);
                                self.push(
                                    &item.span(),
                                    &path,
                                    ErrorKind::WrongType,
                                    format!("expected a table ([[segment]]), found {found}"),
                                );
                                parsed.push(None);
                            }
                        }
                    }
                }
                other => {
                    let found = type_name(other);
                    self.push(
                        &v.span(),
                        "segment",
                        ErrorKind::WrongType,
                        format!("expected an array of tables ([[segment]] ...), found {found}"),
                    );
                }
            },
        }

        let (end, end_span) = match root.get("end") {
            None => (Some(End::default()), None),
            Some(v) => match v.get_ref() {
                DeValue::Table(table) => {
                    let t = Tbl {
                        table,
                        span: v.span(),
                        path: "end".to_string(),
                        allowed: END_KEYS,
                    };
                    (self.end(&t), Some(v.span()))
                }
                other => {
                    let found = type_name(other);
                    self.push(
                        &v.span(),
                        "end",
                        ErrorKind::WrongType,
                        format!("expected a table ([end]), found {found}"),
                    );
                    (None, None)
                }
            },
        };

        if !self.diags.is_empty() {
            return None;
        }
        let parsed: Vec<Parsed> = parsed.into_iter().collect::<Option<_>>()?;
        let plan_start = plan_start.ok()?;
        let crs = crs.ok()?;
        self.check_plan(plan_start, crs.as_deref(), &parsed);
        if !self.diags.is_empty() {
            return None;
        }
        let mut map = build(name?, note, diameter?, parsed.iter(), end?);
        let anchors = plan::anchors(plan_start, &map.segments);
        if !anchors.is_empty() {
            map.plan = Some(Box::new(crate::model::Plan { crs, anchors }));
        }
        // Every arc length within the route's limit (and so finite) before anything is
        // computed from them.
        if !self.check_length(&map, &parsed) {
            return None;
        }
        self.check_stops(&map, &parsed, end_span);
        Some(map)
    }

    /// The route's length along the centreline within [`MAX_ROUTE_LENGTH_M`]: refused at the
    /// first segment whose end lies beyond it; false then.
    fn check_length(&mut self, map: &RouteMap, parsed: &[Parsed]) -> bool {
        let Some(i) = map.segments().iter().position(|s| {
            !(s.start_m >= 0.0 && s.end_m >= s.start_m && s.end_m <= MAX_ROUTE_LENGTH_M)
        }) else {
            return true;
        };
        let span = parsed.get(i).map_or(0..0, |p| p.span.clone());
        let reach = map.segments()[i].end_m;
        self.push(
            &span,
            &format!("segment[{i}]"),
            ErrorKind::OutOfRange,
            format!(
                "the route reaches {reach:.2} m at the end of this segment, more than the \
                 {MAX_ROUTE_LENGTH_M} m a route may have"
            ),
        );
        false
    }

    /// Every configuration, and B, must leave room to stop before it: its stop point must not
    /// lie before the end of the previous configuration (or before A).
    fn check_stops(&mut self, map: &RouteMap, parsed: &[Parsed], end_span: Option<Range<usize>>) {
        let mut prev: Option<(usize, String, &'static str)> = None;
        let mut prev_end = 0.0;
        let describe = |prev: &Option<(usize, String, &'static str)>| match prev {
            None => "A".to_string(),
            Some((seg, label, kind)) => format!("the end of {kind} {label} (segment[{seg}])"),
        };
        for c in map.configurations() {
            let gap = c.start_m() - prev_end;
            let stop = c.action().stop_distance_m;
            // Written so that a NaN gap fails (it once passed as inf − inf).
            let room = gap >= stop - LENGTH_TOLERANCE_M;
            if !room {
                let span = parsed.get(c.segment_index).map_or(0..0, |p| p.span.clone());
                let after = describe(&prev);
                let fix = if prev.is_some() {
                    "the straight between them"
                } else {
                    "the straight before it"
                };
                self.push(
                    &span,
                    &format!("segment[{}]", c.segment_index),
                    ErrorKind::TooClose,
                    format!(
                        "{} {} (segment[{}]) starts {gap:.3} m after {after}, less than its stop \
                         distance {stop:.4} m: the robot cannot stop before it; lengthen {fix} \
                         or reduce stop_distance_m",
                        c.kind_name(),
                        c.label(),
                        c.segment_index,
                    ),
                );
            }
            prev = Some((c.segment_index, c.label(), c.kind_name()));
            prev_end = c.end_m();
        }
        let gap = map.total_length_m() - prev_end;
        let stop = map.end().action.stop_distance_m;
        let room = gap >= stop - LENGTH_TOLERANCE_M;
        if !room {
            let span = end_span
                .or_else(|| parsed.last().map(|p| p.span.clone()))
                .unwrap_or(0..0);
            let after = describe(&prev);
            self.push(
                &span,
                "end",
                ErrorKind::TooClose,
                format!(
                    "B (the end of the last segment) lies {gap:.3} m after {after}, less than its \
                     stop distance {stop:.4} m: the robot cannot stop before it; lengthen the last \
                     straight or reduce end.stop_distance_m"
                ),
            );
        }
    }
}

/// Assigns arc lengths and collects the configurations.
fn build<'a>(
    name: String,
    note: Option<String>,
    diameter_m: f64,
    parsed: impl Iterator<Item = &'a Parsed>,
    end: End,
) -> RouteMap {
    let mut s = 0.0;
    let mut segments = Vec::new();
    let mut configurations = Vec::new();
    for (i, p) in parsed.enumerate() {
        let length = match &p.kind {
            SegmentKind::Straight(st) => st.length_m,
            SegmentKind::Bend(b) => b.arc_length_m(),
            SegmentKind::Tee(t) => t.path_length_m(p.diameter_m),
        };
        if !matches!(p.kind, SegmentKind::Straight(_)) {
            configurations.push(i);
        }
        segments.push(Segment {
            kind: p.kind.clone(),
            diameter_m: p.diameter_m,
            note: p.note.clone(),
            start_m: s,
            end_m: s + length,
            plan_end: p.plan_end,
        });
        s += length;
    }
    RouteMap {
        name,
        note,
        diameter_m,
        segments,
        end,
        configurations,
        plan: None,
    }
}
