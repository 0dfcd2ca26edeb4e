//! TOML text → validated [`RouteMap`], collecting every problem with its place in the file.

use std::ops::Range;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::error::{Diagnostic, ErrorKind, LineIndex, MAX_DIAGNOSTICS};
use crate::load::MAX_SEGMENTS;
use crate::model::{
    Action, Bend, DEFAULT_MEASURE_DWELL_S, DEFAULT_STOP_DISTANCE_M, End, FORMAT_VERSION, INCH_M,
    MAX_BEND_RADIUS_M, MAX_BRANCH_DIAMETER_M, MAX_CAP_AFTER_M, MAX_DIAMETER_M, MAX_DWELL_S,
    MAX_FLOW_M_S, MAX_MEASURE_BYTES, MAX_OBSTACLES_PER_STRAIGHT, MAX_ROUTE_LENGTH_M,
    MAX_STOP_DISTANCE_M, MAX_STRAIGHT_LENGTH_M, MIN_BRANCH_DIAMETER_M, MIN_DIAMETER_M, RouteMap,
    Segment, SegmentKind, Side, Straight, Tee, TeeEntry, TeeExit, Turn,
};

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
];
const END_KEYS: &[&str] = &[
    "note",
    "cap_after_m",
    "dwell_s",
    "measure",
    "stop_distance_m",
];

/// A value read from a table: absent, present but unusable (an error was recorded), or usable.
enum Field<T> {
    Absent,
    Bad,
    Got(T, Range<usize>),
}

/// A table being read, with its header span and key path.
struct Tbl<'a, 't> {
    table: &'a DeTable<'t>,
    span: Range<usize>,
    path: String,
    /// The keys this table may hold (once its kind is known).
    allowed: &'static [&'static str],
}

impl<'a, 't> Tbl<'a, 't> {
    fn get(&self, key: &str) -> Option<&'a Spanned<DeValue<'t>>> {
        self.table.get(key)
    }

    fn key(&self, key: &str) -> String {
        if self.path.is_empty() {
            key.to_string()
        } else {
            format!("{}.{}", self.path, key)
        }
    }
}

/// Segment as parsed, before arc lengths are assigned.
struct Parsed {
    kind: SegmentKind,
    diameter_m: f64,
    note: Option<String>,
    span: Range<usize>,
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

fn type_name(v: &DeValue<'_>) -> &'static str {
    match v {
        DeValue::String(_) => "a string",
        DeValue::Integer(_) => "an integer",
        DeValue::Float(_) => "a float",
        DeValue::Boolean(_) => "a boolean",
        DeValue::Datetime(_) => "a date-time",
        DeValue::Array(_) => "an array",
        DeValue::Table(_) => "a table",
    }
}

/// Messages stay on one line whatever the input holds.
fn one_line(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect()
}

/// A user-supplied word, quoted and escaped for a message.
fn quoted(s: &str) -> String {
    let short: String = s.chars().take(60).collect();
    let ellipsis = if short.len() < s.len() { "…" } else { "" };
    format!("`{}{}`", short.escape_debug(), ellipsis)
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = if ca == cb {
                prev
            } else {
                1 + prev.min(cur).min(row[j])
            };
            prev = cur;
        }
    }
    row[b.len()]
}

/// A number for a message: as written for ordinary values, rounded to 6 significant digits
/// when computed, in exponent form when huge or tiny.
fn n(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && !(1e-4..1e7).contains(&a) {
        let shortest = format!("{x:e}");
        if shortest.len() <= 12 {
            return shortest;
        }
        // A computed value (1e308 D × 0.3556 m): 6 significant digits.
        let rounded = format!("{x:.5e}");
        return match rounded.split_once('e') {
            Some((mantissa, exp)) if mantissa.contains('.') => {
                let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
                format!("{mantissa}e{exp}")
            }
            _ => rounded,
        };
    }
    let plain = format!("{x}");
    if plain.len() <= 10 {
        return plain;
    }
    let digits = (5 - a.log10().floor() as i32).clamp(0, 10) as usize;
    let rounded = format!("{x:.digits$}");
    let trimmed = rounded.trim_end_matches('0').trim_end_matches('.');
    trimmed.to_string()
}

