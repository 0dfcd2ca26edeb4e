//! Shared test helpers: proptest strategies for every message, representative frames, and
//! stream helpers.
#![allow(dead_code)]

use pipebot_wire::*;
use proptest::prelude::*;

/// Strategy for any value of a `wire_enum`.
fn pick<T: Copy + core::fmt::Debug + 'static>(all: &'static [T]) -> impl Strategy<Value = T> {
    proptest::sample::select(all)
}

pub fn arb_hello() -> impl Strategy<Value = Hello> {
    (
        any::<u8>(),
        any::<[u8; 8]>(),
        any::<u32>(),
        any::<u16>(),
        any::<u8>(),
    )
        .prop_map(|(v, id, boot, caps, reset)| Hello {
            protocol_version: v,
            firmware_id: id,
            boot_count: boot,
            capabilities: Capabilities(caps),
            reset_cause: ResetCause(reset),
        })
}

pub fn arb_heartbeat_reply() -> impl Strategy<Value = HeartbeatReply> {
    (any::<u32>(), any::<u64>(), any::<u32>(), any::<u32>()).prop_map(|(id, h, rx, tx)| {
        HeartbeatReply {
            id,
            host_time_us: h,
            mcu_rx_time_us: rx,
            mcu_tx_time_us: tx,
        }
    })
}

pub fn arb_status() -> impl Strategy<Value = Status> {
    (
        any::<u16>(),
        proptest::option::of(any::<[u16; 3]>()),
        any::<u16>(),
        any::<u32>(),
        any::<u32>(),
    )
        .prop_map(|(mv, cur, faults, errs, dropped)| Status {
            battery_mv: mv,
            motor_current_ma: cur,
            faults: Faults(faults),
            rx_frame_errors: errs,
            tx_frames_dropped: dropped,
        })
}

pub fn arb_nack() -> impl Strategy<Value = Nack> {
    (any::<u8>(), any::<u16>(), pick(NackCode::ALL), any::<u8>()).prop_map(
        |(ref_type, ref_seq, code, detail)| Nack {
            ref_type,
            ref_seq,
            code,
            detail,
        },
    )
}

pub fn arb_i2c_read_reply() -> impl Strategy<Value = I2cReadReply> {
    (
        any::<u8>(),
        pick(I2cStatus::ALL),
        0u8..=16,
        any::<[u8; 16]>(),
    )
        .prop_map(|(tag, status, len, data)| I2cReadReply {
            tag,
            status,
            len,
            data,
        })
}

pub fn arb_i2c_write_reply() -> impl Strategy<Value = I2cWriteReply> {
    (any::<u8>(), pick(I2cStatus::ALL)).prop_map(|(tag, status)| I2cWriteReply { tag, status })
}

pub fn arb_imu_burst() -> impl Strategy<Value = ImuBurst> {
    (any::<u16>(), any::<u16>(), any::<[u8; 16]>()).prop_map(|(index, missed, data)| ImuBurst {
        index,
        missed,
        data,
    })
}

pub fn arb_sonar_echo() -> impl Strategy<Value = SonarEcho> {
    (any::<u32>(), any::<u32>(), pick(SonarStatus::ALL)).prop_map(|(t, w, status)| SonarEcho {
        trigger_time_us: t,
        echo_width_us: w,
        status,
    })
}

pub fn arb_encoder_counts() -> impl Strategy<Value = EncoderCounts> {
    (any::<[i32; 3]>(), any::<[u32; 3]>()).prop_map(|(counts, last_edge_us)| EncoderCounts {
        counts,
        last_edge_us,
    })
}

pub fn arb_i2c_raw_result() -> impl Strategy<Value = I2cRawResult> {
    (
        any::<u8>(),
        pick(I2cRawOp::ALL),
        pick(I2cRawStatus::ALL),
        0u8..=32,
        any::<[u8; 32]>(),
    )
        .prop_map(|(tag, op, status, len, data)| {
            // A result carries data only for a successful read (the codec's cross-field rule).
            let len = if op == I2cRawOp::Read && status == I2cRawStatus::Ok {
                len
            } else {
                0
            };
            I2cRawResult {
                tag,
                op,
                status,
                len,
                data,
            }
        })
}

