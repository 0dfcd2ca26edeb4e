//! A seeded generator of long multi-fitting route maps for the scale figures and the range
//! table's tests: straights of random length (with now and then a listed reflector), bends of
//! 10–90° at 1–3 D towards every side, tees passed straight on, turned into and entered from
//! the branch, and a capped end. Deterministic for a seed (pipebot-core's SplitMix64).

/// The simulator's generator (SplitMix64: the same stream on every platform).
struct Mix(pipebot_core::SplitMix64);

impl Mix {
    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        self.0.unit()
    }

    fn pick<'a>(&mut self, items: &[&'a str]) -> &'a str {
        items[(self.0.next_u64() % items.len() as u64) as usize]
    }
}

/// Which fittings a generated route has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(dead_code)] // each includer uses some
pub enum Fittings {
    /// Bends of 10–90° at 1–3 D, tees of every entry and exit (straight-on tees the
    /// rangefinder cannot see included), reflectors in some straights: the geometry's variety.
    Mixed,
    /// Horizontal bends of 30–90° at 1.5–3 D only in level pipe, no reflectors: every fitting
    /// in the rangefinder's view, as on the default network (for a mission that runs its whole length while
    /// generated worlds with blind fittings still fail).
    Visible,
}

/// The route map text (the route crate's TOML format) of a 14-in main of about `length_m` m
/// along the centreline with `fittings` configurations of the kinds `kinds` (in random
/// order), drawn from `seed`; every dwell is 1 s.
pub fn scale_route_toml(seed: u64, fittings: usize, length_m: f64, kinds: Fittings) -> String {
    use std::fmt::Write as _;
    let diameter = 0.3556;
    let mut rng = Mix(pipebot_core::SplitMix64::new(seed ^ 0x5CA1_E000));
    let mut fitting_text = Vec::with_capacity(fittings);
    let mut fitting_len = 0.0;
    for _ in 0..fittings {
        let mut s = String::from("\n[[segment]]\n");
        if kinds == Fittings::Visible || rng.unit() < 0.7 {
            let (angle, radius_d) = match kinds {
                Fittings::Mixed => (
                    10.0 + (rng.unit() * 80.0).round(),
                    1.0 + (rng.unit() * 4.0).round() / 2.0,
                ),
                Fittings::Visible => (
                    30.0 + (rng.unit() * 60.0).round(),
                    1.5 + (rng.unit() * 3.0).round() / 2.0,
                ),
            };
            let turn = match kinds {
                Fittings::Mixed => rng.pick(&["left", "right", "up", "down"]),
                Fittings::Visible => rng.pick(&["left", "right"]),
            };
            fitting_len += radius_d * diameter * f64::to_radians(angle);
            let _ = write!(
                s,
                "kind = \"bend\"\nangle_deg = {angle}\nradius_d = {radius_d}\nturn = \"{turn}\"\n"
            );
        } else {
            let (entry, exit) = if rng.unit() < 0.75 {
                (
                    "run",
                    rng.pick(&["straight", "straight", "branch-left", "branch-right"]),
                )
            } else {
                ("branch", rng.pick(&["run-left", "run-right"]))
            };
            fitting_len += diameter;
            let _ = write!(
                s,
                "kind = \"tee\"\nentry = \"{entry}\"\nexit = \"{exit}\"\n"
            );
        }
        s.push_str("dwell_s = 1\n");
        fitting_text.push(s);
    }
    let straights = fittings + 1;
    let weights: Vec<f64> = (0..straights).map(|_| 0.2 + 1.6 * rng.unit()).collect();
    let sum: f64 = weights.iter().sum();
    let budget = (length_m - fitting_len).max(0.0);
    let mut out = format!(
        "version = 1\nname = \"scale {seed}\"\nnote = \"generated: {fittings} fittings, about \
         {length_m} m\"\ndiameter_m = {diameter}\n"
    );
    for (i, w) in weights.iter().enumerate() {
        let len = (budget * w / sum).max(0.8);
        let len = (len * 1000.0).round() / 1000.0;
        let _ = write!(
            out,
            "\n[[segment]]\nkind = \"straight\"\nlength_m = {len}\ninclination_deg = {}\n\
             flow_m_s = {}\n",
            // `+ 0.0`: no "-0" in the text.
            ((rng.unit() - 0.5) * 6.0).round() * f64::from(kinds == Fittings::Mixed) + 0.0,
            ((rng.unit() - 0.5) * 0.6 * 100.0).round() / 100.0 + 0.0
        );
        if kinds == Fittings::Mixed && len > 3.0 && rng.unit() < 0.2 {
            let at = ((0.3 + 0.4 * rng.unit()) * len * 1000.0).round() / 1000.0;
            let _ = writeln!(out, "obstacles_at_m = [{at}]");
        }
        if let Some(f) = fitting_text.get(i) {
            out.push_str(f);
        }
    }
    out.push_str("\n[end]\ncap_after_m = 0.0\ndwell_s = 1\n");
    out
}
