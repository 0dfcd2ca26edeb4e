//! Unit tests of the sans-IO core with synthetic time.

use super::*;
use crate::clock_sync::tests::{McuModel, Rng};
use pipebot_wire::{
    Capabilities, HeartbeatReply, ImuBurst, MotorCommand, MotorMode, MotorSet, Nack, NackCode,
    ResetCause, TimeBase, encode_to_buf,
};

const MS: u64 = 1_000_000;
const T0: u64 = 1_000_000 * MS; // host time of the port open: 1000 s

#[derive(Debug, Clone, PartialEq)]
enum Rec {
    Up { boot: u32, reset: bool },
    Frame { frame: Frame, host_ns: u64 },
    Down(String),
}

fn config() -> LinkConfig {
    LinkConfig {
        port: "/dev/test-mcu".to_owned(),
        baud: 1_000_000,
        hello_timeout_ms: 2_000,
        reconnect_backoff_ms: 50,
        reconnect_backoff_max_ms: 400,
        heartbeat_hz: 5.0,
        status_hz: 20.0,
    }
}

struct H {
    core: LinkCore,
    events: Vec<Rec>,
    host_rx: Decoder,
    configure_on_up: bool,
}

impl H {
    fn new() -> Self {
        Self {
            core: LinkCore::new(&config()),
            events: Vec::new(),
            host_rx: Decoder::accepting(Direction::HostToMcu),
            configure_on_up: true,
        }
    }

    fn open(mut self, now: u64) -> Self {
        self.core.port_opened(now);
        self
    }

    fn feed(&mut self, bytes: &[u8], now: u64) {
        let events = &mut self.events;
        let configure = self.configure_on_up;
        self.core.receive(bytes, now, &mut |ev, ctx| {
            events.push(match ev {
                LinkEvent::Up { hello, reset } => {
                    if configure {
                        ctx.set_configured();
                    }
                    Rec::Up {
                        boot: hello.boot_count,
                        reset,
                    }
                }
                LinkEvent::Frame { frame, host_ns } => Rec::Frame {
                    frame: *frame,
                    host_ns,
                },
                LinkEvent::Down { reason } => Rec::Down(reason.to_string()),
            });
        });
    }

    fn feed_msg(&mut self, seq: u16, time_us: u32, msg: impl Into<Message>, now: u64) {
        let buf = encode_to_buf(&Frame::new(seq, time_us, msg)).unwrap();
        self.feed(&buf, now);
    }

    /// Takes and decodes everything the core queued for the MCU.
    fn sent(&mut self) -> Vec<Frame> {
        let bytes = self.core.tx_pending().to_vec();
        self.core.tx_consume(bytes.len());
        let mut out = Vec::new();
        self.host_rx.push(&bytes, |r| out.extend(r.ok()));
        out
    }

    fn close(&mut self, now: u64) {
        let events = &mut self.events;
        self.core.port_closed(
            LinkError::PortLost {
                port: "/dev/test-mcu".to_owned(),
                detail: "Input/output error (os error 5)".to_owned(),
            },
            now,
            &mut |ev, _| {
                if let LinkEvent::Down { reason } = ev {
                    events.push(Rec::Down(reason.to_string()));
                }
            },
        );
    }
}

fn hello(boot: u32) -> Hello {
    Hello {
        protocol_version: PROTOCOL_VERSION,
        firmware_id: *b"pbm-1.0\0",
        boot_count: boot,
        capabilities: Capabilities::PERSISTENT_BOOT_COUNT,
        reset_cause: ResetCause::EXTERNAL,
    }
}

/// COBS-encodes `raw` between two delimiters (for hand-made malformed frames).
fn cobs_frame(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8, 0];
    let mut code_at = 1;
    for &b in raw {
        if b == 0 {
            out[code_at] = (out.len() - code_at) as u8;
            code_at = out.len();
            out.push(0);
        } else {
            out.push(b);
        }
    }
    out[code_at] = (out.len() - code_at) as u8;
    out.push(0);
    out
}

