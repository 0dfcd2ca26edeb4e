//! The I/O shell: owns the serial port (opened through `tokio-serial`) and drives a
//! [`LinkCore`], sleeping in `ppoll(2)` on the port between frames.

use std::io;
use std::os::fd::{AsRawFd, BorrowedFd};
use std::time::{Duration, Instant};

use pipebot_config::LinkConfig;
use pipebot_msgs::{LinkState, LinkStats};
use pipebot_wire::Message;
use rustix::event::{PollFd, PollFlags, Timespec};
use tokio_serial::{DataBits, FlowControl, Parity, SerialStream, StopBits};

use crate::clock_sync::ClockSync;
use crate::core::{LinkCore, LinkCtx, LinkEvent};
use crate::error::{LinkError, SendError};
use crate::monotonic_ns;

/// Bytes read from the port at most per wake-up (about 10 ms of line time at 1 Mbaud).
pub const RX_CHUNK_LEN: usize = 1024;

/// The serial link: opens the configured port (8N1, no flow control, exclusive, the
/// configured baud), keeps it open, and reopens it with exponential backoff after it went
/// away, never giving up. Owned by the real-time thread, which calls [`poll`](Self::poll);
/// that thread must not itself run inside a tokio runtime (the port is registered with one of
/// the link's own, which tokio-serial needs to open it; the waiting is a plain `ppoll`). `Send`:
/// it may be built elsewhere and moved to that thread.
#[derive(Debug)]
pub struct SerialLink {
    core: LinkCore,
    rt: tokio::runtime::Runtime,
    port: Option<SerialStream>,
    rx: [u8; RX_CHUNK_LEN],
    port_path: String,
    baud: u32,
    backoff_initial: Duration,
    backoff_max: Duration,
    backoff: Duration,
    next_open: Instant,
    pending_loss: Option<String>,
}

