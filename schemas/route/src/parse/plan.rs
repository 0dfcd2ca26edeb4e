//! The plan coordinates of a map: the `crs` they are in, A's position (`start_x`,
//! `start_y`) and each segment end's (`end_x`, `end_y`), so that an arc length along the
//! route has a place on a map (the inspection report's GeoJSON).

use super::fields::{Field, Tbl};
use super::{Parsed, Parser};
use crate::error::ErrorKind;
use crate::model::{MAX_CRS_BYTES, MAX_PLAN_COORDINATE, Segment};

impl<'t> Parser<'t> {
    /// The `crs` name: any text that is not empty and at most [`MAX_CRS_BYTES`].
    pub(super) fn crs(&mut self, t: &Tbl<'_, '_>) -> Result<Option<String>, ()> {
        match self.string(
            t,
            "crs",
            "the plan coordinates' reference system, e.g. \"EPSG:27700\"",
        ) {
            Field::Absent => Ok(None),
            Field::Bad => Err(()),
            Field::Got(s, span) => {
                if s.trim().is_empty() || s.len() > MAX_CRS_BYTES {
                    self.push(
                        &span,
                        &t.key("crs"),
                        ErrorKind::InvalidValue,
                        format!(
                            "the coordinate reference system's name must be 1 to \
                             {MAX_CRS_BYTES} bytes, e.g. \"EPSG:27700\""
                        ),
                    );
                    return Err(());
                }
                Ok(Some(s))
            }
        }
    }

    /// A plan point given as two keys, both or neither, each finite and within
    /// ±[`MAX_PLAN_COORDINATE`]; `what` names the point in messages.
    pub(super) fn plan_point(
        &mut self,
        t: &Tbl<'_, '_>,
        key_x: &str,
        key_y: &str,
        what: &str,
    ) -> Result<Option<(f64, f64)>, ()> {
        let x = self.number(t, key_x, &format!("the plan x coordinate of {what}"));
        let y = self.number(t, key_y, &format!("the plan y coordinate of {what}"));
        match (x, y) {
            (Field::Absent, Field::Absent) => Ok(None),
            (Field::Bad, _) | (_, Field::Bad) => Err(()),
            (Field::Got(_, span), Field::Absent) | (Field::Absent, Field::Got(_, span)) => {
                let (given, missing) = if t.get(key_x).is_some() {
                    (key_x, key_y)
                } else {
                    (key_y, key_x)
                };
                self.push(
                    &span,
                    &t.key(missing),
                    ErrorKind::MissingKey,
                    format!("`{given}` without `{missing}`: a plan point of {what} needs both"),
                );
                Err(())
            }
            (Field::Got(x, sx), Field::Got(y, sy)) => {
                let mut ok = true;
                for (v, span, key) in [(x, sx, key_x), (y, sy, key_y)] {
                    ok &= self.ensure(
                        v.abs() <= MAX_PLAN_COORDINATE,
                        &span,
                        t.key(key),
                        format!(
                            "plan coordinate {v} beyond ±{MAX_PLAN_COORDINATE:e}, expected a \
                             projected coordinate (metres or feet of the map's crs)"
                        ),
                    );
                }
                if ok { Ok(Some((x, y))) } else { Err(()) }
            }
        }
    }

    /// Plan coordinates are all or nothing at the ends: with any of them (or a `crs`), A's
    /// and the last segment's (B's) must be given, so every arc length has a place.
    pub(super) fn check_plan(
        &mut self,
        start: Option<(f64, f64)>,
        crs: Option<&str>,
        parsed: &[Parsed],
    ) {
        let first_end = parsed.iter().position(|p| p.plan_end.is_some());
        if start.is_none() && (first_end.is_some() || crs.is_some()) {
            let (span, why) = match first_end {
                Some(i) => (
                    parsed[i].span.clone(),
                    format!("segment[{i}] has end_x/end_y"),
                ),
                None => (0..0, "`crs` is given".to_owned()),
            };
            self.push(
                &span,
                "start_x",
                ErrorKind::MissingKey,
                format!(
                    "missing keys `start_x` and `start_y` (the plan position of A): {why}, and \
                     plan coordinates need A's to place the route"
                ),
            );
        }
        if (start.is_some() || first_end.is_some())
            && let Some((i, last)) = parsed.iter().enumerate().next_back()
            && last.plan_end.is_none()
        {
            self.push(
                &last.span,
                &format!("segment[{i}].end_x"),
                ErrorKind::MissingKey,
                "missing keys `end_x` and `end_y` on the last segment: its end is B, and plan \
                 coordinates need B's to place the route",
            );
        }
    }
}

/// The anchors (arc length, x, y) of a validated map: A, then each segment end that has
/// coordinates.
pub(super) fn anchors(start: Option<(f64, f64)>, segments: &[Segment]) -> Vec<(f64, f64, f64)> {
    let Some((x, y)) = start else {
        return Vec::new();
    };
    std::iter::once((0.0, x, y))
        .chain(
            segments
                .iter()
                .filter_map(|s| s.plan_end.map(|(x, y)| (s.end_m, x, y))),
        )
        .collect()
}
