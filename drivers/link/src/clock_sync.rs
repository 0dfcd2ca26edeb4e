//! Clock synchronisation: maps the MCU's µs time stamps to host `CLOCK_MONOTONIC` ns.

use pipebot_wire::{HeartbeatReply, McuClock, MessageType, TimeBase};

/// Round-trip samples kept (at 5 Hz: 51 s).
const SAMPLE_CAP: usize = 256;
/// Samples older than this (host time, relative to the newest) are not used, ns.
const MAX_SAMPLE_AGE_NS: u64 = 120_000_000_000;
/// One-way bound points kept, one per bucket.
const BOUND_CAP: usize = 64;
/// Bucket width for one-way bound points, MCU ns.
const BOUND_BUCKET_NS: u64 = 250_000_000;
/// Prior standard deviation of the MCU clock's rate against the host's (500 ppm: a crystal is
/// tens of ppm off, this leaves room for a poor one or a resonator's temperature).
const DRIFT_PRIOR_SD: f64 = 500e-6;
/// The drift counts as fitted once its posterior standard deviation is below this (20 ppm).
const DRIFT_FITTED_SD: f64 = 20e-6;
/// Replies arriving later than this after their heartbeat are discarded, ns.
const MAX_ROUND_TRIP_NS: u64 = 1_000_000_000;
/// Residual delays below this count as this in the fit's weights, ns (an unpaced line or a
/// 4 µs `micros()` step can make δ zero or negative; one sample must not take all the weight).
const DELAY_FLOOR_NS: i64 = 20_000;
/// A fitted slope further than this from 1 is rejected as nonsense (2 %).
const MAX_DRIFT: f64 = 0.02;

#[derive(Debug, Clone, Copy, Default)]
struct Sample {
    /// MCU midpoint, MCU ns (extended µs × 1000).
    mcu_ns: u64,
    /// Host time of the midpoint, ns.
    host_ns: i64,
    /// Residual round-trip delay, ns (may be slightly negative on an unpaced line).
    delay_ns: i64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Bound {
    /// Frame time stamp, MCU ns.
    mcu_ns: u64,
    /// Latest host time at which it can have been stamped, ns.
    host_ns: i64,
}

/// host = host_ref + slope · (mcu − mcu_ref).
///
/// In i128: the MCU's stamps are outside values (firmware pushing its clock forward, a forged
/// frame), and the extended MCU time spans the whole u64 ns range, so the offset from a host
/// time to it does not fit an i64 (an i64 sum of a saturated cast overflowed, a panic in debug
/// and a time in the past in release). Only what leaves the mapping is clamped.
#[derive(Debug, Clone, Copy)]
struct Mapping {
    mcu_ref_ns: u64,
    host_ref_ns: i128,
    slope: f64,
}

impl Mapping {
    fn host_ns(&self, mcu_ns: u64) -> i128 {
        let d = i128::from(mcu_ns) - i128::from(self.mcu_ref_ns);
        // |d| < 2⁶⁴ and the slope is within 2 % of 1: the cast is exact to the f64's
        // precision, and the sum stays far inside i128.
        self.host_ref_ns + (d as f64 * self.slope).round() as i128
    }

    /// Moves the mapping earlier by `late` (> 0), ns.
    fn lower(&mut self, late: i128) {
        self.host_ref_ns -= late;
    }
}

/// An i128 time clamped into i64, ns.
fn clamp_i64(v: i128) -> i64 {
    i64::try_from(v).unwrap_or(if v < 0 { i64::MIN } else { i64::MAX })
}

/// The result of one heartbeat round trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoundTrip {
    /// Host time from sending the heartbeat to reading the reply (t₄ − t₁), ns.
    pub rtt_ns: u64,
    /// Round trip minus the MCU's turnaround and both frames' line times, ns.
    pub delay_ns: i64,
}

