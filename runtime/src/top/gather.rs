//! Gathering a [`Snapshot`] from the bus: one polled subscriber per pipebot topic that exists
//! (no event listener, so the publishers pay nothing for `top`), the samples' stamps over a
//! window for the rates, and the newest sample of the topics the panels show.

use std::collections::{BTreeMap, VecDeque};

use pipebot_bus::{Bus, BusError, ServiceEntry, Subscriber};
use pipebot_msgs::{BusMessage, Heartbeat, Topic, topics};

use super::model::{ComponentRow, Presence, Snapshot, TopicRow};

/// Stamps kept per topic at most, whatever the window (bounds memory on a fast topic).
const MAX_STAMPS: usize = 8192;
/// How far back a slow topic's stamps (the link's, about 1 Hz) are kept for its rate, ns.
const SLOW_HORIZON_NS: u64 = 5_000_000_000;

/// What is on the bus: the services and pipebot's topics with their port counts. Listing
/// it reads every service's files (tens to hundreds of ms), so the UI does it on a thread
/// of its own ([`spawn_inventory`]) and never stalls the polling.
#[derive(Debug, Clone, Default)]
pub struct Inventory {
    /// Every publish-subscribe service.
    pub entries: Vec<ServiceEntry>,
    /// Pipebot's topics with their publisher and subscriber counts.
    pub statuses: Vec<pipebot_bus::TopicStatus>,
}

impl Inventory {
    /// Reads the inventory of `bus`.
    pub fn read(bus: &Bus) -> Result<Self, BusError> {
        Ok(Self {
            entries: bus.services()?,
            statuses: bus.topic_status()?,
        })
    }
}

