//! The measurement on the bus: `pipebot/mission/measure`, `pipebot/mission/status`,
//! `pipebot/probe/reading` and `pipebot/pressure` in (only the daemon's publishers);
//! `pipebot/measurement` and `pipebot/measurement/status` out.
//!
//! Sans-loop like the other services: the owner calls [`MeasurementService::poll`] on its
//! tick (the daemon's `measurement` component: every 100 ms). The calibration record is read
//! at each stop's start, in `poll`, never per reading: a small file, off every control path.

use std::path::PathBuf;

use pipebot_bus::{Bus, BusError, Publisher, Subscriber};
use pipebot_config::{Config, ProbeCalibrations};
use pipebot_msgs::{
    MeasureEvent, Measurement, MeasurementStatus, MissionStatus, PressureSample, ProbeReading,
    source, topics,
};

use crate::{MeasurementCore, MeasurementParams};

/// Period of `pipebot/measurement/status` when nothing changes, ns.
pub const STATUS_PERIOD_NS: u64 = 1_000_000_000;

/// Samples taken per topic and poll at most (the topics' queues hold 8 … 32; a poll every
/// 100 ms sees about 2 readings and 1 pressure sample).
const BATCH: usize = 64;

/// Counts of the service's own failures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServiceCounts {
    /// Samples that could not be published.
    pub publish_failures: u64,
    /// Failed receives on a subscriber.
    pub receive_errors: u64,
    /// Calibration records that could not be read at a stop's start (the stop is measured as
    /// if nothing were calibrated: every probe flagged not calibrated).
    pub calibration_errors: u64,
}

/// The measurement core with its bus ports.
pub struct MeasurementService {
    core: MeasurementCore,
    calibration_file: PathBuf,
    measure_sub: Subscriber<MeasureEvent>,
    mission_sub: Subscriber<MissionStatus>,
    reading_sub: Subscriber<ProbeReading>,
    pressure_sub: Subscriber<PressureSample>,
    measurement_pub: Publisher<Measurement>,
    status_pub: Publisher<MeasurementStatus>,
    last_status_ns: Option<u64>,
    last_generation: u64,
    counts: ServiceCounts,
}

impl MeasurementService {
    /// Opens the ports on `bus` for `config`'s `[probes]`; the calibration record is
    /// `calibration_file` (the daemon: `probes.calibration_file`).
    pub fn new(bus: &Bus, config: &Config, calibration_file: PathBuf) -> Result<Self, BusError> {
        let src = source::id(source::MEASUREMENT, 0);
        let core = MeasurementCore::new(MeasurementParams::from_config(&config.probes));
        Ok(Self {
            last_generation: core.generation(),
            core,
            calibration_file,
            // What is measured, and where, is the daemon's: a stray publisher must not end a
            // dwell early or write measurements of water that is not there.
            measure_sub: bus.subscriber(&topics::MEASURE)?.only_from_daemon(bus),
            mission_sub: bus
                .subscriber(&topics::MISSION_STATUS)?
                .only_from_daemon(bus),
            reading_sub: bus
                .subscriber(&topics::PROBE_READING)?
                .only_from_daemon(bus),
            pressure_sub: bus.subscriber(&topics::PRESSURE)?.only_from_daemon(bus),
            measurement_pub: bus.publisher(&topics::MEASUREMENT, src)?,
            status_pub: bus.publisher(&topics::MEASUREMENT_STATUS, src)?,
            last_status_ns: None,
            counts: ServiceCounts::default(),
        })
    }

    /// The core.
    pub fn core(&self) -> &MeasurementCore {
        &self.core
    }

    /// The service's own failures so far.
    pub fn counts(&self) -> ServiceCounts {
        self.counts
    }

    /// Samples refused because their publisher was not the daemon's, all topics.
    pub fn refused(&self) -> u64 {
        self.measure_sub.refused()
            + self.mission_sub.refused()
            + self.reading_sub.refused()
            + self.pressure_sub.refused()
    }

    /// Samples the subscribers missed (their queues overflowed between two polls).
    pub fn missed(&self) -> u64 {
        self.measure_sub.missed()
            + self.mission_sub.missed()
            + self.reading_sub.missed()
            + self.pressure_sub.missed()
    }

    /// The owner's tick at host time `now_ns`: takes what arrived, publishes the finished
    /// measurements, and the status on a change and every [`STATUS_PERIOD_NS`].
    pub fn poll(&mut self, now_ns: u64) {
        match self.mission_sub.latest() {
            Ok(Some(st)) => self.core.on_mission(&st),
            Ok(None) => {}
            Err(_) => self.counts.receive_errors += 1,
        }
        // The readings first: those of a dwell that just ended still count for it.
        for _ in 0..BATCH {
            match self.reading_sub.receive_copy() {
                Ok(Some(r)) => self.core.on_reading(&r),
                Ok(None) => break,
                Err(_) => {
                    self.counts.receive_errors += 1;
                    break;
                }
            }
        }
        for _ in 0..BATCH {
            match self.pressure_sub.receive_copy() {
                Ok(Some(p)) => self.core.on_pressure(&p),
                Ok(None) => break,
                Err(_) => {
                    self.counts.receive_errors += 1;
                    break;
                }
            }
        }
        for _ in 0..BATCH {
            match self.measure_sub.receive_copy() {
                Ok(Some(ev)) => self.on_measure(&ev),
                Ok(None) => break,
                Err(_) => {
                    self.counts.receive_errors += 1;
                    break;
                }
            }
        }
        self.core.tick(now_ns);
        while let Some(m) = self.core.pop_measurement() {
            if self.measurement_pub.publish(m).is_err() {
                self.counts.publish_failures += 1;
            }
        }
        let changed = self.core.generation() != self.last_generation;
        let due = self
            .last_status_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= STATUS_PERIOD_NS);
        if changed || due {
            self.last_generation = self.core.generation();
            self.last_status_ns = Some(now_ns);
            if self.status_pub.publish(self.core.status(now_ns)).is_err() {
                self.counts.publish_failures += 1;
            }
        }
    }

    fn on_measure(&mut self, ev: &MeasureEvent) {
        let record = if ev.started == 1 && !ev.measure.as_str().is_empty() {
            match ProbeCalibrations::load(&self.calibration_file) {
                Ok(r) => r,
                Err(e) => {
                    self.counts.calibration_errors += 1;
                    tracing::warn!("measurement at a stop: {e}; probes taken as not calibrated");
                    ProbeCalibrations::default()
                }
            }
        } else {
            ProbeCalibrations::default()
        };
        let now_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let was = self.core.counts();
        self.core.on_measure(ev, &record, now_unix_s);
        let now = self.core.counts();
        if now.stops > was.stops {
            tracing::info!(
                config_index = ev.config_index,
                measure = ev.measure.as_str(),
                "measurement at a stop begins"
            );
        }
        if now.aborted > was.aborted {
            tracing::warn!(
                config_index = ev.config_index,
                "measurement cut short by the dwell's end"
            );
        }
    }
}
