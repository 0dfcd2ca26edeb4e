//! `pipebot-link`: the serial link of pipebot to its MCU (Arduino Mega 2560).
//!
//! * [`LinkCore`]: the sans-IO core. Fed received bytes with the host time, it decodes frames
//!   (`pipebot_wire`), runs the handshake (wait for `Hello`, `HelloRequest` after the
//!   bootloader's 0.5 s, protocol version check, MCU reset detection by boot counter) and the
//!   clock sync (heartbeats), keeps the link statistics, and encodes outgoing messages into a
//!   fixed transmit buffer. Pure and deterministic: unit-tested with synthetic time.
//! * [`ClockSync`]: maps the MCU's µs stamps to host `CLOCK_MONOTONIC` ns (offset and drift
//!   from min-delay heartbeat round trips, least squares; see its module docs). It is the
//!   [`TimeBase`](pipebot_wire::TimeBase) the device drivers stamp their samples with.
//! * [`SerialLink`]: the I/O shell over a port opened with `tokio-serial`. The real-time
//!   thread calls its blocking [`SerialLink::poll`], which sleeps in one `ppoll(2)` until bytes
//!   come or a deadline, so the whole chain costs one wake-up per IMU frame (docs/architecture.md, latency
//!   budget) and two system calls (the poll and the read) before the frame is decoded. It
//!   reopens a lost port forever: an absent path (unplugged) is looked for every
//!   [`PORT_PROBE_PERIOD`] (one `stat(2)`) and opened as soon as it is back; only a path that
//!   exists but cannot be opened is retried with exponential backoff.
//!
//! All times are host `CLOCK_MONOTONIC` in ns ([`monotonic_ns`]) unless a name says µs.
//!
//! # The real-time thread
//!
//! ```no_run
//! use std::time::{Duration, Instant};
//! use pipebot_link::{LinkEvent, SerialLink};
//! use pipebot_wire::{ImuStreamStop, Message, TimeBase};
//!
//! let cfg = pipebot_config::LinkConfig::default();
//! let mut link = SerialLink::new(&cfg).expect("tokio runtime");
//! let period = Duration::from_millis(5);
//! let mut deadline = Instant::now() + period;
//! loop {
//!     link.poll(deadline, &mut |event, ctx| match event {
//!         LinkEvent::Up { hello, reset } => {
//!             // (Re)configure the drivers: they push their requests into ctx.outbox
//!             // (the link itself already sent StatusConfigure and its first heartbeat).
//!             let _ = (hello, reset);
//!             ctx.outbox.push(ImuStreamStop); // e.g. bmi160.configure(ctx.outbox)
//!             ctx.set_configured(); // or later, when the drivers report ready
//!         }
//!         LinkEvent::Frame { frame, host_ns } => match frame.msg {
//!             Message::ImuBurst(_burst) => {
//!                 // bmi160.on_burst(frame, ctx.clock) -> ImuSample stamped via
//!                 // ctx.clock.host_ns(frame.time_us); publish; attitude; controller;
//!                 // motor.on_command(ctx.outbox): the MotorSet leaves in this same wake-up.
//!                 let _ = (host_ns, ctx.clock.host_ns(frame.time_us));
//!             }
//!             _ => { /* sonar, encoders, I²C replies, Status, Nack → their drivers */ }
//!         },
//!         LinkEvent::Down { reason } => {
//!             // Motors are stopped (MCU timeout); drivers drop their state.
//!             let _ = reason;
//!         }
//!     });
//!     if Instant::now() >= deadline {
//!         deadline += period; // control tick without an IMU frame: safety gate, watchdog
//!         let _stats = link.stats(); // publish on pipebot/link at its rate
//!     }
//! }
//! ```
#![deny(unsafe_code)]

mod clock_sync;
mod core;
mod error;
mod serial;

pub use crate::clock_sync::{ClockSync, RoundTrip};
pub use crate::core::{
    HEARTBEAT_BURST, HEARTBEAT_BURST_PERIOD_NS, HELLO_REQUEST_DELAY_NS, HELLO_REQUEST_PERIOD_NS,
    LinkCore, LinkCounters, LinkCtx, LinkEvent, TX_BUFFER_LEN,
};
pub use crate::error::{LinkError, SendError};
pub use crate::serial::{PORT_PROBE_PERIOD, RX_CHUNK_LEN, SerialLink, open_error};

/// Host `CLOCK_MONOTONIC` time, ns (the time base of every bus sample).
pub fn monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    u64::try_from(ts.tv_sec).unwrap_or(0) * 1_000_000_000 + u64::try_from(ts.tv_nsec).unwrap_or(0)
}
