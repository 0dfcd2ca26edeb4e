//! The typed, validated route map.

use std::f64::consts::PI;

/// One inch in metres.
pub const INCH_M: f64 = 0.0254;
/// Default stop distance before a configuration and before B: 14 in (the paper's experiment).
pub const DEFAULT_STOP_DISTANCE_M: f64 = 0.3556;
/// Dwell used when a configuration names a `measure` but gives no `dwell_s`: water-quality probes
/// need about a minute for a reliable reading (paper, section 4).
pub const DEFAULT_MEASURE_DWELL_S: f64 = 60.0;
/// Longest accepted dwell, s (one hour).
pub const MAX_DWELL_S: f64 = 3600.0;
/// Smallest pipe the robot's arms adapt to: 9 in.
pub const MIN_DIAMETER_M: f64 = 0.2286;
/// Largest pipe the robot's arms reach across: 20 in.
pub const MAX_DIAMETER_M: f64 = 0.508;
/// Largest accepted flow speed, m/s (a sanity bound: water mains run below about 3 m/s).
pub const MAX_FLOW_M_S: f64 = 5.0;
/// Longest straight, m (10 km): no pipe runs farther between two fittings than a whole
/// mission goes (see [`MAX_ROUTE_LENGTH_M`]).
pub const MAX_STRAIGHT_LENGTH_M: f64 = 10_000.0;
/// Longest route from A to B along the centreline, m (10 km): two to five times what one
/// battery charge covers (2–4 km at 0.15–0.3 m/s; `pipebot plan`'s worst case 5.4 km), and the
/// localizer's range table (at most 2¹⁹ points) keeps a grid of 1.9 cm or finer over it (5 mm up to 2.6 km).
pub const MAX_ROUTE_LENGTH_M: f64 = 10_000.0;
/// Largest bend centreline radius, m: elbows are 1–1.5 D, pulled bends up to about 40 D
/// (20 m in a 20 in main); a main laid in a curve by deflecting its joints (3–5° per 6 m pipe)
/// bends at 70–120 m; 1000 m leaves room for drilled curves.
pub const MAX_BEND_RADIUS_M: f64 = 1000.0;
/// Farthest stop before a configuration or B, m: the robot creeps from the mark to the
/// configuration at the steering speed (0.25 m/s: 10 m is 40 s); the default is 14 in.
pub const MAX_STOP_DISTANCE_M: f64 = 10.0;
/// Farthest end cap mapped beyond B, m: the rangefinder sees it only within 4 m; beyond 100 m
/// it is a note, not geometry.
pub const MAX_CAP_AFTER_M: f64 = 100.0;
/// Smallest branch of a tee the robot only passes, m (½ in, a service connection's bore).
pub const MIN_BRANCH_DIAMETER_M: f64 = 0.0127;
/// Largest branch of a tee the robot only passes, m (144 in, the largest water mains laid);
/// a branch the robot travels through is in [`MIN_DIAMETER_M`]…[`MAX_DIAMETER_M`].
pub const MAX_BRANCH_DIAMETER_M: f64 = 3.6576;
/// Most obstacles (`obstacles_at_m`) in one straight: one every 10 m along the longest
/// straight; the localizer's range table looks them up per grid point.
pub const MAX_OBSTACLES_PER_STRAIGHT: usize = 1000;
/// Longest `measure` name, bytes: what `pipebot/mission/measure` (`MeasureEvent.measure`)
/// carries, so that a name reaches the probes whole.
pub const MAX_MEASURE_BYTES: usize = 32;
/// Range of the HC-SR04 forward rangefinder, m (data sheet), used by
/// [`RouteMap::wall_ahead`].
pub const RANGEFINDER_MAX_RANGE_M: f64 = 4.0;
/// The route-map format version this crate reads and writes (`version = 1`).
pub const FORMAT_VERSION: i64 = 1;

/// A validated route map: the path from insertion point A (arc length 0) to extraction point B
/// (the end of the last segment), as the ordered list of segments along the pipe centreline.
///
/// Build it with [`RouteMap::from_toml_str`] or [`RouteMap::load`]; every value in it has
/// passed validation, so the fields are read through accessors.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteMap {
    pub(crate) name: String,
    pub(crate) note: Option<String>,
    pub(crate) diameter_m: f64,
    pub(crate) segments: Vec<Segment>,
    pub(crate) end: End,
    /// Segment index of each configuration, in route order.
    pub(crate) configurations: Vec<usize>,
    /// The plan coordinates, if the map has any (boxed: most maps have none, and a map is
    /// passed around by value).
    pub(crate) plan: Option<Box<Plan>>,
}

