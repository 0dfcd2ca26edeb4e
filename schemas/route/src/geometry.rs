//! Queries along the route by arc length: where am I, what is next, what does the forward
//! rangefinder see.

use std::f64::consts::FRAC_PI_2;

use crate::model::{
    Configuration, RANGEFINDER_MAX_RANGE_M, RouteMap, Segment, SegmentKind, TeeEntry, TeeExit,
    Upcoming,
};

/// Below this remaining bend angle (rad) the beam is taken to look down the exit straight.
const ANGLE_EPSILON_RAD: f64 = 1e-9;

impl RouteMap {
    /// Index of the segment containing arc length `s` (m from A): segment `i` covers
    /// `[start_m, end_m)`, the last one also its end (B). `None` outside `[0, total]` and for NaN.
    pub fn segment_index_at(&self, s: f64) -> Option<usize> {
        let total = self.total_length_m();
        if !(0.0..=total).contains(&s) || self.segments.is_empty() {
            return None;
        }
        // First segment whose end lies beyond s; at B the last one.
        let i = self.segments.partition_point(|seg| seg.end_m <= s);
        Some(i.min(self.segments.len() - 1))
    }

    /// The segment containing arc length `s`, see [`RouteMap::segment_index_at`].
    pub fn segment_at(&self, s: f64) -> Option<&Segment> {
        self.segment_index_at(s).and_then(|i| self.segments.get(i))
    }

