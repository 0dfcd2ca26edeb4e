//! Ground truth against the robot's map: a [`MapPerturbation`] turns the route map (what the
//! robot believes) into the plant's true network (what it travels), and [`Obstacle`]s with a
//! height sit on the true network.
//!
//! Real maps are inaccurate: the straights' lengths come from drawings and surveys, the fittings
//! (bends, tees) are standard parts. So only the straights are perturbed: each straight's true
//! length is `L (1 + σ z)`, z a seeded standard normal clipped to ±`max_sigmas`, its listed
//! reflectors (`obstacles_at_m`) scaled with it; bends, tees, the end and the order of the
//! configurations stay the map's. Should the shortened straights leave a configuration closer
//! than its stop distance (the route crate rejects that), the draw is repeated with |z| (only
//! lengthening), which always validates.
//!
//! Obstacle climbing (a step or debris ring of height h at a true arc length, met by all three
//! wheels at once): a wheel of radius R pressed against the wall with normal force N meets the
//! step's edge at the angle θ, cos θ = (R − h)/R, from the wall normal; to roll up the edge the
//! wheel must push the body's arm spring inward, which takes a force along the pipe of
//! N tan θ = N √(2Rh − h²)/(R − h) per wheel (quasi-static wheel-over-step). The obstacle
//! therefore resists the body like static friction of magnitude Σ N_i tan θ while the wheels
//! ride up the edge (over √(2Rh − h²) of travel), and blocks it outright for h ≥ R. Traction
//! is bounded by μ N_i per wheel, so a step is climbable only if tan θ < μ (h < R (1 −
//! 1/√(1 + μ²)): 7.1 mm for R = 5 cm, μ = 0.6) and the motors deliver the force; otherwise the
//! wheels stall (torque below the traction limit) or slip (above it).

use pipebot_route::RouteMap;

use pipebot_core::SplitMix64;

/// Seeded perturbation of the straights' lengths of a route map (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPerturbation {
    /// Seed of the draw.
    pub seed: u64,
    /// Standard deviation of each straight's relative length error, dimensionless (0.03).
    pub length_sigma_fraction: f64,
    /// Largest error, in standard deviations (3).
    pub max_sigmas: f64,
}

impl MapPerturbation {
    /// The default perturbation of `seed`: σ = 3 % of each straight, clipped at 3σ.
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            length_sigma_fraction: 0.03,
            max_sigmas: 3.0,
        }
    }

    /// The relative length factors `1 + σ z` of the map's straights, in route order
    /// (dimensionless); `lengthen_only` uses |z|.
    fn factors(&self, count: usize, lengthen_only: bool) -> Vec<f64> {
        let mut rng = SplitMix64::new(self.seed ^ 0x4D41_5050_4552_5455);
        let max = self.max_sigmas.max(0.0);
        (0..count)
            .map(|_| {
                let mut z = rng.gaussian().clamp(-max, max);
                if lengthen_only {
                    z = z.abs();
                }
                (1.0 + self.length_sigma_fraction * z).max(0.05)
            })
            .collect()
    }

    /// The true network of `map`: its straights' lengths perturbed (deterministic per seed).
    pub fn apply(&self, map: &RouteMap) -> RouteMap {
        let count = map
            .segments()
            .iter()
            .filter(|s| s.straight().is_some())
            .count();
        for lengthen_only in [false, true] {
            let factors = self.factors(count, lengthen_only);
            let text = scale_straights(&map.to_toml_string(), &factors);
            if let Ok(route) = RouteMap::from_toml_str(&text, &format!("{} (true)", map.name())) {
                return route;
            }
        }
        map.clone()
    }
}