fn types(frames: &[Frame]) -> Vec<MessageType> {
    frames.iter().map(Frame::msg_type).collect()
}

#[test]
fn hello_request_only_after_the_bootloader_window_then_every_500ms() {
    let mut h = H::new().open(T0);
    assert_eq!(h.core.state(), LinkState::Handshake);
    for t in (0..600).step_by(50) {
        assert_eq!(h.core.poll(T0 + t * MS), T0 + 600 * MS);
        assert!(h.sent().is_empty(), "sent something at {t} ms");
    }
    assert_eq!(h.core.poll(T0 + 600 * MS), T0 + 1100 * MS);
    assert_eq!(types(&h.sent()), [MessageType::HelloRequest]);
    h.core.poll(T0 + 1000 * MS);
    assert!(h.sent().is_empty());
    h.core.poll(T0 + 1100 * MS);
    assert_eq!(types(&h.sent()), [MessageType::HelloRequest]);
    // Nothing else may be sent before the hello (configuration would go to the bootloader).
    assert_eq!(
        h.core
            .send(StatusConfigure { period_ms: 1 }, T0 + 1200 * MS),
        Err(SendError::NotUp(LinkState::Handshake))
    );
    assert!(h.sent().is_empty());
    assert_eq!(h.core.counters().tx_not_up, 1);
    // First sequence number after the open is 0.
    let mut h = H::new().open(T0);
    h.core.poll(T0 + 600 * MS);
    assert_eq!(h.sent()[0].seq, 0);
}

#[test]
fn no_hello_gives_one_clear_error_and_keeps_asking() {
    let mut h = H::new().open(T0);
    h.feed(&[0x55; 40], T0 + 10 * MS); // bootloader noise
    let mut t = T0;
    while t < T0 + 1990 * MS {
        h.core.poll(t);
        t += 10 * MS;
    }
    assert_eq!(h.core.last_error(), None);
    h.core.poll(T0 + 2000 * MS);
    let err = h
        .core
        .last_error()
        .expect("error after the timeout")
        .to_string();
    assert!(
        err.starts_with(
            "no hello from the MCU on /dev/test-mcu within 2000 ms (wrong baud? firmware not flashed?)"
        ),
        "{err}"
    );
    assert!(err.contains("40 bytes received"), "{err}");
    assert_eq!(h.core.state(), LinkState::Handshake);
    // Once per state change: the same error again is not logged again.
    let same = h.core.last_error().unwrap().clone();
    assert!(!h.core.set_error(same));
    // Still asking.
    h.sent();
    h.core.poll(T0 + 5000 * MS);
    assert_eq!(types(&h.sent()), [MessageType::HelloRequest]);
    // A late hello still brings the link up and clears the error.
    h.feed_msg(0, 9_000_000, hello(3), T0 + 5100 * MS);
    assert_eq!(
        h.events,
        [Rec::Up {
            boot: 3,
            reset: false
        }]
    );
    assert_eq!(h.core.last_error(), None);
}

#[test]
fn hello_brings_the_link_up_and_starts_clock_sync() {
    let mut h = H::new().open(T0);
    h.configure_on_up = false;
    h.feed_msg(0, 1_523_000, hello(42), T0 + 700 * MS);
    assert_eq!(
        h.events,
        [Rec::Up {
            boot: 42,
            reset: false
        }]
    );
    assert_eq!(h.core.state(), LinkState::Configuring);
    assert_eq!(h.core.hello().unwrap().boot_count, 42);
    let sent = h.sent();
    assert_eq!(
        types(&sent),
        [MessageType::StatusConfigure, MessageType::Heartbeat]
    );
    assert_eq!(
        sent[0].msg,
        Message::StatusConfigure(StatusConfigure { period_ms: 50 })
    );
    assert_eq!(sent[1].time_us, ((T0 + 700 * MS) / 1000) as u32);
    // Burst of heartbeats at 50 ms, then 5 Hz.
    let mut hb_times = Vec::new();
    let mut t = T0 + 700 * MS;
    while t <= T0 + 1700 * MS {
        h.core.poll(t);
        for f in h.sent() {
            if let Message::Heartbeat(hb) = f.msg {
                hb_times.push(hb.host_time_us / 1000 - (T0 + 700 * MS) / MS);
            }
        }
        t += MS;
    }
    assert_eq!(hb_times, [50, 100, 150, 200, 400, 600, 800, 1000]);
    h.core.set_configured();
    assert_eq!(h.core.state(), LinkState::Up);
    let stats = h.core.stats(t);
    assert_eq!(stats.state.get(), Some(LinkState::Up));
    assert_eq!(stats.boot_counter, 42);
    assert_eq!(stats.frames_ok, 1);
    assert_eq!(stats.frames_tx, 10);
}