    /// The configuration the arc length `s` lies in (`start_m <= s < end_m`), if any.
    pub fn configuration_at(&self, s: f64) -> Option<Configuration<'_>> {
        let i = self.segment_index_at(s)?;
        let seg = self.segments.get(i)?;
        if !seg.is_configuration() || s >= seg.end_m {
            return None;
        }
        let index = self.configurations.binary_search(&i).ok()?;
        self.configuration(index)
    }

    /// The first configuration starting at or after arc length `s`, with the distance from `s`
    /// to its start; `None` past the last one (or for NaN). A configuration the robot is inside
    /// is not "next": see [`RouteMap::configuration_at`].
    pub fn next_configuration(&self, s: f64) -> Option<Upcoming<'_>> {
        if s.is_nan() {
            return None;
        }
        let k = self
            .configurations
            .partition_point(|&i| self.segments.get(i).is_some_and(|seg| seg.start_m < s));
        let configuration = self.configuration(k)?;
        Some(Upcoming {
            configuration,
            distance_m: configuration.start_m() - s,
        })
    }

    /// Pipe diameter at arc length `s`, m (a tee's: its run's).
    pub fn diameter_at(&self, s: f64) -> Option<f64> {
        self.segment_at(s).map(|seg| seg.diameter_m)
    }

    /// Inclination of the pipe at arc length `s`, degrees (+ uphill along travel): a straight's
    /// own; inside a configuration interpolated linearly from the straight before it to the
    /// straight after it (a missing neighbour counts as the other one, none as level).
    pub fn inclination_at(&self, s: f64) -> Option<f64> {
        self.interpolated(s, |st| st.inclination_deg)
    }

    /// Flow speed at arc length `s`, m/s (+ along travel); inside a configuration interpolated
    /// like [`RouteMap::inclination_at`].
    pub fn flow_at(&self, s: f64) -> Option<f64> {
        self.interpolated(s, |st| st.flow_m_s)
    }

    fn interpolated(&self, s: f64, value: impl Fn(&crate::model::Straight) -> f64) -> Option<f64> {
        let i = self.segment_index_at(s)?;
        let seg = self.segments.get(i)?;
        if let Some(st) = seg.straight() {
            return Some(value(st));
        }
        let before = self.segments[..i]
            .iter()
            .rev()
            .find_map(Segment::straight)
            .map(&value);
        let after = self.segments[i + 1..]
            .iter()
            .find_map(Segment::straight)
            .map(&value);
        let (a, b) = match (before, after) {
            (Some(a), Some(b)) => (a, b),
            (Some(a), None) => (a, a),
            (None, Some(b)) => (b, b),
            (None, None) => (0.0, 0.0),
        };
        let len = seg.length_m();
        let f = if len > 0.0 {
            ((s - seg.start_m) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        Some(a + (b - a) * f)
    }

    /// Predicted reading of the forward rangefinder at arc length `s`: the distance along the
    /// robot's axis to the first wall the beam hits, within [`RANGEFINDER_MAX_RANGE_M`]; `None`
    /// where it looks down open pipe, beyond its range, or outside the route.
    /// See [`RouteMap::wall_ahead_within`] for the geometry.
    pub fn wall_ahead(&self, s: f64) -> Option<f64> {
        self.wall_ahead_within(s, RANGEFINDER_MAX_RANGE_M)
    }

    /// Like [`RouteMap::wall_ahead`] with a given maximum range, m.
    ///
    /// The beam starts on the centreline at `s`, along the robot's axis (taken as the tangent of
    /// the centreline), and is followed segment by segment:
    /// - a straight: an obstacle listed in `obstacles_at_m` ahead of `s` reflects it; otherwise
    ///   it runs on;
    /// - a bend of centreline radius R in a pipe of diameter D, with the remaining angle α
    ///   (the whole bend when seen from before it): the beam meets the outer wall
    ///   √((R + D/2)² − R²) past its start if α reaches atan(√((R + D/2)² − R²) / R);
    ///   a shallower bend lets it pass into the exit straight, where it meets the outer wall
    ///   ((R + D/2) − R cos α) / sin α from its start unless something along the pipe beyond
    ///   (taken at the chord 2 R sin(α/2) plus the distance along the following segments) is
    ///   nearer;
    /// - a tee entered along its run: transparent when going straight on; when turning into the
    ///   branch the beam looks on along the run, which the map does not describe: `None`, and
    ///   `None` inside the turn too (the echo off the opening's edges is not predictable);
    /// - a tee entered from its branch: the run's far wall, D_run past the tee's start (the
    ///   mouth); inside the turn, with the heading φ growing linearly to 90° over the path and
    ///   the position on the quarter ellipse, (D_run − (D_run/2) sin φ) / cos φ;
    /// - B: the end cap `cap_after_m` beyond B, if any; otherwise open pipe (`None`).
    ///
    /// Reducers (diameter steps) are taken as not reflecting.
    pub fn wall_ahead_within(&self, s: f64, max_range_m: f64) -> Option<f64> {
        let first = self.segment_index_at(s)?;
        if max_range_m.is_nan() {
            return None;
        }
        let within = |d: f64| (d.is_finite() && d <= max_range_m).then_some(d.max(0.0));
        // Distance along the beam to the point the walk has reached, and the nearest side-wall
        // hit found on the way (from a shallow bend).
        let mut d = 0.0_f64;
        let mut best = f64::INFINITY;
        for (i, seg) in self.segments.iter().enumerate().skip(first) {
            if d >= best || d > max_range_m {
                return within(best);
            }
            let local = if i == first {
                (s - seg.start_m).clamp(0.0, seg.length_m())
            } else {
                0.0
            };
            match &seg.kind {
                SegmentKind::Straight(st) => {
                    // Ascending: a binary search, the range table asks at every grid point.
                    let k = st.obstacles_at_m.partition_point(|&x| x < local);
                    if let Some(&x) = st.obstacles_at_m.get(k) {
                        return within(best.min(d + x - local));
                    }
                    d += st.length_m - local;
                }
                SegmentKind::Bend(b) => {
                    let r = b.radius_m;
                    let ro = r + seg.diameter_m / 2.0;
                    let remaining = b.angle_deg.to_radians() - local / r;
                    if remaining <= ANGLE_EPSILON_RAD {
                        continue;
                    }
                    let reach = (ro * ro - r * r).max(0.0).sqrt();
                    if remaining >= reach.atan2(r) {
                        return within(best.min(d + reach));
                    }
                    let side = (ro - r * remaining.cos()) / remaining.sin();
                    best = best.min(d + side);
                    d += 2.0 * r * (remaining / 2.0).sin();
                }
                SegmentKind::Tee(t) => match (t.entry, t.exit) {
                    (TeeEntry::Run, TeeExit::Straight) => d += seg.length_m() - local,
                    (TeeEntry::Run, _) => return within(best),
                    (TeeEntry::Branch, _) => {
                        let run = seg.diameter_m;
                        let len = seg.length_m();
                        let phi = if len > 0.0 {
                            FRAC_PI_2 * local / len
                        } else {
                            0.0
                        };
                        let cos = phi.cos();
                        if cos <= ANGLE_EPSILON_RAD {
                            return within(best);
                        }
                        let hit = (run - run / 2.0 * phi.sin()) / cos;
                        return within(best.min(d + hit));
                    }
                },
            }
        }
        if let Some(cap) = self.end.cap_after_m {
            best = best.min(d + cap);
        }
        within(best)
    }
}
