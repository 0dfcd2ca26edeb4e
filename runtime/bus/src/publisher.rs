//! Typed publisher: fills in the header, sends zero-copy, wakes the listening services.

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::prelude::*;
use pipebot_msgs::{BusMessage, Topic};

use crate::service::{TopicService, open_event, open_topic};
use crate::{Bus, BusError, Ipc};

/// A publisher on one pipebot topic.
///
/// [`Publisher::publish`] is allocation-free and lock-free (it runs on the control path): it
/// writes the sample into shared memory, sends it, and notifies the topic's listeners — one
/// system call per listening service, none for diagnostic tools, which only poll.
pub struct Publisher<T: BusMessage> {
    port: IoxPublisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    service: TopicService<T>,
    topic: &'static str,
    source: u32,
    seq: u64,
    send_failures: u64,
}

impl<T: BusMessage> Publisher<T> {
    pub(crate) fn create(bus: &Bus, topic: &Topic<T>, source: u32) -> Result<Self, BusError> {
        let service = open_topic(bus, topic)?;
        let port = match service.publisher_builder().create() {
            Ok(p) => p,
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                let mut holders = Vec::new();
                service.dynamic_config().list_publishers(|d| {
                    holders.push(match crate::daemon::node_pid(&d.node_id) {
                        Some(pid) => {
                            crate::daemon::judge_pid(bus.iceoryx2_config(), pid).to_string()
                        }
                        None => crate::daemon::Verdict::Unknown.to_string(),
                    });
                    CallbackProgression::Continue
                });
                return Err(BusError::PublisherLimit {
                    holders: if holders.is_empty() {
                        "a publisher that has just left".to_owned()
                    } else {
                        holders.join(", ")
                    },
                    topic: topic.name.to_owned(),
                    max: service.static_config().max_publishers(),
                    what: exclusivity_reason(topic.name),
                });
            }
            Err(e) => return Err(BusError::iox(format!("publish on {}", topic.name), e)),
        };
        let events = open_event(bus, topic)?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| BusError::iox(format!("notify on {}", topic.name), e))?;
        Ok(Self {
            port,
            notifier,
            service,
            topic: topic.name,
            source,
            seq: 0,
            send_failures: 0,
        })
    }

    /// Publishes `msg` with the next sequence number and this publisher's source; the caller
    /// sets `header.stamp_ns` (the measurement time). Returns the sequence number used.
    pub fn publish(&mut self, mut msg: T) -> Result<u64, BusError> {
        let h = msg.header_mut();
        h.seq = self.seq;
        h.source = self.source;
        self.send(msg)
    }

    /// Publishes `msg` with its header exactly as given (stamp, sequence number and source):
    /// for `pipebot replay`, which reproduces a recording sample for sample on a bus of its
    /// own. Returns the sample's sequence number.
    pub fn publish_verbatim(&mut self, msg: T) -> Result<u64, BusError> {
        self.send(msg)
    }

    fn send(&mut self, msg: T) -> Result<u64, BusError> {
        let seq = msg.header().seq;
        let sent = self
            .port
            .loan_uninit()
            .map_err(|e| e.into())
            .and_then(|s| s.write_payload(msg).send());
        match sent {
            Ok(_) => {
                self.seq += 1;
                // A failed notify loses a wake-up, not the sample: the listener's next wake
                // (next sample or its own tick) still finds it.
                let _ = self.notifier.notify();
                Ok(seq)
            }
            Err(e) => {
                self.send_failures += 1;
                Err(BusError::iox(format!("send on {}", self.topic), e))
            }
        }
    }

    /// Sequence number the next sample gets (= samples published so far).
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Samples that could not be sent (shared memory exhausted, broken connection).
    pub fn send_failures(&self) -> u64 {
        self.send_failures
    }

    /// Subscribers currently connected to this topic (tools included).
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// The topic's service name.
    pub fn topic(&self) -> &'static str {
        self.topic
    }
}

fn exclusivity_reason(topic: &str) -> &'static str {
    match topic {
        t if t == pipebot_msgs::topics::MOTOR_CMD.name => "inject motor commands",
        t if t == pipebot_msgs::topics::SAFETY.name => "arm the motors",
        _ => "publish on it",
    }
}
