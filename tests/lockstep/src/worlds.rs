//! Generated worlds: seeded route maps of networks the robot can travel,
//! for campaigns of lockstep missions on networks nobody here wrote.
//!
//! Everything follows from one `u64` seed ([`generate`]): the pipe diameter (9–20 in), the
//! route's length (log-uniform over [`WorldLimits`], 5–500 m by default), straights of
//! 0.4–50 m (log-uniform), slopes within ±15° changed only by vertical bends (`up`/`down`,
//! the difference of the two slopes, so 10–30°), horizontal bends of 10–90° at 1–3 D both
//! ways, tees in all nine entry/exit combinations, a flow of up to ±0.7 m/s redrawn at each
//! tee, and B open or capped. About a quarter of the worlds start with an invisible first
//! fitting: a first straight longer than 1 m ending in a tee entered along its run and left
//! straight on or into a side branch, which the rangefinder never sees.
//!
//! Two departures, because the route format and the robot's arms set them:
//! - A tee turning up or down (exits `branch-up`/`branch-down`, `run-up`/`run-down`) leaves
//!   onto a vertical riser (±90°, 0.4–2 m), closed by a 90° vertical bend back to level; such
//!   tees are drawn only on a level pipe (on a slope the riser would lean past vertical). The
//!   riser is the one place a slope exceeds ±15°: a service riser, as utilities lay them.
//! - Horizontal bends and tees keep the slope of the pipe they are in (the map's convention:
//!   inclinations are the straights' as written, `schemas/route/README.md`).
//!
//! Pass-through fittings are not generated: the route format has none yet (every fitting is
//! a stop). Map errors are not drawn here: the campaign runs each world through
//! [`pipebot_plant::sim_params`], the world `pipebot run --sim` faces (straights off by σ 3 %,
//! sensor noise, inertia error, actuation delay, all from the mission's seed).

use std::f64::consts::PI;
use std::fmt::Write as _;

use pipebot_route::{INCH_M, RouteMap};

/// The range of a generated world's length along the centreline, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldLimits {
    /// Shortest route, m (at least 5).
    pub min_length_m: f64,
    /// Longest route, m (at most 500).
    pub max_length_m: f64,
}

impl Default for WorldLimits {
    fn default() -> Self {
        Self {
            min_length_m: 5.0,
            max_length_m: 500.0,
        }
    }
}

/// One tee's way through: where the robot enters and leaves (the route format's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TeeWay {
    /// `run` or `branch`.
    pub entry: &'static str,
    /// `straight`, `branch-left`, …, `run-down`.
    pub exit: &'static str,
}

/// Every tee entry/exit combination the route format accepts.
pub const TEE_WAYS: [TeeWay; 9] = [
    TeeWay {
        entry: "run",
        exit: "straight",
    },
    TeeWay {
        entry: "run",
        exit: "branch-left",
    },
    TeeWay {
        entry: "run",
        exit: "branch-right",
    },
    TeeWay {
        entry: "run",
        exit: "branch-up",
    },
    TeeWay {
        entry: "run",
        exit: "branch-down",
    },
    TeeWay {
        entry: "branch",
        exit: "run-left",
    },
    TeeWay {
        entry: "branch",
        exit: "run-right",
    },
    TeeWay {
        entry: "branch",
        exit: "run-up",
    },
    TeeWay {
        entry: "branch",
        exit: "run-down",
    },
];

impl TeeWay {
    /// The way turns up (+1), down (−1) or stays in the pipe's plane (0).
    pub fn vertical(self) -> i32 {
        if self.exit.ends_with("-up") {
            1
        } else if self.exit.ends_with("-down") {
            -1
        } else {
            0
        }
    }
}