/// Estimates the MCU clock's offset and drift and maps MCU time stamps to host time.
///
/// Fixed size (about 7 KiB), allocation-free. Times in: host `CLOCK_MONOTONIC` ns and the
/// MCU's wire `u32` µs stamps.
///
/// # Method
///
/// * **Round trips** (heartbeats, PROTOCOL.md 8.7): the host sends at t₁, the MCU stamps the
///   heartbeat's arrival T₂ and its reply's departure T₃, the host reads the reply at t₄. With
///   the line times of both frames (bytes × 10 bits / baud) taken out, the MCU midpoint
///   (T₂ + T₃)/2 happened at host time (t₁ + t₄ + ser_out − ser_back)/2 if both legs had the
///   same delay; the residual delay δ = (t₄ − t₁) − (T₃ − T₂) − ser_out − ser_back bounds the
///   error of that sample by ±δ/2.
/// * **Fit**: weighted least squares host = a + b·mcu over the round trips of the last 120 s
///   (at most 256), each weighted by the inverse of its worst-case error variance, 1/(δ/2)²
///   (δ floored at 20 µs). USB and scheduler queueing only ever add delay, so the fastest round
///   trips are the most symmetric and carry the weight; a 20 ms outlier weighs 10⁴ times less
///   than a clean 200 µs one and needs no threshold to be left out. The slope has a prior,
///   1 ± 500 ppm, added to the data's precision Σw(x − x̄)² (ridge regression): while the
///   window holds one fast round trip and a few slow ones, their "slope" is not believed; once
///   fast ones span seconds, the data decides. (This replaced least squares over the fastest
///   quarter of the window, which took its slope from 7 round trips at 5 s and reached 434 µs
///   in CI, 11 ms with 30 % of the legs delayed.) Least squares was chosen over a PLL or Kalman
///   filter because it has no gains to tune, converges in one window whatever the drift, is
///   insensitive to the heartbeat rate, and is what PROTOCOL.md 8.7 specifies; the fit costs
///   a few µs per heartbeat (5–10 Hz), nothing per frame.
/// * **One-way bound**: every MCU frame was stamped before it was sent, so it cannot have
///   been stamped after the host read it: host(T) ≤ t_rx. Before the first round trip the
///   mapping is taken from the first frame's arrival (slope 1) and lowered by every frame that
///   would otherwise map after its arrival; after each fit the same check over the tightest
///   frame of each 250 ms of the last 16 s lowers the fit if it maps any frame too late. (On a
///   UART the last byte arrives a line time after the stamp at the earliest, a tighter bound,
///   but the virtual MCU writes each frame to its pty at the frame's start time, so only the
///   arrival itself is a bound that holds for both.)
/// * **Reset**: [`ClockSync::reset`] on an MCU reset or a reopened port.
///
/// Accuracy in the unit tests (one-way delays 50–500 µs, 20 ms outliers, 4 µs `micros()`
/// steps, 5 Hz heartbeats, 200 Hz frames; largest error of each 30 s run after its first 5 s,
/// 2000 runs at drifts within ±500 ppm, `error_distribution`):
///
/// | legs 20 ms late | p50    | p99    | max     | previous fit (fastest quarter), max |
/// |-----------------|--------|--------|---------|-------------------------------------|
/// | 5 %             | 52 µs  | 114 µs | 165 µs  | 329 µs                              |
/// | 30 %            | 74 µs  | 195 µs | 342 µs  | 11 ms                               |
/// | 50 %, after 10 s| 75 µs  | 211 µs | 484 µs  | 18 ms                               |
///
/// At 200 ppm the drift comes out within 1 ppm after a minute.
#[derive(Debug, Clone)]
pub struct ClockSync {
    ns_per_byte: u64,
    clock: McuClock,
    samples: [Sample; SAMPLE_CAP],
    n_samples: usize,
    next_sample: usize,
    bounds: [Bound; BOUND_CAP],
    n_bounds: usize,
    next_bound: usize,
    bucket: Option<Bound>,
    map: Option<Mapping>,
    slope_fitted: bool,
    round_trips: u64,
    last: Option<RoundTrip>,
}

impl ClockSync {
    /// A clock sync for a line at `baud` (for the frames' line times; 0 = ignore them).
    pub fn new(baud: u32) -> Self {
        Self {
            ns_per_byte: if baud == 0 {
                0
            } else {
                10_000_000_000 / u64::from(baud)
            },
            clock: McuClock::new(),
            samples: [Sample::default(); SAMPLE_CAP],
            n_samples: 0,
            next_sample: 0,
            bounds: [Bound::default(); BOUND_CAP],
            n_bounds: 0,
            next_bound: 0,
            bucket: None,
            map: None,
            slope_fitted: false,
            round_trips: 0,
            last: None,
        }
    }

    /// Forgets everything (MCU reset: its clock restarted; or the port was reopened).
    pub fn reset(&mut self) {
        *self = Self {
            ns_per_byte: self.ns_per_byte,
            ..Self::new(0)
        };
    }

    /// Line time of `bytes` bytes at the configured baud (8N1), ns.
    pub fn line_time_ns(&self, bytes: usize) -> u64 {
        self.ns_per_byte * bytes as u64
    }

    /// Feeds one received frame: its header stamp `time_us` and the host time its last byte
    /// was read, ns. Extends the stamp, uses it as a one-way bound and returns its host time,
    /// ns.
    pub fn on_frame(&mut self, time_us: u32, rx_ns: u64) -> u64 {
        let mcu_ns = self.clock.extend(time_us).saturating_mul(1000);
        let bound = Bound {
            mcu_ns,
            host_ns: to_i64(rx_ns),
        };
        match &mut self.map {
            None => {
                self.map = Some(Mapping {
                    mcu_ref_ns: mcu_ns,
                    host_ref_ns: i128::from(bound.host_ns),
                    slope: 1.0,
                });
            }
            Some(map) => {
                let late = map.host_ns(mcu_ns) - i128::from(bound.host_ns);
                if late > 0 {
                    map.lower(late);
                }
            }
        }
        self.note_bound(bound);
        self.map_ns(mcu_ns)
    }