pub fn arb_analog_sample() -> impl Strategy<Value = AnalogSample> {
    (any::<u8>(), any::<u16>(), 0u16..=1023, any::<u32>()).prop_map(
        |(channel, index, counts, sample_time_us)| AnalogSample {
            channel,
            index,
            counts,
            sample_time_us,
        },
    )
}

pub fn arb_i2c_raw_write() -> impl Strategy<Value = I2cRawWrite> {
    (any::<u8>(), any::<u8>(), 0u8..=32, any::<[u8; 32]>()).prop_map(|(tag, addr, len, data)| {
        I2cRawWrite {
            tag,
            addr,
            len,
            data,
        }
    })
}

pub fn arb_i2c_raw_read() -> impl Strategy<Value = I2cRawRead> {
    (any::<u8>(), any::<u8>(), 0u8..=32).prop_map(|(tag, addr, count)| I2cRawRead {
        tag,
        addr,
        count,
    })
}

pub fn arb_analog_configure() -> impl Strategy<Value = AnalogConfigure> {
    (any::<u8>(), any::<u16>())
        .prop_map(|(channel, period_ms)| AnalogConfigure { channel, period_ms })
}

pub fn arb_hello_request() -> impl Strategy<Value = HelloRequest> {
    Just(HelloRequest)
}

pub fn arb_heartbeat() -> impl Strategy<Value = Heartbeat> {
    (any::<u32>(), any::<u64>()).prop_map(|(id, host_time_us)| Heartbeat { id, host_time_us })
}

pub fn arb_i2c_write() -> impl Strategy<Value = I2cWrite> {
    (
        any::<u8>(),
        any::<u8>(),
        any::<u8>(),
        0u8..=16,
        any::<[u8; 16]>(),
    )
        .prop_map(|(tag, addr, reg, len, data)| I2cWrite {
            tag,
            addr,
            reg,
            len,
            data,
        })
}

pub fn arb_i2c_read() -> impl Strategy<Value = I2cRead> {
    (any::<u8>(), any::<u8>(), any::<u8>(), 0u8..=16).prop_map(|(tag, addr, reg, count)| I2cRead {
        tag,
        addr,
        reg,
        count,
    })
}

pub fn arb_imu_stream_start() -> impl Strategy<Value = ImuStreamStart> {
    (any::<u8>(), any::<u8>(), 0u8..=16, any::<u32>()).prop_map(
        |(addr, start_reg, len, period_us)| ImuStreamStart {
            addr,
            start_reg,
            len,
            period_us,
        },
    )
}

pub fn arb_imu_stream_stop() -> impl Strategy<Value = ImuStreamStop> {
    Just(ImuStreamStop)
}

pub fn arb_sonar_configure() -> impl Strategy<Value = SonarConfigure> {
    (any::<bool>(), any::<u16>(), any::<u32>()).prop_map(|(enabled, period_ms, timeout)| {
        SonarConfigure {
            enabled,
            period_ms,
            echo_timeout_us: timeout,
        }
    })
}

pub fn arb_encoder_configure() -> impl Strategy<Value = EncoderConfigure> {
    any::<u16>().prop_map(|period_ms| EncoderConfigure { period_ms })
}

pub fn arb_status_configure() -> impl Strategy<Value = StatusConfigure> {
    any::<u16>().prop_map(|period_ms| StatusConfigure { period_ms })
}

pub fn arb_motor_set() -> impl Strategy<Value = MotorSet> {
    proptest::array::uniform3((pick(MotorMode::ALL), any::<i16>())).prop_map(|m| MotorSet {
        motors: m.map(|(mode, duty)| MotorCommand { mode, duty }),
    })
}

