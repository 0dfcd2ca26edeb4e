//! How long a condition has held, judged on the samples' own time stamps.

/// Onset tracking of one condition: the stamp at which it began to hold without a break.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Persist {
    since_ns: Option<u64>,
}

impl Persist {
    /// Feeds the condition's value at stamp `t_ns`; returns how long it has held, s (0 when
    /// it does not hold).
    pub fn update(&mut self, holds: bool, t_ns: u64) -> f64 {
        if !holds {
            self.since_ns = None;
            return 0.0;
        }
        let since = *self.since_ns.get_or_insert(t_ns);
        secs(t_ns.saturating_sub(since))
    }

    /// How long it has held at `t_ns`, s, without feeding a new value.
    pub fn held_s(&self, t_ns: u64) -> f64 {
        self.since_ns
            .map_or(0.0, |since| secs(t_ns.saturating_sub(since)))
    }

    /// The stamp at which it began to hold, ns.
    pub fn since_ns(&self) -> Option<u64> {
        self.since_ns
    }

    /// Forgets the onset (a recovery step starts afresh).
    pub fn reset(&mut self) {
        self.since_ns = None;
    }
}

/// Nanoseconds to seconds.
pub fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// Seconds to nanoseconds (negative and NaN: 0).
pub fn nanos(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9) as u64
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holds_from_its_onset_and_resets_on_a_break() {
        let mut p = Persist::default();
        assert_eq!(p.update(true, 1_000_000_000), 0.0);
        assert!((p.update(true, 1_500_000_000) - 0.5).abs() < 1e-12);
        assert_eq!(p.update(false, 1_600_000_000), 0.0);
        assert_eq!(p.update(true, 2_000_000_000), 0.0);
        assert!((p.held_s(2_250_000_000) - 0.25).abs() < 1e-12);
        p.reset();
        assert_eq!(p.held_s(3_000_000_000), 0.0);
    }
}