fn fmt_list(words: &[&str]) -> String {
    words.join(", ")
}

impl<'t> Parser<'t> {
    fn push(&mut self, span: &Range<usize>, key: &str, kind: ErrorKind, message: impl AsRef<str>) {
        if self.counted_only(span) {
            return;
        }
        let offset = span.start.min(self.text.len());
        // Placed (line, column) in `finish`, only if kept.
        self.diags.push(Diagnostic {
            origin: self.origin.to_string(),
            line: 0,
            column: 0,
            offset,
            key: key.to_string(),
            kind,
            message: one_line(message.as_ref()),
        });
        if self.diags.len() >= 2 * MAX_DIAGNOSTICS {
            self.keep_first();
        }
    }

    /// Keeps the first `MAX_DIAGNOSTICS` problems in file order and counts the rest. The sort
    /// is stable and those kept were pushed before any newer one, so the result is the same as
    /// sorting every problem once and cutting the list.
    fn keep_first(&mut self) {
        self.diags.sort_by_key(|d| d.offset);
        if self.diags.len() > MAX_DIAGNOSTICS {
            self.first_dropped = self.first_dropped.min(self.diags[MAX_DIAGNOSTICS].offset);
            self.dropped += self.diags.len() - MAX_DIAGNOSTICS;
            self.diags.truncate(MAX_DIAGNOSTICS);
            self.cutoff = self.diags[MAX_DIAGNOSTICS - 1].offset;
        }
    }

    /// Counts, without recording, a problem at `span` that the list of the first
    /// `MAX_DIAGNOSTICS` has no room for; its caller then need not build the message.
    fn counted_only(&mut self, span: &Range<usize>) -> bool {
        let offset = span.start.min(self.text.len());
        if offset < self.cutoff {
            return false;
        }
        self.dropped += 1;
        self.first_dropped = self.first_dropped.min(offset);
        true
    }

    /// The problems to report, in file order, placed by line and column; when some were left
    /// out, one last line counts them.
    fn finish(mut self) -> Vec<Diagnostic> {
        self.keep_first();
        if self.dropped > 0 {
            let more = if self.dropped == 1 {
                "problem"
            } else {
                "problems"
            };
            self.diags.push(Diagnostic {
                origin: self.origin.to_string(),
                line: 0,
                column: 0,
                offset: self.first_dropped,
                key: String::new(),
                kind: ErrorKind::TooManyProblems,
                message: format!(
                    "… and {} more {more}; only the first {MAX_DIAGNOSTICS} are listed",
                    self.dropped
                ),
            });
        }
        let lines = LineIndex::new(self.text);
        for d in &mut self.diags {
            (d.line, d.column) = lines.line_col(self.text, d.offset);
        }
        self.diags
    }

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
                None => allowed
                    .iter()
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

    fn number(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) -> Field<f64> {
        let Some(v) = t.get(key) else {
            return Field::Absent;
        };
        let span = v.span();
        let parsed = match v.get_ref() {
            DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
                .map(|x| x as f64)
                .ok()
                .or_else(|| {
                    (i.radix() == 10)
                        .then(|| i.as_str().parse::<f64>().ok())
                        .flatten()
                }),
            DeValue::Float(f) => f.as_str().parse::<f64>().ok(),
            other => {
                let found = type_name(other);
                self.push(
                    &span,
                    &t.key(key),
                    ErrorKind::WrongType,
                    format!("expected a number ({what}), found {found}"),
                );
                return Field::Bad;
            }
        };
        match parsed {
            Some(x) if x.is_finite() => Field::Got(x, span),
            _ => {
                self.push(
                    &span,
                    &t.key(key),
                    ErrorKind::OutOfRange,
                    format!("expected a finite number ({what})"),
                );
                Field::Bad
            }
        }
    }

