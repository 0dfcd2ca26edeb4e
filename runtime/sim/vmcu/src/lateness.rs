//! Schedule accuracy of the real-time core thread: a fixed-size, allocation-free histogram of
//! how late the thread woke for its due events.

use std::time::Duration;

/// Buckets per decade of lateness.
const PER_DECADE: usize = 20;
/// Decades covered by the log-spaced buckets (1 µs … 100 ms).
const DECADES: usize = 5;
/// Bucket count: one for ≤ 1 µs, the log-spaced ones, one overflow bucket above 100 ms.
const BUCKETS: usize = PER_DECADE * DECADES + 2;

/// Percentiles of the core thread's wake-up lateness (host time from the instant an event was
/// due to the instant the thread ran it), µs. Percentiles are the upper edge of the histogram
/// bucket holding them (buckets are 12 % wide, 1 µs … 100 ms), capped at the maximum seen.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LatenessStats {
    /// Wake-ups recorded.
    pub count: u64,
    /// Median lateness, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest lateness seen, µs.
    pub max_us: f64,
}

/// Log-spaced histogram of lateness: bucket 0 holds ≤ 1 µs, bucket `i` in 1…100 holds
/// (10^((i−1)/20), 10^(i/20)] µs, the last bucket everything above 100 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LatenessHistogram {
    counts: [u64; BUCKETS],
    count: u64,
    max_ns: u64,
}

impl Default for LatenessHistogram {
    fn default() -> Self {
        Self {
            counts: [0; BUCKETS],
            count: 0,
            max_ns: 0,
        }
    }
}

/// Upper edge of bucket `i`, µs (the overflow bucket has none).
fn upper_edge_us(i: usize) -> f64 {
    10f64.powf(i as f64 / PER_DECADE as f64)
}

fn bucket_of(us: f64) -> usize {
    if us <= 1.0 {
        return 0;
    }
    let i = (us.log10() * PER_DECADE as f64).ceil() as usize;
    // Guard the rounding of log10 at the edges: the bucket's upper edge must hold `us`.
    let i = if i > 0 && upper_edge_us(i - 1) >= us {
        i - 1
    } else {
        i
    };
    let i = if upper_edge_us(i) < us { i + 1 } else { i };
    i.min(BUCKETS - 1)
}

impl LatenessHistogram {
    /// Records one wake-up `late` after its due instant.
    pub(crate) fn record(&mut self, late: Duration) {
        let ns = u64::try_from(late.as_nanos()).unwrap_or(u64::MAX);
        self.counts[bucket_of(ns as f64 / 1000.0)] += 1;
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// The smallest bucket edge with at least `q` of the recorded wake-ups at or below it, µs
    /// (capped at the maximum seen; 0 when empty).
    pub(crate) fn percentile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let max_us = self.max_ns as f64 / 1000.0;
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                if i == BUCKETS - 1 {
                    return max_us;
                }
                return upper_edge_us(i).min(max_us);
            }
        }
        max_us
    }

    /// The summary.
    pub(crate) fn stats(&self) -> LatenessStats {
        LatenessStats {
            count: self.count,
            p50_us: self.percentile_us(0.5),
            p99_us: self.percentile_us(0.99),
            p999_us: self.percentile_us(0.999),
            max_us: self.max_ns as f64 / 1000.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn us(x: f64) -> Duration {
        Duration::from_nanos((x * 1000.0) as u64)
    }

    #[test]
    fn buckets_hold_their_values() {
        for x in [
            0.0, 0.5, 1.0, 1.01, 1.2, 9.99, 10.0, 10.01, 500.0, 99_999.0, 100_000.0,
        ] {
            let b = bucket_of(x);
            if b > 0 {
                assert!(upper_edge_us(b - 1) < x, "{x} in bucket {b}");
            }
            if b < BUCKETS - 1 {
                assert!(x <= upper_edge_us(b) * (1.0 + 1e-12), "{x} in bucket {b}");
            }
        }
        assert_eq!(bucket_of(1.0), 0);
        assert_eq!(bucket_of(10.0), PER_DECADE);
        assert_eq!(bucket_of(100_000.0), PER_DECADE * DECADES);
        assert_eq!(bucket_of(100_001.0), BUCKETS - 1);
    }

    #[test]
    fn percentiles_are_upper_bucket_edges() {
        let mut h = LatenessHistogram::default();
        assert_eq!(h.stats(), LatenessStats::default());
        // 990 wake-ups at 10 µs, 9 at 500 µs, 1 at 5 ms.
        for _ in 0..990 {
            h.record(us(10.0));
        }
        for _ in 0..9 {
            h.record(us(500.0));
        }
        h.record(us(5000.0));
        let s = h.stats();
        assert_eq!(s.count, 1000);
        // 10 µs is exactly an edge.
        assert!((s.p50_us - 10.0).abs() < 1e-9, "{s:?}");
        // The 990th of 1000 is still at 10 µs.
        assert!((s.p99_us - 10.0).abs() < 1e-9, "{s:?}");
        // The 999th is in the bucket holding 500 µs: (446.7, 501.2].
        assert!(s.p999_us >= 500.0 && s.p999_us < 500.0 * 1.13, "{s:?}");
        assert!((s.max_us - 5000.0).abs() < 1e-9, "{s:?}");
        assert!((h.percentile_us(1.0) - 5000.0).abs() < 1e-9);
        // Beyond the range: the overflow bucket reports the maximum.
        h.record(Duration::from_secs(1));
        assert!((h.percentile_us(1.0) - 1e6).abs() < 1e-6);
        // A single sample caps every percentile at itself.
        let mut one = LatenessHistogram::default();
        one.record(us(3.0));
        assert!((one.percentile_us(0.5) - 3.0).abs() < 1e-9);
    }
}