#[test]
fn version_mismatch_names_both_versions_and_does_not_configure() {
    // Header version 1 (the firmware before the host's update): the decoder drops it (CRC
    // valid), the link explains why.
    let mut h = H::new().open(T0);
    let mut frame = Frame::new(0, 1_000_000, hello(1));
    frame.version = 1;
    h.feed(&encode_to_buf(&frame).unwrap(), T0 + 700 * MS);
    let err = h.core.last_error().unwrap().to_string();
    assert!(
        err.contains("protocol version 1")
            && err.contains(&format!("this host speaks {PROTOCOL_VERSION}")),
        "{err}"
    );
    assert!(h.events.is_empty());
    assert_eq!(h.core.state(), LinkState::Handshake);
    assert_eq!(h.core.stats(T0).version_errors, 1);
    // The hello timeout does not overwrite the better explanation.
    h.core.poll(T0 + 2500 * MS);
    assert!(matches!(
        h.core.last_error(),
        Some(LinkError::VersionMismatch {
            mcu: 1,
            host: PROTOCOL_VERSION
        })
    ));
    assert!(
        types(&h.sent())
            .iter()
            .all(|t| *t == MessageType::HelloRequest)
    );

    // A newer payload version inside a frame of this host's version (a firmware ahead).
    let mut h = H::new().open(T0);
    let mut ahead = hello(1);
    ahead.protocol_version = PROTOCOL_VERSION + 1;
    h.feed_msg(0, 1_000_000, ahead, T0 + 700 * MS);
    assert_eq!(
        h.core.last_error(),
        Some(&LinkError::VersionMismatch {
            mcu: PROTOCOL_VERSION + 1,
            host: PROTOCOL_VERSION
        })
    );
    assert!(h.events.is_empty());
    assert_eq!(h.core.state(), LinkState::Handshake);
    assert!(h.sent().is_empty());
}

#[test]
fn new_boot_counter_is_a_reset_same_counter_is_not() {
    let mut h = H::new().open(T0);
    h.feed_msg(0, 1_500_000, hello(7), T0 + 700 * MS);
    h.feed_msg(
        1,
        1_600_000,
        ImuBurst {
            index: 0,
            missed: 0,
            data: [0; 16],
        },
        T0 + 800 * MS,
    );
    // Answer to a HelloRequest: same boot counter, clock continues.
    h.feed_msg(2, 1_700_000, hello(7), T0 + 900 * MS);
    assert_eq!(h.core.counters().mcu_resets, 0);
    assert_eq!(h.events.len(), 2);
    assert_eq!(h.core.state(), LinkState::Up);
    h.sent();
    // Reset while up: new boot counter, clock restarted.
    h.feed_msg(0, 1_400_000, hello(8), T0 + 3000 * MS);
    assert_eq!(
        h.events[2],
        Rec::Up {
            boot: 8,
            reset: true
        }
    );
    assert_eq!(h.core.counters().mcu_resets, 1);
    assert_eq!(h.core.stats(T0).mcu_resets, 1);
    assert_eq!(h.core.stats(T0).boot_counter, 8);
    // Clock extension and sync restarted with the new boot.
    assert_eq!(h.core.clock().latest_mcu_us(), Some(1_400_000));
    assert!(!h.core.clock().is_synced());
    // Reconfigured: StatusConfigure and a heartbeat again.
    assert_eq!(
        types(&h.sent()),
        [MessageType::StatusConfigure, MessageType::Heartbeat]
    );
}