/// A thread with its own bus node that sends the inventory every `period` until `stop`;
/// a failure is sent once as its message and ends the thread.
pub fn spawn_inventory(
    options: pipebot_bus::BusOptions,
    period: std::time::Duration,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> (
    std::sync::mpsc::Receiver<Result<Inventory, String>>,
    std::thread::JoinHandle<()>,
) {
    let (tx, rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || {
        let bus = match Bus::open(&options) {
            Ok(b) => b,
            Err(e) => {
                let _ = tx.send(Err(e.to_string()));
                return;
            }
        };
        let mut next = std::time::Instant::now();
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            if std::time::Instant::now() >= next {
                next += period;
                let inv = Inventory::read(&bus).map_err(|e| e.to_string());
                let failed = inv.is_err();
                if tx.send(inv).is_err() || failed {
                    return;
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    });
    (rx, handle)
}

/// One topic's polled subscriber and what it has seen.
struct Tap<T: BusMessage> {
    topic: Topic<T>,
    sub: Option<Subscriber<T>>,
    /// Stamps of the samples received, oldest first, ns.
    stamps: VecDeque<u64>,
    /// Newest stamp seen, ns.
    newest_ns: Option<u64>,
    /// The sample with the newest stamp.
    last: Option<T>,
}

impl<T: BusMessage> Tap<T> {
    fn new(topic: Topic<T>) -> Self {
        Self {
            topic,
            sub: None,
            stamps: VecDeque::new(),
            newest_ns: None,
            last: None,
        }
    }

    /// Subscribes once the topic's service exists with our layout: `top` never creates a
    /// topic that nobody publishes, and never fails on one made by another build.
    fn attach(&mut self, bus: &Bus, entries: &[ServiceEntry]) -> Result<(), BusError> {
        if self.sub.is_none()
            && entries
                .iter()
                .any(|e| e.name == self.topic.name && e.type_name == T::TYPE_NAME)
        {
            self.sub = Some(bus.subscriber(&self.topic)?);
        }
        Ok(())
    }

    /// Drains the queue, calling `each` on every sample.
    fn poll(&mut self, mut each: impl FnMut(&T)) -> Result<(), BusError> {
        let Some(sub) = self.sub.as_mut() else {
            return Ok(());
        };
        while let Some(sample) = sub.receive()? {
            let s = sample.payload();
            let stamp = s.header().stamp_ns;
            self.stamps.push_back(stamp);
            if self.stamps.len() > MAX_STAMPS {
                self.stamps.pop_front();
            }
            if self.newest_ns.is_none_or(|n| stamp >= n) {
                self.newest_ns = Some(stamp);
                self.last = Some(*s);
            }
            each(s);
        }
        Ok(())
    }

    /// The table row: rate from the stamps inside `[now - window, now]` (a slow topic with
    /// fewer than three there: from its last three within [`SLOW_HORIZON_NS`]), age, counters.
    fn row(
        &mut self,
        now_ns: u64,
        window_ns: u64,
        statuses: &[pipebot_bus::TopicStatus],
    ) -> TopicRow {
        let horizon = now_ns.saturating_sub(window_ns.max(SLOW_HORIZON_NS));
        while self.stamps.front().is_some_and(|&s| s < horizon) {
            self.stamps.pop_front();
        }
        // Several publishers (heartbeats) interleave their stamps.
        let mut stamps: Vec<u64> = self.stamps.iter().copied().collect();
        stamps.sort_unstable();
        let start = now_ns.saturating_sub(window_ns);
        let in_window = stamps.partition_point(|&s| s < start);
        let used = if stamps.len() - in_window >= 3 {
            &stamps[in_window..]
        } else {
            &stamps[stamps.len().saturating_sub(3)..]
        };
        let rate_hz = crate::tools::rate_stats(used)
            .map(|r| r.rate_hz)
            .filter(|r| r.is_finite());
        let presence = match statuses.iter().find(|s| s.name == self.topic.name) {
            None => Presence::Absent,
            Some(s) if !s.compatible => Presence::Incompatible(s.type_name.clone()),
            Some(s) => Presence::Present {
                publishers: s.publishers,
                subscribers: s
                    .subscribers
                    .saturating_sub(usize::from(self.sub.is_some())),
            },
        };
        TopicRow {
            name: self.topic.name,
            presence,
            rate_hz,
            age_s: self
                .newest_ns
                .map(|n| (now_ns as i128 - n as i128) as f64 * 1e-9),
            received: self.sub.as_ref().map_or(0, Subscriber::received),
            lost: self.sub.as_ref().map_or(0, Subscriber::missed),
        }
    }
}

/// Every pipebot topic's tap, and the components seen beating.
pub struct Gatherer {
    imu: Tap<pipebot_msgs::ImuSample>,
    range: Tap<pipebot_msgs::RangeSample>,
    wheels: Tap<pipebot_msgs::WheelState>,
    attitude: Tap<pipebot_msgs::Attitude>,
    pose: Tap<pipebot_msgs::PoseEstimate>,
    nav: Tap<pipebot_msgs::NavCommand>,
    motor_cmd: Tap<pipebot_msgs::MotorCommand>,
    controller: Tap<pipebot_msgs::ControllerStatus>,
    mission: Tap<pipebot_msgs::MissionStatus>,
    measure: Tap<pipebot_msgs::MeasureEvent>,
    safety: Tap<pipebot_msgs::SafetyState>,
    heartbeat: Tap<Heartbeat>,
    link: Tap<pipebot_msgs::LinkStats>,
    probe_reading: Tap<pipebot_msgs::ProbeReading>,
    pressure: Tap<pipebot_msgs::PressureSample>,
    probe_cmd: Tap<pipebot_msgs::ProbeRequest>,
    probe_reply: Tap<pipebot_msgs::ProbeReply>,
    measurement: Tap<pipebot_msgs::Measurement>,
    measurement_status: Tap<pipebot_msgs::MeasurementStatus>,
    components: BTreeMap<String, Heartbeat>,
    statuses: Vec<pipebot_bus::TopicStatus>,
    bus_name: String,
    window_ns: u64,
}

impl Gatherer {
    /// A gatherer judging rates over `window_s` seconds; `bus_name` is shown in the header.
    pub fn new(bus_name: String, window_s: f64) -> Self {
        Self {
            imu: Tap::new(topics::IMU),
            range: Tap::new(topics::RANGE),
            wheels: Tap::new(topics::WHEELS),
            attitude: Tap::new(topics::ATTITUDE),
            pose: Tap::new(topics::POSE),
            nav: Tap::new(topics::NAV),
            motor_cmd: Tap::new(topics::MOTOR_CMD),
            controller: Tap::new(topics::CONTROLLER_STATUS),
            mission: Tap::new(topics::MISSION_STATUS),
            measure: Tap::new(topics::MEASURE),
            safety: Tap::new(topics::SAFETY),
            heartbeat: Tap::new(topics::HEARTBEAT),
            link: Tap::new(topics::LINK),
            probe_reading: Tap::new(topics::PROBE_READING),
            pressure: Tap::new(topics::PRESSURE),
            probe_cmd: Tap::new(topics::PROBE_CMD),
            probe_reply: Tap::new(topics::PROBE_REPLY),
            measurement: Tap::new(topics::MEASUREMENT),
            measurement_status: Tap::new(topics::MEASUREMENT_STATUS),
            components: BTreeMap::new(),
            statuses: Vec::new(),
            bus_name,
            window_ns: (window_s * 1e9) as u64,
        }
    }

    /// Takes the publisher/subscriber counts of `inv` and subscribes to topics that appeared.
    pub fn apply(&mut self, bus: &Bus, inv: Inventory) -> Result<(), BusError> {
        let e = &inv.entries;
        self.imu.attach(bus, e)?;
        self.range.attach(bus, e)?;
        self.wheels.attach(bus, e)?;
        self.attitude.attach(bus, e)?;
        self.pose.attach(bus, e)?;
        self.nav.attach(bus, e)?;
        self.motor_cmd.attach(bus, e)?;
        self.controller.attach(bus, e)?;
        self.mission.attach(bus, e)?;
        self.measure.attach(bus, e)?;
        self.safety.attach(bus, e)?;
        self.heartbeat.attach(bus, e)?;
        self.link.attach(bus, e)?;
        self.probe_reading.attach(bus, e)?;
        self.pressure.attach(bus, e)?;
        self.probe_cmd.attach(bus, e)?;
        self.probe_reply.attach(bus, e)?;
        self.measurement.attach(bus, e)?;
        self.measurement_status.attach(bus, e)?;
        self.statuses = inv.statuses;
        Ok(())
    }

    /// Takes only the counts of `inv` (after the last poll of `--once`: no new subscriber).
    pub fn set_counts(&mut self, inv: Inventory) {
        self.statuses = inv.statuses;
    }

    /// Drains every subscriber's queue (often enough that the fastest topic's queue, 32
    /// IMU samples = 160 ms at 200 Hz, never overflows; losses are counted anyway).
    pub fn poll(&mut self) -> Result<(), BusError> {
        self.imu.poll(|_| {})?;
        self.range.poll(|_| {})?;
        self.wheels.poll(|_| {})?;
        self.attitude.poll(|_| {})?;
        self.pose.poll(|_| {})?;
        self.nav.poll(|_| {})?;
        self.motor_cmd.poll(|_| {})?;
        self.controller.poll(|_| {})?;
        self.mission.poll(|_| {})?;
        self.measure.poll(|_| {})?;
        self.safety.poll(|_| {})?;
        self.link.poll(|_| {})?;
        self.probe_reading.poll(|_| {})?;
        self.pressure.poll(|_| {})?;
        self.probe_cmd.poll(|_| {})?;
        self.probe_reply.poll(|_| {})?;
        self.measurement.poll(|_| {})?;
        self.measurement_status.poll(|_| {})?;
        let components = &mut self.components;
        self.heartbeat.poll(|h| {
            let name = h.component.as_str().to_owned();
            if components
                .get(&name)
                .is_none_or(|old| h.header.stamp_ns >= old.header.stamp_ns)
            {
                components.insert(name, *h);
            }
        })?;
        Ok(())
    }

    /// What has been gathered, as of host monotonic time `now_ns`.
    pub fn snapshot(&mut self, now_ns: u64) -> Snapshot {
        let (w, st) = (self.window_ns, &self.statuses);
        // In `topics::ALL` order.
        let rows = vec![
            self.imu.row(now_ns, w, st),
            self.range.row(now_ns, w, st),
            self.wheels.row(now_ns, w, st),
            self.attitude.row(now_ns, w, st),
            self.pose.row(now_ns, w, st),
            self.nav.row(now_ns, w, st),
            self.motor_cmd.row(now_ns, w, st),
            self.controller.row(now_ns, w, st),
            self.mission.row(now_ns, w, st),
            self.measure.row(now_ns, w, st),
            self.safety.row(now_ns, w, st),
            self.heartbeat.row(now_ns, w, st),
            self.link.row(now_ns, w, st),
            self.probe_reading.row(now_ns, w, st),
            self.pressure.row(now_ns, w, st),
            self.probe_cmd.row(now_ns, w, st),
            self.probe_reply.row(now_ns, w, st),
            self.measurement.row(now_ns, w, st),
            self.measurement_status.row(now_ns, w, st),
        ];
        debug_assert!(
            rows.len() == topics::ALL.len()
                && rows.iter().zip(topics::ALL).all(|(r, t)| r.name == t.name)
        );
        Snapshot {
            bus: self.bus_name.clone(),
            window_s: w as f64 * 1e-9,
            topics: rows,
            link: self.link.last,
            safety: self.safety.last,
            controller: self.controller.last,
            pose: self.pose.last,
            mission: self.mission.last,
            components: self
                .components
                .values()
                .map(|h| ComponentRow {
                    name: h.component.as_str().to_owned(),
                    state: h.state.get(),
                    restarts: h.restarts,
                    age_s: (now_ns as i128 - h.header.stamp_ns as i128) as f64 * 1e-9,
                })
                .collect(),
        }
    }
}