    fn string(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) -> Field<String> {
        let Some(v) = t.get(key) else {
            return Field::Absent;
        };
        match v.get_ref() {
            DeValue::String(s) => Field::Got(s.to_string(), v.span()),
            other => {
                let found = type_name(other);
                self.push(
                    &v.span(),
                    &t.key(key),
                    ErrorKind::WrongType,
                    format!("expected a string ({what}), found {found}"),
                );
                Field::Bad
            }
        }
    }

    fn missing(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) {
        // A misspelt key is reported as unknown, with the suggestion; once is enough.
        let misspelt = t.table.iter().any(|(k, _)| {
            let k: &str = k.get_ref();
            !t.allowed.contains(&k) && levenshtein(k, key) <= 2
        });
        if !misspelt {
            self.report_missing(t, key, what);
        }
    }

    fn report_missing(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) {
        let span = t.span.clone();
        self.push(
            &span,
            &t.key(key),
            ErrorKind::MissingKey,
            format!("missing key `{key}`: {what}"),
        );
    }

    fn required_number(
        &mut self,
        t: &Tbl<'_, '_>,
        key: &str,
        what: &str,
    ) -> Option<(f64, Range<usize>)> {
        match self.number(t, key, what) {
            Field::Got(x, span) => Some((x, span)),
            Field::Bad => None,
            Field::Absent => {
                self.missing(t, key, what);
                None
            }
        }
    }

    fn optional_number(
        &mut self,
        t: &Tbl<'_, '_>,
        key: &str,
        what: &str,
        default: f64,
    ) -> Option<(f64, Range<usize>)> {
        match self.number(t, key, what) {
            Field::Got(x, span) => Some((x, span)),
            Field::Bad => None,
            Field::Absent => Some((default, t.span.clone())),
        }
    }

    /// Records an out-of-range error unless `ok`; returns `ok`.
    fn ensure(&mut self, ok: bool, span: &Range<usize>, key: String, message: String) -> bool {
        if !ok {
            self.push(span, &key, ErrorKind::OutOfRange, message);
        }
        ok
    }

