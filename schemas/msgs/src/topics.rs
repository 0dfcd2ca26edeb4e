//! Service names and per-topic quality of service, in one place.
//!
//! Every topic keeps safe overflow on: a subscriber that falls behind loses its oldest samples
//! (seen as gaps in `Header::seq`), it never blocks a publisher. Every topic admits at least
//! [`MIN_SUBSCRIBERS`] subscribers so diagnostic tools (`pipebot echo`, `top`, the recorder) can
//! attach to a running robot.

use core::marker::PhantomData;

use crate::header::BusMessage;
use crate::msg::*;

/// Subscribers every topic admits at least, so that diagnostic tools can always attach.
pub const MIN_SUBSCRIBERS: usize = 16;

/// Quality of service of one topic; fixed at service creation by whoever comes first, and
/// checked by everyone who opens it later.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a subscriber's queue holds before the oldest is overwritten.
    pub buffer: usize,
    /// Samples a new subscriber receives from before it attached.
    pub history: usize,
    /// Publishers allowed at once (1 makes the topic exclusive: no second process can inject).
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
    /// Nodes (processes or threads with their own node) allowed to open the service at once.
    pub max_nodes: usize,
    /// Samples a subscriber may hold borrowed at once.
    pub max_borrowed: usize,
    /// Overwrite the oldest sample when a subscriber's queue is full (always true in pipebot).
    pub safe_overflow: bool,
}

impl Qos {
    /// QoS of a sensor or state stream: one publisher per source, a short queue, the latest
    /// sample delivered to late joiners.
    pub const fn stream(buffer: usize, max_publishers: usize) -> Self {
        Self {
            buffer,
            history: 1,
            max_publishers,
            max_subscribers: 24,
            max_nodes: 32,
            max_borrowed: 2,
            safe_overflow: true,
        }
    }

    /// QoS of a topic only one process may publish on.
    pub const fn exclusive(buffer: usize) -> Self {
        Self::stream(buffer, 1)
    }
}

/// A typed topic: a service name, its payload type and its QoS.
#[derive(Debug)]
pub struct Topic<T: BusMessage> {
    /// The iceoryx2 service name, e.g. `pipebot/imu`.
    pub name: &'static str,
    /// Quality of service.
    pub qos: Qos,
    _payload: PhantomData<fn() -> T>,
}

impl<T: BusMessage> Topic<T> {
    /// A topic named `name` carrying `T` with `qos`.
    pub const fn new(name: &'static str, qos: Qos) -> Self {
        Self {
            name,
            qos,
            _payload: PhantomData,
        }
    }

    /// The untyped description of this topic.
    pub const fn info(&self) -> TopicInfo {
        TopicInfo {
            name: self.name,
            type_name: T::TYPE_NAME,
            qos: self.qos,
        }
    }
}

impl<T: BusMessage> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T: BusMessage> Copy for Topic<T> {}

/// An untyped topic description for tools that list or look up topics by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicInfo {
    /// The iceoryx2 service name.
    pub name: &'static str,
    /// The payload's iceoryx2 type name with its layout version.
    pub type_name: &'static str,
    /// Quality of service.
    pub qos: Qos,
}

/// BMI160 samples in the robot frame, 200 Hz.
pub const IMU: Topic<ImuSample> = Topic::new("pipebot/imu", Qos::stream(32, 2));
/// Forward rangefinder measurements, ~16 Hz.
pub const RANGE: Topic<RangeSample> = Topic::new("pipebot/range", Qos::stream(8, 2));
/// Encoder counts, wheel speeds, applied outputs, 100 Hz.
pub const WHEELS: Topic<WheelState> = Topic::new("pipebot/wheels", Qos::stream(16, 2));
/// Attitude estimate, at the IMU rate.
pub const ATTITUDE: Topic<Attitude> = Topic::new("pipebot/attitude", Qos::stream(32, 2));
/// Position along the route.
pub const POSE: Topic<PoseEstimate> = Topic::new("pipebot/pose", Qos::stream(16, 2));
/// Navigator's command to the controller.
pub const NAV: Topic<NavCommand> = Topic::new("pipebot/nav", Qos::stream(8, 2));
/// Controller's motor outputs; exclusive so no second process can inject commands.
pub const MOTOR_CMD: Topic<MotorCommand> = Topic::new("pipebot/motor/cmd", Qos::exclusive(8));
/// Watchdog's arming state; exclusive so no second process can arm the motors.
pub const SAFETY: Topic<SafetyState> = Topic::new("pipebot/safety", Qos::exclusive(8));
/// Liveness of every component; one publisher per component.
pub const HEARTBEAT: Topic<Heartbeat> = Topic::new("pipebot/heartbeat", Qos::stream(64, 32));
/// Serial-link statistics and clock sync.
pub const LINK: Topic<LinkStats> = Topic::new("pipebot/link", Qos::stream(8, 2));