/// Any message of any type.
pub fn arb_message() -> BoxedStrategy<Message> {
    proptest::strategy::Union::new(vec![
        arb_hello().prop_map(Message::from).boxed(),
        arb_heartbeat_reply().prop_map(Message::from).boxed(),
        arb_status().prop_map(Message::from).boxed(),
        arb_nack().prop_map(Message::from).boxed(),
        arb_i2c_read_reply().prop_map(Message::from).boxed(),
        arb_i2c_write_reply().prop_map(Message::from).boxed(),
        arb_imu_burst().prop_map(Message::from).boxed(),
        arb_sonar_echo().prop_map(Message::from).boxed(),
        arb_encoder_counts().prop_map(Message::from).boxed(),
        arb_hello_request().prop_map(Message::from).boxed(),
        arb_heartbeat().prop_map(Message::from).boxed(),
        arb_i2c_write().prop_map(Message::from).boxed(),
        arb_i2c_read().prop_map(Message::from).boxed(),
        arb_imu_stream_start().prop_map(Message::from).boxed(),
        arb_imu_stream_stop().prop_map(Message::from).boxed(),
        arb_sonar_configure().prop_map(Message::from).boxed(),
        arb_encoder_configure().prop_map(Message::from).boxed(),
        arb_status_configure().prop_map(Message::from).boxed(),
        arb_motor_set().prop_map(Message::from).boxed(),
        arb_i2c_raw_result().prop_map(Message::from).boxed(),
        arb_analog_sample().prop_map(Message::from).boxed(),
        arb_i2c_raw_write().prop_map(Message::from).boxed(),
        arb_i2c_raw_read().prop_map(Message::from).boxed(),
        arb_analog_configure().prop_map(Message::from).boxed(),
    ])
    .boxed()
}

/// A frame of the current version around any message.
pub fn arb_frame_of(msg: impl Strategy<Value = Message>) -> impl Strategy<Value = Frame> {
    (any::<u16>(), any::<u32>(), msg).prop_map(|(seq, t, msg)| Frame::new(seq, t, msg))
}

/// Any valid frame.
pub fn arb_frame() -> impl Strategy<Value = Frame> {
    arb_frame_of(arb_message())
}

/// Wire bytes of `frame`.
pub fn wire(frame: &Frame) -> Vec<u8> {
    encode_to_buf(frame).expect("encodable").to_vec()
}

/// Feeds `bytes` to `decoder`, collecting every outcome.
pub fn decode_all(decoder: &mut Decoder, bytes: &[u8]) -> Vec<Result<Frame, DecodeError>> {
    let mut out = Vec::new();
    decoder.push(bytes, |r| out.push(r));
    out
}

/// The valid frames among the outcomes.
pub fn oks(results: &[Result<Frame, DecodeError>]) -> Vec<Frame> {
    results.iter().filter_map(|r| r.ok()).collect()
}

/// Delimited COBS encoding of an arbitrary raw frame, with the `cobs` crate (independent of the
/// codec under test).
pub fn delimit(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; raw.len() + raw.len() / 254 + 3];
    let n = cobs::encode_including_sentinels(raw, &mut out);
    out.truncate(n);
    out
}

/// `header ++ payload ++ CRC-32C`, built by hand with the `crc` crate.
pub fn raw_frame(version: u8, type_code: u8, seq: u16, time_us: u32, payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![version, type_code];
    raw.extend_from_slice(&seq.to_le_bytes());
    raw.extend_from_slice(&time_us.to_le_bytes());
    raw.extend_from_slice(payload);
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    raw
}