/// A map's plan coordinates.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Plan {
    /// The coordinate reference system they are in (`crs`), if named.
    pub(crate) crs: Option<String>,
    /// Anchors (arc length m, x, y): A and each segment end that has coordinates, in route
    /// order.
    pub(crate) anchors: Vec<(f64, f64, f64)>,
}

/// Largest plan coordinate accepted, in the coordinates' unit: beyond any projected grid
/// (metres or feet) on Earth, and a bound that keeps the interpolation finite.
pub const MAX_PLAN_COORDINATE: f64 = 1e9;

/// Longest `crs` name, bytes (`EPSG:27700`, a WKT name, a proj string).
pub const MAX_CRS_BYTES: usize = 256;

/// One element of the route, in travel order.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// What the segment is.
    pub kind: SegmentKind,
    /// Nominal inner diameter of the pipe here, m (for a tee: of its run).
    pub diameter_m: f64,
    /// Free text from the map (`note = "..."`).
    pub note: Option<String>,
    /// Arc length along the centreline at which the segment starts, m from A.
    pub start_m: f64,
    /// Arc length at which it ends, m from A.
    pub end_m: f64,
    /// Plan coordinates (x, y) of its end in the map's `crs` (`end_x`, `end_y`), if given.
    pub plan_end: Option<(f64, f64)>,
}

/// The kinds of segment.
#[derive(Debug, Clone, PartialEq)]
pub enum SegmentKind {
    /// A straight pipe.
    Straight(Straight),
    /// A bend (elbow): a configuration.
    Bend(Bend),
    /// A T-junction: a configuration.
    Tee(Tee),
}

/// A straight length of pipe.
#[derive(Debug, Clone, PartialEq)]
pub struct Straight {
    /// Length along the axis, m (0 < length ≤ [`MAX_STRAIGHT_LENGTH_M`]).
    pub length_m: f64,
    /// Inclination, degrees, positive uphill along the direction of travel (−90…90).
    pub inclination_deg: f64,
    /// Flow speed, m/s, positive along the direction of travel.
    pub flow_m_s: f64,
    /// Known reflectors the forward rangefinder sees (valve bodies, deposits, joint offsets) that
    /// the robot passes, m from the start of the straight, ascending (at most
    /// [`MAX_OBSTACLES_PER_STRAIGHT`]).
    pub obstacles_at_m: Vec<f64>,
}

/// A side in the robot's pipe frame (x along travel, y left, z up: REP-103), as seen by someone
/// travelling along the pipe standing upright.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// Towards +y.
    Left,
    /// Towards −y.
    Right,
    /// Towards +z.
    Up,
    /// Towards −z.
    Down,
}

impl Side {
    /// All sides, in the order left, right, up, down.
    pub const ALL: [Side; 4] = [Side::Left, Side::Right, Side::Up, Side::Down];

    /// The word used in the map (`left`, `right`, `up`, `down`).
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
            Side::Up => "up",
            Side::Down => "down",
        }
    }

    /// Roll angle of this side about the travel axis, degrees: left 0, up 90, right 180,
    /// down −90 (a right-handed rotation about +x from +y).
    pub fn roll_deg(self) -> f64 {
        match self {
            Side::Left => 0.0,
            Side::Up => 90.0,
            Side::Right => 180.0,
            Side::Down => -90.0,
        }
    }
}

/// Which way a bend turns, in the robot's pipe frame at the bend's start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Turn {
    /// Towards one of the four sides (`turn = "left"`).
    Toward(Side),
    /// Towards the direction at this roll angle about the travel axis, degrees in (−180, 180]:
    /// 0 left, 90 up, 180 right, −90 down (`turn_roll_deg = 30`).
    Roll(f64),
}

impl Turn {
    /// Roll angle of the turn direction about the travel axis, degrees in (−180, 180]
    /// (see [`Side::roll_deg`]).
    pub fn roll_deg(&self) -> f64 {
        match *self {
            Turn::Toward(side) => side.roll_deg(),
            Turn::Roll(deg) => deg,
        }
    }