/// What a generated world contains (for the campaign's failure lines and the tests).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorldFeatures {
    /// Pipe inner diameter, inches.
    pub diameter_in: f64,
    /// Length along the centreline, m.
    pub length_m: f64,
    /// Straights.
    pub straights: usize,
    /// Shortest and longest straight, m.
    pub straight_range_m: (f64, f64),
    /// Horizontal bends (left/right).
    pub horizontal_bends: usize,
    /// Vertical bends (up/down), the risers' closing bends included.
    pub vertical_bends: usize,
    /// Tees, by way through.
    pub tees: Vec<TeeWay>,
    /// Vertical risers after a tee turning up or down.
    pub risers: usize,
    /// Steepest straight outside the risers, degrees (absolute).
    pub max_slope_deg: f64,
    /// Largest flow, m/s (absolute).
    pub max_flow_m_s: f64,
    /// The first fitting is a tee entered along its run after a straight longer than 1 m:
    /// the rangefinder never sees it.
    pub invisible_first_fitting: bool,
    /// B has an end cap (the rangefinder sees it).
    pub capped: bool,
}

impl WorldFeatures {
    /// One line: diameter, length, fittings, the first fitting when invisible.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "{:.1} in, {:.1} m, {} straights, {} h-bends, {} v-bends, {} tees",
            self.diameter_in,
            self.length_m,
            self.straights,
            self.horizontal_bends,
            self.vertical_bends,
            self.tees.len()
        );
        if self.risers > 0 {
            let _ = write!(s, " ({} risers)", self.risers);
        }
        if self.invisible_first_fitting {
            s.push_str(", invisible first tee");
        }
        s
    }
}

/// A generated world: the route map (the robot's map; the campaign perturbs it into the true
/// network), its TOML text and what it contains.
#[derive(Debug, Clone)]
pub struct World {
    /// The seed it was generated from.
    pub seed: u64,
    /// The route map's TOML text (what `RouteMap::from_toml_str` read).
    pub toml: String,
    /// The parsed map.
    pub route: RouteMap,
    /// What it contains.
    pub features: WorldFeatures,
}

/// The generator of the worlds: `pipebot-core`'s SplitMix64, a small fixed generator, so a
/// seed names the same world on every build (the `rand` crates promise no stability of their
/// streams across versions), with the draws a world needs.
#[derive(Debug, Clone)]
struct SplitMix(pipebot_core::SplitMix64);

impl SplitMix {
    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        self.0.unit()
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.unit()).exp()
    }

    fn below(&mut self, n: usize) -> usize {
        ((self.unit() * n as f64) as usize).min(n - 1)
    }

    fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
}

/// Rounds to `step` (the map's values are written as a surveyor would).
fn round_to(x: f64, step: f64) -> f64 {
    (x / step).round() * step
}

/// Shortest and longest generated straight, m.
pub const STRAIGHT_RANGE_M: (f64, f64) = (0.4, 50.0);
/// Steepest generated slope outside the risers, degrees.
pub const MAX_SLOPE_DEG: f64 = 15.0;
/// Largest generated flow, m/s.
pub const MAX_FLOW_M_S: f64 = 0.7;
/// Smallest and largest bend angle, degrees.
pub const BEND_ANGLE_RANGE_DEG: (f64, f64) = (10.0, 90.0);
/// Smallest and largest bend centreline radius, pipe diameters.
pub const BEND_RADIUS_RANGE_D: (f64, f64) = (1.0, 3.0);

/// The route being written.
struct Writer {
    text: String,
    d_m: f64,
    length_m: f64,
    incl_deg: f64,
    flow: f64,
    f: WorldFeatures,
}

impl Writer {
    fn straight(&mut self, length_m: f64) {
        let l = round_to(length_m, 0.001).max(STRAIGHT_RANGE_M.0);
        let _ = write!(
            self.text,
            "\n[[segment]]\nkind = \"straight\"\nlength_m = {l}\ninclination_deg = {}\n\
             flow_m_s = {}\n",
            self.incl_deg, self.flow
        );
        self.length_m += l;
        self.f.straights += 1;
        let (lo, hi) = self.f.straight_range_m;
        self.f.straight_range_m = if self.f.straights == 1 {
            (l, l)
        } else {
            (lo.min(l), hi.max(l))
        };
        if self.incl_deg.abs() < 90.0 {
            self.f.max_slope_deg = self.f.max_slope_deg.max(self.incl_deg.abs());
        }
        self.f.max_flow_m_s = self.f.max_flow_m_s.max(self.flow.abs());
    }

