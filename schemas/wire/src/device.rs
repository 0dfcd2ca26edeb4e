//! What the host-side device drivers share with the serial link: a time base that maps MCU
//! time stamps to host time, and a fixed-capacity outbox of messages to send.
//!
//! The drivers (BMI160, range sensor, encoders + L298N) are sans-IO state machines: the link
//! hands each of them the frames addressed to it together with a [`TimeBase`], and they answer
//! with messages pushed to an [`Outbox`], which the link encodes and writes. No driver owns
//! the port, so the whole chain runs back to back on the link's real-time thread.

use crate::Message;

/// Maps MCU time stamps (µs, the header's and the payloads' `u32`s) to host monotonic time.
pub trait TimeBase {
    /// Host CLOCK_MONOTONIC time, ns, of the MCU time stamp `mcu_time_us` (wire form; the
    /// link extends it past the 32-bit wrap relative to the latest frame).
    fn host_ns(&self, mcu_time_us: u32) -> u64;
}

/// A fixed offset between the clocks, in ns; for tests and for a link without clock sync.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FixedOffset {
    /// Host ns at MCU time 0.
    pub host_ns_at_zero: u64,
}

impl TimeBase for FixedOffset {
    fn host_ns(&self, mcu_time_us: u32) -> u64 {
        self.host_ns_at_zero + u64::from(mcu_time_us) * 1_000
    }
}

/// Messages waiting to be sent to the MCU (allocation-free; overflow is counted, never
/// silent).
#[derive(Debug, Clone)]
pub struct Outbox {
    items: [Option<Message>; Self::CAPACITY],
    len: usize,
    overflowed: u64,
}

impl Outbox {
    /// Messages the outbox holds.
    pub const CAPACITY: usize = 32;

    /// An empty outbox.
    pub const fn new() -> Self {
        Self {
            items: [None; Self::CAPACITY],
            len: 0,
            overflowed: 0,
        }
    }

    /// Queues a message; `false` (and counted) if the outbox is full.
    pub fn push(&mut self, msg: impl Into<Message>) -> bool {
        if self.len == Self::CAPACITY {
            self.overflowed += 1;
            return false;
        }
        self.items[self.len] = Some(msg.into());
        self.len += 1;
        true
    }

    /// Messages queued.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Messages refused because the outbox was full, since creation.
    pub fn overflowed(&self) -> u64 {
        self.overflowed
    }

    /// The queued messages in order.
    pub fn iter(&self) -> impl Iterator<Item = &Message> {
        self.items[..self.len].iter().flatten()
    }

    /// Takes the queued messages in order, leaving the outbox empty.
    pub fn drain(&mut self) -> impl Iterator<Item = Message> + '_ {
        let n = self.len;
        self.len = 0;
        self.items[..n].iter_mut().filter_map(Option::take)
    }
}

impl Default for Outbox {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{HelloRequest, ImuStreamStop};

    #[test]
    fn outbox_keeps_order_and_counts_overflow() {
        let mut o = Outbox::new();
        assert!(o.push(HelloRequest));
        assert!(o.push(ImuStreamStop));
        let got: [Message; 2] = [
            Message::HelloRequest(HelloRequest),
            Message::ImuStreamStop(ImuStreamStop),
        ];
        assert!(o.iter().eq(got.iter()));
        assert_eq!(o.drain().count(), 2);
        assert!(o.is_empty());
        for _ in 0..Outbox::CAPACITY {
            assert!(o.push(HelloRequest));
        }
        assert!(!o.push(HelloRequest));
        assert_eq!(o.overflowed(), 1);
        assert_eq!(o.len(), Outbox::CAPACITY);
    }

    #[test]
    fn fixed_offset_maps_us_to_ns() {
        let t = FixedOffset {
            host_ns_at_zero: 5_000,
        };
        assert_eq!(t.host_ns(2), 7_000);
    }
}
