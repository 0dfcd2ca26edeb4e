//! The sans-IO link core: handshake, clock sync, statistics and the transmit buffer.

use pipebot_config::LinkConfig;
use pipebot_msgs::{Header, LinkState, LinkStats};
use pipebot_wire::{
    DecodeError, Decoder, DecoderStats, Direction, Frame, Heartbeat, Hello, HelloRequest, Message,
    MessageType, Outbox, PROTOCOL_VERSION, StatusConfigure, encode,
};

use crate::clock_sync::ClockSync;
use crate::error::{LinkError, SendError};

/// Size of the transmit buffer, bytes (41 ms of line time at 1 Mbaud).
pub const TX_BUFFER_LEN: usize = 4096;
/// Delay after opening the port before the first `HelloRequest`, ns (the Mega's bootloader
/// swallows bytes for about 500 ms after the open resets it).
pub const HELLO_REQUEST_DELAY_NS: u64 = 600_000_000;
/// Period of `HelloRequest`s while waiting for the hello, ns.
pub const HELLO_REQUEST_PERIOD_NS: u64 = 500_000_000;
/// Heartbeats sent at [`HEARTBEAT_BURST_PERIOD_NS`] right after the hello, for a fast first fit.
pub const HEARTBEAT_BURST: u32 = 4;
/// Period of the first heartbeats after the hello, ns.
pub const HEARTBEAT_BURST_PERIOD_NS: u64 = 50_000_000;
/// Shortest heartbeat period whatever the configuration says, ns.
const MIN_HEARTBEAT_PERIOD_NS: u64 = 10_000_000;
/// Heartbeats whose queued byte count is remembered for the line-time correction.
const HEARTBEAT_TRACK: usize = 8;
/// Sequence numbers behind the highest received within which a late (reordered) frame still
/// cancels its counted loss (PROTOCOL.md section 4.2, `SEQ_WINDOW`).
pub const SEQ_WINDOW: u16 = 64;

/// What the link hands to its owner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkEvent<'a> {
    /// The MCU said hello with our protocol version: (re)configure the devices now (the MCU
    /// starts with everything stopped). `reset`: the MCU reset since the previous hello (new
    /// boot counter); all its state (streams, I²C requests in flight) is gone.
    Up {
        /// The hello.
        hello: Hello,
        /// The MCU reset since the previous session or hello.
        reset: bool,
    },
    /// An accepted frame other than `Hello` and `HeartbeatReply` (which the link consumes);
    /// route it by `frame.msg`. `host_ns`: host `CLOCK_MONOTONIC` time of its header stamp, ns.
    Frame {
        /// The frame.
        frame: &'a Frame,
        /// Host time of `frame.time_us`, ns.
        host_ns: u64,
    },
    /// The port went away: treat the motors as stopped (the MCU brakes within 250 ms by
    /// itself) and expect a new [`LinkEvent::Up`] after the reconnect.
    Down {
        /// Why.
        reason: &'a LinkError,
    },
}

/// What an event handler may use: queue messages and map MCU times.
#[derive(Debug)]
pub struct LinkCtx<'a> {
    /// Messages to send; the link encodes them right after the handler returns, in order.
    pub outbox: &'a mut Outbox,
    /// The clock sync, to stamp samples (`TimeBase::host_ns`).
    pub clock: &'a ClockSync,
    /// Host time the bytes of this event were read, ns.
    pub now_ns: u64,
    configured: &'a mut bool,
}

impl LinkCtx<'_> {
    /// Reports that the devices are configured: the link state goes from `Configuring` to `Up`.
    pub fn set_configured(&mut self) {
        *self.configured = true;
    }
}

