//! A subscriber whose samples come out as JSON: the bus side shared by the recorder and the
//! Foxglove server. Each sample is serialised with `serde_json` (what `pipebot echo --json`
//! prints) and its shared-memory slot given back before the caller queues the bytes, so a
//! tap holds no sample while its owner waits on anything.

use pipebot_msgs::{BusMessage, Topic, TopicVisitor, json_schema, with_topic};
use serde::de::DeserializeOwned;

use crate::{Bus, BusError, Subscriber};

/// One sample taken off the bus, serialised.
#[derive(Debug)]
pub struct JsonSample {
    /// The sample's `header.stamp_ns` (host CLOCK_MONOTONIC, ns).
    pub stamp_ns: u64,
    /// The sample's `header.seq`.
    pub seq: u64,
    /// `serde_json` of the payload, or why it could not be written (a sample not passed on,
    /// for the caller to count).
    pub json: serde_json::Result<Vec<u8>>,
}

/// A topic's subscriber that hands out its samples as JSON.
pub trait JsonTap {
    /// Takes every sample queued, oldest first, and gives each to `each`; returns how many
    /// were taken.
    fn drain(&mut self, each: &mut dyn FnMut(JsonSample)) -> Result<u64, BusError>;
    /// Samples lost before this tap read them (gaps in `header.seq`).
    fn missed(&self) -> u64;
}

/// What a consumer of a topic's JSON declares for it: its name, type and schema.
#[derive(Debug, Clone)]
pub struct JsonChannel {
    /// The topic (`pipebot/imu`).
    pub topic: &'static str,
    /// The bus type name (`pipebot.ImuSample.v1`), the schema's name.
    pub type_name: &'static str,
    /// The JSON Schema of the messages ([`pipebot_msgs::json_schema`]), serialised.
    pub schema: Vec<u8>,
}

/// A tap and what to declare for its topic.
pub type OpenedTap = (Box<dyn JsonTap>, JsonChannel);

/// What a queue did with a sample offered to it ([`forward`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offered {
    /// Queued.
    Taken,
    /// The queue is full: the sample is dropped (counted).
    Full,
    /// The consumer is gone.
    Gone,
}

/// Drains `tap` into a consumer's queue: each serialised sample made into the queue's item
/// by `item` (its stamp, its seq, its JSON) and offered by `offer`. A sample that would not
/// serialise or found the queue full is counted in `dropped`; `Ok((taken, gone))`, `gone`
/// when the consumer went away during the drain.
pub fn forward<T>(
    tap: &mut dyn JsonTap,
    dropped: &std::sync::atomic::AtomicU64,
    mut item: impl FnMut(u64, u64, Vec<u8>) -> T,
    mut offer: impl FnMut(T) -> Offered,
) -> Result<(u64, bool), BusError> {
    use std::sync::atomic::Ordering;
    let mut gone = false;
    let n = tap.drain(&mut |s| {
        // These types serialise without fail (no maps, strings always UTF-8); an error would
        // still be a sample not passed on, so it is counted as one.
        let Ok(data) = s.json else {
            dropped.fetch_add(1, Ordering::Relaxed);
            return;
        };
        match offer(item(s.stamp_ns, s.seq, data)) {
            Offered::Taken => {}
            Offered::Full => {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
            Offered::Gone => gone = true,
        }
    })?;
    Ok((n, gone))
}

struct Typed<T: BusMessage>(Subscriber<T>);

impl<T: BusMessage> JsonTap for Typed<T> {
    fn drain(&mut self, each: &mut dyn FnMut(JsonSample)) -> Result<u64, BusError> {
        let mut n = 0;
        while let Some(sample) = self.0.receive()? {
            let header = *sample.payload().header();
            let json = serde_json::to_vec(sample.payload());
            drop(sample);
            n += 1;
            each(JsonSample {
                stamp_ns: header.stamp_ns,
                seq: header.seq,
                json,
            });
        }
        Ok(n)
    }

    fn missed(&self) -> u64 {
        self.0.missed()
    }
}

struct Open<'a>(&'a Bus);

impl TopicVisitor for Open<'_> {
    type Output = Result<OpenedTap, BusError>;
    fn visit<T: BusMessage + DeserializeOwned>(self, topic: Topic<T>) -> Self::Output {
        let sub = self.0.subscriber(&topic)?;
        // A schema always serialises (a JSON value); empty would only make readers refuse it.
        let schema = serde_json::to_vec(&json_schema::<T>()).unwrap_or_default();
        Ok((
            Box::new(Typed(sub)),
            JsonChannel {
                topic: topic.name,
                type_name: T::TYPE_NAME,
                schema,
            },
        ))
    }
}

/// Subscribes to the topic named `name` on `bus`, as JSON; `None` if no pipebot topic has
/// that name.
pub fn json_tap(bus: &Bus, name: &str) -> Option<Result<OpenedTap, BusError>> {
    with_topic(name, Open(bus))
}