/// PROTOCOL.md 8.1 step 4 (version 2): the boot counter alone tells a reset from a repeat,
/// with or without `PERSISTENT_BOOT_COUNT`; neither the stamp nor being unsolicited does.
#[test]
fn without_persistent_boot_counter_the_boot_id_alone_decides() {
    let mut h = H::new().open(T0);
    let random_boot = |id| {
        let mut h = hello(id);
        h.capabilities = Capabilities::empty();
        h
    };
    h.feed_msg(0, 1_500_000, random_boot(0x5EED_0001), T0 + 700 * MS);
    h.feed_msg(
        1,
        30_000_000,
        Nack {
            ref_type: 0x8A,
            ref_seq: 3,
            code: NackCode::BadArgument,
            detail: 0,
        },
        T0 + 29_000 * MS,
    );
    // An unsolicited hello of the same boot stamped before the latest frame (it was queued
    // before the Nack's frame was): a repeat, not a reset.
    h.feed_msg(2, 29_990_000, random_boot(0x5EED_0001), T0 + 29_100 * MS);
    assert_eq!(h.core.counters().mcu_resets, 0);
    assert_eq!(h.events.len(), 2, "{:?}", h.events);
    // Another boot id, though the stamp moved forward: a reset.
    h.feed_msg(0, 40_000_000, random_boot(0x5EED_0002), T0 + 40_000 * MS);
    assert_eq!(h.core.counters().mcu_resets, 1);
    assert_eq!(
        h.events.last(),
        Some(&Rec::Up {
            boot: 0x5EED_0002,
            reset: true
        })
    );
}

/// PROTOCOL.md 8.1 steps 2 and 4: the MCU's own Hello repeat that crossed the host's first
/// frames on the line does not restart the configuration.
#[test]
fn a_repeated_hello_crossing_the_first_frame_does_not_reconfigure() {
    for caps in [Capabilities::PERSISTENT_BOOT_COUNT, Capabilities::empty()] {
        let mut h = H::new().open(T0);
        h.configure_on_up = false;
        let mut first = hello(9);
        first.capabilities = caps;
        h.feed_msg(0, 1_000_000, first, T0 + 700 * MS);
        assert_eq!(h.core.state(), LinkState::Configuring);
        // Our StatusConfigure and first heartbeat are on their way; the MCU has not seen them
        // yet and repeats its hello 1 s after the first.
        let configured = h.sent();
        assert_eq!(
            types(&configured),
            [MessageType::StatusConfigure, MessageType::Heartbeat]
        );
        h.feed_msg(1, 2_000_000, first, T0 + 1_700 * MS);
        assert_eq!(h.events.len(), 1, "{caps:?}: {:?}", h.events);
        assert_eq!(h.core.state(), LinkState::Configuring, "{caps:?}");
        assert_eq!(h.core.counters().mcu_resets, 0);
        assert!(h.sent().is_empty(), "{caps:?}: nothing sent again");
        assert_eq!(h.core.counters().seq_lost, 0);
    }
}

fn burst(index: u16) -> ImuBurst {
    ImuBurst {
        index,
        missed: 0,
        data: [0; 16],
    }
}