impl SerialLink {
    /// A link for `cfg`, in state `Down`; the first [`poll`](Self::poll) opens the port.
    pub fn new(cfg: &LinkConfig) -> Result<Self, LinkError> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .build()
            .map_err(|e| LinkError::Runtime(e.to_string()))?;
        let backoff_initial = Duration::from_millis(cfg.reconnect_backoff_ms.max(1));
        Ok(Self {
            core: LinkCore::new(cfg),
            rt,
            port: None,
            rx: [0; RX_CHUNK_LEN],
            port_path: cfg.port.clone(),
            baud: cfg.baud,
            backoff_initial,
            backoff_max: Duration::from_millis(cfg.reconnect_backoff_max_ms).max(backoff_initial),
            backoff: backoff_initial,
            next_open: Instant::now(),
            pending_loss: None,
        })
    }

    /// Runs the link until bytes arrived and were handled, or until `until`, whichever comes
    /// first (the deadline is met to the µs: `ppoll(2)`). Opens or reopens the port
    /// when due, feeds received bytes to the core (events go to `on_event`, which may queue
    /// messages in [`LinkCtx::outbox`] and stamp samples with [`LinkCtx::clock`]), runs the
    /// handshake and heartbeat timers and writes pending bytes. Returns the bytes received.
    ///
    /// Never fails: a missing or lost port is reported once through `tracing`, in
    /// [`last_error`](Self::last_error) and as [`LinkEvent::Down`], and retried. Allocation-free
    /// on the receive path (one fixed read buffer of [`RX_CHUNK_LEN`] bytes).
    pub fn poll(
        &mut self,
        until: Instant,
        on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>),
    ) -> usize {
        let mut received = 0;
        loop {
            if let Some(detail) = self.pending_loss.take() {
                self.lost(detail, on_event);
            }
            if self.port.is_none() && Instant::now() >= self.next_open {
                self.try_open();
            }
            let timer_ns = self.core.poll(monotonic_ns());
            self.write_pending(on_event);
            if self.core.is_up() {
                self.backoff = self.backoff_initial;
            }
            let now = Instant::now();
            if received > 0 || now >= until {
                return received;
            }
            let Some(port) = self.port.as_mut() else {
                let wake = until.min(self.next_open);
                std::thread::sleep(wake.saturating_duration_since(now));
                continue;
            };
            let to_timer = Duration::from_nanos(timer_ns.saturating_sub(monotonic_ns()));
            let wake = now
                .checked_add(to_timer)
                .map_or(until, |timer| until.min(timer));
            let want_write = !self.core.tx_pending().is_empty();
            match wait(port, want_write, wake) {
                Ok(Ready { readable, writable }) => {
                    if writable {
                        self.write_pending(on_event);
                    }
                    if readable && let Some(port) = self.port.as_mut() {
                        match port.try_read(&mut self.rx) {
                            Ok(0) => self.lost("hangup".to_owned(), on_event),
                            Ok(n) => {
                                let now_ns = monotonic_ns();
                                self.core.receive(&self.rx[..n], now_ns, on_event);
                                received += n;
                            }
                            Err(e) if is_transient(&e) => {}
                            Err(e) => self.lost(e.to_string(), on_event),
                        }
                    }
                }
                Err(e) if is_transient(&e) => {}
                Err(e) => self.lost(e.to_string(), on_event),
            }
        }
    }

    /// Queues a message for the MCU (see [`LinkCore::send`]); it is written by
    /// [`flush`](Self::flush) or the next [`poll`](Self::poll).
    pub fn send(&mut self, msg: impl Into<Message>) -> Result<(), SendError> {
        self.core.send(msg, monotonic_ns())
    }

    /// Writes pending bytes now, without blocking (what the port does not take stays queued).
    /// A write error is reported as [`LinkEvent::Down`] by the next [`poll`](Self::poll).
    pub fn flush(&mut self) {
        if let Err(detail) = self.try_write_all() {
            self.pending_loss = Some(detail);
        }
    }

    /// Reports that the devices are configured (`Configuring` → `Up`).
    pub fn set_configured(&mut self) {
        self.core.set_configured();
    }

    /// Link state.
    pub fn state(&self) -> LinkState {
        self.core.state()
    }

    /// The statistics sample for the bus, stamped now.
    pub fn stats(&self) -> LinkStats {
        self.core.stats(monotonic_ns())
    }

    /// The current problem (port missing, no permission, lost, no hello, version mismatch),
    /// worded for the operator; `None` while the link works.
    pub fn last_error(&self) -> Option<&LinkError> {
        self.core.last_error()
    }

    /// The clock sync (a [`TimeBase`](pipebot_wire::TimeBase)).
    pub fn clock(&self) -> &ClockSync {
        self.core.clock()
    }

    /// The sans-IO core (counters, hello, decoder statistics).
    pub fn core(&self) -> &LinkCore {
        &self.core
    }

    /// Whether the port is open.
    pub fn is_open(&self) -> bool {
        self.port.is_some()
    }

    /// Current reconnect delay: the wait before the next open attempt after a failure.
    pub fn backoff(&self) -> Duration {
        self.backoff
    }

    fn try_open(&mut self) {
        let _guard = self.rt.enter();
        let builder = tokio_serial::new(&self.port_path, self.baud)
            .data_bits(DataBits::Eight)
            .parity(Parity::None)
            .stop_bits(StopBits::One)
            .flow_control(FlowControl::None)
            .exclusive(true);
        match SerialStream::open(&builder) {
            Ok(port) => {
                self.port = Some(port);
                self.core.port_opened(monotonic_ns());
            }
            Err(e) => {
                self.core
                    .set_error(open_error(&self.port_path, self.baud, &e));
                self.schedule_reopen();
            }
        }
    }

    fn schedule_reopen(&mut self) {
        self.next_open = Instant::now() + self.backoff;
        self.backoff = (self.backoff * 2).min(self.backoff_max);
    }

    fn lost(&mut self, detail: String, on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>)) {
        self.port = None;
        let reason = LinkError::PortLost {
            port: self.port_path.clone(),
            detail,
        };
        self.core.port_closed(reason, monotonic_ns(), on_event);
        self.schedule_reopen();
    }

    fn write_pending(&mut self, on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>)) {
        if let Err(detail) = self.try_write_all() {
            self.lost(detail, on_event);
        }
    }

    /// Writes without blocking until done or the port would block.
    fn try_write_all(&mut self) -> Result<(), String> {
        let Some(port) = self.port.as_mut() else {
            return Ok(());
        };
        while !self.core.tx_pending().is_empty() {
            match port.try_write(self.core.tx_pending()) {
                Ok(0) => return Err("write returned 0".to_owned()),
                Ok(n) => self.core.tx_consume(n),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if is_transient(&e) => {}
                Err(e) => return Err(e.to_string()),
            }
        }
        Ok(())
    }
}