    /// Feeds a heartbeat reply, after its frame went through [`on_frame`](Self::on_frame).
    /// `rx_ns`: host time its last byte was read; `out_bytes`: bytes the host had queued up to
    /// and including the heartbeat's closing delimiter when it stamped `host_time_us` (27 when
    /// nothing was ahead of it). `None` if the reply is stale or inconsistent.
    pub fn on_heartbeat_reply(
        &mut self,
        reply: &HeartbeatReply,
        rx_ns: u64,
        out_bytes: usize,
    ) -> Option<RoundTrip> {
        let t1 = reply.host_time_us.checked_mul(1000)?;
        let rtt = rx_ns.checked_sub(t1)?;
        if rtt > MAX_ROUND_TRIP_NS {
            return None;
        }
        let m2 = self
            .clock
            .resolve(reply.mcu_rx_time_us)?
            .saturating_mul(1000);
        let m3 = self
            .clock
            .resolve(reply.mcu_tx_time_us)?
            .saturating_mul(1000);
        let turnaround = m3.checked_sub(m2)?;
        let ser_out = to_i64(self.line_time_ns(out_bytes));
        let ser_back = to_i64(self.line_time_ns(MessageType::HeartbeatReply.wire_len()));
        let delay = to_i64(rtt)
            .saturating_sub(to_i64(turnaround))
            .saturating_sub(ser_out)
            .saturating_sub(ser_back);
        let host_mid =
            (i128::from(t1) + i128::from(rx_ns) + i128::from(ser_out) - i128::from(ser_back)) / 2;
        let sample = Sample {
            mcu_ns: m2 / 2 + m3 / 2,
            host_ns: i64::try_from(host_mid).ok()?,
            delay_ns: delay,
        };
        self.samples[self.next_sample] = sample;
        self.next_sample = (self.next_sample + 1) % SAMPLE_CAP;
        self.n_samples = (self.n_samples + 1).min(SAMPLE_CAP);
        self.round_trips += 1;
        self.refit(sample);
        let rt = RoundTrip {
            rtt_ns: rtt,
            delay_ns: delay,
        };
        self.last = Some(rt);
        Some(rt)
    }

    /// Host time of an extended MCU time (µs since boot, as from [`resolve_us`]), ns; `None`
    /// before the first frame.
    ///
    /// [`resolve_us`]: Self::resolve_us
    pub fn host_ns_ext(&self, mcu_us: u64) -> Option<u64> {
        self.map?;
        Some(self.map_ns(mcu_us.saturating_mul(1000)))
    }

    /// Extends a wire stamp (µs) relative to the latest frame; `None` before the first frame.
    pub fn resolve_us(&self, stamp_us: u32) -> Option<u64> {
        self.clock.resolve(stamp_us)
    }

    /// The newest extended MCU time seen, µs; `None` before the first frame.
    pub fn latest_mcu_us(&self) -> Option<u64> {
        self.clock.latest_us()
    }

    /// Whether at least one heartbeat round trip has been fitted (before: one-way mapping).
    pub fn is_synced(&self) -> bool {
        self.round_trips > 0
    }

    /// Whether the drift is known to ±20 ppm (one standard deviation), i.e. the mapping settled.
    pub fn drift_fitted(&self) -> bool {
        self.slope_fitted
    }

    /// Round trips used since the last reset.
    pub fn round_trips(&self) -> u64 {
        self.round_trips
    }

    /// The latest round trip, if any.
    pub fn last_round_trip(&self) -> Option<RoundTrip> {
        self.last
    }

    /// Host minus MCU clock at the newest MCU time seen, ns (0 before the first frame).
    pub fn offset_ns(&self) -> i64 {
        match (self.map, self.clock.latest_us()) {
            (Some(map), Some(us)) => {
                let mcu_ns = us.saturating_mul(1000);
                clamp_i64(map.host_ns(mcu_ns) - i128::from(mcu_ns))
            }
            _ => 0,
        }
    }

    /// Estimated drift of the MCU clock against the host's, parts per billion (positive: the
    /// MCU clock runs fast; 0 before the drift is fitted).
    pub fn drift_ppb(&self) -> f64 {
        match self.map {
            Some(map) if self.slope_fitted && map.slope > 0.0 => (1.0 / map.slope - 1.0) * 1e9,
            _ => 0.0,
        }
    }

