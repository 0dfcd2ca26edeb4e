//! Forward rangefinder drivers of pipebot, publishing `pipebot/range`.
//!
//! Every rangefinder sits behind one trait, [`RangeSensor`], so that the waterproof or
//! underwater sonar that comes later (JSN-SR04T, Blue Robotics Ping) publishes on the same topic
//! with the same semantics. The first implementation is [`Hcsr04`], the HC-SR04 ultrasonic
//! module triggered and timed by the MCU (PROTOCOL.md §8.5).
//!
//! Like every pipebot device driver this is a sans-IO state machine run on the serial link's
//! real-time thread: it never allocates, locks or logs on the per-measurement path (it counts
//! instead, [`RangeStats`]); it logs only on state changes.
//!
//! # Conversion
//! The echo pulse width `t` is the sound's round trip, so the distance is `c·t/2` with the
//! speed of sound `c` of the configured medium ([`SonarConfig::sound_speed_m_s`]). A
//! measurement is only ever published with a distance when it is an echo inside
//! `[min_range_m, max_range_m]`; an echo outside it (`OutOfRange`), no echo (`NoEcho`) and a
//! stuck echo line (`Invalid`) publish `range_m = NaN`, never a made-up distance.
//!
//! # Time stamp
//! The sound reflects off the wall half-way through its flight, so a measurement's
//! `header.stamp_ns` is the trigger's rising edge (mapped to host time through the link's
//! [`TimeBase`]) plus half the echo width. Without an echo it is the trigger time.
#![forbid(unsafe_code)]

use pipebot_config::{Medium, SonarConfig};
use pipebot_msgs::{RangeSample, RangeSensorCode, RangeStatus, RangeStatusCode};
use pipebot_wire::{
    MessageType, Nack, NackCode, Outbox, SONAR_MIN_PERIOD_MS, SonarConfigure, SonarEcho,
    SonarStatus, TimeBase,
};

/// The sensor model enumeration of the bus schema, re-exported under a name that does not
/// clash with the [`RangeSensor`] trait.
pub use pipebot_msgs::RangeSensor as RangeSensorModel;

/// Full opening angle of the HC-SR04's beam, rad (15°).
pub const HCSR04_FIELD_OF_VIEW_RAD: f32 = 0.261_799_4;

/// Longest echo timeout the MCU accepts in `SonarConfigure`, µs (PROTOCOL.md §6.16).
pub const MAX_ECHO_TIMEOUT_US: u32 = 60_000;

/// A missing echo stream is noticed after this many measurement periods (no `SonarEcho` at
/// all, not even "no echo"), and `SonarConfigure` is sent again.
pub const WATCHDOG_PERIODS: u64 = 3;

/// Delay before re-sending a `SonarConfigure` the MCU rejected as corrupt or busy, ns (10 ms).
const NACK_RETRY_DELAY_NS: u64 = 10_000_000;

/// A forward rangefinder driven through the MCU: one per `pipebot/range` publisher.
///
/// The link calls the `on_*` methods with the frames addressed to the sensor and [`poll`]
/// (`RangeSensor::poll`) on every turn of its loop; messages to the MCU go into the
/// [`Outbox`].
///
/// [`poll`]: RangeSensor::poll
pub trait RangeSensor {
    /// Which sensor model this driver talks to (published in `RangeSample::sensor`).
    fn kind(&self) -> RangeSensorModel;

    /// The link completed a handshake (also after an MCU reset): configure the sensor.
    /// `now_ns` is host CLOCK_MONOTONIC, ns.
    fn on_link_up(&mut self, now_ns: u64, out: &mut Outbox);

    /// The link went down: stop all timers until the next [`on_link_up`](Self::on_link_up).
    fn on_link_down(&mut self);

    /// Timers (watchdog, retries); call on every turn of the link's loop. `now_ns`: host ns.
    fn poll(&mut self, now_ns: u64, out: &mut Outbox);

    /// The MCU rejected one of this driver's messages.
    fn on_nack(&mut self, nack: &Nack, now_ns: u64, out: &mut Outbox);

    /// One measurement from the MCU, converted to a bus sample (`seq` and `source` are left 0
    /// for the bus publisher).
    fn on_echo(&mut self, echo: &SonarEcho, time: &dyn TimeBase) -> RangeSample;
}

