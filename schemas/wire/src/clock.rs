//! Extension of the MCU's 32-bit µs time stamps to 64 bits.

/// Extends the MCU's wrapping 32-bit µs time stamps (they wrap every 2³² µs ≈ 71.6 min) to a
/// 64-bit µs count since the MCU's boot.
///
/// Each stamp is placed at the 64-bit value nearest to the latest one seen, so the extension
/// survives the wrap and tolerates stamps that are slightly older than the latest (frames are
/// not sent in time-stamp order: a burst read before a status may be sent after it). It requires
/// that consecutive stamps fed to [`extend`](Self::extend) are less than 2³¹ µs ≈ 35.8 min
/// apart; after a longer link outage, or when the MCU reset (a new boot counter in its
/// `Hello`), call [`reset`](Self::reset).
///
/// If the first stamp seen is not the first after boot (the host attached late), the extended
/// values are offset by a multiple of 2³² µs from the true time since boot; they are still
/// monotonic and exact in their differences, which is all clock sync needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct McuClock {
    latest: Option<u64>,
}

impl McuClock {
    /// A clock that has seen no stamp yet.
    pub const fn new() -> Self {
        Self { latest: None }
    }

    /// Extends a header time stamp and advances the clock to it if it is the newest yet.
    pub fn extend(&mut self, stamp_us: u32) -> u64 {
        let t = match self.latest {
            None => u64::from(stamp_us),
            Some(latest) => nearest(latest, stamp_us),
        };
        if self.latest.is_none_or(|latest| t > latest) {
            self.latest = Some(t);
        }
        t
    }

    /// Extends a stamp without advancing the clock: for time stamps inside payloads (sonar
    /// trigger, encoder edges, heartbeat receive time), after the frame's header stamp has been
    /// [`extend`](Self::extend)ed. `None` before the first stamp.
    pub fn resolve(&self, stamp_us: u32) -> Option<u64> {
        self.latest.map(|latest| nearest(latest, stamp_us))
    }

    /// The newest extended stamp, `None` before the first.
    pub fn latest_us(&self) -> Option<u64> {
        self.latest
    }

    /// Forgets all stamps (MCU reset: its clock restarted at 0).
    pub fn reset(&mut self) {
        self.latest = None;
    }
}

/// The 64-bit value congruent to `stamp` mod 2³² nearest to `latest` (never below 0).
fn nearest(latest: u64, stamp: u32) -> u64 {
    // Truncation intended: the low 32 bits of `latest` are its wire form.
    let delta = stamp.wrapping_sub(latest as u32) as i32;
    latest.saturating_add_signed(i64::from(delta))
}

#[cfg(test)]
mod tests {
    use super::*;

    const WRAP: u64 = 1 << 32;

    #[test]
    fn counts_across_the_wrap() {
        let mut c = McuClock::new();
        assert_eq!(c.resolve(5), None);
        assert_eq!(c.extend(u32::MAX - 1000), u64::from(u32::MAX - 1000));
        assert_eq!(c.extend(u32::MAX), u64::from(u32::MAX));
        assert_eq!(c.extend(0), WRAP);
        assert_eq!(c.extend(500), WRAP + 500);
        // A slightly older stamp from before the wrap stays before it.
        assert_eq!(c.extend(u32::MAX - 10), WRAP - 11);
        assert_eq!(c.latest_us(), Some(WRAP + 500));
        assert_eq!(c.resolve(u32::MAX - 20), Some(WRAP - 21));
        assert_eq!(c.resolve(1000), Some(WRAP + 1000));
    }

    #[test]
    fn many_wraps_in_steps() {
        let mut c = McuClock::new();
        let step = 1_000_000_007u64; // ~16.7 min, prime so the low bits vary
        let mut t = 12_345u64;
        for _ in 0..100 {
            assert_eq!(c.extend(t as u32), t);
            t += step;
        }
        assert!(t > 20 * WRAP);
    }

    #[test]
    fn reset_restarts() {
        let mut c = McuClock::new();
        c.extend(3_000_000_000);
        c.extend(100); // wraps
        assert_eq!(c.latest_us(), Some(WRAP + 100));
        c.reset();
        assert_eq!(c.extend(100), 100);
    }

    #[test]
    fn never_negative() {
        let mut c = McuClock::new();
        c.extend(10);
        assert_eq!(c.extend(u32::MAX), 0);
        assert_eq!(c.latest_us(), Some(10));
    }
}