    /// Unit vector in the pipe frame (x, y, z) towards which the centreline turns:
    /// (0, cos roll, sin roll).
    pub fn direction(&self) -> [f64; 3] {
        match *self {
            Turn::Toward(Side::Left) => [0.0, 1.0, 0.0],
            Turn::Toward(Side::Right) => [0.0, -1.0, 0.0],
            Turn::Toward(Side::Up) => [0.0, 0.0, 1.0],
            Turn::Toward(Side::Down) => [0.0, 0.0, -1.0],
            Turn::Roll(deg) => {
                let r = deg.to_radians();
                [0.0, r.cos(), r.sin()]
            }
        }
    }

    /// Unit axis (x, y, z) in the pipe frame about which the travel direction rotates by a
    /// positive angle through the bend: x × direction = (0, −sin roll, cos roll). A left turn is
    /// a positive rotation about +z (ψ grows), an upward turn one about −y.
    pub fn rotation_axis(&self) -> [f64; 3] {
        let [_, y, z] = self.direction();
        [0.0, -z, y]
    }
}

/// A bend (elbow).
#[derive(Debug, Clone, PartialEq)]
pub struct Bend {
    /// Angle the centreline turns through, degrees, 0 < angle ≤ 180.
    pub angle_deg: f64,
    /// Centreline radius, m (D/2 ≤ radius ≤ [`MAX_BEND_RADIUS_M`]).
    pub radius_m: f64,
    /// Which way it turns.
    pub turn: Turn,
    /// What the robot does there.
    pub action: Action,
}

impl Bend {
    /// Length of the bend along its centreline, m: radius × angle.
    pub fn arc_length_m(&self) -> f64 {
        self.radius_m * self.angle_deg.to_radians()
    }
}

/// The side from which the robot enters a tee.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TeeEntry {
    /// Along the run (the through pipe); the branch opens to one side.
    Run,
    /// Up the branch (the stem); the robot faces the run's far wall.
    Branch,
}

impl TeeEntry {
    /// The word used in the map (`run`, `branch`).
    pub fn name(self) -> &'static str {
        match self {
            TeeEntry::Run => "run",
            TeeEntry::Branch => "branch",
        }
    }
}

/// The way out of a tee.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TeeExit {
    /// Straight on along the run (`straight`; only when entering from the run).
    Straight,
    /// Into the branch, which leaves towards this side (`branch-left`, …; entering from the run).
    Branch(Side),
    /// Into the run, turning towards this side (`run-left`, …; entering from the branch).
    Run(Side),
}

impl TeeExit {
    /// The word used in the map (`straight`, `branch-left`, `run-up`, …).
    pub fn name(self) -> &'static str {
        match self {
            TeeExit::Straight => "straight",
            TeeExit::Branch(Side::Left) => "branch-left",
            TeeExit::Branch(Side::Right) => "branch-right",
            TeeExit::Branch(Side::Up) => "branch-up",
            TeeExit::Branch(Side::Down) => "branch-down",
            TeeExit::Run(Side::Left) => "run-left",
            TeeExit::Run(Side::Right) => "run-right",
            TeeExit::Run(Side::Up) => "run-up",
            TeeExit::Run(Side::Down) => "run-down",
        }
    }

    /// All exits possible when entering from `entry`.
    pub fn valid_for(entry: TeeEntry) -> Vec<TeeExit> {
        match entry {
            TeeEntry::Run => std::iter::once(TeeExit::Straight)
                .chain(Side::ALL.into_iter().map(TeeExit::Branch))
                .collect(),
            TeeEntry::Branch => Side::ALL.into_iter().map(TeeExit::Run).collect(),
        }
    }

    /// The side the robot turns to, `None` for straight on (a 90° turn otherwise).
    pub fn turn(self) -> Option<Side> {
        match self {
            TeeExit::Straight => None,
            TeeExit::Branch(side) | TeeExit::Run(side) => Some(side),
        }
    }
}

/// A T-junction.
#[derive(Debug, Clone, PartialEq)]
pub struct Tee {
    /// The side the robot comes in from.
    pub entry: TeeEntry,
    /// The way out it takes.
    pub exit: TeeExit,
    /// Inner diameter of the branch, m (the run's is the segment's `diameter_m`):
    /// [`MIN_DIAMETER_M`]…[`MAX_DIAMETER_M`] when the robot travels through it,
    /// [`MIN_BRANCH_DIAMETER_M`]…[`MAX_BRANCH_DIAMETER_M`] when it only passes it.
    pub branch_diameter_m: f64,
    /// What the robot does there.
    pub action: Action,
}