/// Rewrites the canonical TOML of a route map with each straight's `length_m` and
/// `obstacles_at_m` multiplied by its factor.
fn scale_straights(text: &str, factors: &[f64]) -> String {
    let mut out = String::with_capacity(text.len() + 64);
    let mut straight = false;
    let mut k = 0usize;
    let mut factor = 1.0;
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("[[segment]]") || t.starts_with("[end]") {
            straight = false;
        } else if t == "kind = \"straight\"" {
            straight = true;
            factor = factors.get(k).copied().unwrap_or(1.0);
            k += 1;
        } else if straight && let Some(v) = t.strip_prefix("length_m = ") {
            if let Ok(x) = v.trim().parse::<f64>() {
                out.push_str(&format!("length_m = {:?}\n", x * factor));
                continue;
            }
        } else if straight && let Some(v) = t.strip_prefix("obstacles_at_m = [") {
            let list: Vec<String> = v
                .trim_end_matches(']')
                .split(',')
                .filter_map(|x| x.trim().parse::<f64>().ok())
                .map(|x| format!("{:?}", x * factor))
                .collect();
            out.push_str(&format!("obstacles_at_m = [{}]\n", list.join(", ")));
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// Arc length on `to` of the point at arc length `s` (m) on `from`, for two versions of the same
/// network (same segments, lengths differing): same segment, same fraction of it, m.
pub fn corresponding_arc_length_m(from: &RouteMap, to: &RouteMap, s: f64) -> f64 {
    let total = from.total_length_m();
    if s <= 0.0 || from.segments().len() != to.segments().len() {
        return s;
    }
    if s >= total {
        return to.total_length_m() + (s - total);
    }
    let Some(i) = from.segment_index_at(s) else {
        return s;
    };
    let (a, b) = (&from.segments()[i], &to.segments()[i]);
    let len = a.end_m - a.start_m;
    let f = if len > 0.0 {
        (s - a.start_m) / len
    } else {
        0.0
    };
    b.start_m + f * (b.end_m - b.start_m)
}

/// A step or debris ring on the pipe wall at a true arc length, met by all three wheels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// True arc length of its face, m.
    pub at_m: f64,
    /// Height above the wall, m (≥ the wheel radius: impassable).
    pub height_m: f64,
}

impl Obstacle {
    /// tan θ of the edge contact, cos θ = (R − h)/R, for wheel radius `r_m` (m); infinite for
    /// h ≥ R, 0 for h ≤ 0 (dimensionless).
    pub fn edge_slope(&self, r_m: f64) -> f64 {
        let h = self.height_m;
        if h <= 0.0 {
            0.0
        } else if h >= r_m {
            f64::INFINITY
        } else {
            (2.0 * r_m * h - h * h).sqrt() / (r_m - h)
        }
    }

    /// Travel over which the wheels ride up the edge, √(2Rh − h²) for wheel radius `r_m`, m.
    pub fn climb_length_m(&self, r_m: f64) -> f64 {
        let h = self.height_m.clamp(0.0, r_m);
        (2.0 * r_m * h - h * h).max(0.0).sqrt()
    }

    /// Whether the obstacle can be climbed at all with wheel–wall friction `mu`: tan θ < μ.
    pub fn climbable_with_friction(&self, r_m: f64, mu: f64) -> bool {
        self.edge_slope(r_m) < mu
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn network() -> RouteMap {
        RouteMap::from_toml_str(
            "name = \"net\"\ndiameter_in = 14\n\
             [[segment]]\nkind = \"straight\"\nlength_m = 2.0\nobstacles_at_m = [1.0]\n\
             [[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\nturn = \"left\"\n\
             [[segment]]\nkind = \"straight\"\nlength_m = 3.0\n\
             [[segment]]\nkind = \"tee\"\nentry = \"run\"\nexit = \"branch-right\"\n\
             [[segment]]\nkind = \"straight\"\nlength_m = 4.0\n",
            "net",
        )
        .unwrap()
    }

    #[test]
    fn perturbation_is_deterministic_bounded_and_keeps_the_configurations() {
        let map = network();
        let p = MapPerturbation::new(7);
        let (a, b) = (p.apply(&map), p.apply(&map));
        assert_eq!(a, b);
        assert_ne!(a, MapPerturbation::new(8).apply(&map));
        let mut differs = false;
        for (m, t) in map.segments().iter().zip(a.segments()) {
            assert_eq!(m.kind_name(), t.kind_name());
            let (lm, lt) = (m.end_m - m.start_m, t.end_m - t.start_m);
            if m.straight().is_some() {
                assert!((lt / lm - 1.0).abs() <= 3.0 * 0.03 + 1e-12, "{lt} vs {lm}");
                differs |= (lt - lm).abs() > 1e-9;
            } else {
                assert!((lt - lm).abs() < 1e-9);
            }
        }
        assert!(differs);
        let kinds = |r: &RouteMap| r.configurations().map(|c| c.label()).collect::<Vec<_>>();
        assert_eq!(kinds(&map), kinds(&a));
        // Reflectors move with their straight.
        let (om, ot) = (
            map.segments()[0].straight().unwrap().obstacles_at_m[0],
            a.segments()[0].straight().unwrap().obstacles_at_m[0],
        );
        let f = a.segments()[0].end_m / map.segments()[0].end_m;
        assert!((ot - om * f).abs() < 1e-9);
        // The truth maps back onto the map segment by segment.
        let c = a.configuration(1).unwrap().start_m();
        let back = corresponding_arc_length_m(&a, &map, c);
        assert!((back - map.configuration(1).unwrap().start_m()).abs() < 1e-9);
    }

    #[test]
    fn many_seeds_stay_within_the_bounds_and_near_sigma() {
        let map = network();
        let mut sq = 0.0;
        let mut n = 0.0;
        for seed in 0..200 {
            let t = MapPerturbation::new(seed).apply(&map);
            for (m, t) in map.segments().iter().zip(t.segments()) {
                if m.straight().is_some() {
                    let e = (t.end_m - t.start_m) / (m.end_m - m.start_m) - 1.0;
                    assert!(e.abs() <= 0.09 + 1e-12);
                    sq += e * e;
                    n += 1.0;
                }
            }
        }
        let sd = (sq / n).sqrt();
        assert!((sd - 0.03).abs() < 0.005, "{sd}");
    }

    #[test]
    fn climbing_needs_less_than_the_friction_slope() {
        let low = Obstacle {
            at_m: 1.0,
            height_m: 0.003,
        };
        let high = Obstacle {
            at_m: 1.0,
            height_m: 0.015,
        };
        assert!(low.climbable_with_friction(0.05, 0.6));
        assert!(!high.climbable_with_friction(0.05, 0.6));
        assert!(
            Obstacle {
                at_m: 0.0,
                height_m: 0.05
            }
            .edge_slope(0.05)
            .is_infinite()
        );
        assert!((low.climb_length_m(0.05) - (0.1 * 0.003 - 0.003f64 * 0.003).sqrt()).abs() < 1e-12);
    }
}
