//! The I/O shell: owns the serial port (opened through `tokio-serial`) and drives a
//! [`LinkCore`], sleeping in `ppoll(2)` on the port between frames.

use std::ffi::CString;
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

/// How often the link looks for the port's path while it is absent (unplugged, or the udev
/// symlink not yet made): one `stat(2)` each, so a replugged MCU's port is opened at most this
/// long after its device node (or symlink) appears.
pub const PORT_PROBE_PERIOD: Duration = Duration::from_millis(50);

/// The serial link: opens the configured port (8N1, no flow control, exclusive, the
/// configured baud), keeps it open, and reopens it after it went away, never giving up.
///
/// Reopening: while the port's path does not exist (a dangling udev symlink counts as
/// absent) the link looks for it every [`PORT_PROBE_PERIOD`] with one `stat(2)` and opens it
/// as soon as it is back, so a replug costs at most that plus the MCU's boot. The exponential
/// backoff (`link.reconnect_backoff_ms` doubling up to `link.reconnect_backoff_max_ms`) is
/// only for a path that exists but cannot be opened (no permission, busy, not a tty), and it
/// starts over when the path comes back after an absence.
///
/// Owned by the real-time thread, which calls [`poll`](Self::poll); that thread must not
/// itself run inside a tokio runtime (the port is registered with one of the link's own, which
/// tokio-serial needs to open it; the waiting is a plain `ppoll`). `Send`: it may be built
/// elsewhere and moved to that thread.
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
    /// The path as a C string, built once so that probing it allocates nothing (`None`: the
    /// path has an interior NUL and is only ever tried with an open).
    probe_path: Option<CString>,
    /// The path was absent at the last look.
    absent: bool,
    /// Next look at the path while a backoff runs (has the port gone meanwhile?).
    next_probe: Instant,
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
            probe_path: CString::new(cfg.port.as_bytes()).ok(),
            absent: false,
            next_probe: Instant::now(),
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
            if self.port.is_none() {
                let now = Instant::now();
                if now >= self.next_open {
                    self.look_and_open();
                } else if now >= self.next_probe {
                    self.probe_during_backoff();
                }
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
                let wake = until.min(self.next_open).min(self.next_probe);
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

    /// Current reconnect delay: the wait before the next open attempt after a failed open of
    /// a port that exists (an absent port is looked for every [`PORT_PROBE_PERIOD`] instead).
    pub fn backoff(&self) -> Duration {
        self.backoff
    }

    /// Whether the port's path was absent at the last look (unplugged).
    pub fn port_absent(&self) -> bool {
        self.absent
    }

    /// Opens the port if its path exists; otherwise looks again in [`PORT_PROBE_PERIOD`].
    /// Allocation-free while the path stays absent (the driver thread ticks through this).
    fn look_and_open(&mut self) {
        if self.path_absent() {
            self.mark_absent();
            return;
        }
        if self.absent {
            // Back after an absence (a replug): open now, with a fresh backoff.
            self.absent = false;
            self.backoff = self.backoff_initial;
            let c = self.core.counters_mut();
            c.port_returns += 1;
            c.port_returned_ns = monotonic_ns();
        }
        self.try_open();
    }

    /// While a backoff runs after a failed open or a lost port: if the path has gone
    /// meanwhile, switch to looking for it (its return then opens at once, not after the
    /// backoff).
    fn probe_during_backoff(&mut self) {
        if self.path_absent() {
            self.mark_absent();
        } else {
            self.next_probe = Instant::now() + PORT_PROBE_PERIOD;
        }
    }

    /// One `stat(2)` of the port's path (following symlinks); counted as a probe when absent.
    fn path_absent(&mut self) -> bool {
        let absent = self
            .probe_path
            .as_deref()
            .is_some_and(|p| matches!(rustix::fs::stat(p), Err(e) if is_absent(e)));
        if absent {
            self.core.counters_mut().port_probes += 1;
        }
        absent
    }

    /// The path is gone: report it once (not per look) and look again soon.
    fn mark_absent(&mut self) {
        if !self.absent {
            self.absent = true;
            self.core.set_error(LinkError::PortNotFound {
                port: self.port_path.clone(),
            });
        }
        self.next_open = Instant::now() + PORT_PROBE_PERIOD;
        self.next_probe = self.next_open;
    }

    fn try_open(&mut self) {
        self.core.counters_mut().open_attempts += 1;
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
            Err(e) => match open_error(&self.port_path, self.baud, &e) {
                // Gone between the look and the open (or a symlink to a vanished node).
                LinkError::PortNotFound { .. } => self.mark_absent(),
                err => {
                    self.core.set_error(err);
                    self.schedule_reopen();
                }
            },
        }
    }

    fn schedule_reopen(&mut self) {
        let now = Instant::now();
        self.next_open = now + self.backoff;
        self.next_probe = now + PORT_PROBE_PERIOD;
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

/// Whether a `stat(2)` error means the path is not there (rather than unreadable, which an
/// open then reports with its own message).
fn is_absent(e: rustix::io::Errno) -> bool {
    e == rustix::io::Errno::NOENT || e == rustix::io::Errno::NOTDIR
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