impl Tee {
    /// Length of the robot's path through the tee along the centreline, m, for a run of
    /// diameter `run_diameter_m` (approximate, see the crate docs): straight on, the width of the
    /// branch opening; turning, a quarter ellipse from the edge of the opening to the mouth of the
    /// exit pipe, π (D_run + D_branch) / 8.
    pub fn path_length_m(&self, run_diameter_m: f64) -> f64 {
        match self.exit {
            TeeExit::Straight => self.branch_diameter_m,
            TeeExit::Branch(_) | TeeExit::Run(_) => {
                PI * (run_diameter_m + self.branch_diameter_m) / 8.0
            }
        }
    }
}

/// What the robot does at a configuration or at B: it always stops there (phase 1), stabilised,
/// `stop_distance_m` before the configuration's start, dwells, then goes on (phase 3).
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    /// Time to stay stopped for measurements, s (0…3600).
    pub dwell_s: f64,
    /// Name of the measurement to take during the dwell (`"water-quality"`, …), if any; at
    /// most [`MAX_MEASURE_BYTES`].
    pub measure: Option<String>,
    /// Distance before the configuration's start (or before B) at which the robot stops, m
    /// (0…[`MAX_STOP_DISTANCE_M`]).
    pub stop_distance_m: f64,
}

impl Default for Action {
    fn default() -> Self {
        Action {
            dwell_s: 0.0,
            measure: None,
            stop_distance_m: DEFAULT_STOP_DISTANCE_M,
        }
    }
}

/// The extraction point B, at the end of the last segment.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct End {
    /// An end cap (closed pipe end the rangefinder sees) this far beyond B, m
    /// (0…[`MAX_CAP_AFTER_M`]); `None` when the pipe is open beyond B (or unmapped).
    pub cap_after_m: Option<f64>,
    /// Free text from the map.
    pub note: Option<String>,
    /// What the robot does at B (stop distance before B, final dwell and measurement).
    pub action: Action,
}

/// A configuration (bend or tee) of the route, the paper's CTᵢ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Configuration<'a> {
    /// 0-based index among the configurations (the paper's CT numbers are `index + 1`).
    pub index: usize,
    /// Index of its segment in [`RouteMap::segments`].
    pub segment_index: usize,
    /// The segment itself.
    pub segment: &'a Segment,
}

impl<'a> Configuration<'a> {
    /// The paper's label, `CT1` for index 0.
    pub fn label(&self) -> String {
        format!("CT{}", self.index + 1)
    }

    /// Arc length of its start, m from A.
    pub fn start_m(&self) -> f64 {
        self.segment.start_m
    }

    /// Arc length of its end, m from A.
    pub fn end_m(&self) -> f64 {
        self.segment.end_m
    }

    /// Arc length at which the robot stops before it, m from A: start − stop distance.
    pub fn stop_at_m(&self) -> f64 {
        self.start_m() - self.action().stop_distance_m
    }

    /// What the robot does there.
    pub fn action(&self) -> &'a Action {
        match &self.segment.kind {
            SegmentKind::Bend(b) => &b.action,
            SegmentKind::Tee(t) => &t.action,
            // Never reached: configurations are built from bends and tees only.
            SegmentKind::Straight(_) => &NO_ACTION,
        }
    }

    /// The bend, if it is one.
    pub fn bend(&self) -> Option<&'a Bend> {
        match &self.segment.kind {
            SegmentKind::Bend(b) => Some(b),
            _ => None,
        }
    }

    /// The tee, if it is one.
    pub fn tee(&self) -> Option<&'a Tee> {
        match &self.segment.kind {
            SegmentKind::Tee(t) => Some(t),
            _ => None,
        }
    }

    /// `"bend"` or `"tee"`.
    pub fn kind_name(&self) -> &'static str {
        self.segment.kind_name()
    }
}

static NO_ACTION: Action = Action {
    dwell_s: 0.0,
    measure: None,
    stop_distance_m: DEFAULT_STOP_DISTANCE_M,
};