/// At least one frame of every message type, with payloads chosen to exercise COBS (runs of
/// zeros, no zeros at all) and extreme values.
pub fn representative_frames() -> Vec<Frame> {
    let m = |mode, duty| MotorCommand { mode, duty };
    let msgs: Vec<Message> = vec![
        Hello {
            protocol_version: PROTOCOL_VERSION,
            firmware_id: *b"pbm-1.0\0",
            boot_count: 42,
            capabilities: Capabilities::CURRENT_SENSE | Capabilities::PERSISTENT_BOOT_COUNT,
            reset_cause: ResetCause::EXTERNAL,
        }
        .into(),
        HeartbeatReply {
            id: 7,
            host_time_us: 1_234_567_890_123,
            mcu_rx_time_us: 5_000_100,
            mcu_tx_time_us: 5_000_180,
        }
        .into(),
        Status {
            battery_mv: 11_870,
            motor_current_ma: Some([350, 0, 1200]),
            faults: Faults::MOTOR_TIMEOUT | Faults::BROWNOUT_RESET,
            rx_frame_errors: 3,
            tx_frames_dropped: 70_000,
        }
        .into(),
        Status {
            battery_mv: 0,
            motor_current_ma: None,
            faults: Faults::empty(),
            rx_frame_errors: 0,
            tx_frames_dropped: 0,
        }
        .into(),
        Nack {
            ref_type: 0x84,
            ref_seq: 513,
            code: NackCode::BadArgument,
            detail: 3,
        }
        .into(),
        I2cReadReply {
            tag: 9,
            status: I2cStatus::Ok,
            len: 1,
            data: [0xD1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        }
        .into(),
        I2cReadReply {
            tag: 255,
            status: I2cStatus::Ok,
            len: 16,
            data: [0xFF; 16],
        }
        .into(),
        I2cWriteReply {
            tag: 10,
            status: I2cStatus::AddressNack,
        }
        .into(),
        ImuBurst {
            index: 1000,
            missed: 0,
            data: [
                0x12, 0x00, 0xF0, 0xFF, 0x03, 0x00, 0x10, 0x00, 0x20, 0x00, 0x00, 0x40, 0x9A, 0x3C,
                0x01, 0xC0,
            ],
        }
        .into(),
        ImuBurst {
            index: 0,
            missed: 0,
            data: [0; 16],
        }
        .into(),
        SonarEcho {
            trigger_time_us: 4_000_000_000,
            echo_width_us: 5_800,
            status: SonarStatus::Ok,
        }
        .into(),
        SonarEcho {
            trigger_time_us: 1,
            echo_width_us: 0,
            status: SonarStatus::NoEcho,
        }
        .into(),
        EncoderCounts {
            counts: [123_456, -7, i32::MIN],
            last_edge_us: [9_999_000, 0, u32::MAX],
        }
        .into(),
        HelloRequest.into(),
        Heartbeat {
            id: u32::MAX,
            host_time_us: u64::MAX,
        }
        .into(),
        I2cWrite::new(1, 0x68, 0x7E, &[0xB6]).unwrap().into(),
        I2cWrite::new(2, 0x68, 0x40, &[0x28, 0x03, 0x28, 0x00])
            .unwrap()
            .into(),
        I2cRead {
            tag: 3,
            addr: 0x68,
            reg: 0x00,
            count: 1,
        }
        .into(),
        ImuStreamStart {
            addr: 0x68,
            start_reg: BMI160_BURST_START,
            len: BMI160_BURST_LEN as u8,
            period_us: 5_000,
        }
        .into(),
        ImuStreamStop.into(),
        SonarConfigure {
            enabled: true,
            period_ms: 60,
            echo_timeout_us: SONAR_DEFAULT_ECHO_TIMEOUT_US,
        }
        .into(),
        EncoderConfigure { period_ms: 5 }.into(),
        StatusConfigure { period_ms: 100 }.into(),
        MotorSet {
            motors: [
                m(MotorMode::Drive, 16_000),
                m(MotorMode::Drive, -16_000),
                m(MotorMode::Brake, i16::MAX),
            ],
        }
        .into(),
        MotorSet {
            motors: [MotorCommand::COAST; 3],
        }
        .into(),
        // Version 3: an EZO pH reply "1" + "7.000" + NUL, a full 32-byte read, a write's and a
        // refused request's results, the pressure stream, a 32-byte command and the stop.
        I2cRawResult::read_ok(11, b"\x017.000\0").unwrap().into(),
        I2cRawResult::read_ok(12, &[0xFF; 32]).unwrap().into(),
        I2cRawResult::without_data(13, I2cRawOp::Write, I2cRawStatus::Ok).into(),
        I2cRawResult::without_data(14, I2cRawOp::Read, I2cRawStatus::Busy).into(),
        AnalogSample {
            channel: 0,
            index: 0,
            counts: 0,
            sample_time_us: 0,
        }
        .into(),
        AnalogSample {
            channel: 15,
            index: u16::MAX,
            counts: 1023,
            sample_time_us: u32::MAX,
        }
        .into(),
        I2cRawWrite::new(15, 0x63, b"R").unwrap().into(),
        I2cRawWrite::new(16, 0x64, &[b'A'; 32]).unwrap().into(),
        I2cRawRead {
            tag: 17,
            addr: 0x63,
            count: 32,
        }
        .into(),
        AnalogConfigure {
            channel: 0,
            period_ms: 100,
        }
        .into(),
        AnalogConfigure {
            channel: 3,
            period_ms: 0,
        }
        .into(),
    ];
    msgs.into_iter()
        .enumerate()
        .map(|(i, msg)| Frame::new(i as u16 * 257, 0x0102_0304u32.wrapping_mul(i as u32), msg))
        .collect()
}
