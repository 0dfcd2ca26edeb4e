//! The segments of a route map: a straight (with its obstacles), a bend (angle, radius, turn),
//! a tee (entry, exit, branch diameter), the stop actions on a configuration and the `[end]`
//! table, each read into the model with its own range checks.

use toml::de::DeValue;

use super::diagnostics::{n, quoted, type_name};
use super::fields::{Field, Tbl};
use super::{BEND_KEYS, LENGTH_TOLERANCE_M, Parsed, Parser, STRAIGHT_KEYS, TEE_KEYS};
use crate::error::ErrorKind;
use crate::model::{
    Action, Bend, DEFAULT_MEASURE_DWELL_S, DEFAULT_STOP_DISTANCE_M, End, MAX_BEND_RADIUS_M,
    MAX_CAP_AFTER_M, MAX_DWELL_S, MAX_FLOW_M_S, MAX_MEASURE_BYTES, MAX_OBSTACLES_PER_STRAIGHT,
    MAX_STOP_DISTANCE_M, MAX_STRAIGHT_LENGTH_M, SegmentKind, Side, Straight, Tee, TeeEntry,
    TeeExit, Turn,
};

impl<'t> Parser<'t> {
    pub(super) fn segment(
        &mut self,
        t: &Tbl<'_, '_>,
        default_diameter: Option<f64>,
    ) -> Option<Parsed> {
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
        let plan_end = self.plan_point(t, "end_x", "end_y", "the segment's end");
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
            plan_end: plan_end.ok()?,
        })
    }

    pub(super) fn straight(&mut self, t: &Tbl<'_, '_>) -> Option<Straight> {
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

    pub(super) fn obstacles(&mut self, t: &Tbl<'_, '_>, length: Option<f64>) -> Option<Vec<f64>> {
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

    pub(super) fn bend(&mut self, t: &Tbl<'_, '_>, diameter: Option<f64>) -> Option<Bend> {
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

    pub(super) fn turn(&mut self, t: &Tbl<'_, '_>) -> Option<Turn> {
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

    pub(super) fn tee(&mut self, t: &Tbl<'_, '_>, diameter: Option<f64>) -> Option<Tee> {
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

    pub(super) fn action(&mut self, t: &Tbl<'_, '_>) -> Option<Action> {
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

    pub(super) fn end(&mut self, t: &Tbl<'_, '_>) -> Option<End> {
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
}