/// What the port is ready for after a [`wait`].
struct Ready {
    readable: bool,
    writable: bool,
}

/// Sleeps in one `ppoll(2)` until the port is readable (or hung up, or in error: the read
/// that follows reports it), writable when `want_write`, or `wake` (µs resolution). One
/// system call per wake-up, and the read that follows is the only other one: the port's
/// descriptor is level-triggered here, so nothing has to be drained to `EAGAIN` as with
/// tokio's edge-triggered readiness (measured: a third of the driver thread's CPU went to
/// the runtime's `block_on`, its timer wheel and the extra `epoll_wait`/`read` calls). A
/// signal interrupting the sleep is a spurious wake-up (`Interrupted`, transient).
#[allow(unsafe_code)] // tokio-serial's port is `AsRawFd` only; rustix's poll takes a `BorrowedFd`.
fn wait(port: &SerialStream, want_write: bool, wake: Instant) -> io::Result<Ready> {
    let left = wake.saturating_duration_since(Instant::now());
    let timeout = Timespec {
        tv_sec: left.as_secs().try_into().unwrap_or(i64::MAX),
        tv_nsec: left.subsec_nanos().into(),
    };
    let mut flags = PollFlags::IN;
    if want_write {
        flags |= PollFlags::OUT;
    }
    // SAFETY: the descriptor belongs to `port`, which is borrowed for this whole function and
    // so stays open while `fd` is used; `fd` does not outlive it.
    let fd = unsafe { BorrowedFd::borrow_raw(port.as_raw_fd()) };
    let mut fds = [PollFd::from_borrowed_fd(fd, flags)];
    let n = rustix::event::poll(&mut fds, Some(&timeout))?;
    if n == 0 {
        return Ok(Ready {
            readable: false,
            writable: false,
        });
    }
    let got = fds[0].revents();
    Ok(Ready {
        readable: got.intersects(PollFlags::IN | PollFlags::HUP | PollFlags::ERR),
        writable: want_write && got.contains(PollFlags::OUT),
    })
}

fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted | io::ErrorKind::TimedOut
    )
}

/// The operator's message for a failed open of `port`: not found, no permission, busy, other.
pub fn open_error(port: &str, baud: u32, err: &tokio_serial::Error) -> LinkError {
    match err.kind {
        tokio_serial::ErrorKind::Io(io::ErrorKind::NotFound) => LinkError::PortNotFound {
            port: port.to_owned(),
        },
        tokio_serial::ErrorKind::Io(io::ErrorKind::PermissionDenied) => {
            LinkError::PermissionDenied {
                port: port.to_owned(),
            }
        }
        tokio_serial::ErrorKind::NoDevice => LinkError::PortBusy {
            port: port.to_owned(),
            detail: err.description.clone(),
        },
        _ => LinkError::OpenFailed {
            port: port.to_owned(),
            baud,
            detail: err.description.clone(),
        },
    }
}