/// PROTOCOL.md 4.2 (version 2): every sequence number the MCU used and the host did not accept
/// is counted once; late frames within the window cancel their loss; a reset restarts.
#[test]
fn sequence_gaps_count_lost_frames_exactly_with_reordering() {
    let mut h = H::new().open(T0);
    let t = |ms: u64| T0 + 700 * MS + ms * MS;
    h.feed_msg(0, 1_000_000, hello(3), t(0));
    // 1, 2 arrive; 3 and 4 were dropped by the MCU (buffer full); 5 arrives.
    for (i, seq) in [1u16, 2, 5].into_iter().enumerate() {
        h.feed_msg(seq, 1_000_100 + i as u32, burst(seq), t(1));
    }
    assert_eq!(h.core.counters().seq_lost, 2);
    // A reply overtook stream frames 6..=8 numbered before it: 9 first, then 6, 7, 8.
    for seq in [9u16, 6, 7, 8] {
        h.feed_msg(seq, 1_000_200, burst(seq), t(2));
    }
    assert_eq!(h.core.counters().seq_lost, 2, "late frames are not lost");
    assert_eq!(h.core.counters().seq_late, 3);
    // A duplicate changes nothing but its own counter.
    h.feed_msg(7, 1_000_200, burst(7), t(2));
    assert_eq!(h.core.counters().seq_duplicates, 1);
    assert_eq!(h.core.counters().seq_lost, 2);
    // A corrupted frame (seq 10) never reaches the count but leaves its gap.
    let mut bad = encode_to_buf(&Frame::new(10, 1_000_300, burst(10)))
        .unwrap()
        .to_vec();
    bad[12] ^= 0x40;
    h.feed(&bad, t(3));
    h.feed_msg(11, 1_000_400, burst(11), t(3));
    assert_eq!(h.core.counters().seq_lost, 3);
    // The MCU's own count: 3 and 4 were its drops; 10 was lost on the line.
    h.feed_msg(
        12,
        1_000_500,
        pipebot_wire::Status {
            battery_mv: 12_000,
            motor_current_ma: None,
            faults: pipebot_wire::Faults::TX_OVERFLOW,
            rx_frame_errors: 0,
            tx_frames_dropped: 2,
        },
        t(4),
    );
    assert_eq!(h.core.counters().mcu_tx_dropped, 2);
    assert_eq!(h.core.counters().seq_lost, 3);
    // The bus sample carries the same counts (`pipebot/link`, `top`'s link panel).
    let st = h.core.stats(t(4));
    assert_eq!(
        (
            st.seq_lost,
            st.seq_late,
            st.seq_duplicates,
            st.seq_discontinuities,
            st.mcu_tx_dropped
        ),
        (3, 3, 1, 0, 2)
    );
    // Across the wrap: 65534, 65535, 0 and 1 arrive after a jump, 65533 late.
    let mut h2 = H::new().open(T0);
    h2.feed_msg(65_530, 1_000_000, hello(4), t(0));
    for seq in [65_532u16, 65_534, 65_535, 0, 1, 65_533] {
        h2.feed_msg(seq, 1_000_100, burst(seq), t(1));
    }
    assert_eq!(h2.core.counters().seq_lost, 1, "only 65531 is missing");
    // 25 538 behind (40 000 after 1, modulo 65 536) without a hello: a discontinuity, not
    // 39 998 lost frames.
    h2.feed_msg(40_000, 1_000_200, burst(0), t(2));
    assert_eq!(h2.core.counters().seq_discontinuities, 1);
    assert_eq!(h2.core.counters().seq_lost, 1);
    // A reset hello (seq 0, new boot) restarts the count: no gap from 11 to 0.
    h.feed_msg(0, 500_000, hello(4), t(10));
    assert_eq!(h.core.counters().mcu_resets, 1);
    assert_eq!(
        h.core.counters().mcu_tx_dropped,
        0,
        "a new boot counts from 0"
    );
    h.feed_msg(1, 500_100, burst(0), t(11));
    assert_eq!(h.core.counters().seq_lost, 3);
    // So does the port's reopening.
    h.close(t(20));
    h.core.port_opened(t(30));
    h.feed_msg(700, 600_000, hello(4), t(800));
    assert_eq!(h.core.counters().seq_lost, 3);
}