/// Where the HC-SR04 driver is in its life cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RangeState {
    /// No link to the MCU.
    LinkDown,
    /// `SonarConfigure` sent, no measurement received yet.
    Configuring,
    /// Measurements arrive.
    Measuring,
    /// The MCU refused the configuration as a bad argument (a configuration error; the driver
    /// stays here until the next link up).
    Rejected {
        /// Payload offset of the field the MCU refused (the Nack's `detail`).
        field_offset: u8,
    },
}

/// Counters of the HC-SR04 driver, since creation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RangeStats {
    /// Measurements published as `Valid`.
    pub valid: u64,
    /// Measurements without an echo (`NoEcho`).
    pub no_echo: u64,
    /// Echoes outside `[min_range_m, max_range_m]` (`OutOfRange`).
    pub out_of_range: u64,
    /// Measurements the MCU could not make because the echo line was stuck high (`Invalid`).
    pub stuck: u64,
    /// `SonarConfigure` messages sent (link ups, watchdog and nack retries included).
    pub configures_sent: u64,
    /// `SonarConfigure` re-sent because no `SonarEcho` arrived for 3 periods.
    pub watchdog_resends: u64,
    /// Nacks of this driver's messages.
    pub nacks: u64,
    /// Echoes received while the link was down (ignored for the watchdog, still converted).
    pub echoes_while_down: u64,
}

/// The HC-SR04 ultrasonic rangefinder, triggered and timed by the MCU.
#[derive(Debug, Clone)]
pub struct Hcsr04 {
    configure: SonarConfigure,
    sound_speed_m_s: f64,
    min_range_m: f64,
    max_range_m: f64,
    period_ns: u64,
    state: RangeState,
    /// Host ns after which a missing echo stream triggers a re-configure.
    watchdog_deadline_ns: Option<u64>,
    /// An echo arrived since the last `poll`; `poll` restarts the watchdog from its `now_ns`.
    echo_seen: bool,
    /// A rejected `SonarConfigure` is re-sent at this host time.
    retry_at_ns: Option<u64>,
    stats: RangeStats,
}

impl Hcsr04 {
    /// A driver for the configured HC-SR04. The period is raised to the sensor's 60 ms minimum
    /// and the echo timeout clamped to 1 µs … 60 ms if the configuration asks for less or more
    /// (the configuration's own validation refuses such values already).
    pub fn new(config: &SonarConfig) -> Self {
        let period_ms = config
            .period_ms
            .clamp(u32::from(SONAR_MIN_PERIOD_MS), u32::from(u16::MAX));
        let period_ms = u16::try_from(period_ms).unwrap_or(u16::MAX);
        let echo_timeout_us = config.echo_timeout_us.clamp(1, MAX_ECHO_TIMEOUT_US);
        if config.medium == Medium::Water {
            tracing::warn!(
                "sonar: the HC-SR04 does not work under water; configured medium is water \
                 (c = {:.1} m/s): expect no echoes",
                config.sound_speed_m_s()
            );
        }
        Self {
            configure: SonarConfigure {
                enabled: true,
                period_ms,
                echo_timeout_us,
            },
            sound_speed_m_s: config.sound_speed_m_s(),
            min_range_m: config.min_range_m,
            max_range_m: config.max_range_m,
            period_ns: u64::from(period_ms) * 1_000_000,
            state: RangeState::LinkDown,
            watchdog_deadline_ns: None,
            echo_seen: false,
            retry_at_ns: None,
            stats: RangeStats::default(),
        }
    }

    /// The driver's state.
    pub fn state(&self) -> RangeState {
        self.state
    }

    /// The counters.
    pub fn stats(&self) -> &RangeStats {
        &self.stats
    }

    /// The `SonarConfigure` this driver sends on link up.
    pub fn configure_message(&self) -> SonarConfigure {
        self.configure
    }

    /// Speed of sound used for the conversion, m/s.
    pub fn sound_speed_m_s(&self) -> f64 {
        self.sound_speed_m_s
    }

    /// Distance for an echo pulse width, m: `c · t / 2`.
    pub fn range_for_echo_us(&self, echo_width_us: u32) -> f64 {
        self.sound_speed_m_s * f64::from(echo_width_us) * 1e-6 / 2.0
    }