    fn map_ns(&self, mcu_ns: u64) -> u64 {
        self.map.map_or(0, |m| {
            u64::try_from(m.host_ns(mcu_ns).max(0)).unwrap_or(u64::MAX)
        })
    }

    /// Keeps the tightest bound (least slack against the current mapping) per bucket.
    fn note_bound(&mut self, b: Bound) {
        let slack = |x: &Bound, map: &Option<Mapping>| {
            map.map_or(i128::from(x.host_ns), |m| {
                i128::from(x.host_ns) - m.host_ns(x.mcu_ns)
            })
        };
        match self.bucket {
            Some(cur) if cur.mcu_ns / BOUND_BUCKET_NS == b.mcu_ns / BOUND_BUCKET_NS => {
                if slack(&b, &self.map) < slack(&cur, &self.map) {
                    self.bucket = Some(b);
                }
            }
            Some(cur) if b.mcu_ns < cur.mcu_ns => {} // an older bucket: the ring has it
            Some(cur) => {
                self.bounds[self.next_bound] = cur;
                self.next_bound = (self.next_bound + 1) % BOUND_CAP;
                self.n_bounds = (self.n_bounds + 1).min(BOUND_CAP);
                self.bucket = Some(b);
            }
            None => self.bucket = Some(b),
        }
    }

    fn refit(&mut self, newest: Sample) {
        // Weighted least squares with a prior on the slope (see the type's doc).
        let x0 = newest.mcu_ns;
        let y0 = newest.host_ns;
        let dx = |s: &Sample| (i128::from(s.mcu_ns) - i128::from(x0)) as f64;
        let dy = |s: &Sample| (i128::from(s.host_ns) - i128::from(y0)) as f64;
        let (mut sw, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        for s in self.windowed(&newest) {
            let w = weight(s);
            sw += w;
            sx += w * dx(s);
            sy += w * dy(s);
        }
        let (mx, my) = (sx / sw, sy / sw);
        let (mut sxx, mut sxy) = (0.0f64, 0.0f64);
        for s in self.windowed(&newest) {
            let w = weight(s);
            sxx += w * (dx(s) - mx) * (dx(s) - mx);
            sxy += w * (dx(s) - mx) * (dy(s) - my);
        }
        // Posterior of the slope: the data's precision Σw(x − x̄)² plus the prior's.
        let prior_precision = 1.0 / (DRIFT_PRIOR_SD * DRIFT_PRIOR_SD);
        let precision = sxx + prior_precision;
        let posterior = (sxy + prior_precision) / precision;
        let slope = if posterior.is_finite() && (posterior - 1.0).abs() < MAX_DRIFT {
            self.slope_fitted = precision.sqrt().recip() <= DRIFT_FITTED_SD;
            posterior
        } else {
            match self.map {
                Some(m) if self.slope_fitted => m.slope,
                _ => 1.0,
            }
        };
        let mut map = Mapping {
            mcu_ref_ns: x0,
            host_ref_ns: i128::from(y0) + (my - slope * mx).round() as i128,
            slope,
        };
        // One-way bounds: no frame may map after its arrival.
        let late = self.bounds[..self.n_bounds]
            .iter()
            .chain(self.bucket.iter())
            .map(|b| map.host_ns(b.mcu_ns) - i128::from(b.host_ns))
            .max()
            .unwrap_or(0);
        if late > 0 {
            map.lower(late);
        }
        self.map = Some(map);
    }

    fn windowed<'a>(&'a self, newest: &'a Sample) -> impl Iterator<Item = &'a Sample> + 'a {
        self.samples[..self.n_samples]
            .iter()
            .filter(move |s| in_window(s, newest))
    }
}

impl TimeBase for ClockSync {
    /// Host ns of an MCU stamp, extended relative to the latest frame; 0 before the first
    /// frame.
    fn host_ns(&self, mcu_time_us: u32) -> u64 {
        self.clock
            .resolve(mcu_time_us)
            .map_or(0, |us| self.map_ns(us.saturating_mul(1000)))
    }
}

/// Fit weight of a round trip, 1/ns²: the inverse of its worst-case error variance (δ/2)²,
/// δ floored at [`DELAY_FLOOR_NS`].
fn weight(s: &Sample) -> f64 {
    let half = s.delay_ns.max(DELAY_FLOOR_NS) as f64 / 2.0;
    1.0 / (half * half)
}

fn in_window(s: &Sample, newest: &Sample) -> bool {
    newest.host_ns.saturating_sub(s.host_ns) <= to_i64(MAX_SAMPLE_AGE_NS)
}