#[test]
fn reconnect_emits_down_then_up_and_counts() {
    let mut h = H::new().open(T0);
    h.feed_msg(0, 1_500_000, hello(7), T0 + 700 * MS);
    h.close(T0 + 5000 * MS);
    assert_eq!(h.core.state(), LinkState::Down);
    let Rec::Down(reason) = h.events.last().unwrap().clone() else {
        panic!("no down event: {:?}", h.events)
    };
    assert!(reason.contains("/dev/test-mcu went away"), "{reason}");
    assert!(h.core.last_error().is_some());
    // Closing twice is one Down.
    h.close(T0 + 5001 * MS);
    assert_eq!(h.events.len(), 2);
    // Bytes are not accepted while down, nothing is sent.
    h.feed_msg(1, 1_600_000, hello(7), T0 + 5002 * MS);
    assert_eq!(h.events.len(), 2);
    assert_eq!(h.core.poll(T0 + 5003 * MS), u64::MAX);
    assert!(h.core.send(StatusConfigure { period_ms: 5 }, T0).is_err());
    assert!(h.sent().is_empty());

    h.core.port_opened(T0 + 5300 * MS);
    assert_eq!(h.core.counters().reconnects, 1);
    assert_eq!(h.core.stats(T0).reconnects, 1);
    assert_eq!(h.core.state(), LinkState::Handshake);
    assert_eq!(h.core.last_error(), None);
    // Opening reset the Mega: new boot counter.
    h.feed_msg(0, 1_450_000, hello(8), T0 + 6000 * MS);
    assert_eq!(
        h.events.last(),
        Some(&Rec::Up {
            boot: 8,
            reset: true
        })
    );
    assert_eq!(h.core.counters().mcu_resets, 1);
    // Host sequence numbers restarted.
    assert_eq!(h.sent()[0].seq, 0);
}

#[test]
fn garbage_and_corruption_are_counted_and_never_delivered() {
    let mut h = H::new().open(T0);
    let mut bytes_fed = 0u64;
    let mut feed = |h: &mut H, b: &[u8], t: u64| {
        bytes_fed += b.len() as u64;
        h.feed(b, t);
    };
    let hello_wire = encode_to_buf(&Frame::new(0, 1_000_000, hello(1))).unwrap();
    // Bootloader noise (malformed COBS), closed by the hello's own leading delimiter.
    feed(&mut h, &[0x11, 0x22, 0x33], T0 + 600 * MS);
    feed(&mut h, &hello_wire, T0 + 700 * MS);
    assert_eq!(h.events.len(), 1);

    let imu = |i: u16| ImuBurst {
        index: i,
        missed: 0,
        data: [i as u8 + 1; 16],
    };
    let good =
        |seq: u16| encode_to_buf(&Frame::new(seq, 2_000_000 + u32::from(seq), imu(seq))).unwrap();
    // 1. CRC error: flip a payload bit.
    let mut crc = good(1).to_vec();
    crc[20] ^= 0x04;
    feed(&mut h, &crc, T0 + 710 * MS);
    // 2. Oversize: 60 non-zero bytes.
    feed(&mut h, &[0x00; 1], T0 + 711 * MS);
    feed(&mut h, &[0x42; 60], T0 + 711 * MS);
    // 3. A frame cut short (8 raw bytes, properly COBS-framed): length error.
    let mut raw = [0u8; 64];
    let n = pipebot_wire::encode_raw(&Frame::new(2, 2_000_002, imu(2)), &mut raw).unwrap();
    assert!(n > 8);
    feed(&mut h, &cobs_frame(&raw[..8]), T0 + 712 * MS);
    // 4. Malformed COBS: a code byte pointing past the end.
    feed(&mut h, &[0x00, 0x09, 0x01, 0x00], T0 + 713 * MS);
    // 5. Unknown type: a host→MCU message looped back.
    let motor = MotorSet {
        motors: [MotorCommand {
            mode: MotorMode::Brake,
            duty: 0,
        }; 3],
    };
    feed(
        &mut h,
        &encode_to_buf(&Frame::new(9, 0, motor)).unwrap(),
        T0 + 714 * MS,
    );
    // 6. Valid frames, split at odd places, after all that.
    let mut stream = Vec::new();
    for seq in 3..8 {
        stream.extend_from_slice(&good(seq));
    }
    for chunk in stream.chunks(7) {
        feed(&mut h, chunk, T0 + 715 * MS);
    }
    // 7. A Nack is counted and delivered.
    let nack = Nack {
        ref_type: 0x83,
        ref_seq: 4,
        code: NackCode::Busy,
        detail: 0,
    };
    feed(
        &mut h,
        &encode_to_buf(&Frame::new(8, 2_000_100, nack)).unwrap(),
        T0 + 716 * MS,
    );

    let delivered: Vec<u16> = h
        .events
        .iter()
        .filter_map(|e| match e {
            Rec::Frame { frame, .. } => Some(frame.seq),
            _ => None,
        })
        .collect();
    assert_eq!(delivered, [3, 4, 5, 6, 7, 8]);
    let s = h.core.stats(T0 + 800 * MS);
    let d = *h.core.decoder_stats();
    assert_eq!(s.frames_ok, 1 + 5 + 1);
    assert_eq!(s.crc_errors, 1);
    assert_eq!(s.oversize_errors, 1);
    assert_eq!(s.unknown_types, 1);
    assert_eq!(s.nacks, 1);
    // The noise before the hello and the bad code byte.
    assert_eq!(s.cobs_errors, 2);
    assert_eq!(s.length_errors, 1);
    assert_eq!(d.rejected(), 6, "{d:?}");
    // Every garbage run is one resync; the valid-CRC unknown type is not.
    assert_eq!(s.resyncs, 5);
    assert_eq!(s.bytes_rx, bytes_fed);
    assert_eq!(s.version_errors, 0);
}

