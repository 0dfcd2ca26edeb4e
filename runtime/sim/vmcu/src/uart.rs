//! The MCU's transmit side in simulation time: a bounded transmit buffer, two priorities, and a
//! line that carries one byte per 10 bit times.
//!
//! Timing is decided here, in MCU time, independently of how punctually the host OS wakes the
//! emulation: a frame *starts* on the line at `max(queued, line free)` and occupies it for its
//! wire time. The runner writes each frame to the pty when its start time has come, so the
//! bytes reach the host at the configured baud; a late wake-up delays the write but never
//! changes which frames fit the buffer or when they were stamped.

use std::collections::VecDeque;

use pipebot_wire::{Message, MessageType};

/// Which queue a frame goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Priority {
    /// Answers to the host (heartbeat, I²C, nack, hello): sent before pending stream frames.
    Reply,
    /// Periodic frames.
    Stream,
}

/// A frame waiting for the line.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Queued {
    /// The message; a `HeartbeatReply`'s `mcu_tx_time_us` is filled in at start.
    pub(crate) msg: Message,
    /// Header `time_us` (the MCU time the message's doc names).
    pub(crate) time_us: u32,
    /// When it was queued, simulation µs.
    pub(crate) queued_at: u64,
}

/// The transmit buffer and line.
#[derive(Debug)]
pub(crate) struct Uart {
    us_per_byte: f64,
    capacity: usize,
    line_free: f64,
    reply: VecDeque<Queued>,
    stream: VecDeque<Queued>,
    queued_bytes: usize,
    /// End of the last started ImuBurst on the line (simulation µs).
    imu_done: f64,
}

impl Uart {
    /// A line with `us_per_byte` µs (MCU time) per byte and a buffer of `capacity` bytes.
    pub(crate) fn new(us_per_byte: f64, capacity: usize) -> Self {
        Self {
            us_per_byte,
            capacity,
            line_free: 0.0,
            reply: VecDeque::new(),
            stream: VecDeque::new(),
            queued_bytes: 0,
            imu_done: 0.0,
        }
    }

    /// Drops everything queued (MCU reset); the line is idle from `t`.
    pub(crate) fn clear(&mut self, t: u64) {
        self.reply.clear();
        self.stream.clear();
        self.queued_bytes = 0;
        self.line_free = t as f64;
        self.imu_done = 0.0;
    }

    /// Bytes in the buffer at `t`: queued frames plus the unsent rest of the frame on the line.
    pub(crate) fn occupancy(&self, t: u64) -> usize {
        let in_flight = if self.us_per_byte > 0.0 {
            ((self.line_free - t as f64).max(0.0) / self.us_per_byte).ceil() as usize
        } else {
            0
        };
        self.queued_bytes + in_flight
    }

    /// Queues a frame at `t`; `false` if it does not fit the buffer (dropped whole).
    pub(crate) fn enqueue(&mut self, t: u64, prio: Priority, msg: Message, time_us: u32) -> bool {
        let len = msg.msg_type().wire_len();
        if self.occupancy(t) + len > self.capacity {
            return false;
        }
        self.queued_bytes += len;
        let q = Queued {
            msg,
            time_us,
            queued_at: t,
        };
        match prio {
            Priority::Reply => self.reply.push_back(q),
            Priority::Stream => self.stream.push_back(q),
        }
        true
    }

    /// Whether an ImuBurst is still waiting in the buffer or on the line at `t`.
    pub(crate) fn imu_pending(&self, t: u64) -> bool {
        self.imu_done > t as f64
            || self
                .stream
                .iter()
                .any(|q| q.msg.msg_type() == MessageType::ImuBurst)
    }

    /// When the next queued frame starts on the line (simulation µs), if any is queued.
    pub(crate) fn next_start(&self) -> Option<u64> {
        let head = match (self.reply.front(), self.stream.front()) {
            (Some(a), Some(b)) => a.queued_at.min(b.queued_at),
            (Some(a), None) => a.queued_at,
            (None, Some(b)) => b.queued_at,
            (None, None) => return None,
        };
        Some((head as f64).max(self.line_free).ceil() as u64)
    }

    /// Puts the next frame on the line if it starts at or before `t`; returns it with its start.
    pub(crate) fn start_next(&mut self, t: u64) -> Option<(Queued, u64)> {
        let start = self.next_start()?;
        if start > t {
            return None;
        }
        let from_reply = self.reply.front().is_some_and(|q| q.queued_at <= start);
        let q = if from_reply {
            self.reply.pop_front()
        } else {
            self.stream.pop_front()
        }?;
        let len = q.msg.msg_type().wire_len();
        self.queued_bytes -= len;
        self.line_free = start as f64 + len as f64 * self.us_per_byte;
        if q.msg.msg_type() == MessageType::ImuBurst {
            self.imu_done = self.line_free;
        }
        Some((q, start))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipebot_wire::{HelloRequest, ImuBurst, Nack, NackCode};

    fn imu() -> Message {
        Message::ImuBurst(ImuBurst {
            index: 0,
            missed: 0,
            data: [0; 16],
        })
    }

    fn nack() -> Message {
        Message::Nack(Nack {
            ref_type: 0,
            ref_seq: 0,
            code: NackCode::BadCrc,
            detail: 0,
        })
    }

    #[test]
    fn paces_prioritises_and_overflows() {
        // 10 µs per byte (1 Mbaud), 100-byte buffer.
        let mut u = Uart::new(10.0, 100);
        assert!(u.enqueue(0, Priority::Stream, imu(), 0)); // 35 bytes
        assert!(u.enqueue(0, Priority::Stream, imu(), 0)); // 70
        assert!(!u.enqueue(0, Priority::Stream, imu(), 0), "105 > 100");
        let (_, s0) = u.start_next(0).unwrap();
        assert_eq!(s0, 0);
        assert!(u.start_next(349).is_none(), "line busy for 350 µs");
        assert!(u.imu_pending(349));
        // A reply queued while the line is busy overtakes the pending stream frame.
        assert!(u.enqueue(100, Priority::Reply, nack(), 0));
        let (q, s1) = u.start_next(350).unwrap();
        assert_eq!((q.msg.msg_type(), s1), (MessageType::Nack, 350));
        let (q, s2) = u.start_next(1000).unwrap();
        assert_eq!((q.msg.msg_type(), s2), (MessageType::ImuBurst, 550));
        assert!(u.imu_pending(899) && !u.imu_pending(900));
        assert_eq!(u.occupancy(900), 0);
        assert!(u.next_start().is_none());
        // Unpaced: everything starts at once.
        let mut f = Uart::new(0.0, 64);
        for _ in 0..10 {
            assert!(f.enqueue(5, Priority::Reply, Message::HelloRequest(HelloRequest), 0));
            assert_eq!(f.start_next(5).unwrap().1, 5);
        }
    }
}