    fn bend(&mut self, angle_deg: f64, radius_d: f64, turn: &str) {
        let _ = write!(
            self.text,
            "\n[[segment]]\nkind = \"bend\"\nangle_deg = {angle_deg}\nradius_d = {radius_d}\n\
             turn = \"{turn}\"\n"
        );
        self.length_m += radius_d * self.d_m * angle_deg.to_radians();
        if turn == "up" || turn == "down" {
            self.f.vertical_bends += 1;
        } else {
            self.f.horizontal_bends += 1;
        }
    }

    fn tee(&mut self, way: TeeWay, branch_d_m: f64) {
        let _ = write!(
            self.text,
            "\n[[segment]]\nkind = \"tee\"\nentry = \"{}\"\nexit = \"{}\"\n\
             branch_diameter_m = {branch_d_m}\n",
            way.entry, way.exit
        );
        self.length_m += if way.exit == "straight" {
            branch_d_m
        } else {
            PI * (self.d_m + branch_d_m) / 8.0
        };
        self.f.tees.push(way);
    }
}

/// The TOML text of world `seed` within `limits` (deterministic), and what it contains.
pub fn world_toml(seed: u64, limits: &WorldLimits) -> (String, WorldFeatures) {
    let mut rng = SplitMix(pipebot_core::SplitMix64::new(seed ^ 0x5749_4F52_4C44_5331));
    let lo = limits.min_length_m.clamp(5.0, 500.0);
    let hi = limits.max_length_m.clamp(lo, 500.0);
    let d_in = round_to(rng.uniform(9.0, 20.0), 0.1).clamp(9.0, 20.0);
    let d_m = d_in * INCH_M;
    // The last straight is at least 0.4 m and rounds to a millimetre: keep room for both.
    // A fitting after the straight before the last may overrun the target by its own length
    // (a riser and its bend: up to 5 m): room for it below the longest.
    let target_m = rng.log_uniform(lo + 0.5, (hi - 6.0).max(lo + 0.5));
    let mut w = Writer {
        text: format!(
            "version = 1\nname = \"world {seed}\"\n\
             note = \"generated by pipebot-lockstep worlds::generate({seed})\"\n\
             diameter_in = {d_in}\n"
        ),
        d_m,
        length_m: 0.0,
        incl_deg: if rng.chance(0.5) {
            0.0
        } else {
            round_to(rng.uniform(-MAX_SLOPE_DEG, MAX_SLOPE_DEG), 0.1)
        },
        flow: round_to(rng.uniform(-MAX_FLOW_M_S, MAX_FLOW_M_S), 0.01),
        f: WorldFeatures {
            diameter_in: d_in,
            ..WorldFeatures::default()
        },
    };
    let straight_len = |rng: &mut SplitMix| rng.log_uniform(STRAIGHT_RANGE_M.0, STRAIGHT_RANGE_M.1);
    let radius_d = |rng: &mut SplitMix| {
        round_to(
            rng.uniform(BEND_RADIUS_RANGE_D.0, BEND_RADIUS_RANGE_D.1),
            0.1,
        )
    };
    let invisible_first = rng.chance(0.25);
    let mut first = true;
    loop {
        let remaining = target_m - w.length_m;
        if first && invisible_first {
            // Never the last straight: it ends in the tee.
            w.straight(rng.uniform(1.05, 10.0).min((remaining - 1.0).max(1.05)));
            let way = TEE_WAYS[rng.below(3)];
            let bd = if way.exit == "straight" {
                round_to(rng.uniform(0.05, d_m), 0.001)
            } else {
                d_m
            };
            w.tee(way, bd);
            w.f.invisible_first_fitting = true;
            w.flow = round_to(rng.uniform(-MAX_FLOW_M_S, MAX_FLOW_M_S), 0.01);
            first = false;
            continue;
        }
        let mut len = straight_len(&mut rng);
        // The straight that reaches the target length takes what is left; one longer than a
        // straight can be is followed by a fitting and more.
        let last = remaining <= len + STRAIGHT_RANGE_M.0;
        if last {
            len = remaining.clamp(STRAIGHT_RANGE_M.0, STRAIGHT_RANGE_M.1);
        }
        w.straight(len);
        if last && target_m - w.length_m < STRAIGHT_RANGE_M.0 {
            break;
        }
        first = false;
        let pick = rng.unit();
        if pick < 0.4 {
            let angle = round_to(
                rng.uniform(BEND_ANGLE_RANGE_DEG.0, BEND_ANGLE_RANGE_DEG.1),
                0.1,
            );
            let turn = if rng.chance(0.5) { "left" } else { "right" };
            w.bend(angle, radius_d(&mut rng), turn);
        } else if pick < 0.6 {
            // A new slope at least 10° from this one (a bend's smallest angle), within ±15°.
            let cur = w.incl_deg;
            let mut options = Vec::with_capacity(2);
            if cur + 10.0 <= MAX_SLOPE_DEG {
                options.push((cur + 10.0, MAX_SLOPE_DEG));
            }
            if cur - 10.0 >= -MAX_SLOPE_DEG {
                options.push((-MAX_SLOPE_DEG, cur - 10.0));
            }
            let (a, b) = options[rng.below(options.len())];
            let target = round_to(rng.uniform(a, b), 0.1);
            let delta = round_to(target - cur, 0.1);
            let angle = delta.abs().max(BEND_ANGLE_RANGE_DEG.0);
            let turn = if delta > 0.0 { "up" } else { "down" };
            w.bend(angle, radius_d(&mut rng), turn);
            let next = if delta > 0.0 {
                cur + angle
            } else {
                cur - angle
            };
            w.incl_deg = round_to(next, 0.1).clamp(-MAX_SLOPE_DEG, MAX_SLOPE_DEG);
        } else {
            let mut way = TEE_WAYS[rng.below(TEE_WAYS.len())];
            if way.vertical() != 0 && w.incl_deg != 0.0 {
                // On a slope a riser would lean past vertical: the same entry, in the plane.
                way = if way.entry == "run" {
                    TEE_WAYS[rng.below(3)]
                } else {
                    TEE_WAYS[5 + rng.below(2)]
                };
            }
            let bd = if way.exit == "straight" {
                round_to(rng.uniform(0.05, d_m), 0.001)
            } else {
                d_m
            };
            w.tee(way, bd);
            w.flow = round_to(rng.uniform(-MAX_FLOW_M_S, MAX_FLOW_M_S), 0.01);
            if way.vertical() != 0 {
                let up = way.vertical() > 0;
                w.incl_deg = if up { 90.0 } else { -90.0 };
                w.straight(rng.uniform(STRAIGHT_RANGE_M.0, 2.0));
                w.bend(90.0, radius_d(&mut rng), if up { "down" } else { "up" });
                w.incl_deg = 0.0;
                w.f.risers += 1;
            }
        }
    }
    if rng.chance(0.5) {
        let cap = round_to(rng.uniform(0.0, 0.5), 0.001);
        let _ = write!(w.text, "\n[end]\ncap_after_m = {cap}\n");
        w.f.capped = true;
    }
    w.f.length_m = w.length_m;
    (w.text, w.f)
}

/// World `seed` with the default limits (5–500 m).
///
/// # Panics
/// When the generated map fails the route parser: a generator bug (the property test over
/// many seeds guards it).
pub fn generate(seed: u64) -> World {
    generate_within(seed, &WorldLimits::default())
}

/// World `seed` within `limits` (e.g. short worlds for a CI-sized campaign).
///
/// # Panics
/// As [`generate`].
pub fn generate_within(seed: u64, limits: &WorldLimits) -> World {
    let (toml, mut features) = world_toml(seed, limits);
    let origin = format!("generated world {seed}");
    let route = RouteMap::from_toml_str(&toml, &origin)
        .unwrap_or_else(|e| panic!("the generator wrote an invalid map: {e}\n{toml}"));
    features.length_m = route.total_length_m();
    World {
        seed,
        toml,
        route,
        features,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_names_one_world() {
        assert_eq!(generate(42).toml, generate(42).toml);
        assert_ne!(generate(42).toml, generate(43).toml);
    }
}