fn to_i64(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Deterministic PRNG for the tests (the simulator's SplitMix64).
    pub(crate) struct Rng(pub pipebot_core::SplitMix64);

    impl Rng {
        pub(crate) fn next_u64(&mut self) -> u64 {
            self.0.next_u64()
        }

        /// Uniform in [lo, hi).
        pub(crate) fn range(&mut self, lo: u64, hi: u64) -> u64 {
            lo + self.next_u64() % (hi - lo)
        }

        pub(crate) fn chance(&mut self, p: f64) -> bool {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 <= p
        }
    }

    /// A synthetic MCU clock: `micros()` of a crystal off by `drift_ppm`, starting at
    /// `start_us` when the host clock reads `host0_ns`, with 4 µs resolution.
    #[derive(Clone, Copy)]
    pub(crate) struct McuModel {
        pub(crate) host0_ns: u64,
        pub(crate) start_us: u64,
        pub(crate) drift_ppm: f64,
    }

    impl McuModel {
        /// Exact MCU µs (unwrapped, unquantised) at host time `t_ns`.
        pub(crate) fn mcu_us_f(&self, t_ns: u64) -> f64 {
            self.start_us as f64
                + (t_ns as f64 - self.host0_ns as f64) / 1000.0 * (1.0 + self.drift_ppm * 1e-6)
        }

        /// The wire stamp (`micros()`, 4 µs steps, wrapping) at host time `t_ns`.
        pub(crate) fn stamp(&self, t_ns: u64) -> u32 {
            let us = self.mcu_us_f(t_ns).floor() as u64;
            (us & !3) as u32
        }

        /// Host time at which the MCU clock read `mcu_us` (unwrapped), ns.
        pub(crate) fn host_of(&self, mcu_us: u64) -> f64 {
            self.host0_ns as f64
                + (mcu_us as f64 - self.start_us as f64) * 1000.0 / (1.0 + self.drift_ppm * 1e-6)
        }
    }

    enum Ev {
        /// A stream frame stamped at host time `stamp_ns`, read at the event time.
        Frame { stamp_ns: u64 },
        /// A heartbeat reply.
        Reply {
            t1_ns: u64,
            rx_mcu_ns: u64,
            tx_mcu_ns: u64,
        },
    }

    struct Outcome {
        /// Largest |error| of the frames' host times after settling, ns.
        max_err_ns: f64,
        /// RMS error after settling, ns.
        rms_err_ns: f64,
        /// Largest |error| before the first round trip (one-way mapping), ns.
        max_err_oneway_ns: f64,
        drift_ppb: f64,
        frames_checked: usize,
    }

    /// Runs `secs` of a 200 Hz stream and `hb_hz` heartbeats over a line with one-way delays
    /// uniform in 50–500 µs plus `outlier_p` 20 ms outliers; checks every frame's mapped time
    /// after `settle_s`.
    fn simulate(mcu: McuModel, seed: u64, secs: u64, settle_s: u64, outlier_p: f64) -> Outcome {
        const BAUD: u32 = 1_000_000;
        let mut rng = Rng(pipebot_core::SplitMix64::new(seed));
        let mut cs = ClockSync::new(BAUD);
        let byte_ns = 10_000u64;
        let delay = |rng: &mut Rng| {
            if rng.chance(outlier_p) {
                20_000_000
            } else {
                rng.range(50_000, 500_000)
            }
        };
        // Events sorted by the host time the host reads them.
        let mut evs: Vec<(u64, Ev)> = Vec::new();
        let t0 = mcu.host0_ns;
        let end = t0 + secs * 1_000_000_000;
        let mut t = t0 + 3_000_000;
        while t < end {
            let arrive = t + 35 * byte_ns + delay(&mut rng);
            evs.push((arrive, Ev::Frame { stamp_ns: t }));
            t += 5_000_000;
        }
        let mut t1 = t0 + 100_000_000;
        while t1 < end {
            let rx_mcu = t1 + 27 * byte_ns + delay(&mut rng);
            let tx_mcu = rx_mcu + rng.range(20_000, 400_000);
            let t4 = tx_mcu + 35 * byte_ns + delay(&mut rng);
            evs.push((
                t4,
                Ev::Reply {
                    t1_ns: t1,
                    rx_mcu_ns: rx_mcu,
                    tx_mcu_ns: tx_mcu,
                },
            ));
            t1 += 1_000_000_000 / 5;
        }
        evs.sort_by_key(|e| e.0);
        let settle = t0 + settle_s * 1_000_000_000;
        let (mut max_err, mut sum_sq, mut n, mut max_oneway) = (0.0f64, 0.0f64, 0usize, 0.0f64);
        let mut hb_id = 0;
        for (rx, ev) in evs {
            match ev {
                Ev::Frame { stamp_ns } => {
                    let stamp = mcu.stamp(stamp_ns);
                    let got = cs.on_frame(stamp, rx);
                    // Truth: the host time at which the MCU clock showed this (quantised) stamp.
                    let ext = cs.resolve_us(stamp).unwrap();
                    let truth = mcu.host_of(ext + (mcu.start_us & !0xFFFF_FFFF));
                    let err = got as f64 - truth;
                    assert_eq!(got, cs.host_ns(stamp));
                    if !cs.is_synced() {
                        max_oneway = max_oneway.max(err.abs());
                    }
                    if rx >= settle {
                        max_err = max_err.max(err.abs());
                        sum_sq += err * err;
                        n += 1;
                    }
                }
                Ev::Reply {
                    t1_ns,
                    rx_mcu_ns,
                    tx_mcu_ns,
                } => {
                    let reply = HeartbeatReply {
                        id: hb_id,
                        host_time_us: t1_ns / 1000,
                        mcu_rx_time_us: mcu.stamp(rx_mcu_ns),
                        mcu_tx_time_us: mcu.stamp(tx_mcu_ns),
                    };
                    hb_id += 1;
                    cs.on_frame(reply.mcu_tx_time_us, rx);
                    cs.on_heartbeat_reply(&reply, rx, 27);
                }
            }
        }
        Outcome {
            max_err_ns: max_err,
            rms_err_ns: (sum_sq / n as f64).sqrt(),
            max_err_oneway_ns: max_oneway,
            drift_ppb: cs.drift_ppb(),
            frames_checked: n,
        }
    }

    fn model(start_us: u64, drift_ppm: f64) -> McuModel {
        McuModel {
            host0_ns: 5_000_000_000_000,
            start_us,
            drift_ppm,
        }
    }

    #[test]
    fn settles_under_a_fifth_of_a_millisecond_with_200ppm_and_outliers() {
        // MCU booted 7 s before the host's reference; the offset is ~5000 s.
        let out = simulate(model(7_000_000, 200.0), 1, 60, 5, 0.05);
        eprintln!(
            "200 ppm: max {:.1} µs, rms {:.1} µs, one-way max {:.1} µs, drift {:.0} ppb, {} frames",
            out.max_err_ns / 1e3,
            out.rms_err_ns / 1e3,
            out.max_err_oneway_ns / 1e3,
            out.drift_ppb,
            out.frames_checked
        );
        assert!(out.frames_checked > 10_000);
        assert!(
            out.max_err_ns < 200_000.0,
            "max error {} ns",
            out.max_err_ns
        );
        assert!(out.rms_err_ns < 60_000.0, "rms error {} ns", out.rms_err_ns);
        assert!(out.max_err_oneway_ns < 1_000_000.0);
        assert!(
            (out.drift_ppb - 200_000.0).abs() < 10_000.0,
            "drift {} ppb",
            out.drift_ppb
        );
    }

    /// Largest errors of `seeds` random runs (drift ±500 ppm, any start), µs, sorted.
    fn sweep(seeds: usize, outlier_p: f64, settle_s: u64) -> Vec<f64> {
        let mut rng = Rng(pipebot_core::SplitMix64::new(42));
        let mut errs: Vec<f64> = (0..seeds)
            .map(|_| {
                let drift = rng.range(0, 1000) as f64 - 500.0;
                let start = rng.range(0, 1 << 32);
                let seed = rng.next_u64();
                simulate(model(start, drift), seed, 30, settle_s, outlier_p).max_err_ns / 1e3
            })
            .collect();
        errs.sort_by(f64::total_cmp);
        errs
    }

    #[test]
    fn three_quarters_of_the_round_trips_20ms_late_do_not_pull_the_fit() {
        // Half the legs 20 ms late: only a quarter of the round trips are clean. (The previous
        // estimator, least squares over the fastest quarter, was off by more than 1.9 ms in half
        // of 2000 such runs.)
        let errs = sweep(40, 0.5, 10);
        let worst = errs[errs.len() - 1];
        assert!(worst < 500.0, "worst {worst:.0} µs of {errs:?}");
    }

    /// The distribution behind the bounds in the property test and the doc comment:
    /// `cargo test --release -p pipebot-link --lib clock_sync::tests::error_distribution -- --ignored --nocapture`.
    #[test]
    #[ignore = "a measurement: 4000 runs, a minute in a debug build"]
    fn error_distribution() {
        for (p, settle) in [(0.05, 5), (0.3, 5), (0.5, 5), (0.5, 10)] {
            let errs = sweep(2000, p, settle);
            let q = |f: f64| errs[((errs.len() - 1) as f64 * f) as usize];
            eprintln!(
                "outliers {:.0} %, settle {settle} s: worst error per run p50 {:.0} p90 {:.0} p99 {:.0} p99.9 {:.0} max {:.0} µs",
                p * 100.0,
                q(0.5),
                q(0.9),
                q(0.99),
                q(0.999),
                errs[errs.len() - 1]
            );
        }
    }

    #[test]
    fn the_seed_that_failed_ci_in_session_6() {
        // The fastest-quarter fit took its slope from 7 round trips and extrapolated 117 ppm
        // off for 2 s: 434 µs.
        let out = simulate(model(0, 0.0), 16_868_948_948_354_089_773, 30, 5, 0.05);
        assert!(
            out.max_err_ns < 150_000.0,
            "max error {} ns",
            out.max_err_ns
        );
    }

    #[test]
    fn survives_the_u32_wrap() {
        // Starts 20 s before micros() wraps; runs 60 s.
        let out = simulate(model((1 << 32) - 20_000_000, -150.0), 2, 60, 5, 0.05);
        assert!(
            out.max_err_ns < 200_000.0,
            "max error {} ns",
            out.max_err_ns
        );
        assert!((out.drift_ppb + 150_000.0).abs() < 10_000.0);
    }

    #[test]
    fn one_way_mapping_before_first_round_trip() {
        let mcu = model(1_000_000, 300.0);
        let mut cs = ClockSync::new(1_000_000);
        assert_eq!(cs.host_ns(123), 0);
        assert_eq!(cs.host_ns_ext(0), None);
        let t = mcu.host0_ns + 10_000_000;
        let rx = t + 350_000 + 200_000;
        let got = cs.on_frame(mcu.stamp(t), rx);
        // Mapped to its arrival: line time and delay late, never after arrival.
        assert_eq!(got, rx);
        // A faster frame tightens it.
        let t2 = t + 5_000_000;
        let got2 = cs.on_frame(mcu.stamp(t2), t2 + 350_000 + 60_000);
        assert!(
            (got2 as f64 - t2 as f64 - 410_000.0).abs() < 10_000.0,
            "{got2} vs {t2}"
        );
        // And maps the first one earlier too (same offset, slope 1).
        assert!(cs.host_ns(mcu.stamp(t)) < got - 100_000);
        assert!(!cs.is_synced());
    }

    #[test]
    fn reset_forgets_the_old_clock() {
        let mcu = model(50_000_000, 200.0);
        let mut cs = ClockSync::new(1_000_000);
        let t = mcu.host0_ns + 1_000_000;
        cs.on_frame(mcu.stamp(t), t + 500_000);
        cs.reset();
        assert_eq!(cs.host_ns(mcu.stamp(t)), 0);
        assert_eq!(cs.offset_ns(), 0);
        // After reset the new (restarted) clock maps from scratch, not via the old extension.
        let fresh = model(1_000, 200.0);
        let t2 = t + 1_000_000_000;
        let fresh = McuModel {
            host0_ns: t2,
            ..fresh
        };
        let got = cs.on_frame(fresh.stamp(t2), t2 + 400_000);
        assert_eq!(cs.latest_mcu_us(), Some(u64::from(fresh.stamp(t2))));
        assert_eq!(got, t2 + 400_000);
        assert!(!cs.is_synced() && !cs.drift_fitted());
    }

    #[test]
    fn stale_and_inconsistent_replies_are_ignored() {
        let mut cs = ClockSync::new(1_000_000);
        let reply = HeartbeatReply {
            id: 1,
            host_time_us: 1_000,
            mcu_rx_time_us: 100,
            mcu_tx_time_us: 200,
        };
        // No frame yet: cannot resolve.
        assert_eq!(cs.on_heartbeat_reply(&reply, 2_000_000, 27), None);
        cs.on_frame(200, 2_000_000);
        // 5 s old: stale.
        assert_eq!(cs.on_heartbeat_reply(&reply, 5_001_000_000, 27), None);
        // From the future.
        assert_eq!(cs.on_heartbeat_reply(&reply, 500_000, 27), None);
        // rx after tx.
        let bad = HeartbeatReply {
            mcu_rx_time_us: 300,
            ..reply
        };
        assert_eq!(cs.on_heartbeat_reply(&bad, 2_000_000, 27), None);
        let rt = cs.on_heartbeat_reply(&reply, 2_000_000, 27).unwrap();
        assert_eq!(rt.rtt_ns, 1_000_000);
        assert_eq!(rt.delay_ns, 1_000_000 - 100_000 - 270_000 - 350_000);
        assert!(cs.is_synced());
    }

    /// Largest forward step one stamp can make (the extension takes the nearest value mod
    /// 2³², so a stamp half the wrap ahead is read as ahead), µs.
    const MAX_FORWARD_US: u32 = (1 << 31) - 1;

    #[test]
    fn an_mcu_pushing_its_stamps_forward_saturates_at_the_u64_limit() {
        // The MCU's stamps are outside values: firmware gone wrong (or a forged link) jumps
        // them half a wrap (35 min) ahead on every frame until its extended clock, in ns,
        // passes u64::MAX (1.8e19 ns: 8.6 million frames). The host's clock barely moves.
        // Before: the mapping's i64 sum overflowed (a panic in debug, a wrap to a time in the
        // past in release).
        let mut cs = ClockSync::new(1_000_000);
        let mut stamp = 0u32;
        let mut rx = 1_000_000_000u64;
        let mut last_host = 0u64;
        let frames = (u64::MAX / 1000 / u64::from(MAX_FORWARD_US)) + 10;
        for k in 0..frames {
            stamp = stamp.wrapping_add(MAX_FORWARD_US);
            rx += 1_000;
            let host = cs.on_frame(stamp, rx);
            // One-way bound: never mapped after its arrival; time never runs back.
            assert!(host <= rx, "frame {k}: {host} after its arrival {rx}");
            assert!(host >= last_host, "frame {k}: {host} before {last_host}");
            last_host = host;
            // Heartbeats keep coming: each refit maps the ring's older bounds, ever further
            // behind the newest stamp.
            if k % 50_000 == 0 {
                let reply = HeartbeatReply {
                    id: k as u32,
                    host_time_us: (rx - 800_000) / 1000,
                    mcu_rx_time_us: stamp,
                    mcu_tx_time_us: stamp,
                };
                let _ = cs.on_heartbeat_reply(&reply, rx, 27);
            }
        }
        assert_eq!(
            cs.latest_mcu_us().map(|us| us.saturating_mul(1000)),
            Some(u64::MAX)
        );
        // Every derived figure stays defined at the limit.
        let _ = cs.offset_ns();
        assert!(cs.drift_ppb().is_finite());
        assert!(cs.host_ns(stamp) <= rx);
        // A heartbeat reply stamped at the limit goes through the fit without overflow.
        let t1_us = (rx + 1_000) / 1000;
        let reply = HeartbeatReply {
            id: 1,
            host_time_us: t1_us,
            mcu_rx_time_us: stamp,
            mcu_tx_time_us: stamp,
        };
        cs.on_frame(stamp, t1_us * 1000 + 500_000);
        let _ = cs.on_heartbeat_reply(&reply, t1_us * 1000 + 500_000, 27);
        assert!(cs.host_ns(stamp) <= t1_us * 1000 + 500_000);
    }

    #[test]
    fn host_times_at_the_i64_limit_do_not_overflow_the_mapping() {
        // Host stamps are u64 ns, the mapping i64: a host time beyond i64::MAX saturates, and
        // an MCU clock pushed forward from there must not take the sum past the limit.
        let mut cs = ClockSync::new(1_000_000);
        let mut rx = i64::MAX as u64 - 3_000_000_000_000;
        let mut stamp = 5u32;
        let mut last_host = 0u64;
        for k in 0..20 {
            stamp = stamp.wrapping_add(MAX_FORWARD_US);
            rx = rx.saturating_add(1_000_000_000_000);
            let host = cs.on_frame(stamp, rx);
            assert!(host <= rx, "frame {k}: {host} after its arrival {rx}");
            assert!(host >= last_host, "frame {k}: {host} before {last_host}");
            last_host = host;
            let _ = cs.offset_ns();
        }
        // And back down: an MCU stamp far behind the mapping's reference (a stamp from
        // before a wrap the host never saw) maps to a finite, earlier time.
        let before = cs.host_ns(stamp.wrapping_sub(MAX_FORWARD_US));
        assert!(before <= last_host);
        let reply = HeartbeatReply {
            id: 2,
            host_time_us: rx / 1000,
            mcu_rx_time_us: stamp,
            mcu_tx_time_us: stamp,
        };
        let _ = cs.on_heartbeat_reply(&reply, rx / 1000 * 1000 + 400_000, 27);
        let _ = cs.offset_ns();
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        #[test]
        fn any_drift_within_500ppm_settles(
            drift in -500.0f64..500.0,
            start in 0u64..(1u64 << 32),
            seed in 0u64..u64::MAX,
        ) {
            let out = simulate(model(start, drift), seed, 30, 5, 0.05);
            // One-way delays are uniform in 50–500 µs, so one exchange leaves the offset
            // uncertain by up to (500 − 50)/2 = 225 µs; the weighted fit's worst of 2000 runs
            // is 167 µs (`error_distribution`). What the robot needs: stamps good to well
            // under one control period (5 ms).
            proptest::prop_assert!(out.max_err_ns < 300_000.0, "max error {} ns", out.max_err_ns);
            proptest::prop_assert!((out.drift_ppb - drift * 1000.0).abs() < 20_000.0,
                "drift {} ppb, truth {} ppm", out.drift_ppb, drift);
        }
    }
}