#[test]
fn heartbeat_round_trips_give_rtt_offset_drift_and_frame_times() {
    let mcu = McuModel {
        host0_ns: T0,
        start_us: 2_000_000,
        drift_ppm: 200.0,
    };
    let mut rng = Rng(pipebot_core::SplitMix64::new(7));
    let mut h = H::new().open(T0);
    let byte_ns = 10_000;
    h.feed_msg(
        0,
        mcu.stamp(T0 + 700 * MS),
        hello(1),
        T0 + 700 * MS + 31 * byte_ns + 100_000,
    );
    let mut seq = 1u16;
    let mut max_err = 0f64;
    let mut t = T0 + 701 * MS;
    let end = T0 + 20_000 * MS;
    let mut pending: Vec<(u64, Frame)> = Vec::new(); // (arrival, frame) from the MCU
    while t < end {
        h.core.poll(t);
        for f in h.sent() {
            if let Message::Heartbeat(hb) = f.msg {
                let rx = t + 27 * byte_ns + rng.range(50_000, 500_000);
                let tx = rx + 40_000;
                let reply = HeartbeatReply {
                    id: hb.id,
                    host_time_us: hb.host_time_us,
                    mcu_rx_time_us: mcu.stamp(rx),
                    mcu_tx_time_us: mcu.stamp(tx),
                };
                let arrive = tx + 35 * byte_ns + rng.range(50_000, 500_000);
                pending.push((arrive, Frame::new(seq, reply.mcu_tx_time_us, reply)));
                seq = seq.wrapping_add(1);
            }
        }
        if (t - T0).is_multiple_of(5 * MS) {
            let burst = ImuBurst {
                index: seq,
                missed: 0,
                data: [1; 16],
            };
            let arrive = t + 35 * byte_ns + rng.range(50_000, 500_000);
            pending.push((arrive, Frame::new(seq, mcu.stamp(t), burst)));
            seq = seq.wrapping_add(1);
        }
        pending.sort_by_key(|p| p.0);
        while pending.first().is_some_and(|p| p.0 <= t) {
            let (arrive, frame) = pending.remove(0);
            let n = h.events.len();
            h.feed(&encode_to_buf(&frame).unwrap(), arrive);
            if let Some(Rec::Frame { frame: f, host_ns }) = h.events.get(n) {
                let ext = h.core.clock().resolve_us(f.time_us).unwrap();
                let truth = mcu.host_of(ext);
                assert_eq!(*host_ns, h.core.clock().host_ns(f.time_us));
                if t > T0 + 6_000 * MS {
                    max_err = max_err.max((*host_ns as f64 - truth).abs());
                }
            }
        }
        t += MS;
    }
    let s = h.core.stats(end);
    eprintln!(
        "core: max frame time error {:.1} µs after settling; rtt {} µs; offset {} ns; drift {:.0} ppb",
        max_err / 1e3,
        s.rtt_ns / 1000,
        s.clock_offset_ns,
        s.clock_drift_ppb
    );
    assert!(max_err < 300_000.0, "max error {max_err} ns");
    assert!(
        s.rtt_ns > 400_000 && s.rtt_ns < 2_000_000,
        "rtt {}",
        s.rtt_ns
    );
    assert!(
        (s.clock_drift_ppb - 200_000.0).abs() < 20_000.0,
        "{}",
        s.clock_drift_ppb
    );
    // Host minus MCU: T0 - 2 s at the start, shifting by -200 ppm of the elapsed time.
    let expect = T0 as f64 - 2e9 - 200e-6 * (end - T0) as f64;
    assert!(
        (s.clock_offset_ns as f64 - expect).abs() < 1e6,
        "offset {} vs {expect}",
        s.clock_offset_ns
    );
    let c = h.core.counters();
    assert!(
        c.heartbeat_replies >= 95 && c.heartbeat_replies + 2 >= c.heartbeats_tx,
        "{c:?}"
    );
}

