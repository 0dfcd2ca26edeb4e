//! Sleeping on several topics and a period at once, on iceoryx2's WaitSet.

use std::time::Duration;

use iceoryx2::prelude::*;

use crate::{BusError, Ipc};

/// What woke a [`Waiter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitEvent {
    /// The subscriber attached at this index (attachment order) has a wake-up.
    Topic(usize),
    /// The period elapsed.
    Tick,
}

/// Sleeps until one of the attached subscribers is notified or the tick period elapses.
///
/// The attachments borrow the subscribers' listeners; build the waiter after the
/// subscribers and drop it before them.
pub struct Waiter<'a> {
    waitset: &'a WaitSet<Ipc>,
    guards: Vec<WaitSetGuard<'a, 'a, Ipc>>,
    tick: Option<WaitSetGuard<'a, 'static, Ipc>>,
}

impl<'a> Waiter<'a> {
    /// Creates the iceoryx2 wait set a [`Waiter`] runs on (signal handling stays with the
    /// caller, as for the bus).
    pub fn waitset() -> Result<WaitSet<Ipc>, BusError> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| BusError::iox("create a wait set", e))
    }

    /// A waiter on `waitset` with no attachments.
    pub fn new(waitset: &'a WaitSet<Ipc>) -> Self {
        Self {
            waitset,
            guards: Vec::new(),
            tick: None,
        }
    }

    /// Attaches a subscriber created with wake-up; returns its index in [`WaitEvent::Topic`].
    pub fn attach<T: pipebot_msgs::BusMessage>(
        &mut self,
        sub: &'a crate::Subscriber<T>,
    ) -> Result<usize, BusError> {
        let listener = sub.listener().ok_or_else(|| BusError::BadOption {
            what: "waiter attachment",
            value: sub.topic().to_owned(),
            reason: "subscriber was created without wake-up".to_owned(),
        })?;
        let guard = self
            .waitset
            .attach_notification(listener)
            .map_err(|e| BusError::iox(format!("attach {} to a wait set", sub.topic()), e))?;
        self.guards.push(guard);
        Ok(self.guards.len() - 1)
    }

    /// Adds a periodic tick (heartbeats, shutdown checks, timeouts).
    pub fn tick_every(&mut self, period: Duration) -> Result<(), BusError> {
        let guard = self
            .waitset
            .attach_interval(period)
            .map_err(|e| BusError::iox("attach a tick to a wait set", e))?;
        self.tick = Some(guard);
        Ok(())
    }

    /// Blocks until something happens, then calls `on_event` once per event.
    pub fn wait(&self, mut on_event: impl FnMut(WaitEvent)) -> Result<(), BusError> {
        self.waitset
            .wait_and_process_once(|id| {
                if let Some(t) = &self.tick
                    && id.has_event_from(t)
                {
                    on_event(WaitEvent::Tick);
                }
                for (i, g) in self.guards.iter().enumerate() {
                    if id.has_event_from(g) {
                        on_event(WaitEvent::Topic(i));
                    }
                }
                CallbackProgression::Continue
            })
            .map(|_| ())
            .map_err(|e| BusError::iox("wait", e))
    }
}