    fn send_configure(&mut self, now_ns: u64, out: &mut Outbox) {
        if out.push(self.configure) {
            self.stats.configures_sent += 1;
            self.watchdog_deadline_ns = Some(now_ns + WATCHDOG_PERIODS * self.period_ns);
            self.retry_at_ns = None;
        } else {
            // Outbox full: try again on the next poll.
            self.retry_at_ns = Some(now_ns);
        }
    }
}

impl RangeSensor for Hcsr04 {
    fn kind(&self) -> RangeSensorModel {
        RangeSensorModel::Hcsr04
    }

    fn on_link_up(&mut self, now_ns: u64, out: &mut Outbox) {
        tracing::info!(
            period_ms = self.configure.period_ms,
            echo_timeout_us = self.configure.echo_timeout_us,
            sound_speed_m_s = self.sound_speed_m_s,
            "sonar: configuring HC-SR04"
        );
        self.state = RangeState::Configuring;
        self.echo_seen = false;
        self.send_configure(now_ns, out);
    }

    fn on_link_down(&mut self) {
        if self.state != RangeState::LinkDown {
            tracing::info!("sonar: link down");
        }
        self.state = RangeState::LinkDown;
        self.watchdog_deadline_ns = None;
        self.retry_at_ns = None;
        self.echo_seen = false;
    }

    fn poll(&mut self, now_ns: u64, out: &mut Outbox) {
        match self.state {
            RangeState::LinkDown | RangeState::Rejected { .. } => return,
            RangeState::Configuring | RangeState::Measuring => {}
        }
        if self.echo_seen {
            self.echo_seen = false;
            self.watchdog_deadline_ns = Some(now_ns + WATCHDOG_PERIODS * self.period_ns);
        }
        if self.retry_at_ns.is_some_and(|t| now_ns >= t) {
            self.send_configure(now_ns, out);
            return;
        }
        if self.watchdog_deadline_ns.is_some_and(|t| now_ns >= t) {
            tracing::warn!(
                periods = WATCHDOG_PERIODS,
                "sonar: no SonarEcho for {} periods, re-sending SonarConfigure",
                WATCHDOG_PERIODS
            );
            self.stats.watchdog_resends += 1;
            self.state = RangeState::Configuring;
            self.send_configure(now_ns, out);
        }
    }

    fn on_nack(&mut self, nack: &Nack, now_ns: u64, _out: &mut Outbox) {
        if nack.ref_type != MessageType::SonarConfigure.code() {
            return;
        }
        self.stats.nacks += 1;
        match nack.code {
            NackCode::BadArgument => {
                tracing::error!(
                    field_offset = nack.detail,
                    "sonar: MCU rejected SonarConfigure {:?} (bad argument at payload offset {})",
                    self.configure,
                    nack.detail
                );
                self.state = RangeState::Rejected {
                    field_offset: nack.detail,
                };
                self.watchdog_deadline_ns = None;
                self.retry_at_ns = None;
            }
            code => {
                if self.state != RangeState::LinkDown {
                    tracing::warn!(?code, "sonar: SonarConfigure nacked, re-sending");
                    self.retry_at_ns = Some(now_ns + NACK_RETRY_DELAY_NS);
                }
            }
        }
    }

