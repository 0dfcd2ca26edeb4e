//! Opening a topic's publish-subscribe service and its companion event service with the QoS
//! fixed in `pipebot-msgs`, and checking what another process may have created.

use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use pipebot_msgs::{BusMessage, Topic};

use crate::{Bus, BusError, Ipc};

/// The port factory of a topic's publish-subscribe service.
pub(crate) type TopicService<T> = PubSubFactory<Ipc, T, ()>;

/// Listeners a topic's event service admits: the services that sleep on it.
const MAX_LISTENERS: usize = 16;

pub(crate) fn service_name(topic_name: &str) -> Result<ServiceName, BusError> {
    ServiceName::new(topic_name).map_err(|e| BusError::BadOption {
        what: "topic name",
        value: topic_name.to_owned(),
        reason: format!("{e:?}"),
    })
}

/// Opens (or creates) the topic's publish-subscribe service and checks its QoS.
pub(crate) fn open_topic<T: BusMessage>(
    bus: &Bus,
    topic: &Topic<T>,
) -> Result<TopicService<T>, BusError> {
    let name = service_name(topic.name)?;
    let q = topic.qos;
    let result = bus
        .node()
        .service_builder(&name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(q.buffer)
        .history_size(q.history)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .subscriber_max_borrowed_samples(q.max_borrowed)
        .enable_safe_overflow(q.safe_overflow)
        .open_or_create();
    let service = match result {
        Ok(s) => s,
        Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes,
        )) => {
            return Err(BusError::LayoutMismatch {
                topic: topic.name.to_owned(),
                ours: T::TYPE_NAME,
                theirs: existing_type_name(bus, &name)
                    .unwrap_or_else(|| "a payload type it does not disclose".to_owned()),
            });
        }
        Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            e @ (PublishSubscribeOpenError::InsufficientPermissions
            | PublishSubscribeOpenError::InternalFailure),
        )) => {
            return Err(crate::error::classify_access(
                &bus.options().root,
                bus.iceoryx2_config(),
                format!("open topic {}: {e:?}", topic.name),
            ));
        }
        Err(e) => return Err(BusError::iox(format!("open topic {}", topic.name), e)),
    };
    // QoS given to open_or_create are minimum requirements when the service exists: a
    // foreign process could have created an exclusive topic admitting several publishers.
    let sc = service.static_config();
    if q.max_publishers == 1 && sc.max_publishers() != 1 {
        return Err(BusError::QosMismatch {
            topic: topic.name.to_owned(),
            what: "max_publishers",
            found: sc.max_publishers(),
            required: 1,
        });
    }
    if !sc.has_safe_overflow() {
        return Err(BusError::QosMismatch {
            topic: topic.name.to_owned(),
            what: "safe_overflow",
            found: 0,
            required: 1,
        });
    }
    Ok(service)
}

/// The payload type name an existing service was created with.
pub(crate) fn existing_type_name(bus: &Bus, name: &ServiceName) -> Option<String> {
    let details = <Ipc as iceoryx2::service::Service>::details(
        name,
        bus.iceoryx2_config(),
        MessagingPattern::PublishSubscribe,
    )
    .ok()??;
    let payload = &details
        .static_details
        .publish_subscribe()
        .message_type_details()
        .payload;
    Some(payload.type_name().to_string())
}

/// Opens (or creates) the topic's event service, used for wake-ups.
pub(crate) fn open_event<T: BusMessage>(
    bus: &Bus,
    topic: &Topic<T>,
) -> Result<EventFactory<Ipc>, BusError> {
    let name = service_name(topic.name)?;
    let result = bus
        .node()
        .service_builder(&name)
        .event()
        .max_notifiers(topic.qos.max_publishers.max(2))
        .max_listeners(MAX_LISTENERS)
        .max_nodes(topic.qos.max_nodes)
        .open_or_create();
    match result {
        Ok(s) => Ok(s),
        Err(EventOpenOrCreateError::EventOpenError(
            e @ (EventOpenError::InsufficientPermissions | EventOpenError::InternalFailure),
        )) => Err(crate::error::classify_access(
            &bus.options().root,
            bus.iceoryx2_config(),
            format!("open events of {}: {e:?}", topic.name),
        )),
        Err(e) => Err(BusError::iox(format!("open events of {}", topic.name), e)),
    }
}