/// Counters of the link beyond [`LinkStats`], since construction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Garbage runs the decoder dropped before resynchronising at a delimiter (malformed COBS,
    /// oversize, too short, CRC mismatch).
    pub resyncs: u64,
    /// MCU resets seen (a Hello with a new boot counter).
    pub mcu_resets: u64,
    /// MCU frames lost: sequence numbers the MCU used and the host never accepted, whether the
    /// MCU dropped the frame for a full transmit buffer, the line corrupted it or the decoder
    /// rejected it (PROTOCOL.md section 4.2; late frames within `SEQ_WINDOW` are not lost).
    pub seq_lost: u64,
    /// MCU frames that arrived after a frame numbered later (replies overtake stream frames).
    pub seq_late: u64,
    /// MCU frames that repeated a sequence number received just before (within the window).
    pub seq_duplicates: u64,
    /// Jumps of more than `SEQ_WINDOW` numbers backwards without a reset Hello: the count
    /// restarted there (not counted as losses).
    pub seq_discontinuities: u64,
    /// Frames the MCU itself dropped for a full transmit buffer, since its boot, as its latest
    /// `Status` said (`tx_frames_dropped`; 0 after a reset until the next Status). Its growth
    /// is the part of [`seq_lost`](Self::seq_lost) the MCU caused; the rest was lost on the
    /// line or rejected by the host's decoder.
    pub mcu_tx_dropped: u32,
    /// Successful opens of the port after the first.
    pub reconnects: u64,
    /// Frames queued for sending (encoded into the transmit buffer).
    pub frames_tx: u64,
    /// Bytes written to the port.
    pub bytes_tx: u64,
    /// `Nack` frames received (the MCU rejected one of ours).
    pub nacks: u64,
    /// Frames dropped because the transmit buffer was full.
    pub tx_overflows: u64,
    /// Messages dropped because the link was not up.
    pub tx_not_up: u64,
    /// Messages dropped because they could not be encoded.
    pub tx_invalid: u64,
    /// Valid frames ignored while waiting for the hello.
    pub frames_ignored: u64,
    /// Hellos received (valid, any version).
    pub hellos: u64,
    /// `HelloRequest`s sent.
    pub hello_requests: u64,
    /// Heartbeats sent.
    pub heartbeats_tx: u64,
    /// Heartbeat replies used for clock sync.
    pub heartbeat_replies: u64,
    /// Host time of the latest received bytes, ns (0: none yet).
    pub last_rx_ns: u64,
    /// Opens of the port tried (the path existed); a failed one waits out the backoff.
    pub open_attempts: u64,
    /// Looks at the port's path while it was absent (one `stat(2)` each, every
    /// [`PORT_PROBE_PERIOD`](crate::PORT_PROBE_PERIOD)).
    pub port_probes: u64,
    /// Times the port's path came back after it had been found absent (a replug).
    pub port_returns: u64,
    /// Host time the port's path was last seen to come back, ns (0: never).
    pub port_returned_ns: u64,
    /// Host time of the latest successful open of the port, ns (0: never).
    pub opened_ns: u64,
}

/// The receive side's sequence-gap count (PROTOCOL.md section 4.2).
#[derive(Debug, Clone, Copy, Default)]
struct SeqTrack {
    /// One past the highest number received (`None`: nothing since the restart).
    next: Option<u16>,
    /// Bit k: number `next − 1 − k` was received.
    seen: u64,
}

impl SeqTrack {
    fn restart(&mut self) {
        self.next = None;
        self.seen = 0;
    }

    fn on_seq(&mut self, seq: u16, c: &mut LinkCounters) {
        let Some(next) = self.next else {
            self.next = Some(seq.wrapping_add(1));
            self.seen = 1;
            return;
        };
        // Deliberately wrapping: sequence numbers are modulo 65536, the sign tells ahead/behind.
        let d = seq.wrapping_sub(next) as i16;
        if d >= 0 {
            let skipped = d as u16;
            c.seq_lost += u64::from(skipped);
            let shift = u32::from(skipped) + 1;
            self.seen = self.seen.checked_shl(shift).unwrap_or(0) | 1;
            self.next = Some(seq.wrapping_add(1));
        } else if d.unsigned_abs() <= SEQ_WINDOW {
            let bit = 1u64 << (d.unsigned_abs() - 1);
            if self.seen & bit == 0 {
                self.seen |= bit;
                c.seq_lost = c.seq_lost.saturating_sub(1);
                c.seq_late += 1;
            } else {
                c.seq_duplicates += 1;
            }
        } else {
            c.seq_discontinuities += 1;
            self.next = Some(seq.wrapping_add(1));
            self.seen = 1;
        }
    }
}

/// Fixed transmit buffer with the host's sequence counter.
#[derive(Debug, Clone)]
struct Tx {
    buf: [u8; TX_BUFFER_LEN],
    start: usize,
    end: usize,
    seq: u16,
}

impl Tx {
    fn pending(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }

    fn consume(&mut self, n: usize) {
        self.start = (self.start + n).min(self.end);
        if self.start == self.end {
            self.start = 0;
            self.end = 0;
        }
    }

    fn clear(&mut self) {
        self.start = 0;
        self.end = 0;
    }

    /// Encodes `msg` with the next sequence number; returns the bytes now pending.
    fn push(
        &mut self,
        msg: Message,
        now_ns: u64,
        c: &mut LinkCounters,
    ) -> Result<usize, SendError> {
        let needed = msg.msg_type().wire_len();
        if TX_BUFFER_LEN - self.end < needed && self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        let free = TX_BUFFER_LEN - self.end;
        if free < needed {
            c.tx_overflows += 1;
            return Err(SendError::TxFull { needed, free });
        }
        // Header time: the low 32 bits of the host's monotonic µs clock (the MCU ignores it).
        let frame = Frame::new(self.seq, (now_ns / 1000) as u32, msg);
        match encode(&frame, &mut self.buf[self.end..]) {
            Ok(n) => {
                self.end += n;
                self.seq = self.seq.wrapping_add(1);
                c.frames_tx += 1;
                Ok(self.end - self.start)
            }
            Err(e) => {
                c.tx_invalid += 1;
                Err(SendError::Encode(e))
            }
        }
    }
}

#[derive(Debug, Clone)]
struct Settings {
    port: String,
    baud: u32,
    hello_timeout_ns: u64,
    hello_timeout_ms: u64,
    heartbeat_period_ns: Option<u64>,
    status_period_ms: u16,
}

/// Everything but the decoder, so the decoder's callback can borrow it.
#[derive(Debug, Clone)]
struct Inner {
    cfg: Settings,
    state: LinkState,
    clock: ClockSync,
    outbox: Outbox,
    tx: Tx,
    counters: LinkCounters,
    last_error: Option<LinkError>,
    ever_opened: bool,
    next_hello_request_ns: u64,
    hello_deadline_ns: u64,
    no_hello_reported: bool,
    at_open: DecoderStats,
    next_heartbeat_ns: u64,
    burst_left: u32,
    heartbeat_id: u32,
    heartbeat_bytes: [(u32, usize); HEARTBEAT_TRACK],
    heartbeat_slot: usize,
    hello: Option<Hello>,
    rx_seq: SeqTrack,
    rtt_ns: u64,
}

/// The sans-IO core of the serial link: fed received bytes and the time, it decodes frames,
/// runs the handshake and clock sync, and produces the bytes to send.
///
/// Pure and deterministic (all times are host `CLOCK_MONOTONIC` ns passed in), allocation-free
/// after construction on the receive and transmit paths. State machine: `Down` (no port) →
/// [`port_opened`](Self::port_opened) → `Handshake` (wait for a `Hello`; `HelloRequest` after
/// 600 ms, then every 500 ms; after `hello_timeout_ms` one clear error, then keep asking) →
/// `Configuring` ([`LinkEvent::Up`]; the link itself sends `StatusConfigure` from `status_hz`
/// and heartbeats at `heartbeat_hz`) → `Up` once the owner calls
/// [`LinkCtx::set_configured`] / [`set_configured`](Self::set_configured) →
/// [`port_closed`](Self::port_closed) → `Down`.
#[derive(Debug, Clone)]
pub struct LinkCore {
    decoder: Decoder,
    s: Inner,
}

impl LinkCore {
    /// A core for the configured link, in state `Down`.
    pub fn new(cfg: &LinkConfig) -> Self {
        let heartbeat_period_ns = (cfg.heartbeat_hz.is_finite() && cfg.heartbeat_hz > 0.0)
            .then(|| ((1e9 / cfg.heartbeat_hz) as u64).max(MIN_HEARTBEAT_PERIOD_NS));
        let status_period_ms = if cfg.status_hz.is_finite() && cfg.status_hz > 0.0 {
            (1000.0 / cfg.status_hz)
                .round()
                .clamp(1.0, f64::from(u16::MAX)) as u16
        } else {
            0
        };
        Self {
            decoder: Decoder::accepting(Direction::McuToHost),
            s: Inner {
                cfg: Settings {
                    port: cfg.port.clone(),
                    baud: cfg.baud,
                    hello_timeout_ns: cfg.hello_timeout_ms.saturating_mul(1_000_000),
                    hello_timeout_ms: cfg.hello_timeout_ms,
                    heartbeat_period_ns,
                    status_period_ms,
                },
                state: LinkState::Down,
                clock: ClockSync::new(cfg.baud),
                outbox: Outbox::new(),
                tx: Tx {
                    buf: [0; TX_BUFFER_LEN],
                    start: 0,
                    end: 0,
                    seq: 0,
                },
                counters: LinkCounters::default(),
                last_error: None,
                ever_opened: false,
                next_hello_request_ns: u64::MAX,
                hello_deadline_ns: u64::MAX,
                no_hello_reported: false,
                at_open: DecoderStats::default(),
                next_heartbeat_ns: u64::MAX,
                burst_left: 0,
                heartbeat_id: 0,
                heartbeat_bytes: [(u32::MAX, 0); HEARTBEAT_TRACK],
                heartbeat_slot: 0,
                hello: None,
                rx_seq: SeqTrack::default(),
                rtt_ns: 0,
            },
        }
    }