/// The next configuration ahead of an arc length, with the distance to its start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Upcoming<'a> {
    /// The configuration.
    pub configuration: Configuration<'a>,
    /// Distance from the query's arc length to the configuration's start, m (≥ 0).
    pub distance_m: f64,
}

impl Segment {
    /// Length along the centreline, m.
    pub fn length_m(&self) -> f64 {
        self.end_m - self.start_m
    }

    /// Whether it is a configuration (bend or tee), where the robot stops and steers.
    pub fn is_configuration(&self) -> bool {
        !matches!(self.kind, SegmentKind::Straight(_))
    }

    /// The `kind` word of the map: `"straight"`, `"bend"` or `"tee"`.
    pub fn kind_name(&self) -> &'static str {
        match self.kind {
            SegmentKind::Straight(_) => "straight",
            SegmentKind::Bend(_) => "bend",
            SegmentKind::Tee(_) => "tee",
        }
    }

    /// The straight, if it is one.
    pub fn straight(&self) -> Option<&Straight> {
        match &self.kind {
            SegmentKind::Straight(s) => Some(s),
            _ => None,
        }
    }

    /// What the robot does here, for configurations.
    pub fn action(&self) -> Option<&Action> {
        match &self.kind {
            SegmentKind::Straight(_) => None,
            SegmentKind::Bend(b) => Some(&b.action),
            SegmentKind::Tee(t) => Some(&t.action),
        }
    }
}

impl RouteMap {
    /// The map's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The map's free-text note, if any.
    pub fn note(&self) -> Option<&str> {
        self.note.as_deref()
    }

    /// Default pipe diameter of the map (header `diameter_m`), m.
    pub fn diameter_m(&self) -> f64 {
        self.diameter_m
    }

    /// All segments, in travel order from A to B.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The extraction point B.
    pub fn end(&self) -> &End {
        &self.end
    }

    /// Length of the route along the centreline from A to B, m.
    pub fn total_length_m(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.end_m)
    }

    /// Arc length at which the robot stops before B, m from A.
    pub fn end_stop_at_m(&self) -> f64 {
        self.total_length_m() - self.end.action.stop_distance_m
    }

    /// Arc length of the end cap beyond B, if there is one, m from A.
    pub fn end_cap_at_m(&self) -> Option<f64> {
        self.end.cap_after_m.map(|x| self.total_length_m() + x)
    }

    /// Number of configurations (n of the paper's CT₁…CTₙ).
    pub fn configuration_count(&self) -> usize {
        self.configurations.len()
    }

    /// Configuration `index` (0-based), if it exists.
    pub fn configuration(&self, index: usize) -> Option<Configuration<'_>> {
        let &segment_index = self.configurations.get(index)?;
        Some(Configuration {
            index,
            segment_index,
            segment: self.segments.get(segment_index)?,
        })
    }

    /// The coordinate reference system the plan coordinates are in (`crs`), if named.
    pub fn crs(&self) -> Option<&str> {
        self.plan.as_ref()?.crs.as_deref()
    }

    /// The plan anchors: (arc length from A in m, x, y) of A and of every segment end that
    /// has coordinates, in route order; empty when the map carries no plan coordinates.
    pub fn plan_anchors(&self) -> &[(f64, f64, f64)] {
        self.plan.as_ref().map_or(&[], |p| &p.anchors)
    }

    /// The plan position (x, y) at arc length `s`, interpolated linearly by arc length
    /// between the anchors around it (clamped to A and B); `None` without plan coordinates
    /// or for a non-finite `s`.
    pub fn plan_point_at(&self, s: f64) -> Option<(f64, f64)> {
        let p = self.plan_anchors();
        if p.is_empty() || !s.is_finite() {
            return None;
        }
        let i = p.partition_point(|a| a.0 < s);
        if i == 0 {
            return Some((p[0].1, p[0].2));
        }
        if i >= p.len() {
            let l = p[p.len() - 1];
            return Some((l.1, l.2));
        }
        let (a, b) = (p[i - 1], p[i]);
        let f = if b.0 > a.0 {
            (s - a.0) / (b.0 - a.0)
        } else {
            1.0
        };
        Some((a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2)))
    }

    /// The configurations in route order: the paper's array CT = [CT₁ … CTₙ] (eq. 2).
    pub fn configurations(&self) -> impl Iterator<Item = Configuration<'_>> + '_ {
        (0..self.configurations.len()).filter_map(|i| self.configuration(i))
    }
}
