//! Typed subscriber: polled by tools, woken by events in services, with loss accounting.

use std::time::Duration;

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::subscriber::{Subscriber as IoxSubscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use pipebot_msgs::{BusMessage, Topic};

use crate::service::{TopicService, open_event, open_topic};
use crate::{Bus, BusError, Ipc};

/// Publishers whose sequence numbers a subscriber tracks at once; beyond that the one heard
/// from longest ago is forgotten (publishers come and go as components restart).
const TRACKED_PUBLISHERS: usize = 8;

/// The sequence numbers of one publisher port and source: a port that replays a recording
/// carries several sources, and two processes may publish under one source id.
#[derive(Debug, Clone, Copy, Default)]
struct Track {
    /// iceoryx2's system-wide unique id of the publisher port.
    publisher: u128,
    /// `Header::source` of its samples.
    source: u32,
    /// The last sequence number received.
    last: u64,
    /// [`Subscriber::received`] when it was last heard from, to forget the oldest.
    heard: u64,
}

/// Publisher ports whose verdict a trusting subscriber remembers, each kind (trusted, refused);
/// beyond that the oldest verdict is forgotten and judged again if that port sends again.
const REMEMBERED_VERDICTS: usize = 8;

/// How long a refused publisher port stays refused before it is judged again, ns.
const REJUDGE_REFUSED_NS: u64 = 1_000_000_000;

/// The publisher filter of a subscriber that acts only on the daemon's samples
/// ([`Subscriber::only_from_daemon`]).
struct Trust {
    /// The bus, for the list of live daemon processes.
    config: Box<crate::IceoryxConfig>,
    /// Publisher ports judged the daemon's.
    trusted: [u128; REMEMBERED_VERDICTS],
    /// Publisher ports judged foreign (or unknown).
    refused: [u128; REMEMBERED_VERDICTS],
    /// Next slot to overwrite in `trusted` / `refused` (round robin; slots start unused as 0,
    /// which no iceoryx2 id is).
    next_trusted: usize,
    next_refused: usize,
    /// Samples dropped because their publisher was not the daemon's.
    refused_samples: u64,
    /// When each of `refused` was last judged, host monotonic ns.
    refused_at: [u64; REMEMBERED_VERDICTS],
    /// The verdicts behind `refused`, slot for slot.
    refused_why: [crate::daemon::Verdict; REMEMBERED_VERDICTS],
    /// Distinct publisher ports refused.
    refused_publishers: u64,
    /// The creator of the last refused publisher, if known.
    last_refused: Option<crate::daemon::Verdict>,
}

impl Trust {
    /// Why the remembered refused port `id` was refused.
    fn last_refused_of(&self, id: u128) -> crate::daemon::Verdict {
        self.refused
            .iter()
            .position(|&r| r == id)
            .map_or(crate::daemon::Verdict::Unknown, |i| self.refused_why[i])
    }

    /// Whether publisher port `id` of `service` belongs to the daemon; judged once per port
    /// (that first judgement reads the bus's files and allocates), remembered after.
    fn admit<T: BusMessage>(&mut self, service: &TopicService<T>, id: u128) -> bool {
        if self.trusted.contains(&id) {
            return true;
        }
        let now = crate::monotonic_ns();
        let known = self.refused.iter().position(|&r| r == id);
        // A refusal is judged again once a second: a daemon process seen before its mark
        // was readable must not stay refused for good (that would pause the mission until an
        // operator restarted something). A foreign port costs one judgement a second.
        if let Some(i) = known
            && now.saturating_sub(self.refused_at[i]) < REJUDGE_REFUSED_NS
        {
            return false;
        }
        let mut node = None;
        service.dynamic_config().list_publishers(|d| {
            if d.publisher_id.value() == id {
                node = Some(d.node_id);
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        let verdict = match node.as_ref().and_then(crate::daemon::node_pid) {
            Some(pid) => crate::daemon::judge_pid(&self.config, pid),
            None => crate::daemon::Verdict::Unknown,
        };
        if verdict.trusted() {
            if let Some(i) = known {
                self.refused[i] = 0;
            }
            self.trusted[self.next_trusted] = id;
            self.next_trusted = (self.next_trusted + 1) % REMEMBERED_VERDICTS;
            true
        } else {
            let i = known.unwrap_or_else(|| {
                let i = self.next_refused;
                self.next_refused = (i + 1) % REMEMBERED_VERDICTS;
                self.refused_publishers += 1;
                i
            });
            self.refused[i] = id;
            self.refused_why[i] = verdict;
            self.refused_at[i] = now;
            self.last_refused = Some(verdict);
            false
        }
    }
}

/// A received sample, borrowed from shared memory (zero-copy) until dropped.
pub type Received<T> = Sample<Ipc, T, ()>;

/// A subscriber on one pipebot topic.
///
/// Samples lost because this subscriber fell behind (safe overflow drops the oldest) show up
/// as gaps in each publisher's sequence numbers (per iceoryx2 publisher port and source id)
/// and are counted in [`Subscriber::missed`].
pub struct Subscriber<T: BusMessage> {
    port: IoxSubscriber<Ipc, T, ()>,
    listener: Option<Listener<Ipc>>,
    service: TopicService<T>,
    topic: &'static str,
    tracks: [Track; TRACKED_PUBLISHERS],
    tracked: usize,
    received: u64,
    missed: u64,
    trust: Option<Trust>,
}

impl<T: BusMessage> Subscriber<T> {
    pub(crate) fn create(bus: &Bus, topic: &Topic<T>, wakeup: bool) -> Result<Self, BusError> {
        let service = open_topic(bus, topic)?;
        let port = match service.subscriber_builder().create() {
            Ok(p) => p,
            Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers) => {
                return Err(BusError::SubscriberLimit {
                    topic: topic.name.to_owned(),
                    max: service.static_config().max_subscribers(),
                });
            }
            Err(e) => return Err(BusError::iox(format!("subscribe to {}", topic.name), e)),
        };
        let listener = if wakeup {
            let events = open_event(bus, topic)?;
            Some(
                events
                    .listener_builder()
                    .create()
                    .map_err(|e| BusError::iox(format!("listen on {}", topic.name), e))?,
            )
        } else {
            None
        };
        Ok(Self {
            port,
            listener,
            service,
            topic: topic.name,
            tracks: [Track::default(); TRACKED_PUBLISHERS],
            tracked: 0,
            received: 0,
            missed: 0,
            trust: None,
        })
    }

    /// Acts only on samples the daemon published (see [`crate::daemon`]): a sample from any
    /// other publisher port is dropped before [`Subscriber::receive`] returns and counted in
    /// [`Subscriber::refused`]. For every topic whose content can move a wheel.
    pub fn only_from_daemon(mut self, bus: &Bus) -> Self {
        self.trust = Some(Trust {
            config: Box::new(bus.iceoryx2_config().clone()),
            trusted: [0; REMEMBERED_VERDICTS],
            refused: [0; REMEMBERED_VERDICTS],
            next_trusted: 0,
            next_refused: 0,
            refused_samples: 0,
            refused_why: [crate::daemon::Verdict::Unknown; REMEMBERED_VERDICTS],
            refused_at: [0; REMEMBERED_VERDICTS],
            refused_publishers: 0,
            last_refused: None,
        });
        self
    }

    /// Samples dropped because their publisher was not the daemon's (0 without
    /// [`Subscriber::only_from_daemon`]).
    pub fn refused(&self) -> u64 {
        self.trust.as_ref().map_or(0, |t| t.refused_samples)
    }

    /// Distinct publisher ports whose samples were refused.
    pub fn refused_publishers(&self) -> u64 {
        self.trust.as_ref().map_or(0, |t| t.refused_publishers)
    }

    /// The first publisher on this topic that is not the daemon's (judged as
    /// [`Subscriber::only_from_daemon`] judges samples, remembered per port), whether or not it
    /// has sent anything; `None` when every publisher is the daemon's or the filter is off.
    /// Reads the topic's publisher list: for a slow scan (the watchdog's), not a control loop.
    pub fn foreign_publisher(&mut self) -> Option<crate::daemon::Verdict> {
        let trust = self.trust.as_mut()?;
        let mut ids = [0u128; 8];
        let mut n = 0;
        self.service.dynamic_config().list_publishers(|d| {
            if n < ids.len() {
                ids[n] = d.publisher_id.value();
                n += 1;
            }
            CallbackProgression::Continue
        });
        for &id in &ids[..n] {
            if !trust.admit(&self.service, id) {
                return Some(trust.last_refused_of(id));
            }
        }
        None
    }

    /// Who the last refused publisher was (its creator's pid when known).
    pub fn last_refused(&self) -> Option<crate::daemon::Verdict> {
        self.trust.as_ref().and_then(|t| t.last_refused)
    }

    /// The next sample, borrowed from shared memory; `None` when the queue is empty.
    pub fn receive(&mut self) -> Result<Option<Received<T>>, BusError> {
        loop {
            match self.port.receive() {
                Ok(Some(sample)) => {
                    let publisher = sample.header().publisher_id().value();
                    if let Some(trust) = &mut self.trust
                        && !trust.admit(&self.service, publisher)
                    {
                        trust.refused_samples += 1;
                        continue;
                    }
                    let h = *sample.payload().header();
                    self.account(publisher, h.source, h.seq);
                    return Ok(Some(sample));
                }
                Ok(None) => return Ok(None),
                Err(e) => return Err(BusError::iox(format!("receive on {}", self.topic), e)),
            }
        }
    }

    /// The next sample, copied out of shared memory.
    pub fn receive_copy(&mut self) -> Result<Option<T>, BusError> {
        Ok(self.receive()?.map(|s| *s.payload()))
    }

    /// Drains the queue and returns only the newest sample (controllers want the latest state).
    pub fn latest(&mut self) -> Result<Option<T>, BusError> {
        let mut last = None;
        while let Some(s) = self.receive()? {
            last = Some(*s.payload());
        }
        Ok(last)
    }

    /// Blocks until a sample may be there or `timeout` passes (needs
    /// [`Bus::subscriber_with_wakeup`]); consumes the pending wake-ups. Returns whether a
    /// wake-up came.
    pub fn wait(&mut self, timeout: Duration) -> Result<bool, BusError> {
        let Some(listener) = &self.listener else {
            return Err(BusError::BadOption {
                what: "wait on a subscriber",
                value: self.topic.to_owned(),
                reason: "created without wake-up; use Bus::subscriber_with_wakeup".to_owned(),
            });
        };
        let mut woken = false;
        match listener.timed_wait(|_| woken = true, timeout) {
            Ok(_) => Ok(woken),
            // A signal delivered to this thread (a debugger or strace attaching, SIGSTOP and
            // SIGCONT from job control) ends the sleep early: a spurious wake-up, not a fault.
            // It used to fail the component (found with strace: 3 restarts, then the daemon
            // gave up).
            Err(ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(BusError::iox(format!("wait on {}", self.topic), e)),
        }
    }

    /// Consumes pending wake-ups without blocking (after a [`crate::Waiter`] reported this
    /// subscriber, so that its descriptor stops signalling).
    pub fn clear_wakeups(&mut self) {
        if let Some(l) = &self.listener {
            let _ = l.try_wait(|_| {});
        }
    }

    /// The event listener, for attaching to a [`crate::Waiter`].
    pub fn listener(&self) -> Option<&Listener<Ipc>> {
        self.listener.as_ref()
    }

    /// Samples received so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Samples lost before this subscriber read them (sequence gaps).
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// Publishers currently connected to this topic.
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// The topic's service name.
    pub fn topic(&self) -> &'static str {
        self.topic
    }

    fn account(&mut self, publisher: u128, source: u32, seq: u64) {
        self.received = self.received.saturating_add(1);
        let heard = self.received;
        let tracks = &mut self.tracks[..self.tracked];
        if let Some(t) = tracks
            .iter_mut()
            .find(|t| t.publisher == publisher && t.source == source)
        {
            // A smaller number means the source started again (a replay looping), not a loss.
            // The numbers come from another process (or a recording): after u64::MAX only a
            // restart can follow, and the loss count saturates rather than wrap.
            if let Some(next) = t.last.checked_add(1)
                && seq > next
            {
                self.missed = self.missed.saturating_add(seq - next);
            }
            t.last = seq;
            t.heard = heard;
            return;
        }
        // Samples before the first one we saw were history we never asked for.
        let new = Track {
            publisher,
            source,
            last: seq,
            heard,
        };
        if self.tracked < TRACKED_PUBLISHERS {
            self.tracks[self.tracked] = new;
            self.tracked += 1;
        } else if let Some(oldest) = self.tracks.iter_mut().min_by_key(|t| t.heard) {
            *oldest = new;
        }
    }
}