    /// The port was opened at `now_ns`: start the handshake (sequence numbers restart at 0,
    /// clock sync and transmit buffer are cleared). Counts a reconnect after the first open.
    pub fn port_opened(&mut self, now_ns: u64) {
        let s = &mut self.s;
        if s.ever_opened {
            s.counters.reconnects += 1;
        }
        s.ever_opened = true;
        s.counters.opened_ns = now_ns;
        s.state = LinkState::Handshake;
        s.tx.clear();
        s.tx.seq = 0;
        s.outbox.drain().for_each(drop);
        s.clock.reset();
        s.rx_seq.restart();
        s.next_hello_request_ns = now_ns.saturating_add(HELLO_REQUEST_DELAY_NS);
        s.hello_deadline_ns = now_ns.saturating_add(s.cfg.hello_timeout_ns);
        s.no_hello_reported = false;
        s.next_heartbeat_ns = u64::MAX;
        s.last_error = None;
        self.decoder.clear();
        s.at_open = *self.decoder.stats();
        tracing::info!(
            port = %s.cfg.port,
            baud = s.cfg.baud,
            "serial port open; waiting for the MCU's hello"
        );
    }

    /// The port went away (`reason`): state `Down`, pending bytes dropped, error logged once,
    /// and a [`LinkEvent::Down`] handed to `on_event`. No-op when already down.
    pub fn port_closed(
        &mut self,
        reason: LinkError,
        now_ns: u64,
        on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>),
    ) {
        if self.s.state == LinkState::Down {
            return;
        }
        self.s.state = LinkState::Down;
        self.s.tx.clear();
        self.decoder.clear();
        self.s.next_heartbeat_ns = u64::MAX;
        self.s.raise(reason.clone());
        self.s
            .emit(LinkEvent::Down { reason: &reason }, now_ns, on_event);
    }

    /// Feeds bytes read from the port at `now_ns` (the time the read returned); events go to
    /// `on_event`, in order. Ignored while `Down`.
    pub fn receive(
        &mut self,
        bytes: &[u8],
        now_ns: u64,
        on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>),
    ) {
        if self.s.state == LinkState::Down {
            return;
        }
        let s = &mut self.s;
        s.counters.last_rx_ns = now_ns;
        self.decoder
            .push(bytes, |result| s.on_decoded(result, now_ns, on_event));
    }

    /// Runs the timers (`HelloRequest`s, hello timeout, heartbeats) at `now_ns`; returns the
    /// host time of the next timer, ns (`u64::MAX`: none).
    pub fn poll(&mut self, now_ns: u64) -> u64 {
        let stats = *self.decoder.stats();
        self.s.poll(now_ns, &stats)
    }

    /// Queues a message for the MCU: assigns the next sequence number (u16, wrapping, from 0
    /// at each port open) and the header time (low 32 bits of `now_ns` in µs), and encodes it
    /// into the transmit buffer. Only while `Configuring` or `Up`; a full buffer drops the
    /// frame whole. Errors are also counted in [`counters`](Self::counters).
    pub fn send(&mut self, msg: impl Into<Message>, now_ns: u64) -> Result<(), SendError> {
        self.s.send(msg.into(), now_ns)
    }

    /// Encoded bytes waiting to be written to the port.
    pub fn tx_pending(&self) -> &[u8] {
        self.s.tx.pending()
    }

    /// Marks the first `n` pending bytes as written.
    pub fn tx_consume(&mut self, n: usize) {
        let n = n.min(self.s.tx.pending().len());
        self.s.tx.consume(n);
        self.s.counters.bytes_tx += n as u64;
    }

    /// Reports that the devices are configured: `Configuring` → `Up`.
    pub fn set_configured(&mut self) {
        if self.s.state == LinkState::Configuring {
            self.s.state = LinkState::Up;
        }
    }

    /// Link state.
    pub fn state(&self) -> LinkState {
        self.s.state
    }

    /// Whether messages may be sent (`Configuring` or `Up`).
    pub fn is_up(&self) -> bool {
        self.s.is_up()
    }

    /// The clock sync (a [`TimeBase`](pipebot_wire::TimeBase)).
    pub fn clock(&self) -> &ClockSync {
        &self.s.clock
    }

    /// The latest accepted hello.
    pub fn hello(&self) -> Option<&Hello> {
        self.s.hello.as_ref()
    }

    /// The configured port path.
    pub fn port(&self) -> &str {
        &self.s.cfg.port
    }

    /// The current problem, if any (cleared when the port opens and when the MCU says hello).
    pub fn last_error(&self) -> Option<&LinkError> {
        self.s.last_error.as_ref()
    }

    /// Records a problem found by the I/O layer (e.g. the port cannot be opened); logs it with
    /// `tracing::error` only if it differs from the current one (once per change, not per
    /// retry). Returns whether it was logged.
    pub fn set_error(&mut self, err: LinkError) -> bool {
        self.s.raise(err)
    }

    /// The link's own counters.
    pub fn counters(&self) -> &LinkCounters {
        &self.s.counters
    }

    /// The counters, for the I/O shell's port watch.
    pub(crate) fn counters_mut(&mut self) -> &mut LinkCounters {
        &mut self.s.counters
    }

    /// The decoder's counters (every rejection category).
    pub fn decoder_stats(&self) -> &DecoderStats {
        self.decoder.stats()
    }

    /// The statistics sample for the bus, stamped `now_ns`.
    ///
    /// `frames_tx` counts frames queued, `bytes_tx` bytes written.
    pub fn stats(&self, now_ns: u64) -> LinkStats {
        let d = self.decoder.stats();
        let s = &self.s;
        let c = &s.counters;
        LinkStats {
            header: Header {
                stamp_ns: now_ns,
                ..Header::default()
            },
            frames_ok: d.frames,
            crc_errors: d.crc_errors,
            length_errors: d.length_errors,
            cobs_errors: d.cobs_errors,
            oversize_errors: d.oversize_errors,
            version_errors: d.bad_version,
            unknown_types: d.unknown_type,
            resyncs: c.resyncs,
            mcu_resets: c.mcu_resets,
            reconnects: c.reconnects,
            bytes_rx: d.bytes,
            bytes_tx: c.bytes_tx,
            frames_tx: c.frames_tx,
            nacks: c.nacks,
            clock_offset_ns: s.clock.offset_ns(),
            clock_drift_ppb: s.clock.drift_ppb(),
            rtt_ns: s.rtt_ns,
            boot_counter: s.hello.map_or(0, |h| h.boot_count),
            state: s.state.into(),
            reserved: [0; 3],
            invalid_fields: d.invalid_field,
            seq_lost: c.seq_lost,
            seq_late: c.seq_late,
            seq_duplicates: c.seq_duplicates,
            seq_discontinuities: c.seq_discontinuities,
            mcu_tx_dropped: u64::from(c.mcu_tx_dropped),
        }
    }
}