    /// Free text (`note`, `name`): any string.
    fn text_field(&mut self, t: &Tbl<'_, '_>, key: &str) -> Option<String> {
        match self.string(t, key, "free text") {
            Field::Got(s, _) => Some(s),
            _ => None,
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
        let map = build(name?, note, diameter?, parsed.iter(), end?);
        // Every arc length within the route's limit (and so finite) before anything is
        // computed from them.
        if !self.check_length(&map, &parsed) {
            return None;
        }
        self.check_stops(&map, &parsed, end_span);
        Some(map)
    }

    fn segment(&mut self, t: &Tbl<'_, '_>, default_diameter: Option<f64>) -> Option<Parsed> {
        const KINDS: &str = "expected straight, bend or tee";
        let kind = match self.string(t, "kind", KINDS) {
            Field::Got(k, span) => match k.as_str() {
                "straight" | "bend" | "tee" => k,
                _ => {
                    self.push(
                        &span,
                        &t.key("kind"),
                        ErrorKind::InvalidValue,
                        format!("unknown segment kind {}, {KINDS}", quoted(&k)),
                    );
                    return None;
                }
            },
            Field::Bad => return None,
            Field::Absent => {
                self.report_missing(t, "kind", "the segment's kind, straight, bend or tee");
                return None;
            }
        };
        let (allowed, what) = match kind.as_str() {
            "straight" => (STRAIGHT_KEYS, "a straight"),
            "bend" => (BEND_KEYS, "a bend"),
            _ => (TEE_KEYS, "a tee"),
        };
        let t = &Tbl {
            allowed,
            table: t.table,
            span: t.span.clone(),
            path: t.path.clone(),
        };
        let note = self.text_field(t, "note");
        self.check_keys(t, what);
        let diameter = match self.diameter(t, "diameter_m", "diameter_in", false, true) {
            Field::Got(d, _) => Some(d),
            Field::Absent => default_diameter,
            Field::Bad => None,
        };
        let kind = match kind.as_str() {
            "straight" => self.straight(t).map(SegmentKind::Straight),
            "bend" => self.bend(t, diameter).map(SegmentKind::Bend),
            _ => self.tee(t, diameter).map(SegmentKind::Tee),
        };
        Some(Parsed {
            kind: kind?,
            diameter_m: diameter?,
            note,
            span: t.span.clone(),
        })
    }

    fn straight(&mut self, t: &Tbl<'_, '_>) -> Option<Straight> {
        let length = self.required_number(t, "length_m", "the straight's length in metres");
        let length = length.and_then(|(l, span)| {
            self.ensure(
                l > 0.0 && l <= MAX_STRAIGHT_LENGTH_M,
                &span,
                t.key("length_m"),
                format!(
                    "straight length {} m out of range, expected 0 < length_m <= \
                     {MAX_STRAIGHT_LENGTH_M}",
                    n(l)
                ),
            )
            .then_some(l)
        });
        let inclination = self
            .optional_number(t, "inclination_deg", "degrees, + uphill along travel", 0.0)
            .and_then(|(x, span)| {
                self.ensure(
                    (-90.0..=90.0).contains(&x),
                    &span,
                    t.key("inclination_deg"),
                    format!(
                        "inclination {}° out of range, expected -90 <= inclination_deg <= 90 \
                         (+ uphill along travel)",
                        n(x)
                    ),
                )
                .then_some(x)
            });
        let flow = self
            .optional_number(t, "flow_m_s", "m/s, + along travel", 0.0)
            .and_then(|(x, span)| {
                self.ensure(
                    x.abs() <= MAX_FLOW_M_S,
                    &span,
                    t.key("flow_m_s"),
                    format!(
                        "flow speed {} m/s out of range, expected -{MAX_FLOW_M_S} <= flow_m_s <= \
                         {MAX_FLOW_M_S} (+ along travel)",
                        n(x)
                    ),
                )
                .then_some(x)
            });
        let obstacles = self.obstacles(t, length);
        Some(Straight {
            length_m: length?,
            inclination_deg: inclination?,
            flow_m_s: flow?,
            obstacles_at_m: obstacles?,
        })
    }

    fn obstacles(&mut self, t: &Tbl<'_, '_>, length: Option<f64>) -> Option<Vec<f64>> {
        let key = "obstacles_at_m";
        let Some(v) = t.get(key) else {
            return Some(Vec::new());
        };
        let DeValue::Array(items) = v.get_ref() else {
            let found = type_name(v.get_ref());
            self.push(
                &v.span(),
                &t.key(key),
                ErrorKind::WrongType,
                format!(
                    "expected an array of numbers (m from the straight's start), found {found}"
                ),
            );
            return None;
        };
        if items.len() > MAX_OBSTACLES_PER_STRAIGHT {
            // Before any is looked at, like the segments.
            self.push(
                &v.span(),
                &t.key(key),
                ErrorKind::OutOfRange,
                format!(
                    "{} obstacles, at most {MAX_OBSTACLES_PER_STRAIGHT} are accepted per straight",
                    items.len()
                ),
            );
            return None;
        }
        let mut out = Vec::with_capacity(items.len());
        let mut ok = true;
        for (j, item) in items.iter().enumerate() {
            let item_key = format!("{}[{j}]", t.key(key));
            let x = match item.get_ref() {
                DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
                    .ok()
                    .map(|x| x as f64),
                DeValue::Float(f) => f.as_str().parse::<f64>().ok().filter(|x| x.is_finite()),
                other => {
                    let found = type_name(other);
                    self.push(
                        &item.span(),
                        &item_key,
                        ErrorKind::WrongType,
                        format!("expected a number (m from the straight's start), found {found}"),
                    );
                    ok = false;
                    continue;
                }
            };
            let Some(x) = x else {
                self.push(
                    &item.span(),
                    &item_key,
                    ErrorKind::OutOfRange,
                    "expected a finite number (m)",
                );
                ok = false;
                continue;
            };
            if let Some(l) = length {
                ok &= self.ensure(
                    (0.0..=l).contains(&x),
                    &item.span(),
                    item_key,
                    format!(
                        "obstacle at {} m lies outside the straight, expected 0 <= x <= {}",
                        n(x),
                        n(l)
                    ),
                );
            }
            out.push(x);
        }
        out.sort_by(f64::total_cmp);
        ok.then_some(out)
    }

    fn bend(&mut self, t: &Tbl<'_, '_>, diameter: Option<f64>) -> Option<Bend> {
        let angle = self
            .required_number(t, "angle_deg", "the bend's angle in degrees")
            .and_then(|(a, span)| {
                self.ensure(
                    a > 0.0 && a <= 180.0,
                    &span,
                    t.key("angle_deg"),
                    format!(
                        "bend angle {} out of range, expected 0 < angle <= 180",
                        n(a)
                    ),
                )
                .then_some(a)
            });

        let radius_m = self.number(t, "radius_m", "the bend's centreline radius in metres");
        let radius_d = self.number(
            t,
            "radius_d",
            "the bend's centreline radius in pipe diameters",
        );
        let radius = match (radius_m, radius_d) {
            (Field::Got(_, _), Field::Got(_, span)) => {
                self.push(
                    &span,
                    &t.key("radius_d"),
                    ErrorKind::Conflict,
                    "give either `radius_m` or `radius_d`, not both",
                );
                None
            }
            (Field::Bad, _) | (_, Field::Bad) => None,
            (Field::Absent, Field::Absent) => {
                self.missing(
                    t,
                    "radius_m",
                    "the bend's centreline radius in metres (or `radius_d` in pipe diameters, \
                     e.g. 1.5 for a long-radius elbow)",
                );
                None
            }
            (Field::Got(r, span), Field::Absent) => Some((r, span, "radius_m", r)),
            (Field::Absent, Field::Got(r, span)) => diameter.map(|d| (r * d, span, "radius_d", r)),
        };
        let radius = radius.and_then(|(r, span, key, given)| {
            let in_d = key == "radius_d";
            let ok = if in_d {
                given > 0.0
            } else {
                given > 0.0 && given <= MAX_BEND_RADIUS_M
            };
            let range = if in_d {
                "radius_d > 0".to_owned()
            } else {
                format!("0 < radius_m <= {MAX_BEND_RADIUS_M}")
            };
            let unit = if in_d { "D" } else { "m" };
            if !self.ensure(
                ok,
                &span,
                t.key(key),
                format!(
                    "bend radius {} {unit} out of range, expected {range}",
                    n(given)
                ),
            ) {
                return None;
            }
            let d = diameter?;
            if in_d
                && !self.ensure(
                    r <= MAX_BEND_RADIUS_M,
                    &span,
                    t.key(key),
                    format!(
                        "bend radius {} D ({} m) out of range, expected radius_d × diameter <= \
                         {MAX_BEND_RADIUS_M} m ({:.1} D in this {} m pipe)",
                        n(given),
                        n(r),
                        MAX_BEND_RADIUS_M / d,
                        n(d)
                    ),
                )
            {
                return None;
            }
            self.ensure(
                r >= d / 2.0 - LENGTH_TOLERANCE_M,
                &span,
                t.key(key),
                format!(
                    "bend radius {r:.4} m is smaller than half the pipe diameter ({:.4} m): the \
                     bend cannot be negotiated (its inner wall would cross the centreline)",
                    d / 2.0
                ),
            )
            .then_some(r)
        });

        let turn = self.turn(t);
        let action = self.action(t);
        Some(Bend {
            angle_deg: angle?,
            radius_m: radius?,
            turn: turn?,
            action: action?,
        })
    }

    fn turn(&mut self, t: &Tbl<'_, '_>) -> Option<Turn> {
        const SIDES: &str = "expected left, right, up or down";
        let word = self.string(t, "turn", SIDES);
        let roll = self.number(
            t,
            "turn_roll_deg",
            "roll angle of the turn direction in degrees",
        );
        match (word, roll) {
            (Field::Got(_, _), Field::Got(_, span)) => {
                self.push(
                    &span,
                    &t.key("turn_roll_deg"),
                    ErrorKind::Conflict,
                    "give either `turn` or `turn_roll_deg`, not both",
                );
                None
            }
            (Field::Bad, _) | (_, Field::Bad) => None,
            (Field::Absent, Field::Absent) => {
                self.missing(
                    t,
                    "turn",
                    "which way the bend turns, left, right, up or down (or `turn_roll_deg`)",
                );
                None
            }
            (Field::Got(w, span), Field::Absent) => {
                match Side::ALL.into_iter().find(|s| s.name() == w) {
                    Some(side) => Some(Turn::Toward(side)),
                    None => {
                        self.push(
                            &span,
                            &t.key("turn"),
                            ErrorKind::InvalidValue,
                            format!(
                                "unknown turn {}, {SIDES} (or give turn_roll_deg)",
                                quoted(&w)
                            ),
                        );
                        None
                    }
                }
            }
            (Field::Absent, Field::Got(r, span)) => {
                if !self.ensure(
                    (-360.0..=360.0).contains(&r),
                    &span,
                    t.key("turn_roll_deg"),
                    format!(
                        "turn roll {}° out of range, expected -360 <= turn_roll_deg <= 360 \
                         (0 left, 90 up, 180 right, -90 down)",
                        n(r)
                    ),
                ) {
                    return None;
                }
                let mut r = r % 360.0;
                if r > 180.0 {
                    r -= 360.0;
                } else if r <= -180.0 {
                    r += 360.0;
                }
                Some(Turn::Roll(r))
            }
        }
    }

    fn tee(&mut self, t: &Tbl<'_, '_>, diameter: Option<f64>) -> Option<Tee> {
        let entry = match self.string(t, "entry", "expected run or branch") {
            Field::Absent => Some(TeeEntry::Run),
            Field::Bad => None,
            Field::Got(w, span) => match w.as_str() {
                "run" => Some(TeeEntry::Run),
                "branch" => Some(TeeEntry::Branch),
                _ => {
                    self.push(
                        &span,
                        &t.key("entry"),
                        ErrorKind::InvalidValue,
                        format!(
                            "unknown entry {}, expected run (along the through pipe) or branch \
                             (up the stem)",
                            quoted(&w)
                        ),
                    );
                    None
                }
            },
        };
        let all_exits: Vec<TeeExit> = TeeExit::valid_for(TeeEntry::Run)
            .into_iter()
            .chain(TeeExit::valid_for(TeeEntry::Branch))
            .collect();
        let names = |exits: &[TeeExit]| {
            exits
                .iter()
                .map(|e| e.name())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let exit = match self.string(t, "exit", "the way out of the tee") {
            Field::Absent => {
                self.missing(
                    t,
                    "exit",
                    &format!("the way out of the tee, one of {}", names(&all_exits)),
                );
                None
            }
            Field::Bad => None,
            Field::Got(w, span) => match all_exits.iter().find(|e| e.name() == w) {
                None => {
                    self.push(
                        &span,
                        &t.key("exit"),
                        ErrorKind::InvalidValue,
                        format!(
                            "unknown exit {}, expected one of {}",
                            quoted(&w),
                            names(&all_exits)
                        ),
                    );
                    None
                }
                Some(&exit) => match entry {
                    Some(entry) if !TeeExit::valid_for(entry).contains(&exit) => {
                        let why = match (entry, exit) {
                            (TeeEntry::Branch, TeeExit::Straight) => {
                                "entering a tee from its branch the robot faces the run's wall, \
                                 it cannot go straight on"
                            }
                            (TeeEntry::Branch, _) => {
                                "entering a tee from its branch the robot turns into the run, \
                                 the branch is behind it"
                            }
                            _ => "entering a tee along its run the robot is already in the run",
                        };
                        self.push(
                            &span,
                            &t.key("exit"),
                            ErrorKind::InvalidValue,
                            format!(
                                "exit `{}` is invalid for entry = \"{}\": {why}; expected one of {}",
                                exit.name(),
                                entry.name(),
                                names(&TeeExit::valid_for(entry))
                            ),
                        );
                        None
                    }
                    _ => Some(exit),
                },
            },
        };
        let traversed = entry == Some(TeeEntry::Branch) || matches!(exit, Some(TeeExit::Branch(_)));
        let branch = match self.diameter(
            t,
            "branch_diameter_m",
            "branch_diameter_in",
            false,
            traversed,
        ) {
            Field::Got(d, _) => Some(d),
            Field::Absent => diameter,
            Field::Bad => None,
        };
        let action = self.action(t);
        Some(Tee {
            entry: entry?,
            exit: exit?,
            branch_diameter_m: branch?,
            action: action?,
        })
    }

    fn action(&mut self, t: &Tbl<'_, '_>) -> Option<Action> {
        let measure = match self.string(t, "measure", "the name of the measurement to take") {
            Field::Absent => Some(None),
            Field::Bad => None,
            Field::Got(m, span) => {
                if m.trim().is_empty() {
                    self.push(
                        &span,
                        &t.key("measure"),
                        ErrorKind::InvalidValue,
                        "measure must name the measurement, e.g. \"water-quality\" (or leave it out)",
                    );
                    None
                } else if m.len() > MAX_MEASURE_BYTES {
                    self.push(
                        &span,
                        &t.key("measure"),
                        ErrorKind::OutOfRange,
                        format!(
                            "measure name is {} bytes, at most {MAX_MEASURE_BYTES} are accepted \
                             (what pipebot/mission/measure carries)",
                            m.len()
                        ),
                    );
                    None
                } else {
                    Some(Some(m))
                }
            }
        };
        let default_dwell = match &measure {
            Some(Some(_)) => DEFAULT_MEASURE_DWELL_S,
            _ => 0.0,
        };
        let dwell = self
            .optional_number(t, "dwell_s", "seconds", default_dwell)
            .and_then(|(x, span)| {
                self.ensure(
                    (0.0..=MAX_DWELL_S).contains(&x),
                    &span,
                    t.key("dwell_s"),
                    format!(
                        "dwell {} s out of range, expected 0 <= dwell_s <= {MAX_DWELL_S} (1 hour)",
                        n(x)
                    ),
                )
                .then_some(x)
            });
        let stop = self
            .optional_number(
                t,
                "stop_distance_m",
                "metres before the configuration",
                DEFAULT_STOP_DISTANCE_M,
            )
            .and_then(|(x, span)| {
                self.ensure(
                    (0.0..=MAX_STOP_DISTANCE_M).contains(&x),
                    &span,
                    t.key("stop_distance_m"),
                    format!(
                        "stop distance {} m out of range, expected 0 <= stop_distance_m <= \
                         {MAX_STOP_DISTANCE_M}",
                        n(x)
                    ),
                )
                .then_some(x)
            });
        Some(Action {
            dwell_s: dwell?,
            measure: measure?,
            stop_distance_m: stop?,
        })
    }

    fn end(&mut self, t: &Tbl<'_, '_>) -> Option<End> {
        self.check_keys(t, "the [end] table");
        let note = self.text_field(t, "note");
        let cap = match self.number(t, "cap_after_m", "metres beyond B") {
            Field::Absent => Some(None),
            Field::Bad => None,
            Field::Got(x, span) => self
                .ensure(
                    (0.0..=MAX_CAP_AFTER_M).contains(&x),
                    &span,
                    t.key("cap_after_m"),
                    format!(
                        "end cap distance {} m out of range, expected 0 <= cap_after_m <= \
                         {MAX_CAP_AFTER_M}",
                        n(x)
                    ),
                )
                .then_some(Some(x)),
        };
        let action = self.action(t);
        Some(End {
            cap_after_m: cap?,
            note,
            action: action?,
        })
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
    }
}
