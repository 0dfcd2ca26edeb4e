//! Localizer of pipebot (paper section 5): a sans-IO particle filter over arc length along the
//! route map, from wheel odometry and the forward rangefinder, publishing a
//! [`PoseEstimate`](pipebot_msgs::PoseEstimate) whose standard deviation is honest — the true
//! error lies inside 3σ in practically every case, so the navigator knows when a stop is on
//! the mark.
//!
//! ```text
//! WheelState ─► WheelOdometry ─► predict(delta, stamp) ─┐
//! RangeSample ─────────────────► update_range(sample) ──┼─► ParticleFilter ─► estimate()
//! ```
//!
//! # State
//!
//! A particle is an arc length s along the route (m from A, on the *map*: the navigator's
//! coordinates), its segment (derived), a slip scale η for the segment it is in, and relative
//! length errors e of three straights: the one it is in (inside a configuration: the next one)
//! and the two after. Real maps are inaccurate: straights come from drawings and surveys, off by
//! a few per cent, fittings are standard parts. The true distance between two map points in a
//! straight is (1 + e) times the map's, so
//!
//! - **motion** in a straight: Δs = Δ_odometry (1 + η) / (1 + e) + white noise; in a
//!   configuration Δs = Δ_odometry (1 + η);
//! - **measurement**: the expected reading is the map's geometry with the particle's own
//!   straights' errors applied: the rest of the current straight, a straight seen through a
//!   straight-on tee, … (see below).
//!
//! # Why the reported σ stays honest
//!
//! The map's length error is *correlated*: the whole straight is longer or shorter, so after
//! an odometry-only stretch of length L the error is e L, growing linearly, not as √L. A
//! random walk per step (σ ∝ √distance) would under-report it by √(L / step). Each particle
//! therefore carries a persistent e ~ N(0, `map_error_fraction`) per straight (clipped at 3σ),
//! drawn when the straight enters its window and then only copied by resampling; the cloud's
//! spread in a blind straight grows as σ_map L and covers the true e L.
//!
//! The same error makes a wall seen from afar misleading: 2 m before a bend, a 5 % longer
//! straight puts the wall 10 cm further than the map says. A filter that compared readings with
//! the map alone would converge, with 16 readings a second, onto a position 10 cm off and
//! report a σ of millimetres. Here a reading constrains (s, e) jointly: (1 + e)(end − s) is what
//! the sonar measures, so the position stays uncertain by σ_e (end − s) until odometry history
//! (a well-known start of the straight, from the previous fix) or the approach itself narrows
//! it: the reported σ shrinks with the distance to the wall, to below 2 cm at the stop points
//! (14 in before a configuration).
//!
//! Slip η ~ N(0, `slip_noise_fraction`) per particle and segment (clipped at 3σ, drawn anew in
//! each segment: the load, hence the slip, changes with slope and flow). Through a
//! configuration the wheels' mean arc differs from the centreline by a few per cent (the body's
//! attitude in the turn; an elbow's true radius; a tee's path is approximate), so there
//! η ~ N(0, max(`map_error_fraction`, `slip_noise_fraction`)). On top, white noise of
//! σ = `slip_noise_fraction` √|Δ| √(1 m) per step (uniform with that variance: cheaper, and
//! normal once summed over the many encoder steps of a centimetre).
//!
//! # Measurement model
//!
//! Thrun's beam model with weights `z_hit`, `z_short`, `z_max`, `z_rand` (normalised to 1):
//! a hit N(r, σ) truncated to [0, max], short readings λ e^(−λz) below r (debris, steps:
//! normalised over [0, r]), uniform random readings over [0, max], and the max-range spike for
//! "no echo": a missing echo counts as a max-range reading — `z_max` plus the uniform part's
//! density — where a wall is expected, and `z_hit` more where none is (open pipe, an open
//! branch); an echo where none is expected is short or random. An out-of-range echo (closer
//! than the minimum) counts as a reading at the minimum. A particle whose expected reading
//! (its own length errors applied) lies beyond the maximum range expects no echo, whatever the
//! map's point says: a straight longer than the map's puts its end wall out of reach where the
//! map's would be seen.
//!
//! The expected reading comes from
//! [`RouteMap::expected_range_m`](pipebot_route::RouteMap::expected_range_m) — the geometry the
//! simulator's plant uses too, cone included — sampled every 5 mm into a lookup table at
//! construction (the geometry per particle costs 170 ns, the table 8 ns; `benches/update.rs`),
//! with per point:
//!
//! - the sensitivities ℓⱼ = ∂r/∂eⱼ to the straights the beam runs along (the map with each
//!   straight lengthened by 1 %, differenced). A particle in a straight reads the map's value
//!   lever × e₀ further back (lever: the rest of the straight, or the distance to a reflector
//!   in it), which is exact across the geometry's kinks (the cone's regimes); further
//!   straights enter linearly, r + Σ ℓⱼ eⱼ;
//! - the hit's σ: `sigma_hit_m`, widened where the reading changes fast with s (|dr/ds| × 1 cm,
//!   half the jump across a jump: a single reading at such a transition would otherwise pin s
//!   to a millimetre on the strength of an idealised geometry and starve the cloud) and by
//!   σ_map ℓ for straights beyond the three carried;
//! - soft edges of what is seen: within a few cm of where the map's reading switches between
//!   an echo and none, the probability of an echo is a normal CDF of the distance (1 cm), so a
//!   single dropout right after a wall comes into view cannot move the estimate by a whole
//!   reading interval;
//! - the truncation and short-reading normalisers.
//!
//! So an update costs two table reads, a table Gaussian and a few flops per particle.
//! Readings are compared at their own time: the particles are moved by speed × (range stamp −
//! last odometry stamp).
//!
//! Weights are normalised (floored at 1e-150: subnormal numbers would make the tails a hundred
//! times slower); their sum before normalising is the mean likelihood Σ wᵢ p(z|sᵢ), kept for
//! kidnap detection; the effective sample size 1/Σwᵢ² decides low-variance (systematic)
//! resampling below `resample_ess_fraction` N. Length errors that have not yet shaped a
//! particle (no reading depended on them, it has not entered their straight) are still their
//! prior and are drawn anew at each resampling, so that resampling's genetic drift cannot thin
//! them out before they matter. After a degenerate update (ESS below 10 % N, e.g. the first echo
//! after a global start) the copies of each ancestor get their length errors jittered by
//! Silverman's bandwidth times the posterior spread, and their position moved along the
//! reading's constraint (1 + e) × lever = const, so that the few survivors do not leave as few
//! distinct hypotheses.
//!
//! # States
//!
//! `Idle` until the first odometry; then `Tracking` (insertion start) or `Converging` (global
//! start, until σ < `converged_std_m`). `lost_after` consecutive echoes with a mean likelihood
//! below `lost_likelihood` declare the estimate `Lost` (kidnapped, or the map is wrong): the
//! particles are resampled and every other one is spread uniformly over the estimate's segment
//! and two segments either side, with fresh errors; the filter keeps updating (and re-spreads
//! again after another `lost_after` poor echoes) until σ < `converged_std_m` with fitting echoes:
//! `Tracking` again. Missing echoes neither count nor reset the count: a dropout looks the same
//! as a wall that is not there, and a rangefinder that stays silent is the watchdog's business.
//!
//! # Validation
//!
//! `tests/plant.rs` drives the simulator's physical plant (`pipebot-plant`) through the
//! default network with equal wheel voltages, the body held aligned with the pipe (what the
//! stabiliser does; left alone, equal voltages let it yaw to its 50° stop and the wheels
//! under-read by a third), its true network off the map by N(0, 3 %) per straight (clipped at
//! 9 %), or by up to ±5 %, with the HC-SR04's noise and dropouts: the true error lies inside 3σ
//! in every published estimate over 20 seeds each (and 100 more each with `--ignored`), σ is
//! below 1 cm at the stop points before the walls the sonar sees, a global start converges
//! within the first straight, a kidnap by a straight's length is detected after `lost_after`
//! echoes and recovered within half a metre.
//!
//! # Random numbers
//!
//! A small xoshiro256++ seeded by SplitMix64 (`cfg.seed`), Box–Muller for normals, written out
//! in the crate (no `rand` dependency): the same seed and inputs give bit-identical estimates,
//! independent of dependency updates. The motion update's white noise takes 32 bits per
//! particle, two particles per draw.
//!
//! # Cost
//!
//! Every buffer is allocated in [`ParticleFilter::new`]; `predict`, `update_range` and
//! `estimate` do not allocate (`tests/no_alloc.rs`). The particles are a structure of arrays
//! (one vector per field) and the three loops work on four particles at a time in SIMD
//! ([`wide`]: SSE2 on the x86-64 baseline, AVX where enabled, NEON on aarch64), the table
//! reads per lane: per particle, `predict` is about 25 instructions on the x86-64 baseline,
//! `update_range` about 75 (40 of them reading the table's entry and the Gaussian),
//! `estimate` 1 (valgrind's callgrind; before: 49, 133 and 9). Blocks whose particles are in
//! different segments, in a straight with reflectors or read a table point of another window
//! take a scalar path that computes the same numbers (a unit test compares them bit for bit).
//! See `benches/update.rs` for times. The table takes 96 bytes per 5 mm of route (2.5 MB for
//! 130 m; the grid coarsens beyond a million points) and its construction differences the
//! geometry once per straight.
#![forbid(unsafe_code)]

mod filter;
mod odometry;
mod rng;
mod table;

pub use filter::{FilterStats, ParticleFilter};
pub use odometry::WheelOdometry;

#[cfg(test)]
mod tests;