#[test]
fn transmit_buffer_drops_whole_frames_when_full_and_sequence_wraps() {
    let mut h = H::new().open(T0);
    h.feed_msg(0, 1_000_000, hello(1), T0 + 700 * MS);
    h.sent();
    let motor = MotorSet {
        motors: [MotorCommand {
            mode: MotorMode::Drive,
            duty: 100,
        }; 3],
    };
    let mut ok = 0;
    let mut full = 0;
    for _ in 0..400 {
        match h.core.send(motor, T0 + 800 * MS) {
            Ok(()) => ok += 1,
            Err(SendError::TxFull { needed: 24, .. }) => full += 1,
            Err(e) => panic!("{e}"),
        }
    }
    assert_eq!(ok, TX_BUFFER_LEN / 24);
    assert_eq!(full, 400 - ok);
    assert_eq!(h.core.counters().tx_overflows, full as u64);
    assert_eq!(h.core.tx_pending().len(), ok * 24);
    // Partial writes keep frames intact.
    h.core.tx_consume(10);
    h.core.send(motor, T0 + 801 * MS).unwrap();
    let sent = h.sent();
    assert_eq!(h.host_rx.stats().rejected(), 1); // the 14-byte tail of the first frame
    assert_eq!(sent.len(), ok);
    // Sequence numbers: continue and wrap at 65536.
    let mut last = sent.last().unwrap().seq;
    for _ in 0..70_000 {
        h.core.send(motor, T0 + 900 * MS).unwrap();
        let f = h.sent();
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].seq, last.wrapping_add(1));
        last = f[0].seq;
    }
    // bytes_tx counts what was written: StatusConfigure + Heartbeat, then MotorSets.
    let s = h.core.stats(T0);
    assert_eq!(s.frames_tx, 2 + ok as u64 + 1 + 70_000);
    assert_eq!(s.bytes_tx, 17 + 27 + (s.frames_tx - 2) * 24);
}

#[test]
fn outbox_messages_from_the_handler_are_sent_in_order() {
    let mut h = H::new().open(T0);
    let buf = encode_to_buf(&Frame::new(0, 1_000_000, hello(1))).unwrap();
    h.core.receive(&buf, T0 + 700 * MS, &mut |ev, ctx| {
        if let LinkEvent::Up { .. } = ev {
            ctx.outbox.push(StatusConfigure { period_ms: 7 });
            ctx.outbox.push(pipebot_wire::ImuStreamStop);
            assert_eq!(ctx.now_ns, T0 + 700 * MS);
            assert!(ctx.clock.host_ns(1_000_000) > 0);
        }
    });
    assert_eq!(
        types(&h.sent()),
        [
            MessageType::StatusConfigure,
            MessageType::Heartbeat,
            MessageType::StatusConfigure,
            MessageType::ImuStreamStop
        ]
    );
    assert_eq!(h.core.state(), LinkState::Configuring);
}