impl Inner {
    fn is_up(&self) -> bool {
        matches!(self.state, LinkState::Configuring | LinkState::Up)
    }

    fn raise(&mut self, err: LinkError) -> bool {
        if self.last_error.as_ref() == Some(&err) {
            return false;
        }
        tracing::error!("{err}");
        self.last_error = Some(err);
        true
    }

    fn send(&mut self, msg: Message, now_ns: u64) -> Result<(), SendError> {
        if !self.is_up() {
            self.counters.tx_not_up += 1;
            return Err(SendError::NotUp(self.state));
        }
        self.tx.push(msg, now_ns, &mut self.counters).map(drop)
    }

    fn emit(
        &mut self,
        event: LinkEvent<'_>,
        now_ns: u64,
        on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>),
    ) {
        let mut configured = false;
        let mut ctx = LinkCtx {
            outbox: &mut self.outbox,
            clock: &self.clock,
            now_ns,
            configured: &mut configured,
        };
        on_event(event, &mut ctx);
        if configured && self.state == LinkState::Configuring {
            self.state = LinkState::Up;
        }
        for msg in self.outbox.drain() {
            if !matches!(self.state, LinkState::Configuring | LinkState::Up) {
                self.counters.tx_not_up += 1;
                continue;
            }
            if let Err(e) = self.tx.push(msg, now_ns, &mut self.counters) {
                tracing::debug!(error = %e, msg = msg.msg_type().name(), "not sent");
            }
        }
    }

    fn on_decoded(
        &mut self,
        result: Result<Frame, DecodeError>,
        now_ns: u64,
        on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>),
    ) {
        let frame = match result {
            Ok(frame) => frame,
            Err(e) => {
                match e {
                    DecodeError::Cobs
                    | DecodeError::Oversize
                    | DecodeError::TooShort { .. }
                    | DecodeError::Crc { .. } => self.counters.resyncs += 1,
                    DecodeError::BadVersion { version, .. } => {
                        self.raise(LinkError::VersionMismatch {
                            mcu: version,
                            host: PROTOCOL_VERSION,
                        });
                    }
                    _ => {}
                }
                tracing::debug!(error = %e, "dropped a received frame");
                return;
            }
        };
        // A Hello of a new boot restarts the numbering (seq 0): no gap across a reset.
        if let Message::Hello(h) = frame.msg
            && self.is_reset(&h)
        {
            self.rx_seq.restart();
        }
        self.rx_seq.on_seq(frame.seq, &mut self.counters);
        match frame.msg {
            Message::Hello(hello) => self.on_hello(&frame, hello, now_ns, on_event),
            _ if !self.is_up() => self.counters.frames_ignored += 1,
            Message::HeartbeatReply(reply) => {
                self.clock.on_frame(frame.time_us, now_ns);
                let out_bytes = self
                    .heartbeat_bytes
                    .iter()
                    .find(|(id, _)| *id == reply.id)
                    .map_or(MessageType::Heartbeat.wire_len(), |&(_, n)| n);
                if let Some(rt) = self.clock.on_heartbeat_reply(&reply, now_ns, out_bytes) {
                    self.rtt_ns = rt.rtt_ns;
                    self.counters.heartbeat_replies += 1;
                }
            }
            msg => {
                if let Message::Status(st) = msg {
                    self.counters.mcu_tx_dropped = st.tx_frames_dropped;
                }
                if let Message::Nack(nack) = msg {
                    self.counters.nacks += 1;
                    tracing::debug!(?nack, "the MCU rejected a frame");
                }
                let host_ns = self.clock.on_frame(frame.time_us, now_ns);
                self.emit(
                    LinkEvent::Frame {
                        frame: &frame,
                        host_ns,
                    },
                    now_ns,
                    on_event,
                );
            }
        }
    }

    /// Whether `hello` means the MCU reset (PROTOCOL.md section 8.1 step 4): its boot counter
    /// differs from the last one seen. The boot counter alone decides, whatever the capabilities,
    /// the time stamp or whether the hello was asked for: a hello with the same boot counter is
    /// a repeat of the same boot (e.g. the MCU's own repeat crossing our first frame).
    fn is_reset(&self, hello: &Hello) -> bool {
        hello.protocol_version == PROTOCOL_VERSION
            && self
                .hello
                .is_some_and(|prev| prev.boot_count != hello.boot_count)
    }

    fn on_hello(
        &mut self,
        frame: &Frame,
        hello: Hello,
        now_ns: u64,
        on_event: &mut dyn FnMut(LinkEvent<'_>, &mut LinkCtx<'_>),
    ) {
        self.counters.hellos += 1;
        if hello.protocol_version != PROTOCOL_VERSION {
            self.raise(LinkError::VersionMismatch {
                mcu: hello.protocol_version,
                host: PROTOCOL_VERSION,
            });
            return;
        }
        let reset = self.is_reset(&hello);
        if self.is_up() && !reset {
            // A repeated hello of the same boot (the answer to a late HelloRequest, or the
            // MCU's own repeat before it saw our first frame): nothing changed.
            self.clock.on_frame(frame.time_us, now_ns);
            self.hello = Some(hello);
            return;
        }
        if reset {
            self.counters.mcu_resets += 1;
            tracing::warn!(
                port = %self.cfg.port,
                boot_count = hello.boot_count,
                reset_cause = format_args!("{:#04x}", hello.reset_cause.0),
                "the MCU reset; reconfiguring"
            );
            self.clock.reset();
            self.counters.mcu_tx_dropped = 0;
        }
        self.clock.on_frame(frame.time_us, now_ns);
        self.hello = Some(hello);
        self.state = LinkState::Configuring;
        self.last_error = None;
        tracing::info!(
            port = %self.cfg.port,
            firmware = %String::from_utf8_lossy(hello.firmware_id_bytes()),
            protocol = hello.protocol_version,
            boot_count = hello.boot_count,
            capabilities = format_args!("{:#06x}", hello.capabilities.0),
            reset_cause = format_args!("{:#04x}", hello.reset_cause.0),
            "MCU up"
        );
        // The link's own configuration: status rate, then clock sync at once.
        let status = StatusConfigure {
            period_ms: self.cfg.status_period_ms,
        };
        if let Err(e) = self.send(status.into(), now_ns) {
            tracing::warn!(error = %e, "cannot send StatusConfigure");
        }
        self.burst_left = HEARTBEAT_BURST;
        self.next_heartbeat_ns = now_ns;
        if self.cfg.heartbeat_period_ns.is_some() {
            self.send_heartbeat(now_ns);
        }
        self.emit(LinkEvent::Up { hello, reset }, now_ns, on_event);
    }

    fn send_heartbeat(&mut self, now_ns: u64) {
        let Some(period) = self.cfg.heartbeat_period_ns else {
            self.next_heartbeat_ns = u64::MAX;
            return;
        };
        let id = self.heartbeat_id;
        self.heartbeat_id = self.heartbeat_id.wrapping_add(1);
        let hb = Heartbeat {
            id,
            host_time_us: now_ns / 1000,
        };
        match self.tx.push(hb.into(), now_ns, &mut self.counters) {
            Ok(pending) => {
                self.heartbeat_bytes[self.heartbeat_slot] = (id, pending);
                self.heartbeat_slot = (self.heartbeat_slot + 1) % HEARTBEAT_TRACK;
                self.counters.heartbeats_tx += 1;
            }
            Err(e) => tracing::debug!(error = %e, "heartbeat not sent"),
        }
        let step = if self.burst_left > 0 {
            self.burst_left -= 1;
            HEARTBEAT_BURST_PERIOD_NS.min(period)
        } else {
            period
        };
        self.next_heartbeat_ns = now_ns.saturating_add(step);
    }

    fn poll(&mut self, now_ns: u64, decoder: &DecoderStats) -> u64 {
        match self.state {
            LinkState::Down => u64::MAX,
            LinkState::Handshake => {
                if now_ns >= self.next_hello_request_ns {
                    if self
                        .tx
                        .push(HelloRequest.into(), now_ns, &mut self.counters)
                        .is_ok()
                    {
                        self.counters.hello_requests += 1;
                    }
                    self.next_hello_request_ns = now_ns.saturating_add(HELLO_REQUEST_PERIOD_NS);
                }
                if !self.no_hello_reported && now_ns >= self.hello_deadline_ns {
                    self.no_hello_reported = true;
                    let err = LinkError::NoHello {
                        port: self.cfg.port.clone(),
                        timeout_ms: self.cfg.hello_timeout_ms,
                        baud: self.cfg.baud,
                        bytes_rx: decoder.bytes - self.at_open.bytes,
                        frames_ok: decoder.frames - self.at_open.frames,
                        rejected: decoder.rejected() - self.at_open.rejected(),
                    };
                    // A version mismatch found meanwhile is the better explanation.
                    if !matches!(self.last_error, Some(LinkError::VersionMismatch { .. })) {
                        self.raise(err);
                    }
                }
                let timeout = if self.no_hello_reported {
                    u64::MAX
                } else {
                    self.hello_deadline_ns
                };
                self.next_hello_request_ns.min(timeout)
            }
            LinkState::Configuring | LinkState::Up => {
                if now_ns >= self.next_heartbeat_ns {
                    self.send_heartbeat(now_ns);
                }
                self.next_heartbeat_ns
            }
        }
    }
}

#[cfg(test)]
mod tests;