/// The motion controller's state, every control step.
pub const CONTROLLER_STATUS: Topic<ControllerStatus> =
    Topic::new("pipebot/controller/status", Qos::stream(8, 2));

/// The navigator's mission status.
pub const MISSION_STATUS: Topic<MissionStatus> =
    Topic::new("pipebot/mission/status", Qos::stream(8, 2));
/// The measurement hook: stops at a mark and departures.
pub const MEASURE: Topic<MeasureEvent> = Topic::new("pipebot/mission/measure", Qos::stream(8, 2));

/// Readings of the water-quality probes, one per probe per reading cycle (node).
pub const PROBE_READING: Topic<ProbeReading> =
    Topic::new("pipebot/probe/reading", Qos::stream(32, 2));
/// Line pressure from the transducer, 10 Hz (node).
pub const PRESSURE: Topic<PressureSample> = Topic::new("pipebot/pressure", Qos::stream(16, 2));
/// Probe commands (calibration, one-off reads) from the probe service to the node; only the
/// daemon's are obeyed. No history: a node (re)starting must never carry out a calibration
/// sent before it attached (its requester was answered "no answer" long ago).
pub const PROBE_CMD: Topic<ProbeRequest> = Topic::new(
    "pipebot/probe/cmd",
    Qos {
        history: 0,
        ..Qos::stream(8, 2)
    },
);
/// The node's answers to `pipebot/probe/cmd`.
pub const PROBE_REPLY: Topic<ProbeReply> = Topic::new("pipebot/probe/reply", Qos::stream(8, 2));
/// One value per quantity per stop, with its position and quality flags (measurement service).
pub const MEASUREMENT: Topic<Measurement> = Topic::new("pipebot/measurement", Qos::stream(32, 2));
/// Where the measurement of the current stop stands (measurement service; the navigator
/// ends the dwell on `Done`).
pub const MEASUREMENT_STATUS: Topic<MeasurementStatus> =
    Topic::new("pipebot/measurement/status", Qos::stream(8, 2));

/// Every pipebot topic.
pub const ALL: [TopicInfo; 19] = [
    IMU.info(),
    RANGE.info(),
    WHEELS.info(),
    ATTITUDE.info(),
    POSE.info(),
    NAV.info(),
    MOTOR_CMD.info(),
    CONTROLLER_STATUS.info(),
    MISSION_STATUS.info(),
    MEASURE.info(),
    SAFETY.info(),
    HEARTBEAT.info(),
    LINK.info(),
    PROBE_READING.info(),
    PRESSURE.info(),
    PROBE_CMD.info(),
    PROBE_REPLY.info(),
    MEASUREMENT.info(),
    MEASUREMENT_STATUS.info(),
];

/// Looks a topic up by its service name.
pub fn by_name(name: &str) -> Option<&'static TopicInfo> {
    ALL.iter().find(|t| t.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qos_rules_hold_for_every_topic() {
        for t in ALL {
            assert!(t.qos.safe_overflow, "{}: safe overflow off", t.name);
            assert!(t.qos.max_subscribers >= MIN_SUBSCRIBERS, "{}", t.name);
            assert!(
                t.qos.buffer >= 1 && t.qos.history <= t.qos.buffer,
                "{}",
                t.name
            );
            assert!(t.name.starts_with("pipebot/"), "{}", t.name);
        }
        assert_eq!(MOTOR_CMD.qos.max_publishers, 1);
        assert_eq!(SAFETY.qos.max_publishers, 1);
    }

    #[test]
    fn names_and_types_are_unique() {
        for (i, a) in ALL.iter().enumerate() {
            for b in &ALL[i + 1..] {
                assert_ne!(a.name, b.name);
                assert_ne!(a.type_name, b.type_name);
            }
        }
        assert_eq!(
            by_name("pipebot/safety").unwrap().type_name,
            "pipebot.SafetyState.v2"
        );
        assert!(by_name("pipebot/nope").is_none());
    }
}