    fn on_echo(&mut self, echo: &SonarEcho, time: &dyn TimeBase) -> RangeSample {
        match self.state {
            RangeState::LinkDown => self.stats.echoes_while_down += 1,
            RangeState::Configuring => {
                tracing::info!("sonar: measuring");
                self.state = RangeState::Measuring;
                self.echo_seen = true;
            }
            RangeState::Measuring | RangeState::Rejected { .. } => self.echo_seen = true,
        }

        let trigger_ns = time.host_ns(echo.trigger_time_us);
        let mut sample = RangeSample {
            range_m: f32::NAN,
            echo_us: 0,
            min_range_m: self.min_range_m as f32,
            max_range_m: self.max_range_m as f32,
            field_of_view_rad: HCSR04_FIELD_OF_VIEW_RAD,
            sound_speed_m_s: self.sound_speed_m_s as f32,
            sensor: RangeSensorCode::from(RangeSensorModel::Hcsr04),
            ..RangeSample::default()
        };
        sample.header.stamp_ns = trigger_ns;
        let status = match echo.status {
            SonarStatus::Ok => {
                sample.echo_us = echo.echo_width_us;
                // The wall reflects the sound half-way through its flight.
                // Saturating: the width is the MCU's and the host time any `TimeBase`'s.
                sample.header.stamp_ns =
                    trigger_ns.saturating_add(u64::from(echo.echo_width_us) * 500);
                let range = self.range_for_echo_us(echo.echo_width_us);
                if (self.min_range_m..=self.max_range_m).contains(&range) {
                    self.stats.valid += 1;
                    sample.range_m = range as f32;
                    RangeStatus::Valid
                } else {
                    self.stats.out_of_range += 1;
                    RangeStatus::OutOfRange
                }
            }
            SonarStatus::NoEcho => {
                self.stats.no_echo += 1;
                RangeStatus::NoEcho
            }
            SonarStatus::Stuck => {
                self.stats.stuck += 1;
                RangeStatus::Invalid
            }
        };
        sample.status = RangeStatusCode::from(status);
        sample
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_wire::{FixedOffset, Message};

    const MS: u64 = 1_000_000;

    fn air() -> SonarConfig {
        SonarConfig::default()
    }

    fn echo(trigger_time_us: u32, echo_width_us: u32, status: SonarStatus) -> SonarEcho {
        SonarEcho {
            trigger_time_us,
            echo_width_us,
            status,
        }
    }

    fn ok(width: u32) -> SonarEcho {
        echo(1_000, width, SonarStatus::Ok)
    }

    const TB: FixedOffset = FixedOffset {
        host_ns_at_zero: 7_000_000_000,
    };

    /// Echo width in µs for a distance, rounded to the MCU's µs resolution.
    fn width_for(range_m: f64, c: f64) -> u32 {
        (2.0 * range_m / c * 1e6).round() as u32
    }

    #[test]
    fn air_at_20c_uses_343_42() {
        let s = Hcsr04::new(&air());
        assert!((s.sound_speed_m_s() - 343.42).abs() < 1e-9);
        // docs/hardware.md: cm = µs / 58 in air at 20 °C.
        assert!((s.range_for_echo_us(5_800) - 0.9959).abs() < 1e-3);
    }

    #[test]
    fn converts_0_05_1_and_3_9_m_in_air() {
        let mut s = Hcsr04::new(&air());
        for (range, width) in [(0.05, 291), (1.0, 5824), (3.9, 22713)] {
            assert_eq!(
                width_for(range, 343.42),
                width,
                "hand-computed width for {range} m"
            );
            let r = s.on_echo(&ok(width), &TB);
            assert_eq!(r.status.get(), Some(RangeStatus::Valid));
            assert_eq!(r.echo_us, width);
            // µs resolution: 343.42 m/s · 0.5 µs / 2 ≈ 0.09 mm.
            let expected = 343.42 * f64::from(width) * 1e-6 / 2.0;
            assert!((f64::from(r.range_m) - expected).abs() < 1e-6);
            assert!(
                (f64::from(r.range_m) - range).abs() < 2e-4,
                "{range}: {}",
                r.range_m
            );
            assert_eq!(r.sensor.get(), Some(RangeSensorModel::Hcsr04));
            assert_eq!(r.min_range_m, 0.02);
            assert_eq!(r.max_range_m, 4.0);
            assert!((r.field_of_view_rad - 15f32.to_radians()).abs() < 1e-6);
            assert!((r.sound_speed_m_s - 343.42).abs() < 1e-4);
            assert_eq!(r.header.seq, 0);
            assert_eq!(r.header.source, 0);
        }
        assert_eq!(s.stats().valid, 3);
    }

    #[test]
    fn converts_in_water() {
        let cfg = SonarConfig {
            medium: Medium::Water,
            max_range_m: 10.0,
            ..air()
        };
        let mut s = Hcsr04::new(&cfg);
        let c = s.sound_speed_m_s();
        assert!((1480.0..1484.0).contains(&c), "fresh water at 20 °C: {c}");
        // 1 m in water: 2 m / 1481 m/s ≈ 1350 µs.
        let width = width_for(1.0, c);
        assert!((1348..=1352).contains(&width), "{width}");
        let r = s.on_echo(&ok(width), &TB);
        assert_eq!(r.status.get(), Some(RangeStatus::Valid));
        assert!((f64::from(r.range_m) - 1.0).abs() < 1e-3);
        assert!((f64::from(r.sound_speed_m_s) - c).abs() < 1e-3);
        // The same width in air would be 4.3 times shorter: the medium is really used.
        let in_air = Hcsr04::new(&air()).range_for_echo_us(width);
        assert!(in_air < 0.25);
    }

    #[test]
    fn no_echo_and_out_of_range_never_give_a_distance() {
        let mut s = Hcsr04::new(&air());
        let r = s.on_echo(&echo(1_000, 0, SonarStatus::NoEcho), &TB);
        assert_eq!(r.status.get(), Some(RangeStatus::NoEcho));
        assert!(r.range_m.is_nan());
        assert_eq!(r.echo_us, 0);

        // Closer than 2 cm: 0.01 m ≈ 58 µs.
        let r = s.on_echo(&ok(58), &TB);
        assert_eq!(r.status.get(), Some(RangeStatus::OutOfRange));
        assert!(r.range_m.is_nan());
        assert_eq!(r.echo_us, 58, "the raw width is kept");

        // Beyond 4 m: 4.5 m ≈ 26207 µs.
        let r = s.on_echo(&ok(26_207), &TB);
        assert_eq!(r.status.get(), Some(RangeStatus::OutOfRange));
        assert!(r.range_m.is_nan());
        assert_eq!(r.echo_us, 26_207);

        let r = s.on_echo(&echo(1_000, 0, SonarStatus::Stuck), &TB);
        assert_eq!(r.status.get(), Some(RangeStatus::Invalid));
        assert!(r.range_m.is_nan());

        let st = s.stats();
        assert_eq!(
            (st.valid, st.no_echo, st.out_of_range, st.stuck),
            (0, 1, 2, 1)
        );
    }

    /// A host time at the end of the u64 range (any `TimeBase` may return one): the stamp
    /// saturates. Half the flight added to it overflowed (a panic in debug builds, a stamp
    /// near 0 in release).
    #[test]
    fn a_trigger_at_the_host_clocks_limit_saturates_the_stamp() {
        struct AtLimit;
        impl TimeBase for AtLimit {
            fn host_ns(&self, _mcu_time_us: u32) -> u64 {
                u64::MAX - 1_000
            }
        }
        let mut s = Hcsr04::new(&air());
        // The widest pulse the wire can carry, and an ordinary one.
        for width in [u32::MAX, 5_824] {
            let r = s.on_echo(&echo(1, width, SonarStatus::Ok), &AtLimit);
            assert_eq!(r.header.stamp_ns, u64::MAX, "width {width} µs");
        }
    }

    #[test]
    fn stamp_is_trigger_plus_half_the_flight() {
        let mut s = Hcsr04::new(&air());
        let trigger_us = 123_456_789;
        let width = 5_824;
        let r = s.on_echo(&echo(trigger_us, width, SonarStatus::Ok), &TB);
        let trigger_ns = TB.host_ns(trigger_us);
        assert_eq!(r.header.stamp_ns, trigger_ns + 2_912_000);
        let r = s.on_echo(&echo(trigger_us, 0, SonarStatus::NoEcho), &TB);
        assert_eq!(r.header.stamp_ns, trigger_ns);
    }

    fn configures(out: &mut Outbox) -> Vec<SonarConfigure> {
        out.drain()
            .filter_map(|m| match m {
                Message::SonarConfigure(c) => Some(c),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn link_up_configures_with_config_period() {
        let cfg = SonarConfig {
            period_ms: 100,
            echo_timeout_us: 30_000,
            ..air()
        };
        let mut s = Hcsr04::new(&cfg);
        let mut out = Outbox::new();
        s.on_link_up(0, &mut out);
        assert_eq!(
            configures(&mut out),
            vec![SonarConfigure {
                enabled: true,
                period_ms: 100,
                echo_timeout_us: 30_000
            }]
        );
        assert_eq!(s.state(), RangeState::Configuring);

        // A period below the sensor's minimum is raised to 60 ms.
        let s = Hcsr04::new(&SonarConfig {
            period_ms: 20,
            ..air()
        });
        assert_eq!(s.configure_message().period_ms, 60);
    }

    #[test]
    fn watchdog_resends_after_three_silent_periods() {
        let mut s = Hcsr04::new(&air()); // 60 ms period
        let mut out = Outbox::new();
        s.on_link_up(0, &mut out);
        assert_eq!(configures(&mut out).len(), 1);

        // Echoes every period keep the watchdog quiet.
        let mut now = 0;
        for k in 1..=10u32 {
            now = u64::from(k) * 60 * MS;
            s.on_echo(&echo(k * 60_000, 0, SonarStatus::NoEcho), &TB);
            s.poll(now, &mut out);
            assert!(out.is_empty(), "period {k}");
        }
        assert_eq!(s.state(), RangeState::Measuring);

        // Silence: nothing before 3 periods, one re-send at 3 periods.
        s.poll(now + 179 * MS, &mut out);
        assert!(out.is_empty());
        s.poll(now + 180 * MS, &mut out);
        assert_eq!(configures(&mut out).len(), 1);
        assert_eq!(s.stats().watchdog_resends, 1);
        assert_eq!(s.state(), RangeState::Configuring);
        // And again three periods later if still silent.
        s.poll(now + 359 * MS, &mut out);
        assert!(out.is_empty());
        s.poll(now + 360 * MS, &mut out);
        assert_eq!(configures(&mut out).len(), 1);
        assert_eq!(s.stats().watchdog_resends, 2);
        assert_eq!(s.stats().configures_sent, 3);

        // Link down: no timers.
        s.on_link_down();
        s.poll(now + 10_000 * MS, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn nacks_retry_or_reject() {
        let mut s = Hcsr04::new(&air());
        let mut out = Outbox::new();
        s.on_link_up(0, &mut out);
        out.drain().count();
        let nack = |code| Nack {
            ref_type: MessageType::SonarConfigure.code(),
            ref_seq: 3,
            code,
            detail: 1,
        };
        s.on_nack(&nack(NackCode::BadCrc), MS, &mut out);
        s.poll(5 * MS, &mut out);
        assert!(out.is_empty());
        s.poll(11 * MS, &mut out);
        assert_eq!(configures(&mut out).len(), 1);

        s.on_nack(&nack(NackCode::BadArgument), 12 * MS, &mut out);
        assert_eq!(s.state(), RangeState::Rejected { field_offset: 1 });
        s.poll(10_000 * MS, &mut out);
        assert!(out.is_empty(), "a rejected configuration is not retried");
        assert_eq!(s.stats().nacks, 2);

        // Someone else's nack is not ours.
        let other = Nack {
            ref_type: MessageType::MotorSet.code(),
            ..nack(NackCode::BadArgument)
        };
        s.on_nack(&other, 0, &mut out);
        assert_eq!(s.stats().nacks, 2);

        // The next link up starts over.
        s.on_link_up(20_000 * MS, &mut out);
        assert_eq!(s.state(), RangeState::Configuring);
        assert_eq!(configures(&mut out).len(), 1);
    }

    #[test]
    fn usable_as_trait_object() {
        let mut sensors: Vec<Box<dyn RangeSensor>> = vec![Box::new(Hcsr04::new(&air()))];
        let s = &mut sensors[0];
        assert_eq!(s.kind(), RangeSensorModel::Hcsr04);
        let r = s.on_echo(&ok(5_824), &TB);
        assert_eq!(r.status.get(), Some(RangeStatus::Valid));
    }

    proptest::proptest! {
        #[test]
        fn never_a_distance_outside_the_range(width in 0u32..60_000, status in 0u8..3) {
            let mut s = Hcsr04::new(&air());
            let st = SonarStatus::from_code(status).unwrap();
            let r = s.on_echo(&echo(5, width, st), &TB);
            if r.status.get() == Some(RangeStatus::Valid) {
                proptest::prop_assert!(st == SonarStatus::Ok);
                proptest::prop_assert!((0.02..=4.0).contains(&r.range_m));
            } else {
                proptest::prop_assert!(r.range_m.is_nan());
            }
        }
    }
}
