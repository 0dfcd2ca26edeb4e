//! What is on the bus: pipebot's topics with their port counts, and every service.

use std::path::PathBuf;

use iceoryx2::config::Config as IoxConfig;
use iceoryx2::prelude::*;
use pipebot_msgs::BusMessage;

use crate::service::service_name;
use crate::{Bus, BusError, Ipc};

/// Live state of one pipebot topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicStatus {
    /// Service name.
    pub name: &'static str,
    /// Payload type name with layout version.
    pub type_name: String,
    /// Publishers connected.
    pub publishers: usize,
    /// Subscribers connected.
    pub subscribers: usize,
    /// Whether the layout matches this build.
    pub compatible: bool,
}

/// One publish-subscribe service found on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceEntry {
    /// Service name.
    pub name: String,
    /// Payload type name.
    pub type_name: String,
    /// Nodes attached.
    pub nodes: usize,
}

pub(crate) fn services(
    config: &IoxConfig,
    root: &Option<PathBuf>,
) -> Result<Vec<ServiceEntry>, BusError> {
    let mut out = Vec::new();
    <Ipc as iceoryx2::service::Service>::list(config, |details| {
        if matches!(
            details.static_details.messaging_pattern(),
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(
                _
            )
        ) {
            out.push(ServiceEntry {
                name: details.static_details.name().to_string(),
                type_name: details
                    .static_details
                    .publish_subscribe()
                    .message_type_details()
                    .payload
                    .type_name()
                    .to_string(),
                nodes: details.dynamic_details.map(|d| d.nodes.len()).unwrap_or(0),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| crate::error::classify_access(root, config, format!("list services: {e:?}")))?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

fn status_of<T: BusMessage>(
    bus: &Bus,
    topic: &pipebot_msgs::Topic<T>,
    entries: &[ServiceEntry],
) -> Option<TopicStatus> {
    let entry = entries.iter().find(|e| e.name == topic.name)?;
    if entry.type_name != T::TYPE_NAME {
        return Some(TopicStatus {
            name: topic.name,
            type_name: entry.type_name.clone(),
            publishers: 0,
            subscribers: 0,
            compatible: false,
        });
    }
    // Opening an existing service is cheap and creates no port: it only reads the counts.
    let name = service_name(topic.name).ok()?;
    let service = bus
        .node()
        .service_builder(&name)
        .publish_subscribe::<T>()
        .open()
        .ok()?;
    Some(TopicStatus {
        name: topic.name,
        type_name: entry.type_name.clone(),
        publishers: service.dynamic_config().number_of_publishers(),
        subscribers: service.dynamic_config().number_of_subscribers(),
        compatible: true,
    })
}

pub(crate) fn topic_status(bus: &Bus) -> Result<Vec<TopicStatus>, BusError> {
    use pipebot_msgs::topics::*;
    let entries = bus.services()?;
    let all = [
        status_of(bus, &IMU, &entries),
        status_of(bus, &RANGE, &entries),
        status_of(bus, &WHEELS, &entries),
        status_of(bus, &ATTITUDE, &entries),
        status_of(bus, &POSE, &entries),
        status_of(bus, &NAV, &entries),
        status_of(bus, &MOTOR_CMD, &entries),
        status_of(bus, &SAFETY, &entries),
        status_of(bus, &HEARTBEAT, &entries),
        status_of(bus, &LINK, &entries),
        status_of(bus, &CONTROLLER_STATUS, &entries),
        status_of(bus, &MISSION_STATUS, &entries),
        status_of(bus, &MEASURE, &entries),
    ];
    Ok(all.into_iter().flatten().collect())
}
